#!/usr/bin/env python3
"""Compare two folders of matedit outputs EXR by EXR (and the edited scenes' XML); used by
``scripts/check_unchanged.sh``. Exit status 0 when every channel agrees within ``--rtol`` of its largest
value, 1 otherwise.

The ``shape_index`` channel of the G-buffer is left out: it holds Mitsuba registry ids of the hit shapes,
which depend on how many objects the process created before (``object_id`` is the stable id).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import OpenEXR


def read(path: Path) -> dict:
    with OpenEXR.File(str(path)) as f:
        return {k: np.array(v.pixels, dtype=np.float64) for k, v in f.parts[0].channels.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--rtol", type=float, default=1e-6, help="tolerance relative to the channel's largest value")
    args = p.parse_args(argv)
    bad, n = [], 0
    for a in sorted(args.old.rglob("*.exr")):
        b = args.new / a.relative_to(args.old)
        n += 1
        if not b.exists():
            bad.append(f"missing: {b}")
            continue
        x, y = read(a), read(b)
        for k in sorted(set(x) | set(y)):
            if k == "shape_index":
                continue
            if k not in x or k not in y or x[k].shape != y[k].shape:
                bad.append(f"{a.relative_to(args.old)}:{k}: channel missing or of another size")
                continue
            d = float(np.abs(x[k] - y[k]).max())
            scale = float(np.abs(x[k]).max()) + 1e-30
            if d > args.rtol * scale:
                bad.append(f"{a.relative_to(args.old)}:{k}: max difference {d:.3g} ({d / scale:.3g} relative)")
    for a in sorted(args.old.rglob("scene.xml")):
        b = args.new / a.relative_to(args.old)
        if not b.exists() or a.read_text() != b.read_text():
            bad.append(f"{a.relative_to(args.old)}: differs")
    for line in bad:
        print(line)
    print(f"{n} EXR files compared: {len(bad)} differences (relative tolerance {args.rtol:g})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
