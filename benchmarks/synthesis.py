"""FRF synthesis of a 500-DOF lumped model at 4000 lines: modal vs per-line direct.

Run: ``OMP_NUM_THREADS=1 python benchmarks/synthesis.py [--quick]``

Rows: fbslab's state-space modal synthesis (eigen-analysis included), fbslab's batched direct
solve, and the baseline, a Python loop of ``numpy.linalg.solve`` per frequency line. Peak memory
is tracemalloc's peak (numpy allocations included).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _util import machine, measure  # noqa: E402

from fbslab.models import LumpedModel, random_network  # noqa: E402


def network(n: int, seed: int = 0) -> LumpedModel:
    """A grounded random spring-mass chain with cross springs ``(k, k + 5)`` and
    non-proportional damping."""
    return random_network(n, seed=seed, cross_springs=[(k, k + 5) for k in range(n - 6)],
                          grounded=[0], stiffness=(1e5, 1e6), dampers=(1.0, 10.0),
                          mass=(0.1, 1.0), name=f"network{n}")


def per_line_direct(model: LumpedModel, freq, o, i):
    rhs = np.zeros((model.n_dof, len(i)), complex)
    rhs[i, np.arange(len(i))] = 1.0
    out = np.empty((freq.size, len(o), len(i)), complex)
    for k, f in enumerate(freq):  # the baseline: one solve per line
        w = 2 * np.pi * f
        Z = model.K + 1j * w * model.C - w**2 * model.M
        out[k] = np.linalg.solve(Z, rhs)[o]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="120 DOFs, 800 lines")
    a = ap.parse_args()
    n, n_freq = (120, 800) if a.quick else (500, 4000)
    model = network(n)
    freq = np.linspace(1.0, 400.0, n_freq)
    print(f"# FRF synthesis, {n} DOFs, {n_freq} lines; {machine()}")
    print(f"{'block':>10} {'method':>30} {'time s':>9} {'peak MiB':>9} {'speed-up':>9} "
          f"{'max rel err':>12}")
    ins = [f"x{k}" for k in np.linspace(0, n - 1, 5).astype(int)]
    every = list(model.labels)
    # The baseline solves for all DOFs at once per line: one timing serves both blocks.
    t_base, m_base = measure(lambda: per_line_direct(model, freq, model.index(every),
                                                     model.index(ins)), repeat=1)
    ref_all = per_line_direct(model, freq, model.index(every), model.index(ins))
    for n_o in (20, n):
        outs = [f"x{k}" for k in np.linspace(0, n - 1, n_o).astype(int)]
        ref = ref_all[:, model.index(outs)]

        def modal(outs=outs):
            model._modes = None  # include the eigen-analysis in the timing
            return model.frf(freq, outs, ins, method="modal").data

        rows = [("per-line solve (baseline)", t_base, m_base, ref),
                ("fbslab modal (incl. eig)", *measure(modal, repeat=1), modal())]
        if n_o == 20:
            def direct(outs=outs):
                return model.frf(freq, outs, ins).data
            rows.append(("fbslab batched direct", *measure(direct, repeat=1), direct()))
        for name, t, m, H in rows:
            err = np.abs(H - ref).max() / np.abs(ref).max()
            print(f"{f'{n_o}x5':>10} {name:>30} {t:9.3f} {m:9.1f} {t_base / t:8.1f}x "
                  f"{err:12.2e}")

if __name__ == "__main__":
    main()
