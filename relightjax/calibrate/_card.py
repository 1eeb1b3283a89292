"""The calibration card's pixels in the photo (:func:`card_pixels`)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..errors import SceneError
from ..geometry import Geometry
from ..irradiance import Surface
from ..raster import GBuffer
from ._indirect import indirect_light
from ._types import CardData

__all__ = ["card_pixels"]


def card_pixels(photo, gb: GBuffer, part_ids=(), mask=None, albedo=None, clip_level=None,
                photo_invalid=None, camera=None, geom: Geometry | None = None, indirect: str = "scene",
                up=(0.0, 0.0, 1.0), rays: int = 256, seed: int = 0, margin: int = 0,
                face_margin: int = 0) -> CardData:
    """Select the card's pixels: mesh parts ``part_ids`` and/or a ``mask (H, W)``; drop pixels that
    see no geometry, are clipped (``>= clip_level``), non-finite or flagged invalid. With the
    ``camera`` and ``geom`` the pixel footprint on the card is recorded (it sets the final
    soft-visibility width of the fit) and the indirect light the card receives is gathered from
    the photo (:func:`indirect_light`, ``indirect='scene'|'ground'|'sky'``, ``rays`` per pixel,
    ``seed``; ``'none'``: the paper's model, no bounce light; ``up``: the world's up vector, used
    by ``'ground'``). ``margin``: pixels within that many pixels of the card's outline are
    dropped (their photo value mixes the card and its background); ``face_margin``: the same at
    the creases between the card's faces. Both are off by default (docs/calibration.md): the
    fin's shadow starts at its foot, and on a card a few hundred pixels wide the crease pixels
    carry much of what the photo says about the sun."""
    valid = np.asarray(gb.valid)
    part = np.asarray(gb.part)
    sel = np.zeros_like(valid)
    if len(part_ids):
        sel |= np.isin(part, np.asarray(part_ids))
    if mask is not None:
        sel |= np.asarray(mask, bool)
    sel &= valid
    L = np.asarray(photo, np.float32)
    ok = np.all(np.isfinite(L), -1)
    if photo_invalid is not None:
        ok &= ~np.asarray(photo_invalid, bool)
    if clip_level is not None:
        ok &= ~np.any(L >= clip_level, -1)
    rows, cols = np.nonzero(sel)
    if len(rows) == 0:
        raise SceneError("no pixel of the calibration card is visible in the photo", key="calibration")
    pos = np.asarray(gb.position_internal)[rows, cols]
    nrm = np.asarray(gb.normal)[rows, cols]
    tri = np.asarray(gb.tri_id)[rows, cols]
    w = ok[rows, cols].astype(np.float32)
    if margin > 0 or face_margin > 0:
        nimg = np.asarray(gb.normal)
        Hh, Ww = sel.shape
        inner = sel.copy()
        for dr in range(-max(margin, face_margin), max(margin, face_margin) + 1):
            for dc in range(-max(margin, face_margin), max(margin, face_margin) + 1):
                if dr == 0 and dc == 0:
                    continue
                sh_sel = np.zeros_like(sel)
                sh_n = np.zeros_like(nimg)
                r0, r1 = max(dr, 0), Hh + min(dr, 0)
                c0, c1 = max(dc, 0), Ww + min(dc, 0)
                sh_sel[r0 - dr:r1 - dr, c0 - dc:c1 - dc] = sel[r0:r1, c0:c1]
                sh_n[r0 - dr:r1 - dr, c0 - dc:c1 - dc] = nimg[r0:r1, c0:c1]
                if max(abs(dr), abs(dc)) <= margin:
                    inner &= sh_sel
                if max(abs(dr), abs(dc)) <= face_margin:
                    inner &= ~sh_sel | (np.sum(sh_n * nimg, -1) > 0.999)
        w = w * inner[rows, cols]
    if w.sum() < 10:
        raise SceneError(f"only {int(w.sum())} usable calibration-card pixels (not clipped, finite); "
                         "at least 10 are needed", key="calibration")
    rho = np.full(3, 0.8, np.float32) if albedo is None else np.asarray(albedo, np.float32)
    Lc = np.where(ok[rows, cols][:, None], L[rows, cols], 0.0)
    footprint = 0.0
    if camera is not None and geom is not None:
        depth = np.asarray(gb.depth)[rows, cols]
        cosv = np.abs(np.sum(nrm * (geom.to_internal(camera.center) - pos), -1)) / np.maximum(
            np.linalg.norm(geom.to_internal(camera.center) - pos, axis=-1), 1e-12)
        footprint = float(np.median(depth / camera.K[0, 0] / np.maximum(cosv, 0.2)) / geom.scale)
    data = CardData(L=jnp.asarray(Lc.T), surf=Surface.from_points(pos, nrm, tri), weight=jnp.asarray(w),
                    albedo=jnp.asarray(rho), pixels=jnp.asarray(np.stack([rows, cols], 1)), footprint=footprint)
    if indirect not in ("none", "ground", "scene", "sky"):
        raise ValueError(f"indirect must be 'none', 'scene', 'ground' or 'sky', got {indirect!r}")
    if indirect != "none" and camera is not None and geom is not None:
        good = np.all(np.isfinite(L), -1) & valid
        if photo_invalid is not None:
            good &= ~np.asarray(photo_invalid, bool)
        if clip_level is not None:
            good &= ~np.any(L >= clip_level, -1)
        ind = indirect_light(data, L, gb, geom, camera, card_mask=sel, photo_ok=good, mode=indirect, up=up,
                             rays=rays, seed=seed)
        data = dataclasses.replace(data, indirect=ind)
    return data
