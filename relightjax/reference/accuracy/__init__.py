"""The accuracy experiment: relighting Mitsuba-rendered scene families against Mitsuba's renders.

``relightjax run configs/accuracy.yaml`` runs it (kind ``accuracy``; ``experiments/accuracy.py``
is a thin entry point over the same function); ``configs/accuracy.yaml`` holds the settings;
``tests/test_accuracy.py`` runs a tiny version. For every scene family of
:mod:`relightjax.reference.scenes` a bundle is rendered (or reused when its settings and scene
description are unchanged: a fingerprint in ``reference.json``), relit with ``relightjax``
per pixel and per vertex, and compared with the ground truth over the pixels that see geometry.

Methods compared (``photo`` is the original render, ``D`` Mitsuba's direct irradiance of the
lights on an all-white copy, ``sky`` Mitsuba's sky-visibility factor, ``I_a`` the ambient):

- ``ours``: :func:`relightjax.pipeline.prepare` (our rasteriser, shadow rays, bake, relighter);
- ``vertex``: the paper's per-vertex variant (:func:`relightjax.vertex.build_vertex_relighter`);
- ``oracle``: ``photo * (D_r + I_a,r) / (D_o + I_a,o)`` (the ratio of the paper's model with
  Mitsuba's own direct light: what a perfect implementation of constant ambient would give);
- ``oracle_sky``: ``photo * (D_r + I_a,r sky) / (D_o + I_a,o sky)`` (also Mitsuba's sky occlusion);
- ``photo``: the photo itself, unrelit (the floor any relighting must beat).

Metrics: PSNR and SSIM on sRGB (clipped to [0, 1]; SSIM's full map with ``data_range=1,
channel_axis=-1`` averaged over the mask), mean CIEDE2000 (linear sRGB -> XYZ -> Lab, D65),
relative L1 in linear RGB.

Error sources are separated with three extra renders per scene (``aux/``): the original lighting
again with another seed (the Monte Carlo noise floor: two renders of the same image), and the
photo and every target with Mitsuba's ``direct`` integrator (a *direct-only world*, no
interreflection: relighting its photo isolates everything but interreflection); and by where the
squared error lies (shadow edges, geometric edges, low sky visibility, mostly-indirect pixels).

Modules: :mod:`.settings` (defaults, config, per-scene settings), :mod:`.bundles` (the cache of
Mitsuba bundles), :mod:`.metrics`, :mod:`.evaluate` (the relighting and :func:`run`) and
:mod:`.report` (figure and Markdown); this facade re-exports their public names.
"""

from .bundles import bundle_files, description_digest, ensure_bundle, fingerprint
from .evaluate import evaluate_bundle, oracles, run, strip_images
from .metrics import error_shares, image_metrics, orientation_bias, part_bias, regions
from .report import BEGIN, END, error_figure, markdown_tables, write_markdown
from .settings import DEFAULTS, METHODS, RENDER_KEYS, SCENE_KEYS, load_config, scene_settings
from ..common import read_linear

__all__ = ["DEFAULTS", "METHODS", "RENDER_KEYS", "SCENE_KEYS", "BEGIN", "END", "load_config", "scene_settings",
           "bundle_files", "description_digest", "ensure_bundle", "fingerprint", "evaluate_bundle", "oracles", "run",
           "strip_images", "error_shares", "image_metrics", "orientation_bias", "part_bias", "regions",
           "error_figure", "markdown_tables", "write_markdown", "read_linear"]
