"""The fuzzing oracle: run one generated example (:mod:`tests.fuzz.strategies`) through its door and check the
property of issue #17.

The property, for every door:

- **accepted**: exit 0 (or a loader returns), and every file written reads back finite (EXR channels, JSON
  without NaN/Infinity tokens, PNGs that open) -- and a loaded paint or message holds only finite values;
- **refused**: exit 2 (or a :class:`~matedit.core.errors.UserError`) with exactly one error message, which
  names an input (``where: problem. Fix: fix.``), and the output folder exactly as it was before (no
  partial output, no temporary file left);
- never exit 1 (an internal error), never an exception escaping ``main``, never a run past
  :data:`HANG_S` seconds.

The CLI runs in-process through :func:`matedit.app.cli.main` with stdout/stderr captured (a subprocess per
example would cost a second of imports each). Each door writes its example's files into a fresh folder.
A :class:`Result` says what happened; ``finding`` is None when the property held.
"""
from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import shutil
import signal
import struct
import traceback
import warnings
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import mitsuba as mi
import numpy as np
from PIL import Image
from starlette.testclient import TestClient

import reference
from edit.settings import EditSettings
from matedit.app import cli
from matedit.app import edit_command
from matedit.app.studio.protocol import MessageError, parse_client_message
from matedit.app.studio.server import make_app
from matedit.app.studio.state import StudioConfig
from matedit.core.errors import UserError
from matedit.core.imageio import read_exr_channels
from reference.scene import ALLOWED_PLUGINS, Node, _NUMERIC, parse_xml
from tests.studio_fakes import FakeState, FakeVerifyJob

__all__ = ["ROOT", "Result", "DOORS", "check", "save_regression", "load_regression", "HANG_S"]

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes"
#: A run longer than this (seconds) is a finding ("hang").
HANG_S = 120
#: Paint and stroke doors: the render size the paint must match (the CLI's --res of those doors).
PAINT_RES = (16, 16)
FINDINGS = ("internal error", "exception", "traceback", "nan output", "partial output", "bad message", "hang")


@dataclass
class Result:
    """What one example did: ``outcome`` (``exit 0``, ``exit 2``, ``accepted``, ``refused``), ``finding`` (one
    of :data:`FINDINGS`, or None when the property held) and ``detail`` (the message or traceback)."""
    door: str
    outcome: str
    finding: str | None = None
    detail: str = ""


class Hang(BaseException):
    """Raised by the alarm of :func:`_time_limit` (a BaseException: ``main``'s internal-error handler must
    not swallow it)."""


@contextlib.contextmanager
def _time_limit(seconds: int):
    if seconds <= 0 or not hasattr(signal, "SIGALRM"):
        yield
        return

    def fire(signum, frame):
        raise Hang(f"no answer after {seconds} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --- reading outputs back ------------------------------------------------------------------------------
def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``folder``: relative path -> (size, mtime_ns)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            try:
                st = p.lstat()
            except FileNotFoundError:
                continue
            out[str(p.relative_to(folder))] = (st.st_size if p.is_file() else -1, st.st_mtime_ns)
    return out


def _reject_constant(token):
    raise ValueError(f"JSON holds {token}")


def _bad_output(path: Path) -> str | None:
    """Why a written file breaks the property (None: it reads back finite)."""
    name = path.name
    if ".tmp" in name:
        return f"{path}: a temporary file was left behind"
    suffix = path.suffix.lower()
    try:
        if suffix == ".exr":
            for key, a in read_exr_channels(path).items():
                if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
                    return f"{path}: channel {key} holds {int(np.sum(~np.isfinite(a)))} NaN/Inf values"
        elif suffix == ".json":
            json.loads(path.read_text(), parse_constant=_reject_constant)
        elif suffix == ".png":
            with Image.open(path) as im:
                im.load()
    except Exception as exc:  # noqa: BLE001 -- anything that does not read back is the finding
        return f"{path}: does not read back ({type(exc).__name__}: {exc})"
    return None


def _check_written(folder: Path, before: dict, rc: int) -> tuple[str | None, str]:
    after = _snapshot(folder)
    changed = sorted(k for k in after if before.get(k) != after[k])
    if rc != 0:
        gone = sorted(set(before) - set(after))
        if changed or gone:
            return "partial output", f"after exit {rc}: written {changed[:8]}, removed {gone[:8]}"
        return None, ""
    for rel in changed:
        p = folder / rel
        if p.is_file():
            why = _bad_output(p)
            if why:
                return ("partial output" if ".tmp" in p.name else "nan output"), why
    return None, ""


_ERROR_LINE = re.compile(r"^matedit(?: [a-z]+)?: error: ")


def _message_finding(stderr: str) -> tuple[str | None, str]:
    """An exit-2 stderr holds exactly one error line: ``matedit: error: WHERE: PROBLEM. Fix: FIX.`` (ours) or
    argparse's ``matedit CMD: error: ...`` (which names the option itself)."""
    lines = [ln for ln in stderr.splitlines() if "error:" in ln]
    if "Traceback" in stderr:
        return "traceback", stderr[-2000:]
    if len(lines) != 1 or not _ERROR_LINE.match(lines[0]):
        return "bad message", stderr[-2000:]
    line = lines[0]
    if line.startswith("matedit: error: "):
        body = line[len("matedit: error: "):]
        if ": " not in body or "Fix: " not in body or not body.split(": ")[0].strip():
            return "bad message", line
    return None, ""


def run_cli(argv: list[str], folder: Path, *, cwd: Path | None = None, hang_s: int = HANG_S) -> Result:
    """``matedit ARGV`` in-process (stdout/stderr captured, ``cwd`` the working folder), judged against the
    property with ``folder`` as the output folder watched for partial outputs."""
    before = _snapshot(folder)
    err, out = io.StringIO(), io.StringIO()
    old_cwd = os.getcwd()
    rc, escaped = None, None
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), _time_limit(hang_s), \
                warnings.catch_warnings():
            warnings.simplefilter("always")
            try:
                rc = cli.main([str(a) for a in argv])
            except SystemExit as exc:              # argparse
                rc = exc.code if isinstance(exc.code, int) else 2
    except Hang as exc:
        return Result("cli", "hang", "hang", f"{argv}: {exc}")
    except Exception:  # noqa: BLE001 -- an exception escaping main is the finding
        escaped = traceback.format_exc()
    finally:
        os.chdir(old_cwd)
    stderr = err.getvalue()
    if escaped is not None:
        return Result("cli", "exception", "exception", escaped[-3000:])
    if rc == 1 or "internal error" in stderr:
        return Result("cli", f"exit {rc}", "internal error", stderr[-3000:])
    if rc not in (0, 2):
        return Result("cli", f"exit {rc}", "internal error", f"unexpected exit status {rc}: {stderr[-2000:]}")
    if "Traceback" in stderr:
        return Result("cli", f"exit {rc}", "traceback", stderr[-3000:])
    if rc == 2:
        finding, detail = _message_finding(stderr)
        if finding:
            return Result("cli", "exit 2", finding, detail)
    finding, detail = _check_written(folder, before, rc)
    return Result("cli", f"exit {rc}", finding, detail or stderr[-500:])


def _judge_call(fn, door: str, names: tuple[str, ...]) -> tuple[Result, object]:
    """Call a loader: a UserError naming one of ``names`` is a refusal; any other exception the finding."""
    try:
        with _time_limit(HANG_S), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            value = fn()
    except Hang as exc:
        return Result(door, "hang", "hang", str(exc)), None
    except UserError as exc:
        text = str(exc)
        if "\n" in text or not exc.where or not exc.fix:
            return Result(door, "refused", "bad message", text), None
        if names and not any(n and n in text for n in names):
            return Result(door, "refused", "bad message", f"names none of {names}: {text}"), None
        return Result(door, "refused", None, text), None
    except Exception:  # noqa: BLE001 -- not a UserError: the finding
        return Result(door, "internal error", "internal error", traceback.format_exc()[-3000:]), None
    return Result(door, "accepted"), value


# --- door 1: scene XML ---------------------------------------------------------------------------------
def _parents(root: Node) -> dict[int, Node]:
    return {id(c): n for n in root.iter() for c in n.children}


def _write_asset(folder: Path, what: str, kind: str, seed: int) -> str:
    """Make the asset file of an ``asset`` mutation in ``folder``; returns its name relative to it."""
    rng = np.random.default_rng(seed)
    mesh = SCENES / "meshes" / "blob.ply"
    tex = SCENES / "textures" / "gallery-parquet.png"
    ext = ".ply" if what == "mesh" else ".png"
    name = f"asset_{kind}{ext}"
    p = folder / name
    if kind == "missing":
        return name
    if kind == "empty":
        p.write_bytes(b"")
    elif kind == "garbage":
        p.write_bytes(rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
    elif kind == "truncated":
        src = (mesh if what == "mesh" else tex).read_bytes()
        p.write_bytes(src[: max(1, len(src) // 3)])
    elif kind == "directory":
        p.mkdir(exist_ok=True)
    elif kind == "text":
        p.write_text("hello\n")
    elif kind == "png-as-mesh":
        p = folder / "asset_png.ply"
        Image.new("RGB", (4, 4), (200, 10, 10)).save(p, format="PNG")
        return p.name
    elif kind == "mesh-as-png":
        p = folder / "asset_mesh.png"
        shutil.copy(mesh, p)
        return p.name
    elif kind.startswith("exr-"):
        value = {"exr-nan": np.nan, "exr-inf": np.inf, "exr-negative": -0.5, "exr-huge": 1e30}[kind]
        a = rng.uniform(0.1, 0.4, (4, 4, 3)).astype(np.float32)
        a[1, 2] = value
        p = folder / f"asset_{kind}.exr"
        mi.Bitmap(a).write(str(p))
        return p.name
    elif kind.startswith("png-"):
        img = {"png-16bit": lambda: Image.fromarray(rng.integers(0, 65535, (4, 4), dtype=np.uint16)),
               "png-grey": lambda: Image.fromarray(rng.integers(0, 255, (4, 4), dtype=np.uint8)),
               "png-palette": lambda: Image.new("RGB", (4, 4), (90, 200, 30)).convert("P"),
               "png-1x1": lambda: Image.new("RGBA", (1, 1), (255, 255, 255, 0))}[kind]()
        img.save(p, format="PNG")
    elif kind == "ply-binary-bad-index":          # a binary PLY (as exporters write them) with an index past the end
        head = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                "property float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n").encode()
        verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype="<f4").tobytes()
        faces = np.zeros(4, dtype=[("n", "u1"), ("i", "<i4", (3,))])
        faces["n"] = 3
        faces["i"] = [[0, 1, 2], [0, 1, 3], [0, 2, 1 << 20], [1, 2, 3]]
        p.write_bytes(head + verts + faces.tobytes())
    elif kind.startswith("ply-"):
        verts = ["0 0 0", "1 0 0", "0 1 0", "0 0 1"]
        faces = ["3 0 1 2", "3 0 1 3", "3 0 2 3", "3 1 2 3"]
        if kind == "ply-nan":
            verts[1] = "nan 0 0"
        if kind == "ply-no-faces":
            faces = []
        if kind == "ply-bad-index":
            faces[2] = "3 0 2 99"
        head = ["ply", "format ascii 1.0", f"element vertex {len(verts)}", "property float x", "property float y",
                "property float z", f"element face {len(faces)}", "property list uchar int vertex_indices",
                "end_header"]
        p.write_text("\n".join(head + verts + faces) + "\n")
    elif kind == "obj-garbage":
        p = folder / "asset.obj"
        p.write_text("v a b c\nv 0 0 0\nv 1 0 0\nf 1 2 99\n")
        return p.name
    return name


def _apply(root: Node, m: dict, folder: Path) -> None:
    """Apply one mutation (strategies._mutation) to the tree; indices wrap around the candidates."""
    nodes = [n for n in root.iter() if n is not root]
    parents = _parents(root)
    op = m["op"]

    def pick(cands):
        return cands[m["at"] % len(cands)] if cands else None

    if op == "number":
        node = pick([n for n in nodes if n.tag in _NUMERIC or n.tag == "default"])
        if node is None:
            return
        keys = [k for k in (_NUMERIC.get(node.tag) or ("value",)) if k in node.attrib] or ["value"]
        key = keys[m["key"] % len(keys)]
        parts = [v for v in re.split(r"[,\s]+", node.get(key, "").strip()) if v]
        if m["component"] < 0 or len(parts) <= 1:
            node.attrib[key] = m["value"]
        else:
            parts[m["component"] % len(parts)] = m["value"]
            node.attrib[key] = ", ".join(parts)
    elif op in ("remove", "duplicate", "empty"):
        node = pick(nodes)
        if node is None:
            return
        if op == "empty":
            node.children = []
            return
        sib = parents[id(node)].children
        i = next(k for k, c in enumerate(sib) if c is node)
        if op == "remove":
            del sib[i]
        else:
            sib.insert(i + 1, copy.deepcopy(node))
    elif op == "rename":
        node = pick(nodes)
        if node is not None:
            node.tag = m["tag"]
    elif op == "type":
        node = pick([n for n in nodes if "type" in n.attrib])
        if node is not None:
            node.attrib["type"] = m["type"]
    elif op == "attr":
        node = pick(nodes)
        if node is None:
            return
        if m["value"] is None:
            node.attrib.pop(m["attr"], None)
        else:
            node.attrib[m["attr"]] = m["value"]
    elif op == "add":
        node = pick([n for n in nodes if n.tag in ALLOWED_PLUGINS])
        if node is not None:
            node.children.append(Node(m["tag"], {"name": m["name"], "value": m["value"]}, node.line))
    elif op == "ref":
        node = pick([n for n in nodes if n.tag == "ref" or "id" in n.attrib])
        if node is not None:
            node.attrib["id"] = m["id"]
    elif op == "set":
        tag, name, attr = m["prop"]
        for node in nodes:
            if node.tag == tag and (name is None or node.get("name") == name):
                node.attrib[attr] = m["value"]
    elif op == "transform":
        node = pick([n for n in nodes if n.tag == "transform"])
        if node is not None:
            attrs = {"scale": {"value": m["value"]}, "translate": {"x": m["value"]},
                     "rotate": {"y": "1", "angle": m["value"]}, "matrix": {"value": m["value"]}}[m["kind"]]
            node.children.append(Node(m["kind"], attrs, node.line))
    elif op == "asset":
        name = _write_asset(folder, m["what"], m["kind"], m["seed"])
        if m["what"] == "mesh":
            node = pick([n for n in nodes if n.tag == "shape"])
            if node is None:
                return
            node.attrib["type"] = "obj" if name.endswith(".obj") else "ply"
            node.children = [c for c in node.children if c.get("name") != "filename"]
            node.children.insert(0, Node("string", {"name": "filename", "value": name}, node.line))
        else:
            node = pick([n for n in nodes if n.tag == "bsdf" and n.get("type") == "phong"])
            if node is None:
                return
            node.children = [c for c in node.children if c.get("name") != "kd"]
            tex = Node("texture", {"type": "bitmap", "name": "kd"}, node.line,
                       [Node("string", {"name": "filename", "value": name}, node.line)])
            node.children.insert(0, tex)


def write_scene(example: dict, folder: Path) -> Path:
    """The mutated scene of ``example`` as ``folder/scene.xml`` (film 16x16, the bundled meshes and textures
    linked beside it)."""
    folder.mkdir(parents=True, exist_ok=True)
    for sub in ("meshes", "textures"):
        if not (folder / sub).exists():
            (folder / sub).symlink_to(SCENES / sub)
    root = parse_xml(SCENES / f"{example['scene']}.xml")
    for d in (c for c in root.children if c.tag == "default"):
        if d.get("name") in ("width", "height"):
            d.attrib["value"] = "16"
        if d.get("name") == "spp":
            d.attrib["value"] = "4"
    for m in example["mutations"]:
        _apply(root, m, folder)
    path = folder / "scene.xml"
    path.write_text('<?xml version="1.0" encoding="utf-8"?>\n' + root.to_xml())
    return path


def check_scene(example: dict, folder: Path) -> Result:
    """Door 1: a mutated bundled scene, rendered tiny through the CLI (cornell, twins, translucent) or loaded
    (bunny, gallery: their meshes make renders slow)."""
    path = write_scene(example, folder / "scene")
    if example["render"] == "load":
        result, _ = _judge_call(lambda: reference.load_scene(path), "scene", (str(path), "scene.xml", "--res"))
        return result
    out = folder / "out"
    out.mkdir(exist_ok=True)
    method, stage = example["render"].split("-")
    argv = ["render", path, "--method", method, "--stage", stage, "--no-progress", "-o", out / "x.exr"]
    argv += ["--spp", "2"] if method == "reference" else []
    argv += ["--caches", "8"] if stage == "full" else []
    result = run_cli(argv, out)
    result.door = "scene"
    return result


# --- door 2: paint images ------------------------------------------------------------------------------
def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(pixels: np.ndarray, ctype: int, depth: int, *, palette: np.ndarray | None = None,
               header_size: tuple[int, int] | None = None) -> bytes:
    """A PNG of colour type ``ctype`` and bit depth ``depth`` from ``pixels`` (HxWxC integers in range), written
    by hand (IHDR, PLTE, IDAT, IEND), so every type/depth the format allows can be made; ``header_size``
    writes another size into IHDR than the data has."""
    h, w = pixels.shape[:2]
    px = pixels.reshape(h, w, -1).astype(np.uint32)
    rows = []
    for y in range(h):                              # rows of a tiny test image
        if depth < 8:
            per = 8 // depth
            vals = px[y, :, 0]
            padded = np.zeros(-(-w // per) * per, dtype=np.uint32)
            padded[:w] = vals
            packed = np.zeros(len(padded) // per, dtype=np.uint32)
            for k in range(per):
                packed |= padded[k::per] << (8 - depth * (k + 1))
            raw = packed.astype(np.uint8).tobytes()
        elif depth == 8:
            raw = px[y].astype(np.uint8).tobytes()
        else:
            raw = px[y].astype(">u2").tobytes()
        rows.append(b"\x00" + raw)
    hw = header_size or (w, h)
    ihdr = struct.pack(">IIBBBBB", hw[0], hw[1], depth, ctype, 0, 0, 0)
    chunks = [_png_chunk(b"IHDR", ihdr)]
    if ctype == 3:
        chunks.append(_png_chunk(b"PLTE", palette.astype(np.uint8).tobytes()))
    chunks += [_png_chunk(b"IDAT", zlib.compress(b"".join(rows))), _png_chunk(b"IEND", b"")]
    return b"\x89PNG\r\n\x1a\n" + b"".join(chunks)


def _rgba(example: dict, size) -> np.ndarray:
    """The example's RGBA picture (float in [0, 1]) before encoding."""
    rng = np.random.default_rng(example["seed"])
    w, h = size
    rgb = {"random": lambda: rng.uniform(0, 1, (h, w, 3)), "black": lambda: np.zeros((h, w, 3)),
           "white": lambda: np.ones((h, w, 3)), "grey": lambda: np.full((h, w, 3), 0.5)}[example["colour"]]()
    a = np.zeros((h, w))
    pattern = example["alpha"]
    if pattern == "full":
        a[:] = 1
    elif pattern == "random":
        a = rng.uniform(0, 1, (h, w))
    elif pattern == "half":
        a[:, : w // 2] = 1
    elif pattern == "one-pixel":
        a[h // 2, w // 2] = 1
    elif pattern == "edge":
        a[:] = 0.5
    elif pattern == "below-threshold":
        a[:] = 0.49
    elif pattern == "nan-threshold":
        a[:] = rng.choice([0.0, 1.0], (h, w))
    return np.concatenate([rgb, a[..., None]], axis=2)


def _image_bytes(example: dict, folder: Path) -> bytes:
    """The paint file's bytes for the example's encoder, mode and format."""
    size = tuple(example["size"])
    img = _rgba(example, size)
    fmt = example["format"]
    if example["encoder"] == "png" and fmt in ("png", "truncated", "huge-header"):
        ctype, depth = example["mode"]
        top = (1 << depth) - 1
        channels = {0: [0], 2: [0, 1, 2], 3: [0], 4: [0, 3], 6: [0, 1, 2, 3]}[ctype]
        px = np.rint(img[..., channels] * top).astype(np.uint32)
        palette = None
        if ctype == 3:
            n = 1 << depth
            palette = np.random.default_rng(example["seed"]).integers(0, 256, (n, 3))
        data = encode_png(px, ctype, depth, palette=palette,
                          header_size=(100_000, 100_000) if fmt == "huge-header" else None)
    else:
        mode = example["mode"] if example["encoder"] == "pil" else "RGBA"
        im = Image.fromarray(np.rint(img * 255).astype(np.uint8), "RGBA")
        try:
            if mode in ("I;16", "I", "F"):
                g = img[..., 0] * (65535 if mode != "F" else 1.0)
                im = Image.fromarray(g.astype(np.float32 if mode == "F" else np.int32), "F" if mode == "F" else "I")
                if mode == "I;16":
                    im = im.convert("I;16")
            else:
                im = im.convert(mode)
        except (ValueError, OSError, KeyError):
            im = im.convert("RGBA")
        pil_fmt = {"png": "PNG", "truncated": "PNG", "huge-header": "PNG", "jpeg": "JPEG", "bmp": "BMP",
                   "gif": "GIF", "tiff": "TIFF", "webp": "WEBP"}.get(fmt)
        if pil_fmt is not None:
            buf = io.BytesIO()
            try:
                im.save(buf, format=pil_fmt)
            except (OSError, ValueError, KeyError, TypeError):     # a mode the format cannot hold: RGB
                buf = io.BytesIO()
                Image.fromarray(np.rint(img[..., :3] * 255).astype(np.uint8), "RGB").save(buf, format=pil_fmt)
            data = buf.getvalue()
            if fmt == "huge-header":
                data = data[:16] + struct.pack(">II", 100_000, 100_000) + data[24:]
        elif fmt == "exr":
            p = folder / "tmp_paint.exr"
            mi.Bitmap(img.astype(np.float32)).write(str(p))
            data = p.read_bytes()
            p.unlink()
        elif fmt == "text":
            data = b"this is not an image\n"
        else:
            data = b""
    if fmt == "truncated":
        data = data[: max(8, len(data) // 2)]
    elif fmt == "garbage":
        data = np.random.default_rng(example["seed"]).integers(0, 256, 500, dtype=np.uint8).tobytes()
    elif fmt == "empty":
        data = b""
    return data


def _paint_files(example: dict, folder: Path) -> tuple[Path, Path | None]:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"paint{example['suffix']}"
    if example["format"] == "directory":
        path.mkdir()
    else:
        path.write_bytes(_image_bytes(example, folder))
    base = example["base"]
    if base is None:
        return path, None
    bpath = folder / "base.png"
    rng = np.random.default_rng(example["seed"] + 1)
    if base == "missing":
        return path, folder / "missing.png"
    if base == "garbage":
        bpath.write_bytes(b"\x89PNG garbage")
    elif base == "same" and path.is_file():
        bpath.write_bytes(path.read_bytes())
    else:
        w, h = PAINT_RES if base != "other-size" else (8, 8)
        mode = "RGBA" if base == "rgba" else "RGB"
        Image.fromarray(rng.integers(0, 256, (h, w, len(mode)), dtype=np.uint8), mode).save(bpath)
    return path, bpath


def _threshold(value):
    return float(value) if isinstance(value, str) else value


def _check_paint(paint) -> str | None:
    """Why a loaded :class:`edit.paint.Paint` breaks the property (None: finite, in range, non-empty)."""
    for name in ("srgb", "target", "weight"):
        a = np.asarray(getattr(paint, name))
        if not np.all(np.isfinite(a)):
            return f"the paint's {name} holds NaN/Inf"
    if not paint.mask.any():
        return "an accepted paint with no painted pixel"
    if paint.weight.min() < 0 or paint.weight.max() > 1 or paint.srgb.min() < 0 or paint.srgb.max() > 1:
        return "an accepted paint with weights or colours outside [0, 1]"
    return None


def _load_edit_paint(path: Path, base: Path | None, alpha_threshold) -> object:
    """What ``matedit edit --paint PATH [--base BASE] --alpha-threshold A --res 16x16 --caches 0`` does with
    its paint before the renderer starts (edit_command.run): settings validated, the log loaded and checked,
    the remaining strokes' union."""
    settings = EditSettings(caches=0, paint_alpha_threshold=alpha_threshold).validate()
    log = edit_command._load_log(path, PAINT_RES, settings, None if base is None else str(base))
    return edit_command.union_paint([e.paint for e in log.remaining()], source=log.source)


def _paint_door(door: str, path: Path, base: Path | None, alpha_threshold, folder: Path, full: bool) -> Result:
    names = (str(path), path.name, "alpha", "--base", "strokes", "stroke", "" if base is None else str(base))
    result, paint = _judge_call(lambda: _load_edit_paint(path, base, alpha_threshold), door, names)
    if result.outcome == "accepted":
        why = _check_paint(paint)
        if why:
            return Result(door, "accepted", "nan output", why)
        if full:                                  # the whole edit through the CLI, outputs read back
            out = folder / "edit_out"
            argv = ["edit", SCENES / "cornell.xml", "--paint", path, "--res", "16x16", "--caches", "0",
                    "--alpha-threshold", str(alpha_threshold), "-o", out / "result"]
            argv += [] if base is None else ["--base", base]
            out.mkdir(exist_ok=True)
            result = run_cli(argv, out)
            result.door = door
    return result


def check_paint(example: dict, folder: Path, *, full: bool = False) -> Result:
    """Door 2: a paint image (``matedit edit --paint X.png``): loaded as the CLI loads it; with ``full`` an
    accepted one also runs the whole edit through the CLI."""
    path, base = _paint_files(example, folder / "paint")
    return _paint_door("paint", path, base, _threshold(example["alpha_threshold"]), folder, full)


# --- door 3: stroke logs and stroke JSON ---------------------------------------------------------------
def _nanify(obj):
    """``"nan"``/``"inf"``/``"-inf"`` strings as floats (the JSON then holds NaN/Infinity tokens)."""
    if isinstance(obj, str) and obj in ("nan", "inf", "-inf"):
        return float(obj)
    if isinstance(obj, list):
        return [_nanify(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _nanify(v) for k, v in obj.items()}
    return obj


def _hugify(obj):
    """``"huge"`` points: a stroke of 20,000 points (over the format's limit)."""
    if obj == "huge":
        return [[float(i % 16), float(i % 7)] for i in range(20_000)]
    if isinstance(obj, list):
        return [_hugify(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _hugify(v) for k, v in obj.items()}
    return obj


def _stroke_helpers(folder: Path) -> None:
    """The files a log's ``paint``/``base`` may name (strategies._PAINT_REF)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "dot.json").write_text(json.dumps([{"points": [[8, 8]], "radius": 3, "color": "#cc2010"}]))
    (folder / "nan.json").write_text('[{"points": [[8, 8]], "radius": NaN, "color": "#cc2010"}]')
    (folder / "empty.json").write_text("[]")
    a = np.zeros((16, 16, 4), dtype=np.uint8)
    a[6:10, 6:10] = (200, 40, 20, 255)
    Image.fromarray(a, "RGBA").save(folder / "dot.png")
    Image.fromarray(np.full((16, 16, 3), 90, dtype=np.uint8), "RGB").save(folder / "base.png")
    (folder / "sub").mkdir(exist_ok=True)
    (folder / "log.json").write_text(json.dumps({"strokes": [{"paint": "dot.json"}]}))


def write_strokes(example: dict, folder: Path) -> Path:
    """The example's stroke file in ``folder/logs/`` beside the helper files it may name."""
    logs = folder / "logs"
    _stroke_helpers(logs)
    path = logs / f"fuzzed{example['suffix']}"
    kind, data = example["kind"], example["data"]
    if kind == "deep":
        path.write_text("[" * data + "]" * data)
    elif kind == "bytes":
        path.write_bytes(data.encode("latin-1", errors="replace"))
    else:
        data = _hugify(data)
        path.write_text(json.dumps(_nanify(data) if example["nan"] else data))
    return path


def check_strokes(example: dict, folder: Path, *, full: bool = False) -> Result:
    """Door 3: a stroke log or stroke JSON given to ``matedit edit --paint``."""
    path = write_strokes(example, folder)
    return _paint_door("strokes", path, None, EditSettings.paint_alpha_threshold, folder, full)


# --- door 4: CLI options -------------------------------------------------------------------------------
def _cli_workdir(folder: Path) -> None:
    _stroke_helpers(folder)
    (folder / "existing.exr").write_bytes(b"not really an exr")
    (folder / "afile").write_text("a file, not a folder")
    (folder / "adir").mkdir(exist_ok=True)
    (folder / "README.md").write_text("not a scene")


_PATH_OPTIONS = ("-o", "--paint", "--base", "--resume")


def cli_argv(example: dict, folder: Path) -> list[str]:
    """The example's argv with scene paths made absolute and tiny defaults added where the example has none
    (``--res 16x16``, 2 spp, ``--caches 0`` for an edit): the door is the option values, not a long render."""
    argv = list(example["argv"])
    command = argv[0]
    if argv[1].startswith("scenes"):
        argv[1] = str(ROOT / argv[1]) if argv[1] != "scenes" else str(SCENES)
    elif argv[1] == "README.md":
        argv[1] = str(folder / "README.md")
    extra = {"render": {"--res": "16x16", "--spp": "2", "--caches": "8", "--no-progress": None},
             "compare": {"--res": "16x16", "--ref-spp": "2", "--caches": "8", "--no-progress": None},
             "edit": {"--res": "16x16", "--caches": "0", "--paint": "dot.json", "-o": "newdir"},
             "studio": {"--res": "16x16", "--caches": "0", "--token": "fuzz-token-0123"}}.get(command, {})
    for name, value in extra.items():
        if name not in argv:
            argv += [name] if value is None else [name, value]
    return argv


def check_cli(example: dict, folder: Path) -> Result:
    """Door 4: one sub-command's options (the studio's server is not started: ``serve`` is replaced by a
    stand-in that returns once the options are validated)."""
    work = folder / "cli"
    work.mkdir(parents=True, exist_ok=True)
    _cli_workdir(work)
    argv = cli_argv(example, work)
    served = cli.serve_studio
    cli.serve_studio = lambda config, show_hint=True: 0
    try:
        result = run_cli(argv, work, cwd=work)
    finally:
        cli.serve_studio = served
    return result


# --- door 5: studio messages ---------------------------------------------------------------------------
def _message_text(example: dict) -> str:
    if "text" in example:
        return example["text"]
    return json.dumps(example["message"])


def _check_parsed(msg: dict) -> str | None:
    try:
        json.dumps(msg, allow_nan=False)
    except (TypeError, ValueError) as exc:
        return f"a parsed message that is not plain finite JSON: {exc}"
    if msg.get("type") == "stroke":
        nums = [c for p in msg["points"] for c in p] + [msg["radius"], msg["hardness"], msg["exposure"]]
        if not all(isinstance(v, float) and math.isfinite(v) for v in nums):
            return "a parsed stroke with non-finite numbers"
    return None


def check_studio(example: dict, folder: Path) -> Result:
    """Door 5: a client WebSocket message through :func:`parse_client_message` (and, for ``through_socket``,
    through the server on a fake state: the socket answers an error or acts, and still answers a ping)."""
    text = _message_text(example)
    try:
        msg = parse_client_message(text)
    except MessageError as exc:
        s = str(exc)
        if not exc.where.startswith("message") or "\n" in s:
            return Result("studio", "refused", "bad message", s)
        result = Result("studio", "refused", None, s)
    except Exception:  # noqa: BLE001 -- not a MessageError: the finding
        return Result("studio", "internal error", "internal error", traceback.format_exc()[-3000:])
    else:
        why = _check_parsed(msg)
        result = Result("studio", "accepted", "nan output" if why else None, why or "")
    if example.get("through_socket") and result.finding is None:
        result = _through_socket(text, folder, result)
    return result


def _through_socket(text: str, folder: Path, parsed: Result) -> Result:
    """Send ``text`` to a studio server on :class:`tests.studio_fakes.FakeState` (as tests/test_studio_server.py
    does), then a ping: a refused message must come back as an ``error``, and the socket must stay open."""
    token = "fuzz-token-0123456789"
    cfg = StudioConfig(scene=SCENES / "cornell.xml", outdir=folder / "studio", token=token)
    app = make_app(cfg, state_factory=lambda c, progress=None: FakeState(c, progress=progress),
                   verify_factory=FakeVerifyJob)
    seen = []
    try:
        with _time_limit(60), TestClient(app, base_url="http://127.0.0.1:8765") as client, \
                client.websocket_connect(f"ws://127.0.0.1:8765/ws?token={token}") as ws:
            while True:                                # greeting: hello, before, state
                m = ws.receive()
                if m.get("bytes") is not None and b'"state"' in m["bytes"][:200]:
                    break
            ws.send_text(text)
            ws.send_text('{"type": "ping"}')
            while True:
                m = ws.receive()
                if m.get("type") == "websocket.close":
                    return Result("studio", parsed.outcome, "internal error", f"socket closed: {m}")
                if m.get("text") is None:
                    continue
                body = json.loads(m["text"])
                seen.append(body.get("type"))
                if body.get("type") == "pong":
                    break
    except Hang as exc:
        return Result("studio", "hang", "hang", f"{exc}; seen {seen}")
    except Exception:  # noqa: BLE001 -- the server failing is the finding
        return Result("studio", parsed.outcome, "internal error", traceback.format_exc()[-3000:])
    if parsed.outcome == "refused" and "error" not in seen:
        return Result("studio", parsed.outcome, "bad message", f"a refused message got no error back; seen {seen}")
    return Result("studio", parsed.outcome + " (socket)", None, parsed.detail)


DOORS = {"scene": check_scene, "paint": check_paint, "strokes": check_strokes, "cli": check_cli,
         "studio": check_studio}


def check(door: str, example: dict, folder: Path, **kw) -> Result:
    """Run ``example`` through ``door`` in the fresh folder ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    return DOORS[door](example, folder, **kw)


# --- regressions ---------------------------------------------------------------------------------------
def save_regression(folder: Path, door: str, example: dict, result: Result, *, note: str = "") -> Path:
    """Write a finding as a regression case ``folder/<door>_<hash>.json`` (the example as drawn, what it did,
    and a note); replayed by tests/test_fuzz.py."""
    folder.mkdir(parents=True, exist_ok=True)
    text = json.dumps(example, sort_keys=True)
    name = f"{door}_{zlib.crc32(text.encode()):08x}.json"
    path = folder / name
    path.write_text(json.dumps({"door": door, "example": example, "found": asdict(result), "note": note},
                               indent=1) + "\n")
    return path


def load_regression(path: Path) -> tuple[str, dict]:
    data = json.loads(Path(path).read_text())
    return data["door"], data["example"]
