"""The editing session: an approx renderer kept warm, paint in, BRDF maps out, the preview re-shaded.

:class:`EditSession` loads a scene once, renders it with the fast path (PRC indirect light when
``caches > 0``, direct light only otherwise) and keeps every BRDF-independent result. An edit
(:meth:`EditSession.apply_paint`):
1. finds the painted objects (each pixel's majority object; background pixels are ignored),
2. solves their BRDF change -- directly (:mod:`edit.solve`) or through the surfaces that light them
   (:mod:`edit.indirect`),
3. interpolates it over the edited surface by similarity (:mod:`edit.propagate`) into a spatially varying
   map: a ``bitmap`` over UVs (rectangles, spheres, disks) or per-vertex values (meshes),
4. writes the map's values into the renderer's surface points -- the G-buffer samples and the lumitexels' hit
   records, so reflections of the edited surface change elsewhere too -- and re-renders: the lumitexels are
   re-shaded and iterated, pre-convolved and splatted again (no ray traced, no kernel compiled),
5. optionally refines: the residual of the new render at the painted pixels updates the solve (a Newton
   step on the linear model), ``refine`` times.

Maps are evaluated at the renderer's points exactly as Mitsuba evaluates them in the written scene, so the
after-render and the written scene agree: bitmaps with Mitsuba's own ``bitmap`` plugin (bilinear, clamped)
at each point's UV -- recovered from position and normal where a point set keeps none (the lumitexel hit
records: :meth:`EditSession.uv_from_geometry`) --, per-vertex maps barycentrically over the point's
triangle as ``mesh_attribute`` does (:meth:`EditSession.vertex_weights`). A map write touches only the
edited object's lanes of each point set (an in-place scatter) and only the parameters that changed.

Timing: :meth:`EditSession.clock` splits an edit into the renderer's part (the approx re-render) and the
editor's steps (``factors``, ``solve``, ``interpolate``, ``map_write``, ``resolve``, ``metrics``);
:meth:`EditSession.apply_paint` returns the split in ``EditResult.timings`` and ``scripts/bench_edit.py``
measures it warm.
"""
from __future__ import annotations

import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy.spatial import cKDTree

import reference
from approx.paraboloid import paraboloid_grid
from approx.pipeline import ApproxRenderer
from approx.prc import PRCRenderer
from approx.settings import PRCSettings
from approx.splat import shade_pairs
from matedit.core.color import display
from matedit.core.errors import UserError
from matedit.core.metrics import delta_e2000
from reference.scene import describe_scene

from . import indirect as indirect_mod
from .paint import Paint, painted_objects
from .propagate import EditSamples, Similarity, interpolate
from .results import EditResult, ObjectEdit, ObjectMap
from .solve import DEFAULT_ALPHAS, pixel_factors, solve_pixels

__all__ = ["ObjectMap", "ObjectEdit", "EditResult", "EditSession", "MODES", "BITMAP_SHAPES"]

MODES = ("direct", "indirect", "auto")
#: Shape types whose maps are bitmaps over their (unique) UVs; all others get per-vertex maps.
BITMAP_SHAPES = ("rectangle", "sphere", "disk")


def _np3(v) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).reshape(3, -1).T


class EditSession:
    """A scene open for painting (module docstring).

    Parameters
    ----------
    scene_path : str or Path
    res : (int, int), optional
        Render resolution (default: the scene's).
    caches : int
        Radiance caches of the PRC indirect light (default 12,000); 0 = direct light only.
    settings : approx.settings.ApproxSettings, optional
    prc : approx.prc.PRCSettings, optional
        Overrides ``caches`` when given.
    map_size : int
        Texels per side of bitmap maps (default 128).
    similarity : Similarity, optional
    max_edit_samples : int
        Edit samples per object at most (a seeded random subset beyond; default 4096).
    seed : int
    exposure : float
    """

    def __init__(self, scene_path, *, res=None, caches: int = 12000, settings=None, prc=None, map_size: int = 128,
                 similarity: Similarity | None = None, max_edit_samples: int = 4096, seed: int = 0,
                 exposure: float = 1.0):
        if mi.variant() is None:
            reference.use_variant()
        self.scene_path = Path(scene_path)
        t0 = time.perf_counter()
        self.scene = reference.load_scene(self.scene_path, res=res)
        self.description = describe_scene(self.scene_path)
        self.shape_types = {n.get("id"): n.get("type") for n in self.description.root.iter()
                            if n.tag == "shape" and n.get("id")}
        if prc is None and caches > 0:
            prc = PRCSettings(caches=int(caches), seed=int(seed))
        if prc is not None:
            self.renderer = PRCRenderer(self.scene, settings, prc)
            self.base = self.renderer.base
        else:
            self.renderer = self.base = ApproxRenderer(self.scene, settings)
        self.prc = prc
        self.scene_data = self.base.scene_data
        self.map_size = int(map_size)
        self.similarity = (similarity or Similarity()).validate()
        self.max_edit_samples = int(max_edit_samples)
        self.seed = int(seed)
        self.exposure = float(exposure)
        self.maps: dict[int, ObjectMap] = {}
        self._surface: dict[int, dict] = {}
        self._vertex_lookup: dict = {}
        self._pair_start = None
        self._quick_pyramid = None
        self._ids_image = None
        self._lane_cache: dict = {}
        self._clock: dict[str, float] = {}
        self._neighbour_cache: dict = {}
        if prc is not None:
            self.renderer.cold_start()
        else:
            self.base.light_samples()
        self._point_sets = self._collect_point_sets()
        # Own Python handles on the unedited values: map writes scatter into the point sets' arrays in place
        # (Dr.Jit copies an array shared with another handle before the first write, so these stay intact).
        self._original = [(type(ps.kd)(ps.kd), type(ps.ks)(ps.ks)) for ps in self._point_sets]
        self.timings = {"cold_s": time.perf_counter() - t0}

    # -- what solvers read ---------------------------------------------------------------------------

    @property
    def gbuffer(self):
        return self.base.gbuffer()

    @property
    def light_samples(self):
        return self.base.light_samples()

    @property
    def has_indirect(self) -> bool:
        return self.prc is not None

    @property
    def names(self) -> list[str]:
        return list(self.scene_data.names)

    @property
    def pair_start(self):
        if self._pair_start is None and self.has_indirect:
            self._pair_start = np.asarray(self.renderer.splat_pairs().pairs.start, dtype=np.int64)
        return self._pair_start

    def indirect_handles(self):
        """(pyramid, splat pairs) of the current indirect light, or (None, None) without PRC."""
        if not self.has_indirect:
            return None, None
        return self.renderer.indirect_pyramid(), self.renderer.splat_pairs().pairs

    def radiance(self):
        """Per G-buffer sample: the current radiance (direct + PRC indirect)."""
        direct = self.base.direct_radiance()
        if not self.has_indirect:
            return direct
        return direct + self.renderer.indirect_radiance()

    @contextmanager
    def timed(self, name: str):
        """Add the wall time of the body (device synchronised at both ends) to ``self.clock()[name]``."""
        dr.sync_thread()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dr.sync_thread()
            self._clock[name] = self._clock.get(name, 0.0) + time.perf_counter() - t0

    def clock(self, reset: bool = False) -> dict:
        """Seconds spent per step since the last reset: ``renderer`` (the approx re-render: re-shading,
        bounce iteration, pre-convolution, splatting, direct light), ``resolve`` (samples to image),
        ``factors``, ``solve``, ``interpolate``, ``map_write``, ``metrics`` (the editor's own steps)."""
        out = dict(self._clock)
        if reset:
            self._clock.clear()
        return out

    def render(self) -> np.ndarray:
        """The current image (HxWx3 linear radiance): ``full`` with PRC, else ``direct``."""
        with self.timed("renderer"):
            rad = self.radiance()
            dr.eval(rad)
        with self.timed("resolve"):
            return self.gbuffer.resolve(rad)

    def alpha_of(self, obj: int) -> float:
        if obj in self.maps:
            return float(self.maps[obj].alpha)
        table = self.scene_data.materials
        return float(np.asarray(table.alpha)[obj])

    def object_id_image(self) -> np.ndarray:
        """Each pixel's majority object id (0xFFFFFFFF on the background); the G-buffer is fixed: cached."""
        if self._ids_image is None:
            self._ids_image = self.gbuffer.object_id_image()
        return self._ids_image

    # -- point sets the maps are written into --------------------------------------------------------

    def _collect_point_sets(self):
        sets = [self.gbuffer.points]
        if self.has_indirect:
            lum = self.renderer.lumitexels()
            sets.append(lum.records.points)
            if lum.bounce_records is not lum.records:
                sets.append(lum.bounce_records.points)
        return sets

    def _record_objects(self) -> np.ndarray:
        """Object id of every lumitexel hit record (-1 where the ray escaped), cached."""
        if getattr(self, "_rec_obj", None) is None:
            ids = np.asarray(self.renderer.lumitexels().records.points.object_id, dtype=np.int64)
            self._rec_obj = np.where(ids == 0xFFFFFFFF, -1, ids)
        return self._rec_obj

    def _record_radiance(self, lum, state, records: np.ndarray) -> np.ndarray:
        """Radiance (lumitexel value: direct + iterated indirect) of some hit records, (U, 3)."""
        grid = paraboloid_grid(lum.size)
        T, M2 = grid.traced_count, lum.size * lum.size
        c, t = records // T, records % T
        o = grid.traced[t]
        full = lum.maps(state)
        out = []
        for k in range(3):
            out.append(np.asarray(dr.gather(mi.Float, full, mi.UInt32(((3 * c + k) * M2 + o).astype(np.uint32)))))
        return np.stack(out, axis=1).astype(np.float64)

    def hit_records(self):
        """The lumitexels' hit records (:class:`approx.lumitexel.HitRecords`), or None without PRC."""
        return self.renderer.lumitexels().records if self.has_indirect else None

    # -- surfaces of an object: where its map's values live -------------------------------------------

    def map_kind(self, obj: int) -> str:
        kind = self.shape_types.get(self.names[obj], "")
        return "bitmap" if kind in BITMAP_SHAPES else "vertex"

    def surface(self, obj: int) -> dict:
        """Map points of an object: position, normal, original kd/ks, valid (and uv for bitmaps)."""
        if obj in self._surface:
            return self._surface[obj]
        shape = self.scene_data.shapes[obj]
        bsdf = shape.bsdf()
        kind = self.map_kind(obj)
        if kind == "bitmap":
            s = self.map_size
            j, i = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
            uv = np.stack([((i + 0.5) / s).ravel(), ((j + 0.5) / s).ravel()]).astype(np.float32)
            si = shape.eval_parameterization(mi.Point2f(uv))
            p, n = _np3(si.p), _np3(si.sh_frame.n)
            valid = np.broadcast_to(np.asarray(si.is_valid(), dtype=bool), (p.shape[0],)).copy()
            kd = np.broadcast_to(_np3(bsdf.kd.eval(si)), p.shape).copy()
            ks = np.broadcast_to(_np3(bsdf.ks.eval(si)), p.shape).copy()
        else:
            if not shape.is_mesh():
                raise UserError(self.names[obj], "this shape has neither unique UVs nor vertices to store a map on",
                                "edit a rectangle, sphere, disk or mesh")
            p = mi.TensorXf(shape.vertex_positions_buffer()).numpy().reshape(-1, 3).astype(np.float64)
            faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3)
            if shape.has_vertex_normals():
                n = mi.TensorXf(shape.vertex_normals_buffer()).numpy().reshape(-1, 3).astype(np.float64)
            else:
                fn = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
                n = np.zeros_like(p)
                for c in range(3):
                    np.add.at(n, faces[:, c], fn)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            valid = np.ones(p.shape[0], dtype=bool)
            si = dr.zeros(mi.SurfaceInteraction3f, p.shape[0])
            si.p = mi.Point3f(p.T.astype(np.float32))
            kd = np.broadcast_to(_np3(bsdf.kd.eval(si)), p.shape).copy()
            ks = np.broadcast_to(_np3(bsdf.ks.eval(si)), p.shape).copy()
        extent = float(np.linalg.norm(p[valid].max(0) - p[valid].min(0))) if valid.any() else 1.0
        out = {"kind": kind, "p": p, "n": n, "kd": kd, "ks": ks, "valid": valid, "extent": extent}
        self._surface[obj] = out
        return out

    def current_map(self, obj: int) -> ObjectMap:
        """The object's map now (its original BRDF sampled on the map points before any edit)."""
        if obj in self.maps:
            return self.maps[obj].copy()
        s = self.surface(obj)
        shape = (self.map_size, self.map_size, 3) if s["kind"] == "bitmap" else s["kd"].shape
        return ObjectMap(s["kind"], s["kd"].reshape(shape).copy(), s["ks"].reshape(shape).copy(), self.alpha_of(obj))

    # -- applying a map ------------------------------------------------------------------------------

    def _object_lanes(self, obj: int, k: int, points):
        """Valid lanes of point set ``k`` on object ``obj``, cached: ``(lanes (L,) NumPy, the same as UInt32)``."""
        key = (obj, k)
        if key not in self._lane_cache:
            ids = np.asarray(points.object_id, dtype=np.int64)
            valid = np.broadcast_to(np.asarray(points.valid, dtype=bool), ids.shape)
            lanes = np.flatnonzero((ids == obj) & valid)
            self._lane_cache[key] = (lanes, mi.UInt32(lanes.astype(np.uint32)))
        return self._lane_cache[key]

    def uv_from_geometry(self, obj: int, p, n):
        """UVs of points ``p`` (normals ``n``) on object ``obj``: a ray from just off each point back along its
        normal (from the other side where that misses), intersected with the object's shape alone
        (``Shape.ray_intersect``): exact for rectangles, spheres and disks."""
        shape = self.scene_data.shapes[obj]
        eps = 1e-3 * max(self.surface(obj)["extent"], 1e-6)
        ray = mi.Ray3f(p + n * eps, -n)
        ray.maxt = 4.0 * eps
        si = shape.ray_intersect(ray)
        miss = ~si.is_valid()
        back = mi.Ray3f(p - n * eps, n)
        back.maxt = 4.0 * eps
        uv = dr.select(miss, shape.ray_intersect(back, active=miss).uv, si.uv)
        dr.eval(uv)
        return uv

    def vertex_weights(self, obj: int, p, n) -> tuple[np.ndarray, np.ndarray]:
        """Per point: the 3 vertices of the mesh triangle it lies on and its barycentric weights, as
        Mitsuba's ``mesh_attribute`` interpolates per-vertex values (``(L, 3)`` indices and weights).

        The triangle is found as :meth:`uv_from_geometry` finds UVs (a short ray along the normal, both sides;
        the scene's ``ray_intersect_preliminary``, hits on this object only); points no ray finds (none
        expected) take their nearest vertex.
        """
        shape = self.scene_data.shapes[obj]
        mine = mi.ShapePtr(shape)
        eps = 1e-3 * max(self.surface(obj)["extent"], 1e-6)
        ray = mi.Ray3f(p + n * eps, -n)
        ray.maxt = 4.0 * eps
        pi = self.scene.ray_intersect_preliminary(ray)
        ok1 = pi.is_valid() & (pi.shape == mine)
        back = mi.Ray3f(p - n * eps, n)
        back.maxt = 4.0 * eps
        pi2 = self.scene.ray_intersect_preliminary(back, active=~ok1)
        ok2 = ~ok1 & pi2.is_valid() & (pi2.shape == mine)
        prim = dr.select(ok1, pi.prim_index, pi2.prim_index)
        b = dr.select(ok1, pi.prim_uv, pi2.prim_uv)
        hit = ok1 | ok2
        dr.eval(prim, b, hit)
        faces = mi.TensorXu(shape.faces_buffer()).numpy().reshape(-1, 3).astype(np.int64)
        prim, hit = np.asarray(prim, dtype=np.int64), np.asarray(hit, dtype=bool)
        b = np.asarray(b, dtype=np.float64).reshape(2, -1).T
        idx = faces[np.where(hit, prim, 0)]
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
        if not hit.all():
            pos = np.asarray(p, dtype=np.float64).reshape(3, -1).T[~hit]
            _, near = cKDTree(self.surface(obj)["p"]).query(pos, k=1)
            idx[~hit] = np.asarray(near)[:, None]
            w[~hit] = [1.0, 0.0, 0.0]
        return idx, np.clip(w, 0.0, 1.0)

    def _object_uv(self, obj: int, k: int, points):
        """UVs of the object's lanes of point set ``k`` (compact, cached).

        Where the point set keeps no UVs (the fine lumitexel hit records drop them once set up,
        :class:`approx.lumitexel.HitRecords`), they are found again exactly: a ray from just off the point
        back along its normal, intersected with the object's shape alone (``Shape.ray_intersect``).
        """
        key = ("uv", obj, k)
        if key not in self._lane_cache:
            idx = self._object_lanes(obj, k, points)[1]
            if dr.width(points.uv) == dr.width(points.p):
                uv = dr.gather(mi.Point2f, points.uv, idx)
                dr.eval(uv)
            else:
                uv = self.uv_from_geometry(obj, dr.gather(mi.Point3f, points.p, idx),
                                           dr.gather(mi.Vector3f, points.n, idx))
            self._lane_cache[key] = uv
        return self._lane_cache[key]

    def _values_at(self, obj: int, m: ObjectMap, k: int, points, names=("kd", "ks")):
        """The parameters ``names`` of map ``m`` at the object's lanes of point set ``k`` (compact, one value
        per lane of :meth:`_object_lanes`)."""
        if m.kind == "bitmap":
            uv = self._object_uv(obj, k, points)
            out = []
            for data in (getattr(m, n) for n in names):
                # Mitsuba's own bitmap plugin (bilinear, clamped): the after-render and the written scene agree.
                tex = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(data, np.float32)),
                                    "raw": True, "wrap_mode": "clamp"})
                si = dr.zeros(mi.SurfaceInteraction3f, dr.width(uv))
                si.uv = uv
                out.append(tex.eval(si))
            return out
        key = (obj, k)
        if key not in self._vertex_lookup:
            lane_idx = self._object_lanes(obj, k, points)[1]
            self._vertex_lookup[key] = self.vertex_weights(obj, dr.gather(mi.Point3f, points.p, lane_idx),
                                                           dr.gather(mi.Vector3f, points.n, lane_idx))
        idx, w = self._vertex_lookup[key]
        out = []
        for data in (getattr(m, n) for n in names):
            compact = np.einsum("lk,lkc->lc", w, data[idx]) if idx.size else np.zeros((0, 3))
            out.append(mi.Color3f(np.ascontiguousarray(compact.T, np.float32)))
        return out

    def set_map(self, obj: int, m: ObjectMap) -> None:
        """Give object ``obj`` the map ``m``: its points' kd/ks take the map's values; the next render re-shades."""
        with self.timed("map_write"):
            self._set_map(obj, m)

    def _set_map(self, obj: int, m: ObjectMap) -> None:
        sum_max = float((m.kd.astype(np.float32) + m.ks.astype(np.float32)).max())
        if not (np.all(np.isfinite(m.kd)) and np.all(np.isfinite(m.ks)) and m.kd.min() >= 0 and m.ks.min() >= 0
                and sum_max <= 1.0 + 1e-6):
            raise ValueError(f"set_map: inadmissible map for object {obj} (kd + ks up to {sum_max})")
        # Only what changed since the last write is written (a diffuse edit leaves ks as it was); before the
        # first edit the points hold the scene's own values, which the unedited map samples.
        last = self.maps.get(obj) or self.current_map(obj)
        names = tuple(n for n in ("kd", "ks") if not np.array_equal(getattr(last, n), getattr(m, n)))
        for k, points in enumerate(self._point_sets if names else ()):
            lanes, idx = self._object_lanes(obj, k, points)
            if lanes.size == 0:
                continue
            values = self._values_at(obj, m, k, points, names)
            width = dr.width(points.p)
            for name, value in zip(names, values):
                arr = getattr(points, name)
                if dr.width(arr) != width:                  # a constant (width 1): widen before writing lanes
                    arr = arr + dr.zeros(mi.Color3f, width)
                # Only the object's lanes are written (in place; the first write after a reset copies).
                dr.scatter(arr, value, idx)
                setattr(points, name, arr)
            dr.eval(points.kd, points.ks)
        if names:
            self._sync_record_copies(obj)
        self.maps[obj] = m.copy()
        self.renderer.reset_material(obj)                 # invalidates shading (and clears table overrides)
        table_alpha = float(np.asarray(self.scene_data.materials.alpha)[obj])
        if abs(m.alpha - table_alpha) > 1e-6 * max(1.0, table_alpha):
            self.renderer.set_material(obj, alpha=m.alpha)

    def _sync_record_copies(self, obj=None) -> None:
        """Tell the lumitexels that the bounce records' BRDF was written in place (object ``obj``'s, or all).

        The bounce iteration shades from a query-slot-order copy of those parameters
        (:meth:`approx.lumitexel.Lumitexels.refresh_records`).
        """
        if not self.has_indirect:
            return
        lum = self.renderer.lumitexels()
        if obj is None:
            lum.refresh_records()
            return
        k = next((i for i, pts in enumerate(self._point_sets) if pts is lum.bounce_records.points), None)
        if k is None:
            lum.refresh_records()
            return
        lanes, _ = self._object_lanes(obj, k, lum.bounce_records.points)
        if lanes.size:
            lum.refresh_records(lum.slots_of_records(lanes))

    def reset(self) -> None:
        """Undo every edit of the session."""
        for points, (kd, ks) in zip(self._point_sets, self._original):
            points.kd, points.ks = type(kd)(kd), type(ks)(ks)      # new handles: the originals stay unwritten
        self._sync_record_copies()
        self.maps.clear()
        self.renderer.reset_material()

    def quick_render(self) -> np.ndarray:
        """Preview without re-shading the lumitexels: new direct light plus the previous lumitexels splatted
        with the new BRDF (exact on the edited surface's own pixels up to its self-interreflection; the
        reflections of it elsewhere update in :meth:`render`)."""
        gb = self.gbuffer
        with self.timed("renderer"):
            rad = self.base.direct_radiance()
            if self.has_indirect and self._quick_pyramid is not None:
                kd, ks, alpha = self.scene_data.materials.resolve(gb.points)
                rad = rad + shade_pairs(self.renderer.splat_pairs().pairs, self._quick_pyramid, kd, ks, alpha,
                                        dr.abs(dr.dot(gb.points.n, gb.wo)), valid=gb.points.valid)
            dr.eval(rad)
        with self.timed("resolve"):
            return gb.resolve(rad)

    # -- the edit ------------------------------------------------------------------------------------

    def _samples_subset(self, samples: EditSamples) -> EditSamples:
        if samples.count <= self.max_edit_samples:
            return samples
        rng = np.random.default_rng(self.seed)
        return samples.subset(np.sort(rng.choice(samples.count, self.max_edit_samples, replace=False)))

    def build_map(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float, *,
                  similarity: Similarity | None = None):
        """``base`` plus the similarity interpolation of the samples' changes, made admissible
        (``similarity``: instead of the session's)."""
        with self.timed("interpolate"):
            return self._build_map(obj, samples, base, option, alpha, similarity or self.similarity)

    def _build_map(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float, similarity):
        s = self.surface(obj)
        samples = self._samples_subset(samples)
        brdf = np.concatenate([base.kd.reshape(-1, 3), base.ks.reshape(-1, 3)], axis=1)
        cache = self._neighbour_cache.setdefault(obj, {})       # kept over the rounds of one edit only
        dkd, dks, info = interpolate(samples, s["p"], s["n"], brdf, similarity, extent=s["extent"], cache=cache)
        valid = s["valid"][:, None]
        kd = base.kd.reshape(-1, 3) + np.where(valid, dkd, 0.0)
        ks = base.ks.reshape(-1, 3) + np.where(valid, dks, 0.0)
        kd, ks = np.clip(kd, 0.0, 1.0), np.clip(ks, 0.0, 1.0)
        if option == "specular":
            ks = np.minimum(ks, 1.0 - kd)
        else:
            kd = np.minimum(kd, 1.0 - ks)
        # float32 sums must stay <= 1 as the validator adds them
        over = (kd.astype(np.float32) + ks.astype(np.float32)) > 1.0
        kd = np.where(over, np.nextafter(kd.astype(np.float32), 0.0), kd)
        shape = base.kd.shape
        return ObjectMap(base.kind, kd.reshape(shape), ks.reshape(shape), float(alpha)), info

    def apply_paint(self, paint: Paint, *, mode: str = "direct", refine: int = 1, source=None,
                    alphas=DEFAULT_ALPHAS, full_preview: bool = True) -> EditResult:
        """Solve the BRDF changes the paint asks for, apply them and render the preview.

        Parameters
        ----------
        paint : Paint
            At the render resolution.
        mode : str
            ``direct`` (edit the painted surfaces), ``indirect`` (edit the surfaces that light them,
            :mod:`edit.indirect`; needs PRC) or ``auto`` (direct where it reaches the paint, median
            predicted ΔE <= 2, indirect otherwise).
        refine : int
            Newton refinements on the rendered residual (default 1; 0 = one solve, the interactive path).
        source : str or int, optional
            Indirect mode: the object to edit (default: the one that lights the painted region most).
        alphas : sequence of float
            Candidate exponents of the specular option.
        full_preview : bool
            Re-shade the lumitexels for the preview (default True); False: :meth:`quick_render`.

        Returns
        -------
        EditResult
            ``timings``: ``before_render_s`` (the render before the edit; free when the session is warm),
            ``edit_s`` (paint -> solved edit -> updated preview), split into ``renderer_s`` (the approx
            re-renders) and ``editor_s`` (everything else), with ``steps_s`` per step (:meth:`clock`).

        Raises
        ------
        UserError
            Paint of the wrong size, only on the background, on no editable object; an unknown mode or
            source; indirect mode without radiance caches or without a surface lighting the paint.

        Warns
        -----
        UserWarning
            Painted pixels on the background or on objects without a phong BSDF (ignored), and a paint that
            is not reachable with an admissible BRDF (the closest admissible one is kept; the message gives
            the residual ΔE2000 of the after-render in the paint).
        """
        if mode not in MODES:
            raise UserError(f"--mode {mode}", "unknown edit mode", f"use one of {', '.join(MODES)}")
        h, w = self.gbuffer.height, self.gbuffer.width
        if paint.shape != (h, w):
            raise UserError(paint.source, f"the paint is {paint.shape[1]}x{paint.shape[0]}, the render is {w}x{h}",
                            f"paint at {w}x{h}")
        if mode == "indirect" and not self.has_indirect:
            raise UserError("--mode indirect", "the indirect edit needs the PRC indirect light (caches > 0)",
                            "run with --caches N (e.g. 12000) or use --mode direct")
        t0 = time.perf_counter()
        before = self.render()
        timings = {"before_render_s": time.perf_counter() - t0}
        self.clock(reset=True)
        self._neighbour_cache = {}
        t_edit = time.perf_counter()
        ids = self.object_id_image()
        per_object = painted_objects(paint, ids)
        notes = []
        background = int((paint.mask & (ids == 0xFFFFFFFF)).sum())
        if background:
            notes.append(f"{paint.source}: {background} painted pixel(s) lie on the background and were ignored")
        target_flat = paint.target.reshape(-1, 3)
        srgb_flat = paint.srgb.reshape(-1, 3)
        plans = []
        for obj, mask in per_object.items():              # objects, each solved for itself
            name = self.names[obj]
            if not self.scene_data.materials.reflects[obj]:
                notes.append(f"object '{name}' has no phong BSDF (translucent); its {int(mask.sum())} painted "
                             "pixel(s) were ignored")
                continue
            alpha0 = self.alpha_of(obj)
            use_indirect = mode == "indirect"
            f = sol = None
            if mode in ("direct", "auto"):
                with self.timed("factors"):
                    f = pixel_factors(self, obj, mask, sorted({alpha0, *alphas}))
                with self.timed("solve"):
                    sol = solve_pixels(f, target_flat[f.pixels], srgb_flat[f.pixels], alphas=alphas,
                                       exposure=self.exposure)
                if mode == "auto" and np.median(sol.delta_e) > 2.0 and self.has_indirect:
                    use_indirect = True
            if use_indirect:
                with self.timed("factors"):
                    plans.append(indirect_mod.plan(self, obj, mask, paint, source=source))
            else:
                plans.append(("direct", obj, mask, f, sol))
        if not plans:
            raise UserError(paint.source, "no painted pixel lies on an object that can be edited",
                            "paint over an object with a phong BSDF")
        edits = []
        for rnd in range(refine + 1):
            quick = not full_preview and rnd == refine
            if quick and self.has_indirect:
                # The pyramid of the state before this round's change (rendered: cached, no work).
                self._quick_pyramid = self.indirect_handles()[0]
            edits = [self._apply_direct(pl, paint, rnd) if pl[0] == "direct" else indirect_mod.apply(self, pl, paint, rnd)
                     for pl in plans]
            after = self.quick_render() if quick else self.render()
            if rnd < refine:
                self._last_render = after
        with self.timed("metrics"):
            de = np.full((h, w), np.nan)
            de[paint.mask] = delta_e2000(display(after[paint.mask], exposure=self.exposure), paint.srgb[paint.mask])
            painted = {self.names[obj]: float(np.median(de[mask])) for obj, mask in per_object.items()}
            for e, pl in zip(edits, plans):
                residual_mask = pl[2]
                if e.mode == "direct":
                    unreachable = np.zeros(h * w, dtype=bool)
                    unreachable[pl[3].pixels[pl[4].clamped]] = True
                    e.info["residual_delta_e_median_unreachable"] = (
                        float(np.median(de.reshape(-1)[unreachable])) if unreachable.any() else 0.0)
                e.info["residual_delta_e_median"] = float(np.median(de[residual_mask]))
        timings["edit_s"] = time.perf_counter() - t_edit
        timings["total_s"] = time.perf_counter() - t0
        steps = self.clock()
        timings["steps_s"] = steps
        timings["renderer_s"] = steps.get("renderer", 0.0)
        timings["editor_s"] = timings["edit_s"] - timings["renderer_s"]
        for e in edits:
            if e.clamped_fraction > 0.01:
                where = "painted pixels" if e.mode == "direct" else "edit samples (hit records it was solved on)"
                extra = (f", {e.info['residual_delta_e_median_unreachable']:.2f} on the unreachable pixels"
                         if e.mode == "direct" else "")
                notes.append(f"object '{e.name}': the paint is not reachable with kd + ks <= 1 on "
                             f"{100 * e.clamped_fraction:.1f}% of its {where}; the closest admissible BRDF was kept "
                             f"(residual of the after-render: median ΔE2000 {e.info['residual_delta_e_median']:.2f} "
                             f"in the paint{extra}); paint a darker or less saturated colour to reach it exactly")
        for n in notes:
            warnings.warn(n, stacklevel=2)
        return EditResult(edits=edits, warnings=notes, before=before, after=after, timings=timings,
                          painted_delta_e=painted)

    def _apply_direct(self, plan, paint: Paint, rnd: int) -> ObjectEdit:
        _, obj, mask, f, sol = plan
        if rnd == 0:
            plan_base = self.current_map(obj)
            self._plans = getattr(self, "_plans", {})
            self._plans[obj] = {"base": plan_base, "kd": sol.kd.copy(), "ks": sol.ks.copy()}
        else:
            # Newton step on the rendered residual: L = kd D + ks S + O is linear in the edited parameter.
            state = self._plans[obj]
            cur = self._last_render.reshape(-1, 3)[f.pixels]
            resid = paint.target.reshape(-1, 3)[f.pixels] - cur
            if sol.option == "specular":
                s = f.specular[sol.alpha]
                ok = s > 1e-6
                state["ks"] = np.clip(state["ks"] + np.where(ok, resid / np.where(ok, s, 1.0), 0.0), 0.0,
                                      np.maximum(1.0 - state["kd"], 0.0))
            else:
                ok = f.diffuse > 1e-6
                state["kd"] = np.clip(state["kd"] + np.where(ok, resid / np.where(ok, f.diffuse, 1.0), 0.0), 0.0,
                                      np.maximum(1.0 - state["ks"], 0.0))
        state = self._plans[obj]
        samples = EditSamples(position=f.position, normal=f.normal, brdf=np.concatenate([f.kd, f.ks], axis=1),
                              delta_kd=state["kd"] - f.kd, delta_ks=state["ks"] - f.ks)
        m, info = self.build_map(obj, samples, state["base"], sol.option, sol.alpha)
        self.set_map(obj, m)
        return ObjectEdit(object_id=obj, name=self.names[obj], mode="direct", option=sol.option, alpha=sol.alpha,
                          painted_pixels=int(mask.sum()), edit_samples=min(samples.count, self.max_edit_samples),
                          predicted_delta_e_median=float(np.median(sol.delta_e)),
                          clamped_fraction=float(np.mean(sol.clamped)),
                          info={"similarity": info, "options": sol.options})
