#!/usr/bin/env python3
"""Regenerate the bundled PNG paints of ``scenes/paint/``, deterministically.

    .venv/bin/python scripts/make_paints.py [--out DIR] [--check]

Paint written (8-bit RGBA PNG, straight alpha, RGB 0 where alpha is 0, as image editors save a layer):

``cornell_floor_soft_dot.png``
    256x256, for ``scenes/cornell.xml``: one dab of a soft round brush on the glossy floor, in front of the
    box and clear of the sphere's shadow, centred on pixel (132, 232). Alpha is 1 within 2 px of the
    centre and falls linearly to 0 at 8 px, so it is 0.5 at 5 px: with the default alpha threshold
    (``EditSettings.paint_alpha_threshold``, 0.5) the dab paints the 81 pixels whose centres lie within
    5 px of the dab's centre (the stroke as drawn); the fainter ring out to 8 px is the brush's
    antialiasing, which an ``alpha > 0`` rule would count as paint. Its colour, :data:`FLOOR_DOT_COLOR`, a moss
    green, is one the floor's Phong BRDF can show (``kd + ks <= 1`` with its ``ks`` 0.5: the direct edit
    reports it reachable, no "not reachable" warning). The pixel
    centred dab is symmetric, and its centre (x = 4 mod 8, y = 8 mod 16) keeps a painted pixel when the
    report resamples the paint (nearest neighbour) to 128, 64, 32 or 16 pixels.

Everything here is integer pixel arithmetic and one rounding per pixel (no random numbers), so rerunning the
script writes the same pixels. ``--check`` only compares the paint already in ``--out`` with a freshly
generated one (exit 1 if they differ).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from edit.settings import EditSettings
from matedit.core.color import parse_hex_color
from matedit.core.imageio import read_png, write_png_uint8

ROOT = Path(__file__).resolve().parents[1]

#: The floor dab's colour (display sRGB).
FLOOR_DOT_COLOR = "#5a7a4a"


def soft_dot(width: int, height: int, centre: tuple[int, int], radius: float, feather: float,
             color: str) -> np.ndarray:
    """An RGBA uint8 image of one soft round brush dab centred on pixel ``centre`` (x, y).

    Alpha is ``clip((radius + feather / 2 - r) / feather, 0, 1)`` at distance ``r`` (pixel centre to
    pixel centre): 1 inside ``radius - feather / 2``, 0.5 at ``radius``, 0 beyond ``radius + feather / 2``;
    RGB is ``color`` where alpha > 0 and 0 elsewhere.
    """
    ys, xs = np.mgrid[0:height, 0:width]
    r = np.hypot(xs - centre[0], ys - centre[1])
    alpha = np.clip((radius + 0.5 * feather - r) / feather, 0.0, 1.0)
    a8 = np.floor(255.0 * alpha + 0.5).astype(np.uint8)
    rgb8 = np.floor(255.0 * np.asarray(parse_hex_color(color, where="soft_dot")) + 0.5).astype(np.uint8)
    out = np.zeros((height, width, 4), dtype=np.uint8)
    out[a8 > 0, :3] = rgb8
    out[..., 3] = a8
    return out


def paints() -> dict[str, np.ndarray]:
    """Every bundled PNG paint by file name (the module docstring describes each)."""
    return {"cornell_floor_soft_dot.png": soft_dot(256, 256, (132, 232), radius=5.0, feather=6.0,
                                                   color=FLOOR_DOT_COLOR)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "scenes" / "paint", help="folder of the paints")
    ap.add_argument("--check", action="store_true", help="compare the paints in --out with fresh ones only")
    args = ap.parse_args(argv)
    bad = 0
    for name, img in paints().items():
        path = args.out / name
        if args.check:
            same = path.is_file() and np.array_equal(np.rint(read_png(path) * 255.0).astype(np.uint8), img)
            print(f"{'ok' if same else 'DIFFERS'}  {path}")
            bad += not same
        else:
            write_png_uint8(path, img)
            alpha, t = img[..., 3] / 255.0, EditSettings.paint_alpha_threshold
            print(f"wrote {path}: {img.shape[1]}x{img.shape[0]}, {int((alpha >= t).sum())} px with alpha >= {t:g} "
                  f"(painted), {int((alpha > 0).sum())} px with alpha > 0")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
