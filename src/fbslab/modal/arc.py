"""Poly-reference LSCF on a bilinear map of s with orthogonal polynomial bases ("arc").

Why: the z-domain (p)LSCF (:mod:`fbslab.modal.plscf`) puts the Nyquist frequency just above
the last line, so its real-coefficient model ``B(z) A(z)^-1`` is real at ``z = -1``, next to
the last line, whatever the data there. A heavily damped mode near the upper band edge, whose
FRF is far from real at the last line, is then fitted with an unstable pole at the edge
instead of a stable one (the 10 %-damped case of ``benchmarks/modal_fit.py``: 172.8 Hz at
damping -2.5 % at every order, nothing stable above 140 Hz with damping > 5 %).

The variable here is the Moebius (bilinear, Tustin) image of ``s = i omega``::

    z = (c + s) / (c - s),   s = c (z - 1) / (z + 1),   c = omega_last / tan(pi / (2 m)),

(``m = NYQUIST_MARGIN``: the last line lands at the angle ``pi / m`` of the unit circle). A
Moebius map keeps rational functions rational of the same degree, so a real-coefficient
rational model in ``z`` is exactly a real-coefficient rational model in ``s`` (a lumped system
is represented exactly at its McMillan order: noise-free poles to round-off, where the
exponential map of plscf only converges with the order). It is forced real only at ``z = 1``
and ``z = -1``, i.e. at 0 Hz and at infinite frequency, as any physical FRF. The linearised
(equation-error) cost is weighted by ``|A_z(z)|^2 = |A_s(s)|^2 / |c - s|^(2n)`` (times a
constant): the growth ``|s|^(2n)`` with which a plain s-domain LSCF over-weights the top of
the band is compensated, order by order (the plain ``domain="s"`` variant, kept for
comparison, loses the low modes of that case and gives 1e-2 errors on one reference at the
exact order, where the bilinear one gives 3e-5).

Model (right matrix fraction, as :mod:`fbslab.modal.plscf`; Guillaume et al., IMAC XXI 2003;
Peeters et al., Shock and Vibration 11, 2004, eqs. 1-9)::

    H_o = B_o A^-1,   B_o(z) = sum_r phi_r(z) beta_or (1 x n_i),
                      A(z)   = sum_r psi_r(z) alpha_r (n_i x n_i),   r = 0..n,

with real coefficients and two sets of real-coefficient polynomials orthonormal on the lines
``z_k`` (the conjugate lines implied: ``<p, q> = Re sum_k w_k conj(p(z_k)) q(z_k)``):

* numerator ``phi_r``: weight 1;
* denominator ``psi_r``: weight ``w_k = sum_{o,i} |H_oi(z_k)|^2 / n_i``, the best-conditioned
  choice for the denominator of the linearised problem (Rolain, Pintelon, Xu, Vold, "Best
  conditioned parametric identification of transfer function models in the frequency domain",
  IEEE TAC 40(11), 1995: the denominator basis orthogonal with the weight ``|H|^2``, there
  for one input; here its mean over the inputs).

Both bases come from the Arnoldi process ("Vandermonde with Arnoldi": Brubeck, Nakatsukasa,
Trefethen, SIAM Review 63(2), 2021, sec. 2): ``q_0 = sqrt(w) / ||sqrt(w)||``, ``z q_k =
sum_{j <= k+1} h_jk q_j`` (two passes of Gram-Schmidt, real coefficients ``h``), so that
``z psi_k(z) = sum_{j <= k+1} h_jk psi_j(z)`` holds as a polynomial identity. The bases are
orthonormal to round-off (``ArcPoles.basis_condition``) where the monomials ``z^r`` on a
partial arc reach a Gram condition of 1e7 at order 30 and 1e15 at order 60.

The numerator is eliminated as in :mod:`fbslab.modal.plscf` (Peeters 2004, eq. 7), with
``R = Re(X^H X) = I`` now::

    M = T - sum_o S_o^T S_o,   S_o = Re(X^H Y_o),   T = sum_o Re(Y_o^H Y_o),

``X[k, r] = phi_r(z_k)``, ``Y_o[k, (r, i)] = -psi_r(z_k) H_oi(z_k)``. Both bases are nested
(the order-n basis is the first n + 1 columns), so the reduced matrix of every order is a
leading block of ``T`` less a cumulative sum over the rows of ``S_o`` (as in plscf).

With ``alpha_n = I`` the rest solve ``M_aa alpha = -M_ab``. The roots are the eigenvalues of the
block comrade (confederate) matrix of the orthogonal basis (Barnett, "A companion matrix
analogue for orthogonal polynomials", Linear Algebra Appl. 12, 1975; for Arnoldi bases
Brubeck et al. 2021, sec. 5): with ``v(z) = [psi_0(z) I, ..., psi_{n-1}(z) I]`` and
``psi_n(z) I = A(z) - v(z) alpha'`` (``alpha'`` the stacked ``alpha_0..alpha_{n-1}``)::

    z v(z) = v(z) C + h_{n,n-1} A(z) E_n^T,   C = H_n (x) I - h_{n,n-1} alpha' E_n^T,

``H_n`` the leading n x n Hessenberg block, ``E_n`` the last block column: at a root
``l^T A(z_r) = 0`` gives ``(l^T v(z_r)) C = z_r (l^T v(z_r))``: the left eigenvectors of ``C``
give the modal participation vectors ``l`` (first block; ``psi_0`` is a constant), and
``lambda_r = c (z_r - 1) / (z_r + 1)``.

No zoom is needed (the bases are orthogonal on the band wherever it lies). Cost: the matrices
``S_o`` take ``n_o n_i`` products of ``(n+1) x n_f`` by ``n_f x (n+1)`` matrices (no loop over
lines). ``fit(..., estimator="arc")`` uses it; ``"auto"`` does not switch to it: the symptom
of the z-domain model at the edge (an unstable pole within 1 % of the last line in every upper
order) is not specific: it is there in 22 of the 32 pLSCF pole searches of
tests/test_modal.py and tests/test_modal_hard.py (16 of 24 tests), and switching on it moved
the 959 Hz mode of the measured beam to 901 Hz.

Variants for comparison (``domain=``): ``"s"`` (``s_k = i omega_k / omega_last``, no map) and
``"z"`` (the exponential map of plscf with the Nyquist frequency at ``NYQUIST_MARGIN`` times
the last line): on the 10 %-damped case the ``"z"`` variant's edge noise poles (0.1-0.9 %
damping at 161-171 Hz) are picked and spoil the refinement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FitError
from ..progress import detail
from .plscf import PLSCFPoles
from .poles import check_grid

__all__ = ["ArcPoles", "arc_poles", "arnoldi_basis", "NYQUIST_MARGIN"]

#: The last line is mapped to the angle ``pi / NYQUIST_MARGIN`` (see the module docstring): the
#: unit circle beyond it stands for the frequencies above the band. The pair of the 10 % case
#: gets one stable pole (7.7-10.8 % at orders 10-30) with 1.25.
NYQUIST_MARGIN = 1.25


@dataclass(frozen=True)
class ArcPoles(PLSCFPoles):
    """Physical-half poles of the bilinear-map orthogonal-basis pLSCF, every order, flattened.

    Same fields as :class:`fbslab.modal.plscf.PLSCFPoles` (the picker reads them alike), plus

    Attributes
    ----------
    basis_condition : float
        Condition number of the stacked real basis ``[Re X; Im X]`` of the numerator at the
        highest order (1 up to round-off: a measure of the orthogonality achieved; the
        monomials ``z^r`` of degree 40 on a half arc have a condition of 7e14).
    normal_condition : ndarray, shape (max_order,)
        Condition number of the reduced normal matrix ``M_aa`` of each order (the solve for
        the denominator coefficients; noise-free data at the exact order give roots to about
        ``eps`` times it).
    """

    basis_condition: float = 1.0
    normal_condition: np.ndarray | None = None


def arnoldi_basis(s: np.ndarray, n: int, weight: np.ndarray | None = None):
    """Real-coefficient polynomial basis orthonormal on the points ``s`` (Arnoldi).

    Inner product ``<p, q> = Re sum_k w_k conj(p(s_k)) q(s_k)`` (the conjugate points implied).

    Parameters
    ----------
    s : ndarray of complex, shape (n_f,)
        Points (here the mapped lines ``z_k``).
    n : int
        Highest degree.
    weight : ndarray, shape (n_f,), optional
        Positive weights ``w_k`` (default 1).

    Returns
    -------
    Q : ndarray of complex, shape (n_f, n + 1)
        ``sqrt(w_k) p_r(s_k)``: orthonormal columns under ``Re(x^H y)``.
    Hh : ndarray, shape (n + 2, n + 1)
        Hessenberg recurrence ``s p_k = sum_j Hh[j, k] p_j`` (real); row ``n + 1`` is that of
        the degree-(n+1) polynomial, which is not returned.
    """
    sw = np.ones(s.size) if weight is None else np.sqrt(np.asarray(weight, float))
    Q = np.zeros((s.size, n + 2), complex)
    Hh = np.zeros((n + 2, n + 1))
    Q[:, 0] = sw / np.linalg.norm(sw)
    for k in range(n + 1):  # polynomial degrees (not lines)
        v = s * Q[:, k]
        for _ in range(2):  # classical Gram-Schmidt, twice (Giraud et al. 2005: "twice is enough")
            h = (Q[:, :k + 1].conj().T @ v).real
            v = v - Q[:, :k + 1] @ h
            Hh[:k + 1, k] += h
        Hh[k + 1, k] = np.linalg.norm(v)
        Q[:, k + 1] = v / Hh[k + 1, k]
    return Q[:, :n + 1], Hh


def _reduced_matrices(s: np.ndarray, H: np.ndarray, n_max: int):
    """``T``, the cumulative ``sum_o S_o^T S_o`` per order, and the denominator recurrence.

    Returns
    -------
    T : ndarray, shape ((n_max+1) n_i, (n_max+1) n_i)
    Kc : ndarray, shape (n_max+1, (n_max+1) n_i, (n_max+1) n_i)
    Hd : ndarray, shape (n_max+2, n_max+1)
        Hessenberg recurrence of the denominator basis.
    cond : float
        Condition number of the numerator basis (stacked real form).
    """
    n_f, n_o, n_i = H.shape
    p1 = n_max + 1
    X, _ = arnoldi_basis(s, n_max)
    w = np.sum(np.abs(H) ** 2, axis=(1, 2)) / n_i
    w = np.maximum(w, 1e-12 * w.max())
    Qd, Hd = arnoldi_basis(s, n_max, w)
    Psi = Qd / np.sqrt(w)[:, None]  # psi_r(s_k)
    # T[(r, i), (r', i')] = Re sum_k conj(psi_r) psi_r' G_k[i, i'], G_k = sum_o conj(H_oi) H_oi'
    G = np.einsum("koi,koj->kij", np.conj(H), H)
    T = np.zeros((p1, n_i, p1, n_i))
    for i in range(n_i):  # references (few), not lines
        for j in range(n_i):
            T[:, i, :, j] = (Psi.conj().T @ (G[:, i, j, None] * Psi)).real
    T = T.reshape(p1 * n_i, p1 * n_i)
    T = 0.5 * (T + T.T)
    # S_o[r', (r, i)] = -Re sum_k conj(phi_r') psi_r H_oi
    Xh = X.conj().T
    S = np.zeros((n_o, p1, p1, n_i))
    for o in range(n_o):  # outputs, not lines
        for i in range(n_i):
            S[o, :, :, i] = -(Xh @ (H[:, o, i, None] * Psi)).real
    S = S.reshape(n_o, p1, p1 * n_i)
    K = np.einsum("oja,ojb->jab", S, S)
    Xr = np.concatenate([X.real, X.imag], axis=0)
    sv = np.linalg.svd(Xr, compute_uv=False)
    # (X is orthonormal under Re(x^H y): sqrt of the Gram eigenvalues, 1 up to round-off)
    return T, np.cumsum(K, axis=0), Hd, float(sv[0] / sv[-1])


def _comrade_poles(M: np.ndarray, Hd: np.ndarray, n: int, n_i: int):
    """Roots and participation vectors of ``A(s) = sum_r psi_r(s) alpha_r`` (order n,
    ``alpha_n = I``) from the block comrade matrix (see the module docstring)."""
    na = n * n_i
    Maa, Mab = M[:na, :na], M[:na, na:]
    ev = np.linalg.eigvalsh(Maa)  # symmetric positive (semi)definite
    cond = float(ev[-1] / ev[0]) if ev[0] > 0 else float("inf")
    try:
        alpha = -np.linalg.solve(Maa, Mab)  # (n n_i, n_i): rows (r, i)
    except np.linalg.LinAlgError:
        alpha = -np.linalg.lstsq(Maa, Mab, rcond=None)[0]
    C = np.kron(Hd[:n, :n], np.eye(n_i))
    C[:, -n_i:] -= Hd[n, n - 1] * alpha
    # left eigenvectors: C^T w = s w, w = v(s)^T l, first block psi_0 l
    sr, W = np.linalg.eig(C.T)
    return sr, W[:n_i], cond


def arc_poles(freq: np.ndarray, H: np.ndarray, max_order: int, domain: str = "bilinear",
              nyquist: float = NYQUIST_MARGIN) -> ArcPoles:
    """Bilinear-map pLSCF poles on orthogonal bases for matrix orders 1 .. ``max_order``.

    Parameters
    ----------
    freq : ndarray, shape (n_f,)
        Lines in Hz, uniform, multiples of ``df``, first line > 0 (the band need not start
        near 0 Hz).
    H : ndarray, shape (n_f, n_o, n_i)
        FRFs (any quantity). Scale rows (outputs) and columns (inputs) only: ``D_o H D_i``
        has the same poles.
    max_order : int
        Highest matrix-polynomial order (``n_i`` roots per order).
    domain : {"bilinear", "s", "z"}
        Variable of the polynomials (see the module docstring): the bilinear map of ``s``
        (default), ``s`` itself, or the exponential map with a Nyquist margin.
    nyquist : float
        ``> 1``: the last line at the angle ``pi / nyquist`` ("bilinear", "z").

    Returns
    -------
    ArcPoles
        Poles in rad/s with ``Im > 0`` (same layout as :func:`fbslab.modal.plscf.plscf_poles`).
    """
    H = np.asarray(H, complex)
    if H.ndim != 3 or H.shape[0] != np.size(freq):
        raise FitError(f"arc_poles: expected FRFs of shape (n_freq, n_out, n_in), got {H.shape}")
    n_f, n_o, n_i = H.shape
    check_grid(np.asarray(freq, float))
    if isinstance(max_order, bool) or int(max_order) < 1:
        raise FitError(f"arc_poles: max_order must be >= 1, got {max_order!r}")
    max_order = int(max_order)
    if n_f < max_order + 2 or n_f * n_o < 2 * (max_order + 1):
        raise FitError(f"arc_poles: {n_f} lines x {n_o} outputs cannot fit order {max_order}")
    if not np.all(np.isfinite(H)):
        raise FitError("arc_poles: the FRFs hold non-finite values")
    if domain not in ("s", "z", "bilinear"):
        raise FitError(f"arc_poles: domain must be 's', 'z' or 'bilinear', got {domain!r}")
    if domain != "s" and not (isinstance(nyquist, int | float) and nyquist > 1):
        raise FitError(f"arc_poles: nyquist must be > 1 (a margin above the last line), "
                       f"got {nyquist!r}")
    omega = 2 * np.pi * np.asarray(freq, float)
    w_s = float(omega[-1])
    if domain == "s":
        pts = 1j * omega / w_s
    elif domain == "z":
        dt = np.pi / (nyquist * w_s)  # Nyquist frequency nyquist * f_last
        pts = np.exp(1j * omega * dt)
    else:
        c = w_s / np.tan(np.pi / (2.0 * nyquist))
        pts = (c + 1j * omega) / (c - 1j * omega)
    # common scale of the data: the poles do not depend on it
    Hs = H / np.sqrt(np.mean(np.abs(H) ** 2))
    T, Kc, Hd, cond = _reduced_matrices(pts, Hs, max_order)
    orders, poles, parts, conds = [], [], [], []
    n_roots = 0
    for n in range(1, max_order + 1):  # model orders (small eigenproblems), not lines
        m = (n + 1) * n_i
        sr, Lr, cn = _comrade_poles(T[:m, :m] - Kc[n][:m, :m], Hd, n, n_i)
        conds.append(cn)
        n_roots += sr.size
        if domain == "s":
            lam = sr * w_s
        elif domain == "bilinear":
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = c * (sr - 1) / (sr + 1)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = np.log(sr) / dt
        keep = np.isfinite(lam) & (lam.imag > 0)
        Lk = Lr[:, keep].T
        nrm = np.linalg.norm(Lk, axis=1, keepdims=True)
        poles.append(lam[keep])
        parts.append(Lk / np.where(nrm > 0, nrm, 1.0))
        orders.append(np.full(int(keep.sum()), n))
        detail(f"arc pLSCF order {n}/{max_order}")
    return ArcPoles(np.concatenate(orders), np.concatenate(poles),
                    np.concatenate(parts, axis=0), max_order, n_roots, n_i, cond,
                    np.asarray(conds))
