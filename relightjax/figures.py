"""Figures: the paper's Fig. 3 panel (I_o | I_r | ratio | relit)."""

from __future__ import annotations

import os

import numpy as np

from .io import atomic_path, linear_to_srgb


def _display(img, ref_level):
    return np.clip(linear_to_srgb(np.clip(np.asarray(img, np.float32) / ref_level, 0, None)), 0, 1)


def ratio_figure(path, photo, irr_o, irr_r, ratio, relit, valid, title: str = "") -> None:
    """Write a 1x4 panel like the paper's Fig. 3: ``I_o | I_r | I_r / I_o | relit`` (PNG).

    Irradiance panels share one exposure (their 99th percentile over geometry pixels); the ratio
    panel shows the luminance ratio on a log colour scale with a colour bar (it is not clamped
    to [0, 1]); photo-like panels are sRGB-encoded.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    valid = np.asarray(valid, bool)
    irr_o, irr_r = np.asarray(irr_o), np.asarray(irr_r)
    both = np.concatenate([irr_o[valid], irr_r[valid]]) if valid.any() else np.ones((1, 3))
    lvl = float(np.percentile(both, 99)) or 1.0
    lum = lambda x: np.asarray(x) @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    r = np.where(valid, lum(ratio), np.nan)
    finite = r[np.isfinite(r)]
    lo = max(float(np.percentile(finite, 1)) if finite.size else 0.1, 1e-3)
    hi = max(float(np.percentile(finite, 99)) if finite.size else 10.0, lo * 1.01)
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.6), constrained_layout=True)
    ax[0].imshow(_display(irr_o, lvl))
    ax[0].set_title("I_o (original irradiance)")
    ax[1].imshow(_display(irr_r, lvl))
    ax[1].set_title("I_r (new irradiance)")
    im = ax[2].imshow(r, cmap="magma", norm=LogNorm(vmin=lo, vmax=hi))
    ax[2].set_title("ratio I_r / I_o (luminance, log)")
    fig.colorbar(im, ax=ax[2], fraction=0.046)
    ax[3].imshow(_display(relit, 1.0))
    ax[3].set_title("relit photo")
    for a in ax:
        a.set_axis_off()
    if title:
        fig.suptitle(title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format=os.path.splitext(path)[1].lstrip(".") or "png")
    plt.close(fig)
