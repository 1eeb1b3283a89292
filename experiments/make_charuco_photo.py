"""Render the ChArUco ground-truth photo of the capture tests (tests/data/capture/).

    python experiments/make_charuco_photo.py [--spp 256] [-o tests/data/capture]
    python experiments/make_charuco_photo.py --example DIR   # no render: the tutorial's inputs

``--example DIR`` writes what a user brings to ``relightjax calibrate`` (docs/calibrate_photo.md):
``photo.png`` (the stored render), ``scene.glb`` (the mesh, in metres, +z up) and
``markers.yaml`` (where the board and the two wall markers are), and nothing about the camera.

``relightjax.reference.scenes.charuco_courtyard`` (the courtyard with a cv2.aruco ChArUco board
on the ground, about a fifth of the image width, and two single ArUco markers on the walls),
path traced by Mitsuba at 1024x768, written as an 8-bit sRGB lossless WebP (the tests' photo:
under 1 MB, exactly the PNG's pixels). The scene, its camera and MARKERS.yaml are rebuilt by the
tests from the same function, so only the render is stored.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def write_example(folder) -> None:
    import cv2
    import yaml

    from relightjax.reference import mitsuba as rm
    from relightjax.reference import scenes

    desc, markers = scenes.charuco_courtyard()
    os.makedirs(folder, exist_ok=True)
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "capture",
                       "charuco_courtyard.webp")
    cv2.imwrite(os.path.join(folder, "photo.png"), cv2.imread(src, cv2.IMREAD_COLOR))
    rm.write_glb(desc.parts, os.path.join(folder, "scene.glb"))
    with open(os.path.join(folder, "markers.yaml"), "w") as fh:
        yaml.safe_dump(markers, fh, sort_keys=False, default_flow_style=None)
    print(f"wrote {folder}/photo.png, scene.glb, markers.yaml")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("-o", "--output", default=os.path.join(os.path.dirname(__file__), "..", "tests", "data", "capture"))
    ap.add_argument("--example", default=None, help="write photo.png, scene.glb, markers.yaml here instead")
    args = ap.parse_args()
    import cv2

    if args.example:
        write_example(args.example)
        return

    from relightjax.reference import mitsuba as rm
    from relightjax.reference import scenes

    desc, _ = scenes.charuco_courtyard()
    t0 = time.perf_counter()
    img = rm.render(desc, desc.original, spp=args.spp, seed=0)
    secs = time.perf_counter() - t0
    os.makedirs(args.output, exist_ok=True)
    png = os.path.join(args.output, ".charuco_courtyard.png")
    rm.write_png_srgb(png, img)
    bgr = cv2.imread(png, cv2.IMREAD_COLOR)
    os.remove(png)
    out = os.path.join(args.output, "charuco_courtyard.webp")
    cv2.imwrite(out, bgr, [cv2.IMWRITE_WEBP_QUALITY, 101])  # > 100: lossless
    assert np.array_equal(cv2.imread(out, cv2.IMREAD_COLOR), bgr)
    print(json.dumps({"photo": out, "bytes": os.path.getsize(out), "spp": args.spp, "render_s": round(secs, 1),
                      "variant": rm.pick_variant()}))


if __name__ == "__main__":
    main()
