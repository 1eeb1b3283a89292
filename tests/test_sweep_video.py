"""``sweep.video``: the sweep written as an animated GIF, an MP4 (OpenCV's FFmpeg, ``mp4v``) or both."""

import glob
import os

import cv2
import numpy as np
import pytest

from relightjax.errors import SceneError
from relightjax.experiment import load_config, resolve_config, run_config

# 640x480 * 0.11 = 70x53: an odd height, which the MP4 pads to 54
SWEEP = ("scene: bundled:demo\nresolution_scale: 0.11\nbake: {sun_samples: 2}\n"
         "sweep: {type: sun_azimuth, steps: 4, elevation_deg: 35, irradiance: [3.0, 2.9, 2.7], fps: 8%s}\n")


def _config(tmp_path, video=None):
    p = tmp_path / "sweep.yaml"
    p.write_text(SWEEP % ("" if video is None else f", video: {video}"))
    return str(p)


def _read_mp4(path):
    cap = cv2.VideoCapture(path)
    assert cap.isOpened()
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    fps = cap.get(cv2.CAP_PROP_FPS)
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f[..., ::-1])
    cap.release()
    return frames, size, fps


def test_default_is_gif_only(tmp_path):
    path = _config(tmp_path)
    cfg = resolve_config(load_config(path), path)
    assert cfg["sweep"]["video"] == "gif"
    assert resolve_config(cfg, path) == cfg


@pytest.mark.parametrize("video", ["mp4", "both"])
def test_mp4_has_every_frame_at_an_even_size(tmp_path, video):
    run_dir = run_config(_config(tmp_path, video), (), str(tmp_path / "out"))
    pngs = sorted(glob.glob(os.path.join(run_dir, "sweep", "frame_*.png")))
    assert len(pngs) == 4
    frames, size, fps = _read_mp4(os.path.join(run_dir, "sweep.mp4"))
    assert len(frames) == 4
    assert size == (70, 54)
    assert fps == pytest.approx(8.0)
    # the video shows the frames, in RGB order: mp4v's mean error measured 3.3-3.7 (of 255) on
    # the unpadded area, swapped red and blue 11-32
    for f, png in zip(frames, pngs):
        ref = cv2.imread(png)[..., ::-1].astype(np.float32)
        assert ref.shape == (53, 70, 3)
        assert np.mean(np.abs(f[:53].astype(np.float32) - ref)) < 8
    assert os.path.isfile(os.path.join(run_dir, "sweep.gif")) == (video == "both")
    # atomic writes leave no temporaries behind
    assert not [n for n in os.listdir(run_dir) if n.startswith(".")]


def test_bad_video_value_names_the_key(tmp_path):
    path = _config(tmp_path, "avi")
    with pytest.raises(SceneError) as e:
        run_config(path, (), str(tmp_path / "out"))
    assert e.value.key == "sweep.video" and "'mp4'" in str(e.value)
    assert not (tmp_path / "out").exists()
