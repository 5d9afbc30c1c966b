#!/usr/bin/env python3
"""Regenerate the small references committed in tests/references/ (see tests/reference_data.py).

Usage::

    .venv/bin/python scripts/make_test_references.py [NAME ...] [--check]

Without names, every reference is rendered. ``--check`` renders nothing and lists the references whose
scene no longer matches the hash they were made from (exit status 1 if any), as the test suite does.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    from tests import reference_data as data

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("names", nargs="*", metavar="NAME", help=f"references to make (default: all: "
                   f"{', '.join(r.name for r in data.REFERENCES)})")
    p.add_argument("--check", action="store_true", help="only report references whose scene hash is stale")
    args = p.parse_args(argv)
    unknown = [n for n in args.names if n not in data.BY_NAME]
    if unknown:
        p.error(f"unknown reference(s) {', '.join(unknown)}; known: {', '.join(data.BY_NAME)}")
    refs = [data.BY_NAME[n] for n in args.names] if args.names else list(data.REFERENCES)

    if args.check:
        from matedit.core.imageio import read_json
        from reference.scene import scene_hash
        stale = [r.name for r in refs
                 if not r.json.exists() or read_json(r.json)["scene_hash"] != scene_hash(r.scene_path)]
        for name in stale:
            print(f"stale: {name}")
        return 1 if stale else 0

    for ref in refs:
        t0 = time.perf_counter()
        meta = data.make(ref)
        print(f"{ref.name}: {ref.stage} {ref.res[0]}x{ref.res[1]}, {ref.spp} spp, noise relMSE "
              f"{meta['noise_relmse']:.1e}, {time.perf_counter() - t0:.1f} s -> {ref.exr.relative_to(ROOT)} "
              f"({ref.exr.stat().st_size // 1024} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
