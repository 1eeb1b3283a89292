"""Time the card light fit (``relightjax fit``) and compare its answers with another checkout's.

    python benchmarks/light_fit.py [--scene SCENE.yaml ...] [--baseline DIR] [--json OUT.json]

For each scene (default: the bundled demo; add e.g. a 1280x960 render of it, ~10k card
pixels: ``python experiments/make_demo_scene.py --out /tmp/card2x --width 1280 --height 960
--spp 64``) and each code base (this checkout; ``--baseline DIR``: a folder holding another
version's ``relightjax/`` package, e.g. ``git archive <commit> relightjax | tar -x -C DIR``),
the same run measures

- ``cli_s``: the wall time of a fresh ``python -m relightjax.cli fit SCENE -o L.yaml`` process
  (imports, rasterisation, the card gather, the crude estimate, compile and the fit: what a user
  waits for) with an empty compilation cache (:mod:`relightjax.compile_cache`, a temporary
  folder), ``cli_cached_s`` a second such process that finds the first one's programs there;
- ``first_s`` / ``second_s``: ``estimate_lighting`` called twice in one process (the second finds
  the jit caches warm), ``compile_s`` their difference (compilation and other one-off costs);
- the answers (sun direction, ambient, sun RGB) and, against the baseline, the angle between the
  two sun directions (target: <= 0.05 deg) and the largest relative RGB difference.

Each measurement runs in a child process with ``PYTHONPATH`` pointing at its code base; prints
JSON (and writes it with ``--json``) with the 1-minute load average beside every timing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def child(scene_path: str) -> dict:
    """Run in a child: ``estimate_lighting`` twice on one scene, timed."""
    import numpy as np

    from relightjax.pipeline import estimate_lighting
    from relightjax.scene import load_scene

    scene = load_scene(scene_path)
    out = {}
    for k in ("first_s", "second_s"):
        t0 = time.perf_counter()
        lt, info = estimate_lighting(scene, "fit")
        out[k] = time.perf_counter() - t0
    d = lt.to_dict()
    out.update(compile_s=out["first_s"] - out["second_s"], ambient=d["ambient"],
               sun=list(np.asarray(d["lights"][0]["direction"], float)), irradiance=d["lights"][0]["irradiance"],
               card_pixels=info.get("card_pixels"), steps=info.get("steps"), starts=info.get("starts"),
               load_average_1min=os.getloadavg()[0])
    return out


def _env(code: str) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = code + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def measure(scene_path: str, code: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "L.yaml")
        env = _env(code)
        # a compilation cache of its own, empty for the first process (code bases without
        # relightjax.compile_cache ignore it)
        env["RELIGHTJAX_COMPILE_CACHE"] = os.path.join(tmp, "jax-cache")
        times = {}
        for key, load_key in (("cli_s", "cli_load_average_1min"), ("cli_cached_s", "cli_cached_load_average_1min")):
            times[load_key] = os.getloadavg()[0]
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "relightjax.cli", "fit", scene_path, "-o", out],
                               env=env, capture_output=True, text=True, cwd=tmp)
            times[key] = time.perf_counter() - t0
            if p.returncode != 0:
                raise RuntimeError(f"relightjax fit failed ({code}): {p.stderr[-2000:]}")
    p = subprocess.run([sys.executable, __file__, "--child", scene_path], env=_env(code), capture_output=True,
                       text=True)
    if p.returncode != 0:
        raise RuntimeError(f"child failed ({code}): {p.stderr[-2000:]}")
    res = json.loads(p.stdout.strip().splitlines()[-1])
    res.update(times)
    return res


def compare(a: dict, b: dict) -> dict:
    import numpy as np

    sa, sb = np.asarray(a["sun"], float), np.asarray(b["sun"], float)
    ang = float(np.degrees(np.arccos(np.clip(sa @ sb / np.linalg.norm(sa) / np.linalg.norm(sb), -1, 1))))
    rel = lambda x, y: float(np.max(np.abs(np.asarray(x) - np.asarray(y)) / np.abs(np.asarray(y))))
    return {"sun_angle_deg": ang, "ambient_max_rel": rel(a["ambient"], b["ambient"]),
            "irradiance_max_rel": rel(a["irradiance"], b["irradiance"]),
            "cli_speedup": b["cli_s"] / a["cli_s"], "second_speedup": b["second_s"] / a["second_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", action="append", default=None, help="scene.yaml (repeatable; default: the demo)")
    ap.add_argument("--baseline", default=None, help="a folder with another version's relightjax/ package")
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.child)))
        return 0
    from relightjax.demo import demo_scene_path

    scenes = args.scene or [demo_scene_path()]
    rows = []
    for sc in scenes:
        row = {"scene": sc, "ours": measure(sc, ROOT)}
        if args.baseline:
            row["baseline"] = measure(sc, os.path.abspath(args.baseline))
            row["compare"] = compare(row["ours"], row["baseline"])
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "cpus": os.cpu_count()}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
