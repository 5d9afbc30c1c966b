"""The edited scene on disk: ``OUTDIR/scene.xml`` with its maps beside it (DESIGN.md section 6).

The XML is the input's own tree (:func:`reference.scene.describe_scene`) with, for every edited object, the
shape's BSDF replaced by a ``phong`` BSDF whose ``kd``, ``ks`` and ``alpha`` are the map's
(:class:`edit.results.ObjectMap`; a parameter uniform over the object is written as a constant):
- ``bitmap`` maps: ``bitmap`` textures -- float32 EXR files ``<object>_kd.exr``, ``<object>_ks.exr`` (RGB),
  ``<object>_alpha.exr`` (one channel ``Y``, read by ``eval_1``), ``raw`` (linear), ``wrap_mode = clamp``,
  bilinear, row ``j`` at ``v = (j + 1/2) / S``;
- ``vertex`` maps: the shape written as ``<object>.ply`` (world-space vertices, so its ``to_world`` is
  dropped; the subdivided mesh where the map lives on one, :mod:`edit.maps`) with per-vertex attributes
  ``vertex_kd``, ``vertex_ks`` (3 channels) and ``vertex_alpha`` (1) read by ``mesh_attribute`` textures.

For every translucent object whose medium an edit changed (:mod:`edit.translucent`), its ``homogeneous``
interior gets the new ``albedo`` and ``sigma_t`` (``rgb``, 9 significant digits: the float32 values read
back exactly); ``sigma_t`` is written per the medium's own ``scale`` (the renderer holds ``sigma_t * scale``),
which stays as it was while every channel of ``sigma_t / scale`` is at most 1 (Mitsuba's RGB mode reads an
``rgb`` sigma_t as a spectrum in (0, 1], :mod:`reference.scene`); otherwise the scale becomes the densest
channel's ``sigma_t`` and ``sigma_t`` the ratio (a ``scale`` that is not a number, e.g. a ``$parameter``,
is treated as 1). A medium referenced by several shapes is copied into the edited shape, so the
others keep theirs. One homogeneous medium per object: no spatially varying albedo is written.

Every other asset path is rewritten relative to ``OUTDIR`` (the input's files are referenced, not copied).
All files are written to a temporary folder beside ``OUTDIR`` and moved into place only when all succeeded.
"""
from __future__ import annotations

import copy
import os
from pathlib import Path

import mitsuba as mi
import numpy as np

from matedit.core.imageio import atomic_write, write_exr
from reference.scene import Node

__all__ = ["write_edited_scene", "bsdf_node"]


#: The map's parameters: (name, channels, the ObjectMap attribute).
_PARAMETERS = (("kd", 3, "kd"), ("ks", 3, "ks"), ("alpha", 1, "alpha_map"))


def _constant(name: str, value) -> Node:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size == 1:
        return Node("float", {"name": name, "value": f"{float(v[0]):.9g}"}, 0)
    return Node("rgb", {"name": name, "value": ", ".join(f"{float(c):.9g}" for c in v)}, 0)


def bsdf_node(bsdf_id: str, m, files: dict) -> Node:
    """A ``phong`` BSDF node for map ``m`` (``files``: parameter -> file name, or absent for a constant)."""
    node = Node("bsdf", {"type": "phong", "id": bsdf_id}, 0)
    for name, channels, attr in _PARAMETERS:
        data = getattr(m, attr).reshape(-1, channels)
        if name not in files:
            node.children.append(_constant(name, data[0]))
        elif m.kind == "bitmap":
            node.children.append(Node("texture", {"type": "bitmap", "name": name}, 0, [
                Node("string", {"name": "filename", "value": files[name]}, 0),
                Node("boolean", {"name": "raw", "value": "true"}, 0),
                Node("string", {"name": "wrap_mode", "value": "clamp"}, 0),
            ]))
        else:
            node.children.append(Node("texture", {"type": "mesh_attribute", "name": name}, 0, [
                Node("string", {"name": "name", "value": f"vertex_{name}"}, 0)]))
    return node


def _uniform(a: np.ndarray) -> bool:
    a = a.reshape(-1, a.shape[-1])
    return bool(np.all(np.abs(a - a[0]) <= 1e-6 * np.maximum(1.0, np.abs(a[0]))))


def _write_bitmap(path: Path, data: np.ndarray) -> None:
    """A float32 EXR: RGB for 3 channels, one channel ``Y`` for 1 (Mitsuba's bitmap reads it with ``eval_1``)."""
    if data.shape[-1] == 3:
        write_exr(path, data.astype(np.float32), overwrite=True)
        return
    if not np.all(np.isfinite(data)):
        raise ValueError(f"write_edited_scene: non-finite values in {path.name}")
    with atomic_write(path, overwrite=True) as tmp:
        mi.Bitmap(np.ascontiguousarray(data, dtype=np.float32)).write(tmp)


def _write_ply(path: str, shape, m) -> None:
    """The mesh (the map's subdivided one, else the shape's) with world-space vertices and per-vertex
    ``vertex_kd``, ``vertex_ks``, ``vertex_alpha``."""
    if m.mesh is not None:
        pos, faces, nrm, uv = m.mesh.positions, m.mesh.faces, m.mesh.normals, m.mesh.texcoords
    else:
        pos = mi.TensorXf(shape.vertex_positions_buffer()).numpy().reshape(-1, 3)
        faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3)
        nrm = mi.TensorXf(shape.vertex_normals_buffer()).numpy() if shape.has_vertex_normals() else None
        uv = mi.TensorXf(shape.vertex_texcoords_buffer()).numpy() if shape.has_vertex_texcoords() else None
    mesh = mi.Mesh(shape.id() or "mesh", pos.shape[0], faces.shape[0], has_vertex_normals=nrm is not None,
                   has_vertex_texcoords=uv is not None)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(pos, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    if nrm is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(nrm, np.float32).ravel())
    if uv is not None:
        params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(uv, np.float32).ravel())
    params.update()
    for name, _, attr in _PARAMETERS:
        data = np.ascontiguousarray(getattr(m, attr), np.float32)
        mesh.add_attribute(f"vertex_{name}", data.shape[-1], mi.Float(data.ravel()))
    mesh.write_ply(path)


def _medium_node(node: Node, medium) -> Node:
    """A copy of the ``<medium>`` node ``node`` with ``medium``'s albedo and sigma_t (module docstring)."""
    out = copy.deepcopy(node)
    scale_node = out.props().get("scale")
    try:
        scale = float(scale_node.get("value")) if scale_node is not None else 1.0
    except (TypeError, ValueError):
        scale = 1.0
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"write_edited_scene: medium scale {scale} is not > 0")
    sigma_t = np.asarray(medium.sigma_t, dtype=np.float64)
    if np.any(sigma_t / scale > 1.0):
        scale = float(np.max(sigma_t))
    if scale_node is None:
        scale_node = Node("float", {"name": "scale", "value": "1"}, 0)
        out.children.append(scale_node)
    scale_node.attrib["value"] = f"{scale:.9g}"
    values = {"albedo": np.asarray(medium.albedo, dtype=np.float64), "sigma_t": sigma_t / float(f"{scale:.9g}")}
    for name, v in values.items():
        if not np.all(np.isfinite(v)):
            raise ValueError(f"write_edited_scene: non-finite medium {name}")
        new = _constant(name, v)
        for k, c in enumerate(out.children):
            if c.get("name") == name:
                out.children[k] = new
                break
        else:
            out.children.insert(0, new)
    return out


def write_edited_scene(description, maps: dict, shapes: dict, outdir, *, relative_to=None,
                       media: dict | None = None) -> Path:
    """Write the edited scene and its maps into ``outdir`` (module docstring).

    Parameters
    ----------
    description : reference.scene.SceneDescription
        The input scene (its XML tree is copied, never modified).
    maps : dict of str to edit.results.ObjectMap
        Edited objects by shape id.
    shapes : dict of str to mi.Shape
        The loaded shapes by id (for per-vertex maps).
    outdir : str or Path
        Existing folder to write into (the caller checks it is empty or allowed to be overwritten).
    relative_to : str or Path, optional
        The folder the scene will finally live in (asset paths are made relative to it); default
        ``outdir``. A staging folder beside the final one gives the same relative paths.
    media : dict of str to approx.translucent_medium.TranslucentMedium, optional
        Edited media by shape id (``sigma_t`` per unit length, the scale applied; module docstring).

    Returns
    -------
    Path
        ``outdir / "scene.xml"``.
    """
    outdir = Path(outdir)
    final = Path(relative_to) if relative_to is not None else outdir
    src_dir = Path(description.path).parent
    root = copy.deepcopy(description.root)
    by_id = {n.get("id"): n for n in root.iter() if n.get("id")}
    for node in root.iter():
        if node.tag == "string" and node.get("name") == "filename":
            node.attrib["value"] = os.path.relpath((src_dir / node.get("value")).resolve(), final.resolve())
    written = []
    for name, m in maps.items():
        shape_node = by_id[name]
        files = {}
        if m.kind == "bitmap":
            for p, _, attr in _PARAMETERS:
                data = getattr(m, attr)
                if not _uniform(data):
                    files[p] = f"{name}_{p}.exr"
                    _write_bitmap(outdir / files[p], data)
                    written.append(files[p])
        else:
            files = {p: "" for p, _, _ in _PARAMETERS}
            ply = f"{name}.ply"
            with atomic_write(outdir / ply, overwrite=True) as tmp:
                _write_ply(tmp, shapes[name], m)
            shape_node.attrib["type"] = "ply"
            shape_node.children = [c for c in shape_node.children
                                   if not (c.tag == "transform" or (c.tag == "string" and c.get("name") == "filename"))]
            shape_node.children.insert(0, Node("string", {"name": "filename", "value": ply}, 0))
            written.append(ply)
        # The shape's BSDF: a child or a reference; an edited object gets its own BSDF in place.
        for k, c in enumerate(shape_node.children):
            if c.tag == "bsdf":
                shape_node.children[k] = bsdf_node(c.get("id") or f"{name}_bsdf", m, files)
                break
            if c.tag == "ref" and by_id.get(c.get("id")) is not None and by_id[c.get("id")].tag == "bsdf":
                shape_node.children[k] = bsdf_node(f"{name}_edited_bsdf", m, files)
                break
    for name, medium in (media or {}).items():
        shape_node = by_id[name]
        for k, c in enumerate(shape_node.children):
            if c.tag == "medium" and c.get("name") == "interior":
                shape_node.children[k] = _medium_node(c, medium)
                break
            if (c.tag == "ref" and c.get("name") == "interior" and by_id.get(c.get("id")) is not None
                    and by_id[c.get("id")].tag == "medium"):
                m = _medium_node(by_id[c.get("id")], medium)
                m.attrib["name"] = "interior"
                m.attrib.pop("id", None)
                shape_node.children[k] = m
                break
        else:
            raise ValueError(f"write_edited_scene: shape '{name}' has no interior medium to edit")
    text = '<?xml version="1.0" encoding="utf-8"?>\n<!-- edited by matedit edit; maps beside this file -->\n' \
        + root.to_xml() + "\n"
    target = outdir / "scene.xml"
    with atomic_write(target, overwrite=True) as tmp:
        Path(tmp).write_text(text)
    return target
