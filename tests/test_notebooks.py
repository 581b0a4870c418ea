"""The tutorial notebooks: their two forms agree, they are stored with outputs, and they run.

Each tutorial is a jupytext percent file ``notebooks/NN_name.py`` (the source, linted by ruff)
paired with ``notebooks/NN_name.ipynb`` (the same cells with their stored outputs, for readers
on GitHub); ``python notebooks/sync.py`` keeps them in step (``--execute`` refreshes outputs).

The fast tests check the pairing (same cells, same sources), that the stored notebooks hold
their outputs (each has figures; no execution counts or timing metadata, so diffs are stable)
and that the sources are ruff-clean. The slow test executes every notebook with nbclient on the
``python3`` kernel in a temporary folder, with ``MPLBACKEND=Agg``. Each notebook holds check
cells that assert numbers against the exact ground truth (noise-free coupling equals the full
model to round-off, ...), so a notebook fails when fbslab breaks, and the test reports the
failing cell and its error. New notebooks are picked up automatically.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
jupytext = pytest.importorskip("jupytext")
from nbclient.exceptions import CellExecutionError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
SOURCES = sorted(NB_DIR.glob("[0-9][0-9]_*.py"))
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))
TUTORIALS = [
    "01_virtual_measurement_and_modal_fit",
    "02_coupling_and_decoupling",
    "03_joint_identification",
    "04_reproducing_the_paper",
    "05_virtual_point",
    "06_model_updating",
]
KERNEL = "python3"
ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _sync_module():
    spec = importlib.util.spec_from_file_location("notebooks_sync", NB_DIR / "sync.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _kernel_available() -> bool:
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        return False
    return True


def test_the_tutorials_exist_in_both_forms():
    missing = [f"{name}{ext}" for name in TUTORIALS for ext in (".py", ".ipynb")
               if not (NB_DIR / f"{name}{ext}").is_file()]
    assert not missing, f"missing in {NB_DIR}: {missing}"
    assert {p.stem for p in SOURCES} == {p.stem for p in NOTEBOOKS}, (
        "every notebooks/NN_*.py needs its .ipynb and back (python notebooks/sync.py)")


@pytest.mark.parametrize("source", SOURCES, ids=[p.stem for p in SOURCES])
def test_py_and_ipynb_have_the_same_cells(source: Path):
    mine = jupytext.read(source)
    stored = nbformat.read(source.with_suffix(".ipynb"), as_version=4)
    a = [(c.cell_type, c.source) for c in mine.cells]
    b = [(c.cell_type, c.source) for c in stored.cells]
    assert len(a) == len(b), (f"{source.name} has {len(a)} cells, its .ipynb {len(b)}: run "
                              "python notebooks/sync.py")
    for k, (x, y) in enumerate(zip(a, b)):
        assert x == y, f"{source.name}: cell {k} differs from the .ipynb (python notebooks/sync.py)"
    assert stored.metadata.get("jupytext", {}).get("formats") == "ipynb,py:percent"


def test_sync_check_sees_a_changed_cell(tmp_path: Path):
    """``sync.py --check`` (and the test above) can fail: a changed code line is reported."""
    sync = _sync_module()
    name = SOURCES[0].name
    changed = tmp_path / name
    changed.write_text(SOURCES[0].read_text("utf-8").replace("import numpy as np",
                                                              "import numpy as numpy_", 1))
    (tmp_path / name).with_suffix(".ipynb").write_bytes(SOURCES[0].with_suffix(".ipynb").read_bytes())
    assert sync.mismatch(SOURCES[0]) is None
    message = sync.mismatch(changed)
    assert message is not None and "differs" in message
    # build() keeps the outputs of unchanged code cells and drops the changed cell's outputs
    stored = nbformat.read(SOURCES[0].with_suffix(".ipynb"), as_version=4)
    rebuilt = sync.build(changed, stored)
    old = {c.source: c.outputs for c in stored.cells if c.cell_type == "code"}
    for cell in rebuilt.cells:
        if cell.cell_type == "code":
            assert cell.outputs == old.get(cell.source, [])


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_with_outputs(path: Path):
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    missing = [k for k, c in enumerate(nb.cells) if c.cell_type == "code" and not c.outputs
               and "plt.close" not in c.source and c.source.strip()]
    n_png = sum("image/png" in o.get("data", {}) for c in code for o in c.outputs)
    errors = [k for k, c in enumerate(nb.cells) if c.cell_type == "code"
              and any(o.output_type == "error" for o in c.outputs)]
    noisy = [k for k, c in enumerate(nb.cells) if c.get("metadata")
             or (c.cell_type == "code" and (c.execution_count is not None
                 or any(o.get("execution_count") is not None for o in c.outputs)))]
    assert n_png > 0, f"{path.name}: no stored figure (python notebooks/sync.py --execute)"
    assert not errors, f"{path.name}: cells {errors} hold an error output"
    assert len(missing) < len(code) / 2, f"{path.name}: cells {missing} have no stored output"
    assert not noisy, f"{path.name}: cells {noisy} carry execution counts or metadata"
    size = path.stat().st_size
    assert size < 2_000_000, f"{path.name} is {size / 1e6:.1f} MB: lower the figures' dpi"


def test_notebook_sources_are_ruff_clean():
    ruff = pytest.importorskip("ruff")
    del ruff
    res = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(NB_DIR)],
                         capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    if not _kernel_available():
        pytest.fail(f"no Jupyter kernel {KERNEL!r}: run `python -m ipykernel install --user "
                    f"--name {KERNEL}`", pytrace=False)
    monkeypatch.setenv("MPLBACKEND", "Agg")  # inherited by the kernel
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=300, kernel_name=KERNEL,
                                     resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    error: CellExecutionError | None = None
    try:
        client.execute()
    except CellExecutionError as exc:
        error = exc
    if error is not None:  # outside the except block: report the cell, not a chained traceback
        index = next((k for k, c in enumerate(nb.cells) if c.cell_type == "code"
                      and any(o.get("output_type") == "error" for o in c.get("outputs", []))),
                     None)
        where = f"cell {index} (id {nb.cells[index].get('id')})" if index is not None else "a cell"
        pytest.fail(f"{path.name}: {where} failed:\n{ANSI.sub('', str(error))}", pytrace=False)
    elapsed = time.perf_counter() - t0
    print(f"{path.name}: {elapsed:.1f} s")
    n_code = sum(c.cell_type == "code" for c in nb.cells)
    assert n_code > 0, f"{path.name} has no code cell"
    assert any("assert" in c.source for c in nb.cells if c.cell_type == "code"), (
        f"{path.name}: no check cell (a cell asserting a number against the truth)")
