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

each the mean over the pixel's G-buffer samples (the box filter of the film). So, for a target ``T_p``
(paint through the inverse display transform), two one-parameter solves per channel
(:func:`solve_pixels`):
    A, diffuse only:  kd = clip((T - O - ks S(alpha_0)) / D, 0, 1 - ks)          (ks, alpha kept)
    B, specular only: ks = clip((T - O - kd D) / S(alpha), 0, 1 - kd)              (kd kept),
                      for every alpha of a candidate set

and the option whose prediction is closest to the paint (mean CIEDE2000 over the object's painted pixels)
wins. The clip is the admissible set of DESIGN.md section 3 (``kd, ks in [0, 1]``, ``kd + ks <= 1``):
a target it cannot reach gets the closest admissible value and a warning with the residual.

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

__all__ = ["PixelFactors", "PixelSolution", "pixel_factors", "solve_pixels", "sub_pairs", "DEFAULT_ALPHAS"]

#: Exponents option B tries besides the object's own (broad to sharp).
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
        The object's exponent now.
    position, normal : numpy.ndarray (P, 3)
        Mean position and unit normal of those samples.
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


@dataclass
class PixelSolution:
    """The winning option for one object's painted pixels.

    Attributes
    ----------
    option : str
        ``diffuse`` (A) or ``specular`` (B).
    kd, ks : numpy.ndarray (P, 3)
        Solved parameters per pixel (admissible).
    alpha : float
    delta_e : numpy.ndarray (P,)
        CIEDE2000 of the prediction ``kd D + ks S(alpha) + O`` against the paint.
    clamped : numpy.ndarray of bool (P,)
        Pixels where a channel hit the admissible bounds and the prediction is more than 1 ΔE2000 off the
        paint (the paint is not reachable there).
    options : dict
        Mean ΔE of every option tried (``diffuse``, ``specular@alpha``).
    """
    option: str
    kd: np.ndarray
    ks: np.ndarray
    alpha: float
    delta_e: np.ndarray
    clamped: np.ndarray
    options: dict = field(default_factory=dict)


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

    diffuse = mi.Color3f(0.0)
    direct_spec = [mi.Color3f(0.0) for _ in alphas]
    alpha_vars = [dr.opaque(mi.Float, a) for a in alphas]        # data, not literals: no recompile per alpha
    for wi_all, e_all, v_all in zip(samples.wi, samples.irradiance, samples.visibility):
        wi = dr.gather(mi.Vector3f, wi_all, lanes)
        ev = dr.gather(mi.Color3f, e_all, lanes) * dr.gather(mi.Float, v_all, lanes)
        cos_r = dr.dot(wo, reflect(wi, n))
        diffuse += ev * dr.inv_pi
        for k, a in enumerate(alpha_vars):
            direct_spec[k] += ev * phong_lobes(a, cos_r)[1]
    indirect_d, indirect_s = None, [None] * len(alphas)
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
    current = dr.gather(mi.Color3f, session.radiance(), lanes)
    kd = dr.gather(mi.Color3f, pts.kd, lanes)
    ks = dr.gather(mi.Color3f, pts.ks, lanes)
    on = dr.gather(mi.UInt32, pts.object_id, lanes) == obj
    p = dr.gather(mi.Point3f, pts.p, lanes)
    dr.eval(diffuse, direct_spec, indirect_d, indirect_s, current, kd, ks, on, p, n)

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
    cur = as_rows(current).reshape(P, spp, 3)
    other = (cur * (1.0 - w)).sum(axis=1) / spp
    normal = per_pixel(n, True)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return PixelFactors(pixels=pixels, diffuse=d, specular=spec, other=other, kd=per_pixel(kd, True),
                        ks=per_pixel(ks, True), alpha=float(session.alpha_of(obj)), position=per_pixel(p, True),
                        normal=normal)


def _delta_e(radiance, paint_srgb, exposure) -> np.ndarray:
    return delta_e2000(display(np.clip(np.nan_to_num(radiance), 0.0, None), exposure=exposure), paint_srgb)


def solve_pixels(f: PixelFactors, target: np.ndarray, paint_srgb: np.ndarray, *, alphas=DEFAULT_ALPHAS,
                 modes=("diffuse", "specular"), exposure: float = 1.0) -> PixelSolution:
    """Solve options A (diffuse) and B (specular, every candidate exponent); keep the best (module docstring).

    Parameters
    ----------
    f : PixelFactors
        Must hold ``S`` for ``f.alpha`` and for every exponent of ``alphas`` used by option B.
    target : numpy.ndarray (P, 3)
        Target radiance per pixel.
    paint_srgb : numpy.ndarray (P, 3)
        The painted display colours (what ΔE is measured against).
    alphas : sequence of float
        Candidate exponents of option B (the object's own is always tried too).
    modes : sequence of str
        Options to try (``diffuse``, ``specular``).
    exposure : float

    Returns
    -------
    PixelSolution
    """
    candidates: list[PixelSolution] = []
    options: dict[str, float] = {}          # mean ΔE per option tried: "diffuse", "specular@alpha"

    def candidate(name: str, kd, ks, alpha: float, predicted, clamped) -> None:
        c = PixelSolution(option=name.split("@")[0], kd=kd, ks=ks, alpha=float(alpha), clamped=clamped,
                          delta_e=_delta_e(predicted, paint_srgb, exposure))
        options[name] = float(c.delta_e.mean())
        candidates.append(c)

    if "diffuse" in modes:
        s0 = f.specular[f.alpha]
        num = target - f.other - f.ks * s0
        ok = f.diffuse > _TINY
        raw = np.where(ok, num / np.where(ok, f.diffuse, 1.0), f.kd)
        hi = np.maximum(1.0 - f.ks, 0.0)
        kd = np.clip(raw, 0.0, hi)
        clamped = (ok & (np.abs(kd - raw) > 1e-6)).any(axis=1)
        candidate("diffuse", kd, f.ks.copy(), f.alpha, kd * f.diffuse + f.ks * s0 + f.other, clamped)
    if "specular" in modes:
        for a in sorted({float(f.alpha), *[float(x) for x in alphas]}):
            s = f.specular[a]
            num = target - f.other - f.kd * f.diffuse
            ok = s > _TINY
            raw = np.where(ok, num / np.where(ok, s, 1.0), f.ks)
            ks = np.clip(raw, 0.0, np.maximum(1.0 - f.kd, 0.0))
            clamped = (ok & (np.abs(ks - raw) > 1e-6)).any(axis=1) | ~ok.all(axis=1)
            candidate(f"specular@{a:g}", f.kd.copy(), ks, a, f.kd * f.diffuse + ks * s + f.other, clamped)
    best = None
    for c in candidates:
        if best is None or c.delta_e.mean() < best.delta_e.mean() - 1e-9:
            best = c
    best.clamped = best.clamped & (best.delta_e > 1.0)     # unreachable: clamped *and* visibly off the paint
    best.options = options
    return best
