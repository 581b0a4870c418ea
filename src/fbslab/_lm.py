"""One bounded Levenberg-Marquardt driver over callbacks, batched over independent groups.

Minimises ``cost(x)`` (for least squares ``cost = 1/2 ||r(x)||^2``) from the caller's normal
equations, the local model being

    m(d) = cost(x) + g^T d + 1/2 d^T A d       (A = J^T J, g = J^T r for 1/2 ||r||^2)

Each iteration solves ``(A + mu D) d = -g`` with Marquardt's diagonal scaling ``D = diag(A)``
floored at ``diag_floor`` times its largest entry (Marquardt, J. SIAM 11, 1963; a parameter
the data do not determine would otherwise get an undamped, huge step), limits the step (box
bounds: the variables held on a bound by the gradient are taken out of the system, the rest of
the step is projected into the box; ``max_step``: the step is shortened so that no ``|d_i|``
exceeds it), and compares the actual decrease with the one the model predicts *for the step
taken*, ``pred = -(g^T d + 1/2 d^T A d)``: the gain ratio ``rho = (cost - cost(x + d)) /
pred``. A step that lowers the cost is accepted; the damping follows Nielsen's rule
(Nielsen, IMM-REP-1999-05; Madsen, Nielsen & Tingleff, *Methods for Non-Linear Least Squares
Problems*, 2nd ed., IMM 2004, eq. 2.21): ``mu *= max(1/3, 1 - (2 rho - 1)^3)``, ``nu = 2``
on acceptance, ``mu *= nu``, ``nu *= 2`` on rejection.

Stopping, per group, whichever comes first:

* statistical (``n_dof`` given): the Gauss-Newton step ``d_GN = -A^-1 g`` (free variables) is
  shorter than ``stat_tol`` standard errors, ``d_GN^T A d_GN / s^2 < stat_tol^2`` with the
  noise variance ``s^2 = 2 cost / n_dof`` of one residual (for ``1/2 ||r||^2``; Seber & Wild,
  *Nonlinear Regression*, section 14.4 and eq. 2.26): the parameters' covariance is ``s^2
  A^-1``, so what remains to be gained is well below the estimate's own uncertainty (the
  relative cost rule ``rtol`` would chase round-off instead);
* ``rtol`` / ``atol``: an accepted step gained less than ``rtol cost + atol``;
* ``xtol``: an accepted step moved no variable by more than ``xtol (|x| + x_scale)`` (or,
  ``xatol``, by more than that absolute amount); ``step_atol``: the *proposed* step (before
  its evaluation) moves no variable by more than that absolute amount;
* no descent: the damping exceeded ``MU_MAX`` without a cost decrease;
* ``max_iter`` iterations (one trial evaluation of every active group each).

Batching: ``x0`` of shape (G, P) holds G independent problems of P variables; the callbacks
get all groups at once (``active`` says which ones are still iterating, the others may be
left uncomputed) and return per-group costs (G,) and normal equations (G, P, P), (G, P).
``normal_equations(x, mask)`` is called right after ``evaluate`` saw the trial, at the
accepted points of the groups in ``mask`` (the other rows of x are their previous points and
of the result only the ``mask`` rows are used): a caller with per-group state (e.g. the warm
start of an inner solve) commits it there. A variable with ``lower == upper`` is held.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["LMResult", "minimize", "MU_MAX"]

#: Damping (relative to the scaled diagonal) beyond which the search gives up: no descent.
MU_MAX = 1e12


@dataclass
class LMResult:
    """Result of :func:`minimize` (per group when batched).

    Attributes
    ----------
    x : ndarray, shape (P,) or (G, P)
    cost : float or ndarray (G,)
    status : str or ndarray of str (G,)
        ``"statistical"``, ``"rtol"``, ``"xtol"``, ``"no descent"``, ``"stopped"`` (by the
        ``stop`` callback) or ``"max_iter"``.
    iterations : int
        Iterations (trial evaluations of the active groups).
    nfev : int
        Calls of ``evaluate`` (the start included).
    njev : int
        Calls of ``normal_equations``.
    step_std : float or ndarray (G,)
        Length of the last Gauss-Newton step in standard errors (NaN without ``n_dof``).
    """

    x: np.ndarray
    cost: float | np.ndarray
    status: str | np.ndarray
    iterations: int
    nfev: int
    njev: int
    step_std: float | np.ndarray


def _solve_free(A, rhs, free):
    """Solve ``A d = rhs`` on the free variables of each group (held ones: d = 0)."""
    P = A.shape[-1]
    eye = np.eye(P)
    fm = free.astype(float)
    Af = A * fm[:, :, None] * fm[:, None, :] + eye[None] * (1.0 - fm)[:, :, None]
    with np.errstate(all="ignore"):
        try:
            d = np.linalg.solve(Af, (rhs * fm)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            d = np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in
                          zip(Af, rhs * fm)])  # per group, only when singular
    return d * fm


def minimize(
    x0: np.ndarray,
    evaluate: Callable[[np.ndarray, np.ndarray], np.ndarray],
    normal_equations: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    *,
    lower: np.ndarray | float | None = None,
    upper: np.ndarray | float | None = None,
    max_step: np.ndarray | float | None = None,
    n_dof: np.ndarray | float | None = None,
    stat_tol: float = 1e-2,
    rtol: float = 1e-12,
    atol: float = 0.0,
    xtol: float = 1e-12,
    x_scale: np.ndarray | float = 0.0,
    xatol: float = 0.0,
    step_atol: float = 0.0,
    max_iter: int = 100,
    mu0: float = 1e-3,
    diag_floor: float = 1e-10,
    on_iteration: Callable[[int, int], None] | None = None,
    stop: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> LMResult:
    """Bounded, batched Levenberg-Marquardt (see the module docstring).

    Parameters
    ----------
    x0 : ndarray, shape (P,) or (G, P)
        Start (inside the bounds; it is clipped into them).
    evaluate : callable
        ``evaluate(x, active) -> cost``, x of shape (G, P), active (G,) bool, cost (G,)
        (1/2 ||r||^2 for least squares). Non-finite costs count as a failed step.
    normal_equations : callable
        ``normal_equations(x, active) -> (A, g)``, shapes (G, P, P) and (G, P), at a point
        ``evaluate`` has just seen (a cache keyed on ``x`` is enough).
    lower, upper : array_like, optional
        Box bounds, broadcast to x's shape.
    max_step : array_like, optional
        Largest ``|d_i|`` of one step (the whole step is shortened).
    n_dof : array_like, optional
        Degrees of freedom of the noise variance (residuals less parameters), per group:
        enables the statistical stopping rule.
    stat_tol : float
        Gauss-Newton step, in standard errors, below which a group has converged.
    rtol, atol, xtol, x_scale
        Classical stopping tolerances (see the module docstring).
    xatol : float
        Also stop when an accepted step moved no variable by more than ``xatol`` (absolute).
    step_atol : float
        Stop, before evaluating it, when the proposed step (after bounds and the step cap)
        moves no variable by more than ``step_atol`` (absolute; status ``"xtol"``): at the
        optimum round-off makes the gain of a tiny step <= 0, and without this rule the
        group would climb the damping to ``MU_MAX`` and end as "no descent".
    max_iter : int
    mu0 : float
        Initial damping relative to the scaled diagonal.
    diag_floor : float
        Floor of the Marquardt scaling relative to its largest entry.
    on_iteration : callable, optional
        ``on_iteration(iteration, nfev)``, e.g. a progress line.
    stop : callable, optional
        ``stop(x, accepted) -> (G,) bool`` after every iteration (``accepted``: the groups
        whose step was accepted): the caller ends those groups (status ``"stopped"``), e.g.
        when a variable has stayed on a bound.

    Returns
    -------
    LMResult
    """
    single = np.ndim(x0) == 1
    x = np.array(x0, float, ndmin=2)
    G, P = x.shape
    lo = np.broadcast_to(-np.inf if lower is None else np.asarray(lower, float), x.shape)
    hi = np.broadcast_to(np.inf if upper is None else np.asarray(upper, float), x.shape)
    x = np.clip(x, lo, hi)
    cap = None if max_step is None else np.broadcast_to(np.asarray(max_step, float), x.shape)
    dof = None if n_dof is None else np.broadcast_to(np.asarray(n_dof, float), (G,))
    xs = np.broadcast_to(np.asarray(x_scale, float), x.shape)
    active = np.ones(G, bool)
    cost = np.asarray(evaluate(x, active), float).reshape(G)
    nfev, njev = 1, 1
    A, g = normal_equations(x, active)
    A, g = np.array(A, float).reshape(G, P, P), np.array(g, float).reshape(G, P)
    mu = np.full(G, float(mu0))
    nu = np.full(G, 2.0)
    status = np.full(G, "max_iter", dtype=object)
    step_std = np.full(G, np.nan)
    it = 0
    while it < max_iter:
        # variables held on a bound: at it and the descent direction -g points outwards
        held = ((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)) | (lo >= hi)
        free = ~held
        kkt = active & ~np.any(free & (g != 0), axis=1)  # zero projected gradient
        status[kkt] = "xtol"
        active &= ~kkt
        if dof is not None:  # statistical rule at the current point (free variables)
            dgn = _solve_free(A, -g, free)
            with np.errstate(all="ignore"):
                s2 = 2.0 * cost / dof
                step_std = np.sqrt(np.maximum(np.einsum("gi,gij,gj->g", dgn, A, dgn), 0) / s2)
            settled = active & (step_std < stat_tol)
            status[settled] = "statistical"
            active &= ~settled
        if not active.any():
            break
        it += 1
        if on_iteration is not None:
            on_iteration(it, nfev)
        diag = np.einsum("gii->gi", A).copy()
        diag = np.maximum(diag, diag_floor * np.max(diag, axis=1, keepdims=True))
        diag[diag <= 0] = 1.0
        Ad = A + (mu[:, None] * diag)[:, :, None] * np.eye(P)[None]
        d = _solve_free(Ad, -g, free)
        if cap is not None:
            big = np.max(np.abs(d) / cap, axis=1)
            d *= np.minimum(1.0, 1.0 / np.maximum(big, 1e-300))[:, None]
        xn = np.clip(x + d, lo, hi)
        d = np.where(active[:, None], xn - x, 0.0)
        xn = x + d
        if step_atol > 0:
            tiny = active & (np.max(np.abs(d), axis=1) <= step_atol)
            status[tiny] = "xtol"
            active &= ~tiny
            d[tiny] = 0.0
            xn = x + d
            if not active.any():
                break
        pred = -(np.sum(g * d, axis=1) + 0.5 * np.einsum("gi,gij,gj->g", d, A, d))
        cn = np.asarray(evaluate(xn, active), float).reshape(G)
        nfev += 1
        gain = cost - cn
        ok = active & np.isfinite(cn) & (gain >= 0) & np.any(d != 0, axis=1)
        with np.errstate(all="ignore"):
            rho = np.where(pred > 0, gain / pred, 0.0)
        rho = np.clip(np.nan_to_num(rho), 0.0, 1.0)
        moved = np.max(np.abs(d) / (np.abs(x) + xs + 1e-300), axis=1)
        c_old = cost.copy()
        x = np.where(ok[:, None], xn, x)
        cost = np.where(ok, cn, cost)
        mu = np.where(ok, mu * np.maximum(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), mu * nu)
        nu = np.where(ok, 2.0, nu * 2.0)
        conv_r = ok & (gain <= rtol * c_old + atol)
        conv_x = ok & ((moved < xtol) | (np.max(np.abs(d), axis=1) < xatol))
        status[conv_r & active] = "rtol"
        status[conv_x & active & ~conv_r] = "xtol"
        fail = active & ~ok & (mu > MU_MAX)
        status[fail] = "no descent"
        active &= ~(conv_r | conv_x | fail)
        if stop is not None:
            req = active & np.asarray(stop(x, ok), bool).reshape(G)
            status[req] = "stopped"
            active &= ~req
        upd = ok & active
        if upd.any():
            An, gn = normal_equations(x, upd)
            njev += 1
            An, gn = np.array(An, float).reshape(G, P, P), np.array(gn, float).reshape(G, P)
            A = np.where(upd[:, None, None], An, A)
            g = np.where(upd[:, None], gn, g)
        if not active.any():
            break
    if single:
        return LMResult(x[0], float(cost[0]), str(status[0]), it, nfev, njev,
                        float(step_std[0]))
    return LMResult(x, cost, status.astype(str), it, nfev, njev, step_std)
