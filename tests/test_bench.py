"""``relightjax bench``: the contract keys of the report, and bad input as SceneError."""

import argparse
import json
import math

import numpy as np
import pytest

from relightjax.bench import CONTRACT_KEYS, add_parser, run_bench, scaled_scene, sun_moved
from relightjax.demo import demo_scene_path
from relightjax.errors import SceneError
from relightjax.lights import Lighting
from relightjax.scene import load_scene


def test_run_bench_demo_contract(tmp_path):
    out = tmp_path / "bench.json"
    # a twentieth of a megapixel: the contract is the keys and their types, not the size (full size
    # cost 72 s of a 2-core CI, mostly the bake)
    res = run_bench(demo_scene_path(), frames=2, json_path=out, scale_mp=0.05)
    for key in CONTRACT_KEYS:
        assert key in res, key
        v = res[key]
        if key in ("jax_version", "device"):
            assert isinstance(v, str) and v
        else:
            assert isinstance(v, (int, float)) and math.isfinite(v) and v > 0, (key, v)
    assert res["pixels"] == res["width"] * res["height"]
    assert res["triangles"] == load_scene(demo_scene_path()).mesh.num_triangles
    assert abs(res["sun_moved_deg"] - 20.0) < 1e-3
    data = json.loads(out.read_text())
    assert {k: data[k] for k in CONTRACT_KEYS} == {k: res[k] for k in CONTRACT_KEYS}


def test_bench_cli_registers_and_rejects_bad_input(tmp_path):
    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(["bench", demo_scene_path(), "--frames", "0"])
    with pytest.raises(SceneError, match="--frames"):
        args.func(args)
    args = ap.parse_args(["bench", demo_scene_path(), "--json", str(tmp_path / "nope" / "b.json")])
    with pytest.raises(SceneError, match="--json"):
        args.func(args)
    with pytest.raises(SceneError):
        run_bench(tmp_path / "missing.yaml", frames=1)


def test_sun_moved_and_scaled_scene():
    lit = Lighting.create(suns=[((1.0, 0.0, 1.0), (1.0, 1.0, 1.0))])
    moved, deg = sun_moved(lit, (0.0, 0.0, 1.0))
    assert abs(deg - 20.0) < 1e-6
    assert abs(float(moved.sun_direction[0, 2]) - math.sqrt(0.5)) < 1e-6  # elevation kept
    scene = load_scene(demo_scene_path())
    s = scaled_scene(scene, 0.1)
    assert abs(s.camera.width * s.camera.height - 1e5) < 0.02e5
    assert s.photo.shape == (s.camera.height, s.camera.width, 3)
    # the principal point maps pixel centres exactly: (c + 0.5) * s - 0.5
    sx = s.camera.width / scene.camera.width
    assert np.isclose(s.camera.K[0, 2], (scene.camera.K[0, 2] + 0.5) * sx - 0.5)
