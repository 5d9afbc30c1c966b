"""Pre-convolution (approx/preconvolve.py): MIP levels by Phong lobes against numerical lobe integrals.

Radiance fields with known shape are written into 32x32 lumitexels the way tracing fills them (the value at
each texel's mean direction); the pyramid's lookups are compared with the lobe integrals of the *field
itself*, by quadrature on a 256x256 paraboloid grid (:func:`reference.radiance.lobe_integral`), so the
errors include the discretisation into texels -- what the method really commits.

- test01: the level plan (exponents a factor 2 apart, odd convolved sizes, the sharp level, raw levels) and the
  cost model.
- test02: constant radiance: P_a is exactly the lobe's mass inside the hemisphere (the cosine level,
  normalised to the hemisphere, is exactly 1).
- test03: P_alpha lookups against lobe integrals, alpha from 1 to 10,000, four fields.
- test04: the cosine level at and near the normal, where diffuse shading reads it.
- test05: the glossy shading term, cos(theta) pulled out at R(wo), against the exact integral.
- test06: the Dr.Jit GEMM equals the dense operator applied in NumPy; the box filter preserves means.
- test07: a new alpha (an edit) compiles no kernel.
- test08: lookups over Mitsuba's radiance at a Cornell-box point (reference/radiance.py), alpha 1 to 10^4,
  against lobe integrals over the map's bilinear reconstruction (what a lumitexel stands for) and over a
  finer Monte Carlo.
- test_low_rank...: the factorised convolution against the exact one; the sharp level against NumPy.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from approx.lumitexel import to_maps
from approx.paraboloid import direction_to_map, paraboloid_grid
from approx.preconvolve import (PyramidBuilder, downsample_operator, effective_exponent, level_plan, lobe_matrix,
                                raw_exponent)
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
    # Exponents a factor 2 apart from the cosine to raw_exponent(16)/2, at 1.5 texels per lobe width.
    assert [(l.exponent, l.size, l.raw) for l in levels[:6]] == [
        (1.0, 17, False), (2.0, 9, False), (4.0, 9, False), (8.0, 9, False), (16.0, 17, False), (32.0, 17, False)]
    sharp = levels[6]
    assert sharp.blur == 0.8 and sharp.size == 32 and not sharp.raw and sharp.input_size == 32
    # Its Gaussian of 0.8 texels is 2 * 0.8 * 2/32 / (1 + 0.3^2) radians wide at the reference radius.
    assert abs(sharp.exponent - 1.0 / (0.1 / 1.09) ** 2) < 1e-9
    assert abs(effective_exponent(sharp) - sharp.exponent) < 1e-9
    assert levels[7].raw and levels[7].size == 16 and levels[8].raw and levels[8].size == 32 and levels[8].limit
    assert abs(levels[7].exponent - raw_exponent(16)) < 1e-9 and 99 < raw_exponent(16) < 100
    assert effective_exponent(levels[8]) == math.inf
    # Effective exponents increase (lookups interpolate between neighbours).
    eff = [effective_exponent(l) for l in levels if l is not levels[7]]
    assert all(a < b for a, b in zip(eff, eff[1:]))
    assert levels == level_plan(32)
    # Without a raw level above the input (8x8 maps), or with sharp_blur=0 and ratio 4: the former plan.
    assert [l.size for l in level_plan(8)] == [9, 9, 9, 9, 8]
    old = level_plan(32, ratio=4.0, sharp_blur=0.0, texels_per_sigma=1.0)
    assert [(l.exponent, l.size) for l in old[:3]] == [(1.0, 17), (4.0, 9), (16.0, 17)] and not old[-1].limit
    # Cost model: the lobe matrix (the six levels' 1110 rows over the 256 texels of the 16x16 input), and
    # the sharp level's two products of 32^3.
    b = PyramidBuilder(32)
    rows = 289 + 81 + 81 + 81 + 289 + 289
    assert b.flops_per_cache == rows * 256 + 2 * 32 ** 3
    assert b.floats_per_cache == 3 * (rows + 32 * 32)
    assert PyramidBuilder(32, rank=96).flops_per_cache == 96 * (rows + 256) + 2 * 32 ** 3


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
        # measured 1e-6, 0.0102, 0.0014 (alpha 4: a quarter of the a=8 level, whose lobe loses more)
        assert abs(_lookup(pyramid, 0, d, alpha)[0] - exact) < 0.015, alpha


# Measured rms errors of P_alpha / mean radiance over 300 directions within 75 degrees of the axis, for the
# fields (constant, smooth, peak, edge):
#   alpha 1: (0.000, 0.002, 0.008, 0.022)      alpha 4: (0.010, 0.011, 0.026, 0.032)
#   alpha 16: (0.006, 0.006, 0.044, 0.045)     alpha 40: (0.002, 0.002, 0.032, 0.065)
#   alpha 80: (0.001, 0.001, 0.035, 0.074)     alpha 150: (1e-4, 6e-4, 0.047, 0.086)
#   alpha 600: (0.000, 6e-4, 0.050, 0.117)     alpha 1e4: (2e-4, 7e-4, 0.054, 0.148)
# (The former plan, levels 1, 4, 16 and raw maps: alpha 40 (0.012, 0.014, 0.096, 0.079), alpha 150
# (1e-4, 0.001, 0.056, 0.105).) Smooth radiance is reproduced to about 1 %: between levels the lobe's mass
# inside the hemisphere is interpolated too. Peaks and edges err by 3-15 %, growing with alpha: the
# reference is the field itself, and a 32x32 point-sampled map moves an edge by up to half a texel
# (test08 (a) separates the pre-convolution's own error).
@pytest.mark.parametrize("alpha, tol", [(1, (0.002, 0.004, 0.012, 0.035)), (4, (0.015, 0.015, 0.035, 0.045)),
                                        (16, (0.008, 0.008, 0.06, 0.06)), (40, (0.004, 0.004, 0.045, 0.08)),
                                        (80, (0.002, 0.002, 0.05, 0.09)), (150, (0.001, 0.002, 0.06, 0.1)),
                                        (600, (0.001, 0.002, 0.065, 0.14)), (1e4, (0.001, 0.002, 0.07, 0.17))])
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


def _bilinear_reconstruction(square, size, dirs):
    """The radiance a ``size x size`` map of point samples stands for at directions ``dirs``: bilinear in
    texel coordinates, clamped at the map's edges (NumPy; the lookups' own rule, written out anew)."""
    u, v = direction_to_map(dirs)
    x = np.clip((u + 1.0) * 0.5 * size - 0.5, 0.0, size - 1.0)
    y = np.clip((v + 1.0) * 0.5 * size - 0.5, 0.0, size - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), size - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), size - 2)
    fx, fy = x - x0, y - y0
    m = np.asarray(square).reshape(size, size)
    return ((1 - fy) * ((1 - fx) * m[y0, x0] + fx * m[y0, x0 + 1])
            + fy * ((1 - fx) * m[y0 + 1, x0] + fx * m[y0 + 1, x0 + 1]))


#: The sweep of issue 14 (glossy pre-convolution without gaps): every alpha from a diffuse-like lobe to one
#: far narrower than a texel.
SWEEP = (1, 2, 5, 10, 20, 40, 80, 150, 300, 600, 1000, 3000, 10000)


@pytest.mark.slow
def test08_lookups_over_monte_carlo_radiance():
    """Lookups of a pyramid built from Mitsuba's radiance at one Cornell-box cache (the 32x32 texel rays,
    64 paths each) against lobe integrals over that radiance, for alpha from 1 to 10^4."""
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
    pyr = PyramidBuilder(N, rank=96).build(maps, 1)            # the radiance caches' default rank
    g64, l64 = radiance(64, 64, 2)
    rng = np.random.default_rng(3)
    theta = np.arccos(1.0 - rng.random(200) * (1.0 - math.cos(math.radians(70))))
    phi = rng.random(200) * 2 * np.pi
    axes = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    # (a) Over the radiance the pyramid stands for: the 32x32 texels are point samples (the radiance along
    # each texel's ray), read bilinearly -- as alpha grows the lobe integral tends to the bilinear lookup of
    # the raw map, which a lobe narrower than a texel (alpha 10^4: 0.01 radians, texels 0.06-0.12) cannot
    # tell from the reconstruction. Lobes integrated on 8x8 points per texel. The pre-convolution's own
    # error: levels, their resolution, the interpolation between them. The ceiling's hot spot 0.3 m above
    # the light is 15 times brighter than the walls. Measured rms / mean radiance (default plan, rank 96):
    # alpha 1: 0.008, 2: 0.018, 5: 0.047, 10: 0.037, 20: 0.067, 40: 0.064, 80: 0.049, 150: 0.075,
    # 300: 0.075, 600: 0.061, 1000: 0.048, 3000: 0.028, 10^4: 0.015. The former plan (levels 1, 4, 16,
    # the raw 16x16 and 32x32 maps, log interpolation): 0.008, 0.091, 0.056, 0.050, 0.110, 0.218, 0.329,
    # 0.257, 0.103, 0.119, 0.071, 0.026, 0.013.
    from approx.preconvolve import _texel_subsamples
    sd_, sw_ = _texel_subsamples(N, 8)
    dirs_a, w_a = sd_.reshape(-1, 3), sw_.reshape(-1)
    keep = w_a > 0
    dirs_a, w_a = dirs_a[keep], w_a[keep]
    l_a = _bilinear_reconstruction(g32.to_square(l32), N, dirs_a)
    mean = (l_a * w_a).sum() / w_a.sum()
    measured = dict(zip(SWEEP, (0.008, 0.018, 0.047, 0.037, 0.067, 0.064, 0.049, 0.075, 0.075, 0.061, 0.048,
                                0.028, 0.015)))
    for alpha in SWEEP:
        exact = _exact((dirs_a, w_a, l_a[None]), 0, axes, alpha)
        rms = np.sqrt(np.mean((_lookup(pyr, 0, axes, alpha) - exact) ** 2)) / mean
        assert rms < min(0.1, measured[alpha] + 0.015), ("bilinear texels", alpha, rms)   # measured: above
    # (b) Over a finer (64x64) Monte Carlo of the same point: also the 32x32 map's sampling error, which
    # grows with alpha (a point-sampled map moves the hot spot's edges by up to half a texel). Measured
    # alpha 1: 0.019, 10: 0.054, 40: 0.101, 150: 0.259 (the former plan: 0.019, 0.056, 0.266, 0.426).
    # Sharper lobes fall between the 64x64 texels, which then no longer integrate them.
    dirs, w = g64.direction[g64.traced], g64.solid_angle[g64.traced]
    mean = (l64 * w).sum() / w.sum()
    for alpha, tol in ((1, 0.03), (10, 0.07), (40, 0.12), (150, 0.3)):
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
        # Measured: mean |diff| / mean 2.9e-4 .. 5.0e-4 and max 0.5 % .. 2.0 % over the levels a = 1 .. 16,
        # 2.9e-3 and 5.4 % at a = 32 (the sharpest of the six in the factorised matrix); the sharp level
        # is exact (its own products). The lookups' errors (test08) are the same as exact to 0.001.
        tol = (4e-3, 0.08) if exact.levels[lv].exponent == 32.0 else (1e-3, 0.03)
        assert np.abs(a - e).mean() / scale < tol[0] and np.abs(a - e).max() / scale < tol[1], lv
        assert a.min() >= 0.0
    # The sharp level is B X B^T per map (NumPy, written out), read back from its column-major layout.
    from approx.preconvolve import sharp_matrices
    lv = next(i for i, l in enumerate(exact.levels) if l.blur > 0)
    b, _ = sharp_matrices(n, 16, exact.levels[lv].blur)
    ref = np.einsum("ab,ckbd,ed->ckae", b, maps.reshape(c, 3, n, n), b).reshape(c, 3, n * n).transpose(0, 2, 1)
    np.testing.assert_allclose(exact.level_numpy(lv), ref, rtol=1e-4, atol=1e-5 * np.abs(ref).max())
    # Without the raw N x N level: the same small levels, the same storage.
    small = exact.without_raw()
    assert len(small.levels) == len(exact.levels) - 1 and small.arrays[0] is exact.arrays[0]
    assert np.array_equal(small.level_numpy(0), exact.level_numpy(0))
    assert small.without_raw() is small
