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

import warnings
from types import SimpleNamespace

import numpy as np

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
    a = 1.0 / (1j * w - poles[None, :])
    b = 1.0 / (1j * w - np.conj(poles)[None, :])
    cols = [q * (a + b), 1j * q * (a - b)]
    if lower:
        cl = -q / w**2
        cols += [cl, 1j * cl]
    for k in range(n_upper):
        cu = q * (1j * w) ** k
        cols += [cu, 1j * cu]
    return np.concatenate(cols, axis=1)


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
    G = basis(poles, omega, quantity, lower, n_upper)
    c, _, _, cond = _solve(G, H2d)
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
    G = basis(allp, omega, quantity, lower, n_upper)
    rss = float(np.sum(np.abs(_projection_residual(G, Hw)) ** 2))
    n_eq = 2 * Hw.size
    dof = max(n_eq - G.shape[1] * n_c, 1)
    sigma2 = max(rss / dof, 1e-300)
    out = {}
    for name, ps in sides.items():
        if ps.size == 0:
            out[name] = {"keep": False, "gain": 0.0, "penalty": 0.0}
            continue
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
) -> np.ndarray:
    """Share of the data near its frequency that each mode alone accounts for.

    For mode r: the LSFD (all poles, residual terms, ``fixed`` pseudo-poles) is refitted
    without it (by downdating one QR of the full design, :func:`_downdated_significance`;
    by true refits when that design is ill-conditioned); the increase of the squared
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

    Returns
    -------
    ndarray, shape (m,)
    """
    poles = np.asarray(poles, complex)
    fixed = np.zeros(0, complex) if fixed is None else np.asarray(fixed, complex)
    m, M = poles.size, poles.size + fixed.size
    G = basis(np.concatenate([poles, fixed]), omega, quantity, lower, n_upper)
    windows = []
    for r in range(m):
        wr = abs(poles[r])
        hw = max(SIGNIFICANCE_ZETAS * (-poles[r].real / wr), SIGNIFICANCE_MIN_WINDOW)
        windows.append((omega >= wr * (1 - hw)) & (omega <= wr * (1 + hw)))
    fast = _downdated_significance(G, Hw, [[r, M + r] for r in range(m)], windows)
    if fast is not None:
        return fast
    return _refitted_significance(G, Hw, M, windows)


#: Above this condition number of the column-scaled design, :func:`significance` refits
#: instead of downdating (the downdate's subspace is then known to about ``cond * eps``).
SIGNIFICANCE_DOWNDATE_COND = 1e8


def _downdated_significance(G: np.ndarray, Hw: np.ndarray, groups: list[list[int]],
                            windows: list[np.ndarray]) -> np.ndarray | None:
    """:func:`significance` from one QR of the full design (None if it is ill-conditioned).

    With the column-scaled real design ``X = Q R``, ``z = Q^T y`` and ``W = R^-T``, the
    residual of the least-squares refit without the columns ``g`` is (the restricted
    least-squares solution ``beta - Sigma_:g Sigma_gg^-1 beta_g``, ``Sigma = (X^T X)^-1``;
    e.g. Seber & Lee, *Linear Regression Analysis*, 2nd ed., sec. 4.3)::

        e_(-g) = e + Q W_g (W_g^T W_g)^-1 W_g^T z = e + Q U_g U_g^T z

    ``U_g`` an orthonormal basis of the columns ``g`` of ``W``: a projection in the
    p-dimensional coefficient space per mode instead of a QR of the (2 n_freq, p) design,
    evaluated on the mode's window only. Agrees with the refit to round-off on
    well-conditioned designs (``tests/test_modal.py``).
    """
    n = Hw.shape[0]
    P = np.concatenate([G.real, G.imag], axis=0)
    sc = np.linalg.norm(P, axis=0)
    sc[sc == 0] = 1.0
    Q, R = np.linalg.qr(P / sc)
    sv = np.linalg.svd(R, compute_uv=False)
    if not sv[-1] > sv[0] / SIGNIFICANCE_DOWNDATE_COND:
        return None
    W = np.linalg.solve(R.T, np.eye(R.shape[0]))  # R^-T (p x p; p is small)
    rhs = np.concatenate([Hw.real, Hw.imag], axis=0)
    z = Q.T @ rhs
    e = rhs - Q @ z
    out = np.zeros(len(groups))
    for r, (g, win) in enumerate(zip(groups, windows)):
        rows = np.concatenate([np.flatnonzero(win), n + np.flatnonzero(win)])
        energy = float(np.sum(rhs[rows] ** 2))
        if energy == 0:
            continue
        U = np.linalg.qr(W[:, g])[0]
        ew = e[rows] + Q[rows] @ (U @ (U.T @ z))
        gain = float(np.sum(ew**2) - np.sum(e[rows] ** 2))
        out[r] = np.sqrt(max(gain, 0.0) / energy)
    return out


def _refitted_significance(G: np.ndarray, Hw: np.ndarray, M: int, windows: list[np.ndarray]
                           ) -> np.ndarray:
    """:func:`significance` by one QR refit per mode (robust to a nearly redundant basis)."""
    e0 = np.abs(_projection_residual(G, Hw)) ** 2
    out = np.zeros(len(windows))
    for r, win in enumerate(windows):  # one refit per mode (not per line)
        energy = float(np.sum(np.abs(Hw[win]) ** 2))
        if energy == 0:
            continue
        keep = np.ones(G.shape[1], bool)
        keep[[r, M + r]] = False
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
        s_n = significance(poles[idx], omega, Hw, quantity, lower, n_upper, others)
        s_p = significance(poles[idx], omega, Hw, quantity, lower, n_upper,
                           np.concatenate([others, pseudo])) if pseudo.size else s_n
        sig[idx], sig_p[idx] = s_n, s_p
        score = np.maximum(s_n / threshold, s_p / (PSEUDO_SIGNIFICANCE * threshold))
        k = int(np.argmin(score))
        if score[k] >= 1:
            break
        keep[idx[k]] = False
    return keep, sig, sig_p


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
    max_iter: int = 60,
    xtol: float = 1e-12,
    ftol: float = 1e-12,
    fixed: np.ndarray | None = None,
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
        Levenberg-Marquardt iterations at most.
    xtol, ftol : float
        Stop when the largest relative pole change, or the relative cost decrease, of an
        accepted step falls below these.
    fixed : ndarray, shape (k,), optional
        Poles kept in the model (free residues) but not refined, e.g. :func:`pseudo_poles`.

    Returns
    -------
    poles : ndarray, shape (m,)
    info : dict
        ``nfev``, ``iterations``, ``cost_start``, ``cost_end`` (half the weighted sum of
        squares), ``status`` ("converged", "max_iter" or "no descent"), ``at_bound`` (indices
        of poles that ended on a bound of the search box) and ``reverted`` (the same poles:
        a pole on its bound is absorbing something the model lacks, e.g. a missed mode or a
        ghost next to it; it is put back at its start value and held there while the others
        are refined again).

    Notes
    -----
    Gauss-Newton normal equations with Kaufman's Jacobian, assembled without forming the
    Jacobian: with ``D`` the derivatives of the basis columns of the free poles and ``E = (I -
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
    cost0 = None
    reverted: list[int] = []
    at_bound: list[int] = []
    for attempt in range(2):  # a second pass when poles ended on their bounds
        idx = np.flatnonzero(free)
        held = (x_all[:m][~free] + 1j * x_all[m:][~free]) * scale
        sel = np.concatenate([idx, idx + m])
        x, res = _levenberg_marquardt(
            x_all[sel], lo_all[sel], hi_all[sel], np.concatenate([held, fixed]), omega, Yw,
            quantity, lower, n_upper, scale, max_iter, xtol, ftol)
        total["nfev"] += res["nfev"]
        total["iterations"] += res["iterations"]
        if cost0 is None:
            cost0 = res["cost_start"]
        lo, hi = lo_all[sel], hi_all[sel]
        edge = (np.abs(x - lo) <= 1e-9 * np.abs(lo)) | (np.abs(x - hi) <= 1e-9 * np.abs(hi))
        k_edge = sorted({int(idx[k % idx.size]) for k in np.flatnonzero(edge)})
        x_all[sel] = x
        if attempt == 0:
            at_bound = k_edge
        if not k_edge or attempt == 1:
            if attempt == 1 and k_edge:  # still on a bound: keep the start value too
                for k in k_edge:
                    x_all[k], x_all[m + k] = poles.real[k] / scale, poles.imag[k] / scale
                reverted = sorted(set(reverted) | set(k_edge))
                if res["status"] == "converged":
                    res["status"] = "converged (poles on bound reverted)"
            break
        for k in k_edge:  # revert to the start and hold
            x_all[k], x_all[m + k] = poles.real[k] / scale, poles.imag[k] / scale
            free[k] = False
        reverted = list(k_edge)
        if not free.any():
            break
    out = (x_all[:m] + 1j * x_all[m:]) * scale
    cost_end = 0.5 * float(np.sum(_residual(np.concatenate([out, fixed]), omega, Yw, quantity,
                                             lower, n_upper)[0] ** 2))
    return out, {"nfev": total["nfev"], "iterations": total["iterations"],
                 "cost_start": float(cost0 if cost0 is not None else cost_end),
                 "cost_end": cost_end, "status": res["status"], "at_bound": at_bound,
                 "reverted": reverted}


def _residual(lam: np.ndarray, omega, Yw, quantity, lower, n_upper, Yr=None):
    """Variable-projection residual (real stacked), LSFD coefficients and Q for poles lam
    (``Yr = [Re Yw; Im Yw]``, built here if not given)."""
    G = basis(lam, omega, quantity, lower, n_upper)
    if Yr is None:
        Yr = np.concatenate([Yw.real, Yw.imag], axis=0)
    c, Q, _, _ = _solve(G, Yw, Yr)
    P = np.concatenate([G.real, G.imag], axis=0)
    return Yr - P @ c, c, Q


def _levenberg_marquardt(x0, lo, hi, fixed, omega, Yw, quantity, lower, n_upper, scale,
                         max_iter, xtol, ftol):
    """LM over the free poles ``x = [sigma, omega_d] / scale`` (fixed poles in the basis)."""
    m = x0.size // 2
    M = m + fixed.size
    n_c = Yw.shape[1]
    q = _q(omega, quantity)[:, None]
    w = omega[:, None]
    cache: dict[str, object] = {}
    Yr = np.concatenate([Yw.real, Yw.imag], axis=0)  # the data block, built once

    def evaluate(x):
        key = x.tobytes()
        if cache.get("key") != key:
            lam = (x[:m] + 1j * x[m:]) * scale
            r, c, Q = _residual(np.concatenate([lam, fixed]), omega, Yw, quantity, lower,
                                n_upper, Yr)
            cache.update(key=key, lam=lam, c=c, Q=Q, r=r)
        return cache

    def normal_equations(x):
        ev = evaluate(x)
        lam, c, Q, r = ev["lam"], ev["c"], ev["Q"], ev["r"]
        a2 = (1.0 / (1j * w - lam[None, :])) ** 2
        b2 = (1.0 / (1j * w - np.conj(lam)[None, :])) ** 2
        # derivative basis, parameter t = 0 (sigma) / 1 (omega_d), function g = g1 / g2
        dG = np.stack([np.stack([q * (a2 + b2), 1j * q * (a2 - b2)], axis=-1),     # sigma
                       np.stack([1j * q * (a2 - b2), -q * (a2 + b2)], axis=-1)],   # omega_d
                      axis=1)  # (n_f, 2 [t], m, 2 [g])
        D = dG.reshape(omega.size, 4 * m)  # column index (t * m + k) * 2 + g
        D = np.concatenate([D.real, D.imag], axis=0)
        E = D - Q @ (Q.T @ D)
        G6 = (E.T @ E).reshape(2, m, 2, 2, m, 2)
        Cg = np.stack([c[:m], c[M:M + m]])  # (2 [g], m, n_c): Re R, Im R of the free poles
        C2 = np.einsum("gkc,hvc->gkhv", Cg, Cg)
        JtJ = scale**2 * np.einsum("tkguvh,gkhv->tkuv", G6, C2).reshape(2 * m, 2 * m)
        # J^T r = -scale sum_{g,c} D_(t,k,g)^T r_c c_gkc: contract r with the coefficients
        # first (2 m columns instead of n_c x 4 m products)
        W = (r @ Cg.reshape(2 * m, n_c).T).reshape(-1, 2, m)  # (2 n_f, g, k)
        Jtr = -scale * np.einsum("ntkg,ngk->tk", D.reshape(-1, 2, m, 2), W).reshape(2 * m)
        return JtJ, Jtr

    x = x0
    r = evaluate(x)["r"]
    cost0 = cost = 0.5 * float(np.sum(r * r))
    status, nfev, iterations = "max_iter", 1, 0
    if m == 0:
        return x, {"nfev": nfev, "iterations": 0, "cost_start": cost0, "status": "converged"}
    A, g = normal_equations(x)
    mu = 1e-3
    while iterations < max_iter:  # optimiser iterations (not frequency lines)
        iterations += 1
        detail(f"pole refinement: {m} poles, iteration {iterations}, {nfev} evaluations")
        d = np.diag(A).copy()
        d[d == 0] = 1.0
        accepted = False
        while not accepted and mu < 1e12:
            dx = np.linalg.solve(A + mu * np.diag(d), -g)
            xn = np.clip(x + dx, lo, hi)
            rn = evaluate(xn)["r"]
            nfev += 1
            cn = 0.5 * float(np.sum(rn * rn))
            if cn <= cost:
                accepted = True
                step = np.max(np.abs(xn - x) / (np.abs(x) + 1e-300))
                gain = (cost - cn) / max(cost, 1e-300)
                x, cost = xn, cn
                mu = max(mu / 3.0, 1e-12)
                if step < xtol or gain < ftol:
                    status = "converged"
                else:
                    A, g = normal_equations(x)
            else:
                mu *= 4.0
        if not accepted:
            status = "no descent"
        if status != "max_iter":
            break
    return x, {"nfev": nfev, "iterations": iterations, "cost_start": cost0, "status": status}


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
