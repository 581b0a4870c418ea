"""The main job (``fbslab run``): the whole virtual test of the two-stage reducer.

model -> virtual measurement -> modal fit -> coupling -> joint identification -> comparison
-> report. Each step's prediction is held against the exact ground truth of the full model:

1. **Models.** Subsystems A and B (8 DOFs each) and the full reducer for each coupling model
   (rigid, Kramer, Nelson-Crandall), from the embedded parameters (or ``[parameters]``).
2. **Virtual measurement** of A and B: every DOF as output, the interface DOFs and two drive
   points as inputs, with noise relative to each FRF's RMS (``[noise]``, ``[seeds]``); by
   default the hub DOFs are reconstructed by the virtual point transformation from sensor
   channels and impacts on the bench of ``data/vpt.toml`` (``[measurement] rotations``).
3. **Modal fit** of each subsystem (all references at once, consistent poles, lower residual
   for the free torsional rigid-body mode, upper residual for the 34 kHz coupling-half mode).
4. **Coupling** of the fitted subsystems through each coupling model (LM-FBS); the noise-free
   coupling of the exact subsystem FRFs measures the method's own error (round-off).
5. **Joint identification** from a virtually measured assembly (``[joint]``): its k and c
   against the true values; with the virtual point, error bars that include the stated
   geometric uncertainty (:func:`stage_geometric_uncertainty`, ``[vpt] draws``).
6. **Comparison**: FRAC and dB errors per FRF, coupled natural frequencies (modal fit of the
   coupled prediction) against the true poles, and the report with its figures.
7. **Error budget** of the virtual point (``[vpt] budget``): each bench error alone, then all
   together, by the cheap path of :mod:`fbslab.vpt.budget` (:func:`stage_vpt_budget`).

The computation is separated from the rendering: one ``stage_*`` function per step fills a
:class:`RunResult` (:func:`compute`: no figure, no file; what ``fbslab mc`` repeats), and
:func:`render` writes its datasets, figures, report and summary through
:func:`fbslab._outputs.staged_outputs`, so they appear together or not at all.
:func:`run_pipeline` is both.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._json import dumps
from ._util import read_toml
from .errors import ConfigError, FbslabError
from .frf import FRF, atomic_path
from .models import reducer

__all__ = ["DEFAULT_CONFIG", "load_config", "setup", "compute", "render", "run_pipeline",
           "RunResult", "PipelineResult", "Setup"]

#: Every key a configuration file may set, with its default. A TOML file overrides any of them.
DEFAULT_CONFIG: dict[str, Any] = {
    # Lines in Hz. The band starts at 100 Hz: the noise is relative to each FRF's RMS over the
    # measured band, and below ~100 Hz the free subsystems' rigid-body mass line dominates it.
    "grid": {"fmin": 100.0, "fmax": 3500.0, "df": 2.0},
    "noise": {"kind": "rms", "level": 0.01, "theta_scale": 1.0},
    "seeds": {"A": 1, "B": 2, "AB": 3},
    "measurement": {
        # Inputs per subsystem: the interface DOFs of every coupling model, plus drive points
        # that excite every mode (A's 970 Hz pinion-bearing mode is seen at x1/y1 only, B's
        # 650 Hz wheel-bearing mode at x4/y4 only).
        "A_inputs": ["A.x2", "A.y2", "A.theta22", "A.theta11", "A.x1"],
        "B_inputs": ["B.x3", "B.y3", "B.theta31", "B.theta42", "B.x4"],
        # Inputs of the coupled predictions (each must be measured on its subsystem).
        "coupled_inputs": ["A.theta11", "A.x1", "B.x3", "B.x4"],
        # How the hub DOFs (A.x2, A.y2, A.theta22 / B.x3, B.y3, B.theta31) are measured:
        # "virtual point" (default: reconstructed by the virtual point transformation from the
        # sensors and impacts of [vpt], fbslab.vpt, as a bench can) or "direct" (as such, with
        # the same noise). Written to summary.json as measurement.rotations.
        "rotations": "virtual point",
    },
    # The virtual point bench (used with rotations = "virtual point"): a VPT parameter file
    # shaped like fbslab/data/vpt.toml ("" = the embedded default) and overrides of its
    # [errors] table (e.g. sensor_position_std = 1e-4). The channel noise is the run's [noise].
    # draws: believed geometries drawn with the stated position/orientation stds to propagate
    # them into the joint's error bars (0: noise-only error bars); budget: the error budget of
    # the report (each bench error alone, then all together; the file's [benches] too).
    "vpt": {"file": "", "errors": {}, "draws": 10, "budget": True},
    "fit": {"max_order": None},
    "couplings": ["rigid", "kramer", "nelson-crandall"],
    "joint": {"coupling": "kramer", "method": "forward", "band": None},
    "parameters": {},
}

#: Tables a configuration file may hold for other verbs (checked there, ignored by ``run``).
OTHER_TABLES: dict[str, str] = {"mc": "fbslab mc (see fbslab.mc.MC_DEFAULTS)"}

ROTATIONS = ("direct", "virtual point")


def load_config(path: str | Path | None) -> dict[str, Any]:
    """The default configuration deep-merged with a TOML file (unknown keys are refused)."""
    cfg = json.loads(json.dumps(DEFAULT_CONFIG))
    if path is None:
        return cfg
    p = Path(path)
    user = read_toml(p)
    for table, value in user.items():
        if table not in DEFAULT_CONFIG and table not in OTHER_TABLES:
            raise ConfigError(f"{p}: unknown table [{table}] "
                              f"(known: {', '.join([*DEFAULT_CONFIG, *OTHER_TABLES])})")
        if table in ("parameters", "couplings", *OTHER_TABLES):
            continue
        if not isinstance(value, Mapping):
            raise ConfigError(f"{p}: [{table}] must be a table")
        for key in value:
            if key not in DEFAULT_CONFIG[table]:
                raise ConfigError(f"{p}: unknown key {key!r} in [{table}]")
    return reducer._deep_merge(cfg, user)


def _number(cfg: Mapping[str, Any], table: str, key: str, *, positive: bool = False) -> float:
    value = cfg[table][key]
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"[{table}] {key}: not a number ({value!r})") from None
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        raise ConfigError(f"[{table}] {key}: must be finite and {'>' if positive else '>='} 0, "
                          f"got {value!r}")
    return v


def _check_config(cfg: Mapping[str, Any]) -> None:
    """Validate the values of a merged configuration (names the table and key)."""
    fmin = _number(cfg, "grid", "fmin", positive=True)
    fmax = _number(cfg, "grid", "fmax", positive=True)
    _number(cfg, "grid", "df", positive=True)
    if fmax <= fmin:
        raise ConfigError(f"[grid] fmax={fmax:g} Hz must exceed fmin={fmin:g} Hz")
    _number(cfg, "noise", "level")
    _number(cfg, "noise", "theta_scale", positive=True)
    for key, seed in cfg["seeds"].items():
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"[seeds] {key}: expected an integer >= 0, got {seed!r}")
    couplings = cfg["couplings"]
    if isinstance(couplings, str) or not couplings:
        raise ConfigError(f"couplings: expected a non-empty list, got {couplings!r}")
    for c in couplings:
        if c not in reducer.COUPLINGS:
            raise ConfigError(f"couplings: unknown model {c!r} "
                              f"(one of {', '.join(reducer.COUPLINGS)})")
    for key in ("A_inputs", "B_inputs", "coupled_inputs"):
        labels = cfg["measurement"][key]
        if isinstance(labels, str) or not labels:
            raise ConfigError(f"[measurement] {key}: expected a non-empty list of DOF labels")
    rot = cfg["measurement"]["rotations"]
    if rot not in ROTATIONS:
        raise ConfigError(f"[measurement] rotations: unknown {rot!r} (one of {', '.join(ROTATIONS)})")
    draws = cfg["vpt"]["draws"]
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 0 or draws == 1:
        raise ConfigError(f"[vpt] draws: expected 0 (off) or an integer >= 2, got {draws!r}")
    if not isinstance(cfg["vpt"]["budget"], bool):
        raise ConfigError(f"[vpt] budget: expected true or false, got {cfg['vpt']['budget']!r}")
    if cfg["joint"]["coupling"] not in ("kramer", "nelson-crandall"):
        raise ConfigError(f"[joint] coupling: {cfg['joint']['coupling']!r} has no joint to "
                          "identify (kramer or nelson-crandall)")


def _write_json(path: Path, obj: Mapping[str, Any]) -> None:
    with atomic_path(path, ".json") as tmp:
        tmp.write_text(dumps(obj), "utf-8")


def _noise(cfg: Mapping[str, Any]):
    from .virtual import ProportionalNoise, RelativeRMSNoise

    n = cfg["noise"]
    level = float(n["level"])
    if level == 0:
        return None, None
    kinds = {"rms": RelativeRMSNoise, "proportional": ProportionalNoise}
    if n["kind"] not in kinds:
        raise ConfigError(f"[noise] kind: unknown {n['kind']!r} (rms or proportional)")
    scale = float(n["theta_scale"])
    return kinds[n["kind"]](level), ({"theta": scale} if scale != 1.0 else None)


class PipelineResult(dict):
    """The summary (a dict, as written to summary.json) plus the in-memory datasets and the
    :class:`RunResult` it was rendered from."""

    datasets: dict[str, FRF]
    result: RunResult


# --------------------------------------------------------------------------- result types
@dataclass(frozen=True)
class Setup:
    """A checked configuration resolved into the objects the stages use."""

    config: dict[str, Any]
    params: dict[str, Any]
    freq: np.ndarray          # (n_freq,) Hz
    band: tuple[float, float]  # Hz, first and last line
    noise: Any                # a fbslab.virtual noise model or None (noise-free)
    dof_scale: dict[str, float] | None
    vpt: Any = None           # fbslab.vpt.VPTSetup (errors with the run's noise) or None


@dataclass(frozen=True)
class Models:
    """Stage 1: the subsystems and the ground truth of every coupling model."""

    A: Any                    # LumpedModel, 8 DOFs
    B: Any
    truth: dict[str, Any]     # coupling name -> full LumpedModel (15 or 16 DOFs)
    labels: list[str]         # every DOF of A then B: the outputs of the coupled predictions
    coupled_inputs: list[str]


@dataclass
class Subsystem:
    """Stages 2 and 3 for one subsystem: exact and measured FRFs, fitted model, its figures."""

    name: str
    exact: FRF
    measured: FRF
    model: Any = None         # fbslab.modal ModalModel
    fitted: FRF | None = None  # regenerated at the measured lines
    row: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    vpt: Any = None           # fbslab.vpt.VPTResult when the hub DOFs were reconstructed


@dataclass
class Coupled:
    """Stages 4 and 6 for one coupling model."""

    coupling: str
    truth: FRF
    fitted: FRF               # coupled from the fitted subsystem models
    raw: FRF | None           # coupled from the raw noisy FRFs (None when not asked for)
    noise_free_error: float   # exact subsystems coupled, max relative error vs the full model
    max_condition_number: float
    frequency_table: Any = None  # pandas DataFrame: truth_hz, coupled_hz, difference_pct, status
    row: dict[str, Any] = field(default_factory=dict)


@dataclass
class Joint:
    """Stage 5: the joint identified from the measured assembly."""

    summary: dict[str, Any]
    estimate: Any             # fbslab.joint JointEstimate
    truth: list[Any]          # the true joints (fbslab.coupling Joint)
    assembly: FRF
    vpt: Any = None           # fbslab.vpt.VPTResult of the assembly (virtual point)
    spread: Any = None        # fbslab.vpt.budget.GeometricSpread (draws > 0)
    #: the identification's IllConditionedWarnings held back until the verdicts are judged
    #: against the geometric uncertainty too (:func:`stage_geometric_uncertainty`)
    pending_warnings: list[Any] = field(default_factory=list)


@dataclass
class RunResult:
    """Everything :func:`compute` found, before any figure or file (see :func:`render`)."""

    setup: Setup
    models: Models
    subsystems: dict[str, Subsystem]
    coupled: dict[str, Coupled]
    joint: Joint | None
    summary: dict[str, Any]   # as written to summary.json (without ``report``)
    budget: list[dict[str, Any]] | None = None  # the VPT error budget's rows (fbslab.vpt.budget)

    @property
    def datasets(self) -> dict[str, FRF]:
        """Every FRF dataset written as ``DIR/<key>.h5`` by :func:`render`."""
        data: dict[str, FRF] = {}
        for name, s in self.subsystems.items():
            data[f"{name}_truth"] = s.exact
            data[f"{name}_measured"] = s.measured
        for name, s in self.subsystems.items():
            if s.fitted is not None:
                data[f"{name}_fitted"] = s.fitted
        for c, d in self.coupled.items():
            data[f"truth_{c}"] = d.truth
            data[f"coupled_{c}"] = d.fitted
        if self.joint is not None:
            data[f"AB_measured_{self.joint.summary['coupling']}"] = self.joint.assembly
        return data


Say = Callable[[str], None]


def _quiet(message: str) -> None:
    return None


# --------------------------------------------------------------------------- stages
def setup(config: str | Path | Mapping[str, Any] | None = None) -> Setup:
    """Merge and check a configuration (path, mapping or None) and resolve its grid and noise."""
    from .virtual import frequency_grid

    if isinstance(config, Mapping):
        cfg = reducer._deep_merge(json.loads(json.dumps(DEFAULT_CONFIG)), config)
    else:
        cfg = load_config(config)
    _check_config(cfg)
    params = reducer.load_parameters(overrides=cfg["parameters"] or None)
    g = cfg["grid"]
    freq = frequency_grid(float(g["fmin"]), float(g["fmax"]), float(g["df"]))
    noise, dof_scale = _noise(cfg)
    vpt_setup = None
    if cfg["measurement"]["rotations"] == "virtual point":
        import dataclasses

        from . import vpt

        vcfg = cfg["vpt"]
        if not isinstance(vcfg.get("errors", {}), Mapping):
            raise ConfigError("[vpt] errors: must be a table")
        vpt_setup = vpt.load_setup(vcfg.get("file") or None, errors=vcfg.get("errors") or None)
        if "noise_level" not in (vcfg.get("errors") or {}):  # the channels carry the run's noise
            vpt_setup = dataclasses.replace(
                vpt_setup, errors=dataclasses.replace(vpt_setup.errors, noise=noise))
    return Setup(cfg, params, freq, (float(freq[0]), float(freq[-1])), noise, dof_scale,
                 vpt_setup)


def stage_models(s: Setup) -> Models:
    """Stage 1: subsystems A and B and the full reducer for each configured coupling."""
    A, B = reducer.subsystems(s.params)
    truth = {c: reducer.full_model(s.params, c) for c in s.config["couplings"]}
    return Models(A, B, truth, list(A.labels) + list(B.labels),
                  list(s.config["measurement"]["coupled_inputs"]))


def _measure_subsystem(name: str, model: Any, freq: np.ndarray, inputs: list[str], *, noise: Any,
                       seed: int, dof_scale: Mapping[str, float] | None,
                       rotations: str = "direct", vpt_setup: Any = None
                       ) -> tuple[FRF, FRF, Any]:
    """The exact and the virtually measured FRFs of subsystem ``name`` ("A" or "B") at every
    DOF for ``inputs``.

    ``rotations="direct"``: the rotational DOFs are measured as such (noise on every entry).
    ``"virtual point"``: the hub DOFs are reconstructed from the hub's sensors and impacts
    (:func:`fbslab.vpt.measure_interface`, with the bench errors of ``vpt_setup``); the other
    DOFs are measured as with ``"direct"``.

    Returns
    -------
    (exact, measured, vpt_result) : FRF, FRF, fbslab.vpt.VPTResult or None
        The FRFs have shape (n_freq, n_dof, len(inputs)); ``exact`` is the unloaded model's.
    """
    from .virtual import measure

    exact = model.frf(freq, model.labels, inputs)
    if rotations == "virtual point":
        from . import vpt

        res = vpt.measure_interface(
            model, freq, model.labels, inputs, hubs=[vpt_setup.hubs[name]],
            layouts=[vpt_setup.layouts[name]], errors=vpt_setup.errors, seed=int(seed),
            dof_scale=dof_scale, decouple_sensor_mass=vpt_setup.decouple_sensor_mass,
            return_result=True)
        return exact, res.frf, res
    measured = measure(model, freq, model.labels, inputs, noise=noise, seed=int(seed),
                       dof_scale=dof_scale)
    return exact, measured, None


def stage_measurement(s: Setup, m: Models) -> dict[str, Subsystem]:
    """Stage 2: virtual measurement of A and B (seeds ``[seeds] A`` and ``B``)."""
    meas, seeds = s.config["measurement"], s.config["seeds"]
    out = {}
    for name, model, ins in (("A", m.A, meas["A_inputs"]), ("B", m.B, meas["B_inputs"])):
        exact, measured, res = _measure_subsystem(
            name, model, s.freq, list(ins), noise=s.noise, seed=int(seeds[name]),
            dof_scale=s.dof_scale, rotations=meas["rotations"], vpt_setup=s.vpt)
        out[name] = Subsystem(name, exact, measured, vpt=res)
    return out


def stage_fit(s: Setup, m: Models, subs: dict[str, Subsystem], say: Say = _quiet) -> None:
    """Stage 3: modal fit of each measured subsystem, regenerated at the measured lines; fills
    ``model``, ``fitted``, ``row`` and ``summary`` of each :class:`Subsystem`."""
    from . import compare
    from .modal import fit

    band = s.band
    for name, model in (("A", m.A), ("B", m.B)):
        sub = subs[name]
        say(f"modal fit of {name} ({len(sub.measured.inputs)} references)")
        mm = fit(sub.measured, max_order=s.config["fit"]["max_order"])
        regen = mm.regenerate(s.freq)
        modes = model.modes()
        truth_f, truth_z = modes.natural_frequencies_hz, modes.damping_ratios
        inband = (truth_f >= band[0]) & (truth_f <= band[1])
        table = compare.match_frequencies(truth_f[inband], mm.frequencies_hz, rtol=0.02,
                                          names=("truth", "fitted"))
        matched = table[table.status == "matched"]
        ft = matched["truth_hz"].to_numpy(float)
        k = np.argmin(np.abs(truth_f[None, :] - ft[:, None]), axis=1)
        j = np.argmin(np.abs(mm.frequencies_hz[None, :] - ft[:, None]), axis=1)
        zeta = 100 * (mm.damping_ratios[j] - truth_z[k]) / truth_z[k]
        err_raw = _rms_rel(sub.measured.data, sub.exact.data)
        err_fit = _rms_rel(regen.data, sub.exact.data)
        sub.model, sub.fitted = mm, regen
        sub.row = {
            "subsystem": name, "modes_in_band": int(inband.sum()),
            "modes_found": int(len(matched)),
            "spurious": int((table.status == "extra").sum()),
            "max_frequency_error_pct": float(np.abs(matched["difference_pct"]).max()),
            "max_damping_error_pct": float(np.max(np.abs(zeta))) if zeta.size else None,
            "rms_error_measured": err_raw, "rms_error_fitted": err_fit,
            "denoising_gain": err_raw / err_fit,
        }
        sub.summary = {
            "frequencies_hz": mm.frequencies_hz.tolist(),
            "damping_ratios": mm.damping_ratios.tolist(),
            "truth_frequencies_hz": truth_f[inband].tolist(),
            **sub.row,
        }


def stage_coupling(s: Setup, m: Models, subs: dict[str, Subsystem], *, raw: bool = True,
                   say: Say = _quiet) -> dict[str, Coupled]:
    """Stage 4: LM-FBS coupling of the fitted (and, if ``raw``, of the raw measured) subsystems
    through each coupling model, and of the exact ones (the method's own error)."""
    from . import compare
    from .coupling import couple

    out = {}
    labels, cin = m.labels, m.coupled_inputs
    A, B = subs["A"], subs["B"]
    for c in s.config["couplings"]:
        say(f"coupling A and B: {c}")
        rigid, joints = reducer.interface(s.params, c)
        ifaces = list(rigid) + list(joints)
        truth = m.truth[c].frf(s.freq, labels, cin)
        exact_pred = couple([A.exact, B.exact], ifaces, labels, cin)
        raw_pred = couple([A.measured, B.measured], ifaces, labels, cin) if raw else None
        fit_pred, info = couple([A.fitted, B.fitted], ifaces, labels, cin, return_info=True)
        out[c] = Coupled(c, truth, fit_pred, raw_pred,
                         float(compare.max_relative_error(exact_pred, truth)), info.max_cond)
    return out


def stage_comparison(s: Setup, m: Models, coupled: dict[str, Coupled], say: Say = _quiet) -> None:
    """Stage 6: FRAC, RMS errors and coupled natural frequencies (modal fit of each prediction
    against the exact poles); fills ``frequency_table`` and ``row`` of each :class:`Coupled`."""
    from . import compare

    band = s.band
    for c, d in coupled.items():
        say(f"comparison with the truth: {c} (FRAC, coupled natural frequencies)")
        tf = m.truth[c].modes().natural_frequencies_hz
        truth_unique = _distinct(tf[(tf >= band[0]) & (tf <= band[1])])
        est = compare.natural_frequencies(d.fitted, band=band, method="fit")
        table = compare.match_frequencies(truth_unique, est.frequencies_hz, rtol=0.02,
                                          names=("truth", "coupled"))
        matched = table[table.status == "matched"]
        d.frequency_table = table
        d.row = {
            "coupling": c,
            "noise_free_error": d.noise_free_error,
            "frac_min": float(np.nanmin(compare.frac(d.fitted, d.truth))),
            "frac_min_raw": (float(np.nanmin(compare.frac(d.raw, d.truth)))
                             if d.raw is not None else None),
            "rms_error": _rms_rel(d.fitted.data, d.truth.data),
            "rms_error_raw": _rms_rel(d.raw.data, d.truth.data) if d.raw is not None else None,
            "modes_in_band": int(truth_unique.size),
            "modes_found": int(len(matched)),
            "natural_frequency_error_max_pct": (float(np.abs(matched["difference_pct"]).max())
                                                if len(matched) else float("nan")),
            "max_condition_number": d.max_condition_number,
        }


def stage_joint(s: Setup, subs: dict[str, Subsystem], say: Say = _quiet,
                defer_warnings: bool = False) -> Joint:
    """Stage 5: identify the joint of ``[joint] coupling`` from a virtually measured assembly
    (seed ``[seeds] AB``) and the measured subsystems' interface DOFs.

    ``defer_warnings``: hold the identification's :class:`~fbslab.errors.IllConditionedWarning`
    back in ``Joint.pending_warnings`` (:func:`stage_geometric_uncertainty` re-judges the
    verdicts against the geometric uncertainty and emits what still holds)."""
    import warnings

    from . import joint as jmod
    from .errors import IllConditionedWarning
    from .virtual import measure

    jc = s.config["joint"]
    c = jc["coupling"]
    _, joints = reducer.interface(s.params, c)
    pairs = [(j.a, j.b) for j in joints]
    iface_a, iface_b = [a for a, _ in pairs], [b for _, b in pairs]
    say(f"joint identification ({c}, method {jc['method']}): measuring the assembly")
    full = reducer.full_model(s.params, c)
    dofs = iface_a + iface_b
    res_ab = None
    if s.vpt is not None:  # both hubs instrumented, as on the subsystems
        from . import vpt

        res_ab = vpt.measure_interface(
            full, s.freq, dofs, dofs, hubs=[s.vpt.hubs["A"], s.vpt.hubs["B"]],
            layouts=[s.vpt.layouts["A"], s.vpt.layouts["B"]], errors=s.vpt.errors,
            seed=int(s.config["seeds"]["AB"]), dof_scale=s.dof_scale,
            decouple_sensor_mass=s.vpt.decouple_sensor_mass, return_result=True)
        assembly = res_ab.frf
    else:
        assembly = measure(full, s.freq, dofs, dofs, noise=s.noise,
                           seed=int(s.config["seeds"]["AB"]), dof_scale=s.dof_scale)
    sub_frfs = [subs["A"].measured.select(iface_a, iface_a),
                subs["B"].measured.select(iface_b, iface_b)]
    band = tuple(jc["band"]) if jc["band"] else None
    held: list[Any] = []
    try:
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            est = jmod.identify_joint(assembly, sub_frfs, pairs, method=jc["method"], band=band)
    except FbslabError as exc:
        raise FbslabError(f"joint identification failed: {exc}") from None
    for w in rec:
        if defer_warnings and issubclass(w.category, IllConditionedWarning):
            held.append(w.message)
        else:
            warnings.warn(w.message, stacklevel=2)
    out = est.to_dict()
    truth = {(j.a, j.b): j for j in joints}
    for p in out["pairs"]:
        j = truth[(p["a"], p["b"])]
        p["k_true"], p["c_true"] = j.k, j.c
        p["k_error_pct"] = 100 * (p["k"] - j.k) / j.k
        p["c_error_pct"] = 100 * (p["c"] - j.c) / j.c if j.c else None
    out["coupling"] = c
    return Joint(out, est, list(joints), assembly, res_ab, pending_warnings=held)


def stage_geometric_uncertainty(s: Setup, subs: dict[str, Subsystem], joint: Joint,
                                say: Say = _quiet, draw_seed: int = 10_000) -> None:
    """Stage 5b (virtual point, ``[vpt] draws`` > 0): the stated geometric uncertainty of the
    bench propagated into the joint's error bars.

    The same raw channel/impact data are re-reduced with ``draws`` believed geometries drawn
    with the stated position/orientation stds, each test (A, B, AB) its own as on the bench
    (:func:`fbslab.vpt.budget.geometric_spread`, identification by the run's method and
    noise level); the spread of k (c) is the geometric part, combined
    with the identification's own standard error in quadrature (GUM 5.1.2). Each pair of
    ``joint.summary`` gains ``k_std_noise`` (the identification's), ``k_std_geometry`` and
    ``k_std`` becomes their combination (likewise c); ``geometric_uncertainty`` says how.
    ``k_dof`` is the combination's Welch-Satterthwaite effective degrees of freedom (the noise
    part exactly known, each drawn part ``draws - 1``; GUM G.4.1, eq. G.2b) and ``k_U95`` its
    expanded uncertainty ``t_0.975(k_dof) k_std`` (GUM G.4.2; likewise c): the 95 % interval
    that allows for the few draws. ``draw_seed``: the draws' seed (draw j uses
    ``draw_seed + j``; :func:`fbslab.vpt.budget.geometric_spread`).
    """
    from .vpt import budget as vbudget

    draws = int(s.config["vpt"]["draws"])
    if not _geometric_draws(s) or joint.vpt is None:
        _flush_warnings(joint, None)
        return
    geo = [src for src in vbudget.GEOMETRIC if src in s.vpt.errors.active()]
    say(f"joint error bars: re-reducing the raw data with {draws} drawn geometries")
    jc = s.config["joint"]
    pairs = [(p["a"], p["b"]) for p in joint.summary["pairs"]]
    spread = vbudget.geometric_spread(
        {"A": subs["A"].vpt, "B": subs["B"].vpt, "AB": joint.vpt}, s.vpt.hubs, s.vpt.layouts,
        s.vpt.errors, pairs, draws=draws, method=jc["method"],
        band=tuple(jc["band"]) if jc["band"] else None, noise_level=_noise_level(s),
        decouple_sensor_mass=s.vpt.decouple_sensor_mass, seed=int(draw_seed))
    joint.spread = spread
    for i, p in enumerate(joint.summary["pairs"]):
        for q in ("k", "c"):
            noise_std = p.get(f"{q}_std")
            geo_std = float(getattr(spread, f"{q}_std")[i])
            p[f"{q}_std_noise"] = noise_std
            p[f"{q}_std_geometry"] = geo_std
            mnt = getattr(spread, f"{q}_std_mounts", None)
            if mnt is not None:  # the stated mount scatter (fbslab.vpt.budget.drawn_mounts)
                p[f"{q}_std_mounts"] = float(mnt[i])
                geo_std = float(np.hypot(geo_std, mnt[i]))
            if noise_std is not None and np.isfinite(geo_std):
                p[f"{q}_std"] = float(np.hypot(noise_std, geo_std))
                p[f"{q}_dof"], p[f"{q}_U95"] = _expanded(
                    p[f"{q}_std"], [(float(getattr(spread, f"{q}_std")[i]), spread.k.shape[0])]
                    + ([] if mnt is None else [(float(mnt[i]), getattr(spread, f"{q}_mounts")
                                                .shape[0])]))
        if p.get("k_std"):
            p["k_z"] = (p["k"] - p["k_true"]) / p["k_std"]
    joint.summary["geometric_uncertainty"] = {
        "draws": draws, "failed": spread.failed, "not_identifiable": spread.flagged,
        "method": spread.method,
        "sources": geo + (["sensor_mounts"] if spread.k_std_mounts is not None else []),
        "combination": "k_std = sqrt(k_std_noise^2 + k_std_geometry^2 + k_std_mounts^2) "
                       "(likewise c; no mounts term when they are not drawn)",
        "k_draws": spread.k[:, 0].tolist() if spread.k.size else [],
        "verdicts": "judged against noise and geometry (fbslab.joint.geometric_verdicts)",
    }
    _judge_with_geometry(joint, spread)


def _expanded(total: float, parts: list[tuple[float, int]]) -> tuple[float | None, float]:
    """Welch-Satterthwaite effective degrees of freedom of a combined standard uncertainty
    ``total`` whose drawn ``parts`` (std, number of draws) are sample stds of ``n - 1`` degrees
    of freedom, the rest exactly known, ``nu = total^4 / sum(std^4 / (n - 1))`` (GUM G.4.1,
    eq. G.2b), and its 95 % expanded uncertainty ``t_0.975(nu) total`` (GUM G.4.2). Returns
    (nu or None when infinite, U95)."""
    from scipy import stats

    den = sum(sd**4 / (n - 1) for sd, n in parts if n > 1 and np.isfinite(sd))
    nu = total**4 / den if den > 0 else np.inf
    return (float(nu) if np.isfinite(nu) else None), float(stats.t.ppf(0.975, nu) * total)


def _geometric_draws(s: Setup) -> bool:
    """Whether :func:`stage_geometric_uncertainty` will draw geometries for this run."""
    if s.vpt is None or int(s.config["vpt"]["draws"]) == 0:
        return False
    from .vpt import budget as vbudget

    return any(src in s.vpt.errors.active() for src in vbudget.GEOMETRIC)


def _judge_with_geometry(joint: Joint, spread: Any) -> None:
    """Re-judge the joint's verdicts against noise and the geometric spread of the draws
    (:func:`fbslab.joint.geometric_verdicts`): ``joint.estimate`` and ``joint.summary``
    (``identifiable``, ``reason``, ``diagnostics``, ``adequacy``, ``warnings``) follow."""
    from . import joint as jmod

    est = joint.estimate
    if not est.verdicts or spread.m is None:
        _flush_warnings(joint, None)
        return
    rows = joint.summary["pairs"]
    k = np.array([p["k"] for p in rows], float)
    k_std = np.array([p["k_std"] for p in rows], float)
    verd, ad = jmod.geometric_verdicts(est.verdicts, est.adequacy, k, k_std, spread.m,
                                       spread.m_all, model_requested=est.model)
    est.verdicts, est.adequacy = verd, ad
    for p, v in zip(rows, verd):
        p["identifiable"], p["reason"] = v.identifiable, v.reason
        p["diagnostics"] = v.to_dict()
    if ad is not None:
        joint.summary["adequacy"] = ad.to_dict()
    _flush_warnings(joint, verd)


def _flush_warnings(joint: Joint, verdicts: list[Any] | None) -> None:
    """Emit the held-back warnings of the identification; with re-judged ``verdicts``, the
    per-pair "not identifiable" ones are replaced by those of the new verdicts (also in
    ``joint.summary["warnings"]``)."""
    import warnings

    from .errors import IllConditionedWarning

    held, joint.pending_warnings = joint.pending_warnings, []
    msgs = [str(m) for m in held]
    if verdicts is not None:
        old = [m for m in msgs if m.startswith("joint ") and ": not identifiable: " in m]
        msgs = [m for m in msgs if m not in old]
        new = [f"joint {v.a}={v.b}: not identifiable: {v.reason}" for v in verdicts
               if not v.identifiable]
        msgs += new
        summ = [m for m in joint.summary.get("warnings", []) if m not in old] + new
        joint.summary["warnings"] = summ
        joint.estimate.info.warnings = summ
    for m in msgs:
        warnings.warn(m, IllConditionedWarning, stacklevel=3)


def _benches(s: Setup) -> dict[str, Any]:
    """The benches of the error budget: the run's (``"default"``, or ``"run"`` when
    ``[vpt] errors`` overrides it), then the VPT file's ``[benches]``."""
    name = "run" if s.config["vpt"].get("errors") else "default"
    return {name: s.vpt.errors, **s.vpt.benches}


def stage_vpt_budget(s: Setup, m: Models, subs: dict[str, Subsystem],
                     coupled: dict[str, Coupled], say: Say = _quiet) -> list[dict[str, Any]]:
    """Stage 7 (virtual point, ``[vpt] budget``): the error budget of the bench, each error
    alone and all together, for the run's bench and every ``[benches]`` of the VPT file
    (noise-free, the run's seeds; :func:`fbslab.vpt.budget.error_budget`, its cheap path)."""
    from .vpt import budget as vbudget

    band = s.band
    jc = s.config["joint"]
    couplings = {}
    for c, d in coupled.items():
        rigid, joints = reducer.interface(s.params, c)
        tf = m.truth[c].modes().natural_frequencies_hz
        couplings[c] = (list(rigid) + list(joints), m.truth[c], d.truth,
                        _distinct(tf[(tf >= band[0]) & (tf <= band[1])]))
    _, joints = reducer.interface(s.params, jc["coupling"])
    meas = s.config["measurement"]
    return vbudget.error_budget(
        _benches(s), freq=s.freq,
        subsystems={"A": (m.A, list(meas["A_inputs"])), "B": (m.B, list(meas["B_inputs"]))},
        exact={n: subs[n].exact for n in ("A", "B")}, hubs=s.vpt.hubs, layouts=s.vpt.layouts,
        seeds={k: int(v) for k, v in s.config["seeds"].items()}, couplings=couplings,
        assembly=reducer.full_model(s.params, jc["coupling"]),
        pairs=[(j.a, j.b) for j in joints], k_true=[j.k for j in joints], labels=m.labels,
        coupled_inputs=m.coupled_inputs, decouple_sensor_mass=s.vpt.decouple_sensor_mass,
        band=tuple(jc["band"]) if jc["band"] else None, noise_level=_noise_level(s), say=say)


def _noise_level(s: Setup) -> float | None:
    """The relative noise level of the run's channels (None: noise-free, estimated)."""
    from .vpt.measure import _noise_level as level

    v = level(s.vpt.errors) if s.vpt is not None else 0.0
    return v if v > 0 else None


def _measurement_summary(cfg: Mapping[str, Any], subs: dict[str, Subsystem]) -> dict[str, Any]:
    """``measurement`` of summary.json: how the hub DOFs were measured and, for the virtual
    point, each hub's bench errors and consistency (fbslab.vpt)."""
    out: dict[str, Any] = {"rotations": cfg["measurement"]["rotations"]}
    vpts = {name: sub.vpt for name, sub in subs.items() if sub.vpt is not None}
    if vpts:
        out["virtual_point"] = {name: res.summary() for name, res in vpts.items()}
    return out


def compute(config: str | Path | Mapping[str, Any] | Setup | None = None, *,
            raw: bool = True, budget: bool | None = None, say: Say = _quiet) -> RunResult:
    """The main job's computation: every stage, no figure and no file.

    Parameters
    ----------
    config : TOML path, mapping shaped like :data:`DEFAULT_CONFIG`, a :class:`Setup`, or None
    raw : also couple the raw noisy FRFs (the ``*_raw`` figures of the comparison)
    budget : with the virtual point, also propagate the geometric uncertainty into the joint's
        error bars (``[vpt] draws``) and compute the error budget (``[vpt] budget``); default:
        as ``raw`` (off in the lean repetitions of ``fbslab mc``)
    say : callable receiving one progress message per step

    Returns
    -------
    RunResult; its ``summary`` is what summary.json holds (see the README for its keys).
    """
    t0 = time.perf_counter()
    s = config if isinstance(config, Setup) else setup(config)
    cfg = s.config
    say("models: subsystems A, B and the full reducer for each coupling")
    m = stage_models(s)
    say(f"virtual measurement of A and B: {s.freq.size} lines, noise {cfg['noise']}")
    subs = stage_measurement(s, m)
    stage_fit(s, m, subs, say)
    coupled = stage_coupling(s, m, subs, raw=raw, say=say)
    stage_comparison(s, m, coupled, say)
    extras = raw if budget is None else budget
    joint = stage_joint(s, subs, say, defer_warnings=bool(extras) and _geometric_draws(s))
    budget_rows = None
    if s.vpt is not None and extras:
        stage_geometric_uncertainty(s, subs, joint, say)
        if cfg["vpt"]["budget"]:
            tb = time.perf_counter()
            budget_rows = stage_vpt_budget(s, m, subs, coupled, say)
            budget_s = time.perf_counter() - tb

    rows = [d.row for d in coupled.values()]
    summary: dict[str, Any] = {
        "config": cfg, "band_hz": list(s.band), "n_lines": int(s.freq.size),
        "measurement": _measurement_summary(cfg, subs),
        "fit": {name: sub.summary for name, sub in subs.items()},
        "coupling": {c: {**d.row, "frequencies": d.frequency_table.to_dict(orient="records")}
                     for c, d in coupled.items()},
        "coupling_error_noise_free": max(r["noise_free_error"] for r in rows),
        "natural_frequency_error_max_pct": max(r["natural_frequency_error_max_pct"] for r in rows),
        "modes_missed": sum(r["modes_in_band"] - r["modes_found"] for r in rows),
        "frac_min": min(r["frac_min"] for r in rows),
        "joint": joint.summary,
    }
    if budget_rows is not None:
        summary["measurement"]["error_budget"] = {
            "rows": budget_rows,
            "benches": {n: e.to_dict() for n, e in _benches(s).items()},
            "path": "noise-free, the run's seeds; no modal fit: coupled raw VPT FRFs, "
                    "frequencies from mode-indicator peaks against the truth's, joint by the "
                    "run's method with the run's noise level as weights (fbslab.vpt.budget)",
            "runtime_s": budget_s,
        }
    summary["runtime_s"] = time.perf_counter() - t0
    return RunResult(s, m, subs, coupled, joint, summary, budget_rows)


def render(result: RunResult, out: str | Path, *, say: Say = _quiet) -> Path:
    """Write the datasets (``DIR/*.h5``), the figures, ``DIR/report.md`` and
    ``DIR/summary.json`` of a :class:`RunResult`, all together or none (staged outputs).

    Returns
    -------
    Path of the report. ``result.summary`` gains ``report`` and the total ``runtime_s``.
    """
    from ._outputs import staged_outputs
    from .report import write_report

    t0 = time.perf_counter()
    compute_s = result.summary["runtime_s"]
    outdir = _check_out(out)
    data = result.datasets
    say(f"writing {len(data)} datasets, figures and the report into {outdir}")
    with staged_outputs() as staged:
        for key, frf in data.items():
            frf.write(staged.path(outdir / f"{key}.h5"))
        report = write_report(outdir, result, staged.path)
        summary = dict(result.summary)
        summary["report"] = str(report)
        summary["runtime_s"] = compute_s + time.perf_counter() - t0
        _write_json(staged.path(outdir / "summary.json"), summary)
    result.summary.update(report=summary["report"], runtime_s=summary["runtime_s"])
    return report


def _check_out(out: str | Path) -> Path:
    """The output folder, refused early when it (or its ``figures``) is a file."""
    outdir = Path(out)
    for p in (outdir, outdir / "figures"):
        if p.exists() and not p.is_dir():
            raise ConfigError(f"--out: {p} exists and is not a folder")
    return outdir


def run_pipeline(config: str | Path | Mapping[str, Any] | None = None,
                 out: str | Path = "fbslab-out", progress: bool = True) -> PipelineResult:
    """Run the main job and write ``report.md``, ``figures/*.png``, ``*.h5``, ``summary.json``
    into ``out`` (:func:`compute`, then :func:`render`; all files appear together, or none).

    Parameters
    ----------
    config : path to a TOML file, a mapping shaped like :data:`DEFAULT_CONFIG`, or None
    out : folder (created if needed)
    progress : report the steps on stderr (only when it is a terminal: fbslab.progress)

    Returns
    -------
    PipelineResult, the summary (see the README for its keys).
    """
    from .progress import Progress

    s = setup(config)
    outdir = _check_out(out)
    # one line on stderr rewritten per step (fbslab.progress: off when stderr is not a
    # terminal, with --quiet or FBSLAB_QUIET)
    with Progress("fbslab run", enabled=None if progress else False) as line:
        def say(message: str) -> None:
            line.update(note=message)

        result = compute(s, say=say)
        render(result, outdir, say=say)
    summary = PipelineResult(result.summary)
    summary.datasets = result.datasets
    summary.result = result
    return summary


def _distinct(f: np.ndarray, rtol: float = 5e-4) -> np.ndarray:
    """Frequencies with repeated values (within ``rtol``) merged: an FRF-based fit resolves a
    repeated pole once."""
    out: list[float] = []
    for x in np.sort(f):
        if not out or x > out[-1] * (1 + rtol):
            out.append(float(x))
    return np.asarray(out)


def _rms_rel(H: np.ndarray, ref: np.ndarray) -> float:
    """RMS error relative to the RMS of the reference, over every entry and line."""
    return float(np.sqrt(np.mean(np.abs(H - ref) ** 2) / np.mean(np.abs(ref) ** 2)))
