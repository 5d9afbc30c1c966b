"""Settings of the editor, with their defaults: one home for what ``matedit edit`` and the scripts offer.

:class:`EditSettings` groups the session's settings (radiance caches of the preview, map resolution, the
similarity of the propagation, refinement rounds, edit mode, seed, display exposure, Mitsuba check, the
alpha threshold of paint images);
:class:`Similarity` holds the parameters of the propagation by similarity (:mod:`edit.propagate`, after
Nguyen et al. 2013). ``matedit.app.edit_command`` builds its option defaults from these fields, and
``EditSettings.asdict()`` is what the edit's JSON sidecar records. Every value is validated with
:func:`matedit.core.settings.need` (a :class:`~matedit.core.errors.UserError` naming the setting and the fix).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from approx.settings import PRCSettings
from matedit.core.settings import need, need_finite, need_int

__all__ = ["MODES", "REACHES", "DEFAULT_FEATHER", "MATERIAL_TOLERANCE", "MATERIAL_ALPHA_TOLERANCE",
           "Similarity", "EditSettings", "need_reach", "need_feather"]

#: How far a stroke reaches (:mod:`edit.propagate`): ``local`` (the change falls off with the distance from
#: the stroke on the surface, over ``feather`` pixels), ``object`` (the painted object wherever its normal and
#: BRDF match the stroke's), ``material`` (every surface whose original BRDF matches the painted one).
REACHES = ("local", "object", "material")

#: Edit modes: ``direct`` edits the painted surfaces (:mod:`edit.direct`), ``indirect`` the surfaces that
#: light them (:mod:`edit.indirect`), ``auto`` the painted ones where that reaches the paint, else indirect.
MODES = ("direct", "indirect", "auto")

#: Default feather of a ``local`` stroke, in pixels of the render at the stroke (:attr:`EditSettings.feather`).
DEFAULT_FEATHER = 4.0

#: ``material`` reach: an object shares the painted surface's original BRDF when some point of it has every
#: channel of ``kd`` and ``ks`` within this of the stroke's and the same exponent within
#: :data:`MATERIAL_ALPHA_TOLERANCE` (relative). Materials of a scene file that are meant to be the same have
#: equal numbers; the tolerance absorbs float32 rounding and 8-bit texture quantisation (1/255 each), and two
#: materials a user would call different (a grey of 0.30 and one of 0.32) stay apart.
MATERIAL_TOLERANCE = 0.01
MATERIAL_ALPHA_TOLERANCE = 0.01


def need_reach(reach) -> None:
    """``reach`` is one of :data:`REACHES` (else a :class:`~matedit.core.errors.UserError` naming ``--reach``)."""
    need(reach in REACHES, f"--reach {reach}", "unknown reach", f"use one of {', '.join(REACHES)}")


def need_feather(feather) -> None:
    """``feather`` (pixels) is a finite number >= 0."""
    need_finite(feather, "--feather", "give the fall-off width in pixels, e.g. --feather 4 (0: a hard edge)",
                lo=0)


@dataclass(frozen=True)
class Similarity:
    """Parameters of the similarity that spreads an edit over a surface (formula: :mod:`edit.propagate`).

    The sigmas and ``neighbours`` are settings (``EditSettings.similarity``). ``reach``, ``feather`` and
    ``core`` describe one stroke: :meth:`edit.session.EditSession.stroke_similarity` fills them in from the
    stroke's reach and its feather in pixels (``EditSettings.reach``, ``EditSettings.feather``, or the
    stroke's own), so the settings' similarity leaves them at their defaults.

    Attributes
    ----------
    sigma_position : float or None
        ``sigma_p`` in world units; None (default) = ``position_scale`` times the median spacing of the
        edit samples (neighbouring samples blend, so a single noisy one does not show).
    position_scale : float
        See ``sigma_position`` (default 2).
    sigma_normal : float
        ``sigma_n`` (default 0.5: normals 60 degrees apart weigh ``e^-1``).
    sigma_brdf : float
        ``sigma_b`` (default 0.1: BRDFs 0.1 apart in kd/ks weigh ``e^-1``).
    neighbours : int
        Edit samples per blend, the nearest by position (default 16).
    reach : str
        How far the change goes, one of :data:`REACHES` (default ``local``; :mod:`edit.propagate`).
    feather : float or None
        ``local``: width ``F`` of the fall-off beyond the stroke, world units; None (default) =
        :data:`DEFAULT_FEATHER` times the median spacing of the stroke's points (a pixel's size on the
        surface when they are pixels).
    core : float or None
        ``local``: distance ``c`` from a stroke point within which a surface point counts as painted, world
        units (half the diagonal of a pixel's footprint on the surface: every point of a painted pixel lies
        that close to its centre); None (default) = the median spacing of the stroke's points over ``sqrt 2``.
    """
    sigma_position: float | None = None
    position_scale: float = 2.0
    sigma_normal: float = 0.5
    sigma_brdf: float = 0.1
    neighbours: int = 16
    reach: str = "local"
    feather: float | None = None
    core: float | None = None

    def validate(self) -> "Similarity":
        for name in ("position_scale", "sigma_normal", "sigma_brdf"):
            need_finite(getattr(self, name), f"similarity {name}", f"use e.g. {getattr(Similarity, name)}",
                        lo=0, lo_open=True)
        if self.sigma_position is not None:
            need_finite(self.sigma_position, "similarity sigma_position",
                        "leave it out (automatic) or give a length in scene units", lo=0, lo_open=True)
        need_int(self.neighbours, "similarity neighbours", 1, 256, f"use e.g. {Similarity.neighbours}")
        need_reach(self.reach)
        for name in ("feather", "core"):
            if getattr(self, name) is not None:
                need_finite(getattr(self, name), f"similarity {name}",
                            "leave it out (automatic) or give a length >= 0 in scene units", lo=0)
        return self

    def asdict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class EditSettings:
    """How an :class:`edit.session.EditSession` renders, solves and spreads an edit.

    Attributes
    ----------
    mode : str
        Default edit mode, one of :data:`MODES` (default ``direct``).
    caches : int
        Radiance caches of the PRC indirect light of the preview (default: ``PRCSettings.caches``);
        0 = direct light only (no indirect edit then).
    refine : int
        Newton refinements of the solve on the rendered residual (default 2; 0 = one solve, the
        interactive path).
    map_size : int
        Texels per side of the bitmap maps of edited rectangles, spheres and disks (default 128).
    similarity : Similarity
        The propagation's similarity (defaults: :class:`Similarity`).
    max_edit_samples : int
        Edit samples per object at most; a seeded random subset beyond (default 4096).
    auto_delta_e : float
        ``auto`` mode keeps the direct edit of an object when its predicted median ΔE2000 in the paint is
        at most this (default 2), else edits indirectly.
    seed : int
        Seed of every random choice: cache placement, sample subsets, the Mitsuba check (default 0).
    exposure : float
        Display exposure the paint was made under (default 1).
    verify_spp : int
        Samples per pixel of the Mitsuba re-render that checks an edit (default 256).
    paint_alpha_threshold : float
        An RGBA paint image paints the pixels whose alpha is at least this, in ``(0, 1]`` (default 0.5: a
        soft brush's faint edge, its antialiasing, is not paint; :mod:`edit.paint`).
    reach : str
        Default reach of a stroke, one of :data:`REACHES` (default ``local``: a paint tool's brush changes
        what it covers; ``object`` and ``material`` are the wider edits a user asks for by name).
    feather : float
        ``local`` reach: width of the fall-off around the stroke, in pixels of the render at the stroke,
        >= 0 (default :data:`DEFAULT_FEATHER`, 4: a soft edge a little wider than an antialiased brush's, so
        the change does not end in a visible rim, yet a small dot stays a dot; 0: a hard edge).
    joint_margin : float
        The direct solve's option C (``kd`` and ``ks`` changed together, :mod:`edit.solve`) wins only when its
        mean predicted ΔE2000 in the paint is at least this much below the better single-lobe option
        (default 1; a large value keeps the seed's two options only).
    """
    mode: str = "direct"
    caches: int = PRCSettings.caches
    refine: int = 2
    map_size: int = 128
    similarity: Similarity = field(default_factory=Similarity)
    max_edit_samples: int = 4096
    auto_delta_e: float = 2.0
    seed: int = 0
    exposure: float = 1.0
    verify_spp: int = 256
    paint_alpha_threshold: float = 0.5
    joint_margin: float = 1.0
    reach: str = "local"
    feather: float = DEFAULT_FEATHER

    def validate(self) -> "EditSettings":
        need(self.mode in MODES, f"--mode {self.mode}", "unknown edit mode", f"use one of {', '.join(MODES)}")
        need_int(self.caches, "caches", 0, 10_000_000, f"use e.g. --caches {PRCSettings.caches} (0: direct light only)")
        need_int(self.refine, "refine", 0, 100, "use e.g. --refine 2")
        need_int(self.map_size, "map_size", 4, 8192, "use e.g. --map-size 128")
        need(isinstance(self.similarity, Similarity), f"similarity={self.similarity!r}",
             "must be an edit.settings.Similarity", "pass Similarity(...)")
        self.similarity.validate()
        need_int(self.max_edit_samples, "max_edit_samples", 1, 10_000_000, "use e.g. 4096")
        need_finite(self.auto_delta_e, "auto_delta_e", "use e.g. 2", lo=0)
        need_int(self.seed, "seed", 0, 2**63 - 1, "use e.g. --seed 0")
        need_finite(self.exposure, "exposure", "use e.g. --exposure 1", lo=0, lo_open=True)
        need_int(self.verify_spp, "verify_spp", 2, 1 << 20, "use e.g. --verify-spp 256")
        need_finite(self.paint_alpha_threshold, "--alpha-threshold",
                    "give an alpha in (0, 1] at or above which a paint image's pixel counts as painted, e.g. "
                    "--alpha-threshold 0.5", lo=0, lo_open=True, hi=1)
        need_finite(self.joint_margin, "joint_margin", "use e.g. 1", lo=0)
        need_reach(self.reach)
        need_feather(self.feather)
        sim = self.similarity
        need(sim.reach == Similarity.reach and sim.feather is None and sim.core is None,
             f"similarity reach={sim.reach}, feather={sim.feather}, core={sim.core}",
             "a stroke's reach and feather are not settings of the similarity",
             "set EditSettings(reach=..., feather=...) (--reach, --feather) or pass them to apply_paint")
        return self

    def asdict(self) -> dict:
        return dataclasses.asdict(self)
