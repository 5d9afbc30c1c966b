"""The studio's editor (:class:`matedit.app.studio.state.StudioState`) on the real renderer at 64x64.

What is checked against something independent: the painted pixels move toward the paint's radiance (the
sRGB decoding written out here); undo gives the earlier image bit for bit; the autosaved log replayed by
``matedit edit --paint`` (another process path: the CLI, a fresh session) gives the same maps; a state
dropped between accept() and apply() (a crash) resumes with the stroke applied; the saved scene loads.
"""
from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest

import reference
from matedit.app.cli import main
from matedit.app.studio.protocol import parse_client_message
from matedit.app.studio.state import StudioConfig, StudioState
from matedit.core.errors import UserError
from matedit.core.imageio import read_exr

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "cornell.xml"
RES = (64, 64)


def srgb_to_linear(v):
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x):
    x = np.clip(np.asarray(x, np.float64), 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def msg(**fields) -> dict:
    base = {"type": "stroke", "id": "s1", "points": [[32.0, 58.0], [36.0, 58.0]], "radius": 3.0, "hardness": 1.0,
            "color": "#808080", "exposure": 1.0, "mode": "direct", "reach": "local"}
    return parse_client_message(json.dumps({**base, **fields}))


def colour_near(image, x, y, scale) -> str:
    """A reachable paint colour: the render's display colour at (x, y), channels scaled."""
    srgb = np.clip(linear_to_srgb(image[y, x]) * np.asarray(scale), 0, 1)
    return "#" + "".join(f"{int(round(255 * c)):02x}" for c in srgb)


def act(state, m) -> object:
    state.accept(m)
    return state.apply(m)


def maps_of(folder: Path) -> dict:
    return {p.name: read_exr(p) for p in sorted(folder.glob("*_*.exr")) if p.stem not in ("before", "after")}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One warm state for the module's checks, with its first stroke, undo and redo done (the cold start is the
    slow part)."""
    out = tmp_path_factory.mktemp("studio") / "s"
    st = StudioState(StudioConfig(scene=SCENE, outdir=out, res=RES, caches=0))
    before = st.before().copy()
    c1 = colour_near(before, 34, 58, (1.0, 0.55, 0.55))
    r1 = act(st, msg(id="s1", color=c1))
    img1 = r1.image.copy()
    r2 = act(st, msg(id="s2", points=[[20.0, 40.0]], color=colour_near(before, 20, 40, (0.6, 0.6, 1.0)),
                     reach="object"))
    img2 = r2.image.copy()
    undo = act(st, {"type": "undo"})
    redo = act(st, {"type": "redo"})
    return {"state": st, "out": out, "before": before, "c1": c1, "img1": img1, "img2": img2, "r1": r1,
            "undo": undo, "redo": redo}


def test_stroke_moves_the_painted_pixels_toward_the_colour(session):
    st, before, r1 = session["state"], session["before"], session["r1"]
    assert r1.version == 1 and r1.reason == "stroke" and r1.stroke_id == "s1"
    assert [h["id"] for h in r1.history] == ["s1"] and r1.edits and r1.edits[0]["object"] == "floor"
    ys, xs = np.mgrid[0:64, 0:64] + 0.5
    d = np.hypot(xs - np.clip(xs, 32, 36), ys - 58)
    disk = d <= 3
    target = srgb_to_linear([int(session["c1"][i:i + 2], 16) / 255 for i in (1, 3, 5)])
    err_before = np.abs(before[disk] - target).mean()
    err_after = np.abs(session["img1"][disk] - target).mean()
    assert err_after < 0.1 * err_before  # measured: err_before 0.023, err_after 7.3e-05 (mean |linear| in the disk)
    assert st.width == 64 and st.height == 64 and not st.has_indirect


def test_undo_is_exact_and_redo_reapplies(session):
    undo, redo = session["undo"], session["redo"]
    assert undo.reason == "undo" and undo.redo == 1 and [h["id"] for h in undo.history] == ["s1"]
    assert np.array_equal(undo.image, session["img1"])          # the earlier image, bit for bit
    assert redo.reason == "redo" and redo.stroke_id == "s2" and redo.redo == 0
    assert np.abs(redo.image - session["img2"]).max() <= 1e-6  # measured 0.0 (the same solve again)
    log = json.loads((session["out"] / "strokes.json").read_text())["strokes"]
    assert [e.get("id", e.get("undo")) for e in log] == ["s1", "s2", 1, "s2"]
    assert log[0]["paint"][0]["color"] == session["c1"] and "hardness" not in log[0]["paint"][0]


def test_refused_stroke_leaves_state_and_log(session):
    st = session["state"]
    image, version = st.current().image.copy(), st.version
    bad = msg(id="off", points=[[500.0, 500.0]])
    st.accept(bad)
    assert [e.get("id") for e in json.loads((session["out"] / "strokes.json").read_text())["strokes"]][-1] == "off"
    with pytest.raises(UserError, match="image"):
        st.apply(bad)
    assert st.version == version and np.array_equal(st.current().image, image)
    assert "off" not in (session["out"] / "strokes.json").read_text()
    with pytest.raises(UserError, match="redo"):
        st.accept({"type": "redo"})


def test_save_then_matedit_edit_replays_the_log(session, tmp_path, capsys):
    st, out = session["state"], session["out"]
    files = st.save()
    assert {"scene.xml", "edit.json", "before.exr", "after.png", "strokes.json"} <= set(files)
    reference.load_scene(out / "scene.xml", res=RES)               # the saved scene loads
    meta = json.loads((out / "edit.json").read_text())
    assert meta["reload_check"]["max_abs"] < 1e-3 and [s.get("id", s.get("undo")) for s in meta["strokes"]] == \
        ["s1", "s2", 1, "s2"]
    replay = tmp_path / "replay"
    rc = main(["edit", str(SCENE), "--paint", str(out / "strokes.json"), "--res", "64x64", "--caches", "0",
               "-o", str(replay)])
    assert rc == 0, capsys.readouterr().err
    mine, theirs = maps_of(out), maps_of(replay)
    assert mine and mine.keys() == theirs.keys()
    for name in mine:
        assert np.abs(mine[name] - theirs[name]).max() <= 1e-6, name  # measured 0.0
    assert np.abs(read_exr(out / "after.exr") - read_exr(replay / "after.exr")).max() <= 1e-5  # measured 0.0


def test_verify_inputs(session, tmp_path):
    st = session["state"]
    v = st.verify_inputs(tmp_path / "v")
    assert v["scene"].is_file() and v["version"] == st.version and v["res"] == RES
    assert v["paint"].mask.any() and v["after"].shape == (64, 64, 3) and v["object_ids"].shape == (64, 64)
    reference.load_scene(v["scene"], res=RES)


def test_resume_after_a_crash_replays_the_accepted_stroke(tmp_path):
    out = tmp_path / "s"
    cfg = StudioConfig(scene=SCENE, outdir=out, res=RES, caches=0)
    a = StudioState(cfg)
    before = a.before()
    act(a, msg(id="s1", color=colour_near(before, 34, 58, (1.0, 0.55, 0.55))))
    second = msg(id="s2", points=[[20.0, 40.0]], color=colour_near(before, 20, 40, (0.6, 0.6, 1.0)))
    a.accept(second)                                # logged, never solved: the server dies here
    with pytest.raises(UserError, match="--resume"):
        StudioConfig(scene=SCENE, outdir=out, res=RES, caches=0).validate()
    steps = []
    b = StudioState(StudioConfig(scene=SCENE, outdir=out, caches=0, resume=True),
                    progress=lambda *p: steps.append(p))
    cur = b.current()
    assert cur.reason == "resume" and [h["id"] for h in cur.history] == ["s1", "s2"]
    assert [s[2] for s in steps if s[0] == "resume"][:2] == [0, 1]
    expect = a.apply(second).image                  # the crashed state's own solve, for comparison
    assert np.abs(cur.image - expect).max() <= 1e-6  # measured 0.0
    # a resumed session goes on: an undo gives the image after s1 alone
    assert [h["id"] for h in act(b, {"type": "undo"}).history] == ["s1"]


def test_outdir_rules(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / "x.txt").write_text("x")
    with pytest.raises(UserError, match="--resume"):
        StudioConfig(scene=SCENE, outdir=out).validate()
    with pytest.raises(UserError, match="strokes.json"):
        StudioConfig(scene=SCENE, outdir=out, resume=True).validate()
    (out / "strokes.json").write_text('{"strokes": []}')
    (out / "studio.json").write_text(json.dumps({"scene": str(ROOT / "scenes" / "twins.xml"),
                                                 "resolution": [64, 64], "caches": 0, "seed": 0}))
    with pytest.raises(UserError, match="twins.xml") as e:
        StudioConfig(scene=SCENE, outdir=out, resume=True).validate()
    assert "cornell.xml" in str(e.value)
    (out / "studio.json").write_text(json.dumps({"scene": str(SCENE), "resolution": [64, 64]}))
    with pytest.raises(UserError, match="64x64") as e:
        StudioConfig(scene=SCENE, outdir=out, resume=True, res=(128, 128)).validate()
    assert "128x128" in str(e.value)
    StudioConfig(scene=SCENE, outdir=out, resume=True).validate()


def test_cli_refuses_bad_inputs_before_serving(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MATEDIT_STUDIO_TOKEN", raising=False)
    cases = [(["studio", str(tmp_path / "none.xml")], "scene file not found"),
             (["studio", str(SCENE), "--res", "64by64", "-o", str(tmp_path / "a")], "--res"),
             (["studio", str(SCENE), "-o", str(tmp_path)], "--resume"),
             (["studio", str(SCENE), "--no-browser-hint", "-o", str(tmp_path / "c")], "--token")]
    (tmp_path / "x").write_text("x")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        cases.append((["studio", str(SCENE), "--port", str(port), "-o", str(tmp_path / "b")],
                      f"port {port} is in use; "))
        for argv, text in cases:
            assert main(argv) == 2
            err = capsys.readouterr().err
            assert text.rstrip("; ") in err and err.count("\n") == 1, err
    assert "--port 0" in err


def test_with_caches_quick_preview_then_refine_and_exact_undo(tmp_path):
    """With radiance caches a stroke is shown by the quick preview, refine() renders the full image of the same
    maps, and undo returns the image before the stroke bit for bit."""
    st = StudioState(StudioConfig(scene=SCENE, outdir=tmp_path / "s", res=RES, caches=400))
    assert st.has_indirect
    before = st.before().copy()
    c = act(st, msg(id="s1", color=colour_near(before, 34, 58, (1.0, 0.55, 0.55))))
    assert c.preview == "quick" and c.version == 1
    r = st.refine()
    assert r.reason == "refine" and r.preview == "full" and r.version == 2 and r.stroke_id == "s1"
    assert r.history == c.history and st.refine() is None
    diff = np.abs(r.image - c.image).max(axis=-1)
    change = np.abs(r.image - before).max(axis=-1)
    painted = st._paint().mask
    # On the painted pixels the quick preview (new BRDF, the old indirect light re-shaded; refine 0, the
    # interactive path) is the full render; elsewhere it misses the stroke's reflections and colour bleeding,
    # which arrive with refine().
    assert np.median(diff[painted]) < 0.02 * np.median(change[painted])  # measured 5.4e-4 against 0.097
    assert diff[~painted].max() > 0.5 * change[~painted].max()          # measured 0.050 against 0.050
    ind = act(st, msg(id="s2", points=[[20.0, 40.0]], mode="indirect",
                      color=colour_near(before, 20, 40, (1.0, 0.8, 0.8))))
    assert ind.edits and all(e["mode"] == "indirect" for e in ind.edits)
    st.refine()
    # The snapshots keep the images, not the lumitexel states (Editor full_states=0: a long session's memory)
    assert all("state" not in h.before.render for h in st.editor.history[1:])
    u = act(st, {"type": "undo"})
    assert np.array_equal(u.image, r.image)                      # the full image after s1, bit for bit
    assert st.refine() is None                                   # idle: re-derives the lumitexel state...
    again = act(st, msg(id="s3", points=[[40.0, 58.0]], color=colour_near(before, 40, 58, (0.6, 1.0, 0.6))))
    assert again.preview == "quick" and np.isfinite(again.image).all()   # ... the next quick preview splats
    st.refine()
    act(st, {"type": "undo"})
    assert np.array_equal(act(st, {"type": "undo"}).image, before)      # back past both, bit for bit
    assert np.array_equal(act(st, {"type": "reset"}).image, before)


def test_log_exposure_makes_the_replay_independent_of_defaults(tmp_path, capsys):
    """A soft stroke whose colour was chosen under exposure 2 in a session at exposure 2: the log says so, and
    ``matedit edit --paint`` without ``--exposure`` (default 1) replays the same maps."""
    out = tmp_path / "s"
    st = StudioState(StudioConfig(scene=SCENE, outdir=out, res=RES, caches=0, exposure=2.0))
    before = st.before()
    act(st, msg(id="e1", exposure=2.0, hardness=0.5, radius=4.0,
                color=colour_near(2.0 * before, 34, 58, (1.0, 0.6, 0.6))))
    log = json.loads((out / "strokes.json").read_text())["strokes"]
    assert log[0]["paint"][0]["exposure"] == 2.0 and log[0]["paint"][0]["hardness"] == 0.5
    st.save()
    rc = main(["edit", str(SCENE), "--paint", str(out / "strokes.json"), "--res", "64x64", "--caches", "0",
               "-o", str(tmp_path / "r")])
    assert rc == 0, capsys.readouterr().err
    mine, theirs = maps_of(out), maps_of(tmp_path / "r")
    assert mine and mine.keys() == theirs.keys()
    for name in mine:
        assert np.abs(mine[name] - theirs[name]).max() <= 1e-6, name  # measured 0.0


def test_a_second_save_removes_the_first_saves_stale_maps(tmp_path):
    out = tmp_path / "s"
    st = StudioState(StudioConfig(scene=SCENE, outdir=out, res=RES, caches=0))
    before = st.before()
    act(st, msg(id="a", color=colour_near(before, 34, 58, (1.0, 0.6, 0.6))))
    act(st, msg(id="b", points=[[20.0, 40.0]], color=colour_near(before, 20, 40, (0.6, 0.6, 1.0))))
    first = set(st.save())
    act(st, {"type": "undo"})
    second = set(st.save())
    gone = first - second
    assert gone and not any((out / g).exists() for g in gone)
    assert all((out / n).is_file() for n in second) and (out / "studio.json").is_file()
    reference.load_scene(out / "scene.xml", res=RES)
