"""What a calibration is checked by: the JSON report and the overlay figure.

:func:`report` is the JSON-ready dict (per-point and RMS reprojection error, the markers found,
where the intrinsics came from, OpenCV's answer beside ours, what the edge refinement did).
:func:`overlay` draws the mesh's feature edges (creases sharper than ``crease_deg``, open
boundaries and the contour) that the calibrated camera sees - visibility from the rasteriser's
depth buffer (:func:`relightjax.capture.edges.visible_edge_samples`), hidden edges are not drawn -
over the photo, the detected points (green) and their reprojections (red), so a person sees at a
glance whether the model sits on the picture.
:func:`feature_edges` and :func:`vertex_reprojection_rms` are the pieces the tests reuse.
"""

from __future__ import annotations

import numpy as np

__all__ = ["report", "overlay", "feature_edges", "vertex_reprojection_rms", "refine_report"]


def feature_edges(vertices, faces, crease_deg: float = 20.0) -> np.ndarray:
    """Edges ``(E, 2, 3) float64`` (world segments) of a triangle mesh whose faces meet at more
    than ``crease_deg``, or that bound one face only: the sharp rows of
    :func:`~relightjax.capture.edges.edge_table` (vertices welded by position first: a
    flat-shaded mesh stores each face's corners apart)."""
    from .visible_edges import edge_table

    a, b, _, _, sharp = edge_table(vertices, faces, crease_deg)
    return np.stack([a[sharp], b[sharp]], 1)


def _project_segments(seg, camera, near: float, pieces: int):
    """Clip ``seg (E, 2, 3)`` to ``z_cam > near`` and project (subdivided when distorted)."""
    import cv2

    R, t = camera.R, camera.t
    a, b = seg[:, 0] @ R.T + t, seg[:, 1] @ R.T + t
    za, zb = a[:, 2], b[:, 2]
    keep = (za > near) | (zb > near)
    a, b, za, zb = a[keep], b[keep], za[keep], zb[keep]
    # move the endpoint behind the near plane onto it (a line is a line in the camera frame)
    s = np.clip((near - za) / np.where(np.abs(zb - za) > 1e-30, zb - za, 1e-30), 0.0, 1.0)
    a = np.where((za < near)[:, None], a + s[:, None] * (b - a), a)
    s = np.clip((near - zb) / np.where(np.abs(za - zb) > 1e-30, za - zb, 1e-30), 0.0, 1.0)
    b = np.where((zb < near)[:, None], b + s[:, None] * (a - b), b)
    k = pieces if camera.has_distortion else 1
    u = np.linspace(0, 1, k + 1)
    P = a[:, None] + u[None, :, None] * (b - a)[:, None]
    dist = camera.dist if camera.has_distortion else None
    px, _ = cv2.projectPoints(P.reshape(-1, 3), np.zeros(3), np.zeros(3), camera.K, dist)
    return px.reshape(len(a), k + 1, 2)


def overlay(photo_bgr: np.ndarray, mesh, camera, pixel=None, reprojected=None, *, crease_deg: float = 20.0,
            max_width: int = 2048, depth=None, hidden: bool = False) -> np.ndarray:
    """The overlay figure ``(h, w, 3) uint8`` BGR: ``photo_bgr`` (8-bit, as displayed) reduced to
    at most ``max_width`` columns, the mesh's visible feature edges in yellow, ``pixel (N, 2)``
    detected points as green circles and ``reprojected (N, 2)`` as red crosses (full-size pixel
    units). ``depth``: a depth buffer of the mesh for ``camera``
    (:func:`relightjax.capture.visible_edges.depth_buffer`; else rasterised here); ``hidden``: draw the
    hidden edges too (every feature edge, no rasterisation)."""
    import cv2

    from .visible_edges import visible_edge_samples

    H, W = photo_bgr.shape[:2]
    s = min(1.0, max_width / W)
    # an 8-bit display copy, so cv2 directly; the float photo's resampling is scene.resize_area
    img = photo_bgr if s == 1.0 else cv2.resize(photo_bgr, (round(W * s), round(H * s)), interpolation=cv2.INTER_AREA)
    img = np.ascontiguousarray(img.copy())
    thick = max(1, round(img.shape[1] / 1000))
    SH = 4  # cv2's fixed-point shift: 1/16 px end points
    rect = (0, 0, img.shape[1], img.shape[0])

    def draw(line):
        q = ((line + 0.5) * s - 0.5) * (1 << SH)
        q = np.clip(q, -(1 << 28), 1 << 28).round().astype(np.int64)
        for p0, p1 in zip(q[:-1], q[1:]):
            ok, c0, c1 = cv2.clipLine((rect[0] << SH, rect[1] << SH, rect[2] << SH, rect[3] << SH),
                                      tuple(int(x) for x in p0), tuple(int(x) for x in p1))
            if ok:
                cv2.line(img, c0, c1, (0, 230, 255), thick, cv2.LINE_AA, SH)

    if hidden:
        seg = feature_edges(mesh.vertices, mesh.faces, crease_deg)
        near = 1e-6 * max(1.0, float(np.abs(mesh.vertices).max()))
        for line in _project_segments(seg, camera, near, 16):
            draw(line)
    else:
        # samples one overlay pixel apart; consecutive visible samples of one edge are joined
        smp = visible_edge_samples(mesh, camera, step_px=1.0 / s, crease_deg=crease_deg, depth=depth)
        if len(smp.world):
            from .visible_edges import project_points

            q = project_points(smp.world, camera)
            join = smp.visible[:-1] & smp.visible[1:] & (smp.edge[:-1] == smp.edge[1:])
            for i in np.nonzero(join)[0]:
                draw(q[i:i + 2])
    r = max(3, 3 * thick)
    for pts, colour, cross in ((pixel, (60, 220, 60), False), (reprojected, (40, 40, 255), True)):
        if pts is None:
            continue
        for u, v in (np.asarray(pts).reshape(-1, 2) + 0.5) * s - 0.5:
            c = (int(round(u * (1 << SH))), int(round(v * (1 << SH))))
            if cross:
                cv2.drawMarker(img, (int(round(u)), int(round(v))), colour, cv2.MARKER_CROSS, 2 * r, thick)
            else:
                cv2.circle(img, c, r << SH, colour, thick, cv2.LINE_AA, SH)
    return img


def vertex_reprojection_rms(vertices, cam_a, cam_b, width: int, height: int) -> tuple:
    """RMS distance (pixels) between the projections of ``vertices (V, 3)`` by two cameras, over
    the vertices ``cam_b`` (the reference) sees in front of it and inside the image; returns
    ``(rms, count)``. Both cameras are :class:`relightjax.camera.Camera`-like (``K, R, t, dist``)."""
    import cv2

    V = np.asarray(vertices, np.float64)
    z = V @ cam_b.R[2] + cam_b.t[2]

    def proj(c):
        d = c.dist if getattr(c, "dist", np.zeros(0)).size else None
        return cv2.projectPoints(V, cv2.Rodrigues(c.R)[0], c.t, c.K, d)[0].reshape(-1, 2)

    pb = proj(cam_b)
    vis = (z > 0) & (pb[:, 0] > -0.5) & (pb[:, 0] < width - 0.5) & (pb[:, 1] > -0.5) & (pb[:, 1] < height - 0.5)
    if not vis.any():
        return float("nan"), 0
    pa = proj(cam_a)
    d = np.linalg.norm(pa[vis] - pb[vis], axis=1)
    return float(np.sqrt(np.mean(d ** 2))), int(vis.sum())


def report(pose, peer, detections, labels, world, pixel, intrinsics_source: str, *, photo: str, mesh: str,
           width: int, height: int, markers=None, timing=None) -> dict:
    """The JSON-ready calibration report (keys documented in docs/formats.md)."""
    import cv2

    proj = cv2.projectPoints(world, cv2.Rodrigues(pose.R)[0], pose.t, pose.K,
                             pose.dist if pose.dist.size else None)[0].reshape(-1, 2)
    pts = [{"label": lab, "pixel": [float(x) for x in p], "world": [float(x) for x in w],
            "reprojected": [round(float(x), 4) for x in q], "error_px": round(float(e), 4), "inlier": bool(i)}
           for lab, p, w, q, e, i in zip(labels, pixel, world, proj, pose.errors, pose.inliers)]
    out = {
        "photo": photo, "mesh": mesh, "image_size": [int(width), int(height)],
        "intrinsics": {"source": intrinsics_source, "focal_estimated": bool(pose.focal_estimated),
                       "K": pose.K.tolist(), "dist": pose.dist.tolist()},
        "world_to_camera": pose.world_to_camera.tolist(),
        "rms_px": round(float(pose.rms), 4),
        "max_px": round(float(pose.errors[pose.inliers].max()), 4) if pose.inliers.any() else None,
        "points_used": int(pose.inliers.sum()), "outliers": int((~pose.inliers).sum()),
        "lm_iterations": int(pose.iterations),
        "points": pts,
    }
    if detections is not None:
        out["markers"] = {"dictionary": markers.dictionary if markers is not None else None,
                          "declared": [int(i) for i in detections.declared],
                          "found": [int(i) for i in detections.found],
                          "missing": [int(i) for i in detections.declared if i not in set(detections.found)],
                          "boards": list(detections.boards)}
    if peer is not None:
        out["opencv"] = {"method": ("cv2.solvePnP + cv2.solvePnPRefineLM" if not pose.focal_estimated
                                    else "cv2.calibrateCamera (one view, focal only)"),
                         "rms_px": round(float(peer.rms), 4), "focal_px": round(float(peer.K[0, 0]), 3),
                         "world_to_camera": peer.world_to_camera.tolist()}
    if timing is not None:
        out["timing_s"] = {k: round(float(v), 4) for k, v in timing.items()}
    return out


def refine_report(mode: str, before, after, info, note) -> dict:
    """The report's ``refine`` block: the mode, and for ``edges`` how many visible edge samples
    were used, their RMS distance to the photo's edges, the points' RMS before and after, how far
    the refinement moved the edges' projections and whether it was kept (``rejected``: why not)."""
    out = {"mode": mode}
    if mode == "edges" and info is not None:
        out.update({"kept": note is None, "edge_samples": int(info.samples), "edge_samples_used": int(info.used),
                    "edge_rms_px": round(float(info.edge_rms_px), 4) if np.isfinite(info.edge_rms_px) else None,
                    "points_rms_before_px": round(float(before.rms), 4),
                    "points_rms_after_px": round(float(info.points_rms_px), 4),
                    "moved_px": round(float(info.moved_px), 4), "rounds": int(info.rounds),
                    "focal_px_before": round(float(before.K[0, 0]), 3),
                    "focal_px_after": round(float(after.K[0, 0]), 3)})
        if note is not None:
            out["rejected"] = note
    return out
