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
"""
from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

import reference
from approx.prc import PRC_STAGES, PRCRenderer
from approx.settings import PRCSettings
from matedit.core.errors import UserError
from matedit.core.metrics import relmse
from reference.cache import cached_reference

from .conftest import SCENES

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
@pytest.mark.slow
@pytest.mark.parametrize("stage, tol", [("indirect1", 0.016), ("indirect", 0.015), ("full", 0.009)])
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
