"""Reference integrators: a path tracer that splits its estimate by path length (DESIGN.md section 4).

``depthsplit`` is a unidirectional path tracer for matedit's surface scenes: delta lights only (``point``,
``spot``), no emissive surfaces, no media. Radiance arriving at the camera is then a sum over the path's
surface vertices x_1, x_2, ... of next-event estimation (NEE) to every light,

    L = sum_{k >= 1}  beta_k  sum_lights  f(x_k, w_light, w_k) cos(theta_light) I_light / d^2 V(x_k, light),

where beta_k is the throughput of the camera sub-path up to x_k (beta_1 = 1). NEE at x_k closes a path of
*length* k + 1 (segments, light included), Mitsuba's ``max_depth`` convention: ``path`` with ``max_depth=2``
renders k = 1 only. One render outputs, besides the total, the bins of the stages (AOV channels
``<bin>.R``, ``<bin>.G``, ``<bin>.B``):

==========  ================================  ===========================================
bin         terms                             equals (in expectation)
==========  ================================  ===========================================
direct      k = 1 (length 2)                  ``path``, ``max_depth=2``
indirect1   k = 2 (length 3)                  ``path(max_depth=3) - path(max_depth=2)``
indirect    k >= 2 (length >= 3)              ``path(max_depth=-1) - path(max_depth=2)``
==========  ================================  ===========================================

so that ``total = direct + indirect`` exactly and all stages come from the same samples
(``tests/test_reference.py`` checks each against Mitsuba's built-in ``path``).

NEE visits *every* light at every vertex (a sum over a handful of delta lights), not one light picked at
random as Mitsuba's ``path`` does: the direct bin is then noise-free up to pixel anti-aliasing. Continuation
samples the BSDF (``BSDF.sample``); Russian roulette as in ``path``: from depth ``rr_depth`` on, continue
with probability ``min(max(beta), 0.95)`` and divide by it.

Scenes with a participating medium (translucent objects: ``null`` boundary + ``homogeneous`` interior),
null BSDFs, or an emitter that is not a delta light are refused with a clear error: their light transport
is volumetric and :mod:`reference.render` renders them with Mitsuba's ``volpath``.

Register with :func:`register` (``reference.use_variant`` does it).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .media import has_media

__all__ = ["INTEGRATOR_VERSION", "BINS", "aov_channel_names", "unsupported_content", "register"]

#: Bumped whenever a change to the estimator could change its images (part of the cache key).
INTEGRATOR_VERSION = "depthsplit-1"

#: The path-length bins, in AOV order.
BINS = ("direct", "indirect1", "indirect")


def aov_channel_names() -> list[str]:
    """AOV channel names of ``depthsplit``, in the order they follow R, G, B in ``film.develop()``."""
    return [f"{b}.{c}" for b in BINS for c in "RGB"]


def unsupported_content(scene: "mi.Scene") -> str | None:
    """Why ``depthsplit`` cannot render a scene, or None if it can."""
    if has_media(scene):
        return ("it holds a participating medium or a null BSDF (a translucent object); render it with "
                "volpath (reference.render does so for media scenes)")
    for emitter in scene.emitters():
        if not mi.has_flag(emitter.flags(), mi.EmitterFlags.Delta):
            return (f"emitter '{emitter.id() or emitter.class_name()}' ({emitter.class_name()}) is not a "
                    "delta light; matedit scenes are lit by point and spot lights only")
    return None


def _depth_limit(props: "mi.Properties", name: str, default: int) -> int:
    value = props.get(name, default)
    if value < 0 and value != -1:
        raise ValueError(f"depthsplit: '{name}' must be -1 (infinite) or >= 0, got {value}")
    return value


def _make_depthsplit_class():
    """Define the integrator class for the variant active now (Mitsuba classes bind to one variant)."""

    class DepthSplitIntegrator(mi.SamplingIntegrator):
        r"""Depth-splitting path tracer (:monosp:`depthsplit`).

        Parameters (``mi.Properties``)
        ------------------------------
        max_depth : int
            Longest path length (segments, light included) to render; -1 = infinite (default -1).
            2 renders the direct bin only, 3 adds ``indirect1``.
        rr_depth : int
            Depth from which Russian roulette may end paths (default 5, as ``path``). Must be > 0.

        Output: RGB = all bins; AOVs ``direct.{R,G,B}``, ``indirect1.{R,G,B}``, ``indirect.{R,G,B}``.
        """

        def __init__(self, props: mi.Properties):
            super().__init__(props)
            max_depth = _depth_limit(props, "max_depth", -1)
            # Map -1 (infinity) to 2^32 - 1 segments, as Mitsuba's own integrators do.
            self.max_depth = max_depth if max_depth != -1 else 0xFFFFFFFF
            self.rr_depth = props.get("rr_depth", 5)
            if self.rr_depth <= 0:
                raise ValueError(f"depthsplit: 'rr_depth' must be > 0, got {self.rr_depth}")

        def aov_names(self):
            return aov_channel_names()

        def to_string(self):
            depth = "inf" if self.max_depth == 0xFFFFFFFF else self.max_depth
            return f"DepthSplitIntegrator[max_depth = {depth}, rr_depth = {self.rr_depth}]"

        def sample(self, scene: mi.Scene, sampler: mi.Sampler, ray: mi.RayDifferential3f,
                   medium: mi.Medium = None, active: mi.Bool = True):
            """Radiance along ``ray`` split by path length; see the module docstring.

            Returns ``(L, valid, aovs)``: total radiance, whether the camera ray hit a surface, and the
            nine AOV channels of :data:`BINS`.

            Raises
            ------
            RuntimeError
                For a scene :func:`unsupported_content` refuses (checked once per render, while tracing).
            """
            problem = unsupported_content(scene)
            if problem is not None:
                raise RuntimeError(f"depthsplit cannot render this scene: {problem}.")
            return self._sample(scene, sampler, ray, active)

        @dr.syntax
        def _sample(self, scene, sampler, ray, active):
            emitters = scene.emitters()
            bsdf_ctx = mi.BSDFContext()

            # --------------------------- Loop state ---------------------------
            ray = mi.Ray3f(ray)                    # ray to the next vertex x_{k+1}
            β = mi.Spectrum(1.0)                   # β_k: camera sub-path throughput, prod f cos / p
            depth = mi.UInt32(0)                   # k - 1: bounces before the current vertex x_k
            L_direct = mi.Spectrum(0.0)            # NEE at x_1: paths of length 2
            L_indirect1 = mi.Spectrum(0.0)         # NEE at x_2: paths of length 3
            L_indirect = mi.Spectrum(0.0)          # NEE at x_k, k >= 2: paths of length >= 3
            active = mi.Bool(active)               # lanes whose path goes on
            si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=True, active=active)
            valid = active & si.is_valid()         # camera ray hit something (the film's alpha)
            active = valid & (depth + 1 < self.max_depth)

            while dr.hint(active, label="Depth-splitting path tracer"):
                bsdf = si.bsdf(ray)

                # ---- Next-event estimation to every (delta) light: a path of length k + 1 ----
                active_em = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                L_nee = mi.Spectrum(0.0)
                for emitter in emitters:  # a handful of lights, unrolled into the kernel
                    # A delta light ignores the 2D sample: I(-wi) / d^2, pdf 1.
                    ds, E = emitter.sample_direction(si, mi.Point2f(0.5), active_em)
                    visible = active_em & (ds.pdf != 0.0)
                    visible &= ~scene.ray_test(si.spawn_ray_to(ds.p), visible)
                    f_cos = bsdf.eval(bsdf_ctx, si, si.to_local(ds.d), visible)  # f * cos(theta)
                    L_nee += dr.select(visible, f_cos * E, 0.0)
                L_nee = β * L_nee
                L_direct += dr.select(depth == 0, L_nee, 0.0)
                L_indirect1 += dr.select(depth == 1, L_nee, 0.0)
                L_indirect += dr.select(depth >= 1, L_nee, 0.0)

                # ---- BSDF sampling for the next vertex (only if its NEE may still count) ----
                active_next = active & (depth + 2 < self.max_depth)
                bs, bsdf_weight = bsdf.sample(bsdf_ctx, si, sampler.next_1d(), sampler.next_2d(),
                                              active_next)
                β *= dr.select(active_next, bsdf_weight, 0.0)
                ray = si.spawn_ray(si.to_world(bs.wo))
                si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=False,
                                         active=active_next)
                depth[active_next] += 1

                # ---- Russian roulette (as Mitsuba's path: from depth rr_depth on) ----
                β_max = dr.max(β)
                rr_prob = dr.minimum(β_max, 0.95)
                rr_active = depth >= self.rr_depth
                rr_continue = sampler.next_1d() < rr_prob
                β[rr_active] *= dr.rcp(dr.maximum(rr_prob, 1e-30))
                active = active_next & si.is_valid() & (~rr_active | rr_continue) & (β_max > 0.0)

            aovs = [L_direct.x, L_direct.y, L_direct.z,
                    L_indirect1.x, L_indirect1.y, L_indirect1.z,
                    L_indirect.x, L_indirect.y, L_indirect.z]
            return L_direct + L_indirect, valid, aovs

    return DepthSplitIntegrator


def register() -> None:
    """Register ``depthsplit`` with Mitsuba for the current variant."""
    cls = _make_depthsplit_class()
    mi.register_integrator("depthsplit", lambda props: cls(props))
