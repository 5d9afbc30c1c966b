"""Registration of every Python plugin of matedit for the current Mitsuba variant.

Each plugin module defines its class inside a factory (classes bind to the variant active when they are
created) and exposes ``register()``; this list is the one place that names them.
"""
from __future__ import annotations

from . import integrators, phong


def register_all() -> None:
    phong.register()
    integrators.register()
