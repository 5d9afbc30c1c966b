"""Honest timing of Dr.Jit work (shared by reference/ and approx/): wall time around a forced evaluation, and the kernels it compiled.

DESIGN.md section 2: time after warm-up, and report first-run (compile) time separately. :class:`StageTimer`
records, per named stage, the first run and the latest warm run, each with the number of kernels that were
*compiled* while it ran (launched kernels not found in Dr.Jit's in-memory cache; a kernel loaded from the
disk cache ``~/.drjit`` counts, with its small load time) and the time spent compiling them.
"""
from __future__ import annotations

import time
from contextlib import contextmanager

import drjit as dr

__all__ = ["KernelCounter", "StageTimer", "count_compiled"]


def _history_supported() -> bool:
    return hasattr(dr, "kernel_history") and hasattr(dr.JitFlag, "KernelHistory")


def count_compiled(history) -> tuple[int, float, int, int]:
    """Kernels compiled among ``dr.kernel_history()`` entries.

    Returns
    -------
    compiled : int
        JIT kernels not found in Dr.Jit's in-memory kernel cache: compiled afresh, or loaded from the disk
        cache (``~/.drjit``). A warm re-run must have 0.
    compile_s : float
        Seconds of code generation and back-end compilation (or disk load) of those.
    from_disk : int
        How many of them came from the disk cache.
    launched : int
        JIT kernels launched in all (other entries -- memory copies, aggregates -- are no kernels).
    """
    jit = [k for k in history if k.get("type") == dr.KernelType.JIT]
    # Dr.Jit 1.5 flags: a fresh compile has cache_hit 0; a load from the disk cache has cache_hit 1 and
    # cache_disk 1; a hit in the in-memory cache has cache_hit 1 and cache_disk 0.
    from_disk = [k for k in jit if k.get("cache_hit") and k.get("cache_disk")]
    missed = [k for k in jit if not k.get("cache_hit")] + from_disk
    ms = sum((k.get("codegen_time") or 0.0) + (k.get("backend_time") or 0.0) for k in missed)
    return len(missed), ms / 1000.0, len(from_disk), len(jit)


#: Entry lists of the active :class:`KernelCounter` s, outermost first.
_ACTIVE: list[list] = []


def _drain() -> list:
    """Take Dr.Jit's kernel history (which reading clears) and hand it to every active counter."""
    entries = dr.kernel_history() if _history_supported() else []
    for sink in _ACTIVE:
        sink.extend(entries)
    return entries


class KernelCounter:
    """Context manager recording the kernels Dr.Jit launches inside it; counters nest.

    Reading ``dr.kernel_history()`` clears it, so every counter drains it through one place and shares what it
    drained with the counters around it: an outer counter sees the kernels of the inner ones.

    Examples
    --------
    >>> with KernelCounter() as kernels:                          # doctest: +SKIP
    ...     renderer.set_material("floor", kd=0.2); renderer.render("direct")
    >>> kernels.compiled                                          # doctest: +SKIP
    0
    """

    def __enter__(self) -> "KernelCounter":
        self.entries: list = []
        if _history_supported():
            _drain()                                  # what came before belongs to the outer counters
            self._previous = dr.flag(dr.JitFlag.KernelHistory)
            dr.set_flag(dr.JitFlag.KernelHistory, True)
        _ACTIVE.append(self.entries)
        return self

    def __exit__(self, *exc) -> None:
        if _history_supported():
            _drain()
        # By identity: ``list.remove`` compares by value, and two counters' lists are equal while empty.
        for i in range(len(_ACTIVE) - 1, -1, -1):
            if _ACTIVE[i] is self.entries:
                del _ACTIVE[i]
                break
        if _history_supported():
            dr.set_flag(dr.JitFlag.KernelHistory, self._previous)

    @property
    def compiled(self) -> int:
        """Kernels compiled (not found in the in-memory cache) since the counter was entered; see
        :func:`count_compiled`."""
        return count_compiled(self.entries)[0]

    @property
    def launched(self) -> int:
        return count_compiled(self.entries)[3]


class StageTimer:
    """Per-stage wall times and kernel-compile counts.

    Attributes
    ----------
    records : dict
        ``stage -> {"first_s", "first_compiled", "first_compile_s", "last_s", "last_compiled",
        "last_compile_s", "last_kernels", "runs"}`` (``*_compiled``: kernels not in the in-memory cache,
        see :func:`count_compiled`; ``last_kernels``: kernels launched). ``last_*`` is the latest run; after the first run it is a warm run
        when ``last_compiled`` is 0.
    listeners : list of callable
        ``listener(stage, event, seconds)`` is called as each timed stage starts (``event`` ``"start"``,
        ``seconds`` 0) and ends (``"end"``, its wall time): how a long cold start shows its progress (the
        studio's progress bar, :class:`edit.session.EditSession`'s ``progress``). A listener must be quick and
        must not raise.
    """

    def __init__(self):
        self.records: dict[str, dict] = {}
        self.listeners: list = []

    @contextmanager
    def __call__(self, stage: str):
        """Time the body; it must force its results (``dr.eval``); the timer syncs the device."""
        for listener in self.listeners:
            listener(stage, "start", 0.0)
        with KernelCounter() as kernels:
            dr.sync_thread()
            t0 = time.perf_counter()
            try:
                yield
                dr.sync_thread()
            finally:
                elapsed = time.perf_counter() - t0
        for listener in self.listeners:
            listener(stage, "end", elapsed)
        compiled, compile_s, _, launched = count_compiled(kernels.entries)
        rec = self.records.setdefault(stage, {"runs": 0})
        if rec["runs"] == 0:
            rec.update(first_s=elapsed, first_compiled=compiled, first_compile_s=compile_s)
        rec.update(last_s=elapsed, last_compiled=compiled, last_compile_s=compile_s, last_kernels=launched)
        rec["runs"] += 1

    def summary(self) -> dict:
        """A copy of :attr:`records`, for sidecars."""
        return {k: dict(v) for k, v in self.records.items()}
