"""The paraboloid map of lumitexels (approx/paraboloid.py), against closed forms.

- test01: direction -> map -> direction round trip; directions below the horizon land on the rim, finite.
- test02: texel solid angles sum to 2 pi, cosine-weighted ones to pi (closed forms of the hemisphere).
- test03: the Jacobian 4 / (1 + u^2 + v^2)^2 against the area of the mapped directions' parallelogram.
- test04: the texel grid: inside/outside, fill indices, unit directions, traced texels.
- test05: the Dr.Jit and NumPy versions of the mapping agree.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from approx.paraboloid import (direction_to_map, map_jacobian, map_to_direction, paraboloid_grid,
                               texel_coords)


def _hemisphere(n, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.random(n)
    phi = rng.random(n) * 2 * np.pi
    s = np.sqrt(1 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def test01_round_trip():
    d = _hemisphere(10000)
    u, v = direction_to_map(d)
    assert np.all(u * u + v * v <= 1 + 1e-12)
    back = map_to_direction(u, v)
    assert np.abs(back - d).max() < 1e-12                      # float64: measured 3e-16

    # Dr.Jit, float32
    dj = mi.Vector3f(np.ascontiguousarray(d.T.astype(np.float32)))
    uj, vj = direction_to_map(dj)
    bj = np.asarray(map_to_direction(uj, vj)).T
    assert np.abs(bj - d).max() < 1e-5                         # measured 4e-7

    # Below the horizon: onto the rim (unit radius), never NaN; -z has no azimuth and maps to (1, 0).
    below = np.array([[0.6, 0.0, -0.8], [0.0, -0.6, -0.8], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    ub, vb = direction_to_map(below)
    assert np.all(np.isfinite(ub)) and np.all(np.isfinite(vb))
    np.testing.assert_allclose(np.hypot(ub, vb), 1.0, atol=1e-12)
    np.testing.assert_allclose([ub[0], vb[0]], [1.0, 0.0], atol=1e-12)
    ubj, vbj = direction_to_map(mi.Vector3f(np.ascontiguousarray(below.T.astype(np.float32))))
    np.testing.assert_allclose(np.asarray(ubj), ub, atol=1e-6)
    np.testing.assert_allclose(np.asarray(vbj), vb, atol=1e-6)


@pytest.mark.parametrize("size", [4, 8, 16, 32, 64])
def test02_solid_angle_sums(size):
    g = paraboloid_grid(size)
    # int_H d omega = 2 pi; int_H cos d omega = pi. Measured relative errors 2.6e-5 and 2e-9 at every size
    # (the rim's clipping is integrated on >= 1024 points across the map).
    assert abs(g.solid_angle.sum() / (2 * math.pi) - 1) < 1e-4
    assert abs(g.cos_solid_angle.sum() / math.pi - 1) < 1e-6
    # With the cosine at the texels' mean directions instead: a midpoint rule (error ~ 1/size^2);
    # measured 0.046 at 8, 0.0029 at 32.
    approx = (g.solid_angle * g.direction[:, 2]).sum()
    assert abs(approx / math.pi - 1) < 3.0 / size ** 2


def test03_jacobian():
    rng = np.random.default_rng(1)
    r = np.sqrt(rng.random(500)) * 0.99
    phi = rng.random(500) * 2 * np.pi
    u, v = r * np.cos(phi), r * np.sin(phi)
    h = 1e-6
    du = (map_to_direction(u + h, v) - map_to_direction(u - h, v)) / (2 * h)
    dv = (map_to_direction(u, v + h) - map_to_direction(u, v - h)) / (2 * h)
    area = np.linalg.norm(np.cross(du, dv), axis=1)
    np.testing.assert_allclose(map_jacobian(u, v), area, rtol=1e-6)   # measured 1e-9
    jj = np.asarray(map_jacobian(mi.Float(u.astype(np.float32)), mi.Float(v.astype(np.float32))))
    np.testing.assert_allclose(jj, area, rtol=1e-5)


def test04_grid():
    g = paraboloid_grid(16)
    assert g.texel_count == 256
    # Texels wholly outside the disk: the four corner regions. Every texel whose centre is inside is traced.
    rho = np.hypot(g.centre_uv[:, 0], g.centre_uv[:, 1])
    assert np.all(g.inside[rho < 1])
    assert not g.inside[0] and not g.inside[15] and not g.inside[255]
    assert g.traced_count == int(g.inside.sum()) == g.traced.size
    np.testing.assert_allclose(np.linalg.norm(g.direction, axis=1), 1.0, atol=1e-12)
    assert np.all(g.direction[g.inside, 2] > 0)
    # Fill: inside texels map to themselves, outside ones to an inside texel next to the rim.
    compact = np.full(256, -1)
    compact[g.traced] = np.arange(g.traced_count)
    assert np.array_equal(g.fill_index[g.inside], compact[g.inside])
    nearest = g.traced[g.fill_index[~g.inside]]
    assert np.all(np.hypot(*g.centre_uv[nearest].T) > 0.75)
    # Texel coordinates: centres at integers.
    x, y = texel_coords(g.centre_uv[:, 0], g.centre_uv[:, 1], 16)
    np.testing.assert_allclose(x, np.tile(np.arange(16), 16), atol=1e-12)
    np.testing.assert_allclose(y, np.repeat(np.arange(16), 16), atol=1e-12)


def test05_numpy_and_drjit_agree():
    d = _hemisphere(1000, seed=3)
    u, v = direction_to_map(d)
    uj, vj = direction_to_map(mi.Vector3f(np.ascontiguousarray(d.T.astype(np.float32))))
    np.testing.assert_allclose(np.asarray(uj), u, atol=1e-6)
    np.testing.assert_allclose(np.asarray(vj), v, atol=1e-6)
    assert dr.all(dr.isfinite(uj)) and dr.all(dr.isfinite(vj))
