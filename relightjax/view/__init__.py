"""The interactive viewer: one :class:`ViewSession` behind two front ends.

- ``relightjax view SCENE.yaml`` serves a page (:class:`~relightjax.view.server.ViewServer`,
  starlette + one websocket);
- ``relightjax.view.Viewer(prepared)`` is the same page as a notebook widget (anywidget).

Both load ``static/viewer.js``, one plain ES module with no build step. See ``docs/viewer.md``.
"""

from .session import ViewSession, frame_u8

__all__ = ["ViewSession", "ViewServer", "Viewer", "frame_u8"]


def __getattr__(name):
    # the web and notebook stacks are imported only when asked for
    if name == "ViewServer":
        from .server import ViewServer

        return ViewServer
    if name == "Viewer":
        from .widget import Viewer

        return Viewer
    raise AttributeError(f"module 'relightjax.view' has no attribute {name!r}")
