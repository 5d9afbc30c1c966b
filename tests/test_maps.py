"""Spatially varying maps of every parameter the solve changes (edit.maps, edit.scene_writer, edit.solve).

- test01: an exponent map round trip: a bitmap ``alpha`` and a per-vertex ``vertex_alpha`` written by the
  scene writer, loaded by ``reference.load_scene`` (validated), evaluate in Mitsuba's phong BSDF to the map's
  values (texel centres; the vertices of the PLY).
- test02: the regular subdivision's point -> sub-triangle lookup is exact: against a brute-force search over
  every sub-triangle (random barycentrics), and it reproduces positions (linear precision); the sub-mesh is
  watertight where the mesh is (shared edges share their nodes); a dense mesh (the bunny) is not subdivided.
- test03: the Cornell ``box`` (12 triangles) holds a dot: a dot-sized change of its map changes, in a
  128 x 128 render, only pixels within a few map texels of the dot (on the mesh's own vertices it would not
  show at all).
- test03b: the default bitmap holds a 5-px dot of a 256 x 256 render on the back wall likewise.
- test04: the edited box (kd, ks and alpha maps on the subdivided mesh) written by the scene writer loads in
  Mitsuba and renders in matedit as the session rendered it (the reload check of ``matedit edit``); and the
  exponent map is what shading uses (the highlight moves with a local alpha change).
- test05: the exponent blend of a specular edit follows the propagation's weight in log alpha; a diffuse
  edit keeps the exponent map.
- test06: the paint's weight: 0.5 halves the solved change of a pixel on the linear model (closed form),
  for the diffuse and the specular option.
- test08 (slow): the edited box's written scene path-traced by Mitsuba (direct light) shows the dot as the
  approx preview does.
- test09: the solve's current specular term uses each sample's own exponent (direct and PRC glossy light).
- test07: with PRC, the exponent map reaches every point set the renderer shades (G-buffer, hit records, the
  bounce iteration's copy) through the material table's resolve, changes the render, and reset restores it.
"""
from __future__ import annotations

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import edit.maps as maps_module
import reference
from edit.maps import Subdivision, subdivision_level
from edit.propagate import EditSamples
from edit.results import ObjectMap
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import EditSettings, Similarity
from edit.solve import PixelFactors, pixel_factors, solve_pixels
from matedit.core.color import display
from reference.render import ReferenceSettings, render_reference

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"
BUNNY_PLY = ROOT / "scenes" / "meshes" / "stanford-bunny.ply"


@pytest.fixture(scope="module")
def session():
    return EditSession(CORNELL, EditSettings(caches=0, map_size=32), res=(64, 64))


def _bsdf_of(scene, name):
    return next(s for s in scene.shapes() if s.id() == name).bsdf(), next(s for s in scene.shapes() if s.id() == name)


def test01_alpha_map_round_trip(session, tmp_path):
    rng = np.random.default_rng(1)
    wall = session.names.index("back_wall")
    m = session.current_map(wall)
    m.alpha_map = np.exp(rng.uniform(np.log(5.0), np.log(300.0), m.alpha_map.shape))
    box = session.names.index("box")
    mb = session.current_map(box)
    mb.alpha_map = rng.uniform(5.0, 300.0, mb.alpha_map.shape)
    out = tmp_path / "ed"
    out.mkdir()
    write_edited_scene(session.description, {"back_wall": m, "box": mb},
                       {"box": session.scene_data.shapes[box]}, out)
    assert (out / "back_wall_alpha.exr").is_file() and not (out / "back_wall_kd.exr").exists()   # kd uniform
    scene = reference.load_scene(out / "scene.xml", res=(32, 32))
    bsdf, _ = _bsdf_of(scene, "back_wall")
    s = m.alpha_map.shape[0]
    j, i = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
    si = dr.zeros(mi.SurfaceInteraction3f, s * s)
    si.uv = mi.Point2f(((i + 0.5) / s).ravel().astype(np.float32), ((j + 0.5) / s).ravel().astype(np.float32))
    got = np.asarray(bsdf.alpha.eval_1(si)).reshape(s, s)
    assert np.abs(got / m.alpha_map[..., 0] - 1.0).max() < 1e-6       # float32 storage: measured 5.9e-8
    # The PLY: one vertex_alpha per vertex of the subdivided box, evaluated through the phong BSDF at them.
    bsdf, shape = _bsdf_of(scene, "box")
    assert shape.vertex_count() == mb.alpha_map.shape[0]
    faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3)
    corner = np.repeat(np.arange(faces.shape[0]), 3)
    si = dr.zeros(mi.SurfaceInteraction3f, corner.size)
    si.shape = mi.ShapePtr(shape)
    si.prim_index = mi.UInt32(corner.astype(np.uint32))
    si.p = shape.vertex_position(mi.UInt32(faces.reshape(-1)))
    got = np.asarray(bsdf.alpha.eval_1(si))
    assert np.abs(got / mb.alpha_map[faces.reshape(-1), 0] - 1.0).max() < 1e-4     # measured 1.5e-5
    # ... and the written scene renders in matedit as the session renders the same maps (the reload check).
    session.set_map(wall, m)
    session.set_map(box, mb)
    after = session.render()
    session.reset()
    again = EditSession(out / "scene.xml", EditSettings(caches=0), res=(64, 64))
    gb = session.gbuffer
    same = gb.resolve(mi.Float(np.asarray(gb.points.object_id) == np.asarray(again.gbuffer.points.object_id))) == 1
    diff = np.abs(again.render() - after).max(axis=2)
    assert (~same).sum() < 20                                          # corner-edge ties (test04): measured 8
    assert diff[same].max() < 1e-4                                     # measured 1.5e-7
    assert np.abs(session.render() - after).max() > 1e-3               # the exponent maps are seen


def _brute_force(positions, faces, sub: Subdivision, prim, b):
    """Independent: the sub-triangle containing each point by testing every sub-triangle of its triangle."""
    n = sub.n
    sub_faces = sub.mesh.faces.astype(np.int64).reshape(faces.shape[0], n * n, 3)
    out_idx, out_w = [], []
    for t, bb in zip(prim, b):
        p = positions[faces[t]].T @ np.array([1 - bb[0] - bb[1], bb[0], bb[1]])
        best = None
        for tri in sub_faces[t]:
            a = sub.mesh.positions[tri]
            m = np.stack([a[1] - a[0], a[2] - a[0]], axis=1)
            uv = np.linalg.lstsq(m, p - a[0], rcond=None)[0]
            w = np.array([1 - uv.sum(), uv[0], uv[1]])
            if best is None or w.min() > best[1].min():
                best = (tri, w)
        out_idx.append(best[0])
        out_w.append(best[1])
    return np.array(out_idx), np.array(out_w)


def test02_subdivision_lookup_exact():
    rng = np.random.default_rng(2)
    # Two triangles sharing an edge, plus one apart (vertex 4, 5, 6).
    positions = rng.normal(size=(7, 3))
    faces = np.array([[0, 1, 2], [2, 1, 3], [4, 5, 6]])
    n = 7
    sub = Subdivision.build(positions, faces, n)
    # Shared nodes: (n+1)(n+2)/2 per triangle, the shared edge's n + 1 counted once.
    assert sub.mesh.positions.shape[0] == 3 * (n + 1) * (n + 2) // 2 - (n + 1)
    assert sub.mesh.faces.shape[0] == 3 * n * n
    L = 200
    prim = rng.integers(0, 3, L)
    b = rng.dirichlet([1, 1, 1], L)[:, 1:]
    idx, w = sub.lookup(prim, b)
    ref_idx, ref_w = _brute_force(positions, faces, sub, prim, b)
    values = rng.normal(size=(sub.mesh.positions.shape[0], 4))        # any per-vertex map
    mine = np.einsum("lk,lkc->lc", w, values[idx])
    theirs = np.einsum("lk,lkc->lc", ref_w, values[ref_idx])
    assert np.abs(mine - theirs).max() < 1e-9                          # measured 9.6e-15
    p = np.einsum("lk,lkc->lc", np.stack([1 - b.sum(1), b[:, 0], b[:, 1]], 1), positions[faces[prim]])
    assert np.abs(np.einsum("lk,lkc->lc", w, sub.mesh.positions[idx]) - p).max() < 1e-12
    assert w.min() >= 0.0 and np.allclose(w.sum(1), 1.0)
    # Corners and edges exactly (b on the boundary of the grid).
    edge = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.5, 0.5], [1 / 7, 6 / 7]])
    idx, w = sub.lookup(np.zeros(5, dtype=np.int64), edge)
    p = np.einsum("lk,lkc->lc", np.stack([1 - edge.sum(1), edge[:, 0], edge[:, 1]], 1), positions[faces[[0] * 5]])
    assert np.abs(np.einsum("lk,lkc->lc", w, sub.mesh.positions[idx]) - p).max() < 1e-12


def test02b_dense_mesh_not_subdivided():
    shape = mi.load_dict({"type": "ply", "filename": str(BUNNY_PLY)})
    p = mi.TensorXf(shape.vertex_positions_buffer()).numpy().reshape(-1, 3).astype(np.float64)
    f = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3).astype(np.int64)
    assert subdivision_level(p, f, 128) == 1
    cube = mi.load_dict({"type": "cube"})
    p = mi.TensorXf(cube.vertex_positions_buffer()).numpy().reshape(-1, 3).astype(np.float64)
    f = mi.TensorXu(cube.faces_buffer()).numpy().reshape(-1, 3).astype(np.int64)
    # ceil(longest edge (a face diagonal, 2 sqrt 2) / (diagonal 2 sqrt 3 / 128)) = 105, budget 4 * 128^2.
    assert subdivision_level(p, f, 128) == 103                          # the budget's bound


def _dot_map(session, obj, centre, radius):
    """Object ``obj``'s map with kd turned red inside a ball around ``centre`` (and the map points inside)."""
    m = session.current_map(obj)
    s = session.surfaces.surface(obj)
    inside = np.linalg.norm(s.position - centre, axis=1) < radius
    kd = np.where(inside[:, None], np.array([0.7, 0.05, 0.05]), m.kd.reshape(-1, 3))
    m.kd = np.minimum(kd, 1.0 - m.ks.reshape(-1, 3)).reshape(m.kd.shape)
    return m, inside


def test03_box_holds_a_dot():
    session = EditSession(CORNELL, EditSettings(caches=0), res=(128, 128))   # map_size 128: the default
    box = session.names.index("box")
    ids = session.object_id_image()
    gb = session.gbuffer
    p_img = gb.resolve(gb.points.p)                                    # mean position per pixel
    ys, xs = np.nonzero(ids == box)
    k = len(ys) // 2
    centre = p_img[ys[k], xs[k]]
    pixel = float(np.linalg.norm(p_img[ys[k], xs[k] + 1] - centre))   # a pixel's footprint on the box
    radius = 2.5 * pixel                                               # a 5-px dot
    before = session.render()
    m, inside = _dot_map(session, box, centre, radius)
    assert inside.sum() > 20                                           # measured 215 sub-vertices in the dot
    session.set_map(box, m)
    after = session.render()
    changed = np.abs(after - before).max(axis=2) > 1e-3
    dist = np.linalg.norm(p_img - centre, axis=2)
    texel = session.surfaces.surface(box).extent / 128
    assert changed[dist < 0.5 * radius].all()                          # the dot shows
    assert dist[changed].max() < radius + 3 * texel                    # ... and only there: measured r + 0.92 h
    # On the mesh's own 24 vertices the same dot would not exist: none lies in it.
    v = mi.TensorXf(session.scene_data.shapes[box].vertex_positions_buffer()).numpy().reshape(-1, 3)
    assert not (np.linalg.norm(v - centre, axis=1) < radius).any()


def test03b_bitmap_holds_a_5px_dot():
    """The default bitmap (128 texels a side) holds a 5-px dot of a 256 x 256 render on the back wall, the
    wall seen most squarely (its pixels are the smallest on any wall)."""
    session = EditSession(CORNELL, EditSettings(caches=0), res=(256, 256))
    wall = session.names.index("back_wall")
    gb = session.gbuffer
    p_img = gb.resolve(gb.points.p)
    centre = p_img[100, 128]
    assert session.object_id_image()[100, 128] == wall
    pixel = float(np.linalg.norm(p_img[100, 129] - centre))            # measured 0.87 texel
    radius = 2.5 * pixel
    texel = 2.0 / 128
    before = session.render()
    m, inside = _dot_map(session, wall, centre, radius)
    assert inside.sum() >= 12                                          # measured 16 texels in the dot
    session.set_map(wall, m)
    changed = np.abs(session.render() - before).max(axis=2) > 1e-3
    dist = np.linalg.norm(p_img - centre, axis=2)
    assert changed[dist < 0.5 * radius].all()
    assert dist[changed].max() < radius + 1.5 * texel                  # bilinear: measured r + 0.97 texel


def test04_box_written_renders_the_same(tmp_path):
    session = EditSession(CORNELL, EditSettings(caches=0, map_size=48), res=(64, 64))
    box = session.names.index("box")
    gb = session.gbuffer
    p_img = gb.resolve(gb.points.p)
    ys, xs = np.nonzero(session.object_id_image() == box)
    centre = p_img[ys[len(ys) // 2], xs[len(xs) // 2]]
    m, inside = _dot_map(session, box, centre, 0.15)
    m.ks = np.where(inside[:, None], 0.25, m.ks)
    m.alpha_map = np.where(inside[:, None], 300.0, m.alpha_map)
    m.kd = np.minimum(m.kd, 1.0 - m.ks)
    session.set_map(box, m)
    after = session.render()
    out = tmp_path / "ed"
    out.mkdir()
    write_edited_scene(session.description, {"box": m}, {"box": session.scene_data.shapes[box]}, out)
    scene = reference.load_scene(out / "scene.xml", res=(64, 64))     # Mitsuba loads it (validated)
    assert next(s for s in scene.shapes() if s.id() == "box").face_count() == m.mesh.faces.shape[0]
    again = EditSession(out / "scene.xml", EditSettings(caches=0), res=(64, 64))
    diff = np.abs(again.render() - after).max(axis=2)
    # Samples whose hit changed object: a ray through the room's corner edge (ceiling / right wall), whose
    # tie breaks another way in the rebuilt BVH, not the maps (measured: 8 pixels of 4,096).
    same = gb.resolve(mi.Float(np.asarray(gb.points.object_id) == np.asarray(again.gbuffer.points.object_id))) == 1
    assert (~same).sum() < 20                                          # measured 8
    assert diff[same].max() < 1e-4                                     # measured 1.8e-7
    assert diff[session.object_id_image() == box].max() < 1e-4
    # The exponent map is shaded: a broad lobe (alpha 2) instead of 300 in the dot changes the pixels there.
    m2 = m.copy()
    m2.alpha_map = np.where(inside[:, None], 2.0, m.alpha_map)
    session.set_map(box, m2)
    other = session.render()
    changed = np.abs(other - after).max(axis=2) > 1e-4
    dist = np.linalg.norm(p_img - centre, axis=2)
    assert changed.any() and dist[changed].max() < 0.15 + 0.1         # measured 0.152


def test05_alpha_blend_follows_the_weight(session, monkeypatch):
    wall = session.names.index("floor")
    base = session.current_map(wall)
    s = session.surfaces.surface(wall)
    q = s.position.shape[0]
    weight = np.linspace(0.0, 1.0, q)

    def fake(samples, position, normal, brdf, similarity=None, *, extent=1.0, cache=None):
        return np.zeros((q, 3)), np.full((q, 3), 0.01), {"weight": weight}

    monkeypatch.setattr(maps_module, "interpolate", fake)
    samples = EditSamples(np.zeros((1, 3)), np.array([[0, 1.0, 0]]), np.zeros((1, 6)), np.zeros((1, 3)),
                          np.zeros((1, 3)))
    m, _ = session.surfaces.propagate(wall, samples, base, "specular", 160.0, Similarity())
    want = np.exp((1 - weight) * np.log(40.0) + weight * np.log(160.0))   # the floor's alpha is 40
    assert np.abs(m.alpha_map.reshape(-1) - want).max() < 1e-9
    assert abs(m.alpha - float(np.median(want))) < 1e-9
    m, _ = session.surfaces.propagate(wall, samples, base, "diffuse", 160.0, Similarity())
    assert np.array_equal(m.alpha_map, base.alpha_map)


def test06_paint_weight_halves_the_change():
    rng = np.random.default_rng(6)
    P = 40
    d = rng.uniform(0.2, 0.6, (P, 3))
    s = {10.0: rng.uniform(0.05, 0.3, (P, 3))}
    kd0, ks0 = np.full((P, 3), 0.3), np.full((P, 3), 0.2)
    f = PixelFactors(pixels=np.arange(P), diffuse=d, specular=s, other=np.zeros((P, 3)), kd=kd0, ks=ks0,
                     alpha=10.0, position=rng.normal(size=(P, 3)), normal=np.tile([0, 0, 1.0], (P, 1)))
    kd_true = rng.uniform(0.1, 0.7, (P, 3))
    target = kd_true * d + ks0 * s[10.0]
    full = solve_pixels(f, target, display(target), alphas=(), modes=("diffuse",))
    half = solve_pixels(f, target, display(target), alphas=(), modes=("diffuse",), weight=np.full(P, 0.5))
    assert np.abs(full.kd - kd_true).max() < 1e-9
    assert np.abs((half.kd - kd0) - 0.5 * (full.kd - kd0)).max() < 1e-9     # measured 8.3e-17
    assert np.abs(half.target - 0.5 * (target + f.radiance_now)).max() < 1e-12
    # The specular option likewise.
    ks_true = rng.uniform(0.0, 0.5, (P, 3))
    target = kd0 * d + ks_true * s[10.0]
    full = solve_pixels(f, target, display(target), alphas=(), modes=("specular",))
    half = solve_pixels(f, target, display(target), alphas=(), modes=("specular",), weight=np.full(P, 0.5))
    assert np.abs((half.ks - ks0) - 0.5 * (full.ks - ks0)).max() < 1e-9
    # Weight 1 is the paint itself.
    one = solve_pixels(f, target, display(target), alphas=(), modes=("specular",), weight=np.ones(P))
    assert np.array_equal(one.ks, full.ks)


def test07_alpha_reaches_every_point_set():
    """With PRC, the exponent map is written into the G-buffer samples and the lumitexels' hit records
    (the bounce iteration's copy too), read through the material table's resolve, and reset restores them."""
    session = EditSession(CORNELL, EditSettings(caches=300, map_size=16), res=(32, 32))
    floor = session.names.index("floor")
    m = session.current_map(floor)
    s = session.surfaces.surface(floor)
    m.alpha_map = np.where((s.position[:, 0] < 0.0)[:, None], 3.0, 40.0).reshape(m.alpha_map.shape)
    before = session.render()
    session.set_map(floor, m)
    table = session.scene_data.materials
    sets = session.surfaces._sets
    assert len(sets) >= 2                                               # G-buffer and hit records
    for k, ps in enumerate(sets):
        lanes, idx = session.surfaces.lanes(floor, k)
        alpha = np.asarray(dr.gather(mi.Float, table.resolve(ps.points)[2], idx))
        x = np.asarray(dr.gather(mi.Point3f, ps.points.p, idx))[0]
        far = np.abs(x) > 2.0 / 16                                      # a texel away from the seam
        want = np.where(x < 0.0, 3.0, 40.0)
        assert np.abs(alpha - want)[far].max() < 1e-3, k                # bilinear texels: exact off the seam
    lum = session.renderer.lumitexels()
    sl = lum._slots.points
    slot_alpha = np.asarray(sl.alpha)
    rec = np.asarray(lum.pairs.order, dtype=np.int64)
    assert np.array_equal(slot_alpha, np.asarray(lum.bounce_records.points.alpha)[rec])
    after = session.render()
    assert np.abs(after - before).max() > 1e-3
    session.reset()
    for ps in sets:
        assert np.array_equal(np.asarray(ps.points.alpha), np.asarray(ps.alpha0))
    # The PRC bounce iteration restarts warm from the edited state and stops at its tolerance, as after
    # undoing a kd edit (measured 8.9e-4 for the floor's kd halved): not exact, far below the edit's change.
    assert np.abs(session.render() - before).max() < 0.1 * np.abs(after - before).max()   # change: measured 0.055


@pytest.mark.slow
def test08_box_written_renders_in_mitsuba(tmp_path):
    """The edited box (a red, glossy, sharp dot on the subdivided mesh) path-traced by Mitsuba (direct light,
    64 spp) shows the dot the session previewed: over the box's pixels Mitsuba and the approx preview agree,
    and in the dot Mitsuba changes as the preview does."""
    res = 64
    session = EditSession(CORNELL, EditSettings(caches=0, map_size=48), res=(res, res))
    box = session.names.index("box")
    gb = session.gbuffer
    p_img = gb.resolve(gb.points.p)
    ids = session.object_id_image()
    ys, xs = np.nonzero(ids == box)
    centre = p_img[ys[len(ys) // 2], xs[len(xs) // 2]]
    before = gb.resolve(session.base.direct_radiance())
    m, inside = _dot_map(session, box, centre, 0.12)
    m.ks = np.where(inside[:, None], 0.2, m.ks)
    m.alpha_map = np.where(inside[:, None], 3.0, m.alpha_map)
    m.kd = np.minimum(m.kd, 1.0 - m.ks)
    session.set_map(box, m)
    after = gb.resolve(session.base.direct_radiance())
    out = tmp_path / "ed"
    out.mkdir()
    write_edited_scene(session.description, {"box": m}, {"box": session.scene_data.shapes[box]}, out)
    settings = ReferenceSettings(spp=64, seed=3)
    ref_after = render_reference(reference.load_scene(out / "scene.xml", res=(res, res)), "direct", settings,
                                 progress=False).image
    ref_before = render_reference(reference.load_scene(CORNELL, res=(res, res)), "direct", settings,
                                  progress=False).image
    on_box = (ids == box) & (gb.resolve(gb.points.valid) == 1)
    dot = on_box & (np.linalg.norm(p_img - centre, axis=2) < 0.08)
    lum = np.array([0.2126, 0.7152, 0.0722])
    rel = np.abs(ref_after @ lum - after @ lum) / np.maximum(after @ lum, 1e-3)
    change_ref = (ref_after - ref_before)[dot].mean(axis=0)
    change_approx = (after - before)[dot].mean(axis=0)
    assert np.median(rel[on_box]) < 0.05                               # measured 0.0022
    assert np.abs(change_ref - change_approx).max() < 0.1 * np.abs(change_approx).max()   # measured 0.001


def test09_current_specular_uses_each_points_alpha():
    """pixel_factors' current specular term ``S_p(alpha_0)`` uses each sample's own exponent (its map's): on a
    uniform map it equals ``S`` at that exponent, direct and PRC glossy light alike; after a local exponent
    change it follows the change pixel by pixel."""
    session = EditSession(CORNELL, EditSettings(caches=300, map_size=16), res=(32, 32))
    wall = session.names.index("back_wall")
    mask = session.object_id_image() == wall
    f = pixel_factors(session, wall, mask, [80.0, 320.0])            # the back wall's alpha is 80
    assert np.abs(f.specular_current - f.specular[80.0]).max() < 1e-5 * np.abs(f.specular[80.0]).max()  # measured 0
    assert np.allclose(f.alpha_current, 80.0)
    m = session.current_map(wall)
    s = session.surfaces.surface(wall)
    left = (s.position[:, 0] < 0.0).reshape(m.alpha_map.shape[:-1])
    m.alpha_map[left] = 320.0
    session.set_map(wall, m)
    session.render()
    f = pixel_factors(session, wall, mask, [80.0, 320.0])
    x = f.position[:, 0]
    far_l, far_r = x < -0.2, x > 0.2                                  # away from the bilinear seam
    scale = np.abs(f.specular[320.0]).max()
    # (S(320) and S(80) differ there by up to 3.6e-2 of the scale: the check can tell them apart)
    assert np.abs(f.specular_current - f.specular[320.0])[far_l].max() < 1e-5 * scale                # measured 5e-15
    assert np.abs(f.specular_current - f.specular[80.0])[far_r].max() < 1e-5 * np.abs(f.specular[80.0]).max()  # 9e-10
    assert np.allclose(f.alpha_current[far_l], 320.0, rtol=1e-5)
