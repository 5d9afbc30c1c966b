"""The ``phong`` BSDF and its shared maths (DESIGN.md section 3; Lafortune & Willems 1994).

What each test establishes, in the manner of Mitsuba's own BSDF tests (``src/bsdfs/tests/``):

- test01: the plugin loads with its documented defaults, flags, and editable parameters, and renders
  in a scene (vectorised calls) exactly like Mitsuba's ``diffuse`` when ``ks = 0``.
- test02: ``eval`` equals the closed form, computed here independently in numpy (float64).
- test03: reciprocity and two-sidedness.
- test04: ``sample`` is consistent with ``eval`` and ``pdf`` (weight = eval / pdf, same pdf), and its
  weights are unbiased: their mean is the directional albedo (quadrature, or closed form).
- test05: the sampling density is the one ``pdf`` reports (``mi.chi2`` chi-square test).
- test06: energy: directional albedo by quadrature (= kd for ks = 0, <= 1 for kd + ks = 1).
- test07: textures (bitmap, mesh_attribute) and :func:`reference.phong.parameter_ranges`.
- test08: no NaN or Inf at the extremes of alpha and cos_r, in values and gradients.

Each threshold carries the value measured when it was set (``# measured ...``: llvm_ad_rgb, float32).
The variant comes from the session fixture in ``conftest.py`` (``reference.use_variant()``).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from matedit.core.errors import UserError
from reference import phong


# --- helpers ----------------------------------------------------------------------------------------------

def make_bsdf(kd=0.3, ks=0.6, alpha=10.0):
    """A ``phong`` BSDF with constant parameters (scalars or RGB triples)."""
    def rgb(v):
        return {"type": "rgb", "value": list(v)} if np.ndim(v) else float(v)
    return mi.load_dict({"type": "phong", "kd": rgb(kd), "ks": rgb(ks), "alpha": float(alpha)})


def direction(theta_deg, phi_deg=0.0):
    """Unit vector at polar angle ``theta`` from +z (local frame) and azimuth ``phi``."""
    t, p = np.radians(theta_deg), np.radians(phi_deg)
    return mi.ScalarVector3f(float(np.sin(t) * np.cos(p)), float(np.sin(t) * np.sin(p)), float(np.cos(t)))


def random_directions(rng, n):
    """``n`` directions uniform on the sphere, as float32 numpy (n, 3)."""
    v = rng.normal(size=(n, 3))
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def interaction(wi_np):
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi_np))
    si.wi = mi.Vector3f(wi_np.T)
    return si


def closed_form(kd, ks, alpha, wi, wo):
    """``f |cos theta_o|`` of DESIGN.md section 3 in float64, for (n, 3) arrays of local directions."""
    wi, wo = wi.astype(np.float64), wo.astype(np.float64)
    cos_i, cos_o = wi[:, 2], wo[:, 2]
    cos_r = -wi[:, 0] * wo[:, 0] - wi[:, 1] * wo[:, 1] + wi[:, 2] * wo[:, 2]     # wo . (-x, -y, z)
    spec = (alpha + 2) / (2 * np.pi) * np.maximum(cos_r, 0.0) ** alpha
    f = np.asarray(kd)[None, :] / np.pi + np.asarray(ks)[None, :] * spec[:, None]
    return np.where((cos_i * cos_o > 0)[:, None], f * np.abs(cos_o)[:, None], 0.0)


def to_np(color):
    """(n, 3) numpy array of a Color3f."""
    return np.asarray(color, dtype=np.float64).reshape(3, -1).T


class LobeDomain:
    """The sphere parametrised around an axis, with cells crowded towards it: a ``mi.chi2`` domain.

    ``(phi, u)`` in ``[-pi, pi] x [-1, 1]`` maps to the direction at azimuth ``phi`` and polar angle
    ``cos theta = 1 - 2 s^k``, ``s = (1 - u) / 2``, about ``axis``. Mitsuba's ``SphericalDomain`` (k = 1
    about +z) puts a lobe with ``alpha = 1000`` (``1 - cos theta ~ 1e-3``) inside one row of cells,
    where the trapezoid rule of ``ChiSquareTest.tabulate_pdf`` cannot integrate it; centred on ``R(wi)``
    with k = 3 the lobe spans tens of rows. The domain is not area-preserving: densities over it are
    solid-angle densities times ``|d omega / d(phi, u)| = k s^(k-1)`` (:meth:`jacobian`).
    """

    def __init__(self, axis, k=3):
        self.frame = mi.Frame3f(mi.Vector3f(axis))
        self.k = k

    def bounds(self):
        return mi.ScalarBoundingBox2f([-dr.pi, -1], [dr.pi, 1])

    def aspect(self):
        return 2

    def map_forward(self, p):
        s = (1 - p.y) * 0.5
        cos_theta = 1 - 2 * dr.power(s, self.k)
        sin_theta = dr.safe_sqrt(dr.fma(-cos_theta, cos_theta, 1))
        sin_phi, cos_phi = dr.sincos(p.x)
        return self.frame.to_world(mi.Vector3f(cos_phi * sin_theta, sin_phi * sin_theta, cos_theta))

    def map_backward(self, d):
        local = self.frame.to_local(d)
        s = dr.power(dr.maximum((1 - local.z) * 0.5, 0), 1 / self.k)
        return mi.Vector2f(dr.atan2(local.y, local.x), 1 - 2 * s)

    def jacobian(self, d):
        s = (1 - self.map_backward(d).y) * 0.5
        return self.k * dr.power(s, self.k - 1)


def directional_albedo(bsdf, wi, *, axis=None, k=3, n_s=2000, n_phi=1024):
    """``int f(wi, wo) |cos theta_o| d wo`` by the midpoint rule in :class:`LobeDomain` coordinates.

    ``axis`` defaults to ``R(wi)`` (resolves narrow lobes); with ``axis = +z`` and ``k = 1`` the grid is
    uniform in ``(cos theta, phi)`` and exact for the Lambertian term (linear in ``cos theta``).
    """
    wi = np.asarray(wi, dtype=np.float64)
    if axis is None:
        axis = [-wi[0], -wi[1], abs(wi[2])] if wi[2] >= 0 else [-wi[0], -wi[1], wi[2]]
    frame = mi.Frame3f(mi.Vector3f(mi.ScalarVector3f(*[float(a) for a in axis])))
    s = (np.arange(n_s) + 0.5) / n_s
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi
    S, PHI = np.meshgrid(s, phi, indexing="ij")
    cos_t = 1 - 2 * S ** k
    sin_t = np.sqrt(np.maximum(0, 1 - cos_t ** 2))
    local = np.stack([np.cos(PHI) * sin_t, np.sin(PHI) * sin_t, cos_t]).reshape(3, -1)
    wo = frame.to_world(mi.Vector3f(local.astype(np.float32)))
    si = dr.zeros(mi.SurfaceInteraction3f, n_s * n_phi)
    si.wi = mi.Vector3f(mi.ScalarVector3f(*[float(x) for x in wi]))
    value = to_np(bsdf.eval(mi.BSDFContext(), si, wo))
    jac = (2 * k * S ** (k - 1)).reshape(-1, 1)          # d omega = 2k s^(k-1) ds dphi
    return (value * jac).sum(axis=0) / n_s * (2 * np.pi / n_phi)


# --- test01: the plugin -----------------------------------------------------------------------------------

def test01_create_defaults_and_flags():
    bsdf = mi.load_string('<bsdf version="3.0.0" type="phong"/>')
    assert phong.is_phong(bsdf) and isinstance(bsdf, phong.phong_class())
    r = phong.parameter_ranges(bsdf)
    assert np.allclose(r.kd_max, phong.DEFAULT_KD) and np.allclose(r.ks_max, phong.DEFAULT_KS)
    assert r.alpha_min == phong.DEFAULT_ALPHA
    assert bsdf.component_count() == 2
    both_sides = mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide
    assert bsdf.flags(phong.DIFFUSE_COMPONENT) == mi.BSDFFlags.DiffuseReflection | both_sides
    assert bsdf.flags(phong.GLOSSY_COMPONENT) == mi.BSDFFlags.GlossyReflection | both_sides
    assert not mi.has_flag(bsdf.flags(), mi.BSDFFlags.Transmission)
    assert "Phong[" in str(bsdf) and "kd =" in str(bsdf)
    phong.register()                                      # registering twice is harmless
    assert phong.phong_class() is phong.Phong


def test01_misspelled_parameter_is_refused():
    # Mitsuba refuses unqueried properties of Python plugins too, naming them.
    with pytest.raises(RuntimeError, match="alhpa"):
        mi.load_string('<bsdf version="3.0.0" type="phong"><float name="alhpa" value="5"/></bsdf>')


def test01_traverse_edits_parameters():
    bsdf = make_bsdf(kd=[0.1, 0.2, 0.3], ks=0.2, alpha=10.0)
    params = mi.traverse(bsdf)
    assert {"kd.value", "ks.value", "alpha.value"} <= set(params.keys())
    params["kd.value"] = mi.Color3f(0.5, 0.4, 0.3)
    params["alpha.value"] = 50.0
    params.update()
    si = interaction(np.array([[0, 0, 1]], np.float32))
    value = to_np(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(0, 0, 1)))[0]
    expected = closed_form([0.5, 0.4, 0.3], [0.2] * 3, 50.0, np.array([[0, 0, 1.0]]), np.array([[0, 0, 1.0]]))
    assert np.allclose(value, expected[0], rtol=1e-6)


def test01_context_selects_lobes():
    bsdf = make_bsdf(kd=0.3, ks=0.6, alpha=20.0)
    rng = np.random.default_rng(1)
    wi, wo = random_directions(rng, 1000), random_directions(rng, 1000)
    si = interaction(wi)
    wo_dr = mi.Vector3f(wo.T)
    for component, kd, ks in [(phong.DIFFUSE_COMPONENT, 0.3, 0.0), (phong.GLOSSY_COMPONENT, 0.0, 0.6)]:
        ctx = mi.BSDFContext(mi.TransportMode.Radiance, mi.BSDFFlags.All, component)
        expected = closed_form([kd] * 3, [ks] * 3, 20.0, wi, wo)
        assert np.allclose(to_np(bsdf.eval(ctx, si, wo_dr)), expected, rtol=1e-4, atol=1e-7)
        bs, _ = bsdf.sample(ctx, si, mi.Float(rng.random(1000)), mi.Point2f(rng.random((2, 1000))))
        assert np.all(np.asarray(bs.sampled_component) == component)


def two_object_scene(floor_bsdf, ball_bsdf):
    """A floor and a ball (two BSDFs: Mitsuba dispatches to them by vectorised calls), a point light."""
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 4},
        "sensor": {"type": "perspective", "fov": 60,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -2, 2], target=[0, 0, 0],
                                                              up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 4}},
        "light": {"type": "point", "position": [0.3, -0.5, 1.5], "intensity": {"type": "rgb", "value": 3.0}},
        "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(2), "bsdf": floor_bsdf},
        "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5, "bsdf": ball_bsdf}})


def test01_renders_like_diffuse_when_ks_is_zero():
    # With ks = 0 the plugin samples the cosine lobe from the same variates as Mitsuba's `diffuse`:
    # the same seed gives the same paths, so any difference is an error of eval, sample or pdf.
    def rgb(v):
        return {"type": "rgb", "value": v}
    ours = mi.render(two_object_scene({"type": "phong", "kd": rgb([0.2, 0.5, 0.8]), "ks": 0.0},
                                      {"type": "phong", "kd": rgb([0.7, 0.3, 0.1]), "ks": 0.0}), seed=3)
    ref = mi.render(two_object_scene({"type": "diffuse", "reflectance": rgb([0.2, 0.5, 0.8])},
                                     {"type": "diffuse", "reflectance": rgb([0.7, 0.3, 0.1])}), seed=3)
    ours, ref = np.asarray(ours), np.asarray(ref)
    assert ref.max() > 0.5
    assert np.abs(ours - ref).max() < 1e-5 * ref.max()   # measured 1.5e-8 (max 1.5)
    glossy = np.asarray(mi.render(two_object_scene(
        {"type": "phong", "kd": rgb([0.2, 0.5, 0.8]), "ks": 0.2, "alpha": 1000.0},
        {"type": "phong", "kd": 0.1, "ks": 0.9, "alpha": 30.0}), seed=3))
    assert np.all(np.isfinite(glossy)) and glossy.min() >= 0


# --- test02: eval is the closed form ----------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [0.5, 1.0, 10.0, 100.0, 1000.0, 1e4])
def test02_eval_matches_closed_form(alpha):
    rng = np.random.default_rng(2)
    n = 20000
    wi = random_directions(rng, n)
    # Half the wo near R(wi), where the lobe is large and pow() is sensitive.
    wo = random_directions(rng, n)
    near = np.stack([-wi[:, 0], -wi[:, 1], wi[:, 2]], 1) + rng.normal(size=(n, 3)) * 2 / np.sqrt(alpha + 1)
    wo[: n // 2] = (near / np.linalg.norm(near, axis=1, keepdims=True))[: n // 2]
    kd, ks = [0.2, 0.3, 0.4], [0.5, 0.4, 0.3]
    bsdf = make_bsdf(kd=kd, ks=ks, alpha=alpha)
    value, pdf = bsdf.eval_pdf(mi.BSDFContext(), interaction(wi), mi.Vector3f(wo.T))
    value = to_np(value)
    expected = closed_form(kd, ks, alpha, wi, wo)
    err = np.abs(value - expected) / np.maximum(expected, 1e-3 * expected.max())
    # float32 rounding of cos_r (~6e-8) is amplified alpha times by pow():
    assert err.max() < 1e-6 * (alpha + 10)      # measured 2.3e-7 (alpha 1) ... 8.4e-4 (alpha 1e4)
    assert np.allclose(to_np(bsdf.eval(mi.BSDFContext(), interaction(wi), mi.Vector3f(wo.T))), value)


def test02_lobes_are_linear_in_kd_ks():
    rng = np.random.default_rng(3)
    alpha = mi.Float(rng.uniform(1, 200, 1000))
    cos_r = mi.Float(rng.uniform(-1, 1, 1000))
    cos_i, cos_o = mi.Float(rng.uniform(-1, 1, 1000)), mi.Float(rng.uniform(-1, 1, 1000))
    kd, ks = mi.Color3f(0.1, 0.2, 0.3), mi.Color3f(0.4, 0.5, 0.6)
    diffuse, specular = phong.phong_lobes(alpha, cos_r)
    same = np.asarray(cos_i * cos_o > 0)
    f = to_np(phong.phong_brdf(kd, ks, alpha, cos_i, cos_o, cos_r))
    f_lin = to_np(kd * diffuse + ks * specular)
    assert np.allclose(f[same], f_lin[same], rtol=1e-6) and np.all(f[~same] == 0)


def test02_reflect():
    rng = np.random.default_rng(4)
    w, n = random_directions(rng, 100), random_directions(rng, 100)
    r = np.asarray(phong.reflect(mi.Vector3f(w.T), mi.Vector3f(n.T))).T
    r_flip = np.asarray(phong.reflect(mi.Vector3f(w.T), mi.Vector3f(-n.T))).T
    assert np.allclose(r, 2 * np.sum(n * w, 1, keepdims=True) * n - w, atol=1e-6)
    assert np.allclose(r, r_flip, atol=1e-6)
    r_local = np.asarray(phong.reflect(mi.Vector3f(w.T), mi.Vector3f(0, 0, 1))).T
    assert np.allclose(r_local, w * [-1, -1, 1], atol=1e-7)


# --- test03: reciprocity, two-sidedness -------------------------------------------------------------------

@pytest.mark.parametrize("alpha", [1.0, 30.0, 1000.0])
def test03_reciprocity(alpha):
    rng = np.random.default_rng(5)
    wi, wo = random_directions(rng, 20000), random_directions(rng, 20000)
    keep = (np.abs(wi[:, 2]) > 1e-2) & (np.abs(wo[:, 2]) > 1e-2)
    wi, wo = wi[keep], wo[keep]
    bsdf, ctx = make_bsdf(alpha=alpha), mi.BSDFContext()
    f_io = to_np(bsdf.eval(ctx, interaction(wi), mi.Vector3f(wo.T))) / np.abs(wo[:, 2:])
    f_oi = to_np(bsdf.eval(ctx, interaction(wo), mi.Vector3f(wi.T))) / np.abs(wi[:, 2:])
    rel = np.abs(f_io - f_oi) / np.maximum(f_io, 1e-12)
    assert rel.max() < 1e-5                      # measured 1.2e-7


def test03_two_sided():
    rng = np.random.default_rng(6)
    wi, wo = random_directions(rng, 20000), random_directions(rng, 20000)
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), np.abs(wo[:, 2])
    flip = np.array([1, 1, -1], np.float32)
    bsdf, ctx = make_bsdf(alpha=40.0), mi.BSDFContext()

    def eval_pdf(a, b):
        value, pdf = bsdf.eval_pdf(ctx, interaction(a), mi.Vector3f(b.T))
        return to_np(value), np.asarray(pdf)

    front, front_pdf = eval_pdf(wi, wo)
    back, back_pdf = eval_pdf(wi * flip, wo * flip)
    assert front.max() > 0
    assert np.allclose(back, front, rtol=1e-6, atol=0) and np.allclose(back_pdf, front_pdf, rtol=1e-6)
    for a, b in [(wi, wo * flip), (wi * flip, wo)]:     # opposite sides: no transmission
        value, pdf = eval_pdf(a, b)
        assert np.all(value == 0) and np.all(pdf == 0)


# --- test04: sample agrees with eval and pdf --------------------------------------------------------------

@pytest.mark.parametrize("kd, ks, alpha", [(0.3, 0.6, 1.0), (0.3, 0.6, 100.0), (0.0, 1.0, 1000.0),
                                           (0.7, 0.0, 10.0), ([0.1, 0.5, 0.2], [0.6, 0.1, 0.3], 1e4)])
def test04_sample_weight_is_eval_over_pdf(kd, ks, alpha):
    rng = np.random.default_rng(7)
    n = 50000
    wi = random_directions(rng, n)                       # both sides of the surface
    bsdf, ctx = make_bsdf(kd=kd, ks=ks, alpha=alpha), mi.BSDFContext()
    si = interaction(wi)
    bs, weight = bsdf.sample(ctx, si, mi.Float(rng.random(n)), mi.Point2f(rng.random((2, n))))
    value, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    weight, value, pdf = to_np(weight), to_np(value), np.asarray(pdf)
    bs_pdf, wo = np.asarray(bs.pdf), np.asarray(bs.wo).T

    assert np.all(np.isfinite(weight)) and np.all(np.isfinite(bs_pdf))
    assert np.allclose(np.linalg.norm(wo, axis=1), 1, atol=1e-5)
    assert np.allclose(bs_pdf, pdf, rtol=1e-6, atol=0)  # measured 0 (same code path)
    ok = pdf > 0
    assert ok.mean() > 0.5                               # measured 0.83 (alpha 1) ... 1.0 (ks = 0)
    # measured max relative difference 1.1e-7
    assert np.allclose(weight[ok], value[ok] / pdf[ok, None], rtol=1e-5, atol=1e-7)
    # Rejected samples are exactly those that left wi's side, and weigh nothing.
    rejected = ~ok
    assert np.all(weight[rejected] == 0)
    assert np.all(wo[rejected, 2] * wi[rejected, 2] <= 0)
    assert np.all(wo[ok, 2] * wi[ok, 2] > 0)
    glossy = np.asarray(bs.sampled_component) == phong.GLOSSY_COMPONENT
    sampled_type = np.asarray(bs.sampled_type)
    assert np.all(sampled_type[glossy] == int(mi.BSDFFlags.GlossyReflection))
    assert np.all(sampled_type[~glossy] == int(mi.BSDFFlags.DiffuseReflection))
    assert np.all(np.asarray(bs.eta) == 1)


def sampled_albedo(bsdf, wi, n=500_000, seed=8):
    """Mean and standard error of the sample weights: an importance-sampled directional albedo."""
    rng = np.random.default_rng(seed)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = mi.Vector3f(wi)
    _, weight = bsdf.sample(mi.BSDFContext(), si, mi.Float(rng.random(n, np.float32)),
                            mi.Point2f(rng.random((2, n), np.float32)))
    w = np.asarray(weight[0], np.float64)
    return w.mean(), w.std() / np.sqrt(n)


@pytest.mark.parametrize("theta", [0, 60, 85])
@pytest.mark.parametrize("alpha", [1, 100, 1000])
@pytest.mark.parametrize("kd, ks", [(0.3, 0.6), (0.0, 1.0)])
def test04_sampled_albedo_matches_quadrature(kd, ks, alpha, theta):
    # The weights are unbiased only if pdf is the true sampling density, normalisation included: this
    # catches errors of relative size 1/alpha that a chi-square test cannot see at alpha >= 100.
    bsdf, wi = make_bsdf(kd=kd, ks=ks, alpha=alpha), direction(theta)
    mean, std_error = sampled_albedo(bsdf, wi)
    quadrature = directional_albedo(bsdf, wi)[0]
    # quadrature error measured <= 1.2e-6 (alpha 1000, theta 0); |z| measured <= 2.1
    assert abs(mean - quadrature) < 5 * std_error + 2e-6, (mean, quadrature, std_error)


@pytest.mark.parametrize("kd, ks", [(0.3, 0.6), (0.0, 1.0)])
def test04_sampled_albedo_closed_form_narrow_lobe(kd, ks):
    # alpha = 1e4 is beyond a float32 quadrature (error ~1e-4): use closed forms instead. At normal
    # incidence the albedo is kd + ks. At 60 degrees the lobe (width ~0.01 rad) lies 30 degrees above
    # the horizon; the terms of cos(theta_o) odd about R(wi) integrate to 0, leaving ks cos(60 deg).
    bsdf = make_bsdf(kd=kd, ks=ks, alpha=1e4)
    mean, std_error = sampled_albedo(bsdf, direction(0))
    assert abs(mean - (kd + ks)) < 5 * std_error + 1e-6       # measured 3.8e-8 (se 1.0e-7)
    mean, std_error = sampled_albedo(bsdf, direction(60))
    # measured 1.2e-5 (se 1.2e-5, ks only), 1.7e-4 (se 3.0e-4, kd 0.3)
    assert abs(mean - (kd + ks * 0.5)) < 5 * std_error + 1e-6


# --- test05: chi-square test of the sampling density ------------------------------------------------------

CHI2_CASES = [(kd, ks, alpha, theta)
              for alpha in (1, 10, 100, 1000) for theta in (0, 45, 85) for kd, ks in [(0.3, 0.6)]] + [
    (0.0, 1.0, 100, 45),       # specular only: every sample from the lobe, many rejected
    (0.0, 0.8, 1000, 85),
    (0.5, 0.0, 10, 45),        # diffuse only
    (0.3, 0.6, 100, 135),      # wi below the surface (back side)
]


@pytest.mark.parametrize("kd, ks, alpha, theta", CHI2_CASES)
def test05_chi2(kd, ks, alpha, theta):
    wi = direction(theta)
    xml = (f'<rgb name="kd" value="{kd}"/><rgb name="ks" value="{ks}"/>'
           f'<float name="alpha" value="{alpha}"/>')
    sample_func, pdf_func = mi.chi2.BSDFAdapter("phong", xml, wi=wi)
    domain = LobeDomain([-wi.x, -wi.y, wi.z])            # centred on R(wi)

    chi2 = mi.chi2.ChiSquareTest(
        domain=domain,
        sample_func=sample_func,
        pdf_func=lambda wo: pdf_func(wo) * domain.jacobian(wo),
        sample_dim=3,
        res=101,
        ires=8,
        sample_count=1_000_000,
    )
    # measured p-values 0.26 (diffuse only) ... 0.97; at 1 % over all cases (Bonferroni)
    assert chi2.run(0.01, test_count=len(CHI2_CASES) + 1), chi2.messages


def test05_chi2_spherical_domain():
    # The same check in Mitsuba's own setting (SphericalDomain about +z), where it can resolve the lobe.
    wi = direction(45)
    sample_func, pdf_func = mi.chi2.BSDFAdapter(
        "phong", '<rgb name="kd" value="0.3"/><rgb name="ks" value="0.6"/><float name="alpha" value="10"/>',
        wi=wi)
    chi2 = mi.chi2.ChiSquareTest(domain=mi.chi2.SphericalDomain(), sample_func=sample_func,
                                 pdf_func=pdf_func, sample_dim=3, ires=8)
    assert chi2.run(0.01, test_count=len(CHI2_CASES) + 1), chi2.messages   # measured p = 0.59


# --- test06: energy ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("theta", [0, 30, 60, 85])
def test06_albedo_is_kd_without_specular(theta):
    kd = [0.2, 0.5, 0.9]
    bsdf = make_bsdf(kd=kd, ks=0.0, alpha=10.0)
    albedo = directional_albedo(bsdf, direction(theta), axis=[0, 0, 1], k=1, n_s=1000, n_phi=256)
    assert np.allclose(albedo, kd, rtol=1e-5, atol=0)    # measured 7.3e-8 (relative)


@pytest.mark.parametrize("alpha", [1, 10, 100, 1000, 1e4])
@pytest.mark.parametrize("kd", [0.0, 0.3])
def test06_albedo_at_most_one(alpha, kd):
    ks = 1.0 - kd
    bsdf = make_bsdf(kd=kd, ks=ks, alpha=alpha)
    albedo = {theta: directional_albedo(bsdf, direction(theta))[0] for theta in (0, 45, 85, 180 - 45)}
    # Normal incidence, closed form: the lobe's normalisation (alpha + 2) / (2 pi) makes it exactly ks.
    # measured 1 - 6e-8 (alpha 1) ... 1 - 1.6e-6 (1000), 1 - 1.3e-5 (1e4: quadrature error)
    assert abs(albedo[0] - 1.0) < 5e-5
    for theta, a in albedo.items():
        assert a <= 1.0 + 1e-6, (theta, a)               # measured max 1 - 6e-8 (theta 0)
    assert albedo[85] < albedo[45] < albedo[0]           # the lobe loses energy below the horizon
    assert abs(albedo[135] - albedo[45]) < 1e-6          # back side = front side; measured 0


# --- test07: textures and parameter ranges ----------------------------------------------------------------

KD_TEXELS = np.array([[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]],
                      [[0.7, 0.6, 0.5], [0.3, 0.2, 0.1]]], np.float32)     # rows v, columns u


def lambert_value(bsdf, si):
    """eval at wi = wo = +z with ks = 0: kd / pi."""
    si.wi = mi.Vector3f(0, 0, 1)
    return to_np(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(0, 0, 1))) * np.pi


def test07_bitmap_kd_at_texels():
    bsdf = mi.load_dict({"type": "phong", "ks": 0.0,
                         "kd": {"type": "bitmap", "data": mi.TensorXf(KD_TEXELS), "raw": True}})
    si = dr.zeros(mi.SurfaceInteraction3f, 4)
    si.uv = mi.Point2f([0.25, 0.75, 0.25, 0.75], [0.25, 0.25, 0.75, 0.75])    # texel centres
    expected = KD_TEXELS.reshape(-1, 3)
    assert np.allclose(lambert_value(bsdf, si), expected, atol=1e-6)
    assert np.allclose(to_np(bsdf.eval_attribute_3("kd", si)), expected, atol=1e-7)
    assert np.allclose(to_np(bsdf.eval_diffuse_reflectance(si)), expected, atol=1e-7)
    si.uv = mi.Point2f(0.5, 0.5)                          # bilinear: mean of the four texels
    assert np.allclose(to_np(bsdf.eval_attribute_3("kd", si)), KD_TEXELS.mean((0, 1)), atol=1e-6)
    r = phong.parameter_ranges(bsdf)
    assert np.allclose(r.kd_min, [0.1, 0.2, 0.1]) and np.allclose(r.kd_max, [0.7, 0.6, 0.6])
    assert r.sum_exact and np.allclose(r.sum_max, r.kd_max)


def test07_srgb_png_is_decoded(tmp_path):
    path = tmp_path / "kd.png"
    mi.Bitmap(np.full((2, 2, 3), 128, np.uint8), pixel_format=mi.Bitmap.PixelFormat.RGB).write(str(path))
    bsdf = mi.load_dict({"type": "phong", "kd": {"type": "bitmap", "filename": str(path)}})
    c = 128 / 255
    linear = ((c + 0.055) / 1.055) ** 2.4                 # sRGB EOTF: 0.21586
    r = phong.parameter_ranges(bsdf)
    assert np.allclose(r.kd_max, linear, atol=1e-4) and np.allclose(r.kd_min, linear, atol=1e-4)


def square_mesh(bsdf=None, kd=None):
    """Two triangles over [0, 1]^2 at z = 0, with the per-vertex attribute ``vertex_kd``."""
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    mesh = mi.Mesh("square", vertex_count=4, face_count=2, props=props, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0])
    params["faces"] = mi.UInt32([0, 1, 2, 0, 2, 3])
    params["vertex_texcoords"] = mi.Float([0, 0, 1, 0, 1, 1, 0, 1])
    params.update()
    mesh.add_attribute("vertex_kd", 3, np.asarray(kd, np.float32).ravel().tolist())
    return mesh


VERTEX_KD = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9], [0.0, 0.1, 0.2]])


def hits(scene, xy):
    """Surface interactions of rays straight down at the points ``xy`` (n, 2) of the square."""
    xy = np.asarray(xy, np.float32)
    ray = mi.Ray3f(mi.Point3f(xy[:, 0], xy[:, 1], np.ones(len(xy), np.float32)), mi.Vector3f(0, 0, -1))
    si = scene.ray_intersect(ray)
    assert np.all(np.asarray(si.is_valid()))
    return si


def barycentric_kd(xy):
    """kd interpolated by hand: triangle (0, 1, 2) below the diagonal x = y, (0, 2, 3) above."""
    out = []
    for x, y in xy:
        if x >= y:      # p = b1 (1, 0) + b2 (1, 1)
            b = {0: 1 - x, 1: x - y, 2: y}
        else:           # p = b2 (1, 1) + b3 (0, 1)
            b = {0: 1 - y, 2: x, 3: y - x}
        out.append(sum(w * VERTEX_KD[v] for v, w in b.items()))
    return np.array(out)


XY = [[0.75, 0.25], [0.25, 0.75], [0.5, 0.1], [0.02, 0.97], [0.999, 0.001]]


def test07_mesh_attribute_kd_in_python():
    bsdf = mi.load_dict({"type": "phong", "ks": 0.0, "kd": {"type": "mesh_attribute", "name": "vertex_kd"}})
    mesh = square_mesh(bsdf, VERTEX_KD)
    scene = mi.load_dict({"type": "scene", "square": mesh})
    si = hits(scene, XY)
    assert np.allclose(to_np(si.bsdf().eval_attribute_3("kd", si)), barycentric_kd(XY), atol=1e-6)
    assert np.allclose(lambert_value(bsdf, si), barycentric_kd(XY), atol=1e-6)
    r = phong.parameter_ranges(bsdf, mesh)
    assert np.allclose(r.kd_min, VERTEX_KD.min(0)) and np.allclose(r.kd_max, VERTEX_KD.max(0))


def test07_mesh_attribute_kd_from_xml(tmp_path):
    # A PLY written by Mitsuba keeps the attribute (as properties kd_0, kd_1, kd_2).
    square_mesh(kd=VERTEX_KD).write_ply(str(tmp_path / "square.ply"))
    (tmp_path / "scene.xml").write_text("""<scene version="3.0.0">
        <shape type="ply" id="square">
            <string name="filename" value="square.ply"/>
            <bsdf type="phong">
                <texture type="mesh_attribute" name="kd"><string name="name" value="vertex_kd"/></texture>
                <rgb name="ks" value="0.1"/>
                <float name="alpha" value="30"/>
            </bsdf>
        </shape>
    </scene>""")
    scene = mi.load_file(str(tmp_path / "scene.xml"))
    si = hits(scene, XY)
    assert np.allclose(to_np(si.bsdf().eval_attribute_3("kd", si)), barycentric_kd(XY), atol=1e-6)
    shape = scene.shapes()[0]
    r = phong.parameter_ranges(shape.bsdf(), shape)
    assert np.allclose(r.sum_max, VERTEX_KD.max(0) + 0.1) and r.sum_exact and r.alpha_min == 30


def test07_parameter_ranges():
    # Constants; a float kd above 1 passes Mitsuba (only RGB reflectances are checked) and is reported.
    r = phong.parameter_ranges(make_bsdf(kd=[0.4, 0.2, 0.1], ks=0.6, alpha=5.0))
    assert r.sum_max[0] == 1.0 and r.sum_exact            # 0.4 + 0.6 is exactly 1 in float32
    assert np.allclose(r.sum_max, [1.0, 0.8, 0.7])
    assert r.alpha_min == r.alpha_max == 5.0
    assert phong.parameter_ranges(make_bsdf(kd=1.5, ks=0.0)).sum_max.min() == 1.5

    # Bitmaps of different resolution: kd + ks is bounded, not exact.
    ks_texels = np.full((3, 3, 3), 0.25, np.float32)
    ks_texels[1, 1] = 0.5
    bsdf = mi.load_dict({"type": "phong",
                         "kd": {"type": "bitmap", "data": mi.TensorXf(KD_TEXELS), "raw": True},
                         "ks": {"type": "bitmap", "data": mi.TensorXf(ks_texels), "raw": True},
                         "alpha": {"type": "bitmap", "raw": True,
                                   "data": mi.TensorXf(np.array([[[3.0], [400.0]]], np.float32))}})
    r = phong.parameter_ranges(bsdf)
    assert not r.sum_exact and np.allclose(r.sum_max, [1.2, 1.1, 1.1])
    assert np.allclose([r.alpha_min, r.alpha_max], [3.0, 400.0])

    # Same grid, shifted by to_uv: exact (texels are found through the inverse transform).
    to_uv = mi.ScalarTransform3f().scale([2, 3]).translate([0.1, 0.2])
    bsdf = mi.load_dict({"type": "phong",
                         "kd": {"type": "bitmap", "data": mi.TensorXf(KD_TEXELS), "raw": True,
                                "to_uv": to_uv},
                         "ks": {"type": "bitmap", "data": mi.TensorXf(KD_TEXELS[::-1].copy()), "raw": True,
                                "to_uv": to_uv}})
    r = phong.parameter_ranges(bsdf)
    assert r.sum_exact and np.allclose(r.sum_max, (KD_TEXELS + KD_TEXELS[::-1]).reshape(-1, 3).max(0))
    assert np.allclose(r.kd_min, KD_TEXELS.reshape(-1, 3).min(0))

    # mesh_attribute with a scale, on the mesh.
    bsdf = mi.load_dict({"type": "phong",
                         "kd": {"type": "mesh_attribute", "name": "vertex_kd", "scale": 0.5}})
    r = phong.parameter_ranges(bsdf, square_mesh(bsdf, VERTEX_KD))
    assert np.allclose(r.kd_max, 0.5 * VERTEX_KD.max(0))
    assert np.allclose(r.sum_max, 0.5 * VERTEX_KD.max(0) + phong.DEFAULT_KS) and r.sum_exact


def test07_parameter_ranges_refuses():
    bsdf = mi.load_dict({"type": "phong", "kd": {"type": "mesh_attribute", "name": "vertex_kd"}})
    with pytest.raises(UserError, match="mesh_attribute"):
        phong.parameter_ranges(bsdf)                      # no mesh to read the attribute from
    with pytest.raises(UserError, match="^scene.xml:7: "):
        phong.parameter_ranges(bsdf, where="scene.xml:7")
    bsdf = mi.load_dict({"type": "phong", "kd": {"type": "checkerboard"}})
    with pytest.raises(UserError, match="checkerboard|Checkerboard"):
        phong.parameter_ranges(bsdf)


# --- test08: numerical safety -----------------------------------------------------------------------------

ALPHAS = [1e-3, 1.0, 1e4]
COS_R = [-1.0, 0.0, 1e-30, 1e-8, 0.5, 1 - 6e-8, 1.0]


def test08_lobes_finite_at_extremes():
    a, c = np.meshgrid(np.array(ALPHAS, np.float32), np.array(COS_R, np.float32), indexing="ij")
    alpha, cos_r = mi.Float(a.ravel()), mi.Float(c.ravel())
    dr.enable_grad(alpha, cos_r)
    diffuse, specular = phong.phong_lobes(alpha, cos_r)
    lobe_pdf = phong.phong_lobe_pdf(alpha, cos_r)
    pdf = phong.phong_pdf(mi.Float(0.5), alpha, mi.Float(1.0), mi.Float(1e-8), cos_r)
    f = phong.phong_brdf(mi.Color3f(0.3), mi.Color3f(0.6), alpha, mi.Float(1.0), mi.Float(1e-8), cos_r)
    dr.backward(specular + lobe_pdf + pdf + dr.sum(f))
    for x in (diffuse, specular, lobe_pdf, pdf, f[0], dr.grad(alpha), dr.grad(cos_r)):
        assert np.all(np.isfinite(np.asarray(x))), x
    spec = np.asarray(specular).reshape(a.shape)
    expected = (a.astype(np.float64) + 2) / (2 * np.pi) * np.maximum(c.astype(np.float64), 0) ** a
    assert np.allclose(spec, expected, rtol=1e-5, atol=0)   # measured 1.3e-6 (alpha 1, cos 1e-30)
    assert np.all(np.asarray(diffuse) == np.float32(1 / np.pi))


def test08_lobe_sampling_finite_at_extremes():
    u = np.array([0.0, 1e-38, 1e-8, 0.5, 1 - 6e-8], np.float32)
    a, uu = np.meshgrid(np.array(ALPHAS, np.float32), u, indexing="ij")
    wo = phong.sample_phong_lobe(mi.Float(a.ravel()), mi.Point2f(uu.ravel(), uu.ravel()))
    wo = np.asarray(wo).T
    assert np.all(np.isfinite(wo)) and np.allclose(np.linalg.norm(wo, axis=1), 1, atol=1e-6)
    assert np.all(wo[:, 2] >= 0)
    # The series for sin^2 keeps narrow lobes' shape: cos theta = u^(1/(alpha+1)), u clamped to the
    # smallest normal float32.
    u_clamped = np.maximum(uu.ravel().astype(np.float64), np.finfo(np.float32).tiny)
    cos_expected = u_clamped ** (1 / (a.ravel().astype(np.float64) + 1))
    sin_expected = np.sqrt(1 - cos_expected ** 2)
    assert np.allclose(np.hypot(wo[:, 0], wo[:, 1]), sin_expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("alpha", ALPHAS)
def test08_plugin_finite_at_extremes(alpha):
    bsdf, ctx = make_bsdf(alpha=alpha), mi.BSDFContext()
    wi = np.array([[0.6, 0, 0.8], [0, 0, 1], [1, 0, 0], [0.6, 0, -0.8]], np.float32)
    # wo: exactly R(wi), perpendicular to it, grazing, and a lobe sample
    for wo in ([-0.6, 0, 0.8], [0.8, 0, 0.6], [1, 0, 0], [0, 1, 0]):
        value, pdf = bsdf.eval_pdf(ctx, interaction(wi), mi.Vector3f(wo))
        assert np.all(np.isfinite(to_np(value))) and np.all(np.isfinite(np.asarray(pdf)))
    u = np.array([0.0, 1e-38, 0.5, 1 - 6e-8], np.float32)
    bs, weight = bsdf.sample(ctx, interaction(wi), mi.Float(u), mi.Point2f(u, u[::-1]))
    assert np.all(np.isfinite(to_np(weight))) and np.all(np.isfinite(np.asarray(bs.pdf)))
    assert np.all(np.isfinite(np.asarray(bs.wo)))
