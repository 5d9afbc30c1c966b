"""``python -m matedit.app.studio.verify_worker``: the studio's Mitsuba verify render, in a process of its own.

The studio's server (:class:`matedit.app.studio.verify.VerifyJob`) starts it so that a path-traced render of
the edited scene never runs on the server's event loop or holds its interpreter, and so that cancelling it is
ending a process. It loads the scene (``reference.load_scene`` at ``--res``), renders the ``full`` stage with
:func:`reference.render.render_reference_stages` (``--spp``, ``--seed``) in passes that grow
(:func:`reference.render.growing_passes`: ``--first-pass-spp`` doubling up to ``--pass-spp``, so that a first
image comes soon; with both equal, the passes of ``matedit edit --verify``, whose re-render at the same
settings the last image then equals), and after each pass
writes the running estimate to ``WORKDIR/frame_NNNN.npy`` (HxWx3 float32, atomically: a reader sees a whole
file or none) and prints one JSON line on stdout:

``{"event": "pass", "index": i, "spp": n, "target_spp": N, "file": ".../frame_0003.npy", "elapsed_s": t}``
``{"event": "done", "spp": n, "target_spp": N, "passes": k, "file": ..., "noise_relmse": r, "nonfinite": m,
"variant": v, "timings": {...}}`` at the end (``file`` is the last frame: the final image), exit status 0
``{"event": "error", "where": ..., "problem": ..., "fix": ...}`` for a :class:`~matedit.core.errors.UserError`
(a scene that does not load, a bad setting, a missing backend), exit status 2

The reader owns the frame files once announced (it deletes them). stdout carries nothing else: whatever
Mitsuba or Python print goes to stderr.

The process ends by itself, removing every file it wrote (and the workdir if it created it), when its parent
goes: stdin reaches end of file (``--watch-stdin``: the parent holds the pipe's other end) or its parent
process id changes (``--parent-pid``); and on SIGTERM, SIGINT or SIGHUP, at once, even in the middle of a
pass (a thread reads the signal from the interpreter's wakeup pipe: the render itself runs in native code
that does not return to Python until the pass ends).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

import reference
from matedit.core.errors import UserError
from matedit.core.imageio import atomic_write
from matedit.core.settings import need, need_int
from reference.render import ReferenceSettings, growing_passes, render_reference_stages
from reference.scene import parse_resolution

__all__ = ["main", "FRAME_PATTERN", "FIRST_PASS_SPP", "EXIT_USER_ERROR", "EXIT_ORPHANED"]

#: Frame files the worker writes in its workdir (``str.format`` with the pass index).
FRAME_PATTERN = "frame_{:04d}.npy"
#: Samples per pixel of the first two passes (``--first-pass-spp``): a first image soon.
FIRST_PASS_SPP = 4
#: Exit status after a UserError (as the ``matedit`` CLI).
EXIT_USER_ERROR = 2
#: Exit status when the parent went away.
EXIT_ORPHANED = 3
#: How often the parent process id is checked, seconds.
PARENT_POLL_S = 0.5
#: Signals that end the worker (cleanly: its files removed).
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class _Worker:
    """The files the worker wrote and the one way out that removes them."""

    def __init__(self, workdir: Path, events):
        self.workdir = workdir
        self.made_workdir = False           # the worker created it: it removes it too
        self.events = events
        self.written: list[Path] = []
        # Held while a frame is written, and by the way out; re-entrant: a signal's Python handler runs on the
        # main thread, possibly inside a frame's write (the half-written file is then removed by name).
        self.lock = threading.RLock()
        self.t0 = time.perf_counter()

    def emit(self, event: dict) -> None:
        try:
            self.events.write(json.dumps(event, allow_nan=False) + "\n")
            self.events.flush()
        except (BrokenPipeError, ValueError):   # the reader is gone (the pipe broke, or the file is closed)
            self.stop(EXIT_ORPHANED)

    def write_frame(self, index: int, image: np.ndarray) -> Path:
        path = self.workdir / FRAME_PATTERN.format(index)
        with self.lock:
            with atomic_write(path) as tmp:
                np.save(tmp, np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32))
            self.written.append(path)
        return path

    def stop(self, status: int) -> None:
        """Remove every file written (and a half-written one), then end the process at once."""
        self.lock.acquire(timeout=5.0)      # let a frame being written finish its rename
        for path in self.written:
            _unlink(path)
        for path in self.workdir.glob(".frame_*.tmp.npy"):
            _unlink(path)
        if self.made_workdir:
            try:
                self.workdir.rmdir()
            except OSError:
                pass
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os._exit(status)


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def _watch_signals(worker: _Worker) -> None:
    """End the worker on a stop signal, from a thread: the main thread may be inside a pass (native code)."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda signum, frame: worker.stop(128 + signum))   # the main thread, later
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)

    def watch():
        while True:
            data = os.read(r, 16)
            for signum in data:
                if signum in STOP_SIGNALS:
                    worker.stop(128 + signum)
    threading.Thread(target=watch, name="verify-signals", daemon=True).start()


def _watch_parent(worker: _Worker, parent_pid: int | None, watch_stdin: bool) -> None:
    """End the worker when its parent is gone (stdin at end of file, or a new parent process id)."""
    if watch_stdin:
        def stdin():
            while sys.stdin.buffer.read1(4096):
                pass
            worker.stop(EXIT_ORPHANED)
        threading.Thread(target=stdin, name="verify-stdin", daemon=True).start()
    if parent_pid is not None:
        def poll():
            while os.getppid() == parent_pid:
                time.sleep(PARENT_POLL_S)
            worker.stop(EXIT_ORPHANED)
        threading.Thread(target=poll, name="verify-parent", daemon=True).start()


def _finite(d: dict) -> dict:
    """The entries of ``d`` that JSON can carry (finite numbers, strings, bools)."""
    return {k: v for k, v in d.items()
            if isinstance(v, (str, bool)) or (isinstance(v, (int, float)) and math.isfinite(v))}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m matedit.app.studio.verify_worker",
                                description="Render an edited scene with Mitsuba pass by pass (the studio's verify).")
    p.add_argument("--scene", required=True, help="the edited scene.xml")
    p.add_argument("--res", required=True, metavar="WxH", help="film size (the edit's)")
    p.add_argument("--spp", type=int, required=True, help="samples per pixel in all")
    p.add_argument("--seed", type=int, default=0, help="seed of the render")
    p.add_argument("--pass-spp", type=int, default=ReferenceSettings.pass_spp,
                   help="samples per pixel of a pass, once the passes have grown")
    p.add_argument("--first-pass-spp", type=int, default=FIRST_PASS_SPP,
                   help="samples per pixel of the first two passes (doubling every two passes up to --pass-spp; "
                        "equal to --pass-spp: the passes of matedit edit --verify)")
    p.add_argument("--workdir", required=True, help="folder for the frame files (created if missing)")
    p.add_argument("--variant", default=None, help="Mitsuba variant (default: $MATEDIT_VARIANT, else llvm_ad_rgb)")
    p.add_argument("--parent-pid", type=int, default=None, help="end when the parent process id changes from this")
    p.add_argument("--watch-stdin", action="store_true", help="end when stdin reaches end of file")
    return p


def _render(args, worker: _Worker) -> None:
    need_int(args.spp, "spp", 2, 1 << 20, "use e.g. 256 samples per pixel")
    need_int(args.pass_spp, "pass_spp", 1, 1 << 20, "use e.g. 16 samples per pixel per pass")
    need_int(args.first_pass_spp, "first_pass_spp", 1, 1 << 20, "use e.g. 4 samples per pixel")
    need_int(args.seed, "seed", 0, (1 << 32) - 1, "use a whole number >= 0")
    res = parse_resolution(args.res)
    scene_path = Path(args.scene)
    need(scene_path.is_file(), str(scene_path), "the edited scene file does not exist",
         "save or re-solve the edit, then press Verify again")
    variant = reference.use_variant(args.variant)
    scene = reference.load_scene(scene_path, res=res)
    settings = ReferenceSettings(spp=args.spp, pass_spp=args.pass_spp, seed=args.seed)
    last = {}

    def on_pass(index, spp_done, target_spp, images):
        path = worker.write_frame(index, images["full"])
        last["file"] = path
        worker.emit({"event": "pass", "index": index, "spp": int(spp_done), "target_spp": int(target_spp),
                     "file": str(path), "elapsed_s": time.perf_counter() - worker.t0})

    passes = growing_passes(args.spp, args.first_pass_spp, args.pass_spp)
    result = render_reference_stages(scene, ["full"], settings, progress=False, on_pass=on_pass,
                                     passes=passes)["full"]
    worker.emit({"event": "done", "spp": int(result.spp), "target_spp": int(args.spp), "passes": int(result.passes),
                 "file": str(last["file"]), "noise_relmse": float(result.noise_relmse),
                 "nonfinite": int(result.nonfinite), "variant": variant, "timings": _finite(result.timings),
                 "elapsed_s": time.perf_counter() - worker.t0})


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    # The events get a private copy of stdout; fd 1 then points at stderr, so that nothing else (Mitsuba's
    # log, a stray print) can interleave with them.
    events = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)
    workdir = Path(args.workdir)
    worker = _Worker(workdir, events)
    _watch_signals(worker)
    _watch_parent(worker, args.parent_pid, args.watch_stdin)
    try:
        try:
            worker.made_workdir = not workdir.exists()
            workdir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(str(workdir), f"cannot create the verify folder ({exc.strerror})",
                            "check that the output folder is writable") from None
        _render(args, worker)
    except UserError as exc:
        worker.emit({"event": "error", "where": exc.where, "problem": exc.problem, "fix": exc.fix})
        worker.stop(EXIT_USER_ERROR)
    except BaseException:                   # a bug: its traceback for the parent's message, no file left behind
        traceback.print_exc()
        sys.stderr.flush()
        worker.stop(1)
    events.flush()
    return 0


if __name__ == "__main__":
    status = main()
    sys.stderr.flush()
    # No interpreter teardown (Dr.Jit's shutdown of the JIT and its kernel cache): the result is out.
    os._exit(status)
