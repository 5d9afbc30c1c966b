"""Resource limits before allocation (matedit.core.limits): the memory there is (with the
``$MATEDIT_MEMORY_LIMIT`` override that makes these tests deterministic), the reference renders' estimate
against the peak resident memory a render really grows by, and a film or pass that would not fit refused
before any pass: exit 2, one message naming the setting and the value that fits, nothing written."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from matedit.app.cli import main
from matedit.core import limits
from matedit.core.errors import UserError

from .conftest import ROOT

CORNELL = ROOT / "scenes" / "cornell.xml"


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("matedit: error:") and "Traceback" not in err, err
    return lines[0]


def test01_memory_override_and_units(monkeypatch):
    monkeypatch.setenv(limits.MEMORY_ENV, "1.5G")
    assert limits.available_bytes() == 3 << 29
    monkeypatch.setenv(limits.MEMORY_ENV, "512MiB")
    assert limits.available_bytes() == 512 << 20
    monkeypatch.setenv(limits.MEMORY_ENV, "123456")
    assert limits.available_bytes() == 123456
    monkeypatch.setenv(limits.MEMORY_ENV, "lots")
    with pytest.raises(UserError, match="MATEDIT_MEMORY_LIMIT=lots"):
        limits.available_bytes()
    monkeypatch.delenv(limits.MEMORY_ENV)
    with open("/proc/meminfo") as f:
        total = int(next(ln for ln in f if ln.startswith("MemTotal:")).split()[1]) * 1024
    assert 0 < limits.available_bytes() <= total


def test02_reference_refusal_names_the_resolution_that_fits():
    need = limits.reference_bytes(4096, 4096, pass_spp=16, stages=4, method="depthsplit")
    available = int(need.total / limits.SAFETY / 3)                   # a third of what it needs
    with pytest.raises(UserError) as info:
        limits.check_reference(need, pass_spp=16, available=available)
    text = str(info.value)
    assert "--res 4096x4096" in text and "GiB" in text
    side = int(text.split("use --res ")[1].split("x")[0])
    room = int(limits.SAFETY * available)
    fits = limits.reference_bytes(side, side, pass_spp=16, stages=4, method="depthsplit")
    over = limits.reference_bytes(side + 1, side + 1, pass_spp=16, stages=4, method="depthsplit")
    assert fits.total <= room < over.total                          # the largest square that fits


def test03_pass_lanes_limit_names_the_pass_size():
    """16384^2 x 16 spp is exactly 2^32 lanes, one more than a kernel may have: the pass size that fits is 15."""
    need = limits.reference_bytes(16384, 16384, pass_spp=16, stages=1, method="depthsplit")
    with pytest.raises(UserError, match=r"pass size \(ReferenceSettings.pass_spp\) of 15 spp or less"):
        limits.check_reference(need, pass_spp=16, available=1 << 60)
    need = limits.reference_bytes(70000, 70000, pass_spp=1, stages=1, method="depthsplit")
    with pytest.raises(UserError, match=r"use --res 65535x65535 or less"):
        limits.check_reference(need, pass_spp=1, available=1 << 60)


@pytest.mark.parametrize("method", ["reference", "approx"])
def test04_cli_refuses_before_rendering_and_writes_nothing(method, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(limits.MEMORY_ENV, "200M")
    out = tmp_path / "big.exr"
    code = main(["render", str(CORNELL), "--method", method, "--stage", "direct", "--res", "1024x1024",
                 "--spp", "4", "--no-progress", "-o", str(out)])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and "--res 1024x1024" in line and "use --res " in line, line
    assert list(tmp_path.iterdir()) == []


_MEASURE = r"""
import json, sys
import reference
from reference.render import ReferenceSettings, check_memory, pass_layout, plan_passes, render_reference_stages
def peak():
    with open("/proc/self/status") as f:
        return next(int(ln.split()[1]) * 1024 for ln in f if ln.startswith("VmHWM"))
reference.use_variant()
stages = ["direct", "indirect1", "indirect", "full"]
w = int(sys.argv[1])
scene = reference.load_scene(%r, res=(w, w))
s = ReferenceSettings(spp=4, pass_spp=2)
need = check_memory(plan_passes(scene, stages, s), pass_layout(s), w, w)
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")                                      # reset the peak to the current resident size
before = peak()
render_reference_stages(scene, stages, s, progress=False)
print(json.dumps({"w": w, "growth": peak() - before, "estimate": need.total, "per_pixel": need.per_pixel}))
"""


def test05_reference_estimate_bounds_the_measured_peak():
    """The estimate against the peak resident memory a four-stage depth-split render grows by, at two film
    sizes (each in a fresh process): the per-pixel slope within 25 % of the measured one, and the total above
    the measured growth (the fixed allowance covers the compiled kernels)."""
    def measure(w):           # a fresh process each: Dr.Jit's allocator keeps what an earlier render freed
        proc = subprocess.run([sys.executable, "-c", _MEASURE % str(CORNELL), str(w)], cwd=ROOT,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout.strip().splitlines()[-1])

    small, large = measure(256), measure(512)
    slope = (large["growth"] - small["growth"]) / (512 ** 2 - 256 ** 2)
    assert abs(large["per_pixel"] / slope - 1) < 0.25              # measured: 680 vs 639 bytes per pixel
    assert small["growth"] <= small["estimate"] and large["growth"] <= large["estimate"]  # measured 53/112, 179/245 MB


def test06_cache_count_refused_through_the_cli_with_the_count_that_fits(tmp_path, monkeypatch, capsys):
    """The fast path's radiance caches (approx.budget's layout estimate) read the same available memory: with
    2 GiB, 200,000 caches are refused before the cold start, naming the count that fits."""
    from approx import budget
    monkeypatch.setenv(limits.MEMORY_ENV, "2G")
    assert budget.available_bytes() == 2 << 30
    code = main(["render", str(CORNELL), "--method", "approx", "--stage", "full", "--res", "32x32",
                 "--caches", "200000", "-o", str(tmp_path / "f.exr")])
    line = _one_error_line(capsys.readouterr().err)
    assert code == 2 and line.startswith("matedit: error: --caches 200000:"), line
    fit = int(line.split("use --caches ")[1].split(" ")[0])
    assert 100 <= fit < 200000 and list(tmp_path.iterdir()) == []
