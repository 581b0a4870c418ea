"""Sensitivity-based model updating of lumped models (Mottershead & Friswell's classic method).

A **family** maps named parameters to one or several :class:`~fbslab.models.LumpedModel`
(``params -> model`` or ``params -> {key: model}``): a spring network's springs and masses
(:func:`network_family`), the reducer's named parameters by their dotted path in
``reducer.toml`` (:func:`reducer_family`), or any callable. **Targets** are natural
frequencies (:class:`ModalTarget`, modes paired by MAC when shapes are given, by order
otherwise, or by a caller's rule) and FRFs (:class:`FRFTarget`, log-magnitude or complex on
chosen lines). :func:`update` fits the parameters, in log-parameters ``theta = ln p`` (so they
stay positive) within bounds, with Gaussian priors on ``theta`` as Tikhonov rows, by a
trust-region Gauss-Newton (Levenberg-Marquardt type, with bounds: scipy's ``least_squares``
``"trf"``, Branch, Coleman & Li, SIAM J. Sci. Comput. 21, 1999) on exact sensitivities:

* eigenvalues ``lambda_r = omega_r^2`` of ``K phi = lambda M phi`` with mass-normalised
  ``phi_r`` (``phi^T M phi = I``): ``d lambda_r / dp = phi_r^T (dK/dp - lambda_r dM/dp) phi_r``
  (Fox & Kapoor, AIAA J. 6, 1968), ``d f_r / dp = (d lambda_r / dp) / (8 pi^2 f_r)``;
* FRFs ``H = Z^-1``, ``Z = K + i omega C - omega^2 M``: ``dH/dp = -H (dZ/dp) H``.

The matrix derivatives ``dK/dp``, ``dM/dp``, ``dC/dp`` come from the family's matrices only,
never from eigenvalues: for a parameter declared ``linear`` (the matrices are affine in it,
as masses, springs and element stiffnesses are) the secant ``(X(2p) - X(p)) / p``, which is
exact up to round-off; otherwise a central difference of the matrices with relative step
``1e-5`` (truncation error about 1e-10 relative).

The result (:class:`UpdateResult`) carries the parameters with their standard errors (from
the weighted Jacobian ``J`` at the solution: ``Cov(theta) = (J^T J)^-1``, the targets' stated
uncertainties taken as known), the correlation matrix, and an identifiability report: the
singular values of ``J`` and the parameter combinations (right singular vectors) that the
targets cannot separate.

What the standard errors include: the targets' stated deviations only. For modes fitted to
measured FRFs (:meth:`ModalTarget.from_modal_model`) those are the fit's own standard errors
(:mod:`fbslab.modal.uncertainty`, propagated from the FRF noise); a model-form error (what the
family cannot represent) is added in quadrature with ``ModalTarget.model_rel_std``. The
covariance is not scaled by the reduced chi-square unless asked (``scale_covariance=True``:
the Birge ratio, for deviations known only up to a factor); the chi-square, its degrees of
freedom and p-value are reported (:attr:`UpdateResult.chi2`) as the check of the stated
deviations and of the model form. Measured (``benchmarks/updating_coverage.py``): a 6-DOF
network in two mass configurations, modes fitted to FRFs with 1 % noise, 8 stiffnesses
updated from +-30 %: the truth within 2 reported errors in about 95 % of (seed, parameter)
cases, z-scores of standard deviation 1.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
import scipy.linalg as sla
import scipy.stats
from scipy.optimize import least_squares, linear_sum_assignment

from .errors import ConfigError, FitError, ValidationError
from .frf import FRF, QUANTITIES
from .models import LumpedModel

__all__ = [
    "Parameter",
    "ModelFamily",
    "ModalTarget",
    "FRFTarget",
    "UpdateResult",
    "update",
    "eigen_sensitivities",
    "network_family",
    "reducer_family",
    "reducer_values",
    "reducer_mode_kinds",
    "pair_by_kind",
]

#: Relative step of the central difference of the matrices for non-linear parameters.
REL_STEP = 1e-5


# ============================================================================ parameters
@dataclass(frozen=True)
class Parameter:
    """One updating parameter (SI units of the family).

    Attributes
    ----------
    name : str
        Name the family knows it by (a dotted path for the reducer, ``"k0_1"`` for a network).
    start : float
        Starting value (> 0).
    lower, upper : float
        Bounds (``0 <= lower < upper``); the start must lie within them.
    prior_std : float or None
        Standard deviation of a Gaussian prior on ``ln p`` (about a relative standard
        deviation); None: no prior.
    prior_mean : float or None
        Mean of the prior (value of ``p``); default the start.
    linear : bool
        The matrices are affine in ``p`` (exact secant derivative); False: central
        difference of the matrices.
    """

    name: str
    start: float
    lower: float = 0.0
    upper: float = math.inf
    prior_std: float | None = None
    prior_mean: float | None = None
    linear: bool = True

    def __post_init__(self) -> None:
        for what, val in (("start", self.start), ("lower", self.lower), ("upper", self.upper)):
            if isinstance(val, bool) or not isinstance(val, int | float | np.floating | np.integer):
                raise ConfigError(f"parameter {self.name!r}: {what} is not a number ({val!r})")
        if not (math.isfinite(self.start) and self.start > 0):
            raise ConfigError(f"parameter {self.name!r}: start must be finite and > 0, "
                              f"got {self.start!r}")
        if not (self.lower >= 0 and self.upper > self.lower) or math.isnan(self.upper):
            raise ConfigError(f"parameter {self.name!r}: bounds [{self.lower:g}, {self.upper:g}] "
                              "must satisfy 0 <= lower < upper")
        if not self.lower <= self.start <= self.upper:
            raise ConfigError(f"parameter {self.name!r}: bounds [{self.lower:g}, {self.upper:g}] "
                              f"exclude the start {self.start:g}")
        if self.prior_std is not None and not (math.isfinite(self.prior_std)
                                               and self.prior_std > 0):
            raise ConfigError(f"parameter {self.name!r}: prior_std must be finite and > 0, "
                              f"got {self.prior_std!r}")
        if self.prior_mean is not None and not (math.isfinite(self.prior_mean)
                                                and self.prior_mean > 0):
            raise ConfigError(f"parameter {self.name!r}: prior_mean must be finite and > 0, "
                              f"got {self.prior_mean!r}")


Build = Callable[[Mapping[str, float]], "LumpedModel | Mapping[str, LumpedModel]"]


class ModelFamily:
    """A parametrised family of lumped models: ``values -> {key: LumpedModel}``.

    Parameters
    ----------
    build : callable
        ``build(values)`` with ``values`` a mapping of every parameter name (known to the
        family) to a float; returns a LumpedModel (key ``"model"``) or a mapping of them.
    parameters : sequence of Parameter
        The family's parameters with their default start and bounds (:meth:`select` picks
        the ones to update; the others stay at their start value).
    name : str
    """

    def __init__(self, build: Build, parameters: Sequence[Parameter], name: str = "family"):
        self._build = build
        self.name = name
        self.parameters: dict[str, Parameter] = {}
        for p in parameters:
            if not isinstance(p, Parameter):
                raise ValidationError(f"{name}: parameters must be Parameter objects, got {p!r}")
            if p.name in self.parameters:
                raise ValidationError(f"{name}: parameter {p.name!r} given twice")
            self.parameters[p.name] = p

    @property
    def names(self) -> list[str]:
        return list(self.parameters)

    def defaults(self) -> dict[str, float]:
        return {n: p.start for n, p in self.parameters.items()}

    def models(self, values: Mapping[str, float] | None = None) -> dict[str, LumpedModel]:
        """The family's models at ``values`` (missing names at their default)."""
        vals = self.defaults()
        for k, v in (values or {}).items():
            if k not in self.parameters:
                raise ValidationError(f"{self.name}: unknown parameter {k!r} (known: "
                                      f"{', '.join(self.names)})")
            vals[k] = float(v)
        out = self._build(vals)
        if isinstance(out, LumpedModel):
            return {"model": out}
        return dict(out)

    def __call__(self, values: Mapping[str, float] | None = None) -> dict[str, LumpedModel]:
        return self.models(values)

    def select(self, names: Sequence[str] | None = None,
               **changes: Mapping[str, Any]) -> list[Parameter]:
        """The parameters ``names`` (default all), each with fields replaced by
        ``changes[name]`` (e.g. ``{"lower": 1e7, "upper": 1e9}``). Unknown names raise
        :class:`ValidationError` naming them."""
        names = self.names if names is None else list(names)
        out = []
        for n in names:
            if n not in self.parameters:
                raise ValidationError(f"{self.name}: unknown parameter {n!r} (known: "
                                      f"{', '.join(self.names)})")
            p = self.parameters[n]
            out.append(Parameter(**{**p.__dict__, **dict(changes.get(n, {}))}))
        return out


# ============================================================================ targets
@dataclass
class ModalTarget:
    """Measured (or published) natural frequencies of one model of the family.

    Attributes
    ----------
    frequencies_hz : sequence of float, shape (n_t,)
        Target natural frequencies in Hz (0 for a rigid-body mode: paired with the model's
        rigid-body modes, no residual).
    std_hz : float or sequence, optional
        Standard deviation of each frequency in Hz (default ``rel_std * f``).
    rel_std : float
        Relative standard deviation used when ``std_hz`` is None (default 1 %).
    model : str
        Key of the model in the family's output (``"model"`` for a single model).
    shapes : array_like, shape (n_labels, n_t), optional
        Measured mode shapes at ``labels`` (real or complex): pairing by MAC.
    labels : sequence of str, optional
        DOF labels of the rows of ``shapes``.
    pairing : {"auto", "order", "mac"} or callable
        ``"order"``: the k-th elastic target to the k-th elastic model mode (ascending);
        ``"mac"``: Hungarian assignment on ``1 - MAC``; ``"auto"``: MAC if shapes are given;
        a callable ``pairing(model, f_hz, phi, target_hz) -> indices`` (one elastic model
        mode index per elastic target) for a caller's rule (e.g. :func:`pair_by_kind`).
    min_mac : float
        A MAC-paired target whose MAC with its model mode is below this at the solution has
        no pair (error; at the start, far from the solution, close modes may be mixed: the
        assignment alone pairs them).
    name : str, optional
        Label of the target in the tables (default the model key).
    model_rel_std : float
        Relative standard deviation of the model-form error (what the family cannot
        represent: discretisation, non-proportional damping, joints), added in quadrature:
        the weight of mode r is ``1 / (std_hz_r^2 + (model_rel_std f_r)^2)``. Default 0 (the
        family is the true model form), which is right only when it is.
    """

    frequencies_hz: Sequence[float]
    std_hz: float | Sequence[float] | None = None
    rel_std: float = 0.01
    model: str = "model"
    shapes: Any = None
    labels: Sequence[str] | None = None
    pairing: str | Callable[..., Any] = "auto"
    min_mac: float = 0.5
    name: str | None = None
    model_rel_std: float = 0.0

    def __post_init__(self) -> None:
        name = self.name or self.model
        f = np.asarray(self.frequencies_hz, dtype=float)
        if f.ndim != 1 or f.size == 0 or not np.all(np.isfinite(f)) or np.any(f < 0):
            raise ValidationError(f"target {name}: frequencies_hz must be a non-empty 1-D array "
                                  f"of finite values >= 0, got {self.frequencies_hz!r}")
        self.frequencies_hz = f
        if self.std_hz is None:
            std = self.rel_std * f
        else:
            std = np.broadcast_to(np.asarray(self.std_hz, dtype=float), f.shape).copy()
        el = f > 0
        if not np.all(np.isfinite(std[el])) or np.any(std[el] <= 0):
            raise ValidationError(f"target {name}: std_hz must be finite and > 0 for every "
                                  f"nonzero frequency, got {std.tolist()}")
        mrs = self.model_rel_std
        if isinstance(mrs, bool) or not isinstance(mrs, int | float | np.floating) \
                or not (math.isfinite(mrs) and mrs >= 0):
            raise ValidationError(f"target {name}: model_rel_std must be finite and >= 0, "
                                  f"got {mrs!r}")
        self.std_hz = std
        if self.shapes is not None:
            s = np.asarray(self.shapes)
            if s.ndim != 2 or s.shape[1] != f.size:
                raise ValidationError(f"target {name}: shapes must be (n_labels, {f.size}), "
                                      f"got {s.shape}")
            if self.labels is None or len(self.labels) != s.shape[0]:
                raise ValidationError(f"target {name}: shapes need {s.shape[0]} labels")
            self.shapes = s
        if self.pairing == "auto":
            self.pairing = "mac" if self.shapes is not None else "order"
        if self.pairing == "mac" and self.shapes is None:
            raise ValidationError(f"target {name}: pairing by MAC needs shapes")
        if not callable(self.pairing) and self.pairing not in ("order", "mac"):
            raise ValidationError(f"target {name}: pairing {self.pairing!r} unknown "
                                  "(auto, order, mac or a callable)")

    @property
    def label(self) -> str:
        return self.name or self.model

    @property
    def total_std_hz(self) -> np.ndarray:
        """``sqrt(std_hz^2 + (model_rel_std f)^2)`` in Hz, shape (n_t,): the standard
        deviation that weights each mode's residual."""
        f = np.asarray(self.frequencies_hz)
        return np.sqrt(np.asarray(self.std_hz) ** 2 + (self.model_rel_std * f) ** 2)

    @classmethod
    def from_modal_model(cls, modal: Any, model: str = "model", *,
                         std_hz: float | Sequence[float] | None = None,
                         modes: Sequence[int] | None = None, pairing: str | Callable[..., Any]
                         = "auto", min_mac: float = 0.5, model_rel_std: float = 0.0,
                         name: str | None = None) -> ModalTarget:
        """The modes fitted to measured FRFs (:func:`fbslab.modal.fit`) as a target.

        Parameters
        ----------
        modal : fbslab.modal.ModalModel
            Fitted modal model: its undamped natural frequencies ``|lambda_r| / 2 pi`` (Hz)
            are the targets (the eigenfrequencies of ``K phi = lambda M phi`` exactly when
            the damping is classical), its complex shapes at :attr:`~ModalModel.dofs` (when
            the measured block holds a driving point) pair the modes by MAC.
        model : str
            Key of the family's model the FRFs were measured on.
        std_hz : float or sequence, optional
            Standard deviation of each frequency in Hz; default the fit's own standard
            errors ``modal.natural_frequencies_std_hz`` (propagated from the FRF noise by
            the fit; a :class:`ValidationError` if the modal model has none).
        modes : sequence of int, optional
            Indices of the fitted modes to use (default all).
        pairing, min_mac, model_rel_std, name
            As for :class:`ModalTarget`.
        """
        f = np.asarray(modal.frequencies_hz, dtype=float)
        idx = np.arange(f.size) if modes is None else np.asarray(modes, dtype=int)
        if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= f.size:
            raise ValidationError(f"target {name or model}: modes must index the "
                                  f"{f.size} fitted modes 0..{f.size - 1}, got {modes!r}")
        if std_hz is None:
            sd = getattr(modal, "natural_frequencies_std_hz", None)
            if sd is None:
                raise ValidationError(f"target {name or model}: the modal model carries no "
                                      "standard errors of its frequencies; pass std_hz")
            sd = np.asarray(sd, dtype=float)[idx]
            bad = np.flatnonzero(~(np.isfinite(sd) & (sd > 0)))
            if bad.size:
                j = int(idx[bad[0]])
                raise ValidationError(f"target {name or model}: fitted mode {j + 1} "
                                      f"({f[j]:g} Hz) has no standard error (the fit does not "
                                      "trust it); pass std_hz or leave it out with modes=")
        else:
            sd = np.broadcast_to(np.asarray(std_hz, dtype=float), f.shape)[idx]
        shapes = None if modal.shapes is None else np.asarray(modal.shapes)[:, idx]
        return cls(f[idx], std_hz=sd, model=model, shapes=shapes,
                   labels=None if shapes is None else list(modal.dofs), pairing=pairing,
                   min_mac=min_mac, name=name, model_rel_std=model_rel_std)


@dataclass
class FRFTarget:
    """Measured FRFs of one model of the family, on chosen lines.

    Attributes
    ----------
    frf : FRF
        Measured FRFs (any quantity; the model's FRFs are converted to it).
    model : str
        Key of the model in the family's output.
    kind : {"log-magnitude", "complex"}
        Residual ``(ln|H_model| - ln|H|) / std`` or ``(H_model - H) / (std |H|)`` (real and
        imaginary parts), per line and FRF entry.
    std : float
        Standard deviation of ``ln|H|`` (log-magnitude) or of ``|dH| / |H|`` per part
        (complex): about the relative noise level of the measurement.
    lines : array_like of int, optional
        Indices of the lines to use (default all; e.g. around resonances).
    name : str, optional
    """

    frf: FRF
    model: str = "model"
    kind: str = "log-magnitude"
    std: float = 0.01
    lines: Any = None
    name: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.frf, FRF):
            raise ValidationError(f"FRF target {self.label}: frf must be an FRF")
        if self.kind not in ("log-magnitude", "complex"):
            raise ValidationError(f"FRF target {self.label}: kind {self.kind!r} unknown "
                                  "(log-magnitude or complex)")
        if not (math.isfinite(self.std) and self.std > 0):
            raise ValidationError(f"FRF target {self.label}: std must be finite and > 0")
        n = self.frf.freq.size
        idx = np.arange(n) if self.lines is None else np.asarray(self.lines, dtype=int)
        if idx.ndim != 1 or idx.size == 0 or idx.min() < 0 or idx.max() >= n:
            raise ValidationError(f"FRF target {self.label}: lines must index 0..{n - 1}")
        if np.any(self.frf.freq[idx] <= 0):
            raise ValidationError(f"FRF target {self.label}: lines at 0 Hz cannot be fitted")
        self.lines = idx

    @property
    def label(self) -> str:
        return self.name or f"FRF {self.model}"


# ============================================================================ sensitivities
def _elastic(model: LumpedModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Eigenvalues ``lambda`` (rad^2/s^2), frequencies (Hz) and mass-normalised shapes of the
    elastic modes (ascending), and the number of rigid-body modes."""
    lam, phi = sla.eigh(model.K, model.M)
    tol = 1e-9 * max(float(np.abs(lam).max()), 1e-300)
    el = lam > tol
    lam, phi = lam[el], phi[:, el]
    return lam, np.sqrt(lam) / (2 * np.pi), phi, int((~el).sum())


def eigen_sensitivities(phi: np.ndarray, lam: np.ndarray, dK: np.ndarray, dM: np.ndarray
                        ) -> np.ndarray:
    """``d lambda_r = phi_r^T (dK - lambda_r dM) phi_r`` for mass-normalised shapes.

    Parameters
    ----------
    phi : ndarray, shape (n, n_m)
        Mass-normalised real modes (``phi^T M phi = I``).
    lam : ndarray, shape (n_m,)
        Eigenvalues ``omega^2`` (rad^2/s^2).
    dK, dM : ndarray, shape (n_p, n, n)
        Derivatives of K and M with respect to each parameter.

    Returns
    -------
    ndarray, shape (n_m, n_p)
        ``d lambda_r / d p_i`` (Fox & Kapoor 1968). For a repeated eigenvalue the derivative
        is that of the chosen basis (exact when the parameter acts alike on the cluster).
    """
    a = np.einsum("ir,pij,jr->rp", phi, dK, phi)
    b = np.einsum("ir,pij,jr->rp", phi, dM, phi)
    return a - lam[:, None] * b


def _mac(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MAC between the columns of ``a`` (n, p) and ``b`` (n, q): ``|a^H b|^2 / (|a|^2 |b|^2)``."""
    num = np.abs(a.conj().T @ b) ** 2
    den = np.einsum("ij,ij->j", a.conj(), a).real[:, None] * np.einsum("ij,ij->j", b.conj(),
                                                                      b).real[None, :]
    return num / np.maximum(den, 1e-300)


def pair_by_kind(kinds: Sequence[str], classify: Callable[[LumpedModel, np.ndarray], Any]
                 ) -> Callable[..., np.ndarray]:
    """A pairing rule: targets of each kind paired by order with the model modes of that kind.

    Parameters
    ----------
    kinds : sequence of str, one per elastic target mode (in the target's order)
    classify : callable ``classify(model, phi) -> kinds`` of the model's elastic modes
        (``phi``: mass-normalised shapes, shape (n, n_modes), ascending frequency).
    """
    kinds = list(kinds)

    def pairing(model: LumpedModel, f_hz: np.ndarray, phi: np.ndarray, target_hz: np.ndarray
                ) -> np.ndarray:
        if len(kinds) != target_hz.size:
            raise ValidationError(f"pairing: {len(kinds)} kinds for {target_hz.size} target "
                                  "modes")
        mk = np.asarray(classify(model, phi))
        out = np.full(target_hz.size, -1)
        for kind in dict.fromkeys(kinds):
            t_idx = [j for j, k in enumerate(kinds) if k == kind]
            t_sorted = sorted(t_idx, key=lambda j: target_hz[j])
            m_idx = np.flatnonzero(mk == kind)
            for r, j in enumerate(t_sorted):
                out[j] = m_idx[r] if r < m_idx.size else -1
        return out

    return pairing


# ============================================================================ the problem
class _Problem:
    """Residuals and their exact Jacobian in log-parameters, cached per theta."""

    def __init__(self, family: ModelFamily, params: Sequence[Parameter],
                 targets: Sequence[ModalTarget | FRFTarget]):
        self.family, self.params, self.targets = family, list(params), list(targets)
        self.names = [p.name for p in self.params]
        self.fixed = {k: v for k, v in family.defaults().items() if k not in self.names}
        self._cache: tuple[bytes, Any] | None = None
        models = self.models(np.log([p.start for p in self.params]))
        for t in self.targets:
            if t.model not in models:
                raise ValidationError(f"target {t.label}: the family has no model {t.model!r} "
                                      f"(models: {', '.join(models)})")
            if isinstance(t, ModalTarget) and t.shapes is not None:
                models[t.model].index(list(t.labels))  # LabelError naming an unknown label
            if isinstance(t, FRFTarget):
                models[t.model].index(list(t.frf.outputs) + list(t.frf.inputs))
        self.priors = [(j, math.log(p.prior_mean or p.start), p.prior_std)
                       for j, p in enumerate(self.params) if p.prior_std is not None]

    def values(self, theta: np.ndarray) -> dict[str, float]:
        return {**self.fixed, **{n: float(v) for n, v in zip(self.names, np.exp(theta))}}

    def models(self, theta: np.ndarray) -> dict[str, LumpedModel]:
        return self.family.models(self.values(theta))

    def _derivatives(self, theta: np.ndarray, base: dict[str, LumpedModel]):
        """``dX/dtheta_i = p_i dX/dp_i`` for X = K, M, C of every model: {key: (dK, dM, dC)}."""
        keys = list(base)
        out = {k: [np.zeros((len(self.params), base[k].n_dof, base[k].n_dof)) for _ in range(3)]
               for k in keys}
        for i, par in enumerate(self.params):
            if par.linear:
                th = theta.copy()
                th[i] += math.log(2.0)  # p -> 2 p: X(2p) - X(p) = p dX/dp, exact if affine
                up, lo, scale = self.models(th), base, 1.0
            else:
                th_u, th_l = theta.copy(), theta.copy()
                th_u[i] += REL_STEP
                th_l[i] -= REL_STEP
                up, lo, scale = self.models(th_u), self.models(th_l), 1.0 / (2 * REL_STEP)
            for k in keys:
                for j, attr in enumerate(("K", "M", "C")):
                    out[k][j][i] = scale * (getattr(up[k], attr) - getattr(lo[k], attr))
        return out

    def evaluate(self, theta: np.ndarray, jacobian: bool = True, strict: bool = False
                 ) -> dict[str, Any]:
        """Residuals, Jacobian and the paired modes at ``theta``; ``strict``: a MAC-paired
        target below ``min_mac`` is an error (at the solution; at the start and during the
        iterations the modes of a model far from the targets may be rotated among close
        modes, and are simply paired by the assignment)."""
        key = theta.tobytes()
        if not strict and self._cache is not None and self._cache[0] == key and (
                self._cache[1]["J"] is not None or not jacobian):
            return self._cache[1]
        models = self.models(theta)
        derivs = self._derivatives(theta, models) if jacobian else None
        rows, jrows, modal = [], [], []
        for t in self.targets:
            m = models[t.model]
            if isinstance(t, ModalTarget):
                r, J, info = self._modal(t, m, None if derivs is None else derivs[t.model],
                                         strict)
                modal.append(info)
            else:
                r, J = self._frf(t, m, None if derivs is None else derivs[t.model])
            rows.append(r)
            jrows.append(J)
        for j, mu, sd in self.priors:
            rows.append(np.array([(theta[j] - mu) / sd]))
            if jacobian:
                e = np.zeros((1, theta.size))
                e[0, j] = 1.0 / sd
                jrows.append(e)
        res = {"r": np.concatenate(rows),
               "J": np.vstack(jrows) if jacobian else None, "modal": modal, "models": models}
        self._cache = (key, res)
        return res

    def _pair(self, t: ModalTarget, model: LumpedModel, f: np.ndarray, phi: np.ndarray,
              n_rigid: int, strict: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices of the elastic targets and of their model modes, and the MAC (or NaN)."""
        tf = t.frequencies_hz
        n_zero = int((tf == 0).sum())
        if n_zero > n_rigid:
            j = int(np.flatnonzero(tf == 0)[n_rigid])
            raise ValidationError(f"target {t.label} mode {j + 1} (0 Hz): no model mode pairs "
                                  f"with it ({model.name} has {n_rigid} rigid-body modes)")
        el = np.flatnonzero(tf > 0)
        mac = np.full(el.size, np.nan)
        if callable(t.pairing):
            idx = np.asarray(t.pairing(model, f, phi, tf[el]), dtype=int)
            if idx.shape != el.shape:
                raise ValidationError(f"target {t.label}: the pairing rule returned "
                                      f"{idx.size} indices for {el.size} modes")
        elif t.pairing == "order":
            order = el[np.argsort(tf[el], kind="stable")]
            idx_sorted = np.arange(order.size)
            idx = np.empty(el.size, dtype=int)
            pos = {j: k for k, j in enumerate(el)}
            for rank, j in enumerate(order):
                idx[pos[j]] = idx_sorted[rank] if rank < f.size else -1
        else:
            rows = model.index(list(t.labels))
            M = _mac(np.asarray(t.shapes)[:, el], phi[rows])
            r, c = linear_sum_assignment(1.0 - M)
            idx = np.full(el.size, -1)
            idx[r] = c
            got = np.full(el.size, 0.0)
            got[r] = M[r, c]
            mac = got
            if strict:
                idx[got < t.min_mac] = -1
        bad = np.flatnonzero((idx < 0) | (idx >= f.size))
        if bad.size:
            j = int(el[bad[0]])
            extra = (f" (best MAC {mac[bad[0]]:.2f} < min_mac {t.min_mac:g})"
                     if t.pairing == "mac" else f" ({model.name} has {f.size} elastic modes)")
            raise ValidationError(f"target {t.label} mode {j + 1} ({tf[j]:g} Hz): no model mode "
                                  f"pairs with it{extra}")
        if np.unique(idx).size != idx.size:
            raise ValidationError(f"target {t.label}: two target modes pair with one model mode")
        return el, idx, mac

    def _modal(self, t: ModalTarget, model: LumpedModel, d, strict: bool = False):
        lam, f, phi, n_rigid = _elastic(model)
        el, idx, mac = self._pair(t, model, f, phi, n_rigid, strict)
        sd = t.total_std_hz[el]
        r = (f[idx] - t.frequencies_hz[el]) / sd
        J = None
        if d is not None:
            dlam = eigen_sensitivities(phi[:, idx], lam[idx], d[0], d[1])  # d lambda / d theta
            J = dlam / (8 * np.pi**2 * f[idx])[:, None] / sd[:, None]
        info = {"target": t, "elastic": el, "model_hz": f[idx], "mac": mac,
                "n_model_modes": f.size}
        return r, J, info

    def _frf(self, t: FRFTarget, model: LumpedModel, d):
        freq = t.frf.freq[t.lines]
        w = 2 * np.pi * freq
        o = model.index(list(t.frf.outputs))
        i = model.index(list(t.frf.inputs))
        Z = model.dynamic_stiffness(w)
        n = model.n_dof
        E = np.zeros((n, o.size + i.size))
        E[o, np.arange(o.size)] = 1.0
        E[i, o.size + np.arange(i.size)] = 1.0
        X = np.linalg.solve(Z, np.broadcast_to(E, (w.size, n, E.shape[1])).astype(complex))
        Xo, Xi = X[:, :, :o.size], X[:, :, o.size:]  # Z symmetric: H[o, :] = Xo^T
        H = Xi[:, o, :]
        q = QUANTITIES[t.frf.quantity]
        fac = (1j * w) ** q
        Hm = H * fac[:, None, None]
        Ht = t.frf.data[t.lines]
        if t.kind == "log-magnitude":
            r = ((np.log(np.abs(Hm)) - np.log(np.abs(Ht))) / t.std).ravel()
        else:
            dr = (Hm - Ht) / (t.std * np.abs(Ht))
            r = np.concatenate([dr.real.ravel(), dr.imag.ravel()])
        J = None
        if d is not None:
            dK, dM, dC = d
            cols = []
            for p in range(dK.shape[0]):
                dZ = dK[p][None] + 1j * w[:, None, None] * dC[p][None] \
                    - (w**2)[:, None, None] * dM[p][None]
                dH = -np.einsum("fno,fnm,fmi->foi", Xo, dZ, Xi) * fac[:, None, None]
                if t.kind == "log-magnitude":
                    cols.append(((dH / Hm).real / t.std).ravel())
                else:
                    g = dH / (t.std * np.abs(Ht))
                    cols.append(np.concatenate([g.real.ravel(), g.imag.ravel()]))
            J = np.stack(cols, axis=1)
        return r, J


# ============================================================================ result
@dataclass
class UpdateResult:
    """Outcome of :func:`update`.

    Attributes
    ----------
    names : list of str
        Updated parameters.
    start, values : dict
        Values before and after updating (SI units of the family).
    std : dict
        Standard errors of the values (``p * std(ln p)``, delta method); NaN for a parameter
        held at a bound (its value is set by the bound, not by the targets).
    covariance : ndarray, shape (n_p, n_p)
        Covariance of ``ln p`` (free parameters; NaN rows/columns at bounds).
    correlation : ndarray, shape (n_p, n_p)
    singular_values : ndarray
        Of the weighted Jacobian of the targets alone (priors excluded), in ``ln p``.
    combinations : ndarray, shape (n_p, n_p)
        Right singular vectors (columns), matching ``singular_values``.
    at_bound : dict
        ``"lower"``, ``"upper"`` or ``""`` per parameter.
    modes : DataFrame
        One row per target mode: start and updated model frequency, residuals.
    frf : DataFrame
        One row per FRF target: RMS normalised residual at start and after updating.
    cost_start, cost : float
        ``0.5 * sum(r^2)`` of the normalised residuals (priors included).
    n_residuals : int
    success : bool
    message : str
    n_evaluations : int
    chi2 : float
        ``sum(r^2)`` of the normalised residuals at the solution (priors included).
    dof : int
        ``n_residuals`` minus the number of free parameters (not at a bound).
    reduced_chi2 : float
        ``chi2 / dof`` (NaN if ``dof <= 0``): about 1 when the stated standard deviations
        and the model form are right.
    chi2_p_value : float
        ``P(X >= chi2)`` for ``X ~ chi2(dof)`` (valid for a problem nearly linear over the
        errors).
    covariance_scaled : bool
        The covariance was multiplied by ``reduced_chi2`` (``update(scale_covariance=True)``).
    pre_update : UpdateResult or None
        The frequency stage of ``update(frf_start="modes")`` (its values are the start of
        the FRF update).
    """

    names: list[str]
    start: dict[str, float]
    values: dict[str, float]
    std: dict[str, float]
    covariance: np.ndarray
    correlation: np.ndarray
    singular_values: np.ndarray
    combinations: np.ndarray
    at_bound: dict[str, str]
    bounds: dict[str, tuple[float, float]]
    modes: pd.DataFrame
    frf: pd.DataFrame
    cost_start: float
    cost: float
    n_residuals: int
    success: bool
    message: str
    n_evaluations: int
    family: ModelFamily = field(repr=False, default=None)  # type: ignore[assignment]
    chi2: float = math.nan
    dof: int = 0
    reduced_chi2: float = math.nan
    chi2_p_value: float = math.nan
    covariance_scaled: bool = False
    pre_update: UpdateResult | None = field(default=None, repr=False)

    def table(self, which: str = "parameters") -> pd.DataFrame:
        """``"parameters"``: start, value, std, relative std, bounds, at bound;
        ``"modes"``: :attr:`modes`; ``"frf"``: :attr:`frf`;
        ``"identifiability"``: :meth:`identifiability`."""
        if which == "modes":
            return self.modes
        if which == "frf":
            return self.frf
        if which == "identifiability":
            return self.identifiability()
        if which != "parameters":
            raise ValidationError(f"table: unknown {which!r} (parameters, modes, frf, "
                                  "identifiability)")
        rows = []
        for n in self.names:
            v, s = self.values[n], self.std[n]
            rows.append({"parameter": n, "start": self.start[n], "value": v, "std": s,
                         "rel_std_pct": 100 * s / v, "change_pct": 100 * (v / self.start[n] - 1),
                         "lower": self.bounds[n][0], "upper": self.bounds[n][1],
                         "at_bound": self.at_bound[n]})
        return pd.DataFrame(rows).set_index("parameter")

    def identifiability(self, threshold: float = 1.0) -> pd.DataFrame:
        """One row per singular direction of the weighted Jacobian (targets only).

        ``std_ln`` is ``1 / s``: the standard deviation the targets leave on that combination
        of ``ln p`` (the priors not counted). A direction with ``std_ln > threshold`` (by
        default 1, i.e. a factor e) is one the targets cannot determine (``determined``
        False); ``combination`` lists its main components, e.g. ``+0.71 ln a -0.71 ln b``:
        parameters the targets cannot separate.
        """
        rows = []
        s_max = float(self.singular_values.max()) if self.singular_values.size else 0.0
        for k, s in enumerate(self.singular_values):
            v = self.combinations[:, k]
            v = v * np.sign(v[np.argmax(np.abs(v))])
            parts = [f"{c:+.2f} ln {n}" for c, n in sorted(zip(v, self.names),
                                                         key=lambda x: -abs(x[0]))
                     if abs(c) >= 0.1]
            std = math.inf if s <= 1e-12 * max(s_max, 1e-300) else 1.0 / s
            rows.append({"singular_value": float(s), "std_ln": std,
                         "determined": bool(std <= threshold), "combination": " ".join(parts)})
        return pd.DataFrame(rows, index=pd.RangeIndex(1, len(rows) + 1, name="direction"))

    def models(self) -> dict[str, LumpedModel]:
        """The family's models at the updated values."""
        return self.family.models(self.values)


def _modal_table(start: list[dict], final: list[dict]) -> pd.DataFrame:
    rows = []
    for s, e in zip(start, final):
        t: ModalTarget = e["target"]
        el_pos = {int(j): k for k, j in enumerate(e["elastic"])}
        for j, ft in enumerate(t.frequencies_hz):
            row = {"target": t.label, "mode": j + 1, "target_hz": ft,
                   "std_hz": float(t.total_std_hz[j]) if ft > 0 else np.nan}
            if j in el_pos:
                k = el_pos[j]
                f0, f1 = float(s["model_hz"][k]), float(e["model_hz"][k])
                row.update(start_hz=f0, start_difference_pct=100 * (f0 / ft - 1), model_hz=f1,
                           residual_hz=f1 - ft, difference_pct=100 * (f1 / ft - 1),
                           normalised=(f1 - ft) / t.total_std_hz[j], mac=float(e["mac"][k]))
            else:
                row.update(start_hz=0.0, model_hz=0.0)
            rows.append(row)
    cols = ["target", "mode", "target_hz", "std_hz", "start_hz", "start_difference_pct",
            "model_hz", "residual_hz", "difference_pct", "normalised", "mac"]
    return pd.DataFrame(rows, columns=cols)


# ============================================================================ update
def update(family: ModelFamily, targets: Sequence[ModalTarget | FRFTarget],
           parameters: Sequence[Parameter | str] | None = None, *,
           max_evaluations: int = 200, tol: float = 1e-12, scale_covariance: bool = False,
           frf_start: str = "direct") -> UpdateResult:
    """Update ``parameters`` of ``family`` to ``targets`` (module docstring for the method).

    Parameters
    ----------
    family : ModelFamily
    targets : sequence of ModalTarget and FRFTarget
    parameters : sequence of Parameter or str, optional
        The parameters to update, by name (the family's default start and bounds) or as
        :class:`Parameter` (own start, bounds, prior); default every family parameter. The
        others stay at the family's default.
    max_evaluations : int
        Budget of residual evaluations of the trust-region solver.
    tol : float
        ``xtol``, ``ftol`` and ``gtol`` of :func:`scipy.optimize.least_squares`.
    scale_covariance : bool
        Multiply the covariance by the reduced chi-square ``chi2 / (n_residuals - n_free)``
        (Birge ratio; the classical choice when the targets' standard deviations are known
        only up to a common factor). Default False: the stated standard deviations (e.g. a
        modal fit's own standard errors) are taken as known, so ``Cov = (J^T J)^-1`` as is;
        with few degrees of freedom the scaled errors are themselves noisy (relative
        scatter ``sqrt(2 / dof)`` of the scale) and their coverage is that of Student's t
        with ``dof`` degrees of freedom, below the Gaussian one. The chi-square and its
        p-value are reported either way (:attr:`UpdateResult.chi2`): a small p-value says
        the stated deviations, or the model form, are wrong.
    frf_start : {"direct", "modes"}
        How FRF targets are approached. ``"direct"``: from the given start (FRF residuals
        have a narrow basin, a resonance must overlap its measured peak: measured, a 6-DOF
        network converges from +-10 % (log-magnitude) and +-5 % (complex), not from
        +-30 %). ``"modes"``: first a frequency update, the classical way in (Friswell &
        Mottershead, *Finite Element Model Updating in Structural Dynamics*, Kluwer 1995,
        ch. 7-8: frequencies and shapes first, response functions to refine): the modes of
        each FRF target fitted by :func:`fbslab.modal.fit`, paired by MAC when the block
        holds a driving point (else by order), weighted 0.1 % of f (only a start), with
        the modal targets given and a Gaussian prior of 30 % on every parameter without a
        prior (the combinations the frequencies leave undetermined stay near the start);
        the FRF update then starts there (:attr:`UpdateResult.pre_update`). Measured: the
        same network from +-30 %, both kinds, back to round-off.

    Returns
    -------
    UpdateResult

    Raises
    ------
    ValidationError
        An unknown parameter or model name, a target mode with no model mode to pair with,
        bounds that exclude the start (ConfigError), each named in the message.
    """
    if not isinstance(family, ModelFamily):
        raise ValidationError("family: expected a ModelFamily (see network_family, "
                              "reducer_family)")
    if not targets:
        raise ValidationError("targets: at least one target is needed")
    params: list[Parameter] = []
    for p in (family.names if parameters is None else parameters):
        if isinstance(p, str):
            params.extend(family.select([p]))
        elif isinstance(p, Parameter):
            if p.name not in family.parameters:
                raise ValidationError(f"{family.name}: unknown parameter {p.name!r} (known: "
                                      f"{', '.join(family.names)})")
            params.append(p)
        else:
            raise ValidationError(f"parameters: expected names or Parameter, got {p!r}")
    if len({p.name for p in params}) != len(params):
        raise ValidationError("parameters: a parameter is given twice")
    if frf_start not in ("direct", "modes"):
        raise ValidationError(f"frf_start: unknown {frf_start!r} (direct or modes)")
    pre = None
    if frf_start == "modes" and any(isinstance(t, FRFTarget) for t in targets):
        pre = _frequency_start(family, targets, params, max_evaluations)
        if pre is not None:
            params = [replace(p, start=min(max(pre.values[p.name], p.lower), p.upper))
                      for p in params]
    prob = _Problem(family, params, targets)
    th0 = np.log([p.start for p in params])
    lo = np.array([math.log(p.lower) if p.lower > 0 else -np.inf for p in params])
    hi = np.array([math.log(p.upper) if math.isfinite(p.upper) else np.inf for p in params])
    ev0 = prob.evaluate(th0)

    def fun(th: np.ndarray) -> np.ndarray:
        return prob.evaluate(np.asarray(th, float))["r"]

    def jac(th: np.ndarray) -> np.ndarray:
        return prob.evaluate(np.asarray(th, float))["J"]

    # least_squares wants a start strictly inside the bounds
    x0 = np.clip(th0, np.where(np.isfinite(lo), lo + 1e-12, lo),
                 np.where(np.isfinite(hi), hi - 1e-12, hi))
    sol = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                        xtol=tol, ftol=tol, gtol=tol, max_nfev=max_evaluations)
    th = sol.x
    ev = prob.evaluate(th, strict=True)  # min_mac judged where the model should match
    J = ev["J"]
    n_prior = len(prob.priors)
    Jt = J[: J.shape[0] - n_prior] if n_prior else J
    # identifiability: the targets alone
    if Jt.shape[0]:
        _, s, vt = np.linalg.svd(Jt, full_matrices=True)
    else:  # priors only
        s, vt = np.zeros(0), np.eye(th.size)
    s_full = np.zeros(th.size)  # fewer residuals than parameters: the rest are exact zeros
    s_full[: min(s.size, th.size)] = s[: th.size]
    V = vt.T
    # covariance of the free parameters (priors included)
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    at = {}
    for k, p in enumerate(params):
        tol_b = 1e-7 * max(1.0, span[k])
        at[p.name] = ("lower" if np.isfinite(lo[k]) and th[k] - lo[k] < tol_b else
                      "upper" if np.isfinite(hi[k]) and hi[k] - th[k] < tol_b else "")
    free = np.array([at[p.name] == "" for p in params])
    cov = np.full((th.size, th.size), np.nan)
    if free.any():
        Jf = J[:, free]
        u, sf, wt = np.linalg.svd(Jf, full_matrices=False)
        # a direction the data and priors leave undetermined gets a huge (not NaN) variance
        inv = 1.0 / np.maximum(sf, 1e-12 * max(float(sf.max()), 1e-300)) ** 2
        cf = (wt.T * inv) @ wt
        cov[np.ix_(free, free)] = cf
    r_end = ev["r"]
    chi2 = float(r_end @ r_end)
    dof = int(r_end.size - free.sum())
    red = chi2 / dof if dof > 0 else math.nan
    p_val = float(scipy.stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan
    if scale_covariance and dof > 0:
        cov = cov * red
    sd = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    vals = np.exp(th)
    start_modal = ev0["modal"]
    modes = _modal_table(start_modal, ev["modal"])
    frf_rows = []
    off0, off1 = 0, 0
    r0, r1 = ev0["r"], ev["r"]
    for t in targets:
        n_r = _n_rows(t, prob, ev)
        if isinstance(t, FRFTarget):
            frf_rows.append({"target": t.label, "kind": t.kind, "n_residuals": n_r,
                             "start_rms": float(np.sqrt(np.mean(r0[off0:off0 + n_r] ** 2))),
                             "rms": float(np.sqrt(np.mean(r1[off1:off1 + n_r] ** 2)))})
        off0 += n_r
        off1 += n_r
    return UpdateResult(
        names=[p.name for p in params],
        start={p.name: p.start for p in params},
        values={p.name: float(v) for p, v in zip(params, vals)},
        std={p.name: float(v * s_) for p, v, s_ in zip(params, vals, sd)},
        covariance=cov, correlation=corr, singular_values=s_full, combinations=V,
        at_bound=at, bounds={p.name: (p.lower, p.upper) for p in params},
        modes=modes, frf=pd.DataFrame(frf_rows, columns=["target", "kind", "n_residuals",
                                                         "start_rms", "rms"]),
        cost_start=0.5 * float(r0 @ r0), cost=0.5 * float(r1 @ r1), n_residuals=int(r1.size),
        success=bool(sol.success), message=str(sol.message), n_evaluations=int(sol.nfev),
        family=family, chi2=chi2, dof=dof, reduced_chi2=red, chi2_p_value=p_val,
        covariance_scaled=bool(scale_covariance and dof > 0), pre_update=pre)


#: Relative standard deviation of the fitted frequencies in the frequency stage of
#: ``update(frf_start="modes")`` (a start only: the FRF stage sets the values and errors).
START_REL_STD = 1e-3
#: Prior (std of ln p) of the frequency stage on every parameter without a prior of its own.
START_PRIOR_STD = 0.3


def _frequency_start(family: ModelFamily, targets: Sequence[ModalTarget | FRFTarget],
                     params: list[Parameter], max_evaluations: int) -> UpdateResult | None:
    """The frequency stage of ``update(frf_start="modes")`` (see :func:`update`); None when
    no mode could be fitted (a warning says why)."""
    from .modal import fit

    modal = [t for t in targets if isinstance(t, ModalTarget)]
    for t in targets:
        if not isinstance(t, FRFTarget):
            continue
        f = t.frf.freq[t.lines]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mm = fit(t.frf, band=(float(f.min()), float(f.max())))
        except FitError as exc:
            warnings.warn(f"{t.label}: no modes fitted for the frequency start ({exc}); "
                          "its FRFs are fitted from the given start", stacklevel=3)
            continue
        modal.append(ModalTarget.from_modal_model(
            mm, t.model, std_hz=START_REL_STD * mm.frequencies_hz, min_mac=0.0,
            name=f"{t.label} (fitted modes)"))
    if not modal:
        return None
    pars = [p if p.prior_std is not None else replace(p, prior_std=START_PRIOR_STD)
            for p in params]
    try:
        return update(family, modal, pars, max_evaluations=max_evaluations, tol=1e-10)
    except ValidationError as exc:  # e.g. more fitted modes than the model has
        warnings.warn(f"frequency start failed ({exc}); the FRFs are fitted from the given "
                      "start", stacklevel=3)
        return None


def _n_rows(t: ModalTarget | FRFTarget, prob: _Problem, ev: dict) -> int:
    if isinstance(t, ModalTarget):
        return int((t.frequencies_hz > 0).sum())
    n = t.lines.size * len(t.frf.outputs) * len(t.frf.inputs)
    return n if t.kind == "log-magnitude" else 2 * n


# ============================================================================ families
def network_family(masses: Sequence[float], springs: Sequence[Sequence[float]],
                   ground: Sequence[Sequence[float]] = (), *, prefix: str | None = None,
                   bounds: tuple[float, float] = (0.0, math.inf), name: str = "network"
                   ) -> ModelFamily:
    """A :func:`~fbslab.models.spring_network` whose masses and springs are parameters.

    Names: ``m{i}`` (mass of DOF i, kg), ``k{a}_{b}`` (spring between DOFs a and b, N/m;
    ``k{a}_{b}#{j}`` for a repeated pair), ``g{a}`` (grounding spring at DOF a, N/m). The
    given values are the defaults (starts); ``bounds`` applies to every parameter. Dampers
    given with the springs are kept fixed.
    """
    from .models import spring_network

    masses = [float(m) for m in masses]
    sp = [tuple(s) for s in springs]
    gr = [tuple(g) for g in ground]
    snames: list[str] = []
    for s in sp:
        n = f"k{int(s[0])}_{int(s[1])}"
        snames.append(n if n not in snames else f"{n}#{len(snames)}")
    gnames: list[str] = []
    for g in gr:
        n = f"g{int(g[0])}"
        gnames.append(n if n not in gnames else f"{n}#{len(gnames)}")
    mnames = [f"m{i}" for i in range(len(masses))]
    lo, hi = bounds

    def start_par(n: str, v: float) -> Parameter:
        return Parameter(n, v, lower=min(lo, v), upper=max(hi, v))

    pars = ([start_par(n, v) for n, v in zip(mnames, masses)]
            + [start_par(n, float(s[2])) for n, s in zip(snames, sp)]
            + [start_par(n, float(g[1])) for n, g in zip(gnames, gr)])

    def build(v: Mapping[str, float]) -> LumpedModel:
        return spring_network([v[n] for n in mnames],
                              [(s[0], s[1], v[n], *s[3:]) for n, s in zip(snames, sp)],
                              ground=[(g[0], v[n], *g[2:]) for n, g in zip(gnames, gr)],
                              prefix=prefix, name=name)

    return ModelFamily(build, pars, name=name)


#: Reducer keys that may be set although absent from the parameter file (derived defaults).
_OPTIONAL = {"inertia.pinion", "inertia.wheel", "damping.bearing", "damping.shaft_torsion",
             "damping.mesh"}


def _check_path(base: Mapping[str, Any], path: str) -> None:
    keys = path.split(".")
    if keys[0] == "subsystem" and len(keys) == 4 and keys[1] in ("A", "B"):
        probe = ".".join(keys[2:])
    else:
        probe = path
    node: Any = base
    for k in probe.split("."):
        if not isinstance(node, Mapping) or k not in node:
            node = None
            break
        node = node[k]
    if isinstance(node, int | float) and not isinstance(node, bool):
        return
    if probe in _OPTIONAL:
        return
    raise ValidationError(f"reducer: unknown parameter {path!r} (a dotted path of a number in "
                          "reducer.toml, e.g. stiffness.mesh, inertia.pinion, "
                          "subsystem.A.stiffness.bearing)")


def reducer_values(values: Mapping[str, float], base: Mapping[str, Any] | None = None) -> dict:
    """Reducer parameters ``base`` (default the embedded default) with ``values`` set by
    dotted path (``{"stiffness.mesh": 3e8, "inertia.pinion": 4e-3}``), validated."""
    from .models import reducer

    p = reducer.load_parameters() if base is None else copy.deepcopy(dict(base))
    for path, v in values.items():
        _check_path(p, path)
        node = p
        keys = path.split(".")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = float(v)
    reducer.derived_parameters(p, "A")
    reducer.derived_parameters(p, "B")
    return p


def _reducer_start(base: Mapping[str, Any], path: str) -> float:
    from .models import reducer

    node: Any = base
    for k in path.split("."):
        node = node.get(k) if isinstance(node, Mapping) else None
    if node is not None:
        return float(node)
    side = path.split(".")[1] if path.startswith("subsystem.") else "A"
    d = reducer.derived_parameters(base, side)
    key = {"inertia.pinion": "I_p", "inertia.wheel": "I_w", "damping.bearing": "c_bearing",
           "damping.shaft_torsion": "c_shaft", "damping.mesh": "c_mesh"}[
        path.split(".", 3)[-1] if path.startswith("subsystem.") else path]
    return float(d[key])


def reducer_family(names: Sequence[str], base: Mapping[str, Any] | None = None, *,
                   bounds: Mapping[str, tuple[float, float]] | None = None,
                   systems: Sequence[str] = ("A", "B", "AB"), coupling: str = "rigid"
                   ) -> ModelFamily:
    """The reducer as a family of its parameters named by dotted path in ``reducer.toml``.

    Parameters
    ----------
    names : sequence of str
        Dotted paths (``"mass.pinion"``, ``"stiffness.mesh"``, ``"inertia.wheel"``,
        ``"subsystem.B.stiffness.bearing"``, ...); an unknown path raises ValidationError.
    base : dict, optional
        Parameters of everything else (default the embedded default).
    bounds : mapping of name to (lower, upper), optional
        Default ``(0, inf)``.
    systems : subset of ("A", "B", "AB")
        Models built: the subsystems and the full reducer with ``coupling`` (key ``"AB"``).
    """
    from .models import reducer

    p0 = reducer.load_parameters() if base is None else copy.deepcopy(dict(base))
    for n in names:
        _check_path(p0, n)
    for s in systems:
        if s not in ("A", "B", "AB"):
            raise ValidationError(f"systems: unknown {s!r} (A, B or AB)")
    bounds = dict(bounds or {})
    for n in bounds:
        if n not in names:
            raise ValidationError(f"bounds: {n!r} is not one of the parameters")
    pars = [Parameter(n, _reducer_start(p0, n), *bounds.get(n, (0.0, math.inf)))
            for n in names]

    def build(values: Mapping[str, float]) -> dict[str, LumpedModel]:
        p = reducer_values(values, p0)
        out = {}
        if "A" in systems:
            out["A"] = reducer.stage(p, "A")
        if "B" in systems:
            out["B"] = reducer.stage(p, "B")
        if "AB" in systems:
            out["AB"] = reducer.full_model(p, coupling)
        return out

    return ModelFamily(build, pars, name="reducer")


def reducer_mode_kinds(model: LumpedModel, phi: np.ndarray, alpha: float | None = None
                       ) -> np.ndarray:
    """``"bearing"`` for a mode that the mesh does not see (a gear centre moving normal to the
    line of action on its bearings, at ``sqrt(k_bearing / m)``), ``"mesh"`` otherwise.

    A mode is ``"bearing"`` when more than half of its kinetic energy is gear-centre motion
    normal to the line of action, direction ``(cos a, -sin a)`` in ``(x, y)`` (the mesh
    deflection uses ``(sin a, cos a)``, :func:`fbslab.models.reducer.mesh_vector`).
    """
    a = math.radians(20.0) if alpha is None else alpha
    if alpha is None and "derived_A" in model.info:
        a = model.info["derived_A"]["alpha"]
    elif alpha is None and "derived" in model.info:
        a = model.info["derived"]["alpha"]
    kin = np.einsum("ij,ij->j", phi, model.M @ phi)
    perp = np.zeros(phi.shape[1])
    for xl in ("A.x1", "A.x2", "B.x3", "B.x4"):
        yl = xl.replace(".x", ".y")
        if xl in model.labels:
            ix, iy = model.index([xl, yl])
            u = math.cos(a) * phi[ix] - math.sin(a) * phi[iy]
            perp += model.M[ix, ix] * u**2
    return np.where(perp > 0.5 * kin, "bearing", "mesh")
