"""Render the validation bundle: a Mitsuba scene different from the demo, with the oracle renders.

A small courtyard: a grassy ground, two plastered walls meeting at a corner, a tall pillar, a low
wide box and a small cube, and the white calibration card. Original lighting: sun and bluish sky.
Targets: ``sun_moved`` (another azimuth and elevation: the shadows move a lot, partly onto the
walls) and ``sun_low`` (a low warm sun, long shadows). The ``white/`` oracle irradiances are
written (direct light of an albedo-1 copy, and the sky-visibility factor).

    python experiments/make_validation_scene.py --out outputs/validation --width 640 --height 480 --spp 256
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
try:
    import relightjax  # noqa: F401
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from relightjax.reference import mitsuba as rm  # noqa: E402
from relightjax.reference import shapes  # noqa: E402

CARD_ALBEDO = 0.8


def validation_scene(width: int, height: int) -> rm.SceneDescription:
    from skimage import data

    grass = shapes.albedo_texture(data.grass(), [0.22, 0.30, 0.12], contrast=0.5)
    plaster = shapes.albedo_texture(data.gravel(), [0.62, 0.58, 0.50], contrast=0.12)
    parts = [
        rm.Part("ground", shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 24.0, 24.0, tile=2.0), grass),
        rm.Part("wall_back", shapes.rect([-0.5, 3.0, 1.4], [1, 0, 0], [0, 0, 1], 7.0, 2.8, tile=3.0), plaster),
        rm.Part("wall_left", shapes.rect([-4.0, -0.5, 1.4], [0, 1, 0], [0, 0, 1], 7.0, 2.8, tile=3.0), plaster),
        rm.Part("pillar", shapes.box([-1.6, 1.6, 1.0], [0.4, 0.4, 2.0]), (0.55, 0.50, 0.45)),
        rm.Part("crate", shapes.box([0.9, 1.4, 0.3], [1.0, 0.7, 0.6]), (0.45, 0.30, 0.18)),
        rm.Part("cube", shapes.box([-0.9, -0.2, 0.225], [0.45, 0.45, 0.45]), (0.2, 0.35, 0.6)),
        rm.Part("card", shapes.calibration_card_gnomon(0.6, -0.9), (CARD_ALBEDO,) * 3),
    ]
    camera = rm.LookAtCamera(origin=(3.2, -4.6, 4.1), target=(-0.8, 0.7, 0.5), up=(0, 0, 1),
                             fov_deg=62.0, width=width, height=height, principal_offset=(-0.015, 0.02))
    original = {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([0.7, 0.15, 0.7], [3.0, 2.9, 2.7])]}
    targets = {
        "sun_moved": {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([-0.5, -0.35, 0.43], [3.0, 2.9, 2.7])]},
        "sun_low": {"ambient": [0.35, 0.35, 0.45], "lights": [rm.sun([0.8, -0.5, 0.2], [2.4, 1.6, 0.9])]},
    }
    return rm.SceneDescription(parts, camera, original, targets,
                               calibration={"parts": ["card"], "albedo": [CARD_ALBEDO] * 3})


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="outputs/validation")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", default=None, help="mitsuba variant (default: llvm_ad_rgb if it works)")
    args = ap.parse_args(argv)

    desc = validation_scene(args.width, args.height)
    cam_check = rm.verify_camera(desc, variant=args.variant, details=True, check=True)
    print("verify_camera:", cam_check)
    info = rm.write_bundle(desc, args.out, spp=args.spp, max_depth=args.max_depth, seed=args.seed,
                           white_renders=True, variant=args.variant,
                           extra={"verify_camera": cam_check, "command": " ".join(sys.argv)})
    size = sum(f.stat().st_size for f in Path(args.out).rglob("*") if f.is_file())
    print(f"wrote {args.out} ({size / 2**20:.2f} MiB, variant {info['variant']})")


if __name__ == "__main__":
    main()
