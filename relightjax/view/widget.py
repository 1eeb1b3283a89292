"""``relightjax.view.Viewer(prepared)``: the viewer page inline in a notebook (anywidget).

The widget loads the same ``static/viewer.js`` as the served page (its default export is
anywidget's ``render``) and talks to a :class:`~relightjax.view.session.ViewSession` over the
widget's custom messages instead of a websocket: JSON content, the encoded frame as a binary
buffer. The front end sends ``{"type": "ready"}`` when it is displayed; the session then sends
``hello`` and a first frame. Frames are rendered in the session's worker thread, so the kernel
keeps reading messages while a frame renders and a burst of input is folded into the newest
parameters, as on the page. Displaying the widget again (a second output) takes it over.
"""

from __future__ import annotations

import pathlib

import anywidget

from .session import ViewSession

_JS = pathlib.Path(__file__).parent / "static" / "viewer.js"


class Viewer(anywidget.AnyWidget):
    """Interactive relighting of ``prepared`` (:func:`relightjax.pipeline.prepare`'s result).

    ``lighting``: the lighting to start from (default: the original lighting); ``save_dir``: a
    folder where "save" writes (default: browser downloads); other keywords go to
    :class:`ViewSession`. ``viewer.session`` is the session (its ``params``, ``stats``).
    """

    _esm = _JS

    def __init__(self, prepared, lighting=None, save_dir=None, **session_kwargs):
        super().__init__()
        self.session = ViewSession(prepared, lighting=lighting, save_dir=save_dir, **session_kwargs)
        self._sender = self._send_to_page  # one bound method, so the session can tell it is still attached
        self.on_msg(self._on_msg)

    def _send_to_page(self, header: dict, payload: bytes | None) -> None:
        self.send(header, buffers=[payload] if payload is not None else None)

    def _on_msg(self, _widget, content, _buffers) -> None:
        if isinstance(content, dict) and content.get("type") == "ready":
            self.session.attach(self._sender)
        else:
            self.session.receive(content)

    def close(self) -> None:
        if getattr(self, "session", None) is not None:
            self.session.close()
        super().close()
