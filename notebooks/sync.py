"""Keep the tutorial notebooks' two forms in step: ``NN_name.py`` (the source) and ``NN_name.ipynb``.

The source of each tutorial is a jupytext "percent" file, ``notebooks/NN_name.py``: plain Python
that any editor opens and ruff lints, a line ``# %% [markdown]`` starting a markdown cell (its
lines commented with ``# ``), a line ``# %%`` starting a code cell, IPython magics commented
(``# %matplotlib inline``). The paired ``NN_name.ipynb`` holds the same cells **with their
outputs** (tables, figures), so a reader on GitHub sees the results without running anything.

Usage (from the project's root)::

    python notebooks/sync.py              # rewrite each .ipynb from its .py, keeping the stored
                                          # outputs of the code cells that did not change
    python notebooks/sync.py --execute    # the same, then run every notebook and store outputs
    python notebooks/sync.py --execute 02_coupling_and_decoupling.py   # one notebook
    python notebooks/sync.py --check      # exit 1 if an .ipynb's cells differ from its .py

``--execute`` runs the notebooks with nbclient (kernel ``python3``) in a temporary folder, with
``OMP_NUM_THREADS=1`` and ``MPLBACKEND=Agg`` (the figures come from ``%matplotlib inline``).
The stored notebooks are normalised so that their diffs stay small and stable: cell ids
``nbNN-KK`` by position, no execution counts, no timing or other cell metadata.

In Jupyter, with jupytext installed (``pip install ".[notebooks]"``), opening either file pairs
them (the metadata ``jupytext.formats: ipynb,py:percent``): saving writes both.
``tests/test_notebooks.py`` checks that the two forms agree and runs every notebook.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections import defaultdict, deque
from pathlib import Path

import jupytext
import nbformat

HERE = Path(__file__).resolve().parent
KERNEL = "python3"
KERNELSPEC = {"display_name": "Python 3 (ipykernel)", "language": "python", "name": KERNEL}
LANGUAGE_INFO = {"name": "python", "pygments_lexer": "ipython3"}
JUPYTEXT = {"formats": "ipynb,py:percent"}


def sources(names: list[str] | None = None) -> list[Path]:
    """The tutorial sources ``notebooks/NN_*.py`` (all, or those named)."""
    paths = sorted(p for p in HERE.glob("[0-9][0-9]_*.py"))
    if names:
        wanted = {Path(n).stem for n in names}
        unknown = wanted - {p.stem for p in paths}
        if unknown:
            raise SystemExit(f"error: no notebook source {sorted(unknown)} in {HERE}")
        paths = [p for p in paths if p.stem in wanted]
    return paths


def cells_of(nb: nbformat.NotebookNode) -> list[tuple[str, str]]:
    """``(cell_type, source)`` of every cell: what the two forms must agree on."""
    return [(c.cell_type, c.source) for c in nb.cells]


def normalise(nb: nbformat.NotebookNode, prefix: str) -> nbformat.NotebookNode:
    """Fixed metadata and cell ids, no execution counts or cell metadata (stable diffs)."""
    nb.metadata = nbformat.from_dict({"jupytext": JUPYTEXT, "kernelspec": KERNELSPEC,
                                      "language_info": LANGUAGE_INFO})
    nb.nbformat, nb.nbformat_minor = 4, 5
    for k, cell in enumerate(nb.cells):
        cell.id = f"nb{prefix}-{k:02d}"
        cell.metadata = nbformat.from_dict({})
        cell.pop("attachments", None)
        if cell.cell_type == "code":
            cell.execution_count = None
            for out in cell.get("outputs", []):
                if "execution_count" in out:
                    out.execution_count = None
    return nb


def build(source: Path, stored: nbformat.NotebookNode | None) -> nbformat.NotebookNode:
    """The notebook of a ``.py`` source, each code cell keeping the outputs it had in ``stored``
    when its source is unchanged (matched by source text, in order)."""
    nb = jupytext.read(source)
    kept: dict[str, deque] = defaultdict(deque)
    if stored is not None:
        for cell in stored.cells:
            if cell.cell_type == "code":
                kept[cell.source].append(cell.get("outputs", []))
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = kept[cell.source].popleft() if kept[cell.source] else []
    return normalise(nb, source.name.split("_", 1)[0])


def execute(nb: nbformat.NotebookNode, timeout: float = 900.0) -> None:
    """Run ``nb`` in place with nbclient, in a temporary working folder."""
    import nbclient  # test-time dependency (.[dev]), needed only here

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ["MPLBACKEND"] = "Agg"  # inherited by the kernel; %matplotlib inline draws
    with tempfile.TemporaryDirectory() as tmp:
        nbclient.NotebookClient(nb, timeout=timeout, kernel_name=KERNEL, record_timing=False,
                                resources={"metadata": {"path": tmp}}).execute()


def write(nb: nbformat.NotebookNode, path: Path) -> None:
    """Write ``path`` atomically (a temporary file, then a rename)."""
    nbformat.validate(nb)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(nbformat.writes(nb) + "\n", "utf-8")
    os.replace(tmp, path)


def mismatch(source: Path) -> str | None:
    """Why ``source``'s .ipynb does not match it (missing, cells differ), or None."""
    target = source.with_suffix(".ipynb")
    if not target.is_file():
        return f"{target.name} is missing"
    mine, theirs = cells_of(jupytext.read(source)), cells_of(nbformat.read(target, as_version=4))
    if mine == theirs:
        return None
    for k, (a, b) in enumerate(zip(mine, theirs)):
        if a != b:
            return f"{target.name}: cell {k} differs from {source.name}"
    return f"{target.name} has {len(theirs)} cells, {source.name} has {len(mine)}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebook sources to sync (default: all)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--check", action="store_true",
                      help="write nothing; exit 1 if an .ipynb is missing or its cells differ")
    mode.add_argument("--execute", action="store_true",
                      help="run the notebooks and store their outputs")
    args = parser.parse_args(argv)
    paths = sources(args.names)
    if args.check:
        problems = [m for m in map(mismatch, paths) if m]
        for m in problems:
            print(f"out of date (run python notebooks/sync.py): {m}", file=sys.stderr)
        return 1 if problems else 0
    for source in paths:
        target = source.with_suffix(".ipynb")
        stored = nbformat.read(target, as_version=4) if target.is_file() else None
        nb = build(source, stored)
        if args.execute:
            execute(nb)
            nb = normalise(nb, source.name.split("_", 1)[0])
        write(nb, target)
        print(f"wrote {target.relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
