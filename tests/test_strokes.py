"""The stroke log (edit/strokes.py), the warm editor (edit/editor.py) and ``matedit edit --paint LOG``.

- test01: log parsing: strokes and undos in order, paths relative to the log, inline strokes, the defaults
  left to the runner; a stroke JSON (even ``{"strokes": [...]}``) and a PNG stay single paints; what remains
  after the undos; the union paint (later strokes over earlier ones) against a hand-built one.
- test02: every bad log through the API: unknown mode, reach or field, a bad feather, threshold or undo
  count, an undo past the first stroke, no stroke, a nested log, a missing paint, a paint of the wrong size:
  one UserError naming the log item and the field (or the file).
- test03: the same bad logs through the CLI: exit 2, one message, nothing written, refused before the
  renderer starts (the session is never built).
- test04: strokes, undo and logs on one session (direct light): two strokes then undo give the one-stroke
  maps bit for bit and its image (re-rendered: equal); undo of everything gives a fresh session's image; a
  stroke is solved on top of the one before; a log replays bit for bit, also on the same editor; a failing
  solve inside a log restores the state before it; an undo past the first stroke is refused.
- test05: ``matedit edit --paint LOG`` end to end: ``edit.json`` records each entry and the final state;
  ``[A, B, undo, C]`` writes the same maps as ``[A, C]``; before/after are the first before and the final
  after; a single paint keeps its sidecar fields.
- test06 (slow): the same undo and determinism checks with the PRC indirect light (2,000 caches): the kept
  renderer state makes the undo image exact; without it the re-render agrees within the bounce iteration's
  tolerance.
"""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from edit.editor import Editor
from edit.paint import load_paint, paint_from_strokes
from edit.session import EditSession
from edit.settings import EditSettings
from edit.strokes import Stroke, StrokeLog, Undo, is_log, load_log, union_paint
from matedit.app import edit_command
from matedit.app.cli import main
from matedit.core.errors import UserError
from matedit.core.imageio import read_exr

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"

# Strokes on the 64x64 Cornell box: the left wall, the floor, the left wall again (another spot).
WALL = [{"points": [[10, 32]], "radius": 4, "color": "#aa2020"}]
FLOOR = [{"points": [[32, 58]], "radius": 3, "color": "#5a7a4a"}]
WALL2 = [{"points": [[8, 20], [8, 26]], "radius": 2, "color": "#c08040"}]
SMALL = dict(res=(64, 64), caches=0, refine=1, map_size=32)


def _log(tmp_path, items, name="log.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps({"strokes": items}))
    return p


def _maps_equal(a: dict, b: dict) -> bool:
    return sorted(a) == sorted(b) and all(
        a[o].kind == b[o].kind and a[o].alpha == b[o].alpha and np.array_equal(a[o].kd, b[o].kd)
        and np.array_equal(a[o].ks, b[o].ks) for o in a)


def test01_log_parsing(tmp_path):
    (tmp_path / "paints").mkdir()
    png = tmp_path / "paints" / "dot.png"
    rgba = np.zeros((32, 32, 4), np.uint8)
    rgba[10:14, 3:6] = [200, 40, 30, 255]
    Image.fromarray(rgba, "RGBA").save(png)
    log_path = _log(tmp_path, [
        {"paint": "paints/dot.png", "mode": "direct", "reach": "local", "feather": 2, "alpha_threshold": 0.25},
        {"paint": WALL2[0], "mode": "indirect", "source": "left_wall", "refine": 0},
        {"undo": 1},
        {"paint": [{"points": [[16, 28]], "radius": 2, "color": "#102030"}]},
    ])
    log = load_log(log_path)
    assert not log.single_paint and log.source == str(log_path)
    kinds = [type(e) for e in log.entries]
    assert kinds == [Stroke, Stroke, Undo, Stroke]
    a, b, u, c = log.entries
    assert a.paint == png and (a.mode, a.reach, a.feather, a.alpha_threshold) == ("direct", "local", 2, 0.25)
    assert b.paint == WALL2 and (b.mode, b.source, b.refine) == ("indirect", "left_wall", 0)   # one stroke: a list
    assert u.count == 1 and c.mode is None and c.reach is None and c.feather is None   # the runner's defaults
    assert a.where.endswith("strokes[0]") and c.where.endswith("strokes[3]")
    assert log.remaining() == [a, c] and log.remaining(applied=1) == [None, a, c]
    assert log.check() is log
    # Stroke JSON and images are single paints, wherever a log is accepted.
    strokes = tmp_path / "s.json"
    strokes.write_text(json.dumps({"strokes": WALL2}))
    assert not is_log(json.loads(strokes.read_text())) and is_log({"strokes": [{"undo": 1}]})
    for single in (strokes, png):
        one = load_log(single)
        assert one.single_paint and len(one.entries) == 1 and one.entries[0].paint == single
    # Loading resolves every paint at the render size; the union paints later strokes over earlier ones.
    loaded = log.loaded(32, 32)
    pa, pc = loaded.entries[0].paint, loaded.entries[3].paint
    assert pa.pixel_count == 12 and pc.shape == (32, 32)
    over = paint_from_strokes([{"points": [[4.5, 12]], "radius": 1.5, "color": "#00ff00"}], 32, 32)
    u2 = union_paint([pa, over])
    assert u2.pixel_count == int((pa.mask | over.mask).sum())
    both = pa.mask & over.mask
    assert both.any() and np.allclose(u2.srgb[both], [0.0, 1.0, 0.0])              # the later stroke wins
    only_a = pa.mask & ~over.mask
    assert np.allclose(u2.srgb[only_a], np.array([200, 40, 30]) / 255.0)
    assert np.array_equal(u2.weight[u2.mask], np.ones(u2.pixel_count))
    assert union_paint([pa]) is pa


def test01b_bundled_log():
    """scenes/paint/logs/cornell_three_strokes.json: three strokes (files relative to the log, one inline) and
    an undo; what remains is the wall and the dot, whose paints it loads as the single files load."""
    path = ROOT / "scenes" / "paint" / "logs" / "cornell_three_strokes.json"
    log = load_log(path).check().loaded(256, 256)
    wall, dot = (load_paint(ROOT / "scenes" / "paint" / n, width=256, height=256)
                 for n in ("cornell_left_wall_red.json", "cornell_floor_soft_dot.png"))
    kept = log.remaining()
    assert [e.reach for e in kept] == ["object", "local"] and len(log.strokes) == 3
    assert np.array_equal(kept[0].paint.mask, wall.mask) and np.array_equal(kept[1].paint.mask, dot.mask)
    assert union_paint([e.paint for e in kept]).pixel_count == int((wall.mask | dot.mask).sum())


def _bad_logs(tmp_path) -> list:
    """(log items or a path, text the message must hold, where it must name)."""
    Image.fromarray(np.full((20, 20, 4), 255, np.uint8), "RGBA").save(tmp_path / "small.png")
    inner = _log(tmp_path, [{"paint": WALL}], name="inner.json")
    ok = {"paint": WALL}
    return [
        ([ok, {"paint": WALL, "mode": "sideways"}], "unknown mode 'sideways'", "strokes[1].mode"),
        ([{"paint": WALL, "reach": "galaxy"}], "unknown reach 'galaxy'", "strokes[0].reach"),
        ([{"paint": WALL, "colour": "red"}], "unknown field(s) ['colour']", "strokes[0]"),
        ([{"paint": WALL, "feather": -1}], "not a number >= 0", "strokes[0].feather"),
        ([{"paint": WALL, "refine": 1.5}], "not a whole number from 0 to 100", "strokes[0].refine"),
        ([{"paint": WALL, "alpha_threshold": 0}], "not in (0, 1]", "strokes[0].alpha_threshold"),
        ([ok, {"undo": 0}], "not a whole number >= 1", "strokes[1].undo"),
        ([ok, {"undo": 1}, ok, {"undo": 2}], "undo 2: only 1 stroke(s) to undo", "strokes[3]"),
        ([{"undo": 1}, ok], "undo 1: only 0 stroke(s) to undo", "strokes[0]"),
        ([ok, {"paint": 3}], "is not a paint", "strokes[1].paint"),
        ([ok, {"paint": "missing.png"}], "paint file not found", "strokes[1]"),
        ([ok, {"paint": "small.png"}], "20x20", "strokes[1]"),
        ([{"paint": str(inner.name)}], "itself a stroke log", "strokes[0]"),
    ]


def test02_bad_logs_api(tmp_path):
    for items, text, where in _bad_logs(tmp_path):
        with pytest.raises(UserError) as exc:
            load_log(_log(tmp_path, items)).check().loaded(32, 32)
        assert text in str(exc.value) and where in exc.value.where and "Fix:" in str(exc.value), (items, exc.value)
    # A log without a stroke, and one with only undos.
    for items in ([], [{"undo": 1}]):
        with pytest.raises(UserError, match="no stroke"):
            load_log(_log(tmp_path, items)).check()
    # An indirect stroke without radiance caches names the stroke's own field, or --mode for the default.
    with pytest.raises(UserError) as exc:
        load_log(_log(tmp_path, [{"paint": WALL, "mode": "indirect"}])).check(settings=EditSettings(caches=0))
    assert exc.value.where.endswith("strokes[0].mode")
    with pytest.raises(UserError) as exc:
        load_log(_log(tmp_path, [{"paint": WALL}])).check(settings=EditSettings(caches=0, mode="indirect"))
    assert exc.value.where == "--mode indirect"


def test03_bad_logs_cli(tmp_path, capsys, monkeypatch):
    """Exit 2, one message, nothing written -- and the renderer never started (checked before it)."""
    def no_session(*a, **k):
        raise AssertionError("the session started before the log was checked")
    monkeypatch.setattr(edit_command, "EditSession", no_session)
    cases = _bad_logs(tmp_path) + [([], "no stroke", "log.json"),
                                   ([{"paint": WALL}, {"undo": 1}], "leave no stroke", "log.json")]
    for items, text, where in cases:
        out = tmp_path / "never"
        code = main(["edit", str(CORNELL), "--paint", str(_log(tmp_path, items)), "--res", "32x32", "--caches", "0",
                     "-o", str(out)])
        err = capsys.readouterr().err
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and lines[0].startswith("matedit: error:"), (items, err)
        assert text in lines[0] and where in lines[0] and "Fix:" in lines[0], (items, err)
        assert not out.exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]
    # Per-stroke and default options: indirect without caches; a bad --feather.
    for argv, where in (([str(_log(tmp_path, [{"paint": WALL, "mode": "indirect"}], "ind.json"))], "strokes[0].mode"),
                        ([str(_log(tmp_path, [{"paint": WALL}], "ok.json")), "--feather", "-2"], "--feather")):
        out = tmp_path / "never"
        assert main(["edit", str(CORNELL), "--paint", *argv, "--res", "32x32", "--caches", "0", "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("error:") == 1 and where in err and not out.exists(), err


@pytest.fixture(scope="module")
def session():
    return EditSession(CORNELL, **SMALL)


def _paint(items):
    return paint_from_strokes(items, 64, 64)


def test04_editor_undo_and_logs(session, monkeypatch):
    warnings.simplefilter("ignore")
    session.reset()
    editor = Editor(session, exact_undo=0)             # no kept renderer state: undo re-renders the maps
    unedited = editor.render().copy()
    fresh = EditSession(CORNELL, **SMALL).render()
    assert np.array_equal(unedited, fresh)
    r1 = editor.apply(Stroke(_paint(WALL), reach="object"))
    maps1, image1 = editor.maps, editor.render().copy()
    assert np.array_equal(image1, r1.after) and [session.names[o] for o in maps1] == ["left_wall"]
    r2 = editor.apply(Stroke(_paint(FLOOR), mode="direct"))
    assert np.array_equal(r2.before, image1)            # solved on top of the first stroke's result
    assert sorted(session.names[o] for o in editor.maps) == ["floor", "left_wall"]
    # Two strokes then undo: the one-stroke maps, exactly, and its image re-rendered from them.
    assert _maps_equal(editor.undo(), maps1) and len(editor.history) == 1
    diff = np.abs(editor.render() - image1).max()
    assert diff == 0.0                                 # measured 0.0 (direct light: the same point values)
    # A third stroke on the same wall, on top of the first; undo back to the first, then to nothing.
    r3 = editor.apply(Stroke(_paint(WALL2), reach="object"))
    assert np.array_equal(r3.before, image1) and not _maps_equal(editor.maps, maps1)
    assert _maps_equal(editor.undo(), maps1)
    assert editor.undo() == {} and session.maps == {}
    assert np.array_equal(editor.render(), unedited)   # measured: equal (0.0)
    with pytest.raises(UserError, match=r"undo 1: only 0 stroke\(s\) to undo"):
        editor.undo()
    # A log replays bit for bit, from the state the editor began in, on the same editor too.
    log = StrokeLog((Stroke(_paint(WALL), reach="object"), Stroke(_paint(FLOOR)), Undo(1),
                     Stroke(_paint(WALL2), reach="object")))
    seen = []
    results = editor.run_log(log, lambda i, e, r, s: seen.append((i, r is None)))
    assert seen == [(0, False), (1, False), (2, True), (3, False)] and len(results) == 3
    maps_a, image_a = editor.maps, editor.render().copy()
    assert np.array_equal(results[0].before, unedited)
    editor.run_log(log)
    assert _maps_equal(editor.maps, maps_a) and np.array_equal(editor.render(), image_a)
    # ... and in a fresh session; [A, B, undo, C] is [A, C].
    other = Editor(EditSession(CORNELL, **SMALL))
    other.run_log(StrokeLog((log.entries[0], log.entries[3])))
    assert _maps_equal(other.maps, maps_a)
    # Undo past the first stroke, in a log appended to the history: refused before anything is solved.
    with pytest.raises(UserError, match=r"undo 3: only 2 stroke\(s\) to undo"):
        editor.run_log(StrokeLog((Undo(3),)), append=True)
    assert _maps_equal(editor.maps, maps_a) and len(editor.history) == 2
    # A solve that fails inside a log (after an undo and a solved stroke) leaves the state as before the log.
    failing = _paint(WALL)
    solve = session.apply_paint

    def apply_paint(paint, **kw):
        if paint is failing:
            raise UserError("the third entry", "fails in its solve", "nothing")
        return solve(paint, **kw)
    monkeypatch.setattr(session, "apply_paint", apply_paint)
    with pytest.raises(UserError, match="fails in its solve"):
        editor.run_log(StrokeLog((Undo(1), Stroke(_paint(FLOOR)), Stroke(failing))), append=True)
    monkeypatch.undo()
    assert _maps_equal(editor.maps, maps_a) and len(editor.history) == 2
    assert np.array_equal(editor.render(), image_a)
    # An unknown source object is refused before the solve.
    with pytest.raises(UserError, match="no object 'nothing'"):
        editor.apply(Stroke(_paint(FLOOR), source="nothing"))
    session.reset()


def test05_cli_log_end_to_end(tmp_path, capsys):
    small = ["--res", "64x64", "--caches", "0", "--refine", "1", "--map-size", "32"]
    a = {"paint": WALL, "reach": "object"}
    c = {"paint": "wall2.json", "reach": "object", "feather": 1.5}
    (tmp_path / "wall2.json").write_text(json.dumps(WALL2))
    out1, out2 = tmp_path / "o1", tmp_path / "o2"
    log1 = _log(tmp_path, [a, {"paint": FLOOR, "mode": "direct"}, {"undo": 1}, c], name="l1.json")
    log2 = _log(tmp_path, [a, c], name="l2.json")
    assert main(["edit", str(CORNELL), "--paint", str(log1), *small, "--feather", "3", "-o", str(out1)]) == 0
    assert main(["edit", str(CORNELL), "--paint", str(log2), *small, "--feather", "3", "-o", str(out2)]) == 0
    assert "undo 1: 1 stroke(s) remain" in capsys.readouterr().out
    meta = json.loads((out1 / "edit.json").read_text())
    assert [s.get("undo") for s in meta["strokes"]] == [None, None, 1, None]
    assert [(s["reach"], s["feather"]) for s in meta["strokes"] if "undo" not in s] == [
        ("object", 3.0), ("local", 3.0), ("object", 1.5)]              # own values, else --reach/--feather
    assert [e["name"] for e in meta["strokes"][1]["edits"]] == ["floor"]
    assert meta["final"]["entries"] == [0, 3] and meta["final"]["edited_objects"] == ["left_wall"]
    assert [e["name"] for e in meta["edits"]] == ["left_wall", "left_wall"]
    assert meta["paint_pixels"] == int((_paint(WALL).mask | _paint(WALL2).mask).sum())
    # The undone floor stroke leaves no map; the maps and renders are those of [A, C].
    names = {p.name for p in out1.iterdir()}
    assert "left_wall_kd.exr" in names and not [n for n in names if n.startswith("floor")]
    assert names == {p.name for p in out2.iterdir()}
    for f in ("left_wall_kd.exr", "after.exr", "before.exr"):
        assert np.array_equal(read_exr(out1 / f), read_exr(out2 / f)), f
    fresh = EditSession(CORNELL, **SMALL).render()
    assert np.array_equal(read_exr(out1 / "before.exr")[..., :3], fresh.astype(np.float32))
    # A single paint: as before logs existed, plus its one stroke.
    single = tmp_path / "single.json"
    single.write_text(json.dumps(FLOOR))
    assert main(["edit", str(CORNELL), "--paint", str(single), *small, "--reach", "object",
                 "-o", str(tmp_path / "o3")]) == 0
    meta = json.loads((tmp_path / "o3" / "edit.json").read_text())
    assert meta["paint"] == str(single) and meta["reach"] == "object" and meta["strokes"][0]["reach"] == "object"
    assert [e["name"] for e in meta["edits"]] == ["floor"] and meta["final"]["entries"] == [0]


@pytest.mark.slow
def test06_undo_with_indirect_light():
    warnings.simplefilter("ignore")
    s = EditSession(CORNELL, res=(64, 64), caches=2000, refine=1, map_size=32)
    editor = Editor(s)
    unedited = editor.render().copy()
    editor.apply(Stroke(_paint(WALL), reach="object"))
    maps1, image1 = editor.maps, editor.render().copy()
    editor.apply(Stroke(_paint(FLOOR)))
    assert _maps_equal(editor.undo(), maps1)
    assert np.abs(editor.render() - image1).max() == 0.0     # measured 0.0: the kept renderer state
    assert editor.undo() == {} and np.abs(editor.render() - unedited).max() == 0.0   # measured 0.0
    log = StrokeLog((Stroke(_paint(WALL), reach="object"), Stroke(_paint(FLOOR)), Undo(1)))
    editor.run_log(log)
    assert _maps_equal(editor.maps, maps1) and np.array_equal(editor.render(), image1)
    # Without kept renderer states the restored maps are re-rendered, the bounce iteration warm-started from
    # another solution: equal within its tolerance, not bit for bit.
    editor.reset()
    plain = Editor(s, exact_undo=0)
    plain.apply(Stroke(_paint(WALL), reach="object"))
    image1b = plain.render().copy()
    plain.apply(Stroke(_paint(FLOOR)))
    plain.undo()
    rel = np.abs(plain.render() - image1b).max() / image1b.max()
    assert rel < 2e-3                                  # measured 3.1e-4 (max abs 0.0018 of 5.99)
