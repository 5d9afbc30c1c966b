"""The PRC stages (approx/prc.py) against Mitsuba's depth-split path tracer, at CI size.

``scenes/cornell.xml`` at 64x64 with 1,500 caches and 16x16 lumitexels, against converged references
of the same bins (``reference.cache.cached_reference``, 1024 spp: rendered once, then read from the cache):

- test01: settings are validated at the door (UserError naming the setting).
- test02: ``indirect1`` (paths of length 3), ``indirect`` (length >= 3) and ``full`` against the reference
  bins; every image finite, coverage complete.
- test03: a BRDF edit re-renders without tracing a ray or compiling a kernel, warm-starts the bounce
  iteration, and moves the image the right way (darker left wall -> less yellow bleeding on the floor).
- test04: determinism: the same seed gives the same image, another seed another placement.
- test05: the stage pictures (lumitexel, preconvolved) and the wrapped renderer's stages.
- test06: an edit re-shades only the lumitexel texels that see the edited object, bit for bit what a full
  re-shade gives, copy on write (an earlier ``material_state`` keeps its maps), and a reset of every
  object comes back to the first maps exactly.
- test07: a warm-started bounce iteration after a small edit lands where a converged one does, measured
  against the edit's own change: in a closed diffuse sphere (closed form) and in the Cornell box (a cold
  solve iterated to 1e-5); the rule of before (1 % of the mean radiance) misses most of a small edit.
- test08: the image after a series of warm edits matches a cold renderer given the same materials.
- test09: with 32x32 lumitexels, the convolution input of the direct maps is updated only where an edit
  changed them, bit for bit the full filter's, copy on write.
- test10: the bounce iteration's maps and next convolution input made straight from the query slots (one
  lane per texel, padded taps) equal the box filter applied to the maps, both as NumPy's dense product and
  bit for bit as :func:`approx.preconvolve.apply_operator`.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.caches import place_poisson
from approx.lumitexel import Lumitexels, slots_to_maps
from approx.paraboloid import paraboloid_grid
from approx.preconvolve import apply_operator, downsample_operator
from approx.prc import PRC_STAGES, PRCRenderer
from approx.scene_data import SceneData
from approx.settings import PRCSettings
from matedit.core.errors import UserError
from matedit.core.metrics import relmse
from reference.cache import cached_reference

from approx.shadowmap import build_shadow_maps

from .conftest import SCENES
from .test_lumitexel import _sphere_scene

RES = (64, 64)
SETTINGS = PRCSettings(caches=1500, lumitexel_size=16, bounce_size=16)
REF_SPP = 1024


@pytest.fixture(scope="module")
def refs():
    return {s: cached_reference(SCENES / "cornell.xml", s, res=RES, spp=REF_SPP, progress=False)
            for s in ("direct", "indirect1", "indirect", "full")}


@pytest.fixture(scope="module")
def renderer():
    reference.use_variant()
    r = PRCRenderer(reference.load_scene(SCENES / "cornell.xml", res=RES), prc=SETTINGS)
    r.cold_start()
    return r


def test01_settings():
    for bad in (dict(caches=3), dict(placement="grid"), dict(lumitexel_size=24), dict(bounce_size=64,
                lumitexel_size=32), dict(weight="box"), dict(tolerance=0.0), dict(max_normal_deg=95.0)):
        with pytest.raises(UserError):
            PRCSettings(**bad).validate()
    assert PRCSettings().validate().caches == 12000


# Measured at 64x64 (reference noise relMSE: indirect1 0.0019, indirect 0.0025, full 0.0012):
#   indirect1 relMSE 0.0102 (mean 2.9 % low), indirect 0.0093 (0.9 % low), full 0.0058 (0.3 % low).
# The reference's own noise is a fifth to a quarter of these at this size; the thresholds leave 1.5x.
# Since the faster Poisson placement of issue #14 (another draw of the same density) indirect1 measures 0.0201;
# over seeds 0-3 the old placement averages 0.0124 (0.0099-0.0156), the new 0.0138 (0.0098-0.0201).
@pytest.mark.slow
@pytest.mark.parametrize("stage, tol", [("indirect1", 0.024), ("indirect", 0.015), ("full", 0.009)])
def test02_against_reference(renderer, refs, stage, tol, save_images):
    out = renderer.render(stage)
    ref = refs[stage]
    save_images(approx=out.image, reference=ref.image)
    assert out.image.shape == ref.image.shape and np.all(np.isfinite(out.image))
    err = relmse(out.image, ref.image)
    assert err < tol, (stage, err, ref.noise_relmse)
    assert abs(out.image.mean() / ref.image.mean() - 1) < 0.045         # measured <= 2.9 %
    assert np.all(out.channels["cache_coverage"][out.channels["coverage"] > 0] > 0)


def test03_edit_is_warm(renderer):
    before = renderer.render("full").image
    floor_rows = slice(52, 64)
    yellow_before = before[floor_rows, :16, 0].mean() - before[floor_rows, :16, 2].mean()
    iterations_cold = renderer.stats()["iterations"]
    try:
        renderer.set_material("left_wall", kd=[0.6, 0.5, 0.06])          # warm-up of the edit path
        renderer.render("full")
        renderer.set_material("left_wall", kd=[0.3, 0.25, 0.03])
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        after = renderer.render("full").image
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        stats = renderer.stats()
    finally:
        renderer.reset_material()
    compiled = [k for k in history if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]
    assert not compiled
    assert stats["converged"] and stats["iterations"] <= iterations_cold   # warm start: measured 5 vs 6
    yellow_after = after[floor_rows, :16, 0].mean() - after[floor_rows, :16, 2].mean()
    assert yellow_after < yellow_before
    assert np.all(np.isfinite(after))


def test04_deterministic():
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(24, 24))
    small = PRCSettings(caches=300, lumitexel_size=8, bounce_size=8, seed=5)
    a = PRCRenderer(scene, prc=small).render("full").image
    b = PRCRenderer(scene, prc=small).render("full").image
    c = PRCRenderer(scene, prc=PRCSettings(caches=300, lumitexel_size=8, bounce_size=8, seed=6)).render("full").image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test05_stage_images(renderer):
    for stage in ("lumitexel", "preconvolved"):
        img = renderer.render(stage).image
        assert img.ndim == 3 and img.shape[2] == 3 and np.all(np.isfinite(img)) and img.max() > 0
    assert set(PRC_STAGES) >= {"indirect1", "indirect", "full"}
    assert renderer.render("direct").image.shape == (64, 64, 3)


def test06_partial_reshade(renderer):
    renderer.render("full")
    lum, materials = renderer.lumitexels(), renderer.scene_data.materials
    first = np.asarray(renderer.lumitexel_state(bounces=False).direct).copy()
    snapshot = renderer.material_state()
    try:
        renderer.set_material("floor", kd=[0.2, 0.3, 0.4])
        partial = np.asarray(renderer.lumitexel_state(bounces=False).direct)
        full = np.asarray(lum.direct(materials))
        assert np.array_equal(partial, full)
        changed = partial != first
        texels = np.asarray(lum.object_texels([materials.index("floor")]))
        m2 = lum.size ** 2
        floats = (2 * (texels // m2) * m2 + texels)[:, None] + m2 * np.arange(3)[None]
        on_floor = np.zeros(first.size, dtype=bool)
        on_floor[floats.reshape(-1)] = True
        assert changed.any() and not changed[~on_floor].any()       # only the floor's texels moved
        assert 0.02 < on_floor.mean() < 0.9                          # measured 0.15
        renderer.set_material("left_wall", kd=[0.3, 0.25, 0.03])
        renderer.set_material("floor", ks=[0.2, 0.2, 0.2], alpha=30.0)
        two = np.asarray(renderer.lumitexel_state(bounces=False).direct)
        assert np.array_equal(two, np.asarray(lum.direct(materials)))
        # Copy on write: the state taken before the edits still holds the maps of then.
        assert np.array_equal(np.asarray(snapshot["state1"].direct), first)
        assert np.array_equal(np.asarray(snapshot["direct_plain"]), first)
    finally:
        renderer.reset_material()
    assert np.array_equal(np.asarray(renderer.lumitexel_state(bounces=False).direct), first)
    renderer.restore_material_state(snapshot)
    assert np.array_equal(np.asarray(renderer.lumitexel_state(bounces=False).direct), first)


def test07_warm_solve_lands_on_converged():
    # A closed diffuse sphere with a point light at its centre: every lumitexel texel sees
    # L = k E0 / (1 - k), E0 = I / (pi r^2) (tests/test_lumitexel.py test01). A small edit of k.
    reference.use_variant()
    k1, k2, r, intensity = 0.6, 0.598, 1.5, 2.0
    sd = SceneData.from_scene(_sphere_scene(k1, r, intensity))
    lum = Lumitexels(sd, place_poisson(sd, 300, seed=0), build_shadow_maps(sd).visibility, size=16, bounce_size=8)
    inside = paraboloid_grid(16).inside.reshape(16, 16)
    e0 = intensity / (math.pi * r * r)
    before = lum.solve(sd.materials, tolerance=1e-3, max_iterations=40)
    sd.materials.set(0, kd=[k2] * 3)
    warm = lum.solve(sd.materials, initial=before.indirect)
    total = lum.atlas(warm)[:, inside].mean()
    exact1, exact2 = k1 * e0 / (1 - k1), k2 * e0 / (1 - k2)
    # The geometric tail is exact in a furnace: measured 5 iterations, 2.5e-05 of the edit's change.
    assert warm.converged and warm.iterations >= 2
    assert abs(total - exact2) / abs(exact2 - exact1) < 0.01            # measured 2.5e-05
    # The rule of before stops after one step here (a change of 0.3 % of the radiance) and misses more
    # half of the edit: what this test guards against.
    one = lum.solve(sd.materials, initial=before.indirect, max_iterations=1)
    assert abs(lum.atlas(one)[:, inside].mean() - exact2) / abs(exact2 - exact1) > 0.3   # measured 0.50


# Error of the warm solve over the edit's change; the rule of before left 0.40 / 0.008 / 0.025 (measured).
@pytest.mark.parametrize("obj, edit, tol", [("floor", dict(kd=[0.21, 0.3, 0.4]), 0.025),        # measured 0.0115
                                            ("left_wall", dict(kd=[0.6, 0.05, 0.05]), 0.02),     # measured 0.0086
                                            ("floor", dict(ks=[0.3, 0.3, 0.3], alpha=60.0), 0.05)])  # 0.027
def test07_warm_solve_cornell(renderer, obj, edit, tol):
    lum, materials = renderer.lumitexels(), renderer.scene_data.materials
    try:
        renderer.render("full")
        before = np.asarray(renderer.lumitexel_state().indirect)
        renderer.set_material(obj, **edit)
        warm = renderer.lumitexel_state()
        converged = np.asarray(lum.solve(materials, tolerance=1e-5, max_iterations=200, extrapolate=False).indirect)
    finally:
        renderer.reset_material()
    err = np.abs(np.asarray(warm.indirect) - converged).mean() / np.abs(converged - before).mean()
    assert warm.converged and err < tol, (warm.iterations, warm.changes, err)


def test08_warm_image_equals_cold(renderer):
    try:
        for edit in (dict(kd=[0.2, 0.3, 0.4]), dict(kd=[0.3, 0.25, 0.2], alpha=60.0), dict(ks=[0.3, 0.3, 0.3])):
            renderer.set_material("floor", **edit)
            renderer.render("full")
        renderer.set_material("left_wall", kd=[0.3, 0.25, 0.03])
        warm = renderer.render("full").image
        current = {name: renderer.scene_data.materials.describe(name) for name in ("floor", "left_wall")}
    finally:
        renderer.reset_material()
    cold = PRCRenderer(reference.load_scene(SCENES / "cornell.xml", res=RES), prc=SETTINGS)
    for name, values in current.items():
        cold.set_material(name, **values)
    err = relmse(warm, cold.render("full").image)
    assert err < 1e-5, err          # measured 4.3e-07 (warm start and tolerance; no other difference)


def test09_partial_direct_input():
    reference.use_variant()
    r = PRCRenderer(reference.load_scene(SCENES / "cornell.xml", res=(32, 32)),
                    prc=PRCSettings(caches=400, lumitexel_size=32, bounce_size=16))
    r.render("full")
    lum, materials = r.lumitexels(), r.scene_data.materials
    assert lum.builder.input_size < lum.size                        # the partial path is the one taken
    first = np.asarray(r.lumitexel_state().direct_input).copy()
    snapshot = r.material_state()
    for obj, edit in (("floor", dict(kd=[0.2, 0.3, 0.4])), ("left_wall", dict(kd=[0.3, 0.2, 0.1])),
                      ("floor", dict(ks=[0.2, 0.2, 0.2], alpha=20.0))):
        r.set_material(obj, **edit)
        got = np.asarray(r.lumitexel_state().direct_input)
        assert lum.__dict__.get("_object_inputs")                   # the partial path ran (its texel lists)
        assert np.array_equal(got, np.asarray(lum.builder.convolution_input(lum.direct(materials), lum.n_caches)))
        assert not np.array_equal(got, first)
    assert np.array_equal(np.asarray(snapshot["state"].direct_input), first)
    r.reset_material()
    assert np.array_equal(np.asarray(r.lumitexel_state().direct_input), first)


def test10_slot_maps_and_input():
    reference.use_variant()
    r = PRCRenderer(reference.load_scene(SCENES / "cornell.xml", res=(32, 32)),
                    prc=PRCSettings(caches=300, lumitexel_size=32, bounce_size=16))
    lum = r.lumitexels()
    sl, m, s_it, C = lum._slots, lum.bounce_size, lum.bounce_builder.input_size, lum.n_caches
    assert s_it < m
    rng = np.random.default_rng(5)
    vals = rng.random((3, sl.n_slots)).astype(np.float32)
    values = mi.Color3f(vals)
    maps = slots_to_maps(values, sl.map_slot, sl.n_slots, m, C)
    # Independent: each texel reads its slot (0 where none), cache-major (3c + k) M^2 + o.
    ms = np.asarray(sl.map_slot, dtype=np.int64).reshape(C, m * m)
    padded = np.concatenate([vals, np.zeros((3, 1), np.float32)], axis=1)
    expect = padded[:, ms].transpose(1, 0, 2).reshape(-1)
    assert np.array_equal(np.asarray(maps), expect)
    x = np.asarray(lum._slots_to_input(values))
    dense = downsample_operator(m, s_it).dense()
    ref = np.einsum("oi,ri->ro", dense, expect.reshape(3 * C, m * m).astype(np.float64)).reshape(-1)
    err = np.abs(x - ref).max() / np.abs(ref).max()
    assert err < 1e-6                                                # measured 8.9e-8 (float32 sums)
    assert np.array_equal(x, np.asarray(apply_operator("down", mi.Float(expect), m, s_it, C)))
