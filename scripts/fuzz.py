"""The long fuzzing profile of issue #17: every input door of matedit with many generated inputs.

    PYTHONPATH=$PWD python scripts/fuzz.py --door all --examples 300 --seed 1 -o docs/benchmarks/fuzz.json

Each door (``scene``, ``paint``, ``strokes``, ``cli``, ``studio``; :mod:`tests.fuzz.doors`) draws ``--examples``
inputs from its hypothesis strategy (:mod:`tests.fuzz.strategies`, seeded by ``--seed``) and runs each through
the door's oracle. A progress line goes to stderr every few examples. The JSON written holds, per door, the
inputs tried, their outcomes (exit 0 / exit 2, accepted / refused), the findings by kind (internal error,
NaN output, partial output, ...), and the file of each finding, saved as a regression case
(``--regressions``, default tests/fuzz/regressions/) that tests/test_fuzz.py replays. ``--full-every K``: the
paint and stroke doors run every K-th accepted paint through the whole ``matedit edit`` (slow: seconds each).
"""
from __future__ import annotations

import argparse
import collections
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hypothesis import given, seed as hseed, settings  # noqa: E402

import reference  # noqa: E402
from matedit.core.imageio import write_json  # noqa: E402
from matedit.core.provenance import provenance  # noqa: E402
from tests.fuzz import doors, strategies  # noqa: E402

#: An input that takes longer than this (seconds) is listed in the JSON's ``slowest``.
SLOW_S = 5.0
STRATEGIES = {"scene": strategies.scene_examples, "paint": strategies.paint_examples,
              "strokes": strategies.stroke_examples, "cli": strategies.cli_examples,
              "studio": strategies.studio_examples}


def fuzz_door(door: str, examples: int, seed: int, regressions: Path, *, full_every: int = 0,
              progress_s: float = 15.0) -> dict:
    """Run ``examples`` generated inputs through ``door``; returns its counts, outcomes and findings."""
    outcomes: collections.Counter = collections.Counter()
    findings: collections.Counter = collections.Counter()
    saved: list[dict] = []
    slow: list[dict] = []
    state = {"n": 0, "accepted": 0, "last": time.monotonic()}
    t0 = time.monotonic()
    scratch = Path(tempfile.mkdtemp(prefix=f"matedit-fuzz-{door}-"))

    @hseed(seed)
    @settings(settings.get_profile("long"), max_examples=examples)
    @given(STRATEGIES[door]())
    def probe(example):
        state["n"] += 1
        folder = scratch / str(state["n"])
        kw = {}
        if door in ("paint", "strokes") and full_every:
            kw["full"] = (state["accepted"] % full_every) == full_every - 1
        t = time.monotonic()
        result = doors.check(door, example, folder, **kw)
        t = time.monotonic() - t
        if t > SLOW_S:
            slow.append({"seconds": round(t, 1), "outcome": result.outcome, "example": str(example)[:300]})
        if result.outcome in ("accepted", "exit 0") or result.outcome.startswith("accepted"):
            state["accepted"] += 1
        outcomes[result.outcome] += 1
        if result.finding:
            findings[result.finding] += 1
            path = doors.save_regression(regressions, door, example, result, note=f"scripts/fuzz.py --seed {seed}")
            saved.append({"kind": result.finding, "file": os.path.relpath(path, ROOT), "detail": result.detail[-600:]})
            print(f"fuzz {door}: FINDING {result.finding}: {result.detail[-300:]!r} -> {path.name}",
                  file=sys.stderr, flush=True)
        shutil.rmtree(folder, ignore_errors=True)
        if time.monotonic() - state["last"] > progress_s:
            state["last"] = time.monotonic()
            print(f"fuzz {door}: {state['n']}/{examples} inputs, {sum(findings.values())} finding(s), "
                  f"{time.monotonic() - t0:.0f} s", file=sys.stderr, flush=True)

    try:
        probe()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    seconds = time.monotonic() - t0
    print(f"fuzz {door}: done, {state['n']} inputs in {seconds:.0f} s, outcomes {dict(outcomes)}, "
          f"findings {dict(findings) or 0}", file=sys.stderr, flush=True)
    return {"inputs": state["n"], "seconds": round(seconds, 1), "outcomes": dict(outcomes),
            "findings": {k: findings.get(k, 0) for k in doors.FINDINGS}, "finding_files": saved,
            "slowest": sorted(slow, key=lambda s: -s["seconds"])[:10]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--door", choices=(*STRATEGIES, "all"), default="all")
    p.add_argument("--examples", type=int, default=200, help="inputs per door")
    p.add_argument("--seed", type=int, default=0, help="hypothesis seed (same seed -> same inputs)")
    p.add_argument("--full-every", type=int, default=10, metavar="K",
                   help="paint/strokes: every K-th accepted paint also runs the whole matedit edit (0: never)")
    p.add_argument("--regressions", default=str(ROOT / "tests" / "fuzz" / "regressions"))
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "benchmarks" / "fuzz.json"))
    args = p.parse_args(argv)
    if args.examples < 1:
        p.error("--examples must be >= 1")
    variant = reference.use_variant()
    names = list(STRATEGIES) if args.door == "all" else [args.door]
    t0 = time.monotonic()
    result = {}
    for door in names:
        result[door] = fuzz_door(door, args.examples, args.seed, Path(args.regressions), full_every=args.full_every)
    total = {k: sum(r["findings"][k] for r in result.values()) for k in doors.FINDINGS}
    out = {"command": "scripts/fuzz.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "examples_per_door": args.examples, "seed": args.seed, "full_every": args.full_every,
           "seconds": round(time.monotonic() - t0, 1), "doors": result, "findings_total": total,
           "property": "exit 0 with finite outputs, or exit 2 with one message naming the input; never exit 1, "
                       "a traceback, NaN in a file or a partial output",
           **provenance(variant)}
    write_json(args.output, out)
    print(f"wrote {args.output}: {sum(r['inputs'] for r in result.values())} inputs, findings {total}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
