#!/usr/bin/env python
"""Benchmark: the studio as a user meets it, measured from the browser (issue 13's Targets).

Starts ``matedit studio SCENE --port 0`` (the real editor) in a subprocess and drives headless Chromium
(Selenium, Debian's chromium-driver) through scripted pointer strokes on the page:

- ``cold_start``: launching ``matedit studio`` to the page's first image (the page's first ``state``
  frame, ``performance.timeOrigin + firstImageMs`` in the browser's clock), the server's own cold-start time
  (its ``cold_s`` where it reports one, else the elapsed time of its last progress step) and the progress
  messages the page showed on the way;
- ``direct``: ``--direct`` strokes (default 20, after ``--warmup`` strokes that are excluded: their kernels
  compile), each a short drag on a different spot of a wall, the floor or the box, in direct mode with
  reach local and a colour of its own (a real new solve every time). Latency: ``performance.now()`` in the
  page from the stroke's ``pointerup`` to the canvas holding its state's image (the page's own
  ``window.studio.latencies``), median and p95; the server's ``solve_s`` / ``total_s`` beside it, and the
  page's share (latency minus the server's ``total_s``: the frame's transfer, the display transform, the draw).
  With radiance caches the first image of a stroke is the editor's quick preview (same maps, the indirect
  light re-shaded) and the full render follows as a ``refine`` state: the Target is timed to the first image,
  ``direct_full_render`` to the full one; each stroke waits for its full render before the next one;
- ``indirect``: ``--indirect`` strokes (default 5: each indirect solve is several times a direct one) on the
  back wall where the side walls' colour reaches it, in indirect mode (skipped when the session has no
  indirect light, ``--caches 0``);
- ``memory``: ``--hold`` strokes in a row (default 50, direct) on the same session; the server process's
  resident memory (``VmRSS`` of ``/proc/PID/status``) after each stroke, against the warm footprint (after the
  warm-up: ``--warmup`` direct strokes and, with indirect light, one indirect stroke, so that every mode's
  kernels exist and its one-time allocations are made) + 10 %; also against the session's first stroke; also the growth within the hold alone
  (against its own first stroke), which separates a leak from the bounded stack of renderer states the
  editor keeps for exact undo (it fills over the first strokes of a session).

Targets (issue 13): direct median <= 0.5 s, p95 <= 0.8 s at 256x256 with 12,000 caches; indirect: aim
<= 1.5 s; memory <= warm + 10 %. The JSON (``--out``, default ``docs/benchmarks/studio.json``) names the
machine (:func:`matedit.core.provenance.provenance`) and holds every stroke's numbers.

Usage::

    PYTHONPATH=. .venv/bin/python scripts/bench_studio.py                                   # the Targets' size
    PYTHONPATH=. .venv/bin/python scripts/bench_studio.py --res 64x64 --caches 2000 --out out/bench_studio.json
"""
from __future__ import annotations

import argparse
import colorsys
import json
import os
import queue
import re
import secrets
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import reference
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By

from matedit.core.imageio import write_json
from matedit.core.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
CHROME_ARGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--window-size=1600,1200", "--force-device-scale-factor=1")
TARGETS = {"direct_median_s": 0.5, "direct_p95_s": 0.8, "indirect_median_s": 1.5, "memory_growth": 0.10}

# Spots on scenes/cornell.xml, in units of the image size (x, y from the top-left): the two coloured side
# walls, the back wall, the floor and the short box's front. Each stroke is a short vertical drag there.
DIRECT_SPOTS = [(0.086, 0.35), (0.89, 0.35), (0.27, 0.23), (0.47, 0.25), (0.086, 0.51), (0.90, 0.51),
                (0.62, 0.20), (0.47, 0.90), (0.098, 0.66), (0.89, 0.66), (0.31, 0.47), (0.63, 0.90),
                (0.070, 0.23), (0.92, 0.23), (0.43, 0.51), (0.25, 0.92), (0.59, 0.63), (0.78, 0.88),
                (0.74, 0.16), (0.57, 0.74)]
# Where the side walls' light reaches the back wall (scenes/paint/cornell_back_wall_reflection_red.json).
INDIRECT_SPOTS = [(0.246, 0.43), (0.75, 0.43), (0.246, 0.33), (0.75, 0.33), (0.246, 0.53)]


def _colour(k: int) -> str:
    """The k-th stroke's colour: hues a golden angle apart, moderate saturation (reachable on most surfaces)."""
    r, g, b = colorsys.hsv_to_rgb((0.11 + 0.618034 * k) % 1.0, 0.55, 0.75)
    return "#" + "".join(f"{round(255 * c):02x}" for c in (r, g, b))


def _rss_kib(pid: int) -> dict[str, int]:
    """``VmRSS`` and ``VmHWM`` (KiB) of a process, from ``/proc/PID/status``."""
    out = {}
    with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM"):
                out[key] = int(value.split()[0])
    return out


def _finished(progress: dict | None) -> float | None:
    """The server's elapsed seconds at its last cold-start step, when that step is the last (done == total)."""
    if progress and progress.get("total") and progress.get("done") == progress.get("total"):
        return progress.get("elapsed_s")
    return None


def _lat(strokes: list[dict]) -> list[float]:
    return [r["latency_s"] for r in strokes]


def _full(strokes: list[dict]) -> list[float]:
    return [r["full_render_latency_s"] for r in strokes if r["full_render_latency_s"] is not None]


def _srv(strokes: list[dict], key: str) -> list[float]:
    """The server's own ``timings[key]`` of each stroke that reports it."""
    return [r["server"][key] for r in strokes if (r["server"] or {}).get(key) is not None]


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "median_s": float(np.median(a)), "p95_s": float(np.percentile(a, 95)),
            "min_s": float(a.min()), "max_s": float(a.max()), "mean_s": float(a.mean())}


class Server:
    """``matedit studio`` in a subprocess; ``url`` once it printed it."""

    def __init__(self, args, outdir: Path, token: str):
        cmd = [sys.executable, "-m", "matedit.app.cli", "studio", str(args.scene), "--port", "0",
               "--res", args.res, "--caches", str(args.caches), "-o", str(outdir)]
        env = {**os.environ, "MATEDIT_STUDIO_TOKEN": token, "PYTHONUNBUFFERED": "1"}
        env.setdefault("PYTHONPATH", str(ROOT))
        self.launched_epoch = time.time()
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
                                     cwd=ROOT)
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        self.url = self._wait_url(args.timeout)

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.log.append(line.rstrip("\n"))
            self.lines.put(line)

    def _wait_url(self, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            m = re.search(r"https?://\S+token=\S+", line)
            if m:
                return m.group(0).rstrip(".,;")
        raise RuntimeError("matedit studio printed no URL; its output:\n" + "\n".join(self.log[-40:]))

    def status(self) -> dict | None:
        base, _, token = self.url.partition("/?token=")
        req = urllib.request.Request(f"{base}/api/status", headers={"Authorization": f"token {token}"})
        try:
            with urllib.request.urlopen(req, timeout=10) as r:
                return json.loads(r.read().decode("utf-8"))
        except (OSError, ValueError):
            return None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


#: How often the page checks a wait's condition (:meth:`Page.wait`), in ms.
POLL_MS = 25


class Page:
    """The studio page in headless Chromium, driven as a user would (pointer strokes, the page's fields)."""

    def __init__(self, url: str):
        options = webdriver.ChromeOptions()
        options.binary_location = str(CHROMIUM)
        for a in CHROME_ARGS:
            options.add_argument(a)
        self.profile = tempfile.mkdtemp(prefix="matedit-bench-chromium-")
        options.add_argument(f"--user-data-dir={self.profile}")
        self.driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
        self.driver.get(url)

    def hook(self, expr: str):
        return self.driver.execute_script(f"const s = window.studio; return s ? ({expr}) : null;")

    def wait(self, condition: str, timeout: float, what: str):
        """Wait in the page for ``condition`` (a JS expression of the hook ``s``) to hold, and return its value.

        One asynchronous WebDriver call whose script checks the hook every :data:`POLL_MS` ms inside the page:
        polling from Python instead (a WebDriver round trip through chromedriver every few ms) takes CPU
        from the server it measures on a small machine, which a user's browser does not."""
        self.driver.set_script_timeout(timeout + 5.0)
        value = self.driver.execute_async_script(
            "const [cond, ms, poll] = arguments; const done = arguments[arguments.length - 1];"
            "const f = new Function('s', 'return (' + cond + ');'); const t0 = performance.now();"
            "(function tick() { const s = window.studio; let v = null; try { v = s ? f(s) : null; } catch (e) {}"
            "  if (v) return done(v); if (performance.now() - t0 > ms) return done(null);"
            "  setTimeout(tick, poll); })();", condition, timeout * 1000.0, POLL_MS)
        if not value:
            raise RuntimeError(f"timed out waiting for {what}; studio = {self.hook('JSON.stringify(s)')}")
        return value

    def field(self, element_id: str, value) -> None:
        el = self.driver.find_element(By.ID, element_id)
        el.click()
        el.send_keys("\ue009a")
        el.send_keys(str(value))
        el.send_keys("\ue007")

    def mode(self, mode: str) -> None:
        self.driver.find_element(By.CSS_SELECTOR, f'input[name="mode"][value="{mode}"]').click()

    def stroke(self, spot, *, width: int, height: int, radius: float, colour: str, timeout: float) -> dict:
        """One pointer stroke (a short drag at ``spot``); waits for its state; the page's numbers of it."""
        self.field("brush-hex", colour)
        el = self.driver.find_element(By.ID, "overlay")
        w, h = self.driver.execute_script(
            "const r = arguments[0].getBoundingClientRect(); return [r.width, r.height];", el)
        zoom = w / width
        x, y = spot[0] * width, spot[1] * height
        span = 2.0 * radius
        points = [(x, y - span / 2), (x, y), (x, y + span / 2)]
        offsets = [(int(round(px * zoom - w / 2)), int(round(py * zoom - h / 2))) for px, py in points]
        n = self.hook("s.latencies.length")
        v = self.hook("s.version")
        chain = ActionChains(self.driver, duration=10)
        chain.move_to_element_with_offset(el, *offsets[0]).click_and_hold()
        for a, b in zip(offsets[:-1], offsets[1:]):
            chain.move_by_offset(b[0] - a[0], b[1] - a[1])
        chain.release().perform()
        # The stroke's first image (a quick preview with radiance caches), then its full render (the refine the
        # server sends when nothing else waits): the next stroke starts on an idle server, as after a user's pause.
        self.wait(f"s.latencies.length > {n} && s.version > {v} && s.queued === 0 && s.preview !== 'quick'",
                  timeout, "the stroke's state")
        last = self.hook("({lat: s.latencies[s.latencies.length - 1], timings: s.timings, warnings: s.lastWarnings,"
                         " error: s.lastError, version: s.version, history: s.historyLength})")
        sent = float(self.hook("Number(document.getElementById('brush-size').value)"))
        if abs(sent - radius) > 1e-9:
            raise RuntimeError(f"the page's brush is {sent} px, the benchmark asked for {radius} px")
        refine = last["lat"].get("refineMs")
        return {"latency_s": last["lat"]["ms"] / 1000.0, "preview": last["lat"].get("preview"),
                "full_render_latency_s": None if refine is None else refine / 1000.0,
                "server": last["timings"], "warnings": last["warnings"],
                "version": last["version"], "history": last["history"], "spot": list(spot), "colour": colour}

    def close(self) -> None:
        self.driver.quit()
        shutil.rmtree(self.profile, ignore_errors=True)


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", type=Path, default=ROOT / "scenes/cornell.xml")
    ap.add_argument("--res", default="256x256", help="render size WxH")
    ap.add_argument("--caches", type=int, default=12000, help="PRC caches (0: direct light only, no indirect phase)")
    ap.add_argument("--direct", type=int, default=20, help="timed direct-mode strokes")
    ap.add_argument("--indirect", type=int, default=5, help="timed indirect-mode strokes")
    ap.add_argument("--hold", type=int, default=50, help="strokes in a row for the memory check")
    ap.add_argument("--warmup", type=int, default=2, help="untimed strokes first (kernel compiles)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds to wait for the cold start or a stroke")
    ap.add_argument("--out", type=Path, default=ROOT / "docs/benchmarks/studio.json")
    args = ap.parse_args()
    width, height = (int(v) for v in args.res.lower().split("x"))
    radius = max(1.5, width / 40)
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.exists()]
    if missing:
        print(f"bench_studio: needs {', '.join(missing)} (apt-get install chromium chromium-driver)", file=sys.stderr)
        return 2

    outdir = Path(tempfile.mkdtemp(prefix="matedit-bench-studio-")) / "session"
    token = secrets.token_urlsafe(24)
    server = page = None
    rss: list[dict] = []
    notes = ["timings are wall-clock on the machine named in 'machine'; on a shared machine they are contended",
             f"warm-up strokes excluded: {args.warmup}"]
    try:
        server = Server(args, outdir, token)
        page = Page(server.url)
        page.wait("s.ready", args.timeout, "the first image")
        first = page.hook("({ms: s.firstImageMs, origin: performance.timeOrigin, progress: s.progressBeforeImage,"
                          " last: s.lastProgress, timings: s.timings})")
        status = server.status() or {}
        cold = {"to_first_image_s": (first["origin"] + first["ms"]) / 1000.0 - server.launched_epoch,
                "server_last_progress_elapsed_s": (first["last"] or {}).get("elapsed_s"),
                "page_load_to_first_image_s": first["ms"] / 1000.0,
                "server_cold_s": (first["timings"] or {}).get("cold_s", status.get("cold_s", _finished(first["last"]))),
                "progress_messages_before_image": first["progress"], "last_progress": first["last"],
                "api_status": status}
        has_indirect = page.hook("!document.querySelector('input[name=\"mode\"][value=\"indirect\"]').disabled")
        pid = server.proc.pid
        k = 0

        def one(spot, phase: str) -> dict:
            nonlocal k
            r = page.stroke(spot, width=width, height=height, radius=radius, colour=_colour(k), timeout=args.timeout)
            r.update(phase=phase, index=k, rss_kib=_rss_kib(pid))
            rss.append({"stroke": k, "phase": phase, **r["rss_kib"]})
            k += 1
            tail = "" if r["full_render_latency_s"] is None else f", full render {r['full_render_latency_s']:.3f} s"
            print(f"  {phase:9s} stroke {k:3d}: {r['latency_s']:.3f} s in the page{tail}"
                  f" (server total {(r['server'] or {}).get('total_s', float('nan')):.3f} s)"
                  f"  RSS {r['rss_kib']['VmRSS'] / 1024:.0f} MiB", flush=True)
            return r

        page.field("brush-size", radius)
        page.field("brush-hardness", 1)
        page.mode("direct")
        warm = [one(DIRECT_SPOTS[i % len(DIRECT_SPOTS)], "warmup") for i in range(args.warmup)]
        if has_indirect and args.indirect > 0:
            # One indirect stroke in the warm-up too: the indirect solve's first run makes its own one-time
            # allocations (kernels, the hit records' transport), part of a warm session's footprint.
            page.mode("indirect")
            warm.append(one(INDIRECT_SPOTS[-1], "warmup"))
            page.mode("direct")
        direct = [one(DIRECT_SPOTS[i % len(DIRECT_SPOTS)], "direct") for i in range(args.direct)]
        indirect = []
        if has_indirect and args.indirect > 0:
            page.mode("indirect")
            indirect = [one(INDIRECT_SPOTS[i % len(INDIRECT_SPOTS)], "indirect") for i in range(args.indirect)]
            notes.append(f"indirect mode: {args.indirect} strokes against direct's {args.direct} (each indirect "
                         "solve costs several direct ones); their median/p95 are of so few strokes")
            page.mode("direct")
        else:
            notes.append("indirect phase skipped: the session has no indirect light (caches 0)")
        hold = [one(DIRECT_SPOTS[(i * 7) % len(DIRECT_SPOTS)], "hold") for i in range(args.hold)]

        # The warm footprint: after the warm-up (every mode's kernels compiled, its one-time allocations made);
        # the session's first stroke is reported beside it.
        warm_kib = rss[len(warm) - 1]["VmRSS"] if warm else rss[0]["VmRSS"]
        first_kib = rss[0]["VmRSS"]
        hold_max = max((h["rss_kib"]["VmRSS"] for h in hold), default=warm_kib)
        hold_first = hold[0]["rss_kib"]["VmRSS"] if hold else warm_kib
        all_max = max(r["VmRSS"] for r in rss)
        d_stats, i_stats = _stats(_lat(direct)), _stats(_lat(indirect))
        result = {
            "benchmark": "studio",
            "settings": {"scene": str(args.scene.relative_to(ROOT) if args.scene.is_relative_to(ROOT) else args.scene),
                         "res": [width, height], "caches": args.caches, "brush_radius_px": radius,
                         "direct_strokes": args.direct, "indirect_strokes": args.indirect, "hold_strokes": args.hold,
                         "warmup_strokes": args.warmup, "reach": "local",
                         "browser": page.driver.capabilities.get("browserVersion"), "headless": True},
            "machine": provenance(os.environ.get("MATEDIT_VARIANT", reference.DEFAULT_VARIANT)),
            "targets": TARGETS,
            "cold_start": cold,
            "direct": {**d_stats, "server_total": _stats(_srv(direct, "total_s")),
                       "page_overhead": _stats([r["latency_s"] - r["server"]["total_s"] for r in direct
                                                if (r["server"] or {}).get("total_s") is not None]),
                       "server_solve": _stats(_srv(direct, "solve_s")),
                       "meets_median": d_stats.get("median_s", np.inf) <= TARGETS["direct_median_s"],
                       "meets_p95": d_stats.get("p95_s", np.inf) <= TARGETS["direct_p95_s"]},
            "direct_full_render": _stats(_full(direct)),
            "indirect": {**i_stats, "server_total": _stats(_srv(indirect, "total_s")),
                         "full_render": _stats(_full(indirect)),
                         "meets_aim": (i_stats["median_s"] <= TARGETS["indirect_median_s"]) if indirect else None},
            "memory": {"warm_rss_mib": warm_kib / 1024, "hold_max_rss_mib": hold_max / 1024,
                       "first_stroke_rss_mib": first_kib / 1024,
                       "growth_from_first_stroke": hold_max / first_kib - 1.0,
                       "all_max_rss_mib": all_max / 1024, "limit_mib": 1.1 * warm_kib / 1024,
                       "hold_growth": hold_max / warm_kib - 1.0,
                       "hold_first_rss_mib": hold_first / 1024,
                       "growth_within_hold": hold_max / hold_first - 1.0,
                       "meets": hold_max <= 1.1 * warm_kib, "peak_hwm_mib": rss[-1]["VmHWM"] / 1024,
                       "after_each_stroke": rss},
            "strokes": {"warmup": warm, "direct": direct, "indirect": indirect, "hold": hold},
            "notes": notes,
        }
    finally:
        if page is not None:
            page.close()
        if server is not None:
            server.stop()
        shutil.rmtree(outdir.parent, ignore_errors=True)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result)
    c, d, i, m = result["cold_start"], result["direct"], result["indirect"], result["memory"]
    print(f"\nmatedit studio, {width}x{height}, {args.caches} caches, on {result['machine'].get('device', '?')}")
    print(f"  {'cold start to first image':34s} {c['to_first_image_s']:8.2f} s   (server cold_s "
          f"{'-' if c['server_cold_s'] is None else format(c['server_cold_s'], '.2f') + ' s'}; "
          f"{c['progress_messages_before_image']} progress messages shown)")
    print(f"  {'direct, median / p95':34s} {d['median_s']:8.3f} / {d['p95_s']:.3f} s   target 0.5 / 0.8 s"
          f"  {'met' if d['meets_median'] and d['meets_p95'] else 'NOT met'}  ({d['n']} strokes)")
    fr = result["direct_full_render"]
    if fr.get("n"):
        print(f"  {'direct, to the full render':34s} {fr['median_s']:8.3f} / {fr['p95_s']:.3f} s   (median / p95)")
    if i.get("n"):
        print(f"  {'indirect, median / p95':34s} {i['median_s']:8.3f} / {i['p95_s']:.3f} s   aim 1.5 s"
              f"  {'met' if i['meets_aim'] else 'not met'}  ({i['n']} strokes)")
    print(f"  {'memory, warm -> max over the hold':34s} {m['warm_rss_mib']:8.0f} -> {m['hold_max_rss_mib']:.0f} MiB"
          f" ({100 * m['hold_growth']:+.1f} %)   limit +10 %  {'met' if m['meets'] else 'NOT met'}"
          f"  ({args.hold} strokes; within the hold {100 * m['growth_within_hold']:+.1f} %; from the session's first"
          f" stroke {100 * m['growth_from_first_stroke']:+.1f} %)")
    print(f"  wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
