"""The report's figures (``fbslab.report``: what ``fbslab run`` draws), per figure, against a
baseline copy of fbslab, in alternating child processes.

Run: ``OMP_NUM_THREADS=1 MPLBACKEND=Agg python benchmarks/figures.py --baseline DIR``
``[--repeat N] [--result FILE.pkl] [--whole-run]``

* ``--baseline DIR``: a copy of the ``fbslab`` package to compare with (e.g. made with
  ``cp -r src/fbslab /tmp/base`` before a change); without it only this tree is timed;
* ``--result FILE.pkl``: the default run's ``RunResult`` (``pipeline.compute`` of the
  embedded default, about 35 s), pickled there by the first call and read by the next ones.

Each child process loads the pickled result and calls ``report._figures`` (every figure of
the report, drawn and saved as PNG into a temporary folder), with ``save_figure`` wrapped to
time each figure: ``make`` is the time since the previous figure was saved (building it),
``save`` the ``save_figure`` call (layout, draw, PNG encoding); wall (``perf_counter``) and CPU
(``process_time``) of the child, single thread. Children of the two trees alternate, ``N``
pairs; the table gives the medians and the pixels of the two trees' PNGs compared (``same``:
every pixel equal). ``bare 4 axes`` is a ``Figure(layout="constrained")`` of 2 x 2 empty axes
saved at 130 dpi, the floor of any such figure on this machine.

``--whole-run``: instead, the whole main job in each child (``pipeline.setup``, ``compute``,
``render``: what ``fbslab run`` does), wall and CPU per phase; for this A/B the baseline
should be this tree with only the changed files set back (other work in the tree would
otherwise move the compute phase too).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _util import machine  # noqa: E402

CHILD = r'''
import json, pickle, sys, tempfile, time
from pathlib import Path

out = Path(sys.argv[2])
(out / "figures").mkdir(parents=True, exist_ok=True)
import fbslab
import fbslab.plot.frf as pf
from fbslab import report

with open(sys.argv[1], "rb") as fh:
    result = pickle.load(fh)
rows, last = [], [None]
orig = pf.save_figure


def save(fig, path, **kw):
    w0, c0 = time.perf_counter(), time.process_time()
    p = orig(fig, path, **kw)
    w1, c1 = time.perf_counter(), time.process_time()
    rows.append({"name": Path(path).stem, "make_wall": w0 - last[0][0],
                 "make_cpu": c0 - last[0][1], "save_wall": w1 - w0, "save_cpu": c1 - c0})
    last[0] = (time.perf_counter(), time.process_time())
    return p


pf.save_figure = save
import matplotlib.pyplot  # noqa: F401  (imported by the report: not counted in its first figure)
last[0] = (time.perf_counter(), time.process_time())
t0 = time.perf_counter(), time.process_time()
report._figures(out, result, lambda p: p)
total = time.perf_counter() - t0[0], time.process_time() - t0[1]

from matplotlib.figure import Figure

bare = []
for _ in range(3):
    w, c = time.perf_counter(), time.process_time()
    fig = Figure(figsize=(11, 9), layout="constrained")
    for k in range(4):
        fig.add_subplot(2, 2, k + 1)
    orig(fig, out / "bare.png")
    bare.append((time.perf_counter() - w, time.process_time() - c))
print(json.dumps({"rows": rows, "total_wall": total[0], "total_cpu": total[1],
                  "bare_wall": min(b[0] for b in bare), "bare_cpu": min(b[1] for b in bare),
                  "fbslab": fbslab.__file__}))
'''

RUN_CHILD = r'''
import json, sys, time

t0 = time.perf_counter(), time.process_time()
import fbslab
from fbslab import pipeline

s = pipeline.setup(None)
t1 = time.perf_counter(), time.process_time()
r = pipeline.compute(s)
t2 = time.perf_counter(), time.process_time()
pipeline.render(r, sys.argv[1])
t3 = time.perf_counter(), time.process_time()
print(json.dumps({"fbslab": fbslab.__file__, **{k: [b[0] - a[0], b[1] - a[1]] for k, a, b in (
    ("import + setup", t0, t1), ("compute", t1, t2), ("render", t2, t3), ("all", t0, t3))}}))
'''


def _whole_runs(trees: list[str], base_parent: Path | None, repeat: int, tmp: Path) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    runs: dict[str, list[dict]] = {t: [] for t in trees}
    for k in range(repeat):
        for t in trees:
            e = dict(env)
            if t == "baseline":
                e["PYTHONPATH"] = str(base_parent) + os.pathsep + env.get("PYTHONPATH", "")
            out = subprocess.run([sys.executable, "-c", RUN_CHILD, str(tmp / f"run-{t}{k}")],
                                 env=e, capture_output=True, text=True, check=True)
            d = json.loads(out.stdout.strip().splitlines()[-1])
            runs[t].append(d)
            print(f"  pair {k + 1}/{repeat} {t:9s}: " + " | ".join(
                f"{ph} {d[ph][0]:5.1f} s wall {d[ph][1]:5.1f} CPU"
                for ph in ("compute", "render", "all")), flush=True)
    print("\nmedian of the runs, seconds (wall, CPU)")
    for ph in ("import + setup", "compute", "render", "all"):
        print(f"{ph:15s}" + "".join(
            f" | {t}: {statistics.median(r[ph][0] for r in runs[t]):5.1f}, "
            f"{statistics.median(r[ph][1] for r in runs[t]):5.1f}" for t in trees))


def _result(path: Path | None) -> Path:
    if path is not None and path.exists():
        return path
    from fbslab import pipeline

    print("computing the default run's result (pipeline.compute, about 35 s) ...", flush=True)
    r = pipeline.compute(pipeline.setup(None))
    if path is None:
        fd, name = tempfile.mkstemp(suffix=".pkl")
        os.close(fd)
        path = Path(name)
    with open(path, "wb") as fh:
        pickle.dump(r, fh)
    return path


def _child(pkg_parent: Path | None, result: Path, out: Path) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    if pkg_parent is not None:
        env["PYTHONPATH"] = str(pkg_parent) + os.pathsep + env.get("PYTHONPATH", "")
    run = subprocess.run([sys.executable, "-c", CHILD, str(result), str(out)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


def _same_pixels(a: Path, b: Path) -> str:
    import numpy as np
    from PIL import Image

    with Image.open(a) as ia, Image.open(b) as ib:
        x, y = np.asarray(ia.convert("RGBA")), np.asarray(ib.convert("RGBA"))
    if x.shape != y.shape:
        return f"size {x.shape[1]}x{x.shape[0]} / {y.shape[1]}x{y.shape[0]}"
    n = int(np.any(x != y, axis=2).sum())
    return "same" if n == 0 else f"{n} px differ"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", type=Path, help="a copy of the fbslab package to compare with")
    ap.add_argument("--repeat", type=int, default=2, help="pairs of child runs (default 2)")
    ap.add_argument("--result", type=Path, help="pickled RunResult (written if missing)")
    ap.add_argument("--whole-run", action="store_true",
                    help="time the whole main job (setup, compute, render) instead")
    args = ap.parse_args()
    print(machine())
    tmp = Path(tempfile.mkdtemp(prefix="fbslab-figbench-"))
    base_parent = None
    if args.baseline is not None:  # a folder holding the copy under the name fbslab
        base_parent = tmp / "baseline"
        base_parent.mkdir()
        (base_parent / "fbslab").symlink_to(args.baseline.resolve(), target_is_directory=True)
    trees = (["baseline"] if base_parent else []) + ["this tree"]
    if args.whole_run:
        _whole_runs(trees, base_parent, args.repeat, tmp)
        return
    result = _result(args.result)
    runs: dict[str, list[dict]] = {t: [] for t in trees}
    for k in range(args.repeat):
        for t in trees:  # alternating: baseline, this tree, baseline, ...
            r = _child(base_parent if t == "baseline" else None, result, tmp / f"{t}{k}")
            runs[t].append(r)
            print(f"  pair {k + 1}/{args.repeat} {t:9s}: figures {r['total_wall']:6.2f} s wall "
                  f"{r['total_cpu']:6.2f} s CPU  ({Path(r['fbslab']).parent})", flush=True)

    def med(t: str, key: str, name: str | None = None) -> float:
        if name is None:
            return statistics.median(r[key] for r in runs[t])
        return statistics.median(next(x[key] for x in r["rows"] if x["name"] == name)
                                 for r in runs[t])

    names = [x["name"] for x in runs[trees[-1]][0]["rows"]]
    head = f"{'figure':24s}" + "".join(f" | {t:^33s}" for t in trees)
    if len(trees) == 2:
        head += " | new/base (wall, CPU) | pixels"
    print("\nmedian of the runs, seconds: make + save = figure (wall), figure CPU")
    print(head)
    print("-" * len(head))
    for n in names + ["TOTAL", "bare 4 axes"]:
        cells, tot = [], {}
        for t in trees:
            if n == "TOTAL":
                w, c = med(t, "total_wall"), med(t, "total_cpu")
                cells.append(f" | {'':>13s} = {w:5.2f} wall, {c:5.2f} CPU")
            elif n == "bare 4 axes":
                w, c = med(t, "bare_wall"), med(t, "bare_cpu")
                cells.append(f" | {'':>13s} = {w:5.2f} wall, {c:5.2f} CPU")
            else:
                mk, sv = med(t, "make_wall", n), med(t, "save_wall", n)
                w = mk + sv
                c = med(t, "make_cpu", n) + med(t, "save_cpu", n)
                cells.append(f" | {mk:5.2f} + {sv:5.2f} = {w:5.2f} wall, {c:5.2f} CPU")
            tot[t] = (w, c)
        line = f"{n:24s}" + "".join(cells)
        if len(trees) == 2:
            (wb, cb), (wn, cn) = tot["baseline"], tot["this tree"]
            px = ""
            if n not in ("TOTAL", "bare 4 axes"):
                px = _same_pixels(tmp / "baseline0" / "figures" / f"{n}.png",
                                  tmp / "this tree0" / "figures" / f"{n}.png")
            line += f" | {wn / wb:5.2f}, {cn / cb:5.2f}        | {px}"
        print(line)
    print(f"\nPNGs in {tmp}")


if __name__ == "__main__":
    main()
