"""Exactness of the cheaper evaluations of the pole refinement (issue 11, speed, the 60 x 3 x
8000 file): the real-arithmetic pole columns, the Pythagorean cost of a refinement whose free
poles explain little of the data, and the refinement that uses it, each against a direct
reference with a tolerance from the rounding analysis of the formula."""

from __future__ import annotations

import numpy as np
import pytest
from _refine_cases import EPS, OMEGA, SCALE, _data, _poles

from fbslab.modal import lsfd
from fbslab.modal.lsfd import _FixedSplit, _pole_parts, normal_equations


def test_pole_parts_to_a_few_ulps_of_each_entry_down_to_the_damping_bound():
    # damping from the search box's upper bound (1e-9) to heavy, the resonance line
    # included exactly: a + b and a - b against extended-precision complex arithmetic
    lam = _poles([100.0, 100.0, 200.0, 300.0], [1e-9, 1e-4, 0.01, 0.2])
    omega = np.sort(np.concatenate([OMEGA, lam.imag]))
    ur, ui, vr, vi = _pole_parts(lam, omega)
    iw = 1j * omega.astype(np.longdouble)[None, :]
    lam_l = lam.astype(np.clongdouble)[:, None]
    a = 1 / (iw - lam_l)
    b = 1 / (iw - np.conj(lam_l))
    for got, ref in ((ur + 1j * ui, a + b), (vr + 1j * vi, a - b)):
        # each component of the real formula is a sum of two terms bounded by the entry's
        # modulus (2 |i w - sigma| / |den| and 2 w_d / |den|): a few ulps of |entry|
        err = np.abs(got.astype(np.clongdouble) - ref)
        assert (err <= 32 * EPS * np.abs(ref)).all()


def test_normal_equations_from_the_evaluation_parts_equal_the_recomputed_ones():
    lam = _poles([80.0, 190.0, 330.0], [0.01, 0.02, 0.05])
    fixed = _poles([450.0], 0.05)
    Yw = _data(np.concatenate([lam, fixed]), 5, 4)
    split = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 1)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE, SCALE)
    rC = split.residual_times(e)
    A1, g1 = normal_equations(e["lam"], e["Cg"], e["Q"], None, OMEGA, "receptance", SCALE,
                              rC=rC, parts=e["parts"])
    A2, g2 = normal_equations(e["lam"], e["Cg"], e["Q"], None, OMEGA, "receptance", SCALE,
                              rC=rC)
    np.testing.assert_array_equal(A1, A2)  # the same parts, the same arithmetic
    np.testing.assert_array_equal(g1, g2)
    # and the derivative columns against the complex formula q (a^2 + b^2), q (a^2 - b^2)
    ur, ui, vr, vi = e["parts"]
    a = 1 / (1j * OMEGA[None, :] - lam[:, None])
    b = 1 / (1j * OMEGA[None, :] - np.conj(lam)[:, None])
    u, v = ur + 1j * ui, vr + 1j * vi
    scale_ = np.abs(a) ** 2 + np.abs(b) ** 2
    assert (np.abs(0.5 * (u * u + v * v) - (a * a + b * b)) <= 64 * EPS * scale_).all()
    assert (np.abs(u * v - (a * a - b * b)) <= 64 * EPS * scale_).all()


def _pair_problem(seed=5):
    """Two free poles (a close pair) with many fixed ones: r_f is mostly noise."""
    fixed = _poles(np.linspace(40.0, 400.0, 12), 0.01)
    pair = _poles([201.0, 203.0], [0.01, 0.012])
    Yw = _data(np.concatenate([fixed, pair]), 6, seed)
    return pair, fixed, Yw


def test_pythagorean_cost_equals_the_residual_cost_within_its_bound():
    pair, fixed, Yw = _pair_problem()
    x = np.concatenate([pair.real, pair.imag]) / SCALE * (1 + 3e-4)
    direct = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 1)
    fast = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 1)
    fast.cost_rtol = 1e-9
    e0, e1 = direct(x, SCALE), fast(x, SCALE)
    assert not e0["pythagoras"] and e1["pythagoras"]  # the case tests the new path
    # the bound the switch uses: 4 sqrt(n) eps ||r_f||^2 (probabilistic, Higham & Mary 2019)
    bound = 4 * np.sqrt(fast.rf.shape[0]) * EPS * fast.rf2
    assert abs(e1["cost"] - e0["cost"]) <= bound
    assert bound <= 1e-9 * e0["cost"]
    # the residual, if asked for, is the same in both
    np.testing.assert_allclose(e1["r"], e0["r"], rtol=0, atol=0)


def test_pythagorean_cost_not_used_where_it_would_cancel():
    # the free poles carry the data (r_f >> r): ||r_f||^2 - ||b||^2 would lose the digits
    # the statistical rule needs, so the residual is formed
    lam = _poles([80.0, 190.0, 330.0], 0.01)
    Yw = _data(lam, 6, 6, level=1e-4)
    split = _FixedSplit(np.zeros(0, complex), OMEGA, Yw, "receptance", True, 1)
    split.cost_rtol = 0.01 * 0.05**2 / (Yw.size * 2)
    e = split(np.concatenate([lam.real, lam.imag]) / SCALE, SCALE)
    assert split.rf2 > 1e3 * 2 * e["cost"]
    assert not e["pythagoras"]


def test_pair_refinement_with_the_pythagorean_cost_reaches_the_same_optimum(monkeypatch):
    """The two-pole refinement of a close pair (every other pole held, as in
    fbslab.modal.fit._split_merged) with and without the Pythagorean cost: the same optimum
    within a small fraction of the standard errors (the statistical rule stops both at
    0.05 of them), the same passes; and the fast path is really taken."""
    pair, fixed, Yw = _pair_problem(8)
    start = pair * (1 + 1e-3) + 0.2 * pair.real
    used = []
    call = _FixedSplit.__call__

    def spy(self, x, scale):
        e = call(self, x, scale)
        used.append(e["pythagoras"])
        return e

    monkeypatch.setattr(_FixedSplit, "__call__", spy)
    fast, info = lsfd.refine_poles(start, OMEGA, Yw, np.ones(Yw.shape[1]), fixed=fixed)
    assert sum(used) > len(used) // 2
    monkeypatch.setattr(_FixedSplit, "__call__", call)

    class Direct(_FixedSplit):  # the cost always from the residual
        cost_rtol = property(lambda self: 0.0, lambda self, v: None)

    monkeypatch.setattr(lsfd, "_FixedSplit", Direct)
    ref, info_r = lsfd.refine_poles(start, OMEGA, Yw, np.ones(Yw.shape[1]), fixed=fixed)
    from fbslab.modal.uncertainty import pole_uncertainty

    u = pole_uncertainty(ref, fixed, OMEGA, Yw, np.ones(Yw.shape[1]), "receptance", True, 1)
    std = np.sqrt(np.stack([u.covariance[:, 0, 0], u.covariance[:, 1, 1]], axis=1))
    d = np.stack([(fast - ref).real, (fast - ref).imag], axis=1)
    assert np.abs(start - ref).max() > 5 * std.max()  # the refinement had work to do
    assert (np.abs(d) < 1e-3 * std).all()
    assert info["nfev"] == info_r["nfev"]
    assert info["cost_end"] == pytest.approx(info_r["cost_end"], rel=1e-12)


def test_stop_at_bound_makes_the_same_decision_in_fewer_evaluations():
    """A two-pole test (the split of fit._split_merged) with a ghost that runs to its bound:
    stopping after the first pass that puts a pole on a bound reverts the same pole as the
    full refinement (which then refines the other pole again), so the caller's rejection
    ("a pole on its bound") is the same."""
    lam = _poles([80.0, 200.0, 320.0], 0.01)
    fixed = _poles([440.0], 0.05)
    Yw = _data(np.concatenate([lam, fixed]), 4, 7)
    w = np.ones(Yw.shape[1])
    start = np.concatenate([lam[1:2] * (1 + 2e-3), _poles([140.0], 0.05)])
    held = np.concatenate([lam[[0, 2]], fixed])
    _, full = lsfd.refine_poles(start, OMEGA, Yw, w, fixed=held)
    _, short = lsfd.refine_poles(start, OMEGA, Yw, w, fixed=held, stop_at_bound=True)
    assert full["reverted"] == [1] and len(full["passes"]) > 1  # the case is what it claims
    assert short["reverted"] == full["reverted"] and short["at_bound"] == full["at_bound"]
    assert len(short["passes"]) == 1 and short["nfev"] < full["nfev"]
    # nothing on a bound: the same refinement as without the flag
    good = lam[1:2] * (1 + 2e-3)
    a, ia = lsfd.refine_poles(good, OMEGA, Yw, w, fixed=held)
    b, ib = lsfd.refine_poles(good, OMEGA, Yw, w, fixed=held, stop_at_bound=True)
    np.testing.assert_array_equal(a, b)
    assert ia["nfev"] == ib["nfev"] and not ia["reverted"]
