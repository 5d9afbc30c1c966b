#!/usr/bin/env python3
"""Regenerate the bundled PNG paints of ``scenes/paint/``, deterministically.

    .venv/bin/python scripts/make_paints.py [--out DIR] [--check]
    .venv/bin/python scripts/make_paints.py --recolour [--out DIR]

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

``twins_left_sphere_material.png`` (``--recolour`` only)
    256x256, for ``scenes/twins.xml``: a recolour of a patch of the left twin sphere, off its highlight -- the
    pixels within 6 px of the segment (64, 186)-(74, 176) -- as an image editor's *multiply* layer in linear
    light paints it: the approx render's radiance (``full``, 12,000 caches, seed 0) times
    :data:`TWIN_RECOLOUR` per channel, displayed; alpha 1 there, 0 elsewhere. A flat colour over a curved,
    shaded patch asks for a different BRDF at every pixel, which no one material can give both spheres; a
    recolour that keeps the shading is what a material change shows, so a ``material`` stroke of it can be
    checked on the other twin (``scripts/bench_edit_targets.py``). It depends on the renderer, so ``--check``
    leaves it out; it is regenerated on purpose only.

``cornell_sphere_floor_reflection_gold.png`` (``--recolour`` only)
    256x256, for ``scenes/cornell.xml``: the glossy-source indirect edit. Three thin strokes on the bottom of
    the mirror-like sphere, where it reflects the glossy floor (the floor holds about 98 % of the sphere's lobe
    weights there), each pixel painted the colour it shows in the approx render (``full``, 12,000 caches, seed
    0) of the scene with the floor's ``ks`` gold, :data:`GOLD_FLOOR_KS`: a paint an indirect edit of the floor
    can reach exactly, pixel by pixel (the reflection darkens and warms down the sphere, so one colour per
    stroke would not be), with ``--mode indirect``. Renderer-dependent too.

``gallery_spot_blue.json`` and ``gallery_floor_reflection_left_wall_green.png`` (``--recolour`` only)
    256x256, for ``scenes/gallery.xml``, the complex scene's pair: a sculpture's colour, and a wall's colour
    painted on its reflection in the glossy floor. Both come from approx renders (``full``, 4,000 caches --
    12,000 on the gallery's 384,914 triangles need over 4 GiB --, seed 0). The stroke JSON is one stroke across
    the white Spot cow's body (:data:`SPOT_BODY_STROKE`, every pixel on the cow) in the median display colour
    of its pixels with the cow's ``kd`` :data:`SPOT_BLUE_KD` (a colour the cow's BRDF shows; ``--mode direct
    --reach object``). The PNG paints the floor pixels within :data:`REFLECTION_BOX`, at least
    :data:`REFLECTION_MARGIN` pixels from any other object, whose display colour moves by more than
    :data:`REFLECTION_MIN_DELTA_E` ΔE2000 when the left wall's ``kd`` is :data:`LEFT_WALL_GREEN_KD` -- the
    wall's reflection in the parquet --, each in its colour in that render: a paint the left wall reaches
    pixel by pixel with ``--mode indirect --source left_wall`` (the wall is edited, the floor keeps its BRDF).

Everything else here is integer pixel arithmetic and one rounding per pixel (no random numbers), so rerunning the
script writes the same pixels. ``--check`` only compares the paint already in ``--out`` with a freshly
generated one (exit 1 if they differ).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_erosion

import reference
from edit.paint import rasterize_strokes
from edit.session import EditSession
from edit.settings import EditSettings
from matedit.core.color import display, parse_hex_color, to_uint8
from matedit.core.imageio import read_png, write_png_uint8
from matedit.core.metrics import delta_e2000

ROOT = Path(__file__).resolve().parents[1]

#: The floor dab's colour (display sRGB).
FLOOR_DOT_COLOR = "#5a7a4a"
#: The twin sphere's recolour: linear radiance factor per channel (kd 0.55, 0.30, 0.20 -> about 0.28, 0.36,
#: 0.32 on the diffuse lobe, which kd + ks <= 1 admits with the sphere's ks 0.3).
TWIN_RECOLOUR = (0.5, 1.2, 1.6)
#: The floor's specular colour in the render the glossy-source paint is taken from.
GOLD_FLOOR_KS = (0.5, 0.25, 0.06)
#: The gallery's Spot cow recoloured (``kd``) in the render its two paints are taken from.
SPOT_BLUE_KD = (0.08, 0.25, 0.70)
#: The stroke across the cow's body (pixel coordinates at 256x256).
SPOT_BODY_STROKE = {"points": [[51, 175], [62, 179]], "radius": 4}
#: The gallery's left wall recoloured (``kd``) in the render its floor-reflection paint is taken from.
LEFT_WALL_GREEN_KD = (0.18, 0.50, 0.28)
#: Where the floor reflection paint may lie: (x0, y0, x1, y1), pixels at 256x256 (the floor by the left wall).
REFLECTION_BOX = (0, 150, 60, 256)
#: Painted floor pixels keep this many pixels from any other object (so that the report's resampling of the
#: paint to 128 or 64 pixels still paints the floor only).
REFLECTION_MARGIN = 4
#: The smallest ΔE2000 the recolour must move a floor pixel by for it to be painted.
REFLECTION_MIN_DELTA_E = 4.0
#: The glossy-source paint's strokes (pixel coordinates at 256x256): thin lines across the sphere's bottom.
SPHERE_BOTTOM_STROKES = [{"points": [[81, 213.5 + 3 * i], [95, 213.5 + 3 * i]], "radius": 1.5} for i in range(3)]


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


def recolour(scene: Path, strokes: list, factor=(1.0, 1.0, 1.0), res: int = 256, caches: int = 12000,
             materials: dict | None = None) -> np.ndarray:
    """An RGBA uint8 paint: the approx ``full`` render of ``scene`` -- with the objects of ``materials``
    (``{name: {"ks": ...}}``) given those parameters -- times ``factor`` (linear, per channel), displayed,
    where the ``strokes`` (stroke-JSON polylines) paint; transparent elsewhere."""
    session = EditSession(scene, res=(res, res), caches=caches, seed=0)
    for name, params in (materials or {}).items():
        session.renderer.set_material(session.names.index(name), **params)
    mask, _ = rasterize_strokes([{**st, "color": "#000000"} for st in strokes], res, res)
    shown = to_uint8(display(session.render() * np.asarray(factor, dtype=np.float64)))
    out = np.zeros((res, res, 4), dtype=np.uint8)
    out[mask, :3] = shown[mask]
    out[mask, 3] = 255
    return out


def gallery_paints(res: int = 256, caches: int = 4000) -> dict:
    """The gallery's pair (module docstring): ``{"gallery_spot_blue.json": [stroke],
    "gallery_floor_reflection_left_wall_green.png": RGBA uint8}``."""
    session = EditSession(ROOT / "scenes" / "gallery.xml", res=(res, res), caches=caches, seed=0)
    before = to_uint8(display(session.render()))
    ids = session.gbuffer.object_id_image()
    spot, wall, floor_id = (session.names.index(n) for n in ("spot", "left_wall", "floor"))
    session.renderer.set_material(spot, kd=SPOT_BLUE_KD)
    after = to_uint8(display(session.render()))
    mask, _ = rasterize_strokes([{**SPOT_BODY_STROKE, "color": "#000000"}], res, res)
    body = mask & (ids == spot)
    if (mask & ~body).any():                            # a stroke off the cow would edit what it touches too
        raise SystemExit(f"SPOT_BODY_STROKE paints {int((mask & ~body).sum())} pixels off the cow: move it")
    colour = "#" + "".join(f"{int(v):02x}" for v in np.median(after[body], axis=0).round())
    session.renderer.reset_material(spot)
    session.renderer.set_material(wall, kd=LEFT_WALL_GREEN_KD)
    green = to_uint8(display(session.render()))
    x0, y0, x1, y1 = REFLECTION_BOX
    box = np.zeros((res, res), dtype=bool)
    box[y0:y1, x0:x1] = True
    inner = binary_erosion(ids == floor_id, structure=np.ones((2 * REFLECTION_MARGIN + 1,) * 2, dtype=bool))
    moved = delta_e2000(before / 255.0, green / 255.0) > REFLECTION_MIN_DELTA_E
    paint = box & moved & inner
    png = np.zeros((res, res, 4), dtype=np.uint8)
    png[paint, :3] = green[paint]
    png[paint, 3] = 255
    return {"gallery_spot_blue.json": [{**SPOT_BODY_STROKE, "color": colour}],
            "gallery_floor_reflection_left_wall_green.png": png}


def recolours() -> dict[str, np.ndarray]:
    """The renderer-made paints (``--recolour``; the module docstring describes each)."""
    return {"twins_left_sphere_material.png": recolour(ROOT / "scenes" / "twins.xml",
                                                       [{"points": [[64, 186], [74, 176]], "radius": 6}],
                                                       TWIN_RECOLOUR),
            "cornell_sphere_floor_reflection_gold.png": recolour(ROOT / "scenes" / "cornell.xml", SPHERE_BOTTOM_STROKES,
                                                                 materials={"floor": {"ks": GOLD_FLOOR_KS}}),
            **gallery_paints()}


def paints() -> dict[str, np.ndarray]:
    """Every bundled PNG paint by file name (the module docstring describes each)."""
    return {"cornell_floor_soft_dot.png": soft_dot(256, 256, (132, 232), radius=5.0, feather=6.0,
                                                   color=FLOOR_DOT_COLOR)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "scenes" / "paint", help="folder of the paints")
    ap.add_argument("--check", action="store_true", help="compare the paints in --out with fresh ones only")
    ap.add_argument("--recolour", action="store_true",
                    help="write the paints made from a render instead (renderer-dependent; not checked)")
    ap.add_argument("--only", nargs="+", default=None, metavar="NAME",
                    help="with --recolour: write only these paints (e.g. the gallery's, which take minutes)")
    args = ap.parse_args(argv)
    bad = 0
    if args.recolour:
        reference.use_variant()
    made = paints()
    if args.recolour and not args.check:
        made = gallery_paints() if args.only and all(n.startswith("gallery_") for n in args.only) else recolours()
    for name, img in made.items():
        if args.only and name not in args.only:
            continue
        path = args.out / name
        if args.check:
            same = path.is_file() and np.array_equal(np.rint(read_png(path) * 255.0).astype(np.uint8), img)
            print(f"{'ok' if same else 'DIFFERS'}  {path}")
            bad += not same
        elif path.suffix == ".json":                     # a stroke paint
            path.write_text(json.dumps(img) + "\n")
            print(f"wrote {path}: {len(img)} stroke(s), colour {img[0]['color']}")
        else:
            write_png_uint8(path, img)
            alpha, t = img[..., 3] / 255.0, EditSettings.paint_alpha_threshold
            print(f"wrote {path}: {img.shape[1]}x{img.shape[0]}, {int((alpha >= t).sum())} px with alpha >= {t:g} "
                  f"(painted), {int((alpha > 0).sum())} px with alpha > 0")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
