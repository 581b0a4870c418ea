"""Model updating from noisy *fitted* modes: do the reported standard errors cover the truth?

The experiment, per seed (issue 15's "from noisy fitted modes, the truth inside 2 reported
standard errors in >= 90 % of seeds"):

1. a grounded spring-mass network with known masses and springs, measured in two
   configurations (as built, and with a known 0.5 kg added at DOF 2: the classic
   mass-modification test, which gives twice the frequencies for the same stiffnesses), each
   with classical (modal) damping of 2 % so that the fitted undamped frequencies
   ``|lambda_r| / 2 pi`` are exactly the eigenfrequencies of ``K phi = lambda M phi`` (the
   model form is exact);
2. FRFs "measured" by :func:`fbslab.virtual.measure` (receptance, every DOF's response to a
   force at DOF 0, so the shapes are scaled from the driving point) with 1 % noise
   (:class:`fbslab.virtual.RelativeRMSNoise`: complex Gaussian, std 1 % of each FRF's RMS);
3. modes fitted by :func:`fbslab.modal.fit` (no human in the loop) with their own standard
   errors ``natural_frequencies_std_hz`` (:mod:`fbslab.modal.uncertainty`);
4. the stiffnesses (masses known) updated from a random start within +-30 % of the truth by
   :func:`fbslab.updating.update`, the fitted modes paired by MAC with the model's
   (:meth:`fbslab.updating.ModalTarget.from_modal_model`), weighted by the fit's standard
   errors;
5. ``z = (ln p_updated - ln p_true) / std(ln p)`` per parameter.

Printed: per parameter and overall, the share of (seed, parameter) with ``|z| < 1`` and
``|z| < 2`` (68.3 % and 95.4 % expected), the mean, standard deviation and quantiles of z
and their histogram against the standard normal; per seed, the
share of seeds whose whole parameter vector lies inside the reported covariance's 95.45 %
ellipsoid (Mahalanobis distance, chi-square with n_p degrees of freedom); the same
with the covariance scaled by the reduced chi-square (``update(scale_covariance=True)``);
the mean reduced chi-square and the share of p-values below 5 %; and, per fitted mode, the
scatter of the fitted frequency over the seeds against the mean reported standard error.
A seed whose fit misses a mode or whose update fails counts as a miss (not dropped).

``--damping discrete`` replaces the classical damping by dampers on three springs: the
fitted ``|lambda_r|`` then differ from the undamped eigenfrequencies by about ``zeta^2``
(1e-5..4e-4 here), far more than the fit's errors (about 1e-5): a model-form error the
(K, M) family cannot represent, which ``--model-rel-std`` adds to the weights in quadrature.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/updating_coverage.py [--seeds 100] [--case six|three]
        [--damping modal|discrete] [--model-rel-std 4e-4]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.stats

from fbslab import virtual
from fbslab.errors import FitError, ValidationError
from fbslab.modal import fit
from fbslab.models import spring_network
from fbslab.updating import ModalTarget, ModelFamily, Parameter, network_family, update

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine  # noqa: E402

#: The networks: masses (kg), springs (a, b, k N/m), grounding springs (a, k N/m).
CASES = {
    "six": dict(masses=[1.0, 1.5, 0.8, 1.2, 2.0, 1.1],
                springs=[(0, 1, 3e4), (1, 2, 5e4), (2, 3, 2e4), (3, 4, 4e4), (4, 5, 6e4),
                         (1, 4, 1.5e4)],
                ground=[(0, 8e4), (5, 3e4)], fmax=80.0),
    "three": dict(masses=[1.0, 1.4, 0.8], springs=[(0, 1, 3e4), (1, 2, 5e4)],
                  ground=[(0, 8e4), (2, 2e4)], fmax=70.0),
}
ADDED_MASS = 0.5  # kg at DOF 2 in the second configuration
ZETA = 0.02
DF = 0.1  # Hz
NOISE = 0.01
DISCRETE_C = 5.0  # N s/m, dampers of the "discrete" variant


def family(case: dict) -> ModelFamily:
    """The updating family: the two configurations of the network (K and M only matter)."""
    base = network_family(case["masses"], case["springs"], case["ground"])

    def build(values):
        m = base.models(values)["model"]
        return {"base": m, "added": m.with_element(["x2"], M=[[ADDED_MASS]])}

    return ModelFamily(build, list(base.parameters.values()), name="network")


def truth(case: dict, damping: str = "modal") -> dict:
    """The 'real structures': the same networks with classical damping (``"modal"``: 2 % on
    every mode), or with dampers of DISCRETE_C N s/m on the first three springs
    (``"discrete"``: non-classical, the fitted |lambda| / 2 pi differ from the (K, M)
    eigenfrequencies by a relative amount of order zeta^2: a model-form error)."""
    m = list(case["masses"])
    madd = m.copy()
    madd[2] += ADDED_MASS
    if damping == "modal":
        return {key: spring_network(ms, case["springs"], ground=case["ground"],
                                    damping_ratio=ZETA, name=f"network {key}")
                for key, ms in (("base", m), ("added", madd))}
    springs = [(*s, DISCRETE_C if k < 3 else 0.0) for k, s in enumerate(case["springs"])]
    return {key: spring_network(ms, springs, ground=case["ground"], name=f"network {key}")
            for key, ms in (("base", m), ("added", madd))}


def one_seed(case: dict, seed: int, fam: ModelFamily, names: list[str],
             damping: str = "modal", model_rel_std: float = 0.0) -> dict:
    """Measure, fit and update once; z-scores (NaN when a step fails) and diagnostics."""
    true = fam.defaults()
    freq = virtual.frequency_grid(0.0, case["fmax"], DF)
    targets, fitted = [], {}
    out: dict = {"seed": seed, "failure": ""}
    try:
        for key, m in truth(case, damping).items():
            H = virtual.measure(m, freq, outputs=m.labels, inputs=["x0"],
                                noise=virtual.RelativeRMSNoise(NOISE), seed=seed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mm = fit(H, band=(2.0, case["fmax"] - 2.0))
            fitted[key] = (mm.frequencies_hz, mm.natural_frequencies_std_hz)
            targets.append(ModalTarget.from_modal_model(mm, key, pairing="mac",
                                                        model_rel_std=model_rel_std))
        rng = np.random.default_rng([seed, 15])
        start = [Parameter(n, true[n] * math.exp(rng.uniform(math.log(0.7), math.log(1.3))))
                 for n in names]
        res = update(fam, targets, start)
        scaled = update(fam, targets, start, scale_covariance=True)
    except (FitError, ValidationError) as exc:
        out["failure"] = str(exc)[:120]
        for n in names:
            out[f"z:{n}"] = out[f"zs:{n}"] = math.nan
        out["fitted"] = fitted
        out["mahalanobis2"] = math.nan
        return out
    d_all = np.array([math.log(res.values[n] / true[n]) for n in names])
    out["mahalanobis2"] = float(d_all @ np.linalg.solve(res.covariance, d_all))
    for n in names:
        d = math.log(res.values[n] / true[n])
        out[f"z:{n}"] = d / (res.std[n] / res.values[n])
        out[f"zs:{n}"] = d / (scaled.std[n] / scaled.values[n])
        out[f"rel_std:{n}"] = res.std[n] / res.values[n]
    out.update(reduced_chi2=res.reduced_chi2, p_value=res.chi2_p_value, dof=res.dof,
               success=res.success, fitted=fitted)
    return out


def coverage_table(rows: list[dict], names: list[str], prefix: str) -> pd.DataFrame:
    """Per parameter: share within 1 and 2 std (a failed seed is a miss), z mean and std."""
    tab = []
    allz = []
    for n in [*names, "all"]:
        z = (np.array(allz) if n == "all" else
             np.array([r[f"{prefix}:{n}"] for r in rows], float))
        if n != "all":
            allz.extend(z.tolist())
        ok = np.isfinite(z)
        tab.append({"parameter": n, "cases": z.size,
                    "within_1_std_pct": 100 * np.mean(ok & (np.abs(np.nan_to_num(z)) < 1)),
                    "within_2_std_pct": 100 * np.mean(ok & (np.abs(np.nan_to_num(z)) < 2)),
                    "z_mean": float(np.mean(z[ok])), "z_std": float(np.std(z[ok])),
                    "z_q05": float(np.quantile(z[ok], 0.05)),
                    "z_median": float(np.median(z[ok])),
                    "z_q95": float(np.quantile(z[ok], 0.95)),
                    "z_max_abs": float(np.max(np.abs(z[ok])))})
    return pd.DataFrame(tab).set_index("parameter")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--case", choices=sorted(CASES), default="six")
    ap.add_argument("--damping", choices=["modal", "discrete"], default="modal",
                    help="classical 2 %% modal damping (exact model form, default) or "
                         "dampers on three springs (non-classical: a model-form error)")
    ap.add_argument("--model-rel-std", type=float, default=0.0,
                    help="relative model-form std added in quadrature to the fit's errors")
    args = ap.parse_args(argv)
    case = CASES[args.case]
    fam = family(case)
    names = [n for n in fam.names if not n.startswith("m")]
    print(f"# {machine()}")
    print(f"# case {args.case}: {len(case['masses'])} DOFs, two configurations, stiffnesses "
          f"{', '.join(names)} updated; noise {100 * NOISE:g} % RMS, df {DF:g} Hz, "
          f"{args.seeds} seeds; damping "
          + (f"modal zeta {ZETA:g}" if args.damping == "modal" else
             f"discrete {DISCRETE_C:g} N s/m on 3 springs")
          + f", model_rel_std {args.model_rel_std:g}")
    t0 = time.perf_counter()
    rows = [one_seed(case, s, fam, names, args.damping, args.model_rel_std)
            for s in range(args.seeds)]
    wall = time.perf_counter() - t0
    fails = [r for r in rows if r["failure"]]
    pd.set_option("display.width", 140)
    print(f"\n## coverage, reported standard errors (covariance not scaled); "
          f"{len(fails)} failed seed(s) counted as misses")
    print(coverage_table(rows, names, "z").round(3).to_string())
    z_all = np.array([r[f"z:{n}"] for r in rows for n in names], float)
    z_all = z_all[np.isfinite(z_all)]
    edges = np.arange(-4.0, 4.01, 0.5)
    counts, _ = np.histogram(np.clip(z_all, -3.99, 3.99), edges)
    expect = z_all.size * np.diff(scipy.stats.norm.cdf(np.r_[-np.inf, edges[1:-1], np.inf]))
    print("\nz histogram (all parameters; |z| > 4 counted in the end bins), against N(0, 1):")
    for a, c, e in zip(edges[:-1], counts, expect):
        bar = "#" * int(round(200 * c / max(z_all.size, 1)))
        print(f"  [{a:+.1f}, {a + 0.5:+.1f})  {c:4d}  (expected {e:6.1f})  {bar}")
    print("\n## coverage, covariance scaled by the reduced chi-square (Birge ratio)")
    print(coverage_table(rows, names, "zs").round(3).to_string())
    ok = [r for r in rows if not r["failure"]]
    red = np.array([r["reduced_chi2"] for r in ok])
    pv = np.array([r["p_value"] for r in ok])
    dof = ok[0]["dof"] if ok else 0
    print(f"\n## chi-square: dof {dof}, mean reduced chi2 {red.mean():.3f} (expected 1), "
          f"median {np.median(red):.3f}; p < 0.05 in {100 * np.mean(pv < 0.05):.1f} % "
          f"(expected 5 %)")
    # per seed: the whole parameter vector inside the reported covariance's 2-sigma ellipsoid
    q = scipy.stats.chi2.ppf(scipy.stats.chi2.cdf(4.0, 1), len(names))
    d2 = np.array([r["mahalanobis2"] for r in rows])
    every = np.array([all(abs(r[f"z:{n}"]) < 2 for n in names) for r in rows])
    print(f"per seed: truth inside the joint 95.45 % ellipsoid of the reported covariance "
          f"(Mahalanobis^2 < {q:.2f}, chi2({len(names)})) in {100 * np.mean(d2 < q):.1f} % of "
          f"seeds (expected 95.45 %); mean Mahalanobis^2 {np.nanmean(d2):.2f} (expected "
          f"{len(names)}); every parameter within 2 std in {100 * np.mean(every):.1f} % "
          f"(expected about {100 * 0.9545 ** len(names):.0f} % if independent)")
    rel = np.array([[r[f"rel_std:{n}"] for n in names] for r in ok])
    print("median relative std of the parameters: "
          + ", ".join(f"{n} {v:.2e}" for n, v in zip(names, np.median(rel, axis=0))))
    # the fit's own standard errors against the scatter over the seeds
    tr = truth(case, args.damping)
    print("\n## fitted frequencies: scatter over the seeds vs the reported standard error")
    lines = []
    for key, m in tr.items():
        f0 = m.normal_modes()[0]
        f0 = f0[f0 > 0]
        F = np.array([r["fitted"][key][0] for r in rows
                      if key in r["fitted"] and r["fitted"][key][0].size == f0.size])
        S = np.array([r["fitted"][key][1] for r in rows
                      if key in r["fitted"] and r["fitted"][key][0].size == f0.size])
        for j in range(f0.size):
            lines.append({"config": key, "mode": j + 1, "true_hz": f0[j],
                          "bias_over_std": float(np.mean(F[:, j] - f0[j]) / np.mean(S[:, j])),
                          "scatter_hz": float(np.std(F[:, j] - f0[j])),
                          "mean_reported_std_hz": float(np.mean(S[:, j])),
                          "ratio": float(np.std(F[:, j] - f0[j]) / np.mean(S[:, j]))})
    print(pd.DataFrame(lines).to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    for r in fails:
        print(f"failed seed {r['seed']}: {r['failure']}")
    print(f"\nwall {wall:.0f} s ({wall / max(args.seeds, 1):.2f} s per seed: two fits, two "
          "updates)")
    cov2 = coverage_table(rows, names, "z").loc["all", "within_2_std_pct"]
    print(f"RESULT truth within 2 reported std: {cov2:.1f} % of {args.seeds * len(names)} "
          f"(seed, parameter) cases ({'pass' if cov2 >= 90 else 'FAIL'}: >= 90 % required)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
