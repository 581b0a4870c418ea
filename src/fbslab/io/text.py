"""Plain-text FRF exports: one complex value per line, one file per FRF column.

Some acquisition scripts dump each FRF as text, one value per line in Python's ``complex``
repr (``(-0.077+2.68e-08j)``) or as ``re im`` / ``re,im`` pairs, with the frequency axis and
the DOFs known only from the documentation (e.g. pyuff's measured beam, ``meas_point_N.txt``).
:func:`read_complex_columns` turns such files into an :class:`~fbslab.frf.FRF`; write it to any
format with :meth:`~fbslab.frf.FRF.write`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FRFFileError, ValidationError

__all__ = ["read_complex_column", "read_complex_columns"]


def read_complex_column(path: str | os.PathLike) -> np.ndarray:
    """The complex values of a one-value-per-line text file, shape (n,).

    A line is ``(a+bj)`` / ``a+bj`` (Python repr), ``a b`` or ``a,b`` (real and imaginary
    parts), or one real number; blank lines and ``#`` comments are skipped.

    Raises
    ------
    FRFFileError
        Naming the file and the first line that is not a number.
    """
    p = Path(path)
    if not p.is_file():
        raise FRFFileError(f"{p}: no such file")
    values = []
    with open(p, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            parts = text.replace(",", " ").split()
            try:
                if len(parts) == 2:
                    values.append(complex(float(parts[0]), float(parts[1])))
                elif len(parts) == 1:
                    values.append(complex(parts[0].replace(" ", "")))
                else:
                    raise ValueError
            except ValueError:
                raise FRFFileError(f"{p}: line {n}: {text[:40]!r} is not a complex number") \
                    from None
    if not values:
        raise FRFFileError(f"{p}: no value")
    return np.asarray(values, complex)


def read_complex_columns(
    paths: Sequence[str | os.PathLike],
    freq: Any,
    outputs: Sequence[str],
    inputs: Sequence[str],
    quantity: str = "receptance",
    provenance: dict[str, Any] | None = None,
):
    """An FRF from one text file per (output, input) pair (outputs outer, inputs inner).

    Parameters
    ----------
    paths : sequence of path-like, length n_out * n_in
        Text files of :func:`read_complex_column`, each with n_freq values.
    freq : array_like, shape (n_freq,)
        Frequency lines in Hz (the files do not carry them).
    outputs, inputs : sequence of str
        DOF labels, e.g. ``["1+Z"]`` and ``["1+Z", "2+Z", "3+Z"]``.
    quantity : {"receptance", "mobility", "accelerance"}
    provenance : dict, optional

    Raises
    ------
    FRFFileError, ValidationError
        A file with another number of values than ``freq`` (named), or too few/many files.
    """
    from ..frf import FRF

    f = np.asarray(freq, float)
    n_o, n_i = len(outputs), len(inputs)
    if len(paths) != n_o * n_i:
        raise ValidationError(f"{len(paths)} files for {n_o} outputs x {n_i} inputs")
    H = np.empty((f.size, n_o, n_i), complex)
    for k, path in enumerate(paths):
        v = read_complex_column(path)
        if v.size != f.size:
            raise FRFFileError(f"{path}: {v.size} values for {f.size} frequency lines")
        H[:, k // n_i, k % n_i] = v
    prov = {"source": "text", "files": [Path(p).name for p in paths], **(provenance or {})}
    return FRF(f, H, outputs, inputs, quantity, prov)
