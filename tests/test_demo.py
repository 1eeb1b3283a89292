"""The main job on the bundled (Mitsuba-rendered) scene, and the rasteriser on that real scene."""

import json
import os

import numpy as np
import pytest

from relightjax.demo import demo_scene_path

pytestmark = pytest.mark.skipif(not os.path.exists(demo_scene_path()), reason="bundled demo scene missing")


# relighting must beat leaving the photo as it is by this much against Mitsuba's render of each
# target (the old bound, 20 dB absolute, was below the unchanged photo's 22.5 dB on sun_moved).
# Measured with the test's options (4 sun samples, 16 sky directions, interreflection auto, which
# turns on here): the unchanged photo scores 10.6 (point_light), 22.5 (sun_moved) and 12.0 dB
# (sunset), the relit photo 41.2, 44.1 and 46.6 dB, margins 21.6-34.5 dB; a relighter that
# returns the photo unchanged scores the photo's own PSNR and fails
MARGIN_DB = 10.0


@pytest.fixture(scope="module")
def photo_psnr():
    """PSNR of the unchanged photo against each target's Mitsuba render (the score to beat)."""
    from relightjax.geometry import prepare_geometry
    from relightjax.io import read_image
    from relightjax.metrics import psnr_srgb
    from relightjax.raster import rasterize
    from relightjax.scene import load_scene

    s = load_scene(demo_scene_path())
    valid = np.asarray(rasterize(prepare_geometry(s.mesh.vertices, s.mesh.faces, s.mesh.face_part), s.camera).valid)
    gt = os.path.join(os.path.dirname(demo_scene_path()), "gt")
    return {f[:-4]: psnr_srgb(s.photo, read_image(os.path.join(gt, f)), valid) for f in sorted(os.listdir(gt))}


def _assert_beats_the_photo(summary, photo_psnr):
    assert set(photo_psnr) >= {"sun_moved", "point_light", "sunset"}
    for name, base in photo_psnr.items():
        got = summary["targets"][name]["psnr_vs_mitsuba_db"]  # every target has a ground truth
        assert got > base + MARGIN_DB, (name, got, base)


def test_demo_writes_images_figures_and_summary(tmp_path, photo_psnr):
    from relightjax.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--sun-samples", "4", "--sky-samples", "16", "--frames", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["targets"]) >= {"sun_moved", "point_light"}
    for name, entry in summary["targets"].items():
        for f in (f"relit_{name}.exr", f"relit_{name}.png", f"fig3_{name}.png"):
            assert (out / f).stat().st_size > 0
        assert np.isfinite(entry["frame_ms"])
    _assert_beats_the_photo(summary, photo_psnr)


def test_the_demo_check_fails_for_a_relighter_that_returns_the_photo(photo_psnr):
    # the check above, given what an identity relighter scores (the photo's own PSNR), must fail
    identity = {"targets": {k: {"psnr_vs_mitsuba_db": v} for k, v in photo_psnr.items()}}
    with pytest.raises(AssertionError):
        _assert_beats_the_photo(identity, photo_psnr)


def test_raster_matches_embree_on_the_bundled_scene():
    import trimesh

    from relightjax.geometry import prepare_geometry
    from relightjax.raster import rasterize
    from relightjax.scene import load_scene

    s = load_scene(demo_scene_path())
    m = s.mesh
    gb = rasterize(prepare_geometry(m.vertices, m.faces, m.face_part), s.camera)
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    assert "embree" in type(tm.ray).__module__
    o, d = s.camera.pixel_rays()
    d = d.reshape(-1, 3)
    idx, ray = tm.ray.intersects_id(np.broadcast_to(o, d.shape), d, multiple_hits=False)
    ref = -np.ones(len(d), int)
    ref[ray] = idx
    tri = np.asarray(gb.tri_id).reshape(-1)
    assert np.mean(tri == ref) >= 0.999
