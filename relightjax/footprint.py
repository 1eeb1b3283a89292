"""Per-frame pixel footprint at a moved light's shadow edges (issue 12), pure JAX, inside the frame.

A camera pixel integrates the irradiance over its footprint; a frame samples each new light at
the pixel centre. Where that centre sample is not representative - the light's shadow edge
crosses the pixel, or the pixel lies in a soft light's penumbra - this module replaces the
centre term by the mean of ``k`` sub-samples:

- *mask* (jitted, per light): pixels that face the light and whose centre visibility differs
  from a 4-neighbour's that also faces it; for a soft light (sun with ``angular_diameter_deg >
  0``, a point light with ``radius > 0``) the mask is widened by
  :attr:`FrameFootprint.penumbra_px` pixels (the penumbra around the hard edge of the centre
  direction);
- *static budget*: at most ``1 / budget`` of the image's 4x4 tiles per light, those holding
  edge pixels, picked with a fixed-size compaction (``jnp.nonzero(size=K)`` over the tiles,
  raster order; over the pixels it cost half a demo frame) and processed in chunks while any
  are left (the work follows the edges found); edge pixels in tiles beyond the budget keep
  their centre sample and are counted (``overflow``);
- *sub-samples*: ``k = m x m`` sub-pixel rays (offset from the centre ray by the pinhole's
  derivative: with lens distortion the sub-pixel spacing is off by the distortion's local
  Jacobian, a few percent for usual lenses) intersected with the plane of the
  centre sample's own triangle, so they keep its normal and own triangle; for a soft sun
  sub-sample ``j`` also takes its own direction on the disc (stratified, uniform in solid
  angle), so the mean integrates the pixel's box filter and the sun's disc together; for a
  spherical lamp sub-sample ``j`` aims at the lamp's point ``j`` (:mod:`relightjax.lamp`: the
  bake's shadow model, a cosine-weighted lit fraction of the lamp's disc);
- *shadow rays*: brute force for small meshes; with a :class:`~relightjax.accel.ShadowIndex`
  the sub-samples are packed into packets of their own (the selected pixels sorted by their
  screen tile, :func:`subsample_index`) against the index's triangle blocks, never points x
  triangles.

The cached path of a light that did not move is not touched, so relighting with the original
lighting still returns the photo.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .geometry import Geometry
from .irradiance import Surface, point_term, sun_term
from .lamp import frame_lamp_points, lamp_finish, lamp_parts
from .shadow import orthonormal_basis

CHUNK = 1024  # pixels per pass of the sub-sample loop (rounded to the index's packets)
TILE = 4  # the compaction's tiles: TILE x TILE pixels


@dataclasses.dataclass(frozen=True)
class FrameFootprint:
    """The frame's footprint mode. ``samples``: sub-samples per refined pixel, a square
    (4 = 2x2); ``budget``: at most ``1 / budget`` of the 4x4 tiles refined per new light;
    ``penumbra_px``: a soft light's edge mask widened by this many pixels; ``seed``: the
    sub-pixel/disc pairing."""

    samples: int = 4
    budget: int = 16
    penumbra_px: int = 2
    seed: int = 0

    def __post_init__(self):
        m = int(round(math.sqrt(self.samples)))
        if self.samples < 1 or m * m != self.samples:
            raise ValueError(f"frame footprint samples must be a square (1, 4, 9, 16, ...), got {self.samples}")
        if self.budget < 1 or self.penumbra_px < 0:
            raise ValueError(f"frame footprint budget must be >= 1 and penumbra_px >= 0, got "
                             f"{self.budget} and {self.penumbra_px}")

    def strata(self) -> tuple[np.ndarray, np.ndarray]:
        """Sub-pixel offsets ``(k, 2)`` (du, dv in pixels, an ``m x m`` grid of cell centres) and
        disc strata ``(k, 2)`` in [0, 1)^2 (cell centres of an ``m x m`` grid, paired with the
        sub-pixels through a seeded permutation so position and direction do not correlate)."""
        m = int(round(math.sqrt(self.samples)))
        j, i = np.divmod(np.arange(m * m), m)
        grid = np.stack([(i + 0.5) / m, (j + 0.5) / m], 1)
        perm = np.random.default_rng(self.seed).permutation(m * m)
        return (grid - 0.5).astype(np.float32), grid[perm].astype(np.float32)


class PixelRays(eqx.Module):
    """What a sub-pixel ray needs, in the geometry's internal frame: ``origin (3,)`` the camera
    centre; ``gx, gy (3,)`` the change of the ray direction scaled to camera depth 1 per pixel
    step in ``u`` and ``v`` (``R^T K^-1 e_x``, ``R^T K^-1 e_y``); ``axis (3,)`` the optical
    axis (camera depth = ``axis . (p - origin)``)."""

    origin: Float[Array, "3"]
    gx: Float[Array, "3"]
    gy: Float[Array, "3"]
    axis: Float[Array, "3"]

    @staticmethod
    def of_camera(camera, geom: Geometry) -> "PixelRays":
        Kinv = np.linalg.inv(np.asarray(camera.K, np.float64))
        R = np.asarray(camera.R, np.float64)
        o = (np.asarray(camera.center, np.float64) - np.asarray(geom.centre, np.float64)) / float(geom.scale)
        f = lambda v: jnp.asarray(np.asarray(v, np.float32))
        return PixelRays(origin=f(o), gx=f(R.T @ Kinv[:, 0]), gy=f(R.T @ Kinv[:, 1]), axis=f(R[2]))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def subpixel_positions(p: Float[Array, "3 K"], n: Float[Array, "3 K"], rays: PixelRays,
                       offsets: np.ndarray) -> Float[Array, "k 3 K"]:
    """Points where the rays through pixel offsets ``offsets (k, 2)`` (du, dv) of the pixels
    whose centre samples are ``p (3, K)`` meet those samples' planes (normal ``n (3, K)``).

    Relative to ``p`` (no large camera coordinates): with ``r0 = p - o`` of depth ``z`` and
    ``delta = du gx + dv gy``, the sub-ray ``o + t (r0 + z delta)`` meets the plane at
    ``t = n.r0 / (n.r0 + z n.delta)``, i.e. ``q = p + (t - 1) r0 + t z delta``. A grazing
    plane (``t`` not in (0, 4)) keeps the centre sample."""
    r0 = p - rays.origin[:, None]
    z = _dot(rays.axis, r0)
    nr0 = _dot(n, r0)
    out = []
    for du, dv in np.asarray(offsets, np.float64):
        delta = float(du) * rays.gx + float(dv) * rays.gy
        den = nr0 + z * _dot(n, delta)
        t = nr0 / jnp.where(den != 0, den, 1.0)
        ok = (den != 0) & (t > 0) & (t < 4)
        q = p + (t - 1) * r0 + (t * z) * delta[:, None]
        out.append(jnp.where(ok, q, p))
    return jnp.stack(out)


def disc_directions(direction: Float[Array, "3"], diameter_deg, uv: np.ndarray) -> Float[Array, "k 3"]:
    """Directions on a sun's disc (half-angle ``diameter_deg / 2`` around unit ``direction``),
    uniform in solid angle, one per stratum ``uv (k, 2)`` in [0, 1)^2 - the same map as
    :func:`~relightjax.irradiance.sun_cone_samples`, traced (the frame's sun moves)."""
    half = jnp.deg2rad(diameter_deg) / 2
    u, v = jnp.asarray(uv[:, 0]), jnp.asarray(uv[:, 1])
    cos_t = 1 - u * (1 - jnp.cos(half))
    sin_t = jnp.sqrt(jnp.maximum(0.0, 1 - cos_t * cos_t))
    phi = 2 * jnp.pi * v
    e1, e2 = orthonormal_basis(direction)
    return (cos_t[:, None] * direction[None] + sin_t[:, None] * (jnp.cos(phi)[:, None] * e1[None]
                                                                 + jnp.sin(phi)[:, None] * e2[None]))


def edge_mask(term: Float[Array, " Np"], facing: Bool[Array, " Np"], shape: tuple[int, int],
              widen) -> Bool[Array, " Np"]:
    """Pixels ``(Np,)`` (image of ``shape``, then padding) that face the light and whose lit
    state (``term > 0``) differs from a facing 4-neighbour's, dilated ``widen`` times (a traced
    count) by a 3x3 box and kept where facing."""
    H, W = shape
    N = H * W
    f = facing[:N].reshape(H, W)
    lit = (term[:N] > 0).reshape(H, W)
    fp = jnp.pad(f, 1)
    lp = jnp.pad(lit, 1)
    edge = jnp.zeros((H, W), bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        fn = fp[dy:dy + H, dx:dx + W]
        ln = lp[dy:dy + H, dx:dx + W]
        edge = edge | (fn & (ln != lit))
    edge = edge & f

    def grow(_, m):  # a 3x3 dilation as shifted ORs (reduce_window ran ~10x slower on the CPU)
        p = jnp.pad(m, 1)
        rows = p[:-2] | p[1:-1] | p[2:]
        return rows[:, :-2] | rows[:, 1:-1] | rows[:, 2:]

    edge = jax.lax.fori_loop(0, widen, grow, edge) & f
    return jnp.pad(edge.reshape(-1), (0, term.shape[0] - N))


def _spheres(pos: Float[Array, "3 G P"], valid: Bool[Array, "G P"]) -> Float[Array, "4 G"]:
    """Bounding spheres of packets (box centre, farthest valid point, widened like the index's
    own, :data:`~relightjax.accel.BOX_SLACK`); radius -1 for a packet without valid samples."""
    from .accel import BOX_SLACK

    inf = jnp.float32(jnp.inf)
    lo = jnp.min(jnp.where(valid[None], pos, inf), -1)
    hi = jnp.max(jnp.where(valid[None], pos, -inf), -1)
    any_ = jnp.any(valid, -1)
    c = jnp.where(any_[None], 0.5 * (lo + hi), 0.0)
    r = jnp.sqrt(jnp.max(jnp.where(valid, jnp.sum((pos - c[..., None]) ** 2, 0), 0.0), -1))
    r = jnp.where(any_, r * (1 + 1e-5) + BOX_SLACK, -1.0)
    return jnp.concatenate([c, r[None]])


def subsample_index(index, pos: Float[Array, "3 K"], nrm, own: Int[Array, " K"], valid: Bool[Array, " K"]):
    """The :class:`~relightjax.accel.ShadowIndex` ``index``'s triangle blocks with packets made of
    these ``K`` samples in their given order (``K`` a multiple of the packet size; callers sort
    them by screen tile so a packet stays compact)."""
    P = index.ppos.shape[2]
    K = pos.shape[1]
    G = K // P
    pk = lambda a: a.reshape(a.shape[:-1] + (G, P))
    ppos, pvalid = pk(pos), pk(valid)
    return eqx.tree_at(lambda i: (i.ppos, i.pnrm, i.pown, i.pvalid, i.inv, i.psph), index,
                       (ppos, pk(nrm), pk(own), pvalid, jnp.arange(K, dtype=jnp.int32), _spheres(ppos, pvalid)))


def tile_table(shape: tuple[int, int], Np: int) -> np.ndarray:
    """Pixel ids ``(Nt, TILE * TILE)`` of the image's ``TILE x TILE`` tiles (row-major tiles,
    row-major inside; ``Np`` where a tile overhangs the image)."""
    H, W = shape
    Hp, Wp = -(-H // TILE) * TILE, -(-W // TILE) * TILE
    grid = np.full((Hp, Wp), Np, np.int32)
    grid[:H, :W] = np.arange(H * W, dtype=np.int32).reshape(H, W)
    return grid.reshape(Hp // TILE, TILE, Wp // TILE, TILE).transpose(0, 2, 1, 3).reshape(-1, TILE * TILE)


def refine(term: Float[Array, " Np"], facing: Bool[Array, " Np"], samples: Surface, shape, rays: PixelRays,
           opts: FrameFootprint, soft, sub_term, finish=None):
    """``term`` with its shadow-edge pixels replaced by the mean of ``opts.samples`` sub-samples.

    ``sub_term(surface, j)``: the light's unit term at sub-samples ``j`` (its direction/position
    sample ``j``), or a tuple of arrays summed separately and turned into the pixel's value by
    ``finish(sums)`` (default: the mean of the single term); ``soft`` (traced bool): widen the
    mask by the penumbra. The compaction is
    over ``TILE x TILE`` tiles (a full-image ``nonzero`` cost half a demo frame): at most
    ``Nt // budget`` tiles holding edge pixels, processed in chunks while there are any.
    Returns ``(term, refined, overflow)``: the counts of refined pixels and of edge pixels left
    at their centre sample (in tiles beyond the static budget)."""
    Np = term.shape[0]
    index = samples.index
    tiles = jnp.asarray(tile_table(shape, Np))
    Nt, B = tiles.shape
    mask = edge_mask(term, facing, shape, jnp.where(soft, opts.penumbra_px, 0))
    mask_x = jnp.concatenate([mask, jnp.zeros((1,), bool)])  # slot Np: outside the image
    per_tile = jnp.sum(mask_x[tiles].astype(jnp.int32), 1)
    per = max(1, CHUNK // B)
    Kt = -(-max(1, Nt // opts.budget) // per) * per
    if index is not None:
        # one chunk of the whole budget, a whole number of the index's packets: each query
        # redoes the O(triangles) block setup (chunks of 1024 pixels ran 8.5x the frame at 102k
        # triangles), while packets without edge pixels test no block
        P = index.ppos.shape[2]
        Kt = -(-Kt * B // P) * P // B if (P % B == 0) else Kt
        per = Kt
    tsel = jnp.nonzero(per_tile > 0, size=Kt, fill_value=Nt)[0]
    count = jnp.sum(per_tile)
    if index is not None:
        # packets of the selected tiles in the order of the index's own packet of each
        first = tiles[jnp.minimum(tsel, Nt - 1), 0]
        key = jnp.where(tsel < Nt, index.inv[jnp.minimum(first, Np - 1)] // index.ppos.shape[2], jnp.iinfo(jnp.int32).max)
        tsel = tsel[jnp.argsort(key, stable=True)]
    tiles_x = jnp.concatenate([tiles, jnp.full((1, B), Np, tiles.dtype)])
    per_x = jnp.concatenate([per_tile, jnp.zeros((1,), per_tile.dtype)])
    refined = jnp.sum(per_x[tsel])
    ntiles = jnp.sum((tsel < Nt).astype(jnp.int32))
    offsets, _ = opts.strata()
    nparts = 0 if finish is None else len(jax.eval_shape(lambda: sub_term(samples, 0)))

    def chunk(c, out):
        # the selected tiles (first in tsel) ``per`` at a time: the work follows the edges found,
        # not the budget; each pixel of a tile is computed, only its edge pixels are written
        ci = tiles_x[jax.lax.dynamic_slice(tsel, (c * per,), (per,))].reshape(-1)
        ok = mask_x[ci]
        safe = jnp.minimum(ci, Np - 1)
        p, n = samples.position[:, safe], samples.normal[:, safe]
        own, valid = samples.tri[safe], ok & samples.valid[safe]
        Q = subpixel_positions(p, n, rays, offsets)

        def body(acc, j):
            q = Q[j]
            sub = Surface(position=q, normal=n, tri=own, valid=valid,
                          index=None if index is None else subsample_index(index, q, n, own, valid))
            return jax.tree.map(jnp.add, acc, sub_term(sub, j)), None

        z = jnp.zeros(ci.shape, term.dtype)
        acc, _ = jax.lax.scan(body, z if finish is None else tuple(z for _ in range(nparts)), jnp.arange(opts.samples))
        val = acc / opts.samples if finish is None else finish(acc)
        return out.at[jnp.where(ok, ci, Np)].set(val, mode="drop")

    out = jax.lax.fori_loop(0, (ntiles + per - 1) // per, chunk, term)
    return out, refined, count - refined


def _materialised(ok, fn, n: int):
    """``fn()`` out of a ``lax.cond`` on ``ok`` (zeros otherwise; ``ok`` is true for any finite
    light): XLA:CPU never fuses a cond's result into its consumers, while the centre term was
    fused into the mask's five shifted reads and its shadow loop recomputed for each (the same
    trick as :mod:`relightjax.relight`'s per-light conds)."""
    return jax.lax.cond(ok, fn, lambda: jnp.zeros((n,), jnp.float32))


def sun_term_footprint(samples: Surface, direction, diameter_deg, geom: Geometry, shape, rays: PixelRays,
                       opts: FrameFootprint):
    """A new sun's unit term with the footprint of its shadow-edge pixels (and, for
    ``diameter_deg > 0``, its penumbra): ``(term (Np,), refined, overflow)``."""
    term = _materialised(jnp.all(jnp.isfinite(direction)), lambda: sun_term(samples, direction, geom), samples.size)
    facing = samples.valid & (_dot(samples.normal, direction) > 0)
    _, uv = opts.strata()
    dirs = disc_directions(direction, diameter_deg, uv)
    dirs = jnp.where(diameter_deg > 0, dirs, direction[None])
    return refine(term, facing, samples, shape, rays, opts, diameter_deg > 0,
                  lambda sub, j: sun_term(sub, dirs[j], geom))


def point_term_footprint(samples: Surface, position, geom: Geometry, shape, rays: PixelRays, opts: FrameFootprint,
                         radius=None):
    """A new point light's unit term (internal-frame ``position``) with the footprint of its
    shadow-edge pixels: ``(term (Np,), refined, overflow)``.

    ``radius`` (traced, internal units; None: a hard point light): where > 0 the light is a
    spherical lamp (:mod:`relightjax.lamp`) and a refined pixel gets the bake's shadow model,
    ``mean_j H_c(q_j) * sum_j H_j V_j / sum_j H_j`` over its sub-pixels ``q_j`` paired with the
    lamp's points ``j`` (:func:`~relightjax.lamp.frame_lamp_points`), the mask widened by the
    penumbra; elsewhere the centre's hard term (exact where the whole lamp is visible). A
    radius of 0 gives the hard light's values bit for bit."""
    term = _materialised(jnp.all(jnp.isfinite(position)), lambda: point_term(samples, position, geom), samples.size)
    facing = samples.valid & (_dot(samples.normal, position[:, None] - samples.position) > 0)
    if radius is None:
        return refine(term, facing, samples, shape, rays, opts, jnp.zeros((), bool),
                      lambda sub, j: point_term(sub, position, geom))
    _, uv = opts.strata()
    unit = jnp.asarray(frame_lamp_points(uv, opts.seed))
    soft = radius > 0

    def sub_term(sub, j):
        num, den = lamp_parts(sub, position, radius, unit[j], geom)
        return num, den, point_term(sub, position, geom, shadows=False)

    def finish(acc):
        num, den, hc = acc
        return jnp.where(soft, lamp_finish(hc / opts.samples, num, den), num / opts.samples)

    return refine(term, facing, samples, shape, rays, opts, soft, sub_term, finish)
