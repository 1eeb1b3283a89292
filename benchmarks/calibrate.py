"""Time ``relightjax calibrate`` on a 12 MP photo (target: <= 10 s on 2 cores), beside OpenCV.

    python benchmarks/calibrate.py [--width 4000 --height 3000] [--repeats 3] [--json OUT.json]

The photo is synthetic but photographic in size and content: a cv2.aruco ChArUco board (7x5
squares, about a fifth of the image width) warped into a 4000x3000 view of a textured ground by
the true camera's homography, with sensor noise, saved as a JPEG (q90), and a mesh (the board's
sheet and a box beside it). Timed, warm (after imports) and as a fresh CLI process:

- ours: the whole command (read the JPEG, detect on a ~3 MP copy, refine the corners at full
  size, RANSAC + LM, the mesh's visibility (rasterised at 0.5 MP), the refinement on its edges,
  overlay, write scene.yaml + report + overlay PNG); as a fresh process also with
  ``--refine none``, wall and CPU seconds (the machine's load average beside them);
- OpenCV, in the same run: ``cv2.imread`` + ``CharucoDetector.detectBoard`` on the full-size
  image + ``solvePnP`` + ``solvePnPRefineLM`` (detection and pose only, no outputs).

Both answers are checked against the true camera (corner and mesh-vertex reprojection RMS).
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def make_case(folder, width, height, seed=0):
    import cv2
    import trimesh
    import yaml

    rng = np.random.default_rng(seed)
    nx, ny, sq, ml = 7, 5, 0.08, 0.06
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    board = cv2.aruco.CharucoBoard((nx, ny), sq, ml, d)
    f = 0.9 * width  # ~58 degree horizontal field of view
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])
    # board on the ground plane z = 0 (board frame: x -> +x, y -> -y, z -> -z), camera 2.6 m away, 40 deg down
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [-nx * sq / 2, ny * sq / 2, 0.0]
    el = np.radians(40)
    eye = np.array([0.35, -2.6 * np.cos(el), 2.6 * np.sin(el)])
    fwd = -eye / np.linalg.norm(eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    t = -R @ eye
    # background: smoothed noise texture on the ground, rendered by the ground-plane homography
    P = K @ np.c_[R, t]
    Hg = P[:, [0, 1, 3]]  # ground (x, y, 1) -> image
    tex_px = 800  # texture pixels per metre, 4 x 4 m
    tex = cv2.GaussianBlur(rng.uniform(60, 190, (4 * tex_px, 4 * tex_px)).astype(np.float32), (0, 0), 3)
    A = np.array([[1 / tex_px, 0, -2.0], [0, 1 / tex_px, -2.0], [0, 0, 1]])  # texture px -> ground
    img = cv2.warpPerspective(tex, Hg @ A, (width, height), flags=cv2.INTER_LINEAR, borderValue=120)
    # the board: 200 px per square, a white margin of half a square
    pps = 200
    bimg = board.generateImage((nx * pps, ny * pps), marginSize=0, borderBits=1).astype(np.float32)
    m = pps // 2
    bimg = np.pad(bimg, m, constant_values=255) * 0.85 + 10
    # board pixel -> frame: pixel centres at integers, the board corner at (m - 0.5, m - 0.5)
    B = np.array([[sq / pps, 0, (0.5 - m) * sq / pps], [0, sq / pps, (0.5 - m) * sq / pps], [0, 0, 1]])
    Hb = P @ T[:, [0, 1, 3]] @ B  # pixel centres: OpenCV warps map pixel centres to pixel centres
    mask = cv2.warpPerspective(np.ones_like(bimg), Hb, (width, height), flags=cv2.INTER_LINEAR)
    warped = cv2.warpPerspective(bimg, Hb, (width, height), flags=cv2.INTER_AREA)
    img = img * (1 - mask) + warped
    img = cv2.GaussianBlur(img, (0, 0), 0.8) + rng.normal(0, 2.0, img.shape)
    bgr = np.clip(np.repeat(img[..., None], 3, -1) * [0.9, 1.0, 1.05], 0, 255).astype(np.uint8)
    photo = os.path.join(folder, "photo.jpg")
    cv2.imwrite(photo, bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    markers = {"dictionary": "DICT_5X5_100",
               "boards": [{"type": "charuco", "squares": [nx, ny], "square_length": sq, "marker_length": ml,
                           "to_world": T.tolist()}]}
    with open(os.path.join(folder, "markers.yaml"), "w") as fh:
        yaml.safe_dump(markers, fh, sort_keys=False, default_flow_style=None)
    sheet = trimesh.creation.box([nx * sq + sq, ny * sq + sq, 0.001])
    box = trimesh.creation.box([0.3, 0.3, 0.3])
    box.apply_translation([0.5, 0.4, 0.15])
    scene = trimesh.Scene()
    scene.add_geometry(sheet, geom_name="board", node_name="board")
    scene.add_geometry(box, geom_name="box", node_name="box")
    scene.export(os.path.join(folder, "mesh.glb"))
    V = np.concatenate([np.asarray(sheet.vertices), np.asarray(box.vertices)])
    return photo, board, T, K, R, t, V


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--width", type=int, default=4000)
    ap.add_argument("--height", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    import cv2

    from relightjax.camera import Camera
    from relightjax.capture import bundle, report

    with tempfile.TemporaryDirectory() as tmp:
        photo, board, T, K, R, t, V = make_case(tmp, args.width, args.height)
        true = Camera(K=K, R=R, t=t, width=args.width, height=args.height)
        out = os.path.join(tmp, "scene.yaml")

        def ours():
            res = bundle.calibrate_photo(photo, os.path.join(tmp, "mesh.glb"), out,
                                         markers=os.path.join(tmp, "markers.yaml"))
            bundle.write_outputs(res, out, out + ".json", out + ".png")
            return res

        def opencv():
            g = cv2.imread(photo, cv2.IMREAD_GRAYSCALE)
            cc, ci, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(g)
            obj = board.getChessboardCorners()[ci.reshape(-1)] @ T[:3, :3].T + T[:3, 3]
            ok, rv, tv = cv2.solvePnP(obj, cc.reshape(-1, 2).astype(np.float64), K, None)
            rv, tv = cv2.solvePnPRefineLM(obj, cc.reshape(-1, 2).astype(np.float64), K, None, rv, tv)
            return obj, cc.reshape(-1, 2), Camera(K=K, R=cv2.Rodrigues(rv)[0], t=tv.ravel(), width=args.width,
                                                  height=args.height)

        ours()  # warm-up (imports, first calls)
        t_ours, t_cv = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = ours()
            t_ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            obj, cc, cam_cv = opencv()
            t_cv.append(time.perf_counter() - t0)
        import resource

        t_cli, cpu_cli = {}, {}
        for mode in ("edges", "none"):
            c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "relightjax.cli", "calibrate", photo, "--mesh",
                                os.path.join(tmp, "mesh.glb"), "--markers", os.path.join(tmp, "markers.yaml"),
                                "--refine", mode, "-o", out], capture_output=True, text=True)
            t_cli[mode] = round(time.perf_counter() - t0, 3)
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu_cli[mode] = round(c1.ru_utime - c0.ru_utime + c1.ru_stime - c0.ru_stime, 3)
            assert r.returncode == 0, r.stderr
        load = os.getloadavg()[0]
        # K is known to the peer; ours estimated the focal length from the board: also run ours with K
        from relightjax.capture import inputs, markers, pose

        det = res.detections
        known = pose.solve_pose(det.world, det.pixel, args.width, args.height,
                                inputs.Intrinsics(K, args.width, args.height, np.zeros(0), "true"))
        from relightjax.capture import edges
        from relightjax.mesh import load_mesh

        known_edges, _ = edges.refine_on_edges(cv2.imread(photo, cv2.IMREAD_GRAYSCALE),
                                               load_mesh(os.path.join(tmp, "mesh.glb")), known, det.world, det.pixel)
        proj = cv2.projectPoints(det.world, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
        proj_cv = cv2.projectPoints(obj, cv2.Rodrigues(R)[0], t, K, None)[0].reshape(-1, 2)
        cam = lambda p: Camera(K=p.K, R=p.R, t=p.t, width=args.width, height=args.height)  # noqa: E731
        result = {
            "image": [args.width, args.height], "megapixels": round(args.width * args.height / 1e6, 1),
            "cpu_count": os.cpu_count(), "repeats": args.repeats,
            "ours_s": {"median": round(float(np.median(t_ours)), 3), "all": [round(x, 3) for x in t_ours],
                       "stages": res.report["timing_s"]},
            "ours_cli_process_s": t_cli, "ours_cli_process_cpu_s": cpu_cli, "load_average_1min": round(load, 2),
            "refine": res.report.get("refine"),
            "opencv_full_res_detect_and_pnp_s": {"median": round(float(np.median(t_cv)), 3)},
            "corners": {"ours": det.n, "opencv": int(len(cc))},
            "corner_rms_px": {"ours": round(float(np.sqrt(np.mean(np.sum((det.pixel - proj) ** 2, 1)))), 4),
                              "opencv": round(float(np.sqrt(np.mean(np.sum((cc - proj_cv) ** 2, 1)))), 4)},
            "vertex_rms_px": {
                "ours_focal_estimated_points_only": round(report.vertex_reprojection_rms(
                    V, cam(res.marker_pose), true, args.width, args.height)[0], 4),
                "ours_focal_estimated": round(report.vertex_reprojection_rms(V, cam(res.pose), true, args.width,
                                                                             args.height)[0], 4),
                "ours_K_given_points_only": round(report.vertex_reprojection_rms(V, cam(known), true, args.width,
                                                                                  args.height)[0], 4),
                "ours_K_given_edges": round(report.vertex_reprojection_rms(V, cam(known_edges), true, args.width,
                                                                            args.height)[0], 4),
                "opencv_K_given": round(report.vertex_reprojection_rms(V, cam_cv, true, args.width, args.height)[0], 4)},
            "focal_px": {"true": round(float(K[0, 0]), 2), "ours_estimated": round(float(res.pose.K[0, 0]), 2),
                         "ours_estimated_points_only": round(float(res.marker_pose.K[0, 0]), 2)},
            "target_s": 10.0,
        }
        del markers
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
