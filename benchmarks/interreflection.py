"""Cost of interreflection: prepare time, peak memory and frame times, off against on, same run.

    python benchmarks/interreflection.py [--mp 1.0] [--spheres 8 --subdivisions 3] [--frames 10] [--json out.json]

Two scenes: the bundled demo rescaled to ``--mp`` megapixels (19 triangles) and the synthetic
spheres-on-ground scene of ``relightjax.bench.synthetic_scene`` at the same size (``2 + 20 *
4**subdivisions * spheres`` triangles: 10,242 by default). Each (scene, mode) runs in a child
process of its own, so its peak resident set (``VmHWM``) is its own; frames are the medians of
``relightjax.bench`` (sun moved, intensity only, point added). The peer of ``on`` is ``off``
(the paper's direct path) in the same run: the report gives both and their difference.
Each child prepares as the command line does (``prepare(..., release_programs=True)``: the
prepare's compiled programs dropped between its steps); ``--keep-programs`` keeps them (the
library's default), for the difference.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def child(scene_kind: str, mode: str, mp: float, spheres: int, subdivisions: int, frames: int, patches: int,
          release: bool = True) -> dict:
    import dataclasses
    import math

    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    from stress_memory import peak_rss_gib

    from relightjax.bench import bench_scene, machine_info, scaled_scene, synthetic_scene
    from relightjax.demo import demo_scene_path
    from relightjax.scene import load_scene

    if scene_kind == "demo":
        scene = scaled_scene(load_scene(demo_scene_path()), mp)
    else:
        w = int(round(math.sqrt(mp * 1e6 * 4 / 3) / 2)) * 2
        scene = synthetic_scene(spheres, subdivisions, w, int(round(w * 3 / 4 / 2)) * 2)
    import relightjax.pipeline as pl

    if patches:
        orig = pl.transport_options_of
        pl.transport_options_of = lambda s: dataclasses.replace(orig(s), patches=patches)
    t0 = time.perf_counter()
    res = bench_scene(scene, frames=frames, interreflection=mode, release_programs=release)
    out = {k: v for k, v in res.items() if not k.startswith("_") and k != "details"}
    out["wall_s"] = time.perf_counter() - t0
    out["peak_rss_gib"] = peak_rss_gib()
    out["machine"] = machine_info()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mp", type=float, default=1.0)
    ap.add_argument("--spheres", type=int, default=8)
    ap.add_argument("--subdivisions", type=int, default=3)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--patches", type=int, default=0, help="patch count (0: the default rule)")
    ap.add_argument("--scenes", nargs="*", default=["demo", "spheres"])
    ap.add_argument("--json")
    ap.add_argument("--keep-programs", action="store_true",
                    help="keep the prepare's compiled programs (the library's default; the CLI drops them)")
    ap.add_argument("--child", nargs=2, metavar=("SCENE", "MODE"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.child[0], a.child[1], a.mp, a.spheres, a.subdivisions, a.frames, a.patches,
                               not a.keep_programs),
                         default=float))
        return 0
    report = {"mp": a.mp, "release_programs": not a.keep_programs, "scenes": {}}
    for sc in a.scenes:
        row = {}
        for mode in ("off", "on"):
            cmd = [sys.executable, __file__, "--child", sc, mode, "--mp", str(a.mp), "--spheres", str(a.spheres),
                   "--subdivisions", str(a.subdivisions), "--frames", str(a.frames), "--patches", str(a.patches)]
            cmd += ["--keep-programs"] if a.keep_programs else []
            p = subprocess.run(cmd, capture_output=True, text=True, check=True)
            row[mode] = json.loads(p.stdout.strip().splitlines()[-1])
        off, on = row["off"], row["on"]
        row["extra_ms"] = {c: on[f"frame_ms_{c}"] - off[f"frame_ms_{c}"]
                           for c in ("sun_moved", "intensity_only", "point_added")}
        row["ratio"] = {c: on[f"frame_ms_{c}"] / off[f"frame_ms_{c}"]
                        for c in ("sun_moved", "intensity_only", "point_added")}
        report["scenes"][sc] = row
        print(f"{sc}: {off['width']}x{off['height']}, {off['triangles']} triangles, load {off['machine']['load_avg']}")
        print(f"  prepare off {off['bake_s']:.1f} s, on {on['bake_s']:.1f} s; peak RSS off {off['peak_rss_gib']:.2f} "
              f"GiB, on {on['peak_rss_gib']:.2f} GiB")
        for c in ("sun_moved", "intensity_only", "point_added"):
            print(f"  {c:15s} off {off[f'frame_ms_{c}']:8.2f} ms  on {on[f'frame_ms_{c}']:8.2f} ms  "
                  f"(+{row['extra_ms'][c]:.2f} ms, {row['ratio'][c]:.2f}x)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
