"""Stage ``shadow``: shadow maps of the delta lights, looked up with slope-scaled bias and PCF.

Each light gets a set of *faces*, perspective depth maps rendered from the light's position:

- a point light: a cube map, six faces of 90 degrees aligned with the world axes (face ``2 a + s`` looks
  along axis ``a`` in direction ``+`` for ``s = 0``, ``-`` for ``s = 1``);
- a spot light: one face along its axis covering its cutoff cone, or a cube map when the cutoff is wider
  than ``ShadowSettings.spot_face_max_deg``.

All faces of all lights live in one *atlas* (:class:`ShadowAtlas`): a ``Float`` array of
``faces x resolution x resolution`` depths, with the faces' frames and extents in small arrays gathered by
face index. A texel stores the distance from the light to the first surface along the ray through its
centre, found by ``scene.ray_intersect_preliminary`` from the light (no rasterisation: the ray caster
sees exactly the geometry the reference sees). Misses store :data:`FAR`.

Every face has a guard band of ``pcf_radius + 2`` texels beyond its nominal extent (beyond 90 degrees
for cube faces, beyond the cutoff for a spot), so that the filter taps of a point whose direction lies
inside the nominal extent never leave the face: cube-map seams need no special case.

Lookup (:meth:`ShadowMap.visibility`)
-------------------------------------
A point ``p`` at distance ``d`` from the light projects to continuous texel coordinates ``(tx, ty)`` on
its face (texel centres at integers). Percentage-closer filtering (Reeves, Salesin & Cook 1987) averages
binary depth tests: ``(2 r + 1)^2`` bilinear taps one texel apart, which together weigh a
``(2 r + 2)^2`` block of texels with separable tent weights (each texel is tested once). A texel whose
centre is ``rho`` texels from ``(tx, ty)`` counts as lit when

    depth >= d - w c - min(max(d - t_plane, 0), w k min(tan(theta), t_max) rho),      w = d s,

with ``s`` the texel size on the face's tangent plane at unit distance (so ``w`` is the texel footprint
at distance ``d``, an upper bound over the face), ``theta`` the angle between the geometric normal and
the direction to the light, ``c``, ``k``, ``t_max`` the settings ``constant_bias``, ``slope_bias``,
``max_slope``, ``rho = |dx| + |dy|`` the texel's offset (an upper bound of its distance), and ``t_plane``
the distance from the light to the receiver's tangent plane at ``p`` along the texel's own ray.

- The last term is a *slope-scaled bias* (OpenGL's ``glPolygonOffset``, made per texel): a plane tilted by
  ``theta`` moves ``w tan(theta)`` in depth per texel, so a texel ``rho`` away needs that much times
  ``rho`` for the receiver not to shadow itself (acne).
- It is tightened by the receiver plane (receiver-plane depth bias, Isidoro 2006): the bias of a texel is
  only what the receiver's own plane needs along that texel's ray, and none for texels where the plane
  lies farther than ``p``. ``t_plane`` is linearised at ``p``, ``t_plane ~ d + g . (dx, dy)`` with the
  gradient ``g`` in closed form; the distance to a plane is convex along a line of directions, so the
  linearisation never overestimates it and the bias stays conservative. On planar receivers only ``w c``
  (half a texel) then separates receiver and occluder, so contact shadows stay attached (no
  peter-panning), while the slope-scaled bound keeps curved and grazing receivers (where the tangent plane
  is a poor guess, or edge-on) at the classic bias.

Translucent layer
-----------------
With ``build_shadow_maps(..., translucent=table)`` (a scene with translucent objects,
``TranslucentSettings.light_transmittance``), a texel's ray walks through the translucent objects
(:func:`approx.translucent_transmittance.trace_through`, in the spirit of Dachsbacher & Stamminger 2003's
translucent shadow maps): ``depth`` is the first *opaque* surface, and the layer holds the optical depth
``tau`` (per channel) of the translucent segments before it and the distances ``t_in``, ``t_out`` of its first
entry and last exit. A point at distance ``d`` then sees the light attenuated by ``exp(-tau f)``, ``f =
clip((d' - t_in) / (t_out - t_in), 0, 1)`` with ``d' = d`` less the depth bias (the fraction of the span
in front of it; exact for one convex part, a linear guess inside), bilinear over the four nearest texels,
times the PCF of the opaque depths: visibility is then an ``mi.Color3f``. Without translucent objects
nothing changes (``mi.Float``, the same kernels).

Known limitation: at a concave corner (a floor meeting a wall that faces the light) taps beyond the corner
see the wall in front of the receiver's plane, so PCF darkens the receiver within about ``r + 1`` texels of
the corner, where exact visibility is 1.

Ground truth: exact shadow rays, :func:`reference.visibility.exact_visibility`.

References
----------
.. [1] W. T. Reeves, D. H. Salesin, R. L. Cook, "Rendering antialiased shadows with depth maps",
   SIGGRAPH 1987 (percentage-closer filtering).
.. [2] J. R. Isidoro, "Shadow mapping: GPU-based tips and techniques", GDC 2006 (receiver-plane depth bias).
.. [3] L. Williams, "Casting curved shadows on curved surfaces", SIGGRAPH 1978 (shadow maps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from reference.lights import SpotLight

from .settings import ShadowSettings
from .translucent_transmittance import MediumTable, trace_through

__all__ = ["FAR", "ShadowAtlas", "ShadowMap", "build_shadow_maps"]

#: Depth stored where a texel's ray leaves the scene (finite, so no Inf ever flows downstream).
FAR = 1.0e30

# Cube faces: (forward, right, up) per face 2 a + s. Any right-handed frames would do; lookups and
# rendering read the same table.
_CUBE = []
for _axis in range(3):
    for _sign in (1.0, -1.0):
        _z = np.zeros(3)
        _z[_axis] = _sign
        _helper = np.array([0.0, 1.0, 0.0]) if _axis != 1 else np.array([0.0, 0.0, 1.0])
        _x = np.cross(_helper, _z)
        _x /= np.linalg.norm(_x)
        _CUBE.append((_z, _x, np.cross(_z, _x)))


def _frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An orthonormal (forward, right, up) frame around ``axis``."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return z, x, np.cross(z, x)


@dataclass
class ShadowMap:
    """The faces of one light in the atlas, and its visibility lookup.

    Attributes
    ----------
    atlas : ShadowAtlas
    light : reference.lights.PointLight or SpotLight
    first_face : int
        Index of its first face in the atlas.
    cube : bool
        Six cube faces (True) or one perspective face.
    """

    atlas: "ShadowAtlas"
    light: object
    first_face: int
    cube: bool

    @property
    def face_count(self) -> int:
        return 6 if self.cube else 1

    def face_of(self, d) -> "mi.UInt32":
        """Atlas face that a direction ``d`` from the light falls into (major axis for cube maps)."""
        if not self.cube:
            return dr.full(mi.UInt32, self.first_face, dr.width(d))
        ax, ay, az = dr.abs(d.x), dr.abs(d.y), dr.abs(d.z)
        x_major = (ax >= ay) & (ax >= az)
        y_major = ~x_major & (ay >= az)
        axis = dr.select(x_major, mi.UInt32(0), dr.select(y_major, mi.UInt32(1), mi.UInt32(2)))
        comp = dr.select(x_major, d.x, dr.select(y_major, d.y, d.z))
        return self.first_face + 2 * axis + dr.select(comp < 0.0, mi.UInt32(1), mi.UInt32(0))

    def visibility(self, p, ng, active=True) -> "mi.Float":
        """Fraction of the light reaching points ``p``, by percentage-closer filtering of the depth map.

        Parameters
        ----------
        p : mi.Point3f
            Receiving points.
        ng : mi.Vector3f
            Their unit geometric normals (either orientation), for the slope-scaled bias.
        active : mi.Bool, optional

        Returns
        -------
        mi.Float
            In [0, 1]; 0 where inactive and where the point lies outside every face (behind a spot
            light, or beyond its cutoff cone plus guard band, where the spot emits nothing anyway).

        Notes
        -----
        See the module docstring for the filter and the bias.
        """
        a = self.atlas
        s = a.settings
        R = a.resolution
        r = s.pcf_radius
        origin = mi.Point3f(*[float(v) for v in self.light.position])
        d = p - origin
        dist = dr.norm(d)
        face = self.face_of(d)
        fz = dr.gather(mi.Vector3f, a.forward, face)
        fx = dr.gather(mi.Vector3f, a.right, face)
        fy = dr.gather(mi.Vector3f, a.up, face)
        lo = dr.gather(mi.Float, a.tan_lo, face)
        inv_s = dr.gather(mi.Float, a.inv_texel, face)
        lz = dr.dot(d, fz)
        inside = mi.Bool(active) & (lz > 0.0) & (dist > 0.0)
        inv_lz = dr.rcp(dr.select(inside, lz, 1.0))
        # Tangent-plane coordinates of the point on its face, and continuous texel coordinates (texel
        # centres at integers).
        u, v = dr.dot(d, fx) * inv_lz, dr.dot(d, fy) * inv_lz
        texel = dr.rcp(inv_s)
        tx = (u - lo) * inv_s - 0.5
        ty = (v - lo) * inv_s - 0.5
        x0, y0 = dr.floor(tx), dr.floor(ty)
        fxr, fyr = tx - x0, ty - y0
        inside &= (x0 >= r) & (y0 >= r) & (x0 + r + 1 <= R - 1) & (y0 + r + 1 <= R - 1)

        # Slope-scaled bound of the bias: w (c + k tan(theta) rho), tan from the cosine, clamped.
        footprint = dist * texel
        cos_t = dr.clip(dr.abs(dr.dot(ng, d)) * dr.rcp(dr.select(inside, dist, 1.0)), 0.0, 1.0)
        tan_t = dr.minimum(dr.safe_sqrt(1.0 - cos_t * cos_t) * dr.rcp(dr.maximum(cos_t, 1e-6)), s.max_slope)
        bias0 = footprint * s.constant_bias
        bias1 = footprint * (s.slope_bias * tan_t)
        # Receiver plane through p: along the ray through tangent coordinates (u + s dx, v + s dy) it lies at
        # distance t(dx, dy) = d A(0) / A(dx, dy) |(1, u + s dx, v + s dy)| / |(1, u, v)|, with
        # A(dx, dy) = n . (fz + (u + s dx) fx + (v + s dy) fy). Its gradient at p, per texel:
        #   dt/ddx = d s (u / (1 + u^2 + v^2) - n.fx / A),  dt/ddy = d s (v / (1 + u^2 + v^2) - n.fy / A).
        # The distance to a plane is convex along a line of directions, so the tangent t + g . (dx, dy)
        # never overestimates it: the bias derived from it is conservative.
        n_x, n_y = dr.dot(ng, fx), dr.dot(ng, fy)
        plane_a = dr.dot(ng, fz) + u * n_x + v * n_y
        usable = inside & (dr.abs(plane_a) > 1e-12)
        inv_a = dr.rcp(dr.select(usable, plane_a, 1.0))
        inv_len2 = dr.rcp(1.0 + u * u + v * v)
        grad_x = dr.select(usable, footprint * (u * inv_len2 - n_x * inv_a), 0.0)
        grad_y = dr.select(usable, footprint * (v * inv_len2 - n_y * inv_a), 0.0)

        base = mi.Int32(face) * (R * R)
        xi0 = mi.Int32(x0) - r
        yi0 = mi.Int32(y0) - r
        lit = mi.Float(0.0)
        total = mi.Float(0.0)           # = (2r + 1)^2 up to rounding; dividing by it makes "all lit" exactly 1
        n_tex = 2 * r + 2
        # Per column m / row k: tent weight, offset from p in texels, its share of the depth change and of
        # the slope-scaled bound (|dx| + |dy| >= the Euclidean distance: a conservative bound).
        cols, rows = [], []
        for m in range(n_tex):
            dx = (m - r) - fxr
            cols.append(((1.0 - fxr if m <= 2 * r else 0.0) + (fxr if m >= 1 else 0.0), grad_x * dx,
                         bias1 * dr.abs(dx)))
        for k in range(n_tex):
            dy = (k - r) - fyr
            rows.append(((1.0 - fyr if k <= 2 * r else 0.0) + (fyr if k >= 1 else 0.0), grad_y * dy,
                         bias1 * dr.abs(dy)))
        threshold = dist - bias0
        for m, (wx, gx, bx) in enumerate(cols):          # unrolled: (2r + 2)^2 texels
            for k, (wy, gy, by) in enumerate(rows):
                # How much nearer the receiver plane is along this texel's ray than p, at most the
                # slope-scaled bound (which also stands in where the plane is edge-on).
                bound = bx + by
                nearer = dr.select(usable, dr.minimum(dr.maximum(-(gx + gy), 0.0), bound), bound)
                index = base + (yi0 + k) * R + (xi0 + m)
                depth = dr.gather(mi.Float, a.depth, mi.UInt32(index), inside)
                weight = wx * wy
                lit += dr.select(depth >= threshold - nearer, weight, 0.0)
                total += weight
        v = dr.select(inside, dr.minimum(lit / total, 1.0), 0.0)
        if a.tau is None:
            return v
        # Translucent layer (module docstring): bilinear over the four texels nearest to (tx, ty).
        x1, y1 = dr.floor(tx + 0.5) - 1.0, dr.floor(ty + 0.5) - 1.0     # lower-left of the 2 x 2 block
        bx, by = tx - x1 - 0.5, ty - y1 - 0.5
        bx, by = dr.clip(bx, 0.0, 1.0), dr.clip(by, 0.0, 1.0)
        d_eff = dist - bias0 - 2.0 * bias1
        T = mi.Color3f(0.0)
        for ox, oy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            w = (bx if ox else 1.0 - bx) * (by if oy else 1.0 - by)
            index = mi.UInt32(base + (mi.Int32(y1) + oy) * R + (mi.Int32(x1) + ox))
            t_in = dr.gather(mi.Float, a.t_in, index, inside)
            t_out = dr.gather(mi.Float, a.t_out, index, inside)
            tau = dr.gather(mi.Color3f, a.tau, index, inside)
            frac = dr.clip((d_eff - t_in) * dr.rcp(dr.maximum(t_out - t_in, 1e-6)), 0.0, 1.0)
            frac = dr.select(t_in < FAR, frac, 0.0)
            T += w * dr.exp(-tau * frac)
        return dr.select(inside, v * T, mi.Color3f(0.0))


@dataclass
class ShadowAtlas:
    """Depth maps of every light's faces, in one array.

    Attributes
    ----------
    depth : mi.Float
        ``face_count * resolution^2`` distances from the light; texel ``(i, j)`` of face ``f`` at
        ``(f * resolution + j) * resolution + i``; :data:`FAR` where the ray escapes.
    resolution : int
        Texels per face side (guard band included).
    forward, right, up : mi.Vector3f
        Per face: its axis and the directions of its texel columns and rows.
    tan_lo : mi.Float
        Per face: tangent-plane coordinate of the lower edge (``-(t + g s)`` for a face of half-extent
        ``t`` and ``g`` guard texels).
    inv_texel : mi.Float
        Per face: 1 / texel size on the tangent plane at unit distance.
    origin : mi.Point3f
        Per face: the light's position (the rays' origin).
    maps : list of ShadowMap
        One per light, in ``SceneData.lights`` order.
    settings : ShadowSettings
    tau : mi.Color3f or None
        Translucent layer (module docstring): per texel, the optical depth of the translucent segments in
        front of ``depth``; None without translucent objects (``depth`` is then the first surface).
    t_in, t_out : mi.Float or None
        Per texel: distance of the first translucent entry and the last exit (:data:`FAR` where none).
    """

    depth: mi.Float
    resolution: int
    forward: mi.Vector3f
    right: mi.Vector3f
    up: mi.Vector3f
    origin: mi.Point3f
    tan_lo: mi.Float
    inv_texel: mi.Float
    maps: list
    settings: ShadowSettings
    tau: mi.Color3f | None = None
    t_in: mi.Float | None = None
    t_out: mi.Float | None = None

    @property
    def face_count(self) -> int:
        return dr.width(self.tan_lo)

    def visibility(self, light_index: int, p, ng, active=True) -> "mi.Float":
        """:meth:`ShadowMap.visibility` of light ``light_index``."""
        return self.maps[light_index].visibility(p, ng, active)

    def face_images(self) -> np.ndarray:
        """The depth maps as ``faces x resolution x resolution`` (rows top to bottom = ``up`` decreasing)."""
        R = self.resolution
        return np.asarray(self.depth, dtype=np.float32).reshape(-1, R, R)[:, ::-1, :].copy()


def _faces_of(light, settings: ShadowSettings):
    """(cube, [(forward, right, up, half_extent_tan)]) of one light."""
    if isinstance(light, SpotLight) and light.cutoff_angle_deg <= settings.spot_face_max_deg:
        z, x, y = _frame(np.asarray(light.axis, dtype=np.float64))
        return False, [(z, x, y, math.tan(math.radians(light.cutoff_angle_deg)))]
    return True, [(z, x, y, 1.0) for z, x, y in _CUBE]


def build_shadow_maps(scene_data, settings: ShadowSettings | None = None, *, translucent: MediumTable | None = None,
                      layers: int = 8) -> ShadowAtlas:
    """Render the shadow maps of every light of the scene, by casting one ray per texel from the light.

    Parameters
    ----------
    scene_data : approx.scene_data.SceneData
    settings : ShadowSettings, optional
    translucent : approx.translucent_transmittance.MediumTable, optional
        The scene's translucent media: with translucent objects in it, the maps get a translucent layer
        (module docstring) and visibility becomes a colour; default (or none in the table) opaque maps.
    layers : int
        Translucent surfaces a texel's ray crosses at most (default 8).

    Returns
    -------
    ShadowAtlas
        Evaluated. An empty atlas (no faces) for a scene without lights.
    """
    settings = (settings or ShadowSettings()).validate()
    R = settings.resolution
    g = settings.guard_texels
    rows = []      # per face: forward(3), right(3), up(3), origin(3), tan_lo, inv_texel
    maps = []
    for light in scene_data.lights:
        cube, faces = _faces_of(light, settings)
        maps.append((light, len(rows), cube))
        for z, x, y, t in faces:
            # R texels span [-(t + g s), t + g s]: s = 2 (t + g s) / R  =>  s = 2 t / (R - 2 g).
            s = 2.0 * t / (R - 2 * g)
            rows.append(np.concatenate([z, x, y, np.asarray(light.position, dtype=np.float64),
                                        [-(t + g * s), 1.0 / s]]))
    table = np.array(rows, dtype=np.float32).reshape(-1, 14)

    def vec(cols):
        return mi.Vector3f(np.ascontiguousarray(table[:, cols].T))

    forward, right, up, origin = vec(slice(0, 3)), vec(slice(3, 6)), vec(slice(6, 9)), mi.Point3f(vec(slice(9, 12)))
    tan_lo, inv_texel = mi.Float(table[:, 12].copy()), mi.Float(table[:, 13].copy())
    dr.make_opaque(forward, right, up, origin, tan_lo, inv_texel)
    n_faces = table.shape[0]
    layered = translucent is not None and bool(translucent.ids)

    if n_faces:
        idx = dr.arange(mi.UInt32, n_faces * R * R)
        face, texel = idx // (R * R), idx % (R * R)
        i, j = texel % R, texel // R
        lo = dr.gather(mi.Float, tan_lo, face)
        s = dr.rcp(dr.gather(mi.Float, inv_texel, face))
        u = lo + (mi.Float(i) + 0.5) * s
        v = lo + (mi.Float(j) + 0.5) * s
        d = dr.normalize(dr.gather(mi.Vector3f, forward, face) + u * dr.gather(mi.Vector3f, right, face)
                         + v * dr.gather(mi.Vector3f, up, face))
        ray = mi.Ray3f(dr.gather(mi.Point3f, origin, face), d)
        if layered:
            walk = trace_through(scene_data, translucent, ray, layers=layers)
            # A ray still inside the objects after `layers` surfaces is blocked where it stopped.
            depth = dr.select(walk.found, walk.t_opaque, dr.select(walk.blocked, walk.t_out, FAR))
            depth = dr.select(dr.isfinite(depth), depth, FAR)
            tau, t_in, t_out = walk.tau, walk.t_in, walk.t_out
            dr.eval(tau, t_in, t_out)
        else:
            pi = scene_data.scene.ray_intersect_preliminary(ray, coherent=True)
            depth = dr.select(pi.is_valid() & dr.isfinite(pi.t), pi.t, FAR)
    else:
        depth = dr.zeros(mi.Float, 0)
    dr.eval(depth)
    atlas = ShadowAtlas(depth=depth, resolution=R, forward=forward, right=right, up=up, origin=origin,
                        tan_lo=tan_lo, inv_texel=inv_texel, maps=[], settings=settings,
                        tau=tau if layered and n_faces else None, t_in=t_in if layered and n_faces else None,
                        t_out=t_out if layered and n_faces else None)
    atlas.maps = [ShadowMap(atlas=atlas, light=light, first_face=first, cube=cube) for light, first, cube in maps]
    return atlas
