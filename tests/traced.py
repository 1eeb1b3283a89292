"""Which functions JAX traces inside a block: compile-count checks through the public
``jax.monitoring`` events (one trace per new program)."""

import contextlib

from jax import monitoring


@contextlib.contextmanager
def traced():
    """Yields a list that collects the name of every function traced inside the block."""
    names = []

    def listen(event, duration, fun_name=None, **kw):
        if event.endswith("jaxpr_trace_duration"):
            names.append(fun_name)

    monitoring.register_event_duration_secs_listener(listen)
    try:
        yield names
    finally:
        monitoring.unregister_event_duration_listener(listen)
