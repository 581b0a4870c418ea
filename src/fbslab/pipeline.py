"""The main job (``fbslab run``): the whole virtual test of the two-stage reducer.

model -> virtual measurement -> modal fit -> coupling -> joint identification -> comparison
-> report. Each step's prediction is held against the exact ground truth of the full model:

1. **Models.** Subsystems A and B (8 DOFs each) and the full reducer for each coupling model
   (rigid, Kramer, Nelson-Crandall), from the embedded parameters (or ``[parameters]``).
2. **Virtual measurement** of A and B: every DOF as output, the interface DOFs and two drive
   points as inputs, with noise relative to each FRF's RMS (``[noise]``, ``[seeds]``).
3. **Modal fit** of each subsystem (all references at once, consistent poles, lower residual
   for the free torsional rigid-body mode, upper residual for the 34 kHz coupling-half mode).
4. **Coupling** of the fitted subsystems through each coupling model (LM-FBS); the noise-free
   coupling of the exact subsystem FRFs measures the method's own error (round-off).
5. **Joint identification** from a virtually measured assembly (``[joint]``): its k and c
   against the true values.
6. **Comparison**: FRAC and dB errors per FRF, coupled natural frequencies (modal fit of the
   coupled prediction) against the true poles, and the report with its figures.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ._json import dumps
from .errors import ConfigError, FbslabError
from .frf import FRF, atomic_path
from .models import reducer

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["DEFAULT_CONFIG", "load_config", "run_pipeline", "PipelineResult"]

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
    },
    "fit": {"max_order": None},
    "couplings": ["rigid", "kramer", "nelson-crandall"],
    "joint": {"coupling": "kramer", "method": "forward", "band": None},
    "parameters": {},
}


def load_config(path: str | Path | None) -> dict[str, Any]:
    """The default configuration deep-merged with a TOML file (unknown keys are refused)."""
    cfg = json.loads(json.dumps(DEFAULT_CONFIG))
    if path is None:
        return cfg
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--config: {p}: no such file")
    try:
        user = tomllib.loads(p.read_text("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML ({exc})") from None
    for table, value in user.items():
        if table not in DEFAULT_CONFIG:
            raise ConfigError(f"{p}: unknown table [{table}] (known: {', '.join(DEFAULT_CONFIG)})")
        if table in ("parameters", "couplings"):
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
    """The summary (a dict, as written to summary.json) plus the in-memory datasets."""

    datasets: dict[str, FRF]


def run_pipeline(config: str | Path | Mapping[str, Any] | None = None,
                 out: str | Path = "fbslab-out", progress: bool = True) -> PipelineResult:
    """Run the main job and write report.md, figures/*.png, *.h5 and summary.json into ``out``.

    Parameters
    ----------
    config : path to a TOML file, a mapping shaped like :data:`DEFAULT_CONFIG`, or None
    out : folder (created if needed)
    progress : print one line per step on stderr

    Returns
    -------
    PipelineResult, the summary (see the README for its keys).
    """
    from . import compare
    from .coupling import couple
    from .modal import fit
    from .virtual import frequency_grid, measure

    t0 = time.perf_counter()
    if isinstance(config, Mapping):
        cfg = reducer._deep_merge(json.loads(json.dumps(DEFAULT_CONFIG)), config)
    else:
        cfg = load_config(config)
    say: Callable[[str], None] = (
        (lambda m: print(f"[{time.perf_counter() - t0:6.1f} s] {m}", file=sys.stderr, flush=True))
        if progress else (lambda m: None))
    _check_config(cfg)
    params = reducer.load_parameters(overrides=cfg["parameters"] or None)
    outdir = Path(out)
    if outdir.exists() and not outdir.is_dir():
        raise ConfigError(f"--out: {outdir} exists and is not a folder")
    g = cfg["grid"]
    freq = frequency_grid(float(g["fmin"]), float(g["fmax"]), float(g["df"]))
    band = (float(freq[0]), float(freq[-1]))
    noise, dof_scale = _noise(cfg)
    couplings = list(cfg["couplings"])
    meas = cfg["measurement"]
    seeds = cfg["seeds"]
    data: dict[str, FRF] = {}
    summary: dict[str, Any] = {"config": cfg, "band_hz": list(band), "n_lines": int(freq.size)}

    # 1. models ----------------------------------------------------------------------------
    say("models: subsystems A, B and the full reducer for each coupling")
    A, B = reducer.subsystems(params)
    truth_models = {c: reducer.full_model(params, c) for c in couplings}
    all_labels = list(A.labels) + list(B.labels)
    cin = list(meas["coupled_inputs"])

    # 2. virtual measurement ---------------------------------------------------------------
    say(f"virtual measurement of A and B: {freq.size} lines, noise {cfg['noise']}")
    exact_sub = {}
    for name, model, ins in (("A", A, meas["A_inputs"]), ("B", B, meas["B_inputs"])):
        exact_sub[name] = model.frf(freq, model.labels, ins)
        data[f"{name}_truth"] = exact_sub[name]
        data[f"{name}_measured"] = measure(model, freq, model.labels, ins, noise=noise,
                                           seed=int(seeds[name]), dof_scale=dof_scale)

    # 3. modal fit -------------------------------------------------------------------------
    fitted = {}
    sub_rows = []
    for name, model in (("A", A), ("B", B)):
        say(f"modal fit of {name} ({len(data[f'{name}_measured'].inputs)} references)")
        mm = fit(data[f"{name}_measured"], max_order=cfg["fit"]["max_order"])
        fitted[name] = mm
        regen = mm.regenerate(freq)
        data[f"{name}_fitted"] = regen
        truth_f = model.modes().natural_frequencies_hz
        truth_z = model.modes().damping_ratios
        inband = (truth_f >= band[0]) & (truth_f <= band[1])
        table = compare.match_frequencies(truth_f[inband], mm.frequencies_hz, rtol=0.02,
                                          names=("truth", "fitted"))
        err_raw = _rms_rel(data[f"{name}_measured"].data, exact_sub[name].data)
        err_fit = _rms_rel(regen.data, exact_sub[name].data)
        matched = table[table.status == "matched"]
        zeta = []
        for ft in matched["truth_hz"]:
            k = int(np.argmin(np.abs(truth_f - ft)))
            j = int(np.argmin(np.abs(mm.frequencies_hz - ft)))
            zeta.append(100 * (mm.damping_ratios[j] - truth_z[k]) / truth_z[k])
        sub_rows.append({
            "subsystem": name, "modes_in_band": int(inband.sum()),
            "modes_found": int(len(matched)),
            "spurious": int((table.status == "extra").sum()),
            "max_frequency_error_pct": float(np.abs(matched["difference_pct"]).max()),
            "max_damping_error_pct": float(np.max(np.abs(zeta))) if zeta else None,
            "rms_error_measured": err_raw, "rms_error_fitted": err_fit,
            "denoising_gain": err_raw / err_fit,
        })
        summary.setdefault("fit", {})[name] = {
            "frequencies_hz": mm.frequencies_hz.tolist(),
            "damping_ratios": mm.damping_ratios.tolist(),
            "truth_frequencies_hz": truth_f[inband].tolist(),
            **sub_rows[-1],
        }

    # 4. coupling --------------------------------------------------------------------------
    coupled: dict[str, dict[str, Any]] = {}
    noise_free_err = 0.0
    for c in couplings:
        say(f"coupling A and B: {c}")
        rigid, joints = reducer.interface(params, c)
        ifaces = list(rigid) + list(joints)
        truth = truth_models[c].frf(freq, all_labels, cin)
        exact_pred = couple([exact_sub["A"], exact_sub["B"]], ifaces, all_labels, cin)
        raw_pred = couple([data["A_measured"], data["B_measured"]], ifaces, all_labels, cin)
        fit_pred, info = couple([data["A_fitted"], data["B_fitted"]], ifaces, all_labels, cin,
                                return_info=True)
        err = compare.max_relative_error(exact_pred, truth)
        noise_free_err = max(noise_free_err, float(err))
        data[f"truth_{c}"] = truth
        data[f"coupled_{c}"] = fit_pred
        coupled[c] = {"truth": truth, "fitted": fit_pred, "raw": raw_pred,
                      "noise_free_error": float(err),
                      "max_condition_number": info.max_cond}

    # 5. comparison of the coupled predictions ---------------------------------------------
    cmp_rows = []
    for c in couplings:
        say(f"comparison with the truth: {c} (FRAC, coupled natural frequencies)")
        d = coupled[c]
        fr_fit = compare.frac(d["fitted"], d["truth"])
        fr_raw = compare.frac(d["raw"], d["truth"])
        tm = truth_models[c].modes()
        tf = tm.natural_frequencies_hz
        inband = (tf >= band[0]) & (tf <= band[1])
        truth_unique = _distinct(tf[inband])
        est = compare.natural_frequencies(d["fitted"], band=band, method="fit")
        table = compare.match_frequencies(truth_unique, est.frequencies_hz, rtol=0.02,
                                          names=("truth", "coupled"))
        matched = table[table.status == "matched"]
        d["frequency_table"] = table
        row = {
            "coupling": c,
            "noise_free_error": d["noise_free_error"],
            "frac_min": float(np.nanmin(fr_fit)),
            "frac_min_raw": float(np.nanmin(fr_raw)),
            "rms_error": _rms_rel(d["fitted"].data, d["truth"].data),
            "rms_error_raw": _rms_rel(d["raw"].data, d["truth"].data),
            "modes_in_band": int(truth_unique.size),
            "modes_found": int(len(matched)),
            "natural_frequency_error_max_pct": float(np.abs(matched["difference_pct"]).max()),
            "max_condition_number": d["max_condition_number"],
        }
        cmp_rows.append(row)
        summary.setdefault("coupling", {})[c] = {
            **row, "frequencies": table.to_dict(orient="records")}

    # 6. joint identification --------------------------------------------------------------
    joint_summary, joint_est, joint_truth = _identify(cfg, params, freq, noise, dof_scale, data, say)

    # outputs ------------------------------------------------------------------------------
    summary["coupling_error_noise_free"] = noise_free_err
    summary["natural_frequency_error_max_pct"] = max(
        r["natural_frequency_error_max_pct"] for r in cmp_rows)
    summary["modes_missed"] = sum(r["modes_in_band"] - r["modes_found"] for r in cmp_rows)
    summary["frac_min"] = min(r["frac_min"] for r in cmp_rows)
    summary["joint"] = joint_summary
    say(f"writing {len(data)} datasets, figures and the report into {outdir}")
    outdir.mkdir(parents=True, exist_ok=True)
    for key, frf in data.items():
        frf.write(outdir / f"{key}.h5")
    from .report import write_report

    summary["runtime_s"] = time.perf_counter() - t0
    report = write_report(outdir, summary=summary, fitted=fitted, coupled=coupled,
                          sub_rows=sub_rows, cmp_rows=cmp_rows, data=data,
                          joint_estimate=joint_est, joint_truth=joint_truth)
    summary["report"] = str(report)
    summary["runtime_s"] = time.perf_counter() - t0
    _write_json(outdir / "summary.json", summary)
    say(f"done in {summary['runtime_s']:.1f} s: {report}")
    result = PipelineResult(summary)
    result.datasets = data
    return result


def _identify(cfg, params, freq, noise, dof_scale, data, say):
    """Identify the joint of the configured coupling from measured A, B and AB FRFs."""
    from . import joint as jmod
    from .virtual import measure

    jc = cfg["joint"]
    c = jc["coupling"]
    _, joints = reducer.interface(params, c)
    pairs = [(j.a, j.b) for j in joints]
    iface_a, iface_b = [a for a, _ in pairs], [b for _, b in pairs]
    say(f"joint identification ({c}, method {jc['method']}): measuring the assembly")
    full = reducer.full_model(params, c)
    dofs = iface_a + iface_b
    seeds = cfg["seeds"]
    assembly = measure(full, freq, dofs, dofs, noise=noise, seed=int(seeds["AB"]),
                       dof_scale=dof_scale)
    data[f"AB_measured_{c}"] = assembly
    subs = [data["A_measured"].select(iface_a, iface_a), data["B_measured"].select(iface_b, iface_b)]
    band = tuple(jc["band"]) if jc["band"] else None
    try:
        est = jmod.identify_joint(assembly, subs, pairs, method=jc["method"], band=band)
    except FbslabError as exc:
        raise FbslabError(f"joint identification failed: {exc}") from None
    out = est.to_dict()
    truth = {(j.a, j.b): j for j in joints}
    for p in out["pairs"]:
        j = truth[(p["a"], p["b"])]
        p["k_true"], p["c_true"] = j.k, j.c
        p["k_error_pct"] = 100 * (p["k"] - j.k) / j.k
        p["c_error_pct"] = 100 * (p["c"] - j.c) / j.c if j.c else None
    out["coupling"] = c
    return out, est, joints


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
