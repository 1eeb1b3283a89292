"""The accuracy experiment's settings: defaults, the config file merged over them, per-scene settings."""

from __future__ import annotations

import copy

from ..common import load_settings, merge

METHODS = ("ours", "oracle", "oracle_sky", "vertex", "photo")

DEFAULTS = {
    "resolution": [640, 480],
    "spp": 256,            # Mitsuba's ldsampler needs a square power of two (16, 64, 256, 1024)
    "white_spp": 256,
    "aux_spp": 256,        # the direct-only renders of aux/ (direct integrator)
    "max_depth": -1,       # unbounded path length (Russian roulette): no missing bounces
    "seed": 0,
    "noise_seed": 1,       # second render of the original lighting, for the noise floor
    "variant": None,       # null: llvm_ad_rgb when it works, else scalar_rgb
    "direct_world": True,  # direct-integrator renders of the photo and the targets (aux/)
    "out_dir": "outputs/accuracy",
    "json": "outputs/accuracy/accuracy.json",
    "markdown": "docs/accuracy.md",
    "figure": "docs/accuracy_errors.png",
    "bake": {"sun_samples": 64, "sky_samples": 0, "seed": 0},
    "vertex": {"enabled": True, "min_level": 2, "max_level": 6, "tol": 0.05, "sun_samples": None},
    # what the ours - oracle gap is made of: ``soft_targets`` bakes each target with the sun's disc
    # (ours draws a new sun's shadow hard), ``supersample`` s bakes s x s sub-pixel samples and
    # takes the ratio of pixel averages (ours samples the pixel centre, Mitsuba the pixel area)
    "diagnostics": {"enabled": False, "supersample": 2, "soft_targets": True, "sun_samples": 16},
    "scenes": {"courtyard": {}, "room": {}, "clutter": {}},
}
SCENE_KEYS = {"family", "options", "bake", "vertex", "diagnostics", "spp", "white_spp", "aux_spp", "max_depth"}
RENDER_KEYS = ("resolution", "spp", "white_spp", "aux_spp", "max_depth", "seed", "noise_seed", "variant",
                "direct_world")


def load_config(path=None, overrides: dict | None = None) -> dict:
    """Defaults, then the YAML file ``path``, then ``overrides``; unknown keys are an error."""
    return load_settings(DEFAULTS, path, [("overrides", overrides or {})], SCENE_KEYS)


def scene_settings(cfg: dict, name: str) -> dict:
    """Effective settings of one scene: family, options, render settings, bake and vertex options."""
    sc = dict(cfg["scenes"][name] or {})
    s = {k: copy.deepcopy(cfg[k]) for k in RENDER_KEYS}
    for k in ("spp", "white_spp", "aux_spp", "max_depth"):
        if k in sc:
            s[k] = sc[k]
    s["family"] = sc.get("family", name)
    s["options"] = dict(sc.get("options", {}) or {})
    s["bake"] = merge(cfg["bake"], sc.get("bake", {}), f"scenes.{name}.bake")
    s["vertex"] = merge(cfg["vertex"], sc.get("vertex", {}), f"scenes.{name}.vertex")
    s["diagnostics"] = merge(cfg["diagnostics"], sc.get("diagnostics", {}), f"scenes.{name}.diagnostics")
    return s
