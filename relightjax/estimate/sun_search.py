"""The cardless sun search: the direction whose hard shadows best explain the photo (after Madsen &
Nielsen 2008; :mod:`.cardless` holds the sun/sky ratio and the top-level fit).

Every visible surface obeys ``pi L = rho_p (I_a sky + E max(0, n.s) V(s))`` with an unknown
albedo per part ``rho_p``. *Where* the shadows are does not depend on it: for a sun direction
``s`` the hard sun term ``t = max(0, n.s) V(s)`` splits each part into lit and shadowed pixels;
per part the luminance is fitted by ``a_p + b_p t`` (closed form, ``b_p >= 0``) and the direction
with the smallest summed residual wins: ~800 hemisphere directions (about 6 degrees apart) on
every 8th pixel, the best three refined on three finer grids (radius 5, 1.5 and 0.4 degrees) on
every 3rd and then every 2nd pixel (strides for a 640-pixel-wide photo, scaled with its width), a
start dropped once its residual is 2% above the best's (:func:`search_sun`). Its finest photo
samples (:class:`SceneSamples`, :func:`scene_samples`) also feed the fit's uncertainty
(:func:`relightjax.estimate.diagnostics.scene_uncertainty`).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..accel import MIN_TRIANGLES
from ..geometry import Geometry
from ..irradiance import Surface, sun_term
from ..raster import GBuffer
from ..sampling import hemisphere_grid, spiral_cap
from ..xla import jit

__all__ = ["DIR_CHUNK", "LUMA", "PRUNE_REL", "SAMPLE_CHUNK", "SceneSamples", "direction_costs", "part_fit_cost",
           "scene_samples", "search_sun"]

LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709 luminance weights


@dataclasses.dataclass(eq=False)
class SceneSamples:
    """Photo samples on a pixel grid: ``y (N, 3)`` ``pi L``, ``surf`` their surface (with a
    shadow index on big meshes), ``part (N,)`` int, ``pix (N, 2)`` (row, col)."""

    y: np.ndarray
    surf: Surface
    part: np.ndarray
    pix: np.ndarray
    num_parts: int
    stride: int = 1
    _chunks: list | None = dataclasses.field(default=None, repr=False)  # direction_costs' pieces, built once

    @property
    def size(self) -> int:
        return int(self.part.shape[0])


SAMPLE_CHUNK = 8192  # samples per call of the search's cost on small meshes (one compiled shape for every stride)


def scene_samples(photo, gb: GBuffer, geom: Geometry, usable: np.ndarray, stride: int) -> SceneSamples:
    """The usable pixels on every ``stride``-th row and column. On meshes below
    :data:`~relightjax.accel.MIN_TRIANGLES` (no shadow index) they are padded to a multiple of
    :data:`SAMPLE_CHUNK`: the search's cost is a sum over chunks of that size, so every stride and
    every scene of that mesh size runs one compiled program."""
    H, W = gb.shape
    rows, cols = np.meshgrid(np.arange(0, H, stride), np.arange(0, W, stride), indexing="ij")
    ok = usable[rows, cols]
    P = np.asarray(gb.position_internal)[rows, cols]
    N = np.asarray(gb.normal)[rows, cols]
    T = np.asarray(gb.tri_id)[rows, cols]
    surf = Surface.from_points(P.reshape(-1, 3), N.reshape(-1, 3), T.reshape(-1), ok.reshape(-1))
    if geom.num_triangles < MIN_TRIANGLES:
        n = surf.size
        m = -(-n // SAMPLE_CHUNK) * SAMPLE_CHUNK
        pad = lambda a, v: jnp.concatenate([a, jnp.full(a.shape[:-1] + (m - n,), v, a.dtype)], -1)  # noqa: E731
        surf = Surface(position=pad(surf.position, 0.0), normal=pad(surf.normal, 0.0), tri=pad(surf.tri, -1),
                       valid=pad(surf.valid, False))
        P = np.concatenate([P.reshape(-1, 3), np.zeros((m - n, 3))])
        ok = np.concatenate([ok.reshape(-1), np.zeros(m - n, bool)])
        rows = np.concatenate([rows.reshape(-1), np.zeros(m - n, int)])
        cols = np.concatenate([cols.reshape(-1), np.zeros(m - n, int)])
    else:
        surf = surf.with_index(geom, rows.shape)
    rows, cols, ok = rows.reshape(-1), cols.reshape(-1), ok.reshape(-1)
    y = np.pi * np.asarray(photo, np.float32)[rows, cols].reshape(-1, 3)
    part = np.where(ok, np.asarray(gb.part)[rows, cols], -1).reshape(-1)
    num_parts = int(max(int(np.asarray(gb.part).max()) + 1, 1))
    return SceneSamples(y=np.where(ok[:, None], y, 0.0), surf=surf, part=part, pix=np.stack([rows, cols], 1),
                        num_parts=num_parts, stride=stride)


def _part_sums(t, yl, seg, num_parts):
    """Per part the sums ``(n, sum t, sum t^2, sum y, sum t y, sum y^2)``, ``(6, num_parts)``, of
    samples with sun term ``t`` and luminance ``yl``; ``seg``: part index, ``num_parts`` for
    invalid samples (dropped). Sums of disjoint sample sets add."""
    w = (seg < num_parts).astype(t.dtype)
    S = lambda v: jax.ops.segment_sum(v * w, seg, num_segments=num_parts + 1)[:num_parts]  # noqa: E731
    return jnp.stack([S(jnp.ones_like(t)), S(t), S(t * t), S(yl), S(t * yl), S(yl * yl)])


def part_fit_cost(sums: np.ndarray) -> np.ndarray:
    """From :func:`_part_sums` ``(..., 6, P)``: the summed residual over parts of ``yl ~ a_p + b_p t``
    (closed-form least squares, ``b_p >= 0``), ``(...)``, in float64."""
    n, st, stt, sy, sty, syy = np.moveaxis(np.asarray(sums, np.float64), -2, 0)
    det = n * stt - st * st
    ok = det > 1e-9 * np.maximum(n * stt, 1e-30)
    b = np.maximum(np.where(ok, (n * sty - st * sy) / np.where(ok, det, 1.0), 0.0), 0.0)
    a = np.where(n > 0, (sy - b * st) / np.maximum(n, 1.0), 0.0)
    sse = syy - 2 * a * sy - 2 * b * sty + a * a * n + 2 * a * b * st + b * b * stt
    return np.sum(np.maximum(sse, 0.0), -1)


PRUNE_REL = 0.02  # search_sun drops a start whose refined residual is this much above the best's
DIR_CHUNK = 64  # directions per call of the search's cost (the refinement's caps are 63 + padding)


def _sums(dirs, surf, geom, yl, seg, num_parts):
    """:func:`_part_sums` for each of ``dirs (K, 3)``, ``(K, 6, P)``, one direction after another
    (``lax.map``): under ``vmap`` the shadow loop's ``lax.cond`` (short/long triangle loop) becomes
    a select that runs both branches, and the per-direction intermediates grow K-fold; measured
    3.75 s (vmap) against 0.21 s (map) for 800 directions on 4096 samples of the 26-triangle test
    yard."""
    return jax.lax.map(lambda s: _part_sums(sun_term(surf, s, geom), yl, seg, num_parts), dirs)


# compiled once per sample-chunk shape and mesh, shared by every fit (``geom`` is an argument, not a
# constant closed over, so a second fit on the same scene or a mesh of the same size does not recompile)
_sums_jit = jit(_sums, static_argnames=("num_parts",))


def _chunks(samp: SceneSamples):
    """``[(surf, yl, seg)]``: the samples in :data:`SAMPLE_CHUNK` pieces (one piece with a shadow
    index), cached on ``samp``."""
    if samp._chunks is not None:
        return samp._chunks
    seg = np.where(samp.part >= 0, samp.part, samp.num_parts).astype(np.int32)
    # luminance minus its part's mean (float64): the cost does not change (a_p absorbs it), but the
    # float32 sums no longer carry the mean's square, whose rounding (~1e-3 of the residual on the
    # demo) is above the cost differences that place the sun to a tenth of a degree (~4e-5)
    yl = samp.y.astype(np.float64) @ LUMA.astype(np.float64)
    cnt = np.bincount(seg, minlength=samp.num_parts + 1)
    mean = np.bincount(seg, yl, minlength=samp.num_parts + 1) / np.maximum(cnt, 1)
    yl = np.where(seg < samp.num_parts, yl - mean[seg], 0.0).astype(np.float32)
    n, srf = samp.size, samp.surf
    if srf.index is not None or n % SAMPLE_CHUNK:
        out = [(srf, jnp.asarray(yl), jnp.asarray(seg))]
    else:
        out = []
        for i in range(0, n, SAMPLE_CHUNK):
            sl = slice(i, i + SAMPLE_CHUNK)
            part = Surface(position=srf.position[:, sl], normal=srf.normal[:, sl], tri=srf.tri[sl], valid=srf.valid[sl])
            if bool(np.any(np.asarray(part.valid))):
                out.append((part, jnp.asarray(yl[sl]), jnp.asarray(seg[sl])))
    samp._chunks = out
    return out


def direction_costs(dirs: np.ndarray, samp: SceneSamples, geom: Geometry, chunk: int = DIR_CHUNK) -> np.ndarray:
    """The per-part lit/shadow fit's residual (:func:`part_fit_cost`) for each of ``dirs (K, 3)``."""
    pad = (-len(dirs)) % chunk
    D = np.concatenate([dirs, np.repeat(dirs[:1], pad, 0)]).astype(np.float32)
    out = []
    for i in range(0, len(D), chunk):
        d = jnp.asarray(D[i:i + chunk])
        out.append(sum(np.asarray(_sums_jit(d, srf, geom, yl, seg, samp.num_parts), np.float64)
                       for srf, yl, seg in _chunks(samp)))
    return part_fit_cost(np.concatenate(out))[: len(dirs)]


def search_sun(coarse: SceneSamples, mid: SceneSamples, fine: SceneSamples, geom: Geometry, up, n_grid: int = 800,
               keep: int = 3, prior=None):
    """The sun direction whose hard shadows best split the parts into two luminance levels.

    ``prior``: ``(direction, std_deg)`` - the search is restricted to 4 sigma around it (the
    prior itself is combined with the result by :func:`fit_scene_lighting`, with the search's
    covariance). Returns ``(s, info)``."""
    up = np.asarray(up, np.float64)
    if prior is not None:
        p_dir, p_std = np.asarray(prior[0], np.float64), float(prior[1])
        dirs = spiral_cap(p_dir, min(4 * p_std, 60.0), min(n_grid, 400)).astype(np.float32)
    else:
        dirs = hemisphere_grid(n_grid, up)

    c = direction_costs(dirs, coarse, geom)
    picked = []
    for i in np.argsort(c):
        if len(picked) >= keep:
            break
        if all(np.dot(dirs[i], dirs[j]) < math.cos(math.radians(10)) for j in picked):
            picked.append(i)
    starts = [(dirs[i], float(c[i])) for i in picked]
    levels = []
    for level, (radius, samp) in enumerate(((5.0, mid), (1.5, mid), (0.4, fine))):
        nxt = []
        for s, _ in starts:
            D = spiral_cap(s, radius, 63)
            cc = direction_costs(D, samp, geom)
            nxt.append((D[int(np.argmin(cc))], float(np.min(cc))))
        levels.append([round(cs, 6) for _, cs in nxt])
        best_cost = min(cs for _, cs in nxt)
        # a start whose refined fit leaves PRUNE_REL more residual than the best is another scene's
        # shadows (a wrong minimum), not a rival within the pixel resolution (those differ by ~1e-4)
        starts = [(s, cs) for s, cs in nxt if cs <= best_cost * (1 + PRUNE_REL)]
    best, best_cost = min(starts, key=lambda sc: sc[1])
    return np.asarray(best, np.float64), {"coarse_dirs": int(len(dirs)), "starts": len(picked),
                                          "cost": best_cost, "start_costs": levels}
