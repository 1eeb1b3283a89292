"""The camera refined on the mesh's visible edges against the photo's edges.

:func:`~relightjax.capture.visible_edges.visible_edge_samples` samples the mesh's visible feature
edges (:mod:`relightjax.capture.visible_edges`; its names are re-exported here).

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

from .visible_edges import (  # noqa: F401 - re-exported
    RASTER_PIXELS,
    EdgeSamples,
    depth_buffer,
    edge_table,
    project_points,
    visible_edge_samples,
)

__all__ = ["edge_table", "visible_edge_samples", "refine_on_edges", "accept", "EdgeRefinement", "RASTER_PIXELS", "project_points",
           "depth_buffer", "edge_search"]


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
    :func:`depth_buffer` for ``pose`` (else rasterised here). Returns ``(Pose, EdgeRefinement)``;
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
