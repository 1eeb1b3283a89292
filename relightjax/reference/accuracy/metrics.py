"""The accuracy experiment's metrics: PSNR / SSIM / CIEDE2000 / relative L1 over a mask, where the
error lies (shadow edges, geometric edges, low sky, mostly-indirect pixels) and signed biases."""

from __future__ import annotations

import numpy as np

from ..common import srgb


def lab(img) -> np.ndarray:
    import colour

    lin = np.clip(np.nan_to_num(np.asarray(img, np.float64)), 0, 1)
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(lin, apply_cctf_decoding=False))


def image_metrics(img, gt, mask) -> dict:
    """PSNR (dB) and SSIM on sRGB, mean CIEDE2000, relative L1 (linear) of ``img`` vs ``gt`` over ``mask``."""
    import colour
    from skimage.metrics import structural_similarity

    from ...metrics import psnr_srgb, rel_l1

    m = np.asarray(mask, bool)
    _, smap = structural_similarity(srgb(gt), srgb(img), data_range=1.0, channel_axis=-1, full=True)
    de = colour.delta_E(lab(img)[m], lab(gt)[m], method="CIE 2000")
    return {"psnr": psnr_srgb(np.nan_to_num(img), gt, m), "ssim": float(smap[m].mean()),
            "de2000": float(np.mean(de)), "rel_l1": rel_l1(np.nan_to_num(img), gt, m)}


def luma(img) -> np.ndarray:
    return np.asarray(img, np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def dilate(mask, r: int) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=r) if r > 0 else mask


def jumps(a, rel: float) -> np.ndarray:
    """Pixels next to a relative jump ``> rel`` of the non-negative map ``a`` (4-neighbours)."""
    out = np.zeros(a.shape, bool)
    for axis in (0, 1):
        x0 = np.take(a, np.arange(a.shape[axis] - 1), axis=axis)
        x1 = np.take(a, np.arange(1, a.shape[axis]), axis=axis)
        j = np.abs(x1 - x0) > rel * np.maximum(np.maximum(x0, x1), 1e-6)
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        out |= np.pad(j, pad)
        pad[axis] = (1, 0)
        out |= np.pad(j, pad)
    return out


def regions(gb, D_o, D_r, sky, indirect_share) -> dict:
    """Boolean maps of where an error can come from (overlapping):

    ``geometry_edges``: within 1 px of a change of visible surface (normal, depth > 2%, background);
    ``shadow_edges``: within 2 px of a > 30% jump of Mitsuba's direct light (original or target),
    off geometric edges; ``low_sky``: Mitsuba's sky visibility < 0.75; ``indirect``: more than
    half of the ground truth is interreflected light (from the direct-only render)."""
    valid = np.asarray(gb.valid)
    n = np.asarray(gb.normal, np.float64)
    depth = np.where(valid, np.asarray(gb.depth, np.float64), 0.0)
    geo = np.zeros(valid.shape, bool)
    for axis in (0, 1):
        sl0 = [slice(None), slice(None)]
        sl1 = [slice(None), slice(None)]
        sl0[axis], sl1[axis] = slice(0, -1), slice(1, None)
        dn = np.sum(n[tuple(sl0)] * n[tuple(sl1)], -1) < 0.999
        dd = np.abs(depth[tuple(sl0)] - depth[tuple(sl1)]) > 0.02 * np.maximum(depth[tuple(sl0)], depth[tuple(sl1)])
        dv = valid[tuple(sl0)] != valid[tuple(sl1)]
        j = dn | dd | dv
        g0 = np.zeros_like(geo)
        g0[tuple(sl0)] |= j
        g0[tuple(sl1)] |= j
        geo |= g0
    geo = dilate(geo, 1) & valid
    shadow = dilate(jumps(luma(D_o), 0.3) | jumps(luma(D_r), 0.3), 2) & valid & ~geo
    out = {"geometry_edges": geo, "shadow_edges": shadow, "low_sky": valid & (luma(sky) < 0.75)}
    if indirect_share is not None:
        out["indirect"] = valid & (indirect_share > 0.5)
    return out


def orientation_bias(img, gt, mask, normal_z) -> dict:
    """Signed relative error ``sum(img - gt) / sum(gt)`` (linear, all channels) on surfaces facing
    up (``n_z > 0.3``, world +z up), vertical ones and those facing down (``n_z < -0.3``), with
    each class's pixel share: a ratio that misses light bounced off a bright ground shows up as
    a bias on the vertical and downward-facing surfaces."""
    e = np.sum(np.asarray(img, np.float64) - gt, -1)
    g = np.sum(np.asarray(gt, np.float64), -1)
    out = {}
    for k, m in (("up", normal_z > 0.3), ("vertical", np.abs(normal_z) <= 0.3), ("down", normal_z < -0.3)):
        m = m & mask
        out[k] = {"pixel_share": float(m.mean() / max(mask.mean(), 1e-30)),
                  "bias": float(e[m].sum() / max(g[m].sum(), 1e-30)) if m.sum() >= 50 else None}
    return out


def part_bias(img, gt, mask, part, names, min_share: float = 0.01) -> dict:
    """Signed relative error (linear) of ``img`` on each mesh part seen by at least ``min_share``
    of the geometry pixels: ``{name: {"bias", "pixel_share"}}``."""
    e = np.sum(np.asarray(img, np.float64) - gt, -1)
    g = np.sum(np.asarray(gt, np.float64), -1)
    out = {}
    for i, name in enumerate(names):
        m = mask & (part == i)
        share = float(m.sum() / max(mask.sum(), 1))
        if share >= min_share:
            out[str(name)] = {"bias": float(e[m].sum() / max(g[m].sum(), 1e-30)), "pixel_share": share}
    return out


def error_shares(img, gt, mask, region_maps) -> dict:
    """Share of the squared sRGB error (what PSNR measures) of ``img`` inside each region."""
    e = np.sum((srgb(img) - srgb(gt)) ** 2, -1)
    e = np.where(mask, e, 0.0)
    tot = max(float(e.sum()), 1e-30)
    return {k: float(e[r & mask].sum() / tot) for k, r in region_maps.items()}
