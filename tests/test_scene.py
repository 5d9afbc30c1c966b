"""Scene loading and validation (DESIGN.md section 3): what is refused, how, and what loads."""
from __future__ import annotations

import numpy as np
import pytest

import reference
from matedit.core.errors import UserError
from reference.scene import closed_mesh_defects, describe_scene, load_scene, parse_resolution, scene_hash

from .conftest import SCENES, phong_xml, scene_xml


def refused(path, *fragments):
    """Loading ``path`` raises one UserError whose one-line message names the file and every fragment."""
    with pytest.raises(UserError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert str(path) in msg and "Fix:" in msg, msg
    for f in fragments:
        assert f in msg, msg
    return msg


# --- test01: what loads ---------------------------------------------------------------------------------
def test01_minimal_scene_loads(write_scene):
    scene = load_scene(write_scene(scene_xml()))
    assert [s.id() for s in scene.shapes()] == ["floor"]
    assert scene.sensors()[0].film().size().x == 32


@pytest.mark.parametrize("name", ["cornell.xml", "translucent.xml", "bunny.xml"])
def test01_bundled_scenes_load(name):
    path = SCENES / name
    if not path.exists():
        pytest.skip(f"{name} not bundled yet")
    scene = load_scene(path)
    ids = [s.id() for s in scene.shapes()]
    assert len(ids) == len(set(ids)) >= 6, ids  # one shape per object, none merged
    assert len(scene.emitters()) >= 1


def test02_equal_bsdfs_stay_separate_shapes(write_scene):
    """mi.load_file's default optimisation merges meshes with equal BSDFs; the editor needs them apart."""
    cubes = "".join(
        f'<shape type="cube" id="box{i}"><transform name="to_world"><scale value="0.2"/>'
        f'<translate x="{x}"/></transform>{phong_xml()}</shape>' for i, x in enumerate((-0.5, 0.5)))
    scene = load_scene(write_scene(scene_xml(cubes)))
    assert sorted(s.id() for s in scene.shapes()) == ["box0", "box1", "floor"]


def test03_resolution_override(write_scene):
    scene = load_scene(write_scene(scene_xml()), res=(48, 24))
    size = scene.sensors()[0].film().size()
    assert (size.x, size.y) == (48, 24)
    assert parse_resolution("512x256") == (512, 256)
    for bad in ("0x10", "10", "axb", "-5x5"):
        with pytest.raises(UserError, match="--res"):
            parse_resolution(bad)


def test04_relative_mesh_paths_resolve_against_the_scene(write_scene, tmp_path):
    import trimesh
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(subdivisions=1).export(tmp_path / "meshes" / "ball.ply")
    shape = f'<shape type="ply" id="ball"><string name="filename" value="meshes/ball.ply"/>{phong_xml()}</shape>'
    scene = load_scene(write_scene(scene_xml(shape)))
    assert "ball" in [s.id() for s in scene.shapes()]


def test05_scene_hash_tracks_assets(write_scene, tmp_path):
    import trimesh
    mesh = tmp_path / "m.ply"
    trimesh.creation.box().export(mesh)
    path = write_scene(scene_xml(f'<shape type="ply" id="m"><string name="filename" value="m.ply"/>'
                                 f'{phong_xml()}</shape>'))
    h0 = scene_hash(path)
    assert h0 == scene_hash(path)
    trimesh.creation.icosphere().export(mesh)
    assert scene_hash(path) != h0  # changing a referenced mesh changes the hash


# --- test06..: what is refused ---------------------------------------------------------------------------
def test06_missing_scene_file(tmp_path):
    refused(tmp_path / "nope.xml", "not found")


def test07_malformed_xml(write_scene):
    path = write_scene(scene_xml().replace("</sensor>", "</sensr>"))
    refused(path, "not well-formed", ":")


@pytest.mark.parametrize("element,fragment", [
    ('<emitter type="area"><rgb name="radiance" value="1"/></emitter>', 'emitter type="area"'),
    ('<shape type="sphere" id="s"><bsdf type="roughplastic"/></shape>', 'bsdf type="roughplastic"'),
    ('<shape type="sphere" id="s"><bsdf type="diffuse"/></shape>', 'bsdf type="diffuse"'),
    ('<emitter type="envmap"><string name="filename" value="x.exr"/></emitter>', 'emitter type="envmap"'),
    ('<shape type="serialized" id="s"/>', 'shape type="serialized"'),
    ('<include filename="other.xml"/>', "<include>"),
])
def test08_disallowed_plugins(write_scene, element, fragment):
    refused(write_scene(scene_xml(extra=element)), fragment, "not allowed")


def test09_kd_plus_ks_above_one(write_scene):
    shape = f'<shape type="sphere" id="ball">{phong_xml(kd="0.6, 0.5, 0.5", ks="0.5, 0.2, 0.2")}</shape>'
    msg = refused(write_scene(scene_xml(shape)), "kd + ks", "exceeds 1", "channel R")
    assert "never rescales" in msg


@pytest.mark.parametrize("alpha", ["0", "-3", "nan"])
def test10_alpha_not_positive(write_scene, alpha):
    shape = f'<shape type="sphere" id="ball">{phong_xml(alpha=alpha)}</shape>'
    refused(write_scene(scene_xml(shape)), "alpha", "> 0" if alpha != "nan" else "not a finite number")


def test11_kd_outside_unit_range(write_scene):
    shape = f'<shape type="sphere" id="ball">{phong_xml(kd="-0.1, 0.2, 0.2", ks="0")}</shape>'
    refused(write_scene(scene_xml(shape)), "outside [0, 1]")


def test12_missing_mesh_file(write_scene):
    shape = f'<shape type="obj" id="m"><string name="filename" value="meshes/gone.obj"/>{phong_xml()}</shape>'
    refused(write_scene(scene_xml(shape)), "missing file", "gone.obj")


def test13_shape_without_bsdf(write_scene):
    refused(write_scene(scene_xml('<shape type="sphere" id="bare"/>')), "bare", "0 BSDFs")


TRANSLUCENT = ('<bsdf type="null"/><medium type="homogeneous" name="interior">'
               '<rgb name="albedo" value="{albedo}"/><rgb name="sigma_t" value="{sigma_t}"/>'
               '<float name="scale" value="20"/></medium>')


def test14_translucent_closed_shapes_load(write_scene, tmp_path):
    """A seamed but watertight mesh (vertices split at UV seams) counts as closed."""
    import trimesh
    box = trimesh.creation.box()
    # Unmerge every triangle's vertices: a 'triangle soup' of a closed box, as UV seams produce.
    soup = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3), process=False)
    soup.export(tmp_path / "soup.ply")
    medium = TRANSLUCENT.format(albedo="0.95", sigma_t="1")
    shapes = (f'<shape type="sphere" id="ball">{medium}</shape>'
              f'<shape type="ply" id="soup"><string name="filename" value="soup.ply"/>{medium}</shape>')
    scene = load_scene(write_scene(scene_xml(shapes)))
    assert sum(s.interior_medium() is not None for s in scene.shapes()) == 2


def test15_open_mesh_as_translucent_object(write_scene, tmp_path):
    import trimesh
    box = trimesh.creation.box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[2:], process=False)  # one side missing
    open_box.export(tmp_path / "open.ply")
    medium = TRANSLUCENT.format(albedo="0.95", sigma_t="1")
    shape = f'<shape type="ply" id="open"><string name="filename" value="open.ply"/>{medium}</shape>'
    refused(write_scene(scene_xml(shape)), "not a closed surface", "4 boundary edges")  # a square hole: 4 edges


def test16_bunny_as_translucent_object(write_scene):
    """The scanned bunny has holes in its base: refused as a translucent object."""
    bunny = SCENES / "meshes" / "stanford-bunny.ply"
    if not bunny.exists():
        pytest.skip("bunny mesh not bundled yet")
    medium = TRANSLUCENT.format(albedo="0.95", sigma_t="1")
    shape = f'<shape type="ply" id="bunny"><string name="filename" value="{bunny}"/>{medium}</shape>'
    refused(write_scene(scene_xml(shape)), "bunny", "not a closed surface", "boundary edges")


@pytest.mark.parametrize("albedo,sigma_t,fragment", [
    ("1.2", "1", "albedo"), ("-0.1", "1", "albedo"), ("0.9", "0", "sigma_t"), ("0.9", "-1", "sigma_t"),
    ("0.9", "20", "scale")])
def test17_bad_medium(write_scene, albedo, sigma_t, fragment):
    shape = f'<shape type="sphere" id="ball">{TRANSLUCENT.format(albedo=albedo, sigma_t=sigma_t)}</shape>'
    refused(write_scene(scene_xml(shape)), fragment)


def test18_null_bsdf_without_medium_and_open_translucent_analytic(write_scene):
    refused(write_scene(scene_xml('<shape type="sphere" id="ghost"><bsdf type="null"/></shape>')),
            "null BSDF but no interior medium")
    medium = TRANSLUCENT.format(albedo="0.9", sigma_t="0.5")
    refused(write_scene(scene_xml(f'<shape type="disk" id="flat">{medium}</shape>')), "not closed")


def test19_sensor_requirements(write_scene):
    refused(write_scene(scene_xml().replace('<rfilter type="box"/>', "")), "rfilter")
    text = scene_xml()
    two = text.replace("</scene>", text[text.index("<sensor"):text.index("</sensor>") + 9] + "</scene>")
    refused(write_scene(two), "2 sensors")


def test20_closed_mesh_defects_counts():
    import trimesh
    ico = trimesh.creation.icosphere(subdivisions=2)
    assert closed_mesh_defects(ico.vertices, ico.faces) == (0, 0)
    assert closed_mesh_defects(ico.vertices, ico.faces[1:]) == (3, 0)  # one triangle removed: 3 open edges
    fin = np.vstack([ico.faces, ico.faces[:1]])  # a duplicated face makes its edges non-manifold
    assert closed_mesh_defects(ico.vertices, fin)[1] == 3


def test21_describe_scene_keeps_lines(write_scene):
    desc = describe_scene(write_scene(scene_xml()))
    assert desc.lines_by_id["floor"] > 1
    assert reference.use_variant() == "llvm_ad_rgb"


# --- test22-24: numbers that are not numbers, films too large, scenes without light --------------------
@pytest.mark.parametrize("bad", ["nan, 0.3, 0.3", "0.3, inf, 0.3", "-inf"])
def test22_non_finite_numbers_are_refused_at_load(write_scene, bad):
    """NaN/Inf anywhere (a kd, a light's intensity, a transform) is refused like alpha = inf, naming the
    element and its line: it would otherwise reach the images."""
    refused(write_scene(scene_xml(phong_xml(kd=bad).join(['<shape type="sphere" id="ball">', '</shape>']))),
            "kd", "not a finite number")
    emit = f'<emitter type="point"><point name="position" x="0" y="0" z="2"/><rgb name="intensity" value="{bad}"/></emitter>'
    refused(write_scene(scene_xml(emitters=emit), "light.xml"), "intensity", "not a finite number")
    token = next(t.strip() for t in bad.split(",") if "n" in t)          # the nan / inf of the case
    moved = (f'<shape type="sphere" id="ball"><transform name="to_world"><translate x="{token}"/>'
             f'</transform>{phong_xml()}</shape>')
    refused(write_scene(scene_xml(moved), "moved.xml"), "translate", "not a finite number")


def test23_film_larger_than_the_resolution_limit(write_scene):
    """A film of 100000 x 100000 from the scene file is refused before anything is allocated, as --res
    is (same limit); the message names the film's line and the limit."""
    text = scene_xml().replace('<integer name="width" value="32"/>', '<integer name="width" value="100000"/>')
    path = write_scene(text)
    msg = refused(path, "width", "16384")
    assert "--res" in msg
    assert load_scene(path, res=(16, 16)).sensors()[0].film().size().x == 16      # --res overrides it
    with pytest.raises(UserError, match="16384"):
        parse_resolution("20000x10")


def test24_scene_without_light_warns(write_scene):
    """A scene with no emitter loads (it is legal) but says that every render of it is black."""
    with pytest.warns(UserWarning, match="no light"):
        load_scene(write_scene(scene_xml(emitters="")))
