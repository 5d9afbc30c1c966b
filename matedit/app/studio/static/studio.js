// matedit studio: the page. Plain JS, no build step, no dependencies (works offline).
//
// It talks to the studio server over one WebSocket (docs/studio.md: the protocol). Images arrive as linear
// float32 radiance in binary frames; the page applies the exposure and the sRGB display transform itself,
// exactly as matedit.core.color.display (and to_uint8) do, so the exposure needs no server round trip and
// the canvas bytes equal what the Python side would write to a PNG.
//
// The visible state (image, history, warnings) of a change arrives in one `state` frame and is swapped in
// at once: the page never shows a half-updated state. Strokes drawn while a solve runs are shown as pending
// on an overlay canvas until their own `state` frame lands.
"use strict";

(() => {
  const $ = (id) => document.getElementById(id);
  const TOKEN = new URLSearchParams(window.location.search).get("token") || "";
  const MAX_POINTS = 4096;           // the protocol's limit per stroke
  const DE_MAX = 10;                 // the ΔE2000 colour map spans 0..DE_MAX
  const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

  // ---------------------------------------------------------------------------------------------------------
  // The display transform: one JS copy of matedit.core.color.display followed by to_uint8,
  //   byte = rint(255 * float32(srgb_oetf(clip(exposure * L, 0, 1))))   (rint: round half to even)
  // NaN and -Inf show black, +Inf white, as display() does.
  // ---------------------------------------------------------------------------------------------------------
  const INV_GAMMA = 1 / 2.4;
  const LINEAR_CUT = 0.0031308;

  function encodeByte(s) {
    if (!(s > 0)) return 0;                      // NaN, -Inf, negatives, 0
    if (s >= 1) return 255;                      // clip (and +Inf)
    const v = s <= LINEAR_CUT ? 12.92 * s : 1.055 * Math.pow(s, INV_GAMMA) - 0.055;
    const f = Math.fround(v) * 255;              // display() returns float32; to_uint8 scales in float64
    let r = Math.round(f);
    if (r - f === 0.5 && (r & 1) === 1) r -= 1;  // numpy.rint rounds half to even
    return r;
  }

  /** Linear rgb (Float32Array, H*W*3) -> RGBA display bytes (Uint8ClampedArray, H*W*4). */
  function displayBytes(rgb, exposure, out) {
    const n = rgb.length / 3;
    const dst = out || new Uint8ClampedArray(n * 4);
    for (let i = 0, j = 0; i < rgb.length; i += 3, j += 4) {
      dst[j] = encodeByte(rgb[i] * exposure);
      dst[j + 1] = encodeByte(rgb[i + 1] * exposure);
      dst[j + 2] = encodeByte(rgb[i + 2] * exposure);
      dst[j + 3] = 255;
    }
    return dst;
  }

  // The ΔE2000 map's colours: viridis' five stops (perceptually ordered, readable in grey), linearly
  // interpolated to 256 entries over 0..DE_MAX.
  const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const DE_LUT = (() => {
    const lut = new Uint8Array(256 * 3);
    for (let k = 0; k < 256; k++) {
      const t = (k / 255) * (VIRIDIS.length - 1);
      const i = Math.min(Math.floor(t), VIRIDIS.length - 2);
      const u = t - i;
      for (let c = 0; c < 3; c++) lut[3 * k + c] = Math.round(VIRIDIS[i][c] * (1 - u) + VIRIDIS[i + 1][c] * u);
    }
    return lut;
  })();

  function deltaEBytes(de, out) {
    const dst = out || new Uint8ClampedArray(de.length * 4);
    for (let i = 0, j = 0; i < de.length; i++, j += 4) {
      const v = de[i];
      const k = v > 0 ? Math.min(255, Math.round((v / DE_MAX) * 255)) : 0;   // NaN -> 0
      dst[j] = DE_LUT[3 * k]; dst[j + 1] = DE_LUT[3 * k + 1]; dst[j + 2] = DE_LUT[3 * k + 2]; dst[j + 3] = 255;
    }
    return dst;
  }

  // ---------------------------------------------------------------------------------------------------------
  // Binary frames: u32 LE header length n, n bytes of UTF-8 JSON, then float32 LE arrays as `arrays` lists.
  // ---------------------------------------------------------------------------------------------------------
  const utf8 = new TextDecoder("utf-8");

  function unpackFrame(buf) {
    if (buf.byteLength < 4) throw new Error(`binary frame of ${buf.byteLength} bytes has no header length`);
    const view = new DataView(buf);
    const n = view.getUint32(0, true);
    if (4 + n > buf.byteLength) throw new Error(`binary frame header of ${n} bytes overruns the frame`);
    const header = JSON.parse(utf8.decode(new Uint8Array(buf, 4, n)));
    const arrays = {};
    let off = 4 + n;
    for (const spec of header.arrays || []) {
      const count = spec.shape.reduce((a, b) => a * b, 1);
      const bytes = 4 * count;
      if (off + bytes > buf.byteLength) throw new Error(`array '${spec.name}' overruns the frame`);
      let arr;
      if (LITTLE_ENDIAN) {
        arr = new Float32Array(buf.slice(off, off + bytes));   // a copy: aligned, and owned by this image
      } else {
        arr = new Float32Array(count);
        for (let i = 0; i < count; i++) arr[i] = view.getFloat32(off + 4 * i, true);
      }
      arrays[spec.name] = { data: arr, shape: spec.shape };
      off += bytes;
    }
    return { header, arrays };
  }

  // ---------------------------------------------------------------------------------------------------------
  // Page state
  // ---------------------------------------------------------------------------------------------------------
  const S = {
    W: 0, H: 0,
    hello: null, role: null, roleMessage: "", phase: null,
    connected: false, firstHello: true, helloSerial: 0, awaitingState: true,
    version: -1, history: [], redo: 0, serverQueued: 0,
    warnings: [], edits: [], deltaE: null, timings: null, reason: null,
    lastError: null, errorShown: false,
    current: null, before: null,            // Float32Array rgb (linear)
    currentBytes: null, beforeBytes: null,  // their display bytes under S.exposure
    exposure: 1, zoom: 1, showBefore: false,
    pending: new Map(),                     // stroke id -> {msg, sentAt, upAt, serial, position}
    strokeSerial: 0,
    latencies: [],                          // [{id, ms}] pointerup -> canvas updated, this page's strokes
    verify: { status: null, version: null, spp: 0, target: 0, stale: false, message: "", metrics: null,
      rgb: null, de: null, rgbBytes: null, deBytes: null, running: false },
    saved: null, preview: null, refineTimings: null,
    progress: null, progressCount: 0, progressBeforeImage: null, firstImageMs: null,
    drawing: null,                          // the stroke being drawn: {points, pointerId}
    picking: false, cursor: null,           // cursor: {x, y} in render px
  };

  // The read-only hook the browser tests and the benchmark wait on.
  const hook = {};
  const expose = (name, get) => Object.defineProperty(hook, name, { get, enumerable: true });
  expose("version", () => S.version);
  expose("historyLength", () => S.history.length);
  expose("history", () => S.history.map((h) => h.id));
  expose("redoLength", () => S.redo);
  expose("queued", () => S.pending.size);          // this page's strokes sent and not landed yet
  expose("serverQueued", () => S.serverQueued);    // the last state's `queued`
  expose("lastError", () => (S.lastError ? { ...S.lastError } : null));
  expose("lastWarnings", () => S.warnings.slice());
  expose("verifyStatus", () => S.verify.status);
  expose("verifySpp", () => S.verify.spp);
  expose("verifyStale", () => S.verify.stale);
  expose("role", () => S.role);
  expose("connected", () => S.connected);
  expose("ready", () => S.connected && S.current !== null && S.phase !== "cold");
  expose("exposure", () => S.exposure);
  expose("zoom", () => S.zoom);
  expose("saved", () => (S.saved ? { ...S.saved } : null));
  expose("latencies", () => S.latencies.map((l) => ({ ...l })));
  expose("timings", () => (S.timings ? { ...S.timings } : null));
  expose("preview", () => S.preview);                            // "quick" until the stroke's refine lands
  expose("refineTimings", () => (S.refineTimings ? { ...S.refineTimings } : null));
  expose("lastProgress", () => (S.progress ? { ...S.progress } : null));
  expose("progressCount", () => S.progressCount);
  expose("progressBeforeImage", () => S.progressBeforeImage);   // progress messages seen before the first image
  expose("firstImageMs", () => S.firstImageMs);                 // performance.now() when it was drawn
  Object.freeze(hook);
  Object.defineProperty(window, "studio", { value: hook, writable: false, configurable: false });

  // ---------------------------------------------------------------------------------------------------------
  // Elements
  // ---------------------------------------------------------------------------------------------------------
  const canvas = $("render");
  const ctx = canvas.getContext("2d", { alpha: false, willReadFrequently: true });
  const overlay = $("overlay");
  const octx = overlay.getContext("2d");
  let frame = null;                         // ImageData of the render canvas

  const el = {
    size: $("brush-size"), sizeRange: $("brush-size-range"),
    hardness: $("brush-hardness"), hardnessRange: $("brush-hardness-range"),
    color: $("brush-color"), hex: $("brush-hex"), eyedropper: $("eyedropper"),
    feather: $("feather"), source: $("source"),
    undo: $("undo"), redo: $("redo"), reset: $("reset"), history: $("history"),
    exposure: $("exposure"), exposureRange: $("exposure-range"), zoom: $("zoom"), beforeAfter: $("before-after"),
    progress: $("progress"), progressFill: $("progress-fill"), progressText: $("progress-text"),
    errorBox: $("error-box"), warnings: $("warnings"), status: $("status"), banner: $("banner"),
    roleBadge: $("role-badge"), scene: $("scene-name"), save: $("save"), saved: $("saved"),
    showingBefore: $("showing-before"), edits: $("edits"),
    verify: $("verify"), verifyCancel: $("verify-cancel"), verifySpp: $("verify-spp"),
    verifyFill: $("verify-fill"), verifySppText: $("verify-spp-text"), verifyStale: $("verify-stale"),
    verifyMessage: $("verify-message"), verifyWipe: $("verify-wipe"), verifyShow: $("verify-show"),
    verifyDe: $("verify-de"), colorbarWrap: $("colorbar-wrap"), colorbar: $("colorbar"),
    verifyMetrics: $("verify-metrics"), stage: $("stage"),
  };

  // ---------------------------------------------------------------------------------------------------------
  // Drawing the render canvas and the overlay
  // ---------------------------------------------------------------------------------------------------------
  function resize(W, H) {
    if (W === S.W && H === S.H && frame) return;
    if (frame) {                                   // another size (a different session): drop the old images
      S.current = S.before = S.currentBytes = S.beforeBytes = null;
      Object.assign(S.verify, { rgb: null, de: null, rgbBytes: null, deBytes: null });
      el.stage.classList.add("empty");
    }
    S.W = W; S.H = H;
    canvas.width = W; canvas.height = H;
    frame = ctx.createImageData(W, H);
    applyZoom();
  }

  function applyZoom() {
    const z = S.zoom;
    const cssW = S.W * z, cssH = S.H * z;
    canvas.style.width = `${cssW}px`; canvas.style.height = `${cssH}px`;
    const dpr = window.devicePixelRatio || 1;
    overlay.width = Math.max(1, Math.round(cssW * dpr)); overlay.height = Math.max(1, Math.round(cssH * dpr));
    overlay.style.width = `${cssW}px`; overlay.style.height = `${cssH}px`;
    drawOverlay();
  }

  function verifyVisible() {
    const v = S.verify;
    return !S.showBefore && v.rgb !== null && (el.verifyShow.checked || el.verifyDe.checked);
  }

  function wipeColumn() { return Math.round(Number(el.verifyWipe.value) * S.W); }

  /** Recompute the display bytes that depend on the exposure. */
  function refreshBytes() {
    S.currentBytes = S.current ? displayBytes(S.current, S.exposure, S.currentBytes) : null;
    S.beforeBytes = S.before ? displayBytes(S.before, S.exposure, S.beforeBytes) : null;
    const v = S.verify;
    v.rgbBytes = v.rgb ? displayBytes(v.rgb, S.exposure, v.rgbBytes) : null;
  }

  /** Put the composed view (current or before; approx | Mitsuba wipe) on the render canvas. */
  function drawRender() {
    if (!frame) return;
    const base = S.showBefore && S.beforeBytes ? S.beforeBytes : S.currentBytes;
    if (!base) return;
    const out = frame.data;
    if (verifyVisible()) {
      const other = el.verifyDe.checked ? S.verify.deBytes : S.verify.rgbBytes;
      const wx = wipeColumn(), row = 4 * S.W;
      for (let y = 0; y < S.H; y++) {
        const r0 = y * row;
        out.set(base.subarray(r0, r0 + 4 * wx), r0);
        out.set(other.subarray(r0 + 4 * wx, r0 + row), r0 + 4 * wx);
      }
    } else {
      out.set(base);
    }
    ctx.putImageData(frame, 0, 0);
    el.stage.classList.remove("empty");
    el.showingBefore.hidden = !S.showBefore;
  }

  function strokePath(points, radius, color, alpha, dashed) {
    const z = S.zoom * (window.devicePixelRatio || 1);
    octx.save();
    octx.globalAlpha = alpha;
    octx.strokeStyle = color; octx.fillStyle = color;
    octx.lineCap = "round"; octx.lineJoin = "round"; octx.lineWidth = 2 * radius * z;
    if (points.length === 1) {
      octx.beginPath(); octx.arc(points[0][0] * z, points[0][1] * z, radius * z, 0, 2 * Math.PI); octx.fill();
    } else {
      octx.beginPath();
      octx.moveTo(points[0][0] * z, points[0][1] * z);
      for (let i = 1; i < points.length; i++) octx.lineTo(points[i][0] * z, points[i][1] * z);
      octx.stroke();
    }
    if (dashed) {                                   // an outline: "waiting for the solve"
      octx.globalAlpha = 0.9; octx.lineWidth = Math.max(1, z * 0.5); octx.setLineDash([4, 3]);
      octx.strokeStyle = "#ffffff";
      const p = points[points.length - 1];
      octx.beginPath(); octx.arc(p[0] * z, p[1] * z, radius * z, 0, 2 * Math.PI); octx.stroke();
    }
    octx.restore();
  }

  function drawOverlay() {
    const dpr = window.devicePixelRatio || 1, z = S.zoom * dpr;
    octx.clearRect(0, 0, overlay.width, overlay.height);
    if (!S.showBefore) {
      for (const p of S.pending.values()) strokePath(p.msg.points, p.msg.radius, p.msg.color, 0.55, true);
    }
    if (S.drawing && S.drawing.points.length) strokePath(S.drawing.points, brush().radius, brush().color, 0.55, false);
    if (verifyVisible()) {
      const x = wipeColumn() * z;
      octx.save(); octx.strokeStyle = "#ffffff"; octx.lineWidth = Math.max(1, dpr);
      octx.beginPath(); octx.moveTo(x, 0); octx.lineTo(x, overlay.height); octx.stroke(); octx.restore();
    }
    if (S.cursor) {
      const { x, y } = S.cursor;
      octx.save();
      if (S.picking) {
        octx.strokeStyle = "#ffffff"; octx.lineWidth = dpr;
        octx.strokeRect(Math.floor(x) * z - dpr, Math.floor(y) * z - dpr, z + 2 * dpr, z + 2 * dpr);
      } else if (S.role === "writer") {
        const r = brush().radius * z;
        octx.lineWidth = dpr;
        octx.strokeStyle = "rgba(0,0,0,0.8)";
        octx.beginPath(); octx.arc(x * z, y * z, r + dpr, 0, 2 * Math.PI); octx.stroke();
        octx.strokeStyle = "rgba(255,255,255,0.95)";
        octx.beginPath(); octx.arc(x * z, y * z, r, 0, 2 * Math.PI); octx.stroke();
        const h = Number(el.hardness.value);
        if (h < 1) {                               // the inner ring: where the soft fall-off starts
          octx.setLineDash([2, 3]);
          octx.beginPath(); octx.arc(x * z, y * z, Math.max(0.5, r * h), 0, 2 * Math.PI); octx.stroke();
        }
      }
      octx.restore();
    }
  }

  // ---------------------------------------------------------------------------------------------------------
  // UI updates
  // ---------------------------------------------------------------------------------------------------------
  function fmt(x, digits = 2) { return typeof x === "number" && isFinite(x) ? x.toFixed(digits) : "-"; }

  function setBanner(text, kind) {
    el.banner.hidden = !text;
    el.banner.textContent = text || "";
    el.banner.className = `banner${kind ? " " + kind : ""}`;
  }

  function showError(err) {
    el.errorBox.hidden = false;
    el.errorBox.replaceChildren();
    const close = document.createElement("button");
    close.type = "button"; close.textContent = "×"; close.title = "dismiss";
    close.addEventListener("click", () => { el.errorBox.hidden = true; S.errorShown = false; });
    const where = document.createElement("div"); where.className = "where"; where.textContent = err.where || "";
    const problem = document.createElement("div"); problem.className = "problem"; problem.textContent = err.problem || "";
    const fix = document.createElement("div"); fix.className = "fix";
    fix.textContent = err.fix ? `Fix: ${err.fix}` : "";
    el.errorBox.append(close, where, problem, fix);
    S.errorShown = true;
  }

  function clearError() { el.errorBox.hidden = true; S.errorShown = false; }

  function renderWarnings() {
    el.warnings.replaceChildren(...S.warnings.map((w) => {
      const li = document.createElement("li"); li.textContent = `⚠ ${w}`; return li;
    }));
    el.warnings.hidden = S.warnings.length === 0;
  }

  function renderHistory() {
    const items = S.history.map((h, k) => {
      const li = document.createElement("li");
      li.textContent = h.label || h.id;
      const tag = document.createElement("span"); tag.className = "tag";
      tag.textContent = [h.mode, h.reach].filter(Boolean).join(" · ");
      li.append(tag);
      li.dataset.id = h.id; li.title = `stroke ${k + 1}: ${h.id}`;
      return li;
    });
    for (const [id, p] of S.pending) {
      const li = document.createElement("li"); li.className = "pending"; li.dataset.id = id;
      li.textContent = p.position > 0 ? `pending (${p.position} ahead)` : "solving…";
      items.push(li);
    }
    if (S.redo > 0) {
      const li = document.createElement("li"); li.className = "undone";
      li.textContent = `${S.redo} undone (redo)`; items.push(li);
    }
    el.history.replaceChildren(...items);
  }

  function renderEdits() {
    const lines = [];
    for (const e of S.edits || []) {
      // A translucent object's stroke edits its medium (edit/translucent.py): albedo and sigma_t, no BRDF.
      const what = e.medium
        ? `albedo ${e.medium.albedo.map((v) => fmt(v, 3)).join(", ")}  sigma_t ${e.medium.sigma_t.map((v) => fmt(v, 1)).join(", ")}`
        : `alpha ${fmt(e.alpha)}`;
      lines.push(`${e.object}: ${e.mode}${e.option ? " (" + e.option + ")" : ""}  ${what}` +
        `  clamped ${fmt(100 * e.clamped_fraction, 0)} %  residual ΔE ${fmt(e.residual_delta_e_median)}`);
    }
    if (S.deltaE && typeof S.deltaE === "object") {
      for (const [obj, de] of Object.entries(S.deltaE)) lines.push(`approx ΔE2000 in the paint, ${obj}: ${fmt(de)}`);
    }
    el.edits.textContent = lines.join("\n");
  }

  function renderStatus() {
    const parts = [];
    if (!S.connected) parts.push("not connected");
    else if (S.phase === "cold" || S.current === null) parts.push("starting");
    if (S.timings && (S.reason === "stroke" || S.reason === "redo")) {
      parts.push(`${S.reason} solved in ${fmt(S.timings.solve_s)} s (total ${fmt(S.timings.total_s)} s)`);
      if (S.preview === "quick") parts.push("quick preview, rendering the full image…");
      else if (S.refineTimings) parts.push(`full render ${fmt(S.refineTimings.total_s)} s`);
    } else if (S.reason) {
      parts.push(S.reason === "initial" ? "ready" : S.reason);
    }
    parts.push(`queue ${S.pending.size}`);
    if (S.version >= 0) parts.push(`version ${S.version}`);
    parts.push(`${S.history.length} stroke${S.history.length === 1 ? "" : "s"}`);
    el.status.textContent = parts.join(" · ");
  }

  function renderVerify() {
    const v = S.verify;
    el.verifySppText.textContent = v.target ? `${v.spp} / ${v.target} spp` : "";
    el.verifyFill.style.width = v.target ? `${Math.min(100, (100 * v.spp) / v.target)}%` : "0";
    el.verifyStale.hidden = !v.stale;
    el.verifyMessage.textContent = v.message || "";
    el.verifyMessage.className = `verify-message${v.status === "failed" || v.status === "refused" ? " failed" : ""}`;
    const have = v.rgb !== null;
    el.verifyWipe.disabled = !have; el.verifyShow.disabled = !have; el.verifyDe.disabled = !have;
    el.colorbarWrap.hidden = !(have && el.verifyDe.checked);
    const m = v.metrics;
    el.verifyMetrics.textContent = m ? Object.entries(m).map(([k, x]) => `${k}: ${Number.isInteger(x) ? x : typeof x === "number" ? fmt(x) : JSON.stringify(x)}`).join("\n") : "";
  }

  function renderControls() {
    const writer = S.connected && S.role === "writer";
    const live = writer && S.current !== null && S.phase !== "cold";
    for (const fs of document.querySelectorAll("fieldset.writer-only")) fs.disabled = !live;
    el.undo.disabled = !live || S.history.length === 0;
    el.reset.disabled = !live || S.history.length === 0;
    el.redo.disabled = !live || S.redo === 0;
    el.save.disabled = !live;
    el.verify.disabled = !live;
    el.verifySpp.disabled = !live;
    el.verifyCancel.disabled = !writer || !S.verify.running;
    overlay.classList.toggle("viewer", !live);
    overlay.classList.toggle("picking", S.picking);
    el.eyedropper.setAttribute("aria-pressed", String(S.picking));
    el.beforeAfter.setAttribute("aria-pressed", String(S.showBefore));
    el.beforeAfter.disabled = S.before === null;
    if (S.role) {
      el.roleBadge.hidden = false;
      el.roleBadge.textContent = S.role === "writer" ? "painting" : "viewer";
      el.roleBadge.className = `badge ${S.role}`;
      el.roleBadge.title = S.roleMessage || "";
    }
    if (S.hello) {
      const ind = !!S.hello.has_indirect;
      for (const r of document.querySelectorAll('input[name="mode"]')) {
        const allowed = (S.hello.modes || ["direct", "indirect", "auto"]).includes(r.value);
        r.disabled = !allowed || (r.value !== "direct" && !ind);
        r.parentElement.title = r.disabled && !ind ? "this session has no indirect light (caches 0)" : "";
      }
      for (const r of document.querySelectorAll('input[name="reach"]')) {
        r.disabled = !(S.hello.reaches || ["local", "object", "material"]).includes(r.value);
      }
      const m = document.querySelector('input[name="mode"]:checked');
      if (m && m.disabled) document.querySelector('input[name="mode"][value="direct"]').checked = true;
    }
  }

  function renderAll() {
    renderControls(); renderHistory(); renderWarnings(); renderStatus(); renderVerify(); renderEdits();
  }

  function showProgress(m) {
    el.progress.hidden = false;
    const done = Number(m.done) || 0, total = Number(m.total) || 0;
    el.progressFill.style.width = total > 0 ? `${Math.min(100, (100 * done) / total)}%` : "";
    el.progressFill.parentElement.classList.toggle("indeterminate", !(total > 0));
    el.progress.setAttribute("aria-valuenow", total > 0 ? String(done / total) : "0");
    const what = m.phase === "resume" ? "resuming" : "cold start";
    el.progressText.textContent = `${what}: ${m.step}${total > 0 ? ` (${done}/${total})` : ""} · ${fmt(m.elapsed_s, 1)} s`;
    el.progress.querySelector(".progress-title").textContent =
      m.phase === "resume" ? "Replaying the saved strokes…" : "Starting the editor…";
  }

  // ---------------------------------------------------------------------------------------------------------
  // Brush, exposure, zoom
  // ---------------------------------------------------------------------------------------------------------
  function brush() {
    const radius = Math.min(512, Math.max(0.5, Number(el.size.value) || 8));
    const hardness = Math.min(1, Math.max(0, Number(el.hardness.value)));
    return { radius, hardness: isFinite(hardness) ? hardness : 1, color: el.color.value.toLowerCase() };
  }

  function setBrushSize(r) {
    r = Math.min(512, Math.max(0.5, Math.round(r * 2) / 2));
    el.size.value = String(r); el.sizeRange.value = String(Math.min(128, r)); drawOverlay();
  }

  function setColor(hex) {
    if (!/^#[0-9a-fA-F]{6}$/.test(hex)) return false;
    el.color.value = hex.toLowerCase(); el.hex.value = hex.toLowerCase();
    return true;
  }

  function setExposure(e, fromRange = false) {
    if (!(e > 0) || !isFinite(e)) return;
    S.exposure = e;
    if (!fromRange) el.exposureRange.value = String(Math.log2(e));
    if (document.activeElement !== el.exposure || fromRange) el.exposure.value = String(e);
    refreshBytes(); drawRender();
  }

  function setZoom(z) {
    z = Math.min(4, Math.max(1, Math.round(z)));
    S.zoom = z; el.zoom.value = String(z); applyZoom();
  }

  function toggleBefore(on) {
    S.showBefore = on === undefined ? !S.showBefore : !!on;
    if (S.before === null) S.showBefore = false;
    drawRender(); drawOverlay(); renderControls();
  }

  // ---------------------------------------------------------------------------------------------------------
  // The socket
  // ---------------------------------------------------------------------------------------------------------
  let ws = null;
  let attempt = 0;
  let retryTimer = null;

  function send(msg) {
    if (!ws || ws.readyState !== WebSocket.OPEN) return false;
    ws.send(JSON.stringify(msg));
    return true;
  }

  function connect() {
    clearTimeout(retryTimer);
    const proto = window.location.protocol === "https:" ? "wss:" : "ws:";
    const url = `${proto}//${window.location.host}/ws${TOKEN ? "?token=" + encodeURIComponent(TOKEN) : ""}`;
    ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => { S.connected = true; attempt = 0; setBanner(S.role === "viewer" ? S.roleMessage : ""); renderAll(); };
    ws.onmessage = (ev) => {
      try {
        if (typeof ev.data === "string") onText(JSON.parse(ev.data));
        else onBinary(unpackFrame(ev.data));
      } catch (err) {
        console.error(err);
        localError("page", `could not read a message from the server: ${err.message}`,
          "reload the page; if it persists, report it with the browser console's log");
      }
    };
    ws.onclose = (ev) => {
      const wasConnected = S.connected;
      S.connected = false;
      if (S.drawing) S.drawing = null;
      renderAll(); drawOverlay();
      if (ev.code === 4401 || ev.code === 4403) {
        const why = ev.code === 4401
          ? "The server refused this page's token."
          : "The server refused this page's origin.";
        setBanner(`${why} Open the URL that \`matedit studio\` printed (it carries ?token=...).`, "error");
        return;                                     // retrying cannot help
      }
      const delay = Math.min(10, 0.5 * 2 ** attempt);
      attempt += 1;
      setBanner(`${wasConnected ? "Connection to the studio server lost" : "Cannot reach the studio server"}` +
        ` — reconnecting in ${delay.toFixed(1)} s (try ${attempt}). Strokes already sent are kept by the server.`);
      retryTimer = setTimeout(connect, delay * 1000);
    };
  }

  function localError(where, problem, fix) {
    S.lastError = { where, problem, fix, stroke_id: null };
    showError(S.lastError);
  }

  function onText(m) {
    switch (m.type) {
      case "hello": return onHello(m);
      case "progress":
        S.progress = { phase: m.phase, step: m.step, done: m.done, total: m.total, elapsed_s: m.elapsed_s };
        S.progressCount += 1;
        S.phase = m.phase === "resume" ? "resume" : "cold";
        if (S.awaitingState) showProgress(m);        // the editor (re)starting: over the last image shown
        renderStatus();
        return;
      case "queued": {
        const p = S.pending.get(m.stroke_id);
        if (p) { p.position = Number(m.position) || 0; renderHistory(); }
        return;
      }
      case "error": {
        S.lastError = { where: m.where, problem: m.problem, fix: m.fix, stroke_id: m.stroke_id || null };
        showError(S.lastError);
        if (m.stroke_id && S.pending.delete(m.stroke_id)) drawOverlay();
        if (!m.stroke_id && S.verify.status === "requested") {   // the verify asked for was refused
          S.verify.status = "refused"; S.verify.running = false;
          S.verify.message = `not started: ${m.problem}`;
        }
        renderAll();
        return;
      }
      case "role":
        S.role = m.role; S.roleMessage = m.message || "";
        setBanner(S.role === "viewer" ? (S.roleMessage || "another tab is painting this session; this one watches") : "");
        if (S.role !== "writer") { S.drawing = null; S.picking = false; }
        renderAll(); drawOverlay();
        return;
      case "verify": return onVerifyStatus(m);
      case "saved":
        S.saved = { outdir: m.outdir, files: m.files || [] };
        el.saved.hidden = false;
        el.saved.replaceChildren();
        el.saved.append(`Saved to ${m.outdir}`);
        {
          const ul = document.createElement("ul");
          for (const f of S.saved.files) { const li = document.createElement("li"); li.textContent = f; ul.append(li); }
          el.saved.append(ul);
        }
        return;
      case "pong": return;
      default:
        console.warn("studio: unknown message", m);
    }
  }

  function onHello(m) {
    // While the editor starts, the server knows only the scene and OUTDIR; the full hello (size, objects,
    // defaults) comes when it is ready, before the first image.
    S.helloSerial += 1;
    S.awaitingState = true;
    for (const p of S.pending.values()) p.oldSocket = true;   // may or may not have reached the server
    S.role = m.role; S.phase = m.phase;
    S.roleMessage = m.role === "viewer" ? (m.message || "another tab is painting this session; this one watches") : "";
    setBanner(S.role === "viewer" ? S.roleMessage : "");
    const full = Number.isInteger(m.width) && Number.isInteger(m.height) && m.width > 0 && m.height > 0;
    if (full) {
      S.hello = m;
      el.scene.textContent = `${m.scene} · ${m.width}×${m.height} · ${m.caches} caches`;
      resize(m.width, m.height);
      const keep = el.source.value;
      el.source.replaceChildren(new Option("(automatic)", ""), ...(m.objects || []).map((o) => new Option(o, o)));
      el.source.value = (m.objects || []).includes(keep) ? keep : "";
      const d = m.defaults || {};
      if (S.firstHello) {                   // the user's own choices survive a reconnect
        S.firstHello = false;
        if (d.mode) { const r = document.querySelector(`input[name="mode"][value="${d.mode}"]`); if (r) r.checked = true; }
        if (d.reach) { const r = document.querySelector(`input[name="reach"][value="${d.reach}"]`); if (r) r.checked = true; }
        if (typeof d.feather === "number") el.feather.placeholder = `default ${d.feather}`;
        if (typeof d.verify_spp === "number") el.verifySpp.value = String(d.verify_spp);
        if (typeof d.exposure === "number" && d.exposure > 0) setExposure(d.exposure);
      }
    } else if (m.scene) {
      el.scene.textContent = String(m.scene);
    }
    if (m.scene) document.title = `matedit studio — ${m.scene}`;
    if (m.phase === "failed") {
      el.progress.hidden = false;
      el.progress.querySelector(".progress-title").textContent = "The editor could not start";
      el.progressText.textContent = "see the message beside the render; fix it and restart matedit studio";
    } else if (m.phase === "cold") {
      showProgress({ phase: "cold", step: "waiting for the editor", done: 0, total: 0 });
    }
    renderAll();
  }

  function onVerifyStatus(m) {
    const v = S.verify;
    v.status = m.status;
    if (m.version !== undefined) v.version = m.version;
    if (typeof m.spp === "number") v.spp = m.spp;
    if (typeof m.target_spp === "number") v.target = m.target_spp;
    if (m.status === "started") {
      v.running = true; v.stale = false; v.metrics = null;
      v.message = `rendering version ${m.version} with Mitsuba${m.target_spp ? " at " + m.target_spp + " spp" : ""}…`;
    } else if (m.status === "done") {
      v.running = false; v.metrics = m.metrics || null; v.message = m.message || "done";
    } else if (m.status === "cancelled") {
      v.running = false; v.message = m.message || "cancelled";
    } else if (m.status === "failed") {
      v.running = false; v.message = `failed: ${m.message || "the Mitsuba process stopped"}`;
    } else if (m.status === "stale") {
      v.stale = true; if (m.message) v.message = m.message;
    }
    if (v.version !== null && S.version > v.version) v.stale = true;
    renderVerify(); renderControls();
  }

  function checkShape(arr, shape, what) {
    if (!arr) throw new Error(`the ${what} frame has no image`);
    const ok = arr.shape.length === shape.length && arr.shape.every((s, k) => s === shape[k]);
    if (!ok) throw new Error(`the ${what} image is ${arr.shape.join("x")}, expected ${shape.join("x")}`);
    return arr.data;
  }

  function onBinary({ header, arrays }) {
    const h = header;
    if (!frame && arrays.rgb && arrays.rgb.shape.length === 3) resize(arrays.rgb.shape[1], arrays.rgb.shape[0]);
    if (h.type === "state") return onState(h, checkShape(arrays.rgb, [S.H, S.W, 3], "state"));
    if (h.type === "before") {
      S.before = checkShape(arrays.rgb, [S.H, S.W, 3], "before");
      S.beforeBytes = displayBytes(S.before, S.exposure, null);
      if (S.showBefore) drawRender();
      renderControls();
      return;
    }
    if (h.type === "verify_frame") {
      const v = S.verify;
      v.rgb = checkShape(arrays.rgb, [S.H, S.W, 3], "verify_frame");
      v.de = arrays.delta_e ? checkShape(arrays.delta_e, [S.H, S.W], "verify_frame ΔE") : new Float32Array(S.W * S.H);
      v.rgbBytes = displayBytes(v.rgb, S.exposure, v.rgbBytes && v.rgbBytes.length === 4 * S.W * S.H ? v.rgbBytes : null);
      v.deBytes = deltaEBytes(v.de, v.deBytes && v.deBytes.length === 4 * S.W * S.H ? v.deBytes : null);
      v.version = h.version; v.spp = h.spp; v.target = h.target_spp;
      v.stale = !!h.stale || S.version > h.version;
      if (v.status !== "done" && v.status !== "failed" && v.status !== "cancelled") {
        v.running = h.spp < h.target_spp;
        if (v.status === null) v.status = "started";
      }
      if (!el.verifyShow.checked && !el.verifyDe.checked && !v.shownOnce) { el.verifyShow.checked = true; v.shownOnce = true; }
      drawRender(); drawOverlay(); renderVerify(); renderControls();
      return;
    }
    console.warn("studio: unknown binary frame", h.type);
  }

  function onState(h, rgb) {
    // Everything of one change swaps in together.
    S.current = rgb;
    S.currentBytes = displayBytes(rgb, S.exposure, S.currentBytes && S.currentBytes.length === rgb.length / 3 * 4 ? S.currentBytes : null);
    S.version = h.version;
    S.history = Array.isArray(h.history) ? h.history : [];
    S.redo = Number(h.redo) || 0;
    S.serverQueued = Number(h.queued) || 0;
    if (h.reason === "refine") {
      // The full render of the edit shown by a quick preview: same strokes, so the stroke's warnings, edits
      // and solve times stay; only the image (and the render's time) is new.
      S.preview = "full";
      S.refineTimings = h.timings || null;
    } else {
      S.reason = h.reason;
      S.preview = h.preview || "full";
      S.refineTimings = null;
      S.warnings = Array.isArray(h.warnings) ? h.warnings.map(String) : [];
      S.edits = Array.isArray(h.edits) ? h.edits : [];
      S.deltaE = h.delta_e || null;
      S.timings = h.timings || null;
    }
    S.phase = "ready";
    S.awaitingState = false;
    const landed = new Set(S.history.map((x) => x.id));
    let mine = null;
    if (h.stroke_id && S.pending.has(h.stroke_id)) mine = S.pending.get(h.stroke_id);
    for (const [id, p] of S.pending) {
      if (landed.has(id) || id === h.stroke_id) S.pending.delete(id);
      else if (p.oldSocket && S.serverQueued === 0) S.pending.delete(id);   // lost with the old connection
    }
    drawRender();
    if (h.reason === "refine") {
      const last = S.latencies[S.latencies.length - 1];
      if (last && last.id === h.stroke_id && last.refineMs === undefined) last.refineMs = performance.now() - last.upAt;
    }
    if (S.firstImageMs === null) { S.firstImageMs = performance.now(); S.progressBeforeImage = S.progressCount; }
    if (mine) {
      S.latencies.push({ id: h.stroke_id, ms: performance.now() - mine.upAt, version: h.version, upAt: mine.upAt,
        preview: S.preview });
      if (S.errorShown && S.lastError && S.lastError.stroke_id !== h.stroke_id) clearError();
    }
    if (S.verify.version !== null && S.version > S.verify.version && S.verify.rgb !== null) S.verify.stale = true;
    el.progress.hidden = true;
    drawOverlay();
    renderAll();
  }

  // ---------------------------------------------------------------------------------------------------------
  // Painting with pointer events
  // ---------------------------------------------------------------------------------------------------------
  function renderCoords(ev) {
    const r = overlay.getBoundingClientRect();
    return { x: ((ev.clientX - r.left) / r.width) * S.W, y: ((ev.clientY - r.top) / r.height) * S.H };
  }

  function canPaint() { return S.connected && S.role === "writer" && S.current !== null && S.phase !== "cold"; }

  function pick(x, y) {
    const px = Math.min(S.W - 1, Math.max(0, Math.floor(x))), py = Math.min(S.H - 1, Math.max(0, Math.floor(y)));
    let src = S.showBefore && S.beforeBytes ? S.beforeBytes : S.currentBytes;
    if (verifyVisible() && px >= wipeColumn() && !el.verifyDe.checked) src = S.verify.rgbBytes;
    if (!src) return;
    const i = 4 * (py * S.W + px);
    const hex = "#" + [src[i], src[i + 1], src[i + 2]].map((b) => b.toString(16).padStart(2, "0")).join("");
    setColor(hex);
    S.picking = false;
    renderControls(); drawOverlay();
  }

  function addPoint(p) {
    const pts = S.drawing.points;
    const last = pts[pts.length - 1];
    const spacing = Math.max(0.5, brush().radius * 0.1);
    if (last && Math.hypot(p.x - last[0], p.y - last[1]) < spacing) return;
    if (pts.length >= MAX_POINTS) {               // keep the shape: halve the density, keep both ends
      const kept = pts.filter((_, k) => k % 2 === 0);
      if (kept[kept.length - 1] !== pts[pts.length - 1]) kept.push(pts[pts.length - 1]);
      S.drawing.points = kept;
    }
    S.drawing.points.push([Math.round(p.x * 100) / 100, Math.round(p.y * 100) / 100]);
  }

  overlay.addEventListener("pointerdown", (ev) => {
    if (ev.button !== 0) return;
    const p = renderCoords(ev);
    S.cursor = p;
    if (S.current === null) return;
    if (ev.altKey || S.picking) { ev.preventDefault(); pick(p.x, p.y); return; }
    if (!canPaint()) return;
    if (p.x < 0 || p.y < 0 || p.x > S.W || p.y > S.H) return;
    ev.preventDefault();
    overlay.setPointerCapture(ev.pointerId);
    S.drawing = { points: [], pointerId: ev.pointerId };
    addPoint(p);
    drawOverlay();
  });

  overlay.addEventListener("pointermove", (ev) => {
    const p = renderCoords(ev);
    S.cursor = p;
    if (S.drawing && ev.pointerId === S.drawing.pointerId) {
      const events = typeof ev.getCoalescedEvents === "function" ? ev.getCoalescedEvents() : [];
      for (const e of events.length ? events : [ev]) addPoint(renderCoords(e));
    }
    drawOverlay();
  });

  function finishStroke(ev) {
    if (!S.drawing || ev.pointerId !== S.drawing.pointerId) return;
    const upAt = performance.now();
    const points = S.drawing.points;
    S.drawing = null;
    try { overlay.releasePointerCapture(ev.pointerId); } catch (_) { /* already released */ }
    if (points.length === 0 || !canPaint()) { drawOverlay(); return; }
    const b = brush();
    const mode = (document.querySelector('input[name="mode"]:checked') || {}).value || "direct";
    const reach = (document.querySelector('input[name="reach"]:checked') || {}).value || "local";
    S.strokeSerial += 1;
    const id = `s${Date.now().toString(36)}-${S.strokeSerial}`;
    const msg = { type: "stroke", id, points, radius: b.radius, hardness: b.hardness, color: b.color,
      exposure: S.exposure, mode, reach };
    const feather = el.feather.value.trim();
    if (feather !== "" && isFinite(Number(feather))) msg.feather = Number(feather);
    if (el.source.value) msg.source = el.source.value;
    if (send(msg)) {
      S.pending.set(id, { msg, upAt, position: 0, oldSocket: false });
    } else {
      localError("stroke", "the stroke was not sent: the page is not connected to the studio server",
        "wait for the connection to come back, then paint it again");
    }
    drawOverlay(); renderHistory(); renderStatus();
  }

  overlay.addEventListener("pointerup", finishStroke);
  overlay.addEventListener("pointercancel", (ev) => {
    if (S.drawing && ev.pointerId === S.drawing.pointerId) { S.drawing = null; drawOverlay(); }
  });
  overlay.addEventListener("pointerleave", () => { if (!S.drawing) { S.cursor = null; drawOverlay(); } });
  overlay.addEventListener("contextmenu", (ev) => ev.preventDefault());

  // ---------------------------------------------------------------------------------------------------------
  // Controls
  // ---------------------------------------------------------------------------------------------------------
  el.size.addEventListener("input", () => { const r = Number(el.size.value); if (r > 0) { el.sizeRange.value = String(Math.min(128, r)); drawOverlay(); } });
  el.sizeRange.addEventListener("input", () => setBrushSize(Number(el.sizeRange.value)));
  el.hardness.addEventListener("input", () => { el.hardnessRange.value = el.hardness.value; drawOverlay(); });
  el.hardnessRange.addEventListener("input", () => { el.hardness.value = el.hardnessRange.value; drawOverlay(); });
  el.color.addEventListener("input", () => { el.hex.value = el.color.value.toLowerCase(); });
  el.hex.addEventListener("input", () => {
    let v = el.hex.value.trim();
    if (/^[0-9a-fA-F]{6}$/.test(v)) v = "#" + v;
    if (/^#[0-9a-fA-F]{6}$/.test(v)) el.color.value = v.toLowerCase();
  });
  el.hex.addEventListener("change", () => { el.hex.value = el.color.value; });
  el.eyedropper.addEventListener("click", () => { S.picking = !S.picking; renderControls(); drawOverlay(); });

  const onExposureField = () => { const e = Number(el.exposure.value); if (e > 0 && isFinite(e)) setExposure(e); };
  el.exposure.addEventListener("input", onExposureField);
  el.exposure.addEventListener("change", onExposureField);
  el.exposureRange.addEventListener("input", () => {
    const e = Number((2 ** Number(el.exposureRange.value)).toPrecision(4));
    el.exposure.value = String(e);
    setExposure(e, true);
  });
  el.zoom.addEventListener("change", () => setZoom(Number(el.zoom.value)));
  el.beforeAfter.addEventListener("click", () => toggleBefore());

  el.undo.addEventListener("click", () => send({ type: "undo" }));
  el.redo.addEventListener("click", () => send({ type: "redo" }));
  el.reset.addEventListener("click", () => send({ type: "reset" }));
  el.save.addEventListener("click", () => { el.saved.hidden = false; el.saved.textContent = "saving…"; send({ type: "save" }); });

  el.verify.addEventListener("click", () => {
    const spp = Math.round(Number(el.verifySpp.value));
    const msg = { type: "verify" };
    if (spp >= 4 && spp <= 65536) msg.spp = spp;
    if (send(msg)) {
      const v = S.verify;
      v.status = "requested"; v.message = "starting Mitsuba…"; v.stale = false; v.metrics = null; v.running = true;
      renderVerify(); renderControls();
    }
  });
  el.verifyCancel.addEventListener("click", () => send({ type: "verify_cancel" }));
  for (const c of [el.verifyWipe, el.verifyShow, el.verifyDe]) {
    c.addEventListener("input", () => { drawRender(); drawOverlay(); renderVerify(); });
  }

  // The colour bar of the ΔE map.
  (() => {
    const cb = el.colorbar.getContext("2d");
    const img = cb.createImageData(256, 1);
    for (let k = 0; k < 256; k++) {
      img.data[4 * k] = DE_LUT[3 * k]; img.data[4 * k + 1] = DE_LUT[3 * k + 1]; img.data[4 * k + 2] = DE_LUT[3 * k + 2];
      img.data[4 * k + 3] = 255;
    }
    for (let y = 0; y < el.colorbar.height; y++) cb.putImageData(img, 0, y);
  })();

  // Keyboard: painting shortcuts, ignored while typing in a field.
  document.addEventListener("keydown", (ev) => {
    const t = ev.target;
    const typing = t && (t.tagName === "INPUT" && !["range", "checkbox", "radio", "button", "color"].includes(t.type)
      || t.tagName === "SELECT" || t.tagName === "TEXTAREA");
    const k = ev.key;
    if ((ev.ctrlKey || ev.metaKey) && (k === "z" || k === "Z" || k === "y")) {
      if (typing) return;
      ev.preventDefault();
      if (!canPaint()) return;
      if (k === "y" || ev.shiftKey) { if (S.redo > 0) send({ type: "redo" }); }
      else if (S.history.length > 0) send({ type: "undo" });
      return;
    }
    if (typing || ev.ctrlKey || ev.metaKey || ev.altKey) return;
    switch (k) {
      case "i": S.picking = !S.picking; renderControls(); drawOverlay(); break;
      case "b": toggleBefore(); break;
      case "[": setBrushSize(Number(el.size.value) / 1.25); break;
      case "]": setBrushSize(Number(el.size.value) * 1.25); break;
      case "-": case "_": setExposure(Number((S.exposure / 2 ** (1 / 3)).toPrecision(4))); break;
      case "+": case "=": setExposure(Number((S.exposure * 2 ** (1 / 3)).toPrecision(4))); break;
      case "0": setExposure(S.hello && S.hello.defaults && S.hello.defaults.exposure > 0 ? S.hello.defaults.exposure : 1); break;
      case "1": case "2": case "3": case "4": setZoom(Number(k)); break;
      case "Escape":
        if (S.drawing) S.drawing = null;
        S.picking = false; renderControls(); drawOverlay();
        break;
      default: return;
    }
    ev.preventDefault();
  });

  window.addEventListener("resize", applyZoom);

  setExposure(Number(el.exposure.value) || 1);
  renderAll();
  connect();
})();
