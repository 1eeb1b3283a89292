"""Helpers shared by the reference experiments (accuracy, interreflection, run time vs error,
crude vs fitted): settings merged over defaults, images read as linear float32, sRGB for the
metrics, box averaging, and a generated section written between markers of a Markdown page."""

from __future__ import annotations

import copy
import os

import numpy as np


def merge(base: dict, over: dict, where: str, open_keys=("scenes",)) -> dict:
    """``over`` merged into a copy of ``base`` (recursively, except under ``open_keys``, which are
    replaced whole); a key ``base`` lacks is a ``KeyError`` naming ``where``."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if k not in base:
            raise KeyError(f"{where}: unknown key {k!r} (expected one of {sorted(base)})")
        out[k] = (merge(base[k], v, f"{where}.{k}", open_keys) if isinstance(base[k], dict) and k not in open_keys
                  else copy.deepcopy(v))
    return out


def load_settings(defaults: dict, path=None, layers=(), scene_keys=(), open_keys=("scenes",)) -> dict:
    """``defaults``, then the YAML file ``path``, then each ``(where, mapping)`` of ``layers``, merged
    (:func:`merge`); a scene of ``scenes`` with a key outside ``scene_keys`` is a ``KeyError``.
    A layer may be a callable of the settings so far (e.g. their own ``small`` block). The
    runner's keys of a config file (``kind``, ``name``, and ``small`` unless a default) are
    skipped; its paths are left as written (``relightjax run`` resolves them against the file's
    folder)."""
    import yaml

    cfg = copy.deepcopy(defaults)
    if path is not None:
        with open(path) as f:
            data = {k: v for k, v in (yaml.safe_load(f) or {}).items()
                    if k in defaults or k not in ("kind", "name", "small")}
        cfg = merge(cfg, data, os.fspath(path), open_keys)
    for where, over in layers:
        cfg = merge(cfg, over(cfg) if callable(over) else over, where, open_keys)
    for name, sc in (cfg["scenes"] or {}).items():
        extra = set(sc or {}) - set(scene_keys)
        if extra:
            raise KeyError(f"scenes.{name}: unknown keys {sorted(extra)} (expected {sorted(scene_keys)})")
    return cfg


def read_linear(path) -> np.ndarray:
    """An image file as linear float32 ``(H, W, 3)``."""
    from ..io import read_image

    return np.asarray(read_image(path), np.float32)


def srgb(img) -> np.ndarray:
    """Linear RGB -> sRGB in [0, 1] (float64; NaN -> 0, clipped first), what the metrics compare."""
    from ..io import linear_to_srgb

    return np.clip(linear_to_srgb(np.clip(np.nan_to_num(np.asarray(img, np.float32)), 0, 1)), 0, 1).astype(np.float64)


def box_down(x, k: int) -> np.ndarray:
    """Mean over ``k x k`` pixel blocks (the image at 1/k resolution, pixels box-filtered; a
    remainder of rows or columns is dropped). Kept beside :func:`relightjax.scene.resize_area`
    for that remainder rule (coarse pixel ``j`` is exactly fine pixels ``k j .. k j + k - 1``);
    where ``k`` divides the size the two agree to float32 rounding."""
    x = np.asarray(x, np.float32)
    if k == 1:
        return x
    H, W = x.shape[0] // k, x.shape[1] // k
    return x[:H * k, :W * k].reshape(H, k, W, k, *x.shape[2:]).mean((1, 3))


def write_section(path, body: str, begin: str, end: str, default: str = "") -> None:
    """Replace what lies between the markers ``begin`` and ``end`` of the Markdown file ``path``
    with ``body`` (the markers are appended at the end when absent; a missing file starts as
    ``default``), in one read-modify-write; the rest of the file is left as it is."""
    text = default
    if os.path.isfile(path):
        with open(path) as f:
            text = f.read()
    if begin not in text or end not in text:
        text = text.rstrip("\n") + ("\n\n" if text else "") + begin + "\n" + end + "\n"
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        f.write(head + begin + "\n" + body.rstrip("\n") + "\n" + end + tail)
    os.replace(tmp, path)
