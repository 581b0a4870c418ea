"""Peak memory of full-output coupling to a file: the streaming verb against the old path.

Run: ``OMP_NUM_THREADS=1 python benchmarks/coupling_memory.py [--dofs 150] [--lines 500]``

Data: two random spring-mass networks of ``--dofs`` DOFs each (``fbslab.models.random_network``,
exact FRFs, every DOF as output and input), ``--lines`` lines from 1 to 1000 Hz, written with
``FRF.write``; coupled through two rigid pairs and one joint, every DOF of both as output.

Paths, each in a fresh interpreter whose peak resident memory (``ru_maxrss``) is reported:

* ``old``: what ``fbslab couple`` did before: read the files, ``couple()`` in memory, then
  ``coupled.with_data(coupled.data, provenance=...)`` (a second full copy) and ``write``;
* ``in-memory``: ``couple()`` in memory and ``write`` (the result is written once, no copy);
* ``stream``: ``fbslab couple ... -o OUT.h5`` today: the result streamed to the file in
  chunks of lines (``fbslab.coupling.couple_to_file``), never held whole.

Columns: peak RSS, and the model ``inputs + k x output`` (+ one 256 MiB chunk for ``stream``)
it should follow (``k`` = 2, 1, 0). The issue's case (2 x 400 DOFs, 1000 lines: inputs
4.77 GiB, output 9.54 GiB) is ``--dofs 400 --lines 1000 --only stream`` (10 GB on disk).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _util import machine  # noqa: E402

GiB = 2**30

_PRELUDE = """
import resource, sys, time
from fbslab import FRF, Joint
from fbslab.coupling import couple
files = sys.argv[1:3]; out = sys.argv[3]
inter = [("A.0", "B.0"), ("A.1", "B.1"), Joint("A.2", "B.2", k=1e5, c=1.0)]
t = time.perf_counter()
Y = [FRF.read(p) for p in files]
"""
_OLD = _PRELUDE + """
H = couple(Y, inter)
prov = H.provenance; prov["command"] = "fbslab couple"
H.with_data(H.data, provenance=prov).write(out)
"""
_MEM = _PRELUDE + """
couple(Y, inter).write(out)
"""
_EPILOGUE = """
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def make_inputs(folder: Path, n: int, lines: int) -> list[str]:
    import numpy as np

    from fbslab.models import random_network

    f = np.linspace(1.0, 1000.0, lines)
    paths = []
    for side, seed in (("A", 1), ("B", 2)):
        p = folder / f"{side}.h5"
        random_network(n, seed=seed, prefix=f"{side}.").frf(f).write(p)
        paths.append(str(p))
    return paths


def run_path(name: str, files: list[str], out: Path) -> tuple[float, int]:
    if name == "stream":
        code = ("import resource, sys, time\nfrom fbslab.cli import main\nt = time.perf_counter()\n"
                "rc = main(['couple', *sys.argv[1:3], '--interface', 'A.0=B.0', '--interface', "
                "'A.1=B.1', '--joint', 'A.2=B.2:k=1e5,c=1', '-o', sys.argv[3]])\n"
                "assert rc == 0\n" + _EPILOGUE)
    else:
        code = (_OLD if name == "old" else _MEM) + _EPILOGUE
    proc = subprocess.run([sys.executable, "-c", code, *files, str(out)], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        return float("nan"), -1
    wall, rss = proc.stdout.split()[-2:]
    return float(wall), int(rss)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dofs", type=int, default=150, help="DOFs per subsystem")
    ap.add_argument("--lines", type=int, default=500)
    ap.add_argument("--only", choices=["old", "in-memory", "stream"], action="append")
    ap.add_argument("--dir", help="where the files go (default: a temporary folder)")
    args = ap.parse_args()
    print(machine())
    n, lines = args.dofs, args.lines
    inputs = 2 * n * n * lines * 16
    output = (2 * n) ** 2 * lines * 16
    print(f"2 x {n} DOFs, {lines} lines: inputs {inputs / GiB:.2f} GiB, output "
          f"{output / GiB:.2f} GiB")
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        files = make_inputs(folder, n, lines)
        print(f"{'path':<10} {'wall s':>8} {'peak RSS GiB':>13} {'model GiB':>10}")
        for name, k in (("old", 2), ("in-memory", 1), ("stream", 0)):
            if args.only and name not in args.only:
                continue
            out = folder / f"{name}.h5"
            wall, rss = run_path(name, files, out)
            model = inputs + k * output + (min(output, 256 * 2**20) if name == "stream" else 0)
            shown = "failed" if rss < 0 else f"{rss / GiB:.2f}"
            print(f"{name:<10} {wall:8.1f} {shown:>13} {model / GiB:10.2f}")
            out.unlink(missing_ok=True)
            time.sleep(0.5)


if __name__ == "__main__":
    main()
