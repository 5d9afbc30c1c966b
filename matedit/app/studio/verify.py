"""Verify while painting: a Mitsuba path-traced render of the edited scene, streamed pass by pass.

:class:`VerifyJob` runs :mod:`matedit.app.studio.verify_worker` in a process of its own (the render never runs
on the server's event loop, and cancelling it is ending a process), reads its pass lines and frame files,
and hands each pass to the server as a ``verify_frame`` (docs/studio.md): the image so far and its ΔE2000
map against the paint (:func:`edit.verify.paint_delta_e`, the map ``matedit edit --verify`` writes), computed
off the event loop. The passes grow (4 samples per pixel, doubling every two passes up to
``ReferenceSettings.pass_spp``), so that the first image comes soon; with ``first_pass_spp = pass_spp`` they
are the passes of ``matedit edit --verify``, and the final image is the CLI's re-render at the same ``spp``
and ``seed``.

Messages, in order (``emit(header, arrays)``):

- ``{"type": "verify", "status": "started", "version", "spp": 0, "target_spp", "stale"}``
- per pass: ``{"type": "verify_frame", "version", "spp", "target_spp", "stale"}`` with ``rgb`` (HxWx3) and
  ``delta_e`` (HxW), float32, finite
- at the end one of ``status`` ``done`` (with ``metrics``), ``cancelled`` (:meth:`VerifyJob.cancel`),
  ``failed`` (the process was killed or crashed, or a :class:`~matedit.core.errors.UserError`: ``message``
  with ``where``, ``problem``, ``fix``).

The worker process never outlives the job: :meth:`VerifyJob.cancel` sends SIGTERM to its process group (and
SIGKILL after :attr:`VerifyJob.kill_after_s`), :meth:`VerifyJob.run` kills it when it is itself cancelled or
``emit`` raises, and the worker ends by itself when this process goes (its stdin pipe closes, its parent
process id changes).
"""
from __future__ import annotations

import asyncio
import collections
import json
import os
import secrets
import shutil
import signal
import sys
from pathlib import Path

import numpy as np

from approx.scene_data import INVALID_OBJECT
from edit.verify import delta_e_map, paint_delta_e
from matedit.core.errors import UserError
from matedit.core.settings import need, need_int

from . import verify_worker

__all__ = ["VerifyJob", "RESTART_FIX"]

#: The fix a failed verify names.
RESTART_FIX = "press Verify to start again"
#: The folder that holds the packages (``matedit``, ``reference``, ``approx``, ``edit``): on the worker's path.
_ROOT = Path(__file__).resolve().parents[3]
#: Longest line the worker prints (its events are a few hundred bytes).
_LINE_LIMIT = 1 << 20


class VerifyJob:
    """One Mitsuba verify render of the edited scene, streamed to ``emit`` (module docstring).

    Parameters
    ----------
    inputs : dict
        What the studio's state gives (``StudioState.verify_inputs``): ``scene`` (the edited ``scene.xml``),
        ``paint`` (:class:`edit.paint.Paint`, the union of the strokes), ``before`` / ``after`` (HxWx3, the
        approx renders before the strokes and now), ``version`` (the state rendered), ``res`` ((w, h)),
        ``exposure`` (the display exposure the ΔE is measured under), ``object_ids`` (HxW, each pixel's
        object, ``INVALID_OBJECT`` on the background: the ΔE is scored on surfaces only), ``edited`` (ids of
        the edited objects); optional ``coverage`` (HxW fraction of each pixel on a surface, preferred to
        ``object_ids`` for what is a surface, as ``matedit edit --verify`` scores).
    spp : int
        Samples per pixel of the render.
    seed : int
        Its seed.
    workdir : Path
        Folder for the worker's files (created if missing): each job writes into a private folder inside it
        (``verify-*``), removed when the job ends, so jobs may share ``workdir`` (a cancelled one and the
        next).
    variant : str, optional
        Mitsuba variant of the worker (``$MATEDIT_VARIANT`` is set to it); default: this process's
        ``$MATEDIT_VARIANT``, else ``llvm_ad_rgb``.
    pass_spp : int, optional
        Samples per pixel of a pass once the passes have grown (default: ``ReferenceSettings.pass_spp``).
    first_pass_spp : int, optional
        Samples per pixel of the first two passes (default ``verify_worker.FIRST_PASS_SPP``); equal to
        ``pass_spp``: the passes of ``matedit edit --verify``.

    Attributes
    ----------
    stale : bool
        Set by the server when a new stroke lands: later frames and the end carry ``"stale": true``.
    status : str
        ``new``, ``started``, ``done``, ``cancelled`` or ``failed``.
    pid : int or None
        The worker's process id once started (also its process group).
    returncode : int or None
        The worker's exit status once it ended (negative: the signal that killed it).
    image, delta_e, metrics : ndarray (H, W, 3), ndarray (H, W), dict, or None
        After ``done``: the final image, its ΔE2000 map against the paint and the metrics (e.g. for a save).
    """

    #: Seconds between SIGTERM and SIGKILL on :meth:`cancel`.
    kill_after_s = 3.0

    def __init__(self, inputs: dict, *, spp: int, seed: int, workdir: Path, variant: str | None = None,
                 pass_spp: int | None = None, first_pass_spp: int | None = None):
        need_int(spp, "verify spp", 2, 1 << 20, "use e.g. 256 samples per pixel")
        need_int(seed, "verify seed", 0, (1 << 32) - 1, "use a whole number >= 0")
        for name, v in (("pass_spp", pass_spp), ("first_pass_spp", first_pass_spp)):
            if v is not None:
                need_int(v, f"verify {name}", 1, 1 << 20, "use e.g. 4 to 16 samples per pixel per pass")
        missing = [k for k in ("scene", "paint", "before", "after", "version", "res", "exposure") if k not in inputs]
        need(not missing, "verify", f"the verify inputs lack {', '.join(missing)}",
             "give what StudioState.verify_inputs returns")
        w, h = (int(v) for v in inputs["res"])
        self.paint = inputs["paint"]
        self.before = np.nan_to_num(np.asarray(inputs["before"], dtype=np.float32))
        self.after = np.nan_to_num(np.asarray(inputs["after"], dtype=np.float32))
        for name, a, shape in (("paint", self.paint.mask, (h, w)), ("before", self.before, (h, w, 3)),
                               ("after", self.after, (h, w, 3))):
            need(a.shape == shape, f"verify {name}", f"has shape {a.shape}, the edit is {w}x{h}",
                 "give the inputs of one edit")
        self.scene = Path(inputs["scene"])
        self.res = (w, h)
        self.version = int(inputs["version"])
        self.exposure = float(inputs["exposure"])
        self.covered = _covered(inputs, (h, w))
        ids = inputs.get("object_ids")
        edited = list(inputs.get("edited") or ())
        self.on_edited = (np.isin(np.asarray(ids), np.asarray(edited, dtype=np.int64)) & self.covered
                          if ids is not None and edited else None)
        self.spp, self.seed, self.pass_spp, self.first_pass_spp = int(spp), int(seed), pass_spp, first_pass_spp
        self.workdir = Path(workdir)
        self.variant = variant
        self.stale = False
        self.status = "new"
        self.pid: int | None = None
        self.returncode: int | None = None
        self.image = self.delta_e = self.metrics = None
        self._cancelled = False
        self._proc: asyncio.subprocess.Process | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._kill_timer: asyncio.TimerHandle | None = None
        self._stderr = collections.deque(maxlen=40)
        self._folder: Path | None = None     # the job's own folder inside workdir

    # --- the server's side ------------------------------------------------------------------------------
    def cancel(self) -> None:
        """Stop the render (from any thread): SIGTERM to the worker's process group, SIGKILL after
        :attr:`kill_after_s`; :meth:`run` then emits ``cancelled``. Before :meth:`run` started: it emits
        ``cancelled`` at once."""
        self._cancelled = True
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._terminate)

    @property
    def stderr_tail(self) -> str:
        """The last lines the worker wrote on stderr (for a crash's message and the server's log)."""
        return "".join(self._stderr)

    async def run(self, emit) -> str:
        """Run the render, emitting its messages (module docstring); return the final status.

        ``emit(header, arrays)`` is awaited for each message (``arrays`` None for a text message). If it
        raises, or this coroutine is cancelled, the worker is killed and the exception propagates.
        """
        if self.status != "new":
            raise RuntimeError("a VerifyJob runs once; make a new one to verify again")
        self._loop = asyncio.get_running_loop()
        self.status = "started"
        base = {"version": self.version, "target_spp": self.spp}
        spp_done = 0
        done = error = None
        last = None
        try:
            if self._cancelled:
                return await self._end(emit, "cancelled", base, 0, message="verify cancelled before it started")
            try:
                self.workdir.mkdir(parents=True, exist_ok=True)
                self._folder = self.workdir / f"verify-{os.getpid()}-{secrets.token_hex(6)}"   # the worker makes it
                self._proc = await asyncio.create_subprocess_exec(
                    *self._command(), stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE,
                    stderr=asyncio.subprocess.PIPE, env=self._env(), start_new_session=True, limit=_LINE_LIMIT)
            except OSError as exc:
                err = UserError(str(self.workdir), f"cannot start the Mitsuba process ({exc.strerror or exc})",
                                "check that the output folder is writable, then " + RESTART_FIX)
                return await self._end(emit, "failed", base, 0, error=err)
            self.pid = self._proc.pid
            if self._cancelled:                 # cancel() came while the process started
                self._terminate()
            await emit({"type": "verify", "status": "started", **base, "spp": 0, "stale": self.stale}, None)
            stderr_task = asyncio.create_task(self._drain_stderr(self._proc.stderr))
            while line := await self._proc.stdout.readline():
                event = _event(line)
                if event is None:
                    self._stderr.append(line.decode("utf-8", "replace"))
                elif event["event"] == "pass" and not self._cancelled and isinstance(event.get("spp"), int):
                    frame = await asyncio.to_thread(self._frame, event.get("file"))
                    if frame is None or self._cancelled:
                        continue                 # the worker was stopped meanwhile (and took its file back)
                    spp_done, last = event["spp"], frame
                    await emit({"type": "verify_frame", **base, "spp": spp_done, "stale": self.stale},
                               {"rgb": frame[0], "delta_e": frame[1]})
                elif event["event"] == "done":
                    done = event
                elif event["event"] == "error":
                    error = event
            self.returncode = await self._proc.wait()
            await stderr_task
        finally:
            await self._reap()
        if self._cancelled:
            return await self._end(emit, "cancelled", base, spp_done,
                                   message=f"verify cancelled at {spp_done}/{self.spp} spp")
        if error is not None:
            err = UserError(error.get("where", "verify"), error.get("problem", "the render failed"),
                            error.get("fix", RESTART_FIX))
            return await self._end(emit, "failed", base, spp_done, error=err)
        if done is None or last is None or self.returncode != 0:
            err = UserError("verify", self._death(spp_done), RESTART_FIX)
            return await self._end(emit, "failed", base, spp_done, error=err)
        self.metrics = await asyncio.to_thread(self._metrics, last, done)
        self.image, self.delta_e = last
        return await self._end(emit, "done", base, spp_done, metrics=self.metrics)

    # --- the process ------------------------------------------------------------------------------------
    def _command(self) -> list[str]:
        w, h = self.res
        cmd = [sys.executable, "-m", verify_worker.__name__, "--scene", str(self.scene), "--res", f"{w}x{h}",
               "--spp", str(self.spp), "--seed", str(self.seed), "--workdir", str(self._folder),
               "--parent-pid", str(os.getpid()), "--watch-stdin"]
        if self.pass_spp is not None:
            cmd += ["--pass-spp", str(self.pass_spp)]
        if self.first_pass_spp is not None:
            cmd += ["--first-pass-spp", str(self.first_pass_spp)]
        if self.variant:
            cmd += ["--variant", self.variant]
        return cmd

    def _env(self) -> dict:
        env = dict(os.environ)
        path = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), *path])
        if self.variant:
            env["MATEDIT_VARIANT"] = self.variant
        return env

    def _terminate(self) -> None:
        """SIGTERM to the worker's group now, SIGKILL later if it is still there."""
        if self._signal(signal.SIGTERM) and self._kill_timer is None and self._loop is not None:
            self._kill_timer = self._loop.call_later(self.kill_after_s, self._signal, signal.SIGKILL)

    def _signal(self, sig) -> bool:
        proc = self._proc
        if proc is None or proc.returncode is not None:
            return False
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return False
        return True

    async def _reap(self) -> None:
        """The worker is gone and its files removed, whatever happened."""
        proc = self._proc
        if proc is not None and proc.returncode is None:
            self._signal(signal.SIGKILL)
            self.returncode = await asyncio.shield(proc.wait())
        if self._kill_timer is not None:
            self._kill_timer.cancel()
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)

    async def _drain_stderr(self, stream) -> None:
        while line := await stream.readline():
            self._stderr.append(line.decode("utf-8", "replace"))

    def _death(self, spp_done: int) -> str:
        """What happened to a worker that ended without a result, in words."""
        rc = self.returncode
        at = f"after {spp_done}/{self.spp} spp"
        if rc is not None and rc < 0:
            try:
                name = signal.Signals(-rc).name
            except ValueError:
                name = f"signal {-rc}"
            what = f"the Mitsuba verify process was killed by {name} {at}"
        elif rc:
            what = f"the Mitsuba verify process exited with status {rc} {at}"
        else:
            what = f"the Mitsuba verify process ended without a result {at}"
        lines = [s.strip() for s in self._stderr if s.strip()]
        return what + (f" (its last words: {lines[-1][:300]})" if lines else "")

    async def _end(self, emit, status: str, base: dict, spp: int, *, message: str | None = None,
                   error: UserError | None = None, metrics: dict | None = None) -> str:
        self.status = status
        header = {"type": "verify", "status": status, **base, "spp": spp, "stale": self.stale}
        if error is not None:
            header.update(message=str(error), where=error.where, problem=error.problem, fix=error.fix)
        elif message is not None:
            header["message"] = message
        if metrics is not None:
            header["metrics"] = metrics
            header["message"] = (f"Mitsuba vs paint: median ΔE2000 {_fmt(metrics['mitsuba_vs_paint_median'])}; "
                                 f"approx vs Mitsuba: {_fmt(metrics['approx_vs_mitsuba_median'])} "
                                 f"({spp} spp)")
        await emit(header, None)
        return status

    # --- off the event loop -----------------------------------------------------------------------------
    def _frame(self, name) -> tuple[np.ndarray, np.ndarray] | None:
        """Read (and remove) one frame file of the worker: the image and its ΔE2000 map against the paint."""
        if not isinstance(name, str):
            return None
        path = self._folder / Path(name).name          # only the job's own folder is read
        try:
            rgb = np.load(path, allow_pickle=False)
        except (FileNotFoundError, ValueError, EOFError):
            return None
        finally:
            path.unlink(missing_ok=True)
        w, h = self.res
        if rgb.shape != (h, w, 3):
            return None
        rgb = np.nan_to_num(rgb.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        de = paint_delta_e(rgb, self.paint, self.before, exposure=self.exposure, covered=self.covered)
        return rgb, np.nan_to_num(de, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)

    def _metrics(self, last, done: dict) -> dict:
        rgb, de = last
        scored = self.paint.mask & self.covered
        approx = delta_e_map(self.after, rgb, exposure=self.exposure)
        out = {"mitsuba_vs_paint_median": _median(de[scored]),
               "mitsuba_vs_paint_p90": _percentile(de[scored], 90),
               "approx_vs_mitsuba_median": _median(approx[self.covered]),
               "approx_vs_mitsuba_median_paint": _median(approx[scored]),
               "spp": int(done.get("spp", 0)), "passes": int(done.get("passes", 0)),
               "noise_relmse": float(done.get("noise_relmse", 0.0)), "seed": self.seed,
               "painted_pixels": int(scored.sum()), "seconds": float(done.get("elapsed_s", 0.0))}
        if self.on_edited is not None:
            out["approx_vs_mitsuba_median_edited"] = _median(approx[self.on_edited])
        return out


def _covered(inputs: dict, shape) -> np.ndarray:
    """The pixels on a surface: coverage > 0, else an object id, else all."""
    if inputs.get("coverage") is not None:
        c = np.asarray(inputs["coverage"])
        need(c.shape == shape, "verify coverage", f"has shape {c.shape}, expected {shape}", "give the edit's")
        return np.nan_to_num(c) > 0
    if inputs.get("object_ids") is not None:
        ids = np.asarray(inputs["object_ids"])
        need(ids.shape == shape, "verify object_ids", f"has shape {ids.shape}, expected {shape}", "give the edit's")
        return ids != INVALID_OBJECT
    return np.ones(shape, bool)


def _event(line: bytes) -> dict | None:
    try:
        event = json.loads(line)
    except ValueError:
        return None
    return event if isinstance(event, dict) and isinstance(event.get("event"), str) else None


def _percentile(v: np.ndarray, q: float) -> float | None:
    return float(np.percentile(v, q)) if v.size else None


def _median(v: np.ndarray) -> float | None:
    return _percentile(v, 50)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2f}"
