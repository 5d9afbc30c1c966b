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


#: Models whose footprint softening keeps the plane totals exactly (pbd: approximately, test02b).
EXACT_TOTALS = [m for m in dipole.MODELS if m != "pbd"]


@pytest.mark.parametrize("model", EXACT_TOTALS)
@pytest.mark.parametrize("albedo", [0.5, 0.95, 0.99])
@pytest.mark.parametrize("footprint_mfp", [0.0, 0.5, 1.5])
def test02_profile_totals_closed_forms_and_footprint_conserves(model, albedo, footprint_mfp):
    sigma_t = 50.0
    a = footprint_mfp / sigma_t
    t_phi, t_E = dipole.profile_totals(sigma_t, albedo, model)
    n_phi = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, model, footprint=a)[0], sigma_t)
    n_E = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, model, footprint=a)[1], sigma_t)
    assert n_phi == pytest.approx(t_phi, rel=1e-5, abs=1e-12)
    assert n_E == pytest.approx(t_E, rel=1e-5)


@pytest.mark.parametrize("albedo", [0.5, 0.95, 0.99])
def test02b_pbd_totals_by_quadrature_and_footprint(albedo):
    """pbd's totals (beam quadrature, kappa share by Gauss-Laguerre) against adaptive quadrature of its terms;
    with a footprint the per-node rescaling ignores kappa, so the totals drift (measured below)."""
    sigma_t = 50.0
    t_phi, t_E = dipole.profile_totals(sigma_t, albedo, "pbd")
    for fp, tol in ((0.0, 1e-3), (0.5, 0.08), (1.5, 0.17)):
        # measured |n/t - 1| at 0.5 / 0.95 / 0.99: fp 0: E 1.8e-4 / 8e-5 / 6e-5, phi < 1e-9;
        # fp 0.5 mfp: E 0.063 / 0.034 / 0.027, phi 0.021 / 0.013 / 0.011; fp 1.5 mfp: E 0.146 / 0.078 / 0.060
        a = fp / sigma_t
        n_phi = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, "pbd", footprint=a)[0], sigma_t)
        n_E = _plane_integral(lambda r: dipole.profile_terms(r, sigma_t, albedo, "pbd", footprint=a)[1], sigma_t)
        assert n_phi == pytest.approx(t_phi, rel=tol)
        assert n_E == pytest.approx(t_E, rel=tol)


def _chandrasekhar_h(albedo: float, mu0: float, n: int = 200) -> float:
    """H(mu0) of isotropic scattering, solved by iterating 1/H = sqrt(1-a) + a/2 int mu' H(mu') / (mu + mu')."""
    x, w = np.polynomial.legendre.leggauss(n)
    mu, w = 0.5 * (x + 1), 0.5 * w
    h = np.ones(n)
    for _ in range(5000):
        h_new = 1 / (math.sqrt(1 - albedo) + albedo / 2 * np.sum(w * mu * h / (mu[:, None] + mu), axis=1))
        if np.max(np.abs(h_new - h)) < 1e-13:
            break
        h = h_new
    return 1 / (math.sqrt(1 - albedo) + albedo / 2 * np.sum(w * mu * h / (mu0 + mu)))


@pytest.mark.parametrize("albedo", [0.1, 0.3, 0.5, 0.8, 0.9, 0.96, 0.99, 0.999])
def test02c_burley_albedo_is_the_half_space_total(albedo):
    # Chandrasekhar: the plane albedo of an index-matched isotropic half space at normal incidence is
    # 1 - H(1) sqrt(1 - a); burley's A is it, burley_ss's A plus the single-scattering exitance too.
    exact = 1 - _chandrasekhar_h(albedo, 1.0) * math.sqrt(1 - albedo)
    A = float(dipole.total_reflectance(100.0, albedo, "burley"))
    assert A == pytest.approx(exact, rel=1e-3)       # measured worst 5e-4 (fit of H(1), albedo >= 0.05)
    assert float(dipole.total_reflectance(100.0, albedo, "burley_ss")) == pytest.approx(A, rel=1e-12)
    ss = albedo * (1 - math.log(2)) / 2
    assert float(dipole.total_reflectance(100.0, albedo, "burley_ss", single=False)) == pytest.approx(A - ss, rel=1e-9)
    # The single-scattering exitance at normal incidence, by quadrature of single_scattering over the view.
    num = integrate.quad(lambda mu: dipole.single_scattering(1.0, albedo, 1.0, mu) * mu * 2 * math.pi, 0, 1)[0]
    assert float(dipole.single_scattering_total(albedo)) == pytest.approx(num, rel=1e-9)


@pytest.mark.parametrize("albedo", [0.1, 0.5, 0.9, 0.96, 0.99, 0.999])
def test02d_incidence_weights_make_each_exitance_the_half_space_total(albedo):
    """R(mu) = 1 - H(mu) sqrt(1 - a) against the solved H equation (Hapke 2002's H is used), its cosine average
    against quadrature, the single-scattering exitance at oblique light against quadrature, and each model's
    weight times its plane total equals the target (every order for diffuse light)."""
    g = math.sqrt(1 - albedo)
    for mu in (1.0, 0.5, 0.2, 0.05):
        exact = 1 - _chandrasekhar_h(albedo, mu) * g
        # measured worst: +1.15 % (albedo 0.5, mu 1), +1.06 % (0.9, mu 1)
        assert float(dipole.half_space_reflectance(albedo, mu)) == pytest.approx(exact, rel=0.015, abs=2e-4)
        ss = integrate.quad(lambda mo: dipole.single_scattering(mu, albedo, mu, mo) * mo * 2 * math.pi, 0, 1)[0] / mu
        assert float(dipole.single_scattering_exitance(albedo, mu)) == pytest.approx(ss, rel=1e-7)
    rd = integrate.quad(lambda m: 2 * m * (1 - _chandrasekhar_h(albedo, m, 64) * g), 0, 1)[0]
    assert float(dipole.diffuse_half_space_reflectance(albedo)) == pytest.approx(rd, rel=0.015)
    # grazing light returns more than normal light, diffuse light in between
    assert (dipole.half_space_reflectance(albedo, 0.05) > dipole.diffuse_half_space_reflectance(albedo)
            > dipole.half_space_reflectance(albedo, 1.0))
    for model in dipole.MODELS:
        T = float(dipole.total_reflectance(100.0, albedo, model, single=False))
        for mu in (1.0, 0.3):
            target = float(dipole.half_space_reflectance(albedo, mu))
            if dipole.SINGLE_SCATTERING_DEFAULT[model]:
                target -= float(dipole.single_scattering_exitance(albedo, mu))
            assert float(dipole.incidence_weight(100.0, albedo, model, mu)) * T == pytest.approx(target, rel=1e-9)
        w_d = float(dipole.incidence_weight(100.0, albedo, model))
        assert w_d * T == pytest.approx(float(dipole.diffuse_half_space_reflectance(albedo)), rel=1e-9)
    assert float(dipole.incidence_weight(100.0, 0.0, "burley", 0.5)) == 0.0      # nothing to carry


@pytest.mark.parametrize("model", dipole.MODELS)
def test03_energy_and_limits(model):
    albedo = np.linspace(0.0, 1.0, 101)
    R = dipole.total_reflectance(100.0, albedo, model)
    assert np.all(np.isfinite(R))
    assert R[0] == 0.0
    assert np.all(np.diff(R) > 0)                 # more albedo, more light
    if model == "pbd":
        # pbd at eta = 1: kappa removes less than the single scattering it adds back (Habel et al.'s
        # corrections are tuned for a refractive boundary): R(1) = 1.096 (measured), and 1.009 at 0.999.
        assert R[-1] == pytest.approx(1.096, abs=0.01)
    else:
        assert R[-1] == pytest.approx(1.0, abs=1e-9)  # no absorption: every photon comes back out
        assert np.all(R <= 1.0 + 1e-12)
    # Finite everywhere, including r = 0 and zero albedo.
    r = np.array([0.0, 1e-9, 1e-3, 1.0, 1e3])
    for a in (0.0, 0.5, 1.0):
        phi, E = dipole.profile_terms(r, 100.0, a, model, footprint=0.0)
        assert np.all(np.isfinite(phi)) and np.all(np.isfinite(E)) and np.all(E >= 0) and np.all(phi >= 0)
        assert (a > 0) == (E[0] > 0)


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


@pytest.mark.parametrize("model", dipole.MODELS)
def test07_reach_holds_the_tail(model):
    sigma_t, albedo = 100.0, 0.99
    reach = dipole.effective_reach(sigma_t, albedo, tolerance=1e-3, model=model)
    _, total = dipole.profile_totals(sigma_t, albedo, model)
    inside = integrate.quad(lambda r: dipole.profile_terms(r, sigma_t, albedo, model)[1] * 2 * math.pi * r, 0,
                            reach, limit=400, points=[1e-4, 0.01, 0.1])[0]
    # pbd: its kappa is 1 in the tail, where the reach is found, and < 1 near the source: the tail's share of
    # the kappa-reduced total is larger (measured 1.155e-3).
    assert 1 - inside / total == pytest.approx(1e-3 if model != "pbd" else 1.155e-3, rel=0.03)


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
    """Every profile against volumetric path tracing of a thick slab (40 x 40 x 20 mfp, albedo 0.95).

    History: with the dipoles only, 'jensen' (Lambertian, no single scattering) was the closest (relMSE 0.0032;
    radially binned ratio 1.11 under the light, 0.97 at 55 degrees); adding the single-scattering term to it
    gives +25 % (its real source, one mean free path deep, already holds the first scattering). The default
    'burley_ss' splits the two: normalized diffusion for the multiply scattered light plus the exact single
    scattering; the default 'burley' holds every order in its profile. Thresholds: the measured values (48x48, 512 spp reference, llvm, 2 cores) next to them; at
    512 spp the reference's own noise is about 0.002.
    """
    from approx.settings import SINGLE_SCATTERING_DEFAULT, TranslucentSettings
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
    default = TranslucentSettings().model
    assert results[(default, SINGLE_SCATTERING_DEFAULT[default])] < 0.015  # measured 0.0093 (burley)
    assert results[("burley_ss", True)] < 0.008                              # measured 0.0040
    assert results[("jensen", False)] < 0.01                                 # measured 0.0041
    assert results[("burley_ss", True)] < 0.5 * results[("burley_ss", False)]   # measured 0.0040 vs 0.055
    assert results[("jensen", True)] > 5 * results[("jensen", False)]          # double count: 0.086 vs 0.0041


# --- transport: an isolated sphere of the bundled creature's medium, light at 45 degrees -----------------
SPHERE_XML = """<scene version="3.0.0">
 <integrator type="volpath"><integer name="max_depth" value="{max_depth}"/></integrator>
 <sensor type="perspective"><float name="fov" value="{fov}"/>
  <transform name="to_world"><lookat origin="0, 0, 1" target="0, 0, 0" up="0, 1, 0"/></transform>
  <sampler type="independent"><integer name="sample_count" value="{spp}"/></sampler>
  <film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/>
   <rfilter type="box"/></film></sensor>
 <emitter type="point"><point name="position" x="1.41421356" y="0" z="1.41421356"/>
  <rgb name="intensity" value="1"/></emitter>
 <shape type="sphere"><float name="radius" value="0.2"/><bsdf type="null"/>
  <medium type="homogeneous" name="interior"><rgb name="albedo" value="0.96, 0.99, 0.975"/>
   <rgb name="sigma_t" value="1"/><float name="scale" value="100"/><phase type="isotropic"/></medium></shape>
</scene>"""


@pytest.mark.slow
def test10_profiles_on_an_isolated_sphere_against_volpath(variant, tmp_path):
    """burley_ss (+ single scattering) and the default on a sphere 20 mfp in radius of the scene's medium
    (sigma_t 100, albedo 0.96 / 0.99 / 0.975), lit at 45 degrees to the view, against volpath: object-pixel
    mean ratio and relMSE per channel (translucent stage, indirect none, exact shadow rays), and the single
    scattering term against volpath max_depth = 2 (single scattering exactly, through a null boundary).
    The classical dipole is measured alongside: the default must be closer."""
    import mitsuba as mi
    import reference
    from approx.gbuffer import render_gbuffer
    from approx.irradiance_samples import exact_visibility_fn
    from approx.scene_data import SceneData
    from approx.settings import TranslucentSettings
    from approx.translucent import TranslucentRenderer
    from matedit.core.metrics import relmse
    res, spp = 48, 256
    fov = 2 * math.degrees(math.atan(0.22 / math.sqrt(1 - 0.04)))
    text = lambda d: SPHERE_XML.format(max_depth=d, fov=fov, spp=spp, res=res)  # noqa: E731
    full = np.array(mi.render(mi.load_string(text(-1), optimize=False), seed=3), dtype=np.float64)[..., :3]
    single = np.array(mi.render(mi.load_string(text(2), optimize=False), seed=3), dtype=np.float64)[..., :3]
    path = tmp_path / "sphere.xml"
    path.write_text(text(-1))
    sd = SceneData.from_scene(reference.load_scene(path))
    gb = render_gbuffer(sd)
    stats = {}
    for model in ("burley_ss", TranslucentSettings().model, "jensen"):
        # "jensen" here is the classical dipole: its power unweighted by the incidence.
        incidence = "profile" if model == "jensen" else "exact"
        tr = TranslucentRenderer(sd, TranslucentSettings(model=model, indirect="none", incidence=incidence),
                                 visibility=exact_visibility_fn(sd.scene))
        r = tr.render(gb)
        img = np.asarray(gb.resolve(r.radiance), dtype=np.float64).reshape(res, res, 3)
        ss = np.asarray(gb.resolve(r.single), dtype=np.float64).reshape(res, res, 3)
        mask = np.asarray(gb.resolve(dr.select(r.mask, 1.0, 0.0))).reshape(res, res) > 0.999
        ratio = img[mask].mean(0) / full[mask].mean(0)
        k = 1.0 / full[mask].mean(0)              # relMSE of images scaled to a mean of 1 (its eps then bites alike)
        err = [relmse(np.repeat(img[..., c:c + 1] * k[c], 3, 2), np.repeat(full[..., c:c + 1] * k[c], 3, 2),
                      mask=mask) for c in range(3)]
        ss_ratio = ss[mask].mean(0) / single[mask].mean(0)
        stats[model] = (ratio, err, ss_ratio)
    print("sphere 45 deg", stats)
    ratio, err, ss_ratio = stats["burley_ss"]
    assert np.all(np.abs(ratio - 1) < 0.09)       # measured 0.932 / 0.954 / 0.937 of volpath
    assert max(err) < 0.025                       # measured 0.0119 / 0.0185 / 0.0131
    assert np.all(np.abs(ss_ratio - 1) < 0.03)    # measured 0.989: the half-space single scattering
    d_ratio, d_err, _ = stats[TranslucentSettings().model]
    j_ratio, j_err, _ = stats["jensen"]
    # default burley: 0.882 / 0.914 / 0.892, relMSE 0.032 / 0.026 / 0.029; jensen: 0.862 / 0.913 / 0.881,
    # relMSE 0.040 / 0.028 / 0.034.
    assert np.all(d_ratio > 0.85) and max(d_err) < 0.04
    assert np.mean(np.abs(d_ratio - 1)) < np.mean(np.abs(j_ratio - 1)) and max(d_err) < max(j_err)
    assert np.all(np.abs(ratio - 1) < np.abs(j_ratio - 1))
