"""The CLI: every bad input exits 2 with one message naming the input and the fix, and leaves no output."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from matedit.app.cli import main
from matedit.core.imageio import read_exr

from .conftest import ROOT, phong_xml, scene_xml


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(code, err, *fragments):
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("matedit: error:"), err
    assert "Fix:" in lines[0], err
    for f in fragments:
        assert f in lines[0], err


@pytest.fixture
def outdir(tmp_path):
    d = tmp_path / "out"
    d.mkdir()
    return d


def test01_render_writes_exr_png_json(write_scene, outdir, capsys):
    path = write_scene(scene_xml())
    out = outdir / "r.exr"
    code, stdout, err = run_cli(["render", path, "--stage", "direct", "--spp", "4", "--no-progress",
                                 "-o", out], capsys)
    assert code == 0, err
    from matedit.core.imageio import read_exr
    img = read_exr(out)
    assert img.shape == (32, 32, 3) and np.isfinite(img).all() and img.max() > 0
    assert (outdir / "r.png").exists()
    meta = json.loads((outdir / "r.json").read_text())
    for key in ("scene_hash", "stage", "method", "settings", "seed", "variant", "timings", "git_commit"):
        assert key in meta, key
    assert meta["stage"] == "direct" and meta["spp"] == 4 and meta["resolution"] == [32, 32]
    assert sorted(p.name for p in outdir.iterdir()) == ["r.exr", "r.json", "r.png"]  # no temp files left


def test02_existing_output_refused_unless_overwrite(write_scene, outdir, capsys):
    path = write_scene(scene_xml())
    out = outdir / "r.exr"
    out.write_bytes(b"precious")
    code, _, err = run_cli(["render", path, "--spp", "2", "--no-progress", "-o", out], capsys)
    assert_user_error(code, err, str(out), "already exists", "--overwrite")
    assert out.read_bytes() == b"precious"  # nothing lost
    assert sorted(p.name for p in outdir.iterdir()) == ["r.exr"]
    code, _, err = run_cli(["render", path, "--stage", "direct", "--spp", "2", "--no-progress", "-o", out,
                            "--overwrite"], capsys)
    assert code == 0, err
    assert out.read_bytes() != b"precious"


def test03_unwritable_output(write_scene, tmp_path, capsys):
    path = write_scene(scene_xml())
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run_cli(["render", path, "--spp", "2", "-o", blocker / "sub" / "r.exr"], capsys)
    assert_user_error(code, err, "cannot be written")
    if os.geteuid() != 0:  # root writes anywhere; the 'not a folder' case above covers it
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        code, _, err = run_cli(["render", path, "--spp", "2", "-o", ro / "r.exr"], capsys)
        assert_user_error(code, err, "cannot be written")


@pytest.mark.parametrize("res", ["0x0", "0x32", "32x0", "abc"])
def test04_bad_resolution(write_scene, outdir, capsys, res):
    code, _, err = run_cli(["render", write_scene(scene_xml()), "--res", res, "-o", outdir / "r.exr"], capsys)
    assert_user_error(code, err, "--res")
    assert not any(outdir.iterdir())


def test05_bad_scenes_leave_nothing(write_scene, outdir, capsys, tmp_path):
    cases = {
        "missing.xml": None,
        "malformed.xml": scene_xml().replace("</film>", "</flim>"),
        "area.xml": scene_xml(extra='<emitter type="area"/>'),
        "roughplastic.xml": scene_xml('<shape type="sphere" id="s"><bsdf type="roughplastic"/></shape>'),
        "kdks.xml": scene_xml(f'<shape type="sphere" id="s">{phong_xml(kd="0.7, 0.7, 0.7", ks="0.4, 0.1, 0.1")}'
                              '</shape>'),
        "alpha.xml": scene_xml(f'<shape type="sphere" id="s">{phong_xml(alpha="0")}</shape>'),
        "mesh.xml": scene_xml(f'<shape type="ply" id="m"><string name="filename" value="no.ply"/>{phong_xml()}'
                              '</shape>'),
    }
    for name, text in cases.items():
        path = tmp_path / name if text is None else write_scene(text, name)
        code, _, err = run_cli(["render", path, "--spp", "2", "-o", outdir / f"{name}.exr"], capsys)
        assert_user_error(code, err, name)
    assert not any(outdir.iterdir())


def test06_bad_options_exit_2(write_scene, capsys):
    path = write_scene(scene_xml())
    for args in (["--spp", "0"], ["--spp", "1"], ["--spp", "-3"], ["--seed", "-1"], ["--stage", "bogus"], ["--variant", "scalar_rgb"],
                 ["-o", "x.png"]):
        try:
            code = main(["render", str(path), *args])
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
        capsys.readouterr()
        assert code == 2, args


def test07_help_documents_every_option_with_default(capsys):
    with pytest.raises(SystemExit) as info:
        main(["render", "--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    for option in ("--method", "--stage", "--spp", "--res", "--seed", "--variant", "-o", "--overwrite",
                   "--time-budget", "--exposure"):
        assert option in text, option
    assert text.count("(default:") >= 8


def test08_entry_point_exit_status(tmp_path):
    """The installed console script, as a user runs it: a missing scene is exit 2 on stderr."""
    exe = os.path.join(os.path.dirname(sys.executable), "matedit")
    proc = subprocess.run([exe, "render", str(tmp_path / "missing.xml"), "-o", str(tmp_path / "o.exr")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "not found" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o.exr").exists()


def test09_approx_full_stage_with_radiance_caches(write_scene, outdir, capsys):
    """`render --method approx --stage full` runs the radiance caches and records their settings."""
    sphere = f'<shape type="sphere" id="ball"><transform name="to_world"><scale value="0.4"/>' \
             f'<translate z="0.5"/></transform>{phong_xml(kd="0.6, 0.2, 0.2", ks="0.2, 0.2, 0.2")}</shape>'
    out = outdir / "f.exr"
    code, _, err = run_cli(["render", write_scene(scene_xml(sphere)), "--method", "approx", "--stage", "full",
                            "--caches", "300", "-o", out], capsys)
    assert code == 0, err
    from matedit.core.imageio import read_exr
    img = read_exr(out)
    assert np.isfinite(img).all() and img.max() > 0
    meta = json.loads((outdir / "f.json").read_text())
    assert meta["settings"]["prc"]["caches"] == 300 and meta["stage"] == "full"


def test10_approx_full_on_a_lone_plane_is_its_direct_light(write_scene, outdir, capsys):
    """No surface sees another: every lumitexel ray escapes, indirect light is 0 and full == direct."""
    from matedit.core.imageio import read_exr
    path = write_scene(scene_xml())
    for stage in ("direct", "full"):
        code, _, err = run_cli(["render", path, "--method", "approx", "--stage", stage, "--caches", "200",
                                "-o", outdir / f"{stage}.exr"], capsys)
        assert code == 0, err
    direct, full = read_exr(outdir / "direct.exr"), read_exr(outdir / "full.exr")
    assert direct.max() > 0
    assert np.abs(full - direct).max() <= 1e-6 * direct.max()  # measured: 0 (no indirect light at all)


def test14_no_light_scene_renders_with_one_warning(write_scene, tmp_path, capsys):
    """A scene without light is legal: it renders (black, finite) with exit 0 and one line of warning."""
    from .conftest import scene_xml
    out = tmp_path / "black.exr"
    assert main(["render", str(write_scene(scene_xml(emitters=""))), "--method", "approx", "--stage", "direct",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "matedit: warning:" in err and "no light" in err and "Traceback" not in err
    assert read_exr(out).max() == 0.0
