"""The card fit's sun sigma (relightjax.estimate.card.direction_covariance) on synthetic cards whose
truth is known: on many noisy photos of the same card the true sun lies in the reported 1- and
2-sigma regions about as often as a 2-D Gaussian says, and a card that leaves a one-parameter
family of suns is reported as not identifiable."""

import jax.numpy as jnp
import numpy as np
import pytest
from scenes import concat, look_at_camera, quad
from scipy import stats

from relightjax.bake import surface_from_gbuffer
from relightjax.calibrate import card_pixels
from relightjax.estimate import card as card_mod
from relightjax.estimate import diagnostics as dg
from relightjax.estimate import fit_card
from relightjax.geometry import prepare_geometry
from relightjax.irradiance import sun_term
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.reference import shapes

SUN = np.array([-0.55, -0.35, 0.76]) / np.linalg.norm([-0.55, -0.35, 0.76])
TRUE = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(SUN, [3.0, 2.9, 2.7])])
RHO, SS, W, H = 0.8, 3, 192, 144
R95 = float(np.sqrt(stats.chi2.ppf(0.95, 2)))  # 2.4477: the 2-D "2-sigma" region
P1 = float(stats.chi2.cdf(1.0, 2))  # 0.393: the probability of the 1-sigma region in 2-D


def camera(ss=1):
    return look_at_camera([0.1, -1.2, 0.9], [0.0, 0.02, 0.06], W * ss, H * ss, 220.0 * ss,
                          cx=(W * ss - 1) / 2 + 0.3 * ss, cy=(H * ss - 1) / 2 - 0.2 * ss)


def clean_photo(geom):
    """The card model's own photo (uniform sky, no bounce: ``indirect='none'`` is exact), the hard
    sun box-filtered from SS x SS samples per pixel; and a mask of pixels fully on the card."""
    gb_hi = rasterize(geom, camera(SS))
    t = np.asarray(sun_term(surface_from_gbuffer(gb_hi, geom), jnp.asarray(SUN, jnp.float32), geom)).reshape(H * SS, W * SS)
    I = np.asarray(TRUE.ambient)[None, None] + t[..., None] * np.asarray(TRUE.sun_irradiance[0])[None, None]
    valid = np.asarray(gb_hi.valid)[..., None]
    photo = (RHO / np.pi * I * valid).reshape(H, SS, W, SS, 3).mean((1, 3))
    # pixels wholly on one face of the card: a pixel across a crease mixes two cosines, an error of the
    # face's level the model does not have (the fit then sits 0.06 degrees off on the clean photo,
    # 1.5 sigma of the noise below; the model-error floors of the reported sigma are for such errors)
    n = np.asarray(gb_hi.normal).reshape(H, SS, W, SS, 3)
    same = (np.sum(n * n[:, :1, :, :1], -1) > 0.999).all((1, 3))
    on = (np.asarray(gb_hi.part) == 1).reshape(H, SS, W, SS).all((1, 3)) & same
    return photo.astype(np.float32), on


def fit(photo, gb, geom, on, **kw):
    data = card_pixels(photo, gb, [1], albedo=[RHO] * 3, camera=camera(), geom=geom, indirect="none")
    keep = on[np.asarray(data.pixels)[:, 0], np.asarray(data.pixels)[:, 1]]
    data = data.__class__(L=data.L, surf=data.surf, weight=data.weight * jnp.asarray(keep, jnp.float32),
                          albedo=data.albedo, pixels=data.pixels, footprint=data.footprint)
    return fit_card(data, geom, init=TRUE, part_names=["ground", "card"], indirect="none", n_starts=0, **kw)


def mahalanobis(s_est, cov):
    return dg.mahalanobis_deg(s_est, SUN, cov)


@pytest.fixture(scope="module")
def sundial():
    card = shapes.calibration_card_gnomon(0.0, 0.0, size=0.3)
    V, F, P = concat(quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]), (np.asarray(card.vertices), np.asarray(card.faces)))
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, camera())
    photo0, on = clean_photo(geom)
    f = fit(photo0, gb, geom, on)
    return geom, gb, photo0, on, card_mod.card_direction_pieces(f.fit, f.data, geom)


def _linear_draw(p, rng, sigma0, tile_noise=False, face_rel=0.0, ind_rel=0.0):
    """One photo of the card model linearised at ``p``'s sun (the visibility frozen): pixel noise
    (independent, or one value per 4 x 4 tile), each face's level and indirect part off by draws of
    ``face_rel`` / ``ind_rel``, and the edges' measurement of the direction with their reported
    information. Returns the pieces of that photo and the information-weighted estimate's error."""
    J, _ = card_mod.shading_jacobian(p)
    M = p["w"].shape[0]
    sw = np.sqrt(p["w"])
    if tile_noise:
        _, inv = np.unique(dg.tiles_of(p["pixels"], card_mod.CARD_TILE), return_inverse=True)
        eps = rng.standard_normal((3, inv.max() + 1))[:, inv]
    else:
        eps = rng.standard_normal((3, M))
    e = (sigma0 * eps).reshape(-1) * np.tile(sw, 3)
    for f in np.unique(p["face"]):
        on = np.tile(p["face"] == f, 3)
        lvl = np.concatenate([p["rho"][c] / np.pi * sw * (p["X"][c] @ np.array([p["ambient"][c], p["sun"][c]])) for c in range(3)])
        ind = np.concatenate([p["rho"][c] / np.pi * sw * p["ambient"][c] * p["X"][c][:, 0] for c in range(3)])
        e += on * (face_rel * rng.standard_normal() * lvl + ind_rel * rng.standard_normal() * ind)
    q = dict(p)
    k = np.stack([p["rho"][c] / np.pi * np.maximum(sw, 1e-12) for c in range(3)])
    q["y"] = np.stack([p["X"][c] @ np.array([p["ambient"][c], p["sun"][c]]) for c in range(3)]) + e.reshape(3, M) / k
    q["L"] = q["y"] * p["rho"][:, None] / np.pi  # no bounce (indirect='none')
    d = card_mod.direction_covariance(q, face_rel=face_rel, ind_rel=ind_rel)
    A = J.T @ J
    g = J[:, :2].T @ e - A[:2, 2:] @ np.linalg.solve(A[2:, 2:], J[:, 2:].T @ e)  # the profiled score
    mu, V = np.linalg.eigh(d["info_edge"])
    z = sum(V[:, i] * rng.standard_normal() / np.sqrt(mu[i]) for i in range(2) if mu[i] > 1e-9 * max(mu.max(), 1e-30))
    err = d["cov_noise"] @ (g / (d["sigma"] ** 2 * d["deff"]) + d["info_edge"] @ np.asarray(z))
    return d, err


@pytest.mark.parametrize("tile_noise, face_rel, ind_rel", [(False, 0.0, 0.0), (True, 0.0, 0.0),
                                                           (False, card_mod.FACE_REL, card_mod.IND_REL)])
def test_direction_covariance_is_the_estimators(sundial, tile_noise, face_rel, ind_rel):
    """The covariance's construction on the sundial card's linearised model (400 draws): whether the
    noise is independent per pixel or constant over 4 x 4 tiles (the design effect measured from
    the residuals: ~1 and ~16) and with the faces' levels drawn from the model-error prior, the
    information-weighted estimate's Mahalanobis distance under the covariance computed from each
    draw's residuals is a 2-D Gaussian's: inside the 2-sigma (95%) and 1-sigma (39%) regions as
    often, within binomial tolerances (0.2% tails). A design effect left at 1 for tile noise, a
    missing profile of the intensities or a bias term off by 2x fails it."""
    p = sundial[4]
    rng = np.random.default_rng(11)
    level = float(np.median(p["L"][:, p["w"] > 0]))
    n = 400
    m, deffs = [], []
    for _ in range(n):
        d, err = _linear_draw(p, rng, 0.02 * level, tile_noise, face_rel, ind_rel)
        m.append(float(np.sqrt(err @ np.linalg.solve(d["cov"], err))))
        deffs.append(d["deff"])
    m = np.asarray(m)
    k2, k1 = int(np.sum(m <= R95)), int(np.sum(m <= 1.0))
    lo2, hi2 = stats.binom.ppf(0.002, n, 0.95), stats.binom.ppf(0.998, n, 0.95)
    lo1, hi1 = stats.binom.ppf(0.002, n, P1), stats.binom.ppf(0.998, n, P1)
    msg = f"2-sigma {k2}/{n} ({lo2:.0f}..{hi2:.0f}), 1-sigma {k1}/{n} ({lo1:.0f}..{hi1:.0f}), design effect {np.median(deffs):.2f}"
    assert lo2 <= k2 <= hi2 and lo1 <= k1 <= hi1, msg
    if face_rel == 0:  # (the faces' biases are correlated within tiles too: 6.5 measured)
        assert (np.median(deffs) > 10) if tile_noise else (np.median(deffs) < 1.3), msg


def test_reported_sun_sigma_covers_noisy_fits(sundial):
    """24 fits of the sundial card photographed with independent pixel noise (4% of the median card
    value): the true sun lies in the reported 2-sigma region at least as often as 95% allows
    (binomial, 0.2% tail), and the reported 1-sigma is finite and within 20x the median error
    (before: 3.6e5 degrees along the fin's shadow edge on the demo's sunset). The reported sigma
    is conservative here (measured: 1.06 degrees, 10.5x the median error of 0.10): its model-error
    floors are for a real photo's indirect light and this photo is the model's own. Without them
    it would not do either: the fit's soft shadow edge pulls it 0.04 degrees off on the clean photo
    (0.08 on average with this noise and the Cauchy reweighting), which the noise part alone, 0.04
    degrees along that axis, does not cover (8 draws: 0.04 to 0.14 degrees along it)."""
    geom, gb, photo0, on, _ = sundial
    level = float(np.median(photo0[on]))
    rng = np.random.default_rng(7)
    n = 24
    m, std, errs = [], [], []
    for _ in range(n):
        f = fit(photo0 + rng.normal(0.0, 0.04 * level, photo0.shape).astype(np.float32), gb, geom, on)
        assert f.diagnostics["identifiable"]
        m.append(mahalanobis(f.sun_direction, np.asarray(f.diagnostics["sun_covariance_tangent"])))
        std.append(f.diagnostics["sun_std_deg"])
        errs.append(float(np.degrees(np.arccos(np.clip(f.sun_direction @ SUN, -1, 1)))))
    k2 = int(np.sum(np.asarray(m) <= R95))
    msg = f"2-sigma {k2}/{n}; errors median {np.median(errs):.3f} deg, sigma median {np.median(std):.3f}, max {max(std):.3f}"
    assert k2 >= stats.binom.ppf(0.002, n, 0.95), msg
    assert np.isfinite(std).all() and np.median(std) < 20 * np.median(errs), msg


def test_flat_card_is_reported_not_identifiable():
    """A flat white square and no occluder: every sun at the same angle from its normal gives the
    same photo (a cone of suns) once the intensities are free. The fit must say so - not return a
    point with a small sigma."""
    V, F, P = concat(quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]),
                     quad([[-0.15, -0.15, 0.002], [0.15, -0.15, 0.002], [0.15, 0.15, 0.002], [-0.15, 0.15, 0.002]]))
    geom = prepare_geometry(V, F, P)
    gb = rasterize(geom, camera())
    photo, on = clean_photo(geom)
    photo = photo + np.random.default_rng(3).normal(0.0, 0.01 * float(np.median(photo[on])), photo.shape).astype(np.float32)
    f = fit(photo, gb, geom, on)
    d = f.diagnostics
    assert not d["identifiable"], d["sun_axes_std_deg"]
    assert d["sun_std_deg"] > dg.FAMILY_DEG and "family_direction" in d or "alternative_suns" in d
