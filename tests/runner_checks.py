"""What ``relightjax run CONFIG --small`` must write for each experiment kind, shared by the
tests/test_runner*.py files (one per group of configs, so pytest-xdist's ``--dist loadfile``
can spread them over its workers; tests/test_runner.py checks every config is in a group).

Each small run writes what it promises: the resolved config (which resolves to itself), the
images, figures, videos, JSON and Markdown of its kind, with numbers that say the physics held
(relighting beats the unrelit photo against the ground truth; estimates near the true light).
"""

from __future__ import annotations

import glob
import json
import math
import os

import pytest
import yaml

from relightjax.cli import main
from relightjax.experiment import load_config, resolve_config

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = sorted(glob.glob(os.path.join(ROOT, "configs", "*.yaml")))
MITSUBA_KINDS = ("accuracy", "interreflection", "runtime_vs_error", "crude_vs_fitted")
# runtime_vs_error at the accuracy kinds' small render settings, a baseline and two knobs
RVE_RENDER = ("render={resolution: [40, 30], spp: 4, white_spp: 4, aux_spp: 4, max_depth: -1, seed: 0, "
              "noise_seed: 1, variant: scalar_rgb, direct_world: false}")
RVE_GRID = ("grid={bake_sun_samples: [1], per_vertex: [], vertex_tol: 0.05, vertex_sun_samples: null, "
            "resolution: [0.5], ratio_upsampled: [], frame_soft_sun: [], bake_sky_samples: []}")
# the test files' groups of configs (file names in configs/)
GROUPS = {
    "test_runner_reference": ("accuracy.yaml", "interreflection.yaml", "runtime_vs_error.yaml"),
    "test_runner_cvf": ("crude_vs_fitted.yaml", "crude_vs_fitted_run.yaml"),
    "test_runner_figs": ("paper_fig1.yaml", "paper_fig3.yaml"),
    "test_runner_relight": ("paper_fig4.yaml", "paper_fig5.yaml", "sun_sweep.yaml"),
}


def configs(group: str) -> list[str]:
    return [os.path.join(ROOT, "configs", n) for n in GROUPS[group]]


def kind_of(path) -> str:
    return load_config(path).get("kind") or "relight"


def _finite(x):
    if isinstance(x, dict):
        return all(_finite(v) for v in x.values())
    if isinstance(x, list):
        return all(_finite(v) for v in x)
    return not isinstance(x, float) or math.isfinite(x)


def _size(path) -> int:
    assert os.path.isfile(path), path
    return os.path.getsize(path)


def _check_relight(run, cfg, metrics):
    H, W = metrics["height"], metrics["width"]
    for t in cfg["targets"]:
        n = t["name"]
        for ext in ("exr", "png"):
            assert _size(os.path.join(run, f"relit_{n}.{ext}")) > 0
        e = metrics["targets"][n]
        assert 0 <= e["ratio_min"] <= e["ratio_max"]
        if "fig3" in cfg["figures"]:
            assert _size(os.path.join(run, f"fig3_{n}.png")) > 5_000
            for k in ("irradiance_o", "irradiance_r", "ratio"):
                assert _size(os.path.join(run, f"{k}_{n}.exr")) > 0
        if cfg["specular"]:
            assert _size(os.path.join(run, f"specular_{n}.exr")) > 0
            assert _size(os.path.join(run, f"diffuse_{n}.png")) > 0
        if cfg["metrics"] and t.get("gt"):
            # the bundle's Mitsuba ground truth: relighting beats leaving the photo as it is
            assert e["psnr_vs_gt_db"] > e["psnr_photo_vs_gt_db"], (n, e)
    if "sweep" in cfg:
        frames = sorted(glob.glob(os.path.join(run, "sweep", "frame_*.png")))
        assert len(frames) == cfg["sweep"]["steps"] == metrics["sweep"]["frames"]
        from PIL import Image

        with Image.open(os.path.join(run, "sweep.gif")) as gif:
            assert gif.n_frames == cfg["sweep"]["steps"] and gif.size == (W, H)
    from relightjax.io import read_image

    img = read_image(os.path.join(run, f"relit_{cfg['targets'][0]['name']}.exr")) if cfg["targets"] else None
    assert img is None or img.shape == (H, W, 3)


def _check_accuracy(run, cfg):
    rep = json.loads(open(os.path.join(run, "accuracy.json")).read())
    assert _finite(rep)
    sc = rep["scenes"]["courtyard"]
    assert set(sc["targets"]) == {"sun_moved", "sun_low", "overcast"}
    for t, m in sc["targets"].items():
        # relit beats the unrelit photo against Mitsuba's render of the target (measured at this
        # size: ours 22.10 / 25.74 / 23.39 dB, oracle 22.59 / 26.71 / 23.52 dB, photo 12.99 / 14.63 /
        # 18.69 dB for sun_moved / sun_low / overcast)
        assert m["ours"]["psnr"] > m["photo"]["psnr"] + 2.0, (t, m["ours"], m["photo"])
        assert m["oracle"]["psnr"] > m["photo"]["psnr"] + 2.0, (t, m["oracle"], m["photo"])
    assert _size(os.path.join(run, "accuracy_errors.png")) > 10_000
    md = open(os.path.join(run, "accuracy.md")).read()
    assert md.count("| courtyard | ") >= 3 * 3  # main table, error budget, orientation bias


def _check_interreflection(run, cfg):
    rep = json.loads(open(os.path.join(run, "interreflection.json")).read())
    sc = rep["scenes"]["courtyard"]
    assert set(sc["modes"]) == {"off", "on", "auto"}
    for t, r in sc["targets"].items():
        for mode in ("off", "on", "auto"):
            assert math.isfinite(r[mode]["psnr"]) and r[mode]["psnr"] > r["photo"]["psnr"], (t, mode, r)
        assert r["frame_ms"]["off"] > 0 and r["frame_ms"]["on"] > 0
    md = open(os.path.join(run, "interreflection.md")).read()
    assert md.count("| courtyard | ") >= len(sc["targets"]) + 1  # a row per target, the cost row


def _check_runtime(run, cfg):
    rep = json.loads(open(os.path.join(run, "runtime_vs_error.json")).read())
    labels = {p["label"] for p in rep["points"]}
    assert {"baseline", "bake 1 sun samples", "image at x0.5"} <= labels, labels
    for p in rep["points"]:
        assert p["frame_ms"] > 0 and p["bake_s"] > 0 and abs(p["psnr"] + 20 * math.log10(p["rmse"])) < 1e-6
    assert rep["pareto"]["courtyard"]["frame"]
    assert _size(os.path.join(run, "runtime_vs_error.png")) > 10_000
    md = open(os.path.join(run, "runtime_vs_error.md")).read()
    assert "](runtime_vs_error.png)" in md and "--small" in md


def _check_cvf(run, cfg):
    rows = json.loads(open(os.path.join(run, "results.json")).read())
    assert [(os.path.basename(r["bundle"].rstrip("/")), r["condition"]) for r in rows] == [("demo", "clean")]
    crude = rows[0]["methods"]["crude"]
    assert "error" not in crude, crude
    # the paper's crude procedure on the bundled card: measured 1.60 degrees off (docs/crude_vs_fitted.md)
    assert crude["sun_error_deg"] < 4.0
    assert set(crude["psnr"]) == set(rows[0]["psnr_true"]) and len(crude["psnr"]) == 3
    md = open(os.path.join(run, "crude_vs_fitted.md")).read()
    assert "| demo | clean | crude |" in md and "--small" in md


def run_small(config, tmp_path, bundles, capsys):
    """``relightjax run CONFIG --small`` into ``tmp_path`` and the checks of its kind."""
    kind = kind_of(config)
    if kind in MITSUBA_KINDS:
        pytest.importorskip("mitsuba")
    sets = []
    if kind in ("accuracy", "interreflection"):
        sets = [f"out_dir={bundles}"]
    elif kind == "runtime_vs_error":
        sets = [RVE_RENDER, RVE_GRID, "frames=2", f"reuse_dirs=[{bundles}]"]
    argv = ["run", config, "--small", "-o", str(tmp_path)] + [x for s in sets for x in ("--set", s)]
    assert main(argv) == 0, capsys.readouterr().err
    runs = glob.glob(os.path.join(tmp_path, "*", "*"))
    assert len(runs) == 1, runs
    run = runs[0]
    cfg_path = os.path.join(run, "config.yaml")
    cfg = yaml.safe_load(open(cfg_path))
    assert cfg["kind"] == kind and "small" not in cfg
    assert resolve_config(cfg, cfg_path) == cfg  # the resolved config reruns the same experiment
    if kind == "relight":
        metrics = json.loads(open(os.path.join(run, "metrics.json")).read())
        assert _finite(metrics)
        _check_relight(run, cfg, metrics)
    else:
        assert cfg.get("markdown") is None and cfg.get("json") is None  # small runs leave docs/ alone
        {"accuracy": _check_accuracy, "interreflection": _check_interreflection, "runtime_vs_error": _check_runtime,
         "crude_vs_fitted": _check_cvf}[kind](run, cfg)


