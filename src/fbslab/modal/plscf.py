"""Poly-reference least-squares complex-frequency estimator (pLSCF, the PolyMAX family).

Right matrix-fraction model of the FRF matrix (Guillaume, Verboven, Vanlanduit, Van der
Auweraer, Peeters, "A poly-reference implementation of the least-squares complex
frequency-domain estimator", IMAC XXI, 2003; Peeters, Van der Auweraer, Guillaume, Leuridan,
"The PolyMAX frequency-domain method: a new standard for modal parameter estimation?", Shock
and Vibration 11, 2004, eqs. 1-9)::

    H(omega) = B(omega) A(omega)^-1,    B_o(omega) = sum_r Omega_r beta_or   (1 x n_i),
                                        A(omega)   = sum_r Omega_r alpha_r   (n_i x n_i),

``Omega_r = z^r``, ``z = exp(i omega dt)`` (z-domain basis, real coefficients), ``r = 0..n``.
The linearised (equation-error) cost ``sum_o sum_k |B_o - H_o A|^2`` is quadratic in the real
coefficients; eliminating the numerator coefficients ``beta_o`` gives the reduced normal
equations of the denominator (Peeters 2004, eq. 7)::

    M = sum_o (T_o - S_o^T R^-1 S_o),   R = Re(X^H X), S_o = Re(X^H Y_o), T_o = Re(Y_o^H Y_o)

with ``X[k, r] = Omega_r(omega_k)`` and ``Y_o[k, (r, i)] = -Omega_r(omega_k) H_oi(omega_k)``.
Every entry depends on ``r - r'`` only through sums ``sum_k z_k^d (...)``, computed once for
``d = -n_max..n_max`` by matrix products over the lines (no loop over lines or outputs).

All orders from one build: ``R`` is the leading block of the max-order ``R`` and the Cholesky
factor of a leading block is the leading block of the Cholesky factor, so ``W_o = L^-1 S_o``
is computed once and ``S_o^T R^-1 S_o = W_o^T W_o``; its restriction to order n is a sum over
the first n + 1 rows of ``W_o``: a cumulative sum over rows of ``K_j = sum_o W_o[j]^T W_o[j]``
gives the reduced matrix of every order.

With the highest coefficient ``alpha_n = I`` the rest solve ``M_aa alpha = -M_ab``; the poles
are the eigenvalues of the block companion matrix of ``A^T`` (so that its eigenvectors carry
the left null vectors ``l_r^T A(z_r) = 0``): ``lambda = ln(z) / dt``. Near a pole ``A^-1 ~ v
l^T / (z - z_r)``, so ``H ~ (B v) l^T``: ``l_r`` is the modal participation vector (the mode
shape at the references, up to a scalar), the shape the picker uses to tell close modes apart.

Band far from 0 Hz: the lines are shifted down (zoom) as in :mod:`fbslab.modal.poles`, and the
poles shifted back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import FitError
from ..progress import detail
from .poles import ZOOM_GAP, PoleArray, check_grid

__all__ = ["PLSCFPoles", "plscf_poles", "plscf_orders"]


@dataclass(frozen=True)
class PLSCFPoles(PoleArray):
    """Physical-half pLSCF poles of every matrix-polynomial order, flattened.

    Attributes
    ----------
    order : ndarray of int, shape (n,)
        Matrix-polynomial order of each pole (``n_i`` roots per order).
    pole : ndarray of complex, shape (n,)
        Poles in rad/s, ``Im > 0``.
    participation : ndarray of complex, shape (n, n_i)
        Unit-norm modal participation vectors (left null vectors of ``A(z_r)``).
    max_order : int
    n_roots : int
        Roots computed over all orders.
    n_inputs : int
    """

    order: np.ndarray
    pole: np.ndarray
    participation: np.ndarray
    max_order: int
    n_roots: int
    n_inputs: int


def plscf_orders(max_pairs: int, n_inputs: int) -> int:
    """Matrix-polynomial order that gives at least ``2 max_pairs`` roots with ``n_inputs``."""
    return max(1, int(np.ceil(2 * max_pairs / n_inputs)))


def _reduced_matrices(z: np.ndarray, H: np.ndarray, n_max: int):
    """Reduced normal matrices of all orders (see the module docstring).

    Parameters
    ----------
    z : ndarray, shape (n_f,)
        ``exp(i omega dt)`` of the lines.
    H : ndarray, shape (n_f, n_o, n_i)
    n_max : int

    Returns
    -------
    T : ndarray, shape ((n_max+1) n_i, (n_max+1) n_i)
    Kc : ndarray, shape (n_max+1, (n_max+1) n_i, (n_max+1) n_i)
        ``Kc[n]``: ``sum_o S_o^T R^-1 S_o`` of order n (leading block of size (n+1) n_i).
    """
    n_f, n_o, n_i = H.shape
    p1 = n_max + 1
    d = np.arange(-n_max, n_max + 1)
    Zd = z[None, :] ** d[:, None]  # (2 n_max + 1, n_f): z^d, d = -n..n
    idx = np.arange(p1)
    dd = idx[None, :] - idx[:, None] + n_max  # index of d = r - r' for [r', r]
    # R[r', r] = Re sum_k conj(z^r') z^r = Re sum_k z^(r - r')
    R = np.sum(Zd, axis=1).real[dd]
    # S_o[r', (r, i)] = -Re sum_k z^(r - r') H_oi
    SH = Zd @ H.reshape(n_f, n_o * n_i)  # (2n+1, n_o n_i)
    S = -SH.real[dd].reshape(p1, p1, n_o, n_i)  # [r', r, o, i]
    S = S.transpose(2, 0, 1, 3).reshape(n_o, p1, p1 * n_i)
    # T[(r, i), (r', i')] = Re sum_k z^(r' - r) sum_o conj(H_oi) H_oi'
    G = np.einsum("koi,koj->kij", np.conj(H), H).reshape(n_f, n_i * n_i)
    TG = (Zd @ G).real.reshape(2 * n_max + 1, n_i, n_i)
    T = TG[dd].transpose(0, 2, 1, 3).reshape(p1 * n_i, p1 * n_i)  # [r, i, r', i']
    T = 0.5 * (T + T.T)
    L = np.linalg.cholesky(R)
    W = sla.solve_triangular(L, S.transpose(1, 0, 2).reshape(p1, n_o * p1 * n_i), lower=True)
    W = W.reshape(p1, n_o, p1 * n_i)  # [j, o, col]
    K = np.einsum("joa,job->jab", W, W)
    return T, np.cumsum(K, axis=0)


def _companion_poles(M: np.ndarray, n: int, n_i: int):
    """Roots and left null vectors of the monic matrix polynomial solving ``M`` (order n)."""
    na = n * n_i
    Maa, Mab = M[:na, :na], M[:na, na:]
    try:
        alpha = -np.linalg.solve(Maa, Mab)  # (n n_i, n_i): rows (r, i), column j
    except np.linalg.LinAlgError:
        alpha = -np.linalg.lstsq(Maa, Mab, rcond=None)[0]
    # A^T(z) = sum_r alpha_r^T z^r; alpha_r = alpha[r n_i:(r+1) n_i, :]
    C = np.zeros((na, na))
    if n > 1:
        C[:-n_i, n_i:] = np.eye(na - n_i)
    C[-n_i:, :] = -alpha.reshape(n, n_i, n_i).transpose(2, 0, 1).reshape(n_i, na)
    zr, V = np.linalg.eig(C)
    return zr, V[:n_i]


def plscf_poles(
    freq: np.ndarray,
    H: np.ndarray,
    max_order: int,
    zoom: bool = True,
) -> PLSCFPoles:
    """pLSCF poles and participation vectors for matrix-polynomial orders 1 .. ``max_order``.

    Parameters
    ----------
    freq : ndarray, shape (n_f,)
        Lines in Hz, uniform, multiples of ``df``, first line > 0.
    H : ndarray, shape (n_f, n_o, n_i)
        FRFs (any quantity: the denominator does not depend on it). Scale rows (outputs) and
        columns (inputs) only: ``D_o H D_i`` is again a right fraction with the same poles;
        an entry-wise scaling is not.
    max_order : int
        Highest matrix-polynomial order (``n_i`` roots per order).
    zoom : bool
        Shift a band far from 0 Hz down first (see :mod:`fbslab.modal.poles`).

    Returns
    -------
    PLSCFPoles
    """
    H = np.asarray(H, complex)
    if H.ndim != 3 or H.shape[0] != freq.size:
        raise FitError(f"plscf: expected FRFs of shape (n_freq, n_out, n_in), got {H.shape}")
    n_f, n_o, n_i = H.shape
    df = check_grid(freq)
    if n_f * n_o < 2 * (max_order + 1):
        raise FitError(f"plscf: {n_f} lines x {n_o} outputs cannot fit order {max_order}")
    gap = max(1, int(round(ZOOM_GAP * n_f)))
    k0 = int(round(freq[0] / df)) - gap if zoom else 0
    f0 = max(k0, 0) * df
    fz = freq - f0
    dt = 1.0 / (2.0 * (fz[-1] + df))  # Nyquist just above the last line
    z = np.exp(2j * np.pi * fz * dt)
    # common scale of the data: the poles do not depend on it; keeps T and S comparable to R
    Hs = H / np.sqrt(np.mean(np.abs(H) ** 2))
    T, Kc = _reduced_matrices(z, Hs, max_order)
    orders, poles, parts = [], [], []
    n_roots = 0
    for n in range(1, max_order + 1):  # model orders (small eigenproblems), not lines
        m = (n + 1) * n_i
        Mn = T[:m, :m] - Kc[n][:m, :m]
        zr, Lr = _companion_poles(Mn, n, n_i)
        n_roots += zr.size
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log(zr) / dt
        keep = np.isfinite(lam) & (lam.imag > 0) & (np.abs(zr) > 0)
        lam = lam[keep] + 2j * np.pi * f0
        Lk = Lr[:, keep].T
        nrm = np.linalg.norm(Lk, axis=1, keepdims=True)
        Lk = Lk / np.where(nrm > 0, nrm, 1.0)
        poles.append(lam)
        parts.append(Lk)
        orders.append(np.full(lam.size, n))
        detail(f"pLSCF order {n}/{max_order}")
    return PLSCFPoles(np.concatenate(orders), np.concatenate(poles),
                      np.concatenate(parts, axis=0), int(max_order), n_roots, n_i)
