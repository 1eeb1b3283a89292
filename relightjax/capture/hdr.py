"""An exposure series (brackets) -> one linear HDR photo: OpenCV's Debevec & Malik (1997)
response calibration and merge.

A camera JPEG is not linear: its values went through the camera's response (tone curve,
clipping). The ratio map ``L_o * I_r / I_o`` needs linear pixels; decoding one JPEG as sRGB is
right only when the camera's curve is sRGB. Brackets taken at several exposure times fix it:
``cv2.createCalibrateDebevec`` recovers the response ``g(z) = ln E + ln dt`` from the pixel
values ``z`` of the same scene points at every time ``dt`` (up to one scale), and
``cv2.createMergeDebevec`` averages ``exp(g(z) - ln dt)`` with a hat weight that trusts mid-tones,
so each pixel comes from the exposures where it is neither black nor clipped.

Exposure times come from the files' EXIF (``ExposureTime``) unless given. The merged radiance is
in relative units (the response's scale is arbitrary), which the relighting does not mind: the
ratio ``I_r / I_o`` carries the exposure.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import SceneError

__all__ = ["exposure_time", "merge_debevec", "read_brackets"]


def exposure_time(path) -> float | None:
    """The EXIF ``ExposureTime`` (seconds) of an image file, or None."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(os.fspath(path))
    if inp is None:
        oiio.geterror()
        return None
    try:
        v = inp.spec().getattribute("ExposureTime")
    finally:
        inp.close()
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def read_brackets(paths, times=None):
    """Read 8-bit brackets (as displayed, BGR ``uint8``) and their exposure times.

    Returns ``(images list of (H, W, 3) uint8, times (N,) float32)``; raises SceneError for fewer
    than two files, a file that is not 8-bit, different sizes, a missing or non-positive time, or
    two equal times."""
    import cv2

    paths = [os.fspath(p) for p in paths]
    if len(paths) < 2:
        raise SceneError(f"expected at least 2 brackets (exposures of the same view), got {len(paths)}",
                         key="BRACKETS")
    if times is not None and len(times) != len(paths):
        raise SceneError(f"expected one exposure time per bracket ({len(paths)}), got {len(times)}", key="--times")
    imgs, ts = [], []
    for i, p in enumerate(paths):
        if not os.path.isfile(p):
            raise SceneError("image file not found", path=p)
        img = cv2.imread(p, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SceneError("cannot read the image", path=p)
        if img.dtype != np.uint8:
            raise SceneError(f"expected an 8-bit image (the camera's encoded output), got {img.dtype}", path=p)
        img = cv2.imread(p, cv2.IMREAD_COLOR)  # as displayed (EXIF orientation), 3 channels
        if imgs and img.shape != imgs[0].shape:
            raise SceneError(f"the image is {img.shape[1]}x{img.shape[0]} but {paths[0]} is "
                             f"{imgs[0].shape[1]}x{imgs[0].shape[0]} (brackets must be the same view)", path=p)
        t = float(times[i]) if times is not None else exposure_time(p)
        if t is None:
            raise SceneError("no EXIF ExposureTime in the file: give the times with --times t1 ... tN (seconds)",
                             path=p)
        if not (np.isfinite(t) and t > 0):
            raise SceneError(f"expected a positive exposure time in seconds, got {t:g}",
                             path=None if times is not None else p, key="--times" if times is not None else None)
        imgs.append(img)
        ts.append(t)
    if len(set(ts)) != len(ts):
        raise SceneError(f"two brackets have the same exposure time ({sorted(ts)}): the response cannot be "
                         "recovered from them", key="--times")
    return imgs, np.asarray(ts, np.float32)


def merge_debevec(images, times, samples: int = 70, lam: float = 10.0, seed: int = 0):
    """Merge ``images`` (list of ``(H, W, 3) uint8`` BGR, same view) taken at ``times (N,)``
    seconds into linear radiance.

    Returns ``(hdr (H, W, 3) float32 RGB, response (256, 3) float32 RGB)``: the relative radiance
    and the recovered inverse response ``E dt`` per code value (``cv2.createCalibrateDebevec`` with
    ``samples`` pixel samples and smoothness ``lam``)."""
    import cv2

    times = np.asarray(times, np.float32).reshape(-1)
    cv2.setRNGSeed(int(seed))  # the calibration samples pixels at random
    response = cv2.createCalibrateDebevec(samples, lam, False).process(list(images), times)
    hdr = cv2.createMergeDebevec().process(list(images), times, response)
    hdr = np.nan_to_num(hdr, nan=0.0, posinf=0.0, neginf=0.0)
    return (np.ascontiguousarray(hdr[..., ::-1], np.float32),
            np.ascontiguousarray(response.reshape(256, 3)[:, ::-1], np.float32))
