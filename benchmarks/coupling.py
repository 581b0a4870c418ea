"""LM-FBS coupling: fbslab's ``couple`` against a plain numpy full-matrix LM-FBS (and pyFBS).

Run: ``OMP_NUM_THREADS=1 python benchmarks/coupling.py [--quick]``

Data: two grounded random spring-mass networks of 200 DOFs each (exact FRFs by state-space
modal synthesis), 2000 lines, n_c = 1, 6, 30 rigid interface pairs between random DOFs.
Outputs: every DOF of both subsystems (400 x 400) or a 10 x 10 block.

Implementations, on the same FRF arrays:

* ``fbslab``: ``fbslab.coupling.couple`` (index arithmetic on the subsystem blocks, only the
  requested block, one batched solve, cheap conditioning screen);
* ``numpy``: the textbook full-matrix LM-FBS, ``Y - Y B^T (B Y B^T)^-1 B Y`` with the dense
  block-diagonal ``Y`` (all 400 DOFs) and a dense signed Boolean ``B``, batched over lines
  (``numpy.linalg.solve``, ``@``); the final subtraction is done in place so that it does not
  need a third full-size array. For a block output it computes everything and slices;
* ``pyFBS``: its LM-FBS class if the installed pyFBS has one.

Columns: median wall time of a few repeats; ``peak`` = tracemalloc peak of the allocations made
during one call (numpy's allocations are traced; the input FRF arrays are allocated before and
not counted); ``solve floor`` = ``numpy.linalg.solve`` of the (2000, n_c, n_c) interface
matrix with the right-hand side the requested inputs need (n_c x n_in), i.e. the batched
interface solve alone; for full output, ``gemm floor`` = the one product every LM-FBS must
form, ``(2000, 400, n_c) @ (2000, n_c, 400)`` into a fresh output (the rank-n_c update of every
line, which also writes the output once); for a block
output, ``read floor`` = one ``numpy.take`` per subsystem of exactly the entries the coupling
needs (``Y_oi``, ``Y_oc``, ``Y_ci``, ``Y_cc``: for each of the 2000 lines a few scattered
entries of a 200 x 200 block, i.e. memory-latency bound).

pyFBS: ``--pyfbs-python PATH`` probes a separate interpreter (e.g. ``/work/venv-pyfbs/bin/python``)
for an LM-FBS class, so that pyFBS never has to be installed next to fbslab.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _util import machine, measure  # noqa: E402

from fbslab.coupling import couple  # noqa: E402
from fbslab.models import LumpedModel, random_network  # noqa: E402


def network(n: int, prefix: str, seed: int) -> LumpedModel:
    """A grounded random spring-mass network: chain, cross springs, non-proportional damping."""
    return random_network(n, seed=seed, prefix=f"{prefix}.", cross_springs=n // 4,
                          n_ground=max(1, n // 20), stiffness=(1e5, 1e6), dampers=(1.0, 10.0),
                          mass=(0.1, 1.0), rayleigh=(0.0, 1e-4), name=prefix)


def numpy_lmfbs(YA: np.ndarray, YB: np.ndarray, B: np.ndarray, o=None, i=None) -> np.ndarray:
    """Textbook LM-FBS on the full block-diagonal Y with a dense signed Boolean B."""
    nf, na, _ = YA.shape
    nb = YB.shape[1]
    Y = np.zeros((nf, na + nb, na + nb), complex)
    Y[:, :na, :na] = YA
    Y[:, na:, na:] = YB
    YBt = Y @ B.T
    BY = B @ Y
    X = np.linalg.solve(BY @ B.T, BY)
    tmp = YBt @ X
    np.subtract(Y, tmp, out=tmp)
    if o is not None:
        return tmp[:, o][:, :, i]
    return tmp


def find_pyfbs_lmfbs():
    """pyFBS's LM-FBS class, or (None, reason)."""
    mod = None
    for name in ("pyFBS", "pyfbs"):
        try:
            mod = importlib.import_module(name)
            break
        except Exception:  # noqa: BLE001 - any import failure means "not available"
            continue
    if mod is None:
        return None, ("pyFBS not installed: skipped (pip install pyFBS in a separate venv to "
                      "compare)")
    version = getattr(mod, "__version__", "?")
    for holder in (mod, getattr(mod, "fbs", None)):
        cls = getattr(holder, "LMFBS", None) if holder is not None else None
        if cls is not None:
            return cls, f"pyFBS {version}"
    return None, (f"pyFBS {version} is installed but has no LM-FBS class (no pyFBS.LMFBS, no "
                  "pyfbs.fbs.LMFBS): skipped")


def probe_pyfbs_python(python: str) -> str:
    """Ask another interpreter whether its pyFBS has an LM-FBS class."""
    import subprocess

    code = ("import importlib\n"
            "m = None\n"
            "for n in ('pyFBS', 'pyfbs'):\n"
            "    try:\n"
            "        m = importlib.import_module(n); break\n"
            "    except Exception:\n"
            "        pass\n"
            "if m is None: print('not installed')\n"
            "else:\n"
            "    f = getattr(m, 'fbs', None)\n"
            "    ok = hasattr(m, 'LMFBS') or (f is not None and hasattr(f, 'LMFBS'))\n"
            "    print(getattr(m, '__version__', '?'), 'LMFBS' if ok else 'no-LMFBS',\n"
            "          m.__file__)\n")
    try:
        out = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{python}: cannot run ({exc})"
    return f"{python}: {out.stdout.strip() or out.stderr.strip()[-200:]}"


def mem_available() -> float:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float("inf")


def timed(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small smoke run (50 DOFs, 200 lines)")
    ap.add_argument("--pyfbs-python", metavar="PATH",
                    help="interpreter of a separate venv holding pyFBS, probed for an LM-FBS class")
    args = ap.parse_args(argv)
    n_dof, n_freq = (50, 200) if args.quick else (200, 2000)
    ncs = (1, 6) if args.quick else (1, 6, 30)
    print(f"machine: {machine()}")
    t0 = time.perf_counter()
    A, B = network(n_dof, "A", 1), network(n_dof, "B", 2)
    freq = np.linspace(1.0, 400.0, n_freq)
    YA, YB = A.frf(freq, method="modal"), B.frf(freq, method="modal")
    print(f"data: 2 subsystems x {n_dof} DOFs, {n_freq} lines, exact modal synthesis "
          f"({time.perf_counter() - t0:.1f} s)")
    pyfbs_cls, pyfbs_note = find_pyfbs_lmfbs()
    print(f"pyFBS: {pyfbs_note}")
    if args.pyfbs_python:
        print(f"pyFBS in a separate venv: {probe_pyfbs_python(args.pyfbs_python)}")
    print("peak = tracemalloc peak of allocations during one call (MiB); times: median of "
          "repeats (s)\n")
    rng = np.random.default_rng(3)
    N = 2 * n_dof
    labels = list(YA.outputs) + list(YB.outputs)
    head = (f"{'n_c':>4} {'output':>9} | {'fbslab s':>9} {'numpy s':>9} {'pyFBS s':>8} | "
            f"{'solve floor s':>13} {'gemm/read fl s':>15} | {'fbslab/floor':>12} "
            f"{'numpy/fbslab':>12} | {'fbslab MiB':>10} {'numpy MiB':>10} | {'max rel diff':>12}")
    print(head)
    print("-" * len(head))
    floors: list[tuple[int, float, float, float]] = []
    for n_c in ncs:
        ia = rng.choice(n_dof, n_c, replace=False)
        ib = rng.choice(n_dof, n_c, replace=False)
        pairs = [(f"A.{a}", f"B.{b}") for a, b in zip(ia, ib)]
        Bmat = np.zeros((n_c, N))
        Bmat[np.arange(n_c), ia] = 1.0
        Bmat[np.arange(n_c), n_dof + ib] = -1.0
        o_idx = np.sort(rng.choice(N, 10, replace=False))
        i_idx = np.sort(rng.choice(N, 10, replace=False))
        for kind in ("full", "10x10"):
            if kind == "full":
                outs = ins = None
                n_i = N
                need = 16.0 * n_freq * N * N * 2.2 + 16.0 * n_freq * n_dof**2 * 2
                if need > 0.8 * mem_available():
                    print(f"{n_c:>4} {kind:>9} | skipped: needs ~{need / 2**30:.1f} GiB, "
                          f"{mem_available() / 2**30:.1f} GiB available")
                    continue
                rep = 1 if args.quick else 3
            else:
                outs = [labels[k] for k in o_idx]
                ins = [labels[k] for k in i_idx]
                n_i = 10
                rep = 7
            o_a = [k for k in o_idx if k < n_dof]
            o_b = [k - n_dof for k in o_idx if k >= n_dof]
            i_a = [k for k in i_idx if k < n_dof]
            i_b = [k - n_dof for k in i_idx if k >= n_dof]

            def run_fbslab(outs=outs, ins=ins, pairs=pairs):
                return couple([YA, YB], pairs, outs, ins)

            def run_numpy(o=o_idx if outs else None, i=i_idx if outs else None, Bm=Bmat):
                return numpy_lmfbs(YA.data, YB.data, Bm, o, i)

            # correctness on the same data (then free before timing)
            h1 = run_fbslab().data
            h2 = run_numpy()
            diff = float(np.abs(h1 - h2).max() / np.abs(h2).max())
            del h1, h2
            t_fb, m_fb = measure(run_fbslab, repeat=rep)
            t_np, m_np = measure(run_numpy, repeat=min(rep, 3))
            # floor: the batched interface solve with the right-hand side the inputs need
            Ai = (YA.data[:, ia[:, None], ia[None, :]] + YB.data[:, ib[:, None], ib[None, :]])
            R = np.ascontiguousarray(np.broadcast_to(
                np.eye(n_c, n_i, dtype=complex), (n_freq, n_c, n_i)))
            t_solve = timed(lambda Ai=Ai, R=R: np.linalg.solve(Ai, R), max(rep, 5))
            if kind == "full":
                U = np.ones((n_freq, N, n_c), complex)
                V = np.ones((n_freq, n_c, N), complex)
                t_gemm = timed(lambda U=U, V=V: np.matmul(U, V), rep)
                del U, V
                wf = f"{t_gemm:>13.3f} g"
                ratio = f"{t_fb / (t_solve + t_gemm):>11.2f}x"
            else:
                def read_floor(blocks=((YA.data, o_a, i_a, ia), (YB.data, o_b, i_b, ib))):
                    for data, o_s, i_s, c_s in blocks:
                        r = np.concatenate([np.asarray(o_s, int), c_s])
                        c = np.concatenate([np.asarray(i_s, int), c_s])
                        np.take(data.reshape(n_freq, -1), (r[:, None] * n_dof + c).ravel(),
                                axis=1)

                t_read = timed(read_floor, rep)
                wf = f"{t_read:>13.4f} r"
                ratio = f"{t_fb / t_solve:>11.2f}x"
                floors.append((n_c, t_fb, t_solve, t_read))
            py = f"{'skip':>8}"
            if pyfbs_cls is not None:  # pragma: no cover - no pyFBS release has one
                py = f"{'n/a':>8}"
            print(f"{n_c:>4} {kind:>9} | {t_fb:>9.3f} {t_np:>9.3f} {py} | {t_solve:>13.4f} {wf} | "
                  f"{ratio} {t_np / t_fb:>11.1f}x | {m_fb:>10.1f} {m_np:>10.1f} | {diff:>12.1e}")
    print("\nfbslab/floor: fbslab time over the solve floor (block outputs) or over the solve "
          "+ gemm floors (full output). g = gemm floor, r = read floor.")
    if floors:
        print("\nblock outputs, against both floors (a block coupling must read the entries and "
              "solve the interface problem):")
        print(f"{'n_c':>4} | {'read/solve':>10} | {'fbslab/solve':>12} | {'fbslab/(read+solve)':>19}")
        for n_c, t_fb, t_solve, t_read in floors:
            print(f"{n_c:>4} | {t_read / t_solve:>9.2f}x | {t_fb / t_solve:>11.2f}x | "
                  f"{t_fb / (t_read + t_solve):>18.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
