"""Reference scene families for the accuracy experiment (``experiments/accuracy.py``).

Each family is a function ``(width, height, **options) -> SceneDescription`` (see
:mod:`relightjax.reference.mitsuba`), seeded and deterministic, with textured Lambertian albedo
(scikit-image's sample textures) and at least two target lightings:

- :func:`courtyard`: outdoors, sun (0.53 deg disc) and sky; the validation courtyard of
  ``experiments/make_validation_scene.py`` (grass, plastered walls meeting at a corner, a pillar,
  a crate, a cube, the calibration card) - the paper's case. Targets: ``sun_moved``, ``sun_low``
  (low warm sun, weak sky) and ``overcast`` (same sun direction, dimmer sun, brighter sky: an
  intensity-only change that reuses the baked sun term).
- :func:`room`: indoors, a closed room (floor, four walls, ceiling) lit by two point lamps, with
  furniture boxes and bright walls, so a large share of the light is interreflected. Nothing
  leaves a closed room, so Mitsuba's sky reaches nothing; the ``ambient`` of each lighting is the
  operator's estimate of the interreflected fill, the integrating-sphere formula
  ``I_a = rho / (1 - rho) * Phi / A`` (area-weighted mean albedo ``rho``, lamp flux
  ``Phi = sum 4 pi I``, room surface ``A``; :func:`interreflection_ambient`), computed from the
  description only, never from a render. Targets: ``lamp_moved`` (the ceiling lamp moves to the
  other end of the room) and ``one_off_warm`` (the ceiling lamp off, the floor lamp warm orange).
- :func:`clutter`: outdoors, many objects (icospheres, cylinders, rotated boxes scattered
  without overlap by a seeded generator) on a gridded ground: tens of thousands of triangles. Sun and
  sky; targets ``sun_moved`` and ``sun_low``.

The all-white direct renders of ``white/`` (the oracle ratio) are written by
:func:`relightjax.reference.mitsuba.write_bundle`.
"""

from __future__ import annotations

import numpy as np

from . import mitsuba as rm
from . import shapes

CARD_ALBEDO = 0.8


def textures() -> dict:
    """The reference scenes' albedo texture sources (scikit-image's sample images, grey uint8):
    ``{"grass", "gravel", "brick"}``."""
    from skimage import data

    return {"grass": data.grass(), "gravel": data.gravel(), "brick": np.rot90(data.brick())}


def courtyard(width: int = 640, height: int = 480, gnomon_card: bool = False,
              overcast: bool = True) -> rm.SceneDescription:
    """Outdoor courtyard under sun and sky (the validation scene, plus an ``overcast`` target).

    ``gnomon_card``: the sundial calibration card (its fin's shadow makes the sun identifiable for
    the light fit) instead of the three-face card the accuracy tables were measured with."""
    tex = textures()
    grass = shapes.albedo_texture(tex["grass"], [0.22, 0.30, 0.12], contrast=0.5)
    plaster = shapes.albedo_texture(tex["gravel"], [0.62, 0.58, 0.50], contrast=0.12)
    parts = [
        rm.Part("ground", shapes.rect([0, 0, 0], [1, 0, 0], [0, 1, 0], 24.0, 24.0, tile=2.0), grass),
        rm.Part("wall_back", shapes.rect([-0.5, 3.0, 1.4], [1, 0, 0], [0, 0, 1], 7.0, 2.8, tile=3.0), plaster),
        rm.Part("wall_left", shapes.rect([-4.0, -0.5, 1.4], [0, 1, 0], [0, 0, 1], 7.0, 2.8, tile=3.0), plaster),
        rm.Part("pillar", shapes.box([-1.6, 1.6, 1.0], [0.4, 0.4, 2.0]), (0.55, 0.50, 0.45)),
        rm.Part("crate", shapes.box([0.9, 1.4, 0.3], [1.0, 0.7, 0.6]), (0.45, 0.30, 0.18)),
        rm.Part("cube", shapes.box([-0.9, -0.2, 0.225], [0.45, 0.45, 0.45]), (0.2, 0.35, 0.6)),
        rm.Part("card", (shapes.calibration_card_gnomon if gnomon_card else shapes.calibration_card)(0.6, -0.9),
                (CARD_ALBEDO,) * 3),
    ]
    camera = rm.LookAtCamera(origin=(3.2, -4.6, 4.1), target=(-0.8, 0.7, 0.5), up=(0, 0, 1),
                             fov_deg=62.0, width=width, height=height, principal_offset=(-0.015, 0.02))
    sun_o = [0.7, 0.15, 0.7]
    original = {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun(sun_o, [3.0, 2.9, 2.7])]}
    targets = {
        "sun_moved": {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([-0.5, -0.35, 0.43], [3.0, 2.9, 2.7])]},
        "sun_low": {"ambient": [0.35, 0.35, 0.45], "lights": [rm.sun([0.8, -0.5, 0.2], [2.4, 1.6, 0.9])]},
        **({"overcast": {"ambient": [1.1, 1.15, 1.25], "lights": [rm.sun(sun_o, [0.9, 0.9, 0.85])]}}
           if overcast else {}),
    }
    return rm.SceneDescription(parts, camera, original, targets,
                               calibration={"parts": ["card"], "albedo": [CARD_ALBEDO] * 3})


# ----------------------------------------------------------------------------------------------
# room
# ----------------------------------------------------------------------------------------------

ROOM = (6.0, 5.0, 2.8)  # x, y, z extent; floor at z = 0, centred on x = y = 0


def mean_albedo(parts) -> np.ndarray:
    """Area-weighted mean albedo (RGB) of ``parts`` (textures: their mean)."""
    tot, area = np.zeros(3), 0.0
    for p in parts:
        a = float(p.mesh.area)
        rho = np.asarray(p.albedo, np.float64).reshape(-1, 3).mean(0)
        tot += a * rho
        area += a
    return tot / area


def interreflection_ambient(parts, lamps) -> list:
    """Integrating-sphere estimate of the mean interreflected irradiance in a closed room:
    ``rho / (1 - rho) * Phi / A`` per channel, with ``Phi = sum 4 pi I`` over the point ``lamps``
    (docs/formats.md light dicts) and ``A`` the total surface of ``parts`` (one side)."""
    rho = mean_albedo(parts)
    area = sum(float(p.mesh.area) for p in parts)
    flux = sum(4 * np.pi * np.asarray(l["intensity"], np.float64) for l in lamps)
    return [float(x) for x in rho / (1 - rho) * flux / area]


def room(width: int = 640, height: int = 480) -> rm.SceneDescription:
    """Closed room lit by two point lamps (strong interreflection)."""
    tex = textures()
    X, Y, Z = ROOM[0] / 2, ROOM[1] / 2, ROOM[2]
    plaster = shapes.albedo_texture(tex["gravel"], [0.78, 0.74, 0.66], contrast=0.10)
    brick = shapes.albedo_texture(tex["brick"], [0.62, 0.36, 0.26], contrast=0.45)
    floor = shapes.albedo_texture(tex["grass"], [0.46, 0.34, 0.22], contrast=0.35)
    fabric = shapes.albedo_texture(tex["gravel"], [0.20, 0.32, 0.55], contrast=0.5)
    wood = shapes.albedo_texture(tex["grass"], [0.50, 0.36, 0.22], contrast=0.3)
    r = shapes.rect
    table = shapes.concatenate(
        [shapes.box([0.7, 0.5, 0.72], [1.4, 0.8, 0.06], tile=0.7, bottom=True)]
        + [shapes.box([0.7 + sx * 0.62, 0.5 + sy * 0.32, 0.345], [0.06, 0.06, 0.69], tile=0.7)
           for sx in (-1, 1) for sy in (-1, 1)])
    sofa = shapes.concatenate([shapes.box([-1.7, 1.7, 0.22], [2.0, 0.9, 0.44], tile=0.6),
                               shapes.box([-1.7, 2.25, 0.45], [2.0, 0.2, 0.9], tile=0.6),
                               shapes.box([-2.6, 1.7, 0.33], [0.2, 0.9, 0.66], tile=0.6),
                               shapes.box([-0.8, 1.7, 0.33], [0.2, 0.9, 0.66], tile=0.6)])
    parts = [
        rm.Part("floor", r([0, 0, 0], [1, 0, 0], [0, 1, 0], 2 * X, 2 * Y, tile=1.5), floor),
        rm.Part("ceiling", r([0, 0, Z], [0, 1, 0], [1, 0, 0], 2 * Y, 2 * X, tile=2.0), plaster),
        rm.Part("wall_back", r([0, Y, Z / 2], [-1, 0, 0], [0, 0, 1], 2 * X, Z, tile=1.6), brick),
        rm.Part("wall_front", r([0, -Y, Z / 2], [1, 0, 0], [0, 0, 1], 2 * X, Z, tile=2.0), plaster),
        rm.Part("wall_left", r([-X, 0, Z / 2], [0, -1, 0], [0, 0, 1], 2 * Y, Z, tile=2.0), plaster),
        rm.Part("wall_right", r([X, 0, Z / 2], [0, 1, 0], [0, 0, 1], 2 * Y, Z, tile=2.0), plaster),
        rm.Part("sofa", sofa, fabric),
        rm.Part("table", table, wood),
        rm.Part("shelf", shapes.box([2.6, 1.6, 0.95], [0.7, 0.45, 1.9], tile=0.8), wood),
        rm.Part("cube", shapes.box([-0.2, -0.6, 0.2], [0.4, 0.4, 0.4]), (0.70, 0.68, 0.62)),
        rm.Part("card", shapes.calibration_card(-1.3, -0.5, size=0.3), (CARD_ALBEDO,) * 3),
    ]
    camera = rm.LookAtCamera(origin=(0.5, -2.35, 1.85), target=(-0.2, 1.2, 0.7), up=(0, 0, 1),
                             fov_deg=80.0, width=width, height=height, principal_offset=(0.01, -0.01))
    ceiling_lamp = rm.point([-1.0, 0.4, 2.45], [5.0, 4.7, 4.2])
    floor_lamp = rm.point([2.1, -0.4, 1.45], [2.6, 2.6, 2.6])
    moved = rm.point([1.6, 1.4, 2.3], [5.0, 4.7, 4.2])
    warm = rm.point([2.1, -0.4, 1.45], [4.0, 2.4, 1.0])

    def lighting(lamps):
        return {"ambient": interreflection_ambient(parts, lamps), "lights": lamps}

    targets = {"lamp_moved": lighting([moved, floor_lamp]), "one_off_warm": lighting([warm])}
    return rm.SceneDescription(parts, camera, lighting([ceiling_lamp, floor_lamp]), targets,
                               calibration={"parts": ["card"], "albedo": [CARD_ALBEDO] * 3})


# ----------------------------------------------------------------------------------------------
# clutter
# ----------------------------------------------------------------------------------------------

def clutter(width: int = 640, height: int = 480, n_spheres: int = 16, n_cylinders: int = 12,
            n_boxes: int = 14, subdivisions: int = 3, sections: int = 48, seed: int = 0) -> rm.SceneDescription:
    """Many objects scattered on a gridded ground (``20 * 4**subdivisions`` triangles per sphere;
    the defaults give about 24,000 triangles), sun and sky."""
    tex = textures()
    rng = np.random.default_rng(seed)
    placed: list = []  # (x, y, footprint radius)

    def place(rad, lo=(-4.2, -2.6), hi=(4.2, 4.6)):
        for _ in range(2000):
            x, y = rng.uniform(lo, hi)
            if all(np.hypot(x - a, y - b) > rad + c + 0.08 for a, b, c in placed):
                placed.append((x, y, rad))
                return x, y
        raise RuntimeError("clutter: no room left for another object")

    groups = {k: [] for k in ("spheres_a", "spheres_b", "cylinders_a", "cylinders_b", "boxes_a", "boxes_b")}
    for i in range(n_spheres):
        rad = rng.uniform(0.22, 0.5)
        x, y = place(rad)
        groups[("spheres_a", "spheres_b")[i % 2]].append(shapes.icosphere([x, y, 0.97 * rad], rad, subdivisions,
                                                                          tile=0.5))
    for i in range(n_cylinders):
        rad, h = rng.uniform(0.12, 0.32), rng.uniform(0.4, 1.6)
        x, y = place(rad)
        groups[("cylinders_a", "cylinders_b")[i % 2]].append(shapes.cylinder([x, y, 0.0], rad, h, sections, tile=0.5))
    for i in range(n_boxes):
        s = rng.uniform([0.25, 0.25, 0.2], [0.8, 0.8, 0.9])
        x, y = place(0.5 * float(np.hypot(s[0], s[1])))
        b = shapes.box([x, y, s[2] / 2], s, tile=0.5)
        groups[("boxes_a", "boxes_b")[i % 2]].append(shapes.rotated_z(b, rng.uniform(0, np.pi), [x, y, 0]))
    albedo = {
        "spheres_a": shapes.albedo_texture(tex["brick"], [0.62, 0.30, 0.22], contrast=0.5),
        "spheres_b": shapes.albedo_texture(tex["gravel"], [0.70, 0.68, 0.62], contrast=0.3),
        "cylinders_a": shapes.albedo_texture(tex["grass"], [0.20, 0.36, 0.58], contrast=0.4),
        "cylinders_b": shapes.albedo_texture(tex["gravel"], [0.64, 0.56, 0.22], contrast=0.3),
        "boxes_a": shapes.albedo_texture(tex["grass"], [0.48, 0.34, 0.20], contrast=0.4),
        "boxes_b": shapes.albedo_texture(tex["brick"], [0.35, 0.52, 0.30], contrast=0.4),
    }
    ground = shapes.albedo_texture(tex["gravel"], [0.42, 0.38, 0.31], contrast=0.35)
    # the ground as a 1 m grid (1,800 triangles): the per-vertex variant interpolates inside a
    # triangle, and two 30 m triangles could not carry the objects' shadows
    parts = [rm.Part("ground", shapes.grid([0, 1, 0], [1, 0, 0], [0, 1, 0], 30.0, 30.0, 30, 30, tile=2.5), ground)]
    parts += [rm.Part(k, shapes.concatenate(v), albedo[k]) for k, v in groups.items() if v]
    camera = rm.LookAtCamera(origin=(1.2, -8.2, 5.6), target=(0.0, 1.0, 0.2), up=(0, 0, 1),
                             fov_deg=58.0, width=width, height=height, principal_offset=(0.01, 0.015))
    original = {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([0.45, -0.35, 0.82], [3.0, 2.9, 2.7])]}
    targets = {
        "sun_moved": {"ambient": [0.6, 0.7, 0.9], "lights": [rm.sun([-0.65, 0.1, 0.55], [3.0, 2.9, 2.7])]},
        "sun_low": {"ambient": [0.35, 0.35, 0.45], "lights": [rm.sun([0.35, 0.9, 0.28], [2.4, 1.6, 0.9])]},
    }
    return rm.SceneDescription(parts, camera, original, targets)


FAMILIES = {"courtyard": courtyard, "room": room, "clutter": clutter}


def build(name: str, width: int, height: int, **options) -> rm.SceneDescription:
    """The scene family ``name`` (one of :data:`FAMILIES`) at ``width x height``."""
    if name not in FAMILIES:
        raise KeyError(f"unknown scene family {name!r} (expected one of {sorted(FAMILIES)})")
    return FAMILIES[name](width, height, **options)


def num_triangles(desc: rm.SceneDescription) -> int:
    return int(sum(len(p.mesh.faces) for p in desc.parts))


# ----------------------------------------------------------------------------------------------
# charuco: a printed ChArUco board (and single ArUco markers) placed in the courtyard
# ----------------------------------------------------------------------------------------------

BOARD_ALBEDO = (0.03, 0.80)  # albedo of the printed black and white


def printed_aruco(image_u8: np.ndarray, to_world, size_xy, margin: float = 0.0,
                  name: str = "board") -> rm.Part:
    """A flat printed sheet: ``image_u8 (h, w)`` (an image from ``cv2.aruco``, row 0 on top) as the
    albedo of a rectangle whose OpenCV board frame (x along the image's columns, y down its rows,
    z = x cross y into the sheet, origin at the image's top-left corner) ``to_world (4, 4)`` places
    in the world; ``size_xy`` its extent along x and y (world units) and ``margin`` a white paper
    border around it. The front (printed) face looks along ``-z`` of the board frame and the
    sheet lies exactly in its z = 0 plane (lift ``to_world`` off the surface the sheet lies on:
    a declared frame 1.5 mm off the rendered sheet shifts the corners by 0.2 px at 6 m)."""
    T = np.asarray(to_world, np.float64)
    sx, sy = (float(s) for s in size_xy)
    m = float(margin)
    h, w = image_u8.shape[:2]
    px = w / sx  # texture pixels per world unit
    pad = int(round(m * px))
    img = np.pad(np.asarray(image_u8), ((pad, pad), (pad, pad)), constant_values=255)
    lo, hi = BOARD_ALBEDO
    tex = (lo + (hi - lo) * (img.astype(np.float32) / 255.0))[..., None].repeat(3, -1)
    # corners in the board frame: top-left, top-right, bottom-right, bottom-left of the sheet
    B = np.array([[-m, -m], [sx + m, -m], [sx + m, sy + m], [-m, sy + m]])
    P = np.c_[B, np.zeros(4), np.ones(4)] @ T.T
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], np.float64)  # trimesh: v = 0 is the bottom row
    # winding: front normal along -z of the board frame (x cross y = +z points into the sheet)
    mesh = shapes.textured_mesh(P[:, :3], [[0, 2, 1], [0, 3, 2]], uv)
    return rm.Part(name, mesh, tex)


def charuco_courtyard(width: int = 1024, height: int = 768, squares=(5, 4), square_length: float = 0.25,
                      marker_length: float = 0.19, dictionary: str = "DICT_4X4_50", wall_markers: bool = True,
                      px_per_square: int = 120):
    """The :func:`courtyard` with a ChArUco board (``cv2.aruco.CharucoBoard``, spanning about a
    fifth of the image width) lying on the ground in front of the card and, with ``wall_markers``,
    two single ArUco markers on the back and left walls (ids after the board's).

    Returns ``(SceneDescription, markers)``: ``markers`` is the MARKERS.yaml mapping
    (docs/formats.md, "Camera calibration inputs") that declares where they are."""
    import dataclasses

    import cv2

    desc = courtyard(width, height, overcast=False)
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    board = cv2.aruco.CharucoBoard(tuple(squares), square_length, marker_length, d)
    nx, ny = squares
    img = board.generateImage((nx * px_per_square, ny * px_per_square), marginSize=0, borderBits=1)
    # on the ground, printed face up: board x -> world +x, board y -> world -y (z = -z: into the ground)
    origin = np.array([-1.5, -0.9, 0.0015])  # 1.5 mm above the ground: no coplanar surfaces
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = [1, 0, 0], [0, -1, 0], [0, 0, -1], origin
    parts = [p for p in desc.parts]
    parts.append(printed_aruco(img, T, (nx * square_length, ny * square_length), margin=0.5 * square_length))
    markers = {"dictionary": dictionary, "markers": [],
               "boards": [{"type": "charuco", "squares": [int(nx), int(ny)], "square_length": float(square_length),
                           "marker_length": float(marker_length), "to_world": T.tolist()}]}
    if wall_markers:
        first = len(board.getIds())
        size = 0.5
        # back wall (y = 3, faces -y): marker x -> +x, y -> -z; left wall (x = -4, faces +x): x -> +y, y -> -z
        for k, (o, ax, ay) in enumerate([((-1.0, 3.0, 2.0), (1, 0, 0), (0, 0, -1)),
                                         ((-4.0, 0.6, 2.1), (0, 1, 0), (0, 0, -1))]):
            mid = first + k
            mimg = cv2.aruco.generateImageMarker(d, mid, 6 * 40)
            Tm = np.eye(4)
            Tm[:3, 0], Tm[:3, 1] = ax, ay
            Tm[:3, 2] = np.cross(ax, ay)
            Tm[:3, 3] = np.asarray(o, np.float64) - 0.0015 * Tm[:3, 2]
            parts.append(printed_aruco(mimg, Tm, (size, size), margin=0.1, name=f"marker{mid}"))
            corners = np.c_[[[0, 0], [size, 0], [size, size], [0, size]], np.zeros(4), np.ones(4)] @ Tm.T
            markers["markers"].append({"id": int(mid), "corners": corners[:, :3].tolist()})
    if not markers["markers"]:
        del markers["markers"]
    # principal point at the image centre: the model a focal-only estimate assumes
    cam = dataclasses.replace(desc.camera, principal_offset=(0.0, 0.0))
    desc = rm.SceneDescription(parts, cam, desc.original, desc.targets, desc.calibration)
    return desc, markers


from .indirect_scenes import INDIRECT_FAMILIES  # noqa: E402 - registered after the base families

FAMILIES.update(INDIRECT_FAMILIES)
