"""Run time against error: relighting error against Mitsuba ground truth versus what it costs.

    relightjax run configs/runtime_vs_error.yaml          # kind runtime_vs_error (~10 min, 2 cores)
    relightjax run configs/runtime_vs_error.yaml --small  # the config's tiny CI version (< 1 min)

Over the reference scenes of :mod:`relightjax.reference.scenes` (their Mitsuba bundles are reused
from the accuracy experiment's ``outputs/accuracy/`` when the render settings match, else
rendered once into ``out_dir`` and reused from then on), one knob at a time is moved away from a
baseline (per pixel, full resolution, hard sun in the frame, constant ambient):

- ``bake_sun_samples``: sun-disc samples of the bake of ``I_o`` (soft original shadows);
- ``per_vertex``: the paper's per-vertex ratio (:mod:`relightjax.vertex`) at several
  ``(min_level, max_level)`` subdivision levels, instead of per pixel;
- ``resolution``: the image made at 1/k of the size (k an integer): the photo box-averaged k x k,
  the camera's K scaled so each coarse pixel covers exactly its k x k fine ones;
- ``ratio_upsampled``: the G-buffer, bake and ratio at 1/k, the ratio upsampled bilinearly in the
  frame and applied to the full-resolution photo (the per-vertex idea in image space);
- ``frame_soft_sun``: the new sun drawn soft in the frame (K disc samples) instead of hard;
- ``bake_sky_samples``: sky occlusion in the bake (N directions) instead of the constant ambient;
- ``interreflection_patches``: multi-bounce indirect light (:mod:`relightjax.transport`, mode
  ``on``) with M patches; its precompute counts as bake time.

Every point has a *bake time* (offline, once per photo: geometry, G-buffer, bake and Relighter
build for per pixel; geometry, G-buffer and the per-vertex build for per vertex) and a *per-frame
time* (one call per target to compile, then the median of ``frames`` calls, each ending with
``jax.block_until_ready``; the point's frame time is the mean over the scene's targets of the
per-target medians). The error is the sRGB RMSE (and PSNR) over the full-resolution pixels that
see geometry, pooled over the scene's targets, against the full-resolution ground truth (an image
made at 1/k is upsampled bilinearly first; its error at its own size, against the ground truth
box-averaged k x k, is kept too). Writes the JSON, the figure (error vs time, log time, Pareto
fronts) and the section of ``docs/performance.md`` between its ``runtime-vs-error`` markers.

Modules: :mod:`.settings`, :mod:`.frames` (lower resolution, soft sun, upsampled ratio, timing),
:mod:`.grid` (the points), :mod:`.report` (fronts, figure, Markdown) and :mod:`.run`.
"""

from ..common import box_down
from .frames import ratio_upsampled_frame, scaled_scene, soft_frame, time_frames, up_axis, upsample
from .grid import errors, evaluate_scene, find_bundle, point_key, point_specs
from .report import add_fronts, figure, markdown, pareto_front, summary, write_section
from .run import library_state, run
from .settings import BEGIN, DEFAULTS, END, FAMILIES, FAMILY_LABEL, SCENE_KEYS, load_config, scene_settings

__all__ = ["BEGIN", "END", "DEFAULTS", "FAMILIES", "FAMILY_LABEL", "SCENE_KEYS", "load_config", "scene_settings",
           "box_down", "ratio_upsampled_frame", "scaled_scene", "soft_frame", "time_frames", "up_axis", "upsample",
           "errors", "evaluate_scene", "find_bundle", "point_key", "point_specs", "add_fronts", "figure", "markdown",
           "pareto_front", "summary", "write_section", "library_state", "run"]
