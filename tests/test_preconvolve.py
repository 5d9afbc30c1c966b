"""Pre-convolution (approx/preconvolve.py): MIP levels by Phong lobes against numerical lobe integrals.

Radiance fields with known shape are written into 32x32 lumitexels the way tracing fills them (the value at
each texel's mean direction); the pyramid's lookups are compared with the lobe integrals of the *field
itself*, by quadrature on a 256x256 paraboloid grid (:func:`reference.radiance.lobe_integral`), so the
errors include the discretisation into texels -- what the method really commits.

- test01: the level plan (odd convolved sizes, raw levels) and the cost model.
- test02: constant radiance: P_a is exactly the lobe's mass inside the hemisphere (the cosine level,
  normalised to the hemisphere, is exactly 1).
- test03: P_alpha lookups against lobe integrals, alpha from 1 to 10,000, four fields.
- test04: the cosine level at and near the normal, where diffuse shading reads it.
- test05: the glossy shading term, cos(theta) pulled out at R(wo), against the exact integral.
- test06: the Dr.Jit GEMM equals the dense operator applied in NumPy; the box filter preserves means.
- test07: a new alpha (an edit) compiles no kernel.
- test08: the same lookups over Mitsuba's radiance at a Cornell-box point (reference/radiance.py).
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from approx.lumitexel import to_maps
from approx.paraboloid import direction_to_map, paraboloid_grid
from approx.preconvolve import PyramidBuilder, downsample_operator, level_plan, lobe_matrix, raw_exponent
from reference.radiance import lobe_integral, phong_glossy_integral

N = 32
D0 = np.array([math.sin(0.5), 0.0, math.cos(0.5)])   # 29 degrees off the axis


def _fields(d):
    """Four radiance fields (greyscale) at local directions d (..., 3)."""
    x, y = d[..., 0], d[..., 1]
    return np.stack([
        np.ones_like(x),                                                  # constant
        1.0 + 0.5 * x + 0.3 * y,                                          # smooth
        0.2 + 3.0 * np.maximum(d @ D0, 0.0) ** 20,                        # a peak
        np.where(x > 0.2, 1.0, 0.1),                                      # an edge (a wall's border)
    ])


@pytest.fixture(scope="module")
def pyramid():
    g = paraboloid_grid(N)
    values = _fields(g.direction[g.traced])                               # (4, T)
    c = values.shape[0]
    rgb = np.repeat(values.reshape(-1)[None, :], 3, axis=0).astype(np.float32)   # lanes c T + t
    maps = to_maps(mi.Color3f(rgb), N, c)
    return PyramidBuilder(N).build(maps, c)


@pytest.fixture(scope="module")
def quadrature():
    fine = paraboloid_grid(256)
    keep = fine.inside
    return fine.direction[keep], fine.solid_angle[keep], _fields(fine.direction[keep])


def _exact(quadrature, field, axes, alpha):
    """The lobe integral over the field; for the cosine level normalised by the lobe's mass (see module)."""
    dirs_q, w_q, f_q = quadrature
    value = lobe_integral(dirs_q, w_q, f_q[field], axes, alpha)
    if alpha <= 1.0:
        value = value / lobe_integral(dirs_q, w_q, np.ones(len(w_q)), axes, alpha)
    return value


def _lookup(pyr, cache, dirs, alpha):
    u, v = direction_to_map(dirs)
    k = len(dirs)
    out = pyr.lookup(mi.UInt32(np.full(k, cache, dtype=np.uint32)), mi.Float(u.astype(np.float32)),
                     mi.Float(v.astype(np.float32)), mi.Float(np.full(k, alpha, dtype=np.float32)))
    return np.asarray(out)[1]


def test01_level_plan():
    levels = level_plan(32)
    assert [(l.exponent, l.size, l.raw) for l in levels[:3]] == [(1.0, 17, False), (4.0, 9, False),
                                                                 (16.0, 17, False)]
    assert levels[3].raw and levels[3].size == 16 and levels[4].raw and levels[4].size == 32
    assert abs(levels[3].exponent - raw_exponent(16)) < 1e-9 and 99 < raw_exponent(16) < 100
    assert levels[:3] == level_plan(32)[:3]
    assert [l.size for l in level_plan(8)] == [9, 9, 8]
    b = PyramidBuilder(32)
    assert b.flops_per_cache == (289 + 81 + 289) * 256


def test02_constant_radiance(pyramid):
    # L = 1: P_a(axis) = int_H (a+1)/(2 pi) cos^a = 1 for every a (the lobe lies inside the hemisphere).
    axis = np.array([[0.0, 0.0, 1.0]])
    for alpha in (1, 4, 16, 50, 99, 400, 1e4):
        assert abs(_lookup(pyramid, 0, axis, alpha)[0] - 1.0) < 1e-4, alpha   # measured <= 1e-6
    # At 60 degrees the lobe crosses the horizon: the mass left is the exact integral over the hemisphere,
    # except for the cosine level, which is normalised to it.
    d = np.array([[math.sin(1.047), 0.0, math.cos(1.047)]])
    g = paraboloid_grid(256)
    for alpha in (1, 4, 16):
        exact = 1.0 if alpha == 1 else lobe_integral(g.direction[g.inside], g.solid_angle[g.inside],
                                                     np.ones(int(g.inside.sum())), d, alpha)[0]
        assert abs(_lookup(pyramid, 0, d, alpha)[0] - exact) < 0.01, alpha  # measured 1e-6, 0.005, 0.0006


# Measured rms errors of P_alpha / mean radiance over 300 directions within 75 degrees of the axis, for the
# fields (constant, smooth, peak, edge):
#   alpha 1: (0.001, 0.002, 0.007, 0.023)      alpha 4: (0.008, 0.009, 0.029, 0.033)
#   alpha 16: (0.002, 0.004, 0.056, 0.044)     alpha 40: (0.012, 0.014, 0.096, 0.079)
#   alpha 150: (1e-4, 0.001, 0.056, 0.105)     alpha 1e4: (2e-4, 7e-4, 0.053, 0.148)
# Smooth radiance is reproduced to about 1 %; peaks and edges err by 5-15 %: the 32x32 point-sampled map
# moves an edge by up to half a texel, and between levels (alpha 40: between a=16 and the 16x16 raw level,
# a factor 6) the interpolation in log alpha mixes a blurrier and a sharper lobe.
@pytest.mark.parametrize("alpha, tol", [(1, (0.002, 0.004, 0.012, 0.035)), (4, (0.015, 0.015, 0.045, 0.05)),
                                        (16, (0.004, 0.008, 0.085, 0.07)), (40, (0.02, 0.025, 0.15, 0.12)),
                                        (150, (0.002, 0.002, 0.085, 0.16)), (1e4, (0.001, 0.002, 0.08, 0.22))])
def test03_lobe_integrals(pyramid, quadrature, alpha, tol):
    dirs_q, w_q, f_q = quadrature
    rng = np.random.default_rng(7)
    theta = np.arccos(1.0 - rng.random(300) * (1.0 - math.cos(math.radians(75))))
    phi = rng.random(300) * 2 * np.pi
    axes = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    for field in range(4):
        exact = _exact(quadrature, field, axes, alpha)
        got = _lookup(pyramid, field, axes, alpha)
        mean = (f_q[field] * w_q).sum() / w_q.sum()
        rms = np.sqrt(np.mean((got - exact) ** 2)) / mean
        assert rms < tol[field], (field, rms)
        assert np.all(np.isfinite(got))


def test04_cosine_level(pyramid, quadrature):
    # Diffuse shading reads P_1 at the normal (the cache's own, or one within the splat's 30 degrees).
    # Measured largest relative errors within 30 degrees of the axis: smooth 0.2 %, peak 0.4 %, edge 3.1 %
    # (the edge is point-sampled at 32x32). An even 8x8 cosine level erred by 2-5 % on smooth radiance at the
    # axis of Cornell-box caches (texels 20 degrees off it), a 9x9 one by 2 % ten degrees off it.
    dirs_q, w_q, f_q = quadrature
    for deg in (0, 5, 10, 20, 30):
        t = math.radians(deg)
        axis = np.array([[math.sin(t), 0.0, math.cos(t)], [0.0, math.sin(t), math.cos(t)]])
        for field in (1, 2, 3):
            exact = _exact(quadrature, field, axis, 1.0)
            got = _lookup(pyramid, field, axis, 1.0)
            tol = 0.05 if field == 3 else 0.01
            assert np.all(np.abs(got / exact - 1) < tol), (deg, field, got / exact)


def test05_glossy_cos_pulled_out(pyramid, quadrature):
    # Glossy term ks (a+2)/(2pi) int L max(0, w.r)^a cos(theta) dw ~= ks (a+2)/(a+1) (n.wo) P_a(r).
    # Measured rms error / mean radiance, viewing angles up to 75 degrees, (peak, edge) fields:
    # a=4: (0.15, 0.13) -- the lobe is wide and cos(theta) varies across it; a=16: (0.086, 0.035);
    # a=40: (0.095, 0.053); a=150: (0.039, 0.087). Lookup errors (test03) and the cos approximation add up.
    dirs_q, w_q, f_q = quadrature
    rng = np.random.default_rng(11)
    theta = np.arccos(1.0 - rng.random(200) * (1.0 - math.cos(math.radians(75))))
    phi = rng.random(200) * 2 * np.pi
    wo = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    r = wo * np.array([-1.0, -1.0, 1.0])
    for alpha, tol in ((4, 0.25), (16, 0.13), (40, 0.15), (150, 0.13)):
        for field in (2, 3):
            exact = np.array([phong_glossy_integral(dirs_q, w_q, f_q[field], [0, 0, 1], w, alpha) for w in wo])
            approx = (alpha + 2) / (alpha + 1) * wo[:, 2] * _lookup(pyramid, field, r, alpha)
            mean = (f_q[field] * w_q).sum() / w_q.sum()
            rms = np.sqrt(np.mean((approx - exact) ** 2)) / mean
            assert rms < tol, (alpha, field, rms)


def test06_operators(pyramid):
    b = PyramidBuilder(N)
    # The pyramid's cosine level equals the dense lobe matrix applied to the box-filtered maps in NumPy.
    g = paraboloid_grid(N)
    values = _fields(g.direction[g.traced])
    raw = g.to_square(values.T)                                           # (N^2, 4)
    down = downsample_operator(N, b.input_size).dense() @ raw            # (S^2, 4)
    m = lobe_matrix(b.input_size, 17, 1.0)
    cos = (m / m.sum(axis=1, keepdims=True)) @ down                      # (289, 4), normalised rows
    got = pyramid.level_numpy(0)[:, :, 1].T                              # (289, 4)
    np.testing.assert_allclose(got, cos, rtol=1e-4, atol=1e-5)          # float32 GEMM
    # The box filter is a mean: constant maps stay constant, and each row sums to 1.
    m = downsample_operator(32, 16).dense()
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-12)


def test07_alpha_is_data(pyramid):
    dirs = np.array([[0.1, 0.2, 0.97]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    _lookup(pyramid, 1, dirs, 10.0)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    for alpha in (20.0, 300.0, 5000.0):
        _lookup(pyramid, 1, dirs, alpha)
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [k for k in hist if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
    assert not compiled


@pytest.mark.slow
def test08_lookups_over_monte_carlo_radiance():
    """Lookups of a pyramid built from Mitsuba's radiance at one Cornell-box cache (the 32x32 texel rays,
    64 paths each) against lobe integrals over Mitsuba's radiance on a 64x64 grid at the same point."""
    import reference
    from reference.radiance import radiance_along_rays
    from .conftest import SCENES
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(16, 16))
    # A point on the floor in front of the box, looking up: walls, ceiling, box, sphere, the hot spot.
    x = np.array([0.1, -1.0 + 1e-4, 0.3])
    frame = (np.array([1.0, 0, 0]), np.array([0, 0, -1.0]), np.array([0, 1.0, 0]))   # s, t, n

    def radiance(size, spp, seed):
        g = paraboloid_grid(size)
        dl = g.direction[g.traced]
        d = dl[:, :1] * frame[0] + dl[:, 1:2] * frame[1] + dl[:, 2:3] * frame[2]
        mc = radiance_along_rays(scene, np.repeat(x[None], len(d), axis=0), d, spp=spp, seed=seed)
        return g, mc.total[:, 1]

    g32, l32 = radiance(N, 64, 1)
    maps = to_maps(mi.Color3f(np.repeat(l32[None].astype(np.float32), 3, axis=0)), N, 1)
    pyr = PyramidBuilder(N).build(maps, 1)
    g64, l64 = radiance(64, 64, 2)
    rng = np.random.default_rng(3)
    theta = np.arccos(1.0 - rng.random(200) * (1.0 - math.cos(math.radians(70))))
    phi = rng.random(200) * 2 * np.pi
    axes = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    # (a) Over the same radiance as the pyramid's: the 32x32 texels' values, constant over each texel
    # (lobes integrated on 16x16 points per texel). The pre-convolution's own error. Measured rms / mean
    # radiance: alpha 1: 0.010, 10: 0.053, 40: 0.24, 150: 0.32. The ceiling's hot spot 0.3 m above the
    # light is 15 times brighter than the walls: near it, levels a factor 6 apart in alpha (16 and the
    # 16x16 raw level) interpolate badly -- the known weak point of one level per factor 4 (analytic fields
    # without such a peak: test03).
    from approx.preconvolve import _texel_subsamples
    sd_, sw_ = _texel_subsamples(N, 16)
    sq = g32.to_square(l32)
    dirs_a, w_a, l_a = sd_.reshape(-1, 3), sw_.reshape(-1), np.repeat(sq, sd_.shape[1])
    keep = w_a > 0
    mean = (l_a[keep] * w_a[keep]).sum() / w_a[keep].sum()
    for alpha, tol in ((1, 0.015), (10, 0.08), (40, 0.36), (150, 0.48)):
        exact = _exact((dirs_a[keep], w_a[keep], l_a[keep][None]), 0, axes, alpha)
        rms = np.sqrt(np.mean((_lookup(pyr, 0, axes, alpha) - exact) ** 2)) / mean
        assert rms < tol, ("same texels", alpha, rms)
    # (b) Over a finer (64x64) Monte Carlo of the same point: also the 32x32 map's sampling error.
    # Measured alpha 1: 0.019, 10: 0.056, 40: 0.27, 150: 0.43.
    dirs, w = g64.direction[g64.traced], g64.solid_angle[g64.traced]
    mean = (l64 * w).sum() / w.sum()
    for alpha, tol in ((1, 0.03), (10, 0.085), (40, 0.4), (150, 0.64)):
        exact = _exact((dirs, w, l64[None]), 0, axes, alpha)
        rms = np.sqrt(np.mean((_lookup(pyr, 0, axes, alpha) - exact) ** 2)) / mean
        assert rms < tol, ("finer radiance", alpha, rms)


def test_low_rank_convolution_matches_exact():
    """PyramidBuilder(rank=96): the factorised product gives the exact levels to a small fraction."""
    rng = np.random.default_rng(7)
    n, c = 32, 40
    # Smooth positive radiance with a few bright spots: sums of lobes over random directions.
    grid = paraboloid_grid(n)
    d = grid.direction.reshape(-1, 3)
    maps = np.zeros((c, 3, n * n))
    for i in range(c):
        for _ in range(4):
            axis = rng.normal(size=3); axis[2] = abs(axis[2]); axis /= np.linalg.norm(axis)
            maps[i] += rng.uniform(0.1, 2.0, size=(3, 1)) * np.maximum(d @ axis, 0.0)[None] ** rng.uniform(1, 60)
    raw = mi.Float(maps.astype(np.float32).reshape(-1))
    exact = PyramidBuilder(n).build(raw, c)
    approx = PyramidBuilder(n, rank=96).build(raw, c)
    assert approx.arrays[0] is not None and dr.width(approx.arrays[0]) == dr.width(exact.arrays[0])
    for lv in range(len(exact.levels) - 1):
        a, e = approx.level_numpy(lv), exact.level_numpy(lv)
        scale = np.abs(e).mean()
        # Measured: mean |diff| / mean 0.75e-4 .. 2.0e-4 and max 0.14 % .. 0.27 % over the three convolved
        # levels (the raw levels are exact).
        assert np.abs(a - e).mean() / scale < 1e-3 and np.abs(a - e).max() / scale < 0.01, lv
        assert a.min() >= 0.0
    # Without the raw N x N level: the same small levels, the same storage.
    small = exact.without_raw()
    assert len(small.levels) == len(exact.levels) - 1 and small.arrays[0] is exact.arrays[0]
    assert np.array_equal(small.level_numpy(0), exact.level_numpy(0))
    assert small.without_raw() is small
