"""Screen splatting of translucent objects: the diffusion sums at the G-buffer lanes (Chen et al. 2012).

Each cluster of a level (:mod:`approx.translucent_hierarchy`) scatters its terms
(:mod:`approx.translucent_kernel`) onto the receivers of a screen pyramid ``2^l`` times coarser than the
film, within a square footprint around its projection (:class:`approx.camera.Camera`) that covers the
level's band; a receiver is the mean position of the object's G-buffer samples in its pixel block. Per
level, clusters shrink by 4 and the footprint in coarse pixels stays the same, so the work is about the
object's pixel count times a constant per level -- not the square of the object's size. Coarse levels are
brought back to the lanes by bilinear interpolation weighted by receiver proximity (a joint-bilateral
upsampling in 3D: a coarse receiver far from the lane's own point -- across a silhouette of the object
itself -- gets no weight).

**What is fixed per view** (:meth:`ScreenSplats.view`, once per G-buffer): the object's lanes (everything
after the splats runs on them only), each level's receivers and the upsampling taps with their final
weights, and the splat pairs -- level 0's (sample, receiver) pairs inside its band, with their profile
terms (cached until the medium changes), and for coarser levels the (cluster, receiver) pairs a cluster
can reach whatever the lighting (its power-weighted centroid stays within the largest sample distance of
its area-weighted centre). Pairs are sorted by receiver, so the atomic adds to one receiver come from
neighbouring lanes. Per frame: cluster sums, the terms of the coarse levels' pairs, the scatter-adds and
four gathers per level and lane. ``scripts/bench_translucent.py`` (part ``timing``) measures the pass and
reports the pairs kept per level.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from .camera import Camera
from .settings import TranslucentSettings
from .translucent_hierarchy import SampleHierarchy, SampleLevel, TranslucentObject, band_weight, cluster_moments
from .translucent_kernel import by_receiver, cluster_terms, scatter_terms

__all__ = ["ScreenPairs", "ViewLevel", "ViewData", "ObjectSplat", "ScreenSplats"]


@dataclass
class ScreenPairs:
    """(cluster, receiver) pairs of one level for a fixed view, sorted by receiver.

    Attributes
    ----------
    cluster : mi.UInt32
        Cluster (level 0: sample of the object).
    receiver : mi.UInt32
        Receiver index in the level's screen grid.
    distance : mi.Float or None
        Level 0: the pair's distance (the samples do not move).
    position : mi.Point3f or None
        Levels >= 1: the receiver's position.
    """
    cluster: mi.UInt32
    receiver: mi.UInt32
    distance: mi.Float | None = None
    position: mi.Point3f | None = None


@dataclass
class ViewLevel:
    """One level's receivers and footprint for a fixed view, and its upsampling taps at the object's lanes."""
    Wl: int
    Hl: int
    cnt: mi.Float               # per receiver: G-buffer samples of the object in it
    pos: mi.Point3f             # per receiver: their mean position
    h: int                      # footprint half-size (coarse pixels)
    cut: bool                   # the footprint was capped at max_footprint
    taps: list                  # [(mi.UInt32, mi.Float)]: receiver index and normalised weight per lane
    pairs: ScreenPairs | None = None     # levels >= 1: the pairs a cluster can reach


@dataclass
class ViewData:
    """An object's view-dependent splat data (:meth:`ScreenSplats.view`)."""
    gbuffer: object
    lanes: mi.UInt32            # G-buffer lanes on the object
    levels: list                # of ViewLevel
    pairs0: ScreenPairs         # level 0: the (sample, receiver) pairs inside the band
    terms0: tuple | None = None  # (albedo array they were computed with, w phi, w E)


@dataclass
class ObjectSplat:
    """The diffusion sums of one object at its lanes (:meth:`ScreenSplats.splat`)."""
    s_phi: mi.Color3f
    s_E: mi.Color3f
    view: ViewData
    stats: list = field(default_factory=list)


class ScreenSplats:
    """Multiresolution screen splats of the translucent objects (module docstring).

    Parameters
    ----------
    camera : approx.camera.Camera
    settings : approx.settings.TranslucentSettings
        ``model``, ``upsample_sigma``, ``max_footprint``.
    """

    def __init__(self, camera: Camera, settings: TranslucentSettings):
        self.camera = camera
        self.settings = settings
        self._views: dict = {}
        self._views_of = None       # the samples the views were built for

    # -- fixed per view ---------------------------------------------------------------------------
    def view(self, hierarchy: SampleHierarchy, k: int, gbuffer, mine) -> ViewData:
        """What the splats of object ``k`` need that depends on the view only (cached per G-buffer).

        The object's lanes (compressed), per level the receiver pyramid and, at the lanes, the four
        upsampling taps with their final weights; and level 0's (sample, receiver) pairs that fall inside
        the band (their profile terms are cached per medium, :meth:`_level0_terms`).
        """
        if self._views_of is not hierarchy.samples:
            self._views, self._views_of = {}, hierarchy.samples
        key = (k, id(gbuffer))
        view = self._views.get(key)
        if view is not None and view.gbuffer is gbuffer:
            return view
        obj = hierarchy.objects[k]
        samples = hierarchy.samples
        dr.eval(mine)
        lanes = dr.compress(mine)
        pix = lanes // gbuffer.spp
        px, py = pix % gbuffer.width, pix // gbuffer.width
        p = dr.gather(mi.Point3f, gbuffer.points.p, lanes)
        z_min = float(np.min(self.camera.depth_np(samples.host[k].p))) if obj.count else 1.0
        levels = []
        for l, level in enumerate(obj.levels):
            Wl, Hl, cnt, pos = self._receivers(gbuffer, mine, l)
            h, cut = self._footprint(level, l, z_min)
            taps = self._upsample_taps(cnt, pos, Wl, Hl, l, px, py, p, obj)
            lv = ViewLevel(Wl, Hl, cnt, pos, h, cut, taps)
            if l > 0:
                lv.pairs = self._candidate_pairs(level, l, lv, z_min)
            levels.append(lv)
        # Level 0: the pairs of the fixed samples that reach a receiver within the band.
        lv0 = levels[0]
        kk = 2 * lv0.h + 1
        idx = dr.arange(mi.UInt32, obj.count * kk * kk)
        c, o = idx // (kk * kk), idx % (kk * kk)
        cp = dr.gather(mi.Point3f, samples.p, c + obj.first)
        q, active, d = self._footprint_lanes(cp, o, kk, lv0.h, 0, lv0, obj, obj.levels[0])
        dr.eval(active)
        keep = by_receiver(dr.compress(active), q)
        pairs0 = ScreenPairs(dr.gather(mi.UInt32, c, keep), dr.gather(mi.UInt32, q, keep),
                             distance=dr.gather(mi.Float, d, keep))
        dr.eval(pairs0.cluster, pairs0.receiver, pairs0.distance)
        view = ViewData(gbuffer, lanes, levels, pairs0)
        self._views[key] = view
        return view

    def _receivers(self, gbuffer, mine, level: int):
        """Receiver pyramid level: per coarse pixel, the count and mean position of the object's samples."""
        W, H, spp = gbuffer.width, gbuffer.height, gbuffer.spp
        Wl, Hl = (W + (1 << level) - 1) >> level, (H + (1 << level) - 1) >> level
        lane = dr.arange(mi.UInt32, gbuffer.size)
        pix = lane // spp
        x, y = (pix % W) >> level, (pix // W) >> level
        q = y * Wl + x
        cnt = dr.zeros(mi.Float, Wl * Hl)
        pos = dr.zeros(mi.Point3f, Wl * Hl)
        dr.scatter_reduce(dr.ReduceOp.Add, cnt, 1.0, q, mine)
        dr.scatter_reduce(dr.ReduceOp.Add, pos, mi.Point3f(gbuffer.points.p), q, mine)
        pos = pos / dr.maximum(cnt, 1.0)
        dr.eval(cnt, pos)
        return Wl, Hl, cnt, pos

    def _footprint(self, level: SampleLevel, l: int, z_min: float) -> tuple[int, bool]:
        """Half-size (coarse pixels) of a footprint covering the band's outer radius at the nearest depth."""
        r = level.outer
        near = z_min - r
        want = math.inf if near <= 1e-6 else self.camera.focal_px * r / near / (1 << l)
        h = int(math.ceil(want)) + 1 if math.isfinite(want) else self.settings.max_footprint + 1
        return min(h, self.settings.max_footprint), h > self.settings.max_footprint

    def _candidate_pairs(self, level: SampleLevel, l: int, lv: ViewLevel, z_min: float) -> ScreenPairs:
        """(cluster, receiver) pairs a cluster of level ``l >= 1`` can reach, whatever the lighting.

        Its centroid moves with the power, within ``extent`` of the area-weighted centre: receivers within
        ``outer + extent`` of that centre, searched in the footprint widened by the extent's projection.
        Per frame only these pairs are evaluated.
        """
        near = z_min - level.outer - level.extent_max
        grow = level.extent_max / near * self.camera.focal_px / (1 << l) if near > 1e-6 else self.settings.max_footprint
        h = min(lv.h + int(math.ceil(grow)) + 1, self.settings.max_footprint + 1)
        k = 2 * h + 1
        idx = dr.arange(mi.UInt32, level.count * k * k)
        c, o = idx // (k * k), idx % (k * k)
        cp = dr.gather(mi.Point3f, level.center, c)
        q, inside = self._footprint_receivers(cp, o, k, h, l, lv)
        active = inside & (dr.gather(mi.Float, lv.cnt, q, inside) > 0.0)
        rp = dr.gather(mi.Point3f, lv.pos, q, active)
        active &= dr.norm(rp - cp) < level.outer + dr.gather(mi.Float, level.extent, c)
        dr.eval(active)
        keep = by_receiver(dr.compress(active), q)
        out = ScreenPairs(dr.gather(mi.UInt32, c, keep), dr.gather(mi.UInt32, q, keep),
                          position=dr.gather(mi.Point3f, rp, keep))
        dr.eval(out.cluster, out.receiver, out.position)
        return out

    def _footprint_receivers(self, cp, o, k: int, h: int, l: int, lv: ViewLevel):
        """Receiver cell ``q`` of level ``l``'s screen grid under lane ``o`` of the ``k x k`` footprint (half-width
        ``h``) around the projection of ``cp``, and whether that cell is on screen (in front of the camera)."""
        dx, dy = mi.Int32(o % k) - h, mi.Int32(o // k) - h
        u, v, z = self.camera.project(cp)
        scale = 1.0 / (1 << l)
        qx = mi.Int32(dr.floor(u * scale)) + dx
        qy = mi.Int32(dr.floor(v * scale)) + dy
        inside = (qx >= 0) & (qy >= 0) & (qx < lv.Wl) & (qy < lv.Hl) & (z > 0.0)
        return mi.UInt32(dr.select(inside, qy * lv.Wl + qx, 0)), inside

    def _footprint_lanes(self, cp, o, k: int, h: int, l: int, lv: ViewLevel, obj: TranslucentObject,
                         level: SampleLevel):
        """Receiver index, activity and distance of the ``k x k`` footprint lanes around cluster points ``cp``."""
        q, inside = self._footprint_receivers(cp, o, k, h, l, lv)
        rc = dr.gather(mi.Float, lv.cnt, q, inside)
        active = inside & (rc > 0.0)
        rp = dr.gather(mi.Point3f, lv.pos, q, active)
        d = dr.norm(rp - cp)
        wband = band_weight(d, l, obj)
        active &= (wband > 0.0) & (d < level.outer)
        return q, active, d

    def _upsample_taps(self, cnt, pos, Wl, Hl, l, px, py, p, obj: TranslucentObject):
        """Upsampling of level ``l`` to lanes at pixels ``(px, py)``, points ``p``: bilinear, weighted by
        receiver proximity (module docstring); returns four ``(index, weight)`` taps, weights normalised."""
        if l == 0:
            return [(py * Wl + px, dr.full(mi.Float, 1.0, dr.width(px)))]
        scale = 1.0 / (1 << l)
        fx = (mi.Float(px) + 0.5) * scale - 0.5
        fy = (mi.Float(py) + 0.5) * scale - 0.5
        x0, y0 = dr.floor(fx), dr.floor(fy)
        tx, ty = fx - x0, fy - y0
        sigma = self.settings.upsample_sigma * obj.spacing * (1 << l)
        inv2s2 = 1.0 / (2.0 * sigma * sigma)
        taps = []
        wsum, wsum_plain = mi.Float(0.0), mi.Float(0.0)
        for ox, oy in ((0, 0), (1, 0), (0, 1), (1, 1)):
            qx, qy = mi.Int32(x0) + ox, mi.Int32(y0) + oy
            ok = (qx >= 0) & (qy >= 0) & (qx < Wl) & (qy < Hl)
            q = mi.UInt32(dr.select(ok, qy * Wl + qx, 0))
            ok &= dr.gather(mi.Float, cnt, q, ok) > 0.0
            bil = (tx if ox else 1.0 - tx) * (ty if oy else 1.0 - ty)
            rp = dr.gather(mi.Point3f, pos, q, ok)
            w_plain = dr.select(ok, bil + 1e-6, 0.0)
            w = w_plain * dr.exp(-dr.squared_norm(rp - p) * inv2s2)
            taps.append((q, w, w_plain))
            wsum += w
            wsum_plain += w_plain
        # Where every proximity weight vanishes (a receiver far from all four coarse ones), plain bilinear.
        good = wsum > 1e-4 * wsum_plain
        inv = dr.select(good, 1.0 / dr.maximum(wsum, 1e-30), 1.0 / dr.maximum(wsum_plain, 1e-30))
        out = []
        for q, w, w_plain in taps:
            wt = dr.select(good, w, w_plain) * inv
            dr.eval(q, wt)
            out.append((q, wt))
        return out

    def _level0_terms(self, obj: TranslucentObject, view: ViewData, samples):
        """Band-weighted profile terms of level 0's pairs (cached until the medium changes)."""
        if view.terms0 is None or view.terms0[0] is not obj.albedo:
            pairs = view.pairs0
            foot = dr.sqrt(dr.gather(mi.Float, samples.area, pairs.cluster + obj.first) * (1.0 / math.pi))
            t_phi, t_E = cluster_terms(obj, 0, pairs.distance, footprint=foot, model=self.settings.model).folded()
            dr.eval(t_phi, t_E)
            view.terms0 = (obj.albedo, t_phi, t_E)
        return view.terms0[1], view.terms0[2]

    # -- per frame --------------------------------------------------------------------------------
    def splat(self, hierarchy: SampleHierarchy, k: int, power, gbuffer, mine) -> ObjectSplat:
        """Diffusion sums ``(S_phi, S_E)`` of object ``k`` at its lanes (``view.lanes``), with per-level stats.

        Parameters
        ----------
        hierarchy : SampleHierarchy
        k : int
            Index of the object in ``hierarchy.objects``.
        power : mi.Color3f
            Power entering every sample.
        gbuffer : approx.gbuffer.GBuffer
        mine : mi.Bool
            Per G-buffer lane: on this object.
        """
        obj = hierarchy.objects[k]
        view = self.view(hierarchy, k, gbuffer, mine)
        n_obj = dr.width(view.lanes)
        s_phi = dr.zeros(mi.Color3f, n_obj)
        s_E = dr.zeros(mi.Color3f, n_obj)
        stats = []
        for l, level in enumerate(obj.levels):
            lv = view.levels[l]
            acc_phi = dr.zeros(mi.Color3f, lv.Wl * lv.Hl)
            acc_E = dr.zeros(mi.Color3f, lv.Wl * lv.Hl)
            if l == 0:
                pairs = view.pairs0
                t_phi, t_E = self._level0_terms(obj, view, hierarchy.samples)
                flux = dr.gather(mi.Color3f, power, pairs.cluster + obj.first)
                scatter_terms(acc_phi, acc_E, flux, t_phi, t_E, pairs.receiver)
            else:
                pairs = lv.pairs
                cl = cluster_moments(hierarchy.samples, obj, level, power)
                c = pairs.cluster
                d = dr.norm(pairs.position - dr.gather(mi.Point3f, cl.p, c))
                terms = cluster_terms(obj, l, d, footprint=dr.gather(mi.Float, cl.footprint, c),
                                      spread2=dr.gather(mi.Float, cl.spread2, c), model=self.settings.model)
                active = (terms.weight > 0.0) & (d < level.outer)
                flux = dr.gather(mi.Color3f, cl.power, c) * terms.weight
                scatter_terms(acc_phi, acc_E, flux, terms.phi, terms.E, pairs.receiver, active)
            a_phi, a_E = self._upsample(acc_phi, acc_E, lv.taps)
            s_phi += a_phi
            s_E += a_E
            stats.append({"level": l, "clusters": level.count, "footprint": 2 * lv.h + 1,
                          "lanes": dr.width(pairs.cluster), "band": [level.inner, level.outer], "cut": lv.cut})
        return ObjectSplat(s_phi, s_E, view, stats)

    @staticmethod
    def _upsample(acc_phi, acc_E, taps):
        """A level's sums at the object's lanes from its precomputed taps."""
        phi, E = mi.Color3f(0.0), mi.Color3f(0.0)
        for q, w in taps:
            active = w > 0.0
            phi += w * dr.gather(mi.Color3f, acc_phi, q, active)
            E += w * dr.gather(mi.Color3f, acc_E, q, active)
        return phi, E
