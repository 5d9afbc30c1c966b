"""Paint on a translucent object: the medium that makes the renderer show the paint.

A translucent object (DESIGN.md section 3: closed shape, ``null`` boundary, homogeneous index-matched
interior) shows only the light scattered inside it, so a stroke on it edits its **medium**, not a BRDF
(the seed's future work; issue 15). :class:`TranslucentPlan` inverts the renderer's own response at the
painted pixels -- the dipole splats of :mod:`approx.translucent`, with the coupling to the radiance caches
of :mod:`approx.translucent_gi` when the session holds the PRC renderer (the ``full`` image the user
sees), or the ``translucent`` stage's own lighting with the ``direct`` renderer:

1. **Albedo, per channel.** The paint's target radiance ``T`` (display sRGB -> linear,
   :func:`matedit.core.color.display_inverse`; a soft pixel's target is the paint laid over the render
   before, :meth:`edit.paint.Paint.shown`) is pooled over the painted pixels that lie wholly on the object
   (every G-buffer sample of the pixel on it; edge pixels mix in what lies behind), weighted by the
   paint's weight: ``T_k = sum_i w_i T_ik / sum_i w_i``. The albedo ``a_k`` solves ``M_k(a_k) = T_k``,
   ``M_k`` the same weighted mean of the render. Channel ``k`` of the render depends on ``a_k`` only
   (light transport is linear and per channel, the indirect coupling included) and rises with it, so the
   three roots are found together: a first guess from the half-space total diffuse reflectance
   (:func:`approx.dipole.total_reflectance` of the session's diffusion model: ``M`` is taken proportional
   to ``Rd``), then a secant in ``x = Rd(a)`` (where ``M`` is nearly linear) kept inside the bracket the
   renders found, bisection where the secant leaves it. The albedo is Dr.Jit data
   (``set_medium(key, albedo=...)``): each step is a warm render, nothing recompiles.
2. **sigma_t (mean free path), only where the paint asks for a change of translucency** that the albedo
   cannot give. An albedo scales the object's light; translucency changes its *pattern*: a longer mean
   free path carries light from the lit into the unlit parts and flattens the shading, a shorter one
   sharpens it. After the albedo fit the rule compares the paint's and the render's luminance pattern at
   the scale the paint has one: the painted pixels are grouped by their paint colour (8-bit display sRGB:
   one group per flat dab or stroke colour, one per pixel for a paint made on the render), and the rule
   reads the groups' weighted mean luminances ``t_g`` (paint) and ``r_g`` (render) -- a flat dab asks for a
   colour there, not for flat shading inside it. With the weighted least-squares fit
   ``log t_g = c + gamma log r_g`` over the groups (weights: the groups' summed paint weights), the
   translucency is changed when all of:

   - the paint carries a shading pattern: at least :data:`MIN_PATTERN_GROUPS` groups, and the weighted
     standard deviation of ``log t_g`` is at least :data:`PATTERN_MIN` (one flat colour asks for a colour:
     it edits the albedo only), and so does the render's (``log r_g``);
   - ``|gamma - 1| >= GAMMA_TOLERANCE`` (the paint's contrast is not the render's);
   - the fit explains the residual: the weighted variance of ``log t - gamma log r - c`` is at most
     :data:`EXPLAINED` times that of ``log t - log r - c'`` (gamma held at 1).

   ``gamma < 1`` (the paint flatter than the render) asks for a longer mean free path, ``gamma > 1`` for a
   shorter one. ``sigma_t`` is scaled by ``s`` (all channels alike: the colour stays the albedo's): one
   evaluation at ``s = 2^(-+1)``, then the secant of ``gamma`` in ``log s`` towards ``gamma = 1`` (a step
   of at most a factor 2, and none when gamma moved away from 1), within :data:`SIGMA_SCALE_RANGE` (a
   denser medium places more samples, one per mean free path squared, so the scale is capped at 2 per
   stroke); each evaluation re-fits the albedo (a ``sigma_t`` edit rebuilds the samples and the
   hierarchy: seconds; at most :data:`MAX_SIGMA_EVALUATIONS`, reported through the session's progress)
   and the evaluation with the smallest pattern residual is kept (``s = 1`` among them).

**Spatially varying albedo is not supported.** Mitsuba's ``homogeneous`` medium has one albedo for the
whole interior, and the dipole (Jensen et al. 2001) and its variants assume a homogeneous half space: a
varying albedo would need a ``heterogeneous`` medium (a grid volume) in the written scene and a profile that
is no longer the dipole's in the fast path, so the edit would not be checked against its own renderer. One
homogeneous medium per object: a stroke changes the whole object (its reach is always ``object``).

**Limits** (refused or warned, never garbage): a colour brighter than the brightest albedo gives
(:data:`ALBEDO_MAX`) keeps that albedo in the channel and warns with the residual (the closest admissible
medium, as BRDF edits do); an object thinner than :data:`MIN_THICKNESS_MFP` mean free paths where painted
(the median chord along the inward normal, in the longest mean free path of the three channels) is refused
(the diffusion profile assumes an optically thick half space); a ``sigma_t`` change never makes it so
(the scale is kept above that bound, with a warning when the paint asked for more).

References
----------
.. [1] H. W. Jensen, S. R. Marschner, M. Levoy, P. Hanrahan, "A practical model for subsurface light
   transport", SIGGRAPH 2001 -- eq. 4 (``Rd``), the homogeneous, semi-infinite medium.
.. [2] C. Nguyen, T. Ritschel, K. Myszkowski, E. Eisemann, H.-P. Seidel, "3D material style transfer" /
   the seed's paint-driven editing (EG 2013): paint in display colour, the renderer inverted.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from approx.dipole import total_reflectance
from approx.translucent_medium import TranslucentMedium
from matedit.core.color import REC709_LUMA
from matedit.core.errors import UserError

from .maps import as_rows
from .paint import Paint, over
from .results import ObjectEdit

__all__ = ["TranslucentPlan", "ALBEDO_MAX", "MIN_THICKNESS_MFP", "PATTERN_MIN", "GAMMA_TOLERANCE", "EXPLAINED",
           "ALBEDO_TOLERANCE", "MAX_ALBEDO_RENDERS", "MAX_SIGMA_EVALUATIONS", "SIGMA_SCALE_RANGE", "MIN_PATTERN_GROUPS",
           "object_thickness", "pattern_fit"]

#: The brightest albedo an edit gives: a non-absorbing medium (albedo 1) has an infinite diffusion length,
#: so the profile has no finite reach; just below it the dipole is still defined.
ALBEDO_MAX = 0.999
#: Thinnest object (in mean free paths of its most transparent channel) the diffusion profile is inverted on.
MIN_THICKNESS_MFP = 2.0
#: Relative tolerance of the pooled albedo match ``|M_k - T_k| <= tol T_k``.
ALBEDO_TOLERANCE = 0.002
#: Renders of one albedo fit at most (each a warm render).
MAX_ALBEDO_RENDERS = 8
#: The sigma_t rule (module docstring): least standard deviation of log luminance over the painted pixels
#: for a pattern, least ``|gamma - 1|``, and the residual ratio the fit must reach.
PATTERN_MIN = 0.1
GAMMA_TOLERANCE = 0.2
EXPLAINED = 0.5
#: sigma_t evaluations at most (each rebuilds the samples: seconds), and the range of its scale.
MAX_SIGMA_EVALUATIONS = 4
SIGMA_SCALE_RANGE = (0.25, 2.0)
#: Paint colours (groups) a pattern needs at least.
MIN_PATTERN_GROUPS = 3


#: Rec.709 luminance weights as an array.
LUMINANCE = np.asarray(REC709_LUMA, dtype=np.float64)


def _weighted_mean(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    return (v * w[:, None]).sum(axis=0) / w.sum() if v.ndim == 2 else float((v * w).sum() / w.sum())


def pattern_fit(render_lum: np.ndarray, target_lum: np.ndarray, weight: np.ndarray, groups=None) -> dict:
    """The luminance-pattern comparison of the sigma_t rule (module docstring).

    Parameters
    ----------
    render_lum, target_lum : numpy.ndarray (P,)
        Luminance of the render and of the paint's target at the painted pixels (> 0).
    weight : numpy.ndarray (P,)
    groups : numpy.ndarray of int (P,), optional
        Each pixel's paint-colour group (default: one group per pixel); the fit reads the groups' weighted
        mean luminances.

    Returns
    -------
    dict
        ``gamma``, ``spread_render``, ``spread_paint`` (weighted std of the logs), ``residual_fit`` and
        ``residual_unit`` (weighted variances with the fitted gamma and with gamma = 1), ``asks`` (whether
        the rule asks for a change of translucency).
    """
    eps = 1e-8
    if groups is not None:
        _, g = np.unique(np.asarray(groups), return_inverse=True)
        wg = np.bincount(g, weights=weight)
        render_lum = np.bincount(g, weights=weight * render_lum) / wg
        target_lum = np.bincount(g, weights=weight * target_lum) / wg
        weight = wg
    lr, lt = np.log(np.maximum(render_lum, eps)), np.log(np.maximum(target_lum, eps))
    w = weight / weight.sum()
    mr, mt = float((w * lr).sum()), float((w * lt).sum())
    var_r = float((w * (lr - mr) ** 2).sum())
    var_t = float((w * (lt - mt) ** 2).sum())
    cov = float((w * (lr - mr) * (lt - mt)).sum())
    gamma = cov / var_r if var_r > 0 else 1.0
    res_fit = float((w * (lt - mt - gamma * (lr - mr)) ** 2).sum())
    res_unit = float((w * (lt - mt - (lr - mr)) ** 2).sum())
    asks = (lr.size >= MIN_PATTERN_GROUPS and np.sqrt(var_t) >= PATTERN_MIN and np.sqrt(var_r) >= PATTERN_MIN and abs(gamma - 1.0) >= GAMMA_TOLERANCE
            and res_fit <= EXPLAINED * res_unit)
    return {"groups": int(lr.size), "gamma": gamma, "spread_render": float(np.sqrt(var_r)), "spread_paint": float(np.sqrt(var_t)),
            "residual_fit": res_fit, "residual_unit": res_unit, "asks": bool(asks)}


def object_thickness(scene_data, p: np.ndarray, n: np.ndarray, wo: np.ndarray, obj: int) -> np.ndarray:
    """Chord length through a closed object along the inward normal at surface points (host arrays).

    ``p``, ``n``, ``wo`` (P, 3): points on object ``obj`` of ``scene_data``, their normals and directions towards the viewer (the
    side of ``n`` facing the viewer is outside). A ray leaves each point inwards and the distance to the next
    hit on the same shape is the chord (NaN where the ray leaves without hitting it).
    """
    n = np.where((np.einsum("ij,ij->i", n, wo) < 0)[:, None], -n, n)     # outward, towards the viewer
    o = p - 1e-4 * n * np.maximum(1.0, np.abs(p).max(axis=1, keepdims=True))
    d = -n
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k].astype(np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    si = scene_data.scene.ray_intersect(ray)
    valid = si.is_valid()
    t = np.asarray(dr.select(valid, si.t, 0.0), dtype=np.float64)
    ids = np.asarray(scene_data.object_ids(si.shape, valid), dtype=np.int64)
    return np.where(np.asarray(valid, dtype=bool) & (ids == obj), t, np.nan)


@dataclass
class TranslucentPlan:
    """The medium edit of one translucent object (module docstring).

    Attributes
    ----------
    obj : int
        The painted object.
    mask : numpy.ndarray of bool (H, W)
        Its painted pixels.
    pixels : numpy.ndarray of int (P,)
        The flat indices of the painted pixels the fit reads (wholly on the object).
    thickness_mfp : float
        Median chord along the inward normal at those pixels, in the longest mean free path.
    thickness : float
        The same in scene units.
    before : TranslucentMedium
        The medium before the edit.
    info : dict
        What the solve did (renders, sigma_t evaluations, the pattern fit), for sidecars.
    """
    obj: int
    mask: np.ndarray
    pixels: np.ndarray
    thickness: float
    thickness_mfp: float
    before: TranslucentMedium
    info: dict = field(default_factory=dict)
    result: TranslucentMedium | None = None
    _groups: np.ndarray | None = field(default=None, repr=False)    # paint-colour group of each pixel

    @classmethod
    def prepare(cls, session, obj: int, mask: np.ndarray) -> "TranslucentPlan":
        """The plan of a stroke ``mask`` on object ``obj``: its pixels and the object's thickness there.

        Raises
        ------
        UserError
            ``obj`` has no medium; the object is thinner than :data:`MIN_THICKNESS_MFP` mean free paths
            where painted.
        """
        name = session.names[obj]
        medium = session.medium(obj)
        if medium is None:
            raise UserError(f"object '{name}'", "has neither a phong BSDF nor a medium, so it cannot be edited",
                            "paint a phong surface, or a closed shape with a null BSDF and a homogeneous interior")
        gb = session.gbuffer
        h, w, spp = gb.height, gb.width, gb.spp
        ids = np.asarray(gb.points.object_id, dtype=np.int64).reshape(h * w, spp)
        pure = (ids == obj).all(axis=1).reshape(h, w)
        use = mask & pure
        if not use.any():                                  # a stroke only along the silhouette
            use = mask
        pixels = np.flatnonzero(use)
        lanes = (pixels[:, None] * spp + np.arange(spp)[None, :]).reshape(-1)
        lanes = lanes[ids.reshape(-1)[lanes] == obj]
        p = as_rows(gb.points.p)[lanes]
        nrm = as_rows(gb.points.n)[lanes]
        wo = as_rows(gb.wo)[lanes]
        chord = object_thickness(session.scene_data, p, nrm, wo, obj)
        if not np.isfinite(chord).any():
            raise UserError(f"object '{name}'", "no ray from the painted pixels into the object leaves it again, "
                            "so its thickness is unknown (an open shape?)",
                            "translucent objects must be closed shapes (a sphere, a cube, a watertight mesh)")
        thick = float(np.nanmedian(chord))
        mfp = 1.0 / float(np.min(medium.sigma_t))          # the most transparent channel's
        plan = cls(obj, mask, pixels, thick, thick / mfp, medium)
        if plan.thickness_mfp < MIN_THICKNESS_MFP:
            raise UserError(f"object '{name}' (medium)",
                            f"it is {plan.thickness_mfp:.2f} mean free paths thick where painted (median chord "
                            f"{thick:.4g} along the inward normal, mean free path {mfp:.4g}); the diffusion "
                            f"profile needs an optically thick medium, at least {MIN_THICKNESS_MFP:g} mean free paths",
                            "paint a thicker part of it, or make its medium denser in the scene (a larger sigma_t or "
                            "scale)")
        return plan

    # -- the solve -----------------------------------------------------------------------------------

    def _measure(self, session, target_lin: np.ndarray, weight: np.ndarray):
        """The render now at the plan's pixels: (pooled mean (3,), per-pixel radiance (P, 3))."""
        img = session.render().reshape(-1, 3)[self.pixels].astype(np.float64)
        return _weighted_mean(img, weight), img

    def _fit_albedo(self, session, target: np.ndarray, weight: np.ndarray, start_mean: np.ndarray,
                    tag: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]:
        """Solve ``M_k(a_k) = T_k`` (module docstring) from the current medium, whose pooled render is
        ``start_mean``. Returns (albedo, pooled render, per-pixel render, renders, reached mask)."""
        model = session.translucent_model
        medium = session.medium(self.obj)
        st = medium.sigma_t
        T = _weighted_mean(target, weight)

        def rd(a):
            return np.asarray(total_reflectance(st, np.asarray(a, dtype=np.float64), model), dtype=np.float64)

        def a_of(x):                                   # invert Rd per channel (monotone): bisection
            lo, hi = np.zeros(3), np.full(3, ALBEDO_MAX)
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                below = rd(mid) < x
                lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
            return 0.5 * (lo + hi)

        x_max = rd(np.full(3, ALBEDO_MAX))
        a = medium.albedo.copy()
        x, m = rd(a), start_mean.copy()
        lo_x, lo_m = np.zeros(3), np.zeros(3)          # albedo 0 scatters nothing: M = 0
        hi_x, hi_m = np.full(3, np.inf), np.full(3, np.inf)
        prev = None
        renders, img = 0, None
        ok = np.abs(m - T) <= ALBEDO_TOLERANCE * np.maximum(T, 1e-6)
        reached = np.ones(3, bool)
        while renders < MAX_ALBEDO_RENDERS and not ok.all():
            # Bracket from what was rendered.
            below = m < T
            lo_x, lo_m = np.where(below & (x > lo_x), x, lo_x), np.where(below & (x > lo_x), m, lo_m)
            hi_x, hi_m = np.where(~below & (x < hi_x), x, hi_x), np.where(~below & (x < hi_x), m, hi_m)
            if prev is None:                           # M proportional to Rd
                guess = np.where(m > 0, x * T / np.maximum(m, 1e-12), np.where(np.isfinite(hi_x), hi_x, x_max))
            else:
                px, pm = prev
                slope = (m - pm) / np.where(np.abs(x - px) > 1e-12, x - px, np.nan)
                guess = np.where(np.isfinite(slope) & (slope > 0), x + (T - m) / slope, x * T / np.maximum(m, 1e-12))
            # A channel whose step leaves the admissible range upwards: the brightest albedo, once.
            brightest = below & ~np.isfinite(hi_x) & (guess >= x_max)
            top = np.where(np.isfinite(hi_x), hi_x, x_max)
            inside = (guess > lo_x) & (guess < top)
            guess = np.where(inside, guess, 0.5 * (lo_x + top))
            guess = np.where(brightest, x_max, guess)
            guess = np.where(ok, x, np.minimum(guess, x_max))
            new_a = np.where(ok, a, a_of(guess))
            # Rounded to 1e-6: the renderer's scatter-adds may differ in the last bit between runs, and a log
            # must replay to the same medium (far below what a paint can ask for).
            new_a = np.round(np.where(guess >= x_max, ALBEDO_MAX, new_a), 6)
            prev = (x, m)
            a, x = new_a, rd(new_a)
            session.set_medium(self.obj, albedo=a)
            m, img = self._measure(session, target, weight)
            renders += 1
            session.report(f"{tag}: albedo {_fmt(a)} -> render {_fmt(m)} (target {_fmt(T)})")
            at_top = a >= ALBEDO_MAX
            unreachable = at_top & (m < T * (1 - ALBEDO_TOLERANCE))
            ok = (np.abs(m - T) <= ALBEDO_TOLERANCE * np.maximum(T, 1e-6)) | unreachable
            reached = ~unreachable
        if img is None:
            img = session.render().reshape(-1, 3)[self.pixels].astype(np.float64)
        return a, m, img, renders, reached

    def solve(self, session, paint: Paint, before_image: np.ndarray) -> ObjectEdit:
        """Find and set the medium (module docstring); the session's medium is the solved one afterwards.

        Parameters
        ----------
        session : edit.session.EditSession
        paint : Paint
        before_image : numpy.ndarray (H, W, 3)
            The render before the stroke (a soft pixel's target is the paint over it).

        Returns
        -------
        ObjectEdit
            ``mode`` ``translucent``, ``option`` ``albedo`` or ``albedo+sigma_t``; ``info["medium"]`` the
            medium before and after, ``info["unreachable_channels"]``, ``info["sigma_t_rule"]`` (the pattern
            fit and the evaluations), ``info["renders"]``, ``info["thickness_mfp"]``.
        """
        t0 = time.perf_counter()
        name = session.names[self.obj]
        flat_before = np.nan_to_num(before_image.reshape(-1, 3)[self.pixels].astype(np.float64))
        target = over(paint.target.reshape(-1, 3)[self.pixels], flat_before,
                      paint.weight.reshape(-1)[self.pixels]).astype(np.float64)
        weight = np.maximum(paint.weight.reshape(-1)[self.pixels].astype(np.float64), 1e-6)
        start, _ = self._measure(session, target, weight)
        a, m, img, renders, reached = self._fit_albedo(session, target, weight, start, f"'{name}' albedo")
        lum = LUMINANCE
        t_lum = np.maximum(target @ lum, 1e-8)
        srgb = np.round(np.clip(paint.srgb.reshape(-1, 3)[self.pixels], 0, 1) * 255).astype(np.int64)
        self._groups = (srgb[:, 0] << 16) | (srgb[:, 1] << 8) | srgb[:, 2]     # one group per paint colour
        fit = pattern_fit(np.maximum(img @ lum, 1e-8), t_lum, weight, self._groups)
        rule = {"fit": fit, "evaluations": []}
        option = "albedo"
        if fit["asks"]:
            scale, a, m, img, extra = self._fit_sigma_t(session, target, weight, fit, rule, name)
            renders += extra
            if scale != 1.0:
                option = "albedo+sigma_t"
            reached = (m >= _weighted_mean(target, weight) * (1 - ALBEDO_TOLERANCE)) | (a < ALBEDO_MAX)
        self.result = session.medium(self.obj)
        T = _weighted_mean(target, weight)
        unreachable = [c for c, ok in zip("RGB", reached) if not ok]
        info = {"medium": {"before": _medium_dict(self.before), "after": _medium_dict(self.result)},
                "pooled_target": T.tolist(), "pooled_render": m.tolist(), "unreachable_channels": unreachable,
                "renders": renders, "thickness": self.thickness, "thickness_mfp": self.thickness_mfp,
                "pixels_fitted": int(self.pixels.size), "sigma_t_rule": rule, "reach": "object",
                "reached": [name], "solve_s": time.perf_counter() - t0}
        return ObjectEdit(object_id=self.obj, name=name, mode="translucent", option=option, alpha=None,
                          painted_pixels=int(self.mask.sum()), edit_samples=int(self.pixels.size),
                          predicted_delta_e_median=None, clamped_fraction=1.0 if unreachable else 0.0, info=info)

    def _fit_sigma_t(self, session, target, weight, fit0, rule, name):
        """The sigma_t search of the rule (module docstring); returns (scale kept, albedo, pooled render,
        per-pixel render, renders)."""
        base = session.medium(self.obj)
        lo, hi = SIGMA_SCALE_RANGE
        lo = max(lo, MIN_THICKNESS_MFP / self.thickness_mfp)     # never thinner than the profile allows
        t_lum = np.maximum(target @ LUMINANCE, 1e-8)
        tried = [(0.0, fit0["gamma"], fit0["residual_unit"], base, None)]   # (log2 s, gamma, residual, medium, img)
        renders = 0
        s_log = -1.0 if fit0["gamma"] < 1.0 else 1.0
        limited = False
        for k in range(MAX_SIGMA_EVALUATIONS - 1):
            s_log = float(np.clip(s_log, np.log2(lo), np.log2(hi)))
            if any(abs(s_log - t[0]) < 1e-3 for t in tried):
                break
            if 2.0 ** s_log <= lo * (1 + 1e-9) and fit0["gamma"] < 1.0:
                limited = True
            session.report(f"'{name}' sigma_t x{2.0 ** s_log:.3g}: rebuilding the irradiance samples "
                           f"({k + 1}/{MAX_SIGMA_EVALUATIONS - 1}) ...")
            session.set_medium(self.obj, sigma_t=base.sigma_t * 2.0 ** s_log, albedo=base.albedo)
            start, _ = self._measure(session, target, weight)
            a, m, img, n, _ = self._fit_albedo(session, target, weight, start, f"'{name}' albedo (sigma_t x{2.0 ** s_log:.3g})")
            renders += n + 1
            f = pattern_fit(np.maximum(img @ LUMINANCE, 1e-8), t_lum, weight, self._groups)
            rule["evaluations"].append({"sigma_t_scale": 2.0 ** s_log, "albedo": a.tolist(), "gamma": f["gamma"],
                                        "residual": f["residual_unit"]})
            tried.append((s_log, f["gamma"], f["residual_unit"], session.medium(self.obj), (a, m, img)))
            (s0, g0), (s1, g1) = tried[-2][:2], tried[-1][:2]
            # gamma falls as sigma_t grows (a denser medium sharpens the shading): otherwise stop.
            if abs(g1 - 1.0) < GAMMA_TOLERANCE / 4 or (g1 - g0) * (s1 - s0) >= 0:
                break
            s_log = round(s1 + float(np.clip((1.0 - g1) * (s1 - s0) / (g1 - g0), -1.0, 1.0)), 4)
        best = min(tried, key=lambda t: t[2])
        rule["kept_sigma_t_scale"] = 2.0 ** best[0]
        if limited and best[0] <= np.log2(lo) + 1e-6:
            rule["limited_by_thickness"] = True
        if best[4] is None:                            # s = 1 explained the paint best: back to it
            session.set_medium(self.obj, sigma_t=base.sigma_t, albedo=base.albedo)
            img = session.render().reshape(-1, 3)[self.pixels].astype(np.float64)
            return 1.0, base.albedo.copy(), _weighted_mean(img, weight), img, renders + 1
        if best is not tried[-1]:
            session.set_medium(self.obj, sigma_t=best[3].sigma_t, albedo=best[3].albedo)
            renders += 1
        a, m, img = best[4]
        return 2.0 ** best[0], a, m, img, renders


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(c):.4g}" for c in np.asarray(v).reshape(-1)) + ")"


def _medium_dict(m: TranslucentMedium) -> dict:
    return {"albedo": [float(v) for v in m.albedo], "sigma_t": [float(v) for v in m.sigma_t],
            "mean_free_path": m.mean_free_path}
