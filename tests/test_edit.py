"""The editor end to end on small renders (direct light only unless said: fast).

- test01: the direct solve is exact on its own linear model (factors built by hand).
- test02: a direct edit of the Cornell left wall reaches the paint in the approx after-render, writes a
  scene that loads back (validated) and whose bitmap is admissible; the input scene is untouched.
- test03: `matedit edit` refuses a non-empty OUTDIR and bad paint with exit 2 and writes nothing.
- test04: the indirect edit (scenes/paint/cornell_back_wall_reflection_red.json): the back wall's reflection
  of the left wall turns red by editing the left wall; the back wall's BRDF is unchanged; a Mitsuba re-render
  moves towards the paint (64 px, 1,500 caches, 128 spp).
- test05: a stroke over several objects solves each one for itself; an unreachable colour keeps an admissible
  BRDF and warns with the residual.
- test06: every bad input through the CLI (wrong size, no alpha, unreadable, bad schema, empty, missing, only
  on the background, indirect without caches, unknown source): exit 2, one message naming it and the fix,
  nothing written.
- test07: ``matedit edit --verify`` end to end (direct and indirect), its sidecar recording the settings.
- test08: a mesh gets a per-vertex map that renders back as the session rendered it.
- test09: the editor's settings: defaults with one home (the CLI's defaults are theirs), validation.
- test10: paint from image editors through the CLI: ``--base`` on a ``matedit render`` PNG and a painted copy
  edits exactly the painted pixels; every bad input of it (alpha below the threshold, a threshold outside
  (0, 1], a base of the wrong size, a base identical to the paint, --base with strokes): exit 2, one message,
  nothing written.
- test11: the bundled soft-brush PNG (scenes/paint/cornell_floor_soft_dot.png) end to end with ``--verify``:
  its 81 painted pixels (alpha >= 0.5) are the mask, not its halo, and the Mitsuba re-render moves towards
  the paint there.
"""
from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from PIL import Image

import reference
from approx.settings import PRCSettings
from edit.paint import paint_from_arrays, rasterize_strokes
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import EditSettings, Similarity
from edit.solve import PixelFactors, solve_pixels
from edit.verify import verify_edit
from matedit.app.cli import main
from matedit.app.edit_command import add_parser
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.imageio import read_exr
from matedit.core.metrics import delta_e2000
from reference.render import ReferenceSettings, render_reference
from reference.scene import describe_scene
from tests.conftest import scene_xml

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"


def test01_solve_linear_model():
    rng = np.random.default_rng(0)
    P = 50
    d = rng.uniform(0.2, 0.6, (P, 3))
    s = {10.0: rng.uniform(0.0, 0.3, (P, 3)), 40.0: rng.uniform(0.0, 0.3, (P, 3))}
    kd_true = rng.uniform(0.1, 0.8, (P, 3))
    other = np.zeros((P, 3))
    target = kd_true * d
    f = PixelFactors(pixels=np.arange(P), diffuse=d, specular=s, other=other, kd=np.full((P, 3), 0.5),
                     ks=np.zeros((P, 3)), alpha=10.0, position=rng.normal(size=(P, 3)),
                     normal=np.tile([0, 0, 1.0], (P, 1)))
    sol = solve_pixels(f, target, display(target), alphas=(40.0,))
    assert sol.option == "diffuse"
    assert np.allclose(sol.kd, kd_true, atol=1e-9) and np.max(sol.delta_e) < 1e-6
    # Unreachable: twice as bright as kd = 1 allows -> clamped, warned through `clamped`.
    sol = solve_pixels(f, 2.0 * d, display(2.0 * d), alphas=(40.0,), modes=("diffuse",))
    assert np.all(sol.kd <= 1.0) and sol.clamped.mean() > 0.5


def _hash(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test02_direct_edit_left_wall(tmp_path):
    before_hash = _hash(CORNELL)
    session = EditSession(CORNELL, EditSettings(caches=0, map_size=32), res=(48, 48))
    mask, srgb = rasterize_strokes([{"points": [[6, 20], [8, 28]], "radius": 2, "color": "#6a1810"}], 48, 48)
    paint = paint_from_arrays(mask, srgb)
    result = session.apply_paint(paint, mode="direct", reach="object", refine=1)   # the whole wall
    lw = session.names.index("left_wall")
    assert [e.name for e in result.edits] == ["left_wall"]
    assert result.painted_delta_e["left_wall"] < 1.0
    assert np.all(np.isfinite(result.after))
    m = session.maps[lw]
    assert m.kd.shape == (32, 32, 3) and (m.kd + m.ks).max() <= 1.0 + 1e-6
    assert m.kd[..., 1].mean() < 0.3           # the wall turned red
    out = tmp_path / "edited"
    out.mkdir()
    write_edited_scene(session.description, {"left_wall": m}, {}, out)
    scene = reference.load_scene(out / "scene.xml", res=(48, 48))
    assert len(scene.shapes()) == len(session.names)
    # The written scene renders the same edit in a fresh approx renderer (bitmap = the session's map).
    again = EditSession(out / "scene.xml", res=(48, 48), caches=0)     # fields of EditSettings as keywords
    assert np.median(np.abs(again.render() - result.after)[mask]) < 2e-3
    assert _hash(CORNELL) == before_hash


def test02b_uv_from_geometry():
    """Hit records keep no UVs; the editor finds them again from position and normal (bitmap maps are
    evaluated there). Checked on G-buffer samples (point set 0), which keep theirs: rectangles and the sphere."""
    session = EditSession(CORNELL, EditSettings(caches=0), res=(32, 32))
    pts = session.gbuffer.points
    for name in ("left_wall", "back_wall", "floor", "sphere"):
        obj = session.names.index(name)
        idx = session.surfaces.lanes(obj, 0)[1]
        uv = session.surfaces.uv_from_geometry(obj, dr.gather(mi.Point3f, pts.p, idx),
                                               dr.gather(mi.Vector3f, pts.n, idx))
        want = np.asarray(dr.gather(mi.Point2f, pts.uv, idx))
        assert np.abs(np.asarray(uv) - want).max() < 1e-4, name


def test03_cli_refuses(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "x").write_text("keep")
    paint = tmp_path / "p.json"
    paint.write_text(json.dumps([{"points": [[5, 20]], "radius": 2, "color": "#aa2010"}]))
    assert main(["edit", str(CORNELL), "--paint", str(paint), "-o", str(out), "--res", "32x32", "--caches", "0"]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["x"]
    out2 = tmp_path / "o2"
    assert main(["edit", str(CORNELL), "--paint", str(tmp_path / "nope.json"), "-o", str(out2)]) == 2
    bg = tmp_path / "bg.json"      # a stroke outside the 32x32 image: an empty mask (more cases: test06)
    bg.write_text(json.dumps([{"points": [[100, 100]], "radius": 2, "color": "#aa2010"}]))
    assert main(["edit", str(CORNELL), "--paint", str(bg), "-o", str(out2), "--res", "32x32", "--caches", "0"]) == 2
    assert not out2.exists()
    assert "error" in capsys.readouterr().err


BACK_WALL_PAINT = ROOT / "scenes" / "paint" / "cornell_back_wall_reflection_red.json"


def _scaled_strokes(path, res, base=256):
    """A stroke file made at ``base`` px, scaled to ``res`` px (same place in the image)."""
    strokes = json.loads(Path(path).read_text())
    k = res / base
    return [{**s, "points": [[x * k, y * k] for x, y in s["points"]], "radius": s["radius"] * k} for s in strokes]


@pytest.mark.slow
def test04_indirect_edit_back_wall_reflection(tmp_path):
    """The glossy back wall's reflection of the left wall turns red by editing the left wall (through the
    lumitexel hit records); the back wall's BRDF stays; a Mitsuba re-render moves towards the paint."""
    res = 64
    before_hash = _hash(CORNELL)
    session = EditSession(CORNELL, EditSettings(map_size=16, seed=0), res=(res, res),
                          prc=PRCSettings(caches=1500, lumitexel_size=16, seed=0))
    assert session.edit_settings.caches == 1500                 # the renderer's, when PRC settings are given
    mask, srgb = rasterize_strokes(_scaled_strokes(BACK_WALL_PAINT, res), res, res)
    paint = paint_from_arrays(mask, srgb, source=str(BACK_WALL_PAINT))
    ids = session.object_id_image()
    lw, bw = session.names.index("left_wall"), session.names.index("back_wall")
    assert set(np.unique(ids[mask])) == {bw}
    gb_kd0 = np.asarray(session.gbuffer.points.kd).copy()
    with pytest.warns(UserWarning, match="not reachable"):      # green has to go to 0 on part of the wall
        result = session.apply_paint(paint, mode="indirect", refine=1)
    # One edit per source, the main one (the left wall) first; every one indirect, for the painted back wall.
    assert (result.edits[0].name, result.edits[0].mode, result.edits[0].receivers) == ("left_wall", "indirect",
                                                                                     ["back_wall"])
    assert all(e.mode == "indirect" and e.receivers == ["back_wall"] and e.name != "back_wall" for e in result.edits)
    # The back wall's BRDF is untouched: no map, and its G-buffer samples keep their kd.
    assert lw in session.maps and bw not in session.maps       # the main source is edited (others may be too)
    on_bw = np.asarray(session.gbuffer.points.object_id) == bw
    assert np.array_equal(np.asarray(session.gbuffer.points.kd)[:, on_bw], gb_kd0[:, on_bw])
    # The left wall turned red (input kd (0.75, 0.62, 0.08)), and smoothly over its map (a blotchy solve, records
    # much brighter than their neighbours, spreads its green far more).
    kd = session.maps[lw].kd.reshape(-1, 3).mean(axis=0)
    assert kd[0] > 0.7 and kd[1] < 0.25 and kd[2] < 0.08
    assert session.maps[lw].kd.reshape(-1, 3).std(axis=0).max() < 0.15   # measured 0.132 (0.12 held before the
    # faster Poisson placement of issue #14 drew other caches)
    # Approx: the reflection reached the paint (median ΔE2000 in the paint).
    de_before = np.median(delta_e2000(display(result.before[mask]), paint.srgb[mask]))
    assert de_before > 20
    assert result.painted_delta_e["back_wall"] < 3.0
    # The written scene: back wall BSDF as in the input, left wall with maps; loads (validated) in Mitsuba.
    out = tmp_path / "edited"
    out.mkdir()
    write_edited_scene(session.description, {"left_wall": session.maps[lw]}, {}, out)
    written = describe_scene(out / "scene.xml")
    back = lambda d: [n for n in d.root.iter() if n.get("id") == "back_wall_bsdf"][0].to_xml()
    assert back(written) == back(session.description)
    # Mitsuba re-render (64 px, 128 spp) of the edited and the input scene: the painted pixels moved towards
    # the paint (the bounds leave room for the re-render's own noise at 128 spp).
    before_ref = render_reference(reference.load_scene(CORNELL, res=(res, res)), "full",
                                  ReferenceSettings(spp=128, seed=0), progress=False).image
    image, metrics, maps = verify_edit(out / "scene.xml", paint, result.before, result.after, res=(res, res),
                                       spp=128, seed=0, reference_before=before_ref)
    moved = metrics["painted_moved"]
    assert moved["median_before"] > 20 and moved["median_after"] < 5.0 and moved["fraction_closer"] > 0.95
    assert metrics["approx_vs_mitsuba"]["delta_e_median_paint"] < 5.0
    assert _hash(CORNELL) == before_hash


def test05_several_objects_and_unreachable():
    """A stroke over three objects solves each for itself; an unreachable colour keeps an admissible BRDF and
    warns with the residual."""
    session = EditSession(CORNELL, EditSettings(caches=0, map_size=16), res=(48, 48))
    ids = session.object_id_image()
    lw, bw, fl = (session.names.index(n) for n in ("left_wall", "back_wall", "floor"))
    # A stroke from the left wall onto the back wall and one on the floor, the same dark green.
    green = "#2a402a"
    mask, srgb = rasterize_strokes([{"points": [[6, 20], [20, 22], [20, 30]], "radius": 1.5, "color": green},
                                    {"points": [[24, 44], [28, 46]], "radius": 1.5, "color": green}], 48, 48)
    assert set(np.unique(ids[mask])) == {lw, bw, fl}
    result = session.apply_paint(paint_from_arrays(mask, srgb), mode="direct", refine=1)
    assert sorted(e.name for e in result.edits) == ["back_wall", "floor", "left_wall"]   # one edit per object
    for obj in (lw, bw, fl):
        m = session.maps[obj]
        assert (m.kd.astype(np.float32) + m.ks.astype(np.float32)).max() <= 1.0
    # Each object reaches the paint on its own pixels (direct light only), and the three solves differ (a
    # glossy wall is not a diffuse one).
    assert max(result.painted_delta_e.values()) < 1.5
    assert not np.allclose(session.maps[lw].kd.mean(axis=(0, 1)), session.maps[bw].kd.mean(axis=(0, 1)), atol=0.02)

    # Unreachable: pure white on the (dimly lit) left wall; the closest admissible BRDF and a warning.
    session.reset()
    mask, srgb = rasterize_strokes([{"points": [[6, 20], [8, 28]], "radius": 2, "color": "#ffffff"}], 48, 48)
    with pytest.warns(UserWarning, match=r"not reachable.*residual of the after-render: median ΔE2000 [0-9.]+"):
        result = session.apply_paint(paint_from_arrays(mask, srgb), mode="direct", refine=1)
    e = [e for e in result.edits if e.name == "left_wall"][0]
    assert e.clamped_fraction > 0.5
    m = session.maps[lw]
    assert m.kd.min() >= 0 and (m.kd.astype(np.float32) + m.ks.astype(np.float32)).max() <= 1.0
    # The residual is real: at kd = 1 the wall is still far darker than white.
    assert e.info["residual_delta_e_median"] > 15.0
    assert any("not reachable" in w for w in result.warnings)


def test06_cli_bad_inputs(tmp_path, capsys, write_scene):
    """Every bad input: exit status 2, one message naming the input and the fix, nothing written."""
    def refused(argv, where):
        out = tmp_path / "never"
        assert main(["edit", *argv, "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("error:") == 1 and str(where) in err and "Fix:" in err, err
        assert not out.exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]   # no staging left over
        return err

    small = ["--res", "32x32", "--caches", "0"]
    Image.fromarray(np.full((20, 20, 4), 200, np.uint8), "RGBA").save(tmp_path / "size.png")
    assert "32x32" in refused([str(CORNELL), "--paint", str(tmp_path / "size.png"), *small], tmp_path / "size.png")
    Image.fromarray(np.full((32, 32, 3), 200, np.uint8), "RGB").save(tmp_path / "rgb.png")
    assert "alpha" in refused([str(CORNELL), "--paint", str(tmp_path / "rgb.png"), *small], tmp_path / "rgb.png")
    (tmp_path / "junk.png").write_text("not an image")
    refused([str(CORNELL), "--paint", str(tmp_path / "junk.png"), *small], tmp_path / "junk.png")
    (tmp_path / "schema.json").write_text(json.dumps([{"points": [[5, 5]], "color": "#aa2010"}]))
    assert "radius" in refused([str(CORNELL), "--paint", str(tmp_path / "schema.json"), *small], "stroke 0")
    Image.fromarray(np.zeros((32, 32, 4), np.uint8), "RGBA").save(tmp_path / "empty.png")
    assert "alpha is 0" in refused([str(CORNELL), "--paint", str(tmp_path / "empty.png"), *small],
                                   tmp_path / "empty.png")
    refused([str(CORNELL), "--paint", str(tmp_path / "missing.json"), *small], tmp_path / "missing.json")
    # Only on the background: a floor seen from above, painted in the corner outside it.
    floor = write_scene(scene_xml(width=32, height=32))
    (tmp_path / "bg.json").write_text(json.dumps([{"points": [[1, 1]], "radius": 1, "color": "#aa2010"}]))
    assert "background" in refused([str(floor), "--paint", str(tmp_path / "bg.json"), *small], tmp_path / "bg.json")
    # Options: indirect without radiance caches; an unknown source object.
    ok_paint = tmp_path / "ok.json"
    ok_paint.write_text(json.dumps([{"points": [[16, 16]], "radius": 2, "color": "#aa2010"}]))
    refused([str(CORNELL), "--paint", str(ok_paint), *small, "--mode", "indirect"], "--mode indirect")
    refused([str(CORNELL), "--paint", str(ok_paint), "--res", "32x32", "--caches", "200", "--mode", "indirect",
             "--source", "no_such_object"], "no_such_object")


@pytest.mark.parametrize("mode, paint_file", [("direct", "cornell_left_wall_red.json"),
                                              ("indirect", "cornell_back_wall_reflection_red.json")])
def test07_cli_end_to_end(tmp_path, capsys, monkeypatch, mode, paint_file):
    """`matedit edit --verify` (small): every output of DESIGN.md section 6, loadable, finite; input untouched."""
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))     # keep the repository's cache clean

    paint = tmp_path / paint_file
    paint.write_text(json.dumps(_scaled_strokes(ROOT / "scenes" / "paint" / paint_file, 48)))
    before_hash = _hash(CORNELL)
    out = tmp_path / "out"
    assert main(["edit", str(CORNELL), "--paint", str(paint), "--mode", mode, "--res", "48x48", "--caches", "800",
                 "--refine", "1", "--map-size", "16", "--verify", "--verify-spp", "16", "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"scene.xml", "left_wall_kd.exr", "before.exr", "after.exr", "before.png", "after.png", "edit.json",
            "verify.exr", "verify.png", "verify_before.exr", "metrics.json", "delta_e_paint.png",
            "change_mitsuba.png", "change_approx.png"} <= names
    meta = json.loads((out / "edit.json").read_text())
    # Direct: the painted wall. Indirect: the left wall is the main source (first); minor sources (the ceiling)
    # may take a part; the painted back wall keeps its BRDF.
    names = [e["name"] for e in meta["edits"]]
    assert names[0] == "left_wall" and (names == ["left_wall"] if mode == "direct" else "back_wall" not in names)
    # The sidecar records the settings the edit ran with (EditSettings.asdict()).
    assert {k: meta[k] for k in EditSettings().asdict()} == EditSettings(
        mode=mode, caches=800, refine=1, map_size=16, verify_spp=16).asdict()
    assert meta["reload_check"]["max_abs"] < 1e-4          # the written maps are the session's
    metrics = json.loads((out / "metrics.json").read_text())
    # 48 px, 16 spp: a noisy re-render, yet the painted pixels come far closer to the paint.
    assert metrics["painted_moved"]["median_reduction"] > 15.0 and metrics["painted_moved"]["fraction_closer"] > 0.9
    for f in ("before.exr", "after.exr", "verify.exr"):
        assert np.all(np.isfinite(read_exr(out / f)))
    reference.load_scene(out / "scene.xml", res=(48, 48))
    assert _hash(CORNELL) == before_hash
    assert "results in" in capsys.readouterr().out


def test08_vertex_map_mesh(tmp_path):
    """A mesh (the cube) gets a per-vertex map: written as PLY with vertex attributes, it loads back and
    renders as the session rendered it."""
    session = EditSession(CORNELL, EditSettings(caches=0), res=(48, 48))
    box = session.names.index("box")
    mask, srgb = rasterize_strokes([{"points": [[30, 30]], "radius": 2.5, "color": "#283848"}], 48, 48)
    mask &= session.object_id_image() == box
    result = session.apply_paint(paint_from_arrays(mask, srgb), mode="direct", reach="object", refine=1)
    m = session.maps[box]
    assert m.kind == "vertex" and m.kd.shape[1] == 3
    assert result.painted_delta_e["box"] < 2.0        # 4 vertices a face: a smooth change only
    out = tmp_path / "edited"
    out.mkdir()
    write_edited_scene(session.description, {"box": m}, {"box": session.scene_data.shapes[box]}, out)
    assert (out / "box.ply").is_file()
    again = EditSession(out / "scene.xml", EditSettings(caches=0), res=(48, 48))
    # Per-vertex values, interpolated barycentrically by Mitsuba's mesh_attribute and by the session alike.
    diff = np.abs(again.render() - result.after)[mask]
    assert diff.max() < 1e-4


def test09_settings_one_home():
    """The editor's defaults live in EditSettings (caches in PRCSettings, sigmas in Similarity) and the CLI
    reads them; bad values are UserErrors naming the setting."""
    d = EditSettings()
    assert d.caches == PRCSettings.caches and d.similarity == Similarity()
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["edit", str(CORNELL), "--paint", "p.json"])
    assert (args.mode, args.caches, args.refine, args.map_size, args.seed, args.exposure, args.verify_spp) == (
        d.mode, d.caches, d.refine, d.map_size, d.seed, d.exposure, d.verify_spp)
    assert (args.sigma_position, args.sigma_normal, args.sigma_brdf) == (
        d.similarity.sigma_position, d.similarity.sigma_normal, d.similarity.sigma_brdf)
    for bad, where in ((EditSettings(mode="sideways"), "--mode sideways"), (EditSettings(refine=-1), "refine=-1"),
                       (EditSettings(similarity=Similarity(sigma_normal=0.0)), "sigma_normal=0.0"),
                       (EditSettings(similarity=Similarity(neighbours=0)), "neighbours=0")):
        with pytest.raises(UserError, match=where):
            bad.validate()


def test10_cli_paint_from_image_editors(tmp_path, capsys):
    """--base: painted = differs from the render; the new options' bad inputs are refused (exit 2)."""
    d = EditSettings()
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    args = parser.parse_args(["edit", str(CORNELL), "--paint", "p.png"])
    assert (args.alpha_threshold, args.base) == (d.paint_alpha_threshold, None)
    small = ["--res", "32x32", "--caches", "0", "--refine", "0", "--map-size", "8"]
    render = tmp_path / "render.exr"
    assert main(["render", str(CORNELL), "--method", "approx", "--stage", "direct", "--res", "32x32",
                 "-o", str(render), "--no-progress"]) == 0
    base = render.with_suffix(".png")
    painted = np.asarray(Image.open(base)).copy()
    painted[13:20, 4] = [200, 30, 20]                                  # 7 px on the left wall
    Image.fromarray(painted).save(tmp_path / "painted.png")
    capsys.readouterr()
    out = tmp_path / "out"
    assert main(["edit", str(CORNELL), "--paint", str(tmp_path / "painted.png"), "--base", str(base), *small,
                 "-o", str(out)]) == 0
    meta = json.loads((out / "edit.json").read_text())
    assert meta["paint_pixels"] == 7 and meta["paint_base"] == str(base)
    assert [(e["name"], e["painted_pixels"]) for e in meta["edits"]] == [("left_wall", 7)]
    assert meta["paint_alpha_threshold"] == d.paint_alpha_threshold

    def refused(argv, where, *needles):
        never = tmp_path / "never"
        assert main(["edit", str(CORNELL), *argv, *small, "-o", str(never)]) == 2
        err = capsys.readouterr().err
        assert err.count("error:") == 1 and str(where) in err and "Fix:" in err, err
        for n in needles:
            assert n in err, err
        assert not never.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]

    faint = np.zeros((32, 32, 4), np.uint8)
    faint[13:20, 4] = [200, 30, 20, 90]
    Image.fromarray(faint, "RGBA").save(tmp_path / "faint.png")
    refused(["--paint", str(tmp_path / "faint.png")], tmp_path / "faint.png", "threshold 0.5", "90/255")
    for bad in ("0", "1.5"):
        refused(["--paint", str(tmp_path / "faint.png"), "--alpha-threshold", bad], "--alpha-threshold", "(0, 1]")
    Image.fromarray(painted[:20, :20]).save(tmp_path / "small_base.png")
    refused(["--paint", str(tmp_path / "painted.png"), "--base", str(tmp_path / "small_base.png")],
            tmp_path / "small_base.png", "20x20", "32x32")
    refused(["--paint", str(base), "--base", str(base)], base, "does not differ")
    (tmp_path / "s.json").write_text(json.dumps([{"points": [[4, 16]], "radius": 2, "color": "#aa2010"}]))
    refused(["--paint", str(tmp_path / "s.json"), "--base", str(base)], "--base", "for paint images")


@pytest.mark.slow
def test11_bundled_soft_dot_end_to_end(tmp_path, capsys, monkeypatch):
    """The bundled soft-brush PNG at its own 256x256 with --verify (few caches, 32 spp): the mask is the dab
    (alpha >= 0.5), not its faint halo; Mitsuba's pixels there move towards the paint."""
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    png = ROOT / "scenes" / "paint" / "cornell_floor_soft_dot.png"
    alpha = np.asarray(Image.open(png))[..., 3]
    dab = int((alpha >= 128).sum())
    assert dab == 81 and (alpha > 0).sum() > 2 * dab
    out = tmp_path / "out"
    assert main(["edit", str(CORNELL), "--paint", str(png), "--caches", "800", "--refine", "1", "--map-size", "32",
                 "--verify", "--verify-spp", "32", "-o", str(out)]) == 0
    assert f"({dab} px)" in capsys.readouterr().out
    meta = json.loads((out / "edit.json").read_text())
    assert meta["paint_pixels"] == dab
    assert [(e["name"], e["painted_pixels"]) for e in meta["edits"]] == [("floor", dab)]
    moved = json.loads((out / "metrics.json").read_text())["painted_moved"]
    assert moved["median_after"] < moved["median_before"] - 8.0 and moved["fraction_closer"] > 0.8, moved
