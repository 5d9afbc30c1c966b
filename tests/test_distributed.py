"""Distributed runs on Dask (DESIGN.md section 10; matedit.core.cluster, reference.distributed).

A local cluster of 2 single-threaded worker processes (``processes=True``), as on a 2-core CI machine.

- test01: a reference render on the cluster equals the in-process render with the same seed and passes,
  bitwise (image, both halves, noise estimate), for a depth-split (surface) and a volpath (medium) scene;
  each worker's Dr.Jit pool has its one thread.
- test02: a worker killed mid-render (SIGKILL to its process): the render completes with every pass once
  and the image equals the undisturbed in-process one.
- test03: report sections as tasks, one failing mid-run: the re-run re-uses every section stored before and
  computes only the rest; a real report (stage ``direct``) on the cluster re-runs from its cache.
- test04: a scheduler address that does not answer: exit 2 with a clear message within the timeout, nothing
  written.
- test05: an interrupted client (SIGINT, i.e. Ctrl-C) cancels its submitted passes on the scheduler.
- test06: a worker with other code is refused, at connection and per task.
- test07: two clients missing the same reference-cache entry at once render it once (the claim).
- test08: the passes an interrupted in-process render kept are resumed on the cluster: only the rest are
  submitted, and the image is the uninterrupted one, bitwise.
"""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import drjit as dr
import numpy as np
import pytest

import reference
import reference.cache as ref_cache
from matedit.app import cli
from matedit.app.report import ReportSettings, build_report
from matedit.app.report.cache import SectionCache
from matedit.core import cluster as cluster_mod
from matedit.core.cluster import ClusterSettings, open_cluster
from matedit.core.errors import UserError
from reference.distributed import render_reference_stages_on
from reference.render import ReferenceSettings, render_reference_stages

from .conftest import SCENES

CORNELL = SCENES / "cornell.xml"
TRANSLUCENT = SCENES / "translucent.xml"
PASS_PREFIX = "matedit-reference-pass"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A local cluster of 2 single-threaded workers sharing a temporary reference cache with the client."""
    cache = tmp_path_factory.mktemp("refcache")
    old = os.environ.get("MATEDIT_CACHE")
    os.environ["MATEDIT_CACHE"] = str(cache)             # inherited by the worker processes
    try:
        with open_cluster(ClusterSettings(workers=2), progress=False) as c:
            yield c
    finally:
        if old is None:
            os.environ.pop("MATEDIT_CACHE", None)
        else:
            os.environ["MATEDIT_CACHE"] = old


def _in_process(scene_path, stages, settings, res):
    scene = reference.load_scene(scene_path, res=res)
    return render_reference_stages(scene, stages, settings, progress=False)


def _assert_same(a: dict, b: dict):
    for s in a:
        assert np.array_equal(a[s].image, b[s].image), s
        assert np.array_equal(a[s].half_a, b[s].half_a) and np.array_equal(a[s].half_b, b[s].half_b), s
        assert a[s].noise_relmse == b[s].noise_relmse and a[s].spp == b[s].spp and a[s].passes == b[s].passes, s


@pytest.mark.slow
def test01_cluster_equals_in_process(cluster):
    res = (32, 32)
    surface = ReferenceSettings(spp=16, pass_spp=2, seed=3)
    stages = ["direct", "indirect1", "indirect", "full"]
    a = _in_process(CORNELL, stages, surface, res)
    b = render_reference_stages_on(cluster, CORNELL, stages, surface, res=res, progress=False)
    _assert_same(a, b)
    assert b["full"].timings["cluster"]["tasks"] == 8 and b["full"].image.mean() > 0
    medium = ReferenceSettings(spp=8, pass_spp=2)
    _assert_same(_in_process(TRANSLUCENT, ["direct", "translucent"], medium, res),
                 render_reference_stages_on(cluster, TRANSLUCENT, ["direct", "translucent"], medium, res=res,
                                            progress=False))
    # Each worker process sized Dr.Jit's pool to its one Dask thread.
    assert set(cluster.client.run(lambda: dr.thread_count()).values()) == {1}


@pytest.mark.slow
def test02_worker_killed_mid_render(cluster):
    res, settings = (48, 48), ReferenceSettings(spp=48, pass_spp=2, seed=1)    # 24 passes
    expected = _in_process(CORNELL, ["full"], settings, res)
    out: dict = {}

    def run():
        try:
            out["r"] = render_reference_stages_on(cluster, CORNELL, ["full"], settings, res=res, progress=False)
        except BaseException as exc:  # reported below
            out["error"] = exc

    pids = cluster.client.run(os.getpid)
    thread = threading.Thread(target=run)
    thread.start()
    victim, seen = None, set()
    deadline = time.monotonic() + 120
    while victim is None and time.monotonic() < deadline and thread.is_alive():
        states = cluster.client.run_on_scheduler(
            lambda dask_scheduler: {str(k): ts.state for k, ts in dask_scheduler.tasks.items()
                                    if str(k).startswith(PASS_PREFIX)})
        seen |= set(states)
        # Finished: in memory, or merged and released already (the client frees each merged pass).
        done = sum(states.get(k, "memory") == "memory" for k in seen)
        busy = {a: ks for a, ks in cluster.client.processing().items() if any(str(k).startswith(PASS_PREFIX) for k in ks)}
        if done >= 2 and busy:
            victim = sorted(busy)[0]
            os.kill(pids[victim], signal.SIGKILL)            # the worker process ends mid-task
        time.sleep(0.05)
    thread.join(timeout=300)
    assert victim is not None, "the render ended before a worker could be killed"
    assert "error" not in out, out.get("error")
    r = out["r"]["full"]
    assert victim not in cluster.workers                    # it did die (its nanny started a new one)
    assert r.spp == 48 and r.passes == 24 and r.half_spp == (24, 24)   # every pass once
    _assert_same(expected, out["r"])
    cluster.client.wait_for_workers(2, timeout=180)   # a restarted worker starts slowly on a busy machine


@pytest.mark.slow
def test03_report_sections_resume(cluster, tmp_path):
    cluster.client.wait_for_workers(2, timeout=180)   # a restarted worker starts slowly on a busy machine
    out = tmp_path / "report"

    def items(fail: bool):
        def make(i):
            def compute(sink):
                if fail and i == 2:
                    time.sleep(3)                           # the others finish first
                    raise RuntimeError("section 2 crashed")
                return {"value": i, "image": sink.radiance("img", np.full((8, 8, 3), 0.1 * i, np.float32))}
            return (f"section {i}", {"section": "test", "i": i}, compute)
        return [make(i) for i in range(4)]

    first = SectionCache(out, recompute=False, progress=False, exposure=1.0)
    with pytest.raises(RuntimeError, match="section 2 crashed"):
        first.get_or_compute_many(items(fail=True))
    stored = sorted((out / ".cache").glob("*.json"))
    assert first.misses == len(stored) == 3                 # the finished sections were stored at once
    before = {p.name: p.read_text() for p in stored}
    again = SectionCache(out, recompute=False, progress=False, exposure=1.0)
    recs = again.get_or_compute_many(items(fail=False))
    assert (again.hits, again.misses) == (3, 1)
    assert [r["value"] for r in recs] == [0, 1, 2, 3]
    assert all((out / ".cache" / name).read_text() == text for name, text in before.items())   # re-used as is
    assert all((out / f).is_file() for r in recs for f in r["_files"])

    # A real report on the cluster: its stage section is computed on a worker, then re-used.
    settings = ReportSettings(res=(16, 16), ref_spp=4, stages=("direct",), speed=False, stability=False,
                              edits=False)
    build_report([CORNELL], tmp_path / "real", settings, progress=False)
    report = (tmp_path / "real" / "report.json").read_text()
    assert '"misses": 1' in report and (tmp_path / "real" / "index.html").is_file()
    build_report([CORNELL], tmp_path / "real", settings, progress=False)
    report = (tmp_path / "real" / "report.json").read_text()
    assert '"hits": 1' in report and '"misses": 0' in report


def test04_scheduler_not_answering(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    t0 = time.monotonic()
    rc = cli.main(["render", str(CORNELL), "--res", "16x16", "--spp", "4", "--scheduler", "tcp://127.0.0.1:9",
                   "--connect-timeout", "2", "-o", str(out / "x.exr"), "--no-progress"])
    elapsed = time.monotonic() - t0
    assert rc == 2
    assert "no Dask scheduler answered within 2 s" in capsys.readouterr().err
    assert elapsed < 20                                     # the 2 s timeout plus start-up
    assert not any(out.iterdir())


@pytest.mark.slow
def test05_interrupt_cancels_tasks(cluster):
    # 1024 one-sample passes of a 64x64 render: far more than the 3 s before the interrupt can finish, even
    # on a cluster already warm from the tests before (64 passes took under 4 s there).
    settings = ReferenceSettings(spp=1024, pass_spp=1, seed=7)
    # A shell's background job (CI's runner may be one) inherits SIGINT ignored: install Python's handler,
    # as an interactive run has it, so the signal below is the user's Ctrl-C.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(3.0, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            render_reference_stages_on(cluster, CORNELL, ["full"], settings, res=(64, 64), progress=False)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)

    def ours(dask_scheduler):
        return [str(k) for k in dask_scheduler.tasks if str(k).startswith(PASS_PREFIX)]
    deadline = time.monotonic() + 20
    while cluster.client.run_on_scheduler(ours) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert cluster.client.run_on_scheduler(ours) == []      # the scheduler forgot every submitted pass


@pytest.mark.slow
def test06_version_mismatch_refused(cluster, monkeypatch):
    other = {**cluster.fingerprint, "source": "0123456789abcdef"}
    monkeypatch.setattr(cluster, "fingerprint", other)
    with pytest.raises(UserError, match="runs other code than this client: source"):
        cluster_mod._check_versions(cluster)                # at connection
    with pytest.raises(UserError, match="runs other code than this client"):
        cluster.submit(int, "1").result()                   # and per task


def test07_cache_claim_renders_once(tmp_path, monkeypatch):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    calls = []
    real = ref_cache.render_reference_stages

    def counting(*args, **kwargs):
        calls.append(1)
        time.sleep(0.5)                                     # the other client arrives while this one renders
        return real(*args, **kwargs)
    monkeypatch.setattr(ref_cache, "render_reference_stages", counting)
    results = []

    def client():
        results.append(ref_cache.cached_reference(CORNELL, "direct", res=(16, 16), spp=4, progress=False))
    threads = [threading.Thread(target=client) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(results) == 2
    assert np.array_equal(results[0].image, results[1].image)


@pytest.mark.slow
def test08_checkpoint_resumed_on_the_cluster(cluster, tmp_path, monkeypatch):
    from reference import render
    res, settings = (24, 24), ReferenceSettings(spp=12, pass_spp=2, seed=5)
    stages = ["direct", "indirect1", "indirect", "full"]
    whole = _in_process(CORNELL, stages, settings, res)
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))          # the client's checkpoint only
    checkpoint = ref_cache.render_checkpoint(CORNELL, stages, res, settings, reference.use_variant())
    real = render.render_pass
    monkeypatch.setattr(render, "render_pass", lambda scene, plan, index, spp, seed: (
        (_ for _ in ()).throw(KeyboardInterrupt) if index == 3 else real(scene, plan, index, spp, seed)))
    with pytest.raises(KeyboardInterrupt):
        render.render_reference_stages(reference.load_scene(CORNELL, res=res), stages, settings, progress=False,
                                       checkpoint=checkpoint)
    monkeypatch.setattr(render, "render_pass", real)
    resumed = render_reference_stages_on(cluster, CORNELL, stages, settings, res=res, progress=False,
                                         checkpoint=checkpoint)
    assert resumed["full"].timings["cluster"]["tasks"] == 3              # passes 3, 4, 5 of 6
    _assert_same(whole, resumed)
