"""``identify_joint``: the joint's stiffness and damping, with standard errors, from FRF data.

Pipeline
--------
1. validate and gather the data (:func:`fbslab.joint.problem.prepare`): receptance, lines
   above 0 Hz, noise variances;
2. a direct line-by-line estimate ``Z_J(omega)`` and its first-order variance
   (:mod:`fbslab.joint.methods`);
3. default band: the shortest band holding 99 % of the information the lines carry about k
   and c (below);
4. the robust weighted fit of the joint model to ``Z_J(omega)`` (:func:`~fbslab.joint.fit.fit_direct`);
5. ``method="forward"`` (default): maximum-likelihood model updating from all FRFs with errors
   in the subsystem FRFs too (:mod:`fbslab.joint.forward`), started from step 4;
6. forward method: the diagnostics of :mod:`fbslab.joint.diagnostics`: the profile likelihood
   of each pair's k (its standard error replaces the first-order one; rigid and released
   limits: ``identifiable``/``reason`` per pair, and a warning naming a pair the data do not
   support), the chi-square of the residual and the score test of an inertance
   (``model="auto"`` refits kcm when it is significant).

Default band
------------
The coupled response is sensitive to the joint only near the coupled modes that deform it; far
from them a line's estimate of ``Z_J`` is noise-dominated (its first-order variance is large).
Line ``f`` carries the Fisher information ``I_k(f) = 2 k^2 / v(f)`` about ``log k`` and
``I_c(f) = 2 (omega c)^2 / v(f)`` about ``log c`` (``v`` the variance of the direct estimate,
``k, c`` from a preliminary fit on all lines). The default band runs from the line where the
cumulative normalised information ``(I_k / sum I_k + I_c / sum I_c) / 2`` reaches 0.5 % to the
line where it reaches 99.5 %, widened to at least ``8 x`` the number of parameters in lines;
all lines when the preliminary fit does not determine every k (relative standard error above
50 %), as for a joint much stiffer than the interface.
Dropping the rest loses at most 1 % of the information, removes the low-signal lines where a
first-order analysis of the inverse no longer holds, and speeds up the forward fit. Lines at
0 Hz are never used (the free subsystems' rigid-body modes make their receptance infinite).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .._json import jsonable as _jsonable
from ..errors import FitError, IllConditionedWarning, ValidationError
from ..frf import FRF
from ._records import Record
from .diagnostics import (
    INERTANCE_ALPHA,
    Adequacy,
    PairVerdict,
    chi_square,
    inertance_score_test,
    noise_source,
    profile_stiffness,
    verdicts,
)
from .fit import HUBER_T, MODELS, ParamSpec, fit_direct, quantities
from .forward import Bootstrap, ForwardInfo, forward_fit
from .methods import METHODS, DirectEstimate, direct
from .problem import JointData, prepare

__all__ = ["identify_joint", "JointEstimate", "JointInfo", "information_band", "ALL_METHODS"]

ALL_METHODS = METHODS + ("forward",)
ERRORS = ("profile", "bootstrap")


@dataclass
class JointInfo(Record):
    """Details of an identification (:attr:`JointEstimate.info`); None: not applicable to the
    method (the forward-fit fields of a direct method).

    Attributes
    ----------
    noise : dict
        Noise variances used and their source (:func:`fbslab.joint.problem.noise_variance`).
    band_source : str
        ``"given"``, ``"information (99 %)"`` or why all lines were used.
    direct : dict
        Details of the direct estimate (:attr:`DirectEstimate.info`: DOFs used, ``kappa``, ...).
    direct_residual_variance : list
        ``s_w^2`` of each entry of the direct fit, (n, n).
    direct_unreliable : str or None
        The pairs no line determines (direct fit).
    errors : str
        Which standard errors ``std`` holds.
    residual_variance : float
        Forward: ``s^2`` per complex degree of freedom; direct: mean of the direct fit's.
    warnings : list of str
        The warnings raised (also re-raised).
    rank : list of dict or None
        Extended method: the rank report of each side.
    refit_from_profile : bool
        The forward fit was restarted from a constrained fit of the profile that beat it.
    converged, iterations, eiv, forward, subsystem_snr, bootstrap
        Forward method: convergence, outer iterations, errors in variables, the
        :class:`~fbslab.joint.forward.ForwardInfo`, the subsystem signal-to-noise ratio, the
        :class:`~fbslab.joint.forward.Bootstrap` (or None).
    cov_u, parameters, u, Y_fit, first_order_std, profile_deviance
        Forward method: covariance of the log-parameters ``u``, their labels and values, the
        fitted subsystem receptances on the interface, the first-order standard errors, the
        profile statistics (n_pairs, 4).
    """

    noise: dict[str, Any] = field(default_factory=dict)
    band_source: str = ""
    direct: dict[str, Any] = field(default_factory=dict)
    direct_residual_variance: list[Any] = field(default_factory=list)
    direct_unreliable: str | None = None
    errors: str = ""
    residual_variance: float = float("nan")
    warnings: list[str] = field(default_factory=list)
    rank: list[dict[str, Any]] | None = None
    refit_from_profile: bool = False
    converged: bool | None = None
    iterations: int | None = None
    eiv: bool | None = None
    forward: ForwardInfo | None = None
    cov_u: list[list[float]] | None = None
    parameters: list[str] | None = None
    u: list[float] | None = None
    Y_fit: np.ndarray | None = None
    subsystem_snr: float | None = None
    first_order_std: dict[str, np.ndarray] | None = None
    profile_deviance: list[list[float]] | None = None
    bootstrap: Bootstrap | None = None

    def __contains__(self, key: object) -> bool:
        """As the former dict: a field that does not apply (None) is absent."""
        return key in self._names() and getattr(self, str(key)) is not None


@dataclass
class JointEstimate:
    """An identified joint.

    Attributes
    ----------
    pairs : list of (a, b)
        DOF pairs (``a`` on the A side, ``b`` on the B side).
    method, model : str
        Identification method (:data:`ALL_METHODS`) and joint model (:data:`MODELS`).
    full : bool
        Full joint matrix (``values["k"]`` is (n, n)) instead of one value per pair.
    values, std : dict of str to ndarray
        ``"k"`` (N/m or N m/rad), ``"c"`` (N s/m or N m s/rad), ``"m"`` (kg or kg m^2) or
        ``"eta"`` (-): shape (n,) per pair, or (n, n). Forward method: ``std["k"]`` from the
        profile likelihood, the others first order (``info.first_order_std``).
    freq : ndarray, shape (n_freq,)
        Lines of the band used, Hz.
    Z, Z_var : ndarray, shape (n_freq, n, n)
        Direct line-by-line ``Z_J`` and its first-order variance.
    weights : ndarray, shape (n_freq, n, n)
        Weights of the direct fit (``2 / Var`` times the Huber weight).
    cond : ndarray, shape (n_freq,)
        Error amplification of the direct method on each line.
    band : (float, float)
        Band in Hz.
    direct_values, direct_std : dict
        The direct fit (the start of the forward fit).
    info : JointInfo
        Everything else (noise sources, residual variance, convergence, warnings, bootstrap);
        a dict given here (the former type) is converted to a :class:`JointInfo`.
    verdicts : list of PairVerdict
        Per pair: identifiable, reason, profile and limit statistics, inertance test.
    adequacy : Adequacy or None
        Chi-square and inertance tests of the forward fit, the model used.
    """

    pairs: list[tuple[str, str]]
    method: str
    model: str
    full: bool
    values: dict[str, np.ndarray]
    std: dict[str, np.ndarray]
    freq: np.ndarray
    Z: np.ndarray
    Z_var: np.ndarray
    weights: np.ndarray
    cond: np.ndarray
    band: tuple[float, float]
    direct_method: str
    direct_values: dict[str, np.ndarray]
    direct_std: dict[str, np.ndarray]
    info: JointInfo | None = None
    verdicts: list[PairVerdict] = field(default_factory=list)
    adequacy: Adequacy | None = None

    def __post_init__(self) -> None:
        if self.info is None or isinstance(self.info, Mapping):
            self.info = JointInfo(**dict(self.info or {}))

    @property
    def identifiable(self) -> np.ndarray:
        """Per pair: True when the data support the stiffness estimate (bool, shape (n,)).

        See :mod:`fbslab.joint.diagnostics`; all True when no verdict was made."""
        if not self.verdicts:
            return np.ones(len(self.pairs), bool)
        return np.array([v.identifiable for v in self.verdicts])

    @property
    def reasons(self) -> list[str | None]:
        """Per pair: why its stiffness is not identifiable (None when it is)."""
        if not self.verdicts:
            return [None] * len(self.pairs)
        return [v.reason for v in self.verdicts]

    # ------------------------------------------------------------------ accessors
    @property
    def k(self) -> np.ndarray:
        return self.values["k"]

    @property
    def c(self) -> np.ndarray:
        if "c" not in self.values:
            raise ValidationError(f"model {self.model!r} has no viscous damping c")
        return self.values["c"]

    @property
    def k_std(self) -> np.ndarray:
        return self.std["k"]

    @property
    def c_std(self) -> np.ndarray:
        if "c" not in self.std:
            raise ValidationError(f"model {self.model!r} has no viscous damping c")
        return self.std["c"]

    def impedance(self, freq: Any = None) -> np.ndarray:
        """The fitted joint model ``Z_J`` on ``freq`` (Hz; default: the band lines),
        shape (n_freq, n, n)."""
        f = self.freq if freq is None else np.asarray(freq, float)
        w = 2 * np.pi * f
        n = len(self.pairs)
        v = self.values
        full = self.full

        def mat(q):
            x = v[q]
            return x if full else np.diag(x)

        K = mat("k")
        Z = np.broadcast_to(K, (f.size, n, n)).astype(complex)
        if self.model == "hysteretic":
            Z = Z * (1 + 1j * mat("eta"))[None]
        else:
            Z = Z + 1j * w[:, None, None] * mat("c")[None]
            if self.model == "kcm":
                Z = Z - (w**2)[:, None, None] * mat("m")[None]
        return Z

    # ------------------------------------------------------------------ export
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form (the ``JOINT.json`` of ``fbslab identify-joint``)."""
        names = quantities(self.model)

        def diag(x):
            return np.diag(x) if self.full else x

        pairs = []
        for k, (a, b) in enumerate(self.pairs):
            row: dict[str, Any] = {"a": a, "b": b}
            for q in names:
                row[q] = float(diag(self.values[q])[k])
                row[f"{q}_std"] = float(diag(self.std[q])[k])
            row["identifiable"] = bool(self.identifiable[k])
            row["reason"] = self.reasons[k]
            for q in names:
                row[f"{q}_direct"] = float(diag(self.direct_values[q])[k])
                row[f"{q}_direct_std"] = float(diag(self.direct_std[q])[k])
            if self.verdicts:
                row["diagnostics"] = self.verdicts[k].to_dict()
            pairs.append(row)
        out: dict[str, Any] = {
            "pairs": pairs,
            "method": self.method,
            "direct_method": self.direct_method,
            "model": self.model,
            "joint_matrix": "full" if self.full else "diagonal",
            "units": "SI; per pair k in N/m or N m/rad, c in N s/m or N m s/rad, m in kg or "
                     "kg m^2, eta dimensionless",
            "band_hz": [float(self.band[0]), float(self.band[1])],
            "n_lines": int(self.freq.size),
        }
        if self.full:
            for q in names:
                out[q.upper() if q != "eta" else "eta"] = self.values[q].tolist()
                out[(q.upper() if q != "eta" else "eta") + "_std"] = self.std[q].tolist()
        if self.adequacy is not None:
            out["adequacy"] = self.adequacy.to_dict()
        good = np.isfinite(self.cond)
        out["condition"] = {
            "measure": self.info.direct.get("kappa"),
            "max": float(np.max(self.cond[good])) if np.any(good) else None,
            "median": float(np.median(self.cond[good])) if np.any(good) else None,
            "worst_line_hz": float(self.freq[good][np.argmax(self.cond[good])])
            if np.any(good) else None,
        }
        info = self.info
        for key in ("noise", "errors", "residual_variance", "direct_residual_variance",
                    "converged", "iterations", "band_source", "subsystem_snr", "warnings", "eiv",
                    "rank"):
            if getattr(info, key) is not None:
                out[key] = _jsonable(getattr(info, key))
        if info.bootstrap is not None:
            bs = info.bootstrap
            out["bootstrap"] = {
                "n": bs.n, "failed": bs.failed,
                "pairs": [{"a": a, "b": b, **{f"{q}_std": float(diag(bs.std[q])[k])
                                              for q in names},
                           **{f"{q}_bias": float(diag(bs.bias[q])[k]) for q in names}}
                          for k, (a, b) in enumerate(self.pairs)],
            }
        return _jsonable(out)

    def __repr__(self) -> str:
        parts = []
        for k, (a, b) in enumerate(self.pairs):
            kk = np.diag(self.k)[k] if self.full else self.k[k]
            ks = np.diag(self.k_std)[k] if self.full else self.k_std[k]
            parts.append(f"{a}={b}: k={kk:.6g}+-{ks:.2g}")
        return f"JointEstimate({self.method}, {self.model}; " + "; ".join(parts) + ")"


# ====================================================================== band
def information_band(omega: np.ndarray, de: DirectEstimate, values: dict[str, np.ndarray],
                     model: str, full: bool, n_params: int, coverage: float = 0.99
                     ) -> np.ndarray:
    """Mask of the default band (module docstring)."""
    n = de.Z.shape[1]
    k = np.diag(values["k"]) if full else values["k"]
    if model == "hysteretic":
        eta = np.diag(values["eta"]) if full else values["eta"]
        damp = np.abs(k * eta)[None, :] * np.ones((omega.size, 1))
    else:
        c = np.diag(values["c"]) if full else values["c"]
        damp = np.abs(c)[None, :] * omega[:, None]
    v = de.Z_var[:, np.arange(n), np.arange(n)]
    ok = np.isfinite(v) & (v > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Ik = np.where(ok, 2 * np.abs(k)[None, :] ** 2 / v, 0.0).sum(axis=1)
        Ic = np.where(ok, 2 * damp**2 / v, 0.0).sum(axis=1)
    dens = np.zeros(omega.size)
    for I in (Ik, Ic):
        tot = I.sum()
        if np.isfinite(tot) and tot > 0:
            dens += I / tot
    if dens.sum() <= 0:
        return np.ones(omega.size, bool)
    cum = np.cumsum(dens) / dens.sum()
    tail = 0.5 * (1 - coverage)
    lo = int(np.searchsorted(cum, tail))
    hi = int(np.searchsorted(cum, 1 - tail))
    hi = min(max(hi, lo), omega.size - 1)
    need = min(omega.size, max(8 * n_params, 16))
    while hi - lo + 1 < need:
        lo, hi = max(lo - 1, 0), min(hi + 1, omega.size - 1)
    mask = np.zeros(omega.size, bool)
    mask[lo:hi + 1] = True
    return mask


def _slice(de: DirectEstimate, mask: np.ndarray) -> DirectEstimate:
    return DirectEstimate(de.freq[mask], de.Z[mask], de.Z_var[mask], de.cond[mask], de.method,
                          dict(de.info))


def _floors(dfit, de: DirectEstimate, model: str, full: bool, omega: np.ndarray
            ) -> dict[str, np.ndarray]:
    """Lower bounds for the start of log-parameters (a direct estimate <= 0 or swamped by
    noise starts at its standard error or a small fraction of |Z_J|)."""
    n = de.Z.shape[1]
    zmag = np.nanmedian(np.abs(de.Z[:, np.arange(n), np.arange(n)]), axis=0)
    zmag = np.where(np.isfinite(zmag) & (zmag > 0), zmag, 1.0)
    wmed = float(np.median(omega))
    shape = (n, n) if full else (n,)

    def spread(x):
        if not full:
            return x
        return np.sqrt(np.outer(x, x))

    out = {}
    for q in quantities(model):
        std = np.nan_to_num(dfit.std[q], nan=0.0, posinf=0.0)
        if q == "k":
            base = spread(1e-3 * zmag)
        elif q == "c":
            base = spread(1e-4 * zmag / wmed)
        elif q == "eta":
            base = np.full(shape, 1e-4)
        else:  # m: the scale of the linear parameter
            base = spread(zmag / wmed**2)
        out[q] = np.maximum(np.abs(std) if q != "m" else base, base)
    return out


def _needs_scan(spec: ParamSpec, dfit) -> bool:
    """True when the direct fit does not pin down a stiffness (value <= 0, relative standard
    error above 50 % or infinite): then the forward fit scans its starting stiffness, and the
    default band is not trimmed (its information measure would rest on a meaningless
    preliminary fit). A poorly determined damping alone is common and triggers neither."""
    for q, i, j, kind in spec.entries:
        if kind != "log" or q != "k":
            continue
        idx = (i, j) if spec.full else (i,)
        v, s = float(dfit.values[q][idx]), float(dfit.std[q][idx])
        if not np.isfinite(s) or v <= 0 or s > 0.5 * abs(v):
            return True
    return False


def _scan_starts(data: JointData, spec: ParamSpec, u0: np.ndarray, dfit) -> list[np.ndarray]:
    """Starting points spanning joint stiffnesses from 1e-2 to 1e4 times the interface
    stiffness scale ``k_ref = median_f 1 / |(Y_aa + Y_bb)_ii|`` (where a joint is as stiff as
    the subsystems at the interface), damping at 1 % loss factor at the band centre."""
    Ya = data.side_block(data.a).data
    Yb = data.side_block(data.b).data
    n = data.n
    with np.errstate(divide="ignore", invalid="ignore"):
        kref = np.nanmedian(1.0 / np.abs((Ya + Yb)[:, np.arange(n), np.arange(n)]), axis=0)
    kref = np.where(np.isfinite(kref) & (kref > 0), kref, 1.0)
    wmid = float(np.median(data.omega))
    out = []
    for dec in (-2, -1, 0, 1, 2, 3, 4):
        u = u0.copy()
        for e, (q, i, j, kind) in enumerate(spec.entries):
            if kind != "log" or i != j:
                continue
            if q == "k":
                u[e] = np.log(kref[i] * 10.0**dec)
            elif q == "c":
                u[e] = np.log(0.01 * kref[i] * 10.0**dec / wmid)
            elif q == "eta":
                u[e] = np.log(0.01)
        out.append(u)
    return out


# ====================================================================== main entry
def _identify(
    coupled: FRF,
    subsystems: Sequence[FRF],
    pairs: Sequence[tuple[str, str]],
    method: str = "forward",
    band: tuple[float, float] | None = None,
    model: str = "kc",
    *,
    full: bool = False,
    noise: Any = None,
    start: str = "in-situ",
    internal: Sequence[str] | None = None,
    use_interface: bool = True,
    eiv: bool = True,
    errors: str = "profile",
    bootstrap: int = 0,
    seed: int = 0,
    huber: float = HUBER_T,
    cond_threshold: float = 1e10,
    names: Sequence[str] | None = None,
    requested: str = "kc",
) -> JointEstimate:
    """One identification with a fixed joint model (see :func:`identify_joint`)."""
    data = prepare(coupled, subsystems, pairs, band, noise, names)
    dmethod = method if method in METHODS else start
    kw = {"internal": internal, "use_interface": use_interface,
          "cond_threshold": cond_threshold}
    spec = ParamSpec(data.n, model, full)
    caught: list[warnings.WarningMessage] = []
    verd: list[PairVerdict] = []
    adequacy: Adequacy | None = None
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always", IllConditionedWarning)
        band_source = "given"
        if band is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                de_all = direct(data, dmethod, **kw)
                pre = fit_direct(data.omega, de_all.Z, de_all.Z_var, model, full, huber)
            if pre.info.unreliable or _needs_scan(spec, pre):
                band_source = "all lines (the direct estimate is unreliable)"
            else:
                mask = information_band(data.omega, de_all, pre.values, model, full, spec.size)
                band_source = "information (99 %)"
                if not np.all(mask):
                    data = data.with_band(mask)
        de = direct(data, dmethod, **kw)
        if de.freq.size < 2 * spec.size + 1:
            raise FitError(f"{de.freq.size} line(s) in the band for {spec.size} parameter(s)")
        dfit = fit_direct(data.omega, de.Z, de.Z_var, model, full, huber)
        names_u = ", ".join(f"{data.pairs[i][0]}={data.pairs[i][1]}" if i == j else
                            f"({data.pairs[i][0]}={data.pairs[i][1]}, "
                            f"{data.pairs[j][0]}={data.pairs[j][1]})"
                            for i, j in dfit.info.unreliable)
        if dfit.info.unreliable and method != "forward":
            # (for the forward method the direct fit is only its start, and the forward
            # verdicts below name the pairs whose stiffness the data do not support)
            warnings.warn(
                f"{dmethod}: no line determines Z_J of {names_u} to better than "
                f"{100 * dfit.info.max_rel_sd:.0f} %: the joint is not identifiable line by "
                "line from these data (a joint much stiffer than the interface, or FRFs "
                "dominated by noise); its direct standard errors are set to inf",
                IllConditionedWarning, stacklevel=3)
        info: dict[str, Any] = {"noise": data.noise, "band_source": band_source,
                                "direct": de.info,
                                "direct_residual_variance": dfit.residual_variance.tolist(),
                                "direct_unreliable": names_u or None}
        if "rank" in de.info:
            info["rank"] = de.info["rank"]
        values, std = dfit.values, dfit.std
        if method == "forward":
            u0 = spec.encode(values, _floors(dfit, de, model, full, data.omega))
            starts = _scan_starts(data, spec, u0, dfit) if _needs_scan(spec, dfit) else None
            fr = forward_fit(data, spec, u0, eiv=eiv, bootstrap=bootstrap, seed=seed,
                             starts=starts)
            prof = profile_stiffness(data, spec, fr, eiv)
            if prof.better is not None:
                # a constrained fit beat the optimum: it was a local one; refit from there
                fr = forward_fit(data, spec, prof.better, eiv=eiv, bootstrap=bootstrap,
                                 seed=seed)
                prof = profile_stiffness(data, spec, fr, eiv)
                info["refit_from_profile"] = True
            score = inertance_score_test(data, spec, fr, eiv, steps=True)
            src = noise_source(data.noise)
            verd = verdicts(data, spec, fr, prof, score, requested, noise_free=src == "none")
            values = fr.values
            std = {q: np.array(v, float, copy=True) for q, v in fr.std.items()}
            for v, i in zip(verd, prof.pairs):
                idx = (i, i) if full else (i,)
                std["k"][idx] = v.k_rel_std * values["k"][idx]
            p_chi, adequate = chi_square(fr, src)
            adequacy = Adequacy(
                residual_variance=fr.residual_variance, dof=float(fr.info.dof),
                chi2_p=p_chi, noise_source=src, adequate=adequate,
                inertance_score=None if score is None else float(score[0]),
                inertance_p=None if score is None else float(score[1]),
                model_requested=requested, model_used=model,
                extra={} if score is None else {
                    "inertance_estimate": np.asarray(score[6]).tolist(),
                    "inertance_cov": np.asarray(score[7]).tolist()},
                note="" if src not in ("estimated", "none") else
                ("noise-free data: no chi-square test" if src == "none" else
                 "noise estimated from the data: the chi-square test is indicative only"))
            if not adequate:
                warnings.warn(
                    f"forward fit: the residual is {fr.residual_variance:.3g} times the noise "
                    f"variance (chi-square p = {p_chi:.2g}): the {model} joint model (or the "
                    "noise model) does not explain the data; the standard errors are scaled "
                    "up accordingly", IllConditionedWarning, stacklevel=3)
            for v in verd:
                if not v.identifiable:
                    warnings.warn(f"joint {v.a}={v.b}: not identifiable: {v.reason}",
                                  IllConditionedWarning, stacklevel=3)
            info.update({"residual_variance": fr.residual_variance, "converged": fr.converged,
                         "iterations": fr.iterations, "eiv": eiv, "forward": fr.info,
                         "cov_u": fr.cov_u.tolist(), "parameters": spec.labels(data.pairs),
                         "u": fr.u.tolist(), "Y_fit": fr.Y_fit,
                         "subsystem_snr": fr.info.subsystem_snr,
                         "first_order_std": fr.std,
                         "profile_deviance": prof.D.tolist()})
            info["bootstrap"] = fr.bootstrap
            info["errors"] = errors
            if errors == "bootstrap" and fr.bootstrap is not None:
                std = fr.bootstrap.std
        else:
            info["errors"] = "direct fit (weighted residuals)"
            info["residual_variance"] = float(np.nanmean(dfit.residual_variance))
            verd = _direct_verdicts(data, dfit, full)
        caught = list(rec)
    msgs = []
    for w in caught:
        msgs.append(str(w.message))
        warnings.warn(w.message, stacklevel=3)
    info["warnings"] = msgs
    freq = data.freq
    info = JointInfo(**info)
    return JointEstimate(
        pairs=list(data.pairs), method=method, model=model, full=full, values=values, std=std,
        freq=freq, Z=de.Z, Z_var=de.Z_var, weights=dfit.weights, cond=de.cond,
        band=(float(freq[0]), float(freq[-1])), direct_method=dmethod,
        direct_values=dfit.values, direct_std=dfit.std, info=info, verdicts=verd,
        adequacy=adequacy)


def _direct_verdicts(data: JointData, dfit, full: bool) -> list[PairVerdict]:
    """Verdicts of a direct method: a pair is identifiable when some lines determine its
    ``Z_J`` (:func:`~fbslab.joint.fit.fit_direct`) and k to ``MAX_REL_STD``."""
    from .diagnostics import MAX_REL_STD

    bad = {i for i, j in dfit.info.unreliable if i == j}
    out = []
    for i, (a, b) in enumerate(data.pairs):
        idx = (i, i) if full else (i,)
        k, sk = float(dfit.values["k"][idx]), float(dfit.std["k"][idx])
        rel = sk / abs(k) if k != 0 else np.inf
        reason = None
        if i in bad:
            reason = ("no line determines Z_J to the direct fit's precision: the coupled FRFs "
                      "hardly depend on this joint (much stiffer or softer than the structure "
                      "around it), or the FRFs are dominated by noise")
        elif k <= 0:
            reason = f"the direct estimate of k is {k:.3g} <= 0"
        elif not rel <= MAX_REL_STD:
            reason = f"k is determined to {100 * rel:.0f} % only"
        out.append(PairVerdict(a, b, reason is None, reason, rel, rel, 1.0,
                               (k - 2 * sk, k + 2 * sk), float("nan"), float("nan")))
    return out


def identify_joint(
    coupled: FRF,
    subsystems: Sequence[FRF],
    pairs: Sequence[tuple[str, str]],
    method: str = "forward",
    band: tuple[float, float] | None = None,
    model: str = "kc",
    *,
    full: bool = False,
    noise: Any = None,
    start: str = "in-situ",
    internal: Sequence[str] | None = None,
    use_interface: bool = True,
    eiv: bool = True,
    errors: str = "profile",
    bootstrap: int = 0,
    seed: int = 0,
    huber: float = HUBER_T,
    cond_threshold: float = 1e10,
    names: Sequence[str] | None = None,
) -> JointEstimate:
    """Identify the joint between two subsystems from the coupled and subsystem FRFs.

    Parameters
    ----------
    coupled : FRF
        FRFs of the assembly: the interface DOFs of both sides as outputs and inputs (in-situ,
        decoupling, forward); the transfer block across the joint (transfer); internal DOFs
        (extended).
    subsystems : sequence of FRF
        FRFs of the free subsystems (same lines as ``coupled``), each holding its interface
        DOFs as outputs and inputs (and, for the extended method, internal DOFs as outputs).
    pairs : sequence of (a, b)
        The joint's DOF pairs, ``a`` on one side (e.g. ``"A.theta22"``) and ``b`` on the other
        (``"B.theta31"``); DESIGN.md sign convention.
    method : str
        ``"forward"`` (default: maximum-likelihood model updating, errors in all FRFs) or a
        direct method ``"in-situ"``, ``"transfer"``, ``"decoupling"``, ``"extended"``
        (:mod:`fbslab.joint.methods`) followed by the robust weighted fit.
    band : (fmin, fmax), optional
        Hz. Default: the information band (module docstring).
    model : {"kc", "kcm", "hysteretic", "auto"}
        ``k + i w c``, ``k + i w c - w^2 m`` or ``k (1 + i eta)``; ``"auto"`` (forward method):
        kc, refitted as kcm when the score test finds a significant inertance
        (:mod:`fbslab.joint.diagnostics`; ``adequacy.model_used`` says which).
    full : bool
        Identify full symmetric joint matrices (K, C, ...) instead of one value per pair.
    noise : None, float or "estimate"
        Noise variances of the FRFs (:func:`fbslab.joint.problem.noise_variance`).
    start : str
        Direct method that starts the forward fit (default "in-situ").
    internal, use_interface
        Extended method: internal DOFs to use, and whether the interface rows are used too.
    eiv : bool
        Forward fit: errors in the subsystem FRFs too (default). False gives classical model
        updating (subsystem FRFs taken as exact; biased, error bars too small under noise).
    errors : {"profile", "bootstrap"}
        Which standard errors go to ``std``: the profile-likelihood (Jacobian) ones, or the
        parametric bootstrap (then ``bootstrap`` defaults to 40 replicates).
    bootstrap : int
        Parametric bootstrap replicates of the forward fit (0: none).
    seed : int
        Seed of the bootstrap.
    huber : float
        Huber constant of the direct fit (``inf``: plain weighted least squares).
    cond_threshold : float
        Condition number above which lines raise an :class:`IllConditionedWarning`.
    names : sequence of str, optional
        Names of the coupled FRF then the subsystems, for messages (e.g. file names).

    Returns
    -------
    JointEstimate
        With the forward method, ``k_std`` is the profile-likelihood standard error, and
        ``verdicts`` (per pair: ``identifiable``, ``reason``, ...) and ``adequacy`` (chi-square,
        inertance test) hold the diagnostics of :mod:`fbslab.joint.diagnostics`; a pair whose
        stiffness the data do not support raises an :class:`IllConditionedWarning` naming it.

    Raises
    ------
    ValidationError, LabelError
        Bad input (named).
    SingularInterfaceError
        The identification problem is singular on every line, or the extended interface does
        not observe the interface DOFs.
    FitError
        Too few lines, or parameters not identifiable.
    """
    if method not in ALL_METHODS:
        raise ValidationError(f"method: unknown {method!r}; expected one of "
                              f"{', '.join(ALL_METHODS)}")
    if start not in METHODS:
        raise ValidationError(f"start: unknown direct method {start!r}; expected one of "
                              f"{', '.join(METHODS)}")
    if model not in MODELS + ("auto",):
        raise ValidationError(f"model: unknown {model!r}; expected one of "
                              f"{', '.join(MODELS + ('auto',))}")
    if model == "auto" and method != "forward":
        raise ValidationError("model='auto' needs method='forward' (it tests the kc fit for "
                              "an inertance)")
    if errors not in ERRORS:
        raise ValidationError(f"errors: unknown {errors!r}; expected one of {', '.join(ERRORS)}")
    if isinstance(bootstrap, bool) or not isinstance(bootstrap, int | np.integer) or bootstrap < 0:
        raise ValidationError(f"bootstrap: expected an integer >= 0, got {bootstrap!r}")
    if errors == "bootstrap":
        if method != "forward":
            raise ValidationError("errors='bootstrap' needs method='forward'")
        bootstrap = bootstrap or 40
    kw: dict[str, Any] = {
        "method": method, "band": band, "full": full, "noise": noise, "start": start,
        "internal": internal, "use_interface": use_interface, "eiv": eiv, "errors": errors,
        "bootstrap": bootstrap, "seed": seed, "huber": huber,
        "cond_threshold": cond_threshold, "names": names}
    if model != "auto":
        return _identify(coupled, subsystems, pairs, model=model, requested=model, **kw)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        est = _identify(coupled, subsystems, pairs, model="kc", requested="auto", **kw)
    ad = est.adequacy
    p_all = [ad.inertance_p] if ad is not None and ad.inertance_p is not None else []
    p_all += [v.inertance_p for v in est.verdicts if v.inertance_p is not None]
    if not p_all or not min(p_all) < INERTANCE_ALPHA:
        for w in rec:
            warnings.warn(w.message, stacklevel=2)
        return est
    kcm = _identify(coupled, subsystems, pairs, model="kcm", requested="auto", **kw)
    if kcm.adequacy is not None:
        kcm.adequacy = replace(
            kcm.adequacy, inertance_score=ad.inertance_score, inertance_p=ad.inertance_p,
            note=(kcm.adequacy.note + "; " if kcm.adequacy.note else "") +
            f"kcm chosen: the score test of an inertance on the kc fit gives p = "
            f"{min(p_all):.2g} < {INERTANCE_ALPHA:g}")
    return kcm
