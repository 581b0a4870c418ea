"""LSCF poles over a range of model orders: sdypy-EMA's estimator (``Model.get_poles``).

The least-squares complex-frequency (LSCF) estimator fits a common-denominator model in the
z-domain (Guillaume, Verboven, Vanlanduit, Van der Auweraer, Peeters, "A poly-reference
implementation of the least-squares complex frequency-domain estimator", IMAC XXI, 2003; as
implemented in sdypy-EMA, ``EMA.Model._get_poles_lscf``). Three facts of that implementation,
checked in its source (sdypy-EMA 0.31) and guarded here:

* ``Model(frf, freq, lower, upper)`` keeps ``frf[:, :argmin|freq - upper|]``: the line at
  ``upper`` is dropped. We append one sacrificial line and put ``upper`` on it, so the LSCF sees
  exactly the band.
* ``get_poles`` zero-pads the data from 0 Hz with ``np.arange(0, freq[0], df)`` and treats line
  ``k`` as ``k * df``: lines that are not integer multiples of one spacing give silently shifted
  poles. :func:`check_grid` refuses such axes.
* ``Model`` is single-reference (``frf`` of shape ``(n_locations, n_freq)``): several excitation
  columns are stacked as extra "locations", which gives one common denominator, i.e. poles
  consistent across references.
* The z-domain model spans ``[0, f_last]``; for a band far from 0 Hz (``fmin`` a sizeable
  fraction of ``fmax``) the data cover a short arc of the unit circle and the high-order
  polynomial basis is ill-conditioned: poles wander from order to order even on noise-free data
  (a stabilisation chart with no stable column). We zoom: the lines are shifted by ``f0`` so that
  the band starts a small gap (``ZOOM_GAP`` of its width) above 0 Hz, the LSCF runs on
  ``[gap, gap + width]``, and the poles are shifted back, ``lambda = lambda' + 2 pi i f0``. The
  shifted FRF is the same rational function of ``i omega`` with translated poles; the
  real-coefficient LSCF model mirrors it to negative frequencies, which is why the small gap is
  kept between the data and their mirror image. The LSCF only provides starting values: the
  poles are refined on the unshifted continuous-frequency model afterwards.

Model order here is the number of complex-conjugate pole pairs of the denominator: sdypy's
``all_poles[k]`` holds the ``2 (k + 1)`` roots of the order-``2 (k + 1)`` polynomial, so
``order = k + 1``.

The same estimator, every order from one factorisation
------------------------------------------------------
``engine="fbslab"`` (the default) computes the poles sdypy-EMA's ``_get_poles_lscf`` computes,
from the same FFT-built Toeplitz blocks ``R``, ``S_c``, ``T`` (Verboven 2002, eq. 5.26), but
without its per-order inverse and loop over the FRF columns. The reduced normal matrix of the
polynomial order ``j`` is ``D_j = T_j - sum_c S_c,j^T R_j^-1 S_c,j`` over the leading
``(j + 1)`` blocks. With ``R = L L^T`` (Cholesky), the factor of a leading block of ``R`` is
the leading block of ``L``, and ``L`` lower triangular makes row ``q`` of ``W_c = L^-1 S_c``
depend on the rows ``<= q`` of ``S_c`` only, so ``S_c,j^T R_j^-1 S_c,j = W_c[:j+1, :j+1]^T
W_c[:j+1, :j+1]``: a running sum of ``sum_c`` outer products of the rows of ``W_c`` gives
every order (the same identity as in :mod:`fbslab.modal.plscf`). One triangular solve and
``O(n^2 n_cols)`` work for all orders instead of ``n/2`` inverses and ``n n_cols / 2``
products of ``n x n`` matrices. The denominator coefficients and the roots follow per order:
``numpy.roots`` (the companion matrix's eigenvalues, as in sdypy-EMA) up to degree
``ABERTH_MIN_DEGREE``, above it Aberth's simultaneous iteration started from the previous
order's roots (:func:`_poly_roots`; the roots of consecutive orders are close, a few
iterations of ``O(n^2)`` instead of the ``O(n^3)`` eigenvalue problem), with ``numpy.roots``
whenever it does not converge. It agrees with ``engine="sdypy"`` to
round-off amplified by the conditioning of ``D_j`` and of the polynomial roots
(``tests/test_picker_speed.py``); ``engine="sdypy"`` runs sdypy-EMA itself, the cross-check.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..errors import FitError
from ..models.lumped import pole_damping, pole_frequency_hz

__all__ = ["LSCFPoles", "check_grid", "lscf_poles", "ZOOM_GAP"]

#: Gap left below a zoomed band, as a fraction of its number of lines (see the module docstring).
ZOOM_GAP = 0.05
#: Polynomial degree from which the LSCF roots come from Aberth's iteration (:func:`_poly_roots`).
ABERTH_MIN_DEGREE = 24
#: Iterations of :func:`_poly_roots` before it gives up (``numpy.roots`` then).
ABERTH_MAXIT = 40


class PoleArray:
    """Mixin: ``frequency_hz`` and ``damping`` of a ``pole`` array (rad/s, ``Im > 0``)."""

    pole: np.ndarray

    @property
    def frequency_hz(self) -> np.ndarray:
        """Undamped natural frequencies ``|lambda| / 2 pi`` in Hz."""
        return pole_frequency_hz(self.pole)

    @property
    def damping(self) -> np.ndarray:
        """Damping ratios ``-Re(lambda) / |lambda|``."""
        return pole_damping(self.pole)


@dataclass(frozen=True)
class LSCFPoles(PoleArray):
    """Physical-half LSCF poles of every model order, flattened.

    Attributes
    ----------
    order : ndarray of int, shape (n,)
        Model order (number of pole pairs) of each pole.
    pole : ndarray of complex, shape (n,)
        Poles in rad/s with ``Im > 0`` (the conjugates are implied).
    max_order : int
    n_roots : int
        Number of roots computed over all orders (before keeping the ``Im > 0`` half).
    """

    order: np.ndarray
    pole: np.ndarray
    max_order: int
    n_roots: int


def check_grid(freq: np.ndarray, what: str = "freq") -> float:
    """Line spacing of a uniform axis of lines ``k * df``; :class:`FitError` otherwise.

    Parameters
    ----------
    freq : ndarray, shape (n,)
        Lines in Hz, strictly increasing, n >= 2.

    Returns
    -------
    float
        ``df`` in Hz.
    """
    if freq.size < 2:
        raise FitError(f"{what}: a modal fit needs at least two lines")
    d = np.diff(freq)
    df = float(np.median(d))
    if np.max(np.abs(d - df)) > 1e-6 * df:
        raise FitError(
            f"{what}: LSCF needs uniformly spaced lines; spacing varies from {d.min():g} "
            f"to {d.max():g} Hz"
        )
    k0 = freq[0] / df
    if abs(k0 - round(k0)) > 1e-6:
        raise FitError(
            f"{what}: LSCF needs lines at integer multiples of df={df:g} Hz "
            f"(the first line {freq[0]:g} Hz is not): sdypy-EMA would shift the poles"
        )
    return df


def lscf_poles(
    freq: np.ndarray,
    H2d: np.ndarray,
    max_order: int,
    quantity: str = "receptance",
    zoom: bool = True,
    engine: str = "fbslab",
) -> LSCFPoles:
    """LSCF poles for model orders 1 .. ``max_order`` over the band given by ``freq``.

    Parameters
    ----------
    freq : ndarray, shape (n_freq,)
        Band lines in Hz, uniform, multiples of ``df``, first line > 0.
    H2d : ndarray, shape (n_freq, n_cols)
        FRFs (any column scaling: the poles are invariant to it; scale columns to comparable
        magnitudes so that every FRF contributes to the common denominator).
    max_order : int
        Highest model order (number of pole pairs).
    quantity : {"receptance", "mobility", "accelerance"}
        Passed as ``frf_form`` (LSCF itself does not use it).
    zoom : bool
        Shift a band far from 0 Hz down before the LSCF (see the module docstring).
    engine : {"fbslab", "sdypy"}
        "fbslab": sdypy-EMA's estimator computed for all orders from one factorisation
        (module docstring); "sdypy": sdypy-EMA's ``Model.get_poles`` itself (cross-check).

    Returns
    -------
    LSCFPoles
        Poles with ``Im > 0`` after the shift back (unshifted frequency axis).
    """
    if engine not in ("fbslab", "sdypy"):
        raise FitError(f"lscf_poles: engine must be 'fbslab' or 'sdypy', got {engine!r}")
    df = check_grid(freq)
    gap = max(1, int(round(ZOOM_GAP * freq.size)))
    k0 = int(round(freq[0] / df)) - gap if zoom else 0
    f0 = max(k0, 0) * df
    fz = freq - f0
    all_poles = None
    if engine == "fbslab":
        try:
            all_poles = _lscf_all_orders(fz, df, H2d, int(max_order))
        except np.linalg.LinAlgError:
            # R not positive definite in floating point: the lines cover a short arc of the
            # unit circle (zoom=False on a band far from 0 Hz, the pitfall zoom avoids);
            # sdypy-EMA's own arithmetic (an explicit inverse) then gives its poles
            all_poles = None
    if all_poles is None:
        all_poles = _sdypy_all_orders(fz, df, H2d, int(max_order), quantity)
    orders, poles = [], []
    n_roots = 0
    for k, p in enumerate(all_poles):
        p = np.asarray(p, complex) + 2j * np.pi * f0
        p = p[np.lexsort((p.real, p.imag))]  # by frequency: the same order from any root finder
        n_roots += p.size
        keep = np.isfinite(p) & (p.imag > 0)
        poles.append(p[keep])
        orders.append(np.full(int(keep.sum()), k + 1))
    return LSCFPoles(np.concatenate(orders), np.concatenate(poles), int(max_order), n_roots)


def _sdypy_all_orders(fz: np.ndarray, df: float, H2d: np.ndarray, max_order: int,
                      quantity: str) -> list[np.ndarray]:
    """sdypy-EMA's ``all_poles`` (roots of orders 1 .. max_order) on the shifted band."""
    from sdypy import EMA

    f_ext = np.append(fz, fz[-1] + df)
    H_ext = np.vstack([H2d, np.zeros((1, H2d.shape[1]), complex)]).T  # (n_cols, n_freq + 1)
    model = EMA.Model(frf=H_ext, freq=f_ext, lower=float(fz[0]), upper=float(f_ext[-1]),
                      pol_order_high=int(max_order), frf_form=quantity)
    if model.freq.size != fz.size:  # pragma: no cover - guards the sacrificial-line trick
        raise FitError("sdypy-EMA did not keep the band lines as expected")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.get_poles(method="lscf", show_progress=False)
    return list(model.all_poles)


def _lscf_all_orders(fz: np.ndarray, df: float, H2d: np.ndarray, max_order: int,
                     systems: list | None = None) -> list[np.ndarray]:
    """The roots sdypy-EMA's ``_get_poles_lscf`` gives for the band lines ``fz`` (shifted,
    multiples of ``df``) and FRF columns ``H2d`` (n_f, n_cols), orders 1 .. ``max_order``,
    from one Cholesky factorisation (module docstring).

    The data as sdypy-EMA sees them: lines ``0, df, .., fz[-1]`` (zeros below the band; the
    last band line is the Nyquist line, ``dt = 1 / (2 fz[-1])``), two-sided sums by the
    inverse real FFT, the band's first line ``lower``. ``systems``, if given, receives
    ``(D_j, a_j, dt)`` per order (reduced normal matrix, denominator coefficients ``a_0 ..
    a_(j-1)`` of the monic polynomial, sampling time): what the tests bound the agreement
    with sdypy-EMA by.
    """
    n_f, n_c = H2d.shape
    k_lo = int(round(fz[0] / df))
    n_bins = k_lo + n_f  # lines 0 .. fz[-1]
    nfft = 2 * (n_bins - 1)
    dt = 1.0 / (2.0 * float(fz[-1]))
    n = 2 * max_order
    X = np.zeros((n_c, n_bins), complex)
    X[:, k_lo:] = H2d.T
    d_s = np.arange(-n, n + 1)
    # two-sided sums sum_k x_k exp(i pi k d / (n_bins - 1)) over the band lines, by irfft
    sk = -np.fft.irfft(X, n=nfft)[:, d_s] * nfft  # (n_c, 2 n + 1), lags -n..n
    t = (np.fft.irfft(np.abs(X) ** 2, n=nfft)[:, : n + 1] * nfft).sum(axis=0)
    ones = np.zeros(n_bins)
    ones[k_lo:] = 1.0
    r = np.fft.irfft(ones, n=nfft)[: n + 1] * nfft
    lag = np.arange(n + 1)[:, None] - np.arange(n + 1)[None, :]  # a - b
    R = r[np.abs(lag)]
    T = t[np.abs(lag)]
    S = sk[:, lag + n]  # S_c[a, b] = sk_c(a - b)
    L = np.linalg.cholesky(R)
    W = sla.solve_triangular(L, S.transpose(1, 0, 2).reshape(n + 1, -1), lower=True)
    W = W.reshape(n + 1, n_c, n + 1)  # [q, c, b]: row q of L^-1 S_c
    K = np.zeros((n + 1, n + 1))
    out = []
    q = 0
    prev = None
    for j in range(2, n + 1, 2):  # polynomial orders (not lines)
        rows = W[q: j + 1].reshape(-1, n + 1)
        K += rows.T @ rows
        q = j + 1
        D = T[: j + 1, : j + 1] - K[: j + 1, : j + 1]
        a = np.linalg.solve(-D[:j, :j], D[:j, j])
        c = np.append(a, 1.0)
        sr = None
        if j >= ABERTH_MIN_DEGREE and prev is not None:
            # the previous order's roots, and two more on the circle of their median modulus
            r0 = _median(np.abs(prev))
            sr = _poly_roots(c, np.concatenate([prev, r0 * np.exp([1.1j, -1.3j])]))
        if sr is None:
            sr = np.roots(c[::-1])
        prev = sr
        with np.errstate(divide="ignore", invalid="ignore"):
            out.append(-np.log(sr) / dt)
        if systems is not None:
            systems.append((D, a, dt))
    return out


def _median(x: np.ndarray) -> float:
    """``float(numpy.median(x))`` of a 1-d array without NaN, by one sort (the same number:
    the middle value, or the mean ``(a + b) / 2`` of the two middle ones)."""
    s = np.sort(x)
    k = s.size // 2
    return float(s[k]) if s.size % 2 else float((s[k - 1] + s[k]) / 2)


@np.errstate(all="ignore")  # a diverging approximation is refused below, not warned about
def _poly_roots(c: np.ndarray, start: np.ndarray) -> np.ndarray | None:
    """Roots of the monic real polynomial ``sum_k c_k z^k`` by Aberth's iteration, or None.

    Aberth-Ehrlich simultaneous iteration (O. Aberth, "Iteration methods for finding all
    zeros of a polynomial simultaneously", Math. Comp. 27, 1973; D. A. Bini, "Numerical
    computation of polynomial zeros by means of Aberth's method", Numer. Algorithms 13,
    1996): ``z_k <- z_k - N_k / (1 - N_k sum_(j != k) 1 / (z_k - z_j))``, ``N_k = p(z_k) /
    p'(z_k)``, cubically convergent to simple roots. ``p`` is evaluated from the powers of
    ``z`` (or, for ``|z| > 1``, of ``1 / z`` on the reversed polynomial: no overflow), and a
    root is frozen after the step that follows ``|p(z_k)| <= 4 n eps sum_k |c_k| |z_k|^k``:
    ``z_k`` is then an exact root of a polynomial whose coefficients differ from ``c`` by
    ``4 n eps`` relative (Bini's stopping rule, a backward error as small as that of the
    evaluation itself), so it is within ``O(n eps kappa_k)`` of the true root (``kappa_k``
    its condition number), the accuracy of ``numpy.roots`` (whose companion eigenvalues
    are backward stable in the matrix, not in ``c``). Roots that are not all frozen after
    ``ABERTH_MAXIT`` iterations, non-finite, or two approximations on one root (distinct
    roots are what the iteration must return: a duplicate would mean a root missed) give
    None, and the caller takes ``numpy.roots``.

    Parameters
    ----------
    c : ndarray, shape (n + 1,)
        Real coefficients, ascending, ``c[n] = 1``.
    start : ndarray of complex, shape (n,)
        Starting approximations (distinct).

    Returns
    -------
    ndarray of complex, shape (n,), or None
    """
    n = c.size - 1
    z = np.array(start, complex)
    if z.size != n or n < 1:
        return None
    k = np.arange(n + 1)
    cr = c[::-1]
    # p, p' in powers of z (|z| <= 1) and q(w) = w^n p(1/w), q' in powers of w = 1/z
    A = np.stack([c, np.append(k[1:] * c[1:], 0.0), cr, np.append(k[1:] * cr[1:], 0.0)])
    B = np.abs(np.stack([c, cr]))
    AT, BT = np.ascontiguousarray(A.T), np.ascontiguousarray(B.T)
    act = np.arange(n)
    tol = 4 * n * np.finfo(float).eps
    Vbuf = np.empty((n, n + 1), complex)
    for _ in range(ABERTH_MAXIT):  # iterations (not lines)
        za = z[act]
        big = np.abs(za) > 1
        inside = not big.any()  # (then each where below takes its second branch: skipped)
        w = za if inside else np.where(big, 1 / za, za)
        V = Vbuf[:w.size]  # powers w^0 .. w^n, one row per root
        V[:, 0] = 1.0
        V[:, 1:] = w[:, None]
        np.cumprod(V, axis=1, out=V)
        E = (V @ AT).T
        S = (np.abs(V) @ BT).T  # sum_k |c_k| |w|^k (the scale of the stopping rule)
        if inside:
            ratio = E[0] / E[1]
            done = np.abs(E[0]) <= tol * S[0]
        else:
            ratio = np.where(big, za * E[2] / (n * E[2] - w * E[3]), E[0] / E[1])
            done = np.where(big, np.abs(E[2]) <= tol * S[1], np.abs(E[0]) <= tol * S[0])
        # sum_j 1 / (z_k - z_j) = sum_j conj(d) / |d|^2 in real arithmetic
        dr = za.real[:, None] - z.real[None, :]
        di = za.imag[:, None] - z.imag[None, :]
        den = dr * dr + di * di
        den[np.arange(act.size), act] = np.inf
        np.reciprocal(den, out=den)
        sm = np.einsum("ij,ij->i", dr, den) - 1j * np.einsum("ij,ij->i", di, den)
        z[act] = za - ratio / (1.0 - ratio * sm)
        act = act[~done]
        if act.size == 0:
            break
    else:
        return None
    if not np.all(np.isfinite(z)):
        return None
    gap = np.abs(z[:, None] - z[None, :]) + np.diag(np.full(n, np.inf))
    if np.any(gap.min(axis=1) <= 1e3 * tol * np.abs(z)):
        return None
    # a real root comes out with an imaginary part of round-off: made real, as the real
    # eigenvalues of numpy.roots are (a complex pair that close is two roots within the
    # distinctness bound above, refused)
    z[np.abs(z.imag) <= 0.5e3 * tol * np.abs(z)] = z.real[np.abs(z.imag) <= 0.5e3 * tol
                                                             * np.abs(z)]
    return z
