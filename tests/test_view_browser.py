"""The viewer page in a real browser: Debian's chromium driven by Playwright (no browser download).

Skipped, with the reason in pytest's summary, only where chromium or Playwright is absent
(``.ci/run`` installs chromium). Pixels are read back from the page's canvas (``toDataURL``, a
PNG) once the lossless frame of the parameters under test has been painted, so they can be
compared exactly with what the session renders for the page's own parameters.

Set ``RELIGHTJAX_VIEW_SCREENSHOTS=docs`` to write the screenshot taken after the sky-dome drag
into ``docs/viewer_screenshot.jpg`` (the picture in docs/viewer.md).
"""

from __future__ import annotations

import base64
import os
import shutil

import cv2
import numpy as np
import pytest

CHROMIUM = shutil.which("chromium")
if CHROMIUM is None:
    pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)", allow_module_level=True)
pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
pytest.importorskip("starlette")
from playwright.sync_api import sync_playwright  # noqa: E402

from relightjax.bake import BakeOptions  # noqa: E402
from relightjax.demo import demo_scene_path  # noqa: E402
from relightjax.pipeline import prepare  # noqa: E402
from relightjax.scene import load_lighting, load_scene, parse_lighting  # noqa: E402
from relightjax.view.server import ViewServer  # noqa: E402
from relightjax.view.session import ViewSession  # noqa: E402

TIMEOUT_MS = 60_000
DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


@pytest.fixture(scope="module")
def prep():
    return prepare(load_scene(demo_scene_path()), options=BakeOptions(sun_samples=8))


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def server(prep):
    srv = ViewServer(ViewSession(prep), port=0).start()
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture
def page(browser, server):
    ctx = browser.new_context(viewport={"width": 1280, "height": 720}, accept_downloads=True)
    pg = ctx.new_page()
    errors = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(server.url)
    pg.wait_for_function("window.relightViewer && window.relightViewer.framesPainted > 0", timeout=TIMEOUT_MS)
    yield pg
    ctx.close()
    assert errors == [], errors


def wait_lossless(pg, after_seq=None):
    """Wait until the page painted the PNG frame of its newest parameters (input has stopped)."""
    pg.wait_for_function(
        "([s]) => { const v = window.relightViewer, f = v.lastFrame; return f && f.format === 'png' && "
        "(s === null || f.seq > s) && !v.busy(); }", arg=[after_seq], timeout=TIMEOUT_MS)


def canvas_rgb(pg) -> np.ndarray:
    url = pg.evaluate("document.querySelector('[data-role=image]').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].astype(int)


def session_rgb(server, pg) -> np.ndarray:
    """What the session renders for the page's current parameters (the oracle of the canvas)."""
    lighting, params = _parse(pg.evaluate("window.relightViewer.params()"))
    rgb, _, _ = server.session.render(server.session.snap(lighting), params, lossless=True)
    return rgb.astype(int)


def _parse(p):
    from relightjax.view.session import parse_params

    return parse_params(p)


def last_seq(pg):
    return pg.evaluate("window.relightViewer.lastFrame.seq")


def set_slider(pg, role, value, index=None):
    sel = f"input[data-role={role}]" + (f"[data-index='{index}']" if index is not None else "")
    pg.locator(sel).first.fill(str(value))


def test_first_frame_appears_and_is_the_sessions_frame(page, server):
    wait_lossless(page)
    got = canvas_rgb(page)
    assert got.shape == (480, 640, 3)
    assert got.std() > 10  # a photo, not a blank canvas
    assert np.abs(got - session_rgb(server, page)).max() <= 1


def screenshot(page, tmp_path):
    shot = tmp_path / "viewer.jpg"
    page.screenshot(path=str(shot), type="jpeg", quality=85)
    assert shot.stat().st_size > 10_000
    if os.environ.get("RELIGHTJAX_VIEW_SCREENSHOTS") == "docs":
        shutil.copy(shot, os.path.join(DOCS, "viewer_screenshot.jpg"))


def test_sun_intensity_slider_changes_the_sunlit_pixels(page, server, prep):
    """Halving the sun's intensity must change the pixels its baked unit term lights by far more
    than those in its shadow (which see the ambient, and the sun only through bounce light when
    the bake has interreflections)."""
    wait_lossless(page)
    before = canvas_rgb(page)
    s0 = last_seq(page)
    set_slider(page, "sun-intensity", 1.5, 0)
    wait_lossless(page, s0)
    after = canvas_rgb(page)
    term = np.asarray(prep.bake.sun_terms)[0]
    valid = np.asarray(prep.gbuffer.tri_id) >= 0
    diff = np.abs(after - before).max(-1)
    shadow = valid & (term == 0)
    lit = valid & (term > 0.2) & (before.max(-1) < 250)  # not clipped before
    assert shadow.sum() > 1000 and lit.sum() > 10000  # the scene has both
    assert np.median(diff[lit]) > 8, np.median(diff[lit])
    assert np.median(diff[shadow]) < np.median(diff[lit]) / 4, (np.median(diff[shadow]), np.median(diff[lit]))
    assert np.abs(after - session_rgb(server, page)).max() <= 1


def test_dragging_the_sun_on_the_sky_dome_changes_pixels(page, server, tmp_path):
    wait_lossless(page)
    before = canvas_rgb(page)
    d0 = page.evaluate("window.relightViewer.params().lighting.lights[0].direction")
    s0 = last_seq(page)
    box = page.locator("[data-role=dome]").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx - 30, cy + 20)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(cx - 30 + 6 * k, cy + 20 - 5 * k)
    page.mouse.up()
    wait_lossless(page, s0)
    d1 = page.evaluate("window.relightViewer.params().lighting.lights[0].direction")
    assert np.degrees(np.arccos(np.clip(np.dot(d0, d1), -1, 1))) > 10
    after = canvas_rgb(page)
    assert (np.abs(after - before).max(-1) > 10).mean() > 0.02  # shadows moved
    assert np.abs(after - session_rgb(server, page)).max() <= 1
    screenshot(page, tmp_path)  # the page after a drag, its timer showing


def test_dragging_a_point_light_handle_moves_it_in_the_image_plane(page, server):
    page.locator("[data-role=add-point]").click()
    page.wait_for_function("window.relightViewer.params().lighting.lights.length === 2")
    wait_lossless(page)
    before = canvas_rgb(page)
    handle = page.locator("[data-role=handle]").first
    b = handle.bounding_box()
    x0, y0 = b["x"] + b["width"] / 2, b["y"] + b["height"] / 2
    p0 = page.evaluate("window.relightViewer.params().lighting.lights[1].position")
    s0 = last_seq(page)
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 - 12 * k, y0 + 8 * k)
    page.mouse.up()
    wait_lossless(page, s0)
    p1 = np.asarray(page.evaluate("window.relightViewer.params().lighting.lights[1].position"))
    assert np.linalg.norm(p1 - p0) > 0.05
    # the light sits under the pointer: project it with the scene's camera
    cam = server.session.prepared.scene.camera
    c = cam.R @ p1 + cam.t
    uv = (cam.K @ c)[:2] / c[2]
    canvas = page.locator("[data-role=image]").bounding_box()
    scale = canvas["width"] / 640
    assert np.allclose(uv, [(x0 - 120 - canvas["x"]) / scale, (y0 + 80 - canvas["y"]) / scale], atol=2.0)
    after = canvas_rgb(page)
    assert (np.abs(after - before).max(-1) > 5).mean() > 0.02
    assert np.abs(after - session_rgb(server, page)).max() <= 1


def test_a_burst_of_200_input_events_renders_at_most_5_frames(page, server):
    wait_lossless(page)
    s0 = last_seq(page)
    st = server.session.stats
    before, sent0 = st["frames"], st["jpeg"] + st["png"]
    page.evaluate("""() => {
        const el = document.querySelector('input[data-role=ambient-intensity]');
        for (let i = 0; i < 200; i++) {
            el.value = String(0.1 + 0.004 * i);
            el.dispatchEvent(new Event('input', {bubbles: true}));
        }
    }""")
    wait_lossless(page, s0)
    rendered = st["frames"] - before  # jitted frame calls
    sent = st["jpeg"] + st["png"] - sent0  # frames put on the socket (the lossless one included)
    assert sent <= 5, sent
    assert 1 <= rendered <= 5, rendered
    # the newest parameters were rendered: the slider's last value is the session's ambient
    amb = server.session.params["lighting"]["ambient"]
    want = float(page.evaluate("+document.querySelector('input[data-role=ambient-intensity]').value"))
    assert max(amb) == pytest.approx(want, rel=1e-5)


def test_the_pages_input_to_paint_timer_reports_a_number(page):
    wait_lossless(page)
    n0 = page.evaluate("window.relightViewer.latencies.length")
    for v in (20, 30, 40):
        s0 = last_seq(page)
        set_slider(page, "sun-elevation", v, 0)
        wait_lossless(page, s0)
    lat = page.evaluate("window.relightViewer.latencies")[n0:]
    assert len(lat) >= 3
    assert all(0 < x < 10_000 for x in lat)
    text = page.locator("[data-role=status]").inner_text()
    assert "input→paint" in text and any(ch.isdigit() for ch in text.split("ms")[0])


def test_a_second_page_takes_over_and_the_first_is_told(page, server, browser):
    ctx = browser.new_context()
    second = ctx.new_page()
    try:
        second.goto(server.url)
        second.wait_for_function("window.relightViewer && window.relightViewer.framesPainted > 0",
                                 timeout=TIMEOUT_MS)
        page.wait_for_function("window.relightViewer.closed !== null", timeout=TIMEOUT_MS)
        assert "took over" in page.locator("[data-role=status]").inner_text() + " ".join(
            page.evaluate("window.relightViewer.errors"))
        # the first page's input no longer reaches the session; the second one's does
        frames = server.session.stats["frames"]
        set_slider(page, "exposure", 1.0)
        page.wait_for_timeout(500)
        assert server.session.stats["frames"] == frames
        s0 = last_seq(second)
        set_slider(second, "exposure", -1.0)
        wait_lossless(second, s0)
        assert server.session.params["exposure"] == pytest.approx(-1.0)
    finally:
        ctx.close()


def test_save_lighting_and_image_are_downloads(page, tmp_path):
    set_slider(page, "sun-intensity", 2.0, 0)
    wait_lossless(page)
    with page.expect_download(timeout=TIMEOUT_MS) as dl:
        page.locator("[data-role=save-lighting]").click()
    path = tmp_path / dl.value.suggested_filename
    dl.value.save_as(path)
    saved = load_lighting(path)  # what `relightjax relight` reads
    want = parse_lighting(page.evaluate("window.relightViewer.params().lighting"), "<page>", key_prefix="")
    assert np.allclose(np.asarray(saved.sun_irradiance), np.asarray(want.sun_irradiance), rtol=1e-6)
    assert np.allclose(np.asarray(saved.sun_direction), np.asarray(want.sun_direction), atol=1e-6)
    with page.expect_download(timeout=TIMEOUT_MS) as dl:
        page.locator("[data-role=save-image]").click()
    img = cv2.imread(dl.value.path())
    assert img.shape == (480, 640, 3)
    assert np.abs(img[..., ::-1].astype(int) - canvas_rgb(page)).max() <= 1


def test_the_widget_front_end_draws_the_sessions_frames(browser, prep):
    """The anywidget path of viewer.js (its default export) in chromium, with a stand-in for the
    notebook's widget model: ``model.send`` and ``msg:custom`` relayed to a real
    ``relightjax.view.Viewer`` in this process (not a Jupyter kernel: that comm is not tested)."""
    import base64 as b64
    import json
    import queue

    pytest.importorskip("anywidget")
    from relightjax.view import Viewer

    v = Viewer(prep)
    outbox: queue.Queue = queue.Queue()
    v.send = lambda content, buffers=None: outbox.put(
        [content, [b64.b64encode(bytes(b)).decode() for b in (buffers or [])]])
    ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    pg = ctx.new_page()
    try:
        pg.route("http://widget.test/", lambda r: r.fulfill(content_type="text/html", body=WIDGET_PAGE))
        pg.route("http://widget.test/viewer.js",
                 lambda r: r.fulfill(content_type="text/javascript", body=open(v._esm).read()
                                     if os.path.exists(str(v._esm)) else str(v._esm)))
        pg.expose_function("pySend", lambda text: v._on_msg(v, json.loads(text), []))

        def poll():
            items = []
            while not outbox.empty():
                items.append(outbox.get())
            return json.dumps(items)

        pg.expose_function("pyPoll", poll)
        pg.goto("http://widget.test/")
        pg.wait_for_function("window.relightViewer && window.relightViewer.framesPainted > 0", timeout=TIMEOUT_MS)
        wait_lossless(pg)
        s0 = last_seq(pg)
        set_slider(pg, "sun-intensity", 1.0, 0)
        wait_lossless(pg, s0)
        lighting, params = _parse(pg.evaluate("window.relightViewer.params()"))
        want, _, _ = v.session.render(v.session.snap(lighting), params, lossless=True)
        assert np.abs(canvas_rgb(pg) - want.astype(int)).max() <= 1
        assert v.session.params["lighting"]["lights"][0]["irradiance"] == pytest.approx([1.0, 2.9 / 3, 0.9],
                                                                                          rel=1e-5)
    finally:
        ctx.close()
        v.close()


WIDGET_PAGE = """<!doctype html><html><body><div id="app"></div><script type="module">
const listeners = [];
const model = { on(ev, cb) { if (ev === "msg:custom") listeners.push(cb); },
                off(ev, cb) { const i = listeners.indexOf(cb); if (i >= 0) listeners.splice(i, 1); },
                send(msg) { window.pySend(JSON.stringify(msg)); } };
const mod = await import("./viewer.js");
mod.default.render({ model, el: document.getElementById("app") });
const unb64 = (s) => { const u = Uint8Array.from(atob(s), (c) => c.charCodeAt(0)); return new DataView(u.buffer); };
setInterval(async () => {
  for (const [msg, bufs] of JSON.parse(await window.pyPoll())) listeners.forEach((cb) => cb(msg, bufs.map(unb64)));
}, 5);
</script></body></html>"""
