"""The run-time-against-error experiment (``relightjax run configs/runtime_vs_error.yaml --small``,
the runner's ``runtime_vs_error`` kind over :mod:`relightjax.reference.runtime`): 80x60 Mitsuba
``scalar_rgb`` renders of the courtyard (rendered into the run folder), one or two points per family. Checks the JSON (a point for every family, finite numbers), the Pareto
fronts (no front point is dominated, every other point is), the figure and the Markdown section
written between its markers without touching the rest of the file. About 45 s on 2 shared cores.
"""

from __future__ import annotations

import glob
import json
import math
import os

import pytest

pytest.importorskip("mitsuba")
pytest.importorskip("OpenImageIO")
pytest.importorskip("matplotlib")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, "configs", "runtime_vs_error.yaml")


from relightjax.experiment import run_config  # noqa: E402
from relightjax.reference import runtime as rve  # noqa: E402

PRE = "# Performance\n\nhand-written text that must survive\n"
POST = "\ntext after the section, also kept\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("rve")
    # a document with the markers and text on both sides: only the inside may change
    (out / "performance.md").write_text(PRE + "\n" + rve.BEGIN + "\nold section\n" + rve.END + POST)
    run = run_config(CONFIG, [f"markdown={out / 'performance.md'}"], str(out / "runs"), small=True)
    for name in ("runtime_vs_error.json", "runtime_vs_error.png", "runtime_vs_error.md"):
        os.replace(os.path.join(run, name), out / name)
    assert glob.glob(os.path.join(run, "bundles", "courtyard", "gt", "*.exr"))  # out_dir null: bundles in the run
    return out


@pytest.fixture(scope="module")
def report(run_dir):
    return json.loads((run_dir / "runtime_vs_error.json").read_text())


def _dominates(q, p, x):
    return q[x] <= p[x] and q["rmse"] <= p["rmse"] and (q[x] < p[x] or q["rmse"] < p["rmse"])


def test_every_family_has_points(report):
    cfg = rve.load_config(CONFIG, small=True)
    for name in cfg["scenes"]:
        pts = [p for p in report["points"] if p["scene"] == name]
        fams = {f for p in pts for f in p["families"]}
        expected = {"baseline"} | {f for f in rve.FAMILIES if rve.scene_settings(cfg, name)["grid"][f]}
        assert expected <= fams, (name, sorted(fams))
        # every configured knob value is there (a value equal to the baseline's is the baseline)
        g = rve.scene_settings(cfg, name)["grid"]
        for fam in rve.FAMILIES:
            knobs = [p["knobs"][fam] for p in pts if fam in p["families"]]
            want = [list(map(int, v)) for v in g[fam]] if fam == "per_vertex" else list(g[fam])
            assert sorted(map(str, knobs)) == sorted(map(str, want)), (fam, knobs, want)
        keys = [p["key"] for p in pts]
        assert len(keys) == len(set(keys))


def test_points_are_measured(report):
    for p in report["points"]:
        for k in ("bake_s", "bake_cold_s", "frame_ms", "frame_ms_min", "rmse", "psnr", "rmse_linear"):
            assert math.isfinite(p[k]) and p[k] > 0, (p["key"], k, p[k])
        assert abs(p["psnr"] + 20 * math.log10(p["rmse"])) < 1e-6
        assert p["frame_ms_min"] <= p["frame_ms"] + 1e-9
        assert set(p["by_target"]) == {"sun_moved", "sun_low", "overcast"}
        assert p["valid_pixels"] > 0.5 * 80 * 60
        if p["frame_timing_shared_with"] is None:
            assert all(v["n"] == report["scenes"][p["scene"]]["frames"] for v in p["frame_by_target"].values())
    by = {p["label"]: p for p in report["points"]}
    low, up = by["image at x0.5"], by["ratio at x0.5, upsampled"]
    assert (low["width"], low["height"], low["shadow_samples"]) == (40, 30, 1200)
    assert (up["width"], up["height"], up["shadow_samples"]) == (80, 60, 1200)
    # every point is ranked against the full-resolution ground truth on the same pixels; the
    # lower-resolution image also at its own size
    assert len({p["valid_pixels"] for p in report["points"] if p["width"] == 80}) == 1
    assert low["valid_pixels"] == by["baseline"]["valid_pixels"] and math.isfinite(low["psnr_native"])
    assert 0.2 * 1200 < low["valid_pixels_native"] <= 1200
    assert low["noise_floor_psnr_native"] > by["baseline"]["noise_floor_psnr"]
    # relighting beats the unrelit photo (PSNR ~13-19 dB at this size), and the knobs do something
    assert by["baseline"]["psnr"] > 22.0
    assert by["per vertex, levels 2-3"]["vertices"] > 0
    # a soft frame casts K times the shadow rays of a hard one
    assert by["soft sun in the frame, 4 samples"]["frame_ms_min"] > by["baseline"]["frame_ms_min"]


@pytest.mark.parametrize("axis,x", [("frame", "frame_ms"), ("bake", "bake_s")])
def test_pareto_front_is_non_dominated(report, axis, x):
    for name, fronts in report["pareto"].items():
        pts = [p for p in report["points"] if p["scene"] == name]
        front = [p for p in pts if p["key"] in fronts[axis]]
        assert front
        for p in front:
            assert not any(_dominates(q, p, x) for q in pts if q is not p), (name, axis, p["key"])
        for p in pts:
            if p["key"] not in fronts[axis]:
                assert any(_dominates(q, p, x) for q in pts), (name, axis, p["key"], "off the front, undominated")
        assert all(p[f"pareto_{axis}"] == (p["key"] in fronts[axis]) for p in pts)


def test_pareto_front_function():
    pts = [{"t": 1.0, "rmse": 0.5}, {"t": 2.0, "rmse": 0.4}, {"t": 2.0, "rmse": 0.45}, {"t": 3.0, "rmse": 0.4},
           {"t": 0.5, "rmse": 0.9}, {"t": 1.0, "rmse": 0.5}]
    # duplicates are both kept (neither dominates the other); (2, .45) and (3, .4) are dominated
    assert rve.pareto_front(pts, "t") == [4, 0, 5, 1]


@pytest.mark.parametrize("k", [2, 4])
def test_in_frame_upsampling_is_bilinear(k):
    """The ratio's upsampling inside the frame equals the evaluation's (cv2 bilinear, half-pixel
    centres), on the pixel grid of ``scaled_scene``."""
    import numpy as np

    x = np.random.default_rng(k).random((12, 10, 3)).astype(np.float32)
    y = np.asarray(rve.up_axis(rve.up_axis(x, k, 0), k, 1))
    assert y.shape == (12 * k, 10 * k, 3)
    np.testing.assert_allclose(y, rve.upsample(x, (12 * k, 10 * k)), atol=1e-6)


def test_figure_and_markdown_section(run_dir, report):
    assert os.path.getsize(run_dir / "runtime_vs_error.png") > 10_000
    text = (run_dir / "performance.md").read_text()
    assert text.startswith(PRE) and text.endswith(rve.END + POST)
    inside = text.split(rve.BEGIN, 1)[1].split(rve.END, 1)[0]
    assert "old section" not in inside
    assert "relightjax run" in inside and "runtime_vs_error.yaml" in inside
    # the run folder's own copy of the section, with the figure beside it
    own = (run_dir / "runtime_vs_error.md").read_text()
    assert "](runtime_vs_error.png)" in own and "Pareto front: error vs per-frame time" in own
    assert "Load average" in inside and "Pareto front: error vs per-frame time" in inside
    assert inside.count("| courtyard |") == len(report["points"]) + sum(len(v) for f in report["pareto"].values()
                                                                       for v in f.values())
    # regenerating from the JSON replaces the section, and a file without markers gets them appended
    rve.write_section(run_dir / "performance.md", "new body")
    assert (run_dir / "performance.md").read_text() == PRE + "\n" + rve.BEGIN + "\nnew body\n" + rve.END + POST
    bare = run_dir / "bare.md"
    bare.write_text("# Title\n\ntext\n")
    rve.write_section(bare, "body")
    assert bare.read_text() == "# Title\n\ntext\n\n" + rve.BEGIN + "\nbody\n" + rve.END + "\n"
