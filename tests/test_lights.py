"""The shared light model (reference/lights.py) against Mitsuba 3's own point and spot emitters.

Known values come from Mitsuba itself (``Emitter.sample_direction`` returns ``I(-wi) / d^2`` for a delta
light, src/emitters/point.cpp and spot.cpp) and from numerical integration.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from reference import lights
from reference.lights import (PointLight, SpotLight, incident_light, point_irradiance, scene_lights,
                              spot_falloff, spot_intensity, spot_power)

# Spot angle pairs (cutoff, beam width) in degrees; None = Mitsuba's default (cutoff * 3/4).
SPOT_ANGLES = [(20.0, None), (30.0, 10.0), (45.0, 44.0), (60.0, 0.0), (35.0, 35.0)]


def _spot_dict(cutoff, beam, to_world=None, intensity=(1.0, 2.0, 3.0)):
    d = {"type": "spot", "cutoff_angle": cutoff, "intensity": {"type": "rgb", "value": list(intensity)}}
    if beam is not None:
        d["beam_width"] = beam
    if to_world is not None:
        d["to_world"] = to_world
    return d


def _mitsuba_sample(emitter, points: np.ndarray) -> np.ndarray:
    """``sample_direction`` weights (RGB, Nx3) of an emitter towards reference points (Nx3)."""
    it = dr.zeros(mi.Interaction3f, len(points))
    it.p = mi.Point3f(*[mi.Float(points[:, i].astype(np.float32)) for i in range(3)])
    ds, weight = emitter.sample_direction(it, mi.Point2f(0.5), True)
    return _rgb(weight)


def _rgb(c) -> np.ndarray:
    """A Dr.Jit Color3f of width N as an Nx3 float64 array."""
    return np.stack([np.array(c[i], dtype=np.float64) for i in range(3)], axis=1)


def _points_at_angles(theta: np.ndarray, dist: np.ndarray, rng) -> np.ndarray:
    """Points at angle theta from +z and distance dist, random azimuth."""
    phi = rng.uniform(0, 2 * np.pi, theta.shape)
    return np.stack([dist * np.sin(theta) * np.cos(phi), dist * np.sin(theta) * np.sin(phi),
                     dist * np.cos(theta)], axis=1)


@pytest.mark.parametrize("cutoff,beam", SPOT_ANGLES)
def test01_spot_falloff_matches_mitsuba(cutoff, beam):
    """I * falloff / d^2 from 4000 reference points at angles 0..1.3 cutoff equals Mitsuba's spot."""
    rng = np.random.default_rng(1)
    emitter = mi.load_dict(_spot_dict(cutoff, beam))
    theta = np.linspace(0.0, math.radians(min(1.3 * cutoff, 89.0)), 4000)
    dist = rng.uniform(0.5, 3.0, theta.shape)
    p = _points_at_angles(theta, dist, rng)
    got = _mitsuba_sample(emitter, p)
    cos_theta = p[:, 2] / np.linalg.norm(p, axis=1)
    expect = spot_intensity(np.array([1.0, 2.0, 3.0]), cos_theta, cutoff, beam) / (dist ** 2)[:, None]
    # float32 acos in Mitsuba: the ramp is continuous, so differences are rounding only.
    np.testing.assert_allclose(got, expect, rtol=2e-4, atol=2e-4)
    # The curve really has its three parts.
    f = spot_falloff(cos_theta, cutoff, beam)
    assert f.max() == 1.0 and f.min() == 0.0


def test02_spot_falloff_defaults_and_kinds():
    """Defaults are Mitsuba's (20 deg, beam 15 deg); Python floats, NumPy and Dr.Jit agree."""
    assert lights.DEFAULT_CUTOFF_DEG == 20.0 and lights.default_beam_width() == 15.0
    c = np.cos(np.radians([0.0, 10.0, 15.0, 17.5, 19.9, 20.0, 30.0]))
    f_np = spot_falloff(c)
    np.testing.assert_allclose(f_np, [1, 1, 1, 0.5, 0.02, 0, 0], atol=1e-9)
    f_dr = spot_falloff(mi.Float(c.astype(np.float32)))
    np.testing.assert_allclose(np.array(f_dr), f_np, atol=2e-4)
    assert spot_falloff(1.0) == 1.0 and isinstance(spot_falloff(0.5), float)
    with pytest.raises(ValueError, match="beam_width"):
        spot_falloff(1.0, 20.0, 25.0)


@pytest.mark.parametrize("cutoff,beam", SPOT_ANGLES)
def test03_spot_power_closed_form(cutoff, beam):
    """2 pi I [1 - (sin c - sin a)/(c - a)] against quadrature, and against Monte Carlo over Mitsuba."""
    beam_ = lights.default_beam_width(cutoff) if beam is None else beam
    # 1. Quadrature of 2 pi int I f(t) sin t dt: midpoint rule on each smooth piece of f.
    quad = 0.0
    for lo, hi in ((0.0, beam_), (beam_, cutoff)):
        n, lo, hi = 100_000, math.radians(lo), math.radians(hi)
        t = lo + (np.arange(n) + 0.5) * ((hi - lo) / n)
        quad += 2 * math.pi * np.sum(spot_falloff(np.cos(t), cutoff, beam_) * np.sin(t)) * ((hi - lo) / n)
    assert spot_power(1.0, cutoff, beam) == pytest.approx(quad, rel=1e-6)
    # 2. Mitsuba's emitter: power = 4 pi E[I(w)] over uniform directions w (unit distance).
    rng = np.random.default_rng(2)
    m = 400_000
    w = rng.normal(size=(m, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    samples = 4 * math.pi * _mitsuba_sample(mi.load_dict(_spot_dict(cutoff, beam)), w)
    got, sigma = samples.mean(axis=0), samples.std(axis=0) / math.sqrt(m)
    expect = spot_power(np.array([1.0, 2.0, 3.0]), cutoff, beam)
    # Within 4 standard errors of the estimate (sigma/mean is 0.4% at 45 deg, 1.2% at 20 deg).
    assert np.all(np.abs(got - expect) < 4 * sigma), (got, expect, sigma)


def test04_spot_power_limits():
    """Beam -> cutoff tends to a cone of full intensity; point power is 4 pi I."""
    assert spot_power(2.0, 30.0, 30.0) == pytest.approx(2 * 2 * math.pi * (1 - math.cos(math.radians(30))))
    assert spot_power(2.0, 30.0, 30.0 - 1e-4) == pytest.approx(spot_power(2.0, 30.0, 30.0), rel=1e-5)
    assert lights.point_power(1.0) == pytest.approx(4 * math.pi)


def test05_point_intensity_matches_mitsuba():
    """A point light's sample_direction weight is I / d^2 (W/sr over squared metres)."""
    rng = np.random.default_rng(3)
    emitter = mi.load_dict({"type": "point", "position": [0.3, -0.2, 0.5],
                            "intensity": {"type": "rgb", "value": [1.0, 2.0, 3.0]}})
    p = rng.uniform(-3, 3, (2000, 3))
    d2 = np.sum((p - [0.3, -0.2, 0.5]) ** 2, axis=1)
    got = _mitsuba_sample(emitter, p)
    np.testing.assert_allclose(got, np.array([1.0, 2.0, 3.0]) / d2[:, None], rtol=1e-4)
    np.testing.assert_allclose(point_irradiance(2.0, 4.0, np.array([1.0, 0.5, -0.5])), [0.5, 0.25, 0.0])


def test06_scene_lights_and_incident_light():
    """scene_lights reads position/axis/angles; incident_light equals sample_direction (rotated spot)."""
    T = mi.ScalarTransform4f
    to_world = T().look_at(origin=[0.2, 1.5, 0.3], target=[0.5, 0.0, -0.4], up=[0, 0, 1])
    scene = mi.load_dict({
        "type": "scene",
        "spot": _spot_dict(35.0, 20.0, to_world=to_world),
        "point": {"type": "point", "position": [-0.5, 1.0, 0.0], "intensity": {"type": "rgb", "value": 4.0}},
        "floor": {"type": "rectangle"},
    })
    found = scene_lights(scene)
    spot = next(light for light in found if isinstance(light, SpotLight))
    point = next(light for light in found if isinstance(light, PointLight))
    assert spot.cutoff_angle_deg == pytest.approx(35.0) and spot.beam_width_deg == pytest.approx(20.0)
    np.testing.assert_allclose(spot.position, [0.2, 1.5, 0.3], atol=1e-6)
    axis = np.array([0.3, -1.5, -0.7]) / np.linalg.norm([0.3, -1.5, -0.7])
    np.testing.assert_allclose(spot.axis, axis, atol=1e-6)
    np.testing.assert_allclose(point.position, [-0.5, 1.0, 0.0]) and np.testing.assert_allclose(
        point.intensity, [4.0, 4.0, 4.0])

    rng = np.random.default_rng(4)
    p = np.array([0.5, 0.0, -0.4]) + rng.uniform(-1.2, 1.2, (3000, 3))
    pts = mi.Point3f(*[mi.Float(p[:, i].astype(np.float32)) for i in range(3)])
    emitters = {e.class_name(): e for e in scene.emitters()}
    for light, emitter in ((spot, emitters["SpotLight"]), (point, emitters["PointLight"])):
        wi, dist, e_perp = incident_light(light, pts)
        got = _rgb(e_perp)
        np.testing.assert_allclose(got, _mitsuba_sample(emitter, p), rtol=1e-3, atol=1e-5)
        np.testing.assert_allclose(np.array(dist), np.linalg.norm(light.position - p, axis=1), rtol=1e-5)


def test07_point_irradiance_in_a_render():
    """A diffuse Phong plane under a point light renders as (k/pi) I cos / d^2 (depthsplit direct stage).

    Plane z = 0 (parallel to the film), light at height h above the origin, camera above the light looking
    down (it is not an occluder). The box filter averages uniform positions over each pixel's footprint on
    the plane: the expectation is that average of k/pi I cos/d^2, taken here on 8x8 sub-pixel points.
    """
    from matedit.core.metrics import relmse
    from reference.render import ReferenceSettings, render_reference

    k, I, h, D, fov, res, sub = 0.5, 3.0, 1.0, 2.0, 30.0, 32, 8
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene",
        "plane": {"type": "rectangle", "to_world": T().scale(5.0),
                  "bsdf": {"type": "phong", "kd": {"type": "rgb", "value": k},
                           "ks": {"type": "rgb", "value": 0.0}, "alpha": 10.0}},
        "light": {"type": "point", "position": [0.0, 0.0, h], "intensity": {"type": "rgb", "value": I}},
        "sensor": {"type": "perspective", "fov": fov,
                   "to_world": T().look_at(origin=[0, 0, D], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
    }, optimize=False)
    r = render_reference(scene, "direct", ReferenceSettings(spp=64, pass_spp=16), progress=False)
    # Sub-pixel points -> plane points (the look-at frame's flip of x does not matter: radially symmetric).
    s = ((np.arange(res * sub) + 0.5) / (res * sub) * 2 - 1) * math.tan(math.radians(fov / 2)) * D
    x, y = np.meshgrid(s, s)
    d2 = x ** 2 + y ** 2 + h ** 2
    radiance = k / math.pi * point_irradiance(I, d2, h / np.sqrt(d2))
    expect = radiance.reshape(res, sub, res, sub).mean(axis=(1, 3))
    expect = np.repeat(expect[..., None], 3, axis=2)
    # Measured: mean ratio - 1 ~ 5e-5; relMSE 5.4e-7 vs the halves' noise estimate 4.7e-7 (64 spp).
    assert r.image.mean() / expect.mean() - 1 == pytest.approx(0.0, abs=5e-4)
    assert relmse(r.image, expect) < 3 * r.noise_relmse + 1e-8
    assert r.nonfinite == 0
