"""The mesh's visible edges, and the camera refined on them against the photo's edges.

:func:`visible_edge_samples` samples the mesh's feature edges (creases sharper than
``crease_deg``, open boundaries, and the contour where a front face meets a back face for this
camera) every few pixels and keeps the samples the camera sees: the mesh is rasterised
(:func:`relightjax.raster.rasterize`, on a copy of the camera reduced to about
``raster_pixels``) and a sample is visible when one of the four pixel centres around it sees a
surface no nearer than the sample (relative tolerance ``depth_tol``). The overlay draws these.

:func:`refine_on_edges` refines a marker pose (and the focal length, when it was estimated) on
those edges, model-based tracking style (RAPiD / moving edges): each visible sample is projected,
the photo's intensity profile is read along the projected edge's normal (bicubic, a quarter-pixel
step, within ``radius`` pixels, smoothed by a 0.6 px Gaussian), and the photo's edge is where that
profile's derivative peaks (sub-pixel, by a parabola; a peak weaker than 4 grey levels per pixel,
not 1.5 times the profile's next peak, or against its edge's majority polarity is dropped). Gauss-Newton /
Levenberg-Marquardt then minimises

    sum_i rho(n_i . (project(X_i) - e_i)) / s_e^2 + sum_j |project(M_j) - m_j|^2 / s_m^2

over ``(rvec, tvec[, log f])``: the edge samples' point-to-line distances to the photo's edge
points (Tukey's biweight ``rho`` at 4.685 robust sigmas) and the marker correspondences as the
prior (``s_m`` their RMS, at least 0.05 px). The edges are searched again from each new pose,
with a shrinking radius, until the pose moves less than a hundredth of a pixel. :func:`accept`
decides whether the result is kept (the points must still fit it).

On the ChArUco courtyard (tests/test_capture_edges.py) this brings the mesh's vertices from
0.27-0.88 px (clean) and up to 2.4 px (noise + JPEG q70, focal estimated) from the true camera's
projections with the markers alone to 0.02-0.06 px.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["edge_table", "visible_edge_samples", "refine_on_edges", "accept", "EdgeRefinement", "RASTER_PIXELS", "project_points"]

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


def _depth_buffer(mesh, camera, raster_pixels: float, geom=None):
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
        depth, cam_s, _ = _depth_buffer(mesh, camera, raster_pixels, geom)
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


def _normals(X, dirs, camera):
    """Projected points ``(N, 2)`` and unit image normals ``(N, 2)`` of the edges through ``X``."""
    f = 1e-3 * np.maximum(X @ camera.R[2] + camera.t[2], 1e-9)  # a millimetre at a metre
    p = project_points(X, camera)
    p2 = project_points(X + dirs * f[:, None], camera)
    tg = p2 - p
    tg /= np.maximum(np.linalg.norm(tg, axis=1, keepdims=True), 1e-300)
    return p, np.stack([-tg[:, 1], tg[:, 0]], 1)


def edge_search(gray, pts, normals, radius: float, step: float = 0.25, smooth_px: float = 0.6,
                distinct: float = 1.5):
    """The photo's edge along each normal: ``(offset (N,), strength (N,), sign (N,), ok (N,))``,
    ``offset`` in pixels along ``normals`` from ``pts`` (the derivative's peak, sub-pixel),
    ``strength`` the derivative's magnitude there (grey levels per pixel), ``sign`` its polarity,
    ``ok`` where a peak was found inside the radius that is ``distinct`` times the next one."""
    import cv2

    k = int(np.ceil(radius / step))
    pad = int(np.ceil(3 * smooth_px / step)) + 1
    offs = np.arange(-k - pad, k + pad + 1) * step
    c = pts[:, None, :] + offs[None, :, None] * normals[:, None, :]
    prof = cv2.remap(gray, c[..., 0].astype(np.float32), c[..., 1].astype(np.float32), cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    if smooth_px > 0:
        sg = smooth_px / step
        kk = np.arange(-int(np.ceil(3 * sg)), int(np.ceil(3 * sg)) + 1)
        ker = np.exp(-0.5 * (kk / sg) ** 2)
        ker /= ker.sum()
        prof = cv2.filter2D(prof, -1, ker[None, :], borderType=cv2.BORDER_REPLICATE)
    g = (prof[:, 2:] - prof[:, :-2]) / (2 * step)  # offs[1:-1]
    g = g[:, pad - 1:pad - 1 + 2 * k + 1]  # offsets -k..k
    a = np.abs(g)
    i = np.argmax(a, axis=1)
    rows = np.arange(len(a))
    peak = a[rows, i]
    # the next strongest local maximum at least a pixel away
    far = np.abs(np.arange(a.shape[1])[None, :] - i[:, None]) * step >= 1.0
    locmax = np.zeros_like(a, bool)
    locmax[:, 1:-1] = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] >= a[:, 2:])
    second = np.where(far & locmax, a, 0.0).max(1)
    inner = (i > 0) & (i < a.shape[1] - 1)
    il, ir = np.clip(i - 1, 0, a.shape[1] - 1), np.clip(i + 1, 0, a.shape[1] - 1)
    ym, y0, yp = a[rows, il], peak, a[rows, ir]
    den = ym - 2 * y0 + yp
    delta = np.where(inner & (den < 0), 0.5 * (ym - yp) / np.where(den < 0, den, -1.0), 0.0)
    offset = (i - k + np.clip(delta, -0.5, 0.5)) * step
    ok = inner & (peak > distinct * second) & (peak > 0)
    return offset, peak, np.sign(g[rows, i]), ok


@dataclasses.dataclass(frozen=True)
class EdgeRefinement:
    """What :func:`refine_on_edges` did: ``samples`` visible edge samples, ``used`` how many
    carried weight at the end, ``edge_rms_px`` their robust RMS distance to the photo's edges,
    ``points_rms_px`` the markers' reprojection RMS after, ``sigma_points_px`` the prior's
    scale, ``rounds`` of edge search, ``moved_px`` how far the refinement moved the vertices'
    projections (RMS over the sampled edge points) from the marker pose."""

    samples: int
    used: int
    edge_rms_px: float
    points_rms_px: float
    sigma_points_px: float
    rounds: int
    moved_px: float


def _residuals(theta, K0, dist, focal, X_e, N_e, E_e, X_m, x_m):
    import cv2

    K = K0.copy()
    if focal:
        K[0, 0] = K[1, 1] = np.exp(theta[6])
    out_r, out_J = [], []
    for X, extra in ((X_e, "edge"), (X_m, "pts")):
        if len(X) == 0:
            out_r.append(np.zeros(0))
            out_J.append(np.zeros((0, 7 if focal else 6)))
            continue
        proj, J = cv2.projectPoints(X, theta[:3], theta[3:6], K, dist)
        proj = proj.reshape(-1, 2)
        Jp = J[:, :6]
        if focal:
            Jp = np.concatenate([Jp, ((J[:, 6] + J[:, 7]) * np.exp(theta[6]))[:, None]], 1)
        if extra == "edge":
            Jp = Jp.reshape(-1, 2, Jp.shape[1])
            out_r.append(np.einsum("ij,ij->i", proj - E_e, N_e))
            out_J.append(np.einsum("ij,ijk->ik", N_e, Jp))
        else:
            out_r.append((proj - x_m).reshape(-1))
            out_J.append(Jp)
    return out_r, out_J, K


def refine_on_edges(photo_gray, mesh, pose, world, pixel, *, focal: bool | None = None,
                    radius: float | None = None, step_px: float | None = None, rounds: int = 8,
                    crease_deg: float = 20.0, raster_pixels: float = RASTER_PIXELS, min_strength: float = 4.0,
                    max_samples: int = 20_000, geom=None, depth=None):
    """Refine ``pose`` (a :class:`~relightjax.capture.pose.Pose` from the marker points ``world``,
    ``pixel``) on the mesh's visible edges against ``photo_gray (H, W) uint8``; the focal length
    too when ``focal`` (default: when ``pose.focal_estimated``). ``radius``: the first edge
    search's reach (default 4 px per 1280 px of the photo's larger side, at least 4); ``step_px``
    the samples' spacing (default 2 px per 1280 px); ``depth``: a depth buffer from
    :func:`_depth_buffer` for ``pose`` (else rasterised here). Returns ``(Pose, EdgeRefinement)``;
    the returned pose's ``errors`` / ``rms`` are the marker points' reprojection errors with it."""
    import cv2

    from ..camera import Camera
    from .pose import Pose, reprojection_errors

    focal = pose.focal_estimated if focal is None else focal
    gray = np.ascontiguousarray(photo_gray, np.float32)
    H, W = gray.shape
    size = max(1.0, max(W, H) / 1280)
    radius = 4.0 * size if radius is None else float(radius)
    step_px = 2.0 * size if step_px is None else float(step_px)
    dist = pose.dist if pose.dist.size else None
    inl = pose.inliers
    X_m = np.ascontiguousarray(np.asarray(world, np.float64)[inl])
    x_m = np.asarray(pixel, np.float64)[inl]
    dof = 7 if focal else 6
    sig_m = max(float(pose.rms) * np.sqrt(2 * len(X_m) / max(2 * len(X_m) - dof, 1)), 0.05)
    theta = np.concatenate([cv2.Rodrigues(pose.R)[0].ravel(), pose.t, [np.log(pose.K[0, 0])] if focal else []])
    K0 = pose.K.copy()
    cam = Camera(K=pose.K, R=pose.R, t=pose.t, width=W, height=H, dist=pose.dist)
    samp = visible_edge_samples(mesh, cam, step_px=step_px, crease_deg=crease_deg, raster_pixels=raster_pixels,
                                end_margin_px=3.0 * size, max_samples=4 * max_samples, geom=geom, depth=depth)
    X_all, D_all, edge_all = samp.world[samp.visible], samp.direction[samp.visible], samp.edge[samp.visible]
    if len(X_all) > max_samples:  # evenly thinned
        pick = np.linspace(0, len(X_all) - 1, max_samples).round().astype(np.int64)
        X_all, D_all, edge_all = X_all[pick], D_all[pick], edge_all[pick]
    if len(X_all) == 0:
        return pose, EdgeRefinement(0, 0, float("nan"), float(pose.rms), sig_m, 0, 0.0)
    p_start = _normals(X_all, D_all, cam)[0]
    r_now = float(radius)
    used, e_rms, done_rounds = 0, float("nan"), 0
    for rnd in range(rounds):
        done_rounds = rnd + 1
        K = K0.copy()
        if focal:
            K[0, 0] = K[1, 1] = np.exp(theta[6])
        cam = Camera(K=K, R=cv2.Rodrigues(theta[:3])[0], t=theta[3:6], width=W, height=H, dist=pose.dist)
        p, nrm = _normals(X_all, D_all, cam)
        off, strength, sign, ok = edge_search(gray, p, nrm, r_now)
        ok &= strength >= min_strength
        # polarity: each edge's majority (weighted by strength); samples against it are texture
        if ok.any():
            pol = np.zeros(edge_all.max() + 1)
            np.add.at(pol, edge_all[ok], sign[ok] * strength[ok])
            ok &= sign == np.sign(pol[edge_all])
        if ok.sum() < 10:
            break
        X_e, N_e, E_e = X_all[ok], nrm[ok], p[ok] + off[ok, None] * nrm[ok]
        theta_old = theta.copy()
        lam = 1e-3
        for _ in range(15):
            (r_e, r_m), (J_e, J_m), _ = _residuals(theta, K0, dist, focal, X_e, N_e, E_e, X_m, x_m)
            s_e = max(1.4826 * float(np.median(np.abs(r_e))), 0.05)
            c = 4.685 * s_e
            w_e = np.where(np.abs(r_e) < c, (1 - (r_e / c) ** 2) ** 2, 0.0)
            A = (J_e.T * (w_e / s_e ** 2)) @ J_e + J_m.T @ J_m / sig_m ** 2
            g = (J_e.T * (w_e / s_e ** 2)) @ r_e + J_m.T @ r_m / sig_m ** 2

            def cost(rr_e, rr_m):
                rho = np.where(np.abs(rr_e) < c, (c ** 2 / 6) * (1 - (1 - (rr_e / c) ** 2) ** 3), c ** 2 / 6)
                return float(np.sum(rho)) / s_e ** 2 + float(rr_m @ rr_m) / sig_m ** 2

            c0 = cost(r_e, r_m)
            D = np.diag(np.maximum(np.diag(A), 1e-12))
            improved = False
            for _ in range(10):
                step = -np.linalg.solve(A + lam * D, g)
                (r2e, r2m), _, _ = _residuals(theta + step, K0, dist, focal, X_e, N_e, E_e, X_m, x_m)
                if cost(r2e, r2m) < c0:
                    theta, lam, improved = theta + step, max(lam / 10, 1e-9), True
                    break
                lam *= 10
            if not improved or np.max(np.abs(step)) < 1e-10:
                break
        used = int(np.sum(w_e > 0))
        e_rms = float(np.sqrt(np.sum(w_e * r_e ** 2) / max(np.sum(w_e), 1e-12)))
        K = K0.copy()
        if focal:
            K[0, 0] = K[1, 1] = np.exp(theta[6])
        pa = project_points(X_all, Camera(K=K, R=cv2.Rodrigues(theta[:3])[0], t=theta[3:6], width=W, height=H,
                                    dist=pose.dist))
        Ko = K0.copy()
        if focal:
            Ko[0, 0] = Ko[1, 1] = np.exp(theta_old[6])
        pb = project_points(X_all, Camera(K=Ko, R=cv2.Rodrigues(theta_old[:3])[0], t=theta_old[3:6], width=W, height=H,
                                    dist=pose.dist))
        moved = float(np.sqrt(np.mean(np.sum((pa - pb) ** 2, 1))))
        r_now = max(1.5 * size, min(r_now, 3.0 * s_e + 4 * moved))
        if moved < 0.01:
            break
    K = K0.copy()
    if focal:
        K[0, 0] = K[1, 1] = np.exp(theta[6])
    R = cv2.Rodrigues(theta[:3])[0]
    tv = theta[3:6].copy()
    e = reprojection_errors(world, pixel, K, pose.dist, R, tv)
    rms = float(np.sqrt(np.mean(e[inl] ** 2)))
    p_end = project_points(X_all, Camera(K=K, R=R, t=tv, width=W, height=H, dist=pose.dist))
    info = EdgeRefinement(int(len(X_all)), used, e_rms, rms, sig_m, done_rounds,
                          float(np.sqrt(np.mean(np.sum((p_end - p_start) ** 2, 1)))) if len(X_all) else 0.0)
    return Pose(K, pose.dist, R, tv, inl, e, rms, pose.focal_estimated, pose.iterations), info


def accept(before, after, info: EdgeRefinement, min_used: int = 50) -> str | None:
    """Why the edge refinement ``after`` of ``before`` is not kept (one sentence), or None: too few
    edge samples found their edge in the photo (``min_used``), or the marker points no longer fit:
    their mean squared error grew by more than four times the prior's variance
    (``rms_after^2 > rms_before^2 + 4 s_m^2``, two prior sigmas per point), which is what a mesh
    off the markers' frame by a pixel or two does (the edges pull the camera onto the mesh)."""
    if info.used < min_used:
        return (f"only {info.used} of {info.samples} visible mesh-edge samples found an edge in the photo "
                f"(at least {min_used} needed); the points' pose is kept")
    bound = float(np.sqrt(before.rms ** 2 + 4 * info.sigma_points_px ** 2))
    if not np.isfinite(after.rms) or after.rms > bound:
        return (f"the mesh's edges and the points disagree (on the edges the points' RMS reprojection error "
                f"rises from {before.rms:.3f} to {after.rms:.3f} px, above {bound:.3f}: is the mesh in the "
                f"markers' frame?); the points' pose is kept")
    return None
