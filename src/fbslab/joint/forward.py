"""Forward (model-updating) joint identification with errors in all FRFs.

Instead of inverting noisy FRFs line by line, the joint parameters ``theta`` are found by
coupling the subsystems with the joint model and matching the measured coupled FRF:

    Y_C(Y, theta) = Y - Y B^T D B Y,   D = (I + Z_J(theta) B Y B^T)^-1 Z_J(theta)        (1)

(LM-FBS on the interface DOFs ``I = (a, b)``, de Klerk et al. 2008, eq. 27, written with
``(Y_S + Z^-1)^-1 = (I + Z Y_S)^-1 Z`` so that a stiff joint, ``Z -> inf``, stays exact; ``Y`` is
the block-diagonal uncoupled receptance on ``I``).

Errors in variables
-------------------
The subsystem FRFs are measured too: plugging noisy ``Y`` into (1) and fitting ``theta`` alone
(classical model updating) gives estimates biased at second order in the noise (the
regressors are noisy) and standard errors that ignore the subsystem noise. Measured on a
random spring-mass network with 1 % noise on every FRF (``benchmarks/joint_coverage.py``,
table 3): k 2-5 % off with error bars 40x too small, c 40-650 % off with error bars
10-60x too small, coverage of the 95 % intervals 0-14 %; weighting by the effective
(first-order propagated) variance instead still leaves c ~30 % high with error bars 5x too
small.
Here the true uncoupled receptances ``Y~`` on each line are nuisance parameters and ``theta``
and ``Y~`` are estimated together by maximum likelihood for independent circular Gaussian
noise of known variances (functional errors-in-variables model, "total least squares";
Fuller, *Measurement Error Models*, 1987, ch. 3)::

    min  sum_lines  sum |y_C - Y_C(Y~, theta)|^2 / v_C + sum |y_sub - Y~|^2 / v_sub        (2)

``Y~`` is symmetric (reciprocity) and block-diagonal over the subsystems. (2) is solved by
variable projection (Golub & Pereyra 1973, SIAM J. Numer. Anal. 10; Kaufman 1975, BIT 15):
for each trial ``theta`` the per-line nuisance problems (a few complex unknowns each) are solved
by a batched Levenberg-Marquardt over all lines at once; the outer Levenberg-Marquardt in
``theta`` (logarithms of k, c, ...; the shared driver :func:`fbslab._lm.minimize`, batched over
data sets) uses the projected Gauss-Newton matrix

    S = Re sum_lines J_t^H (I - J_x (J_x^H J_x)^-1 J_x^H) J_t,                             (3)

with ``J_x``, ``J_t`` the Jacobians of the whitened residuals in ``Y~`` and ``theta``
(holomorphic: ``dY_C = T dY T^T`` with ``T = I - Y B^T D B``; ``dY_C/dtheta = -Y B^T (I + Z Y_S)^-1
dZ (I + Y_S Z)^-1 B Y``). The coupled model (1) and its batched solves are the interface
kernels of :mod:`fbslab.coupling` (:func:`~fbslab.coupling.couple_interface`).

Standard errors
---------------
* first order (default): ``Cov(u) = S^-1 s^2 / 2`` from (3) at the optimum, ``s^2`` the
  residual variance per complex degree of freedom (1 when the noise variances are right; the
  factor 1/2 is the variance of the real and of the imaginary part of a whitened residual).
  This is the first-order covariance including the subsystem noise; :func:`profile_fits`
  checks it against the profile likelihood (:mod:`fbslab.joint.diagnostics`).
* parametric bootstrap (``bootstrap=N``): ``N`` replicate data sets drawn from the fitted
  model (``Y~``, ``theta``) plus noise of the same variances, each refitted from the estimate;
  standard errors from their spread, also their bias. Replicates are solved batched (a group
  axis in every array), in chunks bounded in memory.

``eiv=False`` gives classical model updating for comparison (``Y~`` fixed to the measured,
symmetrised subsystem FRFs, weights ``1 / v_C``, Jacobian standard errors).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _lm
from .._util import chunk_lines
from ..coupling import couple_interface, inv_lines, solve_lines
from ..errors import FitError, IllConditionedWarning
from ._records import Record
from .fit import ParamSpec
from .problem import JointData

__all__ = ["ForwardResult", "ForwardInfo", "StartScan", "Bootstrap", "forward_fit",
           "couple_interface", "profile_fits"]

#: Largest step of a log-parameter per outer iteration (a factor e^2 ~ 7.4).
MAX_LOG_STEP = 2.0
#: Effective subsystem signal-to-noise ratio below which the first-order analysis is flagged.
SNR_WARN = 3.0
#: Convergence tolerance of the nuisance solve of the fit (cost units).
INNER_ATOL = 1e-6
#: The same for the constrained fits of the profile likelihood: their statistic
#: ``2 (cost - cost_hat)`` is wanted to ~0.1, so 1e-4 per line suffices for a few hundred lines.
PROFILE_INNER_ATOL = 1e-4
#: The same for ranking the starting points of a multi-start (their costs differ by orders
#: of magnitude).
SCAN_INNER_ATOL = 1e-2
#: Restarts of the fit while its Gauss-Newton model predicts a cost decrease above
#: ``RESTART_DECREASE`` residual variances (a likelihood-ratio change of 2 x that).
MAX_RESTARTS = 4
RESTART_DECREASE = 0.05
#: Memory budget of one batched group of problems (bytes).
GROUP_BYTES = 96 * 2**20


# couple_interface, the coupled interface receptance (1) ``Y - Y B^T (I + Z B Y B^T)^-1 Z B Y``,
# is the interface kernel of fbslab.coupling (imported above, re-exported here): the forward
# model below evaluates (1) through it, with the batched solves of the same module.


@dataclass
class StartScan(Record):
    """The multi-start of :func:`forward_fit`: ``candidates`` starting points ranked by their
    cost with the nuisance solved (``costs``, None where not finite); ``best`` the one used."""

    candidates: int
    best: int
    costs: list[float | None]


@dataclass
class ForwardInfo(Record):
    """Details of a forward fit (:attr:`ForwardResult.info`).

    Attributes
    ----------
    eiv : bool
        Errors in the subsystem FRFs too (False: classical model updating).
    cost : float
        Minimised cost (2) (whitened, in noise variances).
    dof : float
        Complex degrees of freedom of the residual (residuals minus unknowns).
    n_lines, coupled_entries, subsystem_entries : int
        Lines, coupled entries per line (``(2n)^2``), measured subsystem entries per line.
    subsystem_snr : float
        Information-weighted median subsystem signal-to-noise ratio (:data:`SNR_WARN`).
    start_scan : StartScan or None
        The multi-start, when one was made.
    restarts : int
        Restarts of the Levenberg-Marquardt (:data:`MAX_RESTARTS`).
    """

    eiv: bool
    cost: float
    dof: float
    n_lines: int
    coupled_entries: int
    subsystem_entries: int
    subsystem_snr: float
    start_scan: StartScan | None
    restarts: int


@dataclass
class Bootstrap(Record):
    """Parametric bootstrap of a forward fit (:attr:`ForwardResult.bootstrap`).

    Attributes
    ----------
    n, failed : int
        Replicates drawn, and those whose refit did not converge (left out).
    std, bias : dict of str to ndarray
        Per quantity (``"k"``, ``"c"``, ...; shape (n,) or (n, n)): spread (ddof 1) of the
        converged replicates, and their mean minus the estimate.
    percentile_95 : dict of str to ndarray
        2.5 and 97.5 percentiles, shape (2, ...).
    values : dict of str to ndarray
        The replicates' values, shape (n_converged, ...).
    cov_u : ndarray, shape (P, P)
        Covariance of the fitted parameters ``u`` over the replicates.
    """

    n: int
    failed: int
    std: dict[str, np.ndarray]
    bias: dict[str, np.ndarray]
    percentile_95: dict[str, np.ndarray]
    values: dict[str, np.ndarray]
    cov_u: np.ndarray


@dataclass
class ForwardResult:
    """Result of :func:`forward_fit`.

    Attributes
    ----------
    u : ndarray, shape (P,)
        Fitted parameters (log k, log c, ...; see :class:`~fbslab.joint.fit.ParamSpec`).
    cov_u : ndarray, shape (P, P)
        Profile covariance of ``u`` (scaled by ``residual_variance``).
    values, std : dict
        Parameter values and profile standard errors.
    residual_variance : float
        ``s^2`` per complex degree of freedom.
    Y_fit : ndarray, shape (n_freq, 2n, 2n)
        Fitted uncoupled interface receptances ``Y~`` (denoised subsystems).
    iterations : int
        Outer Levenberg-Marquardt iterations (all restarts).
    converged : bool
    bootstrap : Bootstrap or None
        The parametric bootstrap, when asked for.
    info : ForwardInfo
        Cost, degrees of freedom, sizes, subsystem SNR, multi-start, restarts.
    """

    u: np.ndarray
    cov_u: np.ndarray
    values: dict[str, np.ndarray]
    std: dict[str, np.ndarray]
    residual_variance: float
    Y_fit: np.ndarray
    iterations: int
    converged: bool
    bootstrap: Bootstrap | None = None
    info: ForwardInfo | None = None


class _Problem:
    """Problem (2) for G independent groups (data sets) sharing lines and structure."""

    def __init__(self, omega: np.ndarray, yC: np.ndarray, vC: np.ndarray, ys: np.ndarray,
                 vs: np.ndarray, owners: list[int], spec: ParamSpec, eiv: bool) -> None:
        # yC, vC, ys, vs: (G, f, m, m)
        self.G, self.f, self.m, _ = yC.shape
        self.n = self.m // 2
        self.omega = np.broadcast_to(omega, (self.G, self.f))
        self.spec, self.eiv = spec, eiv
        m = self.m
        same = np.array([[owners[r] == owners[s] for s in range(m)] for r in range(m)])
        self.R = np.array([r for r in range(m) for s in range(r, m) if same[r, s]])
        self.C = np.array([s for r in range(m) for s in range(r, m) if same[r, s]])
        self.off = (self.R != self.C).astype(float)
        mr, ms = np.nonzero(same)
        self.mr, self.ms = mr, ms
        emap = {(r, s): e for e, (r, s) in enumerate(zip(self.R, self.C))}
        self.Map = np.zeros((mr.size, self.R.size))
        for k, (r, s) in enumerate(zip(mr, ms)):
            self.Map[k, emap[(min(r, s), max(r, s))]] = 1.0
        L = self.G * self.f
        self.yC = yC.reshape(L, m, m)
        self.sC = 1.0 / np.sqrt(vC.reshape(L, m, m))
        self.ys = ys.reshape(L, m, m)[:, mr, ms]
        self.ss = 1.0 / np.sqrt(vs.reshape(L, m, m)[:, mr, ms])
        self.dsub = (self.ss**2) @ self.Map      # (L, E) diagonal of J_sub^H J_sub
        self.E = self.R.size
        self.Bm = np.concatenate([np.eye(self.n), -np.eye(self.n)], axis=1)
        #: Convergence tolerance of the per-line nuisance solve (cost units, i.e. noise
        #: variances): a line stops when its cost decreases by less.
        self.inner_atol = INNER_ATOL

    # ------------------------------------------------------------------ structure
    def x0(self) -> np.ndarray:
        """Nuisance start: the measured subsystem entries, symmetrised, (L, E)."""
        x = (self.ys @ self.Map) / self.Map.sum(axis=0)
        return x

    def Y(self, x: np.ndarray) -> np.ndarray:
        Y = np.zeros((x.shape[0], self.m, self.m), complex)
        Y[:, self.R, self.C] = x
        Y[:, self.C, self.R] = x
        return Y

    def _group_sum(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(self.G, self.f, *a.shape[1:]).sum(axis=1)

    # ------------------------------------------------------------------ evaluation
    def impedance(self, u: np.ndarray, derivatives: bool = False):
        """``Z`` per line (L, n, n) of the group parameters ``u`` (G, P), and ``dZ`` (P, L, n, n)."""
        n = self.n
        if derivatives:
            Zg, dZg = self.spec.impedance(u, self.omega, derivatives=True)
            return Zg.reshape(-1, n, n), dZg.reshape(dZg.shape[0], -1, n, n)
        return self.spec.impedance(u, self.omega).reshape(-1, n, n), None

    def evaluate(self, x: np.ndarray, Z: np.ndarray, jac: str = "", dZ: np.ndarray | None = None,
                 idx: np.ndarray | None = None) -> dict[str, Any]:
        """Residuals (and Jacobians: ``jac`` containing "x" and/or "t") on the lines ``idx``
        (all lines if None); ``x`` and ``Z`` hold those lines only."""
        n, m = self.n, self.m
        sel = slice(None) if idx is None else idx
        yC, sC, ys, ss = self.yC[sel], self.sC[sel], self.ys[sel], self.ss[sel]
        Y = self.Y(x)
        eye = np.eye(n)
        with np.errstate(all="ignore"):
            YC, GO, YS, Lm, D = couple_interface(Y, Z, inverse=True)
            GOt = np.swapaxes(GO, 1, 2)
            rc = (yC - YC) * sC
            rs = (ys - x @ self.Map.T) * ss
            cost = np.sum(np.abs(rc) ** 2, axis=(1, 2)) + np.sum(np.abs(rs) ** 2, axis=1)
        out: dict[str, Any] = {"rc": rc, "rs": rs, "cost": np.where(np.isfinite(cost), cost, np.inf)}
        if "x" in jac:
            T = np.eye(m) - GO @ D @ self.Bm
            tR, tC = T[:, :, self.R], T[:, :, self.C]
            dY = tR[:, :, None, :] * tC[:, None, :, :] \
                + self.off * (tC[:, :, None, :] * tR[:, None, :, :])
            out["Jc"] = -(dY * sC[..., None]).reshape(-1, m * m, self.E)
        if "t" in jac:
            assert dZ is not None
            Rm = inv_lines(eye + YS @ Z)
            A = GO @ Lm
            Bt = Rm @ GOt
            P = dZ.shape[0]
            Jt = np.empty((Z.shape[0], m * m, P), complex)
            for q in range(P):
                dz = dZ[q] if idx is None else dZ[q][idx]
                Jt[:, :, q] = ((A @ dz @ Bt) * sC).reshape(-1, m * m)
            out["Jt"] = Jt
        return out

    def grad_x(self, ev: dict[str, Any], idx: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """``A = J_x^H J_x`` (L, E, E) and ``g = J_x^H r`` (L, E) on the lines ``idx``."""
        sel = slice(None) if idx is None else idx
        Jc = ev["Jc"]
        JcH = np.conj(np.swapaxes(Jc, 1, 2))
        A = JcH @ Jc
        A[:, np.arange(self.E), np.arange(self.E)] += self.dsub[sel]
        g = (JcH @ ev["rc"].reshape(-1, self.m * self.m, 1))[..., 0] \
            - (self.ss[sel] * ev["rs"]) @ self.Map
        return A, g

    # ------------------------------------------------------------------ inner solve
    def inner(self, x: np.ndarray, Z: np.ndarray, base: np.ndarray | None = None,
              iters: int = 100, atol: float | None = None) -> np.ndarray:
        """Per-line Levenberg-Marquardt on the nuisance for fixed ``Z`` (per line).

        Nielsen's damping update (Madsen, Nielsen & Tingleff 2004, *Methods for non-linear
        least squares problems*, sec. 3.2): ``lam *= max(1/3, 1 - (2 rho - 1)^3)`` on success,
        ``lam *= nu, nu *= 2`` on failure, ``rho`` the ratio of actual to predicted decrease;
        Marquardt scaling by the running maximum of ``diag(J^H J)``. Only the lines not yet
        converged (decrease below ``atol``, i.e. 1e-6 of one noise variance) are evaluated.
        ``x`` and ``Z`` hold the lines ``base`` (global indices; all lines if None).
        Lines near a coupled resonance, where the coupled FRF pins the nuisance down along a
        narrow curved valley, need the most iterations; most lines converge in 2-4.
        """
        if not self.eiv:
            return x
        atol = self.inner_atol if atol is None else atol
        x = x.copy()
        L, E = x.shape[0], self.E
        base = np.arange(L) if base is None else np.asarray(base)
        act = np.arange(L)
        ev = self.evaluate(x, Z, "x", idx=base)
        A, g = self.grad_x(ev, base)
        dmax = np.real(np.einsum("lii->li", A))
        lam = np.full(L, 1e-3)
        nu = np.full(L, 2.0)
        eyeE = np.eye(E)
        for _ in range(iters):
            Ad = A + (lam[act, None] * dmax)[:, :, None] * eyeE
            dx = -solve_lines(Ad, g[..., None])[..., 0]
            pred = -2 * np.real(np.sum(np.conj(g) * dx, axis=1)) \
                - np.real(np.einsum("li,lij,lj->l", np.conj(dx), A, dx))
            ev2 = self.evaluate(x[act] + dx, Z[act], "x", idx=base[act])
            gain = ev["cost"] - ev2["cost"]
            with np.errstate(all="ignore"):
                rho = gain / np.where(pred > 0, pred, np.inf)
            ok = np.isfinite(ev2["cost"]) & (gain > 0) & np.isfinite(dx).all(axis=1)
            xa = x[act]
            xa[ok] = xa[ok] + dx[ok]
            x[act] = xa
            for key in ("rc", "rs", "Jc", "cost"):
                ev[key][ok] = ev2[key][ok]
            la, na = lam[act], nu[act]
            lam[act] = np.where(ok, la * np.maximum(1 / 3, 1 - (2 * np.clip(rho, 0, 1) - 1) ** 3),
                                la * na)
            nu[act] = np.where(ok, 2.0, na * 2)
            conv = (ok & (gain < atol + 1e-12 * ev["cost"])) | (lam[act] > 1e16)
            keep = ~conv
            if not np.any(keep):
                break
            act = act[keep]
            ev = {k: v[keep] for k, v in ev.items()}
            A, g = self.grad_x(ev, base[act])
            dmax = np.maximum(dmax[keep], np.real(np.einsum("lii->li", A)))
        return x

    # ------------------------------------------------------------------ outer pieces
    def schur(self, x: np.ndarray, u: np.ndarray, per_line: bool = False
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
        """Projected Gauss-Newton matrix S (G, P, P), gradient g (G, P) of (3), the cost per
        group (G,) and the linearised nuisance update ``dx = -(a + B du)`` as ``(a, B)`` (the
        Gauss-Newton step of the nuisance that goes with a step ``du``), or None."""
        Z, dZ = self.impedance(u, derivatives=True)
        ev = self.evaluate(x, Z, "xt" if self.eiv else "t", dZ=dZ)
        Jt = ev["Jt"]
        JtH = np.conj(np.swapaxes(Jt, 1, 2))
        rc = ev["rc"].reshape(-1, self.m * self.m, 1)
        S = np.real(JtH @ Jt)
        g = np.real(JtH @ rc)[..., 0]
        if self.eiv:
            A, gx = self.grad_x(ev)
            K = np.conj(np.swapaxes(ev["Jc"], 1, 2)) @ Jt        # J_x^H J_t (L, E, P)
            rhs = np.concatenate([K, gx[..., None]], axis=2)
            sol = solve_lines(A, rhs)
            KH = np.conj(np.swapaxes(K, 1, 2))
            S = S - np.real(KH @ sol[..., :-1])
            g = g - np.real((KH @ sol[..., -1:])[..., 0])
            lin = (sol[..., -1], sol[..., :-1])
        else:
            lin = None
        if per_line:
            return S, g, ev["cost"], lin
        return self._group_sum(S), self._group_sum(g), self._group_sum(ev["cost"]), lin

    def cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        Z, _ = self.impedance(u)
        return self._group_sum(self.evaluate(x, Z)["cost"])

    def dof(self) -> float:
        """Complex degrees of freedom per group."""
        n_res = self.f * (self.m * self.m + self.mr.size)
        n_unk = (self.f * self.E if self.eiv else 0) + 0.5 * self.spec.size
        return float(n_res - n_unk)

    # ------------------------------------------------------------------ outer solve
    def solve(self, u0: np.ndarray, x0: np.ndarray, iters: int = 60, rtol: float = 1e-10,
              fixed: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """Variable-projection LM for every group; returns u, x, S, cost, converged, iters.

        The shared bounded Levenberg-Marquardt driver :func:`fbslab._lm.minimize`, batched
        over the groups, on the reduced cost (the nuisance re-solved for each trial ``u``,
        warm-started; :class:`_Outer`) with the projected Gauss-Newton matrix (3): Nielsen's
        damping rule (Madsen, Nielsen & Tingleff 2004, eq. 2.21) on the model
        ``cost + 2 g^T du + du^T S du``; Marquardt scaling floored at 1e-10 of the largest
        diagonal entry (a parameter the data do not determine, e.g. the damper of a near-rigid
        joint, would otherwise get an undamped, huge step and the step cap would shrink the
        whole step to nothing: a false convergence); log-parameter steps capped at
        ``MAX_LOG_STEP``; a group stops when an accepted step gains less than
        ``rtol cost + 1e-8`` noise variances per residual, or moves no log-parameter by more than
        1e-9. ``fixed`` (G, P) bool holds parameters of each group at their start (the
        constrained fits of a profile likelihood: ``lower == upper``)."""
        G, P = self.G, self.spec.size
        u = np.array(u0, float).reshape(G, P)
        lower = upper = None
        if fixed is not None:
            lower = np.where(fixed, u, -np.inf)
            upper = np.where(fixed, u, np.inf)
        atol = 1e-8 * self.f * (self.m * self.m + self.mr.size)
        cb = _Outer(self, x0, fixed)
        res = _lm.minimize(u, cb.evaluate, cb.normal_equations, lower=lower, upper=upper,
                           max_step=MAX_LOG_STEP, rtol=rtol, atol=0.5 * atol, xtol=0.0,
                           xatol=1e-9, step_atol=1e-9, max_iter=iters, mu0=1e-3,
                           diag_floor=1e-10)
        u = np.asarray(res.x, float).reshape(G, P)
        x = cb.finish(u)
        S, _, cost, _ = self.schur(x, u)
        converged = np.isin(np.asarray(res.status).reshape(G), ("rtol", "xtol", "statistical"))
        return u, x, S, cost, converged, int(res.iterations)


class _Outer:
    """The callbacks of :func:`fbslab._lm.minimize` for the outer problem of
    :meth:`_Problem.solve`: the reduced cost ``min_x cost(x, u)`` of each group (the nuisance
    ``x`` re-solved for every trial ``u``, warm-started from its linearised response) and the
    projected Gauss-Newton matrix (3). ``_lm`` minimises ``cost / 2`` with the model
    ``g^T d + d^T S d / 2``, i.e. today's ``cost + 2 g^T d + d^T S d`` halved.

    The nuisance of a trial is committed when ``_lm`` accepts it: in ``normal_equations`` (the
    accepted groups that go on iterating), and at the end for the groups whose last accepted
    trial is the result (``_lm`` makes no call for them)."""

    def __init__(self, prob: _Problem, x0: np.ndarray, fixed: np.ndarray | None) -> None:
        self.p, self.fixed = prob, fixed
        self.x = x0                      # committed nuisance (L, E)
        self.u: np.ndarray | None = None  # committed parameters (G, P)
        self.lin = None
        self.trial: tuple[np.ndarray, np.ndarray] | None = None
        self.start: tuple[np.ndarray, np.ndarray, Any] | None = None

    def evaluate(self, u: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Reduced cost / 2 of the trial ``u`` (G, P) of the ``active`` groups (G,)."""
        p = self.p
        Z2 = p.impedance(u)[0]
        if self.u is None:  # the start: solve the nuisance there; its normal equations follow
            x2 = p.inner(self.x, Z2)
            S, g, cost, lin = p.schur(x2, u)
            self.start = (S, g, lin)
            self.trial = (u.copy(), x2)
            return 0.5 * cost
        x, lin = self.x, self.lin
        du = np.where(active[:, None], u - self.u, 0.0)
        x2 = x.copy()
        if lin is not None:  # linearised nuisance response as the warm start
            dul = np.repeat(du, p.f, axis=0)
            step = -(lin[0] + (lin[1] @ dul[..., None].astype(complex))[..., 0])
            x2 = np.where(np.isfinite(step).all(axis=1)[:, None], x + step, x)
        lines = np.repeat(active, p.f)
        if np.any(lines):
            li = np.flatnonzero(lines)
            start = x2[li]
            c_lin = p.evaluate(start, Z2[li], idx=li)["cost"]
            c_old = p.evaluate(x[li], Z2[li], idx=li)["cost"]
            start = np.where((c_lin <= c_old)[:, None], start, x[li])
            x2[li] = p.inner(start, Z2[li], li)
        self.trial = (u.copy(), x2)
        return 0.5 * p._group_sum(p.evaluate(x2, Z2)["cost"])

    def commit(self, mask: np.ndarray) -> None:
        assert self.trial is not None
        ut, xt = self.trial
        okl = np.repeat(mask, self.p.f)
        self.x = np.where(okl[:, None], xt, self.x)
        self.u = ut.copy() if self.u is None else np.where(mask[:, None], ut, self.u)

    def normal_equations(self, u: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.commit(mask)
        if self.start is not None:  # at the start point, computed with its cost
            (S, g, lin), self.start = self.start, None
        else:
            S, g, _, lin = self.p.schur(self.x, self.u)
        if lin is not None:
            if self.lin is None:
                self.lin = lin
            else:
                okl = np.repeat(mask, self.p.f)
                self.lin = (np.where(okl[:, None], lin[0], self.lin[0]),
                            np.where(okl[:, None, None], lin[1], self.lin[1]))
        if self.fixed is not None:
            S, g = _hold(S, g, self.fixed)
        return S, g

    def finish(self, u: np.ndarray) -> np.ndarray:
        """Commit the last trial of the groups whose result it is; the final nuisance."""
        if self.trial is not None:
            last = np.all(u == self.trial[0], axis=1) & np.any(u != self.u, axis=1)
            if np.any(last):
                self.commit(last)
        return self.x


def _hold(S: np.ndarray, g: np.ndarray, fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton matrix and gradient with the ``fixed`` (G, P) parameters held: their rows
    and columns of ``S`` replaced by the identity, their gradient by 0 (so their step is 0)."""
    S, g = S.copy(), np.where(fixed, 0.0, g)
    keep = ~fixed
    S *= keep[:, :, None] & keep[:, None, :]
    P = S.shape[-1]
    S[:, np.arange(P), np.arange(P)] += fixed
    return S, g


# ====================================================================== public entry
def _blocks(data: JointData):
    I = data.interface
    C = data.coupled_block(I, I)
    S = data.side_block(I)
    owners = [data.owner(x) for x in I]
    return C, S, owners


def forward_fit(
    data: JointData,
    spec: ParamSpec,
    u0: np.ndarray,
    *,
    eiv: bool = True,
    bootstrap: int = 0,
    seed: int = 0,
    max_iter: int = 60,
    starts: list[np.ndarray] | None = None,
) -> ForwardResult:
    """Maximum-likelihood joint parameters from all FRFs (module docstring).

    Parameters
    ----------
    data : JointData
        Interface blocks: the coupled FRF and the subsystems on ``I = (a, b)`` (outputs and
        inputs).
    spec : ParamSpec
        Joint model; ``u0`` its start (from a direct estimate).
    eiv : bool
        Errors in the subsystem FRFs too (default); False: classical model updating.
    bootstrap : int
        Parametric bootstrap replicates (0: none).
    seed : int
        Seed of the bootstrap noise (``numpy.random.default_rng``).
    max_iter : int
        Outer iterations.
    starts : list of ndarray, optional
        Other starting points; the one of lowest cost (nuisance solved) is used.

    Returns
    -------
    ForwardResult
    """
    C, Sb, owners = _blocks(data)
    f, m = C.data.shape[0], C.data.shape[1]
    omega = data.omega
    prob = _Problem(omega, C.data[None], C.var[None], Sb.data[None], Sb.var[None], owners, spec,
                    eiv)
    x0 = prob.x0()
    scanned = None
    if starts is not None and len(starts):
        # multi-start: the reduced cost (nuisance solved) of each candidate; keep the best
        cands = [np.asarray(u0, float)] + [np.asarray(c, float) for c in starts]
        costs = []
        for c in cands:  # ranking only: a loose nuisance solve (SCAN_INNER_ATOL) suffices
            xc = prob.inner(x0, prob.impedance(c[None])[0], iters=8, atol=SCAN_INNER_ATOL)
            costs.append(float(prob.cost(xc, c[None])[0]))
        best = int(np.nanargmin(np.where(np.isfinite(costs), costs, np.inf)))
        scanned = StartScan(len(cands), best, [c if np.isfinite(c) else None for c in costs])
        u0 = cands[best]
    u, x, S, cost, conv, it = prob.solve(u0[None], x0, iters=max_iter)
    restarts = 0
    for restarts in range(1, MAX_RESTARTS + 1):  # noqa: B007 - the count is reported
        # A Levenberg-Marquardt run can stop on a tiny gain of a heavily damped step (or on
        # an inexact nuisance) away from the optimum: restart while the Gauss-Newton model
        # still predicts a decrease of the cost by more than RESTART_DECREASE.
        _, g_end, _, _ = prob.schur(x, u)
        dec = float(g_end[0] @ solve_lines(S[0], g_end[0][:, None])[:, 0])
        if not dec > RESTART_DECREASE * max(float(cost[0]) / prob.dof(), 1e-300):
            restarts -= 1
            break
        u, x, S, cost, conv, it2 = prob.solve(u, x, iters=max_iter)
        it += it2
    u, S = u[0], S[0]
    s2 = float(cost[0] / prob.dof())
    # Real least squares on the stacked (Re, Im) whitened residuals, each of variance 1/2
    # (circular noise, E|r|^2 = 1): its Gauss-Newton matrix is S = Re J^H J, so
    # Cov(u) = (1/2) S^-1 s^2 (Seber & Wild 1989, Nonlinear Regression, eq. 2.21, with
    # sigma^2 = s^2 / 2 per real residual).
    cov = inv_lines(S) * (0.5 * s2)
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) < 0):
        raise FitError("forward fit: the joint parameters are not identifiable from these data "
                       "(singular Gauss-Newton matrix); narrow the band or simplify the model")
    if not conv[0]:
        warnings.warn(f"forward fit: not converged after {it} iterations", IllConditionedWarning,
                      stacklevel=2)
    sd_log = np.sqrt(np.diag(cov))
    weak = [spec.labels(data.pairs)[e] for e, (_, _, _, kind) in enumerate(spec.entries)
            if kind == "log" and sd_log[e] > 1.0]
    if weak:
        warnings.warn("forward fit: " + ", ".join(weak) + " barely identifiable (relative "
                      "standard error > 100 %): the coupled FRFs hardly depend on it in this band",
                      IllConditionedWarning, stacklevel=2)
    Y_fit = prob.Y(x).reshape(f, m, m)
    snr = _subsystem_snr(prob, x, u)
    if eiv and snr < SNR_WARN:
        warnings.warn(
            f"forward fit: the subsystem FRFs are noise-dominated on the lines that carry the "
            f"joint information (effective signal-to-noise ratio {snr:.2g} < {SNR_WARN:g}): the "
            "first-order error bars do not hold and the estimate may be biased; lower the "
            "noise (e.g. measure accelerance), or check with bootstrap=N",
            IllConditionedWarning, stacklevel=2)
    res = ForwardResult(u, cov, spec.decode(u), spec.value_std(u, cov), s2, Y_fit, it,
                        bool(conv[0]), None,
                        ForwardInfo(eiv=eiv, cost=float(cost[0]), dof=prob.dof(),
                                    n_lines=int(f), coupled_entries=int(m * m),
                                    subsystem_entries=int(prob.mr.size), subsystem_snr=snr,
                                    start_scan=scanned, restarts=restarts))
    if bootstrap:
        res.bootstrap = _bootstrap(prob, data, C, Sb, owners, spec, u, x, int(bootstrap), seed,
                                   eiv, max_iter)
    return res


def _subsystem_snr(prob: _Problem, x: np.ndarray, u: np.ndarray) -> float:
    """Information-weighted median over lines of the subsystem signal-to-noise ratio.

    Per line: the median over the nuisance entries of ``|Y~_e| / sigma_e`` (``sigma_e`` the
    noise of the measured entry, both triangles combined); weights: the line's share of the
    diagonal of the projected Gauss-Newton matrix (3), i.e. of the information on ``theta``.
    """
    S_l, _, _, _ = prob.schur(x, u[None], per_line=True)
    d = np.einsum("lii->li", S_l)
    share = (d / np.maximum(d.sum(axis=0, keepdims=True), 1e-300)).sum(axis=1)
    snr_l = np.median(np.abs(x) * np.sqrt(prob.dsub), axis=1)
    order = np.argsort(snr_l)
    cum = np.cumsum(share[order])
    if cum[-1] <= 0:
        return float("inf")
    return float(snr_l[order][int(np.searchsorted(cum, 0.5 * cum[-1]))])


def _bootstrap(prob: _Problem, data: JointData, C, Sb, owners, spec: ParamSpec, u: np.ndarray,
               x: np.ndarray, nboot: int, seed: int, eiv: bool, max_iter: int) -> Bootstrap:
    """Parametric bootstrap: replicates from the fitted model plus noise, refitted batched."""
    rng = np.random.default_rng(seed)
    f, m = C.data.shape[0], C.data.shape[1]
    Yfit = prob.Y(x)                                    # (f, m, m)
    Z = spec.impedance(u, data.omega)
    YC = couple_interface(Yfit, Z)
    same = np.zeros((m, m), bool)
    same[prob.mr, prob.ms] = True
    per_group = 16 * f * (m * m) * max(prob.E, 1) * 6  # bytes of one replicate's arrays
    vals: list[np.ndarray] = []
    failed = 0
    for sl in chunk_lines(nboot, per_group, GROUP_BYTES):
        g = sl.stop - sl.start
        shape = (g, f, m, m)
        nC = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2.0)
        nS = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / np.sqrt(2.0)
        yC = YC[None] + np.sqrt(C.var)[None] * nC
        ys = np.where(same, Yfit[None] + np.sqrt(Sb.var)[None] * nS, 0.0)
        pb = _Problem(data.omega, yC, np.broadcast_to(C.var, shape), ys,
                      np.broadcast_to(Sb.var, shape), owners, spec, eiv)
        x0 = np.broadcast_to(x, (g, f, prob.E)).reshape(-1, prob.E) if eiv else pb.x0()
        ub, _, _, _, conv, _ = pb.solve(np.broadcast_to(u, (g, u.size)), x0.copy(),
                                        iters=max_iter)
        failed += int((~conv).sum())
        vals.append(ub[conv])
    U = np.concatenate(vals, axis=0) if vals else np.zeros((0, u.size))
    if U.shape[0] < 3:
        raise FitError(f"bootstrap: only {U.shape[0]} of {nboot} replicates converged")
    decoded = [spec.decode(ub) for ub in U]
    names = list(decoded[0])
    values = {q: np.stack([d[q] for d in decoded]) for q in names}
    est = spec.decode(u)
    return Bootstrap(
        n=int(nboot),
        failed=failed,
        std={q: values[q].std(axis=0, ddof=1) for q in names},
        bias={q: values[q].mean(axis=0) - est[q] for q in names},
        percentile_95={q: np.percentile(values[q], [2.5, 97.5], axis=0) for q in names},
        values=values,
        cov_u=np.cov(U.T) if U.shape[1] > 1 else np.atleast_2d(np.var(U, ddof=1)),
    )


def profile_fits(data: JointData, spec: ParamSpec, u: np.ndarray, Y_fit: np.ndarray,
                 starts: np.ndarray, fixed: np.ndarray, *, eiv: bool = True, iters: int = 12
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constrained refits for a profile likelihood, batched over groups.

    Parameters
    ----------
    data, spec
        As for :func:`forward_fit`.
    u : ndarray, shape (P,)
        The unconstrained optimum (unused except for shapes).
    Y_fit : ndarray, shape (n_freq, 2n, 2n)
        Its fitted nuisance (the warm start of every group).
    starts : ndarray, shape (G, P)
        Start of each group; the parameters ``fixed`` (G, P) stay at their start.
    iters : int
        Outer iterations of each constrained fit (the start is near the optimum).

    Returns
    -------
    cost : ndarray (G,)
        Minimised cost of each group (the cost of (2), so that twice its rise above the
        optimum's, over ``s^2``, is the likelihood-ratio statistic).
    u_fit : ndarray (G, P)
    converged : ndarray (G,) bool
    """
    C, Sb, owners = _blocks(data)
    f, m = C.data.shape[0], C.data.shape[1]
    G = starts.shape[0]
    E = sum(1 for r in range(m) for s_ in range(r, m) if owners[r] == owners[s_])
    per_group = 16 * f * (m * m) * max(E, 1) * 6
    costs, us, convs = [], [], []
    same = np.zeros((m, m), bool)
    for r in range(m):
        for s_ in range(m):
            same[r, s_] = owners[r] == owners[s_]
    for sl in chunk_lines(G, per_group, 2 * GROUP_BYTES):
        g = sl.stop - sl.start
        shape = (g, f, m, m)
        pb = _Problem(data.omega, np.broadcast_to(C.data, shape), np.broadcast_to(C.var, shape),
                      np.broadcast_to(np.where(same, Sb.data, 0.0), shape),
                      np.broadcast_to(Sb.var, shape), owners, spec, eiv)
        pb.inner_atol = PROFILE_INNER_ATOL
        x0 = (Y_fit[:, pb.R, pb.C][None].repeat(g, axis=0).reshape(-1, pb.E) if eiv
              else pb.x0())
        with np.errstate(all="ignore"):
            ub, _, _, cost, conv, _ = pb.solve(starts[sl], x0, iters=iters, fixed=fixed[sl])
        costs.append(cost)
        us.append(ub)
        convs.append(conv)
    return np.concatenate(costs), np.concatenate(us), np.concatenate(convs)
