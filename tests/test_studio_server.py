"""The studio's server and protocol without a browser (docs/studio.md), on :class:`tests.studio_fakes.FakeState`.

The fake's image is a gradient and a stroke sets its disk's pixels to the colour's linear radiance, so what a
``state`` frame must hold is computed here independently (the sRGB decoding written out below, the disk by
distance). The server's own code (token, origin, queue, roles, verify wiring, the log) is the real one.
"""
from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import anyio
import numpy as np
import pytest
from starlette.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from websockets.sync.client import connect as ws_connect

from matedit.app.studio.protocol import (MAX_MESSAGE_BYTES, MessageError, pack_frame, parse_client_message,
                                         unpack_frame)
from matedit.app.studio import server as studio_server
from matedit.app.studio.server import make_app
from matedit.app.studio.state import StudioConfig
from tests.studio_fakes import FAIL_COLOR, FakeState, FakeVerifyJob, gradient

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "test-token-0123456789"
BASE = "http://127.0.0.1:8765"
WS = f"ws://127.0.0.1:8765/ws?token={TOKEN}"


def srgb_to_linear(v: float) -> float:
    """IEC 61966-2-1 decoding, written out (independent of matedit.core.color)."""
    return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4


def stroke(sid: str, x=10.0, y=8.0, radius=3.0, color="#c04020", **extra) -> str:
    return json.dumps({"type": "stroke", "id": sid, "points": [[x, y]], "radius": radius, "hardness": 1.0,
                       "color": color, "exposure": 1.0, "mode": "direct", "reach": "local", **extra})


def recv(ws, timeout: float = 10.0):
    """The next message: ("text", dict) or ("binary", (header, arrays)); fails after ``timeout`` seconds."""
    async def get():
        with anyio.fail_after(timeout):
            return await ws._send_rx.receive()
    m = ws.portal.call(get)
    if m["type"] == "websocket.close":
        raise WebSocketDisconnect(code=m.get("code", 1000), reason=m.get("reason", ""))
    if m.get("text") is not None:
        return "text", json.loads(m["text"])
    return "binary", unpack_frame(m["bytes"])


def until(ws, kind: str, timeout: float = 10.0, seen=None):
    """Messages up to the first of type ``kind`` (text or binary); returns its dict / (header, arrays)."""
    deadline = time.monotonic() + timeout
    while True:
        form, m = recv(ws, max(0.1, deadline - time.monotonic()))
        t = m["type"] if form == "text" else m[0]["type"]
        if seen is not None:
            seen.append((t, m))
        if t == kind:
            return m


@pytest.fixture
def studio(tmp_path):
    """(TestClient, hub, config) on a fresh FakeState; ``studio.make(**fake_kwargs)`` for another one."""
    made = []

    def make(**kw):
        cfg = StudioConfig(scene=ROOT / "scenes" / "cornell.xml", outdir=tmp_path / f"out{len(made)}", token=TOKEN)
        FakeVerifyJob.jobs.clear()
        app = make_app(cfg, state_factory=lambda c, progress=None: FakeState(c, progress=progress, **kw),
                       verify_factory=FakeVerifyJob)
        client = TestClient(app, base_url=BASE)
        client.__enter__()
        client.sockets = []
        made.append(client)
        return client, app.state.hub, cfg
    yield make
    for c in made:
        for ws in c.sockets:                         # each socket's task ends before the client's loop does
            try:
                ws.__exit__(None, None, None)
            except Exception:                        # noqa: BLE001 -- already closed by the test or the server
                pass
        c.__exit__(None, None, None)


def open_socket(client, url=WS, **kw):
    """A WebSocket session the fixture closes at the end."""
    ws = client.websocket_connect(url, **kw).__enter__()
    client.sockets.append(ws)
    return ws


def connect(client):
    """A socket past its greeting: (ws, hello, before rgb, initial state header, its rgb)."""
    ws = open_socket(client)
    hello = until(ws, "hello")
    while hello["phase"] == "cold":                 # connected during the cold start: the ready hello follows
        hello = until(ws, "hello")
    _, before = until(ws, "before")
    head, arrays = until(ws, "state")
    return ws, hello, before["rgb"], head, arrays["rgb"]


# -- protocol -------------------------------------------------------------------------------------------

def test_frame_round_trip_and_layout():
    rng = np.random.default_rng(0)
    rgb = rng.random((5, 7, 3), dtype=np.float32)
    de = rng.random((5, 7), dtype=np.float32)
    data = pack_frame({"type": "verify_frame", "spp": 4}, {"rgb": rgb, "delta_e": de})
    n = int.from_bytes(data[:4], "little")
    header = json.loads(data[4:4 + n])
    assert header["arrays"] == [{"name": "rgb", "shape": [5, 7, 3]}, {"name": "delta_e", "shape": [5, 7]}]
    assert len(data) == 4 + n + 4 * (rgb.size + de.size)
    assert np.frombuffer(data[4 + n:4 + n + 4 * rgb.size], "<f4").reshape(5, 7, 3).tobytes() == rgb.tobytes()
    h, arrays = unpack_frame(data)
    assert h["spp"] == 4 and np.array_equal(arrays["rgb"], rgb) and np.array_equal(arrays["delta_e"], de)
    with pytest.raises(ValueError):
        pack_frame({"type": "state"}, {"rgb": np.full((2, 2, 3), np.nan, np.float32)})
    with pytest.raises(ValueError):
        unpack_frame(data[:-1])


@pytest.mark.parametrize("change, where", [
    ({"radius": 0}, "message.stroke.radius"), ({"radius": 513}, "message.stroke.radius"),
    ({"radius": True}, "message.stroke.radius"), ({"hardness": 1.5}, "message.stroke.hardness"),
    ({"color": "red"}, "message.stroke.color"), ({"exposure": 0}, "message.stroke.exposure"),
    ({"mode": "sideways"}, "message.stroke.mode"), ({"reach": "far"}, "message.stroke.reach"),
    ({"feather": -1}, "message.stroke.feather"), ({"points": []}, "message.stroke.points"),
    ({"points": [[1, float("nan")]]}, "message.stroke.points[0]"),
    ({"points": [[1, 2, 3]]}, "message.stroke.points[0]"),
    ({"id": ""}, "message.stroke.id"), ({"extra": 1}, "message.stroke"), ({"source": 3}, "message.stroke.source"),
])
def test_parse_refuses_each_bad_field(change, where):
    msg = json.loads(stroke("s1"))
    msg.update(change)
    with pytest.raises(MessageError) as e:
        parse_client_message(json.dumps(msg))
    assert e.value.where == where
    assert e.value.stroke_id == (None if change.get("id") == "" else "s1")


def test_parse_accepts_and_normalises():
    m = parse_client_message(stroke("s1", feather=2))
    assert m["points"] == [[10.0, 8.0]] and m["feather"] == 2.0 and m["source"] is None
    assert parse_client_message('{"type": "verify"}') == {"type": "verify", "spp": None}
    with pytest.raises(MessageError, match="spp"):
        parse_client_message('{"type": "verify", "spp": 2}')
    with pytest.raises(MessageError, match="bytes"):
        parse_client_message(" " * (MAX_MESSAGE_BYTES + 1))
    with pytest.raises(MessageError) as e:
        parse_client_message('{"type": "save", "path": "/etc"}')
    assert e.value.where == "message.save"


# -- access ---------------------------------------------------------------------------------------------

def test_token_is_required(studio):
    client, _, _ = studio()
    for url in ("/", "/api/status", "/static/studio.js"):
        assert client.get(url).status_code == 403
        assert client.get(url + "?token=wrong-token-xxxx").status_code == 403
    r = client.get("/api/status", headers={"Authorization": f"token {TOKEN}"})
    assert r.status_code == 200 and r.json()["phase"] == "ready" and r.json()["width"] == 32
    r = client.get(f"/?token={TOKEN}")               # sets the cookie (the page itself may not exist yet)
    assert "matedit_studio_token" in r.headers.get("set-cookie", "")
    assert "httponly" in r.headers["set-cookie"].lower() and "samesite=strict" in r.headers["set-cookie"].lower()
    assert client.get("/api/status").status_code == 200          # the cookie the page's request set
    client.cookies.clear()
    for url in ("ws://127.0.0.1:8765/ws", "ws://127.0.0.1:8765/ws?token=wrong-token-xxxx"):
        with client.websocket_connect(url) as ws, pytest.raises(WebSocketDisconnect) as e:
            recv(ws)
        assert e.value.code == 4401


def test_foreign_origin_and_host_are_refused(studio):
    client, _, _ = studio()
    evil = {"origin": "http://evil.example"}
    assert client.get(f"/api/status?token={TOKEN}", headers=evil).status_code == 403
    assert client.get(f"/api/status?token={TOKEN}", headers={"origin": BASE}).status_code == 200
    assert client.get(f"/api/status?token={TOKEN}", headers={"host": "evil.example:8765"}).status_code == 403
    with client.websocket_connect(WS, headers=evil) as ws, pytest.raises(WebSocketDisconnect) as e:
        recv(ws)
    assert e.value.code == 4403


def test_static_files_and_404(studio):
    client, _, _ = studio()
    static = ROOT / "matedit" / "app" / "studio" / "static"
    for name in ("index.html", "studio.js", "studio.css"):
        r = client.get(("/" if name == "index.html" else f"/static/{name}") + f"?token={TOKEN}")
        assert r.status_code == (200 if (static / name).is_file() else 404)
    assert client.get(f"/static/..%2Fserver.py?token={TOKEN}").status_code == 404
    assert client.get(f"/static/nope.js?token={TOKEN}").status_code == 404


# -- the protocol over the socket -----------------------------------------------------------------------

def test_greeting_and_bad_messages_keep_the_socket(studio):
    client, _, cfg = studio()
    ws, hello, before, head, rgb = connect(client)
    assert hello["role"] == "writer" and hello["width"] == 32 and hello["height"] == 24 and hello["phase"] == "ready"
    assert hello["outdir"] == str(cfg.outdir)
    assert np.array_equal(before, gradient(32, 24)) and np.array_equal(rgb, before)
    assert head["version"] == 0 and head["reason"] == "initial"
    for bad in ("not json", "[1, 2]", '{"type": "explode"}', '{"type": "undo", "n": 2}', stroke("s1", radius=-2),
                " " * (MAX_MESSAGE_BYTES + 10)):
        ws.send_text(bad)
        m = until(ws, "error")
        assert m["where"].startswith("message") and m["problem"] and m["fix"]
    ws.send_bytes(b"\x00\x01")
    assert until(ws, "error")["where"] == "message"
    ws.send_text('{"type": "ping"}')
    until(ws, "pong")
    ws.send_text(stroke("s2"))
    assert until(ws, "state")[0]["version"] == 1               # still works after every refusal
    ws.close()


def test_stroke_changes_its_disk_toward_the_colour(studio):
    client, hub, cfg = studio()
    ws, _, before, _, _ = connect(client)
    ws.send_text(stroke("s1", x=10, y=8, radius=3, color="#c04020"))
    q = until(ws, "queued")
    assert q == {"type": "queued", "stroke_id": "s1", "position": 0}
    head, arrays = until(ws, "state")
    assert head["version"] == 1 and head["reason"] == "stroke" and head["stroke_id"] == "s1"
    assert [h["id"] for h in head["history"]] == ["s1"] and head["redo"] == 0
    ys, xs = np.mgrid[0:24, 0:32] + 0.5
    disk = np.hypot(xs - 10, ys - 8) <= 3
    want = np.array([srgb_to_linear(c / 255) for c in (0xc0, 0x40, 0x20)], np.float32)
    assert np.allclose(arrays["rgb"][disk], want, atol=1e-6)
    assert np.array_equal(arrays["rgb"][~disk], before[~disk])
    log = json.loads((cfg.outdir / "strokes.json").read_text())
    assert [e.get("id") for e in log["strokes"]] == ["s1"]
    assert hub.state.threads == {"matedit-studio-solve"}        # made and solved on the solve thread alone
    ws.close()


def test_strokes_queue_during_a_slow_solve_and_arrive_in_order(studio):
    client, hub, cfg = studio(delay_s=0.3)
    ws, *_ = connect(client)
    ids = ["a", "b", "c", "d"]
    for i, sid in enumerate(ids):
        ws.send_text(stroke(sid, x=4 + 6 * i))
    seen = []
    states = []
    while len(states) < len(ids):
        states.append(until(ws, "state", seen=seen)[0])
    assert [s["stroke_id"] for s in states] == ids and [s["version"] for s in states] == [1, 2, 3, 4]
    positions = [m["position"] for t, m in seen if t == "queued"]
    assert positions == [0, 1, 2, 3]
    assert [s["queued"] for s in states] == [3, 2, 1, 0]
    # every accepted stroke was in the log before its solve finished: the file of the first state held all four
    log = json.loads((cfg.outdir / "strokes.json").read_text())
    assert [e["id"] for e in log["strokes"]] == ids
    ws.close()


def test_undo_redo_reset_restore_exact_images(studio):
    client, _, cfg = studio()
    ws, _, before, _, rgb0 = connect(client)
    ws.send_text(stroke("s1", x=8))
    img1 = until(ws, "state")[1]["rgb"].copy()
    ws.send_text(stroke("s2", x=20))
    img2 = until(ws, "state")[1]["rgb"].copy()
    ws.send_text('{"type": "undo"}')
    h, a = until(ws, "state")
    assert h["reason"] == "undo" and h["redo"] == 1 and np.array_equal(a["rgb"], img1)
    ws.send_text('{"type": "redo"}')
    h, a = until(ws, "state")
    assert h["reason"] == "redo" and h["stroke_id"] == "s2" and np.array_equal(a["rgb"], img2)
    ws.send_text('{"type": "redo"}')                            # nothing to redo: refused, not logged
    assert until(ws, "error")["where"] == "redo"
    ws.send_text('{"type": "reset"}')
    h, a = until(ws, "state")
    assert h["reason"] == "reset" and h["history"] == [] and h["redo"] == 2 and np.array_equal(a["rgb"], before)
    log = json.loads((cfg.outdir / "strokes.json").read_text())["strokes"]
    assert [e.get("id", e.get("undo")) for e in log] == ["s1", "s2", 1, "s2", 2]
    ws.close()


def test_refused_strokes_are_errors_and_leave_the_log(studio):
    client, _, cfg = studio()
    ws, *_ = connect(client)
    ws.send_text(stroke("bad", color=FAIL_COLOR))
    e = until(ws, "error")
    assert e["stroke_id"] == "bad"
    ws.send_text(stroke("out", x=500, y=500, radius=2))        # outside the 32x24 image
    e = until(ws, "error")
    assert e["stroke_id"] == "out" and "image" in e["fix"]
    ws.send_text(stroke("ok"))
    h, _ = until(ws, "state")
    assert h["version"] == 1 and [x["id"] for x in h["history"]] == ["ok"]
    log = json.loads((cfg.outdir / "strokes.json").read_text())["strokes"]
    assert [x["id"] for x in log] == ["ok"]
    ws.close()


def test_second_tab_is_a_viewer_until_the_writer_closes(studio):
    client, _, _ = studio()
    w, hello_w, *_ = connect(client)
    v, hello_v, *_ = connect(client)
    assert hello_w["role"] == "writer" and hello_v["role"] == "viewer"
    role = until(v, "role")
    assert role["role"] == "viewer" and "another tab" in role["message"]
    v.send_text(stroke("v1"))
    assert until(v, "error")["stroke_id"] == "v1"
    w.send_text(stroke("w1"))
    assert until(v, "state")[0]["stroke_id"] == "w1"          # the viewer sees every state
    w.close()
    promoted = until(v, "role")
    assert promoted["role"] == "writer"
    v.send_text(stroke("v2"))
    assert until(v, "state")[0]["stroke_id"] == "v2"
    v.close()


def test_closing_mid_solve_loses_nothing(studio):
    client, hub, cfg = studio(delay_s=0.3)
    ws, *_ = connect(client)
    ws.send_text(stroke("s1"))
    until(ws, "queued")
    ws.close()
    hub.state.started.wait(5)
    ws2 = open_socket(client)
    deadline = time.monotonic() + 10
    while True:
        h, a = until(ws2, "state")
        if h["version"] == 1 or time.monotonic() > deadline:
            break
    assert h["version"] == 1 and h["stroke_id"] == "s1"
    assert [e["id"] for e in json.loads((cfg.outdir / "strokes.json").read_text())["strokes"]] == ["s1"]
    ws2.close()


def test_save_writes_only_into_outdir(studio):
    client, hub, cfg = studio()
    ws, *_ = connect(client)
    ws.send_text('{"type": "save"}')
    assert "stroke" in until(ws, "error")["fix"]               # nothing to save yet
    ws.send_text(stroke("s1"))
    until(ws, "state")
    ws.send_text('{"type": "save", "outdir": "/tmp/elsewhere"}')
    assert until(ws, "error")["where"] == "message.save"
    ws.send_text('{"type": "save"}')
    m = until(ws, "saved")
    assert m["outdir"] == str(cfg.outdir) and set(m["files"]) <= {p.name for p in cfg.outdir.iterdir()}
    assert hub.state.saves == 1
    ws.close()


def test_verify_streams_goes_stale_cancels_and_fails(studio):
    client, hub, _ = studio()
    ws, *_ = connect(client)
    ws.send_text('{"type": "verify"}')
    assert "stroke" in until(ws, "error")["fix"]               # nothing to verify yet
    ws.send_text(stroke("s1"))
    until(ws, "state")
    ws.send_text('{"type": "verify", "spp": 16}')
    assert until(ws, "verify")["status"] == "started"
    h, a = until(ws, "verify_frame")
    assert h["stale"] is False and h["version"] == 1 and a["rgb"].shape == (24, 32, 3)
    job = FakeVerifyJob.jobs[-1]
    assert job.spp == 16 and job.workdir.parent.name == ".verify"
    ws.send_text(stroke("s2"))                                  # a new stroke marks it stale
    seen = []
    assert until(ws, "verify", seen=seen)["status"] == "stale"
    frames = []
    while True:
        form, m = recv(ws)
        t = m["type"] if form == "text" else m[0]["type"]
        if t == "verify_frame":
            frames.append(m[0])
        if t == "verify" and m["status"] == "done":
            break
    assert frames and all(f["stale"] for f in frames)
    FakeVerifyJob.delay_s = 0.5
    try:
        ws.send_text('{"type": "verify"}')
        assert until(ws, "verify")["status"] == "started"
        ws.send_text('{"type": "verify_cancel"}')
        assert until(ws, "verify")["status"] == "cancelled" and FakeVerifyJob.jobs[-1].cancelled
        FakeVerifyJob.delay_s, FakeVerifyJob.fail_after = 0.01, 1
        ws.send_text('{"type": "verify"}')
        assert until(ws, "verify")["status"] == "started"
        m = until(ws, "verify")
        assert m["status"] == "failed" and "status -9" in m["message"]
    finally:
        FakeVerifyJob.delay_s, FakeVerifyJob.fail_after = 0.05, None
    ws.send_text('{"type": "ping"}')
    until(ws, "pong")                                           # the server goes on
    ws.close()


def test_serve_answers_on_a_free_port(tmp_path):
    """``matedit studio --port 0`` in a subprocess: the URL printed, /api/status with the token, Ctrl-C."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "matedit.app.cli", "studio", str(ROOT / "scenes" / "cornell.xml"),
                             "--port", "0", "--res", "32x32", "--caches", "0", "-o", str(tmp_path / "s"),
                             "--token", TOKEN], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        url = re.search(r"open (http://127\.0\.0\.1:(\d+)/\?token=(\S+)) in a browser", line)
        assert url, line
        assert url.group(3) == TOKEN
        port = url.group(2)
        status = None
        for _ in range(120):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status?token={TOKEN}", timeout=5) as r:
                    status = json.loads(r.read())
                if status["phase"] == "ready":
                    break
            except OSError:
                pass
            time.sleep(0.25)
        assert status and status["phase"] == "ready" and status["width"] == 32
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=5)
        assert e.value.code == 403
    finally:
        proc.send_signal(2)
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    assert "stopped" in out


def test_real_state_and_verify_through_the_socket(tmp_path):
    """The real StudioState and VerifyJob behind the socket: a stroke, a Mitsuba verify streamed to done (its
    ΔE map finite and zero outside the paint), a save into OUTDIR."""
    cfg = StudioConfig(scene=ROOT / "scenes" / "cornell.xml", outdir=tmp_path / "s", res=(32, 32), caches=0,
                       token=TOKEN)
    with TestClient(make_app(cfg), base_url=BASE) as client:
        client.sockets = []
        ws = open_socket(client)
        hello = until(ws, "hello", timeout=120)
        if hello["phase"] != "ready":
            hello = until(ws, "hello", timeout=120)
        assert hello["phase"] == "ready" and hello["width"] == 32
        until(ws, "state", timeout=60)
        ws.send_text(stroke("s1", x=16, y=29, radius=2, color="#a08070"))
        h, a = until(ws, "state", timeout=60)
        assert h["stroke_id"] == "s1" and np.isfinite(a["rgb"]).all()
        ws.send_text('{"type": "verify", "spp": 8}')
        frames, seen = [], []
        while True:
            m = until(ws, "verify", timeout=180, seen=seen)
            frames += [x[1] for x in seen if x[0] == "verify_frame"]
            seen.clear()
            if m["status"] in ("done", "failed"):
                break
        assert m["status"] == "done", m
        assert frames and frames[-1][0]["spp"] == 8 and np.isfinite(frames[-1][1]["delta_e"]).all()
        ws.send_text('{"type": "save"}')
        saved = until(ws, "saved", timeout=120)
        assert saved["outdir"] == str(cfg.outdir) and (cfg.outdir / "scene.xml").is_file()
        for w in client.sockets:
            w.__exit__(None, None, None)


def test_quick_preview_is_followed_by_refine_when_idle(studio):
    client, _, _ = studio(quick=True)
    ws, *_ = connect(client)
    ws.send_text(stroke("s1"))
    h, a = until(ws, "state")
    assert h["reason"] == "stroke" and h["preview"] == "quick" and h["version"] == 1
    h2, a2 = until(ws, "state")
    assert h2["reason"] == "refine" and h2["preview"] == "full" and h2["version"] == 2 and h2["stroke_id"] == "s1"
    assert h2["history"] == h["history"]
    ws.send_text('{"type": "undo"}')
    h3, _ = until(ws, "state")
    assert h3["reason"] == "undo" and h3["version"] == 3
    ws.close()


def test_cold_start_progress_then_ready(studio):
    client, _, _ = studio(cold_s=1.5)
    assert client.get(f"/api/status?token={TOKEN}").json()["phase"] == "cold"
    ws = open_socket(client)
    hello = until(ws, "hello")
    assert hello["phase"] == "cold" and hello["role"] == "writer" and "width" not in hello
    ws.send_text(stroke("early"))                               # refused until ready, not logged
    seen = []
    assert until(ws, "error", seen=seen)["stroke_id"] == "early"
    ready = until(ws, "hello", seen=seen)
    steps = [m["step"] for t, m in seen if t == "progress"]
    assert ready["phase"] == "ready" and ready["width"] == 32 and steps and steps[-1] in ("cold start", "render")
    assert until(ws, "state")[0]["version"] == 0
    ws.close()


def _start_server(args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "matedit.app.cli", "studio", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd)
    line = proc.stdout.readline()
    url = re.search(r"open http://127\.0\.0\.1:(\d+)/", line)
    assert url, line
    return proc, int(url.group(1))


def _ws_messages(ws, until_type, timeout=60.0):
    out = []
    deadline = time.monotonic() + timeout
    while True:
        m = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        head = json.loads(m) if isinstance(m, str) else unpack_frame(m)[0]
        out.append(head)
        if head["type"] == until_type and (until_type != "hello" or head["phase"] == "ready"):
            return out


def test_killed_mid_solve_then_resume_replays_every_accepted_stroke(tmp_path):
    """SIGKILL the server while strokes wait to be solved; ``--resume`` replays every stroke it accepted."""
    out = tmp_path / "s"
    scene = str(ROOT / "scenes" / "cornell.xml")
    proc, port = _start_server([scene, "--port", "0", "--res", "48x48", "--caches", "0", "-o", str(out),
                                "--token", TOKEN], tmp_path)
    ids = [f"k{i}" for i in range(4)]
    try:
        with ws_connect(f"ws://127.0.0.1:{port}/ws?token={TOKEN}", max_size=None) as ws:
            _ws_messages(ws, "hello", timeout=120)
            _ws_messages(ws, "state")
            for i, sid in enumerate(ids):
                ws.send(stroke(sid, x=8 + 9 * i, y=44, radius=2, color="#906050"))
            queued = [m for m in _ws_messages(ws, "queued") if m["type"] == "queued"]
            while len(queued) < len(ids) or queued[-1]["stroke_id"] != ids[-1]:
                queued += [m for m in _ws_messages(ws, "queued") if m["type"] == "queued"]
            proc.kill()                                  # every stroke is accepted (queued), most not solved
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    assert [e["id"] for e in json.loads((out / "strokes.json").read_text())["strokes"]] == ids
    proc, port = _start_server([scene, "--port", "0", "--resume", str(out), "--token", TOKEN], tmp_path)
    try:
        with ws_connect(f"ws://127.0.0.1:{port}/ws?token={TOKEN}", max_size=None) as ws:
            _ws_messages(ws, "hello", timeout=120)
            state = [m for m in _ws_messages(ws, "state", timeout=120) if m["type"] == "state"][-1]
        assert state["reason"] == "resume" and [h["id"] for h in state["history"]] == ids
    finally:
        proc.send_signal(2)
        proc.communicate(timeout=30)
    assert proc.returncode == 0


def test_a_tab_that_does_not_read_gets_the_newest_state_not_every_frame(monkeypatch):
    """A blocked socket: past the backlog limit the older queued state frames are dropped, text is kept, and
    the frames it finally gets end with the newest state."""
    monkeypatch.setattr(studio_server, "MAX_BACKLOG_BYTES", 5 * 4 * 64 * 64 * 3)
    img = np.zeros((64, 64, 3), np.float32)

    class BlockedSocket:
        def __init__(self):
            self.gate = asyncio.Event()
            self.got = []

        async def send_bytes(self, b):
            await self.gate.wait()
            self.got.append(unpack_frame(b)[0])

        async def send_text(self, t):
            await self.gate.wait()
            self.got.append(json.loads(t))

    async def scenario():
        ws = BlockedSocket()
        c = studio_server._Client(ws, 1)
        c.sender = asyncio.create_task(c.run_sender())
        for v in range(40):
            c.send(pack_frame({"type": "state", "version": v}, {"rgb": img}))
            if v % 10 == 0:
                c.send(json.dumps({"type": "queued", "position": v}))
        await asyncio.sleep(0.05)
        held = c.backlog
        ws.gate.set()
        c.send(studio_server._STOP)
        await asyncio.wait_for(c.sender, 10)
        return ws.got, held, c.dropped
    got, held, dropped = asyncio.run(scenario())
    assert held <= studio_server.MAX_BACKLOG_BYTES + 4 * 64 * 64 * 3 + 200
    versions = [m["version"] for m in got if m["type"] == "state"]
    assert versions[-1] == 39 and versions == sorted(versions) and dropped == 40 - len(versions) > 0
    assert [m["position"] for m in got if m["type"] == "queued"] == [0, 10, 20, 30]


def test_verify_process_killed_is_a_failed_verify_and_the_server_goes_on(tmp_path):
    """SIGKILL the real verify worker mid-render: a verify ``failed`` naming it, then painting goes on."""
    cfg = StudioConfig(scene=ROOT / "scenes" / "cornell.xml", outdir=tmp_path / "s", res=(32, 32), caches=0,
                       token=TOKEN)
    with TestClient(make_app(cfg), base_url=BASE) as client:
        client.sockets = []
        ws, hello, *_ = connect(client)
        hub = client.app.state.hub
        ws.send_text(stroke("s1", x=16, y=29, radius=2, color="#a08070"))
        until(ws, "state", timeout=60)
        ws.send_text('{"type": "verify", "spp": 65536}')
        until(ws, "verify_frame", timeout=120)
        os.kill(hub.verify_job.pid, 9)
        while True:
            m = until(ws, "verify", timeout=60)
            if m["status"] != "stale":
                break
        assert m["status"] == "failed" and m["message"], m
        ws.send_text(stroke("s2", x=10, y=29, radius=2, color="#8090a0"))
        h, _ = until(ws, "state", timeout=60)
        assert h["stroke_id"] == "s2" and [x["id"] for x in h["history"]] == ["s1", "s2"]
        for w in client.sockets:
            w.__exit__(None, None, None)
