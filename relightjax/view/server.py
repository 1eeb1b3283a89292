"""``relightjax view``: the viewer page, served by starlette with one websocket.

Security, as Jupyter does it for a local server:

- a random token (``secrets.token_urlsafe``) is part of the printed URL and required on the page
  (``/?token=...``) and on the websocket (``/ws?token=...``); a wrong or missing one gets 403;
- the websocket's ``Origin`` must be ``http://`` + its ``Host`` header, and the ``Host`` header
  must name this server (``127.0.0.1``, ``localhost``, ``[::1]`` or the bound host with the port;
  any host for a wildcard bind such as ``0.0.0.0``), against DNS rebinding; a client that sends
  no Origin (not a browser) is let through on the token alone. So another web page open in the
  same browser can neither drive the viewer nor read its frames;
- "save" never takes a path from the page: files go to the browser as downloads, or into the
  folder given on the command line (``--save-dir``) under names the session chooses.

One page at a time: a second page that connects (a reload, a second tab) takes the session
over, and the first is told so and closed (code 4001).

Binary frames on the websocket are ``uint32 little-endian header length | JSON header |
payload`` (an encoded frame, or a file to download); text messages are JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import os
import secrets
import socket
import struct
import threading
from importlib import resources

from ..errors import SceneError
from .session import ViewSession

TAKEN_OVER = 4001
_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>relightjax view</title>
<meta name="viewport" content="width=device-width, initial-scale=1"></head>
<body style="margin:0;background:#1e1e1e">
<div id="app"></div>
<script type="module">
import {{ mountStandalone }} from "./viewer.js";
mountStandalone(document.getElementById("app"), {{ token: {token} }});
</script>
</body></html>
"""
_HEADERS = {"Cache-Control": "no-store", "Referrer-Policy": "no-referrer", "X-Content-Type-Options": "nosniff",
            "Content-Security-Policy": "frame-ancestors 'none'"}


def viewer_js() -> str:
    """The front end (``static/viewer.js``), shared with the notebook widget."""
    return (resources.files("relightjax.view") / "static" / "viewer.js").read_text(encoding="utf-8")


def pack(header: dict, payload: bytes) -> bytes:
    """A binary websocket message: ``uint32 LE len(header) | header JSON | payload``."""
    h = json.dumps(header).encode()
    return struct.pack("<I", len(h)) + h + payload


def unpack(data: bytes) -> tuple[dict, bytes]:
    """Inverse of :func:`pack`."""
    (n,) = struct.unpack_from("<I", data)
    return json.loads(data[4:4 + n]), data[4 + n:]


class ViewServer:
    """Serve ``session`` on ``host:port`` (``port=0``: a free port). The socket is bound in the
    constructor, so :attr:`url` is known before :meth:`start` / :meth:`serve_forever`."""

    def __init__(self, session: ViewSession, host: str = "127.0.0.1", port: int = 0, token: str | None = None):
        self.session = session
        self.host = host
        self.token = token or secrets.token_urlsafe(24)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            self.sock.listen(128)  # connections wait in the backlog until uvicorn accepts them
        except (socket.gaierror, UnicodeError):
            self.sock.close()
            raise SceneError(f"cannot resolve the address {host!r}", key="--host") from None
        except OSError as e:
            self.sock.close()
            raise SceneError(f"cannot listen on {host}:{port} ({e.strerror or e})", key="--port") from None
        self.port = self.sock.getsockname()[1]
        netloc = f"[{host}]" if ":" in host else host
        self.hosts = {f"{h}:{self.port}" for h in (netloc, "127.0.0.1", "localhost", "[::1]")}
        self._client = None  # the websocket currently attached
        self._server = None
        self._thread = None
        self.app = self._make_app()

    @property
    def url(self) -> str:
        netloc = f"[{self.host}]" if ":" in self.host else self.host
        if self.host in ("0.0.0.0", "::"):
            netloc = "127.0.0.1"
        return f"http://{netloc}:{self.port}/?token={self.token}"

    def _token_ok(self, given) -> bool:
        return isinstance(given, str) and hmac.compare_digest(given.encode(), self.token.encode())

    def _host_ok(self, headers) -> bool:
        return self.host in ("0.0.0.0", "::") or headers.get("host") in self.hosts

    def _make_app(self):
        from starlette.applications import Starlette
        from starlette.responses import HTMLResponse, PlainTextResponse, Response
        from starlette.routing import Route, WebSocketRoute
        from starlette.websockets import WebSocketDisconnect

        js = viewer_js()

        async def page(request):
            if not self._host_ok(request.headers):
                return PlainTextResponse("unknown Host", status_code=403, headers=_HEADERS)
            if not self._token_ok(request.query_params.get("token")):
                return PlainTextResponse("a valid token is required (use the URL that `relightjax view` printed)",
                                         status_code=403, headers=_HEADERS)
            return HTMLResponse(_PAGE.format(token=json.dumps(self.token)), headers=_HEADERS)

        async def script(request):
            return Response(js, media_type="text/javascript", headers=_HEADERS)

        async def ws(websocket):
            origin = websocket.headers.get("origin")
            # the page's origin is the server the browser asked for (its Host header), which must be
            # this server: a page elsewhere (or a rebound DNS name) has another origin
            if (not self._token_ok(websocket.query_params.get("token")) or not self._host_ok(websocket.headers)
                    or (origin is not None and origin != f"http://{websocket.headers.get('host')}")):
                await websocket.close(code=1008)  # before accept: the handshake gets HTTP 403
                return
            await websocket.accept()
            loop = asyncio.get_running_loop()
            queue: asyncio.Queue = asyncio.Queue()

            def send(header, payload):  # called from the session's threads
                loop.call_soon_threadsafe(queue.put_nowait, (header, payload))

            async def writer():
                while True:
                    header, payload = await queue.get()
                    if header is None:
                        return
                    if payload is None:
                        await websocket.send_text(json.dumps(header))
                    else:
                        await websocket.send_bytes(pack(header, payload))

            wtask = asyncio.create_task(writer())
            previous, self._client = self._client, (websocket, send, queue, wtask)
            if previous is not None:
                asyncio.create_task(self._take_over(previous))
            await asyncio.to_thread(self.session.attach, send)
            try:
                while True:
                    msg = await websocket.receive()
                    if msg["type"] == "websocket.disconnect":
                        break
                    if self._client is None or self._client[0] is not websocket:
                        continue  # taken over: ignore until the close handshake ends
                    data = msg.get("text") if msg.get("text") is not None else msg.get("bytes")
                    self.session.receive(data)  # cheap (parse, validate, hand over): no thread hop
            except WebSocketDisconnect:
                pass
            finally:
                self.session.detach(send)
                if self._client is not None and self._client[0] is websocket:
                    self._client = None
                queue.put_nowait((None, None))
                with contextlib.suppress(Exception):  # the socket may be gone already
                    await wtask

        async def favicon(request):
            return Response(status_code=204)

        return Starlette(routes=[Route("/", page), Route("/viewer.js", script), Route("/favicon.ico", favicon),
                                 WebSocketRoute("/ws", ws)])

    async def _take_over(self, previous) -> None:
        """Tell the page that was attached that another one took over, and close it."""
        pws, psend, pqueue, ptask = previous
        self.session.detach(psend)
        pqueue.put_nowait(({"type": "error", "message": "another page took over this viewer"}, None))
        pqueue.put_nowait((None, None))
        with contextlib.suppress(Exception):
            await ptask
            await pws.close(code=TAKEN_OVER)

    def _uvicorn(self):
        import uvicorn

        # no permessage-deflate: zlib over every JPEG frame (incompressible) cost ~10 ms a round trip
        config = uvicorn.Config(self.app, log_level="warning", ws_max_size=1 << 20, lifespan="off",
                                ws_ping_interval=None, ws_per_message_deflate=False)
        return uvicorn.Server(config)

    def serve_forever(self) -> None:
        """Serve in this thread until Ctrl-C (uvicorn's signal handling), then clean up."""
        self._server = self._uvicorn()
        try:
            self._server.run(sockets=[self.sock])
        except KeyboardInterrupt:  # uvicorn re-raises the Ctrl-C it handled after shutting down
            pass
        finally:
            self.session.close()
            self.sock.close()

    def start(self) -> "ViewServer":
        """Serve in a daemon thread (tests, benchmarks); returns when the server accepts."""
        import time

        self._server = self._uvicorn()
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self.sock]},
                                        name="relightjax-view-server", daemon=True)
        self._thread.start()
        for _ in range(500):
            if self._server.started:
                return self
            if not self._thread.is_alive():
                raise RuntimeError("the viewer server failed to start")
            time.sleep(0.01)
        raise RuntimeError("the viewer server did not start within 5 s")

    def stop(self) -> None:
        """Stop a server started with :meth:`start` (and the session's worker)."""
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.session.close()
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


# ---------------------------------------------------------------------------------------------- CLI
def add_parser(sub) -> None:
    """Register ``relightjax view`` on the CLI's subparsers."""
    p = sub.add_parser("view", help="interactive relighting in the browser (a local page with a websocket)")
    p.add_argument("scene", help="scene.yaml (its 'lighting' is the original lighting)")
    p.add_argument("lighting", nargs="?", help="LIGHTING.yaml to start from (default: the original lighting)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    p.add_argument("--save-dir", help="folder where 'save lighting' / 'save image' write (default: browser downloads)")
    p.add_argument("--sun-samples", type=int, default=64, help="sun-disc samples of the bake (default 64)")
    p.add_argument("--interreflection", choices=("auto", "on", "off"), default="auto",
                   help="multi-bounce indirect light, as for `relight` (default auto); 'off' (the paper's "
                        "direct model) makes frames with moved lights faster")
    p.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    import sys

    from ..bake import BakeOptions
    from ..pipeline import prepare
    from ..scene import load_lighting, load_scene

    if not 0 <= args.port <= 65535:
        raise SceneError(f"expected a port number in 0..65535, got {args.port}", key="--port")
    if args.sun_samples < 1:
        raise SceneError(f"expected a count >= 1, got {args.sun_samples}", key="--sun-samples")
    if args.save_dir is not None and not os.path.isdir(args.save_dir):
        raise SceneError(f"the folder {args.save_dir!r} does not exist", key="--save-dir")
    scene = load_scene(args.scene)
    start = load_lighting(args.lighting) if args.lighting else None
    # try the address before the bake, so a busy port is reported at once
    probe = socket.socket(socket.AF_INET6 if ":" in args.host else socket.AF_INET)
    try:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind((args.host, args.port))
    except (socket.gaierror, UnicodeError):
        raise SceneError(f"cannot resolve the address {args.host!r}", key="--host") from None
    except OSError as e:
        raise SceneError(f"cannot listen on {args.host}:{args.port} ({e.strerror or e})", key="--port") from None
    finally:
        probe.close()
    print("preparing the scene (rasterise, bake) ...", file=sys.stderr, flush=True)
    prep = prepare(scene, options=BakeOptions(sun_samples=args.sun_samples), interreflection=args.interreflection,
                   release_programs=True)  # one prepare per server process
    session = ViewSession(prep, lighting=start, save_dir=args.save_dir)
    server = ViewServer(session, host=args.host, port=args.port)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {args.host}: other machines can reach the page (the token still guards it)",
              file=sys.stderr)
    print(f"relightjax view: open {server.url}", flush=True)
    print("(Ctrl-C stops the server)", file=sys.stderr, flush=True)
    server.serve_forever()
    return 0
