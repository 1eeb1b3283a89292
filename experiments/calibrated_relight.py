"""Relighting with the calibrated camera against relighting with the true one (issue 14's
0.3 dB target), on the ChArUco courtyard (reference.scenes.charuco_courtyard).

    python experiments/calibrated_relight.py [--spp 256] [-o outputs/calibrated_relight]

Renders the ground truth of one target lighting (``sun_moved``) with Mitsuba (cached in the
output folder), calibrates the stored test photo (tests/data/capture) from the board and wall
markers with the focal length estimated and with it given, each from the points alone
(``--refine none``) and refined on the mesh's edges (``--refine edges``, the default), relights the
photo with each camera
and with the true camera (original lighting given), and prints the PSNR of each against the
ground truth as JSON. The photo is the 8-bit sRGB one a user would have.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def psnr(a, b, mask) -> float:
    peak = float(np.percentile(b[mask], 99.5))
    mse = float(np.mean((a[mask] - b[mask]) ** 2))
    return 10 * np.log10(peak ** 2 / mse)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("-o", "--output", default="outputs/calibrated_relight")
    args = ap.parse_args()
    import cv2
    import yaml

    from relightjax.capture import bundle
    from relightjax.pipeline import prepare
    from relightjax.reference import mitsuba as rm
    from relightjax.reference import scenes
    from relightjax.scene import load_scene, parse_lighting

    out = os.path.abspath(args.output)
    os.makedirs(out, exist_ok=True)
    desc, markers = scenes.charuco_courtyard()
    gt_path = os.path.join(out, f"gt_sun_moved_{args.spp}spp.exr")
    if not os.path.exists(gt_path):
        t0 = time.perf_counter()
        rm.write_exr(gt_path, rm.render(desc, desc.targets["sun_moved"], spp=args.spp))
        print(f"rendered the ground truth in {time.perf_counter() - t0:.0f} s")
    from relightjax.io import read_image

    gt = read_image(gt_path)
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "capture",
                       "charuco_courtyard.webp")
    cv2.imwrite(os.path.join(out, "photo.png"), cv2.imread(src, cv2.IMREAD_COLOR))
    rm.write_glb(desc.parts, os.path.join(out, "scene.glb"))
    with open(os.path.join(out, "markers.yaml"), "w") as fh:
        yaml.safe_dump(markers, fh, sort_keys=False, default_flow_style=None)
    c = desc.camera
    with open(os.path.join(out, "K.yaml"), "w") as fh:
        yaml.safe_dump({"K": c.K().tolist(), "width": c.width, "height": c.height}, fh)
    original = rm.check_lighting(desc.original)
    cams = {"true": None}
    for name, kw in (("focal_estimated", {}), ("K_given", {"intrinsics": os.path.join(out, "K.yaml")}),
                     ("focal_estimated_edges", {"refine": "edges"}),
                     ("K_given_edges", {"intrinsics": os.path.join(out, "K.yaml"), "refine": "edges"})):
        kw.setdefault("refine", "none")
        path = os.path.join(out, f"scene_{name}.yaml")
        res = bundle.calibrate_photo(os.path.join(out, "photo.png"), os.path.join(out, "scene.glb"), path,
                                     markers=os.path.join(out, "markers.yaml"), lighting=None, **kw)
        res.scene["lighting"] = original
        bundle.write_outputs(res, path)
        cams[name] = path
    true_yaml = dict(res.scene)
    true_yaml["camera"] = {"width": c.width, "height": c.height, "K": c.K().tolist(),
                           "world_to_camera": c.world_to_camera().tolist()}
    tpath = os.path.join(out, "scene_true.yaml")
    with open(tpath, "w") as fh:
        yaml.safe_dump(true_yaml, fh, sort_keys=False)
    cams["true"] = tpath
    target = parse_lighting(rm.check_lighting(desc.targets["sun_moved"]), "sun_moved", "")
    result = {}
    for name, path in cams.items():
        scene = load_scene(path)
        t0 = time.perf_counter()
        relit = np.asarray(prepare(scene).relighter(target))
        mask = np.all(np.isfinite(relit), -1)
        result[name] = {"psnr_db": round(psnr(relit, gt, mask), 3), "seconds": round(time.perf_counter() - t0, 1),
                        "focal_px": round(float(scene.camera.K[0, 0]), 2)}
    for name in ("focal_estimated", "K_given", "focal_estimated_edges", "K_given_edges"):
        result[name]["db_vs_true_camera"] = round(result[name]["psnr_db"] - result["true"]["psnr_db"], 3)
    print(json.dumps(result, indent=1))
    with open(os.path.join(out, "result.json"), "w") as fh:
        json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
