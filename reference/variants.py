"""Variants of a scene file: the same scene with another Phong exponent or another light distance.

The stability sweeps of ``matedit report`` and ``scripts/bench_prc.py`` (``sweeps``) render a scene with
every glossy exponent ``alpha`` of its Phong BSDFs (DESIGN.md section 3) replaced, or with its point light
moved close to the surface above it, to find where the fast path stops matching its ground truth. A
variant is an XML copy written through :func:`reference.scene.describe_scene`'s tree, with asset paths made
absolute, and deterministic content, so that its reference cache entry (keyed by
:func:`reference.scene.scene_hash`) is re-used across runs.
"""
from __future__ import annotations

import copy
from pathlib import Path

import mitsuba as mi
import numpy as np

from matedit.core.errors import UserError
from matedit.core.imageio import atomic_write

from .scene import Node, describe_scene, load_scene

__all__ = ["scene_variant", "glossy_alphas"]


def _glossy_phongs(root: Node):
    """The properties (by name) of every ``phong`` BSDF of a tree whose ``ks`` is not a constant zero."""
    for node in root.iter():
        if node.tag == "bsdf" and node.get("type") == "phong":
            props = node.props()
            ks = props.get("ks")
            if ks is not None and ks.get("value") and not any(float(v) for v in ks.get("value").replace(",", " ").split()):
                continue
            yield props


def glossy_alphas(scene_path) -> list[float]:
    """Constant ``alpha`` of every ``phong`` BSDF with non-zero ``ks`` in a scene's XML."""
    out = []
    for props in _glossy_phongs(describe_scene(scene_path).root):
        alpha = props.get("alpha")
        if alpha is not None and alpha.get("value") is not None:
            out.append(float(alpha.get("value")))
    return out


def _point_light(root: Node) -> Node | None:
    """The first point emitter's ``<point name="position">`` node of a scene tree, or None."""
    for node in root.iter():
        if node.tag == "emitter" and node.get("type") == "point":
            pos = node.props("point").get("position")
            if pos is not None:
                return pos
    return None


def _distance_up(scene_path, p) -> float | None:
    """Distance from ``p`` to the nearest surface along +y, by a Mitsuba ray."""
    scene = load_scene(scene_path, res=(8, 8))
    si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*(float(v) for v in p)), mi.Vector3f(0, 1, 0)))
    t = float(np.asarray(si.t)[0])
    return t if np.isfinite(t) and si.is_valid()[0] else None


def scene_variant(scene_path, folder, *, alpha: float | None = None, light_distance: float | None = None) -> Path:
    """A copy of a scene with every glossy exponent set to ``alpha`` and/or its point light moved up to
    ``light_distance`` from the surface above it; asset paths made absolute.

    Parameters
    ----------
    scene_path : str or Path
    folder : str or Path
        Where to write the copy (created); its name encodes the change.
    alpha : float, optional
        New ``alpha`` of every ``phong`` BSDF whose ``ks`` is not zero.
    light_distance : float, optional
        The first point light is moved along +y (up) so that the nearest surface in that direction is this
        far; a scene without a point light given as ``<point name="position">``, or with nothing above it,
        is refused.

    Returns
    -------
    Path
        The new scene file (deterministic content, so its reference cache entry is reused across runs).

    Raises
    ------
    UserError
        ``light_distance`` on a scene without such a point light, or with nothing above it.
    """
    desc = describe_scene(scene_path)
    root = copy.deepcopy(desc.root)
    src = Path(desc.path).parent
    for node in root.iter():
        if node.tag == "string" and node.get("name") == "filename":
            node.attrib["value"] = (src / node.get("value")).resolve().as_posix()
    tag = []
    if alpha is not None:
        for props in _glossy_phongs(root):
            if "alpha" in props:
                props["alpha"].attrib["value"] = f"{alpha:g}"
        tag.append(f"alpha{alpha:g}")
    if light_distance is not None:
        pos = _point_light(root)
        if pos is None:
            raise UserError(scene_path, "a light-distance variant needs a point light with <point name=\"position\">",
                            "give the scene a point light, or do not ask for a light-distance variant (the light "
                            "sweep) of this scene")
        p = np.array([float(pos.get(k, 0.0)) for k in ("x", "y", "z")])
        up = _distance_up(scene_path, p)
        if up is None:
            raise UserError(scene_path, "nothing lies above the point light, so it cannot be moved close to a surface",
                            "do not ask for a light-distance variant (the light sweep) of this scene")
        pos.attrib["y"] = repr(float(p[1] + up - light_distance))
        tag.append(f"light{light_distance:g}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f"{Path(scene_path).stem}_{'_'.join(tag) or 'copy'}.xml"
    text = root.to_xml() + "\n"
    if not out.is_file() or out.read_text() != text:
        with atomic_write(out) as tmp:
            Path(tmp).write_text(text)
    return out
