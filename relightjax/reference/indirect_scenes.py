"""Reference scenes where light bounces (ground truth for :mod:`relightjax.transport`).

Registered in :data:`relightjax.reference.scenes.FAMILIES` beside the courtyard, room and clutter:

- :func:`colour_room`: a closed room with strongly coloured walls (red left, green right, white
  elsewhere: colour bleeding) lit by two point lamps; targets move a lamp, switch one off and
  change a lamp's colour.
- :func:`window_room`: a room whose only opening is a window in the left wall, lit by the sun and
  the sky through it: a sun patch on the floor lights the room. Targets move the sun (the patch
  moves) and lower it.
- :func:`bright_yard`: outdoors, two walls at a corner on a bright concrete ground; the original
  sun leaves one wall in shadow, lit by the sunlit ground in front of it. Targets move the sun
  round (the shadowed wall comes into the sun) and lower it.

Nothing here is tuned to relightjax: the ambient of each lighting is the sky's irradiance on an
unoccluded surface (docs/formats.md), zero in a closed room.
"""

from __future__ import annotations


from . import mitsuba as rm
from . import shapes


def _tex():
    from .scenes import textures

    return textures()


def _walls(X, Y, Z, names_albedo, tile=2.0, window=None):
    """Floor, ceiling and four walls of the box ``[-X, X] x [-Y, Y] x [0, Z]``, normals inward.
    ``window``: ``(y0, y1, z0, z1)`` an opening in the left wall (x = -X)."""
    r = shapes.rect
    geo = {
        "floor": r([0, 0, 0], [1, 0, 0], [0, 1, 0], 2 * X, 2 * Y, tile=1.5),
        "ceiling": r([0, 0, Z], [0, 1, 0], [1, 0, 0], 2 * Y, 2 * X, tile=tile),
        "wall_back": r([0, Y, Z / 2], [-1, 0, 0], [0, 0, 1], 2 * X, Z, tile=tile),
        "wall_front": r([0, -Y, Z / 2], [1, 0, 0], [0, 0, 1], 2 * X, Z, tile=tile),
        "wall_right": r([X, 0, Z / 2], [0, 1, 0], [0, 0, 1], 2 * Y, Z, tile=tile),
    }
    if window is None:
        geo["wall_left"] = r([-X, 0, Z / 2], [0, -1, 0], [0, 0, 1], 2 * Y, Z, tile=tile)
    else:
        y0, y1, z0, z1 = window
        pieces = [  # the wall around the opening: below, above, and the two sides
            r([-X, 0, z0 / 2], [0, -1, 0], [0, 0, 1], 2 * Y, z0, tile=tile),
            r([-X, 0, (z1 + Z) / 2], [0, -1, 0], [0, 0, 1], 2 * Y, Z - z1, tile=tile),
            r([-X, (y0 - Y) / 2, (z0 + z1) / 2], [0, -1, 0], [0, 0, 1], y0 + Y, z1 - z0, tile=tile),
            r([-X, (y1 + Y) / 2, (z0 + z1) / 2], [0, -1, 0], [0, 0, 1], Y - y1, z1 - z0, tile=tile),
        ]
        geo["wall_left"] = shapes.concatenate(pieces)
    return [rm.Part(k, geo[k], names_albedo[k]) for k in geo]


def colour_room(width: int = 640, height: int = 480) -> rm.SceneDescription:
    """Closed room with a red and a green wall, lit by two point lamps (colour bleeding)."""
    tex = _tex()
    X, Y, Z = 2.5, 2.0, 2.6
    white = shapes.albedo_texture(tex["gravel"], [0.75, 0.74, 0.70], contrast=0.08)
    alb = {"floor": shapes.albedo_texture(tex["grass"], [0.55, 0.50, 0.42], contrast=0.3), "ceiling": white,
           "wall_back": white, "wall_front": white,
           "wall_left": shapes.albedo_texture(tex["gravel"], [0.70, 0.12, 0.10], contrast=0.1),
           "wall_right": shapes.albedo_texture(tex["gravel"], [0.12, 0.60, 0.15], contrast=0.1)}
    parts = _walls(X, Y, Z, alb)
    parts += [
        rm.Part("block", shapes.box([-0.9, 0.6, 0.5], [0.8, 0.8, 1.0], tile=0.6), (0.70, 0.70, 0.68)),
        rm.Part("crate", shapes.box([1.1, -0.2, 0.3], [0.7, 0.9, 0.6], tile=0.6), (0.55, 0.42, 0.25)),
    ]
    camera = rm.LookAtCamera(origin=(0.3, -1.9, 1.6), target=(-0.1, 1.5, 0.8), up=(0, 0, 1), fov_deg=82.0,
                             width=width, height=height, principal_offset=(0.01, -0.01))
    lamp = rm.point([-0.8, -0.3, 2.3], [6.0, 5.8, 5.4])
    side = rm.point([1.8, 1.2, 1.4], [2.0, 2.0, 2.0])
    L = lambda *lamps: {"ambient": [0.0, 0.0, 0.0], "lights": list(lamps)}
    targets = {"lamp_moved": L(rm.point([1.4, 1.3, 2.2], [6.0, 5.8, 5.4]), side),
               "one_off": L(side),
               "warm": L(lamp, rm.point([1.8, 1.2, 1.4], [4.0, 2.2, 0.8]))}
    return rm.SceneDescription(parts, camera, L(lamp, side), targets)


def window_room(width: int = 640, height: int = 480) -> rm.SceneDescription:
    """Room lit by the sun and the sky through a window in its left wall."""
    tex = _tex()
    X, Y, Z = 2.5, 2.0, 2.6
    plaster = shapes.albedo_texture(tex["gravel"], [0.72, 0.70, 0.64], contrast=0.08)
    alb = {"floor": shapes.albedo_texture(tex["grass"], [0.50, 0.40, 0.28], contrast=0.3), "ceiling": plaster,
           "wall_back": shapes.albedo_texture(tex["brick"], [0.60, 0.40, 0.32], contrast=0.3), "wall_front": plaster,
           "wall_left": plaster, "wall_right": plaster}
    parts = _walls(X, Y, Z, alb, window=(-0.9, 0.7, 0.9, 2.1))
    parts += [
        rm.Part("table", shapes.box([0.6, 0.4, 0.4], [1.0, 0.7, 0.8], tile=0.6), (0.45, 0.32, 0.20)),
        rm.Part("cabinet", shapes.box([2.1, 1.4, 0.8], [0.6, 0.8, 1.6], tile=0.6), (0.65, 0.66, 0.62)),
    ]
    camera = rm.LookAtCamera(origin=(2.1, -1.8, 1.7), target=(-0.8, 0.8, 0.7), up=(0, 0, 1), fov_deg=80.0,
                             width=width, height=height, principal_offset=(-0.01, 0.01))
    sky = [0.5, 0.6, 0.8]
    L = lambda d, e, a=sky: {"ambient": list(a), "lights": [rm.sun(d, e)]}
    targets = {"sun_moved": L([-0.75, 0.35, 0.55], [4.0, 3.8, 3.5]),
               "sun_low": L([-0.9, -0.25, 0.3], [3.5, 2.4, 1.3], [0.3, 0.3, 0.4])}
    return rm.SceneDescription(parts, camera, L([-0.7, -0.3, 0.65], [4.0, 3.8, 3.5]), targets)


def bright_yard(width: int = 640, height: int = 480) -> rm.SceneDescription:
    """Two walls at a corner on a bright ground, one of them in the shadow of the original sun."""
    tex = _tex()
    concrete = shapes.albedo_texture(tex["gravel"], [0.62, 0.60, 0.56], contrast=0.25)
    plaster = shapes.albedo_texture(tex["gravel"], [0.70, 0.66, 0.58], contrast=0.12)
    r = shapes.rect
    parts = [
        rm.Part("ground", r([0, 0, 0], [1, 0, 0], [0, 1, 0], 24.0, 24.0, tile=2.0), concrete),
        rm.Part("wall_back", r([0.0, 3.0, 1.5], [1, 0, 0], [0, 0, 1], 8.0, 3.0, tile=3.0), plaster),
        rm.Part("wall_left", r([-4.0, 0.0, 1.5], [0, 1, 0], [0, 0, 1], 6.0, 3.0, tile=3.0),
                shapes.albedo_texture(tex["brick"], [0.62, 0.40, 0.30], contrast=0.3)),
        rm.Part("crate", shapes.box([0.8, 1.2, 0.4], [1.0, 0.8, 0.8]), (0.50, 0.36, 0.22)),
        rm.Part("pillar", shapes.box([-2.0, 1.0, 1.0], [0.5, 0.5, 2.0]), (0.60, 0.58, 0.55)),
    ]
    camera = rm.LookAtCamera(origin=(3.0, -5.0, 3.6), target=(-1.0, 0.9, 0.9), up=(0, 0, 1), fov_deg=62.0,
                             width=width, height=height, principal_offset=(0.01, 0.01))
    sky = [0.5, 0.6, 0.8]
    # the original sun is behind the back wall's plane and right of the left wall: the back wall
    # is in shadow and faces sunlit ground
    L = lambda d, e, a=sky: {"ambient": list(a), "lights": [rm.sun(d, e)]}
    targets = {"sun_moved": L([-0.45, -0.6, 0.65], [3.0, 2.9, 2.7]),
               "sun_low": L([0.5, -0.8, 0.25], [2.6, 1.8, 1.0], [0.35, 0.35, 0.45])}
    return rm.SceneDescription(parts, camera, L([0.6, 0.35, 0.7], [3.0, 2.9, 2.7]), targets)


INDIRECT_FAMILIES = {"colour_room": colour_room, "window_room": window_room, "bright_yard": bright_yard}
