"""The card light fit on a photo from an independent renderer: the bundled demo is a Mitsuba 3
render (experiments/make_demo_scene.py: path tracing to depth 6 at 256 spp, box pixel filter, the
sun a disc of 0.53 degrees, a uniform sky, the ground's and the wall's bounce light) with its true
lighting in scene.yaml - not a photo made with our own card model, so the fit meets the penumbra,
the interreflections and the pixel filter of another renderer.

The photo is area-averaged to half size (scene.resized_scene, 666 card pixels): a quarter of the
fit's pixels and of its indirect-light gather. Measured with the code of this commit (the fit of
``relightjax fit``, pipeline.estimate_lighting): at 640x480 the sun is 0.093 degrees from the
truth, ambient +8.0/+6.4/+4.3%, sun RGB -2.2/-2.1/-2.1%; at 320x240 0.234 degrees, ambient
+12.8/+9.6/+5.7%, sun RGB -3.8/-3.5/-3.2%; at 213x160 (290 pixels) 0.204 degrees, ambient
+25/+20/+13%. The paper's model (no bounce light) is 2.18 degrees off at full size
(docs/calibration.md). The bounds below are the half-size figures with a margin of half again (a
regression has to cost more than that). The ambient comes out high, the more so the fewer pixels
the card spans: outline and crease pixels mix the card with what lies behind it
(docs/calibration.md: dropping them at full size gives 4.6% instead of 7.5%), so it is bounded
above more loosely than below.
"""

import numpy as np
import pytest

from relightjax.demo import demo_scene_path
from relightjax.pipeline import estimate_lighting
from relightjax.scene import load_scene, resized_scene

SUN_BOUND_DEG = 0.35  # measured 0.234 at 320x240 (0.093 at full size)
SUN_RGB_REL = 0.06  # measured -3.8 .. -3.2%
AMBIENT_REL = (-0.03, 0.20)  # measured +5.7 .. +12.8%: mixed outline and crease pixels read as sky


def angle_deg(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.fixture(scope="module")
def demo_fit():
    scene = load_scene(demo_scene_path())
    half = resized_scene(scene, scene.camera.width // 2, scene.camera.height // 2)
    lighting, info = estimate_lighting(half, "fit")
    return scene.lighting, lighting, info


def test_fit_recovers_the_mitsuba_sun_direction(demo_fit):
    true, fit, info = demo_fit
    assert info["source"] == "card" and info["card_pixels"] > 500
    err = angle_deg(fit.sun_direction[0], true.sun_direction[0])
    assert err < SUN_BOUND_DEG, err


def test_fit_recovers_the_mitsuba_sun_and_sky_rgb(demo_fit):
    true, fit, _ = demo_fit
    sun_rel = np.asarray(fit.sun_irradiance[0]) / np.asarray(true.sun_irradiance[0]) - 1
    amb_rel = np.asarray(fit.ambient) / np.asarray(true.ambient) - 1
    assert np.all(np.abs(sun_rel) < SUN_RGB_REL), sun_rel
    assert np.all((amb_rel > AMBIENT_REL[0]) & (amb_rel < AMBIENT_REL[1])), amb_rel
