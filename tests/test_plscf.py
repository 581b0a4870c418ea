"""Poly-reference LSCF (fbslab.modal.plscf) against brute force and exact lumped-model poles."""

import numpy as np
import pytest

from fbslab.errors import FitError
from fbslab.modal._cases import true_poles, twin_chains
from fbslab.modal.plscf import _reduced_matrices, plscf_poles
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

FREQ = frequency_grid(1.0, 600.0, 0.25)


def _brute_force_reduced(z, H, n):
    """Reduced normal matrix of order n from the explicit Jacobian (Peeters 2004, eq. 5-7)."""
    n_f, n_o, n_i = H.shape
    X = z[:, None] ** np.arange(n + 1)[None, :]
    R = (X.conj().T @ X).real
    M = np.zeros(((n + 1) * n_i, (n + 1) * n_i))
    for o in range(n_o):  # brute force: one output at a time
        Y = -(X[:, :, None] * H[:, o, None, :]).reshape(n_f, (n + 1) * n_i)
        S = (X.conj().T @ Y).real
        T = (Y.conj().T @ Y).real
        M += T - S.T @ np.linalg.solve(R, S)
    return M


def test_reduced_normal_equations_of_every_order_equal_brute_force():
    rng = np.random.default_rng(3)
    n_f, n_o, n_i, n_max = 40, 3, 2, 5
    z = np.exp(1j * np.linspace(0.1, 3.0, n_f))
    H = rng.standard_normal((n_f, n_o, n_i)) + 1j * rng.standard_normal((n_f, n_o, n_i))
    T, Kc = _reduced_matrices(z, H, n_max)
    for n in range(1, n_max + 1):
        m = (n + 1) * n_i
        ref = _brute_force_reduced(z, H, n)
        got = T[:m, :m] - Kc[n][:m, :m]
        # both are sums of O(n_f n_o) terms of size |H|^2: round-off ~ eps * n_f * scale
        scale = np.abs(ref).max()
        assert np.abs(got - ref).max() < 1e3 * np.finfo(float).eps * n_f * scale


@pytest.fixture(scope="module")
def twins():
    return twin_chains(3, split=0.005, zeta=0.005)


def test_noise_free_close_pairs_and_participation_vectors(twins):
    """Two references that see each 0.5 %-spaced pair differently: the pLSCF poles of order 20
    are the exact poles to 1e-7, and the participation vectors are the shapes at the inputs,
    (1, 1)/sqrt 2 for the symmetric and (1, -1)/sqrt 2 for the antisymmetric modes.

    The real-coefficient z-domain model only approximates the continuous-time FRF (the poles
    converge with the order, 1e-5 at order 6, 1e-8 at order 20; the output-error refinement
    of ``fit`` takes them to round-off): 1e-7 is that convergence, not round-off."""
    lam = true_poles(twins)
    frf = measure(twins, FREQ, twins.labels, ["L.x1", "R.x1"])
    P = plscf_poles(FREQ, frf.data, 20)
    sel = P.order == 20
    shapes = twins.modes().right
    ev = twins.modes().eigenvalues
    for lr in lam:
        j = np.argmin(np.abs(P.pole[sel] - lr))
        assert abs(P.pole[sel][j] - lr) < 1e-7 * abs(lr)
        psi = shapes[twins.index(["L.x1", "R.x1"]), np.argmin(np.abs(ev - lr))]
        li = P.participation[sel][j]
        mac = abs(np.vdot(psi, li)) ** 2 / (np.vdot(psi, psi).real * np.vdot(li, li).real)
        assert mac > 1 - 1e-7


def test_one_percent_noise_close_pairs(twins):
    lam = true_poles(twins)
    frf = measure(twins, FREQ, twins.labels, ["L.x1", "R.x1"], noise=RelativeRMSNoise(0.01),
                  seed=4)
    P = plscf_poles(FREQ, frf.data, 20)
    sel = P.order == 20
    err = [np.min(np.abs(P.pole[sel] - lr)) / abs(lr) for lr in lam]
    # the pair spacing is 5e-3: every pole is resolved to far better than that
    assert max(err) < 2e-4


def test_zoomed_band_far_from_zero(twins):
    """A band far from 0 Hz (300-330 Hz) is shifted down; the pair at 315/316 Hz is exact."""
    lam = true_poles(twins)
    lam = lam[(np.abs(lam) > 2 * np.pi * 300) & (np.abs(lam) < 2 * np.pi * 330)]
    f = frequency_grid(300.0, 330.0, 0.25)
    frf = measure(twins, f, twins.labels, ["L.x1", "R.x1"])
    P = plscf_poles(f, frf.data, 12)
    sel = P.order == 12
    for lr in lam:
        assert np.min(np.abs(P.pole[sel] - lr)) < 1e-6 * abs(lr)


def test_refuses_bad_shapes():
    with pytest.raises(FitError):
        plscf_poles(FREQ, np.zeros((FREQ.size, 2)), 4)
    with pytest.raises(FitError):
        plscf_poles(FREQ[:5], np.ones((5, 1, 1)), 4)
