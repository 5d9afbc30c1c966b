"""The complex bundled scene ``scenes/gallery.xml`` (issue 14 item 1) and the light-inside-an-object check.

- test01: what the issue asks of the scene, counted on the loaded scene: >= 10 mesh objects from the shared
  data plus boxes, >= 300,000 triangles, >= 3 lights with a point and a spot light, a bitmap kd, glossy
  surfaces over alpha 10..500, exactly one translucent object and it is closed, no light inside an object,
  every object standing on the floor or on a box (its lowest point within 2 mm of the surface's top).
- test02: approx ``direct`` against the committed Mitsuba reference (tests/references/gallery_direct_64),
  whole image and away from shadow edges, the translucent object left out (its ``direct`` is volpath's
  single scattering, the ``translucent`` stage's business).
- test03 (slow): PRC ``full`` (1,500 caches) against Mitsuba's volpath ``full`` at 64x64.
- test04-06: a point or spot light inside a closed object (a cube, a sphere, a watertight OBJ mesh) is
  refused with a UserError naming the light, the object and the fix; the same light just outside, or in an
  open room, is accepted; :func:`reference.scene.lights_inside_shapes` against the closed-form answer.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

import reference
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.settings import ApproxSettings, GBufferSettings, PRCSettings
from matedit.app.compare import exact_light_samples, interior_mask, pixel_visibility, shadow_edge_mask
from matedit.core.errors import UserError
from matedit.core.metrics import relmse, relmse_map
from reference.lights import PointLight, SpotLight, scene_lights
from reference.render import ReferenceSettings, render_reference
from reference.scene import describe_scene, lights_inside_shapes

from . import reference_data
from .conftest import SCENES, scene_xml

GALLERY = SCENES / "gallery.xml"
SHARED_MESHES = ("gallery-ogre", "gallery-beast", "gallery-spot", "gallery-rocker-arm", "gallery-fandisk",
                 "gallery-teapot", "stanford-bunny")


def _translucent_pixels(renderer) -> np.ndarray:
    """Pixels whose majority object is translucent, grown by one pixel (their edges mix in the background)."""
    sd = renderer.scene_data
    ids = renderer.gbuffer().object_id_image()
    translucent = [i for i, s in enumerate(sd.shapes) if s.interior_medium() is not None]
    return binary_dilation(np.isin(ids, translucent), iterations=1)


def test01_the_scene_has_what_the_issue_asks():
    scene = reference.load_scene(GALLERY, res=(32, 32))
    shapes = list(scene.shapes())
    meshes = [s for s in shapes if s.is_mesh() and s.class_name() == "PLYMesh"]
    desc = describe_scene(GALLERY)
    files = {n.get("id"): [c.get("value") for c in n.children if c.get("name") == "filename"]
             for n in desc.root.iter() if n.tag == "shape"}
    from_shared = [s for s in meshes if any(f.endswith(tuple(m + ".ply" for m in SHARED_MESHES))
                                            for f in files[s.id()])]
    assert len(from_shared) >= 10                                    # 10
    assert len({files[s.id()][0] for s in from_shared}) == 7         # all seven shared meshes are used
    boxes = [s for s in shapes if s.class_name() == "Cube"]
    assert len(boxes) >= 2                                           # 3
    triangles = sum(int(s.face_count()) for s in meshes)
    assert triangles >= 300_000, triangles                           # 384,914

    lights = scene_lights(scene)
    assert len(lights) >= 3
    assert any(isinstance(light, PointLight) for light in lights)
    assert any(isinstance(light, SpotLight) for light in lights)
    assert lights_inside_shapes(scene) == []

    bsdfs = [n for n in desc.root.iter() if n.tag == "bsdf" and n.get("type") == "phong"]
    assert any(c.tag == "texture" and c.get("type") == "bitmap" and c.get("name") == "kd"
               for b in bsdfs for c in b.children)
    glossy = []
    for b in bsdfs:
        p = b.props()
        if p["ks"].tag == "rgb" and max(float(v) for v in p["ks"].get("value").split(",")) > 0:
            glossy.append(float(p["alpha"].get("value")))
    assert min(glossy) <= 10 and max(glossy) >= 500                  # 10 and 500
    assert len(set(glossy)) >= 8                                     # 11 distinct exponents in between

    translucent = [s for s in shapes if s.interior_medium() is not None]
    assert [s.id() for s in translucent] == ["rocker_arm"]           # load_scene checked it is closed

    # Everything stands on something: each object's lowest point lies on the floor (y = 0) or within 2 mm
    # above the top of a box, and inside that box's footprint.
    tops = {s.id(): np.array(s.bbox().max) for s in boxes}
    lows = {s.id(): np.array(s.bbox().min) for s in boxes}
    for s in from_shared + boxes:
        lo, hi = np.array(s.bbox().min), np.array(s.bbox().max)
        centre = (lo + hi) / 2
        under = [b for b in boxes if b.id() != s.id() and 0 <= lo[1] - tops[b.id()][1] <= 0.002
                 and np.all(lows[b.id()][[0, 2]] <= centre[[0, 2]]) and np.all(centre[[0, 2]] <= tops[b.id()][[0, 2]])]
        assert 0 <= lo[1] <= 0.002 or under, f"{s.id()} floats: lowest point at y = {lo[1]}"


# Measured (64x64, against the committed 4096-spp reference, the translucent object left out): at the
# default 2x2 samples per pixel the whole image errs 0.021 and 4.2e-4 away from shadow edges (66 % of the
# pixels): at 64x64 a pixel covers sub-pixel geometry of the 385k triangles and many parquet texels, which 4
# samples alias; at 8x8 samples 5.1e-4 and 1.1e-4. (A missing light or a wrong spot falloff: 1e-2 and more.)
def test02_direct_matches_committed_reference(save_images):
    ref = reference_data.BY_NAME["gallery_direct_64"]
    channels, meta = reference_data.load("gallery_direct_64")
    target = channels["RGB"]
    assert meta["noise_relmse"] < 3e-4                   # the reference's own noise: measured 1.3e-4
    scene = reference.load_scene(ref.scene_path, res=ref.res)
    renderer = ApproxRenderer(scene)
    image = renderer.render("direct").image
    assert np.isfinite(image).all()
    gb = renderer.gbuffer()
    keep = ~_translucent_pixels(renderer)
    exact_vis, _ = pixel_visibility(gb, exact_light_samples(renderer))
    away = shadow_edge_mask(exact_vis, 1) & interior_mask(gb) & keep
    err = relmse_map(image, target)
    print("gallery direct relMSE", err[keep].mean(), "away from edges", err[away].mean(), "fraction", away.mean())
    save_images(approx=image, reference=target, relmse=err)
    assert away.mean() > 0.5                             # measured 0.66
    assert err[keep].mean() < 0.04                       # measured 0.021
    assert err[away].mean() < 1e-3                       # measured 4.2e-4

    fine = ApproxRenderer(scene, ApproxSettings(gbuffer=GBufferSettings(subpixel=8))).render("direct").image
    err_fine = relmse_map(fine, target)
    print("gallery direct relMSE with 8x8 samples", err_fine[keep].mean(), "away", err_fine[away].mean())
    save_images(approx_8x8=fine, relmse_8x8=err_fine)
    assert err_fine[keep].mean() < 1.2e-3                # measured 5.1e-4
    assert err_fine[away].mean() < 3e-4                  # measured 1.1e-4


_PRC_RES = 64


@pytest.mark.slow
def test03_prc_full_against_path_tracing(save_images):
    """PRC `full` (1,500 caches, 16x16 lumitexels) against volpath `full` (256 spp) at 64x64.

    Measured: relMSE 0.0375 over the image (the reference's own noise 0.0137), 0.144 on the translucent
    rocker arm (thinner than translucent.xml's creature and lit by a spot light), mean 0.993 of the
    reference's.
    """
    scene = reference.load_scene(GALLERY, res=(_PRC_RES, _PRC_RES))
    renderer = PRCRenderer(scene, prc=PRCSettings(caches=1500, lumitexel_size=16, bounce_size=16))
    out = renderer.render("full")
    ref = render_reference(scene, "full", ReferenceSettings(spp=256, seed=1), progress=False)
    assert np.isfinite(out.image).all()
    mask = out.channels["translucent_mask"] > 0.99
    err_all, err_obj = relmse(out.image, ref.image), relmse(out.image, ref.image, mask=mask)
    print("gallery PRC full relMSE", err_all, "translucent object", err_obj, "reference noise", ref.noise_relmse,
          "mean ratio", out.image.mean() / ref.image.mean())
    save_images(approx=out.image, reference=ref.image)
    assert mask.sum() > 20
    assert err_all < 0.06                                # measured 0.0375
    assert err_obj < 0.25                                # measured 0.144
    assert 0.9 < out.image.mean() / ref.image.mean() < 1.1   # measured 0.993


# --- a light inside an object -----------------------------------------------------------------------------
_OCTAHEDRON = """v 1 0 0\nv -1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nv 0 0 -1
f 1 3 5\nf 3 2 5\nf 2 4 5\nf 4 1 5\nf 3 1 6\nf 2 3 6\nf 4 2 6\nf 1 4 6
"""


def _point(ident, x, y, z):
    return (f'<emitter type="point" id="{ident}"><point name="position" x="{x}" y="{y}" z="{z}"/>'
            f'<rgb name="intensity" value="5"/></emitter>')


def _spot(ident, origin, target):
    return (f'<emitter type="spot" id="{ident}"><transform name="to_world">'
            f'<lookat origin="{origin}" target="{target}" up="0, 1, 0"/></transform>'
            f'<rgb name="intensity" value="5"/></emitter>')


def _phong(ident):
    return (f'<bsdf type="phong" id="{ident}_bsdf"><rgb name="kd" value="0.5"/><rgb name="ks" value="0.2"/>'
            f'<float name="alpha" value="20"/></bsdf>')


def _objects(tmp_path):
    """A cube, a sphere and a watertight octahedron mesh (OBJ) beside each other above the floor."""
    (tmp_path / "octa.obj").write_text(_OCTAHEDRON)
    return (f'<shape type="cube" id="crate"><transform name="to_world"><scale value="0.3"/>'
            f'<translate x="-0.8" y="0" z="0.5"/></transform>{_phong("crate")}</shape>'
            f'<shape type="sphere" id="ball"><point name="center" x="0" y="0" z="0.5"/>'
            f'<float name="radius" value="0.3"/>{_phong("ball")}</shape>'
            f'<shape type="obj" id="gem"><string name="filename" value="octa.obj"/><transform name="to_world">'
            f'<scale value="0.35"/><translate x="0.8" y="0" z="0.5"/></transform>{_phong("gem")}</shape>')


@pytest.mark.parametrize("light, obj", [
    (_point("lamp", -0.8, 0.1, 0.55), "crate"),
    (_point("lamp", 0.05, -0.1, 0.5), "ball"),
    (_point("lamp", 0.82, 0.05, 0.5), "gem"),
    (_spot("lamp", "0.8, 0.0, 0.45", "0, 0, 0"), "gem"),
])
def test04_light_inside_an_object_is_refused(write_scene, tmp_path, light, obj):
    path = write_scene(scene_xml(_objects(tmp_path), emitters=_point("key", 0, 0, 2) + light))
    with pytest.raises(UserError) as exc:
        reference.load_scene(path)
    msg = str(exc.value)
    assert "light 'lamp'" in msg and f"inside the object '{obj}'" in msg and "move the light" in msg
    assert f"{path}:" in msg                                       # names the file and the light's line
    scene = reference.load_scene(path, validate=False)
    found = lights_inside_shapes(scene)
    assert [(light_id, shape_id) for light_id, shape_id, _, _ in found] == [("lamp", obj)]
    assert found[0][3] >= 0.95                                     # measured 0.98 - 1.0


@pytest.mark.parametrize("light", [
    _point("lamp", -0.8, 0.1, 0.85),          # just above the crate's top face (z = 0.8)
    _point("lamp", 0.0, 0.0, 0.85),           # just outside the ball (radius 0.3 round z = 0.5)
    _point("lamp", 0.8, 0.0, 0.9),            # just outside the octahedron (its tip at z = 0.85)
    _spot("lamp", "0, 1.5, 1.5", "0, 0, 0"),
])
def test05_light_outside_every_object_is_accepted(write_scene, tmp_path, light):
    path = write_scene(scene_xml(_objects(tmp_path), emitters=_point("key", 0, 0, 2) + light))
    scene = reference.load_scene(path)
    assert lights_inside_shapes(scene) == []


def test06_walls_around_a_light_are_not_an_object(tmp_path):
    """Bundled scenes: the lights sit in rooms of open rectangles (each crossed by fewer than half the rays),
    so no scene counts as a light inside an object; the gallery's ceiling light moved into its closed centre
    plinth, its nearly closed scanned bunny (holes in the base) or its translucent rocker arm does."""
    for name in ("cornell.xml", "bunny.xml", "translucent.xml", "twins.xml", "gallery.xml"):
        assert lights_inside_shapes(reference.load_scene(SCENES / name, res=(16, 16), validate=False)) == []
    text = GALLERY.read_text()
    for sub in ("meshes/", "textures/"):                  # the copy in tmp_path reads the bundled assets
        text = text.replace(f'value="{sub}', f'value="{SCENES / sub}/')
    for where, obj in (('x="0" y="0.35" z="-1.35"', "plinth_centre"), ('x="1.25" y="0.75" z="0.05"', "bunny"),
                       ('x="0.05" y="0.1" z="-0.3"', "rocker_arm")):
        path = tmp_path / f"gallery_{obj}.xml"
        path.write_text(text.replace('x="0" y="2.2" z="0.5"', where))
        with pytest.raises(UserError, match=f"light 'ceiling_light' at .* lies inside the object '{obj}'"):
            reference.load_scene(path, res=(16, 16))


def test07_a_closed_room_round_the_camera_is_not_an_object(write_scene, tmp_path):
    """A room modelled as one closed cube round camera and lights is what the camera looks at from inside:
    accepted; a light inside an object in that room is still refused."""
    room = f'<shape type="cube" id="room"><transform name="to_world"><scale value="6"/></transform>{_phong("room")}</shape>'
    path = write_scene(scene_xml(_objects(tmp_path) + room, emitters=_point("key", 0, 0, 2)))
    assert lights_inside_shapes(reference.load_scene(path)) == []
    path = write_scene(scene_xml(_objects(tmp_path) + room, emitters=_point("key", 0, 0, 2)
                                 + _point("lamp", 0.05, -0.1, 0.5)), name="inside.xml")
    with pytest.raises(UserError, match="light 'lamp' at .* lies inside the object 'ball'"):
        reference.load_scene(path)
