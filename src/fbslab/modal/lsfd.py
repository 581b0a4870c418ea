"""Residues and residual terms for given poles (LSFD), and the nonlinear refinement of the poles.

Pole-residue model of one FRF ``H_c`` (column c), written for the receptance and multiplied by
``q(omega) = (i omega)^p`` (p = 0, 1, 2 for receptance, mobility, accelerance):

    H_c(omega) = q [ sum_r ( R_cr / (i omega - lambda_r) + conj(R_cr) / (i omega - conj(lambda_r)) )
                     - LR_c / omega^2 + sum_{k < n_upper} UR_ck s^k ],     s = i omega

(Ewins, *Modal Testing*, 2nd ed., eq. 2.84 and section 4.4 for the residual terms; with
``n_upper = 1`` this is sdypy-EMA's ``LSFD`` basis). ``-LR/omega^2`` is the mass line of the
modes below the band *and of the rigid-body modes*: a rigid-body mode is a double pole at s = 0
whose receptance is exactly ``-phi phi^T / omega^2``, which no simple-pole term can represent,
so it lives in LR. The upper residual is the Taylor expansion in s of the modes above the band,
``phi phi^T / (omega_r^2 + 2 zeta_r omega_r s + s^2) = (phi phi^T / omega_r^2) (1 - 2 zeta_r s /
omega_r + ...)``: the constant ``UR_0`` (the classical stiffness line, sdypy-EMA's ``UR``) leaves
an error of order ``2 zeta_r omega / omega_r`` of the out-of-band mode's contribution, which is
not small for a heavily damped mode just above the band (the reducer's 34 kHz coupling mode,
zeta = 0.53, gives 3e-3 of max |H| over 100-3500 Hz); ``n_upper = 3`` (s and s^2 terms) brings
it below 1e-5, ``n_upper = 4`` below 1e-7.

Both are expansions about far-away modes. A mode just outside the band is followed by neither
(the relative error of ``-LR/omega^2`` is of order ``omega_r / omega``): it needs *residual
poles*, simple-pole terms with free residues that are not reported as modes: the stable LSCF
poles just outside the band (from the LSCF margin, see :func:`fbslab.modal.fit.lscf_lines`),
and fixed pseudo-poles at geometric distances beyond each edge (:func:`pseudo_poles`), kept
only when they pay for their parameters (:func:`pseudo_pole_test`). Ghost poles (stable but
insignificant, :func:`significance`) are residual poles too.

The model is linear in (Re R, Im R, LR, UR) for fixed poles: the least-squares frequency-domain
(LSFD) estimate is one real least-squares problem with all columns as right-hand sides.
:func:`refine_poles` then minimises the (column-weighted) misfit over the poles as well, by
variable projection (Golub & Pereyra, SIAM J. Numer. Anal. 10, 1973) with Kaufman's Jacobian
(BIT 15, 1975): LSCF damping is biased low under noise (its linearised cost weights the
equation error by the denominator); the refined poles are the output-error least-squares
estimate, unbiased to first order under additive noise.
"""

from __future__ import annotations

import contextlib
import threading
import warnings
from types import SimpleNamespace

import numpy as np
from scipy.linalg.lapack import dpotrs

from .._lm import minimize
from ..frf import QUANTITIES
from ..models.lumped import chunk_lines
from ..progress import detail
from .varpro import orthonormal_factor

__all__ = ["basis", "lsfd", "ema_constants", "refine_poles", "synthesise", "pseudo_poles",
           "significance", "drop_insignificant", "prune_pseudo_poles", "pseudo_pole_test",
           "PSEUDO_DISTANCES"]

#: Relative distances of the pseudo-poles from the band edges (see :func:`pseudo_poles`).
PSEUDO_DISTANCES = 0.02 * 1.7 ** np.arange(7)
#: Damping ratio of a pseudo-pole per unit relative distance from the edge.
PSEUDO_DAMPING = 0.5
#: A pseudo-pole is at least this many line spacings away from the band edge.
PSEUDO_MIN_LINES = 3
#: Window of the significance test: +- max(ZETAS * zeta_r, MIN_WINDOW) around each mode.
SIGNIFICANCE_ZETAS = 4.0
SIGNIFICANCE_MIN_WINDOW = 0.05
#: Threshold of the significance with pseudo-poles, relative to the one without.
PSEUDO_SIGNIFICANCE = 0.15
#: Pseudo-poles closer than this many half-power half-widths to a pole are left out.
PSEUDO_CLEARANCE = 3.0
#: A mode that is significant only together with its overlapping partners must still carry
#: this fraction of the significance threshold alone, in the model without pseudo-poles
#: (:func:`drop_insignificant`): the ghosts next to modes of the reducer's coupled
#: predictions (805.5, 1346.5, 2807.9 Hz, Nelson-Crandall coupling) carry 0.0011-0.0021 of
#: the data (0.025-0.047 of the threshold), each mode of the 10 %-damped pair 46.2 / 46.8 Hz
#: 0.0072 (0.16).
GROUP_SIGNIFICANCE_FLOOR = 0.1


def _q(omega: np.ndarray, quantity: str) -> np.ndarray:
    return (1j * omega) ** QUANTITIES[quantity]


def basis(
    poles: np.ndarray, omega: np.ndarray, quantity: str, lower: bool, n_upper: int
) -> np.ndarray:
    """Complex basis functions with real coefficients, shape (n_freq, 2 m + 2 lower + 2 n_upper).

    Columns: ``g1_r = q (a_r + b_r)``, ``g2_r = i q (a_r - b_r)`` for each pole
    (``a = 1/(i w - lambda)``, ``b = 1/(i w - conj(lambda))``, coefficients Re R_r, Im R_r),
    then ``-q/w^2, -i q/w^2`` (Re LR, Im LR) and ``q s^k, i q s^k`` (Re UR_k, Im UR_k).
    """
    w = omega[:, None]
    q = _q(omega, quantity)[:, None]
    m = np.size(poles)
    out = np.empty((omega.size, 2 * m + 2 * int(lower) + 2 * n_upper), complex)
    # written in place (the same numbers as q (a + b) and 1j q (a - b), fewer temporaries)
    a = 1.0 / (1j * w - poles[None, :])
    b = 1.0 / (1j * w - np.conj(poles)[None, :])
    np.add(a, b, out=out[:, :m])
    out[:, :m] *= q
    np.subtract(a, b, out=out[:, m:2 * m])
    out[:, m:2 * m] *= 1j * q
    k0 = 2 * m
    if lower:
        cl = -q / w**2
        out[:, k0:k0 + 1], out[:, k0 + 1:k0 + 2] = cl, 1j * cl
        k0 += 2
    for k in range(n_upper):
        cu = q * (1j * w) ** k
        out[:, k0:k0 + 1], out[:, k0 + 1:k0 + 2] = cu, 1j * cu
        k0 += 2
    return out


def _unpack(coef: np.ndarray, m: int, lower: bool, n_upper: int):
    """Real coefficients (p, n_cols) -> residues (n_cols, m), LR (n_cols,), UR (n_cols, n_upper)."""
    R = (coef[:m] + 1j * coef[m:2 * m]).T
    k = 2 * m
    n = coef.shape[1]
    LR = np.zeros(n, complex)
    if lower:
        LR = coef[k] + 1j * coef[k + 1]
        k += 2
    UR = np.zeros((n, n_upper), complex)
    for j in range(n_upper):
        UR[:, j] = coef[k + 2 * j] + 1j * coef[k + 2 * j + 1]
    return R, LR, UR


def _solve(G: np.ndarray, Y: np.ndarray, rhs: np.ndarray | None = None):
    """Real LS solution of ``[Re G; Im G] c = [Re Y; Im Y]`` with column scaling, via QR.

    Returns coefficients (p, n_cols), the orthonormal factor Q (2 n, p), the column scales
    and the condition number of the scaled design matrix. ``rhs``: ``[Re Y; Im Y]`` if the
    caller has it already (the refinement builds it once).
    """
    P = np.concatenate([G.real, G.imag], axis=0)
    s = np.linalg.norm(P, axis=0)
    s[s == 0] = 1.0
    Q, Rm, _ = orthonormal_factor(P / s)  # fbslab.modal.varpro: CholeskyQR2, or Householder
    if rhs is None:
        rhs = np.concatenate([Y.real, Y.imag], axis=0)
    c = np.linalg.lstsq(Rm, Q.T @ rhs, rcond=None)[0] / s[:, None]
    sv = np.linalg.svd(Rm, compute_uv=False)  # cond(P / s) = cond(Rm): Q is orthonormal
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return c, Q, s, cond


#: Designs kept by :func:`_design` within a :func:`design_scope` (the most recent first).
DESIGN_CACHE_SIZE = 5
_SCOPE = threading.local()  # each thread's kept designs: fits in threads never share them


def _kept() -> list | None:
    """The designs kept in this thread's :func:`design_scope`, or None outside one."""
    return getattr(_SCOPE, "designs", None)


@contextlib.contextmanager
def design_scope():
    """Keep the designs of :func:`_design` (basis, factor, data coordinates) within the block.

    :func:`fbslab.modal.fit.fit` runs each fit in one: its stages (final LSFD, significance,
    evidence, condition number, standard errors) then share one factorisation per pole set.
    Outside a scope every call builds its own design, so the public functions called directly
    keep nothing: the kept coordinates recognise their data by identity, which is safe only
    where the data arrays are never changed in place, as within a fit. Per thread; a nested
    scope uses the outer one's designs; they are dropped when the outermost scope ends (also
    on an error).
    """
    outer = _kept()
    if outer is None:
        _SCOPE.designs = []
        _SCOPE.residual_q = {}
    try:
        yield
    finally:
        if outer is None:
            _SCOPE.designs = None
            _SCOPE.residual_q = None


class _Design:
    """The design of one pole set (:func:`_design`), each part computed on first use.

    ``G`` (n_f, p) complex (:func:`basis`), ``P = [Re G; Im G]``, ``sc`` its column norms,
    ``Q, R`` the factor ``P / sc = Q R`` (:func:`_factor`). The factor and the kept
    coordinates are stored as one tuple each (one reference assignment), so a reader never
    sees a half of them; kept designs belong to one thread (:func:`design_scope`).
    """

    def __init__(self, key: tuple, poles: np.ndarray, omega: np.ndarray, quantity: str,
                 lower: bool, n_upper: int) -> None:
        self.key, self.poles, self.omega = key, poles, omega
        self.quantity, self.lower, self.n_upper = quantity, lower, n_upper
        self._G: np.ndarray | None = None
        self._P: np.ndarray | None = None
        self._sc: np.ndarray | None = None
        # (Q, R, parent): parent (e, Q') when Q = e.Q Q' (:func:`_factor`), else None; Q is
        # None until first read for a derived factor (:func:`_Q_times` applies e.Q Q' without
        # forming it)
        self._qr: tuple | None = None
        self._zc: tuple | None = None  # (Y, z): z = Q^T [Re Y; Im Y] for the data Y

    @property
    def Q(self) -> np.ndarray | None:
        qr = self._qr
        if qr is None:
            return None
        if qr[0] is None:  # a derived factor, formed on first read: Q = e.Q Q'
            e, Qp = qr[2]
            self._qr = (e.Q @ Qp, qr[1], qr[2])
        return self._qr[0]

    @property
    def R(self) -> np.ndarray | None:
        return None if self._qr is None else self._qr[1]

    @property
    def parent(self) -> tuple | None:
        return None if self._qr is None else self._qr[2]

    @property
    def G(self) -> np.ndarray:
        if self._G is None:
            if self._P is not None:  # the same numbers: P = [Re G; Im G]
                n = self.omega.size
                G = np.empty((n, self._P.shape[1]), complex)
                G.real, G.imag = self._P[:n], self._P[n:]
                self._G = G
            else:
                self._G = basis(self.poles, self.omega, self.quantity, self.lower,
                                self.n_upper)
        return self._G

    @property
    def P(self) -> np.ndarray:
        if self._P is None:
            if self._G is not None:
                self._P = np.concatenate([self._G.real, self._G.imag], axis=0)
            else:
                self._P = _assembled_P(self)
        return self._P

    @property
    def sc(self) -> np.ndarray:
        if self._sc is None:
            sc = np.linalg.norm(self.P, axis=0)
            sc[sc == 0] = 1.0
            self._sc = sc
        return self._sc


def _design(poles: np.ndarray, omega: np.ndarray, quantity: str, lower: bool,
            n_upper: int) -> _Design:
    """The basis of a pole set and its column-scaled real factor, built once per pole set.

    One fit evaluates the same model several times (the final LSFD, the significance with
    the pseudo-poles, the evidence and :func:`fbslab.modal.fit.lsfd_condition` all use the
    poles, residual poles and residual terms of the final model; the picker's evidence and
    significance the same candidates): the basis ``G`` (:func:`basis`), ``P = [Re G; Im G]``,
    its column norms ``sc`` and ``P / sc = Q R`` (:func:`_factor`) are kept for the last
    ``DESIGN_CACHE_SIZE`` pole sets within a :func:`design_scope` (a fit), keyed by the exact
    bytes of the poles and the lines: a reuse gives bit for bit what a recomputation gives.
    """
    poles = np.ascontiguousarray(poles, complex)
    omega = np.ascontiguousarray(omega, float)
    key = (poles.tobytes(), omega.tobytes(), str(quantity), bool(lower), int(n_upper))
    kept = _kept()
    if kept is None:  # outside a design_scope: nothing kept
        return _Design(key, poles, omega, quantity, lower, n_upper)
    for k, (kk, d) in enumerate(kept):  # at most DESIGN_CACHE_SIZE entries
        if kk == key:
            kept.insert(0, kept.pop(k))
            return d
    d = _Design(key, poles, omega, quantity, lower, n_upper)
    kept.insert(0, (key, d))
    del kept[DESIGN_CACHE_SIZE:]
    return d


def _copy_columns(out: np.ndarray, dst: np.ndarray, src_array: np.ndarray,
                  src: np.ndarray) -> None:
    """``out[:, dst] = src_array[:, src]`` by slices over the runs of consecutive columns
    (a fancy-indexed copy gathers row by row: several times slower on tall arrays)."""
    if dst.size == 0:
        return
    brk = np.flatnonzero((np.diff(dst) != 1) | (np.diff(src) != 1)) + 1
    for a, b in zip(np.concatenate([[0], brk]), np.concatenate([brk, [dst.size]])):  # runs
        out[:, dst[a]:dst[b - 1] + 1] = src_array[:, src[a]:src[b - 1] + 1]


def _assembled_P(d: _Design) -> np.ndarray:
    """``P = [Re G; Im G]`` of a :func:`_design`, its columns copied from the kept designs.

    A basis column depends on its own pole (or residual term) and the lines only (elementwise
    arithmetic, :func:`basis`): the columns of a pole that a kept design of the same lines and
    quantity holds are copied from it, bit for bit, and only the others computed (one
    :func:`basis` of the missing poles; the residual terms from a kept design with the same
    ones, else computed). One fit evaluates many pole sets that share most of their poles (the
    picker's evidence and significance of the same candidates, with and without the
    pseudo-poles; the final model's modes with or without its residual poles).
    """
    n, m = d.omega.size, d.poles.size
    n_res = (2 if d.lower else 0) + 2 * d.n_upper
    P = np.empty((2 * n, 2 * m + n_res))
    todo = np.ones(m, bool)
    res_done = n_res == 0
    # the kept designs, and the superset a derived factor came from (:func:`_factor`), which
    # may have left the kept ones
    sources = [e for _, e in _kept() or []]
    par = d.parent
    while par is not None:  # a chain of derived factors (a few links)
        sources.append(par[0])
        par = par[0].parent
    for e in sources:
        if e is d or e._P is None or e.key[1:3] != d.key[1:3]:
            continue
        if not res_done and e.key[3:] == d.key[3:]:
            P[:, 2 * m:] = e._P[:, 2 * e.poles.size:]
            res_done = True
        if not todo.any():
            continue
        pos = {complex(x): k for k, x in enumerate(e.poles)}
        dst = np.flatnonzero(todo)
        src = np.array([pos.get(complex(x), -1) for x in d.poles[dst]], int)
        hit = src >= 0
        if hit.any():
            dst, src = dst[hit], src[hit]
            Me = e.poles.size
            _copy_columns(P, np.concatenate([dst, m + dst]), e._P,
                          np.concatenate([src, Me + src]))
            todo[dst] = False
    miss = np.flatnonzero(todo)
    if miss.size:
        Gm = basis(d.poles[miss], d.omega, d.quantity, False, 0)
        cols = np.concatenate([miss, m + miss])
        k = np.arange(cols.size)
        _copy_columns(P[:n], cols, Gm.real, k)
        _copy_columns(P[n:], cols, Gm.imag, k)
    if not res_done:
        Gr = basis(np.zeros(0, complex), d.omega, d.quantity, d.lower, d.n_upper)
        P[:n, 2 * m:] = Gr.real
        P[n:, 2 * m:] = Gr.imag
    return P


def _columns_in(d: _Design, e: _Design) -> np.ndarray | None:
    """Indices of the basis columns of ``d`` among those of ``e`` when every pole of ``d`` is
    a pole of ``e`` (same lines and residual terms), else None."""
    if e.key[1:] != d.key[1:] or e.poles.size < d.poles.size:
        return None
    pos = {complex(x): k for k, x in enumerate(e.poles)}
    idx = [pos.get(complex(x), -1) for x in d.poles]
    if min(idx, default=0) < 0 or len(set(idx)) < len(idx):
        return None
    idx = np.array(idx, int)
    Me, Md = e.poles.size, d.poles.size
    n_res = (2 if d.lower else 0) + 2 * d.n_upper
    cols = np.concatenate([idx, Me + idx, 2 * Me + np.arange(n_res)])
    return cols if cols.size == 2 * Md + n_res else None


def _derivable(d: _Design) -> bool:
    """Does a kept design with a factor hold all the poles of ``d`` (same lines and residual
    terms)? :func:`_factor` then derives ``d``'s factor from it."""
    return any(e is not d and e._qr is not None and _columns_in(d, e) is not None
               for _, e in _kept() or [])


def _factor(d: _Design) -> tuple[np.ndarray, np.ndarray]:
    """``Q, R`` of ``P / sc`` of a :func:`_design`, computed once (:func:`_factor_r`; ``Q``
    formed).
    """
    R = _factor_r(d)
    return d.Q, R


def _factor_r(d: _Design) -> np.ndarray:
    """``R`` of ``P / sc = Q R`` of a :func:`_design`, the factor computed once (``Q`` is
    applied by :func:`_Q_times` / :func:`_QT_times`, or read as ``d.Q``).

    When a kept design ``e`` holds all of ``d``'s poles and has its factor, ``d``'s comes from
    it: with ``d``'s columns first, ``(P_e / sc_e) Pi = Q_e (R_e Pi) = (Q_e Q') R'`` (a QR of
    the small p x p matrix ``R_e Pi``), so ``P_d / sc_d = (Q_e Q'_:d) R'_dd``: an orthonormal
    factor of ``d`` (a product of two), with the backward error of ``e``'s, and no basis and
    no factorisation of the lines x basis matrix of ``d``.
    """
    qr = d._qr
    if qr is not None:
        return qr[1]
    kept = [e for _, e in (_kept() or []) if e is not d and e._qr is not None]
    for e in kept:  # at most DESIGN_CACHE_SIZE entries
        cols = _columns_in(d, e)
        if cols is None:
            continue
        Re_ = e._qr[1]
        rest = np.setdiff1d(np.arange(Re_.shape[1]), cols)
        Qs, Rs = np.linalg.qr(Re_[:, np.concatenate([cols, rest])])
        k = cols.size
        d._sc = e.sc[cols]
        d._qr = (None, Rs[:k, :k], (e, Qs[:, :k]))  # Q = e.Q Q', formed when read
        return d._qr[1]
    Q, R, _ = orthonormal_factor(_scaled_fortran(d.P, d.sc))  # CholeskyQR2, or Householder
    d._qr = (Q, R, None)
    return R


def _Q_times(d: _Design, X: np.ndarray, rows=None) -> np.ndarray:
    """``Q X`` (``Q[rows] X``) of a factored :func:`_design`; for a derived factor not yet
    formed (``Q = e.Q Q'``, :func:`_factor`), ``e.Q (Q' X)``: a p x p product instead of the
    lines x p one that forms ``Q`` (the same to O(eps), the order of the products)."""
    Q, _, par = d._qr
    if Q is None:
        return _Q_times(par[0], par[1] @ X, rows)
    return (Q if rows is None else Q[rows]) @ X


def _QT_times(d: _Design, Y: np.ndarray) -> np.ndarray:
    """``Q^T Y`` of a factored :func:`_design` (``Q'^T (e.Q^T Y)`` for a derived factor not
    yet formed, :func:`_Q_times`)."""
    Q, _, par = d._qr
    if Q is None:
        return par[1].T @ _QT_times(par[0], Y)
    return Q.T @ Y


def _scaled_fortran(P: np.ndarray, sc: np.ndarray) -> np.ndarray:
    """``P / sc`` written in Fortran order: the layout the BLAS triangular solve of
    :func:`fbslab.modal.varpro.orthonormal_factor` takes (a C-ordered matrix is copied to it
    first), the same numbers and the same factor, one pass over the matrix fewer."""
    out = np.empty(P.shape, order="F")
    np.divide(P, sc, out=out)
    return out


def _residual_factor(d: _Design) -> np.ndarray:
    """Householder ``Q`` (``numpy.linalg.qr``) of the column-scaled residual-term columns of
    a :func:`_design` (those after its pole columns). They depend on the lines and the
    residual terms only (the same numbers in every design, :func:`_assembled_P`): within a
    :func:`design_scope` the factor is kept per lines and terms, computed once."""
    m = d.poles.size
    kept = getattr(_SCOPE, "residual_q", None) if _kept() is not None else None
    key = d.key[1:]
    if kept is not None and key in kept:
        return kept[key]
    Qr = np.linalg.qr(d.P[:, 2 * m:] / d.sc[2 * m:])[0]
    if kept is not None:
        kept.clear()  # one set of lines and terms at a time (a fit has one or two)
        kept[key] = Qr
    return Qr


def _coordinates(d: _Design, Y: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``z = Q^T rhs`` of a factored :func:`_design` for the data ``Y`` (``rhs = [Re Y; Im
    Y]``), kept with the design for the same data object (the significance and evidence of
    one model share it); for a design derived from a superset ``e`` (:func:`_factor`)
    ``z = Q'^T (Q_e^T rhs)``, a p x p product, when ``e`` holds ``z`` for these data. The
    data are recognised by identity (``Y is`` the array of the kept ``z``: the fit never
    changes its data arrays in place)."""
    zc = d._zc
    if zc is not None and zc[0] is Y:
        return zc[1]
    par = d.parent
    pz = None if par is None else par[0]._zc
    if pz is not None and pz[0] is Y:
        z = par[1].T @ pz[1]
    else:
        z = _QT_times(d, rhs)
    d._zc = (Y, z)
    return z


def _projection_residual(G: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Least-squares residual of Y on the real span of G's columns (complex, shape of Y).

    From the orthonormal factor of the column-scaled real design ``[Re G; Im G]`` (CholeskyQR2
    or Householder QR, both backward stable: :func:`fbslab.modal.varpro.orthonormal_factor`):
    ``e = y - Q Q^T y``. No coefficients are solved for, so no rank truncation: nested designs
    give nested residuals even when the basis is nearly redundant.
    """
    P = np.concatenate([G.real, G.imag], axis=0)
    s = np.linalg.norm(P, axis=0)
    s[s == 0] = 1.0
    Q, _, _ = orthonormal_factor(P / s)  # fbslab.modal.varpro: CholeskyQR2, or Householder
    rhs = np.concatenate([Y.real, Y.imag], axis=0)
    e = rhs - Q @ (Q.T @ rhs)
    n = Y.shape[0]
    return e[:n] + 1j * e[n:]


def lsfd(
    poles: np.ndarray,
    omega: np.ndarray,
    H2d: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
):
    """LSFD residues and residual terms for given poles (own implementation, vectorised).

    Parameters
    ----------
    poles : ndarray, shape (m,)
        Poles in rad/s (Im > 0).
    omega : ndarray, shape (n_freq,)
        Band lines in rad/s (> 0).
    H2d : ndarray, shape (n_freq, n_cols)
    quantity, lower, n_upper
        See the module docstring.

    Returns
    -------
    R : ndarray, shape (n_cols, m)
        Receptance residues.
    LR : ndarray, shape (n_cols,)
        Lower residuals (receptance term ``-LR/omega^2``).
    UR : ndarray, shape (n_cols, n_upper)
        Upper residual coefficients of ``s^k`` (receptance form).
    cond : float
        Condition number of the (column-scaled) design matrix.
    """
    # _solve's arithmetic on the shared design of this pole set (:func:`_design`)
    d = _design(poles, omega, quantity, lower, n_upper)
    Rm = _factor_r(d)
    rhs = np.concatenate([H2d.real, H2d.imag], axis=0)
    c = np.linalg.lstsq(Rm, _QT_times(d, rhs), rcond=None)[0] / d.sc[:, None]
    sv = np.linalg.svd(Rm, compute_uv=False)  # cond(P / s) = cond(Rm): Q is orthonormal
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    R, LR, UR = _unpack(c, poles.size, lower, n_upper)
    return R, LR, UR, cond


def ema_constants(
    freq: np.ndarray,
    H2d: np.ndarray,
    poles: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    upper: bool = True,
):
    """Residues and residuals from sdypy-EMA's ``Model.get_constants`` (LSFD) at given poles.

    ``get_constants`` reads ``whose_poles.all_poles[i][j]`` for each ``[i, j]`` of
    ``whose_poles.pole_ind`` and the model's ``freq``, ``frf``, ``lower``, ``upper`` and
    ``frf_form``; its line mask is ``[lower_ind, upper_ind)`` and ``Model.__init__`` drops the
    line at ``upper``: two sacrificial lines (zeros) are appended so that the LSFD uses exactly
    the band. The poles are handed over in a small holder object (no selection GUI, no
    ``select_closest_poles``).

    Parameters
    ----------
    freq : ndarray, shape (n_freq,)
        Band lines in Hz (> 0, uniform spacing).
    H2d : ndarray, shape (n_freq, n_cols)
    poles : ndarray, shape (m,)

    lower, upper : bool
        Fit the lower residual and the constant upper residual (sdypy-EMA's only kind).

    Returns
    -------
    R : ndarray, shape (n_cols, m); LR, UR : ndarray, shape (n_cols,)
    """
    from sdypy import EMA

    df = freq[-1] - freq[-2]
    f_ext = np.concatenate([freq, freq[-1] + df * np.arange(1, 3)])
    H_ext = np.vstack([H2d, np.zeros((2, H2d.shape[1]), complex)]).T
    model = EMA.Model(frf=H_ext, freq=f_ext, lower=float(freq[0]), upper=float(f_ext[-1]),
                      pol_order_high=1, frf_form=quantity)
    holder = SimpleNamespace(all_poles=[np.asarray(poles, complex)],
                             pole_ind=[[0, k] for k in range(len(poles))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.get_constants(method="lsfd", whose_poles=holder, f_lower=float(freq[0]),
                            f_upper=float(model.freq[-1]), upper_r=upper, lower_r=lower)
    n = H2d.shape[1]
    LR = np.asarray(model.LR, complex) if lower else np.zeros(n, complex)
    UR = np.asarray(model.UR, complex) if upper else np.zeros(n, complex)
    return np.asarray(model.A, complex), LR.reshape(n), UR.reshape(n)


#: Largest condition number of the column-scaled design accepted by :func:`lsfd_normal`
#: (its normal matrix has the square: ``eps * NORMAL_COND_MAX**2 = 2e-6`` relative error in
#: the worst-determined coefficient); beyond it the QR of :func:`lsfd` is used.
NORMAL_COND_MAX = 1e5


#: Convergence ratio of the far-field series of :func:`cauchy_sums` (a block is "far" from a
#: pole when the block's half-width is at most this fraction of their distance), and the
#: number of terms that makes its truncation ``RATIO^n / (1 - RATIO)`` fall below eps.
CAUCHY_RATIO = 1.0 / 3.0
CAUCHY_TERMS = int(np.ceil(np.log(np.finfo(float).eps * (1 - CAUCHY_RATIO))
                           / np.log(CAUCHY_RATIO)))


#: Points per call of :func:`cauchy_sums` in :func:`lsfd_normal` (the far-field series of a
#: call holds points x blocks x CAUCHY_TERMS complex numbers: 256 points of a 15000-line band,
#: 43 blocks, about 6 MB).
CAUCHY_CHUNK = 256


class CauchyBlocks:
    """The lines cut into blocks, with each block's far-field moments of the data ``Z``.

    Made once for given lines and data (:func:`cauchy_sums` for any number of point sets):
    blocks of ``L`` consecutive lines, each with its centre ``c``, half-width ``h = max |s_k
    - c|`` and moments ``M_n = sum_(k in b) Z_k t_k^n``, ``t = (s - c) / h`` (``|t| <= 1``),
    ``n < CAUCHY_TERMS``.

    Parameters
    ----------
    s : ndarray of complex, shape (n,)
        Lines (``i omega``), in increasing order of ``Im``.
    Z : ndarray of complex, shape (n, q)
    block : int, optional
        Lines per block; default ``sqrt(CAUCHY_TERMS n / 4)`` (balances the direct sums of
        about four near blocks against the moments of the others).
    """

    def __init__(self, s: np.ndarray, Z: np.ndarray, block: int | None = None) -> None:
        n = s.size
        L = int(block) if block else max(16, int(np.sqrt(CAUCHY_TERMS * n / 4.0)))
        self.s, self.Z, self.L = s, Z, L
        self.nb = -(-n // L)
        self.direct = n <= 4 * L  # too few lines to gain: direct sums
        if self.direct:
            return
        nt = CAUCHY_TERMS
        pad = self.nb * L - n
        # the last block padded with copies of its last line and zero data (no contribution)
        sp = np.concatenate([s, np.full(pad, s[-1])]).reshape(self.nb, L)
        Zp = np.concatenate([Z, np.zeros((pad, Z.shape[1]), Z.dtype)]).reshape(self.nb, L, -1)
        first, last = sp[:, 0], s[np.minimum(np.arange(1, self.nb + 1) * L, n) - 1]
        self.c = 0.5 * (first + last)
        self.h = np.max(np.abs(sp - self.c[:, None]), axis=1)
        self.h[self.h == 0] = 1.0
        T = np.empty((self.nb, nt, L), complex)  # T[b, n, k] = t_k^n, by running products
        T[:, 0] = 1.0
        T[:, 1:] = ((sp - self.c[:, None]) / self.h[:, None])[:, None, :]
        np.cumprod(T, axis=1, out=T)
        self.M = np.matmul(T, Zp).reshape(self.nb * nt, -1)  # (blocks x terms, q)
        self.n = n


def cauchy_sums(mu: np.ndarray, s: np.ndarray, Z: np.ndarray, block: int | None = None,
                blocks: CauchyBlocks | None = None) -> np.ndarray:
    """``C[i] = sum_k Z[k] / (s_k - mu_i)`` for many points ``mu`` (the data products of LSFD).

    Direct, this is ``len(mu) x len(s)`` reciprocals and a product with ``Z``. Here the lines
    are cut into blocks of consecutive lines (:class:`CauchyBlocks`); a block (centre ``c``,
    half-width ``h``) far from ``mu`` (``|u| <= CAUCHY_RATIO``, ``u = h / (mu - c)``) enters
    through its moments, ``1/(s - mu) = -1/(mu - c) sum_n t^n u^n``; the few blocks near
    ``mu`` are summed directly. This is the far-field expansion of the fast multipole method
    in one dimension (Greengard & Rokhlin, J. Comput. Phys. 73, 1987; Dutt, Gu & Rokhlin, SIAM
    J. Numer. Anal. 33, 1996, for Cauchy sums on a line). With ``CAUCHY_TERMS`` terms the
    truncation of a far block is below ``eps`` times that block's ``sum |Z_k| / |s_k -
    mu|`` (the series is dominated by ``RATIO^n``), the order of the rounding error of the
    direct sum itself. Any grid (not only uniform); no loop over lines or points. Each
    point's result depends on that point and the blocks only (the same whichever other
    points are asked with it, up to the order of BLAS's sums).

    Parameters
    ----------
    mu : ndarray of complex, shape (m,)
        Points off the lines (poles and their conjugates).
    s : ndarray of complex, shape (n,)
        Lines (``i omega``), in increasing order of ``Im``.
    Z : ndarray of complex, shape (n, q)
    block : int, optional
        Lines per block (:class:`CauchyBlocks`).
    blocks : CauchyBlocks, optional
        Made once for ``s, Z`` and shared by several calls (``s``, ``Z``, ``block`` are then
        not used).

    Returns
    -------
    ndarray of complex, shape (m, q)
    """
    mu = np.asarray(mu, complex)
    B = blocks if blocks is not None else CauchyBlocks(s, Z, block)
    s, Z, L = B.s, B.Z, B.L
    if B.direct or mu.size == 0:
        Et = np.subtract.outer(mu, s)
        np.reciprocal(Et, out=Et)
        return -(Et @ Z)
    nt = CAUCHY_TERMS
    d = mu[:, None] - B.c[None, :]  # (m, blocks)
    far = np.abs(d) * CAUCHY_RATIO >= B.h[None, :]
    # far blocks: -sum_b 1/(mu - c_b) sum_n u^n M_bn, u = h_b / (mu - c_b); near ones weigh 0
    U = np.empty((mu.size, B.nb, nt), complex)
    U[:, :, 0] = np.where(far, 1.0 / d, 0.0)
    U[:, :, 1:] = np.where(far, B.h[None, :] / d, 0.0)[:, :, None]
    np.cumprod(U, axis=2, out=U)
    out = -(U.reshape(mu.size, -1) @ B.M)
    # near blocks (a few per point): summed directly over their lines, block by block
    near = ~far
    for b in np.flatnonzero(near.any(axis=0)):  # blocks (~sqrt(n) of them), not lines
        k = np.flatnonzero(near[:, b])
        Et = np.subtract.outer(mu[k], s[b * L:(b + 1) * L])
        np.reciprocal(Et, out=Et)
        out[k] -= Et @ Z[b * L:(b + 1) * L]
    return out


def _pole_gram(mu: np.ndarray, s: np.ndarray, p: int, sig: np.ndarray,
               psum: np.ndarray) -> np.ndarray:
    """``sum_k conj(s_k^p / (s_k - mu_i)) s_k^p / (s_k - mu_j)`` in closed form, ``s = i omega``.

    With ``x_i = -conj(mu_i)`` (``conj(1/(s - mu)) = -1/(s - x)`` on the imaginary axis) and
    ``conj(s^p) = (-1)^p s^p`` the entry is ``(-1)^(p+1) D_2p``, ``D_k = sum s^k / ((s - x)(s -
    mu_j))``. Partial fractions give ``D_0 = (Sigma(x) - Sigma(mu_j)) / (x - mu_j)`` with
    ``Sigma(y) = sum_k 1 / (s_k - y)`` (``Sigma(x) = -conj(Sigma(mu_i))``), and ``s^k/(s - y) =
    s^(k-1) + y s^(k-1)/(s - y)`` the recursions ``T_k(y) = y T_(k-1)(y) + P_(k-1)``, ``D_k = x
    D_(k-1) + T_(k-1)(mu_j)`` (``T_k(y) = sum s^k / (s - y)``, ``P_j = sum s^j``), which never
    subtract the large polynomial parts of two ``T``. ``x - mu_j = -(conj(mu_i) + mu_j)`` has a
    positive real part for stable poles: no division by zero. O(m^2) work once the sums are
    known, instead of O(n_f m^2) for the product of the basis with itself.

    Parameters
    ----------
    mu : ndarray, shape (k,)
        Poles, ``Re < 0``.
    s : ndarray, shape (n_f,)
        ``i omega`` of the lines.
    p : int
        Power of ``s`` in the weight ``q = s^p``.
    sig : ndarray, shape (k,)
        ``Sigma(mu)``.
    psum : ndarray, shape (2 p,)
        ``P_j = sum_k s_k^j``, j = 0 .. 2p - 1.

    Returns
    -------
    ndarray, shape (k, k), Hermitian
    """
    x = -np.conj(mu)
    D = (-np.conj(sig)[:, None] - sig[None, :]) / (x[:, None] - mu[None, :])
    T = sig.copy()
    for k in range(1, 2 * p + 1):  # powers of s (at most 4), not lines
        D = x[:, None] * D + T[None, :]
        T = mu * T + psum[k - 1]
    return (-1.0) ** (p + 1) * D


def lsfd_normal(
    poles: np.ndarray | list[np.ndarray],
    omega: np.ndarray,
    H2d: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
):
    """:func:`lsfd` by the normal equations, their pole block in closed form (fast, less exact).

    The real design ``P = [Re G; Im G]`` of :func:`basis` is ``G = F C``: ``F`` the complex
    functions ``q/(s - lambda_r)``, ``q/(s - conj(lambda_r))`` and the monomials ``q s^-2``,
    ``q s^k`` of the residual terms, ``C`` the constant complex map of :func:`basis`. Then ``P^T
    P = Re(C^H F^H F C)`` and ``P^T y = Re(C^H F^H Y)``; the pole block of ``F^H F`` comes from
    :func:`_pole_gram` (no product of the basis with itself), the rest from one product of the
    ``1/(s - mu)`` with the data and the few monomials. The column-scaled normal equations are
    solved by Cholesky: relative error ``O(eps cond(P)^2)`` against ``O(eps cond(P))`` for the
    QR of :func:`lsfd`; above ``NORMAL_COND_MAX`` :func:`lsfd` itself is used. Made for the
    residue *vectors* the picker compares by MAC (one LSFD per model order,
    :func:`fbslab.modal.picker.pick_poles`): several pole sets in one call share the data
    products.

    Parameters
    ----------
    poles : ndarray, shape (m,), or list of them
        One pole set, or several (one LSFD each).
    omega, H2d, quantity, lower, n_upper
        As :func:`lsfd`.

    Returns
    -------
    As :func:`lsfd` (``cond``: condition number of the column-scaled design, ``sqrt`` of that
    of the scaled normal matrix), or a list of such tuples when ``poles`` is a list.
    """
    sets = poles if isinstance(poles, list) else [poles]
    p = QUANTITIES[quantity]
    s = 1j * omega
    expo = ([p - 2] if lower else []) + [p + k for k in range(n_upper)]
    nm = len(expo)
    Mo = s[:, None] ** np.array(expo, int)[None, :] if nm else np.zeros((s.size, 0), complex)
    # conj(conj(q) [Mo, Y]) and ones: one product per pole set gives the pole rows of
    # F^H [Mo, Y] and the sums Sigma(mu)
    Z = np.concatenate([np.conj(np.conj(s ** p)[:, None] * np.concatenate([Mo, H2d], axis=1)),
                        np.ones((s.size, 1))], axis=1)
    MM = np.conj(Mo).T @ Mo
    MY = np.conj(Mo).T @ H2d
    psum = np.array([np.sum(s ** j) for j in range(2 * p)])  # powers, not lines
    out = []
    # the data products sum_k Z_k / (s_k - mu) of each pole set (cauchy_sums)
    sets = [np.asarray(lam, complex) for lam in sets]
    mus = [np.concatenate([lam, np.conj(lam)]) for lam in sets]
    blocks = CauchyBlocks(s, Z)  # the data's block moments, shared by every pole set
    # the points of all the sets in a few calls (each point's sums depend on that point and
    # the blocks only, :func:`cauchy_sums`): the near blocks are visited once per call, not
    # once per set; CAUCHY_CHUNK points per call bound the (points, blocks, terms) series
    mu_all = np.concatenate(mus) if mus else np.zeros(0, complex)
    EZ_all = np.concatenate([cauchy_sums(mu_all[i:i + CAUCHY_CHUNK], s, Z, blocks=blocks)
                             for i in range(0, mu_all.size, CAUCHY_CHUNK)]) \
        if mu_all.size else np.zeros((0, Z.shape[1]), complex)
    ends = np.cumsum([mu.size for mu in mus])
    prep = []  # per set: m, the scaled normal matrix and right-hand side, the scales, finite
    for k_set, lam in enumerate(sets):  # pole sets (model orders), not lines
        m = lam.size
        mu = mus[k_set]
        EZ = EZ_all[ends[k_set] - mu.size:ends[k_set]]
        sig = EZ[:, -1]
        EZ = np.conj(EZ[:, :-1])  # rows: sum_k conj(q/(s - mu)) [Mo, Y]
        nF = 2 * m + nm
        Phi = np.empty((nF, nF), complex)
        Phi[:2 * m, :2 * m] = _pole_gram(mu, s, p, sig, psum)
        Phi[:2 * m, 2 * m:] = EZ[:, :nm]
        Phi[2 * m:, :2 * m] = np.conj(EZ[:, :nm]).T
        Phi[2 * m:, 2 * m:] = MM
        Psi = np.concatenate([EZ[:, nm:], MY], axis=0)
        # C: the columns of basis() from the functions F
        C = np.zeros((nF, 2 * m + 2 * nm), complex)
        r = np.arange(m)
        C[r, r] = C[m + r, r] = 1.0
        C[r, m + r] = 1j
        C[m + r, m + r] = -1j
        j = np.arange(nm)
        C[2 * m + j, 2 * m + 2 * j] = 1.0
        C[2 * m + j, 2 * m + 2 * j + 1] = 1j
        N = (np.conj(C).T @ Phi @ C).real
        N = 0.5 * (N + N.T)
        b = (np.conj(C).T @ Psi).real
        sc = np.sqrt(np.maximum(np.diag(N), 0.0))
        sc[sc == 0] = 1.0
        Ns = N / sc[:, None] / sc[None, :]
        finite = bool(np.all(np.isfinite(Ns)) and np.all(np.isfinite(b)))
        prep.append((m, Ns, b, sc, finite))
    # the eigenvalues (condition numbers) and Cholesky factors of the scaled normal matrices,
    # stacked per matrix size (numpy's stacked linalg calls the same LAPACK routine for each
    # matrix: the same numbers, without a call per set)
    conds, Ls = [float("inf")] * len(sets), [None] * len(sets)
    by_size: dict[int, list[int]] = {}
    for k_set, (_, Ns, _, _, finite) in enumerate(prep):
        if finite:
            by_size.setdefault(Ns.shape[0], []).append(k_set)
    for ks in by_size.values():  # matrix sizes (a few), not sets
        ev = np.linalg.eigvalsh(np.stack([prep[k][1] for k in ks]))
        for k, e in zip(ks, ev):
            if e[0] > 0:
                conds[k] = float(np.sqrt(e[-1] / e[0]))
        ok = [k for k in ks if conds[k] < NORMAL_COND_MAX]
        if not ok:
            continue
        try:
            for k, L in zip(ok, np.linalg.cholesky(np.stack([prep[k][1] for k in ok]))):
                Ls[k] = L
        except np.linalg.LinAlgError:  # one of them not positive definite: one by one
            for k in ok:
                with contextlib.suppress(np.linalg.LinAlgError):
                    Ls[k] = np.linalg.cholesky(prep[k][1])
    for k_set, lam in enumerate(sets):  # pole sets (model orders), not lines
        m, _, b, sc, _ = prep[k_set]
        L = Ls[k_set]
        if L is None:  # ill-conditioned (or a pole on the axis): the QR LSFD
            out.append(lsfd(lam, omega, H2d, quantity, lower, n_upper))
            continue
        # scipy.linalg.cho_solve's LAPACK call (potrs; finite: checked above)
        c, info = dpotrs(L, b / sc[:, None], lower=1)
        if info != 0:  # pragma: no cover - potrs fails only on an invalid argument
            raise np.linalg.LinAlgError(f"lsfd_normal: potrs info {info}")
        c = c / sc[:, None]
        R, LR, UR = _unpack(c, m, lower, n_upper)
        out.append((R, LR, UR, conds[k_set]))
    return out if isinstance(poles, list) else out[0]


def pseudo_poles(
    f_lo: float, f_hi: float, df: float, lower: bool = True, upper: bool = True
) -> np.ndarray:
    """Fixed pseudo-poles just outside a band: the residual modes of the out-of-band dynamics.

    A mode just below (above) the band contributes to it a smooth function that the mass line
    ``-LR/omega^2`` (the stiffness polynomial ``UR``) follows only when the mode is far: the
    error of ``-LR/omega^2`` is of relative order ``omega_r / omega``, i.e. 80 % at the lower
    edge of 1600-3500 Hz for a mode at 1357 Hz, and it biases every in-band pole in the
    output-error refinement (0.5 % on noise-free data). The classical remedy is residual
    (pseudo-) modes outside the band with free residues (Heylen, Lammens, Sas, *Modal Analysis
    Theory and Testing*, section 3.3.2; the "residual modes" of PolyMAX/LSFD). Here they sit at
    fixed frequencies ``f_lo (1 - d_j)`` and ``f_hi (1 + d_j)``, geometric distances
    ``d_j = 0.02 * 1.7**j`` (j = 0..6, 2 % to 48 %), damping ratio ``d_j / 2`` (bandwidth of the
    order of the distance to the edge): a fixed-pole rational basis, linear in the residues, so
    no pseudo-pole has to be identified. In a band [1, 2], one mode at 5 % (10 %, 20 %) outside
    the band with 2 % damping is then followed to 3e-7 (1e-7, 2e-8) of its peak (against 0.3,
    0.07, 0.02 with the mass line alone). A pseudo-pole closer to the edge than
    ``PSEUDO_MIN_LINES`` line spacings is left out (it would be resolved between two lines and
    regenerate wildly between them): a band starting at a few ``df`` gets none below.

    Parameters
    ----------
    f_lo, f_hi : float
        Band edges in Hz.
    df : float
        Line spacing in Hz.
    lower, upper : bool
        Pseudo-poles below / above the band.

    Returns
    -------
    ndarray of complex, shape (k,)
        Poles in rad/s (Im > 0), below the band first.
    """
    out = []
    for side, f_edge, sign in (("lower", f_lo, -1.0), ("upper", f_hi, 1.0)):
        if not (lower if side == "lower" else upper):
            continue
        for d in PSEUDO_DISTANCES:
            if f_edge * d < PSEUDO_MIN_LINES * df:
                continue
            z = min(PSEUDO_DAMPING * d, 0.3)
            wn = 2 * np.pi * f_edge * (1 + sign * d)
            out.append(wn * (-z + 1j * np.sqrt(1 - z * z)))
    return np.asarray(out, complex)


def pseudo_pole_test(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    sides: dict[str, np.ndarray],
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
) -> dict[str, dict[str, float]]:
    """Are the pseudo-poles of each band edge worth their parameters? (Akaike criterion)

    The pseudo-poles remove the bias of the residual terms when modes lie just outside the
    band, but they cost variance: with 1 % noise on the reducer's subsystem A (100-3500 Hz,
    nothing between 3.5 and 33 kHz; noise seeds 21-23) they leave the largest frequency and
    damping errors at 1.7e-4 and 4.8e-3, against 9e-5 and 1.9e-3 without them (the 4.7 %
    damped 2986 Hz mode is the worst). The pseudo-poles of one edge are kept when the drop
    of the residual sum of squares they bring, in units of the noise variance of the full
    model, exceeds the Akaike (AIC) penalty of their parameters (Akaike, "A new look at the
    statistical model identification", IEEE Trans. Autom. Control 19, 1974)::

        (RSS_without - RSS_with) / sigma^2 > 2 p,   sigma^2 = RSS_with / (N - P)

    with ``p = 2 k n_cols`` real parameters for the ``k`` pseudo-poles of that edge and
    ``N = 2 n_freq n_cols`` real equations. On noise-free data any real improvement passes.
    The Schwarz (BIC) penalty ``p ln N`` was tried and rejected: it also dropped the
    pseudo-poles of a mode 4.6 % above the band (``benchmarks/modal_fit.py``, 1 reference),
    whose in-band neighbour's damping error then rose from 0.8 % to 2.6 %; AIC keeps them
    there and drops them on the reducer subsystems as BIC does.

    Parameters
    ----------
    poles : ndarray, shape (m,)
        All the other poles of the model (modes and residual poles).
    omega : ndarray, shape (n_freq,)
    Hw : ndarray, shape (n_freq, n_cols)
        FRFs, columns weighted as in the refinement (unit RMS).
    sides : dict
        ``{"lower": pseudo-poles, "upper": pseudo-poles}`` (either may be empty).
    quantity, lower, n_upper
        Residual terms of the model.

    Returns
    -------
    dict
        Per side: ``keep`` (bool), ``gain`` ((RSS_without - RSS_with) / sigma^2) and
        ``penalty`` (2 p).
    """
    n_c = Hw.shape[1]
    allp = np.concatenate([poles] + [v for v in sides.values()])
    n_eq = 2 * Hw.size
    dof = max(n_eq - (2 * allp.size + (2 if lower else 0) + 2 * n_upper) * n_c, 1)
    # one factorisation of the whole design: the RSS without the columns g is RSS + ||U_g^T
    # z||^2 (the downdate of :func:`_downdated_significance`: e_(-g) = e + Q U_g U_g^T z, e
    # orthogonal to Q), unless the design is ill-conditioned (then refits)
    M = allp.size
    offsets, k0 = {}, poles.size
    for name, ps in sides.items():
        offsets[name] = np.arange(k0, k0 + ps.size)
        k0 += ps.size
    # (the design kept for this pole set, :func:`_design`: the significance at the refined
    # poles, the same model, then derives its factor from this one, :func:`_factor`)
    Q, R = _factor(_design(allp, omega, quantity, lower, n_upper))
    sv = np.linalg.svd(R, compute_uv=False)
    rhs = np.concatenate([Hw.real, Hw.imag], axis=0)
    z = Q.T @ rhs
    e = Q @ z
    np.subtract(rhs, e, out=e)
    ev = e.reshape(-1)
    rss = float(ev @ ev)
    sigma2 = max(rss / dof, 1e-300)
    downdate = bool(sv[-1] > sv[0] / SIGNIFICANCE_DOWNDATE_COND)
    W = np.linalg.solve(R.T, np.eye(R.shape[0])) if downdate else None
    out = {}
    for name, ps in sides.items():
        if ps.size == 0:
            out[name] = {"keep": False, "gain": 0.0, "penalty": 0.0}
            continue
        if downdate:
            U = np.linalg.qr(W[:, np.concatenate([offsets[name], M + offsets[name]])])[0]
            uz = U.T @ z
            gain = float(np.einsum("ij,ij->", uz, uz)) / sigma2
        else:
            rest = np.concatenate([poles] + [v for k, v in sides.items() if k != name])
            rss_wo = float(np.sum(np.abs(_projection_residual(
                basis(rest, omega, quantity, lower, n_upper), Hw)) ** 2))
            gain = (rss_wo - rss) / sigma2
        penalty = 2.0 * (2 * ps.size * n_c)  # Akaike: 2 per real parameter
        out[name] = {"keep": bool(gain > penalty), "gain": float(gain), "penalty": float(penalty)}
    return out


def significance(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
    fixed: np.ndarray | None = None,
    groups: list[list[int]] | None = None,
) -> np.ndarray:
    """Share of the data near its frequency that each mode alone accounts for.

    For mode r: the LSFD (all poles, residual terms, ``fixed`` pseudo-poles) is refitted
    without it (by downdating one QR of the full design, :func:`_downdated_significance`;
    by true refits when that design is ill-conditioned; the design and its factor are those
    kept for the pole set by :func:`_design`, shared with the LSFD and the evidence of the
    same model, or derived from a kept superset, :func:`_factor`); the increase of the squared
    residual over the lines within
    ``+-max(SIGNIFICANCE_ZETAS * zeta_r, SIGNIFICANCE_MIN_WINDOW)`` (relative) of ``|lambda_r|``,
    summed over the FRF columns, divided by the energy of the data over the same lines,
    square-rooted::

        s_r = sqrt( sum_c (||e_c^(-r)||_W^2 - ||e_c||_W^2) / sum_c ||H_c||_W^2 )

    It is the part of the data that no other term of the model can take over (a marginal
    contribution, not the size of the mode's own term: two nearly collinear heavily damped
    poles, e.g. a ghost next to a true mode, may carry large opposite residues that cancel).
    About 0.05-1 for the modes of the reducer assembly (column-scaled FRFs: the weakest are the
    4.5 % damped modes near 2.9 kHz); 1e-3 for the "ghost" poles of coupled predictions (a
    subsystem pole nearly cancelled by a zero: the coupled FRF keeps it with a residue of the
    order of the error of the fitted subsystem residues).

    Parameters
    ----------
    poles : ndarray, shape (m,)
    omega : ndarray, shape (n_freq,)
    Hw : ndarray, shape (n_freq, n_cols)
        FRFs, columns scaled to unit RMS over the band (the column weighting of the sum).
    quantity, lower, n_upper, fixed
        The model of :func:`lsfd` (``fixed`` poles are part of the residual terms).
    groups : list of list of int, optional
        Sets of modes (indices into ``poles``) removed together, each over the union of its
        members' windows: the share of the data no term outside the group can take over.
        Default: each mode on its own.

    Returns
    -------
    ndarray, shape (m,) or (len(groups),)
    """
    poles = np.asarray(poles, complex)
    fixed = np.zeros(0, complex) if fixed is None else np.asarray(fixed, complex)
    m, M = poles.size, poles.size + fixed.size
    d = _design(np.concatenate([poles, fixed]), omega, quantity, lower, n_upper)
    own = []
    for r in range(m):
        wr = abs(poles[r])
        hw = max(SIGNIFICANCE_ZETAS * (-poles[r].real / wr), SIGNIFICANCE_MIN_WINDOW)
        own.append((omega >= wr * (1 - hw)) & (omega <= wr * (1 + hw)))
    groups = [[r] for r in range(m)] if groups is None else [list(g) for g in groups]
    windows = [np.any([own[r] for r in g], axis=0) for g in groups]
    cols = [[r for r in g] + [M + r for r in g] for g in groups]
    fast = _downdated_significance(None, Hw, cols, windows, d)
    if fast is not None:
        return fast
    return _refitted_significance(d.G, Hw, cols, windows)


#: Above this condition number of the column-scaled design, :func:`significance` refits
#: instead of downdating (the downdate's subspace is then known to about ``cond * eps``).
SIGNIFICANCE_DOWNDATE_COND = 1e8


def _downdated_significance(G: np.ndarray | None, Hw: np.ndarray, groups: list[list[int]],
                            windows: list[np.ndarray],
                            design: _Design | None = None) -> np.ndarray | None:
    """:func:`significance` from one QR of the full design (None if it is ill-conditioned).

    With the column-scaled real design ``X = Q R``, ``z = Q^T y`` and ``W = R^-T``, the
    residual of the least-squares refit without the columns ``g`` is (the restricted
    least-squares solution ``beta - Sigma_:g Sigma_gg^-1 beta_g``, ``Sigma = (X^T X)^-1``;
    e.g. Seber & Lee, *Linear Regression Analysis*, 2nd ed., sec. 4.3)::

        e_(-g) = e + Q W_g (W_g^T W_g)^-1 W_g^T z = e + Q U_g U_g^T z

    ``U_g`` an orthonormal basis of the columns ``g`` of ``W``: a projection in the
    p-dimensional coefficient space per mode instead of a QR of the (2 n_freq, p) design,
    evaluated on the mode's window only. Agrees with the refit to round-off on
    well-conditioned designs (``tests/test_modal.py``). ``design``: the :func:`_design` of
    ``G`` (its factor is then computed once for all users; ``G`` may then be None).
    """
    n = Hw.shape[0]
    if design is None:
        assert G is not None
        P = np.concatenate([G.real, G.imag], axis=0)
        sc = np.linalg.norm(P, axis=0)
        sc[sc == 0] = 1.0
        Q, R, _ = orthonormal_factor(P / sc)  # CholeskyQR2 (Householder fallback)

        def qx(X, rows=None):  # Q X, Q[rows] X
            return (Q if rows is None else Q[rows]) @ X
    else:
        R = _factor_r(design)

        def qx(X, rows=None):  # (a derived factor applied without forming it)
            return _Q_times(design, X, rows)
    sv = np.linalg.svd(R, compute_uv=False)
    if not sv[-1] > sv[0] / SIGNIFICANCE_DOWNDATE_COND:
        return None
    W = np.linalg.solve(R.T, np.eye(R.shape[0]))  # R^-T (p x p; p is small)
    rhs = np.concatenate([Hw.real, Hw.imag], axis=0)
    z = Q.T @ rhs if design is None else _coordinates(design, Hw, rhs)
    # the residual e = rhs - Q z on the lines of the windows only (the rest is never read:
    # a (lines x p x n_cols) product saved where the windows leave lines out)
    u = np.flatnonzero(np.any(windows, axis=0)) if windows else np.zeros(0, int)
    if u.size > n // 2:
        e = qx(z)
        np.subtract(rhs, e, out=e)  # e = rhs - Q z, in place
    else:
        e = np.zeros_like(rhs)
        for rows in (u, n + u):
            e[rows] = rhs[rows] - qx(z, rows)
    h2 = np.einsum("ij,ij->i", rhs, rhs)
    h2 = h2[:n] + h2[n:]  # data energy per line
    out = np.zeros(len(groups))
    Us = _stacked_qr(W, groups)
    for r, win in enumerate(windows):  # modes (groups), not lines
        k = np.flatnonzero(win)
        energy = float(np.sum(h2[k]))
        if energy == 0:
            continue
        # the lines of the window: two slices (a window is an interval of lines) or indices
        top = slice(k[0], k[-1] + 1) if k[-1] - k[0] + 1 == k.size else k
        bot = slice(n + k[0], n + k[-1] + 1) if k[-1] - k[0] + 1 == k.size else n + k
        U = Us[r]
        # ||e_w + A t||^2 - ||e_w||^2 = 2 <A^T e_w, t> + <(A^T A) t, t>, A = Q_w U (lines x
        # 2|g|), t = U^T z: no (lines x n_cols) temporary, and no difference of large sums
        t = U.T @ z
        gain = 0.0
        for rows in (top, bot):
            A = qx(U, rows)
            gain += float(2.0 * np.einsum("kc,kc->", A.T @ e[rows], t)
                          + np.einsum("kc,kc->", (A.T @ A) @ t, t))
        out[r] = np.sqrt(max(gain, 0.0) / energy)
    return out


def _stacked_qr(W: np.ndarray, groups: list[list[int]]) -> list[np.ndarray]:
    """``numpy.linalg.qr(W[:, g])[0]`` for each column group ``g``: one stacked (batched) QR
    per group size, the same LAPACK factorisation of each matrix (the same numbers) without a
    call per group."""
    out: list = [None] * len(groups)
    sizes = np.array([len(g) for g in groups], int)
    for k in np.unique(sizes):  # group sizes (one or two), not groups
        idx = np.flatnonzero(sizes == k)
        cols = np.array([groups[i] for i in idx], int)  # (groups, k)
        U = np.linalg.qr(np.moveaxis(W[:, cols], 1, 0))[0]  # (groups, p, k)
        for j, i in enumerate(idx):
            out[i] = U[j]
    return out


def _refitted_significance(G: np.ndarray, Hw: np.ndarray, groups: list[list[int]],
                           windows: list[np.ndarray]) -> np.ndarray:
    """:func:`significance` by one QR refit per mode (robust to a nearly redundant basis);
    ``groups``: the basis columns removed for each entry."""
    e0 = np.abs(_projection_residual(G, Hw)) ** 2
    out = np.zeros(len(windows))
    for r, win in enumerate(windows):  # one refit per mode (not per line)
        energy = float(np.sum(np.abs(Hw[win]) ** 2))
        if energy == 0:
            continue
        keep = np.ones(G.shape[1], bool)
        keep[groups[r]] = False
        er = np.abs(_projection_residual(G[:, keep], Hw)[win]) ** 2
        out[r] = np.sqrt(max(float(np.sum(er) - np.sum(e0[win])), 0.0) / energy)
    return out


def prune_pseudo_poles(pseudo: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """The pseudo-poles farther than ``PSEUDO_CLEARANCE`` half-power half-widths from every pole.

    Pseudo-poles stand for the unseen modes beyond the band edges. Next to a mode at an edge
    (seen by the LSCF, in the band or in its margin) they would only duplicate it, and they
    can take a broad mode over: without them, it keeps its own share of the data.

    Parameters
    ----------
    pseudo : ndarray, shape (k,)
    poles : ndarray, shape (m,)

    Returns
    -------
    ndarray, shape (k',)
    """
    pseudo = np.asarray(pseudo, complex)
    poles = np.asarray(poles, complex)
    if pseudo.size == 0 or poles.size == 0:
        return pseudo
    wr = np.abs(poles)
    half = PSEUDO_CLEARANCE * np.maximum(-poles.real, 1e-12 * wr)  # zeta_r w_r
    near = np.abs(np.abs(pseudo)[:, None] - wr[None, :]) < half[None, :]
    return pseudo[~near.any(axis=1)]


def pseudo_poles_can_absorb(pseudo: np.ndarray, poles: np.ndarray) -> bool:
    """Can the pseudo-poles of one edge take part of a mode over? (trigger of the fair test)

    True when a pseudo-pole lies within ``PSEUDO_CLEARANCE`` half-power half-widths
    ``zeta_r omega_r`` of one of ``poles`` (the criterion of :func:`prune_pseudo_poles`): the
    pseudo-pole's response then overlaps the mode's, the two are nearly collinear over the
    band, and a refinement made with the pseudo-poles can move part of the mode into them.
    Far from every pole (a lightly damped mode more than 3 half-widths from the nearest
    pseudo-pole, 2 % beyond the edge) the pseudo-poles follow only the out-of-band dynamics
    and :func:`pseudo_pole_test` at the poles refined with them is fair.

    Parameters
    ----------
    pseudo : ndarray, shape (k,)
        Pseudo-poles of one edge (rad/s).
    poles : ndarray, shape (m,)
        Poles of the model (rad/s).

    Returns
    -------
    bool
    """
    pseudo = np.asarray(pseudo, complex)
    return bool(pseudo.size and prune_pseudo_poles(pseudo, poles).size < pseudo.size)


def pseudo_pole_test_at_optima(
    cost_with: float,
    cost_without: float,
    Hw: np.ndarray,
    n_poles: int,
    n_free: int,
    n_pseudo: int,
    lower: bool = True,
    n_upper: int = 1,
) -> dict[str, float]:
    """The Akaike test of :func:`pseudo_pole_test` between two models each at its own optimum.

    ``pseudo_pole_test`` removes the pseudo-poles of an edge at the poles refined with them.
    A broad mode next to that edge is then partly represented by the pseudo-poles (its pole
    refined with them drifts, or stops on its search bound), and removing them at those poles
    costs more than removing them and letting the poles move. The fair comparison is of the
    two nested models at their own least-squares optima (the likelihood-ratio form of AIC,
    Akaike 1974; Seber & Wild, *Nonlinear Regression*, 1989, section 5.3)::

        (RSS_without - RSS_with) / sigma^2 > 2 p,   sigma^2 = RSS_with / (N - P)

    with ``RSS = 2 cost`` of each refinement (:func:`refine_poles`, unit column weights),
    ``p = 2 k n_cols`` the real parameters of the ``k`` pseudo-poles, ``N = 2 n_freq n_cols``
    real equations and ``P`` all real parameters of the model with them (the linear
    coefficients of every column, ``2 (n_poles + lower + n_upper)`` each, and the ``2 n_free``
    pole parameters).

    Parameters
    ----------
    cost_with, cost_without : float
        ``cost_end`` of the refinements with and without the pseudo-poles of the edge.
    Hw : ndarray, shape (n_freq, n_cols)
        The weighted FRFs of the refinement (only the shape is used).
    n_poles : int
        Poles of the model with the pseudo-poles (modes, residual poles, every pseudo-pole).
    n_free : int
        Poles refined (free).
    n_pseudo : int
        Pseudo-poles of the edge tested.
    lower, n_upper
        Residual terms of the model.

    Returns
    -------
    dict
        ``keep`` (bool), ``gain_at_optima`` ((RSS_without - RSS_with) / sigma^2) and
        ``penalty`` (2 p).
    """
    n_f, n_c = Hw.shape
    n_eq = 2 * n_f * n_c
    n_par = 2 * (n_poles + int(lower) + n_upper) * n_c + 2 * n_free
    sigma2 = max(2.0 * cost_with / max(n_eq - n_par, 1), 1e-300)
    gain = 2.0 * (cost_without - cost_with) / sigma2
    penalty = 2.0 * (2 * n_pseudo * n_c)
    return {"keep": bool(gain > penalty), "gain_at_optima": float(gain),
            "penalty": float(penalty)}


def drop_insignificant(
    poles: np.ndarray,
    omega: np.ndarray,
    Hw: np.ndarray,
    threshold: float,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
    pseudo: np.ndarray | None = None,
    others: np.ndarray | None = None,
    partners: list[list[int]] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Backward elimination of the insignificant modes (ghost and noise poles).

    A mode is insignificant when its :func:`significance` is below ``threshold`` in the model
    with the classical residual terms (mass line, stiffness polynomial) *and* below
    ``PSEUDO_SIGNIFICANCE * threshold`` in the model with the pseudo-poles as well. The two
    models fail in opposite ways: with the pseudo-poles (a rich smooth basis) a broad,
    heavily damped mode near an edge of a narrow band is partly taken over by them (2992 Hz,
    4.7 % damping, in 2500-3500 Hz: 0.003), without them the band edges are poorly modelled
    and a ghost next to an edge takes up some of that misfit (2808 Hz in 1500-3500 Hz:
    0.027). Over the reducer cases (full band and 14 sub-bands, truth and coupled
    predictions) the true modes score >= 0.075 / >= 0.018 and the ghosts <= 0.027 / <= 0.003.
    The least significant mode (the lower of the two ratios to their thresholds) goes first
    and the others are re-evaluated without it: a ghost next to a true mode takes part of the
    true mode's share while both are in the model.

    Parameters
    ----------
    poles : ndarray, shape (m,)
        The modes to test.
    omega, Hw, quantity, lower, n_upper
        See :func:`significance`.
    pseudo : ndarray, optional
        Pseudo-poles (pruned next to the poles, :func:`prune_pseudo_poles`).
    others : ndarray, optional
        Poles that stay in both models, untested (residual poles).
    partners : list of list of int, optional
        For each mode, the modes (indices into ``poles``) it overlaps with: distinct roots of
        the same model orders within each other's bandwidth (heavily damped close modes, see
        :func:`fbslab.modal.picker.overlapping`). Such a mode shares its data with its
        partners, so its own marginal share is small (a pair 1.2 % apart at 10 % damping:
        0.007); it is kept when the group of it and its partners is significant and it carries
        at least ``GROUP_SIGNIFICANCE_FLOOR`` of the threshold alone (without pseudo-poles).
        Whether each is a mode is then for the evidence test (:mod:`fbslab.modal.evidence`,
        in units of the noise).

    Returns
    -------
    keep : ndarray of bool, shape (m,)
    sig : ndarray, shape (m,)
        Significance without pseudo-poles: in the final model for the kept modes, when
        eliminated for the others.
    sig_pseudo : ndarray, shape (m,)
        The same with the pseudo-poles.
    """
    poles = np.asarray(poles, complex)
    others = np.zeros(0, complex) if others is None else np.asarray(others, complex)
    pseudo = np.zeros(0, complex) if pseudo is None else np.asarray(pseudo, complex)
    pseudo = prune_pseudo_poles(pseudo, np.concatenate([poles, others]))
    keep = np.ones(poles.size, bool)
    sig = np.full(poles.size, np.nan)
    sig_p = np.full(poles.size, np.nan)
    while keep.any():  # one round per eliminated mode
        idx = np.flatnonzero(keep)
        # with the pseudo-poles first: the factor of the model without them is then derived
        # from it (fbslab.modal.lsfd._factor), not computed again
        s_p = significance(poles[idx], omega, Hw, quantity, lower, n_upper,
                           np.concatenate([others, pseudo])) if pseudo.size else None
        s_n = significance(poles[idx], omega, Hw, quantity, lower, n_upper, others)
        s_p = s_n if s_p is None else s_p
        sig[idx], sig_p[idx] = s_n, s_p
        score = np.maximum(s_n / threshold, s_p / (PSEUDO_SIGNIFICANCE * threshold))
        if partners is not None:
            pos = {int(j): a for a, j in enumerate(idx)}
            grouped = [a for a, j in enumerate(idx) if score[a] < 1
                       and s_n[a] >= GROUP_SIGNIFICANCE_FLOOR * threshold
                       and any(int(q) in pos for q in partners[j])]
            if grouped:
                groups = [[a] + [pos[int(q)] for q in partners[idx[a]] if int(q) in pos]
                          for a in grouped]
                g_n = significance(poles[idx], omega, Hw, quantity, lower, n_upper, others,
                                   groups=groups)
                g_p = significance(poles[idx], omega, Hw, quantity, lower, n_upper,
                                   np.concatenate([others, pseudo]), groups=groups) \
                    if pseudo.size else g_n
                g_score = np.maximum(g_n / threshold, g_p / (PSEUDO_SIGNIFICANCE * threshold))
                for a, gs in zip(grouped, g_score):
                    if gs >= 1:
                        score[a] = 1.0  # significant with its overlapping partners
        k = int(np.argmin(score))
        if score[k] >= 1:
            break
        keep[idx[k]] = False
    return keep, sig, sig_p


#: The pole refinement stops when its Gauss-Newton step is shorter than this many standard
#: errors of the poles (:func:`fbslab._lm.minimize`, statistical rule; Mahalanobis length over
#: all the refined poles). On the 60 x 3 x 8000 benchmark file (``benchmarks/modal_fit.py``):
#: 58 evaluations against 178 to the relative 1e-12 rule (152 for the former LM), every pole
#: that ends as a mode within 0.055 of its standard errors of the 1e-12 optimum (two ghost
#: poles, damping standard error 10 %, within 0.44: the quadratic model is poor there).
STAT_TOL = 0.05
#: Refinement passes at most: after each, the poles that ended on a bound of their search box
#: are put back at their start and held, and the others refined again.
MAX_PASSES = 4
#: A pass (but the last) ends as soon as a pole has stayed on a bound for this many
#: iterations: it will be held at its start anyway, and the others need not converge first.
PINNED_ITERATIONS = 5
#: Sub-band refinement (:func:`refine_poles`): free poles whose bands ``omega_d +-
#: SUBBAND_GROUP |sigma|`` overlap are refined together (close modes), ...
SUBBAND_GROUP = 1.0
#: ... each group on the lines within ``SUBBAND_HALFWIDTHS`` half-power half-widths
#: ``|sigma|`` of its poles, ...
SUBBAND_HALFWIDTHS = 8.0
#: ... and at least this many lines, or four per real basis column (the other poles and the
#: residual terms are in the window's basis with free residues), whichever is more.
SUBBAND_MIN_LINES = 64
#: Default of :func:`refine_poles`' ``subband``. Off: on the 60 x 3 x 8000 benchmark file the
#: sub-bands cut the refinement from 18.7 to 5.8 CPU s (the fit from 27 to 14), the same
#: 21 modes, but a window reverts a weak ghost pole that the full-data passes shrink to an
#: insignificant one instead (a flat valley: the choice depends on the path and on the lines
#: outside the window); three neighbouring modes then move by 0.7-1.9 of their standard
#: errors, and the one-reference close-pair test of tests/test_modal.py gets the warning for
#: such a ghost (the same six modes). Measurements: README, *Modal identification*, Speed.
SUBBAND = False


def refine_poles(
    poles: np.ndarray,
    omega: np.ndarray,
    H2d: np.ndarray,
    weights: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
    freq_window: float = 0.02,
    zeta_max: float = 0.5,
    max_iter: int = 100,
    xtol: float = 1e-12,
    ftol: float = 1e-12,
    fixed: np.ndarray | None = None,
    stat_tol: float = STAT_TOL,
    subband: bool | None = None,
    revert_pinned: bool = False,
    stop_at_bound: bool = False,
):
    """Output-error least-squares refinement of the poles (variable projection).

    Minimises ``sum_c w_c^2 || H_c - model_c(poles) ||^2`` over the poles, the residues and
    residuals being eliminated by LSFD at every step.

    Parameters
    ----------
    poles : ndarray, shape (m,)
        Starting poles (rad/s, Im > 0), e.g. the median LSCF poles of the picked clusters.
    omega : ndarray, shape (n_freq,)
    H2d : ndarray, shape (n_freq, n_cols)
    weights : ndarray, shape (n_cols,)
        Column weights, e.g. 1 / RMS of each FRF (noise floor proportional to the RMS).
    quantity : str
    lower, n_upper : bool, int
        Residual terms of the model (see the module docstring).
    freq_window : float
        Each damped frequency stays within ``+- freq_window`` (relative) of its start.
    zeta_max : float
        Bound on the damping ratios.
    max_iter : int
        Levenberg-Marquardt iterations (trial evaluations) at most, per pass.
    xtol, ftol : float
        Stop when the largest relative pole change, or the relative cost decrease, of an
        accepted step falls below these (what stops it on noise-free data).
    fixed : ndarray, shape (k,), optional
        Poles kept in the model (free residues) but not refined, e.g. :func:`pseudo_poles`.
    stat_tol : float
        Statistical stopping rule: stop when the Gauss-Newton step is shorter than
        ``stat_tol`` standard errors of the poles (:func:`fbslab._lm.minimize`); 0 disables it.
    subband : bool, optional
        Refine groups of close poles on the lines near them first (:func:`_subband_start`),
        then the poles no window reverted together on all the lines from there, with the
        same passes and revert rule (the result is a full-data optimum of those poles).
        False: the full-data refinement only. Default ``SUBBAND``.
    revert_pinned : bool
        A pass stopped by a pole that stayed ``PINNED_ITERATIONS`` on a bound reverts only
        the poles that did so; the others that touch a bound at that moment go on (used in
        the sub-bands: the poles are reverted one at a time, as the full refinement's passes
        do when the other poles are far from settled).
    stop_at_bound : bool
        End after the first pass that puts a pole on a bound (it is reverted and listed in
        ``at_bound`` and ``reverted`` as usual), without refining the others again: for a
        caller that rejects any refinement with a pole on its bound (e.g. the two-pole test
        of :func:`fbslab.modal.fit._split_merged`), whose decision is then already made.

    Returns
    -------
    poles : ndarray, shape (m,)
    info : dict
        ``nfev``, ``iterations``, ``cost_start``, ``cost_end`` (half the weighted sum of
        squares), ``status`` ("converged", "max_iter" or "no descent"), ``at_bound`` (indices
        of poles that ended on a bound of the search box) and ``reverted`` (the same poles:
        a pole on its bound is absorbing something the model lacks, e.g. a missed mode or a
        ghost next to it; it is put back at its start value and held there while the others
        are refined again, up to ``MAX_PASSES`` passes, a pass ending as soon as a pole has
        stayed ``PINNED_ITERATIONS`` iterations on a bound), ``passes`` (per pass: free
        poles, evaluations, the stopping rule that ended it and the last Gauss-Newton step in
        standard errors) and ``subband`` (None, or the groups, their lines and evaluations:
        :func:`_subband_start`; ``nfev`` and ``passes`` count the full-data evaluations only).

    Notes
    -----
    Levenberg-Marquardt by :func:`fbslab._lm.minimize` over ``(log(-sigma), omega_d)`` of the
    free poles (a damping is a scale parameter: a ghost pole growing its damping tenfold takes
    a few steps instead of tens), projected steps in the search box, the statistical stopping
    rule (``stat_tol``). Each evaluation factors only the free poles' columns against the
    fixed part of the basis, factored once (:class:`_FixedSplit`). Gauss-Newton normal
    equations with Kaufman's Jacobian (:func:`normal_equations`), assembled without forming
    the Jacobian: with ``D`` the derivatives of the basis columns of the free poles and ``E = (I -
    Q Q^T) D``, ``J^T J[(t,k),(u,v)] = scale^2 sum_{g,h} (E^T E)[(t,k,g),(u,v,h)] C2[g,k,h,v]``
    with ``C2[g,k,h,v] = sum_c c_gkc c_hvc`` (the coefficient Gram matrix), O(m^2) work after
    ``E^T E`` whatever the number of FRF columns.
    """
    poles = np.asarray(poles, complex)
    fixed = np.zeros(0, complex) if fixed is None else np.asarray(fixed, complex)
    m = poles.size
    scale = float(np.max(omega))
    Yw = H2d * weights[None, :]
    wd0 = poles.imag / scale
    sig_lo = -zeta_max / np.sqrt(1 - zeta_max**2) * wd0 * (1 + freq_window)
    lo_all = np.concatenate([sig_lo, wd0 * (1 - freq_window)])
    hi_all = np.concatenate([np.full(m, -1e-9) * wd0, wd0 * (1 + freq_window)])
    x_all = np.concatenate([poles.real, poles.imag]) / scale
    x_all = np.clip(x_all, lo_all + 1e-12 * np.abs(lo_all), hi_all - 1e-12 * np.abs(hi_all))
    free = np.ones(m, bool)
    total = {"nfev": 0, "iterations": 0}
    cost_last = None
    cost0 = None
    reverted: list[int] = []
    at_bound: list[int] = []
    passes: list[dict] = []
    sub = None
    if (SUBBAND if subband is None else subband) and m:
        sub = _subband_start(poles, x_all, scale, omega, H2d, weights, quantity, lower, n_upper,
                             freq_window, zeta_max, max_iter, xtol, ftol, fixed, stat_tol)
    if sub is not None:
        # the poles a window reverted stay held at their start; the full-data passes below
        # refine the others from the windows' optimum (and revert any that ends on a bound)
        x_all = sub.pop("x")
        at_bound, reverted = list(sub["at_bound"]), list(sub["reverted"])
        free[reverted] = False
        cost0 = 0.5 * float(np.sum(_residual(np.concatenate([poles, fixed]), omega, Yw,
                                              quantity, lower, n_upper)[0] ** 2))
    for attempt in range(MAX_PASSES):  # another pass when poles ended on their bounds
        last = attempt == MAX_PASSES - 1
        idx = np.flatnonzero(free)
        held = (x_all[:m][~free] + 1j * x_all[m:][~free]) * scale
        sel = np.concatenate([idx, idx + m])
        x, res = _levenberg_marquardt(
            x_all[sel], lo_all[sel], hi_all[sel], np.concatenate([held, fixed]), omega, Yw,
            quantity, lower, n_upper, scale, max_iter, xtol, ftol, stat_tol,
            pinned=None if last else PINNED_ITERATIONS)
        total["nfev"] += res["nfev"]
        total["iterations"] += res["iterations"]
        passes.append({"poles": int(idx.size), "nfev": int(res["nfev"]),
                       "stop": str(res.get("stop", res["status"])),
                       "step_std": float(res.get("step_std", np.nan))})
        if cost0 is None:
            cost0 = res["cost_start"]
        lo, hi = lo_all[sel], hi_all[sel]
        edge = (np.abs(x - lo) <= 1e-9 * np.abs(lo)) | (np.abs(x - hi) <= 1e-9 * np.abs(hi))
        if revert_pinned and res.get("stop") == "stopped":
            edge &= res["pinned"]
        k_edge = sorted({int(idx[k % idx.size]) for k in np.flatnonzero(edge)})
        x_all[sel] = x
        if attempt == 0:
            at_bound = sorted(set(at_bound) | set(k_edge))
        if not k_edge:
            # the poles are the search's last accepted point: its cost is the one evaluated
            # there (the same projection, factored by blocks, to round-off)
            cost_last = res.get("cost_end")
            break
        cost_last = None
        for k in k_edge:  # revert to the start and hold
            x_all[k], x_all[m + k] = poles.real[k] / scale, poles.imag[k] / scale
            free[k] = False
        reverted = sorted(set(reverted) | set(k_edge))
        if stop_at_bound and not last:
            res["status"] = "pole on bound (stopped)"
            break
        if last:  # still on a bound after the last pass: kept at the start value too
            if res["status"] == "converged":
                res["status"] = "converged (poles on bound reverted)"
            break
        if not free.any():
            break
    out = (x_all[:m] + 1j * x_all[m:]) * scale
    if m and cost_last is not None:
        cost_end = float(cost_last)
    else:
        cost_end = 0.5 * float(np.sum(_residual(np.concatenate([out, fixed]), omega, Yw,
                                                 quantity, lower, n_upper)[0] ** 2))
    return out, {"nfev": total["nfev"], "iterations": total["iterations"],
                 "cost_start": float(cost0 if cost0 is not None else cost_end),
                 "cost_end": cost_end, "status": res["status"], "at_bound": at_bound,
                 "reverted": reverted, "passes": passes, "subband": sub}


def _subband_groups(lam: np.ndarray, omega: np.ndarray, n_basis: int):
    """Groups of close poles and the lines of each group's window.

    Poles whose bands ``omega_d +- SUBBAND_GROUP |sigma|`` overlap form a group (a chain of
    overlaps: close modes are refined together). A group's window is the lines within
    ``SUBBAND_HALFWIDTHS |sigma|`` of its poles, widened about its centre to at least
    ``max(SUBBAND_MIN_LINES, 2 n_basis)`` lines (four real rows per real basis column).

    Parameters
    ----------
    lam : ndarray, shape (m,)
        Poles (rad/s).
    omega : ndarray, shape (n_freq,)
    n_basis : int
        Real basis columns of a window's model (all poles and the residual terms).

    Returns
    -------
    list of (ndarray of int, ndarray of int)
        Per group, the indices of its poles and of its window's lines (ascending).
    """
    wd, hw = lam.imag, np.abs(lam.real)
    order = np.argsort(wd)
    lo_g, hi_g = wd - SUBBAND_GROUP * hw, wd + SUBBAND_GROUP * hw
    groups: list[list[int]] = []
    reach = -np.inf
    for k in order:  # poles (few), not lines
        if groups and lo_g[k] <= reach:  # overlaps the group so far
            groups[-1].append(int(k))
            reach = max(reach, hi_g[k])
        else:
            groups.append([int(k)])
            reach = hi_g[k]
    need = min(omega.size, max(SUBBAND_MIN_LINES, 2 * n_basis))
    out = []
    for g in groups:
        g = np.array(sorted(g))
        a = np.min(wd[g] - SUBBAND_HALFWIDTHS * hw[g])
        b = np.max(wd[g] + SUBBAND_HALFWIDTHS * hw[g])
        lines = np.flatnonzero((omega >= a) & (omega <= b))
        if lines.size < need:  # the nearest lines to the window's centre
            lines = np.sort(np.argsort(np.abs(omega - 0.5 * (a + b)), kind="stable")[:need])
        out.append((g, lines))
    return out


def _subband_start(poles, x_all, scale, omega, H2d, weights, quantity, lower, n_upper,
                   freq_window, zeta_max, max_iter, xtol, ftol, fixed, stat_tol):
    """Start of :func:`refine_poles` from sub-band refinements (one sweep over the groups).

    A pole's basis column matters mostly near its own frequency: each group of close poles
    (:func:`_subband_groups`) is refined by :func:`refine_poles` on its window's lines only,
    every other pole (at its latest value: a Gauss-Seidel sweep), the ``fixed`` poles and the
    residual terms held in the window's basis with free residues, with the same search box
    (from the same start) and the same revert rule (a pole that ends on its bound is put back
    at its start and held; a pass stopped by a pinned pole reverts that one only:
    ``revert_pinned``). The groups go smallest first. The windows together hold a few times
    the data's lines, so a sweep costs a few full-data evaluations per iteration. The caller then refines all
    free poles on all the lines from there (the result is the full-data optimum of the poles
    left free). Exact for well-determined poles (``tests/test_refine_subband.py``); a weak
    ghost pole (a flat valley, an optimum the tails outside the window decide) may be
    reverted here where the full-data passes would not, or the reverse.

    Returns
    -------
    dict or None
        ``x`` (the start, ``[sigma, omega_d] / scale``), ``reverted`` and ``at_bound``
        (pole indices), ``groups`` (per group: poles, lines, nfev, status, reverted,
        at_bound), ``line_evaluations`` (lines times evaluations, summed); None when a
        single group spans more than half the lines (no cheaper than the full refinement).
    """
    m = poles.size
    n_basis = 2 * (m + fixed.size) + 2 * bool(lower) + 2 * n_upper
    groups = _subband_groups(poles, omega, n_basis)
    if len(groups) < 2 and 2 * groups[0][1].size > omega.size:
        return None  # one group over most lines: no cheaper than the full refinement
    x = x_all.copy()
    reverted: set[int] = set()
    at_bound: set[int] = set()
    # the small groups first (isolated modes settle in a step or two), so that the groups of
    # close modes see their neighbours refined
    groups.sort(key=lambda gl: gl[0].size)
    info = []
    for g, lines in groups:  # groups of poles (few), not lines
        cur = (x[:m] + 1j * x[m:]) * scale
        others = np.concatenate([np.delete(cur, g), fixed])
        pg, ri = refine_poles(poles[g], omega[lines], H2d[lines], weights, quantity, lower,
                              n_upper, freq_window, zeta_max, max_iter, xtol, ftol,
                              fixed=others, stat_tol=stat_tol, subband=False,
                              revert_pinned=True)
        x[g], x[m + g] = pg.real / scale, pg.imag / scale
        for k in ri["reverted"]:  # back at the start exactly, as refine_poles holds it
            x[g[k]], x[m + g[k]] = poles.real[g[k]] / scale, poles.imag[g[k]] / scale
        info.append({"poles": [int(k) for k in g], "lines": int(lines.size),
                     "nfev": int(ri["nfev"]), "status": str(ri["status"]),
                     "reverted": [int(g[k]) for k in ri["reverted"]],
                     "at_bound": [int(g[k]) for k in ri["at_bound"]]})
    for d in info:
        reverted |= set(d["reverted"])
        at_bound |= set(d["at_bound"])
    return {"x": x, "reverted": sorted(reverted), "at_bound": sorted(at_bound),
            "groups": info,
            "line_evaluations": int(sum(d["lines"] * d["nfev"] for d in info))}


def _residual(lam: np.ndarray, omega, Yw, quantity, lower, n_upper, Yr=None):
    """Variable-projection residual (real stacked), LSFD coefficients and Q for poles lam
    (``Yr = [Re Yw; Im Yw]``, built here if not given)."""
    G = basis(lam, omega, quantity, lower, n_upper)
    if Yr is None:
        Yr = np.concatenate([Yw.real, Yw.imag], axis=0)
    c, Q, _, _ = _solve(G, Yw, Yr)
    P = np.concatenate([G.real, G.imag], axis=0)
    return Yr - P @ c, c, Q


def _derivative_columns(lam: np.ndarray, omega: np.ndarray, quantity: str,
                        parts: tuple | None = None) -> np.ndarray:
    """Derivatives of the pole columns of the basis, real stacked, shape (2 n_freq, 2 m):
    ``[q (a^2 + b^2), i q (a^2 - b^2)]`` (see :func:`normal_equations`); ``parts``:
    :func:`_pole_parts` at ``lam`` if the caller has them."""
    m = lam.size
    n = omega.size
    # derivatives of the basis columns (g1 = q (a + b), g2 = i q (a - b)): with u = q (a^2 +
    # b^2), v = i q (a^2 - b^2), d g1 / d sigma = u, d g2 / d sigma = v, d g1 / d omega_d = v,
    # d g2 / d omega_d = -u (Cauchy-Riemann): two distinct columns per pole, D2 = [u, v],
    # real stacked (Re(i z) = -Im z, Im(i z) = Re z), shape (2 n_f, 2 [j] m)
    if parts is None:
        parts = _pole_parts(lam, omega)
    ur, ui, vr, vi = parts  # a + b = ur + i ui, a - b = vr + i vi, shape (m, n_f)
    Ar = 0.5 * ((ur * ur + vr * vr) - (ui * ui + vi * vi))  # a^2 + b^2
    Ai = ur * ui + vr * vi
    Br = ur * vr - ui * vi  # a^2 - b^2
    Bi = ur * vi + ui * vr
    if QUANTITIES[quantity]:
        q = _q(omega, quantity)[None, :]
        qr, qi = q.real, q.imag
        Ar, Ai = Ar * qr - Ai * qi, Ar * qi + Ai * qr
        Br, Bi = Br * qr - Bi * qi, Br * qi + Bi * qr
    D2 = np.empty((2 * n, 2 * m))
    D2[:n, :m], D2[n:, :m], D2[:n, m:], D2[n:, m:] = Ar.T, Ai.T, -Bi.T, Br.T
    return D2


def normal_equations(
    lam: np.ndarray,
    Cg: np.ndarray,
    Q: np.ndarray,
    r: np.ndarray,
    omega: np.ndarray,
    quantity: str,
    scale: float,
    col_var: np.ndarray | None = None,
    rC: np.ndarray | None = None,
    parts: tuple | None = None,
    *,
    D2: np.ndarray | None = None,
    QtD: tuple | None = None,
    DtR: np.ndarray | None = None,
):
    """Gauss-Newton normal equations of the variable-projection problem (Kaufman's Jacobian).

    Parameters ``x = [sigma_0..sigma_{m-1}, omega_d0..omega_d,m-1] / scale`` of the ``m`` free
    poles ``lam``; ``Cg``, ``Q``, ``r`` from the LSFD solution at the same poles (the other
    poles and the residual terms of the basis held fixed). The Jacobian of the projected residual is
    ``J = -(I - Q Q^T) D(c)`` with ``D(c)`` the derivative of the basis times the (fixed)
    coefficients (Kaufman, BIT 15, 1975, eq. 3.2; for the covariance of the nonlinear
    parameters it is exact: ``J^T J`` is the Schur complement of the full Gauss-Newton matrix
    of (residues, poles) on the poles). Assembled without forming ``J``: with ``E = (I - Q
    Q^T) D`` over the basis derivatives, ``J^T J[(t,k),(u,v)] = scale^2 sum_{g,h}
    (E^T E)[(t,k,g),(u,v,h)] C2[g,k,h,v]``, ``C2[g,k,h,v] = sum_c c_gkc c_hvc``: O(m^2) work
    after ``E^T E`` whatever the number of FRF columns.

    Parameters
    ----------
    lam : ndarray, shape (m,)
        Free poles (rad/s).
    Cg : ndarray, shape (2, m, n_cols)
        LSFD coefficients ``Re R``, ``Im R`` of the free poles.
    Q : ndarray, shape (2 n_freq, p), or tuple of such blocks
        Orthonormal basis of the whole design (free and fixed columns), or mutually
        orthogonal orthonormal blocks of it (e.g. ``(Q_x, Q_f)`` of :class:`_FixedSplit`).
    r : ndarray, shape (2 n_freq, n_cols), or None
        Residual ``[Re; Im]`` (weighted data units); only ``rC`` is used when given.
    omega : ndarray, shape (n_freq,)
    quantity : str
    scale : float
        Parameter scale (rad/s).
    col_var : ndarray, shape (n_cols,), optional
        Variance of each real residual of column c: also returns ``J^T S J`` with ``S`` the
        diagonal of those variances (the middle of the sandwich covariance).
    rC : ndarray, shape (2 n_freq, 2 m), optional
        ``r @ Cg.reshape(2 m, n_cols).T``, if the caller has it (:class:`_FixedSplit` forms it
        without the residual).
    parts : tuple of 4 ndarrays, shape (m, n_freq), optional
        :func:`_pole_parts` at ``lam`` (``a + b``, ``a - b``), if the caller has them: the
        derivatives follow without a division (``a^2 + b^2 = ((a + b)^2 + (a - b)^2) / 2``,
        ``a^2 - b^2 = (a + b)(a - b)``).
    D2 : ndarray, shape (2 n_freq, 2 m), optional
        The derivative columns (:func:`_derivative_columns`), if the caller has them.
    QtD : tuple, optional
        Per block of ``Q``, ``Q_b^T D2`` if the caller has it (None: computed here).
    DtR : ndarray, shape (2 m, n_cols), optional
        ``D2^T r``, if the caller has it (:class:`_FixedSplit` for few free poles): used
        instead of ``rC`` (``J^T r`` is the contraction of it with the coefficients).

    Returns
    -------
    JtJ : ndarray, shape (2 m, 2 m)
    Jtr : ndarray, shape (2 m,)
    JtSJ : ndarray, shape (2 m, 2 m)
        Only when ``col_var`` is given.
    """
    m = lam.size
    if D2 is None:
        D2 = _derivative_columns(lam, omega, quantity, parts)
    # E^T E = D^T D - (Q^T D)^T (Q^T D) (Q orthonormal); explicit if it cancels badly
    blocks = tuple(Q) if isinstance(Q, (tuple, list)) else (Q,)
    QtD = (None,) * len(blocks) if QtD is None else tuple(QtD)
    Bs = [Qb.T @ D2 if B is None else B for Qb, B in zip(blocks, QtD)]
    DtD = D2.T @ D2
    G2 = DtD - sum(B.T @ B for B in Bs)
    if np.any(np.diag(G2) < 1e-6 * np.diag(DtD)):
        E = D2 - sum(Qb @ B for Qb, B in zip(blocks, Bs))
        G2 = E.T @ E
    G2 = G2.reshape(2, m, 2, m).transpose(0, 2, 1, 3)  # (j, j', k, v)
    jmap = np.array([[0, 1], [1, 0]])  # (t, g) -> j
    smap = np.array([[1.0, 1.0], [1.0, -1.0]])  # (t, g) -> sign
    G6 = (G2[jmap[:, :, None, None], jmap[None, None, :, :]]
          * (smap[:, :, None, None] * smap[None, None, :, :])[..., None, None])  # t g u h k v
    C2 = np.einsum("gkc,hvc->gkhv", Cg, Cg)
    JtJ = scale**2 * np.einsum("tguhkv,gkhv->tkuv", G6, C2).reshape(2 * m, 2 * m)
    # J^T r = -scale sum_{g,c} D_(t,k,g)^T r_c c_gkc: contract r with the coefficients
    # first (2 m columns instead of n_c x 4 m products)
    if DtR is not None:  # Z[j,g,k] = sum_c (D2^T r)[(j,k),c] c_gkc
        Z = np.einsum("jkc,gkc->jgk", DtR.reshape(2, m, -1), Cg)
    else:
        if rC is None:
            rC = r @ Cg.reshape(2 * m, -1).T
        W = rC.reshape(-1, 2, m)  # (2 n_f, g, k)
        Z = np.einsum("njk,ngk->jgk", D2.reshape(-1, 2, m), W)
    Jtr = -scale * np.einsum("tg,tgk->tk", smap, Z[jmap, np.arange(2)[None, :]]).reshape(2 * m)
    if col_var is None:
        return JtJ, Jtr
    C2s = np.einsum("gkc,hvc,c->gkhv", Cg, Cg, np.asarray(col_var, float))
    JtSJ = scale**2 * np.einsum("tguhkv,gkhv->tkuv", G6, C2s).reshape(2 * m, 2 * m)
    return JtJ, Jtr, JtSJ


#: A free column (unit norm) whose norm drops below this in the projection off the fixed
#: columns is projected a second time (:class:`_FixedSplit`).
REORTH_DROP = 1 / np.sqrt(2)


def _pole_parts(lam: np.ndarray, omega: np.ndarray):
    """``a + b`` and ``a - b`` of every pole at every line, ``a = 1 / (i w - lam)``, ``b = 1 /
    (i w - conj lam)``, in real arithmetic, each of shape (m, n_freq) (row per pole).

    With ``den = (i w - lam)(i w - conj lam) = R + i I``, ``R = (w_d - w)(w_d + w) +
    sigma^2`` (the product of two differences: no cancellation of ``|lam|^2 - w^2`` near
    resonance), ``I = -2 sigma w``: ``a + b = 2 (i w - sigma) / den`` and ``a - b = 2 i w_d /
    den``. One real reciprocal per entry instead of two complex divisions.

    Returns
    -------
    ur, ui, vr, vi : ndarray, shape (m, n_freq)
        ``a + b = ur + i ui``, ``a - b = vr + i vi``.
    """
    w = omega[None, :]
    sg, wd = lam.real[:, None], lam.imag[:, None]
    R = (wd - w) * (wd + w) + sg * sg
    I = -2.0 * sg * w
    h = R * R
    h += I * I
    np.divide(2.0, h, out=h)
    R *= h  # (R - i I) h = 2 / den
    I *= h
    ur = w * I - sg * R
    ui = w * R + sg * I
    return ur, ui, wd * I, wd * R


def _free_design(lam: np.ndarray, omega: np.ndarray, quantity: str, parts: bool = False):
    """Column-scaled real design of the pole columns, ``[Re G; Im G] / s`` (Fortran order).

    ``G`` = the pole columns of :func:`basis` (``q (a + b)``, ``i q (a - b)``), written
    into one real array (``Re(i z) = -Im z``, ``Im(i z) = Re z``) and scaled to unit column
    norms ``s``; ``a + b`` and ``a - b`` from :func:`_pole_parts`.

    Returns
    -------
    X : ndarray, shape (2 n_freq, 2 m), Fortran order
    s : ndarray, shape (2 m,)
    parts : tuple of 4 ndarrays, shape (m, n_freq)
        Only with ``parts=True``: :func:`_pole_parts` (before the factor ``q``), for
        :func:`normal_equations` at the same poles.
    """
    n, m = omega.size, lam.size
    pp = _pole_parts(lam, omega)
    ur, ui, vr, vi = pp
    if QUANTITIES[quantity]:
        q = _q(omega, quantity)[None, :]
        qr, qi = q.real, q.imag
        ur, ui = ur * qr - ui * qi, ur * qi + ui * qr
        vr, vi = vr * qr - vi * qi, vr * qi + vi * qr
    XT = np.empty((2 * m, 2 * n))  # X^T, C order: X is Fortran order
    XT[:m, :n], XT[:m, n:], XT[m:, :n], XT[m:, n:] = ur, ui, -vi, vr
    s = np.sqrt(np.einsum("ij,ij->i", XT, XT))
    s[s == 0] = 1.0
    XT /= s[:, None]
    if parts:
        return XT.T, s, pp
    return XT.T, s


#: At most this many free poles: :class:`_FixedSplit` forms the derivative columns with the
#: evaluation (one pass over ``Q_f`` and one over ``r_f`` for both).
FEW_POLES = 8

#: Rows per block of the residual in :class:`_FixedSplit` (1024 x 180 doubles: 1.5 MB).
COST_BLOCK_ROWS = 1024


class _Evaluation(dict):
    """One evaluation of :class:`_FixedSplit`: ``r`` (the residual, 2 n_freq x n_cols) is
    formed only when asked for."""

    def __missing__(self, key):
        if key != "r":
            raise KeyError(key)
        r = self["Q"][0] @ self["b"]
        np.subtract(self["rf"], r, out=r)
        self["r"] = r
        return r


class _FixedSplit:
    """Variable-projection residual with the fixed part of the basis factored once.

    The basis is ``[P_x, P_f]``: the columns of the free poles, and the fixed ones (fixed
    poles, mass line, stiffness polynomial), column-scaled, real stacked. ``P_f = Q_f R_f``
    and the projected data ``r_f = (I - Q_f Q_f^T) Y`` are computed once; each evaluation
    orthogonalises only the free columns against ``Q_f`` (block classical Gram-Schmidt, a
    second time for the columns that lost more than ``1 - REORTH_DROP`` of their norm: "twice
    is enough", Giraud, Langou, Rozloznik & van den Eshof, Numer. Math. 101, 2005) and
    factors them (:func:`fbslab.modal.varpro.orthonormal_factor`): ``X = (I - Q_f Q_f^T) P_x =
    Q_x R_x``, ``r = r_f - Q_x Q_x^T r_f`` and, by the Frisch-Waugh-Lovell theorem, the
    coefficients of the free columns ``R_x^-1 Q_x^T r_f`` are those of the joint
    least-squares solution. ``[Q_x, Q_f]`` spans the same space as the factor of the whole
    basis, so the residual is the same to round-off, at the cost of ``2 m`` columns instead
    of ``2 m + p_f``. ``Q`` is returned as the blocks ``(Q_x, Q_f)``, never concatenated
    (:func:`normal_equations` takes either form). The cost is ``(||r_f||^2 - ||Q_x^T
    r_f||^2) / 2`` (no pass over the residual) where that difference's round-off is below
    ``cost_rtol`` of the cost, i.e. where the free poles explain little of ``r_f`` (a pole
    pair refined with every other pole held); otherwise it is summed from the residual.
    """

    def __init__(self, fixed, omega, Yw, quantity, lower, n_upper):
        self.omega, self.quantity = omega, quantity
        self.Yr = np.concatenate([Yw.real, Yw.imag], axis=0)
        Gf = basis(fixed, omega, quantity, lower, n_upper)
        Pf = np.concatenate([Gf.real, Gf.imag], axis=0)
        if Pf.shape[1]:
            sf = np.linalg.norm(Pf, axis=0)
            sf[sf == 0] = 1.0
            self.Qf = orthonormal_factor(Pf / sf)[0]
            self.rf = self.Yr - self.Qf @ (self.Qf.T @ self.Yr)
        else:
            self.Qf = np.zeros((self.Yr.shape[0], 0))
            self.rf = self.Yr
        self.rf2 = _blocked_sumsq(self.rf)
        #: Relative accuracy the caller needs of the cost (:func:`_levenberg_marquardt`: a
        #: hundredth of the cost change of a ``stat_tol`` standard-error step, ``stat_tol^2
        #: cost / n_dof``); 0: the cost is always formed from the residual.
        self.cost_rtol = 0.0
        self.cache: dict[str, object] = {}

    def __call__(self, x, scale):
        from scipy.linalg.blas import dgemm as _dgemm

        key = x.tobytes()
        if self.cache.get("key") == key:
            return self.cache
        m = x.size // 2
        lam = (x[:m] + 1j * x[m:]) * scale
        X, s, parts = _free_design(lam, self.omega, self.quantity, parts=True)
        Qf = self.Qf
        # few free poles (a pair tested with every other pole held): the
        # passes over Q_f and r_f, not the arithmetic, are the cost; the derivative columns
        # D2 of the normal equations then ride along: Q_f^T [X, D2] in one pass over Q_f,
        # [Q_x, D2]^T r_f in one pass over r_f, and D2^T r = D2^T r_f - (Q_x^T D2)^T b
        # replaces r Cg^T (residual_times, one more pass over r_f)
        few = 0 < m <= FEW_POLES
        D2 = _derivative_columns(lam, self.omega, self.quantity, parts) if few else None
        Td = None
        if Qf.shape[1] and few:
            T = Qf.T @ np.concatenate([X, D2], axis=1)
            Td = T[:, 2 * m:]
            X = _dgemm(-1.0, Qf, T[:, :2 * m], beta=1.0, c=X, overwrite_c=True)
            again = np.sqrt(np.einsum("ij,ij->j", X, X)) < REORTH_DROP
            if again.any():
                Xa = X[:, again]
                X[:, again] = Xa - Qf @ (Qf.T @ Xa)
        elif Qf.shape[1]:
            # block Gram-Schmidt against Q_f, a second time only for the columns that lost
            # more than REORTH_DROP of their norm (Kahan's "twice is enough" criterion:
            # Parlett, The Symmetric Eigenvalue Problem, 1980, sec. 6-9; for blocks, Giraud,
            # Langou, Rozloznik & van den Eshof, Numer. Math. 101, 2005): a column kept at
            # norm >= REORTH_DROP is orthogonal to Q_f to O(eps / REORTH_DROP)
            # X <- X - Q_f (Q_f^T X) in place (BLAS gemm into the Fortran-order X)
            X = _dgemm(-1.0, Qf, Qf.T @ X, beta=1.0, c=X, overwrite_c=True)
            again = np.sqrt(np.einsum("ij,ij->j", X, X)) < REORTH_DROP  # unit columns before
            if again.any():
                Xa = X[:, again]
                X[:, again] = Xa - Qf @ (Qf.T @ Xa)
        Qx, Rx, _ = orthonormal_factor(X)
        if few:
            BD = np.concatenate([Qx, D2], axis=1).T @ self.rf
            b = BD[:2 * m]
        else:
            b = Qx.T @ self.rf
        cx = np.linalg.lstsq(Rx, b, rcond=None)[0] / s[:, None]
        Cg = np.stack([cx[:m], cx[m:]])
        e = _Evaluation(key=key, lam=lam, Cg=Cg, Q=(Qx, Qf), b=b, rf=self.rf, parts=parts)
        if few:
            Bx = Qx.T @ D2
            e["D2"] = D2
            e["QtD"] = (Bx, Td if Qf.shape[1] else Qf.T @ D2)
            # D2^T r (r = r_f - Q_x b): its round-off O(sqrt(n) eps ||D2|| ||r_f||), that of
            # residual_times' r_f Cg^T - Q_x (b Cg^T)
            e["DtR"] = BD[2 * m:] - Bx.T @ b
        # cost = ||r_f||^2 - ||b||^2 (Pythagoras: r_f = Q_x b + r) where its round-off,
        # about 4 sqrt(n) eps ||r_f||^2 (probabilistic bound of the two sums of squares and
        # of b's inner products, Higham & Mary, SIAM J. Sci. Comput. 41, 2019), is below
        # the accuracy the caller asks for (the free poles explain little of r_f: e.g. a
        # pole pair refined with all the others held); else from the residual itself
        b2 = _blocked_sumsq(b)
        err = 4.0 * np.sqrt(self.rf.shape[0]) * np.finfo(float).eps * self.rf2
        e["pythagoras"] = bool(self.cost_rtol > 0
                               and err <= self.cost_rtol * 0.5 * (self.rf2 - b2))
        if e["pythagoras"]:
            e["cost"] = 0.5 * (self.rf2 - b2)
        else:
            # the residual block by block (each block in cache, never the whole (2 n_freq,
            # n_cols) array): the same sums, no cancellation of ||r_f||^2; in the same pass
            # (the block still in cache) r Cg^T, what the normal equations need of r
            # (:meth:`residual_times`): one pass over r_f instead of two
            ss = 0.0
            CgT = Cg.reshape(2 * m, -1).T  # (n_cols, 2 m)
            rC = None if few else np.empty((self.rf.shape[0], 2 * m))
            for i in range(0, self.rf.shape[0], COST_BLOCK_ROWS):  # blocks of lines
                rb = Qx[i:i + COST_BLOCK_ROWS] @ b
                np.subtract(self.rf[i:i + COST_BLOCK_ROWS], rb, out=rb)
                rv = rb.reshape(-1)
                ss += float(rv @ rv)
                if rC is not None:
                    np.matmul(rb, CgT, out=rC[i:i + COST_BLOCK_ROWS])
            e["cost"] = 0.5 * ss
            if rC is not None:
                e["rC"] = rC
        self.cache = e
        return self.cache

    def residual_times(self, e):
        """``r Cg^T`` of the evaluation ``e`` (:func:`normal_equations`' ``rC``) without the
        residual: ``r_f Cg^T - Q_x (b Cg^T)``, ``b = Q_x^T r_f`` (the difference is the
        residual's, of noise size: its error is ``O(eps ||r_f|| ||Cg||)``, about ``1e-9`` of
        the gradient's noise level on the benchmark file). Where the cost was summed from the
        residual, ``r Cg^T`` was formed in that pass (``rC``: from the residual itself)."""
        if "rC" in e:
            return e["rC"]
        CgT = e["Cg"].reshape(-1, e["b"].shape[1]).T  # (n_cols, 2 m)
        rC = self.rf @ CgT
        rC -= e["Q"][0] @ (e["b"] @ CgT)
        return rC


def _blocked_sumsq(a: np.ndarray) -> float:
    """``sum(a**2)`` of a 2-D array, blocks of ``COST_BLOCK_ROWS`` rows (no full-size
    temporary; pairwise over the blocks)."""
    return float(sum(np.einsum("ij,ij->", a[i:i + COST_BLOCK_ROWS], a[i:i + COST_BLOCK_ROWS])
                     for i in range(0, a.shape[0], COST_BLOCK_ROWS)))


def _levenberg_marquardt(x0, lo, hi, fixed, omega, Yw, quantity, lower, n_upper, scale,
                         max_iter, xtol, ftol, stat_tol=STAT_TOL, pinned=None):
    """LM over the free poles ``x = [sigma, omega_d] / scale`` (fixed poles in the basis),
    searched as ``[log(-sigma / scale), omega_d / scale]``, by :func:`fbslab._lm.minimize`:
    projected steps in the search box, Nielsen damping, and the
    statistical stopping rule (the Gauss-Newton step shorter than ``stat_tol`` standard
    errors of the poles, the noise variance from the residual with ``2 n_freq n_cols -
    p n_cols - 2 m`` degrees of freedom); ``ftol`` / ``xtol`` still stop it on noise-free
    data, where the standard errors are round-off. ``pinned``: end the search as soon as a
    variable has stayed on a bound for that many iterations."""
    m = x0.size // 2
    M = m + fixed.size
    ev = _FixedSplit(fixed, omega, Yw, quantity, lower, n_upper)
    Yr = ev.Yr

    def evaluate(x):
        return ev(x, scale)

    if m == 0:
        return x0, {"nfev": 1, "iterations": 0, "cost_start": evaluate(x0)["cost"],
                    "status": "converged"}
    # the start as the search sees it (x0 through log and exp: the same to an ulp), so that
    # its evaluation is the one minimize() starts from (cached) rather than a second one
    cost0 = evaluate(np.concatenate([-np.exp(np.log(-x0[:m])), x0[m:]]))["cost"]
    n_lin = 2 * M + 2 * bool(lower) + 2 * n_upper  # linear parameters per column
    n_dof = Yr.size - n_lin * Yr.shape[1] - 2 * m
    if stat_tol > 0 and n_dof > 0:
        # the cost to a hundredth of what a stat_tol standard-error step changes: the
        # statistical rule and the gain ratios near it are then unaffected by round-off
        ev.cost_rtol = 0.01 * stat_tol**2 / n_dof

    # the damping as log(-sigma): a pole's damping is a scale parameter (a ghost pole may
    # have to grow it tenfold; in sigma the quadratic model only holds over a fraction of
    # it), the frequency as omega_d; u = [log(-sigma / scale), omega_d / scale]
    def to_x(u):
        return np.concatenate([-np.exp(u[:m]), u[m:]])

    def cost(U, active):
        return np.array([evaluate(to_x(U[0]))["cost"]])

    def normal(U, active):
        x = to_x(U[0])
        e = evaluate(x)
        if "DtR" in e:  # few free poles: D2^T r from the evaluation's pass over r_f
            A, g = normal_equations(e["lam"], e["Cg"], e["Q"], None, omega, quantity, scale,
                                    D2=e["D2"], QtD=e["QtD"], DtR=e["DtR"])
        else:
            A, g = normal_equations(e["lam"], e["Cg"], e["Q"], None, omega, quantity, scale,
                                    rC=ev.residual_times(e), parts=e.get("parts"))
        t = np.concatenate([x[:m], np.ones(m)])  # d x / d u
        return (A * np.outer(t, t))[None], (g * t)[None]

    def progress(it, nfev):
        detail(f"pole refinement: {m} poles, iteration {it}, {nfev} evaluations")

    u0 = np.concatenate([np.log(-x0[:m]), x0[m:]])
    ulo = np.concatenate([np.log(-hi[:m]), lo[m:]])
    uhi = np.concatenate([np.log(-lo[:m]), hi[m:]])
    count = np.zeros(u0.size, int)

    def on_bound(U, accepted):
        nonlocal count
        count = np.where((U[0] <= ulo) | (U[0] >= uhi), count + 1, 0)
        return np.array([pinned is not None and bool(np.any(count >= pinned))])

    res = minimize(u0, cost, normal, lower=ulo, upper=uhi, n_dof=n_dof if n_dof > 0 else None,
                   stat_tol=stat_tol, rtol=ftol, xtol=xtol, max_iter=max_iter,
                   on_iteration=progress, stop=on_bound)
    x = to_x(res.x)
    # the box in x exactly (exp(log(.)) may round off the bound)
    x = np.clip(x, lo, hi)
    on_lo = res.x <= ulo
    on_hi = res.x >= uhi
    x[:m] = np.where(on_hi[:m], lo[:m], np.where(on_lo[:m], hi[:m], x[:m]))
    status = {"statistical": "converged", "rtol": "converged", "xtol": "converged",
              "stopped": "pole on bound"}.get(res.status, res.status)
    return x, {"nfev": res.nfev, "iterations": res.iterations, "cost_start": cost0,
               "cost_end": float(res.cost), "status": status, "stop": res.status,
               "step_std": res.step_std,
               "pinned": count >= (pinned if pinned is not None else count.max() + 1)}


def synthesise(
    poles: np.ndarray,
    R: np.ndarray,
    LR: np.ndarray,
    UR: np.ndarray,
    omega: np.ndarray,
    quantity: str = "receptance",
) -> np.ndarray:
    """Evaluate the pole-residue model, shape (n_freq, n_entries).

    Parameters
    ----------
    poles : ndarray, shape (m,)
    R : ndarray, shape (n_entries, m)
    LR : ndarray, shape (n_entries,)
    UR : ndarray, shape (n_entries, n_upper)
        Coefficients of ``s^k`` (receptance form).
    omega : ndarray, shape (n_freq,)
        rad/s. At ``omega == 0`` the lower-residual term is infinite for receptance and
        mobility (the caller must refuse it when LR != 0) and equals ``LR`` for accelerance.
    """
    p = QUANTITIES[quantity]
    n_e = R.shape[0]
    UR = UR.reshape(n_e, -1)
    out = np.empty((omega.size, n_e), complex)
    for sl in chunk_lines(omega.size, 16 * (2 * poles.size + 2 * n_e)):
        w = omega[sl, None]
        q = (1j * w) ** p
        a = 1.0 / (1j * w - poles[None, :])
        b = 1.0 / (1j * w - np.conj(poles)[None, :])
        H = (q * a) @ R.T + (q * b) @ np.conj(R).T
        with np.errstate(divide="ignore", invalid="ignore"):
            cl = np.where(w == 0, 1.0 if p == 2 else 0.0, -q / np.where(w == 0, 1.0, w) ** 2)
        H += cl * LR[None, :]
        for k in range(UR.shape[1]):
            H += (q * (1j * w) ** k) * UR[None, :, k]
        out[sl] = H
    return out
