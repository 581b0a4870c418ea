"""The paper's studies (Bouslema et al., C. R. Mecanique 350, 2022, section 4), reproduced.

Five studies, each ``study(out, params=None) -> dict`` writing PNG figures and CSV tables
into ``out`` (all or nothing) and returning a JSON-serialisable summary; each is
:func:`compute` (``name, params -> StudyResult``: figures, tables and figures of merit, nothing
written) then :func:`render` (``StudyResult, out -> summary``: the files):

===============================  ===============================================================
``validation``                   section 4.1/4.2: substructuring (receptance coupling, LM-FBS)
                                 against the direct full model, Figure 4 kind, Tables 1 and 3
``coupling-stiffness``           section 4.3, Figure 5: the Kramer joint's three cases + rigid
``shaft-stiffness``              section 4.4, Figure 6: shaft torsion 1e5 / 2e5, A and B apart
``bearing-stiffness``            section 4.5, Figures 7-8: two bearing stiffnesses, A and B apart
``translational-vs-torsional``   section 4.6, Figures 9-11: Nelson-Crandall joint, translational
                                 4.62e4/4.62e7/4.62e9 N/m and torsional cases
===============================  ===============================================================

Method common to all studies
----------------------------
* Lines 2 Hz ... 4000 Hz every 1 Hz (the band of the paper's figures; the coupling-half
  modes, 33.6 kHz and above, are out of band).
* Every coupled FRF is obtained **by coupling the subsystem FRFs** (substructuring, as in the
  paper): the receptance coupling of eq. 1 (:func:`fbslab.coupling.receptance_coupling`; for
  the Nelson-Crandall joint the paper's second method, three coupling DOFs ``x, y, theta``
  and ``H_J = diag(h_tt, h_tt, h_rr)``, eq. 8), cross-checked by LM-FBS
  (:func:`fbslab.coupling.couple`) in ``validation``. The exact full model
  (:func:`fbslab.models.reducer.full_model`) is computed next to it, drawn under it (wide grey
  band) and its error stated (max over lines of ``||dH||_F / ||H||_F``).
* Natural frequencies are the exact poles of the full model (``|lambda| / 2 pi``, undamped;
  equal to the normal modes here, damping being stiffness proportional), cross-checked by the
  peak estimator on the substructured FRFs (and by a modal fit in ``validation``).
* Modes are followed across a parameter change by continuation: the parameter is moved
  geometrically in small steps and the undamped modes of successive steps are paired by MAC
  (mass-weighted) and frequency (Hungarian assignment), so a mode keeps its identity when it
  crosses another (the coupled torsional mode at 715 Hz drops below the 650 Hz bearing modes
  in case 1). A mode is called **coupled** when its frequency moves by more than
  :data:`COUPLED_SHIFT` (5 %) between the rigid coupling and the softest Kramer joint (case 1):
  in the default model 5 modes below 4 kHz move by 9-39 %, all others by less than 2.3 %.
* Joint damping follows the parameter file's rule ``c = beta k`` when a joint stiffness is
  changed (proportional damping kept).

Why our numbers differ from the paper's
---------------------------------------
The paper's Table 2 (parameters) is lost from its published text. The default parameters
(``src/fbslab/data/reducer.toml``, see the README) are the brief's values for this model
family, with the gear-centre masses and the coupling inertia calibrated on three features of
Table 3, and the Kramer case stiffnesses chosen so that the *first* coupled mode falls to the
paper's fraction of its rigid value. Everything else is a prediction of a model that is not
the paper's: the subsystem mesh modes come out stiffer (1347/2987 Hz against 1110/1950 Hz) and
the first coupled mode higher (324 Hz against 257-260 Hz). Each study states by how much, in
its CSV and summary; the *trends* (which parameter moves which mode, and which way) are what
can be compared.

Table 3 by model updating
-------------------------
:func:`update_table3` updates the nine uncertain parameters (:data:`UPDATE_NAMES`; the shaft
stiffness stays the paper's 1e5 N m/rad) to all 28 nonzero modes of Table 3 at once
(:mod:`fbslab.updating`), modes paired by kind (bearing or mesh, :data:`TABLE3_KINDS`) and by
order. The result, ``data/reducer_updated.toml`` (:func:`updated_parameters`), is within 0.8 %
of every mode, with gear inertias 4-8 times those of solid steel gears 60 mm wide at the
brief's geometry. Within the physical bounds (:func:`physical_bounds`) no set reaches Table 3:
:func:`table3_floor` proves that A's 7th mode cannot fall below about 2840 Hz (paper 1950 Hz),
and the best physical set misses it by 46 %. ``fbslab study validation`` writes all of it.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ._json import jsonable as _py
from .compare import (
    frac,
    match_frequencies,
    max_relative_error,
    natural_frequencies,
    peak_frequencies,
    relative_error,
)
from .errors import ConfigError, ValidationError
from .frf import FRF
from .models import LumpedModel, reducer
from .progress import progress

__all__ = [
    "STUDIES",
    "FMIN",
    "FMAX",
    "DF",
    "COUPLED_SHIFT",
    "PAPER",
    "frequency_grid",
    "substructure",
    "track_modes",
    "coupled_modes",
    "table1",
    "table3",
    "run_study",
    "compute",
    "render",
    "StudyResult",
    "load_study_parameters",
    "updated_parameters",
    "physical_bounds",
    "table3_targets",
    "table3_modes",
    "table3_floor",
    "table3_report",
    "update_table3",
    "UPDATE_NAMES",
    "TABLE3_KINDS",
    "validation",
    "coupling_stiffness",
    "shaft_stiffness",
    "bearing_stiffness",
    "translational_vs_torsional",
]

STUDIES = ("validation", "coupling-stiffness", "shaft-stiffness", "bearing-stiffness",
           "translational-vs-torsional")
#: Frequency lines of every study: FMIN..FMAX Hz every DF Hz.
FMIN, FMAX, DF = 2.0, 4000.0, 1.0
BAND = (FMIN, FMAX)
#: A mode is "coupled" when it moves by more than this (relative) from rigid to case 1.
COUPLED_SHIFT = 0.05
#: Default output folder of the ``fbslab study`` verb.
DEFAULT_OUT = "fbslab-study"

#: Numbers printed in the paper (Hz). Table 2 (parameters) is lost.
PAPER: dict[str, Any] = {
    "table3": {
        "A": [0, 530, 650, 790, 970, 1110, 1950, 33628],
        "B": [0, 550, 650, 650, 840, 970, 1880, 33628],
        "AB": [0, 260, 530, 630, 650, 650, 650, 790, 870, 970, 970, 1110, 1910, 1950, 33628],
        # "global (coupled) frequencies" named in section 4.2
        "AB_coupled": [260, 630, 870, 1910],
    },
    "table1": {
        # Bouslema et al. (present work) against Hmida et al. [27] (printed "Hmida (2017)")
        "present": [18, 875, 1583, 1679, 1902, 1972, 1974, 1974, 2329, 2583, 3462],
        "hmida": [26, 878, 1583.8, 1679.6, 1902.3, 1972, 1974.2, 1974.2, 2344.4, 2591.1,
                  3470.3],
        "printed_error_pct": [0.3, None, None, None, None, None, None, None, 0.6, 0.3, 0.23],
    },
    # Section 4.3: first coupled modes, rigid coupling and the Kramer joint's cases 1-3.
    "section_4_3": {
        "rigid": [257, 625, 872],
        "case 1": [157, 568, 851],
        "case 2": [224, 599, 860],
        "case 3": [253, 621, 868],
    },
}


@dataclass
class StudyResult:
    """What a study computed, before anything is written (:func:`compute`, :func:`render`).

    Attributes
    ----------
    name : str
        One of :data:`STUDIES`.
    figures : dict of str to matplotlib Figure
        By file stem (``"validation-fig4-y3"`` is written as ``validation-fig4-y3.png``).
    tables : dict of str to DataFrame
        By file stem (written as CSV).
    summary : dict
        JSON-serialisable figures of the study (``notes`` among them).
    time_s : float
        Compute time (s).
    """

    name: str
    figures: dict[str, Any]
    tables: dict[str, pd.DataFrame]
    summary: dict[str, Any]
    time_s: float


def frequency_grid() -> np.ndarray:
    """The studies' lines, Hz: ``FMIN, FMIN + DF, ..., FMAX`` (shape (3999,))."""
    n = int(round((FMAX - FMIN) / DF)) + 1
    return FMIN + DF * np.arange(n)


# ============================================================================ parameters
def _params(params: Mapping[str, Any] | None, overrides: Mapping[str, Any] | None = None) -> dict:
    """``params`` (default: the embedded default) deep-merged with ``overrides``, validated."""
    base = reducer.load_parameters() if params is None else copy.deepcopy(dict(params))
    if overrides:
        base = reducer._deep_merge(base, overrides)
        reducer.derived_parameters(base, "A")
        reducer.derived_parameters(base, "B")
    return base


#: Tables of a parameter file (reducer.toml).
PARAMETER_TABLES = ("gear", "stiffness", "damping", "mass", "inertia", "coupling", "study",
                    "subsystem")


def load_study_parameters(path: str | Path | None) -> dict:
    """Parameters for the studies from a TOML file, merged over the embedded default.

    Two forms are accepted: a parameter file with the tables of ``reducer.toml`` (complete,
    as ``data/reducer_updated.toml``, or partial: only the values to change), or an
    ``fbslab run`` configuration whose ``[parameters]`` table is used (its other tables, which
    set the virtual test, are ignored here). Unknown tables raise :class:`ConfigError`
    naming the file and the table; invalid values, one naming the parameter.
    """
    if path is None:
        return reducer.load_parameters()
    from ._util import read_toml
    from .pipeline import DEFAULT_CONFIG, OTHER_TABLES

    p = Path(path)
    user = read_toml(p)
    if "parameters" in user:
        over = user["parameters"]
        if not isinstance(over, Mapping):
            raise ConfigError(f"{p}: [parameters] must be a table")
        others = [t for t in user if t != "parameters"
                  and t not in DEFAULT_CONFIG and t not in OTHER_TABLES]
        if others:
            raise ConfigError(f"{p}: unknown table [{others[0]}]")
    else:
        over = user
    for table in over:
        if table not in PARAMETER_TABLES:
            raise ConfigError(f"{p}: unknown parameter table [{table}] (known: "
                              f"{', '.join(PARAMETER_TABLES)})")
    try:
        params = reducer.load_parameters(overrides=over)
        reducer.derived_parameters(params, "B")
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    return params


def _beta(params: Mapping[str, Any]) -> float:
    return float(params.get("damping", {}).get("beta", 0.0))


def _kramer(params: Mapping[str, Any], k_theta: float) -> dict:
    """Parameters with the Kramer joint's torsional stiffness ``k_theta`` (N m/rad)."""
    return _params(params, {"coupling": {"kramer": {"k_theta": float(k_theta),
                                                    "c_theta": _beta(params) * k_theta}}})


def _nelson(params: Mapping[str, Any], k_t: float | None = None,
            k_theta: float | None = None) -> dict:
    """Parameters with the Nelson-Crandall joint's translational ``k_t`` (N/m, both x and y)
    and torsional ``k_theta`` (N m/rad) stiffnesses (None: keep)."""
    nc = dict(params["coupling"]["nelson_crandall"])
    b = _beta(params)
    if k_t is not None:
        nc.update(k_x=float(k_t), k_y=float(k_t), c_x=b * k_t, c_y=b * k_t)
    if k_theta is not None:
        nc.update(k_theta=float(k_theta), c_theta=b * k_theta)
    return _params(params, {"coupling": {"nelson_crandall": nc}})


def _stage(params: Mapping[str, Any], side: str, key: str, value: float) -> dict:
    """Parameters with ``stiffness.<key>`` of subsystem ``side`` only set to ``value``."""
    return _params(params, {"subsystem": {side: {"stiffness": {key: float(value)}}}})


# ============================================================================ coupling
def substructure(params: Mapping[str, Any] | None, coupling: str, freq: Any,
                 outputs: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
                 method: str = "receptance") -> FRF:
    """Coupled FRFs of the reducer from the FRFs of its subsystems A and B.

    Parameters
    ----------
    params : dict or None
        Reducer parameters (default: the embedded default).
    coupling : {"rigid", "kramer", "nelson-crandall"}
    freq : array_like, shape (n_freq,)
        Lines in Hz (> 0: the free subsystems have a rigid-body mode).
    outputs, inputs : sequence of str, optional
        Labels of A and B (default: all 16, both sides of the interface).
    method : {"receptance", "lm-fbs"}
        The paper's receptance coupling (eq. 1; eqs. 7-12 with 3 coupling DOFs for
        Nelson-Crandall) or LM-FBS (de Klerk et al. 2008).

    Returns
    -------
    FRF (receptance), data shape (n_freq, n_out, n_in)
    """
    from .coupling import couple, receptance_coupling

    p = _params(params)
    A, B = reducer.subsystems(p, coupling)
    HA, HB = A.frf(freq), B.frf(freq)  # the "measured" subsystem FRFs, every DOF
    rigid, joints = reducer.interface(p, coupling)
    outs = list(outputs) if outputs is not None else None
    ins = list(inputs) if inputs is not None else None
    if method == "lm-fbs":
        return couple([HA, HB], [*rigid, *joints], outs, ins, names=["A", "B"])
    if method != "receptance":
        raise ValidationError(f"method: unknown {method!r} (receptance or lm-fbs)")
    pairs = list(rigid) + [(j.a, j.b) for j in joints]
    joint = None if not joints else [None] * len(rigid) + list(joints)
    return receptance_coupling(HA, HB, pairs, joint=joint, outputs=outs, inputs=ins)


class _Config:
    """One configuration of a study: parameters, coupling model, legend label."""

    def __init__(self, key: str, label: str, params: dict, coupling: str):
        self.key, self.label, self.params, self.coupling = key, label, params, coupling
        self._full: LumpedModel | None = None

    @property
    def full(self) -> LumpedModel:
        if self._full is None:
            self._full = reducer.full_model(self.params, self.coupling)
        return self._full

    def frfs(self, freq: np.ndarray, outputs: Sequence[str], inputs: Sequence[str],
             method: str = "receptance") -> tuple[FRF, FRF, float]:
        """Substructured FRF, exact FRF and the max line relative error between them."""
        sub = substructure(self.params, self.coupling, freq, outputs, inputs, method)
        exact = self.full.frf(freq, outputs=list(outputs), inputs=list(inputs))
        return sub, exact, max_relative_error(sub, exact)

    def frequencies(self) -> np.ndarray:
        """Exact natural frequencies in the band (Hz, elastic modes)."""
        return natural_frequencies(self.full, BAND).frequencies_hz


# ============================================================================ modes
def _geom_path(waypoints: Sequence[float], per_decade: int = 24) -> tuple[np.ndarray, list[int]]:
    """Geometric path through ``waypoints`` (positive), and the index of each waypoint."""
    vals, idx = [float(waypoints[0])], [0]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        n = max(2, int(math.ceil(abs(math.log10(b / a)) * per_decade)))
        seg = np.geomspace(a, b, n + 1)[1:]
        vals.extend(seg.tolist())
        idx.append(len(vals) - 1)
    return np.asarray(vals), idx


def _linear_family(m0: LumpedModel, m1: LumpedModel, v0: float, v1: float
                   ) -> Callable[[float], LumpedModel]:
    """Models along a stiffness parameter ``v`` from two of them (``m0`` at ``v0``, ``m1`` at
    ``v1``): ``K(v) = K0 + (v - v0) (K1 - K0) / (v1 - v0)``, exact because the stiffness
    matrix is linear in each element stiffness (damping is not needed for normal modes)."""
    if m0.labels != m1.labels or not np.array_equal(m0.M, m1.M):
        raise ValidationError("mode tracking: the two models differ in DOFs or masses")
    dK = (m1.K - m0.K) / (v1 - v0)
    return lambda v: LumpedModel(m0.labels, m0.M, m0.K + (v - v0) * dK, name=m0.name)


def track_modes(models: Sequence[LumpedModel]) -> np.ndarray:
    """Follow the undamped modes of ``models[0]`` along a sequence of slowly changing models.

    Successive steps are paired by the Hungarian assignment
    (:func:`scipy.optimize.linear_sum_assignment`) on ``1 - MAC + |df| / f``, with the
    mass-weighted MAC ``(phi_a^T M phi_b)^2 / ((phi_a^T M phi_a)(phi_b^T M phi_b))`` taken on
    the DOFs of the later model (aliases resolved, so a rigid coupling's merged DOF maps on
    both halves of an elastic one). Modes that appear later (the coupling-half mode of an
    elastic joint) are not followed.

    Parameters
    ----------
    models : sequence of LumpedModel
        Small steps of a parameter change (see :func:`_geom_path`).

    Returns
    -------
    ndarray, shape (len(models), n_modes_of_models[0])
        Natural frequency (Hz) of each starting mode at each step (NaN if lost).
    """
    from scipy.optimize import linear_sum_assignment

    f_prev, phi_prev = models[0].normal_modes()
    out = np.full((len(models), f_prev.size), np.nan)
    out[0] = f_prev
    ids = np.arange(f_prev.size)
    prev = models[0]
    for s, m in enumerate(models[1:], 1):
        f, phi = m.normal_modes()
        P = phi_prev[prev.index(list(m.labels))]
        cross = P.T @ m.M @ phi
        nP = np.einsum("ij,ij->j", P, m.M @ P)
        nN = np.einsum("ij,ij->j", phi, m.M @ phi)
        mac = cross**2 / (nP[:, None] * nN[None, :])
        scale = np.maximum(np.maximum(f_prev[:, None], f[None, :]), 1.0)
        cost = 1.0 - mac + np.abs(f[None, :] - f_prev[:, None]) / scale
        r, c = linear_sum_assignment(cost)
        new_ids = np.full(f.size, -1)
        new_ids[c] = ids[r]
        live = new_ids >= 0
        out[s, new_ids[live]] = f[live]
        f_prev, phi_prev, ids, prev = f, phi, new_ids, m
    return out


def _kramer_path(params: Mapping[str, Any], ks: Sequence[float]) -> tuple[np.ndarray, list[int]]:
    """Track modes from the rigid coupling through Kramer joints of decreasing stiffness.

    Returns the tracked frequencies (rows: rigid, then the path) and the row of each ``k`` in
    ``ks`` (in the order given)."""
    order = sorted(set(float(k) for k in ks), reverse=True)
    k_hi = 1e4 * order[0]  # ~ rigid: the coupling-half mode is 100x higher than the rigid one
    vals, idx = _geom_path([k_hi, *order])
    k_a, k_b = order[0], order[-1] if len(order) > 1 else 0.5 * order[0]
    make = _linear_family(reducer.full_model(_kramer(params, k_a), "kramer"),
                          reducer.full_model(_kramer(params, k_b), "kramer"), k_a, k_b)
    models = [reducer.full_model(_params(params), "rigid")] + [make(k) for k in vals]
    tracked = track_modes(models)
    row_of = {k: idx[j + 1] + 1 for j, k in enumerate(order)}
    return tracked, [row_of[float(k)] for k in ks]


def coupled_modes(params: Mapping[str, Any] | None = None,
                  threshold: float = COUPLED_SHIFT) -> pd.DataFrame:
    """Modes of the rigidly coupled reducer and their sensitivity to the coupling stiffness.

    Each mode is followed (:func:`track_modes`) from the rigid coupling to the Kramer joints of
    the paper's cases (``[study].coupling_cases``); it is *coupled* when it moves by more than
    ``threshold`` (relative) at the softest case.

    Returns
    -------
    DataFrame, one row per mode of the rigid model (0 Hz excluded): ``rigid_hz``, one column
    ``case k_hz`` per case (cases in the file's order), ``shift_pct`` (rigid to softest
    case, %) and ``coupled`` (bool).
    """
    p = _params(params)
    ks = [float(k) for k in p["study"]["coupling_cases"]]
    tracked, rows = _kramer_path(p, ks)
    soft = rows[int(np.argmin(ks))]
    f0 = tracked[0]
    elastic = f0 > 0
    df = pd.DataFrame({"rigid_hz": f0[elastic]})
    for j, r in enumerate(rows):
        df[f"case {j + 1}_hz"] = tracked[r][elastic]
    df["shift_pct"] = 100.0 * (tracked[soft][elastic] - f0[elastic]) / f0[elastic]
    df["coupled"] = np.abs(df["shift_pct"]) > 100 * threshold
    df.index = pd.RangeIndex(1, len(df) + 1, name="mode")
    return df


def _energy_share_A(model: LumpedModel) -> np.ndarray:
    """Fraction of each normal mode's kinetic energy carried by subsystem A's DOFs."""
    _, phi = model.normal_modes()
    m = np.diag(model.M)
    e = m[:, None] * phi**2
    isA = np.array([lab.startswith("A.") for lab in model.labels])
    return e[isA].sum(axis=0) / e.sum(axis=0)


# ============================================================================ tables 1, 3
def table3(params: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """The paper's Table 3 side by side with fbslab's normal modes (Hz), paired by rank.

    Columns ``paper A``, ``fbslab A``, ``A diff (%)``, the same for B and for the rigidly
    coupled system AB, and ``paper AB coupled`` / ``fbslab AB coupled`` (the paper's "global
    (coupled) frequencies" of section 4.2 and our modes that move by more than 5 % with the
    coupling stiffness, see :func:`coupled_modes`). Rank pairing of two different models is
    not a mode-to-mode identification; the differences say how far the lists are apart.
    """
    p = _params(params)
    A, B = reducer.subsystems(p)
    AB = reducer.full_model(p, "rigid")
    ours = {"A": A.normal_modes()[0], "B": B.normal_modes()[0], "AB": AB.normal_modes()[0]}
    n = max(len(v) for v in PAPER["table3"].values())
    df = pd.DataFrame(index=pd.RangeIndex(1, n + 1, name="mode"))
    for key in ("A", "B", "AB"):
        pap = np.asarray(PAPER["table3"][key], float)
        fb = np.sort(ours[key])
        pad = lambda v: np.concatenate([v, np.full(n - v.size, np.nan)])  # noqa: E731
        df[f"paper {key}"] = pad(pap)
        df[f"fbslab {key}"] = pad(fb)
        with np.errstate(invalid="ignore", divide="ignore"):
            df[f"{key} diff (%)"] = np.where(pad(pap) > 0, 100 * (pad(fb) - pad(pap)) / pad(pap),
                                             np.nan)
    cm = coupled_modes(p)
    flagged = cm.loc[cm["coupled"], "rigid_hz"].to_numpy()
    fab = df["fbslab AB"].to_numpy()
    df["paper AB coupled"] = df["paper AB"].isin(PAPER["table3"]["AB_coupled"])
    df["fbslab AB coupled"] = [bool(np.any(np.isclose(x, flagged, rtol=1e-9))) for x in fab]
    return df


def table1() -> pd.DataFrame:
    """The paper's Table 1 (present work against Hmida et al.), with the errors recomputed.

    Table 1 belongs to another configuration (an elastic coupling between the motor and a
    single spur-gear stage, after Hmida et al. 2019) whose parameters the paper does not give:
    it cannot be recomputed. The printed errors are checked against the printed frequencies:
    F1 (18 against 26 Hz) is a 30.8 % error printed as "0.3 %" (0.34 % is F2's error, printed
    without a figure), and the text's 26 Hz "coupled frequency" of Figure 4 is Hmida's value.
    """
    t = PAPER["table1"]
    pres, hm = np.asarray(t["present"], float), np.asarray(t["hmida"], float)
    return pd.DataFrame({
        "paper present work (Hz)": pres,
        "Hmida et al. (Hz)": hm,
        "printed error (%)": [np.nan if v is None else v for v in t["printed_error_pct"]],
        "recomputed error (%)": 100 * np.abs(pres - hm) / hm,
    }, index=pd.Index([f"F{k}" for k in range(1, pres.size + 1)], name="mode"))


# ============================================================================ Table 3 by updating
#: Kind of each mode of the paper's Table 3 (same order as PAPER["table3"]): "rigid" (0 Hz),
#: "bearing" (a gear centre normal to the line of action, sqrt(k_bearing / m): the 650 and
#: 970 Hz repeated in every system) or "mesh" (every other mode). Which of B's two 650 Hz is
#: the bearing mode cannot be told from the printed numbers (equal values: no difference).
TABLE3_KINDS: dict[str, str] = {"A": "rmbmbmmm", "B": "rmbmmbmm", "AB": "rmmmbbmmmbbmmmm"}
_KIND = {"r": "rigid", "b": "bearing", "m": "mesh"}

#: The reducer's parameters updated to Table 3 (dotted paths of reducer.toml). Kept at the
#: values the paper states or the model family fixes: the shaft torsional stiffness 1e5 N m/rad
#: (the paper's section 4.4), the gear geometry (module, teeth, pressure angle: [task]), the
#: damping (no effect on the undamped modes) and the joints (no effect on the rigid coupling).
UPDATE_NAMES = ("mass.pinion", "mass.wheel", "inertia.pinion", "inertia.wheel",
                "inertia.motor", "inertia.receiver", "inertia.coupling", "stiffness.mesh",
                "stiffness.bearing")

_RHO_STEEL = 7850.0  # kg/m^3
_FACE_WIDTH = (0.010, 0.060)  # m
_C_PRIME = (1.0e10, 2.0e10)  # N/m^2, mesh stiffness per unit face width


def physical_bounds(params: Mapping[str, Any] | None = None) -> dict[str, tuple[float, float,
                                                                               str]]:
    """Physical bounds of :data:`UPDATE_NAMES`: ``{name: (lower, upper, why)}`` (SI units).

    * gear inertias: solid steel discs of the pitch radius (``rho pi r^4 b / 2``, rho = 7850
      kg/m^3; a webbed gear is lighter), face width b from 10 mm (3.3 modules) to 60 mm (the
      pinion's pitch diameter, b/d1 = 1, the usual limit);
    * mesh stiffness: ``c' b`` with the mesh stiffness per unit face width c' = 1-2e10 N/m^2
      (ISO 6336-1's c_gamma about 14-20 N/(mm um)) over the same face widths;
    * bearing stiffness 1e7-1e9 N/m (rolling bearings of shafts this size; the paper's section
      4.5 varies it in that range);
    * translational masses (gear, shaft and bearing shares): from the gear alone at b = 10 mm
      to 30 kg (pinion) / 60 kg (wheel), heavier than any shaft line of this size;
    * motor and receiver inertias 1e-4-0.1 kg m^2 (rotors of 0.1-30 kW machines);
    * coupling inertia 1e-7-1e-3 kg m^2.
    """
    d = reducer.derived_parameters(_params(params), "A")
    b0, b1 = _FACE_WIDTH
    disc = lambda r, b: _RHO_STEEL * math.pi * r**4 * b / 2  # noqa: E731
    gear = lambda r, b: _RHO_STEEL * math.pi * r**2 * b  # noqa: E731
    fw = f"solid steel disc of the pitch radius, face width {b0 * 1e3:g}-{b1 * 1e3:g} mm"
    return {
        "mass.pinion": (gear(d["r_p"], b0), 30.0, "from the gear alone to a heavy shaft line"),
        "mass.wheel": (gear(d["r_w"], b0), 60.0, "from the gear alone to a heavy shaft line"),
        "inertia.pinion": (disc(d["r_p"], b0), disc(d["r_p"], b1), fw),
        "inertia.wheel": (disc(d["r_w"], b0), disc(d["r_w"], b1), fw),
        "inertia.motor": (1e-4, 0.1, "rotors of 0.1-30 kW machines"),
        "inertia.receiver": (1e-4, 0.1, "rotors of 0.1-30 kW machines"),
        "inertia.coupling": (1e-7, 1e-3, "couplings of shafts this size"),
        "stiffness.mesh": (_C_PRIME[0] * b0, _C_PRIME[1] * b1,
                           "c' b, c' = 1-2e10 N/m^2 (ISO 6336), same face widths"),
        "stiffness.bearing": (1e7, 1e9, "rolling bearings; the paper's section 4.5 range"),
    }


def table3_targets(rel_std: float = 0.01) -> list:
    """Table 3 as :class:`fbslab.updating.ModalTarget` s of the models ``A``, ``B`` and ``AB``
    (rigid coupling), paired by kind (:data:`TABLE3_KINDS`) and by order within a kind.

    ``rel_std``: the relative standard deviation given to every printed frequency (1 %: the
    paper prints them rounded to 10 Hz, and the question asked is "within a few %")."""
    from .updating import ModalTarget, pair_by_kind, reducer_mode_kinds

    out = []
    for key in ("A", "B", "AB"):
        f = np.asarray(PAPER["table3"][key], float)
        kinds = [_KIND[c] for c in TABLE3_KINDS[key] if c != "r"]
        out.append(ModalTarget(f, rel_std=rel_std, model=key, name=key,
                               pairing=pair_by_kind(kinds, reducer_mode_kinds)))
    return out


def update_table3(params: Mapping[str, Any] | None = None, *, physical: bool = True,
                  names: Sequence[str] = UPDATE_NAMES, rel_std: float = 0.01):
    """Update the reducer's uncertain parameters to the whole of Table 3 (A, B and AB).

    Parameters
    ----------
    params : dict, optional
        Start (default the embedded default); starts outside the bounds are moved onto them.
    physical : bool
        Within :func:`physical_bounds`; False: the gear inertias unbounded (1e-5-1 kg m^2),
        every other bound kept.

    Returns
    -------
    fbslab.updating.UpdateResult
    """
    from .updating import Parameter, reducer_family, update

    p = _params(params)
    bounds = {k: v[:2] for k, v in physical_bounds(p).items() if k in names}
    if not physical:
        for k in ("inertia.pinion", "inertia.wheel"):
            if k in bounds:
                bounds[k] = (1e-5, 1.0)
    fam = reducer_family(list(names), p)
    pars = []
    for par in fam.parameters.values():
        lo, hi = bounds.get(par.name, (0.0, math.inf))
        start = min(max(par.start, lo * (1 + 1e-9)), hi * (1 - 1e-9))
        pars.append(Parameter(par.name, start, lo, hi))
    return update(fam, table3_targets(rel_std), pars, max_evaluations=500)


def table3_modes(params: Mapping[str, Any] | None = None) -> pd.DataFrame:
    """Table 3 against the reducer at ``params``, paired by kind and order (the contract of
    ``table3.csv``): columns ``system`` (A, B, AB), ``mode`` (1-based, the paper's order),
    ``kind``, ``paper_hz``, ``fbslab_hz``, ``difference_pct`` (NaN for 0 Hz)."""
    from .updating import _Problem, reducer_family

    p = _params(params)
    fam = reducer_family([], p)
    prob = _Problem(fam, [], table3_targets())
    ev = prob.evaluate(np.zeros(0), jacobian=False, strict=True)
    rows = []
    for info in ev["modal"]:
        t = info["target"]
        kinds = [_KIND[c] for c in TABLE3_KINDS[t.label]]
        model_hz = np.zeros(t.frequencies_hz.size)
        model_hz[info["elastic"]] = info["model_hz"]
        for j, (fp, fm) in enumerate(zip(t.frequencies_hz, model_hz)):
            rows.append({"system": t.label, "mode": j + 1, "kind": kinds[j], "paper_hz": fp,
                         "fbslab_hz": fm,
                         "difference_pct": 100 * (fm / fp - 1) if fp > 0 else np.nan})
    return pd.DataFrame(rows)


def table3_floor(bounds: Mapping[str, tuple[float, ...]] | None = None,
                 params: Mapping[str, Any] | None = None, tol: float = 0.05) -> pd.DataFrame:
    """Lowest natural frequencies any parameter set within ``bounds`` can give (a proof).

    Rayleigh's monotonicity theorem: every eigenvalue ``lambda_k`` of ``K phi = lambda M phi``
    (counted by rank) is non-decreasing in K and non-increasing in M in the Loewner order.
    Each stiffness of the reducer adds a positive semi-definite term to K and each mass or
    inertia one to M, so over a box of bounds ``lambda_k`` is smallest at the corner with every
    stiffness at its lower bound and every mass and inertia at its upper bound. The coupling
    inertia is first bounded by Table 3's 33,628 Hz: the top mode is largest at the opposite
    corner, so ``I_c`` may not exceed the value that puts it there at ``(1 - tol)`` 33,628 Hz.

    Returns
    -------
    DataFrame, one row per system and rank: ``system``, ``rank`` (1-based, ascending),
    ``floor_hz`` (no parameter set within the bounds has a lower k-th mode), ``paper_hz``
    (the paper's k-th frequency) and ``floor_excess_pct`` (> 100 tol: Table 3 unreachable).
    """
    from .updating import reducer_values

    p = _params(params)
    b = {k: v[:2] for k, v in (bounds or physical_bounds(p)).items()}
    soft = {n: (v[1] if n.split(".")[0] in ("mass", "inertia") else v[0]) for n, v in b.items()}
    stiff = {n: (v[0] if n.split(".")[0] in ("mass", "inertia") else v[1]) for n, v in b.items()}

    def modes(values: Mapping[str, float], key: str) -> np.ndarray:
        q = reducer_values(values, p)
        m = reducer.stage(q, key) if key in ("A", "B") else reducer.full_model(q, "rigid")
        return np.sort(m.normal_modes()[0])

    top = (1 - tol) * max(PAPER["table3"]["A"])
    lo, hi = b["inertia.coupling"]
    if modes({**stiff, "inertia.coupling": lo}, "A")[-1] >= top:
        for _ in range(80):  # bisection on ln I_c
            mid = math.sqrt(lo * hi)
            lo, hi = (mid, hi) if modes({**stiff, "inertia.coupling": mid}, "A")[-1] >= top \
                else (lo, mid)
    ic = lo
    rows = []
    for key in ("A", "B", "AB"):
        f = modes({**soft, "inertia.coupling": ic}, key)
        pap = np.sort(np.asarray(PAPER["table3"][key], float))
        for k, (fl, fp) in enumerate(zip(f, pap)):
            rows.append({"system": key, "rank": k + 1, "floor_hz": fl, "paper_hz": fp,
                         "floor_excess_pct": 100 * (fl / fp - 1) if fp > 0 else np.nan,
                         "coupling_inertia_max": ic})
    return pd.DataFrame(rows)


def updated_parameters() -> dict:
    """The parameter set updated to Table 3, ``data/reducer_updated.toml`` (with its sources;
    see :func:`update_table3`)."""
    from importlib import resources

    ref = resources.files("fbslab").joinpath("data/reducer_updated.toml")
    with resources.as_file(ref) as path:
        return reducer.load_parameters(path)


def table3_report(params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Table 3 on three parameter sets, the updated parameters and the proof of the bound.

    * ``table3``: the contract table (:func:`table3_modes`) of the **updated** set
      (:func:`updated_parameters`: ``fbslab_hz``, ``difference_pct``), with the columns
      ``original_hz`` / ``original_difference_pct`` of ``params`` (default the embedded
      default) and ``physical_hz`` / ``physical_difference_pct`` of the best set within
      :func:`physical_bounds` (:func:`update_table3` from ``params``);
    * ``parameters``: per updated parameter, the original, updated and physical values, the
      standard errors of both fits (1 % per printed frequency), bounds and why;
    * ``floor``: :func:`table3_floor` (no set within the physical bounds does better);
    * ``identifiability``: of the unbounded fit (the updated set re-fitted from ``params``).
    """
    p = _params(params)
    upd = updated_parameters()
    t3 = table3_modes(upd)
    orig = table3_modes(p)
    phys = update_table3(p, physical=True)
    free = update_table3(p, physical=False)
    t3["original_hz"] = orig["fbslab_hz"].to_numpy()
    t3["original_difference_pct"] = orig["difference_pct"].to_numpy()
    pm = phys.table("modes")
    t3["physical_hz"] = pm["model_hz"].to_numpy()
    t3["physical_difference_pct"] = pm["difference_pct"].to_numpy()
    bounds = physical_bounds(p)
    pt, ft = phys.table(), free.table()
    from .updating import _reducer_start

    rows = []
    for n in UPDATE_NAMES:
        rows.append({"parameter": n, "original": _reducer_start(p, n),
                     "updated": _reducer_start(upd, n), "updated_std": ft.loc[n, "std"],
                     "refit_from_original": ft.loc[n, "value"],
                     "physical": pt.loc[n, "value"], "physical_std": pt.loc[n, "std"],
                     "physical_at_bound": pt.loc[n, "at_bound"],
                     "lower": bounds[n][0], "upper": bounds[n][1], "bounds_why": bounds[n][2]})
    rows.append({"parameter": "stiffness.shaft_torsion",
                 "original": float(p["stiffness"]["shaft_torsion"]),
                 "updated": float(upd["stiffness"]["shaft_torsion"]),
                 "physical": float(p["stiffness"]["shaft_torsion"]),
                 "bounds_why": "kept: the paper's value (section 4.4)"})
    floor = table3_floor(bounds, p)
    return {"table3": t3, "parameters": pd.DataFrame(rows), "floor": floor,
            "identifiability": free.identifiability(), "physical": phys, "refit": free}


# ============================================================================ output
def _write(out: str | Path, figures: Mapping[str, Any], tables: Mapping[str, pd.DataFrame]
           ) -> tuple[list[str], list[str]]:
    """Write figures (PNG) and tables (CSV) into ``out`` through
    :func:`fbslab._outputs.staged_outputs`: every file is staged and all are published
    together at the end, or none if any fails (the folder is created only then)."""
    from matplotlib import rc_context

    from ._outputs import staged_outputs
    from .plot.frf import STYLE, savefig_once

    d = Path(out)
    if d.exists() and not d.is_dir():
        raise ValidationError(f"--out: {d} exists and is not a folder")
    fig_paths, tab_paths = [], []
    with staged_outputs() as staged, rc_context(STYLE), \
            progress("study: figures", total=len(figures)) as bar:
        for name, fig in figures.items():
            path = d / f"{name}.png"
            bar.update(0, note=f"saving {path.name}")
            savefig_once(fig, staged.path(path), format="png", dpi=STYLE["savefig.dpi"])
            fig_paths.append(str(path))
            bar.update(note=path.name)
        for name, df in tables.items():
            path = d / f"{name}.csv"
            plain = isinstance(df.index, pd.RangeIndex) and df.index.name is None
            df.to_csv(staged.path(path), float_format="%.10g", index=not plain)
            tab_paths.append(str(path))
    return fig_paths, tab_paths


def _frfs_of(configs: Sequence[_Config], freq: np.ndarray, dofs: Sequence[str], study: str
             ) -> dict[str, tuple[FRF, FRF, float]]:
    """``{config key: config.frfs(freq, dofs, dofs)}``, with one progress step per computed
    configuration (:mod:`fbslab.progress`: stderr, off when it is not a terminal)."""
    out = {}
    with progress(f"{study}: configurations", total=len(configs)) as bar:
        for c in configs:
            out[c.key] = c.frfs(freq, dofs, dofs)
            bar.update(note=c.key)
    return out


def _collect(figures: Mapping[str, Any], tables: Mapping[str, pd.DataFrame]
             ) -> tuple[dict[str, Any], dict[str, pd.DataFrame]]:
    return dict(figures), dict(tables)


def _summary(name: str, figs: Mapping[str, Any], tabs: Mapping[str, pd.DataFrame], t0: float,
             **extra: Any) -> StudyResult:
    return StudyResult(name, dict(figs), dict(tabs), extra, time.perf_counter() - t0)


def _note_errors(errors: Mapping[str, float]) -> str:
    worst = max(errors.values())
    return (f"coupled FRFs: receptance coupling of the subsystem FRFs; grey band: direct full "
            f"model; max relative error (line-wise Frobenius) {worst:.1e}")


def _curves(configs: Sequence[_Config], results: Mapping[str, tuple[FRF, FRF, float]],
            output: str, input: str, styles: Mapping[str, Mapping[str, Any]] | None = None):
    """Curves of one panel: every config's exact FRF (grey band) under its substructured one."""
    from .plot.frf import TRUTH, Curve

    curves = []
    for k, cfg in enumerate(configs):
        sub, exact, _ = results[cfg.key]
        curves.append(Curve.from_frf(exact, output, input,
                                     "direct full model (exact)" if k == 0 else "_nolegend_",
                                     **TRUTH))
    for cfg in configs:
        sub, exact, _ = results[cfg.key]
        st = dict((styles or {}).get(cfg.key, {}))
        curves.append(Curve.from_frf(sub, output, input, cfg.label, **st))
    return curves


def _peak_check(configs: Sequence[_Config], results: Mapping[str, tuple[FRF, FRF, float]]
                ) -> pd.DataFrame:
    """Peak estimator on the substructured FRFs against the exact poles, per configuration."""
    rows = []
    for cfg in configs:
        sub = results[cfg.key][0]
        exact = cfg.frequencies()
        est = peak_frequencies(sub, BAND)
        m = match_frequencies(exact, est, rtol=0.01, names=("exact", "peaks"))
        ok = m["status"] == "matched"
        rows.append({"config": cfg.key, "label": cfg.label,
                     "max_rel_error_vs_exact": results[cfg.key][2],
                     "exact_modes_in_band": int(exact.size), "peaks_found": len(est),
                     "peaks_matched": int(ok.sum()),
                     "exact_modes_missed_by_peaks": int((m["status"] == "missed").sum()),
                     "max_peak_deviation_pct": float(np.abs(m.loc[ok, "difference_pct"]).max())
                     if ok.any() else np.nan})
    return pd.DataFrame(rows).set_index("config")


def _kramer_coupled(params: Mapping[str, Any], threshold: float = COUPLED_SHIFT) -> np.ndarray:
    """Coupled-mode flags of the Kramer model at ``params`` (one per normal mode).

    The same criterion as :func:`coupled_modes`, seen from this model: each of its modes is
    followed up to a near-rigid joint (``1e4`` times the stiffest case) and down to the
    softest case; coupled when it moves by more than ``threshold`` between the two."""
    k0 = float(params["coupling"]["kramer"]["k_theta"])
    cases = [float(k) for k in params["study"]["coupling_cases"]]
    base = reducer.full_model(params, "kramer")
    ends = []
    for k1 in (1e4 * max(cases), min(cases)):
        if k1 == k0:
            ends.append(base.normal_modes()[0])
            continue
        vals, _ = _geom_path([k0, k1], per_decade=24)
        make = _linear_family(base, reducer.full_model(_kramer(params, k1), "kramer"), k0, k1)
        models = [base] + [make(k) for k in vals]
        ends.append(track_modes(models)[-1])
    hi, lo = ends
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.abs(lo - hi) > threshold * hi


def _changes(base: _Config, variants: Sequence[tuple[_Config, Callable[[float], dict], float,
                                                     float]],
             coupled: np.ndarray | None = None) -> pd.DataFrame:
    """Natural frequency changes from ``base`` to each variant, modes followed by continuation.

    ``variants``: (config, params_of(value), base value, variant value); ``coupled``: flags
    of the base modes (:func:`_kramer_coupled`), added as a column."""
    f0 = base.full.normal_modes()[0]
    share = _energy_share_A(base.full)
    df = pd.DataFrame({"base_hz": f0, "energy_in_A": share})
    if coupled is not None:
        df["coupled"] = coupled
    for cfg, make, v0, v1 in variants:
        vals, _ = _geom_path([v0, v1], per_decade=40)
        family = _linear_family(base.full, reducer.full_model(make(v1), cfg.coupling), v0, v1)
        models = [base.full] + [family(v) for v in vals]
        tr = track_modes(models)[-1]
        df[f"{cfg.key}_hz"] = tr
        df[f"{cfg.key}_change_pct"] = 100 * (tr - f0) / np.where(f0 > 0, f0, np.nan)
    df = df[f0 > 0].reset_index(drop=True)
    df.insert(0, "in_band", df["base_hz"] <= FMAX)
    df.index = pd.RangeIndex(1, len(df) + 1, name="mode")
    return df


# ============================================================================ studies
def _compute_validation(params: Mapping[str, Any] | None = None) -> StudyResult:
    """Section 4.1: substructuring against the direct full model; Tables 1 and 3.

    * For the three coupling models, the 16 x 16 FRF matrix coupled from the subsystem FRFs
      (receptance coupling, eq. 1, and LM-FBS) against the direct full model: the paper's
      "exact agreement" is a max relative error of ~1e-11 (round-off of the free subsystems'
      rigid-body receptance at 2 Hz), FRAC = 1 on every entry.
    * Figure 4 kind: ``B.y3/B.y3`` (radial direction of the third bearing) with the Kramer
      joint, substructured against direct, inset around the first coupled mode.
    * Table 3 (:func:`table3`), Table 1 (:func:`table1`, another configuration: only its
      internal consistency can be checked), and its analogue for our reducer: natural
      frequencies estimated from the substructured FRFs (modal fit) against the direct
      model's poles.

    * Table 3 by model updating (:func:`table3_report`): ``table3.csv`` (the contract:
      ``system, mode, paper_hz, fbslab_hz, difference_pct`` of the updated set, and the
      columns of this run's set and of the best physical set), ``table3-parameters.csv``,
      ``table3-floor.csv`` (the proof that the physical bounds cannot reach it) and
      ``table3-identifiability.csv``.

    Files: ``validation.csv`` (errors), ``validation-table1.csv``,
    ``validation-table1-fbslab.csv``, ``table3.csv``, ``table3-parameters.csv``,
    ``table3-floor.csv``, ``table3-identifiability.csv``, ``table3.png``,
    ``validation-fig4-y3.png``, ``validation-error.png``.
    """
    from .plot.frf import TRUTH, Curve, frf_figure

    t0 = time.perf_counter()
    p = _params(params)
    freq = frequency_grid()
    labels = reducer.labels("A") + reducer.labels("B")
    rows, lines, frfs = [], {}, {}
    with progress("validation: couplings", total=len(reducer.COUPLINGS)) as bar:
        for coupling in reducer.COUPLINGS:
            bar.update(0, note=coupling)
            full = reducer.full_model(p, coupling)
            exact = full.frf(freq, outputs=labels, inputs=labels)
            frfs[(coupling, "direct")] = exact
            for method in ("receptance", "lm-fbs"):
                t = time.perf_counter()
                sub = substructure(p, coupling, freq, labels, labels, method)
                dt = time.perf_counter() - t
                frfs[(coupling, method)] = sub
                line = relative_error(sub, exact, kind="line")
                lines[(coupling, method)] = line
                pw = relative_error(sub, exact, kind="pointwise")
                fr = frac(sub, exact)
                rows.append({"coupling": coupling, "method": method,
                             "max_rel_error": float(line.max()),
                             "median_rel_error": float(np.median(line)),
                             "worst_line_hz": float(freq[int(np.argmax(line))]),
                             "max_pointwise_rel_error": float(pw.max()),
                             "min_frac": float(np.nanmin(fr)),
                             "coupling_time_s": dt})
            rows.append({"coupling": coupling, "method": "lm-fbs vs receptance",
                         "max_rel_error": max_relative_error(frfs[(coupling, "lm-fbs")],
                                                             frfs[(coupling, "receptance")]),
                         "min_frac": float(np.nanmin(frac(frfs[(coupling, "lm-fbs")],
                                                          frfs[(coupling, "receptance")])))})
            bar.update()
    errors = pd.DataFrame(rows)
    max_err = float(errors.loc[errors["method"].isin(["receptance", "lm-fbs"]),
                               "max_rel_error"].max())

    # Table 1 analogue: natural frequencies from the substructured FRFs (Kramer joint).
    kramer = reducer.full_model(p, "kramer")
    direct_f = natural_frequencies(kramer, BAND).frequencies_hz
    sub_k = frfs[("kramer", "receptance")]
    # Inputs that excite both copies of each double root (A's and B's mesh-free bearing modes
    # coincide exactly: A.x2 and B.x4 at 650 Hz, A.x1 and B.x3 at 970 Hz): with one input per
    # pair a repeated root is a rank-1 residue, one peak and one pole, and cannot be split.
    est = natural_frequencies(sub_k.select(None, ["A.x1", "A.x2", "B.x3", "B.x4"]),
                              (5.0, FMAX - 10.0))
    t1 = match_frequencies(direct_f, est, rtol=0.01, names=("direct", "substructured"))
    t1.insert(0, "method", est.method)
    t1.index = pd.RangeIndex(1, len(t1) + 1, name="mode")

    # Figures.
    cy = [Curve.from_frf(frfs[("kramer", "direct")], "B.y3", "B.y3",
                         "direct full model (exact)", **TRUTH),
          Curve.from_frf(frfs[("kramer", "receptance")], "B.y3", "B.y3",
                         "substructured: receptance coupling (eq. 1)"),
          Curve.from_frf(frfs[("kramer", "lm-fbs")], "B.y3", "B.y3",
                         "substructured: LM-FBS", ls="--")]
    f1 = float(direct_f[0])
    kc = float(p["coupling"]["kramer"]["k_theta"])
    fig4 = frf_figure([cy], titles=["B.y3/B.y3: radial direction of the third bearing, "
                                    f"Kramer joint k_theta = {kc:.3g} N m/rad"],
                      insets=[(0.85 * f1, 1.15 * f1)],
                      note=f"max relative error substructured vs direct: {max_err:.1e} "
                           f"(all 16x16 entries, all couplings); inset: first coupled mode "
                           f"{f1:.1f} Hz")
    fig_err = _error_figure(freq, lines)
    rep = table3_report(p)
    t3u = rep["table3"]
    figs, tabs = _collect({"validation-fig4-y3": fig4, "validation-error": fig_err,
                              "table3": _table3_figure(t3u)},
                        {"validation": errors, "validation-table1": table1(),
                         "validation-table1-fbslab": t1, "table3": t3u,
                         "table3-parameters": rep["parameters"],
                         "table3-floor": rep["floor"],
                         "table3-identifiability": rep["identifiability"]})
    matched = t1["status"] == "matched"
    missed = t1.loc[t1["status"] == "missed", "direct_hz"].to_numpy()
    repeated = all(np.sum(np.isclose(direct_f, f, rtol=1e-6)) > 1 for f in missed)
    why = (" (repeated natural frequencies: A's and B's mesh-free bearing modes coincide "
           "exactly and give one peak, one pole)" if missed.size and repeated else "")
    paper_err = table1()["recomputed error (%)"]
    notes = [
        "substructured = direct to round-off for every coupling model and both methods "
        f"(max relative error {max_err:.1e}, FRAC = 1): the paper's 'exact agreement'.",
        "Table 1 is the paper's motor-gearbox configuration after Hmida et al. (parameters not "
        f"given): not reproducible. Its F1 error is {paper_err.iloc[0]:.1f} % (18 vs 26 Hz), "
        f"printed as 0.3 %; F2's {paper_err.iloc[1]:.2f} % is printed nowhere; F2-F11 agree "
        f"within {paper_err.iloc[1:].max():.2f} %. What compares is the method: our analogue "
        "(validation-table1-fbslab.csv), natural frequencies estimated from the substructured "
        f"FRFs by {est.method} against the direct model's poles: {int(matched.sum())} of "
        f"{direct_f.size} matched within "
        f"{float(np.abs(t1.loc[matched, 'difference_pct']).max()):.1e} %, "
        + (f"missed {[round(float(f), 1) for f in missed]} Hz{why}." if missed.size
           else "none missed, repeated roots included."),
        "Table 3 (table3.csv, modes paired by kind - bearing or mesh - and by order): the "
        f"updated set (data/reducer_updated.toml) is within {_absmax(t3u['difference_pct']):.2f}"
        " % of every nonzero mode; the parameter set of this run within "
        f"{_absmax(t3u['original_difference_pct']):.1f} % (original_*), the best set within the "
        f"physical bounds within {_absmax(t3u['physical_difference_pct']):.1f} % (physical_*; "
        "bounds in table3-parameters.csv).",
        "no parameter set within the physical bounds reaches Table 3 (table3-floor.csv, "
        "Rayleigh's monotonicity): " + "; ".join(
            f"{r.system}'s mode {r.rank} cannot fall below {r.floor_hz:.0f} Hz (paper "
            f"{r.paper_hz:.0f} Hz, {r.floor_excess_pct:+.0f} %)"
            for r in rep["floor"].itertuples() if r.floor_excess_pct > 5) + ". "
        "The updated set reaches it with gear inertias "
        f"{_ratio(rep, 'inertia.pinion'):.1f}x (pinion) and {_ratio(rep, 'inertia.wheel'):.1f}x "
        "(wheel) the upper bound (solid steel discs 60 mm wide); see README.",
    ]
    return _summary("validation", figs, tabs, t0, max_coupling_error=max_err,
                    errors=_py(errors.to_dict(orient="records")),
                    table1_fbslab_method=est.method, notes=notes)


def _table3_figure(t3: pd.DataFrame):
    """Table 3: each set's natural frequency against the paper's, per system (one panel each).

    x: the paper's frequency (Hz, log axis); y: the difference to the paper (%), for the
    updated set, this run's set and the best physical set; grey band: +-5 %."""
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    from .plot.frf import PALETTE, STYLE

    sets = [("original_difference_pct", "this run's set (original)", PALETTE[1], "s"),
            ("physical_difference_pct", "best set within the physical bounds", PALETTE[3], "^"),
            ("difference_pct", "updated set (reducer_updated.toml)", PALETTE[0], "o")]
    with rc_context(STYLE):
        fig = Figure(figsize=(10.0, 4.2), layout="constrained")
        axes = fig.subplots(1, 3, sharey=True)
        for ax, key in zip(axes, ("A", "B", "AB")):
            d = t3[(t3["system"] == key) & (t3["paper_hz"] > 0)]
            ax.axhspan(-5, 5, color="0.85", zorder=0, label="±5 %")
            ax.axhline(0, color="0.4", lw=0.8)
            for col, label, color, marker in sets:
                ax.plot(d["paper_hz"], d[col], ls="none", marker=marker, ms=5, color=color,
                        label=label, mfc="none" if marker != "o" else color)
            ax.set_xscale("log")
            ax.set_xlabel("paper's natural frequency (Hz)")
            ax.set_title({"A": "subsystem A", "B": "subsystem B",
                          "AB": "rigidly coupled system AB"}[key])
        axes[0].set_ylabel("difference to Table 3 (%)")
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
        fig.suptitle("Table 3 of Bouslema et al. (2022): natural frequencies by model updating")
    return fig


def _absmax(col: pd.Series) -> float:
    return float(np.nanmax(np.abs(col.to_numpy(dtype=float))))


def _ratio(rep: Mapping[str, Any], name: str) -> float:
    row = rep["parameters"].set_index("parameter").loc[name]
    return float(row["updated"] / row["upper"])


def _error_figure(freq: np.ndarray, lines: Mapping[tuple[str, str], np.ndarray]):
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    from .plot.frf import PALETTE, STYLE

    with rc_context(STYLE):
        fig = Figure(figsize=(7.5, 3.6), layout="constrained")
        ax = fig.add_subplot()
        for k, ((coupling, method), e) in enumerate(lines.items()):
            ax.semilogy(freq, np.maximum(e, 1e-17), color=PALETTE[k // 2],
                        ls="-" if method == "receptance" else "--", lw=0.9,
                        label=f"{coupling}, {method}")
        ax.axhline(1e-9, color="k", lw=0.8, ls=":", label="1e-9 (test bound)")
        ax.set_xlim(freq[0], freq[-1])
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("‖H_sub − H_direct‖_F / ‖H_direct‖_F")
        ax.set_title("substructured vs direct, 16x16 FRF matrix per line "
                     "(receptance coupling = LM-FBS)")
        ax.legend(ncol=3, loc="upper right", fontsize=7)
    return fig


def _compute_coupling_stiffness(params: Mapping[str, Any] | None = None) -> StudyResult:
    """Section 4.3, Figure 5: the Kramer joint's cases 1-3 and the rigid coupling.

    The torsional stiffnesses of the cases are ``[study].coupling_cases`` (1e4, 5e4, 5e5
    N m/rad), chosen so that the *first* coupled mode falls to the paper's fraction of its
    rigid value (157/257, 224/257, 253/257); the second and third coupled modes are
    predictions. Our coupled modes are higher than the paper's (324/715/905 Hz against
    257/625/872 Hz rigid), and move more for the second one (-15 % against -9 % in case 1):
    the model is not the paper's (Table 2 lost; mesh modes stiffer).

    Files: ``coupling-stiffness.csv`` (first coupled modes, ours against the paper),
    ``coupling-stiffness-modes.csv`` (every mode followed from rigid to the cases),
    ``coupling-stiffness-errors.csv`` (substructured vs exact, peak cross-check),
    ``coupling-stiffness-fig5.png``.
    """
    from .plot.frf import frf_figure

    t0 = time.perf_counter()
    p = _params(params)
    ks = [float(k) for k in p["study"]["coupling_cases"]]
    freq = frequency_grid()
    configs = [_Config("rigid", "rigid coupling", p, "rigid")]
    configs += [_Config(f"case {j + 1}", f"case {j + 1}: k_theta = {k:.3g} N m/rad",
                        _kramer(p, k), "kramer") for j, k in enumerate(ks)]
    dofs = ["A.y2", "A.theta22"]
    results = _frfs_of(configs, freq, dofs, "coupling-stiffness")
    modes = coupled_modes(p)
    first = modes.loc[modes["coupled"]].head(3)
    rows = []
    for cfg in configs:
        col = "rigid_hz" if cfg.key == "rigid" else f"{cfg.key}_hz"
        ours = first[col].to_numpy()
        pap = np.asarray(PAPER["section_4_3"][cfg.key], float)
        for r in range(3):
            rows.append({"config": cfg.key, "coupled_mode": r + 1, "fbslab_hz": ours[r],
                         "paper_hz": pap[r], "diff_pct": 100 * (ours[r] - pap[r]) / pap[r],
                         "fbslab_ratio_to_rigid": ours[r] / first["rigid_hz"].iloc[r],
                         "paper_ratio_to_rigid": pap[r] / PAPER["section_4_3"]["rigid"][r]})
    table = pd.DataFrame(rows)
    table["ratio_diff_pct"] = 100 * (table["fbslab_ratio_to_rigid"]
                                     / table["paper_ratio_to_rigid"] - 1)
    checks = _peak_check(configs, results)
    errs = {c.key: results[c.key][2] for c in configs}
    f1 = float(first["rigid_hz"].iloc[0])
    lo = float(first[[f"case {j + 1}_hz" for j in range(len(ks))]].iloc[0].min())
    fig = frf_figure([_curves(configs, results, "A.y2", "A.y2"),
                      _curves(configs, results, "A.theta22", "A.theta22")],
                     titles=["(a) radial direction of the second bearing, A.y2/A.y2",
                             "(b) torsional direction (coupling), A.theta22/A.theta22"],
                     suptitle="Effect of the coupling's torsional stiffness (Kramer joint)",
                     insets=[(0.85 * lo, 1.08 * f1)] * 2, note=_note_errors(errs))
    figs, tabs = _collect({"coupling-stiffness-fig5": fig},
                        {"coupling-stiffness": table, "coupling-stiffness-modes": modes,
                         "coupling-stiffness-errors": checks})
    firsts = {c.key: float(first[("rigid_hz" if c.key == "rigid" else f"{c.key}_hz")].iloc[0])
              for c in configs}
    halves = [float(c.full.normal_modes()[0].max()) for c in configs[1:]]
    d = table.groupby("config")["diff_pct"].apply(lambda s: [round(float(v), 1) for v in s])
    notes = [
        "first three coupled modes (fbslab, Hz): " + "; ".join(
            f"{c.key}: " + ", ".join(f"{v:.0f}" for v in first[
                "rigid_hz" if c.key == "rigid" else f"{c.key}_hz"]) for c in configs),
        "difference to the paper (%): " + "; ".join(f"{k}: {v}" for k, v in d.items()),
        "ratios to rigid of the first coupled mode agree within "
        f"{float(table.loc[table['coupled_mode'] == 1, 'ratio_diff_pct'].abs().max()):.1f} % "
        "(the cases were calibrated on them); modes 2-3 are predictions of a model whose "
        "parameters differ (paper's Table 2 lost, see README).",
        "the Kramer joint's coupling-half mode (undamped) is out of band ("
        + "/".join(f"{h / 1e3:.1f}" for h in halves) + " kHz for cases "
        + "/".join(str(j + 1) for j in range(len(ks)))
        + "); the paper sees a 'connection shaft' mode near 5000 Hz.",
    ]
    return _summary("coupling-stiffness", figs, tabs, t0, first_coupled_mode_hz=firsts,
                    coupled_modes_hz=_py({c.key: first[("rigid_hz" if c.key == "rigid"
                                                        else f"{c.key}_hz")].to_numpy()
                                          for c in configs}),
                    max_rel_error=_py(errs), notes=notes)


def _stage_study(key: str, values: Sequence[float], unit: str,
                 panels: Sequence[tuple[str, str, str]], fig_names: Sequence[tuple[str, list[int]]],
                 params: Mapping[str, Any] | None, suptitle: str) -> tuple[dict, pd.DataFrame, list[_Config]]:
    """Shared body of the shaft and bearing studies: a stiffness of A or of B changed alone."""
    from .plot.frf import frf_figure

    p = _params(params)
    v0, v1 = float(values[0]), float(values[-1])
    if v0 != float(p["stiffness"][key]):
        p = _params(p, {"stiffness": {key: v0}})
    freq = frequency_grid()
    base = _Config("base", f"{key.replace('_', ' ')} {v0:.3g} {unit} (A and B)", p, "kramer")
    varA = _Config("A", f"A: {v1:.3g} {unit}", _stage(p, "A", key, v1), "kramer")
    varB = _Config("B", f"B: {v1:.3g} {unit}", _stage(p, "B", key, v1), "kramer")
    rigid = _Config("rigid", f"rigid coupling, {v0:.3g} {unit}", p, "rigid")
    configs = [base, varA, varB, rigid]
    dofs = sorted({o for o, _, _ in panels} | {i for _, i, _ in panels})
    results = _frfs_of(configs, freq, dofs, key.replace("_", "-"))
    table = _changes(base, [(varA, lambda v: _stage(p, "A", key, v), v0, v1),
                            (varB, lambda v: _stage(p, "B", key, v), v0, v1)],
                     coupled=_kramer_coupled(p))
    # Inset: the first coupled mode (the lowest elastic mode), in every configuration.
    first = [float(table[c].iloc[0]) for c in ("base_hz", "A_hz", "B_hz")]
    first.append(float(rigid.frequencies()[0]))
    fz = first[0]
    zoom = (0.92 * min(first), 1.08 * max(first))
    styles = {"rigid": {"color": "k", "ls": ":", "lw": 1.0}, "B": {"ls": "--"}}
    errs = {c.key: results[c.key][2] for c in configs}
    figs = {}
    for fname, idx in fig_names:
        figs[fname] = frf_figure(
            [_curves(configs, results, panels[j][0], panels[j][1], styles) for j in idx],
            titles=[panels[j][2] for j in idx], suptitle=suptitle,
            insets=[zoom] * len(idx), note=_note_errors(errs))
    checks = _peak_check(configs, results)
    # FRF change of each panel's entry against the base: RMS over the band of the dB change.
    rms_db = {}
    for side in ("A", "B"):
        rms_db[side] = {}
        for o, i, _ in panels:
            a = np.abs(results[side][0].block([o], [i])[:, 0, 0])
            b = np.abs(results["base"][0].block([o], [i])[:, 0, 0])
            rms_db[side][f"{o}/{i}"] = float(np.sqrt(np.mean((20 * np.log10(a / b)) ** 2)))
    return ({"figures": figs, "checks": checks, "errs": errs, "first_mode_hz": fz,
             "rms_db_change": rms_db}, table, configs)


def _kind(row: pd.Series) -> str:
    """``"coupled"``, ``"A"`` or ``"B"`` (where most of the mode's kinetic energy is)."""
    if bool(row.get("coupled", False)):
        return "coupled"
    return "A" if row["energy_in_A"] >= 0.5 else "B"


def _stage_notes(table: pd.DataFrame, what: str) -> tuple[list[str], dict]:
    """What moves when ``what`` of A (of B) is raised: counts per kind of mode, in band."""
    inb = table[table["in_band"]]
    kinds = inb.apply(_kind, axis=1)
    moved: dict[str, Any] = {}
    notes = []
    for side in ("A", "B"):
        ch = inb[f"{side}_change_pct"]
        big = ch.abs() > 1.0
        by_kind = {k: [f"{f:.0f}: {c:+.1f} %" for f, c in zip(inb.loc[big & (kinds == k),
                                                                       "base_hz"],
                                                                ch[big & (kinds == k)])]
                   for k in ("coupled", "A", "B")}
        moved[side] = {"first_coupled_mode_change_pct": float(ch.iloc[0]),
                       "modes_moved_over_1pct": int(big.sum()),
                       "max_change_pct": float(ch.abs().max()),
                       "moved_by_kind": by_kind}
        notes.append(f"{what} of {side} raised: first coupled mode {ch.iloc[0]:+.1f} %; modes "
                     f"moving by > 1 % (base Hz: change) - coupled {by_kind['coupled']}, "
                     f"A-local {by_kind['A']}, B-local {by_kind['B']}.")
    return notes, moved


def _compute_shaft_stiffness(params: Mapping[str, Any] | None = None) -> StudyResult:
    """Section 4.4, Figure 6: shaft torsional stiffness 1e5 and 2e5 N m/rad, A and B apart.

    Kramer joint (case 2, the default), shaft stiffness of both shafts of one subsystem
    changed through ``[subsystem.A.stiffness]`` / ``[subsystem.B.stiffness]``. FRFs of A in
    the radial (``A.y2``) and coupling (``A.theta22``) directions, with the rigid coupling
    for reference, inset around the first coupled mode. The paper gives no numbers here;
    its findings are checked qualitatively in the notes.

    Files: ``shaft-stiffness.csv`` (natural frequency changes, modes followed),
    ``shaft-stiffness-errors.csv``, ``shaft-stiffness-fig6.png``.
    """
    t0 = time.perf_counter()
    p = _params(params)
    vals = p["study"]["shaft_torsion"]
    panels = [("A.y2", "A.y2", "(a) radial direction, A.y2/A.y2"),
              ("A.theta22", "A.theta22", "(b) coupling direction, A.theta22/A.theta22")]
    res, table, _ = _stage_study("shaft_torsion", vals, "N m/rad", panels,
                                 [("shaft-stiffness-fig6", [0, 1])], p,
                                 "Effect of the shaft torsional stiffness (Kramer joint, k_theta = "
                                 f"{float(p['coupling']['kramer']['k_theta']):.3g} N m/rad)")
    figs, tabs = _collect(res["figures"], {"shaft-stiffness": table,
                                              "shaft-stiffness-errors": res["checks"]})
    notes, moved = _stage_notes(table, "shaft torsional stiffness")
    half = table.loc[~table["in_band"], ["base_hz", "A_change_pct", "B_change_pct"]]
    kA, kB = moved["A"]["moved_by_kind"], moved["B"]["moved_by_kind"]
    agree = bool(kA["A"]) and not kB["A"]
    notes.append(
        "paper (Figure 6): A's shaft stiffness moves the coupling and A frequencies, B's only "
        f"the coupling frequency. fbslab: A's shaft moves {len(kA['A'])} A-local and "
        f"{len(kA['coupled'])} coupled modes, B's shaft {len(kB['A'])} A-local and "
        f"{len(kB['coupled'])} coupled modes (> 1 %): "
        + ("the same pattern" if agree else "a different pattern")
        + " (here the 'coupling frequency' is read as the coupled modes; RMS dB change of "
        + ", ".join(f"{e}: A {res['rms_db_change']['A'][e]:.1f} dB, B "
                    f"{res['rms_db_change']['B'][e]:.1f} dB" for e in res["rms_db_change"]["A"])
        + "). The coupling-half modes (out of band, "
        + ", ".join(f"{f / 1e3:.1f} kHz: {a:+.1f} % / {b:+.1f} %" for f, a, b in
                    half.itertuples(index=False))
        + " for A / B) scale with the adjacent shaft stiffness.")
    return _summary("shaft-stiffness", figs, tabs, t0, changes=_py(moved),
                    rms_db_change=_py(res["rms_db_change"]),
                    max_rel_error=_py(res["errs"]), notes=notes)


def _compute_bearing_stiffness(params: Mapping[str, Any] | None = None) -> StudyResult:
    """Section 4.5, Figures 7-8: bearing stiffness 1e8 and 1e9 N/m, A and B apart.

    Kramer joint (case 2). Figure 7: radial (``A.y2``) and rotational (``A.theta21``, the
    wheel of A) directions; Figure 8: coupling direction (``A.theta22``). The mesh-free
    bearing modes scale exactly with ``sqrt(k_bearing)`` (650 -> 2055 Hz, 970 -> 3067 Hz).

    Files: ``bearing-stiffness.csv``, ``bearing-stiffness-errors.csv``,
    ``bearing-stiffness-fig7.png``, ``bearing-stiffness-fig8.png``.
    """
    t0 = time.perf_counter()
    p = _params(params)
    vals = p["study"]["bearing"]
    panels = [("A.y2", "A.y2", "(a) radial direction, A.y2/A.y2"),
              ("A.theta21", "A.theta21", "(b) rotational direction, A.theta21/A.theta21"),
              ("A.theta22", "A.theta22", "coupling direction, A.theta22/A.theta22")]
    res, table, _ = _stage_study("bearing", vals, "N/m", panels,
                                 [("bearing-stiffness-fig7", [0, 1]),
                                  ("bearing-stiffness-fig8", [2])], p,
                                 "Effect of the bearing stiffness (Kramer joint, k_theta = "
                                 f"{float(p['coupling']['kramer']['k_theta']):.3g} N m/rad)")
    figs, tabs = _collect(res["figures"], {"bearing-stiffness": table,
                                              "bearing-stiffness-errors": res["checks"]})
    notes, moved = _stage_notes(table, "bearing stiffness")
    fa = moved["A"]["first_coupled_mode_change_pct"]
    fb = moved["B"]["first_coupled_mode_change_pct"]
    rd = res["rms_db_change"]
    ratio = math.sqrt(float(vals[-1]) / float(vals[0]))
    notes.append(
        "paper (Figures 7-8): A's radial response is more sensitive to A's bearings than to "
        "B's, and B's bearings do not move the coupling frequency in the torsional direction. "
        f"fbslab: RMS dB change of A.y2/A.y2 {rd['A']['A.y2/A.y2']:.1f} dB with A's bearings "
        f"against {rd['B']['A.y2/A.y2']:.1f} dB with B's (A's mesh-free bearing modes move "
        f"by sqrt({float(vals[-1]) / float(vals[0]):g}) = {ratio:.2f}x), as the paper says; but "
        f"the first coupled mode moves by {fb:+.1f} % with B's bearings against {fa:+.1f} % "
        "with A's, because in this model it lives mostly in B (energy_in_A column) - unlike "
        "the paper, whose parameters are lost.")
    return _summary("bearing-stiffness", figs, tabs, t0, changes=_py(moved),
                    rms_db_change=_py(res["rms_db_change"]),
                    max_rel_error=_py(res["errs"]), notes=notes)


def _compute_translational_vs_torsional(params: Mapping[str, Any] | None = None) -> StudyResult:
    """Section 4.6, Figures 9-11: the Nelson-Crandall joint, translational and torsional.

    Translational stiffness ``k_x = k_y`` in 4.62e4, 4.62e7, 4.62e9 N/m (the paper's 462e2,
    462e5, 462e7) at the default ``k_theta``; torsional stiffness ``k_theta`` over the Kramer
    cases at ``k_x = 4.62e7``. Coupled by the paper's second receptance method (three coupling
    DOFs ``x2-x3, y2-y3, theta22-theta31``). Figure 9: torsional direction (``A.theta22``),
    torsional cases; Figure 10: linear (``A.y2``) and torsional (``A.theta22``) directions,
    translational cases; Figure 11: the translational coupling direction, ``B.y3/A.y2`` (the
    response across the translational joint). Rigid coupling (Kramer rigid disc) dotted.

    Finding (fbslab): the first coupled (torsional) mode hardly moves with the translational
    stiffness (< 0.3 % over five decades) and moves by -30/+12 % with the torsional one, as
    the paper says. But the translational stiffness is not negligible for every mode: with
    bearings of 1e8 N/m, 4.62e7 N/m is comparable to them and 4.62e9 N/m locks the two
    bearing housings together, so the mesh/bearing modes move by up to 20 % (4.62e4) and out
    of the band (4.62e9). The paper's "bearing stiffness dominates" holds here only for
    ``k_x << k_bearing``; its bearing stiffness is lost with Table 2.

    Files: ``translational-vs-torsional.csv`` (sensitivities: frequency shifts and FRF
    changes per stiffness), ``translational-vs-torsional-modes.csv`` (modes followed),
    ``translational-vs-torsional-errors.csv``, three PNGs.
    """
    from .plot.frf import frf_figure

    t0 = time.perf_counter()
    p = _params(params)
    kts = [float(v) for v in p["study"]["translational_coupling"]]
    krs = [float(v) for v in p["study"]["coupling_cases"]]
    nc = p["coupling"]["nelson_crandall"]
    kt0, kr0 = float(nc["k_x"]), float(nc["k_theta"])
    k_bear = float(p["stiffness"]["bearing"])
    freq = frequency_grid()
    rigid = _Config("rigid", "rigid coupling", p, "rigid")
    trans = [_Config(f"kt={v:.3g}", f"k_x = k_y = {v:.3g} N/m", _nelson(p, k_t=v),
                     "nelson-crandall") for v in kts]
    tors = [_Config(f"ktheta={v:.3g}", f"k_theta = {v:.3g} N m/rad", _nelson(p, k_theta=v),
                    "nelson-crandall") for v in krs]
    dofs = ["A.y2", "A.theta22", "B.y3"]
    results = _frfs_of([rigid, *trans, *tors], freq, dofs, "translational-vs-torsional")

    # Modes followed from the default joint to each stiffness of the sweeps.
    base = _Config("default", "default", _nelson(p, k_t=kt0, k_theta=kr0), "nelson-crandall")
    tr_changes = _changes(base, [(c, (lambda v: _nelson(p, k_t=v)), kt0, float(v))
                                 for c, v in zip(trans, kts) if float(v) != kt0])
    to_changes = _changes(base, [(c, (lambda v: _nelson(p, k_theta=v)), kr0, float(v))
                                 for c, v in zip(tors, krs) if float(v) != kr0])
    modes = tr_changes.join(to_changes.drop(columns=["in_band", "base_hz", "energy_in_A"]))
    inb = modes[modes["in_band"]]
    entries = (("A.y2", "A.y2"), ("A.theta22", "A.theta22"), ("B.y3", "A.y2"))
    rows = []
    for family, cfgs, vals, unit, v0 in (("translational", trans, kts, "N/m", kt0),
                                         ("torsional", tors, krs, "N m/rad", kr0)):
        ref = next(c for c, v in zip(cfgs, vals) if v == v0)
        for c, v in zip(cfgs, vals):
            col = f"{c.key}_change_pct"
            ch = inb[col].abs() if col in inb else pd.Series(np.zeros(len(inb)))
            row = {"family": family, "stiffness": v, "unit": unit,
                   "first_coupled_mode_hz": float(inb[f"{c.key}_hz"].iloc[0])
                   if col in inb else float(inb["base_hz"].iloc[0]),
                   "first_coupled_mode_shift_pct": float(inb[col].iloc[0]) if col in inb
                   else 0.0,
                   "max_freq_shift_pct": float(ch.max()),
                   "modes_moved_over_1pct": int((ch > 1).sum())}
            for o, i in entries:
                a = np.abs(results[c.key][0].block([o], [i])[:, 0, 0])
                b = np.abs(results[ref.key][0].block([o], [i])[:, 0, 0])
                row[f"rms_db_change {o}/{i}"] = float(np.sqrt(np.mean((20 * np.log10(a / b))
                                                                      ** 2)))
            rows.append(row)
    sens = pd.DataFrame(rows)

    # Figures; insets around the first coupled mode of every configuration shown.
    def zoom(cfgs: Sequence[_Config]) -> tuple[float, float]:
        f1 = [float(c.frequencies()[0]) for c in cfgs]
        return 0.92 * min(f1), 1.08 * max(f1)

    rs = {"rigid": {"color": "k", "ls": ":", "lw": 1.0}}
    errs = {k: v[2] for k, v in results.items()}
    note = _note_errors(errs)
    fig9 = frf_figure([_curves([*tors, rigid], results, "A.theta22", "A.theta22", rs)],
                      titles=["torsional direction, A.theta22/A.theta22"],
                      suptitle=f"Torsional stiffness, Nelson-Crandall joint "
                               f"(k_x = k_y = {kt0:.3g} N/m)",
                      insets=[zoom([*tors, rigid])], note=note)
    fig10 = frf_figure([_curves([*trans, rigid], results, "A.y2", "A.y2", rs),
                        _curves([*trans, rigid], results, "A.theta22", "A.theta22", rs)],
                       titles=["(a) linear direction of the second bearing, A.y2/A.y2",
                               "(b) torsional direction, A.theta22/A.theta22"],
                       suptitle=f"Translational stiffness, Nelson-Crandall joint "
                                f"(k_theta = {kr0:.3g} N m/rad)",
                       insets=[zoom([*trans, rigid])] * 2, note=note)
    fig11 = frf_figure([_curves([*trans, rigid], results, "B.y3", "A.y2", rs)],
                       titles=["translational coupling direction, B.y3/A.y2 (across the joint)"],
                       suptitle=f"Translational stiffness, Nelson-Crandall joint "
                                f"(k_theta = {kr0:.3g} N m/rad)", note=note)
    checks = _peak_check([rigid, *trans, *tors], results)
    figs, tabs = _collect({"translational-vs-torsional-fig9": fig9,
                              "translational-vs-torsional-fig10": fig10,
                              "translational-vs-torsional-fig11": fig11},
                        {"translational-vs-torsional": sens,
                         "translational-vs-torsional-modes": modes,
                         "translational-vs-torsional-errors": checks})
    fam = {f: sens[sens["family"] == f] for f in ("translational", "torsional")}
    first_shift = {f: [round(v, 2) for v in d["first_coupled_mode_shift_pct"]]
                   for f, d in fam.items()}
    max_shift = {f: float(d["max_freq_shift_pct"].max()) for f, d in fam.items()}
    notes = [
        "first coupled (torsional) mode shift (%) against the default joint: translational "
        f"{first_shift['translational']} for k_x = {[f'{v:.3g}' for v in kts]} N/m; torsional "
        f"{first_shift['torsional']} for k_theta = {[f'{v:.3g}' for v in krs]} N m/rad: the "
        "torsional stiffness governs the coupled torsional mode, the translational one does "
        "not (the paper's finding).",
        f"but the largest shift of any in-band mode is {max_shift['translational']:.0f} % for the "
        f"translational sweep against {max_shift['torsional']:.0f} % for the torsional one: "
        f"with bearings of {k_bear:.3g} N/m, k_x = {kts[-1]:.3g} N/m locks the bearing "
        "housings of x2/x3 and y2/y3 together and pushes two mesh/bearing modes out of the "
        f"band, and {kts[0]:.3g} N/m frees them (modes move by up to "
        f"{float(fam['translational']['max_freq_shift_pct'].iloc[0]):.0f} %). The paper's "
        "'bearing stiffness dominates' holds in fbslab only for k_x << k_bearing; the paper's "
        "bearing stiffness is lost with its Table 2.",
        "rms_db_change columns: RMS over 2-4000 Hz of the dB change of each FRF against the "
        "default joint; B.y3/A.y2 (across the joint) is the most sensitive to k_x, as the "
        "paper's Figure 11.",
    ]
    return _summary("translational-vs-torsional", figs, tabs, t0,
                    first_coupled_mode_shift_pct=first_shift, max_shift_pct=max_shift,
                    sensitivity=_py(sens.to_dict(orient="records")),
                    max_rel_error=_py(errs), notes=notes)


_COMPUTE: dict[str, Callable[..., StudyResult]] = {
    "validation": _compute_validation,
    "coupling-stiffness": _compute_coupling_stiffness,
    "shaft-stiffness": _compute_shaft_stiffness,
    "bearing-stiffness": _compute_bearing_stiffness,
    "translational-vs-torsional": _compute_translational_vs_torsional,
}


def compute(name: str, params: Mapping[str, Any] | None = None) -> StudyResult:
    """Compute one of :data:`STUDIES` on ``params`` (default the embedded default); nothing
    is written (:func:`render` writes). Raises :class:`ValidationError` on an unknown name."""
    if name not in _COMPUTE:
        raise ValidationError(f"study: unknown name {name!r} (one of {', '.join(STUDIES)})")
    return _COMPUTE[name](params)


def render(result: StudyResult, out: str | Path = DEFAULT_OUT) -> dict[str, Any]:
    """Write a computed study's figures (PNG) and tables (CSV) into folder ``out``, all
    together or none (:func:`fbslab._outputs.staged_outputs`); returns its JSON summary:
    ``study``, ``out``, ``figures`` and ``tables`` (paths), ``time_s`` and the study's own."""
    t0 = time.perf_counter()
    figs, tabs = _write(out, result.figures, result.tables)
    return {"study": result.name, "out": str(out), "figures": figs, "tables": tabs,
            "time_s": round(result.time_s + time.perf_counter() - t0, 3), **result.summary}


def run_study(name: str, out: str | Path = DEFAULT_OUT,
              params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run one of :data:`STUDIES` into folder ``out`` (:func:`compute` then :func:`render`);
    returns its summary.

    Raises
    ------
    ValidationError
        Unknown study name (named in the message).
    """
    return render(compute(name, params), out)


def validation(out: str | Path = DEFAULT_OUT, params: Mapping[str, Any] | None = None
               ) -> dict[str, Any]:
    """Section 4.1 and Tables 1 and 3 into ``out`` (see :func:`_compute_validation`)."""
    return render(_compute_validation(params), out)


def coupling_stiffness(out: str | Path = DEFAULT_OUT, params: Mapping[str, Any] | None = None
                       ) -> dict[str, Any]:
    """Section 4.3 into ``out`` (see :func:`_compute_coupling_stiffness`)."""
    return render(_compute_coupling_stiffness(params), out)


def shaft_stiffness(out: str | Path = DEFAULT_OUT, params: Mapping[str, Any] | None = None
                    ) -> dict[str, Any]:
    """Section 4.4 into ``out`` (see :func:`_compute_shaft_stiffness`)."""
    return render(_compute_shaft_stiffness(params), out)


def bearing_stiffness(out: str | Path = DEFAULT_OUT, params: Mapping[str, Any] | None = None
                      ) -> dict[str, Any]:
    """Section 4.5 into ``out`` (see :func:`_compute_bearing_stiffness`)."""
    return render(_compute_bearing_stiffness(params), out)


def translational_vs_torsional(out: str | Path = DEFAULT_OUT,
                               params: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Section 4.6 into ``out`` (see :func:`_compute_translational_vs_torsional`)."""
    return render(_compute_translational_vs_torsional(params), out)


for _name, _fn in _COMPUTE.items():  # the public functions carry the full description
    globals()[_name.replace("-", "_")].__doc__ = (
        globals()[_name.replace("-", "_")].__doc__ + "\n\n" + (_fn.__doc__ or ""))
