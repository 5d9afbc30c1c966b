"""What an edit produces: an object's spatially varying BRDF map, what an edit did to each object, and the
outcome of one paint (returned by :meth:`edit.session.EditSession.apply_paint`).

Kept apart from the session so that the plans (:mod:`edit.direct`, :mod:`edit.indirect`), the maps and the
scene writer share these types without importing the session.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["VertexMesh", "ObjectMap", "ObjectEdit", "EditResult"]


@dataclass(frozen=True)
class VertexMesh:
    """The triangle mesh a ``vertex`` map lives on when it is not the shape's own (a regular subdivision of a
    coarse mesh, :class:`edit.maps.Subdivision`), in world space; the scene writer writes it as the shape.

    Attributes
    ----------
    positions : numpy.ndarray (V, 3)
    normals : numpy.ndarray (V, 3) or None
        Unit vertex normals (None: the shape had none, Mitsuba shades it flat).
    texcoords : numpy.ndarray (V, 2) or None
    faces : numpy.ndarray of uint32 (F, 3)
    """
    positions: np.ndarray
    normals: np.ndarray | None
    texcoords: np.ndarray | None
    faces: np.ndarray


@dataclass
class ObjectMap:
    """A spatially varying Phong BRDF of one object: ``kd``, ``ks`` and the exponent ``alpha`` as maps.

    Attributes
    ----------
    kind : str
        ``bitmap`` (``kd``, ``ks`` are (S, S, 3), row ``j`` at ``v = (j + 0.5) / S``) or ``vertex`` ((V, 3),
        one row per vertex of ``mesh``).
    kd, ks : numpy.ndarray
    alpha_map : numpy.ndarray
        The exponent per texel or vertex, (S, S, 1) or (V, 1); a number given here is broadcast to that
        shape (a uniform map).
    mesh : VertexMesh or None
        ``vertex`` maps on a subdivided mesh: the mesh whose vertices the rows are; None: the shape's own
        vertices (and always for ``bitmap``).
    """
    kind: str
    kd: np.ndarray
    ks: np.ndarray
    alpha_map: np.ndarray
    mesh: VertexMesh | None = None

    def __post_init__(self):
        a = np.asarray(self.alpha_map, dtype=np.float64)
        shape = self.kd.shape[:-1] + (1,)
        self.alpha_map = np.broadcast_to(a.reshape(shape) if a.size == int(np.prod(shape)) else a, shape).copy()

    @property
    def alpha(self) -> float:
        """A representative exponent for sidecars and messages: the map's median (its value where uniform; a
        local stroke leaves most of the surface at the old one)."""
        return float(np.median(self.alpha_map))

    def copy(self) -> "ObjectMap":
        return ObjectMap(self.kind, self.kd.copy(), self.ks.copy(), self.alpha_map.copy(), self.mesh)


@dataclass
class ObjectEdit:
    """What an edit did to one object (for sidecars, warnings and the scene writer).

    ``option`` is the solve's (:data:`edit.solve.OPTIONS`: ``diffuse``, ``specular`` or ``joint``, which
    parameters of the map changed), for the indirect edit's sources too (each solved like a direct edit).
    A medium edit of a translucent object (:mod:`edit.translucent`) has ``mode`` ``translucent``, ``option``
    ``albedo`` or ``albedo+sigma_t``, ``alpha`` None (no BRDF), and the media before and after in
    ``info["medium"]``.
    """
    object_id: int
    name: str
    mode: str
    option: str
    alpha: float | None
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
