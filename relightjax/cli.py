"""Command line: ``relightjax demo | relight`` (thin: parse, call the library, write files).

Bad input (files, keys, values) is reported as one sentence on stderr with exit status 2 and no
traceback; outputs are written atomically, so a failed run leaves no half-written file.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .errors import NumericalError, SceneError

# Nothing heavy is imported at module level (nor by relightjax/__init__, which re-exports
# lazily): `relightjax --help` and an input error answer before JAX, colour-science, trimesh or
# OpenImageIO load (they take 3-15 s), and each command imports what it needs once its flags and
# output paths have been checked.

_IMAGE_EXTS = (".exr", ".png", ".jpg", ".jpeg", ".tif", ".tiff", ".hdr")
# the ratio map I_r / I_o is unbounded (well above 1 where the new light is brighter): only
# float formats hold it; write_image clips PNG/JPEG/8-16-bit TIFF to [0, 1]
_FLOAT_IMAGE_EXTS = (".exr", ".hdr")

# Commands registered by other modules: (module, its register function, the one-line help the
# top-level listing shows). A command's own arguments are built only when it is the command run
# (or for `build_parser()` with no argument), so listing them imports none of those modules;
# tests/test_cli.py checks that each line here matches the module's own help.
_EXTERNAL = (
    ("run", ".experiment", "add_parser",
     "run an experiment config (configs/*.yaml; its 'kind': relight, accuracy, interreflection, "
     "runtime_vs_error, crude_vs_fitted)"),
    ("bench", ".bench", "add_parser",
     "time the bake and per-frame relighting of a scene (a summary; --json also writes a JSON report)"),
    ("calibrate", ".capture.cli", "add_parsers",
     ("calibrate the camera of a photo against a mesh (ArUco/ChArUco markers or clicked points) and write a "
      "scene.yaml")),
    ("hdr", ".capture.cli", "add_parsers", "merge an exposure series into a linear HDR photo (Debevec)"),
    ("view", ".view.server", "add_parser",
     "interactive relighting in the browser (a local page with a websocket)"),
)


def check_output_folder(path: str, flag: str = "-o", creates: bool = False) -> str:
    """The one output-folder rule of every command: the folder that will hold the output must
    exist. For a file output (``relight -o OUT.png``, ``fit -o L.yaml``) that is the file's
    folder; for a folder output (``demo -o DIR``, ``run -o DIR``, ``creates=True``) it is DIR's
    parent, and DIR itself is created. Raises the same :class:`SceneError` sentence everywhere."""
    target = os.path.abspath(path)
    folder = os.path.dirname(target)
    if not os.path.isdir(folder):
        raise SceneError(f"the output folder {os.path.dirname(path) or folder!r} does not exist "
                         "(create it first; relightjax creates only the last folder of a folder output)", key=flag)
    if creates:
        if os.path.exists(target) and not os.path.isdir(target):
            raise SceneError(f"the output path {path!r} is a file (expected a folder)", key=flag)
    elif os.path.isdir(target):
        raise SceneError(f"the output path {path!r} is a folder (expected a file name)", key=flag)
    return path


def _check_output_image(path: str, flag: str = "-o", exts=_IMAGE_EXTS, why: str = "") -> str:
    ext = os.path.splitext(path)[1].lower()
    if ext not in exts:
        raise SceneError(f"expected an image file name ending in one of {', '.join(exts)}{why}, got {path!r}",
                         key=flag)
    return check_output_folder(path, flag)


def _check_output_yaml(path: str, flag: str) -> str:
    if not path.lower().endswith((".yaml", ".yml")):
        raise SceneError(f"expected a lighting file name ending in .yaml, got {path!r}", key=flag)
    return check_output_folder(path, flag)


def _check_yaml_input(path: str, folder_holds: str | None = None) -> None:
    """Read a YAML input once before the heavy imports, so a missing file or a syntax error is
    reported at once (the same sentence the loaders give; they read the file again)."""
    if folder_holds and os.path.isdir(path):
        path = os.path.join(path, folder_holds)
    # the commonest input error answered without even numpy (config imports it)
    if not os.path.exists(path):
        raise SceneError("file not found", path=path)
    from .config import load_yaml

    load_yaml(path)


def _check_bake_args(args) -> None:
    for name in ("sun_samples", "sky_samples"):
        v = getattr(args, name)
        if v < (1 if name == "sun_samples" else 0):
            raise SceneError(f"expected a count >= {1 if name == 'sun_samples' else 0}, got {v}",
                             key="--" + name.replace("_", "-"))


def _bake_options(args):
    """The bake flags as BakeOptions (checked first by :func:`_check_bake_args`, which imports nothing)."""
    _check_bake_args(args)
    from .bake import BakeOptions

    return BakeOptions(sun_samples=args.sun_samples, sky_samples=args.sky_samples, seed=args.seed)


def cmd_relight(args) -> int:
    _check_output_image(args.output)
    if args.ratio:
        _check_output_image(args.ratio, "--ratio", _FLOAT_IMAGE_EXTS,
                            " (the ratio map I_r/I_o is unbounded floats, which 8/16-bit formats would clip at 1)")
    if args.save_original:
        if args.original == "given":
            raise SceneError("--save-original writes the estimated original lighting: use it with --original fit|crude",
                             key="--save-original")
        _check_output_yaml(args.save_original, "--save-original")
    _check_bake_args(args)
    _check_yaml_input(args.scene, "scene.yaml")
    _check_yaml_input(args.lighting)

    from . import progress
    from .scene import load_lighting, load_scene

    with progress.step("loading the scene"):
        scene = load_scene(args.scene)
        target = load_lighting(args.lighting)
    if args.original == "given":
        if scene.lighting is None:
            raise SceneError("the scene has no original 'lighting' block, which `relight` needs as the original "
                             "lighting (add one, or estimate it with --original fit|crude)",
                             path=args.scene, key="lighting")
        original = scene.lighting
    else:
        with progress.step(f"estimating the original lighting ({args.original})"):
            original, _ = _estimate(scene, args.original)
        print(f"original lighting ({args.original}): {describe_lighting(original)}")
        if args.save_original:
            from .scene import save_lighting

            save_lighting(original, args.save_original)
            print(f"wrote {args.save_original}")
    from .pipeline import prepare

    options = _bake_options(args)
    with progress.step("preparing the scene (rasterise, bake I_o)"):
        prep = prepare(scene, original=original, options=options, interreflection=args.interreflection,
                       release_programs=True)  # one prepare per process: its programs are not needed again
    relit, aux = prep.relighter(target, return_aux=True)
    from .io import write_image, write_together

    outputs = [(args.output, relit)] + ([(args.ratio, aux["ratio"])] if args.ratio else [])
    write_together([(path, lambda tmp, img=img: write_image(tmp, img)) for path, img in outputs])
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

    _check_output_yaml(args.output, "-o")
    _check_yaml_input(args.scene, "scene.yaml")
    capture = _capture_flags(args)

    from . import progress
    from .scene import load_scene, save_lighting

    with progress.step("loading the scene"):
        scene = load_scene(args.scene)
    t0 = time.perf_counter()
    from .calibrate import NotIdentifiable
    from .pipeline import estimate_lighting

    try:
        with progress.step(f"estimating the lighting ({args.method})"):
            lighting, info = estimate_lighting(scene, args.method, indirect=args.indirect, source=args.source,
                                               capture=capture)
    except NotIdentifiable as e:  # a property of the photo, not a crash: say it as bad input
        card = args.source == "card" or (args.source == "auto" and scene.calibration is not None)
        raise SceneError(f"cannot estimate the lighting from the {'calibration card' if card else 'scene (no calibration card)'}: {e}",
                         path=scene.path, key="calibration" if card else "image") from None
    info["wall_s"] = time.perf_counter() - t0
    save_lighting(lighting, args.output)
    print(f"wrote {args.output}: {describe_lighting(lighting)}")
    print(json.dumps(info))
    return 0


def describe_lighting(lighting) -> str:
    """One line: the ambient and each light (what `fit` and `relight --original fit` print)."""
    d = lighting.to_dict()
    parts = [f"ambient {[round(x, 4) for x in d['ambient']]}"]
    for light in d["lights"]:
        if light["type"] == "sun":
            parts.append(f"sun {[round(x, 4) for x in light['direction']]} "
                         f"irradiance {[round(x, 4) for x in light['irradiance']]}")
        else:
            parts.append(f"point {[round(x, 4) for x in light['position']]} "
                         f"intensity {[round(x, 4) for x in light['intensity']]}")
    return ", ".join(parts)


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
    check_output_folder(args.output, creates=True)
    _check_bake_args(args)
    if args.frames < 1:
        raise SceneError(f"expected a count >= 1, got {args.frames}", key="--frames")
    from .demo import run_demo

    options = _bake_options(args)

    run_demo(args.output, options=options, frames=args.frames, interreflection=args.interreflection,
             release_programs=True)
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


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The CLI's parser. ``command``: build only that subcommand's own arguments (the others are
    listed by name and help, their modules not imported); None builds every command."""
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
    p.add_argument("--ratio", help="also write the ratio map I_r/I_o as floats (.exr or .hdr)")
    p.add_argument("--original", choices=("given", "fit", "crude"), default="given",
                   help="original lighting: the scene's 'lighting' block (default), or estimated from the card "
                        "(printed)")
    p.add_argument("--save-original", metavar="LIGHTING.yaml",
                   help="with --original fit|crude: also write the estimated original lighting to this file")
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
    registered = set()
    wanted = {m for n, m, _, _ in _EXTERNAL if n == command}  # the module that registers `command`
    for name, module, register, help_line in _EXTERNAL:
        if name in sub.choices:  # registered with its sibling (calibrate and hdr share a module)
            continue
        if command is None or module in wanted:
            if (module, register) not in registered:
                registered.add((module, register))
                getattr(importlib.import_module(module, __package__), register)(sub)
        else:
            sub.add_parser(name, help=help_line, add_help=False)
    return ap


def _command_of(argv) -> str:
    """The subcommand named in ``argv`` ('' for none: the top-level help or a usage error)."""
    names = {"demo", "relight", "fit"} | {e[0] for e in _EXTERNAL}
    for a in argv:
        if not a.startswith("-"):
            return a if a in names else ""
    return ""


_FOLDER_OUTPUTS = ("run",)  # external commands whose -o is a folder they create (demo checks its own)
_FILE_OUTPUTS = ("calibrate", "hdr")  # external commands whose -o is a file


def main(argv=None) -> int:
    """Run one command; ``argv=None`` (a ``relightjax`` process) also turns on the compiled
    programs' cache across processes (:mod:`relightjax.compile_cache`), which a caller passing
    its own ``argv`` (the tests) leaves to itself."""
    from_process = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_command_of(argv)).parse_args(argv)
    if from_process:
        from .compile_cache import enable

        enable()
    try:
        if args.command in _FOLDER_OUTPUTS + _FILE_OUTPUTS and getattr(args, "output", None):
            check_output_folder(args.output, creates=args.command in _FOLDER_OUTPUTS)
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
