"""The editor end to end on small renders (direct light only unless said: fast).

- test01: the direct solve is exact on its own linear model (factors built by hand).
- test02: a direct edit of the Cornell left wall reaches the paint in the approx after-render, writes a
  scene that loads back (validated) and whose bitmap is admissible; the input scene is untouched.
- test03: `matedit edit` refuses a non-empty OUTDIR and bad paint with exit 2 and writes nothing.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from edit.paint import paint_from_arrays, rasterize_strokes
from edit.solve import PixelFactors, solve_pixels
from matedit.color import display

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
    f = PixelFactors(pixels=np.arange(P), diffuse=d, specular=s, other=other, current=0.5 * target,
                     kd=np.full((P, 3), 0.5), ks=np.zeros((P, 3)), alpha=10.0, coverage=np.ones(P),
                     position=rng.normal(size=(P, 3)), normal=np.tile([0, 0, 1.0], (P, 1)))
    sol = solve_pixels(f, target, display(target), alphas=(40.0,))
    assert sol.option == "diffuse"
    assert np.allclose(sol.kd, kd_true, atol=1e-9) and np.max(sol.delta_e) < 1e-6
    # Unreachable: twice as bright as kd = 1 allows -> clamped, warned through `clamped`.
    sol = solve_pixels(f, 2.0 * d, display(2.0 * d), alphas=(40.0,), modes=("diffuse",))
    assert np.all(sol.kd <= 1.0) and sol.clamped.mean() > 0.5


def _hash(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test02_direct_edit_left_wall(tmp_path):
    import reference
    from edit.scene_writer import write_edited_scene
    from edit.session import EditSession

    before_hash = _hash(CORNELL)
    session = EditSession(CORNELL, res=(48, 48), caches=0, map_size=32)
    mask, srgb = rasterize_strokes([{"points": [[6, 20], [8, 28]], "radius": 2, "color": "#6a1810"}], 48, 48)
    paint = paint_from_arrays(mask, srgb)
    result = session.apply_paint(paint, mode="direct", refine=1)
    lw = session.names.index("left_wall")
    assert [e.name for e in result.edits] == ["left_wall"]
    # measured 0.05 (48x48, direct only)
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
    again = EditSession(out / "scene.xml", res=(48, 48), caches=0)
    assert np.median(np.abs(again.render() - result.after)[mask]) < 2e-3
    assert _hash(CORNELL) == before_hash


def test03_cli_refuses(tmp_path, capsys):
    from edit.cli import main
    out = tmp_path / "o"
    out.mkdir()
    (out / "x").write_text("keep")
    paint = tmp_path / "p.json"
    paint.write_text(json.dumps([{"points": [[5, 20]], "radius": 2, "color": "#aa2010"}]))
    assert main(["edit", str(CORNELL), "--paint", str(paint), "-o", str(out), "--res", "32x32", "--caches", "0"]) == 2
    assert sorted(p.name for p in out.iterdir()) == ["x"]
    out2 = tmp_path / "o2"
    assert main(["edit", str(CORNELL), "--paint", str(tmp_path / "nope.json"), "-o", str(out2)]) == 2
    bg = tmp_path / "bg.json"      # the top-left corner of the Cornell render at 32x32 is on the ceiling edge
    bg.write_text(json.dumps([{"points": [[100, 100]], "radius": 2, "color": "#aa2010"}]))
    assert main(["edit", str(CORNELL), "--paint", str(bg), "-o", str(out2), "--res", "32x32", "--caches", "0"]) == 2
    assert not out2.exists()
    assert "error" in capsys.readouterr().err
