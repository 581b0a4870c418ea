"""FRF files of other tools: universal files (dataset 58/58b, 55, 15/2411) and CSV.

:func:`read_frf` / :func:`write_frf` dispatch on the extension (so do
:meth:`fbslab.FRF.read` and :meth:`fbslab.FRF.write`, hence every verb):

========================  ==========================================================
``.h5``, ``.hdf5``         the ``fbslab.frf`` HDF5 format
``.uff``, ``.unv``         universal file, dataset 58 (ASCII or binary 58b), via pyuff
``.csv``                   ``frequency_hz``, then ``re OUT/IN``, ``im OUT/IN`` per pair
========================  ==========================================================

:func:`read_data` also returns what travels beside the FRF: the coherence (dataset 58
function type 6, or the HDF5 dataset ``/coherence``) and the DOF table (nodes of datasets
15/2411, or the HDF5 group ``/dof_table``); :func:`write_data` writes them back where the
format has room (CSV has none). Mode shapes: :func:`write_shapes` (dataset 55).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FRFFileError, ValidationError
from ._labels import format_dof, is_dof, parse_dof
from .csv import read_csv, write_csv
from .uff import UFFData, read_shapes, read_uff, write_shapes, write_uff

__all__ = ["EXTENSIONS", "FRFData", "file_format", "read_frf", "write_frf", "read_data", "write_data",
           "format_dof", "is_dof", "parse_dof", "read_shapes", "write_shapes", "read_uff",
           "write_uff", "read_csv", "write_csv"]

#: Known FRF file extensions and their format.
EXTENSIONS = {".h5": "hdf5", ".hdf5": "hdf5", ".uff": "uff", ".unv": "uff", ".csv": "csv"}

#: An FRF with its coherence and DOF table (the class :func:`fbslab.io.uff.read_uff` returns).
FRFData = UFFData


def file_format(path: str | os.PathLike, *, strict: bool = True) -> str:
    """``"hdf5"``, ``"uff"`` or ``"csv"`` from the extension; an unknown extension is HDF5
    unless ``strict`` (then :class:`ValidationError` naming the path)."""
    ext = Path(path).suffix.lower()
    if ext in EXTENSIONS:
        return EXTENSIONS[ext]
    if strict:
        raise ValidationError(f"{path}: unknown FRF file extension {ext or '(none)'!r}; "
                              f"expected one of {', '.join(EXTENSIONS)}")
    return "hdf5"


def read_data(path: str | os.PathLike) -> FRFData:
    """Read an FRF file by extension, with its coherence and DOF table when it has them."""
    from ..frf import FRF

    fmt = file_format(path, strict=False)
    if fmt == "uff":
        return read_uff(path)
    if fmt == "csv":
        return FRFData(read_csv(path))
    frf = FRF.read(path)
    coherence, table = None, []
    import h5py

    with h5py.File(path, "r") as fh:
        if "coherence" in fh:
            coherence = np.asarray(fh["coherence"][()], float)
            if coherence.shape != frf.shape:
                raise FRFFileError(f"{path}: /coherence has shape {coherence.shape}, /H "
                                   f"{frf.shape}")
        if "dof_table" in fh:
            g = fh["dof_table"]
            labels = [x.decode() if isinstance(x, bytes) else str(x) for x in g["label"][()]]
            cols = {c: g[c][()] for c in ("node", "direction", "x", "y", "z")}
            table = [{"label": lab, "node": None if cols["node"][k] < 0 else int(cols["node"][k]),
                      "direction": int(cols["direction"][k]),
                      **{c: float(cols[c][k]) for c in "xyz"}} for k, lab in enumerate(labels)]
    return FRFData(frf, coherence, None, table)


def read_frf(path: str | os.PathLike):
    """The :class:`~fbslab.frf.FRF` of a file, by extension (see the module docstring)."""
    fmt = file_format(path, strict=False)
    if fmt == "uff":
        return read_uff(path).frf
    if fmt == "csv":
        return read_csv(path)
    from ..frf import FRF

    return FRF.read(path)


def write_frf(frf: Any, path: str | os.PathLike, *, binary: bool = False) -> None:
    """Write an FRF by extension, atomically (``binary``: 58b for universal files)."""
    write_data(FRFData(frf), path, binary=binary)


def write_data(data: FRFData, path: str | os.PathLike, *, binary: bool = False) -> None:
    """Write an FRF and, where the format has room, its coherence and DOF table, atomically.

    Universal files get coherence records (function type 6) and a dataset 15 of the DOF
    table's nodes with coordinates; HDF5 files a ``/coherence`` dataset and a ``/dof_table``
    group (label, node (-1: none), direction, x, y, z); CSV holds the FRF only.
    """
    from ..frf import FRF, atomic_path

    fmt = file_format(path)
    if fmt == "uff":
        write_uff(data.frf, path, binary=binary, coherence=data.coherence,
                  dof_table=data.dof_table)
        return
    if fmt == "csv":
        write_csv(data.frf, path)
        return
    import h5py

    with atomic_path(path, ".h5") as tmp:
        FRF.write(data.frf, tmp)  # tmp ends in .h5: the HDF5 writer (itself atomic)
        if data.coherence is None and not data.dof_table:
            return
        with h5py.File(tmp, "a") as fh:
            if data.coherence is not None:
                fh.create_dataset("coherence", data=np.asarray(data.coherence, float))
            if data.dof_table:
                g = fh.create_group("dof_table")
                rows = data.dof_table
                g.create_dataset("label", data=[r["label"] for r in rows],
                                 dtype=h5py.string_dtype("utf-8"))
                g.create_dataset("node", data=[-1 if r["node"] is None else r["node"]
                                               for r in rows])
                g.create_dataset("direction", data=[r["direction"] for r in rows])
                for c in "xyz":
                    g.create_dataset(c, data=[r[c] for r in rows], dtype=float)
