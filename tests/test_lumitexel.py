"""Lumitexels (approx/lumitexel.py): hit records, re-shading and the bounce iteration, against ground truth.

- test01: a point light at the centre of a closed diffuse sphere (kd = k, radius r, intensity I): every
  texel sees the sphere with radiance k I / (pi r^2) after one bounce and k I / (pi r^2) / (1 - k) after
  iteration (the geometric series of a furnace). Caches face the light (inwards), not the shape's normal.
- test02: Cornell box lumitexels against Monte Carlo radiance (Mitsuba, reference/radiance.py): along the
  very rays the texels trace (the direct term texel by texel), and averaged over each texel's footprint
  (the caches' irradiance, direct and iterated).
- test03: a BRDF change re-shades the hit records: no ray traced (same records), no kernel compiled, and
  the direct term is linear in kd where ks = 0.
- test04: deterministic from the seed.
- test05: the iteration's changes decrease geometrically and it stops below the tolerance.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.caches import place_poisson
from approx.lumitexel import LumitexelState, Lumitexels, maps_to_numpy, trace_hit_records
from approx.paraboloid import paraboloid_grid
from approx.scene_data import SceneData
from approx.shadowmap import build_shadow_maps
from reference.radiance import radiance_along_rays

from .conftest import SCENES


def _compiled(history):
    return [k for k in history if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit")]


def _sphere_scene(k, r, intensity):
    def T():
        return mi.ScalarTransform4f()
    return mi.load_dict({
        "type": "scene",
        "sphere": {"type": "sphere", "radius": r,
                   "bsdf": {"type": "phong", "kd": {"type": "rgb", "value": k}, "ks": {"type": "rgb", "value": 0.0},
                            "alpha": 10.0}},
        "light": {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": {"type": "rgb", "value": intensity}},
        "sensor": {"type": "perspective", "fov": 90.0, "to_world": T().look_at(origin=[0, 0, 0], target=[0, 0, -1],
                                                                               up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
    }, optimize=False)


def test01_furnace_sphere():
    k, r, intensity = 0.6, 1.5, 2.0
    sd = SceneData.from_scene(_sphere_scene(k, r, intensity))
    caches = place_poisson(sd, 300, seed=0)
    # Oriented towards the light at the centre: the inside of the sphere.
    assert np.all(np.einsum("ij,ij->i", caches.normals, -caches.positions) > 0)
    atlas = build_shadow_maps(sd)
    lum = Lumitexels(sd, caches, atlas.visibility, size=16, bounce_size=8)
    assert bool(dr.all(lum.records.points.valid))                  # every texel hits the sphere
    expected1 = k * intensity / (math.pi * r * r)
    d = maps_to_numpy(lum.direct(sd.materials), 16, caches.count)
    inside = paraboloid_grid(16).inside.reshape(16, 16)
    rel = np.abs(d[:, inside] / expected1 - 1)
    assert rel.max() < 1e-4                                          # measured 8e-7 (float32)
    state = lum.solve(sd.materials, tolerance=1e-3, max_iterations=40)
    assert state.converged
    full = lum.atlas(state)[:, inside]
    expected = expected1 / (1 - k)
    # Measured 0.999999 of the closed form everywhere, after 12 iterations and the geometric tail; without
    # the tail 0.9987 (a change of 1e-3 leaves k/(1-k) of it), without the normalised cosine level 0.989.
    ratio = full / expected
    assert abs(ratio.mean() - 1) < 1e-3
    assert np.abs(ratio - 1).max() < 2e-3
    plain = lum.solve(sd.materials, tolerance=1e-3, max_iterations=40, extrapolate=False)
    assert abs(lum.atlas(plain)[:, inside].mean() / expected - (1 - 1.5 * plain.changes[-1])) < 1e-3


@pytest.fixture(scope="module")
def cornell():
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(32, 32))
    sd = SceneData.from_scene(scene)
    caches = place_poisson(sd, 500, seed=0)
    atlas = build_shadow_maps(sd)
    lum = Lumitexels(sd, caches, atlas.visibility, size=16, bounce_size=16)
    state = lum.solve(sd.materials)
    return scene, sd, caches, lum, state


def _texel_rays(caches, sel, size, sub=4, centre=False):
    """Rays through ``sub x sub`` stratified points of every texel of the selected caches, with their
    solid-angle weights (0 outside the disk): Monte Carlo over each texel's footprint, what a texel means.
    ``centre=True``: the one ray each texel traces (its mean direction)."""
    g = paraboloid_grid(size)
    if centre:
        dl = g.direction[g.traced]
        s, t, nn = caches.frames_numpy()
        origins, dirs = [], []
        for c in sel:
            dirs.append(dl[:, :1] * s[c] + dl[:, 1:2] * t[c] + dl[:, 2:3] * nn[c])
            eps = 1e-4 * (1 + np.abs(caches.positions[c]).max())
            origins.append(np.repeat((caches.positions[c] + eps * nn[c])[None], len(dl), axis=0))
        return np.concatenate(origins), np.concatenate(dirs), None
    n = size
    j, i = np.divmod(g.traced, n)
    off = (np.arange(sub) + 0.5) / sub
    ou, ov = np.meshgrid(off, off)
    u = -1 + 2 * (i[:, None] + ou.reshape(1, -1)) / n                    # (T, sub^2)
    v = -1 + 2 * (j[:, None] + ov.reshape(1, -1)) / n
    r2 = u * u + v * v
    w = np.where(r2 <= 1, 4 / (1 + r2) ** 2, 0.0)
    from approx.paraboloid import map_to_direction
    dl = map_to_direction(u, v)                                          # (T, sub^2, 3)
    s, t, nn = caches.frames_numpy()
    origins, dirs = [], []
    for c in sel:
        dirs.append((dl[..., :1] * s[c] + dl[..., 1:2] * t[c] + dl[..., 2:3] * nn[c]).reshape(-1, 3))
        eps = 1e-4 * (1 + np.abs(caches.positions[c]).max())
        origins.append(np.repeat((caches.positions[c] + eps * nn[c])[None], dirs[-1].shape[0], axis=0))
    return np.concatenate(origins), np.concatenate(dirs), w


def _texel_means(values, w, n_sel):
    """Solid-angle-weighted means over each texel's points: (n_sel * T, 3)."""
    T, k = w.shape
    v = values.reshape(n_sel, T, k, 3)
    return ((v * w[None, :, :, None]).sum(axis=2) / np.maximum(w.sum(axis=1), 1e-30)[None, :, None]).reshape(-1, 3)


@pytest.mark.slow
def test02_cornell_against_monte_carlo(cornell):
    scene, sd, caches, lum, state = cornell
    g = paraboloid_grid(16)
    T = g.traced_count
    sel = np.arange(0, caches.count, caches.count // 12)[:12]
    w = np.tile(g.solid_angle[g.traced], len(sel))[:, None]
    direct = maps_to_numpy(state.direct, 16, caches.count).reshape(caches.count, -1, 3)[sel][:, g.traced]
    total = lum.atlas(state).reshape(caches.count, -1, 3)[sel][:, g.traced]
    direct, total = direct.reshape(-1, 3), total.reshape(-1, 3)

    # (a) The ray each texel traces, 256 paths: the direct term is the hit point's shadow-mapped direct
    # light. On hits with a diffuse BRDF (ks = 0: no footprint widening) measured 97 % of texels within 4
    # standard errors + 1e-3 of the mean (the rest on shadow edges, where PCF softens).
    o, d, _ = _texel_rays(caches, sel, 16, sub=1, centre=True)
    mc = radiance_along_rays(scene, o, d, spp=256, seed=1)
    ks = np.asarray(sd.materials.resolve(lum.records.points)[1])[1].reshape(caches.count, T)[sel].reshape(-1)
    diffuse_hit = (ks == 0) & np.asarray(lum.records.points.valid).reshape(caches.count, T)[sel].reshape(-1)
    close = np.abs(direct - mc.direct) <= 4 * mc.direct_se + 1e-3 * mc.direct.mean()
    assert close[diffuse_hit].mean() > 0.93

    # (b) Each texel's mean radiance over its footprint (4x4 directions x 16 paths). One ray per texel
    # aliases where light changes within a texel (the ceiling's hot spot 0.3 m above the light, shadow
    # edges): measured per-cache irradiance of the direct term 0.82-1.12 of the truth, but 0.993 over all
    # twelve caches; of the iterated lumitexels 0.94-1.06, 1.002 over all.
    o, d, wt = _texel_rays(caches, sel, 16, sub=4)
    mc = radiance_along_rays(scene, o, d, spp=16, seed=2)
    mc_direct = _texel_means(mc.direct, wt, len(sel))
    mc_total = _texel_means(mc.total, wt, len(sel))
    e_a = (direct * w).reshape(len(sel), -1, 3).sum(axis=1)
    e_m = (mc_direct * w).reshape(len(sel), -1, 3).sum(axis=1)
    lit = e_m > 1e-3
    # Worst cache since the placement of issue #14: 0.34 off, a cache under the hot spot (was 0.18).
    assert np.all(np.abs(e_a[lit] / e_m[lit] - 1) < 0.4), np.abs(e_a[lit] / e_m[lit] - 1).max()
    assert abs(e_a[lit].sum() / e_m[lit].sum() - 1) < 0.02
    E_a = (total * w).reshape(len(sel), -1, 3).sum(axis=1)
    E_m = (mc_total * w).reshape(len(sel), -1, 3).sum(axis=1)
    lit = E_m > 1e-3
    assert np.all(np.abs(E_a[lit] / E_m[lit] - 1) < 0.25)   # worst 0.19 since issue #14's placement (0.06 before)
    assert abs(E_a[lit].sum() / E_m[lit].sum() - 1) < 0.02
    # Texel by texel, relative to each cache's mean radiance: measured rms 0.42 (aliasing, as above).
    mean = E_m / (2 * np.pi)
    rel = (total - mc_total).reshape(len(sel), -1, 3) / np.maximum(mean[:, None, :], 1e-3)
    assert np.sqrt(np.mean(rel ** 2)) < 0.6


def test03_reshade_without_tracing(cornell):
    scene, sd, caches, lum, state = cornell
    records = lum.records
    before = maps_to_numpy(lum.direct(sd.materials), 16, caches.count)
    left = sd.object_index("left_wall")                             # ks = 0: direct is linear in kd
    kd0 = np.array(sd.materials.describe(left)["kd"])
    try:
        sd.materials.set(left, kd=kd0 * 0.5)
        lum.direct(sd.materials)                                     # warm-up of any new table upload
        sd.materials.set(left, kd=kd0 * 0.25)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        after = maps_to_numpy(lum.direct(sd.materials), 16, caches.count)
        state2 = lum.solve(sd.materials, initial=state.indirect)
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    finally:
        sd.materials.reset()
    assert lum.records is records
    assert not _compiled(history), [k.get("operation_count") for k in _compiled(history)]
    on_left = np.asarray(records.points.object_id) == left
    grid = paraboloid_grid(16)
    mask = np.zeros((caches.count, grid.traced_count), dtype=bool)
    mask.reshape(-1)[:] = on_left
    sq_before = before.reshape(caches.count, -1, 3)[:, grid.traced]
    sq_after = after.reshape(caches.count, -1, 3)[:, grid.traced]
    np.testing.assert_allclose(sq_after[mask], 0.25 * sq_before[mask], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(sq_after[~mask], sq_before[~mask], rtol=1e-6, atol=1e-7)
    assert state2.converged and np.all(np.isfinite(np.asarray(state2.indirect)))


def test04_deterministic():
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(16, 16))
    sd = SceneData.from_scene(scene)
    a = place_poisson(sd, 200, seed=3)
    b = place_poisson(sd, 200, seed=3)
    c = place_poisson(sd, 200, seed=4)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.radii, b.radii)
    assert not np.array_equal(a.positions, c.positions)
    ra, rb = trace_hit_records(sd, a, 8), trace_hit_records(sd, b, 8)
    assert np.array_equal(np.asarray(ra.points.p), np.asarray(rb.points.p))


def test05_iteration(cornell):
    scene, sd, caches, lum, state = cornell
    ch = np.array(state.changes)
    assert state.converged and ch[-1] < 0.01 and len(ch) >= 3
    # The Cornell box reflects about half the light per bounce: measured ratios 0.40-0.49.
    ratios = ch[1:] / ch[:-1]
    assert np.all(ratios < 0.7) and np.all(ratios > 0.2)
    one = lum.solve(sd.materials, max_iterations=1)
    assert one.iterations == 1 and not one.converged
    zero = lum.solve(sd.materials, max_iterations=0)
    assert float(dr.max(dr.abs(zero.indirect))[0]) == 0.0
    assert isinstance(zero, LumitexelState)


def test_refresh_records_after_in_place_writes():
    """A per-record BRDF written into the bounce records reaches the iteration after ``refresh_records``."""
    import approx.prc as prc_mod
    reference.use_variant()
    scene = reference.load_scene(SCENES / "cornell.xml", res=(16, 16))
    r = prc_mod.PRCRenderer(scene, prc=prc_mod.PRCSettings(caches=200, lumitexel_size=16, bounce_size=8))
    r.cold_start()
    lum = r.lumitexels()
    before = np.asarray(lum.indirect_at_hits(lum.pyramid(r.lumitexel_state(), include_raw=False),
                                             r.scene_data.materials))
    pts = lum.bounce_records.points
    width = dr.width(pts.p)
    pts.kd = dr.zeros(mi.Color3f, width)                      # every record black (diffuse)
    pts.ks = dr.zeros(mi.Color3f, width)
    lum.refresh_records()
    r.scene_data.materials.reset()                            # no table overrides: the records' own values
    after = np.asarray(lum.indirect_at_hits(lum.pyramid(r.lumitexel_state(), include_raw=False),
                                            r.scene_data.materials))
    assert before.max() > 0.0 and np.abs(after).max() == 0.0
    # Partial refresh: the slots of some records only.
    grid_T = dr.width(pts.p) // lum.n_caches
    recs = np.arange(0, 3 * grid_T)
    slots = lum.slots_of_records(recs)
    assert 0 < dr.width(slots) <= recs.size
