"""The Mitsuba reference-bundle renderer: files, camera conversion and irradiance units.

Runs on ``scalar_rgb`` (no LLVM needed) at 64x48; skipped when mitsuba is not installed.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

mi = pytest.importorskip("mitsuba")
oiio = pytest.importorskip("OpenImageIO")

from relightjax.reference import mitsuba as rm  # noqa: E402
from relightjax.reference import shapes  # noqa: E402

VARIANT = "scalar_rgb"
SPP = 16
SUN = rm.sun([0.3, -0.4, 0.8], [3.0, 2.5, 2.0], angular_diameter_deg=0.53)
LAMP = rm.point([1.5, -1.0, 1.2], [2.0, 2.0, 2.0])
BOX_CENTRE = np.array([0.0, 0.0])


def _scene() -> rm.SceneDescription:
    parts = [
        rm.Part("ground", shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 20.0, 20.0), (0.5, 0.5, 0.5)),
        rm.Part("box", shapes.box([*BOX_CENTRE, 0.25], [0.5, 0.5, 0.5]), (0.3, 0.3, 0.3)),
        rm.Part("card", shapes.calibration_card(1.0, -0.5, size=0.2), (0.8, 0.8, 0.8)),
    ]
    # non-square image and an off-centre principal point (the usual place for a half-pixel slip)
    cam = rm.LookAtCamera((0.5, -5.0, 3.0), (0.0, 0.5, 0.0), (0, 0, 1), 60.0, 64, 48, (0.05, -0.08))
    return rm.SceneDescription(parts, cam, {"ambient": [0.6, 0.7, 0.9], "lights": [SUN]},
                               {"lamp": {"ambient": [0.05, 0.05, 0.05], "lights": [LAMP]}},
                               calibration={"parts": ["card"], "albedo": [0.8, 0.8, 0.8]})


def _read(path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    assert buf.spec().nchannels == 3 and buf.spec().format == oiio.FLOAT, path
    return buf.get_pixels(oiio.FLOAT)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle")
    desc = _scene()
    info = rm.write_bundle(desc, out, spp=SPP, variant=VARIANT, log=None)
    pos, hit = rm.render_positions(desc, variant=VARIANT)
    # open ground: the upper hemisphere is free (box and card take < 0.3% of the cosine-weighted
    # sky from here), away from the ground's far edge where pixels are part ground, part sky
    far = (hit & (np.abs(pos[..., 2]) < 1e-4) & (np.abs(pos[..., :2]).max(-1) < 7.0)
           & (np.linalg.norm(pos[..., :2] - BOX_CENTRE, axis=-1) > 2.5)
           & (np.linalg.norm(pos[..., :2] - [1.0, -0.5], axis=-1) > 2.5))
    assert far.sum() > 300
    return out, desc, info, pos, far


def test_bundle_files(bundle):
    out, desc, info, _, _ = bundle
    for f in ["scene.yaml", "scene.glb", "photo.exr", "photo.png", "reference.json", "targets/lamp.yaml",
              "gt/lamp.exr", "white/direct_original.exr", "white/direct_lamp.exr", "white/sky.exr"]:
        assert (out / f).is_file(), f
    scene = yaml.safe_load((out / "scene.yaml").read_text())
    assert set(scene) == {"mesh", "image", "camera", "lighting", "calibration"}
    assert scene["calibration"] == {"parts": ["card"], "albedo": [0.8, 0.8, 0.8]}
    np.testing.assert_allclose(scene["camera"]["K"], desc.camera.K())
    np.testing.assert_allclose(scene["camera"]["world_to_camera"], desc.camera.world_to_camera())
    assert yaml.safe_load((out / "targets/lamp.yaml").read_text())["lights"][0]["type"] == "point"
    assert _read(out / "photo.exr").shape == (48, 64, 3)
    assert json.loads((out / "reference.json").read_text())["targets"] == ["lamp"]
    rm.check_glb(out / "scene.glb", desc.parts)  # names, vertices (node transforms baked), faces


def test_bundle_loads_with_the_scene_loader(bundle):
    """The bundle follows SCENE_FORMAT as the project reads it (strict keys, parts, camera, photo)."""
    from relightjax.scene import load_lighting, load_scene

    out, desc, _, _, _ = bundle
    scene = load_scene(out / "scene.yaml")
    assert sorted(scene.mesh.part_names) == sorted(p.name for p in desc.parts)
    np.testing.assert_allclose(scene.photo, _read(out / "photo.exr"))
    np.testing.assert_allclose(scene.camera.K, desc.camera.K())
    assert load_lighting(out / "targets/lamp.yaml").num_points == 1


def test_verify_camera():
    d = rm.verify_camera(_scene(), variant=VARIANT, details=True)
    # 1 spp: one uniform point per pixel, so a right camera gives a median of sqrt(1/(2 pi)) = 0.40
    # px and a mean offset of 0 +- 0.29/sqrt(pixels) (0.006 px here); a 0.3 px slip of the
    # principal point still has a median < 0.5 px but an offset of 0.3 px
    assert d["median_px"] < 0.5
    assert np.all(np.abs(d["mean_offset_px"]) < 0.05)


def test_verify_camera_catches_a_principal_point_slip(monkeypatch):
    K = rm.LookAtCamera.K
    monkeypatch.setattr(rm.LookAtCamera, "K", lambda self: K(self) + [[0, 0, 0.3], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(AssertionError, match="does not match"):
        rm.verify_camera(_scene(), variant=VARIANT, check=True)


def test_sky_visibility_is_one_on_open_ground(bundle):
    out, _, _, _, far = bundle
    sky = _read(out / "white/sky.exr")[far]
    # worst-case estimator (uniform-sphere emitter sampling alone, 4 max(cos, 0) at radiance 1/pi)
    # has std sqrt(16/6 - 1) = 1.29 per sample; MIS with cosine BSDF samples only lowers it
    tol = 4 * 1.29 / np.sqrt(SPP * far.sum())
    assert abs(sky.mean() - 1.0) < tol, (sky.mean(), tol)


def test_sun_disc_irradiance_is_e_cos_theta(bundle):
    out, _, _, _, far = bundle
    direct = _read(out / "white/direct_original.exr")[far]
    d = np.asarray(SUN["direction"]) / np.linalg.norm(SUN["direction"])
    expected = np.asarray(SUN["irradiance"]) * d[2]
    # the disc is sampled by cone sampling (almost no noise); float32 quantises its solid angle
    # (1 - cos(half angle) = 1.07e-5), a bias measured at +0.3%
    np.testing.assert_allclose(direct, np.broadcast_to(expected, direct.shape), rtol=0.02)


def test_point_light_irradiance(bundle):
    out, desc, _, _, far = bundle
    direct = _read(out / "white/direct_lamp.exr")[far]
    # a pixel averages the irradiance over its footprint: average the closed form over 64 random
    # points of each pixel too (no occluder near these pixels, so I cos / r^2 holds at each point)
    expected = 0.0
    for seed in range(64):
        pos = rm.render_positions(desc, seed=seed, variant=VARIANT)[0][far]
        r = np.asarray(LAMP["position"]) - pos
        dist = np.linalg.norm(r, axis=-1, keepdims=True)
        expected = expected + np.asarray(LAMP["intensity"]) * (r[:, 2:] / dist) / dist**2 / 64
    ratio = direct / expected
    assert abs(ratio.mean() - 1.0) < 0.005, ratio.mean()
    # per pixel the render's own 16 footprint samples leave up to ~3% on grazing far pixels
    assert np.percentile(np.abs(ratio - 1.0), 99) < 0.04


def test_texture_orientation():
    """trimesh UVs (v = 0 at a texture's bottom row) land where trimesh/glTF put them."""
    tex = np.full((8, 8, 3), 0.2, np.float32)
    tex[:4] = 0.9  # top half of the image <-> v > 0.5 <-> +y on this quad
    parts = [rm.Part("ground", shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 4.0, 4.0, tile=4.0), tex)]
    cam = rm.LookAtCamera((0, 0, 6), (0, 0, 0), (0, 1, 0), 30.0, 32, 24)
    desc = rm.SceneDescription(parts, cam, {"ambient": [1.0, 1.0, 1.0], "lights": []})
    img = rm.render(desc, desc.original, spp=4, integrator="direct", variant=VARIANT)
    pos, hit = rm.render_positions(desc, variant=VARIANT)
    # bilinear lookup blends texels within half a texel (0.25 m) of the seam and of the wrapped edges
    top = hit & (pos[..., 1] > 0.3) & (pos[..., 1] < 1.7)
    bottom = hit & (pos[..., 1] < -0.3) & (pos[..., 1] > -1.7)
    np.testing.assert_allclose(img[top].mean() * np.pi, 0.9, rtol=0.05)
    np.testing.assert_allclose(img[bottom].mean() * np.pi, 0.2, rtol=0.05)


@pytest.mark.parametrize("ci,expect", [("true", "failed"), ("", "skipped")])
def test_missing_mitsuba_fails_in_ci_and_skips_elsewhere(pytester, monkeypatch, ci, expect):
    # tests/ci_reference.py: a module that cannot import Mitsuba is a failure when CI=true
    monkeypatch.setenv("CI", ci)
    pytester.makepyfile(test_needs_renderer="""
        import pytest
        mi = pytest.importorskip("mitsuba_not_installed_here")

        def test_render():
            pass
    """, test_inside="""
        import pytest

        def test_render():
            pytest.importorskip("mitsuba_not_installed_here")
    """)
    r = pytester.runpytest("-p", "ci_reference", "-q", "-p", "no:cacheprovider", "--continue-on-collection-errors",
                           "-W", "ignore::pytest.PytestAssertRewriteWarning")
    if expect == "failed":
        r.assert_outcomes(failed=1, errors=1)
        r.stdout.fnmatch_lines(["*CI=true and Mitsuba is missing*"])
    else:
        r.assert_outcomes(skipped=2)
