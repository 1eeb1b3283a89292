"""Photo + mesh + markers (or clicked points) -> a scene bundle: :func:`calibrate_photo` and
:func:`write_outputs` (what ``relightjax calibrate`` runs).

The written ``scene.yaml`` keeps to docs/formats.md: ``mesh`` and ``image`` relative to it,
``camera`` (``dist`` only when the intrinsics have distortion), ``lighting`` only when one is
given, ``calibration`` only when card parts are named. Beside it go the JSON report and the
overlay PNG (:mod:`relightjax.capture.report`). All three are written all or nothing.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import numpy as np
import yaml

from ..errors import SceneError
from . import inputs as _inputs
from . import markers as _markers
from . import pose as _pose
from . import report as _report

__all__ = ["CalibrationResult", "calibrate_photo", "write_outputs", "read_photo_u8"]

_LINEAR_EXTS = (".exr", ".hdr", ".pfm")


@dataclasses.dataclass
class CalibrationResult:
    """``scene`` (the scene.yaml mapping, paths relative to ``scene_path``), ``report`` (JSON-ready),
    ``overlay (h, w, 3) uint8`` BGR, ``pose`` (:class:`~relightjax.capture.pose.Pose`),
    ``peer`` (OpenCV's pose on the same points), ``detections`` (or None for clicked points),
    ``marker_pose`` (the pose from the points alone, before ``--refine edges``; ``pose`` when not
    refined), ``edges`` (:class:`~relightjax.capture.edges.EdgeRefinement` or None)."""

    scene: dict
    report: dict
    overlay: np.ndarray
    pose: object
    peer: object
    detections: object
    marker_pose: object = None
    edges: object = None


def read_photo_u8(path) -> np.ndarray:
    """The photo as displayed (EXIF orientation applied), ``(H, W, 3) uint8`` BGR, for detection
    and the overlay. 8/16-bit files are taken as they are encoded; linear EXR/HDR are scaled so
    their 99.5th percentile is white and sRGB-encoded."""
    import cv2

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise SceneError("image file not found", path=path)
    img = None
    if not path.lower().endswith(_LINEAR_EXTS):
        img = cv2.imread(path, cv2.IMREAD_COLOR | cv2.IMREAD_ANYDEPTH)
        if img is not None and img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        elif img is not None and img.dtype != np.uint8:
            img = None
    if img is None:  # linear or unusual files: the scene loader's reader (and its errors)
        from ..io import linear_to_srgb, read_image

        lin = read_image(path)
        lum = lin.mean(-1)
        white = float(np.percentile(lum, 99.5)) or 1.0
        enc = np.clip(linear_to_srgb(np.clip(lin / white, 0.0, 1.0)), 0.0, 1.0)
        img = np.ascontiguousarray((enc[..., ::-1] * 255).round().astype(np.uint8))
    return img


def _intrinsics(photo, width, height, intrinsics, focal_mm, sensor_width_mm, use_exif):
    if intrinsics is not None:
        return _inputs.load_intrinsics(intrinsics, width, height)
    if focal_mm is not None or sensor_width_mm is not None:
        if focal_mm is None or sensor_width_mm is None:
            raise SceneError("--focal-mm and --sensor-width-mm go together (give both, or --intrinsics)",
                             key="--focal-mm")
        return _pose.focal_mm_intrinsics(float(focal_mm), float(sensor_width_mm), width, height)
    if use_exif:
        return _pose.exif_intrinsics(photo, width, height)
    return None


def _relpath(target, scene_path) -> str:
    return os.path.relpath(os.path.abspath(target), os.path.dirname(os.path.abspath(scene_path))).replace(os.sep, "/")


def calibrate_photo(photo, mesh, scene_path, *, markers=None, points=None, intrinsics=None, focal_mm=None,
                    sensor_width_mm=None, use_exif: bool = True, ransac: bool = True, lighting=None,
                    card_parts=(), card_albedo=None, overlay_width: int = 2048,
                    refine: str = "edges") -> CalibrationResult:
    """Calibrate the camera of ``photo`` against ``mesh`` from ``markers`` (MARKERS.yaml) or
    ``points`` (POINTS.yaml / .csv); ``scene_path`` is where the scene.yaml will go (its paths are
    made relative to it). Intrinsics: ``intrinsics`` (INTRINSICS.yaml), else ``focal_mm`` and
    ``sensor_width_mm``, else the photo's EXIF (``use_exif``), else estimated. ``lighting``: a
    LIGHTING.yaml copied into the scene; ``card_parts`` / ``card_albedo``: its ``calibration``.
    ``refine``: ``"edges"`` refines the pose (and an estimated focal length) on the mesh's visible
    edges against the photo's, the points' pose as the start and prior
    (:func:`relightjax.capture.edges.refine_on_edges`; kept only when the points still fit it);
    ``"none"``: the points' pose as it is.

    Raises :class:`SceneError` (one sentence) for bad input and for a photo that cannot calibrate
    (too few markers found: how many were found and how many are needed)."""
    from ..mesh import load_mesh

    if refine not in ("edges", "none"):
        raise SceneError(f"expected --refine edges or none, got {refine!r}", key="--refine")
    if (markers is None) == (points is None):
        raise SceneError("give exactly one of --markers MARKERS.yaml or --points POINTS.yaml", key="--markers")
    timing = {}
    t0 = time.perf_counter()
    spec = _inputs.load_markers(markers) if markers is not None else None
    pts = _inputs.load_points(points) if points is not None else None
    light = None
    if lighting is not None:
        from ..scene import lighting_to_yaml_dict, load_lighting

        light = lighting_to_yaml_dict(load_lighting(lighting))
    if card_albedo is not None:
        a = np.asarray(card_albedo, np.float64)
        if a.shape != (3,) or not np.all((a >= 0) & (a <= 1)):
            raise SceneError(f"expected a reflectance r g b in [0, 1], got {list(card_albedo)}", key="--card-albedo")
        if not card_parts:
            raise SceneError("--card-albedo needs --card PART (the card's mesh parts)", key="--card-albedo")
    m = load_mesh(mesh)
    for i, name in enumerate(card_parts):
        if name not in m.part_names:
            raise SceneError(f"the mesh has no part {name!r}; available parts: {', '.join(m.part_names)}",
                             path=os.fspath(mesh), key="--card")
    timing["inputs"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    bgr = read_photo_u8(photo)
    H, W = bgr.shape[:2]
    timing["read_photo"] = time.perf_counter() - t0
    intr = _intrinsics(photo, W, H, intrinsics, focal_mm, sensor_width_mm, use_exif)
    need = _pose.min_points(intr is not None)

    t0 = time.perf_counter()
    det = None
    if spec is not None:
        import cv2

        det = _markers.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), spec)
        world, pixel, labels = det.world, det.pixel, det.labels
        if det.n < need:
            ids = ", ".join(map(str, det.found)) or "none"
            how = "with known intrinsics" if intr is not None else "with the focal length estimated"
            raise SceneError(f"found {len(det.found)} of the {len(det.declared)} declared markers (ids: {ids}), "
                             f"giving {det.n} corner points, but calibration {how} needs at least {need} points "
                             f"(a single marker gives 4, a ChArUco board one per corner between two found markers)",
                             path=os.fspath(photo))
    else:
        world, pixel = pts.world, pts.pixel
        labels = tuple(f"point{i}" for i in range(len(world)))
        if np.any((pixel < -0.5) | (pixel > [W - 0.5, H - 0.5])):
            i = int(np.nonzero(np.any((pixel < -0.5) | (pixel > [W - 0.5, H - 0.5]), axis=1))[0][0])
            raise SceneError(f"pixel {pixel[i].tolist()} lies outside the {W}x{H} photo", path=pts.path,
                             key=f"points[{i}].pixel")
    timing["detect"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pose = _pose.solve_pose(world, pixel, W, H, intr, ransac=ransac)
    timing["pose"] = time.perf_counter() - t0
    import cv2

    from ..camera import Camera
    from . import edges as _edges

    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    marker_pose, edge_info, edge_note = pose, None, None
    t0 = time.perf_counter()
    # one depth buffer, from the points' pose: the edges' visibility for the refinement and the overlay
    cam0 = Camera(K=pose.K, R=pose.R, t=pose.t, width=W, height=H, dist=pose.dist)
    depth = _edges.depth_buffer(m, cam0, _edges.RASTER_PIXELS)[0]
    timing["visibility"] = time.perf_counter() - t0
    if refine == "edges":
        t0 = time.perf_counter()
        refined, edge_info = _edges.refine_on_edges(gray, m, pose, world, pixel, depth=depth)
        edge_note = _edges.accept(pose, refined, edge_info)
        if edge_note is None:
            pose = refined
        timing["refine_edges"] = time.perf_counter() - t0
    try:
        peer = _pose.opencv_pose(world, pixel, W, H, intr)
    except Exception:  # noqa: BLE001 - the peer is for the report only
        peer = None
    source = intr.source if intr is not None else "estimated (focal length; principal point at the centre, no distortion)"

    cam = Camera(K=pose.K, R=pose.R, t=pose.t, width=W, height=H, dist=pose.dist)
    t0 = time.perf_counter()
    reproj = cv2.projectPoints(world, cv2.Rodrigues(pose.R)[0], pose.t, pose.K,
                               pose.dist if pose.dist.size else None)[0].reshape(-1, 2)
    fig = _report.overlay(bgr, m, cam, pixel, reproj, max_width=overlay_width, depth=depth)
    timing["overlay"] = time.perf_counter() - t0

    camera = {"width": int(W), "height": int(H), "K": pose.K.tolist(), "world_to_camera": pose.world_to_camera.tolist()}
    if pose.dist.size and np.any(pose.dist != 0):
        camera["dist"] = pose.dist.tolist()
    scene = {"mesh": _relpath(mesh, scene_path), "image": _relpath(photo, scene_path), "camera": camera}
    if light is not None:
        scene["lighting"] = light
    if card_parts:
        scene["calibration"] = {"parts": list(card_parts)}
        if card_albedo is not None:
            scene["calibration"]["albedo"] = [float(x) for x in card_albedo]
    rep = _report.report(pose, peer, det, labels, world, pixel, source, photo=os.fspath(photo), mesh=os.fspath(mesh),
                         width=W, height=H, markers=spec, timing=timing)
    rep["refine"] = _report.refine_report(refine, marker_pose, pose, edge_info, edge_note)
    return CalibrationResult(scene, rep, fig, pose, peer, det, marker_pose, edge_info)


def write_outputs(result: CalibrationResult, scene_path, report_path=None, overlay_path=None) -> None:
    """Write scene.yaml, the JSON report and the overlay PNG all or nothing (temporaries beside
    each target, renamed only when every one has been written; a failure removes them)."""
    import cv2

    from ..io import write_together
    from ..scene import parse_camera

    parse_camera(result.scene["camera"], scene_path)  # never write what load_scene rejects
    jobs = [(scene_path, lambda p: _write_text(p, yaml.safe_dump(result.scene, sort_keys=False,
                                                                   default_flow_style=None)))]
    if report_path is not None:
        jobs.append((report_path, lambda p: _write_text(p, json.dumps(result.report, indent=1) + "\n")))
    if overlay_path is not None:
        def png(p):
            if not cv2.imwrite(p, result.overlay):
                raise SceneError("cannot write the overlay image", path=overlay_path)
        jobs.append((overlay_path, png))
    write_together(jobs)


def _write_text(path, text) -> None:
    with open(path, "x", encoding="utf-8") as fh:
        fh.write(text)
