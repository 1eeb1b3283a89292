"""Light estimation from the calibration card (paper section 5), crude and fitted.

The card (``calibration.parts`` of the mesh and/or ``calibration.mask``) is a white object of
known albedo ``rho`` with several orientations. Each of its pixels obeys the paper's model

    L = gain * rho / pi * (I_a + E * max(0, n.s) * V(s))

in the sun direction ``s``, ambient ``I_a`` and sun irradiance ``E`` (RGB).

- :func:`crude_estimate` is the paper's manual procedure: the sun direction from the shadow of
  an object of known height (its base and shadow-tip pixels), or - when no points are given - the
  best direction on a grid of the hemisphere; ambient from card pixels in shade; sun from card
  pixels in sun against shade, with the cosine fall-off.
- :func:`fit_lighting` is a robust optimistix Levenberg-Marquardt fit of the same model over the
  sun direction (a tangent-plane chart around the current estimate: no arccos, no pole), log
  ambient and log sun RGB (so both stay positive and the problem is scaled), and optionally a log
  gain. Hard visibility has zero gradient, so the fit uses a *soft* visibility
  (:func:`soft_occlusion`) whose width shrinks over the rounds; outlier pixels are down-weighted
  by iteratively reweighted least squares (Cauchy weights); several starts (the crude estimate
  and the best distinct grid directions) guard against wrong basins. It returns the lighting,
  its covariance from ``J^T W J``, residual statistics and the solver's result, and raises
  :class:`~relightjax.errors.NumericalError` for a failed solve or an unidentifiable sun
  (card entirely in shade) instead of returning it silently.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .errors import NumericalError, SceneError
from .geometry import Geometry
from .irradiance import Surface, sun_term
from .lights import Lighting, safe_normalize
from .raster import GBuffer
from .shadow import orthonormal_basis


class CardData(eqx.Module):
    """Card pixels: ``L (3, M)`` observed linear values, ``surf`` their surface samples,
    ``weight (M,)`` (0 for dropped pixels), ``albedo (3,)``, ``pixels (M, 2)`` int (row, col),
    ``footprint`` the median size of a card pixel on the card, internal units (0 if unknown)."""

    L: Float[Array, "3 M"]
    surf: Surface
    weight: Float[Array, " M"]
    albedo: Float[Array, "3"]
    pixels: Array
    footprint: float = eqx.field(static=True, default=0.0)

    @property
    def size(self) -> int:
        return int(self.L.shape[1])


class NotIdentifiable(NumericalError):
    """The data do not determine the sun (e.g. the card is entirely in shade)."""


def card_pixels(photo, gb: GBuffer, part_ids=(), mask=None, albedo=None, clip_level=None,
                photo_invalid=None, camera=None, geom: Geometry | None = None) -> CardData:
    """Select the card's pixels: mesh parts ``part_ids`` and/or a ``mask (H, W)``; drop pixels that
    see no geometry, are clipped (``>= clip_level``), non-finite or flagged invalid. With the
    ``camera`` and ``geom`` the pixel footprint on the card is recorded (it sets the final
    soft-visibility width of the fit)."""
    valid = np.asarray(gb.valid)
    part = np.asarray(gb.part)
    sel = np.zeros_like(valid)
    if len(part_ids):
        sel |= np.isin(part, np.asarray(part_ids))
    if mask is not None:
        sel |= np.asarray(mask, bool)
    sel &= valid
    L = np.asarray(photo, np.float32)
    ok = np.all(np.isfinite(L), -1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, -1)
    rows, cols = np.nonzero(sel)
    if len(rows) == 0:
        raise SceneError("no pixel of the calibration card is visible in the photo", key="calibration")
    pos = np.asarray(gb.position_internal)[rows, cols]
    nrm = np.asarray(gb.normal)[rows, cols]
    tri = np.asarray(gb.tri_id)[rows, cols]
    w = ok[rows, cols].astype(np.float32)
    if w.sum() < 10:
        raise SceneError(f"only {int(w.sum())} usable calibration-card pixels (not clipped, finite); "
                         "at least 10 are needed", key="calibration")
    rho = np.full(3, 0.8, np.float32) if albedo is None else np.asarray(albedo, np.float32)
    Lc = np.where(ok[rows, cols][:, None], L[rows, cols], 0.0)
    footprint = 0.0
    if camera is not None and geom is not None:
        depth = np.asarray(gb.depth)[rows, cols]
        cosv = np.abs(np.sum(nrm * (geom.to_internal(camera.center) - pos), -1)) / np.maximum(
            np.linalg.norm(geom.to_internal(camera.center) - pos, axis=-1), 1e-12)
        footprint = float(np.median(depth / camera.K[0, 0] / np.maximum(cosv, 0.2)) / geom.scale)
    return CardData(L=jnp.asarray(Lc.T), surf=Surface.from_points(pos, nrm, tri), weight=jnp.asarray(w),
                    albedo=jnp.asarray(rho), pixels=jnp.asarray(np.stack([rows, cols], 1)), footprint=footprint)


def soft_occlusion(points: Float[Array, "3 M"], direction: Float[Array, "3"], geom: Geometry, width,
                   ignore_tri=None) -> Float[Array, " M"]:
    """Differentiable occlusion toward a sun, in [0, 1]; the hard test as ``width -> 0``.

    Light-space signed distance of the point's projection to each occluder's nearest edge
    (positive inside), through a logistic of ``width`` (internal units): the shadow edge gets a
    smooth ramp whose position moves with the direction, so the gradient w.r.t. the sun is
    non-zero near shadow edges. The plane-side test (is the triangle between point and sun) is
    kept hard: it only changes where a point crosses an occluder's plane.
    """
    d = direction
    e1, e2 = orthonormal_basis(d)
    V = jnp.stack([geom.v0, geom.v1, geom.v2])  # (3, T, 3)
    X = V @ e1
    Y = V @ e2
    Xn, Yn = jnp.roll(X, -1, 0), jnp.roll(Y, -1, 0)
    area2 = jnp.sum(X * Yn - Y * Xn, 0)
    s = jnp.sign(area2)
    elen = jnp.sqrt((Xn - X) ** 2 + (Yn - Y) ** 2)
    elen = jnp.where(elen > 0, elen, 1.0)
    qx = e1 @ points
    qy = e2 @ points
    # (3 edges, T, M) signed distances
    dist = s[None, :, None] * ((X[..., None] - qx) * (Yn[..., None] - qy) - (Y[..., None] - qy) * (Xn[..., None] - qx)) / elen[..., None]
    # a smooth minimum over the three edges (log-sum-exp at the same width) keeps the gradient
    # continuous where the nearest edge changes
    smin = -width * jax.nn.logsumexp(-dist / width, axis=0)
    inside = jax.nn.sigmoid(smin / width)  # (T, M)
    nd = geom.normal @ d
    front = jax.lax.stop_gradient((geom.plane[:, None] - geom.normal @ points) * jnp.sign(nd)[:, None] > 0)
    use = front & (jnp.abs(area2) > 0)[:, None]
    if ignore_tri is not None:
        use = use & (jnp.arange(geom.num_triangles)[:, None] != ignore_tri[None, :])
    vis = jnp.prod(jnp.where(use, 1.0 - inside, 1.0), axis=0)
    return 1.0 - vis


def card_model(s: Float[Array, "3"], ambient: Float[Array, "3"], sun: Float[Array, "3"], gain, data: CardData,
               geom: Geometry, width=None) -> Float[Array, "3 M"]:
    """Predicted card values ``gain * rho/pi * (I_a + E max(0, n.s) V)``, ``(3, M)``.
    ``width=None`` uses hard visibility."""
    n = data.surf.normal
    cos = jnp.maximum(s @ n, 0.0)
    if width is None:
        term = sun_term(data.surf, s, geom)
    else:
        term = cos * (1.0 - soft_occlusion(data.surf.position, s, geom, width, data.surf.tri))
    irr = ambient[:, None] + sun[:, None] * term[None, :]
    return gain * data.albedo[:, None] / jnp.pi * irr


def _linear_light_fit(term, data: CardData):
    """Closed-form per-channel least squares of ``pi L / rho = I_a + E term`` (weights)."""
    w = np.asarray(data.weight)
    y = np.asarray(data.L) * np.pi / np.asarray(data.albedo)[:, None]
    A = np.stack([np.ones_like(term), term], 1) * w[:, None]
    sol, res, *_ = np.linalg.lstsq(A, (y * w[None]).T, rcond=None)
    amb, sun = np.maximum(sol[0], 1e-6), np.maximum(sol[1], 1e-6)
    r = (A @ np.stack([amb, sun])) - (y * w[None]).T
    return amb, sun, float(np.sum(r * r))


def hemisphere_grid(n: int, up) -> np.ndarray:
    """About ``n`` directions evenly spread over the hemisphere around ``up`` (Fibonacci)."""
    k = np.arange(2 * n) + 0.5
    z = 1 - 2 * k / (2 * n)
    r = np.sqrt(np.maximum(0, 1 - z * z))
    phi = k * math.pi * (3 - math.sqrt(5))
    P = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    up = np.asarray(up, float) / np.linalg.norm(up)
    return P[P @ up > 0.02].astype(np.float32)


_sun_terms_batch = jax.jit(jax.vmap(lambda s, surf, geom: sun_term(surf, s, geom), in_axes=(0, None, None)))


def _terms_and_costs(dirs, data: CardData, geom: Geometry):
    B = 128
    pad = (-len(dirs)) % B
    D = np.concatenate([dirs, np.repeat(dirs[:1], pad, 0)]).astype(np.float32)
    terms = np.concatenate([np.asarray(_sun_terms_batch(jnp.asarray(D[i:i + B]), data.surf, geom))
                            for i in range(0, len(D), B)])[: len(dirs)]
    return terms, np.array([_linear_light_fit(t, data)[2] for t in terms])


def _refine_direction(s, data: CardData, geom: Geometry, radius_deg=4.0, n=256):
    """The best direction (hard visibility, linear light fit) within ``radius_deg`` of ``s``."""
    s = np.asarray(s, np.float64) / np.linalg.norm(s)
    t1 = np.cross(s, [1.0, 0, 0] if abs(s[0]) < 0.9 else [0, 1.0, 0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(s, t1)
    k = np.arange(n) + 0.5
    r = np.radians(radius_deg) * np.sqrt(k / n)
    phi = k * math.pi * (3 - math.sqrt(5))
    D = s + np.tan(r)[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2)
    D = np.concatenate([s[None], D / np.linalg.norm(D, axis=1, keepdims=True)])
    _, costs = _terms_and_costs(D, data, geom)
    return D[int(np.argmin(costs))].astype(np.float32)


def _grid_search(data: CardData, geom: Geometry, up, n=1500, keep=4):
    dirs = hemisphere_grid(n, up)
    terms, costs = _terms_and_costs(dirs, data, geom)
    order = np.argsort(costs)
    picked = []
    for i in order:  # the best few directions at least 15 degrees apart
        if all(np.dot(dirs[i], dirs[j]) < math.cos(math.radians(15)) for j in picked):
            picked.append(i)
        if len(picked) == keep:
            break
    return dirs[picked], terms[picked]


@dataclasses.dataclass
class CrudeResult:
    lighting: Lighting
    sun_direction: np.ndarray
    method: str  # 'shadow' (object of known height) or 'grid'
    n_sun: int
    n_shade: int


def crude_estimate(data: CardData, geom: Geometry, gb: GBuffer | None = None, shadow_base=None, shadow_tip=None,
                   object_height=None, up=(0.0, 0.0, 1.0), angular_diameter_deg=0.53) -> CrudeResult:
    """The paper's section-5 procedure.

    Sun direction: with ``shadow_base``/``shadow_tip`` pixels ``(u, v)`` (an object of height
    ``object_height`` world units standing on a surface, and the tip of its shadow) and the
    G-buffer, ``s = normalize(base + h * n_base - tip)``, with ``n_base`` the surface normal at the
    base; otherwise the best of ~1500 hemisphere directions around ``up`` (a crude automatic
    stand-in for the paper's measurement). Then, with card pixels classified in sun/shade by the
    shadow rays of that direction: ``I_a = median(pi L / rho)`` in shade and
    ``E = median((pi L / rho - I_a) / cos)`` in sun.
    """
    if shadow_base is not None and shadow_tip is not None and object_height is not None:
        if gb is None:
            raise ValueError("the shadow construction needs the G-buffer")
        (ub, vb), (ut, vt) = (np.round(np.asarray(p, float)).astype(int) for p in (shadow_base, shadow_tip))
        H, W = gb.shape
        for name, (u, v) in (("shadow_base", (ub, vb)), ("shadow_tip", (ut, vt))):
            if not (0 <= u < W and 0 <= v < H) or not bool(gb.valid[v, u]):
                raise SceneError(f"pixel ({u}, {v}) does not see the scene's geometry", key=name)
        pb = geom.to_world(np.asarray(gb.position_internal[vb, ub]))
        pt = geom.to_world(np.asarray(gb.position_internal[vt, ut]))
        nb = np.asarray(gb.normal[vb, ub], float)
        top = pb + float(object_height) * nb
        s = top - pt
        s = s / np.linalg.norm(s)
        method = "shadow"
    else:
        dirs, _ = _grid_search(data, geom, up, keep=1)
        s = _refine_direction(dirs[0], data, geom, radius_deg=3.0).astype(float)
        method = "grid"
    s32 = jnp.asarray(s, jnp.float32)
    term = np.asarray(sun_term(data.surf, s32, geom))
    w = np.asarray(data.weight) > 0
    y = np.asarray(data.L).T * np.pi / np.asarray(data.albedo)[None]
    shade = w & (term <= 0)
    sun = w & (term > 0.2)
    if sun.sum() == 0:
        raise NotIdentifiable("no calibration-card pixel is in direct sun: the sun is not identifiable")
    if shade.sum() >= 10:
        amb = np.median(y[shade], 0)
        E = np.median((y[sun] - amb) / term[sun][:, None], 0)
    else:
        # every card face is lit: the paper's shade measurement is missing, so ambient is the
        # intercept of the cosine fall-off over the lit faces (needs faces of different slopes)
        amb, E, _ = _linear_light_fit(term, data)
    amb, E = np.maximum(amb, 0.0), np.maximum(E, 0.0)
    lt = Lighting.create(ambient=np.maximum(amb, 0.0), suns=[(s, E, angular_diameter_deg)])
    return CrudeResult(lighting=lt, sun_direction=s, method=method, n_sun=int(sun.sum()), n_shade=int(shade.sum()))


@dataclasses.dataclass
class LightFit:
    """Result of :func:`fit_lighting`.

    ``lighting`` the fitted lighting (one sun + ambient); ``sun_std_deg`` the 1-sigma angular
    uncertainty of the sun direction (largest axis); ``ambient_std``/``sun_std`` RGB 1-sigma;
    ``covariance (p, p)`` of the parameters ``(t1, t2, log I_a (3), log E (3))`` from
    ``sigma^2 (J^T W J)^-1``; residual statistics in the photo's units; ``result`` the solver's
    result of the winning start; ``starts`` how many starts were tried.
    """

    lighting: Lighting
    sun_direction: np.ndarray
    sun_std_deg: float
    ambient_std: np.ndarray
    sun_std: np.ndarray
    covariance: np.ndarray
    residual_rms: float
    residual_median_abs: float
    inlier_fraction: float
    n_pixels: int
    n_sunlit: int
    result: str
    steps: int
    starts: int
    cost: float


def _chart(s0):
    e1, e2 = orthonormal_basis(s0)
    return lambda t: safe_normalize(s0 + t[0] * e1 + t[1] * e2)


def _residuals(y, args):
    s0, width, w, data, geom, scale = args
    s = _chart(s0)(y["t"])
    pred = card_model(s, jnp.exp(y["la"]), jnp.exp(y["ls"]), 1.0, data, geom, width)
    return (jnp.sqrt(w)[None, :] * (pred - data.L) / scale).reshape(-1)


@eqx.filter_jit
def _solve(y0, s0, width, w, data, geom, scale, rtol, max_steps):
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=rtol * 1e-2)
    sol = optx.least_squares(_residuals, solver, y0, args=(s0, width, w, data, geom, scale),
                             max_steps=max_steps, throw=False)
    r = _residuals(sol.value, (s0, width, w, data, geom, scale))
    return sol.value, sol.result, sol.stats["num_steps"], r


def fit_lighting(data: CardData, geom: Geometry, init: Lighting | None = None, up=(0.0, 0.0, 1.0),
                 widths=(9.0, 3.0, 1.0), irls_rounds: int = 2, n_starts: int = 3,
                 angular_diameter_deg: float = 0.53, rtol: float = 1e-6, max_steps: int = 200) -> LightFit:
    """Fit sun direction, ambient and sun RGB to the card's pixels (see the module docstring).

    ``init``: a starting lighting (e.g. the crude estimate), tried first; ``widths``: the soft
    visibility schedule in units of the final width, whose logistic edge has the spread of the
    photo's shadow edges: a pixel's box filter over its footprint on the card combined with the
    sun's penumbra at half the card's size;
    ``irls_rounds``: Cauchy reweighting rounds at each width; ``n_starts``: extra starts from
    the best distinct hemisphere-grid directions. Raises :class:`NotIdentifiable` when no card
    pixel is in direct sun under the fit, :class:`NumericalError` when every start failed.
    """
    M = data.size
    w_data = np.asarray(data.weight, np.float32)
    Lnp = np.asarray(data.L)
    scale = jnp.float32(max(float(np.median(Lnp[:, w_data > 0])), 1e-6))
    P = np.asarray(data.surf.position)[:, w_data > 0]
    card_radius = float(np.max(np.linalg.norm(P - P.mean(1, keepdims=True), axis=0)))
    # match the spread of the photo's shadow edges: a pixel's box filter (std F / sqrt 12) and the
    # sun's penumbra at about half the card's size (a disc of diameter p: std p / 4); a logistic
    # of scale w has std pi w / sqrt 3
    penumbra = math.radians(angular_diameter_deg) * 0.5 * card_radius
    std = math.hypot(data.footprint / math.sqrt(12.0), penumbra / 4.0)
    final = max(std * math.sqrt(3.0) / math.pi, 1e-6 * card_radius)
    widths = tuple(float(f) * final for f in widths)
    starts = []
    if init is not None and init.num_suns:
        starts.append(np.asarray(init.sun_direction[0], np.float32))
    grid_dirs, grid_terms = _grid_search(data, geom, up, keep=n_starts)
    starts += [d for d in grid_dirs]
    good = w_data > 0

    def reweight(r, w):
        # Cauchy weights; the scale is robust (median residual) but floored at 20% of the signal,
        # so on clean data the few shadow-edge pixels - the informative ones - keep their weight
        rr = np.asarray(r).reshape(3, M)
        rp = np.sqrt(np.sum(rr ** 2, 0)) / np.sqrt(np.maximum(np.asarray(w), 1e-12))
        c = max(4.0 * 1.4826 * float(np.median(rp[good])), 0.2)  # residuals are in units of `scale`
        return jnp.asarray(np.where(good, w_data / (1.0 + (rp / c) ** 2), 0.0).astype(np.float32))

    def run(s0, y, w, schedule, rounds):
        """Least squares through the width schedule, then ``rounds - 1`` reweighted solves at the
        last width (reweighting before convergence would down-weight exactly the shadow-edge
        pixels that a slightly wrong direction mispredicts)."""
        result, steps, r = None, 0, None
        plan = [(wd, False) for wd in schedule] + [(schedule[-1], True)] * (rounds - 1)
        for width, rew in plan:
            if rew:
                w = reweight(r, w)
            y, result, n, r = _solve(y, s0, jnp.float32(width), w, data, geom, scale, rtol, max_steps)
            steps += int(n)
            # recentre the chart on the new direction so t stays small (no drift, no pole)
            s0 = _chart(s0)(y["t"])
            y = {**y, "t": jnp.zeros(2, jnp.float32)}
        return dict(y=y, s0=s0, w=w, r=r, cost=_select_cost(y, s0), result=result, steps=steps,
                    ok=bool(result == optx.RESULTS.successful))

    def _select_cost(y, s0):
        # starts are compared on one footing: the unweighted mean per-pixel error of the hard
        # model (IRLS weights differ between starts, so their weighted costs do not compare)
        pred = card_model(_chart(s0)(y["t"]), jnp.exp(y["la"]), jnp.exp(y["ls"]), 1.0, data, geom)
        e = np.sqrt(np.sum((np.asarray(pred) - Lnp) ** 2, 0))[w_data > 0]
        return float(np.mean(e))

    # every start through the whole width schedule (one reweighting per width), the best final
    # cost wins and gets the remaining reweighting rounds at the final width
    cands = []
    for s_start in starts:
        s0 = jnp.asarray(_refine_direction(s_start, data, geom))
        amb, sun, _ = _linear_light_fit(np.asarray(sun_term(data.surf, s0, geom)), data)
        y = {"t": jnp.zeros(2, jnp.float32), "la": jnp.log(jnp.asarray(amb, jnp.float32)),
             "ls": jnp.log(jnp.asarray(sun, jnp.float32))}
        cands.append(run(s0, y, jnp.asarray(w_data), widths, 1))
    first = min(cands, key=lambda c: (not c["ok"], c["cost"]))
    best = run(first["s0"], first["y"], first["w"], widths[-1:], irls_rounds + 1)
    best["steps"] += sum(c["steps"] for c in cands)
    if not best["ok"]:
        raise NumericalError(f"the light fit did not converge from any of {len(starts)} starts "
                             f"(solver result: {best['result']})")
    y, s0, w = best["y"], best["s0"], best["w"]
    s = np.asarray(_chart(s0)(y["t"]))
    hard = np.asarray(sun_term(data.surf, jnp.asarray(s), geom))
    n_lit = int(np.sum((hard > 0.05) & (w_data > 0)))
    if n_lit < max(10, int(0.01 * M)):
        raise NotIdentifiable(f"only {n_lit} calibration-card pixels are in direct sun under the best fit: "
                              "the sun direction and strength are not identifiable from this photo")
    # uncertainty at the final width, with the final robust weights
    args = (s0, jnp.float32(widths[-1]), w, data, geom, scale)
    flat, unravel = jax.flatten_util.ravel_pytree(y)
    J = np.asarray(jax.jacfwd(lambda v: _residuals(unravel(v), args))(flat), np.float64) * float(scale)
    r = np.asarray(best["r"], np.float64) * float(scale)
    dof = max(len(r) - len(flat), 1)
    sigma2 = float(np.sum(r ** 2) / dof)
    JTJ = J.T @ J
    cov = sigma2 * np.linalg.pinv(JTJ)
    # ravel order of the dict: la (3), ls (3), t (2)
    cov_t = cov[6:8, 6:8]
    sun_std_deg = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(cov_t).max(), 0.0))))
    amb = np.exp(np.asarray(y["la"], np.float64))
    E = np.exp(np.asarray(y["ls"], np.float64))
    rp = np.asarray(best["r"]).reshape(3, M) * float(scale) / np.sqrt(np.maximum(np.asarray(w), 1e-12))
    resid = np.sqrt(np.sum(rp ** 2, 0))[w_data > 0]
    inl = float(np.mean((np.asarray(w)[w_data > 0] / w_data[w_data > 0]) > 0.5))
    lt = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
    return LightFit(lighting=lt, sun_direction=s, sun_std_deg=sun_std_deg,
                    ambient_std=amb * np.sqrt(np.maximum(np.diag(cov)[0:3], 0)),
                    sun_std=E * np.sqrt(np.maximum(np.diag(cov)[3:6], 0)), covariance=cov,
                    residual_rms=float(np.sqrt(np.mean(resid ** 2))), residual_median_abs=float(np.median(resid)),
                    inlier_fraction=inl, n_pixels=int(np.sum(w_data > 0)), n_sunlit=n_lit,
                    result="successful", steps=best["steps"], starts=len(starts), cost=best["cost"])
