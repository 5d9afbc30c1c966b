"""The indirect edit (edit/indirect.py): every source that lights the paint, solved together.

- test01: step 1's bounded, regularised least squares (``edit.indirect.spread_change``) against an
  independent solver (``scipy.optimize.lsq_linear`` on the augmented system), with bounds active and
  inactive, in the primal (fewer unknowns than samples) and the dual form (more).
- test02: the hit records' radiance read at a few texels (``edit.records.HitRecordView.radiance``) equals
  the full lumitexel atlas (``approx.lumitexel.Lumitexels.maps``) there.
- test03: the glossy-source paint (scenes/paint/cornell_sphere_floor_reflection_gold.png): the edit over every
  source lowers the approx residual in the paint below the one-source edit's (``source="sphere"``), keeps
  the receiver's BRDF, and gives the glossy sphere a ``ks`` change (96 px, 3,000 caches; slow).
"""
from __future__ import annotations

import warnings
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import reference
from approx.paraboloid import paraboloid_grid
from approx.settings import PRCSettings
from edit.indirect import spread_change

#: The ridge test01 checks the active set at (at the default, smaller one it is not proven to converge on
#: such adversarial problems, where most unknowns end on a bound; see the report of issue 12).
RIDGE = 1e-3
from edit.paint import paint_from_arrays, rasterize_strokes
from edit.session import EditSession
from edit.settings import EditSettings
from matedit.core.color import display
from matedit.core.metrics import delta_e2000

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes/cornell.xml"


def _reference_solve(a, delta, lower, upper, prior):
    """The same problem through scipy: ``|A x - d|^2 + lambda sum x^2 / p`` as one least-squares system."""
    m = a * np.sqrt(prior)[None, :]
    lam = RIDGE * np.einsum("sg,sg->g", m, m).max()
    aug = np.vstack([a, np.diag(np.sqrt(lam / prior))])
    rhs = np.concatenate([delta, np.zeros(a.shape[1])])
    return lsq_linear(aug, rhs, bounds=(lower, upper), method="bvls", tol=1e-14).x


@pytest.mark.parametrize("shape", [(40, 12), (12, 40)])         # primal and dual form
def test01_spread_change_matches_lsq_linear(shape):
    rng = np.random.default_rng(3)
    s, g = shape
    a = rng.uniform(0.0, 1.0, (s, g)) * (rng.uniform(size=(s, g)) < 0.5)
    x_true = rng.normal(0.0, 1.0, g)
    delta = a @ x_true
    prior = rng.uniform(0.1, 1.0, g)
    # Inactive bounds: the ridge solution in closed form (normal equations).
    wide = np.full(g, 1e6)
    x = spread_change(a, delta, -wide, wide, prior=prior, ridge=RIDGE)
    m = a * np.sqrt(prior)[None, :]
    lam = RIDGE * np.einsum("sg,sg->g", m, m).max()
    closed = np.linalg.solve(a.T @ a + lam * np.diag(1.0 / prior), a.T @ delta)
    assert np.abs(x - closed).max() < 1e-8 * max(1.0, np.abs(closed).max())   # measured 5e-13
    # Active bounds: several unknowns end on a bound; same minimiser as scipy's bounded solver.
    lower, upper = np.full(g, -0.8), np.full(g, 0.8)
    x = spread_change(a, delta, lower, upper, prior=prior, ridge=RIDGE)
    ref = _reference_solve(a, delta, lower, upper, prior)
    on_bound = np.sum((np.abs(ref - lower) < 1e-9) | (np.abs(ref - upper) < 1e-9))
    assert 2 <= on_bound <= g - 2                                     # measured 10 of 12, 29 of 40
    assert np.all(x >= lower - 1e-12) and np.all(x <= upper + 1e-12)
    assert np.abs(x - ref).max() < 1e-6                               # measured 2e-15


def test02_record_radiance_equals_atlas():
    reference.use_variant()
    session = EditSession(CORNELL, EditSettings(map_size=16, seed=0), res=(32, 32),
                          prc=PRCSettings(caches=300, lumitexel_size=16, bounce_size=8, seed=0))
    lum = session.renderer.lumitexels()
    state = session.renderer.lumitexel_state()
    grid = paraboloid_grid(lum.size)
    rng = np.random.default_rng(0)
    records = np.sort(rng.choice(lum.n_caches * grid.traced_count, 500, replace=False))
    got = session.records.radiance(records)
    atlas = np.asarray(lum.maps(state), dtype=np.float64).reshape(lum.n_caches, 3, lum.size ** 2)
    cache, t = records // grid.traced_count, records % grid.traced_count
    want = atlas[cache, :, grid.traced[t]]
    assert lum.bounce_size < lum.size                                  # the resampled path is exercised
    assert np.abs(got - want).max() <= 1e-5 * max(1.0, np.abs(want).max())   # measured 1.7e-7 (of 4.1)


@pytest.mark.slow
def test03_glossy_sources_solved_together():
    """A strip of the glossy back wall between the sphere and the box, where it reflects the glossy sphere and
    the glossy floor, painted in the colour it shows when both have a gold ``ks`` (rendered with the
    renderer's own material override, not the editor)."""
    reference.use_variant()
    res = 96
    session = EditSession(CORNELL, EditSettings(seed=0), res=(res, res), prc=PRCSettings(caches=3000, seed=0))
    bw, sphere, floor = (session.names.index(n) for n in ("back_wall", "sphere", "floor"))
    ids = session.object_id_image()
    k = res / 256
    mask, _ = rasterize_strokes([{"points": [[118 * k, 150 * k], [118 * k, 190 * k]], "radius": 5 * k,
                                  "color": "#808080"}], res, res)
    mask &= ids == bw
    before = session.render()
    gold = {sphere: [0.6, 0.3, 0.06], floor: [0.5, 0.25, 0.05]}
    for obj, ks in gold.items():
        session.renderer.set_material(obj, ks=ks)
    target = session.render()
    session.renderer.reset_material()
    srgb = np.zeros((res, res, 3))
    srgb[mask] = display(target[mask])                                 # the reachable reflection, per pixel
    paint = paint_from_arrays(mask, srgb)
    gb_ids = np.asarray(session.gbuffer.points.object_id)
    gb_kd0, gb_ks0 = np.asarray(session.gbuffer.points.kd).copy(), np.asarray(session.gbuffer.points.ks).copy()

    def edit(source):
        session.reset()
        session.render()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = session.apply_paint(paint, mode="indirect", refine=1, source=source)
        return r, float(np.median(delta_e2000(display(r.after[mask]), paint.srgb[mask])))

    one, de_one = edit("sphere")
    assert [e.name for e in one.edits] == ["sphere"] and set(session.maps) == {sphere}
    many, de_many = edit(None)
    names = [e.name for e in many.edits]                                # one edit per source
    assert {"sphere", "floor"} <= set(names)                            # measured: sphere, floor
    de_before = float(np.median(delta_e2000(display(before[mask]), paint.srgb[mask])))
    assert de_many < de_one < de_before                                 # measured 1.06 < 1.52 < 7.0
    # The receiver keeps its BRDF: no map, G-buffer samples untouched.
    assert bw not in session.maps
    on_bw = gb_ids == bw
    assert np.array_equal(np.asarray(session.gbuffer.points.kd)[:, on_bw], gb_kd0[:, on_bw])
    assert np.array_equal(np.asarray(session.gbuffer.points.ks)[:, on_bw], gb_ks0[:, on_bw])
    # The glossy sphere changed its specular lobe (the paint asks for a gold reflection: its blue ks falls).
    sph = next(e for e in many.edits if e.name == "sphere")
    assert sph.option in ("specular", "joint")                      # measured joint, alpha 20
    ks = session.maps[sphere].ks.reshape(-1, 3).mean(axis=0)
    assert ks[2] < 0.6 - 0.1                                            # measured 0.457
