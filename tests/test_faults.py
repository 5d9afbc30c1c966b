"""Faults a real machine has (issue #17): each leaves no partial output, says so in one line, and a re-run
goes on from what was kept.

- test01: Ctrl-C (SIGINT, with SIGINT inherited ignored, as in a background job) during
  ``matedit render --method reference``: exit 130, one line, the earlier -o target and its sidecars intact
  (nothing beside them), the completed passes kept; the re-run resumes from them. (SIGTERM: test03.)
- test02: a resumed render is the same image, bitwise, as an uninterrupted one (in-process).
- test03: SIGTERM during ``matedit edit --verify``: exit 143, OUTDIR not created, no staging folder left,
  the input scene's reference passes kept in the cache for the re-run.
- test04: Ctrl-C during ``matedit report``: exit 130, no index.html, the reference passes kept.
- test05: a full disk (a small tmpfs): exit 2, "no space left on DIR", the earlier output intact, no
  temporary file left.
- test06: two processes filling the same reference cache entry at once: one renders, the other waits and
  reads it; one entry, no torn file.
- test07: a truncated or corrupted cache entry is detected by its hash, said so, rendered again.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from matedit.app.cli import main
from matedit.core.errors import UserError
from matedit.core.imageio import read_exr

from .conftest import ROOT, scene_xml

CORNELL = ROOT / "scenes" / "cornell.xml"
PAINT = [{"points": [[4, 12], [6, 20]], "radius": 3, "color": "#b02818"}]


def _env(cache: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MATEDIT_CACHE=str(cache))
    env.pop("MATEDIT_DEBUG", None)
    return env


def _ignore_sigint():                  # what a shell's background job (CI) gives its children
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _start(args, tmp_path: Path, cache: Path) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / f"log{len(list(tmp_path.glob('log*')))}.txt"
    proc = subprocess.Popen([sys.executable, "-m", "matedit.app.cli", *map(str, args)], cwd=ROOT, env=_env(cache),
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, preexec_fn=_ignore_sigint)
    return proc, log


def _wait_for(proc, what, timeout=90.0) -> None:
    """Poll until ``what()`` is true (the process must still be running)."""
    t0 = time.monotonic()
    while not what():
        assert proc.poll() is None, "the command ended before it could be interrupted"
        assert time.monotonic() - t0 < timeout, "the command never reached the point to interrupt"
        time.sleep(0.05)


def _stop(proc, sig, log: Path) -> tuple[int, str]:
    proc.send_signal(sig)
    rc = proc.wait(timeout=60)
    return rc, log.read_text()


def _last_line(text: str) -> str:
    return [ln for ln in text.replace("\r", "\n").splitlines() if ln.strip()][-1]


def _partials(cache: Path) -> list[Path]:
    return sorted(cache.glob("*.partial.npz")) if cache.is_dir() else []


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if ".tmp" in p.name or p.name.startswith("."))


@pytest.mark.slow
def test01_sigint_during_a_reference_render_keeps_the_earlier_output_then_the_rerun_resumes(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "out"
    out.mkdir()
    earlier = {name: os.urandom(64) for name in ("r.exr", "r.png", "r.json")}
    for name, data in earlier.items():
        (out / name).write_bytes(data)
    args = ["render", CORNELL, "--method", "reference", "--res", "24x24", "--spp", "480", "--overwrite",
            "-o", out / "r.exr"]
    proc, log = _start(args, tmp_path, cache)
    _wait_for(proc, lambda: _partials(cache))          # a pass is done and kept: the render is under way
    rc, text = _stop(proc, signal.SIGINT, log)
    assert rc == 130, text
    assert _last_line(text).startswith("matedit: interrupted (Ctrl-C); nothing was written"), text
    assert "Traceback" not in text and "internal error" not in text
    assert {p.name: p.read_bytes() for p in out.iterdir()} == earlier          # untouched, nothing beside them
    assert len(_partials(cache)) == 1
    proc, log = _start([*args, "--no-progress"], tmp_path, cache)
    assert proc.wait(timeout=120) == 0, log.read_text()
    text = log.read_text()
    kept = int(text.split("resuming from the ")[1].split(" of 30 passes")[0])
    assert kept >= 1, text
    assert sorted(p.name for p in out.iterdir()) == ["r.exr", "r.json", "r.png"]
    assert json.loads((out / "r.json").read_text())["spp"] == 480
    assert np.isfinite(read_exr(out / "r.exr")).all() and _partials(cache) == [] and _leftovers(tmp_path) == []


def test02_a_resumed_render_is_the_uninterrupted_image_bitwise(tmp_path, monkeypatch):
    import reference
    from reference import cache, render
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene_path = tmp_path / "scene.xml"
    scene_path.write_text(scene_xml(width=16, height=16))
    scene = reference.load_scene(scene_path)
    settings = render.ReferenceSettings(spp=12, pass_spp=2, seed=3)
    stages = ["direct", "indirect1", "indirect", "full"]
    whole = render.render_reference_stages(scene, stages, settings, progress=False)

    real = render.render_pass

    def interrupted(scene, plan, index, spp, seed):
        if index == 4:
            raise KeyboardInterrupt          # as Ctrl-C would arrive, after passes 0..3
        return real(scene, plan, index, spp, seed)

    checkpoint = cache.render_checkpoint(scene_path, stages, (16, 16), settings, reference.use_variant())
    monkeypatch.setattr(render, "render_pass", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render.render_reference_stages(scene, stages, settings, progress=False, checkpoint=checkpoint)
    monkeypatch.setattr(render, "render_pass", real)
    assert checkpoint.load(stages, settings, render.pass_layout(settings)).passes == 4
    rendered = []
    monkeypatch.setattr(render, "render_pass", lambda *a: rendered.append(a[2]) or real(*a))
    resumed = render.render_reference_stages(scene, stages, settings, progress=False, checkpoint=checkpoint)
    assert rendered == [4, 5]                               # only the passes the first run did not finish
    for s in stages:
        assert resumed[s].image.tobytes() == whole[s].image.tobytes()
        assert resumed[s].half_a.tobytes() == whole[s].half_a.tobytes()
        assert resumed[s].half_b.tobytes() == whole[s].half_b.tobytes()
        assert resumed[s].noise_relmse == whole[s].noise_relmse and resumed[s].passes == 6
    # Another render (another seed) does not take these passes.
    other = render.ReferenceSettings(spp=12, pass_spp=2, seed=4)
    assert cache.render_checkpoint(scene_path, stages, (16, 16), other, reference.use_variant()).load(
        stages, other, render.pass_layout(other)) is None


@pytest.mark.slow
def test03_sigterm_during_edit_verify(tmp_path):
    cache, outdir = tmp_path / "cache", tmp_path / "edit"
    paint = tmp_path / "paint.json"
    paint.write_text(json.dumps(PAINT))
    proc, log = _start(["edit", CORNELL, "--paint", paint, "--res", "32x32", "--caches", "0", "--verify",
                        "--verify-spp", "960", "-o", outdir], tmp_path, cache)
    _wait_for(proc, lambda: _partials(cache), timeout=180)    # in the Mitsuba render of the input scene
    rc, text = _stop(proc, signal.SIGTERM, log)
    assert rc == 143, text
    assert _last_line(text).startswith("matedit: interrupted (SIGTERM)"), text
    assert not outdir.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert len(_partials(cache)) == 1                          # the re-run's verify goes on from these passes


@pytest.mark.slow
def test04_sigint_during_report(tmp_path):
    cache, outdir = tmp_path / "cache", tmp_path / "report"
    proc, log = _start(["report", CORNELL, "--res", "24x24", "--ref-spp", "960", "--stages", "direct",
                        "--no-speed", "--no-stability", "--no-edits", "-o", outdir], tmp_path, cache)
    _wait_for(proc, lambda: _partials(cache), timeout=180)
    rc, text = _stop(proc, signal.SIGINT, log)
    assert rc == 130, text
    assert _last_line(text).startswith("matedit: interrupted (Ctrl-C)"), text
    assert not (outdir / "index.html").exists() and len(_partials(cache)) == 1


@pytest.fixture
def small_disk(tmp_path):
    """A 512 KiB tmpfs (skipped where mounting is not permitted)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(disk)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {proc.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def test05_full_disk_fails_cleanly_and_keeps_the_earlier_output(small_disk, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    target = small_disk / "r.exr"
    base = ["render", str(CORNELL), "--method", "approx", "--stage", "direct", "--no-progress", "-o", str(target)]
    assert main([*base, "--res", "16x16"]) == 0
    capsys.readouterr()
    earlier = {p.name: p.read_bytes() for p in small_disk.iterdir()}
    free = os.statvfs(small_disk).f_bavail * os.statvfs(small_disk).f_frsize
    (small_disk / "filler").write_bytes(b"\0" * (free - 48 * 1024))     # 48 KiB left
    code = main([*base, "--res", "160x160", "--overwrite"])             # an EXR of ~300 KB
    err = capsys.readouterr().err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert f"no space left on {small_disk}" in lines[0] and "choose another -o" in lines[0], err
    assert {p.name: p.read_bytes() for p in small_disk.iterdir() if p.name != "filler"} == earlier
    assert _leftovers(small_disk) == []
    # The reference cache on that disk: the entry cannot be stored; neither of its files is left.
    from reference.cache import cached_reference
    monkeypatch.setenv("MATEDIT_CACHE", str(small_disk / "cache"))
    with pytest.warns(UserWarning, match="cannot keep a checkpoint"), \
            pytest.raises(UserError, match=f"no space left on {small_disk / 'cache'}"):
        cached_reference(CORNELL, "direct", res=(64, 64), spp=4, progress=False)
    assert [p.name for p in (small_disk / "cache").iterdir() if not p.name.endswith(".lock")] == []
    assert {p.name: p.read_bytes() for p in small_disk.iterdir() if p.name not in ("filler", "cache")} == earlier


_FILL = r"""
import sys, time
from reference.cache import cached_reference
t0 = time.time()
r = cached_reference(sys.argv[1], "direct", res=(24, 24), spp=64, progress=True)
print("DONE", t0, time.time(), r.image.sum(), flush=True)
"""


def test06_two_processes_fill_one_entry_once(tmp_path):
    cache = tmp_path / "cache"
    scene = tmp_path / "scene.xml"
    scene.write_text(scene_xml(width=24, height=24))
    procs = [subprocess.Popen([sys.executable, "-c", _FILL, str(scene)], cwd=ROOT, env=_env(cache),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=180) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    rendered = [err.count("reference cache: rendered") for _, err in outs]
    assert sorted(rendered) == [0, 1], outs                    # one process rendered, the other read its entry
    sums = [float(out.split()[-1]) for out, _ in outs]
    assert sums[0] == sums[1]
    names = sorted(p.name for p in cache.iterdir())
    assert len([n for n in names if n.endswith(".json")]) == 4 and len([n for n in names if n.endswith(".npz")]) == 4
    assert not [n for n in names if ".tmp" in n or n.endswith((".lock", ".partial.npz"))], names
    for meta in cache.glob("*.json"):                          # no torn file: every npz matches its hash
        m = json.loads(meta.read_text())
        data = (cache / f"{meta.stem}.npz").read_bytes()
        assert hashlib.sha256(data).hexdigest() == m["npz_sha256"]


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test07_a_corrupted_entry_is_found_said_and_rendered_again(damage, tmp_path, monkeypatch):
    from reference import cache
    monkeypatch.setenv("MATEDIT_CACHE", str(tmp_path / "cache"))
    scene = tmp_path / "scene.xml"
    scene.write_text(scene_xml(width=16, height=16))
    first = cache.cached_reference(scene, "direct", res=(16, 16), spp=4, progress=False)
    meta = json.loads(next((tmp_path / "cache").glob("*.json")).read_text())
    key = cache.cache_key(cache._key_inputs(meta["inputs"]["scene_hash"], "direct", (16, 16),
                                            cache.ReferenceSettings(spp=4), meta["inputs"]["variant"]))
    npz = tmp_path / "cache" / f"{key}.npz"
    data = bytearray(npz.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 2] ^= 0x01                           # one bit: np.load alone may not notice it
    npz.write_bytes(bytes(data))
    calls = []
    real = cache.render_reference_stages
    monkeypatch.setattr(cache, "render_reference_stages", lambda *a, **k: calls.append(1) or real(*a, **k))
    with pytest.warns(UserWarning, match=f"cached reference {key} is corrupted \\(hash mismatch\\); rendering it again"):
        again = cache.cached_reference(scene, "direct", res=(16, 16), spp=4, progress=False)
    assert calls == [1]
    assert again.image.tobytes() == first.image.tobytes()      # rendered again: the same seed, the same image
    assert cache.cached_reference(scene, "direct", res=(16, 16), spp=4, progress=False) is not None
    assert calls == [1]                                        # the replaced entry is whole again: a hit


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
def test08_a_corrupted_report_section_is_said_and_computed_again(damage, tmp_path):
    """The report's section cache checks each image file against the SHA-256 stored with the section: a
    damaged file is said and the section computed again (never shown wrong); an intact one is re-used."""
    from matedit.app.report.cache import SectionCache

    calls = []

    def compute(sink):
        calls.append(1)
        img = np.linspace(0.0, 1.0, 8 * 8 * 3, dtype=np.float32).reshape(8, 8, 3)
        return {"image": sink.radiance("approx", img)}

    inputs = {"section": "fault-test", "damage": damage}
    first = SectionCache(tmp_path, recompute=False, progress=False, exposure=1.0).get_or_compute("t", inputs, compute)
    again = SectionCache(tmp_path, recompute=False, progress=False, exposure=1.0).get_or_compute("t", inputs, compute)
    assert len(calls) == 1 and again["image"] == first["image"]            # intact: re-used
    files = [tmp_path / f for f in first["_files"]]
    assert files and all(f.is_file() for f in files)
    victim = files[0]
    blob = victim.read_bytes()
    if damage == "truncate":
        victim.write_bytes(blob[: len(blob) // 2])
    elif damage == "flip":
        victim.write_bytes(blob[:10] + bytes([blob[10] ^ 0x01]) + blob[11:])
    else:
        victim.unlink()
    with pytest.warns(UserWarning, match="corrupted"):
        SectionCache(tmp_path, recompute=False, progress=False, exposure=1.0).get_or_compute("t", inputs, compute)
    assert len(calls) == 2 and victim.read_bytes() == blob                 # computed again, the same bytes
