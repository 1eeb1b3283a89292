"""Indirect light (relightjax.transport): statements of radiosity physics and of the inverse
radiosity that the interreflection mode is built on.

Tolerances: form factors are Monte Carlo fractions of N rays, standard error sqrt(F(1-F)/N);
every bound below is at least 5 of those. The rest are float32 identities of the model."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from relightjax import transport as tp
from relightjax.bake import BakeOptions, bake, with_indirect
from relightjax.cli import main
from relightjax.errors import SceneError
from relightjax.geometry import prepare_geometry
from relightjax.io import write_image
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from scenes import box, concat, look_at_camera, quad

OPTS = tp.TransportOptions(patches=384, patch_samples=8, patch_rays=256, gather_stride=3, gather_rays=64)


def layout_of(V, F, P, cam, opts=OPTS):
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, cam)
    return geom, gb, tp.build_layout(gb, geom, float(cam.K[0, 0]), opts)


def part_form_factor(lay, a, b):
    """Area-weighted form factor from part ``a``'s patches to part ``b``'s."""
    A = lay.area[lay.part == a]
    Fab = lay.F[np.ix_(lay.part == a, lay.part == b)].sum(1)
    return float(np.sum(A * Fab) / np.sum(A))


def rect_parallel(a, b, c):
    """Analytic form factor between two directly opposed a x b rectangles at distance c."""
    X, Y = a / c, b / c
    return 2 / (np.pi * X * Y) * (np.log(np.sqrt((1 + X**2) * (1 + Y**2) / (1 + X**2 + Y**2)))
                                  + X * np.sqrt(1 + Y**2) * np.arctan(X / np.sqrt(1 + Y**2))
                                  + Y * np.sqrt(1 + X**2) * np.arctan(Y / np.sqrt(1 + X**2))
                                  - X * np.arctan(X) - Y * np.arctan(Y))


def rect_perpendicular(w, h, l):
    """Analytic form factor from rectangle 1 (width w, depth l) to a perpendicular rectangle 2
    (height h, same edge length l) sharing that edge (Howell's catalogue, C-14)."""
    H, W = h / l, w / l
    A = (1 + W**2) * (1 + H**2) / (1 + W**2 + H**2)
    B = W**2 * (1 + W**2 + H**2) / ((1 + W**2) * (W**2 + H**2))
    C = H**2 * (1 + H**2 + W**2) / ((1 + H**2) * (W**2 + H**2))
    return 1 / (np.pi * W) * (W * np.arctan(1 / W) + H * np.arctan(1 / H) - np.sqrt(H**2 + W**2)
                              * np.arctan(1 / np.sqrt(H**2 + W**2)) + 0.25 * np.log(A * B**(W**2) * C**(H**2)))


def test_parallel_rectangles_form_factor_and_reciprocity():
    lower = quad([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])             # normal +z
    upper = quad([[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]])             # normal -z
    V, F, P = concat(lower, upper)
    cam = look_at_camera([0.5, -0.2, 0.5], [0.5, 0.6, 0.0], 40, 30, 30.0)
    _, _, lay = layout_of(V, F, P, cam)
    exact = rect_parallel(1.0, 1.0, 1.0)
    assert abs(exact - 0.19982) < 1e-4
    f01, f10 = part_form_factor(lay, 0, 1), part_form_factor(lay, 1, 0)
    # ~190 patches x 256 rays per side: standard error ~0.0013
    assert abs(f01 - exact) < 0.01 and abs(f10 - exact) < 0.01
    # reciprocity A_0 F_01 = A_1 F_10 (equal areas)
    A0, A1 = lay.area[lay.part == 0].sum(), lay.area[lay.part == 1].sum()
    assert abs(A0 * f01 - A1 * f10) < 0.01 * A0
    # rows are fractions of rays: with the sky they add to one
    np.testing.assert_allclose(lay.F.sum(1) + lay.sky, 1.0, atol=1e-6)
    # only the facing sides can matter: no patch on the backs
    assert lay.timings["sides_reachable"] == 4 and lay.timings["sides_total"] == 8


def test_perpendicular_rectangles_form_factor():
    floor = quad([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])              # normal +z
    wall = quad([[0, 1, 0], [1, 1, 0], [1, 1, 1], [0, 1, 1]])               # normal -y
    V, F, P = concat(floor, wall)
    cam = look_at_camera([0.5, -1.0, 1.2], [0.5, 0.6, 0.3], 40, 30, 30.0)
    _, _, lay = layout_of(V, F, P, cam)
    exact = rect_perpendicular(1.0, 1.0, 1.0)
    assert abs(exact - 0.20004) < 1e-4
    assert abs(part_form_factor(lay, 0, 1) - exact) < 0.01
    assert abs(part_form_factor(lay, 1, 0) - exact) < 0.01


@pytest.fixture(scope="module")
def closed_room():
    V, F = box((-1, -1, 0), (1, 1, 2))  # a closed (watertight) box: the camera is inside it
    P = np.zeros(len(F), np.int32)
    cam = look_at_camera([0.5, -0.7, 1.2], [-0.3, 0.8, 0.8], 48, 36, 30.0)
    return layout_of(V, F, P, cam)


def test_device_gather_equals_the_reference_gather(closed_room):
    """The frame's jitted gather (links, grid filter, 4-tap interpolation) against the numpy
    one that the reflectance estimate uses, on random exitances."""
    geom, gb, lay = closed_room
    B = np.random.default_rng(1).uniform(0, 1, (lay.num_patches, 3))
    tr = tp.device_transport(lay, np.full((lay.num_patches, 3), 0.5))
    got = np.asarray(tr.gather(jnp.asarray(B.T, jnp.float32))).T
    np.testing.assert_allclose(got, tp.gather_np(lay, B), rtol=1e-5, atol=1e-6)


def test_compressed_links_sum_to_the_mean_over_rays():
    """compress_links: each gather point's distinct hit patches with their shares of its rays
    (escaped rays, index M, dropped) give exactly the mean over its rays of the exitance they
    hit, for points that hit 0 to K patches."""
    rng = np.random.default_rng(3)
    M, K = 50, 16
    links = rng.integers(0, M + 1, (300, K))
    links[:20] = M  # every ray escaped
    links[20:40] = links[20:40, :1]  # one patch
    B = np.concatenate([rng.uniform(0, 1, (M, 3)), np.zeros((1, 3))])
    want = B[links].mean(1)
    perm, idx, w = tp.compress_links(links, M)
    assert sorted(perm) == list(range(300))
    got = np.concatenate([np.einsum("nu,nuc->nc", wb, B[ib]) for ib, wb in zip(idx, w)])
    np.testing.assert_allclose(got, want[perm], rtol=1e-6, atol=1e-7)
    widths = [ib.shape[1] for ib in idx]
    assert widths == sorted(widths) and max(widths) <= K


def test_closed_room_is_a_furnace(closed_room):
    """Every ray hits a wall, so F's rows sum to 1 and a uniform direct irradiance D on walls of
    reflectance rho gives exitance B = rho D / (1 - rho) (the geometric series of bounces) and
    indirect irradiance rho D / (1 - rho) everywhere."""
    geom, gb, lay = closed_room
    assert float(np.max(lay.sky)) < 2e-3 and float(np.max(lay.gather_sky)) < 2e-3
    M = lay.num_patches
    for rho in (0.3, 0.6, 0.9):
        R = np.full((M, 3), rho)
        op = tp.operator(R, lay.F)
        B = np.einsum("cij,j->ci", op.astype(np.float64), np.ones(M))
        leak = 1 - lay.F.sum(1)  # rays lost through Embree's edges (<2e-3)
        bound = rho / (1 - rho) ** 2 * float(leak.max()) + 1e-4 * rho / (1 - rho)
        np.testing.assert_allclose(B, rho / (1 - rho), atol=bound)
        tr = tp.device_transport(lay, R)
        E = np.asarray(tr.gather(jnp.asarray(B, jnp.float32)))
        valid = np.asarray(gb.valid).reshape(-1)
        np.testing.assert_allclose(E[:, valid], rho / (1 - rho), rtol=2e-3 + 2 * bound)
    # sides: only the inside of the closed box
    assert lay.timings["sides_reachable"] == 12


def test_transfer_solver_converges_or_says_so(closed_room):
    _, _, lay = closed_room
    M = lay.num_patches
    D = np.ones((M, 3))
    B, err = tp.solve_exitance(np.full((M, 3), 0.5), lay.F.astype(np.float64), D)
    assert err < 1e-7
    res = np.abs(B - 0.5 * (D + lay.F @ B)).max()
    assert res < 1e-6
    with pytest.raises(tp.NumericalError, match="did not converge"):
        tp.solve_exitance(np.full((M, 3), 1.0), lay.F.astype(np.float64), D, max_iter=50)
    with pytest.raises(SceneError, match="max_reflectance"):
        tp.TransportOptions(max_reflectance=1.0).check()


# --------------------------------------------------------------------------- inverse radiosity

RHO = {0: (0.55, 0.45, 0.35), 1: (0.80, 0.75, 0.70), 2: (0.30, 0.50, 0.70)}


def l_scene():
    """Ground, a back wall and a box in the corner: open geometry that bounces light."""
    ground = quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]])
    wall = quad([[-2, 2, 0], [2, 2, 0], [2, 2, 2.5], [-2, 2, 2.5]])
    wall = (wall[0], wall[1][:, ::-1])  # facing -y, toward the camera
    V, F, P = concat(ground, wall, box((-0.6, 0.6, 0), (0.4, 1.4, 0.9)))
    cam = look_at_camera([2.5, -4.0, 2.6], [0.0, 0.8, 0.6], 64, 48, 55.0)
    return V, F, P, cam


LO = Lighting.create(ambient=[0.3, 0.35, 0.45], suns=[([0.5, -0.6, 0.7], [3.0, 2.9, 2.7], 0.0)])
LN = Lighting.create(ambient=[0.25, 0.25, 0.3], suns=[([-0.6, -0.5, 0.5], [2.5, 2.2, 1.8], 0.0)],
                     points=[([1.0, -0.8, 1.6], [3.0, 3.0, 2.5])])


def forward(geom, gb, lay, lighting, opts, bounce=True):
    """Our own forward model: pixels of part p show rho_p / pi (D + E), E from the true rho."""
    H, W = gb.shape
    d = bake(gb, geom, lighting, opts, sky=lay.pixel_sky)
    samples = tp.Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    _, units = tp.sample_unit_terms(samples, jnp.asarray(lay.sample_patch, jnp.int32), lay.sample_weight, lay.sky,
                                    geom, lighting, opts.sun_samples, opts.seed, per_sample=True)
    Ds = np.einsum("lc,ls->cs", tp.light_weights(lighting), units)  # direct light at the sub-samples
    R = np.array([RHO[int(p)] for p in lay.part])
    tr = tp.device_transport(lay, R)
    E = np.asarray(tr.indirect(jnp.asarray(Ds, jnp.float32))).T.reshape(H, W, 3) if bounce else 0.0
    part = np.asarray(gb.part)
    rho_px = np.stack([np.asarray(RHO[0]), *(np.asarray(RHO[k]) for k in (1, 2))])[np.maximum(part, 0)]
    L = rho_px / np.pi * (np.asarray(d.irradiance) + E)
    return np.where(np.asarray(gb.valid)[..., None], L, 0.2).astype(np.float32), d


@pytest.fixture(scope="module")
def world():
    V, F, P, cam = l_scene()
    geom, gb, lay = layout_of(V, F, P, cam)
    opts = BakeOptions(sun_samples=1)
    photo, d = forward(geom, gb, lay, LO, opts)
    return geom, gb, lay, opts, photo, d, cam


def build(world, photo=None, options=OPTS):
    geom, gb, lay, opts, photo0, d, cam = world
    photo = photo0 if photo is None else photo
    H, W = gb.shape
    ind, _, est = tp.build(gb, geom, float(cam.K[0, 0]), photo, LO, np.asarray(d.sun_terms).reshape(1, H * W),
                           np.zeros((0, H * W)), opts, options, layout=lay)
    return ind, est, Relighter.build(photo, gb, geom, with_indirect(d, ind))


def _unit_direct(geom, lay, lighting, opts):
    """Direct light of ``lighting`` at the layout's sub-samples ``(3, S)`` and patches ``(3, M)``."""
    samples = tp.Surface.from_points(lay.sample_pos, lay.sample_nrm, lay.sample_tri)
    up, us = tp.sample_unit_terms(samples, jnp.asarray(lay.sample_patch, jnp.int32), lay.sample_weight, lay.sky,
                                  geom, lighting, opts.sun_samples, opts.seed, per_sample=True)
    w = tp.light_weights(lighting)
    return np.einsum("lc,ls->cs", w, us), np.einsum("lc,lm->cm", w, up)


def test_subsample_first_hop_identities(world):
    """The sub-sample model's identities: the form-factor rays of a patch's sub-samples, grouped
    by the patch they hit, are F; with a direct light that is constant over each patch the model
    is the patch model exactly; and past the first hop its indirect irradiance E solves
    (I - F rho) E = E1 at the patches."""
    geom, gb, lay, opts, *_ = world
    M = lay.num_patches
    r = lay.ray_sample.shape[1]
    Fp = np.zeros((M, M + 1))
    src = np.repeat(lay.sample_patch, r)
    np.add.at(Fp, (src, np.append(lay.sample_patch, M)[lay.ray_sample.reshape(-1)]),
              np.repeat(lay.sample_weight / r, r))
    np.testing.assert_allclose(Fp[:, :M], lay.F, atol=1e-6)
    np.testing.assert_allclose(Fp[:, M], lay.sky, atol=1e-6)
    R = np.array([RHO[int(p)] for p in lay.part])
    fine, coarse = tp.device_transport(lay, R), tp.device_transport(lay, R, sample_direct=False)
    Ds, Dp = _unit_direct(geom, lay, LN, opts)
    flat = jnp.asarray(Dp[:, lay.sample_patch], jnp.float32)
    # the first hop at each sub-sample differs from the patch's, but not in the patch mean
    np.testing.assert_allclose(np.asarray(fine.patch_mean(fine.sample_exitance(flat))),
                               np.asarray(fine.patch_mean(coarse.sample_exitance(flat))), rtol=1e-4, atol=1e-6)
    Bs = np.asarray(fine.sample_exitance(jnp.asarray(Ds, jnp.float32)), np.float64).T  # (S, 3)
    rs = R[lay.sample_patch]
    Es = Bs / rs - Ds.T
    Xt = np.concatenate([rs * Ds.T, np.zeros((1, 3))])
    E1s = Xt[lay.ray_sample].mean(1)
    rest = Es - E1s  # the later bounces: one value per patch
    restp = np.zeros((M, 3))
    restp[lay.sample_patch] = rest
    np.testing.assert_allclose(rest, restp[lay.sample_patch], rtol=1e-4, atol=1e-6)
    w = lay.sample_weight.astype(np.float64)[:, None]
    E1p = np.zeros((M, 3))
    np.add.at(E1p, lay.sample_patch, w * E1s)
    res = restp - lay.F.astype(np.float64) @ (R * (E1p + restp))
    assert np.abs(res).max() < 1e-4 * np.abs(E1p + restp).max()
    # and the sub-samples' direct light matters: a shadow inside a patch changes the result
    assert np.abs(np.asarray(fine.indirect(jnp.asarray(Ds, jnp.float32)))
                  - np.asarray(coarse.indirect(jnp.asarray(Ds, jnp.float32)))).max() > 1e-3


def test_subsample_model_converges_faster_in_the_patch_count():
    """Indirect light under a new sun and a point lamp on few, large patches (48 on this scene,
    a patch ~0.7 m across, the sun's shadows smaller), against the same physics on 768 patches:
    reading each sub-sample's own direct light for the first hop and the last bounce cuts the
    error of the patch-mean model to a third (measured 0.033 against 0.100 relative RMS). All
    three share the gather rays (same seed), so their common Monte Carlo noise cancels (with
    another seed the 768-patch reference itself moves by 0.059) and what is compared is the model."""
    V, F, P, cam = l_scene()

    def indirect(o, sample_direct):
        geom, gb, lay = layout_of(V, F, P, cam, o)
        Ds, _ = _unit_direct(geom, lay, LN, BakeOptions(sun_samples=1))
        R = np.array([RHO[int(p)] for p in lay.part])
        tr = tp.device_transport(lay, R, sample_direct=sample_direct)
        return np.asarray(tr.indirect(jnp.asarray(Ds, jnp.float32))).T, np.asarray(gb.valid).reshape(-1)

    ref, valid = indirect(tp.TransportOptions(patches=768, patch_samples=8, gather_stride=3, gather_rays=144), False)
    coarse = tp.TransportOptions(patches=48, patch_samples=16, gather_stride=3, gather_rays=144)
    err = {}
    for sd in (False, True):
        e, _ = indirect(coarse, sd)
        err[sd] = float(np.sqrt(np.mean((e[valid] - ref[valid]) ** 2) / np.mean(ref[valid] ** 2)))
    assert err[True] < 0.6 * err[False] and err[True] < 0.06, err


def test_reflectance_recovered_and_energy_conserved(world):
    geom, gb, lay, opts, photo, d, cam = world
    ind, est, _ = build(world)
    R = np.array([RHO[int(p)] for p in lay.part])
    # the photo was made by the model: the estimate recovers the patches' reflectance, hidden
    # patches through their part's median. Not exactly: a visible patch's exitance is observed
    # as the mean of its visible pixels, which differs from the patch's mean where a shadow edge
    # or an occluder crosses it (a few patches of each part)
    assert est.visible > 50 and est.hidden > 10
    rel = np.abs(est.reflectance / R - 1)
    assert np.median(rel) < 5e-3 and np.quantile(rel, 0.9) < 0.03 and rel.max() < 0.15
    assert est.clamped == 0 and est.residual < 1e-6
    # no patch reflects more than it receives
    units = tp.sample_unit_terms(ind.transport.samples, ind.transport.sample_patch, lay.sample_weight,
                                 lay.sky, geom, LO, 1, 0)
    Dm = np.einsum("lc,lm->mc", tp.light_weights(LO), units)
    received = Dm + lay.F.astype(np.float64) @ est.exitance
    assert np.all(est.exitance <= received * (1 + 1e-6))
    # the evidence auto reads: the photo shows exactly the bounce the model predicts
    assert abs(est.bounce_slope - 1.0) < 0.05 and tp.decide(est)


def test_original_lighting_returns_the_photo(world):
    _, gb, *_ = world
    _, _, r = build(world)
    photo = world[4]
    out = np.asarray(r(LO))
    rel = np.asarray(r.reliable).reshape(out.shape[:2])
    assert rel[np.asarray(gb.valid)].mean() > 0.95
    np.testing.assert_allclose(out[rel], photo[rel], rtol=2e-6)


def test_new_lighting_matches_the_forward_model(world):
    geom, gb, lay, opts, *_ = world
    _, _, r = build(world)
    expected, _ = forward(geom, gb, lay, LN, opts)
    out = np.asarray(r(LN))
    rel = np.asarray(r.reliable).reshape(out.shape[:2])
    # exact but for the few patches whose observed exitance is not their mean (see above)
    err = np.abs(out[rel] / expected[rel] - 1)
    assert np.median(err) < 1e-3 and np.quantile(err, 0.99) < 4e-3 and err.max() < 2e-2
    # without the transport the same relighting is visibly wrong (the test can fail)
    direct = Relighter.build(world[4], gb, geom, bake(gb, geom, LO, opts, sky=lay.pixel_sky))
    err = np.abs(np.asarray(direct(LN))[rel] - expected[rel]).mean() / expected[rel].mean()
    assert err > 0.015  # 15x the median error above


def test_indirect_irradiance_is_the_irradiance_less_the_direct_model(world):
    """``Relighter.indirect_irradiance`` is the transport's part of ``irradiance``: what is left
    is the direct Relighter's irradiance of the same bake (the same code path, so to rounding),
    and the part is a real share of the light here (the test can fail)."""
    geom, gb, _, _, photo, d, _ = world
    _, _, r = build(world)
    direct = Relighter.build(photo, gb, geom, d)
    E = np.asarray(r.indirect_irradiance(LN))
    total = np.asarray(r.irradiance(LN))
    np.testing.assert_allclose(total - E, np.asarray(direct.irradiance(LN)), rtol=1e-5, atol=1e-6 * total.max())
    assert E.min() >= 0 and E.mean() > 0.05 * total.mean()
    np.testing.assert_array_equal(np.asarray(direct.indirect_irradiance(LN)), 0.0)


def test_intensity_only_change_reuses_cached_terms(world):
    """A lighting whose lights did not move re-weights the cached unit terms; it must equal
    the transport pass of the same lights computed afresh."""
    _, _, r = build(world)
    brighter = Lighting.create(ambient=[0.6, 0.5, 0.4], suns=[([0.5, -0.6, 0.7], [1.0, 2.0, 3.0], 0.0)])
    moved_a_hair = Lighting.create(ambient=[0.6, 0.5, 0.4], suns=[([0.5, -0.6, 0.7 + 1e-7], [1.0, 2.0, 3.0], 0.0)])
    a, b = np.asarray(r(brighter)), np.asarray(r(moved_a_hair))
    np.testing.assert_allclose(a, b, rtol=2e-3, atol=1e-6)


def test_gradients_through_the_transfer_match_finite_differences(world):
    geom, gb, lay, opts, photo, d, cam = world
    _, _, r = build(world)
    H, W = gb.shape
    w = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (H, W, 3)), jnp.float32)

    def f(x):
        lt = Lighting(ambient=x[0:3], sun_direction=jnp.zeros((0, 3)), sun_irradiance=jnp.zeros((0, 3)),
                      sun_angular_diameter_deg=jnp.zeros((0,)), point_position=x[None, 3:6],
                      point_intensity=x[None, 6:9])
        return jnp.sum(w * r(lt))

    x0 = jnp.asarray([0.2, 0.25, 0.3, 1.0, -0.8, 1.6, 3.0, 2.8, 2.5], jnp.float32)
    with jax.debug_nans(True):
        g = np.asarray(jax.grad(f)(x0))
    assert np.all(np.isfinite(g))
    # the point light over open ground: no shadow edge moves, so the model is smooth in x
    h = np.array([1e-2] * 3 + [2e-3] * 3 + [1e-2] * 3, np.float32)
    fd = np.array([(float(f(x0.at[i].add(h[i]))) - float(f(x0.at[i].add(-h[i])))) / (2 * h[i]) for i in range(9)])
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=2e-3 * np.abs(fd).max())


def test_bright_photo_is_clamped_and_reported(world):
    photo = world[4] * 4.0  # brighter than any reflectance below 1 allows
    ind, est, r = build(world, photo)
    assert est.clamped > 0 and ind.info["clamped_reflectances"] == est.clamped
    assert float(np.max(est.reflectance)) <= OPTS.max_reflectance
    assert np.all(np.isfinite(np.asarray(r(LN))))


def test_auto_stays_off_where_nothing_bounces(world):
    geom, gb, lay, opts, *_ = world
    photo, _ = forward(geom, gb, lay, LO, opts, bounce=False)
    _, est, _ = build(world, photo)
    assert est.indirect_share > 0.05   # the transport predicts bounce light ...
    assert abs(est.bounce_slope) < 0.2  # ... that the photo does not show
    assert not tp.decide(est)


# --------------------------------------------------------------------------- files and CLI

@pytest.fixture(scope="module")
def bundle(tmp_path_factory, world):
    from test_cli import write_obj

    geom, gb, lay, opts, photo, d, cam = world
    V, F, P, _ = l_scene()
    dd = tmp_path_factory.mktemp("ir_bundle")
    write_obj(dd / "scene.obj", V, F, P, ["ground", "wall", "box"])
    write_image(str(dd / "photo.exr"), photo)
    lt = {"ambient": [0.3, 0.35, 0.45],
          "lights": [{"type": "sun", "direction": [0.5, -0.6, 0.7], "irradiance": [3.0, 2.9, 2.7]}]}
    scene = {"mesh": "scene.obj", "image": "photo.exr",
             "camera": {"width": 64, "height": 48, "K": cam.K.tolist(), "world_to_camera": cam.world_to_camera.tolist()},
             "lighting": lt}
    (dd / "scene.yaml").write_text(yaml.safe_dump(scene))
    (dd / "target.yaml").write_text(yaml.safe_dump({"ambient": [0.25, 0.25, 0.3], "lights": [
        {"type": "sun", "direction": [-0.6, -0.5, 0.5], "irradiance": [2.5, 2.2, 1.8]}]}))
    for name, refl in (("typo", {"gorund": [0.5, 0.5, 0.5]}), ("white", {"ground": [1.0, 0.5, 0.5]}),
                       ("given", {"box": [0.3, 0.5, 0.7]})):
        (dd / f"{name}.yaml").write_text(yaml.safe_dump(dict(scene, reflectance=refl)))
    return dd


@pytest.mark.parametrize("mode", ["on", "off", "auto"])
def test_cli_interreflection_modes(bundle, tmp_path, capsys, mode):
    out = tmp_path / f"{mode}.exr"
    rc = main(["relight", str(bundle / "scene.yaml"), str(bundle / "target.yaml"), "-o", str(out),
               "--sun-samples", "1", "--interreflection", mode])
    assert rc == 0 and out.is_file()
    said = capsys.readouterr().out
    if mode == "off":
        assert "interreflection on (" not in said and "interreflection off (" not in said
    else:  # the photo was made with bounce light: auto must find it
        assert f"interreflection on ({mode}" in said


@pytest.mark.parametrize("name, needle", [("typo", "reflectance.gorund"), ("white", "[0, 1)")])
def test_reflectance_key_bad_input(bundle, tmp_path, capfd, name, needle):
    out = tmp_path / "x.exr"
    rc = main(["relight", str(bundle / f"{name}.yaml"), str(bundle / "target.yaml"), "-o", str(out)])
    err = capfd.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_reflectance_key_reaches_the_transport(bundle):
    from relightjax.pipeline import transport_options_of
    from relightjax.scene import load_scene

    sc = load_scene(bundle / "given.yaml")
    o = transport_options_of(sc)
    assert o.part_reflectance == ((sc.mesh.part_index("box"), (0.3, 0.5, 0.7)),)
    assert load_scene(bundle / "scene.yaml").reflectance is None


# --------------------------------------------------------------------------- the demo's ghost

def test_demo_old_shadow_ghost_shrinks():
    """The bundled demo's box shadow under the original sun, lit under `sun_moved`: the paper's
    model takes the brick wall's bounce light that lit it for albedo and paints a ghost there.
    Measured against the bundle's Mitsuba truth on that crop. The issue's target is the crop
    within 2 dB of the rest of the image; that is out of reach of any ratio on this bundle:
    with a second Mitsuba render of the photo and the truth (experiments/demo_ghost.py), a
    relighting without any bias would reach 41.3 dB on the crop and 48.7 dB elsewhere (a
    7.4 dB gap: the ratio multiplies the 256-spp photo's noise by I_r / I_o ~ 4 there).
    Measured with the patch-mean gather: 34.3 against 44.5 dB (gap 10.2; 58% of the crop's error
    on its one-pixel rim of penumbra and edge pixels); with the sub-sample first and last bounce
    35.4 against 44.8 dB (gap 9.4). So this asserts what is reached: auto turns the mode on,
    the crop gains >= 6 dB over the paper's model, and the gap is <= 10.5 dB (it was 17 dB)."""
    from relightjax.demo import demo_scene_path
    from relightjax.io import read_image
    from relightjax.metrics import psnr_srgb
    from relightjax.pipeline import prepare
    from relightjax.reference.demo_ghost import ghost_mask
    from relightjax.scene import load_lighting, load_scene
    import os

    sc = load_scene(demo_scene_path())
    root = os.path.dirname(demo_scene_path())
    lt = load_lighting(os.path.join(root, "targets", "sun_moved.yaml"))
    gt = np.asarray(read_image(os.path.join(root, "gt", "sun_moved.exr")))
    res = {}
    for mode in ("off", "auto"):
        p = prepare(sc, interreflection=mode)
        valid = np.asarray(p.gbuffer.valid)
        ghost = ghost_mask(p, sc, lt)
        assert ghost.sum() > 1000
        out = np.asarray(p.relighter(lt))
        res[mode] = (psnr_srgb(out, gt, ghost), psnr_srgb(out, gt, valid & ~ghost), p.interreflection["on"])
        del p, out  # not held while the next mode's prepare runs
    assert res["auto"][2] and not res["off"][2]
    assert res["auto"][0] >= res["off"][0] + 6.0
    assert res["auto"][1] - res["auto"][0] <= 10.5
    assert res["auto"][1] >= res["off"][1]  # and the rest of the image gains too
