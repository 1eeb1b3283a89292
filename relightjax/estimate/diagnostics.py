"""Honest answers: uncertainties, identifiability, and what the data cannot explain.

- *Sun direction uncertainty*. For the card fit (:func:`relightjax.estimate.card.direction_covariance`)
  the faces' shading information and the shadow edges' information (:func:`edge_information`:
  only along the axes an edge moves) are added, and the faces' model error is propagated as a
  bias; :func:`sandwich_covariance` stays available as a diagnostic. For the cardless search the
  *resolution* part alone: a hard shadow edge seen on pixels can
  only be placed to a fraction of a pixel whatever the noise, so :func:`edge_resolution` measures
  how many pixels the shadow edges move per radian of sun motion along each axis and adds an
  edge-position error of :data:`EDGE_PX` pixels (1 sigma). ``EDGE_PX`` was set on two reference
  bundles (the demo and bright_yard) as the smallest value whose 2-sigma region holds the true
  sun in >= 90% of their cases, and checked on a third (the courtyard; docs/calibration.md,
  experiments/estimate_coverage.py). The sun/sky ratio's sigma likewise gets a relative floor
  :data:`RATIO_REL_FLOOR` for the bounce and sky model's bias.
- *Identifiability*: a 2 x 2 direction covariance whose largest axis is long (> :data:`FAMILY_DEG`)
  while the other is short means a one-parameter family of suns fits equally well (a flat
  card: the sun anywhere on a cone around its normal); :func:`identifiability` reports it with
  the family's direction in world space.
- *Faces no lighting explains* (:func:`outlier_faces`): the card pixels grouped into planar
  faces; each face is predicted by the linear light fit of all the other faces at the fitted sun;
  a face far off that prediction (black, clipped, painted, or a part that is not white) is
  excluded and named.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from ..irradiance import sun_term_jit
from ..shadow import orthonormal_basis

__all__ = ["EDGE_PX", "FAMILY_DEG", "chart_basis", "sun_term_jit", "sandwich_covariance", "edge_resolution",
           "edge_information", "identifiability", "direction_summary", "outlier_faces", "card_faces",
           "scene_uncertainty"]

EDGE_PX = 0.08  # 1-sigma shadow-edge position error, pixels (calibrated: module docstring)
# the sun/sky ratio's model-error floor (relative, 1 sigma): the pairs' bootstrap counts only their
# scatter, not the bounce and sky model's bias (calibrated like EDGE_PX: docs/calibration.md)
RATIO_REL_FLOOR = 0.12
# faces no lighting explains: a face is scored only when the other faces have pixels whose sun term
# (cos V) reaches this - else they cannot predict its sunlit level (the courtyard card under an overcast
# sky: its only well-lit face was scored against two faces at grazing sun and excluded)
MIN_REST_SUN = 0.2
FAMILY_DEG = 10.0  # a direction axis this uncertain (1 sigma) is "not identified"
TILE = 16
H_DEG = 2.0  # the sun step of edge_resolution: edges move a few pixels (sub-pixel steps flip too few to count)


def tiles_of(pix: np.ndarray, tile: int = TILE) -> np.ndarray:
    """Tile index of each ``(row, col)`` pixel (``(M, 2)`` int)."""
    r, c = pix[:, 0] // tile, pix[:, 1] // tile
    return (r * 100003 + c).astype(np.int64)


def sandwich_covariance(J: np.ndarray, r: np.ndarray, cluster: np.ndarray, n_params: int | None = None):
    """``(cov_sandwich, cov_classic)`` of least squares with Jacobian ``J (n, p)`` and residuals
    ``r (n,)`` (rows grouped by ``cluster (n,)``); ``cov_classic = s^2 (J^T J)^-1`` with
    ``s = 1.4826 MAD(r)`` over the rows that carry weight."""
    J = np.asarray(J, np.float64)
    r = np.asarray(r, np.float64)
    A = J.T @ J
    Ai = np.linalg.pinv(A)
    _, inv = np.unique(cluster, return_inverse=True)
    G = np.zeros((inv.max() + 1, J.shape[1]))
    np.add.at(G, inv, J * r[:, None])
    B = G.T @ G
    used = np.any(J != 0, 1) | (r != 0)
    ru = r[used]
    s = 1.4826 * float(np.median(np.abs(ru - np.median(ru)))) if len(ru) else 0.0
    dof_scale = len(ru) / max(len(ru) - (n_params or J.shape[1]), 1)
    return Ai @ B @ Ai * dof_scale, s * s * Ai


def chart_basis(s):
    """``s`` and the tangent basis ``(e1, e2)`` the card fit's chart uses, float64: Duff's
    :func:`~relightjax.shadow.orthonormal_basis` of float32 ``s`` (as the fit evaluates it),
    re-orthonormalised in float64 (``e2 = +-s x e1``, the sign of Duff's ``e2``)."""
    s = np.asarray(s, np.float64) / np.linalg.norm(s)
    e1, e2 = (np.asarray(v, np.float64) for v in orthonormal_basis(jnp.asarray(s, jnp.float32)))
    e1 = e1 - (e1 @ s) * s
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1) if np.cross(s, e1) @ e2 > 0 else -np.cross(s, e1)
    return s, e1, e2


def edge_resolution(surf, geom, s, h_deg: float = H_DEG, stride: int = 1, mask=None):
    """How far the cast-shadow edges move when the sun does: ``flips (4,)``, the number of pixels
    (samples ``surf`` on every ``stride``-th pixel, counts scaled to full resolution) whose hard sun
    term changes sign when the sun moves by ``+-h_deg`` along ``e1, e2, (e1 +- e2)/sqrt 2`` (the
    tangent basis of :func:`_basis`), counting only samples facing the sun (``cos > 0.1``: cast
    shadows, not the terminator) and, with ``mask (N,) bool``, only those in it (the pixels a fit used)."""
    s, e1, e2 = chart_basis(s)
    h = math.radians(h_deg)
    lit0 = np.asarray(sun_term_jit(surf, jnp.asarray(s, jnp.float32), geom)) > 0
    facing = np.asarray(jnp.asarray(s, jnp.float32) @ surf.normal) > 0.1
    if mask is not None:
        facing &= np.asarray(mask, bool)
    flips = []
    for a in (e1, e2, (e1 + e2) / math.sqrt(2), (e1 - e2) / math.sqrt(2)):
        n = 0.0
        for sign in (1.0, -1.0):
            d = s + sign * math.tan(h) * a
            lit = np.asarray(sun_term_jit(surf, jnp.asarray(d / np.linalg.norm(d), jnp.float32), geom)) > 0
            n += 0.5 * np.sum((lit != lit0) & facing)
        flips.append(n * stride * stride)
    return np.asarray(flips, np.float64), lit0


def cast_edges(lit: np.ndarray, facing: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``(H, W) bool``: pixels on a cast-shadow edge - a lit and a shadowed 4-neighbour, both facing
    the sun and on the same plane (a crease or a part boundary between lit and shadowed surfaces
    does not move with the sun)."""
    edge = np.zeros(lit.shape, bool)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        e = (lit[a] != lit[b]) & facing[a] & facing[b] & (np.sum(normal[a] * normal[b], -1) > 0.999)
        edge[a] |= e
        edge[b] |= e
    return edge


def edge_information(flips: np.ndarray, edge_len_px: float, h_deg: float = H_DEG) -> np.ndarray:
    """``Q (2, 2)`` (pixels^2 / radian^2, tangent basis): the shadow edges' squared shift for a sun
    motion ``u`` is ``u^T Q u``, fitted to :func:`edge_resolution`'s flip counts along ``e1, e2,
    (e1 +- e2)/sqrt 2`` over the edges' length; projected onto the positive semi-definite cone (a
    single straight edge gives rank 1: a sun moving along the edge does not move it). With an
    edge-position error of ``edge_px`` pixels the edges' information about the direction is
    ``Q / edge_px^2``."""
    h = math.radians(h_deg)
    k = np.asarray(flips, np.float64) / max(edge_len_px, 1.0) / h  # pixels per radian along each axis
    # shift^2 along a = a^T Q a: a1 -> Q11, a2 -> Q22, (a1 +- a2)/sqrt2 -> (Q11 + Q22)/2 +- Q12
    Q12 = 0.5 * (k[2] ** 2 - k[3] ** 2)
    w, V = np.linalg.eigh(np.array([[k[0] ** 2, Q12], [Q12, k[1] ** 2]]))
    return (V * np.maximum(w, 0.0)) @ V.T


def resolution_covariance(flips: np.ndarray, edge_len_px: float, h_deg: float = H_DEG, edge_px: float = EDGE_PX):
    """Direction covariance ``(2, 2)`` (radians^2, tangent basis) of an ``edge_px`` 1-sigma error in
    the shadow edges' position, from :func:`edge_resolution`'s flip counts along ``e1, e2,
    (e1 +- e2)/sqrt 2`` and the edges' length in pixels: the edges move ``flips / edge_len``
    pixels per ``h``; ``shift(u)^2 = u^T Q u`` is fitted to the four axes."""
    h = math.radians(h_deg)
    k = np.asarray(flips, np.float64) / max(edge_len_px, 1.0) / h  # pixels per radian along each axis
    # shift^2 along a = a^T Q a: a1 -> Q11, a2 -> Q22, (a1 +- a2)/sqrt2 -> (Q11 + Q22)/2 +- Q12
    Q11, Q22 = k[0] ** 2, k[1] ** 2
    Q12 = 0.5 * (k[2] ** 2 - k[3] ** 2)
    Q = np.array([[Q11, Q12], [Q12, Q22]])
    w, V = np.linalg.eigh(Q)
    w = np.maximum(w, 1e-12 * max(w.max(), 1e-12))
    return edge_px ** 2 * (V / w) @ V.T


def identifiability(cov2: np.ndarray, s, family_deg: float = FAMILY_DEG) -> dict:
    """From a tangent-plane direction covariance (radians^2, basis of :func:`_basis`): the 1-sigma
    axes in degrees, and whether the sun is identified; if one axis is longer than
    ``family_deg``, the family's direction (a unit world vector tangent to the sphere at ``s``)."""
    s, e1, e2 = chart_basis(s)
    w, V = np.linalg.eigh(np.asarray(cov2, np.float64))
    w = np.maximum(w, 0.0)
    std = np.degrees(np.sqrt(w))
    out = {"sun_axes_std_deg": [float(std[1]), float(std[0])], "identifiable": bool(std[1] <= family_deg)}
    if std[1] > family_deg:
        v = V[0, 1] * e1 + V[1, 1] * e2
        out["family_direction"] = (v / np.linalg.norm(v)).tolist()
        out["reason"] = (f"a one-parameter family of sun directions fits the data equally well: moving the sun along "
                         f"{np.round(v / np.linalg.norm(v), 3).tolist()} (1 sigma {std[1]:.1f} deg) is not seen, "
                         f"across it is ({std[0]:.2f} deg)" if std[0] <= family_deg else
                         "neither axis of the sun direction is determined by the data")
    return out


def direction_summary(cov_noise: np.ndarray, cov_res: np.ndarray | None, s) -> dict:
    """``sun_std_deg`` (the largest 1-sigma axis of the total), the parts, the 2x2 total covariance
    (radians^2) and :func:`identifiability`."""
    cov = np.asarray(cov_noise, np.float64) + (0 if cov_res is None else np.asarray(cov_res, np.float64))
    big = lambda c: float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(c).max(), 0.0))))  # noqa: E731
    out = {"sun_std_deg": big(cov), "sun_std_noise_deg": big(cov_noise),
           "sun_std_resolution_deg": None if cov_res is None else big(cov_res),
           "sun_covariance_tangent": cov.tolist(), "tangent_basis": [v.tolist() for v in chart_basis(s)[1:]],
           "cov_noise_tangent": np.asarray(cov_noise, np.float64).tolist(),
           "cov_resolution_unit_tangent": None if cov_res is None else (np.asarray(cov_res) / EDGE_PX ** 2).tolist()}
    out.update(identifiability(cov, s))
    return out


def combine_prior(s, cov2, prior, prior_std_deg: float):
    """The product of the data's Gaussian (at ``s``, tangent covariance ``cov2``) and an isotropic
    prior at ``prior`` of ``prior_std_deg``: ``(direction, posterior covariance)``."""
    s, e1, e2 = chart_basis(s)
    p = np.asarray(prior, np.float64) / np.linalg.norm(prior)
    tp = np.array([p @ e1, p @ e2]) / max(p @ s, 1e-9)
    Pi = np.eye(2) / math.radians(prior_std_deg) ** 2
    cpost = np.linalg.inv(np.linalg.pinv(np.asarray(cov2, np.float64)) + Pi)
    t = cpost @ (Pi @ tp)
    d = s + t[0] * e1 + t[1] * e2
    return d / np.linalg.norm(d), cpost


def mahalanobis_deg(s_est, s_true, cov2) -> float:
    """The direction error in units of sigma (the 2-D Mahalanobis distance in the tangent plane)."""
    s, e1, e2 = chart_basis(s_est)
    t = np.asarray(s_true, np.float64) / np.linalg.norm(s_true)
    d = np.array([t @ e1, t @ e2]) / max(t @ s, 1e-9)
    return float(np.sqrt(d @ np.linalg.pinv(np.asarray(cov2)) @ d))


# ---------------------------------------------------------------------------------------------
# faces that no lighting explains

def card_faces(data, geom, part_names=None, angle_deg: float = 10.0):
    """Group card pixels into planar faces: ``(face (M,) int, names list)``; a face is a part and
    a normal within ``angle_deg`` (greedy clustering of the triangles' normals)."""
    tri = np.asarray(data.surf.tri)
    tpart = np.asarray(geom.part)[np.maximum(tri, 0)]
    tn = np.asarray(geom.normal)[np.maximum(tri, 0)]
    pn = np.asarray(data.surf.normal).T
    n = np.where((np.sum(tn * pn, 1) < 0)[:, None], -tn, tn)  # facing the camera, like the pixel normal
    face = np.full(len(tri), -1, np.int64)
    names, centres = [], []
    cosmax = math.cos(math.radians(angle_deg))
    for i in np.argsort(tri):
        key = int(tpart[i])
        for f, (p, c) in enumerate(centres):
            if p == key and n[i] @ c > cosmax:
                face[i] = f
                break
        else:
            centres.append((key, n[i]))
            face[i] = len(centres) - 1
            pname = part_names[key] if part_names is not None and 0 <= key < len(part_names) else f"part {key}"
            names.append(f"{pname} face n={np.round(n[i], 2).tolist()}")
    return face, names


def _face_linear(y, X, w):
    """Weighted least squares ``y ~ X b`` (``X (M, k)``), ``b >= 0`` by clamping."""
    sw = np.sqrt(w)
    b = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    return np.maximum(b, 0.0)


def outlier_faces(data, geom, s, face, names, threshold: float = 0.25, min_pixels: int = 10,
                  raw_weight=None, max_rounds: int = 3) -> dict:
    """Faces whose pixels no lighting of the fitted sun ``s`` explains.

    Per channel the card model is linear in ``(I_a, E)`` at a fixed sun: ``pi L / rho - bounce =
    I_a sky + E (term + hidden)``. Each face is predicted from the linear fit of all the *other*
    faces; its median relative error ``|L - pred| / pred`` over its pixels (luminance) is its
    score (a face is not scored when the other faces have fewer than ``min_pixels`` pixels of sun term
    >= :data:`MIN_REST_SUN`). The worst face above ``threshold`` is dropped and the rest re-scored, up to
    ``max_rounds`` faces. Faces whose pixels were mostly dropped already (clipped, non-finite:
    ``raw_weight`` zero) are reported as ``clipped``. Returns ``{"excluded": [names], "scores":
    {name: score}, "clipped_faces": [names], "weight": (M,) new weights}``."""
    from ..calibrate import hidden_sun_at

    w = np.asarray(data.weight, np.float64).copy()
    L = np.asarray(data.L, np.float64)
    rho = np.asarray(data.albedo, np.float64)
    term = np.asarray(sun_term_jit(data.surf, jnp.asarray(s, jnp.float32), geom), np.float64)
    ind = data.indirect
    if ind is None:
        sky, bounce, hid = np.ones_like(L), np.zeros_like(L), np.zeros_like(L)
    else:
        sky, bounce = np.asarray(ind.sky, np.float64), np.asarray(ind.bounce, np.float64)
        hid = hidden_sun_at(ind, s, geom)
    y = np.pi * L / rho[:, None] - bounce
    faces = [f for f in np.unique(face) if f >= 0]
    clipped = []
    if raw_weight is not None:
        rw = np.asarray(raw_weight)
        for f in faces:
            on = face == f
            if on.sum() >= min_pixels and np.mean(rw[on] > 0) < 0.5:
                clipped.append(names[f])
    excluded, scores = [], {}
    for _ in range(max_rounds):
        live = [f for f in faces if names[f] not in excluded and np.sum((face == f) & (w > 0)) >= min_pixels]
        if len(live) < 3:
            break
        sc = {}
        for f in live:
            on, rest = (face == f) & (w > 0), (face != f) & (w > 0)
            if np.sum(rest & (term + hid.mean(0) >= MIN_REST_SUN)) < min_pixels:
                continue  # the other faces see too little sun to predict this one (it is not an outlier of theirs)
            err = np.zeros(on.sum())
            pred_l, obs_l = np.zeros(on.sum()), np.zeros(on.sum())
            for c in range(3):
                X = np.stack([sky[c], term + hid[c]], 1)
                b = _face_linear(y[c][rest], X[rest], w[rest])
                pred_l += _LUMA[c] * (X[on] @ b)
                obs_l += _LUMA[c] * y[c][on]
            err = np.abs(obs_l - pred_l) / np.maximum(pred_l, 1e-6)
            sc[f] = float(np.median(err))
        if not sc:
            break
        worst = max(sc, key=sc.get)
        scores.update({names[f]: round(v, 4) for f, v in sc.items() if names[f] not in scores})
        others = [v for f, v in sc.items() if f != worst]
        if sc[worst] > threshold and sc[worst] > 3 * max(np.median(others) if others else 0.0, 0.02):
            excluded.append(names[worst])
            w[face == worst] = 0.0
        else:
            break
    return {"excluded": excluded, "scores": scores, "clipped_faces": clipped, "weight": w.astype(np.float32)}


_LUMA = np.array([0.2126, 0.7152, 0.0722])


# ---------------------------------------------------------------------------------------------
# cardless

def scene_uncertainty(fine, geom, s, pairs, r, n_boot: int = 200, seed: int = 0) -> dict:
    """Uncertainty of the cardless estimate: the sun/sky ratio from a tile bootstrap of the edge
    pairs' medians; the direction from the edge resolution (the shadow edges' length and how fast
    they move with the sun, :func:`resolution_covariance`) - the shadow search has no smooth
    Jacobian to scale."""
    rng = np.random.default_rng(seed)
    rp = pairs["rp"]
    tl = tiles_of(pairs["Si"])
    uniq, inv = np.unique(tl, return_inverse=True)
    meds = []
    for _ in range(n_boot):
        pick = rng.integers(0, len(uniq), len(uniq))
        cnt = np.bincount(pick, minlength=len(uniq))
        wts = cnt[inv]
        sel = np.repeat(np.arange(len(rp)), wts)
        meds.append(np.median(rp[sel], 0))
    ratio_boot = np.std(np.asarray(meds), 0)
    ratio_std = np.hypot(ratio_boot, RATIO_REL_FLOOR * np.asarray(r, np.float64))
    edge = cast_edges(pairs["t_img"] > 0, pairs["facing"], pairs["normal"])
    # cast_edges marks both sides of an edge: its length in pixels is half the count
    flips, _ = edge_resolution(pairs["surf"], geom, s)
    edge_len = 0.5 * float(edge.sum())
    cov_res = resolution_covariance(flips, edge_len)
    out = direction_summary(np.zeros((2, 2)), cov_res, s)
    out.update(ratio_std=ratio_std.tolist(), ratio_std_bootstrap=ratio_boot.tolist(), edge_pixels=int(edge_len))
    return out
