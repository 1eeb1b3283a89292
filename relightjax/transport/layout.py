"""Patch layout (host side, geometry only): patches, form factors, final-gather links and the
pixel <- grid interpolation."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..errors import SceneError
from ..geometry import Geometry
from ..sampling import cosine_directions
from .options import TransportOptions, gather_stride_for, patch_count
from .rays import RayCaster, all_sides, reachable_sides, sample_sides, offset_origins


_LAMBDA = 0.5      # weight of the normal in the (position, normal, part) embedding (internal units)
_PART_SEP = 16.0   # parts never share a patch


# host-side geometry
# ---------------------------------------------------------------------------------------------

def _embed(p, n, part) -> np.ndarray:
    return np.concatenate([np.asarray(p, np.float64), _LAMBDA * np.asarray(n, np.float64),
                           _PART_SEP * np.asarray(part, np.float64)[:, None]], 1)


@dataclasses.dataclass
class Layout:
    """Host-side result of :func:`build_layout` (geometry only; no lighting, no photo).

    Patches ``M``: ``centre (M, 3)``, ``normal (M, 3)``, ``part (M,)``, ``area (M,)`` internal
    units; ``F (M, M)`` float32 form factors (row: receiver); ``ray_sample (S, r)`` the
    sub-sample that each of a sub-sample's ``r`` form-factor rays hits (``S``: escaped; ``F`` is
    these rays grouped by patch); ``sky (M,)`` patch sky visibility; sub-samples ``S``: ``sample_pos/nrm (S, 3)``, ``sample_tri (S,)``,
    ``sample_patch (S,)``, ``sample_weight (S,)`` (a patch's mean is the sum of its samples' values
    times their weights). Final gather ``Ng``: ``links_sample (Ng, K)`` the sub-sample nearest to
    each ray's hit (``S`` for escaped), ``links (Ng, K)`` its patch (``M`` for escaped),
    ``gather_sky (Ng,)``, ``smooth_idx/smooth_w (Ng, 9)`` the filter of the gathered values
    over grid neighbours on the same surface; pixels ``N``: ``up_idx (N, 4)``, ``up_w (N, 4)``,
    ``pixel_patch (N,)`` (-1 background), ``pixel_sky (N,)``."""

    centre: np.ndarray
    normal: np.ndarray
    part: np.ndarray
    area: np.ndarray
    F: np.ndarray
    sky: np.ndarray
    sample_pos: np.ndarray
    sample_nrm: np.ndarray
    sample_tri: np.ndarray
    sample_patch: np.ndarray
    sample_weight: np.ndarray
    links: np.ndarray
    links_sample: np.ndarray
    ray_sample: np.ndarray
    gather_sky: np.ndarray
    gather_pixel: np.ndarray
    up_idx: np.ndarray
    up_w: np.ndarray
    pixel_patch: np.ndarray
    pixel_sky: np.ndarray
    stride: int
    timings: dict
    smooth_idx: np.ndarray | None = None
    smooth_w: np.ndarray | None = None

    @property
    def num_patches(self) -> int:
        return int(len(self.area))


def _pixels_per_side(gb, geom: Geometry, tri_s, sign_s) -> np.ndarray:
    """How many pixels see each side ``(tri_s, sign_s)``."""
    tri = np.asarray(gb.tri_id).reshape(-1)
    ok = tri >= 0
    t = tri[ok]
    pos = np.sum(np.asarray(gb.normal, np.float64).reshape(-1, 3)[ok] * np.asarray(geom.normal, np.float64)[t], 1) >= 0
    T = geom.num_triangles
    cnt = np.bincount(2 * t + np.where(pos, 0, 1), minlength=2 * T)
    return cnt[2 * tri_s + np.where(sign_s > 0, 0, 1)].astype(np.float64)


def _hits_to_patches(tree, tracer, tri, loc, D, M) -> np.ndarray:
    hit = tri >= 0
    out = np.full(len(tri), M, np.int64)
    if hit.any():
        n = tracer.normal[tri[hit]]
        n = n * np.where(np.sum(n * D[hit], 1) < 0, 1.0, -1.0)[:, None]  # the side facing the ray
        _, k = tree.query(_embed(loc[hit], n, tracer.part[tri[hit]]))
        out[hit] = k
    return out


def build_layout(gb, geom: Geometry, fx: float, options: TransportOptions = TransportOptions()) -> Layout:
    """Patches, form factors, final-gather links and pixel interpolation for a G-buffer of a
    camera with focal length ``fx`` (pixels)."""
    from scipy.spatial import cKDTree

    o = options.check()
    tm = {}
    t0 = time.perf_counter()
    rng = np.random.default_rng(o.seed)
    H, W = gb.shape
    tracer = RayCaster(geom)
    tri_s, sign_s, area_s = all_sides(geom)
    if len(tri_s) == 0:
        raise SceneError("the mesh has no triangle of non-zero area, which indirect light needs", key="mesh")
    reach = reachable_sides(geom, gb, tracer, rng)
    keep_s = reach[tri_s, np.where(sign_s > 0, 0, 1)]
    if not keep_s.any():
        raise SceneError("the camera sees no surface, which indirect light needs", key="camera")
    tri_s, area_s, sign_s = tri_s[keep_s], area_s[keep_s], sign_s[keep_s]
    nrm_s = np.asarray(geom.normal, np.float64)[tri_s] * sign_s[:, None]
    tm["sides_reachable"] = int(keep_s.sum())
    tm["sides_total"] = int(len(keep_s))
    # patch density: half by world area, half by the pixels that see the side, so what the
    # camera sees (a small card beside a 24 m ground) gets patches of its own
    q = area_s / area_s.sum()
    pix = _pixels_per_side(gb, geom, tri_s, sign_s)
    if pix.sum() > 0:
        q = (1 - o.screen_share) * q + o.screen_share * pix / pix.sum()
    M0 = int(o.patches) or patch_count(float(area_s.sum()), H * W)
    cp, cn, ct = sample_sides(geom, tri_s, nrm_s, q, M0, rng)
    part_t = np.asarray(geom.part)
    S = M0 * int(o.patch_samples)
    sp, sn, st, side = sample_sides(geom, tri_s, nrm_s, q, S, rng, return_side=True)
    wsamp = area_s[side] / (q[side] * S)  # each sample's share of the surface (importance weight)
    tree = cKDTree(_embed(cp, cn, part_t[ct]))
    _, a = tree.query(_embed(sp, sn, part_t[st]))
    keep = np.bincount(a, minlength=M0) > 0  # a centre with no sample is dropped, its cell merged
    cp, cn, ct = cp[keep], cn[keep], ct[keep]
    M = len(cp)
    tree = cKDTree(_embed(cp, cn, part_t[ct]))
    _, a = tree.query(_embed(sp, sn, part_t[st]))
    area = np.bincount(a, wsamp, minlength=M)
    sample_weight = wsamp / area[a]  # a patch's mean is the area-weighted mean of its samples
    tm["patches_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    r = max(1, int(math.ceil(o.patch_rays / o.patch_samples)))
    r = int(round(math.sqrt(r))) ** 2 or 1
    Dd = cosine_directions(sn, r, o.seed + 1).reshape(-1, 3)
    Od = np.repeat(offset_origins(sp, sn), r, 0)
    htri, hloc = tracer(Od, Dd)
    # every hit linked to its nearest sub-sample, and through it to that sample's patch: the
    # patch form factors F and the sub-sample links of the first hop are the same rays
    S_all = len(sp)
    stree = cKDTree(_embed(sp, sn, part_t[st]))
    to_s = _hits_to_patches(stree, tracer, htri, hloc, Dd, S_all)
    del htri, hloc, Od, Dd
    to = np.append(a, M)[to_s]
    src = np.repeat(a, r)
    wr = np.repeat(sample_weight / r, r)
    F = np.zeros((M, M + 1), np.float64)
    np.add.at(F, (src, to), wr)
    sky = F[:, M].copy()
    F = F[:, :M].astype(np.float32)
    ray_sample = to_s.reshape(S_all, r).astype(np.int32)
    del to_s, to, src, wr
    tm["form_factors_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    s = int(o.gather_stride) or gather_stride_for(H * W)
    valid = np.asarray(gb.valid)
    P = np.asarray(gb.position_internal, np.float64).reshape(-1, 3)
    Nn = np.asarray(gb.normal, np.float64).reshape(-1, 3)
    part_px = np.asarray(gb.part).reshape(-1)
    depth = np.asarray(gb.depth, np.float64).reshape(-1)
    grid = np.zeros((H, W), bool)
    grid[::s, ::s] = True
    g_pix = np.nonzero((grid & valid).reshape(-1))[0]
    up_idx, up_w = _interpolation(H, W, s, g_pix, valid, P, Nn, part_px, depth, geom, fx)
    missing = valid.reshape(-1) & (up_w.sum(1) <= 0)
    if missing.any():  # thin or small surfaces the grid missed: gather points of their own
        extra_grid = np.zeros((H, W), bool)
        h = max(1, s // 2)
        extra_grid[::h, ::h] = True
        m2 = missing.reshape(H, W)
        extra = np.nonzero((m2 & extra_grid).reshape(-1))[0]
        if extra.size == 0:
            extra = np.nonzero(missing)[0][:1]
        g_pix = np.concatenate([g_pix, extra])
        up_idx, up_w = _interpolation(H, W, s, g_pix, valid, P, Nn, part_px, depth, geom, fx)
        still = valid.reshape(-1) & (up_w.sum(1) <= 0)
        if still.any():  # nearest gather point on the same part and side
            gt = cKDTree(_embed(P[g_pix], Nn[g_pix], part_px[g_pix]))
            _, k = gt.query(_embed(P[still], Nn[still], part_px[still]))
            up_idx[still] = 0
            up_w[still] = 0
            up_idx[still, 0] = k
            up_w[still, 0] = 1.0
    K = int(round(math.sqrt(o.gather_rays))) ** 2
    Dg = cosine_directions(Nn[g_pix], K, o.seed + 2).reshape(-1, 3)
    Og = np.repeat(offset_origins(P[g_pix], Nn[g_pix]), K, 0)
    gtri, gloc = tracer(Og, Dg)
    # each ray's hit linked to its nearest sub-sample (the frame's last bounce reads the
    # sub-sample's own direct light: shadows resolved at the sub-sample spacing, not the patch's)
    links_s = _hits_to_patches(stree, tracer, gtri, gloc, Dg, S_all).reshape(-1, K)
    del stree
    links = np.append(a, M)[links_s]
    sm_idx, sm_w = _grid_filter(H, W, s, g_pix, P, Nn, part_px, depth, geom, fx, o.gather_filter)
    gather_sky = np.sum(sm_w * np.mean(links == M, 1)[sm_idx], 1)
    tm["final_gather_s"] = time.perf_counter() - t0
    tm["rays"] = tracer.rays

    _, pp = tree.query(_embed(P[valid.reshape(-1)], Nn[valid.reshape(-1)], part_px[valid.reshape(-1)]))
    pixel_patch = np.full(H * W, -1, np.int64)
    pixel_patch[valid.reshape(-1)] = pp
    pixel_sky = np.where(valid.reshape(-1), np.sum(up_w * gather_sky[up_idx], 1), 0.0)
    return Layout(smooth_idx=sm_idx.astype(np.int32), smooth_w=sm_w.astype(np.float32),
                  centre=cp, normal=cn, part=part_t[ct], area=area, F=F, sky=sky, sample_pos=sp, sample_nrm=sn,
                  sample_tri=st, sample_patch=a, sample_weight=sample_weight.astype(np.float32), links=links.astype(np.int32),
                  links_sample=links_s.astype(np.int32), ray_sample=ray_sample, gather_sky=gather_sky,
                  gather_pixel=g_pix, up_idx=up_idx.astype(np.int32), up_w=up_w.astype(np.float32),
                  pixel_patch=pixel_patch, pixel_sky=pixel_sky.astype(np.float32), stride=s, timings=tm)


def _same_surface(a, b, P, Nn, part, foot, s, geom):
    """Pixels ``a`` and ``b`` (flat indices) on one part and plane, within 1.5 grid steps."""
    ok = part[a] == part[b]
    ok &= np.sum(Nn[a] * Nn[b], 1) > 0.9
    ok &= np.abs(np.sum(Nn[b] * (P[a] - P[b]), 1)) * geom.scale <= 1.5 * s * foot[b] + 1e-9
    return ok


def _grid_filter(H, W, s, g_pix, P, Nn, part, depth, geom, fx, enabled: bool):
    """A 3x3 tent filter (weights 4, 2, 1) over each grid gather point's grid neighbours on its
    own surface: ``(idx (Ng, 9), w (Ng, 9))``, rows summing to 1; off-grid points and
    ``enabled=False`` keep themselves only. It trades the final gather's noise (64 rays: ~1/8 of
    the local variation) for a blur of at most one grid step inside a surface."""
    Ng = len(g_pix)
    idx = np.repeat(np.arange(Ng)[:, None], 9, 1)
    w = np.zeros((Ng, 9))
    w[:, 4] = 1.0
    if not enabled or Ng == 0:
        return idx, w
    lookup = np.full(H * W, -1, np.int64)
    lookup[g_pix] = np.arange(Ng)
    v, u = np.divmod(g_pix, W)
    on_grid = (v % s == 0) & (u % s == 0)
    foot = depth / max(float(fx), 1e-9)
    j = 0
    for dv in (-s, 0, s):
        for du in (-s, 0, s):
            cv, cu = v + dv, u + du
            inside = on_grid & (cv >= 0) & (cv < H) & (cu >= 0) & (cu < W)
            c = np.where(inside, np.clip(cv, 0, H - 1) * W + np.clip(cu, 0, W - 1), 0)
            k = np.where(inside, lookup[c], -1)
            ok = (k >= 0) & _same_surface(c, g_pix, P, Nn, part, foot, s, geom)
            wt = (2.0 if dv == 0 else 1.0) * (2.0 if du == 0 else 1.0)
            idx[:, j] = np.where(ok, k, np.arange(Ng))
            w[:, j] = np.where(ok, wt, 0.0) if (dv, du) != (0, 0) else wt
            j += 1
    return idx, w / w.sum(1, keepdims=True)


_ROWS = 1 << 17  # pixels per chunk of the host-side interpolation (bounds its temporaries)


def _interpolation(H, W, s, g_pix, valid, P, Nn, part, depth, geom, fx):
    """Bilinear weights of each pixel on the gather grid (4 taps), zero for a tap on another
    part, another plane or background; rows renormalised. Extra gather points (off the grid) are
    used by the pixels that are themselves extra points. Computed in chunks of pixel rows, so
    the float64 temporaries stay a few MiB at any image size."""
    lookup = np.full(H * W, -1, np.int64)
    lookup[g_pix] = np.arange(len(g_pix))
    idx = np.zeros((H * W, 4), np.int32)
    w = np.zeros((H * W, 4), np.float32)
    for a in range(0, H * W, _ROWS):
        b = min(H * W, a + _ROWS)
        idx[a:b], w[a:b] = _interpolation_rows(a, b, W, H, s, lookup, P, Nn, part, depth, geom, fx)
    own = lookup >= 0  # a gather point's own pixel reads itself
    idx[own] = 0
    w[own] = 0
    idx[own, 0] = lookup[own]
    w[own, 0] = 1.0
    w[~valid.reshape(-1)] = 0
    return idx, w


def _interpolation_rows(a, b, W, H, s, lookup, P, Nn, part, depth, geom, fx):
    """:func:`_interpolation`'s taps and normalised weights for the flat pixels ``a:b``."""
    n = np.arange(a, b)
    v, u = np.divmod(n, W)
    gv0, gu0 = (v // s) * s, (u // s) * s
    fv, fu = (v - gv0) / s, (u - gu0) / s
    idx = np.zeros((b - a, 4), np.int64)
    w = np.zeros((b - a, 4))
    # a tap is on the pixel's surface when it is on its part, its normal agrees and it lies on
    # its plane to within 1.5 grid steps of the pixel footprint (in internal units)
    foot = depth[a:b] / max(float(fx), 1e-9)  # world units per pixel
    Pn, Nnn, pn = P[a:b], Nn[a:b], part[a:b]
    for j, (dv, du) in enumerate(((0, 0), (0, s), (s, 0), (s, s))):
        cv, cu = gv0 + dv, gu0 + du
        inside = (cv < H) & (cu < W)
        c = np.where(inside, np.minimum(cv, H - 1) * W + np.minimum(cu, W - 1), 0)
        k = np.where(inside, lookup[c], -1)
        ok = (k >= 0)
        ok &= part[c] == pn
        ok &= np.sum(Nn[c] * Nnn, 1) > 0.9
        dist = np.abs(np.sum(Nnn * (P[c] - Pn), 1)) * geom.scale
        ok &= dist <= 1.5 * s * foot + 1e-9
        wy = fv if dv else 1 - fv
        wx = fu if du else 1 - fu
        w[:, j] = np.where(ok, wy * wx + 1e-6, 0.0)
        idx[:, j] = np.where(ok, k, 0)
    tot = w.sum(1, keepdims=True)
    return idx, np.where(tot > 0, w / np.where(tot > 0, tot, 1), 0.0)
