"""Image and sidecar I/O (matedit.core.imageio) and provenance (matedit.core.provenance).

What must hold: EXR round trips are bit-exact float32, PNG previews are the display transform to within
8-bit rounding, every write is atomic (no temporary file left, nothing clobbered), and bad paths are user
errors naming the path and the fix.
"""
from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from matedit.core import color, imageio
from matedit.core.errors import UserError
from matedit.core.provenance import git_state, provenance

RNG = np.random.default_rng(0)


def _entries(folder):
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------------------------------------------
# EXR
# --------------------------------------------------------------------------------------------------------

def test01_exr_round_trip_bit_exact_with_extra_channels(tmp_path):
    rgb = (RNG.standard_normal((9, 13, 3)) * 100).astype(np.float32)   # negative, large, tiny: all exact
    rgb[0, 0] = [np.finfo(np.float32).tiny, -0.0, 1e30]
    extras = {
        "coverage": RNG.random((9, 13)).astype(np.float32),
        "noise": RNG.random((9, 13, 3)).astype(np.float32),
        "object_id": np.arange(9 * 13, dtype=np.uint32).reshape(9, 13),
    }
    path = tmp_path / "img.exr"
    assert imageio.write_exr(path, rgb[:, ::-1], channels=extras) == path   # non-contiguous input
    assert _entries(tmp_path) == ["img.exr"]
    back = imageio.read_exr(path)
    assert back.dtype == np.float32 and back.shape == (9, 13, 3)
    assert np.array_equal(back.view(np.uint32), rgb[:, ::-1].view(np.uint32))   # bit-exact, -0.0 included
    chans = imageio.read_exr_channels(path)
    assert sorted(chans) == ["RGB", "coverage", "noise", "object_id"]
    for name, arr in extras.items():
        assert chans[name].dtype == arr.dtype and np.array_equal(chans[name], arr), name


def test02_exr_refuses_nan_and_bad_shapes(tmp_path):
    rgb = np.zeros((4, 4, 3), np.float32)
    bad = rgb.copy()
    bad[1, 1, 1] = np.nan
    with pytest.raises(ValueError, match="NaN/Inf"):
        imageio.write_exr(tmp_path / "a.exr", bad)
    with pytest.raises(ValueError, match="NaN/Inf"):
        imageio.write_exr(tmp_path / "a.exr", rgb, channels={"noise": np.full((4, 4), np.inf)})
    with pytest.raises(ValueError, match="4x4"):
        imageio.write_exr(tmp_path / "a.exr", rgb, channels={"coverage": np.zeros((4, 5))})
    with pytest.raises(ValueError, match="reserved"):
        imageio.write_exr(tmp_path / "a.exr", rgb, channels={"R": np.zeros((4, 4))})
    with pytest.raises(ValueError, match="HxWx3"):
        imageio.write_exr(tmp_path / "a.exr", np.zeros((4, 4)))
    assert _entries(tmp_path) == []


def test03_exr_reads_rgba_and_drops_alpha(tmp_path):
    import OpenEXR

    rgba = RNG.random((5, 6, 4)).astype(np.float32)
    path = str(tmp_path / "rgba.exr")
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGBA": rgba}).write(path)
    assert np.array_equal(imageio.read_exr(path), rgba[..., :3])


def test04_exr_missing_or_corrupt_is_user_error(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        imageio.read_exr(tmp_path / "missing.exr")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an exr" * 20)
    with pytest.raises(UserError, match="not a readable EXR"):
        imageio.read_exr(junk)
    good = tmp_path / "good.exr"
    imageio.write_exr(good, np.ones((16, 16, 3), np.float32))
    cut = tmp_path / "cut.exr"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(UserError, match=re.escape(str(cut))):
        imageio.read_exr(cut)


# --------------------------------------------------------------------------------------------------------
# PNG
# --------------------------------------------------------------------------------------------------------

def test05_png_round_trip_within_quantisation(tmp_path):
    radiance = (RNG.random((11, 7, 3)) * 1.5).astype(np.float32)   # some above the clip point
    imageio.write_png(tmp_path / "p.png", radiance, exposure=1.0)
    back = imageio.read_png(tmp_path / "p.png")
    assert back.shape == (11, 7, 3) and back.dtype == np.float32
    err = np.max(np.abs(back - color.display(radiance)))
    assert err <= 0.5 / 255 + 1e-6                              # rounding; measured 0.00196 (= 0.5/255)
    # Exposure is the display transform's.
    imageio.write_png(tmp_path / "q.png", radiance, exposure=0.5)
    assert np.max(np.abs(imageio.read_png(tmp_path / "q.png") - color.display(radiance, exposure=0.5))) \
        <= 0.5 / 255 + 1e-6


def test06_png_alpha_grey_and_16bit(tmp_path):
    from PIL import Image

    rgba = RNG.integers(0, 256, (6, 5, 4), dtype=np.uint8)
    imageio.write_png_uint8(tmp_path / "paint.png", rgba)
    back = imageio.read_png(tmp_path / "paint.png")
    assert back.shape == (6, 5, 4)
    assert np.array_equal(np.rint(back * 255).astype(np.uint8), rgba)    # alpha kept, exact
    grey = RNG.integers(0, 256, (6, 5), dtype=np.uint8)
    imageio.write_png_uint8(tmp_path / "grey.png", grey)
    g = imageio.read_png(tmp_path / "grey.png")
    assert g.shape == (6, 5, 3) and np.array_equal(np.rint(g[..., 1] * 255).astype(np.uint8), grey)
    g16 = np.array([[0, 65535, 32768]], dtype=np.uint16)
    Image.fromarray(g16).save(tmp_path / "g16.png")
    np.testing.assert_allclose(imageio.read_png(tmp_path / "g16.png")[0, :, 0], [0, 1, 32768 / 65535],
                               atol=1e-7)
    with pytest.raises(ValueError, match="uint8"):
        imageio.write_png_uint8(tmp_path / "f.png", rgba.astype(np.float32))


def test07_png_missing_or_corrupt_is_user_error(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        imageio.read_png(tmp_path / "nope.png")
    (tmp_path / "bad.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(UserError, match="not a readable image"):
        imageio.read_png(tmp_path / "bad.png")


# --------------------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------------------

def test08_atomic_write_renames_on_success_keeps_suffix_and_umask(tmp_path):
    target = tmp_path / "out.exr"
    with imageio.atomic_write(target) as tmp:
        assert isinstance(tmp, str) and tmp.endswith(".exr") and os.path.dirname(tmp) == str(tmp_path)
        assert not target.exists()
        with open(tmp, "w") as f:
            f.write("done")
    assert target.read_text() == "done" and _entries(tmp_path) == ["out.exr"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask     # not mkstemp's 0600


def test09_atomic_write_failure_leaves_nothing_and_keeps_old_file(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError, match="boom"):
        with imageio.atomic_write(target) as tmp:
            with open(tmp, "w") as f:
                f.write("partial")
            raise RuntimeError("boom")
    assert _entries(tmp_path) == []
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with imageio.atomic_write(target) as tmp:
            raise RuntimeError("boom")
    assert target.read_text() == "old" and _entries(tmp_path) == ["out.json"]


def test10_overwrite_false_does_not_clobber(tmp_path):
    target = tmp_path / "after.exr"
    target.write_text("precious")
    with pytest.raises(UserError, match="already exists.*--overwrite"):
        imageio.write_exr(target, np.zeros((2, 2, 3), np.float32), overwrite=False)
    assert target.read_text() == "precious" and _entries(tmp_path) == ["after.exr"]
    # A file that appears while we write (another process) is not clobbered either.
    late = tmp_path / "late.json"
    with pytest.raises(UserError, match="already exists"):
        with imageio.atomic_write(late, overwrite=False) as tmp:
            late.write_text("theirs")
            with open(tmp, "w") as f:
                f.write("ours")
    assert late.read_text() == "theirs" and sorted(_entries(tmp_path)) == ["after.exr", "late.json"]
    imageio.write_json(tmp_path / "new.json", {"a": 1}, overwrite=False)      # fine when absent


def test11_bad_folders_are_user_errors(tmp_path):
    with pytest.raises(UserError) as exc:
        imageio.write_png(tmp_path / "no" / "such" / "dir" / "a.png", np.zeros((2, 2, 3)))
    assert "does not exist" in str(exc.value) and "mkdir -p" in str(exc.value)
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file, not a folder"):
        imageio.write_json(tmp_path / "file" / "a.json", {})
    with pytest.raises(UserError, match="is a folder"):
        imageio.write_json(tmp_path, {})


def test12_unwritable_folder_is_user_error(tmp_path, monkeypatch):
    # As root, permissions do not stop writes, so simulate the OS refusing (EACCES) as well.
    real_open = os.open

    def refuse(path, *args, **kwargs):
        if str(path).startswith(str(tmp_path)):
            raise PermissionError(13, "Permission denied", str(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", refuse)
    with pytest.raises(UserError) as exc:
        imageio.write_exr(tmp_path / "a.exr", np.zeros((2, 2, 3), np.float32))
    msg = str(exc.value)
    assert str(tmp_path / "a.exr") in msg and "Permission denied" in msg and "Fix:" in msg


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root ignores folder permissions")
def test13_unwritable_folder_real_permissions(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(UserError, match="cannot write"):
            imageio.write_json(ro / "a.json", {})
    finally:
        ro.chmod(0o755)


# --------------------------------------------------------------------------------------------------------
# JSON sidecars and provenance
# --------------------------------------------------------------------------------------------------------

def test14_sidecar_json_numpy_safe_nan_rejected(tmp_path):
    from dataclasses import dataclass

    @dataclass
    class Settings:
        spp: int = 16
        res: tuple = (32, 24)

    image = tmp_path / "before.exr"
    side = imageio.sidecar_path(image)
    assert side == tmp_path / "before.json"
    obj = {"spp": np.int64(16), "relmse": np.float32(0.25), "ok": np.bool_(True), "map": np.eye(2),
           "settings": Settings(), "path": image, 3: "int key"}
    imageio.write_json(side, obj)
    back = json.loads(side.read_text())
    assert back == {"spp": 16, "relmse": 0.25, "ok": True, "map": [[1.0, 0.0], [0.0, 1.0]],
                    "settings": {"spp": 16, "res": [32, 24]}, "path": str(image), "3": "int key"}
    with pytest.raises(ValueError, match=r"\$\.timings\[1\]"):
        imageio.write_json(tmp_path / "bad.json", {"timings": [1.0, np.float64("nan")]})
    with pytest.raises(ValueError, match="no JSON form"):
        imageio.write_json(tmp_path / "bad.json", {"x": object()})
    assert sorted(_entries(tmp_path)) == ["before.json"]


def test15_read_json_errors_name_the_line(tmp_path):
    p = tmp_path / "strokes.json"
    p.write_text('[\n {"points": [[1, 2]],\n "radius": }\n]')
    with pytest.raises(UserError, match=re.escape(f"{p}:3")):
        imageio.read_json(p)
    with pytest.raises(UserError, match="no such file"):
        imageio.read_json(tmp_path / "missing.json")


def test16_provenance_fields():
    prov = provenance("llvm_ad_rgb")
    assert prov["variant"] == "llvm_ad_rgb"
    commit, dirty = git_state()
    assert prov["git_commit"] == commit
    assert commit == "unknown" or re.fullmatch(r"[0-9a-f]{40}", commit)
    assert dirty in (True, False, None) and (dirty is None) == (commit == "unknown")
    for key in ("matedit_version", "mitsuba_version", "drjit_version", "device", "hostname"):
        assert isinstance(prov[key], str) and prov[key], key
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", prov["timestamp"])
    assert isinstance(prov["threads"], int) and prov["threads"] >= 1
    assert "core" in prov["device"]                 # CPU variant: model and core count
    json.dumps(prov, allow_nan=False)               # sidecar-ready as is
    assert git_state.cache_info().currsize == 1     # the git lookup runs once per process


def test_all_or_none_removes_every_file_of_a_failed_group(tmp_path):
    """A command that fails half-way through its outputs leaves none of them."""
    from matedit.core.imageio import all_or_none, write_exr, write_json
    img = np.ones((4, 4, 3), dtype=np.float32)
    with pytest.raises(ValueError):
        with all_or_none() as keep:
            keep(write_exr(tmp_path / "a.exr", img))
            keep(write_json(tmp_path / "a.json", {"x": 1}))
            write_exr(tmp_path / "b.exr", img * np.nan)  # refused: NaN never reaches an output
    assert sorted(p.name for p in tmp_path.iterdir()) == []
