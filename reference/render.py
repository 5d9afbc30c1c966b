"""Reference renders: Mitsuba 3 ground truth for the stages of the fast path (DESIGN.md section 4).

:func:`render_reference_stages` renders one or more of the stages

============  =====================================================================================
stage         what it is
============  =====================================================================================
direct        paths of length 2 (NEE at the first hit; ``path`` with ``max_depth = 2``)
indirect1     paths of length exactly 3 (one extra bounce)
indirect      paths of length >= 3 (every extra bounce)
full          all light (``direct + indirect``)
translucent   volumetric path tracing (``volpath``) of a scene with translucent objects
============  =====================================================================================

in progressive passes of ``pass_spp`` samples with *distinct* seeds, until ``spp`` samples, the time budget
or the noise target is reached. All stages of one call come from the same passes:
- **Surface scenes** (no medium): one ``depthsplit`` render per pass (:mod:`reference.integrators`)
  yields every bin at once, so ``full == direct + indirect`` holds pass by pass.
- **Media scenes** (a ``null`` boundary around a ``homogeneous`` interior): the depth-split integrator
  does not handle media, so each pass runs Mitsuba's ``volpath`` at ``max_depth`` 2, 3 and ``max_depth``
  (as needed) with the *same* seed, and the bins are differences: ``direct = V2``,
  ``indirect1 = V3 - V2``, ``indirect = Vmax - V2``, ``full = translucent = Vmax``. With the same seed the
  deeper render replays the shallower one's paths (the same random numbers are drawn in the same order;
  ``tests/test_reference.py`` checks that the differences are non-negative), so a difference holds only
  the deeper paths' noise. Depth counts every scattering vertex, in the medium too (``volpath``'s own
  convention; crossing the null boundary does not count).
- ``translucent`` on a scene without a translucent object is refused (:class:`~matedit.core.errors.UserError`).

Each result carries two independent halves (even and odd passes) and the estimate of its own noise that
they give (:func:`noise_relmse`), so every comparison can report its noise floor.

The loop has two public halves, so that a cluster can run them apart (:mod:`reference.distributed`):
:func:`render_pass` renders one pass (a pure function of the scene, the seed and the spp) and
:class:`PassSums` adds passes in index order, the order that makes the image the same bits wherever the
passes ran.
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np
from tqdm import tqdm

from matedit.core import stages as stage_table
from matedit.core import limits
from matedit.core.errors import UserError, interrupt_cause
from matedit.core.metrics import RELMSE_EPS, halves_relmse
from matedit.core.timing import KernelCounter, count_compiled  # the relMSE regulariser, DESIGN.md section 5

from .integrators import BINS, INTEGRATOR_VERSION, unsupported_content
from .media import has_media

__all__ = [
    "STAGES",
    "ReferenceSettings",
    "ReferenceResult",
    "render_reference",
    "render_reference_stages",
    "resume_passes",
    "noise_relmse",
    "pass_seed",
    "growing_passes",
    "check_stages",
    "pass_layout",
    "plan_passes",
    "PassPlan",
    "PassResult",
    "render_pass",
    "PassSums",
    "check_memory",
    "PassSaver",
]

#: Stages with a reference image, in pipeline order (from the stage table, :mod:`matedit.core.stages`).
STAGES = stage_table.reference_image_stages()



@dataclass
class ReferenceSettings:
    """How to render a reference.

    Attributes
    ----------
    spp : int
        Samples per pixel to render in all (default 256). Rendered in passes; at least two passes.
    pass_spp : int
        Samples per pixel of one progressive pass (default 16). Smaller passes stop closer to the time
        budget; larger ones launch fewer kernels. Capped at ``spp // 2`` so that both halves exist.
    time_budget_s : float or None
        Stop starting passes once the next one would end past this many seconds (default None: render
        all ``spp``). At least two passes are always rendered.
    seed : int
        Seed of the render (default 0). Pass ``i`` uses :func:`pass_seed` ``(seed, i)``.
    rr_depth : int
        Depth from which Russian roulette may end paths (default 5, Mitsuba's).
    max_depth : int
        Longest path length for ``indirect``/``full``/``translucent`` (-1 = infinite, default).
    target_noise_relmse : float or None
        Stop once the noise estimate of every requested stage (after an even number of passes) is
        below this (default None: no noise target).
    """
    spp: int = 256
    pass_spp: int = 16
    time_budget_s: float | None = None
    seed: int = 0
    rr_depth: int = 5
    max_depth: int = -1
    target_noise_relmse: float | None = None

    def validate(self) -> "ReferenceSettings":
        """Raise :class:`UserError` for a setting outside its range; return self."""
        def need(ok, option, problem, fix):
            if not ok:
                raise UserError(option, problem, fix)
        need(isinstance(self.spp, int) and self.spp >= 2, f"spp={self.spp}",
             "a reference needs at least 2 samples per pixel (two independent halves)", "use spp >= 2")
        need(isinstance(self.pass_spp, int) and self.pass_spp >= 1, f"pass_spp={self.pass_spp}",
             "a pass needs at least one sample per pixel", "use pass_spp >= 1")
        need(self.time_budget_s is None or self.time_budget_s > 0, f"time_budget_s={self.time_budget_s}",
             "the time budget must be positive", "give a positive number of seconds, or None")
        need(isinstance(self.seed, int) and self.seed >= 0, f"seed={self.seed}", "the seed must be >= 0",
             "use a whole number >= 0")
        need(isinstance(self.rr_depth, int) and self.rr_depth > 0, f"rr_depth={self.rr_depth}",
             "Russian roulette depth must be > 0", "use rr_depth >= 1 (Mitsuba's default is 5)")
        need(isinstance(self.max_depth, int) and (self.max_depth == -1 or self.max_depth >= 2),
             f"max_depth={self.max_depth}", "paths need at least 2 segments to reach a delta light",
             "use -1 (infinite) or a depth >= 2")
        need(self.target_noise_relmse is None or self.target_noise_relmse > 0,
             f"target_noise_relmse={self.target_noise_relmse}", "the noise target must be positive",
             "give a positive relMSE, or None")
        return self


@dataclass
class ReferenceResult:
    """One stage's reference image.

    Attributes
    ----------
    stage : str
    image : ndarray
        HxWx3 float32 linear radiance, the mean of all passes.
    half_a, half_b : ndarray
        HxWx3 float32 means of the even and of the odd passes: two independent estimates.
    noise_relmse : float
        Estimated relMSE of ``image`` against its own expectation (:func:`noise_relmse`).
    spp : int
        Samples per pixel rendered.
    half_spp : (int, int)
        Samples per pixel in ``half_a`` and ``half_b``.
    passes : int
    nonfinite : int
        NaN/Inf pixel values met (and replaced by 0) over all passes; 0 for a correct estimator.
    method : str
        ``"depthsplit"`` or ``"volpath"``.
    variant : str
    timings : dict
        ``first_pass_s`` (includes kernel compilation or its disk-cache load), ``warm_pass_s`` (mean of
        the later full passes), ``total_s``, ``samples_per_s`` (warm; samples = pixels x spp, all
        stages of the call together), ``first_compiles`` / ``warm_compiles`` (kernels compiled, i.e.
        not found in Dr.Jit's in-memory cache, during the first / the warm passes; warm: 0 expected),
        ``first_compile_s`` (Dr.Jit's codegen + backend time of the first pass: small when its disk
        cache ``~/.drjit`` already holds the kernel), ``passes``.
    settings : dict
        The :class:`ReferenceSettings` used (``asdict``), plus ``integrator_version``.
    """
    stage: str
    image: np.ndarray
    half_a: np.ndarray
    half_b: np.ndarray
    noise_relmse: float
    spp: int
    half_spp: tuple[int, int]
    passes: int
    nonfinite: int
    method: str
    variant: str
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)


def pass_seed(seed: int, index: int) -> int:
    """Seed of progressive pass ``index`` of a render with ``seed``: ``seed * 1_000_003 + index`` mod 2^32.

    Distinct for the passes of one render (and for renders whose seeds differ, unless they differ by a
    multiple of 2^32 / gcd, i.e. never in practice). Mitsuba's ``independent`` sampler scrambles
    (seed, sample index) with TEA, so consecutive seeds give uncorrelated streams. The seed reaches the
    kernel as an argument, not a literal: passes reuse the compiled kernel (``warm_compiles`` = 0).
    """
    return (int(seed) * 1_000_003 + int(index)) % (1 << 32)


def noise_relmse(half_a: np.ndarray, half_b: np.ndarray, image: np.ndarray, *,
                 spp_a: int = 1, spp_b: int = 1, eps: float = RELMSE_EPS) -> float:
    """Estimated relMSE of ``image`` (the mean of both halves) against its expectation: the relMSE noise
    floor, :func:`matedit.core.metrics.halves_relmse` (its one home; the derivation is there)."""
    return halves_relmse(half_a, half_b, image, spp_a=spp_a, spp_b=spp_b, eps=eps)


# --- what to render -----------------------------------------------------------------------------------
@dataclass
class PassPlan:
    """The integrators of one pass and how stage images are made from their outputs (:func:`plan_passes`)."""
    method: str
    integrators: dict            # name -> mi.Integrator
    stage_fns: dict              # stage -> fn(outputs: dict name -> HxWxC array) -> HxWx3


def _plan(scene, stages, settings: ReferenceSettings) -> PassPlan:
    if not has_media(scene):
        if "translucent" in stages:
            raise UserError("--stage translucent", "this scene has no translucent object (no medium)",
                            "render the full stage instead, or add a closed shape with a null BSDF and a "
                            "homogeneous interior")
        problem = unsupported_content(scene)
        if problem is not None:
            raise UserError("scene", f"the reference cannot render it: {problem}",
                            "use point/spot lights and phong BSDFs (DESIGN.md section 3)")
        # Paths longer than the deepest requested bin are not traced (direct alone: one vertex).
        # The bins that are rendered do not change: a bin's samples do not depend on later vertices.
        needed = set(stages)
        max_depth = 2 if needed <= {"direct"} else 3 if needed <= {"direct", "indirect1"} else settings.max_depth
        if settings.max_depth != -1:
            max_depth = min(max_depth, settings.max_depth)
        integ = mi.load_dict({"type": "depthsplit", "max_depth": max_depth, "rr_depth": settings.rr_depth})
        offset = {b: 3 + 3 * i for i, b in enumerate(BINS)}
        fns = {"full": lambda o: o["depthsplit"][..., 0:3]}
        for b in BINS:
            fns[b] = (lambda k: (lambda o: o["depthsplit"][..., k:k + 3]))(offset[b])
        return PassPlan("depthsplit", {"depthsplit": integ}, {s: fns[s] for s in stages})

    depths = set()
    for s in stages:
        if s in ("direct", "indirect1", "indirect"):
            depths.add(2)
        if s == "indirect1":
            depths.add(3)
        if s in ("indirect", "full", "translucent"):
            depths.add("max")

    def volpath(depth):
        return mi.load_dict({"type": "volpath", "max_depth": settings.max_depth if depth == "max" else depth,
                             "rr_depth": settings.rr_depth})

    integrators = {f"volpath_{d}": volpath(d) for d in sorted(depths, key=str)}
    fns = {
        "direct": lambda o: o["volpath_2"][..., :3],
        "indirect1": lambda o: o["volpath_3"][..., :3] - o["volpath_2"][..., :3],
        "indirect": lambda o: o["volpath_max"][..., :3] - o["volpath_2"][..., :3],
        "full": lambda o: o["volpath_max"][..., :3],
        "translucent": lambda o: o["volpath_max"][..., :3],
    }
    return PassPlan("volpath", integrators, {s: fns[s] for s in stages})


def growing_passes(spp: int, first_spp: int, pass_spp: int) -> list[int]:
    """Samples per pixel of each pass of a progressive display: small passes first, so that a first image
    comes soon, growing to ``pass_spp`` (which launches fewer kernels).

    Two passes of ``first_spp``, two of twice that, ... up to ``pass_spp`` (capped at ``spp // 2``), then
    ``pass_spp`` each, the remainder last. Sizes come in pairs, so the even and the odd passes (the two
    halves of a result) hold about the same samples. Sums to ``spp``; at least two passes (``spp >= 2``).
    ``first_spp == pass_spp`` is the default layout of :func:`render_reference_stages`.
    """
    cap = max(1, min(int(pass_spp), int(spp) // 2))
    size = max(1, min(int(first_spp), cap))
    layout: list[int] = []
    left = int(spp)
    while left > 0:
        layout.append(min(size, left))
        left -= layout[-1]
        if len(layout) % 2 == 0 and size < cap:
            size = min(2 * size, cap)
    return layout


def _pass_layout(settings: ReferenceSettings) -> list[int]:
    """Samples per pixel of each pass: ``pass_spp`` each, the remainder last, at least two passes."""
    return growing_passes(settings.spp, settings.pass_spp, settings.pass_spp)


def _check_passes(passes, settings: ReferenceSettings) -> list[int]:
    layout = list(passes)
    ok = (len(layout) >= 2 and all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in layout)
          and sum(layout) == settings.spp)
    if not ok:
        raise UserError(f"passes={layout[:8]}{'...' if len(layout) > 8 else ''}",
                        f"the passes must be two or more whole numbers >= 1 that add up to spp={settings.spp}",
                        "give e.g. reference.render.growing_passes(spp, 4, 16), or leave passes out")
    return layout


def check_stages(stages) -> list[str]:
    """The requested stages, de-duplicated in order; :class:`UserError` for none or an unknown one."""
    stages = list(dict.fromkeys(stages))
    if not stages:
        raise UserError("stages", "no stage was asked for", f"give one or more of {', '.join(STAGES)}")
    for s in stages:
        if s not in STAGES:
            raise UserError(f"--stage {s}", "there is no reference for this stage",
                            f"use one of {', '.join(STAGES)}")
    return stages


def pass_layout(settings: ReferenceSettings, passes=None) -> list[int]:
    """Samples per pixel of each pass: ``passes`` checked against ``settings.spp``, else ``pass_spp`` each."""
    return _pass_layout(settings) if passes is None else _check_passes(passes, settings)


def plan_passes(scene, stages, settings: ReferenceSettings) -> PassPlan:
    """The integrators of every pass of a render of ``stages`` (validated) and how stage images come from
    their outputs; :class:`UserError` for content the reference cannot render."""
    return _plan(scene, check_stages(stages), settings)


def check_memory(plan: PassPlan, layout, width: int, height: int, *, available: int | None = None):
    """Refuse, before the first pass, a render whose largest pass has too many lanes or whose images do not
    fit in memory (:func:`matedit.core.limits.check_reference`); returns the
    :class:`~matedit.core.limits.ReferenceNeed`."""
    pass_spp = max(int(n) for n in layout)
    need = limits.reference_bytes(width, height, pass_spp=pass_spp, stages=len(plan.stage_fns), method=plan.method,
                                  integrators=len(plan.integrators))
    return limits.check_reference(need, pass_spp=pass_spp, available=available)


@dataclass
class PassResult:
    """One progressive pass (:func:`render_pass`): each stage's image and what the pass cost.

    Attributes
    ----------
    index : int
        Pass index (its seed is :func:`pass_seed` ``(seed, index)``; its half is ``index % 2``).
    spp : int
        Samples per pixel rendered (the scene sampler's count, which may round the one asked for).
    images : dict
        stage -> HxWx3 float32 mean of the pass's samples, NaN/Inf replaced by 0.
    nonfinite : dict
        stage -> NaN/Inf values replaced.
    seconds, compiled, compile_s : float, int, float
        Wall time of the pass, kernels it compiled and their codegen + backend time.
    """
    index: int
    spp: int
    images: dict
    nonfinite: dict
    seconds: float
    compiled: int = 0
    compile_s: float = 0.0


def render_pass(scene, plan: PassPlan, index: int, spp: int, seed: int) -> PassResult:
    """Render pass ``index`` of ``spp`` samples of a render with ``seed`` (all stages of ``plan``).

    A pure function of the scene, the plan's integrators, ``pass_seed(seed, index)`` and ``spp``: the
    in-process loop and a cluster worker (:mod:`reference.distributed`) call it alike."""
    t0 = time.perf_counter()
    outputs = {}
    with KernelCounter() as kernels:
        for name, integrator in plan.integrators.items():
            try:
                img = integrator.render(scene, seed=pass_seed(seed, index), spp=int(spp))
            except RuntimeError as exc:             # Ctrl-C while Dr.Jit traced the path loop: an interrupt
                interrupt = interrupt_cause(exc)
                if interrupt is None:
                    raise
                raise interrupt from None
            outputs[name] = np.array(img, dtype=np.float32)  # forces evaluation
    # The scene's sampler may round the count (stratified/multijitter: to a square): weigh by what was
    # rendered.
    spp = int(scene.sensors()[0].sampler().sample_count())
    seconds = time.perf_counter() - t0
    compiled, compile_s, _, _ = count_compiled(kernels.entries)
    images, nonfinite = {}, {}
    for s, fn in plan.stage_fns.items():
        img = fn(outputs)
        bad = ~np.isfinite(img)
        nonfinite[s] = int(bad.sum())
        images[s] = np.where(bad, 0.0, img).astype(np.float32) if nonfinite[s] else img
    return PassResult(index=int(index), spp=spp, images=images, nonfinite=nonfinite, seconds=seconds,
                      compiled=compiled, compile_s=compile_s)


class PassSums:
    """The running sums of a progressive render, per half (even / odd passes), pass after pass.

    Passes must be added in index order (0, 1, 2, ...): the sums are floating-point additions, so a fixed
    order is what makes the same passes give the same image bitwise, in-process or from a cluster whose
    passes finish in any order (:mod:`reference.distributed` buffers them).
    """

    def __init__(self, stages, settings: ReferenceSettings):
        self.stages, self.settings = list(stages), settings
        self.sums = {s: [None, None] for s in self.stages}   # per half: sum over passes of spp * image
        self.half_spp = [0, 0]
        self.nonfinite = {s: 0 for s in self.stages}
        self.pass_times: list[float] = []
        self.pass_spps: list[int] = []
        self.first_compiles, self.first_compile_s, self.warm_compiles = 0, 0.0, 0

    @property
    def passes(self) -> int:
        return len(self.pass_times)

    @property
    def spp_done(self) -> int:
        return sum(self.half_spp)

    def add(self, p: PassResult) -> None:
        """Add pass ``p`` (the next index)."""
        if p.index != self.passes:
            raise ValueError(f"pass {p.index} added after {self.passes} passes: add them in index order")
        spp = p.spp
        self.pass_times.append(p.seconds)
        self.pass_spps.append(spp)
        if p.index == 0:
            self.first_compiles, self.first_compile_s = p.compiled, p.compile_s
        elif spp == self.pass_spps[0]:
            self.warm_compiles += p.compiled
        half = p.index % 2
        self.half_spp[half] += spp
        for s in self.stages:
            img = p.images[s]
            self.nonfinite[s] += p.nonfinite[s]
            acc = self.sums[s][half]
            self.sums[s][half] = img.astype(np.float64) * spp if acc is None else acc + img * spp

    def state(self) -> tuple[dict, dict]:
        """What :meth:`restore` needs to go on from here: ``(arrays, meta)``, arrays the float64 sums
        (``<stage>.<half>``), meta the counts and timings (JSON types). A checkpoint stores both; restored,
        the next passes add to the same bits, so a resumed render's image equals an uninterrupted one."""
        arrays = {f"{s}.{h}": self.sums[s][h] for s in self.stages for h in (0, 1) if self.sums[s][h] is not None}
        meta = {"stages": self.stages, "half_spp": list(self.half_spp), "nonfinite": dict(self.nonfinite),
                "pass_times": list(self.pass_times), "pass_spps": list(self.pass_spps),
                "first_compiles": self.first_compiles, "first_compile_s": self.first_compile_s,
                "warm_compiles": self.warm_compiles}
        return arrays, meta

    @classmethod
    def restore(cls, settings: ReferenceSettings, arrays: dict, meta: dict) -> "PassSums":
        """The sums of :meth:`state` (its stages), ready for the next pass."""
        sums = cls(meta["stages"], settings)
        for s in sums.stages:
            sums.sums[s] = [arrays.get(f"{s}.0"), arrays.get(f"{s}.1")]
        sums.half_spp = [int(v) for v in meta["half_spp"]]
        sums.nonfinite = {s: int(meta["nonfinite"][s]) for s in sums.stages}
        sums.pass_times = [float(t) for t in meta["pass_times"]]
        sums.pass_spps = [int(n) for n in meta["pass_spps"]]
        sums.first_compiles, sums.first_compile_s = int(meta["first_compiles"]), float(meta["first_compile_s"])
        sums.warm_compiles = int(meta["warm_compiles"])
        return sums

    def running(self) -> dict:
        """stage -> the mean of the passes so far (float32), as the result's ``image`` is formed."""
        return {s: _mean(self.sums[s], self.spp_done) for s in self.stages}

    def below_noise_target(self) -> bool:
        """After an odd pass: is every stage's noise estimate below ``settings.target_noise_relmse``?"""
        target = self.settings.target_noise_relmse
        return (target is not None and self.passes % 2 == 0
                and all(_noise(self.sums[s], self.half_spp) < target for s in self.stages))

    def results(self, method: str, total_s: float, width: int, height: int) -> dict[str, "ReferenceResult"]:
        """stage -> :class:`ReferenceResult` of the passes added."""
        if any(self.nonfinite.values()):
            print(f"reference: warning: NaN/Inf pixel values replaced by 0 ({method}): "
                  + ", ".join(f"{s} {n}" for s, n in self.nonfinite.items() if n), file=sys.stderr)
        spp_done, half_spp, pass_times, pass_spps = self.spp_done, self.half_spp, self.pass_times, self.pass_spps
        # Warm passes: every pass after the first with the same spp (a shorter last pass is left out).
        warm = [(t, n) for t, n in zip(pass_times[1:], pass_spps[1:]) if n == pass_spps[0]]
        warm_s = float(np.mean([t for t, _ in warm])) if warm else float("nan")
        timings = {
            "first_pass_s": pass_times[0],
            "warm_pass_s": warm_s,
            "total_s": total_s,
            "samples_per_s": (width * height * pass_spps[0] / warm_s) if warm else float("nan"),
            "first_compiles": self.first_compiles,
            "first_compile_s": self.first_compile_s,
            "warm_compiles": self.warm_compiles,
            "passes": self.passes,
        }
        settings_dict = {**asdict(self.settings), "integrator_version": INTEGRATOR_VERSION, "method": method}
        results = {}
        for s in self.stages:
            a = (self.sums[s][0] / half_spp[0]).astype(np.float32)
            b = (self.sums[s][1] / half_spp[1]).astype(np.float32)
            image = _mean(self.sums[s], spp_done)
            results[s] = ReferenceResult(
                stage=s, image=image, half_a=a, half_b=b,
                noise_relmse=noise_relmse(a, b, image, spp_a=half_spp[0], spp_b=half_spp[1]),
                spp=spp_done, half_spp=(half_spp[0], half_spp[1]), passes=self.passes,
                nonfinite=self.nonfinite[s], method=method, variant=mi.variant(), timings=dict(timings),
                settings=dict(settings_dict))
        return results


def render_reference_stages(scene, stages, settings: ReferenceSettings | None = None, *,
                            progress: bool = True, on_pass=None, passes=None,
                            checkpoint=None) -> dict[str, ReferenceResult]:
    """Render reference images of several stages from one set of progressive passes.

    Parameters
    ----------
    scene : mitsuba.Scene
        A loaded scene (``reference.load_scene``); its film gives the resolution.
    stages : iterable of str
        Stages from :data:`STAGES`.
    settings : ReferenceSettings, optional
        Default ``ReferenceSettings()``.
    progress : bool
        Show a tqdm progress bar on stderr (default True).
    on_pass : callable, optional
        Called after each pass as ``on_pass(index, spp_done, target_spp, images)``: the pass index (from 0),
        the samples per pixel rendered so far, ``settings.spp``, and ``images`` (stage -> HxWx3 float32, the
        running estimate: the mean of the passes so far, computed as the result's ``image`` is, so the last
        call's image equals it). A progressive display or a verify stream reads it. Returning ``False``
        stops the render after this pass (after the second when asked at the first: the result needs both
        halves); the result then holds the samples rendered. Any other return value (``None`` too) goes
        on. Not given: no running estimate is formed.
    passes : sequence of int, optional
        Samples per pixel of each pass, adding up to ``settings.spp`` (e.g. :func:`growing_passes`);
        default ``pass_spp`` each. Pass ``i`` uses :func:`pass_seed` ``(seed, i)`` whatever its size, so
        the same layout, spp and seed give the same image.
    checkpoint : object, optional
        Keeps the completed passes of a render that may be interrupted (e.g.
        :class:`reference.cache.PassCheckpoint`): ``checkpoint.load(stages, settings, layout)`` returns the
        :class:`PassSums` of an earlier, interrupted run of the same render (or None), which this one goes on
        from; ``checkpoint.save(sums)`` is called after a pass when the time since the last save is ten times
        what a save takes (so saving costs at most a tenth of the render), and on an interrupt
        (``KeyboardInterrupt``, the CLI's SIGTERM too) before it propagates. The image is the same bits as an
        uninterrupted render's. Only for renders of a fixed spp (no time budget, noise target or ``on_pass``).

    Returns
    -------
    dict
        stage -> :class:`ReferenceResult` (all with the same spp, passes and timings).

    Raises
    ------
    UserError
        For an unknown stage, a bad setting, ``translucent`` on a scene without media, or content the
        reference cannot render.

    See Also
    --------
    reference.distributed.render_reference_stages_on : the same passes as tasks on a Dask cluster, merged in
        the same order: the same image bitwise.
    """
    settings = (settings or ReferenceSettings()).validate()
    stages = check_stages(stages)
    plan = _plan(scene, stages, settings)
    layout = pass_layout(settings, passes)
    film = scene.sensors()[0].film()
    width, height = (int(v) for v in film.crop_size())
    check_memory(plan, layout, width, height)           # before the first pass allocates anything

    if checkpoint is not None and on_pass is not None:
        raise ValueError("render_reference_stages: a checkpoint needs no on_pass")
    sums, saver = resume_passes(checkpoint, stages, settings, layout)
    stop = False                                        # on_pass asked to stop
    t_start = time.perf_counter() - sum(sums.pass_times)
    bar = tqdm(total=settings.spp, initial=sums.spp_done, unit="spp", file=sys.stderr, disable=not progress,
               leave=False, desc=f"reference {'+'.join(stages)} ({plan.method})")
    try:
        with bar:
            for index, spp in enumerate(layout):
                if index < sums.passes:
                    continue                            # restored from the checkpoint
                elapsed = time.perf_counter() - t_start
                if settings.time_budget_s is not None and index >= 2:
                    per_sample = float(np.mean([t / n for t, n in zip(sums.pass_times[1:], layout[1:index])]))
                    if elapsed + per_sample * spp > settings.time_budget_s:
                        break
                p = render_pass(scene, plan, index, spp, settings.seed)
                sums.add(p)
                bar.update(p.spp)
                saver.after_pass(sums, last=index == len(layout) - 1)
                if on_pass is not None:
                    stop = on_pass(index, sums.spp_done, settings.spp, sums.running()) is False or stop
                    if stop and index >= 1:
                        break
                if sums.below_noise_target():
                    break
    except KeyboardInterrupt:
        saver.save(sums)                                # the passes done so far: a re-run goes on from them
        raise
    return sums.results(plan.method, time.perf_counter() - t_start, width, height)


def resume_passes(checkpoint, stages, settings: ReferenceSettings, layout) -> tuple["PassSums", "PassSaver"]:
    """The pass sums to start from (those an interrupted run kept in ``checkpoint``, said on stderr, else
    empty) and the saver of later checkpoints: one home for the in-process and the cluster render."""
    if checkpoint is not None and (settings.time_budget_s is not None or settings.target_noise_relmse is not None):
        raise ValueError("a reference checkpoint needs a fixed spp (no time budget or noise target)")
    sums = checkpoint.load(stages, settings, layout) if checkpoint is not None else None
    if sums is not None:
        print(f"reference: resuming from the {sums.passes} of {len(layout)} passes an interrupted run kept",
              file=sys.stderr)
    sums = sums or PassSums(stages, settings)
    return sums, PassSaver(checkpoint, sums.passes)


class PassSaver:
    """When to save a checkpoint (:func:`render_reference_stages`): after a pass once ten times the last
    save's duration has passed since it (not after the last pass: the result is stored then), and on demand."""

    def __init__(self, checkpoint, saved_passes: int):
        self.checkpoint, self.saved = checkpoint, saved_passes
        self.last_end, self.cost = time.perf_counter(), 0.0

    def save(self, sums: PassSums) -> None:
        if self.checkpoint is None or sums.passes <= self.saved:
            return
        t0 = time.perf_counter()
        self.checkpoint.save(sums)
        self.saved, self.last_end = sums.passes, time.perf_counter()
        self.cost = self.last_end - t0

    def after_pass(self, sums: PassSums, *, last: bool) -> None:
        if self.checkpoint is not None and not last and time.perf_counter() - self.last_end >= 10 * self.cost:
            self.save(sums)


def _mean(sums_pair, spp_done: int) -> np.ndarray:
    """The mean of the passes so far from the halves' sums (the second may not exist yet), float32."""
    total = sums_pair[0] if sums_pair[1] is None else sums_pair[0] + sums_pair[1]
    return (total / spp_done).astype(np.float32)


def _noise(sums_pair, half_spp) -> float:
    a, b = sums_pair[0] / half_spp[0], sums_pair[1] / half_spp[1]
    image = (sums_pair[0] + sums_pair[1]) / sum(half_spp)
    return noise_relmse(a, b, image, spp_a=half_spp[0], spp_b=half_spp[1])


def render_reference(scene, stage: str, settings: ReferenceSettings | None = None, *,
                     progress: bool = True, checkpoint=None) -> ReferenceResult:
    """Render the reference image of one stage; see :func:`render_reference_stages`.

    Examples
    --------
    >>> import reference
    >>> reference.use_variant()                                              # doctest: +SKIP
    >>> scene = reference.load_scene("scenes/cornell.xml", res=(64, 64))    # doctest: +SKIP
    >>> r = render_reference(scene, "direct", ReferenceSettings(spp=64))    # doctest: +SKIP
    >>> r.image.shape, r.noise_relmse                                        # doctest: +SKIP
    ((64, 64, 3), 1.2e-05)
    """
    return render_reference_stages(scene, [stage], settings, progress=progress, checkpoint=checkpoint)[stage]
