"""Unscattered light through translucent objects: transmittance along rays, to the lights and from the camera.

A translucent object (DESIGN.md section 3: index-matched ``null`` boundary, homogeneous interior) does not
only diffuse light: a ray crossing it keeps the fraction ``T = exp(-sigma_t l)`` of its radiance unscattered
(Beer-Lambert; ``l`` the chord inside, per channel), which volpath renders and the diffusion profile, made
for a half space, has no term for. Where the object is a few mean free paths thick that light is a large
share of what is seen:

- *view transmittance* -- a camera ray that hits the object continues through it: the pixel sees the scene
  behind attenuated by ``T`` along its chord, on top of the diffused light (:class:`ViewTransmittance`);
- *light transmittance* -- a light seen through the object lights what lies behind it (the floor, another
  part of the object, the irradiance samples on its far side) by ``T`` instead of 0: the shadow maps'
  translucent layer (:mod:`approx.shadowmap`) and, as ground truth, :func:`exact_transmittance_fn`.

One home for the walk through the objects: :func:`trace_through` follows a ray across the scene's
translucent surfaces (entering where the ray meets the outward normal, leaving where it does not), sums the
optical depth of the inside segments with the objects' ``sigma_t`` (an opaque per-object table,
:class:`MediumTable`: an albedo edit changes nothing here, a ``sigma_t`` edit only the table's values), and
stops at the first opaque surface.

References
----------
.. [1] M. Pharr, W. Jakob, G. Humphreys, "Physically Based Rendering", 3rd ed., section 11.1 (transmittance of
   a homogeneous medium, ``exp(-sigma_t d)``).
.. [2] C. Dachsbacher, M. Stamminger, "Translucent shadow maps", EGSR 2003 (light seen through a translucent
   object from the light's view).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from reference.media import translucent_shapes

from .direct import light_samples, shade_direct
from .irradiance_samples import cache_pairs
from .scene_data import INVALID_OBJECT
from .splat import shade_pairs
from .surface import SurfacePoints
from .translucent_medium import medium_of

#: Distance stored where a ray meets nothing (as :data:`approx.shadowmap.FAR`).
FAR = 1.0e30

__all__ = ["FAR", "MediumTable", "TraceResult", "trace_through", "exact_transmittance_fn", "ViewTransmittance"]


class MediumTable:
    """``sigma_t`` of every object (0 for opaque ones) and whether it is translucent, as opaque Dr.Jit data.

    Index: object id (``SceneData.shapes``), with one extra row for misses (:data:`INVALID_OBJECT` is clamped
    to it).
    """

    def __init__(self, scene_data):
        shapes = scene_data.shapes
        n = len(shapes) + 1
        sigma = np.zeros((n, 3), dtype=np.float32)
        flag = np.zeros(n, dtype=bool)
        for i in translucent_shapes(shapes):
            sigma[i] = medium_of(shapes[i]).sigma_t
            flag[i] = True
        self.ids = [int(i) for i in np.flatnonzero(flag)]
        self._sigma = sigma
        self.translucent = mi.Bool(flag)
        self.sigma_t = mi.Color3f(np.ascontiguousarray(sigma.T))
        dr.make_opaque(self.translucent, self.sigma_t)

    @property
    def size(self) -> int:
        return dr.width(self.translucent)

    def set_sigma_t(self, object_id: int, sigma_t) -> None:
        """Give object ``object_id`` a new ``sigma_t`` (3 floats, validated by its owner): new values, same kernels."""
        self._sigma[int(object_id)] = np.broadcast_to(np.asarray(sigma_t, dtype=np.float32), (3,))
        self.sigma_t = mi.Color3f(np.ascontiguousarray(self._sigma.T))
        dr.make_opaque(self.sigma_t)

    def index(self, object_id):
        """Row of ``object_id`` (misses to the last row)."""
        return dr.minimum(mi.UInt32(object_id), self.size - 1)


@dataclass
class TraceResult:
    """What :func:`trace_through` found along each ray.

    Attributes
    ----------
    tau : mi.Color3f
        Optical depth of the translucent segments crossed (per channel).
    blocked : mi.Bool
        The ray met an opaque surface before ``maxt`` (or ran out of layers inside the scene).
    si : mi.SurfaceInteraction3f
        That opaque surface (valid where ``blocked`` and it was found).
    found : mi.Bool
        ``si`` is the first opaque surface (not a lane that ran out of layers).
    t_opaque : mi.Float
        Distance along the ray to that surface (``FAR`` where none).
    t_in, t_out : mi.Float
        Distance to the first translucent entry and to the last translucent exit before it (``t_in =
        t_out = FAR`` where the ray crosses none): the span over which ``tau`` builds up.
    """
    tau: mi.Color3f
    blocked: mi.Bool
    si: object
    found: mi.Bool
    t_opaque: mi.Float = None
    t_in: mi.Float = None
    t_out: mi.Float = None


def trace_through(scene_data, table: MediumTable, ray, *, maxt=None, inside_sigma=None, layers: int = 8,
                  active=True) -> TraceResult:
    """Follow rays across translucent surfaces to the first opaque one, summing the optical depth inside.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    table : MediumTable
    ray : mi.Ray3f
        Rays (unit directions), spawned off their start surface.
    maxt : mi.Float, optional
        Distance at which the ray ends (a light); default unbounded.
    inside_sigma : mi.Color3f, optional
        ``sigma_t`` of the medium the rays start in (a camera ray continued from the object's entry point);
        default: they start outside every object.
    layers : int
        Translucent surfaces crossed at most (entry and exit count one each); a ray still inside the
        scene after them counts as blocked (no light: conservative).
    active : mi.Bool, optional

    Returns
    -------
    TraceResult
        Evaluated.
    """
    n = dr.width(ray.o)
    active = mi.Bool(active)
    tau = dr.zeros(mi.Color3f, n)
    inside = mi.Bool(inside_sigma is not None) & active
    sigma = mi.Color3f(inside_sigma) if inside_sigma is not None else dr.zeros(mi.Color3f, n)
    remaining = mi.Float(dr.inf) if maxt is None else mi.Float(maxt)
    remaining = dr.select(active, remaining, 0.0)
    blocked = dr.zeros(mi.Bool, n)
    found = dr.zeros(mi.Bool, n)
    going = mi.Bool(active)
    si_out = dr.zeros(mi.SurfaceInteraction3f, n)
    travelled = dr.zeros(mi.Float, n)
    t_in = dr.full(mi.Float, FAR, n)
    t_out = dr.full(mi.Float, FAR, n)
    t_opaque = dr.full(mi.Float, FAR, n)
    d = mi.Vector3f(ray.d)
    ray = mi.Ray3f(ray)
    for k in range(layers + 1):
        si = scene_data.scene.ray_intersect(ray, going)
        hit = going & si.is_valid() & (si.t < remaining)
        seg = dr.select(hit, si.t, dr.minimum(remaining, 1e30))
        tau += dr.select(going & inside, sigma * seg, mi.Color3f(0.0))
        oid = scene_data.object_ids(si.shape, hit)
        row = table.index(dr.select(hit, oid, INVALID_OBJECT))
        is_tr = hit & dr.gather(mi.Bool, table.translucent, row, hit)
        opaque = hit & ~is_tr
        last = k == layers
        blocked |= opaque | (is_tr if last else False)
        found |= opaque
        si_out = dr.select(opaque, si, si_out)
        t_opaque = dr.select(opaque, travelled + si.t, t_opaque)
        t_in = dr.select(is_tr & (t_in == FAR), travelled + si.t, t_in)
        t_out = dr.select(is_tr, travelled + si.t, t_out)
        travelled = dr.select(is_tr, travelled + si.t, travelled)
        going &= is_tr if not last else False
        entering = dr.dot(d, si.n) < 0.0
        sigma = dr.select(is_tr, dr.gather(mi.Color3f, table.sigma_t, row, is_tr), sigma)
        inside = dr.select(is_tr, entering, inside)
        remaining = dr.select(going, remaining - si.t, remaining)
        ray = dr.select(going, si.spawn_ray(d), ray)
        dr.eval(tau, blocked, found, going, sigma, inside, remaining, ray, travelled, t_in, t_out, t_opaque)
        if k < layers and not dr.any(going):
            break
    dr.eval(si_out)
    return TraceResult(tau=tau, blocked=blocked, si=si_out, found=found, t_opaque=t_opaque, t_in=t_in, t_out=t_out)


def exact_transmittance_fn(scene_data, table: MediumTable | None = None, *, layers: int = 8):
    """A ``visibility(light_index, p, ng, active) -> mi.Color3f`` of exact shadow rays that see through
    translucent objects: ``exp(-tau)`` along the ray to the light, 0 behind an opaque surface.

    The ground truth of the shadow maps' translucent layer (opaque surfaces as
    :func:`reference.visibility.exact_visibility`).
    """
    table = table or MediumTable(scene_data)
    lights = scene_data.lights

    def visibility(index, p, ng, active=True):
        light = lights[index]
        target = mi.Point3f(*[float(v) for v in light.position])
        it = dr.zeros(mi.Interaction3f, dr.width(p))
        it.p, it.n = mi.Point3f(p), mi.Normal3f(ng)
        ray = it.spawn_ray_to(target)               # d unnormalised, maxt = 1 - eps
        dist = dr.norm(ray.d)
        ray = mi.Ray3f(ray.o, ray.d / dr.maximum(dist, 1e-30))
        r = trace_through(scene_data, table, ray, maxt=dist * (1.0 - 1e-4), layers=layers, active=active)
        T = dr.exp(-r.tau)
        return dr.select(mi.Bool(active) & ~r.blocked, T, mi.Color3f(0.0))
    return visibility


@dataclass
class _Behind:
    """Per object lane (``lanes``): the surface seen through the object, its light, its transmittance."""
    lanes: mi.UInt32
    points: SurfacePoints
    wo: mi.Vector3f
    tau: mi.Color3f
    light: object
    pairs: object = None            # cache pairs of the behind points (PRC), built on first use
    pairs_of: object = None


class ViewTransmittance:
    """The scene seen through translucent objects along the camera rays (module docstring).

    Per view (cold, :meth:`prepare`): the G-buffer lanes on translucent objects continue their ray through
    the medium (:func:`trace_through`) to the first opaque surface behind; its points, their light samples
    (``visibility``) and the optical depth are kept. Per frame (:meth:`radiance`): that surface's direct
    Phong light with the current BRDFs (plus, in ``full``, its indirect light from the radiance caches,
    :meth:`indirect`), times ``exp(-tau)`` -- on the object's lanes only.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    table : MediumTable
    visibility : callable
        ``visibility(light_index, p, ng, active)`` of the lights at the surfaces behind.
    layers : int
        Translucent surfaces a ray crosses at most (:func:`trace_through`).
    """

    def __init__(self, scene_data, table: MediumTable, visibility, *, layers: int = 8):
        self.scene_data = scene_data
        self.table = table
        self.visibility = visibility
        self.layers = int(layers)
        self._views: dict = {}

    def invalidate(self) -> None:
        """Drop the per-view data (after a ``sigma_t`` edit: new optical depths)."""
        self._views = {}

    def prepare(self, gbuffer, lanes, key=0) -> _Behind:
        """The surfaces behind the G-buffer lanes ``lanes`` (on translucent objects), cached per G-buffer and
        ``key`` (e.g. the object)."""
        key = (id(gbuffer), key)
        behind = self._views.get(key)
        if behind is not None and behind.lanes is lanes:
            return behind
        pts = gbuffer.points
        p = dr.gather(mi.Point3f, pts.p, lanes)
        ng = dr.gather(mi.Vector3f, pts.ng, lanes)
        d = -dr.gather(mi.Vector3f, gbuffer.wo, lanes)
        oid = dr.gather(mi.UInt32, pts.object_id, lanes)
        sigma = dr.gather(mi.Color3f, self.table.sigma_t, self.table.index(oid))
        it = dr.zeros(mi.Interaction3f, dr.width(lanes))
        it.p, it.n = p, mi.Normal3f(ng)
        r = trace_through(self.scene_data, self.table, it.spawn_ray(d), inside_sigma=sigma, layers=self.layers)
        points = SurfacePoints.from_interaction(r.si, self.scene_data, r.found)
        wo = dr.select(points.valid, -d, mi.Vector3f(0.0, 0.0, 1.0))
        light = light_samples(points, wo, self.scene_data.lights, self.visibility)
        tau = dr.select(r.found, r.tau, mi.Color3f(1e4))
        dr.eval(points, wo, light, tau)
        behind = _Behind(lanes=lanes, points=points, wo=wo, tau=tau, light=light)
        self._views = {k: v for k, v in self._views.items() if k[0] == key[0]}
        self._views[key] = behind
        return behind

    def radiance(self, behind: _Behind, indirect=None) -> "mi.Color3f":
        """``exp(-tau) L`` per lane of ``behind``: ``L`` the behind surface's direct light (current BRDFs) plus
        ``indirect`` (per lane, optional). Not evaluated."""
        L = shade_direct(behind.points, behind.wo, behind.light, self.scene_data.materials)
        if indirect is not None:
            L += indirect
        T = dr.exp(-behind.tau)
        out = T * L
        ok = behind.points.valid & dr.isfinite(out.x) & dr.isfinite(out.y) & dr.isfinite(out.z)
        return dr.select(ok, dr.maximum(out, 0.0), mi.Color3f(0.0))

    def indirect(self, behind: _Behind, caches, pyramid, *, weight: str, max_normal_deg: float,
                 neighbours: int) -> "mi.Color3f":
        """Indirect radiance of the behind surfaces from the radiance caches' pre-convolved ``pyramid`` (the
        PRC's lookup at arbitrary points, :func:`approx.irradiance_samples.cache_pairs`); pairs built once."""
        pts = behind.points
        facing = dr.select(dr.dot(pts.n, behind.wo) < 0.0, -pts.n, pts.n)
        if behind.pairs is None or behind.pairs_of is not caches:
            valid = np.asarray(pts.valid, dtype=bool)
            q = np.flatnonzero(valid)
            p = np.asarray(pts.p, dtype=np.float64).T[q]
            n = np.asarray(facing, dtype=np.float64).T[q]
            behind.pairs = cache_pairs(caches, p, n, queries=q, wo=behind.wo, weight=weight,
                                       max_normal_deg=max_normal_deg, neighbours=neighbours)
            behind.pairs_of = caches
        kd, ks, alpha = self.scene_data.materials.resolve(pts)
        return shade_pairs(behind.pairs, pyramid, kd, ks, alpha, dr.dot(facing, behind.wo), valid=pts.valid)

