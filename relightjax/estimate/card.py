"""The card fit made honest: faces no lighting explains are excluded and named, the uncertainty
counts correlated residuals and the shadow edges' pixel resolution, a not-identifiable sun is
reported with its family, and a known sun (time and place) fixes or constrains the direction.

:func:`fit_card` wraps :func:`relightjax.calibrate.fit_lighting` (which stays the optimiser).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..calibrate import CardData, LightFit, NotIdentifiable, fit_lighting, hidden_sun
from ..geometry import Geometry
from ..lights import Lighting
from . import diagnostics as dg

__all__ = ["CardFit", "fit_card", "fit_intensities", "card_direction_uncertainty"]

CARD_TILE = 4


@dataclasses.dataclass
class CardFit:
    """``lighting``, ``sun_direction``, ``fit`` (the :class:`~relightjax.calibrate.LightFit` of the
    final solve, None with a fixed sun), ``diagnostics`` (a JSON-able dict)."""

    lighting: Lighting
    sun_direction: np.ndarray
    fit: LightFit | None
    diagnostics: dict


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
        hid = np.asarray(hidden_sun(ind, s32, geom), np.float64)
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


def card_direction_uncertainty(fit: LightFit, data: CardData, geom: Geometry) -> dict:
    """The direction's noise covariance (tile sandwich of the fit's Jacobian, floored by the
    MAD-noise ``sigma^2 (J^T J)^-1``) plus the edge-resolution term; intensity 1-sigmas from the
    same sandwich."""
    M = data.size
    J, r = fit.jacobian, fit.residuals
    # clusters of CARD_TILE x CARD_TILE pixels: a card spans a few thousand pixels, and a sandwich
    # needs many more clusters than its 8 parameters (16-pixel tiles gave ~20: degrees of spurious spread)
    tiles = np.tile(dg.tiles_of(np.asarray(data.pixels), CARD_TILE), 3)
    cov_sw, cov_cl = dg.sandwich_covariance(J, r, tiles)
    # the parameters by name (fit.param_index: t, la, ls). The sandwich needs many clusters per parameter and
    # a well-conditioned J^T J; on the reference cards it blew up where J^T J is nearly singular
    # (degrees to 1e5 degrees), so the reported noise part is the MAD-noise covariance times the
    # design effect of fully correlated residuals within a tile (pixels per tile), the sandwich
    # kept as a diagnostic
    n_tiles = len(np.unique(tiles[: M]))
    deff = max(float(np.sum(np.asarray(fit.weight) > 0)) / max(n_tiles, 1), 1.0)
    cov = cov_cl * deff
    s = np.asarray(fit.sun_direction, np.float64)
    flips, lit = dg.edge_resolution(data.surf, geom, s)
    pix = np.asarray(data.pixels)
    Hh, Ww = pix.max(0) + 2
    nrm = np.asarray(data.surf.normal).T
    lit_img, facing, n_img = np.zeros((Hh, Ww), bool), np.zeros((Hh, Ww), bool), np.zeros((Hh, Ww, 3))
    lit_img[pix[:, 0], pix[:, 1]] = lit
    facing[pix[:, 0], pix[:, 1]] = (nrm @ s) > 0.1
    n_img[pix[:, 0], pix[:, 1]] = nrm
    e = 0.5 * float(dg.cast_edges(lit_img, facing, n_img).sum())  # both sides are marked
    cov_res = dg.resolution_covariance(flips, float(e)) if e > 0 else None
    out = dg.direction_summary(fit.block("t", cov=cov), cov_res, s)
    amb = np.asarray(fit.lighting.ambient, np.float64)
    E = np.asarray(fit.lighting.sun_irradiance[0], np.float64)
    out.update(ambient_std=(amb * np.sqrt(np.maximum(np.diag(fit.block("la", cov=cov)), 0))).tolist(),
               sun_std=(E * np.sqrt(np.maximum(np.diag(fit.block("ls", cov=cov)), 0))).tolist(), edge_pixels=int(round(e)),
               covariance_kind=f"MAD noise x design effect {deff:.1f}",
               sun_std_sandwich_deg=float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(fit.block("t", cov=cov_sw)).max(), 0.0)))))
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
        return CardFit(lighting=lt, sun_direction=s, fit=None, diagnostics=info)
    if sun is not None and init is None:
        init = Lighting.create(ambient=[0.5, 0.5, 0.5], suns=[(np.asarray(sun, np.float64), [1.0, 1.0, 1.0])])
    fit = fit_lighting(data, geom, init=init, up=up, angular_diameter_deg=angular_diameter_deg, **fit_kw)
    data2, o = faces_check(fit.sun_direction, data)
    if o["excluded"]:
        fit = fit_lighting(data2, geom, init=fit.lighting, up=up, angular_diameter_deg=angular_diameter_deg, **fit_kw)
        data = data2
    unc = card_direction_uncertainty(fit, data, geom)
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
    return CardFit(lighting=lighting, sun_direction=s, fit=fit, diagnostics=info)


def _faces_info(o: dict) -> dict:
    return {"excluded_faces": o["excluded"], "excluded_face_count": len(o["excluded"]),
            "face_scores": o["scores"], "clipped_faces": o["clipped_faces"]}
