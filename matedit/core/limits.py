"""Resource limits checked before allocation: the memory a run would need against the memory there is.

One home for "how much memory may this process plan to use" (:func:`available_bytes`, :data:`SAFETY`)
and for the reference renders' own need (:func:`reference_bytes`, :func:`check_reference`); the fast path's
layout-derived estimate lives with its arrays (:mod:`approx.budget`) and reads the same
:func:`available_bytes`.

**Available memory.** ``MemAvailable`` of ``/proc/meminfo`` (what the kernel can hand out without
swapping), else the free physical pages; a cgroup (v2 ``memory.max`` or v1 ``memory.limit_in_bytes``) limit
less its current usage counts where it is lower. ``$MATEDIT_MEMORY_LIMIT`` (bytes, or with a ``K``/``M``/
``G``/``T`` suffix, ``KiB``.. accepted too) replaces all of that: a user's own cap, and what makes the
tests deterministic.

**A reference pass** (:func:`reference.render.render_pass`). Mitsuba's LLVM wavefront traces
``width x height x pass_spp`` lanes in one kernel; with Dr.Jit's symbolic loops the path state lives in
registers, so the lanes cost no memory of their own but their count must stay below 2^32 (Dr.Jit's array
limit, which Mitsuba refuses at). What is stored is per pixel:

=============================  ===========================  =========================================
what                           bytes per pixel              why
=============================  ===========================  =========================================
the film of one integrator     ``4 (C + 2)``                ``C`` channels (depthsplit: RGB and three
                                                            bins, 12; volpath: RGBA, 4), weight, alpha
its developed image            ``4 C``                      ``film.develop()``
its NumPy copy                 ``4 C`` per integrator       kept for the stage functions until the
                                                            pass ends (volpath: one per depth)
per stage: pass image          ``12 + 12``                  the slice and its finite copy
per stage: running sums        ``2 x 3 x 8``                float64 sum of each half
per stage: result              ``3 x 12``                   image, half_a, half_b (float32)
noise estimate                 ``4 x 24``                   float64 temporaries, one stage at a time
=============================  ===========================  =========================================

plus a fixed allowance for the compiled kernels and Mitsuba's scene-independent buffers
(:data:`REFERENCE_FIXED_BYTES`). ``tests/test_limits.py`` checks the model against the peak resident memory
a render really grows by, at two sizes.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

from .errors import UserError

__all__ = ["SAFETY", "MEMORY_ENV", "MAX_LANES", "REFERENCE_FIXED_BYTES", "available_bytes", "parse_bytes",
           "gib", "ReferenceNeed", "reference_bytes", "check_reference"]

#: Fraction of the available memory a run may plan to use (the rest: allocator slack, other stages).
SAFETY = 0.8

#: Environment variable that overrides the available memory (bytes; K/M/G/T suffixes).
MEMORY_ENV = "MATEDIT_MEMORY_LIMIT"

#: Lanes one Dr.Jit kernel launch may have (Mitsuba refuses a wavefront of 2^32 samples or more).
MAX_LANES = (1 << 32) - 1

#: Memory of a reference render that does not grow with the film: compiled kernels, Mitsuba's buffers.
REFERENCE_FIXED_BYTES = 64 << 20

_UNITS = {"": 1, "b": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_bytes(text: str, *, where: str = MEMORY_ENV) -> int:
    """``"512M"``, ``"2GiB"``, ``"3.5g"`` or ``"1073741824"`` as bytes; :class:`UserError` naming ``where``."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([kmgtKMGT]?)(?:i?[bB])?\s*", str(text))
    if not m or not math.isfinite(float(m.group(1))):
        raise UserError(f"{where}={text}", "is not an amount of memory",
                        "give bytes, or a number with K, M, G or T (e.g. 8G)")
    return int(float(m.group(1)) * _UNITS[m.group(2).lower()])


def _cgroup_room() -> int | None:
    """The cgroup's limit less its usage (v2, then v1); None without a limit."""
    for limit_path, usage_path in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(limit_path) as f:
                text = f.read().strip()
            if not text.isdigit():                  # "max": no limit at this level
                continue
            with open(usage_path) as f:
                used = int(f.read().strip())
            return int(text) - used
        except (OSError, ValueError):
            continue
    return None


def available_bytes() -> int:
    """Memory this process can be given now (module docstring): ``$MATEDIT_MEMORY_LIMIT`` if set, else
    ``MemAvailable`` (or the free pages), lowered to the cgroup's room where that is less."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        return parse_bytes(env)
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return 1 << 62                          # unknown: do not refuse
    room = _cgroup_room()
    if room is not None:
        avail = min(avail, room)
    return max(int(avail), 0)


def gib(b: float) -> str:
    """Bytes as ``"1.5 GiB"`` (``"12 MiB"`` below one GiB)."""
    return f"{b / 2 ** 30:.1f} GiB" if b >= 2 ** 30 else f"{b / 2 ** 20:.0f} MiB"


@dataclass(frozen=True)
class ReferenceNeed:
    """What one reference render of ``width x height`` needs: ``fixed + pixels * per_pixel`` bytes, and
    ``lanes`` Dr.Jit lanes in its largest pass."""
    width: int
    height: int
    per_pixel: int
    fixed: int
    lanes: int

    @property
    def total(self) -> int:
        return self.fixed + self.width * self.height * self.per_pixel


def reference_bytes(width: int, height: int, *, pass_spp: int, stages: int, method: str,
                    integrators: int = 1) -> ReferenceNeed:
    """The memory of a reference render (module docstring table).

    Parameters
    ----------
    width, height : int
        Film size.
    pass_spp : int
        Samples per pixel of the largest pass (the lanes of one kernel launch).
    stages : int
        Stages rendered together (each keeps its sums and result).
    method : str
        ``"depthsplit"`` (one integrator, 12 channels) or ``"volpath"`` (``integrators`` of 4 channels).
    integrators : int
        Integrators per pass (volpath: one per depth).
    """
    channels, count = (12, 1) if method == "depthsplit" else (4, max(1, int(integrators)))
    film = 4 * (channels + 2) + 4 * channels                   # one integrator at a time
    outputs = 4 * channels * count                             # every integrator's NumPy copy
    per_stage = 24 + 48 + 36
    per_pixel = film + outputs + int(stages) * per_stage + 4 * 24
    return ReferenceNeed(width=int(width), height=int(height), per_pixel=per_pixel, fixed=REFERENCE_FIXED_BYTES,
                         lanes=int(width) * int(height) * int(pass_spp))


def check_reference(need: ReferenceNeed, *, pass_spp: int, available: int | None = None) -> ReferenceNeed:
    """Refuse, before any pass, a reference whose pass has too many lanes or whose images do not fit.

    Raises
    ------
    matedit.core.errors.UserError
        Naming the pass size and the largest that fits, or ``--res`` and the largest square film that fits
        (with the memory needed and available).

    Returns
    -------
    ReferenceNeed
        ``need``, when it fits.
    """
    res = f"{need.width}x{need.height}"
    pixels = need.width * need.height
    if need.lanes > MAX_LANES:
        fit = MAX_LANES // max(pixels, 1)
        if fit >= 1:
            raise UserError(f"--res {res} with a pass size of {pass_spp} spp",
                            f"one pass would trace {need.lanes:,} samples at once, more than a Dr.Jit kernel's "
                            f"2^32 lanes", f"use a pass size (ReferenceSettings.pass_spp) of {fit} spp or less")
        side = int(math.isqrt(MAX_LANES))
        raise UserError(f"--res {res}", f"one pass of even 1 spp would trace {need.lanes // pass_spp:,} samples "
                        "at once, more than a Dr.Jit kernel's 2^32 lanes", f"use --res {side}x{side} or less")
    budget = int(SAFETY * (available_bytes() if available is None else available))
    if need.total <= budget:
        return need
    side = int(math.isqrt(max(budget - need.fixed, 0) // need.per_pixel))
    fix = (f"use --res {side}x{side} or less" if side >= 16 else
           "free memory (other programs) or raise MATEDIT_MEMORY_LIMIT, and retry")
    raise UserError(f"--res {res}", f"the reference render needs ~{gib(need.total)} and {gib(budget)} is available "
                    f"({need.per_pixel} bytes per pixel, matedit.core.limits)", fix)
