"""``relightjax run CONFIG.yaml``: config-driven experiments (docs/experiments.md).

A config's ``kind`` key picks a registered experiment (:mod:`.registry`): ``relight`` (the
default: targets and/or a sun sweep, figures and metrics; :mod:`.relight_config`,
:mod:`.relight_run`) and the Mitsuba comparisons ``accuracy``, ``interreflection``,
``runtime_vs_error`` and ``crude_vs_fitted`` (:mod:`.reference_kinds`). Each kind validates its
own schema as strictly as a scene file (unknown keys are :class:`~relightjax.errors.SceneError`
naming the file and dotted key); the runner (:mod:`.runs`) applies ``--small`` and ``--set``,
writes ``outputs/{name}/{timestamp}/config.yaml`` (the fully resolved config, itself a valid
config that reruns the experiment) and calls the kind. This facade re-exports the public names.
"""

from ..config import apply_overrides
from .registry import KINDS, Kind, apply_small, register, resolve_config
from .relight_config import BUNDLE_TARGET_PREFIX, BUNDLED_PREFIX, bundled_scene, scene_path_of
from .relight_run import scale_scene, sweep_lightings
from .runs import add_parser, cmd_run, load_config, new_run_dir, run_config
from . import relight_run as _relight_run  # noqa: E402,F401,I001 - registers 'relight' (first: the default)
from . import reference_kinds as _reference_kinds  # noqa: E402,F401,I001 - registers the Mitsuba kinds

__all__ = ["add_parser", "run_config", "resolve_config", "apply_overrides", "apply_small", "scale_scene",
           "load_config", "sweep_lightings", "KINDS", "Kind", "register", "bundled_scene", "scene_path_of",
           "new_run_dir", "cmd_run", "BUNDLED_PREFIX", "BUNDLE_TARGET_PREFIX"]
