"""Image I/O: colour decoding, bit depths, channels, orientation, non-finite pixels, atomicity."""

from __future__ import annotations

import os

import colour
import cv2
import numpy as np
import OpenImageIO as oiio
import pytest

from relightjax.errors import SceneError
from relightjax.io import (atomic_path, linear_to_srgb, read_image, read_mask, srgb_to_linear,
                           write_image)


def _write_raw(path, data, fmt, names=None, orientation=None):
    """Write raw pixel values with OIIO (no colour handling): data (H, W, C)."""
    h, w, c = data.shape
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(w, h, c, fmt)
    if names:
        spec.channelnames = names
    if orientation:
        spec.attribute("Orientation", orientation)
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(data))
    assert out.close()


def _files(folder):
    return sorted(os.listdir(folder))


# ----------------------------------------------------------------------------- colour curves
def test_srgb_known_values():
    assert srgb_to_linear(0.5) == pytest.approx(0.21404114, abs=1e-7)
    assert linear_to_srgb(0.21404114) == pytest.approx(0.5, abs=1e-6)
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_to_linear(x), colour.cctf_decoding(x, function="sRGB"), atol=1e-7)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-6)
    assert srgb_to_linear(x).dtype == np.float32 and linear_to_srgb(x).dtype == np.float32


def test_png_8bit_decoded_from_srgb(tmp_path):
    raw = np.array([[[0, 128, 255], [64, 0, 192]]], np.uint8)
    p = tmp_path / "a.png"
    _write_raw(p, raw, oiio.UINT8)
    img = read_image(p)
    assert img.shape == (1, 2, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img, colour.cctf_decoding(raw / 255.0, function="sRGB"), atol=1e-6)
    np.testing.assert_allclose(read_image(p, colorspace="linear"), raw / 255.0, atol=1e-6)
    np.testing.assert_allclose(read_image(p, colorspace="srgb"), img)
    with pytest.raises(SceneError, match="colorspace"):
        read_image(p, colorspace="rec709")


# ----------------------------------------------------------------------------- round trips
def test_exr_float32_round_trip_exact(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.random((7, 5, 3)) * 100 - 1).astype(np.float32)  # HDR and negative values kept
    p = tmp_path / "a.exr"
    write_image(p, img)
    back = read_image(p)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, img)
    buf = oiio.ImageBuf(str(p))
    assert buf.nativespec().format == oiio.FLOAT


def test_exr_half(tmp_path):
    img = np.random.default_rng(1).random((4, 6, 3)).astype(np.float32)
    p = tmp_path / "h.exr"
    write_image(p, img, bit_depth="half")
    assert oiio.ImageBuf(str(p)).nativespec().format == oiio.HALF
    np.testing.assert_array_equal(read_image(p), img.astype(np.float16).astype(np.float32))
    write_image(p, img, bit_depth=16)
    assert oiio.ImageBuf(str(p)).nativespec().format == oiio.HALF


def test_png_16bit_round_trip(tmp_path):
    img = np.random.default_rng(2).random((5, 4, 3)).astype(np.float32)
    p = tmp_path / "a.png"
    write_image(p, img, bit_depth=16)
    assert oiio.ImageBuf(str(p)).nativespec().format == oiio.UINT16
    # independent decoder: OpenCV reads the 16-bit code values (BGR)
    codes = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[..., ::-1]
    assert codes.dtype == np.uint16
    expect = np.round(colour.cctf_encoding(img.astype(np.float64), function="sRGB") * 65535)
    np.testing.assert_array_equal(codes, expect)
    np.testing.assert_allclose(read_image(p), img, atol=2e-5)


def test_png_8bit_encoding_clips_and_rounds(tmp_path):
    img = np.array([[[0.21404114, -1.0, 7.0], [np.nan, np.inf, 0.0]]], np.float32)
    p = tmp_path / "c.png"
    write_image(p, img)
    codes = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)[..., ::-1]
    np.testing.assert_array_equal(codes, [[[128, 0, 255], [0, 255, 0]]])


def test_jpeg_and_tiff(tmp_path):
    img = np.full((8, 8, 3), 0.2, np.float32)
    write_image(tmp_path / "a.jpg", img)
    np.testing.assert_allclose(read_image(tmp_path / "a.jpg"), img, atol=5e-3)
    write_image(tmp_path / "a.tif", img, bit_depth=16)
    np.testing.assert_allclose(read_image(tmp_path / "a.tif"), img, atol=1e-4)
    write_image(tmp_path / "f.tif", img, bit_depth=32)  # float TIFF is linear both ways
    np.testing.assert_array_equal(read_image(tmp_path / "f.tif"), img)


def test_grey_input_accepted_by_write(tmp_path):
    g = np.random.default_rng(3).random((3, 4)).astype(np.float32)
    write_image(tmp_path / "g.exr", g)
    back = read_image(tmp_path / "g.exr")
    np.testing.assert_array_equal(back, np.repeat(g[..., None], 3, -1))


# ----------------------------------------------------------------------------- channels
def test_single_channel_replicated(tmp_path):
    raw = np.array([[[10], [200]]], np.uint8)
    p = tmp_path / "g.png"
    _write_raw(p, raw, oiio.UINT8)
    img = read_image(p)
    assert img.shape == (1, 2, 3)
    expect = colour.cctf_decoding(raw[..., 0] / 255.0, function="sRGB")
    for c in range(3):
        np.testing.assert_allclose(img[..., c], expect, atol=1e-6)


def test_rgba_drops_alpha_without_premultiplying(tmp_path):
    bgra = np.zeros((1, 2, 4), np.uint8)
    bgra[..., 2] = 200  # red
    bgra[..., 1] = 50  # green
    bgra[..., 3] = [255, 51]  # second pixel mostly transparent
    p = tmp_path / "rgba.png"
    cv2.imwrite(str(p), bgra)
    img = read_image(p, colorspace="linear")
    assert img.shape == (1, 2, 3)
    np.testing.assert_allclose(img[0, :, 0], 200 / 255, atol=1e-6)
    np.testing.assert_allclose(img[0, :, 1], 50 / 255, atol=1e-6)


def test_exr_channels_selected_by_name(tmp_path):
    # channels stored in an unusual order: B, G, R, A (OIIO may reorder; we pick by name)
    data = np.zeros((2, 2, 4), np.float32)
    data[..., 0], data[..., 1], data[..., 2], data[..., 3] = 3.0, 2.0, 1.0, 0.5
    p = tmp_path / "bgra.exr"
    _write_raw(p, data, oiio.FLOAT, names=("B", "G", "R", "A"))
    img = read_image(p)
    np.testing.assert_array_equal(img[0, 0], [1.0, 2.0, 3.0])


def test_two_unnamed_channels_rejected(tmp_path):
    p = tmp_path / "uv.exr"
    _write_raw(p, np.zeros((2, 2, 2), np.float32), oiio.FLOAT, names=("U", "V"))
    with pytest.raises(SceneError, match="uv.exr.*R, G, B"):
        read_image(p)


def test_exif_orientation_applied(tmp_path):
    raw = np.zeros((2, 3, 3), np.uint8)
    raw[0, 0] = 255  # white top-left of the stored pixels
    p = tmp_path / "o.tif"
    _write_raw(p, raw, oiio.UINT8, orientation=6)  # 6: display rotated 90 degrees clockwise
    img = read_image(p)
    assert img.shape == (3, 2, 3)
    assert img[0, 1, 0] == pytest.approx(1.0) and img.sum() == pytest.approx(3.0)
    m = read_mask(p)
    assert m.shape == (3, 2) and m[0, 1] and m.sum() == 1


# ----------------------------------------------------------------------------- invalid pixels
def test_nan_pixels_flagged(tmp_path):
    img = np.ones((3, 4, 3), np.float32)
    img[1, 2, 0] = np.nan
    img[0, 0, 2] = np.inf
    img[2, 3, 1] = -np.inf
    p = tmp_path / "nan.exr"
    write_image(p, img)
    out, invalid = read_image(p, return_invalid=True)
    assert invalid.shape == (3, 4) and invalid.dtype == bool
    assert set(zip(*np.nonzero(invalid))) == {(1, 2), (0, 0), (2, 3)}
    assert np.all(np.isfinite(out))
    assert np.all(out[invalid] == 0) and np.all(out[~invalid] == 1)
    assert np.all(np.isfinite(read_image(p)))


# ----------------------------------------------------------------------------- masks
def test_read_mask(tmp_path):
    raw = np.zeros((3, 4), np.uint8)
    raw[1, 1:3] = 255
    raw[2, 0] = 1
    cv2.imwrite(str(tmp_path / "m.png"), raw)
    m = read_mask(tmp_path / "m.png")
    assert m.dtype == bool and m.shape == (3, 4)
    np.testing.assert_array_equal(m, raw != 0)
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[0, 1, 0] = 9  # non-zero in one channel only (blue in BGR)
    cv2.imwrite(str(tmp_path / "c.png"), rgb)
    np.testing.assert_array_equal(read_mask(tmp_path / "c.png"), [[False, True], [False, False]])


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize("kind", ["missing", "truncated", "garbage", "folder"])
def test_unreadable_image_errors(tmp_path, kind):
    p = tmp_path / "photo.png"
    if kind == "truncated":
        write_image(p, np.random.default_rng(0).random((32, 32, 3)))
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
    elif kind == "garbage":
        p.write_bytes(b"this is not an image")
    elif kind == "folder":
        p.mkdir()
    with pytest.raises(SceneError, match="photo.png"):
        read_image(p)
    with pytest.raises(SceneError, match="photo.png"):
        read_mask(p)


def test_truncated_exr(tmp_path):
    p = tmp_path / "t.exr"
    write_image(p, np.random.default_rng(0).random((64, 64, 3)))
    data = p.read_bytes()
    p.write_bytes(data[:-100])
    with pytest.raises(SceneError, match="t.exr"):
        read_image(p)


# ----------------------------------------------------------------------------- atomic writes
def test_unsupported_extension_leaves_nothing(tmp_path):
    with pytest.raises(SceneError, match=r"out\.xyz.*unsupported"):
        write_image(tmp_path / "out.xyz", np.zeros((2, 2, 3)))
    assert _files(tmp_path) == []


@pytest.mark.parametrize("bad", [dict(img=np.zeros((2, 2, 5))), dict(img=np.zeros(3)),
                                 dict(img=np.zeros((2, 2, 3)), bit_depth=12),
                                 dict(img=np.zeros((2, 2, 3)), bit_depth=16, ext=".jpg"),
                                 dict(img=[["a"]])])
def test_bad_write_arguments_leave_nothing(tmp_path, bad):
    p = tmp_path / ("out" + bad.get("ext", ".png"))
    with pytest.raises(SceneError, match="out"):
        write_image(p, bad["img"], bit_depth=bad.get("bit_depth"))
    assert _files(tmp_path) == []


def test_failed_write_keeps_previous_file(tmp_path, monkeypatch):
    p = tmp_path / "keep.exr"
    old = np.full((2, 2, 3), 5.0, np.float32)
    write_image(p, old)

    real_create = oiio.ImageOutput.create

    class Failing:
        def __init__(self, inner):
            self.inner = inner

        def open(self, *a):
            return self.inner.open(*a)

        def write_image(self, *a):
            return False  # as if the disk filled up mid-write

        def close(self):
            return self.inner.close()

        def geterror(self):
            return "simulated failure"

    monkeypatch.setattr(oiio.ImageOutput, "create", staticmethod(lambda name: Failing(real_create(name))))
    with pytest.raises(SceneError, match="simulated failure"):
        write_image(p, np.zeros((2, 2, 3)))
    monkeypatch.undo()
    assert _files(tmp_path) == ["keep.exr"]
    np.testing.assert_array_equal(read_image(p), old)


def test_missing_output_folder(tmp_path):
    with pytest.raises(SceneError, match="folder"):
        write_image(tmp_path / "nope" / "a.png", np.zeros((2, 2, 3)))


def test_atomic_path_cleans_up_on_error(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "x.txt") as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise RuntimeError("boom")
    assert _files(tmp_path) == []
    with atomic_path(tmp_path / "x.txt") as tmp:
        with open(tmp, "w") as fh:
            fh.write("whole")
    assert (tmp_path / "x.txt").read_text() == "whole" and _files(tmp_path) == ["x.txt"]


# ----------------------------------------------------------------------------- issue 6 additions
def _jpeg_with_orientation(path, raw, orientation):
    out = oiio.ImageOutput.create(str(path))
    h, w, c = raw.shape
    spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
    spec.attribute("Orientation", orientation)
    spec.attribute("Compression", "jpeg:100")
    assert out.open(str(path), spec) and out.write_image(np.ascontiguousarray(raw)) and out.close()


@pytest.mark.parametrize("orientation, shape", [(1, (16, 24)), (3, (16, 24)), (6, (24, 16)), (8, (24, 16))])
def test_jpeg_exif_orientation_applied_like_opencv(tmp_path, orientation, shape):
    # the loader applies the EXIF orientation (row 0 = top of the displayed image), as OpenCV's
    # imread does by default: the two agree up to the JPEG decoders' rounding
    raw = np.zeros((16, 24, 3), np.uint8)
    raw[:8, :8] = 255  # a white block at the top-left of the stored pixels
    p = tmp_path / f"o{orientation}.jpg"
    _jpeg_with_orientation(p, raw, orientation)
    img = read_image(p, colorspace="linear")
    assert img.shape == shape + (3,)
    ref = cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1] / 255.0
    assert ref.shape == img.shape
    np.testing.assert_allclose(img, ref, atol=3 / 255)
    assert read_mask(p).shape == shape


def test_truncated_jpeg_is_an_error(tmp_path):
    # libjpeg pads a truncated JPEG with grey and reports success through ImageBuf: it must not
    # become a silently grey photo
    p = tmp_path / "cut.jpg"
    write_image(p, np.random.default_rng(0).random((48, 64, 3)))
    data = p.read_bytes()
    for frac in (0.3, 0.7, 0.98):
        p.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(SceneError, match=r"cut\.jpg.*(truncated|Premature end)"):
            read_image(p)
    p.write_bytes(data)
    assert read_image(p).shape == (48, 64, 3)


@pytest.mark.parametrize("ext", ["png", "jpg", "exr", "tif"])
def test_damaged_image_prints_nothing_besides_the_error(tmp_path, capfd, ext):
    # libpng writes its own "libpng error: ..." lines on file descriptor 2; the CLI's promise is
    # one sentence, so the reader swallows them (their text is in the SceneError)
    p = tmp_path / f"d.{ext}"
    write_image(p, np.random.default_rng(0).random((40, 40, 3)))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    capfd.readouterr()
    with pytest.raises(SceneError, match=rf"d\.{ext}"):
        read_image(p)
    with pytest.raises(SceneError):
        read_mask(p)
    out, err = capfd.readouterr()
    assert out == "" and err == "", err


@pytest.mark.parametrize("orientation", [3, 6, 8])
def test_oriented_8bit_image_is_still_decoded_from_srgb(tmp_path, orientation):
    # the reoriented buffer is float without a file format: the sRGB-or-linear decision must be
    # made from the file, or a portrait phone JPEG would be taken as linear data
    raw = (np.arange(4 * 6 * 3).reshape(4, 6, 3) * 3 + 40).astype(np.uint8)
    _write_raw(tmp_path / "plain.tif", raw, oiio.UINT8)
    _write_raw(tmp_path / "turned.tif", raw, oiio.UINT8, orientation=orientation)
    plain, turned = read_image(tmp_path / "plain.tif"), read_image(tmp_path / "turned.tif")
    np.testing.assert_allclose(plain, colour.cctf_decoding(raw / 255.0, function="sRGB"), atol=1e-6)
    k = {3: 2, 6: -1, 8: 1}[orientation]  # quarter turns (counter-clockwise) that display it
    np.testing.assert_array_equal(turned, np.rot90(plain, k))


# ----------------------------------------------------------------------------- issue 16 additions
@pytest.mark.parametrize("name,fmt,linear", [("a.exr", oiio.FLOAT, True), ("a.hdr", oiio.FLOAT, True),
                                             ("a.pfm", oiio.FLOAT, True), ("f.tif", oiio.FLOAT, True),
                                             ("h.tif", oiio.HALF, True), ("a.png", oiio.UINT8, False),
                                             ("a16.png", oiio.UINT16, False), ("a16.tif", oiio.UINT16, False)])
def test_hdr_is_what_the_file_stores_and_hdr_has_no_clip_level(tmp_path, name, fmt, linear):
    # a float TIFF and a PFM are linear HDR like an EXR: read as stored, with no clip level (a
    # sky at 4.0 in a float TIFF is not "clipped at the 8-bit white point")
    import types

    from relightjax.io import stored_linear
    from relightjax.pipeline import LDR_CLIP_LEVEL, clip_level_of

    v = np.array([0.02, 0.5, 4.0], np.float32) if linear else np.array([0.1, 0.5, 0.9], np.float32)
    data = np.broadcast_to(v, (4, 6, 3)).copy()
    if fmt == oiio.UINT8:
        data = np.round(data * 255).astype(np.uint8)
    elif fmt == oiio.UINT16:
        data = np.round(data * 65535).astype(np.uint16)
    _write_raw(tmp_path / name, data, fmt)
    assert stored_linear(tmp_path / name) is linear
    level = clip_level_of(types.SimpleNamespace(image_path=str(tmp_path / name)))
    assert level == (None if linear else LDR_CLIP_LEVEL)
    img = read_image(tmp_path / name)
    if linear and name != "a.hdr":
        np.testing.assert_allclose(img[0, 0], v, rtol=1e-3 if fmt == oiio.HALF else 0)
    elif linear:  # RGBE: 8 mantissa bits under the pixel's largest channel's exponent
        np.testing.assert_allclose(img[0, 0], v, atol=v.max() / 2**7)


def test_stored_linear_of_a_missing_file_is_none(tmp_path):
    from relightjax.io import stored_linear

    assert stored_linear(tmp_path / "none.exr") is None
