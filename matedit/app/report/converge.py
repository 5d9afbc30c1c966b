"""Converged references by the 10x rule: which spp each stage's reference needs, and what rendering it costs.

A stage's reference is **converged** when its own noise (the relMSE of its estimate against its expectation,
from its two independent halves, :func:`matedit.core.metrics.halves_relmse`) is at most a tenth of the relMSE
of the approximation against it (:data:`RULE`): the error the report prints is then the approximation's, not
the reference's.

The sample counts tried form a **ladder**, ``ref_spp * 4^k`` (:func:`ladder`; 4x the samples halve the noise's
standard deviation), with the default :class:`~reference.render.ReferenceSettings` and the report's seed, so
that the same entries of the reference cache are found by every report and by ``python -m reference.cache``.
By default each stage uses the smallest cached ladder spp that is converged. When none is, the highest cached
one is the *pilot*: with the approximation's error ``e`` (its relMSE against the pilot minus the pilot's noise,
both about additive) and noise falling as ``1/spp``, the rule ``n(N) <= (e + n(N)) / 10`` asks for

    N >= spp_pilot * n_pilot * (RULE - 1) / e,

rounded up the ladder (:func:`needed_spp`). Its time is the pilot's warm rate (samples per second, all stages
of the render together) scaled to ``N`` (:func:`render_seconds`; on a cluster, times its worker count: an
estimate that assumes the passes spread evenly). With ``--ref-budget`` the report renders such references
while the budget lasts, the noisiest stages first; otherwise the stage row says what it would take.
"""
from __future__ import annotations

import math

from reference.render import ReferenceSettings

__all__ = ["RULE", "LADDER_STEPS", "ladder", "reference_settings", "render_group", "converged", "needed_spp", "render_seconds",
           "RefBudget", "format_minutes"]

#: A reference is converged when its noise is at most 1/RULE of the approximation's relMSE against it.
RULE = 10.0
#: Rungs of the ladder above ``ref_spp`` (``ref_spp * 4^k``, ``k <= LADDER_STEPS``).
LADDER_STEPS = 5


def ladder(ref_spp: int) -> list[int]:
    """The sample counts a reference may have: ``ref_spp * 4^k`` for ``k = 0 .. LADDER_STEPS``."""
    return [int(ref_spp) * 4 ** k for k in range(LADDER_STEPS + 1)]


def reference_settings(stage: str) -> ReferenceSettings | None:
    """The reference settings of a stage's cached reference (``direct``: paths of length 2, as
    :func:`matedit.app.compare.compare_stage` renders it; otherwise the defaults)."""
    return ReferenceSettings(max_depth=2) if stage == "direct" else None


def render_group(stage: str, has_media: bool) -> str:
    """Which render makes a stage's reference: on a surface scene ``indirect1``, ``indirect`` and ``full``
    come out of one depth-split render (``reference.cache`` stores them together); ``direct`` (paths of length
    2) and every stage of a scene with media are renders of their own. Estimates count a render once."""
    return stage if has_media or stage == "direct" else "depthsplit"


def converged(noise: float, relmse: float) -> bool:
    """The 10x rule: the reference's ``noise`` (relMSE of its estimate) is at most ``relmse / RULE``."""
    return bool(noise <= relmse / RULE) if relmse > 0 else noise == 0


def needed_spp(pilot_spp: int, pilot_noise: float, relmse: float, ref_spp: int) -> dict:
    """Samples the rule asks for, from a pilot reference of ``pilot_spp`` with noise ``pilot_noise`` that the
    approximation scores ``relmse`` against (module docstring).

    Returns ``{"estimate": N, "spp": the smallest ladder spp >= N (or N itself beyond the ladder),
    "approx_error": e}``. When ``relmse`` is within the pilot's noise (``e <= 0``) the approximation's own
    error cannot be told from the noise; ``e`` is then taken as a quarter of ``relmse``, erring towards more
    samples."""
    e = relmse - pilot_noise
    if e <= 0.25 * relmse:
        e = 0.25 * relmse
    estimate = int(math.ceil(pilot_spp * pilot_noise * (RULE - 1) / e)) if e > 0 else pilot_spp
    rung = next((n for n in ladder(ref_spp) if n >= estimate), None)
    if rung is None:
        k = math.ceil(math.log(estimate / ref_spp, 4))
        rung = int(ref_spp) * 4 ** k
    return {"estimate": max(estimate, 1), "spp": int(rung), "approx_error": float(e)}


def render_seconds(spp: int, res, samples_per_s: float | None, workers: int = 1) -> float | None:
    """Estimated seconds to render ``spp`` samples per pixel at ``res`` at ``samples_per_s`` (a pilot's warm
    rate) on ``workers`` workers spreading the passes evenly; None without a rate."""
    if not samples_per_s or not math.isfinite(samples_per_s) or samples_per_s <= 0:
        return None
    return float(res[0]) * float(res[1]) * spp / (samples_per_s * max(int(workers), 1))


def format_minutes(seconds: float | None) -> str:
    """``about 12 min`` / ``about 40 s`` / ``unknown`` for an estimated time."""
    if seconds is None:
        return "an unknown time"
    return f"about {seconds / 60:.0f} min" if seconds >= 90 else f"about {seconds:.0f} s"


class RefBudget:
    """The report's render budget for references beyond the cached ones (``--ref-budget SECONDS``, total for
    the whole report): :meth:`take` spends estimated seconds while they last."""

    def __init__(self, seconds: float):
        self.total = float(seconds)
        self.spent = 0.0

    @property
    def left(self) -> float:
        return max(self.total - self.spent, 0.0)

    def allows(self, seconds: float | None) -> bool:
        return seconds is not None and seconds <= self.left

    def take(self, seconds: float) -> None:
        self.spent += float(seconds)
