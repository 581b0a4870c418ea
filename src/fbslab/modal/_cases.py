"""Hard modal-identification cases with exact answers (tests and ``benchmarks/modal_fit.py``).

Every case is a :class:`fbslab.LumpedModel` whose exact poles come from ``model.modes()``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..models.lumped import LumpedModel
from ..models.networks import random_network, spring_network

__all__ = ["modal_damping", "twin_chains", "dense_network", "true_poles"]


def modal_damping(M: np.ndarray, K: np.ndarray, zeta: float) -> np.ndarray:
    """Viscous matrix giving every elastic mode the damping ratio ``zeta``:
    ``C = M Phi diag(2 zeta omega) Phi^T M`` with mass-normalised ``Phi``."""
    w2, phi = sla.eigh(K, M)
    w = np.sqrt(np.clip(w2, 0.0, None))
    Mphi = M @ phi
    C = (Mphi * (2 * zeta * w)) @ Mphi.T
    return 0.5 * (C + C.T)


def twin_chains(n: int = 3, split: float = 0.005, zeta: float = 0.005) -> LumpedModel:
    """Two identical grounded chains of ``n`` masses, weakly coupled: ``n`` pairs of modes.

    ``K = [[K0 (1 + e), -e K0], [-e K0, K0 (1 + e)]]`` with ``e = ((1 + split)^2 - 1) / 2``:
    the symmetric modes ``(phi, phi)`` keep ``omega_r`` and the antisymmetric ones ``(phi,
    -phi)`` have ``omega_r (1 + split)`` exactly (relative spacing ``split`` for every pair).
    Modal damping ``zeta`` on every mode. Labels ``L.x1..n`` and ``R.x1..n``: inputs
    ``L.x1, R.x1`` see each pair with orthogonal participation vectors; ``L.x1`` alone does not.
    """
    m = np.linspace(1.0, 1.6, n)
    springs = [(k, k + 1, 3e6 * (1 + 0.3 * k)) for k in range(n - 1)]
    chain = spring_network(m, springs, ground=[(0, 2e6)])
    K0, M0 = chain.K, chain.M
    e = ((1 + split) ** 2 - 1) / 2
    K = np.block([[K0 * (1 + e), -e * K0], [-e * K0, K0 * (1 + e)]])
    M = sla.block_diag(M0, M0)
    labels = [f"L.x{k + 1}" for k in range(n)] + [f"R.x{k + 1}" for k in range(n)]
    return LumpedModel(labels, M, K, modal_damping(M, K, zeta), name="twins")


def dense_network(n: int = 30, zeta: float = 0.01, seed: int = 7) -> LumpedModel:
    """A seeded random network with ``n`` DOFs (``n`` modes) and modal damping ``zeta``."""
    base = random_network(n, seed=seed)
    return LumpedModel(base.labels, base.M, base.K, modal_damping(base.M, base.K, zeta),
                       name="dense")


def true_poles(model: LumpedModel) -> np.ndarray:
    """Exact poles with ``Im > 0`` by ascending frequency (rad/s)."""
    lam = model.modes().eigenvalues
    lam = lam[lam.imag > 0]
    return lam[np.argsort(np.abs(lam))]
