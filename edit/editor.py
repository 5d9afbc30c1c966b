"""The editor a studio holds warm: strokes applied in order on one session, undo, and replayable logs.

Nguyen et al. 2013 edit interactively: every stroke is solved on top of the BRDFs the strokes before it
left, and the preview follows. :class:`Editor` wraps one :class:`edit.session.EditSession` (the warm
renderer) and keeps the strokes applied (:attr:`Editor.history`):

- :meth:`Editor.apply` solves a stroke (:class:`edit.strokes.Stroke` or a :class:`edit.paint.Paint`) with
  its own mode, reach, feather and source; the session's current maps are the base of its solve.
- :meth:`Editor.undo` drops the last strokes and returns the **exact** earlier maps: before each stroke the
  editor snapshots the session's maps (copies of each :class:`edit.results.ObjectMap`) and the translucent
  objects' media (:attr:`edit.session.EditSession.media`: immutable values, the exact albedo and sigma_t a
  stroke on a translucent object changed, :mod:`edit.translucent`) and writes them back
  (:meth:`edit.session.EditSession.restore`: objects that had a map get it again, objects that had none
  their unedited BRDF, :meth:`edit.maps.SurfaceMaps.restore`). The renderer's point sets then hold the same
  values as before the stroke.
- The image after an undo equals the earlier one too. The renderer's bounce iteration is warm-started from
  the previous solution (:mod:`approx.prc`), so re-rendering the same maps from another starting point
  agrees only within the iteration's tolerance; the editor therefore also keeps, with each snapshot, the
  renderer's cached images of that moment (references, not copies: direct radiance and splatted indirect
  light, a few full-resolution arrays) and puts them back with the maps, so the image after an undo is the
  earlier image, bit for bit, and costs nothing. Only the last ``exact_undo`` snapshots keep them; an undo
  further back re-renders the restored maps (exact maps; the image within the bounce iteration's tolerance).
  The lumitexel states behind those images (every cache's lumitexels: most of a snapshot's memory at
  production cache counts) are kept only by the last ``full_states`` snapshots (default 0) and by the state
  the editor began in; a restored snapshot without them re-shades and iterates them when something needs
  them next (the next stroke's render, or :meth:`prepare` in idle time).
- :meth:`Editor.run_log` applies a :class:`edit.strokes.StrokeLog` (strokes and undos in order), checked
  whole and with every paint loaded before the first solve; it starts from the state the editor began in
  (renderer state included), so the same log gives the same maps bit for bit, run once or again on the same
  editor. A failure during a solve restores the state before the log.

The renderer's material-dependent state is taken and put back through its public
``material_state`` / ``restore_material_state`` (:class:`approx.pipeline.ApproxRenderer`,
:class:`approx.prc.PRCRenderer`), through the session's (:meth:`edit.session.EditSession.material_state`,
which adds its own translucent light).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from approx.prc import LUMITEXEL_STATE_KEYS
from matedit.core.errors import UserError
from matedit.core.settings import need_int

from .paint import Paint
from .results import EditResult, ObjectMap
from .session import EditSession
from .strokes import Stroke, StrokeLog, Undo, load_log, undo_error, union_paint

__all__ = ["Editor", "AppliedStroke"]

@dataclass
class _Snapshot:
    """The session's maps (copies), media and, optionally, the renderer's cached state, at one moment."""
    maps: dict
    render: dict | None
    media: dict = field(default_factory=dict)


@dataclass
class AppliedStroke:
    """A stroke in :attr:`Editor.history`: the stroke, its loaded paint, what its solve did (its
    :class:`~edit.results.EditResult` without the ``before``/``after`` images, which :meth:`Editor.apply`
    returned), and the state before it (what :meth:`Editor.undo` returns to)."""
    stroke: Stroke
    paint: Paint
    result: EditResult
    before: _Snapshot = field(repr=False)


class Editor:
    """Strokes, undo and logs on one warm :class:`~edit.session.EditSession` (module docstring).

    Parameters
    ----------
    session : EditSession
        The open scene; its maps when the editor is made are the state :meth:`reset` returns to.
    exact_undo : int
        How many of the latest snapshots keep the renderer's cached images (the render after an undo to
        them is the earlier render, bit for bit; further back the restored maps are re-rendered). Default 16.
    full_states : int
        How many of the latest snapshots also keep the renderer's lumitexel states (at most ``exact_undo``;
        an undo to them costs nothing later either). Default 0: each costs the memory of every cache's
        lumitexels.
    source : str, optional
        Default ``source`` of indirect strokes without one.

    Examples
    --------
    >>> editor = Editor(EditSession("scenes/cornell.xml", res=(128, 128)))          # doctest: +SKIP
    >>> r1 = editor.apply(Stroke(Path("a.json"), reach="object"))                   # doctest: +SKIP
    >>> r2 = editor.apply(Stroke(Path("b.png"), mode="direct"))                     # doctest: +SKIP
    >>> maps = editor.undo()          # the maps after r1, exactly                  # doctest: +SKIP
    >>> image = editor.render()       # r1.after, exactly                           # doctest: +SKIP
    """

    def __init__(self, session: EditSession, *, exact_undo: int = 16, full_states: int = 0, source=None):
        need_int(exact_undo, "exact_undo", 0, 1 << 20, "keep e.g. 16 renderer states for exact undo (0: none)")
        need_int(full_states, "full_states", 0, 1 << 20, "keep e.g. 0 or 1 lumitexel states")
        self.session = session
        self.exact_undo = exact_undo
        self.full_states = min(full_states, exact_undo)
        self.source = source
        self._history: list[AppliedStroke] = []
        self._copies: dict[int, ObjectMap] = {}        # the last snapshot's map copies (shared when unchanged)
        self._start = self._snapshot(render=True)      # the state reset() and run_log() start from

    # -- the state now -------------------------------------------------------------------------------

    @property
    def history(self) -> list[AppliedStroke]:
        """The strokes applied, oldest first (a copy of the list)."""
        return list(self._history)

    @property
    def strokes(self) -> list[Stroke]:
        """The strokes applied, oldest first."""
        return [h.stroke for h in self._history]

    @property
    def maps(self) -> dict[int, ObjectMap]:
        """The edited objects' maps now, by object id (copies)."""
        return {o: m.copy() for o, m in self.session.maps.items()}

    @property
    def media(self) -> dict:
        """The edited translucent objects' media now, by object id
        (:class:`approx.translucent_medium.TranslucentMedium`, immutable)."""
        return dict(self.session.media)

    @property
    def size(self) -> tuple[int, int]:
        """The render's ``(width, height)``: the size every paint must have."""
        gb = self.session.gbuffer
        return gb.width, gb.height

    def render(self) -> np.ndarray:
        """The current image (HxWx3 linear radiance, :meth:`edit.session.EditSession.render`)."""
        return self.session.render()

    def paint(self) -> Paint:
        """The paint of the strokes applied, later over earlier (:func:`edit.strokes.union_paint`): what the
        edit as a whole is checked against.

        Raises
        ------
        UserError
            With no stroke applied.
        """
        return union_paint([h.paint for h in self._history], source=f"{len(self._history)} stroke(s)")

    # -- strokes -------------------------------------------------------------------------------------

    def load(self, stroke) -> Stroke:
        """``stroke`` (a :class:`~edit.strokes.Stroke`, a :class:`~edit.paint.Paint`, or a paint file) with
        its paint loaded at the render size and its settings checked against the session.

        Raises
        ------
        UserError
            A paint :meth:`edit.strokes.Stroke.load` refuses; an indirect stroke without radiance caches; a
            source that is no object of the scene.
        """
        if not isinstance(stroke, Stroke):
            stroke = StrokeLog.single(stroke).entries[0]
        w, h = self.size
        es = self.session.edit_settings
        paint = stroke.load(w, h, exposure=es.exposure, alpha_threshold=es.paint_alpha_threshold)
        stroke.check_mode(es, has_indirect=self.session.has_indirect)
        src = stroke.settings(es, self.source)["source"]
        if isinstance(src, str) and src not in self.session.names:
            raise UserError(f"{stroke.where}.source", f"no object '{src}' in the scene",
                            f"use one of {', '.join(self.session.names)}")
        return replace(stroke, paint=paint, base=None)

    def apply(self, stroke, *, full_preview: bool = True) -> EditResult:
        """Solve one stroke on top of the strokes before it and render the preview.

        Parameters
        ----------
        stroke : Stroke, Paint, str or Path
            Its ``mode``, ``reach``, ``feather`` and ``source`` (None: the session's defaults, and the
            editor's ``source``) go to :meth:`edit.session.EditSession.apply_paint`.
        full_preview : bool
            True (default): the preview is the full render; False: the session's quick preview (new direct
            light plus the indirect light of the state before the stroke, re-shaded with the new BRDF,
            :meth:`edit.session.EditSession.quick_render`), what an interactive tool shows first. The
            maps are the same either way; :meth:`render` gives the full image afterwards (and the next
            stroke's snapshot renders it if nobody asked).

        Returns
        -------
        EditResult
            The session's (``before``: the image before this stroke, ``after``: with it).

        Raises
        ------
        UserError
            As :meth:`load` and :meth:`edit.session.EditSession.apply_paint`; the state is then as before.
        """
        return self._apply(self.load(stroke), full_preview=full_preview)

    def _apply(self, stroke: Stroke, *, full_preview: bool = True) -> EditResult:
        before = self._snapshot(render=self.exact_undo > 0, lumitexels=self.full_states > 0)
        s = stroke.settings(self.session.edit_settings, self.source)
        try:
            result = self.session.apply_paint(stroke.paint, mode=s["mode"], reach=s["reach"], feather=s["feather"],
                                              source=s["source"], refine=s["refine"], full_preview=full_preview)
        except BaseException:
            self._restore(before)
            raise
        # The history keeps what the solve did (edits, warnings, timings), not its images, and the paint in
        # float32: a long session would otherwise hold several full-size float64 images per stroke.
        kept = stroke.paint.compact()
        self._history.append(AppliedStroke(replace(stroke, paint=kept), kept, replace(result, before=None, after=None),
                                           before))
        for h in self._history[:-self.exact_undo or None]:     # only the latest keep a renderer state
            h.before.render = None
        if len(self._history) > self.full_states:              # ... and fewer its lumitexel states
            h = self._history[-self.full_states - 1]
            if h.before.render is not None and self.full_states > 0:
                h.before.render = _light(h.before.render)
        return result

    def prepare(self) -> None:
        """Compute now what a restored snapshot left out (module docstring: the lumitexel states and the
        pyramid the next stroke's quick preview splats), so that the next stroke does not wait for it; a
        no-op when nothing is missing. For idle time (the studio calls it when no action waits)."""
        if self.session.has_indirect:
            self.session.indirect_handles()

    def undo(self, count: int = 1) -> dict[int, ObjectMap]:
        """Drop the last ``count`` strokes: the maps (and, within ``exact_undo``, the render) return exactly
        to what they were before them. Returns the maps now (:attr:`maps`).

        Raises
        ------
        UserError
            ``count`` not a whole number >= 1, or more than the strokes applied.
        """
        if not (isinstance(count, int) and not isinstance(count, bool) and count >= 1):
            raise UserError(f"undo {count!r}", "the number of strokes to undo must be a whole number >= 1",
                            "undo 1 to drop the last stroke")
        if count > len(self._history):
            raise undo_error(f"undo {count}", count, len(self._history))
        target = self._history[-count].before
        del self._history[-count:]
        self._restore(target)
        return self.maps

    def reset(self) -> None:
        """Undo every stroke: back to the state the editor began in (renderer state included)."""
        self._history.clear()
        self._restore(self._start)

    def run_log(self, log, progress=None, *, append: bool = False) -> list[EditResult]:
        """Apply a stroke log: its strokes and undos in order.

        Parameters
        ----------
        log : StrokeLog, str or Path
            A log, or a file :func:`edit.strokes.load_log` reads (a log, or a single paint).
        progress : callable, optional
            ``progress(index, entry, result, seconds)`` after each entry (``entry`` with its paint loaded,
            ``result`` None for an undo, ``seconds`` the entry's wall time).
        append : bool
            False (default): start from the state the editor began in (:meth:`reset`), so the result depends
            on the log alone; True: on top of the strokes applied (the log's undos may drop them).

        Returns
        -------
        list of EditResult
            One per stroke entry, in order (undone strokes included).

        Raises
        ------
        UserError
            Found before any solve: a bad entry, an undo past the first stroke, a log without a stroke, a
            paint that does not load or has the wrong size, an indirect stroke without radiance caches.
            Found during a solve (as :meth:`apply`): the editor returns to the state before the log.
        """
        if not isinstance(log, StrokeLog):
            log = load_log(log)
        log.check(applied=len(self._history) if append else 0)
        loaded = [e if isinstance(e, Undo) else self.load(e) for e in log.entries]   # every paint, before solving
        saved, state = list(self._history), self._snapshot(render=True)
        results = []
        try:
            if not append:
                self.reset()
            for i, entry in enumerate(loaded):
                t0 = time.perf_counter()
                if isinstance(entry, Undo):
                    self.undo(entry.count)
                    result = None
                else:
                    result = self._apply(entry)
                    results.append(result)
                if progress is not None:
                    progress(i, entry, result, time.perf_counter() - t0)
        except BaseException:
            self._history = saved
            self._restore(state)
            raise
        return results

    # -- snapshots -----------------------------------------------------------------------------------

    def _snapshot(self, *, render: bool, lumitexels: bool = True) -> _Snapshot:
        """The maps now and (``render``) the renderer's state of their render (rendered first if needed; with
        ``lumitexels``, its lumitexel states too).

        A map equal to the one the previous snapshot copied is shared with it, not copied again: a stroke
        changes one or two objects, so a long session keeps one copy per change, not one per object per
        stroke (snapshots are never written to)."""
        if render:
            self.session.render()
        previous = self._copies
        maps = {o: previous[o] if o in previous and _same_map(previous[o], m) else m.copy()
                for o, m in self.session.maps.items()}
        self._copies = maps
        return _Snapshot(maps, self.session.material_state(lumitexels=lumitexels) if render else None,
                         dict(self.session.media))

    def _restore(self, snap: _Snapshot) -> None:
        self.session.restore(snap.maps, snap.media)
        if snap.render is not None:
            self.session.restore_material_state(snap.render)


def _light(state: dict) -> dict:
    """A renderer state (``material_state()``) without its lumitexel states (``lumitexels=False``'s)."""
    return {k: v for k, v in state.items() if k not in LUMITEXEL_STATE_KEYS}


def _same_map(a: ObjectMap, b: ObjectMap) -> bool:
    """Whether two maps hold the same values (kind, kd, ks, exponent and mesh)."""
    return (a.kind == b.kind and a.mesh is b.mesh and np.array_equal(a.kd, b.kd) and np.array_equal(a.ks, b.ks)
            and np.array_equal(a.alpha_map, b.alpha_map))
