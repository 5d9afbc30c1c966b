"""Warnings where the result is legal but surprising (issue #17), as a user of the CLI sees them: one line
``matedit: warning: ...`` (or the edit's ``warning:`` line), once per command, and none for the ordinary case.

- test01: a scene without light: render (reference), report, studio start warn; an edit refuses (exit 2, one
  message: no material can show a colour in a black render) after the same warning.
- test02: a spot light aimed away from everything warns (and names its line); aimed at the floor, not.
- test03: a translucent object no light reaches directly (the light below the floor) warns; the bundled
  scene, lit from above, not.
- test04: a paint unreachable on every pixel it paints: one warning naming the paint file, the colour asked
  for and the nearest reachable one; a reachable paint, none.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request

import pytest

from matedit.app.cli import main

from .conftest import ROOT, scene_xml

SPOT = ('<emitter type="spot" id="key"><transform name="to_world"><lookat origin="0, 0, 2" target="0, 0, TZ" '
        'up="0, 1, 0"/></transform><rgb name="intensity" value="5"/></emitter>')
PAINT = [{"points": [[4, 12], [6, 20]], "radius": 3, "color": "COLOR"}]


def _warnings(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if "warning:" in ln]


def _run(args, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test01_no_light_reaches_the_user_everywhere(write_scene, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    dark = write_scene(scene_xml(emitters=""), "dark.xml")
    code, _, err = _run(["render", dark, "--spp", "2", "--res", "16x16", "--no-progress", "-o", tmp_path / "r.exr"],
                        capsys)
    assert code == 0 and len(_warnings(err)) == 1 and "has no light" in err, err
    code, _, err = _run(["report", dark, "--res", "16x16", "--ref-spp", "2", "--stages", "direct", "--no-speed",
                         "--no-stability", "--no-edits", "--no-progress", "-o", tmp_path / "report"], capsys)
    assert code == 0 and len(_warnings(err)) == 1 and "has no light" in err, err   # the scene is loaded thrice
    paint = tmp_path / "paint.json"
    paint.write_text(json.dumps(PAINT).replace("COLOR", "#802010"))
    code, _, err = _run(["edit", dark, "--paint", paint, "--res", "32x32", "--caches", "0", "-o", tmp_path / "e"],
                        capsys)
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 2 and "has no light" in lines[0], err
    assert lines[1].startswith(f"matedit: error: {paint}: the scene has no light") and "Fix:" in lines[1], err
    assert not (tmp_path / "e").exists()


@pytest.mark.slow
def test01b_no_light_at_studio_start(write_scene, tmp_path):
    dark = write_scene(scene_xml(emitters=""), "dark.xml")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "matedit.app.cli", "studio", str(dark), "--port", "0", "--res",
                             "32x32", "--caches", "0", "-o", str(tmp_path / "s"), "--token", "warn-token-1"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path)
    try:
        port = re.search(r"127\.0\.0\.1:(\d+)/", proc.stdout.readline()).group(1)
        for _ in range(240):                                  # until the cold start (the scene load) is done
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status?token=warn-token-1", timeout=5) as r:
                    if json.loads(r.read())["phase"] == "ready":
                        break
            except OSError:
                pass
            time.sleep(0.25)
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    assert len(_warnings(out)) == 1 and "matedit: warning:" in out and "has no light" in out, out


@pytest.mark.parametrize("target, warns", [("5", True), ("0", False)])
def test02_a_spot_light_aimed_at_nothing(target, warns, write_scene, tmp_path, capsys):
    scene = write_scene(scene_xml(emitters=SPOT.replace("TZ", target)))
    code, _, err = _run(["render", scene, "--method", "approx", "--stage", "direct", "-o", tmp_path / "r.exr"],
                        capsys)
    assert code == 0, err
    if warns:
        assert len(_warnings(err)) == 1, err
        assert re.search(r"matedit: warning: \S+scene\.xml:\d+: spot light 'key' reaches no surface", err), err
    else:
        assert _warnings(err) == [], err


@pytest.mark.parametrize("light_y, warns", [("-1.5", True), ("0.7", False)])
def test03_a_translucent_object_no_light_reaches(light_y, warns, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    text = (ROOT / "scenes" / "translucent.xml").read_text()
    text = text.replace('value="meshes/', f'value="{ROOT}/scenes/meshes/')
    text = text.replace('<point name="position" x="0" y="0.7" z="0.3"/>',
                        f'<point name="position" x="0" y="{light_y}" z="0.3"/>')
    assert f'y="{light_y}" z="0.3"' in text
    scene = tmp_path / "hidden.xml"
    scene.write_text(text)
    code, _, err = _run(["render", scene, "--stage", "direct", "--spp", "2", "--res", "16x16", "--no-progress",
                         "-o", tmp_path / "r.exr"], capsys)
    assert code == 0, err
    if warns:                                   # the floor hides the creature from the light below it
        assert len(_warnings(err)) == 1 and "no light reaches the translucent object 'creature'" in err, err
    else:
        assert _warnings(err) == [], err


@pytest.mark.parametrize("color, exposure, warns", [("#ffffff", "0.05", True), ("#802010", "1", False)])
def test04_a_paint_unreachable_on_every_pixel(color, exposure, warns, tmp_path, capsys):
    paint = tmp_path / "paint.json"
    paint.write_text(json.dumps(PAINT).replace("COLOR", color))
    code, _, err = _run(["edit", ROOT / "scenes" / "cornell.xml", "--paint", paint, "--res", "32x32", "--caches", "0",
                         "--exposure", exposure, "-o", tmp_path / "e"], capsys)
    assert code == 0, err
    whole = [ln for ln in _warnings(err) if "not reachable on any painted pixel" in ln]
    if warns:
        assert len(whole) == 1 and str(paint) in whole[0] and "asks for #ffffff" in whole[0], err
        nearest = re.search(r"nearest reachable colour, kept, is (#[0-9a-f]{6})", whole[0]).group(1)
        assert nearest != "#ffffff"
        assert not [ln for ln in _warnings(err) if "not reachable with kd + ks <= 1 on" in ln], err   # once, not per object
    else:
        assert whole == [], err
