"""Light estimation: model gradients, recovery of a known lighting, robustness, identifiability."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from relightjax import xla
from relightjax.bake import BakeOptions, bake
from relightjax.calibrate import NotIdentifiable, card_pixels, crude_estimate, fit_lighting
from relightjax.calibrate import card_model as _card_model
from relightjax.calibrate import hidden_sun as _hidden_sun
from relightjax.calibrate import soft_occlusion as _soft_occlusion
from relightjax.geometry import prepare_geometry
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.reference import shapes
from scenes import concat, look_at_camera, quad

# The model's pieces through one compiled program each (per shape, compiled as the library
# compiles its own: relightjax.xla): called eagerly, they and
# the jacfwd / grad over them ran op by op, about 1,700 small programs compiled in this file.
# jacfwd and grad of these trace the same functions, so what is checked is unchanged.
card_model = xla.jit(_card_model)
hidden_sun = xla.jit(_hidden_sun)
soft_occlusion = xla.jit(_soft_occlusion)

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


# --- indirect light: bounce from the ground and from the card's own faces ----------------------

RHO_GROUND = 0.4


def bounce_scene():
    """The card on the ground, photographed with the light bounced between them: the direct part
    rendered like :func:`synthetic` (ground albedo 0.4), the card's sky and indirect part
    iterated to a fixed point of the photo it is gathered from (the card's faces light each other:
    the error shrinks ~3x per gather, so seven gathers, the last two of ~360 rays per pixel, other
    seeds than the fit's): the photo a camera would take of this Lambertian scene, up to the
    hidden-point approximations (one order of bounce for points the camera cannot see)."""

    geom = card_scene()
    gb_hi = rasterize(geom, camera(SS))
    sun_only = Lighting.create(ambient=[0.0, 0.0, 0.0], suns=[(SUN, TRUE.sun_irradiance[0])])
    I_sun = np.asarray(bake(gb_hi, geom, sun_only, BakeOptions(sun_samples=1)).irradiance)
    alb = np.where((np.asarray(gb_hi.part) == 1)[..., None], RHO, RHO_GROUND)
    box = lambda x: x.reshape(H, SS, W, SS, 3).mean((1, 3))
    # the ground's own sky term unoccluded (whatever the ground shows, the gather reads it)
    photo = box(alb / np.pi * (I_sun + np.asarray(TRUE.ambient)))
    card_sun = box(RHO / np.pi * I_sun)
    gb = rasterize(geom, camera())
    for it in range(7):
        data = card_pixels(photo, gb, [1], albedo=[RHO] * 3, camera=camera(), geom=geom,
                           rays=64 if it < 5 else 1024, seed=11 + it)
        ind = data.indirect
        s = jnp.asarray(SUN, jnp.float32)
        irr = (jnp.asarray(TRUE.ambient)[:, None] * ind.sky + ind.bounce
               + jnp.asarray(TRUE.sun_irradiance[0])[:, None] * hidden_sun(ind, s, geom))
        r, c = np.asarray(data.pixels).T
        photo = photo.copy()
        photo[r, c] = card_sun[r, c] + RHO / np.pi * np.asarray(irr).T
    data = card_pixels(photo, gb, [1], albedo=[RHO] * 3, camera=camera(), geom=geom)
    # keep the pixels whose samples all lie on one face of the card (no crease or outline mixing)
    on = (np.asarray(gb_hi.part) == 1).reshape(H, SS, W, SS).all((1, 3))
    nh = np.asarray(gb_hi.normal).reshape(H, SS, W, SS, 3)
    on &= (np.abs(nh - nh[:, SS // 2:SS // 2 + 1, :, SS // 2:SS // 2 + 1]).max(-1) < 1e-3).all((1, 3))
    keep = on[np.asarray(data.pixels)[:, 0], np.asarray(data.pixels)[:, 1]]
    return geom, photo, gb, eqx_replace(data, weight=data.weight * jnp.asarray(keep, jnp.float32))


def eqx_replace(module, **kw):
    import dataclasses

    return dataclasses.replace(module, **kw)


@pytest.fixture(scope="module")
def bounce():
    return bounce_scene()


def test_indirect_light_view_factors_on_a_uniform_ground():
    """A vertical and a horizontal face over a wide ground of uniform radiance L_g: the gathered
    sky view factor and bounce irradiance are the analytic (1 + n.u)/2 and pi L_g (1 - n.u)/2."""
    s = 50.0  # wide: the sky below the horizon that the ground's edge leaves is negligible
    upright = quad([[-0.15, 0.0, 0.003], [0.15, 0.0, 0.003], [0.15, 0.0, 0.303], [-0.15, 0.0, 0.303]])
    flat = quad([[0.3, -0.2, 0.1], [0.6, -0.2, 0.1], [0.6, 0.1, 0.1], [0.3, 0.1, 0.1]])
    V, F, P = concat(quad([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]]), upright, flat)
    geom = prepare_geometry(V, F, P)
    cam = look_at_camera([0.2, -1.4, 0.8], [0.2, 0.0, 0.12], W, H, 160.0)
    gb = rasterize(geom, cam)
    Lg = np.array([0.2, 0.15, 0.1], np.float32)
    # the faces themselves black: only the ground lights them (the flat face sees a sliver of the upright)
    photo = np.where((np.asarray(gb.part) == 0)[..., None], Lg, 0.0).astype(np.float32)
    for mode in ("scene", "ground"):
        data = card_pixels(photo, gb, [1, 2], albedo=[RHO] * 3, camera=cam, geom=geom, indirect=mode)
        n = np.asarray(data.surf.normal)
        ind = data.indirect
        for nz, sky, frac in ((0.0, 0.5, 0.5), (1.0, 1.0, 0.0)):
            m = np.abs(n[2] - nz) < 1e-3
            assert m.sum() > 50
            np.testing.assert_allclose(np.asarray(ind.sky)[:, m].mean(1), sky, atol=0.01)
            np.testing.assert_allclose(np.asarray(ind.bounce)[:, m].mean(1), np.pi * Lg * frac, rtol=0.03, atol=1e-3)


def test_indirect_term_gradients_match_finite_differences(bounce):
    geom, _, _, data = bounce
    ind = data.indirect
    assert ind is not None and ind.mode == "scene" and ind.num_hidden > 100  # the fin's back, the base behind it
    s0 = jnp.asarray(SUN, jnp.float32)
    # the hidden points' sun term: exact (hard visibility) and linearised at s0 agree at s0, with
    # the linearisation's map as the exact term's Jacobian
    G = hidden_sun(ind, None, geom, linearise_at=s0)
    exact = hidden_sun(ind, s0, geom)
    np.testing.assert_allclose(np.asarray(jnp.einsum("x,cxp->cp", s0, G)), np.asarray(exact), rtol=1e-4, atol=1e-6)
    with jax.debug_nans(True):
        Jh = np.asarray(jax.jacfwd(lambda s: hidden_sun(ind, s, geom))(s0))  # (3, M, 3)
    np.testing.assert_allclose(Jh, np.moveaxis(np.asarray(G), 1, 2), rtol=1e-4, atol=1e-6)
    # the full model with the indirect light against central differences (soft visibility)
    width = 3 * data.footprint
    amb, E = jnp.asarray(TRUE.ambient), jnp.asarray(TRUE.sun_irradiance[0])

    def f(s, a, e):
        return card_model(s / jnp.linalg.norm(s), a, e, 1.0, data, geom, width)

    with jax.debug_nans(True):
        Js, Ja, Je = (np.asarray(j) for j in jax.jacfwd(f, argnums=(0, 1, 2))(s0, amb, E))
    assert np.all(np.isfinite(Js))
    t = np.array([0.3, -0.8, 0.1], np.float32)
    h = 2e-3
    fd = (np.asarray(f(s0 + h * t, amb, E)) - np.asarray(f(s0 - h * t, amb, E))) / (2 * h)
    # the hidden points' visibility is hard (a second-order term): leave out the few pixels where
    # one of them flips between the two evaluations (a jump, not a slope)
    sp, sm = (s0 + d * h * t for d in (1, -1))
    dh = np.asarray(hidden_sun(ind, sp / jnp.linalg.norm(sp), geom) - hidden_sun(ind, sm / jnp.linalg.norm(sm), geom))
    lin = np.asarray(jnp.einsum("x,cxp->cp", sp / jnp.linalg.norm(sp) - sm / jnp.linalg.norm(sm), G))
    smooth = np.all(np.abs(dh - lin) < 1e-5, 0)
    assert smooth.mean() > 0.99
    big = (np.abs(fd) > 0.05 * np.abs(fd).max()) & smooth[None, :]
    assert big.sum() > 20
    np.testing.assert_allclose((Js @ t)[big], fd[big], rtol=0.05, atol=0.02 * np.abs(fd).max())
    # the ambient's gradient is rho/pi times the sky view factor (which includes the hidden card
    # points' share), the sun's rho/pi times its direct and hidden terms
    M = data.size
    np.testing.assert_allclose(Ja[0, :, 0], RHO / np.pi * np.asarray(ind.sky)[0], rtol=1e-5, atol=1e-7)
    assert np.all(Ja[0, :, 1] == 0)
    direct = np.asarray(card_model(s0, amb * 0, jnp.ones(3), 1.0, data.__class__(
        L=data.L, surf=data.surf, weight=data.weight, albedo=data.albedo, pixels=data.pixels,
        footprint=data.footprint), geom, width))
    np.testing.assert_allclose(Je[0, :, 0], direct[0] + RHO / np.pi * np.asarray(exact)[0], rtol=1e-4, atol=1e-6)
    assert Ja.shape == (3, M, 3)


def test_bounce_light_fit_recovers_the_sun_where_the_papers_model_does_not(bounce):
    geom, _, _, data = bounce
    crude = crude_estimate(data, geom)
    old = fit_lighting(data, geom, init=crude.lighting, indirect="none")
    new = fit_lighting(data, geom, init=crude.lighting)  # 'auto': the scene's bounce light
    err_old, err_new = angle_deg(old.sun_direction, SUN), angle_deg(new.sun_direction, SUN)
    assert err_new < 0.5, (err_new, err_old)
    assert err_old > 1.0, (err_new, err_old)
    # the bounce light is no longer taken for sky: the ambient is the sky's own (SCENE_FORMAT)
    np.testing.assert_allclose(np.asarray(new.lighting.ambient), np.asarray(TRUE.ambient), rtol=0.04)
    np.testing.assert_allclose(np.asarray(new.lighting.sun_irradiance[0]), np.asarray(TRUE.sun_irradiance[0]),
                               rtol=0.03)
    assert np.all(np.asarray(old.lighting.ambient) > 1.15 * np.asarray(TRUE.ambient))
    with pytest.raises(ValueError):
        fit_lighting(data, geom, indirect="ground")  # the data carry the 'scene' gather


# ------------------------------------------------------------- the fit's one compiled solver
@pytest.fixture(scope="module")
def split():
    """The card scene with its ground split into 4 x 4 quads: 37 triangles, five occluder blocks."""
    g = np.linspace(-2, 2, 5)
    gv = np.array([[x, y, 0.0] for y in g for x in g])  # one part: 5 x 5 corners, 32 triangles
    k = lambda i, j: 5 * j + i  # noqa: E731
    gf = np.array([f for j in range(4) for i in range(4) for f in
                   ([k(i, j), k(i + 1, j), k(i + 1, j + 1)], [k(i, j), k(i + 1, j + 1), k(i, j + 1)])])
    card = shapes.calibration_card_gnomon(0.0, 0.0, size=0.3)
    V, F, P = concat((gv, gf), (np.asarray(card.vertices), np.asarray(card.faces)))
    geom = prepare_geometry(V, F, P)
    _, _, data = synthetic(geom)
    return geom, dataclasses.replace(data, indirect=None)


def test_blocked_soft_occlusion_is_the_product_over_the_kept_blocks(split):
    """The light fit pads every occluder set to one size and visits only its first ``n_blocks``
    blocks of 8: over all blocks that is the plain soft occlusion (the padding is degenerate and
    occludes nothing); over one block holding 8 chosen triangles, the plain soft occlusion of a
    geometry of those 8 alone."""
    from relightjax.calibrate._fit import _subset
    from relightjax.calibrate._model import OCCLUDER_BLOCK

    geom, data = split
    width = jnp.float32(3 * data.footprint)
    s = jnp.asarray(SUN, jnp.float32)
    T = geom.num_triangles
    d_all, g_all, nb_all = _subset(data, geom, np.arange(T))
    assert g_all.num_triangles % OCCLUDER_BLOCK == 0 and int(nb_all) == -(-T // OCCLUDER_BLOCK) == 5
    plain = np.asarray(soft_occlusion(data.surf.position, s, geom, width, data.surf.tri))
    blocked = np.asarray(soft_occlusion(d_all.surf.position, s, g_all, width, d_all.surf.tri, n_blocks=nb_all))
    assert np.sum(plain > 0.1) >= 20  # the fin shadows part of the card: the comparison is not of zeros
    np.testing.assert_allclose(blocked, plain, atol=2e-6)
    # the card's triangles (the fin among them) and three of the ground's: one block
    card_tris = np.nonzero(np.asarray(geom.part) == 1)[0]
    idx = np.sort(np.r_[np.arange(OCCLUDER_BLOCK - len(card_tris)), card_tris])
    d8, g8, nb8 = _subset(data, geom, idx)
    assert int(nb8) == 1
    first = np.asarray(soft_occlusion(d8.surf.position, s, g8, width, d8.surf.tri, n_blocks=nb8))
    sub = dataclasses.replace(geom, **{k: getattr(geom, k)[idx] for k in
                                      ("v0", "v1", "v2", "normal", "plane", "part", "orient")})
    own = np.asarray(data.surf.tri)
    pos = np.searchsorted(idx, own)
    tri8 = np.where(np.isin(own, idx), pos, -1).astype(np.int32)
    ref = np.asarray(soft_occlusion(data.surf.position, s, sub, width, jnp.asarray(tri8)))
    assert np.sum(ref > 0.1) >= 20
    np.testing.assert_allclose(first, ref, atol=2e-6)


def test_the_solver_compiles_once_for_occluder_sets_of_different_sizes(split):
    """Two occluder sets of one card, one block and all five: one traced solver program (the
    sets used to be padded to 8, 16 or 32 triangles, one compile each)."""
    from relightjax.calibrate import _fit
    from traced import traced

    geom, data = split
    s0 = jnp.asarray(SUN, jnp.float32)
    y0 = {"t": jnp.zeros(2, jnp.float32), "la": jnp.log(jnp.asarray(TRUE.ambient)),
          "ls": jnp.log(jnp.asarray(TRUE.sun_irradiance[0]))}
    w = jnp.asarray(data.weight)
    sizes = []
    with traced() as traces:
        for idx in (np.arange(_fit.OCCLUDER_BLOCK), np.arange(geom.num_triangles)):
            d_sub, g_sub, nb = _fit._subset(data, geom, idx)
            sizes.append(int(nb))
            out = _fit._solve(y0, s0, jnp.float32(3 * data.footprint), w, d_sub, g_sub, nb, jnp.float32(0.1), None,
                              1e-6, 50)
            assert np.all(np.isfinite(np.asarray(out[3])))
    assert sizes == [1, 5]
    assert traces.count("_solve") == 1, traces


def test_hidden_sun_at_is_the_exact_hidden_term(bounce):
    """``hidden_sun_at(s)`` goes through the map linearised at ``s`` itself: there the frozen
    visibility and cosine clamp are s's own, so it is the exact hidden-point sun term."""
    from relightjax.calibrate import hidden_sun_at

    geom, _, _, data = bounce
    ind = data.indirect
    assert ind.num_hidden > 0
    for d in (SUN, [0.3, -0.5, 0.8], [-0.7, 0.1, 0.3]):
        s = np.asarray(d, np.float64) / np.linalg.norm(d)
        exact = np.asarray(hidden_sun(ind, jnp.asarray(s, jnp.float32), geom), np.float64)
        assert exact.max() > 0
        np.testing.assert_allclose(hidden_sun_at(ind, s, geom), exact, rtol=1e-5, atol=1e-7 * exact.max())


def test_the_covariance_jacobian_is_taken_to_the_chart_of_the_answer(scene):
    """The fit's covariance uses the last solve's Jacobian, whose direction columns are in that
    solve's chart at ``t``; mapped by ``_rechart`` they are the Jacobian in the chart centred on
    the answer (checked at a ``t`` of a few degrees, where the two charts differ visibly)."""
    from relightjax.calibrate import _fit

    geom, _, _, data = scene
    s0 = jnp.asarray(SUN, jnp.float32)
    t = jnp.asarray([0.04, -0.03], jnp.float32)
    y = {"t": t, "la": jnp.log(jnp.asarray(TRUE.ambient)), "ls": jnp.log(jnp.asarray(TRUE.sun_irradiance[0]))}
    width = jnp.float32(9 * data.footprint)
    w = jnp.asarray(data.weight)
    jac = xla.jit(_fit._jacobian)

    def args_at(c):
        d_sub, g_sub, nb = _fit._subset(data, geom, np.arange(geom.num_triangles))
        return (c, width, w, d_sub, g_sub, nb, jnp.float32(0.1), None)

    J_old = np.asarray(jac(y, args_at(s0)), np.float64)
    s1 = _fit._chart(s0)(t)
    J_new = np.asarray(jac({**y, "t": jnp.zeros(2, jnp.float32)}, args_at(s1)), np.float64)
    index = _fit.param_index(y)
    mapped = _fit._rechart(J_old, s0, t, index)
    cols = index["t"]
    assert np.linalg.norm(J_old[:, cols] - J_new[:, cols]) > 0.01 * np.linalg.norm(J_new[:, cols])
    # float32 Jacobians: measured 2.3e-7 of the largest entry, against 1.8e-2 unmapped
    np.testing.assert_allclose(mapped[:, cols], J_new[:, cols], rtol=0, atol=1e-5 * np.abs(J_new[:, cols]).max())
    rest = np.setdiff1d(np.arange(J_new.shape[1]), cols)  # the intensities' columns: the same point, the same
    np.testing.assert_allclose(mapped[:, rest], J_new[:, rest], rtol=0, atol=1e-6 * np.abs(J_new[:, rest]).max())
