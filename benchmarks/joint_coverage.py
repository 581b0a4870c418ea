"""Joint identification: accuracy, error-bar coverage and the stiffness sweep.

Prints, side by side with the baseline (a plain unweighted least-squares fit of the in-situ
``Z_J`` over the lines, the estimator that lands 10-15 % off in k under 1 % noise):

1. noise-free accuracy of every method (reducer Kramer and Nelson-Crandall couplings, random
   spring-mass networks joined by three spring-dampers);
2. 1 % noise on every FRF (subsystems and assembly): mean and RMS relative error of k and c,
   mean stated standard error and the coverage of the 95 % interval ``|err| < 1.96 se`` over
   many seeds, per method (the extended method gets every DOF measured: the coupled FRFs at
   all DOFs, the subsystems' responses at all DOFs to interface excitation; the others only
   the interface blocks);
3. errors in variables: classical model updating (subsystem FRFs taken as exact) against the
   maximum-likelihood forward fit with profile and parametric-bootstrap standard errors;
4. the stiffness sweep of the Kramer coupling (k_theta = 1e3 .. 1e7 N m/rad, the paper's cases
   1-3 are 1e4, 5e4, 5e5) with the conditioning of each direct method and the sensitivity of
   the coupled FRF to k;
5. the information limit when the noise is 1 % of the *receptance* RMS of free-free subsystems;
6. the coverage table of the error bars on hard cases (``--coverage``: only this table): random
   networks joined by three spring-dampers, noise on every FRF, per case the share of
   (seed, pair) with the truth within 1 and 2 standard errors among the pairs declared
   identifiable, the share declared not identifiable, and the median ``|error| / std``;
   "pass" when the truth is within 2 std or the pair is declared not identifiable in
   >= 90 % of them (issue 10's acceptance).

Noise: :class:`fbslab.virtual.RelativeRMSNoise` (std = 1 % of each FRF's RMS over its lines).
The reducer is measured as accelerance (accelerometers; the receptance RMS of a free-free
stage is dominated by its rigid-body line at the lowest frequency, see section 5), on the
pipeline's grid 2-4000 Hz, df = 2 Hz; the grounded networks as receptance, 0.25-300 Hz.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/joint_coverage.py [--seeds N] [--quick]
    OMP_NUM_THREADS=1 python benchmarks/joint_coverage.py --coverage [--seeds 50]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from fbslab import virtual
from fbslab.joint import ALL_METHODS, identify_joint
from fbslab.joint.forward import couple_interface
from fbslab.joint.methods import direct
from fbslab.joint.problem import prepare
from fbslab.models import joined_networks, reducer

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _util import machine  # noqa: E402

REDUCER_GRID = np.arange(2.0, 4000.0 + 1, 2.0)
NETWORK_GRID = np.arange(0.25, 300.0 + 1e-9, 0.25)


# ============================================================================ cases
def reducer_case(coupling: str, k_theta: float | None = None):
    over = {}
    if k_theta is not None:
        over = {"coupling": {"kramer": {"k_theta": k_theta, "c_theta": 5e-6 * k_theta}}}
    return reducer.joint_case(reducer.load_parameters(overrides=over), coupling)


def measure(case, freq, level, seed, quantity, internal=False):
    """Coupled FRFs at the interface (or at every DOF), subsystem FRFs excited at the
    interface with responses at the interface (or at every DOF)."""
    A, B, F, J = case
    a, b = [j.a for j in J], [j.b for j in J]
    noise = virtual.RelativeRMSNoise(level) if level else None
    co = None if internal else a + b
    return (virtual.measure(F, freq, co, co, noise, seed=seed, quantity=quantity),
            virtual.measure(A, freq, None if internal else a, a, noise, seed=seed,
                            quantity=quantity),
            virtual.measure(B, freq, None if internal else b, b, noise, seed=seed,
                            quantity=quantity))


def run_method(case, freq, level, seed, quantity, method, cache, **kw):
    """Identify with ``method``; the extended method gets the internal DOFs measured too."""
    key = method == "extended"
    if key not in cache:
        cache[key] = measure(case, freq, level, seed, quantity, internal=key)
    YC, YA, YB = cache[key]
    return identify(YC, YA, YB, case[3], method, **kw)


def baseline(YC, YA, YB, J):
    """Plain fit: in-situ Z_J on every line, unweighted least squares (no variance, no
    robustness)."""
    data = prepare(YC, [YA, YB], [(j.a, j.b) for j in J])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        de = direct(data, "in-situ")
    n = len(J)
    w = data.omega
    k, c = [], []
    for i in range(n):
        z = de.Z[:, i, i]
        ok = np.isfinite(z)
        k.append(np.mean(z[ok].real))
        c.append(np.sum(w[ok] * z[ok].imag) / np.sum(w[ok] ** 2))
    return np.array(k), np.array(c)


def identify(YC, YA, YB, J, method, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return identify_joint(YC, [YA, YB], [(j.a, j.b) for j in J], method=method, **kw)


# ============================================================================ tables
def fmt_row(cells, widths):
    return "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))


def table_noise_free() -> None:
    print("\n1. Noise-free: largest relative error of k and c over the pairs")
    cases = [("reducer Kramer", reducer_case("kramer"), REDUCER_GRID),
             ("reducer Nelson-Crandall", reducer_case("nelson-crandall"), REDUCER_GRID)]
    cases += [(f"network {s}", joined_networks(6, seed=s), NETWORK_GRID) for s in range(3)]
    widths = [24, 11] + [19] * len(ALL_METHODS)
    print(fmt_row(["case", "baseline k"] + [f"{m} k / c" for m in ALL_METHODS], widths))
    for name, case, freq in cases:
        cache: dict = {}
        YC, YA, YB = measure(case, freq, 0.0, 0, "receptance")
        J = case[3]
        kt = np.array([j.k for j in J])
        ct = np.array([j.c for j in J])
        kb, _ = baseline(YC, YA, YB, J)
        cells = [name, f"{np.max(np.abs(kb / kt - 1)):.1e}"]
        for m in ALL_METHODS:
            e = run_method(case, freq, 0.0, 0, "receptance", m, cache)
            cells.append(f"{np.max(np.abs(e.k / kt - 1)):.1e} / "
                         f"{np.max(np.abs(e.c / ct - 1)):.1e}")
        print(fmt_row(cells, widths))


def _stats(err: np.ndarray, se: np.ndarray) -> str:
    return (f"{np.mean(err) * 100:+6.2f} {np.sqrt(np.mean(err**2)) * 100:6.2f} "
            f"{np.mean(se) * 100:6.2f} {np.mean(np.abs(err) < 1.96 * se) * 100:4.0f}%")


def print_coverage(results: dict[str, list], n_pairs: int, label: str, width: int,
                   seconds: dict[str, float] | None = None) -> None:
    """Rows per estimator and pair: mean error, RMS error, mean stated se and coverage of k
    and c. ``results[name]`` holds one ``(k err, c err, k se, c se)`` tuple of arrays (n_pairs,)
    per seed; ``seconds[name]``, the mean time per fit, adds a column."""
    cols = [label, "pair", "k: mean   rms     se  cover", "c: mean   rms     se  cover"]
    widths = [width, 4, 28, 28]
    if seconds is not None:
        cols, widths = cols + ["s/fit"], widths + [6]
    print("  " + fmt_row(cols, widths))
    for name, rows in results.items():
        ek, ec, sk, sc = (np.array(x) for x in zip(*rows))  # each (seeds, n_pairs)
        for p in range(n_pairs):
            cells = [name if p == 0 else "", p, _stats(ek[:, p], sk[:, p]),
                     _stats(ec[:, p], sc[:, p])]
            if seconds is not None:
                cells.append(f"{seconds[name]:.2f}" if name in seconds and p == 0 else "")
            print("  " + fmt_row(cells, widths))


def table_noise(seeds: int) -> None:
    print(f"\n2. 1 % noise on every FRF, {seeds} seeds. Per pair: mean error %, RMS error %, "
          "mean stated se %, coverage of |err| < 1.96 se")
    cases = [("reducer Kramer (accel.)", reducer_case("kramer"), REDUCER_GRID, "accelerance"),
             ("reducer N-C (accel.)", reducer_case("nelson-crandall"), REDUCER_GRID,
              "accelerance"),
             ("network 0 (recept.)", joined_networks(6, seed=0), NETWORK_GRID, "receptance"),
             ("network 1 (recept.)", joined_networks(6, seed=1), NETWORK_GRID, "receptance"),
             ("network 2 (recept.)", joined_networks(6, seed=2), NETWORK_GRID, "receptance")]
    for name, case, freq, qty in cases:
        J = case[3]
        kt = np.array([j.k for j in J])
        ct = np.array([j.c for j in J])
        res: dict[str, list] = {m: [] for m in ("baseline",) + ALL_METHODS}
        times: dict[str, float] = {m: 0.0 for m in ALL_METHODS}
        for s in range(seeds):
            cache: dict = {}
            YC, YA, YB = cache[False] = measure(case, freq, 0.01, s, qty)
            kb, cb = baseline(YC, YA, YB, J)
            res["baseline"].append((kb / kt - 1, cb / ct - 1, np.zeros(len(J)), np.zeros(len(J))))
            for m in ALL_METHODS:
                t0 = time.perf_counter()
                e = run_method(case, freq, 0.01, s, qty, m, cache)
                times[m] += time.perf_counter() - t0
                res[m].append((e.k / kt - 1, e.c / ct - 1, e.k_std / kt, e.c_std / ct))
        print(f"\n  {name}: pairs " + ", ".join(f"{j.a}={j.b}" for j in J))
        print_coverage(res, len(J), "method", 11, {m: t / seeds for m, t in times.items()})


def table_eiv(seeds: int, nboot: int) -> None:
    print(f"\n3. Errors in variables (network 0, 1 % receptance noise, {seeds} seeds): which "
          "standard errors cover?")
    case = joined_networks(6, seed=0)
    J = case[3]
    kt = np.array([j.k for j in J])
    ct = np.array([j.c for j in J])
    rows: dict[str, list] = {"classical updating (eiv=False)": [], "ML forward, profile se": [],
                             f"ML forward, bootstrap se ({nboot})": []}
    for s in range(seeds):
        YC, YA, YB = measure(case, NETWORK_GRID, 0.01, s, "receptance")
        e0 = identify(YC, YA, YB, J, "forward", eiv=False)
        rows["classical updating (eiv=False)"].append(
            (e0.k / kt - 1, e0.c / ct - 1, e0.k_std / kt, e0.c_std / ct))
        e1 = identify(YC, YA, YB, J, "forward", bootstrap=nboot, seed=s)
        rows["ML forward, profile se"].append(
            (e1.k / kt - 1, e1.c / ct - 1, e1.k_std / kt, e1.c_std / ct))
        bs = e1.info.bootstrap.std
        rows[f"ML forward, bootstrap se ({nboot})"].append(
            (e1.k / kt - 1, e1.c / ct - 1, bs["k"] / kt, bs["c"] / ct))
    print_coverage(rows, len(J), "estimator / error bars", 34)


def _sensitivity(case, freq, k_theta) -> tuple[float, float]:
    """Largest relative change of the coupled interface receptance per relative change of k,
    ``max_f ||dY_C/d ln k|| / ||Y_C||``, and per relative change of c."""
    A, B, F, J = case
    a, b = [j.a for j in J], [j.b for j in J]
    Y = np.zeros((freq.size, 2, 2), complex)
    Y[:, :1, :1] = A.frf(freq, a, a).data
    Y[:, 1:, 1:] = B.frf(freq, b, b).data
    w = 2 * np.pi * freq
    c = J[0].c
    YC = couple_interface(Y, (k_theta + 1j * w * c)[:, None, None])
    h = 1e-6
    dk = couple_interface(Y, (k_theta * (1 + h) + 1j * w * c)[:, None, None]) - YC
    dc = couple_interface(Y, (k_theta + 1j * w * c * (1 + h))[:, None, None]) - YC
    nrm = np.linalg.norm(YC, axis=(1, 2))
    return (float(np.max(np.linalg.norm(dk, axis=(1, 2)) / nrm) / h),
            float(np.max(np.linalg.norm(dc, axis=(1, 2)) / nrm) / h))


def table_sweep(seeds: int) -> None:
    print(f"\n4. Stiffness sweep, reducer Kramer coupling, 1 % accelerance noise, {seeds} "
          "seeds (c_theta = 5e-6 k_theta)")
    print("   first coupled elastic mode f1; S_k, S_c = max_f ||dY_C/d ln k|| / ||Y_C|| "
          "(likewise c); per method: RMS error % of k | c, and mean se % (in brackets);")
    print("   cond = median / max over the band of the direct method's error amplification")
    ks = [1e3, 1e4, 5e4, 5e5, 1e6, 1e7]
    methods = ALL_METHODS
    widths = [8, 8, 8, 8] + [33] * len(methods)
    print(fmt_row(["k_theta", "f1 [Hz]", "S_k", "S_c"] + list(methods), widths))
    for k in ks:
        case = reducer_case("kramer", k)
        f1 = case[2].modes().natural_frequencies_hz[1]
        sk, sc = _sensitivity(case, REDUCER_GRID, k)
        cells = [f"{k:.0e}", f"{f1:.1f}", f"{sk:.2g}", f"{sc:.2g}"]
        errs: dict[str, list] = {m: [] for m in methods}
        conds: dict[str, list] = {m: [] for m in methods}
        fails: dict[str, int] = {m: 0 for m in methods}
        for s in range(seeds):
            cache: dict = {}
            for m in methods:
                try:
                    e = run_method(case, REDUCER_GRID, 0.01, s, "accelerance", m, cache)
                except Exception:  # noqa: BLE001 - a failing method is a result here
                    fails[m] += 1
                    continue
                errs[m].append((e.k[0] / k - 1, e.c[0] / case[3][0].c - 1,
                                e.k_std[0] / k, e.c_std[0] / case[3][0].c))
                good = np.isfinite(e.cond)
                conds[m].append((np.median(e.cond[good]), np.max(e.cond[good])))
        for m in methods:
            if not errs[m]:
                cells.append(f"failed ({fails[m]})")
                continue
            E = np.array(errs[m])
            C = np.array(conds[m])
            rk, rc = np.sqrt(np.mean(E[:, 0] ** 2)) * 100, np.sqrt(np.mean(E[:, 1] ** 2)) * 100
            cells.append(f"{rk:.2g}({np.mean(E[:, 2]) * 100:.2g}) | {rc:.2g}"
                         f"({np.mean(E[:, 3]) * 100:.2g}) c{np.median(C[:, 0]):.0e}/"
                         f"{np.max(C[:, 1]):.0e}" + (f" !{fails[m]}" if fails[m] else ""))
        print(fmt_row(cells, widths))


def table_receptance_limit(seeds: int) -> None:
    print("\n5. Information limit: noise at 1 % of the receptance RMS over 2-4000 Hz (free-free "
          "reducer, Kramer): forward fit")
    case = reducer_case("kramer")
    J = case[3]
    for s in range(seeds):
        YC, YA, YB = measure(case, REDUCER_GRID, 0.01, s, "receptance")
        A = case[0]
        H = A.frf(REDUCER_GRID, [J[0].a], [J[0].a]).data[:, 0, 0]
        snr = np.abs(H[np.argmin(np.abs(REDUCER_GRID - 284))]) / (
            0.01 * np.sqrt(np.mean(np.abs(H) ** 2)))
        try:
            e = identify(YC, YA, YB, J, "forward")
            print(f"   seed {s}: k = {e.k[0]:.4g} +- {e.k_std[0]:.2g} (true {J[0].k:g}), "
                  f"c = {e.c[0]:.3g} +- {e.c_std[0]:.2g} (true {J[0].c:g}); SNR of Y_A at the "
                  f"first coupled mode {snr:.2f}")
        except Exception as exc:  # noqa: BLE001
            print(f"   seed {s}: {type(exc).__name__}: {exc}")


COVERAGE_GRID = np.arange(0.5, 200.0 + 1e-9, 1.0)   # Hz, 200 lines


def coverage_cases():
    """(name, case, level, model, pairs scored) of the coverage table.

    ``joined_networks(6, seed=0)``: springs 1e4-1e5 N/m, joints 1e4-1e5 N/m. The hard cases
    change the first joint (A.5=B.2): 30 x the stiffest spring (3e6 N/m), 1/100 of the
    softest (100 N/m), 1/10^4 of the softest (1 N/m, barely any effect), and an inertance of
    0.02 kg or 0.002 kg on every joint (fitted kc, and with model="auto"; noise-free, 0.002
    kg biases k by 0.4-1.2 %)."""
    from fbslab import Joint, assemble
    from fbslab.models.assembly import JointCase

    A, B, _, J = joined_networks(6, seed=0)

    def with_joints(joints):
        return JointCase(A, B, assemble([A, B], joints=joints), joints)

    def first(k):
        return with_joints([Joint(J[0].a, J[0].b, k=k, c=J[0].c)] + list(J[1:]))

    mass = with_joints([Joint(j.a, j.b, k=j.k, c=j.c, m=0.02) for j in J])
    light = with_joints([Joint(j.a, j.b, k=j.k, c=j.c, m=0.002) for j in J])
    base = with_joints(list(J))
    return [
        ("easy, 1 % noise", base, 0.01, "kc", None),
        ("easy, 5 % noise", base, 0.05, "kc", None),
        ("stiff joint 30x, 1 %", first(3e6), 0.01, "kc", [0]),
        ("soft joint 1/100, 1 %", first(1e2), 0.01, "kc", [0]),
        ("soft joint 1/1e4, 1 %", first(1.0), 0.01, "kc", [0]),
        ("mass 0.02 kg fitted kc, 1 %", mass, 0.01, "kc", None),
        ("mass 0.02 kg, model auto, 1 %", mass, 0.01, "auto", None),
        ("mass 0.002 kg fitted kc, 1 %", light, 0.01, "kc", None),
        ("mass 0.002 kg, model auto, 1 %", light, 0.01, "auto", None),
    ]


def table_coverage(seeds: int) -> None:
    print(f"\n6. Coverage of the error bars, {seeds} seeds per case, noise on every FRF "
          f"(receptance, {COVERAGE_GRID.size} lines {COVERAGE_GRID[0]:g}-{COVERAGE_GRID[-1]:g} "
          "Hz), forward method")
    cols = ["case", "n", "k in 1 std", "k in 2 std", "not ident.", "med |err|/std",
            "c in 2 std", "pass", "s/fit"]
    widths = [31, 4, 10, 10, 10, 13, 10, 5, 6]
    print("  " + fmt_row(cols, widths))
    for name, case, level, model, scored in coverage_cases():
        J = case[3]
        kt = np.array([j.k for j in J])
        ct = np.array([j.c for j in J])
        idx = list(range(len(J))) if scored is None else scored
        zk, zc, ident = [], [], []
        t = 0.0
        for s in range(seeds):
            A, B, F, _ = case
            a, b = [j.a for j in J], [j.b for j in J]
            noise = virtual.RelativeRMSNoise(level)
            YC = virtual.measure(F, COVERAGE_GRID, a + b, a + b, noise, seed=s)
            YA = virtual.measure(A, COVERAGE_GRID, a, a, noise, seed=10_000 + s)
            YB = virtual.measure(B, COVERAGE_GRID, b, b, noise, seed=20_000 + s)
            t0 = time.perf_counter()
            e = identify(YC, YA, YB, J, "forward", model=model)
            t += time.perf_counter() - t0
            with np.errstate(divide="ignore", invalid="ignore"):
                zk.append(np.abs(e.k - kt)[idx] / e.k_std[idx])
                zc.append(np.abs(e.c - ct)[idx] / e.c_std[idx])
            ident.append(e.identifiable[idx])
        zk, zc, ident = (np.concatenate(x) for x in (zk, zc, ident))
        zk = np.where(np.isfinite(zk), zk, np.inf)
        ok = ident
        n = zk.size

        def share(mask):
            return f"{100 * np.mean(mask):.0f} %" if mask.size else "-"

        good = (~ident) | (zk < 2)
        print("  " + fmt_row([
            name, n, share(zk[ok] < 1), share(zk[ok] < 2), share(~ident),
            f"{np.median(zk[ok]):.2f}" if np.any(ok) else "-", share(zc[ok] < 2),
            "yes" if np.mean(good) >= 0.9 else "NO", f"{t / seeds:.1f}"], widths), flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40, help="seeds of the noise tables")
    ap.add_argument("--quick", action="store_true", help="few seeds, for a smoke run")
    ap.add_argument("--coverage", action="store_true",
                    help="only the coverage table (section 6)")
    args = ap.parse_args(argv)
    seeds = 5 if args.quick else args.seeds
    t0 = time.perf_counter()
    print("joint identification benchmark --", machine())
    if args.coverage:
        table_coverage(seeds)
        print(f"\ntotal {time.perf_counter() - t0:.0f} s")
        return 0
    table_noise_free()
    table_noise(seeds)
    table_eiv(max(3, seeds // 4), 10 if args.quick else 30)
    table_sweep(max(3, seeds // 4))
    table_receptance_limit(3)
    table_coverage(seeds)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
