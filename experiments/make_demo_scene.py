"""Build the bundled demo scene (``relightjax/data/demo/``) with Mitsuba.

A scene like Madsen & Laursen's: a textured ground, a brick wall behind, a dark box standing on
the ground like a loudspeaker and a white calibration object (``card``: a horizontal quad, a
vertical quad on its far edge and a vertical triangular fin whose shadow falls on the card). Original lighting: a sun with the real
sun's angular size and a bluish sky. Targets: ``sun_moved`` (the paper's Fig. 1), ``point_light``
(Fig. 4: weak ambient, a point light ~1 m above the middle of the scene) and ``sunset``.

    python experiments/make_demo_scene.py            # 640x480, 256 spp -> relightjax/data/demo

The ``white/`` oracle renders are left out to keep the bundle small; ground truths are half-float.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
try:
    import relightjax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from relightjax.reference import mitsuba as rm  # noqa: E402
from relightjax.reference import shapes  # noqa: E402

CARD_ALBEDO = 0.8


def demo_scene(width: int, height: int) -> rm.SceneDescription:
    from skimage import data

    ground_tex = shapes.albedo_texture(data.gravel(), [0.42, 0.38, 0.31], contrast=0.35)
    brick_tex = shapes.albedo_texture(np.rot90(data.brick()), [0.50, 0.26, 0.18], contrast=0.6)
    parts = [
        rm.Part("ground", shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 20.0, 20.0, tile=3.0), ground_tex),
        rm.Part("wall", shapes.rect([0, 2.0, 1.25], [1, 0, 0], [0, 0, 1], 10.0, 2.5, tile=2.4), brick_tex),
        rm.Part("speaker", shapes.box([-0.8, 0.3, 0.45], [0.45, 0.4, 0.9]), (0.3, 0.3, 0.3)),
        rm.Part("card", shapes.calibration_card_gnomon(0.75, -0.75), (CARD_ALBEDO,) * 3),
    ]
    camera = rm.LookAtCamera(origin=(0.25, -3.9, 2.75), target=(0.0, 0.3, 0.4), up=(0, 0, 1),
                             fov_deg=58.0, width=width, height=height, principal_offset=(0.02, -0.03))
    original = {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([-0.55, -0.35, 0.76], [3.0, 2.9, 2.7])]}
    targets = {
        "sun_moved": {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([0.7, -0.15, 0.6], [3.0, 2.9, 2.7])]},
        "point_light": {"ambient": [0.05, 0.05, 0.06],
                        "lights": [rm.point([0.0, -0.3, 1.0], [4.0, 3.8, 3.4])]},
        "sunset": {"ambient": [0.25, 0.25, 0.35], "lights": [rm.sun([-0.85, -0.45, 0.22], [2.6, 1.5, 0.6])]},
    }
    return rm.SceneDescription(parts, camera, original, targets,
                               calibration={"parts": ["card"], "albedo": [CARD_ALBEDO] * 3})


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "relightjax" / "data" / "demo"))
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", default=None, help="mitsuba variant (default: llvm_ad_rgb if it works)")
    args = ap.parse_args(argv)

    desc = demo_scene(args.width, args.height)
    cam_check = rm.verify_camera(desc, variant=args.variant, details=True, check=True)
    print("verify_camera:", cam_check)
    info = rm.write_bundle(desc, args.out, spp=args.spp, max_depth=args.max_depth, seed=args.seed,
                           white_renders=False, gt_half=True, photo_half=True, variant=args.variant,
                           extra={"verify_camera": cam_check, "command": " ".join(sys.argv)})
    size = sum(f.stat().st_size for f in Path(args.out).rglob("*") if f.is_file())
    print(f"wrote {args.out} ({size / 2**20:.2f} MiB, variant {info['variant']})")


if __name__ == "__main__":
    main()
