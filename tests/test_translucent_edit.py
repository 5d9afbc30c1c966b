"""Paint-driven edits of translucent objects (edit/translucent.py) on scenes/translucent.xml at 48x48.

- test01: the sigma_t rule's pattern fit against closed forms (a power law, a flat paint, a scaled render).
- test02: the inversion recovers a known albedo: the scene rendered with albedo A by the same renderer is
  the paint at the creature's pixels, the edit starts from the scene's albedo and finds A (direct renderer).
- test03: the same through the PRC renderer (``full``: the indirect coupling included); slow.
- test04: an unreachable colour (white) keeps the brightest admissible albedo and warns with the residual;
  nothing is NaN.
- test05: the written scene loads in Mitsuba with the new medium (float32 exact), the input is untouched,
  and the fast path renders the written scene as the session renders the edit.
- test06: undo restores the earlier medium exactly and the earlier image bit for bit; a log replays to the
  same medium bit for bit; a stroke over a wall and the creature edits each the right way.
- test07: bad input: a medium thinner than the profile allows, an open shape with a medium (the loader),
  and the CLI's exit status 2 with nothing written.
- test08: a paint whose shading pattern is flatter than the render (the scene rendered with a longer mean
  free path) makes the rule lengthen the mean free path; slow.
- test09: ``matedit edit --verify`` on a translucent stroke end to end (volpath re-render, metrics); slow.
"""
from __future__ import annotations

import json
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.translucent_medium import medium_of
from edit.editor import Editor
from edit.paint import paint_from_arrays
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.strokes import Stroke, StrokeLog
from edit.translucent import ALBEDO_MAX, MIN_THICKNESS_MFP, pattern_fit
from matedit.app.cli import main
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.imageio import read_json

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "translucent.xml"
RES = (48, 48)
ALBEDO0 = np.array([0.96, 0.99, 0.975])       # the scene's


@pytest.fixture(scope="module")
def session():
    s = EditSession(SCENE, res=RES, caches=0)
    yield s


def _creature(s):
    return s.names.index("creature")


def _render_with(s, obj, **medium):
    """The session's render with the creature's medium changed, then the medium put back."""
    before = s.medium(obj)
    s.set_medium(obj, **medium)
    img = s.render()
    s.set_medium(obj, albedo=before.albedo, sigma_t=None if "sigma_t" not in medium else before.sigma_t)
    return img


def _inside(mask, r):
    """A pixel of ``mask`` whose (2r+1)^2 neighbourhood lies in it (the one nearest the mask's centroid)."""
    h, w = mask.shape
    ok = np.zeros_like(mask)
    ok[r:h - r, r:w - r] = True
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            ok &= np.roll(np.roll(mask, -dy, 0), -dx, 1)
    cand = np.argwhere(ok)
    c = np.argwhere(mask).mean(axis=0)
    y, x = cand[np.argmin(((cand - c) ** 2).sum(axis=1))]
    return int(y), int(x)


def _paint_of(s, img, mask):
    return paint_from_arrays(mask, np.where(mask[..., None], display(img), 0.0), source="<render>")


def test01_pattern_fit_closed_forms():
    rng = np.random.default_rng(0)
    r = np.exp(rng.uniform(-2.0, 0.0, 500))
    w = np.ones_like(r)
    f = pattern_fit(r, 0.3 * r ** 0.5, w)           # flatter than the render: gamma 1/2, explained exactly
    assert abs(f["gamma"] - 0.5) < 1e-9 and f["asks"] and f["residual_fit"] < 1e-20
    f = pattern_fit(r, 0.7 * r, w)                   # the same pattern, scaled: an albedo change
    assert abs(f["gamma"] - 1.0) < 1e-9 and not f["asks"]
    f = pattern_fit(r, np.full_like(r, 0.2), w)      # a flat colour asks for a colour, not for flat shading
    assert not f["asks"] and f["spread_paint"] < 1e-9
    f = pattern_fit(r, r ** 2 * np.exp(rng.normal(0, 0.01, r.size)), w)
    assert abs(f["gamma"] - 2.0) < 0.02 and f["asks"]
    # Flat dabs whose colours follow the render's mean under each: the same pattern at the dabs' scale.
    r = np.sort(r)
    groups = np.arange(r.size) // 50
    means = np.bincount(groups, weights=r) / 50
    f = pattern_fit(r, 0.7 * means[groups], w, groups)
    assert f["groups"] == 10 and abs(f["gamma"] - 1.0) < 1e-9 and not f["asks"]


def test02_recovers_known_albedo(session):
    s = session
    obj = _creature(s)
    target = np.array([0.7, 0.95, 0.85])
    img = _render_with(s, obj, albedo=target)
    mask = s.object_id_image() == obj
    result = s.apply_paint(_paint_of(s, img, mask))
    try:
        (e,) = result.edits
        assert e.mode == "translucent" and e.option == "albedo"
        got = np.array(e.info["medium"]["after"]["albedo"])
        assert np.abs(got - target).max() < 0.003  # measured 5.9e-4
        assert e.info["renders"] <= 4  # measured 2
        assert not result.warnings
        assert np.isfinite(result.after).all()
        assert result.painted_delta_e["creature"] < 0.3  # measured 0.012
        # The solved medium is the session's, and only the albedo changed.
        assert np.array_equal(s.medium(obj).sigma_t, np.array(e.info["medium"]["before"]["sigma_t"]))
    finally:
        s.reset()
    assert s.media == {}


@pytest.mark.slow
def test03_recovers_known_albedo_prc():
    s = EditSession(SCENE, res=RES, caches=600)
    obj = _creature(s)
    target = np.array([0.8, 0.9, 0.6])
    img = _render_with(s, obj, albedo=target)
    mask = s.object_id_image() == obj
    result = s.apply_paint(_paint_of(s, img, mask))
    got = np.array(result.edits[0].info["medium"]["after"]["albedo"])
    # The bounce iteration's warm start makes a PRC render depend on the renders before it within its
    # tolerance, so the inversion is exact only to that.
    assert np.abs(got - target).max() < 0.01  # measured 6e-4 (1000 caches)
    assert result.painted_delta_e["creature"] < 0.5  # measured 0.046 (1000 caches)


def test04_unreachable_colour(session):
    s = session
    obj = _creature(s)
    mask = s.object_id_image() == obj
    srgb = np.where(mask[..., None], np.ones(3), 0.0)
    with pytest.warns(UserWarning, match="closest admissible medium"):
        result = s.apply_paint(paint_from_arrays(mask, srgb, source="<white>"))
    try:
        (e,) = result.edits
        after = np.array(e.info["medium"]["after"]["albedo"])
        assert set(e.info["unreachable_channels"]) == {"R", "G", "B"}
        assert np.all(after == ALBEDO_MAX) and np.all(after <= 1.0)
        (note,) = [w for w in result.warnings if "closest admissible" in w]
        assert "residual" in note and "ΔE2000" in note
        assert e.info["residual_delta_e_median"] > 1.0 and np.isfinite(e.info["residual_delta_e_median"])
        assert np.isfinite(result.after).all()
    finally:
        s.reset()


def test05_written_scene_loads(session, tmp_path):
    s = session
    obj = _creature(s)
    text0 = SCENE.read_text()
    s.set_medium(obj, albedo=[0.5, 0.8, 0.3], sigma_t=[120.0, 90.0, 150.0])
    try:
        img = s.render()
        media = {s.names[o]: m for o, m in s.media.items()}
        assert list(media) == ["creature"]
        path = write_edited_scene(s.description, {}, {}, tmp_path, media=media)
        scene = reference.load_scene(path, res=RES)
        (shape,) = [sh for sh in scene.shapes() if sh.id() == "creature"]
        back = medium_of(shape)
        assert np.abs(back.albedo - [0.5, 0.8, 0.3]).max() < 1e-7
        assert np.abs(back.sigma_t / [120.0, 90.0, 150.0] - 1).max() < 1e-6
        # Mitsuba's RGB sigma_t lies in (0, 1]: the densest channel becomes the scale.
        assert 'name="scale" value="150"' in path.read_text()
        raw = mi.load_file(str(path))                                   # Mitsuba itself, no validation of ours
        assert any(sh.interior_medium() is not None for sh in raw.shapes())
        again = EditSession(path, res=RES, caches=0)
        assert np.abs(again.render() - img).max() < 1e-5  # measured 0 (same samples from the same seed)
    finally:
        s.reset()
    assert SCENE.read_text() == text0


def test06_undo_replay_and_mixed_stroke(session):
    s = session
    editor = Editor(s)
    try:
        obj, wall = _creature(s), s.names.index("back_wall")
        before = editor.render()
        ids = s.object_id_image()
        mask = ids == obj
        y, x = _inside(mask, 2)
        stroke = [{"points": [[x + 0.5, y + 0.5]], "radius": 2, "color": "#5a4a40"}]
        r1 = editor.apply(Stroke(paint=stroke))
        assert r1.edits[0].mode == "translucent"
        m1 = s.medium(obj)
        assert not np.array_equal(m1.albedo, ALBEDO0)
        img1 = editor.render()
        # A stroke over the back wall and the creature: the wall's BRDF and the medium.
        wy, wx = _inside(ids == wall, 2)
        both = [{"points": [[float(wx), float(wy)], [x + 0.5, y + 0.5]], "radius": 1, "color": "#404a58"}]
        r2 = editor.apply(Stroke(paint=both, reach="object"))
        modes = {e.name: e.mode for e in r2.edits}
        assert modes.get("creature") == "translucent" and modes.get("back_wall") == "direct", modes
        editor.undo()
        assert np.array_equal(s.medium(obj).albedo, m1.albedo) and np.array_equal(s.medium(obj).sigma_t, m1.sigma_t)
        assert wall not in s.maps
        assert np.array_equal(editor.render(), img1)                  # exact undo: bit for bit
        editor.undo()
        assert s.media == {} and np.array_equal(editor.render(), before)
        # A log replays to the same medium, bit for bit.
        log = StrokeLog((Stroke(paint=stroke), Stroke(paint=both, reach="object")))
        editor.run_log(log)
        first = s.medium(obj)
        editor.run_log(log)
        assert np.array_equal(s.medium(obj).albedo, first.albedo)
    finally:
        editor.reset()
    assert s.media == {}


def test07_bad_inputs(tmp_path, capsys):
    # A thin medium: the creature at scale 1 (mean free path 1) is far under 2 mean free paths thick.
    thin = tmp_path / "thin.xml"
    thin.write_text(SCENE.read_text().replace('<float name="scale" value="100"/>', '<float name="scale" value="1"/>')
                    .replace('"meshes/blob.ply"', f'"{ROOT / "scenes" / "meshes" / "blob.ply"}"'))
    s = EditSession(thin, res=(32, 32), caches=0)
    obj = s.names.index("creature")
    mask = s.object_id_image() == obj
    with pytest.raises(UserError, match="mean free paths thick") as err:
        s.apply_paint(paint_from_arrays(mask, np.where(mask[..., None], np.full(3, 0.5), 0.0)))
    assert f"at least {MIN_THICKNESS_MFP:g}" in str(err.value) and "denser" in str(err.value)
    assert s.media == {}
    # The CLI: exit 2, one message, nothing written.
    paint = tmp_path / "p.json"
    y, x = _inside(mask, 1)
    paint.write_text(json.dumps([{"points": [[x + 0.5, y + 0.5]], "radius": 1, "color": "#808080"}]))
    out = tmp_path / "never"
    assert main(["edit", str(thin), "--paint", str(paint), "--res", "32x32", "--caches", "0", "-o", str(out)]) == 2
    e = capsys.readouterr().err
    assert e.count("error:") == 1 and "mean free paths" in e and "Fix:" in e
    assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]
    # An open shape with a medium does not load: the loader says why.
    opened = tmp_path / "open.xml"
    opened.write_text(SCENE.read_text().replace('<shape type="ply" id="creature">', '<shape type="rectangle" id="creature">')
                      .replace('<string name="filename" value="meshes/blob.ply"/>', ''))
    with pytest.raises(UserError, match="not closed"):
        EditSession(opened, res=(32, 32), caches=0)


@pytest.mark.slow
def test08_flatter_paint_lengthens_mean_free_path():
    s = EditSession(SCENE, res=RES, caches=0)
    obj = _creature(s)
    st0 = s.medium(obj).sigma_t.copy()
    img = _render_with(s, obj, sigma_t=st0 * 0.4, albedo=ALBEDO0)
    mask = s.object_id_image() == obj
    result = s.apply_paint(_paint_of(s, img, mask))
    (e,) = result.edits
    rule = e.info["sigma_t_rule"]
    assert rule["fit"]["asks"] and rule["fit"]["gamma"] < 1.0, rule["fit"]
    assert e.option == "albedo+sigma_t"
    scale = rule["kept_sigma_t_scale"]
    # the paint's 0.4; measured 0.389 (evaluations at 0.5, 0.313, 0.389; gamma 0.89, 1.09, 1.01)
    assert abs(scale - 0.4) < 0.05, rule
    assert len(rule["evaluations"]) <= 3
    assert np.abs(np.array(e.info["medium"]["after"]["albedo"]) - ALBEDO0).max() < 0.005  # measured 8e-5
    assert result.painted_delta_e["creature"] < 0.5  # measured 0.064


@pytest.mark.slow
def test09_cli_verify_end_to_end(tmp_path, capsys):
    s = EditSession(SCENE, res=RES, caches=0)
    obj = _creature(s)
    mask = s.object_id_image() == obj
    y, x = _inside(mask, 2)
    paint = tmp_path / "p.json"
    paint.write_text(json.dumps([{"points": [[x + 0.5, y + 0.5]], "radius": 2, "color": "#5a4a40"}]))
    out = tmp_path / "out"
    assert main(["edit", str(SCENE), "--paint", str(paint), "--res", "48x48", "--caches", "300", "--verify",
                 "--verify-spp", "64", "--no-verify-before", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "translucent 'creature'" in text
    meta, metrics = read_json(out / "edit.json"), read_json(out / "metrics.json")
    assert "creature" in meta["final"]["media"]
    assert meta["reload_check"]["media_max_rel"] < 1e-6
    o = metrics["edited_objects"]["creature"]
    assert o["translucent"] and metrics["reference"]["method"] == "volpath"
    assert o["painted_delta_e_median"] < 8.0  # measured
    assert SCENE.read_text().count("0.96, 0.99, 0.975") == 1
