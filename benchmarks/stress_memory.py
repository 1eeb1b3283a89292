"""Memory stress runs (issue 6): a 24 MP relight and a 1M-triangle mesh, peak resident memory.

Each case runs the whole pipeline in this process - load, rasterise, bake ``I_o``, build the
Relighter, then relight frames with a moved sun, an intensity-only change and (on the mesh) an
added point light - and reports wall times and the process's peak resident set size
(``VmHWM``), which must stay inside the machine's 24 GiB.

    python benchmarks/stress_memory.py --case 24mp [--mp 24] [--json out.json]
    python benchmarks/stress_memory.py --case mesh [--spheres 3 --subdivisions 7] [--json out.json]

``tests/test_memory.py`` runs small versions in CI and the full ones under ``-m slow``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import jax
import numpy as np

from relightjax.bake import BakeOptions
from relightjax.bench import bench_lightings, machine_info, scaled_scene, synthetic_scene, timed_prepare
from relightjax.demo import demo_scene_path
from relightjax.scene import load_scene


def peak_rss_gib() -> float:
    """This process's peak resident set size, GiB: ``VmHWM`` of ``/proc/self/status`` (the
    high-water mark of this address space). Not ``getrusage``'s ``ru_maxrss``: Linux carries the
    parent's peak across fork + exec, so a case started from a 4.5 GiB test runner reported
    4.5 GiB whatever it did."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024 / 2**30  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 2**30  # Linux: KiB


def run_case(scene, sun_samples: int, cases) -> dict:
    t0 = time.perf_counter()
    prep, prep_s = timed_prepare(scene, scene.lighting, BakeOptions(sun_samples=sun_samples))
    out = {"width": scene.camera.width, "height": scene.camera.height,
           "megapixels": scene.camera.width * scene.camera.height / 1e6,
           "triangles": int(scene.mesh.num_triangles), "prepare_s": prep_s, "sun_samples": sun_samples,
           "index": prep.relighter.surf.index is not None, "rss_after_prepare_gib": peak_rss_gib()}
    lights = bench_lightings(scene, scene.lighting)
    r = prep.relighter
    for case in cases:
        t = time.perf_counter()
        img = jax.block_until_ready(r(lights[case]))
        out[f"{case}_first_s"] = time.perf_counter() - t  # includes compilation
        t = time.perf_counter()
        img = jax.block_until_ready(r(lights[case]))
        out[f"{case}_s"] = time.perf_counter() - t
        a = np.asarray(img)
        out[f"{case}_finite"] = bool(np.isfinite(a).all())
        out[f"{case}_mean"] = float(a.mean())
    out["total_s"] = time.perf_counter() - t0
    out["peak_rss_gib"] = peak_rss_gib()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("24mp", "mesh"), required=True)
    ap.add_argument("--mp", type=float, default=24.0, help="megapixels of the 24mp case (default 24)")
    ap.add_argument("--spheres", type=int, default=3, help="icospheres of the mesh case (default 3)")
    ap.add_argument("--subdivisions", type=int, default=7, help="icosphere subdivisions (default 7: 327,680 each)")
    ap.add_argument("--mesh-mp", type=float, default=0.31, help="megapixels of the mesh case (default 0.31)")
    ap.add_argument("--sun-samples", type=int, default=4)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.case == "24mp":
        scene = scaled_scene(load_scene(demo_scene_path()), args.mp)
        res = run_case(scene, args.sun_samples, ("sun_moved", "intensity_only"))
    else:
        scene = scaled_scene(synthetic_scene(args.spheres, args.subdivisions), args.mesh_mp)
        res = run_case(scene, args.sun_samples, ("sun_moved", "intensity_only", "point_added"))
    res.update(case=args.case, machine=machine_info(), command=" ".join(["python"] + sys.argv))
    text = json.dumps(res, indent=2)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
