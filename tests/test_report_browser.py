"""The report's image viewer in a real browser: headless Chromium driven by Selenium, the page opened from
disk (``file://``), as a reviewer opens a report folder.

One small real report (``matedit report scenes/twins.xml`` at 96x64: stages ``shadow``, ``direct`` and ``indirect1``, the
speed chart at one setting, the bundled twins paint) is built once for the module. What the page shows is
checked against an independent computation from the report's own EXRs, read here in Python: the canvas
bytes (``getImageData``) against ``to_uint8(display(half(exr), exposure))`` (the data ships as half floats,
so the EXR is rounded to half first), and the error views against
:func:`matedit.core.metrics.error_map_image` of :func:`~matedit.core.metrics.relmse_map` of the two EXRs.

- test00 (no browser): the viewer data's encoding round-trips and refuses NaN; the page's modules are
  outside the sections' code hash.
- test01: every image and every viewer loads from ``file://``, each canvas is drawn, no script error, and
  the page fetches nothing from the network.
- test02: zoom 1x/2x/8x shows whole pixels: a 96x64 image at 2x is a 192x128 px canvas whose every 2x2
  block is the source pixel; at 8x (768 px, more than a view's 512) dragging one view pans both, and each
  still shows exactly its source pixels.
- test03: the exposure slider changes the displayed pixels, to what ``display`` gives at the new exposure.
- test04: hovering a pixel shows the EXR's linear RGB of approx and reference and the relMSE and FLIP at it.
- test05: the error maps' colours, the shared relMSE scale of a scene's stages and its colour bar.
- test06: the wipe of a stage and the before/after and paint/Mitsuba wipes of the edit move.
- test07: chart point labels (SVG elements whose id starts with ``point-label``) do not overlap.
- test08: a screenshot of the page (in the test's tmp folder) for a person to look at.
"""
from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By

from matedit.app.cli import main
from matedit.app.report.cache import HALF_MAX, decode_payload, hashed_files, payload_js
from matedit.app.report.viewer import VIEWPORT
from matedit.core.color import display, to_uint8
from matedit.core.imageio import read_exr
from matedit.core.metrics import error_map_image, flip, relmse_map
from tests.browser import HAVE_CHROMIUM, MISSING, headless_chromium

ROOT = Path(__file__).resolve().parents[1]
TWINS = ROOT / "scenes" / "twins.xml"
W, H = 96, 64                  # not square: a transposed width and height would show

#: Every test but test00 builds the report and drives the browser.
needs_browser = [
    pytest.mark.slow,
    pytest.mark.skipif(not HAVE_CHROMIUM, reason=MISSING),
]


def browser_test(f):
    for mark in needs_browser:
        f = mark(f)
    return f


ARGS = ["--res", f"{W}x{H}", "--ref-spp", "8", "--stages", "shadow,direct,indirect1", "--caches", "100",
        "--speed-caches", "100", "--speed-base-caches", "100", "--speed-lumitexel", "32", "--speed-shadow", "256",
        "--pt-max-spp", "2", "--pt-max-s", "5", "--warm-runs", "1", "--no-stability", "--edit-spp", "4",
        "--no-progress"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The report folder and its report.json (a reference cache of its own, outside the repository)."""
    folder = tmp_path_factory.mktemp("report_browser")
    mp = pytest.MonkeyPatch()
    mp.setenv("MATEDIT_CACHE", str(folder / "refcache"))
    try:
        assert main(["report", str(TWINS), "-o", str(folder / "report"), *ARGS]) == 0
    finally:
        mp.undo()
    out = folder / "report"
    return out, json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def browser():
    with headless_chromium(script_timeout=60) as driver:
        yield driver


@pytest.fixture()
def page(browser, report):
    """The report opened from disk, every viewer loaded (a fresh page per test)."""
    out, _ = report
    browser.get((out / "index.html").as_uri())
    err = browser.execute_async_script(
        "var done = arguments[arguments.length - 1];"
        "window.mateditViewer.loadAll().then(function () { done(null); }, function (e) { done(String(e)); });")
    assert err is None, f"the viewers did not load: {err}"
    yield browser
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "favicon" not in e["message"]]
    assert not errors, f"the page logged errors: {errors}"


# ---------------------------------------------------------------------------------------------------------
# Helpers: find a viewer, read a canvas, compute what it should show
# ---------------------------------------------------------------------------------------------------------
def _stage(data, stage):
    return next(r for r in data["scenes"][0]["stages"] if r["stage"] == stage)


def _viewer_index(driver, first_src: str) -> int:
    i = driver.execute_script("var src = arguments[0]; return window.mateditViewer.viewers.findIndex("
                              "function (v) { return v.spec.views[0].src === src; });", first_src)
    assert i >= 0, f"no viewer shows {first_src}"
    return i


def _canvas(driver, vi: int, label: str) -> np.ndarray:
    """The pixels of viewer ``vi``'s canvas labelled ``label`` as HxWx4 uint8 (getImageData)."""
    w, h, b64 = driver.execute_script(
        "var v = window.mateditViewer.viewers[arguments[0]];"
        "var c = v.root.querySelector('canvas[data-label=\"' + arguments[1] + '\"]');"
        "var d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data, s = '';"
        "for (var i = 0; i < d.length; i += 8192) s += String.fromCharCode.apply(null, d.subarray(i, i + 8192));"
        "return [c.width, c.height, btoa(s)];", vi, label)
    return np.frombuffer(base64.b64decode(b64), dtype=np.uint8).reshape(h, w, 4)


def _half(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float16).astype(np.float64)


def _expected_radiance(out: Path, src: str, exposure: float) -> np.ndarray:
    """What a radiance view shows at 1x: the EXR beside ``src``, in half floats, through ``display``."""
    return to_uint8(display(_half(read_exr(out / (src[:-3] + ".exr"))), exposure=exposure))


def _set_range(driver, element, value) -> None:
    driver.execute_script("arguments[0].value = arguments[1];"
                          "arguments[0].dispatchEvent(new Event('input', {bubbles: true}));", element, value)


def _assert_same(shown: np.ndarray, expected: np.ndarray, what: str) -> None:
    """Canvas RGB equals the expected uint8 image (1 level apart where a rounding tie falls either way)."""
    assert shown.shape[:2] == expected.shape[:2], f"{what}: shape {shown.shape} != {expected.shape}"
    diff = np.abs(shown[..., :3].astype(int) - expected[..., :3].astype(int))
    assert diff.max() <= 1, f"{what}: a pixel differs by {diff.max()} levels"
    assert np.count_nonzero(diff) <= 0.001 * diff.size, f"{what}: {np.count_nonzero(diff)} values off by 1"  # measured 0
    assert (shown[..., 3] == 255).all()


# ---------------------------------------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------------------------------------
def test00_viewer_data_round_trips_and_refuses_nan():
    """The scripts' data decode to the image rounded to half floats (8-bit images exactly); NaN, a wrong
    shape or kind is refused; the page's own modules are outside the sections' code hash."""
    rng = np.random.default_rng(0)
    rad = (rng.random((5, 7, 3)) * 10.0 ** rng.uniform(-6, 5, (5, 7, 3))).astype(np.float32)
    rad[0, 0] = [1e6, 0.0, 65504.0]                                  # above half's range: clipped to it
    rec, back = decode_payload(payload_js("img/k/a.js", rad, "linear", exposure=2.0))
    assert (rec["w"], rec["h"], rec["c"], rec["exposure"]) == (7, 5, 3, 2.0)
    want = np.minimum(rad, HALF_MAX).astype(np.float16).astype(np.float32)
    assert back.dtype == np.float32 and np.array_equal(back, want)
    assert np.allclose(back[1:], rad[1:], rtol=2 ** -11, atol=6e-8)   # half precision (and its subnormals)
    err = rng.random((4, 3)).astype(np.float32)
    assert np.array_equal(decode_payload(payload_js("e.js", err, "error", vmax=0.5))[1],
                          err.astype(np.float16).astype(np.float32))
    u8 = rng.integers(0, 256, (3, 4, 3), dtype=np.uint8)
    assert np.array_equal(decode_payload(payload_js("p.js", u8, "srgb8"))[1], u8)
    bad = rad.copy()
    bad[1, 1, 1] = np.nan
    for args in ((bad, "linear"), (err, "linear"), (rad, "error"), (rad, "srgb8"), (rad, "hdr")):
        with pytest.raises(ValueError):
            payload_js("x.js", *args)
    hashed = {p.relative_to(ROOT).as_posix() for p in hashed_files()}
    assert "matedit/app/report/stages.py" in hashed and "matedit/app/report/cache.py" in hashed
    assert not hashed & {"matedit/app/report/html.py", "matedit/app/report/viewer.py"}


@browser_test
def test01_every_image_loads_from_file_url(page, report):
    out, data = report
    assert page.current_url.startswith("file://") and page.execute_script("return location.protocol") == "file:"
    text = (out / "index.html").read_text(encoding="utf-8")
    assert not re.search(r'(src|href)="(https?:)?//', text), "the report must not fetch anything from the network"
    state = page.execute_script(
        "var imgs = [].slice.call(document.images).map(function (i) { return [i.src, i.complete && i.naturalWidth]; });"
        "var vs = window.mateditViewer.viewers.map(function (v) {"
        "  return {drawn: v.drawn, error: v.error || null, canvases: [].slice.call(v.root.querySelectorAll("
        "    '.mv-vp canvas')).map(function (c) { var d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;"
        "    var lit = 0; for (var i = 0; i < d.length; i += 4) lit += (d[i] + d[i + 1] + d[i + 2]) > 0;"
        "    return [c.width, c.height, lit]; })}; });"
        "return {imgs: imgs, viewers: vs, scripts: Object.keys(window.mateditData).length};")
    assert all(ok for _, ok in state["imgs"]), f"images that did not load: {state['imgs']}"
    # one viewer per stage (shadow, direct, indirect1) and one for the edit
    assert len(state["viewers"]) == 3 + len(data["edits"]) and data["edits"]
    for v in state["viewers"]:
        assert v["error"] is None and v["drawn"] > 0
        for w, h, lit in v["canvases"]:
            assert (w, h) == (W, H) and lit > 0, f"an empty view: {v}"
    n_files = sum(len(r["_files"]) for r in data["scenes"][0]["stages"]) + sum(len(e["_files"]) for e in data["edits"])
    js = [f for r in data["scenes"][0]["stages"] for f in r["_files"] if f.endswith(".js")]
    js += [f for e in data["edits"] for f in e["_files"] if f.endswith(".js")]
    assert state["scripts"] == len(js) and n_files > len(js)            # every viewer script loaded; EXRs beside
    links = page.execute_script("return [].slice.call(document.querySelectorAll('.mv a[href$=\".exr\"]'))"
                                ".map(function (a) { return a.getAttribute('href'); });")
    assert links and all((out / h).is_file() for h in links)


def _zoomed(img: np.ndarray, z: int, ox: int, oy: int, cw: int, ch: int) -> np.ndarray:
    """What a view at zoom ``z`` panned to source pixel (ox, oy) shows in a cw x ch canvas."""
    return np.repeat(np.repeat(img, z, axis=0), z, axis=1)[oy * z: oy * z + ch, ox * z: ox * z + cw]


@browser_test
def test02_zoom_shows_whole_pixels(page, report):
    out, data = report
    rec = _stage(data, "direct")
    ex = data["settings"]["exposure"]
    vi = _viewer_index(page, rec["images"]["approx"])
    expected = {k: _expected_radiance(out, rec["images"][k], ex) for k in ("approx", "reference")}
    _assert_same(_canvas(page, vi, "approx"), expected["approx"], "approx at 1x")
    root = page.find_elements(By.CSS_SELECTOR, ".mv")[vi]

    def check(z, what):
        ox, oy = page.execute_script("var v = window.mateditViewer.viewers[arguments[0]]; return [v.ox, v.oy];", vi)
        cw, ch = min(W * z, VIEWPORT), min(H * z, VIEWPORT)
        for label in ("approx", "reference"):                # the pair zooms and pans together
            box = page.execute_script(
                "var c = window.mateditViewer.viewers[arguments[0]].root.querySelector("
                "'canvas[data-label=\"' + arguments[1] + '\"]'); var r = c.getBoundingClientRect();"
                "return [c.width, c.height, r.width, r.height];", vi, label)
            assert box == [cw, ch, cw, ch], f"{label} at {z}x: canvas {box}"
            _assert_same(_canvas(page, vi, label), _zoomed(expected[label], z, ox, oy, cw, ch), f"{label} {what}")
        return ox, oy

    for z in (2, 8):
        root.find_element(By.CSS_SELECTOR, f'button[data-zoom="{z}"]').click()
        ox, oy = check(z, f"at {z}x")
    assert (ox, oy) == (W // 2 - VIEWPORT // 16, 0)          # 8x keeps the centre: 64 of 96 columns shown
    canvas = root.find_element(By.CSS_SELECTOR, 'canvas[data-label="approx"]')
    page.execute_script("arguments[0].scrollIntoView({block: 'center'});", canvas)
    ActionChains(page).click_and_hold(canvas).move_by_offset(-80, 0).release().perform()   # drag left 10 pixels
    assert check(8, "panned at 8x") == (ox + 10, 0)


@browser_test
def test03_exposure_slider_changes_the_pixels(page, report):
    out, data = report
    src = _stage(data, "direct")["images"]["approx"]
    vi = _viewer_index(page, src)
    before = _canvas(page, vi, "approx")
    slider = page.find_elements(By.CSS_SELECTOR, ".mv")[vi].find_element(By.CSS_SELECTOR, "input.mv-exposure")
    _set_range(page, slider, -1.5)
    after = _canvas(page, vi, "approx")
    changed = np.any(before[..., :3] != after[..., :3], axis=2).mean()
    assert changed > 0.5, f"only {changed:.2%} of the pixels changed"                   # measured 0.97
    _assert_same(after, _expected_radiance(out, src, data["settings"]["exposure"] * 2 ** -1.5), "approx at -1.5 stops")
    wipe = _canvas(page, vi, "approx | reference")                 # the wipe follows the exposure too
    assert np.array_equal(wipe[:, : W // 2 - 1, :3], after[:, : W // 2 - 1, :3])


@browser_test
def test04_hover_shows_the_exr_values(page, report):
    out, data = report
    rec = _stage(data, "direct")
    vi = _viewer_index(page, rec["images"]["approx"])
    root = page.find_elements(By.CSS_SELECTOR, ".mv")[vi]
    root.find_element(By.CSS_SELECTOR, 'button[data-zoom="4"]').click()
    a = read_exr(out / (rec["images"]["approx"][:-3] + ".exr"))
    r = read_exr(out / (rec["images"]["reference"][:-3] + ".exr"))
    err = relmse_map(a, r)
    _, fmap = flip(a, r, exposure=data["settings"]["exposure"])
    canvas = root.find_element(By.CSS_SELECTOR, 'canvas[data-label="reference"]')     # hover the reference view
    page.execute_script("arguments[0].scrollIntoView({block: 'center'});", canvas)
    for px, py in ((5, 7), (40, 33), (95, 0), (63, 63)):
        # Selenium offsets are from the element's centre; aim at the middle of the pixel's 4x4 block
        ActionChains(page).move_to_element_with_offset(canvas, px * 4 + 2 - W * 2, py * 4 + 2 - H * 2).perform()
        last = page.execute_script("return window.mateditViewer.viewers[arguments[0]].last;", vi)
        assert (last["x"], last["y"]) == (px, py)
        for label, img in (("approx", a), ("reference", r)):
            np.testing.assert_allclose(last["values"][label], img[py, px], rtol=2 ** -11, atol=1e-7,
                                       err_msg=f"{label} at ({px}, {py})")
        np.testing.assert_allclose(last["values"]["relMSE map"][0], err[py, px], rtol=2 ** -11, atol=1e-7)
        np.testing.assert_allclose(last["values"]["FLIP map"][0], fmap[py, px], rtol=2 ** -11, atol=1e-4)
        text = root.find_element(By.CSS_SELECTOR, ".mv-read").text
        assert f"x={px} y={py}" in text and "approx (linear RGB)" in text
    loupe = page.execute_script("var c = window.mateditViewer.viewers[arguments[0]].root.querySelector('.mv-loupe');"
                                "return [c.width, c.height];", vi)
    assert loupe[0] > 4 * loupe[1] > 0                        # four magnified squares side by side


@browser_test
def test05_error_maps_share_a_scale_with_a_colour_bar(page, report):
    out, data = report
    recs = {s: _stage(data, s) for s in ("shadow", "direct", "indirect1")}
    shared = max(recs[s]["error_vmax"] for s in ("direct", "indirect1"))
    # the radiance stages' own scales differ (else sharing would not show); shadow (visibility) keeps its own
    assert min(recs[s]["error_vmax"] for s in ("direct", "indirect1")) < 0.9 * shared
    for name, rec in recs.items():
        vmax, what = (rec["error_vmax"], "this stage's own") if name == "shadow" else \
            (shared, "shared by twins.xml's radiance stages")
        vi = _viewer_index(page, rec["images"]["approx"])
        a = read_exr(out / (rec["images"]["approx"][:-3] + ".exr"))
        r = read_exr(out / (rec["images"]["reference"][:-3] + ".exr"))
        expected = error_map_image(_half(relmse_map(a, r)), vmax=vmax)
        shown = _canvas(page, vi, "relMSE map")
        off = np.any(shown[..., :3] != expected, axis=2).mean()
        assert off <= 0.002, f"{name}: {off:.2%} of the relMSE map's pixels off"   # measured 0
        bar = page.find_elements(By.CSS_SELECTOR, ".mv")[vi].find_elements(By.CSS_SELECTOR, ".mv-cbar-max")
        assert len(bar) == 2 and float(bar[0].text.split()[0]) == pytest.approx(vmax, rel=1e-3), bar[0].text
        assert what in bar[0].text and "FLIP" in bar[1].text, bar[0].text
        # the map's own scale (its 99th percentile) gives the colours error_map_image gives by default
        page.execute_script("var s = window.mateditViewer.viewers[arguments[0]].root.querySelector('.mv-scale');"
                            "s.value = 'own'; s.dispatchEvent(new Event('change'));", vi)
        _, data_err = decode_payload((out / rec["images"]["error"]).read_text())
        own = error_map_image(data_err)
        off = np.any(_canvas(page, vi, "relMSE map")[..., :3] != own, axis=2).mean()
        assert off <= 0.002, f"{name}: {off:.2%} off on its own scale"                # measured 0


@browser_test
def test06_wipes_move(page, report):
    out, data = report
    ex = data["settings"]["exposure"]
    rec = _stage(data, "direct")
    vi = _viewer_index(page, rec["images"]["approx"])
    root = page.find_elements(By.CSS_SELECTOR, ".mv")[vi]
    a, r = (_expected_radiance(out, rec["images"][k], ex) for k in ("approx", "reference"))
    wipe = root.find_element(By.CSS_SELECTOR, ".mv-wipe input")
    for pos in (20, 75):
        _set_range(page, wipe, pos)
        split = round(W * pos / 100)
        shown = _canvas(page, vi, "approx | reference")
        _assert_same(shown[:, :split], a[:, :split], f"wipe at {pos}: left")
        _assert_same(shown[:, split:], r[:, split:], f"wipe at {pos}: right")
        assert page.execute_script("return arguments[0].parentNode.querySelector('.mv-line').style.left;",
                                   wipe) == f"{split}px"
    e = data["edits"][0]
    vi = _viewer_index(page, e["images"]["before"])
    root = page.find_elements(By.CSS_SELECTOR, ".mv")[vi]
    before, after, mitsuba = (_expected_radiance(out, e["images"][k], ex) for k in ("before", "after", "mitsuba"))
    _, paint = decode_payload((out / e["images"]["paint"]).read_text())
    assert np.abs(after.astype(int) - before.astype(int)).max() > 10          # the edit changed the image
    wipes = root.find_elements(By.CSS_SELECTOR, ".mv-wipe input")
    assert len(wipes) == 2
    _set_range(page, wipes[0], 30)
    split = round(W * 0.3)
    shown = _canvas(page, vi, "before (approx) | after (approx)")
    _assert_same(shown[:, :split], before[:, :split], "before | after: left")
    _assert_same(shown[:, split:], after[:, split:], "before | after: right")
    wipes[1].find_element(By.XPATH, "..").find_element(By.TAG_NAME, "button").click()   # flip: all Mitsuba
    shown = _canvas(page, vi, "paint | Mitsuba re-render")
    _assert_same(shown, paint, "paint | Mitsuba flipped to the paint")
    wipes[1].find_element(By.XPATH, "..").find_element(By.TAG_NAME, "button").click()
    _assert_same(_canvas(page, vi, "paint | Mitsuba re-render"), mitsuba, "flipped to Mitsuba")


@browser_test
def test07_chart_point_labels_do_not_overlap(page):
    boxes = page.execute_script(
        "return [].slice.call(document.querySelectorAll('[id^=\"point-label\"]')).map(function (e) {"
        "  var r = e.getBoundingClientRect(), s = e.closest('svg');"
        "  return [e.id, e.textContent, r.left, r.top, r.right, r.bottom,"
        "          [].indexOf.call(document.querySelectorAll('svg'), s)]; });")
    if not boxes:
        pytest.skip("no chart point labels (elements with id point-label*) on the page: the matplotlib charts of "
                    "issue #18 are not merged here")
    for i, a in enumerate(boxes):
        assert a[4] > a[2] and a[5] > a[3], f"an empty label box: {a}"
        for b in boxes[i + 1:]:
            if a[6] != b[6]:
                continue
            overlap = min(a[4], b[4]) > max(a[2], b[2]) and min(a[5], b[5]) > max(a[3], b[3])
            assert not overlap, f"chart labels overlap: {a[:6]} and {b[:6]}"


@browser_test
def test08_screenshot(page, report, tmp_path):
    out, data = report
    vi = _viewer_index(page, _stage(data, "direct")["images"]["approx"])
    root = page.find_elements(By.CSS_SELECTOR, ".mv")[vi]
    page.execute_script("arguments[0].scrollIntoView();", root)
    root.find_element(By.CSS_SELECTOR, 'button[data-zoom="4"]').click()
    canvas = root.find_element(By.CSS_SELECTOR, 'canvas[data-label="approx"]')
    page.execute_script("arguments[0].scrollIntoView({block: 'center'});", canvas)
    ActionChains(page).move_to_element_with_offset(canvas, 10, -20).perform()
    shot = tmp_path / "report_viewer.png"
    assert page.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
