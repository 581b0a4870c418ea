"""Statistical evidence of each mode in the data, in units of the noise (a likelihood-ratio
test), and the noise level itself.

For mode r of a pole-residue model (all poles, residual terms, fixed residual poles; see
:mod:`fbslab.modal.lsfd`) the drop of the residual sum of squares of FRF column c brought by
its two real residue coefficients, divided by that column's noise variance, is under the null
hypothesis "the mode is not in the data" a chi-square variable with 2 degrees of freedom per
column (Seber & Lee, *Linear Regression Analysis*, 2nd ed., sec. 4.3, the extra sum of
squares principle); summed over the columns::

    E_r = sum_c (RSS_c(without r) - RSS_c) / sigma_c^2  ~  chi2(2 n_c)

The pole itself was searched for (LSCF, refinement), which a Bonferroni correction over the
``n_f`` candidate positions in the band and two more degrees of freedom for the pole cover:
the mode is *evident* when ``E_r > chi2.isf(alpha / n_f, 2 n_c + 2)``. Pure complex Gaussian
noise then gives no mode with probability about ``1 - alpha`` per candidate.

``sigma_c^2`` is estimated robustly from the residual of the full model: for complex
Gaussian noise ``|e|^2 / sigma^2`` is exponential with median ``ln 2``, and a least-squares
fit of ``p`` real parameters to ``2 n_f`` real values leaves ``1 - p / (2 n_f)`` of the noise
energy: ``sigma_c^2 = median_k |e_ck|^2 / ln 2 / (1 - p / (2 n_f))``. The median keeps a
missed mode (a few lines of large residual) from inflating it.

The drop of RSS without recomputing the fit: with the column-scaled real design ``X = Q R``
and ``z = Q^T y``, the residual without the columns ``g`` grows by ``|| U_g^T z ||^2``,
``U_g`` an orthonormal basis of the columns ``g`` of ``R^-T`` (as in
:func:`fbslab.modal.lsfd._downdated_significance`). The basis, and the orthonormal factor
when the LSFD or the significance of the same model computed it, come from the design kept
for the pole set (:func:`fbslab.modal.lsfd._design`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from scipy.stats import chi2

from .lsfd import (
    _coordinates,
    _derivable,
    _design,
    _factor_r,
    _Q_times,
    _residual_factor,
    _scaled_fortran,
    _stacked_qr,
)
from .varpro import orthonormal_factor

__all__ = ["evidence", "evidence_threshold", "noise_variance", "EVIDENCE_ALPHA"]

#: False-alarm probability of the evidence test (per band, Bonferroni over its lines).
EVIDENCE_ALPHA = 1e-3


def evidence_threshold(n_lines: int, n_cols: int, alpha: float = EVIDENCE_ALPHA) -> float:
    """``chi2.isf(alpha / n_lines, 2 n_cols + 2)`` (see the module docstring)."""
    return float(chi2.isf(alpha / max(n_lines, 1), 2 * n_cols + 2))


def noise_variance(e: np.ndarray, n_params: int) -> np.ndarray:
    """Robust noise variance per column from a complex residual ``e`` (n_f, n_c)."""
    return _noise_variance(np.real(e), np.imag(e), n_params)


def _noise_variance(re: np.ndarray, im: np.ndarray, n_params: int) -> np.ndarray:
    """:func:`noise_variance` of the residual ``re + i im`` (its real and imaginary parts,
    e.g. the two halves of a stacked real residual: no complex copy): ``|e|^2`` as ``re^2 +
    im^2`` (not through the modulus, a hypot per entry)."""
    n_f = re.shape[0]
    shrink = max(1.0 - n_params / (2.0 * n_f), 0.05)
    e2 = np.square(re)
    e2 += np.square(im)
    return np.median(e2, axis=0) / np.log(2.0) / shrink


#: Largest condition number of the column-scaled design for which :func:`evidence` factors
#: its Gram matrix (``R = chol(P^T P)``: ``eps GRAM_COND_MAX^2 = 2e-8`` relative error in
#: ``R``, far below what the test resolves); beyond it the orthonormal factor is used.
GRAM_COND_MAX = 1e4


def _gram_factor(Ns: np.ndarray) -> np.ndarray | None:
    """Upper Cholesky factor ``R`` of a scaled Gram matrix ``Ns = R^T R`` when ``cond(R) <=
    GRAM_COND_MAX``, else None (Fukaya et al. 2014's first CholeskyQR pass, without the
    second: its ``O(eps cond^2)`` error is negligible there)."""
    try:
        L = np.linalg.cholesky(Ns)
    except np.linalg.LinAlgError:
        return None
    sv = np.linalg.svd(L, compute_uv=False)
    if not (sv[-1] > 0 and sv[0] / sv[-1] <= GRAM_COND_MAX):
        return None
    return np.ascontiguousarray(L.T)


def evidence(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
    fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Evidence ``E_r`` of each mode (see the module docstring) and the noise variances.

    Parameters
    ----------
    poles : ndarray, shape (m,)
        The modes tested (rad/s, Im > 0).
    omega : ndarray, shape (n_f,)
        Lines in rad/s.
    Hw : ndarray, shape (n_f, n_c)
        FRF columns (any scaling: the test is per column, in units of its own noise).
    quantity, lower, n_upper
        Residual terms of the model.
    fixed : ndarray, optional
        Residual poles kept in every model, untested.

    Returns
    -------
    E : ndarray, shape (m,)
    sigma2 : ndarray, shape (n_c,)
        Noise variance of each column (of ``Hw``).
    """
    poles = np.asarray(poles, complex)
    fixed = np.zeros(0, complex) if fixed is None else np.asarray(fixed, complex)
    m, M = poles.size, poles.size + fixed.size
    # the basis of this pole set, shared with the LSFD and significance of the same model
    # (fbslab.modal.lsfd._design); its orthonormal factor when one of them computed it
    d = _design(np.concatenate([poles, fixed]), omega, quantity, lower, n_upper)
    if d._qr is None and _derivable(d):
        _factor_r(d)  # from a kept superset's factor (the picker's significance design)
    n = Hw.shape[0]
    n_par = 2 * M + (2 if lower else 0) + 2 * n_upper  # real basis columns
    rhs = np.concatenate([Hw.real, Hw.imag], axis=0)
    R = None
    if d._qr is None:
        P = d.P
        N = P.T @ P
        sc = np.sqrt(np.diag(N))
        sc[sc == 0] = 1.0
        R = _gram_factor(N / sc[:, None] / sc[None, :])
    if R is not None:
        # well conditioned: z = Q^T y = R^-T (P/sc)^T y and the residual y - (P/sc) R^-1 z
        # from the Gram matrix, a third of the work of the orthonormal factor
        # + one step of iterative refinement: the residual is small against the data (high
        # SNR), and its error, O(eps cond^2 ||y||) after the normal equations, is O(eps cond
        # ||y||) after one correction (Bjorck, *Numerical Methods for Least Squares Problems*,
        # 1996, sec. 2.9)
        z = sla.solve_triangular(R, (P.T @ rhs) / sc[:, None], trans="T", lower=False)
        e = rhs - P @ (sla.solve_triangular(R, z, lower=False) / sc[:, None])
        dz = sla.solve_triangular(R, (P.T @ e) / sc[:, None], trans="T", lower=False)
        z += dz
        e -= P @ (sla.solve_triangular(R, dz, lower=False) / sc[:, None])
    else:
        if d._qr is None:  # CholeskyQR2 (Householder fallback), kept with the design
            Q, R, _ = orthonormal_factor(_scaled_fortran(d.P, d.sc))
            d._qr = (Q, R, None)
        R = d.R
        z = _coordinates(d, Hw, rhs)  # Q^T rhs, shared with the significance of the model
        e = rhs - _Q_times(d, z)  # (a derived factor applied without forming it)
    sigma2 = _noise_variance(e[:n], e[n:], n_par)
    sigma2 = np.where(sigma2 > 0, sigma2, np.finfo(float).tiny)
    E = np.zeros(m)
    # R^-T by triangular inversion: on an ill-conditioned design (nearly collinear poles) the
    # marginal RSS drops it gives are inaccurate but small, which is all the test needs
    d = np.abs(np.diag(R))
    Rr = R + np.diag(np.where(d < 1e-14 * d.max(), 1e-14 * d.max(), 0.0))
    W = sla.solve_triangular(Rr, np.eye(R.shape[0]), lower=False).T
    # one 2-column projection per mode, the QRs stacked (the same factorisations)
    Us = _stacked_qr(W, [[r, M + r] for r in range(m)])
    for r in range(m):  # modes (not lines)
        E[r] = float(np.sum((Us[r].T @ z) ** 2 / sigma2[None, :]))
    return E, sigma2


def solo_evidence(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    sigma2: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
) -> np.ndarray:
    """Evidence of each pole alone with the residual terms (no other mode), vectorised.

    ``sum_c ||P_r y_c||^2 / sigma_c^2`` with ``P_r`` the projector on the two basis columns
    of pole r after the residual terms are projected out. A pole whose solo evidence is below
    the threshold explains nothing even with the whole band to itself.

    Returns
    -------
    ndarray, shape (m,)
    """
    poles = np.asarray(poles, complex)
    m = poles.size
    # the columns of basis(poles, ..., False, 0) and basis([], ..., lower, n_upper): those of
    # the design of the poles with the residual terms, shared with evidence() when it tested
    # the same poles (fbslab.modal.lsfd._design; the same numbers, column by column)
    d = _design(poles, omega, quantity, lower, n_upper)
    rhs = np.concatenate([Hw.real, Hw.imag], axis=0)
    n_res = (2 if lower else 0) + 2 * n_upper
    if d._qr is None and _derivable(d):
        _factor_r(d)  # from a kept superset (the evidence's design of the same poles)
    if d._qr is not None:
        # the design factored, P / sc = Q R (columns: the poles', then the residual terms):
        # g_r = Q R_r, the residual terms' span is Q V with V = orth(R_res), so the projected
        # pair is Q (I - V V^T) R_r and g_r'^T y' = ((I - V V^T) R_r)^T z, z = Q^T y (kept
        # with the design for these data, e.g. by evidence()): p x p work, no pass over the
        # lines (the same numbers as the projection below to O(eps) of the pole's columns)
        R = d.R
        Pm = R[:, :2 * m]
        if n_res:
            V = np.linalg.qr(R[:, 2 * m:])[0]
            Pm = Pm - V @ (V.T @ Pm)
        zc = _coordinates(d, Hw, rhs)
    else:
        Pm = d.P[:, :2 * m] / d.sc[:2 * m]
        if n_res:
            Qr = _residual_factor(d)  # orthonormal factor of the residual-term columns, kept
            Pm -= Qr @ (Qr.T @ Pm)  # (Pm is a new array: in place)
            rhs -= Qr @ (Qr.T @ rhs)
        zc = rhs
    # G2[r] = g_r^T g_r and b[r] = g_r^T y with g_r = [Pm[:, r], Pm[:, m + r]] (2n x 2):
    # column dot products and one matrix product (no einsum over the lines)
    a2 = np.einsum("ki,ki->i", Pm, Pm)
    ab = np.einsum("ki,ki->i", Pm[:, :m], Pm[:, m:])
    G2 = np.empty((m, 2, 2))
    G2[:, 0, 0], G2[:, 1, 1] = a2[:m], a2[m:]
    G2[:, 0, 1] = G2[:, 1, 0] = ab
    Pb = Pm.T @ zc  # (2m, n_c)
    b = np.stack([Pb[:m], Pb[m:]], axis=1)  # (m, 2, n_c)
    G2 = G2 + 1e-14 * np.trace(G2, axis1=1, axis2=2)[:, None, None] * np.eye(2)
    x = np.linalg.solve(G2, b)
    return np.einsum("mac,mac,c->m", b, x, 1.0 / sigma2)


def drop_unevident(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
    fixed: np.ndarray | None = None,
    alpha: float = EVIDENCE_ALPHA,
    factor: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Backward elimination of the modes without evidence (the weakest first, then retest),
    after the poles without :func:`solo_evidence` are dropped at once.

    Returns
    -------
    keep : ndarray of bool, shape (m,)
    E : ndarray, shape (m,)
        Evidence in the final model (kept modes) or when eliminated (the others).
    threshold : float
        ``factor * evidence_threshold(n_f, n_c, alpha)``.
    """
    poles = np.asarray(poles, complex)
    thr = factor * evidence_threshold(omega.size, Hw.shape[1], alpha)
    keep = np.ones(poles.size, bool)
    E = np.full(poles.size, np.nan)
    e_all = None
    if poles.size > 1:
        # first the poles that explain nothing even alone (noise poles), all at once
        e_all, s2 = evidence(poles, omega, Hw, quantity, lower, n_upper, fixed)
        E = solo_evidence(poles, omega, Hw, s2, quantity, lower, n_upper)
        keep = E >= thr
    while keep.any():  # one round per eliminated mode
        idx = np.flatnonzero(keep)
        if e_all is not None and idx.size == poles.size:
            e_k = e_all  # the same model as the first evidence: not computed twice
        else:
            e_k, _ = evidence(poles[idx], omega, Hw, quantity, lower, n_upper, fixed)
        e_all = None
        E[idx] = e_k
        k = int(np.argmin(e_k))
        if e_k[k] >= thr:
            break
        keep[idx[k]] = False
    return keep, E, thr
