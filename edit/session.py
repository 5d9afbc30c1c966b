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

Maps are evaluated at the renderer's points exactly as Mitsuba's ``bitmap`` evaluates them (the same
plugin, bilinear, clamped), so the after-render and the written scene agree. Per-vertex maps are evaluated
at points by inverse-distance blending of the three nearest vertices (an approximation of the mesh
attribute's barycentric interpolation; exact at vertices).
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from matedit.errors import UserError

from .paint import Paint, painted_objects
from .propagate import EditSamples, Similarity, interpolate
from .solve import DEFAULT_ALPHAS, PixelFactors, pixel_factors, solve_pixels

__all__ = ["ObjectMap", "ObjectEdit", "EditResult", "EditSession", "MODES", "BITMAP_SHAPES"]

MODES = ("direct", "indirect", "auto")
#: Shape types whose maps are bitmaps over their (unique) UVs; all others get per-vertex maps.
BITMAP_SHAPES = ("rectangle", "sphere", "disk")


@dataclass
class ObjectMap:
    """A spatially varying Phong BRDF of one object.

    Attributes
    ----------
    kind : str
        ``bitmap`` (``kd``, ``ks`` are (S, S, 3), row ``j`` at ``v = (j + 0.5) / S``) or ``vertex`` ((V, 3)).
    kd, ks : numpy.ndarray
    alpha : float
    """

    kind: str
    kd: np.ndarray
    ks: np.ndarray
    alpha: float

    def copy(self) -> "ObjectMap":
        return ObjectMap(self.kind, self.kd.copy(), self.ks.copy(), float(self.alpha))


@dataclass
class ObjectEdit:
    """What an edit did to one object (for sidecars, warnings and the scene writer)."""

    object_id: int
    name: str
    mode: str
    option: str
    alpha: float
    painted_pixels: int
    edit_samples: int
    predicted_delta_e_median: float
    clamped_fraction: float
    receivers: list = field(default_factory=list)
    info: dict = field(default_factory=dict)


@dataclass
class EditResult:
    """The outcome of :meth:`EditSession.apply_paint`."""

    edits: list
    warnings: list
    before: np.ndarray
    after: np.ndarray
    timings: dict
    painted_delta_e: dict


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
        import reference
        from approx.pipeline import ApproxRenderer
        from reference.scene import describe_scene

        if mi.variant() is None:
            reference.use_variant()
        self.scene_path = Path(scene_path)
        t0 = time.perf_counter()
        self.scene = reference.load_scene(self.scene_path, res=res)
        self.description = describe_scene(self.scene_path)
        self.shape_types = {n.get("id"): n.get("type") for n in self.description.root.iter()
                            if n.tag == "shape" and n.get("id")}
        if prc is None and caches > 0:
            from approx.prc import PRCSettings
            prc = PRCSettings(caches=int(caches), seed=int(seed))
        if prc is not None:
            from approx.prc import PRCRenderer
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
        if prc is not None:
            self.renderer.cold_start()
        else:
            self.base.light_samples()
        self._point_sets = self._collect_point_sets()
        self._original = [(ps.kd, ps.ks) for ps in self._point_sets]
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
        self.renderer.indirect_radiance()
        # PRCRenderer keeps the pyramid of its last indirect render (not public yet; see the report).
        pyramid = getattr(self.renderer, "_images", {}).get("indirect_pyramid")
        if pyramid is None:
            lum = self.renderer.lumitexels()
            pyramid = lum.pyramid(self.renderer.lumitexel_state())
        return pyramid, self.renderer.splat_pairs().pairs

    def radiance(self):
        """Per G-buffer sample: the current radiance (direct + PRC indirect)."""
        direct = self.base.direct_radiance()
        if not self.has_indirect:
            return direct
        return direct + self.renderer.indirect_radiance()

    def render(self) -> np.ndarray:
        """The current image (HxWx3 linear radiance): ``full`` with PRC, else ``direct``."""
        rad = self.radiance()
        dr.eval(rad)
        return self.gbuffer.resolve(rad)

    def alpha_of(self, obj: int) -> float:
        if obj in self.maps:
            return float(self.maps[obj].alpha)
        table = self.scene_data.materials
        return float(np.asarray(table.alpha)[obj])

    def object_id_image(self) -> np.ndarray:
        return self.gbuffer.object_id_image()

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
        from approx.paraboloid import paraboloid_grid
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

    def _values_at(self, obj: int, m: ObjectMap, k: int, points):
        """kd, ks of map ``m`` at the lanes of point set ``k`` (full width; only the object's lanes matter)."""
        if m.kind == "bitmap":
            out = []
            for data in (m.kd, m.ks):
                tex = mi.load_dict({"type": "bitmap", "data": mi.TensorXf(np.ascontiguousarray(data, np.float32)),
                                    "raw": True, "wrap_mode": "clamp"})
                si = dr.zeros(mi.SurfaceInteraction3f)
                si.uv = points.uv
                out.append(tex.eval(si))
            return out
        key = (obj, k)
        if key not in self._vertex_lookup:
            from scipy.spatial import cKDTree
            ids = np.asarray(points.object_id, dtype=np.int64)
            lanes = np.flatnonzero(ids == obj)
            pos = np.asarray(points.p, dtype=np.float64).T[lanes]
            d, idx = cKDTree(self.surface(obj)["p"]).query(pos, k=min(3, m.kd.shape[0]))
            d, idx = d.reshape(lanes.size, -1), idx.reshape(lanes.size, -1)
            w = 1.0 / np.maximum(d, 1e-9)
            w /= w.sum(axis=1, keepdims=True)
            slot = np.zeros(ids.size, dtype=np.uint32)
            slot[lanes] = np.arange(lanes.size, dtype=np.uint32)
            self._vertex_lookup[key] = (idx, w, mi.UInt32(slot))
        idx, w, slot = self._vertex_lookup[key]
        out = []
        for data in (m.kd, m.ks):
            compact = np.einsum("lk,lkc->lc", w, data[idx]) if idx.size else np.zeros((1, 3))
            out.append(dr.gather(mi.Color3f, mi.Color3f(np.ascontiguousarray(compact.T, np.float32)), slot))
        return out

    def set_map(self, obj: int, m: ObjectMap) -> None:
        """Give object ``obj`` the map ``m``: its points' kd/ks take the map's values; the next render re-shades."""
        sum_max = float((m.kd.astype(np.float32) + m.ks.astype(np.float32)).max())
        if not (np.all(np.isfinite(m.kd)) and np.all(np.isfinite(m.ks)) and m.kd.min() >= 0 and m.ks.min() >= 0
                and sum_max <= 1.0 + 1e-6):
            raise ValueError(f"set_map: inadmissible map for object {obj} (kd + ks up to {sum_max})")
        if self.has_indirect:
            # The pyramid of the state before the edit: what a quick preview splats with.
            self._quick_pyramid = self.indirect_handles()[0]
        oid = dr.opaque(mi.UInt32, obj)
        for k, points in enumerate(self._point_sets):
            kd, ks = self._values_at(obj, m, k, points)
            mine = points.valid & (points.object_id == oid)
            points.kd = dr.select(mine, kd, points.kd)
            points.ks = dr.select(mine, ks, points.ks)
            dr.eval(points.kd, points.ks)
        self.maps[obj] = m.copy()
        self.renderer.reset_material(obj)                 # invalidates shading (and clears table overrides)
        table_alpha = float(np.asarray(self.scene_data.materials.alpha)[obj])
        if abs(m.alpha - table_alpha) > 1e-6 * max(1.0, table_alpha):
            self.renderer.set_material(obj, alpha=m.alpha)

    def reset(self) -> None:
        """Undo every edit of the session."""
        for points, (kd, ks) in zip(self._point_sets, self._original):
            points.kd, points.ks = kd, ks
        self.maps.clear()
        self.renderer.reset_material()

    def quick_render(self) -> np.ndarray:
        """Preview without re-shading the lumitexels: new direct light plus the previous lumitexels splatted
        with the new BRDF (exact on the edited surface's own pixels up to its self-interreflection; the
        reflections of it elsewhere update in :meth:`render`)."""
        direct = self.base.direct_radiance()
        if not self.has_indirect or self._quick_pyramid is None:
            dr.eval(direct)
            return self.gbuffer.resolve(direct)
        from approx.splat import shade_pairs
        gb = self.gbuffer
        kd, ks, alpha = self.scene_data.materials.resolve(gb.points)
        ind = shade_pairs(self.renderer.splat_pairs().pairs, self._quick_pyramid, kd, ks, alpha,
                          dr.abs(dr.dot(gb.points.n, gb.wo)), valid=gb.points.valid)
        rad = direct + ind
        dr.eval(rad)
        return gb.resolve(rad)

    # -- the edit ------------------------------------------------------------------------------------

    def _samples_subset(self, samples: EditSamples) -> EditSamples:
        if samples.count <= self.max_edit_samples:
            return samples
        rng = np.random.default_rng(self.seed)
        return samples.subset(np.sort(rng.choice(samples.count, self.max_edit_samples, replace=False)))

    def build_map(self, obj: int, samples: EditSamples, base: ObjectMap, option: str, alpha: float):
        """``base`` plus the similarity interpolation of the samples' changes, made admissible."""
        s = self.surface(obj)
        samples = self._samples_subset(samples)
        brdf = np.concatenate([base.kd.reshape(-1, 3), base.ks.reshape(-1, 3)], axis=1)
        dkd, dks, info = interpolate(samples, s["p"], s["n"], brdf, self.similarity, extent=s["extent"])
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
            Newton refinements on the rendered residual (default 1; 0 = one solve).
        source : str or int, optional
            Indirect mode: the object to edit (default: the one that lights the painted region most).
        alphas : sequence of float
            Candidate exponents of the specular option.
        full_preview : bool
            Re-shade the lumitexels for the preview (default True); False: :meth:`quick_render`.

        Returns
        -------
        EditResult

        Raises
        ------
        UserError
            Paint of the wrong size, only on the background, an unknown mode or source.
        """
        from . import indirect as indirect_mod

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
        timings = {}
        before = self.render()
        timings["before_render_s"] = time.perf_counter() - t0
        ids = self.object_id_image()
        per_object = painted_objects(paint, ids)
        notes = []
        background = int((paint.mask & (ids == 0xFFFFFFFF)).sum())
        if background:
            notes.append(f"{background} painted pixel(s) lie on the background and were ignored")
        target_flat = paint.target.reshape(-1, 3)
        srgb_flat = paint.srgb.reshape(-1, 3)
        t1 = time.perf_counter()
        plans = []
        for obj, mask in per_object.items():
            name = self.names[obj]
            if not self.scene_data.materials.reflects[obj]:
                notes.append(f"object '{name}' has no phong BSDF (translucent); its {int(mask.sum())} painted "
                             "pixel(s) were ignored")
                continue
            alpha0 = self.alpha_of(obj)
            use_indirect = mode == "indirect"
            f = sol = None
            if mode in ("direct", "auto"):
                f = pixel_factors(self, obj, mask, sorted({alpha0, *alphas}))
                sol = solve_pixels(f, target_flat[f.pixels], srgb_flat[f.pixels], alphas=alphas,
                                   exposure=self.exposure)
                if mode == "auto" and np.median(sol.delta_e) > 2.0 and self.has_indirect:
                    use_indirect = True
            if use_indirect:
                plans.append(indirect_mod.plan(self, obj, mask, paint, source=source))
            else:
                plans.append(("direct", obj, mask, f, sol))
        if not plans:
            raise UserError(paint.source, "no painted pixel lies on an object that can be edited",
                            "paint over an object with a phong BSDF")
        timings["solve_s"] = time.perf_counter() - t1
        edits = []
        for rnd in range(refine + 1):
            t2 = time.perf_counter()
            for k, pl in enumerate(plans):
                if pl[0] == "direct":
                    edits_k = self._apply_direct(pl, paint, rnd)
                else:
                    edits_k = indirect_mod.apply(self, pl, paint, rnd)
                if rnd == refine:
                    edits.append(edits_k)
            timings[f"apply_{rnd}_s"] = time.perf_counter() - t2
            t3 = time.perf_counter()
            after = self.render() if (full_preview or rnd < refine) else self.quick_render()
            timings[f"preview_{rnd}_s"] = time.perf_counter() - t3
            if rnd < refine:
                self._last_render = after
        timings["total_s"] = time.perf_counter() - t0
        timings["edit_s"] = timings["total_s"] - timings["before_render_s"]
        for e in edits:
            if e.clamped_fraction > 0.01:
                notes.append(f"object '{e.name}': the paint is not reachable with kd + ks <= 1 on "
                             f"{100 * e.clamped_fraction:.1f}% of its {'painted pixels' if e.mode == 'direct' else 'edit samples'}; "
                             "the closest admissible BRDF was kept (residual: median ΔE2000 in the paint "
                             f"{np.median([v for v in [e.predicted_delta_e_median] if v == v] or [float('nan')]):.2f} predicted)")
        for n in notes:
            warnings.warn(n, stacklevel=2)
        painted = {}
        from matedit.color import display
        from matedit.metrics import delta_e2000
        de = delta_e2000(display(after, exposure=self.exposure), paint.srgb)
        for obj, mask in per_object.items():
            painted[self.names[obj]] = float(np.median(de[mask]))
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
