"""Camera: our OpenCV model agrees with cv2.projectPoints; calibration recovers a pose."""

import cv2
import numpy as np
import pytest

from relightjax.camera import Camera, calibrate_camera
from scenes import look_at_camera

DISTORTIONS = [(), (0.08, -0.05, 0.001, -0.0015, 0.01), (0.1, -0.02, 0.0005, 0.0003, 0.0, 0.01, 0.002, 0.0005)]


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_project_matches_opencv(dist):
    # non-square image, off-centre principal point, fx != fy
    cam = look_at_camera([5, -4, 3], [0, 0, 0.5], 640, 360, 520.0, fy=515.0, cx=301.7, cy=201.3, dist=dist)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, size=(2000, 3))
    ours = np.asarray(cam.project(pts.astype(np.float32)))
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, cam.K, cam.dist if cam.dist.size else None)
    err = np.linalg.norm(ours - ref.reshape(-1, 2), axis=1)
    assert err.max() < 0.01
    # the host-side NumPy projection (float64): the same model, to OpenCV's own rounding
    host = cam.project_host(pts)
    assert host.dtype == np.float64
    assert np.linalg.norm(host - ref.reshape(-1, 2), axis=1).max() < 1e-6


@pytest.mark.parametrize("dist", DISTORTIONS)
def test_pixel_rays_reproject_to_pixel_centres(dist):
    cam = look_at_camera([5, -4, 3], [0, 0, 0.5], 96, 64, 80.0, fy=78.0, cx=40.2, cy=35.9, dist=dist)
    o, d = cam.pixel_rays()
    pts = o + 3.0 * d.reshape(-1, 3)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(pts, rvec, cam.t, cam.K, cam.dist if cam.dist.size else None)
    vv, uu = np.mgrid[0:64, 0:96]
    err = np.linalg.norm(ref.reshape(-1, 2) - np.stack([uu, vv], -1).reshape(-1, 2), axis=1)
    assert err.max() < 0.01


def test_resized_camera_maps_pixel_edges_onto_pixel_edges():
    """A sensor resampled to W' x H' sees the same field: every world point lands at
    ``(u + 0.5) W'/W - 0.5`` (and likewise in v) on the resized camera, per axis, also when the
    two axes scale differently (rounding) and fx != fy, with the skew and distortion kept."""
    cam = look_at_camera([5, -4, 3], [0, 0, 0.5], 640, 360, 520.0, fy=515.0, cx=301.7, cy=201.3,
                         dist=DISTORTIONS[1])
    cam = Camera(K=cam.K + np.array([[0, 0.7, 0], [0, 0, 0], [0, 0, 0]]), R=cam.R, t=cam.t, width=640, height=360,
                 dist=cam.dist)
    pts = np.random.default_rng(2).uniform(-2, 2, size=(500, 3))
    rvec, _ = cv2.Rodrigues(cam.R)
    for W, H in ((320, 180), (211, 119), (1280, 721)):
        small = cam.resized(W, H)
        assert (small.width, small.height) == (W, H)
        a = cv2.projectPoints(pts, rvec, cam.t, cam.K, cam.dist)[0].reshape(-1, 2)
        b = cv2.projectPoints(pts, rvec, small.t, small.K, small.dist)[0].reshape(-1, 2)
        np.testing.assert_allclose(b, (a + 0.5) * [W / 640, H / 360] - 0.5, atol=1e-6)


def test_calibrate_from_correspondences_recovers_pose():
    cam = look_at_camera([4, -3, 2.5], [0, 0, 0.3], 800, 600, 700.0, cx=410.0, cy=290.0)
    rng = np.random.default_rng(1)
    obj = rng.uniform(-1, 1, size=(12, 3))
    rvec, _ = cv2.Rodrigues(cam.R)
    img, _ = cv2.projectPoints(obj, rvec, cam.t, cam.K, None)
    est, rms = calibrate_camera(obj, img.reshape(-1, 2), 800, 600, K=cam.K)
    assert rms < 1e-6
    np.testing.assert_allclose(est.R, cam.R, atol=1e-7)
    np.testing.assert_allclose(est.t, cam.t, atol=1e-6)
    # without K: intrinsics estimated from one non-coplanar view (fixed aspect, no distortion)
    est2, rms2 = calibrate_camera(obj, img.reshape(-1, 2), 800, 600)
    assert rms2 < 0.05
    np.testing.assert_allclose(est2.K[0, 0], 700.0, rtol=1e-3)


def test_camera_rejects_bad_shapes():
    from relightjax.errors import SceneError

    with pytest.raises(SceneError):
        Camera(K=np.eye(3), R=np.eye(3), t=np.zeros(2), width=4, height=4)
