"""The Mitsuba variant matedit runs on, and the registration of our plugins for it (DESIGN.md section 2).

Python plugins bind to the variant active when their class is created, so every variant gets its own
registration (:mod:`reference.plugins`); :func:`use_variant` does both, once per variant.
"""
from __future__ import annotations

import os

import mitsuba as mi

from matedit.core.errors import UserError

from .plugins import register_all

DEFAULT_VARIANT = "llvm_ad_rgb"
#: Variants our code is written for: RGB, JIT-compiled, differentiable (CPU and GPU).
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")

_registered: set[str] = set()


def use_variant(name: str | None = None) -> str:
    """Set the Mitsuba variant and register matedit's plugins for it.

    Parameters
    ----------
    name : str, optional
        ``llvm_ad_rgb`` (CPU) or ``cuda_ad_rgb`` (GPU). Default: ``$MATEDIT_VARIANT``, else ``llvm_ad_rgb``.

    Returns
    -------
    str
        The variant now active.

    Raises
    ------
    UserError
        For an unknown or unsupported variant, or one whose backend is missing on this machine.
    """
    source = "--variant" if name else "MATEDIT_VARIANT"
    name = name or os.environ.get("MATEDIT_VARIANT") or DEFAULT_VARIANT
    if name not in SUPPORTED_VARIANTS:
        raise UserError(f"{source}={name}", "this variant is not supported",
                        f"use one of {', '.join(SUPPORTED_VARIANTS)}")
    if mi.variant() != name:
        try:
            mi.set_variant(name)
        except Exception as exc:  # missing CUDA driver / libLLVM
            raise UserError(f"{source}={name}", f"the backend cannot start ({exc})",
                            "use llvm_ad_rgb on a machine without a GPU; for LLVM install libllvm19 "
                            "(apt-get install libllvm19) or set DRJIT_LIBLLVM_PATH") from None
    if name not in _registered:
        register_all()
        _registered.add(name)
    return name


def load_scene(path, **kwargs):
    """Load and validate a scene; see :func:`reference.scene.load_scene`."""
    return _load(path, **kwargs)
