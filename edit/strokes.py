"""The stroke log: an edit as an ordered list of strokes, each with its own paint, mode and reach, and undos.

Nguyen et al. 2013 edit by painting: a user paints a stroke, looks at the re-rendered preview, paints the
next one on top of it, takes one back. A :class:`StrokeLog` is that sequence written down, so that an
edit can be replayed (``matedit edit --paint LOG.json``) and driven by a studio (:class:`edit.editor.Editor`):
each stroke is solved on top of the result of the ones before it (the session's current maps are the
base of its solve), and ``{"undo": N}`` drops the last ``N`` strokes, returning the exact earlier maps.

The log format (JSON)::

    {"strokes": [
        {"paint": "cornell_floor_soft_dot.png", "mode": "direct", "reach": "local", "feather": 4,
         "alpha_threshold": 0.5, "base": null},
        {"paint": [{"points": [[60, 110]], "radius": 6, "color": "#9b5453"}], "mode": "indirect",
         "source": "left_wall"},
        {"undo": 1}
    ]}

Each item of ``strokes`` is either a **stroke** -- ``paint`` (required: a paint file, relative to the log's
folder, in any format :func:`edit.paint.load_paint` reads, or an inline stroke list in the stroke-JSON
format, ``[{"points": ..., "radius": ..., "color": ...}, ...]``, or one such stroke) and the optional
``mode`` (:data:`edit.settings.MODES`), ``reach`` (:data:`edit.settings.REACHES`), ``feather`` (pixels,
``>= 0``), ``source`` (indirect mode: the object to edit), ``alpha_threshold`` (an RGBA paint's, in
``(0, 1]``), ``base`` (the render an image paint was painted on, relative to the log), ``refine`` (the
solve's Newton refinements, 0-100; the studio writes 0, its interactive path) and ``id`` (a label, the
studio's stroke id) -- or an **undo**, ``{"undo": N}`` with a whole ``N >= 1``. A field left out (or
``null``) takes the default of whoever runs the log: the session's :class:`edit.settings.EditSettings` for
``mode``, ``reach``, ``feather`` and ``refine``,
``matedit edit``'s ``--source``, ``--alpha-threshold`` and ``--base`` for the others.

**Log or paint?** A JSON file is a log when it is an object whose ``strokes`` is a list and every item of
that list is an object with a ``paint`` or an ``undo`` key (:func:`is_log`). A stroke JSON -- a list of
brush strokes, or ``{"strokes": [...]}`` whose items have ``points`` -- is a single paint, and a single
paint file of any format is accepted wherever a log is (:func:`load_log`: a log of one stroke).

A log is checked whole before anything is solved (:meth:`StrokeLog.check`): every field's value, at least
one stroke, and every undo against the strokes before it, so that a bad log is refused before the renderer
starts and never leaves an edit half-done. Every problem is a :class:`~matedit.core.errors.UserError`
naming the log, the item (``strokes[2]``) and the field.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from approx.settings import PRCSettings
from matedit.core.errors import UserError
from matedit.core.imageio import read_json

from .paint import Paint, finite_number, load_paint, paint_from_arrays, paint_from_strokes
from .settings import MODES, REACHES, EditSettings

__all__ = ["Stroke", "Undo", "StrokeLog", "is_log", "load_log", "union_paint"]

#: The fields of a stroke item of a log (``paint`` required).
STROKE_FIELDS = ("paint", "mode", "reach", "feather", "source", "alpha_threshold", "base", "refine", "id")

_EXAMPLE = '{"strokes": [{"paint": "dot.png", "mode": "direct", "reach": "local"}, {"undo": 1}]}'


@dataclass(frozen=True)
class Stroke:
    """One stroke of a log: what is painted and how it is solved (module docstring).

    Attributes
    ----------
    paint : Path, list or edit.paint.Paint
        A paint file, an inline stroke list (the stroke-JSON format), or a loaded :class:`~edit.paint.Paint`.
    mode, reach : str or None
        One of :data:`edit.settings.MODES` / :data:`edit.settings.REACHES`; None: the session's default.
    feather : float or None
        ``local`` reach: the fall-off width in pixels; None: the session's default.
    source : str or None
        Indirect mode: the one object to edit; None: every surface lighting the paint.
    alpha_threshold : float or None
        RGBA paint image: alpha at or above which a pixel is painted; None: the loader's default.
    base : Path or None
        The render an image paint was painted on (:func:`edit.paint.paint_on_base`).
    refine : int or None
        Newton refinements of the stroke's solve on the rendered residual (:meth:`edit.session.EditSession.
        apply_paint`); None: the session's default. The studio solves with 0 (the interactive path) and
        writes it, so that ``matedit edit --paint`` replays the same maps.
    id : str or None
        A label of the stroke's own (the studio's stroke id), kept through the log; the solve ignores it.
    where : str
        How messages name the stroke (``log.json: strokes[2]``).
    """
    paint: object
    mode: str | None = None
    reach: str | None = None
    feather: float | None = None
    source: str | None = None
    alpha_threshold: float | None = None
    base: Path | None = None
    where: str = "stroke"
    id: str | None = None
    refine: int | None = None

    def __post_init__(self):
        w = self.where
        if not isinstance(self.paint, (Path, list, dict, Paint)):
            raise UserError(f"{w}.paint", f"{self.paint!r} is not a paint",
                            "give a paint file (relative to the log) or an inline stroke list "
                            '[{"points": [[x, y]], "radius": 8, "color": "#cc2010"}]')
        if self.mode is not None and self.mode not in MODES:
            raise UserError(f"{w}.mode", f"unknown mode {self.mode!r}", f"use one of {', '.join(MODES)}")
        if self.reach is not None and self.reach not in REACHES:
            raise UserError(f"{w}.reach", f"unknown reach {self.reach!r}", f"use one of {', '.join(REACHES)}")
        if self.feather is not None and not _number(self.feather, lo=0.0):
            raise UserError(f"{w}.feather", f"{self.feather!r} is not a number >= 0",
                            "give the fall-off width in pixels, e.g. 4")
        if self.alpha_threshold is not None and not (_number(self.alpha_threshold, lo=0.0)
                                                     and 0.0 < self.alpha_threshold <= 1.0):
            raise UserError(f"{w}.alpha_threshold", f"{self.alpha_threshold!r} is not in (0, 1]",
                            "give the alpha at or above which a paint image's pixel is painted, e.g. 0.5")
        if self.source is not None and not (isinstance(self.source, int) and not isinstance(self.source, bool)
                                            or isinstance(self.source, str) and self.source.isprintable()):
            raise UserError(f"{w}.source", f"{self.source!r} is not an object name (printable text)",
                            "give the shape's id")
        if self.refine is not None and not (isinstance(self.refine, int) and not isinstance(self.refine, bool)
                                            and 0 <= self.refine <= 100):
            raise UserError(f"{w}.refine", f"{self.refine!r} is not a whole number from 0 to 100",
                            "give the Newton refinements of the stroke's solve, e.g. 0 (interactive) or 2")
        if self.id is not None and not (isinstance(self.id, str) and self.id.isprintable()):
            raise UserError(f"{w}.id", f"{self.id!r} is not a string of printable characters",
                            "give the stroke's label as a string, or drop 'id'")
        if self.base is not None and not (isinstance(self.paint, Path) and self.paint.suffix.lower() != ".json"):
            raise UserError(f"{w}.base", "'base' is for a paint image painted on that render; this stroke's "
                            "paint is a stroke list, which gives its colours itself", "drop 'base'")

    @property
    def label(self) -> str:
        """The paint's name in messages and sidecars (its file, its source, or the stroke for inline paint)."""
        if isinstance(self.paint, Paint):
            return self.paint.source
        return str(self.paint) if isinstance(self.paint, Path) else f"{self.where}.paint"

    def load(self, width: int, height: int, *, exposure: float = 1.0,
             alpha_threshold: float = EditSettings.paint_alpha_threshold, base=None) -> Paint:
        """The stroke's :class:`~edit.paint.Paint` at ``width x height`` (``alpha_threshold`` and ``base``:
        the defaults for a stroke without its own; ``base`` applies to image paints only).

        Raises
        ------
        UserError
            Whatever :func:`edit.paint.load_paint` refuses (a missing file, a wrong size ...), named by the
            stroke and the file; a paint file that is itself a log.
        """
        if isinstance(self.paint, Paint):
            if self.paint.shape != (height, width):
                raise UserError(f"{self.where} ({self.paint.source})", f"the paint is {self.paint.shape[1]}x"
                                f"{self.paint.shape[0]}, the render is {width}x{height}", f"paint at {width}x{height}")
            return self.paint
        try:
            if not isinstance(self.paint, Path):
                return paint_from_strokes(self.paint, width, height, source=self.label, exposure=exposure)
            if self.paint.suffix.lower() == ".json":
                if self.paint.is_file() and is_log(read_json(self.paint)):
                    raise UserError(self.paint, "a stroke's paint is itself a stroke log",
                                    "give a single paint (stroke JSON or PNG), or merge the logs")
                return load_paint(self.paint, width=width, height=height, exposure=exposure)
            threshold = alpha_threshold if self.alpha_threshold is None else self.alpha_threshold
            return load_paint(self.paint, width=width, height=height, exposure=exposure, alpha_threshold=threshold,
                              base=self.base if self.base is not None else base)
        except UserError as exc:
            if exc.where.startswith(self.where):
                raise
            raise UserError(f"{self.where} ({exc.where})", exc.problem, exc.fix) from None

    def check_mode(self, defaults: EditSettings, *, has_indirect: bool) -> None:
        """Refuse an indirect stroke (its own mode, else ``defaults.mode``) without radiance caches, naming the
        stroke's field, or ``--mode`` when the mode is the default's."""
        if self.settings(defaults)["mode"] == "indirect" and not has_indirect:
            where = f"{self.where}.mode" if self.mode else f"--mode {defaults.mode}"
            raise UserError(where, "the indirect edit needs the PRC indirect light (caches > 0)",
                            f"run with --caches N (e.g. {PRCSettings.caches}) or use mode direct")

    def settings(self, defaults: EditSettings | None = None, source=None) -> dict:
        """``mode``, ``reach``, ``feather``, ``source``, ``refine`` as the solve uses them: the stroke's own,
        else ``defaults``' (an :class:`~edit.settings.EditSettings`) and ``source``."""
        d = defaults or EditSettings()
        return {"mode": self.mode or d.mode, "reach": self.reach or d.reach,
                "feather": float(d.feather if self.feather is None else self.feather),
                "source": source if self.source is None else self.source,
                "refine": d.refine if self.refine is None else self.refine}


@dataclass(frozen=True)
class Undo:
    """``{"undo": count}``: drop the last ``count`` strokes (module docstring)."""
    count: int = 1
    where: str = "undo"

    def __post_init__(self):
        if not (isinstance(self.count, int) and not isinstance(self.count, bool) and self.count >= 1):
            raise UserError(f"{self.where}.undo", f"{self.count!r} is not a whole number >= 1",
                            'write {"undo": 1} to drop the last stroke')


def undo_error(where: str, count: int, available: int) -> UserError:
    """The one message of an undo past the first stroke (the log's and :meth:`edit.editor.Editor.undo`'s)."""
    return UserError(where, f"undo {count}: only {available} stroke(s) to undo",
                     f"undo at most {available}" + (" (or drop the undo)" if available == 0 else
                                                    ", or remove the undo or strokes before it"))


@dataclass(frozen=True)
class StrokeLog:
    """An ordered list of :class:`Stroke` and :class:`Undo` entries (module docstring).

    Attributes
    ----------
    entries : tuple of Stroke or Undo
    source : str
        The log's file (or ``"<log>"``), for messages.
    single_paint : bool
        A single paint read as a log of one stroke (:meth:`single`), not a log file.
    """
    entries: tuple
    source: str = "<log>"
    single_paint: bool = False

    @classmethod
    def from_json(cls, data, *, source: str = "<log>", root=".") -> "StrokeLog":
        """A log from its parsed JSON (module docstring); paths relative to ``root``. Does not check the
        undos (:meth:`check`)."""
        root = Path(root)
        if not is_log(data):
            raise UserError(source, "not a stroke log (an object whose 'strokes' list holds items with "
                            "'paint' or 'undo')", f"write e.g. {_EXAMPLE}")
        entries = []
        for i, item in enumerate(data["strokes"]):
            where = f"{source}: strokes[{i}]"
            if "undo" in item:
                if set(item) != {"undo"}:
                    raise UserError(where, "an undo item holds only 'undo'", 'write {"undo": 1} as an item of its own')
                entries.append(Undo(item["undo"], where=where))
                continue
            unknown = sorted(set(item) - set(STROKE_FIELDS))
            if unknown:
                raise UserError(where, f"unknown field(s) {unknown}", f"use only {', '.join(STROKE_FIELDS)}")
            paint = item["paint"]
            if isinstance(paint, str):
                paint = root / paint
            elif isinstance(paint, dict) and "points" in paint:
                paint = [paint]
            base = item.get("base")
            if base is not None and not isinstance(base, str):
                raise UserError(f"{where}.base", f"{base!r} is not a file name", "give the render's PNG or null")
            entries.append(Stroke(paint=paint, mode=item.get("mode"), reach=item.get("reach"),
                                  feather=item.get("feather"), source=item.get("source"),
                                  alpha_threshold=item.get("alpha_threshold"),
                                  base=None if base is None else root / base, where=where, id=item.get("id"),
                                  refine=item.get("refine")))
        return cls(tuple(entries), source=source)

    @classmethod
    def single(cls, paint, **fields) -> "StrokeLog":
        """A log of one stroke: ``paint`` (a file, a :class:`~edit.paint.Paint` or an inline stroke list) with
        the :class:`Stroke` ``fields``; messages name the paint itself."""
        paint = Path(paint) if isinstance(paint, str) else paint
        name = str(paint) if isinstance(paint, Path) else getattr(paint, "source", "<paint>")
        fields.setdefault("where", name)
        return cls((Stroke(paint=paint, **fields),), source=name, single_paint=True)

    @property
    def strokes(self) -> list[Stroke]:
        """Every stroke entry, in order (undone ones included)."""
        return [e for e in self.entries if isinstance(e, Stroke)]

    def check(self, *, applied: int = 0, settings: EditSettings | None = None) -> "StrokeLog":
        """Check the whole log before anything is solved: at least one stroke (undos alone only on top of
        ``applied`` strokes, those applied before the log runs), no undo past the first stroke, and, with
        ``settings``, no indirect stroke without radiance caches. Returns the log.

        Raises
        ------
        UserError
            Naming the log and the item.
        """
        if not self.entries or (not self.strokes and applied == 0):
            raise UserError(self.source, "the log holds no stroke", f"add at least one stroke, e.g. {_EXAMPLE}")
        depth = applied
        for e in self.entries:
            if isinstance(e, Undo):
                if e.count > depth:
                    raise undo_error(e.where, e.count, depth)
                depth -= e.count
            else:
                depth += 1
                if settings is not None:
                    e.check_mode(settings, has_indirect=settings.caches > 0)
        return self

    def remaining(self, applied: int = 0) -> list:
        """The strokes left after the log's undos (in order); ``applied`` earlier strokes count as ``None``
        placeholders at the front (an undo may drop them)."""
        stack: list = [None] * applied
        for e in self.entries:
            if isinstance(e, Undo):
                del stack[len(stack) - e.count:]
            else:
                stack.append(e)
        return stack

    def loaded(self, width: int, height: int, *, exposure: float = 1.0,
               alpha_threshold: float = EditSettings.paint_alpha_threshold, base=None) -> "StrokeLog":
        """The log with every stroke's paint loaded (:meth:`Stroke.load`): all paints are read and checked
        against the render size before any solve."""
        entries = tuple(replace(e, paint=e.load(width, height, exposure=exposure, alpha_threshold=alpha_threshold,
                                                base=base), base=None)
                        if isinstance(e, Stroke) else e for e in self.entries)
        return replace(self, entries=entries)


def _number(v, *, lo: float) -> bool:
    return finite_number(v) and v >= lo


def is_log(data) -> bool:
    """Whether parsed JSON is a stroke log rather than a stroke list (module docstring): an object whose
    ``strokes`` is a list of objects that each have ``paint`` or ``undo``."""
    items = data.get("strokes") if isinstance(data, dict) else None
    return (isinstance(items, list) and bool(items)
            and all(isinstance(i, dict) and ("paint" in i or "undo" in i) for i in items))


def load_log(path) -> StrokeLog:
    """The log in ``path``, or, for a single paint file of any format, a log of that one stroke (its fields
    left to the caller's defaults). Checks nothing a paint loader checks (:meth:`StrokeLog.loaded` does).

    Raises
    ------
    UserError
        A missing file, bad JSON, a log item that does not follow the format (module docstring); a JSON
        object with ``strokes`` that is neither a log nor a stroke list.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(p, "paint file not found", "check the path (demo paint files and logs are in scenes/paint/)")
    if p.suffix.lower() == ".json":
        data = read_json(p)
        if is_log(data):
            return StrokeLog.from_json(data, source=str(p), root=p.parent)
        if isinstance(data, dict) and isinstance(data.get("strokes"), list) and not data["strokes"]:
            raise UserError(p, "the log holds no stroke (an empty 'strokes' list)",
                            f"add at least one stroke, e.g. {_EXAMPLE}")
    return StrokeLog.single(p)


def union_paint(paints: list[Paint], *, source: str = "<strokes>") -> Paint:
    """The paint of several strokes together, later strokes over earlier ones (each pixel takes the colour
    and weight of the last stroke that paints it): what the edit of a whole log is compared against
    (``matedit edit --verify``). One paint is returned as it is.

    Raises
    ------
    UserError
        No paint, or paints of different sizes or exposures.
    """
    if not paints:
        raise UserError(source, "no stroke left to compare against", "keep at least one stroke")
    if len(paints) == 1:
        return paints[0]
    first = paints[0]
    if any(p.shape != first.shape or p.exposure != first.exposure for p in paints):
        raise UserError(source, "the strokes' paints differ in size or exposure", "paint every stroke at one size")
    mask = np.zeros(first.shape, dtype=bool)
    srgb = np.zeros(first.shape + (3,))
    weight = np.zeros(first.shape)
    for p in paints:                                   # strokes: a handful; each one vectorised
        srgb[p.mask] = p.srgb[p.mask]
        weight[p.mask] = p.weight[p.mask]
        mask |= p.mask
    return paint_from_arrays(mask, srgb, source=source, exposure=first.exposure,
                             strokes=sum(p.strokes for p in paints), weight=weight)
