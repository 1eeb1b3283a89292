"""Every preset in configs/ runs on a tiny resolution; bad configs fail with one clear sentence."""

import argparse
import glob
import json
import math
import os

import numpy as np
import pytest
import yaml

from relightjax.errors import SceneError
from relightjax.experiment import add_parser, apply_overrides, load_config, resolve_config, run_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PRESETS = sorted(glob.glob(os.path.join(ROOT, "configs", "paper_*.yaml"))) + [
    os.path.join(ROOT, "configs", n) for n in ("sun_sweep.yaml", "crude_vs_fitted_run.yaml")]
TINY = ["resolution_scale=0.25", "bake.sun_samples=4"]


def _finite_numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _finite_numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _finite_numbers(v)
    elif isinstance(x, float):
        yield x


def test_presets_exist():
    names = {os.path.basename(p) for p in PRESETS}
    assert {"paper_fig1.yaml", "paper_fig3.yaml", "paper_fig4.yaml", "paper_fig5.yaml"} <= names
    assert all(os.path.isfile(p) for p in PRESETS)


@pytest.mark.parametrize("preset", PRESETS, ids=os.path.basename)
def test_preset_runs_tiny(preset, tmp_path):
    raw = load_config(preset)
    over = TINY + (["sweep.steps=3"] if "sweep" in raw else [])
    run_dir = run_config(preset, over, str(tmp_path))
    assert os.path.dirname(os.path.dirname(run_dir)) == str(tmp_path)
    cfg_path = os.path.join(run_dir, "config.yaml")
    with open(cfg_path) as f:
        cfg = yaml.safe_load(f)
    # the resolved config is a valid config, and resolves to itself
    assert resolve_config(cfg, cfg_path) == cfg
    assert cfg["resolution_scale"] == 0.25 and cfg["bake"]["sun_samples"] == 4
    with open(os.path.join(run_dir, "metrics.json")) as f:
        metrics = json.load(f)
    assert (metrics["width"], metrics["height"]) == (160, 120)
    assert all(math.isfinite(x) for x in _finite_numbers(metrics))
    for t in cfg["targets"]:
        for ext in ("exr", "png"):
            assert os.path.getsize(os.path.join(run_dir, f"relit_{t['name']}.{ext}")) > 0
        entry = metrics["targets"][t["name"]]
        if cfg["metrics"] and t.get("gt"):
            # relighting beats leaving the photo as it is
            assert entry["psnr_vs_gt_db"] > entry["psnr_photo_vs_gt_db"]
        if "fig3" in cfg["figures"]:
            assert os.path.getsize(os.path.join(run_dir, f"fig3_{t['name']}.png")) > 0
        if cfg["specular"]:
            assert os.path.isfile(os.path.join(run_dir, f"specular_{t['name']}.exr"))
    if "sweep" in cfg:
        from PIL import Image

        assert len(glob.glob(os.path.join(run_dir, "sweep", "frame_*.png"))) == 3
        with Image.open(os.path.join(run_dir, "sweep.gif")) as gif:
            assert gif.n_frames == 3 and gif.size == (160, 120)
        assert metrics["sweep"]["azimuth_deg"] == [0.0, 120.0, 240.0]
    if cfg["specular"]:
        assert max(e["specular_max"] for e in metrics["targets"].values()) > 0


def _write(tmp_path, text, name="cfg.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


BASE = "scene: bundled:demo\ntargets: [bundle:sun_moved]\n"


@pytest.mark.parametrize("text, key", [
    (BASE + "tragets: []\n", "tragets"),
    (BASE + "bake: {sun_sample: 4}\n", "bake.sun_sample"),
    (BASE + "specular: {speaker: {colour: [1, 1, 1], shininess: 4}}\n", "specular.speaker.colour"),
    (BASE + "specular: {speaker: {color: [1, 1, 1], shininess: 4, roughness: 0.2}}\n", "specular.speaker"),
    (BASE + "original: guess\n", "original"),
    (BASE + "resolution_scale: 2\n", "resolution_scale"),
    ("scene: bundled:demo\ntargets: [{name: a, ambient: [1, 1], lights: []}]\n", "targets[0].ambient"),
    ("scene: bundled:demo\ntargets: [{name: a, lights: [{type: sun, direction: [0, 0, 1], irradiance: [1, 1, 1], "
     "diameter: 1}]}]\n", "targets[0].lights[0].diameter"),
    ("scene: bundled:demo\ntargets: [bundle:nope]\n", "targets[0]"),
    ("scene: bundled:demo\nsweep: {type: sun_azimuth, steps: 3, elevation_deg: 30, irradiance: [1, 1, 1], "
     "stepz: 2}\n", "sweep.stepz"),
    ("scene: bundled:demo\n", "targets"),
])
def test_bad_config_names_file_and_key(tmp_path, text, key):
    path = _write(tmp_path, text)
    with pytest.raises(SceneError) as e:
        run_config(path, (), str(tmp_path / "out"))
    assert e.value.path == path and e.value.key == key
    assert path in str(e.value) and f"'{key}'" in str(e.value)
    assert not (tmp_path / "out").exists()  # nothing written for a bad config


def test_unknown_specular_part_is_an_error_before_any_output(tmp_path):
    path = _write(tmp_path, BASE + "specular: {speakr: {color: [0.5, 0.5, 0.5], shininess: 20}}\n")
    with pytest.raises(SceneError, match="speaker") as e:
        run_config(path, (), str(tmp_path / "out"))
    assert e.value.key == "specular.speakr"
    assert not (tmp_path / "out").exists()


def test_set_overrides_are_yaml_values_and_checked(tmp_path):
    raw = yaml.safe_load(BASE)
    out = apply_overrides(raw, ["bake.sun_samples=8", "targets.0=bundle:sunset", "figures=[fig3]", "metrics=no"])
    assert out["bake"] == {"sun_samples": 8} and out["targets"] == ["bundle:sunset"]
    assert out["figures"] == ["fig3"] and out["metrics"] is False
    assert raw == yaml.safe_load(BASE)  # not modified in place
    path = _write(tmp_path, BASE)
    with pytest.raises(SceneError, match="bake.sun_samples"):
        run_config(path, ["bake.sun_samples=0"], str(tmp_path / "out"))
    with pytest.raises(SceneError, match="KEY=VALUE"):
        apply_overrides(raw, ["bake.sun_samples"])
    with pytest.raises(SceneError, match="not an index"):
        apply_overrides(raw, ["targets.5=x"])


def test_paths_are_relative_to_the_config(tmp_path):
    (tmp_path / "light.yaml").write_text("ambient: [0.1, 0.1, 0.1]\nlights: []\n")
    demo = os.path.join(ROOT, "relightjax", "data", "demo", "scene.yaml")
    sub = tmp_path / "sub"
    sub.mkdir()
    path = _write(sub, f"scene: {os.path.relpath(demo, sub)}\ntargets: [../light.yaml]\n")
    cfg = resolve_config(load_config(path), path)
    assert cfg["scene"] == demo and cfg["name"] == "cfg"
    assert cfg["targets"] == [{"name": "light", "ambient": [0.1, 0.1, 0.1], "lights": []}]
    np.testing.assert_equal(cfg["bake"], {"sun_samples": 64, "sky_samples": 0, "seed": 0})


def test_cli_parser():
    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers(dest="command"))
    a = ap.parse_args(["run", "c.yaml", "-o", "d", "--set", "a=1", "--set", "b.c=[1, 2]"])
    assert (a.config, a.output, a.set) == ("c.yaml", "d", ["a=1", "b.c=[1, 2]"])
