"""Validation of settings, in one way for every settings dataclass of matedit.

Settings come from the user (command line, scripts, a stroke log), so a bad value is a
:class:`~matedit.core.errors.UserError` that names the setting and the fix. Each concern has one frozen
dataclass with documented defaults (``approx.settings``, ``reference.render.ReferenceSettings``, the
editor's and the report's); each validates itself with :func:`need` in a ``validate()`` method that
returns ``self``, so ``Settings(...).validate()`` reads as one expression.
"""
from __future__ import annotations

import math

from .errors import UserError

__all__ = ["need", "need_int", "need_finite"]


def need(ok: bool, where: str, problem: str, fix: str) -> None:
    """Raise ``UserError(where, problem, fix)`` unless ``ok``."""
    if not ok:
        raise UserError(where, problem, fix)


def need_int(value, name: str, lo: int, hi: int, fix: str) -> None:
    """``value`` is a whole number (not a bool) in ``[lo, hi]``."""
    need(isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi, f"{name}={value}",
         f"must be a whole number from {lo:,} to {hi:,}", fix)


def need_finite(value, name: str, fix: str, *, lo: float | None = None, lo_open: bool = False,
                hi: float | None = None) -> None:
    """``value`` is a finite number, ``>= lo`` (``> lo`` with ``lo_open``) and ``<= hi`` where given."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value <= hi
    bound = "" if lo is None else (f" > {lo}" if lo_open else f" >= {lo}")
    bound += "" if hi is None else f" and <= {hi}"
    need(ok, f"{name}={value}", f"must be a finite number{bound}", fix)
