"""Image input/output in linear RGB, and atomic file writes.

Every computation in ``relightjax`` is in linear (scene-referred) RGB (docs/formats.md):

- :func:`read_image` returns ``(H, W, 3) float32`` linear RGB. EXR/HDR (and any file stored as
  float/half, e.g. a float TIFF) are taken as linear; 8/16-bit PNG, JPEG, TIFF, ... are decoded
  from sRGB with colour-science. ``colorspace='linear'|'srgb'`` overrides the guess.
- :func:`write_image` writes EXR/HDR as linear float and PNG/JPEG/TIFF sRGB-encoded, atomically:
  the data goes to a hidden temporary file in the destination folder which is then
  ``os.replace``-d onto the target, so a reader never sees a half-written file, and a failed write
  leaves neither the output nor the temporary behind.

Every failure caused by the file (missing, truncated, unsupported) is a :class:`SceneError`
naming the file. A truncated JPEG, which the decoder would silently pad with grey, is one too.
What the C decoders print on the process's stderr while reading (``libpng error: ...``) is
swallowed: the same text reaches the SceneError through OpenImageIO's error queue, so a CLI
run still reports one sentence.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import sys
from typing import Iterator

import numpy as np
import OpenImageIO as oiio

from .errors import SceneError

__all__ = [
    "read_image",
    "read_mask",
    "image_orientation",
    "write_image",
    "stored_linear",
    "linear_to_srgb",
    "srgb_to_linear",
    "atomic_path",
    "write_together",
]

# OIIO format names whose pixel values are linear radiometric data.
_LINEAR_FORMATS = {"openexr", "hdr", "pfm"}
_COLORSPACES = ("linear", "srgb")
# extension -> (OIIO format name, allowed bit depths, default bit depth)
_WRITE_FORMATS = {
    ".exr": ("openexr", (16, 32), 32),
    ".hdr": ("hdr", (32,), 32),
    ".png": ("png", (8, 16), 8),
    ".jpg": ("jpeg", (8,), 8),
    ".jpeg": ("jpeg", (8,), 8),
    ".tif": ("tiff", (8, 16, 32), 8),
    ".tiff": ("tiff", (8, 16, 32), 8),
}


def srgb_to_linear(x) -> np.ndarray:
    """sRGB-encoded values to linear (IEC 61966-2-1 EOTF via colour-science); float32, same shape."""
    import colour  # here, not at import: colour-science pulls in matplotlib and pandas (~120 MiB)

    return np.asarray(colour.cctf_decoding(np.asarray(x, np.float64), function="sRGB"), np.float32)


def linear_to_srgb(x) -> np.ndarray:
    """Linear values to sRGB encoding (inverse EOTF via colour-science); float32, same shape.

    No clipping: out-of-range values go through the (sign-preserving) curve; clip before
    quantising.
    """
    import colour

    return np.asarray(colour.cctf_encoding(np.asarray(x, np.float64), function="sRGB"), np.float32)


def _oiio_error(buf_or_out) -> str:
    # OIIO keeps errors both on the object and globally; fetch both so none leaks into later calls.
    msgs = []
    with contextlib.suppress(Exception):
        msgs.append(buf_or_out.geterror())
    with contextlib.suppress(Exception):
        msgs.append(oiio.geterror())
    lines = []
    for m in msgs:
        for line in (m or "").splitlines():
            if line.strip() and line.strip() not in lines:
                lines.append(line.strip())
    return "; ".join(lines) or "unknown OpenImageIO error"


@contextlib.contextmanager
def _quiet_c_stderr() -> Iterator[None]:
    """Swallow what C libraries write to file descriptor 2 (libpng prints its errors there
    besides returning them to OpenImageIO). Python-level ``sys.stderr`` output is flushed first;
    if the descriptor cannot be duplicated, nothing is redirected."""
    with contextlib.suppress(Exception):
        sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _check_jpeg_complete(path: str) -> None:
    """libjpeg pads a truncated JPEG with grey and ImageBuf reports success; a direct decode
    with ImageInput keeps the decoder's complaint ("Premature end of JPEG file")."""
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise SceneError(f"cannot read the image ({_oiio_error(oiio)})", path=path)
    try:
        px = inp.read_image(0, 0, 0, -1, oiio.UINT8)
        err = inp.geterror()
    finally:
        inp.close()
    if px is None or err:
        why = (err or "").strip() or _oiio_error(inp)
        raise SceneError(f"the JPEG data is truncated or corrupt ({'; '.join(why.splitlines())})", path=path)


def _read_buf(path: str):
    """Read the first subimage as float with EXIF orientation applied: ``(buf, stored_linear)``.

    ``stored_linear`` is the colour-space guess from the *file* (EXR/HDR/PFM, or float/half
    samples): it is taken before the reorientation, whose output buffer is float and has no
    file format (so an oriented 8-bit JPEG would otherwise pass for linear data)."""
    if not os.path.exists(path):
        raise SceneError("image file not found", path=path)
    if not os.path.isfile(path):
        raise SceneError("image path is not a file", path=path)
    config = oiio.ImageSpec()
    # Keep RGB as stored: by default OIIO premultiplies unassociated (PNG/TIFF) alpha on read,
    # which would darken semi-transparent pixels once the alpha is dropped.
    config.attribute("oiio:UnassociatedAlpha", 1)
    with _quiet_c_stderr():
        buf = oiio.ImageBuf(path, 0, 0, config)
        ok = buf.read(subimage=0, miplevel=0, force=True, convert=oiio.FLOAT)
        if not ok or buf.has_error:
            raise SceneError(f"cannot read the image ({_oiio_error(buf)})", path=path)
        if buf.file_format_name == "jpeg":
            _check_jpeg_complete(path)
        stored_linear = _is_linear_spec(buf.file_format_name, buf.nativespec())
        if buf.orientation != 1:
            out = oiio.ImageBufAlgo.reorient(buf)
            if out.has_error:
                raise SceneError(f"cannot apply the EXIF orientation ({_oiio_error(out)})", path=path)
            buf = out
    return buf, stored_linear


def _is_linear_spec(format_name: str, spec) -> bool:
    return format_name in _LINEAR_FORMATS or spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)


def stored_linear(path) -> bool | None:
    """Whether an image file holds linear HDR data (EXR, HDR, PFM, or float/half samples, e.g. a
    float TIFF) rather than integer sRGB-style data with a white point; reads the header only.
    None when the file cannot be opened. This is the guess :func:`read_image` makes, and HDR files
    have no clipping level (``relightjax.pipeline.clip_level_of``)."""
    path = os.fspath(path)
    with _quiet_c_stderr():
        inp = oiio.ImageInput.open(path)
        if inp is None:
            oiio.geterror()  # do not leak the message into a later call
            return None
        try:
            return _is_linear_spec(inp.format_name(), inp.spec())
        finally:
            inp.close()


def image_orientation(path) -> int:
    """The EXIF orientation tag of an image file (1 = as stored, 6 = rotate 90 degrees clockwise
    to display, ...; 1 when absent or unreadable). :func:`read_image` applies it."""
    path = os.fspath(path)
    with _quiet_c_stderr():
        inp = oiio.ImageInput.open(path)
        if inp is None:
            oiio.geterror()  # do not leak the message into a later call
            return 1
        try:
            return int(inp.spec().get_int_attribute("Orientation", 1))
        finally:
            inp.close()


def _select_rgb(pixels: np.ndarray, names: tuple, alpha: int, path: str) -> np.ndarray:
    """(H, W, C) -> (H, W, 3): R, G, B by name (OIIO may reorder EXR channels); 1 channel -> grey."""
    upper = [str(n).upper() for n in names]
    if all(c in upper for c in ("R", "G", "B")):
        idx = [upper.index(c) for c in ("R", "G", "B")]
        return pixels[..., idx]
    colour_idx = [i for i, n in enumerate(upper) if i != alpha and n != "A"]
    if len(colour_idx) == 1:
        return np.repeat(pixels[..., colour_idx[0] : colour_idx[0] + 1], 3, axis=-1)
    raise SceneError(f"cannot find R, G, B channels (channels are {', '.join(map(str, names))})", path=path)


def read_image(path, colorspace: str | None = None, return_invalid: bool = False):
    """Read an image as linear RGB.

    Returns ``img (H, W, 3) float32`` linear; with ``return_invalid=True`` returns
    ``(img, invalid (H, W) bool)`` where ``invalid`` flags pixels that were NaN/Inf in the file.
    Those pixels are set to 0 in ``img`` (so nothing downstream sees a NaN); callers give them
    zero weight via the mask.

    ``colorspace``: ``None`` (EXR/HDR/float files linear, integer files sRGB), ``'linear'`` or
    ``'srgb'``. RGBA drops alpha; single-channel (grey) is replicated to 3 channels; channels
    are picked by name; the EXIF orientation is applied (row 0 is the top of the displayed image).
    """
    path = os.fspath(path)
    if colorspace is not None and colorspace not in _COLORSPACES:
        raise SceneError(f"colorspace must be 'linear' or 'srgb', got {colorspace!r}", path=path)
    buf, stored_linear = _read_buf(path)
    spec = buf.spec()
    try:
        pixels = np.asarray(buf.get_pixels(oiio.FLOAT), np.float32)
    except Exception as exc:  # noqa: BLE001 - any decoder failure is a file problem
        raise SceneError(f"cannot decode the pixels ({exc})", path=path) from None
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.ndim != 3 or pixels.shape[0] == 0 or pixels.shape[1] == 0:
        raise SceneError(f"expected a 2D image, got pixel array of shape {pixels.shape}", path=path)
    img = _select_rgb(pixels, tuple(spec.channelnames), spec.alpha_channel, path)
    img = np.ascontiguousarray(img, np.float32)

    if colorspace is None:
        colorspace = "linear" if stored_linear else "srgb"

    invalid = ~np.all(np.isfinite(img), axis=-1)
    if invalid.any():
        img[invalid] = 0.0
    if colorspace == "srgb":
        img = srgb_to_linear(img)
    if return_invalid:
        return img, invalid
    return img


def read_mask(path) -> np.ndarray:
    """Read a mask image: ``(H, W) bool``, True where any colour channel is non-zero (and finite).

    Alpha is ignored unless the image has nothing else; the EXIF orientation is applied, so the
    mask lines up with a photo read by :func:`read_image`.
    """
    path = os.fspath(path)
    buf, _ = _read_buf(path)
    spec = buf.spec()
    pixels = np.asarray(buf.get_pixels(oiio.FLOAT), np.float32)
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    names = [str(n).upper() for n in spec.channelnames]
    keep = [i for i, n in enumerate(names) if i != spec.alpha_channel and n != "A"] or list(range(len(names)))
    sel = pixels[..., keep]
    return np.any(np.isfinite(sel) & (sel != 0), axis=-1)


def _temporary_beside(path, suffix: str) -> str:
    """A hidden temporary file name in ``path``'s folder (``os.replace`` is atomic only within
    one file system), after checking that the folder exists and ``path`` is not a folder."""
    folder, name = os.path.split(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(folder):
        raise SceneError("the output folder does not exist", path=path)
    if os.path.isdir(path):
        raise SceneError("the output path is a folder", path=path)
    return os.path.join(folder, f".{name}.{secrets.token_hex(6)}{suffix}")


@contextlib.contextmanager
def atomic_path(path) -> Iterator[str]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    On any exception the temporary file is removed and nothing is left at ``path`` that was not
    there before. The temporary lives in the same folder because ``os.replace`` is only atomic
    within one file system.
    """
    path = os.path.abspath(os.fspath(path))
    tmp = _temporary_beside(path, ".tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def write_together(jobs) -> None:
    """Write ``[(path, write), ...]`` all or nothing: ``write(tmp)`` writes each file to a hidden
    temporary beside its target (same extension, so writers that pick the format from it work),
    and only when every write has succeeded are they renamed onto the targets; a failure removes
    the temporaries. A :class:`SceneError` from ``write`` names the target, not the temporary."""
    done = []
    try:
        for path, write in jobs:
            tmp = _temporary_beside(path, os.path.splitext(os.fspath(path))[1])
            done.append((tmp, path))
            try:
                write(tmp)
            except SceneError as e:
                raise SceneError(e.detail, path=path, key=e.key) from None
        for tmp, path in done:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in done:
            with contextlib.suppress(OSError):
                os.remove(tmp)
        raise


def _parse_bit_depth(bit_depth, ext: str, path: str) -> int:
    fmt, allowed, default = _WRITE_FORMATS[ext]
    if bit_depth is None:
        return default
    aliases = {"half": 16, "float": 32, "uint8": 8, "uint16": 16}
    bd = aliases.get(bit_depth, bit_depth) if isinstance(bit_depth, str) else bit_depth
    if isinstance(bd, bool) or bd not in allowed:
        raise SceneError(f"bit depth {bit_depth!r} is not supported for {ext} (use one of {allowed})",
                         path=path)
    return int(bd)


def write_image(path, img_linear, bit_depth=None) -> None:
    """Write linear RGB ``img_linear`` ((H, W, 3), (H, W, 1) or (H, W); any real dtype) atomically.

    - ``.exr``: linear float32 (``bit_depth=16`` or ``'half'`` for half floats); values as given,
      NaN/Inf included. ``.hdr``: linear RGBE.
    - ``.png`` (8 or 16 bit), ``.jpg``/``.jpeg`` (8 bit), ``.tif``/``.tiff`` (8/16 bit sRGB, or 32
      bit linear float): clipped to [0, 1] in linear (NaN -> 0), sRGB-encoded, rounded.

    Unsupported extensions, bad bit depths, bad shapes and write failures raise
    :class:`SceneError`; no output or temporary file is left behind then.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in _WRITE_FORMATS:
        raise SceneError(f"unsupported image format {ext or '(no extension)'!r} "
                         f"(use one of {', '.join(sorted(_WRITE_FORMATS))})", path=path)
    fmt, _, _ = _WRITE_FORMATS[ext]
    bd = _parse_bit_depth(bit_depth, ext, path)
    try:
        arr = np.asarray(img_linear, np.float32)
    except (TypeError, ValueError) as exc:
        raise SceneError(f"image data is not numeric ({exc})", path=path) from None
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[-1] not in (1, 3) or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise SceneError(f"expected an (H, W, 3), (H, W, 1) or (H, W) image, got shape {arr.shape}",
                         path=path)
    if arr.shape[-1] == 1:
        arr = np.repeat(arr, 3, axis=-1)
    h, w, c = arr.shape

    linear_out = fmt in ("openexr", "hdr") or bd == 32
    if linear_out:
        data, oiio_type = np.ascontiguousarray(arr), (oiio.HALF if bd == 16 else oiio.FLOAT)
    else:
        # NaN -> 0, +Inf -> 1: out-of-gamut values are clipped, never wrapped by the integer cast.
        clipped = np.clip(np.nan_to_num(arr, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        enc = np.clip(linear_to_srgb(clipped), 0.0, 1.0)
        scale, dtype, oiio_type = ((255.0, np.uint8, oiio.UINT8) if bd == 8
                                   else (65535.0, np.uint16, oiio.UINT16))
        data = np.ascontiguousarray(np.round(enc * scale).astype(dtype))

    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(fmt)  # by format name: the temp file's suffix is '.tmp'
        if out is None:
            raise SceneError(f"OpenImageIO cannot write {fmt} files ({_oiio_error(oiio)})", path=path)
        spec = oiio.ImageSpec(w, h, c, oiio_type)
        spec.channelnames = ("R", "G", "B")
        if fmt == "jpeg":
            spec.attribute("Compression", "jpeg:95")
        if not out.open(tmp, spec):
            raise SceneError(f"cannot open the image for writing ({_oiio_error(out)})", path=path)
        ok = out.write_image(data)
        ok = out.close() and ok
        if not ok:
            raise SceneError(f"cannot write the image ({_oiio_error(out)})", path=path)
