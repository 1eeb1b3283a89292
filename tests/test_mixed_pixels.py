"""Mixed pixels (issue 12): a pixel that sees two surfaces of different albedos relights as the
mix (relightjax.mixed), rendered by our own forward model at 4x4 sub-pixels."""

import math

import numpy as np
import pytest

from relightjax.bake import BakeOptions, bake_surface
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import Surface
from relightjax.lights import Lighting
from relightjax.mixed import neighbour_albedo, relight_mixed
from relightjax.raster import rasterize
from scenes import box_on_plane, look_at_camera

S = 4  # sub-pixels per axis
RHO = np.array([[0.2, 0.3, 0.45], [0.85, 0.6, 0.5]])  # ground, box
SUN_O, SUN_R = np.array([1.0, -0.3, 1.0]), np.array([-1.0, 0.6, 0.5])
LO = Lighting.create(ambient=[0.3] * 3, suns=[(SUN_O, [2.0] * 3)])
LR = Lighting.create(ambient=[0.3] * 3, suns=[(SUN_R, [2.0] * 3)])


@pytest.fixture(scope="module")
def rendered():
    """The photo and the truth of a box (albedo RHO[1]) on a ground (RHO[0]) as pixel means of
    4 x 4 sub-pixels of our forward model (unshadowed irradiance: per face ambient + E max(0, n.s),
    so the truth is analytic), and each pixel's sub-samples."""
    geom = prepare_geometry(*box_on_plane(size=20.0))
    cam = look_at_camera([2.4, -2.0, 3.2], [0.0, 0.0, 0.4], 40, 30, 36.0)
    H, W = cam.height, cam.width
    gs = rasterize(geom, cam.resized(W * S, H * S))
    surf = Surface.from_points(np.asarray(gs.position_internal).reshape(-1, 3), np.asarray(gs.normal).reshape(-1, 3),
                               np.asarray(gs.tri_id).reshape(-1), np.asarray(gs.valid).reshape(-1), geom=geom)
    opts = BakeOptions(sun_samples=1, shadows=False, footprint=1)
    sub = lambda a: np.asarray(a).reshape(H, S, W, S, *np.shape(a)[2:]).swapaxes(1, 2).reshape(H, W, S * S, -1)
    Io = sub(bake_surface(surf, geom, LO, opts)[0].reshape(H * S, W * S, 3))
    Ir = sub(bake_surface(surf, geom, LR, opts)[0].reshape(H * S, W * S, 3))
    part = sub(np.asarray(gs.part))[..., 0]
    valid = sub(np.asarray(gs.valid))[..., 0]
    normal = sub(np.asarray(gs.normal))
    assert valid.all()  # ground and box fill the view: no background sub-pixel
    rho = RHO[np.maximum(part, 0)]
    photo = (rho * Io).mean(2) / math.pi
    truth = (rho * Ir).mean(2) / math.pi
    return dict(Io=Io, Ir=Ir, part=part, normal=normal, photo=photo, truth=truth)


def test_constant_albedo_estimator_satisfies_the_derived_identity(rendered):
    # what the bake's footprint and the ratio do (coverage-weighted I over the sub-pixels, the
    # albedo taken constant): L_o Ibar_r / Ibar_o - L_r = sum_{j<l} c_j c_l (rho_j - rho_l)
    # (I_o,j I_r,l - I_o,l I_r,j) / (pi Ibar_o), sub-samples as surfaces of coverage 1/16.
    r = rendered
    Io, Ir, part = r["Io"], r["Ir"], r["part"]
    mixed = (part.min(2) != part.max(2))
    assert mixed.sum() >= 20
    est = relight_mixed(r["photo"][mixed], Io[mixed], Ir[mixed])
    rho = RHO[part[mixed]]  # (K, 16, 3)
    c = 1.0 / (S * S)
    pair = (rho[:, :, None] - rho[:, None]) * (Io[mixed][:, :, None] * Ir[mixed][:, None]
                                                - Io[mixed][:, None] * Ir[mixed][:, :, None])
    formula = c * c * np.triu(np.ones((S * S, S * S)), 1)[None, :, :, None] * pair
    formula = formula.sum((1, 2)) / (math.pi * Io[mixed].mean(1))
    np.testing.assert_allclose(est - r["truth"][mixed], formula, rtol=1e-4, atol=1e-7)
    # the error is real on these pixels (the sun moves from one face to the other)
    assert np.abs(est / r["truth"][mixed] - 1).max() > 0.1
    # pure pixels are exact (one albedo), and the original lighting returns the photo everywhere
    pure = ~mixed
    np.testing.assert_allclose(relight_mixed(r["photo"][pure], Io[pure], Ir[pure]), r["truth"][pure], rtol=1e-5)
    np.testing.assert_allclose(relight_mixed(r["photo"], Io, Io), r["photo"], rtol=1e-6)


def test_half_covered_pixel_of_two_albedos_relights_to_the_analytic_mix(rendered):
    # albedo-weighted sub-sample irradiance, albedos from the neighbouring pure pixels
    # (L_o / Ibar_o = rho / pi there exactly): L_o J_r / J_o is the mix to float32 rounding of
    # the irradiances (1e-5), on the half-covered pixel and on every mixed pixel.
    r = rendered
    Io, Ir, part = r["Io"], r["Ir"], r["part"]
    mixed = part.min(2) != part.max(2)
    pure = ~mixed
    A = r["photo"] / Io.mean(2)
    pix = np.argwhere(mixed)
    w = neighbour_albedo(A, part[..., 0], pure, pix, part[mixed], radius=3)
    est = relight_mixed(r["photo"][mixed], Io[mixed], Ir[mixed], w)
    np.testing.assert_allclose(est, r["truth"][mixed], rtol=1e-5)
    # the half-covered pixel of a box *side* face and the ground (box top and ground share their
    # normal, so their ratio, and the constant-albedo estimate, are exact: the identity's
    # second case), against the analytic irradiance of its two faces
    cov = (part[mixed] == 1).mean(1)
    nz = r["normal"][mixed][..., 2]
    faces_differ = nz.max(1) - nz.min(1) > 0.5
    k = int(np.argmin(np.where(faces_differ, np.abs(cov - 0.5), np.inf)))
    assert abs(cov[k] - 0.5) <= 1 / 16
    v, u = pix[k]
    n = r["normal"][v, u]  # (16, 3) the faces' normals
    s_r = SUN_R / np.linalg.norm(SUN_R)
    E = 0.3 + 2.0 * np.maximum(0.0, n @ s_r)  # analytic I_r per sub-sample
    mix = (RHO[part[v, u]] * E[:, None]).mean(0) / math.pi
    np.testing.assert_allclose(est[k], mix, rtol=1e-5)
    naive = relight_mixed(r["photo"][v, u][None], Io[v, u][None], Ir[v, u][None])[0]
    assert np.abs(naive / mix - 1).max() > 0.05, naive / mix  # the constant-albedo estimator is off
    # the original lighting still returns the photo
    np.testing.assert_allclose(relight_mixed(r["photo"][mixed], Io[mixed], Io[mixed], w), r["photo"][mixed],
                               rtol=1e-6)
