"""The report's section cache: ``DIR/.cache/<key>.json``, the section's images in ``DIR/img/<key>/``.

Every section (one stage of one scene, one speed setting, one stability point, one edit) is stored under a
hash of its inputs: the scene's content hash (:func:`reference.scene.scene_hash`), the settings it uses,
the Mitsuba variant and version, and :func:`code_hash`, the code that computes it. A re-run recomputes only
what changed. Cached timings are those of the run that measured them (the report says when).
"""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

from matedit.core.imageio import json_safe, write_json, write_png, write_png_uint8
from matedit.core.metrics import error_map_image

from ..bench import log_progress

__all__ = ["ROOT", "code_hash", "ImageSink", "SectionCache"]

#: The checkout: the folder that holds approx/, reference/, edit/, matedit/ and scenes/.
ROOT = Path(__file__).resolve().parents[3]
#: The code a section's result depends on: every ``.py`` under these folders (recursively) ...
_HASHED_FOLDERS = ("approx", "reference", "edit", "matedit/core", "matedit/app/report")
#: ... and these application modules the sections call.
_HASHED_FILES = ("matedit/app/compare.py", "matedit/app/bench.py")
_CODE_HASH: str | None = None


def code_hash() -> str:
    """Hash of the code the sections' results depend on (:data:`_HASHED_FOLDERS`, :data:`_HASHED_FILES`),
    computed once per process."""
    global _CODE_HASH
    if _CODE_HASH is None:
        h = hashlib.sha256(b"matedit-report-sections")
        files = [p for d in _HASHED_FOLDERS for p in sorted((ROOT / d).rglob("*.py"))]
        files += [ROOT / f for f in _HASHED_FILES]
        for p in files:
            if p.is_file():
                h.update(p.relative_to(ROOT).as_posix().encode())
                h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()[:16]
    return _CODE_HASH


class ImageSink:
    """Writes a section's PNGs into ``DIR/img/<key>/`` and returns their paths relative to ``DIR``."""

    def __init__(self, out_dir: Path, key: str, exposure: float):
        self.key, self.exposure = key, exposure
        self.folder = out_dir / "img" / key
        self.files: list[str] = []

    def _path(self, name: str) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        return self.folder / f"{name}.png"

    def radiance(self, name: str, image) -> str:
        """Write linear radiance through the display transform."""
        write_png(self._path(name), np.nan_to_num(np.asarray(image, dtype=np.float32)), exposure=self.exposure)
        return self._rel(name)

    def uint8(self, name: str, image) -> str:
        """Write an 8-bit display image as it is."""
        write_png_uint8(self._path(name), image)
        return self._rel(name)

    def error(self, name: str, err, vmax: float) -> str:
        """An error map through :func:`matedit.core.metrics.error_map_image`."""
        return self.uint8(name, error_map_image(np.nan_to_num(err), vmax=vmax))

    def _rel(self, name: str) -> str:
        rel = f"img/{self.key}/{name}.png"
        self.files.append(rel)
        return rel


class SectionCache:
    """The results of a report's sections, keyed by a hash of their inputs (module docstring)."""

    def __init__(self, out_dir: Path, *, recompute: bool, progress: bool, exposure: float):
        self.out_dir, self.recompute, self.progress, self.exposure = out_dir, recompute, progress, exposure
        self.folder = out_dir / ".cache"
        self.hits = self.misses = 0

    @staticmethod
    def key(inputs: dict) -> str:
        """The cache key of a section's inputs (with the code hash, Mitsuba's version and variant)."""
        full = {**inputs, "code": code_hash(), "mitsuba": mi.__version__, "variant": mi.variant()}
        return hashlib.sha256(json.dumps(full, sort_keys=True, default=str).encode()).hexdigest()[:20]

    def get_or_compute(self, label: str, inputs: dict, compute) -> dict:
        """The cached result of ``inputs`` or ``compute(sink)`` (stored); ``label`` is for progress lines."""
        key = self.key(inputs)
        path = self.folder / f"{key}.json"
        if not self.recompute and path.is_file():
            try:
                data = json.loads(path.read_text())
                if all((self.out_dir / f).is_file() for f in data.get("_files", [])):
                    self.hits += 1
                    log_progress(f"[report] {label}: cached", self.progress)
                    return data
            except (OSError, ValueError):
                pass
        t0 = time.perf_counter()
        log_progress(f"[report] {label} ...", self.progress)
        sink = ImageSink(self.out_dir, key, self.exposure)
        data = compute(sink)
        data = json_safe({**data, "_files": sink.files, "_computed_s": time.perf_counter() - t0,
                          "_computed_at": time.strftime("%Y-%m-%d %H:%M:%S"), "_key": key})
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json(path, data)
        self.misses += 1
        log_progress(f"[report] {label}: {data['_computed_s']:.1f} s", self.progress)
        return data
