"""The bundled demo's old-shadow "ghost" under ``sun_moved``: where its error comes from.

The region is the ground that the box shadowed under the original sun and the new sun lights
(:func:`ghost_mask`). Its error against Mitsuba splits into

- *bias* on the region's one-pixel rim (penumbra and geometric-edge pixels: a pixel-footprint
  matter), and inside it;
- *noise*: the ratio multiplies the photo's Monte Carlo noise by ``I_r / I_o`` (about 4 there,
  about 1 elsewhere), and the ground truth has its own.

:func:`budget` measures both with a second, independent render of the photo and of the ground
truth (another sampler seed; ``experiments/demo_ghost.py`` renders them with Mitsuba): the noise
floor is the PSNR that a relighting with no bias at all would reach.
"""

from __future__ import annotations

import numpy as np

from .common import srgb


def ghost_mask(prepared, scene, target) -> np.ndarray:
    """``(H, W)`` bool: pixels facing the original sun (cos > 0.2) that its bake has in shadow
    (unit sun term < 5% of the cosine) and that ``target``'s first sun lights (term > 0.2)."""
    from ..irradiance import sun_term

    H, W = prepared.gbuffer.shape
    valid = np.asarray(prepared.gbuffer.valid)
    cos_o = np.maximum(np.asarray(prepared.gbuffer.normal) @ np.asarray(scene.lighting.sun_direction[0]), 0)
    old = np.asarray(prepared.bake.sun_terms[0])[: H * W].reshape(H, W)
    new = np.asarray(sun_term(prepared.relighter.surf, target.sun_direction[0], prepared.geometry))[: H * W]
    return valid & (cos_o > 0.2) & (old < 0.05 * cos_o) & (new.reshape(H, W) > 0.2)


def _srgb_mse(a, b, m) -> float:
    """Mean squared sRGB difference over the pixels ``m`` and their channels (as
    :func:`relightjax.metrics.psnr_srgb` averages)."""
    return float(np.mean(((srgb(a) - srgb(b)) ** 2)[m]))


def _psnr(mse: float) -> float:
    return float(-10 * np.log10(max(mse, 1e-30)))


def budget(out, gt, photo, photo2, gt2, ghost, valid) -> dict:
    """PSNR of the relit ``out`` against ``gt`` on the ghost, its interior (rim removed) and the
    rest, beside the noise floor each would have with no bias: the relit image's own noise
    (``out`` recomputed from ``photo2`` with the same ratio) plus the ground truth's (``gt`` vs
    ``gt2``), each half the variance of the two-seed difference."""
    from scipy import ndimage

    out, gt, photo, photo2, gt2 = (np.asarray(x, np.float64) for x in (out, gt, photo, photo2, gt2))
    ratio = np.where(photo > 0, out / np.where(photo > 0, photo, 1), 0)
    out2 = photo2 * ratio
    rim = ghost & ~ndimage.binary_erosion(ghost)
    regions = {"ghost": ghost, "ghost_interior": ghost & ~rim, "ghost_rim": rim, "rest": valid & ~ghost}
    res = {}
    for name, m in regions.items():
        err = _srgb_mse(out, gt, m)
        floor = 0.5 * _srgb_mse(out2, out, m) + 0.5 * _srgb_mse(gt2, gt, m)
        res[name] = {"pixels": int(m.sum()), "psnr": _psnr(err), "noise_floor_psnr": _psnr(floor),
                     "bias_mse": max(err - floor, 0.0), "share_of_ghost_error": None}
    tot = res["ghost"]["psnr"]
    e_ghost = 10 ** (-tot / 10) * res["ghost"]["pixels"]
    for name in ("ghost_interior", "ghost_rim"):
        res[name]["share_of_ghost_error"] = 10 ** (-res[name]["psnr"] / 10) * res[name]["pixels"] / e_ghost
    res["gap_db"] = res["rest"]["psnr"] - res["ghost"]["psnr"]
    res["noise_floor_gap_db"] = res["rest"]["noise_floor_psnr"] - res["ghost"]["noise_floor_psnr"]
    return res
