"""Scene loading and validation: what a matedit scene may contain (DESIGN.md section 3).

A scene is one Mitsuba 3 XML file. :func:`load_scene` checks it in two passes and refuses anything outside
the Phong scene with a :class:`~matedit.core.errors.UserError` naming ``file:line``, the element and the fix:
1. on the XML, before Mitsuba sees it: well-formedness, the allowed plugin types, every shape has a BSDF,
   the sensor/film/filter the fast path assumes, constant Phong parameters (kd + ks <= 1, alpha > 0),
   medium parameters, every number finite and within single precision, referenced files exist, PLY meshes'
   faces index their own vertices (:func:`ply_face_index_range`);
2. on the loaded scene: every shape, light and the camera within :data:`MAX_EXTENT` of the origin, textured
   Phong parameters (bitmap texels, per-vertex attributes), that every
   translucent shape is closed (vertices merged by position first, since UV seams split them), and that no
   point or spot light lies inside an object (:func:`lights_inside_shapes`: a ray-parity test).

The scene is loaded with ``optimize=False``: Mitsuba's default merges meshes that share an equal BSDF into
one shape, which would fuse objects the editor must keep apart (DESIGN.md section 2).
"""
from __future__ import annotations

import hashlib
import os
import re
import warnings
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError

from . import phong
from .diagnostics import warn_unlit
from .lights import PointLight, scene_lights
from .variant import use_variant

# --- what a scene may contain -------------------------------------------------------------------------
#: Allowed ``type`` values per plugin tag. Elements not listed here (and not property tags) are refused.
ALLOWED_PLUGINS: dict[str, tuple[str, ...]] = {
    "sensor": ("perspective",),
    "film": ("hdrfilm",),
    "rfilter": ("box",),
    "sampler": ("independent", "stratified", "multijitter"),
    # The renderers choose their own integrators; a scene may name one for plain Mitsuba use.
    "integrator": ("path", "volpath"),
    "emitter": ("point", "spot"),
    "bsdf": ("phong", "null"),
    "shape": ("obj", "ply", "rectangle", "cube", "sphere", "disk"),
    "medium": ("homogeneous",),
    "phase": ("isotropic",),
    "texture": ("bitmap", "mesh_attribute"),
}
#: Property and transform tags (no ``type``).
PROPERTY_TAGS = frozenset({
    "float", "integer", "boolean", "string", "rgb", "spectrum", "point", "vector", "ref", "default",
    "transform", "translate", "rotate", "scale", "matrix", "lookat",
})
CLOSED_ANALYTIC_SHAPES = ("sphere", "cube")
#: The light-inside-an-object test (:func:`lights_inside_shapes`): rays cast from each light, the most surface
#: crossings followed along one ray, and the fraction of rays that must cross a shape an odd number of times
#: for the light to count as inside it (an open plane is crossed by fewer than half of them).
INSIDE_RAYS = 64
INSIDE_MAX_CROSSINGS = 64
INSIDE_FRACTION = 0.9
#: Largest film side, from the scene file or ``--res`` (a 16384^2 RGB float film is 3 GiB).
MAX_RESOLUTION = 16384
#: Largest magnitude of a scene number: the renderers compute in single precision, so a larger value
#: (``1e39``) would turn into Inf on loading.
MAX_NUMBER = float(np.finfo(np.float32).max)
#: Largest distance (scene units) of a shape's bounds, a light or the camera from the origin. Single
#: precision has a spacing of 64 units there already, and squared distances and areas of larger scenes
#: overflow it (a surface area of Inf makes the radiance caches' placement fail).
MAX_EXTENT = 1e9
#: Property elements whose attributes hold numbers, and those attributes.
_NUMERIC = {"float": ("value",), "integer": ("value",), "rgb": ("value",), "spectrum": ("value",),
            "point": ("value", "x", "y", "z"), "vector": ("value", "x", "y", "z"),
            "translate": ("value", "x", "y", "z"), "scale": ("value", "x", "y", "z"),
            "rotate": ("value", "x", "y", "z", "angle"), "matrix": ("value",),
            "lookat": ("origin", "target", "up")}
HINTS = {
    "emitter": "use a point or spot light (delta lights, as shadow maps assume)",
    "bsdf": "use the phong BSDF (kd, ks, alpha); null only as the boundary of a translucent object",
    "shape": "use an obj, ply, rectangle, cube, sphere or disk shape",
    "texture": "use a bitmap (over UVs) or mesh_attribute (per vertex) texture",
    "medium": "use a homogeneous medium as the interior of a closed shape with a null BSDF",
}


# --- a small XML tree that keeps line numbers ----------------------------------------------------------
@dataclass
class Node:
    tag: str
    attrib: dict[str, str]
    line: int
    children: list["Node"] = field(default_factory=list)

    def get(self, key, default=None):
        return self.attrib.get(key, default)

    def props(self, tag=None):
        """Direct children that are named properties (``<float name=...>`` ...), by name."""
        return {c.get("name"): c for c in self.children
                if c.get("name") is not None and (tag is None or c.tag == tag)}

    def iter(self):
        yield self
        for c in self.children:
            yield from c.iter()

    def to_xml(self, indent=0) -> str:
        attrs = "".join(f" {k}={quoteattr(v)}" for k, v in self.attrib.items())
        pad = "    " * indent
        if not self.children:
            return f"{pad}<{self.tag}{attrs}/>"
        inner = "\n".join(c.to_xml(indent + 1) for c in self.children)
        return f"{pad}<{self.tag}{attrs}>\n{inner}\n{pad}</{self.tag}>"


def parse_xml(path: Path) -> Node:
    """Parse ``path`` into a :class:`Node` tree with line numbers (UserError if not well-formed)."""
    stack: list[Node] = []
    root: list[Node] = []
    parser = xml.parsers.expat.ParserCreate()

    def start(tag, attrib):
        node = Node(tag, dict(attrib), parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(node)
        stack.append(node)

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except xml.parsers.expat.ExpatError as exc:
        raise UserError(f"{path}:{exc.lineno}", f"the file is not well-formed XML ({exc})",
                        "fix the XML syntax at that line") from None
    return root[0]


# --- values --------------------------------------------------------------------------------------------
def _floats(text: str, where: str, name: str) -> np.ndarray:
    """The numbers of a property's value (at least one: an empty or blank value is refused)."""
    try:
        v = np.array([float(v) for v in re.split(r"[,\s]+", text.strip()) if v], dtype=np.float64)
    except ValueError:
        raise UserError(where, f"'{name}' has a value that is not a number: '{text}'",
                        "write numbers, e.g. value=\"0.5, 0.2, 0.1\"") from None
    if v.size == 0:
        raise UserError(where, f"'{name}' has an empty value ('{text}')",
                        "write a number, e.g. value=\"0.5\" (or value=\"0.5, 0.2, 0.1\" for a colour)")
    return v


class _Resolver:
    """Resolves ``$name`` parameters from ``<default>`` elements, as Mitsuba does."""

    def __init__(self, root: Node, path: Path):
        self.path = path
        self.defaults = {c.get("name"): c.get("value") for c in root.children if c.tag == "default"}

    def where(self, node: Node) -> str:
        return f"{self.path}:{node.line}"

    def value(self, node: Node, key: str = "value") -> str | None:
        v = node.get(key)
        if v is None:
            return None
        return re.sub(r"\$(\w+)", lambda m: self.defaults.get(m.group(1), m.group(0)), v)

    def color(self, node: Node, name: str) -> np.ndarray:
        c = _floats(self.value(node) or "", self.where(node), name)
        if c.size not in (1, 3):
            raise UserError(self.where(node), f"'{name}' needs 1 or 3 values, got {c.size}",
                            "write value=\"r, g, b\"")
        return np.broadcast_to(c, 3).copy()


# --- pass 1: the XML -----------------------------------------------------------------------------------
@dataclass
class SceneDescription:
    """What validation learnt from the XML: kept to report errors with lines after loading."""
    path: Path
    root: Node
    assets: list[Path]
    lines_by_id: dict[str, int]

    @property
    def has_media(self) -> bool:
        """True if the scene holds a medium (a translucent object); see :mod:`reference.media`."""
        return any(n.tag == "medium" for n in self.root.iter())


def describe_scene(path) -> SceneDescription:
    """Parse and validate the XML of a scene (pass 1); see the module docstring."""
    path = Path(path)
    if not path.is_file():
        raise UserError(path, "scene file not found", "check the path (scenes are in scenes/)")
    root = parse_xml(path)
    r = _Resolver(root, path)
    if root.tag != "scene":
        raise UserError(r.where(root), f"the root element is <{root.tag}>, not <scene>",
                        'start the file with <scene version="3.0.0">')
    ids = {n.get("id"): n for n in root.iter() if n.get("id")}
    for node in root.iter():              # numbers first: a NaN must not pass a range check by comparing false
        if node.tag in _NUMERIC:
            _check_finite(node, r)
        if node.tag == "ref" and node.get("id") not in ids:          # before a shape reads its references
            raise UserError(r.where(node), f"<ref id=\"{node.get('id')}\"> names no element",
                            "give the referenced element that id, or fix the reference")
    assets: list[Path] = []
    sensors = []
    for node in root.iter():
        where = r.where(node)
        if node is root:
            continue
        if node.tag in PROPERTY_TAGS:
            continue
        if node.tag not in ALLOWED_PLUGINS:
            raise UserError(where, f"element <{node.tag}> is not allowed in a matedit scene",
                            "remove it (allowed: " + ", ".join(sorted(ALLOWED_PLUGINS)) + " and properties)")
        kind = r.value(node, "type")
        if kind not in ALLOWED_PLUGINS[node.tag]:
            raise UserError(where, f"<{node.tag} type=\"{kind}\"> is not allowed",
                            HINTS.get(node.tag, "use one of: " + ", ".join(ALLOWED_PLUGINS[node.tag])))
        if node.tag == "sensor":
            sensors.append(node)
        for name, prop in node.props("string").items():
            if name == "filename":
                asset = (path.parent / r.value(prop)).resolve()
                if not asset.is_file():
                    raise UserError(where, f"<{node.tag} type=\"{kind}\"> refers to a missing file "
                                    f"'{r.value(prop)}' ({asset})",
                                    "put the file there (paths are relative to the scene file)")
                assets.append(asset)
                if node.tag == "shape":
                    _check_mesh_file(node, asset, where)
        if node.tag == "bsdf" and kind == "phong":
            _check_phong_constants(node, r)
        if node.tag == "medium":
            _check_medium(node, r)
        if node.tag == "shape":
            _check_shape(node, r, ids)
    if len(sensors) != 1:
        raise UserError(path, f"the scene has {len(sensors)} sensors",
                        "give it exactly one <sensor type=\"perspective\"> with an hdrfilm and a box rfilter")
    film = [c for c in sensors[0].children if c.tag == "film"]
    rfilters = [c for c in film[0].children if c.tag == "rfilter"] if film else []
    if not film or not rfilters:
        raise UserError(r.where(sensors[0]), "the sensor needs an <film type=\"hdrfilm\"> with an explicit "
                        "<rfilter type=\"box\"/> (Mitsuba's default filter is a Gaussian)",
                        "add <film type=\"hdrfilm\"> ... <rfilter type=\"box\"/> </film> to the sensor")
    return SceneDescription(path, root, assets, {k: v.line for k, v in ids.items()})


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
              "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def ply_face_index_range(path) -> tuple[int, int, int] | None:
    """``(vertex count, smallest, largest vertex index of any face)`` of a PLY mesh, read with NumPy.

    Mitsuba's PLY loader does not check face indices against the vertex count: an index past the end reads
    (and corrupts) memory outside the mesh, so :func:`describe_scene` checks it first. Returns None for a file
    this reader does not follow (no ``vertex``/``face`` element, faces of different vertex counts, an element
    with lists before the faces, a short file): Mitsuba's own loader judges those.
    """
    data = Path(path).read_bytes()
    end = data.find(b"end_header", 0, 1 << 20)
    if not data.startswith(b"ply") or end < 0:
        return None
    body = data[data.index(b"\n", end) + 1:]
    fmt, elements = None, []                      # elements: [name, count, [(kind, type(s), name)]]
    for line in data[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if len(w) >= 2 and w[0] == "format":
            fmt = w[1]
        elif len(w) == 3 and w[0] == "element":
            elements.append([w[1], int(w[2]) if w[2].isdigit() else -1, []])
        elif w[:1] == ["property"] and elements:
            elements[-1][2].append(("list", w[2], w[3]) if len(w) == 5 and w[1] == "list" else ("scalar", w[1], None))
    names = [e[0] for e in elements]
    if "vertex" not in names or "face" not in names or any(e[1] < 0 for e in elements):
        return None
    n_vertex = elements[names.index("vertex")][1]
    before, (_, n_face, props) = elements[:names.index("face")], elements[names.index("face")]
    if n_face == 0:
        return (n_vertex, 0, 0)
    if not props or props[0][0] != "list" or any(k != "scalar" for k, _, _ in props[1:]):
        return None
    try:
        if fmt == "ascii":
            lines = body.decode("ascii").splitlines()
            skip = sum(e[1] for e in before)
            rows = lines[skip:skip + n_face]
            k = int(rows[0].split()[0])
            table = np.array(" ".join(rows).split(), dtype=np.float64).reshape(n_face, -1)
            if not np.all(table[:, 0] == k):
                return None
            idx = table[:, 1:1 + k]
        elif fmt in ("binary_little_endian", "binary_big_endian"):
            order = "<" if fmt == "binary_little_endian" else ">"
            if any(kind != "scalar" for e in before for kind, _, _ in e[2]):
                return None
            offset = sum(e[1] * sum(np.dtype(order + _PLY_TYPES[t]).itemsize for _, t, _ in e[2]) for e in before)
            count_t, index_t = (order + _PLY_TYPES[t] for t in props[0][1:3])
            k = int(np.frombuffer(body, dtype=count_t, count=1, offset=offset)[0])
            dtype = np.dtype([("n", count_t), ("i", index_t, (max(k, 1),))]
                             + [(f"p{j}", order + _PLY_TYPES[t]) for j, (_, t, _) in enumerate(props[1:])])
            faces = np.frombuffer(body, dtype=dtype, count=n_face, offset=offset)
            if not np.all(faces["n"] == k):
                return None
            idx = faces["i"][:, :k]
        else:
            return None
    except (ValueError, KeyError, IndexError, TypeError):
        return None
    return (n_vertex, int(idx.min()), int(idx.max())) if idx.size else (n_vertex, 0, 0)


def _check_mesh_file(node: Node, asset: Path, where: str) -> None:
    """A PLY mesh's faces index existing vertices (:func:`ply_face_index_range`)."""
    if asset.suffix.lower() != ".ply" and node.get("type") != "ply":
        return
    found = ply_face_index_range(asset)
    if found is not None and (found[1] < 0 or found[2] >= found[0]):
        n, lo, hi = found
        raise UserError(where, f"the mesh '{asset.name}' has faces that refer to vertex {hi if hi >= n else lo}, "
                        f"but it has {n} vertices (indices 0 to {n - 1})",
                        "repair or re-export the mesh: every face must index one of its vertices")


def _check_film_size(desc: SceneDescription) -> None:
    """The film's own size is within :data:`MAX_RESOLUTION`, as ``--res`` is, before Mitsuba allocates it."""
    r = _Resolver(desc.root, desc.path)
    for film in (n for n in desc.root.iter() if n.tag == "film"):
        for name, p in film.props("integer").items():
            if name in ("width", "height") and not 1 <= _floats(r.value(p) or "", r.where(p), name)[0] <= MAX_RESOLUTION:
                raise UserError(r.where(p), f"the film's {name} is {r.value(p)}, outside 1..{MAX_RESOLUTION}",
                                f"give the film a {name} of at most {MAX_RESOLUTION}, or override it with --res WxH")


def _check_finite(node: Node, r: _Resolver) -> None:
    """Every number of a property element is finite: NaN or Inf in a scene is refused at load, whatever the
    parameter (a NaN albedo would otherwise reach the renderers' images)."""
    for key in _NUMERIC.get(node.tag, ()):
        text = r.value(node, key)
        if text is None:
            continue
        name = node.get("name") or node.tag
        # (spectra may be written as wavelength:value pairs)
        v = _floats(re.sub(r":", " ", text), r.where(node), name if key == "value" else f"{name}.{key}")
        if not np.all(np.isfinite(v)):
            raise UserError(r.where(node), f"<{node.tag} name=\"{name}\"> has {key}=\"{text}\", which is not a "
                            "finite number", "write finite numbers (no nan or inf)")
        if np.any(np.abs(v) > MAX_NUMBER):
            raise UserError(r.where(node), f"<{node.tag} name=\"{name}\"> has {key}=\"{text}\", beyond the "
                            f"largest single-precision number ({MAX_NUMBER:.3g}) the renderers compute with",
                            f"write numbers of magnitude at most {MAX_NUMBER:.3g}")
        if node.tag == "integer" and v.size == 1 and v[0] != int(v[0]):
            raise UserError(r.where(node), f"<integer name=\"{name}\"> has value=\"{text}\", not a whole number",
                            "write a whole number, or use <float> for this parameter")


def _check_phong_constants(node: Node, r: _Resolver) -> None:
    """kd, ks in [0, 1], kd + ks <= 1 per channel, alpha > 0 -- for parameters given as constants."""
    props = node.props()
    label = f"phong BSDF '{node.get('id', 'unnamed')}'"
    unknown = set(props) - {"kd", "ks", "alpha"}
    if unknown:
        raise UserError(r.where(node), f"{label} has unknown parameter(s) {sorted(unknown)}",
                        "phong takes kd, ks (rgb) and alpha (float)")
    consts = {}
    for name in ("kd", "ks"):
        p = props.get(name)
        if p is not None and p.tag in ("rgb", "spectrum", "float"):
            c = consts[name] = r.color(p, name)
            if np.any(c < 0) or np.any(c > 1):
                raise UserError(r.where(p), f"{label}: {name} = {c.tolist()} is outside [0, 1]",
                                f"choose {name} per channel in [0, 1]")
    if "kd" in consts and "ks" in consts:
        total = consts["kd"] + consts["ks"]
        if np.any(total > 1 + 1e-6):
            ch = "RGB"[int(np.argmax(total))]
            raise UserError(r.where(node), f"{label}: kd + ks = {np.round(total, 4).tolist()} exceeds 1 in "
                            f"channel {ch}, so it would reflect more light than it receives",
                            "lower kd or ks so that kd + ks <= 1 in every channel (matedit never rescales)")
    a = props.get("alpha")
    if a is not None and a.tag in ("float", "integer"):
        alpha = _floats(r.value(a) or "", r.where(a), "alpha")
        if alpha.size != 1 or not np.isfinite(alpha[0]) or alpha[0] <= 0:
            raise UserError(r.where(a), f"{label}: alpha = {r.value(a)} must be a number > 0",
                            "choose a Phong exponent alpha > 0 (1: broad, 1000: mirror-like)")


def _check_medium(node: Node, r: _Resolver) -> None:
    props = node.props()
    label = f"medium '{node.get('id') or node.get('name') or 'unnamed'}'"
    for name, lo, hi in (("albedo", 0.0, 1.0), ("sigma_t", 0.0, np.inf), ("scale", 0.0, np.inf)):
        p = props.get(name)
        if p is None:
            continue
        if p.tag not in ("rgb", "spectrum", "float"):
            raise UserError(r.where(p), f"{label}: {name} must be a constant (rgb or float)",
                            "give it as <rgb name=\"...\" value=\"...\"/>")
        v = r.color(p, name)
        bad = np.any(v < lo) or np.any(v > hi) or (name != "albedo" and np.any(v <= 0)) or not np.all(np.isfinite(v))
        if bad:
            rng = "in [0, 1]" if name == "albedo" else "> 0"
            raise UserError(r.where(p), f"{label}: {name} = {v.tolist()} must be {rng}",
                            f"choose {name} {rng} per channel")
        if name == "sigma_t" and p.tag in ("rgb", "spectrum") and np.any(v > 1):
            raise UserError(r.where(p), f"{label}: an RGB sigma_t must lie in (0, 1] in Mitsuba's RGB mode, "
                            f"got {v.tolist()}", "divide it by its maximum and put that in <float name=\"scale\">")
    phase = [c for c in node.children if c.tag == "phase"]
    if not phase and "sigma_t" not in props:
        raise UserError(r.where(node), f"{label} has no sigma_t", "give it <rgb name=\"sigma_t\" .../>")


def _check_shape(node: Node, r: _Resolver, ids: dict[str, Node]) -> None:
    where = r.where(node)
    kind = r.value(node, "type")
    label = f"shape '{node.get('id', kind)}'"
    bsdfs = [c for c in node.children if c.tag == "bsdf"]
    bsdfs += [ids[c.get("id")] for c in node.children if c.tag == "ref" and ids[c.get("id")].tag == "bsdf"]
    media = [c for c in node.children if c.tag == "medium"]
    media += [ids[c.get("id")] for c in node.children if c.tag == "ref" and ids[c.get("id")].tag == "medium"]
    media_names = [c.get("name") for c in node.children if c.tag in ("medium", "ref")
                   and (c.tag == "medium" or ids[c.get("id")].tag == "medium")]
    if len(bsdfs) != 1:
        raise UserError(where, f"{label} has {len(bsdfs)} BSDFs (Mitsuba would silently use a diffuse one)"
                        if not bsdfs else f"{label} has {len(bsdfs)} BSDFs",
                        "give every shape exactly one <bsdf type=\"phong\"> (or null for a translucent object)")
    is_null = r.value(bsdfs[0], "type") == "null"
    if is_null and (not media or "interior" not in media_names):
        raise UserError(where, f"{label} has a null BSDF but no interior medium",
                        "null is only allowed as the boundary of a translucent object: add "
                        "<medium type=\"homogeneous\" name=\"interior\"> or give the shape a phong BSDF")
    if media and not is_null:
        raise UserError(where, f"{label} has a medium but a {r.value(bsdfs[0], 'type')} BSDF",
                        "a translucent object needs a null BSDF (index-matched boundary)")
    if any(n != "interior" for n in media_names):
        raise UserError(where, f"{label} has an exterior medium",
                        "media are only allowed as the interior of a closed translucent shape")
    if is_null and kind in ("rectangle", "disk"):
        raise UserError(where, f"{label}: a {kind} is not closed, so it cannot bound a translucent object",
                        "use a closed shape (sphere, cube, or a watertight mesh)")
    if any(c.tag == "emitter" for c in node.children):
        raise UserError(where, f"{label} has an area emitter", "use point or spot lights")


# --- pass 2: the loaded scene --------------------------------------------------------------------------
def closed_mesh_defects(positions: np.ndarray, faces: np.ndarray, *, rel_tol: float = 1e-6) -> tuple[int, int]:
    """Count boundary and non-manifold edges of a triangle mesh after merging vertices by position.

    UV and normal seams duplicate vertices at the same position; merging them (positions quantised to
    ``rel_tol`` times the bounding-box diagonal) first is what makes a seamed but watertight mesh count
    as closed. A closed 2-manifold uses every undirected edge exactly twice.

    Returns
    -------
    (boundary_edges, nonmanifold_edges)
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return (0, 0)
    diag = float(np.linalg.norm(positions.max(0) - positions.min(0))) or 1.0
    keys = np.round(positions / (diag * rel_tol)).astype(np.int64)
    _, merged = np.unique(keys, axis=0, return_inverse=True)
    f = merged.reshape(-1)[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]  # drop collapsed triangles
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int(np.sum(counts == 1)), int(np.sum(counts > 2))


def _check_extent(scene, desc: SceneDescription) -> None:
    """Every shape's bounds, every light and the camera lie within :data:`MAX_EXTENT` of the origin (a
    transform that scales or moves them farther is refused by the element that holds it)."""
    def where(sid):
        return f"{desc.path}:{desc.lines_by_id[sid]}" if sid in desc.lines_by_id else str(desc.path)

    fix = (f"keep the scene within {MAX_EXTENT:g} units of the origin (check the transform's scale and "
           "translation, or change the scene's unit)")
    for shape in scene.shapes():
        b = shape.bbox()
        corners = np.array([list(b.min), list(b.max)], dtype=np.float64)
        area = float(np.asarray(shape.surface_area()).reshape(-1)[0]) if shape.surface_area() is not None else 0.0
        if not (np.all(np.isfinite(corners)) and np.abs(corners).max() <= MAX_EXTENT and np.isfinite(area)):
            sid = shape.id()
            raise UserError(where(sid), f"shape '{sid}' reaches {np.abs(corners).max():.3g} units from the origin "
                            f"(surface area {area:.3g}), beyond the {MAX_EXTENT:g} single precision can place", fix)
    for light in scene_lights(scene):
        if not np.abs(light.position).max() <= MAX_EXTENT:
            raise UserError(where(light.id), f"light '{light.id}' lies {np.abs(light.position).max():.3g} units from "
                            f"the origin, beyond {MAX_EXTENT:g}", fix)
    cam = np.array(scene.sensors()[0].world_transform().matrix, dtype=np.float64).reshape(4, 4)[:3, 3]
    if not np.abs(cam).max() <= MAX_EXTENT:
        sensor = scene.sensors()[0].id()
        raise UserError(where(sensor), f"the camera lies {np.abs(cam).max():.3g} units from the origin, beyond "
                        f"{MAX_EXTENT:g}", fix)


def _check_loaded(scene, desc: SceneDescription) -> None:
    _check_extent(scene, desc)
    for shape in scene.shapes():
        sid = shape.id()
        where = f"{desc.path}:{desc.lines_by_id[sid]}" if sid in desc.lines_by_id else str(desc.path)
        bsdf = shape.bsdf()
        if shape.interior_medium() is not None:
            if shape.is_mesh():
                pos = mi.TensorXf(shape.vertex_positions_buffer()).numpy()
                faces = mi.TensorXu(shape.faces_buffer()).numpy()
                boundary, nonmanifold = closed_mesh_defects(pos, faces)
                if boundary or nonmanifold:
                    raise UserError(where, f"translucent shape '{sid}' is not a closed surface: "
                                    f"{boundary} boundary edges and {nonmanifold} non-manifold edges after "
                                    "merging vertices by position, so light would leak through its holes",
                                    "close the mesh (fill its holes, e.g. trimesh.repair.fill_holes) or give it "
                                    "an opaque phong BSDF")
            continue
        if not phong.is_phong(bsdf):
            continue
        ranges = phong.parameter_ranges(bsdf, shape)
        label = f"phong BSDF of shape '{sid}'"
        bounds = (ranges.kd_min, ranges.kd_max, ranges.ks_min, ranges.ks_max, ranges.sum_max, ranges.alpha_min)
        if not all(np.all(np.isfinite(b)) for b in bounds):
            raise UserError(where, f"{label}: a kd, ks or alpha texture holds NaN or Inf values",
                            "replace the non-finite texels or vertex values with numbers in range")
        # (1e-6: vertex attributes evaluated at the corners by position carry float32 barycentric rounding)
        if min(ranges.kd_min.min(), ranges.ks_min.min()) < -1e-6 or max(ranges.kd_max.max(), ranges.ks_max.max()) > 1 + 1e-6:
            raise UserError(where, f"{label}: a kd or ks texture has values outside [0, 1]",
                            "rescale the texture into [0, 1]")
        if np.any(ranges.sum_max > 1 + 1e-6):
            raise UserError(where, f"{label}: kd + ks reaches {np.round(ranges.sum_max, 4).tolist()} "
                            "(max per channel) in its textures, above 1",
                            "lower kd or ks so that kd + ks <= 1 everywhere (matedit never rescales)")
        if not ranges.alpha_min > 0:
            raise UserError(where, f"{label}: alpha reaches {ranges.alpha_min} in its texture",
                            "keep the Phong exponent alpha > 0 everywhere")


def _ray_directions(n: int) -> np.ndarray:
    """``n`` unit directions spread evenly over the sphere (a Fibonacci lattice), (n, 3); deterministic.

    The lattice is turned by a fixed, irrational-looking rotation so that no direction runs along the axes
    (nor, then, along the faces and edges of axis-aligned boxes, which would make crossings ambiguous)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    a, b = 0.3141, 0.2718
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    return d @ (ry @ rx).T


def lights_inside_shapes(scene, *, rays: int = INSIDE_RAYS,
                         max_crossings: int = INSIDE_MAX_CROSSINGS) -> list[tuple[str, str, np.ndarray, float]]:
    """Point and spot lights that lie inside a shape, by ray parity.

    A ray from a point inside a closed surface crosses it an odd number of times (Jordan-Brouwer), from a
    point outside an even number. Each light casts ``rays`` rays (:func:`_ray_directions`) through the
    scene with ``scene.ray_intersect``, all lights' rays in one wavefront, following each ray through up to
    ``max_crossings`` surfaces, and counts per ray how often it crosses each shape. A light is inside a shape
    when at least :data:`INSIDE_FRACTION` of its rays cross that shape an odd number of times: every ray for a
    closed shape (a few grazing ones may miscount), most rays for a nearly closed scan with small holes (the
    bunny's base), and never for an open plane (a wall is crossed only by the rays heading its way, fewer
    than half of them), so the room around the lights never counts. Nor does a closed shape that encloses
    the camera too (a room modelled as one closed box, seen from inside): the camera's position is tested
    the same way.

    Returns
    -------
    list of (light id, shape id, light position (3,), fraction of rays with odd crossings), one per
    enclosing shape, in ``scene.emitters()`` order; a light without an id is named by its kind and place
    in ``scene.emitters()`` (``unnamed point light #2``), a shape without one by its class.
    """
    lights = scene_lights(scene)
    if not lights:
        return []
    dirs = _ray_directions(rays)
    pos = np.array([light.position for light in lights], dtype=np.float64)
    # the camera casts rays too: a closed shape round the camera is the room it looks at (e.g. a cube seen
    # from inside), not an object a light could be hidden in
    cam = np.array(scene.sensors()[0].world_transform().matrix, dtype=np.float64).reshape(4, 4)[:3, 3]
    pos = np.concatenate([pos, cam[None]])
    o = np.repeat(pos, rays, axis=0)
    d = np.tile(dirs, (len(pos), 1))
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, i]) for i in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, i]) for i in range(3)]))
    active = dr.full(mi.Bool, True, len(o))
    hits = []                                    # per crossing: the shape's registry id per lane, 0: none
    for _ in range(max_crossings):
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        key = dr.select(active, dr.reinterpret_array(mi.UInt32, si.shape), 0)
        ray = mi.Ray3f(dr.select(active, si.spawn_ray(ray.d).o, ray.o), ray.d)
        dr.eval(key, ray, active)
        hits.append(key.numpy())
        if not dr.any(active):
            break
    shapes = {int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]): s for s in scene.shapes()}
    keys = np.stack(hits)                         # (crossings, lanes)
    lane = np.broadcast_to(np.arange(keys.shape[1]), keys.shape)
    hit = keys != 0
    pairs, counts = np.unique(np.stack([lane[hit], keys[hit]], axis=1), axis=0, return_counts=True)
    odd = pairs[counts % 2 == 1]
    if len(odd) == 0:
        return []
    lt_pairs, n_odd = np.unique(np.stack([odd[:, 0] // rays, odd[:, 1]], axis=1), axis=0, return_counts=True)
    inside = n_odd >= INSIDE_FRACTION * rays
    rooms = set(lt_pairs[inside & (lt_pairs[:, 0] == len(lights)), 1].tolist())
    out = []
    for (li, key), n in zip(lt_pairs[inside], n_odd[inside]):
        frac = n / rays
        if li < len(lights) and int(key) in shapes and int(key) not in rooms:
            light = lights[li]
            kind = "point" if isinstance(light, PointLight) else "spot"
            shape = shapes[int(key)]
            out.append((light.id or f"unnamed {kind} light #{li + 1}",
                        shape.id() or f"unnamed {shape.class_name()}", pos[li], float(frac)))
    return out


def _check_lights_outside(scene, desc: SceneDescription) -> None:
    """No point or spot light inside an object: its light would never leave it (or, inside a translucent
    object, would light the medium from within, which neither renderer's light model is meant for)."""
    for light_id, shape_id, p, frac in lights_inside_shapes(scene):
        line = desc.lines_by_id.get(light_id)
        where = f"{desc.path}:{line}" if line else str(desc.path)
        xyz = ", ".join(f"{v:.3g}" for v in p)
        raise UserError(where, f"light '{light_id}' at ({xyz}) lies inside the object '{shape_id}' "
                        f"({round(100 * frac)} % of {INSIDE_RAYS} rays from it cross that object's surface an "
                        "odd number of times), so the object's surface hides it",
                        f"move the light out of '{shape_id}' (its position, or a spot light's lookat origin), "
                        f"or move or shrink '{shape_id}'")


# --- loading -------------------------------------------------------------------------------------------
def parse_resolution(text: str, *, option: str = "--res") -> tuple[int, int]:
    """Parse ``WxH`` (e.g. ``512x512``) into positive integers (UserError otherwise)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0 or max(int(m.group(1)), int(m.group(2))) > MAX_RESOLUTION:
        raise UserError(f"{option} {text}", f"resolution must be WIDTHxHEIGHT with both in 1..{MAX_RESOLUTION}",
                        f"write e.g. {option} 256x256")
    return int(m.group(1)), int(m.group(2))


def _scene_text(desc: SceneDescription, res: tuple[int, int] | None) -> str:
    """The scene as XML text for ``mi.load_string``: asset paths absolute, film size overridden."""
    r = _Resolver(desc.root, desc.path)
    for node in desc.root.iter():
        if node.tag == "string" and node.get("name") == "filename":
            node.attrib["value"] = str((desc.path.parent / r.value(node)).resolve())
        if node.tag == "film" and res is not None:
            props = node.props("integer")
            for name, v in (("width", res[0]), ("height", res[1])):
                if name in props:
                    props[name].attrib["value"] = str(v)
                else:
                    node.children.insert(0, Node("integer", {"name": name, "value": str(v)}, node.line))
    return '<?xml version="1.0" encoding="utf-8"?>\n' + desc.root.to_xml()


def load_scene(path, *, res: tuple[int, int] | None = None, validate: bool = True):
    """Load and validate a matedit scene.

    Parameters
    ----------
    path : str or Path
        The scene's XML file. Relative asset paths resolve against its folder.
    res : (int, int), optional
        Film size (width, height) overriding the file's.
    validate : bool
        Run the checks of the module docstring (default True; turning them off is for tests of the
        checks themselves).

    Returns
    -------
    mitsuba.Scene
        Loaded with ``optimize=False`` (one shape per object).

    Raises
    ------
    UserError
        For anything outside the Phong scene, naming ``file:line``, the element and the fix.
    """
    if mi.variant() is None:
        use_variant()
    if res is not None and (int(res[0]) <= 0 or int(res[1]) <= 0):
        raise UserError(f"--res {res[0]}x{res[1]}", "resolution must be positive", "write e.g. --res 256x256")
    desc = describe_scene(path)
    if res is None:
        _check_film_size(desc)
    text = _scene_text(desc, res)
    try:
        scene = mi.load_string(text, optimize=False)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        raise UserError(desc.path, f"Mitsuba could not load the scene ({msg})",
                        "fix the element it names (see DESIGN.md section 3 for what a scene may hold)") from None
    if validate:
        _check_loaded(scene, desc)
        _check_lights_outside(scene, desc)
        if not scene.emitters():
            warnings.warn(f"{desc.path}: the scene has no light, so every render of it is black "
                          "(add a <emitter type=\"point\"> or \"spot\")", UserWarning, stacklevel=2)
        warn_unlit(scene, desc.path, desc.lines_by_id)     # a light aimed at nothing
    return scene


def scene_hash(path) -> str:
    """Content hash of a scene file and every file it references (meshes, textures), hex, 16 digits."""
    desc = describe_scene(path)
    h = hashlib.sha256(Path(desc.path).read_bytes())
    for asset in sorted(set(desc.assets)):
        h.update(str(os.path.relpath(asset, desc.path.parent)).encode())
        h.update(asset.read_bytes())
    return h.hexdigest()[:16]
