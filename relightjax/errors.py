"""Errors raised for bad user input.

Every problem with a file a user wrote (scene YAML, lighting YAML, config, mesh, image) is a
:class:`SceneError` whose message is one sentence naming the file, the key and what was
expected. The CLI prints the message and exits with status 2, without a traceback.
"""

from __future__ import annotations

import os


class SceneError(ValueError):
    """Bad input: ``str(err)`` is one sentence naming the file, the key and the expectation."""

    def __init__(self, message: str, *, path: str | os.PathLike | None = None, key: str | None = None):
        self.path = None if path is None else os.fspath(path)
        self.key = key
        self.detail = message
        where = []
        if self.path is not None:
            where.append(self.path)
        if key is not None:
            where.append(f"key '{key}'")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        msg = prefix + message
        if not msg.endswith("."):
            msg += "."
        super().__init__(msg)


class NumericalError(RuntimeError):
    """An internal numerical failure that must not pass silently (e.g. a failed solve)."""
