"""Monte Carlo over the main job (``fbslab mc``): the spread of the virtual test's predictions.

Each run is :func:`fbslab.pipeline.compute` (no figure, no file) with its own noise seeds and its
own draw of the reducer parameters the ``[mc]`` table scatters; it returns a small result (the
headline figures, the coupled natural frequencies, the joint estimate with its standard errors
and the coupled FRF magnitudes on a few entries). Runs are independent tasks:

* **Reproducible.** Run ``i`` draws everything from ``numpy.random.SeedSequence(seed,
  spawn_key=(i,))``, which is exactly ``SeedSequence(seed).spawn(n)[i]`` (numpy's documented
  spawning rule), so its numbers depend on (base seed, run index) only, never on the scheduling
  order, the number of workers or the machine that ran it. The results are gathered by index.
* **Local by default**, one process per core (:class:`concurrent.futures.ProcessPoolExecutor`,
  ``spawn`` start method, one BLAS thread per process): the standard library, a start-up of
  about one import of fbslab per worker, and no dependency beyond fbslab's own. A Dask
  ``LocalCluster`` would add its scheduler, nanny processes and a dashboard (2-3 s to start,
  more memory) for the same tasks.
* **On a Dask cluster** with ``scheduler="tcp://host:8786"``: a :class:`distributed.Client` on
  that address (``pip install "fbslab[dask]"``); the same task function runs on its workers,
  which need fbslab installed.
* A failing run is recorded with its error and the others go on; an interrupt (Ctrl-C) stops
  the submission, keeps every finished run and returns a result flagged ``partial``.

Each run's joint error bars are those of ``fbslab run``: with the virtual point (the default)
they include the stated geometric uncertainty (``[vpt] draws`` re-reductions of the run's raw
data, about 2-3 s of CPU per run at 10 draws), so their coverage is meaningful; the error budget
is skipped (``fbslab run``'s report has it).

The aggregation (:func:`aggregate`) gives per headline figure its mean, std, percentiles and
max, the joint's coverage (share of runs whose true k and c lie within 1 and 2 reported standard
errors; also of the noise part alone, and the share of runs whose joint was identifiable) and
the percentile bands of the coupled FRF magnitudes; :func:`write_outputs` writes
``mc_summary.json``, ``mc_runs.csv``, ``bands_<coupling>.h5`` and ``mc_report.md`` with its
figures, all together or none.
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError, ValidationError

__all__ = ["MC_DEFAULTS", "McConfig", "McResult", "load_mc_config", "run_seeds", "run_one",
           "run_mc", "aggregate", "write_outputs", "connect"]

#: The ``[mc]`` table and its defaults. Lists and the ``scatter`` table given in a file replace
#: the defaults (they are not merged), so ``scatter = {}`` turns the parameter scatter off.
MC_DEFAULTS: dict[str, Any] = {
    # base seed of every run's SeedSequence
    "seed": 0,
    # noise seeds drawn per run (the others keep their [seeds] value)
    "vary_seeds": ["A", "B", "AB"],
    # coupling models of each run: one by default (a run then costs about a third of
    # fbslab run's computation; the joint is identified on [joint] coupling either way)
    "couplings": ["kramer"],
    # coupled FRF entries kept per run (outputs x inputs): the percentile bands and figure
    "outputs": ["A.y2", "A.theta22", "B.y4"],
    "inputs": ["A.x1", "A.theta11"],
    # percentiles of every statistic and of the bands
    "percentiles": [5.0, 50.0, 95.0],
    # reducer parameter (dotted path in data/reducer.toml, after [parameters]) -> distribution
    # "normal" (spread = relative standard deviation) or "uniform" (spread = relative half-width)
    "scatter": {
        "stiffness.bearing": {"distribution": "normal", "spread": 0.10},
        "coupling.kramer.k_theta": {"distribution": "uniform", "spread": 0.20},
    },
}

DISTRIBUTIONS = ("normal", "uniform")
SEED_NAMES = ("A", "B", "AB")
#: Headline figures of one run, as the CSV columns and the keys of mc_summary.json's "figures".
FIGURES = ("natural_frequency_error_max_pct", "frac_min", "rms_error_max_pct",
           "coupling_error_noise_free", "modes_missed")
#: Seconds to wait for a Dask scheduler before giving up (a bad address fails within this).
CONNECT_TIMEOUT_S = 4.0


@dataclass(frozen=True)
class McConfig:
    """A checked Monte Carlo configuration: the pipeline's (nominal) one and the ``[mc]`` table."""

    pipeline: dict[str, Any]   # the pipeline configuration of the nominal run (couplings = mc's)
    mc: dict[str, Any]         # MC_DEFAULTS merged with the file's [mc] table
    nominal: dict[str, float]  # scattered parameter -> nominal value (SI, from reducer.toml)


# --------------------------------------------------------------------------- configuration
def _get_path(params: Mapping[str, Any], path: str) -> Any:
    node: Any = params
    for part in path.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise KeyError(path)
        node = node[part]
    return node


def _set_path(params: dict[str, Any], path: str, value: float) -> None:
    parts = path.split(".")
    node = params
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


def load_mc_config(config: str | Path | Mapping[str, Any] | None = None) -> McConfig:
    """Merge and check the pipeline configuration and its ``[mc]`` table.

    Parameters
    ----------
    config : TOML path, mapping shaped like :data:`fbslab.pipeline.DEFAULT_CONFIG` plus an
        optional ``"mc"`` mapping shaped like :data:`MC_DEFAULTS`, or None (the defaults)

    Raises
    ------
    ConfigError naming the file, key or parameter (an unknown scattered parameter included).
    """
    from . import pipeline
    from .models import reducer

    if isinstance(config, Mapping):
        user = json.loads(json.dumps(config))
        user_mc = user.pop("mc", {}) or {}
        base = pipeline.setup(user).config
        where = "[mc]"
    else:
        base = pipeline.load_config(config)
        user_mc = base.pop("mc", {}) or {}
        where = f"{config}: [mc]" if config is not None else "[mc]"
    if not isinstance(user_mc, Mapping):
        raise ConfigError(f"{where} must be a table")
    for key in user_mc:
        if key not in MC_DEFAULTS:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(MC_DEFAULTS)})")
    mc = copy.deepcopy(MC_DEFAULTS)
    mc.update(copy.deepcopy(dict(user_mc)))

    seed = mc["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"{where} seed: expected an integer >= 0, got {seed!r}")
    vary = mc["vary_seeds"]
    if isinstance(vary, str) or any(v not in SEED_NAMES for v in vary):
        raise ConfigError(f"{where} vary_seeds: expected a list of {', '.join(SEED_NAMES)}, "
                          f"got {vary!r}")
    pct = mc["percentiles"]
    if (isinstance(pct, str) or not pct
            or any(isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p <= 100
                   for p in pct)):
        raise ConfigError(f"{where} percentiles: expected numbers in [0, 100], got {pct!r}")
    mc["percentiles"] = sorted(float(p) for p in pct)

    cfg = copy.deepcopy(base)
    cfg["couplings"] = list(mc["couplings"])
    cfg = pipeline.setup(cfg).config  # checks the couplings (and everything else)
    mc["couplings"] = list(cfg["couplings"])
    for key, known in (("outputs", None), ("inputs", cfg["measurement"]["coupled_inputs"])):
        labels = mc[key]
        if isinstance(labels, str) or not labels:
            raise ConfigError(f"{where} {key}: expected a non-empty list of DOF labels")
        if known is not None:
            bad = [lab for lab in labels if lab not in known]
            if bad:
                raise ConfigError(f"{where} inputs: {bad[0]!r} is not a coupled input "
                                  f"([measurement] coupled_inputs: {', '.join(known)})")
    A, B = reducer.subsystems(reducer.load_parameters(overrides=cfg["parameters"] or None))
    labels = set(A.labels) | set(B.labels)
    bad = [lab for lab in mc["outputs"] if lab not in labels]
    if bad:
        raise ConfigError(f"{where} outputs: unknown DOF {bad[0]!r}")

    scatter = mc["scatter"]
    if not isinstance(scatter, Mapping):
        raise ConfigError(f"{where} scatter must be a table of parameter = {{distribution, spread}}")
    params = reducer.load_parameters(overrides=cfg["parameters"] or None)
    nominal: dict[str, float] = {}
    for path, spec in scatter.items():
        try:
            value = _get_path(params, path)
        except KeyError:
            raise ConfigError(f"{where} scatter: unknown parameter {path!r} (a dotted path of a "
                              "number in data/reducer.toml or [parameters], e.g. "
                              "'stiffness.bearing')") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} scatter: parameter {path!r} is not a number ({value!r})")
        if not isinstance(spec, Mapping) or set(spec) - {"distribution", "spread"}:
            raise ConfigError(f"{where} scatter {path!r}: expected {{distribution = 'normal' | "
                              f"'uniform', spread = S}}, got {spec!r}")
        dist = spec.get("distribution", "normal")
        if dist not in DISTRIBUTIONS:
            raise ConfigError(f"{where} scatter {path!r}: unknown distribution {dist!r} "
                              f"(one of {', '.join(DISTRIBUTIONS)})")
        spread = spec.get("spread")
        if (isinstance(spread, bool) or not isinstance(spread, int | float)
                or not math.isfinite(spread) or spread < 0 or (dist == "uniform" and spread >= 1)):
            raise ConfigError(f"{where} scatter {path!r}: spread must be a number >= 0"
                              f"{' and < 1' if dist == 'uniform' else ''}, got {spread!r}")
        nominal[path] = float(value)
    mc["scatter"] = {p: {"distribution": s.get("distribution", "normal"),
                         "spread": float(s["spread"])} for p, s in scatter.items()}
    return McConfig(cfg, mc, nominal)


def run_seeds(base: int, index: int) -> tuple[dict[str, int], np.random.Generator]:
    """The noise seeds and the parameter generator of run ``index``.

    Both come from ``SeedSequence(base, spawn_key=(index,))`` (= ``SeedSequence(base).spawn(n)
    [index]``): its first child gives the three noise seeds (A, B, AB), its second child the
    generator of the parameter scatter.
    """
    ss = np.random.SeedSequence(int(base), spawn_key=(int(index),))
    noise_ss, scatter_ss = ss.spawn(2)
    state = noise_ss.generate_state(len(SEED_NAMES), dtype=np.uint32)
    return dict(zip(SEED_NAMES, (int(s) for s in state))), np.random.default_rng(scatter_ss)


def _draw(mcc: McConfig, rng: np.random.Generator) -> dict[str, float]:
    """One draw of every scattered parameter, in the order of the ``scatter`` table."""
    out = {}
    for path, spec in mcc.mc["scatter"].items():
        if spec["distribution"] == "normal":
            factor = 1.0 + spec["spread"] * rng.standard_normal()
        else:
            factor = 1.0 + spec["spread"] * rng.uniform(-1.0, 1.0)
        out[path] = mcc.nominal[path] * factor
    return out


# --------------------------------------------------------------------------- one run
def run_config(mcc: McConfig, index: int) -> tuple[dict[str, Any], dict[str, int], dict[str, float]]:
    """The pipeline configuration of run ``index``, its noise seeds and its parameter draw."""
    noise_seeds, rng = run_seeds(mcc.mc["seed"], index)
    cfg = copy.deepcopy(mcc.pipeline)
    for name in mcc.mc["vary_seeds"]:
        cfg["seeds"][name] = noise_seeds[name]
    draw = _draw(mcc, rng)
    params = copy.deepcopy(cfg["parameters"] or {})
    for path, value in draw.items():
        _set_path(params, path, value)
    cfg["parameters"] = params
    return cfg, {k: int(cfg["seeds"][k]) for k in SEED_NAMES}, draw


def run_one(mcc: McConfig, index: int) -> dict[str, Any]:
    """Run ``index`` of a Monte Carlo: the pipeline's computation, reduced to a small result.

    Returns
    -------
    dict with ``run``, ``seeds``, ``parameters`` (the draw), ``time_s`` (s, inside the worker)
    and either ``error`` (``"Type: message"``) or ``row`` (headline figures and joint estimate,
    one CSV row), ``frequencies`` (coupling -> per-mode truth_hz, coupled_hz, difference_pct)
    and ``frf`` (coupling -> (predicted, truth) magnitudes, float32 arrays of shape
    (n_freq, n_out, n_in), in the receptance unit of each entry).
    """
    from .pipeline import compute

    t0 = time.perf_counter()
    out: dict[str, Any] = {"run": int(index)}
    n_warn: int | None = 0
    try:
        cfg, seeds, draw = run_config(mcc, index)
        out["seeds"], out["parameters"] = seeds, draw
        _check_draw(cfg)  # a drawn parameter out of range fails here, before any fit
        # the modal fit warns about what it could not refine; one run's warnings would flood
        # the terminal from every worker: they are counted instead (in the process's main
        # thread only: warnings.catch_warnings is not thread-safe)
        import threading

        # the joint's error bars include the stated geometric uncertainty of a virtual-point
        # run ([vpt] draws re-reductions, as fbslab run): without them k_std is noise-only
        # and covers the true k in ~5 % of the runs; the error budget is skipped (the same
        # bench in every run; it is fbslab run's report)
        cfg = {**cfg, "vpt": {**cfg["vpt"], "budget": False}}
        if threading.current_thread() is threading.main_thread():
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                result = compute(cfg, raw=False, budget=True)
            n_warn = len(caught)
        else:  # a thread of a Dask worker: its warnings go to the worker's log, not counted
            result = compute(cfg, raw=False, budget=True)
            n_warn = None
        out.update(_reduce(result, mcc))
        out["row"]["warnings"] = n_warn
    except Exception as exc:  # a failed run is data, not the end of the others
        out["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
    out["time_s"] = time.perf_counter() - t0
    return out


def _check_draw(cfg: Mapping[str, Any]) -> None:
    """Build every model of a run's configuration (cheap): raises the ConfigError of a drawn
    parameter out of its range (e.g. a negative stiffness from a wide normal scatter)."""
    from .models import reducer
    from .pipeline import setup

    s = setup(cfg)
    for c in {*cfg["couplings"], cfg["joint"]["coupling"]}:
        reducer.full_model(s.params, c)


def _reduce(result: Any, mcc: McConfig) -> dict[str, Any]:
    s = result.summary
    rows = [d.row for d in result.coupled.values()]
    row: dict[str, Any] = {
        "natural_frequency_error_max_pct": s["natural_frequency_error_max_pct"],
        "frac_min": s["frac_min"],
        "rms_error_max_pct": 100 * max(r["rms_error"] for r in rows),
        "coupling_error_noise_free": s["coupling_error_noise_free"],
        "modes_missed": s["modes_missed"],
    }
    for p in s["joint"]["pairs"]:
        tag = f"joint[{p['a']}={p['b']}]"
        row[f"{tag}.identifiable"] = bool(p.get("identifiable", True))
        for q in ("k", "c"):
            row[f"{tag}.{q}"] = p[q]
            row[f"{tag}.{q}_std"] = p[f"{q}_std"]
            # the parts of a virtual-point run's error bar (NaN: noise only, no draws)
            row[f"{tag}.{q}_std_noise"] = p.get(f"{q}_std_noise", p[f"{q}_std"])
            row[f"{tag}.{q}_std_geometry"] = p.get(f"{q}_std_geometry", math.nan)
            row[f"{tag}.{q}_std_mounts"] = p.get(f"{q}_std_mounts", math.nan)  # sensor mounts
            row[f"{tag}.{q}_true"] = p[f"{q}_true"]
            row[f"{tag}.{q}_error_pct"] = p[f"{q}_error_pct"]
    freqs, frf = {}, {}
    outs, ins = mcc.mc["outputs"], mcc.mc["inputs"]
    for c, d in result.coupled.items():
        t = d.frequency_table
        row[f"{c}.spurious_modes"] = int((t.status == "extra").sum())
        t = t[np.isfinite(t["truth_hz"].to_numpy(float))].sort_values("truth_hz")  # true modes
        freqs[c] = {k: t[k].to_numpy(float).tolist()
                    for k in ("truth_hz", "coupled_hz", "difference_pct")}
        frf[c] = (np.abs(d.fitted.select(outs, ins).data).astype(np.float32),
                  np.abs(d.truth.select(outs, ins).data).astype(np.float32))
    return {"row": row, "frequencies": freqs, "frf": frf}


# --------------------------------------------------------------------------- scheduling
def connect(address: str, timeout: float = CONNECT_TIMEOUT_S) -> Any:
    """A :class:`distributed.Client` on a running scheduler, or a ValidationError within
    ``timeout`` seconds naming the address."""
    try:
        from distributed import Client
    except ImportError:
        raise ValidationError(f"--scheduler {address}: dask.distributed is not installed "
                              '(pip install "fbslab[dask]")') from None
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ValidationError(f"--scheduler {address}: cannot connect ({msg})") from None


def _worker_init() -> None:
    """Worker processes: Ctrl-C is the parent's to handle (it stops the submission)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _local_workers(workers: int | None) -> int:
    if workers is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # pragma: no cover - macOS, Windows
            return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError(f"--workers: expected an integer >= 1, got {workers!r}")
    return workers


@dataclass
class McResult:
    """The runs of a Monte Carlo, gathered by index (see :func:`aggregate`)."""

    config: McConfig
    runs: int                         # runs asked for
    results: dict[int, dict[str, Any]]  # run index -> run_one's result (finished runs only)
    scheduler: str                    # "local (W processes)" or the Dask address
    wall_s: float = 0.0
    startup_s: float = 0.0            # until the first result arrived minus its run time
    partial: bool = False             # fewer runs finished than asked for
    interrupted: bool = False         # stopped by Ctrl-C (KeyboardInterrupt)
    timings: list[tuple[float, float]] = field(default_factory=list)  # (submitted, done) s


def run_mc(config: McConfig | str | Path | Mapping[str, Any] | None, runs: int, *,
           workers: int | None = None, scheduler: str | Any | None = None,
           on_result: Callable[[dict[str, Any], int, int], None] | None = None) -> McResult:
    """Run ``runs`` independent runs in parallel and gather their results by index.

    Parameters
    ----------
    config : McConfig, or what :func:`load_mc_config` takes
    runs : number of runs (>= 1)
    workers : local worker processes (default: the cores this process may use)
    scheduler : Dask scheduler address (``tcp://host:8786``) or a ``distributed.Client``;
        None runs locally
    on_result : called in this process as ``on_result(result, done, failed)`` after each run

    Returns
    -------
    McResult (``partial`` after an interrupt: the finished runs are kept, the others dropped).
    """
    mcc = config if isinstance(config, McConfig) else load_mc_config(config)
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValidationError(f"--runs: expected an integer >= 1, got {runs!r}")
    t0 = time.perf_counter()
    res = McResult(mcc, runs, {}, "")
    failed = 0

    def collect(r: dict[str, Any], notify: bool = True) -> None:
        nonlocal failed
        res.results[r["run"]] = r
        failed += "error" in r
        if notify and on_result is not None:
            on_result(r, len(res.results), failed)

    if scheduler is None:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from multiprocessing import get_context

        n = min(_local_workers(workers), runs)
        res.scheduler = f"local ({n} process{'es' if n > 1 else ''})"
        # one BLAS thread per worker process (the spawned processes read this at start-up)
        saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                 "MKL_NUM_THREADS")}
        for k in saved:
            os.environ[k] = "1"
        pool = ProcessPoolExecutor(max_workers=n, mp_context=get_context("spawn"),
                                   initializer=_worker_init)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        try:
            index = {pool.submit(run_one, mcc, i): i for i in range(runs)}
            pending = set(index)
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=index.__getitem__):
                    pending.discard(f)
                    collect(_outcome(f, index[f]))
        except KeyboardInterrupt:
            res.interrupted = True
            pool.shutdown(wait=True, cancel_futures=True)  # the runs in flight finish
            for f in sorted(pending, key=index.__getitem__):
                if f.done() and not f.cancelled():
                    collect(_outcome(f, index[f]), notify=False)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        from distributed import as_completed

        client = connect(scheduler) if isinstance(scheduler, str) else scheduler
        res.scheduler = str(scheduler) if isinstance(scheduler, str) else str(client.scheduler.address)
        try:
            futures = [client.submit(run_one, mcc, i, pure=False) for i in range(runs)]
            index = {f.key: i for i, f in enumerate(futures)}
            try:
                for f in as_completed(futures, loop=client.loop):
                    collect(_outcome(f, index[f.key]))
            except KeyboardInterrupt:
                res.interrupted = True
                client.cancel([f for f in futures if not f.done()])
                for f in futures:
                    if f.status == "finished" and index[f.key] not in res.results:
                        collect(_outcome(f, index[f.key]), notify=False)
        finally:
            if isinstance(scheduler, str):
                client.close()
    res.partial = len(res.results) < runs
    res.wall_s = time.perf_counter() - t0
    return res


def _outcome(future: Any, index: int) -> dict[str, Any]:
    """A finished future's result; a task that died (a killed worker, a broken pool) is a
    failed run like any other."""
    try:
        return future.result()
    except Exception as exc:
        return {"run": index, "error": f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                "time_s": float("nan")}


# --------------------------------------------------------------------------- statistics
def _stats(values: Sequence[float], percentiles: Sequence[float]) -> dict[str, Any]:
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    out: dict[str, Any] = {"n": int(x.size)}
    if not x.size:
        return {**out, "mean": None, "std": None, "max": None,
                **{f"p{p:g}": None for p in percentiles}}
    out["mean"] = float(x.mean())
    out["std"] = float(x.std(ddof=1)) if x.size > 1 else 0.0
    for p, v in zip(percentiles, np.percentile(x, percentiles)):
        out[f"p{p:g}"] = float(v)
    out["max"] = float(x.max())
    return out


def aggregate(res: McResult) -> dict[str, Any]:
    """The content of ``mc_summary.json`` (without the output paths); see the module docstring."""
    mcc, pct = res.config, res.config.mc["percentiles"]
    ok = [res.results[i] for i in sorted(res.results) if "error" not in res.results[i]]
    bad = [res.results[i] for i in sorted(res.results) if "error" in res.results[i]]
    summary: dict[str, Any] = {
        "runs": res.runs, "completed": len(ok), "failures": len(bad),
        "partial": res.partial, "interrupted": res.interrupted, "base_seed": mcc.mc["seed"],
        "scheduler": res.scheduler, "wall_s": res.wall_s,
        "run_time_s": _stats([r["time_s"] for r in ok], pct),
        "figures": {k: _stats([r["row"][k] for r in ok], pct) for k in FIGURES},
        "parameters": {p: {**mcc.mc["scatter"][p], "nominal": mcc.nominal[p],
                           "drawn": _stats([r["parameters"][p] for r in ok], pct)}
                       for p in mcc.mc["scatter"]},
        "failed_runs": [{"run": r["run"], "error": r["error"]} for r in bad],
        "config": {**mcc.pipeline, "mc": mcc.mc},
    }
    joint: dict[str, Any] = {"coupling": mcc.pipeline["joint"]["coupling"], "pairs": []}
    tags = sorted({k.split("]")[0] + "]" for r in ok for k in r["row"] if k.startswith("joint[")})
    for tag in tags:
        a, b = tag[len("joint["):-1].split("=")
        entry: dict[str, Any] = {"a": a, "b": b}
        for q in ("k", "c"):
            est = np.array([r["row"][f"{tag}.{q}"] for r in ok], dtype=float)
            std = np.array([r["row"][f"{tag}.{q}_std"] for r in ok], dtype=float)
            true = np.array([r["row"][f"{tag}.{q}_true"] for r in ok], dtype=float)
            z = np.abs(est - true) / std
            good = np.isfinite(z)
            sn = np.array([r["row"].get(f"{tag}.{q}_std_noise", r["row"][f"{tag}.{q}_std"])
                           for r in ok], dtype=float)
            sg = np.array([r["row"].get(f"{tag}.{q}_std_geometry", math.nan) for r in ok],
                          dtype=float)
            sm = np.array([r["row"].get(f"{tag}.{q}_std_mounts", math.nan) for r in ok],
                          dtype=float)
            zn = np.abs(est - true) / sn
            gn = np.isfinite(zn)
            entry[q] = {
                "coverage_1std": float(np.mean(z[good] <= 1.0)) if good.any() else None,
                "coverage_2std": float(np.mean(z[good] <= 2.0)) if good.any() else None,
                "runs_with_std": int(good.sum()),
                # the std includes the stated geometric uncertainty in this many runs
                "runs_with_geometry": int(np.isfinite(sg).sum()),
                "coverage_2std_noise_only": float(np.mean(zn[gn] <= 2.0)) if gn.any() else None,
                "std_geometry_pct": _stats(list(100 * sg[np.isfinite(sg)]
                                                / true[np.isfinite(sg)]), pct),
                # the stated sensor-mount scatter's part (fbslab.vpt.budget.drawn_mounts)
                "std_mounts_pct": _stats(list(100 * sm[np.isfinite(sm)]
                                              / true[np.isfinite(sm)]), pct),
                "error_pct": _stats([r["row"][f"{tag}.{q}_error_pct"] for r in ok], pct),
                "std_pct": _stats(list(100 * std / true), pct),
                "abs_z": _stats(list(z), pct),
            }
        ident = [r["row"].get(f"{tag}.identifiable") for r in ok]
        ident = [bool(x) for x in ident if x is not None]
        entry["identifiable_share"] = float(np.mean(ident)) if ident else None
        joint["pairs"].append(entry)
    summary["joint"] = joint
    summary["nominal_coverage"] = {"1std": math.erf(1 / math.sqrt(2)),
                                   "2std": math.erf(2 / math.sqrt(2))}
    freqs: dict[str, Any] = {}
    for c in mcc.mc["couplings"]:
        tables = [r["frequencies"][c] for r in ok]
        n_modes = max((len(t["truth_hz"]) for t in tables), default=0)
        modes = []
        for j in range(n_modes):
            col = [t for t in tables if len(t["truth_hz"]) > j]
            modes.append({
                "mode": j + 1,
                "truth_hz": _stats([t["truth_hz"][j] for t in col], pct),
                "difference_pct": _stats([t["difference_pct"][j] for t in col], pct),
                "missed": int(sum(not np.isfinite(t["difference_pct"][j]) for t in col)),
                "abs_difference_max_pct": float(np.nanmax(np.abs([t["difference_pct"][j]
                                                                  for t in col])))
                if any(np.isfinite(t["difference_pct"][j]) for t in col) else None,
            })
        freqs[c] = modes
    summary["coupled_frequencies"] = freqs
    return summary


def bands(res: McResult) -> dict[str, dict[str, np.ndarray]]:
    """Percentile bands of the coupled FRF magnitudes per coupling: ``predicted`` and ``truth``,
    each of shape (n_percentiles, n_freq, n_out, n_in) (receptance unit of each entry)."""
    pct = res.config.mc["percentiles"]
    ok = [res.results[i] for i in sorted(res.results) if "error" not in res.results[i]]
    out = {}
    for c in res.config.mc["couplings"]:
        if not ok:
            continue
        pred = np.stack([r["frf"][c][0] for r in ok])
        truth = np.stack([r["frf"][c][1] for r in ok])
        out[c] = {"predicted": np.percentile(pred.astype(float), pct, axis=0),
                  "truth": np.percentile(truth.astype(float), pct, axis=0)}
    return out


def runs_table(res: McResult) -> Any:
    """One row per run (finished ones, by index): status, error, seeds, parameter draw,
    headline figures, joint estimate, per-mode coupled frequency errors, time (pandas)."""
    import pandas as pd

    rows = []
    for i in sorted(res.results):
        r = res.results[i]
        row: dict[str, Any] = {"run": i, "status": "failed" if "error" in r else "ok",
                               "error": r.get("error", "")}
        for k, v in (r.get("seeds") or {}).items():
            row[f"seed_{k}"] = v
        for k, v in (r.get("parameters") or {}).items():
            row[f"param.{k}"] = v
        row.update(r.get("row") or {})
        for c, t in (r.get("frequencies") or {}).items():
            for j, (f, d) in enumerate(zip(t["truth_hz"], t["difference_pct"])):
                row[f"{c}.mode{j + 1}.truth_hz"] = f
                row[f"{c}.mode{j + 1}.error_pct"] = d
        row["time_s"] = r["time_s"]
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- outputs
def write_outputs(res: McResult, out: str | Path) -> dict[str, Any]:
    """Write ``mc_summary.json``, ``mc_runs.csv`` (and ``mc_runs.parquet`` when pyarrow is
    installed), ``bands_<coupling>.h5``, ``mc_report.md`` and ``figures/mc_*.png`` into ``out``,
    all together or none (:func:`fbslab._outputs.staged_outputs`).

    The band files are ``fbslab.frf`` files: ``/H`` holds the nominal truth (full model with the
    nominal parameters) at the kept entries, so any FRF reader opens them; the extra group
    ``/bands`` holds ``percentiles`` (n_p,) and the magnitude bands ``predicted`` and ``truth``,
    float64 (n_p, n_freq, n_out, n_in), in the receptance unit of each entry (m/N, rad/(N m)...).

    Returns
    -------
    The summary written (with ``outputs``: the paths written).
    """
    import h5py

    from ._json import dumps
    from ._outputs import staged_outputs

    outdir = Path(out)
    if outdir.exists() and not outdir.is_dir():
        raise ValidationError(f"--out: {outdir} exists and is not a folder")
    if not any("error" not in r for r in res.results.values()):
        first = next(iter(res.results.values()), None)
        raise ValidationError("no run finished" + (f" (run {first['run']}: {first['error']})"
                                                   if first else ""))
    summary = aggregate(res)
    band = bands(res)
    nominal = _nominal_truth(res.config)
    table = runs_table(res)
    written: dict[str, str] = {}
    with staged_outputs() as staged:
        def target(name: str) -> Path:
            written[name] = str(outdir / name)
            return staged.path(outdir / name)

        table.to_csv(target("mc_runs.csv"), index=False)
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            pass
        else:  # pragma: no cover - pyarrow is optional
            table.to_parquet(target("mc_runs.parquet"), index=False)
        for c, b in band.items():
            p = target(f"bands_{c}.h5")
            nominal[c].write(p)
            with h5py.File(p, "a") as fh:
                g = fh.create_group("bands")
                g.attrs["description"] = ("percentile bands over the Monte Carlo runs of |H| "
                                          "(receptance unit of each entry)")
                g.attrs["runs"] = summary["completed"]
                g.create_dataset("percentiles", data=np.asarray(res.config.mc["percentiles"]))
                g.create_dataset("predicted", data=b["predicted"])
                g.create_dataset("truth", data=b["truth"])
        figs = _figures(res, summary, band, nominal, lambda name: target(f"figures/{name}"))
        summary["outputs"] = dict(written, **{"mc_summary.json": str(outdir / "mc_summary.json"),
                                              "mc_report.md": str(outdir / "mc_report.md")})
        target("mc_report.md").write_text(_report(res, summary, figs), "utf-8")
        target("mc_summary.json").write_text(dumps(summary), "utf-8")
    return summary


def _nominal_truth(mcc: McConfig) -> dict[str, Any]:
    """The full model's exact FRFs with the nominal parameters at the kept entries."""
    from . import pipeline
    from .models import reducer

    s = pipeline.setup(mcc.pipeline)
    out = {}
    for c in mcc.mc["couplings"]:
        frf = reducer.full_model(s.params, c).frf(s.freq, mcc.mc["outputs"], mcc.mc["inputs"])
        out[c] = frf
    return out


def _figures(res: McResult, summary: Mapping[str, Any], band: Mapping[str, Any],
             nominal: Mapping[str, Any], path_for: Callable[[str], Path]) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import rc_context

    from .plot.frf import STYLE, frf_unit, save_figure

    pct = res.config.mc["percentiles"]
    lo, mid, hi = 0, len(pct) // 2, len(pct) - 1
    n = summary["completed"]
    figs: dict[str, str] = {}
    with rc_context(STYLE):
        for c, b in band.items():
            frf = nominal[c]
            outs, ins = frf.outputs, frf.inputs
            fig, axes = plt.subplots(len(outs), len(ins), figsize=(5.2 * len(ins), 2.7 * len(outs)),
                                     squeeze=False, sharex=True, layout="constrained")
            f = frf.freq
            for j, o in enumerate(outs):
                for k, i in enumerate(ins):
                    ax = axes[j, k]
                    db = lambda a: 20 * np.log10(np.maximum(a, 1e-300))  # noqa: E731
                    ax.fill_between(f, db(b["predicted"][lo, :, j, k]), db(b["predicted"][hi, :, j, k]),
                                    color="tab:red", alpha=0.25, lw=0,
                                    label=f"prediction, {pct[lo]:g}–{pct[hi]:g} %")
                    ax.plot(f, db(b["predicted"][mid, :, j, k]), color="tab:red", lw=0.8,
                            label=f"prediction, {pct[mid]:g} %")
                    ax.plot(f, db(b["truth"][lo, :, j, k]), color="0.35", lw=0.6, ls=":",
                            label=f"truth of the runs, {pct[lo]:g} and {pct[hi]:g} %")
                    ax.plot(f, db(b["truth"][hi, :, j, k]), color="0.35", lw=0.6, ls=":")
                    ax.plot(f, db(np.abs(frf.data[:, j, k])), color="black", lw=1.0,
                            label="truth, nominal parameters")
                    ax.set_title(f"{o}/{i}", fontsize=9)
                    ax.set_ylabel(f"dB re 1 {frf_unit(o, i)}")
                    ax.set_xlim(f[0], f[-1])
                    if j == len(outs) - 1:
                        ax.set_xlabel("frequency (Hz)")
            handles, labels = axes[0, 0].get_legend_handles_labels()
            fig.legend(handles, labels, loc="outside lower center", ncols=4, fontsize=8)
            fig.suptitle(f"Coupled prediction ({c} coupling) over {n} Monte Carlo runs against "
                         "the truth")
            name = f"mc_bands_{c}.png"
            save_figure(fig, path_for(name))
            plt.close(fig)
            figs[f"bands_{c}"] = f"figures/{name}"

        ok = [res.results[i] for i in sorted(res.results) if "error" not in res.results[i]]
        pairs = summary["joint"]["pairs"]
        fig, axes = plt.subplots(1 + len(pairs), 2, figsize=(10.0, 3.4 * (1 + len(pairs))),
                                 layout="constrained", squeeze=False)
        axes = axes.ravel()
        per_mode = np.array([d for r in ok for c in r["frequencies"]
                             for d in r["frequencies"][c]["difference_pct"]], dtype=float)
        per_mode = per_mode[np.isfinite(per_mode)]
        axes[0].hist(per_mode, bins=30, color="tab:blue")
        axes[0].set_xlabel("coupled natural frequency error (%)")
        axes[0].set_ylabel("modes (all runs)")
        axes[0].set_title("every coupled mode in band")
        mx = np.array([r["row"]["natural_frequency_error_max_pct"] for r in ok], dtype=float)
        axes[1].hist(mx[np.isfinite(mx)], bins=20, color="tab:blue")
        axes[1].set_xlabel("max |frequency error| of a run (%)")
        axes[1].set_ylabel("runs")
        axes[1].set_title("worst mode per run")
        for m, p in enumerate(pairs):
            tag = f"joint[{p['a']}={p['b']}]"
            for q, ax, unit in (("k", axes[2 + 2 * m], "stiffness"), ("c", axes[3 + 2 * m], "damping")):
                err = np.array([r["row"][f"{tag}.{q}_error_pct"] for r in ok], dtype=float)
                ax.hist(err[np.isfinite(err)], bins=20, color="tab:green")
                s = np.array([100 * r["row"][f"{tag}.{q}_std"] / r["row"][f"{tag}.{q}_true"]
                              for r in ok], dtype=float)
                med = float(np.nanmedian(s)) if s.size else float("nan")
                for sign in (-2, 2):
                    ax.axvline(sign * med, color="black", ls="--", lw=0.8)
                ax.set_xlabel(f"joint {q} error vs truth of the run (%)")
                ax.set_ylabel("runs")
                cov = p[q]["coverage_2std"]
                ax.set_title(f"joint {p['a']}={p['b']}, {unit}\n{100 * cov:.0f} % of runs within "
                             "2 std (dashed: ±2 median std)" if cov is not None else unit,
                             fontsize=9)
        from matplotlib.ticker import MaxNLocator

        for ax in axes:
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        fig.suptitle(f"Monte Carlo: {n} runs", fontsize=10)
        save_figure(fig, path_for("mc_histograms.png"))
        plt.close(fig)
        figs["histograms"] = "figures/mc_histograms.png"
    return figs


def _fmt(x: Any, spec: str = ".3g") -> str:
    return "–" if x is None else format(x, spec)


def _report(res: McResult, summary: Mapping[str, Any], figs: Mapping[str, str]) -> str:
    mcc, pct = res.config, res.config.mc["percentiles"]
    pk = [f"p{p:g}" for p in pct]
    cfg = mcc.pipeline
    lines = [
        "# fbslab mc: spread of the virtual test over noise seeds and parameter scatter",
        "",
        f"{summary['completed']} of {summary['runs']} runs finished, {summary['failures']} failed"
        + (" (**partial**: interrupted)" if summary["partial"] else "")
        + (" (interrupted after the last run had started)"
           if summary["interrupted"] and not summary["partial"] else "")
        + f"; {res.scheduler}, {summary['wall_s']:.1f} s wall, "
        f"{_fmt(summary['run_time_s']['mean'])} s per run. Base seed {mcc.mc['seed']}; noise "
        f"seeds varied: {', '.join(mcc.mc['vary_seeds']) or 'none'}; couplings: "
        f"{', '.join(mcc.mc['couplings'])}; {cfg['noise']['level'] * 100:g} % noise; "
        f"{cfg['grid']['fmin']:g}–{cfg['grid']['fmax']:g} Hz at {cfg['grid']['df']:g} Hz.",
        "",
        "Parameter scatter (each run draws its own reducer; its truth is that reducer):",
        "",
        "| parameter | distribution | spread | nominal |",
        "|---|---|---|---|",
    ]
    for p, spec in mcc.mc["scatter"].items():
        what = "std" if spec["distribution"] == "normal" else "±"
        lines.append(f"| `{p}` | {spec['distribution']} | {what} {100 * spec['spread']:g} % | "
                     f"{mcc.nominal[p]:.4g} |")
    if not mcc.mc["scatter"]:
        lines.append("| (none) | | | |")
    lines += ["", "## Headline figures over the runs", "",
              "| figure | mean | std | " + " | ".join(f"{p:g} %" for p in pct) + " | max |",
              "|---|---|---|" + "---|" * len(pct) + "---|"]
    for k, st in summary["figures"].items():
        lines.append(f"| `{k}` | {_fmt(st['mean'])} | {_fmt(st['std'])} | "
                     + " | ".join(_fmt(st[q]) for q in pk) + f" | {_fmt(st['max'])} |")
    nom = summary["nominal_coverage"]
    lines += ["", "## Joint identification: error bars against the truth", "",
              f"Coverage = share of runs whose true value lies within 1 (2) reported standard "
              f"errors of the estimate; a calibrated error bar gives {100 * nom['1std']:.1f} % "
              f"({100 * nom['2std']:.1f} %). With the virtual point the reported std is the total "
              "of the noise part and the geometric part (each run re-reduces its raw data with "
              f"`[vpt] draws` = {cfg['vpt']['draws']} drawn geometries, as `fbslab run`); "
              "'2 std, noise part' is the coverage of the noise part alone.", "",
              "| pair | | within 1 std | within 2 std | within 2 std, noise part | "
              "error % (median) | std % (median) | geometry std % (median) | identifiable |",
              "|---|---|---|---|---|---|---|---|---|"]
    for p in summary["joint"]["pairs"]:
        for q in ("k", "c"):
            e = p[q]
            c1 = "–" if e["coverage_1std"] is None else f"{100 * e['coverage_1std']:.0f} %"
            c2 = "–" if e["coverage_2std"] is None else f"{100 * e['coverage_2std']:.0f} %"
            cn = e.get("coverage_2std_noise_only")
            cn = "–" if cn is None or not e.get("runs_with_geometry") else f"{100 * cn:.0f} %"
            sg = e.get("std_geometry_pct") or {}
            ids = p.get("identifiable_share")
            lines.append(f"| {p['a']}={p['b']} | {q} | {c1} | {c2} | {cn} | "
                         f"{_fmt(e['error_pct'].get('p50'))} | {_fmt(e['std_pct'].get('p50'))} | "
                         f"{_fmt(sg.get('p50'))} | "
                         f"{'–' if ids is None or q != 'k' else f'{100 * ids:.0f} %'} |")
    for c, modes in summary["coupled_frequencies"].items():
        lines += ["", f"## Coupled natural frequencies ({c})", "",
                  "| mode | truth (Hz, median) | error % mean | error % std | |error| max % | missed |",
                  "|---|---|---|---|---|---|"]
        for m in modes:
            d = m["difference_pct"]
            lines.append(f"| {m['mode']} | {_fmt(m['truth_hz'].get('p50'), '.1f')} | "
                         f"{_fmt(d['mean'])} | {_fmt(d['std'])} | "
                         f"{_fmt(m['abs_difference_max_pct'])} | "
                         f"{m['missed']} |")
        if f"bands_{c}" in figs:
            lines += ["", f"![bands {c}]({figs[f'bands_{c}']})"]
    lines += ["", "## Distributions", "", f"![histograms]({figs['histograms']})", ""]
    if summary["failed_runs"]:
        lines += ["## Failed runs", "", "| run | error |", "|---|---|"]
        lines += [f"| {r['run']} | {r['error']} |" for r in summary["failed_runs"]]
        lines.append("")
    lines += ["## Files", "",
              "`mc_summary.json` (these statistics), `mc_runs.csv` (one row per run: seeds, "
              "parameter draw, figures, joint estimate, per-mode frequency errors), "
              "`bands_<coupling>.h5` (an `fbslab.frf` file of the nominal truth with the group "
              "`/bands`: the percentile bands of |H| of the predictions and of the runs' truths).",
              ""]
    return "\n".join(lines)
