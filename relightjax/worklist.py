"""A flat (packet, block) work list for the shadow index's rays, toward a sun or a point light.

:func:`relightjax.accel.occluded_directional_indexed` processes packets in vmapped batches:
each batch runs its block loop as long as its longest packet. At 102k triangles and 1 MP the
tiles' 34,227 candidate (packet, block) pairs cost those batches at least 112,896 pair
iterations (``docs/performance.md``). Here every candidate pair is one item of a flat list,
and the list is processed in chunks of :data:`CHUNK` items, each item one packet's samples
against one block's triangles, so no item waits on another packet's work:

1. the candidate (packet, superblock) pairs (the caller's mask, ``(NP, NS)``) are numbered by a
   ``cumsum`` over the flat mask; segment ``s`` takes items ``s * CAP ... s * CAP + CAP - 1``,
   each found by a ``searchsorted`` in that cumsum (gathers only, no scatter);
2. each item's :data:`~relightjax.accel.SB` blocks are culled against its packet (a sun: the
   light-space box and height cull; a point light: the block's bounding sphere against the
   packet's cone from the light, :func:`cone_pass`), and the surviving (packet, block) pairs numbered the same way (at most ``CAP * SB``:
   a segment cannot overflow);
3. chunks of :data:`CHUNK` pairs run the per-pair test (the brute-force test itself,
   :func:`~relightjax.shadow.directional_hit` or :func:`~relightjax.shadow.cone_hit`) and OR their hits into their packets' rows
   (one row-window scatter-max per chunk).

A scene with more than :data:`CAP` candidate (packet, superblock) pairs takes more segments (a
``fori_loop`` whose count is traced): capacity changes the time, never the answer. Every pair
the caller's culls keep is tested, so the result is bit for bit the batched path's and brute
force's (``tests/test_accel.py``). :func:`pair_occlusion` holds the loops, :func:`occluded_pairs`
and :func:`occluded_pairs_point` the two lights' culls and tests. Pure JAX, jitted with the caller, no host sync.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .shadow import cone_hit, directional_hit

CAP = 16384  # (packet, superblock) pairs per segment (more take more segments, never dropped)
CHUNK = 2048  # (packet, block) pairs a step (102k tris, 1 MP: 2048 0.56-0.71x the batched time, 128 1.10x)


def nth_true(csum: Int[Array, " M"], k: Int[Array, " K"]) -> Int[Array, " K"]:
    """Flat index of the ``k``-th (0-based) True of a mask whose inclusive cumsum is ``csum``
    (``k`` past the count gives an index in range; the caller masks those items)."""
    i = jnp.searchsorted(csum, k + 1, side="left", method="scan_unrolled")
    return jnp.minimum(i, csum.shape[0] - 1).astype(jnp.int32)


def pair_occlusion(msb: Bool[Array, "NP NS"], sb: int, block_ok, pair_hit, act: Bool[Array, "NP P"], *,
                   cap: int | None = None, chunk: int | None = None) -> Bool[Array, "NP P"]:
    """The work list's loops for any light: occlusion of every packet slot ``(NP, P)`` (False
    where ``act`` is False) from the candidate (packet, superblock) pairs ``msb`` of superblocks
    of ``sb`` blocks. ``block_ok(p (K,), blocks (K, sb)) -> (K, sb)``: the block cull of each
    item's packet against its superblock's blocks; ``pair_hit(p (C,), b (C,)) -> (C, P)``: the
    hits of packet ``p``'s slots on block ``b``'s triangles (the brute-force test, own triangle
    excluded). ``cap``/``chunk`` (static; None: :data:`CAP`, :data:`CHUNK`)."""
    cap = CAP if cap is None else cap
    chunk = CHUNK if chunk is None else chunk
    NS = msb.shape[1]
    c1 = jnp.cumsum(msb.reshape(-1), dtype=jnp.int32)
    n1 = c1[-1]
    arange_sb = jnp.arange(sb, dtype=jnp.int32)

    def segment(s, occ):
        k = s * cap + jnp.arange(cap, dtype=jnp.int32)
        f = nth_true(c1, k)
        p1 = jnp.where(k < n1, f // NS, 0)
        blocks = (f % NS)[:, None] * sb + arange_sb[None, :]  # (cap, sb)
        mb = block_ok(p1, blocks) & (k < n1)[:, None]
        c2 = jnp.cumsum(mb.reshape(-1), dtype=jnp.int32)
        n2 = c2[-1]
        pk = jnp.repeat(p1, sb)
        bk = blocks.reshape(-1)

        def step(ci, occ):
            k2 = ci * chunk + jnp.arange(chunk, dtype=jnp.int32)
            g = nth_true(c2, k2)
            p = pk[g]
            hit = pair_hit(p, bk[g])  # (chunk, P)
            return occ.at[p].max(hit & (k2 < n2)[:, None])  # items past the count (clamped) add nothing

        return jax.lax.fori_loop(0, (n2 + chunk - 1) // chunk, step, occ)

    occ = jax.lax.fori_loop(0, (n1 + cap - 1) // cap, segment, jnp.zeros(act.shape, bool))
    return occ & act


def occluded_pairs(msb: Bool[Array, "NP NS"], bbox: Float[Array, "5 NB"], lim: Float[Array, "5 NP"],
                   coef: Float[Array, "NB 10 TB"], tid: Int[Array, "NB TB"], qx: Float[Array, "NP P"],
                   qy: Float[Array, "NP P"], pos: Float[Array, "3 NP P"], own: Int[Array, "NP P"],
                   act: Bool[Array, "NP P"], *, cap: int | None = None, chunk: int | None = None
                   ) -> Bool[Array, "NP P"]:
    """Occlusion toward a sun of every packet slot ``(NP, P)`` (False where ``act`` is False).

    ``msb``: candidate superblocks per packet; ``bbox``: per-block ``[x0, -x1, y0, -y1, -top]``
    in light space and ``lim``: per-packet ``[x1, -x0, y1, -y0, -lowest]`` (a block is a
    candidate where all five ``bbox <= lim``); ``coef (NB, 10, TB)``, ``tid (NB, TB)``: the
    blocks' light-space triangle coefficients and ids (-2: dead slot); ``qx, qy``: the slots'
    light-space coordinates, ``pos`` their internal coordinates, ``own`` their own triangle.
    """
    TB = tid.shape[1]

    def block_ok(p1, blocks):
        return jnp.all(bbox[:, blocks] <= lim[:, p1][:, :, None], 0)

    def pair_hit(p, b):
        c, ids = coef[b], tid[b]  # (chunk, 10, TB), (chunk, TB)
        qx_, qy_, own_, (px, py, pz) = qx[p], qy[p], own[p], pos[:, p]  # (chunk, P)
        hit = jnp.zeros(qx_.shape, bool)
        for j in range(TB):
            cj = tuple(c[:, r, j][:, None] for r in range(10))
            hit = hit | (directional_hit(cj, qx_, qy_, px, py, pz) & (own_ != ids[:, j][:, None]))
        return hit

    return pair_occlusion(msb, tid.shape[0] // msb.shape[1], block_ok, pair_hit, act, cap=cap, chunk=chunk)


def cone_pass(sph: Float[Array, "4 G"], L: Float[Array, " 3"], a: Float[Array, " 3"], cos_a, sin_a, dmax
              ) -> Bool[Array, " G"]:
    """Can a segment from ``L`` to a point within the packet cone (axis ``a``, half-angle with
    ``cos_a``/``sin_a``, points no farther than ``dmax``) meet the spheres ``sph (4, G)``?"""
    u = sph[:3] - L[:, None]
    D = jnp.sqrt(jnp.sum(u * u, 0))
    r = sph[3]
    sin_b = jnp.clip(r / jnp.maximum(D, 1e-30), 0.0, 1.0)
    cos_b = jnp.sqrt(1.0 - sin_b * sin_b)
    cos_ab = cos_a * cos_b - sin_a * sin_b  # cos(alpha + beta), valid while alpha + beta < pi
    wide = (cos_a * sin_b + sin_a * cos_b < 0) | (cos_ab <= -1)  # alpha + beta >= pi
    ang = (jnp.sum(a[:, None] * u, 0) >= cos_ab * D - 1e-6) | wide | (D <= r)
    return ang & (D - r < dmax) & (r >= 0)


def occluded_pairs_point(msb: Bool[Array, "NP NS"], bsph: Float[Array, "4 NB"], light: Float[Array, " 3"],
                         cone: tuple, coef: Float[Array, "NB 13 TB"], tid: Int[Array, "NB TB"],
                         dpos: Float[Array, "3 NP P"], pos: Float[Array, "3 NP P"], own: Int[Array, "NP P"],
                         act: Bool[Array, "NP P"], *, cap: int | None = None, chunk: int | None = None
                         ) -> Bool[Array, "NP P"]:
    """Occlusion toward the point ``light`` of every packet slot ``(NP, P)`` (False where ``act``
    is False), the same list as :func:`occluded_pairs`: ``msb`` the candidate superblocks per
    packet, ``bsph (4, NB)`` the blocks' bounding spheres, ``cone = (a (3, NP), cos_a, sin_a,
    dmax (NP,))`` the packets' cones from the light (a block is a candidate where
    :func:`cone_pass` keeps its sphere), ``coef (NB, 13, TB)``, ``tid (NB, TB)``: the blocks'
    edge normals seen from the light and planes (:func:`~relightjax.shadow.cone_hit`) and ids;
    ``dpos = pos - light`` per slot, ``pos`` the slots' internal coordinates."""
    TB = tid.shape[1]
    a, cos_a, sin_a, dmax = cone
    per_item = jax.vmap(cone_pass, in_axes=(1, None, 1, 0, 0, 0))

    def block_ok(p1, blocks):
        return per_item(bsph[:, blocks], light, a[:, p1], cos_a[p1], sin_a[p1], dmax[p1])

    def pair_hit(p, b):
        c, ids = coef[b], tid[b]  # (chunk, 13, TB), (chunk, TB)
        own_, (dx, dy, dz), (px, py, pz) = own[p], dpos[:, p], pos[:, p]  # (chunk, P)
        hit = jnp.zeros(own_.shape, bool)
        for j in range(TB):
            cj = tuple(c[:, q, j][:, None] for q in range(13))
            hit = hit | (cone_hit(cj, dx, dy, dz, px, py, pz) & (own_ != ids[:, j][:, None]))
        return hit

    return pair_occlusion(msb, tid.shape[0] // msb.shape[1], block_ok, pair_hit, act, cap=cap, chunk=chunk)


def closed_keep(bv: Float[Array, "3 3 NB TB"], bcull: Float[Array, "NB TB"], bpart: Int[Array, "NB TB"],
                sl: Float[Array, "NB TB"], light: Float[Array, " 3"]) -> Bool[Array, "NB TB"]:
    """The closed-part cull for a point light: which triangle slots can be a segment's last
    crossing of its closed part before the light. ``bcull`` +1/-1 (closed part wound outward /
    inward, 0: open), ``bpart`` the slots' closed-part numbers (-1: open or padding), ``sl = n.L -
    w`` the light's side of each plane. The light's winding number in each closed part (the sum
    of the triangles' signed solid angles, Van Oosterom and Strackee, over 4 pi): near 0 (outside)
    the segment leaves the part last, through a face whose outward normal faces the light; near 1
    (inside) it enters last, through one facing away; anything else (self-intersecting, the light
    on the surface): every triangle of the part is kept."""
    a, b, c = (bv[k] - light[:, None, None] for k in range(3))  # (3 xyz, NB, TB)
    dot = lambda u, v: u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    la, lb, lc = (jnp.sqrt(dot(u, u)) for u in (a, b, c))
    bxc = jnp.stack([b[1] * c[2] - b[2] * c[1], b[2] * c[0] - b[0] * c[2], b[0] * c[1] - b[1] * c[0]])
    omega = 2.0 * jnp.arctan2(dot(a, bxc), la * lb * lc + dot(a, b) * lc + dot(a, c) * lb + dot(b, c) * la)
    n = bpart.size + 1
    seg = jnp.where(bpart >= 0, bpart, n - 1).reshape(-1)
    wind = jax.ops.segment_sum(jnp.where(bpart >= 0, omega * bcull, 0.0).reshape(-1), seg, n) / (4 * jnp.pi)
    w = wind[seg].reshape(bpart.shape)
    mode = jnp.where(jnp.abs(w) < 0.25, 1.0, jnp.where(jnp.abs(w - 1) < 0.25, -1.0, 0.0))
    return (bpart < 0) | (mode * bcull * sl >= 0)


def live_spheres(bv: Float[Array, "3 3 NB TB"], live: Bool[Array, "NB TB"], sph: Float[Array, "4 G"],
                 slack: float) -> Float[Array, "4 G"]:
    """``sph`` (the static bounding spheres of groups of ``NB / G`` blocks) shrunk to the corners
    of the ``live`` triangles (same centres; radius -1 where none is live, never larger)."""
    G = sph.shape[1]
    c = sph[:3].reshape(3, G, 1)
    d2 = sum((bv[:, k].reshape(3, G, -1) - c[k][None]) ** 2 for k in range(3))  # (3 corners, G, m)
    m = jnp.broadcast_to(live.reshape(1, G, -1), d2.shape)
    r = jnp.sqrt(jnp.max(jnp.where(m, d2, 0.0), axis=(0, 2))) * (1 + 1e-6) + slack
    r = jnp.where(jnp.any(live.reshape(G, -1), 1), jnp.minimum(r, sph[3]), -1.0)
    return jnp.concatenate([sph[:3], r[None]])
