"""Property-based fuzzing of every input door, the CI profile (issue #17; tests/fuzz/).

Each door's test draws a fixed set of inputs (hypothesis profile ``ci``: derandomized, no database, no
deadline) from its strategy and runs each through the door's oracle (:func:`tests.fuzz.doors.check`): exit 0
with finite outputs, or exit 2 with one message naming the input -- never an internal error, a traceback,
NaN in a file or a partial output. The budgets per door keep the whole file near a minute on the 2-core CI
machine; the long profile is ``scripts/fuzz.py`` (docs/benchmarks/fuzz.json). Every committed regression
input (``tests/fuzz/regressions/*.json``, the long profile's findings) is replayed, and must now hold the
property. The number of inputs tried per door is printed (``fuzz DOOR: N inputs tried``).

The oracle itself must be able to fail: ``test_oracle_catches_*`` feed it a door that writes NaN, one that
leaves a partial file behind, one that raises a plain exception, and check that each is a finding.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest
from hypothesis import given, settings

from matedit.core.errors import UserError
from matedit.core.imageio import write_exr
from tests.fuzz import doors, strategies

REGRESSIONS = sorted((Path(__file__).parent / "fuzz" / "regressions").glob("*.json"))
#: Inputs per door in CI (the long profile: scripts/fuzz.py --examples N).
CI_EXAMPLES = {"scene": 20, "paint": 60, "strokes": 40, "cli": 20, "studio": 80}
#: CI's CLI door leaves out ``edit`` (an accepted edit takes seconds even at 16x16; its paint and log inputs
#: are the paint and strokes doors, its options are fuzzed by the long profile).
CI_COMMANDS = ("render", "compare", "studio")


def _door_test(door: str, strategy):
    def test(tmp_path_factory, capsys):
        tried = []

        @settings(settings.get_profile("ci"), max_examples=CI_EXAMPLES[door])
        @given(example=strategy)
        def run(example):
            tried.append(1)
            result = doors.check(door, example, tmp_path_factory.mktemp(door))
            assert result.finding is None, f"{door}: {result.finding}: {result.detail}\nexample: {example}"
        try:
            run()
        finally:
            with capsys.disabled():                  # the count per door goes into CI's log
                print(f"\nfuzz {door}: {len(tried)} inputs tried (CI profile)")
    test.__name__ = f"test_fuzz_{door}"
    return test


test_fuzz_scene = _door_test("scene", strategies.scene_examples())
test_fuzz_paint = _door_test("paint", strategies.paint_examples())
test_fuzz_strokes = _door_test("strokes", strategies.stroke_examples())
test_fuzz_cli = _door_test("cli", strategies.cli_examples(CI_COMMANDS))
test_fuzz_studio = _door_test("studio", strategies.studio_examples())


@pytest.mark.parametrize("path", REGRESSIONS, ids=[p.stem for p in REGRESSIONS])
def test_regression_inputs_hold_the_property(path, tmp_path):
    """Every input the fuzzer once found breaking the property (the long profile's findings)."""
    door, example = doors.load_regression(path)
    result = doors.check(door, example, tmp_path)
    assert result.finding is None, f"{path.name}: {result.finding}: {result.detail}"


# --- the oracle can fail -------------------------------------------------------------------------------
def _fake_cli(monkeypatch, body):
    """Replace ``cli.main`` with ``body(argv)`` for one oracle check."""
    monkeypatch.setattr(doors.cli, "main", body)


def test_oracle_catches_nan_in_a_written_exr(monkeypatch, tmp_path):
    out = tmp_path / "out"
    out.mkdir()

    def writes_nan(argv):
        write_exr(out / "ok.exr", np.zeros((2, 2, 3)))               # refuses NaN itself: write one by hand
        a = np.zeros((2, 2, 3), dtype=np.float32)
        a[0, 0, 1] = np.nan
        mi.Bitmap(a).write(str(out / "bad.exr"))
        return 0
    _fake_cli(monkeypatch, writes_nan)
    r = doors.run_cli(["render"], out)
    assert r.finding == "nan output" and "bad.exr" in r.detail


def test_oracle_catches_nan_in_json_and_partial_outputs(monkeypatch, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    _fake_cli(monkeypatch, lambda argv: (out / "x.json").write_text('{"v": NaN}') and 0)
    assert doors.run_cli(["render"], out).finding == "nan output"

    def refuses_after_writing(argv):
        (out / "half.exr").write_bytes(b"\x76\x2f\x31\x01")
        print("matedit: error: x.xml: bad. Fix: fix it.", file=sys.stderr)
        return 2
    _fake_cli(monkeypatch, refuses_after_writing)
    assert doors.run_cli(["render"], out).finding == "partial output"


def test_oracle_catches_internal_errors_and_bad_messages(monkeypatch, tmp_path):
    def raises(argv):
        raise RuntimeError("boom")
    _fake_cli(monkeypatch, raises)
    assert doors.run_cli(["render"], tmp_path).finding == "exception"
    _fake_cli(monkeypatch, lambda argv: 1)
    assert doors.run_cli(["render"], tmp_path).finding == "internal error"

    def two_messages(argv):
        print("matedit: error: a: b. Fix: c.\nmatedit: error: d: e. Fix: f.", file=sys.stderr)
        return 2
    _fake_cli(monkeypatch, two_messages)
    assert doors.run_cli(["render"], tmp_path).finding == "bad message"
    r, _ = doors._judge_call(lambda: (_ for _ in ()).throw(ValueError("x")), "paint", ())
    assert r.finding == "internal error"
    r, _ = doors._judge_call(lambda: (_ for _ in ()).throw(UserError("elsewhere", "p", "f")), "paint", ("mine.png",))
    assert r.finding == "bad message"


def test_regression_files_are_replayable_examples():
    """Each committed regression names its door and holds an example its strategy's door can run."""
    for path in REGRESSIONS:
        data = json.loads(path.read_text())
        assert data["door"] in doors.DOORS and isinstance(data["example"], dict), path.name
