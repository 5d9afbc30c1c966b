"""Paint input: stroke rasterisation, RGBA images, and every bad input (DESIGN.md sections 6-7).

- test01: a stroke paints exactly the pixels whose centres lie within its radius of the polyline.
- test02: an RGBA PNG round-trips; the target is display_inverse of the colour.
- test03: bad inputs are UserErrors naming the file (missing, wrong size, RGB, empty, bad JSON/colour).
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from edit.paint import load_paint, paint_from_arrays, painted_objects, rasterize_strokes
from matedit.core.color import display_inverse
from matedit.core.errors import UserError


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
