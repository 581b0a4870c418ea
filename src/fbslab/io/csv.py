"""FRFs as CSV: one row per frequency line (``../shared/DESIGN.md``).

Columns: ``frequency_hz``, then ``re OUT/IN`` and ``im OUT/IN`` for every (output, input)
pair, outputs outer, inputs inner. Values are written with 17 significant digits, so a
float64 survives the round trip exactly. A receptance file is plain CSV; any other quantity
is stated by one first line ``# quantity: mobility`` (or ``accelerance``), which the reader
honours (a file without it is a receptance, the contract). Labels holding ``/`` cannot be
split back and are refused.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FRFFileError, LabelError, ValidationError
from ..frf import QUANTITIES, atomic_path

__all__ = ["read_csv", "write_csv"]

_FREQ = "frequency_hz"
_QLINE = "# quantity:"


def write_csv(frf: Any, path: str | os.PathLike) -> None:
    """Write an FRF as CSV (layout in the module docstring), atomically.

    Raises
    ------
    LabelError
        For a label holding ``/`` (the pair separator of the column names).
    """
    for lab in frf.outputs + frf.inputs:
        if "/" in lab:
            raise LabelError(f"label {lab!r}: a CSV column name is 're OUT/IN', so a label "
                             "may not hold '/'")
    n_f, n_o, n_i = frf.shape
    names = [_FREQ]
    for o in frf.outputs:
        for i in frf.inputs:
            names += [f"re {o}/{i}", f"im {o}/{i}"]
    table = np.empty((n_f, 1 + 2 * n_o * n_i))
    table[:, 0] = frf.freq
    flat = frf.data.reshape(n_f, n_o * n_i)
    table[:, 1::2] = flat.real
    table[:, 2::2] = flat.imag
    head = io.StringIO()
    if frf.quantity != "receptance":
        head.write(f"{_QLINE} {frf.quantity}\n")
    csv.writer(head, lineterminator="\n").writerow(names)
    with atomic_path(path, ".csv") as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(head.getvalue())
            np.savetxt(fh, table, fmt="%.17g", delimiter=",")


def read_csv(path: str | os.PathLike):
    """Read an FRF CSV file (layout in the module docstring).

    Raises
    ------
    FRFFileError
        Naming the file and the offending column, line or value.
    """
    from ..frf import FRF

    p = Path(path)
    if not p.is_file():
        raise FRFFileError(f"{p}: no such file")
    with open(p, encoding="utf-8-sig", newline="") as fh:
        text = fh.read()
    lines = text.splitlines()
    quantity, start = "receptance", 0
    if lines and lines[0].startswith(_QLINE):
        quantity = lines[0][len(_QLINE):].strip()
        if quantity not in QUANTITIES:
            raise FRFFileError(f"{p}: line 1: unknown quantity {quantity!r}")
        start = 1
    if len(lines) <= start:
        raise FRFFileError(f"{p}: no header line")
    header = [h.strip() for h in next(csv.reader([lines[start]]))]
    if not header or header[0] != _FREQ:
        raise FRFFileError(f"{p}: the first column must be {_FREQ!r}, got {header[:1]}")
    if len(header) < 3 or len(header) % 2 == 0:
        raise FRFFileError(f"{p}: expected {_FREQ} then pairs of 're OUT/IN', 'im OUT/IN' "
                           f"columns, got {len(header)} columns")
    pairs = []
    for c in range(1, len(header), 2):
        re_, im_ = header[c], header[c + 1]
        if not (re_.startswith("re ") and im_.startswith("im ") and re_[3:] == im_[3:]):
            raise FRFFileError(f"{p}: columns {c + 1}-{c + 2} ({re_!r}, {im_!r}) are not "
                               "'re OUT/IN', 'im OUT/IN' of one pair")
        parts = re_[3:].split("/")
        if len(parts) != 2 or not parts[0] or not parts[1]:
            raise FRFFileError(f"{p}: column {re_!r}: expected 're OUT/IN'")
        pairs.append((parts[0], parts[1]))
    outputs = list(dict.fromkeys(o for o, _ in pairs))
    inputs = list(dict.fromkeys(i for _, i in pairs))
    expected = [(o, i) for o in outputs for i in inputs]
    if len(set(pairs)) != len(pairs):
        dup = next(x for x in pairs if pairs.count(x) > 1)
        raise FRFFileError(f"{p}: pair {dup[0]}/{dup[1]} given twice")
    if set(pairs) != set(expected):
        o, i = next(x for x in expected if x not in set(pairs))
        raise FRFFileError(f"{p}: no columns for the pair {o}/{i} (every output needs every "
                           "input)")
    body = [ln for ln in lines[start + 1:] if ln.strip()]
    if not body:
        raise FRFFileError(f"{p}: no data line")
    try:
        table = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise FRFFileError(f"{p}: unreadable data ({exc})") from None
    if table.shape[1] != len(header):
        raise FRFFileError(f"{p}: {table.shape[1]} values per line, the header names "
                           f"{len(header)} columns")
    order = {pr: k for k, pr in enumerate(pairs)}
    idx = np.array([order[x] for x in expected])
    H = (table[:, 1 + 2 * idx] + 1j * table[:, 2 + 2 * idx]).reshape(
        table.shape[0], len(outputs), len(inputs))
    try:
        return FRF(table[:, 0], H, outputs, inputs, quantity,
                   {"source": "csv", "file": p.name})
    except ValidationError as exc:
        raise FRFFileError(f"{p}: {exc}") from None
