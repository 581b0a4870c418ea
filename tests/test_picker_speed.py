"""Exactness of the fast paths of the pole search and picker (issue 11, speed).

* :func:`fbslab.modal.lsfd.lsfd_normal` (the picker's per-order LSFD on closed-form normal
  equations) against the QR LSFD :func:`fbslab.modal.lsfd.lsfd`, to ``O(eps cond^2)``;
* its closed-form Gram block :func:`fbslab.modal.lsfd._pole_gram` against the explicit sums;
* :func:`fbslab.modal.fit.prominent_peaks` against ``scipy.signal.find_peaks`` (identical);
* the picker with the fast per-order LSFD against the picker with the QR LSFD (same
  decisions);
* :func:`fbslab.modal.evidence.drop_unevident` against the backward elimination without its
  shortcut;
* the single-reference LSCF computed for all orders from one factorisation
  (:func:`fbslab.modal.poles.lscf_poles`, ``engine="fbslab"``) against sdypy-EMA's
  ``get_poles`` (``engine="sdypy"``), root by root within the first-order bound from the
  conditioning of the reduced normal equations and of each root.
"""

import importlib

import numpy as np
import pytest
from scipy.signal import find_peaks

from fbslab.frf import QUANTITIES
from fbslab.modal.evidence import drop_unevident, evidence, evidence_threshold, solo_evidence
from fbslab.modal.fit import prominent_peaks
from fbslab.modal.lsfd import NORMAL_COND_MAX, _pole_gram, lsfd, lsfd_normal
from fbslab.modal.poles import _lscf_all_orders, lscf_poles
from fbslab.models import random_network, spring_network
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

EPS = np.finfo(float).eps


def _poles(rng, n, f_lo, f_hi):
    fn = rng.uniform(f_lo, f_hi, n)
    z = rng.uniform(0.002, 0.08, n)
    return 2 * np.pi * fn * (-z + 1j * np.sqrt(1 - z * z))


@pytest.mark.parametrize("quantity", list(QUANTITIES))
def test_pole_gram_equals_the_explicit_sums(quantity):
    rng = np.random.default_rng(3)
    omega = 2 * np.pi * 0.5 * np.arange(1, 2001)
    s = 1j * omega
    lam = _poles(rng, 6, 20.0, 900.0)
    mu = np.concatenate([lam, np.conj(lam)])
    p = QUANTITIES[quantity]
    F = s[:, None] ** p / (s[:, None] - mu[None, :])
    exact = np.conj(F).T @ F
    sig = np.sum(1.0 / (s[:, None] - mu[None, :]), axis=0)
    psum = np.array([np.sum(s ** j) for j in range(2 * p)])
    G = _pole_gram(mu, s, p, sig, psum)
    # summation error of n_f terms, relative to the largest entry of each row
    scale = np.abs(exact).max(axis=1, keepdims=True)
    assert np.abs(G - exact).max() / scale.min() < 1e3 * EPS * omega.size ** 0.5
    np.testing.assert_allclose(G, np.conj(G).T, rtol=0, atol=1e-12 * scale.max())


@pytest.mark.parametrize("quantity", list(QUANTITIES))
@pytest.mark.parametrize("lower,n_upper", [(True, 1), (False, 0), (True, 3), (False, 2)])
def test_lsfd_normal_equals_qr_lsfd_to_its_conditioning(quantity, lower, n_upper):
    rng = np.random.default_rng(11)
    omega = 2 * np.pi * 0.25 * np.arange(4, 4001)
    lam = _poles(rng, 8, 30.0, 950.0)
    # data: the model itself with random residues, plus noise
    H = (rng.standard_normal((omega.size, 5)) + 1j * rng.standard_normal((omega.size, 5)))
    R, LR, UR, cond = lsfd(lam, omega, H, quantity, lower, n_upper)
    R2, LR2, UR2, cond2 = lsfd_normal(lam, omega, H, quantity, lower, n_upper)
    assert cond < NORMAL_COND_MAX
    np.testing.assert_allclose(cond2, cond, rtol=1e-6)
    tol = 1e2 * EPS * cond**2  # normal equations: relative error O(eps cond^2)
    ref = max(np.abs(x).max(initial=0.0) for x in (R, LR, UR))
    for x, y in ((R2, R), (LR2, LR), (UR2, UR)):
        assert np.abs(x - y).max(initial=0.0) <= tol * ref
    # the same fit with one line less differs by far more: the test can fail
    R3 = lsfd(lam, omega[:-1], H[:-1], quantity, lower, n_upper)[0]
    assert np.abs(R3 - R).max() > 1e3 * tol * ref


def test_lsfd_normal_several_sets_and_the_qr_fallback():
    rng = np.random.default_rng(5)
    omega = 2 * np.pi * np.arange(1, 3001, dtype=float)
    H = rng.standard_normal((omega.size, 4)) + 1j * rng.standard_normal((omega.size, 4))
    a, b = _poles(rng, 5, 50, 2500), _poles(rng, 3, 50, 2500)
    # two poles 1e-9 apart: a nearly singular design, handed to the QR LSFD as is
    bad = np.array([a[0], a[0] * (1 + 1e-9)])
    out = lsfd_normal([a, b, bad], omega, H, "accelerance", True, 1)
    for lam, res in zip([a, b], out[:2]):
        # the sets' Cauchy sums are evaluated together (fbslab.modal.lsfd.CAUCHY_CHUNK points
        # per call): each point's sums to the order of BLAS's sums, O(eps) relative, which
        # the normal equations amplify by their condition number cond^2
        single = lsfd_normal(lam, omega, H, "accelerance", True, 1)
        tol = 1e2 * EPS * single[3] ** 2
        ref = max(np.abs(y).max(initial=0.0) for y in single[:3])
        for x, y in zip(res[:3], single[:3]):
            assert np.abs(x - y).max(initial=0.0) <= tol * ref
    assert out[2][3] >= NORMAL_COND_MAX
    for x, y in zip(out[2], lsfd(bad, omega, H, "accelerance", True, 1)):
        np.testing.assert_array_equal(x, y)


def test_prominent_peaks_are_scipys():
    rng = np.random.default_rng(0)
    for trial in range(600):
        n = int(rng.integers(1, 80))
        kind = trial % 3
        if kind == 0:  # plateaus
            x = rng.integers(0, 4, n).astype(float)
        elif kind == 1:
            x = np.cumsum(rng.standard_normal(n))
        else:
            x = rng.standard_normal(n)
        h = float(rng.choice([0.0, 0.5, 1.0, 3.0]))
        np.testing.assert_array_equal(prominent_peaks(x, h), find_peaks(x, prominence=h)[0])
    x = np.cumsum(rng.standard_normal(20000)) + 3 * rng.standard_normal(20000)
    p = prominent_peaks(x, 3.0)
    assert p.size > 100
    np.testing.assert_array_equal(p, find_peaks(x, prominence=3.0)[0])


def _chain():
    return spring_network([1.0, 1.2, 0.9, 1.1], [(0, 1, 3e6), (1, 2, 2e6), (2, 3, 2.5e6)],
                          ground=[(0, 1e6)], damping_ratio=0.01)


def test_picker_decisions_with_the_fast_lsfd_equal_those_with_the_qr_lsfd(monkeypatch):
    picker = importlib.import_module("fbslab.modal.picker")
    fit_module = importlib.import_module("fbslab.modal.fit")
    m = _chain()
    f = frequency_grid(1.0, 600.0, 0.5)
    frf = measure(m, f, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.01), seed=2)
    calls = []
    fast = picker.lsfd_normal

    def spy(sets, *a):
        calls.append(len(sets))
        return fast(sets, *a)

    monkeypatch.setattr(picker, "lsfd_normal", spy)
    mm = fit_module.fit(frf)
    assert calls and calls[0] > 5  # one LSFD per model order went through the fast path
    monkeypatch.setattr(picker, "lsfd_normal",
                        lambda sets, *a: [lsfd(p, *a) for p in sets])
    ref = fit_module.fit(frf)
    a, b = mm.stabilisation, ref.stabilisation
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.cluster, b.cluster)
    assert a.picked == b.picked and a.residual == b.residual
    ok = np.isfinite(b.mac)
    np.testing.assert_array_equal(np.isfinite(a.mac), ok)
    assert np.abs(a.mac[ok] - b.mac[ok]).max() < 1e-9
    np.testing.assert_allclose(mm.poles, ref.poles, rtol=1e-9)


@pytest.mark.parametrize("n_noise", [0, 2])
def test_drop_unevident_equals_plain_backward_elimination(n_noise):
    m = _chain()
    f = frequency_grid(1.0, 600.0, 0.5)
    frf = measure(m, f, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.02), seed=4)
    lam_true = m.modes().eigenvalues
    lam_true = lam_true[lam_true.imag > 0]
    # the modes and noise poles (none: every round of the elimination keeps them all, the
    # shortcut's case)
    noise = 2 * np.pi * np.array([150.0, 420.0])[:n_noise] * (-0.02 + 1j)
    lam = np.concatenate([lam_true, noise])
    H = frf.data.reshape(f.size, -1)
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    omega = 2 * np.pi * f
    keep, E, thr = drop_unevident(lam, omega, Hw, "receptance", True, 1)
    # plain elimination, every round computed
    thr0 = evidence_threshold(omega.size, Hw.shape[1])
    _, s2 = evidence(lam, omega, Hw, "receptance", True, 1)
    E0 = solo_evidence(lam, omega, Hw, s2, "receptance", True, 1)
    k0 = E0 >= thr0
    while k0.any():
        idx = np.flatnonzero(k0)
        e, _ = evidence(lam[idx], omega, Hw, "receptance", True, 1)
        E0[idx] = e
        if e.min() >= thr0:
            break
        k0[idx[np.argmin(e)]] = False
    assert thr == thr0
    np.testing.assert_array_equal(keep, k0)
    np.testing.assert_array_equal(E, E0)
    assert keep[:lam_true.size].all() and not keep[lam_true.size:].any()


def test_evidence_from_the_gram_matrix_equals_the_orthonormal_factor(monkeypatch):
    """The well-conditioned path of :func:`fbslab.modal.evidence.evidence` (Cholesky of the
    Gram matrix + one step of iterative refinement) against Householder QR: equal to the
    accuracy the data allow, ``eps cond(P) ||y|| / ||e||`` (high SNR: a small residual)."""
    ev = importlib.import_module("fbslab.modal.evidence")
    from fbslab.modal.lsfd import basis

    rng = np.random.default_rng(7)
    omega = 2 * np.pi * 0.05 * np.arange(1, 6001)
    lam = _poles(rng, 8, 10.0, 280.0)
    fixed = 2 * np.pi * np.array([310.0, 350.0]) * (-0.05 + 1j)
    G = basis(np.concatenate([lam, fixed]), omega, "accelerance", True, 1)
    H = G @ rng.standard_normal((G.shape[1], 6))
    H = H + 1e-3 * np.abs(H).mean() * (rng.standard_normal(H.shape)
                                       + 1j * rng.standard_normal(H.shape))

    def no_qr(P):
        raise AssertionError("the Gram path was expected")

    with monkeypatch.context() as mp:
        mp.setattr(ev, "orthonormal_factor", no_qr)
        E, s2 = ev.evidence(lam, omega, H, "accelerance", True, 1, fixed)
    monkeypatch.setattr(ev, "orthonormal_factor", lambda P: (*np.linalg.qr(P), "householder"))
    monkeypatch.setattr(ev, "GRAM_COND_MAX", 0.0)
    E0, s20 = ev.evidence(lam, omega, H, "accelerance", True, 1, fixed)
    P = np.concatenate([G.real, G.imag])
    cond = np.linalg.cond(P / np.linalg.norm(P, axis=0))
    snr = np.linalg.norm(H) / np.sqrt(np.sum(s20) * omega.size)
    tol = 1e2 * EPS * cond * snr
    assert tol < 1e-6
    assert np.abs(E - E0).max() <= tol * np.abs(E0).max()
    assert np.abs(s2 - s20).max() <= tol * s20.max()


@pytest.mark.parametrize("zoom", [False, True])
def test_lscf_all_orders_equals_sdypy_get_poles(zoom):
    """Same estimator, other arithmetic: per order the two root sets agree within the
    first-order bound ``j eps cond(D_j) kappa(z) / |log z|`` (relative, in s), with ``D_j``
    the reduced normal matrix (both engines form it with rounding ``O(j eps)`` relative),
    ``kappa(z) = sum_k |a_k| |z|^k / |z p'(z)|`` the relative condition number of the root
    (Wilkinson) and ``1 / |log z|`` from ``s = -log(z) / dt``; times 100 for the constants
    of the bound."""
    net = random_network(6, seed=3)
    fn = net.modes().natural_frequencies_hz
    df = 1.1 * fn.max() / 1500
    freq = df * np.arange(1 if not zoom else 300, 1501)
    frf = measure(net, freq, net.labels, [net.labels[0]], noise=RelativeRMSNoise(0.01),
                  seed=2, quantity="receptance")
    H = frf.data.reshape(freq.size, -1)
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    order = 16
    a = lscf_poles(freq, Hw, order, engine="sdypy", zoom=zoom)
    b = lscf_poles(freq, Hw, order, zoom=zoom)
    assert np.array_equal(a.order, b.order)
    # the bound: the reduced systems of the fbslab engine on the same shifted lines
    systems: list = []
    k0 = int(round(freq[0] / df)) - max(1, int(round(0.05 * freq.size))) if zoom else 0
    _lscf_all_orders(freq - max(k0, 0) * df, df, Hw, order, systems)
    checked = 0
    for n, (D, coef, _dt) in enumerate(systems, start=1):
        j = coef.size
        c = np.append(coef, 1.0)
        z = np.roots(c[::-1])
        dp = np.polyval(np.polyder(c[::-1]), z)
        kappa = (np.abs(c)[None, :] * np.abs(z)[:, None] ** np.arange(j + 1)).sum(1) \
            / np.abs(z * dp)
        bound = 100 * j * EPS * np.linalg.cond(D[:j, :j]) * kappa / np.abs(np.log(z))
        pa, pb = a.pole[a.order == n], b.pole[b.order == n]
        # the roots of the physical half, matched to the nearest; bound of the nearest root
        for p in pa:
            k = int(np.argmin(np.abs(pb - p)))
            # the root of this engine's polynomial closest to the pole (z = exp(-p dt))
            zk = np.exp(-(pb[k] - 2j * np.pi * max(k0, 0) * df) * _dt)
            i = int(np.argmin(np.abs(z - zk)))
            assert abs(pb[k] - p) / abs(p) <= bound[i], (n, p, pb[k], bound[i])
            checked += 1
    assert checked > 50


def test_lscf_engine_is_checked():
    freq = np.arange(1, 200) * 1.0
    with pytest.raises(Exception, match="engine"):
        lscf_poles(freq, np.ones((freq.size, 1), complex), 4, engine="numpy")
