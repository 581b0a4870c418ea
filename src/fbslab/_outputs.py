"""All-or-nothing outputs: stage every file of a command, publish them together or not at all.

A command that writes several files (``fbslab run``: a report, figures, HDF5 files and a
summary; ``fbslab fit``: an FRF file, a summary, shapes and a chart) stages each of them in a
hidden folder beside its target and moves them into place only when the whole command has
succeeded. Before anything is moved, every target is checked: a file standing where a folder
must go, or a folder where a file must go, aborts the publication with an
:class:`~fbslab.errors.ValidationError` naming it, and nothing in the output folders changes.
If a move fails half-way (a full disk, a permission), the files already moved are put back
and the folders created for them removed, so the outputs are left as they were.

Usage::

    with staged_outputs() as out:
        frf.write(out.path("DIR/A.h5"))
        fig.savefig(out.path("DIR/figures/a.png"))
    # here DIR/A.h5 and DIR/figures/a.png exist, both or neither

Single files keep using :func:`fbslab.frf.atomic_path` (a temporary file, then one rename).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import ValidationError

__all__ = ["OutputSet", "staged_outputs"]


def _existing_ancestor(path: Path) -> Path:
    """The nearest ancestor of ``path`` that exists (a folder), or raise naming the obstacle."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValidationError(f"{path}: {parent} exists and is not a folder")
            return parent
    return Path(".")  # pragma: no cover - the filesystem root always exists


class OutputSet:
    """Files staged for publication together (see the module docstring)."""

    def __init__(self) -> None:
        self._staged: dict[Path, Path] = {}  # final target -> staged file
        self._stages: dict[Path, Path] = {}  # existing ancestor -> hidden staging folder

    @property
    def targets(self) -> list[Path]:
        """The final paths of the staged files, in the order they were asked for."""
        return list(self._staged)

    def path(self, target: str | os.PathLike) -> Path:
        """Where to write the file that will appear at ``target`` (folders created at publication).

        Raises :class:`ValidationError` at once if ``target`` can never be written: a folder
        stands there, a file stands where one of its folders must go, or it was asked for twice.
        """
        final = Path(os.path.abspath(target))
        if final in self._staged:
            raise ValidationError(f"{target}: the same output is written twice")
        self._check(final)
        root = _existing_ancestor(final)
        stage = self._stages.get(root)
        if stage is None:
            stage = Path(tempfile.mkdtemp(prefix=".fbslab-staging-", dir=root))
            self._stages[root] = stage
        staged = stage / f"{len(self._staged):04d}-{final.name}"
        self._staged[final] = staged
        return staged

    @staticmethod
    def _check(final: Path) -> None:
        if final.is_dir():
            raise ValidationError(f"{final}: exists and is a folder, not a file")
        _existing_ancestor(final)

    def publish(self) -> None:
        """Move every staged file onto its target; all of them, or none (rolled back)."""
        for final, staged in self._staged.items():
            self._check(final)  # the folders may have changed while the command ran
            if not staged.is_file():
                raise ValidationError(f"{final}: was asked for but never written")
        created: list[Path] = []
        moved: list[tuple[Path, Path | None]] = []  # (target, backup of the old file or None)
        try:
            for final, staged in self._staged.items():
                missing = [p for p in reversed(final.parents) if not p.exists()]
                for folder in missing:
                    folder.mkdir()
                    created.append(folder)
                backup = None
                if final.exists():
                    backup = staged.with_name(staged.name + ".old")
                    os.replace(final, backup)
                moved.append((final, backup))
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(staged, 0o666 & ~umask)  # mkstemp-like files are 0600
                os.replace(staged, final)
        except BaseException:
            for final, backup in reversed(moved):
                if backup is not None:
                    os.replace(backup, final)
                else:
                    final.unlink(missing_ok=True)
            for folder in reversed(created):
                try:
                    folder.rmdir()
                except OSError:  # pragma: no cover - someone else wrote into it meanwhile
                    pass
            raise
        self.discard()

    def discard(self) -> None:
        """Remove the staging folders and whatever they hold (old files replaced included)."""
        for stage in self._stages.values():
            shutil.rmtree(stage, ignore_errors=True)
        self._stages.clear()
        self._staged.clear()


@contextmanager
def staged_outputs() -> Iterator[OutputSet]:
    """An :class:`OutputSet` published on normal exit and discarded on any exception."""
    outputs = OutputSet()
    try:
        yield outputs
        outputs.publish()
    finally:
        outputs.discard()
