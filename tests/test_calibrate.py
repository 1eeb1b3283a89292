"""Light estimation: model gradients, recovery of a known lighting, robustness, identifiability."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from relightjax.bake import BakeOptions, bake
from relightjax.calibrate import (NotIdentifiable, card_model, card_pixels, crude_estimate, fit_lighting,
                                  soft_occlusion)
from relightjax.geometry import prepare_geometry
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.reference import shapes
from scenes import concat, look_at_camera, quad

SUN = np.array([-0.55, -0.35, 0.76]) / np.linalg.norm([-0.55, -0.35, 0.76])
TRUE = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(SUN, [3.0, 2.9, 2.7])])
RHO = 0.8
SS = 3  # supersampling of the synthetic photo: pixels integrate the shadow edge, like a camera's


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def card_scene(occluder=False):
    card = shapes.calibration_card_gnomon(0.0, 0.0, size=0.3)
    parts = [quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]),
             (np.asarray(card.vertices), np.asarray(card.faces))]
    if occluder:  # a roof between the card and the sun: the card is entirely in shade
        c = 0.6 * SUN / SUN[2]
        parts.append(quad([[c[0] - 0.5, c[1] - 0.5, 0.6], [c[0] + 0.5, c[1] - 0.5, 0.6],
                           [c[0] + 0.5, c[1] + 0.5, 0.6], [c[0] - 0.5, c[1] + 0.5, 0.6]]))
    V, F, P = concat(*parts)
    return prepare_geometry(V, F, P)


W, H = 192, 144


def camera(ss=1):
    return look_at_camera([0.1, -1.2, 0.9], [0.0, 0.02, 0.06], W * ss, H * ss, 220.0 * ss,
                          cx=(W * ss - 1) / 2 + 0.3 * ss, cy=(H * ss - 1) / 2 - 0.2 * ss)


def synthetic(geom, lighting=TRUE):
    """The card photographed under ``lighting`` by our own model, box-filtered from SS x SS
    samples per pixel (hard sun), and the data the fit sees at the photo's resolution."""
    gb_hi = rasterize(geom, camera(SS))
    I = np.asarray(bake(gb_hi, geom, lighting, BakeOptions(sun_samples=1)).irradiance)
    photo = (RHO / np.pi * I).reshape(H, SS, W, SS, 3).mean((1, 3))
    gb = rasterize(geom, camera())
    data = card_pixels(photo, gb, [1], albedo=[RHO] * 3, camera=camera(), geom=geom)
    # keep only pixels fully on the card (their SS x SS samples all on it)
    on = (np.asarray(gb_hi.part) == 1).reshape(H, SS, W, SS).all((1, 3))
    keep = on[np.asarray(data.pixels)[:, 0], np.asarray(data.pixels)[:, 1]]
    return photo, gb, data.__class__(L=data.L, surf=data.surf, weight=data.weight * jnp.asarray(keep, jnp.float32),
                                     albedo=data.albedo, pixels=data.pixels, footprint=data.footprint)


@pytest.fixture(scope="module")
def scene():
    geom = card_scene()
    return (geom, *synthetic(geom))


def test_model_gradients_match_finite_differences_near_shadow_edges(scene):
    geom, _, gb, data = scene
    width = 3 * data.footprint
    amb, E = jnp.asarray(TRUE.ambient), jnp.asarray(TRUE.sun_irradiance[0])

    def f(s):
        s = s / jnp.linalg.norm(s)
        return card_model(s, amb, E, 1.0, data, geom, width)

    s0 = jnp.asarray(SUN, jnp.float32)
    # the fin's shadow edge falls on the card: some pixels are in the soft edge band
    occl = np.asarray(soft_occlusion(data.surf.position, s0, geom, width, data.surf.tri))
    assert np.sum((occl > 0.1) & (occl < 0.9)) >= 5
    with jax.debug_nans(True):
        J = np.asarray(jax.jacfwd(f)(s0))  # (3, M, 3)
    assert np.all(np.isfinite(J))
    t = np.array([0.3, -0.8, 0.1], np.float32)
    h = 2e-3
    fd = (np.asarray(f(s0 + h * t)) - np.asarray(f(s0 - h * t))) / (2 * h)
    jt = J @ t
    # float32 central differences of a smooth function: error ~ eps * |f| / h + h^2 |f'''|
    big = np.abs(fd) > 0.05 * np.abs(fd).max()
    assert big.sum() > 20  # there are pixels with a large gradient: the shadow edge moves
    np.testing.assert_allclose(jt[big], fd[big], rtol=0.05, atol=0.02 * np.abs(fd).max())
    # gradients w.r.t. the RGB intensities are the model's unit terms (linear)
    g_amb = jax.grad(lambda a: jnp.sum(card_model(s0, a, E, 1.0, data, geom, width)))(amb)
    np.testing.assert_allclose(np.asarray(g_amb), RHO / np.pi * data.size, rtol=1e-5)


def test_fit_recovers_known_lighting(scene):
    geom, _, gb, data = scene
    crude = crude_estimate(data, geom)
    fit = fit_lighting(data, geom, init=crude.lighting)
    err = angle_deg(fit.sun_direction, SUN)
    # one card pixel (~7 mm) spans ~1.9 degrees of sun motion at the fin's height (0.21 m): the
    # box-filtered shadow-edge pixels must give the direction to a quarter of a pixel
    assert err < 0.5, err
    np.testing.assert_allclose(np.asarray(fit.lighting.ambient), np.asarray(TRUE.ambient), rtol=0.03)
    np.testing.assert_allclose(np.asarray(fit.lighting.sun_irradiance[0]), np.asarray(TRUE.sun_irradiance[0]), rtol=0.03)
    assert fit.result == "successful" and 0 < fit.sun_std_deg < 1.0
    assert angle_deg(crude.sun_direction, SUN) < 3.0  # the crude grid is coarser but close


def test_fit_converges_from_a_far_off_start_and_ignores_outliers(scene):
    geom, _, gb, data = scene
    wrong = Lighting.create(ambient=[0.1, 0.1, 0.1], suns=[([0.7, 0.5, 0.5], [10.0, 10.0, 10.0])])
    L = np.asarray(data.L).copy()
    rng = np.random.default_rng(0)
    bad = rng.choice(L.shape[1], L.shape[1] // 20, replace=False)  # 5% outliers (speculars, dirt)
    L[:, bad] = rng.uniform(0.0, 1.0, (3, len(bad)))
    noisy = data.__class__(L=jnp.asarray(L), surf=data.surf, weight=data.weight, albedo=data.albedo,
                           pixels=data.pixels, footprint=data.footprint)
    fit = fit_lighting(noisy, geom, init=wrong)
    assert angle_deg(fit.sun_direction, SUN) < 1.0
    np.testing.assert_allclose(np.asarray(fit.lighting.ambient), np.asarray(TRUE.ambient), rtol=0.08)
    assert fit.inlier_fraction < 0.99  # the outliers were down-weighted


def test_card_in_full_shade_is_reported_not_fitted():
    geom = card_scene(occluder=True)
    _, gb, data = synthetic(geom)
    with pytest.raises(NotIdentifiable):
        fit_lighting(data, geom)
