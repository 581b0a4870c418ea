"""Refinement with held poles (issue 11, speed, the 60 x 3 x 8000 file).

* The evaluation that factors the held part of the basis once (held poles, pseudo-poles,
  residual terms: :class:`fbslab.modal.lsfd._FixedSplit`) and orthogonalises only the free
  poles' columns against it, against the direct evaluation (Householder QR of the whole
  basis): cost, residual and Kaufman's normal equations, with a tolerance from the rounding
  analysis (``eps`` times the conditioning of the basis), on both cost paths (the residual's
  own sum, with ``r Cg^T`` formed in the same pass, and the Pythagorean one).
"""

from __future__ import annotations

import numpy as np
import pytest
from _refine_cases import EPS, OMEGA, SCALE, _data, _poles

from fbslab.modal import lsfd
from fbslab.modal.lsfd import _FixedSplit, basis, normal_equations


def _direct(lam, held, Yw, lower=True, n_upper=1):
    """The whole basis (free poles first), column-scaled, Householder QR: residual, cost,
    coefficients of the free poles, Q, and cond of the scaled basis."""
    G = np.concatenate([basis(lam, OMEGA, "receptance", False, 0),
                        basis(held, OMEGA, "receptance", lower, n_upper)], axis=1)
    P = np.concatenate([G.real, G.imag], axis=0)
    s = np.linalg.norm(P, axis=0)
    Q, R = np.linalg.qr(P / s)
    Yr = np.concatenate([Yw.real, Yw.imag], axis=0)
    r = Yr - Q @ (Q.T @ Yr)
    c = np.linalg.solve(R, Q.T @ Yr) / s[:, None]
    m = lam.size
    sv = np.linalg.svd(P / s, compute_uv=False)
    return r, 0.5 * float(np.sum(r * r)), np.stack([c[:m], c[m:2 * m]]), Q, sv[0] / sv[-1]


def _check_against_direct(lam, held, Yw, cost_rtol):
    split = _FixedSplit(held, OMEGA, Yw, "receptance", True, 1)
    split.cost_rtol = cost_rtol
    x = np.concatenate([lam.real, lam.imag]) / SCALE
    e = split(x, SCALE)
    r, cost, Cg, Q, kappa = _direct(lam, held, Yw)
    Yr = split.Yr
    n = Yr.shape[0]
    # residual of a backward-stable least-squares solve: ||dr|| <= c n eps kappa ||Y||
    # (Higham, Accuracy and Stability, 2nd ed., Thm 20.3, first order); both solves err
    tol_r = 2 * 4 * np.sqrt(n) * EPS * kappa * np.linalg.norm(Yr)
    assert np.linalg.norm(e["r"] - r) <= tol_r
    # the cost: |d(||r||^2 / 2)| <= ||r|| ||dr|| + the Pythagorean bound where taken
    tol_c = np.linalg.norm(r) * tol_r + 4 * np.sqrt(n) * EPS * split.rf2
    assert abs(e["cost"] - cost) <= tol_c
    # coefficients: LS solution error O(eps kappa^2) relative (Thm 20.1, the r term)
    tol_C = 2 * 4 * np.sqrt(n) * EPS * kappa**2 * np.linalg.norm(Cg)
    assert np.linalg.norm(e["Cg"] - Cg) <= tol_C
    # normal equations: from the split's blocks (Q_x, Q_f) and r Cg^T of the evaluation,
    # against the whole Q and the direct residual; the entries are bilinear in Cg and
    # linear in r and Q, so their relative error follows that of Cg (the largest)
    A1, g1 = normal_equations(e["lam"], e["Cg"], e["Q"], None, OMEGA, "receptance", SCALE,
                              rC=split.residual_times(e), parts=e["parts"])
    A2, g2 = normal_equations(lam, Cg, Q, r, OMEGA, "receptance", SCALE)
    rel = 4 * tol_C / np.linalg.norm(Cg) + tol_r / np.linalg.norm(r)
    assert np.linalg.norm(A1 - A2) <= rel * np.linalg.norm(A2)
    assert np.linalg.norm(g1 - g2) <= rel * np.linalg.norm(A2) ** 0.5 * np.linalg.norm(r)
    if "DtR" in e:  # few free poles: D2, Q^T D2 and D2^T r from the evaluation's passes
        A3, g3 = normal_equations(e["lam"], e["Cg"], e["Q"], None, OMEGA, "receptance",
                                  SCALE, D2=e["D2"], QtD=e["QtD"], DtR=e["DtR"])
        assert np.linalg.norm(A3 - A2) <= rel * np.linalg.norm(A2)
        assert np.linalg.norm(g3 - g2) <= rel * np.linalg.norm(A2) ** 0.5 * np.linalg.norm(r)
    return e, kappa, tol_r, rel


@pytest.mark.parametrize("few", [0, 8])
def test_held_evaluation_equals_the_direct_one_residual_path(monkeypatch, few):
    # three free poles among many held ones, the cost from the residual (r Cg^T from the
    # same pass over the data; or, few free poles, D2^T r from the pass that forms b)
    monkeypatch.setattr(lsfd, "FEW_POLES", few)
    held = _poles(np.linspace(40.0, 400.0, 10), 0.01)
    lam = _poles([150.0, 232.0, 310.0], [0.01, 0.02, 0.015])
    Yw = _data(np.concatenate([held, lam]), 5, 1)
    e, kappa, tol_r, rel = _check_against_direct(lam * (1 + 1e-4), held, Yw, 0.0)
    assert not e["pythagoras"] and ("rC" in e) == (not few) and ("DtR" in e) == bool(few)
    # the bound is tight enough to see a wrong column: the Jacobian of a pole moved by a
    # thousandth of its half-power bandwidth is far outside it
    split = _FixedSplit(held, OMEGA, Yw, "receptance", True, 1)
    lam2 = lam * (1 + 1e-4) + 1e-3 * lam.real
    e2 = split(np.concatenate([lam2.real, lam2.imag]) / SCALE, SCALE)
    A1, _ = normal_equations(e["lam"], e["Cg"], e["Q"], None, OMEGA, "receptance", SCALE,
                             rC=split.residual_times(e))
    A2, _ = normal_equations(e2["lam"], e2["Cg"], e2["Q"], None, OMEGA, "receptance", SCALE,
                             rC=split.residual_times(e2))
    assert np.linalg.norm(A1 - A2) > 1e3 * rel * np.linalg.norm(A1)


def test_fused_r_cg_equals_the_two_pass_product(monkeypatch):
    monkeypatch.setattr(lsfd, "FEW_POLES", 0)  # r Cg^T in the residual's pass
    held = _poles(np.linspace(40.0, 400.0, 8), 0.01)
    lam = _poles([201.0, 203.0], [0.01, 0.012])
    Yw = _data(np.concatenate([held, lam]), 4, 2)
    split = _FixedSplit(held, OMEGA, Yw, "receptance", True, 1)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE * (1 + 1e-4), SCALE)
    assert "rC" in e
    CgT = e["Cg"].reshape(-1, Yw.shape[1]).T
    two = split.rf @ CgT - e["Q"][0] @ (e["b"] @ CgT)
    # both are r Cg^T to O(sqrt(n) eps ||r_f|| ||Cg||) per column (inner products of length
    # n_cols against r_f's rows, and the Q_x b term)
    tol = 4 * np.sqrt(split.rf.shape[0]) * EPS * np.linalg.norm(split.rf) * np.linalg.norm(CgT)
    assert np.abs(e["rC"] - two).max() <= tol
    np.testing.assert_array_equal(e["rC"], split.residual_times(e))


def test_held_evaluation_equals_the_direct_one_pythagorean_path():
    # a close pair free, every other pole held: r_f is mostly noise, the cost by Pythagoras
    held = _poles(np.linspace(40.0, 400.0, 12), 0.01)
    pair = _poles([201.0, 203.0], [0.01, 0.012])
    Yw = _data(np.concatenate([held, pair]), 6, 5)
    e, *_ = _check_against_direct(pair * (1 + 3e-4), held, Yw, 1e-9)
    assert e["pythagoras"] and "rC" not in e and "DtR" in e


def test_few_free_poles_path_gives_the_same_refinement(monkeypatch):
    # a close pair with every other pole held (the split test of fbslab.modal.fit): the
    # derivative columns formed with the evaluation, or by the normal equations from the
    # residual: the same evaluations and the same optimum to a tiny part of the std
    held = _poles(np.linspace(40.0, 400.0, 12), 0.01)
    pair = _poles([201.0, 203.0], [0.01, 0.012])
    Yw = _data(np.concatenate([held, pair]), 6, 8)
    start = pair * (1 + 1e-3) + 0.2 * pair.real
    w = np.ones(Yw.shape[1])
    p1, i1 = lsfd.refine_poles(start, OMEGA, Yw, w, fixed=held)
    monkeypatch.setattr(lsfd, "FEW_POLES", 0)
    p0, i0 = lsfd.refine_poles(start, OMEGA, Yw, w, fixed=held)
    assert i1["passes"][0]["nfev"] == i0["passes"][0]["nfev"]
    assert [q["stop"] for q in i1["passes"]] == [q["stop"] for q in i0["passes"]]
    from fbslab.modal.uncertainty import pole_uncertainty

    u = pole_uncertainty(p0, held, OMEGA, Yw, w, "receptance", True, 1)
    std = np.sqrt(np.stack([u.covariance[:, 0, 0], u.covariance[:, 1, 1]], axis=1))
    d = np.stack([(p1 - p0).real, (p1 - p0).imag], axis=1)
    assert (np.abs(d) < 1e-6 * std).all()  # round-off of the gradient only
    assert np.abs(start - p0).max() > 5 * std.max()
