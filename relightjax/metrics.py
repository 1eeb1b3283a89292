"""Image metrics against ground truth, over the pixels that see geometry.

PSNR is computed on sRGB-encoded values clipped to [0, 1] (what a viewer sees) with
scikit-image; relative L1 in linear RGB.
"""

from __future__ import annotations

import numpy as np

from .io import linear_to_srgb


def psnr_srgb(img, ref, mask=None) -> float:
    """PSNR in dB of ``img`` vs ``ref`` ((H, W, 3) linear) after sRGB encoding, over ``mask``."""
    from skimage.metrics import peak_signal_noise_ratio

    a = np.clip(linear_to_srgb(np.clip(np.asarray(img, np.float32), 0, 1)), 0, 1)
    b = np.clip(linear_to_srgb(np.clip(np.asarray(ref, np.float32), 0, 1)), 0, 1)
    if mask is not None:
        m = np.asarray(mask, bool)
        a, b = a[m], b[m]
    return float(peak_signal_noise_ratio(b.astype(np.float64), a.astype(np.float64), data_range=1.0))


def rel_l1(img, ref, mask=None) -> float:
    """``sum |img - ref| / sum |ref|`` in linear RGB over ``mask``."""
    a, b = np.asarray(img, np.float64), np.asarray(ref, np.float64)
    if mask is not None:
        m = np.asarray(mask, bool)
        a, b = a[m], b[m]
    return float(np.sum(np.abs(a - b)) / max(np.sum(np.abs(b)), 1e-30))
