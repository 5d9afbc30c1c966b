"""The editor a studio holds: one warm :class:`edit.editor.Editor`, its redo stack, the autosaved stroke log.

:class:`StudioState` is what the server drives (docs/studio.md). Every method but :meth:`StudioState.accept`
runs on the server's one solve thread (Dr.Jit state stays on the thread that made it); ``accept`` is called
on receipt of a message, from the event loop, and only writes the log.

**The log** (``OUTDIR/strokes.json``, the :mod:`edit.strokes` format) is what makes the studio and
``matedit edit`` one editor: every stroke with its paint inline (``[{"points", "radius", "color", ...}]``)
and its ``id``, every undo as ``{"undo": 1}``, a reset as ``{"undo": N}``, a redo as the re-applied stroke
again (so the plain log format replays it: ``matedit edit SCENE --paint OUTDIR/strokes.json``). An action is
written **when it is accepted**, before its solve, so a crash or a closed tab loses nothing; the file holds
the applied actions followed by the accepted ones still waiting. An action the solve refuses (a stroke on
the background, outside the image, an undo with nothing left) is taken out again, and the log is rewritten.

**Resume** (``--resume``) replays the log on a fresh editor: a stroke whose id and paint equal the top of the
redo stack is that redo (so the redo stack survives a restart), any other stroke clears the redo stack as a
new stroke does; a stroke the replay refuses (one accepted but never solved before a crash, and refused now)
is dropped from the log with a warning.

``OUTDIR/studio.json`` keeps the session's settings (scene, resolution, caches, seed) for ``--resume``.
"""
from __future__ import annotations

import collections
import json
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import reference
from edit.editor import Editor
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import MODES, REACHES, EditSettings
from edit.strokes import Stroke
from matedit.core.errors import UserError
from matedit.core.imageio import atomic_write, json_safe, read_json, write_json
from matedit.core.provenance import provenance
from matedit.core.settings import need, need_finite, need_int

from ..edit_outputs import painted_delta_e, summed_timings, write_edit_outputs

__all__ = ["StudioConfig", "Change", "StudioState", "ActionLog", "stroke_item", "replay_model", "history_item",
           "write_log", "STUDIO_FILE", "LOG_FILE"]

#: The session's settings in ``OUTDIR``.
STUDIO_FILE = "studio.json"
#: The stroke log in ``OUTDIR``.
LOG_FILE = "strokes.json"
#: The version of ``studio.json``'s format.
_STUDIO_FORMAT = 1


@dataclass(frozen=True)
class StudioConfig:
    """The settings of one studio session (``matedit studio``'s options).

    Attributes
    ----------
    scene : Path
    outdir : Path
        Where the log autosaves and ``save`` writes (default ``out/studio_<scene stem>``, :meth:`default`).
    res : (int, int) or None
        Render ``(width, height)``; None: the scene's film (or, on resume, the session's).
    caches : int
        Radiance caches (0: direct light only, no indirect mode).
    seed, exposure : int, float
        :class:`edit.settings.EditSettings`' (``exposure``: the display exposure strokes default to).
    exact_undo : int
        Snapshots that keep the renderer's state (:class:`edit.editor.Editor`).
    refine : int
        Newton refinements of each stroke's solve on the rendered residual (default 0: one solve, the
        interactive path; each refinement costs a full render). Written into every stroke of the log, so
        that ``matedit edit --paint OUTDIR/strokes.json`` replays the same maps.
    resume : bool
        Continue the session in ``outdir`` (its log replayed), not start one.
    variant : str or None
        Mitsuba variant (None: ``$MATEDIT_VARIANT`` or the default).
    host, port, token :
        The server's address and access token (None: a random one, :mod:`matedit.app.studio.server`).
    """
    scene: Path
    outdir: Path
    res: tuple[int, int] | None = None
    caches: int = EditSettings.caches
    seed: int = 0
    exposure: float = 1.0
    exact_undo: int = 8
    refine: int = 0
    resume: bool = False
    variant: str | None = None
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None

    @staticmethod
    def default_outdir(scene) -> Path:
        """``out/studio_<scene stem>``."""
        return Path("out") / f"studio_{Path(scene).stem}"

    def validate(self) -> "StudioConfig":
        """Check every value and the ``OUTDIR`` rules (module docstring); returns ``self``.

        Raises
        ------
        UserError
            A missing scene; a bad resolution, cache count, seed, exposure or port; a non-empty ``OUTDIR``
            without ``resume``; with ``resume``, an ``OUTDIR`` without ``strokes.json`` and ``studio.json``,
            or whose ``studio.json`` is of another scene or resolution.
        """
        scene, outdir = Path(self.scene), Path(self.outdir)
        need(scene.is_file(), str(scene), "scene file not found", "check the path (scenes are in scenes/)")
        if self.res is not None:
            need(isinstance(self.res, tuple) and len(self.res) == 2
                 and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 16384 for v in self.res),
                 f"--res {self.res}", "must be two whole numbers from 1 to 16384", "use e.g. --res 256x256")
        need_int(self.caches, "--caches", 0, 10_000_000, "use e.g. --caches 12000 (0: direct light only)")
        need_int(self.seed, "--seed", 0, 2**63 - 1, "use e.g. --seed 0")
        need_finite(self.exposure, "--exposure", "use e.g. --exposure 1", lo=0, lo_open=True)
        need_int(self.exact_undo, "exact_undo", 0, 1 << 20, "keep e.g. 8 renderer states for exact undo")
        need_int(self.refine, "--refine", 0, 100, "use e.g. --refine 0 (the interactive path) or 2")
        need_int(self.port, "--port", 0, 65535, "use e.g. --port 8765 (0: a free one)")
        need(isinstance(self.host, str) and bool(self.host), f"--host {self.host!r}", "is not a host name",
             "use e.g. --host 127.0.0.1")
        need(self.token is None or (isinstance(self.token, str) and 8 <= len(self.token) <= 512
                                    and self.token.isascii() and self.token.isprintable() and " " not in self.token),
             "--token", "must be 8 to 512 printable ASCII characters without spaces",
             "leave it out for a random one")
        if outdir.exists() and not outdir.is_dir():
            raise UserError(outdir, "exists and is not a folder", "choose another -o OUTDIR")
        if outdir.resolve() == scene.resolve().parent:
            raise UserError(outdir, "is the input scene's folder (scene.xml could overwrite the input)",
                            "choose another -o OUTDIR")
        if not self.resume:
            if outdir.is_dir() and any(outdir.iterdir()):
                raise UserError(outdir, "the output folder is not empty",
                                f"pass --resume {outdir} to continue it, or choose another -o")
            return self
        for name in (LOG_FILE, STUDIO_FILE):
            need((outdir / name).is_file(), str(outdir / name), "not found: this folder holds no studio session",
                 "give --resume the OUTDIR of an earlier 'matedit studio', or start a new one with -o")
        saved = read_json(outdir / STUDIO_FILE)
        need(isinstance(saved, dict) and isinstance(saved.get("scene"), str)
             and isinstance(saved.get("resolution"), list) and len(saved["resolution"]) == 2,
             str(outdir / STUDIO_FILE), "is not a studio session file (scene, resolution, caches, seed)",
             "give --resume the OUTDIR of an earlier 'matedit studio'")
        if Path(saved["scene"]).resolve() != scene.resolve():
            raise UserError(outdir / STUDIO_FILE, f"is a session of the scene {saved['scene']}, not of {scene}",
                            f"resume it with 'matedit studio {saved['scene']} --resume {outdir}', or choose "
                            "another -o for this scene")
        if self.res is not None and tuple(saved["resolution"]) != tuple(self.res):
            w, h = saved["resolution"]
            raise UserError(outdir / STUDIO_FILE, f"the session is at {w}x{h}, --res asks for "
                            f"{self.res[0]}x{self.res[1]}", f"leave --res out (or pass --res {w}x{h}) to resume it")
        return self


@dataclass
class Change:
    """One visible state of the session: what a ``state`` frame carries (docs/studio.md)."""
    version: int
    reason: str
    stroke_id: str | None
    image: np.ndarray
    history: list[dict]
    redo: int
    warnings: list[str] = field(default_factory=list)
    edits: list[dict] = field(default_factory=list)
    delta_e: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    preview: str = "full"

    def header(self) -> dict:
        """The frame's fields (without the image)."""
        return {"version": self.version, "reason": self.reason, "stroke_id": self.stroke_id,
                "history": self.history, "redo": self.redo, "warnings": self.warnings, "edits": self.edits,
                "delta_e": self.delta_e, "timings": self.timings, "preview": self.preview}


def stroke_item(msg: dict, *, exposure: float, refine: int = 0) -> dict:
    """The log item (:mod:`edit.strokes`) of a parsed ``stroke`` message: its paint inline, its id.

    ``hardness`` goes into the paint only when the brush is soft, ``exposure`` unless both it and the
    session's ``exposure`` are 1 (the paint loaders' default, so that ``matedit edit --paint`` without
    ``--exposure`` reads the colours as they were chosen); a log of plain strokes stays plain stroke JSON.
    """
    brush = {"points": msg["points"], "radius": msg["radius"], "color": msg["color"]}
    if msg["hardness"] != 1.0:
        brush["hardness"] = msg["hardness"]
    if msg["exposure"] != 1.0 or exposure != 1.0:
        brush["exposure"] = msg["exposure"]
    item = {"id": msg["id"], "paint": [brush], "mode": msg["mode"], "reach": msg["reach"], "refine": refine}
    if msg.get("feather") is not None:
        item["feather"] = msg["feather"]
    if msg.get("source") is not None:
        item["source"] = msg["source"]
    return item


def hello_fields(scene, width: int, height: int, settings: EditSettings, names, has_indirect: bool,
                 outdir) -> dict:
    """The fields of a ready session's ``hello`` message (docs/studio.md), ``role`` left to the server: the one
    layout :class:`StudioState` and the test doubles send."""
    es = settings
    return {"scene": str(scene), "width": width, "height": height, "caches": es.caches if has_indirect else 0,
            "has_indirect": has_indirect, "objects": list(names),
            "modes": list(MODES) if has_indirect else ["direct"], "reaches": list(REACHES),
            "defaults": {"mode": es.mode, "reach": es.reach, "feather": es.feather, "exposure": es.exposure,
                         "verify_spp": es.verify_spp},
            "outdir": str(outdir), "phase": "ready"}


def write_log(path: Path, entries: list[dict]) -> None:
    """Write a stroke log (:mod:`edit.strokes` format) atomically, one entry a line."""
    text = '{"strokes": [\n' + ",\n".join(json.dumps(json_safe(e), allow_nan=False) for e in entries) + "\n]}\n"
    with atomic_write(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")


def replay_model(entries, stack=None, redo=None) -> tuple[list[dict], list[dict]]:
    """The strokes in effect and the redo stack (top last) after log ``entries`` (module docstring), from
    ``stack`` and ``redo`` (default: empty); items only, nothing solved."""
    stack, redo = list(stack or []), list(redo or [])
    for e in entries:
        if "undo" in e:
            n = min(int(e["undo"]), len(stack))
            for _ in range(n):
                redo.append(stack.pop())
        else:
            if redo and redo[-1] == e:
                redo.pop()
            else:
                redo.clear()
            stack.append(e)
    return stack, redo


def _stroke_of(item: dict) -> Stroke:
    """The :class:`edit.strokes.Stroke` of a log item (inline paint)."""
    return Stroke(paint=[dict(b) for b in item["paint"]], mode=item.get("mode"), reach=item.get("reach"),
                  feather=item.get("feather"), source=item.get("source"), where=f"stroke {item.get('id')}",
                  id=item.get("id"))


def history_item(item: dict, settings: EditSettings) -> dict:
    """A ``state`` frame's ``history`` entry of a log item: ``id``, ``label``, ``mode``, ``reach``."""
    s = _stroke_of(item).settings(settings)
    return {"id": item.get("id"), "label": _label(item), "mode": s["mode"], "reach": s["reach"]}


def _label(item: dict) -> str:
    b = item["paint"][0]
    return f"{b['color']} r{b['radius']:g}" + (f" +{len(item['paint']) - 1}" if len(item["paint"]) > 1 else "")


class ActionLog:
    """The autosaved stroke log of a session (module docstring): the applied actions' entries, then the
    accepted ones still waiting, rewritten atomically on every change.

    The owner keeps the truth (the strokes in effect and the redo stack, as log items) and passes it to
    :meth:`done` and :meth:`refused`; the log keeps a model of the state after every accepted action (what an
    ``undo`` or ``redo`` accepted now will find), recomputed from the truth whenever an action finishes.
    """

    def __init__(self, path: Path, *, exposure: float, refine: int = 0, applied=(), stack=(), redo=()):
        self.path = Path(path)
        self.exposure = exposure
        self.refine = refine
        self._applied: list[dict] = list(applied)
        self._pending: collections.deque = collections.deque()   # [kind, entry] (entry None: a no-op reset)
        self._model = (list(stack), list(redo))
        self._lock = threading.Lock()
        self.write()

    def entries(self) -> list[dict]:
        """Every entry of the file: applied, then accepted."""
        with self._lock:
            return self._entries()

    def _entries(self) -> list[dict]:
        return self._applied + [e for _, e in self._pending if e is not None]

    @property
    def applied(self) -> list[dict]:
        with self._lock:
            return list(self._applied)

    @property
    def waiting(self) -> int:
        """Accepted actions not yet applied."""
        with self._lock:
            return len(self._pending)

    def write(self) -> None:
        """The file, atomically: one entry a line (a long session's log stays small and quick to write)."""
        write_log(self.path, self._entries())

    def accept(self, msg: dict) -> None:
        """Log an action (``stroke``, ``undo``, ``redo``, ``reset``; a parsed message); thread-safe.

        Raises
        ------
        UserError
            ``undo`` with no stroke left, ``redo`` with nothing undone (counting the actions still waiting);
            nothing is logged then.
        """
        kind = msg["type"]
        with self._lock:
            stack, redo = self._model
            if kind == "stroke":
                entry = stroke_item(msg, exposure=self.exposure, refine=self.refine)
            elif kind == "undo":
                if not stack:
                    raise UserError("undo", "there is no stroke to undo", "paint a stroke first")
                entry = {"undo": 1}
            elif kind == "redo":
                if not redo:
                    raise UserError("redo", "there is no undone stroke to redo", "undo a stroke first")
                entry = dict(redo[-1])
            elif kind == "reset":
                entry = {"undo": len(stack)} if stack else None
            else:
                raise ValueError(f"accept: {kind!r} is not an action of the log")
            self._pending.append([kind, entry])
            try:
                self.write()
            except BaseException:
                self._pending.pop()                      # not in the file: not accepted
                raise
            if entry is not None:
                self._model = replay_model([entry], stack, redo)

    def head(self, kind: str) -> dict | None:
        """The oldest waiting action's entry (it must be a ``kind``)."""
        with self._lock:
            if not self._pending or self._pending[0][0] != kind:
                raise RuntimeError(f"apply({kind!r}) without a matching accept()")
            return self._pending[0][1]

    def done(self, entry: dict | None, stack, redo) -> None:
        """The oldest waiting action was applied as ``entry`` (None: it changed nothing); ``stack``, ``redo``:
        the truth now."""
        with self._lock:
            self._pending.popleft()
            if entry is not None:
                self._applied.append(entry)
            self._remodel(stack, redo)
            self.write()

    def refused(self, stack, redo) -> None:
        """The oldest waiting action was refused: out of the log."""
        with self._lock:
            self._pending.popleft()
            self._remodel(stack, redo)
            self.write()

    def _remodel(self, stack, redo) -> None:
        self._model = replay_model([e for _, e in self._pending if e is not None], stack, redo)


class StudioState:
    """The studio's editor (module docstring).

    Parameters
    ----------
    config : StudioConfig
    progress : callable, optional
        ``progress(phase, step, done, total, elapsed_s)`` during the cold start (phase ``cold``) and the
        replay of a resumed log (phase ``resume``, one step per logged action).
    """

    def __init__(self, config: StudioConfig, *, progress=None):
        config = config.validate()
        self.config = config
        self._progress = progress or (lambda *a: None)
        self._t0 = time.perf_counter()
        self.outdir = Path(config.outdir)
        saved = read_json(self.outdir / STUDIO_FILE) if config.resume else None
        caches = int(saved.get("caches", config.caches)) if saved else config.caches
        seed = int(saved.get("seed", config.seed)) if saved else config.seed
        exposure = float(saved.get("exposure", config.exposure)) if saved else config.exposure
        res = tuple(saved["resolution"]) if saved else config.res
        self.variant = reference.use_variant(config.variant)
        refine = int(saved.get("refine", config.refine)) if saved else config.refine
        self.edit_settings = EditSettings(caches=caches, seed=seed, exposure=exposure, refine=refine).validate()
        self.session = self._cold_start(res)
        self.editor = Editor(self.session, exact_undo=config.exact_undo)
        self.width, self.height = self.editor.size
        self.names: list[str] = list(self.session.names)
        self.has_indirect: bool = bool(self.session.has_indirect)
        self.version = 0
        self._before = self.editor.render().astype(np.float32)
        self._image = self._before
        self._quick = False                   # the image is a stroke's quick preview (refine() renders it full)
        self._items: list[dict] = []          # the applied strokes' log items, aligned with editor.history
        self._redo: list[dict] = []           # items redo can re-apply (top last)
        self.warnings: list[str] = []         # the replay's (a logged stroke it refused)
        self.outdir.mkdir(parents=True, exist_ok=True)
        self._settings = {"format": _STUDIO_FORMAT, "scene": str(config.scene),
                          "resolution": [self.width, self.height], "caches": caches, "seed": seed, "refine": refine,
                          "exposure": exposure, "saved": list(saved.get("saved", [])) if saved else []}
        write_json(self.outdir / STUDIO_FILE, self._settings)
        self._reason = "initial"
        applied = []
        if config.resume:
            applied = self._replay(read_json(self.outdir / LOG_FILE))
            self._reason = "resume"
        self.log = ActionLog(self.outdir / LOG_FILE, exposure=self.edit_settings.exposure,
                             refine=self.edit_settings.refine, applied=applied,
                             stack=self._items, redo=self._redo)

    # -- cold start and resume -----------------------------------------------------------------------

    def _cold_start(self, res) -> EditSession:
        """The session, reporting the cold start's steps (:attr:`edit.session.EditSession.COLD_STEPS`) as they
        start and end: ``done`` counts the steps ended, ``total`` the steps a cold start has (load, the
        renderer's, ready); a scene without caches skips some, so ``ready`` may come early."""
        cfg, t0, report = self.config, self._t0, self._progress
        total = len(EditSession.COLD_STEPS) + 2
        done = [0]

        def step(name, event, seconds):
            if event == "end":
                done[0] = total if name == "ready" else min(done[0] + 1, total - 1)
            report("cold", name, done[0], total, time.perf_counter() - t0)
        if res is None:
            film = reference.load_scene(cfg.scene).sensors()[0].film().crop_size()
            res = (int(film[0]), int(film[1]))
        return EditSession(cfg.scene, self.edit_settings, res=res, progress=step)

    def _replay(self, data) -> list[dict]:
        """Re-apply a resumed log's actions (module docstring); returns the entries applied."""
        items = data.get("strokes") if isinstance(data, dict) else None
        if not isinstance(items, list):
            raise UserError(self.outdir / LOG_FILE, "is not a stroke log", "give --resume a studio's OUTDIR")
        t0 = time.perf_counter()
        applied = []
        for i, e in enumerate(items):
            self._progress("resume", f"stroke {i + 1}/{len(items)}", i, len(items), time.perf_counter() - t0)
            if not isinstance(e, dict) or not ("undo" in e or "paint" in e):
                raise UserError(f"{self.outdir / LOG_FILE}: strokes[{i}]", "is neither a stroke nor an undo",
                                "give --resume a studio's OUTDIR (its log is written by the studio)")
            try:
                if "undo" in e:
                    n = e["undo"]
                    if not (isinstance(n, int) and 1 <= n <= len(self._items)):
                        raise UserError(f"strokes[{i}]", f"undo {n!r} with {len(self._items)} stroke(s) applied",
                                        "the entry is dropped")
                    self._undo(n)
                else:
                    redo = bool(self._redo) and self._redo[-1] == e
                    self._stroke(e)
                    if redo:
                        self._redo.pop()
                    else:
                        self._redo.clear()
                    self._items.append(e)
            except UserError as exc:
                self.warnings.append(f"{self.outdir / LOG_FILE}: strokes[{i}] dropped on resume: {exc}")
                continue
            applied.append(e)
        self._progress("resume", "done", len(items), len(items), time.perf_counter() - t0)
        self._image = self.editor.render().astype(np.float32)
        return applied

    # -- what the page shows -------------------------------------------------------------------------

    def hello(self) -> dict:
        """The ``hello`` message's fields, ``role`` left to the server."""
        return hello_fields(self.config.scene, self.width, self.height, self.edit_settings, self.names,
                            self.has_indirect, self.outdir)

    def before(self) -> np.ndarray:
        """The render before any stroke (HxWx3 float32 linear)."""
        return self._before

    def current(self) -> Change:
        """The state now, as a ``state`` frame carries it (reason ``initial``, or ``resume`` after a replay)."""
        return self._change(self._reason, None, warnings=list(self.warnings))

    def _change(self, reason, stroke_id, **fields) -> Change:
        return Change(version=self.version, reason=reason, stroke_id=stroke_id, image=self._image,
                      history=[history_item(it, self.edit_settings) for it in self._items],
                      redo=len(self._redo), **fields)

    # -- the log -------------------------------------------------------------------------------------

    def accept(self, msg: dict) -> None:
        """Write an action (``stroke``, ``undo``, ``redo``, ``reset``; a parsed message) to the log before it
        is solved (:meth:`ActionLog.accept`). Thread-safe; :meth:`apply` must then be called with the same
        messages in the same order."""
        self.log.accept(msg)

    def apply(self, msg: dict) -> Change:
        """Solve the oldest accepted action (``msg``, as given to :meth:`accept`) and return the new state.

        Raises
        ------
        UserError
            The solve refuses it (a stroke outside the image or on the background, a paint the loader refuses,
            an undo with nothing left ...): the state is as before, the action is taken out of the log.
        """
        kind = msg["type"]
        entry = self.log.head(kind)
        t0 = time.perf_counter()
        try:
            fields, stroke_id, entry = self._solve(kind, msg, entry)
        except BaseException:                 # refused (UserError) or failed: out of the log, state as before
            self.log.refused(self._items, self._redo)
            raise
        after = fields.pop("after", None)
        self._quick = after is not None
        self._image = (after if self._quick else self.editor.render()).astype(np.float32)
        self.version += 1
        self.log.done(entry, self._items, self._redo)
        fields.setdefault("timings", {})["total_s"] = time.perf_counter() - t0
        return self._change(kind, stroke_id, preview="quick" if self._quick else "full", **fields)

    def refine(self) -> Change | None:
        """After a stroke shown with the quick preview (:meth:`edit.editor.Editor.apply` with
        ``full_preview=False``: the same maps, the indirect light of the state before the stroke re-shaded),
        the full render of the same edit, as a change of its own (reason ``refine``); None when the image is
        already the full one. The server calls it when no other action waits."""
        if not self._quick:
            self.editor.prepare()           # after an undo: the lumitexel state the next stroke needs
            return None
        t0 = time.perf_counter()
        self._image = self.editor.render().astype(np.float32)
        self._quick = False
        self.version += 1
        last = self._items[-1].get("id") if self._items else None
        return self._change("refine", last, timings={"render_s": time.perf_counter() - t0,
                                                      "total_s": time.perf_counter() - t0})

    def _stroke(self, item: dict):
        """Solve a stroke; with radiance caches shown first by the quick preview (:meth:`refine` follows). The
        result's own images are dropped (the studio keeps the image it shows; undo the editor's snapshots), so
        a long session holds no image per stroke."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = self.editor.apply(_stroke_of(item), full_preview=not self.has_indirect)
        after = result.after if self.has_indirect else None
        result.before = result.after = None
        return result, after

    def _solve(self, kind, msg, entry):
        """Do one action on the editor; returns (Change fields, stroke id, the log entry it turned out to be);
        the fields of a stroke shown by the quick preview carry its image as ``after``."""
        if kind == "stroke":
            result, after = self._stroke(entry)
            self._items.append(entry)
            self._redo.clear()
            return {**self._result_fields(result), "after": after}, msg["id"], entry
        if kind == "undo":
            if not self._items:
                raise UserError("undo", "there is no stroke to undo", "paint a stroke first")
            self._undo(1)
            return {}, None, {"undo": 1}
        if kind == "redo":
            if not self._redo:
                raise UserError("redo", "there is no undone stroke to redo", "undo a stroke first")
            item = self._redo[-1]
            result, after = self._stroke(item)
            self._redo.pop()
            self._items.append(item)
            return {**self._result_fields(result), "after": after}, item.get("id"), item
        n = len(self._items)                                     # reset
        if n:
            self._undo(n, reset=True)
        return {}, None, ({"undo": n} if n else None)

    def _undo(self, n: int, *, reset: bool = False) -> None:
        if reset:
            self.editor.reset()
        else:
            self.editor.undo(n)
        for _ in range(n):
            self._redo.append(self._items.pop())

    def _result_fields(self, result) -> dict:
        return {"warnings": list(result.warnings),
                "edits": [{"object": e.name, "mode": e.mode, "option": e.option, "alpha": e.alpha,
                           "clamped_fraction": e.clamped_fraction,
                           "residual_delta_e_median": result.painted_delta_e.get(e.name),
                           **({"medium": e.info["medium"]["after"]} if e.mode == "translucent" else {})}
                          for e in result.edits],
                "delta_e": dict(result.painted_delta_e),
                "timings": {"solve_s": float(result.timings.get("edit_s", 0.0))}}

    # -- verify and save -----------------------------------------------------------------------------

    def _paint(self):
        if not self._items:
            raise UserError("studio", "there is no stroke in the edit", "paint a stroke first")
        return self.editor.paint()

    def _full(self) -> np.ndarray:
        """The full render of the edit now (the image shown, unless that is a quick preview)."""
        return self.editor.render().astype(np.float32) if self._quick else self._image

    def verify_inputs(self, folder: Path) -> dict:
        """Write the edited scene into ``folder`` and return what a verify job needs (docs/studio.md).

        Raises
        ------
        UserError
            With no stroke applied.
        """
        paint = self._paint()
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        s = self.session
        maps = {s.names[o]: m for o, m in s.maps.items()}
        shapes = {s.names[o]: s.scene_data.shapes[o] for o in s.maps}
        scene = write_edited_scene(s.description, maps, shapes, folder,
                                   media={s.names[o]: m for o, m in s.media.items()})
        return {"scene": Path(scene), "paint": paint, "before": self._before, "after": self._full(),
                "version": self.version, "res": (self.width, self.height), "exposure": self.edit_settings.exposure,
                "object_ids": s.object_id_image(), "edited": list(s.maps) + list(s.media)}

    def save(self) -> list[str]:
        """Write ``OUTDIR`` as ``matedit edit`` does (:func:`matedit.app.edit_outputs.write_edit_outputs`),
        plus the stroke log; returns the names of the files written. Files an earlier save wrote that this
        one does not (``studio.json`` lists them) are removed, so ``OUTDIR`` holds one edit.

        Raises
        ------
        UserError
            With no stroke applied.
        """
        paint = self._paint()
        s, es = self.session, self.edit_settings
        after = self._full()
        kept = self.editor.history
        meta = {
            "scene": str(self.config.scene), "paint": str(self.outdir / LOG_FILE), "paint_base": None,
            "paint_pixels": paint.pixel_count, "resolution": [self.width, self.height], **es.asdict(),
            "source": None,
            "edits": [e.__dict__ for h in kept for e in h.result.edits],
            "warnings": [n for h in kept for n in h.result.warnings],
            "approx_painted_delta_e_median": painted_delta_e(after, paint, s, es.exposure),
            "timings": summed_timings([h.result.timings for h in kept]),
            "strokes": [{"entry": i, **({"undo": e["undo"]} if "undo" in e else
                                        {"id": e.get("id"), "paint": _label(e), **_stroke_of(e).settings(es)})}
                        for i, e in enumerate(self.log.applied)],
            "final": {"strokes": [it.get("id") for it in self._items], "edited_objects": [s.names[o] for o in s.maps],
                      "maps": {s.names[o]: {"kind": m.kind, "alpha": m.alpha} for o, m in s.maps.items()}},
            "renderer_timings": s.renderer.timings(), "provenance": provenance(self.variant),
            "studio": {"version": self.version, "redo": len(self._redo)},
        }
        log = self.log.entries()

        def extra(staging: Path) -> None:
            write_log(staging / LOG_FILE, log)
        names = write_edit_outputs(self.outdir, s, self._before, after, meta, extra=extra)
        # the files an earlier save wrote and this one does not (the map of an object no longer edited)
        for old in set(self._settings["saved"]) - set(names) - {LOG_FILE, STUDIO_FILE}:
            if "/" not in old and not old.startswith("."):
                (self.outdir / old).unlink(missing_ok=True)
        self._settings["saved"] = names
        write_json(self.outdir / STUDIO_FILE, self._settings)
        return names

