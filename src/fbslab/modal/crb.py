"""Cramér-Rao bound of the poles of the output-error pole-residue model.

For FRF columns ``H_c(omega) = sum_r q (R_cr / (i omega - lambda_r) + conj(R_cr) / (i omega -
conj(lambda_r))) + residual terms + noise``, with complex Gaussian noise white over the lines
(``E |n_c|^2 = v_c``, real and imaginary parts independent, ``v_c / 2`` each), the Fisher
information of the real parameters ``theta`` is ``J^T Sigma^-1 J`` (Kay, *Fundamentals of
Statistical Signal Processing: Estimation Theory*, Prentice Hall 1993, eq. 3.31 and section
15.7 for complex data). The residues and residual terms of each column are linear nuisance
parameters; the bound on the poles is the pole block of the inverse Fisher matrix, i.e. the
inverse of the Schur complement (Kay, eq. 3.24 and problem 3.12)::

    F_poles = sum_c (2 / v_c) D_c^T (I - P_G) D_c,      Cov(lambda_hat) >= F_poles^-1

with ``G`` the real-stacked basis of :func:`fbslab.modal.lsfd.basis` (shared by the columns),
``P_G`` the projector on its span and ``D_c`` the derivative of column ``c``'s model with
respect to ``(sigma_r, omega_d,r)`` of each pole::

    d/d sigma_r  = q (R_cr a_r^2 + conj(R_cr) b_r^2),   a_r = 1 / (i omega - lambda_r)
    d/d omega_dr = i q (R_cr a_r^2 - conj(R_cr) b_r^2),  b_r = 1 / (i omega - conj(lambda_r))

It is what no unbiased estimator of that model (free residue per column, the same residual
terms) can beat; the output-error least-squares estimate (:func:`fbslab.modal.lsfd.
refine_poles`) is the maximum-likelihood one under this noise and attains it asymptotically
(Pintelon & Schoukens, *System Identification*, 2nd ed. 2012, section 9.11).
:mod:`fbslab.modal.uncertainty` is the same matrix evaluated at the fitted poles with the
noise estimated from the residual; here it is evaluated at the exact poles and residues with
the exact noise variance. With ``shape=`` the residues are rank one, ``R_r = psi_r l_r^T``
(mode shape times participation vector), and ``psi, l`` are the nuisance parameters instead
(their complex scale fixed by holding the largest entry of each ``l_r``): the bound of an
estimator that knows the physics, never above the free-residue one. ``(f_n, zeta)`` by the
exact Jacobian (:func:`fbslab.modal.uncertainty.modal_parameter_covariance`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ValidationError
from .lsfd import _q, basis
from .uncertainty import modal_parameter_covariance

__all__ = ["PoleBound", "pole_crb"]


@dataclass(frozen=True)
class PoleBound:
    """Cramér-Rao bound of the poles (see the module docstring).

    Attributes
    ----------
    covariance : ndarray, shape (m, 2, 2)
        Bound on the covariance of ``(sigma, omega_d)`` of each pole, (rad/s)^2.
    parameter_covariance : ndarray, shape (m, 2, 2)
        Bound on the covariance of ``(f_n [Hz], zeta)``.
    frequency_std_hz, damping_std : ndarray, shape (m,)
        Smallest standard errors of ``f_n`` (Hz) and ``zeta`` of an unbiased estimator.
    fisher_condition : float
        Condition number of the (equilibrated) Fisher matrix of the poles.
    joint_covariance : ndarray, shape (2 m, 2 m)
        Bound on the joint covariance of ``(sigma_1 .. sigma_m, omega_d1 .. omega_dm)``.
    """

    covariance: np.ndarray
    parameter_covariance: np.ndarray
    frequency_std_hz: np.ndarray
    damping_std: np.ndarray
    fisher_condition: float
    joint_covariance: np.ndarray


def pole_crb(
    poles: np.ndarray,
    residues: np.ndarray,
    omega: np.ndarray,
    variance: np.ndarray,
    quantity: str = "receptance",
    lower: bool = False,
    n_upper: int = 0,
    fixed: np.ndarray | None = None,
    shape: tuple[int, int] | None = None,
) -> PoleBound:
    """Cramér-Rao bound of the poles of the pole-residue model at given (exact) parameters.

    Parameters
    ----------
    poles : ndarray, shape (m,)
        Poles (rad/s, Im > 0).
    residues : ndarray, shape (n_cols, m)
        Complex residue of each pole in each FRF column (the FRF's unit times rad/s).
    omega : ndarray, shape (n_freq,)
        Lines, rad/s.
    variance : ndarray, shape (n_cols,)
        Complex noise variance ``E |n|^2`` of each column, the same on every line.
    quantity : str
        Receptance, mobility or accelerance (the factor ``q = (i omega)^k``).
    lower, n_upper : bool, int
        Residual terms of the model (mass line; stiffness polynomial of ``n_upper`` terms),
        nuisance parameters with free coefficients per column.
    fixed : ndarray, shape (k,), optional
        Further poles held fixed with free residues (residual or pseudo-poles).
    shape : (n_out, n_in), optional
        The residues of each pole constrained to rank one, ``R_r = psi_r l_r^T`` (mode shape
        times participation, columns ``c = o n_in + i`` as ``H.reshape(n_freq, -1)``): the
        bound of an estimator that knows the physics (fewer nuisance parameters, a lower
        bound). The residues given must be rank one. Default: a free residue per column.

    Returns
    -------
    PoleBound
    """
    lam = np.asarray(poles, complex).ravel()
    omega = np.asarray(omega, float).ravel()
    R = np.asarray(residues, complex)
    v = np.asarray(variance, float).ravel()
    fixed = np.zeros(0, complex) if fixed is None else np.asarray(fixed, complex).ravel()
    m = lam.size
    if R.ndim != 2 or R.shape[1] != m or v.size != R.shape[0]:
        raise ValidationError(f"pole_crb: residues shape {R.shape}, poles {m}, variance "
                              f"{v.size}: expected (n_cols, m), m, n_cols")
    if np.any(~(v > 0)):
        raise ValidationError(f"pole_crb: noise variances must be > 0, got {v.min()!r}")
    G = basis(np.concatenate([lam, fixed]), omega, quantity, lower, n_upper)
    P = np.concatenate([G.real, G.imag], axis=0)
    sc = np.linalg.norm(P, axis=0)
    Q, Rq = np.linalg.qr(P / np.where(sc > 0, sc, 1.0))
    dr = np.abs(np.diag(Rq))
    if dr.min() <= dr.max() * np.finfo(float).eps * P.shape[0]:
        raise ValidationError("pole_crb: the basis of the model is rank deficient (two equal "
                              "poles, or more terms than lines)")
    q = _q(omega, quantity)[:, None]
    a1 = 1.0 / (1j * omega[:, None] - lam[None, :])  # (n_f, m)
    b1 = 1.0 / (1j * omega[:, None] - np.conj(lam)[None, :])
    a2, b2 = a1**2, b1**2
    wgt = np.sqrt(2.0 / v)  # 1 / std of one real residual of each column
    if shape is None:
        Ra = R[None, :, :] * a2[:, None, :]  # (n_f, n_c, m)
        Rb = np.conj(R)[None, :, :] * b2[:, None, :]
        D = q[:, :, None] * np.concatenate([Ra + Rb, 1j * (Ra - Rb)], axis=2)  # (n_f, n_c, 2m)
        Dr = np.concatenate([D.real, D.imag], axis=0) * wgt[None, :, None]  # (2 n_f, n_c, 2m)
        QD = np.einsum("fp,fck->cpk", Q, Dr)
        F = np.einsum("fci,fcj->ij", Dr, Dr) - np.einsum("cpi,cpj->ij", QD, QD)
    else:
        # basis columns: Re R of the m poles and the k fixed ones, Im R of both, residual
        # terms; the nuisance span of each column is all but the m poles' own columns
        k = fixed.size
        rest = np.setdiff1d(np.arange(P.shape[1]),
                            np.concatenate([np.arange(m), m + k + np.arange(m)]))
        Pr = P[:, rest] / np.where(sc[rest] > 0, sc[rest], 1.0)
        Qr = np.linalg.qr(Pr)[0] if rest.size else np.zeros((P.shape[0], 0))
        F = _rank_one_fisher(lam, R, q, a1, b1, wgt, shape, Qr)
    F = 0.5 * (F + F.T)
    d = np.sqrt(np.abs(np.diag(F)))
    d[d == 0] = 1.0
    ew, ev = np.linalg.eigh(F / np.outer(d, d))
    cond = float(ew.max() / ew.min()) if ew.min() > 0 else float("inf")
    Finv = (ev / ew) @ ev.T / np.outer(d, d) if ew.min() > 0 else np.full_like(F, np.inf)
    idx = np.arange(m)
    cov = np.empty((m, 2, 2))
    cov[:, 0, 0] = Finv[idx, idx]
    cov[:, 0, 1] = cov[:, 1, 0] = Finv[idx, idx + m]
    cov[:, 1, 1] = Finv[idx + m, idx + m]
    pc = modal_parameter_covariance(lam, cov)
    return PoleBound(cov, pc, np.sqrt(pc[:, 0, 0]), np.sqrt(pc[:, 1, 1]), cond, Finv)


def _rank_one_fisher(lam, R, q, a1, b1, wgt, shape, Qr):
    """Fisher matrix of the poles with rank-one residues ``psi_r l_r^T`` (module docstring;
    the residual terms of each column eliminated by projection on the complement of their
    span ``Qr``), the nuisance ``psi, l`` eliminated by the Schur complement. The complex
    scale ``psi c, l / c`` is fixed by holding the largest entry of each ``l_r``."""
    n_out, n_in = shape
    m = lam.size
    if R.shape[0] != n_out * n_in:
        raise ValidationError(f"pole_crb: shape {shape} does not match {R.shape[0]} columns")
    Rm = R.T.reshape(m, n_out, n_in)
    U, sv, Vh = np.linalg.svd(Rm)
    # rank one to half the digits (exact residues of a model are rank one to round-off)
    if np.any(sv[:, 1:].max(axis=1, initial=0.0) > np.sqrt(np.finfo(float).eps) * sv[:, 0]):
        raise ValidationError("pole_crb: shape= needs rank-one residues (second singular "
                              f"value {float((sv[:, 1:].max(axis=1) / sv[:, 0]).max()):.3g} of "
                              "the first)")
    psi = U[:, :, 0] * sv[:, :1]  # (m, n_out)
    ell = Vh[:, 0, :]  # (m, n_in)
    n_p = 2 + 2 * n_out + 2 * n_in  # per pole: sigma, omega_d, psi, l (re, im)
    n_f = a1.shape[0]
    # columns of the parameters: sigma_r, omega_r first (2 m), then per pole psi and l
    off_psi = 2 * m
    F = np.zeros((m * n_p, m * n_p))
    r_idx = np.arange(m)
    for o in range(n_out):  # FRF columns (few), not lines
        for i in range(n_in):
            c = o * n_in + i
            Rc = psi[:, o] * ell[:, i]
            J = np.zeros((n_f, m * n_p), complex)
            J[:, r_idx] = q * (Rc * a1**2 + np.conj(Rc) * b1**2)
            J[:, m + r_idx] = 1j * q * (Rc * a1**2 - np.conj(Rc) * b1**2)
            base = off_psi + r_idx * (2 * n_out + 2 * n_in)
            li, pi_ = ell[:, i], psi[:, o]
            J[:, base + 2 * o] = q * (li * a1 + np.conj(li) * b1)
            J[:, base + 2 * o + 1] = 1j * q * (li * a1 - np.conj(li) * b1)
            J[:, base + 2 * n_out + 2 * i] = q * (pi_ * a1 + np.conj(pi_) * b1)
            J[:, base + 2 * n_out + 2 * i + 1] = 1j * q * (pi_ * a1 - np.conj(pi_) * b1)
            Jr = np.concatenate([J.real, J.imag], axis=0) * wgt[c]
            if Qr.shape[1]:
                Jr -= Qr @ (Qr.T @ Jr)
            F += Jr.T @ Jr
    # gauge: hold the largest entry of each l_r (re and im)
    big = np.argmax(np.abs(ell), axis=1)
    base = off_psi + r_idx * (2 * n_out + 2 * n_in) + 2 * n_out + 2 * big
    keep = np.setdiff1d(np.arange(m * n_p), np.concatenate([base, base + 1]))
    F = F[np.ix_(keep, keep)]
    k = 2 * m  # the poles come first in keep
    A, B, C = F[:k, :k], F[:k, k:], F[k:, k:]
    return A - B @ np.linalg.solve(C, B.T)
