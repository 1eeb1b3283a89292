"""Point lights with a radius (issue 12): spherical area lamps, soft shadows in the bake and the
frame with one shadow model (relightjax.lamp)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla
from relightjax.bake import BakeOptions, bake, point_light_internal, surface_from_gbuffer
from relightjax.errors import SceneError
from relightjax.footprint import FrameFootprint, PixelRays
from relightjax.footprint import point_term_footprint as _point_term_footprint
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import point_term
from relightjax.lamp import lamp_samples
from relightjax.lamp import lamp_term as _lamp_term
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from relightjax.scene import load_lighting, parse_lighting, save_lighting
from scenes import concat, look_at_camera, quad

# jitted as the bake and the Relighter run them (called eagerly, their scans and conds compiled
# as separate programs and the rest ran op by op: ~700 small programs in this file); geometry
# and rays as arguments (a closure's constants took XLA 5.0 s to compile, these 2.2 s)
point_term_footprint = xla.jit(_point_term_footprint, static_argnums=(3, 5))
lamp_term = xla.jit(_lamp_term)

LAMP = np.array([-3.0, 0.0, 3.0])
RADIUS = 0.3
EDGE_X, ROOF_Z = -1.0, 1.0


def roof_scene():
    """Ground z = 0 and, out of view, a roof at z = 1 over x < -1; the lamp at (-3, 0, 3) puts the
    hard shadow edge on the ground at x = 0, across the middle of the 48 x 32 image (0.031 m a
    pixel); a 0.3 m lamp makes a penumbra ~0.3 m (~10 px) wide."""
    ground = quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]])
    roof = quad([[-6, -6, ROOF_Z], [EDGE_X, -6, ROOF_Z], [EDGE_X, 6, ROOF_Z], [-6, 6, ROOF_Z]])
    geom = prepare_geometry(*concat(ground, roof))
    cam = look_at_camera([0.05, 0.0, 5.0], [0.05, 0.0, 0.0], 48, 32, 160.0, up=(0, 1, 0))
    return geom, cam


def tessellated_roof_scene(n=12):
    """:func:`roof_scene` with the ground as an ``n x n`` grid of quads (2 n^2 + 2 triangles, so
    surfaces get a shadow index)."""
    xs = np.linspace(-6, 6, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    F = np.concatenate([np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)])
    roof = quad([[-6, -6, ROOF_Z], [EDGE_X, -6, ROOF_Z], [EDGE_X, 6, ROOF_Z], [-6, 6, ROOF_Z]])
    geom = prepare_geometry(*concat((V, F), roof))
    return geom, roof_scene()[1]


def cap_lit_fraction(xy, n=96):
    """The exact cosine-weighted lit fraction of the lamp's disc at ground points ``xy (..., 2)``:
    a midpoint rule on an ``n x n`` grid of the cap (uniform in solid angle), each direction
    weighted by its cosine to the ground's normal, lit where it passes the roof's height at
    x > -1. The rule's own error is ~1/n of the penumbra's transition per sample, < 0.003."""
    p = np.concatenate([xy, np.zeros(xy.shape[:-1] + (1,))], -1)
    c = LAMP - p
    d = np.linalg.norm(c, axis=-1, keepdims=True)
    c = c / d
    cos_a = np.sqrt(1 - (RADIUS / d) ** 2)
    u = (np.arange(n) + 0.5) / n
    U, Vv = np.meshgrid(u, u, indexing="ij")
    cos_t = 1 - U.ravel() * (1 - cos_a)  # (..., n^2)
    sin_t = np.sqrt(1 - cos_t ** 2)
    phi = 2 * math.pi * Vv.ravel()
    e1 = np.cross(c, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(c, e1)
    w = (cos_t[..., None] * c[..., None, :] + sin_t[..., None] * (np.cos(phi)[..., None] * e1[..., None, :]
                                                                   + np.sin(phi)[..., None] * e2[..., None, :]))
    reach = p[..., None, 0] + ROOF_Z * w[..., 0] / w[..., 2]
    cos = w[..., 2]
    return (cos * (reach > EDGE_X)).sum(-1) / cos.sum(-1)


def lamp_lighting(radius=RADIUS, ambient=0.05):
    return Lighting.create(ambient=[ambient] * 3, points=[(LAMP, [20.0] * 3, radius)])


@pytest.fixture(scope="module")
def scene():
    geom, cam = roof_scene()
    gb = rasterize(geom, cam)
    return geom, cam, gb, surface_from_gbuffer(gb, geom)


def test_sphere_lamp_is_a_point_source_when_unoccluded_and_its_samples_converge_to_it():
    # Nusselt: the cap of half-angle alpha (sin alpha = R / d) tilted by theta projects onto the
    # receiver's plane as pi sin^2(alpha) cos(theta) while the sphere is above the horizon, so a
    # sphere of intensity I (radiance I / (pi R^2)) gives I cos(theta) / d^2, as a point source
    # at its centre. Checked by quadrature of L cos over the cap (1e-4: the midpoint rule), and
    # the lamp's ball points (density ~ 1/sqrt(R^2 - r^2)) average to the same value from any
    # receiver - near (d = 1.6 R) or far - to within the stratified mean's error (< 1% at 4096).
    R, I = 0.5, 1.0
    pts = lamp_samples(4096, seed=3).astype(np.float64) * R
    for d, theta in ((0.8, 0.2), (3.0, 0.7), (10.0, 1.2)):
        alpha = math.asin(R / d)
        if math.cos(theta) < R / d:
            continue
        n = np.array([math.sin(theta), 0.0, math.cos(theta)])  # receiver normal; lamp along +z
        k = 400
        u, v = np.meshgrid((np.arange(k) + 0.5) / k, (np.arange(k) + 0.5) / k, indexing="ij")
        ct = 1 - u * (1 - math.cos(alpha))
        st = np.sqrt(1 - ct ** 2)
        w = np.stack([st * np.cos(2 * math.pi * v), st * np.sin(2 * math.pi * v), ct], -1)
        omega = 2 * math.pi * (1 - math.cos(alpha))
        E_quad = I / (math.pi * R ** 2) * omega * np.mean(np.maximum(0, w @ n))
        assert abs(E_quad - I * math.cos(theta) / d ** 2) < 1e-4 * I / d ** 2
        q = np.array([0.0, 0.0, -d])  # receiver; lamp centre at the origin
        l = pts - q
        r2 = np.sum(l * l, -1)
        H = np.maximum(0, l @ n) / r2 ** 1.5
        assert abs(H.mean() - math.cos(theta) / d ** 2) < 0.01 * math.cos(theta) / d ** 2


def test_bake_penumbra_follows_the_cosine_weighted_lit_fraction(scene):
    # the bake's lamp term over the hard point term (unshadowed) is the lit fraction of the disc;
    # at the pixel centres (no bake footprint) it follows the exact fraction across the whole
    # penumbra. 256 stratified points: a stratum is ~1/256 of the disc, the transition across the
    # roof's edge crosses ~16 strata, so the error is ~1/16 of a stratum row's share at worst
    # and averages out along the edge (measured: max 0.018, mean 0.007 over 384 penumbra pixels).
    geom, _, gb, surf = scene
    lt = lamp_lighting()
    b = bake(gb, geom, lt, BakeOptions(sun_samples=256, footprint=1), surf=surf)
    pos = point_light_internal(geom, lt, 0)
    hard = np.asarray(point_term(surf, pos, geom, shadows=False)).reshape(gb.shape)
    got = np.asarray(b.point_terms[0]) / hard
    ref = cap_lit_fraction(np.asarray(gb.position)[..., :2])
    pen = (ref > 0.02) & (ref < 0.98)
    assert pen[16].sum() >= 6  # a penumbra several pixels wide
    err = np.abs(got - ref)
    assert err[pen].max() < 0.04, err[pen].max()
    assert err[pen].mean() < 0.01, err[pen].mean()
    # unoccluded pixels: the hard point light (Nusselt), to float32 rounding (the compiled lamp
    # and point-light programs round the same expression a few ulp apart)
    lit = ref == 1.0
    assert lit.sum() > 100
    np.testing.assert_allclose(np.asarray(b.point_terms[0])[lit], hard[lit], rtol=1e-6, atol=0)
    # and the hard light's own step is far from it
    hard_sh = np.asarray(point_term(surf, pos, geom)).reshape(gb.shape) / hard
    assert np.abs(hard_sh - ref)[pen].max() > 0.3


def box_filter_ref(gb, cam, n=6):
    """Each pixel's mean of :func:`cap_lit_fraction` over an ``n x n`` grid of its footprint."""
    H, W = gb.shape
    Kinv = np.linalg.inv(cam.K)
    s = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    uu = u[..., None, None] + s[None, None, None, :] + 0 * s[:, None]
    vv = v[..., None, None] + s[None, None, :, None] + 0 * s[None, :]
    d = np.stack([uu, vv, np.ones_like(uu)], -1) @ Kinv.T @ cam.R
    t = -cam.center[2] / d[..., 2]
    xy = cam.center[:2] + t[..., None] * d[..., :2]
    # a row at a time: the whole image's (H, W, n, n, 32^2, 3) float64 directions are 1.4 GB, and
    # their temporaries took a test worker from 2.5 to 6.0 GiB
    return np.stack([cap_lit_fraction(row, n=32).mean((-1, -2)) for row in xy])


def test_frame_penumbra_follows_the_box_filtered_lit_fraction(scene):
    # a frame with the lamp moved in (no original point light): 64 sub-samples pair 8 x 8
    # sub-pixels with 64 of the lamp's points; the mask is widened 8 px, over the penumbra's
    # half-width (~5 px), and each refined pixel follows the box-filtered lit fraction to
    # within the 64 samples' quantisation (a step of 1/64 of the disc per sample, ~0.016; the
    # cosine weights and the box filter add a few steps: tolerance 0.06, as the soft sun's;
    # measured: max 0.040, mean 0.017 over 384 penumbra pixels).
    geom, cam, gb, surf = scene
    rays = PixelRays.of_camera(cam, geom)
    fp = FrameFootprint(samples=64, budget=1, penumbra_px=8)
    pos = point_light_internal(geom, lamp_lighting(), 0)
    f = point_term_footprint
    term, refined, overflow = f(surf, pos, geom, gb.shape, rays, fp, jnp.float32(RADIUS / geom.scale))
    hard = np.asarray(point_term(surf, pos, geom, shadows=False)).reshape(gb.shape)
    got = np.asarray(term).reshape(gb.shape) / hard
    ref = box_filter_ref(gb, cam)
    pen = (ref > 0.02) & (ref < 0.98)
    assert int(overflow) == 0 and int(refined) > 0
    err = np.abs(got - ref)
    assert err[pen].max() < 0.06, err[pen].max()
    # radius 0 through the same function is the hard light's footprint, bit for bit
    t0, n0, _ = f(surf, pos, geom, gb.shape, rays, fp, jnp.float32(0.0))
    t1, n1, _ = f(surf, pos, geom, gb.shape, rays, fp)
    np.testing.assert_array_equal(np.asarray(t0), np.asarray(t1))
    assert int(n0) == int(n1) > 0


def test_radius_to_zero_is_the_hard_point_light(scene):
    geom, _, gb, surf = scene
    opts = BakeOptions(sun_samples=16, footprint=1)
    hard = bake(gb, geom, Lighting.create(ambient=[0.05] * 3, points=[(LAMP, [20.0] * 3)]), opts, surf=surf)
    zero = bake(gb, geom, lamp_lighting(radius=0.0), opts, surf=surf)
    tiny = bake(gb, geom, lamp_lighting(radius=1e-7), opts, surf=surf)
    np.testing.assert_array_equal(np.asarray(zero.irradiance), np.asarray(hard.irradiance))
    # a 0.1 micron lamp: every pixel's lit fraction is that of the centre (no pixel within
    # 1e-7 m x (1/3 .. 2) of the edge in this image), so equal to the point term's rounding
    np.testing.assert_allclose(np.asarray(tiny.point_terms), np.asarray(hard.point_terms), rtol=1e-5, atol=0)


def test_original_lamp_relights_to_the_photo_and_a_new_radius_is_not_the_cached_term(scene):
    geom, cam, gb, surf = scene
    lo = lamp_lighting()
    b = bake(gb, geom, lo, BakeOptions(sun_samples=16, footprint=2), surf=surf, camera=cam)
    photo = np.where(np.asarray(gb.valid)[..., None], 0.4 * np.asarray(b.irradiance), 0.0).astype(np.float32)
    r = Relighter.build(photo, gb, geom, b, surf=surf, camera=cam, footprint=FrameFootprint(penumbra_px=4))
    out, aux = r(lo, return_aux=True)
    np.testing.assert_array_equal(np.asarray(out), photo)
    assert int(aux["footprint_pixels"]) == 0
    # the same lamp with another radius is a new light (its shadow changes), finite everywhere
    out2, aux2 = r(lamp_lighting(radius=0.05), return_aux=True)
    assert int(aux2["footprint_pixels"]) > 0
    assert np.all(np.isfinite(np.asarray(out2)))
    assert np.abs(np.asarray(out2) - photo).max() > 0.01


@pytest.mark.parametrize("pos,radius", [((0.3, 0.0, 0.02), 0.5), ((0.3, 0.0, 1e-6), 0.01), ((-3, 0, 3), 40.0)],
                         ids=["lamp_through_the_ground", "grazing", "huge"])
def test_grazing_and_degenerate_lamps_are_finite(scene, pos, radius):
    geom, cam, gb, surf = scene
    lt = Lighting.create(points=[(pos, [1.0] * 3, radius)])
    b = bake(gb, geom, lt, BakeOptions(sun_samples=16, footprint=1), surf=surf)
    assert np.all(np.isfinite(np.asarray(b.irradiance))) and np.all(np.asarray(b.irradiance) >= 0)
    rays = PixelRays.of_camera(cam, geom)
    fp = FrameFootprint(samples=4, budget=1, penumbra_px=2)
    term, _, _ = point_term_footprint(surf.padded(0), point_light_internal(geom, lt, 0), geom, gb.shape, rays, fp,
                                      jnp.float32(radius / geom.scale))
    assert np.all(np.isfinite(np.asarray(term))) and np.all(np.asarray(term) >= 0)


def test_radius_key_reads_writes_and_is_validated(tmp_path):
    d = {"ambient": [0.1, 0.1, 0.1], "lights": [{"type": "point", "position": [1, 2, 3], "intensity": [4, 4, 4],
                                                   "radius": 0.25},
                                                  {"type": "point", "position": [0, 0, 3], "intensity": [1, 1, 1]}]}
    lt = parse_lighting(d, "L.yaml", "")
    np.testing.assert_array_equal(np.asarray(lt.point_radius), [0.25, 0.0])
    p = tmp_path / "L.yaml"
    save_lighting(lt, p)
    back = load_lighting(p)
    np.testing.assert_array_equal(np.asarray(back.point_radius), [0.25, 0.0])
    assert "radius" not in back.to_dict()["lights"][1]
    # no radius anywhere: the lighting is what it was (no radius array)
    assert parse_lighting({"lights": [d["lights"][1]]}, "L.yaml", "").point_radius is None
    for bad in (-0.1, "big", True, 1e39):
        d["lights"][0]["radius"] = bad
        with pytest.raises(SceneError, match=r"L\.yaml.*lights\[0\]\.radius.*lamp radius"):
            parse_lighting(d, "L.yaml", "")


def test_index_and_brute_force_agree_for_a_lamp():
    # the lamp's points are ordinary point lights: the shadow index gives the brute-force
    # result bit for bit, in the bake's lamp term and in the frame's refined pixels
    geom, cam = tessellated_roof_scene()
    assert geom.num_triangles >= 256
    gb = rasterize(geom, cam)
    lt = lamp_lighting()
    pos = point_light_internal(geom, lt, 0)
    rad = jnp.float32(RADIUS / geom.scale)
    pts = jnp.asarray(lamp_samples(16, 5))
    rays = PixelRays.of_camera(cam, geom)
    fp = FrameFootprint(samples=4, budget=2, penumbra_px=3)
    out = []
    for index in (True, False):
        surf = surface_from_gbuffer(gb, geom, index=index)
        assert (surf.index is not None) == index
        t, n, _ = point_term_footprint(surf, pos, geom, gb.shape, rays, fp, rad)
        out.append((np.asarray(lamp_term(surf, pos, rad, pts, geom)), np.asarray(t), int(n),
                    np.asarray(point_term(surf, pos, geom))))
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert out[0][2] == out[1][2] > 0
    pen = np.abs(out[0][0] - out[0][3]) > 0.05 * out[0][3].max()  # the penumbra: soft differs from hard
    assert pen.sum() >= 20
