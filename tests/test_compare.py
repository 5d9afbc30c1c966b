"""Stage comparison (matedit/app/compare.py), the approx CLI, and the committed references.

What each test establishes:

- test01: every committed reference was made from its scene as it is now (hash), else regenerate.
- test02: ``compare_stage`` writes approx / reference / error images and a metrics JSON for each stage,
  with the metrics of DESIGN.md section 5, the reference's noise floor and provenance.
- test03: ``matedit render --method approx`` writes EXR (with its extra channels), PNG and sidecar.
- test04: ``matedit compare`` works; bad options and existing outputs exit 2 and write nothing.
- test05: the disagreement and shadow-edge helpers on hand-made arrays.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from matedit.app.cli import main
from matedit.app.compare import compare_stage, output_names, shadow_disagreement, shadow_edge_mask
from matedit.core.imageio import read_exr, read_exr_channels, read_json
from reference.scene import scene_hash

from . import reference_data
from .conftest import ROOT, scene_xml

CORNELL = ROOT / "scenes" / "cornell.xml"


@pytest.mark.parametrize("ref", reference_data.REFERENCES, ids=lambda r: r.name)
def test01_committed_references_match_their_scenes(ref):
    assert ref.exr.is_file() and ref.json.is_file(), f"missing; run {reference_data.REGENERATE}"
    meta = read_json(ref.json)
    assert meta["scene"] == ref.scene and meta["stage"] == ref.stage and meta["resolution"] == list(ref.res)
    assert meta["spp"] == ref.spp
    assert meta["scene_hash"] == scene_hash(ref.scene_path), (
        f"{ref.name} was made from another version of {ref.scene}: regenerate with {reference_data.REGENERATE}")
    assert ref.exr.stat().st_size < 1_000_000
    image = read_exr_channels(ref.exr)["RGB"]
    assert image.shape == (ref.res[1], ref.res[0], 3) and np.isfinite(image).all()


@pytest.mark.parametrize("stage", ["gbuffer", "shadow", "direct"])
def test02_compare_stage_writes_images_and_metrics(stage, tmp_path, monkeypatch):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))     # keep the repository's cache clean
    out = tmp_path / "out"
    result = compare_stage(CORNELL, stage, res=(32, 32), ref_spp=16, out_dir=out)
    assert sorted(p.name for p in out.iterdir()) == sorted(output_names(stage))
    m = json.loads((out / "metrics.json").read_text())
    for key in ("relmse", "rmse", "ssim", "flip"):
        assert np.isfinite(m["metrics"][key])
    for key in ("scene_hash", "stage", "settings", "timings", "git_commit", "variant", "device", "noise_floor_relmse"):
        assert key in m, key
    assert m["stage"] == stage and m["resolution"] == [32, 32]
    assert m["timings"]["stages"]["gbuffer"]["runs"] == 1
    approx = read_exr_channels(out / "approx.exr")
    assert approx["RGB"].shape == (32, 32, 3) and np.array_equal(approx["RGB"], result.approx)
    if stage == "gbuffer":
        assert {"position", "normal", "coverage", "shape_index", "object_id"} <= set(approx)
        assert approx["object_id"].dtype == np.uint32
        assert m["gbuffer"]["shape_index_mismatch"]["interior"] == 0.0
        assert m["gbuffer"]["kd_mae"]["interior"] < 1e-5
    else:
        assert m["shadow_disagreement"]["fraction"] < 0.01
    if stage == "direct":
        assert m["away_from_shadow_edges"]["masked_out_fraction"] < 0.3
        assert m["metrics"]["relmse"] < 0.02                          # 32x32, 16 spp: measured 7.1e-3
        assert m["away_from_all_edges"]["relmse"] < 0.005             # measured 1.7e-3 (16-spp noise)
    if stage == "shadow":
        assert m["noise_floor_relmse"] == 0.0 and m["metrics"]["relmse"] < 0.01   # measured 3.7e-3


def run_cli(args, capsys):
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:              # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("stage", ["gbuffer", "shadow", "direct"])
def test03_render_approx_writes_exr_png_json(stage, write_scene, tmp_path, capsys):
    scene = write_scene(scene_xml('<shape type="sphere" id="ball"><point name="center" x="0" y="0" z="0.4"/>'
                                  '<float name="radius" value="0.3"/></shape>'.replace(
                                      "</shape>", '<bsdf type="phong"/></shape>')))
    out = tmp_path / "o" / "r.exr"
    code, stdout, err = run_cli(["render", scene, "--method", "approx", "--stage", stage, "-o", out], capsys)
    assert code == 0, err
    channels = read_exr_channels(out)
    assert channels["RGB"].shape == (32, 32, 3) and np.isfinite(channels["RGB"]).all()
    assert channels["RGB"].max() > 0
    meta = json.loads(out.with_suffix(".json").read_text())
    for key in ("scene_hash", "stage", "method", "settings", "variant", "timings", "git_commit", "device"):
        assert key in meta, key
    assert meta["method"] == "approx" and meta["stage"] == stage
    assert meta["settings"]["shadow"]["resolution"] == 256 and meta["settings"]["gbuffer"]["subpixel"] == 2
    assert sorted(p.name for p in out.parent.iterdir()) == ["r.exr", "r.json", "r.png"]
    if stage == "shadow":
        assert "visibility.light0" in channels and "coverage" in channels


def test04_compare_cli_and_bad_options(write_scene, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene = write_scene(scene_xml())
    out = tmp_path / "cmp"
    code, stdout, err = run_cli(["compare", scene, "--stage", "shadow", "-o", out], capsys)
    assert code == 0, err
    assert "shadow disagreement" in stdout
    # Existing outputs are refused without --overwrite, and kept.
    before = (out / "metrics.json").read_bytes()
    code, _, err = run_cli(["compare", scene, "--stage", "shadow", "-o", out], capsys)
    assert code == 2 and "already exists" in err
    assert (out / "metrics.json").read_bytes() == before

    empty = tmp_path / "empty"
    for args in (
                 ["render", scene, "--method", "approx", "--stage", "lumitexel"],
                 ["render", scene, "--method", "reference", "--stage", "gbuffer"],
                 ["render", scene, "--method", "approx", "--stage", "direct", "--shadow-res", "3"],
                 ["render", scene, "--method", "approx", "--stage", "direct", "--subpixel", "0"],
                 ["render", scene, "--method", "approx", "--stage", "direct", "--pcf-radius", "-1"],
                 ["compare", scene, "--stage", "lumitexel"],
                 ["compare", scene, "--stage", "shadow", "--res", "0x4"],
                 ["compare", scene, "--stage", "gbuffer", "--ref-spp", "1"]):
        target = ["-o", empty / "x.exr"] if args[0] == "render" else ["-o", empty]
        code, _, err = run_cli(args + target, capsys)
        assert code == 2, (args, err)
    assert not empty.exists() or not any(empty.iterdir())


def test05_disagreement_and_edge_mask_helpers():
    exact = np.ones((1, 8, 8))
    exact[0, :, :3] = 0.0                      # a shadow on the left
    exact[0, 0, 7] = np.nan                    # a pixel the light does not reach
    approx = exact.copy()
    approx[0, 4, 3] = 0.6                      # soft edge, agrees within 0.5
    approx[0, 5, 5] = 0.3                      # acne
    approx[0, 2, 1] = 0.9                      # leak
    d = shadow_disagreement(approx, exact)
    assert d["pixels"] == 2 and d["lit_pixels"] == 63
    assert d["map"][5, 5] and d["map"][2, 1] and not d["map"][4, 3]
    assert np.isclose(d["acne"], 1 / 63) and np.isclose(d["leak"], 1 / 63)
    keep = shadow_edge_mask(exact, 1)
    assert keep[:, 0:2].all() and keep[:, 4:].all() and not keep[:, 2:4].any()


@pytest.mark.slow
def test06_compare_cache_stages(write_scene, tmp_path, capsys, monkeypatch):
    """``matedit compare --stage full|indirect``: PRC against the cached path-traced reference of the stage."""
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene = ROOT / "scenes" / "cornell.xml"
    results = {}
    for stage in ("indirect", "full"):
        out = tmp_path / stage
        code, stdout, err = run_cli(["compare", scene, "--stage", stage, "--res", "32x32", "--ref-spp", "256",
                                     "--caches", "400", "-o", out, "--no-progress"], capsys)
        assert code == 0, err
        meta = json.loads((out / "metrics.json").read_text())
        assert meta["stage"] == stage and meta["prc_settings"]["caches"] == 400
        assert meta["prc_stats"]["caches"] == 400 and meta["reference"]["spp"] == 256
        img = read_exr(out / "approx.exr")
        assert np.isfinite(img).all() and img.min() >= 0.0
        results[stage] = meta["metrics"]["relmse"]
    # Measured on the Cornell box at 32x32 with 400 caches: full 0.0127, indirect 0.0174 (256 spp references).
    # An indirect term of zero would give relMSE near 1 on `indirect` (every lit pixel wrong by 100 %).
    assert results["full"] < 0.04 and results["indirect"] < 0.06, results
