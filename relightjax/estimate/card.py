"""The card fit made honest: faces no lighting explains are excluded and named, the sun
direction's uncertainty combines the faces' shading and the shadow edges as information (each only
along the axes it informs) plus the faces' model error, a not-identifiable sun (a one-parameter
family, or a second minimum as good as the first) is reported as such, and a known sun (time and
place) fixes or constrains the direction.

:func:`fit_card` wraps :func:`relightjax.calibrate.fit_lighting` (which stays the optimiser).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..calibrate import CardData, LightFit, NotIdentifiable, fit_lighting, hidden_sun_at, linearised_hidden
from ..geometry import Geometry
from ..lights import Lighting
from . import diagnostics as dg

__all__ = ["CardFit", "card_direction_pieces", "card_direction_uncertainty", "design_effect", "direction_covariance",
           "fit_card", "fit_intensities", "shading_jacobian"]

CARD_TILE = 4
# the card model's error per planar face (1 sigma, relative, common to R, G, B): of the face's whole
# level (at the true lighting the demo's per-face mean residuals are within 0.8%) and of its indirect
# part (the gathered sky and bounce light). IND_REL is calibrated: the smallest of 0, 0.02, 0.03, 0.05,
# 0.075, 0.1 whose 2-sigma region held the true sun in >= 90% of the demo's and the small courtyard
# card's Mitsuba cases (docs/calibration.md)
FACE_REL = 0.005
IND_REL = 0.05
# a second minimum: another start this far away (deg) at a cost within this factor of the winner's
ALT_DEG = 5.0
ALT_COST = 1.1


@dataclasses.dataclass
class CardFit:
    """``lighting``, ``sun_direction``, ``fit`` (the :class:`~relightjax.calibrate.LightFit` of the
    final solve, None with a fixed sun), ``diagnostics`` (a JSON-able dict), ``data`` (the card data
    of the final solve: faces found unexplained carry weight 0)."""

    lighting: Lighting
    sun_direction: np.ndarray
    fit: LightFit | None
    diagnostics: dict
    data: CardData | None = None  # the card data of the final fit (faces excluded: weight 0)


def _design(data: CardData, geom: Geometry, s):
    """Per channel ``y_c = pi L_c / rho_c - bounce_c`` and ``X_c = [sky_c, term + hidden_c]``."""
    L = np.asarray(data.L, np.float64)
    rho = np.asarray(data.albedo, np.float64)
    s32 = jnp.asarray(s, jnp.float32)
    term = np.asarray(dg.sun_term_jit(data.surf, s32, geom), np.float64)
    ind = data.indirect
    if ind is None:
        sky, bounce, hid = np.ones_like(L), np.zeros_like(L), np.zeros_like(L)
    else:
        sky, bounce = np.asarray(ind.sky, np.float64), np.asarray(ind.bounce, np.float64)
        hid = hidden_sun_at(ind, s32, geom)
    y = np.pi * L / rho[:, None] - bounce
    X = np.stack([sky, term[None] + hid], -1)  # (3, M, 2)
    return y, X, rho


def fit_intensities(data: CardData, geom: Geometry, s, weight=None, irls_rounds: int = 3):
    """Ambient and sun RGB at a fixed sun ``s``: per channel weighted linear least squares of
    the card model (linear in ``I_a, E`` there), Cauchy-reweighted. Returns ``(ambient (3,),
    sun (3,), cov (6, 6) of (I_a, E), n_lit)``; the covariance is the tile sandwich."""
    y, X, rho = _design(data, geom, s)
    w0 = np.asarray(data.weight if weight is None else weight, np.float64)
    M = y.shape[1]
    w = w0.copy()
    for it in range(irls_rounds + 1):
        b = np.stack([np.linalg.lstsq(X[c] * np.sqrt(w)[:, None], y[c] * np.sqrt(w), rcond=None)[0] for c in range(3)])
        res = np.stack([y[c] - X[c] @ b[c] for c in range(3)])  # (3, M)
        rp = np.sqrt(np.sum(res ** 2, 0))
        good = w0 > 0
        cs = max(4 * 1.4826 * float(np.median(rp[good])), 0.2 * float(np.median(np.abs(y[:, good]))))
        w = np.where(good, w0 / (1 + (rp / cs) ** 2), 0.0)
    J = np.zeros((3 * M, 6))
    r = np.zeros(3 * M)
    sw = np.sqrt(w)
    for c in range(3):  # parameters (I_a r, g, b, E r, g, b); rows channel-major; photo units
        J[c * M:(c + 1) * M, c] = sw * X[c][:, 0] * rho[c] / np.pi
        J[c * M:(c + 1) * M, 3 + c] = sw * X[c][:, 1] * rho[c] / np.pi
        r[c * M:(c + 1) * M] = sw * res[c] * rho[c] / np.pi
    tiles = np.tile(dg.tiles_of(np.asarray(data.pixels)), 3)
    cov_sw, cov_cl = dg.sandwich_covariance(J, r, tiles)
    cov = cov_sw if np.trace(cov_sw) >= np.trace(cov_cl) else cov_cl
    n_lit = int(np.sum((X[1][:, 1] > 0.05) & (w0 > 0)))
    return np.maximum(b[:, 0], 0.0), np.maximum(b[:, 1], 0.0), cov, n_lit


def card_direction_pieces(fit: LightFit, data: CardData, geom: Geometry) -> dict:
    """The numpy arrays the card's direction covariance is built from (:func:`direction_covariance`),
    at the fit's sun ``s``: the card model's terms (``L, rho, sky, bounce, term, hid`` as in
    :func:`_design`, ``lit`` the hard visibility, ``normal (3, M)``, ``G (3, 3, M)`` the hidden points'
    sun term linearised at ``s``), the fit's lighting (``ambient, sun``), final weights ``w``, pixel
    ``pixels`` and planar ``face`` ids, the chart basis ``s, e1, e2``, and the shadow edges'
    ``flips`` (:func:`~relightjax.estimate.diagnostics.edge_resolution`) and length ``edge_len``."""
    s = np.asarray(fit.sun_direction, np.float64)
    s, e1, e2 = dg.chart_basis(s)
    y, X, rho = _design(data, geom, s)
    ind = data.indirect
    M = data.size
    G = (np.zeros((3, 3, M)) if ind is None else
         np.asarray(linearised_hidden(ind, jnp.asarray(s, jnp.float32), geom), np.float64))
    used = np.asarray(fit.weight) > 0  # faces excluded, pixels dropped: no edge information from them
    flips, lit = dg.edge_resolution(data.surf, geom, s, mask=used)
    pix = np.asarray(data.pixels)
    Hh, Ww = pix.max(0) + 2
    nrm = np.asarray(data.surf.normal, np.float64)
    lit_img, facing, n_img = np.zeros((Hh, Ww), bool), np.zeros((Hh, Ww), bool), np.zeros((Hh, Ww, 3))
    lit_img[pix[:, 0], pix[:, 1]] = lit
    facing[pix[:, 0], pix[:, 1]] = ((nrm.T @ s) > 0.1) & used
    n_img[pix[:, 0], pix[:, 1]] = nrm.T
    e = 0.5 * float(dg.cast_edges(lit_img, facing, n_img).sum())  # both sides are marked
    face, _ = dg.card_faces(data, geom)
    L = np.asarray(data.L, np.float64)
    return {"s": s, "e1": e1, "e2": e2, "L": L, "rho": rho, "y": y, "X": X, "lit": np.asarray(lit, bool), "normal": nrm,
            "G": G, "ambient": np.asarray(fit.lighting.ambient, np.float64),
            "sun": np.asarray(fit.lighting.sun_irradiance[0], np.float64), "w": np.asarray(fit.weight, np.float64),
            "w0": np.asarray(data.weight, np.float64), "pixels": pix, "face": face, "flips": flips,
            "edge_len": np.float64(e), "J": np.asarray(fit.jacobian), "r": np.asarray(fit.residuals),
            "t_index": np.asarray(fit.param_index["t"])}


def shading_jacobian(p: dict):
    """``(J (3 M, 8), r (3 M,))``: the card model's Jacobian with the visibility frozen at the fit's
    sun (the faces' cosine shading alone: ``d/dt_k`` of ``max(0, n.s) V + hidden`` is ``lit n.e_k +
    G e_k``, columns ``t (2), I_a (3), E (3)``) and its residuals at the fitted lighting, rows
    channel-major, weighted by ``sqrt(w)``, photo units."""
    M = p["w"].shape[0]
    sw = np.sqrt(p["w"])
    J, r = np.zeros((3 * M, 8)), np.zeros(3 * M)
    ne = np.stack([p["normal"].T @ p["e1"], p["normal"].T @ p["e2"]], 1) * p["lit"][:, None]  # (M, 2)
    for c in range(3):
        k = p["rho"][c] / np.pi * sw
        rows = slice(c * M, (c + 1) * M)
        gh = np.stack([p["G"][c].T @ p["e1"], p["G"][c].T @ p["e2"]], 1)  # (M, 2)
        J[rows, :2] = (k * p["sun"][c])[:, None] * (ne + gh)
        J[rows, 2 + c] = k * p["X"][c][:, 0]
        J[rows, 5 + c] = k * p["X"][c][:, 1]
        r[rows] = k * (p["y"][c] - p["X"][c] @ np.array([p["ambient"][c], p["sun"][c]]))
    return J, r


def _profiled(J: np.ndarray, t_cols) -> np.ndarray:
    """The ``t`` block of the information ``J^T J`` with the other columns profiled out (Schur)."""
    t = np.asarray(t_cols)
    o = np.setdiff1d(np.arange(J.shape[1]), t)
    A = J.T @ J
    return A[np.ix_(t, t)] - A[np.ix_(t, o)] @ np.linalg.pinv(A[np.ix_(o, o)]) @ A[np.ix_(o, t)]


def design_effect(r: np.ndarray, pixels: np.ndarray, used: np.ndarray, tile: int = CARD_TILE) -> float:
    """How much the residuals' tile sums vary beyond independent pixels: ``sum_b (sum_{i in b} r_i)^2 /
    sum_i r_i^2`` over ``tile`` x ``tile`` tiles, per channel (rows channel-major), averaged; the
    residuals winsorised at 3 robust sigma (the shadow edges' few large ones would dominate). 1
    for independent noise, the pixels per tile for errors constant over a tile."""
    M = pixels.shape[0]
    _, inv = np.unique(dg.tiles_of(pixels[used], tile), return_inverse=True)
    out = []
    for c in range(3):
        x = r[c * M:(c + 1) * M][used]
        sd = 1.4826 * float(np.median(np.abs(x - np.median(x))))
        x = np.clip(x, -3 * sd, 3 * sd)
        out.append(float(np.sum(np.bincount(inv, weights=x) ** 2) / max(float(np.sum(x * x)), 1e-300)))
    return min(max(float(np.mean(out)), 1.0), float(tile * tile))


def direction_covariance(p: dict, edge_px: float = dg.EDGE_PX, face_rel: float = FACE_REL,
                         ind_rel: float = IND_REL, tile: int = CARD_TILE) -> dict:
    """The card's sun-direction covariance (tangent basis ``e1, e2``, radians^2) from
    :func:`card_direction_pieces`, built from *information*, not by adding covariances:

    - the faces' shading: :func:`shading_jacobian` (visibility frozen: the cosines alone), the
      intensities profiled out, noise ``sigma^2`` (MAD of its residuals) x the residuals'
      :func:`design_effect`;
    - the shadow edges, only along the directions that move an edge (``Q``,
      :func:`~relightjax.estimate.diagnostics.edge_information`; one straight edge informs one
      axis): along each axis ``v`` of ``Q`` the edge position is known to ``edge_px`` (resolution)
      and to the noise's share of the fit's own soft-visibility Jacobian beyond the shading
      (``v^T (I_fit - I_shading) v``), the two errors added in pixels^2;
    - the faces' model error: each planar face's level may be off by ``face_rel`` and its indirect
      part (sky x ambient + bounce) by ``ind_rel`` (relative, 1 sigma, independent per face, common
      to the three channels); the fit does not know it, so it is propagated through the estimator
      as a bias, ``C (sum_f rel_f^2 g_f g_f^T) C / s2^2`` (``g_f`` the profiled score of the change),
      not added as information.

    Returns ``cov`` and the parts (``cov_noise``: shading and edges without the face term,
    ``cov_face_bias``, ``cov_shading``, ``info_shading``, ``info_edge``, ``info_edge_unit`` = ``Q``),
    ``sigma`` and ``deff`` (the noise is ``sigma^2 deff``)."""
    J, r = shading_jacobian(p)
    good = p["w"] > 0
    used = np.tile(good, 3)
    ru = r[used]
    sigma = 1.4826 * float(np.median(np.abs(ru - np.median(ru))))
    deff = design_effect(r, p["pixels"], good, tile)
    s2 = max(sigma * sigma * deff, 1e-300)
    info_s = _profiled(J, [0, 1]) / s2
    Q = dg.edge_information(p["flips"], float(p["edge_len"]))
    info_e = np.zeros((2, 2))
    if p.get("J") is not None and np.size(p["J"]):
        info_fit = _profiled(np.asarray(p["J"], np.float64), np.asarray(p.get("t_index", [6, 7]))) / s2
        en = info_fit - info_s  # what the soft shadow edges add to the shading in the fit itself
    else:
        en = np.full((2, 2), np.inf)
    lam, V = np.linalg.eigh(Q)
    for k in range(2):
        v = V[:, k]
        if lam[k] <= 1e-9 * max(lam.max(), 1e-30):
            continue
        noise = float(v @ en @ v) if np.all(np.isfinite(en)) else np.inf
        var = edge_px ** 2 / lam[k] + (1.0 / noise if noise > 0 else np.inf)  # radians^2 along v
        if np.isfinite(var):
            info_e += np.outer(v, v) / var
    cov_n = _inv_psd(info_s + info_e)
    # the faces' bias: theta_err = C (sum_f b_f g_f) / s2, g_f the profiled score of a change u_f of
    # face f's level - its total (face_rel) and its indirect part (ind_rel: the gathered sky and bounce)
    M = p["w"].shape[0]
    sw = np.sqrt(p["w"])
    tot, ind = np.zeros(3 * M), np.zeros(3 * M)
    for c in range(3):
        k = p["rho"][c] / np.pi * sw
        bounce = np.pi * p["L"][c] / p["rho"][c] - p["y"][c]
        ind[c * M:(c + 1) * M] = k * (p["ambient"][c] * p["X"][c][:, 0] + bounce)
        tot[c * M:(c + 1) * M] = k * (p["X"][c] @ np.array([p["ambient"][c], p["sun"][c]]) + bounce)
    A = J.T @ J
    Ao = np.linalg.pinv(A[2:, 2:])
    B = np.zeros((2, 2))
    for f in np.unique(p["face"][good]):
        on = np.tile(p["face"] == f, 3)
        for u, rel in ((tot * on, face_rel), (ind * on, ind_rel)):
            g = J[:, :2].T @ u - A[:2, 2:] @ (Ao @ (J[:, 2:].T @ u))
            B += rel * rel * np.outer(g, g)
    cov_b = cov_n @ B @ cov_n / (s2 * s2)
    return {"cov": cov_n + cov_b, "cov_noise": cov_n, "cov_face_bias": cov_b, "cov_shading": _inv_psd(info_s),
            "info_edge_unit": Q, "info_shading": info_s, "info_edge": info_e, "sigma": sigma, "deff": deff}


def _inv_psd(info: np.ndarray) -> np.ndarray:
    """The covariance of an information matrix; a direction it does not inform gets a 1e6-radian
    (i.e. unbounded) variance instead of an Inf (so the summary reports it as not identifiable)."""
    w, V = np.linalg.eigh(0.5 * (info + info.T))
    w = np.maximum(w, 1e-12)
    return (V / w) @ V.T


def card_direction_uncertainty(fit: LightFit, data: CardData, geom: Geometry) -> dict:
    """The sun direction's covariance (:func:`direction_covariance`: shading and edge information
    added, the faces' model error propagated) and its summary
    (:func:`~relightjax.estimate.diagnostics.direction_summary`: ``sun_std_deg``, axes,
    identifiability); the intensities' 1-sigmas from the fit's MAD-noise covariance times the
    residuals' design effect."""
    p = card_direction_pieces(fit, data, geom)
    d = direction_covariance(p)
    s = p["s"]
    out = dg.direction_summary(d["cov"], None, s)
    def big(c):
        return float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(c).max(), 0.0))))

    Q = d["info_edge_unit"]
    out.update(sun_std_noise_deg=big(d["cov_noise"]), sun_std_face_bias_deg=big(d["cov_face_bias"]),
               sun_std_shading_deg=big(d["cov_shading"]),
               # the edges alone, along the axis they inform best (the other may be uninformed)
               sun_std_resolution_deg=(float(np.degrees(dg.EDGE_PX / np.sqrt(np.linalg.eigvalsh(Q).max())))
                                       if np.linalg.eigvalsh(Q).max() > 0 else None),
               cov_noise_tangent=d["cov_noise"].tolist(), cov_face_bias_tangent=d["cov_face_bias"].tolist(),
               info_edge_unit_tangent=Q.tolist(), cov_resolution_unit_tangent=None)
    M = data.size
    _, cov_cl = dg.sandwich_covariance(fit.jacobian, fit.residuals, np.tile(dg.tiles_of(np.asarray(data.pixels), CARD_TILE), 3))
    cov = cov_cl * d["deff"]
    amb = np.asarray(fit.lighting.ambient, np.float64)
    E = np.asarray(fit.lighting.sun_irradiance[0], np.float64)
    out.update(ambient_std=(amb * np.sqrt(np.maximum(np.diag(fit.block("la", cov=cov)), 0))).tolist(),
               sun_std=(E * np.sqrt(np.maximum(np.diag(fit.block("ls", cov=cov)), 0))).tolist(),
               edge_pixels=round(float(p["edge_len"])), card_pixels_used=int(np.sum(p["w"][:M] > 0)),
               covariance_kind=(f"information: shading (MAD noise x design effect {d['deff']:.1f}) + edges "
                                f"({dg.EDGE_PX} px); face bias {FACE_REL:g} of the level, {IND_REL:g} of the indirect light"))
    return out


def fit_card(data: CardData, geom: Geometry, init: Lighting | None = None, up=(0.0, 0.0, 1.0), part_names=None,
             sun=None, sun_std_deg: float = 0.0, angular_diameter_deg: float = 0.53, exclude_faces: bool = True,
             **fit_kw) -> CardFit:
    """The card fit with diagnostics (module docstring). ``sun``: a known direction, fixed when
    ``sun_std_deg == 0`` (only intensities are fitted), else a Gaussian prior of that 1-sigma
    width combined with the fit's direction covariance. ``exclude_faces``: find and drop
    faces no lighting explains (:func:`~relightjax.estimate.diagnostics.outlier_faces`)."""
    info: dict = {"source": "card", "card_pixels": data.size, "card_pixels_dropped": int(np.sum(np.asarray(data.weight) <= 0))}
    face, names = dg.card_faces(data, geom, part_names)
    info["card_faces"] = len(names)
    raw_w = np.asarray(data.weight)

    def faces_check(s, d):
        if not exclude_faces:
            return d, {"excluded": [], "scores": {}, "clipped_faces": []}
        o = dg.outlier_faces(d, geom, s, face, names, raw_weight=raw_w)
        if o["excluded"]:
            d = dataclasses.replace(d, weight=jnp.asarray(o["weight"]))
        return d, o

    if sun is not None and sun_std_deg <= 0:
        s = np.asarray(sun, np.float64) / np.linalg.norm(sun)
        data, o = faces_check(s, data)
        amb, E, cov, n_lit = fit_intensities(data, geom, s)
        if n_lit < 10:
            raise NotIdentifiable(f"only {n_lit} calibration-card pixels are in direct sun at the given sun direction")
        lt = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
        info.update(sun_from="given (fixed)", ambient_std=np.sqrt(np.diag(cov)[:3]).tolist(),
                    sun_std=np.sqrt(np.diag(cov)[3:]).tolist(), sun_std_deg=0.0, identifiable=True, n_sunlit=n_lit)
        info.update(_faces_info(o))
        return CardFit(lighting=lt, sun_direction=s, fit=None, diagnostics=info, data=data)
    if sun is not None and init is None:
        init = Lighting.create(ambient=[0.5, 0.5, 0.5], suns=[(np.asarray(sun, np.float64), [1.0, 1.0, 1.0])])
    fit = fit_lighting(data, geom, init=init, up=up, angular_diameter_deg=angular_diameter_deg, **fit_kw)
    data2, o = faces_check(fit.sun_direction, data)
    if o["excluded"]:
        # the refit searches the grid again: with the face gone the basins change (the black-face
        # test's first fit had every start in a wrong one), so the first fit's starts do not carry over
        fit = fit_lighting(data2, geom, init=fit.lighting, up=up, angular_diameter_deg=angular_diameter_deg, **fit_kw)
        data = data2
    unc = card_direction_uncertainty(fit, data, geom)
    unc.update(second_minima(fit, unc))
    info.update(_faces_info(o))
    s = np.asarray(fit.sun_direction, np.float64)
    lighting = fit.lighting
    if sun is not None:  # Gaussian prior on the direction, combined in the tangent plane at s
        s, Cpost = dg.combine_prior(s, np.asarray(unc["sun_covariance_tangent"]), sun, sun_std_deg)
        amb, E, cov, _ = fit_intensities(data, geom, s, weight=fit.weight)
        lighting = Lighting.create(ambient=amb, suns=[(s, E, angular_diameter_deg)])
        unc.update(dg.direction_summary(Cpost, None, s))
        info["sun_from"] = f"card fit with a prior of {sun_std_deg} deg (time and place)"
    else:
        info["sun_from"] = "card fit"
    info.update(unc)
    info.update(residual_rms=fit.residual_rms, residual_median_abs=fit.residual_median_abs,
                inlier_fraction=fit.inlier_fraction, n_sunlit=fit.n_sunlit, solver_result=fit.result,
                steps=fit.steps, starts=fit.starts, fit_sun_std_deg_classic=fit.sun_std_deg)
    return CardFit(lighting=lighting, sun_direction=s, fit=fit, diagnostics=info, data=data)


def second_minima(fit: LightFit, unc: dict, alt_deg: float = ALT_DEG, alt_cost: float = ALT_COST) -> dict:
    """Another start of the fit that converged more than ``alt_deg`` (and 3 reported sigma) away
    from the winner at a cost within ``alt_cost`` x the winner's: the data do not pick one sun (a
    local covariance there would be a confident wrong answer). Then ``identifiable`` is false, the
    ``alternative_suns`` are listed and the direction's covariance is widened (isotropically) to
    the farthest one's angle. Else only ``alternative_cost_ratio`` (the best other start's cost
    over the winner's, for the record)."""
    s = np.asarray(fit.sun_direction, np.float64)
    far = [(a, c) for a, c, ok in fit.alternatives
           if ok and _angle_deg(a, s) > max(alt_deg, 3 * unc["sun_std_deg"])]
    ratio = min((c / max(fit.cost, 1e-30) for _, c in far), default=None)
    out = {"alternative_cost_ratio": ratio}
    close = [(a, c) for a, c in far if c <= alt_cost * fit.cost]
    if not close:
        return out
    ang = max(_angle_deg(a, s) for a, _ in close)
    cov = np.asarray(unc["sun_covariance_tangent"]) + np.eye(2) * math.radians(ang) ** 2
    out.update(dg.direction_summary(cov, None, s))
    out.update(identifiable=False, alternative_suns=[np.asarray(a).tolist() for a, _ in close],
               reason=(f"{len(close)} other sun direction(s) up to {ang:.0f} deg away fit the card about as well "
                       f"(cost within {100 * (alt_cost - 1):.0f}%): the card does not determine the sun"))
    return out


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def _faces_info(o: dict) -> dict:
    return {"excluded_faces": o["excluded"], "excluded_face_count": len(o["excluded"]),
            "face_scores": o["scores"], "clipped_faces": o["clipped_faces"]}
