"""Per-frame relighting with the ratio map (paper section 4): ``L_r = L_o * I_r / I_o``.

A :class:`Relighter` is built once from the photo ``L_o``, the G-buffer and the bake; calling
it with a new :class:`~relightjax.lights.Lighting` is one jitted function. Everything that does
not depend on the new lighting is held: the surface samples, the sky map, the albedo estimate
``A = L_o / I_o`` and the baked unit term of every original light, so a light that did not move
(same direction and disc, or same position) is not recomputed and relighting with the original
lighting returns the photo.

Unreliable pixels. Where ``I_o`` is tiny (deep shadow without ambient) the photo carries no
information about the albedo, and a clipped or non-finite photo pixel carries a wrong one.
Policy (documented in ``docs/method.md`` and tested):

- ``reliable = sees geometry & I_o >= 1e-2 * median(I_o) (each channel) & photo finite &
  not clipped`` (clipped: any channel >= ``clip_level``, given for 8/16-bit photos);
- on reliable pixels ``A = L_o / I_o`` exactly (so ``relight(original) == photo``);
- elsewhere ``A`` is the median ``L_o / I_o`` of the reliable pixels of the same mesh part (the
  whole image's median if the part has none); for a clipped pixel ``A`` is at least the value
  its clipped photo implies (``max(L_o / I_o, part median)``);
- background pixels (no geometry) keep the photo;
- the *ratio map* returned on request is the regularised ``(I_r + d) / (I_o + d)`` with
  ``d = 1e-3 * median(I_o)`` (``1e-3`` when the original irradiance is zero everywhere):
  finite everywhere, 1 where neither lighting reaches, never clamped.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from .bake import Bake, point_light_internal, surface_from_gbuffer
from .errors import NumericalError
from .footprint import FrameFootprint, PixelRays, point_term_footprint, sun_term_footprint
from .geometry import Geometry
from .irradiance import Surface, combine, point_term, sun_term
from .lights import Lighting
from .raster import GBuffer
from .transport import Transport, combine_indirect
from .xla import jit

RELIABLE_REL = 1e-2
DELTA_REL = 1e-3
NON_FINITE_LIGHT = ("a light parameter is NaN or Inf (every ambient, direction, irradiance, angular diameter, "
                    "position and intensity must be finite)")
# per-sample arrays are stored padded to a multiple of PAD samples (invalid padding): XLA:CPU
# ran the shadow pass of an odd pixel count 4-7x slower (benchmarks/scaling.py, odd_n)
PAD = 16


class Relighter(eqx.Module):
    """Holds everything a frame does not change; ``relighter(lighting)`` relights the photo.

    All arrays are flattened over the ``N = H * W`` pixels, channels first (the layout XLA:CPU
    vectorises best), and stored padded to ``Np``, a multiple of :data:`PAD` (invalid samples:
    an odd pixel count made the shadow pass several times slower): ``albedo (3, Np)`` the
    estimate of albedo/pi, ``photo (3, Np)``, ``irradiance_o (3, Np)``, ``sky (Np,)``,
    ``samples`` the surface samples (:attr:`surf` is the same without the padding),
    ``reliable (N,)``, ``delta (3,)``; original lights' parameters and unit terms ``(S0, Np)``,
    ``(P0, Np)``. ``footprint`` (static) and ``rays``: the frame's footprint mode at a new
    light's shadow edges (:mod:`relightjax.footprint`; None: centre samples only).
    """

    albedo: Float[Array, "3 N"]
    photo: Float[Array, "3 N"]
    irradiance_o: Float[Array, "3 N"]
    reliable: Bool[Array, " N"]
    samples: Surface
    sky: Float[Array, " N"]
    delta: Float[Array, "3"]
    sun_direction_o: Float[Array, "S0 3"]
    sun_diameter_o: Float[Array, " S0"]
    sun_terms_o: Float[Array, "S0 N"]
    point_position_o: Float[Array, "P0 3"]
    point_terms_o: Float[Array, "P0 N"]
    geom: Geometry
    shape: tuple[int, int] = eqx.field(static=True)
    transport: "Transport | None" = None
    indirect_o: Float[Array, "L0 3 N"] | None = None
    rays: PixelRays | None = None
    footprint: FrameFootprint | None = eqx.field(static=True, default=None)
    point_radius_o: Float[Array, " P0"] | None = None

    @staticmethod
    def build(photo: Float[Array, "H W 3"], gb: GBuffer, geom: Geometry, baked: Bake,
              clip_level: float | None = None, photo_invalid: np.ndarray | None = None,
              surf: Surface | None = None, camera=None,
              footprint: FrameFootprint | None = None) -> "Relighter":
        """Build from the linear photo ``(H, W, 3)``, its G-buffer and the bake of ``I_o``.

        ``clip_level``: photo values at or above it (any channel) count as clipped (use ~0.99
        for 8/16-bit sources, None for HDR). ``photo_invalid (H, W)``: pixels known bad.
        ``surf``: the G-buffer's samples if already made (the bake's), else built here.
        ``camera`` and ``footprint``: the G-buffer's camera and the frame's footprint mode
        (:class:`~relightjax.footprint.FrameFootprint`; both needed for it, else centre samples).
        """
        H, W = gb.shape
        L = np.asarray(photo, np.float32).reshape(-1, 3)
        if L.shape[0] != H * W:
            raise ValueError(f"photo has {L.shape[0]} pixels, the G-buffer {H}x{W}")
        lo = baked.lighting
        r = Relighter.from_samples(
            L, surface_from_gbuffer(gb, geom) if surf is None else surf, np.asarray(gb.part).reshape(-1), geom, lo,
            np.asarray(baked.irradiance).reshape(-1, 3), np.asarray(baked.sky).reshape(-1),
            np.asarray(baked.sun_terms).reshape(lo.num_suns, H * W),
            np.asarray(baked.point_terms).reshape(lo.num_points, H * W), (H, W),
            clip_level=clip_level, photo_invalid=photo_invalid, indirect=baked.indirect)
        if footprint is None or camera is None:
            return r
        return dataclasses.replace(r, rays=PixelRays.of_camera(camera, geom), footprint=footprint)

    @staticmethod
    def from_samples(L, surf: Surface, part, geom: Geometry, lo: Lighting, Io, sky, sun_terms, point_terms,
                     shape, clip_level=None, photo_invalid=None, indirect=None) -> "Relighter":
        """Build from flattened samples (pixels, or the vertices of the per-vertex variant):
        ``L (N, 3)`` observed values, ``surf``, ``part (N,)``, baked ``Io (N, 3)``, ``sky (N,)``,
        ``sun_terms (S0, N)``, ``point_terms (P0, N)``; ``shape`` the output shape (prod = N);
        ``indirect``: the bake's :class:`~relightjax.transport.Indirect` light (``Io`` then
        includes it), or None for the paper's direct model."""
        L = np.asarray(L, np.float32)
        Io = np.asarray(Io, np.float32)
        valid = np.asarray(surf.valid)
        part = np.asarray(part)
        med = np.median(Io[valid], axis=0) if valid.any() else np.ones(3, np.float32)
        # a channel that is black everywhere falls back to the largest I_o, and an all-black
        # original to 1: d = 1e-3 * 1e-30 let the ratio map overflow to Inf for I_r > 3.4e5
        top = float(np.max(Io)) if Io.size else 0.0
        med = np.where(med > 0, med, top if top > 0 else 1.0).astype(np.float32)
        finite = np.all(np.isfinite(L), -1)
        if photo_invalid is not None:
            finite &= ~np.asarray(photo_invalid, bool).reshape(-1)
        Lf = np.where(finite[:, None], L, 0.0).astype(np.float32)
        clipped = np.zeros_like(valid) if clip_level is None else np.any(Lf >= clip_level, -1)
        lit = np.all(Io >= RELIABLE_REL * med, -1)
        reliable = valid & lit & finite & ~clipped
        A = np.zeros_like(Lf)
        A[reliable] = Lf[reliable] / Io[reliable]
        glob = np.median(A[reliable], axis=0) if reliable.any() else np.zeros(3, np.float32)
        fallback = np.broadcast_to(glob, A.shape).copy()
        for p in np.unique(part[valid]):
            sel = reliable & (part == p)
            if sel.any():
                fallback[part == p] = np.median(A[sel], axis=0)
        unrel = valid & ~reliable
        A[unrel] = fallback[unrel]
        clip_px = valid & clipped & finite
        A[clip_px] = np.maximum(Lf[clip_px] / np.maximum(Io[clip_px], RELIABLE_REL * med), fallback[clip_px])
        k = (-surf.size) % PAD
        pad = lambda a, v=0: jnp.pad(jnp.asarray(a), [(0, 0)] * (np.ndim(a) - 1) + [(0, k)], constant_values=v)
        transport = None if indirect is None else indirect.transport
        if transport is not None and k:
            transport = eqx.tree_at(lambda t: (t.up_idx, t.up_w), transport,
                                    (pad(transport.up_idx), pad(transport.up_w)))
        return Relighter(
            albedo=pad(A.T), photo=pad(Lf.T), irradiance_o=pad(Io.T),
            reliable=jnp.asarray(reliable), samples=surf.padded(k), sky=pad(np.asarray(sky, np.float32)),
            delta=jnp.asarray(DELTA_REL * med),
            sun_direction_o=lo.sun_direction, sun_diameter_o=lo.sun_angular_diameter_deg,
            sun_terms_o=pad(np.asarray(sun_terms, np.float32)), point_position_o=lo.point_position,
            point_terms_o=pad(np.asarray(point_terms, np.float32)), geom=geom, shape=tuple(shape),
            transport=transport, indirect_o=None if indirect is None else pad(indirect.terms),
            point_radius_o=lo.point_radius)

    @property
    def num_samples(self) -> int:
        """``N``, the samples (pixels) without the padding."""
        return int(self.reliable.shape[0])

    @property
    def surf(self) -> Surface:
        """The surface samples, ``N`` of them (the stored :attr:`samples` without the padding)."""
        return self.samples.unpadded(self.num_samples)

    def __call__(self, lighting: Lighting, return_aux: bool = False):
        """Relit image ``(H, W, 3)`` float32 linear; with ``return_aux`` also a dict with
        ``irradiance (H, W, 3)`` (``I_r``), ``ratio (H, W, 3)``, ``reliable (H, W)`` and the
        footprint counts of :meth:`irradiance_stats`.

        A non-finite light parameter raises :class:`~relightjax.errors.NumericalError` (inside a
        caller's own jit/vmap/grad, JAX's runtime error carries the same sentence)."""
        return _checked(_relight, self, lighting, return_aux)

    def irradiance(self, lighting: Lighting) -> Float[Array, "3 N"]:
        """``I_r`` at every pixel, ``(3, N)``, reusing the cached terms of unchanged lights.
        (:meth:`irradiance_padded` is the same over the ``Np`` stored samples.)"""
        return self.irradiance_padded(lighting)[:, :self.num_samples]

    def irradiance_padded(self, lighting: Lighting) -> Float[Array, "3 Np"]:
        """:meth:`irradiance` over the ``Np`` stored (padded) samples.

        A non-finite light parameter (NaN or Inf in any field of ``lighting``) is an error
        (:class:`~relightjax.errors.NumericalError`; inside a caller's own jit, JAX's runtime error
        with the same sentence), whatever the original lighting: it neither reaches the image as
        NaN nor silently contributes nothing."""
        return self.irradiance_stats(lighting)[0]

    def irradiance_stats(self, lighting: Lighting):
        """``(I_r (3, Np), stats)``: :meth:`irradiance_padded` and the footprint mode's counts,
        ``footprint_pixels`` (pixel x light refinements) and ``footprint_overflow`` (edge pixels
        left at their centre sample, beyond the static budget); both 0 with the mode off.
        Compiled once per Relighter layout and lighting structure, as the frame is (called op by
        op, the lights' ``lax.cond`` each compiled as a program of its own)."""
        return _checked(_irradiance_stats, self, lighting)

    def _irradiance_stats(self, lighting: Lighting):
        lighting = check_finite(lighting)
        s = self.samples

        N = s.size
        none = jnp.zeros((), jnp.int32)
        zero = lambda: (jnp.zeros((N,), jnp.float32), none, none)
        fp, shape, rays = self.footprint, self.shape, self.rays
        on = fp is not None and rays is not None and s.size >= shape[0] * shape[1] > 0

        def new_sun(d, a):
            if on:
                return sun_term_footprint(s, d, a, self.geom, shape, rays, fp)
            return sun_term(s, d, self.geom), none, none

        def new_point(pi, radius):
            if on:
                return point_term_footprint(s, pi, self.geom, shape, rays, fp, radius)
            return point_term(s, pi, self.geom), none, none

        # every new light's term comes out of a lax.cond: XLA:CPU never fuses a cond's result
        # into its consumer, while a plain term was fused into the (H, W, 3) output and its whole
        # shadow loop recomputed per colour channel (a new point light's frame took 6x its
        # shadow test; optimization_barrier is dropped before fusion on the CPU). Where no
        # original light can match, the predicate (finite parameters) is always true once
        # check_finite has passed: the cond is there for the fusion, not as a second rule.
        def sun(d, a):
            if self.sun_direction_o.shape[0] == 0:
                return jax.lax.cond(jnp.all(jnp.isfinite(d)), lambda: new_sun(d, a), zero)
            same = jnp.all(self.sun_direction_o == d, -1) & (self.sun_diameter_o == a)
            k = jnp.argmax(same)
            return jax.lax.cond(jnp.any(same), lambda: (self.sun_terms_o[k], none, none), lambda: new_sun(d, a))

        def point(j):
            p = lighting.point_position[j]
            pi = point_light_internal(self.geom, lighting, j)
            # a lamp's radius (None: hard point lights) softens its shadow edges in the footprint
            # mode; a light matches an original one only with the same radius
            radius = None if lighting.point_radius is None else lighting.point_radius[j] / jnp.float32(self.geom.scale)
            if self.point_position_o.shape[0] == 0:
                return jax.lax.cond(jnp.all(jnp.isfinite(pi)), lambda: new_point(pi, radius), zero)
            r_o = jnp.zeros(self.point_position_o.shape[0]) if self.point_radius_o is None else self.point_radius_o
            r = jnp.zeros(()) if lighting.point_radius is None else lighting.point_radius[j]
            same = jnp.all(self.point_position_o == p, -1) & (r_o == r)
            k = jnp.argmax(same)
            return jax.lax.cond(jnp.any(same), lambda: (self.point_terms_o[k], none, none),
                                lambda: new_point(pi, radius))

        # a static loop over the (few) lights: outside vmap each lax.cond really skips the
        # shadow test of a light that matches a baked one
        st = [sun(lighting.sun_direction[i], lighting.sun_angular_diameter_deg[i]) for i in range(lighting.num_suns)]
        pt = [point(j) for j in range(lighting.num_points)]
        stats = {"footprint_pixels": sum((x[1] for x in st + pt), none),
                 "footprint_overflow": sum((x[2] for x in st + pt), none)}
        st = jnp.stack([x[0] for x in st]) if st else jnp.zeros((0, N), jnp.float32)
        pt = jnp.stack([x[0] for x in pt]) if pt else jnp.zeros((0, N), jnp.float32)
        direct = combine(lighting.ambient, self.sky, lighting.sun_irradiance, st, lighting.point_intensity, pt)
        if self.transport is None:
            return direct, stats
        return direct + self._indirect(lighting), stats

    def indirect_irradiance(self, lighting: Lighting) -> Float[Array, "3 N"]:
        """The indirect part of :meth:`irradiance`, ``(3, N)``: the transport's multi-bounce
        irradiance at the pixels under ``lighting`` (zeros without a transport, the paper's
        direct model). ``irradiance(l) - indirect_irradiance(l)`` is the direct part. Compiled,
        as :meth:`irradiance_stats` is."""
        return _checked(_indirect_irradiance, self, lighting)

    def _indirect_irradiance(self, lighting: Lighting) -> Float[Array, "3 N"]:
        lighting = check_finite(lighting)
        if self.transport is None:
            return jnp.zeros((3, self.num_samples), jnp.float32)
        return self._indirect(lighting)[:, :self.num_samples]

    def _indirect(self, lighting: Lighting) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels: the cached unit terms of lights that match an
        original one (and the ambient, whose geometry never changes) re-weighted by their new
        RGB, plus one pass of the transport for the direct light of the others at the patches'
        sub-samples."""
        tr, s = self.transport, self.transport.samples
        M = tr.num_samples
        S0, P0 = self.sun_direction_o.shape[0], self.point_position_o.shape[0]
        L0 = 1 + S0 + P0
        W = [lighting.ambient] + [jnp.zeros(3, jnp.float32)] * (L0 - 1)
        new = jnp.zeros((3, M), jnp.float32)
        zero = lambda: jnp.zeros((M,), jnp.float32)
        any_new = jnp.zeros((), bool)

        def light(same, k0, rgb, finite, term_fn):
            """A cached original light (the first that matches) takes ``rgb`` as its weight;
            another adds its direct light at the sub-samples to the transport's input."""
            nonlocal new, any_new
            hit = jnp.zeros((), bool)
            if same is not None:
                hit = jnp.any(same)
                first = same & (jnp.cumsum(same) == 1)
                for k in range(same.shape[0]):
                    W[k0 + k] = W[k0 + k] + jnp.where(first[k], rgb, 0.0)
            ok = ~hit & finite
            term = jax.lax.cond(ok, term_fn, zero)
            new = new + rgb[:, None] * term[None, :]
            any_new = any_new | ok

        for i in range(lighting.num_suns):
            d, a = lighting.sun_direction[i], lighting.sun_angular_diameter_deg[i]
            same = (jnp.all(self.sun_direction_o == d, -1) & (self.sun_diameter_o == a)) if S0 else None
            light(same, 1, lighting.sun_irradiance[i], jnp.all(jnp.isfinite(d)), lambda: sun_term(s, d, self.geom))
        for j in range(lighting.num_points):
            p = lighting.point_position[j]
            pi = point_light_internal(self.geom, lighting, j)
            same = jnp.all(self.point_position_o == p, -1) if P0 else None
            # the closed-part cull at the sub-samples: 0.72-0.74x the query's time on the 10k
            # spheres (benchmarks); it can differ from brute force only at grazing samples
            # (n.l ~ 0.01, 2 of 540k pixels at 102k triangles), which here feed a mean over 36
            # rays and a patch, so it is on here and off for the pixels (accel.POINT_CLOSED_CULL)
            light(same, 1 + S0, lighting.point_intensity[j], jnp.all(jnp.isfinite(pi)),
                  lambda: point_term(s, pi, self.geom, closed_cull=True))
        E = combine_indirect(jnp.stack(W), self.indirect_o)
        if lighting.num_suns + lighting.num_points == 0:
            return E
        return E + jax.lax.cond(any_new, lambda: tr.indirect(new), lambda: jnp.zeros((3, self.samples.size), jnp.float32))


def check_finite(lighting: Lighting) -> Lighting:
    """``lighting`` with an ``eqx.error_if`` on its parameters: a NaN or Inf anywhere raises
    when the computation runs (jit, vmap and grad keep working); use the returned lighting."""
    leaves = jax.tree.leaves(lighting)
    bad = jnp.zeros((), bool)
    for x in leaves:
        bad = bad | ~jnp.all(jnp.isfinite(x))
    return eqx.error_if(lighting, bad, NON_FINITE_LIGHT)


# plain jax.jit (the Relighter and Lighting are pytrees with their static parts marked): with
# eqx.filter_jit, XLA:CPU wrote the (H, W, 3) output through a transposed layout and an extra
# copy, 3x the intensity-only frame time at 1 MP (benchmarks/peers.py measures both)
@jit(static_argnames=("return_aux",))
def _relight(r: Relighter, lighting: Lighting, return_aux: bool):
    H, W = r.shape
    img = lambda x: jnp.moveaxis(x[:, :H * W].reshape(3, H, W), 0, -1)  # (3, Np) -> (H, W, 3), fused
    Ir, stats = r._irradiance_stats(lighting)
    relit = jnp.where(r.samples.valid[None, :], r.albedo * Ir, r.photo)
    if not return_aux:
        return img(relit)
    d = r.delta[:, None]
    ratio = jnp.where(r.samples.valid[None, :], (Ir + d) / (r.irradiance_o + d), 1.0)
    aux = {"irradiance": img(Ir), "ratio": img(ratio), "reliable": r.reliable.reshape(H, W), **stats}
    return img(relit), aux


_irradiance_stats = jit(Relighter._irradiance_stats)
_indirect_irradiance = jit(Relighter._indirect_irradiance)


def _checked(fn, *args):
    """``fn(*args)``, a non-finite light parameter raised as :class:`NumericalError` (plain
    jax.jit reports the eqx.error_if of check_finite as an INTERNAL callback error)."""
    try:
        return fn(*args)
    except (RuntimeError, ValueError) as e:
        if NON_FINITE_LIGHT in str(e):
            raise NumericalError(NON_FINITE_LIGHT) from None
        raise
