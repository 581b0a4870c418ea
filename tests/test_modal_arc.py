"""Bilinear-map pLSCF on orthogonal bases (fbslab.modal.arc) against exact lumped-model poles."""

import numpy as np
import pytest

from fbslab.errors import FitError
from fbslab.modal._cases import dense_network, true_poles, twin_chains
from fbslab.modal.arc import ArcPoles, arc_poles, arnoldi_basis
from fbslab.modal.plscf import PLSCFPoles, plscf_poles
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def heavy():
    """The 10 %-damped case of benchmarks/modal_fit.py: top modes at 0.87 and 0.91 of the
    last line (149.47 and 156.97 Hz, last line 172.67 Hz), two references."""
    m = dense_network(10, 0.10, seed=5)
    lam = true_poles(m)
    fmax = 1.1 * np.abs(lam).max() / (2 * np.pi)
    freq = (fmax / 4000) * np.arange(1, 4001)
    return m, lam, freq, [m.labels[0], m.labels[5]]


def test_arnoldi_basis_is_orthonormal_and_obeys_its_recurrence():
    """Q^T Q = I under Re(x^H y), and z Q[:, :n+1] = Q[:, :n+2] H (the polynomial recurrence),
    on a weighted half arc where the monomials are hopeless (condition > 1e12)."""
    rng = np.random.default_rng(1)
    n_f, n = 600, 40
    z = np.exp(1j * np.linspace(0.05, 0.5 * np.pi, n_f))
    w = 0.1 + rng.random(n_f)
    Q, Hh = arnoldi_basis(z, n, w)
    Q2, _ = arnoldi_basis(z, n + 1, w)
    # CGS2 keeps orthogonality to O(eps) per column (Giraud, Langou, Rozloznik, "The loss of
    # orthogonality in the Gram-Schmidt process", Comput. Math. Appl. 50, 2005): a few eps
    # times the number of columns
    G = (Q.conj().T @ Q).real
    assert np.abs(G - np.eye(n + 1)).max() < 10 * (n + 1) * EPS
    # the recurrence: |z| = 1 and |Q| <= 1, so its residual is round-off of the sums
    R = z[:, None] * Q - Q2 @ Hh
    assert np.abs(R).max() < 10 * (n + 2) * EPS
    assert np.all(np.abs(np.diag(Hh, -1)) > 0)
    # the monomials on the same arc, for contrast: this is what the orthogonal basis avoids
    V = np.sqrt(w)[:, None] * z[:, None] ** np.arange(n + 1)[None, :]
    assert np.linalg.cond(np.concatenate([V.real, V.imag])) > 1e12


def test_noise_free_exact_order_gives_the_exact_poles(heavy):
    """A lumped model with 10 modes seen by 2 references is a right fraction of matrix order
    10: at that order the linearised problem has zero residual and the poles are exact up to
    round-off amplified by the reduced normal matrix, |dlambda|/|lambda| <~ eps cond(M_aa)
    (0.2 eps cond measured); the bilinear map is exact, so nothing but round-off remains."""
    m, lam, freq, ins = heavy
    frf = measure(m, freq, m.labels, ins)
    P = arc_poles(freq, frf.data, 14)
    assert isinstance(P, ArcPoles) and isinstance(P, PLSCFPoles)
    assert P.basis_condition < 1 + 1e3 * EPS
    n0 = 10
    tol = 10 * EPS * P.normal_condition[n0 - 1]
    assert tol < 1e-6  # a meaningful test: the condition of this case is ~1e8
    sel = P.order == n0
    assert sel.sum() == lam.size  # 20 roots, 10 in the upper half plane
    for lr in lam:
        assert np.min(np.abs(P.pole[sel] - lr)) < tol * abs(lr)
    # above the exact order the extra roots cancel against numerator zeros; the true poles are
    # roots of every solution and stay at least as accurate
    for n in (12, 14):
        sel = P.order == n
        for lr in lam:
            assert np.min(np.abs(P.pole[sel] - lr)) < tol * abs(lr)


def test_noise_free_participation_vectors_are_the_shapes_at_the_references():
    """Twin chains, pairs 0.5 % apart: the participation vectors are the shapes at the two
    inputs, (1, 1)/sqrt 2 and (1, -1)/sqrt 2; at the exact order 6 to round-off."""
    tw = twin_chains(3, split=0.005, zeta=0.005)
    freq = frequency_grid(1.0, 600.0, 0.25)
    frf = measure(tw, freq, tw.labels, ["L.x1", "R.x1"])
    P = arc_poles(freq, frf.data, 8)
    lam = true_poles(tw)
    sel = P.order == 6
    tol = 10 * EPS * P.normal_condition[5]
    md = tw.modes()
    for lr in lam:
        j = np.argmin(np.abs(P.pole[sel] - lr))
        assert abs(P.pole[sel][j] - lr) < tol * abs(lr)
        psi = md.right[tw.index(["L.x1", "R.x1"]), np.argmin(np.abs(md.eigenvalues - lr))]
        li = P.participation[sel][j]
        mac = abs(np.vdot(psi, li)) ** 2 / (np.vdot(psi, psi).real * np.vdot(li, li).real)
        # the eigenvector of an eigenvalue at distance d from the others is accurate to about
        # tol |lambda| / d (Wilkinson); d = 0.5 % of |lambda| here
        assert 1 - mac < (tol / 0.005) ** 2 + 1e3 * EPS


def test_noise_free_band_far_from_zero_needs_no_zoom():
    """300-330 Hz of the twin chains (modes outside the band too): no zoom, the in-band pair at
    315/316 Hz converges with the order (out-of-band modes are not in the model, so the data
    are not an exact fraction of any low order)."""
    tw = twin_chains(3, split=0.005, zeta=0.005)
    lam = true_poles(tw)
    lam = lam[(np.abs(lam) > 2 * np.pi * 300) & (np.abs(lam) < 2 * np.pi * 330)]
    f = frequency_grid(300.0, 330.0, 0.25)
    frf = measure(tw, f, tw.labels, ["L.x1", "R.x1"])
    P = arc_poles(f, frf.data, 12)
    errs = [max(np.min(np.abs(P.pole[P.order == n] - lr)) / abs(lr) for lr in lam)
            for n in (4, 8, 12)]
    assert errs[-1] < 1e-6 and errs[-1] < errs[0]


def test_one_reference_exact_order(heavy):
    """One reference: scalar denominator of degree 20; exact up to eps cond(M_aa)."""
    m, lam, freq, ins = heavy
    frf = measure(m, freq, m.labels, ins[:1])
    P = arc_poles(freq, frf.data, 20)
    sel = P.order == 20
    tol = 10 * EPS * P.normal_condition[19]
    for lr in lam:
        assert np.min(np.abs(P.pole[sel] - lr)) < tol * abs(lr)


def test_heavily_damped_pair_at_the_band_edge_gets_a_stable_pole(heavy):
    """1 % noise, seed 3. The z-domain pLSCF turns the FRF real at the edge with an unstable pole
    and has no heavily damped pole near the top pair that is stable from one order
    to the next; the bilinear estimator has one (the pair 149.47/156.97 Hz as one pole: they
    are 0.48 half-widths apart) at nearly every order (19 of 20 measured, seeds 3-6: 18-19;
    the pLSCF 2-4)."""
    m, lam, freq, ins = heavy
    frf = measure(m, freq, m.labels, ins, noise=RelativeRMSNoise(0.01), seed=3)
    H = frf.data / np.sqrt(np.mean(np.abs(frf.data) ** 2, axis=(0, 2)))[None, :, None]

    def stable_pair_pole(P, n):
        """A pole of order n at 145-160 Hz, damping 6-14 %, within 1 % in frequency and 10 % in
        damping of the nearest pole of order n - 1 (the picker's frequency tolerance)."""
        a, b = P.order == n, P.order == n - 1
        f, z = P.frequency_hz[a], P.damping[a]
        fp, zp = P.frequency_hz[b], P.damping[b]
        for fi, zi in zip(f, z):
            if 145 < fi < 160 and 0.06 < zi < 0.14:
                j = np.argmin(np.abs(np.log(fp / fi)))
                if abs(fp[j] / fi - 1) < 0.01 and abs(zp[j] / zi - 1) < 0.1:
                    return True
        return False

    def edge_turn(P):
        """Orders 15-30 with an unstable pole within 1 % of the last line."""
        hit = (np.abs(P.frequency_hz / freq[-1] - 1) < 0.01) & (P.damping < 0) & (P.order >= 15)
        return np.unique(P.order[hit]).size

    Z = plscf_poles(freq, H, 30)
    A = arc_poles(freq, H, 30)
    assert edge_turn(Z) == 16  # the pLSCF turns the FRF real at z = -1 at every order
    assert edge_turn(A) == 0
    assert sum(stable_pair_pole(A, n) for n in range(11, 31)) >= 15
    assert sum(stable_pair_pole(Z, n) for n in range(11, 31)) <= 5


def test_variants_agree_on_noise_free_data(heavy):
    """The plain s-domain variant spans the same rational models: same poles at order 12."""
    m, lam, freq, ins = heavy
    frf = measure(m, freq, m.labels, ins)
    for dom in ("s", "bilinear"):
        P = arc_poles(freq, frf.data, 12, domain=dom)
        sel = P.order == 12
        tol = 10 * EPS * max(P.normal_condition[9], 1.0)  # exact order 10's conditioning
        for lr in lam:
            assert np.min(np.abs(P.pole[sel] - lr)) < tol * abs(lr)


def test_refuses_bad_input():
    freq = frequency_grid(1.0, 100.0, 1.0)
    with pytest.raises(FitError, match="shape"):
        arc_poles(freq, np.zeros((freq.size, 2)), 4)
    with pytest.raises(FitError, match="cannot fit order"):
        arc_poles(freq[:5], np.ones((5, 1, 1)), 4)
    with pytest.raises(FitError, match="domain"):
        arc_poles(freq, np.ones((freq.size, 1, 1)), 4, domain="w")
    with pytest.raises(FitError, match="nyquist"):
        arc_poles(freq, np.ones((freq.size, 1, 1)), 4, nyquist=1.0)
    with pytest.raises(FitError, match="max_order"):
        arc_poles(freq, np.ones((freq.size, 1, 1)), 0)
    H = np.ones((freq.size, 1, 1), complex)
    H[3] = np.nan
    with pytest.raises(FitError, match="non-finite"):
        arc_poles(freq, H, 4)
    with pytest.raises(FitError, match="uniformly"):
        arc_poles(np.array([1.0, 2.0, 4.0, 5.0, 6.0, 7.0]), np.ones((6, 1, 1)), 1)


@pytest.mark.slow  # 2-5 s (one fit of 10 x 2 x 4000 lines)
def test_fit_with_the_arc_estimator_on_the_heavily_damped_case(heavy):
    """``fit(..., estimator="arc")`` on the acceptance case (1 % noise, seed 3): the picker
    consumes the arc poles; the eight modes below 120 Hz within 0.5 % in frequency and 15 % in
    damping, every reported mode a distinct true mode (none spurious), and near the upper edge
    the 156.97 Hz mode within 0.5 % / 15 % (found since the edge pseudo-pole test compares the
    models at their own optima) and nothing else (149.47 Hz, 0.48 half-widths below it, is not
    identifiable at this noise, tests/test_modal_edge.py: it must not be reported wrong)."""
    import warnings

    from fbslab.modal import fit

    m, lam, freq, ins = heavy
    frf = measure(m, freq, m.labels, ins, noise=RelativeRMSNoise(0.01), seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf, estimator="arc")
    assert "bilinear" in mm.info.estimator
    md = m.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    k = np.array([np.argmin(np.abs(fn - f)) for f in mm.frequencies_hz])
    assert np.unique(k).size == k.size
    assert np.all(np.abs(mm.frequencies_hz / fn[k] - 1) < 5e-3)
    assert np.all(np.abs(mm.damping_ratios / zt[k] - 1) < 0.15)
    assert set(range(8)) <= set(k.tolist())  # the eight modes below 120 Hz
    assert set(k.tolist()) == set(range(8)) | {9}  # 156.97 Hz, never 149.47 Hz (index 8)
