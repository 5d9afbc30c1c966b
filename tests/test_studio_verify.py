"""Verify while painting: the Mitsuba render streamed pass by pass (matedit.app.studio.verify, verify_worker).

- test01: ``render_reference_stages(on_pass=...)``: one call per pass with the running estimate (the mean of
  the passes so far, recomputed here from single-pass renders), the last equal to the result; returning
  False stops early (after the second pass when asked at the first) and the result holds the spp rendered;
  ``passes=growing_passes(...)`` renders those passes (each a render at its pass seed); bad passes refused.
- test02: a VerifyJob on scenes/cornell.xml (32x32) with a synthetic paint (hard and soft pixels, some
  pixels marked background): ``started``, frames with increasing spp, the last frame equal to an in-process
  ``render_reference`` at the same spp/seed/passes, its ΔE2000 map equal to an independent computation in
  the painted surface pixels and 0 elsewhere, finite; ``done`` with the median; ``stale`` follows the flag;
  the process is gone and its files removed.
- test03: ``cancel()`` mid-render: ``cancelled``, the process is gone (before SIGKILL was needed), no file left.
- test04: the worker killed with SIGKILL: ``failed``, the message names the signal and the fix.
- test05: a scene that is missing or does not load: ``failed`` with the UserError's where/problem/fix.
- test06: the parent process dies without a word: the worker ends by itself and removes its files.
- test07: a real edit (EditSession at 32x32, one stroke, written with edit.scene_writer): the stream's
  final image equals ``verify_edit``'s re-render at the same spp/seed (with ``first_pass_spp = pass_spp``: the
  CLI's passes), its ΔE map and medians too.
- test08: ``emit`` raising (the socket went) and the task running ``run()`` cancelled: the exception
  propagates and the worker is gone.
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

import reference
from approx.scene_data import INVALID_OBJECT
from edit.paint import paint_from_arrays, rasterize_strokes
from edit.scene_writer import write_edited_scene
from edit.session import EditSession
from edit.settings import EditSettings
from edit.verify import verify_edit
from matedit.app.studio.verify import RESTART_FIX, VerifyJob
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.metrics import delta_e2000
from reference.render import ReferenceSettings, growing_passes, pass_seed, render_reference_stages

ROOT = Path(__file__).resolve().parents[1]
CORNELL = ROOT / "scenes" / "cornell.xml"
RES = 32


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _synthetic_inputs(scene=CORNELL, res=RES):
    """A paint on cornell: a hard red block and a soft green block; two painted pixels off any surface."""
    h = w = res
    mask = np.zeros((h, w), bool)
    srgb = np.zeros((h, w, 3))
    weight = np.ones((h, w))
    mask[4:12, 4:14] = True
    srgb[4:12, 4:14] = (0.8, 0.1, 0.1)
    mask[18:26, 16:28] = True
    srgb[18:26, 16:28] = (0.1, 0.7, 0.2)
    weight[18:26, 16:28] = 0.5
    paint = paint_from_arrays(mask, srgb, weight=weight, exposure=1.0)
    rng = np.random.default_rng(0)
    before = rng.uniform(0.05, 0.6, (h, w, 3)).astype(np.float32)
    after = rng.uniform(0.05, 0.6, (h, w, 3)).astype(np.float32)
    ids = np.zeros((h, w), np.uint32)
    ids[5, 5] = ids[20, 20] = INVALID_OBJECT
    return {"scene": scene, "paint": paint, "before": before, "after": after, "version": 7, "res": (w, h),
            "exposure": 1.0, "object_ids": ids, "edited": [0]}


class _Collect:
    """An ``emit`` that keeps every message; ``on_frame(job, n)`` is called at the n-th frame."""

    def __init__(self, on_frame=None):
        self.messages: list[tuple[dict, dict | None]] = []
        self.on_frame = on_frame
        self.job = None

    async def __call__(self, header, arrays):
        self.messages.append((dict(header), None if arrays is None else {k: v.copy() for k, v in arrays.items()}))
        if header["type"] == "verify_frame" and self.on_frame is not None:
            self.on_frame(self.job, len(self.frames))

    @property
    def frames(self):
        return [(h, a) for h, a in self.messages if h["type"] == "verify_frame"]

    @property
    def statuses(self):
        return [h["status"] for h, _ in self.messages if h["type"] == "verify"]


def _run(job, collect):
    collect.job = job
    return asyncio.run(job.run(collect))


def test01_on_pass_running_estimate_and_stop(variant):
    scene = reference.load_scene(CORNELL, res=(16, 16))
    settings = ReferenceSettings(spp=16, pass_spp=4, seed=5)
    seen = []
    result = render_reference_stages(scene, ["full", "direct"], settings, progress=False,
                                     on_pass=lambda i, n, t, imgs: seen.append((i, n, t, imgs)))
    assert [(i, n, t) for i, n, t, _ in seen] == [(0, 4, 16), (1, 8, 16), (2, 12, 16), (3, 16, 16)]
    for stage in ("full", "direct"):
        assert np.array_equal(seen[-1][3][stage], result[stage].image)
    # Independently: each pass is the depth-split integrator at the pass's seed; the running mean of those.
    integrator = mi.load_dict({"type": "depthsplit", "max_depth": -1, "rr_depth": 5})
    passes = [np.array(integrator.render(scene, seed=pass_seed(5, i), spp=4), dtype=np.float64)[..., :3]
              for i in range(4)]
    for i, _, _, imgs in seen:
        assert np.allclose(imgs["full"], np.mean(passes[:i + 1], axis=0), rtol=1e-5, atol=1e-6)
        assert imgs["full"].dtype == np.float32 and np.isfinite(imgs["full"]).all()
    # Stop: asked at pass 1 -> 2 passes (8 spp); asked at pass 0 -> still 2 (both halves must exist); at 2 -> 3.
    for stop_at, n_passes in ((1, 2), (0, 2), (2, 3)):
        calls = []
        r = render_reference_stages(scene, ["full"], settings, progress=False,
                                    on_pass=lambda i, n, t, imgs: (calls.append(i), i < stop_at)[1])["full"]
        assert r.passes == n_passes and r.spp == 4 * n_passes and calls == list(range(n_passes))
        assert np.array_equal(r.image, seen[n_passes - 1][3]["full"])     # the running estimate at that pass
        assert np.isfinite(r.noise_relmse) and r.half_spp == (4 * ((n_passes + 1) // 2), 4 * (n_passes // 2))
    # Growing passes: 2, 2, 4, 4, 4 (16 spp) -- each pass the integrator at its own seed and size.
    layout = growing_passes(16, 2, 4)
    assert layout == [2, 2, 4, 4, 4] and growing_passes(16, 4, 4) == [4, 4, 4, 4]
    assert growing_passes(5, 4, 16) == [2, 2, 1]                      # capped at spp // 2: two passes at least
    seen = []
    r = render_reference_stages(scene, ["full"], settings, progress=False, passes=layout,
                                on_pass=lambda i, n, t, imgs: seen.append(n))["full"]
    assert seen == [2, 4, 8, 12, 16] and r.spp == 16 and r.half_spp == (10, 6)
    own = [np.array(integrator.render(scene, seed=pass_seed(5, i), spp=n), dtype=np.float64)[..., :3] * n
           for i, n in enumerate(layout)]
    assert np.allclose(r.image, np.sum(own, axis=0) / 16, rtol=1e-5, atol=1e-6)
    for bad in ([16], [8, 4], [8, 0, 8], [8.0, 8.0]):
        with pytest.raises(UserError, match="add up to spp=16"):
            render_reference_stages(scene, ["full"], settings, progress=False, passes=bad)


def test02_stream_matches_in_process_render(variant, tmp_path):
    inputs = _synthetic_inputs()
    workdir = tmp_path / "verify"
    collect = _Collect(on_frame=lambda job, n: setattr(job, "stale", n >= 1))
    job = VerifyJob(inputs, spp=24, seed=3, pass_spp=8, workdir=workdir, variant=variant)
    assert _run(job, collect) == "done"
    assert collect.statuses == ["started", "done"]
    started = collect.messages[0][0]
    assert started == {"type": "verify", "status": "started", "version": 7, "spp": 0, "target_spp": 24, "stale": False}
    frames = collect.frames
    assert [h["spp"] for h, _ in frames] == [4, 8, 16, 24]             # passes of 4, 4, 8, 8 spp
    assert [h["stale"] for h, _ in frames] == [False, True, True, True]     # set (by the server) after the first frame
    assert all(h["version"] == 7 and h["target_spp"] == 24 for h, _ in frames)
    # The final image is the in-process render at the same settings, exactly (same passes, same seeds).
    expected = render_reference_stages(reference.load_scene(CORNELL, res=(RES, RES)), ["full"],
                                       ReferenceSettings(spp=24, pass_spp=8, seed=3), progress=False,
                                       passes=growing_passes(24, 4, 8))["full"].image
    rgb = frames[-1][1]["rgb"]
    assert rgb.dtype == np.float32 and rgb.shape == (RES, RES, 3)
    assert np.array_equal(rgb, expected)
    # Earlier frames are noisier estimates of the same image (4 spp vs 24).
    assert 0 < np.mean(np.abs(frames[0][1]["rgb"] - rgb)) / np.mean(rgb) < 0.5   # measured 0.12
    # ΔE map: independently, display(rgb) against the paint colour (hard) / the paint over `before` (soft).
    paint = inputs["paint"]
    w = paint.weight[..., None]
    shown = np.where(w < 1, display(w * paint.target + (1 - w) * inputs["before"]), paint.srgb)
    scored = paint.mask & (inputs["object_ids"] != INVALID_OBJECT)
    for h, arrays in frames:
        de = arrays["delta_e"]
        assert de.dtype == np.float32 and de.shape == (RES, RES) and np.isfinite(de).all()
        assert np.isfinite(arrays["rgb"]).all()
        assert np.all(de[~scored] == 0) and scored.sum() == paint.mask.sum() - 2
        ref = delta_e2000(display(arrays["rgb"][scored]), shown[scored])
        assert np.allclose(de[scored], ref, atol=1e-4)
        assert de[scored].min() > 1.0              # the paint is far from cornell's walls: measured 9.6
    done = collect.messages[-1][0]
    m = done["metrics"]
    assert done["stale"] is True and done["spp"] == 24 and m["spp"] == 24 and m["passes"] == 4
    assert m["mitsuba_vs_paint_median"] == pytest.approx(float(np.median(frames[-1][1]["delta_e"][scored])), rel=1e-6)
    approx = delta_e2000(display(inputs["after"]), display(rgb))[inputs["object_ids"] != INVALID_OBJECT]
    assert m["approx_vs_mitsuba_median"] == pytest.approx(float(np.median(approx)), rel=1e-5)
    assert all(np.isfinite(v) for v in m.values() if isinstance(v, float))
    json.dumps(done, allow_nan=False)
    assert np.array_equal(job.image, rgb) and np.array_equal(job.delta_e, frames[-1][1]["delta_e"]) and job.metrics == m
    assert job.returncode == 0 and _gone(job.pid)
    assert list(workdir.iterdir()) == []          # the job's own folder in it removed


def test03_cancel_mid_render(variant, tmp_path):
    workdir = tmp_path / "verify"
    workdir.mkdir()
    collect = _Collect(on_frame=lambda job, n: job.cancel() if n == 1 else None)
    job = VerifyJob(_synthetic_inputs(), spp=1 << 16, seed=0, pass_spp=4, workdir=workdir, variant=variant)
    t0 = time.perf_counter()
    assert _run(job, collect) == "cancelled"
    assert collect.statuses == ["started", "cancelled"]
    assert len(collect.frames) == 1                # nothing after the cancel is sent
    assert collect.messages[-1][0]["spp"] == 4
    assert _gone(job.pid)
    # Ended by SIGTERM (the worker's own exit, 128 + 15), not by the SIGKILL that follows kill_after_s.
    assert job.returncode == 128 + signal.SIGTERM
    assert time.perf_counter() - t0 < 60          # 65536 spp would take hours
    assert list(workdir.iterdir()) == []          # the folder was given: kept, empty


def test04_killed_worker_is_failed(variant, tmp_path):
    collect = _Collect(on_frame=lambda job, n: os.kill(job.pid, signal.SIGKILL) if n == 1 else None)
    job = VerifyJob(_synthetic_inputs(), spp=1 << 16, seed=0, pass_spp=4, workdir=tmp_path / "v", variant=variant)
    assert _run(job, collect) == "failed"
    end = collect.messages[-1][0]
    assert end["status"] == "failed" and "SIGKILL" in end["message"] and RESTART_FIX in end["message"]
    assert end["fix"] == RESTART_FIX and end["spp"] == 4
    assert job.returncode == -signal.SIGKILL and _gone(job.pid)
    assert list((tmp_path / "v").iterdir()) == []


def test05_bad_scene_is_failed(variant, tmp_path):
    broken = tmp_path / "broken.xml"
    broken.write_text("<scene version='3.0.0'><shape type='nonsense'/>")
    for scene, words in ((tmp_path / "missing.xml", "does not exist"), (broken, "")):
        collect = _Collect()
        job = VerifyJob(_synthetic_inputs(scene=scene), spp=8, seed=0, workdir=tmp_path / "v", variant=variant)
        assert _run(job, collect) == "failed"
        end = collect.messages[-1][0]
        assert collect.statuses == ["started", "failed"] and not collect.frames
        assert scene.name in end["where"] and words in end["problem"] and end["fix"]
        assert end["message"].startswith(end["where"]) and job.returncode == 2


_ORPHAN = textwrap.dedent("""
    import asyncio, os, sys
    sys.path.insert(0, {root!r})
    from tests.test_studio_verify import _synthetic_inputs
    from matedit.app.studio.verify import VerifyJob
    from pathlib import Path

    async def emit(header, arrays):
        if header["type"] == "verify_frame":
            print(job.pid, flush=True)
            os._exit(0)                            # the server dies without a word

    job = VerifyJob(_synthetic_inputs(), spp=1 << 16, seed=0, pass_spp=4, workdir=Path({workdir!r}))
    asyncio.run(job.run(emit))
""")


def test06_worker_ends_with_its_parent(variant, tmp_path):
    workdir = tmp_path / "v"
    code = _ORPHAN.format(root=str(ROOT), workdir=str(workdir))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while not _gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(pid)
    assert list(workdir.iterdir()) == []          # its folder (made by the worker) removed with its files


@pytest.mark.filterwarnings("ignore:object .*the paint is not reachable")
def test07_real_edit_stream_equals_verify_edit(variant, tmp_path):
    session = EditSession(CORNELL, EditSettings(caches=0, map_size=16), res=(RES, RES))
    before = session.render()
    mask, srgb = rasterize_strokes([{"points": [[6, 14], [9, 20]], "radius": 2.5, "color": "#502818"}], RES, RES)
    paint = paint_from_arrays(mask, srgb)
    result = session.apply_paint(paint, mode="direct", refine=1)
    out = tmp_path / "edited"
    out.mkdir()
    write_edited_scene(session.description, {session.names[i]: m for i, m in session.maps.items()}, {}, out)
    ids = session.object_id_image()
    inputs = {"scene": out / "scene.xml", "paint": paint, "before": before, "after": result.after, "version": 1,
              "res": (RES, RES), "exposure": 1.0, "object_ids": ids, "edited": list(session.maps)}
    collect = _Collect()
    # The passes of matedit edit --verify (16 spp each).
    job = VerifyJob(inputs, spp=32, seed=2, first_pass_spp=16, workdir=tmp_path / "v", variant=variant)
    assert _run(job, collect) == "done"
    rgb, de = collect.frames[-1][1]["rgb"], collect.frames[-1][1]["delta_e"]
    image, metrics, maps = verify_edit(out / "scene.xml", paint, before, result.after, res=(RES, RES), spp=32, seed=2,
                                       coverage=(ids != INVALID_OBJECT).astype(np.float32))
    assert np.array_equal(rgb, image)
    assert np.allclose(de, maps["delta_e_paint"], atol=1e-4)
    m = collect.messages[-1][0]["metrics"]
    assert m["mitsuba_vs_paint_median"] == pytest.approx(metrics["painted"]["median"], rel=1e-5)
    assert m["approx_vs_mitsuba_median"] == pytest.approx(metrics["approx_vs_mitsuba"]["delta_e_median_image"],
                                                          rel=1e-5)


def test08_worker_never_outlives_run(variant, tmp_path):
    class Gone(Exception):
        pass

    async def failing(header, arrays):
        if header["type"] == "verify_frame":
            raise Gone
    job = VerifyJob(_synthetic_inputs(), spp=1 << 16, seed=0, pass_spp=4, workdir=tmp_path / "a", variant=variant)
    with pytest.raises(Gone):
        asyncio.run(job.run(failing))
    assert job.pid is not None and _gone(job.pid) and list((tmp_path / "a").iterdir()) == []

    async def cancel_task():
        job = VerifyJob(_synthetic_inputs(), spp=1 << 16, seed=0, pass_spp=4, workdir=tmp_path / "b",
                        variant=variant)
        first = asyncio.Event()

        async def emit(header, arrays):
            if header["type"] == "verify_frame":
                first.set()
        task = asyncio.create_task(job.run(emit))
        await first.wait()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return job
    job = asyncio.run(cancel_task())
    assert _gone(job.pid) and job.returncode == -signal.SIGKILL and list((tmp_path / "b").iterdir()) == []
