"""Exact acceleration of the shadow rays for large meshes (pure JAX, jitted, no host sync).

One module over 500 lines because it is one stage, the shadow index: the build and its queries
(directional, for the sun and sky, and toward a point) share the block and packet layout below,
which split modules would have to export.

The brute-force tests of :mod:`relightjax.shadow` cost ``points x triangles``: ideal for the
paper's crude models (tens of triangles, one fused pass), hopeless at 100k triangles. A
:class:`ShadowIndex` makes the directional (sun and sky) rays cost roughly ``points x
triangles near the ray`` with two static groupings and one per-frame cull:

- *Triangle blocks* (built once): triangles sorted by the Morton code of their centroid within
  size classes (so a ground quad never shares a block with small triangles) and cut into
  blocks of :data:`TB`; blocks are grouped into superblocks of :data:`SB` blocks.
- *Point packets* (built once): the surface samples in screen tiles of ``PT x PT`` pixels (or
  runs of consecutive samples), padded with invalid samples; with :data:`SPLIT_LEVELS` > 0 each
  tile is bisected that many times along its samples' largest 3D extent (a tile across a depth
  discontinuity becomes a near and a far packet; off by default: ``benchmarks/packets.py``
  measured 0.49-1.02x the time at 102k triangles under load, not a clear win). Packets formed
  in light space instead (:mod:`relightjax.lightspace`: cached for one sun, :data:`LIGHT_DIR`,
  or re-sorted per frame, :data:`RESORT`) are off too: the per-frame sort costs more than the
  whole test, an order cached for another sun saves nothing 20 degrees away
  (``docs/performance.md``).
- *Per frame*, for a direction ``d``: every block's box in light space (the plane normal to
  ``d``) and its highest corner along ``d``, every packet's light-space box and lowest point
  along ``d`` over its *active* samples (valid and facing the light: samples facing away get
  ``max(0, n.d) = 0`` anyway and test nothing). A packet tests a block only if the boxes
  overlap and the block reaches above the packet's lowest point (a ground plane cannot shadow
  what is above it). Superblock boxes prune first. Blocks of a closed, consistently wound part
  keep only triangles whose outward normal faces the light (a ray that meets a closed surface
  leaves it through such a face), halving the work on closed meshes.

The per-pair test is the brute-force test itself (same light-space coordinates, the same
exactly antisymmetric edge functions, the same plane test), so results match
:func:`~relightjax.shadow.occluded_directional_soa` bit for bit apart from the culls, which are
conservative (boxes widened by :data:`BOX_SLACK`). Memory is bounded by the packet batch: no
per-frame allocation grows with ``points x triangles``.

Size (~500 lines; the light-space packet forms live in :mod:`relightjax.lightspace`): one index
and its two kernels over one packet layout; the layout constants
(:data:`TB`, :data:`SB`, :data:`PT`, :data:`SPLIT_LEVELS`) are module globals that the build
reads and tests/benchmarks patch (``monkeypatch.setattr(accel, "SPLIT_LEVELS", 2)``), so a
build/query split would need them passed through explicitly or patched in two places.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .geometry import Geometry
from .lightspace import light_order, relayout
from .shadow import cone_hit, directional_hit, orthonormal_basis
from .worklist import (
    closed_keep,
    cone_pass,
    live_spheres,
    occluded_pairs,
    occluded_pairs_point,
)

TB = 16  # triangles per block
SB = 16  # blocks per superblock
PT = 16  # packet = PT x PT pixels (PT * PT samples otherwise)
PACKET_BATCH = 128  # packets per vmapped batch (measured: 32 -> 128 cut the 102k-triangle 1 MP frame ~35%)
K1 = 16  # candidate superblocks flattened per chunk
BOX_SLACK = 1e-5  # internal units (bounding radius 1): the culls stay conservative under rounding
MIN_TRIANGLES = 256  # below this the fused brute-force pass is faster (benchmarks/peers.py)
SPLIT_LEVELS = 0  # image packets: each tile bisected this many times along its largest 3D extent
IMAGE_PACKETS = "tiles"  # image packets: "tiles" (PT x PT screen tiles) or "morton" (3D Morton, as scattered)
LIGHT_DIR = None  # a unit direction: image packets in light-space Morton order toward it (lightspace.py)
EARLY_EXIT = False  # a packet's block loops stop once all its active samples are occluded
RESORT = False  # sun queries re-form the packets in light space per frame (lightspace.relayout; measured slower)
POINT_CLOSED_CULL = False  # point lights: closed parts keep the faces a segment can cross last (worklist.closed_keep;
# 0.7-0.8x the time, but brute force's rounding self-shadows at the terminator differ: docs/performance.md;
# the transport's sub-samples ask for it per call, Relighter._indirect)
WORKLIST_POINT = True  # point-light queries through the same work list (worklist.py; measured: see docs/performance.md)
WORKLIST = True  # sun queries test a flat (packet, block) work list in fixed chunks (worklist.py; measured 0.56-0.71x the time)


class ShadowIndex(eqx.Module):
    """Blocks of triangles and packets of surface samples (see the module docstring).

    Blocks: ``bv (3, 3, NB, TB)`` corners (corner, xyz), ``bn (3, NB, TB)`` unit normals,
    ``bw (NB, TB)`` plane offsets, ``bid (NB, TB)`` original triangle ids (-1: padding),
    ``bcull (NB, TB)`` +1/-1: keep only if ``+-n.d > 0`` (closed parts), 0: always keep,
    ``bpart (NB, TB)`` closed-part number (-1: open or padding).
    Packets: ``ppos, pnrm (3, NP, P)``, ``pown (NP, P)`` own triangle, ``pvalid (NP, P)``,
    ``inv (N,)`` the flat packet slot of each original sample. Bounding spheres (centre xyz,
    radius) of the blocks ``bsph``, superblocks ``ssph`` and packets' valid samples ``psph``
    (for point lights, whose rays share no direction).
    """

    bv: Float[Array, "3 3 NB TB"]
    bn: Float[Array, "3 NB TB"]
    bw: Float[Array, "NB TB"]
    bid: Int[Array, "NB TB"]
    bcull: Float[Array, "NB TB"]
    bpart: Int[Array, "NB TB"]
    ppos: Float[Array, "3 NP P"]
    pnrm: Float[Array, "3 NP P"]
    pown: Int[Array, "NP P"]
    pvalid: Bool[Array, "NP P"]
    inv: Int[Array, " N"]
    bsph: Float[Array, "4 NB"]
    ssph: Float[Array, "4 NS"]
    psph: Float[Array, "4 NP"]

    @property
    def num_blocks(self) -> int:
        return int(self.bid.shape[0])


# ------------------------------------------------------------------------------------------ build
def _morton3(q: np.ndarray) -> np.ndarray:
    """30-bit Morton codes of points ``q (n, 3)`` in [0, 1)."""
    v = np.clip((q * 1024).astype(np.int64), 0, 1023)

    def spread(x):
        x = (x | (x << 16)) & 0x030000FF
        x = (x | (x << 8)) & 0x0300F00F
        x = (x | (x << 4)) & 0x030C30C3
        x = (x | (x << 2)) & 0x09249249
        return x

    return (spread(v[:, 0]) << 2) | (spread(v[:, 1]) << 1) | spread(v[:, 2])


def _blocks(geom: Geometry, cull: bool):
    v = np.stack([np.asarray(geom.v0), np.asarray(geom.v1), np.asarray(geom.v2)])  # (3, T, 3)
    T = v.shape[1]
    cen = v.mean(0)
    lo, hi = cen.min(0), cen.max(0)
    q = (cen - lo) / np.maximum(hi - lo, 1e-30)
    size = np.linalg.norm(v.max(0) - v.min(0), axis=1)
    # size classes a factor 4 apart: a block never mixes a huge triangle with small ones
    cls = np.floor(np.log(np.maximum(size, 1e-12)) / np.log(4.0)).astype(np.int64)
    order = np.lexsort((_morton3(q), cls))
    groups = []
    cls_sorted = cls[order]
    for c in np.unique(cls_sorted):
        idx = order[cls_sorted == c]
        pad = (-idx.size) % TB
        groups.append(np.concatenate([idx, np.full(pad, -1, np.int64)]))
    ids = np.concatenate(groups) if groups else np.zeros(0, np.int64)
    pad = (-(ids.size // TB)) % SB * TB
    ids = np.concatenate([ids, np.full(pad, -1, np.int64)])
    NB = max(ids.size // TB, 0)
    real = ids >= 0
    safe = np.where(real, ids, 0)
    bv = np.where(real[None, :, None], v[:, safe], 0.0).astype(np.float32)  # (3, NB*TB, 3)
    bn = np.where(real[:, None], np.asarray(geom.normal)[safe], 0.0).astype(np.float32)
    bw = np.where(real, np.asarray(geom.plane)[safe], -1.0).astype(np.float32)
    orient = np.asarray(geom.orient) if cull else np.zeros(T, np.float32)
    bcull = np.where(real, orient[safe], 0.0).astype(np.float32)
    closed = bcull != 0  # closed parts numbered 0, 1, ... (-1: open or padding)
    bpart = np.full(ids.size, -1, np.int32)
    bpart[closed] = np.unique(np.asarray(geom.part)[safe[closed]], return_inverse=True)[1].reshape(-1)
    bv = bv.transpose(0, 2, 1).reshape(3, 3, NB, TB)
    realb = real.reshape(NB, TB)
    corners = bv.transpose(2, 3, 0, 1).reshape(NB, TB * 3, 3)  # (NB, TB*3, xyz)
    cmask = np.repeat(realb, 3, axis=1)
    bsph = _spheres(corners, cmask)
    ssph = _spheres(corners.reshape(NB // SB, SB * TB * 3, 3), cmask.reshape(NB // SB, -1))
    return (bv, bn.T.reshape(3, NB, TB), bw.reshape(NB, TB), np.where(real, ids, -1).astype(np.int32).reshape(NB, TB),
            bcull.reshape(NB, TB), bsph, ssph, bpart.reshape(NB, TB))


def _spheres(pts: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Bounding spheres ``(4, G)`` (box centre, max distance, widened by :data:`BOX_SLACK`) of
    point groups ``pts (G, n, 3)`` over ``mask (G, n)``; an empty group gets radius -1."""
    pts = pts.astype(np.float64)
    big = np.where(mask[..., None], pts, np.inf).min(1)
    small = np.where(mask[..., None], pts, -np.inf).max(1)
    any_ = mask.any(1)
    c = 0.5 * (np.where(any_[:, None], big, 0.0) + np.where(any_[:, None], small, 0.0))
    r = np.sqrt(np.max(np.where(mask, np.sum((pts - c[:, None]) ** 2, -1), 0.0), axis=1))
    r = np.where(any_, r * (1 + 1e-6) + BOX_SLACK, -1.0)
    return np.concatenate([c.T, r[None]]).astype(np.float32)


def _packet_order(N: int, shape: tuple[int, int] | None, pos: np.ndarray | None = None, nrm: np.ndarray | None = None,
                  valid: np.ndarray | None = None):
    """Packet slot order: ``(order (NP*P,), P)`` with -1 for padding slots. Samples that are not
    an image (``pos (3, N)``, ``nrm (3, N)``: scattered points such as the transport's patch
    sub-samples) go into packets in Morton order of position, grouped by the octant of their
    normal, so a packet is a compact patch of surface facing one way (in input order a packet
    of random points spans the scene and tests every block)."""
    if LIGHT_DIR is not None and pos is not None and nrm is not None:
        return light_order(pos, nrm, valid, np.asarray(LIGHT_DIR, np.float64), PT * PT), PT * PT
    image = shape is not None and shape[0] * shape[1] == N and shape[0] > 0 and shape[1] > 0
    if image and IMAGE_PACKETS == "morton" and pos is not None:
        P = PT * PT
        ok = np.ones(N, bool) if valid is None else np.asarray(valid, bool)
        idx = np.nonzero(ok)[0]
        p = pos[:, idx]
        lo, hi = p.min(1, keepdims=True), p.max(1, keepdims=True)
        code = _morton3(((p - lo) / np.maximum(hi - lo, 1e-30)).T)
        octant = (nrm[0, idx] > 0) * 4 + (nrm[1, idx] > 0) * 2 + (nrm[2, idx] > 0) if nrm is not None else 0
        idx = np.concatenate([idx[np.lexsort((code, octant))], np.nonzero(~ok)[0]])
        return np.concatenate([idx, np.full((-N) % P, -1)]), P
    if image:
        H, W = shape
        Hp, Wp = -(-H // PT) * PT, -(-W // PT) * PT
        grid = np.full((Hp, Wp), -1, np.int64)
        grid[:H, :W] = np.arange(N).reshape(H, W)
        order = grid.reshape(Hp // PT, PT, Wp // PT, PT).transpose(0, 2, 1, 3).reshape(-1)
        if SPLIT_LEVELS and pos is not None:
            return _bisect(order.reshape(-1, PT * PT), pos, SPLIT_LEVELS)
        return order, PT * PT
    P = PT * PT
    idx = np.arange(N)
    if pos is not None and N > P:
        lo, hi = pos.min(1, keepdims=True), pos.max(1, keepdims=True)
        code = _morton3(((pos - lo) / np.maximum(hi - lo, 1e-30)).T)
        octant = (nrm[0] > 0) * 4 + (nrm[1] > 0) * 2 + (nrm[2] > 0) if nrm is not None else 0
        idx = np.lexsort((code, octant))
    return np.concatenate([idx, np.full((-N) % P, -1)]), P


def _bisect(rows: np.ndarray, pos: np.ndarray, levels: int):
    """Each row of slots ``rows (G, P)`` (-1: padding) cut ``levels`` times in two at the median
    of its samples along their axis of largest extent (padding last): a tile with a depth
    discontinuity becomes a packet of the near and one of the far surface, whatever the light."""
    for _ in range(levels):
        real = rows >= 0
        c = pos[:, np.where(real, rows, 0)]  # (3, G, m)
        ext = np.where(real[None], c, -np.inf).max(2) - np.where(real[None], c, np.inf).min(2)  # (3, G)
        ax = np.argmax(np.where(np.isfinite(ext), ext, 0.0), 0)
        G, m = rows.shape
        key = np.where(real, c[ax[:, None], np.arange(G)[:, None], np.arange(m)[None]], np.inf)
        rows = np.take_along_axis(rows, np.argsort(key, 1, kind="stable"), 1)
        rows = rows.reshape(rows.shape[0] * 2, rows.shape[1] // 2)
    return rows.reshape(-1), rows.shape[1]


def build_index(surf, geom: Geometry, shape: tuple[int, int] | None = None, cull_closed: bool = True) -> ShadowIndex:
    """Build the :class:`ShadowIndex` of surface samples ``surf`` (a
    :class:`~relightjax.irradiance.Surface` of ``N`` samples) against ``geom``.

    ``shape (H, W)``: the samples are an image in row-major order (packets become screen
    tiles, much tighter than runs of a row). ``cull_closed``: use the closed-part cull.
    """
    bv, bn, bw, bid, bcull, bsph, ssph, bpart = _blocks(geom, cull_closed)
    N = surf.size
    order, P = _packet_order(N, shape, np.asarray(surf.position), np.asarray(surf.normal), np.asarray(surf.valid))
    real = order >= 0
    safe = np.where(real, order, 0)
    pos = np.asarray(surf.position)[:, safe]
    nrm = np.asarray(surf.normal)[:, safe]
    own = np.where(real, np.asarray(surf.tri)[safe], -1)
    valid = real & np.asarray(surf.valid)[safe]
    NP = order.size // P
    inv = np.empty(N, np.int64)
    inv[order[real]] = np.nonzero(real)[0]
    psph = _spheres(pos.T.reshape(NP, P, 3), valid.reshape(NP, P))
    j = jnp.asarray
    return ShadowIndex(bv=j(bv), bn=j(bn), bw=j(bw), bid=j(bid), bcull=j(bcull), bsph=j(bsph), ssph=j(ssph),
                       psph=j(psph), bpart=j(bpart),
                       ppos=j(pos.reshape(3, NP, P).astype(np.float32)),
                       pnrm=j(nrm.reshape(3, NP, P).astype(np.float32)),
                       pown=j(own.reshape(NP, P).astype(np.int32)), pvalid=j(valid.reshape(NP, P)),
                       inv=j(inv.astype(np.int32)))


def pad_index(index: ShadowIndex, k: int) -> ShadowIndex:
    """The index of the same samples followed by ``k`` padding samples: each maps to a packet
    slot holding no valid sample (its result is always unoccluded; the caller's ``valid`` is
    False there)."""
    free = np.nonzero(~np.asarray(index.pvalid).reshape(-1))[0]
    if free.size == 0:  # every slot holds a valid sample: add a packet of padding
        NP, P = index.pvalid.shape
        grow = lambda a, v: jnp.concatenate([a, jnp.full(a.shape[:-2] + (1, P), v, a.dtype)], -2)
        index = eqx.tree_at(lambda i: (i.ppos, i.pnrm, i.pown, i.pvalid, i.psph), index,
                            (grow(index.ppos, 0.0), grow(index.pnrm, 0.0), grow(index.pown, -1),
                             grow(index.pvalid, False),
                             jnp.concatenate([index.psph, jnp.asarray([[0.0], [0.0], [0.0], [-1.0]], jnp.float32)], 1)))
        free = np.asarray([NP * P])
    inv = jnp.concatenate([index.inv, jnp.full((k,), int(free[0]), index.inv.dtype)])
    return eqx.tree_at(lambda i: i.inv, index, inv)


# ------------------------------------------------------------------------------------------ query
def _materialise(ok, tree):
    """``tree`` computed once, in a ``lax.cond`` on ``ok`` (zeros otherwise). XLA:CPU never fuses a
    cond's result into its consumers, while these small reductions (boxes over blocks and
    packets) were fused into the packet x superblock mask and recomputed per element of it:
    measured 20 -> 7 ms for that step at 102k triangles and 1 MP (``optimization_barrier`` is
    dropped before fusion on the CPU)."""
    return jax.lax.cond(ok, lambda: tree, lambda: jax.tree_util.tree_map(jnp.zeros_like, tree))


def occluded_directional_indexed(index: ShadowIndex, direction: Float[Array, "3"], *, skip_away: bool = True,
                                 height_cull: bool = True, closed_cull: bool = True,
                                 resort: bool | None = None, early_exit: bool | None = None,
                                 worklist: bool | None = None) -> Bool[Array, " N"]:
    """:func:`~relightjax.shadow.occluded_directional_soa` of the indexed samples toward unit
    ``direction`` (internal frame), in the samples' original order. Samples facing away from
    ``direction`` (``n.d <= 0``) and invalid ones are reported unoccluded: callers multiply by
    ``max(0, n.d)`` and ``valid``.

    The keyword switches (static) turn single culls off, for measuring what each saves
    (``benchmarks/skips.py``): ``skip_away`` (samples facing away test nothing; off, they are
    tested like the others), ``height_cull`` (a block must reach above the packet's lowest
    sample), ``closed_cull`` (closed parts keep only light-facing triangles); ``resort`` (None:
    :data:`RESORT`) re-forms the packets in light space first (:func:`~relightjax.lightspace.relayout`);
    ``early_exit`` (None: :data:`EARLY_EXIT`) stops a packet once all its active samples are occluded;
    ``worklist`` (None: :data:`WORKLIST`) tests the candidate pairs as one flat list
    (:func:`~relightjax.worklist.occluded_pairs`; ``early_exit`` is then ignored).
    """
    d = direction
    e1, e2 = orthonormal_basis(d)
    V = index.bv  # (3 corners, 3 xyz, NB, TB)
    X = V[:, 0] * e1[0] + V[:, 1] * e1[1] + V[:, 2] * e1[2]  # (3, NB, TB)
    Y = V[:, 0] * e2[0] + V[:, 1] * e2[1] + V[:, 2] * e2[2]
    Hd = V[:, 0] * d[0] + V[:, 1] * d[1] + V[:, 2] * d[2]
    area2 = jnp.sum(X * jnp.roll(Y, -1, 0) - Y * jnp.roll(X, -1, 0), 0)
    flip = area2 < 0
    X = jnp.stack([X[0], jnp.where(flip, X[2], X[1]), jnp.where(flip, X[1], X[2])])
    Y = jnp.stack([Y[0], jnp.where(flip, Y[2], Y[1]), jnp.where(flip, Y[1], Y[2])])
    nd = index.bn[0] * d[0] + index.bn[1] * d[1] + index.bn[2] * d[2]
    live = (area2 != 0) & (nd != 0) & (index.bid >= 0)
    if closed_cull:
        live = live & (index.bcull * nd >= 0)
    sd = jnp.where(live, jnp.sign(nd), 0.0)
    nx, ny, nz = index.bn[0] * sd, index.bn[1] * sd, index.bn[2] * sd
    w = jnp.where(live, index.bw * sd, -1.0)
    tid = jnp.where(live, index.bid, -2)
    inf = jnp.float32(jnp.inf)
    big = lambda a: jnp.where(live[None], a, inf)
    small = lambda a: jnp.where(live[None], a, -inf)
    s = BOX_SLACK
    bx0 = jnp.min(big(X), axis=(0, 2)) - s
    bx1 = jnp.max(small(X), axis=(0, 2)) + s
    by0 = jnp.min(big(Y), axis=(0, 2)) - s
    by1 = jnp.max(small(Y), axis=(0, 2)) + s
    bh = jnp.max(small(Hd), axis=(0, 2)) + s  # (NB,)
    NB = bx0.shape[0]
    NS = NB // SB
    sb = lambda a, f: f(a.reshape(NS, SB), axis=1)
    sx0, sx1, sy0, sy1, sh = sb(bx0, jnp.min), sb(bx1, jnp.max), sb(by0, jnp.min), sb(by1, jnp.max), sb(bh, jnp.max)
    # per-block coefficient table (NB, 10, TB) for one gather per candidate block
    coef = jnp.stack([X[0], Y[0], X[1], Y[1], X[2], Y[2], nx, ny, nz, w], axis=1)

    P3, pnrm, pown, pvalid, inv = index.ppos, index.pnrm, index.pown, index.pvalid, index.inv
    early = EARLY_EXIT if early_exit is None else early_exit
    if RESORT if resort is None else resort:
        P3, pnrm, pown, pvalid, inv = relayout(P3, pnrm, pown, pvalid, inv, d)
    qx = P3[0] * e1[0] + P3[1] * e1[1] + P3[2] * e1[2]  # (NP, P)
    qy = P3[0] * e2[0] + P3[1] * e2[1] + P3[2] * e2[2]
    h = P3[0] * d[0] + P3[1] * d[1] + P3[2] * d[2]
    act = pvalid
    if skip_away:
        act = act & (pnrm[0] * d[0] + pnrm[1] * d[1] + pnrm[2] * d[2] > 0)
    if not height_cull:
        bh = jnp.where(jnp.isfinite(bh), jnp.inf, bh)
        sh = jnp.where(jnp.isfinite(sh), jnp.inf, sh)
    ok = jnp.all(jnp.isfinite(d))
    bx0, bx1, by0, by1, bh, sx0, sx1, sy0, sy1, sh, coef, tid = _materialise(
        ok, (bx0, bx1, by0, by1, bh, sx0, sx1, sy0, sy1, sh, coef, tid))

    def box(qx_, qy_, h_, act_):
        return (jnp.min(jnp.where(act_, qx_, inf), -1), jnp.max(jnp.where(act_, qx_, -inf), -1),
                jnp.min(jnp.where(act_, qy_, inf), -1), jnp.max(jnp.where(act_, qy_, -inf), -1),
                jnp.min(jnp.where(act_, h_, inf), -1))

    # per-packet boxes and superblock masks; packets are processed in order of their
    # superblock count so a batch does not wait on one silhouette packet with a huge box
    x0s, x1s, y0s, y1s, hms = _materialise(ok, box(qx, qy, h, act))  # (NP,)
    msb_all = ((sx0[None] <= x1s[:, None]) & (sx1[None] >= x0s[:, None]) & (sy0[None] <= y1s[:, None])
               & (sy1[None] >= y0s[:, None]) & (sh[None] > hms[:, None]))  # (NP, NS)
    nsb_all = jnp.sum(msb_all, 1)
    order = jnp.argsort(nsb_all)

    NSp = -(-NS // K1) * K1
    bbox = jnp.stack([bx0, -bx1, by0, -by1, -bh])  # (5, NB): a block passes if all <= the packet's
    if WORKLIST if worklist is None else worklist:
        lims = jnp.stack([x1s, -x0s, y1s, -y0s, -hms])  # (5, NP)
        occ = occluded_pairs(msb_all, bbox, lims, coef, tid, qx, qy, P3, pown, act)
        return occ.reshape(-1)[inv]

    def one(p):
        qx_, qy_, act_, own = qx[p], qy[p], act[p], pown[p]
        px, py, pz = P3[0, p], P3[1, p], P3[2, p]
        lim = jnp.stack([x1s[p], -x0s[p], y1s[p], -y0s[p], -hms[p]])
        sidx = jnp.nonzero(msb_all[p], size=NSp, fill_value=0)[0]
        nsb = nsb_all[p]

        def dense(b, occ):
            c = coef[b]  # (10, TB)
            ids = tid[b]
            for j in range(TB):
                occ = occ | (directional_hit(tuple(c[r, j] for r in range(10)), qx_, qy_, px, py, pz)
                             & (own != ids[j]))
            return occ

        def chunk(ci, occ):
            # the blocks of the next K1 candidate superblocks, flattened into one list, so a
            # batch of packets loops over blocks, not over (superblock, block) pairs
            ids = jax.lax.dynamic_slice(sidx, (ci * K1,), (K1,))
            ok = ci * K1 + jnp.arange(K1) < nsb
            blocks = (ids[:, None] * SB + jnp.arange(SB)[None, :]).reshape(-1)  # (K1*SB,)
            mb = jnp.all(bbox[:, blocks] <= lim[:, None], 0) & jnp.repeat(ok, SB)
            bl = blocks[jnp.nonzero(mb, size=K1 * SB, fill_value=0)[0]]
            if not early:
                return jax.lax.fori_loop(0, jnp.sum(mb), lambda m, o: dense(bl[m], o), occ)
            n = jnp.sum(mb)
            return jax.lax.while_loop(lambda c: (c[0] < n) & ~jnp.all(c[1] | ~act_),
                                      lambda c: (c[0] + 1, dense(bl[c[0]], c[1])), (jnp.int32(0), occ))[1]

        nchunks = (nsb + K1 - 1) // K1
        occ0 = jnp.zeros(qx_.shape, bool)
        if not early:
            occ = jax.lax.fori_loop(0, nchunks, chunk, occ0)
        else:  # a packet whose active samples are all occluded stops (the answer cannot change)
            occ = jax.lax.while_loop(lambda c: (c[0] < nchunks) & ~jnp.all(c[1] | ~act_),
                                     lambda c: (c[0] + 1, chunk(c[0], c[1])), (jnp.int32(0), occ0))[1]
        return occ & act_

    occ_sorted = jax.lax.map(one, order, batch_size=PACKET_BATCH)  # (NP, P) in `order`
    return _unsort(occ_sorted, order, inv)


def _unsort(rows_sorted, order, inv):
    """Rows computed in packet ``order`` back to the samples' original order (one gather)."""
    NP, P = rows_sorted.shape
    rank = jnp.zeros_like(order).at[order].set(jnp.arange(NP, dtype=order.dtype))
    return rows_sorted.reshape(-1)[rank[inv // P] * P + inv % P]


def occluded_toward_point_indexed(index: ShadowIndex, light: Float[Array, "3"], *, worklist: bool | None = None,
                                  closed_cull: bool | None = None) -> Bool[Array, " N"]:
    """:func:`~relightjax.shadow.occluded_toward_point_soa` of the indexed samples toward the
    point ``light`` (internal frame), in the samples' original order. Samples facing away from
    the light and invalid ones are reported unoccluded (callers weight by ``max(0, n.l)``).

    Culls: a block is tested by a packet only if its bounding sphere meets the cone from the
    light around the packet's bounding sphere, nearer than the packet's farthest point;
    ``closed_cull`` (static; None: :data:`POINT_CLOSED_CULL`): closed parts keep only the faces a
    segment can cross last before the light (:func:`~relightjax.worklist.closed_keep`), and the
    block and superblock spheres shrink to the triangles kept.
    ``worklist`` (static; None: :data:`WORKLIST_POINT`): the candidate pairs as one flat list
    (:func:`~relightjax.worklist.occluded_pairs_point`), else packets in vmapped batches.
    """
    Lp = light
    V = index.bv  # (3 corners, 3 xyz, NB, TB)
    Pc = V - Lp[None, :, None, None]
    Pn = jnp.roll(Pc, -1, 0)

    def cross(u, v):  # over the xyz axis (1) of (corner, xyz, NB, TB) arrays
        x = lambda a, k: a[:, k]
        return jnp.stack([x(u, 1) * x(v, 2) - x(u, 2) * x(v, 1), x(u, 2) * x(v, 0) - x(u, 0) * x(v, 2),
                          x(u, 0) * x(v, 1) - x(u, 1) * x(v, 0)], 1)

    E = cross(Pc, Pn) - cross(Pn, Pc)  # (3 edges, 3 xyz, NB, TB): exactly antisymmetric per edge
    vol = jnp.sum(E[0] * Pc[2], 0)
    sgn = jnp.where(vol >= 0, 1.0, -1.0)
    E = E * sgn[None, None]
    ok = (vol != 0) & (index.bid >= 0)
    sl = index.bn[0] * Lp[0] + index.bn[1] * Lp[1] + index.bn[2] * Lp[2] - index.bw
    bsph, ssph = index.bsph, index.ssph
    if POINT_CLOSED_CULL if closed_cull is None else closed_cull:
        ok = ok & closed_keep(V, index.bcull, index.bpart, sl, Lp)
        bsph, ssph = live_spheres(V, ok, bsph, BOX_SLACK), live_spheres(V, ok, ssph, BOX_SLACK)
    sg = jnp.where(ok & (sl != 0), -jnp.sign(sl), 0.0)
    nx, ny, nz = index.bn[0] * sg, index.bn[1] * sg, index.bn[2] * sg
    w = jnp.where(ok & (sl != 0), index.bw * sg, 1.0)
    tid = jnp.where(ok, index.bid, -2)
    coef = jnp.concatenate([E.reshape(9, *E.shape[2:]), jnp.stack([nx, ny, nz, w])], 0)  # (13, NB, TB)
    coef = jnp.moveaxis(coef, 0, 1)  # (NB, 13, TB)
    NB = coef.shape[0]
    NS = NB // SB

    P3 = index.ppos
    Dx, Dy, Dz = P3[0] - Lp[0], P3[1] - Lp[1], P3[2] - Lp[2]
    act = index.pvalid & (index.pnrm[0] * Dx + index.pnrm[1] * Dy + index.pnrm[2] * Dz < 0)
    # packet cones from the light
    u = index.psph[:3] - Lp[:, None]
    Dp = jnp.sqrt(jnp.sum(u * u, 0))
    rp = index.psph[3]
    a_all = u / jnp.maximum(Dp, 1e-30)
    sin_a = jnp.clip(rp / jnp.maximum(Dp, 1e-30), 0.0, 1.0)
    inside = Dp <= rp  # the light within the packet's sphere: every direction
    cos_a = jnp.where(inside, -1.0, jnp.sqrt(1.0 - sin_a * sin_a))
    sin_a = jnp.where(inside, 0.0, sin_a)
    dmax = Dp + rp
    msb_all = jax.vmap(lambda a, ca, sa, dm: cone_pass(ssph, Lp, a, ca, sa, dm))(a_all.T, cos_a, sin_a, dmax)
    msb_all = msb_all & (rp >= 0)[:, None] & jnp.any(act, 1)[:, None]
    if WORKLIST_POINT if worklist is None else worklist:
        occ = occluded_pairs_point(msb_all, bsph, Lp, (a_all, cos_a, sin_a, dmax), coef, tid,
                                   jnp.stack([Dx, Dy, Dz]), P3, index.pown, act)
        return occ.reshape(-1)[index.inv]
    nsb_all = jnp.sum(msb_all, 1)
    order = jnp.argsort(nsb_all)

    def one(p):
        px, py, pz = P3[0, p], P3[1, p], P3[2, p]
        dx, dy, dz = Dx[p], Dy[p], Dz[p]
        own, act_ = index.pown[p], act[p]
        a, ca, sa, dm = a_all[:, p], cos_a[p], sin_a[p], dmax[p]
        sidx = jnp.nonzero(msb_all[p], size=NS, fill_value=0)[0]

        def sbody(k, occ):
            base = sidx[k] * SB
            bs = jax.lax.dynamic_slice(bsph, (0, base), (4, SB))
            mb = cone_pass(bs, Lp, a, ca, sa, dm)
            bidx = jnp.nonzero(mb, size=SB, fill_value=0)[0] + base

            def bbody(m, occ):
                b = bidx[m]
                c = coef[b]  # (13, TB)
                ids = tid[b]
                for j in range(TB):
                    hit = cone_hit(tuple(c[q, j] for q in range(13)), dx, dy, dz, px, py, pz)
                    occ = occ | (hit & (own != ids[j]))
                return occ

            return jax.lax.fori_loop(0, jnp.sum(mb), bbody, occ)

        occ = jax.lax.fori_loop(0, nsb_all[p], sbody, jnp.zeros(px.shape, bool))
        return occ & act_

    occ_sorted = jax.lax.map(one, order, batch_size=PACKET_BATCH)
    return _unsort(occ_sorted, order, index.inv)
