"""Direct edit of one painted object: its per-pixel solve, refined on the rendered residual, spread as a map.

Nguyen et al. 2013 optimise the reflectance of the painted surface so that its pixels show the paint.
Here (:mod:`edit.solve`) that is a per-pixel solve on the linear model ``L_p = kd D_p + ks S_p(alpha) + O_p``
(option A, B or C: diffuse, specular or joint). A :class:`DirectPlan` keeps that solve, and each round of
:meth:`DirectPlan.apply`:

1. round 0 takes the solved ``kd``, ``ks`` per painted pixel; a later round adds a Newton step on the
   residual of the previous round's render, ``kd += (T - L) / D`` (A), ``ks += (T - L) / S(alpha)`` (B),
   clipped to the admissible set, or for C the minimum-change step of both onto the line
   ``kd D + ks S = kd_i D + ks_i S + (T - L)`` inside the admissible triangle (:func:`edit.solve.joint_solve`
   from the current pair) -- the model is linear in the edited parameters, so this absorbs what the
   factors left out (the surface's light reaching itself);
2. makes the pixels the edit samples (:class:`edit.propagate.EditSamples`: the pixel's mean position,
   normal and BRDF, the wanted change) and spreads them over the object by similarity into a map
   (:meth:`edit.session.EditSession.build_map`), written into the renderer
   (:meth:`edit.session.EditSession.set_map`).

How far the map changes is the stroke's reach (:mod:`edit.propagate`), resolved once per stroke into the
plan's :class:`edit.settings.Similarity` (:meth:`edit.session.EditSession.stroke_similarity`): ``local`` and
``object`` edit the painted object; ``material`` also the other objects whose original BRDF matches the
stroke's (:attr:`DirectPlan.reached`), each with its own map built from the stroke's typical change
(:meth:`edit.propagate.EditSamples.typical`) in the same round. The plan's :class:`edit.results.ObjectEdit`
(one per plan, the painted object's) lists every object the stroke changed in ``info["reached"]`` (the
painted one first), with ``info["reach"]`` and, per reached object, ``info["changed_fraction"]``: the share
of its map points that take at least half of the change (``weight`` of :func:`edit.propagate.interpolate`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .paint import Paint
from .propagate import EditSamples
from .results import ObjectEdit, ObjectMap
from .settings import Similarity
from .solve import PixelFactors, PixelSolution, joint_solve, pixel_factors, solve_pixels

__all__ = ["DirectPlan"]


@dataclass
class DirectPlan:
    """The direct edit of one object (module docstring).

    Attributes
    ----------
    obj : int
        The painted object, the one edited.
    mask : numpy.ndarray of bool (H, W)
        Its painted pixels.
    factors : edit.solve.PixelFactors
        Shading factors of those pixels before the edit.
    solution : edit.solve.PixelSolution
        The per-pixel solve on them.
    base : ObjectMap or None
        The object's map before the edit (set by round 0).
    kd, ks : numpy.ndarray (P, 3) or None
        The per-pixel parameters being refined (set by round 0).
    neighbours : dict
        The propagation's neighbour search, kept over the rounds (the samples do not move).
    similarity : Similarity or None
        The stroke's similarity, reach and feather resolved (None: the session's for the mask,
        :meth:`edit.session.EditSession.stroke_similarity`).
    reached : list of int
        ``material`` reach: the other objects the stroke changes (set by the session, which keeps an object
        painted or reached by another plan of the same paint out).
    reached_base : dict of int to ObjectMap
        Their maps before the edit (set by round 0).
    reached_neighbours : dict of int to dict
        Their neighbour searches.
    """
    obj: int
    mask: np.ndarray
    factors: PixelFactors
    solution: PixelSolution
    base: ObjectMap | None = None
    kd: np.ndarray | None = None
    ks: np.ndarray | None = None
    neighbours: dict = field(default_factory=dict)
    similarity: Similarity | None = None
    reached: list = field(default_factory=list)
    reached_base: dict = field(default_factory=dict)
    reached_neighbours: dict = field(default_factory=dict)

    @classmethod
    def solve(cls, session, obj: int, mask: np.ndarray, paint: Paint, alphas, *,
              similarity: Similarity | None = None) -> "DirectPlan":
        """Factors and per-pixel solve of object ``obj``'s painted pixels (options A, B and C, ``alphas`` the
        candidate exponents of B and C besides the object's own; C's margin from the session's settings);
        ``similarity``: the stroke's (default: the session's settings resolved for ``mask``)."""
        if similarity is None:
            similarity = session.stroke_similarity(mask)
        with session.timed("factors"):
            f = pixel_factors(session, obj, mask, sorted({session.alpha_of(obj), *alphas}))
        with session.timed("solve"):
            sol = solve_pixels(f, paint.target.reshape(-1, 3)[f.pixels], paint.srgb.reshape(-1, 3)[f.pixels],
                               alphas=alphas, exposure=session.edit_settings.exposure,
                               joint_margin=session.edit_settings.joint_margin,
                               weight=paint.weight.reshape(-1)[f.pixels])
        return cls(obj=obj, mask=mask, factors=f, solution=sol, similarity=similarity)

    @property
    def predicted_delta_e_median(self) -> float:
        """Median ΔE2000 of the solve's prediction against the paint."""
        return float(np.median(self.solution.delta_e))

    def unreachable_pixels(self) -> np.ndarray:
        """Flat indices of the painted pixels the paint is not reachable on (:attr:`PixelSolution.clamped`)."""
        return self.factors.pixels[self.solution.clamped]

    def apply(self, session, paint: Paint, previous: np.ndarray | None) -> ObjectEdit:
        """One round (module docstring): ``previous`` is the render of the round before (None in round 0)."""
        f, sol = self.factors, self.solution
        if previous is None:
            self.base = session.current_map(self.obj)
            self.kd, self.ks = sol.kd.copy(), sol.ks.copy()
        else:
            # Newton step on the rendered residual: L = kd D + ks S + O is linear in the edited parameters.
            cur = previous.reshape(-1, 3)[f.pixels]
            resid = sol.target - cur                      # the solve's target: the paint blended by its weight
            if sol.option == "joint":
                s = f.specular[sol.alpha]
                self.kd, self.ks, _ = joint_solve(f.diffuse, s, self.kd * f.diffuse + self.ks * s + resid,
                                                  self.kd, self.ks)
            elif sol.option == "specular":
                s = f.specular[sol.alpha]
                ok = s > 1e-6
                self.ks = np.clip(self.ks + np.where(ok, resid / np.where(ok, s, 1.0), 0.0), 0.0,
                                  np.maximum(1.0 - self.kd, 0.0))
            else:
                ok = f.diffuse > 1e-6
                self.kd = np.clip(self.kd + np.where(ok, resid / np.where(ok, f.diffuse, 1.0), 0.0), 0.0,
                                  np.maximum(1.0 - self.ks, 0.0))
        samples = EditSamples(position=f.position, normal=f.normal, brdf=np.concatenate([f.kd, f.ks], axis=1),
                              delta_kd=self.kd - f.kd, delta_ks=self.ks - f.ks, support=f.position)
        m, info = session.build_map(self.obj, samples, self.base, sol.option, sol.alpha, similarity=self.similarity,
                                    cache=self.neighbours)
        session.set_map(self.obj, m)
        reached = {self.obj: _share(info)}
        if self.reached:
            typical = samples.typical()
            for o in self.reached:
                if previous is None:
                    self.reached_base[o] = session.current_map(o)
                mo, info_o = session.build_map(o, typical, self.reached_base[o], sol.option, sol.alpha,
                                               similarity=self.similarity,
                                               cache=self.reached_neighbours.setdefault(o, {}))
                session.set_map(o, mo)
                reached[o] = _share(info_o)
        return ObjectEdit(object_id=self.obj, name=session.names[self.obj], mode="direct", option=sol.option,
                          alpha=sol.alpha, painted_pixels=int(self.mask.sum()),
                          edit_samples=min(samples.count, session.edit_settings.max_edit_samples),
                          predicted_delta_e_median=self.predicted_delta_e_median,
                          clamped_fraction=float(np.mean(sol.clamped)),
                          info={"similarity": {k: v for k, v in info.items() if k != "weight"},
                                "options": sol.options,
                                "reach": info["reach"], "reached": [session.names[o] for o in reached],
                                "changed_fraction": {session.names[o]: v for o, v in reached.items()}})


def _share(info: dict) -> float:
    """The fraction of an object's map points that take at least half of the change (``info["weight"]`` of
    :func:`edit.propagate.interpolate`): how much of it a stroke reached."""
    w = np.asarray(info.get("weight", ()))
    return float(np.mean(w >= 0.5)) if w.size else 0.0
