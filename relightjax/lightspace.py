"""Packets of sample points formed in light space, for the shadow index's directional rays.

:mod:`relightjax.accel` groups the samples of an image into screen tiles once. A tile across a
depth discontinuity, or seen by a grazing sun, has a large light-space footprint, and each of
its samples is tested against every triangle of every block under that footprint. Packets made
of samples that are neighbours *in light space* (their projections onto the plane normal to
the sun) have the smallest footprints for that sun. Two ways, both exact (the order of the
samples changes which packet tests which block, never a sample's answer):

- :func:`light_order` (host, numpy, at build time): the slot order toward one fixed direction
  (``accel.LIGHT_DIR``), i.e. an order cached for one sun;
- :func:`relayout` (traced, inside the jitted query, ``accel.RESORT``): the index's packets
  re-formed per frame by a ``jnp.argsort`` of a light-space Morton key.

Measured (``benchmarks/packets.py``, ``docs/performance.md``): neither is the default. The
per-frame sort costs more than the whole shadow test it reorganises on XLA:CPU; an order cached
for another sun saves nothing 20 degrees away.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .shadow import orthonormal_basis

KEY_BITS = 10  # per light-space axis of the per-frame Morton key (a 1024 x 1024 grid over the active box)


def morton2(q: np.ndarray) -> np.ndarray:
    """32-bit Morton codes of 2D points ``q (n, 2)`` in [0, 1) (host)."""
    v = np.clip((q * 65536).astype(np.int64), 0, 65535)

    def spread(x):
        x = (x | (x << 8)) & 0x00FF00FF
        x = (x | (x << 4)) & 0x0F0F0F0F
        x = (x | (x << 2)) & 0x33333333
        x = (x | (x << 1)) & 0x55555555
        return x

    return (spread(v[:, 0]) << 1) | spread(v[:, 1])


def light_order(pos: np.ndarray, nrm: np.ndarray, valid: np.ndarray | None, d: np.ndarray, P: int) -> np.ndarray:
    """Slot order (-1: padding) of samples ``pos, nrm (3, N)`` in packets of ``P`` toward unit
    ``d``: the valid samples facing ``d``, then the other valid ones, each group in Morton order
    of the samples' projections onto the plane normal to ``d`` (a sun a little off ``d`` still
    finds its samples in compact packets) and padded to whole packets, then the invalid ones."""
    N = pos.shape[1]
    e1, e2 = (np.asarray(e, np.float64) for e in orthonormal_basis(jnp.asarray(d, jnp.float32)))
    ok = np.ones(N, bool) if valid is None else np.asarray(valid, bool)
    facing = np.asarray(d, np.float64) @ nrm > 0
    groups = []
    for sel in (ok & facing, ok & ~facing):
        idx = np.nonzero(sel)[0]
        if idx.size:
            q = np.stack([e1 @ pos[:, idx], e2 @ pos[:, idx]], 1)
            lo, hi = q.min(0), q.max(0)
            idx = idx[np.argsort(morton2((q - lo) / np.maximum(hi - lo, 1e-30)), kind="stable")]
        groups += [idx, np.full((-idx.size) % P, -1)]
    rest = np.nonzero(~ok)[0]
    return np.concatenate(groups + [rest, np.full((-rest.size) % P, -1)])


def _spread2(x):
    """The low 16 bits of int32 ``x`` moved to the even bits (traced)."""
    x = (x | (x << 8)) & 0x00FF00FF
    x = (x | (x << 4)) & 0x0F0F0F0F
    x = (x | (x << 2)) & 0x33333333
    return (x | (x << 1)) & 0x55555555


def relayout(ppos: Float[Array, "3 NP P"], pnrm: Float[Array, "3 NP P"], pown: Int[Array, "NP P"],
             pvalid: Bool[Array, "NP P"], inv: Int[Array, " N"], d: Float[Array, " 3"]):
    """The packets re-formed toward ``d`` (traced): every slot gets a key, the 2D Morton code of
    its light-space position on a ``2^KEY_BITS`` grid over the active samples' box (inactive
    slots, invalid or facing away, sort last), the slots are sorted by it and cut into packets
    of the same size. Returns ``(ppos, pnrm, pown, pvalid, inv)`` of the new layout."""
    e1, e2 = orthonormal_basis(d)
    x = ppos.reshape(3, -1)
    n = pnrm.reshape(3, -1)
    act = pvalid.reshape(-1) & (n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0)
    qx = x[0] * e1[0] + x[1] * e1[1] + x[2] * e1[2]
    qy = x[0] * e2[0] + x[1] * e2[1] + x[2] * e2[2]
    inf = jnp.float32(jnp.inf)
    lo_x, hi_x = jnp.min(jnp.where(act, qx, inf)), jnp.max(jnp.where(act, qx, -inf))
    lo_y, hi_y = jnp.min(jnp.where(act, qy, inf)), jnp.max(jnp.where(act, qy, -inf))
    g = float(2 ** KEY_BITS)
    cell = lambda q, lo, hi: jnp.clip(((q - lo) / jnp.maximum(hi - lo, 1e-30) * g).astype(jnp.int32), 0,
                                      2 ** KEY_BITS - 1)
    key = (_spread2(cell(qx, lo_x, hi_x)) << 1) | _spread2(cell(qy, lo_y, hi_y))
    key = jnp.where(act, key, jnp.int32(2 ** 30))  # inactive slots last
    perm = jnp.argsort(key).astype(jnp.int32)  # new slot -> old slot
    rank = jnp.zeros_like(perm).at[perm].set(jnp.arange(perm.size, dtype=jnp.int32))  # old slot -> new
    take = lambda a: a.reshape(a.shape[:-2] + (-1,))[..., perm].reshape(a.shape)
    return take(ppos), take(pnrm), take(pown), take(pvalid), rank[inv]
