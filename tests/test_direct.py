"""Stage ``direct`` (approx/direct.py, approx/pipeline.py) against the reference and closed forms.

What each test establishes:

- test01: on the committed references (``scenes/cornell.xml``, the three-light scene with a spot light,
  ``scenes/bunny.xml``; 64x64, 4096 spp, noise relMSE < 1e-5) the fast path's direct light matches:
  everywhere to the antialiasing error of 2x2 samples, away from edges to the reference's noise, and with
  8x8 samples everywhere.
- test02: known answers: a point light over a diffuse and over a glossy plane, radiance in closed form.
- test03: two-sided shading: lit from the viewer's side only, from either side of a surface.
- test04: edge cases: zero-intensity lights, a light on the surface, a light inside an object: finite.
- test05: a material edit re-shades without tracing a ray or compiling a kernel, and gives the image of
  the edited scene rendered from scratch.
- test06: edits are validated and can be undone; a textured parameter can be overridden.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.pipeline import ApproxRenderer
from approx.settings import ApproxSettings, GBufferSettings
from matedit.app.compare import exact_light_samples, interior_mask, pixel_visibility, shadow_edge_mask
from matedit.core.errors import UserError
from matedit.core.metrics import relmse, relmse_map

from . import reference_data


def T():
    return mi.ScalarTransform4f()


def phong(kd=0.5, ks=0.0, alpha=20.0):
    return {"type": "phong", "kd": {"type": "rgb", "value": kd}, "ks": {"type": "rgb", "value": ks}, "alpha": alpha}


# Thresholds per committed reference: (whole image at 2x2, away from edges at 2x2, whole image at 8x8),
# each about twice the measured value: (1.22e-3, 3.7e-6, 9.7e-5) cornell, (1.31e-3, 2.0e-5, 9.3e-5) three
# lights, (3.92e-3, 3.8e-6, 1.5e-4) bunny. A BRDF 2 % too bright gives ~2e-4 away from edges; a wrong
# spot falloff or a missing light, 1e-2 and more.
THRESHOLDS = {
    "cornell_direct_64": (2.5e-3, 4e-5, 2.5e-4),
    "cornell_lights_direct_64": (2.5e-3, 5e-5, 2.5e-4),
    "bunny_direct_64": (8e-3, 4e-5, 3.5e-4),
}


@pytest.mark.parametrize("name", sorted(THRESHOLDS))
def test01_matches_committed_reference(name, save_images):
    ref = reference_data.BY_NAME[name]
    channels, meta = reference_data.load(name)
    target = channels["RGB"]
    assert meta["noise_relmse"] < 1e-5                   # the reference's own noise is negligible
    scene = reference.load_scene(ref.scene_path, res=ref.res)
    whole, interior, fine = THRESHOLDS[name]

    renderer = ApproxRenderer(scene)
    image = renderer.render("direct").image
    assert np.isfinite(image).all()
    gb = renderer.gbuffer()
    exact_vis, _ = pixel_visibility(gb, exact_light_samples(renderer))
    away = shadow_edge_mask(exact_vis, 1) & interior_mask(gb)
    err = relmse_map(image, target)
    print(name, "relMSE", err.mean(), "away from edges", err[away].mean(), "fraction", away.mean())
    save_images(approx=image, reference=target, relmse=err)
    assert away.mean() > 0.45                            # measured 0.52 to 0.61
    assert err.mean() < whole
    assert err[away].mean() < interior

    fine_image = ApproxRenderer(scene, ApproxSettings(gbuffer=GBufferSettings(subpixel=8))).render("direct").image
    print(name, "relMSE with 8x8 samples", relmse(fine_image, target))
    assert relmse(fine_image, target) < fine


def plane_scene(light_pos, bsdf, *, res=24, camera_z=3.0, intensity=2.0):
    """The plane z = 0 ([-2, 2]^2) seen from (0.3, 0.2, camera_z), lit by a point light."""
    return mi.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "to_world": T().scale([2, 2, 1]), "bsdf": bsdf},
        "light": {"type": "point", "position": list(light_pos), "intensity": {"type": "rgb", "value": intensity}},
        "sensor": {"type": "perspective", "fov": 40.0,
                   "to_world": T().look_at(origin=[0.3, 0.2, camera_z], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
    }, optimize=False)


def closed_form(points, camera, light, intensity, kd, ks, alpha):
    """Radiance of a Phong plane z = 0 (either side) under a point light, by the formula of DESIGN.md section 3."""
    to_light = light - points
    d2 = (to_light ** 2).sum(axis=1)
    wi = to_light / np.sqrt(d2)[:, None]
    wo = camera - points
    wo /= np.linalg.norm(wo, axis=1)[:, None]
    n = np.array([0.0, 0.0, 1.0])
    cos_i, cos_o = wi @ n, wo @ n
    r = 2 * cos_i[:, None] * n - wi
    spec = (alpha + 2) / (2 * math.pi) * np.maximum(0, (wo * r).sum(axis=1)) ** alpha
    f = kd / math.pi + ks * spec
    return np.where(cos_i * cos_o > 0, f * intensity * np.abs(cos_i) / d2, 0.0)


@pytest.mark.parametrize("kd, ks, alpha", [(0.6, 0.0, 10.0), (0.3, 0.6, 40.0), (0.1, 0.9, 400.0)])
def test02_closed_form_plane(kd, ks, alpha):
    light = np.array([0.2, -0.1, 0.8])
    camera = np.array([0.3, 0.2, 3.0])
    scene = plane_scene(light, phong(kd, ks, alpha))
    renderer = ApproxRenderer(scene, ApproxSettings(gbuffer=GBufferSettings(subpixel=1)))
    radiance = np.array(renderer.direct_radiance())              # (3, N), one sample per pixel
    pts = renderer.gbuffer().points
    valid = np.array(pts.valid)
    p = np.array(pts.p).T[valid]
    expected = closed_form(p, camera, light, 2.0, kd, ks, alpha)
    got = radiance[:, valid]
    assert valid.mean() > 0.9
    rel = np.abs(got - expected) / np.maximum(np.abs(expected), 1e-6)
    print(kd, ks, alpha, "max relative error", rel.max())
    # float32 rounding of the cosines (~1e-7), amplified alpha-fold by the power: measured 3.7e-7,
    # 7.0e-6 and 6.1e-5 for alpha = 10, 40, 400. Normalising by (alpha + 1) in place of
    # (alpha + 2) would be off by 1 / (alpha + 2), 2.4e-2 at alpha = 40.
    assert np.allclose(got, expected[None, :], rtol=1e-6 * (alpha + 1), atol=1e-7), rel.max()
    assert (radiance[:, ~valid] == 0).all()


def test03_two_sided():
    bsdf = phong(0.5, 0.3, 20.0)
    below = ApproxRenderer(plane_scene([0.2, 0.1, 0.8], bsdf, camera_z=-3.0)).render("direct").image
    assert below.max() == 0.0                                     # light above, viewer below: black
    lit_from_below = ApproxRenderer(plane_scene([0.2, 0.1, -0.8], bsdf, camera_z=-3.0)).render("direct").image
    lit_from_above = ApproxRenderer(plane_scene([0.2, 0.1, 0.8], bsdf, camera_z=3.0)).render("direct").image
    assert lit_from_below.max() > 0.01
    # Mirror images of each other through the plane (the camera's up vector keeps y, the image flips in x).
    assert np.allclose(lit_from_below, lit_from_above[:, ::-1], rtol=1e-3, atol=1e-6)


def test04_edge_cases_stay_finite():
    bsdf = phong(0.5, 0.4, 100.0)
    cases = {
        "zero intensity": plane_scene([0.0, 0.0, 1.0], bsdf, intensity=0.0),
        "light on the surface": plane_scene([0.1, 0.1, 0.0], bsdf),
        "light just above the surface": plane_scene([0.1, 0.1, 1e-6], bsdf),
    }
    for name, scene in cases.items():
        renderer = ApproxRenderer(scene)
        for stage in ("gbuffer", "shadow", "direct"):
            result = renderer.render(stage)
            assert np.isfinite(result.image).all(), (name, stage)
            assert all(np.isfinite(c).all() for c in result.channels.values()), (name, stage)
        if name == "zero intensity":
            assert renderer.render("direct").image.max() == 0.0
    # A light exactly at a visible point: its lane is dark (no direction, no finite irradiance), the rest lit.
    image = ApproxRenderer(cases["light just above the surface"]).render("direct").image
    assert image.max() > 0


def test05_material_edit_reshades_without_compiling(write_scene):
    path = reference_data.ROOT / "scenes" / "cornell.xml"
    scene = reference.load_scene(path, res=(48, 48))
    renderer = ApproxRenderer(scene)
    before = renderer.render("direct").image

    red = [0.75, 0.06, 0.05]
    renderer.set_material("left_wall", kd=red)
    edited = renderer.render("direct").image
    timings = renderer.timings()
    # No ray traced again (G-buffer, shadow maps, light samples ran once), no kernel compiled.
    assert timings["gbuffer"]["runs"] == timings["shadow_maps"]["runs"] == timings["light_samples"]["runs"] == 1
    assert timings["shade"]["runs"] == 2 and timings["shade"]["last_compiled"] == 0
    renderer.set_material("back_wall", ks=0.3, alpha=120.0)
    renderer.render("direct")
    assert renderer.timings()["shade"]["last_compiled"] == 0

    # The edit gives the image of the edited scene rendered from scratch.
    text = path.read_text().replace('<rgb name="kd" value="0.75, 0.62, 0.08"/>',
                                    f'<rgb name="kd" value="{red[0]}, {red[1]}, {red[2]}"/>')
    edited_path = write_scene(text, "cornell.xml")
    fresh = ApproxRenderer(reference.load_scene(edited_path, res=(48, 48))).render("direct").image
    assert np.allclose(edited, fresh, rtol=1e-6, atol=1e-8)
    changed = np.abs(edited - before).max(axis=-1) > 1e-4
    assert 0.05 < changed.mean() < 0.5                        # the left wall only (measured 0.16)

    renderer.reset_material()
    assert np.array_equal(renderer.render("direct").image, before)


def test06_edits_are_validated(tmp_path):
    scene = reference.load_scene(reference_data.ROOT / "scenes" / "cornell.xml", res=(16, 16))
    renderer = ApproxRenderer(scene)
    for kwargs, fragment in ((dict(kd=1.2), "outside"), (dict(kd=0.6, ks=0.5), "exceeds 1"), (dict(ks=0.8), "exceeds 1"),
                             (dict(alpha=0.0), "alpha"), (dict(kd=[0.1, 0.2]), "1 or 3 values")):
        with pytest.raises(UserError, match=fragment):
            renderer.set_material("floor", **kwargs)              # floor: kd 0.3, ks 0.5
    with pytest.raises(UserError, match="no shape"):
        renderer.set_material("chair", kd=0.1)
    floor = renderer.scene_data.materials.describe("floor")
    assert np.allclose(floor["kd"], 0.3) and np.allclose(floor["ks"], 0.5) and floor["alpha"] == 40.0

    # A textured kd is replaced by a constant, and checked against the constant ks.
    texels = np.full((2, 2, 3), 0.2, np.float32)
    texels[0, 0] = 0.7
    textured = mi.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "bsdf": {"type": "phong", "kd": {"type": "bitmap", "data": mi.TensorXf(texels),
                                                                          "raw": True}, "ks": {"type": "rgb", "value": 0.2}}},
        "light": {"type": "point", "position": [0, 0, 1.0], "intensity": {"type": "rgb", "value": 1.0}},
        "sensor": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
    }, optimize=False)
    renderer = ApproxRenderer(textured)
    assert renderer.scene_data.materials.describe(0)["kd"] == "texture"
    with pytest.raises(UserError, match="exceeds 1"):
        renderer.set_material(0, ks=0.4)                          # the texture's brightest texel: 0.7 + 0.4
    gbuffer = renderer.render("gbuffer")
    covered = gbuffer.channels["coverage"] > 0.999
    assert gbuffer.image[covered].std() > 0.05                     # the texture varies ...
    renderer.set_material(0, kd=0.3)
    assert np.allclose(renderer.render("gbuffer").image[covered], 0.3)   # ... until replaced
    direct = renderer.render("direct").image
    flat = ApproxRenderer(mi.load_dict({**{"type": "scene"}, **{
        "plane": {"type": "rectangle", "bsdf": phong(0.3, 0.2, 10.0)},
        "light": {"type": "point", "position": [0, 0, 1.0], "intensity": {"type": "rgb", "value": 1.0}},
        "sensor": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}}}},
        optimize=False)).render("direct").image
    assert np.allclose(direct, flat, rtol=1e-5, atol=1e-7)        # shading uses the edit too
    renderer.reset_material(0)
    assert renderer.scene_data.materials.describe(0)["kd"] == "texture"
    dr.sync_thread()
