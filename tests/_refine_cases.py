"""Shared cases of the pole-refinement tests (``test_refine_speed``, ``test_refine_held``):
800 lines from 20 to 420 Hz, poles from frequencies and damping ratios, and column-scaled
data drawn from the LSFD basis of given poles with complex Gaussian noise."""

from __future__ import annotations

import numpy as np

from fbslab.modal.lsfd import basis

EPS = np.finfo(float).eps
OMEGA = 2 * np.pi * np.arange(20.0, 420.0, 0.5)  # 800 lines
SCALE = float(OMEGA.max())


def _poles(fn, zeta):
    wn = 2 * np.pi * np.asarray(fn, float)
    z = np.asarray(zeta, float)
    return wn * (-z + 1j * np.sqrt(1 - z**2))


def _data(lam, n_cols, seed, level=0.01):
    """Random residues and residual terms of the poles ``lam`` over ``OMEGA`` (receptance,
    lower residual and one upper term), columns scaled to unit RMS, plus complex noise of
    ``level`` RMS per entry."""
    rng = np.random.default_rng(seed)
    G = basis(lam, OMEGA, "receptance", True, 1)
    H = G @ rng.standard_normal((G.shape[1], n_cols))
    H /= np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    noise = rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)
    return H + level / np.sqrt(2) * noise
