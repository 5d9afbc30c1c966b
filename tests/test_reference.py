"""The reference renderer: the depth-splitting path tracer, progressive rendering, the cache.

What each test establishes:

- test01-03: ``depthsplit`` exists, refuses what it cannot render, and its bins add up.
- test04-05: its bins equal Mitsuba's built-in ``path`` at ``max_depth`` 2, 3 and -1, within the noise of
  both, on a small Cornell box (with a point and a spot light) and on ``scenes/cornell.xml``.
- test06-07: known answers (a point light at the centre of a closed diffuse sphere), and the noise
  estimate from the halves against the actual error.
- test08-11: determinism, the time budget, the noise target, kernel reuse across passes, settings checks.
- test12: media scenes go to ``volpath`` (depth differences that replay the same paths).
- test13: the on-disk cache; test14: where it lives (checkout, user cache folder, $MATEDIT_CACHE) and --clear.

Monte Carlo comparisons use block means (8x8 pixels) and a z-score against the *measured* variance of
both estimates (from independent halves), so tolerances follow from the noise instead of being guessed.
"""
from __future__ import annotations

import math
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from matedit.core.errors import UserError
from matedit.core.metrics import relmse
from reference.render import (ReferenceSettings, noise_relmse, pass_seed, render_reference,
                              render_reference_stages)

ROOT = Path(__file__).resolve().parents[1]
CORNELL_XML = ROOT / "scenes" / "cornell.xml"


def T():
    """An identity ScalarTransform4f (looked up at call time: the variant is set by a fixture)."""
    return mi.ScalarTransform4f()


# --- scenes --------------------------------------------------------------------------------------------
def phong(kd, ks=0.0, alpha=10.0):
    return {"type": "phong", "kd": {"type": "rgb", "value": kd}, "ks": {"type": "rgb", "value": ks},
            "alpha": alpha}


def sensor(origin, target, res, fov=40.0):
    return {"type": "perspective", "fov": fov,
            "to_world": T().look_at(origin=origin, target=target, up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def cornell_scene(res=32):
    """Box [-1, 1]^3 open towards the camera; glossy back wall and sphere; a point and a spot light."""
    def wall(to_world, bsdf):
        return {"type": "rectangle", "to_world": to_world, "bsdf": bsdf}
    return mi.load_dict({
        "type": "scene",
        "floor": wall(T().translate([0, -1, 0]).rotate([1, 0, 0], -90), phong(0.5, 0.3, 40.0)),
        "ceiling": wall(T().translate([0, 1, 0]).rotate([1, 0, 0], 90), phong(0.7)),
        "back": wall(T().translate([0, 0, -1]), phong(0.4, 0.4, 20.0)),
        "left": wall(T().translate([-1, 0, 0]).rotate([0, 1, 0], 90), phong([0.7, 0.15, 0.1])),
        "right": wall(T().translate([1, 0, 0]).rotate([0, 1, 0], -90), phong([0.1, 0.6, 0.15])),
        "box": {"type": "cube", "to_world": T().translate([0.35, -0.6, -0.3]).rotate([0, 1, 0], 25).scale(0.3),
                "bsdf": phong(0.6)},
        "ball": {"type": "sphere", "center": [-0.4, -0.68, 0.2], "radius": 0.32, "bsdf": phong(0.2, 0.6, 80.0)},
        "light": {"type": "point", "position": [0.0, 0.8, 0.1], "intensity": {"type": "rgb", "value": 2.0}},
        "spot": {"type": "spot", "cutoff_angle": 25.0, "intensity": {"type": "rgb", "value": [3.0, 2.5, 2.0]},
                 "to_world": T().look_at(origin=[-0.8, 0.8, 0.8], target=[0.3, -1.0, -0.3], up=[0, 1, 0])},
        "sensor": sensor([0, 0, 3.8], [0, 0, 0], res),
    }, optimize=False)


def sphere_scene(k=0.5, r=1.0, I=1.0, res=32):
    """A point light of intensity I at the centre of a closed diffuse Phong sphere; the camera inside."""
    return mi.load_dict({
        "type": "scene",
        "sphere": {"type": "sphere", "radius": r, "bsdf": phong(k)},
        "light": {"type": "point", "position": [0.0, 0.0, 0.0], "intensity": {"type": "rgb", "value": I}},
        "sensor": sensor([0, 0, 0], [0, 0, -1], res, fov=90.0),
    }, optimize=False)


def media_scene(res=16):
    """A translucent ball (null boundary, homogeneous interior) on a floor, lit by a point light."""
    return mi.load_dict({
        "type": "scene",
        "floor": {"type": "rectangle", "to_world": T().translate([0, -0.5, 0]).rotate([1, 0, 0], -90).scale(3),
                  "bsdf": phong(0.6)},
        "back": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(3), "bsdf": phong(0.5)},
        "ball": {"type": "sphere", "radius": 0.5, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": [0.5, 0.75, 1.0]},
                              "albedo": {"type": "rgb", "value": [0.9, 0.8, 0.7]}, "scale": 6.0}},
        "light": {"type": "point", "position": [0.5, 2.0, 1.0], "intensity": {"type": "rgb", "value": 10.0}},
        "sensor": sensor([0, 0.5, 4], [0, 0, 0], res),
    }, optimize=False)


# --- statistics helpers --------------------------------------------------------------------------------
def pixel_variance(a, b, na, nb):
    """Per-pixel variance of the combined mean of two independent halves (see noise_relmse)."""
    return (np.asarray(a, np.float64) - b) ** 2 * (na * nb / (na + nb) ** 2)


def block_means(x, block):
    h, w = x.shape[:2]
    return x.reshape(h // block, block, w // block, block, -1).mean(axis=(1, 3))


def max_block_z(img1, var1, img2, var2, block=8):
    """Largest |z| over 8x8 block means and channels of the difference of two independent estimates."""
    m1, m2 = block_means(img1, block), block_means(img2, block)
    # Variance of a block mean = sum of pixel variances / n^2 (pixels are independent).
    v = (block_means(var1, block) + block_means(var2, block)) / block ** 2
    floor = (1e-5 * np.maximum(np.abs(m1), np.abs(m2))) ** 2 + 1e-14  # float rounding of noise-free blocks
    return float(np.max(np.abs(m1 - m2) / np.sqrt(v + floor)))


def mitsuba_path(scene, max_depth, spp, seed=17):
    """Mitsuba's built-in path tracer as two independent halves: (image, per-pixel variance)."""
    integrator = mi.load_dict({"type": "path", "max_depth": max_depth})
    a, b = (np.array(mi.render(scene, integrator=integrator, spp=spp // 2, seed=s), np.float64)[..., :3]
            for s in (seed, seed + 1))
    return (a + b) / 2, pixel_variance(a, b, 1, 1)


def check_clean(result):
    """Every result: no NaN/Inf met, no kernel recompiled after the first pass."""
    assert result.nonfinite == 0
    assert np.all(np.isfinite(result.image))
    assert result.timings["warm_compiles"] == 0, result.timings


def variance_of(result):
    return pixel_variance(result.half_a, result.half_b, *result.half_spp)


# --- tests ---------------------------------------------------------------------------------------------
def test01_create():
    integrator = mi.load_dict({"type": "depthsplit", "max_depth": 3, "rr_depth": 2})
    assert "max_depth = 3" in str(integrator) and "rr_depth = 2" in str(integrator)
    assert integrator.aov_names() == [f"{b}.{c}" for b in ("direct", "indirect1", "indirect") for c in "RGB"]
    with pytest.raises(Exception, match="rr_depth"):
        mi.load_dict({"type": "depthsplit", "rr_depth": 0})


def test02_refuses_what_it_cannot_render():
    """Media scenes raise in depthsplit; translucent on a surface scene is a UserError."""
    with pytest.raises(Exception, match="medium"):
        mi.load_dict({"type": "depthsplit"}).render(media_scene(), spp=1)
    with pytest.raises(UserError, match="no translucent object"):
        render_reference(cornell_scene(16), "translucent", ReferenceSettings(spp=2), progress=False)
    with pytest.raises(UserError, match="no reference for this stage"):
        render_reference(cornell_scene(16), "gbuffer", ReferenceSettings(spp=2), progress=False)


def test03_bins_add_up():
    """full == direct + indirect exactly (same samples); indirect1 <= indirect."""
    r = render_reference_stages(cornell_scene(32), ["direct", "indirect1", "indirect", "full"],
                                ReferenceSettings(spp=32, pass_spp=16), progress=False)
    for res in r.values():
        check_clean(res)
    np.testing.assert_allclose(r["full"].image, r["direct"].image + r["indirect"].image, rtol=1e-5, atol=1e-6)
    assert np.all(r["indirect1"].image <= r["indirect"].image + 1e-6)
    assert r["full"].method == "depthsplit" and r["full"].spp == 32 and r["full"].half_spp == (16, 16)


def _check_against_path(scene, spp, save_images):
    r = render_reference_stages(scene, ["direct", "indirect1", "full"], ReferenceSettings(spp=spp, pass_spp=64),
                                progress=False)
    for res in r.values():
        check_clean(res)
    d, d1, full = r["direct"], r["indirect1"], r["full"]
    z = {}
    p2, v2 = mitsuba_path(scene, 2, spp)
    z["direct vs path(2)"] = max_block_z(d.image, variance_of(d), p2, v2)
    p3, v3 = mitsuba_path(scene, 3, spp)
    # direct and indirect1 share samples: the variance of their sum from the sums of the halves.
    var_sum = pixel_variance(d.half_a + d1.half_a, d.half_b + d1.half_b, *d.half_spp)
    z["direct+indirect1 vs path(3)"] = max_block_z(d.image + d1.image, var_sum, p3, v3)
    pinf, vinf = mitsuba_path(scene, -1, spp)
    z["full vs path(-1)"] = max_block_z(full.image, variance_of(full), pinf, vinf)
    # 48 block-channel z-scores each, with variances from 128 pixel pairs: |z| > 5 means a real bias.
    if max(z.values()) >= 5.0:
        save_images(direct=d.image, path2=p2, direct_indirect1=d.image + d1.image, path3=p3, full=full.image,
                    path_inf=pinf)
        pytest.fail(f"depthsplit differs from Mitsuba's path: {z}")
    # And the whole image (mean over pixels) within 1% (a much coarser bias check, also catches scale).
    assert full.image.mean() == pytest.approx(pinf.mean(), rel=0.01)
    return z


@pytest.mark.slow
def test04_matches_mitsuba_path_cornell_dict(save_images):
    """direct = path(2), direct + indirect1 = path(3), full = path(-1) on a 32x32 Cornell box."""
    # Measured (512 spp): max |z| 2.0 (direct), 2.4 (direct + indirect1), 2.3 (full).
    _check_against_path(cornell_scene(32), 512, save_images)


@pytest.mark.slow
@pytest.mark.skipif(not CORNELL_XML.exists(), reason="scenes/cornell.xml not written yet")
def test05_matches_mitsuba_path_cornell_xml(save_images):
    """The same on the project's Cornell box (scenes/cornell.xml) at 32x32."""
    import reference
    scene = reference.load_scene(CORNELL_XML, res=(32, 32))
    _check_against_path(scene, 512, save_images)


def test06_sphere_known_answers():
    """A point light of intensity I at the centre of a closed diffuse Phong sphere of radius r (kd = k):
    direct radiance k I / (pi r^2) everywhere; one extra bounce multiplies it by (1 + k); all bounces by
    1 / (1 - k). The reference matches each within its noise (4 sigma of the image mean)."""
    k, r, I = 0.5, 1.5, 2.0
    res = render_reference_stages(sphere_scene(k, r, I), ["direct", "indirect1", "indirect", "full"],
                                  ReferenceSettings(spp=64, pass_spp=16), progress=False)
    L1 = k * I / (math.pi * r ** 2)
    expected = {"direct": L1, "indirect1": k * L1, "indirect": L1 * k / (1 - k), "full": L1 / (1 - k)}
    for stage, value in expected.items():
        res_s = res[stage]
        check_clean(res_s)
        mean = res_s.image.mean(axis=(0, 1))
        sigma = np.sqrt(variance_of(res_s).sum(axis=(0, 1))) / (res_s.image.shape[0] * res_s.image.shape[1])
        # Uniform irradiance and a cosine-sampled Lambertian make every bounce deterministic (beta = k):
        # only Russian roulette (depth >= 5) adds noise, so direct/indirect1 are exact to float rounding.
        # Measured (64 spp): direct 0.1414709 (expected 0.1414711), indirect1 0.0707354 (0.0707355),
        # indirect 0.141620 (0.141471, sigma 2.4e-4), full 0.283091 (0.282942, sigma 2.4e-4).
        assert np.all(np.abs(mean - value) < 4 * sigma + 2e-5 * value), (stage, mean, value, sigma)
    # direct + indirect1 = (1 + k) direct, as the issue states it.
    np.testing.assert_allclose((res["direct"].image + res["indirect1"].image).mean(), (1 + k) * L1, rtol=2e-5)


@pytest.mark.slow
def test07_noise_estimate_matches_actual_error():
    """The noise relMSE from the halves agrees with the actual relMSE against the closed form (factor 2).

    rr_depth = 1 makes Russian roulette act from the first bounce, so the sphere's full image is noisy
    (its expectation is unchanged: L1 / (1 - k)).
    """
    k, r, I = 0.5, 1.0, 1.0
    scene = sphere_scene(k, r, I, res=32)
    expect = np.full((32, 32, 3), k * I / (math.pi * r ** 2) / (1 - k), np.float32)
    ratios = []
    for spp in (8, 32):
        res = render_reference(scene, "full", ReferenceSettings(spp=spp, pass_spp=4, rr_depth=1), progress=False)
        check_clean(res)
        actual = relmse(res.image, expect)
        ratios.append(res.noise_relmse / actual)
        assert 0.5 < res.noise_relmse / actual < 2.0, (spp, res.noise_relmse, actual)
    # Measured ratios 0.80 and 0.90 (8 and 32 spp; actual relMSE 5.9e-2 and 1.4e-2): the estimate runs a
    # little low on Russian roulette's heavy-tailed samples, well within the factor 2.
    # Also the exact identity behind it: equal halves -> relMSE(a, b) / 4 (with the image as reference).
    a, b = res.half_a, res.half_b
    assert noise_relmse(a, b, res.image) == pytest.approx(
        np.mean((a.astype(np.float64) - b) ** 2 / 4 / (res.image.astype(np.float64) ** 2 + 0.01)))


def test08_deterministic():
    """Same seed -> identical image; another seed -> a different one; passes get distinct seeds."""
    scene = cornell_scene(16)
    s = ReferenceSettings(spp=16, pass_spp=4)
    a = render_reference(scene, "full", s, progress=False).image
    b = render_reference(scene, "full", s, progress=False).image
    c = render_reference(scene, "full", ReferenceSettings(spp=16, pass_spp=4, seed=1), progress=False).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and np.abs(a - c).max() > 1e-3
    seeds = {pass_seed(seed, i) for seed in range(3) for i in range(100)}
    assert len(seeds) == 300


def test09_time_budget_stops_early(monkeypatch):
    """The budget stops the render before a pass that would overrun it. The renderer's clock is replaced
    by one that advances 0.1 s per reading, so the test checks the rule, not this machine's speed."""
    import types

    from reference import render as render_module

    clock = {"t": 0.0}

    def perf_counter():
        clock["t"] += 0.1
        return clock["t"]

    monkeypatch.setattr(render_module, "time", types.SimpleNamespace(perf_counter=perf_counter))
    scene = cornell_scene(32)
    budget = 2.0
    res = render_reference(scene, "full", ReferenceSettings(spp=1_000_000, pass_spp=4, time_budget_s=budget),
                           progress=False)
    check_clean(res)
    assert 8 <= res.spp < 1_000_000 and res.passes >= 3
    # Each pass reads the clock as 0.1 s long; the loop stops once one more pass would pass the budget.
    assert res.timings["warm_pass_s"] == pytest.approx(0.1)
    assert budget - 0.3 < res.timings["total_s"] <= budget + 0.1 + 1e-9, res.timings
    assert res.half_spp[0] + res.half_spp[1] == res.spp


def test10_noise_target_and_timings():
    """target_noise_relmse stops once the estimate is below it; timings are filled in."""
    scene = cornell_scene(16)
    res = render_reference(scene, "full", ReferenceSettings(spp=4096, pass_spp=32, target_noise_relmse=5e-3),
                           progress=False)
    check_clean(res)
    # Measured: stops at ~450 spp (noise 5.0e-3).
    assert res.spp < 4096 and res.noise_relmse < 5e-3 and res.half_spp[0] == res.half_spp[1]
    t = res.timings
    assert t["first_pass_s"] > 0 and t["warm_pass_s"] > 0 and t["total_s"] >= t["first_pass_s"]
    assert t["samples_per_s"] == pytest.approx(16 * 16 * 32 / t["warm_pass_s"])
    assert res.settings["spp"] == 4096 and res.settings["integrator_version"]


def test11_settings_are_checked():
    scene = cornell_scene(16)
    for bad in (dict(spp=1), dict(pass_spp=0), dict(max_depth=1), dict(rr_depth=0), dict(time_budget_s=0)):
        with pytest.raises(UserError):
            render_reference(scene, "full", ReferenceSettings(**bad), progress=False)
    # An uneven last pass: 40 = 16 + 16 + 8 -> halves of 24 and 16 spp, weighed correctly.
    res = render_reference(scene, "direct", ReferenceSettings(spp=40, pass_spp=16), progress=False)
    assert res.spp == 40 and res.half_spp == (24, 16)
    np.testing.assert_allclose(res.image, (24 * res.half_a + 16 * res.half_b) / 40, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test12_media_scenes_use_volpath():
    """On a media scene every stage comes from volpath; the deeper render replays the shallower one."""
    scene = media_scene(16)
    r = render_reference_stages(scene, ["direct", "indirect1", "indirect", "full", "translucent"],
                                ReferenceSettings(spp=16, pass_spp=8), progress=False)
    for res in r.values():
        check_clean(res)
        assert res.method == "volpath"
    np.testing.assert_array_equal(r["full"].image, r["translucent"].image)
    np.testing.assert_allclose(r["full"].image, r["direct"].image + r["indirect"].image, rtol=1e-5, atol=1e-6)
    # Same seed at max_depth 2, 3, -1: the differences hold the deeper paths only, so they are >= 0.
    assert r["indirect1"].image.min() >= -1e-6 and r["indirect"].image.min() >= -1e-6
    # direct equals a plain volpath(max_depth=2) render of the same passes' seeds.
    v2 = mi.load_dict({"type": "volpath", "max_depth": 2})
    passes = [np.array(v2.render(scene, seed=pass_seed(0, i), spp=8))[..., :3] for i in range(2)]
    np.testing.assert_allclose(r["direct"].image, np.mean(passes, axis=0), rtol=1e-5, atol=1e-6)


# --- the cache -----------------------------------------------------------------------------------------
CACHE_SCENE = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="point"><point name="position" x="0" y="0" z="2"/><rgb name="intensity" value="INTENSITY"/></emitter>
    <shape type="rectangle" id="floor"><bsdf type="phong"><rgb name="kd" value="0.5"/>
        <rgb name="ks" value="0.2"/><float name="alpha" value="20"/></bsdf></shape>
</scene>
"""


def test13_cache(tmp_path, monkeypatch):
    """Miss -> render and store all depth-split stages; hit -> identical arrays without rendering;
    a changed scene misses; regenerate re-renders; no temporary files are left behind."""
    from reference import cache

    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene_path = tmp_path / "scene.xml"
    scene_path.write_text(CACHE_SCENE.replace("INTENSITY", "5"))
    calls = []
    real = cache.render_reference_stages
    monkeypatch.setattr(cache, "render_reference_stages",
                        lambda *a, **k: calls.append(a[1]) or real(*a, **k))

    first = cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, progress=False)
    assert calls == [["direct", "indirect1", "indirect", "full"]]
    files = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(files) == 8 and not any(".tmp" in f for f in files)
    again = cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, progress=False)
    full = cache.cached_reference(scene_path, "full", res=(16, 16), spp=8, progress=False)
    assert len(calls) == 1
    np.testing.assert_array_equal(first.image, again.image)
    np.testing.assert_array_equal(first.half_b, again.half_b)
    assert again.spp == 8 and again.half_spp == (4, 4) and again.noise_relmse == first.noise_relmse
    assert full.image.shape == (16, 16, 3)

    cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, seed=1, progress=False)
    cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, regenerate=True, progress=False)
    assert len(calls) == 3
    scene_path.write_text(CACHE_SCENE.replace("INTENSITY", "6"))  # edited scene: new content hash
    brighter = cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, progress=False)
    assert len(calls) == 4
    np.testing.assert_allclose(brighter.image, first.image * 6 / 5, rtol=1e-4, atol=1e-6)
    with pytest.raises(UserError):
        cache.cached_reference(scene_path, "direct", res=(16, 16), spp=8, progress=False,
                               settings=ReferenceSettings(time_budget_s=1.0))


def test14_cache_folder_and_clear(tmp_path, monkeypatch, capsys):
    """The cache lives in the checkout for a source tree, in the user's cache folder for an installed
    package (never inside site-packages), or in $MATEDIT_CACHE; ``--clear`` removes every entry."""
    from reference import cache

    monkeypatch.delenv("MATEDIT_CACHE", raising=False)
    assert cache.cache_dir() == cache._REPO_ROOT / ".cache" / "references"          # this checkout
    monkeypatch.setattr(cache, "_REPO_ROOT", tmp_path / "site-packages")            # as installed
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "matedit" / "references"

    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene_path = tmp_path / "scene.xml"
    scene_path.write_text(CACHE_SCENE.replace("INTENSITY", "5"))
    cache.cached_reference(scene_path, "direct", res=(8, 8), spp=4, progress=False)
    assert len(list((tmp_path / "cache").glob("*.json"))) == 4
    assert cache.main(["--clear"]) == 0
    assert "removed 4 cached references" in capsys.readouterr().out
    assert not list((tmp_path / "cache").iterdir())
    assert cache.main(["--where"]) == 0 and str(tmp_path / "cache") in capsys.readouterr().out
