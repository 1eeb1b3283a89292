"""The Fig. 3 panel marks the ratio pixels its colour bar cannot show."""

import numpy as np

from relightjax.figures import ratio_figure, ratio_scale


def _ratio_world(peak):
    rng = np.random.default_rng(0)
    H, W = 60, 80
    valid = np.ones((H, W), bool)
    valid[:, :8] = False  # background
    ratio = np.exp(rng.normal(0.0, 0.2, (H, W, 1))).repeat(3, -1).astype(np.float32)
    ratio[20:24, 40:44] = peak  # a bright spot: 16 of 4,320 pixels (0.4%), beyond the 99th percentile
    return ratio, valid


def test_scale_reports_the_true_maximum_and_the_saturated_share():
    ratio, valid = _ratio_world(8.6)
    sc = ratio_scale(ratio[..., 0], valid)
    assert sc["hi"] < 2.0 and sc["max"] == np.float32(8.6)
    assert sc["extend"] == "both" and 0.0 < sc["over"] <= 0.011 and 0.0 < sc["under"] <= 0.011


def test_saturated_pixels_are_marked_in_the_panel(tmp_path):
    import matplotlib.image as mpimg

    ratio, valid = _ratio_world(8.6)
    img = np.full(ratio.shape, 0.3, np.float32)
    ratio_figure(str(tmp_path / "fig3.png"), img, img, img * ratio, ratio, img * ratio, valid, title="t")
    png = mpimg.imread(str(tmp_path / "fig3.png"))[..., :3]
    cyan = (png[..., 0] < 0.1) & (png[..., 1] > 0.8) & (png[..., 2] > 0.9)  # OVER_COLOUR 00e5ff
    # the 4x4 spot shows in cyan (upscaled by the figure's dpi), and the bar's arrow too
    assert cyan.sum() >= 16
    # a ratio whose every pixel fits the bar's range: nothing cyan
    flat = np.ones_like(ratio)
    ratio_figure(str(tmp_path / "flat.png"), img, img, img, flat, img, valid)
    png = mpimg.imread(str(tmp_path / "flat.png"))[..., :3]
    assert not ((png[..., 0] < 0.1) & (png[..., 1] > 0.8) & (png[..., 2] > 0.9)).any()
    assert ratio_scale(flat[..., 0], valid)["extend"] == "neither"
