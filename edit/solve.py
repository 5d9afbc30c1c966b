"""The per-pixel solve of the direct edit: the BRDF of a painted surface that makes its pixels show the paint.

Nguyen et al. 2013 optimise the reflectance of a painted surface so that its rendering matches the paint.
With the exponent fixed, the rendered radiance of a pixel of object ``o`` is linear in its ``kd`` and
``ks`` (DESIGN.md section 3; :func:`reference.phong.phong_lobes`), per colour channel:
    L_p = kd D_p + ks S_p(alpha) + O_p

- ``D_p`` -- radiance per unit ``kd``: direct ``sum_l E_l V_l / pi`` plus the PRC indirect diffuse lobe
  ``sum_c w_c P_1^c(n)`` (:func:`approx.splat.shade_pairs` with ``kd = 1, ks = 0``);
- ``S_p(alpha)`` -- radiance per unit ``ks``: direct ``sum_l (alpha+2)/(2 pi) max(0, wo . R(wi_l))^alpha
  E_l V_l`` plus the PRC glossy lobe (``kd = 0, ks = 1``);
- ``O_p`` -- what the pixel's samples on *other* objects contribute (edge pixels);

each the mean over the pixel's G-buffer samples (the box filter of the film). The exponent is a map
(:mod:`edit.maps`), so what the surface's specular lobe gives now, ``S_p(alpha_0)``, is evaluated with each
sample's own current exponent (:attr:`PixelFactors.specular_current`). So, for a target ``T_p`` (paint
through the inverse display transform) and ``r_p = T_p - O_p``, three solves per channel
(:func:`solve_pixels`):
    A, diffuse only:  kd = clip((r - ks S(alpha_0)) / D, 0, 1 - ks)              (ks, alpha kept)
    B, specular only: ks = clip((r - kd D) / S(alpha), 0, 1 - kd)                 (kd kept),
                      for every alpha of a candidate set
    C, joint:         (kd, ks) = the admissible pair closest to the current one among those that
                      minimise |kd D + ks S(alpha) - r|, for every alpha B tries (:func:`joint_solve`)

A and B are the seed's two options; A is capped by the surface's own ``ks`` (``kd <= 1 - ks``) and B
cannot lower a channel below ``kd D``, so a saturated colour on a glossy surface (e.g. blue on a grey
glossy wall: red and green down, blue up) is reachable by neither, only by both lobes changing together.
The option whose prediction is closest to the paint (mean CIEDE2000 over the object's painted pixels)
wins, except that C must beat the better of A and B by ``joint_margin``
(:attr:`edit.settings.EditSettings.joint_margin`): where a single lobe reaches the paint, C reaches it
too (it contains both as special cases) and the seed's simpler, one-parameter edit is kept (the
Figure 2 wall stays a diffuse edit). Every solve lies in the admissible set of DESIGN.md section 3
(``kd, ks in [0, 1]``, ``kd + ks <= 1``): a target it cannot reach gets the closest admissible value and
the winner's ``clamped`` pixels carry a warning with the residual -- with C among the options, a pixel is
unreachable by any admissible BRDF at the chosen exponent whenever C is the winner.

**Why per pixel, and which pair.** C's unknowns are per pixel, as A's and B's are: one equation
``kd D_p + ks S_p = r_p`` in two unknowns per channel. Sharing one (kd, ks) over the painted region
(two unknowns, P equations) would be determined, but it could not keep the surface's spatially varying
maps nor follow light that varies over the region, which a uniform paint on a lit surface needs. The
per-pixel problem is regularised by minimum change: among the admissible pairs with the smallest
residual, the one closest (Euclidean in (kd, ks)) to the pixel's current pair. The admissible set is the
triangle ``kd >= 0, ks >= 0, kd + ks <= 1``; over it the model value ``g = kd D + ks S`` (``D, S >= 0``)
ranges over ``[0, max(D, S)]``, so the smallest residual is reached on the line ``g = clip(r, 0, max(D,
S))``, which meets the triangle in a segment (or a vertex). The closest point of a segment is the foot of
the perpendicular from the current pair, ``x0 + (g - g0) (D, S) / (D^2 + S^2)``, moved along the line
``(S, -D)`` into the segment -- the KKT cases of the problem (the unconstrained minimum, an edge, a vertex)
in closed form, vectorised. The minimum-change step puts the change where the pixel is sensitive: mostly
``ks`` in a highlight (``S >> D``), mostly ``kd`` elsewhere.

**Paint alpha as a weight.** A soft brush paints its edge with partial alpha ``w_p`` in ``[threshold, 1]``
(:attr:`edit.paint.Paint.weight`): the pixel should move only part of the way to the paint, as the paint
laid over the render with that opacity would show. The solve's target is that premultiplied blend,
    T'_p = w_p T_p + (1 - w_p) L_p,
``L_p`` the pixel's radiance before the edit; on the linear model every option then asks for ``w_p`` times the
change it asks for at full opacity (the solved ``kd`` of A moves by exactly ``w_p`` times as much, before the
admissible bounds), and ΔE is measured against the blend's display colour. :attr:`PixelSolution.target` keeps
``T'`` for the refinement rounds.

The factors come from :func:`pixel_factors` (Dr.Jit, on the painted pixels' samples only).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from approx.splat import CachePairs, shade_pairs
from matedit.core.color import display
from matedit.core.metrics import delta_e2000
from reference.phong import phong_lobes, reflect

from .maps import as_rows
from .paint import over
from .settings import EditSettings

__all__ = ["PixelFactors", "PixelSolution", "pixel_factors", "solve_pixels", "joint_solve", "sub_pairs",
           "DEFAULT_ALPHAS", "OPTIONS"]

#: The solve's options (module docstring): A, B and C.
OPTIONS = ("diffuse", "specular", "joint")
#: Exponents options B and C try besides the object's own (broad to sharp).
DEFAULT_ALPHAS = (5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0)
#: Factor below which a pixel carries no information about a parameter (shadow, no highlight).
_TINY = 1e-6


@dataclass
class PixelFactors:
    """Shading factors of the painted pixels of one object (NumPy, one row per pixel).

    Attributes
    ----------
    pixels : numpy.ndarray of int (P,)
        Flat pixel indices (``y * W + x``).
    diffuse : numpy.ndarray (P, 3)
        ``D_p``.
    specular : dict of float to numpy.ndarray (P, 3)
        ``S_p(alpha)`` per exponent.
    other : numpy.ndarray (P, 3)
        ``O_p``.
    kd, ks : numpy.ndarray (P, 3)
        Current parameters (mean over the object's samples in the pixel).
    alpha : float
        The object's exponent now as one number (:meth:`edit.session.EditSession.alpha_of`); ``specular``
        holds ``S`` for it (the candidate "keep the object's exponent").
    position, normal : numpy.ndarray (P, 3)
        Mean position and unit normal of those samples.
    specular_current : numpy.ndarray (P, 3) or None
        ``S_p`` with each sample's own current exponent (its exponent map's value): what the specular lobe
        gives per unit ``ks`` now. None: ``specular[alpha]`` (factors built by hand, a uniform exponent).
    alpha_current : numpy.ndarray (P,) or None
        The pixel's current exponent (geometric mean over the object's samples in it).
    current : numpy.ndarray (P, 3) or None
        The pixel's radiance before the edit (the render); None: the model's ``kd D + ks S + O``.
    """
    pixels: np.ndarray
    diffuse: np.ndarray
    specular: dict
    other: np.ndarray
    kd: np.ndarray
    ks: np.ndarray
    alpha: float
    position: np.ndarray
    normal: np.ndarray
    specular_current: np.ndarray | None = None
    alpha_current: np.ndarray | None = None
    current: np.ndarray | None = None

    @property
    def specular_now(self) -> np.ndarray:
        """``S_p(alpha_0)``: :attr:`specular_current`, else ``specular[alpha]``."""
        return self.specular_current if self.specular_current is not None else self.specular[self.alpha]

    @property
    def radiance_now(self) -> np.ndarray:
        """The pixel's radiance before the edit: :attr:`current`, else the model's ``kd D + ks S_p(alpha_0) + O``."""
        if self.current is not None:
            return self.current
        return self.kd * self.diffuse + self.ks * self.specular_now + self.other


@dataclass
class PixelSolution:
    """The winning option for one object's painted pixels.

    Attributes
    ----------
    option : str
        One of :data:`OPTIONS`: ``diffuse`` (A), ``specular`` (B) or ``joint`` (C).
    kd, ks : numpy.ndarray (P, 3)
        Solved parameters per pixel (admissible).
    alpha : float
    delta_e : numpy.ndarray (P,)
        CIEDE2000 of the prediction ``kd D + ks S(alpha) + O`` against the paint.
    clamped : numpy.ndarray of bool (P,)
        Pixels where a channel hit the admissible bounds and the prediction is more than 1 ΔE2000 off the
        paint (the paint is not reachable there).
    options : dict
        Mean ΔE of every option tried (``diffuse``, ``specular@alpha``, ``joint@alpha``).
    target : numpy.ndarray (P, 3) or None
        The radiance the solve aimed at: the paint's, blended with the render by the paint's weight (module
        docstring); what refinement rounds should aim at too.
    """
    option: str
    kd: np.ndarray
    ks: np.ndarray
    alpha: float
    delta_e: np.ndarray
    clamped: np.ndarray
    options: dict = field(default_factory=dict)
    target: np.ndarray | None = None


def sub_pairs(pairs, targets: np.ndarray, start_np: np.ndarray | None = None):
    """The splat pairs of some targets only, as a :class:`approx.splat.CachePairs` with ``order``.

    ``pairs`` must be grouped by target (``order`` None: slot = target, as :class:`approx.splat.SplatPairs`).
    """
    start = np.asarray(pairs.start, dtype=np.int64) if start_np is None else start_np
    targets = np.asarray(targets, dtype=np.int64)
    first, counts = start[targets], start[targets + 1] - start[targets]
    total = int(counts.sum())
    new_start = np.concatenate([[0], np.cumsum(counts)])
    pair = np.repeat(first - new_start[:-1], counts) + np.arange(total)
    idx = mi.UInt32(pair.astype(np.uint32))
    out = CachePairs(query=mi.UInt32(np.repeat(np.arange(targets.size), counts).astype(np.uint32)),
                     cache=dr.gather(mi.UInt32, pairs.cache, idx), weight=dr.gather(mi.Float, pairs.weight, idx),
                     u_n=dr.gather(mi.Float, pairs.u_n, idx), v_n=dr.gather(mi.Float, pairs.v_n, idx),
                     u_r=dr.gather(mi.Float, pairs.u_r, idx), v_r=dr.gather(mi.Float, pairs.v_r, idx),
                     start=mi.UInt32(new_start.astype(np.uint32)), n_queries=int(targets.size),
                     order=mi.UInt32(targets.astype(np.uint32)))
    dr.eval(out.query, out.cache, out.weight, out.u_n, out.v_n, out.u_r, out.v_r, out.start)
    return out


def pixel_factors(session, obj: int, pixel_mask: np.ndarray, alphas) -> PixelFactors:
    """Shading factors ``D``, ``S(alpha)``, ``O`` of the painted pixels of object ``obj`` (module docstring).

    Parameters
    ----------
    session : edit.session.EditSession
        Supplies the G-buffer, light samples, current radiance and (with PRC) the pyramid and splat pairs.
    obj : int
        Object id.
    pixel_mask : numpy.ndarray of bool (H, W)
    alphas : sequence of float
        Exponents to compute ``S`` for.
    """
    gb = session.gbuffer
    spp = gb.spp
    pixels = np.flatnonzero(pixel_mask.reshape(-1))
    lanes_np = (pixels[:, None] * spp + np.arange(spp)[None, :]).reshape(-1)
    lanes = mi.UInt32(lanes_np.astype(np.uint32))
    pts = gb.points
    samples = session.light_samples
    n = dr.gather(mi.Vector3f, pts.n, lanes)
    wo = dr.gather(mi.Vector3f, gb.wo, lanes)
    alphas = [float(a) for a in alphas]

    # Each sample's current exponent (its map's value; the material table's where it overrides).
    alpha_all = session.scene_data.materials.resolve(pts)[2]
    alpha_now = dr.gather(mi.Float, alpha_all, lanes)
    diffuse = mi.Color3f(0.0)
    direct_spec = [mi.Color3f(0.0) for _ in alphas]
    direct_now = mi.Color3f(0.0)
    alpha_vars = [dr.opaque(mi.Float, a) for a in alphas]        # data, not literals: no recompile per alpha
    for wi_all, e_all, v_all in zip(samples.wi, samples.irradiance, samples.visibility):
        wi = dr.gather(mi.Vector3f, wi_all, lanes)
        ev = dr.gather(mi.Color3f, e_all, lanes) * dr.gather(type(v_all), v_all, lanes)
        cos_r = dr.dot(wo, reflect(wi, n))
        diffuse += ev * dr.inv_pi
        for k, a in enumerate(alpha_vars):
            direct_spec[k] += ev * phong_lobes(a, cos_r)[1]
        direct_now += ev * phong_lobes(alpha_now, cos_r)[1]
    indirect_d, indirect_s, indirect_now = None, [None] * len(alphas), None
    pyramid, pairs = session.indirect_handles()
    if pyramid is not None:
        sub = sub_pairs(pairs, lanes_np, session.pair_start)
        width = gb.size
        one, zero = dr.full(mi.Color3f, 1.0, width), dr.zeros(mi.Color3f, width)
        cos_o = dr.abs(dr.dot(pts.n, gb.wo))
        indirect_d = dr.gather(mi.Color3f, shade_pairs(sub, pyramid, one, zero, dr.full(mi.Float, 1.0, width), cos_o,
                                                       valid=pts.valid), lanes)
        for k, a in enumerate(alpha_vars):
            s = shade_pairs(sub, pyramid, zero, one, dr.full(mi.Float, 1.0, width) * a, cos_o, valid=pts.valid)
            indirect_s[k] = dr.gather(mi.Color3f, s, lanes)
        indirect_now = dr.gather(mi.Color3f, shade_pairs(sub, pyramid, zero, one, alpha_all, cos_o, valid=pts.valid),
                                 lanes)
    current = dr.gather(mi.Color3f, session.radiance(), lanes)
    kd = dr.gather(mi.Color3f, pts.kd, lanes)
    ks = dr.gather(mi.Color3f, pts.ks, lanes)
    on = dr.gather(mi.UInt32, pts.object_id, lanes) == obj
    p = dr.gather(mi.Point3f, pts.p, lanes)
    dr.eval(diffuse, direct_spec, direct_now, indirect_d, indirect_s, indirect_now, current, kd, ks, on, p, n,
            alpha_now)

    P = pixels.size
    on_np = np.asarray(on, dtype=bool).reshape(P, spp)
    w = on_np[..., None].astype(np.float64)
    cnt = np.maximum(on_np.sum(axis=1), 1)[:, None]

    def per_pixel(v, mean_over_obj=False):
        a = as_rows(v).reshape(P, spp, 3)
        if mean_over_obj:
            return (a * w).sum(axis=1) / cnt
        return (a * w).sum(axis=1) / spp

    d = per_pixel(diffuse) + (per_pixel(indirect_d) if indirect_d is not None else 0.0)
    spec = {}
    for k, a in enumerate(alphas):
        spec[a] = per_pixel(direct_spec[k]) + (per_pixel(indirect_s[k]) if indirect_s[k] is not None else 0.0)
    spec_now = per_pixel(direct_now) + (per_pixel(indirect_now) if indirect_now is not None else 0.0)
    log_alpha = np.log(np.maximum(np.asarray(alpha_now, dtype=np.float64).reshape(P, spp), 1e-6))
    alpha_px = np.exp((log_alpha * on_np).sum(axis=1) / cnt[:, 0])
    cur = as_rows(current).reshape(P, spp, 3)
    other = (cur * (1.0 - w)).sum(axis=1) / spp
    normal = per_pixel(n, True)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return PixelFactors(pixels=pixels, diffuse=d, specular=spec, other=other, kd=per_pixel(kd, True),
                        ks=per_pixel(ks, True), alpha=float(session.alpha_of(obj)), position=per_pixel(p, True),
                        normal=normal, specular_current=spec_now, alpha_current=alpha_px, current=cur.mean(axis=1))


def joint_solve(d: np.ndarray, s: np.ndarray, r: np.ndarray, kd0: np.ndarray, ks0: np.ndarray):
    """Option C per pixel and channel: the admissible ``(kd, ks)`` closest to ``(kd0, ks0)`` among those
    minimising ``|kd d + ks s - r|`` (module docstring: the line ``kd d + ks s = clip(r, 0, max(d, s))``
    cut by the triangle ``kd, ks >= 0, kd + ks <= 1``, the foot of the perpendicular clipped into it).

    Parameters
    ----------
    d, s : numpy.ndarray
        ``D`` and ``S(alpha)`` (any shape, broadcast together; factors below a tiny threshold count as 0:
        the parameter is then not seen and keeps its value).
    r : numpy.ndarray
        Wanted model value ``T - O``.
    kd0, ks0 : numpy.ndarray
        The current, admissible pair (the point of minimum change).

    Returns
    -------
    kd, ks : numpy.ndarray
        Admissible.
    clamped : numpy.ndarray of bool
        Where ``r`` is out of the admissible range ``[0, max(d, s)]`` (the residual is not zero; a pixel that
        sees neither lobe reaches only ``r = 0``).
    """
    d = np.where(d > _TINY, d, 0.0)
    s = np.where(s > _TINY, s, 0.0)
    seen = (d > 0.0) | (s > 0.0)
    g = np.clip(r, 0.0, np.maximum(d, s))               # the closest value the triangle can give
    n2 = np.where(seen, d * d + s * s, 1.0)
    lam = np.where(seen, (g - (kd0 * d + ks0 * s)) / n2, 0.0)
    kdp, ksp = kd0 + lam * d, ks0 + lam * s             # foot of the perpendicular on the line
    # Along the line (kd, ks) = (kdp, ksp) + t (s, -d): each side of the triangle bounds t; t = 0 is closest.
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.where(s > 0.0, -kdp / s, -np.inf)                       # kd >= 0
        hi = np.where(d > 0.0, ksp / d, np.inf)                         # ks >= 0
        slope, room = s - d, 1.0 - kdp - ksp                            # kd + ks <= 1
        edge = room / np.where(slope != 0.0, slope, 1.0)
    hi = np.where(slope > 0.0, np.minimum(hi, edge), hi)
    lo = np.where(slope < 0.0, np.maximum(lo, edge), lo)
    t = np.minimum(np.maximum(0.0, lo), hi)             # an empty interval (rounding) takes its upper end
    kd = np.clip(kdp + t * s, 0.0, 1.0)
    ks = np.clip(ksp - t * d, 0.0, 1.0)
    kd = np.minimum(kd, 1.0 - ks)
    clamped = np.abs(g - r) > 1e-6 * np.maximum(1.0, np.abs(r))
    return kd, ks, clamped


def _delta_e(radiance, paint_srgb, exposure) -> np.ndarray:
    return delta_e2000(display(np.clip(np.nan_to_num(radiance), 0.0, None), exposure=exposure), paint_srgb)


def solve_pixels(f: PixelFactors, target: np.ndarray, paint_srgb: np.ndarray, *, alphas=DEFAULT_ALPHAS,
                 modes=OPTIONS, exposure: float = 1.0, joint_margin: float = EditSettings.joint_margin,
                 weight: np.ndarray | None = None) -> PixelSolution:
    """Solve options A (diffuse), B (specular) and C (joint; B and C for every candidate exponent); keep the
    best, C only when it beats the better of A and B by ``joint_margin`` (module docstring).

    Parameters
    ----------
    f : PixelFactors
        Must hold ``S`` for ``f.alpha`` and for every exponent of ``alphas`` (options B and C).
    target : numpy.ndarray (P, 3)
        Target radiance per pixel.
    paint_srgb : numpy.ndarray (P, 3)
        The painted display colours (what ΔE is measured against).
    alphas : sequence of float
        Candidate exponents of options B and C (the object's own is always tried too).
    modes : sequence of str
        Options to try (of :data:`OPTIONS`).
    exposure : float
    joint_margin : float
        Mean ΔE2000 by which C must beat the better of A and B to win (when A or B is tried).
    weight : numpy.ndarray (P,), optional
        The paint's opacity per pixel (:attr:`edit.paint.Paint.weight` at ``f.pixels``): the target becomes the
        premultiplied blend ``w T + (1 - w) L`` with the render before the edit (module docstring); default 1.

    Returns
    -------
    PixelSolution
    """
    if weight is not None:
        w = np.clip(np.asarray(weight, dtype=np.float64).reshape(-1), 0.0, 1.0)
        target = over(target, f.radiance_now, w)
        soft = w < 1.0
        paint_srgb = np.where(soft[:, None], display(np.clip(target, 0.0, None), exposure=exposure), paint_srgb)
    single: list[PixelSolution] = []        # A and B
    joint: list[PixelSolution] = []         # C
    options: dict[str, float] = {}          # mean ΔE per option tried: "diffuse", "specular@alpha", "joint@alpha"

    def candidate(into: list, name: str, kd, ks, alpha: float, predicted, clamped) -> None:
        c = PixelSolution(option=name.split("@")[0], kd=kd, ks=ks, alpha=float(alpha), clamped=clamped,
                          delta_e=_delta_e(predicted, paint_srgb, exposure))
        options[name] = float(c.delta_e.mean())
        into.append(c)

    exponents = sorted({float(f.alpha), *[float(x) for x in alphas]})
    if "diffuse" in modes:
        s0 = f.specular_now
        num = target - f.other - f.ks * s0
        ok = f.diffuse > _TINY
        raw = np.where(ok, num / np.where(ok, f.diffuse, 1.0), f.kd)
        hi = np.maximum(1.0 - f.ks, 0.0)
        kd = np.clip(raw, 0.0, hi)
        clamped = (ok & (np.abs(kd - raw) > 1e-6)).any(axis=1)
        candidate(single, "diffuse", kd, f.ks.copy(), f.alpha, kd * f.diffuse + f.ks * s0 + f.other, clamped)
    if "specular" in modes:
        for a in exponents:
            s = f.specular[a]
            num = target - f.other - f.kd * f.diffuse
            ok = s > _TINY
            raw = np.where(ok, num / np.where(ok, s, 1.0), f.ks)
            ks = np.clip(raw, 0.0, np.maximum(1.0 - f.kd, 0.0))
            clamped = (ok & (np.abs(ks - raw) > 1e-6)).any(axis=1) | ~ok.all(axis=1)
            candidate(single, f"specular@{a:g}", f.kd.copy(), ks, a, f.kd * f.diffuse + ks * s + f.other, clamped)
    if "joint" in modes:
        for a in exponents:
            s = f.specular[a]
            kd, ks, clamped = joint_solve(f.diffuse, s, target - f.other, f.kd, f.ks)
            candidate(joint, f"joint@{a:g}", kd, ks, a, kd * f.diffuse + ks * s + f.other, clamped.any(axis=1))

    def first_best(cands):
        best = None
        for c in cands:
            if best is None or c.delta_e.mean() < best.delta_e.mean() - 1e-9:
                best = c
        return best

    best, best_joint = first_best(single), first_best(joint)
    if best_joint is not None and (best is None
                                   or best_joint.delta_e.mean() <= best.delta_e.mean() - joint_margin):
        best = best_joint
    best.clamped = best.clamped & (best.delta_e > 1.0)     # unreachable: clamped *and* visibly off the paint
    best.options = options
    best.target = target
    return best
