"""Small flat-shaded meshes with UVs and albedo textures for building reference scenes.

Every builder returns a ``trimesh.Trimesh`` made with ``process=False`` (vertices are not merged,
so each face keeps its own UVs) whose winding gives the outward / front normal by the right-hand
rule. UVs follow trimesh's convention (``v`` up: ``v = 0`` is the bottom row of a texture) and are
in units of ``tile`` metres, so a texture repeats every ``tile`` metres on every face.
"""

from __future__ import annotations

import numpy as np
import trimesh


def textured_mesh(vertices, faces, uv) -> trimesh.Trimesh:
    """A ``trimesh.Trimesh`` of these vertices, faces and per-vertex ``uv`` as given (``process=False``)."""
    return trimesh.Trimesh(
        vertices=np.asarray(vertices, np.float64),
        faces=np.asarray(faces, np.int64),
        visual=trimesh.visual.TextureVisuals(uv=np.asarray(uv, np.float64)),
        process=False,
    )


def quad(p0, p1, p2, p3, tile: float = 1.0) -> trimesh.Trimesh:
    """Planar quad ``p0 p1 p2 p3`` (counter-clockwise seen from the front); ``u`` along p0->p1."""
    P = np.asarray([p0, p1, p2, p3], np.float64)
    su = np.linalg.norm(P[1] - P[0]) / tile
    sv = np.linalg.norm(P[3] - P[0]) / tile
    return textured_mesh(P, [[0, 1, 2], [0, 2, 3]], [[0, 0], [su, 0], [su, sv], [0, sv]])


def rect(centre, u_axis, v_axis, size_u: float, size_v: float, tile: float = 1.0) -> trimesh.Trimesh:
    """Rectangle centred at ``centre`` spanning ``size_u`` along ``u_axis`` and ``size_v`` along
    ``v_axis``; its front normal is ``u_axis x v_axis``."""
    c = np.asarray(centre, np.float64)
    u = np.asarray(u_axis, np.float64)
    v = np.asarray(v_axis, np.float64)
    u = u / np.linalg.norm(u) * (size_u / 2)
    v = v / np.linalg.norm(v) * (size_v / 2)
    return quad(c - u - v, c + u - v, c + u + v, c - u + v, tile)


def triangle(p0, p1, p2, tile: float = 1.0) -> trimesh.Trimesh:
    """One triangle; front normal ``(p1 - p0) x (p2 - p0)``."""
    P = np.asarray([p0, p1, p2], np.float64)
    e = (P[1] - P[0]) / np.linalg.norm(P[1] - P[0])
    n = np.cross(P[1] - P[0], P[2] - P[0])
    f = np.cross(n / np.linalg.norm(n), e)
    uv = np.stack([(P - P[0]) @ e, (P - P[0]) @ f], axis=1) / tile
    return textured_mesh(P, [[0, 1, 2]], uv)


def box(centre, size, tile: float = 1.0, bottom: bool = False) -> trimesh.Trimesh:
    """Axis-aligned box with outward faces (24 vertices); ``bottom=False`` drops the bottom face
    (a box standing on the ground never shows it, and it would coincide with the ground)."""
    c = np.asarray(centre, np.float64)
    h = np.asarray(size, np.float64) / 2
    ex, ey, ez = np.eye(3)
    faces = [
        (c + h[0] * ex, ey, ez, 2 * h[1], 2 * h[2]),
        (c - h[0] * ex, -ey, ez, 2 * h[1], 2 * h[2]),
        (c + h[1] * ey, -ex, ez, 2 * h[0], 2 * h[2]),
        (c - h[1] * ey, ex, ez, 2 * h[0], 2 * h[2]),
        (c + h[2] * ez, ex, ey, 2 * h[0], 2 * h[1]),
    ]
    if bottom:
        faces.append((c - h[2] * ez, -ex, ey, 2 * h[0], 2 * h[1]))
    return concatenate([rect(*f, tile=tile) for f in faces])


def concatenate(meshes) -> trimesh.Trimesh:
    """Join meshes into one, keeping every vertex and UV (no merging)."""
    V, F, UV, n = [], [], [], 0
    for m in meshes:
        V.append(np.asarray(m.vertices))
        F.append(np.asarray(m.faces) + n)
        UV.append(np.asarray(m.visual.uv))
        n += len(m.vertices)
    return textured_mesh(np.concatenate(V), np.concatenate(F), np.concatenate(UV))


def calibration_card(x: float, y: float, size: float = 0.3, lift: float = 0.003,
                     tilt_normal=(-0.5, -0.5, 0.7)) -> trimesh.Trimesh:
    """A white calibration object standing on the ground plane ``z = 0`` near ``(x, y)``, one mesh:
    a horizontal square (normal +z, ``lift`` above the ground so it does not coincide with it),
    a vertical square on its far edge facing -y, and a triangle to its +x side whose front normal
    is ``tilt_normal`` (so the three pieces see a light from different angles, as in the paper's
    section 5)."""
    flat = rect([x, y, lift], [1, 0, 0], [0, 1, 0], size, size)
    upright = rect([x, y + size / 2, lift + size / 2], [1, 0, 0], [0, 0, 1], size, size)
    n = np.asarray(tilt_normal, np.float64)
    n /= np.linalg.norm(n)
    nh = np.array([n[0], n[1], 0.0]) / np.hypot(n[0], n[1])
    b = np.array([-nh[1], nh[0], 0.0])  # base edge, on the ground
    w = np.cross(n, b)  # up the triangle; (p1 - p0) x (p2 - p0) = n by construction
    c = np.array([x + 0.75 * size + 0.1, y, lift])
    tri = triangle(c - 0.6 * size * b, c + 0.6 * size * b, c + 1.1 * size * w)
    return concatenate([flat, upright, tri])


def calibration_card_gnomon(x: float, y: float, size: float = 0.3, lift: float = 0.003) -> trimesh.Trimesh:
    """The calibration object of two quads and a triangle, built so the sun is identifiable from
    its pixels alone: a horizontal square (normal +z), a vertical square on its far edge (facing
    -y) and a vertical right-triangle fin standing on the horizontal square along its diagonal
    (front normal (1, -1, 0)/sqrt 2), whose shadow - a sundial's gnomon - falls on the card for
    most sun positions. Three orientations alone leave a one-parameter family of sun directions
    (three cosines for two direction and two intensity unknowns up to an affine map); the
    fin's shadow edge removes it."""
    flat = rect([x, y, lift], [1, 0, 0], [0, 1, 0], size, size)
    upright = rect([x, y + size / 2, lift + size / 2], [1, 0, 0], [0, 0, 1], size, size)
    b = np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0)
    c0 = np.array([x - 0.3 * size, y - 0.3 * size, lift])
    c1 = c0 + 0.45 * size * b
    apex = c1 + np.array([0.0, 0.0, 0.7 * size])
    return concatenate([flat, upright, triangle(c0, c1, apex)])


def albedo_texture(gray, tint, contrast: float = 0.5) -> np.ndarray:
    """Linear RGB albedo texture ``H W 3`` float32 from an 8-bit sRGB grey image ``H W``: ``tint``
    times a pattern of mean 1 whose deviations are scaled by ``contrast``."""
    import colour

    g = colour.cctf_decoding(np.asarray(gray, np.float64) / 255.0, function="sRGB")
    g = 1.0 + contrast * (g / g.mean() - 1.0)
    return (np.clip(g, 0.05, None)[..., None] * np.asarray(tint, np.float64)).astype(np.float32)


def triplanar_uv(vertices, faces, tile: float = 1.0) -> np.ndarray:
    """Per-vertex UVs for a mesh whose faces own their vertices (``process=False``, no sharing):
    each face is projected onto the coordinate plane most perpendicular to its normal, in units
    of ``tile`` metres (a box-mapped texture, continuous across faces of the same orientation)."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    axis = np.argmax(np.abs(n), axis=1)
    uv = np.zeros((len(V), 2))
    plane = {0: (1, 2), 1: (0, 2), 2: (0, 1)}
    for k, (a, b) in plane.items():
        idx = F[axis == k].reshape(-1)
        uv[idx] = V[idx][:, [a, b]] / tile
    return uv


def unshared(mesh: trimesh.Trimesh, tile: float = 1.0, drop_facing=None, drop_below=None) -> trimesh.Trimesh:
    """Copy of ``mesh`` whose faces own their vertices, with :func:`triplanar_uv` UVs.

    ``drop_facing`` (a unit vector) and ``drop_below`` (a height) remove the faces whose normal is
    within 1 degree of ``drop_facing`` and whose vertices all lie at or below ``drop_below`` in z
    (a cylinder's bottom cap standing on the ground)."""
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    if drop_facing is not None:
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        drop = n @ np.asarray(drop_facing, np.float64) > np.cos(np.radians(1.0))
        if drop_below is not None:
            drop &= V[F][..., 2].max(1) <= drop_below + 1e-9
        F = F[~drop]
    Vu = V[F].reshape(-1, 3)
    Fu = np.arange(len(Vu)).reshape(-1, 3)
    return textured_mesh(Vu, Fu, triplanar_uv(Vu, Fu, tile))


def icosphere(centre, radius: float, subdivisions: int = 3, tile: float = 1.0) -> trimesh.Trimesh:
    """Flat-faceted icosphere (``20 * 4**subdivisions`` triangles, outward normals)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(np.asarray(centre, np.float64))
    return unshared(m, tile)


def cylinder(base_centre, radius: float, height: float, sections: int = 32, tile: float = 1.0,
             bottom: bool = False) -> trimesh.Trimesh:
    """Upright (z) cylinder standing on ``base_centre`` (``4 * sections`` triangles with both caps;
    ``bottom=False`` drops the bottom cap, which would coincide with the ground)."""
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    c = np.asarray(base_centre, np.float64)
    m.apply_translation(c + [0.0, 0.0, height / 2])
    return unshared(m, tile, drop_facing=None if bottom else (0, 0, -1), drop_below=None if bottom else c[2])


def rotated_z(mesh: trimesh.Trimesh, angle_rad: float, about) -> trimesh.Trimesh:
    """``mesh`` rotated by ``angle_rad`` about the vertical axis through ``about`` (UVs kept)."""
    c = np.asarray(about, np.float64)
    ca, sa = np.cos(angle_rad), np.sin(angle_rad)
    R = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    V = (np.asarray(mesh.vertices) - c) @ R.T + c
    return textured_mesh(V, np.asarray(mesh.faces), np.asarray(mesh.visual.uv))


def grid(centre, u_axis, v_axis, size_u: float, size_v: float, n_u: int, n_v: int,
         tile: float = 1.0) -> trimesh.Trimesh:
    """:func:`rect` tessellated into ``n_u x n_v`` quads (``2 n_u n_v`` triangles, shared
    vertices, continuous UVs in units of ``tile``); front normal ``u_axis x v_axis``. A finer
    mesh for the per-vertex variant, whose interpolation cannot resolve a shadow smaller than
    a triangle of the mesh."""
    c = np.asarray(centre, np.float64)
    u = np.asarray(u_axis, np.float64)
    v = np.asarray(v_axis, np.float64)
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    a = np.linspace(-size_u / 2, size_u / 2, n_u + 1)
    b = np.linspace(-size_v / 2, size_v / 2, n_v + 1)
    A, B = np.meshgrid(a, b, indexing="ij")
    V = c + A.reshape(-1, 1) * u + B.reshape(-1, 1) * v
    uv = np.stack([(A + size_u / 2).reshape(-1), (B + size_v / 2).reshape(-1)], 1) / tile
    idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_u + 1, n_v + 1)
    p00, p10, p11, p01 = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([p00, p10, p11], -1).reshape(-1, 3), np.stack([p00, p11, p01], -1).reshape(-1, 3)])
    return textured_mesh(V, F, uv)
