"""The media of translucent objects, as the fast path reads them from a loaded scene.

Which shapes are translucent is :func:`reference.media.translucent_shapes` (the one place that says so);
this module reads each one's homogeneous interior medium into :class:`TranslucentMedium` -- extinction
``sigma_t`` (the scene's ``scale`` applied) and single-scattering albedo, RGB, the two parameters of the
dipole (:mod:`approx.dipole`, Jensen et al. 2001) -- and validates them, from the scene file and from edits
alike (:meth:`TranslucentMedium.edited`).
"""
from __future__ import annotations

from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError
from reference.media import translucent_shapes

__all__ = ["TranslucentMedium", "medium_of", "translucent_objects"]


@dataclass(frozen=True)
class TranslucentMedium:
    """Optical parameters of one translucent object (per unit length, scale applied), RGB."""
    sigma_t: np.ndarray
    albedo: np.ndarray

    @property
    def mean_free_path(self) -> float:
        """Mean free path of the densest channel."""
        return float(1.0 / np.max(self.sigma_t))

    def edited(self, where: str, *, albedo=None, sigma_t=None) -> "TranslucentMedium":
        """This medium with ``albedo`` and/or ``sigma_t`` (a float or 3 floats) replaced.

        Raises
        ------
        UserError
            For values outside the model; ``where`` names the object in the message.
        """
        def rgb(value, name):
            v = np.broadcast_to(np.asarray(value, dtype=np.float64).reshape(-1), (3,)).copy()
            bad = np.any(v < 0) or np.any(v > 1) if name == "albedo" else np.any(v <= 0)
            if not np.all(np.isfinite(v)) or bad:
                want = "in [0, 1]" if name == "albedo" else "> 0"
                raise UserError(where, f"{name} = {v.tolist()} is not {want}", f"give {name} {want}")
            return v
        a = rgb(albedo, "albedo") if albedo is not None else self.albedo
        st = rgb(sigma_t, "sigma_t") if sigma_t is not None else self.sigma_t
        return TranslucentMedium(st, a)


def medium_of(shape) -> TranslucentMedium | None:
    """The interior medium of a translucent shape, or None for an opaque one.

    Raises
    ------
    UserError
        For parameters outside the model (albedo outside [0, 1], sigma_t <= 0, not finite).
    """
    medium = shape.interior_medium()
    if medium is None:
        return None
    params = mi.traverse(medium)
    keys = list(params.keys())

    def rgb(prefix):
        key = next((k for k in keys if k.startswith(prefix)), None)
        if key is None:
            raise UserError(f"shape '{shape.id()}'", f"its medium has no {prefix} parameter",
                            "use a homogeneous medium with rgb sigma_t and albedo")
        v = np.array(params[key], dtype=np.float64).reshape(-1)
        return np.broadcast_to(v, (3,)).copy() if v.size in (1, 3) else v[:3]

    scale = float(np.array(params["scale"]).reshape(-1)[0]) if "scale" in keys else 1.0
    sigma_t, albedo = rgb("sigma_t") * scale, rgb("albedo")
    where = f"shape '{shape.id()}' (medium)"
    if not np.all(np.isfinite(sigma_t)) or np.any(sigma_t <= 0):
        raise UserError(where, f"sigma_t * scale = {sigma_t.tolist()} is not > 0", "give sigma_t > 0 and scale > 0")
    if not np.all(np.isfinite(albedo)) or np.any(albedo < 0) or np.any(albedo > 1):
        raise UserError(where, f"albedo = {albedo.tolist()} is outside [0, 1]", "give albedo in [0, 1]")
    return TranslucentMedium(sigma_t=sigma_t, albedo=albedo)


def translucent_objects(scene_data) -> list[int]:
    """Object ids of the translucent shapes (:func:`reference.media.translucent_shapes`)."""
    return translucent_shapes(scene_data.shapes)
