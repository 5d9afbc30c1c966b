"""The light model both renderers share: Mitsuba 3's ``point`` and ``spot`` emitters (DESIGN.md section 3).

Both are delta lights (a position, no area), specified by their radiant *intensity* ``I`` in W/sr (RGB):
- ``point``: ``I`` in every direction. Irradiance at distance ``d`` on a surface whose normal makes the
  angle ``theta`` with the direction to the light: ``E = I cos(theta) / d^2``.
- ``spot`` (``src/emitters/spot.cpp``): at the origin of its local frame, pointing along local ``+z``;
  intensity ``I * falloff(theta)`` with ``theta`` the angle to the axis and a *linear-in-angle* ramp::
      falloff(theta) = 1                                        theta <= beam_width
                       (cutoff - theta) / (cutoff - beam_width) beam_width < theta < cutoff
                       0                                        theta >= cutoff

  Defaults ``cutoff_angle = 20`` degrees, ``beam_width = cutoff_angle * 3/4``. Mitsuba compares cosines:
  full intensity where ``cos(theta) >= cos(beam_width)``, zero unless ``cos(theta) > cos(cutoff)``; so do we.

The functions take Python floats, NumPy arrays or Dr.Jit arrays (the fast renderer's), and return the same
kind. :func:`scene_lights` reads the lights of a loaded scene into plain dataclasses, and
:func:`incident_light` evaluates what Mitsuba's ``Emitter.sample_direction`` returns for a delta light, in
Dr.Jit, so the fast path's direct light is the reference's by construction (``tests/test_lights.py``).

References
----------
.. [1] Mitsuba 3, ``src/emitters/point.cpp`` and ``src/emitters/spot.cpp``.
.. [2] Pharr, Jakob & Humphreys, *Physically Based Rendering* (4th ed.), section 12.1 (point and spot
       lights; ``SpotLight::Phi``, whose smoothstep falloff differs from Mitsuba's linear one).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = [
    "DEFAULT_CUTOFF_DEG",
    "default_beam_width",
    "point_irradiance",
    "point_power",
    "spot_falloff",
    "spot_intensity",
    "spot_power",
    "PointLight",
    "SpotLight",
    "scene_lights",
    "incident_light",
]

#: Mitsuba's default ``cutoff_angle`` of a spot light, in degrees.
DEFAULT_CUTOFF_DEG = 20.0


def default_beam_width(cutoff_angle_deg: float = DEFAULT_CUTOFF_DEG) -> float:
    """Mitsuba's default ``beam_width`` for a given cutoff: ``cutoff_angle * 3/4`` (degrees)."""
    return cutoff_angle_deg * 3.0 / 4.0


def _is_jit(*xs) -> bool:
    return any(dr.is_array_v(x) for x in xs)


def point_irradiance(intensity, dist2, cos_theta):
    """Irradiance from a point light: ``E = I max(cos(theta), 0) / d^2``.

    Parameters
    ----------
    intensity : float or array
        Radiant intensity ``I`` (W/sr) towards the receiver (for a spot: ``spot_intensity(...)``).
    dist2 : float or array
        Squared distance ``d^2`` between the light and the receiving point (> 0).
    cos_theta : float or array
        Cosine between the receiver's normal (on the side being lit) and the direction to the light;
        negative values (light behind the surface) give 0.

    Returns
    -------
    Same kind as the inputs (W/m^2).
    """
    if _is_jit(intensity, dist2, cos_theta):
        return intensity * dr.maximum(cos_theta, 0.0) / dist2
    return np.asarray(intensity) * np.maximum(np.asarray(cos_theta), 0.0) / np.asarray(dist2)


def point_power(intensity):
    """Total power of a point light, ``4 pi I`` (W)."""
    return 4.0 * math.pi * intensity


def spot_falloff(cos_theta, cutoff_angle_deg: float = DEFAULT_CUTOFF_DEG, beam_width_deg: float | None = None):
    """Mitsuba's spot falloff factor in [0, 1] (``SpotLight::falloff_curve``).

    Parameters
    ----------
    cos_theta : float or array
        Cosine of the angle between the spot's axis and the emission direction.
    cutoff_angle_deg : float, optional
        Angle beyond which the light is black, degrees (Mitsuba's default 20).
    beam_width_deg : float, optional
        Half-angle of the fully lit beam, degrees (default ``cutoff_angle_deg * 3/4``, as Mitsuba).
        Must not exceed the cutoff.

    Returns
    -------
    Same kind as ``cos_theta``: 1 inside the beam, ``(cutoff - theta) / (cutoff - beam)`` in the
    transition, 0 outside the cutoff.

    Raises
    ------
    ValueError
        If ``beam_width_deg > cutoff_angle_deg`` (Mitsuba asserts the same) or an angle is not in (0, 180].
    """
    if beam_width_deg is None:
        beam_width_deg = default_beam_width(cutoff_angle_deg)
    if not 0.0 < cutoff_angle_deg <= 180.0 or not 0.0 <= beam_width_deg <= cutoff_angle_deg:
        raise ValueError(f"spot angles must satisfy 0 <= beam_width <= cutoff_angle <= 180 degrees, got "
                         f"beam_width={beam_width_deg}, cutoff_angle={cutoff_angle_deg}.")
    cutoff, beam = math.radians(cutoff_angle_deg), math.radians(beam_width_deg)
    cos_cutoff, cos_beam = math.cos(cutoff), math.cos(beam)
    # A zero-width transition never reaches the ramp branch (cos > cos_cutoff and cos < cos_beam is empty);
    # keep its slope finite so that evaluating both branches does not produce inf * 0.
    inv_width = 1.0 / max(cutoff - beam, 1e-12)
    if _is_jit(cos_theta):
        ramp = (cutoff - dr.acos(cos_theta)) * inv_width
        inside = dr.select(cos_theta >= cos_beam, 1.0, ramp)
        return dr.select(cos_theta > cos_cutoff, inside, 0.0)
    c = np.asarray(cos_theta, dtype=np.float64)
    ramp = (cutoff - np.arccos(np.clip(c, -1.0, 1.0))) * inv_width
    out = np.where(c > cos_cutoff, np.where(c >= cos_beam, 1.0, ramp), 0.0)
    return out if out.ndim else float(out)


def spot_intensity(intensity, cos_theta, cutoff_angle_deg: float = DEFAULT_CUTOFF_DEG,
                   beam_width_deg: float | None = None):
    """Radiant intensity of a spot light in a direction: ``I * spot_falloff(cos_theta, ...)`` (W/sr).

    With NumPy inputs an RGB ``intensity`` of shape (3,) and ``cos_theta`` of shape (...) give (..., 3).
    """
    f = spot_falloff(cos_theta, cutoff_angle_deg, beam_width_deg)
    if _is_jit(intensity, f):
        return intensity * f
    # NumPy: an RGB intensity (3,) against falloffs (...) gives (..., 3).
    return np.asarray(f)[..., None] * np.asarray(intensity) if np.ndim(intensity) else intensity * f


def spot_power(intensity, cutoff_angle_deg: float = DEFAULT_CUTOFF_DEG, beam_width_deg: float | None = None):
    """Total power of a Mitsuba spot light (W): the integral of ``I * falloff`` over the sphere.

    With ``a`` = beam width and ``c`` = cutoff (radians)::
        P = 2 pi I [ int_0^a sin t dt + int_a^c (c - t)/(c - a) sin t dt ]
          = 2 pi I [ 1 - (sin c - sin a) / (c - a) ]

    (integrating ``(c - t) sin t`` by parts); as ``a -> c`` this tends to the cone's ``2 pi I (1 - cos c)``.
    pbrt-v4's ``SpotLight::Phi`` is the same integral for its smoothstep falloff.

    Parameters
    ----------
    intensity : float or array
        ``I`` (W/sr), e.g. an RGB triple.
    cutoff_angle_deg, beam_width_deg : float
        As in :func:`spot_falloff`.
    """
    if beam_width_deg is None:
        beam_width_deg = default_beam_width(cutoff_angle_deg)
    spot_falloff(1.0, cutoff_angle_deg, beam_width_deg)  # validates the angles
    c, a = math.radians(cutoff_angle_deg), math.radians(beam_width_deg)
    if c - a < 1e-6:
        solid_angle = 2.0 * math.pi * (1.0 - math.cos(c))
    else:
        solid_angle = 2.0 * math.pi * (1.0 - (math.sin(c) - math.sin(a)) / (c - a))
    return intensity * solid_angle if _is_jit(intensity) else np.asarray(intensity) * solid_angle


# --- the lights of a loaded scene ------------------------------------------------------------------------
@dataclass(frozen=True)
class PointLight:
    """A Mitsuba ``point`` emitter: ``position`` (3,), RGB ``intensity`` (3,) in W/sr."""
    position: np.ndarray
    intensity: np.ndarray
    id: str = ""


@dataclass(frozen=True)
class SpotLight:
    """A Mitsuba ``spot`` emitter.

    ``to_world`` is its 4x4 emitter-to-world matrix (the light sits at its translation and points along its
    local +z); ``axis`` is that direction in world space (unit); angles in degrees.
    """
    position: np.ndarray
    axis: np.ndarray
    intensity: np.ndarray
    cutoff_angle_deg: float
    beam_width_deg: float
    to_world: np.ndarray
    id: str = ""


def _emitter_params(emitter) -> dict:
    params = mi.traverse(emitter)
    return {k: params[k] for k in params.keys()}


def scene_lights(scene) -> list:
    """The delta lights of a loaded Mitsuba scene, as :class:`PointLight` / :class:`SpotLight`.

    Parameters
    ----------
    scene : mitsuba.Scene

    Returns
    -------
    list of PointLight or SpotLight, in ``scene.emitters()`` order.

    Raises
    ------
    ValueError
        For an emitter that is neither (a validated matedit scene has none).

    Notes
    -----
    Read through ``mi.traverse``: Mitsuba 3.9 exposes ``position`` (point), ``to_world``,
    ``cutoff_angle`` and ``beam_width`` (spot, in degrees) and ``intensity.value`` (both).
    """
    lights = []
    for emitter in scene.emitters():
        kind = emitter.class_name()
        p = _emitter_params(emitter)
        rgb = np.array(p["intensity.value"], dtype=np.float64).reshape(-1)
        rgb = np.broadcast_to(rgb, (3,)).copy() if rgb.size in (1, 3) else rgb
        if kind == "PointLight":
            lights.append(PointLight(position=np.array(p["position"], dtype=np.float64).reshape(3),
                                     intensity=rgb, id=emitter.id()))
        elif kind == "SpotLight":
            m = np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
            axis = m[:3, 2] / np.linalg.norm(m[:3, 2])
            lights.append(SpotLight(position=m[:3, 3].copy(), axis=axis, intensity=rgb,
                                    cutoff_angle_deg=float(np.array(p["cutoff_angle"]).reshape(-1)[0]),
                                    beam_width_deg=float(np.array(p["beam_width"]).reshape(-1)[0]),
                                    to_world=m, id=emitter.id()))
        else:
            raise ValueError(f"emitter {emitter.id() or kind} is a {kind}; only point and spot lights are "
                             "part of the matedit light model.")
    return lights


def incident_light(light, p):
    """Light arriving at points ``p`` from one delta light, as Mitsuba's ``sample_direction`` returns it.

    Parameters
    ----------
    light : PointLight or SpotLight
    p : mitsuba.Point3f
        Receiving points (Dr.Jit array, current variant).

    Returns
    -------
    wi : mitsuba.Vector3f
        Unit direction from ``p`` to the light.
    dist : mitsuba.Float
        Distance to the light.
    E_perp : mitsuba.Color3f
        ``I(-wi) / d^2``: irradiance on a plane facing the light (no visibility). Irradiance on a
        surface with normal ``n`` is ``E_perp * max(0, n . wi)`` (:func:`point_irradiance`); reflected
        radiance is ``f(wi, wo) * E_perp * cos``.
    """
    d = mi.Point3f(*[float(v) for v in light.position]) - p
    dist = dr.norm(d)
    wi = d / dist
    intensity = mi.Color3f(*[float(v) for v in light.intensity])
    if isinstance(light, SpotLight):
        # As SpotLight::sample_direction: -wi in the light's local frame, cos(theta) = its normalised z
        # (equal to dot(-wi, axis) for a rigid to_world).
        to_local = mi.Transform4f(light.to_world.tolist()).inverse()
        cos_theta = dr.normalize(to_local @ mi.Vector3f(-wi)).z
        intensity = intensity * spot_falloff(cos_theta, light.cutoff_angle_deg, light.beam_width_deg)
    return wi, dist, intensity / dr.square(dist)
