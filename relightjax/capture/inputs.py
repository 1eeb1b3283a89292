"""The calibration input files of ``relightjax calibrate`` (docs/formats.md, "Camera calibration
inputs"), validated like a scene file: MARKERS.yaml, POINTS.yaml / POINTS.csv, INTRINSICS.yaml.

Every problem is one :class:`~relightjax.errors.SceneError` sentence naming the file, the dotted
key and what was expected: an unknown key (with a "did you mean"), a wrong corner count, an
unknown dictionary, an id declared twice (also between a single marker and a board's implicit ids
``0 .. n_markers - 1``), a ``to_world`` that is not rigid, too few points.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import os

import numpy as np

from ..errors import SceneError
from ..config import Context, describe, load_yaml

__all__ = ["MarkerSpec", "BoardSpec", "MarkersFile", "PointsFile", "Intrinsics",
           "load_markers", "load_points", "load_intrinsics", "aruco_dictionaries", "MIN_POINTS"]

MIN_POINTS = 6  # clicked correspondences (docs/formats.md: "at least 6")
_MARKERS_KEYS = ("dictionary", "markers", "boards")
_MARKER_KEYS = ("id", "corners")
_BOARD_KEYS = ("type", "squares", "square_length", "marker_length", "to_world")
_POINT_KEYS = ("pixel", "world")
_INTRINSICS_KEYS = ("K", "width", "height", "dist")
_RIGID_TOL = 1e-4


@dataclasses.dataclass(frozen=True)
class MarkerSpec:
    """A single printed ArUco marker: ``id`` and its world ``corners (4, 3) float64`` in OpenCV's
    order (top-left, top-right, bottom-right, bottom-left of the marker image)."""

    id: int
    corners: np.ndarray


@dataclasses.dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board (``cv2.aruco.CharucoBoard(squares, square_length, marker_length, dict)``)
    and ``to_world (4, 4) float64``: its board frame (``board.getChessboardCorners()``, z = 0) to
    world. Its markers use ids ``first_id .. first_id + n_markers - 1`` (OpenCV's default 0..)."""

    squares: tuple
    square_length: float
    marker_length: float
    to_world: np.ndarray
    first_id: int = 0

    @property
    def n_markers(self) -> int:
        nx, ny = self.squares
        return (nx * ny) // 2

    @property
    def ids(self) -> range:
        return range(self.first_id, self.first_id + self.n_markers)


@dataclasses.dataclass(frozen=True)
class MarkersFile:
    path: str
    dictionary: str
    markers: tuple  # MarkerSpec
    boards: tuple  # BoardSpec

    @property
    def declared_ids(self) -> list:
        return sorted([m.id for m in self.markers] + [i for b in self.boards for i in b.ids])


@dataclasses.dataclass(frozen=True)
class PointsFile:
    """Clicked correspondences: ``pixel (N, 2)``, ``world (N, 3)`` float64."""

    path: str
    pixel: np.ndarray
    world: np.ndarray


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """``K (3, 3)``, ``dist (n,)`` float64 (n in 0, 4, 5, 8, 12), image size, and where they came
    from (``source``: a short phrase for the report)."""

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray
    source: str


def aruco_dictionaries() -> dict:
    """``{name: cv2.aruco constant}`` of OpenCV's predefined dictionaries (``DICT_4X4_50`` ...)."""
    import cv2

    return {n: getattr(cv2.aruco, n) for n in dir(cv2.aruco) if n.startswith("DICT_")}


def _rigid(ctx: Context, v, key: str) -> np.ndarray:
    M = ctx.matrix(v, 4, 4, key)
    if not np.allclose(M[3], [0, 0, 0, 1], rtol=0, atol=1e-12):
        ctx.fail(key, f"expected the last row [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):
        err = float(np.max(np.abs(R @ R.T - np.eye(3))))
    if not err <= _RIGID_TOL:
        ctx.fail(key, f"expected a rigid transform (orthonormal rotation in the upper-left 3x3, "
                 f"|R R^T - I| = {err:.2g} > {_RIGID_TOL:g}); the board frame is in world units, not scaled")
    if np.linalg.det(R) < 0:
        ctx.fail(key, "expected a rotation, got a reflection (det R = -1)")
    return M


def _positive(ctx: Context, v, key: str, what: str) -> float:
    x = ctx.number(v, key, what)
    if x <= 0:
        ctx.fail(key, f"expected {what}, got {describe(v)}")
    return x


def load_markers(path) -> MarkersFile:
    """Read and validate a MARKERS.yaml (printed ArUco markers and/or ChArUco boards)."""
    path = os.fspath(path)
    ctx = Context(path)
    d = load_yaml(path)
    ctx.keys(d, _MARKERS_KEYS, ("dictionary",), "")
    dicts = aruco_dictionaries()
    name = d["dictionary"]
    if not isinstance(name, str) or name not in dicts:
        close = difflib.get_close_matches(str(name), list(dicts), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else " (an OpenCV aruco name such as 'DICT_4X4_50')"
        ctx.fail("dictionary", f"unknown dictionary {describe(name)}{hint}")
    import cv2

    dict_size = int(cv2.aruco.getPredefinedDictionary(dicts[name]).bytesList.shape[0])
    owner: dict = {}  # id -> where it was declared

    def claim(i: int, key: str, where: str):
        if i in owner:
            ctx.fail(key, f"marker id {i} is declared twice ({owner[i]} and {where})")
        owner[i] = where

    markers = []
    for k, item in ctx.records(d.get("markers"), "markers", "markers", _MARKER_KEYS):
        mid = item["id"]
        if isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid < dict_size:
            ctx.fail(f"{k}.id", f"expected a marker id from 0 to {dict_size - 1} ({name}), got {describe(mid)}")
        c = item["corners"]
        if not isinstance(c, (list, tuple)) or len(c) != 4:
            ctx.fail(f"{k}.corners", f"expected 4 corners [[x, y, z], ...] in OpenCV's order (top-left, "
                     f"top-right, bottom-right, bottom-left), got {describe(c)}")
        corners = ctx.matrix(c, 4, 3, f"{k}.corners")
        sides = np.linalg.norm(corners - np.roll(corners, -1, 0), axis=1)
        if not np.all(sides > 1e-12 * max(1.0, float(np.abs(corners).max()))):
            ctx.fail(f"{k}.corners", "expected 4 distinct corners (two of them coincide)")
        claim(int(mid), f"{k}.id", k)
        markers.append(MarkerSpec(int(mid), corners))

    boards = []
    for k, item in ctx.records(d.get("boards"), "boards", "boards", _BOARD_KEYS):
        ctx.choice(item["type"], f"{k}.type", ("charuco",))
        sq = item["squares"]
        if (not isinstance(sq, (list, tuple)) or len(sq) != 2
                or any(isinstance(s, bool) or not isinstance(s, int) or s < 2 for s in sq)):
            ctx.fail(f"{k}.squares", f"expected [columns, rows], two integers >= 2, got {describe(sq)}")
        square = _positive(ctx, item["square_length"], f"{k}.square_length", "a positive length (world units)")
        mlen = _positive(ctx, item["marker_length"], f"{k}.marker_length", "a positive length (world units)")
        if mlen >= square:
            ctx.fail(f"{k}.marker_length", f"expected a marker smaller than its square ({square:g}), got {mlen:g}")
        board = BoardSpec((int(sq[0]), int(sq[1])), square, mlen, _rigid(ctx, item["to_world"], f"{k}.to_world"))
        if board.ids.stop > dict_size:
            ctx.fail(f"{k}.squares", f"a {sq[0]}x{sq[1]} board needs {board.n_markers} marker ids but {name} "
                     f"has {dict_size}")
        for i in board.ids:
            claim(i, k, f"{k} (whose markers use ids {board.ids.start} to {board.ids.stop - 1})")
        boards.append(board)
    if not markers and not boards:
        ctx.fail("", "expected at least one entry in 'markers' or 'boards'")
    return MarkersFile(path, name, tuple(markers), tuple(boards))


def load_points(path) -> PointsFile:
    """Read clicked correspondences: POINTS.yaml (``points: [{pixel: [u, v], world: [x, y, z]}]``)
    or a CSV with the columns ``u, v, x, y, z`` (a header line naming them is optional)."""
    path = os.fspath(path)
    ctx = Context(path)
    if path.lower().endswith(".csv"):
        pix, wld = _points_csv(ctx, path)
    else:
        d = load_yaml(path)
        ctx.keys(d, ("points",), ("points",), "")
        pts = d["points"]
        if not isinstance(pts, (list, tuple)):
            ctx.fail("points", f"expected a list of {{pixel: [u, v], world: [x, y, z]}}, got {describe(pts)}")
        pix, wld = [], []
        for i, item in enumerate(pts):
            k = f"points[{i}]"
            item = ctx.mapping(item, k)
            ctx.keys(item, _POINT_KEYS, _POINT_KEYS, k)
            pix.append(ctx.vector(item["pixel"], 2, f"{k}.pixel", "[u, v] (pixels)"))
            wld.append(ctx.vector(item["world"], 3, f"{k}.world", "[x, y, z]"))
    if len(pix) < MIN_POINTS:
        ctx.fail("points", f"expected at least {MIN_POINTS} correspondences, got {len(pix)}")
    pix, wld = np.asarray(pix, np.float64).reshape(-1, 2), np.asarray(wld, np.float64).reshape(-1, 3)
    _, first = np.unique(wld, axis=0, return_index=True)
    if len(first) != len(wld):
        dup = sorted(set(range(len(wld))) - set(first.tolist()))[0]
        ctx.fail(f"points[{dup}].world", f"the world point {wld[dup].tolist()} is listed twice")
    return PointsFile(path, pix, wld)


def _points_csv(ctx: Context, path: str):
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    except FileNotFoundError:
        raise SceneError("file not found", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"cannot read the file ({exc})", path=path) from None
    cols = ["u", "v", "x", "y", "z"]
    if rows and [c.strip().lower() for c in rows[0]] == cols:
        rows, offset = rows[1:], 2
    else:
        offset = 1
    pix, wld = [], []
    for i, r in enumerate(rows):
        k = f"line {i + offset}"
        if len(r) != 5:
            ctx.fail(k, f"expected 5 columns u, v, x, y, z, got {len(r)}")
        try:
            vals = [float(c) for c in r]
        except ValueError:
            ctx.fail(k, f"expected 5 numbers u, v, x, y, z, got {', '.join(c.strip() for c in r)}")
        if not np.all(np.isfinite(vals)):
            ctx.fail(k, "expected finite numbers")
        pix.append(vals[:2])
        wld.append(vals[2:])
    return pix, wld


def load_intrinsics(path, width: int | None = None, height: int | None = None) -> Intrinsics:
    """Read INTRINSICS.yaml (the camera block without ``world_to_camera``); with ``width`` and
    ``height`` given (the photo's), a different size is an error."""
    # lazily: scene pulls in the image and mesh readers
    from ..scene import parse_distortion

    path = os.fspath(path)
    ctx = Context(path)
    d = load_yaml(path)
    ctx.keys(d, _INTRINSICS_KEYS, ("K", "width", "height"), "")
    w, h = ctx.integer(d["width"], "width"), ctx.integer(d["height"], "height")
    K = ctx.matrix(d["K"], 3, 3, "K")
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        ctx.fail("K", "expected an OpenCV intrinsics matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        ctx.fail("K", f"expected positive focal lengths fx, fy, got {K[0, 0]:g}, {K[1, 1]:g}")
    dist = parse_distortion(ctx, d.get("dist"), "dist")
    if width is not None and (w, h) != (width, height):
        ctx.fail("width", f"the intrinsics are for a {w}x{h} image but the photo is {width}x{height} "
                 "(width x height)")
    return Intrinsics(K, w, h, dist, f"given ({os.path.basename(path)})")
