"""The viewer page driven in chromium: input-to-paint and memory over many input events (issue 15).

A ``ViewSession`` on the bundled (crude) scene scaled to ``--mp`` megapixels (or, with
``--mesh synthetic``, the 102k-triangle ground + 5 icospheres of ``relightjax.bench``) is served
by ``ViewServer`` in this process and the page is opened in Debian's chromium (Playwright). Then:

1. latency, for the sun's azimuth (a full shadow pass per frame) and the ambient intensity
   (cached terms re-weighted): ``isolated``, ``--samples`` slider moves one at a time (the next
   ``--gap-ms`` after the previous frame was painted); ``drag``, ``--drag-events`` input events
   one per animation frame (60 Hz, as a pointer drag delivers them), folded into the newest
   parameters while a frame renders. Input-to-paint is the page's own timer (from the first
   input event folded into a frame's parameters to the end of ``drawImage``; ``present`` adds
   the wait for the next animation frame), with a median breakdown (input -> frame received,
   decode + draw, the session's render and encode);
2. the peer in the same run: the same parameters rendered and JPEG-encoded by the session
   directly (no browser, no socket), the floor of what the page can show;
3. memory: ``--events`` input events on the azimuth slider, one every ``--event-ms`` ms (faster
   than frames render: most are folded into newer parameters), with this process's resident
   memory (the server: session, XLA, starlette) and the page's JS heap (CDP) sampled every
   1,000 events. Growth is the last sample minus the one after the first 1,000 (warm-up).

Prints one JSON object (and writes ``--json``).

    python benchmarks/viewer.py [--mp 1] [--samples 60] [--events 10000] [--mesh demo|synthetic]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

import numpy as np


def log(s):
    print(s, file=sys.stderr, flush=True)


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def stats(xs) -> dict:
    xs = np.asarray(xs, float)
    if xs.size == 0:
        return {"n": 0}
    return {"n": int(xs.size), "median_ms": float(np.median(xs)), "p90_ms": float(np.percentile(xs, 90)),
            "min_ms": float(xs.min()), "max_ms": float(xs.max())}


def latency_phase(page, args, out, session=None) -> None:
    """Isolated moves and a 60 Hz drag on two sliders; with ``session``, the peer (the session's
    render + JPEG encode alone) in the same run. Fills ``out['latency']``, ``out['peer_session_frame']``."""
    from relightjax.view.session import parse_params

    out["latency"], out["peer_session_frame"] = {}, {}

    def collect(n0, p0):
        lat = page.evaluate("window.relightViewer.latencies")[n0:]
        pres = page.evaluate("window.relightViewer.presentLatencies")[p0:]
        bd = page.evaluate("window.relightViewer.breakdown")[n0:]
        return {"paint": stats(lat), "present": stats(pres),
                "median_breakdown_ms": {k: float(np.median([b[k] for b in bd])) if bd else None
                                        for k in ("received", "decodeDraw", "render", "encode")}}

    def counts():
        return page.evaluate("[window.relightViewer.latencies.length, window.relightViewer.presentLatencies.length]")

    # intensity-only first: once the sun has moved, every frame has its shadow pass
    for kind, role, values in (("intensity_only", "ambient-intensity", lambda i: round(0.2 + 0.01 * (i % 60), 2)),
                               ("sun_moved", "sun-azimuth", lambda i: -150 + (i * 7) % 300)):
        sel = f"input[data-role={role}]"
        n0, p0 = counts()
        for i in range(args.samples + 3):  # the first moves compile (new shapes / cache misses)
            page.evaluate("([sel, v]) => { const e = document.querySelector(sel); e.value = String(v);"
                          " e.dispatchEvent(new Event('input', {bubbles: true})); }", [sel, values(i)])
            page.wait_for_function("!window.relightViewer.busy()", timeout=300_000)
            page.wait_for_timeout(args.gap_ms)
        out["latency"][kind] = {"isolated": collect(n0 + 3, p0 + 3)}
        # a drag: one input event per animation frame (60 Hz), as pointermove delivers them
        n0, p0 = counts()
        page.evaluate("""async ([sel, n, vals]) => {
            const e = document.querySelector(sel);
            for (let i = 0; i < n; i++) {
                await new Promise((r) => requestAnimationFrame(r));
                e.value = String(vals[i % vals.length]);
                e.dispatchEvent(new Event('input', {bubbles: true}));
            }
        }""", [sel, args.drag_events, [values(i) for i in range(50)]])
        page.wait_for_function("!window.relightViewer.busy()", timeout=300_000)
        out["latency"][kind]["drag"] = collect(n0, p0)
        out["latency"][kind]["drag"]["input_events"] = args.drag_events
        for mode in ("isolated", "drag"):
            r = out["latency"][kind][mode]
            log(f"{kind} {mode}: input-to-paint median {r['paint'].get('median_ms', float('nan')):.1f} ms "
                f"(present {r['present'].get('median_ms', float('nan')):.1f}), breakdown {r['median_breakdown_ms']}")
        if session is None:
            continue
        # the peer: the session alone, on the page's last parameters
        lighting, params = parse_params(page.evaluate("window.relightViewer.params()"))
        lighting = session.snap(lighting)  # as the session does with every page message
        ts = []
        for i in range(args.samples):
            if kind == "sun_moved":  # a new direction each call, as on the page
                params["lighting"]["lights"][0]["direction"][0] += 1e-4 * (i + 1)
                lighting, params = parse_params(params)
                lighting = session.snap(lighting)
            t = time.perf_counter()
            session.render(lighting, params, lossless=False)
            ts.append((time.perf_counter() - t) * 1e3)
        out["peer_session_frame"][kind] = stats(ts)
        log(f"{kind}: session frame median {np.median(ts):.1f} ms")


def notebook_main(args) -> dict:
    """The same latency phase on the notebook widget: a notebook that builds ``Viewer(prepare(...))``
    served by Voila (a Jupyter kernel and the widget's comm), driven in chromium."""
    import socket
    import subprocess
    import tempfile

    import nbformat
    from playwright.sync_api import sync_playwright

    from relightjax.bench import machine_info

    code = ("from relightjax.bake import BakeOptions\nfrom relightjax.bench import scaled_scene, synthetic_scene\n"
            "from relightjax.demo import demo_scene_path\nfrom relightjax.pipeline import prepare\n"
            "from relightjax.scene import load_scene\nfrom relightjax.view import Viewer\n"
            f"base = load_scene(demo_scene_path()) if {args.mesh!r} == 'demo' else synthetic_scene(5, 5)\n"
            f"prep = prepare(scaled_scene(base, {args.mp!r}), options=BakeOptions(sun_samples={args.sun_samples}), "
            f"interreflection={args.interreflection!r})\n"
            "Viewer(prep)")
    out = {"benchmark": "viewer", "front": "notebook (Voila)", "mesh": args.mesh, "mp": args.mp,
           "interreflection": args.interreflection, **machine_info()}
    with tempfile.TemporaryDirectory() as tmp:
        nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)]),
                       os.path.join(tmp, "viewer.ipynb"))
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            port = sk.getsockname()[1]
        proc = subprocess.Popen([sys.executable, "-m", "voila", "viewer.ipynb", f"--port={port}", "--no-browser",
                                 "--Voila.ip=127.0.0.1", "--token=", "--Voila.log_level=WARN"], cwd=tmp)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                for _ in range(120):  # until Voila listens
                    try:
                        page.goto(f"http://127.0.0.1:{port}/", timeout=600_000)
                        break
                    except Exception:  # noqa: BLE001 - not listening yet
                        time.sleep(0.5)
                page.wait_for_function("window.relightViewer && window.relightViewer.framesPainted > 0",
                                       timeout=600_000)
                out["width"], out["height"], out["triangles"] = page.evaluate(
                    "[window.relightViewer.hello.width, window.relightViewer.hello.height, "
                    "window.relightViewer.hello.triangles]")
                latency_phase(page, args, out)
                browser.close()
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            f.write(text)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mp", type=float, default=1.0)
    ap.add_argument("--mesh", choices=("demo", "synthetic"), default="demo")
    ap.add_argument("--samples", type=int, default=60, help="slider moves timed per kind of change")
    ap.add_argument("--gap-ms", type=float, default=50.0, help="pause after each painted frame (isolated moves)")
    ap.add_argument("--drag-events", type=int, default=180, help="input events of the 60 Hz drag")
    ap.add_argument("--events", type=int, default=10000)
    ap.add_argument("--event-ms", type=float, default=2.0)
    ap.add_argument("--sun-samples", type=int, default=16)
    ap.add_argument("--interreflection", choices=("auto", "on", "off"), default="auto")
    ap.add_argument("--front", choices=("page", "notebook"), default="page",
                    help="'notebook': the anywidget Viewer in a notebook served by Voila (latency only)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.front == "notebook":
        return notebook_main(args)

    import jax
    from playwright.sync_api import sync_playwright

    from relightjax.bake import BakeOptions
    from relightjax.bench import machine_info, scaled_scene, synthetic_scene
    from relightjax.demo import demo_scene_path
    from relightjax.pipeline import prepare
    from relightjax.scene import load_scene
    from relightjax.view.server import ViewServer
    from relightjax.view.session import ViewSession

    base = load_scene(demo_scene_path()) if args.mesh == "demo" else synthetic_scene(5, 5)
    scene = scaled_scene(base, args.mp)
    t0 = time.perf_counter()
    prep = prepare(scene, options=BakeOptions(sun_samples=args.sun_samples), interreflection=args.interreflection)
    jax.block_until_ready(prep.relighter.albedo)
    out = {"benchmark": "viewer", "mesh": args.mesh, "interreflection": args.interreflection,
           "interreflection_on": bool(getattr(prep, "interreflection", {}).get("on", False)), "width": scene.camera.width, "height": scene.camera.height,
           "triangles": int(scene.mesh.num_triangles), "prepare_s": time.perf_counter() - t0, **machine_info()}
    log(f"prepared {out['width']}x{out['height']}, {out['triangles']} triangles in {out['prepare_s']:.1f} s")
    session = ViewSession(prep)
    server = ViewServer(session, port=0).start()
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("Debian's chromium is needed: apt-get install -y chromium")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(server.url)
            page.wait_for_function("window.relightViewer && window.relightViewer.framesPainted > 0",
                                   timeout=300_000)
            latency_phase(page, args, out, session)

            cdp = page.context.new_cdp_session(page)
            cdp.send("Performance.enable")

            def js_heap_mib():
                m = {x["name"]: x["value"] for x in cdp.send("Performance.getMetrics")["metrics"]}
                return m.get("JSHeapUsedSize", float("nan")) / 2**20

            f0 = session.stats["frames"]
            samples = []
            chunk = 1000
            t_start = time.perf_counter()
            for k in range(0, args.events, chunk):
                n = min(chunk, args.events - k)
                page.evaluate("""async ([n, k0, dt]) => {
                    const e = document.querySelector('input[data-role=sun-azimuth]');
                    for (let i = 0; i < n; i++) {
                        e.value = String(-150 + ((k0 + i) * 3) % 300);
                        e.dispatchEvent(new Event('input', {bubbles: true}));
                        await new Promise((r) => setTimeout(r, dt));
                    }
                }""", [n, k, args.event_ms])
                page.wait_for_function("!window.relightViewer.busy()", timeout=300_000)
                cdp.send("HeapProfiler.collectGarbage")
                import gc

                gc.collect()
                samples.append({"events": k + n, "rss_mib": rss_mib(), "js_heap_mib": js_heap_mib(),
                                "frames": session.stats["frames"] - f0})
                log(f"{k + n} events: rss {samples[-1]['rss_mib']:.1f} MiB, js heap "
                    f"{samples[-1]['js_heap_mib']:.2f} MiB, frames {samples[-1]['frames']}")
            wall = time.perf_counter() - t_start
            ref = samples[0] if len(samples) > 1 else samples[-1]
            out["memory"] = {"events": args.events, "event_ms": args.event_ms, "wall_s": wall,
                             "frames_rendered": samples[-1]["frames"], "samples": samples,
                             "rss_growth_mib": samples[-1]["rss_mib"] - ref["rss_mib"],
                             "js_heap_growth_mib": samples[-1]["js_heap_mib"] - ref["js_heap_mib"]}
            browser.close()
    finally:
        server.stop()
    out["session_stats"] = dict(session.stats)
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, "w") as f:
            f.write(text)
    return out


if __name__ == "__main__":
    main()
