"""The viewer's session, protocol and server security without a browser (tests/test_view_browser.py
drives the page in chromium): the jitted 8-bit frame against the NumPy sRGB curve, malformed
messages answered with errors, the token / Origin / Host checks, no path from a message, the
newest-parameters frame loop under a burst, the CLI's bad input and a clean Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

pytest.importorskip("starlette")
websockets_client = pytest.importorskip("websockets.sync.client")
from websockets.exceptions import InvalidStatus  # noqa: E402

from relightjax.bake import BakeOptions  # noqa: E402
from relightjax.demo import demo_scene_path  # noqa: E402
from relightjax.io import linear_to_srgb  # noqa: E402
from relightjax.pipeline import prepare  # noqa: E402
from relightjax.scene import load_lighting, load_scene  # noqa: E402
from relightjax.view.server import ViewServer, unpack  # noqa: E402
from relightjax.view.session import ViewSession, frame_u8  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")
TIMEOUT = 60  # s: the longest any single wait below may take (first compiles on a busy 2-core box)


@pytest.fixture(scope="module")
def prep():
    # the paper's direct model: the protocol does not depend on interreflection, and the bake is 20 s faster
    return prepare(load_scene(demo_scene_path()), options=BakeOptions(sun_samples=8), interreflection="off")


@pytest.fixture
def server(prep):
    srv = ViewServer(ViewSession(prep), port=0).start()
    try:
        yield srv
    finally:
        srv.stop()


def ws_url(srv, token=None):
    return f"ws://127.0.0.1:{srv.port}/ws?token={srv.token if token is None else token}"


class Client:
    """A websocket client of the viewer that sorts what arrives into JSON messages and frames."""

    def __init__(self, srv, **kw):
        self.ws = websockets_client.connect(ws_url(srv), max_size=None, open_timeout=TIMEOUT, **kw)

    def recv(self, timeout=TIMEOUT):
        m = self.ws.recv(timeout=timeout)
        return (json.loads(m), None) if isinstance(m, str) else unpack(m)

    def until(self, pred, timeout=TIMEOUT):
        """Messages until one satisfies ``pred(header)``; returns (that header, payload, all headers)."""
        seen, t_end = [], time.monotonic() + timeout
        while True:
            h, p = self.recv(timeout=max(0.01, t_end - time.monotonic()))
            seen.append(h)
            if h["type"] == "frame" and "seq" in h:
                self.ws.send(json.dumps({"type": "ack", "seq": h["seq"]}))
            if pred(h):
                return h, p, seen

    def send(self, obj):
        self.ws.send(obj if isinstance(obj, (str, bytes)) else json.dumps(obj))

    def close(self):
        self.ws.close()


def lighting_dict(sun_scale=1.0, ambient=(0.6, 0.7, 0.9)):
    return {"ambient": list(ambient),
            "lights": [{"type": "sun", "direction": [-0.55, -0.35, 0.76], "irradiance": [3.0 * sun_scale] * 3}]}


# ------------------------------------------------------------------------------------ frames
def test_frame_u8_matches_numpy_srgb(prep):
    """The 8-bit frame is the relit image (or photo) times 2**exposure through the sRGB curve,
    rounded: within one level of NumPy + colour-science on the same float image."""
    lo = prep.bake.lighting
    relit = np.asarray(prep.relighter(lo))
    photo = np.asarray(prep.scene.photo)
    for mode, lin in (("relit", relit), ("original", photo)):
        for ev in (0.0, 1.5, -2.0):
            got = np.asarray(frame_u8(prep.relighter, photo, lo, np.float32(ev), mode=mode)).astype(int)
            ref = np.round(linear_to_srgb(np.clip(lin * 2.0 ** ev, 0, 1)) * 255).astype(int)
            assert got.shape == photo.shape
            assert np.abs(got - ref).max() <= 1, (mode, ev)
    # ratio map under the original lighting: 1 on the geometry, shown as 0.5 -> sRGB 188
    ratio = np.asarray(frame_u8(prep.relighter, photo, lo, np.float32(0), mode="ratio"))
    valid = np.asarray(prep.gbuffer.tri_id) >= 0
    assert np.all(np.abs(ratio[valid].astype(int) - 188) <= 1)
    bgr = np.asarray(frame_u8(prep.relighter, photo, lo, np.float32(0), mode="relit", bgr=True))
    assert np.array_equal(bgr[..., ::-1], np.asarray(frame_u8(prep.relighter, photo, lo, np.float32(0))))


def test_session_render_encodes_the_frame(prep):
    import cv2

    s = ViewSession(prep)
    rgb, png, _ = s.render(s._lighting, s.params, lossless=True)
    back = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    assert np.array_equal(back, rgb)  # PNG: lossless
    _, jpg, _ = s.render(s._lighting, s.params, lossless=False)
    back = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].astype(float)
    assert len(jpg) < len(png) / 3
    assert np.abs(back - rgb).mean() < 3.0  # JPEG q85: small mean error, not lossless
    s.close()


def test_lights_equal_to_baked_ones_up_to_round_off_hit_the_cache(prep):
    """The page sends the sun back through azimuth/elevation and JSON: within 1e-6 it must be the
    baked sun exactly (the Relighter's cache matches bit-equal directions), further away not."""
    from relightjax.view.session import parse_params

    s = ViewSession(prep)
    lo = prep.bake.lighting
    assert np.array_equal(np.asarray(s._lighting.sun_direction), np.asarray(lo.sun_direction))
    p = json.loads(json.dumps(s.params))
    d = np.asarray(p["lighting"]["lights"][0]["direction"], float)
    for eps, same in ((3e-7, True), (1e-4, False)):
        p["lighting"]["lights"][0]["direction"] = (d + eps).tolist()
        got = s.snap(parse_params(p)[0])
        assert np.array_equal(np.asarray(got.sun_direction), np.asarray(lo.sun_direction)) == same, eps
    s.close()


# ------------------------------------------------------------------------------------ protocol
def test_hello_then_first_frame(server):
    c = Client(server)
    h, _ = c.recv()
    assert h["type"] == "hello" and (h["width"], h["height"]) == (640, 480)
    assert h["params"]["lighting"]["lights"][0]["type"] == "sun"
    f, data, _ = c.until(lambda m: m["type"] == "frame")
    assert f["format"] == "jpeg" and data[:2] == b"\xff\xd8"
    # input stopped: the same parameters again, losslessly
    f2, data2, _ = c.until(lambda m: m["type"] == "frame")
    assert f2["format"] == "png" and f2["seq"] == f["seq"] and data2[:8] == b"\x89PNG\r\n\x1a\n"
    c.close()


MALFORMED = [
    ("not json {", "not valid JSON"),
    ("[1, 2]", "JSON object"),
    (json.dumps({"type": "explode"}), "unknown message type"),
    (json.dumps({"type": "params", "seq": -1, "params": {"lighting": lighting_dict()}}), "seq"),
    (json.dumps({"type": "params", "seq": 1, "params": {"lighting": lighting_dict(), "zoom": 2}}), "zoom"),
    (json.dumps({"type": "params", "seq": 1, "params": {"lighting": {"ambient": [1, -1, 0]}}}), "ambient"),
    (json.dumps({"type": "params", "seq": 1, "params": {"lighting": {"lights": [{"type": "laser"}]}}}), "type"),
    (json.dumps({"type": "params", "seq": 1, "params": {"lighting": lighting_dict(), "mode": "x"}}), "mode"),
    (json.dumps({"type": "params", "seq": 1, "params": {"lighting": lighting_dict(), "exposure": 1e9}}),
     "exposure"),
    (b"\x00\x01binary", "binary"),
]


def test_malformed_messages_get_error_replies_and_the_server_keeps_running(server):
    c = Client(server)
    c.until(lambda m: m["type"] == "frame")
    for raw, word in MALFORMED:
        c.send(raw)
        err, _, _ = c.until(lambda m: m["type"] == "error")
        assert word.lower() in err["message"].lower(), (raw, err)
    # still serving: a valid message renders its parameters
    c.send({"type": "params", "seq": 7, "params": {"lighting": lighting_dict(0.5), "mode": "relit", "exposure": 0}})
    f, _, _ = c.until(lambda m: m["type"] == "frame" and m["seq"] == 7)
    assert f["format"] in ("jpeg", "png")
    assert server.session.stats["errors"] == len(MALFORMED)
    c.close()


def test_a_burst_of_200_messages_renders_few_frames_and_the_newest(server):
    """200 params messages back to back: the session keeps only the newest, so the burst costs a
    handful of renders (<= 5, counted by the session), and the last frame is of the last message."""
    c = Client(server)
    c.until(lambda m: m["type"] == "frame" and m["format"] == "png")
    st = server.session.stats
    before, sent0 = st["frames"], st["jpeg"] + st["png"]
    for i in range(200):
        c.send({"type": "params", "seq": 1000 + i,
                "params": {"lighting": lighting_dict(ambient=(0.2 + 0.002 * i,) * 3), "exposure": 0}})
    f, _, seen = c.until(lambda m: m["type"] == "frame" and m["format"] == "png")
    rendered = st["frames"] - before  # jitted frame calls
    sent = st["jpeg"] + st["png"] - sent0  # frames put on the socket (the lossless one included)
    assert sent <= 5, sent
    assert f["seq"] == 1199
    assert rendered <= 5, rendered
    assert [m["seq"] for m in seen if m["type"] == "frame"][-1] == 1199
    assert server.session.params["lighting"]["ambient"] == pytest.approx([0.2 + 0.002 * 199] * 3, rel=1e-6)
    c.close()


# ------------------------------------------------------------------------------------ security
def http_get(url, headers=None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=TIMEOUT) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def test_page_requires_the_token(server):
    base = f"http://127.0.0.1:{server.port}/"
    status, body = http_get(server.url)
    assert status == 200 and "viewer.js" in body
    for url in (base, base + "?token=", base + "?token=" + "x" * len(server.token), base + "?token=" + server.token[:-1]):
        assert http_get(url)[0] == 403, url
    # a foreign Host (DNS rebinding) is refused even with the token
    assert http_get(server.url, {"Host": f"evil.example:{server.port}"})[0] == 403


@pytest.mark.parametrize("token", ["", "wrong", None])
def test_websocket_refuses_a_wrong_token(server, token):
    url = f"ws://127.0.0.1:{server.port}/ws" + ("" if token is None else f"?token={token}")
    with pytest.raises(InvalidStatus) as e:
        websockets_client.connect(url, open_timeout=TIMEOUT)
    assert e.value.response.status_code == 403


@pytest.mark.parametrize("origin", ["http://evil.example", "http://127.0.0.1:1", "null", "https://127.0.0.1"])
def test_websocket_refuses_a_foreign_origin(server, origin):
    with pytest.raises(InvalidStatus) as e:
        websockets_client.connect(ws_url(server), origin=origin, open_timeout=TIMEOUT)
    assert e.value.response.status_code == 403
    # the server's own origin is let in
    c = Client(server, origin=f"http://127.0.0.1:{server.port}")
    assert c.recv()[0]["type"] == "hello"
    c.close()


def test_save_never_takes_a_path_from_a_message(prep, tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir()
    saves = tmp_path / "saves"
    saves.mkdir()
    with ViewServer(ViewSession(prep, save_dir=str(saves)), port=0) as srv:
        c = Client(srv)
        c.until(lambda m: m["type"] == "frame")
        for msg in ({"type": "save_image", "path": str(target / "x.png")},
                    {"type": "save_lighting", "name": "../elsewhere/l.yaml"},
                    {"type": "save_lighting", "file": str(target / "l.yaml")}):
            c.send(msg)
            err, _, _ = c.until(lambda m: m["type"] in ("error", "saved"))
            assert err["type"] == "error" and "unknown key" in err["message"]
        assert list(target.iterdir()) == []
        # the real thing: a name the session picks, inside its folder, readable by load_lighting
        c.send({"type": "params", "seq": 3, "params": {"lighting": lighting_dict(0.25)}})
        c.until(lambda m: m["type"] == "frame" and m["seq"] == 3)
        c.send({"type": "save_lighting"})
        saved, _, _ = c.until(lambda m: m["type"] == "saved")
        assert os.path.dirname(os.path.join(saves, saved["name"])) == str(saves)
        lt = load_lighting(saves / saved["name"])
        assert np.allclose(np.asarray(lt.sun_irradiance), 0.75)
        c.send({"type": "save_image"})
        saved, _, _ = c.until(lambda m: m["type"] == "saved")
        assert saved["name"].endswith(".png") and (saves / saved["name"]).is_file()
        assert (saves / (saved["name"][:-4] + ".exr")).is_file()
        c.close()
    assert list(target.iterdir()) == []


def test_save_without_a_folder_is_a_download(server):
    c = Client(server)
    c.until(lambda m: m["type"] == "frame")
    c.send({"type": "save_lighting"})
    h, data, _ = c.until(lambda m: m["type"] == "download")
    assert h["name"].endswith(".yaml")
    import yaml

    assert yaml.safe_load(data.decode())["lights"][0]["type"] == "sun"
    c.close()


def test_a_second_client_takes_over(server):
    """Policy: one page at a time; a newer one (a reload, a second tab) takes the session over and
    the older is told so and closed with code 4001."""
    a = Client(server)
    a.until(lambda m: m["type"] == "frame")
    b = Client(server)
    assert b.recv()[0]["type"] == "hello"
    err, _, _ = a.until(lambda m: m["type"] == "error")
    assert "took over" in err["message"]
    with pytest.raises(Exception):  # closed by the server
        for _ in range(10):
            a.recv(timeout=5)
    assert a.ws.close_code == 4001
    b.send({"type": "params", "seq": 5, "params": {"lighting": lighting_dict(0.3)}})
    b.until(lambda m: m["type"] == "frame" and m["seq"] == 5)
    b.close()


# ------------------------------------------------------------------------------------ widget
def test_widget_uses_the_same_session_protocol(prep):
    pytest.importorskip("anywidget")
    from relightjax.view import Viewer

    v = Viewer(prep)
    got = []
    v.send = lambda content, buffers=None: got.append((content, buffers))
    try:
        assert "createViewer" in v._esm and "export default" in v._esm
        v._on_msg(v, {"type": "ready"}, [])
        assert got[0][0]["type"] == "hello"
        t_end = time.monotonic() + TIMEOUT
        while not any(c["type"] == "frame" for c, _ in got) and time.monotonic() < t_end:
            time.sleep(0.02)
        frame, bufs = next((c, b) for c, b in got if c["type"] == "frame")
        assert bufs[0][:2] == b"\xff\xd8"
        v._on_msg(v, "{not json", [])
        assert got[-1][0]["type"] == "error"
    finally:
        v.close()


# ------------------------------------------------------------------------------------ CLI
def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "relightjax.cli", "view", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_cli_bad_input_is_one_sentence_and_exit_2(tmp_path):
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    try:
        cases = [([demo_scene_path(), "--port", str(busy.getsockname()[1])], "--port"),
                 ([demo_scene_path(), "--port", "70000"], "--port"),
                 ([demo_scene_path(), str(tmp_path / "none.yaml")], "none.yaml"),
                 ([demo_scene_path(), "--save-dir", str(tmp_path / "nope")], "--save-dir"),
                 ([demo_scene_path(), "--host", "no such host.invalid"], "--host")]
        for args, word in cases:
            r = _cli(*args)
            assert r.returncode == 2, (args, r.stderr)
            lines = r.stderr.strip().splitlines()
            assert len(lines) == 1 and word in lines[0] and "Traceback" not in r.stderr, r.stderr
    finally:
        busy.close()


def test_cli_serves_and_stops_on_ctrl_c():
    p = subprocess.Popen([sys.executable, "-m", "relightjax.cli", "view", demo_scene_path(), "--port", "0",
                          "--sun-samples", "2", "--interreflection", "off"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        t_end = time.monotonic() + 180
        while "http://" not in line and time.monotonic() < t_end and p.poll() is None:
            line = p.stdout.readline()
        assert "http://127.0.0.1:" in line and "token=" in line, (line, p.poll())
        url = line[line.index("http://"):].strip()
        assert http_get(url)[0] == 200
        assert http_get(url.split("?")[0])[0] == 403
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=30) == 0
        assert "Traceback" not in p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
