"""Triangles in the internal frame used by the rasteriser and the shadow tester.

float32 loses hits far from the origin (trimesh #2324): every computation runs on coordinates
recentred on the mesh's bounding-box centre and divided by its bounding radius, so a scene
translated 1e5 away or scaled by 1e-3 or 1e4 gives the same internal numbers. Offsets, depths
and distances are converted back to world units by :attr:`Geometry.scale` where needed.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int


class Geometry(eqx.Module):
    """Triangle soup in the internal frame, structure of arrays.

    ``v0, v1, v2 (T, 3)`` float32 internal coordinates; ``normal (T, 3)`` unit geometric normals
    (right-handed winding, zero for degenerate triangles); ``plane (T,)`` the plane offset
    ``normal . v0`` (from float64: plane-side tests stay well conditioned for small triangles,
    unlike triple products); ``part (T,)`` int32 part index.
    ``centre (3,)`` and ``scale`` (float) map back: ``world = internal * scale + centre``.
    ``short_loop`` (static): the open triangles plus half the closed ones - how many a
    directional shadow test usually keeps after the closed-part cull.
    """

    v0: Float[Array, "T 3"]
    v1: Float[Array, "T 3"]
    v2: Float[Array, "T 3"]
    normal: Float[Array, "T 3"]
    plane: Float[Array, " T"]
    part: Int[Array, " T"]
    orient: Float[Array, " T"]
    centre: tuple[float, float, float] = eqx.field(static=True)
    scale: float = eqx.field(static=True)
    short_loop: int = eqx.field(static=True, default=0)  # open + half the closed triangles


    @property
    def num_triangles(self) -> int:
        return int(self.v0.shape[0])

    def to_internal(self, points_world) -> np.ndarray:
        """World points (..., 3) float64 -> internal float32 (host side, exact recentring)."""
        p = (np.asarray(points_world, np.float64) - np.asarray(self.centre)) / self.scale
        return p.astype(np.float32)

    def to_world(self, points_internal) -> np.ndarray:
        return np.asarray(points_internal, np.float64) * self.scale + np.asarray(self.centre)


def closed_part_orientation(v0, v1, v2, part) -> np.ndarray:
    """Per triangle ``(T,)`` float32: +1 if its part is a closed (watertight), consistently wound
    surface wound outward (positive volume), -1 if wound inward, 0 if open or not checkable.
    Corners are welded by exact float32 coordinates (shared vertices of the source mesh are
    bit-identical after :func:`prepare_geometry`'s single cast).

    Not handled (documented): a self-intersecting closed part whose sample points lie where its
    winding number is negative.
    """
    import trimesh

    V = np.stack([np.asarray(v0), np.asarray(v1), np.asarray(v2)], 1)  # (T, 3, 3)
    part = np.asarray(part)
    out = np.zeros(len(V), np.float32)
    for p in np.unique(part):
        sel = np.nonzero(part == p)[0]
        if sel.size < 4:
            continue
        uniq, faces = np.unique(V[sel].reshape(-1, 3), axis=0, return_inverse=True)
        try:
            m = trimesh.Trimesh(uniq.astype(np.float64), faces.reshape(-1, 3), process=False)
            if not (m.is_watertight and m.is_winding_consistent):
                continue
            vol = float(m.volume)
        except Exception:  # noqa: BLE001 - any failure means "not provably closed": no cull
            continue
        if np.isfinite(vol) and vol != 0:
            out[sel] = 1.0 if vol > 0 else -1.0
    return out


def bounding_sphere(vertices) -> tuple[np.ndarray, float]:
    """``(centre (3,) float64, radius)`` of the vertices' axis-aligned bounding box: its centre and
    half its diagonal (the frame :func:`prepare_geometry` maps to the unit ball)."""
    V = np.asarray(vertices, np.float64).reshape(-1, 3)
    lo, hi = V.min(0), V.max(0)
    return 0.5 * (lo + hi), float(0.5 * np.linalg.norm(hi - lo))


def prepare_geometry(vertices, faces, face_part=None) -> Geometry:
    """Build :class:`Geometry` from ``vertices (V, 3)`` and ``faces (F, 3)`` (any float/int dtype).

    Recentring and the normals are computed in float64 before the cast, so far-off or tiny scenes
    keep their precision.
    """
    V = np.asarray(vertices, np.float64).reshape(-1, 3)
    F = np.asarray(faces, np.int64).reshape(-1, 3)
    centre, scale = bounding_sphere(V)
    if not np.isfinite(scale) or scale <= 0:
        scale = 1.0
    P = (V - centre) / scale
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 1e-300, n / np.where(ln > 0, ln, 1.0), 0.0)
    part = np.zeros(len(F), np.int32) if face_part is None else np.asarray(face_part, np.int32)
    f32 = lambda x: jnp.asarray(x.astype(np.float32))
    # plane offset of the float32 corners, so the plane passes through the corners that are used
    a32, n32 = a.astype(np.float32).astype(np.float64), n.astype(np.float32).astype(np.float64)
    w = np.sum(n32 * (a32 + b.astype(np.float32) + c.astype(np.float32)) / 3.0, axis=1)
    a32, b32, c32 = a.astype(np.float32), b.astype(np.float32), c.astype(np.float32)
    orient = closed_part_orientation(a32, b32, c32, part)
    return Geometry(v0=f32(a), v1=f32(b), v2=f32(c), normal=f32(n), plane=f32(w), part=jnp.asarray(part),
                    orient=jnp.asarray(orient), centre=tuple(float(x) for x in centre), scale=scale,
                    short_loop=int(np.sum(orient == 0) + (np.sum(orient != 0) + 1) // 2))
