"""The studio page in a real browser: headless Chromium driven by Selenium (Debian's chromium-driver).

The server runs in this process (uvicorn on a thread, on a socket bound to port 0 before the app is made, so
the app knows its own origin). Most tests hold the numpy-only ``tests.studio_fakes.FakeState`` (fast, with a
known image) and, for verify, fakes built on ``FakeVerifyJob``; the slow test holds the real ``StudioState``
on ``scenes/cornell.xml`` at 64x64 (stroke, exact undo, a Mitsuba verify, Save, a server stopped and resumed)
and checks that the saved edit is what ``matedit edit --paint OUTDIR/strokes.json`` makes of it.

What the page shows is checked against an independent computation: the canvas bytes (``getImageData`` of
the render canvas, which holds the render at 1:1 whatever the zoom) against
``to_uint8(display(image, exposure))`` computed here in Python from the image the state holds. A 2d canvas
round-trips ``putImageData`` bytes exactly in Chromium (no colour management of ImageData), which
``test_canvas_round_trips_bytes`` checks first so a failure elsewhere cannot be blamed on the browser.
"""
from __future__ import annotations

import asyncio
import base64
import functools
import re
import secrets
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import uvicorn
from selenium.common.exceptions import JavascriptException
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By

import reference
from approx.translucent_medium import medium_of
from matedit.app.cli import main as cli_main
from matedit.app.studio.server import WS_OPTIONS, make_app
from matedit.app.studio.state import StudioConfig, StudioState
from matedit.core.color import display, parse_hex_color, to_uint8
from matedit.core.imageio import read_exr_channels, read_json
from tests.browser import HAVE_CHROMIUM, MISSING, headless_chromium
from tests.studio_fakes import FAIL_COLOR, FakeState, FakeVerifyJob

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not HAVE_CHROMIUM, reason=MISSING)


# ---------------------------------------------------------------------------------------------------------
# The server and the browser
# ---------------------------------------------------------------------------------------------------------
class Studio:
    """A studio server running on a thread of this process; ``url`` carries the token."""

    def __init__(self, config: StudioConfig, sock: socket.socket, state_factory=None, verify_factory=None):
        self.sock = sock
        self.port = sock.getsockname()[1]
        self.token = config.token
        self.config = config
        self.states = []                     # the state objects the app made (the fake's image is read there)

        def factory(*args, **kwargs):
            state = (state_factory or _real_state)(*args, **kwargs)
            self.states.append(state)
            return state

        self.app = make_app(config, state_factory=factory, verify_factory=verify_factory)
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", lifespan="on",
                                                    **{**WS_OPTIONS, "ws_max_size": 1 << 21}))
        self.thread = threading.Thread(target=lambda: asyncio.run(self.server.serve(sockets=[self.sock])),
                                       daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the studio server did not start")
            time.sleep(0.02)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def url(self) -> str:
        return f"{self.base}/?token={self.token}"

    @property
    def state(self):
        return self.states[-1]

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)
        self.sock.close()


def _real_state(*args, **kwargs):
    return StudioState(*args, **kwargs)


#: The fake at a size with room for a few strokes.
Fake = functools.partial(FakeState, size=(64, 48))
#: A stroke of this colour comes back with a warning (the page must show it where the user looks).
WARN_COLOR = "#00ff00"
WARNING = "unreachable colour: residual ΔE2000 7.5 (the fake's warning)"


class WarningFake(FakeState):
    """The fake, whose strokes of :data:`WARN_COLOR` carry a warning as the real solve's do."""

    def apply(self, msg):
        change = super().apply(msg)
        if msg.get("type") == "stroke" and msg.get("color") == WARN_COLOR:
            change.warnings = [WARNING]
        return change


@contextmanager
def studio(tmp_path: Path, state_factory=None, *, verify_factory=None, port: int = 0, token: str | None = None,
           **config):
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", port))              # bound first: the app is made knowing its port
    cfg = StudioConfig(scene=config.pop("scene", ROOT / "scenes/cornell.xml"),
                       outdir=config.pop("outdir", tmp_path / "studio_out"), port=sock.getsockname()[1],
                       token=token or secrets.token_urlsafe(16), **config).validate()
    s = Studio(cfg, sock, state_factory, verify_factory)
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="module")
def browser():
    with headless_chromium(script_timeout=30) as driver:
        yield driver


@pytest.fixture()
def page(browser):
    """The browser with one tab, cookies cleared (each test's server has its own token)."""
    while len(browser.window_handles) > 1:
        browser.switch_to.window(browser.window_handles[-1])
        browser.close()
    browser.switch_to.window(browser.window_handles[0])
    browser.get("about:blank")
    browser.delete_all_cookies()
    yield browser
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE" and "favicon" not in e["message"]
              and "WebSocket" not in e["message"]]
    assert not errors, f"the page logged errors: {errors}"


def hook(driver, name: str):
    return driver.execute_script(f"return window.studio ? window.studio.{name} : undefined;")


def wait_for(driver, condition: str, timeout: float = 30.0, what: str | None = None):
    """Poll the JS expression ``condition`` (over ``s = window.studio``) until truthy; return its value."""
    deadline = time.monotonic() + timeout
    js = f"const s = window.studio; if (!s) return null; return ({condition});"
    while True:
        try:
            value = driver.execute_script(js)
        except JavascriptException:
            value = None
        if value:
            return value
        if time.monotonic() > deadline:
            snapshot = driver.execute_script("return window.studio ? JSON.stringify(window.studio) : null;")
            raise AssertionError(f"timed out after {timeout} s waiting for {what or condition}; studio = {snapshot}")
        time.sleep(0.05)


def open_studio(driver, s: Studio, timeout: float = 30.0):
    driver.get(s.url)
    wait_for(driver, "s.ready && s.version >= 0", timeout, "the first image")


_READ_CANVAS = """
const c = document.getElementById('render');
const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
let out = '';
for (let i = 0; i < d.length; i += 0x8000) out += String.fromCharCode.apply(null, d.subarray(i, i + 0x8000));
return [c.width, c.height, btoa(out)];
"""


def canvas_rgb(driver) -> np.ndarray:
    """The render canvas's pixels (H, W, 3) uint8, as the page drew them."""
    w, h, b64 = driver.execute_script(_READ_CANVAS)
    return np.frombuffer(base64.b64decode(b64), dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()


def expected_bytes(image: np.ndarray, exposure: float) -> np.ndarray:
    """What the page must show for a linear image: matedit's own display transform, quantised."""
    return to_uint8(display(np.asarray(image, dtype=np.float32), exposure=exposure))


def draw(driver, points, *, zoom: int = 1) -> None:
    """A real pointer stroke through ``points`` (render pixels) on the page's overlay canvas.

    Selenium's offsets are CSS pixels from the element's centre; a render pixel is ``zoom`` CSS pixels.
    """
    el = driver.find_element(By.ID, "overlay")
    rect = driver.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.width, r.height];", el)
    cx, cy = rect[0] / 2, rect[1] / 2

    def offset(p):
        return int(round(p[0] * zoom - cx)), int(round(p[1] * zoom - cy))

    chain = ActionChains(driver, duration=10)
    x0, y0 = offset(points[0])
    chain.move_to_element_with_offset(el, x0, y0).click_and_hold()
    prev = (x0, y0)
    for p in points[1:]:
        q = offset(p)
        chain.move_by_offset(q[0] - prev[0], q[1] - prev[1])
        prev = q
    chain.release().perform()


def set_input(driver, element_id: str, value) -> None:
    """Type ``value`` into a number/text field as a user would (select all, type, Enter)."""
    el = driver.find_element(By.ID, element_id)
    el.click()
    el.send_keys("\ue009a")          # Ctrl+A
    el.send_keys(str(value))
    el.send_keys("\ue007")           # Enter: the change event


def press(driver, key: str, *, ctrl: bool = False, shift: bool = False) -> None:
    """A key press on the page itself (no field focused), as the page's shortcuts expect."""
    driver.execute_script("if (document.activeElement) document.activeElement.blur();")
    chain = ActionChains(driver)
    mods = [m for m, on in (("\ue009", ctrl), ("\ue008", shift)) if on]
    for m in mods:
        chain.key_down(m)
    chain.send_keys(key)
    for m in reversed(mods):
        chain.key_up(m)
    chain.perform()


def set_brush(driver, *, color: str, radius: float, hardness: float = 1.0) -> None:
    set_input(driver, "brush-hex", color)
    set_input(driver, "brush-size", radius)
    set_input(driver, "brush-hardness", hardness)
    assert driver.execute_script("return document.getElementById('brush-color').value;") == color.lower()


def disc_mask(shape, points, radius) -> np.ndarray:
    """Pixels whose centres lie within ``radius`` of the polyline (the stroke's footprint)."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    pts = np.asarray(points, dtype=float)
    d = np.full((h, w), np.inf)
    for a, b in zip(pts[:-1], pts[1:]) if len(pts) > 1 else [(pts[0], pts[0])]:
        ab = b - a
        t = np.clip(((xs - a[0]) * ab[0] + (ys - a[1]) * ab[1]) / max(float(ab @ ab), 1e-12), 0, 1)
        d = np.minimum(d, np.hypot(xs - a[0] - t * ab[0], ys - a[1] - t * ab[1]))
    return d <= radius


def colour_distance(img: np.ndarray, mask: np.ndarray, hex_color: str) -> float:
    """Mean distance (0-255 units) of the masked pixels to the display colour ``hex_color``."""
    target = np.asarray(parse_hex_color(hex_color)) * 255.0
    return float(np.linalg.norm(img[mask].astype(float) - target, axis=-1).mean())


def mitsuba_of(after: np.ndarray) -> np.ndarray:
    """The fake verify's "Mitsuba" image: the approx one, a little darker, so the wipe shows where it is."""
    return (0.8 * np.asarray(after, np.float32)).astype(np.float32)


def delta_e_of(height: int, width: int) -> np.ndarray:
    """The fake verify's ΔE map: 0 on the left edge rising to 12 on the right (past the colour bar's 10)."""
    return np.broadcast_to(np.linspace(0.0, 12.0, width, dtype=np.float32), (height, width)).copy()


class WipeVerify(FakeVerifyJob):
    """The fake verify job, its "Mitsuba" image darker than the approx one and its ΔE map a ramp (so the page's
    wipe and colour map can be told apart); 4096 spp asks for a slow one (50 passes), to be marked stale or
    cancelled while it runs."""

    def __init__(self, inputs, **kwargs):
        super().__init__(inputs, **kwargs)
        if self.spp == 4096:
            self.passes, self.delay_s = 50, 0.2

    async def run(self, emit):
        async def relabel(header, arrays=None):
            if header.get("type") == "verify_frame":
                h, w = arrays["delta_e"].shape
                arrays = {"rgb": mitsuba_of(arrays["rgb"]), "delta_e": delta_e_of(h, w)}
            await emit(header, arrays)
        await super().run(relabel)


class DyingVerify(FakeVerifyJob):
    """The fake verify job whose worker dies after its first pass."""
    fail_after = 1


# ---------------------------------------------------------------------------------------------------------
# The browser itself
# ---------------------------------------------------------------------------------------------------------
def test_canvas_round_trips_bytes(page):
    """putImageData then getImageData gives back the same bytes (no colour management on a 2d canvas)."""
    page.get("data:text/html,<canvas id=c width=64 height=64></canvas>")
    same = page.execute_script("""
        const c = document.getElementById('c').getContext('2d');
        const im = c.createImageData(64, 64);
        for (let i = 0; i < im.data.length; i++) im.data[i] = (i % 4 === 3) ? 255 : (i * 97) % 256;
        c.putImageData(im, 0, 0);
        const back = c.getImageData(0, 0, 64, 64).data;
        for (let i = 0; i < back.length; i++) if (back[i] !== im.data[i]) return false;
        return true;""")
    assert same


STATIC = ROOT / "matedit/app/studio/static"


def test_page_is_self_contained():
    """No CDN, no external font or script: every URL the page names is its own (relative) or data:."""
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    refs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)["']""", html)
    assert refs and all(not re.match(r"^[a-z]+:", r) or r.startswith("data:") for r in refs), refs
    css = (STATIC / "studio.css").read_text(encoding="utf-8")
    assert "@import" not in css and "url(" not in css and "@font-face" not in css
    js = (STATIC / "studio.js").read_text(encoding="utf-8")
    assert not re.search(r"https?://", js.replace("http://127.0.0.1", ""))
    assert "import " not in re.sub(r"//.*", "", js)                      # no modules to fetch


# ---------------------------------------------------------------------------------------------------------
# With the fake state (fast)
# ---------------------------------------------------------------------------------------------------------
def test_token_required(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        page.get(s.base + "/")
        text = page.find_element(By.TAG_NAME, "body").text.lower()
        assert "token" in text                           # the 403 page says how to get the URL
        assert page.execute_script("return typeof window.studio;") == "undefined"
        page.get(f"{s.base}/?token=wrong{s.token}")
        assert page.execute_script("return typeof window.studio;") == "undefined"
        logged = page.get_log("browser")                 # the refusals, as the browser saw them
        assert any("403" in e["message"] or "401" in e["message"] for e in logged)


def test_progress_then_first_image(page, tmp_path):
    with studio(tmp_path, functools.partial(Fake, cold_s=3.0)) as s:
        page.get(s.url)
        wait_for(page, "s.progressCount >= 1", 30, "a progress message")
        if not hook(page, "ready"):                      # still cold (the fake takes 3 s): the overlay is up
            overlay = page.find_element(By.ID, "progress")
            assert overlay.is_displayed() and "cold start" in overlay.text
        wait_for(page, "s.ready", 30, "the first image")
        assert hook(page, "progressBeforeImage") >= 1     # the cold start's steps were shown before the image
        last = hook(page, "lastProgress")
        assert last["phase"] == "cold" and last["step"]
        assert page.find_element(By.ID, "progress").get_attribute("hidden") is not None   # overlay gone
        # The first image is the state's, through matedit's display transform, byte for byte.
        exposure = hook(page, "exposure")
        assert np.array_equal(canvas_rgb(page), expected_bytes(s.state.current().image, exposure))


def test_stroke_undo_exact(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        first = canvas_rgb(page)
        h, w = first.shape[:2]
        colour, radius = "#1060e0", 5.0
        set_brush(page, color=colour, radius=radius)
        pts = [(w * 0.3, h * 0.4), (w * 0.45, h * 0.5), (w * 0.6, h * 0.55)]
        v0 = hook(page, "version")
        draw(page, pts)
        wait_for(page, f"s.version > {v0} && s.queued === 0", 30, "the stroke's state")
        after = canvas_rgb(page)
        mask = disc_mask((h, w), pts, radius - 1.0)
        before_d, after_d = colour_distance(first, mask, colour), colour_distance(after, mask, colour)
        assert after_d < 0.5 * before_d              # moved toward the paint colour
        assert hook(page, "historyLength") == 1
        # The canvas shows the state's image exactly.
        assert np.array_equal(after, expected_bytes(s.state.current().image, hook(page, "exposure")))
        # Undo (the button): the first image, byte for byte; redo brings the stroke back; Ctrl+Z undoes again.
        v1 = hook(page, "version")
        page.find_element(By.ID, "undo").click()
        wait_for(page, f"s.version > {v1} && s.historyLength === 0", 30, "undo")
        assert np.array_equal(canvas_rgb(page), first)
        assert page.find_element(By.ID, "undo").get_attribute("disabled") is not None
        v2 = hook(page, "version")
        page.find_element(By.ID, "redo").click()
        wait_for(page, f"s.version > {v2} && s.historyLength === 1", 30, "redo")
        assert np.array_equal(canvas_rgb(page), after)
        v3 = hook(page, "version")
        press(page, "z", ctrl=True)
        wait_for(page, f"s.version > {v3} && s.historyLength === 0", 30, "Ctrl+Z")
        assert np.array_equal(canvas_rgb(page), first)
        v4 = hook(page, "version")
        press(page, "Z", ctrl=True, shift=True)
        wait_for(page, f"s.version > {v4} && s.historyLength === 1", 30, "Ctrl+Shift+Z")
        assert np.array_equal(canvas_rgb(page), after)


def test_before_after_eyedropper_reset_and_controls(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        first = canvas_rgb(page)
        h, w = first.shape[:2]
        e = hook(page, "exposure")
        # The fake has no indirect light: only direct mode can be chosen.
        for mode, disabled in (("direct", False), ("indirect", True), ("auto", True)):
            radio = page.find_element(By.CSS_SELECTOR, f'input[name="mode"][value="{mode}"]')
            assert (radio.get_attribute("disabled") is not None) == disabled, mode
        # The source list holds the scene's objects.
        options = [o.get_attribute("value") for o in page.find_elements(By.CSS_SELECTOR, "#source option")]
        assert options == ["", *s.state.names]
        for k, colour in enumerate(("#c03020", "#2040c0")):
            set_brush(page, color=colour, radius=4.0)
            v = hook(page, "version")
            draw(page, [(w * (0.3 + 0.4 * k), h * 0.5)])
            wait_for(page, f"s.version > {v}", 30, f"stroke {k + 1}")
        after = canvas_rgb(page)
        items = page.find_elements(By.CSS_SELECTOR, "#history li")
        assert len(items) == 2 and all(i.get_attribute("data-id") in hook(page, "history") for i in items)
        # Before/after: the key b shows the image before any stroke, exactly; b again the current one.
        press(page, "b")
        assert np.array_equal(canvas_rgb(page), expected_bytes(s.state.before(), e))
        assert page.find_element(By.ID, "showing-before").is_displayed()
        page.find_element(By.ID, "before-after").click()
        assert np.array_equal(canvas_rgb(page), after)
        # The eyedropper (alt-click): the displayed colour of the render pixel under the pointer. At 2x zoom a
        # render pixel is 2x2 CSS pixels, so the pointer (whole CSS pixels) sits inside the one meant.
        press(page, "2")
        el = page.find_element(By.ID, "overlay")

        def at(x, y):
            return int((x + 0.5) * 2 - w), int((y + 0.5) * 2 - h)      # from the overlay's centre, CSS px

        x, y = int(w * 0.8), int(h * 0.2)
        ActionChains(page, duration=10).key_down("\ue00a").move_to_element_with_offset(el, *at(x, y)).click() \
            .key_up("\ue00a").perform()
        want = "#" + "".join(f"{b:02x}" for b in after[y, x])
        assert page.find_element(By.ID, "brush-hex").get_attribute("value") == want
        # ... and with the key i, under another exposure.
        set_input(page, "exposure", 1.7)
        press(page, "i")
        x, y = int(w * 0.1), int(h * 0.9)
        ActionChains(page, duration=10).move_to_element_with_offset(el, *at(x, y)).click().perform()
        want = "#" + "".join(f"{b:02x}" for b in expected_bytes(s.state.current().image, 1.7)[y, x])
        assert page.find_element(By.ID, "brush-hex").get_attribute("value") == want
        assert hook(page, "historyLength") == 2          # picking painted nothing
        # Reset: every stroke undone, the first image exactly; redo is offered.
        set_input(page, "exposure", e)
        v = hook(page, "version")
        page.find_element(By.ID, "reset").click()
        wait_for(page, f"s.version > {v} && s.historyLength === 0", 30, "reset")
        assert np.array_equal(canvas_rgb(page), first)
        assert hook(page, "redoLength") == 2
        assert page.find_element(By.ID, "redo").get_attribute("disabled") is None


def test_zoom_maps_pointer_to_render_pixels(page, tmp_path):
    """At 3x zoom a stroke lands on the render pixels under the pointer (coordinates divided by the zoom)."""
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        first = canvas_rgb(page)
        h, w = first.shape[:2]
        press(page, "3")
        assert hook(page, "zoom") == 3
        css_w = page.execute_script("return document.getElementById('render').getBoundingClientRect().width;")
        assert css_w == 3 * w
        colour, radius = "#20c040", 3.0
        set_brush(page, color=colour, radius=radius)
        centre = (w * 0.7, h * 0.3)
        v0 = hook(page, "version")
        draw(page, [centre], zoom=3)
        wait_for(page, f"s.version > {v0}", 30, "the stroke")
        after = canvas_rgb(page)
        changed = np.any(after != first, axis=-1)
        ys, xs = np.nonzero(changed)
        assert changed.any()
        # The changed pixels sit around the pointer's render pixel (not 3x further out).
        assert abs(xs.mean() + 0.5 - centre[0]) < 1.5 and abs(ys.mean() + 0.5 - centre[1]) < 1.5


def test_exposure_is_display(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        image = s.state.current().image
        for exposure in (2.5, 0.37, 1.0):
            set_input(page, "exposure", exposure)
            wait_for(page, f"Math.abs(s.exposure - {exposure}) < 1e-12", 10, f"exposure {exposure}")
            shown = canvas_rgb(page)
            want = expected_bytes(image, exposure)
            assert np.array_equal(shown, want), f"exposure {exposure}: {np.count_nonzero(shown != want)} bytes differ"
        # The keyboard: '+' is a third of a stop up.
        press(page, "+")
        e = hook(page, "exposure")
        assert e == pytest.approx(2 ** (1 / 3), rel=1e-3)
        assert np.array_equal(canvas_rgb(page), expected_bytes(image, e))


def test_strokes_queue_during_a_slow_solve(page, tmp_path):
    with studio(tmp_path, functools.partial(Fake, delay_s=2.0)) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        set_brush(page, color="#e0a020", radius=3.0)
        v0 = hook(page, "version")
        for k in range(3):
            draw(page, [(w * (0.2 + 0.25 * k), h * 0.5)])
        # Three strokes out, the first still solving: the page shows them pending (queued, on the overlay).
        assert hook(page, "queued") >= 2
        overlay_alpha = page.execute_script("""
            const o = document.getElementById('overlay');
            const d = o.getContext('2d').getImageData(0, 0, o.width, o.height).data;
            let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;""")
        assert overlay_alpha > 0
        wait_for(page, "s.historyLength === 3 && s.queued === 0", 60, "all three strokes")
        landed = hook(page, "history")
        serials = [int(i.rsplit("-", 1)[1]) for i in landed]
        assert serials == sorted(serials) and len(set(serials)) == 3    # in the order drawn
        assert hook(page, "version") >= v0 + 3


def test_failing_stroke_shows_error_and_page_keeps_working(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        set_brush(page, color=FAIL_COLOR, radius=3.0)
        draw(page, [(w * 0.5, h * 0.5)])
        err = wait_for(page, "s.lastError", 30, "the error")
        assert err["problem"] and err["fix"] and err["where"]
        box = page.find_element(By.ID, "error-box")
        assert box.is_displayed() and err["problem"] in box.text
        assert hook(page, "historyLength") == 0 and hook(page, "queued") == 0
        # The page keeps working: a good stroke lands.
        set_brush(page, color="#3080ff", radius=3.0)
        v = hook(page, "version")
        draw(page, [(w * 0.3, h * 0.3)])
        wait_for(page, f"s.version > {v} && s.historyLength === 1", 30, "the next stroke")


def test_warnings_shown_next_to_the_canvas(page, tmp_path):
    with studio(tmp_path, functools.partial(WarningFake, size=(64, 48))) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        set_brush(page, color=WARN_COLOR, radius=3.0)
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v}", 30, "the stroke")
        assert hook(page, "lastWarnings") == [WARNING]
        box = page.find_element(By.ID, "warnings")
        assert box.is_displayed() and WARNING in box.text
        # Beside the canvas: its box starts within a few pixels of the render's right edge, at its top.
        canvas_box = page.find_element(By.ID, "render").rect
        assert abs(box.rect["x"] - (canvas_box["x"] + canvas_box["width"])) < 40
        # The next stroke without a warning clears it.
        set_brush(page, color="#3050a0", radius=3.0)
        v = hook(page, "version")
        draw(page, [(w * 0.3, h * 0.3)])
        wait_for(page, f"s.version > {v}", 30, "the next stroke")
        assert hook(page, "lastWarnings") == [] and not box.is_displayed()


def test_quick_preview_then_refine(page, tmp_path):
    """With radiance caches a stroke shows its quick preview, then the full render: the stroke's warnings stay."""
    with studio(tmp_path, functools.partial(WarningFake, size=(64, 48), quick=True)) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        set_brush(page, color=WARN_COLOR, radius=3.0)
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version >= {v + 2} && s.preview === 'full'", 30, "the refine")
        assert hook(page, "lastWarnings") == [WARNING]
        assert page.find_element(By.ID, "warnings").is_displayed()
        lat = hook(page, "latencies")[-1]
        assert lat["preview"] == "quick" and lat["refineMs"] >= lat["ms"]
        assert np.array_equal(canvas_rgb(page), expected_bytes(s.state.current().image, hook(page, "exposure")))
        assert "full render" in page.find_element(By.ID, "status").text


def test_second_tab_is_a_viewer(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        writer = page.current_window_handle
        assert hook(page, "role") == "writer"
        page.switch_to.new_window("tab")
        viewer = page.current_window_handle
        page.get(s.url)
        wait_for(page, "s.role === 'viewer' && s.version >= 0", 30, "the viewer's first image")
        banner = page.find_element(By.ID, "banner")
        assert banner.is_displayed() and "another tab" in banner.text
        for control in ("undo", "save", "verify"):
            assert page.find_element(By.ID, control).get_attribute("disabled") is not None
        assert page.execute_script("return document.getElementById('brush-controls').disabled;")
        # The writer paints; the viewer sees the same state.
        page.switch_to.window(writer)
        h, w = canvas_rgb(page).shape[:2]
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v}", 30, "the writer's stroke")
        painted = canvas_rgb(page)
        page.switch_to.window(viewer)
        wait_for(page, f"s.version > {v}", 30, "the viewer's update")
        assert np.array_equal(canvas_rgb(page), painted)
        # The writer's tab closes: the viewer becomes the writer.
        page.switch_to.window(writer)
        page.close()
        page.switch_to.window(viewer)
        wait_for(page, "s.role === 'writer'", 30, "promotion")
        assert page.execute_script("return document.getElementById('brush-controls').disabled;") is False
        assert page.find_element(By.ID, "save").get_attribute("disabled") is None


#: The ΔE map's colours at 0 and at >= 10: viridis' two ends (matplotlib's _viridis_data, first and last
#: entries, times 255 and rounded).
VIRIDIS_0, VIRIDIS_1 = (68, 1, 84), (253, 231, 37)


def test_verify_wipe_delta_e_stale_cancel(page, tmp_path):
    with studio(tmp_path, Fake, verify_factory=WipeVerify) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        set_brush(page, color="#d04010", radius=4.0)
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v}", 30, "the stroke")
        after = s.state.current().image
        e = hook(page, "exposure")
        # A verify runs to the end: its progress, then the wipe (approx left, Mitsuba right, at the middle).
        set_input(page, "verify-spp", 16)
        page.find_element(By.ID, "verify").click()
        wait_for(page, "s.verifyStatus === 'done'", 30, "the verify")
        assert hook(page, "verifySpp") == 16 and hook(page, "verifyStale") is False
        assert "16 / 16" in page.find_element(By.ID, "verify-spp-text").text
        shown = canvas_rgb(page)
        cut = round(0.5 * w)
        assert np.array_equal(shown[:, :cut], expected_bytes(after, e)[:, :cut])
        assert np.array_equal(shown[:, cut:], expected_bytes(mitsuba_of(after), e)[:, cut:])
        # The ΔE map on the Mitsuba side, with its colour bar: 0 and >= 10 are the map's two ends.
        page.find_element(By.ID, "verify-de").click()
        assert page.find_element(By.ID, "colorbar-wrap").is_displayed()
        shown = canvas_rgb(page)
        de = delta_e_of(h, w)
        assert np.all(shown[:, cut:][de[:, cut:] >= 10] == VIRIDIS_1)
        page.execute_script("const r = document.getElementById('verify-wipe'); r.value = '0';"
                            " r.dispatchEvent(new Event('input', {bubbles: true}));")
        shown = canvas_rgb(page)
        assert np.all(shown[de == 0] == VIRIDIS_0) and np.all(shown[de >= 10] == VIRIDIS_1)
        lum = shown.astype(float) @ (0.2126, 0.7152, 0.0722)
        assert np.all(np.diff(lum[0]) >= -1e-9)           # brighter with the error, left to right
        page.find_element(By.ID, "verify-de").click()
        page.find_element(By.ID, "verify-show").click()
        assert np.array_equal(canvas_rgb(page), expected_bytes(after, e))   # off: the approx render again
        # A slow verify: a stroke while it runs marks it stale (the badge); Cancel stops it.
        set_input(page, "verify-spp", 4096)
        page.find_element(By.ID, "verify").click()
        wait_for(page, "s.verifyStatus === 'started' && s.verifySpp > 0", 30, "the slow verify's first frame")
        v = hook(page, "version")
        draw(page, [(w * 0.25, h * 0.25)])
        wait_for(page, f"s.version > {v} && s.verifyStale", 30, "the stale mark")
        assert page.find_element(By.ID, "verify-stale").is_displayed()
        page.find_element(By.ID, "verify-cancel").click()
        wait_for(page, "s.verifyStatus === 'cancelled'", 30, "the cancel")
        assert page.find_element(By.ID, "verify-cancel").get_attribute("disabled") is not None


def test_verify_failure_is_shown(page, tmp_path):
    with studio(tmp_path, Fake, verify_factory=DyingVerify) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        # Nothing to verify yet: the refusal is shown, and the verify is not left waiting.
        page.find_element(By.ID, "verify").click()
        wait_for(page, "s.verifyStatus === 'refused'", 30, "the refusal")
        assert "not started" in page.find_element(By.ID, "verify-message").text
        assert page.find_element(By.ID, "error-box").is_displayed()
        assert page.find_element(By.ID, "verify-cancel").get_attribute("disabled") is not None
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v}", 30, "the stroke")
        page.find_element(By.ID, "verify").click()
        wait_for(page, "s.verifyStatus === 'failed'", 30, "the failure")
        message = page.find_element(By.ID, "verify-message")
        assert message.is_displayed() and "failed" in message.text and "status -9" in message.text
        # The page keeps working: another stroke lands.
        v = hook(page, "version")
        draw(page, [(w * 0.3, h * 0.3)])
        wait_for(page, f"s.version > {v} && s.historyLength === 2", 30, "the next stroke")


def test_reconnects_after_the_server_restarts(page, tmp_path):
    """The socket closes: a banner says so and the page retries; a server back on the same port is picked up."""
    with studio(tmp_path, Fake, outdir=tmp_path / "one") as s:
        open_studio(page, s)
        port, token = s.port, s.token
    wait_for(page, "!s.connected", 30, "the page to notice the closed socket")
    banner = page.find_element(By.ID, "banner")
    assert banner.is_displayed() and "reconnecting" in banner.text
    assert page.find_element(By.ID, "undo").get_attribute("disabled") is not None
    assert page.execute_script("return document.getElementById('brush-controls').disabled;")
    with studio(tmp_path, Fake, outdir=tmp_path / "two", port=port, token=token) as s2:
        wait_for(page, "s.connected && s.ready", 60, "the reconnect")
        assert not banner.is_displayed()
        h, w = canvas_rgb(page).shape[:2]
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v} && s.historyLength === 1", 30, "a stroke on the new server")
        assert len(s2.state.log.entries()) == 1


def test_save_shows_folder_and_files(page, tmp_path):
    with studio(tmp_path, Fake) as s:
        open_studio(page, s)
        h, w = canvas_rgb(page).shape[:2]
        v = hook(page, "version")
        draw(page, [(w * 0.5, h * 0.5)])
        wait_for(page, f"s.version > {v}", 30, "the stroke")
        page.find_element(By.ID, "save").click()
        saved = wait_for(page, "s.saved", 30, "the saved message")
        assert Path(saved["outdir"]) == s.config.outdir and saved["files"]
        text = page.find_element(By.ID, "saved").text
        assert str(s.config.outdir) in text and all(f in text for f in saved["files"])
        for f in saved["files"]:
            assert (s.config.outdir / f).is_file()


# ---------------------------------------------------------------------------------------------------------
# With the real StudioState: the studio and `matedit edit --paint` are one editor
# ---------------------------------------------------------------------------------------------------------
def _map_files(folder: Path) -> dict[str, Path]:
    """The edited maps beside ``scene.xml`` (the EXR textures and PLY shapes ``write_edited_scene`` writes)."""
    skip = {"before.exr", "after.exr", "verify.exr", "verify_before.exr"}
    return {p.name: p for p in sorted(folder.iterdir()) if p.suffix in (".exr", ".ply") and p.name not in skip}


def _ply_arrays(path: Path) -> dict[str, np.ndarray]:
    import mitsuba as mi
    mesh = mi.load_dict({"type": "ply", "filename": str(path)})
    return {k: np.asarray(v) for k, v in mi.traverse(mesh).items()
            if k.startswith(("vertex_", "face_")) and hasattr(v, "__len__")}


@pytest.mark.slow
def test_real_state_stroke_undo_verify_save_resume_replay(page, tmp_path, variant):
    outdir = tmp_path / "studio_out"
    with studio(tmp_path, None, outdir=outdir, res=(64, 64), caches=0) as s:
        open_studio(page, s, timeout=600)
        first = canvas_rgb(page)
        assert first.shape[:2] == (64, 64)
        colour, radius = "#b02818", 2.5
        set_brush(page, color=colour, radius=radius)
        pts = [(7.5, 25.0), (10.0, 40.0)]              # the left wall (scenes/paint/cornell_left_wall_red.json / 4)
        v0 = hook(page, "version")
        draw(page, pts, zoom=1)
        wait_for(page, f"s.version > {v0} && s.queued === 0", 300, "the solve")
        assert hook(page, "lastError") is None
        after = canvas_rgb(page)
        mask = disc_mask((64, 64), pts, radius - 1.0)
        d0, d1 = colour_distance(first, mask, colour), colour_distance(after, mask, colour)
        assert d1 < 0.6 * d0                          # toward the paint colour; measured d1/d0 = 0.41
        v1 = hook(page, "version")
        page.find_element(By.ID, "undo").click()
        wait_for(page, f"s.version > {v1}", 300, "undo")
        assert np.array_equal(canvas_rgb(page), first)  # the exact first image
        v2 = hook(page, "version")
        page.find_element(By.ID, "redo").click()
        wait_for(page, f"s.version > {v2} && s.historyLength === 1", 300, "redo")
        redone = canvas_rgb(page)
        # Verify with Mitsuba (a separate process) while the edit is open: frames stream in, then done.
        set_input(page, "verify-spp", 16)
        page.find_element(By.ID, "verify").click()
        wait_for(page, "s.verifyStatus === 'done' || s.verifyStatus === 'failed'", 600, "the Mitsuba verify")
        assert hook(page, "verifyStatus") == "done", page.find_element(By.ID, "verify-message").text
        assert hook(page, "verifySpp") == 16
        assert page.find_element(By.ID, "verify-metrics").text
        shown = canvas_rgb(page)                        # the wipe: approx left, Mitsuba right
        cut = 32
        assert np.array_equal(shown[:, :cut], redone[:, :cut])
        # The approx render holds direct light only (caches 0); Mitsuba's paths add the indirect light: brighter.
        gain = shown[:, cut:].astype(float).mean() - redone[:, cut:].astype(float).mean()
        assert gain > 5                                 # measured 33.6 (0-255 units)
        page.find_element(By.ID, "verify-show").click()
        assert np.array_equal(canvas_rgb(page), redone)
        page.find_element(By.ID, "save").click()
        saved = wait_for(page, "s.saved", 300, "the saved message")
        assert Path(saved["outdir"]).resolve() == outdir.resolve()
        assert page.find_element(By.ID, "saved").is_displayed()
        port, token = s.port, s.token
    # The server stops; one started with --resume OUTDIR on the same address: the open page reconnects to the
    # same edit (its stroke replayed from the autosaved log), nothing lost.
    wait_for(page, "!s.connected", 30, "the page to notice the stop")
    with studio(tmp_path, None, outdir=outdir, res=(64, 64), caches=0, resume=True, port=port, token=token):
        wait_for(page, "s.connected && s.ready && s.historyLength === 1", 600, "the resumed session")
        resumed = canvas_rgb(page)
        assert np.abs(resumed.astype(int) - redone.astype(int)).max() <= 1     # measured 0
    for name in ("scene.xml", "strokes.json", "edit.json", "before.exr", "after.exr"):
        assert (outdir / name).is_file(), name
    reference.load_scene(outdir / "scene.xml")         # Mitsuba loads the saved scene
    replay = tmp_path / "replay"
    rc = cli_main(["edit", str(ROOT / "scenes/cornell.xml"), "--res", "64x64", "--caches", "0",
                   "--paint", str(outdir / "strokes.json"), "-o", str(replay)])
    assert rc == 0
    ours, theirs = _map_files(outdir), _map_files(replay)
    assert ours and ours.keys() == theirs.keys()
    for name, path in ours.items():
        if path.suffix == ".exr":
            a, b = read_exr_channels(path), read_exr_channels(theirs[name])
        else:
            a, b = _ply_arrays(path), _ply_arrays(theirs[name])
        assert a.keys() == b.keys()
        for k in a:
            assert np.max(np.abs(np.asarray(a[k]) - np.asarray(b[k]))) <= 1e-6, f"{name}:{k}"
    ours_final, theirs_final = read_json(outdir / "edit.json")["final"], read_json(replay / "edit.json")["final"]
    assert ours_final["edited_objects"] == theirs_final["edited_objects"]


@pytest.mark.slow
def test_real_state_translucent_stroke(page, tmp_path, variant):
    """A stroke on scenes/translucent.xml's creature edits its medium (edit/translucent.py): the page shows the
    medium in the edits box, the render moves toward the paint; an unreachable colour's warning is shown
    beside the canvas; undo gives the first image back exactly; Save writes the new medium."""
    outdir = tmp_path / "studio_out"
    with studio(tmp_path, None, scene=ROOT / "scenes/translucent.xml", outdir=outdir, res=(48, 48), caches=0) as s:
        open_studio(page, s, timeout=600)
        first = canvas_rgb(page)
        colour, radius = "#5a4a40", 2.0
        pts = [(31.5, 39.5)]                          # inside the creature at 48x48 (its silhouette 2 px around)
        set_brush(page, color=colour, radius=radius)
        v0 = hook(page, "version")
        draw(page, pts, zoom=1)
        wait_for(page, f"s.version > {v0} && s.queued === 0", 300, "the translucent solve")
        assert hook(page, "lastError") is None
        edits = page.find_element(By.ID, "edits").text
        assert "creature: translucent (albedo)" in edits and "sigma_t" in edits, edits
        after = canvas_rgb(page)
        assert np.array_equal(after, expected_bytes(s.state.current().image, hook(page, "exposure")))
        mask = disc_mask((48, 48), pts, radius - 0.5)
        d0, d1 = colour_distance(first, mask, colour), colour_distance(after, mask, colour)
        assert d1 < 0.5 * d0                          # toward the paint colour
        # White is brighter than any medium shows: the closest admissible one and a warning beside the canvas.
        set_brush(page, color="#ffffff", radius=radius)
        v1 = hook(page, "version")
        draw(page, pts, zoom=1)
        wait_for(page, f"s.version > {v1} && s.queued === 0", 300, "the unreachable stroke")
        box = page.find_element(By.ID, "warnings")
        assert box.is_displayed() and "closest admissible medium" in box.text, box.text
        v2 = hook(page, "version")
        page.find_element(By.ID, "undo").click()
        wait_for(page, f"s.version > {v2} && s.historyLength === 1", 300, "undo")
        assert np.array_equal(canvas_rgb(page), after)  # the medium of the first stroke, exactly
        page.find_element(By.ID, "save").click()
        wait_for(page, "s.saved", 300, "the saved message")
    final = read_json(outdir / "edit.json")["final"]
    assert "creature" in final["media"] and final["edited_objects"] == []
    scene = reference.load_scene(outdir / "scene.xml")
    (shape,) = [sh for sh in scene.shapes() if sh.id() == "creature"]
    assert np.abs(medium_of(shape).albedo - final["media"]["creature"]["albedo"]).max() < 1e-6
