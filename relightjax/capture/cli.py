"""``relightjax calibrate`` (the camera, from markers or clicked points) and ``relightjax hdr``
(brackets -> linear EXR): argument parsing only; the work is in :mod:`.bundle` and :mod:`.hdr`."""

from __future__ import annotations

import os

from ..errors import SceneError

__all__ = ["add_parsers", "cmd_calibrate", "cmd_hdr"]


def _default_beside(scene_path: str, suffix: str) -> str:
    stem = os.path.splitext(os.path.abspath(scene_path))[0]
    return stem + suffix


def cmd_calibrate(args) -> int:
    from .bundle import calibrate_photo, write_outputs

    out = args.output
    if not out.lower().endswith((".yaml", ".yml")):
        raise SceneError(f"expected a scene file name ending in .yaml, got {out!r}", key="-o")
    report = args.report or _default_beside(out, ".calibration.json")
    overlay = args.overlay or _default_beside(out, ".overlay.png")
    if not overlay.lower().endswith(".png"):
        raise SceneError(f"expected a .png file name, got {overlay!r}", key="--overlay")
    for flag, path in (("-o", out), ("--report", report), ("--overlay", overlay)):
        if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
            raise SceneError(f"the output folder of {path!r} does not exist", key=flag)
        if os.path.isdir(path):
            raise SceneError(f"the output path {path!r} is a folder", key=flag)
    res = calibrate_photo(args.photo, args.mesh, out, markers=args.markers, points=args.points,
                          intrinsics=args.intrinsics, focal_mm=args.focal_mm, sensor_width_mm=args.sensor_width_mm,
                          use_exif=not args.no_exif, ransac=not args.no_ransac, lighting=args.lighting,
                          card_parts=tuple(args.card or ()), card_albedo=args.card_albedo,
                          overlay_width=args.overlay_width, refine=args.refine)
    write_outputs(res, out, report, overlay)
    r = res.report
    peer = r.get("opencv", {}).get("rms_px")
    print(f"wrote {out}, {report}, {overlay}: {r['points_used']} points, RMS reprojection {r['rms_px']:.3f} px"
          + (f" (OpenCV {peer:.3f} px)" if peer is not None else "")
          + f", f = {r['intrinsics']['K'][0][0]:.1f} px ({r['intrinsics']['source']})")
    ref = r.get("refine", {})
    if ref.get("mode") == "edges":
        if ref.get("kept"):
            print(f"refined on the mesh's edges: {ref['edge_samples_used']} of {ref['edge_samples']} visible edge "
                  f"samples, {ref['edge_rms_px']:.3f} px from the photo's edges; points RMS "
                  f"{ref['points_rms_before_px']:.3f} -> {ref['points_rms_after_px']:.3f} px, edges moved "
                  f"{ref['moved_px']:.3f} px")
        else:
            print(f"edge refinement not kept: {ref.get('rejected')}")
    return 0


def cmd_hdr(args) -> int:
    import numpy as np

    from ..io import write_image
    from .hdr import merge_debevec, read_brackets

    if not args.output.lower().endswith((".exr", ".hdr")):
        raise SceneError(f"expected a linear image file name ending in .exr or .hdr, got {args.output!r}", key="-o")
    if not os.path.isdir(os.path.dirname(os.path.abspath(args.output))):
        raise SceneError("the output folder does not exist", key="-o")
    imgs, times = read_brackets(args.brackets, args.times)
    hdr, response = merge_debevec(imgs, times)
    if args.response:
        from ..io import atomic_path

        with atomic_path(args.response) as tmp:
            np.savetxt(tmp, np.c_[np.arange(256), response], delimiter=",", header="code,r,g,b", comments="",
                       fmt=["%d", "%.6g", "%.6g", "%.6g"])
    write_image(args.output, hdr)
    print(f"wrote {args.output}: {len(imgs)} brackets, times {[float(t) for t in times]} s")
    return 0


def add_parsers(subparsers) -> None:
    """Register ``relightjax calibrate`` and ``relightjax hdr`` on an argparse subparsers object."""
    p = subparsers.add_parser("calibrate", help="calibrate the camera of a photo against a mesh (ArUco/ChArUco "
                              "markers or clicked points) and write a scene.yaml")
    p.add_argument("photo", help="the photograph")
    p.add_argument("--mesh", required=True, help="the scene's mesh (GLB, OBJ, PLY, ...) in the world frame")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--markers", help="MARKERS.yaml: printed ArUco markers / ChArUco boards placed in the world")
    src.add_argument("--points", help="POINTS.yaml or .csv: clicked 2D-3D correspondences (at least 6)")
    p.add_argument("--intrinsics", help="INTRINSICS.yaml: K, width, height[, dist] (default: EXIF, else estimated)")
    p.add_argument("--focal-mm", type=float, help="focal length in mm (with --sensor-width-mm)")
    p.add_argument("--sensor-width-mm", type=float, help="sensor width in mm (with --focal-mm)")
    p.add_argument("--no-exif", action="store_true", help="estimate the focal length even when EXIF gives it")
    p.add_argument("--no-ransac", action="store_true", help="use every point (no RANSAC outlier rejection)")
    p.add_argument("--refine", choices=("edges", "none"), default="edges",
                   help="edges (default): refine the pose (and an estimated focal length) on the mesh's visible "
                        "edges against the photo's, the points as the prior; none: the points' pose only")
    p.add_argument("--lighting", help="LIGHTING.yaml to copy into the scene as its original lighting")
    p.add_argument("--card", nargs="+", metavar="PART", help="mesh parts of the calibration card (scene 'calibration')")
    p.add_argument("--card-albedo", type=float, nargs=3, metavar=("R", "G", "B"), help="the card's albedo")
    p.add_argument("-o", "--output", required=True, help="scene.yaml to write")
    p.add_argument("--report", help="JSON report (default: beside -o, NAME.calibration.json)")
    p.add_argument("--overlay", help="overlay PNG: mesh edges over the photo (default: NAME.overlay.png)")
    p.add_argument("--overlay-width", type=int, default=2048, help="overlay width at most (pixels, default 2048)")
    p.set_defaults(func=cmd_calibrate)

    p = subparsers.add_parser("hdr", help="merge an exposure series into a linear HDR photo (Debevec)")
    p.add_argument("brackets", nargs="+", help="8-bit images of the same view at different exposure times")
    p.add_argument("-o", "--output", required=True, help="linear output (.exr or .hdr)")
    p.add_argument("--times", type=float, nargs="+", help="exposure times in seconds (default: from EXIF)")
    p.add_argument("--response", help="also write the recovered response curve as CSV")
    p.set_defaults(func=cmd_hdr)
