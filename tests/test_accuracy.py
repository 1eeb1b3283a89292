"""A tiny version of the accuracy experiment (experiments/accuracy.py): relighting Mitsuba-rendered
scenes against Mitsuba's own render of each target, so a regression in accuracy fails CI.

80x60 pixels, 16 spp, Mitsuba's ``scalar_rgb`` variant (no LLVM needed), the courtyard (sun and
sky; with the gap diagnostics) and the room (two lamps, strong interreflection). Thresholds are the numbers measured at
this size (2026-12-14, stated next to each) minus a margin; at 16 spp Monte Carlo noise is a
large part of the error (the room's noise floor - two renders of the same image - is 18.9 dB),
so these are regression bounds, not the accuracy claims of docs/accuracy.md (640x480, 256 spp).
"""

from __future__ import annotations

import pytest

pytest.importorskip("mitsuba")
pytest.importorskip("OpenImageIO")

from relightjax.reference import accuracy as acc  # noqa: E402

TINY = {"resolution": [80, 60], "spp": 16, "white_spp": 16, "aux_spp": 16, "variant": "scalar_rgb",
        "max_depth": -1, "bake": {"sun_samples": 16},
        "scenes": {"courtyard": {"vertex": {"min_level": 4, "max_level": 6}, "diagnostics": {"enabled": True}},
                   "room": {"vertex": {"min_level": 2, "max_level": 4}}}}

# measured at TINY (scalar_rgb): PSNR (dB) of ours, the oracle ratio, the per-vertex variant and
# the unrelit photo against Mitsuba's ground truth
MEASURED = {
    ("courtyard", "sun_moved"): {"ours": 24.32, "oracle": 25.69, "vertex": 22.02, "photo": 13.20},
    ("courtyard", "sun_low"): {"ours": 28.51, "oracle": 30.49, "vertex": 27.96, "photo": 14.75},
    ("courtyard", "overcast"): {"ours": 24.09, "oracle": 24.61, "vertex": 23.81, "photo": 19.02},
    ("room", "lamp_moved"): {"ours": 18.91, "oracle": 18.96, "vertex": 18.83, "photo": 14.13},
    ("room", "one_off_warm"): {"ours": 23.48, "oracle": 23.53, "vertex": 23.32, "photo": 11.59},
}
PSNR_MARGIN = 1.5  # dB below the measured value (e.g. measured 24.32 dB -> threshold 22.82 dB)
GAP_MARGIN = 1.0   # dB: ours - oracle may fall this much below its measured value


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    cfg = acc.load_config(None, dict(TINY, out_dir=str(tmp_path_factory.mktemp("accuracy"))))
    return acc.run(cfg, log=None, keep_images=False)


def _m(report, scene, target):
    return report["scenes"][scene]["targets"][target]


@pytest.mark.parametrize("scene,target", sorted(MEASURED))
def test_psnr_ours_and_per_vertex(report, scene, target):
    m, ref = _m(report, scene, target), MEASURED[(scene, target)]
    assert m["ours"]["psnr"] >= ref["ours"] - PSNR_MARGIN, m["ours"]
    assert m["vertex"]["psnr"] >= ref["vertex"] - PSNR_MARGIN, m["vertex"]
    # relighting must beat leaving the photo as it is by a wide margin (measured: >= 4.8 dB)
    assert m["ours"]["psnr"] >= m["photo"]["psnr"] + 3.5


@pytest.mark.parametrize("scene,target", sorted(MEASURED))
def test_gap_to_the_oracle(report, scene, target):
    """ours - oracle is our implementation's error (measured -1.98 .. -0.05 dB here; mostly pixel
    footprints at silhouettes of an 80x60 image, and the target sun's hard shadow)."""
    m, ref = _m(report, scene, target), MEASURED[(scene, target)]
    assert m["ours"]["psnr"] - m["oracle"]["psnr"] >= ref["ours"] - ref["oracle"] - GAP_MARGIN


def test_other_metrics(report):
    # measured: SSIM ours 0.43 / 0.59 (room, noise-bound) and 0.77 .. 0.85 (courtyard); mean
    # CIEDE2000 3.1 .. 8.2; relative L1 0.12 .. 0.36
    for (scene, target) in MEASURED:
        m = _m(report, scene, target)["ours"]
        assert m["ssim"] >= (0.35 if scene == "room" else 0.70), (scene, target, m)
        assert m["de2000"] <= 9.5, (scene, target, m)
        assert m["rel_l1"] <= 0.45, (scene, target, m)


def test_the_gap_is_pixel_footprint(report):
    """Baking both lightings on 2x2 sub-pixels (ratio of pixel averages, as Mitsuba's pixels
    average their area) closes most of the gap; soft target shadows barely matter. Measured at
    TINY before the bake's footprint of shadow-edge pixels (BakeOptions.footprint): sun_moved
    ours 24.32 -> soft 24.36 -> soft 2x2 25.48 (oracle 25.69); sun_low 28.51 -> 28.51 -> 30.06
    (oracle 30.49). With it ours is 25.25 on sun_moved: the original lighting's shadow edges
    were most of that gap, the target's (still sampled at pixel centres) the rest."""
    for target in ("sun_moved", "sun_low"):
        m = _m(report, "courtyard", target)
        d = m["diagnostics"]
        assert d["ours_ss_soft"]["psnr"] >= m["ours"]["psnr"] - 0.1, (target, d)
        assert m["ours"]["psnr"] >= {"sun_moved": 24.32, "sun_low": 28.51}[target] + 0.4, (target, m["ours"])
        assert abs(d["ours_soft"]["psnr"] - m["ours"]["psnr"]) < 0.3, (target, d)
        assert d["ours_ss_soft"]["psnr"] >= m["oracle"]["psnr"] - 0.8, (target, d)


def test_direct_only_world_is_nearly_exact_for_the_oracle(report):
    """Without interreflection Mitsuba's direct light and sky map make the ratio exact up to noise
    and pixel footprints (measured oracle_sky 32.5 .. 43.0 dB): checks the white renders, the
    direct renders and the oracle's units, and that the error of the full world is interreflection."""
    for (scene, target) in MEASURED:
        dw = _m(report, scene, target)["direct_world"]
        assert dw["oracle_sky"]["psnr"] >= 30.0, (scene, target, dw["oracle_sky"])
        assert dw["oracle_sky"]["psnr"] >= _m(report, scene, target)["oracle_sky"]["psnr"] + 8.0


def test_room_is_closed_and_camera_verified(report):
    r = report["scenes"]["room"]
    assert r["geometry_pixels"] == 80 * 60  # every pixel sees a wall, floor or furniture
    cam = r["reference"]["verify_camera"]
    assert cam["median_px"] < 0.5 and max(map(abs, cam["mean_offset_px"])) < 0.1
