"""ArUco markers and ChArUco boards in a photo -> 2D-3D correspondences (OpenCV's aruco module).

:func:`detect` finds the markers declared in a :class:`~relightjax.capture.inputs.MarkersFile`
and returns, for each, world points and their sub-pixel image positions:

- single markers: their four corners (OpenCV's order), refined with ``cv2.cornerSubPix``;
- ChArUco boards: the chessboard corners between the squares (``cv2.aruco.CharucoDetector``,
  interpolated from the board's markers), refined with ``cv2.cornerSubPix``. A chessboard saddle
  point is located to a few hundredths of a pixel; a marker's outer corner, whose two edges
  blur into the paper, to a few tenths, so the board's markers themselves are not used as points.

Large photos are detected on a copy reduced to about ``detect_pixels`` (markers are found as
well at 3 MP as at 12 MP, four times faster), and the corners are refined on the full-size image,
so the accuracy is that of the full resolution. Pixel centres are at integer coordinates.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .inputs import BoardSpec, MarkersFile, aruco_dictionaries

__all__ = ["Detections", "detect", "charuco_board", "DETECT_PIXELS"]

DETECT_PIXELS = 3.2e6
_SUBPIX_CRITERIA = (3, 100, 1e-4)  # cv2.TERM_CRITERIA_EPS | COUNT, 100 iterations, 1e-4 px


@dataclasses.dataclass(frozen=True)
class Detections:
    """Correspondences found in one photo.

    ``pixel (N, 2)`` float64 image positions, ``world (N, 3)`` float64 world points, ``labels``
    one string per point (``board0/corner11``, ``marker20/1``); ``found`` the ids of the declared
    markers that were seen (boards' markers included), ``declared`` all declared ids, ``boards``
    one dict per board (``corners_found``, ``corners_total``, ``markers_found``).
    """

    pixel: np.ndarray
    world: np.ndarray
    labels: tuple
    found: tuple
    declared: tuple
    boards: tuple

    @property
    def n(self) -> int:
        return int(self.pixel.shape[0])


def charuco_board(spec: BoardSpec, dictionary: str):
    """The ``cv2.aruco.CharucoBoard`` of ``spec`` (marker ids from ``spec.first_id``)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(aruco_dictionaries()[dictionary])
    ids = np.arange(spec.first_id, spec.first_id + spec.n_markers, dtype=np.int32)
    return cv2.aruco.CharucoBoard(tuple(spec.squares), float(spec.square_length), float(spec.marker_length), d, ids)


def _detector_parameters():
    import cv2

    p = cv2.aruco.DetectorParameters()
    # corners are refined on the full-size image below; on the reduced copy the contour corners
    # are good enough to seed it and CharucoDetector's own interpolation
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return p


def _subpix(gray: np.ndarray, pts: np.ndarray, win: float) -> np.ndarray:
    import cv2

    if len(pts) == 0:
        return pts
    w = int(np.clip(round(win), 2, 25))
    p = np.ascontiguousarray(pts, np.float32).reshape(-1, 1, 2)
    # cornerSubPix's window must stay inside the image, points near the border are kept as found
    h, wd = gray.shape
    inside = ((p[:, 0, 0] > w + 1) & (p[:, 0, 0] < wd - w - 2) & (p[:, 0, 1] > w + 1) & (p[:, 0, 1] < h - w - 2))
    if inside.any():
        q = p[inside].copy()
        cv2.cornerSubPix(gray, q, (w, w), (-1, -1), _SUBPIX_CRITERIA)
        p[inside] = q
    return p.reshape(-1, 2).astype(np.float64)


def _saddle_windows(board, spec: BoardSpec, ids, marker_px, corners_obj) -> np.ndarray:
    """Half-size (pixels) of the largest square ``cv2.cornerSubPix`` window around each chessboard
    corner that stays clear of the markers: in the board plane the four squares meeting at a
    corner are free of marker edges within ``g = (square - marker) / 2`` of it; that square of
    side ``2 g``, mapped into the image by the markers' homography, is a parallelogram spanned by
    ``a, b``, and the axis-aligned window inside it has half-size
    ``1 / max |[a b]^-1 [+-1, +-1]|``. A window reaching a marker's edge pulls the saddle point
    by up to a pixel on a small board."""
    import cv2

    first = spec.first_id
    obj = np.concatenate([np.asarray(board.getObjPoints()[i - first], np.float64)[:, :2] for i in ids])
    img = np.concatenate(marker_px)
    H, _ = cv2.findHomography(obj, img, 0)
    if H is None:
        return np.full(len(corners_obj), 2.0)
    g = 0.9 * (spec.square_length - spec.marker_length) / 2

    def hmap(p):
        q = np.c_[p, np.ones(len(p))] @ H.T
        return q[:, :2] / q[:, 2:3]

    c = corners_obj[:, :2]
    o, ax, bx = hmap(c), hmap(c + [g, 0.0]), hmap(c + [0.0, g])
    out = np.empty(len(c))
    for k in range(len(c)):
        A = np.stack([ax[k] - o[k], bx[k] - o[k]], 1)
        try:
            inv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            out[k] = 1.0
            continue
        m = max(np.abs(inv @ np.array([sx, sy])).max() for sx in (-1, 1) for sy in (-1, 1))
        out[k] = 1.0 / m
    return out


def detect(gray: np.ndarray, spec: MarkersFile, detect_pixels: float = DETECT_PIXELS) -> Detections:
    """Detect the markers and boards of ``spec`` in ``gray (H, W) uint8``.

    Returns :class:`Detections` (possibly empty: the caller decides whether it is enough).
    """
    import cv2

    gray = np.ascontiguousarray(gray, np.uint8)
    H, W = gray.shape
    scale = min(1.0, float(np.sqrt(detect_pixels / (H * W))))
    # the detector wants 8-bit grey, so cv2 directly (the float photo's resampling: scene.resize_area)
    small = gray if scale == 1.0 else cv2.resize(gray, (round(W * scale), round(H * scale)),
                                                 interpolation=cv2.INTER_AREA)
    sx, sy = W / small.shape[1], H / small.shape[0]

    def up(p):  # reduced-image pixel -> full-image pixel (pixel centres at integers in both)
        p = np.asarray(p, np.float64).reshape(-1, 2)
        return np.stack([(p[:, 0] + 0.5) * sx - 0.5, (p[:, 1] + 0.5) * sy - 0.5], 1)

    d = cv2.aruco.getPredefinedDictionary(aruco_dictionaries()[spec.dictionary])
    corners, ids, _ = cv2.aruco.ArucoDetector(d, _detector_parameters()).detectMarkers(small)
    ids = [] if ids is None else [int(i) for i in np.asarray(ids).reshape(-1)]
    seen = dict(zip(ids, corners))
    declared = spec.declared_ids
    found = sorted(i for i in seen if i in set(declared))

    pixel, world, labels = [], [], []
    for m in spec.markers:
        if m.id not in seen:
            continue
        c = up(seen[m.id])
        side = float(np.min(np.linalg.norm(c - np.roll(c, -1, 0), axis=1)))
        pixel.append(_subpix(gray, c, 0.08 * side))
        world.append(m.corners)
        labels += [f"marker{m.id}/{k}" for k in range(4)]

    boards = []
    for j, b in enumerate(spec.boards):
        board = charuco_board(b, spec.dictionary)
        mine = [i for i in b.ids if i in seen]
        info = {"board": j, "corners_total": int((b.squares[0] - 1) * (b.squares[1] - 1)),
                "markers_found": len(mine), "markers_total": b.n_markers, "corners_found": 0}
        if mine:
            mc = tuple(np.asarray(seen[i], np.float32).reshape(1, 4, 2) for i in mine)
            mids = np.asarray(mine, np.int32).reshape(-1, 1)
            cc, ci, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(small, markerCorners=mc, markerIds=mids)
            if ci is not None and len(ci):
                ci = np.asarray(ci).reshape(-1)
                c = up(cc)
                obj = np.asarray(board.getChessboardCorners(), np.float64)[ci]
                win = _saddle_windows(board, b, mine, [up(seen[i]) for i in mine], obj)
                pixel.append(np.concatenate([_subpix(gray, c[k:k + 1], win[k]) for k in range(len(c))]))
                T = b.to_world
                world.append(obj @ T[:3, :3].T + T[:3, 3])
                labels += [f"board{j}/corner{int(k)}" for k in ci]
                info["corners_found"] = int(len(ci))
        boards.append(info)

    pix = np.concatenate(pixel) if pixel else np.zeros((0, 2))
    wld = np.concatenate(world) if world else np.zeros((0, 3))
    return Detections(pix, wld, tuple(labels), tuple(found), tuple(declared), tuple(boards))
