"""Tests of the translucent stage: irradiance samples, hierarchical splatting, lookups, bad input."""
from __future__ import annotations

import math
import re
from dataclasses import replace
import tempfile

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

import reference
from approx import dipole
from approx.caches import place_caches
from approx.gbuffer import render_gbuffer
from approx.irradiance_samples import CacheIrradiance, poisson_disk_samples, traced_indirect_irradiance
from approx.lumitexel import to_maps
from approx.paraboloid import paraboloid_grid
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.scene_data import SceneData
from approx.settings import PRCSettings, TranslucentSettings
from approx.shadowmap import build_shadow_maps
from approx.translucent import TranslucentRenderer
from approx.translucent_gi import record_texels
from approx.translucent_transmittance import MediumTable, exact_transmittance_fn
from matedit.core.errors import UserError
from matedit.core.metrics import relmse
from matedit.core.timing import KernelCounter
from reference.render import ReferenceSettings, render_reference

from .conftest import SCENES, scene_xml


def _medium_sphere(*, radius=0.4, sigma_t=50.0, albedo="0.95", center=(0.0, 0.0, 0.5), ident="blob"):
    x, y, z = center
    return (f'<shape type="sphere" id="{ident}"><point name="center" x="{x}" y="{y}" z="{z}"/>'
            f'<float name="radius" value="{radius}"/><bsdf type="null"/>'
            f'<medium type="homogeneous" name="interior"><rgb name="albedo" value="{albedo}"/>'
            f'<rgb name="sigma_t" value="1"/><float name="scale" value="{sigma_t}"/>'
            f'<phase type="isotropic"/></medium></shape>')


def _setup(write_scene, shapes, *, res=48, emitters=None, **settings):
    path = write_scene(scene_xml(shapes, width=res, height=res, emitters=emitters))
    sd = SceneData.from_scene(reference.load_scene(path))
    gb = render_gbuffer(sd)
    tr = TranslucentRenderer(sd, TranslucentSettings(**settings))
    return sd, gb, tr


def test01_poisson_disk_spacing_area_determinism(write_scene):
    scene = reference.load_scene(write_scene(scene_xml(_medium_sphere())))
    shape = [s for s in scene.shapes() if s.id() == "blob"][0]
    a = poisson_disk_samples(shape, 0.03, seed=3)
    b = poisson_disk_samples(shape, 0.03, seed=3)
    c = poisson_disk_samples(shape, 0.03, seed=4)
    np.testing.assert_array_equal(a.p, b.p)                       # same seed, same samples
    assert not np.array_equal(a.p[:10], c.p[:10])
    d, _ = cKDTree(a.p).query(a.p, k=2)
    assert d[:, 1].min() >= 0.03 * (1 - 1e-6)                     # Poisson-disk property
    assert d[:, 1].max() < 2 * 0.03 * 1.5                         # and nearly maximal: no big holes
    assert a.area.sum() == pytest.approx(4 * math.pi * 0.4 ** 2, rel=1e-6)
    assert np.all(np.einsum("ij,ij->i", a.n, a.p - [0, 0, 0.5]) > 0)   # outward normals


def test02_projection_matches_gbuffer_pixels(write_scene):
    sd, gb, tr = _setup(write_scene, _medium_sphere(), res=40)
    u, v, z = tr.camera.project(gb.points.p)
    lane = np.arange(gb.size)
    pix = lane // gb.spp
    valid = np.array(gb.points.valid)
    ux, vy = np.floor(np.array(u)).astype(int), np.floor(np.array(v)).astype(int)
    assert np.mean((ux == pix % gb.width)[valid] & (vy == pix // gb.width)[valid]) > 0.999


def _brute_force(tr, gb, mine):
    """Exact sum over all samples at the pixels' receivers (NumPy), the renderer's (Lambertian) profile."""
    obj = tr.objects[0]
    E = np.array(tr.sample_power()).T                                   # entering power, weighted for incidence
    sp = tr.samples.host[0].p
    area = tr.samples.host[0].area
    p = np.array(gb.points.p).T
    m = np.array(mine)
    pix = np.arange(gb.size) // gb.spp
    cnt = np.bincount(pix[m], minlength=gb.width * gb.height)
    pos = np.stack([np.bincount(pix[m], p[m, a], gb.width * gb.height) for a in range(3)], 1) / np.maximum(cnt, 1)[:, None]
    rec = np.flatnonzero(cnt > 0)
    out = np.zeros((len(rec), 3))
    for c in range(3):
        for chunk in np.array_split(np.arange(len(rec)), 8):
            d = np.linalg.norm(pos[rec[chunk], None, :] - sp[None, :, :], axis=2)
            _, Et = dipole.profile_terms(d, obj.medium.sigma_t[c], obj.medium.albedo[c], tr.settings.model,
                                         footprint=np.sqrt(area / np.pi)[None, :])
            out[chunk, c] = (Et * E[None, :, c]).sum(axis=1) / np.pi
    return rec, out


def test03_hierarchy_matches_brute_force(write_scene):
    """Clustered multiresolution splats against the exact sum over every sample at the same receivers.

    Measured (48x48, sphere r = 0.4, 50 / unit, spacing 0.75 mfp): near_spacings = 4: mean -0.1 %, per-pixel
    relMSE 7e-4; near_spacings = 2 (the default, twice as fast): mean -1.3 %, relMSE 0.013 (errors on
    the unlit side, where only coarse levels contribute); 8: relMSE 7e-6.
    """
    sd, gb, tr = _setup(write_scene, _medium_sphere(), indirect="none", spacing_mfp=0.75, near_spacings=4.0)
    result = tr.render(gb)
    assert len(tr.objects[0].levels) >= 3                           # the hierarchy is used
    mine = result.mask
    rec, exact = _brute_force(tr, gb, mine)
    lane = np.arange(gb.size)
    first = np.zeros(gb.width * gb.height, dtype=np.int64) - 1
    m = np.array(mine)
    first[(lane // gb.spp)[m][::-1]] = lane[m][::-1]                 # a lane of each pixel
    approx = np.array(result.radiance).T[first[rec]]
    assert np.mean(approx) == pytest.approx(np.mean(exact), rel=0.02)   # measured -1.3 %
    err = relmse(approx[None].astype(np.float32), exact[None].astype(np.float32))
    print("hierarchy vs brute force relMSE", err, "mean ratio", np.mean(approx) / np.mean(exact))
    assert err < 2e-3


@pytest.mark.slow
def test04_uniform_light_on_a_large_sphere_gives_rd_over_pi(write_scene):
    """Uniform diffuse irradiance E on a sphere much larger than the profile: Lo = E R_d / pi, R_d the
    half space's reflectance under diffuse light (Chandrasekhar's H; the incidence weights,
    ``TranslucentSettings.incidence = exact``), and with ``incidence = profile`` the profile's own plane total
    (the default profile: Lambertian, no single-scattering term)."""
    sd, gb, tr = _setup(write_scene, _medium_sphere(radius=0.9, sigma_t=100.0, center=(0, 0, 0)),
                        indirect="external", res=32)
    tr.visibility = lambda index, p, ng, active=True: dr.zeros(mi.Float, dr.width(p))  # no direct light
    tr.set_indirect(dr.full(mi.Color3f, 1.0, tr.samples.count))
    assert dipole.profile_weights(tr.settings.model).w_mu == 0 and not tr.settings.adds_single_scattering
    for incidence, rd in (("exact", dipole.diffuse_half_space_reflectance(0.95)),
                          ("profile", dipole.total_reflectance(100.0, 0.95, tr.settings.model))):
        tr.settings = replace(tr.settings, incidence=incidence)
        result = tr.render(gb)
        L = np.array(result.radiance).T[np.array(result.mask)]
        # Curvature (radius 90 mfp) and the reach cut (1e-3): jensen under 2 %; the default burley -2.4 %
        # (profile) and -2.4 % (exact; measured: its 1/r peak puts more of the light near the entry point, where
        # the sphere bends away from the plane).
        assert np.median(L[:, 0]) == pytest.approx(float(rd) / math.pi, rel=0.03)


def test05_finite_and_plausible_for_thin_low_albedo_and_shadowed(write_scene):
    # Thin: a sphere 2 mfp across, low albedo 0.5: finite, non-negative, not brighter than a white diffuser.
    sd, gb, tr = _setup(write_scene, _medium_sphere(radius=0.2, sigma_t=5.0, albedo="0.5"), indirect="none")
    r = tr.render(gb)
    L = np.array(r.radiance)
    assert np.all(np.isfinite(L)) and np.all(L >= 0)
    E_max = float(np.max(np.array(tr.sample_irradiance())))
    assert L.max() <= E_max / math.pi
    # Albedo 0 and 1 stay finite.
    for a in ("0", "1"):
        sd, gb, tr = _setup(write_scene, _medium_sphere(albedo=a), indirect="none", res=24)
        r = tr.render(gb)
        L = np.array(r.radiance)
        assert np.all(np.isfinite(L))
        if a == "0":            # nothing diffuses; the floor seen through 40 mfp of it is exp(-40) dim
            assert np.array(r.multiple).max() == 0.0 and L.max() < 1e-9
    # A translucent object the light cannot see (the light is below the floor): finite, zero.
    below = ('<emitter type="point"><point name="position" x="0" y="0" z="-2"/>'
             '<rgb name="intensity" value="5"/></emitter>')
    sd, gb, tr = _setup(write_scene, _medium_sphere(), emitters=below, indirect="traced", res=24)
    L = np.array(tr.render(gb).radiance)
    assert np.all(np.isfinite(L)) and L.max() < 1e-6


def test06_radiance_at_surface_points_matches_the_splats(write_scene):
    """The lumitexel lookup (receivers at the samples) against the screen splats, at the G-buffer points."""
    sd, gb, tr = _setup(write_scene, _medium_sphere(), indirect="none")
    r = tr.render(gb)
    lookup = tr.prepare_points(gb.points.p, gb.points.object_id)
    L = tr.radiance_at(lookup, gb.points.n, gb.wo)
    m = np.array(r.mask)
    a, b = np.array(L).T[m], np.array(r.radiance).T[m]
    assert np.all(np.isfinite(a))
    assert np.mean(a) == pytest.approx(np.mean(b), rel=0.03)
    # Per point, sample receivers alias (a point on a sample sees its peak): measured median 9 %.
    assert np.median(np.abs(a - b) / (b + 1e-3)) < 0.15
    assert np.all(np.array(L).T[~m] == 0.0)


def test07_albedo_edit_needs_no_compile(write_scene):
    sd, gb, tr = _setup(write_scene, _medium_sphere(), indirect="none")
    base = np.array(tr.render(gb).radiance).sum()
    tr.set_medium("blob", albedo=[0.8, 0.8, 0.8])
    tr.render(gb)                                          # kernels for this structure exist already
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    tr.set_medium("blob", albedo=[0.7, 0.7, 0.7])
    darker = np.array(tr.render(gb).radiance).sum()
    history = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    jit = [k for k in history if k.get("type") == dr.KernelType.JIT]
    assert jit and all(k.get("cache_hit") for k in jit)
    assert darker < base
    with pytest.raises(UserError, match="albedo"):
        tr.set_medium("blob", albedo=[1.2, 0.5, 0.5])
    with pytest.raises(UserError, match="not a translucent"):
        tr.set_medium("floor", albedo=0.5)


@pytest.mark.parametrize("medium, match", [
    ('<rgb name="albedo" value="1.5"/><rgb name="sigma_t" value="1"/>', "albedo"),
    ('<rgb name="albedo" value="-0.1"/><rgb name="sigma_t" value="1"/>', "albedo"),
    ('<rgb name="albedo" value="0.9"/><rgb name="sigma_t" value="0"/>', "sigma_t"),
    ('<rgb name="albedo" value="0.9"/><rgb name="sigma_t" value="-2"/>', "sigma_t"),
    ('<rgb name="albedo" value="0.9"/><rgb name="sigma_t" value="1"/><float name="scale" value="0"/>', "scale"),
])
def test08_bad_media_are_refused(write_scene, medium, match):
    shape = ('<shape type="sphere" id="blob"><float name="radius" value="0.3"/><bsdf type="null"/>'
             f'<medium type="homogeneous" name="interior">{medium}<phase type="isotropic"/></medium></shape>')
    with pytest.raises(UserError, match=match):
        reference.load_scene(write_scene(scene_xml(shape)))


def test09_open_mesh_is_refused(write_scene):
    shape = ('<shape type="rectangle" id="sheet"><bsdf type="null"/>'
             '<medium type="homogeneous" name="interior"><rgb name="albedo" value="0.9"/>'
             '<rgb name="sigma_t" value="10"/><phase type="isotropic"/></medium></shape>')
    with pytest.raises(UserError):
        reference.load_scene(write_scene(scene_xml(shape)))


def test_pipeline_translucent_stage_on_the_bundled_scene():
    """`ApproxRenderer.render('translucent')` = direct light + dipole splats, finite, only on the object.

    Checked against volpath on the object's pixels at 48x48 (64 spp reference). Measured here: relMSE 0.107
    with the default one-bounce gather (the 512x512 bench: 0.118); without the translucent term 0.65;
    reference noise (whole image) 0.019. The threshold 0.3 catches a lost translucent term.
    """
    scene = reference.load_scene(SCENES / "translucent.xml", res=(48, 48))
    renderer = ApproxRenderer(scene)
    direct = renderer.render("direct").image
    out = renderer.render("translucent")
    mask = out.channels["translucent_mask"] > 0.99
    assert np.isfinite(out.image).all() and mask.sum() > 20
    assert np.allclose(out.image[~mask & (out.channels["translucent_mask"] == 0)],
                       direct[~mask & (out.channels["translucent_mask"] == 0)])
    assert out.image[mask].mean() > 0.02
    ref = render_reference(scene, "translucent", ReferenceSettings(spp=64, seed=1), progress=False)
    err = relmse(out.image, ref.image, mask=mask)
    assert err < 0.3, err  # measured 0.107


# --- the translucent objects in the PRC renderer's `full` ------------------------------------------------
_PRC_RES = 64


@pytest.fixture(scope="module")
def prc_translucent():
    """PRC `full` of translucent.xml at 64x64 (1,500 caches, 16x16 lumitexels) and volpath `full` (128 spp)."""
    scene = reference.load_scene(SCENES / "translucent.xml", res=(_PRC_RES, _PRC_RES))
    settings = PRCSettings(caches=1500, lumitexel_size=16, bounce_size=16)
    renderer = PRCRenderer(scene, prc=settings)
    out = renderer.render("full")
    ref = render_reference(scene, "full", ReferenceSettings(spp=128, seed=1), progress=False)
    return scene, settings, renderer, out, ref


def _near_object(mask, tmask, grow):
    return binary_dilation(mask, iterations=grow) & (tmask == 0)


@pytest.mark.slow
def test10_prc_full_includes_translucent_objects(prc_translucent):
    """`full` = PRC direct + indirect + dipole splats lit through the caches, against volpath's `full`.

    Measured (64x64, reference 128 spp seed 1): object relMSE 0.042 (against a 256-spp reference 0.036;
    the translucent module's one-bounce traced gather: 0.104; no indirect light on the samples: 0.32);
    the rest of the frame 0.0145 (0.0097 against 256 spp). The object's mean is 16 % darker than volpath:
    the dipole's own bias here (the path-traced gather measures the same, scripts/bench_translucent.py).
    """
    scene, settings, renderer, out, ref = prc_translucent
    tmask = out.channels["translucent_mask"]
    mask = tmask > 0.99
    assert np.isfinite(out.image).all() and mask.sum() > 80
    assert renderer.translucent.settings.indirect_with_caches == "gather"
    assert renderer.translucent_renderer().settings.indirect == "external"
    # The null boundary reflects nothing: on the object `full` is the translucent light alone.
    np.testing.assert_allclose(out.image[mask], out.channels["translucent"][mask], rtol=1e-5, atol=1e-7)
    err_obj = relmse(out.image, ref.image, mask=mask)
    err_rest = relmse(out.image, ref.image, mask=~mask)
    print("PRC full: object relMSE", err_obj, "rest", err_rest, "mean ratio", out.image[mask].mean() / ref.image[mask].mean())
    assert err_obj < 0.06, err_obj          # measured 0.042
    assert err_rest < 0.02, err_rest        # measured 0.0145
    assert 0.7 < out.image[mask].mean() / ref.image[mask].mean() < 1.1     # measured 0.84


@pytest.mark.slow
def test11_cache_gather_beats_the_traced_one_bounce_gather(prc_translucent):
    """The default (final gather through the caches) against the alternatives, same caches and pixels.

    Measured object relMSE (64x64, reference 128 spp): gather 0.042, traced (one bounce) 0.104, lookup
    (cosine level at the samples, the caches being on other surfaces) 0.174.
    """
    scene, settings, renderer, out, ref = prc_translucent
    mask = out.channels["translucent_mask"] > 0.99
    errs = {"gather": relmse(out.image, ref.image, mask=mask)}
    for mode in ("traced", "lookup"):
        other = PRCRenderer(scene, prc=settings, translucent=TranslucentSettings(indirect_with_caches=mode)).render("full").image
        assert np.isfinite(other).all()
        errs[mode] = relmse(other, ref.image, mask=mask)
    print("object relMSE by indirect source", errs)
    assert errs["gather"] < errs["traced"] < errs["lookup"]
    with pytest.raises(UserError, match="indirect source"):
        PRCRenderer(scene, prc=settings, translucent=TranslucentSettings(indirect_with_caches="caches"))


def test12_lumitexels_see_the_translucent_light(prc_translucent, monkeypatch):
    """Texels whose rays hit the object read its light, and the floor and walls near it get closer to volpath.

    Measured relMSE of the pixels within 5 px of the object (64x64, reference 128 spp): 0.021 with the
    object's light in the lumitexels (two-bounce irradiance on its samples), 0.039 without it.
    """
    scene, settings, renderer, out, ref = prc_translucent
    tmask = out.channels["translucent_mask"]
    near = _near_object(tmask > 0.99, tmask, 5)
    lanes = renderer.translucent_records()
    assert lanes.points is not None and dr.width(lanes.lanes) > 100
    # Those texels are lit in the one-bounce maps (the null boundary alone would leave them black).
    lum = renderer.lumitexels()
    base = np.asarray(lum.direct(renderer.scene_data.materials))
    with_light = np.asarray(renderer.lumitexel_state(bounces=False).direct)
    assert with_light.sum() > base.sum() and np.all(with_light >= base - 1e-6)
    without = PRCRenderer(scene, prc=settings)
    monkeypatch.setattr(without, "add_translucent_light", lambda maps: maps)
    dark = without.render("full").image
    e_with, e_without = relmse(out.image, ref.image, mask=near), relmse(dark, ref.image, mask=near)
    print("near-object relMSE with / without the object's light in the lumitexels", e_with, e_without)
    assert e_with < 0.8 * e_without          # measured 0.021 vs 0.039


def test13_cache_gather_one_bounce_matches_the_traced_gather(write_scene):
    """Without caches' light, the cache gather is the traced one-bounce gather (same rays, same shading)."""
    sd = SceneData.from_scene(reference.load_scene(SCENES / "translucent.xml", res=(16, 16)))
    vis = build_shadow_maps(sd).visibility
    tr = TranslucentRenderer(sd, TranslucentSettings(sample_count=2000, indirect="none"), visibility=vis)
    caches = place_caches(sd, 200, method="poisson", seed=0)
    gather = CacheIrradiance(sd, tr.samples, caches, vis, rays=16, seed=3)
    a = np.array(gather.irradiance(sd.materials))
    b = np.array(traced_indirect_irradiance(sd, tr.samples, vis, rays=16, seed=3))
    assert np.all(np.isfinite(a)) and a.sum() > 0
    np.testing.assert_allclose(a.sum(axis=1), b.sum(axis=1), rtol=2e-3, atol=1e-6)
    lookup = CacheIrradiance(sd, tr.samples, caches, vis, method="lookup")
    assert np.array(lookup.irradiance(sd.materials)).max() == 0.0     # no pyramid: nothing to look up
    with pytest.raises(ValueError, match="unknown"):
        CacheIrradiance(sd, tr.samples, caches, vis, method="photons")


def test14_prc_full_with_an_unlit_translucent_object(write_scene):
    """A translucent object the light cannot see: finite, and its light is what the room sends it (here 0)."""
    below = ('<emitter type="point"><point name="position" x="0" y="0" z="-2"/>'
             '<rgb name="intensity" value="5"/></emitter>')
    scene = reference.load_scene(write_scene(scene_xml(_medium_sphere(), width=24, height=24, emitters=below)))
    out = PRCRenderer(scene, prc=PRCSettings(caches=64, lumitexel_size=8, bounce_size=8)).render("full")
    # Measured: translucent light at most 2.6e-8 (a shadow-map leak of 0.9 % of the light's irradiance on a
    # few bottom samples, 0.4 from the nearest visible pixel); the whole frame at most 5.8e-6 (the PRC's
    # indirect light of the floor lit from below).
    assert np.isfinite(out.image).all() and out.image.max() < 1e-4
    assert out.channels["translucent"].max() < 1e-6
    assert out.channels["translucent_mask"].max() == 1.0


def _slab(write_scene, *, half=0.05, scale=5.0, albedo=0.3, gap=0.1, res=32):
    """A 1 x 1 slab of thickness 2 half (optical thickness 2 half scale), a weak light `gap` above it."""
    shape = (f'<shape type="cube" id="slab"><transform name="to_world"><scale x="0.5" y="0.5" z="{half}"/>'
             f'<translate z="0.3"/></transform><bsdf type="null"/>'
             f'<medium type="homogeneous" name="interior"><rgb name="albedo" value="{albedo}"/>'
             f'<rgb name="sigma_t" value="1"/><float name="scale" value="{scale}"/><phase type="isotropic"/>'
             f'</medium></shape>')
    light = (f'<emitter type="point"><point name="position" x="0.1" y="0.05" z="{0.3 + half + gap}"/>'
             '<rgb name="intensity" value="0.2"/></emitter>')
    return write_scene(scene_xml(shape, width=res, height=res, emitters=light))


@pytest.mark.parametrize("scale, albedo, ref_mean, measured", [
    (5.0, 0.3, 0.0494, 0.098),      # 0.5 mfp thick, albedo 0.3: 4x too dark (volpath sees the floor through it)
    (5.0, 0.99, 0.1217, 0.080),     # 0.5 mfp, albedo 0.99: 21 % too bright
    (20.0, 0.3, 0.0205, 0.0079),    # 2 mfp, albedo 0.3: 37 % too dark
])
def test15_where_the_dipole_fails_stays_finite_and_plausible(write_scene, scale, albedo, ref_mean, measured):
    """Thin slab, low albedo, light 0.1 above it: the dipole is wrong there, but finite, non-negative, no
    brighter than a white diffuser under the brightest sample's light, and within a factor 5 of volpath.

    ``ref_mean`` is volpath's mean on the slab's pixels (32x32, 256 spp, measured once; the test does not
    re-render it), ``measured`` the relMSE then. With one sample per mean free path the 0.5-mfp slab had 22
    samples (relMSE 0.142 and 0.121): ``TranslucentSettings.min_samples`` (1024) keeps them above a floor.
    """
    renderer = ApproxRenderer(reference.load_scene(_slab(write_scene, scale=scale, albedo=albedo)))
    out = renderer.render("translucent")
    mask = out.channels["translucent_mask"] > 0.99
    tr = renderer.translucent_renderer()
    assert tr.samples.count >= 1000
    L = out.channels["translucent"]
    assert np.all(np.isfinite(out.image)) and L.min() >= 0.0 and mask.sum() > 100
    E_max = float(np.max(np.array(tr.sample_irradiance())))
    assert L.max() <= E_max / math.pi
    assert ref_mean / 5 < out.image[mask].mean() < 5 * ref_mean


@pytest.mark.parametrize("size", [8, 32])
def test16_record_texels_scatter_equals_to_maps(size):
    """The compact scatter of a few records' light (`record_texels`) is `to_maps` of those records alone."""
    T, caches = paraboloid_grid(size).traced_count, 5
    rng = np.random.default_rng(7)
    lanes = np.sort(rng.choice(caches * T, size=caches * T // 7, replace=False))
    values = np.zeros((3, caches * T), dtype=np.float32)
    values[:, lanes] = rng.random((3, lanes.size), dtype=np.float32) + 0.1
    expected = np.asarray(to_maps(mi.Color3f(values), size, caches))
    slot, target = record_texels(lanes, size)
    assert np.unique(target).size == target.size                  # no two records write one float
    maps = dr.zeros(mi.Float, 3 * caches * size * size)
    compact = values[:, lanes]
    for k in range(3):
        dr.scatter_reduce(dr.ReduceOp.Add, maps, mi.Float(compact[k][slot]), mi.UInt32(target + k * size * size),
                          mode=dr.ReduceMode.NoConflicts)
    np.testing.assert_array_equal(np.asarray(maps), expected)


def _albedo_scene(folder, albedo):
    """translucent.xml with the creature's albedo replaced (for a freshly built reference renderer)."""
    text = (SCENES / "translucent.xml").read_text()
    text = text.replace('value="meshes/', f'value="{(SCENES / "meshes").as_posix()}/')
    text = re.sub(r'(<rgb name="albedo" value=")[^"]*(")', rf'\g<1>{albedo}, {albedo}, {albedo}\g<2>', text)
    path = folder / f"translucent_albedo_{albedo}.xml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test17_prc_set_medium_albedo_refreshes_full(prc_translucent, tmp_path):
    """`PRCRenderer.set_medium(albedo=...)` refreshes `full` (translucent pass and the caches that see the
    object), compiles nothing on a further albedo edit, and matches a renderer built with that albedo.

    Measured (64x64, 1,500 caches): object mean 0.38x after albedo (0.96, 0.99, 0.975) -> 0.8; against the
    freshly built renderer, object relMSE 2.2e-6 and whole frame 1.8e-5 (the fresh one's first frame lights
    the samples by two bounces, the edited one through the previous frame's caches; bounce iteration
    warm-started).
    """
    scene, settings, _, out, _ = prc_translucent
    renderer = PRCRenderer(scene, prc=settings)
    renderer.render("full")
    mask = out.channels["translucent_mask"] > 0.99
    renderer.set_medium("creature", albedo=0.9)
    renderer.render("full")
    with KernelCounter() as kernels:
        renderer.set_medium("creature", albedo=0.8)
        edited = renderer.render("full").image
    assert kernels.compiled == 0
    ratio = edited[mask].mean() / out.image[mask].mean()
    print("object mean after albedo 0.8 / before", ratio)
    assert 0.25 < ratio < 0.6               # measured 0.38: a high-albedo medium is very sensitive to it
    fresh = PRCRenderer(reference.load_scene(_albedo_scene(tmp_path, 0.8), res=(_PRC_RES, _PRC_RES)),
                        prc=settings).render("full").image
    e_obj, e_all = relmse(edited, fresh, mask=mask), relmse(edited, fresh)
    print("set_medium vs fresh renderer: object", e_obj, "frame", e_all)
    assert e_obj < 2e-4 and e_all < 2e-4                          # measured 2.2e-6, 1.8e-5
    with pytest.raises(UserError, match="albedo"):
        renderer.set_medium("creature", albedo=1.5)
    with pytest.raises(UserError, match="not a translucent"):
        renderer.set_medium("floor", albedo=0.5)


def test18_prc_set_medium_sigma_t_rebuilds_the_samples(write_scene):
    """A sigma_t edit re-places the samples and rebuilds what hangs on them; `full` equals a renderer
    built with that medium (same seed, same samples). Measured: relMSE 0 on the frame (24x24, 64 caches)."""
    settings = PRCSettings(caches=64, lumitexel_size=8, bounce_size=8)
    load = lambda scale: reference.load_scene(write_scene(scene_xml(_medium_sphere(sigma_t=scale), width=24, height=24)))  # noqa: E731
    renderer = PRCRenderer(load(20.0), prc=settings, translucent=TranslucentSettings(feedback="two_bounce"))
    before = renderer.render("full").image
    samples = renderer.translucent_renderer().samples.count
    renderer.set_medium("blob", sigma_t=40.0)
    after = renderer.render("full")
    fresh = PRCRenderer(load(40.0), prc=settings, translucent=TranslucentSettings(feedback="two_bounce")).render("full").image
    assert renderer.translucent_renderer().samples.count != samples
    mask = after.channels["translucent_mask"] > 0.99
    assert not np.allclose(after.image[mask], before[mask])
    err = relmse(after.image, fresh)
    print("sigma_t edit vs fresh renderer", err)
    assert err < 1e-3
    with pytest.raises(UserError, match="sigma_t"):
        renderer.set_medium("blob", sigma_t=-1.0)


@pytest.mark.slow
def test19_previous_frame_feedback_is_no_worse_than_two_bounces(prc_translucent):
    """The lumitexels' object light through the previous frame's caches (default) against two bounces
    every frame: after an edit and its undo, both against volpath (64x64, 128 spp).

    Measured relMSE object / near the object (5 px): previous 0.0416 / 0.0193, two_bounce 0.0418 / 0.0206
    (the 128x128 bench with 12,000 caches: object 0.0379 vs 0.0385, near 0.0110 vs 0.0130).
    """
    scene, settings, _, out, ref = prc_translucent
    tmask = out.channels["translucent_mask"]
    mask, near = tmask > 0.99, _near_object(tmask > 0.99, tmask, 5)
    errs = {}
    for feedback in ("previous", "two_bounce"):
        r = PRCRenderer(scene, prc=settings, translucent=TranslucentSettings(feedback=feedback))
        r.render("full")
        r.set_material("floor", kd=[0.3, 0.3, 0.3])
        r.render("full")
        r.reset_material("floor")
        image = r.render("full").image
        errs[feedback] = (relmse(image, ref.image, mask=mask), relmse(image, ref.image, mask=near))
    print("object / near-object relMSE by feedback", errs)
    assert errs["previous"][0] < 1.05 * errs["two_bounce"][0]
    assert errs["previous"][1] < 1.05 * errs["two_bounce"][1]
    with pytest.raises(UserError, match="lumitexels"):
        PRCRenderer(scene, prc=settings, translucent=TranslucentSettings(feedback="three"))


def test20_prc_full_on_an_optically_thin_object(tmp_path):
    """Half a mean free path across: coarse levels of the sample hierarchy find no pair in their band.

    ``PRCRenderer`` used to crash there (``add_translucent_light`` with an empty level of fixed-cluster
    terms); the frame must render, finite and non-negative, with the object's pixels lit.
    """
    text = (SCENES / "translucent.xml").read_text()
    text = text.replace('value="meshes/blob.ply"', f'value="{(SCENES / "meshes" / "blob.ply").as_posix()}"')
    text = re.sub(r'(<float name="scale" value=")[^"]*(")', r'\g<1>1.1628\g<2>', text)
    path = tmp_path / "thin.xml"
    path.write_text(text)
    reference.use_variant()
    r = PRCRenderer(reference.load_scene(path, res=(24, 24)),
                    prc=PRCSettings(caches=300, lumitexel_size=16, bounce_size=8))
    out = r.render("full")
    img, mask = out.image, out.channels["translucent_mask"] > 0.5
    assert np.isfinite(img).all() and img.min() >= 0.0
    assert mask.any() and img[mask].mean() > 0.0


def test21_warm_brdf_edit_touches_only_the_edited_and_translucent_texels():
    """A BRDF edit of an opaque object next to a translucent one: the partial re-shade (the edited object's
    texels and the texels that see the translucent object, whose light is added anew) gives the maps of a
    full re-shade plus the objects' light, bit for bit, and so does the partial convolution input; the
    image lands on a cold renderer's with the same materials.

    The objects' light is the same up to rounding: the samples' diffusion sums are atomic scatter-adds,
    whose order varies between runs. The translucent light reaches the caches one edit late (``feedback = previous``: the samples are lit
    through the last frame's converged caches), so both renderers render once more after a no-op edit
    before the images are compared: then both light the samples through converged caches of the same
    materials, and differ by the warm-started bounce iteration's tolerance only.
    """
    reference.use_variant()
    scene = reference.load_scene(SCENES / "translucent.xml", res=(32, 32))
    settings = PRCSettings(caches=400, lumitexel_size=16, bounce_size=16)
    r = PRCRenderer(scene, prc=settings)
    r.render("full")
    lum, materials = r.lumitexels(), r.scene_data.materials
    ids = r.translucent.object_ids()
    assert ids == {materials.index("creature")}
    floor = materials.index("floor")
    m2 = lum.size ** 2

    def floats(objects):
        t = np.asarray(lum.object_texels(objects)).astype(np.int64)
        out = np.zeros(3 * lum.n_caches * m2, dtype=bool)
        out[((2 * (t // m2) * m2 + t)[:, None] + m2 * np.arange(3)[None]).reshape(-1)] = True
        return out

    floor_or_object = floats([floor, *ids])
    assert 0.0 < floats(list(ids)).mean() < 0.2                 # a small set of the texels
    before = np.asarray(r.lumitexel_state(bounces=False).direct).copy()
    for edit in (dict(kd=[0.2, 0.3, 0.4]), dict(ks=[0.2, 0.2, 0.2], alpha=40.0), dict(kd=[0.5, 0.4, 0.3])):
        r.set_material("floor", **edit)
        state = r.lumitexel_state()
        got = np.asarray(r.lumitexel_state(bounces=False).direct)
        full = np.asarray(r.translucent.add_light(lum.direct(materials), lum))      # the full path, same inputs
        # Bit for bit off the object's texels; on them to rounding (the samples' sums are atomic adds).
        on_object = floats(list(ids))
        assert np.array_equal(got[~on_object], full[~on_object])
        assert np.abs(got - full).max() <= 1e-6 * np.abs(full).max()      # measured 6e-8 of 1.0
        changed = got != before
        assert changed[floats([floor])].any() and not changed[~floor_or_object].any()
        assert np.array_equal(np.asarray(state.direct_input),
                              np.asarray(lum.builder.convolution_input(mi.Float(got), lum.n_caches)))
        before = got.copy()
        r.render("full")
    current = materials.describe("floor")
    r.set_material("floor", **current)                           # no-op: feedback from converged caches
    warm = r.render("full").image
    cold = PRCRenderer(reference.load_scene(SCENES / "translucent.xml", res=(32, 32)), prc=settings)
    cold.set_material("floor", **current)
    cold.render("full")
    cold.set_material("floor", **current)
    ref = cold.render("full").image
    err = relmse(warm, ref)
    print("warm vs cold relMSE", err)
    assert err < 1e-5, err          # measured 1.2e-07


# --- thin parts: light and view transmittance -------------------------------------------------------------
def _rgb_sphere(sigma=(0.2, 0.5, 1.0), scale=10.0, radius=0.4, center=(0.0, 0.0, 0.5), albedo="0.9"):
    x, y, z = center
    return (f'<shape type="sphere" id="blob"><point name="center" x="{x}" y="{y}" z="{z}"/>'
            f'<float name="radius" value="{radius}"/><bsdf type="null"/>'
            f'<medium type="homogeneous" name="interior"><rgb name="albedo" value="{albedo}"/>'
            f'<rgb name="sigma_t" value="{sigma[0]}, {sigma[1]}, {sigma[2]}"/><float name="scale" value="{scale}"/>'
            f'<phase type="isotropic"/></medium></shape>')


def test22_light_transmittance_through_a_sphere_is_beer_lambert(write_scene):
    """Floor points lit through a sphere of rgb sigma_t: exact shadow rays and the shadow maps' translucent
    layer against exp(-sigma_t chord), the chord of the segment point -> light in closed form."""
    sigma, radius, center, light = np.array([2.0, 5.0, 10.0]), 0.4, np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 2.0])
    sd = SceneData.from_scene(reference.load_scene(write_scene(scene_xml(_rgb_sphere(tuple(sigma / 10.0), 10.0, radius)))))
    x = np.linspace(-0.5, 0.5, 41)
    p = np.stack([x, np.full_like(x, 0.05), np.zeros_like(x)], axis=1)
    d = light - p
    L = np.linalg.norm(d, axis=1)
    u = d / L[:, None]
    b = np.einsum("ij,ij->i", u, p - center)
    disc = b * b - (np.sum((p - center) ** 2, axis=1) - radius ** 2)
    chord = np.where(disc > 0, 2.0 * np.sqrt(np.maximum(disc, 0.0)), 0.0)
    expected = np.exp(-sigma[None, :] * chord[:, None])
    P, N = mi.Point3f(np.ascontiguousarray(p.T, dtype=np.float32)), mi.Vector3f(0.0, 0.0, 1.0)
    exact = np.array(exact_transmittance_fn(sd)(0, P, N, True)).T
    np.testing.assert_allclose(exact, expected, atol=2e-4, rtol=2e-3)
    atlas = build_shadow_maps(sd, translucent=MediumTable(sd))
    assert atlas.tau is not None
    smap = np.array(atlas.visibility(0, P, N, True)).T
    err = np.abs(smap - expected).max()
    print("shadow-map transmittance: max abs error", err, "mean", np.abs(smap - expected).mean())
    assert err < 0.06                # measured 0.027 (bilinear texels at the sphere's rim)
    assert np.abs(smap - expected).mean() < 0.01      # measured 0.0033
    # Without translucent objects the maps are the opaque ones: the same grey visibility as before.
    plain = build_shadow_maps(sd)
    assert plain.tau is None
    v = np.array(plain.visibility(0, P, N, True))
    assert v.ndim == 1 and np.all(v[np.abs(x) < 0.2] == 0.0)


def test23_view_transmittance_of_a_slab_matches_the_closed_form(write_scene):
    """Camera rays through a slab see the floor behind it by exp(-sigma_t (view chord + light chord)) times
    the floor's light without the slab: the same pixel of a render of the scene without it (no refraction
    at an index-matched boundary). Through exact shadow rays and through the shadow maps' layer."""
    half, scale = 0.05, 10.0                      # 1 mfp thick
    path = _slab(write_scene, half=half, scale=scale, albedo=0.3, gap=0.6, res=48)
    light = np.array([0.1, 0.05, 0.3 + half + 0.6])
    bare = ApproxRenderer(reference.load_scene(write_scene(scene_xml("", width=48, height=48, emitters=(
        f'<emitter type="point"><point name="position" x="{light[0]}" y="{light[1]}" z="{light[2]}"/>'
        '<rgb name="intensity" value="0.2"/></emitter>')), name="bare.xml")))
    L_bare = bare.render("direct").image
    floor_p = bare.gbuffer().resolve(bare.gbuffer().points.p)        # per pixel: the mean floor point
    cam = np.array([0.0, 0.0, 4.0])
    view_cos = np.abs(cam[2] - floor_p[..., 2]) / np.linalg.norm(cam - floor_p, axis=2)
    light_cos = (light[2] - floor_p[..., 2]) / np.linalg.norm(light - floor_p, axis=2)
    expected = np.exp(-scale * 2 * half * (1.0 / view_cos + 1.0 / light_cos))[..., None] * L_bare
    sd = SceneData.from_scene(reference.load_scene(path))
    gb = render_gbuffer(sd)
    for name, vis in (("exact", None), ("shadow map", build_shadow_maps(sd, translucent=MediumTable(sd)).visibility)):
        tr = TranslucentRenderer(sd, TranslucentSettings(indirect="none"), visibility=vis)
        r = tr.render(gb)
        got = gb.resolve(r.transmitted)
        mask = gb.resolve(r.mask) > 0.999
        inner = mask & (np.abs(floor_p[..., 0]) < 0.4) & (np.abs(floor_p[..., 1]) < 0.4)   # exits through the bottom
        rel = np.abs(got[inner] - expected[inner]) / expected[inner]
        print(name, "view transmittance: median / max relative error", np.median(rel), rel.max(), inner.sum())
        assert inner.sum() > 100 and np.all(np.isfinite(got))
        assert np.median(rel) < 0.01 and rel.max() < 0.03      # measured exact 0.0027 / 0.0028, shadow map 0.0028 / 0.0058
    off = TranslucentRenderer(sd, TranslucentSettings(indirect="none", view_transmittance=False)).render(gb)
    assert off.transmitted is None
    np.testing.assert_allclose(np.array(off.radiance), np.array(r.multiple), rtol=1e-5, atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("albedo, low, high", [
    (0.0, 0.95, 1.05),      # nothing scattered: volpath's floor is the unscattered light alone; measured 1.020
    (0.3, 0.5, 1.0),        # volpath adds the light diffused through the slab onto the floor; measured 0.614
])
def test24_floor_lit_through_a_thin_slab_against_volpath(write_scene, albedo, low, high):
    """The floor in a 2-mfp slab's shadow (light 0.1 above it), seen beside the slab: lit through it by the
    shadow maps' translucent layer, against volpath; opaque shadow maps leave it black."""
    path = _slab(write_scene, half=0.05, scale=20.0, albedo=albedo, gap=0.1, res=32)
    scene = reference.load_scene(path)
    ref = render_reference(scene, "translucent", ReferenceSettings(spp=256, seed=1), progress=False)
    out = ApproxRenderer(scene).render("translucent")
    opaque = ApproxRenderer(scene, translucent=TranslucentSettings(light_transmittance=False)).render("translucent")
    floor = (out.channels["translucent_mask"] == 0) & (ref.image.mean(axis=2) > 0)
    ratio = out.image[floor].mean() / ref.image[floor].mean()
    ratio_opaque = opaque.image[floor].mean() / ref.image[floor].mean()
    print("albedo", albedo, "floor beside the slab: mean / volpath", ratio, "opaque shadows", ratio_opaque)
    assert floor.sum() > 100 and np.isfinite(out.image).all()
    assert low < ratio < high
    assert ratio_opaque < 0.05          # measured 0.0


@pytest.mark.slow
def test25_thin_creature_at_2_mfp_against_volpath():
    """The thickness sweep's 2-mfp point (scripts/bench_translucent.py): translucent.xml with sigma_t scaled
    so that the creature is 2 mean free paths high, PRC ``full`` at 64x64 (1,500 caches) against volpath
    (256 spp): the thin-part terms bring the object's relMSE under the issue's 0.1."""
    text = (SCENES / "translucent.xml").read_text()
    text = text.replace('value="meshes/blob.ply"', f'value="{(SCENES / "meshes" / "blob.ply").as_posix()}"')
    text = re.sub(r'(<float name="scale" value=")[^"]*(")', r'\g<1>4.6512\g<2>', text)
    with tempfile.TemporaryDirectory() as folder:
        path = f"{folder}/thin2.xml"
        open(path, "w").write(text)
        scene = reference.load_scene(path, res=(64, 64))
        ref = render_reference(scene, "translucent", ReferenceSettings(spp=256, seed=0), progress=False)
        settings = PRCSettings(caches=1500, lumitexel_size=16, bounce_size=16)
        errs = {}
        for thin in (True, False):
            r = PRCRenderer(scene, prc=settings, translucent=TranslucentSettings(view_transmittance=thin,
                                                                                  light_transmittance=thin))
            out = r.render("full")
            mask = out.channels["translucent_mask"] > 0.999
            errs[thin] = relmse(out.image, ref.image, mask=mask)
            assert np.isfinite(out.image).all()
    print("2 mfp object relMSE with / without the thin-part terms", errs)
    assert errs[True] < 0.1             # measured 0.042 in the sweep of record (burley, incidence weights)
    # without the terms: measured 0.141 (0.221 with the classical dipole before the incidence weights)
    assert errs[False] > 2 * errs[True]
