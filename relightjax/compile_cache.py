"""A persistent cache of JAX's compiled programs, shared by the command line's processes.

Every fresh ``relightjax`` process otherwise compiles its programs again: on the bundled demo
most of a ``relightjax fit`` is XLA compiling the light fit's solver, sun terms and grid
searches (docs/performance.md, "Light fit"). With the cache a later process reads them back.

The folder is ``$RELIGHTJAX_COMPILE_CACHE`` when set (``off``, ``0`` or an empty value: no
cache), else ``$XDG_CACHE_HOME/relightjax/jax`` (``~/.cache/relightjax/jax``). A cache folder
set through JAX itself (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is left as it is.
"""

from __future__ import annotations

import os
import sys

__all__ = ["cache_folder", "enable"]

_OFF = ("", "0", "off", "no", "false")


def cache_folder() -> str | None:
    """The folder the cache would use (None: switched off by ``RELIGHTJAX_COMPILE_CACHE``)."""
    env = os.environ.get("RELIGHTJAX_COMPILE_CACHE")
    if env is not None:
        return None if env.strip().lower() in _OFF else os.path.expanduser(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "relightjax", "jax")


def enable() -> str | None:
    """Point JAX's persistent compilation cache at :func:`cache_folder` (unless JAX already has
    one) and return the folder in use. Before JAX is imported this only sets its environment
    variables (the command line answers input errors before that import, in well under a second).
    Programs are cached whatever their compile time: under load even the small ones take a tenth
    of a second each, and a fit compiles ~170 of them."""
    settings = {"jax_persistent_cache_min_compile_time_secs": 0.0, "jax_persistent_cache_min_entry_size_bytes": 0}
    jax = sys.modules.get("jax")
    have = jax.config.jax_compilation_cache_dir if jax is not None else os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if have:
        return have
    folder = cache_folder()
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:  # an unwritable home: run without the cache rather than fail
        return None
    if jax is None:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
        for k, v in settings.items():
            os.environ.setdefault(k.upper(), str(v))
    else:
        jax.config.update("jax_compilation_cache_dir", folder)
        for k, v in settings.items():
            jax.config.update(k, v)
    return folder
