"""Shadow rays: any-hit visibility against the triangle mesh (pure JAX, jitted).

Watertightness. Every inside test here is a sign test of edge functions that are *exactly*
antisymmetric in the edge's two vertices: a shared edge ``(a, b)`` of two triangles evaluates
to ``+e`` in one and ``-e`` in the other, bit for bit. The edge function is a 2D cross product
(directional rays, in light space) or a scalar triple product (rays from a common point, or
per-ray origins) formed from the *same* vertex coordinates, written as ``f(a, b) - f(b, a)``:
XLA:CPU contracts ``x*y - z*w`` into an FMA, which rounds ``x*y - z*w`` and ``z*w - x*y``
differently, but the difference of the two computed values negates exactly when they swap.
With inclusive comparisons (``>= 0``) a ray through a shared edge hits at least one of the
triangles: no leaks (trimesh #1766). The directional test also evaluates edge functions on
corner offsets from the point (small and exact near a vertex), so rays through shared
vertices do not leak either; the cone tests (point lights, primary rays) use linear forms in
the ray direction, exact on edges but not guaranteed through a vertex.

Speed. On the CPU the fastest layout for the paper's crude models is structure of arrays over
the points with the loop over triangles unrolled inside ``jit`` so XLA fuses everything into
one pass over the points (about 20x faster than ``lax.scan`` over single triangles when this
layout was chosen; that measurement was not kept in the repository). Beyond
``UNROLL_MAX`` triangles we scan over blocks of ``BLOCK`` triangles, each block unrolled. This
is exact for any mesh and linear in triangles; :mod:`relightjax.accel` accelerates large meshes.

Three entry points, one per ray family (each a restatement of the same test):
- :func:`occluded_directional_soa`: all rays share one direction (a sun sample);
- :func:`occluded_toward_point_soa`: segments from each point to one position (a point light);
- :func:`any_hit`: general rays ``(origin, direction, tmax)`` (sky visibility, tests).
Each takes one example; batch lights with ``jax.vmap``.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .geometry import Geometry
from .xla import jit

UNROLL_MAX = 96
BLOCK = 32
# Shadow-ray origins leave their surface along the (light-side) geometric normal by
# OFFSET_ULPS float32 spacings of the sample's own coordinates (its position and its own
# triangle's plane offset), after the sample is snapped onto its own triangle's plane: local to
# each sample, never a fraction of the whole scene (a 200 m ground no longer lifts every origin
# by 2.8 mm, above a thin fin standing on it).
OFFSET_ULPS = 64.0
# Host ray casters that cannot skip the ray's own triangle (Embree, in the transport's gather
# rays) still need a scene-relative offset: internal units (bounding radius 1).
OFFSET_REL = 2e-5


@jit
def offset_points_soa(points: Float[Array, "3 N"], normals: Float[Array, "3 N"],
                      tri: Int[Array, " N"] | None = None, geom: Geometry | None = None) -> Float[Array, "3 N"]:
    """Move ray origins ``(3, N)`` (internal frame) off their surface along the unit normals
    ``(3, N)`` (facing the side the rays leave from).

    With ``tri`` (the own triangle, -1 for none) and ``geom``, a sample is first snapped onto its
    own triangle's plane (removing the primary ray's rounding, ~ulps of the camera distance),
    then moved ``OFFSET_ULPS`` spacings of ``max(|p|, |plane offset|)``: what the plane tests of
    its neighbours can mistake, and nothing more. Shadow rays skip their own triangle, so the
    offset only has to clear the neighbours' rounding. Without them the offset is the same
    number of spacings of ``max(|p|, 1)`` (unsnapped positions may carry the rounding of a ray
    from a camera a few scene radii away).

    Jitted (one program per sample count, instead of ~20 op-by-op ones).
    """
    eps = jnp.finfo(points.dtype).eps
    mag = jnp.max(jnp.abs(points), axis=0)
    if tri is None or geom is None or geom.num_triangles == 0:
        return points + OFFSET_ULPS * eps * jnp.maximum(mag, 1.0) * normals
    own = tri >= 0
    t = jnp.where(own, tri, 0)
    n = geom.normal[t].T  # (3, N) unit geometric normal of the own triangle (either side)
    w = geom.plane[t]
    dist = n[0] * points[0] + n[1] * points[1] + n[2] * points[2] - w
    dist = jnp.where(own, dist, 0.0)
    snapped = points - dist * n
    mag = jnp.where(own, jnp.maximum(jnp.max(jnp.abs(snapped), axis=0), jnp.abs(w)), jnp.maximum(mag, 1.0))
    return snapped + OFFSET_ULPS * eps * mag * normals


def _reduce_over_triangles(
    coeffs: tuple[Array, ...],
    hit_fn: Callable[[tuple[Array, ...], Array], Array],
    n: int,
    never: tuple[float, ...],
    live: Bool[Array, " T"] | None = None,
    short: int = 0,
) -> Bool[Array, " N"]:
    """OR of ``hit_fn(triangle_coeffs, i)`` over triangles; ``coeffs`` are (T,) arrays.

    ``never`` gives coefficient values of a padding triangle that can never be hit. ``live``
    (optional): triangles that may hit at all this call (the others' coefficients must already
    be ``never``-like); the live ones are moved to the front and only as many are looped over as
    needed - ``short`` iterations of the unrolled loop when at most that many are live
    (``lax.cond`` between two compiled lengths), or as many blocks of the scan as hold live
    triangles.
    """
    T = coeffs[0].shape[0]
    occ = jnp.zeros((n,), bool)
    if T == 0:
        return occ
    ids = jnp.arange(T, dtype=jnp.int32)
    if live is not None:
        ids = jnp.argsort(~live, stable=True).astype(jnp.int32)  # live first, in id order
        coeffs = tuple(c[ids] for c in coeffs)
        count = jnp.sum(live.astype(jnp.int32))
    if T <= UNROLL_MAX:
        def unrolled(k):
            o = occ
            for i in range(k):
                o = o | hit_fn(tuple(c[i] for c in coeffs), ids[i])
            return o

        if live is None or not 0 < short < T:
            return unrolled(T)
        return jax.lax.cond(count <= short, lambda: unrolled(short), lambda: unrolled(T))
    nb = -(-T // BLOCK)
    pad = nb * BLOCK - T
    blocks = tuple(
        jnp.concatenate([c, jnp.full((pad,), v, c.dtype)]).reshape(nb, BLOCK) for c, v in zip(coeffs, never)
    )
    bids = jnp.concatenate([ids, jnp.full((pad,), -1, jnp.int32)]).reshape(nb, BLOCK)

    def body(k, occ):
        cs = tuple(b[k] for b in blocks)
        for j in range(BLOCK):
            occ = occ | hit_fn(tuple(c[j] for c in cs), bids[k, j])
        return occ

    nlive = nb if live is None else (count + BLOCK - 1) // BLOCK
    return jax.lax.fori_loop(0, nlive, body, occ)


def _edge(ux, uy, vx, vy):
    # 2D cross product of corner offsets from q, made exactly antisymmetric in (u, v) whatever
    # the compiler's FMA contraction: f(u, v) - f(v, u) negates exactly on a swap. Offsets from q
    # (not a linear form in q) keep the sign right near vertices, where they are small and exact.
    return (ux * vy - uy * vx) - (vx * uy - vy * ux)


def directional_hit(c, qx, qy, px, py, pz):
    """One triangle's directional test (the pair test of every sun ray path, brute force and
    :mod:`relightjax.accel`): ``c = (ax, ay, bx, by, cx, cy, nx, ny, nz, w)`` the light-space
    corners (counter-clockwise) and the plane oriented toward the light, ``qx, qy`` the points'
    light-space coordinates, ``px, py, pz`` their internal coordinates."""
    ax, ay, bx, by, cx, cy, nx_, ny_, nz_, w_ = c
    uax, uay, ubx, uby, ucx, ucy = ax - qx, ay - qy, bx - qx, by - qy, cx - qx, cy - qy
    inside = (_edge(uax, uay, ubx, uby) >= 0) & (_edge(ubx, uby, ucx, ucy) >= 0) & (_edge(ucx, ucy, uax, uay) >= 0)
    return inside & (w_ - (nx_ * px + ny_ * py + nz_ * pz) > 0)


def cone_hit(c, Dx, Dy, Dz, px, py, pz):
    """One triangle's test for segments toward a point light: ``c`` = the three edge normals seen
    from the light (9 numbers, oriented inside >= 0) and the plane oriented away from the light
    (``nx, ny, nz, w``); ``D = p - light``."""
    ax_, ay_, az_, bx_, by_, bz_, cx_, cy_, cz_, nx_, ny_, nz_, w_ = c
    e1 = ax_ * Dx + ay_ * Dy + az_ * Dz
    e2 = bx_ * Dx + by_ * Dy + bz_ * Dz
    e3 = cx_ * Dx + cy_ * Dy + cz_ * Dz
    return (e1 >= 0) & (e2 >= 0) & (e3 >= 0) & (nx_ * px + ny_ * py + nz_ * pz - w_ > 0)


def orthonormal_basis(d: Float[Array, "3"]) -> tuple[Array, Array]:
    """Two unit vectors orthogonal to unit ``d`` (Duff et al. 2017, branch-free, no singularity)."""
    sign = jnp.where(d[2] >= 0, 1.0, -1.0).astype(d.dtype)
    a = -1.0 / (sign + d[2])
    b = d[0] * d[1] * a
    e1 = jnp.stack([1.0 + sign * d[0] * d[0] * a, sign * b, -sign * d[0]])
    e2 = jnp.stack([b, sign + d[1] * d[1] * a, -d[1]])
    return e1, e2


def occluded_directional_soa(
    points: Float[Array, "3 N"],
    direction: Float[Array, "3"],
    geom: Geometry,
    ignore_tri: Int[Array, " N"] | None = None,
    active: Bool[Array, " N"] | None = None,
) -> Bool[Array, " N"]:
    """True where the ray from ``points`` toward ``direction`` (unit, internal frame) hits a triangle.

    Works in light space: each triangle and point is projected orthographically onto the plane
    normal to ``direction``; a 2D inside test with exactly antisymmetric edge functions and a
    plane-depth comparison (occluder nearer the light than the point). ``points`` should already
    be offset (:func:`offset_points_soa`); ``ignore_tri`` (the point's own triangle) is skipped.

    Culls (exact): edge-on and degenerate triangles; in closed parts (``geom.orient``) the
    triangles whose outward normal faces away from the sun (a ray that meets a closed surface
    leaves it through a light-facing face); with ``active`` (the points whose result is used,
    e.g. valid and facing the sun) and more than ``UNROLL_MAX`` triangles, the triangles that
    reach no higher along ``direction`` than the lowest active point (a ground plane under
    everything). Results for points outside ``active`` may then be wrong - callers must not use
    them.
    """
    d = direction
    e1, e2 = orthonormal_basis(d)
    # one elementwise op over all corners, so a vertex shared by two triangles projects to
    # bit-identical light-space coordinates
    V = jnp.stack([geom.v0, geom.v1, geom.v2])  # (3, T, 3): corner, triangle, xyz
    dot = lambda P, u: P[..., 0] * u[0] + P[..., 1] * u[1] + P[..., 2] * u[2]
    X, Y = dot(V, e1), dot(V, e2)  # (3, T)
    area2 = jnp.sum(X * jnp.roll(Y, -1, 0) - Y * jnp.roll(X, -1, 0), 0)
    ok = area2 != 0
    # orient every triangle counter-clockwise by swapping corners b and c (reversing all three
    # edges negates their edge functions exactly)
    flip = area2 < 0
    X = jnp.stack([X[0], jnp.where(flip, X[2], X[1]), jnp.where(flip, X[1], X[2])])
    Y = jnp.stack([Y[0], jnp.where(flip, Y[2], Y[1]), jnp.where(flip, Y[1], Y[2])])
    # the occluder must lie between the point and the sun: the ray p + t d meets the
    # triangle's plane at t > 0, i.e. (w - n.p) has the sign of n.d (well conditioned for tiny
    # triangles, unlike interpolating a depth through the edge functions); degenerate and
    # edge-on triangles get w = -1, n = 0: never hit
    nd = geom.normal @ d
    live = ok & (nd != 0) & (geom.orient * nd >= 0)
    px, py, pz = points[0], points[1], points[2]
    if active is not None and geom.num_triangles > UNROLL_MAX:
        # only where it can skip whole blocks of the scan: on the unrolled path the extra pass
        # over the points cost more than the triangles it removed (measured on the demo scene)
        h = px * d[0] + py * d[1] + pz * d[2]
        hmin = jnp.min(jnp.where(active, h, jnp.inf))
        top = jnp.max(V[..., 0] * d[0] + V[..., 1] * d[1] + V[..., 2] * d[2], 0)  # (T,) highest corner
        live = live & (top + 1e-5 > hmin)  # internal units: slack far above the rounding of h
    sd = jnp.where(live, jnp.sign(nd), 0.0).astype(X.dtype)
    nx, ny, nz = (geom.normal[:, k] * sd for k in range(3))
    w = jnp.where(live, geom.plane * sd, -1.0)

    qx = px * e1[0] + py * e1[1] + pz * e1[2]
    qy = px * e2[0] + py * e2[1] + pz * e2[2]
    ign = ignore_tri

    def hit(c, i):
        r = directional_hit(c, qx, qy, px, py, pz)
        return r if ign is None else r & (ign != i)

    coeffs = (X[0], Y[0], X[1], Y[1], X[2], Y[2], nx, ny, nz, w)
    never = (0.0,) * 9 + (-1.0,)
    return _reduce_over_triangles(coeffs, hit, points.shape[1], never, live, geom.short_loop)


def cone_coeffs(geom: Geometry, apex: Float[Array, "3"]):
    """Per-triangle (shared with the rasteriser's primary rays) edge normals seen from ``apex``, oriented so inside means all >= 0.

    Returns ``(nab, nbc, nca, ok)``: (T, 3) edge normals and (T,) bool, False for a triangle
    whose plane passes through the apex (it cannot be hit from there).
    """
    P = jnp.stack([geom.v0, geom.v1, geom.v2]) - apex  # (3, T, 3), one op for every corner
    Pn = jnp.roll(P, -1, 0)
    # a x b - b x a: exactly antisymmetric in the edge's corners even under FMA contraction
    nab, nbc, nca = jnp.cross(P, Pn) - jnp.cross(Pn, P)
    c = P[2]
    vol = jnp.sum(nab * c, -1)
    s = jnp.where(vol >= 0, 1.0, -1.0).astype(P.dtype)[:, None]
    return s * nab, s * nbc, s * nca, vol != 0


def occluded_toward_point_soa(
    points: Float[Array, "3 N"],
    light: Float[Array, "3"],
    geom: Geometry,
    ignore_tri: Int[Array, " N"] | None = None,
) -> Bool[Array, " N"]:
    """True where the open segment from ``light`` to each point crosses a triangle.

    The edge normals of every triangle as seen from the light are computed once; a point ``p``
    is shadowed by a triangle if ``D = p - light`` lies in its cone (three dot products >= 0)
    and ``p`` and the light lie on opposite sides of the triangle's plane.
    """
    nab, nbc, nca, ok = cone_coeffs(geom, light)
    sl = geom.normal @ light - geom.plane  # light's side of each plane
    sg = jnp.where(ok & (sl != 0), -jnp.sign(sl), 0.0).astype(light.dtype)
    nx, ny, nz = (geom.normal[:, k] * sg for k in range(3))
    w = geom.plane * sg
    px, py, pz = points[0], points[1], points[2]
    Dx, Dy, Dz = px - light[0], py - light[1], pz - light[2]
    ign = ignore_tri

    def hit(c, i):
        r = cone_hit(c, Dx, Dy, Dz, px, py, pz)
        return r if ign is None else r & (ign != i)

    coeffs = (*nab.T, *nbc.T, *nca.T, nx, ny, nz, w)
    never = (0,) * 9 + (0.0, 0.0, 0.0, 1.0)
    return _reduce_over_triangles(coeffs, hit, points.shape[1], never)


def any_hit(
    origins: Float[Array, "N 3"],
    directions: Float[Array, "N 3"],
    tmax: Float[Array, " N"],
    geom: Geometry,
    ignore_tri: Int[Array, " N"] | None = None,
) -> Bool[Array, " N"]:
    """True where ray ``origin + t * direction``, ``0 < t < tmax``, hits any triangle.

    General rays (one origin and direction per ray, internal frame, ``tmax`` may be ``inf``).
    Edge functions are scalar triple products ``d . (a' x b')`` with ``a' = a - origin``, exactly
    antisymmetric per shared edge.
    """
    ox, oy, oz = origins[:, 0], origins[:, 1], origins[:, 2]
    dx, dy, dz = directions[:, 0], directions[:, 1], directions[:, 2]
    Nt = geom.normal
    wt = geom.plane
    ign = ignore_tri

    def hit(c, i):
        a0, a1, a2, b0, b1, b2, c0, c1, c2, n0, n1, n2, w_ = c
        ax_, ay_, az_ = a0 - ox, a1 - oy, a2 - oz
        bx_, by_, bz_ = b0 - ox, b1 - oy, b2 - oz
        cx_, cy_, cz_ = c0 - ox, c1 - oy, c2 - oz

        def trip1(px, py, pz, qx, qy, qz):  # d . (p x q)
            return dx * (py * qz - pz * qy) + dy * (pz * qx - px * qz) + dz * (px * qy - py * qx)

        def trip(px, py, pz, qx, qy, qz):  # exactly antisymmetric in (p, q), FMA or not
            return trip1(px, py, pz, qx, qy, qz) - trip1(qx, qy, qz, px, py, pz)

        eab = trip(ax_, ay_, az_, bx_, by_, bz_)
        ebc = trip(bx_, by_, bz_, cx_, cy_, cz_)
        eca = trip(cx_, cy_, cz_, ax_, ay_, az_)
        den = n0 * dx + n1 * dy + n2 * dz
        sg = jnp.where(den >= 0, 1.0, -1.0).astype(dx.dtype)
        inside = (sg * eab >= 0) & (sg * ebc >= 0) & (sg * eca >= 0) & (den != 0)
        num = sg * (w_ - (n0 * ox + n1 * oy + n2 * oz))  # t * |den|
        r = inside & (num > 0) & (num < tmax * jnp.abs(den))
        return r if ign is None else r & (ign != i)

    coeffs = (*geom.v0.T, *geom.v1.T, *geom.v2.T, *Nt.T, wt)
    never = (0,) * 13
    return _reduce_over_triangles(coeffs, hit, origins.shape[0], never)
