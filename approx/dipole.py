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
The dipole models differ in ``D``, ``z_v`` and the combination weights (``pbd``, ``burley`` and ``burley_ss``
below):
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

**Incidence** (:func:`incidence_weight`): every profile is a radial kernel of one shape whatever direction
the light came from, and its plane total is (about) the half space's reflectance under *normal* incidence.
Light arriving obliquely first scatters shallower and more of it returns: the exact total reflectance of an
index-matched isotropic half space under collimated light at cosine ``mu`` is (Chandrasekhar 1960, ch. IV)::
    R(mu) = 1 - H(mu) sqrt(1 - alpha)

with Chandrasekhar's H-function (here Hapke 2002's closed approximation, eq. 13, within about 1 % of the
solved H equation), rising from ``R(1)`` to ``1 - sqrt(1 - alpha)`` at grazing light; under diffuse
(cosine-weighted) light it is ``R_d = 2 int_0^1 R(mu) mu dmu``. The lights' irradiance at a sample and its
indirect irradiance are therefore weighted by ``R(mu) / T`` and ``R_d / T`` (``T`` the model's plane total,
less, for the models that add single scattering for the lights, that term's own exitance at ``mu``): the
exitance of every sample is then exact for its incidence; the kernel's shape is kept.

**Sample footprint** (:func:`profile_terms`, ``footprint``): an irradiance sample stands for a patch of area
``A_i`` (radius ``a = sqrt(A_i / pi)``). The profile averaged over that patch is approximated by pushing both
sources deeper, ``z^2 -> z^2 + c a^2`` (``c = 0.4``, chosen to follow the exact disk average of the peak for
``a <= 1.5 z_r``), and each term is rescaled so that its plane total stays the closed form above: the
softened profile blurs the peak the samples cannot resolve and conserves energy (``tests/test_dipole.py``
test02 checks the totals against quadrature).

**Photon beam diffusion** (``pbd``, Habel et al. 2013; pbrt-v4's ``BeamDiffusionMS`` read as a peer): light
entering at ``xi`` first scatters at depths ``z ~ sigma_t e^{-sigma_t z}`` along the refracted (here: normal)
beam, and each first-scatter point is a better dipole with its real source at ``z`` (``z_v = z + 4 D``)::
    (phi, E)(r) = alpha'^2 int_0^inf sigma_t e^{-sigma_t z} kappa(r, z) (phi_1, E_1)(r; z) dz,
    kappa = 1 - e^{-2 sigma_t (d_r + z)}

(``phi_1``, ``E_1``: the dipole terms of a unit source; ``alpha'^2`` and ``kappa`` leave out the light
that leaves after one scattering -- it is :func:`single_scattering`, which ``pbd`` adds, so nothing counts
twice). The depth integral is a fixed ``PBD_NODES``-point Gauss-Laguerre rule, so the profile stays
straight-line code; each node's dipole is softened by the footprint and rescaled to its own closed-form
totals, with ``kappa`` at the node's own depth (the softened total then follows the point-source total
only approximately: ``tests/test_dipole.py`` measures it). Radiance: the directional better-dipole form.

**Normalized diffusion** (``burley``, Christensen & Burley 2015): ``R(r) = A (e^{-r/d} + e^{-r/(3d)}) /
(8 pi d r)``, Lambertian, plane total ``A``. Their fits of ``A`` and ``d`` were made for a refractive
boundary; here both are derived for eta = 1 instead:
- ``A`` is the exact total reflectance of an index-matched isotropic half space under normal incidence,
  ``1 - H(1) sqrt(1 - alpha)`` (Chandrasekhar's H-function; ``H(1)`` as Hapke's ``3 / (1 + 2 sqrt(1 -
  alpha))`` times a quartic correction in ``sqrt(1 - alpha)``, fitted to the numerically solved H equation);
- ``d`` (``_BURLEY_D``, a rational function of ``sqrt(1 - alpha)`` fitted to the median radius of the
  ``pbd`` + single-scattering exitance profile under normal incidence): the profile's half-energy radius
  is ``1.552 d``.
The profile is evaluated at ``sqrt(r^2 + b^2)`` with ``b^2 = c a^2 + (1e-3 d)^2`` (the footprint softening,
``c = BURLEY_SOFTENING``; finite at ``r = 0`` even for a point) and rescaled to its plane total ``A`` in
closed form.

``burley_ss``: the same shape for the *multiply* scattered light only -- ``A_ms = A - alpha (1 - ln 2) / 2``
(the exact total minus the exitance of the single-scattering term at normal incidence), ``d`` fitted to the
median of ``pbd``'s multiple-scattering profile (``_BURLEY_D_MS``) -- plus the exact single-scattering term
at the real incidence. In an isotropic half space the multiply scattered exitance hardly depends on the
incidence (``r(mu_0) - SS(mu_0)`` from Chandrasekhar's H-functions is flat in ``mu_0``), while the single
scattering carries the incidence and view dependence (``1 / (mu_i + mu_o)``), so the split keeps oblique light
right without an incidence-dependent profile. Lambertian: the exact multiply scattered radiance of a half
space under normal incidence, ``(H(mu) H(1) - 1) / (mu + 1)``, is within a few per cent of isotropic near the
normal and darker only towards grazing views.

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
.. [5] P. H. Christensen, B. Burley, "Approximate reflectance profiles for efficient subsurface scattering",
   Pixar technical memo 15-04, 2015 -- the normalized diffusion profile.
.. [6] S. Chandrasekhar, "Radiative transfer", 1960, ch. IV-V; B. Hapke, "Bidirectional reflectance
   spectroscopy 1", JGR 86, 1981 -- H-functions of isotropic scattering, the plane albedo
   ``1 - H(mu_0) sqrt(1 - alpha)`` and the approximation ``H(mu) ~ (1 + 2 mu) / (1 + 2 mu sqrt(1 - alpha))``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .settings import DIFFUSION_MODELS as MODELS
from .settings import SINGLE_SCATTERING_DEFAULT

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
    "single_scattering_total",
    "burley_parameters",
    "half_space_reflectance",
    "diffuse_half_space_reflectance",
    "single_scattering_exitance",
    "incidence_weight",
    "SINGLE_SCATTERING_DEFAULT",
    "PBD_NODES",
    "BURLEY_SOFTENING",
]

#: ``c`` of the footprint softening ``z^2 -> z^2 + c a^2`` (module docstring).
FOOTPRINT_SOFTENING = 0.4
#: ``c`` of the Burley profiles' softening ``r^2 -> r^2 + c a^2``: their ``1/r`` peak is sharper than a dipole's, and
#: with a softer footprint the sums at the samples (lumitexel lookup) and at the pixels (screen splats) agree
#: (``tests/test_translucent.py`` test06).
BURLEY_SOFTENING = 2.0

_INV_4PI = 1.0 / (4.0 * math.pi)

#: Gauss-Laguerre nodes of the beam integral of ``pbd``: ``int_0^inf e^{-u} f(u) du ~ sum_k w_k f(u_k)``.
PBD_NODES = 8
_PBD_U, _PBD_W = np.polynomial.laguerre.laggauss(PBD_NODES)
#: Gauss-Laguerre rule of the ``kappa`` share of ``pbd``'s plane totals (along ``d_r``).
_RADIAL_U, _RADIAL_W = np.polynomial.laguerre.laggauss(24)
#: ``burley``: ``d sigma_t`` as a rational function of ``x = sqrt(1 - albedo)`` (module docstring).
_BURLEY_D = (1.34993, 9.24751, -4.86907, 11.95955, 19.28667)
#: The same for ``burley_ss`` (its multiply scattered part).
_BURLEY_D_MS = (1.70721, 3.26554, -0.77125, 6.54787, 2.13424)
#: The Burley-type profiles.
_BURLEY = ("burley", "burley_ss")
#: ``H(1) / H_Hapke(1)`` of an isotropic half space as a polynomial in ``x`` (highest power first; 1 at ``x = 1``).
_H1_CORRECTION = (-0.0590188, 0.2177996, -0.3096051, 0.1751856, 0.9756387)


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
    if model in ("jensen",) + _BURLEY:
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
        ``jensen``, or ``better`` / ``pbd`` (d'Eon's D; ``pbd``'s nominal real source, its beam quadrature in
        :func:`profile_terms`). ``burley`` has no dipole: its geometry is ``better``'s (only for the reach).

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


def _dipole_terms(r2, z_r, z_v, D, s_tr, b2, lib):
    """Unit-power terms ``(phi, E)`` (no albedo) of a real source at ``z_r`` and its mirror at ``-z_v``, both
    softened by ``b2`` and rescaled to the point sources' plane totals; also the softened real depth."""
    exp, sqrt, maximum, select = lib
    zr_s, zv_s = sqrt(z_r * z_r + b2), sqrt(z_v * z_v + b2)
    E = _INV_4PI * (_flux_term(r2, zr_s, s_tr, sqrt, exp) + _flux_term(r2, zv_s, s_tr, sqrt, exp))
    phi = _INV_4PI / D * (_fluence_term(r2, zr_s, s_tr, sqrt, exp) - _fluence_term(r2, zv_s, s_tr, sqrt, exp))
    # Keep each plane total as for point sources (softening only redistributes the light).
    E_ratio = (exp(-s_tr * z_r) + exp(-s_tr * z_v)) / (exp(-s_tr * zr_s) + exp(-s_tr * zv_s))
    phi_ratio = (_phi_total_over_D(z_r, z_v, D, s_tr, exp, maximum, select)
                 / maximum(_phi_total_over_D(zr_s, zv_s, D, s_tr, exp, maximum, select), 1e-30))
    return phi * phi_ratio, E * E_ratio, zr_s


def _unit_totals(z_r, z_v, D, s_tr, lib):
    """Plane totals ``(int phi 2 pi r dr, int E 2 pi r dr)`` of the unit-power dipole (module docstring)."""
    exp, sqrt, maximum, select = lib
    return (_phi_total_over_D(z_r, z_v, D, s_tr, exp, maximum, select),
            0.5 * (exp(-s_tr * z_r) + exp(-s_tr * z_v)))


def _pbd_depths(sigma_t, D):
    """Beam quadrature: ``(weight, z_r, z_v)`` per node; first-scatter depths ``z = u_k / sigma_t``."""
    for u, w in zip(_PBD_U, _PBD_W):
        z = float(u) / sigma_t
        yield float(w), z, z + 4.0 * D


def _kappa(r2, z_r, sigma_t, lib):
    """Habel et al. 2013's ``kappa = 1 - e^{-2 sigma_t (d_r + z_r)}``: the share of a source's diffusion that has
    scattered at least once more before leaving (the rest is single scattering, added exactly elsewhere)."""
    exp, sqrt, _, _ = lib
    return 1.0 - exp(-2.0 * sigma_t * (sqrt(r2 + z_r * z_r) + z_r))


def burley_parameters(sigma_t, albedo, model: str = "burley"):
    """Christensen & Burley 2015's ``(A, d)`` for an index-matched isotropic medium (module docstring):
    ``burley`` the whole reflectance, ``burley_ss`` its multiply scattered part."""
    exp, sqrt, maximum, select = _lib(sigma_t, albedo)
    x = sqrt(maximum(1.0 - albedo, 0.0))
    k = _H1_CORRECTION
    h1 = (k[4] + x * (k[3] + x * (k[2] + x * (k[1] + x * k[0])))) * 3.0 / (1.0 + 2.0 * x)
    A = maximum(1.0 - h1 * x, 0.0)
    c = _BURLEY_D if model == "burley" else _BURLEY_D_MS
    d = (c[0] + c[1] * x + c[2] * x * x) / (1.0 + c[3] * x + c[4] * x * x) / sigma_t
    if model != "burley":
        A = maximum(A - single_scattering_total(albedo), 0.0)
    return A, d


def _burley_floor(d):
    """Smallest softening radius of the Burley profile (keeps ``r = 0`` finite for a point footprint)."""
    return 1e-3 * d


def profile_totals(sigma_t, albedo, model: str = "jensen"):
    """Plane totals ``(int phi 2 pi r dr, int E 2 pi r dr)`` per unit power (module docstring).

    Closed forms for the dipoles and ``burley``; for ``pbd`` the beam quadrature of the dipoles' closed forms
    minus the ``kappa`` share, integrated by a Gauss-Laguerre rule along ``d_r`` (its integrand decays as
    ``e^{-2 sigma_t d_r}``).
    """
    _check_model(model)
    lib = _lib(sigma_t, albedo)
    exp, sqrt, maximum, select = lib
    if model in _BURLEY:
        A, _ = burley_parameters(sigma_t, albedo, model)
        return 0.0 * A, A
    z_r, z_v, D, s_tr = dipole_geometry(sigma_t, albedo, model)
    if model != "pbd":
        t_phi, t_E = _unit_totals(z_r, z_v, D, s_tr, lib)
        return albedo * t_phi, albedo * t_E
    t_phi, t_E = 0.0, 0.0
    for w, zr, zv in _pbd_depths(sigma_t, D):
        u_phi, u_E = _unit_totals(zr, zv, D, s_tr, lib)
        c_phi, c_E = 0.0, 0.0               # int e^{-2 sigma_t (d_r + z_r)} (phi, E) 2 pi r dr
        for v, W in zip(_RADIAL_U, _RADIAL_W):
            d = zr + float(v) / (2.0 * sigma_t)
            r2 = d * d - zr * zr
            phi, E, _ = _dipole_terms(r2, zr, zv, D, s_tr, 0.0, lib)
            scale = float(W) * exp(-4.0 * sigma_t * zr) * 2.0 * math.pi * d / (2.0 * sigma_t)
            c_phi, c_E = c_phi + scale * phi, c_E + scale * E
        t_phi, t_E = t_phi + w * (u_phi - c_phi), t_E + w * (u_E - c_E)
    return albedo * albedo * t_phi, albedo * albedo * t_E


def profile_terms(r, sigma_t, albedo, model: str = "jensen", *, footprint=0.0):
    """The profile terms ``(phi(r), E(r))`` per unit incident power, albedo included.

    Parameters
    ----------
    r : array
        Distance between the entry and the exit point (>= 0).
    sigma_t, albedo : array
        Medium parameters per channel (broadcast against ``r``).
    model : str
        One of :data:`MODELS` (module docstring).
    footprint : float or array
        Radius ``a`` of the patch the entering light stands for (0: a point); see the module docstring.

    Returns
    -------
    phi, E : arrays
        Fluence and exitance terms (1 / area). Finite for every ``r >= 0`` and ``albedo`` in [0, 1]
        (``E(0) = alpha' / (4 pi) (1/z_r^2 + ...)``; zero albedo gives zero).
    """
    _check_model(model)
    lib = _lib(r, sigma_t, albedo, footprint)
    exp, sqrt, maximum, select = lib
    r2 = r * r
    b2 = FOOTPRINT_SOFTENING * footprint * footprint
    if model in _BURLEY:
        A, d = burley_parameters(sigma_t, albedo, model)
        f = _burley_floor(d)
        b = sqrt(BURLEY_SOFTENING / FOOTPRINT_SOFTENING * b2 + f * f)
        rs = sqrt(r2 + b * b)
        E = A * (exp(-rs / d) + exp(-rs / (3.0 * d))) / (8.0 * math.pi * d * rs)
        # int_0^inf R(sqrt(r^2 + b^2)) 2 pi r dr = A (e^{-b/d} + 3 e^{-b/(3d)}) / 4: back to A.
        E = E * 4.0 / (exp(-b / d) + 3.0 * exp(-b / (3.0 * d)))
        return 0.0 * E, E
    z_r, z_v, D, s_tr = dipole_geometry(sigma_t, albedo, model)
    if model != "pbd":
        phi, E, _ = _dipole_terms(r2, z_r, z_v, D, s_tr, b2, lib)
        return albedo * phi, albedo * E
    phi_sum, E_sum = 0.0, 0.0
    for w, zr, zv in _pbd_depths(sigma_t, D):
        phi, E, _ = _dipole_terms(r2, zr, zv, D, s_tr, b2, lib)
        k = w * _kappa(r2, zr, sigma_t, lib)    # at the node's own depth: softening keeps its share
        phi_sum, E_sum = phi_sum + k * phi, E_sum + k * E
    a2 = albedo * albedo
    return a2 * phi_sum, a2 * E_sum


def total_reflectance(sigma_t, albedo, model: str = "jensen", *, single: bool | None = None):
    """Total diffuse reflectance of a half space (hemispherical exitance per unit incident power).

    ``jensen``: ``int E 2 pi r dr``; ``better`` and ``pbd``: ``int (phi / 4 + E / 2) 2 pi r dr`` (the exitance of
    the directional radiance); ``burley``: its ``A`` (the fit holds every order). With ``single`` (default:
    whether the model adds the single-scattering term, :data:`SINGLE_SCATTERING_DEFAULT`), plus the exitance of
    :func:`single_scattering` under normal incidence, ``alpha (1 - ln 2) / 2`` (the searchlight
    configuration every profile's ``Rd`` refers to).
    """
    t_phi, t_E = profile_totals(sigma_t, albedo, model)
    R = t_E if model in ("jensen",) + _BURLEY else 0.25 * t_phi + 0.5 * t_E
    if SINGLE_SCATTERING_DEFAULT[model] if single is None else single:
        R = R + single_scattering_total(albedo)
    return R


def single_scattering_total(albedo):
    """Hemispherical exitance of :func:`single_scattering` per unit power at normal incidence:
    ``int_0^1 albedo / (4 pi) / (1 + mu) mu 2 pi dmu = albedo (1 - ln 2) / 2``."""
    return albedo * (0.5 * (1.0 - math.log(2.0)))


#: Gauss-Legendre nodes and weights on [0, 1] of the cosine average of :func:`diffuse_half_space_reflectance`.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


def _chandrasekhar_h(mu, albedo, lib):
    """Hapke 2002's approximation (eq. 13) of Chandrasekhar's H-function for isotropic scattering::
        H(mu) = 1 / (1 - alpha mu (r0 + (1 - 2 r0 mu) / 2 ln((1 + mu) / mu))),  r0 = (1 - g) / (1 + g), g = sqrt(1 - alpha)
    """
    exp, sqrt, maximum, select = lib
    log = dr.log if lib[0] is dr.exp else np.log
    g = sqrt(maximum(1.0 - albedo, 0.0))
    r0 = (1.0 - g) / (1.0 + g)
    m = maximum(mu, 1e-6)
    return 1.0 / maximum(1.0 - albedo * m * (r0 + (1.0 - 2.0 * r0 * m) * 0.5 * log((1.0 + m) / m)), 1e-6)


def half_space_reflectance(albedo, mu):
    """Total reflectance ``R(mu) = 1 - H(mu) sqrt(1 - alpha)`` of an index-matched isotropic half space under
    collimated light at cosine ``mu`` with the normal (module docstring, *Incidence*); every order of scattering."""
    lib = _lib(albedo, mu)
    exp, sqrt, maximum, select = lib
    return maximum(1.0 - _chandrasekhar_h(mu, albedo, lib) * sqrt(maximum(1.0 - albedo, 0.0)), 0.0)


def diffuse_half_space_reflectance(albedo):
    """The same under diffuse (cosine-weighted) light: ``R_d = 2 int_0^1 R(mu) mu dmu`` (16-point Gauss-Legendre)."""
    total = 0.0
    for x, w in zip(_GL_X, _GL_W):
        total = total + (2.0 * float(w) * float(x)) * half_space_reflectance(albedo, float(x))
    return total


def single_scattering_exitance(albedo, mu):
    """Hemispherical exitance of :func:`single_scattering` per unit entering power under light at cosine ``mu``:
    ``int_0^1 albedo / (4 pi) / (mu + mu_o) mu_o 2 pi dmu_o = albedo / 2 (1 - mu ln((1 + mu) / mu))``."""
    lib = _lib(albedo, mu)
    log = dr.log if lib[0] is dr.exp else np.log
    m = lib[2](mu, 1e-6)
    return albedo * 0.5 * (1.0 - m * log((1.0 + m) / m))


def incidence_weight(sigma_t, albedo, model: str, mu=None, *, single: bool | None = None):
    """Weight of entering power that makes a sample's exitance exact for its incidence (module docstring).

    Parameters
    ----------
    sigma_t, albedo : array
        Medium per channel.
    model : str
        One of :data:`MODELS`.
    mu : array or None
        Cosine of the light with the normal (a delta light), or None for diffuse (indirect) light.
    single : bool, optional
        Whether the renderer adds the lights' single-scattering term (default: the model's,
        :data:`SINGLE_SCATTERING_DEFAULT`).

    Returns
    -------
    array
        ``R(mu) / T`` for the lights, ``R_d / T`` for diffuse light, where ``T`` is the profile's plane total
        (:func:`total_reflectance` without single scattering). For a model that adds single scattering
        (:data:`SINGLE_SCATTERING_DEFAULT`) the lights' target is ``R(mu)`` less that term's exitance at
        ``mu`` (:func:`single_scattering_exitance`); diffuse light has no separate single-scattering term, so
        its target is all of ``R_d``. Zero where the profile carries nothing (albedo 0).
    """
    lib = _lib(sigma_t, albedo, mu)
    exp, sqrt, maximum, select = lib
    T = total_reflectance(sigma_t, albedo, model, single=False)
    if mu is None:
        target = diffuse_half_space_reflectance(albedo)
    else:
        target = half_space_reflectance(albedo, mu)
        if SINGLE_SCATTERING_DEFAULT[model] if single is None else single:
            target = maximum(target - single_scattering_exitance(albedo, mu), 0.0)
    return select(T > 1e-8, target / maximum(T, 1e-8), 0.0 * T)


def jensen_total_reflectance(albedo, A: float = 1.0):
    """Jensen et al. 2001's closed form ``Rd = alpha'/2 (1 + e^{-4/3 A sqrt(3 (1 - alpha'))}) e^{-sqrt(3 (1 - alpha'))}``."""
    exp, sqrt, maximum, _ = _lib(albedo)
    s = sqrt(3.0 * maximum(1.0 - albedo, 0.0))
    return 0.5 * albedo * (1.0 + exp(-4.0 / 3.0 * A * s)) * exp(-s)


def effective_reach(sigma_t, albedo, *, tolerance: float = 1e-3, model: str = "jensen") -> float:
    """Radius beyond which the profile carries under ``tolerance`` of its exitance (NumPy, host side).

    Found numerically on the slowest-decaying channel: the smallest ``r`` with
    ``int_r^inf E 2 pi r dr <= tolerance * int_0^inf E 2 pi r dr``. For a dipole the tail is
    ``alpha'/2 [z_r/d_r e^{-s d_r} + z_v/d_v e^{-s d_v}]`` in closed form; ``pbd`` sums it over its beam
    nodes (``kappa`` is 1 in the tail); ``burley``'s is ``e^{-r/d} / 4 + 3 e^{-r/(3 d)} / 4``.
    """
    _check_model(model)
    st = np.atleast_1d(np.asarray(sigma_t, dtype=np.float64))
    al = np.atleast_1d(np.asarray(albedo, dtype=np.float64))
    st, al = np.broadcast_arrays(st, al)
    z_r, z_v, D, s_tr = dipole_geometry(st, al, model)
    _, d_b = burley_parameters(st, al, model if model in _BURLEY else "burley")
    reach = 0.0
    for c in range(st.size):
        if model in _BURLEY:
            def tail(r, d=d_b[c]):
                return 0.25 * math.exp(-r / d) + 0.75 * math.exp(-r / (3.0 * d))
        else:
            if model == "pbd":
                zr = _PBD_U / st[c]
                nodes = (_PBD_W, zr, zr + 4.0 * D[c])
            else:
                nodes = (np.ones(1), np.array([z_r[c]]), np.array([z_v[c]]))

            def tail(r, w=nodes[0], zr=nodes[1], zv=nodes[2], s=s_tr[c]):
                dr_, dv_ = np.hypot(r, zr), np.hypot(r, zv)
                return float(np.sum(w * (zr / dr_ * np.exp(-s * dr_) + zv / dv_ * np.exp(-s * dv_))))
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
