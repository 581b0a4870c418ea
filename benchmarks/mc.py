"""Monte Carlo scaling (``fbslab mc``): runs per second on 1 and 2 local workers, the overhead
per task against the bare pipeline, and what a cluster of W workers needs for 10,000 runs.

Same machine, same runs, in this order:

1. **bare**: ``fbslab.mc.run_one`` (the pipeline's ``compute`` without figures, plus the small
   reduction of its result) called in this process for runs 0..N-1, one after the other;
2. **local W = 1, 2**: ``fbslab.mc.run_mc`` on W worker processes for the same N runs (the
   numbers are checked identical to the bare ones).

For each W: wall time, runs per second, and the overhead per task relative to the bare mean,
``(wall * W / N - bare) / bare``, which counts everything a worker spends beyond the bare run:
process start-up (spawn + import, amortised over N), pickling, scheduling, idle tails, and
the slowdown of runs that share the cores (memory bandwidth, other jobs). It is split into
**start-up** (spawning W processes that import fbslab, amortised over N), **tail + dispatch**
``(wall - start-up) * W / N - (mean run time measured inside the workers)`` and
**contention** (inside-worker run time against the bare one). The **intrinsic dispatch** per
task is measured apart: 200 no-op tasks with a real run's arguments and a result of a real
run's size. The 10,000-run estimate for W workers is ``start-up + 10,000 * (bare + intrinsic
dispatch) / W``, assuming one core per worker (no contention) and neglecting the tail. The
joint's coverage over the runs is printed as well.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/mc.py [--runs N] [--config FILE.toml] [--workers 1,2]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from _util import machine

from fbslab import mc


def _startup_s(workers: int) -> float:
    """Wall time to start ``workers`` spawned processes that import fbslab's pipeline."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    t = time.perf_counter()
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        list(pool.map(_import_pipeline, range(workers)))
    return time.perf_counter() - t


def _import_pipeline(_: int) -> None:
    import fbslab.mc  # noqa: F401
    import fbslab.pipeline  # noqa: F401


def _echo(mcc: mc.McConfig, index: int, like: dict) -> dict:
    """A task with run_one's arguments that returns a result of run_one's size, at once."""
    return dict(like, run=index)


def _dispatch_ms(mcc: mc.McConfig, like: dict, workers: int, n: int = 200) -> float:
    """Intrinsic cost per task of the local executor (ms): pickling the arguments and a result
    of a real run's size, the inter-process queues, the scheduling; no computation."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        list(pool.map(_import_pipeline, range(workers)))
        t = time.perf_counter()
        futures = [pool.submit(_echo, mcc, i, like) for i in range(n)]
        for f in futures:
            f.result()
        return 1e3 * (time.perf_counter() - t) * workers / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--config", default=None, help="TOML file (default: the embedded default)")
    ap.add_argument("--workers", default="1,2")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",")]
    mcc = mc.load_mc_config(args.config)
    n = args.runs
    print(f"machine: {machine()}")
    print(f"runs: {n}, couplings {mcc.mc['couplings']}, grid {mcc.pipeline['grid']}, "
          f"scatter {list(mcc.mc['scatter'])}")

    bare = []
    ref = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mc.run_one(mcc, n)  # warm-up (imports, first-call costs), not counted
        for i in range(n):
            t = time.perf_counter()
            ref[i] = mc.run_one(mcc, i)
            bare.append(time.perf_counter() - t)
    t_bare = float(np.mean(bare))
    print(f"bare pipeline (this process, sequential): {t_bare:.2f} s per run "
          f"(min {min(bare):.2f}, max {max(bare):.2f}), {1 / t_bare:.3f} runs/s")

    rows = []
    last = None
    for w in workers:
        start = _startup_s(w)
        res = mc.run_mc(mcc, n, workers=w)
        inside = float(np.mean([r["time_s"] for r in res.results.values()]))
        diff = sorted({k for i in range(n) for k in ref[i].get("row", {})
                       if k != "warnings" and res.results[i].get("row", {}).get(k) != ref[i]["row"][k]})
        same = not diff or diff
        per_task = res.wall_s * w / n
        rows.append((w, res.wall_s, n / res.wall_s, start, inside, per_task, same))
        last = res
    print()
    print(f"{'W':>3} {'wall s':>8} {'runs/s':>8} {'start s':>8} {'run s (in W)':>13} "
          f"{'W*wall/N':>9} {'overhead':>9} {'start-up':>9} {'tail+disp':>9} {'contention':>10} same")
    for w, wall, rps, start, inside, per_task, same in rows:
        over = (per_task - t_bare) / t_bare
        st = start * w / n / t_bare
        disp = ((wall - start) * w / n - inside) / t_bare
        cont = (inside - t_bare) / t_bare
        print(f"{w:>3} {wall:8.1f} {rps:8.3f} {start:8.2f} {inside:13.2f} {per_task:9.2f} "
              f"{100 * over:8.1f}% {100 * st:8.1f}% {100 * disp:8.1f}% {100 * cont:9.1f}%  {same}")
    print("overhead = start-up (amortised over N) + idle tail and dispatch + contention (runs "
          "inside the workers against the bare ones), all relative to the bare run")

    start = rows[-1][3]
    print()
    dispatch = 0.0
    for w in workers:
        ms = _dispatch_ms(mcc, ref[0], w)
        dispatch = ms / 1e3
        print(f"intrinsic dispatch per task, {w} worker(s): {ms:.2f} ms = "
              f"{100 * ms / 1e3 / t_bare:.3f} % of a bare run (200 no-op tasks with a real "
              "run's arguments and result size)")
    print("(overhead = dispatch + idle tails of the last runs + contention for the cores; on a "
          "shared machine the last two dominate)")
    print()
    print(f"10,000 runs, one core per worker (no contention), tail neglected: start-up "
          f"{start:.1f} s + 10,000 x ({t_bare:.2f} s + {1e3 * dispatch:.1f} ms dispatch) / W")
    for W in (2, 8, 32, 128, 512):
        est = start + 10_000 * (t_bare + dispatch) / W
        print(f"  W = {W:>4}: {est / 3600:7.2f} h ({est / 60:8.1f} min)")

    summary = mc.aggregate(last)
    for p in summary["joint"]["pairs"]:
        tag = f"joint[{p['a']}={p['b']}]"
        for q in ("k", "c"):
            e = p[q]
            err = [r["row"][f"{tag}.{q}_error_pct"] for r in last.results.values() if "row" in r]
            print(f"{tag} {q}: within 1 std {100 * e['coverage_1std']:.0f} %, within 2 std "
                  f"{100 * e['coverage_2std']:.0f} % of {e['runs_with_std']} runs; median |error| "
                  f"{np.median(np.abs(err)):.3g} %, median std {e['std_pct']['p50']:.3g} %")
    f = summary["figures"]["natural_frequency_error_max_pct"]
    print(f"natural_frequency_error_max_pct: mean {f['mean']:.3g}, p95 {f['p95']:.3g}, "
          f"max {f['max']:.3g} %")


if __name__ == "__main__":
    main()
