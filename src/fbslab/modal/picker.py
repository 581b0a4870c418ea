"""Automatic, stabilisation-based pole picking (no human in the loop, nothing picked silently).

Classic stabilisation-diagram logic (Peeters, Van der Auweraer, Guillaume, Leuridan, "The
PolyMAX frequency-domain method: a new standard for modal parameter estimation?", Shock and
Vibration 11, 2004, section 3; Reynders, Houbrechts, De Roeck, "Fully automated (operational)
modal analysis", MSSP 29, 2012, for the clustering stage), made automatic:

1. *Candidates*: LSCF poles of every order with ``fmin <= f <= fmax`` and ``0 < zeta <
   zeta_max``; the others are counted as discarded.
2. *Stability* between successive orders: each candidate of order n is matched with the
   nearest-frequency candidate of order n - 1; it is frequency-stable when
   ``|df|/f < tol_freq``, damping-stable when ``|dzeta|/zeta < tol_damping`` and shape-stable
   when the MAC of the two LSFD residue vectors (one LSFD per order, all candidates of that
   order, columns scaled to unit RMS) exceeds ``min_mac``. Status codes: 0 new/unstable,
   1 frequency, 2 frequency + damping, 3 frequency + shape, 4 all three ("stable").
3. *Clustering*: the stable candidates are grouped by agglomerative (average-linkage)
   clustering on ``(ln f / cluster_freq, ln zeta / cluster_damping)``, cut at distance 1.
4. *Physical modes*: a cluster is a mode only when it is populated over at least
   ``min_orders`` distinct model orders. With ``n_modes`` the N most populated ones are kept.
   Every other cluster is reported as rejected, with the reason.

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
from .lsfd import PSEUDO_SIGNIFICANCE, drop_insignificant, lsfd
from .poles import LSCFPoles, PoleArray

__all__ = ["PickerOptions", "Cluster", "StabilisationResult", "pick_poles", "STATUS"]

#: Candidates with at least this status are clustered (see the module docstring).
CLUSTERED_STATUS = 2
#: Fewest model orders a cluster must populate (whatever its first order).
MIN_POPULATED = 4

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
    """

    tol_freq: float = 0.01
    tol_damping: float = 0.05
    min_mac: float | None = 0.95
    zeta_max: float = 0.2
    cluster_freq: float = 0.01
    cluster_damping: float = 0.25
    min_orders: int | None = None
    min_order_fraction: float = 0.5
    min_significance: float | None = 0.045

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
    f, z = f_all[keep], z_all[keep]
    n = pole.size
    omega = 2 * np.pi * freq
    # pass 1: nearest-frequency match in the previous order, frequency and damping stability
    match = np.full(n, -1)
    sf = np.zeros(n, bool)
    sz = np.zeros(n, bool)
    for o in range(2, lscf.max_order + 1):  # model orders (not frequency lines)
        idx = np.flatnonzero(order == o)
        prev = np.flatnonzero(order == o - 1)
        if idx.size == 0 or prev.size == 0:
            continue
        d = np.abs(np.log(f[idx][:, None] / f[prev][None, :]))
        j = prev[np.argmin(d, axis=1)]
        match[idx] = j
        sf[idx] = np.abs(f[idx] / f[j] - 1) < opt.tol_freq
        sz[idx] = np.abs(z[idx] / z[j] - 1) < opt.tol_damping
    # pass 2: shape stability. The residues of one order come from one LSFD over the
    # frequency-consistent candidates of that order only (frequency-stable, or the match of a
    # frequency-stable candidate of the next order): the wandering poles of an order would
    # otherwise share the residues of the physical ones next to them and spoil their MAC.
    mac = np.full(n, np.nan)
    sv = np.ones(n, bool)
    if opt.min_mac is not None:
        consistent = sf.copy()
        consistent[match[sf]] = True
        res = np.zeros((n, Hw.shape[1]), complex)
        for o in range(1, lscf.max_order + 1):
            idx = np.flatnonzero((order == o) & consistent)
            if idx.size:
                R, _, _, _ = lsfd(pole[idx], omega, Hw, quantity, lower, n_upper)
                res[idx] = R.T
        k = np.flatnonzero(sf)
        mac[k] = _mac(res[k], res[match[k]])
        sv = np.where(sf, mac > opt.min_mac, False)
    status = np.select([sf & sz & sv, sf & sv, sf & sz, sf], [4, 3, 2, 1], 0)
    stable = np.flatnonzero(status >= CLUSTERED_STATUS)
    cluster = np.full(n, -1)
    if stable.size >= 2:
        X = np.column_stack([np.log(f[stable]) / opt.cluster_freq,
                             np.log(z[stable]) / opt.cluster_damping])
        labels = fcluster(linkage(X, method="average"), t=1.0, criterion="distance")
        cluster[stable] = labels - 1
    elif stable.size == 1:
        cluster[stable] = 0
    min_orders = opt.resolved_min_orders(lscf.max_order)
    clusters = []
    for cid in np.unique(cluster[cluster >= 0]):
        mem = np.flatnonzero(cluster == cid)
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
    if accepted and opt.min_significance is not None:
        # ghost poles (a pole nearly cancelled by a zero, e.g. a subsystem pole left in a
        # coupled prediction by the error of the fitted subsystem models) are stable but
        # carry almost nothing of the data: see fbslab.modal.lsfd.significance
        lam = np.array([c["pole"] for c in accepted])
        nu = n_upper if n_upper_significance is None else n_upper_significance
        kept, sig, sig_p = drop_insignificant(lam, 2 * np.pi * search_freq, search_H,
                                              opt.min_significance, quantity, lower, nu, pseudo)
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
