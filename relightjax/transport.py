"""Indirect light: photo-driven multi-bounce transport (beyond the paper).

The paper's ratio ``L_r = L_o I_r / I_o`` holds for any irradiance model; the paper's own model
(sun + constant ambient) leaves out the light that surfaces bounce onto each other, which in a
lamp-lit room is most of it. This module adds that term to both ``I_o`` and ``I_r``:

    I(x) = D(x) + E(x),   E(x) = int_H B(y(x, w)) cos / pi dw,   B = rho * (D + E)   (radiosity)

with ``D`` the direct irradiance of :mod:`relightjax.irradiance` (sky included), ``B`` the
exitance of the surface ``y`` a ray from ``x`` hits and ``rho`` its diffuse reflectance.

Discretisation (precomputed once per scene in :func:`build`, host side):

- **Patches**: ``M`` area-balanced clusters of the mesh's surface sides that can matter (the
  sides the camera sees and every side that rays from those reach, breadth first: a closed
  room's outer walls get none), each the Voronoi cell of a centre in a
  (position, normal, part) embedding, so a cell never spans a crease or two parts; each patch
  keeps its dense sub-samples (about ``patch_samples``), where its direct light is evaluated
  every frame with the ordinary shadow rays.
- **Form factors** ``F (M, M)``: ``patch_rays`` cosine-weighted rays per patch (Embree through
  trimesh), each hit linked to the patch it lands in; escaped rays give the patch's sky
  visibility. Rows sum to at most 1 (they are fractions of rays), so with ``rho < 1`` the
  transfer is a contraction.
- **Final gather**: ``gather_rays`` rays from a grid of pixels (stride ``gather_stride``, plus
  extra points where a pixel has no grid neighbour on its own surface), linked to patches;
  pixels interpolate the grid bilinearly, only from neighbours on the same plane and part.
  The escaped share of these rays is the pixels' sky visibility (gathered bounce light and a
  constant ambient on top would count the sky twice).
- **Reflectance from the photo** (inverse radiosity, in the spirit of Yu et al. 1999): for the
  surfaces the camera sees, ``rho = pi L_o / (D_o + E_o)`` consistent with the ratio itself,
  solved as a fixed point together with the patches' exitance ``B_o`` (:func:`estimate`);
  a patch the camera does not see takes the median of the visible patches of its part, else
  :attr:`TransportOptions.prior_reflectance` (or a per-part value given by the scene). Values
  at or above ``max_reflectance`` are clamped and counted.
- **Operator**: ``T_c = (I - diag(rho_c) F)^-1 diag(rho_c)`` per channel, dense (the
  direct-to-indirect structure of Hasan et al. 2006): a frame's indirect light is
  ``E = G T D_patch`` - one ``M x M`` product per channel, a gather of ``gather_rays`` links
  per grid point and a 4-tap interpolation per pixel (:meth:`Transport.indirect`).

With zero reflectance (or nothing to bounce off) ``E = 0`` and the paper's ratio is recovered.
"""

from __future__ import annotations

import dataclasses
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .errors import NumericalError, SceneError
from .geometry import Geometry
from .irradiance import Surface
from .sampling import cosine_directions

MODES = ("auto", "on", "off")
# auto: the indirect share of the photo's light below which the mode stays off, and the least
# bounce_slope (1: the photo shows the bounce light the transport predicts, 0: it shows none)
AUTO_MIN_SHARE = 0.03
AUTO_MIN_SLOPE = 0.3
_LAMBDA = 0.5      # weight of the normal in the (position, normal, part) embedding (internal units)
_PART_SEP = 16.0   # parts never share a patch


@dataclasses.dataclass(frozen=True)
class TransportOptions:
    """Settings of the indirect-light precompute.

    ``patches``: patch count (0: :func:`patch_count` from the scene); ``patch_samples``: direct
    sub-samples per patch; ``patch_rays``: form-factor rays per patch; ``gather_stride``: pixel
    stride of the final-gather grid (0: from the image size, about 20-40k points);
    ``gather_rays``: rays per gather point; ``max_reflectance``: the clamp of estimated
    reflectances (< 1, so the transfer converges); ``prior_reflectance``: hidden surfaces of a
    part nobody sees; ``part_reflectance``: ``{part_index: (r, g, b)}`` given reflectances
    (from scene.yaml's ``reflectance`` key); ``iterations``: fixed-point rounds of the
    reflectance estimate; ``screen_share``: the share of patches placed by the pixels that see
    a surface instead of by its area; ``gather_filter``: the 3x3 filter of the gathered values
    over grid neighbours on the same surface; ``seed``: the Monte Carlo seed."""

    patches: int = 0
    patch_samples: int = 8
    patch_rays: int = 256
    gather_stride: int = 0
    gather_rays: int = 64
    max_reflectance: float = 0.95
    prior_reflectance: float = 0.5
    part_reflectance: tuple = ()
    iterations: int = 6
    screen_share: float = 0.5
    gather_filter: bool = True
    seed: int = 0

    def check(self) -> "TransportOptions":
        if not 0.0 < self.max_reflectance < 1.0:
            raise SceneError(f"expected 0 < max_reflectance < 1 (a reflectance of 1 or more never converges), "
                             f"got {self.max_reflectance!r}", key="interreflection.max_reflectance")
        for k in ("patch_samples", "patch_rays", "gather_rays", "iterations"):
            if int(getattr(self, k)) < 1:
                raise SceneError(f"expected a positive integer, got {getattr(self, k)!r}", key=f"interreflection.{k}")
        if not 0.0 <= self.screen_share < 1.0:
            raise SceneError(f"expected 0 <= screen_share < 1, got {self.screen_share!r}", key="interreflection.screen_share")
        for k in ("patches", "gather_stride"):
            if int(getattr(self, k)) < 0:
                raise SceneError(f"expected 0 (automatic) or a positive integer, got {getattr(self, k)!r}",
                                 key=f"interreflection.{k}")
        return self


def patch_count(area_internal: float, pixels: int) -> int:
    """Default patch count: 2,048 (measured against 1k/4k in docs/accuracy.md), fewer for tiny
    images. The dense operator is 3 M^2 floats (48 MiB at 2,048)."""
    return int(min(2048, max(256, pixels // 64)))


def gather_stride_for(pixels: int) -> int:
    """Grid stride giving about 20-40k final-gather points."""
    return int(max(2, round(math.sqrt(pixels / 25_000))))


# ---------------------------------------------------------------------------------------------
# host-side geometry
# ---------------------------------------------------------------------------------------------

def _embed(p, n, part) -> np.ndarray:
    return np.concatenate([np.asarray(p, np.float64), _LAMBDA * np.asarray(n, np.float64),
                           _PART_SEP * np.asarray(part, np.float64)[:, None]], 1)


def _all_sides(geom: Geometry):
    """Both sides of every triangle of non-zero area: ``(tri (K,), sign (K,) +-1, area (K,))``."""
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    T = np.nonzero(area > 0)[0]
    return np.concatenate([T, T]), np.concatenate([np.ones(len(T)), -np.ones(len(T))]), np.concatenate([area[T]] * 2)


def _reachable_sides(geom: Geometry, gb, tracer, rng, n: int = 16384, rays: int = 9, levels: int = 8) -> np.ndarray:
    """Which triangle sides can matter to the camera's pixels: the sides it sees, and every side
    a ray from a reachable side hits (breadth first, ``n`` area samples x ``rays`` rays a level).
    Returns a bool ``(T, 2)`` (column 0: the side of +normal). A closed room's outer walls, the
    underside of a ground, the inside of a closed object never get patches."""
    T = geom.num_triangles
    nrm = np.asarray(geom.normal, np.float64)
    reach = np.zeros((T, 2), bool)
    tri = np.asarray(gb.tri_id).reshape(-1)
    ok = tri >= 0
    t = tri[ok]
    sgn = np.sum(np.asarray(gb.normal, np.float64).reshape(-1, 3)[ok] * nrm[t], 1) >= 0
    reach[t, np.where(sgn, 0, 1)] = True
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    reach &= (area > 0)[:, None]
    for _ in range(levels):
        st, sc = np.nonzero(reach)
        sign = np.where(sc == 0, 1.0, -1.0)
        p, nn, tt = _sample_sides(geom, st, nrm[st] * sign[:, None], area[st], n, rng)
        D = cosine_directions(nn, rays, int(rng.integers(1 << 30))).reshape(-1, 3)
        O = np.repeat(offset_origins(p, nn), rays, 0)
        htri, _ = tracer(O, D)
        hit = htri >= 0
        h = htri[hit]
        facing_pos = np.sum(nrm[h] * D[hit], 1) < 0  # the ray meets the +normal side
        new = np.zeros_like(reach)
        new[h, np.where(facing_pos, 0, 1)] = True
        new &= ~reach
        if not new.any():
            break
        reach |= new
    return reach


def _sample_sides(geom: Geometry, tri, nrm, area, n: int, rng, return_side: bool = False) -> tuple:
    """``n`` points stratified by ``area`` (any non-negative mass per side) over the sides
    (systematic sampling along a Morton order of the sides, so consecutive strata are spatially
    spread), uniform within a side: ``(position, normal, tri)`` (and the side index of each)."""
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    c = (v0[tri] + v1[tri] + v2[tri]) / 3
    q = np.clip(((c + 1.0) * 511.5).astype(np.int64), 0, 1023)
    key = np.zeros(len(tri), np.int64)
    for b in range(10):
        for a in range(3):
            key |= ((q[:, a] >> b) & 1) << (3 * b + a)
    order = np.lexsort((np.arange(len(tri)), key))
    cum = np.cumsum(area[order])
    u = (np.arange(n) + rng.random()) / n * cum[-1]
    pick = order[np.minimum(np.searchsorted(cum, u, side="right"), len(order) - 1)]
    t = tri[pick]
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b0, b1 = 1 - s, s * (1 - r2)
    p = b0[:, None] * v0[t] + b1[:, None] * v1[t] + (1 - b0 - b1)[:, None] * v2[t]
    return (p, nrm[pick], t, pick) if return_side else (p, nrm[pick], t)


class RayCaster:
    """Closest-hit rays against the internal-frame mesh (Embree through trimesh)."""

    def __init__(self, geom: Geometry):
        import trimesh

        V = np.stack([np.asarray(geom.v0), np.asarray(geom.v1), np.asarray(geom.v2)], 1).reshape(-1, 3)
        F = np.arange(len(V)).reshape(-1, 3)
        self.mesh = trimesh.Trimesh(V.astype(np.float64), F, process=False)
        if type(self.mesh.ray).__module__.rsplit(".", 1)[-1] != "ray_pyembree":  # trimesh falls back silently
            import warnings

            warnings.warn("embreex is not installed: trimesh's fallback ray caster is ~50x slower; the "
                          "indirect-light precompute will take minutes (pip install embreex)", stacklevel=2)
        self.normal = np.asarray(geom.normal, np.float64)
        self.part = np.asarray(geom.part)
        self.rays = 0

    def __call__(self, O, D, chunk=1 << 20):
        """``(tri (R,) int, -1 escaped; location (R, 3))``."""
        R = len(O)
        tri = np.full(R, -1, np.int64)
        loc = np.zeros((R, 3))
        for s in range(0, R, chunk):
            e = min(R, s + chunk)
            it, ir, lo = self.mesh.ray.intersects_id(O[s:e], D[s:e], multiple_hits=False, return_locations=True)
            tri[s + ir] = it
            loc[s + ir] = lo
        self.rays += R
        return tri, loc


def offset_origins(p, n):
    """Host (numpy, ``(N, 3)``) twin of :func:`relightjax.shadow.offset_points_soa`: ray origins
    moved off their surface by the same scale-relative offset the shadow rays use."""
    from .shadow import OFFSET_REL, OFFSET_ULPS

    mag = np.max(np.abs(p), axis=1, keepdims=True)
    return p + (OFFSET_REL + OFFSET_ULPS * np.finfo(np.float32).eps * mag) * n


@dataclasses.dataclass
class Layout:
    """Host-side result of :func:`build_layout` (geometry only; no lighting, no photo).

    Patches ``M``: ``centre (M, 3)``, ``normal (M, 3)``, ``part (M,)``, ``area (M,)`` internal
    units; ``F (M, M)`` float32 form factors (row: receiver); ``sky (M,)`` patch sky
    visibility; sub-samples ``S``: ``sample_pos/nrm (S, 3)``, ``sample_tri (S,)``,
    ``sample_patch (S,)``, ``sample_weight (S,)`` (a patch's mean is the sum of its samples' values
    times their weights). Final gather ``Ng``: ``links (Ng, K)`` patch index per ray (``M`` for
    escaped), ``gather_sky (Ng,)``, ``smooth_idx/smooth_w (Ng, 9)`` the filter of the gathered values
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
    tri_s, sign_s, area_s = _all_sides(geom)
    if len(tri_s) == 0:
        raise SceneError("the mesh has no triangle of non-zero area, which indirect light needs", key="mesh")
    reach = _reachable_sides(geom, gb, tracer, rng)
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
    cp, cn, ct = _sample_sides(geom, tri_s, nrm_s, q, M0, rng)
    part_t = np.asarray(geom.part)
    S = M0 * int(o.patch_samples)
    sp, sn, st, side = _sample_sides(geom, tri_s, nrm_s, q, S, rng, return_side=True)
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
    to = _hits_to_patches(tree, tracer, htri, hloc, Dd, M)
    src = np.repeat(a, r)
    F = np.zeros((M, M + 1), np.float64)
    np.add.at(F, (src, to), np.repeat(sample_weight / r, r))
    sky = F[:, M].copy()
    F = F[:, :M].astype(np.float32)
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
    links = _hits_to_patches(tree, tracer, gtri, gloc, Dg, M).reshape(-1, K)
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
                  sample_tri=st, sample_patch=a, sample_weight=sample_weight.astype(np.float32), links=links.astype(np.int32), gather_sky=gather_sky,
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


def _interpolation(H, W, s, g_pix, valid, P, Nn, part, depth, geom, fx):
    """Bilinear weights of each pixel on the gather grid (4 taps), zero for a tap on another
    part, another plane or background; rows renormalised. Extra gather points (off the grid) are
    used by the pixels that are themselves extra points."""
    lookup = np.full(H * W, -1, np.int64)
    lookup[g_pix] = np.arange(len(g_pix))
    v, u = np.divmod(np.arange(H * W), W)
    gv0, gu0 = (v // s) * s, (u // s) * s
    fv, fu = (v - gv0) / s, (u - gu0) / s
    idx = np.zeros((H * W, 4), np.int64)
    w = np.zeros((H * W, 4))
    # a tap is on the pixel's surface when it is on its part, its normal agrees and it lies on
    # its plane to within 1.5 grid steps of the pixel footprint (in internal units)
    foot = depth / max(float(fx), 1e-9)  # world units per pixel
    for j, (dv, du) in enumerate(((0, 0), (0, s), (s, 0), (s, s))):
        cv, cu = gv0 + dv, gu0 + du
        inside = (cv < H) & (cu < W)
        c = np.where(inside, np.minimum(cv, H - 1) * W + np.minimum(cu, W - 1), 0)
        k = np.where(inside, lookup[c], -1)
        ok = (k >= 0)
        ok &= part[c] == part
        ok &= np.sum(Nn[c] * Nn, 1) > 0.9
        dist = np.abs(np.sum(Nn * (P[c] - P), 1)) * geom.scale
        ok &= dist <= 1.5 * s * foot + 1e-9
        wy = fv if dv else 1 - fv
        wx = fu if du else 1 - fu
        w[:, j] = np.where(ok, wy * wx + 1e-6, 0.0)
        idx[:, j] = np.where(ok, k, 0)
    own = lookup >= 0  # a gather point's own pixel reads itself
    idx[own] = 0
    w[own] = 0
    idx[own, 0] = lookup[own]
    w[own, 0] = 1.0
    w[~valid.reshape(-1)] = 0
    tot = w.sum(1, keepdims=True)
    w = np.where(tot > 0, w / np.where(tot > 0, tot, 1), 0.0)
    return idx, w


# ---------------------------------------------------------------------------------------------
# per-frame operator (device side)
# ---------------------------------------------------------------------------------------------

class Transport(eqx.Module):
    """What a frame needs for indirect light. ``M`` patches, ``S`` patch sub-samples, ``Ng``
    gather points of ``K`` rays, ``N`` pixels.

    ``samples``: the sub-samples as a shadow-ray :class:`~relightjax.irradiance.Surface`;
    ``sample_patch (S,)``; ``sample_weight (S,)``; ``sky (M,)`` patch sky visibility;
    ``op (3, M, M)`` the multi-bounce operator ``(I - rho F)^-1 rho`` per channel;
    ``links (Ng, K)`` (``M``: escaped); ``smooth_idx/smooth_w (Ng, 9)`` the grid filter;
    ``up_idx (4, N)``, ``up_w (4, N)`` pixel interpolation;
    ``reflectance (3, M)`` the patches' estimated reflectance."""

    samples: Surface
    sample_patch: Int[Array, " S"]
    sample_weight: Float[Array, " S"]
    sky: Float[Array, " M"]
    op: Float[Array, "3 M M"]
    links: Int[Array, "Ng K"]
    smooth_idx: Int[Array, "Ng 9"]
    smooth_w: Float[Array, "Ng 9"]
    up_idx: Int[Array, "4 N"]
    up_w: Float[Array, "4 N"]
    reflectance: Float[Array, "3 M"]

    @property
    def num_patches(self) -> int:
        return int(self.sky.shape[0])

    def patch_mean(self, per_sample: Float[Array, " S"]) -> Float[Array, " M"]:
        """Mean of a sub-sample quantity over each patch."""
        return jax.ops.segment_sum(per_sample * self.sample_weight, self.sample_patch, num_segments=self.num_patches,
                                   indices_are_sorted=False)

    def exitance(self, direct: Float[Array, "3 M"]) -> Float[Array, "3 M"]:
        """Multi-bounce exitance ``B = (I - rho F)^-1 rho D`` of the patches."""
        # a batched matrix-vector product: XLA:CPU ran it 3.6x faster than the same einsum
        return jax.vmap(jnp.matmul)(self.op, direct)

    def gather(self, B: Float[Array, "3 M"]) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels from patch exitance ``B``: the mean exitance that
        each gather point's rays hit, interpolated to the pixels."""
        # rows of 3 channels: gathering whole rows ran 2x faster than per-channel gathers
        Bz = jnp.concatenate([B.T, jnp.zeros((1, 3), B.dtype)], 0)  # (M + 1, 3), row M: escaped
        Eg = jnp.mean(Bz[self.links], axis=1)  # (Ng, 3)
        Eg = jnp.einsum("nj,njc->nc", self.smooth_w, Eg[self.smooth_idx])  # the grid filter
        out = self.up_w[0][:, None] * Eg[self.up_idx[0]]
        for j in range(1, 4):
            out = out + self.up_w[j][:, None] * Eg[self.up_idx[j]]
        return out.T

    def indirect(self, direct: Float[Array, "3 M"]) -> Float[Array, "3 N"]:
        """Indirect irradiance at the pixels for direct irradiance ``(3, M)`` at the patches."""
        return self.gather(self.exitance(direct))


def sample_unit_terms(samples: Surface, sample_patch, sample_weight, sky, geom: Geometry, lighting, sun_samples: int,
                      seed: int, shadows: bool = True) -> np.ndarray:
    """Unit direct terms of every light of ``lighting`` at the patches, in the Relighter's order
    (ambient = the patch's sky visibility, then suns with their discs as the bake samples them,
    then point lights): ``(1 + S0 + P0, M)`` numpy."""
    from .bake import bake_surface
    from .bake import BakeOptions

    o = BakeOptions(sun_samples=sun_samples, sky_samples=0, seed=seed, shadows=shadows)
    _, _, st, pt = bake_surface(samples, geom, lighting, o)
    M = int(np.asarray(sky).shape[0])
    wt = jnp.asarray(sample_weight, jnp.float32)
    seg = lambda x: np.asarray(jax.ops.segment_sum(x * wt, sample_patch, num_segments=M))
    rows = [np.asarray(sky)] + [seg(st[i]) for i in range(st.shape[0])] + [seg(pt[j]) for j in range(pt.shape[0])]
    return np.stack(rows).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# reflectance from the photo (host side, float64)
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Estimate:
    """Result of :func:`estimate`: ``reflectance (M, 3)``, ``exitance (M, 3)`` under the
    original lighting, the counts of clamped and hidden patches, the fixed point's residual and
    the auto-mode evidence (``indirect_share``, ``bounce_slope``: :func:`bounce_slope`)."""

    reflectance: np.ndarray
    exitance: np.ndarray
    clamped: int
    hidden: int
    visible: int
    residual: float
    indirect_share: float
    bounce_slope: float
    iterations: int


def _gather_np(lay: Layout, B: np.ndarray) -> np.ndarray:
    Bz = np.concatenate([B, np.zeros((1, B.shape[1]))], 0)
    Eg = Bz[lay.links].mean(1)
    Eg = np.einsum("nj,njc->nc", lay.smooth_w, Eg[lay.smooth_idx])
    return np.einsum("nk,nkc->nc", lay.up_w, Eg[lay.up_idx])


def _solve_exitance(rho, F, D, B0=None, tol=1e-7, max_iter=2000):
    """Fixed point ``B = rho (D + F B)`` by Jacobi iteration (a contraction: rows of F sum to at
    most 1 and rho < 1). Raises :class:`NumericalError` if it does not converge."""
    B = rho * D if B0 is None else B0
    scale = max(float(np.max(np.abs(rho * D))), 1e-30)
    for it in range(max_iter):
        Bn = rho * (D + F @ B)
        err = float(np.max(np.abs(Bn - B))) / scale
        B = Bn
        if not np.isfinite(err):
            break
        if err < tol:
            return B, err
    raise NumericalError(f"the indirect-light transfer did not converge (relative change {err:.3g} after "
                         f"{max_iter} sweeps): reflectances too close to 1?")


def bounce_slope(L, D, E, ok, part) -> float:
    """Evidence for indirect light in the photo itself: the within-part regression slope of
    ``y = log(pi L / D)`` (the reflectance the direct model implies) on
    ``x = log((D + E) / D)`` (how much the transport adds). If the photo's light did bounce,
    ``pi L = rho (D + E)`` and ``y = log rho + x``: slope 1; in a world where nothing bounces,
    ``pi L = rho D``: slope 0. Per-part means are removed (albedo differs between parts); the
    texture within a part is noise uncorrelated with ``x``; the 5% most extreme residuals on
    either side are trimmed. ``L, D, E (N, 3)``; returns NaN when ``x`` does not vary."""
    lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])
    l, d, e = lum(L), lum(D), lum(E)
    ok = ok & (l > 0) & (d > 1e-3 * max(float(np.median(d[ok])) if ok.any() else 0.0, 1e-30)) & (e >= 0)
    if ok.sum() < 64:
        return float("nan")
    y = np.log(l[ok] / d[ok])
    x = np.log1p(e[ok] / d[ok])
    p = part[ok]
    uniq, inv = np.unique(p, return_inverse=True)
    cnt = np.bincount(inv)
    x = x - (np.bincount(inv, x) / cnt)[inv]
    y = y - (np.bincount(inv, y) / cnt)[inv]
    lo, hi = np.quantile(y, [0.05, 0.95])
    keep = (y >= lo) & (y <= hi)
    sxx = float(np.sum(x[keep] ** 2))
    if sxx <= 1e-9 * max(int(keep.sum()), 1):
        return float("nan")
    return float(np.sum(x[keep] * y[keep]) / sxx)


def _solve_hidden(rho, F, D, B, hid, tol=1e-7, max_iter=2000):
    """Exitance of the hidden patches ``B_h = rho_h (D_h + F_h. B)`` with the visible ones held
    at their observed values (Jacobi; a contraction since rho < 1)."""
    B = B.copy()
    if not hid.any():
        return B
    Fh = F[hid]
    scale = max(float(np.max(np.abs(B))), 1e-30)
    for _ in range(max_iter):
        new = rho[hid] * (D[hid] + Fh @ B)
        err = float(np.max(np.abs(new - B[hid]))) / scale
        B[hid] = new
        if err < tol:
            return B
    raise NumericalError(f"the indirect light of the surfaces the camera does not see did not converge "
                         f"(relative change {err:.3g} after {max_iter} sweeps)")


def estimate(lay: Layout, photo, reliable, direct_px, direct_patch, part_px, options: TransportOptions) -> Estimate:
    """Patch reflectances consistent with the photo (inverse radiosity, Yu et al. 1999).

    ``photo (N, 3)`` linear, ``reliable (N,)``, ``direct_px (N, 3)`` and ``direct_patch (M, 3)``
    the direct irradiance (sky included) under the original lighting, ``part_px (N,)``.

    A patch with reliable pixels is *visible*: its exitance is observed, ``B = pi mean(L)``.
    The exitance of the hidden patches follows from theirs, ``B_h = rho_h (D_h + F_h. B)``.
    With every exitance known, a visible patch's reflectance is ``sum pi L / sum (D + E)`` over
    its pixels (``E`` gathered from ``B`` at the pixels: dark pixels weigh little); a hidden
    patch takes the median of the visible patches of its part, else the value given for the
    part, else the area-weighted median of every visible patch, else ``prior_reflectance``.
    Hidden reflectances depend on visible ones and back: a few damped rounds. (Iterating on the
    visible exitance as well, ``B_v = rho_v (D + F B)``, is unstable when rho > 1/2 in a closed
    room: its gain at the fixed point is ``-pi L / D``.) The returned exitance is the forward
    solution ``B = rho (D + F B)`` with the final reflectances.
    """
    o = options
    L = np.asarray(photo, np.float64)
    Dp = np.asarray(direct_px, np.float64)
    Dm = np.asarray(direct_patch, np.float64)
    M = lay.num_patches
    F = lay.F.astype(np.float64)
    pp = lay.pixel_patch
    sel = reliable & (pp >= 0)
    given = {int(k): np.asarray(v, np.float64) for k, v in dict(o.part_reflectance).items()}
    cnt = np.bincount(pp[sel], minlength=M)
    num = np.stack([np.bincount(pp[sel], np.pi * L[sel, c], minlength=M) for c in range(3)], 1)
    vis = cnt >= 2
    hid = ~vis
    B = np.zeros((M, 3))
    B[vis] = num[vis] / cnt[vis, None]
    rho = np.full((M, 3), float(o.prior_reflectance))
    for k, v in given.items():
        rho[lay.part == k] = v
    clamped = 0
    for it in range(o.iterations):
        B = _solve_hidden(rho, F, Dm, B, hid)
        E = _gather_np(lay, B)
        den = np.stack([np.bincount(pp[sel], (Dp + E)[sel, c], minlength=M) for c in range(3)], 1)
        ok = vis & np.all(den > 0, 1)
        new = rho.copy()
        new[ok] = num[ok] / den[ok]
        over = np.any(new[ok] > o.max_reflectance, 1)
        clamped = int(over.sum())
        new = np.clip(new, 0.0, o.max_reflectance)
        if ok.any():
            w = lay.area[ok]
            glob = np.array([_weighted_median(new[ok, c], w) for c in range(3)])
        else:
            glob = np.full(3, float(o.prior_reflectance))
        for q in np.unique(lay.part):
            inpart = lay.part == q
            target = inpart & ~ok
            if not target.any():
                continue
            if int(q) in given:
                new[target] = given[int(q)]
            elif (inpart & ok).any():
                new[target] = np.median(new[inpart & ok], 0)
            else:
                new[target] = glob
        # damping of the hidden patches' update (their value feeds back through E)
        rho = np.where(hid[:, None] & (it > 0), 0.5 * (rho + new), new)
        vis_final = ok
    B = _solve_hidden(rho, F, Dm, B, hid)
    E = _gather_np(lay, B)
    Bf, _ = _solve_exitance(rho, F, Dm, B0=B)
    res = float(np.max(np.abs(Bf - rho * (Dm + F @ Bf)))) / max(float(np.max(np.abs(Bf))), 1e-30)
    luma = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])
    v = pp >= 0
    share = float(np.sum(luma(E[v])) / max(np.sum(luma(Dp[v] + E[v])), 1e-30))
    return Estimate(reflectance=rho, exitance=Bf, clamped=clamped, hidden=int(M - vis_final.sum()),
                    visible=int(vis_final.sum()), residual=res, indirect_share=share,
                    bounce_slope=bounce_slope(L, Dp, E, reliable, part_px), iterations=o.iterations)


def _weighted_median(x, w) -> float:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(x[o][min(np.searchsorted(c, 0.5 * c[-1]), len(x) - 1)])


def operator(rho: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(3, M, M)`` float32 ``(I - diag(rho_c) F)^-1 diag(rho_c)``."""
    M = F.shape[0]
    out = np.empty((3, M, M), np.float32)
    I = np.eye(M, dtype=np.float64)
    for c in range(3):
        A = I - rho[:, c, None] * F.astype(np.float64)
        inv = np.linalg.inv(A)
        if not np.all(np.isfinite(inv)):
            raise NumericalError("the indirect-light operator is not finite (singular transfer)")
        out[c] = (inv * rho[None, :, c]).astype(np.float32)
    return out


def device_transport(lay: Layout, rho: np.ndarray) -> Transport:
    """The per-frame :class:`Transport` for a layout and patch reflectances ``(M, 3)``."""
    samples = Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    return Transport(samples=samples, sample_patch=jnp.asarray(lay.sample_patch, jnp.int32),
                     sample_weight=jnp.asarray(lay.sample_weight), sky=jnp.asarray(lay.sky, jnp.float32),
                     op=jnp.asarray(operator(rho, lay.F)), links=jnp.asarray(lay.links, jnp.int32),
                     smooth_idx=jnp.asarray(lay.smooth_idx), smooth_w=jnp.asarray(lay.smooth_w),
                     up_idx=jnp.asarray(lay.up_idx.T), up_w=jnp.asarray(lay.up_w.T),
                     reflectance=jnp.asarray(rho.T, jnp.float32))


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


_indirect = eqx.filter_jit(lambda tr, d: tr.indirect(d))


def decide(est: Estimate) -> bool:
    """The ``auto`` rule: on when the transport predicts indirect light that is a share of the
    photo's light that matters (>= :data:`AUTO_MIN_SHARE`) and the photo shows it: pixels of a
    part that get more bounce light relative to their direct light are brighter in the photo by
    that much (:func:`bounce_slope` >= :data:`AUTO_MIN_SLOPE`; in a world where nothing bounces
    the slope is 0 and the mode stays off)."""
    k = est.bounce_slope
    return bool(est.indirect_share >= AUTO_MIN_SHARE and np.isfinite(k) and k >= AUTO_MIN_SLOPE)


PROBE = TransportOptions(patches=256, patch_samples=4, patch_rays=64, gather_rays=16)


def build(gb, geom: Geometry, fx: float, photo, lighting, sun_terms_px, point_terms_px,
          bake_options, options: TransportOptions = TransportOptions(), clip_level=None, photo_invalid=None,
          layout: Layout | None = None, estimate_only: bool = False):
    """Precompute indirect light for the photo's pixels. ``photo (H, W, 3)`` linear;
    ``sun_terms_px (S0, N)``, ``point_terms_px (P0, N)`` the bake's unit direct terms.
    Returns ``(Indirect, pixel_sky (N,), Estimate)``; the bake's sky is replaced by
    ``pixel_sky`` (the escaped share of the gather rays). ``estimate_only``: stop after the
    reflectance estimate (the ``auto`` probe), returning ``(None, pixel_sky, Estimate)``."""
    t_all = time.perf_counter()
    lay = build_layout(gb, geom, fx, options) if layout is None else layout
    H, W = gb.shape
    N = H * W
    L = np.asarray(photo, np.float64).reshape(N, 3)
    valid = np.asarray(gb.valid).reshape(-1)
    ok = valid & np.all(np.isfinite(L), 1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool).reshape(-1)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, 1)
    L = np.where(np.isfinite(L), L, 0.0)
    t0 = time.perf_counter()
    samples = Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    if geom.num_triangles >= 256:
        samples = samples.with_index(geom)
    units_patch = sample_unit_terms(samples, jnp.asarray(lay.sample_patch, jnp.int32), lay.sample_weight, lay.sky,
                                    geom, lighting,
                                    bake_options.sun_samples, bake_options.seed, bake_options.shadows)
    w = light_weights(lighting).astype(np.float64)
    units_px = np.concatenate([lay.pixel_sky[None].astype(np.float64), np.asarray(sun_terms_px, np.float64),
                               np.asarray(point_terms_px, np.float64)])
    Dp = np.einsum("lc,ln->nc", w, units_px)
    Dm = np.einsum("lc,lm->mc", w, units_patch)
    t_direct = time.perf_counter() - t0
    t0 = time.perf_counter()
    est = estimate(lay, L, ok, Dp, Dm, np.asarray(gb.part).reshape(-1), options)
    t_est = time.perf_counter() - t0
    if estimate_only:
        return None, lay.pixel_sky, est
    t0 = time.perf_counter()
    tr = device_transport(lay, est.reflectance)
    tr = Transport(samples=samples, sample_patch=tr.sample_patch, sample_weight=tr.sample_weight, sky=tr.sky, op=tr.op,
                   links=tr.links, smooth_idx=tr.smooth_idx, smooth_w=tr.smooth_w, up_idx=tr.up_idx, up_w=tr.up_w,
                   reflectance=tr.reflectance)
    t_op = time.perf_counter() - t0
    terms = jnp.stack([_indirect(tr, jnp.asarray(np.broadcast_to(u, (3, len(u))), jnp.float32)) for u in units_patch])
    if not bool(jnp.all(jnp.isfinite(terms))):
        raise NumericalError("indirect light came out non-finite")
    info = {"patches": lay.num_patches, "samples": int(len(lay.sample_patch)), "gather_points": int(len(lay.links)),
            "gather_rays": int(lay.links.shape[1]), "gather_stride": lay.stride, "rays": int(lay.timings["rays"]),
            "clamped_reflectances": est.clamped, "hidden_patches": est.hidden, "visible_patches": est.visible,
            "fixed_point_residual": est.residual, "indirect_share": est.indirect_share,
            "bounce_slope": est.bounce_slope,
            "timings": dict(lay.timings, direct_s=t_direct, estimate_s=t_est, operator_s=t_op,
                            total_s=time.perf_counter() - t_all)}
    return Indirect(transport=tr, terms=terms, info=info), lay.pixel_sky, est
