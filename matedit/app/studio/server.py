"""The studio's web server: a Starlette app with a WebSocket, one solve thread, the verify jobs, ``serve()``.

Starlette + uvicorn: a small ASGI stack with WebSockets and static files and nothing else, so the page is
served by the package itself (no build step, no CDN) and the protocol is ours (docs/studio.md).

**Threads.** The asyncio loop only talks: it checks tokens, parses messages, logs accepted actions (a small
atomic file write) and sends frames. Everything that touches the renderer runs on ONE solve thread that the
server owns: it creates the :class:`~matedit.app.studio.state.StudioState` (so Dr.Jit's state lives on that
thread), then takes jobs from an ordered queue (strokes, undos, redos, resets, the verify inputs, saves) and
hands each result back to the loop (``loop.call_soon_threadsafe``), which broadcasts it. Each socket has its
own send queue and sender task, so a slow tab never holds up the others, and frames reach every tab in order.

**Faults.** An action is in the log before it is solved, so a tab that closes mid-solve loses nothing: the
result is kept (:attr:`Hub.last`) and sent to whoever connects next. A bad message is answered with an
``error`` and the connection stays. A failing solve is an ``error`` (with the stroke's id) and the server goes
on. A verify job that dies is a verify ``failed``.

**Security** (docs/studio.md): the token (query parameter, ``Authorization: token T`` or the cookie the page's
first request sets) on every request and socket, compared in constant time; ``Host`` must name this machine
as the server was told to be reached (DNS rebinding); an ``Origin`` other than the server's own is refused.
"""
from __future__ import annotations

import asyncio
import collections
import errno
import ipaddress
import json
import mimetypes
import os
import queue
import secrets
import shutil
import socket
import sys
import threading
import time
import traceback
from contextlib import asynccontextmanager
from pathlib import Path

import uvicorn
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from matedit.core.errors import UserError

from .protocol import (SOLVE_TYPES, WRITER_TYPES, MessageError, error_message, pack_frame, parse_client_message,
                       text_message)
from .state import StudioConfig, StudioState
from .verify import VerifyJob

__all__ = ["make_app", "serve", "Hub", "TOKEN_COOKIE", "TOKEN_ENV", "WS_MAX_BYTES", "STATIC_DIR"]

#: The cookie that carries the token for the page's own requests.
TOKEN_COOKIE = "matedit_studio_token"
#: The environment variable a token may come from (else ``--token``, else a random one).
TOKEN_ENV = "MATEDIT_STUDIO_TOKEN"
#: uvicorn's WebSocket frame limit: frames up to this size are read and answered with an ``error`` when over
#: :data:`~matedit.app.studio.protocol.MAX_MESSAGE_BYTES`; larger ones close the connection (code 1009).
WS_MAX_BYTES = 4 << 20
#: The page's files (engineer P's).
STATIC_DIR = Path(__file__).parent / "static"
#: uvicorn's WebSocket options: the frame size limit, and no per-message deflate. The frames are float32
#: images, which zlib barely shrinks, and compressing one on the server and inflating it in the page cost more
#: than the stroke's quick preview itself on a small machine (``scripts/bench_studio.py``); on loopback the
#: bytes are free.
WS_OPTIONS = {"ws_max_size": WS_MAX_BYTES, "ws_per_message_deflate": False}
#: Close codes: no or a wrong token; a foreign origin.
CLOSE_TOKEN, CLOSE_ORIGIN = 4401, 4403
#: Bytes queued for one socket past which superseded images are dropped (:class:`_Client`).
MAX_BACKLOG_BYTES = 64 << 20
#: The binary frames a later one of the same type supersedes.
_SUPERSEDED = ("state", "verify_frame")
#: After a quick preview, the solve thread waits at most this long for its frame to leave the sockets, then
#: this long for the page to draw it, before the full render takes the cores (:meth:`Hub._let_the_page_draw`).
DRAW_WAIT_S, DRAW_GRACE_S = 0.5, 0.05
#: Host names that always reach a studio on this machine.
_LOOPBACK_NAMES = {"localhost", "127.0.0.1", "::1"}
_STOP = object()

_FORBIDDEN_PAGE = """<!doctype html><meta charset="utf-8"><title>matedit studio</title>
<h1>matedit studio: access refused</h1><p>{why}</p>
<p>Open the URL that <code>matedit studio</code> printed when it started (it ends in <code>?token=...</code>).</p>
"""


class _Client:
    """One socket: its role and its send queue, drained in order by its own sender task.

    A tab that does not read (a suspended background tab) must not make the server hold every frame for it:
    past :data:`MAX_BACKLOG_BYTES` queued, the oldest queued images that a later one of the same type
    supersedes (``state``: the whole visible state; ``verify_frame``: the render so far) are dropped, so the
    tab gets the newest state when it reads again; text messages are never dropped."""

    def __init__(self, ws: WebSocket, number: int):
        self.ws = ws
        self.number = number
        self.role = "viewer"
        self.outbox: collections.deque = collections.deque()    # (type or None, message)
        self.backlog = 0                                        # bytes of the queued messages
        self.dropped = 0                                        # images dropped for a slow reader
        self.wake = asyncio.Event()
        self.sender: asyncio.Task | None = None
        self.open = True

    def send(self, message) -> None:
        """Queue a text (str) or binary (bytes) frame (or :data:`_STOP`)."""
        if not self.open and message is not _STOP:
            return
        kind = _frame_type(message) if isinstance(message, bytes) else None
        self.outbox.append((kind, message))
        self.backlog += len(message) if isinstance(message, (str, bytes)) else 0
        if self.backlog > MAX_BACKLOG_BYTES:
            self._shed()
        self.wake.set()

    def _shed(self) -> None:
        """Drop superseded images, oldest first, until the backlog fits (module docstring)."""
        newest = {}
        for i, (kind, _) in enumerate(self.outbox):
            if kind in _SUPERSEDED:
                newest[kind] = i
        keep = collections.deque()
        for i, (kind, m) in enumerate(self.outbox):
            if self.backlog > MAX_BACKLOG_BYTES and kind in _SUPERSEDED and i != newest[kind]:
                self.backlog -= len(m)
                self.dropped += 1
                continue
            keep.append((kind, m))
        self.outbox = keep

    async def run_sender(self) -> None:
        try:
            while True:
                while not self.outbox:
                    self.wake.clear()
                    await self.wake.wait()
                _, m = self.outbox.popleft()
                if m is _STOP:
                    return
                self.backlog -= len(m)
                if isinstance(m, bytes):
                    await self.ws.send_bytes(m)
                else:
                    await self.ws.send_text(m)
        except (WebSocketDisconnect, RuntimeError, OSError):
            self.open = False
        except Exception:                                # noqa: BLE001 -- a dead socket, whatever its error
            self.open = False


def _frame_type(data: bytes) -> str | None:
    """The ``type`` of a binary frame's header (:func:`~matedit.app.studio.protocol.pack_frame`)."""
    n = int.from_bytes(data[:4], "little")
    try:
        return json.loads(data[4:4 + n]).get("type")
    except (ValueError, AttributeError):
        return None


class Hub:
    """The session a server holds (module docstring): the state (on the solve thread), the sockets, the
    writer, the verify job.

    Parameters
    ----------
    config : StudioConfig
    state_factory : callable
        ``state_factory(config, progress=...)``: a :class:`StudioState` or a stand-in with its interface.
    verify_factory : callable
        ``verify_factory(inputs, spp=, seed=, workdir=, variant=)``: a
        :class:`matedit.app.studio.verify.VerifyJob` or a stand-in.
    """

    def __init__(self, config: StudioConfig, state_factory, verify_factory):
        self.config = config
        self.state_factory = state_factory
        self.verify_factory = verify_factory
        self.state = None
        self.phase = "cold"
        self.failure: UserError | None = None
        self.progress: str | None = None                 # the last progress message
        self.last = None                                 # the last state frame (bytes)
        self.before = None                               # the before frame (bytes)
        self.clients: list[_Client] = []
        self.numbers = 0
        self.waiting = 0                                 # actions enqueued, not finished
        self.jobs: queue.Queue = queue.Queue()
        self._sent = threading.Event()                   # the loop has queued a posted result's frames
        self.thread: threading.Thread | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.verify_job = None
        self.verify_task: asyncio.Task | None = None
        self.verify_version: int | None = None
        self.verify_stale = False
        self.verify_stale_sent = False
        self.verify_serial = 0                          # bumped by every verify request and cancel
        self.verify_pending = False                     # a verify's inputs are being written
        self.received = 0                               # actions accepted so far
        self.strokes = 0

    # -- the solve thread ----------------------------------------------------------------------------

    def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.thread = threading.Thread(target=self._solve_thread, name="matedit-studio-solve", daemon=True)
        self.thread.start()

    async def stop(self) -> None:
        if self.verify_task is not None:
            self._cancel_verify("the server stopped")
        self.jobs.put(_STOP)
        if self.thread is not None:
            await asyncio.to_thread(self.thread.join, 10.0)      # a daemon: a long solve does not hold the exit
        for c in list(self.clients):
            c.send(_STOP)
        shutil.rmtree(Path(self.config.outdir) / ".verify", ignore_errors=True)   # the verify jobs' scenes

    def replay_hint(self) -> str | None:
        """The ``matedit edit`` command that replays the session's log (None before the state is ready)."""
        st = self.state
        if st is None or not hasattr(st, "edit_settings"):
            return None
        es = st.edit_settings
        return (f"matedit edit {self.config.scene} --paint {Path(self.config.outdir) / 'strokes.json'} "
                f"--res {st.width}x{st.height} --caches {es.caches} --seed {es.seed}")

    def _post(self, fn, *args) -> None:
        """Run ``fn(*args)`` on the loop (from the solve thread)."""
        try:
            self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:                             # the loop is closed: the server is stopping
            pass

    def _solve_thread(self) -> None:
        def progress(phase, step, done, total, elapsed_s):
            self._post(self._on_progress, text_message("progress", phase=phase, step=step, done=done, total=total,
                                                       elapsed_s=elapsed_s))
        try:
            state = self.state_factory(self.config, progress=progress)
        except BaseException as exc:                     # noqa: BLE001 -- shown on the page, the server stays up
            err = exc if isinstance(exc, UserError) else UserError(
                "studio", f"the cold start failed ({type(exc).__name__}: {exc})",
                "see the terminal; fix the scene or the options and start again")
            if not isinstance(exc, UserError):
                traceback.print_exc()
            self._post(self._on_failed, err)
            return
        change = state.current()
        before = pack_frame({"type": "before"}, {"rgb": state.before()})
        self._post(self._on_ready, state, self._state_frame(change, queued=0), before, change)
        while True:
            job = self.jobs.get()
            if job is _STOP:
                return
            kind, payload = job
            try:
                if kind == "action":
                    result = state.apply(payload)
                elif kind == "verify":
                    folder = Path(self.config.outdir) / ".verify" / f"{state.version}"
                    if folder.parent.is_dir():
                        for old in folder.parent.iterdir():
                            shutil.rmtree(old, ignore_errors=True)
                    result = state.verify_inputs(folder)
                    result = (result, folder)
                elif kind == "save":
                    result = state.save()
                else:
                    raise ValueError(kind)
            except UserError as exc:
                self._post(self._on_error, kind, payload, exc)
                continue
            except Exception as exc:                     # noqa: BLE001 -- one failed job, the server goes on
                traceback.print_exc()
                self._post(self._on_error, kind, payload, UserError(
                    "studio", f"internal error ({type(exc).__name__}: {exc})",
                    "see the terminal (MATEDIT_DEBUG=1 for details); the edit is as before this action"))
                continue
            self._post(self._on_done, kind, payload, result)
            if kind == "action":
                self._let_the_page_draw()
            if self.jobs.empty() and hasattr(state, "refine"):
                try:                                     # the full render after a quick preview, when idle
                    refined = state.refine()
                except Exception:                        # noqa: BLE001 -- the quick image stays; say so
                    traceback.print_exc()
                    refined = None
                if refined is not None:
                    self._post(self._on_done, "refine", None, refined)

    def _let_the_page_draw(self) -> None:
        """Before the full render after a quick preview: wait (at most :data:`DRAW_WAIT_S`) until the preview's
        frame has left every socket, then :data:`DRAW_GRACE_S` for the page to decode and draw it. The full
        render keeps every core busy (Dr.Jit's threads): started at once, it would delay the preview it
        follows on a small machine."""
        deadline = time.monotonic() + DRAW_WAIT_S
        self._sent.clear()
        self._post(self._sent.set)                       # runs after _on_done (FIFO): the frame is queued
        self._sent.wait(DRAW_WAIT_S)
        while time.monotonic() < deadline and any(c.outbox for c in list(self.clients)) and self.jobs.empty():
            time.sleep(0.005)
        if self.jobs.empty():
            time.sleep(DRAW_GRACE_S)

    @staticmethod
    def _state_frame(change, *, queued: int) -> bytes:
        return pack_frame({"type": "state", **change.header(), "queued": queued}, {"rgb": change.image})

    # -- results, on the loop ------------------------------------------------------------------------

    def broadcast(self, message) -> None:
        for c in self.clients:
            c.send(message)

    def _on_progress(self, message: str) -> None:
        self.progress = message
        self.broadcast(message)

    def _on_failed(self, err: UserError) -> None:
        self.phase, self.failure = "failed", err
        print(f"matedit studio: error: {err}", file=sys.stderr, flush=True)
        for c in self.clients:
            c.send(self._hello(c))
            c.send(error_message(err))

    def _on_ready(self, state, frame: bytes, before: bytes, change) -> None:
        self.state, self.phase, self.last, self.before = state, "ready", frame, before
        self.strokes = len(change.history)
        for c in self.clients:
            self._greet(c)

    def _on_error(self, kind, payload, exc: UserError) -> None:
        if kind == "action":
            self.waiting -= 1
        if kind == "verify" and payload["serial"] == self.verify_serial:
            self.verify_pending = False
        sid = payload.get("id") if kind == "action" and payload.get("type") == "stroke" else None
        self.broadcast(error_message(exc, stroke_id=sid))

    def _on_done(self, kind, payload, result) -> None:
        if kind == "action":
            self.waiting -= 1
            self.strokes = len(result.history)
            self.last = self._state_frame(result, queued=self.waiting)
            self.broadcast(self.last)
        elif kind == "refine":
            self.last = self._state_frame(result, queued=self.waiting)
            self.broadcast(self.last)
        elif kind == "verify":
            inputs, folder = result
            self._start_verify(inputs, folder, payload)
        elif kind == "save":
            self.broadcast(text_message("saved", outdir=str(self.config.outdir), files=result))

    # -- sockets -------------------------------------------------------------------------------------

    def _hello(self, c: _Client) -> str:
        if self.phase == "ready":
            fields = self.state.hello()
        else:
            fields = {"scene": str(self.config.scene), "outdir": str(self.config.outdir)}
        return text_message("hello", role=c.role, **{**fields, "phase": self.phase})

    def _greet(self, c: _Client) -> None:
        c.send(self._hello(c))
        if self.phase == "ready":
            c.send(self.before)
            c.send(self.last)
        elif self.phase == "failed":
            c.send(error_message(self.failure))
        elif self.progress is not None:
            c.send(self.progress)

    def connect(self, ws: WebSocket) -> _Client:
        self.numbers += 1
        c = _Client(ws, self.numbers)
        c.sender = asyncio.create_task(c.run_sender())
        if not any(o.role == "writer" for o in self.clients):
            c.role = "writer"
        self.clients.append(c)
        self._greet(c)
        if c.role == "viewer":
            c.send(text_message("role", role="viewer",
                                message="another tab is painting this session; this one watches"))
        return c

    def disconnect(self, c: _Client) -> None:
        c.open = False
        if c in self.clients:
            self.clients.remove(c)
        c.send(_STOP)
        if c.role == "writer" and self.clients and not any(o.role == "writer" for o in self.clients):
            heir = self.clients[0]                        # the oldest viewer
            heir.role = "writer"
            heir.send(text_message("role", role="writer", message="the painting tab closed; this one paints now"))

    def on_message(self, c: _Client, text) -> None:
        """Handle one client message (module docstring); every problem is an ``error`` to ``c``."""
        try:
            msg = parse_client_message(text)
        except MessageError as exc:
            c.send(error_message(exc))
            return
        kind = msg["type"]
        sid = msg.get("id")
        try:
            if kind == "ping":
                c.send(text_message("pong"))
                return
            if kind in WRITER_TYPES and c.role != "writer":
                raise UserError(f"message.{kind}", "this tab watches: another tab is painting this session",
                                "paint in the other tab, or close it (this one then paints)")
            if kind in WRITER_TYPES and self.phase != "ready":
                raise UserError(f"message.{kind}", f"the studio is not ready (phase {self.phase})",
                                "wait for the first image" if self.phase == "cold" else
                                "see the error shown; fix it and start the studio again")
            if kind in SOLVE_TYPES:
                self.state.accept(msg)                    # in the log before it is solved
                self.received += 1
                if kind == "stroke":
                    c.send(text_message("queued", stroke_id=sid, position=self.waiting))
                    self._mark_verify_stale()
                elif self.verify_task is not None:
                    self._mark_verify_stale()
                self.waiting += 1
                self.jobs.put(("action", msg))
            elif kind == "verify":
                if self.verify_task is not None:
                    self._cancel_verify("a new verify replaced it")
                self.verify_serial += 1
                self.verify_pending = True
                self.jobs.put(("verify", {"spp": msg["spp"], "serial": self.verify_serial,
                                          "received": self.received}))
            elif kind == "verify_cancel":
                if self.verify_task is None and not self.verify_pending:
                    raise UserError("message.verify_cancel", "no verify is running", "start one with verify")
                self._cancel_verify("cancelled")
            elif kind == "save":
                self.jobs.put(("save", {}))
        except UserError as exc:
            c.send(error_message(exc, stroke_id=sid))
        except OSError as exc:                            # the log could not be written: the action is refused
            c.send(error_message(UserError(str(Path(self.config.outdir) / "strokes.json"),
                                           f"cannot write the stroke log ({exc.strerror or exc})",
                                           "free disk space or fix the folder's permissions, then paint again"),
                                 stroke_id=sid))

    # -- verify --------------------------------------------------------------------------------------

    def _start_verify(self, inputs: dict, folder: Path, payload: dict) -> None:
        if payload["serial"] != self.verify_serial:       # replaced or cancelled while its inputs were written
            return
        self.verify_pending = False
        spp = payload["spp"] or self.state.edit_settings.verify_spp
        try:
            job = self.verify_factory(inputs, spp=spp, seed=self.config.seed, workdir=folder,
                                      variant=self.config.variant)
        except UserError as exc:
            self.broadcast(error_message(exc))
            return
        # an action accepted after the request was solved after these inputs were taken: stale from the start
        stale = self.received > payload["received"]
        if stale and hasattr(job, "stale"):
            job.stale = True
        self.verify_job, self.verify_version, self.verify_stale, self.verify_stale_sent = (
            job, inputs["version"], stale, False)
        self.verify_task = asyncio.ensure_future(self._run_verify(job, inputs["version"], spp))

    async def _run_verify(self, job, version: int, spp: int) -> None:
        async def emit(header: dict, arrays: dict | None = None) -> None:
            if job is not self.verify_job:                # a replaced job's late frames
                return
            h = {**header}
            h.setdefault("version", version)
            h["stale"] = self.verify_stale
            self.broadcast(pack_frame(h, arrays) if arrays else text_message(h.pop("type"), **h))
            if h.get("status") == "started" and self.verify_stale and not self.verify_stale_sent:
                self._announce_stale()
        try:
            await job.run(emit)
        except asyncio.CancelledError:
            pass
        except Exception as exc:                          # noqa: BLE001 -- the verify process died: say so
            if job is self.verify_job:
                self.broadcast(text_message("verify", status="failed", version=version, target_spp=spp,
                                            message=f"the verify failed: {type(exc).__name__}: {exc}"))
        finally:
            if job is self.verify_job:
                self.verify_job = self.verify_task = None

    def _mark_verify_stale(self) -> None:
        if self.verify_task is not None and not self.verify_stale:
            self.verify_stale = True
            if hasattr(self.verify_job, "stale"):
                self.verify_job.stale = True
            self._announce_stale()

    def _announce_stale(self) -> None:
        self.verify_stale_sent = True
        self.broadcast(text_message("verify", status="stale", version=self.verify_version, stale=True,
                                    message="the edit changed since this verify started"))

    def _cancel_verify(self, why: str) -> None:
        job, version = self.verify_job, self.verify_version
        self.verify_serial += 1
        if job is None:
            if self.verify_pending:                       # its inputs were still being written
                self.verify_pending = False
                self.broadcast(text_message("verify", status="cancelled", version=None, message=why))
            return
        job.cancel()
        if self.verify_task is not None:
            self.verify_task.cancel()
        self.verify_job = self.verify_task = None
        self.broadcast(text_message("verify", status="cancelled", version=version, message=why))

    def status(self) -> dict:
        return {"phase": self.phase, "scene": str(self.config.scene),
                "width": getattr(self.state, "width", None), "height": getattr(self.state, "height", None),
                "strokes": self.strokes, "version": getattr(self.state, "version", None)}


# -- access checks ----------------------------------------------------------------------------------------

def _host_names(config: StudioConfig) -> set[str]:
    names = set(_LOOPBACK_NAMES)
    names.add(config.host.strip("[]").lower())
    return names


def _split_host(host: str) -> str:
    """The host name of a ``Host`` header or an origin's authority (``[::1]:8765`` -> ``::1``)."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1:host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _wildcard(host: str) -> bool:
    """``--host`` listens on every address (then any ``Host`` is this machine's; the token still guards)."""
    return host.strip("[]") in ("0.0.0.0", "::", "")


def _access(config: StudioConfig, token: str, headers, query, cookies) -> tuple[int, str] | None:
    """None when a request may pass; else (HTTP status, why) -- the token, the Host, the Origin."""
    host = headers.get("host", "")
    if not _wildcard(config.host) and _split_host(host) not in _host_names(config):
        return 403, f"the Host {host!r} is not this studio's address"
    origin = headers.get("origin")
    if origin is not None and origin.lower() != f"http://{host.lower()}":
        return 403, f"requests from the origin {origin!r} are refused"
    given = query.get("token")
    if given is None:
        auth = headers.get("authorization", "")
        if auth.lower().startswith("token "):
            given = auth[6:].strip()
    if given is None:
        given = cookies.get(TOKEN_COOKIE)
    if given is None:
        return 401, "this request carries no token"
    if not secrets.compare_digest(given.encode("utf-8"), token.encode("utf-8")):
        return 401, "the token is wrong"
    return None


def make_app(config: StudioConfig, *, state_factory=None, verify_factory=None, token: str | None = None) -> Starlette:
    """The studio's Starlette app (docs/studio.md: routes, token, origin, protocol).

    Parameters
    ----------
    config : StudioConfig
        Validated by the caller (:func:`serve` does).
    state_factory : callable, optional
        Makes the state on the solve thread (default :class:`~matedit.app.studio.state.StudioState`).
    verify_factory : callable, optional
        Makes a verify job (default :class:`matedit.app.studio.verify.VerifyJob`).
    token : str, optional
        The access token (default ``config.token``, else ``$MATEDIT_STUDIO_TOKEN``, else a random one); the
        app's ``state.token``.
    """
    token = token or config.token or os.environ.get(TOKEN_ENV) or secrets.token_urlsafe(32)
    hub = Hub(config, state_factory or StudioState, verify_factory or VerifyJob)

    def refused(request: Request):
        bad = _access(config, token, request.headers, request.query_params, request.cookies)
        if bad is None:
            return None
        return HTMLResponse(_FORBIDDEN_PAGE.format(why=bad[1]), status_code=403)

    def static_file(name: str) -> Response:
        path = STATIC_DIR / name
        if not path.is_file():
            return Response(f"{name}: not found", status_code=404, media_type="text/plain")
        media = mimetypes.guess_type(name)[0] or "application/octet-stream"
        return FileResponse(path, media_type=media, headers={"Cache-Control": "no-store"})

    async def index(request: Request) -> Response:
        bad = refused(request)
        if bad is not None:
            return bad
        resp = static_file("index.html")
        given = request.query_params.get("token")
        if given is not None:
            resp.set_cookie(TOKEN_COOKIE, given, httponly=True, samesite="strict", path="/")
        return resp

    async def static(request: Request) -> Response:
        bad = refused(request)
        if bad is not None:
            return bad
        name = request.path_params["name"]
        if "/" in name or "\\" in name or name.startswith(".") or not name:
            return Response("not found", status_code=404, media_type="text/plain")
        return static_file(name)

    async def status(request: Request) -> Response:
        bad = refused(request)
        if bad is not None:
            return bad
        return JSONResponse(hub.status(), headers={"Cache-Control": "no-store"})

    async def ws_endpoint(ws: WebSocket) -> None:
        bad = _access(config, token, ws.headers, ws.query_params, ws.cookies)
        await ws.accept()
        if bad is not None:
            code = CLOSE_TOKEN if bad[0] == 401 else CLOSE_ORIGIN
            await ws.close(code=code, reason=bad[1][:120])
            return
        c = hub.connect(ws)
        try:
            while True:
                m = await ws.receive()
                if m["type"] == "websocket.disconnect":
                    break
                if m.get("text") is not None:
                    hub.on_message(c, m["text"])
                else:
                    c.send(error_message(MessageError("message", "a binary frame; the studio reads JSON text",
                                                      "send JSON text frames")))
        except WebSocketDisconnect:
            pass
        finally:
            hub.disconnect(c)

    @asynccontextmanager
    async def lifespan(app):
        hub.start()
        try:
            yield
        finally:
            await hub.stop()

    app = Starlette(routes=[Route("/", index), Route("/static/{name}", static), Route("/api/status", status),
                            WebSocketRoute("/ws", ws_endpoint)], lifespan=lifespan)
    app.state.hub = hub
    app.state.token = token
    return app


# -- serve ------------------------------------------------------------------------------------------------

def _is_loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: a free one).

    Raises
    ------
    UserError
        The port is in use; the host cannot be bound.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise UserError(f"--host {host}", f"cannot resolve it ({exc.strerror})", "use e.g. --host 127.0.0.1") from None
    family, _, _, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(addr)
        sock.listen(64)
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise UserError(f"--port {port}", f"port {port} is in use", "pass --port 0 for a free one") from None
        raise UserError(f"--host {host}", f"cannot listen on {host}:{port} ({exc.strerror})",
                        "use --host 127.0.0.1, or another --port") from None
    sock.set_inheritable(True)
    return sock


def serve(config: StudioConfig, *, show_hint: bool = True, state_factory=None) -> int:
    """Run the studio until Ctrl-C (uvicorn on ``config.host:config.port``); returns the exit status.

    The port is bound before anything else, so a port in use is one message before the cold start; the URL
    with the token is printed as soon as the server listens (the page shows the cold start's progress).

    Raises
    ------
    UserError
        Bad settings (:meth:`StudioConfig.validate`), a port in use.
    """
    config = config.validate()
    sock = bind(config.host, config.port)
    port = sock.getsockname()[1]
    app = make_app(config, state_factory=state_factory)
    token = app.state.token
    shown = "127.0.0.1" if _wildcard(config.host) else config.host if ":" not in config.host else f"[{config.host}]"
    if not _is_loopback(config.host):
        print(f"matedit studio: warning: listening on {config.host}, not a loopback address: anyone who can "
              "reach this machine and has the token can paint; prefer the default --host 127.0.0.1",
              file=sys.stderr, flush=True)
    if show_hint:
        print(f"matedit studio: open http://{shown}:{port}/?token={token} in a browser", flush=True)
    else:
        print(f"matedit studio: listening on http://{shown}:{port}/", flush=True)
    print(f"  scene {config.scene}, OUTDIR {config.outdir} (strokes.json autosaved); Ctrl-C stops", flush=True)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on", timeout_graceful_shutdown=5,
                                           **WS_OPTIONS))
    t0 = time.perf_counter()
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    print(f"matedit studio: stopped after {time.perf_counter() - t0:.0f} s; the strokes are in "
          f"{Path(config.outdir) / 'strokes.json'}", flush=True)
    hint = app.state.hub.replay_hint()
    if hint:
        print(f"  continue: matedit studio {config.scene} --resume {config.outdir}\n  replay:   {hint}", flush=True)
    return 0
