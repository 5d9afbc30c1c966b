"""The memory budget (approx.budget): its layout matches the arrays the renderer really stores, its estimate
bounds the resident memory a cold start grows by, and a cache count or resolution that would not fit is
refused before anything is allocated (one message naming the setting and the value that fits; exit 2 in the
CLI, nothing written)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import drjit as dr
import mitsuba as mi
import pytest

import reference
from approx import budget
from approx.lumitexel import Lumitexels
from approx.paraboloid import paraboloid_grid
from approx.prc import PRCRenderer
from approx.scene_data import SceneData
from approx.settings import PRCSettings
from matedit.app.cli import main
from matedit.core.errors import UserError

from .conftest import ROOT

CORNELL = ROOT / "scenes" / "cornell.xml"


def _nbytes(a) -> int:
    """Bytes a (flat or nested) Dr.Jit array holds: its width times its components' sizes."""
    if dr.depth_v(a) > 1:
        return sum(_nbytes(a[i]) for i in range(len(a)))
    if dr.width(a) <= 1 or a.state != dr.VarState.Evaluated:
        return 0                       # a literal (dropped field), a scalar or a lazy expression: no storage
    return dr.width(a) * (1 if dr.type_v(a) == dr.VarType.Bool else 4)


def test01_layout_matches_the_stored_hit_records():
    """The per-cache bytes of the hit records are those of the arrays Lumitexels keeps (exact)."""
    scene = reference.load_scene(CORNELL, res=(32, 32))
    r = PRCRenderer(scene, prc=PRCSettings(caches=120))
    lum = r.lumitexels()
    rec, b = lum.records, lum.bounce_records
    fine = sum(_nbytes(getattr(rec.points, f)) for f in ("p", "n", "ng", "uv", "object_id", "valid", "kd", "ks", "alpha"))
    fine += _nbytes(rec.wo) + _nbytes(rec.normal) + _nbytes(rec.distance) + _nbytes(lum.footprint)
    fine += sum(_nbytes(e) + _nbytes(c) for e, c in lum.light_terms)
    bounce = sum(_nbytes(getattr(b.points, f)) for f in ("p", "n", "ng", "uv", "object_id", "valid", "kd", "ks", "alpha"))
    bounce += _nbytes(b.wo) + _nbytes(b.normal) + _nbytes(b.distance) + _nbytes(lum.bounce_footprint)
    per = budget.bytes_per_cache(r.prc, len(r.scene_data.lights))
    C = lum.n_caches
    assert fine == per["fine_records"] * C          # measured: equal (45 + 16 bytes per texel, one light)
    assert bounce == per["bounce_records"] * C      # measured: equal (109 bytes per texel)
    # The bounce pairs: at most k per valid record (the estimate counts k for every traced texel).
    assert lum.pairs.count <= lum.pairs.n_queries * r.prc.record_neighbours
    assert lum.pairs.n_queries <= C * paraboloid_grid(r.prc.bounce_size).traced_count


_MEASURE = r"""
import json, resource, sys
import reference
from approx import budget
from approx.prc import PRCRenderer
from approx.scene_data import SceneData
from approx.settings import PRCSettings
reference.use_variant()
res, caches = int(sys.argv[1]), int(sys.argv[2])
scene = reference.load_scene(sys.argv[3], res=(res, res))
r = PRCRenderer(scene, prc=PRCSettings(caches=caches))
# Placement and the first render's kernels compile here too; only the peak after load counts.
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
r.cold_start()
r.render("full")
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"growth": peak - before, "estimate": budget.estimate(r.scene_data, r.prc).total}))
"""


@pytest.mark.slow
def test02_estimate_bounds_the_measured_growth():
    """The estimate bounds the peak resident memory a cold start and first frame add (fresh process)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", _MEASURE, "128", "3000", str(CORNELL)], capture_output=True,
                         text=True, env=env, timeout=600, check=True)
    m = json.loads(out.stdout.strip().splitlines()[-1])
    ratio = m["growth"] / m["estimate"]
    assert 0.5 < ratio <= 1.0, m                   # measured 0.70 (0.59 of 0.84 GiB); 0.64 at 256^2, 4000 caches


def test03_check_refuses_what_does_not_fit_and_names_what_does():
    scene = reference.load_scene(CORNELL, res=(64, 64))
    r = PRCRenderer(scene, prc=PRCSettings(caches=200))
    big = PRCSettings(caches=50_000)
    est = budget.estimate(r.scene_data, big)
    available = int(est.total / budget.SAFETY / 2)                # half of what it needs
    with pytest.raises(UserError) as info:
        budget.check_memory(r.scene_data, big, available=available)
    assert info.value.where == "--caches 50000"
    fit = int(info.value.fix.split("--caches ")[1].split()[0])
    # The count it names fits, and one more would not (the largest that fits).
    room = int(budget.SAFETY * available)
    assert budget.estimate(r.scene_data, PRCSettings(caches=fit)).total <= room
    assert budget.estimate(r.scene_data, PRCSettings(caches=fit + 1)).total > room
    # Where even the pixels do not fit (with 1000 caches), it names the resolution: a quarter of the pixels.
    # (The scene is only parsed at 2048x2048: nothing of that size is allocated.)
    large = SceneData.from_scene(reference.load_scene(CORNELL, res=(2048, 2048)))
    few = budget.estimate(large, PRCSettings(caches=1000))
    available = int((few.fixed + 1000 * few.per_cache + few.samples * few.per_sample / 4) / budget.SAFETY)
    with pytest.raises(UserError) as info:
        budget.check_memory(large, big, available=available)
    assert info.value.where == "--res 2048x2048" and "with --caches 1000" in info.value.fix
    side = int(info.value.fix.split("--res ")[1].split("x")[0])
    # sqrt(1/4) of 2048, less the larger query block of 50,000 caches' set-up (a fixed term).
    assert 1000 <= side <= 1024                    # measured 1021
    fits = budget.estimate_bytes(PRCSettings(caches=1000), width=side, height=side, spp=4, n_lights=1,
                                 shadow_faces=6).total
    assert fits <= budget.SAFETY * available
    # A setting that fits passes and returns its estimate.
    assert budget.check_memory(r.scene_data, r.prc, available=1 << 40).caches == 200


def test04_cli_refuses_a_huge_cache_count_before_allocating(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    code = main(["render", str(CORNELL), "--method", "approx", "--stage", "full", "--res", "64x64",
                 "--caches", "1000000", "-o", str(out / "f.exr")])
    _, err = capsys.readouterr()
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("matedit: error: --caches 1000000:") and "Fix: use --caches" in lines[0]
    assert list(out.iterdir()) == []               # nothing written


def test05_available_bytes_is_positive_and_at_most_physical_memory():
    avail = budget.available_bytes()
    total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    assert 0 < avail <= total
