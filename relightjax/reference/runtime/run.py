"""The run-time-against-error experiment over every scene of a config: :func:`run` returns the report."""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path

import numpy as np

from .grid import evaluate_scene, find_bundle
from .report import add_fronts
from .settings import scene_settings

ROOT = Path(__file__).resolve().parents[3]  # the checkout (for its git state and relative bundle paths)


def library_state() -> dict:
    """The checkout's commit and the files of ``relightjax/`` that differ from it (timings depend
    on the library's state; other work lands while this runs)."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10,
                                  check=False).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    st = git("status", "--short", "--", "relightjax")  # "XY path": the path from column 3
    return {"commit": git("rev-parse", "--short", "HEAD").strip(), "subject": git("log", "-1", "--format=%s").strip(),
            "modified": [line[3:] for line in st.splitlines() if len(line) > 3]}


def run(cfg: dict, log=print) -> dict:
    from ...bench import machine_info

    t_all = time.perf_counter()
    report = {"config": copy.deepcopy({k: v for k, v in cfg.items() if k != "small"}), "scenes": {},
              "points": [], "started": time.strftime("%Y-%m-%d %H:%M"), "load_start": list(os.getloadavg())}
    for name in cfg["scenes"]:
        s = scene_settings(cfg, name)
        b = find_bundle(name, s, cfg, log=log)
        t0 = time.perf_counter()
        pts = evaluate_scene(name, b["dir"], s, cfg, log=log)
        report["scenes"][name] = {"bundle": os.path.relpath(b["dir"], ROOT) if os.path.isabs(b["dir"]) else b["dir"],
                                  "bundle_reused": b["reused"], "render_s": b["render_s"], "variant": b["variant"],
                                  "evaluate_s": time.perf_counter() - t0, "frames": s["frames"],
                                  "base": s["base"], "grid": s["grid"],
                                  "bake_repeat_max_s": s["bake_repeat_max_s"],
                                  "noise_floor_psnr": pts[0]["noise_floor_psnr"] if pts else None,
                                  "triangles": pts[0]["triangles"] if pts else None}
        report["points"].extend(pts)
    add_fronts(report)
    report["notes"] = [f"{n}: no sun, so no {' / '.join(f'`{f}`' for f in pts[0]['skipped_families'])} points."
                       for n in report["scenes"]
                       for pts in [[p for p in report["points"] if p["scene"] == n]]
                       if pts and pts[0]["skipped_families"]]
    odd = [p for p in report["points"] if p["shadow_samples"] % 2 and p["frame_timing_shared_with"] is None]
    if odd:
        report["notes"].append(
            "Odd shadow-ray sample counts (see 'Odd pixel counts' above: the shadow test is several times "
            "slower on an odd count): "
            + "; ".join(f"{p['scene']} {p['label']} ({p['shadow_samples']:,} samples, {p['frame_ms']:.0f} ms)"
                        for p in odd) + ".")
    report["notes"].append("A soft sun in the frame averages the hard shadow test over K stratified "
                           "directions of the sun's disc with a `lax.scan` (this script's `soft_frame`); the "
                           "bake's `soft_sun_term` does the same with `lax.map`, about twice as slow per "
                           "sample here.")
    loads = [p["load_avg_1m"] for p in report["points"]]
    end = os.getloadavg()
    report["load_avg"] = {"min": float(min(loads + [end[0]])), "max": float(max(loads + [end[0]])),
                          "median": float(np.median(loads + [end[0]])), "end": [round(x, 2) for x in end]}
    report["machine"] = machine_info()
    report["library"] = library_state()
    fr = sorted({v["frames"] for v in report["scenes"].values()})
    report["frames_note"] = " or ".join(map(str, fr))
    report["total_s"] = time.perf_counter() - t_all
    return report
