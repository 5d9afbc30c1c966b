"""reference/: the scene semantics and the Mitsuba 3 ground truth.

- :func:`use_variant` picks the Mitsuba variant and registers our plugins (``phong`` and the reference
  integrators) for it. Everything calls it; so can a user's own script before ``mi.load_file``.
- :func:`load_scene` loads and validates a scene file (DESIGN.md section 3).
"""
from __future__ import annotations

from .scene import load_scene
from .variant import DEFAULT_VARIANT, SUPPORTED_VARIANTS, use_variant

__all__ = ["use_variant", "load_scene", "DEFAULT_VARIANT", "SUPPORTED_VARIANTS"]
