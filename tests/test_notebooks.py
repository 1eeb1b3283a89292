"""The notebooks in docs/notebooks run from top to bottom (CI executes them on the bundled scene).

The walk-through honours ``RELIGHTJAX_NB_SCALE`` (camera and photo downscaled); CI runs it at
0.25 (160x120 pixels), where it measured 36.97 dB against Mitsuba's ``sun_moved`` render (39.77 dB
at full size; the unchanged photo scores 22.6 dB).
"""

import glob
import os
import re

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "docs", "notebooks", "*.ipynb")))
NB_SCALE = "0.25"
# sun_moved PSNR vs Mitsuba at NB_SCALE: measured 36.97 dB; a broken ratio, bake or resize of the
# ground truth falls far below (the photo left as it is: 22.6 dB)
WALKTHROUGH_MIN_PSNR_DB = 34.0
# calibrate_photo.ipynb: the camera calibrated at full size on the mesh's edges (measured 0.045 px
# vertex RMS vs the true camera; 0.32 px from the markers alone), then sun_moved relit at NB_SCALE
# with a light bake (measured 26.35 dB vs Mitsuba; the photo left as it is: 13.7 dB)
CALIBRATE_MAX_VERTEX_PX = 0.15
CALIBRATE_MIN_PSNR_DB = 24.0
# crude_vs_fitted.ipynb, at full size (at 0.25 the card is too small for the fit: 9 deg off; at 0.5
# the fit alone took 43 s of the notebook's 83 s, beside a suite run, so a smaller image saves
# little): measured sun error crude 1.60 deg, fit 0.09 deg; sun_moved PSNR vs Mitsuba relit with
# the true / fitted / crude original lighting 40.15 / 39.84 / 29.37 dB (photo 22.48)
CVF_FIT_MAX_DEG = 0.5
CVF_FIT_BELOW_TRUE_DB = 1.0   # the fitted lighting relights within this of the true lighting
CVF_FIT_OVER_CRUDE_DB = 5.0   # and this far above the crude estimate


def _streams(nb):
    return "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                   if o.get("output_type") == "stream")


def test_walkthrough_is_listed():
    assert "relight_walkthrough.ipynb" in {os.path.basename(p) for p in NOTEBOOKS}
    assert "calibrate_photo.ipynb" in {os.path.basename(p) for p in NOTEBOOKS}


@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_executes(path, tmp_path, monkeypatch):
    monkeypatch.setenv("RELIGHTJAX_NB_SCALE", NB_SCALE)  # the kernel inherits the environment
    # the checkout's test data, also when relightjax is installed non-editable (as CI does)
    monkeypatch.setenv("RELIGHTJAX_REPO", os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    text = _streams(nb)
    assert "PSNR" in text
    if os.path.basename(path) == "relight_walkthrough.ipynb":
        assert f"scale {float(NB_SCALE)}: 160x120 pixels" in text
        m = re.search(r"PSNR vs Mitsuba \(sun_moved\): ([0-9.]+) dB", text)
        assert m, text
        assert float(m.group(1)) > WALKTHROUGH_MIN_PSNR_DB
    if os.path.basename(path) == "calibrate_photo.ipynb":
        assert f"scale {float(NB_SCALE)}: 256x192 pixels" in text
        assert "refined on the mesh's edges" in text
        m = re.search(r"vertex reprojection vs the true camera: ([0-9.]+) px RMS", text)
        assert m and float(m.group(1)) < CALIBRATE_MAX_VERTEX_PX, text
        m = re.search(r"PSNR vs Mitsuba \(sun_moved\): ([0-9.]+) dB", text)
        assert m and float(m.group(1)) > CALIBRATE_MIN_PSNR_DB, text
        assert "sweep.gif" in text and "config.yaml" in text
    if os.path.basename(path) == "crude_vs_fitted.ipynb":
        err = {m: float(v) for m, v in re.findall(r"^(crude|fit) +sun error +([0-9.]+) deg", text, re.M)}
        db = {m: float(v) for m, v in re.findall(r"relit with (\w+) +original lighting: PSNR ([0-9.]+) dB", text)}
        assert set(err) == {"crude", "fit"} and set(db) == {"true", "crude", "fit"}, text
        assert err["fit"] < CVF_FIT_MAX_DEG and err["fit"] < err["crude"], err
        assert db["fit"] >= db["true"] - CVF_FIT_BELOW_TRUE_DB and db["fit"] >= db["crude"] + CVF_FIT_OVER_CRUDE_DB, db
