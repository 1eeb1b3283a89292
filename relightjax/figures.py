"""Figures: the paper's Fig. 3 panel (I_o | I_r | ratio | relit)."""

from __future__ import annotations

import os

import numpy as np

from .io import atomic_path, linear_to_srgb


def _display(img, ref_level):
    return np.clip(linear_to_srgb(np.clip(np.asarray(img, np.float32) / ref_level, 0, None)), 0, 1)


# pixels of the ratio panel beyond its colour bar: colours magma never uses
OVER_COLOUR = "#00e5ff"  # cyan: above the bar
UNDER_COLOUR = "#39ff14"  # green: below the bar


def ratio_scale(ratio_lum, valid) -> dict:
    """The ratio panel's log colour scale: ``lo``/``hi`` the 1st/99th percentiles of the finite
    luminance ratio over ``valid``, the true ``min``/``max``, the share of those pixels above
    ``hi`` / below ``lo`` (``over``, ``under``) and matplotlib's colour-bar ``extend``."""
    r = np.asarray(ratio_lum, np.float64)[np.asarray(valid, bool)]
    r = r[np.isfinite(r)]
    lo = max(float(np.percentile(r, 1)) if r.size else 0.1, 1e-3)
    hi = max(float(np.percentile(r, 99)) if r.size else 10.0, lo * 1.01)
    over = float(np.mean(r > hi)) if r.size else 0.0
    under = float(np.mean(r < lo)) if r.size else 0.0
    extend = {(False, False): "neither", (True, False): "max", (False, True): "min", (True, True): "both"}[
        (over > 0, under > 0)]
    return {"lo": lo, "hi": hi, "min": float(r.min()) if r.size else lo, "max": float(r.max()) if r.size else hi,
            "over": over, "under": under, "extend": extend}


def _scale_label(sc: dict) -> str:
    parts = []
    if sc["over"] > 0:
        parts.append(f"{sc['over']:.1%} above {sc['hi']:.3g} (cyan; max {sc['max']:.3g})")
    if sc["under"] > 0:
        parts.append(f"{sc['under']:.1%} below {sc['lo']:.3g} (green; min {sc['min']:.3g})")
    return "\n".join(parts) if parts else f"all within the bar ({sc['min']:.3g}-{sc['max']:.3g})"


def ratio_figure(path, photo, irr_o, irr_r, ratio, relit, valid, title: str = "") -> None:
    """Write a 1x4 panel like the paper's Fig. 3: ``I_o | I_r | I_r / I_o | relit`` (PNG).

    Irradiance panels share one exposure (their 99th percentile over geometry pixels); the ratio
    panel shows the luminance ratio on a log colour scale (it is not clamped to [0, 1]) from its
    1st to its 99th percentile (:func:`ratio_scale`); pixels beyond the bar are marked (cyan
    above, green below), the bar has arrows on a saturated end and its label gives the share of
    saturated pixels and the true extreme. Photo-like panels are sRGB-encoded.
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
    sc = ratio_scale(r, valid)
    cmap = plt.get_cmap("magma").with_extremes(over=OVER_COLOUR, under=UNDER_COLOUR)
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.6), constrained_layout=True)
    ax[0].imshow(_display(irr_o, lvl))
    ax[0].set_title("I_o (original irradiance)")
    ax[1].imshow(_display(irr_r, lvl))
    ax[1].set_title("I_r (new irradiance)")
    im = ax[2].imshow(r, cmap=cmap, norm=LogNorm(vmin=sc["lo"], vmax=sc["hi"]), interpolation="nearest")
    ax[2].set_title("ratio I_r / I_o (luminance, log)")
    fig.colorbar(im, ax=ax[2], fraction=0.046, extend=sc["extend"])
    ax[2].set_xlabel(_scale_label(sc), fontsize=8)
    ax[3].imshow(_display(relit, 1.0))
    ax[3].set_title("relit photo")
    for a in ax:  # no frame or ticks; the ratio panel keeps its x label (the saturation note)
        a.set_xticks([])
        a.set_yticks([])
        for side in a.spines.values():
            side.set_visible(False)
        if a is not ax[2]:
            a.set_axis_off()
    if title:
        fig.suptitle(title)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format=os.path.splitext(path)[1].lstrip(".") or "png")
    plt.close(fig)
