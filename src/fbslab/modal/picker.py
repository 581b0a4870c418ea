"""Automatic, stabilisation-based pole picking (no human in the loop, nothing picked silently).

Classic stabilisation-diagram logic (Peeters, Van der Auweraer, Guillaume, Leuridan, "The
PolyMAX frequency-domain method: a new standard for modal parameter estimation?", Shock and
Vibration 11, 2004, section 3; Reynders, Houbrechts, De Roeck, "Fully automated (operational)
modal analysis", MSSP 29, 2012, for the clustering stage), made automatic:

1. *Candidates*: LSCF poles of every order with ``fmin <= f <= fmax`` and ``0 < zeta <
   zeta_max``; the others are counted as discarded.
2. *Stability* between successive orders: each candidate of order n is matched with the
   nearest candidate of order n - 1 (in frequency, and in participation vector with the
   pLSCF); it is frequency-stable when ``|df|/f < tol_freq``, damping-stable when
   ``|dzeta|/zeta < tol_damping`` and shape-stable when the MAC of the two vectors exceeds
   ``min_mac``: the pLSCF participation vectors with two references or more, otherwise the
   LSFD residue vectors (one LSFD per order, columns scaled to unit RMS). Status codes:
   0 new/unstable, 1 frequency, 2 frequency + damping, 3 frequency + shape, 4 all three.
3. *Clustering* (Reynders, Houbrechts, De Roeck 2012): average-linkage hierarchical
   clustering of the stable candidates on the distance ``hypot(dln f / cluster_freq,
   dln zeta / cluster_damping) + (1 - MAC) / MAC_SCALE``, cut at 1; a cluster holding two
   poles of one order over several orders is split (close modes the cut merged).
4. *Physical modes*: a cluster must be populated over a few orders (``MIN_POPULATED``, or
   ``min_order_fraction`` of the orders from its first); then the evidence test (RSS drop in
   noise variances, :mod:`fbslab.modal.evidence`: noise poles are dropped), coincident
   clusters merged (a repeated root: one pole, multiplicity from its residues), and the
   significance test (ghosts kept as residual poles). ``n_modes`` is applied by
   :func:`fbslab.modal.fit.fit` on the evidence at the refined poles. Every other cluster
   is reported as rejected, with the reason.

The representative pole of a cluster is the median of its members (real and imaginary parts).
sdypy-EMA's own ``select_closest_poles`` is not used: it takes the pole of order k - 1 where
its stability matrix reports order k (an off-by-one between ``fn_temp`` columns and
``all_poles``), and it returns the nearest stable pole for any requested frequency, however
far, without a warning.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage

from ..errors import FitError, ValidationError
from .evidence import EVIDENCE_ALPHA, drop_unevident
from .lsfd import (
    PSEUDO_SIGNIFICANCE,
    _design,
    _factor_r,
    _kept,
    drop_insignificant,
    lsfd_normal,
    prune_pseudo_poles,
)
from .poles import LSCFPoles, PoleArray

__all__ = ["PickerOptions", "Cluster", "StabilisationResult", "pick_poles", "STATUS"]

#: Candidates with at least this status are clustered (see the module docstring).
CLUSTERED_STATUS = 2
#: Fewest model orders a cluster must populate (whatever its first order).
MIN_POPULATED = 3

#: Two clusters closer than this fraction of the half-power half-width ``zeta |lambda|`` may
#: be one pole (a pair 0.5 % apart at 0.5 % damping is 1 half-width apart: kept apart).
COINCIDENT = 0.5
#: Two clusters that hold poles of the same model orders are one pole only when the
#: separation of their roots, order by order, is less than this multiple of its own scatter
#: over the orders: the estimator then sees two roots as far apart as their noise (a repeated
#: root). Two roots of one order that stay apart by many times that scatter are two modes,
#: however wide their bandwidth: at 10 % damping a pair 1.2 % apart is 0.06 half-widths
#: apart but 34 scatters (:func:`coincident`).
COINCIDENT_SPREADS = 3.0
#: Fraction of the evidence threshold applied at the (unrefined) LSCF poles of the clusters.
PICKER_EVIDENCE_FACTOR = 0.5

#: Meaning of the status codes of :attr:`StabilisationResult.status`.
STATUS = {0: "new", 1: "frequency", 2: "frequency+damping", 3: "frequency+shape", 4: "stable"}


@dataclass(frozen=True)
class PickerOptions:
    """Tolerances of the automatic pole picker (see the module docstring).

    Parameters
    ----------
    tol_freq : float
        Relative frequency change allowed between successive orders.
    tol_damping : float
        Relative damping change allowed between successive orders.
    min_mac : float or None
        MAC of successive residue vectors for shape stability; None skips the shape test.
    zeta_max : float
        Candidates with a damping ratio at or above this are discarded.
    cluster_freq, cluster_damping : float
        Relative frequency and damping scales of the clustering distance.
    min_orders : int or None
        Orders a cluster must populate to be a mode; None:
        ``max(3, ceil(min_order_fraction * max_order))``.
    min_order_fraction : float
    min_significance : float or None
        Share of the data near its frequency a mode must carry
        (:func:`fbslab.modal.lsfd.significance`); below it a stable cluster is a ghost and
        kept as a residual pole. None skips the test.
    evidence_alpha : float or None
        False-alarm probability of the evidence test (:mod:`fbslab.modal.evidence`): a
        cluster without evidence in the data, in units of the noise, is a noise pole and
        dropped. None skips the test.
    """

    tol_freq: float = 0.01
    tol_damping: float = 0.05
    min_mac: float | None = 0.95
    zeta_max: float = 0.2
    cluster_freq: float = 0.01
    cluster_damping: float = 0.5
    min_orders: int | None = None
    min_order_fraction: float = 0.15
    min_significance: float | None = 0.045
    evidence_alpha: float | None = EVIDENCE_ALPHA

    def __post_init__(self) -> None:
        for name in ("tol_freq", "tol_damping", "zeta_max", "cluster_freq", "cluster_damping",
                     "min_order_fraction"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValidationError(f"picker option {name}={v!r} must be a positive number")
        if self.zeta_max >= 1:
            raise ValidationError(f"picker option zeta_max={self.zeta_max!r} must be < 1")
        if self.min_significance is not None and (
                not isinstance(self.min_significance, int | float)
                or not math.isfinite(self.min_significance) or not 0 <= self.min_significance < 1):
            raise ValidationError(f"picker option min_significance={self.min_significance!r} "
                                  "must be in [0, 1) or None")
        if self.evidence_alpha is not None and (
                not isinstance(self.evidence_alpha, int | float)
                or not 0 < self.evidence_alpha < 1):
            raise ValidationError(f"picker option evidence_alpha={self.evidence_alpha!r} "
                                  "must be in (0, 1) or None")
        if self.min_mac is not None and not (0 < self.min_mac <= 1):
            raise ValidationError(f"picker option min_mac={self.min_mac!r} must be in (0, 1]")
        if self.min_orders is not None and (not isinstance(self.min_orders, int)
                                            or self.min_orders < 1):
            raise ValidationError(f"picker option min_orders={self.min_orders!r} must be >= 1")

    def resolved_min_orders(self, max_order: int) -> int:
        """The smallest number of orders any cluster needs."""
        if self.min_orders is not None:
            return self.min_orders
        return MIN_POPULATED

    def needed_orders(self, first_order: int, max_order: int) -> int:
        """Orders a cluster first stable at ``first_order`` must populate."""
        if self.min_orders is not None:
            return self.min_orders
        return max(MIN_POPULATED, math.ceil(self.min_order_fraction
                                            * (max_order - first_order + 1)))


@dataclass(frozen=True)
class Cluster:
    """A group of stable poles across model orders.

    Attributes
    ----------
    id : int
    pole : complex
        Median pole (rad/s).
    frequency_hz, damping_ratio : float
        Of the median pole.
    n_orders : int
        Distinct model orders populated.
    first_order, last_order : int
    freq_spread, damping_spread : float
        Relative standard deviations of the members' frequency and damping.
    mean_mac : float
        Mean MAC of the members with their predecessors (nan without shape test).
    accepted : bool
    reason : str
        Why a cluster was rejected ("" when accepted).
    """

    id: int
    pole: complex
    frequency_hz: float
    damping_ratio: float
    n_orders: int
    first_order: int
    last_order: int
    freq_spread: float
    damping_spread: float
    mean_mac: float
    accepted: bool
    reason: str = ""
    significance: float = math.nan
    evidence: float = math.nan
    coincident: int = 0
    partners: tuple[int, ...] = ()
    merged: tuple[int, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["pole"] = [float(self.pole.real), float(self.pole.imag)]
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}


@dataclass(frozen=True)
class StabilisationResult(PoleArray):
    """Everything the stabilisation chart shows, and the outcome of the automatic picking.

    Attributes
    ----------
    freq : ndarray, shape (n_freq,)
        Band lines in Hz.
    mif : ndarray, shape (n_freq,)
        Sum over the FRFs of ``|H_c| / RMS(H_c)`` (the chart's background curve).
    order, pole, status, mac, cluster : ndarray, shape (n_cand,)
        Model order, pole (rad/s), status code (:data:`STATUS`), MAC with the predecessor
        (nan if none) and cluster id (-1 if not clustered) of each candidate.
    clusters : tuple of Cluster
        All clusters, accepted and rejected.
    picked : tuple of int
        Ids of the accepted clusters, by ascending frequency (the fitted modes).
    max_order, min_orders : int
    n_discarded : int
        LSCF poles (physical half) outside the band or with unphysical damping.
    options : PickerOptions
    residual : tuple of int
        Ids of the stable clusters that are residual poles of the fit, not modes: the
        insignificant ones (ghost and noise poles: left out, they would bias the modes next
        to them) and those just outside the band (LSCF margin).
    """

    freq: np.ndarray
    mif: np.ndarray
    order: np.ndarray
    pole: np.ndarray
    status: np.ndarray
    mac: np.ndarray
    cluster: np.ndarray
    clusters: tuple[Cluster, ...]
    picked: tuple[int, ...]
    max_order: int
    min_orders: int
    n_discarded: int
    options: PickerOptions = field(default_factory=PickerOptions)
    residual: tuple[int, ...] = ()

    def cluster_by_id(self, cid: int) -> Cluster:
        for c in self.clusters:
            if c.id == cid:
                return c
        raise KeyError(cid)

    @property
    def picked_clusters(self) -> list[Cluster]:
        return [self.cluster_by_id(c) for c in self.picked]

    @property
    def rejected(self) -> list[dict[str, Any]]:
        """The clusters that were not taken as modes, with the reason (JSON-ready)."""
        return [c.to_dict() for c in self.clusters if not c.accepted]


def insignificant_reason(s: float, s_pseudo: float, threshold: float, when: str = "") -> str:
    """Reason text of a cluster rejected by the significance test."""
    return (f"insignificant{when}: carries {s:.2g} < {threshold:g} of the data near its "
            f"frequency ({s_pseudo:.2g} < {PSEUDO_SIGNIFICANCE * threshold:.2g} with the "
            "pseudo-poles): ghost or noise pole, kept as a residual pole")


def _mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise MAC of complex vectors a, b of shape (k, n)."""
    num = np.abs(np.sum(np.conj(a) * b, axis=1)) ** 2
    den = np.sum(np.abs(a) ** 2, axis=1) * np.sum(np.abs(b) ** 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, 0.0)


#: Weight of ``1 - MAC`` in the clustering distance (Reynders et al. 2012, eq. 9: the
#: distance of two poles is their relative frequency (and damping) difference plus
#: ``1 - MAC`` of their vectors); with it two poles of one close pair (orthogonal
#: participation) are 1 / MAC_SCALE apart whatever their frequencies.
MAC_SCALE = 0.2


def _mac_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC of every row of a (k, n) with every row of b (l, n): shape (k, l)."""
    # |a_i^H b_j|^2 / (|a_i|^2 |b_j|^2) as |u_i^H v_j|^2 of the unit rows u, v (no k x l
    # denominator), the modulus squared as Re^2 + Im^2 (no hypot per entry): the same to a
    # few ulps (12 n eps at most); a zero row has MAC 0 with everything
    def unit(x: np.ndarray) -> np.ndarray:
        nx = np.sqrt(np.sum(np.abs(x) ** 2, axis=1))
        return x / np.where(nx > 0, nx, 1.0)[:, None]

    c = np.conj(unit(a)) @ unit(b).T
    num = np.square(c.real)
    num += np.square(c.imag)
    return num


def _split_by_rank(lf: np.ndarray, order: np.ndarray, mult: int) -> np.ndarray:
    """Split the members of a cluster that holds ``mult`` poles in some orders.

    In each order with ``mult`` members the poles are ranked by frequency (the k-th lowest
    root of one order belongs to the k-th mode: roots of one order are distinct modes); the
    members of the other orders join the rank whose median ``ln f`` is nearest. A pair 0.37 %
    apart at 1 % damping, resolved by the pLSCF from order 50 on and seen as one pole below,
    is then two clusters whose medians are the two modes (an average-linkage cut of the
    members, whose distance scale is the 1 % ``cluster_freq``, chains the two through the
    poles of the lower orders instead).

    Returns
    -------
    ndarray of int, shape (k,)
        Sub-cluster labels ``0 .. mult - 1``.
    """
    counts = np.bincount(order)
    full = counts[order] == mult
    sub = np.full(lf.size, -1)
    for o in np.unique(order[full]):  # model orders (not lines)
        k = np.flatnonzero(order == o)
        sub[k[np.argsort(lf[k])]] = np.arange(mult)
    med = np.array([np.median(lf[sub == j]) for j in range(mult)])
    rest = sub < 0
    sub[rest] = np.argmin(np.abs(lf[rest][:, None] - med[None, :]), axis=1)
    return sub


def _cluster(f: np.ndarray, z: np.ndarray, order: np.ndarray, vec: np.ndarray | None,
             opt: PickerOptions) -> np.ndarray:
    """Hierarchical clustering of stable poles (Reynders, Houbrechts, De Roeck 2012, sec. 3.2).

    Distance ``sqrt((dln f / cluster_freq)^2 + (dln zeta / cluster_damping)^2) + (1 - MAC) /
    MAC_SCALE``, average linkage, cut at 1. A cluster that holds two poles of one order in
    several orders is a close pair the cut merged: it is split in as many sub-clusters as
    its largest count per order (the poles of one order are distinct modes), by frequency
    rank within those orders (:func:`_split_by_rank`).

    Returns
    -------
    ndarray of int, shape (k,)
        Cluster labels from 0.
    """
    from scipy.spatial.distance import squareform

    k = f.size
    if k == 1:
        return np.zeros(1, int)
    lf, lz = np.log(f), np.log(z)
    # (written in place, k^2 entries)
    # D = hypot((lf_i - lf_j) / cluster_freq, (lz_i - lz_j) / cluster_damping), as the square
    # root of the sum of squares (no overflow at these magnitudes; within an ulp or two of
    # hypot, a libm call per entry and most of the time here)
    D = np.subtract.outer(lf, lf)
    D /= opt.cluster_freq
    np.square(D, out=D)
    T = np.subtract.outer(lz, lz)
    T /= opt.cluster_damping
    np.square(T, out=T)
    D += T
    np.sqrt(D, out=D)
    if vec is not None:
        # D += max(1 - MAC, 0) / MAC_SCALE
        # (a MAC of two identical vectors may round above 1: never a negative distance)
        M = _mac_matrix(vec, vec)
        np.subtract(1, M, out=M)
        np.maximum(M, 0.0, out=M)
        M /= MAC_SCALE
        D += M
    np.fill_diagonal(D, 0.0)
    # D = 0.5 (D + D^T)
    np.add(D, D.T, out=T)
    np.multiply(0.5, T, out=D)
    labels = fcluster(linkage(squareform(D, checks=False), method="average"), t=1.0,
                      criterion="distance") - 1
    out = np.full(k, -1)
    nxt = 0
    for c in np.unique(labels):  # clusters (not lines)
        mem = np.flatnonzero(labels == c)
        counts = np.bincount(order[mem])
        mult = int(counts.max())
        if mult >= 2 and np.sum(counts >= 2) >= MIN_POPULATED and mem.size > mult:
            sub = _split_by_rank(lf[mem], order[mem], mult)
            out[mem] = nxt + sub
            nxt += int(sub.max()) + 1
        else:
            out[mem] = nxt
            nxt += 1
    return out


def coincident(c: dict[str, Any], d: dict[str, Any], orders_c: np.ndarray,
               orders_d: np.ndarray, f_c: np.ndarray | None = None,
               f_d: np.ndarray | None = None) -> str:
    """Are two clusters (dicts of :class:`Cluster` fields) one pole, and of which kind?

    Returns ``""`` (two poles), ``"split"`` (one mode whose poles the clustering cut in two:
    the clusters populate disjoint model orders) or ``"repeated"`` (a repeated-root
    candidate: both hold roots of the same orders, less than ``COINCIDENT_SPREADS`` times
    the sum of their relative frequency spreads apart, i.e. the estimator's two roots are as
    far apart as their own scatter over the orders). Either needs the two within
    ``COINCIDENT`` half-power half-widths (in frequency alone for disjoint orders). Two roots
    of one order that stay apart by many times their scatter are two modes, however heavily
    damped.

    ``orders_c``, ``orders_d``: model orders of the members; ``f_c``, ``f_d`` (optional):
    their frequencies, in which case the test is paired over the shared orders: the
    separation is the median over those orders of ``ln f_c - ln f_d`` and the spread its
    robust scatter (1.4826 x the median absolute deviation). Measured ratios: 23-300 for the
    pairs of the 30-mode network at 1 % noise (0.25 % and 0.37 % apart), 34 for the 10 %
    damped pair, 1.1 for the 0.37 % pair at 5 % noise (its lower root wanders: merged).
    """
    zmax = max(c["damping_ratio"], d["damping_ratio"])
    if (abs(c["frequency_hz"] / d["frequency_hz"] - 1) >= COINCIDENT * zmax
            and abs(c["pole"] - d["pole"]) >= COINCIDENT * zmax * abs(c["pole"])):
        return ""  # too far apart for either test below (the orders need not be compared)
    shared = np.intersect1d(orders_c, orders_d)
    if shared.size == 0:
        # frequencies only: the damping of the lower orders' estimate of a mode is biased
        # (75.195 Hz at 2.2 % over orders 18-29 for the 1 % mode at 75.007 Hz, orders 49-68)
        df = abs(c["frequency_hz"] / d["frequency_hz"] - 1)
        return "split" if df < COINCIDENT * zmax else ""
    if abs(c["pole"] - d["pole"]) >= COINCIDENT * zmax * abs(c["pole"]):
        return ""
    if f_c is not None and f_d is not None and shared.size >= 2:
        # paired over the shared orders: the difference of the two roots of each order
        # (a repeated root: differences of either sign or scattered as widely as they are
        # large; two modes: a steady separation)
        lc = np.array([np.mean(np.log(f_c[orders_c == o])) for o in shared])
        ld = np.array([np.mean(np.log(f_d[orders_d == o])) for o in shared])
        dd = lc - ld
        df = abs(float(np.median(dd)))
        spread = 1.4826 * float(np.median(np.abs(dd - np.median(dd))))
    else:
        df = abs(c["frequency_hz"] / d["frequency_hz"] - 1)
        spread = c["freq_spread"] + d["freq_spread"]
    return "repeated" if df <= COINCIDENT_SPREADS * max(spread, 1e-9) else ""


def overlapping(c: dict[str, Any], d: dict[str, Any], orders_c: np.ndarray,
                orders_d: np.ndarray) -> bool:
    """Two distinct poles (not :func:`coincident`) that share their data: each within the
    other's half-power half-width (``zeta |lambda|`` with the smaller damping ratio) and
    roots of at least ``MIN_POPULATED`` common model orders (the estimator sees both at
    once). Heavily damped close modes: their significance is tested together
    (:func:`fbslab.modal.lsfd.drop_insignificant`), and each by its evidence. (A broad noise
    pole next to a lightly damped mode is not within the mode's half-width.)"""
    zmin = min(c["damping_ratio"], d["damping_ratio"])
    return bool(abs(c["pole"] - d["pole"]) < zmin * abs(c["pole"])
                and np.intersect1d(orders_c, orders_d).size >= MIN_POPULATED)


def pick_poles(
    lscf: LSCFPoles,
    freq: np.ndarray,
    Hw: np.ndarray,
    quantity: str = "receptance",
    n_modes: int | None = None,
    options: PickerOptions | None = None,
    lower: bool = True,
    n_upper: int = 1,
    n_upper_significance: int | None = None,
    search_freq: np.ndarray | None = None,
    search_H: np.ndarray | None = None,
    pseudo: np.ndarray | None = None,
) -> StabilisationResult:
    """Pick the physical poles from LSCF poles of several orders.

    Parameters
    ----------
    lscf : LSCFPoles
    freq : ndarray, shape (n_freq,)
        Band lines in Hz.
    Hw : ndarray, shape (n_freq, n_cols)
        FRFs of the band, each column scaled to unit RMS.
    quantity : str
    n_modes : int, optional
        Keep the N most populated accepted clusters; :class:`FitError` if fewer are found.
    options : PickerOptions, optional
    lower, n_upper : bool, int
        Residual terms used in the per-order LSFD of the shape test (see :mod:`.lsfd`).
    n_upper_significance : int, optional
        Upper-residual terms of the LSFD of the significance test (default ``n_upper``).
    search_freq, search_H : ndarray, shape (n_search,), (n_search, n_cols), optional
        Lines of the pole search (the band and the LSCF margin, see
        :func:`fbslab.modal.fit.lscf_lines`) and their FRFs, scaled like ``Hw``: the range of
        the candidates and the data of the significance test. Default: the band. Stable,
        significant clusters outside the band are residual poles
        (:attr:`StabilisationResult.residual`), not modes.
    pseudo : ndarray, optional
        Pseudo-poles of the search range, for the significance test
        (:func:`fbslab.modal.lsfd.drop_insignificant`).

    Returns
    -------
    StabilisationResult
    """
    opt = options or PickerOptions()
    f_all, z_all = lscf.frequency_hz, lscf.damping
    if search_freq is None:
        search_freq, search_H = freq, Hw
    c_lo, c_hi = float(search_freq[0]), float(search_freq[-1])
    keep = (f_all >= c_lo) & (f_all <= c_hi) & (z_all > 0) & (z_all < opt.zeta_max)
    order, pole = lscf.order[keep], lscf.pole[keep]
    part = getattr(lscf, "participation", None)
    # participation vectors of a poly-reference estimator (pLSCF) are the shape evidence of
    # the candidates; with one reference (or sdypy-EMA's LSCF) the LSFD residue vectors are
    use_part = part is not None and part.shape[1] >= 2
    part = part[keep] if use_part else None
    f, z = f_all[keep], z_all[keep]
    n = pole.size
    omega = 2 * np.pi * freq
    # pass 1: match in the previous order (nearest in frequency, and in participation vector
    # when there is one: close modes are told apart by it), frequency and damping stability
    match = np.full(n, -1)
    sf = np.zeros(n, bool)
    sz = np.zeros(n, bool)
    for o in range(2, lscf.max_order + 1):  # model orders (not frequency lines)
        idx = np.flatnonzero(order == o)
        prev = np.flatnonzero(order == o - 1)
        if idx.size == 0 or prev.size == 0:
            continue
        d = np.abs(np.log(f[idx][:, None] / f[prev][None, :]))
        if use_part:
            d = d + opt.tol_freq * (1 - _mac_matrix(part[idx], part[prev]))
        j = prev[np.argmin(d, axis=1)]
        match[idx] = j
        sf[idx] = np.abs(f[idx] / f[j] - 1) < opt.tol_freq
        sz[idx] = np.abs(z[idx] / z[j] - 1) < opt.tol_damping
    # pass 2: shape stability, from the participation vectors (pLSCF) or the LSFD residues.
    # The residues of one order come from one LSFD over the frequency-consistent candidates
    # of that order only (frequency-stable, or the match of a frequency-stable candidate of
    # the next order): the wandering poles of an order would otherwise share the residues of
    # the physical ones next to them and spoil their MAC.
    mac = np.full(n, np.nan)
    sv = np.ones(n, bool)
    vec = part
    if opt.min_mac is not None:
        if not use_part:
            consistent = sf.copy()
            consistent[match[sf]] = True
            vec = np.zeros((n, Hw.shape[1]), complex)
            groups = [g for g in (np.flatnonzero((order == o) & consistent)  # model orders
                                  for o in range(1, lscf.max_order + 1)) if g.size]
            # one LSFD per order on closed-form normal equations (fbslab.modal.lsfd.lsfd_normal:
            # the QR LSFD where it is ill-conditioned), the data products shared
            for idx, (R, _, _, _) in zip(groups, lsfd_normal([pole[g] for g in groups], omega,
                                                             Hw, quantity, lower, n_upper)):
                vec[idx] = R.T
        k = np.flatnonzero(sf)
        mac[k] = _mac(vec[k], vec[match[k]])
        sv = np.where(sf, mac > opt.min_mac, False)
    status = np.select([sf & sz & sv, sf & sv, sf & sz, sf], [4, 3, 2, 1], 0)
    stable = np.flatnonzero(status >= CLUSTERED_STATUS)
    cluster = np.full(n, -1)
    if stable.size:
        cluster[stable] = _cluster(f[stable], z[stable], order[stable],
                                   None if vec is None else vec[stable], opt)
    min_orders = opt.resolved_min_orders(lscf.max_order)
    clusters = []
    members: dict[int, np.ndarray] = {}  # candidates (indices) of each cluster
    for cid in np.unique(cluster[cluster >= 0]):
        mem = np.flatnonzero(cluster == cid)
        members[int(cid)] = mem
        p = np.median(pole[mem].real) + 1j * np.median(pole[mem].imag)
        orders = np.unique(order[mem])
        need = opt.needed_orders(int(orders[0]), lscf.max_order)
        ok = orders.size >= need
        clusters.append(dict(
            id=int(cid), pole=complex(p), frequency_hz=float(abs(p) / (2 * np.pi)),
            damping_ratio=float(-p.real / abs(p)), n_orders=int(orders.size),
            first_order=int(orders[0]), last_order=int(orders[-1]),
            freq_spread=float(np.std(f[mem]) / np.mean(f[mem])),
            damping_spread=float(np.std(z[mem]) / np.mean(z[mem])),
            mean_mac=float(np.nanmean(mac[mem])) if np.any(np.isfinite(mac[mem])) else math.nan,
            accepted=bool(ok),
            reason="" if ok else (f"populated over {orders.size} orders < {need} "
                                  f"(of orders {orders[0]}-{lscf.max_order})"),
        ))
    accepted = [c for c in clusters if c["accepted"]]
    # coincident clusters (a repeated root seen by orthogonal participation vectors, or a
    # mode whose poles split into two clusters): one pole; the residues of the pole carry
    # the multiplicity (fbslab.modal.fit.split_repeated)
    # (the best-populated cluster first; it takes over the orders of those it absorbs,
    # so that one pole never absorbs two clusters that are two roots of the same orders)
    for c in sorted(accepted, key=lambda c: (-c["n_orders"], c["freq_spread"])):
        if not c["accepted"]:
            continue
        for d in accepted:
            if d is c or not d["accepted"]:
                continue
            mc, md_ = members[c["id"]], members[d["id"]]
            kind = coincident(c, d, order[mc], order[md_], f[mc], f[md_])
            if not kind:
                continue
            members[c["id"]] = np.concatenate([mc, md_])
            d["accepted"] = False
            if kind == "repeated":  # only these may be repeated roots (fit.multiplicity)
                c["coincident"] = c.get("coincident", 0) + 1
                c["merged"] = tuple(c.get("merged", ())) + (int(d["id"]),)
                d["reason"] = (f"coincides with the pole at {c['frequency_hz']:.6g} Hz "
                               "(two roots of the same orders within their scatter): one "
                               "pole, its multiplicity read from the residues")
            else:
                d["reason"] = (f"the same mode as the pole at {c['frequency_hz']:.6g} Hz "
                               "(within a fraction of its bandwidth, other model orders)")
    accepted = [c for c in accepted if c["accepted"]]
    if accepted and opt.evidence_alpha is not None:
        # noise poles: no evidence in the data (likelihood-ratio test, fbslab.modal.evidence);
        # at the LSCF poles, half the threshold (the refined poles are tested again in full)
        lam = np.array([c["pole"] for c in accepted])
        nu = n_upper if n_upper_significance is None else n_upper_significance
        if opt.min_significance is not None and lam.size > 1 and _kept() is not None:
            # the design the significance test below starts with (these candidates and the
            # pseudo-poles clear of them, fbslab.modal.lsfd.drop_insignificant), factored
            # first: the evidence's design (the same candidates without the pseudo-poles) and
            # that of any subset are then derived from it (fbslab.modal.lsfd._factor), not
            # computed (a basis and a Gram factorisation of the lines x basis matrix); only
            # within a design scope (a fit), where designs are kept
            ps = np.zeros(0, complex) if pseudo is None else prune_pseudo_poles(pseudo, lam)
            _factor_r(_design(np.concatenate([lam, ps]), 2 * np.pi * search_freq, quantity,
                              lower, nu))
        kept, ev, thr = drop_unevident(lam, 2 * np.pi * search_freq, search_H, quantity, lower,
                                       nu, alpha=opt.evidence_alpha,
                                       factor=PICKER_EVIDENCE_FACTOR)
        for c, e_r, ok in zip(accepted, ev, kept):
            c["evidence"] = float(e_r)
            if not ok:
                c["accepted"] = False
                c["reason"] = (f"no evidence in the data: {e_r:.3g} < {thr:.3g} noise "
                               "variances (likelihood-ratio test): a noise pole")
        accepted = [c for c in accepted if c["accepted"]]
    if accepted and opt.min_significance is not None:
        # ghost poles (a pole nearly cancelled by a zero, e.g. a subsystem pole left in a
        # coupled prediction by the error of the fitted subsystem models) are stable but
        # carry almost nothing of the data: see fbslab.modal.lsfd.significance
        lam = np.array([c["pole"] for c in accepted])
        nu = n_upper if n_upper_significance is None else n_upper_significance
        partners = [[j for j, d in enumerate(accepted) if d is not c
                     and overlapping(c, d, order[members[c["id"]]],
                                     order[members[d["id"]]])]
                    for c in accepted]
        for c, pa in zip(accepted, partners):
            c["partners"] = tuple(int(accepted[j]["id"]) for j in pa)
        kept, sig, sig_p = drop_insignificant(lam, 2 * np.pi * search_freq, search_H,
                                              opt.min_significance, quantity, lower, nu, pseudo,
                                              partners=partners)
        for c, s_r, s_p, ok in zip(accepted, sig, sig_p, kept):
            c["significance"] = float(s_r)
            if not ok:
                c["accepted"] = False
                c["reason"] = insignificant_reason(s_r, s_p, opt.min_significance)
    residual = [c["id"] for c in accepted if not c["accepted"]]
    accepted = [c for c in accepted if c["accepted"]]
    for c in accepted:  # outside the band (LSCF margin): residual poles
        if not freq[0] <= c["frequency_hz"] <= freq[-1]:
            c["accepted"] = False
            c["reason"] = "outside the band (LSCF margin): kept as a residual pole"
            residual.append(c["id"])
    accepted = [c for c in accepted if c["accepted"]]
    if n_modes is not None:
        if len(accepted) < n_modes:
            found = ", ".join(f"{c['frequency_hz']:.6g}" for c in
                              sorted(accepted, key=lambda c: c["frequency_hz"])) or "none"
            raise FitError(
                f"only {len(accepted)} stable mode(s) found in the band "
                f"{freq[0]:g}:{freq[-1]:g} Hz, {n_modes} asked (found at {found} Hz)"
            )
        ranked = sorted(accepted, key=lambda c: (-c["n_orders"], c["freq_spread"]))
        for c in ranked[n_modes:]:
            c["accepted"] = False
            c["reason"] = f"beyond the {n_modes} most populated clusters (n_modes)"
    objs = tuple(Cluster(**c) for c in sorted(clusters, key=lambda c: c["frequency_hz"]))
    picked = tuple(c.id for c in objs if c.accepted)
    mif = np.sum(np.abs(Hw), axis=1)
    return StabilisationResult(
        freq=freq, mif=mif, order=order, pole=pole, status=status, mac=mac, cluster=cluster,
        clusters=objs, picked=picked, max_order=lscf.max_order, min_orders=min_orders,
        n_discarded=int(lscf.pole.size - n), options=opt,
        residual=tuple(sorted(residual, key=lambda i: next(c.frequency_hz for c in objs
                                                           if c.id == i))),
    )
