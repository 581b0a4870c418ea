"""Joint models ``Z_J(omega; theta)`` and the robust weighted fit of a line-by-line ``Z_J``.

Models (``MODELS``), per DOF pair (diagonal joint) or as full symmetric matrices:

* ``"kc"``: ``Z_J = k + i omega c`` (spring and viscous damper, DESIGN.md);
* ``"kcm"``: ``Z_J = k + i omega c - omega^2 m`` (with an inertance);
* ``"hysteretic"``: ``Z_J = k (1 + i eta)`` (structural damping, constant loss factor).

Direct fit (:func:`fit_direct`)
-------------------------------
Given ``Z_J`` on each line with first-order variance ``v`` (so ``Var Re Z = Var Im Z = v/2``),
each entry is fitted by weighted least squares, weights ``2 / v`` per line: ``Re Z = k (- omega^2
m)`` and ``Im Z = omega c`` (``= k eta``: the fit gives ``h = k eta``, then ``eta = h / k``).
Two safeguards make the first-order weights usable (measured on the reducer and on random
networks with 1 % noise: they remove a -0.4 % bias in k of the in-situ fit, -80 % of the
transfer fit of a stiff joint, and bring the coverage of the error bars from 0-50 % to
85-95 %):

* the weights come from the variance smoothed over ``smooth`` = 9 neighbouring lines (running
  median of ``log v``): a weight computed from the same noisy line as the estimate is
  correlated with its error (a line whose noise happens to shrink ``|Y_C^-1|`` gets both a
  small ``Z`` and a large weight);
* lines whose first-order relative standard deviation ``sqrt(v) / sqrt(|Z_ii Z_jj|)``
  (``|Z|`` a running median over 31 lines, not the line's own noisy value) exceeds
  ``max_rel_sd`` = 0.3 are left out: there the inverse of a noisy FRF is no longer
  linear in the noise, and it is biased towards 0 (the mean of ``1/(y + n)`` over circular
  noise with ``|n| > |y|`` vanishes, by the mean-value property of holomorphic functions).
  At least ``MIN_LINES`` lines (the most precise ones) are always kept; when fewer than
  ``MIN_LINES`` lines, or fewer than ``MIN_FRACTION`` = 2 % of the lines, pass, the entry is
  *not identifiable* from these data by this method
  (typically a joint far stiffer than the subsystems at the interface: the coupled FRFs
  barely depend on it) and its standard errors are set to ``inf``.

Outliers are downweighted by iteratively reweighted least squares with Huber weights
``min(1, t / |r_s|)`` on the standardised residuals ``r_s = r sqrt(w) / s``, ``t = 1.345``,
with the robust scale ``s = 1.4826 MAD`` (Huber 1981, *Robust Statistics*, sec. 7.8; Holland &
Welsch 1977). Standard errors: ``(X^T W X)^-1 s_w^2`` with the residual variance
``s_w^2 = sum(w_h w r^2) / (N - p)`` of the final weighted residuals. Lines with infinite
variance (singular) are left out. The error bars of this direct fit rest on the first-order
variance and on independent lines; they neglect the bias of the (nonlinear) inverse at low
signal-to-noise lines, which is why :mod:`fbslab.joint.forward` exists.

Parametrisation (:class:`ParamSpec`) for the forward fit: positive quantities (``k``, ``c``,
``eta`` and the diagonal of ``K``, ``C``) in logarithms, ``m`` and off-diagonal entries linearly
with a scale, so a Gauss-Newton step is well scaled and positivity holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FitError, ValidationError
from ._records import Record

__all__ = ["MODELS", "ParamSpec", "DirectFit", "DirectFitInfo", "fit_direct", "HUBER_T"]

MODELS = ("kc", "kcm", "hysteretic")
HUBER_T = 1.345
#: Lines of the running median that smooths the variance used for the weights.
SMOOTH_LINES = 9
#: Lines whose first-order relative standard deviation exceeds this are not fitted.
MAX_REL_SD = 0.3
#: Lines of the running median of |Z_ii| that sets the scale of the reliability test.
REF_LINES = 31
#: Lines always kept per entry (the most precise ones) when fewer pass ``MAX_REL_SD``.
MIN_LINES = 8
#: An entry is identifiable line by line only if at least this fraction of its lines (and
#: ``MIN_LINES``) pass ``MAX_REL_SD``: when a handful of lines pass, they are those whose noise
#: happened to make them look precise.
MIN_FRACTION = 0.02


def _check_model(model: str) -> str:
    if model not in MODELS:
        raise ValidationError(f"model: unknown {model!r}; expected one of {', '.join(MODELS)}")
    return model


def quantities(model: str) -> tuple[str, ...]:
    """Names of the fitted quantities of a model: ("k", "c"), ("k", "c", "m"), ("k", "eta")."""
    return {"kc": ("k", "c"), "kcm": ("k", "c", "m"), "hysteretic": ("k", "eta")}[model]


# ====================================================================== direct fit
@dataclass
class DirectFit:
    """Parameters fitted to a line-by-line ``Z_J``.

    Attributes
    ----------
    values, std : dict of str to ndarray
        ``"k"``, ``"c"`` (``"m"`` / ``"eta"``): shape (n,) per pair, or (n, n) for a full
        matrix (symmetric).
    weights : ndarray, shape (n_freq, n, n)
        Final weights (``2 / v`` times the Huber weight) of each line and entry; 0 for
        unused entries and lines.
    residual_variance : ndarray, shape (n, n)
        ``s_w^2`` of each fitted entry (1 when the noise variances are right).
    info : DirectFitInfo
        Settings and the per-entry reliability report.
    """

    values: dict[str, np.ndarray]
    std: dict[str, np.ndarray]
    weights: np.ndarray
    residual_variance: np.ndarray
    info: DirectFitInfo | None = None


@dataclass
class DirectFitInfo(Record):
    """Details of a direct fit (:attr:`DirectFit.info`).

    Attributes
    ----------
    huber : float
        Huber constant of the robust weights.
    entries : list of (i, j)
        Fitted entries of ``Z_J``.
    smooth_lines : int
        Lines of the running median of the variances.
    max_rel_sd : float
        Relative standard error of a line's ``Z_J`` above which the line is not reliable.
    reliable_lines : list of list of int
        (n, n): lines that determine each entry to ``max_rel_sd``.
    unreliable : list of (i, j)
        Entries no line determines (their standard errors are inf).
    """

    huber: float
    entries: list[tuple[int, int]]
    smooth_lines: int
    max_rel_sd: float
    reliable_lines: list[list[int]]
    unreliable: list[tuple[int, int]]


def _irls(X: np.ndarray, y: np.ndarray, w: np.ndarray, t: float, iters: int = 50
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Huber IRLS of ``y ~ X beta`` with base weights ``w``; returns beta, cov, weights, s2."""
    n, p = X.shape
    if n <= p:
        raise FitError(f"{n} usable line(s) for {p} parameter(s)")
    sw = np.sqrt(w)
    # column scaling for conditioning
    scale = np.linalg.norm(X * sw[:, None], axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    h = np.ones(n)
    beta = np.zeros(p)
    for _ in range(iters):
        ww = w * h
        sq = np.sqrt(ww)
        beta_new = np.linalg.lstsq(Xs * sq[:, None], y * sq, rcond=None)[0]
        r = (y - Xs @ beta_new) * sw
        mad = np.median(np.abs(r - np.median(r)))
        s = 1.4826 * mad if mad > 0 else max(float(np.sqrt(np.mean(r**2))), 1e-300)
        h_new = np.minimum(1.0, t * s / np.maximum(np.abs(r), 1e-300))
        done = np.allclose(beta_new, beta, rtol=1e-12, atol=0) and np.allclose(h_new, h, atol=1e-9)
        beta, h = beta_new, h_new
        if done:
            break
    ww = w * h
    r = y - Xs @ beta
    s2 = float(np.sum(ww * r**2) / (n - p))
    G = (Xs * ww[:, None]).T @ Xs
    cov = np.linalg.pinv(G) * s2
    return beta / scale, cov / np.outer(scale, scale), ww, s2


def smoothed_variance(var: np.ndarray, lines: int = SMOOTH_LINES) -> np.ndarray:
    """Running median of ``log var`` over ``lines`` neighbouring lines (axis 0); inf stays."""
    from scipy.ndimage import median_filter

    if lines <= 1 or var.shape[0] < lines:
        return var
    finite = np.isfinite(var) & (var > 0)
    big = np.log(np.finfo(float).max) - 1
    lv = np.where(finite, np.log(np.where(finite, var, 1.0)), big)
    sm = np.exp(np.minimum(median_filter(lv, size=(lines,) + (1,) * (var.ndim - 1),
                                         mode="nearest"), big))
    return np.where(finite, sm, np.inf)


def _reference_magnitude(Zd: np.ndarray, lines: int = REF_LINES) -> np.ndarray:
    """Running median of ``|Z_ii|`` over ``lines`` lines (NaN lines filled with the median of
    the entry): the scale of the reliability test, independent of each line's own noise (a
    test against the line's own ``|Z|`` would keep the lines whose noise happens to raise
    ``|Z|`` and bias the fit upwards)."""
    from scipy.ndimage import median_filter

    mag = np.abs(Zd)
    fin = np.isfinite(mag)
    fill = np.array([np.median(mag[fin[:, i], i]) if fin[:, i].any() else 1.0
                     for i in range(mag.shape[1])])
    mag = np.where(fin, mag, fill[None, :])
    if mag.shape[0] >= lines:
        mag = median_filter(mag, size=(lines, 1), mode="nearest")
    return mag


def fit_direct(
    omega: np.ndarray,
    Z: np.ndarray,
    var: np.ndarray,
    model: str = "kc",
    full: bool = False,
    huber: float = HUBER_T,
    smooth: int = SMOOTH_LINES,
    max_rel_sd: float = MAX_REL_SD,
) -> DirectFit:
    """Fit the joint model to a line-by-line ``Z_J`` (module docstring).

    Parameters
    ----------
    omega : ndarray, shape (n_freq,)
        rad/s.
    Z : ndarray, shape (n_freq, n, n), complex
        ``Z_J`` per line (NaN on unusable lines).
    var : ndarray, shape (n_freq, n, n)
        First-order variance ``E|dZ|^2`` per line and entry (inf on unusable lines).
    model : {"kc", "kcm", "hysteretic"}
    full : bool
        Fit every entry of the symmetrised ``Z_J`` (full joint matrix) instead of the diagonal.
    huber : float
        Huber tuning constant (in robust standard deviations); ``inf`` disables it.
    smooth : int
        Lines of the running median of the variance used for the weights (1: none).
    max_rel_sd : float
        Largest first-order relative standard deviation of a line that is fitted (``inf``:
        all lines).

    Returns
    -------
    DirectFit
    """
    _check_model(model)
    nf, n, _ = Z.shape
    var = smoothed_variance(np.where(np.isfinite(Z), var, np.inf), int(smooth))
    dmag = _reference_magnitude(Z[:, np.arange(n), np.arange(n)])  # (nf, n)
    ref = np.sqrt(dmag[:, :, None] * dmag[:, None, :])
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.sqrt(var) / np.where(ref > 0, ref, np.nan)
    if full:
        Zs = 0.5 * (Z + np.swapaxes(Z, 1, 2))
        # Var of (Z_ij + Z_ji)/2, the two entries taken as independent
        vs = 0.25 * (var + np.swapaxes(var, 1, 2))
        vs[:, np.arange(n), np.arange(n)] = var[:, np.arange(n), np.arange(n)]
        entries = [(i, j) for i in range(n) for j in range(i, n)]
    else:
        Zs, vs = Z, var
        entries = [(i, i) for i in range(n)]
    names = quantities(model)
    shape = (n, n) if full else (n,)
    values = {q: np.zeros(shape) for q in names}
    std = {q: np.zeros(shape) for q in names}
    weights = np.zeros((nf, n, n))
    s2 = np.full((n, n), np.nan)
    reliable = np.zeros((n, n), int)
    w2 = omega**2
    for i, j in entries:
        z = Zs[:, i, j]
        v = vs[:, i, j]
        ok = np.isfinite(z) & np.isfinite(v) & (v > 0)
        if ok.sum() < 3:
            raise FitError(f"joint entry ({i}, {j}): only {int(ok.sum())} usable line(s)")
        r_ij = np.where(ok, np.nan_to_num(rel[:, i, j], nan=np.inf), np.inf)
        precise = r_ij <= max_rel_sd
        n_reliable = int(precise.sum())
        reliable[i, j] = reliable[j, i] = n_reliable
        if n_reliable < min(MIN_LINES, int(ok.sum())):
            order = np.argsort(r_ij)
            precise = np.zeros(nf, bool)
            precise[order[:min(MIN_LINES, int(ok.sum()))]] = True
        ok &= precise
        w = 2.0 / v[ok]
        zr, zi, wo = z[ok].real, z[ok].imag, omega[ok]
        if model == "kcm":
            Xr = np.stack([np.ones(wo.size), -w2[ok]], axis=1)
        else:
            Xr = np.ones((wo.size, 1))
        br, cr, hr, sr = _irls(Xr, zr, w, huber)
        if model == "hysteretic":
            Xi = np.ones((wo.size, 1))
        else:
            Xi = wo[:, None]
        bi, ci, hi, si = _irls(Xi, zi, w, huber)
        k, sk = br[0], np.sqrt(cr[0, 0])
        idx = (i, j) if full else (i,)
        values["k"][idx], std["k"][idx] = k, sk
        if model == "hysteretic":
            h, sh = bi[0], np.sqrt(ci[0, 0])
            eta = h / k if k != 0 else np.nan
            # delta method, Re and Im parts independent
            se = abs(eta) * np.sqrt((sh / h) ** 2 + (sk / k) ** 2) if h != 0 else sh / abs(k)
            values["eta"][idx], std["eta"][idx] = eta, se
        else:
            values["c"][idx], std["c"][idx] = bi[0], np.sqrt(ci[0, 0])
        if model == "kcm":
            values["m"][idx], std["m"][idx] = br[1], np.sqrt(cr[1, 1])
        if full and i != j:
            for q in names:
                values[q][j, i], std[q][j, i] = values[q][i, j], std[q][i, j]
        wt = np.zeros(nf)
        wt[ok] = 0.5 * (hr + hi)
        weights[:, i, j] = wt
        if full:
            weights[:, j, i] = wt
        s2[i, j] = s2[j, i] = 0.5 * (sr + si)
        if reliable[i, j] < max(MIN_LINES, MIN_FRACTION * int(np.isfinite(z).sum())):
            # No line determines Z_J to max_rel_sd: the first-order error bars mean nothing
            # (the inverse of noise-dominated FRFs shrinks towards 0). Say so.
            for q in names:
                std[q][idx] = np.inf
                if full and i != j:
                    std[q][j, i] = np.inf
    unreliable = [(i, j) for i, j in entries
                  if reliable[i, j] < max(MIN_LINES, MIN_FRACTION * int(np.isfinite(Zs[:, i, j]).sum()))]
    return DirectFit(values, std, weights, s2,
                     DirectFitInfo(huber=huber, entries=entries, smooth_lines=int(smooth),
                                   max_rel_sd=float(max_rel_sd),
                                   reliable_lines=reliable.tolist(), unreliable=unreliable))


# ====================================================================== parametrisation
class ParamSpec:
    """Parameters ``u`` of the forward fit and the joint impedance they give.

    Parameters
    ----------
    n : int
        Number of DOF pairs.
    model : {"kc", "kcm", "hysteretic"}
    full : bool
        Full symmetric matrices (``K``, ``C``, ``M``; upper triangle) instead of the diagonal.

    Attributes
    ----------
    entries : list of (quantity, i, j, kind)
        ``kind``: "log" (value ``exp(u)``) or "lin" (value ``scale * u``).
    """

    def __init__(self, n: int, model: str = "kc", full: bool = False) -> None:
        self.n, self.model, self.full = n, _check_model(model), bool(full)
        self.entries: list[tuple[str, int, int, str]] = []
        pos = [(i, j) for i in range(n) for j in range(i, n)] if full else [(i, i) for i in range(n)]
        for q in quantities(model):
            for i, j in pos:
                kind = "log" if (i == j and q != "m") else "lin"
                self.entries.append((q, i, j, kind))
        self.scale = np.ones(len(self.entries))

    @property
    def size(self) -> int:
        return len(self.entries)

    def labels(self, pairs: list[tuple[str, str]]) -> list[str]:
        out = []
        for q, i, j, _ in self.entries:
            if self.full:
                out.append(f"{q}[{pairs[i][0]}={pairs[i][1]}, {pairs[j][0]}={pairs[j][1]}]")
            else:
                out.append(f"{q}[{pairs[i][0]}={pairs[i][1]}]")
        return out

    # ------------------------------------------------------------------ conversion
    def encode(self, values: dict[str, np.ndarray], floors: dict[str, np.ndarray]) -> np.ndarray:
        """``u`` from parameter values; log-parameters are raised to ``floors`` first and the
        linear ones get the scale of the matching diagonal value."""
        u = np.zeros(self.size)
        for e, (q, i, j, kind) in enumerate(self.entries):
            val = values[q][(i, j) if self.full else (i,)]
            if kind == "log":
                fl = floors[q][(i, j) if self.full else (i,)]
                u[e] = np.log(max(float(val), float(fl)))
                self.scale[e] = 1.0
            else:
                ref = self._ref(values, floors, q, i, j)
                self.scale[e] = ref
                u[e] = float(val) / ref
        return u

    def _ref(self, values, floors, q, i, j) -> float:
        if q == "m":
            return max(float(floors["m"][(i, j) if self.full else (i,)]), 1e-300)
        vi = max(abs(float(values[q][i, i])), float(floors[q][i, i]))
        vj = max(abs(float(values[q][j, j])), float(floors[q][j, j]))
        return max(np.sqrt(vi * vj), 1e-300)

    def decode(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Parameter values from ``u`` (arrays (n,) or (n, n))."""
        shape = (self.n, self.n) if self.full else (self.n,)
        out = {q: np.zeros(shape) for q in quantities(self.model)}
        for e, (q, i, j, kind) in enumerate(self.entries):
            v = np.exp(u[e]) if kind == "log" else self.scale[e] * u[e]
            idx = (i, j) if self.full else (i,)
            out[q][idx] = v
            if self.full and i != j:
                out[q][j, i] = v
        return out

    def value_std(self, u: np.ndarray, cov_u: np.ndarray) -> dict[str, np.ndarray]:
        """Standard errors of the values (delta method: ``value * se(u)`` for log-params)."""
        shape = (self.n, self.n) if self.full else (self.n,)
        out = {q: np.zeros(shape) for q in quantities(self.model)}
        se = np.sqrt(np.clip(np.diag(cov_u), 0, None))
        for e, (q, i, j, kind) in enumerate(self.entries):
            s = np.exp(u[e]) * se[e] if kind == "log" else self.scale[e] * se[e]
            idx = (i, j) if self.full else (i,)
            out[q][idx] = s
            if self.full and i != j:
                out[q][j, i] = s
        return out

    def jacobian_values(self, u: np.ndarray) -> np.ndarray:
        """d value / d u for each parameter (diagonal), shape (size,)."""
        return np.array([np.exp(u[e]) if kind == "log" else self.scale[e]
                         for e, (_, _, _, kind) in enumerate(self.entries)])

    # ------------------------------------------------------------------ impedance
    def impedance(self, u: np.ndarray, omega: np.ndarray, derivatives: bool = False):
        """``Z_J(omega)`` (n_freq, n, n) and, optionally, ``dZ/du_e`` as (size, n_freq, n, n).

        ``u`` may carry a leading group axis: ``u`` (G, size) with ``omega`` (G, n_freq)."""
        u = np.asarray(u, float)
        w = np.asarray(omega, float)
        grouped = u.ndim == 2
        if not grouped:
            u, w = u[None], w[None]
        G, nf = w.shape
        n = self.n
        Z = np.zeros((G, nf, n, n), complex)
        dZ = np.zeros((self.size, G, nf, n, n), complex) if derivatives else None
        k_val = {}
        for e, (q, i, j, kind) in enumerate(self.entries):
            val = np.exp(u[:, e]) if kind == "log" else self.scale[e] * u[:, e]  # (G,)
            dval = val if kind == "log" else np.full(G, self.scale[e])
            if q == "k":
                basis = np.ones((G, nf), complex)
                k_val[(i, j)] = (val, e)
            elif q == "c":
                basis = 1j * w
            elif q == "m":
                basis = -(w**2) + 0j
            else:  # eta: Z = k (1 + i eta) -> i k eta
                basis = None
            if basis is not None:
                term = val[:, None] * basis
                dterm = dval[:, None] * basis
            else:
                kv, ke = k_val[(i, j)]
                term = 1j * (kv * val)[:, None] * np.ones((G, nf))
                dterm = 1j * (kv * dval)[:, None] * np.ones((G, nf))
                if derivatives:  # d(i k eta)/du_k
                    kd = kv if self.entries[ke][3] == "log" else np.full(G, self.scale[ke])
                    add = 1j * (kd * val)[:, None] * np.ones((G, nf))
                    dZ[ke, :, :, i, j] += add
                    if i != j:
                        dZ[ke, :, :, j, i] += add
            Z[:, :, i, j] += term
            if i != j:
                Z[:, :, j, i] += term
            if derivatives:
                dZ[e, :, :, i, j] += dterm
                if i != j:
                    dZ[e, :, :, j, i] += dterm
        if not grouped:
            Z = Z[0]
            dZ = dZ[:, 0] if derivatives else None
        return (Z, dZ) if derivatives else Z
