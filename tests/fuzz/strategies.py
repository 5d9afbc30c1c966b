"""Hypothesis strategies, one per input door: each draws a JSON-able *example* (a dict) that
:mod:`tests.fuzz.doors` turns into files and runs, so that a finding is saved and replayed as it was drawn.

The values mix valid and hostile ones on purpose: NaN/Inf, negative, zero, huge, the wrong type, empty,
garbage text. Only values a user could type or a file could hold; nothing that would need more memory than
the machine has once it is accepted (those limits are deliverable 2 of the issue).
"""
from __future__ import annotations

from hypothesis import strategies as st

__all__ = ["SCENES", "scene_examples", "paint_examples", "stroke_examples", "cli_examples", "studio_examples",
           "BAD_NUMBERS"]

#: The bundled scenes the scene door mutates; bunny and gallery are validated and loaded only (heavy meshes).
SCENES = ("cornell", "twins", "translucent", "bunny", "gallery")
RENDERED = ("cornell", "twins", "translucent")
RENDERS = ("approx-direct", "approx-gbuffer", "approx-full", "reference-direct")

#: Numbers as text, valid and hostile (scene attributes, CLI options).
BAD_NUMBERS = ("nan", "NaN", "inf", "-inf", "+Inf", "-1", "0", "-0", "1e30", "-1e30", "1e308", "1e400", "1e-30",
               "0.5", "1", "2", "16", "3.7", "16385", "65536", "100000", "abc", "", " ", "1, 2", "1 2 3 4",
               "0x10", "$nope", "1e", "--1", "٣", "true")

_TAGS = ("float", "integer", "rgb", "spectrum", "string", "boolean", "point", "vector", "ref", "default",
         "transform", "lookat", "bsdf", "shape", "emitter", "texture", "medium", "phase", "film", "sensor",
         "rfilter", "sampler", "integrator", "foo", "include", "alias")
_TYPES = ("phong", "null", "diffuse", "area", "point", "spot", "directional", "obj", "ply", "serialized",
          "rectangle", "cube", "sphere", "disk", "bitmap", "mesh_attribute", "checkerboard", "homogeneous",
          "heterogeneous", "hdrfilm", "box", "gaussian", "perspective", "independent", "isotropic", "path",
          "volpath", "foo", "", "$nope")
_PROP_NAMES = ("kd", "ks", "alpha", "width", "height", "filename", "to_world", "position", "intensity", "radius",
               "fov", "albedo", "sigma_t", "scale", "sample_count", "interior", "exterior", "raw", "name",
               "center", "cutoff_angle", "beam_width", "face_normals", "flip_normals", "wrap_mode", "max_depth")
_PROP_TAGS = ("float", "integer", "rgb", "string", "boolean", "point", "vector", "spectrum")
_ATTRS = ("name", "type", "id", "value", "x", "y", "z", "version", "origin", "target", "up", "angle")
#: What a referenced asset (mesh or texture) is replaced by.
ASSET_KINDS = ("missing", "empty", "garbage", "truncated", "directory", "text", "png-as-mesh", "mesh-as-png",
               "exr-nan", "exr-inf", "exr-negative", "exr-huge", "png-16bit", "png-grey", "png-palette",
               "png-1x1", "ply-nan", "ply-no-faces", "ply-bad-index", "ply-binary-bad-index", "obj-garbage")

_index = st.integers(0, 10_000)
#: Named properties a ``set`` mutation targets: (tag, name, attribute) -- the numbers that shape a render.
_TARGETS = (("float", "fov", "value"), ("float", "near_clip", "value"), ("float", "far_clip", "value"),
            ("rgb", "intensity", "value"), ("point", "position", "x"), ("point", "position", "y"),
            ("float", "alpha", "value"), ("rgb", "kd", "value"), ("rgb", "ks", "value"),
            ("rgb", "albedo", "value"), ("rgb", "sigma_t", "value"), ("float", "scale", "value"),
            ("float", "cutoff_angle", "value"), ("float", "beam_width", "value"), ("float", "radius", "value"),
            ("default", "width", "value"), ("default", "height", "value"), ("default", "spp", "value"),
            ("lookat", None, "origin"), ("lookat", None, "target"), ("lookat", None, "up"))
#: Numbers at the edges of single precision and of a sensible scene.
_NUMBERS = ("1e39", "-1e39", "3.4e38", "1e9", "1e10", "1e-45", "179.9", "90", "0.001", "1e6, 0, 0", "0, 0, 0",
            "1, 1, 1", "0, 1e30, 0", "0, 0, 10", "0, 10, 0")


def _mutation():
    return st.one_of(
        st.fixed_dictionaries({"op": st.just("number"), "at": _index, "key": _index,
                               "component": st.integers(-1, 3), "value": st.sampled_from(BAD_NUMBERS)}),
        st.fixed_dictionaries({"op": st.sampled_from(("remove", "duplicate", "empty")), "at": _index}),
        st.fixed_dictionaries({"op": st.just("rename"), "at": _index, "tag": st.sampled_from(_TAGS)}),
        st.fixed_dictionaries({"op": st.just("type"), "at": _index, "type": st.sampled_from(_TYPES)}),
        st.fixed_dictionaries({"op": st.just("attr"), "at": _index, "attr": st.sampled_from(_ATTRS),
                               "value": st.one_of(st.none(), st.sampled_from(BAD_NUMBERS + _TYPES + _PROP_NAMES))}),
        st.fixed_dictionaries({"op": st.just("add"), "at": _index, "tag": st.sampled_from(_PROP_TAGS),
                               "name": st.sampled_from(_PROP_NAMES),
                               "value": st.sampled_from(BAD_NUMBERS + ("meshes/blob.ply", "0.2, 0.3, 0.4"))}),
        st.fixed_dictionaries({"op": st.just("ref"), "at": _index,
                               "id": st.sampled_from(("nope", "", "light", "camera", "floor_bsdf", "floor"))}),
        st.fixed_dictionaries({"op": st.just("set"), "prop": st.sampled_from(_TARGETS),
                               "value": st.sampled_from(BAD_NUMBERS + _NUMBERS)}),
        st.fixed_dictionaries({"op": st.just("transform"), "at": _index,
                               "kind": st.sampled_from(("scale", "translate", "rotate", "matrix")),
                               "value": st.sampled_from(BAD_NUMBERS + _NUMBERS)}),
        st.fixed_dictionaries({"op": st.just("asset"), "at": _index, "what": st.sampled_from(("mesh", "texture")),
                               "kind": st.sampled_from(ASSET_KINDS), "seed": st.integers(0, 2**16)}),
    )


@st.composite
def scene_examples(draw, scenes=SCENES):
    """A bundled scene, 1-3 mutations of its XML, and how it is run (a tiny render, or load only)."""
    scene = draw(st.sampled_from(scenes))
    render = draw(st.sampled_from(RENDERS)) if scene in RENDERED else "load"
    return {"scene": scene, "render": render, "mutations": draw(st.lists(_mutation(), min_size=1, max_size=3))}


#: Paint image: what the file holds.
PAINT_FORMATS = ("png", "truncated", "garbage", "empty", "huge-header", "jpeg", "bmp", "gif", "tiff", "webp",
                 "exr", "text", "directory")
#: Hand-encoded PNG colour types (0 grey, 2 RGB, 3 palette, 4 grey+alpha, 6 RGBA) and bit depths.
PNG_TYPES = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
PIL_MODES = ("1", "L", "LA", "P", "PA", "RGB", "RGBA", "I;16", "I", "F", "CMYK", "YCbCr", "La", "RGBa") + ("RGBA",) * 6
ALPHAS = ("zero", "full", "random", "half", "one-pixel", "edge", "below-threshold", "nan-threshold")
SIZES = ((16, 16), (16, 16), (16, 16), (1, 1), (15, 16), (16, 15), (32, 32), (16, 17), (1, 16), (3000, 1))


@st.composite
def paint_examples(draw):
    """A paint image (a PIL mode or a hand-encoded PNG colour type and bit depth, size, alpha pattern, file
    format or corruption), its suffix, an optional ``--base`` and ``--alpha-threshold``."""
    encoder = draw(st.sampled_from(("pil", "png")))
    if encoder == "pil":
        mode = draw(st.sampled_from(PIL_MODES))
    else:
        ctype = draw(st.sampled_from(sorted(PNG_TYPES)))
        mode = [ctype, draw(st.sampled_from(PNG_TYPES[ctype]))]
    return {
        "encoder": encoder, "mode": mode, "size": list(draw(st.sampled_from(SIZES))),
        "alpha": draw(st.sampled_from(ALPHAS)), "colour": draw(st.sampled_from(("random", "black", "white", "grey"))),
        "format": draw(st.sampled_from(PAINT_FORMATS[:1] * 6 + PAINT_FORMATS[1:])),
        "suffix": draw(st.sampled_from((".png",) * 8 + (".PNG", ".jpg", "", ".json", ".tif", ".exr"))),
        "base": draw(st.sampled_from((None, None, "same", "painted", "other-size", "garbage", "missing", "rgba"))),
        "alpha_threshold": draw(_mostly(st.sampled_from((0.5, 1.0, 0.25)),
                                        st.sampled_from((1e-9, 0.0, -1.0, 2.0, "nan", "inf")))),
        "seed": draw(st.integers(0, 2**16)),
    }


# --- stroke JSON and stroke logs -----------------------------------------------------------------------
_JUNK = st.sampled_from((None, True, False, 0, -1, 1, 2.5, -2.5, 1e308, -1e308, "nan", "inf", "-inf", "", "x",
                         "#cc2010", [], {}, [1], [[1, 2]], {"a": 1}, 10**30, "direct", "local", 0.5,
                         "\ud800", "a\x00b", "floor\n", 10**400))


def _mostly(valid, junk=_JUNK):
    """Valid values five times in six (so that whole strokes and logs are accepted often enough to reach
    the code behind the checks), hostile ones otherwise."""
    return st.one_of(valid, valid, valid, valid, valid, junk)
_COORD = st.one_of(st.floats(-40, 60), st.sampled_from((0.0, 15.99, 16.0, 1e308, -1e308, 1e30, "nan", "inf", -0.0)))
_POINTS = st.one_of(st.lists(st.lists(_COORD, min_size=2, max_size=2), min_size=1, max_size=6),
                    st.lists(st.lists(_COORD, min_size=0, max_size=3), max_size=3),
                    st.just("huge"), _JUNK)
_COLOR = st.one_of(st.sampled_from(("#cc2010", "#000000", "#ffffff", "#FFF", "cc2010", "#gg0000", " #cc2010 ",
                                    "#cc20100", "#cc201", "red", "")), _JUNK)


def _maybe(d: dict, draw, optional=()):
    """``d`` with keys dropped (optional keys often, required ones sometimes) and sometimes an extra key."""
    out = {}
    for k, v in d.items():
        drop = draw(st.integers(0, 19))
        if (k in optional and drop < 12) or drop == 0:
            continue
        out[k] = v
    if draw(st.integers(0, 9)) == 0:
        out[draw(st.sampled_from(("extra", "Points", "colour", "size", "version")))] = draw(_JUNK)
    return out


@st.composite
def brush_strokes(draw):
    """One stroke of the stroke-JSON format (edit/paint.py) with every field drawn valid or hostile."""
    d = {"points": draw(_mostly(st.lists(st.lists(st.floats(-4, 20), min_size=2, max_size=2), min_size=1, max_size=5),
                                _POINTS)),
         "radius": draw(_mostly(st.floats(0.5, 8), st.sampled_from((0, -1, 1e308, 1e-300, "nan", "inf", 10**400)))),
         "color": draw(_mostly(st.sampled_from(("#cc2010", "#20a0c0", "#808080")), _COLOR)),
         "hardness": draw(_mostly(st.floats(0, 1), st.sampled_from((-0.1, 1.1, "nan", 1e-300)))),
         "exposure": draw(_mostly(st.floats(0.01, 100), st.sampled_from((0, -1, 1e-300, 1e308, "nan"))))}
    return _maybe(d, draw, optional=("hardness", "exposure"))


_PAINT_REF = st.sampled_from(("dot.json", "dot.png", "missing.png", "log.json", "sub", "", "../dot.json",
                              "nan.json", "dot.PNG", "empty.json"))


@st.composite
def log_items(draw):
    if draw(st.integers(0, 4)) == 0:
        item = {"undo": draw(st.one_of(st.integers(-2, 4), st.sampled_from((1.0, 1.5, "1", 10**30, "nan")), _JUNK))}
        if draw(st.integers(0, 5)) == 0:
            item["mode"] = "direct"
        return item
    d = {"paint": draw(_mostly(st.one_of(st.sampled_from(("dot.json", "dot.png")), st.lists(brush_strokes(), min_size=1, max_size=3)),
                               st.one_of(_PAINT_REF, brush_strokes(), _JUNK))),
         "mode": draw(_mostly(st.sampled_from(("direct", "indirect", "auto")), st.sampled_from(("translucent", "DIRECT")))),
         "reach": draw(_mostly(st.sampled_from(("local", "object", "material")), st.just("global"))),
         "feather": draw(_mostly(st.floats(0, 20), st.sampled_from((-1, "nan", 1e308, 10**400)))),
         "source": draw(_mostly(st.sampled_from(("floor", "box")), st.just("nope"))),
         "alpha_threshold": draw(_mostly(st.sampled_from((0.5, 1.0)), st.sampled_from((0.0, 1e-9, 2, "nan")))),
         "base": draw(_mostly(st.just("base.png"), st.sampled_from(("missing.png", "dot.json")))),
         "refine": draw(_mostly(st.integers(0, 3), st.sampled_from((-1, 101, 1.0, 10**30)))),
         "id": draw(_mostly(st.text(max_size=8)))}
    if d["paint"] != "dot.png" and draw(st.integers(0, 4)):
        del d["base"]                                  # (a base is for image paints: mostly left out otherwise)
    return _maybe(d, draw, optional=tuple(d)[1:])


@st.composite
def stroke_examples(draw):
    """A stroke log (edit/strokes.py) or a stroke JSON paint, as the file ``--paint`` reads: its JSON
    value (with NaN written as JSON's NaN token), or a hostile file (deep nesting, not UTF-8, empty)."""
    kind = draw(st.sampled_from(("log", "log", "log", "strokes", "strokes-object", "junk", "deep", "bytes")))
    if kind == "log":
        items = draw(_mostly(st.lists(log_items(), min_size=1, max_size=3), st.just([])))
        data = {"strokes": items}
        if draw(st.integers(0, 5)) == 0:
            data[draw(st.sampled_from(("version", "exposure", "extra")))] = draw(_JUNK)
    elif kind == "strokes":
        data = draw(st.lists(brush_strokes(), min_size=0, max_size=4))
    elif kind == "strokes-object":
        data = {"strokes": draw(st.lists(brush_strokes(), min_size=0, max_size=3))}
    elif kind == "junk":
        data = draw(_JUNK)
    elif kind == "deep":
        data = draw(st.sampled_from((100, 2000, 200_000)))
    else:
        data = draw(st.sampled_from(("\xff\xfe", "", "{", "[{\"points\": [[1, 2]]", "NaN", "\x00" * 8)))
    return {"kind": kind, "data": data, "suffix": draw(st.sampled_from((".json",) * 10 + (".JSON", ".png"))),
            "nan": draw(st.booleans())}


# --- CLI options ---------------------------------------------------------------------------------------
_RES = ("16x16", "16x16", "8x12", "0x16", "16x0", "-16x16", "16X16", " 16x16 ", "16x16x16", "16", "16.5x16",
        "100000x16", "16384x0", "x16", "abc", "", "٣x٣", "1e2x16", "16x16 ")
_OUT = ("file.exr", "nested/missing/dir/out.exr", "existing.exr", "adir", "adir/", "out.png", "out", "",
        "afile/out.exr", "/proc/matedit-fuzz/out.exr", "out.EXR", "-", "nan.exr", ".exr")
_INT = ("0", "1", "2", "3", "8", "-1", "abc", "1.5", "1e3", "", "nan", "99999999999999999999", " 2", "٢", "0x8")
_FLOAT = ("1", "0.5", "2", "0", "-1", "nan", "inf", "-inf", "1e-300", "1e300", "1e400", "abc", "", "0x1p-3")
_SCENE = ("scenes/cornell.xml",) * 6 + ("scenes/missing.xml", "scenes", "README.md", "scenes/meshes/blob.ply", "")

#: Per sub-command: option -> values (text as typed). Values that would make a valid run take long are left
#: out (they are the resource limits' business, and would stall the fuzzer).
CLI_OPTIONS = {
    "render": {"--method": ("approx", "approx", "reference", "mitsuba", ""),
               "--stage": ("direct", "gbuffer", "shadow", "full", "indirect1", "translucent", "indirect", "albedo",
                           "", "DIRECT"),
               "--spp": _INT, "--time-budget": _FLOAT, "--exposure": _FLOAT, "--seed": _INT + ("4294967296",),
               "--res": _RES, "-o": _OUT, "--caches": ("8", "16", "7", "0", "-8", "abc", "1000001", "2000000"),
               "--subpixel": ("1", "2", "0", "17", "1000", "abc"), "--shadow-res": ("64", "128", "3", "0", "100000"),
               "--pcf-radius": ("0", "1", "9", "-1", "100"), "--placement": ("uniform", "adaptive", "random", ""),
               "--variant": ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb", "nope", ""),
               "--overwrite": None, "--no-progress": None, "--workers": ("0", "-1", "abc"),
               "--connect-timeout": _FLOAT},
    "compare": {"--stage": ("direct", "gbuffer", "shadow", "full", "nope"), "--ref-spp": _INT,
                "--exposure": _FLOAT, "--seed": _INT, "--res": _RES, "-o": _OUT,
                "--caches": ("8", "0", "abc"), "--subpixel": ("1", "0", "17"), "--overwrite": None,
                "--no-progress": None, "--variant": ("llvm_ad_rgb", "nope")},
    "edit": {"--paint": ("dot.json", "dot.png", "missing.png", "adir", "log.json", "README.md", ""),
             "--alpha-threshold": _FLOAT, "--base": ("base.png", "missing.png", "dot.json"),
             "-o": ("newdir", "existing.exr", "adir", "nested/a/b", "", "scenes"),
             "--mode": ("direct", "indirect", "auto", "nope"), "--reach": ("local", "object", "material", "nope"),
             "--feather": _FLOAT, "--res": _RES, "--caches": ("0", "-1", "abc", "7"),
             "--refine": ("0", "-1", "abc", "101", "1000"), "--map-size": ("4", "3", "0", "abc", "100000"),
             "--sigma-normal": _FLOAT, "--sigma-brdf": _FLOAT, "--sigma-position": _FLOAT,
             "--verify-spp": ("2", "1", "0", "abc"), "--seed": _INT, "--exposure": _FLOAT,
             "--source": ("floor", "nope", ""), "--overwrite": None, "--variant": ("nope",)},
    "studio": {"--port": ("0", "-1", "65536", "99999", "abc", "8765"), "--host": ("127.0.0.1", "", "nope..", "::1"),
               "--res": _RES, "--caches": ("0", "8", "7", "-1", "abc", "1000001"),
               "-o": ("newdir", "existing.exr", "adir", "nested/a/b", ""), "--resume": ("adir", "missing", "existing.exr"),
               "--seed": _INT, "--refine": ("0", "-1", "abc", "101", "1000000"), "--exposure": _FLOAT,
               "--token": ("", "t", "x" * 300, "ok-token-123"), "--no-browser-hint": None,
               "--variant": ("nope", "llvm_ad_rgb")},
}


@st.composite
def cli_examples(draw, commands=tuple(CLI_OPTIONS)):
    """argv of one sub-command: its scene, then a random subset of its options with drawn values."""
    command = draw(st.sampled_from(commands))
    options = CLI_OPTIONS[command]
    names = draw(st.lists(st.sampled_from(sorted(options)), max_size=6, unique=True))
    argv = [command, draw(st.sampled_from(_SCENE))]
    for name in names:
        values = options[name]
        argv += [name] if values is None else [name, draw(st.sampled_from(values))]
    return {"argv": argv}


# --- studio messages -----------------------------------------------------------------------------------
_VALID_STROKE = {"type": "stroke", "id": "s1", "points": [[10.0, 8.0]], "radius": 3.0, "hardness": 1.0,
                 "color": "#c04020", "exposure": 1.0, "mode": "direct", "reach": "local"}
_MSG_JUNK = st.one_of(_JUNK, st.text(max_size=5), st.floats(allow_nan=True, allow_infinity=True),
                      st.integers(-2**70, 2**70), st.lists(st.floats(), max_size=3))


@st.composite
def studio_examples(draw):
    """A client WebSocket message (protocol.py): every type, each field kept, dropped, mutated or added to;
    written as JSON text (NaN tokens included) or as raw text or bytes."""
    kind = draw(st.sampled_from(("stroke",) * 4 + ("undo", "redo", "reset", "verify", "verify_cancel", "save",
                                                   "ping", "nope", "raw")))
    if kind == "raw":
        text = draw(st.sampled_from(("", "not json", "[]", "null", "1", "\"stroke\"", "{", "[" * 5000 + "]" * 5000,
                                     "{\"type\": NaN}", "\ud800", "{\"type\": \"ping\", \"type\": \"stroke\"}")))
        return {"text": text}
    msg = dict(_VALID_STROKE) if kind == "stroke" else {"type": kind}
    if kind == "verify" and draw(st.booleans()):
        msg["spp"] = draw(st.one_of(st.integers(-2, 100000), _MSG_JUNK))
    for key in list(msg):
        action = draw(st.integers(0, 9))
        if action == 0:
            del msg[key]
        elif action <= 3:
            msg[key] = draw(_MSG_JUNK)
    if kind == "stroke" and draw(st.booleans()):
        msg["points"] = draw(st.one_of(st.lists(st.lists(st.one_of(st.floats(-100, 100), _MSG_JUNK), min_size=0,
                                                         max_size=3), max_size=4),
                                       st.just([[1.0, 1.0]] * 5000)))
    if draw(st.integers(0, 5)) == 0:
        msg[draw(st.sampled_from(("feather", "source", "extra", "spp", "type")))] = draw(_MSG_JUNK)
    return {"message": msg, "through_socket": draw(st.integers(0, 7)) == 0}
