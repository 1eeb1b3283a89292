"""Relight a Mitsuba-rendered bundle and compare with Mitsuba's own render of each target.

    python experiments/make_validation_scene.py --out outputs/validation
    python experiments/validate_relight.py outputs/validation [--json outputs/validation/report.json]

For every target lighting it reports the PSNR (sRGB, pixels that see geometry) of
- ``ours``: ``relightjax`` (our rasteriser, shadow rays and bake);
- ``oracle``: the same ratio formed from Mitsuba's own irradiance instead of ours: Mitsuba's
  direct light from the lights of an all-white copy of the scene plus the paper's constant
  ambient, ``(D_r + I_a,r) / (D_o + I_a,o)``;
- ``oracle_sky``: the same with Mitsuba's sky visibility on the ambient term
  (``I_a * sky``), which our ``--sky-samples`` option models;
so the gap between ``ours`` and ``oracle`` is our implementation's error and the gap between
the oracle and 100% is the model's (interreflections, noise).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

import numpy as np


def main(argv=None):
    from relightjax.bake import BakeOptions
    from relightjax.io import read_image
    from relightjax.metrics import psnr_srgb, rel_l1
    from relightjax.pipeline import prepare
    from relightjax.scene import load_lighting, load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle")
    ap.add_argument("--sun-samples", type=int, default=64)
    ap.add_argument("--sky-samples", type=str, default="0,128", help="comma-separated sky sample counts to try")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    scene = load_scene(os.path.join(a.bundle, "scene.yaml"))
    names = sorted(os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(a.bundle, "targets", "*.yaml")))
    white = os.path.join(a.bundle, "white")
    D_o = read_image(os.path.join(white, "direct_original.exr"))
    sky_m = read_image(os.path.join(white, "sky.exr"))
    lo = scene.lighting
    amb_o = np.asarray(lo.ambient)
    report = {"bundle": a.bundle, "width": scene.camera.width, "height": scene.camera.height,
              "triangles": int(scene.mesh.num_triangles), "runs": {}}
    for sky_samples in [int(x) for x in a.sky_samples.split(",")]:
        t0 = time.perf_counter()
        prep = prepare(scene, options=BakeOptions(sun_samples=a.sun_samples, sky_samples=sky_samples))
        bake_s = time.perf_counter() - t0
        valid = np.asarray(prep.gbuffer.valid)
        run = {"bake_s": bake_s, "targets": {}}
        for name in names:
            lt = load_lighting(os.path.join(a.bundle, "targets", f"{name}.yaml"))
            gt = read_image(os.path.join(a.bundle, "gt", f"{name}.exr"))
            D_r = read_image(os.path.join(white, f"direct_{name}.exr"))
            amb_r = np.asarray(lt.ambient)
            relit = np.asarray(prep.relighter(lt))
            photo = scene.photo
            oracle = photo * (D_r + amb_r) / np.maximum(D_o + amb_o, 1e-6)
            oracle_sky = photo * (D_r + amb_r * sky_m) / np.maximum(D_o + amb_o * sky_m, 1e-6)
            photo_psnr = psnr_srgb(photo, gt, valid)
            run["targets"][name] = {
                "psnr_ours": psnr_srgb(relit, gt, valid), "psnr_oracle": psnr_srgb(oracle, gt, valid),
                "psnr_oracle_sky": psnr_srgb(oracle_sky, gt, valid), "psnr_unrelit_photo": photo_psnr,
                "rel_l1_ours": rel_l1(relit, gt, valid), "rel_l1_oracle": rel_l1(oracle, gt, valid)}
        report["runs"][f"sky_samples={sky_samples}"] = run
    print(json.dumps(report, indent=2))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    sys.exit(main())
