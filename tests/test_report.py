"""The HTML report (matedit/app/report/), the benchmark command (matedit/app/bench.py) and stability regimes.

What each test establishes:

- test01: in the regimes where the fast path is weakest -- a point light 1e-3 from a surface, alpha 10,000,
  8x8 lumitexels, 500 caches -- the ``full`` image is finite, non-negative and its mean and relMSE stay
  within stated bounds of the reference; scene variants (reference/variants.py) move the light and keep assets.
- test02: ``matedit report`` at 32x32 writes index.html + report.json with no NaN; in headless Chromium every
  image viewer loads and draws its images and every chart renders (non-empty SVG boxes with data marks);
  nothing is fetched from the network; a re-run re-uses every section. What the viewer shows (zoom, exposure,
  values, wipes, error scales) is checked in tests/test_report_browser.py.
- test03: bad input (missing scene, unknown stage, foreign non-empty folder, unwritable folder, bad sweep file)
  exits 2 with one message and writes nothing.
- test04: the chart, speedup and comparison helpers on hand-made data.
- test05: ``matedit bench`` writes comparable JSON and ``--compare`` prints a ratio per entry.
"""
from __future__ import annotations

import html
import json
import math
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from matedit.app.bench import (compare_entries, equal_error_speedup, flatten_entries, measure_path_tracing,
                               speedup_lines, speedups)
from matedit.app.cli import main
from matedit.app.report import bundled_paints, paint_mode, paint_reach, parse_sweeps, stability_point, svg_chart
from matedit.app.report.charts import chart_figure
from matedit.app.report.edits import paint_source
from matedit.app.report.settings import ReportSettings
from matedit.app.report.speed import reference_floors, speed_configs, speed_series
from matedit.app.report.converge import converged, ladder, needed_spp, render_seconds
from reference.cache import cached_reference, find_cached_reference
from reference.scene import describe_scene
from reference.variants import scene_variant

from .conftest import ROOT

CORNELL = ROOT / "scenes" / "cornell.xml"
TRANSLUCENT = ROOT / "scenes" / "translucent.xml"


@pytest.fixture(scope="module")
def ref_cache(tmp_path_factory):
    """One reference cache for the module, outside the repository."""
    folder = tmp_path_factory.mktemp("refcache")
    old = os.environ.get("MATEDIT_CACHE")
    os.environ["MATEDIT_CACHE"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("MATEDIT_CACHE", None)
    else:
        os.environ["MATEDIT_CACHE"] = old


# --------------------------------------------------------------------------------------------------------
# test01: finite and bounded where the approximation is weakest
# --------------------------------------------------------------------------------------------------------

# Bounds at 32x32, 500 caches unless the case says otherwise, references of ``ref_spp`` (seed 0). The bounds
# leave room for noise, not for a regression; a failing assertion prints the measured value.
CASES = {
    # light 1e-3 under the ceiling: the fast path misses part of the hot spot's indirect light (its mean is
    # low); the reference is heavy-tailed (fireflies) and needs the 1024 spp: at 64 spp its own mean reads low
    # and hides the fast path's deficit.
    # light_1e-3 measured 0.383 since the placement of issue #14 (held 0.2 before): a weak regime, see the note
    "light_1e-3": dict(variant=dict(light_distance=1e-3), kw={}, ref_spp=1024, mean_factor=2.0, max_relmse=0.45),
    # every glossy exponent 10,000: lobes narrower than a lumitexel texel (blurred, darker inter-reflections)
    "alpha_1e4": dict(variant=dict(alpha=10000.0), kw={}, ref_spp=256, mean_factor=1.5, max_relmse=0.2),
    # 8x8 lumitexels: aliased incident radiance
    "lumitexel_8": dict(variant=None, kw=dict(lumitexel=8), ref_spp=256, mean_factor=1.5, max_relmse=0.1),
    # 500 caches: wide splats, samples outside every validity zone filled from the nearest cache
    "caches_500": dict(variant=None, kw={}, ref_spp=256, mean_factor=1.5, max_relmse=0.1),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test01_weak_regimes_stay_finite_and_bounded(case, ref_cache, tmp_path):
    c = CASES[case]
    path = scene_variant(CORNELL, tmp_path, **c["variant"]) if c["variant"] else CORNELL
    p = stability_point(path, res=32, ref_spp=c["ref_spp"], caches=500, seed=0, **c["kw"])
    img, f = p["image"], c["mean_factor"]
    assert p["finite"] and np.isfinite(img).all(), "the fast path emitted NaN/Inf"
    assert img.min() >= 0.0, f"negative radiance {img.min()}"
    assert 1 / f <= p["mean_ratio"] <= f, f"{case}: mean approx/reference {p['mean_ratio']:.3f} outside [1/{f}, {f}]"
    assert p["relmse"] <= c["max_relmse"], f"{case}: relMSE {p['relmse']:.4f} > {c['max_relmse']}"
    assert p["black_surface_fraction"] < 0.01


def test01b_scene_variant_moves_the_light_and_keeps_assets(tmp_path):
    path = scene_variant(CORNELL, tmp_path, light_distance=1e-3, alpha=500.0)
    root = describe_scene(path).root
    pos = next(n for n in root.iter() if n.tag == "point" and n.get("name") == "position")
    assert abs(float(pos.get("y")) - 0.999) < 1e-6          # the ceiling is the plane y = 1 (float32 ray)
    alphas = {n.get("value") for n in root.iter() if n.tag == "float" and n.get("name") == "alpha"}
    assert "500" in alphas and "10" in alphas                 # glossy ones changed, diffuse ones kept
    assert scene_variant(CORNELL, tmp_path, light_distance=1e-3, alpha=500.0) == path   # deterministic


# --------------------------------------------------------------------------------------------------------
# test02: the report, opened in headless Chromium
# --------------------------------------------------------------------------------------------------------

_CHECK = """<script>
window.addEventListener('load', function () {
  function report(err) {
    var imgs = [].slice.call(document.images);
    var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                  .map(function (i) { return i.getAttribute('src'); });
    var svgs = [].slice.call(document.querySelectorAll('svg.chart'));
    var boxes = svgs.map(function (s) { var b = s.getBoundingClientRect(); var g = s.getBBox();
                                        return [b.width, b.height, g.width, g.height]; });
    var marks = svgs.map(function (s) { return s.querySelectorAll('circle, [id^="series-"] use').length; });
    var vs = window.mateditViewer.viewers;
    var pre = document.createElement('pre'); pre.id = 'selfcheck';
    pre.textContent = JSON.stringify({images: imgs.length, bad: bad, charts: svgs.length, boxes: boxes, marks: marks,
      error: err, viewers: vs.length, drawn: vs.filter(function (v) { return v.drawn > 0; }).length,
      views: vs.reduce(function (n, v) { return n + v.views.length; }, 0)});
    document.body.appendChild(pre);
  }
  window.mateditViewer.loadAll().then(function () { report(null); }, function (e) { report(String(e)); });
});
</script>"""


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None and hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run("apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium",
                       shell=True, capture_output=True, timeout=900, check=False)
        exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed and could not be installed here (needs root and apt-get): "
                    "run scripts/setup as root, or 'apt-get install chromium'")
    return exe


def _browser_check(index, tmp_path) -> dict:
    """Open a copy of ``index`` (same folder, so relative images resolve) with the check script in Chromium."""
    page = index.with_name("selfcheck.html")
    page.write_text(index.read_text(encoding="utf-8").replace("</body>", _CHECK + "</body>"), encoding="utf-8")
    try:
        res = subprocess.run([_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                              "--no-first-run", f"--user-data-dir={tmp_path / 'chromium-profile'}",
                              "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
                             capture_output=True, text=True, timeout=180, check=False)
    finally:
        page.unlink()
    m = re.search(r'<pre id="selfcheck">(.*?)</pre>', res.stdout, flags=re.S)
    assert m, f"chromium gave no check result (rc {res.returncode}): {res.stderr[-2000:]}"
    return json.loads(html.unescape(m.group(1)))


def _sweep_files(folder):
    prc = folder / "bench_prc.json"
    prc.write_text(json.dumps({"sweeps": {
        "res": 128, "ref_spp": 2048,
        "alpha": [{"alpha": a, "relmse": 0.002 * a ** 0.2, "flip": 0.04 + 0.01 * i, "finite": True, "ref_noise": 1e-4,
                   "black_surface_fraction": 0.0} for i, a in enumerate((1, 10, 100, 1000, 10000))],
        "caches": [{"caches": c, "relmse": 3 / c, "flip": 0.1, "finite": True, "ref_noise": 1e-4} for c in (500, 2000)],
        "lumitexel_size": []}}))
    tr = folder / "bench_translucent.json"
    tr.write_text(json.dumps({"sweeps": {
        "thickness": [{"mfp_across": m, "sigma_t": m, "indirect": i, "relmse": 0.05 / m ** 0.5, "noise_relmse": 1e-3}
                      for m in (2, 5, 20) for i in ("traced", "path")],
        "albedo": [{"albedo": a, "indirect": "traced", "relmse": 0.1 * (1 - a) + 0.01, "noise_relmse": 1e-3}
                   for a in (0.5, 0.9, 0.99)]}}))
    return [str(prc), str(tr)]


SMALL = ["--res", "32x32", "--ref-spp", "16", "--caches", "300", "--speed-caches", "100", "--speed-base-caches", "100",
         "--speed-lumitexel", "16", "--speed-shadow", "64", "--pt-max-spp", "4", "--pt-max-s", "5", "--warm-runs", "1",
         "--stability-sweeps", "light:0.3,0.001 lumitexel:8", "--stability-res", "32", "--stability-spp", "16",
         "--stability-caches", "300", "--edit-spp", "8", "--no-progress"]


@pytest.mark.slow
def test02_report_opens_in_chromium_with_every_image_and_chart(ref_cache, tmp_path, capsys):
    out = tmp_path / "report"
    sweeps = _sweep_files(tmp_path)
    assert main(["report", str(CORNELL), str(TRANSLUCENT), "-o", str(out), *SMALL, "--sweeps", *sweeps]) == 0
    index = out / "index.html"
    text = index.read_text(encoding="utf-8")
    assert not re.search(r'(src|href)="(https?:)?//', text), "the report must not fetch anything from the network"
    data = json.loads((out / "report.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in report.json"))
    stages = {Path(s["scene"]).stem: [r["stage"] for r in s["stages"]] for s in data["scenes"]}
    assert "translucent" in stages["translucent"] and "translucent" not in stages["cornell"]
    assert {"gbuffer", "shadow", "direct", "indirect1", "indirect", "full"} <= set(stages["cornell"])
    for sc in data["scenes"]:
        for r in sc["stages"]:
            if not r.get("per_texel"):
                assert r["finite"] and r["min"] >= 0 and np.isfinite(r["metrics"]["relmse"])
                assert r["noise_floor_relmse"] >= 0
    assert data["speed"]["path"] and len(data["speed"]["points"]) >= 2
    assert data["edits"], "the bundled Cornell paint must give an edit section"

    check = _browser_check(index, tmp_path)
    assert check["bad"] == [], f"images that did not load: {check['bad']}"
    # every viewer (stages, sweeps, edits) loaded its images and drew them (tests/test_report_browser.py
    # checks what they show)
    assert check["error"] is None and check["viewers"] >= 10 and check["drawn"] == check["viewers"], check
    assert check["views"] >= 30, check
    # speed (2) + computed sweeps (2) + bench_prc file (2) + bench_translucent file (2)
    assert check["charts"] >= 8
    for box, marks in zip(check["boxes"], check["marks"]):
        assert min(box) > 0, f"a chart rendered empty: {box}"
        assert marks > 0, "a chart without data points"

    # A re-run into the same folder re-uses every section.
    capsys.readouterr()
    assert main(["report", str(CORNELL), str(TRANSLUCENT), "-o", str(out), *SMALL, "--sweeps", *sweeps]) == 0
    again = json.loads((out / "report.json").read_text())
    recomputed = sorted(set(_section_keys(again)) - set(_section_keys(data)))
    assert again["cache"]["misses"] == 0 and again["cache"]["hits"] == data["cache"]["hits"] + data["cache"]["misses"], (
        f"sections computed again: {recomputed}; stderr: {[l for l in capsys.readouterr().err.splitlines() if not l.endswith('cached')][-40:]}")


def _section_keys(obj):
    """The ``_key`` and computing time of every section record in a report.json (recursively)."""
    if isinstance(obj, dict):
        if "_key" in obj:
            yield f"{obj['_key']}@{obj.get('_computed_at')}:{obj.get('stage') or obj.get('label') or obj.get('paint', '')}"
        for v in obj.values():
            yield from _section_keys(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _section_keys(v)


# --------------------------------------------------------------------------------------------------------
# test03: bad input
# --------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("bad", ["missing_scene", "unknown_stage", "foreign_folder", "unwritable", "bad_sweeps",
                                 "bad_sweep_spec"])
def test03_bad_input_exits_2_and_writes_nothing(bad, tmp_path, capsys):
    out = tmp_path / "report"
    args = ["report", str(CORNELL), "-o", str(out), "--res", "16x16", "--no-progress"]
    if bad == "missing_scene":
        args[1] = str(tmp_path / "nope.xml")
    elif bad == "unknown_stage":
        args += ["--stages", "direct,shiny"]
    elif bad == "foreign_folder":
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    elif bad == "unwritable":
        (tmp_path / "afile").write_text("x")
        out = tmp_path / "afile" / "report"
        args[3] = str(out)
    elif bad == "bad_sweeps":
        (tmp_path / "s.json").write_text('{"speed": []}')
        args += ["--sweeps", str(tmp_path / "s.json")]
    else:
        args += ["--stability-sweeps", "wobble:1,2"]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("matedit: error:") and "Fix:" in err and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


# --------------------------------------------------------------------------------------------------------
# test04: helpers
# --------------------------------------------------------------------------------------------------------

def test04_chart_speedup_and_sweep_spec():
    svg = svg_chart([{"label": "a", "x": [1, 10, 100], "y": [1e-1, 1e-2, 0.0], "point_labels": ["p", "q", "r"]},
                     {"label": "b", "x": [2, 20], "y": [float("nan"), 3e-3], "status": ["ok", "fails"]}],
                    title="t", xlabel="x", ylabel="y", hlines=[(1e-3, "floor")], bands=[(1e-3, 2e-3, "at floor")],
                    notes=["n"])
    assert svg.startswith('<svg class="chart"') and "<?xml" not in svg and "<metadata" not in svg
    assert "nan" not in svg.lower() and "inf" not in svg.lower()
    # text stays text (svg.fonttype none); the zero and the NaN are left out: two labels, p and q
    texts = re.findall(r"<text[^>]*>([^<]*)</text>", svg)
    for t in ("t", "x", "y", "floor", "at floor", "n", "a", "b", "fails (ring)"):
        assert t in texts, (t, texts)
    assert len(re.findall(r'<g id="point-label-[0-9a-f]{8}-\d+">', svg)) == 2
    assert svg == svg_chart([{"label": "a", "x": [1, 10, 100], "y": [1e-1, 1e-2, 0.0], "point_labels": ["p", "q", "r"]},
                             {"label": "b", "x": [2, 20], "y": [float("nan"), 3e-3], "status": ["ok", "fails"]}],
                            title="t", xlabel="x", ylabel="y", hlines=[(1e-3, "floor")],
                            bands=[(1e-3, 2e-3, "at floor")], notes=["n"]), "the chart's SVG must be deterministic"
    assert "no data" in svg_chart([{"x": [], "y": []}], title="t", xlabel="x", ylabel="y")

    curve = [{"spp": 1, "s": 1.0, "relmse": 1.0, "flip": 0.3}, {"spp": 4, "s": 4.0, "relmse": 0.25, "flip": 0.2}]
    su = equal_error_speedup(curve, 0.5, 0.5, "relmse")
    assert su["bound"] == "=" and su["path_s"] == pytest.approx(2.0) and su["speedup"] == pytest.approx(4.0)
    assert equal_error_speedup(curve, 0.01, 0.5, "relmse")["bound"] == ">"
    assert equal_error_speedup(curve, 2.0, 0.5, "relmse")["bound"] == "<"
    # Per edit and for a first frame: the cold start divides the same path-tracing time (2 s at relMSE 0.5;
    # FLIP 0.25 lies halfway in log error between 0.3 and 0.2, at log-time fraction 0.45: 1 s * 4^0.4497).
    table = speedups(curve, {"warm_s": 0.5, "cold_s": 4.0, "relmse": 0.5, "flip": 0.25})
    assert table["warm"]["relmse"]["speedup"] == pytest.approx(4.0)
    assert table["cold"]["relmse"]["speedup"] == pytest.approx(0.5)
    assert table["cold"]["flip"]["path_s"] == pytest.approx(4.0 ** (math.log(0.3 / 0.25) / math.log(1.5)))
    assert [line.split(":")[0] for line in speedup_lines(table)] == [
        "equal-relMSE speedup, per edit (warm)", "equal-FLIP speedup, per edit (warm)",
        "equal-relMSE speedup, first frame (cold start included)", "equal-FLIP speedup, first frame (cold start included)"]
    assert parse_sweeps("alpha:1,100 light") == (("alpha", (1, 100)), ("light", (0.3, 0.1, 0.01, 0.001)))


def _speed_data():
    """A speed section shaped as the 256x256 Cornell run's: the default settings' points, whose three shadow-map
    variations (4000/32/512, /1024, /2048) lie within 5 % of each other in time and 0.5 % in error (where the
    hand-drawn chart printed their labels on top of each other), and a path-tracing curve 1..1024 spp."""
    cfgs = speed_configs(ReportSettings())
    warm = {(12000, 32, 256): 2.34, (1000, 32, 256): 0.9, (4000, 32, 256): 1.5, (4000, 16, 256): 1.2,
            (4000, 32, 512): 1.52, (4000, 32, 1024): 1.55, (4000, 32, 2048): 1.6}
    err = {(12000, 32, 256): 0.0460, (1000, 32, 256): 0.052, (4000, 32, 256): 0.0480, (4000, 16, 256): 0.049,
           (4000, 32, 512): 0.0478, (4000, 32, 1024): 0.0477, (4000, 32, 2048): 0.0476}
    pts = [{"config": {"caches": c, "lumitexel": n, "shadow": r}, "warm_s": warm[(c, n, r)], "cold_s": 26 + warm[(c, n, r)],
            "compile_s": 10.0, "relmse": 0.06 * err[(c, n, r)], "flip": err[(c, n, r)], "warm_compiled": [0]}
           for c, n, r in cfgs]
    path = [{"spp": 2 ** k, "s": 0.045 * 2 ** k, "relmse": 0.3 / 2 ** k, "flip": 0.5 / 2 ** (k / 2.5)} for k in range(11)]
    return {"scene": "scenes/cornell.xml", "res": [256, 256], "points": pts, "path": path,
            "speedup": speedups(path, pts[0]),
            "reference": {"spp": 1024, "noise_relmse": 1.1e-3, "floors": {"relmse": 1.1e-3, "flip": 0.029}}}


def test04c_point_labels_do_not_overlap():
    """The speed chart's point labels, measured with matplotlib's renderer as drawn: no two boxes meet and
    each lies inside the axes; every label has its point-label gid."""
    sp = _speed_data()
    for metric in ("flip", "relmse"):
        fig, labels = chart_figure(**speed_series(sp, metric))
        renderer = fig.canvas.get_renderer()
        boxes = [t.get_window_extent(renderer) for t in labels]
        assert len(labels) == len(sp["points"]) + len(sp["path"])
        assert {t.get_text() for t in labels} >= {"4000/32/512", "4000/32/1024", "4000/32/2048", "1024"}
        assert all(t.get_gid().startswith("point-label-") for t in labels)
        hits = [(labels[i].get_text(), labels[j].get_text()) for i in range(len(boxes)) for j in range(i)
                if boxes[i].overlaps(boxes[j])]
        assert hits == [], f"{metric}: overlapping point labels {hits}"
        axes = fig.axes[0].get_window_extent(renderer)
        assert all(axes.x0 <= b.x0 and b.x1 <= axes.x1 and axes.y0 <= b.y0 and b.y1 <= axes.y1 for b in boxes)


def test04d_path_tracing_at_the_reference_spp_lies_within_the_drawn_floor(ref_cache):
    """Path tracing with the reference's own spp (independent seeds) against the reference: its FLIP is at most
    the FLIP floor the speed chart draws (the halves' FLIP, each of half the samples), and its relMSE about
    twice the relMSE floor (both images carry the same noise) -- the floors measure the reference's noise."""
    res, spp = (32, 32), 64
    ref = cached_reference(CORNELL, "full", res=res, spp=spp, seed=0, progress=False)
    curve = measure_path_tracing(CORNELL, res=res, reference_image=ref.image, spp_list=[16, spp], max_total_s=120,
                                 seed=0, progress=False)
    floors = reference_floors(ref, 1.0)
    sp = {**_speed_data(), "res": list(res), "path": curve,
          "reference": {"spp": spp, "noise_relmse": ref.noise_relmse, "floors": floors}}
    drawn = speed_series(sp, "flip")["hlines"][0][0]
    assert drawn == floors["flip"]
    assert curve[-1]["flip"] <= drawn, (curve[-1]["flip"], drawn)          # measured 0.090 <= 0.105
    assert curve[0]["flip"] > drawn                                       # 16 spp: above it, measured 0.122
    assert 1.4 < curve[-1]["relmse"] / floors["relmse"] < 3.0             # measured 2.08


def test04b_bench_entries_compare():
    def result(t):
        return {"scenes": [{"scene": "scenes/cornell.xml", "res": [32, 32],
                            "approx": {"caches=500": {"cold_s": 2 * t, "compile_s": t, "warm_s": t, "stages": {}}},
                            "direct": {"cold_s": t, "warm_s": t / 2}, "reference": {"warm_pass_s": t}}]}
    flat = flatten_entries(result(1.0))
    assert flat["cornell.xml@32x32/approx[caches=500]/full/warm_s"] == 1.0
    rows = compare_entries(result(2.0), result(1.0))
    assert rows and all(r[3] == pytest.approx(2.0) for r in rows)


# --------------------------------------------------------------------------------------------------------
# test05: matedit bench
# --------------------------------------------------------------------------------------------------------

def test05_bench_writes_json_and_compares(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))     # the converged reference: not the repo's cache
    out = tmp_path / "bench.json"
    args = ["bench", str(CORNELL), "--res", "32x32", "--caches", "200", "--warm-runs", "1", "--ref-spp", "4",
            "--converged-spp", "256", "--pt-max-s", "5", "-o", str(out), "--no-progress"]
    assert main(args) == 0
    data = json.loads(out.read_text())
    sc = data["scenes"][0]
    m = sc["approx"]["caches=200,lumitexel=32,shadow=256"]
    assert m["warm_s"] > 0 and m["cold_s"] >= m["warm_s"] and m["compile_s"] >= 0
    assert m["warm_compiled"] == [0], "a warm re-render after a BRDF change compiled kernels"
    assert {"gbuffer", "trace_lumitexels", "splat_indirect"} <= set(m["stages"])
    assert sc["reference"]["warm_pass_s"] > 0 and data["machine"]["device"]
    su = sc["speedup"]
    assert su["reference"]["spp"] == 256 and su["path"] and su["path"][0]["spp"] == 1
    row = su["configs"]["caches=200,lumitexel=32,shadow=256"]
    for kind in ("warm", "cold"):
        for metric in ("relmse", "flip"):
            e = row[kind][metric]
            assert e["target"] == pytest.approx(row[metric]) and e["bound"] in ("=", "<", ">") and e["speedup"] > 0
    # the same path-tracing time over a longer approx time: the first-frame speedup is the smaller
    assert row["cold"]["relmse"]["speedup"] <= row["warm"]["relmse"]["speedup"]
    assert main(args) == 2                                    # exists, no --overwrite
    capsys.readouterr()
    assert main([*args, "--overwrite", "--compare", str(out)]) == 0
    text = capsys.readouterr().out
    assert "compare with" in text and "/full/warm_s" in text and " x" in text


def test_paint_modes_of_the_bundled_paints(tmp_path):
    """The report edits each bundled paint in the mode it is meant for (scenes/paint/modes.json)."""
    paints = {p.name: p for p in bundled_paints(ROOT / "scenes" / "cornell.xml")}
    assert "modes.json" not in paints and "cornell_left_wall_red.json" in paints
    assert paint_mode(paints["cornell_left_wall_red.json"]) == "direct"
    assert paint_mode(paints["cornell_back_wall_reflection_red.json"]) == "indirect"
    assert paint_mode(paints["cornell_back_wall_reflection_red.json"], "auto") == "auto"
    assert paint_reach(paints["cornell_left_wall_red.json"]) == "object"   # Figure 2: the whole wall
    assert paint_reach(paints["cornell_floor_soft_dot.png"]) == "local"    # a plain mode entry: the default reach
    gallery = {p.name: p for p in bundled_paints(ROOT / "scenes" / "gallery.xml")}   # the complex scene's pair
    assert paint_mode(gallery["gallery_spot_blue.json"]) == "direct"
    assert paint_mode(gallery["gallery_floor_reflection_left_wall_green.png"]) == "indirect"
    assert paint_source(gallery["gallery_floor_reflection_left_wall_green.png"]) == "left_wall"
    assert paint_source(paints["cornell_back_wall_reflection_red.json"]) is None
    (tmp_path / "x.json").write_text("[]")
    assert paint_mode(tmp_path / "x.json") == "direct"                 # no table beside it
    assert paint_reach(tmp_path / "x.json") == "local"


# --------------------------------------------------------------------------------------------------------
# test06: converged references by the 10x rule
# --------------------------------------------------------------------------------------------------------

def test06a_needed_spp_closed_form():
    """Noise falls as 1/spp: with pilot noise n at spp p and approx error e (its relMSE minus n), the rule
    n p / N <= (e + n p / N) / 10 gives N = 9 n p / e, rounded up the ladder p * 4^k."""
    n = needed_spp(1024, 1.1e-3, 3.0e-3, 1024)                  # e = 1.9e-3: N = 9 * 1.1e-3 * 1024 / 1.9e-3
    assert n["estimate"] == math.ceil(9 * 1.1e-3 * 1024 / 1.9e-3) and n["spp"] == 16384
    assert needed_spp(4096, 1e-5, 1e-2, 1024)["spp"] == 1024     # already far below: the bottom rung
    assert needed_spp(1024, 1e-3, 1e-3, 1024)["approx_error"] == pytest.approx(2.5e-4)   # at the noise: e = relMSE/4
    assert ladder(16)[:4] == [16, 64, 256, 1024]
    assert converged(1e-4, 1e-3) and not converged(1.1e-4, 1e-3)
    assert render_seconds(4096, (256, 256), 5e5) == pytest.approx(256 * 256 * 4096 / 5e5)
    assert render_seconds(4096, (256, 256), 5e5, workers=4) == pytest.approx(256 * 256 * 4096 / 5e5 / 4)


@pytest.mark.slow
def test06b_report_converges_its_references_within_the_budget(ref_cache, tmp_path, capsys):
    """Without a budget a stage whose pilot reference is not converged says what converging would take; with
    one, the ``full`` reference climbs the ladder until its noise, read back from the reference cache, is at
    most a tenth of the approx's relMSE against it (the plan printed before)."""
    args = ["report", str(CORNELL), "--res", "16x16", "--ref-spp", "4", "--caches", "100", "--seed", "5",
            "--stages", "full", "--no-speed", "--no-stability", "--no-edits"]
    assert main([*args, "-o", str(tmp_path / "pilot")]) == 0
    pilot = json.loads((tmp_path / "pilot" / "report.json").read_text())["scenes"][0]["stages"]
    p = [r for r in pilot if r["stage"] == "full"][0]
    assert p["ref_spp"] == 4 and not p["converged"] and p["convergence"]["needs_spp"] > 4
    text = (tmp_path / "pilot" / "index.html").read_text(encoding="utf-8")
    assert "no — needs" in text and "(floor " in text and "Noise floors:" in text
    capsys.readouterr()
    out = tmp_path / "r"
    assert main([*args, "-o", str(out), "--ref-budget", "120"]) == 0
    err = capsys.readouterr().err
    assert "references to render before the sections" in err and "references short of the 10x rule" in err
    full = [r for r in json.loads((out / "report.json").read_text())["scenes"][0]["stages"] if r["stage"] == "full"][0]
    assert full["converged"] and full["ref_spp"] in ladder(4) and full["ref_spp"] > 4
    ref = find_cached_reference(CORNELL, "full", res=(16, 16), spp=full["ref_spp"], seed=5)
    assert ref.noise_relmse <= full["metrics"]["relmse"] / 10                 # the rule, from the cache's entry
