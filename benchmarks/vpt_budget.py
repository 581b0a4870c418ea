"""Error budget of the virtual point transformation (issue 13).

For each scenario -- the direct measurement of today, the VPT with a perfect bench, each bench
error alone, all of them together -- the main job's chain runs on the VPT-measured subsystems
(fbslab.pipeline's stages: modal fit, coupling through the rigid, Kramer and Nelson-Crandall
couplings, comparison with the full model) and the Kramer joint is identified from a
VPT-measured assembly (both hubs instrumented) and the VPT-measured subsystems.

Reported per scenario:
* ``iface_rms_%`` -- RMS error of the reconstructed 3x3 hub blocks of A and B (worst of the two;
  each entry relative to its own RMS, then RMS over the nine entries), before any fit;
* ``thth_rms_%`` -- the same for the torsional drive point ``theta22/theta22`` (``theta31``);
* ``chi_s``, ``chi_i`` -- band sensor / impact consistency (residual power over its noise
  expectation; 1 = consistent, threshold 1.5) of hub A, then B; ``eps`` when noise-free;
* ``f_err_%`` -- worst coupled natural-frequency error over the three couplings (modal fit of
  each prediction against the exact poles), with the number of modes found of those in band;
* ``FRAC_min`` -- worst FRAC over every coupled FRF of the three couplings;
* ``k_err_%``, ``k_z`` -- Kramer joint stiffness error and its error over the reported standard
  error (|z| <= 2: the error bar covers the truth);
* ``k_geo_std_%``, ``k_z_total`` (``--draws N``) -- the spread of k when the same raw data are
  re-reduced with N geometries drawn around the nominal one with the stated stds (the
  geometric uncertainty an engineer can propagate), and the error over the combined error bar
  ``sqrt(k_std^2 + k_geo_std^2)``.

Run: ``python benchmarks/vpt_budget.py [--out DIR] [--scenarios all,noise] [--seeds 1]
[--scales 0.5,0.25,0.1] [--bench issue]``. ``--bench issue`` starts from the issue's hand-made
bench (0.5 mm, 1 deg; ``[benches.issue]`` of data/vpt.toml) instead of the default careful one.
This is the full path (noise, modal fits, forward joint fit per scenario); ``fbslab run``
computes the noise-free part of the same budget by a cheap path (fbslab.vpt.budget).

``--coverage N``: instead, the coverage of the run's joint error bars over N seed sets
(seeds ``1+10i, 2+10i, 3+10i``; the main job's measurement, joint identification and geometric
propagation, ``pipeline.stage_geometric_uncertainty``, no fit): for each, the k error over the
noise-only and over the total (noise and stated geometry) standard error; the fraction with
``|z| <= 2`` (95 % expected for a Gaussian error bar), the same for c (with its mean error
and the ratio of its scatter to its stated total std); the one-step joint inertance over its
noise-only and total standard deviation, and the share declared identifiable with the verdicts
judged against noise only and against noise and geometry (``fbslab.joint.geometric_verdicts``).
``--joint-mass M`` gives the joint an inertance M (kg m^2), measured by the virtual point too,
that the verdicts must flag. The share within the expanded uncertainty ``k_U95`` (Student's t
with the Welch-Satterthwaite dof of the ten draws) is printed too; ``--vary-draws`` gives each
seed set its own believed-geometry draws (otherwise all use the run's, and the coverage is
conditional on those ten draws).
(about 10 s per scenario on one core). With ``--out`` it also writes ``budget.csv``,
``budget.json``, the layout figure and the consistency figure of the all-errors scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _util import machine  # noqa: E402

from fbslab import joint as jmod  # noqa: E402
from fbslab import pipeline, vpt  # noqa: E402
from fbslab.models import reducer  # noqa: E402
from fbslab.virtual import measure  # noqa: E402
from fbslab.vpt import budget as vbudget  # noqa: E402


def _rel_rms(H: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Per entry: RMS error over the lines relative to the entry's RMS, (n_out, n_in)."""
    return np.sqrt((np.abs(H - ref) ** 2).mean(0) / (np.abs(ref) ** 2).mean(0))


def scenarios(setup: vpt.VPTSetup) -> dict[str, vpt.BenchErrors | None]:
    e = setup.errors
    out: dict[str, vpt.BenchErrors | None] = {"direct (today)": None, "vpt, perfect bench": e.only()}
    for src in vpt.SOURCES:
        out[f"vpt, {src} only"] = e.only(src)
    out["vpt, all errors"] = e
    return out


def run_scenario(s, m, vs: vpt.VPTSetup, errors: vpt.BenchErrors | None, seed_offset: int = 0,
                 n_draws: int = 0):
    cfg = s.config
    seeds = {k: int(v) + seed_offset for k, v in cfg["seeds"].items()}
    results = {}
    subs = {}
    for name, model in (("A", m.A), ("B", m.B)):
        ins = list(cfg["measurement"][f"{name}_inputs"])
        exact = model.frf(s.freq, model.labels, ins)
        if errors is None:  # today's direct measurement (fbslab.virtual.measure)
            meas = measure(model, s.freq, model.labels, ins, noise=s.noise, seed=seeds[name],
                           dof_scale=s.dof_scale)
        else:
            res = vpt.measure_interface(model, s.freq, model.labels, ins, hubs=[vs.hubs[name]],
                                        layouts=[vs.layouts[name]], errors=errors,
                                        seed=seeds[name], dof_scale=s.dof_scale,
                                        decouple_sensor_mass=vs.decouple_sensor_mass,
                                        return_result=True)
            meas = res.frf
            results[name] = res
        subs[name] = pipeline.Subsystem(name, exact, meas)
    row: dict = {}
    iface, thth = [], []
    for name in ("A", "B"):
        h = list(vs.hubs[name].dofs)
        e = _rel_rms(subs[name].measured.block(h, h), subs[name].exact.block(h, h))
        iface.append(float(np.sqrt(np.mean(e**2))) * 100)
        thth.append(float(e[2, 2]) * 100)
    row["iface_rms_%"] = max(iface)
    row["thth_rms_%"] = max(thth)
    for name in ("A", "B"):
        if name in results:
            c = results[name].consistency[name]
            key = "chi_band" if c["sensor"].chi_band is not None else "eps_band"
            row[f"cons_{name}"] = (f"{getattr(c['sensor'], key):.3g}/"
                                   f"{getattr(c['impact'], key):.3g}"
                                   + ("" if key == "chi_band" else " (eps)"))
        else:
            row[f"cons_{name}"] = "-"
    pipeline.stage_fit(s, m, subs)
    coupled = pipeline.stage_coupling(s, m, subs, raw=False)
    pipeline.stage_comparison(s, m, coupled)
    rows = [d.row for d in coupled.values()]
    row["f_err_%"] = max(r["natural_frequency_error_max_pct"] for r in rows)
    for c, d in coupled.items():
        row[f"FRAC_min_{c}"] = d.row["frac_min"]
        row[f"f_err_%_{c}"] = d.row["natural_frequency_error_max_pct"]
    row["modes"] = f"{sum(r['modes_found'] for r in rows)}/{sum(r['modes_in_band'] for r in rows)}"
    row["FRAC_min"] = min(r["frac_min"] for r in rows)
    row["noise_free_coupling_err"] = max(r["noise_free_error"] for r in rows)
    # joint identification: the assembly measured with both hubs instrumented
    params = s.params
    _, joints = reducer.interface(params, "kramer")
    pairs = [(j.a, j.b) for j in joints]
    ia, ib = [a for a, _ in pairs], [b for _, b in pairs]
    full = reducer.full_model(params, "kramer")
    dofs = ia + ib
    if errors is None:
        assembly = measure(full, s.freq, dofs, dofs, noise=s.noise, seed=seeds["AB"],
                           dof_scale=s.dof_scale)
    else:
        res_ab = vpt.measure_interface(full, s.freq, dofs, dofs, hubs=[vs.hubs["A"], vs.hubs["B"]],
                                       layouts=[vs.layouts["A"], vs.layouts["B"]], errors=errors,
                                       seed=seeds["AB"], dof_scale=s.dof_scale,
                                       decouple_sensor_mass=vs.decouple_sensor_mass,
                                       return_result=True)
        assembly = res_ab.frf
        results["AB"] = res_ab
    est = jmod.identify_joint(assembly, [subs["A"].measured.select(ia, ia),
                                         subs["B"].measured.select(ib, ib)], pairs,
                              method=cfg["joint"]["method"])
    p = est.to_dict()["pairs"][0]
    k_true = joints[0].k
    row["k_err_%"] = 100 * (p["k"] - k_true) / k_true
    row["k_z"] = (p["k"] - k_true) / p["k_std"] if p["k_std"] else float("inf")
    row["k"] = p["k"]
    row["k_std"] = p["k_std"]
    row["k_geo_std_%"] = float("nan")
    row["k_z_total"] = row["k_z"]
    geo = errors.only(*vbudget.GEOMETRIC) if errors is not None else None
    if geo is not None and geo.active() and n_draws > 0:
        sd = geometric_k_spread(vs, geo, results, pairs, n_draws, cfg["joint"]["method"])
        row["k_geo_std_%"] = 100 * sd / k_true
        tot = float(np.hypot(p["k_std"], sd))
        row["k_z_total"] = (p["k"] - k_true) / tot
    return row, results


def geometric_k_spread(vs, geo, results, pairs, n_draws: int, method: str) -> float:
    """Standard deviation of the identified k when the raw data of A, B and AB are
    re-reduced with ``n_draws`` geometries drawn around the nominal one with the stated
    position/orientation stds: :func:`fbslab.vpt.budget.geometric_spread` (each test its own
    believed geometry, the run's nominal mounts, no mount draws; each re-reduction weighted by
    the noise it propagates, as the row's own identification is), what the engineer can compute
    to propagate the geometric uncertainty into the joint's error bar (first order: the true
    geometry is one such draw)."""
    spread = vbudget.geometric_spread(
        results, vs.hubs, vs.layouts, geo, pairs, draws=n_draws, seed=10_000, method=method,
        decouple_sensor_mass=bool(results["A"].frf.provenance["vpt"]["sensor_mass_decoupled"]),
        mounts=False)
    return float(spread.k_std[0])


def _bench_table(name: str) -> dict:
    """The ``[benches.NAME]`` table of the embedded data/vpt.toml (overrides of [errors])."""
    from importlib import resources

    import tomllib

    text = resources.files("fbslab").joinpath("data/vpt.toml").read_text("utf-8")
    return dict(tomllib.loads(text)["benches"][name])


def _with_joint_mass(mass: float) -> None:
    """Give the reducer's joints an inertance ``mass`` (kg m^2 on the torsional pair, kg on
    translations): the assembly is then measured from the primal assembly with that joint
    (``reducer.assembled_model``; equal to ``full_model`` for ``mass = 0``), the subsystems and
    the true k and c unchanged."""
    interface, assembled = reducer.interface, reducer.assembled_model

    def with_mass(params=None, coupling="rigid"):
        rigid, joints = interface(params, coupling)
        return rigid, [dataclasses.replace(j, m=mass) for j in joints]

    reducer.interface = with_mass
    reducer.full_model = lambda params=None, coupling="rigid": assembled(params, coupling)


def coverage(n: int, extra: dict, joint_mass: float = 0.0, vary_draws: bool = False) -> int:
    """Coverage of the joint's error bars (noise-only and total) over ``n`` seed sets, and the
    share declared identifiable with the verdicts judged against noise only and against
    noise and geometry (``fbslab.joint.geometric_verdicts``). ``vary_draws``: each seed set
    draws its own believed geometries (draw seed ``10_000 + 100 i``; the run's own for i = 0),
    as independent tests would; otherwise every seed set uses the run's draws (10_000), and the
    coverage is conditional on those ten draws."""
    print(f"# joint error-bar coverage -- {machine()}")
    print("| seeds | k err % | std noise % | std geometry % | z noise | z total | m z noise | "
          "m z total | m p total | k shift / std | identifiable (noise only) | identifiable | "
          "c err % | c std noise % | c std geometry % | c z noise | c z total | "
          "k std mounts % | c std mounts % |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    base = pipeline.setup(extra or None)
    m = pipeline.stage_models(base)
    if joint_mass:
        _with_joint_mass(joint_mass)
    zt, zn, idn, idt = [], [], [], []
    czt, czn, cerr, cstd = [], [], [], []
    k_in95, c_in95, k_nu, c_nu = [], [], [], []
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n):
        cfg = {**extra, "seeds": {"A": 1 + 10 * i, "B": 2 + 10 * i, "AB": 3 + 10 * i}}
        s = pipeline.setup(cfg)
        subs = pipeline.stage_measurement(s, m)
        j = pipeline.stage_joint(s, subs, defer_warnings=True)
        pipeline.stage_geometric_uncertainty(s, subs, j,
                                             draw_seed=10_000 + (100 * i if vary_draws else 0))
        p = j.summary["pairs"][0]
        for q, acc, nus in (("k", k_in95, k_nu), ("c", c_in95, c_nu)):
            if p.get(f"{q}_U95") is not None:
                acc.append(abs(p[q] - p[f"{q}_true"]) <= p[f"{q}_U95"])
                nus.append(p.get(f"{q}_dof") or np.inf)
        v = j.estimate.verdicts[0]
        g = v.geometry or {}
        noise_only = g.get("noise_only", {}).get("identifiable", p["identifiable"])
        idn.append(bool(noise_only))
        idt.append(bool(p["identifiable"]))
        zn.append((p["k"] - p["k_true"]) / p["k_std_noise"])
        zt.append(p["k_z"])
        mz = (v.inertance_estimate / v.inertance_std
              if v.inertance_estimate is not None and v.inertance_std else float("nan"))
        czn.append((p["c"] - p["c_true"]) / p["c_std_noise"])
        czt.append((p["c"] - p["c_true"]) / p["c_std"])
        cerr.append((p["c"] - p["c_true"]) / p["c_true"])
        cstd.append(p["c_std"] / p["c_true"])
        print(f"| {1 + 10 * i},{2 + 10 * i},{3 + 10 * i} | {p['k_error_pct']:+.3f} | "
              f"{100 * p['k_std_noise'] / p['k_true']:.3f} | "
              f"{100 * p['k_std_geometry'] / p['k_true']:.3f} | {zn[-1]:+.2f} | {zt[-1]:+.2f} | "
              f"{mz:+.2f} | {g.get('inertance_z') or float('nan'):+.2f} | "
              f"{g.get('inertance_p') or float('nan'):.2g} | "
              f"{g.get('k_shift_in_std') or float('nan'):.2f} | {noise_only} | "
              f"{p['identifiable']} | {100 * cerr[-1]:+.3f} | "
              f"{100 * p['c_std_noise'] / p['c_true']:.3f} | "
              f"{100 * p['c_std_geometry'] / p['c_true']:.3f} | {czn[-1]:+.2f} | {czt[-1]:+.2f} | "
              f"{100 * p.get('k_std_mounts', float('nan')) / p['k_true']:.3f} | "
              f"{100 * p.get('c_std_mounts', float('nan')) / p['c_true']:.3f} |", flush=True)
    zt_a, zn_a = np.abs(zt), np.abs(zn)
    print(f"# |z| <= 2: total {np.mean(zt_a <= 2):.0%} (RMS z {np.sqrt(np.mean(np.square(zt))):.2f}),"
          f" noise only {np.mean(zn_a <= 2):.0%} (RMS z {np.sqrt(np.mean(np.square(zn))):.2f})")
    print(f"# identifiable: {np.mean(idt):.0%} judged against noise and geometry, "
          f"{np.mean(idn):.0%} against noise only")
    czt_a, czn_a = np.abs(czt), np.abs(czn)
    # the scatter of c over its stated total std: for right error bars (n-1) ratio^2 is about
    # chi-square(n-1) (Gaussian errors), its 2.5 and 97.5 % points are printed with it
    ratio = float(np.std(cerr, ddof=1) / np.sqrt(np.mean(np.square(cstd))))
    lo, hi = (float(np.sqrt(stats.chi2.ppf(q, n - 1) / (n - 1))) for q in (0.025, 0.975))
    print(f"# c |z| <= 2: total {np.mean(czt_a <= 2):.0%} (RMS z "
          f"{np.sqrt(np.mean(np.square(czt))):.2f}), noise only {np.mean(czn_a <= 2):.0%} (RMS z "
          f"{np.sqrt(np.mean(np.square(czn))):.2f}); mean error {100 * np.mean(cerr):+.3f} % "
          f"(+- {100 * np.std(cerr, ddof=1) / np.sqrt(n):.3f}), scatter / stated total std "
          f"{ratio:.2f} (95 % range for right error bars {lo:.2f}-{hi:.2f})")
    if k_in95:
        draws = "varied per seed set" if vary_draws else "the run's own for every seed set"
        print(f"# within the expanded uncertainty U95 = t_0.975(nu_eff) std (Welch-Satterthwaite"
              f" dof, median k {np.median(k_nu):.1f}, c {np.median(c_nu):.1f}): k "
              f"{np.mean(k_in95):.0%}, c {np.mean(c_in95):.0%} (95 % expected; draws {draws})")
    print(f"# {n} seed sets: {time.perf_counter() - t0:.0f} s wall, "
          f"{time.process_time() - c0:.0f} s CPU")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--scenarios", default=None,
                    help="comma-separated substrings of scenario names (default: all)")
    ap.add_argument("--seeds", type=int, default=1, help="noise/geometry seed sets (offsets 0..N-1)")
    ap.add_argument("--bench", default="",
                    help="a named bench of data/vpt.toml ([benches.NAME], e.g. issue) as the "
                         "starting errors instead of [errors]")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="factor on the default geometric error stds (positions, orientations)")
    ap.add_argument("--draws", type=int, default=0,
                    help="geometry draws propagating the position/orientation uncertainty into "
                         "the joint's k error bar (k_geo_std_%%, k_z_total); 0: off, else >= 2")
    ap.add_argument("--scales", default="",
                    help="comma-separated factors: extra all-errors scenarios with the geometric "
                         "error stds scaled (e.g. 0.5,0.25,0.1)")
    ap.add_argument("--coverage", type=int, default=0,
                    help="coverage of the run's joint error bars over N seed sets (see above)")
    ap.add_argument("--vary-draws", action="store_true",
                    help="with --coverage: each seed set its own believed-geometry draws "
                         "(unconditional coverage; default: the run's draws for all)")
    ap.add_argument("--joint-mass", type=float, default=0.0,
                    help="with --coverage: an inertance on the joint (kg m^2), measured by the "
                         "virtual point too: the verdicts must flag it")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # fit and identifiability warnings: the table says it all
    if args.coverage:
        return coverage(args.coverage,
                        {"vpt": {"errors": _bench_table(args.bench)}} if args.bench else {},
                        joint_mass=args.joint_mass, vary_draws=args.vary_draws)
    s = pipeline.setup()
    m = pipeline.stage_models(s)
    vs = vpt.load_setup()
    if args.bench:
        if args.bench not in vs.benches:
            ap.error(f"--bench: no bench {args.bench!r} (known: {', '.join(vs.benches)})")
        vs = dataclasses.replace(vs, errors=vs.benches[args.bench])
    if args.scale != 1.0:
        e = vs.errors
        vs = dataclasses.replace(vs, errors=e.replace(
            sensor_position_std=e.sensor_position_std * args.scale,
            sensor_orientation_std=e.sensor_orientation_std * args.scale,
            impact_position_std=e.impact_position_std * args.scale,
            impact_direction_std=e.impact_direction_std * args.scale))
    sc = scenarios(vs)
    for f in [float(x) for x in args.scales.split(",") if x.strip()]:
        e = vs.errors
        sc[f"vpt, all errors, geometry x{f:g}"] = e.replace(
            sensor_position_std=e.sensor_position_std * f,
            sensor_orientation_std=e.sensor_orientation_std * f,
            impact_position_std=e.impact_position_std * f,
            impact_direction_std=e.impact_direction_std * f)
    if args.scenarios:
        keys = [k.strip() for k in args.scenarios.split(",")]
        sc = {n: e for n, e in sc.items() if any(k in n for k in keys)}
    print(f"# VPT error budget -- {machine()}")
    e = vs.errors
    print(f"# default bench errors: noise {e.noise}, sensor position {e.sensor_position_std * 1e3} mm "
          f"and orientation {np.degrees(e.sensor_orientation_std):.2f} deg, impact position "
          f"{e.impact_position_std * 1e3} mm and direction {np.degrees(e.impact_direction_std):.2f} "
          f"deg, {vs.layouts['A'].sensors[0].mass * 1e3:g} g sensors (mass loading "
          f"{e.mass_loading}, decoupled {vs.decouple_sensor_mass}), local mounts "
          f"{e.flexibility_hz} Hz +- {e.flexibility_scatter:.0%}")
    cols = ["iface_rms_%", "thth_rms_%", "cons_A", "cons_B", "f_err_%", "modes", "FRAC_min",
            "FRAC_min_kramer", "k_err_%", "k_z", "k_geo_std_%", "k_z_total"]
    print("| scenario | seed | " + " | ".join(cols) + " | s |")
    print("|---" * (len(cols) + 3) + "|")
    table = []
    last = None
    for name, errors in sc.items():
        for off in range(args.seeds):
            t = time.perf_counter()
            row, res = run_scenario(s, m, vs, errors, off, args.draws)
            dt = time.perf_counter() - t
            row = {"scenario": name, "seed_offset": off, **row, "seconds": dt}
            table.append(row)
            if name == "vpt, all errors" and off == 0:
                last = res
            cells = []
            for c in cols:
                v = row[c]
                cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
            print(f"| {name} | +{off} | " + " | ".join(cells) + f" | {dt:.1f} |", flush=True)
    if args.out:
        import pandas as pd

        from fbslab.plot.vpt import consistency_figure, layout_figure, save_figure

        args.out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(table).to_csv(args.out / "budget.csv", index=False)
        (args.out / "budget.json").write_text(json.dumps(table, indent=1, default=float))
        hubs = [vs.hubs["A"], vs.hubs["B"]]
        lays = [vs.layouts["A"], vs.layouts["B"]]
        true = [last["A"].true_layouts["A"], last["B"].true_layouts["B"]] if last else None
        save_figure(layout_figure(hubs, lays, true), args.out / "vpt_layout.png")
        if last:
            cons = {**last["A"].consistency, **last["B"].consistency}
            thr = {**last["A"].thresholds, **last["B"].thresholds}
            save_figure(consistency_figure(cons, thr), args.out / "vpt_consistency.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
