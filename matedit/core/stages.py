"""The stage table (DESIGN.md section 4): every approximation of the fast path with its ground truth.

This is the one home of the stage list. The CLI (``--stage`` choices and help), the approx renderers, the
reference renderer and its cache, ``matedit compare``, the report and the tests read it; none of them
writes a stage name list of its own.

Each :class:`Stage` says

- what the fast path (``approx/``) computes and whether it is an image (``approx_image``),
- what its ground truth is (``ground_truth``) and how the reference renders it (``reference``):
  ``"aov"`` (Mitsuba's AOV integrator on the same sensor), ``"shadow_rays"`` (exact visibility at the
  same G-buffer samples), ``"depthsplit"`` (our depth-splitting path tracer, ``reference/integrators.py``,
  itself checked against Mitsuba's ``path``; on a scene with a translucent object every image stage is
  rendered by Mitsuba's ``volpath`` instead), ``"volpath"`` (Mitsuba's volumetric path tracer), or
  ``None`` where the ground truth is compared per texel inside the stage's own tests,
- whether it needs the pre-convolved radiance caches (``needs_caches``, Scherzer et al. 2012),
- whether a scene needs a translucent object for it (``needs_medium``).

Plain data: importing this module imports neither Dr.Jit nor Mitsuba.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Stage", "STAGES", "stage", "names", "approx_image_stages", "reference_image_stages",
           "compare_stages", "cache_stages", "stages_for_scene"]


@dataclass(frozen=True)
class Stage:
    """One row of the stage table (DESIGN.md section 4)."""

    name: str
    #: What the fast path computes.
    approx: str
    #: What it is checked against.
    ground_truth: str
    #: How the reference is produced: "aov", "shadow_rays", "depthsplit", "volpath" or None (per-texel tests).
    reference: str | None
    #: Rendered by the radiance caches (``approx.prc.PRCRenderer``, ``--caches``).
    needs_caches: bool
    #: Only meaningful on a scene with a translucent object (a homogeneous medium).
    needs_medium: bool = False
    #: The fast path renders it as an image (``matedit render --method approx``).
    approx_image: bool = True
    #: ``reference.render`` path-traces an image of it (``matedit render --method reference``).
    reference_image: bool = False


STAGES: tuple[Stage, ...] = (
    Stage("gbuffer", "primary hits: position, normal, BRDF parameters, object id",
          "Mitsuba's AOV integrator on the same sensor", "aov", needs_caches=False),
    Stage("shadow", "shadow-map visibility of each light at each pixel",
          "exact shadow rays at the same G-buffer samples", "shadow_rays", needs_caches=False),
    Stage("direct", "Phong direct light with shadow maps",
          "path tracing, paths of length 2 (max_depth = 2)", "depthsplit", needs_caches=False,
          reference_image=True),
    Stage("lumitexel", "per-cache 32x32 paraboloid map of incident radiance",
          "Monte Carlo radiance along the same directions (tests/test_lumitexel.py)", None,
          needs_caches=True, approx_image=False),
    Stage("preconvolved", "MIP lookup by exponent",
          "numerical integral of the lobe over the same radiance (tests/test_preconvolve.py)", None,
          needs_caches=True, approx_image=False),
    Stage("indirect1", "PRC splatting with lumitexels of direct light only: one extra bounce",
          "paths of length exactly 3", "depthsplit", needs_caches=True, reference_image=True),
    Stage("indirect", "PRC splatting with iterated lumitexels: all extra bounces",
          "paths of length >= 3", "depthsplit", needs_caches=True, reference_image=True),
    Stage("translucent", "direct light plus dipole splats on translucent objects",
          "volumetric path tracing (volpath), same pixels", "volpath", needs_caches=False, needs_medium=True,
          reference_image=True),
    Stage("full", "direct + indirect + translucent",
          "full path tracing (path / volpath)", "depthsplit", needs_caches=True, reference_image=True),
)

_BY_NAME = {s.name: s for s in STAGES}


def stage(name: str) -> Stage:
    """The row of ``name``; ``KeyError`` for a name outside the table (callers validate user input first)."""
    return _BY_NAME[name]


def names(*, where=None) -> tuple[str, ...]:
    """Stage names in pipeline order, optionally only those for which ``where(stage)`` holds."""
    return tuple(s.name for s in STAGES if where is None or where(s))


def approx_image_stages() -> tuple[str, ...]:
    """Stages ``matedit render --method approx`` renders as images."""
    return names(where=lambda s: s.approx_image)


def reference_image_stages() -> tuple[str, ...]:
    """Stages ``matedit render --method reference`` path-traces."""
    return names(where=lambda s: s.reference_image)


def compare_stages() -> tuple[str, ...]:
    """Stages with an image ground truth, compared by ``matedit compare`` and the report."""
    return names(where=lambda s: s.approx_image and s.reference is not None)


def cache_stages() -> tuple[str, ...]:
    """Stages rendered through the radiance caches (they need ``--caches``)."""
    return names(where=lambda s: s.needs_caches)


def stages_for_scene(*, has_medium: bool, image_only: bool = True) -> tuple[str, ...]:
    """Stages a scene supports: ``translucent`` only where it has a translucent object."""
    return names(where=lambda s: (has_medium or not s.needs_medium)
                 and (not image_only or (s.approx_image and s.reference is not None)))
