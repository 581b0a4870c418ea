"""Exactness of the shared-design and root-finding fast paths of the modal fit (issue 11, speed).

* :func:`fbslab.modal.poles._poly_roots` (Aberth's iteration from the previous order's roots)
  against ``numpy.roots``, root by root within ``O(n eps kappa)``, and its fallback;
* :func:`fbslab.modal.lsfd._design` / :func:`fbslab.modal.lsfd._factor`: a kept design gives
  bit for bit what a recomputation gives; a factor derived from a superset design is an
  orthonormal factor of the subset's design to ``O(eps)`` and gives the significance of the
  direct factor to ``O(eps cond)``;
* :func:`fbslab.modal.fit.lsfd_condition` from the shared triangular factor against the SVD
  reference :func:`fbslab.modal.fit._lsfd_condition_svd`, and its fallback;
* :func:`fbslab.modal.evidence.evidence` on a factor kept by the LSFD against the Gram path;
* :func:`fbslab.modal.evidence.solo_evidence` (columns of the shared design) against the
  explicit projection.
"""

import importlib

import numpy as np
import pytest
from _solo_evidence_ref import projected_pairs, solo_tolerance

from fbslab.modal import lsfd as lsfd_mod
from fbslab.modal import poles as poles_mod
from fbslab.modal.evidence import evidence
from fbslab.models import random_network
from fbslab.virtual import RelativeRMSNoise, measure

EPS = np.finfo(float).eps
fitmod = importlib.import_module("fbslab.modal.fit")  # (fbslab.modal.fit is the function)


def _poles(rng, n, f_lo, f_hi):
    fn = rng.uniform(f_lo, f_hi, n)
    z = rng.uniform(0.002, 0.08, n)
    return 2 * np.pi * fn * (-z + 1j * np.sqrt(1 - z * z))


@pytest.fixture(autouse=True)
def _fresh_designs():
    with lsfd_mod.design_scope():  # designs are kept only within a scope (a fit)
        yield


def _lscf_systems(order=20, seed=3):
    net = random_network(8, seed=seed)
    fn = net.modes().natural_frequencies_hz
    df = 1.1 * fn.max() / 1500
    freq = df * np.arange(1, 1501)
    frf = measure(net, freq, net.labels, [net.labels[0]], noise=RelativeRMSNoise(0.01),
                  seed=2, quantity="receptance")
    H = frf.data.reshape(freq.size, -1)
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    systems: list = []
    out = poles_mod._lscf_all_orders(freq, df, Hw, order, systems)
    return freq, df, Hw, systems, out


def _kappa(c, z):
    """Relative condition number of each root z of sum c_k z^k (Wilkinson)."""
    dp = np.polyval(np.polyder(c[::-1]), z)
    return (np.abs(c)[None, :] * np.abs(z)[:, None] ** np.arange(c.size)).sum(1) \
        / np.abs(z * dp)


def test_aberth_roots_equal_numpy_roots_within_their_conditioning():
    """Each root within ``100 n eps kappa |z|`` of numpy.roots' (both are backward stable
    to O(n eps) relative in the coefficients: first-order perturbation bound)."""
    *_, systems, _ = _lscf_systems()
    prev, checked = None, 0
    for _D, a, _dt in systems:
        c = np.append(a, 1.0)
        n = a.size
        z0 = np.roots(c[::-1])
        if prev is not None:
            r0 = float(np.median(np.abs(prev)))
            z = poles_mod._poly_roots(c, np.concatenate([prev, r0 * np.exp([1.1j, -1.3j])]))
            assert z is not None, n
            kap = _kappa(c, z0)
            d = np.abs(z0[:, None] - z[None, :])
            j = d.argmin(axis=1)
            assert np.unique(j).size == n  # a bijection: no root missed or doubled
            assert np.all(d[np.arange(n), j] <= 100 * n * EPS * kap * np.abs(z0))
            # real roots stay real, complex ones come in conjugate pairs
            assert np.isclose(np.sort_complex(z).sum().imag, 0, atol=1e3 * n * EPS * np.abs(z).sum())
            checked += n
        prev = z0
    assert checked > 300


def test_aberth_gives_up_and_lscf_falls_back_to_numpy_roots(monkeypatch):
    *_, systems, _ = _lscf_systems(order=16)
    _D, a, _dt = systems[-1]
    c = np.append(a, 1.0)
    prev = np.roots(np.append(systems[-2][1], 1.0)[::-1])
    start = np.concatenate([prev, np.exp([1.1j, -1.3j])])
    monkeypatch.setattr(poles_mod, "ABERTH_MAXIT", 1)
    assert poles_mod._poly_roots(c, start) is None  # not converged in one iteration
    monkeypatch.setattr(poles_mod, "ABERTH_MAXIT", 40)
    assert poles_mod._poly_roots(c, start[:-1]) is None  # wrong number of starting values
    # a start with two equal values (no distinct approximations): refused, not returned
    c3 = np.poly([1.5, 2.0, 3.0])[::-1]
    assert poles_mod._poly_roots(c3, np.array([1.4, 1.4, 2.9], complex)) is None
    z = poles_mod._poly_roots(c3, np.array([1.4, 1.6, 2.9], complex))
    assert np.abs(np.sort(z.real) - [1.5, 2.0, 3.0]).max() <= 1e-12 and np.all(z.imag == 0)
    # the whole search with the iteration refused everywhere: numpy.roots, the same poles
    freq, df, Hw, _, ref = _lscf_systems(order=16)
    monkeypatch.setattr(poles_mod, "_poly_roots", lambda c, s: None)
    out = poles_mod._lscf_all_orders(freq, df, Hw, 16)
    for x, y in zip(ref, out):  # the same roots (nearest match), to far below the picker's
        d = np.abs(x[:, None] - y[None, :])  # tolerances (round-off amplified by kappa)
        assert np.unique(d.argmin(axis=1)).size == x.size
        assert np.all(d.min(axis=1) <= 1e-6 * np.abs(y).max())
    assert poles_mod.ABERTH_MIN_DEGREE <= 2 * 16


def _design_case(seed=5):
    rng = np.random.default_rng(seed)
    omega = 2 * np.pi * 0.05 * np.arange(1, 6001)
    lam = _poles(rng, 8, 10.0, 280.0)
    pseudo = 2 * np.pi * np.array([305.0, 330.0, 360.0]) * (-0.05 + 1j)
    G = lsfd_mod.basis(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2)
    H = G @ rng.standard_normal((G.shape[1], 5))
    H = H + 1e-3 * np.abs(H).mean() * (rng.standard_normal(H.shape)
                                       + 1j * rng.standard_normal(H.shape))
    return omega, lam, pseudo, H


def test_kept_design_is_bit_identical_and_keyed_by_its_model():
    omega, lam, pseudo, H = _design_case()
    a = lsfd_mod.lsfd(lam, omega, H, "accelerance", True, 2)
    lsfd_mod._kept().clear()
    b = lsfd_mod.lsfd(lam, omega, H, "accelerance", True, 2)
    c = lsfd_mod.lsfd(lam, omega, H, "accelerance", True, 2)  # from the kept design
    for x, y, z in zip(a, b, c):
        assert np.array_equal(x, y) and np.array_equal(y, z)
    assert lsfd_mod._design(lam, omega, "accelerance", True, 2) is lsfd_mod._design(lam.copy(), omega.copy(),
                                                                     "accelerance", True, 2)
    assert lsfd_mod._design(lam, omega, "accelerance", True, 1) is not \
        lsfd_mod._design(lam, omega, "accelerance", True, 2)
    assert lsfd_mod._design(lam, omega[:-1], "accelerance", True, 2) is not \
        lsfd_mod._design(lam, omega, "accelerance", True, 2)
    assert len(lsfd_mod._kept()) <= lsfd_mod.DESIGN_CACHE_SIZE


def test_factor_derived_from_a_superset_design():
    """Q R of the subset's scaled design to O(eps), Q orthonormal to O(eps), and the
    significance equal to the one from a direct factor to ``O(eps cond)``."""
    omega, lam, pseudo, H = _design_case()
    n = omega.size
    big = lsfd_mod._design(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2)
    lsfd_mod._factor(big)
    small = lsfd_mod._design(lam, omega, "accelerance", True, 2)
    Q, R = lsfd_mod._factor(small)
    assert small.Q is Q and Q.shape == (2 * n, small.P.shape[1])
    Ps = small.P / small.sc
    assert np.abs(Q @ R - Ps).max() <= 1e3 * EPS
    assert np.abs(Q.T @ Q - np.eye(Q.shape[1])).max() <= 1e3 * EPS
    # the direct factor: the same projector
    Q0 = np.linalg.qr(Ps)[0]
    cond = np.linalg.cond(Ps)
    Y = np.random.default_rng(1).standard_normal((2 * n, 3))
    assert np.abs(Q @ (Q.T @ Y) - Q0 @ (Q0.T @ Y)).max() <= 1e2 * EPS * cond * np.abs(Y).max()
    # the significance through the derived factor and through a direct one
    s_p = lsfd_mod.significance(lam, omega, H, "accelerance", True, 2, pseudo)
    s_d = lsfd_mod.significance(lam, omega, H, "accelerance", True, 2)
    lsfd_mod._kept().clear()
    s_0 = lsfd_mod.significance(lam, omega, H, "accelerance", True, 2)
    assert np.all(s_d > 0) and np.all(s_p > 0)
    assert np.abs(s_d - s_0).max() <= 1e2 * EPS * cond
    # not a subset (a pole missing from the superset): factored directly
    other = lsfd_mod._design(np.concatenate([lam[:3], [lam[3] * 1.001]]), omega, "accelerance", True, 2)
    assert lsfd_mod._columns_in(other, big) is None


def test_lsfd_condition_from_the_shared_factor_equals_the_svd_reference(monkeypatch):
    omega, lam, pseudo, H = _design_case()
    lsfd_mod.lsfd(np.concatenate([lam, pseudo]), omega, H, "accelerance", True, 2)  # keeps the factor
    c = fitmod.lsfd_condition(lam, pseudo, omega, "accelerance", True, 2)
    c0 = fitmod._lsfd_condition_svd(lam, pseudo, omega, "accelerance", True, 2)
    d = lsfd_mod._design(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2)
    cond_all = np.linalg.cond(d.P / d.sc)
    assert abs(c - c0) <= 1e2 * EPS * cond_all * c0
    # a residual block beyond RESIDUAL_COND_MAX: the SVD reference itself
    monkeypatch.setattr(fitmod, "RESIDUAL_COND_MAX", 1.0)
    assert fitmod.lsfd_condition(lam, pseudo, omega, "accelerance", True, 2) == c0
    # no residual terms at all
    monkeypatch.setattr(fitmod, "RESIDUAL_COND_MAX", 1e10)
    c1 = fitmod.lsfd_condition(lam, np.zeros(0, complex), omega, "accelerance", False, 0)
    c10 = fitmod._lsfd_condition_svd(lam, np.zeros(0, complex), omega, "accelerance", False, 0)
    assert abs(c1 - c10) <= 1e2 * EPS * c10 * c10


def test_evidence_on_the_kept_factor_equals_the_gram_path():
    ev = importlib.import_module("fbslab.modal.evidence")
    omega, lam, pseudo, H = _design_case()
    E0, s20 = evidence(lam, omega, H, "accelerance", True, 2, pseudo)  # Gram path
    assert lsfd_mod._design(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2).Q is None
    lsfd_mod.lsfd(np.concatenate([lam, pseudo]), omega, H, "accelerance", True, 2)
    E, s2 = ev.evidence(lam, omega, H, "accelerance", True, 2, pseudo)  # the LSFD's factor
    d = lsfd_mod._design(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2)
    cond = np.linalg.cond(d.P / d.sc)
    assert cond < ev.GRAM_COND_MAX  # the first call took the Gram path
    snr = np.linalg.norm(H) / np.sqrt(np.sum(s20) * omega.size)
    tol = 1e2 * EPS * cond * snr
    assert tol < 1e-6
    assert np.abs(E - E0).max() <= tol * np.abs(E0).max()
    assert np.abs(s2 - s20).max() <= tol * s20.max()


def test_solo_evidence_equals_the_explicit_projection():
    """:func:`fbslab.modal.evidence.solo_evidence` (columns of the shared design, dot
    products) against ``sum_c ||P_r y_c||^2 / sigma_c^2`` from a Householder QR of each
    pole's two columns after the residual terms are projected out: to ``1e2 eps cond`` of
    each pole's projected pair and of the residual-term block (both projections are made to
    that accuracy), plus the 1e-14 regularisation of the 2 x 2 Gram matrix."""
    from fbslab.modal.evidence import solo_evidence

    omega, lam, pseudo, H = _design_case()
    sigma2 = np.full(H.shape[1], 1e-6)
    E = solo_evidence(lam, omega, H, sigma2, "accelerance", True, 2)
    Qr, pairs, cond_r = projected_pairs(lam, omega)
    y = np.concatenate([H.real, H.imag])
    y = y - Qr @ (Qr.T @ y)
    for r, g in enumerate(pairs):
        Qg = np.linalg.qr(g)[0]
        ref = float(np.sum((Qg.T @ y) ** 2 / sigma2[None, :]))
        assert abs(E[r] - ref) <= solo_tolerance(g, cond_r) * ref


def test_designs_are_kept_only_within_a_scope_and_per_thread():
    """Outside a design_scope nothing is kept: data changed in place give fresh results (the
    kept coordinates recognise data by identity); a scope's designs are its thread's only."""
    import threading

    omega, lam, pseudo, H = _design_case()
    with lsfd_mod.design_scope():  # nested in the fixture's scope: the same designs
        assert lsfd_mod._design(lam, omega, "accelerance", True, 2) is \
            lsfd_mod._design(lam, omega, "accelerance", True, 2)
    seen = []
    t = threading.Thread(target=lambda: seen.append(lsfd_mod._kept()))
    t.start()
    t.join()
    assert seen == [None]
    # leave the fixture's scope for the rest of the test
    saved, lsfd_mod._SCOPE.designs = lsfd_mod._SCOPE.designs, None
    try:
        assert lsfd_mod._design(lam, omega, "accelerance", True, 2) is not \
            lsfd_mod._design(lam, omega, "accelerance", True, 2)
        Y = H.copy()
        s1 = lsfd_mod.significance(lam, omega, Y, "accelerance", True, 2)
        Y[:, 0] *= 0.5  # in place: the same array object
        s2 = lsfd_mod.significance(lam, omega, Y, "accelerance", True, 2)
        s0 = lsfd_mod.significance(lam, omega, Y.copy(), "accelerance", True, 2)
        assert np.array_equal(s2, s0) and not np.array_equal(s1, s2)
    finally:
        lsfd_mod._SCOPE.designs = saved


def _direct_cauchy(mu, s, Z):
    Et = np.subtract.outer(mu, s)
    np.reciprocal(Et, out=Et)
    return -(Et @ Z)


@pytest.mark.parametrize("uniform", [True, False])
def test_cauchy_sums_equal_the_direct_sums_within_the_summation_bound(uniform):
    """The block far-field expansion against the direct sums: within ``(L + terms) eps sum_k
    |Z_k| / |s_k - mu|`` (a dot product of L lines and the series' terms; the truncation is
    below eps of that by the choice of CAUCHY_TERMS), for poles from 1e-6 to 50 % damping,
    in band and beyond it, on a uniform and an uneven grid."""
    rng = np.random.default_rng(11)
    n = 9000
    f = np.linspace(1.0, 3000.0, n) if uniform else np.sort(rng.uniform(1.0, 3000.0, n))
    s = 2j * np.pi * f
    Z = rng.standard_normal((n, 5)) + 1j * rng.standard_normal((n, 5))
    fp = rng.uniform(0.0, 3600.0, 400)
    z = 10 ** rng.uniform(-6, np.log10(0.5), 400)
    mu = 2 * np.pi * fp * (-z + 1j * np.sqrt(1 - z * z))
    mu = np.concatenate([mu, np.conj(mu)])
    bound = np.abs(1.0 / np.subtract.outer(mu, s)) @ np.abs(Z)
    L = max(16, int(np.sqrt(lsfd_mod.CAUCHY_TERMS * n / 4.0)))
    for block in (None, 64, 1000):
        C = lsfd_mod.cauchy_sums(mu, s, Z, block)
        tol = ((block or L) + lsfd_mod.CAUCHY_TERMS) * EPS
        assert np.max(np.abs(C - _direct_cauchy(mu, s, Z)) / bound) <= tol
    # too few terms would not do (the test can fail): a 10-term series
    assert lsfd_mod.CAUCHY_RATIO ** 10 > 1e3 * L * EPS
    # few lines: the direct sums themselves
    assert np.array_equal(lsfd_mod.cauchy_sums(mu, s[:50], Z[:50]),
                          _direct_cauchy(mu, s[:50], Z[:50]))


def test_lsfd_normal_with_cauchy_sums_is_as_accurate_as_with_the_direct_products(monkeypatch):
    """The picker's per-order LSFD through the fast sums against the QR LSFD: no further from
    it than the same normal equations with the direct products (the normal equations' own
    error, here 5e-10, dominates: it is not ``eps cond^2`` of the scaled design, the complex
    Gram matrix being formed before the scaling), plus ``eps cond^2``."""
    omega, lam, pseudo, H = _design_case()
    sets = [lam[:4], lam, np.concatenate([lam, pseudo[:1]])]
    fast = lsfd_mod.lsfd_normal(sets, omega, H, "accelerance", True, 2)
    monkeypatch.setattr(lsfd_mod, "cauchy_sums", lambda mu, s, Z, block=None, blocks=None:
                        _direct_cauchy(mu, s, Z))
    direct = lsfd_mod.lsfd_normal(sets, omega, H, "accelerance", True, 2)
    for lam_k, f, d in zip(sets, fast, direct):
        q = lsfd_mod.lsfd(lam_k, omega, H, "accelerance", True, 2)
        tol = 1e2 * EPS * q[3] ** 2
        for x, y, z in zip(f[:3], d[:3], q[:3]):
            scale = np.abs(z).max()
            assert np.abs(x - z).max() <= 2 * np.abs(y - z).max() + tol * scale
        assert abs(f[3] - q[3]) <= 2 * abs(d[3] - q[3]) + tol * q[3]
