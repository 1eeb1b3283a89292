"""The paper's per-vertex variant (section 4.2): the ratio at vertices of an adaptively
subdivided mesh, interpolated over each triangle (Gouraud), instead of per pixel.

The paper stores the reflectance ``1/I_o`` at mesh vertices, lets the graphics hardware compute
``I_r`` per vertex and interpolate the product, and modulates the photo with it; the mesh is
subdivided where the irradiance changes fast (shadow boundaries) so linear interpolation is
good enough. Here:

- *Subdivision* (host, once): every triangle seen by the camera is refined 1:4 in barycentric
  space, uniformly for ``min_level`` levels, then only where the bake of ``I_o`` at the three
  edge midpoints departs from the linear interpolation of the corners by more than ``tol``
  (relative), up to ``max_level``. Vertices are per-triangle barycentric grid points (exact
  integer keys), so a refined triangle never cracks against a coarse neighbour: interpolation
  happens inside the original triangle, located by the camera's G-buffer.
- *Lookup* (host, once): each pixel descends its triangle's tree to a leaf and stores the leaf's
  three vertex ids and its barycentric weights.
- *Per frame* (jitted): ``I_r`` at the V vertices only, the regularised ratio per vertex, and a
  gather-and-blend per pixel: ``relit = photo * sum_k w_k ratio[v_k]``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .bake import BakeOptions, bake_surface
from .camera import Camera
from .geometry import Geometry
from .irradiance import Surface
from .lights import Lighting
from .raster import GBuffer
from .relight import Relighter
from .xla import jit

_LUM = np.array([0.2126, 0.7152, 0.0722], np.float32)


def _samples(geom: Geometry, cam_internal, tri, bary):
    """Surface samples at barycentric points ``bary (N, 3)`` of triangles ``tri (N,)``."""
    v0, v1, v2 = (np.asarray(a)[tri] for a in (geom.v0, geom.v1, geom.v2))
    p = bary[:, :1] * v0 + bary[:, 1:2] * v1 + bary[:, 2:3] * v2
    n = np.asarray(geom.normal)[tri]
    n = np.where(np.sum(n * (cam_internal - p), -1, keepdims=True) < 0, -n, n)
    # the shadow index for large meshes (runs of samples: vertices are no image)
    return Surface.from_points(p, n, tri).with_index(geom)


class VertexRelighter(eqx.Module):
    """Per-vertex ratio relighting. ``vertex (H, W, 3)`` int32 leaf-corner ids (into the V
    vertex samples), ``weight (H, W, 3)`` float32, ``photo (H, W, 3)``, ``valid (H, W)``;
    ``inner`` the ratio evaluator on the vertex samples; ``num_vertices`` V."""

    inner: Relighter
    vertex: Int[Array, "H W 3"]
    weight: Float[Array, "H W 3"]
    photo: Float[Array, "H W 3"]
    valid: Array
    num_vertices: int = eqx.field(static=True)

    def __call__(self, lighting: Lighting) -> Float[Array, "H W 3"]:
        return _vertex_relight(self, lighting)


@jit
def _vertex_relight(vr: VertexRelighter, lighting: Lighting):
    ratio_v = vr.inner(lighting).reshape(-1, 3)  # inner photo is 1: A = 1/I_o
    ratio = jnp.einsum("hwk,hwkc->hwc", vr.weight, ratio_v[vr.vertex])
    return jnp.where(vr.valid[..., None], vr.photo * ratio, vr.photo)


def build_vertex_relighter(photo, gb: GBuffer, geom: Geometry, camera: Camera, lighting: Lighting,
                           options: BakeOptions = BakeOptions(), min_level: int = 2, max_level: int = 6,
                           tol: float = 0.05) -> VertexRelighter:
    """Subdivide, bake ``I_o`` at the vertices and build the per-vertex relighter.

    ``photo (H, W, 3)`` linear; ``min_level``/``max_level`` bound the 1:4 refinement levels;
    ``tol`` the relative midpoint error of ``I_o`` (luminance) that triggers a split.
    """
    H, W = gb.shape
    G = 1 << max_level
    S = G + 1
    cam_i = geom.to_internal(camera.center)
    tri_px = np.asarray(gb.tri_id).reshape(-1)
    tris = np.unique(tri_px[tri_px >= 0])
    values: dict[int, float] = {}
    keys_all: list[np.ndarray] = []

    def key(t, ij):
        return t.astype(np.int64) * S * S + ij[:, 0].astype(np.int64) * S + ij[:, 1]

    def evaluate(t, ij):
        k = key(t, ij)
        new, first = np.unique(k[[kk not in values for kk in k]], return_index=True) if len(k) else (k, k)
        if len(new):
            sel = np.asarray([kk not in values for kk in k])
            tn, ijn = t[sel][first], ij[sel][first]
            b = np.stack([G - ijn[:, 0] - ijn[:, 1], ijn[:, 0], ijn[:, 1]], 1) / G
            I = np.asarray(bake_surface(_samples(geom, cam_i, tn, b), geom, lighting, options)[0]) @ _LUM
            values.update(zip(new.tolist(), I.tolist()))
            keys_all.append(new)
        return np.array([values[kk] for kk in k.tolist()])

    # node arrays: triangle, corners (3, 2) integer barycentric grid coords, children (4,)
    node_tri = tris.copy()
    node_c = np.broadcast_to(np.array([[0, 0], [G, 0], [0, G]]), (len(tris), 3, 2)).copy()
    children = np.full((len(tris), 4), -1, np.int64)
    frontier = np.arange(len(tris))
    for level in range(max_level):
        if len(frontier) == 0:
            break
        c = node_c[frontier]
        t = node_tri[frontier]
        mids = np.stack([(c[:, 0] + c[:, 1]) // 2, (c[:, 1] + c[:, 2]) // 2, (c[:, 2] + c[:, 0]) // 2], 1)
        if level < min_level:
            split = np.ones(len(frontier), bool)
        else:
            Ic = evaluate(np.repeat(t, 3), c.reshape(-1, 2)).reshape(-1, 3)
            Im = evaluate(np.repeat(t, 3), mids.reshape(-1, 2)).reshape(-1, 3)
            lin = 0.5 * (Ic + np.roll(Ic, -1, 1))
            scale = np.maximum(np.abs(Ic).mean(1, keepdims=True), 1e-6 * max(np.abs(Ic).max(), 1e-30))
            split = np.max(np.abs(Im - lin) / scale, 1) > tol
        parents = frontier[split]
        if len(parents) == 0:
            break
        cs, ms = c[split], mids[split]
        A, B, C = cs[:, 0], cs[:, 1], cs[:, 2]
        mAB, mBC, mCA = ms[:, 0], ms[:, 1], ms[:, 2]
        kids = np.stack([np.stack(k, 1) for k in ((A, mAB, mCA), (mAB, B, mBC), (mCA, mBC, C), (mBC, mCA, mAB))], 1)
        first = len(node_tri)
        node_tri = np.concatenate([node_tri, np.repeat(node_tri[parents], 4)])
        node_c = np.concatenate([node_c, kids.reshape(-1, 3, 2)])
        children = np.concatenate([children, np.full((4 * len(parents), 4), -1, np.int64)])
        children[parents] = first + np.arange(4 * len(parents)).reshape(-1, 4)
        frontier = first + np.arange(4 * len(parents))

    # per-pixel descent to a leaf
    root_of = np.full(max(int(tri_px.max()) + 1, 1), -1, np.int64)
    root_of[tris] = np.arange(len(tris))
    valid = tri_px >= 0
    node = np.where(valid, root_of[np.maximum(tri_px, 0)], 0)
    lam = np.asarray(gb.bary, np.float64).reshape(-1, 3).copy()
    for _ in range(max_level):
        ch = children[node]
        has = valid & (ch[:, 0] >= 0)
        if not has.any():
            break
        which = np.where(lam[:, 0] >= 0.5, 0, np.where(lam[:, 1] >= 0.5, 1, np.where(lam[:, 2] >= 0.5, 2, 3)))
        l2 = 2 * lam
        new = np.where(which[:, None] == 0, l2 - [1, 0, 0], 0)
        new = np.where(which[:, None] == 1, l2 - [0, 1, 0], new)
        new = np.where(which[:, None] == 2, l2 - [0, 0, 1], new)
        new = np.where(which[:, None] == 3, 1 - l2, new)
        lam = np.where(has[:, None], new, lam)
        node = np.where(has, ch[np.arange(len(ch)), which], node)
    lam = np.clip(lam, 0, None)
    lam /= np.maximum(lam.sum(1, keepdims=True), 1e-30)
    corner_keys = key(np.repeat(node_tri[node], 3), node_c[node].reshape(-1, 2)).reshape(-1, 3)
    # every leaf corner used by a pixel needs a vertex sample
    used = np.unique(corner_keys[valid].reshape(-1))
    vt = used // (S * S)
    vij = np.stack([(used // S) % S, used % S], 1)
    b = np.stack([G - vij[:, 0] - vij[:, 1], vij[:, 0], vij[:, 1]], 1) / G
    surf = _samples(geom, cam_i, vt, b)
    Io, sky, st, pt = bake_surface(surf, geom, lighting, options)
    Vn = len(used)
    inner = Relighter.from_samples(np.ones((Vn, 3), np.float32), surf, np.asarray(geom.part)[vt], geom, lighting,
                                   Io, sky, st, pt, (Vn, 1))
    vid = np.searchsorted(used, np.where(valid[:, None], corner_keys, used[0] if Vn else 0))
    vid = np.where(valid[:, None], vid, 0)
    w = np.where(valid[:, None], lam, 0.0)
    return VertexRelighter(inner=inner, vertex=jnp.asarray(vid.reshape(H, W, 3), jnp.int32),
                           weight=jnp.asarray(w.reshape(H, W, 3), jnp.float32),
                           photo=jnp.asarray(np.asarray(photo, np.float32)),
                           valid=jnp.asarray(valid.reshape(H, W)), num_vertices=Vn)
