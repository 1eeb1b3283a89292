"""Progress on stderr for the long command-line steps (prepare, bake, fit, runs), via tqdm.

Shown only when stderr is a terminal: a log file or a pipe gets no progress at all (a bar that
redraws itself with carriage returns reads as ``targets 1/2 13.1 spaper_fig5: ...`` in a log).
``RELIGHTJAX_PROGRESS=1`` forces it on, ``=0`` off. Nothing here touches the per-frame path.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading

__all__ = ["enabled", "Progress", "step"]


def enabled(stream=None) -> bool:
    """Whether progress is shown on ``stream`` (default ``sys.stderr``)."""
    force = os.environ.get("RELIGHTJAX_PROGRESS")
    if force in ("0", "1"):
        return force == "1"
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


class Progress:
    """A counted bar (``label  3/36  [00:12<00:30]``); ``update(i)`` sets the count to ``i``.

    A no-op when :func:`enabled` is false. Closes itself when the count reaches ``total``; use as
    a context manager (or call :meth:`close`) when a loop may stop early.
    """

    def __init__(self, label: str, total: int):
        self._bar = None
        if enabled() and total > 0:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=label, file=sys.stderr, leave=True, dynamic_ncols=True)

    def update(self, i: int) -> None:
        if self._bar is None:
            return
        self._bar.update(max(0, i - self._bar.n))
        if self._bar.n >= self._bar.total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def step(label: str):
    """One long step without a count (``preparing the scene  [00:41]``): the elapsed time ticks
    once a second while the step runs (a daemon thread refreshes the line), and the line stays
    when the step ends. A no-op when :func:`enabled` is false."""
    if not enabled():
        yield
        return
    from tqdm import tqdm

    bar = tqdm(total=None, desc=label, file=sys.stderr, leave=True, bar_format="{desc}  [{elapsed}]")
    stop = threading.Event()

    def tick():
        while not stop.wait(1.0):
            bar.refresh()

    t = threading.Thread(target=tick, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join()
        bar.close()
