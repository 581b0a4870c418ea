"""The documentation (``docs/``, Sphinx) builds with warnings as errors and covers the API.

The fast test checks that every public module of fbslab has an ``automodule`` in
``docs/api/*.rst`` (or is listed below as not documented, with the reason); the slow test runs
``sphinx-build -W -b html docs <tmp>`` as a user would and checks that the pages hold the
objects and the tutorials' stored figures, so the documentation cannot rot.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SRC = ROOT / "src" / "fbslab"

# public modules left out of the API reference on purpose
NOT_DOCUMENTED = {
    "fbslab": "the top-level package: its re-exports are listed on api/index",
    "fbslab.cli": "the command line: documented by `fbslab --help` and the README",
    "fbslab.commands": "one module per CLI verb (argument handling only)",
    "fbslab.report": "the Markdown report of `fbslab run` (application layer, no API)",
}
# objects each page must document (anchor ids of the HTML)
EXPECTED = {
    "api/frf.html": ["fbslab.frf.FRF", "fbslab.frf.FRF.read", "fbslab.frf.atomic_path"],
    "api/models.html": ["fbslab.models.lumped.LumpedModel", "fbslab.models.assembly.assemble",
                        "fbslab.models.networks.spring_network",
                        "fbslab.models.reducer.full_model"],
    "api/virtual.html": ["fbslab.virtual.measure", "fbslab.virtual.RelativeRMSNoise"],
    "api/modal.html": ["fbslab.modal.fit.fit", "fbslab.modal.model.ModalModel"],
    "api/coupling.html": ["fbslab.coupling.couple", "fbslab.coupling.decouple"],
    "api/joint.html": ["fbslab.joint.estimate.identify_joint"],
    "api/compare.html": ["fbslab.compare.frac", "fbslab.compare.max_relative_error"],
    "api/errors.html": ["fbslab.errors.ValidationError", "fbslab.errors.IllConditionedWarning"],
}
AUTOMODULE = re.compile(r"^\.\. automodule:: (\S+)\n((?:[ \t]+:.*\n)*)", re.M)


def _public_modules() -> set[str]:
    names = set()
    for path in SRC.rglob("*.py"):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if any(p.startswith("_") for p in parts) or "commands" in parts[:-1]:
            continue
        names.add(".".join(parts))
    return names


def _documented() -> dict[str, bool]:
    """``{module: documented with its members}`` over every automodule of docs/api."""
    found: dict[str, bool] = {}
    for rst in (DOCS / "api").glob("*.rst"):
        for name, options in AUTOMODULE.findall(rst.read_text("utf-8")):
            found[name] = found.get(name, False) or ":no-members:" not in options
    return found


def test_every_public_module_has_a_page():
    documented = _documented()

    def covered(name: str) -> bool:
        if name in documented:
            return True
        parts = name.split(".")  # a package documented with its members covers its modules
        return any(documented.get(".".join(parts[:k])) for k in range(1, len(parts)))

    missing = sorted(m for m in _public_modules() if not covered(m) and m not in NOT_DOCUMENTED)
    assert not missing, f"public modules without an automodule in docs/api/*.rst: {missing}"
    assert not {"fbslab.frf", "fbslab.coupling"} - set(documented)  # the checker sees pages


@pytest.mark.slow
def test_docs_build_without_warnings(tmp_path: Path):
    pytest.importorskip("sphinx", reason="the docs need `pip install .[docs]` (in .[dev])")
    out = tmp_path / "html"
    res = subprocess.run([sys.executable, "-m", "sphinx", "-W", "-q", "-b", "html",
                          "-d", str(tmp_path / "doctrees"), str(DOCS), str(out)],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert res.returncode == 0, f"sphinx-build -W failed:\n{res.stderr[-6000:]}"
    for page, ids in EXPECTED.items():
        html = (out / page).read_text("utf-8")
        absent = [i for i in ids if f'id="{i}"' not in html]
        assert not absent, f"{page} does not document {absent}"
    tutorials = sorted((out / "tutorials").glob("[0-9][0-9]_*.html"))
    notebooks = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    assert [p.stem for p in tutorials] == [p.stem for p in notebooks]
    for page in tutorials:
        assert "<img" in page.read_text("utf-8"), f"{page.name}: no stored figure rendered"
    # an optional module is left out only when it does not import
    for line in res.stdout.splitlines():
        if "left out" in line and "does not import" in line:
            module = line.split("left out: ")[1].split()[0]
            probe = subprocess.run([sys.executable, "-c", f"import {module}"],
                                   capture_output=True, cwd=ROOT, timeout=120)
            assert probe.returncode != 0, f"{module} imports but its page was left out"
