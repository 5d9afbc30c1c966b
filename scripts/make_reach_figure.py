#!/usr/bin/env python
"""The pictures of ``docs/editing.md``: one stroke, three reaches (``local``, ``object``, ``material``).

    .venv/bin/python scripts/make_reach_figure.py [--out docs/img] [--caches 12000] [--res 256]

Two rows of approx renders (the fast path the editor previews with), each ``before | paint | after`` per
reach, the paint drawn over the before-render at full opacity:

- ``reach_floor.png``: the bundled soft dot on the glossy floor of ``scenes/cornell.xml``
  (``scenes/paint/cornell_floor_soft_dot.png``) with reach ``local`` (default feather 4 px) and ``object``;
- ``reach_twins.png``: the bundled stroke on the left sphere of ``scenes/twins.xml``
  (``scenes/paint/twins_left_sphere_material.png``) with reach ``local``, ``object`` and ``material``.

Deterministic (seed 0); each picture has a JSON sidecar with the settings, timings and commit.
"""
from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

import reference
from edit.paint import load_paint
from edit.session import EditSession
from matedit.core.color import display, to_uint8
from matedit.core.imageio import write_json
from matedit.core.provenance import provenance

ROOT = Path(__file__).resolve().parents[1]
FIGURES = {
    "reach_floor": ("cornell.xml", "cornell_floor_soft_dot.png", ("local", "object")),
    "reach_twins": ("twins.xml", "twins_left_sphere_material.png", ("local", "object", "material")),
}


def _tile(image: np.ndarray, label: str) -> Image.Image:
    """An 8-bit tile with a label on a dark band at its top."""
    tile = Image.fromarray(image)
    draw = ImageDraw.Draw(tile)
    draw.rectangle([0, 0, tile.width, 14], fill=(0, 0, 0))
    draw.text((4, 2), label, fill=(255, 255, 255))
    return tile


def figure(name: str, scene: str, paint_file: str, reaches, res: int, caches: int, out: Path) -> dict:
    t0 = time.perf_counter()
    session = EditSession(ROOT / "scenes" / scene, res=(res, res), caches=caches, seed=0)
    paint = load_paint(ROOT / "scenes" / "paint" / paint_file, width=res, height=res)
    before = session.render()
    shown = display(before)
    overlay = np.where(paint.mask[..., None], paint.srgb, shown)
    tiles = [_tile(to_uint8(shown), "before"), _tile(to_uint8(overlay), "paint")]
    changed = {}
    for reach in reaches:
        session.reset()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = session.apply_paint(paint, mode="direct", reach=reach)
        tiles.append(_tile(to_uint8(display(result.after)), f"after, reach {reach}"))
        changed[reach] = sorted({n for e in result.edits for n in e.info.get("reached", [e.name])})
    strip = Image.new("RGB", (res * len(tiles), res))
    for i, tile in enumerate(tiles):
        strip.paste(tile, (i * res, 0))
    out.mkdir(parents=True, exist_ok=True)
    strip.save(out / f"{name}.png")
    meta = {"scene": scene, "paint": paint_file, "reaches": list(reaches), "objects_changed": changed, "res": res,
            "caches": caches, "seconds": time.perf_counter() - t0, "provenance": provenance()}
    write_json(out / f"{name}.json", meta)
    print(f"wrote {out / name}.png ({meta['seconds']:.0f} s): {changed}", flush=True)
    return meta


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--caches", type=int, default=12000)
    args = ap.parse_args()
    reference.use_variant()
    for name, (scene, paint, reaches) in FIGURES.items():
        figure(name, scene, paint, reaches, args.res, args.caches, Path(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
