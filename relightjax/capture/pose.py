"""Camera pose (and focal length) from 2D-3D correspondences, and where the intrinsics come from.

:func:`solve_pose` is the calibration: RANSAC (``cv2.solvePnPRansac``) rejects wrong
correspondences when there are more than the minimum, then Levenberg-Marquardt minimises the
reprojection error ``sum_i |project(K, R, t, X_i) - x_i|^2`` over the inliers, over the pose
``(rvec, tvec)`` and, when the intrinsics are not given, the focal length ``f = fx = fy``
(principal point at the image centre, no distortion: one view of a small board cannot separate
more). The focal length is started from a grid of fields of view (10 to 150 degrees) so no
initial guess is needed. :func:`opencv_pose` is the peer measured beside it: ``cv2.solvePnP``
+ ``cv2.solvePnPRefineLM`` (given intrinsics) or a single-view ``cv2.calibrateCamera`` with the
same constraints (focal estimated).

:func:`exif_intrinsics` reads a focal length in pixels from the photo's EXIF (``FocalLength`` x
``FocalPlaneXResolution``, or ``FocalLengthIn35mmFilm`` over the 43.27 mm full-frame
diagonal); :func:`focal_mm_intrinsics` from a focal length and sensor width in millimetres.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import NumericalError, SceneError
from .inputs import Intrinsics

__all__ = ["Pose", "solve_pose", "opencv_pose", "centred_K", "exif_intrinsics", "focal_mm_intrinsics",
           "reprojection_errors", "min_points"]

FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))


@dataclasses.dataclass(frozen=True)
class Pose:
    """A calibrated camera: ``K (3, 3)``, ``dist (n,)``, ``R (3, 3)``, ``t (3,)`` float64 (OpenCV,
    ``x_cam = R x_world + t``); ``inliers (N,) bool``; ``errors (N,)`` reprojection error of every
    correspondence (pixels); ``rms`` over the inliers; ``focal_estimated``; ``iterations`` of LM."""

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    inliers: np.ndarray
    errors: np.ndarray
    rms: float
    focal_estimated: bool
    iterations: int

    @property
    def world_to_camera(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R, self.t
        return M


def min_points(focal_known: bool) -> int:
    """Fewest correspondences a pose needs: 4 with the intrinsics known (the pose's 6 unknowns,
    and 4 for an unambiguous planar solution), 6 with the focal length estimated too."""
    return 4 if focal_known else 6


def centred_K(f: float, width: int, height: int) -> np.ndarray:
    """Intrinsics with focal ``f`` (pixels) and the principal point at the image centre
    ``((W - 1) / 2, (H - 1) / 2)`` (pixel centres at integers)."""
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def reprojection_errors(world, pixel, K, dist, R, t) -> np.ndarray:
    """``|project(X_i) - x_i|`` in pixels, ``(N,)``."""
    import cv2

    proj, _ = cv2.projectPoints(np.asarray(world, np.float64).reshape(-1, 3), cv2.Rodrigues(np.asarray(R))[0],
                                np.asarray(t, np.float64), K, _dist(dist))
    return np.linalg.norm(proj.reshape(-1, 2) - np.asarray(pixel).reshape(-1, 2), axis=1)


def _dist(dist):
    d = np.asarray(dist, np.float64).reshape(-1)
    return d if d.size else None


def _lm(world, pixel, K, dist, rvec, tvec, focal: bool, iters: int = 100):
    """Levenberg-Marquardt on the reprojection residuals over ``(rvec, tvec[, log f])`` with
    OpenCV's analytic Jacobian (``cv2.projectPoints``). ``log f`` keeps the focal step on the
    scale of the angles (LM is not scale-invariant); Marquardt's diagonal scaling does the rest."""
    import cv2

    d = _dist(dist)
    p = np.concatenate([np.ravel(rvec), np.ravel(tvec), [np.log(K[0, 0])] if focal else []]).astype(np.float64)

    def residual(p):
        Kp = K.copy()
        if focal:
            Kp[0, 0] = Kp[1, 1] = np.exp(p[6])
        proj, J = cv2.projectPoints(world, p[:3], p[3:6], Kp, d)
        r = (proj.reshape(-1, 2) - pixel).reshape(-1)
        Jp = J[:, :6]
        if focal:
            Jp = np.concatenate([Jp, ((J[:, 6] + J[:, 7]) * np.exp(p[6]))[:, None]], 1)
        return r, Jp, Kp

    r, J, Kp = residual(p)
    cost, lam, it = float(r @ r), 1e-3, 0
    for it in range(1, iters + 1):
        A = J.T @ J
        g = J.T @ r
        D = np.diag(np.maximum(np.diag(A), 1e-12))
        try:
            step = -np.linalg.solve(A + lam * D, g)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        r2, J2, K2 = residual(p + step)
        c2 = float(r2 @ r2)
        if c2 < cost:
            done = cost - c2 <= 1e-12 * cost or np.max(np.abs(step)) < 1e-12
            p, r, J, Kp, cost, lam = p + step, r2, J2, K2, c2, max(lam / 10, 1e-12)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e12:
                break
    return p[:3], p[3:6], Kp, it


def _pnp(world, pixel, K, dist):
    import cv2

    flags = cv2.SOLVEPNP_SQPNP if len(world) >= 3 else cv2.SOLVEPNP_ITERATIVE
    ok, rvec, tvec = cv2.solvePnP(world, pixel, K, _dist(dist), flags=flags)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(world, pixel, K, _dist(dist), flags=cv2.SOLVEPNP_EPNP)
    return (rvec, tvec) if ok else None


def _focal_start(world, pixel, width, height) -> list:
    """Focal lengths (pixels) to start LM from: the best few of a 10..150 degree field-of-view
    grid, each scored by the reprojection RMS of its own PnP pose."""
    import cv2

    scored = []
    for fov in np.linspace(10.0, 150.0, 29):
        f = (max(width, height) / 2) / np.tan(np.radians(fov) / 2)
        K = centred_K(f, width, height)
        sol = _pnp(world, pixel, K, ())
        if sol is None:
            continue
        e = reprojection_errors(world, pixel, K, (), cv2.Rodrigues(sol[0])[0], sol[1].ravel())
        scored.append((float(np.sqrt(np.mean(e ** 2))), f, sol))
    scored.sort(key=lambda s: s[0])
    return scored[:3]


def solve_pose(world, pixel, width: int, height: int, intrinsics: Intrinsics | None = None, *,
               ransac: bool = True, ransac_px: float | None = None) -> Pose:
    """Calibrate from ``world (N, 3)`` points seen at ``pixel (N, 2)`` in a ``width x height`` photo.

    ``intrinsics`` given: pose only; ``None``: pose and focal length (principal point at the centre,
    no distortion). ``ransac``: reject outliers with ``cv2.solvePnPRansac`` first when N exceeds
    the minimum; ``ransac_px`` its threshold (default 0.4% of the image diagonal, 5 px at 1 MP...
    8 px at 12 MP). Raises :class:`SceneError` when there are too few points or no pose fits.
    """
    import cv2

    world = np.ascontiguousarray(world, np.float64).reshape(-1, 3)
    pixel = np.ascontiguousarray(pixel, np.float64).reshape(-1, 2)
    focal = intrinsics is None
    need = min_points(not focal)
    if len(world) < need:
        raise SceneError(f"found {len(world)} correspondences but calibration "
                         f"{'with the focal length estimated' if focal else 'with known intrinsics'} "
                         f"needs at least {need}", key="points")
    thr = ransac_px if ransac_px is not None else 0.004 * float(np.hypot(width, height))
    dist = np.zeros(0) if focal else intrinsics.dist
    if focal:
        starts = _focal_start(world, pixel, width, height)
        if not starts:
            raise SceneError("no camera pose fits these correspondences (cv2.solvePnP failed at every "
                             "focal length)", key="points")
        K0, (rvec, tvec) = centred_K(starts[0][1], width, height), starts[0][2]
    else:
        K0 = intrinsics.K
        sol = _pnp(world, pixel, K0, dist)
        if sol is None:
            raise SceneError("no camera pose fits these correspondences (cv2.solvePnP failed)", key="points")
        rvec, tvec = sol
    inl = np.ones(len(world), bool)
    if ransac and len(world) > need:
        ok, rv, tv, idx = cv2.solvePnPRansac(world, pixel, K0, _dist(dist), rvec.copy(), tvec.copy(),
                                             useExtrinsicGuess=True, iterationsCount=300,
                                             reprojectionError=float(thr), confidence=0.999,
                                             flags=cv2.SOLVEPNP_SQPNP)
        if ok and idx is not None and len(idx) >= need:
            inl = np.zeros(len(world), bool)
            inl[np.asarray(idx).reshape(-1)] = True
            if not focal:
                rvec, tvec = rv, tv
    candidates = [(rvec, tvec, K0)]
    if focal:
        candidates += [(s[2][0], s[2][1], centred_K(s[1], width, height)) for s in starts[1:]]
    best = None
    inl0 = inl
    for rv, tv, K in candidates:
        inl = inl0.copy()
        for _ in range(4):  # LM on the inliers, then again on the inliers of that pose
            rv, tv, K, it = _lm(world[inl], pixel[inl], K, dist, rv, tv, focal)
            e = reprojection_errors(world, pixel, K, dist, cv2.Rodrigues(rv)[0], tv)
            if not ransac:
                break
            # RANSAC's fixed threshold suits mis-clicks; a corner detected a few pixels off among
            # corners good to 0.1 px is caught by the residuals' own scale (Rayleigh median 1.18 sigma)
            sigma = float(np.median(e[inl])) / 1.1774
            new = e < min(thr, max(6.0 * sigma, 1.0))
            if new.sum() < max(need, int(np.ceil(0.8 * inl0.sum()))) or np.array_equal(new, inl):
                break
            inl = new
        rms = float(np.sqrt(np.mean(e[inl] ** 2)))
        if best is None or rms < best[0]:
            best = (rms, rv, tv, K, e, inl.copy(), it)
    rms, rvec, tvec, K, e, inl, it = best
    if not np.isfinite(rms) or K[0, 0] <= 0:
        raise NumericalError(f"the pose refinement diverged (RMS {rms})")
    R = cv2.Rodrigues(rvec)[0]
    return Pose(K, np.asarray(dist, np.float64), R, np.ravel(tvec), inl, e, rms, focal, it)


def opencv_pose(world, pixel, width: int, height: int, intrinsics: Intrinsics | None = None) -> Pose:
    """OpenCV's own answer on the same correspondences (the peer of :func:`solve_pose`):
    ``cv2.solvePnP`` (iterative) + ``cv2.solvePnPRefineLM`` with the intrinsics given, or
    ``cv2.calibrateCamera`` on the one view (focal only: principal point fixed at the centre,
    aspect 1, no distortion, started at ``f = max(W, H)``) without them. No outlier rejection."""
    import cv2

    world = np.ascontiguousarray(world, np.float64).reshape(-1, 3)
    pixel = np.ascontiguousarray(pixel, np.float64).reshape(-1, 2)
    if intrinsics is not None:
        K, dist = intrinsics.K, intrinsics.dist
        ok, rvec, tvec = cv2.solvePnP(world, pixel, K, _dist(dist), flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise NumericalError("cv2.solvePnP failed")
        rvec, tvec = cv2.solvePnPRefineLM(world, pixel, K, _dist(dist), rvec, tvec)
    else:
        dist = np.zeros(0)
        K0 = centred_K(float(max(width, height)), width, height)
        flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_ASPECT_RATIO
                 | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
        _, K, _, rvecs, tvecs = cv2.calibrateCamera([world.astype(np.float32)], [pixel.astype(np.float32)],
                                                    (width, height), K0, np.zeros(5), flags=flags)
        rvec, tvec = rvecs[0], tvecs[0]
    R = cv2.Rodrigues(rvec)[0]
    e = reprojection_errors(world, pixel, K, dist, R, tvec.ravel())
    return Pose(np.asarray(K, np.float64), np.asarray(dist, np.float64), R, tvec.ravel(), np.ones(len(world), bool),
                e, float(np.sqrt(np.mean(e ** 2))), intrinsics is None, 0)


def focal_mm_intrinsics(focal_mm: float, sensor_width_mm: float, width: int, height: int) -> Intrinsics:
    """``f = focal_mm / sensor_width_mm * width`` pixels, principal point at the centre."""
    if not (np.isfinite(focal_mm) and focal_mm > 0):
        raise SceneError(f"expected a positive focal length in mm, got {focal_mm:g}", key="--focal-mm")
    if not (np.isfinite(sensor_width_mm) and sensor_width_mm > 0):
        raise SceneError(f"expected a positive sensor width in mm, got {sensor_width_mm:g}", key="--sensor-width-mm")
    f = focal_mm / sensor_width_mm * width
    return Intrinsics(centred_K(f, width, height), width, height, np.zeros(0),
                      f"focal length {focal_mm:g} mm on a {sensor_width_mm:g} mm wide sensor")


def exif_intrinsics(path, width: int, height: int) -> Intrinsics | None:
    """Intrinsics from the photo's EXIF, or None when it does not say (principal point at the
    centre). ``FocalLength`` (mm) x ``FocalPlaneXResolution`` (pixels per unit of
    ``FocalPlaneResolutionUnit``, rescaled from ``PixelXDimension`` to this image's width when the
    camera wrote it) first; else ``FocalLengthIn35mmFilm`` over the 43.27 mm full-frame diagonal
    (the CIPA definition) times this image's diagonal in pixels."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        oiio.geterror()
        return None
    try:
        spec = inp.spec()
        get = lambda name: spec.getattribute(name)  # noqa: E731
        f_mm, xres, unit = get("Exif:FocalLength"), get("Exif:FocalPlaneXResolution"), get("Exif:FocalPlaneResolutionUnit")
        f35, pxdim = get("Exif:FocalLengthIn35mmFilm"), get("Exif:PixelXDimension")
        orient = int(spec.get_int_attribute("Orientation", 1))
    finally:
        inp.close()
    stored_w = height if orient in (5, 6, 7, 8) else width  # EXIF describes the stored image
    mm_per_unit = {2: 25.4, 3: 10.0, 4: 1.0}.get(int(unit) if unit else 2, 25.4)
    if f_mm and xres and float(f_mm) > 0 and float(xres) > 0:
        px_per_mm = float(xres) / mm_per_unit
        if pxdim and int(pxdim) > 0:
            px_per_mm *= stored_w / int(pxdim)
        f = float(f_mm) * px_per_mm
        return Intrinsics(centred_K(f, width, height), width, height, np.zeros(0),
                          f"EXIF FocalLength {float(f_mm):g} mm x FocalPlaneXResolution")
    if f35 and float(f35) > 0:
        f = float(f35) / FULL_FRAME_DIAGONAL_MM * float(np.hypot(width, height))
        return Intrinsics(centred_K(f, width, height), width, height, np.zeros(0),
                          f"EXIF FocalLengthIn35mmFilm {float(f35):g} mm")
    return None
