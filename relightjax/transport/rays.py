"""Host-side rays for the transport's precompute: Embree closest hits, origin offsets, the
mesh sides that can matter and area samples on them."""

from __future__ import annotations


import numpy as np

from ..geometry import Geometry
from ..sampling import cosine_directions


def all_sides(geom: Geometry):
    """Both sides of every triangle of non-zero area: ``(tri (K,), sign (K,) +-1, area (K,))``."""
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    T = np.nonzero(area > 0)[0]
    return np.concatenate([T, T]), np.concatenate([np.ones(len(T)), -np.ones(len(T))]), np.concatenate([area[T]] * 2)


def reachable_sides(geom: Geometry, gb, tracer, rng, n: int = 16384, rays: int = 9, levels: int = 8) -> np.ndarray:
    """Which triangle sides can matter to the camera's pixels: the sides it sees, and every side
    a ray from a reachable side hits (breadth first, ``n`` area samples x ``rays`` rays a level).
    Returns a bool ``(T, 2)`` (column 0: the side of +normal). A closed room's outer walls, the
    underside of a ground, the inside of a closed object never get patches."""
    T = geom.num_triangles
    nrm = np.asarray(geom.normal, np.float64)
    reach = np.zeros((T, 2), bool)
    tri = np.asarray(gb.tri_id).reshape(-1)
    ok = tri >= 0
    t = tri[ok]
    sgn = np.sum(np.asarray(gb.normal, np.float64).reshape(-1, 3)[ok] * nrm[t], 1) >= 0
    reach[t, np.where(sgn, 0, 1)] = True
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)
    reach &= (area > 0)[:, None]
    for _ in range(levels):
        st, sc = np.nonzero(reach)
        sign = np.where(sc == 0, 1.0, -1.0)
        p, nn, tt = sample_sides(geom, st, nrm[st] * sign[:, None], area[st], n, rng)
        D = cosine_directions(nn, rays, int(rng.integers(1 << 30))).reshape(-1, 3)
        O = np.repeat(offset_origins(p, nn), rays, 0)
        htri, _ = tracer(O, D)
        hit = htri >= 0
        h = htri[hit]
        facing_pos = np.sum(nrm[h] * D[hit], 1) < 0  # the ray meets the +normal side
        new = np.zeros_like(reach)
        new[h, np.where(facing_pos, 0, 1)] = True
        new &= ~reach
        if not new.any():
            break
        reach |= new
    return reach


def sample_sides(geom: Geometry, tri, nrm, area, n: int, rng, return_side: bool = False) -> tuple:
    """``n`` points stratified by ``area`` (any non-negative mass per side) over the sides
    (systematic sampling along a Morton order of the sides, so consecutive strata are spatially
    spread), uniform within a side: ``(position, normal, tri)`` (and the side index of each)."""
    v0, v1, v2 = (np.asarray(x, np.float64) for x in (geom.v0, geom.v1, geom.v2))
    c = (v0[tri] + v1[tri] + v2[tri]) / 3
    q = np.clip(((c + 1.0) * 511.5).astype(np.int64), 0, 1023)
    key = np.zeros(len(tri), np.int64)
    for b in range(10):
        for a in range(3):
            key |= ((q[:, a] >> b) & 1) << (3 * b + a)
    order = np.lexsort((np.arange(len(tri)), key))
    cum = np.cumsum(area[order])
    u = (np.arange(n) + rng.random()) / n * cum[-1]
    pick = order[np.minimum(np.searchsorted(cum, u, side="right"), len(order) - 1)]
    t = tri[pick]
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b0, b1 = 1 - s, s * (1 - r2)
    p = b0[:, None] * v0[t] + b1[:, None] * v1[t] + (1 - b0 - b1)[:, None] * v2[t]
    return (p, nrm[pick], t, pick) if return_side else (p, nrm[pick], t)


class RayCaster:
    """Closest-hit rays against the internal-frame mesh (Embree through trimesh)."""

    def __init__(self, geom: Geometry):
        import trimesh

        V = np.stack([np.asarray(geom.v0), np.asarray(geom.v1), np.asarray(geom.v2)], 1).reshape(-1, 3)
        F = np.arange(len(V)).reshape(-1, 3)
        self.mesh = trimesh.Trimesh(V.astype(np.float64), F, process=False)
        if type(self.mesh.ray).__module__.rsplit(".", 1)[-1] != "ray_pyembree":  # trimesh falls back silently
            import warnings

            warnings.warn("embreex is not installed: trimesh's fallback ray caster is ~50x slower; the "
                          "indirect-light precompute will take minutes (pip install embreex)", stacklevel=2)
        self.normal = np.asarray(geom.normal, np.float64)
        self.part = np.asarray(geom.part)
        self.rays = 0

    def __call__(self, O, D, chunk=1 << 18):
        """``(tri (R,) int, -1 escaped; location (R, 3))``."""
        R = len(O)
        tri = np.full(R, -1, np.int64)
        loc = np.zeros((R, 3))
        for s in range(0, R, chunk):
            e = min(R, s + chunk)
            it, ir, lo = self.mesh.ray.intersects_id(O[s:e], D[s:e], multiple_hits=False, return_locations=True)
            tri[s + ir] = it
            loc[s + ir] = lo
        self.rays += R
        return tri, loc


def offset_origins(p, n):
    """Ray origins (numpy, ``(N, 3)``, internal units) for Embree: moved off their surface along
    ``n`` by ``OFFSET_REL`` of the scene radius plus ``OFFSET_ULPS`` float32 spacings of their
    coordinates. Unlike the JAX shadow rays (:func:`relightjax.shadow.offset_points_soa`, an
    offset local to each sample's own triangle), Embree cannot skip a ray's own triangle, so
    this keeps the scene-relative term: a feature thinner than ``2e-5`` of the scene radius
    can leak the transport's gather rays."""
    from ..shadow import OFFSET_REL, OFFSET_ULPS

    mag = np.max(np.abs(p), axis=1, keepdims=True)
    return p + (OFFSET_REL + OFFSET_ULPS * np.finfo(np.float32).eps * mag) * n
