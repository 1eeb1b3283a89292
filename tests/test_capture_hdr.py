"""``relightjax hdr``: brackets of a known radiance through a known non-linear camera response
merge back to that radiance (up to the one scale Debevec's response leaves free)."""

from __future__ import annotations

import os

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from relightjax.capture import hdr  # noqa: E402
from relightjax.cli import main  # noqa: E402
from relightjax.io import read_image  # noqa: E402

TIMES = [1 / 64, 1 / 16, 1 / 4, 1.0, 4.0]


def _radiance(h=96, w=128, seed=0):
    """A scene spanning 4 decades: a log ramp across, a random texture of +-30% on top."""
    rng = np.random.default_rng(seed)
    ramp = np.logspace(-2.5, 1.5, w)[None, :, None]
    tex = 1 + 0.3 * cv2.GaussianBlur(rng.uniform(-1, 1, (h, w, 3)), (0, 0), 2)
    return (ramp * tex * np.array([1.0, 0.8, 0.6])).astype(np.float32)


def _camera(E, t, curve):
    """8-bit camera output of radiance ``E`` at time ``t`` through the tone ``curve``."""
    x = np.clip(E * t, 0, 1)
    return np.round(curve(x) * 255).astype(np.uint8)


_SRGB = lambda x: np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)  # noqa: E731
_FILMIC = lambda x: (lambda y: y * y * (3 - 2 * y))(np.power(x, 1 / 2.2))  # noqa: E731 - an S-shaped curve


def _write_brackets(folder, E, curve, exif=True):
    import OpenImageIO as oiio

    paths = []
    for i, t in enumerate(TIMES):
        rgb = _camera(E, t, curve)
        p = os.path.join(folder, f"b{i}.jpg" if exif else f"b{i}.png")
        spec = oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, "uint8")
        if exif:
            spec.attribute("ExposureTime", float(t))
            spec.attribute("Compression", "jpeg:100")
        out = oiio.ImageOutput.create(p)
        assert out.open(p, spec) and out.write_image(rgb) and out.close()
        paths.append(p)
    return paths


def _log_error(merged, E):
    """Median |log(merged / E)| after the best scale (the response's free constant)."""
    ok = np.all(merged > 0, axis=-1)
    d = np.log(merged[ok]) - np.log(E[ok])
    return float(np.median(np.abs(d - np.median(d)))), float(ok.mean())


@pytest.mark.parametrize("curve", [_SRGB, _FILMIC], ids=["srgb", "filmic"])
def test_merge_recovers_the_radiance(tmp_path, curve):
    E = _radiance()
    paths = _write_brackets(tmp_path, E, curve, exif=False)
    imgs, times = hdr.read_brackets(paths, TIMES)
    merged, response = hdr.merge_debevec(imgs, times)
    err, cover = _log_error(merged, E)
    assert cover > 0.99 and err < 0.015, (err, cover)  # 1.5% over four decades (measured 0.5%)
    assert np.all(np.diff(response[5:250].mean(1)) > 0)  # a monotone response
    # a single exposure decoded as sRGB: right only for the sRGB camera, off by far more otherwise
    from relightjax.io import srgb_to_linear

    single = srgb_to_linear(imgs[2][..., ::-1] / 255.0) / TIMES[2]
    mid = (imgs[2].min(-1) > 10) & (imgs[2].max(-1) < 245)
    d = np.log(single[mid] + 1e-9) - np.log(E[mid])
    single_err = float(np.median(np.abs(d - np.median(d))))
    if curve is _FILMIC:  # measured 0.47 against 0.005
        assert single_err > 0.2 and single_err > 20 * err, (single_err, err)
    else:
        assert single_err < 0.02, single_err


def test_cli_reads_exif_times_and_writes_linear_exr(tmp_path, capsys):
    E = _radiance()
    paths = _write_brackets(tmp_path, E, _SRGB, exif=True)
    assert hdr.exposure_time(paths[1]) == pytest.approx(TIMES[1])
    out = tmp_path / "photo.exr"
    code = main(["hdr", *paths, "-o", str(out), "--response", str(tmp_path / "resp.csv")])
    assert code == 0, capsys.readouterr().err
    merged = read_image(out)
    err, cover = _log_error(merged, E)
    assert cover > 0.99 and err < 0.05, err  # JPEG q100 adds a little
    assert np.loadtxt(tmp_path / "resp.csv", delimiter=",", skiprows=1).shape == (256, 4)


@pytest.mark.parametrize("argv,text", [
    (["--times", "0.1", "0.2"], "expected one exposure time per bracket (5), got 2"),
    (["--times", "1", "1", "2", "3", "4"], "same exposure time"),
    (["--times", "1", "-1", "2", "3", "4"], "positive exposure time"),
    ([], "no EXIF ExposureTime"),
])
def test_bad_brackets_exit_2(tmp_path, capsys, argv, text):
    paths = _write_brackets(tmp_path, _radiance(32, 32), _SRGB, exif=False)
    code = main(["hdr", *paths, "-o", str(tmp_path / "x.exr"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and text in err and "Traceback" not in err, err
    assert not (tmp_path / "x.exr").exists()
