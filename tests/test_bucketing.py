"""Sample counts are padded to a few bucket sizes so that the many small counts of one run share
compiled programs (:func:`relightjax.irradiance.bucket_size`): the padded samples must change no
output. Each term here is per sample, so the values at the real samples are compared bit for bit
with the same functions run at the exact count."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scenes import box_on_plane

from relightjax import xla
from relightjax.bake import BakeOptions, bake_surface
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import (
    BUCKET_MAX,
    BUCKET_MIN,
    Surface,
    bucket_size,
    point_term,
    sky_visibility,
    soft_sun_term,
    sphere_directions,
    sun_cone_samples,
)
from relightjax.lights import Lighting
from relightjax.shadow import offset_points_soa


def test_bucket_sizes():
    assert [bucket_size(n) for n in (0, 1, 1024, 1025, 4800, 8516, BUCKET_MAX)] == [0, BUCKET_MIN, BUCKET_MIN, BUCKET_MIN, 8192,
                                                                                   16384, BUCKET_MAX]
    assert bucket_size(BUCKET_MAX + 1) == BUCKET_MAX + 1  # whole images are left as they are
    assert all(bucket_size(n) >= n for n in range(1, 5000, 7))


def _samples(n, seed=0):
    """``n`` points on the ground and the box's top and sides of :func:`box_on_plane`, some in
    the box's shadow, with their own triangles and a few invalid ones."""
    V, F, _ = box_on_plane()
    geom = prepare_geometry(V, F)
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-3.0, 3.0, (n, 2))
    P = np.concatenate([xy, np.zeros((n, 1))], 1)
    tri = np.where(xy[:, 1] <= xy[:, 0], 0, 1).astype(np.int32)  # the ground quad's diagonal split
    inside = np.all(np.abs(xy) < 0.5, 1)
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    valid = ~inside & (rng.random(n) > 0.05)
    return geom, geom.to_internal(P), nrm, tri, valid


@pytest.mark.parametrize("n", [1840])
def test_padded_bake_equals_the_exact_count(n):
    geom, P, nrm, tri, valid = _samples(n)
    surf = Surface.from_points(P, nrm, tri, valid, geom=geom)
    # the offset off the surface, at the exact count
    exact = offset_points_soa(jnp.asarray(P, jnp.float32).T, jnp.asarray(nrm, jnp.float32).T,
                              jnp.asarray(tri), geom)
    np.testing.assert_array_equal(np.asarray(surf.position), np.asarray(exact))
    assert surf.size == n and bucket_size(n) > n
    sun = np.array([0.3, -0.4, 0.866])
    lighting = Lighting.create(ambient=(0.1, 0.2, 0.3), suns=[(sun / np.linalg.norm(sun), (1.0, 0.9, 0.8), 2.0)],
                               points=[((0.8, 0.7, 1.5), (3.0, 3.0, 3.0))])
    opts = BakeOptions(sun_samples=8, sky_samples=8, seed=3)
    I, sky, suns, points = bake_surface(surf, geom, lighting, opts)
    assert I.shape == (n, 3) and sky.shape == (n,) and suns.shape == (1, n) and points.shape == (1, n)
    # the same terms at the exact count (jitted as the bake's are)
    dirs = jnp.asarray(sun_cone_samples(lighting.sun_direction[0], 2.0, 8, opts.seed + 1000))
    np.testing.assert_array_equal(np.asarray(suns[0]), np.asarray(xla.jit(soft_sun_term)(surf, dirs, geom)))
    sdirs = jnp.asarray(sphere_directions(8, opts.seed))
    np.testing.assert_array_equal(np.asarray(sky), np.asarray(xla.jit(sky_visibility)(surf, sdirs, geom)))
    from relightjax.bake import point_light_internal

    pos = point_light_internal(geom, lighting, 0)
    np.testing.assert_array_equal(np.asarray(points[0]), np.asarray(xla.jit(point_term)(surf, pos, geom)))
    # the box shades part of the ground, and the invalid samples are zero
    s = np.asarray(suns[0])
    assert 0 < np.sum(s[valid] == 0) < 0.5 * n and np.all(s[~valid] == 0) and np.all(np.asarray(I)[~valid] == 0)
    # a given sky is cut to the samples as well
    I2, sky2, _, _ = bake_surface(surf, geom, lighting, opts, sky=np.asarray(sky))
    np.testing.assert_array_equal(np.asarray(sky2), np.asarray(sky))
    np.testing.assert_array_equal(np.asarray(I2), np.asarray(I))
