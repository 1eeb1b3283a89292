"""The camera G-buffer: primary visibility per pixel (pure JAX, jitted), paper section 3.

The rasteriser is an exact primary-ray caster with screen-tile binning (the approach of tiled
GPU rasterisers, without their sample-grid approximations):

1. *Per triangle* (jitted): the bounding box of its projection onto the undistorted normalised
   image plane ``(x/z, y/z)``, clipped to the near plane ``z = NEAR_Z``: a triangle wholly
   behind it is binned nowhere, one crossing it gets the box of its corners in front extended
   along its crossing edges' projected directions (exact: those edges project to rays out to
   infinity), not the whole screen. Geometry within ``NEAR_Z`` (1e-7 scene radii) of the
   camera plane is not drawn; the hit test below only accepts rays inside the triangle's cone.
2. *Binning* (jitted, two sizes read back to the host): every (triangle, tile) pair whose boxes
   overlap is listed, sorted by tile, and each tile gets a contiguous range of candidates.
   Tiles are ``TILE x TILE`` pixels; with lens distortion a tile's box is the box of its
   pixels' undistorted coordinates, so binning stays exact for any OpenCV distortion.
3. *Per tile* (jitted, ``lax.map`` over batches of tiles): a loop over the tile's candidates in
   blocks of ``CAND_BLOCK``; each pixel ray ``C + t D`` is tested against each candidate with
   the watertight cone test of :mod:`relightjax.shadow` (edge normals seen from the camera
   centre), keeping the nearest hit (ties go to the lower triangle id).

Work is O(pixels x candidates per tile) instead of O(pixels x triangles), and memory is
bounded by the tile batch, not by the triangle count. The triangle, pair and tile lists are
compiled for bucketed lengths (:func:`size_bucket`: zero-area padding triangles, pairs sorted
past the last tile, tiles that count no pair), so scenes, camera poses and image sizes of like
sizes share the compiled programs.
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .camera import Camera
from .geometry import Geometry
from .shadow import cone_coeffs
from .xla import jit

TILE = 16
CAND_BLOCK = 32
TILE_BATCH = 64
NEAR_Z = 1e-7  # internal units: the near plane (geometry nearer the camera plane is not drawn)


class GBuffer(eqx.Module):
    """Per-pixel primary visibility for the fixed camera. Shapes for an ``H x W`` image:

    - ``tri_id (H, W)`` int32, -1 where no geometry is seen (background);
    - ``bary (H, W, 3)`` float32 barycentrics of the hit w.r.t. the triangle's corners;
    - ``depth (H, W)`` float32 camera-space z in world units (``inf`` on background);
    - ``position (H, W, 3)`` float32 world position (``0`` on background);
    - ``position_internal (H, W, 3)`` float32 the same in the geometry's internal frame;
    - ``normal (H, W, 3)`` float32 unit geometric normal facing the camera (``0`` on background);
    - ``part (H, W)`` int32 part index, -1 on background.
    """

    tri_id: Int[Array, "H W"]
    bary: Float[Array, "H W 3"]
    depth: Float[Array, "H W"]
    position: Float[Array, "H W 3"]
    position_internal: Float[Array, "H W 3"]
    normal: Float[Array, "H W 3"]
    part: Int[Array, "H W"]

    @property
    def valid(self):
        return self.tri_id >= 0

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.tri_id.shape)


def _tile_boxes(xy: np.ndarray, tile: int):
    """Per-tile boxes of normalised coordinates; ``xy (Hp, Wp, 2)`` padded to tile multiples."""
    Hp, Wp, _ = xy.shape
    t = xy.reshape(Hp // tile, tile, Wp // tile, tile, 2)
    lo = t.min(axis=(1, 3))  # (NTY, NTX, 2)
    hi = t.max(axis=(1, 3))
    # conservative monotone column / row bounds (exact for no distortion)
    col_lo = np.minimum.accumulate(lo[..., 0].min(0)[::-1])[::-1]  # suffix min over columns
    col_hi = np.maximum.accumulate(hi[..., 0].max(0))  # prefix max
    row_lo = np.minimum.accumulate(lo[..., 1].min(1)[::-1])[::-1]
    row_hi = np.maximum.accumulate(hi[..., 1].max(1))
    return col_lo, col_hi, row_lo, row_hi


@jit
def _triangle_tile_ranges(geom: Geometry, cam_c, R, col_lo, col_hi, row_lo, row_hi, ntx, nty):
    """Per triangle ``(c0, r0, nc, count)``: its first tile column and row, its number of tile
    columns and of tiles. The tile bounds may be padded past the ``ntx`` columns and ``nty`` rows
    (traced) with ``+inf``: the last column and row are clamped to the real ones, so padding
    changes nothing."""
    V = jnp.stack([geom.v0, geom.v1, geom.v2], 1) - cam_c  # (T, 3, 3)
    P = V @ R.T
    # clip each triangle to the half-space in front of the near plane z = NEAR_Z: its visible
    # part projects into the box of its corners in front and, along each edge crossing the
    # plane, of the ray from the front corner's projection A' outward: the projection of
    # A + s (B - A) is A' + s / (z_A z(s)) * (dXY z_A - A_XY dz), a fixed direction, out to
    # (practically) infinity as z(s) -> NEAR_Z. A triangle wholly behind the plane is not binned.
    z = P[..., 2]
    front = z > NEAR_Z  # (T, 3)
    zs = jnp.where(front, z, 1.0)
    x, y = P[..., 0] / zs, P[..., 1] / zs
    inf = jnp.float32(jnp.inf)
    x0, x1 = jnp.min(jnp.where(front, x, inf), 1), jnp.max(jnp.where(front, x, -inf), 1)
    y0, y1 = jnp.min(jnp.where(front, y, inf), 1), jnp.max(jnp.where(front, y, -inf), 1)
    for k in range(3):
        for j in ((k + 1) % 3, (k + 2) % 3):  # edges from front corner k to behind corner j
            out = front[:, k] & ~front[:, j]
            A, B = P[:, k], P[:, j]
            dz = B[:, 2] - A[:, 2]
            for axis in range(2):
                dxy = B[:, axis] - A[:, axis]
                g = dxy * A[:, 2] - A[:, axis] * dz
                # the sign of g decides the side; within its rounding, extend both ways
                err = 8 * jnp.finfo(P.dtype).eps * (jnp.abs(dxy * A[:, 2]) + jnp.abs(A[:, axis] * dz))
                lo_ext = out & (g <= err)
                hi_ext = out & (g >= -err)
                if axis == 0:
                    x0, x1 = jnp.where(lo_ext, -inf, x0), jnp.where(hi_ext, inf, x1)
                else:
                    y0, y1 = jnp.where(lo_ext, -inf, y0), jnp.where(hi_ext, inf, y1)
    seen = jnp.any(front, 1)
    x0, x1 = jnp.where(seen, x0, 0.0), jnp.where(seen, x1, 0.0)
    y0, y1 = jnp.where(seen, y0, 0.0), jnp.where(seen, y1, 0.0)
    fin = lambda a: jnp.where(jnp.isfinite(a), jnp.abs(a), 0.0)
    # widen by a few ulps so float rounding can never drop a pixel centre on the box's edge
    mx = 1e-5 * (1.0 + jnp.maximum(fin(x0), fin(x1)))
    my = 1e-5 * (1.0 + jnp.maximum(fin(y0), fin(y1)))
    x0, x1, y0, y1 = x0 - mx, x1 + mx, y0 - my, y1 + my
    c0 = jnp.searchsorted(col_hi, x0, side="left")
    c1 = jnp.minimum(jnp.searchsorted(col_lo, x1, side="right") - 1, ntx - 1)
    r0 = jnp.searchsorted(row_hi, y0, side="left")
    r1 = jnp.minimum(jnp.searchsorted(row_lo, y1, side="right") - 1, nty - 1)
    nc = jnp.maximum(c1 - c0 + 1, 0)
    nr = jnp.maximum(r1 - r0 + 1, 0)
    # a triangle with zero area can never be hit: do not bin it
    area = jnp.linalg.norm(jnp.cross(geom.v1 - geom.v0, geom.v2 - geom.v0), axis=-1)
    count = jnp.where((area > 0) & seen, nc * nr, 0)
    return c0, r0, nc, count


def size_bucket(n: int) -> int:
    """The static length a list of ``n`` entries is compiled for: ``n`` rounded up to one of
    1, 1.25, 1.5 or 1.75 times a power of two (at least 64), at most 25% padding. Used for the
    (triangle, tile) pair list (the exact count made a program per camera pose), the triangle
    list (a program per scene) and the tile list (a program per image size)."""
    if n <= 64:
        return 64
    q = 1 << (n.bit_length() - 3)  # a quarter of the power of two at or below n
    return -(-n // q) * q


def _padded_triangles(geom: Geometry) -> Geometry:
    """The rasteriser's view of ``geom``: its per-triangle arrays padded to ``size_bucket(T)``
    triangles, and none of the scene's static fields (its frame), so scenes of like triangle
    counts share the rasteriser's programs.

    A padding triangle has all three corners at the origin: zero area, so it is binned to no
    tile (``count`` 0) and never enters a tile's candidate list; its cone coefficients are zero
    (``ok`` False, plane distance 0), so it could not be hit either. Every program is per
    triangle or reads triangles by the ids the binning lists, so the real triangles' results are
    those of the unpadded list."""
    T = geom.num_triangles
    pad = size_bucket(T) - T
    z = lambda a: a if pad == 0 else jax.device_put(np.pad(np.asarray(a), ((0, pad),) + ((0, 0),) * (np.ndim(a) - 1)))
    return Geometry(v0=z(geom.v0), v1=z(geom.v1), v2=z(geom.v2), normal=z(geom.normal), plane=z(geom.plane),
                    part=z(geom.part), orient=z(geom.orient), centre=(0.0, 0.0, 0.0), scale=1.0, short_loop=0)


@jit(static_argnames=("total", "ntiles"))
def _bin_pairs(c0, r0, nc, count, ntx, total, ntiles):
    """The pairs sorted by tile: ``(tri_sorted (total,), tile_start, tile_count (ntiles,))``,
    tiles numbered ``row * ntx + column`` (``ntx`` traced: one program for every image width).
    ``total`` may exceed the real pair count: the extra entries take the tile id ``ntiles``,
    sort after every real pair and count in no tile. ``ntiles`` may exceed the image's tile
    count: the extra tiles count no pair."""
    ends = jnp.cumsum(count)
    starts = ends - count
    p = jnp.arange(total, dtype=jnp.int32)
    real = p < ends[-1]
    tri = jnp.minimum(jnp.searchsorted(ends, p, side="right"), count.shape[0] - 1).astype(jnp.int32)
    local = p - starts[tri]
    ncols = jnp.maximum(nc[tri], 1)
    tile = jnp.where(real, (r0[tri] + local // ncols) * ntx + (c0[tri] + local % ncols), ntiles)
    order = jnp.argsort(tile, stable=True)
    tri_sorted = tri[order]
    tile_count = jnp.zeros((ntiles + 1,), jnp.int32).at[tile].add(1)[:ntiles]
    tile_start = jnp.cumsum(tile_count) - tile_count
    return tri_sorted, tile_start, tile_count


@jit
def _camera_coeffs(geom: Geometry, cam_c):
    nab, nbc, nca, ok = cone_coeffs(geom, cam_c)
    # (T, 13): the three edge normals, the unit normal, and the plane distance w - n.C (zero
    # when the plane passes through the camera: never hit); t = (w - n.C) / (n.D)
    num = jnp.where(ok, geom.plane - geom.normal @ cam_c, 0.0)
    return jnp.concatenate([nab, nbc, nca, geom.normal, num[:, None]], axis=1)


@jit
def _raster_tiles(coeffs, tri_sorted, tile_start, tile_count, dirs_tiles):
    """dirs_tiles (NT, TILE*TILE, 3) -> the nearest hit's ``(t, tri)`` per pixel."""
    pad = jnp.full((CAND_BLOCK,), -1, jnp.int32)
    tri_sorted = jnp.concatenate([tri_sorted, pad])
    coeffs = jnp.concatenate([coeffs, jnp.zeros((1, coeffs.shape[1]), coeffs.dtype)])  # row -1

    def one_tile(args):
        start, count, D = args
        npx = D.shape[0]

        def body(k, carry):
            best_t, best_i = carry
            idx = jax.lax.dynamic_slice(tri_sorted, (start + k * CAND_BLOCK,), (CAND_BLOCK,))
            idx = jnp.where(jnp.arange(CAND_BLOCK) + k * CAND_BLOCK < count, idx, -1)
            c = coeffs[idx]  # (B, 13); row -1 is all zeros (never hit)
            e = jnp.einsum("pk,bjk->pbj", D, c[:, :12].reshape(-1, 4, 3))  # (P, B, 4)
            eab, ebc, eca, nd = e[..., 0], e[..., 1], e[..., 2], e[..., 3]
            num = c[:, 12][None, :]
            inside = (eab >= 0) & (ebc >= 0) & (eca >= 0) & (num * nd > 0) & (idx[None, :] >= 0)
            t = jnp.where(inside, num / jnp.where(inside, nd, 1.0), jnp.inf)
            j = jnp.argmin(t, axis=1)
            rows = jnp.arange(npx)
            tb = t[rows, j]
            ib = idx[j]
            better = tb < best_t  # strict: earlier (lower id) candidates win ties
            return jnp.where(better, tb, best_t), jnp.where(better, ib, best_i)

        init = (jnp.full((npx,), jnp.inf, D.dtype), jnp.full((npx,), -1, jnp.int32))
        nblocks = (count + CAND_BLOCK - 1) // CAND_BLOCK
        return jax.lax.fori_loop(0, nblocks, body, init)

    return jax.lax.map(one_tile, (tile_start, tile_count, dirs_tiles), batch_size=TILE_BATCH)


def _setup(geom: Geometry, camera: Camera):
    """Pixel rays and the per-triangle tile ranges: ``(d (Hp, Wp, 3) unit world directions,
    cam_c, tris, (c0, r0, nc, count) per triangle of ``tris`` (:func:`_padded_triangles`: the
    padding's count is 0), ntx, nty)``."""
    tris = _padded_triangles(geom)
    H, W = camera.height, camera.width
    Hp, Wp = -(-H // TILE) * TILE, -(-W // TILE) * TILE
    nty, ntx = Hp // TILE, Wp // TILE
    xy = camera.normalized_pixel_grid()
    xy = np.pad(xy, ((0, Hp - H), (0, Wp - W), (0, 0)), mode="edge")
    col_lo, col_hi, row_lo, row_hi = _tile_boxes(xy, TILE)
    R = camera.R
    d_cam = np.concatenate([xy, np.ones(xy.shape[:2] + (1,))], -1)
    d = d_cam @ R  # world directions (scale-free, so also internal)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cam_c = geom.to_internal(camera.center)
    f = lambda a: jnp.asarray(np.asarray(a, np.float32))
    # tile bounds padded with +inf to bucketed lengths: image sizes share the program
    b = lambda a: f(np.pad(a, (0, size_bucket(a.size) - a.size), constant_values=np.inf))
    ranges = _triangle_tile_ranges(tris, f(cam_c), f(R), b(col_lo), b(col_hi), b(row_lo), b(row_hi),
                                   jax.device_put(np.int32(ntx)), jax.device_put(np.int32(nty)))
    return d, cam_c, tris, ranges, ntx, nty


def tile_pair_count(geom: Geometry, camera: Camera) -> Int[Array, " T"]:
    """How many screen tiles each triangle is binned to ``(T,)`` (the rasteriser's work is the sum)."""
    return _setup(geom, camera)[3][3][:geom.num_triangles]


def rasterize(geom: Geometry, camera: Camera) -> GBuffer:
    """Rasterise ``geom`` seen by ``camera`` into a :class:`GBuffer` (once per camera).

    Exact ray casting of every pixel centre (distortion included: pixel rays come from
    iterative ``cv2.undistortPoints`` of the pixel grid), binned into 16x16 tiles.
    """
    H, W = camera.height, camera.width
    d, cam_c, tris, (c0, r0, nc, count), ntx, nty = _setup(geom, camera)
    Hp, Wp = nty * TILE, ntx * TILE
    R = camera.R
    f = lambda a: jnp.asarray(np.asarray(a, np.float32))
    total = int(jnp.sum(count))
    # the tile list bucketed too (image sizes share the binning and tile programs): the extra
    # tiles count no pair, so their loop runs no block, and their outputs are cut off
    ntiles = ntx * nty
    ntiles_p = size_bucket(ntiles)
    tri_sorted, tile_start, tile_count = _bin_pairs(c0, r0, nc, count, jax.device_put(np.int32(ntx)),
                                                    total=size_bucket(total), ntiles=ntiles_p)
    dirs_tiles = d.reshape(nty, TILE, ntx, TILE, 3).transpose(0, 2, 1, 3, 4).reshape(ntiles, TILE * TILE, 3)
    dirs_tiles = np.pad(dirs_tiles, ((0, ntiles_p - ntiles), (0, 0), (0, 0)))
    coeffs = _camera_coeffs(tris, f(cam_c))
    t, tri = (a[:ntiles] for a in _raster_tiles(coeffs, tri_sorted, tile_start, tile_count, f(dirs_tiles)))
    untile = lambda a: a.reshape(nty, ntx, TILE, TILE, *a.shape[2:]).swapaxes(1, 2).reshape(Hp, Wp, *a.shape[2:])[:H, :W]
    # the frame as arguments, not constants: one assembly program per triangle bucket and size
    frame = (jax.device_put(np.float32(geom.scale)), jax.device_put(np.asarray(geom.centre, np.float32)))
    return _assemble(tris, frame, f(cam_c), f(R), f(d[:H, :W]), untile(t), untile(tri))


@jit
def _assemble(geom: Geometry, frame, cam_c, R, D, t, tri):
    scale, centre = frame
    valid = tri >= 0
    ti = jnp.where(valid, tri, 0)
    pos_i = cam_c + jnp.where(valid, t, 0.0)[..., None] * D
    # barycentrics from the hit point relative to corner a (well conditioned, unlike ratios of
    # the triple products for small far-away triangles)
    a, b, c = geom.v0[ti], geom.v1[ti], geom.v2[ti]
    e0, e1, ep = b - a, c - a, pos_i - a
    dot = lambda u, v: jnp.sum(u * v, -1)
    d00, d01, d11, d20, d21 = dot(e0, e0), dot(e0, e1), dot(e1, e1), dot(ep, e0), dot(ep, e1)
    den = d00 * d11 - d01 * d01
    den = jnp.where(den > 0, den, 1.0)
    bb = (d11 * d20 - d01 * d21) / den
    bc = (d00 * d21 - d01 * d20) / den
    bary = jnp.where(valid[..., None], jnp.stack([1.0 - bb - bc, bb, bc], -1), 0.0)
    n = geom.normal[ti]
    n = jnp.where(jnp.sum(n * D, -1, keepdims=True) > 0, -n, n)
    n = jnp.where(valid[..., None], n, 0.0)
    depth = jnp.where(valid, t * jnp.sum(D * R[2], -1) * scale, jnp.inf)
    pos_w = jnp.where(valid[..., None], pos_i * scale + centre, 0.0)
    part = jnp.where(valid, geom.part[ti], -1)
    return GBuffer(tri_id=tri.astype(jnp.int32), bary=bary, depth=depth, position=pos_w,
                   position_internal=jnp.where(valid[..., None], pos_i, 0.0), normal=n, part=part)
