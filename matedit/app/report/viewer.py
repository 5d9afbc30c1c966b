"""The report's image viewer: linear image data shipped beside the page, and the script that shows it.

**The data.** Every image of a section is written by :class:`~matedit.app.report.cache.ImageSink` as a
small script ``img/<key>/<name>.js`` (:func:`~matedit.app.report.cache.payload_js`) that stores one record in
``window.mateditData``: width, height, channels, kind (``linear`` radiance, ``error`` map, ``srgb8``
display image), the exposure the section was computed at, and the pixels as base64 of a zlib stream of
channel planes. Radiance and error maps are IEEE half floats (OpenEXR's HALF: 10 mantissa bits, relative
error <= 2^-11, range to 65504, which ``payload_js`` clips to), byte-shuffled (all low bytes, then all
high bytes: the exponent bytes compress, the noisy low bytes do not); display images are 8-bit planes.
Radiance images also get a float32 EXR beside them (the links under each view).

Why a script and not a PNG or a ``.bin``: a report opened from disk (``file://``) is a unique origin in
Chromium, so ``fetch``/XHR of a ``.bin`` fails and a ``file://`` PNG drawn into a canvas taints it
(``getImageData`` throws), which rules out RGBE-in-PNG as well; a classic ``<script src>`` loads from
``file://`` everywhere, and its bytes, decoded with ``atob`` and ``DecompressionStream('deflate')``, are
exact (no colour management, no premultiplied alpha). Half floats rather than RGBE: per-channel precision
(RGBE's shared exponent leaves a dim channel of a bright pixel with a few bits), read back on hover. The
scripts load lazily, as a view comes near the screen, so the page opens at once whatever the report's size.
The encoder lives in :mod:`.cache` (it shapes the cached files); this module is the page's side only, so
that a change to it re-renders the page without recomputing any section (:func:`~.cache.code_hash`).

**The viewer** (:func:`viewer`, drawn by :data:`VIEWER_JS`): a row of views sharing one zoom (1x, 2x, 4x,
8x: each source pixel a z x z block of canvas pixels, copied by the script, so the canvas holds exactly the
source pixels; a view is at most :data:`VIEWPORT` px wide and pans by dragging, all views together), an
exposure slider in stops applied to the linear data (``display(L) = srgb_oetf(clip(exposure 2^stops L, 0,
1))``, as :func:`matedit.core.color.display`), per-pixel values of every view under the cursor (linear RGB,
errors) with a magnifier of the neighbourhood in every view, and wipes (A left of the line, B right of it)
between two views.

**Error maps** are colour-mapped in the browser from their float data, with the colour map of
:func:`matedit.core.metrics.error_map_image` (:data:`COLORMAP`, the same 256 entries, so a pixel has the
colour ``error_map_image`` gives it), under a colour bar with its scale. The scale is shared by the views
of one group (a scene's relMSE maps across its radiance stages: the largest of their 99th percentiles,
computed when the page is written from the sections' records; FLIP 0..1, FLIP's own range; ΔE2000 0..10): colour-mapping
in the browser, rather than writing PNGs against a shared maximum, lets the page re-scale every stage when a
stage is added without recomputing or rewriting cached sections, lets the reader switch a map to its own
99th percentile, and the hover readout needs the float values anyway.
"""
from __future__ import annotations

import html
import json

import matplotlib
import numpy as np

__all__ = ["VIEWPORT", "ZOOMS", "COLORMAP", "radiance_view", "error_view", "display_view", "viewer", "VIEWER_CSS",
           "VIEWER_JS"]

#: Largest width and height (canvas pixels) of one view; a zoomed image larger than this pans.
VIEWPORT = 512
#: The zoom factors offered.
ZOOMS = (1, 2, 4, 8)
#: The colour map of error maps (that of :func:`matedit.core.metrics.error_map_image`).
COLORMAP = "magma"
def _colormap_table() -> list[int]:
    """The 256 colours of :data:`COLORMAP` as :func:`~matedit.core.metrics.error_map_image` rounds them."""
    rgb = matplotlib.colormaps[COLORMAP](np.arange(256))[:, :3]
    return [int(v) for v in np.rint(rgb * 255.0).astype(np.uint8).reshape(-1)]


def radiance_view(src: str, label: str) -> dict:
    """A view of a radiance image written by ``ImageSink.radiance`` (its EXR linked under it)."""
    return {"src": src, "label": label, "kind": "linear",
            "exr": src[:-3] + ".exr" if src.endswith(".js") else None}


def error_view(src: str, label: str, *, metric: str, vmax: float, scale: str) -> dict:
    """A view of an error map written by ``ImageSink.error``, colour-mapped 0..``vmax``, the shared maximum
    of the group ``scale`` names (e.g. "relMSE of cornell.xml's stages")."""
    return {"src": src, "label": label, "kind": "error", "metric": metric, "vmax": float(vmax), "scale": scale}


def display_view(src: str, label: str) -> dict:
    """A view of an 8-bit display image written by ``ImageSink.uint8`` (exposure does not apply)."""
    return {"src": src, "label": label, "kind": "srgb8"}


def viewer(views: list[dict], *, wipes=(), caption: str = "") -> str:
    """Markup of one viewer of ``views`` (:func:`radiance_view`, :func:`error_view`, :func:`display_view`)
    with wipes between pairs of them: ``wipes`` are ``(i, j)`` indices into ``views`` (``i`` left of the
    line). The script (:data:`VIEWER_JS`) builds the views when the viewer comes near the screen."""
    n = len(views)
    for i, j in wipes:
        if not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"viewer: wipe ({i}, {j}) outside the {n} views")
    spec = {"views": views, "wipes": [list(w) for w in wipes], "caption": caption}
    return (f'<div class="mv" data-spec="{html.escape(json.dumps(spec), quote=True)}">'
            '<p class="mv-wait note">images load as they come into view (they need JavaScript)</p></div>')


VIEWER_CSS = """
.mv{border:1px solid #ddd;border-radius:4px;padding:6px;margin:8px 0}
.mv-bar{display:flex;flex-wrap:wrap;gap:6px 12px;align-items:center;font-size:12px;margin-bottom:6px}
.mv-bar button{font-size:12px;padding:1px 6px}.mv-bar button.on{background:#333;color:#fff}
.mv-bar input[type=range]{width:160px;vertical-align:middle}
.mv-row{display:flex;flex-wrap:wrap;gap:8px;align-items:flex-start}
.mv-view{margin:0}.mv-view figcaption{font-size:12px;color:#555;text-align:left;max-width:512px}
.mv-vp{position:relative;line-height:0;cursor:crosshair;background:#000;display:inline-block}
.mv canvas{image-rendering:pixelated;display:block}
.mv-line{position:absolute;top:0;bottom:0;width:1px;background:#fff;box-shadow:0 0 2px #000;pointer-events:none}
.mv-wipe input{display:block;width:100%}
.mv-cbar{display:flex;flex-wrap:wrap;align-items:center;gap:2px 4px;font-size:11px;color:#333;margin-top:2px}
.mv-cbar canvas{height:10px;width:128px;image-rendering:auto}
.mv-read{font-family:ui-monospace,monospace;font-size:12px;white-space:pre;min-height:3.6em;margin:4px 0}
.mv-loupe{margin-top:4px}
"""

VIEWER_JS = r"""
(function () {
'use strict';
var VP = __VIEWPORT__, ZOOMS = __ZOOMS__, CMAP = __CMAP__;
var HALF = new Float32Array(65536);
(function () { for (var h = 0; h < 65536; h++) { var e = (h >> 10) & 31, m = h & 1023, v;
  v = e === 0 ? m * Math.pow(2, -24) : e === 31 ? (m ? NaN : Infinity) : (1 + m / 1024) * Math.pow(2, e - 15);
  HALF[h] = (h & 0x8000) ? -v : v; } })();
var store = window.mateditData = window.mateditData || {}, scripts = {};
function loadScript(src) {
  if (!scripts[src]) scripts[src] = new Promise(function (ok, fail) {
    var s = document.createElement('script'); s.src = src;
    s.onload = function () { if (store[src]) ok(store[src]); else fail(new Error(src + ' holds no image')); };
    s.onerror = function () { fail(new Error(src + ' could not be loaded')); };
    document.head.appendChild(s); });
  return scripts[src];
}
function decode(p) {
  if (typeof DecompressionStream === 'undefined')
    return Promise.reject(new Error('this browser has no DecompressionStream: open the EXRs instead'));
  var bin = atob(p.z), u = new Uint8Array(bin.length);
  for (var i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i);
  var stream = new Blob([u]).stream().pipeThrough(new DecompressionStream('deflate'));
  return new Response(stream).arrayBuffer().then(function (buf) {
    var b = new Uint8Array(buf), n = p.w * p.h * p.c, data;
    if (p.enc === 'u8') data = b;
    else { data = new Float32Array(n); for (var k = 0; k < n; k++) data[k] = HALF[b[k] | (b[n + k] << 8)]; }
    return {w: p.w, h: p.h, c: p.c, kind: p.kind, exposure: p.exposure, data: data};
  });
}
function percentile99(d) {   // numpy's percentile (linear) of the nonzero values, as robust_max
  var nz = []; for (var i = 0; i < d.length; i++) if (d[i] > 0) nz.push(d[i]);
  if (!nz.length) return 1;
  nz.sort(function (a, b) { return a - b; });
  var x = 0.99 * (nz.length - 1), lo = Math.floor(x), hi = Math.min(lo + 1, nz.length - 1);
  return nz[lo] + (nz[hi] - nz[lo]) * (x - lo);
}
function fmt(v) { return (v === 0 || (Math.abs(v) >= 1e-3 && Math.abs(v) < 1e4)) ? String(+v.toPrecision(4))
                                                                                 : v.toExponential(3); }
function el(tag, cls, parent, text) { var e = document.createElement(tag); if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text; if (parent) parent.appendChild(e); return e; }

function Viewer(root) {
  this.root = root; this.spec = JSON.parse(root.getAttribute('data-spec'));
  this.z = 1; this.ox = 0; this.oy = 0; this.stops = 0; this.own = false; this.last = null; this.drawn = 0;
  this.views = this.spec.views.map(function (v) { return {spec: v}; });
  this.loaded = null;
}
Viewer.prototype.load = function () {
  var self = this;
  if (!this.loaded) this.loaded = Promise.all(this.views.map(function (v) {
    return loadScript(v.spec.src).then(decode).then(function (im) { v.im = im; }); }))
    .then(function () { self.build(); self.draw(); return self; })
    .catch(function (err) { self.error = String(err.message);
      self.root.textContent = 'could not show these images: ' + self.error; throw err; });
  return this.loaded;
};
Viewer.prototype.build = function () {
  var self = this, root = this.root, first = this.views[0].im;
  this.views.forEach(function (v) { if (v.im.w !== first.w || v.im.h !== first.h)
    throw new Error(v.spec.src + ' is ' + v.im.w + 'x' + v.im.h + ', not ' + first.w + 'x' + first.h); });
  this.W = first.w; this.H = first.h;
  this.exposure = (this.views.filter(function (v) { return v.im.kind === 'linear'; })[0] || {im: {}}).im.exposure || 1;
  root.innerHTML = '';
  var bar = el('div', 'mv-bar', root);
  el('span', '', bar, 'zoom');
  this.zoomButtons = ZOOMS.map(function (z) { var b = el('button', '', bar, z + 'x'); b.type = 'button';
    b.setAttribute('data-zoom', z); b.addEventListener('click', function () { self.setZoom(z); }); return b; });
  if (this.views.some(function (v) { return v.im.kind === 'linear'; })) {
    el('span', '', bar, 'exposure');
    var r = this.expInput = el('input', 'mv-exposure', bar); r.type = 'range'; r.min = -8; r.max = 8; r.step = 0.25;
    r.value = 0; r.setAttribute('aria-label', 'exposure (stops)');
    this.expLabel = el('span', '', bar);
    r.addEventListener('input', function () { self.setStops(Number(r.value)); });
    var z0 = el('button', '', bar, 'reset'); z0.type = 'button';
    z0.addEventListener('click', function () { r.value = 0; self.setStops(0); });
  }
  if (this.views.some(function (v) { return v.im.kind === 'error'; })) {
    el('span', '', bar, 'error scale');
    var sel = this.scaleSelect = el('select', 'mv-scale', bar);
    el('option', '', sel, 'shared').value = 'shared'; el('option', '', sel, 'this map (99th pct.)').value = 'own';
    sel.addEventListener('change', function () { self.own = sel.value === 'own'; self.refresh(); });
  }
  var row = el('div', 'mv-row', root);
  this.views.forEach(function (v) {
    var fig = el('figure', 'mv-view', row), vp = el('div', 'mv-vp', fig);
    v.canvas = el('canvas', '', vp); v.canvas.setAttribute('data-label', v.spec.label);
    var cap = el('figcaption', '', fig, v.spec.label);
    if (v.spec.exr) { cap.appendChild(document.createTextNode(' · ')); var a = el('a', '', cap, 'EXR');
                      a.href = v.spec.exr; a.setAttribute('download', ''); }
    if (v.im.kind === 'error') {
      v.own = percentile99(v.im.data);
      var cb = el('div', 'mv-cbar', fig); el('span', '', cb, '0'); var c = el('canvas', '', cb); c.width = 256; c.height = 1;
      var ctx = c.getContext('2d'), g = ctx.createImageData(256, 1);
      for (var i = 0; i < 256; i++) { g.data[4 * i] = CMAP[3 * i]; g.data[4 * i + 1] = CMAP[3 * i + 1];
                                      g.data[4 * i + 2] = CMAP[3 * i + 2]; g.data[4 * i + 3] = 255; }
      ctx.putImageData(g, 0, 0); v.cbarLabel = el('span', 'mv-cbar-max', cb);
    }
    self.attach(vp, v);
  });
  this.wipes = this.spec.wipes.map(function (w) {
    var a = self.views[w[0]], b = self.views[w[1]];
    var fig = el('figure', 'mv-view mv-wipe', row), vp = el('div', 'mv-vp', fig);
    var wipe = {a: a, b: b, pos: 50, canvas: el('canvas', '', vp), line: el('div', 'mv-line', vp)};
    wipe.canvas.setAttribute('data-label', a.spec.label + ' | ' + b.spec.label);
    var r = wipe.input = el('input', '', fig); r.type = 'range'; r.min = 0; r.max = 100; r.value = 50;
    r.setAttribute('aria-label', a.spec.label + ' | ' + b.spec.label);
    r.addEventListener('input', function () { wipe.pos = Number(r.value); self.drawWipe(wipe); });
    var cap = el('figcaption', '', fig, 'left of the line: ' + a.spec.label + ', right: ' + b.spec.label + ' ');
    var flip = el('button', '', cap, 'flip'); flip.type = 'button';
    flip.addEventListener('click', function () { r.value = wipe.pos > 50 ? 0 : 100; wipe.pos = Number(r.value);
                                                 self.drawWipe(wipe); });
    self.attach(vp, wipe);
    return wipe;
  });
  this.readout = el('div', 'mv-read', root, 'hover a view for the pixel values; drag to pan when zoomed');
  this.loupe = el('canvas', 'mv-loupe', root); this.loupe.width = 0; this.loupe.height = 0;   // drawn on hover
  if (this.spec.caption) el('p', 'note', root, this.spec.caption);
  this.refresh();
};
Viewer.prototype.vmax = function (v) { return this.own ? v.own : v.spec.vmax; };
Viewer.prototype.rgba = function (v) {   // the view at 1x as RGBA at the current exposure / error scale
  var im = v.im, n = im.w * im.h, d = im.data, out = new Uint8ClampedArray(4 * n), i, c;
  if (im.kind === 'linear') {
    var k = this.exposure * Math.pow(2, this.stops);
    for (i = 0; i < n; i++) { for (c = 0; c < 3; c++) { var x = d[c * n + i] * k;
        x = x > 0 ? (x < 1 ? x : 1) : 0;
        out[4 * i + c] = Math.round(255 * (x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055)); }
      out[4 * i + 3] = 255; }
  } else if (im.kind === 'error') {
    var vm = this.vmax(v);
    for (i = 0; i < n; i++) { var t = d[i] / vm, j = t > 0 ? Math.min(255, Math.floor((t < 1 ? t : 1) * 256)) : 0;
      out[4 * i] = CMAP[3 * j]; out[4 * i + 1] = CMAP[3 * j + 1]; out[4 * i + 2] = CMAP[3 * j + 2]; out[4 * i + 3] = 255; }
  } else {
    for (i = 0; i < n; i++) { for (c = 0; c < 3; c++) out[4 * i + c] = d[c * n + i]; out[4 * i + 3] = 255; }
  }
  return new Uint32Array(out.buffer);
};
Viewer.prototype.refresh = function () {
  var self = this;
  this.views.forEach(function (v) { v.px = self.rgba(v);
    if (v.cbarLabel) v.cbarLabel.textContent = fmt(self.vmax(v)) + ' ' + v.spec.metric +
      (self.own ? ' (this map)' : ' (' + v.spec.scale + ')'); });
  if (this.expLabel) this.expLabel.textContent = (this.stops >= 0 ? '+' : '') + this.stops.toFixed(2) +
    ' stops (x' + fmt(this.exposure * Math.pow(2, this.stops)) + ')';
  this.draw();
};
Viewer.prototype.size = function () { return [Math.min(this.W * this.z, VP), Math.min(this.H * this.z, VP)]; };
Viewer.prototype.blit = function (canvas, pick) {  // canvas pixel (x, y) = source pixel (ox + x/z, oy + y/z)
  var s = this.size(), cw = s[0], ch = s[1], z = this.z, W = this.W;
  if (canvas.width !== cw || canvas.height !== ch) { canvas.width = cw; canvas.height = ch;
    canvas.style.width = cw + 'px'; canvas.style.height = ch + 'px';
    canvas.parentNode.parentNode.style.maxWidth = Math.max(cw, 200) + 'px'; }
  var ctx = canvas.getContext('2d'), img = ctx.createImageData(cw, ch), out = new Uint32Array(img.data.buffer);
  for (var y = 0; y < ch; y++) { var row = (this.oy + Math.floor(y / z)) * W + this.ox;
    for (var x = 0; x < cw; x++) out[y * cw + x] = pick(x)[row + Math.floor(x / z)]; }
  ctx.putImageData(img, 0, 0);
};
Viewer.prototype.drawWipe = function (w) {
  var cw = this.size()[0], split = Math.round(cw * w.pos / 100), a = w.a.px, b = w.b.px;
  this.blit(w.canvas, function (x) { return x < split ? a : b; });
  w.line.style.left = split + 'px';
};
Viewer.prototype.draw = function () {
  if (!this.W) return;
  var self = this;
  this.views.forEach(function (v) { self.blit(v.canvas, function () { return v.px; }); });
  this.wipes.forEach(function (w) { self.drawWipe(w); });
  this.zoomButtons.forEach(function (b) { b.className = Number(b.getAttribute('data-zoom')) === self.z ? 'on' : ''; });
  this.drawn++;
};
Viewer.prototype.clampPan = function () {
  var s = this.size();
  this.ox = Math.max(0, Math.min(this.W - s[0] / this.z, Math.round(this.ox)));
  this.oy = Math.max(0, Math.min(this.H - s[1] / this.z, Math.round(this.oy)));
};
Viewer.prototype.setZoom = function (z) {
  var s = this.size(), cx = this.ox + s[0] / this.z / 2, cy = this.oy + s[1] / this.z / 2;
  this.z = z; s = this.size(); this.ox = cx - s[0] / z / 2; this.oy = cy - s[1] / z / 2;
  this.clampPan(); this.draw();
};
Viewer.prototype.setStops = function (stops) { this.stops = stops; this.refresh(); };
Viewer.prototype.pixelAt = function (canvas, e) {
  var r = canvas.getBoundingClientRect(), x = (e.clientX - r.left) * canvas.width / r.width,
      y = (e.clientY - r.top) * canvas.height / r.height;
  return [this.ox + Math.floor(x / this.z), this.oy + Math.floor(y / this.z)];
};
Viewer.prototype.attach = function (vp, target) {
  var self = this, drag = null;
  vp.addEventListener('mousedown', function (e) { drag = [e.clientX, e.clientY, self.ox, self.oy]; e.preventDefault(); });
  window.addEventListener('mouseup', function () { drag = null; });
  vp.addEventListener('mousemove', function (e) {
    if (drag && (e.buttons & 1)) { self.ox = drag[2] - (e.clientX - drag[0]) / self.z;
      self.oy = drag[3] - (e.clientY - drag[1]) / self.z; self.clampPan(); self.draw(); }
    var p = self.pixelAt(target.canvas, e); self.hover(p[0], p[1]);
  });
};
Viewer.prototype.hover = function (x, y) {
  if (x < 0 || y < 0 || x >= this.W || y >= this.H) return;
  var n = this.W * this.H, i = y * this.W + x, values = {}, lines = ['pixel x=' + x + ' y=' + y];
  this.views.forEach(function (v) { var d = v.im.data, val;
    if (v.im.kind === 'error') { val = [d[i]]; lines.push(v.spec.label + ': ' + fmt(d[i])); }
    else { val = [d[i], d[n + i], d[2 * n + i]];
      lines.push(v.spec.label + (v.im.kind === 'linear' ? ' (linear RGB): ' : ' (8-bit sRGB): ') + val.map(fmt).join('  ')); }
    values[v.spec.label] = val; });
  this.readout.textContent = lines.join('\n');
  this.last = {x: x, y: y, values: values};
  this.magnify(x, y);
};
Viewer.prototype.magnify = function (x, y) {   // 11x11 source pixels around (x, y) at 8x, one square per view
  var R = 5, S = 8, side = (2 * R + 1) * S, n = this.views.length, c = this.loupe, W = this.W, H = this.H;
  c.width = n * (side + 6); c.height = side;
  var ctx = c.getContext('2d'), img = ctx.createImageData(c.width, side), out = new Uint32Array(img.data.buffer);
  this.views.forEach(function (v, k) {
    for (var yy = 0; yy < side; yy++) { var sy = y - R + Math.floor(yy / S);
      for (var xx = 0; xx < side; xx++) { var sx = x - R + Math.floor(xx / S);
        out[yy * c.width + k * (side + 6) + xx] = (sx < 0 || sy < 0 || sx >= W || sy >= H) ? 0xff808080 : v.px[sy * W + sx]; } } });
  ctx.putImageData(img, 0, 0);
  ctx.strokeStyle = '#0f0';
  for (var k = 0; k < n; k++) ctx.strokeRect(k * (side + 6) + R * S + 0.5, R * S + 0.5, S - 1, S - 1);
};

var viewers = [].slice.call(document.querySelectorAll('.mv')).map(function (r) { return new Viewer(r); });
window.mateditViewer = {viewers: viewers,
  loadAll: function () { return Promise.all(viewers.map(function (v) { return v.load(); })); }};
if ('IntersectionObserver' in window) {
  var io = new IntersectionObserver(function (entries) { entries.forEach(function (e) {
    if (e.isIntersecting) { io.unobserve(e.target); viewers[Number(e.target.getAttribute('data-mv'))].load()
                                                       .catch(function () {}); } }); }, {rootMargin: '800px'});
  viewers.forEach(function (v, i) { v.root.setAttribute('data-mv', i); io.observe(v.root); });
} else viewers.forEach(function (v) { v.load().catch(function () {}); });
})();
""".replace("__VIEWPORT__", str(VIEWPORT)).replace("__ZOOMS__", json.dumps(list(ZOOMS))).replace(
    "__CMAP__", json.dumps(_colormap_table(), separators=(",", ":")))
