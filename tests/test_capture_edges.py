"""``relightjax calibrate --refine edges`` (relightjax.capture.edges): the camera refined on the
mesh's visible edges against the photo's, on the path-traced ChArUco courtyard
(tests/data/capture/charuco_courtyard.webp, the true camera rebuilt from
reference.scenes.charuco_courtyard), and the overlay drawing only the edges the camera sees.

The measure is tests/test_capture.py's: the mesh's vertices the true camera sees, reprojected
with the calibrated camera against the true camera's, RMS in pixels.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml

cv2 = pytest.importorskip("cv2")

from relightjax.camera import Camera  # noqa: E402
from relightjax.capture import edges, inputs, markers, pose, report  # noqa: E402
from relightjax.cli import main  # noqa: E402
from relightjax.mesh import Mesh, load_mesh  # noqa: E402
from relightjax.reference import mitsuba as rm  # noqa: E402
from relightjax.reference import scenes  # noqa: E402

DATA = os.path.join(os.path.dirname(__file__), "data", "capture")


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    out = tmp_path_factory.mktemp("charuco_edges")
    desc, mk = scenes.charuco_courtyard()
    rm.write_glb(desc.parts, out / "scene.glb")
    bgr = cv2.imread(os.path.join(DATA, "charuco_courtyard.webp"), cv2.IMREAD_COLOR)
    cv2.imwrite(str(out / "photo.png"), bgr)
    specs = {"markers": mk, "board": {"dictionary": mk["dictionary"], "boards": mk["boards"]}}
    for name, spec in specs.items():
        with open(out / f"{name}.yaml", "w") as f:
            yaml.safe_dump(spec, f, sort_keys=False, default_flow_style=None)
    c = desc.camera
    true = Camera.from_world_to_camera(c.K(), c.world_to_camera(), c.width, c.height)
    V = np.concatenate([np.asarray(p.mesh.vertices) for p in desc.parts])
    return {"dir": out, "bgr": bgr, "true": true, "V": V, "mesh": load_mesh(out / "scene.glb"),
            "K": inputs.Intrinsics(c.K(), c.width, c.height, np.zeros(0), "true")}


def _vertex_rms(gt, p) -> float:
    rms, n = report.vertex_reprojection_rms(gt["V"], p, gt["true"], gt["true"].width, gt["true"].height)
    assert n > 50
    return rms


def _jpeg_noisy(bgr, sigma=3.0, quality=70, seed=0):
    rng = np.random.default_rng(seed)
    noisy = np.clip(bgr.astype(np.float64) + rng.normal(0, sigma, bgr.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def _refine(gt, bgr, spec_file, known, mesh=None):
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    det = markers.detect(gray, inputs.load_markers(gt["dir"] / spec_file))
    intr = gt["K"] if known else None
    ours = pose.solve_pose(det.world, det.pixel, 1024, 768, intr)
    peer = pose.opencv_pose(det.world, det.pixel, 1024, 768, intr)
    ref, info = edges.refine_on_edges(gray, gt["mesh"] if mesh is None else mesh, ours, det.world, det.pixel)
    return ours, peer, ref, info


# (spec, intrinsics known, noisy): measured vertex RMS with the edges 0.015-0.06 px in every case,
# against 0.27-0.88 px clean and up to 2.4 px (8.8 px OpenCV) under noise + JPEG from the points alone
CASES = [("board.yaml", True, False), ("board.yaml", False, False), ("markers.yaml", True, False),
         ("markers.yaml", False, False), ("board.yaml", True, True), ("board.yaml", False, True)]


@pytest.mark.parametrize("spec_file,known,noisy", CASES)
def test_edges_beat_the_points_and_opencv(gt, spec_file, known, noisy):
    bgr = _jpeg_noisy(gt["bgr"]) if noisy else gt["bgr"]
    ours, peer, ref, info = _refine(gt, bgr, spec_file, known)
    assert edges.accept(ours, ref, info) is None, info
    e_pts, e_cv, e_edge = _vertex_rms(gt, ours), _vertex_rms(gt, peer), _vertex_rms(gt, ref)
    assert info.used > 1000 and info.edge_rms_px < 0.3, info
    # the targets are 0.5 px (given) / 1 px (estimated), twice that under noise + JPEG
    assert e_edge < 0.15, (e_edge, e_pts, e_cv)
    assert e_edge < 0.5 * min(e_pts, e_cv), (e_edge, e_pts, e_cv)
    if not known:
        assert abs(ref.K[0, 0] / gt["true"].K[0, 0] - 1) < 0.003, ref.K[0, 0]
        assert ref.K[0, 2] == ours.K[0, 2] and ref.K[1, 2] == ours.K[1, 2]
    else:
        assert np.array_equal(ref.K, gt["K"].K)


def test_a_mesh_off_the_markers_frame_is_not_followed(gt):
    # the mesh 2 cm (about 2 px) off the frame the markers are declared in: the edges would pull
    # the camera onto the mesh; the points' fit says they disagree and the points' pose is kept
    m = gt["mesh"]
    shifted = Mesh(m.vertices + [0.02, 0.01, 0.0], m.faces, m.face_part, m.part_names)
    ours, _, ref, info = _refine(gt, gt["bgr"], "board.yaml", True, mesh=shifted)
    note = edges.accept(ours, ref, info)
    assert note is not None and "disagree" in note, note


def test_a_photo_without_edges_keeps_the_points_pose(gt):
    gray = cv2.GaussianBlur(cv2.cvtColor(gt["bgr"], cv2.COLOR_BGR2GRAY), (0, 0), 20)
    det = markers.detect(cv2.cvtColor(gt["bgr"], cv2.COLOR_BGR2GRAY), inputs.load_markers(gt["dir"] / "board.yaml"))
    ours = pose.solve_pose(det.world, det.pixel, 1024, 768, gt["K"])
    ref, info = edges.refine_on_edges(gray, gt["mesh"], ours, det.world, det.pixel)
    assert info.used < 50 and "found an edge" in edges.accept(ours, ref, info)


def test_edge_search_finds_a_blurred_step_to_three_hundredths():
    # a vertical step at x = 40.3 blurred by sigma 0.7 px: the derivative's peak is the edge (bicubic
    # profiles leave a bias of at most 0.025 px that changes sign with the sub-pixel phase)
    x = np.arange(96, dtype=np.float64)
    from math import erf

    col = np.array([40.0 + 150.0 * 0.5 * (1 + erf((xi - 40.3) / (0.7 * np.sqrt(2)))) for xi in x])
    img = np.tile(col, (32, 1)).astype(np.float32)
    pts = np.array([[38.0, 10.0], [42.5, 20.0]])
    nrm = np.array([[1.0, 0.0], [-1.0, 0.0]])
    off, strength, sign, ok = edges.edge_search(img, pts, nrm, 4.0)
    assert ok.all() and np.allclose(pts[:, 0] + off * nrm[:, 0], 40.3, atol=0.03), off
    assert sign.tolist() == [1.0, -1.0] and np.all(strength > 50)


def test_visible_samples_drop_hidden_edges(gt):
    true = gt["true"]
    s = edges.visible_edge_samples(gt["mesh"], true)
    assert 1000 < s.visible.sum() < len(s.visible)
    # the back vertical edge of the pillar (x = -1.8, y = 1.8) is hidden by the pillar itself;
    # its front vertical edge (x = -1.4, y = 1.4) is seen
    def on(x, y):
        w = s.world
        return (np.abs(w[:, 0] - x) < 1e-6) & (np.abs(w[:, 1] - y) < 1e-6) & (w[:, 2] > 0.1) & (w[:, 2] < 1.9)

    assert on(-1.8, 1.8).sum() > 20 and not s.visible[on(-1.8, 1.8)].any()
    assert on(-1.4, 1.4).sum() > 20 and s.visible[on(-1.4, 1.4)].all()


def test_overlay_draws_only_the_visible_edges(gt):
    true = gt["true"]
    black = np.zeros_like(gt["bgr"])
    s = edges.visible_edge_samples(gt["mesh"], true)
    q = edges.project_points(s.world, true)
    img = report.overlay(black, gt["mesh"], true)
    allx = report.overlay(black, gt["mesh"], true, hidden=True)
    drawn = lambda im, p: im[np.clip(np.round(p[:, 1]).astype(int), 0, 767),  # noqa: E731
                             np.clip(np.round(p[:, 0]).astype(int), 0, 1023)].max(1) > 60
    # hidden samples farther than 3 px from every visible one
    vis, hid = q[s.visible], q[~s.visible]
    d = np.min(np.linalg.norm(hid[:, None] - vis[None, ::4], axis=2), axis=1)
    far = hid[d > 3]
    assert len(far) > 100
    assert drawn(img, vis).mean() > 0.97
    assert drawn(img, far).mean() < 0.02 and drawn(allx, far).mean() > 0.97


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_cli_refine_none_and_edges(gt, tmp_path, capsys):
    d = gt["dir"]
    reps = {}
    for mode in ("none", "edges"):
        out = tmp_path / f"{mode}.yaml"
        code, so, se = _run(capsys, "calibrate", d / "photo.png", "--mesh", d / "scene.glb", "--markers",
                            d / "board.yaml", "--refine", mode, "-o", out)
        assert code == 0, se
        reps[mode] = json.loads((tmp_path / f"{mode}.calibration.json").read_text())
        cam = Camera.from_world_to_camera(np.array(reps[mode]["intrinsics"]["K"]), reps[mode]["world_to_camera"],
                                          1024, 768)
        reps[mode]["vertex_rms"] = _vertex_rms(gt, cam)
        assert ("refined on the mesh's edges" in so) == (mode == "edges"), so
    assert reps["none"]["refine"] == {"mode": "none"}
    assert abs(reps["none"]["rms_px"] - reps["none"]["opencv"]["rms_px"]) < 1e-3  # the points' least squares
    ref = reps["edges"]["refine"]
    assert ref["kept"] and ref["points_rms_before_px"] == reps["none"]["rms_px"]
    assert reps["edges"]["vertex_rms"] < 0.15 < 0.5 < reps["none"]["vertex_rms"]
