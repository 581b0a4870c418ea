"""Standard errors of the fitted poles: natural frequencies and damping ratios.

The refined poles (:func:`fbslab.modal.lsfd.refine_poles`) are the output-error least-squares
estimate of the pole-residue model, the residues and residual terms eliminated by variable
projection. To first order in the noise, its error is the Gauss-Newton step of the noise
(Seber & Wild, *Nonlinear Regression*, Wiley 1989, sections 2.1 and 14.7 for separable
problems; Pintelon & Schoukens, *System Identification: A Frequency Domain Approach*, 2nd
ed., Wiley-IEEE 2012, section 9.11):

    x_hat - x = (J^T J)^-1 J^T e,      Cov(x_hat) = (J^T J)^-1 (J^T S J) (J^T J)^-1

with ``J`` the Jacobian of the projected residual with respect to the poles (Kaufman's form:
for the nonlinear block it equals the Schur complement of the full Jacobian of (residues,
poles), so the linear parameters are accounted for) and ``S = Cov(e)``. The refinement weights
column c of the data by ``w_c`` (1 / RMS of the FRF, :func:`fbslab.modal.fit.fit`); the noise
of a weighted column is then white over the lines with a variance that may differ between
columns (``fbslab.virtual.RelativeRMSNoise``: std ``level * RMS`` over the *measured* lines,
so over a sub-band the weighted columns are heteroscedastic). ``S`` is therefore estimated per
column from the residual at the optimum, with the degrees of freedom of that column (Seber &
Wild eq. 2.26):

    s_c^2 = RSS_c / (2 n_freq - p - 2 m / n_cols)

(``2 n_freq`` real residuals, ``p`` linear parameters of the column, the ``2 m`` pole
parameters shared by the ``n_cols`` columns); the sandwich form is exact for such weights and
reduces to ``s^2 (J^T J)^-1`` when they are homoscedastic. The covariance of ``(sigma,
omega_d)`` of each pole is propagated to ``f_n = |lambda| / 2 pi`` and ``zeta = -sigma /
|lambda|`` by the exact Jacobian::

    d f_n / d(sigma, omega_d) = (sigma, omega_d) / (2 pi |lambda|)
    d zeta / d(sigma, omega_d) = (-omega_d^2, sigma omega_d) / |lambda|^3

A mode is not trusted (NaN) when its pole is not a stationary point of the cost to within its
own standard error (the Gauss-Newton step at the reported pole, in units of its covariance,
exceeds ``MAX_STEP_STD``: the refinement did not settle it, or the final model differs from the
refined one), or when ``J^T J`` is singular on it. Repeated roots reported as two modes
(identical poles) get the standard error of their common pole.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ValidationError
from .lsfd import _design, _factor, normal_equations

__all__ = ["PoleUncertainty", "pole_uncertainty", "modal_parameter_covariance", "MAX_STEP_STD"]

#: A pole whose Gauss-Newton step (Mahalanobis length in its own 2 x 2 covariance) exceeds
#: this is not at the least-squares optimum: its standard errors are NaN.
MAX_STEP_STD = 1.0
#: ... or whose step is below this fraction of ``|lambda|`` (round-off on noise-free data).
SETTLED_RTOL = 1e-9


@dataclass(frozen=True)
class PoleUncertainty:
    """Covariances of fitted poles (see the module docstring).

    Attributes
    ----------
    covariance : ndarray, shape (m, 2, 2)
        Covariance of ``(sigma, omega_d)`` of each pole in (rad/s)^2 (NaN if not trusted).
    parameter_covariance : ndarray, shape (m, 2, 2)
        Covariance of ``(f_n [Hz], zeta)`` of each pole.
    frequency_std_hz, damping_std : ndarray, shape (m,)
        Standard errors of the natural frequency (Hz) and of the damping ratio.
    step_std : ndarray, shape (m,)
        Gauss-Newton step at the poles in units of their standard error (Mahalanobis).
    noise_variance : ndarray, shape (n_cols,)
        Estimated variance of one real residual of each weighted column.
    dof : float
        Degrees of freedom per column, ``2 n_freq - p - 2 m / n_cols``.
    """

    covariance: np.ndarray
    parameter_covariance: np.ndarray
    frequency_std_hz: np.ndarray
    damping_std: np.ndarray
    step_std: np.ndarray
    noise_variance: np.ndarray
    dof: float


def modal_parameter_covariance(poles: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Covariance of ``(f_n [Hz], zeta)`` from that of ``(sigma, omega_d)`` (exact Jacobian).

    Parameters
    ----------
    poles : ndarray, shape (m,)
        rad/s.
    cov : ndarray, shape (m, 2, 2)
        Covariance of ``(Re lambda, Im lambda)`` in (rad/s)^2.

    Returns
    -------
    ndarray, shape (m, 2, 2)
    """
    lam = np.asarray(poles, complex)
    s, w = lam.real, lam.imag
    a = np.abs(lam)
    T = np.empty((lam.size, 2, 2))
    T[:, 0, 0] = s / (2 * np.pi * a)
    T[:, 0, 1] = w / (2 * np.pi * a)
    T[:, 1, 0] = -w**2 / a**3
    T[:, 1, 1] = s * w / a**3
    return T @ np.asarray(cov, float) @ T.transpose(0, 2, 1)


def _shared_residual(lam, omega, Yw, quantity, lower, n_upper):
    """:func:`fbslab.modal.lsfd._residual` (residual, LSFD coefficients, Q) on the design
    kept for these poles (:func:`fbslab.modal.lsfd._design`): the fit's final LSFD factored
    the same model, so its factor is reused, or derived from it for the poles in another
    order (:func:`fbslab.modal.lsfd._factor`), instead of a new basis and QR."""
    d = _design(lam, omega, quantity, lower, n_upper)
    Q, Rm = _factor(d)
    Yr = np.concatenate([Yw.real, Yw.imag], axis=0)
    z = Q.T @ Yr
    c = np.linalg.lstsq(Rm, z, rcond=None)[0] / d.sc[:, None]
    sv = np.linalg.svd(Rm, compute_uv=False)
    if sv[-1] > sv[0] * Rm.shape[0] * np.finfo(float).eps:
        # lstsq kept every singular value (its default cutoff): P c = Q R R^-1 z = Q z, and
        # the residual is the projection's, Yr - Q z (no basis needed: a derived design has
        # none; the same to O(eps cond))
        return Yr - Q @ z, c, Q
    return Yr - d.P @ c, c, Q


def pole_uncertainty(
    poles: np.ndarray,
    fixed: np.ndarray,
    omega: np.ndarray,
    H2d: np.ndarray,
    weights: np.ndarray,
    quantity: str = "receptance",
    lower: bool = True,
    n_upper: int = 1,
) -> PoleUncertainty:
    """Standard errors of poles fitted by output-error least squares (one relinearisation).

    Parameters
    ----------
    poles : ndarray, shape (m,)
        The fitted poles (rad/s, Im > 0); exact duplicates (a repeated root split into two
        modes) share one parameter.
    fixed : ndarray, shape (k,)
        Residual poles of the model, held fixed (free residues).
    omega : ndarray, shape (n_freq,)
        Fitted lines, rad/s.
    H2d : ndarray, shape (n_freq, n_cols)
        The fitted FRF columns.
    weights : ndarray, shape (n_cols,)
        Column weights of the fit (:func:`fbslab.modal.lsfd.refine_poles`).
    quantity, lower, n_upper
        Model of :func:`fbslab.modal.lsfd.basis`.

    Returns
    -------
    PoleUncertainty
        All NaN when the columns have no residual degrees of freedom.
    """
    poles = np.asarray(poles, complex).ravel()
    fixed = np.asarray(fixed, complex).ravel()
    omega = np.asarray(omega, float).ravel()
    H2d = np.asarray(H2d, complex)
    weights = np.asarray(weights, float).ravel()
    if H2d.ndim != 2 or H2d.shape[0] != omega.size or weights.size != H2d.shape[1]:
        raise ValidationError(f"pole_uncertainty: H2d shape {H2d.shape}, omega {omega.size}, "
                              f"weights {weights.size}: expected (n_freq, n_cols), n_freq, n_cols")
    m_all = poles.size
    nan = np.full(m_all, np.nan)
    if m_all == 0:
        z = np.zeros((0, 2, 2))
        return PoleUncertainty(z, z, nan, nan, nan, np.zeros(H2d.shape[1]), float("nan"))
    uniq, inv = np.unique(poles, return_inverse=True)
    m = uniq.size
    n_f, n_c = H2d.shape
    scale = float(np.max(omega))
    Yw = H2d * weights[None, :]
    lam = np.concatenate([uniq, fixed])
    r, c, Q = _shared_residual(lam, omega, Yw, quantity, lower, n_upper)
    p = Q.shape[1]
    dof = 2 * n_f - p - 2 * m / n_c
    if dof <= 0:  # no residual degrees of freedom: no noise estimate, nothing trusted
        full = np.full((m_all, 2, 2), np.nan)
        return PoleUncertainty(full, full.copy(), nan, nan.copy(), nan.copy(),
                               np.full(n_c, np.nan), float(dof))
    s2 = np.sum(r * r, axis=0) / dof
    Cg = np.stack([c[:m], c[lam.size:lam.size + m]])  # Re R, Im R of the poles
    JtJ, Jtr, JtSJ = normal_equations(uniq, Cg, Q, r, omega, quantity, scale, s2)
    # scaled inverse: the diagonal equilibrated first (sigma and omega_d differ by 1/zeta)
    d = np.sqrt(np.abs(np.diag(JtJ)))
    d[d == 0] = 1.0
    As = JtJ / np.outer(d, d)
    ew, ev = np.linalg.eigh(As)
    good = ew > ew.max() * 2.0 ** -40 if ew.size else np.zeros(0, bool)  # cond < 1e12
    Ainv = (ev[:, good] / ew[good]) @ ev[:, good].T / np.outer(d, d)
    covx = Ainv @ JtSJ @ Ainv
    step = -Ainv @ Jtr
    # the unresolved directions (singular J^T J) mark the poles that load them
    bad_dir = ev[:, ~good]
    untrusted = np.zeros(m, bool)
    if bad_dir.size:
        load = np.abs(bad_dir).max(axis=1) > 1e-3
        untrusted |= load[:m] | load[m:]
    idx = np.arange(m)
    cov = np.empty((m, 2, 2))
    cov[:, 0, 0] = covx[idx, idx]
    cov[:, 0, 1] = cov[:, 1, 0] = covx[idx, idx + m]
    cov[:, 1, 1] = covx[idx + m, idx + m]
    cov *= scale**2
    st = np.stack([step[:m], step[m:]], axis=1) * scale  # (m, 2) rad/s
    with np.errstate(invalid="ignore", divide="ignore"):
        det = cov[:, 0, 0] * cov[:, 1, 1] - cov[:, 0, 1] ** 2
        ok = (cov[:, 0, 0] > 0) & (cov[:, 1, 1] > 0) & (det > 0)
        inv2 = np.linalg.inv(np.where(ok[:, None, None], cov, np.eye(2)[None]))
        mahal = np.sqrt(np.einsum("ki,kij,kj->k", st, inv2, st))
    mahal[~ok] = np.nan
    # a step below SETTLED_RTOL |lambda| is settled whatever its ratio to the standard error
    # (noise-free data: both are round-off)
    settled = (mahal <= MAX_STEP_STD) | (np.abs(st).max(axis=1) <= SETTLED_RTOL * np.abs(uniq))
    untrusted |= ~settled | ~(np.isfinite(cov).all(axis=(1, 2))
                              & (cov[:, 0, 0] >= 0) & (cov[:, 1, 1] >= 0))
    cov[untrusted] = np.nan
    pc = modal_parameter_covariance(uniq, cov)
    with np.errstate(invalid="ignore"):
        f_std = np.sqrt(pc[:, 0, 0])
        z_std = np.sqrt(pc[:, 1, 1])
    return PoleUncertainty(cov[inv], pc[inv], f_std[inv], z_std[inv], mahal[inv], s2,
                           float(dof))
