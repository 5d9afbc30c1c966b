"""How far a stroke reaches (``local``, ``object``, ``material``; edit.propagate, edit.session).

- test01: the ``local`` fall-off: 1 within the core, the smoothstep ``1 - S((d - c) / F)`` beyond (values by
  hand), exactly 0 past ``c + F``; feather 0 is a hard edge.
- test02: ``interpolate`` with ``local`` reach on a painted disk of a plane: the full change inside the disk, none
  farther than the disk's radius plus core plus feather, the fall-off's value in between (distances by brute
  force); ``weight`` in [0, 1] and equal to the gate times the fall-off.
- test03: ``object`` reach is the seed's formula: an independent float64 evaluation (brute-force neighbours,
  softmax and gate written out) agrees.
- test04: ``material`` reach passes a point whose normal differs from every sample's (``object`` blocks it)
  and blocks one whose BRDF differs; a subset of the samples keeps the stroke's outline; ``typical``.
- test05: bad reach and feather values: one UserError naming ``--reach X`` (listing the reaches) or
  ``--feather``; a reach or feather in the settings' similarity is refused.
- test06: the pixel footprint at the stroke against the pinhole camera's closed form on the back wall.
- test07: a small dot on the Cornell floor (96 px, direct light): ``local`` changes the floor's map only within
  the dot's radius plus the feather (less than 3 dot radii); ``object`` changes the whole floor.
- test05b: ``apply_paint`` refuses an unknown reach and a negative feather before editing anything.
- test08: ``material`` reach on a scene with a second sphere of the sphere's BRDF: both spheres change
  (the second by the stroke's typical change, uniformly: where it is lit as a painted pixel was, it shows
  that pixel's paint), nothing else; a paint on both spheres plans each once; a stroke on the left wall (a
  BRDF no other surface has) warns that it reached one object.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from edit.paint import paint_from_arrays
from edit.propagate import EditSamples, falloff, interpolate
from edit.session import EditSession
from edit.settings import REACHES, EditSettings, Similarity
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.metrics import delta_e2000

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"
RES = 96


def _grid(half: float, h: float) -> np.ndarray:
    """Points of the square grid of spacing ``h`` over ``[-half, half]^2`` in the plane z = 0."""
    x = np.arange(-half, half + h / 2, h)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)


def _samples(p: np.ndarray, delta=(0.2, -0.1, 0.05), brdf=(0.3, 0.3, 0.3, 0.5, 0.5, 0.5)) -> EditSamples:
    n = p.shape[0]
    return EditSamples(position=p, normal=np.tile([0.0, 0.0, 1.0], (n, 1)), brdf=np.tile(brdf, (n, 1)),
                       delta_kd=np.tile(delta, (n, 1)), delta_ks=np.zeros((n, 3)))


def test01_falloff_closed_form():
    d = np.array([0.0, 0.1, 0.1 + 0.25, 0.1 + 0.5, 0.1 + 0.75, 0.1 + 1.0, 5.0])
    f = falloff(d, core=0.1, feather=1.0)
    want = [1.0, 1.0, 1 - (3 * 0.25**2 - 2 * 0.25**3), 0.5, 1 - (3 * 0.75**2 - 2 * 0.75**3), 0.0, 0.0]
    assert np.allclose(f, want, atol=1e-12)
    assert np.array_equal(falloff(np.array([0.0, 0.1, 0.1001, 1.0]), core=0.1, feather=0.0), [1, 1, 0, 0])


def test02_local_reach_is_limited():
    h, radius = 0.01, 0.1
    grid = _grid(0.5, h)
    disk = grid[np.linalg.norm(grid, axis=1) <= radius]
    samples = _samples(disk)
    core, feather = h / math.sqrt(2), 0.05
    q = _grid(0.5, h / 3)                                   # query points between the samples too
    normal, brdf = np.tile([0.0, 0.0, 1.0], (len(q), 1)), np.tile(samples.brdf[0], (len(q), 1))
    dkd, dks, info = interpolate(samples, q, normal, brdf, Similarity(reach="local", feather=feather, core=core))
    r = np.linalg.norm(q, axis=1)
    change = dkd[:, 0]
    assert np.all(change[r > radius + core + feather + 1e-9] == 0.0)
    assert np.allclose(change[r <= radius - h], 0.2, atol=1e-6)             # full inside the stroke
    # Between: the fall-off of the distance to the nearest stroke point (brute force), times the full change.
    d = np.min(np.linalg.norm(q[:, None, :] - disk[None, :, :], axis=2), axis=1)
    want = 0.2 * falloff(d, core, feather)
    assert np.abs(change - want).max() < 1e-6                               # measured 7.2e-8 (float32 blend)
    assert (change > 0).sum() > (r <= radius).sum()                          # the feather does reach out
    w = info["weight"]
    assert w.shape == (len(q),) and w.min() >= 0.0 and w.max() <= 1.0
    assert np.abs(w - falloff(d, core, feather)).max() < 1e-6                # gate 1 here: weight = f
    assert info["reach"] == "local" and info["feather"] == feather and info["core"] == core
    assert np.all(dks == 0.0)


def _seed_formula(samples, p, n, b, sim, extent=1.0):
    """The seed's similarity interpolation written out in float64 (brute-force neighbours)."""
    ps = samples.position
    nn = np.sort(np.linalg.norm(ps[:, None, :] - ps[None, :, :], axis=2), axis=1)[:, 1]
    sigma_p = max(sim.position_scale * np.median(nn), 1e-3 * extent, 1e-6)
    dist = np.linalg.norm(p[:, None, :] - ps[None, :, :], axis=2)
    k = min(sim.neighbours, samples.count)
    idx = np.argsort(dist, axis=1, kind="stable")[:, :k]
    out = np.zeros((p.shape[0], 6))
    delta = np.concatenate([samples.delta_kd, samples.delta_ks], axis=1)
    for j in range(p.shape[0]):                             # reference implementation: one point at a time
        i = idx[j]
        alike = (-(1 - samples.normal[i] @ n[j]) / sim.sigma_normal
                 - np.sum((b[j] - samples.brdf[i]) ** 2, 1) / sim.sigma_brdf**2)
        logw = -dist[j, i] ** 2 / sigma_p**2 + alike
        w = np.exp(logw - logw.max())
        out[j] = np.exp(alike.max()) * (w / w.sum()) @ delta[i]
    return out


def test03_object_reach_is_the_seed_formula():
    rng = np.random.default_rng(3)
    m, qn = 60, 200
    p = rng.uniform(-1, 1, (m, 3))
    nrm = rng.normal(size=(m, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    samples = EditSamples(position=p, normal=nrm, brdf=rng.uniform(0.2, 0.4, (m, 6)),
                          delta_kd=rng.uniform(-0.2, 0.2, (m, 3)), delta_ks=rng.uniform(-0.1, 0.1, (m, 3)))
    q = rng.uniform(-1, 1, (qn, 3))
    qn_ = rng.normal(size=(qn, 3))
    qn_ /= np.linalg.norm(qn_, axis=1, keepdims=True)
    qb = rng.uniform(0.2, 0.4, (qn, 6))
    sim = Similarity(reach="object", position_scale=4.0, neighbours=8)
    dkd, dks, info = interpolate(samples, q, qn_, qb, sim)
    want = _seed_formula(samples, q, qn_, qb, sim)
    assert np.abs(np.concatenate([dkd, dks], axis=1) - want).max() < 1e-5   # measured 2.1e-8 (float32)
    assert np.abs(np.concatenate([dkd, dks], axis=1)).max() > 0.01          # not trivially zero
    w = info["weight"]
    assert w.min() >= 0 and w.max() <= 1 and "feather" not in info


def test04_material_reach_passes_normals_blocks_brdfs():
    grid = _grid(0.1, 0.02)
    samples = _samples(grid)
    q = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.6, 0.0, 0.0]])
    normal = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])     # back face, same, side face
    same, other = samples.brdf[0], samples.brdf[0] + np.array([0.3, 0, 0, 0, 0, 0])
    brdf = np.stack([same, other, same])
    mat, _, info = interpolate(samples, q, normal, brdf, Similarity(reach="material"))
    obj, _, info_o = interpolate(samples, q, normal, brdf, Similarity(reach="object"))
    assert np.allclose(mat[[0, 2], 0], 0.2, atol=1e-6)         # every face of the material, far from the stroke
    assert abs(mat[1, 0]) < 0.2 * math.exp(-8)                 # another BRDF: gate exp(-0.09 / 0.01)
    assert abs(obj[0, 0]) < 0.2 * math.exp(-3.9)               # object reach: the normal gate exp(-2 / 0.5)
    assert np.allclose(info["weight"], [1.0, math.exp(-9.0), 1.0], rtol=1e-5)
    assert np.all((info_o["weight"] >= 0) & (info_o["weight"] <= 1))
    # A subset keeps the whole stroke as its outline; the typical sample is the median change.
    sub = samples.subset(np.arange(0, samples.count, 7))
    assert sub.outline is samples.outline and sub.count < samples.count
    t = EditSamples(position=grid[:3], normal=np.tile([0.0, 0.0, 1.0], (3, 1)), brdf=np.zeros((3, 6)),
                    delta_kd=np.array([[0.1, 0, 0], [0.5, 0, 0], [0.2, 0, 0]]), delta_ks=np.zeros((3, 3))).typical()
    assert t.count == 1 and t.delta_kd[0, 0] == 0.2 and np.allclose(t.position[0], grid[:3].mean(0))


def test05_bad_reach_and_feather():
    with pytest.raises(UserError) as e:
        Similarity(reach="far").validate()
    msg = str(e.value)
    assert "--reach far" in msg and all(r in msg for r in REACHES)
    with pytest.raises(UserError, match="--reach sideways"):
        EditSettings(reach="sideways").validate()
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(UserError, match="--feather"):
            EditSettings(feather=bad).validate()
    with pytest.raises(UserError, match="similarity feather"):
        Similarity(feather=-0.1).validate()
    with pytest.raises(UserError, match="reach"):                 # reach is per stroke, not a similarity setting
        EditSettings(similarity=Similarity(reach="object")).validate()


@pytest.fixture(scope="module")
def cornell():
    return EditSession(CORNELL, EditSettings(caches=0, map_size=64, refine=0), res=(RES, RES))


def _disk(session, name: str, radius: float, where=0.5):
    """A disk of ``radius`` px on object ``name``: centred on the object's pixel nearest the ``where``-th
    row of its rows (image order) and the middle of that row, all its pixels on the object."""
    ids = session.object_id_image()
    obj = session.names.index(name)
    ys, xs = np.nonzero(ids == obj)
    y = np.sort(np.unique(ys))[int(where * (len(np.unique(ys)) - 1))]
    x = int(np.median(xs[ys == y]))
    yy, xx = np.mgrid[0:ids.shape[0], 0:ids.shape[1]]
    mask = (xx + 0.5 - (x + 0.5)) ** 2 + (yy + 0.5 - (y + 0.5)) ** 2 <= radius**2
    assert np.all(ids[mask] == obj)
    return mask, (y, x)


def test05b_apply_paint_refuses_bad_reach(cornell):
    mask, _ = _disk(cornell, "floor", 2.0)
    paint = paint_from_arrays(mask, np.broadcast_to([0.7, 0.2, 0.1], mask.shape + (3,)))
    with pytest.raises(UserError, match="--reach everywhere"):
        cornell.apply_paint(paint, reach="everywhere")
    with pytest.raises(UserError, match="--feather"):
        cornell.apply_paint(paint, feather=-2.0)
    assert not cornell.maps


def test06_pixel_footprint_pinhole(cornell):
    """On the back wall (the plane z = -1, parallel to the image plane of the pinhole camera at z = 3.8, fov 40
    degrees across 96 px) every pixel is ``2 * 4.8 * tan(20 deg) / 96`` wide and high."""
    yy, xx = np.mgrid[0:RES, 0:RES]
    mask = (np.abs(xx - (RES // 2 - 12)) <= 1) & (np.abs(yy - (RES // 2 - 20)) <= 1)
    assert np.all(cornell.object_id_image()[mask] == cornell.names.index("back_wall"))
    dx, dy = cornell.pixel_footprint(mask)
    want = 2 * 4.8 * math.tan(math.radians(20)) / RES
    assert abs(dx / want - 1) < 0.01 and abs(dy / want - 1) < 0.01          # measured 8e-7, 9e-7
    sim = cornell.stroke_similarity(mask, "local", 3.0)
    assert abs(sim.feather - 3.0 * min(dx, dy)) < 1e-12 and abs(sim.core - 0.5 * math.hypot(dx, dy)) < 1e-12
    assert cornell.stroke_similarity(mask, "object").feather is None


def _changed(session, name: str, tol=1e-4) -> np.ndarray:
    """Per map point of object ``name``: whether its kd or ks differs from the scene's by more than ``tol``."""
    obj = session.names.index(name)
    s = session.surfaces.surface(obj)
    m = session.maps.get(obj)
    if m is None:
        return np.zeros(s.position.shape[0], dtype=bool)
    return (np.abs(m.kd.reshape(-1, 3) - s.kd).max(1) > tol) | (np.abs(m.ks.reshape(-1, 3) - s.ks).max(1) > tol)


def test07_local_dot_on_the_floor(cornell):
    cornell.reset()
    radius, feather = 4.0, 4.0
    mask, (y0, x0) = _disk(cornell, "floor", radius, where=0.6)
    before = cornell.render()
    # The floor as it looks, redder (reachable); alphas=(): the floor keeps its exponent, one value per object
    # here, so that the test sees the reach of the kd/ks map alone.
    paint = paint_from_arrays(mask, np.clip(display(before) * [1.25, 0.8, 0.8], 0.0, 1.0))
    floor = cornell.names.index("floor")
    surf = cornell.surfaces.surface(floor)
    dots = cornell.position_image()[mask]
    dist = np.min(np.linalg.norm(surf.position[:, None, :] - dots[None, :, :], axis=2), axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cornell.apply_paint(paint, reach="local", feather=feather, alphas=())
    sim = cornell.stroke_similarity(mask, "local", feather)
    changed = _changed(cornell, "floor")
    e = next(e for e in res.edits if e.name == "floor")
    assert e.info["reach"] == "local" and e.info["reached"] == ["floor"]
    assert changed.any() and set(cornell.maps) == {floor}
    # Nothing changes farther from the dot than its core plus feather on the surface ...
    assert dist[changed].max() <= sim.core + sim.feather + 1e-6
    # ... and the paint's pixels take the full change (the texels under the dot all changed).
    assert changed[dist <= sim.core].all()
    # In the image (direct light only: a pixel changes where its BRDF does), no floor pixel farther than 3 dot
    # radii from the dot's centre changes.
    ids = cornell.object_id_image()
    moved = (np.abs(res.after - before).max(axis=-1) > 1e-5) & (ids == floor)
    yy, xx = np.mgrid[0:RES, 0:RES]
    far = np.hypot(yy - y0, xx - x0)
    assert moved.any() and far[moved].max() < 3 * radius                   # measured 10.2 px (radius 4 px)
    assert moved[mask].all()
    assert res.painted_delta_e["floor"] < 0.5                                # measured 0.002
    # Object reach: the whole floor.
    cornell.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = cornell.apply_paint(paint, reach="object", alphas=())
    changed = _changed(cornell, "floor")
    assert changed[surf.valid].mean() > 0.99                                  # measured 1.0
    assert res.edits[0].info["reach"] == "object"
    cornell.reset()


def _two_spheres(tmp_path) -> Path:
    text = CORNELL.read_text()
    second = '''
    <shape type="sphere" id="sphere2">
        <point name="center" x="0.3" y="-0.78" z="0.45"/>
        <float name="radius" value="0.22"/>
        <bsdf type="phong" id="sphere2_bsdf">
            <rgb name="kd" value="0.25, 0.25, 0.25"/>
            <rgb name="ks" value="0.60, 0.60, 0.60"/>
            <float name="alpha" value="150"/>
        </bsdf>
    </shape>
</scene>'''
    path = tmp_path / "two_spheres.xml"
    path.write_text(text.replace("</scene>", second))
    return path


def test08_material_reach_across_objects(tmp_path):
    session = EditSession(_two_spheres(tmp_path), EditSettings(caches=0, map_size=32, refine=1), res=(RES, RES))
    sphere, sphere2 = session.names.index("sphere"), session.names.index("sphere2")
    ids = session.object_id_image()
    assert session.material_objects(sphere, ids == sphere) == [sphere2]
    mask, _ = _disk(session, "sphere", 3.0, where=0.4)
    before = display(session.render())
    paint = paint_from_arrays(mask, np.clip(before * [1.25, 0.8, 0.8], 0.0, 1.0))      # redder, reachable
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = session.apply_paint(paint, reach="material")
    assert not any("reach material" in str(w.message) for w in caught)
    assert res.edits[0].info["reached"] == ["sphere", "sphere2"]
    assert set(session.maps) == {sphere, sphere2}                           # the walls, floor and box keep theirs
    assert _changed(session, "sphere").mean() > 0.99 and _changed(session, "sphere2").all()
    # The second sphere takes the stroke's typical change, the same everywhere on it (every face) ...
    kd2 = session.maps[sphere2].kd.reshape(-1, 3)
    assert np.abs(kd2 - kd2[0]).max() < 1e-6
    kd1 = session.maps[sphere].kd.reshape(-1, 3)
    assert kd2[0, 0] > 0.25 + 0.05 and kd1.min(0)[0] - 1e-6 <= kd2[0, 0] <= kd1.max(0)[0] + 1e-6
    # ... so where it is lit as a painted pixel was (before: within ΔE2000 1 of it), it shows that pixel's paint.
    b, a, want = before.reshape(-1, 3), display(res.after).reshape(-1, 3), paint.srgb.reshape(-1, 3)
    on2, painted = np.flatnonzero(ids.reshape(-1) == sphere2), np.flatnonzero(mask.reshape(-1))
    de = delta_e2000(np.repeat(b[on2][:, None, :], painted.size, 1), np.repeat(b[painted][None, :, :], on2.size, 0))
    alike = de.min(axis=1) < 1.0
    match = painted[de.argmin(axis=1)[alike]]
    assert alike.sum() > 50                                                   # measured 218 pixels
    assert np.median(delta_e2000(a[on2[alike]], want[match])) < 2.0          # measured 0.71
    # A paint on both: each keeps its own plan (no object edited twice), and nothing is said to be alone.
    session.reset()
    mask2, _ = _disk(session, "sphere2", 2.0, where=0.5)
    both = paint_from_arrays(mask | mask2, np.clip(before * [1.25, 0.8, 0.8], 0.0, 1.0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = session.apply_paint(both, reach="material")
    assert not any("reach material" in str(w.message) for w in caught)
    assert sorted(e.info["reached"] for e in res.edits) == [["sphere"], ["sphere2"]]
    # A BRDF no other surface has: the stroke reaches one object, and says so.
    session.reset()
    wall, _ = _disk(session, "left_wall", 3.0)
    paint = paint_from_arrays(wall, np.broadcast_to([0.6, 0.15, 0.1], wall.shape + (3,)))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = session.apply_paint(paint, reach="material")
    msgs = [str(w.message) for w in caught]
    assert "reach material: no other surface shares the BRDF of 'left_wall'; the stroke reached one object" in msgs
    assert res.edits[0].info["reached"] == ["left_wall"] and set(session.maps) == {session.names.index("left_wall")}
