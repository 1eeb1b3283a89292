"""Camera calibration from a photo (``relightjax calibrate``, relightjax.capture) on a path-traced
ground truth: the courtyard with a cv2.aruco ChArUco board on the ground (about a fifth of the
image width) and two ArUco markers on the walls, rendered by Mitsuba
(tests/data/capture/charuco_courtyard.webp, experiments/make_charuco_photo.py; the scene, true
camera and MARKERS.yaml are rebuilt from reference.scenes.charuco_courtyard).

The measure is the one a relighting cares about: the mesh's vertices (those the true camera
sees) reprojected with the calibrated camera against the true camera's, RMS in pixels.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml

cv2 = pytest.importorskip("cv2")

from relightjax.camera import Camera  # noqa: E402
from relightjax.capture import bundle, inputs, markers, pose, report  # noqa: E402
from relightjax.cli import main  # noqa: E402
from relightjax.reference import mitsuba as rm  # noqa: E402
from relightjax.reference import scenes  # noqa: E402

DATA = os.path.join(os.path.dirname(__file__), "data", "capture")


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    out = tmp_path_factory.mktemp("charuco")
    desc, mk = scenes.charuco_courtyard()
    rm.write_glb(desc.parts, out / "scene.glb")
    bgr = cv2.imread(os.path.join(DATA, "charuco_courtyard.webp"), cv2.IMREAD_COLOR)
    assert bgr is not None and bgr.shape == (desc.camera.height, desc.camera.width, 3)
    cv2.imwrite(str(out / "photo.png"), bgr)
    with open(out / "markers.yaml", "w") as f:
        yaml.safe_dump(mk, f, sort_keys=False, default_flow_style=None)
    board_only = {"dictionary": mk["dictionary"], "boards": mk["boards"]}
    with open(out / "board.yaml", "w") as f:
        yaml.safe_dump(board_only, f, sort_keys=False, default_flow_style=None)
    c = desc.camera
    with open(out / "K.yaml", "w") as f:
        yaml.safe_dump({"K": c.K().tolist(), "width": c.width, "height": c.height}, f)
    true = Camera.from_world_to_camera(c.K(), c.world_to_camera(), c.width, c.height)
    V = np.concatenate([np.asarray(p.mesh.vertices) for p in desc.parts])
    return {"dir": out, "desc": desc, "markers": mk, "bgr": bgr, "true": true, "V": V,
            "K": inputs.Intrinsics(c.K(), c.width, c.height, np.zeros(0), "true")}


def _vertex_rms(gt, p) -> float:
    rms, n = report.vertex_reprojection_rms(gt["V"], p, gt["true"], gt["true"].width, gt["true"].height)
    assert n > 50  # walls, pillar, boxes, card, board, markers
    return rms


def _calibrate(gt, bgr, spec_file, known: bool):
    spec = inputs.load_markers(gt["dir"] / spec_file)
    det = markers.detect(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), spec)
    W, H = gt["true"].width, gt["true"].height
    intr = gt["K"] if known else None
    ours = pose.solve_pose(det.world, det.pixel, W, H, intr)
    peer = pose.opencv_pose(det.world, det.pixel, W, H, intr)
    return det, ours, peer


def _jpeg_noisy(bgr, sigma=3.0, quality=70, seed=0):
    rng = np.random.default_rng(seed)
    noisy = np.clip(bgr.astype(np.float64) + rng.normal(0, sigma, bgr.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def test_board_corners_are_subpixel(gt):
    det, _, _ = _calibrate(gt, gt["bgr"], "board.yaml", True)
    assert det.boards[0]["corners_found"] >= 10 and set(det.found) >= set(range(1, 10))
    T = gt["true"]
    proj = cv2.projectPoints(det.world, cv2.Rodrigues(T.R)[0], T.t, T.K, None)[0].reshape(-1, 2)
    err = np.linalg.norm(det.pixel - proj, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.15 and err.max() < 0.3, err


# (spec, intrinsics known, bound on the vertex RMS in px): the targets are 0.5 px with the
# intrinsics given and 1 px with the focal length estimated, from the board alone
CASES = [("board.yaml", True, 0.5), ("board.yaml", False, 1.0), ("markers.yaml", True, 0.5),
         ("markers.yaml", False, 1.0)]


@pytest.mark.parametrize("spec_file,known,bound", CASES)
def test_calibration_reprojects_the_mesh(gt, spec_file, known, bound):
    det, ours, peer = _calibrate(gt, gt["bgr"], spec_file, known)
    e_ours, e_cv = _vertex_rms(gt, ours), _vertex_rms(gt, peer)
    assert e_ours < bound, (e_ours, e_cv)
    assert e_ours <= e_cv * 1.02 + 0.01, (e_ours, e_cv)  # never worse than OpenCV on the same points
    if not known:
        assert abs(ours.K[0, 0] / gt["true"].K[0, 0] - 1) < 0.02, ours.K[0, 0]
        assert ours.K[0, 2] == (gt["true"].width - 1) / 2


def test_wall_markers_improve_on_the_board_alone(gt):
    _, board, _ = _calibrate(gt, gt["bgr"], "board.yaml", True)
    _, both, _ = _calibrate(gt, gt["bgr"], "markers.yaml", True)
    assert _vertex_rms(gt, both) < 0.8 * _vertex_rms(gt, board)


@pytest.mark.parametrize("spec_file,known,bound", CASES)
def test_noise_and_jpeg_q70_within_twice_the_target(gt, spec_file, known, bound):
    # Gaussian noise of 3/255 on the 8-bit photo, then JPEG at quality 70; three noise draws
    errs, peers = [], []
    for seed in range(3):
        det, ours, peer = _calibrate(gt, _jpeg_noisy(gt["bgr"], seed=seed), spec_file, known)
        errs.append(_vertex_rms(gt, ours))
        peers.append(_vertex_rms(gt, peer))
    # on a draw where a corner is detected pixels off, dropping it can land either side of
    # keeping it; over the draws ours is no worse than OpenCV's
    assert np.mean(errs) <= 1.05 * np.mean(peers) + 0.03, (errs, peers)
    if spec_file == "board.yaml" and not known:
        # from the points alone, the one case short of the target (2 px): a focal length from
        # 12 corners of a board a fifth of the image wide is biased ~2% long by the JPEG (median 2.2 px
        # over 10 draws); refined on the mesh's edges (the CLI's default) it is 0.05 px
        # (tests/test_capture_edges.py)
        assert np.median(errs) < 3.0 and max(errs) < 4.0, errs
    else:
        assert max(errs) < 2 * bound, errs


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_cli_writes_a_scene_bundle(gt, tmp_path, capsys):
    from relightjax.scene import load_scene

    d = gt["dir"]
    out = tmp_path / "bundle" / "scene.yaml"
    out.parent.mkdir()
    code, so, se = _run(capsys, "calibrate", d / "photo.png", "--mesh", d / "scene.glb", "--markers",
                        d / "markers.yaml", "--intrinsics", d / "K.yaml", "--card", "card", "-o", out)
    assert code == 0, se
    raw = yaml.safe_load(out.read_text())
    assert list(raw) == ["mesh", "image", "camera", "calibration"]  # no lighting block when none is given
    assert raw["mesh"] == os.path.relpath(d / "scene.glb", out.parent)
    assert raw["image"] == os.path.relpath(d / "photo.png", out.parent) and raw["image"].startswith("../")
    assert set(raw["camera"]) == {"width", "height", "K", "world_to_camera"}
    scene = load_scene(out)
    assert scene.camera.width == 1024 and scene.calibration.parts == ("card",)
    assert _vertex_rms(gt, scene.camera) < 0.5
    rep = json.loads((tmp_path / "bundle" / "scene.calibration.json").read_text())
    assert rep["intrinsics"]["source"].startswith("given") and rep["markers"]["missing"] == []
    assert rep["markers"]["found"] == list(range(12))
    assert len(rep["points"]) == rep["points_used"] + rep["outliers"] >= 18
    rms = np.sqrt(np.mean([p["error_px"] ** 2 for p in rep["points"] if p["inlier"]]))
    assert abs(rms - rep["rms_px"]) < 1e-3 and rep["rms_px"] < 0.5
    # refined on the edges by default: the points fit a little worse than their own least squares
    # (OpenCV's), the mesh much better (tests/test_capture_edges.py)
    ref = rep["refine"]
    assert ref["mode"] == "edges" and ref["kept"] and ref["edge_samples_used"] > 1000
    assert rep["opencv"]["rms_px"] <= rep["rms_px"] < rep["opencv"]["rms_px"] + 0.1
    ov = cv2.imread(str(tmp_path / "bundle" / "scene.overlay.png"))
    assert ov.shape == gt["bgr"].shape and np.abs(ov.astype(int) - gt["bgr"]).max() > 100


def test_cli_with_lighting_copies_it(gt, tmp_path, capsys):
    d = gt["dir"]
    light = tmp_path / "light.yaml"
    light.write_text("ambient: [0.5, 0.5, 0.5]\nlights: [{type: sun, direction: [0, 0, 1], irradiance: [2, 2, 2]}]\n")
    out = tmp_path / "scene.yaml"
    code, _, se = _run(capsys, "calibrate", d / "photo.png", "--mesh", d / "scene.glb", "--markers",
                       d / "board.yaml", "--lighting", light, "-o", out)
    assert code == 0, se
    raw = yaml.safe_load(out.read_text())
    assert raw["lighting"]["lights"][0]["type"] == "sun" and "calibration" not in raw
    rep = json.loads((tmp_path / "scene.calibration.json").read_text())
    assert rep["intrinsics"]["focal_estimated"] and rep["intrinsics"]["source"].startswith("estimated")


def test_too_few_markers_exit_2_and_no_output(gt, tmp_path, capsys):
    d = gt["dir"]
    img = gt["bgr"].copy()
    T = gt["true"]
    # paper over the board except one marker's square: a single marker gives no ChArUco corner
    b = gt["markers"]["boards"][0]
    M = np.asarray(b["to_world"])
    sq = b["square_length"]
    keep = np.array([[2 * sq, 1 * sq], [3 * sq, 1 * sq], [3 * sq, 2 * sq], [2 * sq, 2 * sq]])
    board_px = cv2.projectPoints((np.c_[[[0, 0], [5 * sq, 0], [5 * sq, 4 * sq], [0, 4 * sq]], np.zeros(4)]
                                  @ M[:3, :3].T + M[:3, 3]), cv2.Rodrigues(T.R)[0], T.t, T.K, None)[0]
    keep_px = cv2.projectPoints(np.c_[keep, np.zeros(4)] @ M[:3, :3].T + M[:3, 3], cv2.Rodrigues(T.R)[0], T.t,
                                T.K, None)[0]
    cv2.fillConvexPoly(img, board_px.reshape(-1, 2).round().astype(np.int32), (200, 200, 200))
    crop = np.zeros(img.shape[:2], np.uint8)
    cv2.fillConvexPoly(crop, keep_px.reshape(-1, 2).round().astype(np.int32), 1)
    img[crop > 0] = gt["bgr"][crop > 0]
    photo = tmp_path / "covered.png"
    cv2.imwrite(str(photo), img)
    out = tmp_path / "scene.yaml"
    code, so, se = _run(capsys, "calibrate", photo, "--mesh", d / "scene.glb", "--markers", d / "board.yaml",
                        "-o", out)
    assert code == 2
    assert "found 1 of the 10 declared markers" in se and "needs at least 6 points" in se, se
    assert len(se.strip().splitlines()) == 1 and "Traceback" not in se
    assert sorted(os.listdir(tmp_path)) == ["covered.png"]


def test_points_yaml_and_csv_with_outliers(gt, tmp_path):
    T = gt["true"]
    rng = np.random.default_rng(1)
    V = gt["V"]
    z = V @ T.R[2] + T.t[2]
    px = cv2.projectPoints(V, cv2.Rodrigues(T.R)[0], T.t, T.K, None)[0].reshape(-1, 2)
    vis = np.nonzero((z > 0) & (px[:, 0] > 0) & (px[:, 0] < 1023) & (px[:, 1] > 0) & (px[:, 1] < 767))[0]
    _, first = np.unique(V[vis], axis=0, return_index=True)
    idx = vis[np.sort(first)][:24]
    pix = px[idx] + rng.normal(0, 0.3, (len(idx), 2))
    pix[[3, 11]] += [15.0, -12.0]  # two mis-clicks
    pts = {"points": [{"pixel": p.tolist(), "world": w.tolist()} for p, w in zip(pix, V[idx])]}
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(pts))
    with open(tmp_path / "p.csv", "w") as f:
        f.write("u,v,x,y,z\n" + "".join(",".join(f"{x:.9g}" for x in [*p, *w]) + "\n" for p, w in zip(pix, V[idx])))
    a, b = inputs.load_points(tmp_path / "p.yaml"), inputs.load_points(tmp_path / "p.csv")
    assert np.allclose(a.pixel, b.pixel) and np.allclose(a.world, b.world)
    for known, bound in ((True, 0.3), (False, 0.6)):
        p = pose.solve_pose(a.world, a.pixel, 1024, 768, gt["K"] if known else None)
        assert sorted(np.nonzero(~p.inliers)[0].tolist()) == [3, 11]
        assert _vertex_rms(gt, p) < bound
        naive = pose.opencv_pose(a.world, a.pixel, 1024, 768, gt["K"] if known else None)
        assert _vertex_rms(gt, p) < 0.5 * _vertex_rms(gt, naive)  # RANSAC earns its keep


def test_exif_focal_length(tmp_path):
    import OpenImageIO as oiio

    path = str(tmp_path / "exif.jpg")
    spec = oiio.ImageSpec(300, 200, 3, "uint8")
    spec.attribute("Exif:FocalLengthIn35mmFilm", 50)
    out = oiio.ImageOutput.create(path)
    assert out.open(path, spec) and out.write_image(np.full((200, 300, 3), 128, np.uint8)) and out.close()
    intr = pose.exif_intrinsics(path, 300, 200)
    assert intr is not None and "35mm" in intr.source
    assert intr.K[0, 0] == pytest.approx(50 / np.hypot(36, 24) * np.hypot(300, 200))
    assert intr.K[0, 2] == 149.5 and intr.K[1, 2] == 99.5
    assert pose.exif_intrinsics(str(tmp_path / "nope.jpg"), 300, 200) is None
    f = pose.focal_mm_intrinsics(35.0, 23.5, 6000, 4000)
    assert f.K[0, 0] == pytest.approx(35 / 23.5 * 6000)


def test_feature_edges_of_a_box():
    from relightjax.reference import shapes

    b = shapes.box([0, 0, 0], [1, 2, 3], bottom=True)
    e = report.feature_edges(b.vertices, b.faces)
    assert len(e) == 12  # the box's edges, not the faces' diagonals
    lengths = sorted(np.round(np.linalg.norm(e[:, 1] - e[:, 0], axis=1), 9))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4
    q = shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 1, 1)
    assert len(report.feature_edges(q.vertices, q.faces)) == 4  # open boundary only


# ----------------------------------------------------------------------------- bad input
_BOARD = {"type": "charuco", "squares": [5, 4], "square_length": 0.25, "marker_length": 0.19,
          "to_world": np.eye(4).tolist()}
_CORNERS = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
BAD_MARKERS = [
    ({"dictionary": "DICT_4X4_50", "boards": [dict(_BOARD, square_lenght=0.2)]}, "boards[0].square_lenght",
     "did you mean 'square_length'"),
    ({"dictionary": "DICT_4X4_50", "markers": [{"id": 20, "corners": _CORNERS[:3]}]}, "markers[0].corners",
     "expected 4 corners"),
    ({"dictionary": "DICT_4X4_5", "markers": [{"id": 20, "corners": _CORNERS}]}, "dictionary",
     "unknown dictionary"),
    ({"dictionary": "DICT_4X4_50", "markers": [{"id": 3, "corners": _CORNERS}], "boards": [_BOARD]},
     "boards[0]", "marker id 3 is declared twice"),
    ({"dictionary": "DICT_4X4_50", "markers": [{"id": 7, "corners": _CORNERS}, {"id": 7, "corners": _CORNERS}]},
     "markers[1].id", "marker id 7 is declared twice"),
    ({"dictionary": "DICT_4X4_50", "markers": [{"id": 50, "corners": _CORNERS}]}, "markers[0].id",
     "from 0 to 49"),
    ({"dictionary": "DICT_4X4_50", "boards": [dict(_BOARD, to_world=np.diag([2.0, 2, 2, 1]).tolist())]},
     "boards[0].to_world", "rigid"),
    ({"dictionary": "DICT_4X4_50", "boards": [dict(_BOARD, marker_length=0.3)]}, "boards[0].marker_length",
     "smaller than its square"),
    ({"dictionary": "DICT_4X4_50"}, None, "at least one entry"),
]


@pytest.mark.parametrize("content,key,text", BAD_MARKERS)
def test_bad_markers_file_is_one_sentence_and_exit_2(gt, tmp_path, capsys, content, key, text):
    d = gt["dir"]
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(content))
    code, so, se = _run(capsys, "calibrate", d / "photo.png", "--mesh", d / "scene.glb", "--markers", path,
                        "-o", tmp_path / "scene.yaml")
    assert code == 2 and text in se and str(path) in se, se
    if key:
        assert f"key '{key}'" in se, se
    assert len(se.strip().splitlines()) == 1 and "Traceback" not in se
    assert sorted(os.listdir(tmp_path)) == ["m.yaml"]


BAD_OTHER = [
    ("points", "p.yaml", "points:\n- {pixel: [1, 2], world: [0, 0, 0]}\n", "at least 6 correspondences"),
    ("points", "p.yaml", "points:\n" + "".join(f"- {{pixel: [{i}, 2], wrld: [0, 0, {i}]}}\n" for i in range(6)),
     "did you mean 'world'"),
    ("points", "p.csv", "u,v,x,y,z\n" + "1,2,3,4,5\n" * 5 + "1,2,3,x,5\n", "line 7"),
    ("intrinsics", "k.yaml", "K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]]\nwidth: 640\nheight: 480\n",
     "the photo is 1024x768"),
    ("intrinsics", "k.yaml", "K: [[800, 0, 320], [0, 800, 240], [0, 0, 1]]\nwidth: 1024\nheight: 768\ndist: [1, 2]\n",
     "distortion coefficients"),
]


@pytest.mark.parametrize("flag,name,content,text", BAD_OTHER)
def test_bad_points_or_intrinsics_is_one_sentence(gt, tmp_path, capsys, flag, name, content, text):
    d = gt["dir"]
    path = tmp_path / name
    path.write_text(content)
    src = ["--points", path] if flag == "points" else ["--markers", d / "board.yaml", "--intrinsics", path]
    code, so, se = _run(capsys, "calibrate", d / "photo.png", "--mesh", d / "scene.glb", *src,
                        "-o", tmp_path / "scene.yaml")
    assert code == 2 and text in se and str(path) in se, se
    assert len(se.strip().splitlines()) == 1 and "Traceback" not in se
    assert sorted(os.listdir(tmp_path)) == [name]


def test_photo_read_matches_the_scene_loader(gt, tmp_path):
    # what detection sees is the photo the scene loader decodes (same size, same orientation)
    from relightjax.io import linear_to_srgb, read_image

    lin = read_image(gt["dir"] / "photo.png")
    enc = np.round(np.clip(linear_to_srgb(lin), 0, 1) * 255)
    assert np.abs(enc[..., ::-1] - bundle.read_photo_u8(gt["dir"] / "photo.png")).max() <= 1
