"""Indirect edit: reach the paint by changing every surface that lights the painted region.

The paint asks for light a surface shows (Nguyen et al. 2013 edit the surface light field), and on a glossy
surface much of it is reflected: the painted *receiver* keeps its BRDF; the *sources* it sees through its
lobes change. Nguyen et al. propagate the wanted change of the painted region to every surface point that
lights it, weighted by the receiver's BRDF, and solve each source like a direct edit. Here:

Transport. The PRC gives the receiver's indirect light at a painted sample ``s`` as a sum over its splat
caches ``c`` (weights ``w_sc``) and their lumitexel texels ``t``, each of which sees one hit record
``r = y_ct`` (the precomputed visibility of :mod:`approx.lumitexel`; :mod:`edit.records`) with radiance
``L_r`` (the record's outgoing radiance towards the cache):
    L_ind(s) = sum_r A_sr L_r,     A_sr = sum_{(c, t): y_ct = r} w_sc a_t(s, c),
    a_t = kd_s W_t^1(n_s) + ks_s (alpha+2)/(alpha+1) (n.wo) W_t^alpha(R(wo_s))

with ``W_t^a(d) = (a+1)/(2 pi) max(0, d_t . d)^a Omega_t`` the receiver's normalised lobe over texel ``t``
(direction ``d_t``, solid angle ``Omega_t``, in the cache's frame): the lobe weighting of PRC's
pre-convolution, evaluated exactly per texel. ``A`` (samples x records, per channel) is the receiver's
BRDF-weighted view of its sources; it stays fixed (the receiver's BRDF does).

The records' linear model. A record on a source with Phong parameters ``(kd_r, ks_r, alpha)`` sends
    L_r = kd_r D_r + ks_r S_r(alpha),
    D_r = sum_l E_l V_l / pi + I^d_r,     S_r(alpha) = sum_l E_l V_l (alpha'+2)/(2 pi) max(0, cos_r,l)^alpha' + I^s_r

the direct light through the shadow maps (the lumitexels' stored ``E V`` and ``cos_r = wo . R(wi)``, the
exponent widened by the texel's footprint, :func:`approx.lumitexel.widened_exponent`) plus the record's own
indirect light ``I_r = L_r - direct_r`` (the iterated term). The split of ``I_r`` between the lobes is not
stored; it is taken in proportion to the current albedos, ``I^d_r = I^s_r = I_r / (kd_r + ks_r)``, exact for
a purely diffuse or purely specular source (the refinement rounds absorb the rest).

Step 1, the least-squares spread over the sources. The wanted change of the painted samples,
``Delta_s = T_s - L_s``, is spread over the records of every source at once, a least-squares problem
``A dL = Delta`` with bounds ``0 <= L_r + dL_r <= U_r``, where ``U_r = max(D_r, S_r(alpha_r))`` is the largest radiance an admissible BRDF lets the record send
(``kd + ks <= 1``: the triangle's vertices). The unknowns are per *source region* ``g`` (the records of a
source binned on a grid of :data:`REGION_CELLS` cells along its longest side): a relative change ``x_g``
of the region's radiance, ``dL_r = u_r x_g(r)`` with ``u_r = L_r + DARK_RANGE U_r`` -- the region's BRDF
scaled (a kd change for a diffuse source, kd and ks together for a glossy one), plus a little of the
range so that a dark region can brighten. Per channel:
    minimise_x  |A diag(u) R x - Delta|^2 + lambda sum_g x_g^2 / p_g,     lo_g <= x_g <= hi_g

with ``R`` the records-to-regions indicator, the bounds the region's mean of ``-L_r / u_r`` and
``(U_r - L_r) / u_r``, and the prior ``p_g`` the region's share of what the paint sees (its squared
column norm of ``A``, the largest 1): the change goes to the surfaces the paint mostly shows, while the
others take only what those cannot give. ``lambda`` is :data:`RIDGE` times the largest squared column
norm; with it the problem is well posed (regions outnumber the painted samples), and among the changes
that reach the paint it keeps the smallest. The bounds are met by an active set (:func:`spread_change`):
unknowns that leave them are fixed at the bound and the rest re-solved for the residual (in the primal or
the dual form, whichever is smaller), fixed ones whose gradient points inside are released, until the set
is stable.

Step 2, each source solved like a direct edit. Each source's records, with targets ``L_r + dL_r`` and
factors ``D_r``, ``S_r(alpha)`` for every candidate exponent, go through the direct edit's per-pixel solve
(:func:`edit.solve.solve_pixels`: options diffuse (kd), specular (ks, alpha from the candidates) and joint
(both, kept only with the settings' margin)): each source chooses its own option, so glossy sources (the
floor, the sphere, the back wall as seen in another glossy surface) get ``ks`` and ``alpha`` changes where
that reaches the targets better. The option is chosen on the records best seen (:data:`OPTION_RECORDS`) and
then solved on all of them. The records become the edit samples that :mod:`edit.propagate` spreads over the
source surface (records seen less than :data:`MIN_CONFIDENCE` of the source's best are left out: their
change is decided by one or two samples and would show as patches).

Rounds of refinement redo both steps with the re-rendered residual and the records' new radiance (the
lumitexels re-shaded with the new sources), keeping each source's option and exponent: a Newton step on the
rendered residual, which also absorbs what the linear model leaves out (the sources' light reaching the
receiver over longer paths, the lobe split of ``I_r``).

One plan per painted receiver edits several sources: :meth:`IndirectPlan.apply_all` returns one
:class:`edit.results.ObjectEdit` per source; :meth:`IndirectPlan.apply` applies them all and returns the main
one (the source with the largest share of the receiver's lobe weights), with every source listed in its
``info["sources"]``. ``scripts/bench_edit.py --mode indirect`` measures the cost.

Known simplifications: the linear model holds each source's records' own indirect light fixed apart from the
albedo split above, so a source lit mostly by another source's light (the ceiling by the walls) is modelled
as if its light stayed; the refinement rounds see the difference. Step 1 treats the channels apart (the
bounds and the solve are per channel); the option of a source is chosen once, in round 0.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from approx.lumitexel import widened_exponent
from approx.paraboloid import paraboloid_grid
from matedit.core.color import display, luminance
from matedit.core.errors import UserError
from matedit.core.metrics import delta_e2000
from reference.phong import phong_lobes

from .maps import as_rows
from .paint import Paint
from .propagate import EditSamples
from .results import ObjectEdit, ObjectMap
from .settings import Similarity
from .solve import DEFAULT_ALPHAS, OPTIONS, PixelFactors, solve_pixels, sub_pairs

__all__ = ["IndirectPlan", "spread_change", "MAX_RECEIVER_SAMPLES"]

#: Records whose weight (column norm of ``A``) is below this fraction of their source's largest are left out
#: of the edit samples (module docstring, step 2).
MIN_CONFIDENCE = 1e-2

#: Sources whose share of the receiver's lobe weights (on hit records) is below this are not edited: they
#: barely reach the paint, and each source edited costs a map propagation.
MIN_SOURCE_SHARE = 0.02

#: Sources that take less than this fraction of the change step 1 sends the paint are left out (round 0). Low,
#: as the method has it (every surface lighting the paint takes its part): a minor source then takes a faint
#: tint over all of its surface (the ceiling seen at the edge of the back wall's reflection of the left wall);
#: ``--source`` restricts an edit to one source.
MIN_SOURCE_CHANGE = 0.05

#: ``lambda`` of step 1 as a fraction of the largest squared column norm of ``M`` (module docstring).
RIDGE = 1e-4

#: Records a source's option (diffuse, specular@alpha, joint@alpha) is chosen on at most (its best seen).
OPTION_RECORDS = 1024

#: Step 1's unit of change of a record, ``u_r = L_r + DARK_RANGE U_r`` (module docstring): mostly its own
#: radiance (a region's BRDF scaled), and a little of its admissible range, so dark records can brighten.
DARK_RANGE = 0.05

#: Cells along the longest side of a source's records' bounding box: the source regions of step 1.
REGION_CELLS = 12

#: Active-set passes of step 1 at most.
MAX_PASSES = 50

#: The indirect edit's automatic ``sigma_p`` is this many times the direct edit's (twice the neighbours).
INDIRECT_SMOOTHING = 4.0

#: Painted samples the transport uses at most per receiver (a seeded subset beyond): its cost grows with
#: them; ``scripts/bench_edit.py --mode indirect`` measures cost and residual.
MAX_RECEIVER_SAMPLES = 256


def spread_change(a: np.ndarray, delta: np.ndarray, lower: np.ndarray, upper: np.ndarray, *,
                  prior: np.ndarray | None = None, ridge: float | None = None,
                  max_passes: int = MAX_PASSES) -> np.ndarray:
    """Step 1 for one channel: ``x`` minimising ``|A x - Delta|^2 + lambda sum_g x_g^2 / p_g`` with
    ``lower <= x <= upper`` (module docstring; ``A`` here is the transport onto the regions' relative change).

    Parameters
    ----------
    a : numpy.ndarray (S, G)
        The samples' response to each unknown.
    delta : numpy.ndarray (S,)
        Wanted change of the samples.
    lower, upper : numpy.ndarray (G,)
        Bounds (``lower <= 0 <= upper``).
    prior : numpy.ndarray (G,), optional
        ``p_g`` in (0, 1]: how freely each unknown may change (default all 1).
    ridge : float, optional
        ``lambda`` as a fraction of the largest squared column norm of ``A diag(sqrt p)`` (default :data:`RIDGE`).
    max_passes : int
        Active-set passes at most.

    Returns
    -------
    numpy.ndarray (G,)
        Within the bounds.

    Notes
    -----
    With ``z = x / sqrt(p)`` the problem is a ridge regression on ``M = A diag(sqrt p)``. Each pass solves
    the free unknowns for the residual left by the fixed ones, in the primal (``G_F x G_F``) form when the
    free unknowns are fewer than the samples and the fixed ones, else in the dual (``S x S``) form, whose
    matrix is that of all unknowns less the fixed ones' outer products: it is inverted once and each pass
    solves only a system the size of the fixed set (Woodbury); unknowns leaving their bounds are fixed there, fixed ones whose
    gradient points into the interval are released, until the set is stable (the KKT conditions).
    """
    n_s, n_g = a.shape
    if n_s == 0 or n_g == 0:
        return np.zeros(n_g)
    sp = np.sqrt(np.ones(n_g) if prior is None else np.clip(prior, 1e-12, None))
    m = a * sp[None, :]
    lam = (RIDGE if ridge is None else ridge) * max(float(np.einsum("sg,sg->g", m, m).max()), 1e-30)
    lo, hi = np.minimum(lower, 0.0) / sp, np.maximum(upper, 0.0) / sp          # bounds of z
    z = np.zeros(n_g)
    fixed = np.zeros(n_g, dtype=bool)
    k_inv = None                                   # (M M^T + lambda I)^-1, factored once for every pass
    for _ in range(max_passes):
        free = ~fixed
        n_fix = int(fixed.sum())
        resid = delta - m[:, fixed] @ z[fixed]
        if n_g - n_fix <= n_s and (n_g <= n_s or n_g - n_fix <= n_fix):
            mf = m[:, free]
            zf = np.linalg.solve(mf.T @ mf + lam * np.eye(mf.shape[1]), mf.T @ resid)
        else:
            # The dual form, M_F M_F^T + lambda I = K - M_D M_D^T (D: the fixed unknowns), by the Woodbury
            # identity on K = M M^T + lambda I: one S x S inverse per call, a |D| x |D| solve per pass.
            if k_inv is None:
                k_inv = np.linalg.inv(m @ m.T + lam * np.eye(n_s))
            y = k_inv @ resid
            if n_fix:
                md = m[:, fixed]
                kd = k_inv @ md
                y = y + kd @ np.linalg.solve(np.eye(n_fix) - md.T @ kd, md.T @ y)
            zf = m[:, free].T @ y
        z_new = z.copy()
        z_new[free] = zf
        grad = m.T @ (m @ z_new - delta) + lam * z_new
        out = z_new < lo - 1e-12
        out |= z_new > hi + 1e-12
        release = fixed & (((z_new <= lo + 1e-12) & (grad < 0)) | ((z_new >= hi - 1e-12) & (grad > 0)))
        release &= lo < hi
        z = np.clip(z_new, lo, hi)
        new_fixed = (fixed & ~release) | out
        if np.array_equal(new_fixed, fixed):
            break
        fixed = new_fixed
    return z * sp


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
    # (R, T) lobe weights in float32 (they weight a least-squares problem).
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
class _RecordFactors:
    """The records' linear model now (module docstring): ``L = kd D + ks S(alpha)``, NumPy (U, 3) each."""
    radiance: np.ndarray
    kd: np.ndarray
    ks: np.ndarray
    diffuse: np.ndarray
    specular: dict          # exponent -> (U, 3)
    alpha: np.ndarray       # (U,): each record's object's exponent now


@dataclass
class _Source:
    """One source's part of the plan: its records (indices into the plan's ``records``) and its choice."""
    obj: int
    share: float
    index: np.ndarray
    confident: np.ndarray           # (len(index),) bool: records used as edit samples
    option: str | None = None
    alpha: float | None = None
    base: ObjectMap | None = None
    kd_base: np.ndarray | None = None
    ks_base: np.ndarray | None = None
    neighbours: dict = field(default_factory=dict)


@dataclass
class IndirectPlan:
    """The indirect edit of one painted receiver through every source that lights it (module docstring).

    What stays fixed over the rounds: the transport ``A`` over the distinct records the painted samples see
    on the sources, the records' direct-light terms and the sources' options; the records' radiance and the
    render change from round to round.

    Attributes
    ----------
    receiver : int
        The painted object (its BRDF stays).
    mask : numpy.ndarray of bool (H, W)
        Its painted pixels.
    sources : list of _Source
        The objects edited, largest share of the receiver's lobe weights first.
    lanes, pixels : numpy.ndarray (S,)
        The painted samples used: G-buffer lanes and their flat pixel indices.
    pair_sample, pair_record : numpy.ndarray (K,)
        Per (sample, cache, texel) pair on a source: its sample (index into ``lanes``) and record (index into
        ``records``); ``A`` is their sum.
    pair_weight : numpy.ndarray (K, 3)
        Its lobe weight ``w_sc a_t(s, c)``.
    records : numpy.ndarray (U,)
        The distinct source records seen (lanes ``c T + t``).
    record_weight : numpy.ndarray (U,)
        Each record's column norm of ``A`` (how much the paint sees of it).
    region : numpy.ndarray (U,)
        Each record's source region (the unknowns of step 1), ``n_regions`` in all.
    alphas : tuple of float
        Candidate exponents of the sources' specular and joint options.
    similarity : Similarity or None
        The sources' map propagation (None: the session's, widened by :data:`INDIRECT_SMOOTHING`).
    """
    receiver: int
    mask: np.ndarray
    sources: list
    lanes: np.ndarray
    pixels: np.ndarray
    pair_sample: np.ndarray
    pair_record: np.ndarray
    pair_weight: np.ndarray
    records: np.ndarray
    record_weight: np.ndarray
    region: np.ndarray
    alphas: tuple
    similarity: Similarity | None = None
    n_regions: int = 0
    _static: dict = field(default_factory=dict)

    @property
    def source(self) -> int:
        """The main source (largest share)."""
        return self.sources[0].obj

    @classmethod
    def build(cls, session, receiver: int, mask: np.ndarray, paint: Paint, *, source=None,
              similarity: Similarity | None = None, alphas=DEFAULT_ALPHAS) -> "IndirectPlan":
        """Precompute the receiver's transport over its sources (``source``: a name or id restricts the edit to
        that object; default every object lighting the paint with at least :data:`MIN_SOURCE_SHARE` of the
        receiver's lobe weights). ``similarity``: the sources' map propagation instead of the session's."""
        with session.timed("factors"):
            return cls._build(session, receiver, mask, paint, source, similarity, alphas)

    @classmethod
    def _build(cls, session, receiver, mask, paint, source, similarity, alphas) -> "IndirectPlan":
        names, materials = session.names, session.scene_data.materials
        tr = _transport(session, receiver, mask)
        rec_obj = session.records.objects()[tr.records]
        hit = rec_obj >= 0                                                 # escaped rays light nothing
        contrib = np.where(hit, luminance(tr.a), 0.0)
        totals = np.bincount(np.where(hit, rec_obj, 0).reshape(-1), weights=contrib.reshape(-1),
                             minlength=len(names))
        totals[receiver] = 0.0
        editable = totals * materials.reflects
        share = totals / max(totals.sum(), 1e-30)
        if source is not None:
            src = materials.index(source)
            if src == receiver:
                raise UserError(f"--source {source}", "the source is the painted object itself",
                                "name another object, or use --mode direct")
            if totals[src] <= 0:
                raise UserError(f"--source {names[src]}", f"no light from '{names[src]}' reaches the paint "
                                f"on '{names[receiver]}' (it is not seen by the painted surface's lobes)",
                                "name an object the painted surface reflects, or leave --source out")
            chosen = [src]
        else:
            if editable.max() <= 0:
                raise UserError(paint.source, f"no other surface lights the paint on '{names[receiver]}'",
                                "paint where the object reflects other objects, or use --mode direct")
            order = np.argsort(-editable, kind="stable")
            chosen = [int(o) for o in order if editable[o] > 0 and share[o] >= MIN_SOURCE_SHARE]
            if not chosen:
                chosen = [int(order[0])]
        on_src = np.isin(rec_obj, chosen)                                  # (R, T)
        rows = np.nonzero(on_src)[0]
        uniq, inv = _unique_lanes(tr.records[on_src], session.records.objects().size)
        a = tr.a[on_src]                                                   # (K, 3) float32
        col = np.sqrt(np.bincount(inv, weights=np.einsum("kc,kc->k", a, a, dtype=np.float64), minlength=uniq.size))
        obj_of = session.records.objects()[uniq]
        plan = cls(receiver=receiver, mask=mask, sources=[], lanes=tr.lanes, pixels=tr.pixels,
                   pair_sample=tr.row_lane[rows], pair_record=inv.reshape(-1), pair_weight=a, records=uniq,
                   record_weight=col, region=np.zeros(uniq.size, dtype=np.int64),
                   alphas=tuple(float(x) for x in alphas), similarity=similarity)
        plan._static = plan._record_static(session)
        n_regions = 0
        for o in chosen:
            index = np.flatnonzero(obj_of == o)
            w = col[index]
            plan.region[index] = n_regions + _regions(plan._static["position"][index])
            n_regions = int(plan.region.max()) + 1 if index.size else n_regions
            confident = w > MIN_CONFIDENCE * max(float(w.max(initial=0.0)), 1e-30)
            if confident.any():
                plan.sources.append(_Source(obj=o, share=float(share[o]), index=index, confident=confident))
        plan.n_regions = n_regions
        return plan

    def _record_static(self, session) -> dict:
        """What the records' factors read that no edit changes: per light ``E V`` and ``cos_r``, the texel
        footprints, positions and normals, the original BRDF (NumPy)."""
        lum = session.renderer.lumitexels()
        idx = mi.UInt32(self.records.astype(np.uint32))
        ev = [dr.gather(mi.Color3f, e, idx) for e, _ in lum.light_terms]
        cos_r = [dr.gather(mi.Float, c, idx) for _, c in lum.light_terms]
        foot = dr.gather(mi.Float, lum.footprint, idx)
        pts = session.records.points
        p = dr.gather(mi.Point3f, pts.p, idx)
        n = dr.gather(mi.Vector3f, pts.n, idx)
        dr.eval(ev, cos_r, foot, p, n)
        kd0, ks0 = session.surfaces.original_brdf(pts, idx)
        return {"ev": ev, "cos_r": cos_r, "footprint": foot, "position": as_rows(p), "normal": as_rows(n),
                "brdf": np.concatenate([kd0, ks0], axis=1)}

    def _factors(self, session, exponents) -> _RecordFactors:
        """The records' linear model now (module docstring): radiance, parameters and ``D``, ``S(alpha)``."""
        st = self._static
        idx = mi.UInt32(self.records.astype(np.uint32))
        pts = session.records.points
        kd_j, ks_j = dr.gather(mi.Color3f, pts.kd, idx), dr.gather(mi.Color3f, pts.ks, idx)
        obj_alpha = np.ones(self.records.size)
        for src in self.sources:
            obj_alpha[src.index] = session.alpha_of(src.obj)
        alpha_now = mi.Float(obj_alpha.astype(np.float32))
        exps = sorted({*[float(x) for x in exponents]})
        d_dir = mi.Color3f(0.0)
        s_dir = {a: mi.Color3f(0.0) for a in exps}
        s_now = mi.Color3f(0.0)
        widen = lambda al: widened_exponent(al, st["footprint"])
        a_now = widen(alpha_now)
        a_vars = {a: widen(dr.opaque(mi.Float, a)) for a in exps}
        for ev, cos_r in zip(st["ev"], st["cos_r"]):
            diff, spec = phong_lobes(a_now, cos_r)
            d_dir += ev * diff
            s_now += ev * spec
            for a, av in a_vars.items():
                s_dir[a] += ev * phong_lobes(av, cos_r)[1]
        dr.eval(kd_j, ks_j, d_dir, s_now, s_dir)
        kd, ks = as_rows(kd_j), as_rows(ks_j)
        rad = session.records.radiance(self.records)
        d_dir_np, s_now_np = as_rows(d_dir), as_rows(s_now)
        # The record's own indirect light, split between the lobes by the current albedos.
        ind = np.maximum(rad - (kd * d_dir_np + ks * s_now_np), 0.0)
        total = kd + ks
        share = np.where(total > 1e-6, ind / np.maximum(total, 1e-6), 0.0)
        spec = {a: as_rows(v) + share for a, v in s_dir.items()}
        # The record's own exponent per source (already in exps when the plan asks for it).
        return _RecordFactors(radiance=rad, kd=kd, ks=ks, diffuse=d_dir_np + share, specular=spec,
                              alpha=obj_alpha)

    def _transport_of(self, values: np.ndarray) -> np.ndarray:
        """``A values`` for per-record ``values`` (U, 3): what the painted samples receive, (S, 3)."""
        v = self.pair_weight * values[self.pair_record]
        return np.stack([np.bincount(self.pair_sample, weights=v[:, k], minlength=self.lanes.size)
                         for k in range(3)], axis=1)

    def _spread(self, f: _RecordFactors, delta: np.ndarray) -> np.ndarray:
        """Step 1 (module docstring): the records' wanted change ``dL`` (U, 3), per channel the least squares
        over the regions' relative change ``x_g`` (``dL_r = U_r x_g(r)``)."""
        s_now = np.zeros_like(f.radiance)
        for src in self.sources:
            s_now[src.index] = f.specular[float(f.alpha[src.index[0]])][src.index]
        upper = np.maximum(f.diffuse, s_now)                                # U_r
        n_s, n_g = self.lanes.size, self.n_regions
        reg = self.region[self.pair_record]
        cell = self.pair_sample * n_g + reg
        count = np.maximum(np.bincount(self.region, minlength=n_g), 1)
        # The regions' prior: the square of their share of what the paint sees (the transport weights), the
        # largest 1: the change goes to the surfaces the paint mostly shows, not to every one it glimpses.
        prior = np.bincount(self.region, weights=self.record_weight ** 2, minlength=n_g)
        prior = prior / max(float(prior.max()), 1e-30)
        out = np.zeros_like(f.radiance)
        for k in range(3):
            u = f.radiance[:, k] + DARK_RANGE * upper[:, k]
            a = np.bincount(cell, weights=self.pair_weight[:, k] * u[self.pair_record],
                            minlength=n_s * n_g).reshape(n_s, n_g)
            ok = u > 1e-12
            lo = -np.bincount(self.region, weights=np.where(ok, f.radiance[:, k] / np.where(ok, u, 1.0), 0.0),
                              minlength=n_g) / count
            hi = np.bincount(self.region, weights=np.where(ok, (upper[:, k] - f.radiance[:, k]) / np.where(ok, u, 1.0),
                                                           0.0), minlength=n_g) / count
            x = spread_change(a, delta[:, k], lo, hi, prior=prior)
            out[:, k] = u * x[self.region]
        return out

    def apply(self, session, paint: Paint, previous: np.ndarray | None) -> ObjectEdit:
        """One round on every source (:meth:`apply_all`); returns the main source's edit, every source's edit
        listed in its ``info["sources"]``."""
        edits = self.apply_all(session, paint, previous)
        main = edits[0]
        main.info["sources"] = [{"name": e.name, "option": e.option, "alpha": e.alpha,
                                 "share": e.info["source_share"], "edit_samples": e.edit_samples,
                                 "clamped_fraction": e.clamped_fraction} for e in edits]
        return main

    def apply_all(self, session, paint: Paint, previous: np.ndarray | None) -> list[ObjectEdit]:
        """One round (module docstring): update every source's map from the current render; one
        :class:`ObjectEdit` per source, the main source first.

        Round 0 (``previous`` None) starts from the render before the edit and chooses each source's option;
        later rounds start from the previous round's render (the lumitexels re-shaded with the new sources)
        and keep the options, so the linear model's error is corrected.
        """
        es = session.edit_settings
        first = previous is None
        with session.timed("solve"):
            current = (session.render() if first else previous).reshape(-1, 3)
            target = paint.target.reshape(-1, 3)
            delta = target[self.pixels] - current[self.pixels]
            exps = {*self.alphas, *[session.alpha_of(s.obj) for s in self.sources]}
            if not first:
                exps = {*[s.alpha for s in self.sources], *[session.alpha_of(s.obj) for s in self.sources]}
            f = self._factors(session, exps)
            d_l = self._spread(f, delta)
            if first:
                self._drop_idle_sources(d_l)
            goal = f.radiance + d_l
            # The receiver's predicted change from the records' targets (the linear model's view of the paint).
            predicted = current[self.pixels] + self._transport_of(d_l)
            solved = []
            for src in self.sources:
                ix = src.index[src.confident]
                if first:
                    src.base = session.current_map(src.obj)
                    src.kd_base, src.ks_base = f.kd[ix].copy(), f.ks[ix].copy()
                    src.option, src.alpha = self._choose(f, goal, ix, session.alpha_of(src.obj), es)
                sol = self._solve(f, goal, ix, src.option, src.alpha, session.alpha_of(src.obj), es)
                solved.append((src, ix, sol))
        edits = []
        for src, ix, sol in solved:
            st = self._static
            samples = EditSamples(position=st["position"][ix], normal=st["normal"][ix], brdf=st["brdf"][ix],
                                  delta_kd=sol.kd - src.kd_base, delta_ks=sol.ks - src.ks_base)
            sim = self.similarity or es.similarity
            if sim.reach == "local":
                # The brush is on the receiver, not on the source: a source's change spreads over the part of it
                # the records see and beyond, as ``object`` reach (its normal and BRDF gate stay).
                sim = dataclasses.replace(sim, reach="object", feather=None, core=None)
            if sim.sigma_position is None:
                # Smoother than a direct edit: the paint fixes what the receiver shows, which many source maps
                # give (a record's change is decided by a few samples); a wider blend keeps it smooth.
                sim = dataclasses.replace(sim, position_scale=sim.position_scale * INDIRECT_SMOOTHING,
                                          neighbours=min(256, sim.neighbours * 2))
            mp, info = session.build_map(src.obj, samples, src.base, sol.option, sol.alpha, similarity=sim,
                                         cache=src.neighbours)
            info = {k: v for k, v in info.items() if k != "weight"}      # per map point: not for the sidecar
            session.set_map(src.obj, mp)
            edits.append(ObjectEdit(
                object_id=src.obj, name=session.names[src.obj], mode="indirect", option=sol.option,
                alpha=float(sol.alpha), painted_pixels=int(self.mask.sum()),
                edit_samples=min(samples.count, es.max_edit_samples), predicted_delta_e_median=None,
                clamped_fraction=float(np.mean(sol.clamped)) if sol.clamped.size else 0.0,
                receivers=[session.names[self.receiver]],
                info={"similarity": info, "source_share": src.share, "receiver_samples": int(self.lanes.size),
                      "options": sol.options,
                      "predicted_receiver_delta_e_median": float(np.median(_delta_e(
                          predicted, paint.srgb.reshape(-1, 3)[self.pixels], es.exposure)))}))
        return edits

    def _drop_idle_sources(self, d_l: np.ndarray) -> None:
        """Round 0: leave out the sources that take less than :data:`MIN_SOURCE_CHANGE` of the change step 1
        sends the paint (each edited source costs a map propagation and changes the scene elsewhere)."""
        which = np.zeros(self.records.size, dtype=np.int64)
        for k, src in enumerate(self.sources):
            which[src.index] = k
        n = len(self.sources)
        v = luminance(self.pair_weight * d_l[self.pair_record])
        per = np.bincount(self.pair_sample * n + which[self.pair_record], weights=v, minlength=self.lanes.size * n)
        part = np.abs(per.reshape(-1, n)).sum(axis=0)
        total = max(float(part.sum()), 1e-30)
        keep = [src for src, p in zip(self.sources, part) if p >= MIN_SOURCE_CHANGE * total]
        self.sources = keep or [self.sources[int(np.argmax(part))]]

    def _pixel_factors(self, f: _RecordFactors, ix: np.ndarray, alpha_now: float) -> PixelFactors:
        st = self._static
        return PixelFactors(pixels=ix, diffuse=f.diffuse[ix], specular={a: v[ix] for a, v in f.specular.items()},
                            other=np.zeros((ix.size, 3)), kd=f.kd[ix], ks=f.ks[ix], alpha=float(alpha_now),
                            position=st["position"][ix], normal=st["normal"][ix])

    def _choose(self, f: _RecordFactors, goal: np.ndarray, ix: np.ndarray, alpha_now: float, es):
        """A source's option and exponent: the direct solve's choice (:func:`edit.solve.solve_pixels`) on its
        best-seen records (at most :data:`OPTION_RECORDS`)."""
        if ix.size > OPTION_RECORDS:
            ix = ix[np.sort(np.argsort(-self.record_weight[ix], kind="stable")[:OPTION_RECORDS])]
        if ix.size == 0:
            return "diffuse", float(alpha_now)
        sol = solve_pixels(self._pixel_factors(f, ix, alpha_now), goal[ix], _srgb(goal[ix], es.exposure),
                           alphas=self.alphas, modes=OPTIONS, exposure=es.exposure, joint_margin=es.joint_margin)
        return sol.option, float(sol.alpha)

    def _solve(self, f: _RecordFactors, goal: np.ndarray, ix: np.ndarray, option: str, alpha: float,
               alpha_now: float, es):
        """The source's records solved with its option and exponent (:func:`edit.solve.solve_pixels`)."""
        return solve_pixels(self._pixel_factors(f, ix, alpha_now), goal[ix], _srgb(goal[ix], es.exposure),
                            alphas=(alpha,), modes=(option,), exposure=es.exposure, joint_margin=es.joint_margin)


def _regions(position: np.ndarray) -> np.ndarray:
    """Region labels (0 ..) of a source's records: the cells of a grid of :data:`REGION_CELLS` cells along
    the longest side of their bounding box that hold a record."""
    if position.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    lo = position.min(axis=0)
    size = max(float((position.max(axis=0) - lo).max()), 1e-9) / REGION_CELLS
    q = np.clip(np.floor((position - lo) / size), 0, REGION_CELLS - 1).astype(np.int64)
    key = (q[:, 0] * REGION_CELLS + q[:, 1]) * REGION_CELLS + q[:, 2]
    used = np.zeros(REGION_CELLS ** 3, dtype=bool)
    used[key] = True
    return (np.cumsum(used) - 1)[key]


def _unique_lanes(lanes: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(lanes, return_inverse=True)`` for lanes in ``[0, count)``, by a table (no sort)."""
    used = np.zeros(count, dtype=bool)
    used[lanes] = True
    uniq = np.flatnonzero(used)
    rank = np.empty(count, dtype=np.int64)             # only the used entries are read
    rank[uniq] = np.arange(uniq.size)
    return uniq, rank[lanes]


def _srgb(radiance: np.ndarray, exposure: float) -> np.ndarray:
    return display(np.clip(radiance, 0.0, None), exposure=exposure)


def _delta_e(radiance, srgb, exposure) -> np.ndarray:
    return delta_e2000(_srgb(radiance, exposure), srgb)
