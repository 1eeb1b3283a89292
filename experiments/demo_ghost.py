"""The demo's old-shadow ghost under ``sun_moved``: error, its rim/interior split and the noise floor.

    python experiments/demo_ghost.py [--seed 7] [--cache DIR] [--json out.json]

Renders the bundled demo's photo and its ``sun_moved`` ground truth once more with Mitsuba at the
bundle's settings (256 spp, path depth 6) and another sampler seed (~4-6 min each on 2 cores;
``--cache`` keeps them), prepares the demo with interreflection ``auto`` and reports
:func:`relightjax.reference.demo_ghost.budget` (docs/interreflection.md, Limits).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--cache", default="outputs/demo_ghost")
    ap.add_argument("--json")
    ap.add_argument("--mode", default="auto", choices=("auto", "on", "off"))
    a = ap.parse_args(argv)

    import make_demo_scene as mds

    from relightjax.demo import demo_scene_path
    from relightjax.io import read_image
    from relightjax.pipeline import prepare
    from relightjax.reference import mitsuba as rm
    from relightjax.reference.demo_ghost import budget, ghost_mask
    from relightjax.scene import load_lighting, load_scene

    root = os.path.dirname(demo_scene_path())
    os.makedirs(a.cache, exist_ok=True)
    desc = mds.demo_scene(640, 480)
    second = {}
    for name, lt in (("photo", desc.original), ("sun_moved", desc.targets["sun_moved"])):
        path = os.path.join(a.cache, f"seed{a.seed}_{name}.npy")
        if not os.path.isfile(path):
            np.save(path, np.asarray(rm.render(desc, lt, spp=256, seed=a.seed, max_depth=6), np.float32))
        second[name] = np.load(path)
    sc = load_scene(demo_scene_path())
    target = load_lighting(os.path.join(root, "targets", "sun_moved.yaml"))
    p = prepare(sc, interreflection=a.mode)
    ghost = ghost_mask(p, sc, target)
    out = np.asarray(p.relighter(target))
    gt = np.asarray(read_image(os.path.join(root, "gt", "sun_moved.exr")))
    photo = np.asarray(read_image(os.path.join(root, "photo.exr")))
    res = budget(out, gt, photo, second["photo"], second["sun_moved"], ghost, np.asarray(p.gbuffer.valid))
    res["interreflection"] = {k: p.interreflection.get(k) for k in ("mode", "on")}
    for k in ("ghost", "ghost_interior", "ghost_rim", "rest"):
        r = res[k]
        share = "" if r["share_of_ghost_error"] is None else f"  share of the ghost's error {r['share_of_ghost_error']:.2f}"
        print(f"{k:15s} {r['pixels']:7d} px  PSNR {r['psnr']:6.2f} dB  noise floor {r['noise_floor_psnr']:6.2f} dB{share}")
    print(f"gap rest - ghost {res['gap_db']:.2f} dB; with no bias at all (noise floors) {res['noise_floor_gap_db']:.2f} dB")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
