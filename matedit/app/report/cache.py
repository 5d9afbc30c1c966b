"""The report's section cache: ``DIR/.cache/<key>.json``, the section's images in ``DIR/img/<key>/``
(viewer scripts and EXRs, :class:`ImageSink`).

Every section (one stage of one scene, one speed setting, one stability point, one edit) is stored under a
hash of its inputs: the scene's content hash (:func:`reference.scene.scene_hash`), the settings it uses,
the Mitsuba variant and version, and :func:`code_hash`, the code that computes it. A re-run recomputes only
what changed. Cached timings are those of the run that measured them (the report says when).

**On a Dask cluster** (the active one of :func:`matedit.core.cluster.open_cluster`),
:meth:`SectionCache.get_or_compute_many` submits every missing section of a batch as one task: the worker
computes it into a private folder and returns its record and its image files as bytes; the client stores each
section (images, then its JSON) as soon as it finishes. The cache stays the source of truth: a run that
crashes or is interrupted keeps every section stored before, and the re-run computes only the others.

**Checked on read.** A section's JSON stores the SHA-256 of each of its image files
(:func:`matedit.core.imageio.file_sha256`); a read verifies them (:func:`~matedit.core.imageio.verify_sha256`),
so a truncated or altered file (a full disk, a bad copy of the folder) is said, and the section is computed
again rather than shown wrong. The JSON itself is written atomically; an unreadable one is a miss too.
"""
from __future__ import annotations

import base64
import hashlib
import json
import tempfile
import time
import warnings
import zlib
from pathlib import Path

import mitsuba as mi
import numpy as np

from matedit.core.cluster import active_cluster
from matedit.core.imageio import atomic_write, file_sha256, json_safe, verify_sha256, write_exr, write_json

from ..bench import log_progress

__all__ = ["ROOT", "hashed_files", "code_hash", "payload_js", "decode_payload", "ImageSink", "SectionCache", "compute_section"]

#: The checkout: the folder that holds approx/, reference/, edit/, matedit/ and scenes/.
ROOT = Path(__file__).resolve().parents[3]
#: The code a section's result depends on: every ``.py`` under these folders (recursively) ...
_HASHED_FOLDERS = ("approx", "reference", "edit", "matedit/core", "matedit/app/report")
#: ... and these application modules the sections call ...
_HASHED_FILES = ("matedit/app/compare.py", "matedit/app/bench.py")
#: ... but not the page's own modules: they render the page from the records (rewritten on every run) and
#: shape no cached result, so a change to the page or its viewer recomputes no section.
_PAGE_ONLY = ("matedit/app/report/html.py", "matedit/app/report/viewer.py")
_CODE_HASH: str | None = None


def hashed_files() -> list[Path]:
    """The files :func:`code_hash` reads: :data:`_HASHED_FOLDERS` and :data:`_HASHED_FILES`, less
    :data:`_PAGE_ONLY`."""
    files = [p for d in _HASHED_FOLDERS for p in sorted((ROOT / d).rglob("*.py"))
             if p.relative_to(ROOT).as_posix() not in _PAGE_ONLY]
    return [p for p in files + [ROOT / f for f in _HASHED_FILES] if p.is_file()]


def code_hash() -> str:
    """Hash of the code the sections' results depend on (:func:`hashed_files`), computed once per process."""
    global _CODE_HASH
    if _CODE_HASH is None:
        h = hashlib.sha256(b"matedit-report-sections")
        for p in hashed_files():
            h.update(p.relative_to(ROOT).as_posix().encode())
            h.update(p.read_bytes())
        _CODE_HASH = h.hexdigest()[:16]
    return _CODE_HASH


#: What a viewer script holds: linear radiance, an error map, an 8-bit display image.
KINDS = ("linear", "error", "srgb8")
#: Largest finite half float: larger values are clipped to it.
HALF_MAX = float(np.finfo(np.float16).max)


def payload_js(key: str, image, kind: str, *, exposure: float | None = None, vmax: float | None = None) -> str:
    """The viewer script that stores ``image`` as ``window.mateditData[key]``: the format of
    :mod:`matedit.app.report.viewer` (its docstring says why), decoded by its script.

    Parameters
    ----------
    key : str
        The script's own path relative to the report folder (the viewer asks for it by that name).
    image : array_like
        ``linear``: HxWx3 radiance; ``error``: HxW non-negative map; ``srgb8``: HxWx3 uint8 display image.
    kind : str
        One of ``linear``, ``error``, ``srgb8``.
    exposure : float, optional
        The exposure the section was computed at (``linear``: the viewer's starting exposure).
    vmax : float, optional
        The map's own colour-map maximum as the section chose it (``error``; recorded, not used for display).

    Raises
    ------
    ValueError
        A wrong shape or dtype, or NaN/Inf (none may reach an output).
    """
    if kind not in KINDS:
        raise ValueError(f"payload_js: kind must be one of {KINDS}, got {kind!r}")
    a = np.asarray(image)
    if kind == "srgb8":
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"payload_js: an srgb8 image must be HxWx3 uint8, got {a.shape} {a.dtype}")
        raw, enc = np.ascontiguousarray(np.moveaxis(a, 2, 0)).tobytes(), "u8"
    else:
        want = 3 if kind == "linear" else 2
        if a.ndim != want or (kind == "linear" and a.shape[2] != 3) or a.dtype.kind not in "fiu":
            raise ValueError(f"payload_js: a {kind} image must be {'HxWx3' if want == 3 else 'HxW'} numeric, "
                             f"got {a.shape} {a.dtype}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"payload_js: the {kind} image {key} has NaN/Inf values; refusing to write them")
        planes = a.reshape(a.shape[0], a.shape[1], -1).astype(np.float32)
        planes = np.clip(np.moveaxis(planes, 2, 0), -HALF_MAX, HALF_MAX).astype("<f2")
        b = np.ascontiguousarray(planes).reshape(-1).view(np.uint8).reshape(-1, 2)
        raw, enc = b[:, 0].tobytes() + b[:, 1].tobytes(), "f16"
    h, w = a.shape[:2]
    rec = {"w": int(w), "h": int(h), "c": 1 if a.ndim == 2 else 3, "kind": kind, "enc": enc,
           "exposure": None if exposure is None else float(exposure), "vmax": None if vmax is None else float(vmax),
           "z": base64.b64encode(zlib.compress(raw, 9)).decode("ascii")}
    return (f"(window.mateditData=window.mateditData||{{}})[{json.dumps(key)}]="
            f"{json.dumps(rec, separators=(',', ':'))};\n")


def decode_payload(text: str) -> tuple[dict, np.ndarray]:
    """The record and the image (HxW or HxWx3; float32 or uint8) of a :func:`payload_js` script: what the
    viewer decodes, for tests and tools."""
    rec = json.loads(text[text.index("]=") + 2:].rstrip().rstrip(";"))
    raw = np.frombuffer(zlib.decompress(base64.b64decode(rec["z"])), dtype=np.uint8)
    h, w, c = rec["h"], rec["w"], rec["c"]
    if rec["enc"] == "u8":
        planes = raw.reshape(c, h, w)
    else:
        n = h * w * c
        planes = (raw[:n].astype(np.uint16) | (raw[n:].astype(np.uint16) << 8)).view("<f2").astype(np.float32)
        planes = planes.reshape(c, h, w)
    return rec, (planes[0] if c == 1 else np.moveaxis(planes, 0, 2))


class ImageSink:
    """Writes a section's images into ``DIR/img/<key>/`` and returns their paths relative to ``DIR``.

    Each image is a viewer script ``<name>.js`` (:func:`payload_js`: half-float
    linear data, or 8 bits for a display image), the path returned; a radiance image also gets
    ``<name>.exr`` (float32, :func:`matedit.core.imageio.write_exr`) beside it, linked under its view. The
    display transform and the error maps' colour map are applied by the page (:mod:`.viewer`), so the
    reader can change the exposure and the error scale."""

    def __init__(self, out_dir: Path, key: str, exposure: float):
        self.key, self.exposure = key, exposure
        self.folder = out_dir / "img" / key
        self.files: list[str] = []

    def _path(self, name: str, suffix: str) -> Path:
        self.folder.mkdir(parents=True, exist_ok=True)
        return self.folder / f"{name}{suffix}"

    def _payload(self, name: str, image, kind: str, **meta) -> str:
        rel = self._rel(name, ".js")
        with atomic_write(self._path(name, ".js")) as tmp:
            Path(tmp).write_text(payload_js(rel, image, kind, **meta), encoding="ascii")
        return rel

    def radiance(self, name: str, image) -> str:
        """Linear radiance (HxWx3): ``<name>.exr`` and the viewer's ``<name>.js`` (returned)."""
        a = np.nan_to_num(np.asarray(image, dtype=np.float32))
        write_exr(self._path(name, ".exr"), a)
        self._rel(name, ".exr")
        return self._payload(name, a, "linear", exposure=self.exposure)

    def uint8(self, name: str, image) -> str:
        """An 8-bit display image (HxWx3 uint8), shown as it is (exposure does not apply)."""
        return self._payload(name, np.asarray(image), "srgb8")

    def error(self, name: str, err, vmax: float) -> str:
        """An HxW error map; ``vmax`` is its own colour-map maximum (recorded; the page colour-maps it with
        the colour map of :func:`matedit.core.metrics.error_map_image` against its group's shared scale)."""
        return self._payload(name, np.nan_to_num(np.asarray(err, dtype=np.float32)), "error", vmax=vmax)

    def _rel(self, name: str, suffix: str) -> str:
        rel = f"img/{self.key}/{name}{suffix}"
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
        hit = self._read(key, label)
        if hit is not None:
            return hit
        t0 = time.perf_counter()
        log_progress(f"[report] {label} ...", self.progress)
        sink = ImageSink(self.out_dir, key, self.exposure)
        data = compute(sink)
        return self._store(key, label, data, sink.files, time.perf_counter() - t0)

    def get_or_compute_many(self, items) -> list[dict]:
        """:meth:`get_or_compute` of each ``(label, inputs, compute)`` of ``items``, results in their order.

        In-process, one after the other. On the active cluster, the misses run as tasks at once (module
        docstring), each stored when it finishes; ``compute`` and what it refers to are pickled to the
        worker (it must not hold a loaded scene or renderer: build those on first use)."""
        cluster = active_cluster()
        if cluster is None:
            return [self.get_or_compute(*item) for item in items]
        out: list = [None] * len(items)
        missing = []
        for i, (label, inputs, compute) in enumerate(items):
            key = self.key(inputs)
            out[i] = self._read(key, label)
            if out[i] is None:
                missing.append((i, label, key, compute))
        if not missing:
            return out
        log_progress(f"[report] {len(missing)} section(s) to compute on {cluster.describe()}", self.progress)
        futures = [cluster.submit(compute_section, compute, key, self.exposure) for _, _, key, compute in missing]
        for j, (data, files, seconds) in cluster.as_completed(futures, label="report sections",
                                                               progress=self.progress):
            i, label, key, _ = missing[j]
            for rel, blob in files.items():
                path = self.out_dir / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_write(path) as tmp:
                    Path(tmp).write_bytes(blob)
            out[i] = self._store(key, label, data, list(files), seconds)
        return out

    def has(self, inputs: dict) -> bool:
        """Whether the section of ``inputs`` is stored (and would be re-used)."""
        path = self.folder / f"{self.key(inputs)}.json"
        return not self.recompute and path.is_file()

    def _read(self, key: str, label: str) -> dict | None:
        path = self.folder / f"{key}.json"
        if not self.recompute and path.is_file():
            try:
                data = json.loads(path.read_text())
            except (OSError, ValueError) as exc:
                warnings.warn(f"report section {label}: the cached section {path.name} is unreadable ({exc}); "
                          "computing it again")
                return None
            sums = data.get("_sha256") or {}
            for f in data.get("_files", []):
                reason = verify_sha256(self.out_dir / f, sums.get(f))
                if reason is not None:
                    warnings.warn(f"report section {label}: the cached section's file {f} is corrupted ({reason}); "
                                  "computing it again")
                    return None
            self.hits += 1
            log_progress(f"[report] {label}: cached", self.progress)
            return data
        return None

    def _store(self, key: str, label: str, data: dict, files: list, seconds: float) -> dict:
        sums = {f: file_sha256(self.out_dir / f) for f in files}
        data = json_safe({**data, "_files": list(files), "_sha256": sums, "_computed_s": seconds,
                          "_computed_at": time.strftime("%Y-%m-%d %H:%M:%S"), "_key": key})
        self.folder.mkdir(parents=True, exist_ok=True)
        write_json(self.folder / f"{key}.json", data)
        self.misses += 1
        log_progress(f"[report] {label}: {data['_computed_s']:.1f} s", self.progress)
        return data


def compute_section(compute, key: str, exposure: float):
    """A section's task on a worker: ``compute(sink)`` into a private folder; returns the record, its image files
    (path relative to the report folder -> bytes) and the seconds it took."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="matedit-section-") as tmp:
        sink = ImageSink(Path(tmp), key, exposure)
        data = compute(sink)
        files = {rel: (Path(tmp) / rel).read_bytes() for rel in sink.files}
    return data, files, time.perf_counter() - t0
