"""The one cluster-term kernel of translucent objects: cluster -> profile -> scatter.

Every diffusion sum of the fast path -- the screen splats (:mod:`approx.translucent_screen`) and the
light at the irradiance samples (:mod:`approx.translucent_lookup`) -- is a sum over (cluster, receiver)
pairs of one level ``l`` of the sample hierarchy (:mod:`approx.translucent_hierarchy`)::

    S_phi(x) = sum_c w_l(d) Phi_c phi(r_c),   S_E(x) = sum_c w_l(d) Phi_c E(r_c),   r_c = sqrt(d^2 + sigma_c^2)

with ``d = |x - c|``, ``w_l`` the level's band weight, ``Phi_c`` the cluster's power, ``sigma_c^2`` its
spread and ``phi``, ``E`` the profile's fluence and exitance terms of :func:`approx.dipole.profile_terms`
(Jensen et al. 2001 eqs. 4-5; d'Eon 2012 for ``better``; Habel et al. 2013 for ``pbd``; Christensen & Burley
2015 for ``burley`` and ``burley_ss``), softened by the cluster's sample footprint. Every model depends on the
medium and ``r`` only, so clusters and cached terms serve them all.
:func:`cluster_terms` evaluates ``w_l``, ``phi`` and ``E`` of pairs, :func:`scatter_terms` adds
``Phi_c phi`` and ``Phi_c E`` to the receivers; pairs whose terms do not depend on the light (fixed
samples, fixed cluster centres) fold ``w_l`` into cached terms (:meth:`ClusterTerms.folded`).
:func:`diffusion_radiance` turns the sums into radiance, ``L = w_phi S_phi + (w_E + w_mu mu_o) S_E``
(Jensen et al. 2001 eq. 5 with ``Ft = 1``; the weights of :func:`approx.dipole.profile_weights`).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from . import dipole
from .translucent_hierarchy import TranslucentObject, band_weight

__all__ = ["ClusterTerms", "cluster_terms", "scatter_terms", "diffusion_radiance", "by_receiver", "SPLAT_MODE"]

#: Scatter-reduction strategy of the splats (their pairs are sorted by receiver, :func:`by_receiver`).
SPLAT_MODE = dr.ReduceMode.Auto


@dataclass
class ClusterTerms:
    """Per (cluster, receiver) pair: band weight and the two profile terms per unit power."""
    weight: mi.Float
    phi: mi.Color3f
    E: mi.Color3f

    def folded(self) -> tuple:
        """``(w_l phi, w_l E)``: the terms of pairs whose power arrives unweighted (cached per medium)."""
        return self.phi * self.weight, self.E * self.weight


def cluster_terms(obj: TranslucentObject, level: int, d, *, footprint, spread2=None, model: str,
                  weight=None) -> ClusterTerms:
    """Band weight and profile terms of pairs at distance ``d`` (module docstring).

    Parameters
    ----------
    obj : TranslucentObject
    level : int
        The level the clusters belong to (its band).
    d : mi.Float
        Distance between cluster and receiver.
    footprint : mi.Float
        Per pair: the cluster's sample footprint radius.
    spread2 : mi.Float, optional
        Per pair: the cluster's spread ``sigma_c^2``; None for single samples (evaluated at ``d``).
    model : str
        Diffusion model (one of :data:`approx.dipole.MODELS`).
    weight : mi.Float, optional
        The band weight if already computed (pairs selected by it).
    """
    w = band_weight(d, level, obj) if weight is None else weight
    r_eff = d if spread2 is None else dr.sqrt(dr.square(d) + spread2)
    phi, E = dipole.profile_terms(r_eff, obj.sigma_t, obj.albedo, model, footprint=footprint)
    return ClusterTerms(w, phi, E)


def scatter_terms(acc_phi, acc_E, flux, phi, E, receiver, active=True) -> None:
    """``acc_phi[receiver] += flux phi``, ``acc_E[receiver] += flux E`` (atomic adds, pairs sorted by receiver)."""
    dr.scatter_reduce(dr.ReduceOp.Add, acc_phi, flux * phi, receiver, active, mode=SPLAT_MODE)
    dr.scatter_reduce(dr.ReduceOp.Add, acc_E, flux * E, receiver, active, mode=SPLAT_MODE)


def diffusion_radiance(model: str, s_phi, s_E, mu_o):
    """Outgoing radiance ``w_phi S_phi + (w_E + w_mu mu_o) S_E`` of the diffusion sums (module docstring)."""
    w = dipole.profile_weights(model)
    return w.w_phi * s_phi + (w.w_E + w.w_mu * mu_o) * s_E


def by_receiver(lanes, receiver):
    """``lanes`` reordered by their receiver (stable; set-up code): the splats' atomic adds to one receiver
    then come from neighbouring lanes, which a local reduction merges before the atomic."""
    lanes_np = np.asarray(lanes, dtype=np.int64)
    if lanes_np.size == 0:
        return lanes
    q = np.asarray(dr.gather(mi.UInt32, receiver, lanes), dtype=np.int64)
    return mi.UInt32(lanes_np[np.argsort(q, kind="stable")].astype(np.uint32))
