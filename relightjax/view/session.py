"""One viewer session: a prepared scene, the newest view parameters, and the frame loop.

Both front ends (the starlette page of :mod:`relightjax.view.server` and the notebook widget of
:mod:`relightjax.view.widget`) are thin transports around a :class:`ViewSession`: they hand it
every message from the page (:meth:`ViewSession.receive`) and deliver what it sends through the
``send(header, payload)`` callable given to :meth:`ViewSession.attach`.

Frames. :func:`frame_u8` is one jitted function per view mode: relight (the public
``prep.relighter(lighting)``), exposure, the sRGB curve and the conversion to 8 bits all run
inside it, so only ``H * W * 3`` bytes leave XLA. While parameters keep arriving a frame is sent
as JPEG (OpenCV's libjpeg-turbo, 2.4 ms at 1 MP, measured in ``docs/viewer.md``); when no new
parameters came for ``idle_s`` the same frame is sent again losslessly (PNG, encoded on a thread
of its own from the kept 8-bit frame, not rendered again, and dropped if new input overtakes it).

Flow control. Only the newest parameters are kept (a new ``params`` message replaces a pending
one, it is never queued), one render runs at a time in a worker thread, and a frame is not sent
while ``max_in_flight`` earlier frames are not yet acknowledged by the page (``ack``), so a burst
of input never queues up work: a burst renders the first and the last parameters.

Messages from the page are checked by :mod:`relightjax.view.messages` (the protocol; its names
are re-exported here).

What the session sends: ``hello`` (image size, camera, the initial parameters), ``frame``
(header + encoded image bytes), ``error``, ``download`` (header + file bytes), ``saved``,
``stats``.
"""

from __future__ import annotations

import concurrent.futures
import datetime
import os
import threading
import time
from typing import Callable

import cv2
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import yaml

from ..errors import SceneError
from ..lights import Lighting
from ..scene import lighting_to_yaml_dict, parse_lighting
from .messages import EXPOSURE_RANGE, MODES, MessageError, parse_message, parse_params  # noqa: F401 - re-exported
from ..xla import jit

Send = Callable[[dict, "bytes | None"], None]


def _srgb_encode(x):
    # IEC 61966-2-1, on values already clipped to [0, 1]; exp(log(x) / 2.4), not jnp.power:
    # XLA:CPU's pow took 22 ms at 1 MP, exp/log 3.5 ms (same 8-bit values within one level)
    pw = jnp.exp(jnp.log(jnp.maximum(x, 0.0031308)) * (1 / 2.4))
    return jnp.where(x <= 0.0031308, 12.92 * x, 1.055 * pw - 0.055)


@jit(static_argnames=("mode", "bgr"))
def frame_u8(relighter, photo, lighting: Lighting, exposure, mode: str = "relit", bgr: bool = False):
    """One displayed frame: ``(H, W, 3) uint8`` sRGB of the relit image (``mode='relit'``), the
    photo (``'original'``) or the ratio map ``I_r / I_o`` shown as ``ratio / 2`` (so 1 is mid
    grey, ``'ratio'``), each scaled by ``2 ** exposure``. ``photo (H, W, 3) float32`` linear;
    ``bgr`` flips the channel order (what OpenCV's encoders take)."""
    if mode == "relit":
        lin = relighter(lighting)
    elif mode == "original":
        lin = photo
    elif mode == "ratio":
        lin = 0.5 * relighter(lighting, return_aux=True)[1]["ratio"]
    else:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    lin = jnp.clip(jnp.nan_to_num(lin * jnp.exp2(exposure), nan=0.0), 0.0, 1.0)
    u8 = (_srgb_encode(lin) * 255.0 + 0.5).astype(jnp.uint8)
    return u8[..., ::-1] if bgr else u8


class ViewSession:
    """A prepared scene (:class:`relightjax.pipeline.Prepared`) behind one viewer.

    ``lighting``: the initial lighting (default the scene's original lighting). ``save_dir``: a
    folder for "save" (None: saved files go to the page as downloads). ``idle_s``: the pause in
    input after which the last frame is re-sent losslessly; ``max_in_flight``: frames sent but
    not yet acknowledged by the page before rendering waits; ``jpeg_quality``.
    """

    def __init__(self, prepared, lighting: Lighting | None = None, save_dir: str | None = None,
                 idle_s: float = 0.2, max_in_flight: int = 2, jpeg_quality: int = 85):
        if save_dir is not None and not os.path.isdir(save_dir):
            raise SceneError(f"the folder {save_dir!r} does not exist", key="--save-dir")
        self.prepared = prepared
        self.save_dir = None if save_dir is None else os.path.abspath(save_dir)
        self.idle_s = float(idle_s)
        self.max_in_flight = int(max_in_flight)
        self.jpeg_quality = int(jpeg_quality)
        self.photo = jnp.asarray(prepared.scene.photo, jnp.float32)
        H, W = prepared.gbuffer.shape
        self.shape = (int(H), int(W))
        lo = lighting if lighting is not None else prepared.bake.lighting
        self._lighting, self.params = parse_params({"lighting": lighting_to_yaml_dict(lo)})
        self._lighting = self.snap(self._lighting)
        # frames: renders (jitted frame calls); jpeg / png: frames sent; png_dropped: lossless
        # frames overtaken by newer input before they were encoded
        self.stats = {"frames": 0, "jpeg": 0, "png": 0, "png_dropped": 0, "errors": 0, "messages": 0}
        self._cond = threading.Condition()
        self._pending = None  # (seq, Lighting, params) newest not yet rendered
        self._last = None  # (seq, Lighting, params) last rendered
        self._last_lossless = True
        self._last_input = 0.0
        self._in_flight: list[int] = []
        self._send: Send | None = None
        self._closed = False
        self._worker: threading.Thread | None = None
        self._saves = 0
        self._gen = 0  # counts renders started: a lossless frame of an older one is dropped
        self._last_bgr = None
        self._pending_t = None
        self._encoder = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="relightjax-view-png")

    def snap(self, lighting: Lighting) -> Lighting:
        """Lights equal to a baked light up to round-off (1e-6: the page's azimuth/elevation and
        JSON round trips) get the baked light's exact values, so the Relighter reuses its cached
        term (it matches exactly) instead of a full shadow pass per frame."""
        lo = self.prepared.bake.lighting
        d, a, p = (np.array(x, np.float32) for x in
                   (lighting.sun_direction, lighting.sun_angular_diameter_deg, lighting.point_position))
        do, ao, po = (np.asarray(x) for x in (lo.sun_direction, lo.sun_angular_diameter_deg, lo.point_position))
        hit = False
        for i in range(d.shape[0]):
            near = np.flatnonzero((np.abs(do - d[i]).max(-1, initial=0) < 1e-6) & (np.abs(ao - a[i]) < 1e-6))
            if near.size:
                d[i], a[i], hit = do[near[0]], ao[near[0]], True
        for j in range(p.shape[0]):
            near = np.flatnonzero(np.abs(po - p[j]).max(-1, initial=0) < 1e-6 * max(1.0, float(np.abs(p[j]).max())))
            if near.size:
                p[j], hit = po[near[0]], True
        if not hit:
            return lighting
        return eqx.tree_at(lambda L: (L.sun_direction, L.sun_angular_diameter_deg, L.point_position), lighting,
                           (jnp.asarray(d), jnp.asarray(a), jnp.asarray(p)))

    # ------------------------------------------------------------------------------ frames
    def _frame_bgr(self, lighting: Lighting, params: dict) -> np.ndarray:
        bgr = frame_u8(self.prepared.relighter, self.photo, lighting, jnp.float32(params["exposure"]),
                       mode=params["mode"], bgr=True)
        return np.asarray(jax.block_until_ready(bgr))

    def _encode(self, bgr: np.ndarray, lossless: bool) -> bytes:
        if lossless:
            ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        else:
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError("frame encoding failed")
        return buf.tobytes()

    def render(self, lighting: Lighting, params: dict, lossless: bool) -> tuple[np.ndarray, bytes, dict]:
        """Render and encode one frame: ``(rgb uint8 (H, W, 3), encoded bytes, timings dict)``."""
        t0 = time.perf_counter()
        bgr = self._frame_bgr(lighting, params)
        t1 = time.perf_counter()
        data = self._encode(bgr, lossless)
        t2 = time.perf_counter()
        return bgr[..., ::-1], data, {"render_ms": (t1 - t0) * 1e3, "encode_ms": (t2 - t1) * 1e3}

    def hello(self) -> dict:
        """The first message to a page: image size, camera (OpenCV K, R, t: the page unprojects
        point-light drags with them; distortion ignored), the current parameters."""
        cam = self.prepared.scene.camera
        H, W = self.shape
        return {"type": "hello", "width": W, "height": H, "K": np.asarray(cam.K).tolist(),
                "R": np.asarray(cam.R).tolist(), "t": np.asarray(cam.t).tolist(),
                "up": [0.0, 0.0, 1.0], "params": self.params, "modes": list(MODES),
                "save_to": "folder" if self.save_dir else "download",
                "triangles": int(self.prepared.scene.mesh.num_triangles)}

    # ------------------------------------------------------------------------------ transport
    def attach(self, send: Send) -> None:
        """Make ``send(header, payload_or_None)`` the page's transport (replacing any earlier
        one: the newest page takes over), send it ``hello`` and a first frame."""
        with self._cond:
            self._send = send
            self._in_flight.clear()
            seq = self._last[0] if self._last else 0
            self._pending = (seq, self._lighting, self.params)
            self._cond.notify_all()
        send(self.hello(), None)
        self._ensure_worker()

    def detach(self, send: Send) -> None:
        """Forget ``send`` if it is still the current transport."""
        with self._cond:
            if self._send is send:
                self._send = None
                self._in_flight.clear()
            self._cond.notify_all()

    def close(self) -> None:
        """Stop the worker thread (it ends within one frame)."""
        with self._cond:
            self._closed = True
            self._send = None
            self._cond.notify_all()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=30)
        self._encoder.shutdown(wait=False, cancel_futures=True)

    def _reply(self, header: dict, payload: bytes | None = None) -> None:
        send = self._send
        if send is not None:
            send(header, payload)

    def receive(self, raw) -> None:
        """Handle one message from the page (JSON text or object); a message that cannot be
        used gets an ``error`` reply naming what was wrong, and nothing else changes."""
        self.stats["messages"] += 1
        seq = None
        try:
            msg = parse_message(raw)
            kind, seq = msg["type"], msg.get("seq")
            if kind == "params":
                lighting, params = parse_params(msg["params"])
                lighting = self.snap(lighting)
                with self._cond:
                    self._pending = (msg["seq"], lighting, params)  # replaces, never queues
                    self._last_input = time.monotonic()
                    self._pending_t = time.perf_counter()
                    self._cond.notify_all()
            elif kind == "ack":
                with self._cond:
                    if msg["seq"] in self._in_flight:
                        # frames are painted in order: everything up to this one is done
                        del self._in_flight[: self._in_flight.index(msg["seq"]) + 1]
                    self._cond.notify_all()
            elif kind == "stats":
                self._reply({"type": "stats", **self.stats})
            elif kind in ("save_lighting", "save_image"):
                # off the caller's thread (the server's event loop): a save renders and encodes
                self._encoder.submit(self._save, kind)
        except MessageError as e:
            self.stats["errors"] += 1
            self._reply({"type": "error", "message": str(e), **({"seq": seq} if seq is not None else {})})

    # ------------------------------------------------------------------------------ saving
    def _current(self):
        with self._cond:
            cur = self._pending or self._last
        return cur if cur is not None else (0, self._lighting, self.params)

    def _file_name(self, stem: str, ext: str) -> str:
        self._saves += 1
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        return f"{stem}-{stamp}-{self._saves}{ext}"

    def _deliver(self, name: str, data: bytes, mime: str) -> None:
        if self.save_dir is None:
            self._reply({"type": "download", "name": name, "mime": mime}, data)
            return
        path = os.path.join(self.save_dir, name)
        with open(path, "xb") as fh:  # a name the session made: never overwrite
            fh.write(data)
        self._reply({"type": "saved", "name": name})

    def _save(self, kind: str) -> None:
        try:
            self._save_lighting() if kind == "save_lighting" else self._save_image()
        except Exception as e:  # noqa: BLE001 - reported to the page
            self.stats["errors"] += 1
            self._reply({"type": "error", "message": f"saving failed: {type(e).__name__}: {e}"})

    def _save_lighting(self) -> None:
        """The current lighting as a lighting file that ``relightjax relight`` reads."""
        _, lighting, _ = self._current()
        d = lighting_to_yaml_dict(lighting)
        parse_lighting(d, "<saved lighting>", key_prefix="")
        text = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
        self._deliver(self._file_name("lighting", ".yaml"), text.encode(), "application/yaml")

    def _save_image(self) -> None:
        """The full-resolution displayed frame as PNG (and, into ``save_dir``, the linear relit
        image as EXR beside it)."""
        _, lighting, params = self._current()
        _, png, _ = self.render(lighting, params, lossless=True)
        name = self._file_name("relit" if params["mode"] == "relit" else params["mode"], ".png")
        if self.save_dir is not None:
            from ..io import write_image

            write_image(os.path.join(self.save_dir, name[:-4] + ".exr"),
                        np.asarray(self.prepared.relighter(lighting)))
        self._deliver(name, png, "image/png")

    # ------------------------------------------------------------------------------ worker
    def _ensure_worker(self) -> None:
        if self._worker is None or not self._worker.is_alive():
            self._worker = threading.Thread(target=self._run, name="relightjax-view-frames", daemon=True)
            self._worker.start()

    def _next_job(self):
        """Block until there is something to render: ``(seq, lighting, params, lossless)`` or
        None when closed."""
        with self._cond:
            while True:
                if self._closed:
                    return None
                ready = self._send is not None and len(self._in_flight) < self.max_in_flight
                if ready and self._pending is not None:
                    job, self._pending = self._pending, None
                    return (*job, False)
                if ready and self._last is not None and not self._last_lossless:
                    wait = self._last_input + self.idle_s - time.monotonic()
                    if wait <= 0:
                        return (*self._last, True)
                    self._cond.wait(wait)
                else:
                    self._cond.wait(1.0)

    def _run(self) -> None:
        while True:
            job = self._next_job()
            if job is None:
                return
            seq, lighting, params, lossless = job
            if lossless:
                self._send_lossless(seq)
                continue
            with self._cond:
                self._gen += 1
                t_in = self._pending_t
            try:
                t0 = time.perf_counter()
                bgr = self._frame_bgr(lighting, params)
                t1 = time.perf_counter()
                data = self._encode(bgr, lossless=False)
                # wait_ms: from the message's arrival to the start of its render
                times = {"render_ms": (t1 - t0) * 1e3, "encode_ms": (time.perf_counter() - t1) * 1e3,
                         "wait_ms": max(0.0, (t0 - t_in) * 1e3) if t_in is not None else 0.0}
            except Exception as e:  # noqa: BLE001 - reported to the page, the loop goes on
                self.stats["errors"] += 1
                self._reply({"type": "error", "message": f"rendering failed: {type(e).__name__}: {e}", "seq": seq})
                with self._cond:
                    self._last, self._last_lossless = (seq, lighting, params), True
                continue
            self.stats["frames"] += 1
            self.stats["jpeg"] += 1
            with self._cond:
                self._last, self._last_lossless, self._last_bgr = (seq, lighting, params), False, bgr
                self._lighting, self.params = lighting, params
                self._in_flight.append(seq)
            self._send_frame(seq, "jpeg", data, times)

    def _send_frame(self, seq: int, fmt: str, data: bytes, times: dict) -> None:
        H, W = self.shape
        self._reply({"type": "frame", "seq": seq, "format": fmt, "width": W, "height": H,
                     "frames": self.stats["frames"], **{k: round(v, 3) for k, v in times.items()}}, data)

    def _send_lossless(self, seq: int) -> None:
        """PNG-encode the last rendered frame (no second render) on the encoder thread, so new
        input can start a render meanwhile; a PNG overtaken by a newer render is dropped."""
        with self._cond:
            self._last_lossless = True
            gen, bgr = self._gen, self._last_bgr

        def encode():
            try:
                t0 = time.perf_counter()
                data = self._encode(bgr, lossless=True)
                times = {"render_ms": 0.0, "encode_ms": (time.perf_counter() - t0) * 1e3}
            except Exception as e:  # noqa: BLE001 - reported to the page
                self._reply({"type": "error", "message": f"encoding failed: {type(e).__name__}: {e}", "seq": seq})
                return
            with self._cond:
                if gen != self._gen or self._send is None:
                    self.stats["png_dropped"] += 1
                    return
                self.stats["png"] += 1
                self._in_flight.append(seq)
            self._send_frame(seq, "png", data, times)

        self._encoder.submit(encode)
