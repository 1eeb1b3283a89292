"""Mixed pixels: the ratio on a pixel that sees two or more surfaces (issue 12).

A pixel whose footprint holds surfaces ``k`` with coverage ``c_k`` (``sum c_k = 1``), albedo
``rho_k`` and irradiance ``I_k`` shows ``L_o = sum_k c_k rho_k I_o,k / pi``; relit, it must show

    ``L_r = sum_k c_k rho_k I_r,k / pi``.

The ratio method with sub-sampled irradiance (the bake's footprint, coverage-weighted means
``Ibar = sum_k c_k I_k``) relights it as ``L_o Ibar_r / Ibar_o``, which treats the albedo as
constant across the pixel. For two surfaces its error is (expand both products; the ``c_1^2`` and
``c_2^2`` terms cancel)

    ``L_o Ibar_r / Ibar_o - L_r = c_1 c_2 (rho_1 - rho_2) (I_o,1 I_r,2 - I_o,2 I_r,1) / (pi Ibar_o)``:

exact when the albedos are equal *or* both surfaces' irradiance changes by the same factor
(``I_r,1 / I_o,1 = I_r,2 / I_o,2``: an intensity change, or a light that reaches both alike),
largest for a half-covered pixel (``c_1 c_2 = 1/4``) whose two surfaces go opposite ways (a sun
moving from one face to the other). Averaging the sub-sample *ratios* weighted by coverage,
``L_o sum_k c_k I_r,k / I_o,k``, is wrong as well (exact only for equal ratios).

What is right: weight each sub-sample's irradiance by its surface's albedo,
``J = sum_k c_k rho_k I_k / sum_k c_k rho_k``; then ``L_o J_r / J_o = L_r`` exactly, for any
number of surfaces, and only albedo *ratios* enter (``rho_k`` known up to a common factor). The
albedos of a mixed pixel are not observed, but its surfaces' neighbouring *pure* pixels (one
surface, so their ``L_o / I_o = rho / pi`` exactly) give them: :func:`neighbour_albedo` takes the
median over pure pixels of the same part in a window. With estimates ``rho_k (1 + e_k)`` the
error is exactly (the same expansion)

    ``c_1 c_2 rho_1 rho_2 (e_2 - e_1) (I_o,1 I_r,2 - I_o,2 I_r,1) / (pi sum_k c_k rho_k (1 + e_k) I_o,k)``

(the constant-albedo estimator is the case ``rho_k (1 + e_k) = 1``): a common error cancels, and
any estimate keeps the identity ``I_r = I_o -> L_o``.

These are the functions; the frame's footprint mode does not call them yet (it would need
``I_r`` at every mixed pixel's sub-samples on their own surfaces, where it now takes the centre
sample's plane).
"""

from __future__ import annotations

import numpy as np


def albedo_weights(part_sub: np.ndarray, valid_sub: np.ndarray, rho_sub: np.ndarray) -> np.ndarray:
    """Weights ``(K, s, 3)`` of ``s`` sub-samples of ``K`` pixels: each valid sub-sample's albedo
    estimate ``rho_sub (K, s, 3)`` (0 where ``valid_sub`` is false or the part is unknown, -1)."""
    ok = np.asarray(valid_sub, bool) & (np.asarray(part_sub) >= 0)
    return np.where(ok[..., None], np.asarray(rho_sub, np.float64), 0.0)


def weighted_irradiance(I_sub: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``J = sum_j w_j I_j / sum_j w_j`` per pixel and channel, ``(..., 3)`` from ``I_sub (..., s, 3)``
    and weights ``w (..., s, 3)`` (the plain mean where every weight is 0)."""
    I_sub = np.asarray(I_sub, np.float64)
    sw = w.sum(-2)
    plain = I_sub.mean(-2)
    return np.where(sw > 0, (w * I_sub).sum(-2) / np.where(sw > 0, sw, 1.0), plain)


def relight_mixed(L_o: np.ndarray, Io_sub: np.ndarray, Ir_sub: np.ndarray, w: np.ndarray | None = None,
                  eps: float = 0.0) -> np.ndarray:
    """Relit values ``(..., 3)`` of mixed pixels (``L_o (..., 3)``, sub-samples ``(..., s, 3)``): ``L_o J_r / J_o`` with ``J`` the albedo-weighted
    sub-sample irradiance (``w=None``: equal weights, the coverage-weighted mean, i.e. what a
    constant albedo across the pixel gives). ``eps``: added to both ``J`` (regularises ``J_o = 0``,
    a pixel in full shadow without ambient; 0 where ``J_o + eps = 0``)."""
    if w is None:
        w = np.ones(np.shape(Io_sub))
    Jo = weighted_irradiance(Io_sub, w)
    Jr = weighted_irradiance(Ir_sub, w)
    den = Jo + eps
    return np.where(den > 0, np.asarray(L_o, np.float64) * (Jr + eps) / np.where(den > 0, den, 1.0), 0.0)


def neighbour_albedo(A: np.ndarray, part: np.ndarray, pure: np.ndarray, pix: np.ndarray, part_sub: np.ndarray,
                     radius: int = 3) -> np.ndarray:
    """Albedo estimates ``(K, s, 3)`` for the sub-samples of mixed pixels: for sub-sample ``j`` of
    pixel ``pix[k] = (v, u)`` the median of ``A = L_o / I_o`` ``(H, W, 3)`` over the ``pure``
    ``(H, W)`` pixels of its part ``part_sub[k, j]`` (``part (H, W)``) within ``radius`` pixels,
    else over all pure pixels of that part, else over all pure pixels (NaN-free)."""
    H, W = part.shape
    pix = np.asarray(pix)
    K, s = part_sub.shape
    d = np.arange(-radius, radius + 1)
    dv, du = np.meshgrid(d, d, indexing="ij")
    vv = np.clip(pix[:, 0, None] + dv.ravel()[None], 0, H - 1)
    uu = np.clip(pix[:, 1, None] + du.ravel()[None], 0, W - 1)
    Aw = A[vv, uu]  # (K, n, 3)
    ok = pure[vv, uu]
    pw = part[vv, uu]
    glob = np.median(A[pure], 0) if pure.any() else np.ones(3)
    per_part = {}
    for p in np.unique(part_sub):
        sel = pure & (part == p)
        per_part[int(p)] = np.median(A[sel], 0) if sel.any() else glob
    out = np.empty((K, s, 3))
    for j in range(s):
        m = ok & (pw == part_sub[:, j, None])  # (K, n)
        vals = np.where(m[..., None], Aw, np.nan)
        with np.errstate(all="ignore"):
            med = np.nanmedian(np.where(m.any(1)[:, None, None], vals, 0.0), 1)
        fb = np.stack([per_part.get(int(p), glob) for p in part_sub[:, j]])
        out[:, j] = np.where(m.any(1)[:, None], med, fb)
    return out
