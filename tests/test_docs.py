"""docs/benchmarks.md is generated from benchmark JSON (scripts/make_docs.py).

- test01: synthetic files with the structure the benchmarks write (``scripts/bench_prc.py`` with only two
  of its sections, ``scripts/bench_edit.py``, ``matedit bench``, ``scripts/bench_translucent.py`` with one
  part): each gets its tables with its numbers, its provenance (machine, variant, commit, date) and the
  command that reproduces it.
- test02: a JSON file of another structure and a file that does not parse are listed as skipped, with the
  reason, and the page is still written.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAKE_DOCS = ROOT / "scripts" / "make_docs.py"

PROVENANCE = {"git_commit": "0123456789abcdef0123456789abcdef01234567", "git_dirty": False,
              "matedit_version": "0.1.0", "mitsuba_version": "3.9.1", "drjit_version": "1.5.0",
              "numpy_version": "2.4.6", "python_version": "3.11.7", "variant": "llvm_ad_rgb",
              "device": "Test CPU (2 logical cores)", "threads": 2, "hostname": "testhost",
              "timestamp": "2030-01-02T03:04:05Z"}


def _bench_prc() -> dict:
    """What scripts/bench_prc.py writes with ``--sections speed,accuracy``."""
    stage = {"relmse": 0.00271, "flip": 0.0468, "mean_ratio": 0.991, "ref_noise_relmse": 0.000123,
             "converged": True}
    return {"provenance": PROVENANCE,
            "args": {"output": "bench_prc.json", "sections": "speed,accuracy", "res": 128, "caches": "2000",
                     "scenes": "scenes/cornell.xml", "ref_spp": 256, "sweep_res": 128, "sweep_spp": 2048,
                     "sweeps": "alpha,caches,lumitexel_size", "variant": None},
            "speed": [{"scene": "/somewhere/scenes/cornell.xml", "res": 128, "caches": 2000, "settings": {},
                       "cold_s": 4.56, "first_render_s": 7.89, "cold_breakdown_s": {},
                       "warm_s": [0.123, 0.125, 0.121], "warm_median_s": 0.123, "warm_kernels_compiled": [0, 0, 0],
                       "warm_breakdown_s": {"shade": 0.01},
                       "stats": {"caches": 2000, "splat_pairs": 54321, "iterations": 3}, "peak_rss_gib": 1.75}],
            "accuracy": [{"scene": "/somewhere/scenes/cornell.xml", "res": 128, "caches": 2000, "ref_spp": 256,
                          "indirect1": stage, "indirect": stage, "full": {**stage, "relmse": 0.00314},
                          "total_s": 12.0}]}


def _bench_edit() -> dict:
    """What scripts/bench_edit.py writes."""
    part = {"edit_median_s": 0.345, "renderer_median_s": 0.222, "editor_median_s": 0.123,
            "editor_steps_median_s": {"solve": 0.0456, "map_write": 0.0078},
            "renderer_stages_median_s": {"shade": 0.01}, "kernels_compiled_max": 0}
    return {"scene": "scenes/cornell.xml", "paint": "scenes/paint/cornell_left_wall_red.json", "mode": "direct",
            "res": 256, "caches": 12000, "refine": 0, "repeats": 3, "from_reset": False, "seed": 0, "cold_s": 31.4,
            "cold_kernels_compiled": 250, "target_s": 0.5, "warmup": [], "load_average_1min": 1.0, "runs": [],
            "quick": part, "full": {**part, "edit_median_s": 0.456}, "provenance": PROVENANCE}


def _matedit_bench() -> dict:
    """What ``matedit bench`` writes."""
    approx = {"cold_s": 9.87, "compile_s": 1.23, "warm_s": 0.432, "warm_runs_s": [0.43, 0.44],
              "warm_compiled": [0, 0], "stages": {}, "stats": {}, "settings": {}}
    return {"format": 1, "machine": PROVENANCE,
            "args": {"scenes": ["scenes/cornell.xml"], "output": "out/bench.json", "res": None, "caches": "4000",
                     "lumitexel": "32", "shadow_res": "256", "warm_runs": 3, "ref_spp": 64, "seed": 0,
                     "variant": None, "compare": None, "overwrite": False, "no_progress": False},
            "scenes": [{"scene": "scenes/cornell.xml", "res": [512, 512],
                        "approx": {"caches=4000,lumitexel=32,shadow=256": approx},
                        "direct": {"cold_s": 0.876, "warm_s": 0.0123, "warm_runs_s": [], "warm_compiled": [0],
                                   "stages": {}},
                        "reference": {"spp": 64, "method": "depthsplit", "first_pass_s": 5.43, "warm_pass_s": 3.21,
                                      "total_s": 30.0, "samples_per_s": 5.5e6},
                        "scene_hash": "abc"}],
            "total_s": 100.0}


def _edit_targets() -> dict:
    """What scripts/bench_edit_targets.py writes."""
    case = {"case": "floor_dot", "scene": "cornell.xml", "paint": "cornell_floor_soft_dot.png", "mode": "direct",
            "reach": "local", "spp": 1024, "command": "matedit edit ...", "wall_s": 300.0, "exit": 0, "warnings": [],
            "mitsuba_vs_paint_median": 1.82, "mitsuba_before_vs_paint_median": 16.8,
            "approx_vs_mitsuba_median_paint": 1.62, "approx_vs_mitsuba_median_image": 0.8,
            "noise_halves_median_paint": 1.9,
            "local": {"object": "floor", "stroke_radius_px": 5.08, "far_pixels": 7011,
                      "mitsuba": {"changed_far_pixels": 0, "change_far_median": 0.0034, "change_far_p99": 0.447},
                      "approx": {"changed_far_pixels": 0}}}
    twins = {**case, "case": "twins_material", "reach": "material", "local": None,
             "material": {"painted": "twin_left", "twin": "twin_right", "twin_pixels": 230,
                          "twin_delta_e_median": 1.86, "twin_delta_e_median_before": 20.6,
                          "others": {"box": {"pixels": 10, "change_median": 5.33, "fraction_above_3": 0.948}}}}
    return {"settings": {"cases": "floor_dot,twins_material", "res": "256x256", "spp": 256, "caches": 12000,
                         "seed": 0, "work": "out/edit_targets", "output": "x.json"},
            "provenance": PROVENANCE, "cases": [case, twins]}


def _bench_translucent_timing_only() -> dict:
    """What scripts/bench_translucent.py writes with ``--parts timing``."""
    return {"machine": PROVENANCE, "scene": "scenes/translucent.xml", "res": 512, "parts": ["timing"],
            "timing": {"settings": {"sample_count": 20000, "indirect": "traced"}, "samples": 19876, "setup_s": 1.0,
                       "indirect_precompute_s": 2.0, "first_s": 3.21, "warm_s": 0.0789, "warm_splat_s": 0.0456,
                       "warm_runs_s": [0.0789], "warm_process_s": 0.151, "stats": {}, "object_pixels": 0,
                       "finite": True}}


def _make_docs(folder: Path, out: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, str(MAKE_DOCS), str(folder), "-o", str(out)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def _section(page: str, name: str) -> str:
    """The part of the page about one file (up to the next file's heading)."""
    start = page.index(f"## {name}")
    end = page.find("\n## ", start + 1)
    return page[start:end if end > 0 else len(page)]


def test01_tables_hold_the_numbers_and_provenance(tmp_path):
    files = {"bench_prc.json": _bench_prc(), "bench_edit.json": _bench_edit(), "matedit_bench.json": _matedit_bench(),
             "bench_translucent.json": _bench_translucent_timing_only(), "edit_targets.json": _edit_targets()}
    for name, data in files.items():
        (tmp_path / name).write_text(json.dumps(data))
    out = tmp_path / "benchmarks.md"
    _make_docs(tmp_path, out)
    page = out.read_text()

    for name in files:
        part = _section(page, name)
        # Provenance: machine, variant, commit, date.
        for text in ("Test CPU (2 logical cores)", "llvm_ad_rgb", "0123456789", "2030-01-02T03:04:05Z"):
            assert text in part, (name, text)
        assert "```sh" in part and "-o docs/benchmarks/" + name in part

    prc = _section(page, "bench_prc.json")
    assert "scripts/bench_prc.py --sections speed,accuracy --res 128 --caches 2000" in prc
    assert "| 2,000 | 128x128 | 4.56 | 7.89 | 0.123 | 0 | 54,321 | 3 | 1.75 |" in prc       # speed
    assert "| scenes/cornell.xml | 2,000 | 128x128 | full | 0.00314 | 0.0468 | 0.000123 | yes | 0.991 |" in prc
    assert "Speed-up" not in prc and "Sweep" not in prc                                   # sections it lacks

    edit = _section(page, "bench_edit.json")
    assert "scripts/bench_edit.py --mode direct --res 256 --caches 12000" in edit
    assert "| quick | 0.345 | 0.222 | 0.123 | 0 |" in edit and "| full | 0.456 |" in edit
    assert "45.6" in edit                                                                 # solve, in ms

    bench = _section(page, "matedit_bench.json")
    assert "-m matedit bench scenes/cornell.xml" in bench and "--caches 4000" in bench
    assert "| scenes/cornell.xml | 512x512 | caches=4000,lumitexel=32,shadow=256 | 9.87 | 1.23 | 0.432 | 0 |" in bench
    assert "0.0123" in bench and "5.5 Msamples/s" in bench

    tr = _section(page, "bench_translucent.json")
    assert "--parts timing" in tr and "--samples 20000" in tr
    assert "| 19,876 | 3.21 | 0.0789 | 0.0456 | 0.151 |" in tr
    targets = _section(page, "edit_targets.json")
    assert "scripts/bench_edit_targets.py --cases floor_dot,twins_material --res 256x256 --spp 256" in targets
    assert "| floor_dot | cornell.xml | cornell_floor_soft_dot.png | direct | local | 1,024 | 1.82 | 16.8 | 1.62 |" in targets
    assert "| floor_dot | floor | 5.08 | 7,011 | 0 | 0 | 0.0034 | 0.447 |" in targets
    assert "| twins_material | twin_left | twin_right | 230 | 1.86 | 20.6 | 5.33 | 0.948 |" in targets
    assert "Skipped files" not in page


def test02_unknown_and_broken_files_are_skipped(tmp_path):
    (tmp_path / "notes.json").write_text(json.dumps({"hello": "world"}))
    (tmp_path / "broken.json").write_text("{not json")
    (tmp_path / "bench_edit.json").write_text(json.dumps(_bench_edit()))
    out = tmp_path / "page.md"
    proc = _make_docs(tmp_path, out)
    page = out.read_text()
    skipped = page[page.index("## Skipped files"):]
    assert "`notes.json`: not the JSON of a benchmark" in skipped
    assert "`broken.json`: unreadable JSON" in skipped
    assert "## bench_edit.json" in page
    assert "skipped notes.json" in proc.stderr and "skipped broken.json" in proc.stderr
