"""``fit``: automatic modal fitting of a block of FRFs (LSCF poles, stabilisation picking,
pole refinement, LSFD residues with residual terms, shape scaling).

Pipeline (every step vectorised over the frequency lines):

1. band lines: ``[fmin, fmax]``, 0 Hz excluded; uniform lines ``k * df`` required;
2. every FRF column scaled to unit RMS over the band (the poles do not depend on the column
   scaling; this lets small-unit FRFs, e.g. rotations, weigh in the common denominator);
3. poles for orders 1 .. ``max_order``: with two references or more the poly-reference LSCF
   (:mod:`fbslab.modal.plscf`: matrix denominator, participation vectors), with one
   sdypy-EMA's LSCF estimator (``get_poles``'s, computed for all orders from one
   factorisation; references stacked as extra outputs); a band far from 0 Hz is zoomed
   (:mod:`fbslab.modal.poles`);
4. automatic stabilisation picking (:mod:`fbslab.modal.picker`: stability, clustering with
   1 - MAC, evidence and significance tests, coincident clusters merged);
5. output-error refinement of the picked poles (:func:`fbslab.modal.lsfd.refine_poles`),
   which removes the low bias of the LSCF damping under noise, with the residual terms (mass
   line, stiffness polynomial, the residual poles, and the pseudo-poles of each band edge);
   the pseudo-poles of an edge that fail :func:`fbslab.modal.lsfd.pseudo_pole_test` (Akaike
   criterion: they cost more variance than the bias they remove) are left out and the poles
   refined again; where a pole lies within their reach (a broad mode next to the edge, which
   they can take over) the models with and without them are compared each at its own
   optimum (:func:`fbslab.modal.lsfd.pseudo_pole_test_at_optima`);
6. residues, lower residual and upper residuals at the refined poles from our own joint LSFD
   (:func:`fbslab.modal.lsfd.lsfd`); with ``SDYPY_LSFD_CHECK`` cross-checked by sdypy-EMA's
   ``get_constants`` on the data less the residual-pole and higher upper-residual terms
   (by the projection theorem the same least-squares solution; ``info.lsfd_sdypy_vs_own``);
7. the picked poles that refinement could not settle become residual poles, the ones
   without evidence at the refined poles are dropped (:mod:`fbslab.modal.evidence`), ``n_modes``
   keeps the N with the most evidence; a pole whose residue matrix has a second rank-1 part
   with evidence is a repeated root, reported as two modes (:func:`multiplicity`); bands
   where the misfit stays far above the noise are warned about (:func:`unresolved_bands`);
8. mode shapes scaled from the driving points (:func:`fbslab.modal.model.scale_shapes`).

Rigid-body modes: a free rigid-body mode is a double pole at 0 Hz: it cannot be fitted as a
pole (LSCF returns meaningless poles near 0 Hz and LSFD's simple-pole terms cannot represent
``-phi phi^T / omega^2``). It is carried exactly by the lower residual ``-LR/omega^2``: the band
must start above 0 Hz (a 0 Hz line is dropped from the fit), and ``lower_residual=True``
(default). With no elastic mode below the band, ``LR`` is the rigid-body term
``sum_rb phi_rb phi_rb^T`` itself.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from .._records import Record
from .._validate import check_band as _band
from ..errors import FitError, IllConditionedWarning, ValidationError
from ..frf import FRF
from .arc import ArcPoles, arc_poles
from .evidence import EVIDENCE_ALPHA, drop_unevident, evidence, evidence_threshold
from .lsfd import (
    design_scope,
    drop_insignificant,
    ema_constants,
    lsfd,
    pseudo_pole_test,
    pseudo_pole_test_at_optima,
    pseudo_poles,
    pseudo_poles_can_absorb,
    refine_poles,
    significance,
    synthesise,
)
from .model import ModalModel, scale_shapes
from .picker import PickerOptions, insignificant_reason, pick_poles
from .plscf import plscf_poles
from .poles import LSCFPoles, check_grid, lscf_poles
from .uncertainty import pole_uncertainty

__all__ = ["fit", "FitInfo", "fit_each_reference", "band_lines", "DEFAULT_MAX_ORDER", "DEFAULT_UPPER_ORDER"]

@dataclass
class FitInfo(Record):
    """Diagnostics of one modal fit (``ModalModel.info``); :meth:`to_dict` for JSON.

    Attributes
    ----------
    estimator : str
        Pole estimator that ran: pLSCF (poly-reference), the bilinear pLSCF, or the
        single-reference LSCF (fbslab's all-orders computation or sdypy-EMA's own).
    max_order, min_orders : int
        Highest model order of the stabilisation, and the orders a cluster had to populate.
    max_order_auto : dict or None
        How the automatic order was chosen (``cap``: its upper limit), None when given.
    n_lines : int
        Frequency lines fitted. ``lscf_band_hz``: [f0, f1] of the pole estimator's lines.
    zero_hz_line_dropped : bool
    lower_residual, upper_residual : bool
        Residual terms in the model; ``upper_order`` the upper one's order (or None).
    n_discarded_poles : int
        Poles of the stabilisation diagram outside every cluster.
    rejected : list
        Clusters rejected by the picker, with their reasons.
    lscf_poles : list of [re, im]
        Estimator poles (rad/s) of the reported modes, before refinement.
    refinement : dict or None
        The pole refinement's report (evaluations, status, poles reverted or at a bound,
        ``joint_after_split`` when split roots were refined again with all poles).
    pseudo_pole_test, ghosts_next_to_modes_dropped_hz, merged_roots_split_hz
        What the edge pseudo-pole test kept, the ghosts left out, the repeated-root
        candidates split into two modes (Hz); None when not applicable.
    evidence, significance, significance_with_pseudo_poles, multiplicity : list
        Per mode: RSS drop in noise variances, significance (without and with the edge
        pseudo-poles), multiplicity (1, or 2 for a repeated root).
    evidence_threshold : float or None
    residual_poles_lscf_hz, residual_pole_list, n_residual_poles
        The residual poles (Hz; each with its reason) kept in the model, not modes.
    lsfd_condition, lsfd_condition_with_residual_poles : float
        Condition numbers of the final LSFD basis. ``lsfd_sdypy_vs_own``: agreement of
        sdypy-EMA's LSFD with fbslab's (relative), or None when not run (``SDYPY_LSFD_CHECK``).
    relative_rms_misfit, relative_rms_misfit_max : float
        Misfit of the regenerated FRFs (relative to each FRF's RMS): overall and worst FRF.
    noise_rms : list of float
        Estimated noise RMS per FRF column; ``noise_relative_rms`` overall (relative), and
        ``misfit_to_noise`` their ratio (1 when the model explains the data to the noise).
    unresolved : list of dict
        Bands where the misfit stays far above the noise (band, modes, suspected
        multiplicity, note).
    retry : dict or None
        The automatic order's retry of a fit that left bands unresolved (both orders,
        misfits, unresolved counts, the order kept); None when there was none.
    """

    estimator: str = ""
    max_order: int = 0
    max_order_auto: dict[str, Any] | None = None
    min_orders: int = 0
    n_lines: int = 0
    lscf_band_hz: list[float] = field(default_factory=list)
    zero_hz_line_dropped: bool = False
    lower_residual: bool = False
    upper_residual: bool = False
    upper_order: int | None = None
    n_discarded_poles: int = 0
    rejected: list[Any] = field(default_factory=list)
    lscf_poles: list[list[float]] = field(default_factory=list)
    refinement: dict[str, Any] | None = None
    pseudo_pole_test: dict[str, Any] | None = None
    ghosts_next_to_modes_dropped_hz: list[float] | None = None
    merged_roots_split_hz: list[float] | None = None
    evidence: list[float] = field(default_factory=list)
    evidence_threshold: float | None = None
    significance: list[float] = field(default_factory=list)
    significance_with_pseudo_poles: list[float] = field(default_factory=list)
    multiplicity: list[int] = field(default_factory=list)
    residual_poles_lscf_hz: list[float] = field(default_factory=list)
    residual_pole_list: list[dict[str, Any]] = field(default_factory=list)
    n_residual_poles: int = 0
    lsfd_condition: float | None = None
    lsfd_condition_with_residual_poles: float | None = None
    lsfd_sdypy_vs_own: float | None = None
    relative_rms_misfit: float = float("nan")
    relative_rms_misfit_max: float = float("nan")
    noise_rms: list[float] = field(default_factory=list)
    noise_relative_rms: float = float("nan")
    misfit_to_noise: float = float("nan")
    unresolved: list[dict[str, Any]] = field(default_factory=list)
    retry: dict[str, Any] | None = None


#: Highest LSCF model order (pole pairs) when none is given (capped by the lines in the band).
DEFAULT_MAX_ORDER = 30
#: Default polynomial order of the upper residual (constant + s + s^2 + s^3).
DEFAULT_UPPER_ORDER = 3
#: Lines needed per model order: the LSCF normal equations of order n hold 2n + 1 unknowns
#: per (real, imaginary) part; four lines per pole pair keeps them well over-determined.
LINES_PER_ORDER = 4
MIN_ORDER = 4
#: Automatic order: orders per CMIF peak, margin, and cap (see :func:`auto_max_order`).
ORDERS_PER_PEAK = 3
ORDER_MARGIN = 8
MAX_AUTO_ORDER = 80
#: Margin of data (fraction of the band width) given to the LSCF on each side of the band.
LSCF_MARGIN = 0.05
#: Cross-check the residues of every fit by sdypy-EMA's ``get_constants`` (LSFD) and store the
#: relative difference in ``info.lsfd_sdypy_vs_own`` (off: a second LSFD of the whole band,
#: 2 s on 60 x 3 x 8000 lines; tests/test_modal.py runs it).
SDYPY_LSFD_CHECK = False


def band_lines(freq: np.ndarray, band: tuple[float, float] | None) -> np.ndarray:
    """Boolean mask of the lines used by a fit: inside ``band`` (Hz) and above 0 Hz.

    A band reaching beyond the data is clipped to it (``ModalModel.band`` is the band actually
    fitted); :class:`ValidationError` when the band is empty, inverted, or does not overlap the
    data at all.
    """
    b = _band(band)
    f0, f1 = float(freq[0]), float(freq[-1])
    if b is None:
        lo, hi = f0, f1
    else:
        lo, hi = b
        if hi < f0 or lo > f1:
            raise ValidationError(
                f"band {lo:g}:{hi:g} Hz lies outside the data ({f0:g}-{f1:g} Hz)"
            )
    return (freq >= lo) & (freq <= hi) & (freq > 0)


def prominent_peaks(x: np.ndarray, prominence: float) -> np.ndarray:
    """Indices of the peaks of ``x`` with at least ``prominence``, vectorised.

    The same peaks as ``scipy.signal.find_peaks(x, prominence=prominence)[0]`` (local maxima,
    a plateau's middle sample, never the first or last sample; prominence ``x[p] - max(left
    base, right base)``, a base being the minimum of ``x`` between the peak and the nearest
    strictly higher sample on that side, or the end: Matlab's and scipy's definition) without
    importing ``scipy.signal`` (0.5 s, a fit's first call). The nearest higher sample is found
    by binary lifting on a sparse table of block maxima and the bases from a sparse table of
    block minima (Bender & Farach-Colton, "The LCA problem revisited", LATIN 2000): O(n log n)
    array work, no loop over samples or peaks.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Real, finite.
    prominence : float

    Returns
    -------
    ndarray of int
    """
    x = np.asarray(x, float)
    n = x.size
    if n < 3:
        return np.zeros(0, int)
    # runs of equal samples; a run higher than both neighbouring runs, not the first or last
    start = np.flatnonzero(np.concatenate([[True], x[1:] != x[:-1]]))
    end = np.append(start[1:] - 1, n - 1)
    v = x[start]
    j = np.arange(1, v.size - 1)
    j = j[(v[j - 1] < v[j]) & (v[j + 1] < v[j])]
    peaks = (start[j] + end[j]) // 2
    if peaks.size == 0:
        return peaks
    mx, mn = [x], [x]  # sparse tables: max / min of x[i : i + 2^k]
    while 2 ** len(mx) <= n:  # log2(n) levels, not samples
        h = 2 ** (len(mx) - 1)
        mx.append(np.maximum(mx[-1][:-h], mx[-1][h:]))
        mn.append(np.minimum(mn[-1][:-h], mn[-1][h:]))
    val = x[peaks]
    lo, hi = peaks.copy(), peaks.copy()  # widest [lo, hi] around each peak with x <= x[peak]
    for k in range(len(mx) - 1, -1, -1):  # levels, not samples
        w = 2 ** k
        c = lo - w
        ok = (c >= 0) & (mx[k][np.clip(c, 0, mx[k].size - 1)] <= val)
        lo = np.where(ok, c, lo)
        c = hi + 1
        ok = (c + w <= n) & (mx[k][np.clip(c, 0, mx[k].size - 1)] <= val)
        hi = np.where(ok, hi + w, hi)

    def range_min(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # min of x[a..b], a <= b
        k = np.floor(np.log2(b - a + 1)).astype(int)
        out = np.empty(a.size)
        for lev in np.unique(k):  # levels, not samples
            s = k == lev
            out[s] = np.minimum(mn[lev][a[s]], mn[lev][b[s] - 2 ** lev + 1])
        return out

    prom = val - np.maximum(range_min(lo, peaks), range_min(peaks, hi))
    return peaks[prom >= prominence]


def peak_count(H3: np.ndarray, prominence_db: float = 3.0) -> int:
    """Number of peaks of the complex mode indicator function (CMIF) over the band.

    CMIF: the largest singular value of the FRF matrix ``H(omega)`` (n_out x n_in) at each line
    (Shih, Tsuei, Allemang, Brown, "Complex mode indication function and its applications to
    spatial domain parameter estimation", MSSP 2, 1988), here of the column-scaled FRFs; its
    peaks with a prominence of ``prominence_db`` count the resonances that stand out (close
    modes may share a peak, so this is a lower bound on the number of modes).

    Parameters
    ----------
    H3 : ndarray, shape (n_freq, n_out, n_in)
    prominence_db : float

    Returns
    -------
    int
    """
    if min(H3.shape[1:]) == 1:  # one input (output): the singular value is the vector's norm
        s1 = np.linalg.norm(H3.reshape(H3.shape[0], -1), axis=1)
    else:
        s1 = np.linalg.svd(H3, compute_uv=False)[:, 0]  # batched over the lines
    s1 = 20 * np.log10(np.maximum(s1, 1e-300 + 1e-12 * s1.max()))
    return int(prominent_peaks(s1, prominence_db).size)


def auto_max_order(
    freq: np.ndarray, H3: np.ndarray, n_modes: int | None = None
) -> tuple[int, dict[str, Any]]:
    """Default highest LSCF order for a band: scaled with the number of resonances in it.

    ``max(DEFAULT_MAX_ORDER, ORDERS_PER_PEAK * n_peaks + ORDER_MARGIN, 2 n_modes + 10)``
    with ``n_peaks`` the CMIF peak count (:func:`peak_count`), capped at ``MAX_AUTO_ORDER``
    and by the lines (``LINES_PER_ORDER`` lines per order). The LSCF needs an order of about
    twice the number of modes before the poles of a band with many modes stabilise (13
    modes at 100-3500 Hz of the reducer assembly: order 24 for the close 650/683/720 Hz
    modes); three orders per peak leave as many orders again to see them stable.

    Returns
    -------
    max_order : int
    info : dict
        ``{"cmif_peaks": n_peaks, "cap": cap}``
    """
    n_f = freq.size
    n_peaks = peak_count(H3)
    cap = min(MAX_AUTO_ORDER, n_f // LINES_PER_ORDER - 1)
    want = max(DEFAULT_MAX_ORDER, ORDERS_PER_PEAK * n_peaks + ORDER_MARGIN,
               2 * int(n_modes or 0) + 10)
    return int(min(want, cap)), {"cmif_peaks": n_peaks, "cap": int(cap)}


def _picker_options(options: PickerOptions | None, kwargs: dict[str, Any]) -> PickerOptions:
    if options is not None and kwargs:
        raise ValidationError("give picker options either as options= or as keywords, not both")
    if options is not None:
        if not isinstance(options, PickerOptions):
            raise ValidationError(f"options: expected PickerOptions, got {options!r}")
        return options
    known = {f.name for f in fields(PickerOptions)}
    for k in kwargs:
        if k not in known:
            raise ValidationError(f"unknown fit option {k!r}; known: {', '.join(sorted(known))}")
    return PickerOptions(**kwargs)


def fit(
    frf: FRF,
    band: tuple[float, float] | None = None,
    n_modes: int | None = None,
    max_order: int | None = None,
    *,
    lower_residual: bool = True,
    upper_residual: bool = True,
    upper_order: int = DEFAULT_UPPER_ORDER,
    refine: bool = True,
    estimator: str = "auto",
    options: PickerOptions | None = None,
    **picker_options: Any,
) -> ModalModel:
    """Fit a modal model to a block of FRFs, with no human in the loop.

    Parameters
    ----------
    frf : FRF
        Measured FRFs, shape (n_freq, n_out, n_in), lines ``k * df`` (uniform). Receptance,
        mobility or accelerance (fitted as given: sdypy-EMA ``frf_form``).
    band : (fmin, fmax), optional
        Band in Hz (default: all lines). Lines at 0 Hz are never used.
    n_modes : int, optional
        Keep the N modes with the most evidence in the data (the others stay residual poles);
        :class:`FitError` if fewer are found.
    max_order : int, optional
        Highest LSCF order (pole pairs); default ``max(30, 2 n_modes + 10)``, capped at a
        quarter of the band lines.
    lower_residual, upper_residual : bool
        Fit ``-LR/omega^2`` (rigid-body modes, modes below the band) and the upper residual
        (modes above the band), each with the pseudo-poles of its edge when they pass
        :func:`fbslab.modal.lsfd.pseudo_pole_test` (``info.pseudo_pole_test``).
    upper_order : int
        Polynomial order in ``s = i omega`` of the upper residual: 0 is sdypy-EMA's constant;
        the default 3 (constant, s, s^2, s^3) also follows the damping and the curvature of the
        modes above the band (see :mod:`fbslab.modal.lsfd`).
    refine : bool
        Output-error refinement of the picked poles (recommended; removes the LSCF damping
        bias under noise, and brings noise-free poles to round-off).
    estimator : {"auto", "plscf", "lscf", "lscf-sdypy", "arc"}
        Pole estimator: the poly-reference LSCF (:mod:`fbslab.modal.plscf`, matrix
        denominator, participation vectors that separate close modes seen differently by the
        references), sdypy-EMA's single-reference LSCF (references stacked as outputs;
        ``"lscf"`` computes its poles for all orders from one factorisation,
        ``"lscf-sdypy"`` runs sdypy-EMA's ``get_poles`` itself: the same poles to round-off,
        :mod:`fbslab.modal.poles`), or the bilinear pLSCF of :mod:`fbslab.modal.arc` (not
        forced real at the band edge). ``"auto"``: pLSCF with two references or more, the
        LSCF with one.
    options : PickerOptions, optional
    **picker_options
        Fields of :class:`PickerOptions` (``tol_freq=``, ``min_mac=``, ...).

    Returns
    -------
    ModalModel
        With ``.stabilisation`` (the chart data, the rejected clusters) and ``.info``.

    Notes
    -----
    Rigid-body modes are handled by the lower residual, see the module docstring.

    Retry: with the automatic order (``max_order`` not given), a fit that leaves bands
    unresolved (:func:`unresolved_bands`: misfit far above the noise) is run again at a
    higher order (:func:`retry_order`; close modes the lower orders merge separate at higher
    ones); the better attempt is returned, and
    ``info.retry`` records both. The retry is kept when it leaves fewer bands unresolved
    and no higher misfit. Bands still unresolved are warned about, naming the band, the modes
    in it and the suspected multiplicity.
    """
    kwargs = dict(band=band, n_modes=n_modes, lower_residual=lower_residual,
                  upper_residual=upper_residual, upper_order=upper_order, refine=refine,
                  estimator=estimator, options=options, **picker_options)
    # each fit's stages share one factorisation per pole set (fbslab.modal.lsfd.design_scope)
    with warnings.catch_warnings(record=True) as w1, design_scope():
        warnings.simplefilter("always")
        mm = _fit_once(frf, max_order=max_order, **kwargs)
    chosen = w1
    first = mm.info
    if max_order is None and first.unresolved:
        order2 = retry_order(first)
        if order2 > first.max_order:
            try:
                with warnings.catch_warnings(record=True) as w2, design_scope():
                    warnings.simplefilter("always")
                    mm2 = _fit_once(frf, max_order=order2, **kwargs)
            except FitError:
                mm2 = None
            r2 = mm2.info.misfit_to_noise if mm2 is not None else math.inf
            # the retry is kept when it resolves bands (fewer left) without a higher misfit
            better = mm2 is not None and len(mm2.info.unresolved) < \
                len(first.unresolved) and r2 <= first.misfit_to_noise
            kept = order2 if better else first.max_order
            retry = {"orders": [int(first.max_order), int(order2)],
                     "misfit_to_noise": [float(first.misfit_to_noise),
                                         float(r2) if math.isfinite(r2) else None],
                     "unresolved_bands": [len(first.unresolved),
                                          len(mm2.info.unresolved) if mm2 is not None
                                          else None],
                     "kept_order": int(kept)}
            if kept == order2:
                mm, chosen = mm2, w2
                mm.info.max_order_auto = first.max_order_auto
            mm.info.retry = retry
            for u in mm.info.unresolved:
                u["note"] += f" (fits at orders {retry['orders'][0]} and {retry['orders'][1]})"
    for x in chosen:  # the warnings of the attempt returned, under the caller's filters
        msg = str(x.message)
        if issubclass(x.category, UserWarning) and msg.startswith("misfit ") and \
                mm.info.retry is not None:
            msg += f" (fits at orders {mm.info.retry['orders'][0]} and " \
                   f"{mm.info.retry['orders'][1]})"
        warnings.warn(msg, x.category, stacklevel=2)
    return mm


#: Orders added per suspected extra mode of the unresolved bands when a fit is retried.
RETRY_ORDERS_PER_MODE = 4


def retry_order(info: FitInfo) -> int:
    """Model order of the retry of a fit that left bands unresolved (see :func:`fit`).

    ``max(1.25 order, order + RETRY_ORDERS_PER_MODE * sum(multiplicity - modes found) +
    ORDER_MARGIN)``, within the automatic cap (``MAX_AUTO_ORDER`` and the lines of the
    band). Returns the same order when the cap leaves no room.
    """
    order = int(info.max_order)
    extra = sum(max(int(u["suspected_multiplicity"]) - len(u["modes_hz"]), 1)
                for u in info.unresolved)
    want = max(int(math.ceil(1.25 * order)), order + RETRY_ORDERS_PER_MODE * extra + ORDER_MARGIN)
    cap = (info.max_order_auto or {}).get("cap", order)
    return int(min(want, cap))


def _fit_once(
    frf: FRF,
    band: tuple[float, float] | None = None,
    n_modes: int | None = None,
    max_order: int | None = None,
    *,
    lower_residual: bool = True,
    upper_residual: bool = True,
    upper_order: int = DEFAULT_UPPER_ORDER,
    refine: bool = True,
    estimator: str = "auto",
    options: PickerOptions | None = None,
    **picker_options: Any,
) -> ModalModel:
    """One fit at one order (see :func:`fit`)."""
    if not isinstance(frf, FRF):
        raise ValidationError(f"fit: expected an FRF, got {type(frf).__name__}")
    if n_modes is not None and (isinstance(n_modes, bool) or not isinstance(n_modes, int | np.integer)
                                or n_modes < 1):
        raise ValidationError(f"n_modes: expected an integer >= 1, got {n_modes!r}")
    if isinstance(upper_order, bool) or not isinstance(upper_order, int | np.integer) \
            or not 0 <= upper_order <= 4:
        raise ValidationError(f"upper_order: expected an integer 0..4, got {upper_order!r}")
    n_upper = int(upper_order) + 1 if upper_residual else 0
    opt = _picker_options(options, picker_options)
    mask = band_lines(frf.freq, band)
    freq = frf.freq[mask]
    n_f = freq.size
    lo, hi = (float(freq[0]), float(freq[-1])) if n_f else (math.nan, math.nan)
    if max_order is None:
        need = LINES_PER_ORDER * (MIN_ORDER + 1)
    else:
        if isinstance(max_order, bool) or not isinstance(max_order, int | np.integer) or max_order < 1:
            raise ValidationError(f"max_order: expected an integer >= 1, got {max_order!r}")
        max_order = int(max_order)
        need = LINES_PER_ORDER * (max_order + 1)
    bdesc = "all lines" if band is None else f"band {band[0]:g}:{band[1]:g} Hz"
    if n_f < need or (max_order is not None and max_order < MIN_ORDER):
        raise FitError(f"{bdesc} holds {n_f} line(s) above 0 Hz; at least {need} are needed")
    df = check_grid(freq, bdesc)
    H = frf.data[mask]  # (n_f, n_out, n_in)
    n_out, n_in = len(frf.outputs), len(frf.inputs)
    H2d = H.reshape(n_f, n_out * n_in)
    rms = np.sqrt(np.mean(np.abs(H2d) ** 2, axis=0))
    if np.any(rms == 0):
        c = int(np.flatnonzero(rms == 0)[0])
        raise FitError(
            f"FRF ({frf.outputs[c // n_in]!r}, {frf.inputs[c % n_in]!r}) is identically zero "
            f"in {bdesc}"
        )
    Hw = H2d / rms
    omega = 2 * np.pi * freq
    auto_info = None
    if max_order is None:
        max_order, auto_info = auto_max_order(freq, Hw.reshape(n_f, n_out, n_in), n_modes)
    if n_modes is not None and n_modes > max_order:
        raise FitError(f"n_modes={n_modes} exceeds the model order {max_order}")
    # the pseudo-poles of each edge (kept only if they pass pseudo_pole_test, below)
    sides = {"lower": pseudo_poles(lo, hi, df, lower=lower_residual, upper=False),
             "upper": pseudo_poles(lo, hi, df, lower=False, upper=upper_residual)}
    fixed = np.concatenate([sides["lower"], sides["upper"]])

    # pole search (LSCF, significance test): the band and a margin of data beyond it
    lmask = lscf_lines(frf.freq, lo, hi)
    freq_l = frf.freq[lmask]
    omega_l = 2 * np.pi * freq_l
    Hl = frf.data[lmask].reshape(freq_l.size, -1) / rms
    sides_l = {"lower": pseudo_poles(float(freq_l[0]), float(freq_l[-1]), df,
                                     lower=lower_residual, upper=False),
               "upper": pseudo_poles(float(freq_l[0]), float(freq_l[-1]), df, lower=False,
                                     upper=upper_residual)}
    pseudo_l = np.concatenate([sides_l["lower"], sides_l["upper"]])
    lscf = pole_search(freq_l, frf.data[lmask], Hl, max_order, frf.quantity, estimator)
    stab = pick_poles(lscf, freq, Hw, frf.quantity, None, opt, lower_residual,
                      min(n_upper, 1), n_upper_significance=n_upper, search_freq=freq_l,
                      search_H=Hl, pseudo=pseudo_l)
    if not stab.picked:
        near = ", ".join(f"{c.frequency_hz:.6g} Hz ({c.reason})" for c in stab.clusters[:8])
        raise FitError(f"no stable mode found in {bdesc} up to order {max_order}"
                       + (f"; clusters: {near}" if near else ""))
    ids = list(stab.picked) + list(stab.residual)
    poles0 = np.array([stab.cluster_by_id(c).pole for c in ids])
    info = FitInfo(
        estimator=("sdypy-EMA LSCF (references stacked)" if estimator == "lscf-sdypy" else
                   "LSCF (sdypy-EMA's estimator, all orders from one factorisation; references "
                   "stacked)") if isinstance(lscf, LSCFPoles)
                  else "bilinear pLSCF, orthogonal bases (band edge)" if isinstance(lscf, ArcPoles)
                  else "pLSCF (poly-reference)",
        max_order=int(max_order),
        max_order_auto=auto_info,
        min_orders=int(stab.min_orders),
        n_lines=int(n_f),
        lscf_band_hz=[float(freq_l[0]), float(freq_l[-1])],
        zero_hz_line_dropped=bool(frf.freq[0] == 0 and (band is None or band[0] <= 0)),
        lower_residual=bool(lower_residual),
        upper_residual=bool(upper_residual),
        upper_order=int(upper_order) if upper_residual else None,
        n_discarded_poles=stab.n_discarded,
    )
    # the clusters found insignificant by the picker (ghost and noise poles) stay residual
    # poles, held at their LSCF values: refined, a ghost drifts to its bounds
    ghost = np.array([stab.cluster_by_id(c).reason.startswith("insignificant") for c in ids])
    pre_reasons: dict[int, str] = {}
    # a ghost within the half-power half-width of a mode only shares its data (nearly
    # collinear basis: large opposite residues, a spurious second rank in the mode's
    # residues): left out of the model
    if ghost.any() and (~ghost).any():
        pm = poles0[~ghost]
        d = np.abs(poles0[ghost][:, None] - pm[None, :]) < -pm.real[None, :]
        near = np.zeros(len(ids), bool)
        near[np.flatnonzero(ghost)[d.any(axis=1)]] = True
        if near.any():
            info.ghosts_next_to_modes_dropped_hz = [float(x) for x in
                                                       np.abs(poles0[near]) / (2 * np.pi)]
            for c in np.array(ids)[near]:
                pre_reasons[int(c)] = ("insignificant ghost within the half-power band of a "
                                       "mode: left out of the model")
            ids = [c for c, k in zip(ids, near) if not k]
            poles0, ghost = poles0[~near], ghost[~near]
    poles = poles0.copy()
    if refine:
        def run(pseudo):
            out = poles0.copy()
            out[~ghost], ri = refine_poles(poles0[~ghost], omega, H2d, 1.0 / rms, frf.quantity,
                                           lower_residual, n_upper, zeta_max=opt.zeta_max,
                                           fixed=np.concatenate([poles0[ghost], pseudo]))
            return out, ri

        poles, rinfo = run(fixed)
        if fixed.size:
            # the pseudo-poles of an edge that do not pay for their parameters (Akaike
            # criterion) are left out, and the poles refined again without them
            test = pseudo_pole_test(poles, omega, Hw, sides, frf.quantity, lower_residual,
                                    n_upper)
            info.pseudo_pole_test = test
            if not all(test[k]["keep"] for k in sides if sides[k].size):
                fixed = np.concatenate([np.zeros(0, complex)]
                                       + [sides[k] for k in sides if test[k]["keep"]])
                pseudo_l = np.concatenate([np.zeros(0, complex)]
                                          + [sides_l[k] for k in sides if test[k]["keep"]])
                poles, rinfo = run(fixed)
            # the test above is made at poles refined WITH the pseudo-poles: a broad mode next
            # to an edge is then partly absorbed by them, and they pass because the mode is
            # spoilt. Where they can absorb one (a pole within PSEUDO_CLEARANCE half-widths of
            # a pseudo-pole: fbslab.modal.lsfd.pseudo_poles_can_absorb), the two models are
            # compared each at its own optimum (one more refinement per such edge)
            kept = [k for k in sides if sides[k].size and test[k]["keep"]]
            for side in kept:
                if not pseudo_poles_can_absorb(sides[side], np.concatenate(
                        [poles0[~ghost], poles[~ghost]])):
                    continue
                rest = np.concatenate([np.zeros(0, complex)]
                                      + [sides[k] for k in kept if k != side])
                try:
                    poles_wo, rinfo_wo = run(rest)
                except (FitError, np.linalg.LinAlgError):  # keep the plain test's answer
                    continue
                fair = pseudo_pole_test_at_optima(
                    rinfo["cost_end"], rinfo_wo["cost_end"], Hw, poles.size + fixed.size,
                    int(np.sum(~ghost)), sides[side].size, lower_residual, n_upper)
                test[side].update(fair)
                if not fair["keep"]:
                    test[side]["keep"] = False
                    kept = [k for k in kept if k != side]
                    fixed = rest
                    pseudo_l = np.concatenate([np.zeros(0, complex)]
                                              + [sides_l[k] for k in kept])
                    poles, rinfo = poles_wo, rinfo_wo
        rinfo["reverted"] = [int(np.flatnonzero(~ghost)[k]) for k in rinfo["reverted"]]
        rinfo["at_bound"] = [int(np.flatnonzero(~ghost)[k]) for k in rinfo["at_bound"]]
        info.refinement = rinfo
        if rinfo["reverted"]:
            fk = ", ".join(f"{abs(poles[k]) / 2 / np.pi:.6g}" for k in rinfo["reverted"])
            warnings.warn(f"pole refinement stopped on its search bound for the pole(s) at {fk} "
                          "Hz: the LSCF start was far from the optimum; kept at the LSCF pole "
                          "as residual pole(s), not reported as modes",
                          UserWarning, stacklevel=2)
    if refine:
        # a pole that absorbed a second root of the same orders: one pole (a repeated root)
        # or two close modes? the two-pole model, refined, is kept when both poles are
        # evident in it (each explains the data beyond the other: fbslab.modal.evidence)
        ids, poles, poles0, ghost, stab, split = _split_merged(
            ids, poles, poles0, ghost, stab, omega, H2d, Hw, rms, frf.quantity,
            lower_residual, n_upper, fixed, opt, set(info.refinement["reverted"]))
        if split:
            info.merged_roots_split_hz = split
            # each split was refined with every other pole held: refine all of them together
            # once more, so that every pole is at the optimum of the final model (its
            # standard error, fbslab.modal.uncertainty, is first-order about that optimum)
            # (the poles already reverted stay held where they are: residual poles)
            free = ~ghost
            free[list(info.refinement["reverted"])] = False
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                poles[free], ri2 = refine_poles(
                    poles[free], omega, H2d, 1.0 / rms, frf.quantity, lower_residual,
                    n_upper, zeta_max=opt.zeta_max, fixed=np.concatenate([poles[~free],
                                                                          fixed]))
            back = np.flatnonzero(free)
            info.refinement["joint_after_split"] = {
                "nfev": ri2["nfev"], "status": ri2["status"],
                "reverted": [int(back[k]) for k in ri2["reverted"]]}
            info.refinement["reverted"] = sorted(
                set(info.refinement["reverted"]) | {int(back[k]) for k in ri2["reverted"]})
    # modes: the significant, evident poles in the band that the refinement settled; the
    # others (ghost poles, edge clusters of the LSCF margin, a pole refined across an edge, a
    # pole the refinement could not settle) are residual poles; poles with no evidence in the
    # data (noise poles) are dropped
    f_ref = np.abs(poles) / (2 * np.pi)
    in_band = (f_ref >= lo) & (f_ref <= hi)
    is_mode = in_band & ~ghost
    reasons: dict[int, str] = dict(pre_reasons)
    dropped = np.zeros(len(ids), bool)
    if refine:
        for k in info.refinement["reverted"]:
            if is_mode[k]:
                is_mode[k] = False
                reasons[ids[k]] = ("refinement could not settle it (stopped on its search "
                                   "bound): kept as a residual pole, not a mode")
    if refine and opt.min_significance is not None and is_mode.any():
        # significance again at the refined poles
        idx = np.flatnonzero(is_mode)
        pos = {ids[k]: a for a, k in enumerate(idx)}
        partners = [[pos[q] for q in stab.cluster_by_id(ids[k]).partners if q in pos]
                    for k in idx]
        kept, sig, sig_p = drop_insignificant(poles[is_mode], omega_l, Hl,
                                              opt.min_significance, frf.quantity,
                                              lower_residual, n_upper, pseudo_l,
                                              poles[~is_mode & ~ghost & ~in_band],
                                              partners=partners)
        is_mode[idx[~kept]] = False
        for k in np.flatnonzero(~kept):
            reasons[ids[idx[k]]] = insignificant_reason(float(sig[k]), float(sig_p[k]),
                                                        opt.min_significance,
                                                        " at the refined pole")
    evid = np.full(len(ids), np.nan)
    if opt.evidence_alpha is not None and is_mode.any():
        # evidence at the refined poles, in units of the noise (fbslab.modal.evidence)
        kept, ev, thr = drop_unevident(poles[is_mode], omega, Hw, frf.quantity,
                                       lower_residual, n_upper, poles[~is_mode],
                                       alpha=opt.evidence_alpha)
        idx = np.flatnonzero(is_mode)
        evid[idx] = ev
        is_mode[idx[~kept]] = False
        dropped[idx[~kept]] = True
        info.evidence_threshold = float(thr)
        for k in np.flatnonzero(~kept):
            reasons[ids[idx[k]]] = (f"no evidence in the data at the refined pole: {ev[k]:.3g}"
                                    f" < {thr:.3g} noise variances: a noise pole, dropped")
    if n_modes is not None:
        if int(is_mode.sum()) < n_modes:
            found = ", ".join(f"{x:.6g}" for x in np.sort(f_ref[is_mode])) or "none"
            raise FitError(f"only {int(is_mode.sum())} mode(s) found in {bdesc}, {n_modes} "
                           f"asked (found at {found} Hz)")
        # the N modes that explain most of the data (evidence; significance without it)
        score = evid.copy()
        if not np.isfinite(score[is_mode]).all():
            score = np.array([stab.cluster_by_id(c).significance for c in ids])
        idx = np.flatnonzero(is_mode)
        rank = idx[np.argsort(-np.nan_to_num(score[idx], nan=-np.inf))]
        for k in rank[n_modes:]:
            is_mode[k] = False
            reasons[ids[k]] = (f"beyond the {n_modes} modes that explain most of the data "
                               "(n_modes): kept as a residual pole")
    ev_by_id = {c: float(e) for c, e in zip(ids, evid) if np.isfinite(e)}
    keep_model = ~dropped
    ids = [c for c, k in zip(ids, keep_model) if k]
    poles, poles0, is_mode, ghost = (x[keep_model] for x in (poles, poles0, is_mode, ghost))
    evid = evid[keep_model]
    stab = _reclassify(stab, ids, is_mode, reasons, ev_by_id)
    if not is_mode.any():
        raise FitError(f"no stable mode left in {bdesc} after the pole refinement")
    info.lscf_poles = [[float(p.real), float(p.imag)] for p in poles0[is_mode]]
    edge = poles[~is_mode]
    poles = poles[is_mode]
    order = np.argsort(np.abs(poles))
    poles = poles[order]
    mode_ids = [c for k, c in enumerate(ids) if is_mode[k]]
    stab = replace(stab, picked=tuple(int(mode_ids[k]) for k in order))
    info.residual_poles_lscf_hz = [float(x) for x in np.abs(edge) / (2 * np.pi)]
    info.evidence = [float(x) for x in evid[is_mode][order]]
    info.residual_pole_list = [
        {"frequency_hz": float(abs(p) / (2 * np.pi)), "damping_ratio": float(-p.real / abs(p)),
         "reason": stab.cluster_by_id(c).reason}
        for p, c in zip(edge, [c for k, c in enumerate(ids) if not is_mode[k]])]
    fixed = np.concatenate([edge, fixed])
    info.n_residual_poles = int(fixed.size)
    info.rejected = stab.rejected
    rel = np.abs(np.diff(poles)) / np.abs(poles[1:])
    if np.any(rel < 1e-6):
        k = int(np.argmin(rel))
        raise FitError(f"two picked modes merged during refinement near "
                       f"{abs(poles[k]) / 2 / np.pi:.6g} Hz")

    # Residues: our own joint LSFD (modes, residual poles, LR, UR_k); with
    # SDYPY_LSFD_CHECK, cross-checked by sdypy-EMA's get_constants (modes, LR, constant UR)
    # on the data less the pseudo-pole terms and the higher upper-residual terms of the
    # joint LSFD: by the projection (Frisch-Waugh-Lovell) theorem its residues are those of
    # the joint least-squares solution.
    m = poles.size
    p_all = np.concatenate([poles, fixed])
    R_all, LR, UR, cond = lsfd(p_all, omega, H2d, frf.quantity, lower_residual, n_upper)
    cond_modes = lsfd_condition(poles, fixed, omega, frf.quantity, lower_residual, n_upper)
    info.lsfd_condition = cond_modes
    info.lsfd_condition_with_residual_poles = cond
    if cond_modes > 1e10:
        warnings.warn(f"LSFD design matrix is ill-conditioned (condition number "
                      f"{cond_modes:.3g}): residues may carry amplified noise",
                      IllConditionedWarning, stacklevel=2)
    if SDYPY_LSFD_CHECK:
        # the pseudo-pole terms and the UR_k s^k (k >= 1) terms of the joint LSFD are taken
        # off the data first: sdypy-EMA then sees the modes, LR and UR_0 only
        UR_extra = np.concatenate([np.zeros((H2d.shape[1], 1)), UR[:, 1:]], axis=1) \
            if n_upper > 1 else np.zeros((H2d.shape[1], 0))
        R_extra = np.concatenate([np.zeros_like(R_all[:, :m]), R_all[:, m:]], axis=1)
        extra = synthesise(p_all, R_extra, np.zeros_like(LR), UR_extra, omega, frf.quantity)
        R_ema, _, _ = ema_constants(freq, H2d - extra, poles, frf.quantity, lower_residual,
                                    n_upper > 0)
        scale = max(float(np.abs(R_all[:, :m]).max()), 1e-300)
        info.lsfd_sdypy_vs_own = float(np.abs(R_ema - R_all[:, :m]).max() / scale)
    fitted = synthesise(p_all, R_all, LR, UR, omega, frf.quantity)
    err = np.sqrt(np.mean(np.abs(fitted - H2d) ** 2, axis=0)) / rms
    info.relative_rms_misfit = float(np.sqrt(np.mean(err**2)))
    info.relative_rms_misfit_max = float(err.max())
    # (with the pseudo-poles first: the model of the LSFD above, its factor shared, and the
    # one without them derived from it: fbslab.modal.lsfd._factor)
    s_p = significance(np.concatenate([poles, edge]), omega, Hw, frf.quantity, lower_residual,
                       n_upper, fixed[edge.size:])[:m]
    s_n = significance(np.concatenate([poles, edge]), omega, Hw, frf.quantity, lower_residual,
                       n_upper)[:m]
    info.significance = [float(x) for x in s_n]
    info.significance_with_pseudo_poles = [float(x) for x in s_p]
    residues = R_all[:, :m].reshape(n_out, n_in, m)
    # repeated roots: a pole whose residue matrix has a second rank-1 part with evidence
    # (noise variance: the larger of the robust estimate and the misfit, so that a poor fit
    # does not pass its model error off as a second shape)
    _, sigma2 = evidence(poles, omega, Hw, frf.quantity, lower_residual, n_upper, fixed)
    # candidates: the poles that absorbed a coincident cluster (the pLSCF saw two poles there)
    cand = np.array([stab.cluster_by_id(c).coincident > 0 for c in stab.picked], bool)
    mult = multiplicity(poles, residues, omega, rms.reshape(n_out, n_in),
                        np.maximum(sigma2, err**2), frf.quantity, cand)
    info.multiplicity = [int(x) for x in mult]
    info.noise_rms = [float(x) for x in np.sqrt(sigma2) * rms]
    noise_rel = float(np.sqrt(np.mean(sigma2)))
    info.noise_relative_rms = noise_rel
    info.misfit_to_noise = float(info.relative_rms_misfit / max(noise_rel, 1e-300))
    # (noise floor 1e-3 of each FRF's RMS: noise-free data, e.g. a coupled prediction, are
    # fitted to the model's accuracy, not to a noise level)
    info.unresolved = unresolved_bands(freq, (fitted - H2d) / rms,
                                          np.maximum(sigma2, UNRESOLVED_FLOOR**2), poles)
    for u in info.unresolved:
        warnings.warn(f"misfit {u['misfit_to_noise']:.3g}x the estimated noise in "
                      f"{u['band_hz'][0]:.6g}-{u['band_hz'][1]:.6g} Hz: {u['note']}",
                      UserWarning, stacklevel=2)
    if np.any(mult > 1):
        poles, residues, rep = split_repeated(poles, residues, mult)
        stab = replace(stab, picked=tuple(stab.picked[k] for k in rep))
        for key in ("significance", "significance_with_pseudo_poles", "evidence", "lscf_poles"):
            if len(getattr(info, key)) == mult.size:
                setattr(info, key, [getattr(info, key)[k] for k in rep])
    scaled = scale_shapes(residues, frf.outputs, frf.inputs)
    dofs, shapes = scaled if scaled is not None else ((), None)
    # standard errors of the poles (fbslab.modal.uncertainty; on the final LSFD's factor)
    pole_cov = pole_uncertainty(poles, fixed, omega, H2d, 1.0 / rms, frf.quantity,
                                lower_residual, n_upper).covariance if refine else None
    return ModalModel(
        poles=poles, residues=residues, lower_residual=LR.reshape(n_out, n_in),
        upper_residual=UR.reshape(n_out, n_in, n_upper), outputs=frf.outputs, inputs=frf.inputs,
        band=(lo, hi), quantity=frf.quantity, dofs=dofs, shapes=shapes, stabilisation=stab,
        info=info, residual_poles=fixed,
        residual_residues=R_all[:, m:].reshape(n_out, n_in, fixed.size),
        pole_covariance=pole_cov,
    )


ESTIMATORS = ("auto", "plscf", "lscf", "lscf-sdypy", "arc")


def _split_merged(ids, poles, poles0, ghost, stab, omega, H2d, Hw, rms, quantity, lower,
                  n_upper, fixed, opt, reverted):
    """Test each pole that absorbed a second root of the same model orders (a repeated-root
    candidate of the picker, :func:`fbslab.modal.picker.coincident`) against two poles.

    The two roots (this pole refined, the absorbed cluster's LSCF pole) are refined together,
    every other pole held; the two-pole model replaces the one-pole one when neither ended on
    a search bound, they stay apart, and each has evidence in it (its RSS drop, in noise
    variances, beyond the evidence threshold: :mod:`fbslab.modal.evidence`; the one-pole
    model with a free, rank-2 residue matrix is the null hypothesis). A true repeated root
    fails: its two poles are collinear and neither explains anything beyond the other.

    Returns the updated ``ids, poles, poles0, ghost, stab`` and the frequencies (Hz) of the
    poles split.
    """
    split: list[float] = []
    for k in range(len(ids)):  # picked clusters (few), not lines
        cl = stab.cluster_by_id(ids[k])
        if ghost[k] or not cl.merged or k in reverted:
            continue
        other = stab.cluster_by_id(cl.merged[0])
        held = np.concatenate([np.delete(poles, k), fixed])
        start = np.array([poles[k], other.pole])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                # stop_at_bound: a pole on its bound rejects the split below, whatever the
                # further passes would do to the other pole
                p2, ri = refine_poles(start, omega, H2d, 1.0 / rms, quantity, lower, n_upper,
                                      zeta_max=opt.zeta_max, fixed=held, stop_at_bound=True)
            except (FitError, np.linalg.LinAlgError):
                continue
        if ri["reverted"] or ri["at_bound"] or abs(p2[0] - p2[1]) < 1e-6 * abs(p2[0]):
            continue
        ev, _ = evidence(p2, omega, Hw, quantity, lower, n_upper, held)
        if ev.min() < evidence_threshold(omega.size, Hw.shape[1], opt.evidence_alpha
                                         or EVIDENCE_ALPHA):
            continue
        poles = np.concatenate([poles, p2[1:]])
        poles[k] = p2[0]
        poles0 = np.concatenate([poles0, [other.pole]])
        ghost = np.concatenate([ghost, [False]])
        ids = list(ids) + [int(other.id)]
        stab = replace(stab, clusters=tuple(
            replace(c, coincident=0, merged=()) if c.id == cl.id else c
            for c in stab.clusters))
        split.append(float(abs(p2[0]) / (2 * np.pi)))
    return ids, poles, poles0, ghost, stab, split
#: A second singular value of a pole's residue matrix above this fraction of the first, and
#: with evidence in the data, makes the pole a repeated root (two modes).
REPEATED_RATIO = 0.05


def multiplicity(poles: np.ndarray, residues: np.ndarray, omega: np.ndarray, rms: np.ndarray,
                 sigma2: np.ndarray, quantity: str,
                 candidates: np.ndarray | None = None) -> np.ndarray:
    """Multiplicity (1 or 2) of each pole from the rank of its residue matrix.

    A simple mode has a rank-1 residue matrix ``psi l^T`` (n_out x n_in); a repeated root
    with two independent shapes seen by the references has rank 2. The second rank-1 part
    ``s_2 u_2 v_2^T`` of the SVD counts when ``s_2 / s_1 > REPEATED_RATIO`` and its
    contribution to the data, in units of each column's noise variance, exceeds the evidence
    threshold (:mod:`fbslab.modal.evidence`).

    Parameters
    ----------
    poles : ndarray, shape (m,)
    residues : ndarray, shape (n_out, n_in, m)
    omega : ndarray, shape (n_f,)
    rms : ndarray, shape (n_out, n_in)
        Column scales of the data the noise variances refer to.
    sigma2 : ndarray, shape (n_out n_in,)
        Noise variances of the scaled columns.
    candidates : ndarray of bool, shape (m,), optional
        Poles that may be repeated: those where the estimator found two coincident poles
        (orthogonal participation vectors at one frequency); default all.

    Returns
    -------
    ndarray of int, shape (m,)
    """
    n_out, n_in, m = residues.shape
    out = np.ones(m, int)
    if min(n_out, n_in) < 2:
        return out
    thr = evidence_threshold(omega.size, n_out * n_in)
    U, sv, Vh = np.linalg.svd(residues.transpose(2, 0, 1), full_matrices=False)
    ok = sv[:, 1] > REPEATED_RATIO * sv[:, 0]
    if candidates is not None:
        ok &= candidates
    for r in np.flatnonzero(ok):  # candidate poles only
        R2 = sv[r, 1] * np.outer(U[r, :, 1], Vh[r, 1, :]).reshape(-1, 1)
        H2 = synthesise(poles[r:r + 1], R2, np.zeros(R2.shape[0]), np.zeros((R2.shape[0], 0)),
                        omega, quantity) / rms.reshape(1, -1)
        if float(np.sum(np.sum(np.abs(H2) ** 2, axis=0) / sigma2)) > thr:
            out[r] = 2
    return out


#: Local misfit above this multiple of the noise (RMS over a window) marks a band unresolved.
UNRESOLVED_FACTOR = 3.0
#: Relative misfit (of each FRF's RMS) below which no band is reported unresolved.
UNRESOLVED_FLOOR = 1e-3


def unresolved_bands(freq: np.ndarray, E: np.ndarray, sigma2: np.ndarray,
                     poles: np.ndarray) -> list[dict[str, Any]]:
    """Bands where the model misfit stays far above the estimated noise.

    The misfit of each line (RMS over the columns of the residual ``E``, in units of each
    column's noise) is smoothed over a window of 1 % of the band's centre frequency (at
    least 5 lines); runs above ``UNRESOLVED_FACTOR`` are reported with the modes inside them:
    an unresolved close pair or a repeated root (suspected multiplicity: the modes found
    there plus one), or a mode missed.

    Returns
    -------
    list of dict
        ``{"band_hz": [f0, f1], "misfit_to_noise": peak, "modes_hz": [...],
        "suspected_multiplicity": k, "note": text}``
    """
    from scipy.ndimage import uniform_filter1d

    r = np.sqrt(np.mean(np.abs(E) ** 2 / sigma2[None, :], axis=1))
    df = float(freq[1] - freq[0]) if freq.size > 1 else 1.0
    win = max(5, int(round(0.01 * float(np.median(freq)) / df)))
    rs = np.sqrt(uniform_filter1d(r**2, win, mode="nearest"))
    bad = rs > UNRESOLVED_FACTOR
    out: list[dict[str, Any]] = []
    if not bad.any():
        return out
    edges = np.flatnonzero(np.diff(np.concatenate([[0], bad.astype(int), [0]])))
    fmodes = np.abs(poles) / (2 * np.pi)
    for a, b in zip(edges[::2], edges[1::2]):  # runs of lines (few)
        f0, f1 = float(freq[a]), float(freq[b - 1])
        inside = fmodes[(fmodes >= f0 * 0.99) & (fmodes <= f1 * 1.01)]
        k = int(inside.size) + 1
        note = (f"{inside.size} mode(s) found there ({', '.join(f'{x:.6g}' for x in inside)} Hz)"
                if inside.size else "no mode found there") + \
               f": suspected unresolved close or repeated modes (multiplicity >= {k}) or a " \
               "missed mode; more references that see them differently may separate them"
        out.append({"band_hz": [f0, f1], "misfit_to_noise": float(rs[a:b].max()),
                    "modes_hz": [float(x) for x in inside], "suspected_multiplicity": k,
                    "note": note})
    return out


def split_repeated(poles: np.ndarray, residues: np.ndarray, mult: np.ndarray):
    """Each pole of multiplicity 2 as two modes with the two rank-1 parts of its residues.

    Returns the poles (m'), the residues (n_out, n_in, m') and the index of each new mode's
    original pole (m'); the residues of each original pole add up unchanged.
    """
    new_p, new_r, rep = [], [], []
    for r in range(poles.size):  # modes (not lines)
        if mult[r] == 1:
            new_p.append(poles[r])
            new_r.append(residues[:, :, r])
            rep.append(r)
            continue
        U, sv, Vh = np.linalg.svd(residues[:, :, r], full_matrices=False)
        rest = residues[:, :, r] - sv[0] * np.outer(U[:, 0], Vh[0])
        new_p += [poles[r], poles[r]]
        new_r += [sv[0] * np.outer(U[:, 0], Vh[0]), rest]
        rep += [r, r]
    return np.array(new_p), np.stack(new_r, axis=2), rep


def pole_search(freq: np.ndarray, H3: np.ndarray, Hw: np.ndarray, max_order: int,
                quantity: str, estimator: str = "auto"):
    """Poles over model orders from the chosen estimator (see :func:`fit`).

    Parameters
    ----------
    freq : ndarray, shape (n_f,)
    H3 : ndarray, shape (n_f, n_out, n_in)
        Unscaled FRFs (the pLSCF scales rows and columns itself).
    Hw : ndarray, shape (n_f, n_out n_in)
        FRF columns scaled to unit RMS (the single-reference LSCF).
    max_order : int
        Highest order: pole pairs of the LSCF, matrix-polynomial order of the pLSCF.

    Returns
    -------
    LSCFPoles, PLSCFPoles or ArcPoles
    """
    if estimator not in ESTIMATORS:
        raise ValidationError(f"estimator: expected one of {', '.join(ESTIMATORS)}, "
                              f"got {estimator!r}")
    n_in = H3.shape[2]
    if estimator in ("lscf", "lscf-sdypy") or (estimator == "auto" and n_in == 1):
        return lscf_poles(freq, Hw, max_order, quantity,
                          engine="sdypy" if estimator == "lscf-sdypy" else "fbslab")
    # D_o H D_i is a right fraction with the same poles (see fbslab.modal.plscf)
    d_o = np.sqrt(np.mean(np.abs(H3) ** 2, axis=(0, 2)))
    Hs = H3 / np.where(d_o > 0, d_o, 1.0)[None, :, None]
    d_i = np.sqrt(np.mean(np.abs(Hs) ** 2, axis=(0, 1)))
    Hs = Hs / np.where(d_i > 0, d_i, 1.0)[None, None, :]
    # matrix orders 1..max_order: n_i roots per order, at least as many as the stacked LSCF
    # (on the reducer subsystems the pLSCF poles of order n are as converged as the LSCF
    # poles of n pairs, not of 2 n / n_i pairs)
    if estimator == "arc":
        return arc_poles(freq, Hs, max_order)
    # (the z-domain model is real at z = -1, just above the last line: a heavily damped mode
    # near the upper edge gets an unstable edge pole there; the bilinear-map estimator is not
    # forced real at the edge. "auto" does not switch to it: an unstable pLSCF pole at the
    # last line is not specific, it is there in most lightly damped fits too)
    return plscf_poles(freq, Hs, max_order)


def _reclassify(stab, ids, is_mode, reasons: dict[int, str], evidence: dict[int, float]):
    """The stabilisation result after the refinement: ``picked`` (modes) and ``residual``
    from ``is_mode`` (over ``ids``); ``reasons`` ({cluster id: text}) says why a cluster is
    not a mode (a cluster without one that is not a mode was refined across the band edge)."""
    modes = {c for c, k in zip(ids, is_mode) if k}
    clusters = []
    for c in stab.clusters:
        if c.id in evidence:
            c = replace(c, evidence=evidence[c.id])
        if c.id in reasons:
            c = replace(c, accepted=False, reason=reasons[c.id])
        elif c.id in modes and not c.accepted:
            c = replace(c, accepted=True, reason="")
        elif c.id in ids and c.id not in modes and c.accepted:
            c = replace(c, accepted=False, reason="refined across the band edge: kept as a "
                                                  "residual pole")
        clusters.append(c)
    return replace(stab, clusters=tuple(clusters),
                   picked=tuple(c for c in ids if c in modes),
                   residual=tuple(c for c in ids if c not in modes))


def lscf_lines(freq: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Lines of the LSCF pole search: the band ``[lo, hi]`` plus a margin of data each side.

    The z-domain LSCF model is poor within a few lines of the ends of its data (its
    real-coefficient polynomial mirrors the data there): a mode just inside an edge of the band
    is missed (the 2992 Hz mode of the reducer assembly in a band ending at 3000 Hz), and a mode
    just outside it, whose skirt is in the band, is not seen. Where the FRF has lines beyond the
    band, ``LSCF_MARGIN`` of the band width of them are given to the LSCF (only for the pole
    search: the refinement and the residues use the band alone); poles found in the margin
    are residual poles, not modes. The margin must keep the lines uniform.
    """
    width = hi - lo
    lmask = (freq >= lo - LSCF_MARGIN * width) & (freq <= hi + LSCF_MARGIN * width) & (freq > 0)
    try:
        check_grid(freq[lmask])
    except FitError:
        return (freq >= lo) & (freq <= hi) & (freq > 0)
    return lmask


def lsfd_condition(poles, fixed, omega, quantity, lower, n_upper) -> float:
    """Condition number of the modal part of the LSFD design matrix.

    The residual terms (mass line, stiffness polynomial, pseudo-poles) are projected out first:
    they are deliberately redundant with one another (a fixed rational basis), which inflates
    the condition number of the whole matrix without harming the residues of the modes.

    From the triangular factor of the whole column-scaled design, shared with the final LSFD
    (:func:`fbslab.modal.lsfd._design`: ``P / sc = Q R``): with the residual columns first,
    ``R Pi = Q' R'`` (a QR of the small p x p matrix), the modal columns less their
    projection on the residual ones are ``Q Q'_m R'_mm``, so the condition number is that of
    ``R'_mm``: no SVD of the lines x basis matrix. When the residual block is so redundant
    (``cond(R'_rr) > RESIDUAL_COND_MAX``) that its span is not resolved to round-off, the
    SVD of the residual columns with a rank cut decides, as before
    (:func:`_lsfd_condition_svd`).
    """
    from .lsfd import _design, _factor_r

    m, M = poles.size, poles.size + fixed.size
    R = _factor_r(_design(np.concatenate([poles, fixed]), omega, quantity, lower, n_upper))
    mod = np.concatenate([np.arange(m), M + np.arange(m)])
    res = np.setdiff1d(np.arange(R.shape[1]), mod)
    R2 = np.linalg.qr(R[:, np.concatenate([res, mod])], mode="r")
    ok = True
    if res.size:
        sr = np.linalg.svd(R2[:res.size, :res.size], compute_uv=False)
        ok = bool(sr[-1] > 0 and sr[0] / sr[-1] <= RESIDUAL_COND_MAX)
    if ok:
        sv = np.linalg.svd(R2[res.size:, res.size:], compute_uv=False)
        return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return _lsfd_condition_svd(poles, fixed, omega, quantity, lower, n_upper)


#: Largest condition number of the (column-scaled) residual-term block for which
#: :func:`lsfd_condition` projects through the QR factor (the SVD's rank cut, 1e-12, is
#: then far: nothing would be cut).
RESIDUAL_COND_MAX = 1e10


def _lsfd_condition_svd(poles, fixed, omega, quantity, lower, n_upper) -> float:
    """:func:`lsfd_condition` by SVDs of the lines x basis matrices (the reference)."""
    from .lsfd import basis

    Gm = basis(poles, omega, quantity, False, 0)
    Gr = basis(fixed, omega, quantity, lower, n_upper)
    P = np.concatenate([Gm.real, Gm.imag], axis=0)
    P = P / np.linalg.norm(P, axis=0)
    if Gr.shape[1]:
        Pr = np.concatenate([Gr.real, Gr.imag], axis=0)
        U, sv, _ = np.linalg.svd(Pr / np.linalg.norm(Pr, axis=0), full_matrices=False)
        U = U[:, sv > 1e-12 * sv[0]]
        P = P - U @ (U.T @ P)
    sv = np.linalg.svd(P, compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def fit_each_reference(frf: FRF, **kwargs: Any) -> dict[str, ModalModel]:
    """Fit every excitation column on its own (poles may differ between references).

    Returns ``{input label: ModalModel}``; ``kwargs`` as for :func:`fit`.
    """
    if not isinstance(frf, FRF):
        raise ValidationError(f"fit: expected an FRF, got {type(frf).__name__}")
    return {lab: fit(frf.select(inputs=[lab]), **kwargs) for lab in frf.inputs}
