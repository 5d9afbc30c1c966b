"""Stage ``gbuffer`` (approx/gbuffer.py, approx/surface.py, approx/scene_data.py) against Mitsuba's AOVs.

What each test establishes:

- test01: the film positions are the stratum centres of every pixel, pixel-major, top row first.
- test02: object ids are indices in ``scene.shapes()``, also for two objects with equal BSDFs, and map to
  Mitsuba's ``shape_index`` AOV.
- test03: position, shading normal and albedo of the box-filtered G-buffer match the committed ``aov``
  reference of ``scenes/cornell.xml`` (interior pixels to the reference's own noise; edges to the coverage
  error of 2x2 point samples), and the shape index matches a live ``aov`` render.
- test04: textured parameters (bitmap, mesh_attribute) are evaluated per hit, as Mitsuba's albedo AOV.
- test05: pixels that see nothing are invalid and zero; a degenerate-triangle mesh gives finite output.
- test06: the G-buffer is deterministic and settings are validated.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.gbuffer import film_positions, render_gbuffer
from approx.pipeline import ApproxRenderer
from approx.scene_data import INVALID_OBJECT, SceneData
from approx.settings import GBufferSettings
from matedit.app.compare import gbuffer_metrics, gbuffer_reference, interior_mask
from matedit.core.errors import UserError

from . import reference_data
from .conftest import phong_xml, scene_xml


def T():
    return mi.ScalarTransform4f()


def phong(kd=0.5, ks=0.2, alpha=20.0):
    return {"type": "phong", "kd": kd if isinstance(kd, dict) else {"type": "rgb", "value": kd},
            "ks": {"type": "rgb", "value": ks}, "alpha": alpha}


def camera(res=32, origin=(0, 0, 4), fov=40.0):
    return {"type": "perspective", "fov": fov, "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}


def test01_film_positions_are_stratum_centres():
    pos = np.array(film_positions(3, 2, 2)).T                 # (3 * 2 * 4, 2)
    assert pos.shape == (24, 2)
    # Pixel (x=1, y=0) is the second pixel; its samples are contiguous, row of strata by row.
    px = pos[4:8]
    assert np.allclose(px, [[(1 + 0.25) / 3, 0.25 / 2], [(1 + 0.75) / 3, 0.25 / 2],
                            [(1 + 0.25) / 3, 0.75 / 2], [(1 + 0.75) / 3, 0.75 / 2]])
    # Top row first: the last pixel is (x=2, y=1), bottom right.
    assert np.allclose(pos[-1], [(2 + 0.75) / 3, (1 + 0.75) / 2])
    assert np.allclose(np.array(film_positions(4, 4, 1)).T[0], [0.125, 0.125])


def test02_object_ids_are_shape_indices(write_scene):
    # Two spheres with equal BSDFs must stay two objects (DESIGN.md section 2).
    spheres = "".join(f'<shape type="sphere" id="s{i}"><point name="center" x="{x}" y="0" z="0.3"/>'
                      f'<float name="radius" value="0.3"/>{phong_xml()}</shape>' for i, x in enumerate((-0.5, 0.5)))
    scene = reference.load_scene(write_scene(scene_xml(spheres, width=48, height=48)))
    sd = SceneData.from_scene(scene)
    assert sd.names == ["floor", "s0", "s1"] and sd.object_count == 3
    gb = render_gbuffer(sd, GBufferSettings(subpixel=1))
    ids = np.array(gb.points.object_id).reshape(48, 48)
    assert ids[24, 12] == 1 and ids[24, 36] == 2 and ids[10, 10] == 0 and ids[1, 1] == INVALID_OBJECT
    # The ids map to Mitsuba's shape_index AOV (registry ids) through SceneData.registry_ids.
    aov = np.array(mi.load_dict({"type": "aov", "aovs": "s:shape_index"}).render(scene, spp=1))[..., 0]
    assert aov[1, 1] == 0                                # a miss: null shape pointer
    for y, x in ((24, 12), (24, 36), (10, 10)):
        assert aov[y, x] == sd.registry_ids[ids[y, x]]
    # Per pixel (2x2 samples): the majority object.
    pixel_ids = ApproxRenderer(scene).render("gbuffer").channels["object_id"]
    assert pixel_ids.dtype == np.uint32
    assert pixel_ids[24, 12] == 1 and pixel_ids[24, 36] == 2 and pixel_ids[10, 10] == 0
    assert pixel_ids[1, 1] == INVALID_OBJECT
    assert sd.object_index("s1") == 2 and sd.object_index(1) == 1
    with pytest.raises(UserError, match="no shape"):
        sd.object_index("nope")


def test03_cornell_matches_committed_aov_reference(save_images):
    ref = reference_data.BY_NAME["cornell_gbuffer_64"]
    channels, meta = reference_data.load(ref.name)
    scene = reference.load_scene(ref.scene_path, res=ref.res)
    renderer = ApproxRenderer(scene)
    result = renderer.render("gbuffer")
    gb = renderer.gbuffer()
    approx_images = {"kd": result.image, **result.channels}
    # shape_index holds registry ids of *this* process: render it live (cheap) instead of committing it.
    live = gbuffer_reference(scene, spp=64)
    aov = {"kd": channels["RGB"], "position": channels["position"], "normal": channels["normal"],
           "shape_index": live["shape_index"], "halves": live["halves"]}
    interior = interior_mask(gb)
    save_images(approx_kd=result.image, reference_kd=channels["RGB"], approx_normal=result.channels["normal"],
                reference_normal=channels["normal"])
    m = gbuffer_metrics(approx_images, aov, interior)
    print("gbuffer metrics:", m, "reference noise:", meta["position_noise"], meta["normal_noise"])
    assert m["interior_fraction"] > 0.6                     # measured 0.64
    # Interior pixels: what is left is the reference's own noise (4096 random samples per pixel). A sample
    # grid shifted by a quarter pixel gives 7.7e-3 and 0.033 degrees.
    assert m["position_mae"]["interior"] < 6e-4             # measured 1.9e-4
    assert m["normal_deg"]["interior"] < 0.01               # measured 8.4e-4 degrees
    assert m["kd_mae"]["interior"] < 1e-5                   # measured 3.5e-7: kd is exact (constants)
    assert m["shape_index_mismatch"]["interior"] == 0.0     # measured 0
    # Edge pixels: 2x2 point samples against the true coverage (a quarter-pixel shift: 0.037 and 0.026).
    assert m["position_mae"]["edges"] < 0.028               # measured 0.018
    assert m["kd_mae"]["edges"] < 0.022                     # measured 0.0165


def test04_textured_parameters_match_albedo_aov(tmp_path):
    # A floor with a bitmap kd (4x4 texels, bilinear) and a triangle whose kd is a per-vertex attribute.
    texels = np.random.default_rng(1).uniform(0.05, 0.6, size=(4, 4, 3)).astype(np.float32)
    mesh = mi.Mesh("tri", 3, 1, has_vertex_normals=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = [-0.6, -0.6, 0.5, 0.6, -0.6, 0.5, 0.0, 0.6, 0.5]
    params["faces"] = [0, 1, 2]
    params.update()
    mesh.add_attribute("vertex_kd", 3, [0.6, 0.1, 0.1, 0.1, 0.6, 0.1, 0.1, 0.1, 0.6])
    scene = mi.load_dict({
        "type": "scene",
        "floor": {"type": "rectangle", "to_world": T().scale(1.5),
                  "bsdf": phong(kd={"type": "bitmap", "data": mi.TensorXf(texels), "raw": True}, ks=0.1)},
        "tri": {"type": "ply", "filename": str(_write_mesh(mesh, tmp_path)),
                "bsdf": phong(kd={"type": "mesh_attribute", "name": "vertex_kd"}, ks=0.1)},
        "light": {"type": "point", "position": [0, 0, 2], "intensity": {"type": "rgb", "value": 1.0}},
        "sensor": camera(32),
    }, optimize=False)
    renderer = ApproxRenderer(scene)
    assert renderer.scene_data.materials.textured[:, 0].all()      # kd textured on both objects
    result = renderer.render("gbuffer")
    aov = gbuffer_reference(scene, spp=256)
    inside = interior_mask(renderer.gbuffer())
    err = np.abs(result.image - aov["kd"]).max(axis=-1)
    print("textured kd: max interior error", err[inside].max(), "interior fraction", inside.mean())
    assert inside.mean() > 0.6                                     # measured 0.86
    # Both vary (piecewise) linearly within a pixel, so box means of 2x2 stratum centres are nearly exact:
    # what is left is the reference's noise and bilinear kinks. A wrong texel or the wrong object's kd would
    # be off by about the spread of the texels (standard deviation 0.16).
    assert err[inside].max() < 6e-3                                 # measured 2.6e-3
    # Both textures really vary over the image.
    assert result.image[inside].std(axis=0).min() > 0.05


def _write_mesh(mesh, folder):
    path = folder / "tri.ply"
    mesh.write_ply(str(path))
    return path


def test05_background_and_degenerate_triangles(tmp_path, write_scene):
    # Half the view is empty; the mesh has a zero-area face (repeated vertex) and a sliver.
    import trimesh
    vertices = np.array([[-0.5, -0.5, 0.2], [0.5, -0.5, 0.2], [0.0, 0.5, 0.2], [0.0, 0.5, 0.2], [0.2, 0.5, 0.2],
                         [0.2 + 1e-9, 0.5, 0.2]])
    faces = np.array([[0, 1, 2], [2, 3, 1], [2, 4, 5]])
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "degenerate.ply")
    shape = f'<shape type="ply" id="degenerate"><string name="filename" value="degenerate.ply"/>{phong_xml()}</shape>'
    text = scene_xml(shape, width=32, height=32).replace(
        '<lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>',
        '<lookat origin="0, -2.5, 1.2" target="0, 0, 0.4" up="0, 0, 1"/>')
    scene = reference.load_scene(write_scene(text))
    renderer = ApproxRenderer(scene)
    gb = renderer.gbuffer()
    valid = np.array(gb.points.valid)
    assert 0.1 < valid.mean() < 0.9                            # floor and mesh below, sky above
    for field in ("p", "n", "ng", "kd", "ks", "alpha", "uv"):
        value = np.array(getattr(gb.points, field))
        assert np.isfinite(value).all(), field
        if field != "alpha":
            assert (value[..., ~valid] == 0).all(), field     # misses are zero
    ids = np.array(gb.points.object_id)
    assert (ids[~valid] == INVALID_OBJECT).all() and (ids[valid] < 2).all()
    for stage in ("gbuffer", "shadow", "direct"):
        result = renderer.render(stage)
        assert np.isfinite(result.image).all() and all(np.isfinite(c).all() for c in result.channels.values())
    # Sky pixels (top rows) are black and uncovered.
    direct = renderer.render("direct")
    assert (direct.channels["coverage"][:3] == 0).all() and (direct.image[:3] == 0).all()


def test06_deterministic_and_validated(write_scene):
    scene = reference.load_scene(write_scene(scene_xml()))
    sd = SceneData.from_scene(scene)
    a = render_gbuffer(sd)
    b = render_gbuffer(sd)
    assert np.array_equal(np.array(a.points.p), np.array(b.points.p))
    assert a.spp == 4 and a.size == 32 * 32 * 4
    for bad in (0, 17, 2.5):
        with pytest.raises(UserError, match="subpixel"):
            GBufferSettings(subpixel=bad).validate()
    dr.sync_thread()
