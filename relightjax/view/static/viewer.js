// relightjax viewer front end: one plain ES module, no build step, shared by the page that
// `relightjax view` serves (mountStandalone) and the notebook widget (anywidget's default export).
//
// Protocol (relightjax/view/session.py): the page sends {type: "params", seq, params} with
// params = {lighting: <a lighting file's mapping>, mode, exposure}; the session answers with
// {type: "frame", seq, format, ...} + the encoded image, which the page acknowledges with
// {type: "ack", seq} once painted. The page keeps at most one params message outstanding: input
// that arrives meanwhile only marks the newest state dirty, and it is sent when the frame of the
// previous one arrives (before it is decoded, so the next render overlaps the decode and draw).
// So a burst of input costs at most two renders.
//
// The page's own input-to-paint timer: for every frame, the time from the first input event
// folded into its params to the end of drawImage ("paint") and to the next animation frame
// ("present"); shown in the status line and kept in api.latencies / api.presentLatencies.

const CSS = `
.rjv { display: flex; gap: 12px; font: 13px/1.35 system-ui, sans-serif; color: #ddd; background: #1e1e1e;
  padding: 10px; box-sizing: border-box; align-items: flex-start; flex-wrap: wrap; }
.rjv-stage { position: relative; flex: 1 1 480px; min-width: 240px; }
.rjv-stage canvas { width: 100%; height: auto; display: block; background: #000; cursor: grab; touch-action: none; }
.rjv-handle { position: absolute; width: 16px; height: 16px; margin: -8px 0 0 -8px; border-radius: 50%;
  border: 2px solid #fff; background: rgba(255, 200, 40, .8); cursor: move; box-shadow: 0 0 4px #000; touch-action: none; }
.rjv-panel { flex: 0 0 290px; display: flex; flex-direction: column; gap: 8px; }
.rjv fieldset { border: 1px solid #444; border-radius: 4px; padding: 4px 8px 8px; margin: 0; }
.rjv legend { padding: 0 4px; color: #aaa; }
.rjv label { display: grid; grid-template-columns: 78px 1fr 46px; align-items: center; gap: 6px; }
.rjv input[type=range] { width: 100%; }
.rjv output { text-align: right; font-variant-numeric: tabular-nums; color: #bbb; }
.rjv button { background: #333; color: #ddd; border: 1px solid #555; border-radius: 3px; padding: 3px 8px; cursor: pointer; }
.rjv button:hover { background: #444; }
.rjv .rjv-row { display: flex; gap: 6px; flex-wrap: wrap; align-items: center; }
.rjv .rjv-status { font-variant-numeric: tabular-nums; color: #9c9; min-height: 2.7em; white-space: pre-line; }
.rjv .rjv-error { color: #f88; }
.rjv canvas.rjv-dome { width: 150px; height: 150px; cursor: crosshair; background: #123; border-radius: 50%; touch-action: none; }
`;

const DEG = Math.PI / 180;
const clamp = (x, a, b) => Math.min(b, Math.max(a, x));
const median = (xs) => { if (!xs.length) return NaN; const s = [...xs].sort((a, b) => a - b); const m = s.length >> 1;
  return s.length % 2 ? s[m] : 0.5 * (s[m - 1] + s[m]); };
const srgbToLin = (c) => (c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4));
const linToSrgb = (c) => (c <= 0.0031308 ? 12.92 * c : 1.055 * Math.pow(c, 1 / 2.4) - 0.055);
const hexToLin = (h) => [1, 3, 5].map((i) => srgbToLin(parseInt(h.slice(i, i + 2), 16) / 255));
const linToHex = (c) => "#" + c.map((x) => Math.round(clamp(linToSrgb(clamp(x, 0, 1)), 0, 1) * 255)
  .toString(16).padStart(2, "0")).join("");

function splitColour(rgb) { // irradiance -> (colour with max 1, intensity)
  const m = Math.max(rgb[0], rgb[1], rgb[2]);
  return m > 0 ? { colour: rgb.map((x) => x / m), intensity: m } : { colour: [1, 1, 1], intensity: 0 };
}

function h(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(e.dataset, v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c);
  return e;
}

// ---- camera maths (OpenCV: x_cam = R x_world + t, pixel ~ K x_cam; distortion ignored) -------
function matVec(M, v) { return M.map((row) => row[0] * v[0] + row[1] * v[1] + row[2] * v[2]); }
function matTVec(M, v) { return [0, 1, 2].map((j) => M[0][j] * v[0] + M[1][j] * v[1] + M[2][j] * v[2]); }
function project(cam, p) {
  const c = matVec(cam.R, p).map((x, i) => x + cam.t[i]);
  if (c[2] <= 1e-9) return null;
  const q = matVec(cam.K, c);
  return { u: q[0] / q[2], v: q[1] / q[2], z: c[2] };
}
function unproject(cam, u, v, z) {
  const [[fx, s, cx], [, fy, cy]] = cam.K;
  const y = (v - cy) / fy, x = (u - cx - s * y) / fx;
  const c = [x * z, y * z, z].map((a, i) => a - cam.t[i]);
  return matTVec(cam.R, c);
}

// ---- the viewer ------------------------------------------------------------------------------
export function createViewer(el, transport) {
  const api = { latencies: [], presentLatencies: [], breakdown: [], framesPainted: 0, framesByFormat: { jpeg: 0, png: 0 },
    lastFrame: null, errors: [], downloads: [], saved: [], connected: false, closed: null };
  let cam = null, W = 0, H = 0;
  let state = null; // {ambient: {colour, intensity}, lights: [...], mode, exposure, selected}
  let seq = 0, outstanding = null, dirty = false, firstInput = null, undrawn = 0;
  const inputTimes = new Map();
  let drawing = Promise.resolve();

  if (!document.getElementById("rjv-style")) document.head.append(h("style", { id: "rjv-style" }, CSS));
  const canvas = h("canvas", { dataset: { role: "image" } });
  const ctx = canvas.getContext("2d");
  const stage = h("div", { class: "rjv-stage" }, canvas);
  const controls = h("div", { class: "rjv-panel" });
  const status = h("div", { class: "rjv-status", dataset: { role: "status" } }, "connecting ...");
  const errorLine = h("div", { class: "rjv-error", dataset: { role: "error" } });
  const root = h("div", { class: "rjv" }, stage, controls);
  el.replaceChildren(root);

  // -- parameters <-> the lighting-file mapping ------------------------------------------------
  function fromParams(p) {
    const a = splitColour(p.lighting.ambient);
    const lights = p.lighting.lights.map((L) => {
      if (L.type === "sun") {
        const d = L.direction, c = splitColour(L.irradiance);
        return { type: "sun", azimuth: Math.atan2(d[1], d[0]) / DEG, elevation: Math.asin(clamp(d[2], -1, 1)) / DEG,
          colour: c.colour, intensity: c.intensity, diameter: L.angular_diameter_deg || 0 };
      }
      const c = splitColour(L.intensity);
      return { type: "point", position: [...L.position], colour: c.colour, intensity: c.intensity };
    });
    return { ambient: { colour: a.colour, intensity: a.intensity }, lights, mode: p.mode, exposure: p.exposure,
      selected: lights.findIndex((L) => L.type === "sun") };
  }
  function toParams() {
    const lights = state.lights.map((L) => {
      if (L.type === "sun") {
        const az = L.azimuth * DEG, el = L.elevation * DEG;
        const out = { type: "sun", direction: [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)],
          irradiance: L.colour.map((c) => c * L.intensity) };
        if (L.diameter > 0) out.angular_diameter_deg = L.diameter;
        return out;
      }
      return { type: "point", position: L.position, intensity: L.colour.map((c) => c * L.intensity) };
    });
    return { lighting: { ambient: state.ambient.colour.map((c) => c * state.ambient.intensity), lights },
      mode: state.mode, exposure: state.exposure };
  }
  api.params = () => (state ? toParams() : null);

  // -- sending: at most one params message outstanding ------------------------------------------
  function changed() {
    if (firstInput === null) firstInput = performance.now();
    dirty = true;
    drawOverlay();
    trySend();
  }
  function trySend() {
    if (!dirty || outstanding !== null || !api.connected) return;
    seq += 1;
    inputTimes.set(seq, firstInput);
    firstInput = null;
    dirty = false;
    outstanding = seq;
    transport.send({ type: "params", seq, params: toParams() });
  }
  api.input = changed; // for scripted input (benchmarks)
  // params pending, sent without a frame yet, or frames received and not yet painted
  api.busy = () => outstanding !== null || dirty || undrawn > 0;

  // -- receiving ---------------------------------------------------------------------------------
  function onMessage(msg, bytes) {
    if (msg.type === "hello") {
      W = msg.width; H = msg.height; cam = { K: msg.K, R: msg.R, t: msg.t };
      canvas.width = W; canvas.height = H;
      if (state === null) state = fromParams(msg.params);
      seq = Math.max(seq, 0);
      api.connected = true; api.hello = msg;
      buildControls();
      if (seq > 0) { dirty = true; trySend(); }
    } else if (msg.type === "frame") {
      const tRecv = performance.now();
      // the newest input goes out now, so the next render overlaps this frame's decode and draw
      if (outstanding !== null && msg.seq >= outstanding) { outstanding = null; trySend(); }
      const blob = new Blob([bytes], { type: msg.format === "png" ? "image/png" : "image/jpeg" });
      undrawn += 1;
      drawing = drawing.then(() => createImageBitmap(blob)).then((bmp) => {
        ctx.drawImage(bmp, 0, 0);
        bmp.close();
        const t = performance.now();
        const t0 = inputTimes.get(msg.seq);
        inputTimes.delete(msg.seq);
        if (t0 !== undefined && t0 !== null) {
          const lat = t - t0;
          api.latencies.push(lat);
          // where the time went: input -> frame received (render, encode, socket) -> painted
          api.breakdown.push({ total: lat, received: tRecv - t0, decodeDraw: t - tRecv, render: msg.render_ms,
            encode: msg.encode_ms });
          if (api.breakdown.length > 20000) api.breakdown.splice(0, 10000);
          requestAnimationFrame(() => api.presentLatencies.push(performance.now() - t0));
          if (api.latencies.length > 20000) api.latencies.splice(0, 10000);
          if (api.presentLatencies.length > 20000) api.presentLatencies.splice(0, 10000);
        }
        api.framesPainted += 1;
        api.framesByFormat[msg.format] = (api.framesByFormat[msg.format] || 0) + 1;
        api.lastFrame = msg;
        transport.send({ type: "ack", seq: msg.seq });
        showStatus();
      }).catch((e) => showError(`could not draw a frame: ${e}`)).finally(() => { undrawn -= 1; });
    } else if (msg.type === "error") {
      showError(msg.message);
      if (msg.seq !== undefined && outstanding !== null && msg.seq >= outstanding) { outstanding = null; trySend(); }
    } else if (msg.type === "download") {
      const url = URL.createObjectURL(new Blob([bytes], { type: msg.mime }));
      const a = h("a", { href: url, download: msg.name });
      document.body.append(a); a.click(); a.remove();
      setTimeout(() => URL.revokeObjectURL(url), 60000);
      api.downloads.push(msg.name);
      showError("");
      status.textContent = `downloaded ${msg.name}`;
    } else if (msg.type === "saved") {
      api.saved.push(msg.name);
      status.textContent = `saved ${msg.name} in the viewer's folder`;
    } else if (msg.type === "stats") {
      api.stats = msg;
    }
  }
  let lastRender = 0;
  function showStatus() {
    const last = api.latencies.slice(-50);
    const f = api.lastFrame;
    if (f.format === "jpeg") lastRender = f.render_ms;
    status.textContent = `input→paint ${last.length ? median(last).toFixed(1) : "–"} ms (median of last ${last.length})`
      + `\n${f.format === "png" ? "png (lossless)" : "jpeg"} ${W}×${H} · render ${lastRender.toFixed(1)} ms`
      + ` · encode ${f.encode_ms.toFixed(1)} ms`;
  }
  function showError(text) {
    errorLine.textContent = text;
    if (text) api.errors.push(text);
  }

  // -- controls ----------------------------------------------------------------------------------
  function slider(label, value, min, max, step, onInput, data = {}) {
    const out = h("output", {}, fmt(value, step));
    const inp = h("input", { type: "range", min, max, step, value, dataset: data });
    inp.addEventListener("input", () => { out.textContent = fmt(+inp.value, step); onInput(+inp.value); changed(); });
    return h("label", {}, label, inp, out);
  }
  function fmt(v, step) { return step >= 1 ? String(Math.round(v)) : v.toFixed(step >= 0.1 ? 1 : 2); }
  function colourInput(obj, data) {
    const inp = h("input", { type: "color", value: linToHex(obj.colour), dataset: data });
    inp.addEventListener("input", () => { obj.colour = hexToLin(inp.value); changed(); });
    return h("label", {}, "colour", inp, h("span"));
  }
  const imax = (x, lo) => Math.max(lo, 3 * x);

  let dome = null;
  function buildControls() {
    const c = [];
    const modes = h("div", { class: "rjv-row" });
    for (const m of api.hello.modes) {
      const r = h("input", { type: "radio", name: "rjv-mode-" + uid, value: m, dataset: { role: "mode" } });
      r.checked = state.mode === m;
      r.addEventListener("change", () => { state.mode = m; changed(); });
      modes.append(h("label", { style: "display:inline-flex;gap:3px" }, r, m === "ratio" ? "ratio map" : m));
    }
    c.push(h("fieldset", {}, h("legend", {}, "view"), modes,
      slider("exposure", state.exposure, -5, 5, 0.1, (v) => { state.exposure = v; }, { role: "exposure" })));
    c.push(h("fieldset", {}, h("legend", {}, "ambient"),
      slider("intensity", state.ambient.intensity, 0, imax(state.ambient.intensity, 2), 0.01,
        (v) => { state.ambient.intensity = v; }, { role: "ambient-intensity" }),
      colourInput(state.ambient, { role: "ambient-colour" })));
    dome = h("canvas", { class: "rjv-dome", width: 150, height: 150, dataset: { role: "dome" } });
    c.push(h("fieldset", {}, h("legend", {}, "sky dome (drag a sun)"), dome));
    state.lights.forEach((L, i) => {
      const rm = h("button", { dataset: { role: "remove", index: i } }, "remove");
      rm.addEventListener("click", () => { state.lights.splice(i, 1); fixSelected(); buildControls(); changed(); });
      const d = { index: i };
      if (L.type === "sun") {
        const pick = h("input", { type: "radio", name: "rjv-sel-" + uid, dataset: { role: "select", index: i } });
        pick.checked = state.selected === i;
        pick.addEventListener("change", () => { state.selected = i; drawOverlay(); });
        c.push(h("fieldset", {}, h("legend", {}, pick, ` sun ${i + 1}`),
          slider("azimuth", L.azimuth, -180, 180, 1, (v) => { L.azimuth = v; }, { role: "sun-azimuth", ...d }),
          slider("elevation", L.elevation, -10, 90, 1, (v) => { L.elevation = v; }, { role: "sun-elevation", ...d }),
          slider("intensity", L.intensity, 0, imax(L.intensity, 5), 0.01, (v) => { L.intensity = v; }, { role: "sun-intensity", ...d }),
          colourInput(L, { role: "sun-colour", ...d }),
          slider("diameter°", L.diameter, 0, 10, 0.01, (v) => { L.diameter = v; }, { role: "sun-diameter", ...d }),
          h("div", { class: "rjv-row" }, rm)));
      } else {
        const p = project(cam, L.position);
        const z0 = p ? p.z : 1;
        c.push(h("fieldset", {}, h("legend", {}, `point light ${i + 1} (drag its handle)`),
          slider("depth", z0, 0.01, Math.max(2 * z0, 1), 0.01, (v) => { setDepth(L, v); }, { role: "point-depth", ...d }),
          slider("intensity", L.intensity, 0, imax(L.intensity, 10), 0.01, (v) => { L.intensity = v; }, { role: "point-intensity", ...d }),
          colourInput(L, { role: "point-colour", ...d }), h("div", { class: "rjv-row" }, rm)));
      }
    });
    const addSun = h("button", { dataset: { role: "add-sun" } }, "add sun");
    addSun.addEventListener("click", () => {
      state.lights.push({ type: "sun", azimuth: 45, elevation: 45, colour: [1, 1, 1], intensity: 2, diameter: 0.53 });
      fixSelected(state.lights.length - 1); buildControls(); changed();
    });
    const addPoint = h("button", { dataset: { role: "add-point" } }, "add point light");
    addPoint.addEventListener("click", () => {
      const z = Math.max(0.1, 0.8 * Math.abs(cam.t[2]));
      state.lights.push({ type: "point", position: unproject(cam, W / 2, H / 3, z), colour: [1, 1, 1], intensity: 2 });
      buildControls(); changed();
    });
    const saveL = h("button", { dataset: { role: "save-lighting" } }, "save lighting");
    saveL.addEventListener("click", () => transport.send({ type: "save_lighting" }));
    const saveI = h("button", { dataset: { role: "save-image" } }, "save image");
    saveI.addEventListener("click", () => transport.send({ type: "save_image" }));
    c.push(h("div", { class: "rjv-row" }, addSun, addPoint));
    c.push(h("div", { class: "rjv-row" }, saveL, saveI));
    c.push(status, errorLine);
    controls.replaceChildren(...c);
    bindDome();
    drawOverlay();
  }
  const uid = Math.random().toString(36).slice(2);
  function fixSelected(prefer) {
    if (prefer !== undefined) { state.selected = prefer; return; }
    if (!(state.lights[state.selected] && state.lights[state.selected].type === "sun"))
      state.selected = state.lights.findIndex((L) => L.type === "sun");
  }
  function syncSliders() { // after a drag: show the new values on the sliders
    for (const inp of controls.querySelectorAll("input[type=range]")) {
      const i = +inp.dataset.index, L = state.lights[i];
      let v = null;
      if (inp.dataset.role === "sun-azimuth") v = L.azimuth;
      else if (inp.dataset.role === "sun-elevation") v = L.elevation;
      else if (inp.dataset.role === "point-depth") { const p = project(cam, L.position); v = p ? p.z : null; }
      if (v !== null) { inp.value = v; inp.nextElementSibling.textContent = fmt(+inp.value, +inp.step); }
    }
  }

  // -- the sky dome: centre = zenith, rim = horizon, angle = azimuth (counter-clockwise from +x)
  function drawDome() {
    if (!dome) return;
    const g = dome.getContext("2d"), R = 70, cx = 75, cy = 75;
    g.clearRect(0, 0, 150, 150);
    g.strokeStyle = "#456";
    for (const e of [0, 30, 60]) { g.beginPath(); g.arc(cx, cy, R * (90 - e) / 90, 0, 2 * Math.PI); g.stroke(); }
    state.lights.forEach((L, i) => {
      if (L.type !== "sun") return;
      const r = R * (90 - L.elevation) / 90, a = L.azimuth * DEG;
      g.fillStyle = linToHex(L.colour);
      g.beginPath(); g.arc(cx + r * Math.cos(a), cy - r * Math.sin(a), i === state.selected ? 7 : 4, 0, 2 * Math.PI); g.fill();
    });
  }
  function bindDome() {
    let active = false;
    const move = (ev) => {
      const L = state.lights[state.selected];
      if (!L || L.type !== "sun") return;
      const b = dome.getBoundingClientRect();
      const x = (ev.clientX - b.left) * 150 / b.width - 75, y = (ev.clientY - b.top) * 150 / b.height - 75;
      L.azimuth = Math.atan2(-y, x) / DEG;
      L.elevation = clamp(90 * (1 - Math.hypot(x, y) / 70), -10, 90);
      syncSliders(); changed();
    };
    dome.addEventListener("pointerdown", (ev) => { active = true; dome.setPointerCapture(ev.pointerId); move(ev); });
    dome.addEventListener("pointermove", (ev) => { if (active) move(ev); });
    dome.addEventListener("pointerup", () => { active = false; });
  }

  // -- the image: point-light handles (drag in the image plane at constant depth); dragging
  //    elsewhere turns the selected sun (x: azimuth, y: elevation)
  const handles = [];
  function drawOverlay() {
    drawDome();
    if (!cam) return;
    const s = canvas.clientWidth / W || 1;
    let k = 0;
    state.lights.forEach((L, i) => {
      if (L.type !== "point") return;
      const p = project(cam, L.position);
      if (!handles[k]) { handles[k] = h("div", { class: "rjv-handle", dataset: { role: "handle" } }); stage.append(handles[k]); bindHandle(handles[k]); }
      const e = handles[k++];
      e.dataset.index = i;
      e.style.display = p ? "" : "none";
      if (p) { e.style.left = `${p.u * s}px`; e.style.top = `${p.v * s}px`; }
    });
    for (; k < handles.length; k++) handles[k].style.display = "none";
  }
  function setDepth(L, z) {
    const p = project(cam, L.position);
    const u = p ? p.u : W / 2, v = p ? p.v : H / 2;
    L.position = unproject(cam, u, v, z);
  }
  function bindHandle(e) {
    let active = false;
    e.addEventListener("pointerdown", (ev) => { active = true; e.setPointerCapture(ev.pointerId); ev.stopPropagation(); });
    e.addEventListener("pointermove", (ev) => {
      if (!active) return;
      const L = state.lights[+e.dataset.index], p = project(cam, L.position);
      const b = canvas.getBoundingClientRect(), s = W / b.width;
      L.position = unproject(cam, (ev.clientX - b.left) * s, (ev.clientY - b.top) * s, p ? p.z : 1);
      changed();
    });
    e.addEventListener("pointerup", () => { active = false; });
  }
  let orbit = null;
  canvas.addEventListener("pointerdown", (ev) => {
    const L = state && state.lights[state.selected];
    if (!L || L.type !== "sun") return;
    orbit = { x: ev.clientX, y: ev.clientY, az: L.azimuth, el: L.elevation };
    canvas.setPointerCapture(ev.pointerId);
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!orbit) return;
    const L = state.lights[state.selected];
    L.azimuth = ((orbit.az - 0.4 * (ev.clientX - orbit.x) + 540) % 360) - 180;
    L.elevation = clamp(orbit.el - 0.3 * (ev.clientY - orbit.y), -10, 90);
    syncSliders(); changed();
  });
  canvas.addEventListener("pointerup", () => { orbit = null; });
  const ro = new ResizeObserver(() => drawOverlay());
  ro.observe(canvas);

  transport.onMessage(onMessage);
  transport.onClose((why) => { api.connected = false; api.closed = why; status.textContent = `disconnected: ${why}`; });
  api.destroy = () => { ro.disconnect(); transport.close(); };
  return api;
}

// ---- transports --------------------------------------------------------------------------------
function websocketTransport(url) {
  const ws = new WebSocket(url);
  ws.binaryType = "arraybuffer";
  let handler = () => {}, closer = () => {};
  const queue = [];
  ws.onopen = () => { for (const m of queue.splice(0)) ws.send(m); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") { handler(JSON.parse(ev.data), null); return; }
    const dv = new DataView(ev.data), n = dv.getUint32(0, true);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(ev.data, 4, n)));
    handler(header, new Uint8Array(ev.data, 4 + n));
  };
  ws.onclose = (ev) => closer(ev.code === 4001 ? "another page took over this viewer" : `closed (${ev.code})`);
  return {
    send(obj) { const m = JSON.stringify(obj); if (ws.readyState === 1) ws.send(m); else queue.push(m); },
    onMessage(cb) { handler = cb; },
    onClose(cb) { closer = cb; },
    close() { ws.close(); },
    socket: ws,
  };
}

export function mountStandalone(el, { token }) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const t = websocketTransport(`${proto}//${location.host}/ws?token=${encodeURIComponent(token)}`);
  const api = createViewer(el, t);
  api.socket = t.socket;
  window.relightViewer = api;
  return api;
}

// ---- anywidget: the same viewer over the widget's custom messages ------------------------------
function widgetTransport(model) {
  let handler = () => {};
  const onMsg = (msg, buffers) => {
    const b = buffers && buffers.length ? buffers[0] : null;
    handler(msg, b ? new Uint8Array(b.buffer, b.byteOffset, b.byteLength) : null);
  };
  model.on("msg:custom", onMsg);
  return {
    send(obj) { model.send(obj); },
    onMessage(cb) { handler = cb; },
    onClose() {},
    close() { model.off("msg:custom", onMsg); },
  };
}

export default {
  render({ model, el }) {
    const t = widgetTransport(model);
    const api = createViewer(el, t);
    el.relightViewer = api;
    window.relightViewer = api;
    model.send({ type: "ready" });
    return () => api.destroy();
  },
};
