"""The per-frame transport (device side): direct light at the patch sub-samples, the operator,
the final gather and the interpolation to pixels."""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..geometry import Geometry
from ..irradiance import Surface
from ..xla import jit
from .layout import Layout
from .solve import incident_operator


# ---------------------------------------------------------------------------------------------
# per-frame operator (device side)
# ---------------------------------------------------------------------------------------------

class Transport(eqx.Module):
    """What a frame needs for indirect light. ``M`` patches, ``S`` patch sub-samples, ``Ng``
    gather points of ``K`` rays, ``N`` pixels.

    ``samples``: the sub-samples as a shadow-ray :class:`~relightjax.irradiance.Surface`;
    ``sample_patch (S,)``; ``sample_weight (S,)``; ``sky (M,)`` patch sky visibility;
    ``op (3, M, M)`` the multi-bounce operator ``F (I - rho F)^-1 rho`` per channel: a patch's
    indirect irradiance ``E = op D`` for direct irradiance ``D`` at the patches;
    ``link_idx``, ``link_w``: each gather point's hit sub-samples and their shares of its ``K``
    rays (escaped rays dropped), in buckets of equal width (:func:`compress_links`: points
    sorted by how many sub-samples their rays hit, so a point pays for what it hit, not for
    ``K``); ``smooth_idx/smooth_w (Ng, 9)`` the grid filter; ``up_idx (4, N)``, ``up_w (4, N)``
    pixel interpolation; ``reflectance (3, M)`` the patches' estimated reflectance;
    ``ray_sample (S, r)``: the sub-sample each form-factor ray of a sub-sample hits (``S``:
    escaped); ``sample_direct``: the first hop and the last bounce at sub-sample resolution
    (``True``) or from the patch means (``False``, the patch-resolution model, kept for
    comparison)."""

    samples: Surface
    sample_patch: Int[Array, " S"]
    sample_weight: Float[Array, " S"]
    sky: Float[Array, " M"]
    op: Float[Array, "3 M M"]
    link_idx: tuple
    link_w: tuple
    smooth_idx: Int[Array, "Ng 9"]
    smooth_w: Float[Array, "Ng 9"]
    up_idx: Int[Array, "4 N"]
    up_w: Float[Array, "4 N"]
    reflectance: Float[Array, "3 M"]
    ray_sample: Int[Array, "S r"] | None = None
    sample_direct: bool = eqx.field(static=True, default=True)

    @property
    def num_patches(self) -> int:
        return int(self.sky.shape[0])

    @property
    def num_samples(self) -> int:
        return int(self.sample_patch.shape[0])

    def patch_mean(self, per_sample: Float[Array, "... S"]) -> Float[Array, "... M"]:
        """Mean of a sub-sample quantity over each patch (over the last axis)."""
        x = jnp.moveaxis(per_sample * self.sample_weight, -1, 0)
        out = jax.ops.segment_sum(x, self.sample_patch, num_segments=self.num_patches, indices_are_sorted=False)
        return jnp.moveaxis(out, 0, -1)

    def incident(self, direct: Float[Array, "3 M"]) -> Float[Array, "3 M"]:
        """Multi-bounce indirect irradiance ``E = F B`` of the patches, ``B = rho (D + E)``."""
        # a batched matrix-vector product: XLA:CPU ran it 3.6x faster than the same einsum
        return jax.vmap(jnp.matmul)(self.op, direct)

    def exitance(self, direct: Float[Array, "3 M"]) -> Float[Array, "3 M"]:
        """Multi-bounce exitance ``B = (I - rho F)^-1 rho D = rho (D + F B)`` of the patches."""
        return self.reflectance * (direct + self.incident(direct))

    def gather(self, B: Float[Array, "3 M"]) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels from patch exitance ``B`` (every sub-sample of a
        patch carrying the patch's exitance)."""
        return self.gather_samples(_cols(B, self.sample_patch))

    def gather_samples(self, Bs: Float[Array, "3 S"]) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels from sub-sample exitance ``Bs``: the mean exitance
        that each gather point's rays hit, filtered and interpolated to the pixels."""
        # the links gather rows of 3 channels (2x faster than per-channel gathers there)
        Bt = Bs.T  # (S, 3)
        Eg = _bucketed(self.link_idx, self.link_w, Bt)
        Eg = jnp.einsum("nj,njc->nc", self.smooth_w, jnp.take(Eg, self.smooth_idx, axis=0, mode="clip"))  # the grid filter
        # channel-major taps with mode="clip" (every index is in range): XLA:CPU's default
        # out-of-range fill cost 10.4 ms against 6.8 ms at 1 MP (bundled demo, 28k gather points)
        Ec = Eg.T
        out = self.up_w[0][None] * _cols(Ec, self.up_idx[0])
        for j in range(1, 4):
            out = out + self.up_w[j][None] * _cols(Ec, self.up_idx[j])
        return out

    def first_hop(self, X: Float[Array, "3 S"]) -> Float[Array, "3 S"]:
        """Irradiance at each sub-sample from sub-sample exitances ``X``: the mean over its
        ``r`` form-factor rays of the exitance they hit (escaped rays: zero)."""
        Xz = jnp.concatenate([X, jnp.zeros((3, 1), X.dtype)], 1)
        # per channel, mode="clip" (indices in range): 2.0 ms against 4.0 ms for the row gather
        return jnp.stack([jnp.mean(jnp.take(Xz[c], self.ray_sample, mode="clip"), 1) for c in range(3)])

    def sample_exitance(self, direct_s: Float[Array, "3 S"]) -> Float[Array, "3 S"]:
        """Exitance of every sub-sample for direct irradiance ``direct_s`` at the sub-samples:
        ``B_s = rho_p (D_s + E_s)``. With :attr:`sample_direct`, the first hop is resolved at the
        sub-samples on both ends, ``E1_s`` = the mean of ``rho D`` over the sub-sample's own
        rays, and the later bounces at patch resolution: ``E_s = E1_s + (T E1)_p`` with
        ``E1_p`` the patch mean of ``E1_s`` (``(I - F rho)^-1 E1 = E1 + T E1``). A shadow smaller
        than a patch still changes the bounce light that it sends and receives. Without, the
        patch means: ``E_p = T D_p``, ``B_s = rho_p (D_p + E_p)``."""
        rho_s = _cols(self.reflectance, self.sample_patch)
        if self.sample_direct:
            E1 = self.first_hop(rho_s * direct_s)
            rest = self.incident(self.patch_mean(E1))
            return rho_s * (direct_s + E1 + _cols(rest, self.sample_patch))
        Dp = self.patch_mean(direct_s)
        return _cols(self.reflectance * (Dp + self.incident(Dp)), self.sample_patch)

    def indirect(self, direct_s: Float[Array, "3 S"]) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels for direct irradiance ``(3, S)`` at the sub-samples."""
        return self.gather_samples(self.sample_exitance(direct_s))


def sample_unit_terms(samples: Surface, sample_patch, sample_weight, sky, geom: Geometry, lighting, sun_samples: int,
                      seed: int, shadows: bool = True, per_sample: bool = False):
    """Unit direct terms of every light of ``lighting`` at the patches, in the Relighter's order
    (ambient = the patch's sky visibility, then suns with their discs as the bake samples them,
    then point lights): ``(1 + S0 + P0, M)`` numpy. ``per_sample``: return
    ``(patch terms, sub-sample terms (1 + S0 + P0, S))``, the ambient row of a sub-sample being
    its patch's sky visibility."""
    from ..bake import bake_surface
    from ..bake import BakeOptions

    o = BakeOptions(sun_samples=sun_samples, sky_samples=0, seed=seed, shadows=shadows)
    _, _, st, pt = bake_surface(samples, geom, lighting, o)
    M = int(np.asarray(sky).shape[0])
    wt = jnp.asarray(sample_weight, jnp.float32)
    seg = lambda x: np.asarray(jax.ops.segment_sum(x * wt, sample_patch, num_segments=M))
    rows = [np.asarray(sky)] + [seg(st[i]) for i in range(st.shape[0])] + [seg(pt[j]) for j in range(pt.shape[0])]
    patch = np.stack(rows).astype(np.float64)
    if not per_sample:
        return patch
    S = int(np.asarray(sample_patch).shape[0])
    sub = [np.asarray(sky, np.float64)[np.asarray(sample_patch)]]
    sub += [np.asarray(st[i], np.float64)[:S] for i in range(st.shape[0])]
    sub += [np.asarray(pt[j], np.float64)[:S] for j in range(pt.shape[0])]
    return patch, np.stack(sub)


def compress_links(links: np.ndarray, M: int):
    """Each gather point's rays ``links (Ng, K)`` (``M``: escaped) as its distinct hit patches
    with their shares of the ``K`` rays, the points sorted by that count into buckets of width
    1, 2, 4, ... (padding: patch 0, share 0). Returns ``(perm (Ng,), idx, w)``: ``perm[j]`` the
    original point at position ``j`` of the bucketed order, ``idx``/``w`` tuples of
    ``(n_b, width_b)`` arrays. On the bundled demo the points hit 17 patches on average of 64
    rays (35 at most), on the 10k-triangle spheres 3.1: the frame gathers that many, not ``K``."""
    Ng, K = links.shape
    key = np.arange(Ng, dtype=np.int64)[:, None] * (M + 1) + links
    uniq, cnt = np.unique(key.reshape(-1), return_counts=True)
    row, col = uniq // (M + 1), uniq % (M + 1)
    hit = col < M
    return compress_rows(row[hit], col[hit], cnt[hit] / K, Ng)


def compress_rows(row: np.ndarray, col: np.ndarray, weight: np.ndarray, n_rows: int):
    """A sparse matrix given as distinct ``(row, col, weight)`` entries, sorted by ``row``, as
    rows bucketed by their entry count (:func:`compress_links`' return value)."""
    row = np.asarray(row, np.int64)
    U = np.bincount(row, minlength=n_rows)
    width = np.maximum(1, 2 ** np.ceil(np.log2(np.maximum(U, 1)))).astype(np.int64)
    perm = np.lexsort((np.arange(n_rows), width))
    start = np.concatenate([[0], np.cumsum(U)[:-1]])
    pos = np.arange(len(row)) - start[row]
    idx, w = [], []
    for b in np.unique(width):
        pts = perm[width[perm] == b]
        slot = np.full(n_rows, -1, np.int64)
        slot[pts] = np.arange(len(pts))
        ib = np.zeros((len(pts), int(b)), np.int32)
        wb = np.zeros((len(pts), int(b)), np.float32)
        m = slot[row] >= 0
        ib[slot[row[m]], pos[m]] = col[m]
        wb[slot[row[m]], pos[m]] = weight[m]
        idx.append(ib)
        w.append(wb)
    return perm, tuple(idx), tuple(w)


def _cols(X, idx):
    """``X[:, idx]`` for indices known to be in range (``mode="clip"``: XLA:CPU's default
    out-of-range fill costs up to 1.5x on these gathers)."""
    return jnp.take(X, idx, axis=1, mode="clip")


def _bucketed(idx, w, X):
    """Rows of a :func:`compress_rows` matrix times ``X (cols, C)``, in the bucketed order."""
    return jnp.concatenate([jnp.einsum("nu,nuc->nc", wb, jnp.take(X, ib, axis=0, mode="clip")) for ib, wb in zip(idx, w)], 0)


def device_transport(lay: Layout, rho: np.ndarray, samples: Surface | None = None,
                     sample_direct: bool = True) -> Transport:
    """The per-frame :class:`Transport` for a layout and patch reflectances ``(M, 3)``
    (``samples``: the patch sub-samples' shadow-ray surface, default built from the layout;
    ``sample_direct``: :attr:`Transport.sample_direct`)."""
    if samples is None:
        samples = Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    perm, idx, w = compress_links(np.asarray(lay.links_sample), len(lay.sample_patch))
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))  # gather points renumbered into the bucketed order
    return Transport(samples=samples, sample_patch=jnp.asarray(lay.sample_patch, jnp.int32),
                     sample_weight=jnp.asarray(lay.sample_weight), sky=jnp.asarray(lay.sky, jnp.float32),
                     op=jnp.asarray(incident_operator(rho, lay.F)),
                     link_idx=tuple(jnp.asarray(i) for i in idx), link_w=tuple(jnp.asarray(x) for x in w),
                     smooth_idx=jnp.asarray(inv[lay.smooth_idx[perm]].astype(np.int32)),
                     smooth_w=jnp.asarray(lay.smooth_w[perm]),
                     up_idx=jnp.asarray(inv[lay.up_idx.T].astype(np.int32)), up_w=jnp.asarray(lay.up_w.T),
                     reflectance=jnp.asarray(rho.T, jnp.float32),
                     ray_sample=jax.device_put(np.asarray(lay.ray_sample, np.int32)), sample_direct=bool(sample_direct))


# ---------------------------------------------------------------------------------------------
# the whole precompute
# ---------------------------------------------------------------------------------------------

class Indirect(eqx.Module):
    """The indirect part of a bake: the frame's :class:`Transport` and the unit indirect
    irradiance of every original light at the pixels, ``terms (1 + S0 + P0, 3, N)`` (ambient,
    suns, points: the light's RGB multiplies them), so lights that did not move cost a
    multiply-add. ``info``: the precompute's figures (patches, rays, timings, clamped
    reflectances, indirect share, auto evidence)."""

    transport: Transport
    terms: Float[Array, "L 3 N"]
    info: dict = eqx.field(static=True)


def light_weights(lighting) -> np.ndarray:
    """``(1 + S + P, 3)`` RGB of each light in the order of :attr:`Indirect.terms`."""
    rows = [np.asarray(lighting.ambient)] + [np.asarray(lighting.sun_irradiance[i]) for i in range(lighting.num_suns)]
    rows += [np.asarray(lighting.point_intensity[j]) for j in range(lighting.num_points)]
    return np.stack(rows).astype(np.float32)


def combine_indirect(weights: Float[Array, "L 3"], terms: Float[Array, "L 3 N"]) -> Float[Array, "3 N"]:
    out = weights[0][:, None] * terms[0]
    for l in range(1, terms.shape[0]):  # few lights: unrolled, fused into one pass
        out = out + weights[l][:, None] * terms[l]
    return out


indirect_pass = jit(lambda tr, d: tr.indirect(d))
