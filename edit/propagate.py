"""Edit samples and their interpolation over a surface by similarity.

The paint covers a few pixels; the edit must reach the surface it means (Nguyen et al. 2013 spread a
painted reflectance change over similar surface points; the similarity used here is the seed report's,
section 2.2). A solve gives the wanted BRDF change ``delta_i`` (``kd``, ``ks``) at a few surface points,
the *edit samples* ``i`` (painted pixels, or the hit records that light a painted region). The change at
any other point ``p`` of the object is a similarity-weighted blend of theirs:
    log w_i(p) = - |p - p_i|^2 / sigma_p^2  -  (1 - n . n_i) / sigma_n  -  |b(p) - b_i|^2 / sigma_b^2

    delta(p) = g(p) * sum_i softmax_i(log w(p)) delta_i,
    g(p)     = max_i exp(-(1 - n . n_i) / sigma_n - |b(p) - b_i|^2 / sigma_b^2)

with ``n`` the unit normal and ``b`` the *original* BRDF (``kd``, ``ks``, 6 numbers). The softmax (weights
normalised by their sum, computed stably from the log-weights) makes the position term decide *which* edit
samples a point follows: inside a stroke each point follows its nearest samples (the paint is reproduced),
outside it the nearest ones (the change extends over the surface, as in the report's Figure 2, where one
stroke turns a whole wall red). The gate ``g`` decides *whether* the point takes the change at all: a point
whose normal or original BRDF differs from every edit sample's keeps its BRDF (a different face of a box,
the blue stripe of a textured wall).

The parameters and their defaults are :class:`edit.settings.Similarity`. Only the ``neighbours``
nearest samples by position enter each blend (a k-d tree, ``scipy.spatial.cKDTree``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .settings import Similarity

__all__ = ["EditSamples", "interpolate", "median_spacing"]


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
    """
    position: np.ndarray
    normal: np.ndarray
    brdf: np.ndarray
    delta_kd: np.ndarray
    delta_ks: np.ndarray

    @property
    def count(self) -> int:
        return int(self.position.shape[0])

    def subset(self, index) -> "EditSamples":
        return EditSamples(self.position[index], self.normal[index], self.brdf[index], self.delta_kd[index],
                           self.delta_ks[index])

    def at_most(self, count: int, seed: int) -> "EditSamples":
        """These samples, or a seeded random subset of ``count`` of them (in their order) when there are more:
        this bounds the cost of the neighbour search and the blend."""
        if self.count <= count:
            return self
        rng = np.random.default_rng(seed)
        return self.subset(np.sort(rng.choice(self.count, count, replace=False)))


def median_spacing(points: np.ndarray) -> float:
    """Median distance of each point to its nearest other point (0 for fewer than two points)."""
    if points.shape[0] < 2:
        return 0.0
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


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
    extent : float
        Size of the object (bounding-box diagonal): floor of the automatic ``sigma_p`` at ``1e-3 extent``.
    cache : dict, optional
        Keeps the neighbour search (and the automatic ``sigma_p``) for sample and query positions seen before:
        the refinement rounds of one edit move the samples' changes, not the samples.

    Returns
    -------
    delta_kd, delta_ks : numpy.ndarray (Q, 3)
    info : dict
        The parameters used (``sigma_position`` resolved).
    """
    s = (similarity or Similarity()).validate()
    q = position.shape[0]
    if samples.count == 0 or q == 0:
        return np.zeros((q, 3)), np.zeros((q, 3)), {"sigma_position": None}
    k = min(s.neighbours, samples.count)
    key = (hash(samples.position.tobytes()), hash(position.tobytes()), k, s.sigma_position, s.position_scale, extent)
    if cache is not None and key in cache:
        idx, sigma_p = cache[key]
    else:
        sigma_p = s.sigma_position
        if sigma_p is None:
            sigma_p = max(s.position_scale * median_spacing(samples.position), 1e-3 * extent, 1e-6)
        # One k-d tree query (single-threaded: thread start-up costs more than it saves at map sizes).
        _, idx = cKDTree(samples.position).query(position, k=k)
        idx = np.asarray(idx, dtype=np.int64).reshape(q, k)
        if cache is not None:
            cache.clear()                          # one entry: the edit in progress
            cache[key] = (idx, sigma_p)
    # One gather of everything a blend reads per neighbour, in float32: (Q, k, 21).
    packed = np.concatenate([samples.position, samples.normal, samples.brdf, samples.delta_kd, samples.delta_ks],
                            axis=1).astype(np.float32)[idx]
    dp = position.astype(np.float32)[:, None, :] - packed[..., 0:3]
    log_pos = -np.einsum("qkc,qkc->qk", dp, dp) / np.float32(sigma_p ** 2)
    cos_n = np.einsum("qc,qkc->qk", normal.astype(np.float32), packed[..., 3:6])
    db = brdf.astype(np.float32)[:, None, :] - packed[..., 6:12]
    log_alike = -(1.0 - cos_n) / np.float32(s.sigma_normal) - np.einsum("qkc,qkc->qk", db, db) / np.float32(s.sigma_brdf ** 2)
    log_w = log_pos + log_alike
    w = np.exp(log_w - log_w.max(axis=1, keepdims=True))                    # stable softmax
    w *= (np.exp(log_alike.max(axis=1)) / w.sum(axis=1))[:, None]           # ... times the gate g
    delta = np.einsum("qk,qkc->qc", w, packed[..., 12:18]).astype(np.float64)
    delta_kd, delta_ks = delta[:, :3], delta[:, 3:]
    return delta_kd, delta_ks, {"sigma_position": float(sigma_p), "sigma_normal": s.sigma_normal,
                                "sigma_brdf": s.sigma_brdf, "neighbours": k}
