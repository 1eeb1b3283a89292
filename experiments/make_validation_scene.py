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
from relightjax.reference import scenes  # noqa: E402



def validation_scene(width: int, height: int) -> rm.SceneDescription:
    """The accuracy experiment's courtyard with the sundial card and the two sun targets."""
    return scenes.courtyard(width, height, gnomon_card=True, overcast=False)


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
