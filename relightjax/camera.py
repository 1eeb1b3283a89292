"""The calibrated camera: OpenCV pinhole with optional distortion.

Conventions (docs/formats.md): camera frame x right, y down, z forward; pixel centres at
integer coordinates, row 0 on top; ``x_cam = R @ x_world + t`` (what ``cv2.solvePnP`` returns).
Distortion follows OpenCV's model with 4, 5, 8, 12 or 14 coefficients
``(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, tx, ty]]]])``; the tilt terms ``tx, ty``
are not supported (an error).

The camera is host-side set-up data (float64 NumPy); :meth:`Camera.project` is written with
``jax.numpy`` so it can be jitted and differentiated, and :meth:`Camera.pixel_rays` inverts the
distortion of the fixed pixel grid once with ``cv2.undistortPoints`` (iterative, tight criteria).
"""

from __future__ import annotations

import dataclasses

import cv2
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .errors import SceneError


@dataclasses.dataclass(frozen=True, eq=False)
class Camera:
    """OpenCV camera. ``K (3,3)``, ``R (3,3)``, ``t (3,)``, ``dist (n,)`` float64; size in pixels."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        K = np.asarray(self.K, np.float64)
        R = np.asarray(self.R, np.float64)
        t = np.asarray(self.t, np.float64).reshape(-1)
        dist = np.asarray(self.dist, np.float64).reshape(-1)
        if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
            raise SceneError(f"camera needs K 3x3, R 3x3, t 3 (got {K.shape}, {R.shape}, {t.shape})",
                             key="camera")
        if dist.size not in (0, 4, 5, 8, 12):
            raise SceneError(f"expected 4, 5, 8 or 12 distortion coefficients, got {dist.size}",
                             key="camera.dist")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @staticmethod
    def from_world_to_camera(K, world_to_camera, width, height, dist=()) -> "Camera":
        M = np.asarray(world_to_camera, np.float64)
        return Camera(K=K, R=M[:3, :3], t=M[:3, 3], width=width, height=height, dist=dist)

    def resized(self, width: int, height: int) -> "Camera":
        """The same camera seeing the same field on a ``width x height`` sensor (the image
        resampled): per axis ``f' = f s``, ``c' = (c + 0.5) s - 0.5`` with ``s = W'/W`` (x:
        ``fx``, the skew and ``cx``) or ``H'/H`` (y: ``fy``, ``cy``), so pixel edges map onto pixel
        edges and centres stay at integer coordinates. The one rescaling rule of the package
        (benchmarks, presets, the runtime grid, the calibration overlay)."""
        W, H = int(width), int(height)
        sx, sy = W / self.width, H / self.height
        K = np.array(self.K, np.float64)
        K[0, :2] *= sx
        K[1, 1] *= sy
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return dataclasses.replace(self, K=K, width=W, height=H)

    @property
    def world_to_camera(self) -> np.ndarray:
        M = np.eye(4)
        M[:3, :3] = self.R
        M[:3, 3] = self.t
        return M

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates ``-R^T t``, shape (3,)."""
        return -self.R.T @ self.t

    @property
    def has_distortion(self) -> bool:
        return self.dist.size > 0 and bool(np.any(self.dist != 0))

    def _dist14(self) -> np.ndarray:
        d = np.zeros(14)
        d[: self.dist.size] = self.dist
        return d

    def project(self, points: Float[Array, "N 3"]) -> Float[Array, "N 2"]:
        """World points to pixel coordinates (OpenCV model, jittable, differentiable).

        Points at or behind the camera plane (z <= 0) give non-finite-free but meaningless
        coordinates; callers mask them by depth.
        """
        return self._project(jnp, points)

    def project_host(self, points) -> np.ndarray:
        """:meth:`project` in NumPy float64 on the host (the same formula; eager ``jnp`` compiled
        a dozen small programs for every new number of points)."""
        return self._project(np, np.asarray(points, np.float64))

    def _project(self, xp, points):
        dt = xp.result_type(points)
        R = xp.asarray(self.R, dt)
        t = xp.asarray(self.t, dt)
        pc = points @ R.T + t
        z = pc[..., 2]
        zs = xp.where(xp.abs(z) > 1e-30, z, 1e-30)
        x = pc[..., 0] / zs
        y = pc[..., 1] / zs
        if self.has_distortion:
            k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = (float(v) for v in self._dist14()[:12])
            r2 = x * x + y * y
            r4 = r2 * r2
            r6 = r4 * r2
            radial = (1 + k1 * r2 + k2 * r4 + k3 * r6) / (1 + k4 * r2 + k5 * r4 + k6 * r6)
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
            x, y = xd, yd
        K = self.K
        u = K[0, 0] * x + K[0, 1] * y + K[0, 2]
        v = K[1, 1] * y + K[1, 2]
        return xp.stack([u, v], axis=-1)

    def normalized_pixel_grid(self) -> np.ndarray:
        """Undistorted normalised coordinates ``(x/z, y/z)`` of every pixel centre, (H, W, 2)."""
        vv, uu = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        pix = np.stack([uu, vv], -1).reshape(-1, 1, 2)
        if self.has_distortion:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
            und = _undistort(pix, self.K, self.dist, crit)
        else:
            Kinv = np.linalg.inv(self.K)
            h = np.concatenate([pix.reshape(-1, 2), np.ones((pix.shape[0], 1))], 1) @ Kinv.T
            und = h[:, :2] / h[:, 2:3]
        return np.asarray(und, np.float64).reshape(self.height, self.width, 2)

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Primary rays through every pixel centre: origin (3,) and unit world directions (H, W, 3)."""
        xy = self.normalized_pixel_grid()
        d_cam = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], -1)
        d = d_cam @ self.R  # R^T @ d for each pixel
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return self.center, d


def _undistort(pix, K, dist, crit):
    # OpenCV 4.x names the criteria variant undistortPointsIter; 4.6+/5.x take criteria directly
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(pix, K, dist, np.eye(3), np.eye(3), crit)
    return cv2.undistortPoints(pix, K, dist, None, np.eye(3), np.eye(3), crit)


def calibrate_camera(
    object_points: np.ndarray,
    image_points: np.ndarray,
    width: int,
    height: int,
    K: np.ndarray | None = None,
    dist: np.ndarray | None = None,
) -> tuple[Camera, float]:
    """The paper's manual calibration step from 2D-3D correspondences.

    ``object_points (N, 3)`` world points, ``image_points (N, 2)`` their pixels. With ``K`` given
    the pose is solved with ``cv2.solvePnP`` (iterative, N >= 4); without it the intrinsics are
    estimated with ``cv2.calibrateCamera`` from the single view (needs non-coplanar points or
    N >= 6 and an initial guess is formed from the image size). Returns the camera and the RMS
    reprojection error in pixels.
    """
    obj = np.asarray(object_points, np.float64).reshape(-1, 3)
    img = np.asarray(image_points, np.float64).reshape(-1, 2)
    if obj.shape[0] != img.shape[0] or obj.shape[0] < 4:
        raise SceneError(f"need at least 4 matching 3D and 2D points, got {obj.shape[0]} and {img.shape[0]}",
                         key="correspondences")
    if K is not None:
        dist_ = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
        ok, rvec, tvec = cv2.solvePnP(obj, img, np.asarray(K, np.float64), dist_, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise SceneError("cv2.solvePnP found no pose for these correspondences", key="correspondences")
        K_ = np.asarray(K, np.float64)
    else:
        f0 = float(max(width, height))
        K0 = np.array([[f0, 0, (width - 1) / 2], [0, f0, (height - 1) / 2], [0, 0, 1]])
        flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_ZERO_TANGENT_DIST
                 | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3)
        if dist is None:
            dist_ = np.zeros(5)
        else:
            dist_ = np.asarray(dist, np.float64)
        _, K_, dist_, rvecs, tvecs = cv2.calibrateCamera(
            [obj.astype(np.float32)], [img.astype(np.float32)], (width, height), K0, dist_, flags=flags)
        rvec, tvec = rvecs[0], tvecs[0]
    R, _ = cv2.Rodrigues(rvec)
    cam = Camera(K=K_, R=R, t=tvec.reshape(3), width=width, height=height, dist=dist_)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K_, dist_)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, -1))))
    return cam, rms
