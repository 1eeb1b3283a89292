"""A flat (packet, block) work list for the shadow index's directional (sun) rays.

:func:`relightjax.accel.occluded_directional_indexed` processes packets in vmapped batches:
each batch runs its block loop as long as its longest packet. At 102k triangles and 1 MP the
tiles' 34,227 candidate (packet, block) pairs cost those batches at least 112,896 pair
iterations (``docs/performance.md``). Here every candidate pair is one item of a flat list,
and the list is processed in chunks of :data:`CHUNK` items, each item one packet's samples
against one block's triangles, so no item waits on another packet's work:

1. the candidate (packet, superblock) pairs (the caller's mask, ``(NP, NS)``) are numbered by a
   ``cumsum`` over the flat mask; segment ``s`` takes items ``s * CAP ... s * CAP + CAP - 1``,
   each found by a ``searchsorted`` in that cumsum (gathers only, no scatter);
2. each item's :data:`~relightjax.accel.SB` blocks are box- and height-culled against its
   packet, and the surviving (packet, block) pairs numbered the same way (at most ``CAP * SB``:
   a segment cannot overflow);
3. chunks of :data:`CHUNK` pairs run the per-pair test (the brute-force test itself,
   :func:`~relightjax.shadow.directional_hit`) and OR their hits into their packets' rows
   (one row-window scatter-max per chunk).

A scene with more than :data:`CAP` candidate (packet, superblock) pairs takes more segments (a
``fori_loop`` whose count is traced): capacity changes the time, never the answer. Every pair
the caller's culls keep is tested, so the result is bit for bit the batched path's and brute
force's (``tests/test_accel.py``). Pure JAX, jitted with the caller, no host sync.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .shadow import directional_hit

CAP = 16384  # (packet, superblock) pairs per segment (more take more segments, never dropped)
CHUNK = 2048  # (packet, block) pairs a step (102k tris, 1 MP: 2048 0.56-0.71x the batched time, 128 1.10x)


def nth_true(csum: Int[Array, " M"], k: Int[Array, " K"]) -> Int[Array, " K"]:
    """Flat index of the ``k``-th (0-based) True of a mask whose inclusive cumsum is ``csum``
    (``k`` past the count gives an index in range; the caller masks those items)."""
    i = jnp.searchsorted(csum, k + 1, side="left", method="scan_unrolled")
    return jnp.minimum(i, csum.shape[0] - 1).astype(jnp.int32)


def occluded_pairs(msb: Bool[Array, "NP NS"], bbox: Float[Array, "5 NB"], lim: Float[Array, "5 NP"],
                   coef: Float[Array, "NB 10 TB"], tid: Int[Array, "NB TB"], qx: Float[Array, "NP P"],
                   qy: Float[Array, "NP P"], pos: Float[Array, "3 NP P"], own: Int[Array, "NP P"],
                   act: Bool[Array, "NP P"], *, cap: int | None = None, chunk: int | None = None
                   ) -> Bool[Array, "NP P"]:
    """Occlusion of every packet slot ``(NP, P)`` (False where ``act`` is False).

    ``msb``: candidate superblocks per packet; ``bbox``: per-block ``[x0, -x1, y0, -y1, -top]``
    in light space and ``lim``: per-packet ``[x1, -x0, y1, -y0, -lowest]`` (a block is a
    candidate where all five ``bbox <= lim``); ``coef (NB, 10, TB)``, ``tid (NB, TB)``: the
    blocks' light-space triangle coefficients and ids (-2: dead slot); ``qx, qy``: the slots'
    light-space coordinates, ``pos`` their internal coordinates, ``own`` their own triangle.
    ``cap``/``chunk`` (static; None: :data:`CAP`, :data:`CHUNK`).
    """
    cap = CAP if cap is None else cap
    chunk = CHUNK if chunk is None else chunk
    NS = msb.shape[1]
    NB, TB = tid.shape
    SB = NB // NS
    c1 = jnp.cumsum(msb.reshape(-1), dtype=jnp.int32)
    n1 = c1[-1]
    arange_sb = jnp.arange(SB, dtype=jnp.int32)

    def segment(s, occ):
        k = s * cap + jnp.arange(cap, dtype=jnp.int32)
        f = nth_true(c1, k)
        p1 = jnp.where(k < n1, f // NS, 0)
        blocks = (f % NS)[:, None] * SB + arange_sb[None, :]  # (cap, SB)
        mb = jnp.all(bbox[:, blocks] <= lim[:, p1][:, :, None], 0) & (k < n1)[:, None]
        c2 = jnp.cumsum(mb.reshape(-1), dtype=jnp.int32)
        n2 = c2[-1]
        pk = jnp.repeat(p1, SB)
        bk = blocks.reshape(-1)

        def step(ci, occ):
            k2 = ci * chunk + jnp.arange(chunk, dtype=jnp.int32)
            g = nth_true(c2, k2)
            live = k2 < n2
            p = pk[g]
            b = bk[g]
            c, ids = coef[b], tid[b]  # (chunk, 10, TB), (chunk, TB)
            qx_, qy_, own_, (px, py, pz) = qx[p], qy[p], own[p], pos[:, p]  # (chunk, P)
            hit = jnp.zeros(qx_.shape, bool)
            for j in range(TB):
                cj = tuple(c[:, r, j][:, None] for r in range(10))
                hit = hit | (directional_hit(cj, qx_, qy_, px, py, pz) & (own_ != ids[:, j][:, None]))
            return occ.at[p].max(hit & live[:, None])  # items past the count (clamped) add nothing

        return jax.lax.fori_loop(0, (n2 + chunk - 1) // chunk, step, occ)

    occ = jax.lax.fori_loop(0, (n1 + cap - 1) // cap, segment, jnp.zeros(qx.shape, bool))
    return occ & act
