"""Diffusion profiles of a homogeneous, index-matched (eta = 1) medium: the dipole family.

A translucent object of matedit (DESIGN.md section 3) is a closed shape with a ``null`` boundary around a
homogeneous medium with extinction ``sigma_t``, single-scattering albedo ``alpha`` (RGB) and an isotropic
phase function (so ``sigma_s' = sigma_s``, ``sigma_t' = sigma_t``). Light entering at ``xi`` with power
``Phi`` leaves at ``xo``, a distance ``r`` away, as (Jensen et al. 2001, eq. 5, with ``Ft = 1``)::
    Lo(xo, wo) = Phi * [ w_phi * phi(r) + (w_E + w_mu * mu_o) * E(r) ]

with two profile terms, each *per unit incident power* and already multiplied by the reduced albedo:
- ``E(r)``: the radiant exitance (the flux ``-D dphi/dz`` through the boundary) of a dipole, Jensen 2001
  eq. 4 -- Jensen's ``Rd(r)``::
      E(r) = alpha' / (4 pi) [ z_r (1 + s_tr d_r) e^{-s_tr d_r} / d_r^3 + z_v (1 + s_tr d_v) e^{-s_tr d_v} / d_v^3 ]

- ``phi(r)``: the fluence of the same dipole at the boundary, ``alpha' / (4 pi D) (e^{-s_tr d_r}/d_r -
  e^{-s_tr d_v}/d_v)``,

where ``d_r = sqrt(r^2 + z_r^2)``, ``d_v = sqrt(r^2 + z_v^2)``, ``z_r = 1 / sigma_t'`` (the real source one
mean free path deep), ``s_tr = sqrt(sigma_a / D)`` and ``z_v`` the depth of the mirrored (negative) source.
The models differ in ``D``, ``z_v`` and the combination weights:
==========  ===============================  ======================  ==========================================
model       D                                z_v (eta = 1: A = 1)    radiance
==========  ===============================  ======================  ==========================================
``jensen``  1 / (3 sigma_t')                 z_r + 4 D               Lambertian ``E(r) / pi`` (Jensen 2001)
``better``  (2 sigma_a + sigma_s') /         z_r + 4 D               directional ``(phi + 3 mu_o E) / (4 pi)``
            (3 sigma_t'^2) (d'Eon 2012)                              (the diffusion radiance at the boundary)
==========  ===============================  ======================  ==========================================

With eta = 1 there is no Fresnel reflection: ``Fdr = 0``, ``A = (1 + Fdr)/(1 - Fdr) = 1``, the extrapolated
boundary lies ``2 A D`` above the surface, and the exitance of the diffusion radiance ``L(mu) = (phi +
3 mu E) / (4 pi)`` is ``phi / 4 + E / 2`` (d'Eon's ``C_phi = 1/4``, ``C_E = 1/2`` at eta = 1, pbrt-v4's
``BeamDiffusionMS``). The directional form models the limb darkening of a diffusive half space: seen at
grazing angles (``mu_o -> 0``) it is darker than at normal view, as the volumetric path tracer shows.

Totals over the plane, per unit power (closed forms, from ``r dr = d dd``)::
    int E 2 pi r dr   = alpha' / 2 (e^{-s_tr z_r} + e^{-s_tr z_v})
    int phi 2 pi r dr = alpha' / (2 D s_tr) (e^{-s_tr z_r} - e^{-s_tr z_v})

For ``jensen`` the first is Jensen's total diffuse reflectance ``Rd = alpha'/2 (1 + e^{-4/3 A sqrt(3 (1 -
alpha'))}) e^{-sqrt(3 (1 - alpha'))}`` (:func:`jensen_total_reflectance`).

**Sample footprint** (:func:`profile_terms`, ``footprint``): an irradiance sample stands for a patch of area
``A_i`` (radius ``a = sqrt(A_i / pi)``). The profile averaged over that patch is approximated by pushing both
sources deeper, ``z^2 -> z^2 + c a^2`` (``c = 0.4``, chosen to follow the exact disk average of the peak for
``a <= 1.5 z_r``), and each term is rescaled so that its plane total stays the closed form above: the
softened profile blurs the peak the samples cannot resolve and conserves energy (``tests/test_dipole.py``
test02 checks the totals against quadrature).

Every function takes Dr.Jit arrays (``mi.Float`` or ``mi.Color3f``: per channel) or NumPy arrays, and is
straight-line vector code (no branches on data). Parameters reach kernels as data, so an edit of
``sigma_t`` or ``albedo`` does not recompile.

References
----------
.. [1] H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A practical model for subsurface light
   transport", SIGGRAPH 2001 -- eqs. 4 and 5, the dipole and ``Rd``.
.. [2] E. d'Eon, "A better dipole", 2012 -- ``D = (2 sigma_a + sigma_s') / (3 sigma_t'^2)``, ``C_phi``, ``C_E``.
.. [3] R. Habel, P. H. Christensen, W. Jarosz, "Photon beam diffusion", EGSR 2013; pbrt-v4
   ``src/pbrt/bssrdf.cpp`` (``BeamDiffusionMS``) and Mitsuba 0.6 ``src/subsurface/dipole.cpp``, read as peers.
.. [4] P. Hanrahan, W. Krueger, "Reflection from layered surfaces due to subsurface scattering", SIGGRAPH
   1993 -- the single-scattering term (:func:`single_scattering`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .settings import DIFFUSION_MODELS as MODELS

__all__ = [
    "MODELS",
    "FOOTPRINT_SOFTENING",
    "ProfileWeights",
    "profile_weights",
    "dipole_geometry",
    "profile_terms",
    "profile_totals",
    "jensen_total_reflectance",
    "total_reflectance",
    "effective_reach",
    "single_scattering",
]

#: ``c`` of the footprint softening ``z^2 -> z^2 + c a^2`` (module docstring).
FOOTPRINT_SOFTENING = 0.4

_INV_4PI = 1.0 / (4.0 * math.pi)


def _lib(*xs):
    """Dr.Jit (``dr``) if any input is a Dr.Jit array, else NumPy; with matching exp/sqrt/maximum/select."""
    if any(dr.is_array_v(x) for x in xs):
        return dr.exp, dr.sqrt, dr.maximum, dr.select
    return np.exp, np.sqrt, np.maximum, np.where


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise ValueError(f"unknown diffusion model {model!r}; use one of {', '.join(MODELS)}.")


@dataclass(frozen=True)
class ProfileWeights:
    """How the two profile terms make radiance: ``L = w_phi phi + (w_E + w_mu mu_o) E`` (per unit power)."""
    w_phi: float
    w_E: float
    w_mu: float


def profile_weights(model: str) -> ProfileWeights:
    """Radiance weights of a model (module docstring table)."""
    _check_model(model)
    if model == "jensen":
        return ProfileWeights(0.0, 1.0 / math.pi, 0.0)
    return ProfileWeights(_INV_4PI, 0.0, 3.0 * _INV_4PI)


def dipole_geometry(sigma_t, albedo, model: str = "jensen"):
    """Source depths and diffusion constants of a dipole (eta = 1).

    Parameters
    ----------
    sigma_t : array
        Extinction coefficient per unit length (> 0), per channel.
    albedo : array
        Single-scattering albedo in [0, 1], per channel.
    model : str
        ``jensen`` or ``better``.

    Returns
    -------
    z_r, z_v, D, s_tr : arrays
        Real and virtual source depths, diffusion coefficient, effective transport coefficient
        ``sqrt(sigma_a / D)``.
    """
    _check_model(model)
    exp, sqrt, maximum, select = _lib(sigma_t, albedo)
    sigma_s = albedo * sigma_t
    sigma_a = sigma_t - sigma_s
    if model == "jensen":
        D = 1.0 / (3.0 * sigma_t)
    else:
        D = (2.0 * sigma_a + sigma_s) / (3.0 * sigma_t * sigma_t)
    z_r = 1.0 / sigma_t
    z_v = z_r + 4.0 * D                 # A = 1: extrapolated boundary 2 D above the surface
    s_tr = sqrt(maximum(sigma_a, 0.0) / D)
    return z_r, z_v, D, s_tr


def _flux_term(r2, z, s_tr, sqrt, exp):
    d = sqrt(r2 + z * z)
    return z * (1.0 + s_tr * d) * exp(-s_tr * d) / (d * d * d)


def _fluence_term(r2, z, s_tr, sqrt, exp):
    d = sqrt(r2 + z * z)
    return exp(-s_tr * d) / d


def _phi_total_over_D(z_r, z_v, D, s_tr, exp, maximum, select):
    """``(e^{-s z_r} - e^{-s z_v}) / (2 D s)``, with its limit ``(z_v - z_r) / (2 D)`` as ``s -> 0``."""
    small = s_tr * (z_v - z_r) < 1e-4
    s = maximum(s_tr, 1e-30)
    exact = (exp(-s_tr * z_r) - exp(-s_tr * z_v)) / (2.0 * D * s)
    limit = (z_v - z_r) / (2.0 * D) * exp(-s_tr * z_r)
    return select(small, limit, exact)


def profile_totals(sigma_t, albedo, model: str = "jensen"):
    """Plane totals ``(int phi 2 pi r dr, int E 2 pi r dr)`` per unit power (module docstring)."""
    exp, sqrt, maximum, select = _lib(sigma_t, albedo)
    z_r, z_v, D, s_tr = dipole_geometry(sigma_t, albedo, model)
    t_E = 0.5 * albedo * (exp(-s_tr * z_r) + exp(-s_tr * z_v))
    t_phi = albedo * _phi_total_over_D(z_r, z_v, D, s_tr, exp, maximum, select)
    return t_phi, t_E


def profile_terms(r, sigma_t, albedo, model: str = "jensen", *, footprint=0.0):
    """The profile terms ``(phi(r), E(r))`` per unit incident power, albedo included.

    Parameters
    ----------
    r : array
        Distance between the entry and the exit point (>= 0).
    sigma_t, albedo : array
        Medium parameters per channel (broadcast against ``r``).
    model : str
        ``jensen`` or ``better``.
    footprint : float or array
        Radius ``a`` of the patch the entering light stands for (0: a point); see the module docstring.

    Returns
    -------
    phi, E : arrays
        Fluence and exitance terms (1 / area). Finite for every ``r >= 0`` and ``albedo`` in [0, 1]
        (``E(0) = alpha' / (4 pi) (1/z_r^2 + ...)``; zero albedo gives zero).
    """
    exp, sqrt, maximum, select = _lib(r, sigma_t, albedo, footprint)
    z_r, z_v, D, s_tr = dipole_geometry(sigma_t, albedo, model)
    r2 = r * r
    b2 = FOOTPRINT_SOFTENING * footprint * footprint
    zr_s, zv_s = sqrt(z_r * z_r + b2), sqrt(z_v * z_v + b2)
    E = albedo * _INV_4PI * (_flux_term(r2, zr_s, s_tr, sqrt, exp) + _flux_term(r2, zv_s, s_tr, sqrt, exp))
    phi = albedo * _INV_4PI / D * (_fluence_term(r2, zr_s, s_tr, sqrt, exp)
                                   - _fluence_term(r2, zv_s, s_tr, sqrt, exp))
    # Keep each plane total as for point sources (softening only redistributes the light).
    E_ratio = (exp(-s_tr * z_r) + exp(-s_tr * z_v)) / (exp(-s_tr * zr_s) + exp(-s_tr * zv_s))
    phi_ratio = (_phi_total_over_D(z_r, z_v, D, s_tr, exp, maximum, select)
                 / maximum(_phi_total_over_D(zr_s, zv_s, D, s_tr, exp, maximum, select), 1e-30))
    return phi * phi_ratio, E * E_ratio


def total_reflectance(sigma_t, albedo, model: str = "jensen"):
    """Total diffuse reflectance of a half space (hemispherical exitance per unit incident power).

    ``jensen``: ``int E 2 pi r dr``; ``better``: ``int (phi / 4 + E / 2) 2 pi r dr`` (the exitance of the
    directional radiance).
    """
    t_phi, t_E = profile_totals(sigma_t, albedo, model)
    if model == "jensen":
        return t_E
    return 0.25 * t_phi + 0.5 * t_E


def jensen_total_reflectance(albedo, A: float = 1.0):
    """Jensen et al. 2001's closed form ``Rd = alpha'/2 (1 + e^{-4/3 A sqrt(3 (1 - alpha'))}) e^{-sqrt(3 (1 - alpha'))}``."""
    exp, sqrt, maximum, _ = _lib(albedo)
    s = sqrt(3.0 * maximum(1.0 - albedo, 0.0))
    return 0.5 * albedo * (1.0 + exp(-4.0 / 3.0 * A * s)) * exp(-s)


def effective_reach(sigma_t, albedo, *, tolerance: float = 1e-3, model: str = "jensen") -> float:
    """Radius beyond which the profile carries under ``tolerance`` of its exitance (NumPy, host side).

    Found numerically on the slowest-decaying channel: the smallest ``r`` with
    ``int_r^inf E 2 pi r dr <= tolerance * int_0^inf E 2 pi r dr``. For the dipole the tail is
    ``alpha'/2 [z_r/d_r e^{-s d_r} + z_v/d_v e^{-s d_v}]`` in closed form.
    """
    st = np.atleast_1d(np.asarray(sigma_t, dtype=np.float64))
    al = np.atleast_1d(np.asarray(albedo, dtype=np.float64))
    st, al = np.broadcast_arrays(st, al)
    z_r, z_v, D, s_tr = dipole_geometry(st, al, model)
    reach = 0.0
    for c in range(st.size):
        def tail(r):
            dr_, dv_ = math.hypot(r, z_r[c]), math.hypot(r, z_v[c])
            return z_r[c] / dr_ * math.exp(-s_tr[c] * dr_) + z_v[c] / dv_ * math.exp(-s_tr[c] * dv_)
        total = tail(0.0)
        if total <= 0.0:
            continue
        lo, hi = 0.0, 1.0 / st[c]
        while tail(hi) > tolerance * total and hi < 1e6 / st[c]:
            hi *= 2.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if tail(mid) > tolerance * total else (lo, mid)
        reach = max(reach, hi)
    return float(reach)


def single_scattering(E_in, albedo, mu_i, mu_o):
    """Single scattering of a lit half space, isotropic phase, eta = 1 (Hanrahan & Krueger 1993).

    ``L1 = albedo / (4 pi) * E_in / (mu_i + mu_o)`` where ``E_in = E_perp mu_i`` is the irradiance entering the
    surface and ``mu_i``, ``mu_o`` the cosines of the light and view directions with the normal: the
    integral ``int_0^inf sigma_s / (4 pi) E_perp e^{-sigma_t z / mu_i} e^{-sigma_t z / mu_o} dz / mu_o``.
    """
    exp, sqrt, maximum, select = _lib(E_in, albedo, mu_i, mu_o)
    return albedo * _INV_4PI * E_in / maximum(mu_i + mu_o, 1e-3)
