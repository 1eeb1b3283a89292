"""Irradiance at surface points (the paper's equation for a Lambertian scene), pure JAX.

``I(p) = I_a * sky(p) + sum_i E_i max(0, n.s_i) V_i(p) + sum_j I_j max(0, n.l_j) V_j(p) / r_j^2``

with ``sky(p)`` the cosine-weighted fraction of the sky the point sees (1 on an unoccluded
surface; the paper's constant ambient is ``sky = 1``), ``V`` the shadow-ray visibility of
:mod:`relightjax.shadow`, sun directions ``s`` and point-light offsets ``l`` unit vectors, and
``r`` in world units. Every function takes the points of one image (flattened, ``N``) in the
geometry's internal frame; per-light terms are *unit* terms (the factor multiplying the
light's RGB), so a change of intensity or colour only re-weights them. Lights are batched with
``jax.vmap`` over their own axis.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .geometry import Geometry
from .sampling import fibonacci_sphere, tangent_frame

if TYPE_CHECKING:
    from .accel import ShadowIndex
from .xla import jit
from .shadow import occluded_directional_soa, occluded_toward_point_soa, offset_points_soa


# Sample counts up to BUCKET_MAX are padded to the next power of two (at least BUCKET_MIN) where
# the work is per sample (:meth:`Surface.from_points`, :func:`~relightjax.bake.bake_surface`), so
# the many small counts of one run (footprint sub-pixels, per-vertex levels, scaled images)
# share compiled programs: the tiny accuracy run compiled soft_sun_term at 7 counts for 53 s.
# Larger counts (whole images) stay as they are: padding would cost memory and a count repeats.
BUCKET_MIN = 4096
BUCKET_MAX = 1 << 18


def bucket_size(n: int) -> int:
    """The padded length for ``n`` per-sample items: ``n`` itself above :data:`BUCKET_MAX`, else
    the next power of two, at least :data:`BUCKET_MIN` (``n = 0`` stays 0)."""
    if n <= 0 or n > BUCKET_MAX:
        return n
    return max(BUCKET_MIN, 1 << (n - 1).bit_length())


def pad_host(a: np.ndarray, k: int, value) -> np.ndarray:
    """``a`` followed by ``k`` entries of ``value`` along its last axis (numpy)."""
    if k == 0:
        return a
    return np.concatenate([a, np.full(a.shape[:-1] + (k,), value, a.dtype)], -1)


class Surface(eqx.Module):
    """Flattened surface samples: what a G-buffer (or the vertices of a mesh) gives.

    Structure of arrays (XLA:CPU vectorises ``(3, N)`` about 4x better than ``(N, 3)``):
    ``position (3, N)`` internal frame, already offset off the surface for shadow rays;
    ``normal (3, N)`` unit, facing the viewer; ``tri (N,)`` own triangle (skipped by shadow
    rays, -1 for none); ``valid (N,)`` bool. Build from ``(N, 3)`` data with :meth:`from_points`.
    ``index``: an optional :class:`~relightjax.accel.ShadowIndex` of these samples; when present
    the directional shadow rays (sun, sky) use it instead of the brute-force pass (same
    results; see :meth:`with_index`).
    """

    position: Float[Array, "3 N"]
    normal: Float[Array, "3 N"]
    tri: Int[Array, " N"]
    valid: Bool[Array, " N"]
    index: "ShadowIndex | None" = None

    @staticmethod
    def from_points(position: Float[Array, "N 3"], normal: Float[Array, "N 3"], tri=None, valid=None,
                    offset: bool = True, geom: Geometry | None = None) -> "Surface":
        """From ``(N, 3)`` positions (internal frame) and unit normals; offsets the positions
        off the surface for shadow rays unless ``offset=False``
        (:func:`~relightjax.shadow.offset_points_soa`: with ``geom`` and ``tri`` each sample is
        snapped onto its own triangle's plane first and the offset is local to it).

        Concrete inputs are laid out on the host and the offset runs at :func:`bucket_size` samples
        (zero-padded, cut back to ``N``): sample counts of one bucket share one compiled program."""
        if any(isinstance(a, jax.core.Tracer) for a in (position, normal, tri, valid)):
            p = jnp.asarray(position, jnp.float32).T
            n = jnp.asarray(normal, jnp.float32).T
            N = p.shape[1]
            tri = jnp.full((N,), -1, jnp.int32) if tri is None else jnp.asarray(tri, jnp.int32)
            valid = jnp.ones((N,), bool) if valid is None else jnp.asarray(valid, bool)
            return Surface(position=offset_points_soa(p, n, tri, geom) if offset else p, normal=n, tri=tri,
                           valid=valid)
        p = np.ascontiguousarray(np.asarray(position, np.float32).reshape(-1, 3).T)
        n = np.ascontiguousarray(np.asarray(normal, np.float32).reshape(-1, 3).T)
        N = p.shape[1]
        t = np.full((N,), -1, np.int32) if tri is None else np.asarray(tri, np.int32).reshape(N)
        v = np.ones((N,), bool) if valid is None else np.asarray(valid, bool).reshape(N)
        if offset:
            k = bucket_size(N) - N
            pp, nn, tt = (pad_host(a, k, x) for a, x in ((p, 0.0), (n, 0.0), (t, -1)))
            p = np.asarray(offset_points_soa(*jax.device_put((pp, nn, tt)), geom))[:, :N]
        # device_put, not jnp.asarray: the latter compiles a program per shape (lax.stage)
        return Surface(*jax.device_put((p, n, t, v)))

    @property
    def size(self) -> int:
        return int(self.tri.shape[0])

    def padded(self, k: int) -> "Surface":
        """These samples followed by ``k`` invalid ones (its index, if any, maps them to a slot
        that never reports a hit): how the :class:`~relightjax.relight.Relighter` stores them, a
        multiple of 16 long (XLA:CPU ran the shadow loops of an odd count several times slower)."""
        if k == 0:
            return self
        if any(isinstance(a, jax.core.Tracer) for a in (self.position, self.normal, self.tri, self.valid)):
            pad = lambda a, v: jnp.concatenate([a, jnp.full(a.shape[:-1] + (k,), v, a.dtype)], -1)
        else:  # on the host: no program compiled per sample count
            pad = lambda a, v: jax.device_put(pad_host(np.asarray(a), k, v))
        index = None
        if self.index is not None:
            from .accel import pad_index

            index = pad_index(self.index, k)
        return Surface(position=pad(self.position, 0.0), normal=pad(self.normal, 0.0), tri=pad(self.tri, -1),
                       valid=pad(self.valid, False), index=index)

    def unpadded(self, n: int) -> "Surface":
        """The first ``n`` samples (undoes :meth:`padded`)."""
        if n == self.size:
            return self
        index = None if self.index is None else eqx.tree_at(lambda i: i.inv, self.index, self.index.inv[:n])
        return Surface(position=self.position[:, :n], normal=self.normal[:, :n], tri=self.tri[:n],
                       valid=self.valid[:n], index=index)

    def with_index(self, geom: Geometry, shape: tuple[int, int] | None = None, force: bool | None = None) -> "Surface":
        """This surface with a :class:`~relightjax.accel.ShadowIndex` against ``geom`` attached.

        ``force=None`` attaches it only for meshes of at least
        :data:`~relightjax.accel.MIN_TRIANGLES` triangles (below that the fused brute-force
        pass is faster); ``True``/``False`` always/never. ``shape (H, W)``: the samples are an
        image in row-major order (packets become screen tiles).
        """
        from .accel import MIN_TRIANGLES, build_index

        use = geom.num_triangles >= MIN_TRIANGLES if force is None else bool(force)
        idx = build_index(self, geom, shape) if use else None
        return Surface(position=self.position, normal=self.normal, tri=self.tri, valid=self.valid, index=idx)


def _dot3(n, d):
    return n[0] * d[0] + n[1] * d[1] + n[2] * d[2]


def sun_term(surf: Surface, direction: Float[Array, "3"], geom: Geometry, shadows: bool = True) -> Float[Array, " N"]:
    """Unit irradiance ``max(0, n.s) V`` from one directional light; ``direction`` unit."""
    cos = jnp.maximum(_dot3(surf.normal, direction), 0.0)
    if not shadows:
        return jnp.where(surf.valid, cos, 0.0)
    occ = _occluded_directional(surf, direction, geom)
    return jnp.where(surf.valid & ~occ, cos, 0.0)


# one compiled sun term for every host-side caller (the light fit, its diagnostics, the crude
# estimate): separate jit wrappers of the same function compile the same program once each
sun_term_jit = jit(sun_term, static_argnames=("shadows",))


def _occluded_directional(surf: Surface, direction, geom: Geometry):
    if surf.index is not None:
        from .accel import occluded_directional_indexed

        # the index skips samples facing away (callers weight by max(0, n.d) = 0 there)
        return occluded_directional_indexed(surf.index, direction)
    active = surf.valid & (_dot3(surf.normal, direction) > 0)
    return occluded_directional_soa(surf.position, direction, geom, surf.tri, active)


def point_term(surf: Surface, position: Float[Array, "3"], geom: Geometry, shadows: bool = True,
               closed_cull: bool | None = None) -> Float[Array, " N"]:
    """Unit irradiance ``max(0, n.l) V / r^2`` (r in world units) from one point light.

    ``position`` is in the internal frame. A light on or inside a surface (r -> 0) is bounded
    by a distance floor of 1e-6 of the scene radius instead of turning into Inf.
    ``closed_cull``: the shadow index's closed-part cull for this query (None: the default,
    :data:`~relightjax.accel.POINT_CLOSED_CULL`; ignored without an index).
    """
    lx, ly, lz = (position[k] - surf.position[k] for k in range(3))
    r2 = jnp.maximum(lx * lx + ly * ly + lz * lz, 1e-12)
    cos = jnp.maximum(_dot3(surf.normal, (lx, ly, lz)), 0.0) * jax.lax.rsqrt(r2)
    val = cos / (r2 * jnp.float32(geom.scale) ** 2)
    if shadows:
        if surf.index is not None:
            from .accel import occluded_toward_point_indexed

            occ = occluded_toward_point_indexed(surf.index, position, closed_cull=closed_cull)
        else:
            occ = occluded_toward_point_soa(surf.position, position, geom, surf.tri)
        val = jnp.where(occ, 0.0, val)
    return jnp.where(surf.valid, val, 0.0)


def sun_cone_samples(direction, angular_diameter_deg: float, n: int, seed: int) -> np.ndarray:
    """``n`` directions (n, 3) uniformly covering the sun's disc, stratified and jittered.

    Uniform in solid angle over the spherical cap of half-angle ``angular_diameter_deg / 2``
    around ``direction``; ``n = 1`` or a zero diameter gives the centre direction alone.
    """
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    half = math.radians(float(angular_diameter_deg)) / 2
    if n <= 1 or half <= 0:
        return d[None].astype(np.float32)
    rng = np.random.default_rng(seed)
    m = int(math.ceil(math.sqrt(n)))
    i, j = np.divmod(np.arange(m * m), m)
    u = (i + rng.random(m * m)) / m
    v = (j + rng.random(m * m)) / m
    sel = rng.permutation(m * m)[:n]
    u, v = u[sel], v[sel]
    cos_t = 1 - u * (1 - math.cos(half))
    sin_t = np.sqrt(np.maximum(0, 1 - cos_t**2))
    phi = 2 * math.pi * v
    t1, t2 = tangent_frame(d)
    out = (cos_t[:, None] * d + sin_t[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2))
    return out.astype(np.float32)


def sphere_directions(n: int, seed: int) -> np.ndarray:
    """``n`` unit directions (n, 3) evenly spread on the sphere: a Fibonacci lattice under a
    random rotation (seeded), so every bake with the same seed sees the same sky samples."""
    P = fibonacci_sphere(n)
    q = np.random.default_rng(seed).normal(size=(3, 3))
    Q, _ = np.linalg.qr(q)
    return (P @ Q.T).astype(np.float32)


def soft_sun_term(surf: Surface, dirs: Float[Array, "K 3"], geom: Geometry) -> Float[Array, " N"]:
    """Mean of :func:`sun_term` over sample directions of the sun's disc (penumbrae).

    A ``lax.scan`` summing the samples keeps memory at one sample's worth (``lax.map`` stacked
    all ``K`` terms before the mean, ``K x N`` floats, and ran 2x slower per sample); the sum is
    compensated (Kahan), so 1024 float32 samples stay within ~1 ulp of the exact mean.
    """
    def body(carry, s):
        acc, comp = carry
        y = sun_term(surf, s, geom) - comp
        t = acc + y
        return (t, (t - acc) - y), None

    z = jnp.zeros((surf.size,), surf.position.dtype)
    (acc, _), _ = jax.lax.scan(body, (z, z), dirs)
    return acc / dirs.shape[0]


def sky_visibility(surf: Surface, dirs: Float[Array, "K 3"], geom: Geometry) -> Float[Array, " N"]:
    """Cosine-weighted fraction of the sky visible from each point, in [0, 1].

    ``sum_k max(0, n.w_k) V(w_k) / sum_k max(0, n.w_k)`` over directions spread on the sphere:
    exactly 1 for an unoccluded surface whatever the sample count, and it converges to
    ``(1/pi) int V cos dw`` (a uniform sky's occlusion, the quantity Mitsuba's constant emitter
    integrates).
    """
    def one(w):
        cos = jnp.maximum(_dot3(surf.normal, w), 0.0)
        occ = _occluded_directional(surf, w, geom)
        return jnp.stack([jnp.where(occ, 0.0, cos), cos])

    def body(acc, w):
        return acc + one(w), None

    acc, _ = jax.lax.scan(body, jnp.zeros((2, surf.size), surf.position.dtype), dirs)
    return jnp.where(surf.valid & (acc[1] > 0), acc[0] / jnp.where(acc[1] > 0, acc[1], 1.0), 0.0)


def combine(ambient: Float[Array, "3"], sky: Float[Array, " N"],
            sun_rgb: Float[Array, "S 3"], sun_terms: Float[Array, "S N"],
            point_rgb: Float[Array, "P 3"], point_terms: Float[Array, "P N"]) -> Float[Array, "3 N"]:
    """RGB irradiance from unit terms: ``I_a sky + sum E_i G_i + sum I_j H_j``, shape (3, N)
    (channels first, like every per-frame array)."""
    out = ambient[:, None] * sky[None, :]
    for i in range(sun_terms.shape[0]):  # few lights: unrolled multiply-adds fuse into one pass
        out = out + sun_rgb[i][:, None] * sun_terms[i][None, :]
    for j in range(point_terms.shape[0]):
        out = out + point_rgb[j][:, None] * point_terms[j][None, :]
    return out
