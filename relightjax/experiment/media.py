"""Videos of a sweep's frames: an animated GIF (Pillow) and an MPEG-4 file (OpenCV's FFmpeg).

Imports of io (colour-science: seconds) are inside the functions, so ``relightjax run`` answers a
bad config before them."""

from __future__ import annotations

import contextlib
import os

import numpy as np

from ..errors import SceneError


def srgb8(frame) -> np.ndarray:
    """A linear ``(H, W, 3)`` frame as 8-bit sRGB (clipped to [0, 1] first)."""
    from ..io import linear_to_srgb

    return np.round(np.clip(linear_to_srgb(np.clip(frame, 0, 1)), 0, 1) * 255).astype(np.uint8)


def write_gif(path: str, frames: list, fps: float):
    from PIL import Image

    from ..io import atomic_path

    imgs = [Image.fromarray(srgb8(f)) for f in frames]
    with atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)),
                     loop=0)


def write_mp4(path: str, frames: list, fps: float):
    """MPEG-4 Part 2 (``mp4v``) through OpenCV's bundled FFmpeg. Odd sizes are padded to even by
    repeating the last row/column (common decoders expect even dimensions, as 4:2:0 chroma does)."""
    import cv2

    from ..io import atomic_path

    H, W = frames[0].shape[:2]
    He, We = H + H % 2, W + W % 2
    with atomic_path(path) as tmp:
        # FFmpeg picks the container from the extension, which atomic_path's temporary lacks
        tmp_mp4 = tmp + ".mp4"
        writer = cv2.VideoWriter(tmp_mp4, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (We, He))
        try:
            if not writer.isOpened():
                raise SceneError("OpenCV cannot open an 'mp4v' video writer here (use sweep.video: gif)", path=path)
            for f in frames:
                img = np.pad(srgb8(f), ((0, He - H), (0, We - W), (0, 0)), mode="edge")
                writer.write(np.ascontiguousarray(img[..., ::-1]))  # OpenCV wants BGR
            writer.release()
            os.replace(tmp_mp4, tmp)
        finally:
            writer.release()
            with contextlib.suppress(OSError):
                os.remove(tmp_mp4)
