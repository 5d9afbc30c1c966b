"""Paint input: stroke rasterisation, RGBA images, and every bad input (DESIGN.md sections 6-7).

- test01: a stroke paints exactly the pixels whose centres lie within its radius of the polyline.
- test02: an RGBA PNG round-trips; the target is display_inverse of the colour.
- test03: bad inputs are UserErrors naming the file (missing, wrong size, RGB, empty, bad JSON/colour).
- test04: an RGBA image paints where alpha >= the threshold (default EditSettings.paint_alpha_threshold), alpha
  is the weight there; a hard-alpha image paints what it painted with any threshold.
- test05: paint on the flattened render (``base``): exactly the pixels changed by more than BASE_TOLERANCE
  levels are painted, in the paint's colour; an RGBA paint is flattened over the base first.
- test06: the bad inputs of image-editor paint: alpha all below the threshold (the message gives both), a
  threshold outside (0, 1], a base of the wrong size, a paint identical to its base, a base with strokes.
- test07: the bundled soft dot (scenes/paint/cornell_floor_soft_dot.png) is what scripts/make_paints.py
  writes, and its halo is not painted.
"""
from __future__ import annotations

import json
import runpy
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from edit.paint import BASE_TOLERANCE, load_paint, paint_from_arrays, paint_from_rgba, painted_objects, rasterize_strokes
from edit.settings import EditSettings
from matedit.core.color import display_inverse
from matedit.core.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def test01_stroke_raster():
    mask, srgb = rasterize_strokes([{"points": [[2.5, 2.5], [7.5, 2.5]], "radius": 1.0, "color": "#ff0000"}], 10, 6)
    # Brute force: distance of every pixel centre to the segment y = 2.5, x in [2.5, 7.5].
    ys, xs = np.mgrid[0:6, 0:10] + 0.5
    dist = np.hypot(xs - np.clip(xs, 2.5, 7.5), ys - 2.5)
    expected = dist <= 1.0
    assert expected.sum() == 6 * 3 + 2     # a 6x3 band plus one cap pixel at each end
    assert np.array_equal(mask, expected)
    assert np.allclose(srgb[mask], [1, 0, 0])


def test02_rgba_image(tmp_path):
    a = np.zeros((4, 5, 4), np.uint8)
    a[1, 2] = [200, 40, 20, 255]
    Image.fromarray(a, "RGBA").save(tmp_path / "p.png")
    paint = load_paint(tmp_path / "p.png", width=5, height=4)
    assert paint.pixel_count == 1 and paint.mask[1, 2]
    assert np.allclose(paint.target[1, 2], display_inverse(np.array([200, 40, 20]) / 255.0), atol=1e-6)


def test03_bad_inputs(tmp_path):
    with pytest.raises(UserError, match="not found"):
        load_paint(tmp_path / "missing.json", width=4, height=4)
    Image.fromarray(np.zeros((4, 4, 4), np.uint8), "RGBA").save(tmp_path / "empty.png")
    with pytest.raises(UserError, match="alpha is 0"):
        load_paint(tmp_path / "empty.png", width=4, height=4)
    with pytest.raises(UserError, match="5x5"):
        load_paint(tmp_path / "empty.png", width=5, height=5)
    Image.fromarray(np.zeros((4, 4, 3), np.uint8), "RGB").save(tmp_path / "rgb.png")
    with pytest.raises(UserError, match="alpha channel"):
        load_paint(tmp_path / "rgb.png", width=4, height=4)
    (tmp_path / "bad.json").write_text("[{")
    with pytest.raises(UserError, match="JSON"):
        load_paint(tmp_path / "bad.json", width=4, height=4)
    (tmp_path / "col.json").write_text(json.dumps([{"points": [[1, 1]], "radius": 1, "color": "red"}]))
    with pytest.raises(UserError, match="rrggbb"):
        load_paint(tmp_path / "col.json", width=4, height=4)
    (tmp_path / "out.json").write_text(json.dumps([{"points": [[100, 100]], "radius": 1, "color": "#ff0000"}]))
    with pytest.raises(UserError, match="empty mask"):
        load_paint(tmp_path / "out.json", width=4, height=4)
    mask, srgb = rasterize_strokes([{"points": [[1, 1]], "radius": 1, "color": "#ff0000"}], 4, 4)
    with pytest.raises(UserError, match="background"):
        painted_objects(paint_from_arrays(mask, srgb), np.full((4, 4), 0xFFFFFFFF, np.uint32))


def _png(path, a):
    Image.fromarray(np.asarray(a, np.uint8), "RGBA" if a.shape[-1] == 4 else "RGB").save(path)
    return path


def test04_alpha_threshold_and_weight(tmp_path):
    assert EditSettings().paint_alpha_threshold == 0.5
    a = np.zeros((1, 7, 4), np.uint8)
    a[0, :, :3] = [200, 40, 20]
    a[0, :, 3] = [255, 200, 128, 127, 40, 1, 0]       # a soft brush's fall-off
    paint = load_paint(_png(tmp_path / "soft.png", a), width=7, height=1)
    assert paint.mask.tolist() == [[True, True, True, False, False, False, False]]   # 128/255 >= 0.5 > 127/255
    assert np.allclose(paint.weight, [[1.0, 200 / 255, 128 / 255, 0, 0, 0, 0]])
    assert np.allclose(paint.srgb[paint.mask], np.array([200, 40, 20]) / 255.0)
    assert np.all(paint.target[~paint.mask] == 0)
    assert load_paint(tmp_path / "soft.png", width=7, height=1, alpha_threshold=0.1).pixel_count == 5
    assert load_paint(tmp_path / "soft.png", width=7, height=1, alpha_threshold=1.0).pixel_count == 1
    # Hard alpha (0 or 1): the same pixels as the rule alpha > 0, whatever the threshold.
    hard = np.zeros((4, 5, 4), np.uint8)
    hard[1:3, 1:4] = [10, 200, 30, 255]
    for t in (1e-3, 0.5, 1.0):
        p = paint_from_rgba(hard / 255.0, alpha_threshold=t)
        assert np.array_equal(p.mask, hard[..., 3] > 0) and np.all(p.weight[p.mask] == 1.0)
    # Strokes and plain arrays weigh 1 where painted.
    mask, srgb = rasterize_strokes([{"points": [[2, 2]], "radius": 1, "color": "#ff0000"}], 4, 4)
    assert np.array_equal(paint_from_arrays(mask, srgb).weight, mask.astype(float))


def test05_paint_on_the_render(tmp_path):
    rng = np.random.default_rng(3)
    base = rng.integers(0, 256, (12, 10, 3), dtype=np.uint8)
    painted = base.copy()
    painted[3:6, 2:5] = [230, 30, 20]                                  # the stroke
    jitter = (rng.integers(-BASE_TOLERANCE, BASE_TOLERANCE + 1, base.shape)).astype(int)
    jitter[3:6, 2:5] = 0
    painted = np.clip(painted.astype(int) + jitter, 0, 255).astype(np.uint8)   # an editor's re-encoding noise
    stroke = np.zeros((12, 10), bool)
    stroke[3:6, 2:5] = True
    stroke &= np.abs(base.astype(int) - [230, 30, 20]).max(axis=-1) > BASE_TOLERANCE
    _png(tmp_path / "base.png", base)
    paint = load_paint(_png(tmp_path / "paint.png", painted), width=10, height=12, base=tmp_path / "base.png")
    assert np.array_equal(paint.mask, stroke)
    assert np.allclose(paint.srgb[paint.mask], np.array([230, 30, 20]) / 255.0)
    assert np.all(paint.weight[paint.mask] == 1.0)
    # An RGBA paint is flattened over the base: a transparent layer with one opaque dab paints the dab only,
    # and the base may carry an alpha channel of its own.
    layer = np.zeros((12, 10, 4), np.uint8)
    layer[7, 6] = [230, 30, 20, 255]
    base_rgba = np.concatenate([base, np.full((12, 10, 1), 255, np.uint8)], axis=-1)
    _png(tmp_path / "base_rgba.png", base_rgba)
    dab = load_paint(_png(tmp_path / "layer.png", layer), width=10, height=12, base=tmp_path / "base_rgba.png")
    assert dab.pixel_count == int(np.abs(base[7, 6].astype(int) - [230, 30, 20]).max() > BASE_TOLERANCE)


def test06_image_editor_bad_inputs(tmp_path):
    faint = np.zeros((4, 4, 4), np.uint8)
    faint[1, 1] = [200, 40, 20, 100]
    with pytest.raises(UserError, match=r"largest alpha is 0\.392 \(100/255\), below the threshold 0\.5") as e:
        load_paint(_png(tmp_path / "faint.png", faint), width=4, height=4)
    assert "faint.png" in str(e.value) and "--alpha-threshold" in str(e.value)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(UserError, match="--alpha-threshold"):
            load_paint(tmp_path / "faint.png", width=4, height=4, alpha_threshold=bad)
    assert load_paint(tmp_path / "faint.png", width=4, height=4, alpha_threshold=0.3).pixel_count == 1
    base = np.full((4, 4, 3), 90, np.uint8)
    _png(tmp_path / "base.png", base)
    _png(tmp_path / "small.png", base[:3])
    with pytest.raises(UserError, match="base render is 4x3, the edit renders at 4x4") as e:
        load_paint(_png(tmp_path / "p.png", base), width=4, height=4, base=tmp_path / "small.png")
    assert "small.png" in str(e.value) and "--res 4x3" in str(e.value)
    with pytest.raises(UserError, match="does not differ from the base render"):
        load_paint(tmp_path / "p.png", width=4, height=4, base=tmp_path / "base.png")
    near = base.copy()
    near[0, 0] += BASE_TOLERANCE                                       # within the tolerance: not paint
    with pytest.raises(UserError, match=f"largest difference {BASE_TOLERANCE}/255"):
        load_paint(_png(tmp_path / "near.png", near), width=4, height=4, base=tmp_path / "base.png")
    with pytest.raises(UserError, match="base render not found"):
        load_paint(tmp_path / "p.png", width=4, height=4, base=tmp_path / "nope.png")
    with pytest.raises(UserError, match="paint is 4x3, the base render"):
        load_paint(tmp_path / "small.png", width=4, height=4, base=tmp_path / "base.png")
    (tmp_path / "s.json").write_text(json.dumps([{"points": [[1, 1]], "radius": 1, "color": "#ff0000"}]))
    with pytest.raises(UserError, match="--base is for paint images") as e:
        load_paint(tmp_path / "s.json", width=4, height=4, base=tmp_path / "base.png")
    assert "s.json" in str(e.value)


def test07_bundled_soft_dot(tmp_path, capsys):
    script = runpy.run_path(str(ROOT / "scripts" / "make_paints.py"))
    assert script["main"](["--check"]) == 0, capsys.readouterr().out
    assert script["main"](["--out", str(tmp_path)]) == 0
    fresh = np.asarray(Image.open(tmp_path / "cornell_floor_soft_dot.png"))
    bundled = np.asarray(Image.open(ROOT / "scenes" / "paint" / "cornell_floor_soft_dot.png"))
    assert np.array_equal(fresh, bundled)
    paint = load_paint(ROOT / "scenes" / "paint" / "cornell_floor_soft_dot.png", width=256, height=256)
    ys, xs = np.mgrid[0:256, 0:256]
    assert np.array_equal(paint.mask, (xs - 132) ** 2 + (ys - 232) ** 2 <= 25)     # the 5-px dab: 81 px
    halo = (bundled[..., 3] > 0) & ~paint.mask
    assert paint.pixel_count == 81 and halo.sum() > paint.pixel_count            # a faint ring, not paint
    assert json.loads((ROOT / "scenes" / "paint" / "modes.json").read_text())["cornell_floor_soft_dot.png"] == "direct"


def test08_soft_brush_and_exposure_keys():
    """The studio's brush keys: ``hardness`` gives the closed-form smoothstep fall-off as the weight,
    ``exposure`` the colour's own exposure; a soft stroke composites over a hard one (premultiplied over)."""
    from edit.paint import MIN_BRUSH_WEIGHT, paint_from_strokes
    r, h = 6.0, 0.5
    p = paint_from_strokes([{"points": [[16, 16]], "radius": r, "hardness": h, "color": "#804020"}], 32, 32)
    ys, xs = np.mgrid[0:32, 0:32] + 0.5
    d = np.hypot(xs - 16, ys - 16)
    t = np.clip((d - h * r) / (r - h * r), 0, 1)
    w = np.where(d <= r, 1 - t * t * (3 - 2 * t), 0.0)
    expected_mask = w >= MIN_BRUSH_WEIGHT
    assert np.array_equal(p.mask, expected_mask)
    assert np.allclose(p.weight, np.where(expected_mask, w, 0.0), atol=1e-12)
    assert p.weight[16, 16] == 1.0 and 0.0 < p.weight[16, 21] < 1.0     # centre hard, rim soft
    colour = display_inverse(np.array([0x80, 0x40, 0x20]) / 255.0)
    assert np.allclose(p.target[p.mask], colour, atol=1e-12)
    # exposure: the colour chosen under exposure 2 asks for half the radiance
    q = paint_from_strokes([{"points": [[16, 16]], "radius": 3, "color": "#804020", "exposure": 2.0}], 32, 32)
    assert np.allclose(q.target[q.mask], colour / 2.0, atol=1e-12)
    # a soft stroke over a hard one: A = w + (1 - w), P = w T2 + (1 - w) T1 on the overlap
    s = paint_from_strokes([{"points": [[10, 16], [22, 16]], "radius": 4, "color": "#ff0000"},
                            {"points": [[16, 16]], "radius": r, "hardness": 0.0, "color": "#0000ff"}], 32, 32)
    t0 = np.clip(d / r, 0, 1)
    w2 = np.where(d <= r, 1 - t0 * t0 * (3 - 2 * t0), 0.0)
    red, blue = display_inverse(np.array([1.0, 0, 0])), display_inverse(np.array([0, 0, 1.0]))
    px = (16, 18)                                   # on the red band and inside the blue disk
    assert np.allclose(s.target[px], w2[px] * blue + (1 - w2[px]) * red, atol=1e-12)
    assert s.weight[px] == pytest.approx(1.0)
    for bad, field in (({"hardness": 1.5}, "hardness"), ({"hardness": "soft"}, "hardness"),
                       ({"exposure": 0}, "exposure"), ({"exposure": float("nan")}, "exposure")):
        with pytest.raises(UserError, match=field):
            paint_from_strokes([{"points": [[4, 4]], "radius": 2, "color": "#ff0000", **bad}], 8, 8)
