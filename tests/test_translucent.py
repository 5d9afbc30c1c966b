"""Tests of the translucent stage: irradiance samples, hierarchical splatting, lookups, bad input."""
from __future__ import annotations

import math

import drjit as dr
import numpy as np
import pytest
from scipy.spatial import cKDTree

from matedit.errors import UserError

from .conftest import scene_xml


def _medium_sphere(*, radius=0.4, sigma_t=50.0, albedo="0.95", center=(0.0, 0.0, 0.5), ident="blob"):
    x, y, z = center
    return (f'<shape type="sphere" id="{ident}"><point name="center" x="{x}" y="{y}" z="{z}"/>'
            f'<float name="radius" value="{radius}"/><bsdf type="null"/>'
            f'<medium type="homogeneous" name="interior"><rgb name="albedo" value="{albedo}"/>'
            f'<rgb name="sigma_t" value="1"/><float name="scale" value="{sigma_t}"/>'
            f'<phase type="isotropic"/></medium></shape>')


def _setup(write_scene, shapes, *, res=48, emitters=None, **settings):
    import reference
    from approx.gbuffer import render_gbuffer
    from approx.scene_data import SceneData
    from approx.translucent import TranslucentRenderer, TranslucentSettings
    path = write_scene(scene_xml(shapes, width=res, height=res, emitters=emitters))
    sd = SceneData.from_scene(reference.load_scene(path))
    gb = render_gbuffer(sd)
    tr = TranslucentRenderer(sd, TranslucentSettings(**settings))
    return sd, gb, tr


def test01_poisson_disk_spacing_area_determinism(write_scene):
    import reference
    from approx.irradiance_samples import poisson_disk_samples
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
    import mitsuba as mi
    sd, gb, tr = _setup(write_scene, _medium_sphere(), res=40)
    u, v, z = tr.camera.project(gb.points.p)
    lane = np.arange(gb.size)
    pix = lane // gb.spp
    valid = np.array(gb.points.valid)
    ux, vy = np.floor(np.array(u)).astype(int), np.floor(np.array(v)).astype(int)
    assert np.mean((ux == pix % gb.width)[valid] & (vy == pix // gb.width)[valid]) > 0.999


def _brute_force(tr, gb, mine):
    """Exact sum over all samples at the pixels' receivers (NumPy), Jensen profile."""
    from approx import dipole
    obj = tr.objects[0]
    E = np.array(tr.sample_irradiance()).T * np.array(tr.samples.area)[:, None]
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
            _, Et = dipole.profile_terms(d, obj.medium.sigma_t[c], obj.medium.albedo[c], "jensen",
                                         footprint=np.sqrt(area / np.pi)[None, :])
            out[chunk, c] = (Et * E[None, :, c]).sum(axis=1) / np.pi
    return rec, out


def test03_hierarchy_matches_brute_force(write_scene):
    """Clustered multiresolution splats against the exact sum over every sample at the same receivers.

    Measured (48x48, sphere r = 0.4, 50 / unit, spacing 0.75 mfp): near_spacings = 4: mean -0.1 %, per-pixel
    relMSE 7e-4; near_spacings = 2 (the default, twice as fast): mean -1.3 %, relMSE 0.013 (errors on
    the unlit side, where only coarse levels contribute); 8: relMSE 7e-6.
    """
    from matedit.metrics import relmse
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


def test04_uniform_light_on_a_large_sphere_gives_rd_over_pi(write_scene):
    """Uniform irradiance E on a sphere much larger than the profile: Lo = E Rd / pi (Jensen's Rd)."""
    import mitsuba as mi
    from approx import dipole
    sd, gb, tr = _setup(write_scene, _medium_sphere(radius=0.9, sigma_t=100.0, center=(0, 0, 0)),
                        indirect="external", res=32)
    tr.visibility = lambda index, p, ng, active=True: dr.zeros(mi.Float, dr.width(p))  # no direct light
    tr.set_indirect(dr.full(mi.Color3f, 1.0, tr.samples.count))
    result = tr.render(gb)
    rd = dipole.jensen_total_reflectance(0.95)
    L = np.array(result.radiance).T[np.array(result.mask)]
    # Curvature (radius 90 mfp) and the reach cut (1e-3) leave under 2 %.
    assert np.median(L[:, 0]) == pytest.approx(rd / math.pi, rel=0.02)


def test05_finite_and_plausible_for_thin_low_albedo_and_shadowed(write_scene):
    import mitsuba as mi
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
        L = np.array(tr.render(gb).radiance)
        assert np.all(np.isfinite(L))
        if a == "0":
            assert L.max() == 0.0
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
    ('<rgb name="albedo" value="0.9"/><rgb name="sigma_t" value="0"/>', "sigma_t"),
])
def test08_bad_media_are_refused(write_scene, medium, match):
    import reference
    shape = ('<shape type="sphere" id="blob"><float name="radius" value="0.3"/><bsdf type="null"/>'
             f'<medium type="homogeneous" name="interior">{medium}<phase type="isotropic"/></medium></shape>')
    with pytest.raises(UserError, match=match):
        reference.load_scene(write_scene(scene_xml(shape)))


def test09_open_mesh_is_refused(write_scene):
    import reference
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
    import reference
    from approx.pipeline import ApproxRenderer
    from matedit.metrics import relmse
    from reference.render import ReferenceSettings, render_reference

    from .conftest import SCENES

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
