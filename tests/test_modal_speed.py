"""Exactness of the fast paths of the pole refinement and of the significance test (issue 11,
speed): each against a plain reference (Householder QR of the whole design, explicit
refits), with tolerances from the conditioning of the problem."""

from __future__ import annotations

import numpy as np
import pytest

from fbslab.modal import lsfd
from fbslab.modal.lsfd import (
    REORTH_DROP,
    _downdated_significance,
    _FixedSplit,
    _free_design,
    _refitted_significance,
    basis,
    normal_equations,
)
from fbslab.modal.varpro import orthonormal_factor

EPS = np.finfo(float).eps
OMEGA = 2 * np.pi * np.arange(20.0, 420.0, 0.5)  # 800 lines
SCALE = float(OMEGA.max())


def _poles(fn, zeta):
    wn = 2 * np.pi * np.asarray(fn, float)
    return wn * (-np.asarray(zeta) + 1j * np.sqrt(1 - np.asarray(zeta) ** 2))


def _data(lam, n_cols, seed, quantity="receptance", level=0.01):
    rng = np.random.default_rng(seed)
    G = basis(lam, OMEGA, quantity, True, 1)
    C = rng.standard_normal((G.shape[1], n_cols))
    H = G @ C
    H /= np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    noise = rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)
    return H + level / np.sqrt(2) * noise


def _stacked_scaled(G):
    P = np.concatenate([G.real, G.imag], axis=0)
    s = np.linalg.norm(P, axis=0)
    return P / s, s


@pytest.mark.parametrize("quantity", ["receptance", "mobility", "accelerance"])
def test_free_design_equals_the_basis(quantity):
    lam = _poles([60.0, 200.0, 201.0], [0.01, 0.02, 0.2])
    X, s = _free_design(lam, OMEGA, quantity)
    P, s_ref = _stacked_scaled(basis(lam, OMEGA, quantity, False, 0))
    assert X.flags.f_contiguous
    # the same complex products, written in another order: a few ulps
    np.testing.assert_allclose(s, s_ref, rtol=16 * EPS)
    np.testing.assert_allclose(X, P, rtol=0, atol=16 * EPS)


def _reference_split(lam_free, fixed, Yw, quantity, lower, n_upper):
    """Residual, cost and free coefficients from one Householder QR of the whole design."""
    G = np.concatenate([basis(lam_free, OMEGA, quantity, False, 0),
                        basis(fixed, OMEGA, quantity, lower, n_upper)], axis=1)
    P, s = _stacked_scaled(G)
    Q, R = np.linalg.qr(P)
    Y = np.concatenate([Yw.real, Yw.imag], axis=0)
    r = Y - Q @ (Q.T @ Y)
    c = np.linalg.solve(R, Q.T @ Y) / s[:, None]
    sv = np.linalg.svd(R, compute_uv=False)
    return r, c[:2 * lam_free.size], sv[0] / sv[-1]


@pytest.mark.parametrize("quantity", ["receptance", "accelerance"])
def test_fixed_split_equals_the_whole_design(quantity):
    lam = _poles([80.0, 190.0, 330.0], 0.01)
    fixed = _poles([15.0, 450.0, 520.0], [0.05, 0.05, 0.1])
    Yw = _data(np.concatenate([lam, fixed]), 6, 3, quantity)
    split = _FixedSplit(fixed, OMEGA, Yw, quantity, True, 2)
    x = np.concatenate([lam.real, lam.imag]) / SCALE * (1 + 1e-4)
    e = split(x, SCALE)
    r_ref, c_ref, cond = _reference_split(e["lam"], fixed, Yw, quantity, True, 2)
    ynorm = np.linalg.norm(Yw)
    # both are backward-stable projections of the same data onto the same range: the
    # residuals agree to O(eps cond) of the data
    tol = 50 * EPS * cond * ynorm
    assert np.linalg.norm(e["r"] - r_ref) < tol
    assert abs(e["cost"] - 0.5 * np.sum(r_ref**2)) < tol * np.linalg.norm(r_ref)
    cg = np.concatenate([e["Cg"][0], e["Cg"][1]])
    assert np.linalg.norm(cg - c_ref) < 50 * EPS * cond**2 * np.linalg.norm(c_ref)
    # Q comes as the orthogonal blocks (Q_x, Q_f)
    Qx, Qf = e["Q"]
    assert np.abs(Qx.T @ Qf).max() < 100 * EPS
    assert np.abs(Qx.T @ Qx - np.eye(Qx.shape[1])).max() < 100 * EPS


def test_reorthogonalisation_when_a_free_column_is_nearly_fixed():
    # a free pole 0.05 % from a fixed one: its columns lose most of their norm in the
    # projection off the fixed block, the second pass must run and restore orthogonality
    lam = _poles([200.0, 300.0], 0.02)
    fixed = _poles([200.1], 0.02)
    X, _ = _free_design(lam, OMEGA, "receptance")
    Pf, _ = _stacked_scaled(basis(fixed, OMEGA, "receptance", True, 1))
    Qf = orthonormal_factor(Pf)[0]
    X1 = X - Qf @ (Qf.T @ X)
    assert (np.linalg.norm(X1, axis=0) < REORTH_DROP).any()  # the case is a real test
    Yw = _data(np.concatenate([lam, fixed]), 4, 7)
    split = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 1)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE, SCALE)
    Qx, Qf = e["Q"]
    assert np.abs(Qx.T @ Qf).max() < 100 * EPS
    r_ref, _, cond = _reference_split(lam, fixed, Yw, "receptance", True, 1)
    assert np.linalg.norm(e["r"] - r_ref) < 50 * EPS * cond * np.linalg.norm(Yw)


def test_normal_equations_blocks_equal_the_concatenated_factor():
    lam = _poles([80.0, 190.0], 0.01)
    fixed = _poles([450.0], 0.05)
    Yw = _data(np.concatenate([lam, fixed]), 5, 11, "mobility")
    split = _FixedSplit(fixed, OMEGA, Yw, "mobility", True, 1)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE, SCALE)
    var = np.linspace(1.0, 2.0, 5)
    A1, g1, S1 = normal_equations(e["lam"], e["Cg"], e["Q"], e["r"], OMEGA, "mobility", SCALE,
                                  var)
    Qcat = np.concatenate(e["Q"], axis=1)
    A2, g2, S2 = normal_equations(e["lam"], e["Cg"], Qcat, e["r"], OMEGA, "mobility", SCALE, var)
    for a, b in ((A1, A2), (g1, g2), (S1, S2)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e3 * EPS * np.abs(b).max())


def test_normal_equations_jacobian_for_accelerance():
    """The derivative columns with q = (i w)^2 against central differences of the basis."""
    lam = _poles([80.0, 190.0], [0.01, 0.03])
    Yw = _data(lam, 3, 2, "accelerance")
    split = _FixedSplit(np.zeros(0, complex), OMEGA, Yw, "accelerance", True, 1)
    x0 = np.concatenate([lam.real, lam.imag]) / SCALE * (1 + 1e-4)
    e = split(x0, SCALE)
    _, g = normal_equations(e["lam"], e["Cg"], e["Q"], e["r"], OMEGA, "accelerance", SCALE)
    h = 1e-7
    grad = []
    for i in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        grad.append((split(xp, SCALE)["cost"] - split(xm, SCALE)["cost"]) / (2 * h))
    # the variable-projection gradient is exact (Kaufman's dropped term is orthogonal to r);
    # central differences: O(h^2) truncation, O(eps cost / h) round-off
    np.testing.assert_allclose(g, grad, rtol=1e-5, atol=1e-6 * np.abs(g).max())


def test_cholesky_qr2_second_pass_by_the_inverse():
    rng = np.random.default_rng(4)
    U = np.linalg.qr(rng.standard_normal((3000, 40)))[0]
    V = np.linalg.qr(rng.standard_normal((40, 40)))[0]
    P = (U * np.logspace(0, -5, 40)) @ V.T  # cond 1e5: eps cond^2 = 2e-6 << 1
    Q, R, method = orthonormal_factor(P)
    assert method == "cholesky-qr2"
    assert np.abs(Q.T @ Q - np.eye(40)).max() < 40 * 10 * EPS  # O(p eps), ETNA 2015 Th. 3.3
    assert np.linalg.norm(Q @ R - P) < 40 * 10 * EPS * np.linalg.norm(P)
    np.testing.assert_allclose(np.abs(np.diag(R)), np.abs(np.diag(np.linalg.qr(P)[1])),
                               rtol=1e-6)


def test_downdated_significance_equals_refits_with_groups():
    lam = _poles([60.0, 100.0, 101.5, 250.0, 380.0], [0.01, 0.01, 0.01, 0.02, 0.01])
    Hw = _data(lam, 6, 9, level=0.02)
    G = basis(lam, OMEGA, "receptance", True, 1)
    m = lam.size
    wins = [(OMEGA > 0.95 * abs(p)) & (OMEGA < 1.05 * abs(p)) for p in lam]
    groups = [[0], [1], [2], [3], [4], [1, 2], [0, 4]]
    windows = wins + [wins[1] | wins[2], wins[0] | wins[4]]  # the last: two intervals
    cols = [g + [m + j for j in g] for g in groups]
    fast = _downdated_significance(G, Hw, cols, windows)
    ref = _refitted_significance(G, Hw, cols, windows)
    assert fast is not None
    P, _ = _stacked_scaled(G)
    sv = np.linalg.svd(P, compute_uv=False)
    cond = sv[0] / sv[-1]
    # s^2 is a difference of squared residual norms over the window relative to its energy:
    # both paths are backward-stable projections, O(eps cond) of the energy
    np.testing.assert_allclose(fast**2, ref**2, rtol=0, atol=100 * EPS * cond)
    assert (ref > 0.01).all()  # every entry is a real test


def test_refine_poles_unchanged_against_a_plain_implementation(monkeypatch):
    """The refinement with the fast evaluation reaches the optimum of a plain one (Householder
    QR of the whole design at every evaluation) within a small fraction of the standard
    errors: both stop by the same statistical rule at 0.05 of them."""
    lam = _poles([80.0, 190.0, 330.0], 0.01)
    fixed = _poles([450.0], 0.05)
    H = _data(np.concatenate([lam, fixed]), 4, 21)
    w = np.ones(4)
    start = lam * (1 + 2e-3) + 0.3 * lam.real
    fast, info = lsfd.refine_poles(start, OMEGA, H, w, fixed=fixed, stat_tol=0.0, n_upper=1)

    class Plain:
        def __init__(self, fixed_, omega, Yw, quantity, lower, n_upper):
            self.args = (fixed_, omega, Yw, quantity, lower, n_upper)
            self.Yr = np.concatenate([Yw.real, Yw.imag], axis=0)

        def __call__(self, x, scale):
            fixed_, omega, Yw, quantity, lower, n_upper = self.args
            m = x.size // 2
            lam_ = (x[:m] + 1j * x[m:]) * scale
            G = np.concatenate([basis(lam_, omega, quantity, False, 0),
                                basis(fixed_, omega, quantity, lower, n_upper)], axis=1)
            P, s = _stacked_scaled(G)
            Q, R = np.linalg.qr(P)
            r = self.Yr - Q @ (Q.T @ self.Yr)
            c = np.linalg.solve(R, Q.T @ self.Yr) / s[:, None]
            return {"lam": lam_, "Cg": np.stack([c[:m], c[m:2 * m]]), "Q": Q, "r": r,
                    "cost": 0.5 * float(np.sum(r * r))}

        def residual_times(self, e):
            return e["r"] @ e["Cg"].reshape(-1, e["r"].shape[1]).T

    monkeypatch.setattr(lsfd, "_FixedSplit", Plain)
    plain, info_p = lsfd.refine_poles(start, OMEGA, H, w, fixed=fixed, stat_tol=0.0,
                                      n_upper=1)
    from fbslab.modal.uncertainty import pole_uncertainty

    u = pole_uncertainty(plain, fixed, OMEGA, H, w, "receptance", True, 1)
    std = np.sqrt(np.stack([u.covariance[:, 0, 0], u.covariance[:, 1, 1]], axis=1))
    d = np.stack([(fast - plain).real, (fast - plain).imag], axis=1)
    assert np.isfinite(std).all()
    assert (np.abs(d) < 1e-3 * std).all()  # both run to the ftol / xtol optimum
    assert np.abs(start - plain).max() > 5 * std.max()  # the refinement had work to do
    assert info["cost_end"] == pytest.approx(info_p["cost_end"], rel=1e-10)


def test_pseudo_pole_test_downdate_equals_the_refits():
    from fbslab.modal.lsfd import _projection_residual, pseudo_pole_test, pseudo_poles

    lam = _poles([60.0, 200.0, 395.0, 430.0], [0.01, 0.01, 0.01, 0.03])  # one mode above
    Hw = _data(lam, 4, 13, level=0.01)
    lo, hi = OMEGA[0] / 2 / np.pi, OMEGA[-1] / 2 / np.pi
    sides = {"lower": pseudo_poles(lo, hi, 0.5, lower=True, upper=False),
             "upper": pseudo_poles(lo, hi, 0.5, lower=False, upper=True)}
    poles = lam[:3]
    out = pseudo_pole_test(poles, OMEGA, Hw, sides, "receptance", True, 1)
    allp = np.concatenate([poles, sides["lower"], sides["upper"]])
    G = basis(allp, OMEGA, "receptance", True, 1)
    rss = np.sum(np.abs(_projection_residual(G, Hw)) ** 2)
    sigma2 = rss / (2 * Hw.size - G.shape[1] * Hw.shape[1])
    P, _ = _stacked_scaled(G)
    sv = np.linalg.svd(P, compute_uv=False)
    cond = sv[0] / sv[-1]
    assert cond < lsfd.SIGNIFICANCE_DOWNDATE_COND  # the downdate path is the one tested
    for name, other in (("lower", "upper"), ("upper", "lower")):
        rest = np.concatenate([poles, sides[other]])
        rss_wo = np.sum(np.abs(_projection_residual(basis(rest, OMEGA, "receptance", True, 1),
                                                    Hw)) ** 2)
        ref = (rss_wo - rss) / sigma2
        # backward-stable projections: RSS to O(eps cond) of the data energy
        tol = 100 * EPS * cond * np.sum(np.abs(Hw) ** 2) / sigma2
        # (the bound is well below the scale of the decision, the Akaike penalty)
        assert abs(out[name]["gain"] - ref) < tol < 0.01 * out[name]["penalty"]
    # the mode just above the band needs the upper pseudo-poles: a real decision is tested
    assert out["upper"]["keep"] and out["upper"]["gain"] > out["upper"]["penalty"]


def test_evaluation_without_the_residual_array():
    """The blockwise cost, the residual formed on demand and ``r Cg^T`` from ``r_f`` equal
    the explicit residual's."""
    lam = _poles([80.0, 190.0, 330.0], 0.01)
    fixed = _poles([450.0], 0.05)
    Yw = _data(np.concatenate([lam, fixed]), 7, 5)
    split = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 1)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE * (1 + 1e-3), SCALE)
    assert "r" not in e  # not formed by the evaluation
    Qx, Qf = e["Q"]
    r = split.rf - Qx @ (Qx.T @ split.rf)
    ynorm = np.linalg.norm(split.rf)
    np.testing.assert_allclose(e["r"], r, rtol=0, atol=100 * EPS * ynorm)
    assert e["cost"] == pytest.approx(0.5 * np.sum(r * r), rel=100 * EPS * ynorm**2 / np.sum(r * r))
    rC = split.residual_times(e)
    ref = r @ e["Cg"].reshape(-1, r.shape[1]).T
    # a difference of two products of size ||r_f|| ||Cg||: O(eps) of that
    cg = np.linalg.norm(e["Cg"])
    np.testing.assert_allclose(rC, ref, rtol=0, atol=100 * EPS * ynorm * cg)
    assert np.abs(ref).max() > 1e6 * 100 * EPS * ynorm * cg  # a real comparison
