"""Honest timing of Dr.Jit work: wall time around a forced evaluation, and the kernels it compiled.

DESIGN.md section 2: time after warm-up, and report first-run (compile) time separately. :class:`StageTimer`
records, per named stage, the first run and the latest warm run, each with the number of kernels that were
*compiled* while it ran (launched kernels not found in Dr.Jit's in-memory cache; a kernel loaded from the
disk cache ``~/.drjit`` counts, with its small load time) and the time spent compiling them.
"""
from __future__ import annotations

import time
from contextlib import contextmanager

import drjit as dr

__all__ = ["StageTimer", "count_compiled"]


def _history_supported() -> bool:
    return hasattr(dr, "kernel_history") and hasattr(dr.JitFlag, "KernelHistory")


def count_compiled(history) -> tuple[int, float]:
    """(kernels compiled, seconds spent compiling them) among ``dr.kernel_history()`` entries."""
    missed = [k for k in history if not k.get("cache_hit", True)]
    ms = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in missed)
    return len(missed), ms / 1000.0


class StageTimer:
    """Per-stage wall times and kernel-compile counts.

    Attributes
    ----------
    records : dict
        ``stage -> {"first_s", "first_compiled", "first_compile_s", "last_s", "last_compiled",
        "last_compile_s", "runs"}``. ``last_*`` is the latest run; after the first run it is a warm run
        when ``last_compiled`` is 0.
    """

    def __init__(self):
        self.records: dict[str, dict] = {}

    @contextmanager
    def __call__(self, stage: str):
        """Time the body; it must force its results (``dr.eval``); the timer syncs the device."""
        ok = _history_supported()
        if ok:
            previous = dr.flag(dr.JitFlag.KernelHistory)
            dr.kernel_history()                       # drop what came before
            dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.sync_thread()
        t0 = time.perf_counter()
        try:
            yield
            dr.sync_thread()
        finally:
            elapsed = time.perf_counter() - t0
            compiled, compile_s = count_compiled(dr.kernel_history()) if ok else (0, 0.0)
            if ok:
                dr.set_flag(dr.JitFlag.KernelHistory, previous)
            rec = self.records.setdefault(stage, {"runs": 0})
            if rec["runs"] == 0:
                rec.update(first_s=elapsed, first_compiled=compiled, first_compile_s=compile_s)
            rec.update(last_s=elapsed, last_compiled=compiled, last_compile_s=compile_s)
            rec["runs"] += 1

    def summary(self) -> dict:
        """A copy of :attr:`records`, for sidecars."""
        return {k: dict(v) for k, v in self.records.items()}
