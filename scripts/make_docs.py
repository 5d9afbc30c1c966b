#!/usr/bin/env python3
"""Write ``docs/benchmarks.md`` from the benchmark JSON files in a folder (default ``docs/benchmarks/``).

Measured numbers live with the benchmark that measured them, not in docstrings: each JSON file is what one
benchmark wrote, and this page is generated from them. Per file, the page gives the headline numbers as
tables, the provenance the JSON records (machine, Mitsuba variant, commit, date) and the command that
reproduces it. Recognised files (by their structure, not their name):

- ``scripts/bench_prc.py``: ``speed`` (cold start, warm BRDF-change re-render per cache count, peak RSS),
  ``accuracy`` (relMSE / FLIP per stage and scene, with the reference's noise floor), ``speedup`` (path
  tracing to equal relMSE), ``compare`` (placement and weight), ``sweeps`` (error against alpha, cache count,
  lumitexel size);
- ``scripts/profile_prc.py``: the stages and the heaviest kernels of a warm edit;
- ``scripts/bench_direct.py``: ray throughput, warm G-buffer / shadow maps / direct, BRDF-only re-shade,
  accuracy away from shadow edges, targets met;
- ``scripts/bench_reference.py``: Mitsuba throughput per integrator, cold compile, converged ``full``
  reference;
- ``scripts/bench_translucent.py``: the translucent stage's accuracy against volpath, the PRC ``full``
  frame's, translucent timings, warm edits with and without the object, sweeps;
- ``scripts/bench_edit.py``: editor latency, paint to preview, editor and renderer parts;
- ``scripts/bench_edit_targets.py``: every bundled edit against its Mitsuba re-render (paint, local and
  material reach);
- ``matedit bench``: cold start, compile time, warm re-render per setting, direct re-shade, reference.

A file with only some sections gets the tables of those it has; a JSON file of another structure is listed
as skipped, with the reason, and so is one that does not parse.

Usage::

    .venv/bin/python scripts/make_docs.py                          # docs/benchmarks/*.json -> docs/benchmarks.md
    .venv/bin/python scripts/make_docs.py out/record -o /tmp/benchmarks.md
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_INPUT = ROOT / "docs" / "benchmarks"
DEFAULT_OUTPUT = ROOT / "docs" / "benchmarks.md"
PY = ".venv/bin/python"

__all__ = ["Table", "Section", "FileReport", "recognise", "render_file", "render_page", "main"]


# --------------------------------------------------------------------------------------------------------
# Tables and formatting
# --------------------------------------------------------------------------------------------------------

@dataclass
class Table:
    """One Markdown table: a title, column headers and rows of already formatted cells."""

    title: str
    headers: list[str]
    rows: list[list[str]] = field(default_factory=list)

    def markdown(self) -> str:
        if not self.rows:
            return ""
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.headers) + " |",
                 "|" + "|".join("---" for _ in self.headers) + "|"]
        # A cell a section left as a raw value (None, a number) is written as num() writes it.
        lines += ["| " + " | ".join((cell if isinstance(cell, str) else num(cell)).replace("|", "\\|") for cell in row)
                  + " |" for row in self.rows]
        return "\n".join(lines) + "\n"


@dataclass
class Section:
    """What one recogniser made of one file: tables, and notes on parts it could not read."""

    tables: list[Table] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class FileReport:
    """One benchmark file on the page: its writer, provenance line, reproducing command and tables."""

    name: str
    writer: str
    provenance: str
    command: str
    section: Section


def num(v: Any, digits: int = 3) -> str:
    """A number with ``digits`` significant digits; ``-`` for a missing value, text as it is."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, int) or float(v).is_integer() and abs(v) >= 1000:
            return f"{int(v):,}"
        return f"{v:.{digits}g}"
    return str(v)


def ms(v: Any) -> str:
    """Seconds as milliseconds (3 significant digits)."""
    return num(v * 1e3) if isinstance(v, (int, float)) and not isinstance(v, bool) else num(v)


def _scene(path: Any) -> str:
    """A scene path as the repository names it (``scenes/...``), whatever checkout wrote it."""
    text = str(path or "")
    i = text.rfind("scenes/")
    return text[i:] if i >= 0 else text


def _res(value: Any) -> str:
    if isinstance(value, (list, tuple)) and len(value) == 2:
        return f"{value[0]}x{value[1]}"
    return f"{value}x{value}" if isinstance(value, int) else str(value)


def _max(values: Any) -> Any:
    return max(values) if isinstance(values, list) and values else None


def provenance_line(p: dict | None) -> str:
    """Machine, variant, commit and date of a provenance dict (:func:`matedit.core.provenance.provenance`)."""
    if not isinstance(p, dict):
        return "provenance: not recorded"
    commit = str(p.get("git_commit") or "unknown")
    commit = commit[:10] + (" (uncommitted changes)" if p.get("git_dirty") else "")
    threads = p.get("threads", p.get("drjit_threads"))
    machine = str(p.get("device") or "unknown machine") + (f", {threads} threads" if threads else "")
    if p.get("hostname"):
        machine += f", host {p['hostname']}"
    libs = ", ".join(f"{k} {p[key]}" for k, key in (("Mitsuba", "mitsuba_version"), ("Dr.Jit", "drjit_version"))
                     if p.get(key))
    return (f"machine: {machine}; variant: {p.get('variant') or 'unknown'}; commit: {commit}; "
            f"date: {p.get('timestamp') or 'unknown'}" + (f"; {libs}" if libs else ""))


def _env(p: dict | None) -> str:
    variant = p.get("variant") if isinstance(p, dict) else None
    return f"MATEDIT_VARIANT={variant} " if variant else ""


# --------------------------------------------------------------------------------------------------------
# scripts/bench_prc.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_prc(d: dict) -> bool:
    return isinstance(d.get("args"), dict) and "sections" in d["args"] and "provenance" in d


def _bench_prc(d: dict) -> Section:
    s = Section()
    speed = Table("Speed: cold start and warm re-render after a BRDF change",
                  ["scene", "caches", "res", "cold start (s)", "first render (s)", "warm re-render (s)",
                   "kernels compiled warm (max)", "splat pairs", "bounce iterations", "peak RSS (GiB)"])
    for r in d.get("speed") or []:
        st = r.get("stats") or {}
        speed.rows.append([_scene(r.get("scene")), num(r.get("caches")), _res(r.get("res")), num(r.get("cold_s")),
                           num(r.get("first_render_s")), num(r.get("warm_median_s")),
                           num(_max(r.get("warm_kernels_compiled"))), num(st.get("splat_pairs")),
                           num(st.get("iterations")), num(r.get("peak_rss_gib"))])
    acc = Table("Accuracy against the converged reference",
                ["scene", "caches", "res", "stage", "relMSE", "FLIP", "reference noise (relMSE)", "converged",
                 "mean ratio"])
    for a in d.get("accuracy") or []:
        for stage in ("indirect1", "indirect", "full"):
            m = a.get(stage)
            if isinstance(m, dict):
                acc.rows.append([_scene(a.get("scene")), num(a.get("caches")), _res(a.get("res")), stage,
                                 num(m.get("relmse")), num(m.get("flip")), num(m.get("ref_noise_relmse")),
                                 num(m.get("converged")), num(m.get("mean_ratio"))])
    s.tables += [speed, acc]
    sp = d.get("speedup")
    if isinstance(sp, dict):
        t = Table("Equal-error speed-up: Mitsuba path tracing to the same error, over the approx's warm re-render "
                  "(per edit) and over its cold start and first render (a first frame)",
                  ["kind", "metric", "target", "approx (s)", "path tracing (s)", "speed-up"])
        for kind in ("warm", "cold"):
            for metric in ("relmse", "flip"):
                e = (sp.get(kind) or {}).get(metric)
                if isinstance(e, dict):
                    t.rows.append([kind, "relMSE" if metric == "relmse" else "FLIP", num(e.get("target")),
                                   num(e.get("approx_s")), num(e.get("path_s")), str(e.get("text"))])
        s.tables.append(t)
    cmp_ = Table("Placement and splat weight at equal cache count (full)",
                 ["placement", "weight", "caches", "relMSE", "FLIP", "render (s)"])
    for r in d.get("compare") or []:
        cmp_.rows.append([str(r.get("placement")), str(r.get("weight")), num(r.get("caches")),
                          num(r.get("relmse")), num(r.get("flip")), num(r.get("render_s"))])
    s.tables.append(cmp_)
    sw = d.get("sweeps")
    if isinstance(sw, dict):
        for key, label in (("alpha", "Phong exponent alpha"), ("caches", "cache count"),
                           ("lumitexel_size", "lumitexel size")):
            t = Table(f"Sweep: error against {label} ({_res(sw.get('res'))}, reference {num(sw.get('ref_spp'))} spp)",
                      [label, "relMSE", "FLIP", "reference noise", "black surface fraction", "render (s)"])
            for r in sw.get(key) or []:
                t.rows.append([num(r.get(key)), num(r.get("relmse")), num(r.get("flip")), num(r.get("ref_noise")),
                               num(r.get("black_surface_fraction")), num(r.get("render_s"))])
            s.tables.append(t)
    return s


def _bench_prc_command(d: dict, out: str) -> str:
    a = d["args"]
    parts = [f"{_env(d.get('provenance'))}{PY} scripts/bench_prc.py --sections {a.get('sections')}"]
    for opt, key in (("--res", "res"), ("--caches", "caches"), ("--scenes", "scenes"), ("--ref-spp", "ref_spp")):
        if a.get(key) is not None:
            parts.append(f"{opt} {a[key]}")
    if "sweeps" in str(a.get("sections")):
        for opt, key in (("--sweep-res", "sweep_res"), ("--sweep-spp", "sweep_spp"), ("--sweeps", "sweeps")):
            if a.get(key) is not None:
                parts.append(f"{opt} {a[key]}")
    return " ".join(parts + [f"-o {out}"])


# --------------------------------------------------------------------------------------------------------
# scripts/profile_prc.py
# --------------------------------------------------------------------------------------------------------

def _is_profile_prc(d: dict) -> bool:
    return (isinstance(d.get("kernels"), list) and "stages_median_s" in d and isinstance(d.get("edits"), list)
            and all(isinstance(k, dict) and "ms_per_edit" in k for k in d["kernels"]))


def _profile_prc(d: dict) -> Section:
    s = Section()
    edits = d.get("edits") or []
    s.notes.append(f"{_scene(d.get('scene'))} at {_res(d.get('res'))}, {num(d.get('caches'))} caches: the bundled edits of "
                   f"`{d.get('target')}`, warm median {num(d.get('warm_median_s'))} s (cold start {num(d.get('cold_s'))} s)")
    t = Table("Warm edits", ["edit", "wall (s)", "kernels (ms)", "bounce iterations"])
    t.rows = [[str(e.get("edit")), num(e.get("wall_s")), num(e.get("kernel_ms")), num(e.get("iterations"))] for e in edits]
    s.tables.append(t)
    stages = d.get("stages_median_s") or {}
    s.tables.append(Table("Stages, median over the edits", ["stage", "ms"], [[k, ms(v)] for k, v in stages.items()]))
    kernels = d.get("kernels") or []
    total = sum(k.get("ms_per_edit") or 0.0 for k in kernels)
    k = Table(f"Heaviest kernels per edit (type and lanes; all kernels together {num(total)} ms)",
              ["kernel", "ms per edit", "launches per edit"])
    k.rows = [[str(x.get("kernel")), num(x.get("ms_per_edit")), num(x.get("launches_per_edit"))] for x in kernels[:12]]
    s.tables.append(k)
    return s


def _profile_prc_command(d: dict, out: str) -> str:
    return (f"{_env(d.get('provenance'))}{PY} scripts/profile_prc.py --scene {_scene(d.get('scene'))} --res {d.get('res')} "
            f"--caches {d.get('caches')} --edits {len(d.get('edits') or []) or 6} -o {out}")


# --------------------------------------------------------------------------------------------------------
# scripts/bench_direct.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_direct(d: dict) -> bool:
    return str(d.get("benchmark", "")).startswith("approx direct")


def _bench_direct(d: dict) -> Section:
    s = Section()
    rt = d.get("ray_throughput") or {}
    s.tables.append(Table(f"Ray throughput (Embree, {_scene(d.get('scene'))} at {_res(d.get('resolution'))})",
                          ["preliminary (Mrays/s)", "full (Mrays/s)"],
                          [[num(rt.get("preliminary_mrays_per_s")), num(rt.get("full_mrays_per_s"))]] if rt else []))
    warm = d.get("warm") or {}
    t = Table("Warm re-render, every stage from scratch (kernels cached)", ["part", "median (ms)", "min (ms)", "runs"])
    for k in ("gbuffer", "shadow_maps", "light_samples", "shade", "resolve", "total"):
        if isinstance(warm.get(k), dict):
            t.rows.append([k, ms(warm[k].get("median_s")), ms(warm[k].get("min_s")), num(warm[k].get("runs"))])
    first = d.get("first_run") or {}
    if "total_s" in first:
        t.rows.append(["first run (compile or disk-cache load)", ms(first["total_s"]), "-", "1"])
    cold = d.get("cold_compile") or {}
    if "first_s" in cold:
        t.rows.append(["first run, empty kernel cache", ms(cold["first_s"]), "-", "1"])
    s.tables.append(t)
    rs = d.get("reshade") or {}
    if rs:
        shade, img = rs.get("shade") or {}, rs.get("shade_and_image") or {}
        s.tables.append(Table("BRDF-only re-shade (set_material, then the direct image)",
                              ["re-shade median (ms)", "re-shade max (ms)", "with the image, median (ms)",
                               "kernels compiled", "kernels launched per re-shade"],
                              [[ms(shade.get("median_s")), ms(shade.get("max_s")), ms(img.get("median_s")),
                                num(rs.get("kernels_compiled")), num(rs.get("kernels_launched_per_reshade"))]]))
    a = d.get("accuracy")
    if isinstance(a, dict):
        dis = a.get("shadow_disagreement") or {}
        s.tables.append(Table(f"Accuracy against the direct reference ({num(a.get('reference_spp'))} spp)",
                              ["relMSE", "away from shadow edges", "away from all edges", "reference noise (relMSE)",
                               "shadow disagreement (fraction of lit pixels)"],
                              [[num(a.get("relmse")), num(a.get("relmse_away_from_shadow_edges")),
                                num(a.get("relmse_away_from_all_edges")), num(a.get("reference_noise_relmse")),
                                num(dis.get("fraction"))]]))
    met, targets = d.get("targets_met") or {}, d.get("targets") or {}
    if met:
        s.tables.append(Table("Targets", ["target", "bound", "met"],
                              [[k, num(targets.get(k)), num(v)] for k, v in met.items()]))
    return s


def _bench_direct_command(d: dict, out: str) -> str:
    parts = [f"{_env(d.get('machine'))}{PY} scripts/bench_direct.py {_scene(d.get('scene'))}",
             f"--res {_res(d.get('resolution'))}"]
    runs = ((d.get("warm") or {}).get("total") or {}).get("runs")
    if runs:
        parts.append(f"--runs {runs}")
    if isinstance(d.get("accuracy"), dict):
        parts.append(f"--ref-spp {d['accuracy'].get('reference_spp')}")
    else:
        parts.append("--no-accuracy")
    if "cold_compile" in d:
        parts.append("--cold")
    return " ".join(parts + [f"-o {out}"])


# --------------------------------------------------------------------------------------------------------
# scripts/bench_reference.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_reference(d: dict) -> bool:
    return d.get("benchmark") == "reference" and isinstance(d.get("throughput"), dict)


def _bench_reference(d: dict) -> Section:
    s = Section()
    t = Table(f"Warm throughput ({_scene(d.get('scene'))} at {_res(d.get('resolution'))})",
              ["integrator", "spp per pass", "warm pass (s)", "Msamples/s", "first run (s)"])
    for name, r in (d.get("throughput") or {}).items():
        sps = r.get("samples_per_s")
        t.rows.append([name, num(r.get("spp_per_pass")), num(r.get("warm_pass_s")),
                       num(sps / 1e6 if isinstance(sps, (int, float)) else None), num(r.get("first_run_s"))])
    s.tables.append(t)
    cold = d.get("cold_compile") or {}
    if "first_pass_s" in cold:
        s.tables.append(Table("Cold compile (empty kernel cache, one depth-split pass)",
                              ["first pass (s)", "second pass (s)", "compile estimate (s)"],
                              [[num(cold.get("first_pass_s")), num(cold.get("second_pass_s")),
                                num(cold.get("compile_s_est"))]]))
    elif "error" in cold:
        s.notes.append(f"cold compile failed: {cold['error']}")
    c = d.get("converged_full")
    if isinstance(c, dict):
        s.tables.append(Table("Converged full reference", ["target noise (relMSE)", "reached", "spp", "noise (relMSE)",
                                                           "seconds", "spp for target (estimate)"],
                              [[num(c.get("target_noise_relmse")), num(c.get("reached")), num(c.get("spp")),
                                num(c.get("noise_relmse")), num(c.get("seconds")), num(c.get("spp_for_target_est"))]]))
    return s


def _bench_reference_command(d: dict, out: str) -> str:
    parts = [f"{_env(d.get('machine'))}{PY} scripts/bench_reference.py {_scene(d.get('scene'))}",
             f"--res {_res(d.get('resolution'))}"]
    spp = {r.get("spp_per_pass") for r in (d.get("throughput") or {}).values()}
    if len(spp) == 1:
        parts.append(f"--spp {spp.pop()}")
    c = d.get("converged_full")
    if isinstance(c, dict):
        parts.append(f"--target {c.get('target_noise_relmse')}")
    else:
        parts.append("--no-converge")
    if "cold_compile" not in d:
        parts.append("--no-cold")
    return " ".join(parts + [f"-o {out}"])


# --------------------------------------------------------------------------------------------------------
# scripts/bench_translucent.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_translucent(d: dict) -> bool:
    return isinstance(d.get("parts"), list) and "machine" in d and "res" in d


def _bench_translucent(d: dict) -> Section:
    s = Section()
    ref = d.get("reference") or {}
    if ref:
        s.notes.append(f"volpath reference: {num(ref.get('spp'))} spp, image noise relMSE "
                       f"{num(ref.get('noise_relmse_image'))}")
    acc = d.get("accuracy")
    if isinstance(acc, dict):
        t = Table(f"Translucent stage: the object's pixels against volpath ({_res(d.get('res'))})",
                  ["indirect source", "relMSE", "reference noise (relMSE)", "samples", "first run (s)", "warm (s)",
                   "warm splat (s)"])
        for name, r in acc.items():
            t.rows.append([name, num(r.get("relmse")), num(r.get("noise_relmse")), num(r.get("samples")),
                           num(r.get("first_s")), num(r.get("warm_s")), num(r.get("warm_splat_s"))])
        s.tables.append(t)
    prc = d.get("prc")
    if isinstance(prc, list):
        t = Table(f"PRC full frame against volpath ({_res(d.get('res'))})",
                  ["variant", "caches", "object relMSE", "near-object relMSE", "rest relMSE", "cold (s)", "warm (s)"])
        for r in prc:
            t.rows.append([str(r.get("variant")), num(r.get("caches")), num(r.get("relmse")),
                           num(r.get("relmse_near")), num(r.get("relmse_rest")), num(r.get("cold_s")),
                           num(r.get("warm_s"))])
        s.tables.append(t)
    tm = d.get("timing")
    if isinstance(tm, dict):
        s.tables.append(Table("Translucent pass timing", ["samples", "first run (s)", "warm (s)", "warm splat (s)",
                                                          "warm process time (s)"],
                              [[num(tm.get("samples")), num(tm.get("first_s")), num(tm.get("warm_s")),
                                num(tm.get("warm_splat_s")), num(tm.get("warm_process_s"))]]))
    ed = d.get("edit")
    if isinstance(ed, list):
        t = Table("PRC warm edit with the translucent object and without it (opaque)",
                  ["res", "caches", "object", "wall (s)", "process (s)", "cold (s)", "bounce iterations"])
        for r in ed:
            t.rows.append([_res(r.get("res")), num(r.get("caches")), num(r.get("translucent")), num(r.get("wall_s")),
                           num(r.get("process_s")), num(r.get("cold_s")), num(r.get("iterations"))])
        s.tables.append(t)
    sw = d.get("sweeps")
    if isinstance(sw, dict):
        for key, label in (("thickness", "mfp_across"), ("albedo", "albedo")):
            t = Table(f"Sweep: object relMSE against {'optical thickness (mean free paths across)' if key == 'thickness' else 'albedo'}",
                      [label, "method", "relMSE", "reference noise (relMSE)"])
            for r in sw.get(key) or []:
                t.rows.append([num(r.get(label)), str(r.get("indirect")), num(r.get("relmse")),
                               num(r.get("noise_relmse"))])
            s.tables.append(t)
    return s


def _bench_translucent_command(d: dict, out: str) -> str:
    parts = [f"{_env(d.get('machine'))}{PY} scripts/bench_translucent.py --res {d.get('res')}",
             f"--parts {','.join(d.get('parts') or [])}"]
    if (d.get("reference") or {}).get("spp"):
        parts.append(f"--spp {d['reference']['spp']}")
    rows = (d.get("prc") or []) + (d.get("edit") or [])
    if rows and rows[0].get("caches"):
        parts.append(f"--caches {rows[0]['caches']}")
    if d.get("prc"):
        parts.append("--prc-variants " + ",".join(str(r.get("variant")) for r in d["prc"]))
    samples = ((d.get("timing") or {}).get("settings") or {}).get("sample_count")
    if samples:
        parts.append(f"--samples {samples}")
    if d.get("edit"):
        parts.append("--edit-res " + ",".join(dict.fromkeys(str(r.get("res")) for r in d["edit"])))
    return " ".join(parts + [f"-o {out}"])


# --------------------------------------------------------------------------------------------------------
# scripts/bench_edit.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_edit(d: dict) -> bool:
    return "paint" in d and isinstance(d.get("quick"), dict) and "edit_median_s" in d["quick"]


def _bench_edit(d: dict) -> Section:
    s = Section()
    s.notes.append(f"cold start (session opened, first render): {num(d.get('cold_s'))} s; "
                   f"target per edit: {num(d.get('target_s'))} s; 1-minute load average: "
                   f"{num(d.get('load_average_1min'))}")
    t = Table(f"Paint to preview, {d.get('mode')} edit of {_scene(d.get('scene'))} at {_res(d.get('res'))}, "
              f"{num(d.get('caches'))} caches (median of {num(d.get('repeats'))})",
              ["preview", "edit (s)", "renderer (s)", "editor (s)", "kernels compiled (max)"])
    for kind in ("quick", "full"):
        r = d.get(kind)
        if isinstance(r, dict):
            t.rows.append([kind, num(r.get("edit_median_s")), num(r.get("renderer_median_s")),
                           num(r.get("editor_median_s")), num(r.get("kernels_compiled_max"))])
    s.tables.append(t)
    steps = Table("Editor steps (median, ms)", ["preview"] + sorted({k for kind in ("quick", "full")
                                                                       for k in (d.get(kind) or {}).get(
                                                                           "editor_steps_median_s", {})}))
    for kind in ("quick", "full"):
        st = (d.get(kind) or {}).get("editor_steps_median_s")
        if isinstance(st, dict):
            steps.rows.append([kind] + [ms(st.get(h)) for h in steps.headers[1:]])
    s.tables.append(steps)
    return s


def _bench_edit_command(d: dict, out: str) -> str:
    parts = [f"{_env(d.get('provenance'))}{PY} scripts/bench_edit.py --mode {d.get('mode')} --res {d.get('res')}",
             f"--caches {d.get('caches')} --reach {d.get('reach', 'object')} --refine {d.get('refine')} "
             f"--repeats {d.get('repeats')} --seed {d.get('seed')}"]
    if d.get("from_reset"):
        parts.append("--from-reset")
    return " ".join(parts + [f"-o {out}"])


# --------------------------------------------------------------------------------------------------------
# scripts/bench_edit_targets.py
# --------------------------------------------------------------------------------------------------------

def _is_edit_targets(d: dict) -> bool:
    return isinstance(d.get("cases"), list) and isinstance(d.get("settings"), dict) and "provenance" in d


def _edit_targets(d: dict) -> Section:
    s = Section()
    a = d.get("settings") or {}
    s.notes.append(f"every edit through `matedit edit --verify` at {a.get('res')}, {num(a.get('caches'))} caches, "
                   f"Mitsuba {num(a.get('spp'))} spp unless the case says more, seed {a.get('seed')}; ΔE2000 on display sRGB")
    commits: dict = {}
    for c in d.get("cases") or []:
        commits.setdefault(str((c.get("provenance") or {}).get("git_commit", "?"))[:10], []).append(str(c.get("case")))
    if len(commits) > 1:                                  # cases re-run with --update
        s.notes.append("cases ran at commits " + "; ".join(f"{k}: {', '.join(v)}" for k, v in commits.items()))
    t = Table("Paint against the Mitsuba re-render (targets: median ≤ 2 for reachable colours; approx vs Mitsuba ≤ 3)",
              ["case", "scene", "paint", "mode", "reach", "Mitsuba spp", "Mitsuba vs paint", "before",
               "approx vs Mitsuba (paint)",
               "approx vs Mitsuba (image)", "noise (halves, paint)", "warnings"])
    local = Table("Local reach: the painted object's pixels farther than 3 stroke radii from the stroke with ΔE2000 > 3 "
                  "between the renders of the input and the edited scene (target: none beyond light transport)",
                  ["case", "object", "radius (px)", "far pixels", "changed (Mitsuba)", "changed (approx)",
                   "median change (Mitsuba)", "p99 change (Mitsuba)"])
    material = Table("Material reach: the twin under the mirrored stroke against the paint (target ≤ 2), and the "
                     "objects of other BRDFs", ["case", "painted", "twin", "twin pixels", "twin vs paint",
                                                "twin before", "others: largest median change",
                                                "others: largest fraction > 3"])
    for c in d.get("cases") or []:
        if c.get("exit") != 0:
            t.rows.append([c.get("case"), c.get("scene"), c.get("paint"), c.get("mode"), c.get("reach"),
                           num(c.get("spp")), "failed", "", "", "", "", ""])
            continue
        t.rows.append([c.get("case"), c.get("scene"), c.get("paint"), c.get("mode"), c.get("reach"),
                       num(c.get("spp")), num(c.get("mitsuba_vs_paint_median")), num(c.get("mitsuba_before_vs_paint_median")),
                       num(c.get("approx_vs_mitsuba_median_paint")), num(c.get("approx_vs_mitsuba_median_image")),
                       num(c.get("noise_halves_median_paint")), num(len(c.get("warnings") or []))])
        lc = c.get("local")
        if isinstance(lc, dict):
            m, ap = lc.get("mitsuba") or {}, lc.get("approx") or {}
            local.rows.append([c.get("case"), lc.get("object"), num(lc.get("stroke_radius_px")),
                               num(lc.get("far_pixels")), num(m.get("changed_far_pixels")),
                               num(ap.get("changed_far_pixels")), num(m.get("change_far_median")),
                               num(m.get("change_far_p99"))])
        mc = c.get("material")
        if isinstance(mc, dict):
            others = (mc.get("others") or {}).values()
            material.rows.append([c.get("case"), mc.get("painted"), mc.get("twin"), num(mc.get("twin_pixels")),
                                  num(mc.get("twin_delta_e_median")), num(mc.get("twin_delta_e_median_before")),
                                  num(max((o.get("change_median", 0.0) for o in others), default=None)),
                                  num(max((o.get("fraction_above_3", 0.0) for o in (mc.get("others") or {}).values()),
                                          default=None))])
    s.tables += [t] + [x for x in (local, material) if x.rows]
    return s


def _edit_targets_command(d: dict, out: str) -> str:
    a = d.get("settings") or {}
    cases = ",".join(c.get("case", "") for c in d.get("cases") or [])
    return (f"{_env(d.get('provenance'))}{PY} scripts/bench_edit_targets.py --cases {cases} --res {a.get('res')} "
            f"--spp {a.get('spp')} --caches {a.get('caches')} --seed {a.get('seed')} -o {out}")


# --------------------------------------------------------------------------------------------------------
# scripts/bench_studio.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_studio(d: dict) -> bool:
    return d.get("benchmark") == "studio" and isinstance(d.get("direct"), dict) and "machine" in d


def _bench_studio(d: dict) -> Section:
    s = Section()
    a, tg, c, m = d.get("settings") or {}, d.get("targets") or {}, d.get("cold_start") or {}, d.get("memory") or {}
    s.notes.append(f"`matedit studio {a.get('scene')}` at {_res(a.get('res'))}, {num(a.get('caches'))} caches, "
                   f"driven in headless Chromium {a.get('browser')} (Selenium pointer strokes, reach "
                   f"{a.get('reach')}, brush {num(a.get('brush_radius_px'))} px); latencies from the browser: "
                   "`pointerup` to the canvas holding the stroke's image")
    s.notes += [str(n) for n in d.get("notes") or []]
    t = Table("Stroke to preview", ["measure", "median (s)", "p95 (s)", "strokes", "target (s)"])
    dd, ind = d.get("direct") or {}, d.get("indirect") or {}
    t.rows.append(["direct: first image (quick preview)", num(dd.get("median_s")), num(dd.get("p95_s")),
                   num(dd.get("n")), f"{num(tg.get('direct_median_s'))} / {num(tg.get('direct_p95_s'))}"])
    for key, label in (("server_total", "direct: the server's solve + preview"),
                       ("page_overhead", "direct: transfer, display transform and draw")):
        r = dd.get(key) or {}
        t.rows.append([label, num(r.get("median_s")), num(r.get("p95_s")), num(r.get("n")), ""])
    fr = d.get("direct_full_render") or {}
    t.rows.append(["direct: to the full render", num(fr.get("median_s")), num(fr.get("p95_s")), num(fr.get("n")), ""])
    t.rows.append(["indirect: first image", num(ind.get("median_s")), num(ind.get("p95_s")), num(ind.get("n")),
                   f"aim {num(tg.get('indirect_median_s'))}"])
    s.tables.append(t)
    cm = Table("Cold start and memory", ["measure", "value"])
    cm.rows += [["launch to the first image on the page (s)", num(c.get("to_first_image_s"))],
                ["the server's cold start (s)", num(c.get("server_cold_s"))],
                ["progress messages shown before the image", num(c.get("progress_messages_before_image"))],
                ["RSS after the session's first stroke (MiB)", _mib(m.get("first_stroke_rss_mib"))],
                ["RSS after the warm-up, every mode (MiB)", _mib(m.get("warm_rss_mib"))],
                ["RSS max over the hold (MiB)", _mib(m.get("hold_max_rss_mib"))],
                ["growth over the warm footprint (target ≤ 0.1)", num(m.get("hold_growth"))],
                ["growth within the hold alone", num(m.get("growth_within_hold"))]]
    s.tables.append(cm)
    return s


def _mib(v: Any) -> str:
    return num(round(v) if isinstance(v, (int, float)) else None)


def _bench_studio_command(d: dict, out: str) -> str:
    a = d.get("settings") or {}
    res = a.get("res") or []
    return (f"{_env(d.get('machine'))}{PY} scripts/bench_studio.py --scene {a.get('scene')} "
            f"--res {'x'.join(str(v) for v in res)} --caches {a.get('caches')} --direct {a.get('direct_strokes')} "
            f"--indirect {a.get('indirect_strokes')} --hold {a.get('hold_strokes')} --warmup {a.get('warmup_strokes')} "
            f"--out {out}")


# --------------------------------------------------------------------------------------------------------
# matedit bench
# --------------------------------------------------------------------------------------------------------

def _is_matedit_bench(d: dict) -> bool:
    return "format" in d and isinstance(d.get("scenes"), list) and "machine" in d


def _matedit_bench(d: dict) -> Section:
    s = Section()
    t = Table("Radiance caches (full): cold start and warm re-render after a BRDF change",
              ["scene", "res", "setting", "cold start (s)", "compile (s)", "warm re-render (s)",
               "kernels compiled warm (max)"])
    other = Table("Direct light, translucent stage and Mitsuba reference",
                  ["scene", "res", "part", "cold / first pass (s)", "warm (s)", "note"])
    for sc in d.get("scenes") or []:
        name, res = _scene(sc.get("scene")), _res(sc.get("res"))
        for setting, m in (sc.get("approx") or {}).items():
            t.rows.append([name, res, setting, num(m.get("cold_s")), num(m.get("compile_s")), num(m.get("warm_s")),
                           num(_max(m.get("warm_compiled")))])
        dr_ = sc.get("direct") or {}
        if dr_:
            other.rows.append([name, res, "approx direct (re-shade)", num(dr_.get("cold_s")), num(dr_.get("warm_s")),
                               f"kernels compiled warm (max) {num(_max(dr_.get('warm_compiled')))}"])
        tr = sc.get("translucent") or {}
        if tr:
            other.rows.append([name, res, "approx translucent", num(tr.get("cold_s")), num(tr.get("warm_s")), ""])
        ref = sc.get("reference") or {}
        if ref:
            sps = ref.get("samples_per_s")
            other.rows.append([name, res, f"reference full ({ref.get('method')}, {num(ref.get('spp'))} spp)",
                               num(ref.get("first_pass_s")), num(ref.get("warm_pass_s")),
                               f"{num(sps / 1e6)} Msamples/s" if isinstance(sps, (int, float)) else ""])
    s.tables += [t, other]
    su = Table("Equal-error speedup against Mitsuba path tracing (both scored against the converged reference)",
               ["scene", "res", "setting", "relMSE", "FLIP", "per edit, relMSE", "per edit, FLIP",
                "first frame, relMSE", "first frame, FLIP"])
    for sc in d.get("scenes") or []:
        part = sc.get("speedup") or {}
        for setting, row in (part.get("configs") or {}).items():
            cells = [str(((row.get(k) or {}).get(m) or {}).get("text")) for k in ("warm", "cold") for m in ("relmse", "flip")]
            su.rows.append([_scene(sc.get("scene")), _res(sc.get("res")), setting, num(row.get("relmse")),
                            num(row.get("flip")), *cells])
    if su.rows:
        s.tables.append(su)
    return s


def _matedit_bench_command(d: dict, out: str) -> str:
    a = d.get("args") or {}
    parts = [f"{_env(d.get('machine'))}{PY} -m matedit bench " + " ".join(_scene(x) for x in a.get("scenes") or [])]
    for opt, key in (("--res", "res"), ("--caches", "caches"), ("--lumitexel", "lumitexel"),
                     ("--shadow-res", "shadow_res"), ("--warm-runs", "warm_runs"), ("--ref-spp", "ref_spp"),
                     ("--seed", "seed"), ("--converged-spp", "converged_spp"), ("--pt-max-s", "pt_max_s")):
        if a.get(key) is not None:
            parts.append(f"{opt} {a[key]}")
    return " ".join(parts + [f"-o {out} --overwrite"])


# --------------------------------------------------------------------------------------------------------
# scripts/bench_adaptive.py
# --------------------------------------------------------------------------------------------------------

def _is_bench_adaptive(d: dict) -> bool:
    return isinstance(d.get("summary"), dict) and isinstance(d.get("runs"), list) and "provenance" in d


def _bench_adaptive(d: dict) -> Section:
    s = Section()
    a = d.get("args") or {}
    s.notes.append(f"Adaptive against uniform (Poisson) cache placement, `full` at {num(a.get('res'))}² against "
                   f"{num(a.get('ref_spp'))}-spp references; ratio < 1: adaptive is better.")
    if d.get("chart"):
        s.notes.append(f"Chart: `docs/benchmarks/{Path(str(d['chart'])).name}`")
    t = Table("Equal cache count", ["scene", "caches", "relMSE uniform", "relMSE adaptive", "ratio", "FLIP uniform",
                                    "FLIP adaptive", "ratio"])
    et = Table("Equal time (adaptive's time; uniform's error interpolated at it)",
               ["scene", "time", "caches (adaptive)", "s", "relMSE ratio", "FLIP ratio"])
    for scene, sm in (d.get("summary") or {}).items():
        for r in sm.get("equal_count") or []:
            t.rows.append([_scene(scene), num(r.get("caches")), num(r.get("relmse_uniform")), num(r.get("relmse_adaptive")),
                           num(r.get("relmse_ratio")), num(r.get("flip_uniform")), num(r.get("flip_adaptive")),
                           num(r.get("flip_ratio"))])
        for r in sm.get("equal_time") or []:
            et.rows.append([_scene(scene), str(r.get("time")), num(r.get("caches")), num(r.get("s")),
                            num(r.get("relmse_ratio")), num(r.get("flip_ratio"))])
    s.tables += [t, et]
    return s


def _bench_adaptive_command(d: dict, out: str) -> str:
    a = d.get("args") or {}
    return (f"{_env(d.get('provenance'))}{PY} scripts/bench_adaptive.py --scenes {a.get('scenes')} --res {a.get('res')} "
            f"--caches {a.get('caches')} --ref-spp {a.get('ref_spp')} -o {out}")


# --------------------------------------------------------------------------------------------------------
# The page
# --------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Kind:
    """A benchmark JSON structure: who writes it, how to tell it, its tables, its reproducing command."""

    writer: str
    detect: Callable[[dict], bool]
    render: Callable[[dict], Section]
    command: Callable[[dict, str], str]
    provenance_key: str


KINDS = (
    Kind("scripts/bench_prc.py", _is_bench_prc, _bench_prc, _bench_prc_command, "provenance"),
    Kind("scripts/profile_prc.py", _is_profile_prc, _profile_prc, _profile_prc_command, "provenance"),
    Kind("scripts/bench_direct.py", _is_bench_direct, _bench_direct, _bench_direct_command, "machine"),
    Kind("scripts/bench_reference.py", _is_bench_reference, _bench_reference, _bench_reference_command, "machine"),
    Kind("scripts/bench_edit.py", _is_bench_edit, _bench_edit, _bench_edit_command, "provenance"),
    Kind("scripts/bench_edit_targets.py", _is_edit_targets, _edit_targets, _edit_targets_command, "provenance"),
    Kind("matedit bench", _is_matedit_bench, _matedit_bench, _matedit_bench_command, "machine"),
    Kind("scripts/bench_translucent.py", _is_bench_translucent, _bench_translucent, _bench_translucent_command,
         "machine"),
    Kind("scripts/bench_studio.py", _is_bench_studio, _bench_studio, _bench_studio_command, "machine"),
    Kind("scripts/bench_adaptive.py", _is_bench_adaptive, _bench_adaptive, _bench_adaptive_command, "provenance"),
)


def recognise(data: Any) -> Kind | None:
    """The :class:`Kind` of a loaded JSON document, or None if it is none of them."""
    if not isinstance(data, dict):
        return None
    return next((k for k in KINDS if k.detect(data)), None)


def render_file(path: Path, data: Any, out_dir: str = "docs/benchmarks") -> FileReport | str:
    """The :class:`FileReport` of one file, or the reason it is skipped (a string).

    The reproducing command writes to ``out_dir/<file name>``: the benchmarks of record live in
    ``docs/benchmarks/`` whichever folder this page is made from.
    """
    kind = recognise(data)
    if kind is None:
        return "not the JSON of a benchmark this script knows"
    out = f"{out_dir}/{path.name}"
    try:
        section = kind.render(data)
        command = kind.command(data, out)
    except (KeyError, TypeError, AttributeError, IndexError, ValueError) as exc:
        # A file of a known kind whose values are not what the writer writes: say so rather than guess.
        return f"looks like {kind.writer} output but could not be read ({type(exc).__name__}: {exc})"
    return FileReport(path.name, kind.writer, provenance_line(data.get(kind.provenance_key)), command, section)


def render_page(reports: list[FileReport], skipped: list[tuple[str, str]], source: str) -> str:
    """The Markdown page of all reports, and a list of the skipped files."""
    lines = ["# Benchmarks", "",
             f"Generated by `scripts/make_docs.py` from the JSON files in `{source}`; do not edit by hand "
             "(see `docs/README.md`). Every section gives the machine, variant, commit and date its numbers "
             "were measured on; numbers from different machines or variants are not comparable.", ""]
    if not reports:
        lines += ["No benchmark JSON yet: run a benchmark with `-o docs/benchmarks/NAME.json`, then "
                  "`.venv/bin/python scripts/make_docs.py`.", ""]
    for r in reports:
        lines += [f"## {r.name}", "", f"Written by `{r.writer}`. {r.provenance}.", "",
                  "Reproduce:", "", "```sh", r.command, "```", ""]
        for note in r.section.notes:
            lines += [f"- {note}"]
        if r.section.notes:
            lines.append("")
        tables = [t.markdown() for t in r.section.tables if t.rows]
        if not tables:
            lines += ["(no section with numbers in this file)", ""]
        for t in tables:
            lines += [t.rstrip(), ""]
    if skipped:
        lines += ["## Skipped files", ""] + [f"- `{name}`: {why}" for name, why in skipped] + [""]
    return "\n".join(lines).rstrip() + "\n"


def build(folder: Path) -> tuple[list[FileReport], list[tuple[str, str]]]:
    """Reports of every ``*.json`` in ``folder`` (sorted by name) and the skipped files with reasons."""
    reports, skipped = [], []
    for path in sorted(folder.glob("*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            skipped.append((path.name, f"unreadable JSON ({exc})"))
            continue
        r = render_file(path, data)
        if isinstance(r, str):
            skipped.append((path.name, r))
        else:
            reports.append(r)
    return reports, skipped


def _display(folder: Path) -> str:
    try:
        return folder.resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return folder.as_posix()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("folder", nargs="?", default=str(DEFAULT_INPUT), help="folder of benchmark JSON files")
    p.add_argument("-o", "--output", default=str(DEFAULT_OUTPUT), help="Markdown page to write")
    args = p.parse_args(argv)
    folder = Path(args.folder)
    if not folder.is_dir():
        print(f"make_docs: {folder}: no such folder (give a folder of benchmark JSON files)", file=sys.stderr)
        return 2
    reports, skipped = build(folder)
    for name, why in skipped:
        print(f"make_docs: skipped {name}: {why}", file=sys.stderr)
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render_page(reports, skipped, _display(folder)), encoding="utf-8")
    print(f"wrote {out} ({len(reports)} benchmark files, {len(skipped)} skipped)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
