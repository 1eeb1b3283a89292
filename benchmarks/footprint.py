"""Per-frame cost of the frame footprint mode (issue 12) against today's centre-sample frame.

For each scene: one bake (``relightjax.bench.bench_scene``'s prepare, 1 sun sample), then the
same Relighter with and without :class:`~relightjax.footprint.FrameFootprint`, timed in the
same run (the baseline before and after), on a moved hard sun, a moved soft sun (0.53 deg), an
added point light and the same light as a spherical lamp (radius :data:`LAMP_RADIUS` of the
mesh's bounding radius). Reports the median frame times, their ratio (target <= 1.3; also the
ratio of the fastest frames, steadier on a loaded machine) and the share of pixels refined
(pixel x light refinements over the valid pixels) and left at the budget.

    python benchmarks/footprint.py [--mp 0.3] [--big [5x5@1.0]] [--frames 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from relightjax.bake import BakeOptions
from relightjax.bench import (bench_lightings, machine_info, scaled_scene, synthetic_scene, timed_prepare,
                              write_json)
from relightjax.demo import demo_scene_path
from relightjax.footprint import FrameFootprint, PixelRays
from relightjax.geometry import bounding_sphere
from relightjax.scene import load_scene
from relightjax.timing import time_calls


def log(s):
    print(s, file=sys.stderr, flush=True)


LAMP_RADIUS = 0.02  # the added lamp's radius, a share of the mesh's bounding radius


def cases(scene, base):
    lights = bench_lightings(scene, base)
    hard = lights["sun_moved"]
    soft = eqx.tree_at(lambda l: l.sun_angular_diameter_deg, hard, jnp.full_like(hard.sun_angular_diameter_deg, 0.53))
    point = lights["point_added"]
    # the same added light as a spherical lamp (its penumbra widens the refined mask)
    r = LAMP_RADIUS * bounding_sphere(scene.mesh.vertices)[1]
    radii = np.zeros(point.num_points, np.float32)
    radii[-1] = r
    lamp = dataclasses.replace(point, point_radius=jnp.asarray(radii))
    return {"sun_moved_hard": hard, "sun_moved_soft": soft, "point_added": point, "lamp_added": lamp}


def measure(scene, label, frames, fp: FrameFootprint) -> dict:
    base = scene.lighting
    prep, bake_s = timed_prepare(scene, base, BakeOptions(sun_samples=1, footprint=1), "off")
    r0 = prep.relighter
    r1 = dataclasses.replace(r0, rays=PixelRays.of_camera(scene.camera, prep.geometry), footprint=fp)
    valid = int(np.asarray(prep.gbuffer.valid).sum())
    row = {"scene": label, "pixels": int(r0.num_samples), "valid_pixels": valid,
           "triangles": int(scene.mesh.num_triangles), "indexed": r0.samples.index is not None,
           "footprint": dataclasses.asdict(fp), "bake_s": bake_s}
    for name, lit in cases(scene, base).items():
        _, aux = r1(lit, return_aux=True)
        t0 = time_calls(lambda: r0(lit), frames)
        t1 = time_calls(lambda: r1(lit), frames)
        t0b = time_calls(lambda: r0(lit), frames, warmup=0)  # the baseline again: drift under load
        base_ms = min(t0["median_ms"], t0b["median_ms"])
        base_min = min(t0["min_ms"], t0b["min_ms"])
        row[name] = {"centre_ms": base_ms, "footprint_ms": t1["median_ms"], "ratio": t1["median_ms"] / base_ms,
                     "ratio_of_min": t1["min_ms"] / base_min,
                     "refined_share": int(aux["footprint_pixels"]) / max(valid, 1),
                     "overflow_share": int(aux["footprint_overflow"]) / max(valid, 1)}
        log(f"{label} {name}: {row[name]}")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mp", type=float, default=0.3, help="demo scene rescaled to this many megapixels (0: as is)")
    ap.add_argument("--big", nargs="?", const="5x5@1.0", default=None,
                    help="also ground + icospheres SPHERESxSUBDIV@MP (default 5x5@1.0: 102k triangles at 1 MP)")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--budget", type=int, default=16)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    fp = FrameFootprint(samples=a.samples, budget=a.budget)
    demo = load_scene(demo_scene_path())
    rows = [measure(scaled_scene(demo, a.mp) if a.mp > 0 else demo, f"demo@{a.mp}MP", a.frames, fp)]
    if a.big:
        cfg, mp = a.big.split("@")
        n, sub = (int(x) for x in cfg.split("x"))
        big = scaled_scene(synthetic_scene(n, sub), float(mp))  # 5x5: 102k triangles, as peers.py --synthetic 5x5
        rows.append(measure(big, f"synthetic {cfg}@{mp}MP", a.frames, fp))
    out = {**machine_info(), "rows": rows}
    if a.json:
        write_json(a.json, out)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
