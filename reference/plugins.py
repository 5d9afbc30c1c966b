"""Registration of every Python plugin of matedit for the current Mitsuba variant.

Each plugin module defines its class inside a factory (classes bind to the variant active when they are
created) and exposes ``register()``; this list is the one place that names them.
"""
from __future__ import annotations


def register_all() -> None:
    from . import phong, integrators
    phong.register()
    integrators.register()
