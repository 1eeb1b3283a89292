"""Command line: ``relightjax demo | relight`` (thin: parse, call the library, write files).

Bad input (files, keys, values) is reported as one sentence on stderr with exit status 2 and no
traceback; outputs are written atomically, so a failed run leaves no half-written file.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import secrets
import sys

from .errors import NumericalError, SceneError

_IMAGE_EXTS = (".exr", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".hdr")


def _check_output_image(path: str, flag: str = "-o") -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in _IMAGE_EXTS:
        raise SceneError(f"expected an image file name ending in one of {', '.join(_IMAGE_EXTS)}, got {path!r}",
                         key=flag)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise SceneError(f"the output folder {folder!r} does not exist", key=flag)
    if os.path.isdir(path):
        raise SceneError(f"the output path {path!r} is a folder (expected an image file name)", key=flag)
    return path


def _write_images(outputs) -> None:
    """Write ``[(path, image), ...]`` all or nothing: each image goes to a hidden temporary file
    beside its target (same extension, so the format is right), and only when every write has
    succeeded are they renamed onto the targets; a failure removes the temporaries."""
    from .io import write_image

    done = []
    try:
        for path, img in outputs:
            folder, name = os.path.split(os.path.abspath(path))
            tmp = os.path.join(folder, f".{name}.{secrets.token_hex(6)}{os.path.splitext(name)[1]}")
            done.append((tmp, path))
            try:
                write_image(tmp, img)
            except SceneError as e:  # name the file the user asked for, not the temporary
                raise SceneError(e.detail, path=path) from None
        for tmp, path in done:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in done:
            with contextlib.suppress(OSError):
                os.remove(tmp)
        raise


def _bake_options(args):
    from .bake import BakeOptions

    for name in ("sun_samples", "sky_samples"):
        v = getattr(args, name)
        if v < (1 if name == "sun_samples" else 0):
            raise SceneError(f"expected a count >= {1 if name == 'sun_samples' else 0}, got {v}",
                             key="--" + name.replace("_", "-"))
    return BakeOptions(sun_samples=args.sun_samples, sky_samples=args.sky_samples, seed=args.seed)


def cmd_relight(args) -> int:
    from .pipeline import prepare
    from .scene import load_lighting, load_scene

    _check_output_image(args.output)
    if args.ratio:
        _check_output_image(args.ratio, "--ratio")
    options = _bake_options(args)
    scene = load_scene(args.scene)
    target = load_lighting(args.lighting)
    if args.original == "given":
        if scene.lighting is None:
            raise SceneError("the scene has no original 'lighting' block, which `relight` needs as the original "
                             "lighting (add one, or estimate it with --original fit|crude)",
                             path=args.scene, key="lighting")
        original = scene.lighting
    else:
        original, _ = _estimate(scene, args.original)
    prep = prepare(scene, original=original, options=options, interreflection=args.interreflection)
    relit, aux = prep.relighter(target, return_aux=True)
    _write_images([(args.output, relit)] + ([(args.ratio, aux["ratio"])] if args.ratio else []))
    ir = prep.interreflection
    if args.interreflection != "off":
        share = ir.get("indirect_share", ir.get("probe", {}).get("indirect_share"))
        print(f"interreflection {'on' if ir['on'] else 'off'} ({args.interreflection}"
              + (f", indirect share {share:.2f}" if share is not None else "")
              + (f", {ir['clamped_reflectances']} reflectances clamped" if ir.get("clamped_reflectances") else "")
              + ")")
    print(f"wrote {args.output}")
    return 0


def _estimate(scene, method, indirect="scene"):
    from .calibrate import NotIdentifiable
    from .pipeline import estimate_lighting

    try:
        return estimate_lighting(scene, method, indirect=indirect)
    except NotIdentifiable as e:
        # a property of the photo, not a crash: say it as bad input
        raise SceneError(f"cannot estimate the lighting from the calibration card: {e}", path=scene.path,
                         key="calibration") from None


def cmd_fit(args) -> int:
    import json
    import time

    from .scene import load_scene, save_lighting

    if not args.output.lower().endswith((".yaml", ".yml")):
        raise SceneError(f"expected a lighting file name ending in .yaml, got {args.output!r}", key="-o")
    if not os.path.isdir(os.path.dirname(os.path.abspath(args.output))):
        raise SceneError("the output folder does not exist", key="-o")
    if os.path.isdir(args.output):
        raise SceneError(f"the output path {args.output!r} is a folder (expected a lighting file name)", key="-o")
    scene = load_scene(args.scene)
    capture = _capture_flags(args)
    t0 = time.perf_counter()
    from .calibrate import NotIdentifiable
    from .pipeline import estimate_lighting

    try:
        lighting, info = estimate_lighting(scene, args.method, indirect=args.indirect, source=args.source,
                                           capture=capture)
    except NotIdentifiable as e:  # a property of the photo, not a crash: say it as bad input
        card = args.source == "card" or (args.source == "auto" and scene.calibration is not None)
        raise SceneError(f"cannot estimate the lighting from the {'calibration card' if card else 'scene (no calibration card)'}: {e}",
                         path=scene.path, key="calibration" if card else "image") from None
    info["wall_s"] = time.perf_counter() - t0
    save_lighting(lighting, args.output)
    d = lighting.to_dict()
    print(f"wrote {args.output}: ambient {[round(x, 4) for x in d['ambient']]}, "
          f"sun {[round(x, 4) for x in d['lights'][0]['direction']]} "
          f"irradiance {[round(x, 4) for x in d['lights'][0]['irradiance']]}")
    print(json.dumps(info))
    return 0


def _vector_flag(text, key):
    import math

    try:
        v = [float(x) for x in str(text).split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v) or not any(v):
        raise SceneError(f"expected three comma-separated numbers x,y,z (a non-zero world direction), got {text!r}",
                         key=key)
    return v


def _capture_flags(args) -> dict:
    """The fit's time-and-place flags as overrides of the scene's ``capture`` block."""
    import math

    import numpy as np

    out = {}
    if args.time is not None:
        from .estimate.sunpos import parse_time

        out["time"] = parse_time(args.time, key="--time")
    for k, lim in (("latitude", 90.0), ("longitude", 180.0)):
        v = getattr(args, k)
        if v is not None:
            if not math.isfinite(v) or abs(v) > lim:
                raise SceneError(f"expected {k} in [-{lim:g}, {lim:g}] degrees, got {v}", key=f"--{k}")
            out[k] = v
    for k in ("north", "up"):
        v = getattr(args, k)
        if v is not None:
            out[k] = np.asarray(_vector_flag(v, f"--{k}"), float)
    if args.sun_std_deg is not None:
        if not math.isfinite(args.sun_std_deg) or args.sun_std_deg < 0:
            raise SceneError(f"expected a width in degrees (>= 0), got {args.sun_std_deg}", key="--sun-std-deg")
        out["sun_std_deg"] = args.sun_std_deg
    if args.sun_from_exif and not out:
        out["sun_std_deg"] = 0.0  # a capture with nothing given: time and place from EXIF
    return out


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.output, options=_bake_options(args), frames=args.frames, interreflection=args.interreflection)
    return 0


def _add_bake_args(p):
    p.add_argument("--sun-samples", type=int, default=64,
                   help="sun-disc samples for the soft shadows of the bake (default 64)")
    p.add_argument("--sky-samples", type=int, default=0,
                   help="sky directions for sky occlusion of the ambient term (default 0: the paper's "
                        "constant ambient, which measured better on interreflecting scenes: docs/validation.md)")
    p.add_argument("--seed", type=int, default=0, help="Monte Carlo seed of the bake")
    p.add_argument("--interreflection", choices=("auto", "on", "off"), default="auto",
                   help="multi-bounce indirect light in I_o and I_r: 'auto' (default: on where a probe of "
                        "the photo finds indirect light that matters, docs/method.md), 'on', or 'off' "
                        "(the paper's direct model)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="relightjax", description="Model-based image relighting in JAX.")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("demo", help="relight the bundled scene under new lightings and write a Fig. 3 panel")
    p.add_argument("-o", "--output", default="demo_out", help="output folder (default ./demo_out)")
    p.add_argument("--frames", type=int, default=20, help="frames timed per lighting (default 20)")
    _add_bake_args(p)
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("relight", help="relight a scene's photo under a new lighting")
    p.add_argument("scene", help="scene.yaml (its 'lighting' is the original lighting)")
    p.add_argument("lighting", help="LIGHTING.yaml: the new lighting")
    p.add_argument("-o", "--output", required=True, help="output image (.exr linear, .png sRGB, ...)")
    p.add_argument("--ratio", help="also write the ratio map I_r/I_o (float, best as .exr)")
    p.add_argument("--original", choices=("given", "fit", "crude"), default="given",
                   help="original lighting: the scene's 'lighting' block (default), or estimated from the card")
    _add_bake_args(p)
    p.set_defaults(func=cmd_relight)
    p = sub.add_parser("fit", help="estimate the original lighting from the calibration card or the scene's shadows")
    p.add_argument("scene", help="scene.yaml (with a 'calibration' block for the card fit)")
    p.add_argument("-o", "--output", required=True, help="LIGHTING.yaml to write")
    p.add_argument("--method", choices=("fit", "crude"), default="fit",
                   help="'fit': optimistix least squares (default); 'crude': the paper's manual procedure")
    p.add_argument("--indirect", choices=("scene", "sky", "ground", "none"), default="scene",
                   help="light on the card besides the sun: 'scene' bounce light gathered from the photo "
                        "(default), 'sky' sky occlusion only, 'ground', or 'none' (the paper's model)")
    p.add_argument("--source", choices=("auto", "card", "scene"), default="auto",
                   help="'card': the calibration card; 'scene': the shadows the modelled geometry casts (no card); "
                        "'auto' (default): the card when the scene has a 'calibration' block, else the scene")
    g = p.add_argument_group("sun from time and place (override the scene's 'capture' block; missing time or "
                             "place are read from the photo's EXIF)")
    g.add_argument("--time", help="UTC time of the photo, ISO 8601 with a zone (2024-06-21T12:00:00Z)")
    g.add_argument("--latitude", type=float, help="degrees, north positive")
    g.add_argument("--longitude", type=float, help="degrees, east positive")
    g.add_argument("--north", help="the world's north as x,y,z (default 0,1,0)")
    g.add_argument("--up", help="the world's up as x,y,z (default 0,0,1)")
    g.add_argument("--sun-std-deg", type=float,
                   help="0 (default): the sun is fixed at the computed direction and only intensities are fitted; "
                        "> 0: a prior of that 1-sigma width")
    g.add_argument("--sun-from-exif", action="store_true",
                   help="take the sun from the photo's EXIF time and GPS position (with --north/--up)")
    p.set_defaults(func=cmd_fit)
    from .experiment import add_parser as _add_run_parser

    _add_run_parser(sub)
    from .bench import add_parser as _add_bench_parser

    _add_bench_parser(sub)
    from .capture.cli import add_parsers as _add_capture_parsers

    _add_capture_parsers(sub)
    from .view.server import add_parser as _add_view_parser

    _add_view_parser(sub)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except SceneError as e:
        print(f"relightjax: error: {e}", file=sys.stderr)
        return 2
    except NumericalError as e:
        print(f"relightjax: numerical failure: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
