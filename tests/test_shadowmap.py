"""Stage ``shadow`` (approx/shadowmap.py) against exact shadow rays (reference/visibility.py).

What each test establishes:

- test01: cube faces tile the sphere of directions: every direction lands inside exactly the face the
  lookup picks, away from the guard band.
- test02: a texel stores the distance to the first surface along its ray (a plane at a known distance).
- test03: on ``scenes/cornell.xml`` and on the committed three-light scene (point and spot lights), the
  shadow-map visibility of the G-buffer samples agrees with exact shadow rays.
- test04: no acne: a light 0.05 (and 0.01) from a wall, and grazing light (85 and 89 degrees), on a plane
  that nothing occludes: visibility exactly 1 everywhere below the slope clamp (89.7 degrees).
- test05: no peter-panning: beside the contact of a box, and of a thin card, standing on a floor, points
  inside the exact shadow are in the shadow map's shadow.
- test06: spot lights: one face for a narrow cone, a cube map for a wide one; both agree with exact rays.
- test07: edge cases: a light inside a closed shape, a light behind the camera, a scene without lights.
- test08: settings are validated.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.pipeline import ApproxRenderer
from approx.scene_data import SceneData
from approx.settings import ApproxSettings, ShadowSettings
from approx.shadowmap import FAR, build_shadow_maps
from matedit.app.compare import exact_light_samples, pixel_visibility, shadow_disagreement
from matedit.core.errors import UserError
from reference.visibility import exact_visibility

from . import reference_data


def T():
    return mi.ScalarTransform4f()


def phong():
    return {"type": "phong", "kd": {"type": "rgb", "value": 0.5}, "ks": {"type": "rgb", "value": 0.2}, "alpha": 20.0}


def camera(res=8):
    return {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def plane_scene(light, **shapes):
    """The plane z = 0, [-2, 2]^2 (normal +z), lit by ``light`` (a dict), with extra shapes."""
    return mi.load_dict({"type": "scene", "plane": {"type": "rectangle", "to_world": T().scale([2, 2, 1]),
                                                    "bsdf": phong()},
                         "light": light, "sensor": camera(), **shapes}, optimize=False)


def point_light(position, intensity=1.0):
    return {"type": "point", "position": list(position), "intensity": {"type": "rgb", "value": intensity}}


def plane_points(n=300, half=1.998):
    g = np.linspace(-half, half, n)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    p = mi.Point3f(x.astype(np.float32), y.astype(np.float32), np.zeros(x.size, np.float32))
    return p, mi.Vector3f(0.0, 0.0, 1.0), x, y


def test01_cube_faces_tile_the_sphere():
    scene = plane_scene(point_light([0.1, 0.2, 0.5]))
    atlas = build_shadow_maps(SceneData.from_scene(scene), ShadowSettings(resolution=64))
    assert atlas.face_count == 6 and atlas.maps[0].cube
    rng = np.random.default_rng(3)
    d = rng.normal(size=(20000, 3)).astype(np.float32)
    dirs = mi.Vector3f(d.T)
    face = np.array(atlas.maps[0].face_of(dirs))
    fz, fx, fy = (np.array(getattr(atlas, k)).T for k in ("forward", "right", "up"))
    # Frames are orthonormal and right-handed.
    assert np.allclose(np.cross(fx, fy), fz, atol=1e-6)
    lz = np.einsum("ij,ij->i", d, fz[face])
    u = np.einsum("ij,ij->i", d, fx[face]) / lz
    v = np.einsum("ij,ij->i", d, fy[face]) / lz
    assert (lz > 0).all() and np.abs(u).max() <= 1 + 1e-6 and np.abs(v).max() <= 1 + 1e-6
    assert np.bincount(face, minlength=6).min() > 2500        # every face used (uniform: 3333 each)


def test02_depth_is_distance_along_the_texel_ray():
    # Light 0.5 above the plane: the -z face sees the plane at distance 0.5 / cos.
    scene = plane_scene(point_light([0.0, 0.0, 0.5]))
    atlas = build_shadow_maps(SceneData.from_scene(scene), ShadowSettings(resolution=32))
    faces = atlas.face_images()                                # (6, 32, 32)
    down = faces[5]                                            # face 2 * 2 + 1: looking along -z
    R, g = 32, atlas.settings.guard_texels
    s = 2.0 / (R - 2 * g)
    t = -(1 + g * s) + (np.arange(R) + 0.5) * s
    u, v = np.meshgrid(t, t[::-1])
    assert np.allclose(down, 0.5 * np.sqrt(1 + u ** 2 + v ** 2), rtol=1e-5)
    assert (faces[4] == FAR).all()                             # +z: nothing above the light


@pytest.mark.parametrize("name", ["cornell_direct_64", "cornell_lights_direct_64", "bunny_direct_64"])
def test03_visibility_agrees_with_exact_rays(name):
    ref = reference_data.BY_NAME[name]
    scene = reference.load_scene(ref.scene_path, res=(96, 96))
    renderer = ApproxRenderer(scene)
    gb = renderer.gbuffer()
    approx_vis, _ = pixel_visibility(gb, renderer.light_samples())
    exact_vis, _ = pixel_visibility(gb, exact_light_samples(renderer))
    dis = shadow_disagreement(approx_vis, exact_vis)
    print(name, {k: v for k, v in dis.items() if k != "map"})
    # Measured fractions of lit pixels that disagree by more than 0.5: cornell 0, three lights 0,
    # bunny 0.20 % (its fine self-shadowing is below the resolution of the map). Without any bias: 45 %.
    assert dis["fraction"] < {"bunny_direct_64": 0.006}.get(name, 0.002)
    # Mean |shadow map - exact| over lit pixels (PCF softens edges by ~2 texels): measured 0.0031 (cornell),
    # 0.0040 (three lights), 0.0075 (bunny). Without the slope term (slope_bias 0) cornell has 0.19, without
    # any bias 0.48.
    assert dis["mean_abs"] < 0.015


@pytest.mark.parametrize("light", [[0.0, 0.0, 0.05], [0.3, 0.2, 0.01],
                                   [math.sin(math.radians(85)), 0.0, math.cos(math.radians(85))],
                                   [0.5 * math.sin(math.radians(89)), 0.0, 0.5 * math.cos(math.radians(89))]],
                         ids=["close-0.05", "close-0.01", "grazing-85", "grazing-89"])
def test04_no_acne_on_an_unoccluded_plane(light):
    scene = plane_scene(point_light(light))
    sd = SceneData.from_scene(scene)
    p, n, x, y = plane_points()
    d = np.stack([x - light[0], y - light[1], np.full_like(x, -light[2])], axis=1)
    theta = np.degrees(np.arccos(np.abs(d[:, 2]) / np.linalg.norm(d, axis=1)))
    assert (np.array(exact_visibility(scene, sd.lights[0], p, n)) == 1).all()
    for settings in (ShadowSettings(), ShadowSettings(resolution=512), ShadowSettings(pcf_radius=0)):
        v = np.array(build_shadow_maps(sd, settings).visibility(0, p, n))
        # Below the slope clamp (max_slope 200: 89.7 degrees) no texel may shadow the plane itself.
        below = theta <= math.degrees(math.atan(settings.max_slope)) - 0.2
        print(light, settings.resolution, settings.pcf_radius, "min V below the clamp", v[below].min(),
              "beyond", v[~below].min() if (~below).any() else None)
        assert below.mean() > 0.2                              # most of the plane (measured >= 0.27)
        assert v[below].min() == 1.0                           # measured 1 (slope_bias 0: 0.35)


def _contact_points(delta):
    """Points on the floor just beside the shadowed side (x = -0.1) of an occluder standing at x in [-0.1, ...]."""
    ys = np.linspace(-0.08, 0.08, 33).astype(np.float32)
    return mi.Point3f(np.full_like(ys, -0.1 - delta), ys, np.zeros_like(ys)), mi.Vector3f(0.0, 0.0, 1.0)


@pytest.mark.parametrize("occluder", ["box", "card"])
@pytest.mark.parametrize("elevation", [30, 45, 60])
def test05_no_peter_panning(occluder, elevation):
    # A 0.2 x 0.2 x 0.2 box, or a 0.2 x 0.2 card of zero thickness (the hardest case: the occluder's depth
    # at its foot equals the floor's), standing on the floor; the light on the +x side at ``elevation``.
    shapes = {"box": {"type": "cube", "to_world": T().translate([0, 0, 0.1]).scale(0.1), "bsdf": phong()},
              "card": {"type": "rectangle", "to_world": T().translate([-0.1, 0, 0.1]).rotate([0, 1, 0], 90)
                       .scale([0.1, 0.1, 1]), "bsdf": phong()}}
    D = 1.5
    light = [D * math.cos(math.radians(elevation)), 0.0, D * math.sin(math.radians(elevation))]
    scene = plane_scene(point_light(light), occluder=shapes[occluder])
    sd = SceneData.from_scene(scene)
    settings = ShadowSettings()
    atlas = build_shadow_maps(sd, settings)
    w = D * 2.0 / (settings.resolution - 2 * settings.guard_texels)   # texel footprint at the contact (~D)
    for k, v_max in ((1.0, 0.5), (3.0, 0.15), (5.0, 0.02)):
        p, n = _contact_points(k * w)
        assert (np.array(exact_visibility(scene, sd.lights[0], p, n)) == 0).all()
        v = np.array(atlas.visibility(0, p, n))
        print(occluder, elevation, f"{k} texels from the contact: V max {v.max():.3f}")
        # The shadow touches the contact: within one texel PCF softens it (an edge is 0.5 by construction),
        # from 3 texels on it is dark. Measured (card, 30 degrees, the worst): 0.31, 0.0, 0.0; the box: 0.
        # The slope-scaled bias alone (without the receiver plane) gives 1.0 and 0.78 there.
        assert v.max() <= v_max


def _spot(cutoff, origin, target):
    return {"type": "spot", "cutoff_angle": cutoff, "intensity": {"type": "rgb", "value": 2.0},
            "to_world": T().look_at(origin=origin, target=target, up=[0, 1, 0])}


@pytest.mark.parametrize("cutoff, faces", [(30.0, 1), (80.0, 6)])
def test06_spot_lights(cutoff, faces):
    scene = mi.load_dict({
        "type": "scene",
        "floor": {"type": "rectangle", "to_world": T().scale([2, 2, 1]), "bsdf": phong()},
        "ball": {"type": "sphere", "center": [0.1, 0.0, 0.3], "radius": 0.25, "bsdf": phong()},
        "spot": _spot(cutoff, [0.6, 0.3, 1.6], [0.0, 0.0, 0.0]),
        "sensor": dict(camera(64), fov=60.0),
    }, optimize=False)
    renderer = ApproxRenderer(scene)
    atlas = renderer.shadow_maps()
    assert atlas.face_count == faces and atlas.maps[0].cube == (faces == 6)
    gb = renderer.gbuffer()
    approx_vis, lit = pixel_visibility(gb, renderer.light_samples())
    exact_vis, _ = pixel_visibility(gb, exact_light_samples(renderer))
    dis = shadow_disagreement(approx_vis, exact_vis)
    print(cutoff, {k: v for k, v in dis.items() if k != "map"})
    assert lit.max() > 0 and np.nanmin(exact_vis) == 0          # lit pixels and a shadow in view
    assert dis["fraction"] < 0.005                               # measured 0 (30 deg) and 0 (80 deg)
    assert dis["mean_abs"] < 0.01                                # measured 0.0019 and 0.0006


def test07_light_inside_geometry_behind_camera_and_none():
    # A light inside a closed sphere: everything outside it is in shadow, as exact rays say.
    inside = mi.load_dict({
        "type": "scene", "floor": {"type": "rectangle", "to_world": T().scale([2, 2, 1]), "bsdf": phong()},
        "shell": {"type": "sphere", "center": [0.0, 0.0, 0.6], "radius": 0.3, "bsdf": phong()},
        "light": point_light([0.0, 0.0, 0.6], 5.0), "sensor": camera(32)}, optimize=False)
    renderer = ApproxRenderer(inside)
    gb = renderer.gbuffer()
    v = renderer.light_samples().visibility[0]
    e = exact_light_samples(renderer).visibility[0]
    floor = np.array(gb.points.valid & (gb.points.object_id == 0))
    assert (np.array(e)[floor] == 0).all() and (np.array(v)[floor] == 0).all()
    image = renderer.render("direct").image
    assert np.isfinite(image).all() and image.max() == 0.0       # the shell's outside faces away from the light

    # A light behind the camera (and a second one with zero intensity): finite, and as exact rays.
    behind = mi.load_dict({
        "type": "scene", "floor": {"type": "rectangle", "to_world": T().scale([2, 2, 1]), "bsdf": phong()},
        "ball": {"type": "sphere", "center": [0.0, 0.0, 0.4], "radius": 0.3, "bsdf": phong()},
        "light": point_light([0.3, 0.5, 6.0], 20.0), "dark": point_light([0.0, 0.0, 1.0], 0.0),
        "sensor": camera(32)}, optimize=False)
    renderer = ApproxRenderer(behind)
    approx_vis, _ = pixel_visibility(renderer.gbuffer(), renderer.light_samples())
    exact_vis, _ = pixel_visibility(renderer.gbuffer(), exact_light_samples(renderer))
    dis = shadow_disagreement(approx_vis, exact_vis)
    assert dis["fraction"] < 0.01 and np.isnan(exact_vis[1]).all()   # the dark light reaches nothing
    for stage in ("shadow", "direct"):
        assert np.isfinite(renderer.render(stage).image).all()

    # No light at all: an empty atlas, black images.
    dark = mi.load_dict({"type": "scene", "floor": {"type": "rectangle", "bsdf": phong()}, "sensor": camera(16)},
                        optimize=False)
    renderer = ApproxRenderer(dark)
    assert renderer.shadow_maps().face_count == 0
    for stage in ("shadow", "direct"):
        image = renderer.render(stage).image
        assert np.isfinite(image).all() and image.max() == 0.0
    dr.sync_thread()


def test08_settings_are_validated():
    for bad in (dict(resolution=8), dict(resolution=100000), dict(pcf_radius=-1), dict(pcf_radius=1.5),
                dict(constant_bias=-1.0), dict(slope_bias=float("nan")), dict(max_slope=0.0),
                dict(spot_face_max_deg=95.0)):
        with pytest.raises(UserError):
            ApproxSettings(shadow=ShadowSettings(**bad)).validate()
    assert ApproxSettings().asdict()["shadow"]["resolution"] == ShadowSettings().resolution
