"""Image and sidecar I/O: float32 EXR, 8-bit sRGB PNG previews, JSON sidecars, all written atomically.

Every writer here goes through :func:`atomic_write`: the file is written to a temporary name in the target
folder and renamed onto the target only once complete, so a failed or interrupted run never leaves a
partial output (DESIGN.md sections 5-7). Problems with paths the user gave (missing folder, unwritable
folder, existing file without ``overwrite``, unreadable input) raise :class:`~matedit.core.errors.UserError`;
bad data from our own code (NaN in an image, wrong shapes) raises ``ValueError``.

Conventions: radiance is HxWx3 float32 linear Rec.709; PNGs hold display sRGB (:func:`matedit.core.color.display`).
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import enum
import errno
import hashlib
import json
import math
import os
import secrets
import shutil
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import OpenEXR
from PIL import Image, UnidentifiedImageError

from .color import display, to_uint8
from .errors import UserError

__all__ = [
    "atomic_write",
    "all_or_none",
    "file_sha256",
    "verify_sha256",
    "write_exr",
    "read_exr",
    "read_exr_channels",
    "write_png",
    "write_png_uint8",
    "read_png",
    "sidecar_path",
    "json_safe",
    "write_json",
    "read_json",
]

PathLike = str | os.PathLike


# --------------------------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------------------------

def _os_reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


_NO_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
_NO_SPACE_TEXTS = ("No space left on device", "Disk quota exceeded")


def _no_space(exc: BaseException) -> bool:
    """Whether a failed write ran out of disk space: an ``OSError`` with ENOSPC/EDQUOT, or a library's own
    error that says so (OpenEXR raises ``RuntimeError("... No space left on device.")``)."""
    if isinstance(exc, OSError) and exc.errno in _NO_SPACE_ERRNOS:
        return True
    return isinstance(exc, (OSError, RuntimeError, ValueError)) and any(t in str(exc) for t in _NO_SPACE_TEXTS)


def _no_space_error(target: Path, exc: BaseException) -> UserError:
    folder = target.parent
    try:
        free = f"{shutil.disk_usage(folder).free / 2 ** 20:.1f} MiB free"
    except OSError:
        free = "free space unknown"
    return UserError(target, f"no space left on {folder} ({free}; nothing was written, an earlier file there is "
                     "unchanged)", "free space there or choose another -o / output folder")


#: The writes of the innermost :func:`all_or_none` block, committed when it ends: (tmp, target, overwrite).
_PENDING: contextvars.ContextVar = contextvars.ContextVar("matedit_pending_writes", default=None)


@contextlib.contextmanager
def all_or_none() -> Iterator:
    """Write several outputs as one: all of them, or none, and an earlier set in their place kept intact.

    Yields ``keep(path) -> path``; pass it the path of every file written inside the block (the writers of
    this module return it). Inside the block, :func:`atomic_write` only writes each file's temporary copy;
    the renames onto the targets happen together when the block ends without error. If the block raises
    (a full disk, an interrupt), every temporary copy is removed and the targets are untouched: an earlier
    output of the same names survives whole. A kept file written some other way is removed. A block inside
    another joins it (committed with the outer one).

    Examples
    --------
    >>> with all_or_none() as keep:                                   # doctest: +SKIP
    ...     keep(write_exr(out / "a.exr", img))
    ...     keep(write_json(out / "a.json", meta))
    """
    outer = _PENDING.get()
    pending = outer if outer is not None else []
    start = len(pending)
    token = _PENDING.set(pending) if outer is None else None
    written: list[Path] = []

    def keep(path):
        written.append(Path(path))
        return path

    def drop(entries) -> None:
        for tmp, _, _ in entries:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)

    try:
        yield keep
    except BaseException:
        mine = pending[start:]
        del pending[start:]
        drop(mine)
        deferred = {target for _, target, _ in mine}
        for p in written:
            if p not in deferred:
                p.unlink(missing_ok=True)
        raise
    finally:
        if token is not None:
            _PENDING.reset(token)
    if outer is not None:
        return
    committed: list[Path] = []
    try:
        for i, (tmp, target, overwrite) in enumerate(pending):
            _commit(tmp, target, overwrite=overwrite)
            committed.append(target)
    except BaseException:
        drop(pending[len(committed):])
        for p in committed:
            p.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_write(path: PathLike, *, overwrite: bool = True) -> Iterator[str]:
    """Write a file atomically: yield a temporary path beside ``path``, rename it onto ``path`` on success.

    Parameters
    ----------
    path : str or os.PathLike
        The final file. Its folder must exist.
    overwrite : bool, optional
        If False and ``path`` exists, refuse before writing anything. Default True.

    Yields
    ------
    str
        A temporary path in the same folder, with the same suffix as ``path`` so that libraries
        recognise the format (``.name.<random>.tmp.exr``). The (empty) file already exists; write over it.
        It is a ``str`` because some writers (OpenEXR) accept nothing else.

    Raises
    ------
    UserError
        If the folder does not exist or is not writable, ``path`` is a folder, or ``path`` exists and
        ``overwrite`` is False.

    Notes
    -----
    If the body raises, the temporary file is removed and the exception propagates; ``path`` is untouched.
    A write that runs out of disk space is a :class:`UserError` ("no space left on FOLDER"), the earlier
    ``path`` intact. Inside :func:`all_or_none` the rename waits for the end of that block.
    With ``overwrite=False`` the final step is a hard link, which fails if another process created
    ``path`` meanwhile (plain rename where the file system has no hard links). Atomic with respect to
    readers and to failures of this process; no ``fsync``, so not against power loss.

    Examples
    --------
    >>> with atomic_write("out/notes.txt") as tmp:  # doctest: +SKIP
    ...     Path(tmp).write_text("hello")
    """
    target = Path(path)
    folder = target.parent
    if target.name in ("", ".", ".."):
        raise UserError(target, "this is not a file name", "give a path that ends in a file name")
    if not folder.is_dir():
        problem = "is a file, not a folder" if folder.exists() else "does not exist"
        raise UserError(target, f"the output folder {str(folder)!r} {problem}",
                        f"create the folder first (mkdir -p {folder}) or choose another output path")
    if target.is_dir():
        raise UserError(target, "this path is a folder", "give a file name inside it instead")
    if not overwrite and (target.exists() or target.is_symlink()):
        raise UserError(target, "the file already exists", "pass --overwrite or choose another path")

    # Same folder (so the rename is atomic), hidden, random, same suffix.
    tmp = folder / f".{target.stem}.{secrets.token_hex(6)}.tmp{target.suffix}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # 0o666 & ~umask, like open()
        os.close(fd)
    except OSError as exc:
        if _no_space(exc):
            raise _no_space_error(target, exc) from exc
        raise UserError(target, f"cannot write in the folder {str(folder)!r} ({_os_reason(exc)})",
                        "choose a folder you can write to, or fix its permissions") from exc
    try:
        yield str(tmp)
        pending = _PENDING.get()
        if pending is not None:                 # inside all_or_none: renamed with the others when it ends
            pending.append((tmp, target, overwrite))
            return
        _commit(tmp, target, overwrite=overwrite)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if not isinstance(exc, UserError) and _no_space(exc):
            raise _no_space_error(target, exc) from exc         # a full disk is the user's to fix
        raise


def _commit(tmp: Path, target: Path, *, overwrite: bool) -> None:
    try:
        if overwrite:
            os.replace(tmp, target)
            return
        try:
            os.link(tmp, target)  # fails with EEXIST instead of clobbering a file created meanwhile
        except FileExistsError:
            raise UserError(target, "the file already exists", "pass --overwrite or choose another path")
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
            if target.exists():  # no hard links here: best effort
                raise UserError(target, "the file already exists", "pass --overwrite or choose another path")
            os.replace(tmp, target)
            return
        os.unlink(tmp)
    except UserError:
        raise
    except OSError as exc:
        raise UserError(target, f"cannot write this file ({_os_reason(exc)})",
                        "check the path and its permissions, or choose another output path") from exc


def file_sha256(path: PathLike) -> str:
    """SHA-256 (hex) of a file's bytes, read in blocks: the checksum a cache stores beside its data files."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def verify_sha256(path: PathLike, expected: str | None) -> str | None:
    """Why the file at ``path`` does not hold the bytes whose SHA-256 is ``expected``, or None if it does.

    A cache entry stores :func:`file_sha256` of its data file when it is written and checks it with this on
    every read, so a truncated file or a flipped byte (a full disk, a crash of the file system, a bad copy)
    is found and the entry is computed again rather than read wrong. Returns ``"missing"``,
    ``"unreadable (...)"``, ``"no checksum stored"`` or ``"hash mismatch"``.
    """
    if not expected:
        return "no checksum stored"
    try:
        actual = file_sha256(path)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable ({_os_reason(exc)})"
    return None if actual == expected else "hash mismatch"


# --------------------------------------------------------------------------------------------------------
# EXR
# --------------------------------------------------------------------------------------------------------

_RESERVED_CHANNELS = {"RGB", "RGBA", "R", "G", "B", "A"}


def _finite_or_raise(a: np.ndarray, what: str) -> None:
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise ValueError(f"{what} has {bad} NaN/Inf values; refusing to write them (DESIGN.md section 7: "
                         "where a method has no answer, write a coverage map instead).")


def _as_rgb(rgb, what: str) -> np.ndarray:
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype.kind not in "fiu":
        raise ValueError(f"{what} must be a numeric HxWx3 array, got shape {a.shape} dtype {a.dtype}.")
    return a


def write_exr(path: PathLike, rgb, *, channels: Mapping[str, Any] | None = None,
              overwrite: bool = True) -> Path:
    """Write linear radiance (and optional named channels) as a float32 EXR, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.exr``).
    rgb : array_like
        HxWx3 radiance, stored as float32 channels R, G, B.
    channels : dict of str to array_like, optional
        Extra channels, e.g. ``{"coverage": HxW, "noise": HxWx3}``. An HxW array is one channel named
        by its key; an HxWx3 array becomes ``key.R``, ``key.G``, ``key.B`` (the layer convention Mitsuba
        uses for AOVs). ``uint32`` arrays (e.g. object ids) are stored as UINT, everything else as float32.
    overwrite : bool, optional
        Replace an existing file. Default True.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        If an array has the wrong shape or contains NaN/Inf (an internal error: NaN never reaches an
        output, DESIGN.md section 7).
    UserError
        If the file cannot be written (see :func:`atomic_write`).
    """
    a = _as_rgb(rgb, "write_exr: rgb")
    _finite_or_raise(a, "write_exr: rgb")
    h, w = a.shape[:2]
    data = {"RGB": np.ascontiguousarray(a, dtype=np.float32)}
    for name, arr in (channels or {}).items():
        if not isinstance(name, str) or not name or name in _RESERVED_CHANNELS or name.startswith("."):
            raise ValueError(f"write_exr: bad extra channel name {name!r} (empty, or reserved: "
                             f"{sorted(_RESERVED_CHANNELS)}).")
        c = np.asarray(arr)
        if c.ndim == 3 and c.shape[2] == 1:
            c = c[..., 0]
        if c.shape[:2] != (h, w) or c.ndim not in (2, 3) or (c.ndim == 3 and c.shape[2] != 3):
            raise ValueError(f"write_exr: channel {name!r} must be {h}x{w} or {h}x{w}x3 to match rgb, "
                             f"got shape {c.shape}.")
        if c.dtype == np.uint32:
            data[name] = np.ascontiguousarray(c)
        elif c.dtype.kind in "fiub":
            _finite_or_raise(c, f"write_exr: channel {name!r}")
            data[name] = np.ascontiguousarray(c, dtype=np.float32)
        else:
            raise ValueError(f"write_exr: channel {name!r} has unsupported dtype {c.dtype}.")
    # OpenEXR silently writes non-contiguous arrays wrongly, hence the ascontiguousarray above.
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_write(path, overwrite=overwrite) as tmp:
        OpenEXR.File(header, data).write(tmp)
    return Path(path)


def read_exr_channels(path: PathLike) -> dict[str, np.ndarray]:
    """Read every channel of an EXR file (first part), grouped into layers.

    Parameters
    ----------
    path : str or os.PathLike
        An EXR file.

    Returns
    -------
    dict of str to ndarray
        ``"RGB"`` (HxWx3) or ``"RGBA"`` (HxWx4) for the main image, ``name`` (HxWx3) for a layer
        ``name.R/G/B``, ``name`` (HxW) for a single channel. Half and float channels are returned as
        float32, UINT channels as uint32.

    Raises
    ------
    UserError
        If the file is missing or is not a readable EXR.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(p, "no such file" if not p.exists() else "not a file",
                        "check the path (an EXR image is expected)")
    try:
        f = OpenEXR.File(str(p))
        chans = f.channels()
        out = {name: np.asarray(c.pixels) for name, c in chans.items()}
    except (RuntimeError, ValueError, OSError) as exc:
        raise UserError(p, f"not a readable EXR image ({exc})",
                        "give an OpenEXR file written by matedit or Mitsuba, or re-render it") from exc
    if not out:
        raise UserError(p, "the EXR has no channels", "give an EXR image with R, G, B channels")
    for name, a in out.items():
        if a.dtype.kind == "f" and a.dtype != np.float32:
            out[name] = a.astype(np.float32)
    return out


def read_exr(path: PathLike) -> np.ndarray:
    """Read the RGB image of an EXR file as HxWx3 float32 (alpha, if any, is dropped).

    Parameters
    ----------
    path : str or os.PathLike
        An EXR file with R, G, B channels (as written by :func:`write_exr` or Mitsuba's ``hdrfilm``).

    Returns
    -------
    ndarray
        HxWx3 float32 linear radiance.

    Raises
    ------
    UserError
        If the file is missing, unreadable, or has no R, G, B channels.
    """
    chans = read_exr_channels(path)
    for key in ("RGB", "RGBA"):
        if key in chans:
            return np.ascontiguousarray(chans[key][..., :3], dtype=np.float32)
    raise UserError(path, f"the EXR has no R, G, B channels (it has {sorted(chans)})",
                    "give an RGB image, e.g. one written by 'matedit render'")


# --------------------------------------------------------------------------------------------------------
# PNG
# --------------------------------------------------------------------------------------------------------

def write_png_uint8(path: PathLike, img, *, overwrite: bool = True) -> Path:
    """Write an already-display 8-bit image (HxW, HxWx3 or HxWx4 uint8) as PNG, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.png``).
    img : ndarray of uint8
        Grey, RGB or RGBA display values (e.g. :func:`matedit.core.metrics.error_map_image`).
    overwrite : bool, optional
        Replace an existing file. Default True.

    Returns
    -------
    Path
        ``path``.
    """
    a = np.asarray(img)
    if a.dtype != np.uint8 or not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))):
        raise ValueError(f"write_png_uint8: img must be uint8 HxW, HxWx3 or HxWx4, "
                         f"got shape {a.shape} dtype {a.dtype}; use write_png for radiance.")
    im = Image.fromarray(np.ascontiguousarray(a))
    with atomic_write(path, overwrite=overwrite) as tmp:
        im.save(tmp, format="PNG")
    return Path(path)


def write_png(path: PathLike, radiance, *, exposure: float = 1.0, overwrite: bool = True) -> Path:
    """Write an 8-bit sRGB preview of linear radiance through the display transform, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (``.png``).
    radiance : array_like
        HxWx3 linear radiance.
    exposure : float, optional
        Display exposure (see :func:`matedit.core.color.display`). Default 1.
    overwrite : bool, optional
        Replace an existing file. Default True.

    Returns
    -------
    Path
        ``path``.
    """
    a = _as_rgb(radiance, "write_png: radiance")
    return write_png_uint8(path, to_uint8(display(a, exposure=exposure)), overwrite=overwrite)


def read_png(path: PathLike) -> np.ndarray:
    """Read an image (PNG, or anything Pillow reads) as float32 in [0, 1], keeping alpha if present.

    Parameters
    ----------
    path : str or os.PathLike
        The image. 8-bit and 16-bit PNGs are supported; grey and palette images are expanded to RGB.

    Returns
    -------
    ndarray
        HxWx3 (no alpha) or HxWx4 (RGBA, straight alpha) float32 display values in [0, 1].

    Raises
    ------
    UserError
        If the file is missing or not a readable image.
    """
    p = Path(path)
    if not p.is_file():
        raise UserError(p, "no such file" if not p.exists() else "not a file",
                        "check the path (a PNG image is expected)")
    try:
        with Image.open(p) as im:
            im.load()
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):  # 16-bit grey
                g = np.asarray(im, dtype=np.float64) / 65535.0
                return np.repeat(g[..., None], 3, axis=2).astype(np.float32)
            has_alpha = im.mode in ("RGBA", "LA", "PA", "La", "RGBa") or "transparency" in im.info
            a = np.asarray(im.convert("RGBA" if has_alpha else "RGB"))
    except Image.DecompressionBombError as exc:   # a header claiming billions of pixels: refused before decoding
        raise UserError(p, f"the image is too large to read ({exc})",
                        "give an image of the render's size (a PNG of at most a few thousand pixels a side)") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise UserError(p, f"not a readable image ({exc})", "give a PNG file (8-bit RGB or RGBA)") from exc
    return a.astype(np.float32) / np.float32(255.0)


# --------------------------------------------------------------------------------------------------------
# JSON sidecars
# --------------------------------------------------------------------------------------------------------

def sidecar_path(image_path: PathLike) -> Path:
    """The JSON sidecar of an output: same folder and stem, suffix ``.json``.

    Examples
    --------
    >>> sidecar_path("out/before.exr").as_posix()
    'out/before.json'
    """
    return Path(image_path).with_suffix(".json")


def json_safe(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types: numpy scalars and arrays, tuples, paths, enums, dataclasses.

    Parameters
    ----------
    obj : object
        Nested dicts, lists, tuples, numbers, strings, ``None``, numpy scalars/arrays, ``pathlib`` paths,
        enums, dataclass instances.

    Returns
    -------
    object
        The same structure with only dict (str keys), list, str, int, float, bool and None.

    Raises
    ------
    ValueError
        On NaN/Inf (JSON has no such numbers; our outputs never contain them) or an unsupported type;
        the message names where in the structure (``$.timings[2]``).
    """
    return _json_safe(obj, "$")


def _json_safe(obj: Any, where: str) -> Any:
    if isinstance(obj, enum.Enum):  # first: a str- or int-valued enum would otherwise print as its name
        return _json_safe(obj.value, where)
    if obj is None or isinstance(obj, bool):
        return obj
    if isinstance(obj, str):
        return str(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if not math.isfinite(v):
            raise ValueError(f"json_safe: {where} is {v}; JSON outputs must not hold NaN/Inf.")
        return v
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist(), where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _json_safe({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}, where)
    if isinstance(obj, Mapping):
        out = {}
        for k, v in obj.items():
            if isinstance(k, (np.integer, np.floating, np.bool_)):
                k = k.item()
            if not isinstance(k, (str, int, float, bool)) or k is None:
                raise ValueError(f"json_safe: {where} has a key of type {type(k).__name__}; use str keys.")
            key = k if isinstance(k, str) else json.dumps(k)
            out[key] = _json_safe(v, f"{where}.{key}")
        return out
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    raise ValueError(f"json_safe: {where} has type {type(obj).__name__}, which has no JSON form.")


def write_json(path: PathLike, obj: Any, *, overwrite: bool = True) -> Path:
    """Write ``obj`` as indented UTF-8 JSON, atomically (see :func:`json_safe` for what is accepted).

    Parameters
    ----------
    path : str or os.PathLike
        Output file, typically :func:`sidecar_path` of an image.
    obj : object
        JSON-able data; numpy values are converted, NaN/Inf rejected with ``ValueError``.
    overwrite : bool, optional
        Replace an existing file. Default True.

    Returns
    -------
    Path
        ``path``.
    """
    text = json.dumps(json_safe(obj), indent=2, allow_nan=False, ensure_ascii=False) + "\n"
    with atomic_write(path, overwrite=overwrite) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")
    return Path(path)


def read_json(path: PathLike) -> Any:
    """Read a JSON file; a missing file or bad JSON is a :class:`UserError` naming the line."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise UserError(p, "no such file", "check the path") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(p, f"cannot read this file ({exc})", "give a UTF-8 JSON file") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{p}:{exc.lineno}", f"invalid JSON ({exc.msg}, column {exc.colno})",
                        "fix the JSON syntax at that line") from exc
    except RecursionError:                 # arrays/objects nested deeper than Python's parser can follow
        raise UserError(p, "the JSON is nested too deeply to read", "write it with at most a few hundred "
                        "levels of nested lists and objects") from None
