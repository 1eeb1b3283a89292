"""The run-time-against-error experiment's settings: defaults, the config and its ``small`` block,
per-scene settings."""

from __future__ import annotations

from ..common import load_settings, merge

BEGIN, END = "<!-- runtime-vs-error:begin -->", "<!-- runtime-vs-error:end -->"
FAMILIES = ("bake_sun_samples", "per_vertex", "resolution", "ratio_upsampled", "frame_soft_sun",
            "bake_sky_samples", "interreflection_patches")
FAMILY_LABEL = {"baseline": "baseline (per pixel)", "bake_sun_samples": "bake sun samples",
                "per_vertex": "per vertex (levels)", "resolution": "image at lower resolution (scale)",
                "ratio_upsampled": "ratio at lower resolution, upsampled (scale)",
                "frame_soft_sun": "soft sun in the frame (samples)", "bake_sky_samples": "bake sky samples",
                "interreflection_patches": "interreflection on (patches)"}
MARKERS = {"baseline": "*", "bake_sun_samples": "o", "per_vertex": "s", "resolution": "^", "ratio_upsampled": "P",
           "frame_soft_sun": "D", "bake_sky_samples": "v", "interreflection_patches": "X"}

DEFAULTS = {
    # Mitsuba bundles (relightjax.reference.accuracy): the same settings as configs/accuracy.yaml
    # make the bundles of outputs/accuracy/ reusable in place
    "render": {"resolution": [640, 480], "spp": 256, "white_spp": 64, "aux_spp": 64, "max_depth": -1, "seed": 0,
               "noise_seed": 1, "variant": None, "direct_world": True},
    "reuse_dirs": ["outputs/accuracy"],
    "out_dir": "outputs/runtime_vs_error",
    "json": "docs/performance_runtime_vs_error.json",
    "figure": "docs/performance_runtime_vs_error.png",
    "markdown": "docs/performance.md",
    "frames": 5,
    "frame_budget_s": 10.0,      # stop timing a target's frames after this much (at least 2 frames)
    "bake_repeat_max_s": 15.0,   # bakes quicker than this cold are run again and timed warm
    "base": {"sun_samples": 64, "sky_samples": 0, "seed": 0},
    "grid": {"bake_sun_samples": [1, 4, 16, 64, 256], "per_vertex": [[2, 4], [3, 5], [4, 6]],
             "vertex_tol": 0.05, "vertex_sun_samples": None, "resolution": [0.25, 0.5, 1.0],
             "ratio_upsampled": [0.25, 0.5],
             "frame_soft_sun": [4, 16], "bake_sky_samples": [16, 64],
             # interreflection on (relightjax.transport) with this many patches; [] = not swept
             "interreflection_patches": []},
    "scenes": {"courtyard": {}, "clutter": {}},
    "small": {},
}
SCENE_KEYS = {"family", "options", "base", "grid", "frames", "bake_repeat_max_s", "frame_budget_s"}


OPEN_KEYS = ("scenes", "small", "options")


def _merge(base: dict, over: dict, where: str) -> dict:
    return merge(base, over, where, OPEN_KEYS)


def load_config(path=None, small: bool = False, overrides: dict | None = None) -> dict:
    """Defaults, the YAML file, its ``small`` block (with ``small``), then ``overrides``."""
    layers = ([("small", lambda cfg: cfg["small"] or {})] if small else []) + [("overrides", overrides or {})]
    return load_settings(DEFAULTS, path, layers, SCENE_KEYS, OPEN_KEYS)


def scene_settings(cfg: dict, name: str) -> dict:
    sc = dict(cfg["scenes"][name] or {})
    return {"family": sc.get("family", name), "options": dict(sc.get("options") or {}),
            "base": _merge(cfg["base"], sc.get("base") or {}, f"scenes.{name}.base"),
            "grid": _merge(cfg["grid"], sc.get("grid") or {}, f"scenes.{name}.grid"),
            "frames": int(sc.get("frames", cfg["frames"])),
            "bake_repeat_max_s": float(sc.get("bake_repeat_max_s", cfg["bake_repeat_max_s"])),
            "frame_budget_s": float(sc.get("frame_budget_s", cfg["frame_budget_s"]))}
