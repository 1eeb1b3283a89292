"""The main job on the bundled (Mitsuba-rendered) scene, and the rasteriser on that real scene."""

import json
import os

import numpy as np
import pytest

from relightjax.demo import demo_scene_path

pytestmark = pytest.mark.skipif(not os.path.exists(demo_scene_path()), reason="bundled demo scene missing")


def test_demo_writes_images_figures_and_summary(tmp_path):
    from relightjax.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--sun-samples", "4", "--sky-samples", "16", "--frames", "2"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["targets"]) >= {"sun_moved", "point_light"}
    for name, entry in summary["targets"].items():
        for f in (f"relit_{name}.exr", f"relit_{name}.png", f"fig3_{name}.png"):
            assert (out / f).stat().st_size > 0
        assert np.isfinite(entry["frame_ms"])
        # relighting must beat leaving the photo as it is, by a margin, against Mitsuba's render
        if "psnr_vs_mitsuba_db" in entry:
            assert entry["psnr_vs_mitsuba_db"] > 20.0, (name, entry)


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
