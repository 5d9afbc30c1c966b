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

__all__ = ["MODES", "REACHES", "Similarity", "EditSettings"]

#: How far a stroke reaches (:mod:`edit.propagate`): ``local`` (the change falls off with the distance from
#: the stroke on the surface, over ``feather`` pixels), ``object`` (the painted object wherever its normal and
#: BRDF match the stroke's), ``material`` (every surface whose original BRDF matches the painted one).
REACHES = ("local", "object", "material")

#: Edit modes: ``direct`` edits the painted surfaces (:mod:`edit.direct`), ``indirect`` the surfaces that
#: light them (:mod:`edit.indirect`), ``auto`` the painted ones where that reaches the paint, else indirect.
MODES = ("direct", "indirect", "auto")


@dataclass(frozen=True)
class Similarity:
    """Parameters of the similarity that spreads an edit over a surface (formula: :mod:`edit.propagate`).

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
    """
    sigma_position: float | None = None
    position_scale: float = 2.0
    sigma_normal: float = 0.5
    sigma_brdf: float = 0.1
    neighbours: int = 16

    def validate(self) -> "Similarity":
        for name in ("position_scale", "sigma_normal", "sigma_brdf"):
            need_finite(getattr(self, name), f"similarity {name}", f"use e.g. {getattr(Similarity, name)}",
                        lo=0, lo_open=True)
        if self.sigma_position is not None:
            need_finite(self.sigma_position, "similarity sigma_position",
                        "leave it out (automatic) or give a length in scene units", lo=0, lo_open=True)
        need_int(self.neighbours, "similarity neighbours", 1, 256, f"use e.g. {Similarity.neighbours}")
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
        Default reach of a stroke, one of :data:`REACHES` (default ``local``).
    feather : float
        ``local`` reach: width of the fall-off around the stroke, in pixels of the render at the stroke
        (default 4).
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
    feather: float = 4.0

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
        need(self.reach in REACHES, f"--reach {self.reach}", "unknown reach", f"use one of {', '.join(REACHES)}")
        need_finite(self.feather, "--feather", "give the fall-off width in pixels, e.g. --feather 4", lo=0)
        return self

    def asdict(self) -> dict:
        return dataclasses.asdict(self)
