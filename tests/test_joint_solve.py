"""Option C of the direct solve (``kd`` and ``ks`` changed together, :func:`edit.solve.joint_solve`).

- test01: the closed form against numerical truth on random factors: its residual is the smallest of a
  brute-force grid over the admissible triangle; where the paint is out of reach no grid point of that
  residual is closer to the current pair, where it is reached a general constrained optimiser (SLSQP) finds
  the same closest pair.
- test02: :func:`edit.solve.solve_pixels` picks C for a target only both lobes together reach, keeps A for a
  diffuse-reachable one (C's margin), and with the margin out of reach keeps A or B.
- test03: end to end on scenes/cornell.xml (64x64, 800 caches): the blue disk on the glossy back wall
  (scenes/paint/cornell_back_wall_blue_disk.json, scaled from 256x256) is edited with option ``joint`` and a
  much lower predicted ΔE2000 than A and B; the map stays admissible.
- test04 (slow): the same edit written and re-rendered with Mitsuba (64 spp) is closer to the paint (median
  ΔE2000 in the painted region) than the edit with the joint option disabled.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize

from edit.paint import paint_from_arrays, rasterize_strokes
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import EditSettings
from edit.solve import PixelFactors, joint_solve, solve_pixels
from edit.verify import verify_edit
from matedit.core.color import display, display_inverse

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"
BLUE_DISK = ROOT / "scenes" / "paint" / "cornell_back_wall_blue_disk.json"
RES = 64


def test01_joint_solve_against_grid():
    rng = np.random.default_rng(1)
    n = 400
    d = rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) > 0.1)         # some factors zero (not seen)
    s = rng.uniform(0.0, 2.0, n) * (rng.uniform(size=n) > 0.1)
    r = rng.uniform(-0.2, 1.5, n)                                       # reachable and unreachable targets
    kd0 = rng.uniform(0.0, 1.0, n)
    ks0 = rng.uniform(0.0, 1.0, n) * (1.0 - kd0)
    kd, ks, clamped = joint_solve(d, s, r, kd0, ks0)
    assert np.all(kd >= 0) and np.all(ks >= 0) and np.all(kd + ks <= 1.0 + 1e-12)
    step = 1.0 / 400
    g = np.arange(0.0, 1.0 + step / 2, step)
    gkd, gks = np.meshgrid(g, g, indexing="ij")
    inside = gkd + gks <= 1.0 + 1e-12
    checked = 0
    gkd, gks = gkd[inside], gks[inside]
    for i in range(n):
        res = np.abs(gkd * d[i] + gks * s[i] - r[i])
        ours = abs(kd[i] * d[i] + ks[i] * s[i] - r[i])
        tol = step * (d[i] + s[i]) + 1e-9
        assert ours <= res.min() + 1e-9, i                              # no grid point fits better
        assert clamped[i] == (ours > 1e-9) and clamped[i] == (res.min() > tol), i
        if clamped[i]:
            # Out of reach: the smallest residual is at a vertex or on an edge (on the grid exactly); no grid
            # point there is closer to the current pair.
            near = res <= res.min() + 1e-12
            dist = np.hypot(gkd[near] - kd0[i], gks[near] - ks0[i]).min()
            assert np.hypot(kd[i] - kd0[i], ks[i] - ks0[i]) <= dist + 1e-9, i
        else:
            # Reached: the closest pair on the line inside the triangle, by a general constrained optimiser.
            opt = minimize(lambda x: (x[0] - kd0[i]) ** 2 + (x[1] - ks0[i]) ** 2, [kd0[i], ks0[i]],
                           method="SLSQP", bounds=[(0, 1), (0, 1)], tol=1e-10,
                           constraints=[{"type": "eq", "fun": lambda x: x[0] * d[i] + x[1] * s[i] - r[i]},
                                        {"type": "ineq", "fun": lambda x: 1.0 - x[0] - x[1]}])
            x = opt.x
            if abs(x[0] * d[i] + x[1] * s[i] - r[i]) < 1e-7 and min(x) >= -1e-9 and x.sum() <= 1 + 1e-9:
                checked += 1                                            # the optimiser's point is admissible
                assert np.hypot(kd[i] - kd0[i], ks[i] - ks0[i]) <= np.hypot(x[0] - kd0[i], x[1] - ks0[i]) + 1e-6, i
                assert np.hypot(kd[i] - x[0], ks[i] - x[1]) < 1e-4, i
    assert checked > 0.5 * np.count_nonzero(~clamped), checked     # measured: 238 of 238


def _factors(P, rng, kd, ks):
    d = rng.uniform(0.3, 0.6, (P, 3))
    return PixelFactors(pixels=np.arange(P), diffuse=d, specular={80.0: 0.5 * d, 20.0: 0.8 * d},
                        other=np.zeros((P, 3)), kd=np.full((P, 3), kd), ks=np.full((P, 3), ks), alpha=80.0,
                        position=rng.normal(size=(P, 3)), normal=np.tile([0, 0, 1.0], (P, 1)))


def test02_solve_pixels_picks_joint_only_when_needed():
    rng = np.random.default_rng(2)
    f = _factors(40, rng, 0.3, 0.5)
    # Red and green far below kd D (B cannot), blue above (1 - ks) D (A cannot): kd 0.05, 0.05, 0.8 with
    # ks 0.05, 0.05, 0.2 is admissible and exact.
    want_kd, want_ks = np.array([0.05, 0.05, 0.8]), np.array([0.05, 0.05, 0.2])
    target = want_kd * f.diffuse + want_ks * f.specular[80.0]
    sol = solve_pixels(f, target, display(target), alphas=(20.0,))
    assert sol.option == "joint"
    assert np.max(sol.delta_e) < 1e-3 and not sol.clamped.any()
    assert np.all(sol.kd + sol.ks <= 1.0 + 1e-12)
    single = min(v for k, v in sol.options.items() if not k.startswith("joint"))
    assert single > 5.0                                                  # A and B are far off
    # A diffuse-reachable target: A is exact, C is too but not better by the margin: A is kept.
    target = 0.4 * f.diffuse + 0.5 * f.specular[80.0]
    sol = solve_pixels(f, target, display(target), alphas=(20.0,))
    assert sol.option == "diffuse" and np.allclose(sol.kd, 0.4) and np.allclose(sol.ks, 0.5)
    # The margin out of reach: the seed's options only.
    target = want_kd * f.diffuse + want_ks * f.specular[80.0]
    sol = solve_pixels(f, target, display(target), alphas=(20.0,), joint_margin=1e9)
    assert sol.option in ("diffuse", "specular") and sol.clamped.any()


def _blue_disk_paint(res=RES):
    native = 256
    sx = res / native
    strokes = [{**st, "points": [[x * sx, y * sx] for x, y in st["points"]], "radius": st["radius"] * sx}
               for st in json.loads(BLUE_DISK.read_text())]
    mask, srgb = rasterize_strokes(strokes, res, res)
    return paint_from_arrays(mask, srgb)


def _edit(joint_margin: float):
    session = EditSession(CORNELL, EditSettings(caches=800, map_size=32, joint_margin=joint_margin),
                          res=(RES, RES))
    paint = _blue_disk_paint()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # the seed's options warn: the paint is out of their reach
        result = session.apply_paint(paint, mode="direct")
    return session, paint, result


def test03_blue_disk_takes_joint():
    session, paint, result = _edit(EditSettings.joint_margin)
    (e,) = result.edits
    assert e.name == "back_wall" and e.option == "joint"
    single = min(v for k, v in e.info["options"].items() if not k.startswith("joint"))
    joint = min(v for k, v in e.info["options"].items() if k.startswith("joint"))
    assert joint < single - 5.0                  # predicted mean ΔE2000, measured: A/B best 11.7, joint 0.05
    assert result.painted_delta_e["back_wall"] < 1.0       # approx after-render, median; measured 0.13
    m = session.maps[session.names.index("back_wall")]
    assert (m.kd.astype(np.float32) + m.ks.astype(np.float32)).max() <= 1.0 and m.kd.min() >= 0 and m.ks.min() >= 0


@pytest.mark.slow
def test04_blue_disk_mitsuba(tmp_path):
    medians = {}
    for name, margin in (("joint", EditSettings.joint_margin), ("seed", 1e9)):
        session, paint, result = _edit(margin)
        out = tmp_path / name
        out.mkdir()
        maps = {session.names[o]: m for o, m in session.maps.items()}
        shapes = {session.names[o]: session.scene_data.shapes[o] for o in session.maps}
        edited = write_edited_scene(session.description, maps, shapes, out)
        _, metrics, dmaps = verify_edit(edited, paint, result.before, result.after, res=(RES, RES), spp=64)
        medians[name] = float(np.median(dmaps["delta_e_paint"][paint.mask]))
    print("Mitsuba median dE2000 in the paint:", medians)
    assert medians["joint"] < 3.0 and medians["joint"] < medians["seed"] - 5.0      # measured: joint 1.7, seed 11.1
