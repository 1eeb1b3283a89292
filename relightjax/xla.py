"""The compiler options of relightjax's programs, and :func:`jit`, which compiles with them.

On the CPU, jaxlib 0.10 hands reductions (a sum, a max, a log-sum-exp over an axis) and the
elementwise work around them to YNNPACK fusions by default. On the light fit's soft visibility,
a log-sum-exp over 3 edges x 8 occluders x the card's pixels and its forward-mode tangents, those
fusions were about 5x slower than XLA's own loops: on the 10,616-pixel card the residuals took
3.1 ms with them and 0.7 ms without, their Jacobian 11.4 against 2.3 ms, a whole
Levenberg-Marquardt step 21.7 against 5.9 ms (docs/performance.md, "Light fit"). :func:`options`
switches them off for each program relightjax compiles. It does not touch XLA's global flags, so the
user's own programs keep theirs; a relightjax function called inside the user's own ``jax.jit``
is compiled with the user's options (pass ``compiler_options=relightjax.xla.options()`` to get
these).

The option is XLA's ``xla_cpu_experimental_ynn_fusion_type`` (an empty list: no YNN fusion of
any type). An option XLA does not know is an error when a program is compiled, so
:func:`options` first compiles a one-line program with it and leaves it out where that fails
(a jaxlib without YNNPACK, or one that renamed the option). ``RELIGHTJAX_XLA_OPTIONS=default``
compiles with XLA's defaults.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

__all__ = ["CANDIDATE", "jit", "options"]

CANDIDATE = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def options() -> dict[str, str]:
    """The compiler options relightjax's programs are compiled with: :data:`CANDIDATE` where this
    jaxlib accepts it, else ``{}`` (and ``{}`` with ``RELIGHTJAX_XLA_OPTIONS=default``). Probed
    once per process, with a one-line program, at the first compile that needs it."""
    if os.environ.get("RELIGHTJAX_XLA_OPTIONS", "").strip().lower() == "default":
        return {}
    import jax
    import numpy as np

    try:
        jax.jit(lambda x: x + 1, compiler_options=CANDIDATE).lower(np.float32(0)).compile()
    except Exception:  # noqa: BLE001 - XLA reports an unknown option or value as a runtime error
        return {}
    return dict(CANDIDATE)


class _Jit:
    """``jax.jit(fun, compiler_options=options(), **kwargs)``, made at the first use (the probe
    needs a backend, which an import must not start). Calls, ``lower``, ``clear_cache`` and the
    other attributes go to that jitted function.

    JAX takes compiler options on a top-level program only: called inside another trace (the
    user's own ``jit``, ``grad``, ``vmap``), the call goes to a plain ``jax.jit`` of the same
    function, and the outer program's options apply to it."""

    def __init__(self, fun: Callable, kwargs: dict):
        self._fun, self._kwargs, self._jitted, self._plain = fun, kwargs, None, None
        functools.update_wrapper(self, fun)

    def _get(self):
        if self._jitted is None:
            import jax

            self._plain = jax.jit(self._fun, **self._kwargs)
            opts = options()
            self._jitted = jax.jit(self._fun, compiler_options=opts, **self._kwargs) if opts else self._plain
        return self._jitted

    def __call__(self, *args, **kwargs):
        f = self._get()
        if f is self._plain:
            return f(*args, **kwargs)
        try:
            return f(*args, **kwargs)
        except ValueError as e:  # staged into an outer trace: "can only be passed to top-level `jax.jit`"
            if "compiler_options" not in str(e):
                raise
            return self._plain(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self._get(), name)


def jit(fun: Callable | None = None, **kwargs):
    """``jax.jit`` with :func:`options` (``static_argnames`` and the other keywords as
    ``jax.jit``'s); a decorator with or without keywords."""
    if fun is None:
        return lambda f: _Jit(f, kwargs)
    return _Jit(fun, kwargs)
