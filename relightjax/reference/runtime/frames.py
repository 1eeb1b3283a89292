"""The run-time-against-error experiment's frames: the scene at 1/k resolution, a soft sun drawn in
the frame, a lower-resolution ratio upsampled in the frame, and their timing."""

from __future__ import annotations

import math

import jax
import numpy as np

from ...scene import resized_scene
from ...timing import timed_calls
from ...xla import jit


def scaled_scene(scene, k: int):
    """``scene`` at 1/k resolution: K scaled so coarse pixel ``j`` covers fine pixels ``k j ..
    k j + k - 1`` exactly (``c' = (c - (k - 1)/2) / k``), the photo box-averaged
    (:func:`relightjax.scene.resized_scene`: area averaging, at 1/k the :func:`~relightjax.reference.common.box_down` mean)."""
    if k == 1:
        return scene
    cam = scene.camera
    if cam.width % k or cam.height % k:
        raise ValueError(f"resolution scale 1/{k} does not divide {cam.width}x{cam.height}")
    return resized_scene(scene, cam.width // k, cam.height // k)  # c' = (c + 0.5) / k - 0.5 = (c - (k - 1)/2) / k


def time_frames(fn, n: int, budget_s: float = math.inf):
    """One call (compile; its result is returned), then ``n`` timed calls, or fewer (at least 2)
    once the timed calls have taken ``budget_s`` (:func:`relightjax.timing.timed_calls`)."""
    out, stats = timed_calls(fn, n, budget_s=budget_s)
    return np.asarray(out), stats


def _soft_sun_scan(surf, dirs, geom):
    """Mean of :func:`~relightjax.irradiance.sun_term` over ``dirs (K, 3)``, accumulated by
    ``lax.scan``. The same value as the bake's ``soft_sun_term`` (``lax.map``, then a mean), about
    twice as fast per sample here: ``lax.map`` stacks the K maps before averaging."""
    import jax.numpy as jnp

    from ...irradiance import sun_term

    acc, _ = jax.lax.scan(lambda a, w: (a + sun_term(surf, w, geom), None), jnp.zeros(surf.size, jnp.float32), dirs)
    return acc / dirs.shape[0]


@jit(static_argnames=("reuse",))
def _soft_frame_core(r, lighting, dirs, reuse):
    import jax.numpy as jnp

    from ...bake import point_light_internal
    from ...irradiance import combine, point_term

    H, W = r.shape
    s = r.samples  # padded to a multiple of relight.PAD, like every per-pixel array of r
    st = [r.sun_terms_o[k] if k >= 0 else _soft_sun_scan(s, dirs[i], r.geom) for i, k in enumerate(reuse)]
    pt = [point_term(s, point_light_internal(r.geom, lighting, j), r.geom)
          for j in range(lighting.num_points)]
    N = s.size
    st = jnp.stack(st) if st else jnp.zeros((0, N), jnp.float32)
    pt = jnp.stack(pt) if pt else jnp.zeros((0, N), jnp.float32)
    Ir = combine(lighting.ambient, r.sky, lighting.sun_irradiance, st, lighting.point_intensity, pt)
    relit = jnp.where(s.valid[None, :], r.albedo * Ir, r.photo)
    return jnp.moveaxis(relit[:, :H * W].reshape(3, H, W), 0, -1)


def up_axis(x, k: int, axis: int):
    """Bilinear upsampling by the integer ``k`` along ``axis`` with half-pixel centres and
    clamped edges (``cv2.INTER_LINEAR``'s result), from static slices that XLA fuses: fine sample
    ``m`` of coarse pixel ``j`` sits at ``j + (m + 1/2)/k - 1/2``. About twice as fast as
    ``jax.image.resize`` here."""
    import jax.numpy as jnp

    n = x.shape[axis]
    sl = lambda a, i, j: jax.lax.slice_in_dim(a, i, j, axis=axis)
    xp = jnp.concatenate([sl(x, 0, 1), x, sl(x, n - 1, n)], axis)
    outs = []
    for m in range(k):
        pos = (m + 0.5) / k - 0.5
        lo = math.floor(pos)
        w = pos - lo
        outs.append(sl(xp, 1 + lo, 1 + lo + n) * (1 - w) + sl(xp, 2 + lo, 2 + lo + n) * w)
    shape = list(x.shape)
    shape[axis] = n * k
    return jnp.stack(outs, axis + 1).reshape(shape)


@jit
def _ratio_up_core(r, lighting, photo):
    _, aux = r(lighting, return_aux=True)
    ratio = aux["ratio"]
    ky, kx = photo.shape[0] // ratio.shape[0], photo.shape[1] // ratio.shape[1]
    return photo * up_axis(up_axis(ratio, ky, 0), kx, 1)


def ratio_upsampled_frame(r, lighting, photo_full):
    """The ratio ``(I_r + d) / (I_o + d)`` of a Relighter built at a lower resolution, upsampled
    bilinearly (half-pixel centres: the same pixel grid as :func:`scaled_scene`) and applied to
    the full-resolution photo: the paper's per-vertex idea (a coarse ratio, interpolated) in
    image space. The ratio is 1 on background pixels, so the background keeps the photo."""
    return _ratio_up_core(r, lighting, photo_full)


def upsample(img, shape) -> np.ndarray:
    """Bilinear resize of ``img`` to ``shape (H, W)`` with half-pixel centres (for the error
    of a lower-resolution image against the full-resolution ground truth)."""
    import cv2

    img = np.asarray(img, np.float32)
    if img.shape[:2] == tuple(shape):
        return img
    return cv2.resize(img, (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_LINEAR)


def soft_frame(r, lighting, samples: int, seed: int = 0):
    """A frame like ``r(lighting)`` with every new sun drawn soft: ``samples`` stratified
    directions over its disc (:func:`~relightjax.irradiance.sun_cone_samples`, drawn per frame on
    the host, included in the frame's time); a sun equal to a baked one reuses its baked term."""
    from ...irradiance import sun_cone_samples

    do, ao = np.asarray(r.sun_direction_o), np.asarray(r.sun_diameter_o)
    ld, la = np.asarray(lighting.sun_direction), np.asarray(lighting.sun_angular_diameter_deg)
    dirs, reuse = [], []
    for i in range(ld.shape[0]):
        same = np.flatnonzero(np.all(do == ld[i], -1) & (ao == la[i])) if len(do) else []
        reuse.append(int(same[0]) if len(same) else -1)
        dirs.append(np.zeros((samples, 3), np.float32) if len(same)
                    else sun_cone_samples(ld[i], float(la[i]), samples, seed + 1000 + i))
    dirs = np.stack(dirs) if dirs else np.zeros((0, samples, 3), np.float32)
    return _soft_frame_core(r, lighting, dirs, tuple(reuse))
