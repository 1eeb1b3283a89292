"""The mesh's feature edges the camera sees, sampled along their projections.

:func:`visible_edge_samples` samples the mesh's feature edges (creases sharper than
``crease_deg``, open boundaries, and the contour where a front face meets a back face for this
camera) every few pixels and keeps the samples the camera sees: the mesh is rasterised
(:func:`relightjax.raster.rasterize`, on a copy of the camera reduced to about
``raster_pixels``) and a sample is visible when one of the four pixel centres around it sees a
surface no nearer than the sample (relative tolerance ``depth_tol``). The overlay draws these.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["RASTER_PIXELS", "EdgeSamples", "depth_buffer", "edge_table", "project_points", "visible_edge_samples"]

RASTER_PIXELS = 0.5e6  # the visibility's depth buffer: about 820x610 whatever the photo's size


def edge_table(vertices, faces, crease_deg: float = 20.0):
    """Unique (welded) edges of a triangle mesh: ``(a (E, 3), b (E, 3), n1 (E, 3), n2 (E, 3),
    sharp (E,) bool)`` with the end points, the normals of the first and of another face sharing
    the edge (``n2`` = ``n1`` for an open boundary) and whether it is a crease sharper than
    ``crease_deg`` or an open boundary. Vertices are welded by position first."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    if len(F) == 0:
        z = np.zeros((0, 3))
        return z, z, z, z, np.zeros(0, bool)
    scale = max(float(np.abs(V).max()), 1e-30)
    key = np.round(V / (scale * 1e-9)).astype(np.int64)
    _, weld = np.unique(key, axis=0, return_inverse=True)
    Fw = weld.reshape(-1)[F]
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    e = np.concatenate([Fw[:, [0, 1]], Fw[:, [1, 2]], Fw[:, [2, 0]]])
    pos = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    face = np.tile(np.arange(len(F)), 3)
    es = np.sort(e, axis=1)
    ok = es[:, 0] != es[:, 1]
    es, pos, face = es[ok], pos[ok], face[ok]
    uniq, inv, counts = np.unique(es, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    first = np.full(len(uniq), -1)
    first[inv[::-1]] = face[::-1]
    # the face whose normal is farthest from the first one's (the crease's other side)
    cosang = np.einsum("ij,ij->i", n[face], n[first[inv]])
    order = np.lexsort((cosang, inv))
    other = np.empty(len(uniq), np.int64)
    _, start = np.unique(inv[order], return_index=True)
    other[:] = face[order[start]]
    cmin = cosang[order[start]]
    sharp = (counts == 1) | (cmin < np.cos(np.radians(crease_deg)))
    _, rep = np.unique(inv, return_index=True)
    p = pos[rep]
    return V[p[:, 0]], V[p[:, 1]], n[first], np.where((counts == 1)[:, None], n[first], n[other]), sharp


def _scaled_camera(camera, max_pixels: float = None, size=None):
    """``camera`` reduced to about ``max_pixels`` (or to ``size = (w, h)``), pixel centres kept
    at integer coordinates (:meth:`~relightjax.camera.Camera.resized`); returns ``(camera, (sx, sy))``."""
    W, H = camera.width, camera.height
    if size is None:
        s = min(1.0, float(np.sqrt(max_pixels / (W * H))))
        size = (max(1, round(W * s)), max(1, round(H * s)))
    w, h = int(size[0]), int(size[1])
    if (w, h) == (W, H):
        return camera, (1.0, 1.0)
    return camera.resized(w, h), (w / W, h / H)


def depth_buffer(mesh, camera, raster_pixels: float, geom=None):
    """The mesh's depth ``(h, w) float64`` (``inf`` on background) seen by ``camera`` reduced to
    about ``raster_pixels`` pixels (never enlarged); returns ``(depth, that camera, geometry)``
    (``geom``: reuse a prepared geometry)."""
    from ..geometry import prepare_geometry
    from ..raster import rasterize

    cam_s, s = _scaled_camera(camera, raster_pixels)
    if geom is None:
        geom = prepare_geometry(mesh.vertices, mesh.faces, mesh.face_part)
    gb = rasterize(geom, cam_s)
    return np.asarray(gb.depth, np.float64), cam_s, geom


def project_points(P, camera):
    """World points ``(N, 3)`` -> pixels ``(N, 2)`` float64 through ``cv2.projectPoints`` (the camera's
    distortion included): the oracle the overlay and the edge refinement share."""
    import cv2

    d = camera.dist if camera.has_distortion else None
    return cv2.projectPoints(np.ascontiguousarray(P, np.float64).reshape(-1, 3), cv2.Rodrigues(camera.R)[0],
                             camera.t, camera.K, d)[0].reshape(-1, 2)


@dataclasses.dataclass(frozen=True)
class EdgeSamples:
    """Visible samples of the mesh's feature edges: ``world (N, 3)``, ``direction (N, 3)`` unit 3D
    edge directions, ``edge (N,)`` the edge each belongs to, ``visible (N,)`` (all True when
    returned by :func:`visible_edge_samples` with ``only_visible``), ``segments (E, 2, 3)``."""

    world: np.ndarray
    direction: np.ndarray
    edge: np.ndarray
    visible: np.ndarray
    segments: np.ndarray


def visible_edge_samples(mesh, camera, *, step_px: float = 2.0, crease_deg: float = 20.0,
                         raster_pixels: float = RASTER_PIXELS, depth_tol: float = 0.005, end_margin_px: float = 0.0,
                         max_samples: int = 200_000, geom=None, depth=None) -> EdgeSamples:
    """Samples every ``step_px`` (in the photo's pixels) along the mesh's feature edges and
    contour for ``camera``, with their visibility (see the module docstring). Samples within
    ``end_margin_px`` of an edge's end, off the image or behind the camera are dropped."""
    a, b, n1, n2, sharp = edge_table(mesh.vertices, mesh.faces, crease_deg)
    C = camera.center
    # the contour: one side faces the camera, the other away (smooth meshes' silhouettes)
    mid = 0.5 * (a + b) - C
    s1, s2 = np.einsum("ij,ij->i", n1, mid), np.einsum("ij,ij->i", n2, mid)
    keep = sharp | (np.sign(s1) != np.sign(s2))
    a, b = a[keep], b[keep]
    R, t = camera.R, camera.t
    near = 1e-6 * max(1.0, float(np.abs(mesh.vertices).max()))
    a, b = _clip_to_view(a @ R.T + t, b @ R.T + t, camera, near)
    a, b = (a - t) @ R, (b - t) @ R  # back to the world
    seg = np.stack([a, b], 1)
    if len(seg) == 0:
        z = np.zeros((0, 3))
        return EdgeSamples(z, z, np.zeros(0, np.int64), np.zeros(0, bool), seg)
    # subdivide: the projected length decides the count (16 pieces measure a distorted edge)
    u16 = np.linspace(0, 1, 17)
    P = a[:, None] + u16[None, :, None] * (b - a)[:, None]
    px = project_points(P, camera).reshape(len(a), 17, 2)
    plen = np.linalg.norm(np.diff(px, axis=1), axis=2).sum(1)
    W, H = camera.width, camera.height
    count = np.clip(np.ceil(plen / step_px), 1, None).astype(np.int64)
    total = int(count.sum())
    if total > max_samples:
        count = np.maximum(1, (count * (max_samples / total)).astype(np.int64))
    edge = np.repeat(np.arange(len(a)), count)
    off = np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
    u = (off + 0.5) / np.repeat(count, count)
    X = a[edge] + u[:, None] * (b - a)[edge]
    d = b - a
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    dirs = d[edge]
    q = project_points(X, camera)
    z = X @ R[2] + t[2]
    ends = np.minimum(u, 1 - u) * plen[edge]
    inside = ((z > near) & (q[:, 0] > 0.5) & (q[:, 0] < W - 1.5) & (q[:, 1] > 0.5) & (q[:, 1] < H - 1.5)
              & (ends >= end_margin_px))
    X, dirs, edge, q, z = X[inside], dirs[inside], edge[inside], q[inside], z[inside]
    if depth is None:
        depth, cam_s, _ = depth_buffer(mesh, camera, raster_pixels, geom)
    else:
        cam_s = _scaled_camera(camera, size=(depth.shape[1], depth.shape[0]))[0]
    qs = project_points(X, cam_s)
    h, w = depth.shape
    x0 = np.clip(np.floor(qs[:, 0]).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(qs[:, 1]).astype(np.int64), 0, h - 2)
    dmax = np.maximum.reduce([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]])
    vis = dmax >= z * (1 - depth_tol) - near
    return EdgeSamples(X, dirs, edge, vis, seg)


def _view_bounds(camera, margin: float = 0.05):
    """Bounds ``(xmin, xmax, ymin, ymax)`` of the undistorted normalised image coordinates of the
    image's border, widened by ``margin`` of their span."""
    import cv2

    W, H = camera.width, camera.height
    u = np.linspace(-0.5, W - 0.5, 33)
    v = np.linspace(-0.5, H - 0.5, 33)
    border = np.concatenate([np.c_[u, np.full_like(u, -0.5)], np.c_[u, np.full_like(u, H - 0.5)],
                             np.c_[np.full_like(v, -0.5), v], np.c_[np.full_like(v, W - 0.5), v]])
    d = camera.dist if camera.has_distortion else None
    xy = cv2.undistortPoints(border.reshape(-1, 1, 2), camera.K, d).reshape(-1, 2)
    lo, hi = xy.min(0), xy.max(0)
    pad = margin * (hi - lo)
    return lo[0] - pad[0], hi[0] + pad[0], lo[1] - pad[1], hi[1] + pad[1]


def _clip_to_view(a, b, camera, near):
    """Clip camera-frame segments ``a, b (E, 3)`` to the view frustum (the near plane and the
    four planes through the image's border, a little widened); returns the kept pieces."""
    xmin, xmax, ymin, ymax = _view_bounds(camera)
    # half-spaces n . p >= c in the camera frame
    planes = [((0, 0, 1.0), near), ((1.0, 0, -xmin), 0.0), ((-1.0, 0, xmax), 0.0),
              ((0, 1.0, -ymin), 0.0), ((0, -1.0, ymax), 0.0)]
    keep = np.ones(len(a), bool)
    for n, c0 in planes:
        n = np.asarray(n)
        da, db = a @ n - c0, b @ n - c0
        keep &= (da >= 0) | (db >= 0)
        s = np.where(np.abs(da - db) > 1e-300, da / np.where(np.abs(da - db) > 1e-300, da - db, 1.0), 0.0)
        cut = a + np.clip(s, 0, 1)[:, None] * (b - a)
        a = np.where((da < 0)[:, None], cut, a)
        b = np.where((db < 0)[:, None], cut, b)
    return a[keep], b[keep]
