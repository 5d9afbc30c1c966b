"""Indirect edit: reach the paint by changing the surfaces that light the painted region.

The paint asks for light a surface shows (Nguyen et al. 2013 edit the surface light field), and on a glossy
surface much of it is reflected: the painted *receiver* keeps its BRDF; a *source* object seen by the
receiver's lobes changes. The PRC gives the receiver's indirect light at a painted sample ``s`` as a sum
over its splat caches ``c`` (weights ``w_sc``) and their lumitexel texels ``t``, each of which sees one
hit record ``y_ct`` (the precomputed visibility of :mod:`approx.lumitexel`; :mod:`edit.records`) with
radiance ``L_ct``:
    L_ind(s) = sum_c w_sc sum_t a_t(s, c) L_ct,
    a_t = kd_s W_t^1(n_s) + ks_s (alpha+2)/(alpha+1) (n.wo) W_t^alpha(R(wo_s))

with ``W_t^a(d) = (a+1)/(2 pi) max(0, d_t . d)^a Omega_t`` the receiver's normalised lobe over texel ``t``
(direction ``d_t``, solid angle ``Omega_t``, in the cache's frame): the lobe weighting of PRC's
pre-convolution, evaluated exactly per texel. The part due to the source ``o`` is ``G_so = sum over
y_ct on o``. A diffuse source's radiance scales with its ``kd``, so to change the sample by
``Delta_s = T_s - L_s`` its source records must be brightened by ``m_s = 1 + Delta_s / G_so`` (per channel).
Each source record gets the factor that best serves the samples that see it, the ratio of sums weighted by
what the record gives each sample (``c_s = w_sc a_t(s, c) L_ct``):
    m_ct = sum_s c_s (G_so + Delta_s) / sum_s c_s G_so,

its new ``kd = clip(m_ct kd_ct, 0, 1 - ks)`` -- the direct solve of :mod:`edit.solve` for a diffuse surface
whose target radiance is ``m_ct L_ct`` -- and the records become the edit samples that
:mod:`edit.propagate` interpolates over the source surface. Rounds of refinement redo this with the
re-rendered residual (the lumitexels re-shaded with the new source), which also absorbs what the linear
model leaves out (the source's light reaching the receiver over longer paths).

Known simplifications: the source is assumed diffuse (a glossy source's lobe is scaled as if it followed
``kd``); one source object per painted receiver (the one whose records carry the largest share of the
receiver's lobe weights, or ``--source``). The transport is dense over (sample, cache, texel), so the edit
is far from interactive; most of a round is reading the records' current radiance (the lumitexels
``D + I`` of every cache are assembled to gather a few texels). ``scripts/bench_edit.py --mode indirect``
measures its cost.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from approx.paraboloid import paraboloid_grid
from matedit.core.color import luminance
from matedit.core.errors import UserError

from .paint import Paint
from .propagate import EditSamples
from .results import ObjectEdit, ObjectMap
from .solve import sub_pairs

__all__ = ["IndirectPlan", "MAX_RECEIVER_SAMPLES"]

#: Records whose weight ``sum c G`` is below this fraction of the largest are left out of the edit samples:
#: seen that little, their factor is decided by one or two samples, and the propagation over the source
#: would show them as patches; the well-seen records' change spreads over the surface instead.
MIN_CONFIDENCE = 1e-2

#: The indirect edit's automatic ``sigma_p`` is this many times the direct edit's (twice the neighbours).
INDIRECT_SMOOTHING = 4.0

#: Painted samples the transport uses at most per receiver (a seeded subset beyond): its cost grows with
#: them; ``scripts/bench_edit.py --mode indirect`` measures cost and residual.
MAX_RECEIVER_SAMPLES = 512


@dataclass
class _Transport:
    """Pairs ``(painted sample, cache, texel)`` of a receiver's indirect light (NumPy; module docstring).

    ``lanes``, ``pixels`` (S,): the painted samples' G-buffer lanes and their pixels; ``row_lane`` (R,):
    each (sample, cache) pair's sample (index into ``lanes``); ``a`` (R, T, 3): the lobe weights
    ``w_sc a_t(s, c)``; ``records`` (R, T): the hit record each pair's texel sees.
    """
    lanes: np.ndarray
    pixels: np.ndarray
    row_lane: np.ndarray
    a: np.ndarray
    records: np.ndarray


def _transport(session, receiver: int, mask: np.ndarray) -> _Transport:
    """The receiver's transport over its painted samples (a seeded subset of at most MAX_RECEIVER_SAMPLES)."""
    gb = session.gbuffer
    spp = gb.spp
    pixels = np.flatnonzero(mask.reshape(-1))
    ids = np.asarray(gb.points.object_id, dtype=np.int64).reshape(-1, spp)[pixels]
    first = np.argmax(ids == receiver, axis=1)                       # a sample of the pixel on the receiver
    lanes = pixels * spp + first
    rng = np.random.default_rng(session.edit_settings.seed)
    if lanes.size > MAX_RECEIVER_SAMPLES:
        keep = np.sort(rng.choice(lanes.size, MAX_RECEIVER_SAMPLES, replace=False))
        lanes, pixels = lanes[keep], pixels[keep]
    pairs = sub_pairs(session.renderer.splat_pairs().pairs, lanes, session.pair_start)
    row_lane = np.asarray(pairs.query, dtype=np.int64)               # index into lanes
    cache = np.asarray(pairs.cache, dtype=np.int64)
    weight = np.asarray(pairs.weight, dtype=np.float64)
    li = mi.UInt32(lanes[row_lane].astype(np.uint32))
    n = np.asarray(dr.gather(mi.Vector3f, gb.points.n, li), dtype=np.float64).T
    wo = np.asarray(dr.gather(mi.Vector3f, gb.wo, li), dtype=np.float64).T
    kd = np.asarray(dr.gather(mi.Color3f, gb.points.kd, li), dtype=np.float64).T
    ks = np.asarray(dr.gather(mi.Color3f, gb.points.ks, li), dtype=np.float64).T
    alpha = session.alpha_of(receiver)
    caches = session.renderer.caches()
    s, t, cn = caches.frames_numpy()
    n = np.where((np.einsum("rc,rc->r", n, wo) < 0)[:, None], -n, n)   # facing normal
    r = 2.0 * np.einsum("rc,rc->r", n, wo)[:, None] * n - wo
    local = lambda v: np.stack([np.einsum("rc,rc->r", v, s[cache]), np.einsum("rc,rc->r", v, t[cache]),
                                np.einsum("rc,rc->r", v, cn[cache])], axis=1)
    n_l, r_l = local(n), local(r)
    lum = session.renderer.lumitexels()
    grid = paraboloid_grid(lum.size)
    d = grid.direction[grid.traced]                                  # (T, 3)
    omega = grid.solid_angle[grid.traced]
    cos_o = np.clip(np.einsum("rc,rc->r", n, wo), 0.0, 1.0)
    # (R, T) lobe weights in float32 (they only weight a least-squares-like average).
    f32 = np.float32
    d32, om32 = d.astype(f32), omega.astype(f32)
    w1 = np.clip(n_l.astype(f32) @ d32.T, 0.0, None) * (om32 / f32(np.pi))
    wa = np.clip(r_l.astype(f32) @ d32.T, 0.0, None) ** f32(alpha) * (om32 * f32((alpha + 1.0) / (2.0 * np.pi)))
    k_spec = (alpha + 2.0) / (alpha + 1.0) * cos_o
    a = (weight[:, None] * kd).astype(f32)[:, None, :] * w1[..., None] \
        + (weight[:, None] * ks * k_spec[:, None]).astype(f32)[:, None, :] * wa[..., None]      # (R, T, 3)
    records = (cache[:, None] * grid.traced_count + np.arange(grid.traced_count)[None, :]).astype(np.int64)
    return _Transport(lanes=lanes, pixels=pixels, row_lane=row_lane, a=a, records=records)


@dataclass
class IndirectPlan:
    """The indirect edit of one painted receiver through one source object (module docstring).

    What stays fixed over the rounds: the (sample, texel) pairs that see the source, their lobe weights and
    the distinct records they see; only the records' radiance and the render change from round to round.

    Attributes
    ----------
    receiver : int
        The painted object (its BRDF stays).
    mask : numpy.ndarray of bool (H, W)
        Its painted pixels.
    source : int
        The object edited.
    share : float
        The source's share of the lobe weights of the receiver's painted samples.
    lanes, pixels : numpy.ndarray (S,)
        The painted samples used: G-buffer lanes and their flat pixel indices.
    row_lane : numpy.ndarray (K,)
        Per pair that sees the source: its sample (index into ``lanes``).
    weights : numpy.ndarray (K, 3)
        Per such pair: ``w_sc a_t(s, c)``.
    records : numpy.ndarray (U,)
        The distinct source records seen (lanes ``c T + t``).
    record_of_pair : numpy.ndarray (K,)
        Per such pair: its record (index into ``records``).
    base : ObjectMap or None
        The source's map before the edit (set by round 0).
    neighbours : dict
        The propagation's neighbour search, kept over the rounds.
    """
    receiver: int
    mask: np.ndarray
    source: int
    share: float
    lanes: np.ndarray
    pixels: np.ndarray
    row_lane: np.ndarray
    weights: np.ndarray
    records: np.ndarray
    record_of_pair: np.ndarray
    base: ObjectMap | None = None
    neighbours: dict = field(default_factory=dict)

    @classmethod
    def build(cls, session, receiver: int, mask: np.ndarray, paint: Paint, *, source=None,
              similarity=None) -> "IndirectPlan":
        """Precompute the receiver's transport and pick the source object (``source``: a name or id; default
        the object whose records carry the largest share of the receiver's lobe weights)."""
        with session.timed("factors"):
            return cls._build(session, receiver, mask, paint, source)

    @classmethod
    def _build(cls, session, receiver: int, mask: np.ndarray, paint: Paint, source) -> "IndirectPlan":
        names, materials = session.names, session.scene_data.materials
        tr = _transport(session, receiver, mask)
        rec_obj = session.records.objects()[tr.records]
        hit = rec_obj.reshape(-1) >= 0                                     # escaped rays light nothing
        contrib = np.where(hit, luminance(tr.a).reshape(-1), 0.0)
        totals = np.bincount(np.where(hit, rec_obj.reshape(-1), 0), weights=contrib, minlength=len(names))
        totals[receiver] = 0.0
        if source is not None:
            src = materials.index(source)
            if src == receiver:
                raise UserError(f"--source {source}", "the source is the painted object itself",
                                "name another object, or use --mode direct")
        else:
            totals_ok = totals * materials.reflects
            if totals_ok.max() <= 0:
                raise UserError(paint.source, f"no other surface lights the paint on '{names[receiver]}'",
                                "paint where the object reflects other objects, or use --mode direct")
            src = int(np.argmax(totals_ok))
        share = float(totals[src] / max(totals.sum(), 1e-30))
        if totals[src] <= 0:
            raise UserError(f"--source {names[src]}", f"no light from '{names[src]}' reaches the paint "
                            f"on '{names[receiver]}' (it is not seen by the painted surface's lobes)",
                            "name an object the painted surface reflects, or leave --source out")
        on_src = rec_obj == src                                            # (R, T)
        rows = np.nonzero(on_src)[0]
        uniq, inv = np.unique(tr.records[on_src], return_inverse=True)
        return cls(receiver=receiver, mask=mask, source=src, share=share, lanes=tr.lanes, pixels=tr.pixels,
                   row_lane=tr.row_lane[rows], weights=tr.a[on_src], records=uniq, record_of_pair=inv)

    def apply(self, session, paint: Paint, previous: np.ndarray | None) -> ObjectEdit:
        """One round (module docstring): update the source's map from the current render.

        Round 0 (``previous`` None) starts from the render before the edit; later rounds from the previous
        round's render (the lumitexels re-shaded with the new source), so the linear model's error is
        corrected.
        """
        src = self.source
        with session.timed("solve"):
            current = (session.render() if previous is None else previous).reshape(-1, 3)
            target = paint.target.reshape(-1, 3)
            uniq, inv, a, row_lane = self.records, self.record_of_pair, self.weights, self.row_lane
            rad = session.records.radiance(uniq)                           # (U, 3): records' radiance now
            g = _sum_rows(row_lane, a * rad[inv], self.lanes.size)         # G_so per painted sample
            delta = target[self.pixels] - current[self.pixels]
            # Per record, the ratio of sums over the samples that see it, weighted by what the record gives
            # each one (c = a L): m = sum c (G + Delta) / sum c G. A mean of the samples' own factors
            # 1 + Delta/G instead lets samples that see little of the source (G ~ 0) blow the factor up and
            # leaves the source blotchy.
            c = a * rad[inv]                                               # (K, 3)
            num = _sum_rows(inv, c * (g + delta)[row_lane], uniq.size)
            den = _sum_rows(inv, c * g[row_lane], uniq.size)
            seen = den.max(axis=1) > MIN_CONFIDENCE * max(den.max(), 1e-30)
            m_rec = np.clip(np.where(den > 0, num / np.maximum(den, 1e-30), 1.0), 0.0, 50.0)[seen]
            idx = mi.UInt32(uniq[seen].astype(np.uint32))
            pts = session.records.points
            kd_cur = np.asarray(dr.gather(mi.Color3f, pts.kd, idx), dtype=np.float64).T
            ks_cur = np.asarray(dr.gather(mi.Color3f, pts.ks, idx), dtype=np.float64).T
            kd0, ks0 = session.surfaces.original_brdf(pts, idx)
            kd_new = np.clip(kd_cur * m_rec, 0.0, np.maximum(1.0 - ks_cur, 0.0))
            clamped = float(np.mean(np.any(np.abs(kd_new - kd_cur * m_rec) > 1e-6, axis=1)))
            p = np.asarray(dr.gather(mi.Point3f, pts.p, idx), dtype=np.float64).T
            nrm = np.asarray(dr.gather(mi.Vector3f, pts.n, idx), dtype=np.float64).T
            samples = EditSamples(position=p, normal=nrm, brdf=np.concatenate([kd0, ks0], axis=1),
                                  delta_kd=kd_new - kd0, delta_ks=np.zeros_like(kd0))
        if previous is None:
            self.base = session.current_map(src)
        # Smoother than a direct edit: the paint fixes what the receiver shows, which many source maps give
        # (one record's factor is decided by a few samples); a wider blend keeps the source's change smooth.
        sim = dataclasses.replace(session.edit_settings.similarity, reach="object")  # as before the reach settings
        if sim.sigma_position is None:
            sim = dataclasses.replace(sim, position_scale=sim.position_scale * INDIRECT_SMOOTHING,
                                      neighbours=min(256, sim.neighbours * 2))
        mp, info = session.build_map(src, samples, self.base, "diffuse", self.base.alpha, similarity=sim,
                                     cache=self.neighbours)
        session.set_map(src, mp)
        return ObjectEdit(object_id=src, name=session.names[src], mode="indirect", option="diffuse",
                          alpha=self.base.alpha, painted_pixels=int(self.mask.sum()), edit_samples=int(samples.count),
                          predicted_delta_e_median=None, clamped_fraction=clamped,
                          receivers=[session.names[self.receiver]],
                          info={"similarity": info, "source_share": self.share,
                                "receiver_samples": int(self.lanes.size)})


def _sum_rows(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """``out[i] = sum of values[index == i]`` per channel, (n, 3) (``np.bincount``: vectorised, no ``add.at``)."""
    return np.stack([np.bincount(index, weights=values[:, c], minlength=n) for c in range(values.shape[1])], axis=1)
