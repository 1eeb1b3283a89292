"""Light estimation beyond the card (relightjax.estimate): the sun from the scene's own shadows,
from time and place, honest uncertainties and faces no lighting explains."""

import datetime as dt
import math
import os

import numpy as np
import pytest

from relightjax.bake import BakeOptions, bake
from relightjax.estimate import diagnostics as dg
from relightjax.estimate import fit_scene_lighting, sunpos
from relightjax.geometry import prepare_geometry
from relightjax.lights import Lighting
from relightjax.raster import rasterize
from relightjax.relight import Relighter
from scenes import box, concat, look_at_camera, quad

SUN = np.array([0.45, -0.35, 0.82]) / np.linalg.norm([0.45, -0.35, 0.82])
TRUE = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(SUN, [3.0, 2.9, 2.7])])
ALBEDO = {0: [0.35, 0.3, 0.25], 1: [0.6, 0.55, 0.5], 2: [0.3, 0.4, 0.6]}
W, H, SS = 200, 150, 2


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def render(geom, cam_fn, lighting, texture=0.15, seed=0):
    """Our own model's photo: albedo per part x a log-normal per-sample texture x (ambient sky +
    hard sun), box-filtered from SS x SS samples per pixel (a camera integrates the shadow edge)."""
    gb_hi = rasterize(geom, cam_fn(SS))
    I = np.asarray(bake(gb_hi, geom, lighting, BakeOptions(sun_samples=1, sky_samples=64)).irradiance)
    part = np.asarray(gb_hi.part)
    rho = np.zeros(part.shape + (3,))
    for p, a in ALBEDO.items():
        rho[part == p] = a
    tex = np.exp(texture * np.random.default_rng(seed).standard_normal(part.shape))[..., None]
    img = rho * tex * I / np.pi
    return img.reshape(H, SS, W, SS, 3).mean((1, 3)).astype(np.float32), rasterize(geom, cam_fn(1))


def yard():
    """Ground, a tall box and a low box: cast shadows on the ground and on the low box."""
    V, F, P = concat(quad([[-6, -6, 0], [6, -6, 0], [6, 6, 0], [-6, 6, 0]]), box([-0.6, 0.2, 0], [0.2, 1.0, 1.4]),
                     box([0.6, -0.9, 0], [1.4, -0.3, 0.5]))
    return prepare_geometry(V, F, P)


def yard_camera(ss=1):
    return look_at_camera([1.5, -4.5, 3.6], [0.0, 0.2, 0.3], W * ss, H * ss, 210.0 * ss,
                          cx=(W * ss - 1) / 2 + 0.2 * ss, cy=(H * ss - 1) / 2 - 0.1 * ss)


@pytest.fixture(scope="module")
def yard_photo():
    geom = yard()
    photo, gb = render(geom, yard_camera, TRUE)
    return geom, photo, gb


# ----------------------------------------------------------------------------------- cardless
def test_cardless_recovers_sun_and_ratio_with_albedo_unknown(yard_photo):
    geom, photo, gb = yard_photo
    fit = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid))
    # a ground pixel (~2.7 cm) is ~0.75 degrees of sun motion for the tall box's shadow tip
    # (1.4 m high, elevation 55 degrees): the direction to within a pixel, from pixel centres
    assert angle_deg(fit.sun_direction, SUN) < 0.75
    ratio_true = np.asarray(TRUE.sun_irradiance[0]) / np.asarray(TRUE.ambient)
    np.testing.assert_allclose(fit.ratio, ratio_true, rtol=0.05)
    d = fit.diagnostics
    assert not fit.scale_known and "assumed" in fit.scale_from and d["identifiable"]
    # the ratio's sigma: its pairs' bootstrap and the model-error floor (12%), no more than 20%
    assert 0 < d["sun_std_deg"] < 2.0 and all(0.11 * r < s < 0.2 * r for s, r in zip(d["ratio_std"], ratio_true))
    assert all(0 < s < 0.05 * r for s, r in zip(d["ratio_std_bootstrap"], ratio_true))
    # a known albedo (the ground's) fixes the absolute scale and the colour
    known = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid), known_albedo={0: ALBEDO[0]},
                               sun=fit.sun_direction)
    assert known.scale_known
    np.testing.assert_allclose(np.asarray(known.lighting.ambient), np.asarray(TRUE.ambient), rtol=0.05)
    np.testing.assert_allclose(np.asarray(known.lighting.sun_irradiance[0]), np.asarray(TRUE.sun_irradiance[0]),
                               rtol=0.06)


def test_relighting_does_not_need_the_absolute_scale(yard_photo):
    """L_r = L_o I_r / I_o is homogeneous of degree 0 in (I_o, I_r): the fitted original at an
    unknown per-channel scale k and a target given relative to it (the same k) relight exactly
    like the true ones."""
    geom, photo, gb = yard_photo
    target = Lighting.create(ambient=[0.5, 0.5, 0.6], suns=[([-0.5, -0.35, 0.43], [2.5, 2.4, 2.2])])
    k = np.array([0.37, 0.52, 0.81])  # the unknown scale (and colour) of a cardless fit

    def scaled(lt):
        return Lighting.create(ambient=np.asarray(lt.ambient) * k,
                               suns=[(lt.sun_direction[0], np.asarray(lt.sun_irradiance[0]) * k)])

    opts = BakeOptions(sun_samples=4)
    a = Relighter.build(photo, gb, geom, bake(gb, geom, TRUE, opts))(target)
    b = Relighter.build(photo, gb, geom, bake(gb, geom, scaled(TRUE), opts))(scaled(target))
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=2e-5, atol=1e-7)
    # a target not given relative to the fit (the scale mismatched) is off by exactly k
    c = Relighter.build(photo, gb, geom, bake(gb, geom, scaled(TRUE), opts))(target)
    valid = np.asarray(gb.valid)
    np.testing.assert_allclose(np.asarray(c)[valid] * k, np.asarray(a)[valid], rtol=2e-5, atol=1e-7)


def test_one_straight_shadow_edge_leaves_a_family_of_suns():
    """A long wall's top edge casts one straight shadow line: a sun moving so that s_y / s_z stays
    fixed keeps it in place, so the sun is reported not identifiable, along that family."""
    V, F, P = concat(quad([[-80, -80, 0], [80, -80, 0], [80, 80, 0], [-80, 80, 0]]), box([-80, 1.0, 0], [80, 1.2, 1.0]))
    geom = prepare_geometry(V, F, P)
    s_true = np.array([0.25, 0.5, 0.8]) / np.linalg.norm([0.25, 0.5, 0.8])
    lt = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(s_true, [3.0, 2.9, 2.7])])

    def cam(ss=1):
        return look_at_camera([0.0, -3.0, 2.5], [0.0, 0.8, 0.0], W * ss, H * ss, 160.0 * ss)

    photo, gb = render(geom, cam, lt)
    fit = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid))
    d = fit.diagnostics
    s = fit.sun_direction
    assert abs(s[1] / s[2] - s_true[1] / s_true[2]) < 0.02  # on the family
    assert not d["identifiable"] and "family" in d["reason"]
    ex = np.array([1.0, 0, 0])
    tangent = ex - (ex @ s) * s  # d/ds_x of normalize(s_x, a, b) with (a, b) fixed
    tangent /= np.linalg.norm(tangent)
    assert abs(np.dot(d["family_direction"], tangent)) > 0.95


def test_identifiability_of_a_covariance():
    s = np.array([0.0, 0.0, 1.0])
    _, e1, e2 = dg.chart_basis(s)
    u = np.array([1.0, 2.0]) / math.sqrt(5)  # tangent-plane coordinates
    cov = math.radians(30) ** 2 * np.outer(u, u) + math.radians(0.2) ** 2 * np.eye(2)
    out = dg.identifiability(cov, s)
    fam = u[0] * e1 + u[1] * e2
    assert not out["identifiable"] and abs(np.dot(out["family_direction"], fam)) > 0.999
    assert dg.identifiability(math.radians(0.3) ** 2 * np.eye(2), s)["identifiable"]


def test_sandwich_covariance_counts_correlated_errors():
    """Residuals shared by a whole cluster (texture, model misfit) carry less information than
    independent ones: the cluster-robust covariance of a mean is the variance of the cluster sums."""
    rng = np.random.default_rng(0)
    n_c, per = 400, 25
    cl = np.repeat(np.arange(n_c), per)
    var = []
    for _ in range(2):
        r = rng.normal(0, 1, n_c)[cl] + 0.1 * rng.normal(0, 1, n_c * per)  # mostly shared per cluster
        J = np.ones((len(r), 1))
        sw, classic = dg.sandwich_covariance(J, r - r.mean(), cl)
        var.append((sw[0, 0], classic[0, 0]))
    for sw, classic in var:
        # the truth: var(mean) = (1 + 0.01 / per) / n_c = 2.5e-3; the classic formula ~1 / (n_c per)
        assert 0.8 * 2.5e-3 < sw < 1.25 * 2.5e-3
        assert classic < 0.2 * sw


# ----------------------------------------------------------------------------------- sun position
def test_spa_reference_case_and_world_frame():
    """The NREL SPA report's example (Reda & Andreas 2003, table A4.1): 2003-10-17 12:30:30 at
    UTC-7, 39.742476 N 105.1786 W, 1830.14 m, 820 mbar, 11 C, delta T 67 s: topocentric zenith
    50.11162 deg (refraction-corrected), azimuth 194.34024 deg."""
    t = dt.datetime(2003, 10, 17, 12, 30, 30, tzinfo=dt.timezone(dt.timedelta(hours=-7)))
    el, az = sunpos.solar_position(t, 39.742476, -105.1786, altitude=1830.14, pressure=82000, temperature=11,
                                   delta_t=67)
    assert abs((90 - el) - 50.11162) < 2e-4 and abs(az - 194.34024) < 2e-4
    d = sunpos.sun_direction(el, az, north=(0, 1, 0), up=(0, 0, 1))  # east = +x
    el_r, az_r = math.radians(el), math.radians(az)
    expect = [math.cos(el_r) * math.sin(az_r), math.cos(el_r) * math.cos(az_r), math.sin(el_r)]
    np.testing.assert_allclose(d, expect, atol=1e-12)
    # another world frame: north = -x, up = +y; then east = north x up = -z
    d2 = sunpos.sun_direction(el, az, north=(-1, 0, 0), up=(0, 1, 0))
    np.testing.assert_allclose(d2, [-expect[1], expect[2], -expect[0]], atol=1e-12)
    # a non-orthogonal north is projected onto the horizon
    np.testing.assert_allclose(sunpos.sun_direction(el, az, north=(0, 1, 0.3), up=(0, 0, 1)), d, atol=1e-12)
    # the equinox noon sun at the equator is within 2 degrees of the zenith
    eq = dt.datetime(2024, 3, 20, 12, 7, tzinfo=dt.timezone.utc)
    assert sunpos.solar_position(eq, 0.0, 0.0)[0] > 88.0


def test_exif_time_and_gps(tmp_path):
    from PIL import Image

    img = Image.new("RGB", (8, 8), (128, 128, 128))
    ex = Image.Exif()
    ex[0x8769] = {0x9003: "2024:06:21 14:30:00", 0x9011: "+02:00"}
    ex[0x8825] = {1: "N", 2: (55.0, 40.0, 36.0), 3: "E", 4: (12.0, 34.0, 12.0)}
    p = tmp_path / "a.jpg"
    img.save(p, exif=ex)
    got = sunpos.exif_capture(p)
    assert got["time"] == dt.datetime(2024, 6, 21, 12, 30, tzinfo=dt.timezone.utc)
    assert abs(got["latitude"] - (55 + 40 / 60 + 36 / 3600)) < 1e-9 and abs(got["longitude"] - (12 + 34 / 60 + 12 / 3600)) < 1e-9
    # no offset: the GPS UTC stamps are used; a local time without a zone alone is not
    ex2 = Image.Exif()
    ex2[0x8769] = {0x9003: "2024:06:21 14:30:00"}
    ex2[0x8825] = {1: "S", 2: (33.0, 51.0, 0.0), 3: "W", 4: (70.0, 40.0, 0.0), 7: (18.0, 5.0, 30.0),
                   29: "2024:06:21"}
    img.save(tmp_path / "b.jpg", exif=ex2)
    got = sunpos.exif_capture(tmp_path / "b.jpg")
    assert got["time"] == dt.datetime(2024, 6, 21, 18, 5, 30, tzinfo=dt.timezone.utc)
    assert got["latitude"] < 0 and got["longitude"] < 0
    ex3 = Image.Exif()
    ex3[0x8769] = {0x9003: "2024:06:21 14:30:00"}
    img.save(tmp_path / "c.jpg", exif=ex3)
    assert sunpos.exif_capture(tmp_path / "c.jpg")["time"] is None


def test_known_sun_fixes_the_direction(yard_photo):
    geom, photo, gb = yard_photo
    fit = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid), sun=SUN)
    assert fit.diagnostics["sun_from"] == "given (fixed)"
    np.testing.assert_allclose(fit.sun_direction, SUN, atol=1e-12)
    np.testing.assert_allclose(fit.ratio, np.asarray(TRUE.sun_irradiance[0]) / np.asarray(TRUE.ambient), rtol=0.05)
    # a prior 3 degrees off: 0.01 degrees wide it wins over the shadows (which place the sun to a
    # few tenths of a degree here), 10 degrees wide the shadows win
    off = SUN + math.tan(math.radians(3.0)) * dg.chart_basis(SUN)[1]
    off /= np.linalg.norm(off)
    narrow = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid), sun=off, sun_std_deg=0.01)
    assert angle_deg(narrow.sun_direction, off) < 0.1 and "prior" in narrow.diagnostics["sun_from"]
    wide = fit_scene_lighting(photo, gb, geom, usable=np.asarray(gb.valid), sun=off, sun_std_deg=10.0)
    assert angle_deg(wide.sun_direction, SUN) < 0.75


# ----------------------------------------------------------------------------------- the card
def test_black_card_face_is_found_excluded_and_named():
    """The gnomon card on a ground; one face reads black in the photo. The plain fit explains it by
    an ambient near zero; fit_card names the face, drops it and recovers the lighting."""
    from relightjax.calibrate import card_pixels, crude_estimate, fit_lighting
    from relightjax.estimate import fit_card
    from relightjax.reference import shapes

    card = shapes.calibration_card_gnomon(0.0, 0.0, size=0.3)
    V, F, P = concat(quad([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]), (np.asarray(card.vertices), np.asarray(card.faces)))
    geom = prepare_geometry(V, F, P)
    s = np.array([-0.55, -0.35, 0.76]) / np.linalg.norm([-0.55, -0.35, 0.76])
    lt = Lighting.create(ambient=[0.6, 0.7, 0.9], suns=[(s, [3.0, 2.9, 2.7])])

    def cam(ss=1):
        return look_at_camera([0.1, -1.2, 0.9], [0.0, 0.02, 0.06], 192 * ss, 144 * ss, 220.0 * ss)

    gb_hi = rasterize(geom, cam(2))
    I = np.asarray(bake(gb_hi, geom, lt, BakeOptions(sun_samples=1)).irradiance)
    photo = (0.8 / np.pi * I).reshape(144, 2, 192, 2, 3).mean((1, 3)).astype(np.float32)
    gb = rasterize(geom, cam())
    data = card_pixels(photo, gb, [1], albedo=[0.8] * 3, camera=cam(), geom=geom, indirect="none")
    face, names = dg.card_faces(data, geom, ["ground", "card"])
    sizes = np.bincount(face)
    big = int(np.argmax(sizes))
    pix = np.asarray(data.pixels)[face == big]
    photo[pix[:, 0], pix[:, 1]] *= 0.02
    data = card_pixels(photo, gb, [1], albedo=[0.8] * 3, camera=cam(), geom=geom, indirect="none")
    crude = crude_estimate(data, geom)
    plain = fit_lighting(data, geom, init=crude.lighting, indirect="none", n_starts=1)
    assert np.all(np.asarray(plain.lighting.ambient) < 0.5 * np.asarray(lt.ambient))  # the failure mode
    fit = fit_card(data, geom, init=crude.lighting, part_names=["ground", "card"], indirect="none", n_starts=1)
    d = fit.diagnostics
    assert d["excluded_faces"] == [names[big]] and d["excluded_face_count"] == 1
    np.testing.assert_allclose(np.asarray(fit.lighting.ambient), np.asarray(lt.ambient), rtol=0.08)
    # the fin's shadow on the remaining faces still places the sun, and the answer says how well
    err = angle_deg(fit.sun_direction, s)
    assert err < 2.5 and err < 2.5 * d["sun_std_deg"] and all(x > 0 for x in d["ambient_std"])


# ----------------------------------------------------------------------------------- the capture key, CLI
def _demo_copy(tmp_path, extra: str = "") -> str:
    import shutil

    from relightjax.demo import demo_scene_path

    src = os.path.dirname(demo_scene_path())
    for f in ("scene.glb", "photo.exr"):
        shutil.copy(os.path.join(src, f), tmp_path / f)
    text = open(os.path.join(src, "scene.yaml")).read()
    (tmp_path / "scene.yaml").write_text(text + extra)
    return str(tmp_path / "scene.yaml")


def _time_for_elevation(el_deg, lat, lon, day="2024-06-21"):
    """The afternoon UTC second at which the SPA puts the sun at ``el_deg`` (a search with pvlib)."""
    import pandas as pd
    import pvlib

    t = pd.date_range(f"{day} 12:00", f"{day} 23:59:59", freq="1s", tz="UTC")
    sp = pvlib.solarposition.get_solarposition(t, lat, lon, method="nrel_numpy")
    after = sp["apparent_elevation"].values
    i = int(np.argmax(after < el_deg))  # first second below it after local noon
    return t[i].to_pydatetime(), float(sp["azimuth"].values[i])


def test_capture_block_fixes_the_sun_and_the_card_fits_intensities(tmp_path):
    """The demo's card photo with a capture block whose time and place put the sun where Mitsuba
    had it: the direction is the SPA's (exactly: no fit) and the intensities come out within 5%."""
    from relightjax.pipeline import estimate_lighting
    from relightjax.scene import load_scene

    s_true = np.array([-0.5492863912359816, -0.34954588533198816, 0.7590139224351744])
    el = math.degrees(math.asin(s_true[2]))
    t, az = _time_for_elevation(el, 55.68, 12.57)
    # north chosen so that this azimuth points along the true sun's horizontal direction
    phi = math.atan2(s_true[1], s_true[0]) + math.radians(az)  # north x up = east: horizontal angle = phi - az
    north = [math.cos(phi), math.sin(phi), 0.0]
    path = _demo_copy(tmp_path, f"capture:\n  time: {t.strftime('%Y-%m-%dT%H:%M:%SZ')}\n  latitude: 55.68\n"
                                f"  longitude: 12.57\n  north: {north}\n  up: [0, 0, 1]\n")
    scene = load_scene(path)
    assert scene.capture["time"].tzinfo is not None and scene.capture["latitude"] == 55.68
    lt, info = estimate_lighting(scene)
    d = np.asarray(lt.sun_direction[0], float)
    assert info["sun_from"] == "given (fixed)" and info["sun_position"]["method"].startswith("pvlib")
    assert angle_deg(d, s_true) < 0.01
    # the target for a known sun: intensities within 5% (measured 3.2%, 3.2%, 3.1%)
    np.testing.assert_allclose(np.asarray(lt.sun_irradiance[0]), scene.lighting.sun_irradiance[0], rtol=0.05)
    # the ambient is not within 5%: measured +13%, +11%, +7% (the full card fit: +8%, +6%, +4%)
    np.testing.assert_allclose(np.asarray(lt.ambient), scene.lighting.ambient, rtol=0.15)


@pytest.mark.parametrize("extra,argv,needle", [
    ("capture:\n  time: '2024-06-21T12:00:00'\n", [], "capture.time"),
    ("capture:\n  lat: 55.0\n", [], "capture"),
    ("capture:\n  latitude: 95.0\n", [], "capture.latitude"),
    ("capture:\n  north: [0, 0, 1]\n", [], "capture.north"),
    ("", ["--time", "2024-06-21 12:00"], "--time"),
    ("", ["--north", "1,0"], "--north"),
    ("", ["--time", "2024-06-21T01:00:00Z", "--latitude", "55.7", "--longitude", "12.6"], "below the horizon"),
    ("", ["--source", "card", "--sun-std-deg", "-1"], "--sun-std-deg"),
])
def test_fit_bad_capture_one_sentence_exit_2_no_output(tmp_path, capfd, extra, argv, needle):
    from relightjax.cli import main

    path = _demo_copy(tmp_path, extra)
    out = tmp_path / "out.yaml"
    capfd.readouterr()
    rc = main(["fit", path, "-o", str(out), *argv])
    _, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err and needle in lines[0], err
    assert not out.exists()
