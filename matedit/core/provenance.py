"""Provenance for output sidecars: which code, libraries, variant and machine produced a result.

:func:`provenance` is cheap (the git and device look-ups run once per process) and imports neither Mitsuba
nor Dr.Jit: versions come from the installed package metadata, and the variant and thread count are read
from those modules only if the caller has already imported them.
"""
from __future__ import annotations

import datetime
import functools
import importlib.metadata
import os
import platform
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from matedit import __version__

__all__ = ["provenance", "git_state", "device_name"]

_REPO_ROOT = Path(__file__).resolve().parents[2]  # the folder that holds the matedit package


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(["git", "-C", str(_REPO_ROOT), *args], capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def git_state() -> tuple[str, bool | None]:
    """The commit of the checkout this package lives in, and whether tracked files differ from it.

    Returns
    -------
    commit : str
        The full hash of ``HEAD``, or ``"unknown"`` if this is not a git checkout of matedit (e.g. an
        installed copy), git is missing, or there are no commits yet.
    dirty : bool or None
        True if tracked files have uncommitted changes (untracked files do not count); None if unknown.

    Notes
    -----
    Cached for the life of the process.
    """
    top = _git("rev-parse", "--show-toplevel")
    # Only trust a repository whose root is the folder holding this package: an installed copy inside some
    # other checkout (a venv in a repo) must not report that repo's commit.
    if top is None or Path(top).resolve() != _REPO_ROOT:
        return "unknown", None
    commit = _git("rev-parse", "--verify", "--quiet", "HEAD^{commit}")
    if not commit:
        return "unknown", None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return commit, (None if status is None else bool(status))


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "Hardware"):
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _gpu_name() -> str:
    try:
        res = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10, check=False)
        names = [n.strip() for n in res.stdout.splitlines() if n.strip()] if res.returncode == 0 else []
    except (OSError, subprocess.SubprocessError):
        names = []
    if not names:
        return "cuda (GPU name unknown)"
    # Dr.Jit uses device 0 unless told otherwise.
    return names[0] if len(names) == 1 else f"{names[0]} (device 0 of {len(names)})"


@functools.lru_cache(maxsize=4)
def device_name(variant: str | None = None) -> str:
    """A human-readable name of the device a variant runs on.

    Parameters
    ----------
    variant : str, optional
        A Mitsuba variant name. ``cuda_*`` variants report the GPU (from ``nvidia-smi``); anything else
        reports the CPU model from ``/proc/cpuinfo`` and the logical core count.

    Returns
    -------
    str
        E.g. ``"AMD EPYC 7B13 (2 logical cores)"`` or ``"NVIDIA H100 80GB HBM3"``.
    """
    if variant and variant.startswith("cuda"):
        return _gpu_name()
    return f"{_cpu_model()} ({os.cpu_count() or '?'} logical cores)"


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _current_variant() -> str | None:
    mi = sys.modules.get("mitsuba")
    try:
        return mi.variant() if mi is not None else None
    except Exception:  # noqa: BLE001 -- a half-initialised mitsuba must not break a sidecar
        return None


def provenance(variant: str | None = None) -> dict[str, Any]:
    """Everything a sidecar needs to say where a result came from.

    Parameters
    ----------
    variant : str, optional
        The Mitsuba variant used. Default: Mitsuba's current variant if ``mitsuba`` is imported and one is
        set, else None.

    Returns
    -------
    dict
        ``git_commit`` (str, ``"unknown"`` outside a checkout), ``git_dirty`` (bool or None),
        ``matedit_version``, ``mitsuba_version``, ``drjit_version``, ``numpy_version``,
        ``python_version`` (str, None if not installed), ``variant`` (str or None), ``device`` (str),
        ``threads`` (Dr.Jit's thread count if drjit is imported, else the CPU count), ``hostname``,
        ``timestamp`` (UTC, ISO 8601 ``YYYY-MM-DDTHH:MM:SSZ``).

    Examples
    --------
    >>> provenance("llvm_ad_rgb")["variant"]
    'llvm_ad_rgb'
    """
    if variant is None:
        variant = _current_variant()
    commit, dirty = git_state()
    dr = sys.modules.get("drjit")
    try:
        threads = int(dr.thread_count()) if dr is not None else os.cpu_count()
    except Exception:  # noqa: BLE001
        threads = os.cpu_count()
    return {
        "git_commit": commit,
        "git_dirty": dirty,
        "matedit_version": __version__,
        "mitsuba_version": _version("mitsuba"),
        "drjit_version": _version("drjit"),
        "numpy_version": _version("numpy"),
        "python_version": platform.python_version(),
        "variant": variant,
        "device": device_name(variant),
        "threads": threads,
        "hostname": socket.gethostname(),
        "timestamp": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
