"""The per-object material table: Phong parameters an edit can change without recompiling a kernel.

The fast path shades with the BRDF of DESIGN.md section 3 (``reference.phong``). Its parameters reach the
shading kernels in two ways:
- :class:`~approx.surface.SurfacePoints` carry the scene's own ``kd``, ``ks``, ``alpha`` at every point
  (textures evaluated where the scene has them, the object's constant otherwise);
- this table holds, per object (index in ``scene.shapes()``), a *current* ``kd``, ``ks``, ``alpha`` and an
  ``override`` bit mask saying which of them replace the points' own values.

:meth:`MaterialTable.resolve` combines both by a gather on the object id. All table values are Dr.Jit
arrays (data, not literals baked into a kernel: DESIGN.md section 2), so :meth:`MaterialTable.set` followed
by a re-shade runs the kernels already compiled for the previous shade.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError
from reference.phong import is_phong, parameter_ranges

__all__ = ["PARAMETERS", "MaterialTable", "constant_value", "is_textured"]

#: The Phong parameters, in the order of the override bits (bit 0 = kd, 1 = ks, 2 = alpha).
PARAMETERS = ("kd", "ks", "alpha")
_BIT = {name: 1 << i for i, name in enumerate(PARAMETERS)}
#: Tolerance of the energy check ``kd + ks <= 1`` (float32 sums of admissible values, e.g. 0.4 + 0.6).
_SUM_TOL = 1e-6


def is_textured(texture) -> bool:
    """Whether a Mitsuba texture varies over the surface (``bitmap``, ``mesh_attribute``)."""
    # MeshAttribute reports is_spatially_varying() == False although it varies per vertex.
    return texture.class_name() == "MeshAttribute" or bool(texture.is_spatially_varying())


def constant_value(texture, channels: int) -> np.ndarray:
    """The value of a constant texture: shape (3,) for ``channels=3``, (1,) for ``channels=1``."""
    si = dr.zeros(mi.SurfaceInteraction3f, 1)
    if channels == 1:
        return np.array(texture.eval_1(si), dtype=np.float64).reshape(1)
    return np.array(texture.eval(si), dtype=np.float64).reshape(3)


def _check(where: str, kd: np.ndarray, ks: np.ndarray, alpha: float) -> None:
    """Refuse parameters outside DESIGN.md section 3 (never rescale silently)."""
    for label, v in (("kd", kd), ("ks", ks)):
        if not (np.all(np.isfinite(v)) and np.all(v >= 0.0) and np.all(v <= 1.0)):
            raise UserError(where, f"{label} = {v.tolist()} is outside [0, 1]",
                            f"give {label} with every channel in [0, 1]")
    if np.any(kd.astype(np.float32) + ks.astype(np.float32) > 1.0 + _SUM_TOL):
        raise UserError(where, f"kd + ks = {(kd + ks).tolist()} exceeds 1 (the BRDF would create energy)",
                        "lower kd or ks so that kd + ks <= 1 in every channel")
    if not (np.isfinite(alpha) and alpha > 0.0):
        raise UserError(where, f"alpha = {alpha} is not a finite number > 0", "give a Phong exponent > 0")


def _rgb(value, name: str, where: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3:
        raise UserError(where, f"{name} needs 1 or 3 values, got {v.size}", f"give {name} as a float or an RGB triple")
    return v


class MaterialTable:
    """Per-object Phong parameters, as Dr.Jit arrays indexed by object id.

    Parameters
    ----------
    shapes : sequence of mi.Shape
        The scene's shapes; object id ``i`` is ``shapes[i]``.

    Attributes
    ----------
    names : list of str
        Object names (the shapes' ids).
    reflects : numpy.ndarray of bool
        Whether the object has a ``phong`` BSDF. Others (a ``null`` boundary of a translucent object) reflect
        nothing here: kd = ks = 0.
    textured : numpy.ndarray of bool, shape (n, 3)
        Whether ``kd``, ``ks``, ``alpha`` of the object vary over its surface in the scene.
    base_kd, base_ks, base_alpha : mi.Color3f, mi.Color3f, mi.Float
        The scene's constants per object (0 where textured or not Phong), used to fill
        :class:`~approx.surface.SurfacePoints`.
    kd, ks, alpha : mi.Color3f, mi.Color3f, mi.Float
        The current table values (the scene's constants until :meth:`set` changes them).
    override : mi.UInt32
        Per object, bit ``i`` set: parameter ``PARAMETERS[i]`` comes from the table, not from the points.
    """

    def __init__(self, shapes):
        n = len(shapes)
        self._shapes = list(shapes)
        self.names = [s.id() or f"shape{i}" for i, s in enumerate(shapes)]
        self.reflects = np.zeros(n, dtype=bool)
        self.textured = np.zeros((n, 3), dtype=bool)
        kd = np.zeros((n, 3))
        ks = np.zeros((n, 3))
        alpha = np.ones(n)
        for i, shape in enumerate(shapes):
            bsdf = shape.bsdf()
            if bsdf is None or not is_phong(bsdf):
                continue
            self.reflects[i] = True
            for j, (name, channels) in enumerate((("kd", 3), ("ks", 3), ("alpha", 1))):
                texture = getattr(bsdf, name)
                if is_textured(texture):
                    self.textured[i, j] = True
                else:
                    value = constant_value(texture, channels)
                    if name == "kd":
                        kd[i] = value
                    elif name == "ks":
                        ks[i] = value
                    else:
                        alpha[i] = value[0]
        self._base = (kd, ks, alpha)
        self.base_kd, self.base_ks, self.base_alpha = self._to_jit(kd, ks, alpha)
        self._current = [kd.copy(), ks.copy(), alpha.copy()]
        self._override = np.zeros(n, dtype=np.uint32)
        self._upload()

    # -- arrays -----------------------------------------------------------------------------------

    @staticmethod
    def _to_jit(kd, ks, alpha):
        # Copies of host data: evaluated arrays, never literals, even for a one-object scene.
        out = (mi.Color3f(np.ascontiguousarray(kd.T, dtype=np.float32)),
               mi.Color3f(np.ascontiguousarray(ks.T, dtype=np.float32)),
               mi.Float(np.ascontiguousarray(alpha, dtype=np.float32)))
        dr.make_opaque(*out)
        return out

    def _upload(self) -> None:
        self.kd, self.ks, self.alpha = self._to_jit(*self._current)
        self.override = mi.UInt32(self._override)
        dr.make_opaque(self.override)

    def __len__(self) -> int:
        return len(self.names)

    # -- edits ------------------------------------------------------------------------------------

    def index(self, key) -> int:
        """Object id of ``key``: an id (int) or an object name (the shape's ``id`` in the scene)."""
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if 0 <= int(key) < len(self.names):
                return int(key)
            raise UserError(f"object {key}", f"there is no object with id {key} (the scene has {len(self)})",
                            f"give an id from 0 to {len(self) - 1} or a name: {', '.join(self.names)}")
        if key in self.names:
            return self.names.index(key)
        raise UserError(f"object '{key}'", "no shape of the scene has this id",
                        f"give one of {', '.join(self.names)}")

    def set(self, key, *, kd=None, ks=None, alpha=None) -> int:
        """Give object ``key`` constant parameters (those not given stay as they are).

        Parameters
        ----------
        key : int or str
            Object id or name.
        kd, ks : float or sequence of 3 floats, optional
            Diffuse and specular albedo, each channel in [0, 1], ``kd + ks <= 1``.
        alpha : float, optional
            Phong exponent, > 0.

        Returns
        -------
        int
            The object id.

        Raises
        ------
        UserError
            For an unknown object, an object without a ``phong`` BSDF, or parameters outside
            DESIGN.md section 3 (the resulting BRDF is checked with the parameters not given, where those
            are constants).
        """
        i = self.index(key)
        where = f"object '{self.names[i]}'"
        if not self.reflects[i]:
            raise UserError(where, "this object has no phong BSDF (it is a translucent boundary)",
                            "edit an object with a phong BSDF")
        new = [self._current[0][i].copy(), self._current[1][i].copy(), float(self._current[2][i])]
        if kd is not None:
            new[0] = _rgb(kd, "kd", where)
        if ks is not None:
            new[1] = _rgb(ks, "ks", where)
        if alpha is not None:
            new[2] = float(np.asarray(alpha, dtype=np.float64).reshape(-1)[0])
        # Where a parameter stays textured, kd + ks is checked against the texture's largest value.
        check_kd, check_ks = new[0], new[1]
        if kd is None and self._still_textured(i, "kd"):
            check_kd = self._texture_max(i, "kd")
        if ks is None and self._still_textured(i, "ks"):
            check_ks = self._texture_max(i, "ks")
        _check(where, new[0], new[1], new[2])
        _check(where, check_kd, check_ks, new[2])
        self._current[0][i], self._current[1][i], self._current[2][i] = new[0], new[1], new[2]
        for name, value in (("kd", kd), ("ks", ks), ("alpha", alpha)):
            if value is not None:
                self._override[i] |= _BIT[name]
        self._upload()
        return i

    def _still_textured(self, i: int, name: str) -> bool:
        return bool(self.textured[i, PARAMETERS.index(name)]) and not self._override[i] & _BIT[name]

    def _texture_max(self, i: int, name: str) -> np.ndarray:
        ranges = parameter_ranges(self._shapes[i].bsdf(), self._shapes[i])
        return np.asarray(ranges.kd_max if name == "kd" else ranges.ks_max, dtype=np.float64)

    def reset(self, key=None) -> None:
        """Return object ``key`` (default: every object) to the scene's own parameters."""
        indices = range(len(self)) if key is None else [self.index(key)]
        for i in indices:
            for j in range(3):
                self._current[j][i] = np.copy(self._base[j][i])
            self._override[i] = 0
        self._upload()

    def describe(self, key) -> dict:
        """The current parameters of an object, for sidecars: ``{"kd": [...] or "texture", ...}``."""
        i = self.index(key)
        out = {}
        for j, name in enumerate(PARAMETERS):
            if self.textured[i, j] and not self._override[i] & _BIT[name]:
                out[name] = "texture"
            else:
                v = self._current[j][i]
                out[name] = float(v) if name == "alpha" else [float(c) for c in v]
        return out

    # -- shading ----------------------------------------------------------------------------------

    def resolve(self, points):
        """The parameters to shade ``points`` with: the table's where overridden, else the points' own.

        Parameters
        ----------
        points : approx.surface.SurfacePoints

        Returns
        -------
        kd, ks : mi.Color3f
        alpha : mi.Float
            Zero (kd, ks) and one (alpha) at invalid points.
        """
        obj, active = points.object_id, points.valid
        bits = dr.gather(mi.UInt32, self.override, obj, active)
        kd = dr.select((bits & _BIT["kd"]) != 0, dr.gather(mi.Color3f, self.kd, obj, active), points.kd)
        ks = dr.select((bits & _BIT["ks"]) != 0, dr.gather(mi.Color3f, self.ks, obj, active), points.ks)
        alpha = dr.select((bits & _BIT["alpha"]) != 0, dr.gather(mi.Float, self.alpha, obj, active),
                          points.alpha)
        return kd, ks, dr.select(active, alpha, 1.0)
