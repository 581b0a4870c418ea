"""Fast orthonormal factor of the shared variable-projection basis.

The pole refinement (:func:`fbslab.modal.lsfd.refine_poles`) is a variable-projection problem
(Golub & Pereyra, SIAM J. Numer. Anal. 10, 1973; Kaufman, BIT 15, 1975; O'Leary & Rust,
Comput. Optim. Appl. 54, 2013): for a pole set, the basis ``P = [Re G; Im G]`` (2 n_lines x
n_basis, column-scaled) is shared by every FRF column, the residues of all columns are
eliminated by one factorisation ``P = Q R`` and the residual of all columns is ``(I - Q Q^T)
Y``. The stacked (n_lines n_cols) design is never formed. What remains expensive is that one
factorisation, evaluated at every residual evaluation: single-threaded Householder QR of a tall
matrix (LAPACK ``geqrf`` + ``orgqr``) runs at a fraction of the matrix-product speed (its
panels are matrix-vector work on n_lines rows), about 10x slower here than ``P^T P``.

:func:`orthonormal_factor` computes the same factor by CholeskyQR2 (Fukaya, Nakatsukasa,
Yanagisawa & Yamamoto, ScalA 2014; Yamamoto, Nakatsukasa, Yanagisawa & Fukaya, ETNA 44, 2015):

    R1 = chol(P^T P),  Q1 = P R1^-1,  R2 = chol(Q1^T Q1),  Q = Q1 R2^-1,  R = R2 R1,

matrix products and triangular solves only. ``Q1 = P R1^-1`` spans the range of ``P + dP``
with ``||dP|| = O(eps ||P||)`` whatever the error of ``R1`` (each row is a backward-stable
triangular solve, and ``||Q1|| ~ 1``), so the projection is as accurate as Householder's; the
orthogonality error of ``Q1`` is ``O(eps cond(P)^2)`` and the second pass brings it to
``O(eps)`` when ``eps cond(P)^2 << 1`` (ETNA 2015, Theorem 3.3). (The second pass multiplies by
``R2^-1``, known to ``O(eps)`` since ``cond(R2) <= 1 + ORTH_MAX``.) Beyond ``COND_MAX``, or if a
Cholesky factorisation fails, or ``R2`` shows that the first pass lost orthogonality beyond
repair, Householder QR (``numpy.linalg.qr``) is used instead.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas, solve_triangular

__all__ = ["orthonormal_factor", "COND_MAX"]

#: Largest ``cond(P)`` (from the first Cholesky factor) handed to CholeskyQR2:
#: ``eps COND_MAX^2 = 2e-2``, the first-pass orthogonality error stays below 1.
COND_MAX = 1e7
#: Largest ``cond(R2) - 1`` accepted, i.e. ``cond(Q1) <= 1.1``: the second pass then leaves
#: an orthogonality error of ``O(eps cond(Q1)^2) = O(eps)``.
ORTH_MAX = 0.1


def _householder(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    Q, R = np.linalg.qr(P)
    return Q, R, "householder"


def orthonormal_factor(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Thin QR factorisation ``P = Q R`` of a tall real matrix by CholeskyQR2.

    Parameters
    ----------
    P : ndarray, shape (n, p), n >= p
        Real, preferably column-scaled (unit column norms).

    Returns
    -------
    Q : ndarray, shape (n, p)
        Orthonormal columns spanning the range of ``P``.
    R : ndarray, shape (p, p)
        Upper triangular, ``P = Q R`` (its signs may differ from Householder's: ``Q R`` and
        ``Q Q^T`` do not).
    method : str
        ``"cholesky-qr2"``, or ``"householder"`` when the fallback was taken.
    """
    n, p = P.shape
    if p == 0 or n < p or not np.all(np.isfinite(P)):
        return _householder(P)
    try:
        L1 = np.linalg.cholesky(P.T @ P)
    except np.linalg.LinAlgError:
        return _householder(P)
    d = np.abs(np.diag(L1))
    # cond(L1) >= max |diag| / min |diag|: a cheap lower bound, then the exact value
    if d.min() <= 0 or d.max() / d.min() > COND_MAX:
        return _householder(P)
    s1 = np.linalg.svd(L1, compute_uv=False)
    if s1[-1] <= 0 or s1[0] / s1[-1] > COND_MAX:
        return _householder(P)
    R1 = np.ascontiguousarray(L1.T)
    # Q1 = P R1^-1: BLAS trsm from the right on a column-major copy (level 3, n x p)
    Q1 = blas.dtrsm(1.0, R1, P, side=1, lower=0)
    try:
        L2 = np.linalg.cholesky(Q1.T @ Q1)
    except np.linalg.LinAlgError:
        return _householder(P)
    s2 = np.linalg.svd(L2, compute_uv=False)
    if s2[0] / s2[-1] - 1 > ORTH_MAX:
        return _householder(P)
    R2 = np.ascontiguousarray(L2.T)
    # second pass by the explicit inverse (a triangular matrix product, BLAS trmm: faster
    # than trsm, and half a gemm, on one thread): cond(R2) <= 1 + ORTH_MAX, so R2^-1 is
    # known to O(eps) and Q1 R2^-1 is as accurate (O(p eps)) as the triangular solve
    R2inv = solve_triangular(R2, np.eye(p), lower=False)
    Q = blas.dtrmm(1.0, R2inv, Q1, side=1, lower=0)  # Fortran order, like Q1
    return Q, R2 @ R1, "cholesky-qr2"
