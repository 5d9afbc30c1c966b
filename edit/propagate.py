"""Edit samples and their interpolation over a surface by similarity, and how far a stroke reaches.

The paint covers a few pixels; the edit must reach the surface it means (Nguyen et al. 2013 spread a
painted reflectance change over similar surface points; the similarity used here is the seed report's,
section 2.2: position, normal and BRDF closeness). A solve gives the wanted BRDF change ``delta_i`` (``kd``,
``ks``) at a few surface points, the *edit samples* ``i`` (painted pixels, or the hit records that light a
painted region). The change at any other point ``p`` is a similarity-weighted blend of theirs:
    log w_i(p) = - |p - p_i|^2 / sigma_p^2  -  N (1 - n . n_i) / sigma_n  -  |b(p) - b_i|^2 / sigma_b^2

    delta(p)  = g(p) f(p) sum_i softmax_i(log w(p)) delta_i,
    g(p)      = max_i exp(-N (1 - n . n_i) / sigma_n - |b(p) - b_i|^2 / sigma_b^2)

with ``n`` the unit normal and ``b`` the *original* BRDF (``kd``, ``ks``, 6 numbers: the values before this
edit), ``N`` = 1 except for ``material`` reach (0). The softmax (weights normalised by their sum, computed
stably from the log-weights) makes the position term decide *which* edit samples a point follows: inside a
stroke each point follows its nearest samples (the paint is reproduced), outside it the nearest ones. The
gate ``g`` decides *whether* the point takes the change at all: a point whose normal or original BRDF differs
from every edit sample's keeps its BRDF (a different face of a box, the blue stripe of a textured wall).
The fall-off ``f`` decides *how far* it goes, by the stroke's **reach** (:data:`edit.settings.REACHES`):

- ``local``: the change fades with the distance ``d(p) = min_j |p - s_j|`` from ``p`` to the stroke, its
  points ``s_j`` being every painted pixel (:attr:`EditSamples.support`; the edit samples themselves when it
  is None), over the feather ``F``:
      f(p) = 1 - S(clip((d(p) - c) / F, 0, 1)),   S(t) = 3 t^2 - 2 t^3   (smoothstep)
  (``F = 0``: ``f = 1`` where ``d <= c``, else 0). ``c`` (the *core*) is half the diagonal of a pixel's
  footprint on the surface, so every point of a painted pixel takes the full change; ``f`` falls smoothly
  (zero slope at both ends: no visible rim) to exactly 0 at ``d = c + F``, and nothing farther changes.
  ``F`` is the user's feather in pixels times the smaller side of a pixel's footprint on the surface at the
  stroke, so the soft edge reaches at most that many pixels in the image
  (:meth:`edit.session.EditSession.stroke_similarity`). This is what a paint tool's brush does: the stroke
  changes what it covers, with a soft edge;
- ``object``: ``f = 1``, the painted object wherever its normal and original BRDF match the stroke's (the
  report's Figure 2, where one stroke turns a whole wall red);
- ``material``: no normal term (``N = 0``): a material changes on every face; the BRDF gate stays. Every
  surface of the material takes one change, the stroke's typical one ``t`` (:meth:`EditSamples.typical`,
  the per-channel median), except on the stroke and its feather, where the stroke's own per-pixel change is
  kept so that the paint is shown there:
      delta(p) = f(p) [blend above] + (1 - f(p)) g_t(p) t,   g_t(p) = exp(-|b(p) - b_t|^2 / sigma_b^2)
  with ``f`` the ``local`` fall-off. Other objects whose original BRDF matches the stroke's
  (:meth:`edit.session.EditSession.material_objects`: their BRDF in the scene file matches within
  :data:`edit.settings.MATERIAL_TOLERANCE`) lie apart from the stroke (``f = 0``): they take ``t``, as the
  painted object does away from the stroke, so two surfaces of one material lit alike look alike.
  ``object`` reach instead follows the stroke's samples everywhere (nearest ones, widening with the
  distance, below): a whole-object recolour that keeps the stroke's spatial variation.

Away from the samples the position term widens: its ``sigma_p^2`` is at least ``(ADAPTIVE_WIDTH d_1)^2``,
``d_1`` the distance to the nearest sample, so a point far from the stroke blends its neighbours evenly
instead of copying the nearest one (which would tile a large surface with the cells of single samples).

``weight(p) = g(p) f(p)`` in ``[0, 1]`` is how much of the change ``p`` takes (what blends a parameter that
is chosen, not interpolated, such as the Phong exponent of a map). The parameters and their defaults are
:class:`edit.settings.Similarity`. Only the ``neighbours`` nearest samples by position enter each blend (a
k-d tree, ``scipy.spatial.cKDTree``; one more query finds ``d``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .settings import DEFAULT_FEATHER, Similarity

__all__ = ["EditSamples", "falloff", "interpolate", "median_spacing"]


@dataclass
class EditSamples:
    """Surface points with a wanted BRDF change (NumPy, one row each).

    Attributes
    ----------
    position, normal : numpy.ndarray (N, 3)
    brdf : numpy.ndarray (N, 6)
        Original ``kd``, ``ks`` at the sample.
    delta_kd, delta_ks : numpy.ndarray (N, 3)
        Wanted change of ``kd`` and ``ks``.
    support : numpy.ndarray (M, 3) or None
        Where the stroke is: the points a ``local`` change falls off from (every painted pixel). None: the
        samples' positions. A :meth:`subset` keeps the whole stroke (its support is this one's
        :attr:`outline`), so a subset of the samples still has the stroke's outline.
    """
    position: np.ndarray
    normal: np.ndarray
    brdf: np.ndarray
    delta_kd: np.ndarray
    delta_ks: np.ndarray
    support: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.position.shape[0])

    @property
    def outline(self) -> np.ndarray:
        """The stroke's points: :attr:`support`, else the samples' positions."""
        return self.position if self.support is None else self.support

    def subset(self, index) -> "EditSamples":
        return EditSamples(self.position[index], self.normal[index], self.brdf[index], self.delta_kd[index],
                           self.delta_ks[index], self.outline)

    def at_most(self, count: int, seed: int) -> "EditSamples":
        """These samples, or a seeded random subset of ``count`` of them (in their order) when there are more:
        this bounds the cost of the neighbour search and the blend."""
        if self.count <= count:
            return self
        rng = np.random.default_rng(seed)
        return self.subset(np.sort(rng.choice(self.count, count, replace=False)))

    def typical(self) -> "EditSamples":
        """The samples as one: their mean position and normal, the per-channel median of their original BRDF
        and of their change -- what a ``material`` stroke gives the other surfaces of the material (module
        docstring; the median: a few pixels at a shadow edge, where the solve clamps, do not move it)."""
        n = self.normal.mean(axis=0)
        n = n / max(float(np.linalg.norm(n)), 1e-12)
        return EditSamples(self.position.mean(axis=0, keepdims=True), n[None, :],
                           np.median(self.brdf, axis=0, keepdims=True),
                           np.median(self.delta_kd, axis=0, keepdims=True),
                           np.median(self.delta_ks, axis=0, keepdims=True))


def median_spacing(points: np.ndarray) -> float:
    """Median distance of each point to its nearest other point (0 for fewer than two points)."""
    if points.shape[0] < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


#: Away from the samples, the position term's width is at least this times the distance to the nearest one.
ADAPTIVE_WIDTH = 0.5


def falloff(distance: np.ndarray, core: float, feather: float) -> np.ndarray:
    """``f = 1 - S(clip((d - c) / F, 0, 1))``, ``S(t) = 3 t^2 - 2 t^3``; ``F = 0``: ``d <= c`` (module
    docstring, ``local`` reach)."""
    d = np.asarray(distance, dtype=np.float64)
    if feather <= 0.0:
        return (d <= core).astype(np.float64)
    t = np.clip((d - core) / feather, 0.0, 1.0)
    return 1.0 - t * t * (3.0 - 2.0 * t)


def interpolate(samples: EditSamples, position: np.ndarray, normal: np.ndarray, brdf: np.ndarray,
                similarity: Similarity | None = None, *, extent: float = 1.0,
                cache: dict | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """The change of ``kd`` and ``ks`` at query points (module docstring formula).

    Parameters
    ----------
    samples : EditSamples
    position, normal : numpy.ndarray (Q, 3)
    brdf : numpy.ndarray (Q, 6)
        The query points' original ``kd``, ``ks``.
    similarity : Similarity, optional
        Its ``reach`` picks the fall-off; ``local`` uses ``feather`` and ``core`` (automatic from the
        stroke's spacing where None).
    extent : float
        Size of the object (bounding-box diagonal): floor of the automatic ``sigma_p`` at ``1e-3 extent``.
    cache : dict, optional
        Keeps the neighbour search (the automatic ``sigma_p``, the distance to the stroke) for sample and
        query positions seen before: the refinement rounds of one edit move the samples' changes, not the
        samples.

    Returns
    -------
    delta_kd, delta_ks : numpy.ndarray (Q, 3)
    info : dict
        The parameters used (``sigma_position``, ``feather``, ``core`` resolved), the ``reach`` and
        ``weight``: the (Q,) share of the change each point takes, ``g f`` in ``[0, 1]``.
    """
    s = (similarity or Similarity()).validate()
    q = position.shape[0]
    if samples.count == 0 or q == 0:
        return np.zeros((q, 3)), np.zeros((q, 3)), {"sigma_position": None, "reach": s.reach,
                                                    "weight": np.zeros(q)}
    k = min(s.neighbours, samples.count)
    normal, brdf = np.broadcast_to(normal, (q, 3)), np.broadcast_to(brdf, (q, brdf.shape[-1]))
    local = s.reach == "local"
    outline = samples.outline if local else None
    key = (hash(samples.position.tobytes()), hash(position.tobytes()), k, s.sigma_position, s.position_scale, extent,
           None if outline is None else hash(outline.tobytes()), s.core, s.feather)
    if cache is not None and key in cache:
        idx, sigma_p, dist, core, feather, active = cache[key]
    else:
        sigma_p = s.sigma_position
        if sigma_p is None:
            sigma_p = max(s.position_scale * median_spacing(samples.position), 1e-3 * extent, 1e-6)
        dist = core = feather = None
        active = np.arange(q)
        if s.reach == "material" and s.feather is not None and s.core is not None:
            dist = np.asarray(cKDTree(samples.outline).query(position, k=1)[0], dtype=np.float64).reshape(q)
            core, feather = s.core, s.feather
        if local:                                  # distance to the stroke (all its points, not a subset)
            dist = np.asarray(cKDTree(outline).query(position, k=1)[0], dtype=np.float64).reshape(q)
            spacing = median_spacing(outline) if s.core is None or s.feather is None else 0.0
            core = s.core if s.core is not None else spacing / np.sqrt(2.0)
            feather = s.feather if s.feather is not None else DEFAULT_FEATHER * spacing
            active = np.flatnonzero(dist <= core + feather)     # f = 0 beyond: nothing to blend there
        # One k-d tree query (single-threaded: thread start-up costs more than it saves at map sizes).
        _, idx = cKDTree(samples.position).query(position[active], k=k)
        idx = np.asarray(idx, dtype=np.int64).reshape(active.size, k)
        if cache is not None:
            cache.clear()                          # one entry: the edit in progress
            cache[key] = (idx, sigma_p, dist, core, feather, active)
    info = {"reach": s.reach, "sigma_position": float(sigma_p), "sigma_normal": s.sigma_normal,
            "sigma_brdf": s.sigma_brdf, "neighbours": k}
    # One gather of everything a blend reads per neighbour, in float32: (A, k, 21), A the points it reaches.
    packed = np.concatenate([samples.position, samples.normal, samples.brdf, samples.delta_kd, samples.delta_ks],
                            axis=1).astype(np.float32)[idx]
    dp = position[active].astype(np.float32)[:, None, :] - packed[..., 0:3]
    d2 = np.einsum("qkc,qkc->qk", dp, dp)
    # Adaptive width: a point at distance d from the nearest sample blends its neighbours over at least d / 2,
    # so away from the stroke the change is a smooth average of the stroke's, not the nearest sample's
    # (which would tile a large surface with the cells of single noisy samples).
    width2 = np.maximum(np.float32(sigma_p ** 2), np.float32(ADAPTIVE_WIDTH ** 2) * d2.min(axis=1, keepdims=True))
    log_pos = -d2 / width2
    db = brdf[active].astype(np.float32)[:, None, :] - packed[..., 6:12]
    log_alike = -np.einsum("qkc,qkc->qk", db, db) / np.float32(s.sigma_brdf ** 2)
    if s.reach != "material":                      # a material changes on every face: no normal term
        cos_n = np.einsum("qc,qkc->qk", normal[active].astype(np.float32), packed[..., 3:6])
        log_alike = -(1.0 - cos_n) / np.float32(s.sigma_normal) + log_alike
    log_w = log_pos + log_alike
    w = np.exp(log_w - log_w.max(axis=1, keepdims=True))                    # stable softmax
    gate = np.exp(log_alike.max(axis=1))
    w *= (gate / w.sum(axis=1))[:, None]                                    # ... times the gate g
    weight = np.zeros(q)
    weight[active] = gate
    if local:
        f = falloff(dist[active], core, feather)
        w *= f.astype(np.float32)[:, None]
        weight[active] *= f
        info.update(feather=float(feather), core=float(core))
    delta = np.zeros((q, 6))
    delta[active] = np.einsum("qk,qkc->qc", w, packed[..., 12:18])
    if s.reach == "material" and dist is not None and samples.count > 1:
        # The stroke's own change near it, the material's one change (the samples' typical) elsewhere: every
        # surface of the material, the painted one included, then shows the same BRDF away from the stroke.
        t = samples.typical()
        db_t = brdf.astype(np.float32) - t.brdf.astype(np.float32)
        gate_t = np.exp(-np.einsum("qc,qc->q", db_t, db_t) / np.float32(s.sigma_brdf ** 2)).astype(np.float64)
        f = falloff(dist, core, feather)
        change_t = np.concatenate([t.delta_kd, t.delta_ks], axis=1)
        delta = f[:, None] * delta + ((1.0 - f) * gate_t)[:, None] * change_t
        weight = f * weight + (1.0 - f) * gate_t
        info.update(feather=float(feather), core=float(core))
    delta_kd, delta_ks = delta[:, :3], delta[:, 3:]
    info["weight"] = np.clip(weight, 0.0, 1.0)
    return delta_kd, delta_ks, info
