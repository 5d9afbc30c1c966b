"""The studio's WebSocket protocol (docs/studio.md): every client message validated, and the binary frames.

The browser is a client like any other: a message it sends is user input, so :func:`parse_client_message`
checks every field (type, range, no field the protocol does not define) before the server acts on it, and
names the field in its :class:`MessageError` (``message.stroke.radius``), which the server sends back as an
``error`` message while the connection stays open.

Images go to the page as binary frames (:func:`pack_frame`): a 4-byte little-endian length ``n``, ``n`` bytes
of UTF-8 JSON (the header: its ``type``, its fields and ``arrays``, the name and shape of each array), then
each array as little-endian float32, row-major, in the header's order. The page reads them into
``Float32Array`` views without a copy or a decoder (JSON of a 256x256 image would be megabytes of text).
"""
from __future__ import annotations

import json
import math
import re
import struct

import numpy as np

from edit.paint import MAX_COORDINATE, MAX_POINTS, finite_number  # the stroke format's limits (one home)
from edit.settings import MODES, REACHES
from matedit.core.errors import UserError
from matedit.core.imageio import json_safe

__all__ = ["MAX_MESSAGE_BYTES", "MAX_POINTS", "MAX_RADIUS", "MAX_FEATHER", "MAX_ID_CHARS", "SPP_RANGE",
           "CLIENT_TYPES", "WRITER_TYPES", "SOLVE_TYPES", "MessageError", "parse_client_message",
           "text_message", "error_message", "pack_frame", "unpack_frame"]

#: A text frame longer than this (bytes) is refused unread.
MAX_MESSAGE_BYTES = 1 << 20
#: Brush radius at most, pixels.
MAX_RADIUS = 512.0
#: ``feather`` at most, pixels.
MAX_FEATHER = 1000.0
#: A stroke id's length at most (characters).
MAX_ID_CHARS = 64
#: An object name's length at most (characters).
MAX_NAME_CHARS = 256
#: ``verify``'s ``spp``: from, to (inclusive).
SPP_RANGE = (4, 65536)
#: ``exposure`` at most.
MAX_EXPOSURE = 1e6

#: Every client message type.
CLIENT_TYPES = ("stroke", "undo", "redo", "reset", "verify", "verify_cancel", "save", "ping")
#: The types only the session's writer may send (docs/studio.md "One writer").
WRITER_TYPES = ("stroke", "undo", "redo", "reset", "verify", "verify_cancel", "save")
#: The types that change the edit: accepted into the log on receipt, then solved in order.
SOLVE_TYPES = ("stroke", "undo", "redo", "reset")

_HEX = re.compile(r"#[0-9a-fA-F]{6}")
_STROKE_REQUIRED = ("id", "points", "radius", "hardness", "color", "exposure", "mode", "reach")
_STROKE_OPTIONAL = ("feather", "source")
_FIELDS = {"stroke": (_STROKE_REQUIRED, _STROKE_OPTIONAL), "verify": ((), ("spp",))}
_EXAMPLE = ('{"type": "stroke", "id": "s1", "points": [[40, 60]], "radius": 8, "hardness": 1, '
            '"color": "#cc2010", "exposure": 1, "mode": "direct", "reach": "local"}')


class MessageError(UserError):
    """A client message the protocol refuses; ``stroke_id`` is the refused stroke's, when it has a usable id."""

    def __init__(self, where: str, problem: str, fix: str, *, stroke_id: str | None = None):
        super().__init__(where, problem, fix)
        self.stroke_id = stroke_id


def parse_client_message(text: str | bytes) -> dict:
    """A client text frame, validated (docs/studio.md "Client -> server"), as a dict of plain values.

    A ``stroke`` comes back with ``points`` as a list of ``[x, y]`` floats, ``radius``, ``hardness``,
    ``exposure`` (and ``feather`` when given) as floats, and ``feather``/``source`` set to None when left out;
    a ``verify`` with ``spp`` None when left out.

    Raises
    ------
    MessageError
        Over :data:`MAX_MESSAGE_BYTES`, not UTF-8 JSON, not an object, an unknown ``type``, a missing or extra
        field, a value of the wrong type or out of range; ``where`` names the field
        (``message.stroke.radius``), ``stroke_id`` the stroke when its id could be read.
    """
    # (surrogatepass: a str holding a lone surrogate is measured, then refused as JSON, not a crash)
    size = len(text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text)
    if size > MAX_MESSAGE_BYTES:
        raise MessageError("message", f"{size:,} bytes, more than the {MAX_MESSAGE_BYTES:,} a message may hold",
                           f"send strokes of at most {MAX_POINTS} points")
    try:
        data = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise MessageError("message", f"not valid JSON ({exc})", f"send one JSON object, e.g. {_EXAMPLE}") from None
    if not isinstance(data, dict):
        raise MessageError("message", f"a {type(data).__name__}, not a JSON object", f"send e.g. {_EXAMPLE}")
    kind = data.get("type")
    if kind not in CLIENT_TYPES:
        raise MessageError("message.type", f"unknown message type {kind!r}", f"use one of {', '.join(CLIENT_TYPES)}")
    required, optional = _FIELDS.get(kind, ((), ()))
    sid = data.get("id") if kind == "stroke" and _stroke_id_ok(data.get("id")) else None
    where = f"message.{kind}"
    extra = sorted(set(data) - {"type", *required, *optional})
    if extra:
        allowed = ", ".join(("type",) + required + optional)
        raise MessageError(where, f"unknown field(s) {extra}", f"send only {allowed}", stroke_id=sid)
    missing = [k for k in required if k not in data]
    if missing:
        raise MessageError(f"{where}.{missing[0]}", f"missing field(s) {missing}",
                           f"send every one of {', '.join(required)}", stroke_id=sid)
    if kind == "stroke":
        return _parse_stroke(data, where, sid)
    if kind == "verify":
        spp = data.get("spp")
        lo, hi = SPP_RANGE
        if spp is not None and not (isinstance(spp, int) and not isinstance(spp, bool) and lo <= spp <= hi):
            raise MessageError(f"{where}.spp", f"{spp!r} is not a whole number from {lo} to {hi}",
                               "give the samples per pixel, e.g. 64, or leave spp out for the default")
        return {"type": kind, "spp": spp}
    return {"type": kind}


def _stroke_id_ok(v) -> bool:
    return isinstance(v, str) and 1 <= len(v) <= MAX_ID_CHARS and v.isprintable()


def _parse_stroke(d: dict, where: str, sid) -> dict:
    def fail(name, problem, fix):
        raise MessageError(f"{where}.{name}", problem, fix, stroke_id=sid)

    if sid is None:
        fail("id", f"{d['id']!r} is not a string of 1 to {MAX_ID_CHARS} printable characters",
             "give each stroke an id of its own, e.g. \"s12\"")
    pts = d["points"]
    if not isinstance(pts, list) or not 1 <= len(pts) <= MAX_POINTS:
        fail("points", f"must be a list of 1 to {MAX_POINTS} points", "send [[x, y], ...] in pixels of the render")
    for i, p in enumerate(pts):
        if not (isinstance(p, list) and len(p) == 2 and all(finite_number(c) and abs(c) <= MAX_COORDINATE for c in p)):
            fail(f"points[{i}]", f"{p!r} is not an [x, y] pair of finite numbers (|x|, |y| <= {MAX_COORDINATE:g})",
                 "send pixel coordinates of the render, origin top-left")
    r = d["radius"]
    if not (finite_number(r) and 0 < r <= MAX_RADIUS):
        fail("radius", f"{r!r} is not a number > 0 and <= {MAX_RADIUS:g}", "give the brush radius in pixels, e.g. 8")
    hd = d["hardness"]
    if not (finite_number(hd) and 0 <= hd <= 1):
        fail("hardness", f"{hd!r} is not a number from 0 to 1", "use 1 for a hard edge, lower for a soft fall-off")
    c = d["color"]
    if not (isinstance(c, str) and _HEX.fullmatch(c)):
        fail("color", f"{c!r} is not a colour #rrggbb", "send the display sRGB colour as #rrggbb, e.g. #cc2010")
    e = d["exposure"]
    if not (finite_number(e) and 0 < e <= MAX_EXPOSURE):
        fail("exposure", f"{e!r} is not a number > 0 and <= {MAX_EXPOSURE:g}",
             "send the display exposure the colour was chosen under, e.g. 1")
    if d["mode"] not in MODES:
        fail("mode", f"unknown mode {d['mode']!r}", f"use one of {', '.join(MODES)}")
    if d["reach"] not in REACHES:
        fail("reach", f"unknown reach {d['reach']!r}", f"use one of {', '.join(REACHES)}")
    f = d.get("feather")
    if f is not None and not (finite_number(f) and 0 <= f <= MAX_FEATHER):
        fail("feather", f"{f!r} is not a number from 0 to {MAX_FEATHER:g}",
             "give the fall-off width in pixels, e.g. 4, or leave feather out for the default")
    s = d.get("source")
    if s is not None and not (isinstance(s, str) and 1 <= len(s) <= MAX_NAME_CHARS and s.isprintable()):
        fail("source", f"{s!r} is not an object name (1 to {MAX_NAME_CHARS} printable characters)",
             "give the name of one of the scene's objects, or leave it out")
    return {"type": "stroke", "id": sid, "points": [[float(x), float(y)] for x, y in pts], "radius": float(r),
            "hardness": float(hd), "color": c.lower(), "exposure": float(e), "mode": d["mode"],
            "reach": d["reach"], "feather": None if f is None else float(f), "source": s}


def text_message(kind: str, **fields) -> str:
    """A server text message: ``{"type": kind, **fields}`` as JSON (numpy values converted; NaN -> null)."""
    return json.dumps(json_safe(_finite({"type": kind, **fields})), allow_nan=False, ensure_ascii=False)


def error_message(exc: UserError, *, stroke_id: str | None = None) -> str:
    """The ``error`` message of a :class:`UserError` (its ``where``, ``problem``, ``fix``; the refused stroke)."""
    sid = stroke_id if stroke_id is not None else getattr(exc, "stroke_id", None)
    fields = {"where": exc.where, "problem": exc.problem, "fix": exc.fix}
    if sid is not None:
        fields["stroke_id"] = sid
    return text_message("error", **fields)


def _finite(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN; a median of no pixel is NaN)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        return None
    return obj


def pack_frame(header: dict, arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """A binary frame (module docstring): ``header`` (with ``type``) plus ``arrays`` as float32 LE.

    The header sent gets ``arrays``: ``[{"name", "shape"}]`` in ``arrays``' order.

    Raises
    ------
    ValueError
        A header without ``type``, or an array with NaN/Inf (an image of the page is always finite).
    """
    if "type" not in header:
        raise ValueError("pack_frame: the header needs a 'type'")
    arrays = arrays or {}
    parts, meta = [], []
    for name, a in arrays.items():
        a = np.ascontiguousarray(a, dtype="<f4")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"pack_frame: array {name!r} holds NaN/Inf")
        meta.append({"name": name, "shape": list(a.shape)})
        parts.append(a.tobytes())
    head = json.dumps(json_safe(_finite({**header, "arrays": meta})), allow_nan=False,
                      ensure_ascii=False).encode("utf-8")
    return b"".join([struct.pack("<I", len(head)), head, *parts])


def unpack_frame(data: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """The header and arrays of a binary frame made by :func:`pack_frame` (the page's reader, in Python: tests).

    Raises
    ------
    ValueError
        A frame shorter than its header and arrays say, or with bytes left over.
    """
    if len(data) < 4:
        raise ValueError("unpack_frame: shorter than the 4-byte header length")
    (n,) = struct.unpack_from("<I", data, 0)
    if 4 + n > len(data):
        raise ValueError("unpack_frame: the header runs past the frame")
    header = json.loads(bytes(data[4:4 + n]).decode("utf-8"))
    offset, arrays = 4 + n, {}
    for spec in header.get("arrays", []):
        shape = tuple(int(s) for s in spec["shape"])
        count = int(np.prod(shape)) if shape else 1
        end = offset + 4 * count
        if end > len(data):
            raise ValueError(f"unpack_frame: array {spec['name']!r} runs past the frame")
        arrays[spec["name"]] = np.frombuffer(data, dtype="<f4", count=count, offset=offset).reshape(shape)
        offset = end
    if offset != len(data):
        raise ValueError(f"unpack_frame: {len(data) - offset} byte(s) after the last array")
    return header, arrays
