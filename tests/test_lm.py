"""The bounded, batched Levenberg-Marquardt driver (fbslab._lm) against exact answers."""

from __future__ import annotations

import numpy as np

from fbslab._lm import minimize

EPS = np.finfo(float).eps


def _rosen(a=1.0, b=10.0):
    """Rosenbrock as least squares, r = [b (x2 - x1^2), a - x1], batched (G, 2)."""
    seen = []

    def res(x):
        return np.stack([b * (x[:, 1] - x[:, 0] ** 2), a - x[:, 0]], axis=1)

    def evaluate(x, active):
        seen.append(x.copy())
        r = res(x)
        return 0.5 * np.sum(r * r, axis=1)

    def normal(x, active):
        J = np.zeros((x.shape[0], 2, 2))
        J[:, 0, 0] = -2 * b * x[:, 0]
        J[:, 0, 1] = b
        J[:, 1, 0] = -1.0
        r = res(x)
        return J.transpose(0, 2, 1) @ J, np.einsum("gki,gk->gi", J, r)

    return evaluate, normal, seen


def _linear(seed=0, n=200, p=4, noise=0.1):
    rng = np.random.default_rng(seed)
    M = rng.standard_normal((n, p)) * np.array([1.0, 10.0, 0.1, 3.0])[:p]
    b = M @ np.arange(1.0, p + 1) + noise * rng.standard_normal(n)

    def evaluate(x, active):
        r = x @ M.T - b
        return 0.5 * np.sum(r * r, axis=1)

    def normal(x, active):
        r = x @ M.T - b
        return np.broadcast_to(M.T @ M, (x.shape[0], p, p)), r @ M

    return M, b, evaluate, normal


def test_rosenbrock_converges_to_the_minimum():
    ev, ne, _ = _rosen()
    res = minimize(np.array([-1.2, 1.0]), ev, ne, max_iter=200)
    assert res.status in ("rtol", "xtol")
    # zero-residual minimum at (1, 1): Gauss-Newton converges quadratically to round-off
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-7)
    assert res.cost < 1e-14


def test_linear_least_squares_exact():
    M, b, ev, ne = _linear()
    x_ls = np.linalg.lstsq(M, b, rcond=None)[0]
    res = minimize(np.zeros(4), ev, ne, rtol=1e-15, xtol=1e-15, max_iter=100)
    # backward-stable normal-equation solve: error ~ eps cond(M)^2 relative
    cond = np.linalg.cond(M)
    np.testing.assert_allclose(res.x, x_ls, rtol=0, atol=100 * EPS * cond**2 * np.abs(x_ls).max())


def test_bounds_respected_and_constrained_optimum():
    ev, ne, seen = _rosen()
    res = minimize(np.array([-1.2, 1.0]), ev, ne, lower=[-2.0, -1.0], upper=[0.5, 2.0],
                   max_iter=200)
    xs = np.concatenate(seen)
    assert np.all(xs[:, 0] <= 0.5) and np.all(xs[:, 0] >= -2.0)
    assert np.all(xs[:, 1] <= 2.0) and np.all(xs[:, 1] >= -1.0)
    # min over x1 <= 0.5 of 100 (x2 - x1^2)^2 + (1 - x1)^2: x1 = 0.5 on the bound, x2 = 0.25
    np.testing.assert_allclose(res.x, [0.5, 0.25], atol=1e-8)


def test_max_step_limits_every_step():
    ev, ne, seen = _rosen()
    minimize(np.array([-1.2, 1.0]), ev, ne, max_step=0.05, max_iter=500)
    steps = np.abs(np.diff(np.concatenate(seen), axis=0))
    # trial points are all one step from the last accepted point: consecutive trials can be
    # up to two steps apart
    assert np.all(steps <= 2 * 0.05 + 1e-12)


def test_statistical_stopping_rule():
    M, b, ev, ne = _linear(noise=0.1)
    n, p = M.shape
    x_ls = np.linalg.lstsq(M, b, rcond=None)[0]
    tol = 1e-2
    x0 = x_ls + np.array([5.0, -0.3, 20.0, 1.0])
    res = minimize(x0, ev, ne, n_dof=n - p, stat_tol=tol, rtol=0.0, xtol=0.0, max_iter=100)
    assert res.status == "statistical"
    # for a linear problem the Gauss-Newton step is exactly x_ls - x: the stopping point is
    # within tol standard errors of the least-squares solution (Mahalanobis distance)
    s2 = 2 * res.cost / (n - p)
    d = res.x - x_ls
    assert np.sqrt(d @ (M.T @ M) @ d / s2) < tol
    assert res.step_std < tol
    # the classical rule alone needs more iterations to reach round-off
    slow = minimize(x0, ev, ne, rtol=1e-15, xtol=0.0, max_iter=100)
    assert slow.iterations > res.iterations


def test_batched_groups_match_single_runs():
    ev, ne, _ = _rosen()
    x0 = np.array([[-1.2, 1.0], [2.0, 2.0], [0.5, -0.5]])
    both = minimize(x0, ev, ne, upper=[[0.5, 5.0], [5.0, 5.0], [5.0, 5.0]], max_iter=300)
    for k in range(3):
        up = [0.5, 5.0] if k == 0 else [5.0, 5.0]
        one = minimize(x0[k], ev, ne, upper=up, max_iter=300)
        np.testing.assert_allclose(both.x[k], one.x, atol=1e-9)
    np.testing.assert_allclose(both.x[1:], 1.0, atol=1e-7)
    np.testing.assert_allclose(both.x[0], [0.5, 0.25], atol=1e-8)


def test_no_descent_reported():
    # a wrong gradient (sign flipped): no step lowers the cost
    M, b, ev, ne = _linear()

    def bad(x, active):
        A, g = ne(x, active)
        return A, -g

    res = minimize(np.zeros(4), ev, bad, max_iter=500)
    assert res.status == "no descent"


def test_all_variables_held_on_bounds_is_a_solution():
    # minimum of the linear problem outside the box: the corner is the constrained optimum
    M, b, ev, ne = _linear()
    res = minimize(np.zeros(4), ev, ne, lower=-0.5, upper=0.5, max_iter=200)
    assert res.status in ("xtol", "rtol")
    # the unconstrained solution is (1, 2, 3, 4) with a well-conditioned M: every variable
    # ends on its upper bound, where the gradient points outwards
    np.testing.assert_allclose(res.x, 0.5)
    A, g = ne(res.x[None], np.ones(1, bool))
    assert np.all(g[0] < 0)


def test_stop_callback_ends_a_group():
    ev, ne, _ = _rosen()
    x0 = np.array([[-1.2, 1.0], [2.0, 2.0]])
    # stop the first group as soon as x1 > 0 (it starts at -1.2); the second runs on
    res = minimize(x0, ev, ne, max_iter=300, stop=lambda x, ok: np.array([x[0, 0] > 0, False]))
    assert res.status[0] == "stopped" and 0 < res.x[0, 0] < 1 - 1e-3
    assert res.status[1] in ("rtol", "xtol")
    np.testing.assert_allclose(res.x[1], 1.0, atol=1e-7)


def test_step_atol_stops_on_a_tiny_proposed_step_without_evaluating_it():
    """At the optimum of a linear least-squares problem the next step is ~0: with
    ``step_atol`` the group ends "xtol" at once instead of climbing the damping."""
    A = np.array([[2.0, 0.0], [0.0, 3.0]])
    b = np.array([1.0, -2.0])
    x_opt = np.linalg.solve(A, b)
    calls = []

    def evaluate(x, active):
        calls.append(x.copy())
        r = x @ A.T - b
        return 0.5 * np.sum(r * r, axis=1)

    def normal_equations(x, active):
        r = x @ A.T - b
        return np.broadcast_to(A.T @ A, (x.shape[0], 2, 2)).copy(), r @ A

    x0 = x_opt + np.array([1e-13, -1e-13])  # Gauss-Newton step ~1e-13, gradient nonzero
    res = minimize(x0, evaluate, normal_equations, step_atol=1e-10, rtol=0.0, xtol=0.0)
    assert res.status == "xtol" and res.nfev == 1 == len(calls)  # only the start evaluated
    np.testing.assert_array_equal(res.x, x0)
    # a step above step_atol is taken: from 1e-3 away the optimum is reached (one GN step)
    res = minimize(x_opt + 1e-3, evaluate, normal_equations, step_atol=1e-10, rtol=0.0,
                   xtol=0.0, mu0=1e-12)
    assert res.status == "xtol" and res.nfev >= 2
    np.testing.assert_allclose(res.x, x_opt, rtol=0, atol=1e-9)
