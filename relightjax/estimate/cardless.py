"""Light estimation without a card: the scene's own cast shadows (after Madsen & Nielsen 2008).

Every visible surface obeys ``pi L = rho_p (I_a sky + E max(0, n.s) V(s))`` with an unknown
albedo per part ``rho_p`` (a nuisance parameter). Two things in the photo are independent of it:

- *where* the shadows are: the sun direction whose hard shadows best split each part into two
  luminance levels (:func:`~relightjax.estimate.sun_search.search_sun`, in :mod:`.sun_search`);
- *how much darker* the shadow is. A pixel pair across a shadow edge on the same plane of the
  same part (the shadowed pixel ``j`` within a few pixels of the lit ``i``, both away from the
  edge's mixed pixels) has the same albedo, so per channel
  ``y_i / y_j = (sky_i + r t_i) / sky_j`` gives the sun/sky ratio ``r = E / I_a`` with the
  albedo cancelled; the median over all pairs is the estimate (:func:`sun_sky_ratio`).

The absolute scale (and the lighting's colour) then needs one known albedo: a part with a
``reflectance`` in scene.yaml or the calibration card's ``albedo``; otherwise the median albedo
of the visible scene is assumed grey 0.5, and the result says ``scale_known: False``.
Relighting is a ratio ``I_r / I_o``, so with the fitted original and a target given relative to
it (the same scale) the unknown scale cancels (docs/calibration.md). :func:`fit_scene_lighting`
runs the whole fit.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..calibrate import NotIdentifiable
from ..errors import SceneError
from ..geometry import Geometry
from ..irradiance import Surface, sky_visibility
from ..lights import Lighting
from ..raster import GBuffer
from . import diagnostics
from .sun_search import LUMA, SceneSamples, scene_samples, search_sun
from ..xla import jit

# SceneSamples, scene_samples and search_sun live in .sun_search and stay importable from here
__all__ = ["SceneFit", "SceneSamples", "fit_scene_lighting", "scene_samples", "search_sun", "sun_sky_ratio"]

# the bounce light sets the absolute scale only where a scale 2x off is this much less likely
# (-log likelihood units; a factor ~10 above "significant" for the pairs' spatial correlation)
BOUNCE_SCALE_MIN = 20.0


def usable_pixels(photo, gb: GBuffer, clip_level=None, photo_invalid=None, exclude_parts=()) -> np.ndarray:
    """``(H, W) bool``: pixels that see geometry, are finite, not clipped, not flagged invalid and
    not on ``exclude_parts``."""
    L = np.asarray(photo, np.float32)
    ok = np.asarray(gb.valid) & np.all(np.isfinite(L), -1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, -1)
    if len(exclude_parts):
        ok &= ~np.isin(np.asarray(gb.part), np.asarray(list(exclude_parts)))
    return ok


def _angle(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _erode(mask, r):
    from scipy import ndimage

    return ndimage.binary_erosion(mask, iterations=r, border_value=0)


def shadow_pairs(t_img, cos_img, part_img, normal_img, usable, gap: int = 2, reach: int = 8, max_pairs: int = 20000,
                 seed: int = 0):
    """Pixel pairs across shadow edges: ``(lit (K, 2), shadowed (K, 2))`` (row, col). Both
    pixels are at least ``gap`` pixels from the edge (mixed pixels excluded), within ``reach``
    of each other, on the same part and plane (normals within 2 degrees), and the shadowed one
    faces the sun (``cos > 0.1``: it is in a cast shadow, not turned away)."""
    from scipy import ndimage

    lit_all = usable & (t_img > 0)
    shade_all = usable & (t_img <= 0) & (cos_img > 0.1)
    L, S = [], []
    for p in np.unique(part_img[usable]):
        on = part_img == p
        lit = _erode(lit_all & on, gap)
        shade = _erode(shade_all & on, gap)
        if lit.sum() < 5 or shade.sum() < 5:
            continue
        dist, (ri, ci) = ndimage.distance_transform_edt(~lit, return_indices=True)
        js = np.nonzero(shade & (dist <= reach))
        if len(js[0]) == 0:
            continue
        li = (ri[js], ci[js])
        same = np.sum(normal_img[js] * normal_img[li], -1) > math.cos(math.radians(2.0))
        L.append(np.stack(li, 1)[same])
        S.append(np.stack(js, 1)[same])
    if not L:
        return np.zeros((0, 2), int), np.zeros((0, 2), int)
    L, S = np.concatenate(L), np.concatenate(S)
    if len(L) > max_pairs:
        sel = np.random.default_rng(seed).choice(len(L), max_pairs, replace=False)
        L, S = L[sel], S[sel]
    return L, S


def _points_surface(gb: GBuffer, pix, geom):
    """The surface at pixels ``pix (K, 2)``, padded to a power of two (at least 1024) so the jitted
    sky visibility compiles once per bucket, not once per pair count."""
    r, c = pix[:, 0], pix[:, 1]
    surf = Surface.from_points(np.asarray(gb.position_internal)[r, c], np.asarray(gb.normal)[r, c],
                               np.asarray(gb.tri_id)[r, c]).with_index(geom)
    return surf.padded(max(1024, 1 << (len(pix) - 1).bit_length()) - len(pix))


sky_visibility_jit = jit(sky_visibility)


def photo_gather(photo, usable, gb: GBuffer, geom: Geometry, camera, pix, rays: int = 64, seed: int = 0):
    """Sky visibility and bounce irradiance at pixels ``pix (K, 2)`` gathered from the photo:
    ``rays`` cosine-weighted rays per point (Embree, through :mod:`relightjax.transport`'s
    tracer); an escaped ray sees the sky, a ray that hits a surface the camera sees there brings
    ``pi L`` of that pixel, one that hits a surface the camera does not see the median ``pi L``
    of that part's usable pixels. Returns ``(sky (K,), bounce (K, 3))`` (photo units)."""
    from ..sampling import cosine_directions
    from ..transport import RayCaster, offset_origins

    r, c = pix[:, 0], pix[:, 1]
    P = np.asarray(gb.position_internal, np.float64)[r, c]
    N = np.asarray(gb.normal, np.float64)[r, c]
    D = cosine_directions(N, rays, seed)  # (K, R, 3)
    O = np.repeat(offset_origins(P, N)[:, None], D.shape[1], 1)
    tracer = RayCaster(geom)
    tri, loc = tracer(O.reshape(-1, 3), D.reshape(-1, 3))
    hit = tri >= 0
    L = np.pi * np.asarray(photo, np.float64)
    part_img = np.asarray(gb.part)
    med = np.zeros((max(int(part_img.max()) + 1, 1), 3))
    for p in range(med.shape[0]):
        on = usable & (part_img == p)
        if on.any():
            med[p] = np.median(L[on], 0)
    val = np.zeros((len(tri), 3))
    tp = np.asarray(geom.part)[np.maximum(tri, 0)]
    val[hit] = med[tp[hit]]
    if hit.any():
        wpts = np.asarray(geom.to_world(loc[hit]), np.float64)
        uv = camera.project_host(wpts)
        pc = wpts @ np.asarray(camera.R).T + np.asarray(camera.t)
        H, W = gb.shape
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (pc[:, 2] > 0) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
        ui, vi = np.clip(ui, 0, W - 1), np.clip(vi, 0, H - 1)
        depth = np.asarray(gb.depth)
        seen = inside & (np.abs(depth[vi, ui] - pc[:, 2]) < 0.01 * pc[:, 2] + 1e-6) & usable[vi, ui]
        hv = np.nonzero(hit)[0]
        val[hv[seen]] = L[vi[seen], ui[seen]]
    K, R = D.shape[:2]
    sky = 1.0 - hit.reshape(K, R).mean(1)
    bounce = val.reshape(K, R, 3).mean(1)
    return sky, bounce


def _solve_pairs(yi, yj, sky_i, sky_j, bi, bj, ti, n: int = 41, levels: int = 3):
    """Per channel ``(I_a, E)`` from pairs: ``y_i / y_j = (I_a sky_i + b_i + E t_i) / (I_a sky_j + b_j)``
    (the albedo cancels; the observed bounce light ``b`` is what fixes the scale), by the least
    absolute log-ratio error (robust to the albedo texture) on nested log-spaced grids of ``I_a``
    and ``r = E / I_a``. Returns ``(I_a (3,), E (3,))``; ``I_a`` may sit at the grid's top end
    when the bounce light is too weak to say (then only ``r`` is measured)."""
    amb, E, sig = np.zeros(3), np.zeros(3), np.zeros(3)
    for c in range(3):
        q = np.log(yi[:, c] / yj[:, c])
        ref = max(float(np.median(bj[:, c])), 1e-6)
        lk, lr = np.linspace(np.log(ref) - 4, np.log(ref) + 6, n), np.linspace(np.log(0.05), np.log(200), n)
        for _ in range(levels):
            K, R = np.meshgrid(np.exp(lk), np.exp(lr), indexing="ij")
            k, r = K.reshape(-1, 1), R.reshape(-1, 1)
            pred = np.log((k * sky_i + bi[:, c] + k * r * ti) / (k * sky_j + bj[:, c]))
            cost = np.abs(pred - q[None]).sum(1)
            i = int(np.argmin(cost))
            bk, br = np.log(k[i, 0]), np.log(r[i, 0])
            dk, dr = 2 * (lk[1] - lk[0]), 2 * (lr[1] - lr[0])
            lk, lr = np.linspace(bk - dk, bk + dk, n), np.linspace(br - dr, br + dr, n)
        amb[c], E[c] = math.exp(bk), math.exp(bk + br)

        def prof(k):  # the cost at scale k with r re-optimised
            r = np.exp(np.linspace(np.log(0.05), np.log(200), 200))[:, None]
            pred = np.log((k * sky_i + bi[:, c] + k * r * ti) / (k * sky_j + bj[:, c]))
            return float(np.abs(pred - q[None]).sum(1).min())

        c0 = prof(amb[c])
        # an L1 fit's -log likelihood is cost / mean|e|: how much worse a scale 2x off is
        sig[c] = min(prof(2 * amb[c]) - c0, prof(amb[c] / 2) - c0) / max(c0 / len(q), 1e-12)
    return amb, E, sig


def sun_sky_ratio(photo, gb: GBuffer, geom: Geometry, s, usable, camera=None, rays: int = 64, seed: int = 0,
                  sky_dirs: int = 128):
    """Per channel ``r = E / I_a`` from pairs across shadow edges (module docstring). With the
    ``camera``, each pair's sky visibility and bounce light are gathered from the photo
    (:func:`photo_gather`) and ``(I_a, E)`` solved by :func:`_solve_pairs` (the bounce light sets
    their scale); without, the sky visibility alone and ``r`` the median of the pairs' ratios.
    Returns ``(r (3,), info, pairs)``; ``pairs`` holds what the scale and the uncertainty need."""
    from ..irradiance import sphere_directions

    surf = Surface.from_points(np.asarray(gb.position_internal).reshape(-1, 3), np.asarray(gb.normal).reshape(-1, 3),
                               np.asarray(gb.tri_id).reshape(-1), np.asarray(gb.valid).reshape(-1)).with_index(
        geom, gb.shape)
    H, W = gb.shape
    s32 = jnp.asarray(s, jnp.float32)
    t_img = np.asarray(diagnostics.sun_term_jit(surf, s32, geom)).reshape(H, W)  # the jit edge_resolution reuses
    cos_img = np.asarray(gb.normal) @ np.asarray(s, np.float32)
    Li, Si = shadow_pairs(t_img, cos_img, np.asarray(gb.part), np.asarray(gb.normal), usable, seed=seed,
                          max_pairs=6000)
    if len(Li) < 20:
        raise NotIdentifiable(f"only {len(Li)} pixel pairs across shadow edges on the same surface: the sun's "
                              "strength against the sky is not identifiable from this photo")
    both = np.concatenate([Li, Si])
    if camera is not None:
        sky, bounce = photo_gather(photo, usable, gb, geom, camera, both, rays, seed)
    else:
        dirs = jnp.asarray(sphere_directions(sky_dirs, seed), jnp.float32)
        sky = np.asarray(sky_visibility_jit(_points_surface(gb, both, geom), dirs, geom))[: len(both)]
        bounce = np.zeros((len(both), 3))
    K = len(Li)
    sky_i, sky_j, b_i, b_j = sky[:K], sky[K:], bounce[:K], bounce[K:]
    Y = np.pi * np.asarray(photo, np.float64)
    yi, yj = Y[Li[:, 0], Li[:, 1]], Y[Si[:, 0], Si[:, 1]]
    ti = t_img[Li[:, 0], Li[:, 1]].astype(np.float64)
    good = (yj > 1e-6).all(1) & (sky_j > 0.05) & (ti > 0.05)
    g = lambda a: a[good]  # noqa: E731
    info = {"pairs": int(good.sum()), "bounce": camera is not None}
    amb_abs = None
    if camera is not None:
        amb_abs, E_abs, sig = _solve_pairs(g(yi), g(yj), g(sky_i), g(sky_j), g(b_i), g(b_j), g(ti))
        r = E_abs / np.where(amb_abs > 0, amb_abs, np.nan)
        info["bounce_scale_significance"] = sig.tolist()
        info["bounce_share_in_shadow"] = float(np.median(g(b_j) @ LUMA / np.maximum(g(yj) @ LUMA, 1e-9)))
    if amb_abs is None or not np.all(np.isfinite(r)) or np.any(r <= 0):
        q = g(yi) / g(yj)
        r = np.median((q * g(sky_j)[:, None] - g(sky_i)[:, None]) / g(ti)[:, None], 0)
        amb_abs = None
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise NotIdentifiable("the shadows are not darker than the lit surfaces next to them: no sun to estimate")
    # per-pair ratios with the bounce light at the fitted scale (for the uncertainty's bootstrap)
    bb = (lambda b: 0.0 * b) if amb_abs is None else (lambda b: b / amb_abs[None])
    rp = ((g(yi) / g(yj)) * (g(sky_j)[:, None] + bb(g(b_j))) - g(sky_i)[:, None] - bb(g(b_i))) / g(ti)[:, None]
    return r, info, dict(rp=rp, Li=g(Li), Si=g(Si), sky_i=g(sky_i), sky_j=g(sky_j), b_i=g(b_i), b_j=g(b_j),
                         t_i=g(ti), t_img=t_img, facing=usable & (cos_img > 0.1), normal=np.asarray(gb.normal), surf=surf,
                         amb_abs=amb_abs)


@dataclasses.dataclass
class SceneFit:
    """Result of :func:`fit_scene_lighting`: ``lighting``; ``sun_direction``; ``ratio (3,)`` ``E / I_a``
    per channel; ``scale_known`` (a known albedo fixed the absolute scale and colour) and
    ``scale_from``; ``diagnostics`` (uncertainties, identifiability, counts)."""

    lighting: Lighting
    sun_direction: np.ndarray
    ratio: np.ndarray
    scale_known: bool
    scale_from: str
    diagnostics: dict


def fit_scene_lighting(photo, gb: GBuffer, geom: Geometry, camera=None, up=(0.0, 0.0, 1.0), usable=None,
                       known_albedo: dict | None = None, sun=None, sun_std_deg: float = 0.0,
                       angular_diameter_deg: float = 0.53, assumed_albedo: float = 0.5,
                       coarse_stride: int | None = None, mid_stride: int | None = None,
                       fine_stride: int | None = None, seed: int = 0) -> SceneFit:
    """Estimate sun direction, sun/sky ratio and (with a known albedo) the absolute lighting from the
    whole photo (module docstring). ``usable (H, W) bool`` (:func:`usable_pixels`);
    ``known_albedo``: ``{part index: (3,) albedo}``; ``sun``: a known direction (e.g. from time and
    place), fixed when ``sun_std_deg == 0``, else a prior of that width. The search's pixel strides
    default to 8, 3 and 2 on a 640-pixel-wide photo and scale with its width (4, 2 and 1 at 200
    pixels: on coarser strides a small photo's shadow edges are a few samples long, and the test
    yard's sun came out 0.68 degrees off at 3 and 2 against 0.38 at 2 and 1)."""
    fine_stride = fine_stride or max(1, round(gb.shape[1] / 320))
    mid_stride = mid_stride or fine_stride + 1
    coarse_stride = coarse_stride or max(4, 4 * fine_stride)
    usable = np.asarray(gb.valid) if usable is None else np.asarray(usable, bool)
    if usable.sum() < 100:
        raise SceneError(f"only {int(usable.sum())} usable photo pixels see the scene's geometry", key="image")
    info: dict = {"source": "scene"}
    fine = scene_samples(photo, gb, geom, usable, fine_stride)
    if sun is not None and sun_std_deg <= 0:
        s = np.asarray(sun, np.float64) / np.linalg.norm(sun)
        info["sun_from"] = "given (fixed)"
    else:
        coarse = scene_samples(photo, gb, geom, usable, coarse_stride)
        mid = scene_samples(photo, gb, geom, usable, mid_stride)
        prior = None if sun is None else (np.asarray(sun, np.float64), float(sun_std_deg))
        s, sinfo = search_sun(coarse, mid, fine, geom, up, prior=prior)
        info.update(sun_from="shadows" if prior is None else f"shadows with a prior of {sun_std_deg} deg",
                    search=sinfo)
    r, rinfo, pairs = sun_sky_ratio(photo, gb, geom, s, usable, camera=camera, seed=seed)
    info.update(rinfo)
    # absolute scale: I_a from the pixels of a part of known albedo, else a grey-world assumption
    Y = np.pi * np.asarray(photo, np.float64)
    part_img = np.asarray(gb.part)
    Li, Si = pairs["Li"], pairs["Si"]
    irr_unit = np.concatenate([pairs["sky_i"][:, None] + r[None] * pairs["t_i"][:, None],
                               np.repeat(pairs["sky_j"][:, None], 3, 1)])  # (2K, 3) direct irradiance / I_a
    bnc = np.concatenate([pairs["b_i"], pairs["b_j"]])
    pix = np.concatenate([Li, Si])
    y = Y[pix[:, 0], pix[:, 1]]
    prt = part_img[pix[:, 0], pix[:, 1]]
    known = {int(k): np.asarray(v, np.float64) for k, v in (known_albedo or {}).items()}
    use = np.isin(prt, list(known)) if known else np.zeros(len(prt), bool)
    if use.sum() >= 20:
        rho = np.stack([known[int(p)] for p in prt[use]])
        # pi L = rho (I_a u + b): I_a = (pi L / rho - b) / u
        amb = np.median((y[use] / rho - bnc[use]) / irr_unit[use], 0)
        scale_known, scale_from = True, "known albedo of parts " + ", ".join(str(p) for p in sorted(set(prt[use])))
    elif (pairs["amb_abs"] is not None and np.all(pairs["amb_abs"] > 0)
          and min(rinfo.get("bounce_scale_significance", [0.0])) > BOUNCE_SCALE_MIN):
        amb = pairs["amb_abs"]
        scale_known = False
        scale_from = ("the bounce light the photo shows (no part of known albedo is seen across a shadow edge): "
                      "a weak constraint; the sun/sky ratio and the direction do not depend on it, and relighting "
                      "with a target given relative to this lighting does not either")
    else:
        amb = np.median(y / irr_unit, 0) / assumed_albedo
        scale_known = False
        scale_from = (f"assumed: the median albedo of the shadow-edge pixels is a grey {assumed_albedo} (no part of "
                      "known albedo is seen across a shadow edge); the sun/sky ratio and the direction do not "
                      "depend on it, and relighting with a target given relative to this lighting does not either")
    E = r * amb
    lt = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
    unc = diagnostics.scene_uncertainty(fine, geom, s, pairs, r)
    if sun is not None and sun_std_deg > 0:  # Gaussian prior x the shadows' Gaussian, in the tangent plane at s
        s_post, cpost = diagnostics.combine_prior(s, np.asarray(unc["sun_covariance_tangent"]), sun, sun_std_deg)
        if _angle(s_post, s) > 0.01:
            s = s_post
            r, rinfo, pairs = sun_sky_ratio(photo, gb, geom, s, usable, camera=camera, seed=seed)
            info.update(rinfo)
        unc.update(diagnostics.direction_summary(cpost, None, s))
    info.update(unc)
    info.update(scale_known=scale_known, scale_from=scale_from, sun_sky_ratio=r.tolist())
    return SceneFit(lighting=lt, sun_direction=s, ratio=r, scale_known=scale_known, scale_from=scale_from,
                    diagnostics=info)
