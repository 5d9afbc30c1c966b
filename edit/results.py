"""What an edit produces: an object's spatially varying BRDF map, what an edit did to each object, and the
outcome of one paint (returned by :meth:`edit.session.EditSession.apply_paint`).

Kept apart from the session so that the plans (:mod:`edit.direct`, :mod:`edit.indirect`), the maps and the
scene writer share these types without importing the session.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ObjectMap", "ObjectEdit", "EditResult"]


@dataclass
class ObjectMap:
    """A spatially varying Phong BRDF of one object.

    Attributes
    ----------
    kind : str
        ``bitmap`` (``kd``, ``ks`` are (S, S, 3), row ``j`` at ``v = (j + 0.5) / S``) or ``vertex`` ((V, 3)).
    kd, ks : numpy.ndarray
    alpha : float
    """
    kind: str
    kd: np.ndarray
    ks: np.ndarray
    alpha: float

    def copy(self) -> "ObjectMap":
        return ObjectMap(self.kind, self.kd.copy(), self.ks.copy(), float(self.alpha))


@dataclass
class ObjectEdit:
    """What an edit did to one object (for sidecars, warnings and the scene writer).

    ``option`` is the solve's (:data:`edit.solve.OPTIONS`: ``diffuse``, ``specular`` or ``joint``, which
    parameters of the map changed); the indirect edit's sources are ``diffuse``.
    """
    object_id: int
    name: str
    mode: str
    option: str
    alpha: float
    painted_pixels: int
    edit_samples: int
    predicted_delta_e_median: float | None   # direct: the linear model's; indirect: None (no prediction)
    clamped_fraction: float
    receivers: list = field(default_factory=list)
    info: dict = field(default_factory=dict)


@dataclass
class EditResult:
    """The outcome of :meth:`EditSession.apply_paint`."""
    edits: list
    warnings: list
    before: np.ndarray
    after: np.ndarray
    timings: dict
    painted_delta_e: dict
