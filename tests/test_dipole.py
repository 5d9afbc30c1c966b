"""Tests of the diffusion profiles (approx.dipole): closed forms, limits, and transport (Mitsuba volpath)."""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
import pytest
from scipy import integrate

from approx import dipole


def _plane_integral(f, sigma_t):
    """int_0^inf f(r) 2 pi r dr, split where the profile changes scale."""
    pts = [0.1 / sigma_t, 1.0 / sigma_t, 10.0 / sigma_t, 100.0 / sigma_t]
    total, lo = 0.0, 0.0
    for hi in pts + [1e4 / sigma_t]:
        total += integrate.quad(lambda r: f(r) * 2 * math.pi * r, lo, hi, limit=200)[0]
        lo = hi
    return total


@pytest.mark.parametrize("albedo", [0.3, 0.5, 0.9, 0.96, 0.99, 0.999])
def test01_jensen_total_matches_closed_form(albedo):
    # Jensen et al. 2001: Rd = a'/2 (1 + e^{-4/3 A sqrt(3(1-a'))}) e^{-sqrt(3(1-a'))}, A = 1 at eta = 1.
    sigma_t = 100.0
    numeric = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, "jensen")[1], sigma_t)
    closed = dipole.jensen_total_reflectance(albedo)
    assert numeric == pytest.approx(closed, rel=1e-6)
    assert dipole.total_reflectance(sigma_t, albedo, "jensen") == pytest.approx(closed, rel=1e-12)


@pytest.mark.parametrize("model", dipole.MODELS)
@pytest.mark.parametrize("albedo", [0.5, 0.95, 0.99])
@pytest.mark.parametrize("footprint_mfp", [0.0, 0.5, 1.5])
def test02_profile_totals_closed_forms_and_footprint_conserves(model, albedo, footprint_mfp):
    sigma_t = 50.0
    a = footprint_mfp / sigma_t
    t_phi, t_E = dipole.profile_totals(sigma_t, albedo, model)
    n_phi = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, model, footprint=a)[0], sigma_t)
    n_E = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, model, footprint=a)[1], sigma_t)
    assert n_phi == pytest.approx(t_phi, rel=1e-5)
    assert n_E == pytest.approx(t_E, rel=1e-5)


@pytest.mark.parametrize("model", dipole.MODELS)
def test03_energy_and_limits(model):
    albedo = np.linspace(0.0, 1.0, 101)
    R = dipole.total_reflectance(100.0, albedo, model)
    assert np.all(np.isfinite(R))
    assert R[0] == 0.0
    assert np.all(np.diff(R) > 0)                 # more albedo, more light
    assert R[-1] == pytest.approx(1.0, abs=1e-9)  # no absorption: every photon comes back out
    assert np.all(R <= 1.0 + 1e-12)
    # Finite everywhere, including r = 0 and zero albedo.
    r = np.array([0.0, 1e-9, 1e-3, 1.0, 1e3])
    for a in (0.0, 0.5, 1.0):
        phi, E = dipole.profile_terms(r, 100.0, a, model, footprint=0.0)
        assert np.all(np.isfinite(phi)) and np.all(np.isfinite(E)) and np.all(E >= 0) and np.all(phi >= 0)


def test04_better_dipole_differs_from_jensen_only_in_D():
    # d'Eon's D -> Jensen's as sigma_a -> 0; the two models' E terms then agree.
    for albedo in (0.999999,):
        e_j = dipole.profile_terms(0.01, 100.0, albedo, "jensen")[1]
        e_b = dipole.profile_terms(0.01, 100.0, albedo, "better")[1]
        assert e_b == pytest.approx(e_j, rel=1e-5)


def test05_directional_weights_give_the_exitance():
    # Hemispherical integral of (phi + 3 mu E) / (4 pi) is phi/4 + E/2 (C_phi = 1/4, C_E = 1/2 at eta = 1).
    w = dipole.profile_weights("better")
    phi, E = 0.7, 0.3
    exitance = integrate.quad(lambda mu: (w.w_phi * phi + (w.w_E + w.w_mu * mu) * E) * mu * 2 * math.pi, 0, 1)[0]
    assert exitance == pytest.approx(phi / 4 + E / 2, rel=1e-12)
    w = dipole.profile_weights("jensen")
    exitance = integrate.quad(lambda mu: (w.w_phi * phi + (w.w_E + w.w_mu * mu) * E) * mu * 2 * math.pi, 0, 1)[0]
    assert exitance == pytest.approx(E, rel=1e-12)


def test06_drjit_matches_numpy(variant):
    import mitsuba as mi
    r = np.linspace(0.0, 0.2, 257)
    for model in dipole.MODELS:
        phi_np, E_np = dipole.profile_terms(r, np.float64(80.0), np.float64(0.97), model, footprint=0.004)
        phi, E = dipole.profile_terms(mi.Float(r.astype(np.float32)), mi.Float(80.0), mi.Float(0.97), model,
                                      footprint=mi.Float(0.004))
        np.testing.assert_allclose(np.array(phi), phi_np, rtol=2e-4)
        np.testing.assert_allclose(np.array(E), E_np, rtol=2e-4)
    assert dr.all(dr.isfinite(phi))


def test07_reach_holds_the_tail():
    sigma_t, albedo = 100.0, 0.99
    reach = dipole.effective_reach(sigma_t, albedo, tolerance=1e-3)
    total = dipole.total_reflectance(sigma_t, albedo, "jensen")
    inside = integrate.quad(lambda r: dipole.profile_terms(r, sigma_t, albedo)[1] * 2 * math.pi * r, 0, reach,
                            limit=400, points=[0.01, 0.1])[0]
    assert 1 - inside / total == pytest.approx(1e-3, rel=0.02)


def test08_single_scattering_closed_form():
    # L1 = a/(4 pi) E / (mu_i + mu_o): at normal light and view, a E / (8 pi).
    assert dipole.single_scattering(1.0, 1.0, 1.0, 1.0) == pytest.approx(1 / (8 * math.pi))
    # Numerical depth integral for an oblique case.
    a, mu_i, mu_o, st, E_perp = 0.9, 0.4, 0.8, 30.0, 2.0
    numeric = integrate.quad(lambda z: a * st / (4 * math.pi) * E_perp * math.exp(-st * z / mu_i)
                             * math.exp(-st * z / mu_o) / mu_o, 0, np.inf)[0]
    assert dipole.single_scattering(E_perp * mu_i, a, mu_i, mu_o) == pytest.approx(numeric, rel=1e-9)


# --- transport: a thick slab under a point light, Mitsuba volpath against the profile --------------------
SLAB_SIGMA_T = 20.0       # mean free path 0.05
SLAB_ALBEDO = 0.95
SLAB_LIGHT_H = 0.6
SLAB_RES = 48
SLAB_HALF = 0.6           # the camera sees [-0.6, 0.6]^2 of the top face


def _slab_reference(spp: int):
    """Volpath image of the top face of a 4 x 4 x 1 slab (40 x 40 x 20 mfp), looked at from far above."""
    import mitsuba as mi
    import reference
    reference.use_variant()
    dist = 40.0
    fov = 2 * math.degrees(math.atan(SLAB_HALF / dist))
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "volpath", "max_depth": -1},
        "sensor": {"type": "perspective", "fov": fov, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, dist], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": SLAB_RES, "height": SLAB_RES, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "light": {"type": "point", "position": [0, 0, SLAB_LIGHT_H], "intensity": {"type": "rgb", "value": 1.0}},
        "slab": {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0, 0, -1.0]).scale([4, 4, 1]),
                 "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "albedo": {"type": "rgb", "value": SLAB_ALBEDO},
                              "sigma_t": {"type": "rgb", "value": 1.0}, "scale": SLAB_SIGMA_T}},
    }, optimize=False)
    img = np.array(mi.render(scene, seed=1), dtype=np.float64)[..., 0]
    return img


def _slab_dipole(model: str, single: bool):
    """The same image from the profile: Lo(x) = int L-profile(|x - x'|) E(x') dA' on the plane z = 0."""
    w = dipole.profile_weights(model)
    # Pixel centres (the camera is far: mu_o ~ 1).
    c = (np.arange(SLAB_RES) + 0.5) / SLAB_RES * 2 * SLAB_HALF - SLAB_HALF
    X, Y = np.meshgrid(-c, -c)                # image x to -x world at this look-at; symmetric anyway
    # Fine source grid (0.1 mfp) out to the reach.
    reach = dipole.effective_reach(SLAB_SIGMA_T, SLAB_ALBEDO, tolerance=1e-5)
    h = 0.1 / SLAB_SIGMA_T
    g = np.arange(-(SLAB_HALF + reach), SLAB_HALF + reach + h / 2, h)
    GX, GY = np.meshgrid(g, g)
    E = SLAB_LIGHT_H / (GX ** 2 + GY ** 2 + SLAB_LIGHT_H ** 2) ** 1.5       # I cos / d^2, I = 1
    out = np.zeros_like(X)
    # Profile kernel on the grid (radial, by offsets), convolved by FFT.
    from scipy.signal import fftconvolve
    k = np.arange(-reach, reach + h / 2, h)
    KX, KY = np.meshgrid(k, k)
    phi, Et = dipole.profile_terms(np.hypot(KX, KY), SLAB_SIGMA_T, SLAB_ALBEDO, model, footprint=h / math.sqrt(math.pi))
    kernel = (w.w_phi * phi + (w.w_E + w.w_mu * 1.0) * Et) * h * h
    Lo = fftconvolve(E, kernel, mode="same")
    from scipy.interpolate import RegularGridInterpolator
    out = RegularGridInterpolator((g, g), Lo.T)(np.stack([X.ravel(), Y.ravel()], axis=1)).reshape(X.shape)
    if single:
        d = np.sqrt(X ** 2 + Y ** 2 + SLAB_LIGHT_H ** 2)
        mu_i = SLAB_LIGHT_H / d
        out = out + dipole.single_scattering(mu_i / d ** 2, SLAB_ALBEDO, mu_i, 1.0)
    return out


@pytest.mark.slow
def test09_slab_profile_against_volpath(variant):
    """The dipole against volumetric path tracing of a thick slab (40 x 40 x 20 mfp, albedo 0.95).

    Measured (48x48, 1024 spp reference, llvm, 2 cores): relMSE of 'jensen' (Lambertian, no single
    scattering) 0.0032 -- radially binned ratio dipole/volpath 1.11 under the light (normal incidence)
    falling to 0.97 at 55 degrees (oblique light enters shallower, the dipole ignores it); adding the
    single-scattering term gives 0.085 (+25 %: the source one mean free path deep already holds the first
    scattering), 'better' (directional diffusion radiance) 0.076 (+25 % at normal view). Threshold for the
    default model 0.01 (at 512 spp the reference's own noise is about 0.002).
    """
    from matedit.core.metrics import relmse
    ref = _slab_reference(512)
    results = {}
    for model in dipole.MODELS:
        for single in (False, True):
            test = _slab_dipole(model, single)
            rgb = lambda a: np.repeat(a[..., None], 3, axis=2) * 10.0   # noqa: E731  (scale to ~1)
            results[(model, single)] = relmse(rgb(test), rgb(ref))
    print("slab relMSE", results)
    assert all(np.isfinite(v) for v in results.values())
    assert results[("jensen", False)] < 0.01
    assert results[("jensen", False)] == min(results.values())
