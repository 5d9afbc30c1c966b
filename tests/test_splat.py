"""Splatting interpolation (approx/splat.py): weights, pairs, coverage and fill.

- test01: both weights vanish beyond the validity radius and the normal tolerance, are finite and
  non-negative, and the Dr.Jit and NumPy versions agree.
- test02: the pairs generated from screen-space boxes (prefix sums + binary search) are exactly the
  (sample, cache) pairs a brute-force loop over all of them finds with a non-zero weight.
- test03: coverage and fill with far too few caches: weights of every sample sum to 1, some samples are
  filled, no indirect pixel is NaN or black.
- test04: the gather form of the splat equals the scatter_reduce form.
- test05: neighbour lists for off-screen points, with the fallback when no zone reaches a point.
- test06: pruning keeps each sample's weight sum.
- test07: a shading plan over a pyramid whose last level lies apart (32x32 lumitexels): the glossy samples
  split into those that may read the last level and those that cannot, and the plan's sums equal the
  per-pair scatter form (every pair's own level choice and full lookup) at exponents from 1 to 3000.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.caches import place_poisson
from approx.gbuffer import render_gbuffer
from approx.lumitexel import Lumitexels
from approx.scene_data import SceneData
from approx.shadowmap import build_shadow_maps
from approx.splat import (WEIGHTS, build_splat_pairs, neighbour_pairs, shade_pairs, shade_plan, shading_plan,
                          splat_weight, splat_weight_numpy)

from .conftest import SCENES


@pytest.mark.parametrize("kind", WEIGHTS)
def test01_weights(kind):
    rng = np.random.default_rng(0)
    d = rng.random(5000) * 1.5
    cn = rng.random(5000) * 2 - 1
    r = 0.5 + rng.random(5000)
    w = splat_weight_numpy(kind, d, cn, r, 30.0)
    wj = np.asarray(splat_weight(kind, mi.Float(d.astype(np.float32)), mi.Float(cn.astype(np.float32)),
                                 mi.Float(r.astype(np.float32)), 30.0))
    assert np.all(np.isfinite(w)) and np.all(w >= 0) and np.all(np.isfinite(wj))
    np.testing.assert_allclose(wj, w, rtol=1e-4, atol=1e-6)
    assert np.all(w[(d >= r) | (cn <= math.cos(math.radians(30)))] == 0)
    inside = (d < 0.5 * r) & (cn > 0.99)
    assert np.all(w[inside] > 0)
    # Continuous at the zone's edge, largest at the cache.
    edge = splat_weight_numpy(kind, np.array([0.999, 0.0]), np.array([1.0, 1.0]), np.array([1.0, 1.0]), 30.0)
    assert edge[0] < 0.01 * edge[1]


@pytest.fixture(scope="module")
def small():
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(24, 24))
    sd = SceneData.from_scene(scene)
    gb = render_gbuffer(sd)
    caches = place_poisson(sd, 150, seed=1)
    return sd, gb, caches


def test02_pairs_match_brute_force(small):
    sd, gb, caches = small
    sp = build_splat_pairs(gb, caches, sd, weight="gaussian", min_weight=1e-9)
    pts = gb.points
    valid = np.asarray(pts.valid, dtype=bool)
    p = np.asarray(pts.p, dtype=np.float64).T
    n = np.asarray(pts.n, dtype=np.float64).T
    wo = np.asarray(gb.wo, dtype=np.float64).T
    n = np.where((np.einsum("ij,ij->i", n, wo) < 0)[:, None], -n, n)
    d = np.linalg.norm(p[:, None, :] - caches.positions[None], axis=2)
    cn = n @ caches.normals.T
    w = splat_weight_numpy("gaussian", d, cn, caches.radii[None, :], 30.0) * valid[:, None]
    expected = {(int(s), int(c)) for s, c in zip(*np.nonzero(w > 1e-6))}
    q = np.asarray(sp.pairs.query)
    c = np.asarray(sp.pairs.cache)
    got = {(int(a), int(b)) for a, b in zip(q, c)}
    # float32 weights that are ~0 may be dropped or kept; every clear pair must be there, and nothing else.
    assert expected <= got
    assert not {x for x in got - expected if w[x] > 1e-6}
    # Normalised: the pairs of each covered sample sum to 1.
    sums = np.bincount(q, weights=np.asarray(sp.pairs.weight), minlength=gb.size)
    np.testing.assert_allclose(sums[valid], 1.0, atol=1e-5)


def test03_coverage_and_fill():
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(32, 32))
    sd = SceneData.from_scene(scene)
    gb = render_gbuffer(sd)
    caches = place_poisson(sd, 40, seed=0, overlap=0.8)             # far too few: holes between zones
    sp = build_splat_pairs(gb, caches, sd)
    valid = np.asarray(gb.points.valid, dtype=bool)
    filled = np.asarray(sp.filled, dtype=bool)
    coverage = np.asarray(sp.coverage)
    assert filled.any() and not filled[~valid].any()                 # measured: 21 % of samples filled
    assert np.all((coverage >= 0) & (coverage <= 1)) and np.all(coverage[~valid] == 0)
    q = np.asarray(sp.pairs.query)
    sums = np.bincount(q, weights=np.asarray(sp.pairs.weight), minlength=gb.size)
    np.testing.assert_allclose(sums[valid], 1.0, atol=1e-5)
    lum = Lumitexels(sd, caches, build_shadow_maps(sd).visibility, size=8, bounce_size=8)
    pyr = lum.pyramid(lum.solve(sd.materials))
    kd, ks, alpha = sd.materials.resolve(gb.points)
    ind = shade_pairs(sp.pairs, pyr, kd, ks, alpha, dr.abs(dr.dot(gb.points.n, gb.wo)), valid=gb.points.valid)
    img = gb.resolve(ind)
    assert np.all(np.isfinite(img))
    lit = gb.resolve(gb.points.valid) > 0.99
    assert np.all(img[lit].sum(axis=-1) > 0)                         # no black hole on a surface


def test04_gather_equals_scatter(small):
    sd, gb, caches = small
    sp = build_splat_pairs(gb, caches, sd)
    lum = Lumitexels(sd, caches, build_shadow_maps(sd).visibility, size=8, bounce_size=8)
    pyr = lum.pyramid(lum.solve(sd.materials))
    kd, ks, alpha = sd.materials.resolve(gb.points)
    cos_o = dr.abs(dr.dot(gb.points.n, gb.wo))
    a = np.asarray(shade_pairs(sp.pairs, pyr, kd, ks, alpha, cos_o, valid=gb.points.valid, mode="gather"))
    b = np.asarray(shade_pairs(sp.pairs, pyr, kd, ks, alpha, cos_o, valid=gb.points.valid, mode="scatter"))
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError):
        shade_pairs(sp.pairs, pyr, kd, ks, alpha, cos_o, mode="nope")


def test05_neighbour_pairs(small):
    sd, gb, caches = small
    c0 = caches.positions[0]
    n0 = caches.normals[0]
    s, t, _ = caches.frames_numpy()
    tilted = math.cos(math.radians(60)) * n0 + math.sin(math.radians(60)) * s[0]
    pos = np.stack([c0 + 1e-3 * n0, c0 + 1e-3 * n0])
    nor = np.stack([n0, tilted])                                     # the second beyond every zone's 30 deg
    cache, w = neighbour_pairs(caches, pos, nor, weight="gaussian", max_normal_deg=30.0, k=4)
    assert cache[0, 0] == 0 and w[0, 0] == w[0].max()
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    # No zone reaches the tilted query: it gets its nearest cache facing its way, with weight 1.
    assert w[1, 0] == 1.0 and np.all(w[1, 1:] == 0)
    assert caches.normals[cache[1, 0]] @ tilted > 0


def test06_prune_keeps_each_samples_weight(small):
    """Pruned pairs give their weight to their sample's other pairs: per-sample sums are unchanged."""
    sd, gb, caches = small
    full = build_splat_pairs(gb, caches, sd).pairs
    pruned = build_splat_pairs(gb, caches, sd, prune=0.05).pairs

    def sums(p):
        return np.bincount(np.asarray(p.query, dtype=np.int64), weights=np.asarray(p.weight, dtype=np.float64),
                           minlength=gb.count if hasattr(gb, "count") else 0)

    a, b = sums(full), sums(pruned)
    n = max(a.size, b.size)
    a, b = np.pad(a, (0, n - a.size)), np.pad(b, (0, n - b.size))
    assert pruned.count < full.count                           # measured: 20-40 % fewer pairs
    assert np.abs(a - b).max() < 1e-5                          # float32 weights: measured ~1e-7
    # Every kept pair carries at least 5 % of its sample's (original) weight, up to the rescaling.
    q = np.asarray(pruned.query, dtype=np.int64)
    assert (np.asarray(pruned.weight) >= 0.05 * a[q] - 1e-6).all()


def test07_plan_split_top_level(small):
    """Lanes whose upper level is not the separate raw N x N level skip its storage; the sums stay the
    per-pair scatter form's at every exponent."""
    sd, gb, caches = small
    sp = build_splat_pairs(gb, caches, sd)
    lum = Lumitexels(sd, caches, build_shadow_maps(sd).visibility, size=32, bounce_size=16)
    pyr = lum.pyramid(lum.solve(sd.materials, max_iterations=2))
    assert len(pyr.arrays) == 2 and pyr.addend is not None      # the last level lies apart
    n = gb.size
    rng = np.random.default_rng(3)
    alpha = mi.Float(np.exp(rng.uniform(0.0, math.log(3000.0), n)).astype(np.float32))
    glossy = rng.random(n) < 0.7
    ks = mi.Color3f(np.where(glossy[None, :], 0.4, 0.0).repeat(3, axis=0).astype(np.float32))
    kd = mi.Color3f(np.full((3, n), 0.5, dtype=np.float32))
    cos_o = dr.abs(dr.dot(gb.points.n, gb.wo))
    plan = shading_plan(sp.pairs, pyr, kd, ks, alpha, cos_o, valid=gb.points.valid)
    tops = [int(dr.width(g[0])) for g in plan.glossy if g[4]]
    near = [int(dr.width(g[0])) for g in plan.glossy if not g[4]]
    assert tops and near and tops[0] > 0 and near[0] > 0            # both kinds of lane present
    a = np.asarray(shade_plan(sp.pairs, pyr, plan))
    b = np.asarray(shade_pairs(sp.pairs, pyr, kd, ks, alpha, cos_o, valid=gb.points.valid, mode="scatter"))
    assert np.isfinite(a).all() and a.max() > 0
    err = np.abs(a - b).max() / np.abs(b).max()
    assert err < 1e-5                                                # measured 6e-8 (float rounding)
