"""Comparison of predicted FRFs and natural frequencies with a reference (the ground truth).

FRF correlation, per ``(output, input)`` entry, batched over entries and lines
------------------------------------------------------------------------------
* FRAC, the frequency response assurance criterion (Zang, Grafe & Imregun 2001, "Frequency-
  domain criteria for correlating and updating dynamic finite element models", MSSP 15(1),
  139-155; Heylen, Lammens & Sas, *Modal Analysis Theory and Testing*)::

      FRAC_jk = | sum_w conj(H1_jk(w)) H2_jk(w) |^2 / ( sum_w |H1_jk(w)|^2  sum_w |H2_jk(w)|^2 )

  in [0, 1]; 1 for identical shapes of the FRF over the band, whatever their scale (FRAC is
  blind to a constant complex factor: pair it with the amplitude error).
* amplitude error in dB, ``20 log10(|H_pred| / |H_ref|)`` per line, and its maximum and RMS
  over a band (:func:`db_error`, :func:`db_error_stats`);
* relative errors (:func:`relative_error`): pointwise ``|dH| / |H_ref|`` (blows up at the
  anti-resonances of the reference), per line ``||dH(w)||_F / ||H_ref(w)||_F`` over the
  block, per entry ``||dH_jk||_2 / ||H_ref_jk||_2`` over the lines, or global.

Mode shapes
-----------
Shapes are columns of an ``(n_dof, m)`` array (the layout of
:attr:`fbslab.modal.ModalModel.shapes`), real or complex; a 1-D array is one mode.

* MAC, the modal assurance criterion (Allemang & Brown 1982; Allemang 2003, "The modal
  assurance criterion -- twenty years of use and abuse", Sound and Vibration 37(8), 14-23,
  eq. 1)::

      MAC_jk = | phi_j^H psi_k |^2 / ( (phi_j^H phi_j) (psi_k^H psi_k) )

  in [0, 1]; 1 for shapes equal up to a complex scale, 0 for orthogonal ones (:func:`mac`).
* MPC, the modal phase collinearity (Pappa, Elliott & Schenk 1993, "Consistent-mode indicator
  for the eigensystem realization algorithm", J. Guidance, Control, and Dynamics 16(5),
  852-858): with ``x = Re psi``, ``y = Im psi``, ``S_xx = x.x``, ``S_yy = y.y``,
  ``S_xy = x.y`` and ``lambda_1,2`` the eigenvalues of ``[[S_xx, S_xy], [S_xy, S_yy]]``,
  ``MPC = ((lambda_1 - lambda_2) / (lambda_1 + lambda_2))^2``, which equals::

      MPC = | psi^T psi |^2 / ( psi^H psi )^2

  in [0, 1]; 1 for a shape whose entries share one phase (up to 180 deg), a normal mode;
  lower for complex modes (:func:`mpc`).

Natural frequencies
-------------------
:func:`natural_frequencies` estimates the natural frequencies of whatever it is given, by the
most reliable means available:

* a :class:`~fbslab.models.LumpedModel` (exact model): its state-space poles,
  ``f_r = |lambda_r| / 2 pi`` (undamped natural frequency), ``zeta_r = -Re(lambda_r)/|lambda_r|``;
* an :class:`~fbslab.FRF` (measured, fitted or coupled data): a modal fit
  (:func:`fbslab.modal.fit`, LSCF poles and LSFD), falling back on the peak estimator
  (:func:`peak_frequencies`) when the fit fails; peak picking alone is only a fallback, because
  it misses close and weakly observed modes and counts a repeated mode once;
* a fitted modal model (anything with ``frequencies_hz`` and ``damping_ratios``): its poles.

:func:`match_frequencies` pairs two lists (nearest neighbour within a tolerance, one to one,
misses and extras reported); every table is a pandas DataFrame.

Shapes: FRF arrays are ``(n_freq, n_out, n_in)`` complex (a 1-D array is one entry);
frequencies are in Hz.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ._validate import check_band
from .errors import FitError, ValidationError
from .frf import FRF, check_same_lines

__all__ = [
    "frac",
    "mac",
    "mpc",
    "db_error",
    "db_error_stats",
    "relative_error",
    "max_relative_error",
    "frf_errors",
    "FrequencyEstimate",
    "natural_frequencies",
    "peak_frequencies",
    "match_frequencies",
    "frequency_table",
]

#: Default magnitude floor of :func:`db_error`, relative to each reference entry's peak.
DB_FLOOR = 1e-12


# ============================================================================ FRF errors
def _as_block(x: Any, what: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.complex128)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: not a numeric array") from None
    if a.ndim == 1:
        a = a[:, None, None]
    if a.ndim != 3 or a.shape[0] == 0:
        raise ValidationError(f"{what}: expected shape (n_freq, n_out, n_in) or (n_freq,), "
                              f"got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValidationError(f"{what}: holds NaN or inf")
    return a


def _pair(pred: FRF | np.ndarray, ref: FRF | np.ndarray, band: tuple[float, float] | None,
          freq: Any = None) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Aligned ``(freq, P, R)`` arrays restricted to ``band`` (Hz, inclusive).

    Two FRFs: same lines and quantity required; ``pred`` is taken at ``ref``'s labels.
    """
    if isinstance(pred, FRF) and isinstance(ref, FRF):
        check_same_lines([ref, pred], ["reference", "prediction"])
        if pred.quantity != ref.quantity:
            raise ValidationError(f"quantities differ: prediction holds {pred.quantity}, "
                                  f"reference {ref.quantity}")
        f = ref.freq
        P = pred.block(ref.outputs, ref.inputs)  # LabelError names a missing label
        R = ref.data
    else:
        f = None
        if isinstance(ref, FRF):
            f = ref.freq
        elif isinstance(pred, FRF):
            f = pred.freq
        P = _as_block(pred.data if isinstance(pred, FRF) else pred, "prediction")
        R = _as_block(ref.data if isinstance(ref, FRF) else ref, "reference")
        if P.shape != R.shape:
            raise ValidationError(f"shapes differ: prediction {P.shape}, reference {R.shape}")
    if freq is not None:
        fa = np.asarray(freq, dtype=float)
        if fa.shape != (R.shape[0],):
            raise ValidationError(f"freq: shape {fa.shape}, expected ({R.shape[0]},)")
        f = fa
    if band is not None:
        if f is None:
            raise ValidationError("band: give freq= (Hz) with plain arrays")
        lo, hi = check_band(band)
        keep = (f >= lo) & (f <= hi)
        if not np.any(keep):
            raise ValidationError(f"band {lo:g}:{hi:g} Hz holds no line "
                                  f"({f[0]:g}-{f[-1]:g} Hz)")
        f, P, R = f[keep], P[keep], R[keep]
    return f, P, R


def frac(pred: FRF | np.ndarray, ref: FRF | np.ndarray, band: tuple[float, float] | None = None,
         *, freq: Any = None) -> np.ndarray:
    """Frequency response assurance criterion per entry (Zang et al. 2001).

    Parameters
    ----------
    pred, ref : FRF or ndarray, shape (n_freq, n_out, n_in) or (n_freq,)
        Two FRFs on the same lines (FRFs: same quantity; ``pred`` is taken at the labels of
        ``ref``).
    band : (fmin, fmax), optional
        Lines used, Hz, inclusive (default: all).
    freq : array_like, shape (n_freq,), optional
        Lines in Hz, needed for ``band`` with plain arrays.

    Returns
    -------
    ndarray, shape (n_out, n_in)
        FRAC in [0, 1]; NaN where either FRF is identically zero over the band.
    """
    _, P, R = _pair(pred, ref, band, freq)
    cross = np.einsum("fij,fij->ij", R.conj(), P)
    e1 = np.einsum("fij,fij->ij", R.real, R.real) + np.einsum("fij,fij->ij", R.imag, R.imag)
    e2 = np.einsum("fij,fij->ij", P.real, P.real) + np.einsum("fij,fij->ij", P.imag, P.imag)
    den = e1 * e2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, np.abs(cross) ** 2 / np.where(den > 0, den, 1.0), np.nan)
    return np.minimum(out, 1.0)  # round-off can exceed 1 by an ulp


def _shapes(x: Any, what: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=complex)
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: not a numeric array") from None
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.size == 0:
        raise ValidationError(f"{what}: expected shapes of shape (n_dof, m), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValidationError(f"{what}: non-finite value")
    return a


def mac(phi: Any, psi: Any | None = None) -> np.ndarray:
    """Modal assurance criterion between two sets of shapes (Allemang 2003, eq. 1).

    ``MAC_jk = |phi_j^H psi_k|^2 / ((phi_j^H phi_j)(psi_k^H psi_k))`` (module docstring).

    Parameters
    ----------
    phi : array_like, shape (n_dof, m) or (n_dof,)
        Shapes, one per column, real or complex.
    psi : array_like, shape (n_dof, p) or (n_dof,), optional
        Second set on the same DOFs (default: ``phi`` itself, the auto-MAC).

    Returns
    -------
    ndarray, shape (m, p)
        In [0, 1]; NaN where a shape is identically zero.

    Raises
    ------
    ValidationError
        Shapes of different DOF counts, or not finite.
    """
    a = _shapes(phi, "phi")
    b = a if psi is None else _shapes(psi, "psi")
    if a.shape[0] != b.shape[0]:
        raise ValidationError(f"mac: phi has {a.shape[0]} DOFs, psi {b.shape[0]}")
    cross = np.abs(a.conj().T @ b) ** 2
    na = np.einsum("ij,ij->j", a.conj(), a).real
    nb = np.einsum("ij,ij->j", b.conj(), b).real
    den = np.outer(na, nb)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, cross / np.where(den > 0, den, 1.0), np.nan)
    return np.minimum(out, 1.0)  # round-off can exceed 1 by an ulp


def mpc(psi: Any) -> np.ndarray:
    """Modal phase collinearity of each shape (Pappa, Elliott & Schenk 1993).

    ``MPC = |psi^T psi|^2 / (psi^H psi)^2``, the closed form of
    ``((lambda_1 - lambda_2) / (lambda_1 + lambda_2))^2`` over the eigenvalues of the
    real/imaginary scatter matrix (module docstring). Invariant to a complex scale.

    Parameters
    ----------
    psi : array_like, shape (n_dof, m) or (n_dof,)
        Shapes, one per column.

    Returns
    -------
    ndarray, shape (m,)
        In [0, 1]: 1 for a real (normal) mode up to a complex scale; NaN for a zero shape.
    """
    a = _shapes(psi, "psi")
    num = np.abs(np.einsum("ij,ij->j", a, a)) ** 2
    den = np.einsum("ij,ij->j", a.conj(), a).real ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return np.minimum(out, 1.0)


def db_error(pred: FRF | np.ndarray, ref: FRF | np.ndarray,
             band: tuple[float, float] | None = None, *, floor: float = DB_FLOOR,
             freq: Any = None) -> np.ndarray:
    """Amplitude error in dB, ``20 log10(|H_pred| / |H_ref|)``, per line and entry.

    Parameters
    ----------
    pred, ref, band, freq
        As in :func:`frac`.
    floor : float
        Both magnitudes are clipped from below at ``floor`` times the peak of the reference
        entry over the band (dimensionless), so exact zeros give a finite number.

    Returns
    -------
    ndarray, shape (n_lines_in_band, n_out, n_in), dB (positive: prediction too large)
    """
    _, P, R = _pair(pred, ref, band, freq)
    if not (np.isfinite(floor) and floor > 0):
        raise ValidationError(f"floor: expected a positive number, got {floor!r}")
    peak = np.abs(R).max(axis=0, keepdims=True)
    lim = floor * np.where(peak > 0, peak, 1.0)
    return 20.0 * np.log10(np.maximum(np.abs(P), lim) / np.maximum(np.abs(R), lim))


def db_error_stats(pred: FRF | np.ndarray, ref: FRF | np.ndarray,
                   band: tuple[float, float] | None = None, *, floor: float = DB_FLOOR,
                   freq: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Maximum absolute and RMS amplitude error in dB over a band, per entry.

    Returns
    -------
    max_db, rms_db : ndarray, shape (n_out, n_in)
        ``max_w |e(w)|`` and ``sqrt(mean_w e(w)^2)`` of :func:`db_error` ``e``, dB.
    """
    e = db_error(pred, ref, band, floor=floor, freq=freq)
    return np.abs(e).max(axis=0), np.sqrt(np.mean(e**2, axis=0))


_KINDS = ("pointwise", "line", "entry", "global")


def relative_error(pred: FRF | np.ndarray, ref: FRF | np.ndarray,
                   band: tuple[float, float] | None = None, *, kind: str = "line",
                   freq: Any = None) -> np.ndarray | float:
    """Relative error of a prediction against a reference.

    Parameters
    ----------
    pred, ref, band, freq
        As in :func:`frac`.
    kind : {"line", "pointwise", "entry", "global"}
        * ``"line"``: ``||dH(w)||_F / ||H_ref(w)||_F`` over the block, shape (n_lines,);
          robust to the anti-resonances of single entries;
        * ``"pointwise"``: ``|dH| / |H_ref|``, shape (n_lines, n_out, n_in) (inf where the
          reference is exactly zero and the prediction is not);
        * ``"entry"``: ``||dH_jk||_2 / ||H_ref_jk||_2`` over the lines, shape (n_out, n_in);
        * ``"global"``: ``||dH||_F / ||H_ref||_F`` over everything, a float.

    Returns
    -------
    ndarray or float, dimensionless
    """
    if kind not in _KINDS:
        raise ValidationError(f"kind: unknown {kind!r} (one of {', '.join(_KINDS)})")
    _, P, R = _pair(pred, ref, band, freq)
    D = P - R
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "pointwise":
            aD, aR = np.abs(D), np.abs(R)
            return np.where(aR > 0, aD / np.where(aR > 0, aR, 1.0), np.where(aD > 0, np.inf, 0.0))
        if kind == "line":
            num, den = np.linalg.norm(D, axis=(1, 2)), np.linalg.norm(R, axis=(1, 2))
        elif kind == "entry":
            num, den = np.linalg.norm(D, axis=0), np.linalg.norm(R, axis=0)
        else:
            num, den = np.linalg.norm(D), np.linalg.norm(R)
        out = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.where(num > 0, np.inf, 0.0))
    return float(out) if kind == "global" else out


def max_relative_error(pred: FRF | np.ndarray, ref: FRF | np.ndarray,
                       band: tuple[float, float] | None = None, *, freq: Any = None) -> float:
    """The worst line of :func:`relative_error` (``kind="line"``): one number per comparison,
    ``max_w ||H_pred(w) - H_ref(w)||_F / ||H_ref(w)||_F`` (dimensionless)."""
    return float(np.max(relative_error(pred, ref, band, kind="line", freq=freq)))


def frf_errors(pred: FRF, ref: FRF, band: tuple[float, float] | None = None) -> pd.DataFrame:
    """Per-entry comparison table of two FRFs.

    Returns
    -------
    DataFrame, one row per ``(output, input)`` of ``ref``: ``frac``, ``max_db``, ``rms_db``
    (dB) and ``rel_error`` (:func:`relative_error` ``kind="entry"``).
    """
    if not isinstance(pred, FRF) or not isinstance(ref, FRF):
        raise ValidationError("frf_errors: expected two FRF objects")
    fr = frac(pred, ref, band)
    mx, rms = db_error_stats(pred, ref, band)
    rel = relative_error(pred, ref, band, kind="entry")
    rows = [{"output": o, "input": i, "frac": fr[j, k], "max_db": mx[j, k],
             "rms_db": rms[j, k], "rel_error": rel[j, k]}
            for j, o in enumerate(ref.outputs) for k, i in enumerate(ref.inputs)]
    return pd.DataFrame(rows)


# ============================================================================ frequencies
@dataclass(frozen=True)
class FrequencyEstimate:
    """Natural frequencies (Hz, ascending) and damping ratios, with how they were obtained.

    Attributes
    ----------
    frequencies_hz : ndarray, shape (m,)
        Undamped natural frequencies, Hz.
    damping_ratios : ndarray, shape (m,)
        Viscous damping ratios (NaN where the method gives none).
    method : str
        ``"poles"`` (exact model), ``"modal fit"``, ``"peaks"``.
    note : str
        Why a fallback was used, or other facts.
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    method: str
    note: str = ""

    def __len__(self) -> int:
        return int(self.frequencies_hz.size)

    def table(self) -> pd.DataFrame:
        """One row per mode: ``frequency_hz``, ``damping_ratio``, ``method``."""
        return pd.DataFrame({"mode": np.arange(1, len(self) + 1),
                             "frequency_hz": self.frequencies_hz,
                             "damping_ratio": self.damping_ratios,
                             "method": self.method}).set_index("mode")


def _in_band(f: np.ndarray, band: tuple[float, float] | None) -> np.ndarray:
    if band is None:
        return np.ones(f.shape, bool)
    lo, hi = check_band(band)
    return (f >= lo) & (f <= hi)


def _sorted_estimate(f: Any, z: Any, method: str, note: str = "") -> FrequencyEstimate:
    f = np.asarray(f, float).ravel()
    z = np.asarray(z, float).ravel()
    order = np.argsort(f, kind="stable")
    f, z = f[order], z[order]
    f.flags.writeable = False
    z.flags.writeable = False
    return FrequencyEstimate(f, z, method, note)


def natural_frequencies(source: Any, band: tuple[float, float] | None = None, *,
                        method: str = "auto", n_modes: int | None = None,
                        include_rigid: bool = False, **fit_options: Any) -> FrequencyEstimate:
    """Natural frequencies of a model, an FRF or a fitted modal model.

    Parameters
    ----------
    source : LumpedModel, FRF, or an object with ``frequencies_hz`` and ``damping_ratios``
        What to analyse (see the module docstring for the method used on each).
    band : (fmin, fmax), optional
        Hz, inclusive: only modes in the band are returned; for an FRF, the fitted band.
    method : {"auto", "poles", "fit", "peaks"}
        ``"auto"``: poles of a model, modal fit of an FRF (peaks if the fit fails, said in
        ``note``). ``"fit"`` raises :class:`FitError` instead of falling back.
    n_modes : int, optional
        Modes to fit (modal fit only).
    include_rigid : bool
        Keep the 0 Hz rigid-body modes of a model (damping 0).
    **fit_options
        Passed to :func:`fbslab.modal.fit` (or to :func:`peak_frequencies` for ``"peaks"``).

    Returns
    -------
    FrequencyEstimate
    """
    from .models.lumped import LumpedModel

    methods = ("auto", "poles", "fit", "peaks")
    if method not in methods:
        raise ValidationError(f"method: unknown {method!r} (one of {', '.join(methods)})")
    if isinstance(source, LumpedModel):
        if method not in ("auto", "poles"):
            raise ValidationError(f"method {method!r}: a LumpedModel is analysed by its poles")
        modes = source.modes()
        f = modes.natural_frequencies_hz
        z = modes.damping_ratios
        keep = _in_band(f, band) & (include_rigid | (f > 0))
        return _sorted_estimate(f[keep], z[keep], "poles", f"exact poles of {source.name}")
    if isinstance(source, FRF):
        if method == "poles":
            raise ValidationError("method 'poles': an FRF has no poles; use 'fit' or 'peaks'")
        if method == "peaks":
            return peak_frequencies(source, band, **fit_options)
        try:
            from .modal import fit
        except ImportError as exc:  # pragma: no cover - modal package missing
            if method == "fit":
                raise FitError(f"modal fit unavailable ({exc})") from None
            est = peak_frequencies(source, band)
            return FrequencyEstimate(est.frequencies_hz, est.damping_ratios, est.method,
                                     f"modal fit unavailable ({exc}); peak estimator used")
        try:
            mm = fit(source, band=band, n_modes=n_modes, **fit_options)
        except FitError as exc:
            if method == "fit":
                raise
            est = peak_frequencies(source, band)
            return FrequencyEstimate(est.frequencies_hz, est.damping_ratios, est.method,
                                     f"modal fit failed ({exc}); peak estimator used")
        f, z = np.asarray(mm.frequencies_hz), np.asarray(mm.damping_ratios)
        keep = _in_band(f, band)
        return _sorted_estimate(f[keep], z[keep], "modal fit",
                                f"fbslab.modal.fit, band {mm.band[0]:g}-{mm.band[1]:g} Hz")
    if hasattr(source, "frequencies_hz") and hasattr(source, "damping_ratios"):
        f = np.asarray(source.frequencies_hz, float)
        z = np.asarray(source.damping_ratios, float)
        keep = _in_band(f, band)
        return _sorted_estimate(f[keep], z[keep], "modal fit", type(source).__name__)
    raise ValidationError(f"natural_frequencies: cannot analyse a {type(source).__name__} "
                          "(expected a LumpedModel, an FRF or a modal model)")


def peak_frequencies(frf: FRF, band: tuple[float, float] | None = None, *,
                     prominence_db: float = 3.0, min_separation_hz: float = 0.0
                     ) -> FrequencyEstimate:
    """Natural frequencies from the peaks of an FRF block: the simple fallback estimator.

    Method
    ------
    1. The block is converted to receptance and every entry ``e`` is scaled to unit mean
       square over the band (so rotations and translations weigh alike); the indicator is
       ``P(w) = mean_e |H_e(w)|^2 / mean_w |H_e|^2``.
    2. Peaks: local maxima of ``10 log10 P`` with a prominence of at least ``prominence_db``
       (the definition of :func:`scipy.signal.peak_prominences`); the band edges are never
       peaks.
    3. Refinement on the three lines around each peak: near a mode dominated by one pole
       pair, every entry shares the denominator, so ``1/P`` is, in ``s = w^2``, the quadratic
       ``kappa (s^2 - 2 w_r^2 (1 - 2 zeta^2) s + w_r^4)``; fitting it exactly through the
       three points gives ``w_r = (c0/a)^(1/4)`` and
       ``zeta^2 = (b + 2 sqrt(a c0)) / (4 sqrt(a c0))``. This is exact for a single-DOF
       receptance (and a single proportionally damped mode), whatever the line spacing.

    Limits: modes closer than a few half-power bandwidths merge into one peak, a repeated
    natural frequency is reported once, modes that the chosen entries barely observe (or that
    are masked by a neighbour) are missed, and the refinement is biased by neighbouring modes.
    Use it as a cross-check or fallback, not as the reference.

    Parameters
    ----------
    frf : FRF
        Any quantity (converted to receptance; 0 Hz lines are dropped).
    band : (fmin, fmax), optional
        Hz, inclusive.
    prominence_db : float
        Minimum peak prominence, dB.
    min_separation_hz : float
        Minimum distance between peaks, Hz.

    Returns
    -------
    FrequencyEstimate (method ``"peaks"``; damping NaN where the refinement is not valid)
    """
    if not isinstance(frf, FRF):
        raise ValidationError(f"peak_frequencies: expected an FRF, got {type(frf).__name__}")
    if not (np.isfinite(prominence_db) and prominence_db > 0):
        raise ValidationError(f"prominence_db: expected a positive number, got {prominence_db!r}")
    keep = _in_band(frf.freq, band) & (frf.freq > 0)
    if keep.sum() < 3:
        raise ValidationError(f"peak_frequencies: fewer than 3 lines above 0 Hz in band {band}")
    sub = FRF(frf.freq[keep], frf.data[keep], frf.outputs, frf.inputs, frf.quantity)
    H = sub.to("receptance").data.reshape(int(keep.sum()), -1)
    f = sub.freq
    ms = np.mean(np.abs(H) ** 2, axis=0)
    live = ms > 0
    if not np.any(live):
        raise ValidationError("peak_frequencies: the FRF is identically zero in the band")
    P = np.mean(np.abs(H[:, live]) ** 2 / ms[live], axis=1)
    level = 10.0 * np.log10(np.maximum(P, np.finfo(float).tiny))
    df = float(np.min(np.diff(f)))
    dist = max(1, int(round(min_separation_hz / df))) if min_separation_hz > 0 else None
    pk = _find_peaks(level, prominence_db, dist)
    if pk.size == 0:
        return _sorted_estimate([], [], "peaks", "no peak found")
    idx = pk[:, None] + np.array([-1, 0, 1])[None, :]
    s = (2 * np.pi * f[idx]) ** 2  # (n_pk, 3)
    y = 1.0 / P[idx]
    # Scale s to O(1) for the 3x3 Vandermonde solves (batched over peaks).
    s0 = s[:, 1:2]
    x = s / s0
    V = np.stack([x**2, x, np.ones_like(x)], axis=2)
    coef = np.linalg.solve(V, y[..., None])[..., 0]
    a, b, c0 = coef[:, 0] / s0[:, 0] ** 2, coef[:, 1] / s0[:, 0], coef[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = (a > 0) & (c0 > 0)
        w_r = np.where(ok, (np.abs(c0) / np.abs(a)) ** 0.25, np.nan)
        rt = np.sqrt(np.abs(a * c0))
        z2 = (b + 2 * rt) / (4 * rt)
    fr = w_r / (2 * np.pi)
    # The refinement must stay between the neighbouring lines; otherwise keep the peak line.
    bad = ~ok | ~np.isfinite(fr) | (fr < f[idx[:, 0]]) | (fr > f[idx[:, 2]])
    fr = np.where(bad, f[pk], fr)
    zeta = np.where(bad | ~(z2 >= 0) | ~(z2 < 1), np.nan, np.sqrt(np.clip(z2, 0, None)))
    return _sorted_estimate(fr, zeta, "peaks",
                            f"{pk.size} peak(s), prominence >= {prominence_db:g} dB")


def _find_peaks(y: np.ndarray, prominence: float, distance: int | None) -> np.ndarray:
    """Indices of the interior local maxima of ``y`` with at least ``prominence``.

    Prominence as in :func:`scipy.signal.peak_prominences`: the height of the peak above the
    higher of the two lowest points between it and the nearest strictly higher sample on each
    side (or the end of the data). With ``distance`` (lines), lower peaks closer than that to
    a kept higher peak are dropped. The loop runs over candidate peaks, not over lines.
    """
    n = y.size
    if n < 3:
        return np.zeros(0, int)
    # Local maxima; a flat top counts once, at its middle (scipy's convention).
    d = np.diff(y)
    cand = []
    rises = np.flatnonzero(d[:-1] > 0) + 1 if n > 2 else np.zeros(0, int)
    for i in rises:  # loop over rising edges (candidate peaks), not over lines
        j = i
        while j < n - 1 and y[j + 1] == y[i]:
            j += 1
        if j < n - 1 and y[j + 1] < y[i] and (j == i or y[i - 1] < y[i]):
            cand.append((i + j) // 2)
    pk = np.asarray(sorted(set(cand)), dtype=int)
    if distance and pk.size > 1:  # before the prominence test, as scipy.signal.find_peaks
        order = pk[np.argsort(y[pk], kind="stable")[::-1]]  # ties: the later peak first
        alive = np.ones(order.size, bool)
        for a in range(order.size):
            if alive[a]:
                alive[a + 1:] &= np.abs(order[a + 1:] - order[a]) >= distance
        pk = np.sort(order[alive])
    keep = []
    for p in pk:
        left = np.flatnonzero(y[:p] > y[p])
        right = np.flatnonzero(y[p + 1:] > y[p])
        lo_l = y[(left[-1] + 1 if left.size else 0): p + 1].min()
        lo_r = y[p: (p + 1 + right[0] if right.size else n)].min()
        if y[p] - max(lo_l, lo_r) >= prominence:
            keep.append(p)
    return np.asarray(keep, dtype=int)


def _as_freqs(x: Any, what: str) -> np.ndarray:
    if isinstance(x, FrequencyEstimate):
        x = x.frequencies_hz
    try:
        a = np.asarray(x, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ValidationError(f"{what}: not a list of frequencies") from None
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValidationError(f"{what}: frequencies must be finite and >= 0 Hz")
    return a


def _pct(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ref > 0, 100.0 * (est - ref) / np.where(ref > 0, ref, 1.0),
                        np.where(est == ref, 0.0, np.nan))


def match_frequencies(reference: Any, estimate: Any, *, rtol: float = 0.02, atol: float = 0.0,
                      method: str = "nearest",
                      names: tuple[str, str] = ("reference", "estimate")) -> pd.DataFrame:
    """Pair two lists of natural frequencies and report the misses.

    Parameters
    ----------
    reference, estimate : sequence of float or FrequencyEstimate
        Frequencies in Hz (any order; repeated values allowed).
    rtol, atol : float
        ``"nearest"``: a pair is allowed when ``|f_est - f_ref| <= max(atol, rtol f_ref)``.
    method : {"nearest", "order"}
        ``"nearest"``: one-to-one nearest neighbours, the closest pairs (relative distance)
        first; a reference without a partner is ``"missed"``, an estimate without one is
        ``"extra"``. ``"order"``: the k-th smallest with the k-th smallest (rank pairing, no
        tolerance), the surplus of the longer list missed or extra.
    names : (str, str)
        Column prefixes.

    Returns
    -------
    DataFrame with columns ``<ref>_hz``, ``<est>_hz``, ``difference_hz``, ``difference_pct``
    (``100 (f_est - f_ref) / f_ref``) and ``status`` (``"matched"``, ``"missed"``,
    ``"extra"``); the reference rows ascending, then the extras.
    """
    ref = np.sort(_as_freqs(reference, names[0]))
    est = np.sort(_as_freqs(estimate, names[1]))
    if method not in ("nearest", "order"):
        raise ValidationError(f"method: unknown {method!r} (nearest or order)")
    if not (rtol >= 0 and atol >= 0):
        raise ValidationError(f"rtol={rtol!r}, atol={atol!r}: tolerances must be >= 0")
    partner = np.full(ref.size, -1)
    if method == "order":
        n = min(ref.size, est.size)
        partner[:n] = np.arange(n)
    elif ref.size and est.size:
        dist = np.abs(est[None, :] - ref[:, None])
        tol = np.maximum(atol, rtol * ref)[:, None]
        scale = np.where(ref > 0, ref, 1.0)[:, None]
        cost = np.where(dist <= tol, dist / scale, np.inf)
        order = np.argsort(cost, axis=None, kind="stable")
        used_est = np.zeros(est.size, bool)
        for flat in order:  # pairs in increasing distance (lists of modes: short)
            i, j = divmod(int(flat), est.size)
            if not np.isfinite(cost[i, j]):
                break
            if partner[i] < 0 and not used_est[j]:
                partner[i], used_est[j] = j, True
    used = np.zeros(est.size, bool)
    used[partner[partner >= 0]] = True
    rn, en = f"{names[0]}_hz", f"{names[1]}_hz"
    e_of_r = np.where(partner >= 0, est[np.maximum(partner, 0)] if est.size else np.nan, np.nan)
    rows = pd.DataFrame({
        rn: ref,
        en: e_of_r,
        "difference_hz": e_of_r - ref,
        "difference_pct": _pct(e_of_r, ref),
        "status": np.where(partner >= 0, "matched", "missed"),
    })
    extra = est[~used]
    if extra.size:
        rows = pd.concat([rows, pd.DataFrame({
            rn: np.nan, en: extra, "difference_hz": np.nan, "difference_pct": np.nan,
            "status": "extra"})], ignore_index=True)
    return rows


def frequency_table(columns: Mapping[str, Sequence[float]], *,
                    reference: str | None = None, compare: Sequence[str] | None = None,
                    index_name: str = "mode") -> pd.DataFrame:
    """Frequency lists side by side, by rank, with percent differences.

    Parameters
    ----------
    columns : mapping name -> sequence of float
        Frequency lists (Hz), each sorted ascending; shorter lists are padded with NaN.
    reference : str, optional
        Column the others are compared with: adds ``<name> vs <reference> (%)`` columns,
        ``100 (f - f_ref) / f_ref`` (NaN for a 0 Hz reference).
    compare : sequence of str, optional
        Columns compared with ``reference`` (default: all others).

    Returns
    -------
    DataFrame indexed by mode number (1-based).
    """
    if reference is not None and reference not in columns:
        raise ValidationError(f"reference: no column {reference!r}")
    n = max((len(v) for v in columns.values()), default=0)
    data: dict[str, np.ndarray] = {}
    for name, vals in columns.items():
        v = np.sort(_as_freqs(vals, name))
        data[name] = np.concatenate([v, np.full(n - v.size, np.nan)])
    df = pd.DataFrame(data, index=pd.RangeIndex(1, n + 1, name=index_name))
    if reference is not None:
        for name in compare if compare is not None else [c for c in columns if c != reference]:
            if name not in columns:
                raise ValidationError(f"compare: no column {name!r}")
            with np.errstate(invalid="ignore", divide="ignore"):
                r = data[reference]
                df[f"{name} vs {reference} (%)"] = np.where(r > 0, 100 * (data[name] - r) / r,
                                                            np.nan)
    return df
