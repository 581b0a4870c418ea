"""Universal files (UFF / UNV) read and written with pyuff.

* **Dataset 58 / 58b** (function at a DOF): FRFs, one record per (response, reference) pair,
  assembled into one ``(n_freq, n_out, n_in)`` :class:`~fbslab.frf.FRF` by
  :func:`read_frf`, written by :func:`write_frf` (ASCII or binary 58b).
* **Dataset 55** (data at nodes): mode shapes, :func:`write_shapes` / :func:`read_shapes`.
* **Datasets 15 / 2411** (nodes): geometry, kept as a DOF table (:func:`read_geometry`).

DOF labels are ``NODE+DIR`` / ``NODE-DIR`` (``103+Z``, ``7-RX``; directions X Y Z RX RY RZ
are the universal-file codes 1..6, negative codes with ``-``). A label not of that form is
written into the record's ID lines and read back from them unchanged.

pyuff pitfalls handled here (pyuff 2.5): ``UFF.read_sets`` returns a dict rather than a
list when the file holds one set; a binary 58b record written in ``'overwrite'`` mode is lost
(the file is reopened ``'wb'`` after its header and ``'wt'`` after its data), so every set is
*added* to a new, empty temporary file; it drops a last record without its closing ``-1``
(refused here as truncated) and returns short records silently (refused by their point
count); an ID line longer than 80 characters breaks the record; dataset 55 writes complex data
with three values per node only (and refuses to read six), and every value of dataset 55 is
printed ``%13.5e`` (6 significant digits).
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FRFFileError, LabelError, ValidationError
from ..frf import atomic_path
from ..progress import progress
from ._labels import format_dof, is_dof, parse_dof

__all__ = ["write_shapes", "read_shapes", "ShapeSet", "read_uff", "read_frf", "write_uff", "UFFData",
           "ASCII_RTOL", "SPEC_DATA_TYPES"]


# ---------------------------------------------------------------------------------------
# dataset 55: mode shapes


def _shape_layout(labels: Sequence[str], complex_data: bool) -> tuple[list[int], list[int], bool]:
    """Node numbers and signed direction codes of each label, and whether they are the labels'
    own (False: each label got node k+1, direction X, in the order given)."""
    native = all(is_dof(lab) for lab in labels)
    if native:
        parsed = [parse_dof(lab) for lab in labels]
        if complex_data and any(abs(d) > 3 for _, d in parsed):
            native = False  # pyuff writes complex dataset-55 data with 3 values per node only
        else:
            seen: dict[tuple[int, int], str] = {}
            for lab, (node, d) in zip(labels, parsed):
                key = (node, abs(d))
                if key in seen:
                    raise LabelError(f"labels {seen[key]!r} and {lab!r} name the same node "
                                     "and direction")
                seen[key] = lab
            return [n for n, _ in parsed], [d for _, d in parsed], True
    return list(range(1, len(labels) + 1)), [1] * len(labels), False


def _pyuff_write(tmp: Path, dsets: list[dict[str, Any]]) -> None:
    """Add every set to the new, empty file ``tmp`` (pyuff's ``'overwrite'`` loses a binary
    first record). pyuff's binary writer reopens the file without closing it (one
    ResourceWarning per record; CPython flushes and closes it on return): silenced here."""
    import pyuff

    uff = pyuff.UFF(str(tmp))
    with warnings.catch_warnings(), progress("write universal file", total=len(dsets)) as pr:
        warnings.simplefilter("ignore", ResourceWarning)
        for d in dsets:
            uff.write_sets([d], mode="add")
            pr.update()


def write_shapes(
    path: str | os.PathLike,
    frequencies_hz: Sequence[float] | np.ndarray,
    damping_ratios: Sequence[float] | np.ndarray,
    shapes: np.ndarray,
    labels: Sequence[str],
    *,
    description: str = "fbslab mode shapes",
) -> dict[str, str]:
    """Write mode shapes as universal-file dataset 55 (one record per mode), atomically.

    Parameters
    ----------
    path : path-like
        The ``.uff`` / ``.unv`` file to write (replaced atomically).
    frequencies_hz : array_like, shape (m,)
        Natural frequencies in Hz (> 0).
    damping_ratios : array_like, shape (m,)
        Viscous damping ratios (dimensionless, 0 <= zeta < 1).
    shapes : array_like, shape (n_dof, m)
        Mode shapes, one column per mode (the layout of :attr:`fbslab.modal.ModalModel.shapes`).
        Complex shapes are written as complex modes (analysis type 3: eigenvalue
        ``lambda = -zeta w_n + i w_n sqrt(1 - zeta^2)`` in rad/s, 3 values per node); real
        shapes as normal modes (analysis type 2: frequency in Hz and viscous damping ratio in
        record 8, 3 or 6 values per node).
    labels : sequence of str, length n_dof
        DOF labels. When every label is ``NODE+DIR`` (``103+Z``, ``7-RX``) the value goes to
        that node and direction (negated for ``-``). Otherwise -- or for complex shapes with a
        rotation, which pyuff cannot write -- label k goes to node k+1, direction X, and the
        returned mapping says so.
    description : str
        ID line 1 of every record (80 characters at most).

    Returns
    -------
    dict
        label -> the ``NODE+DIR`` label it was written at (identity for native labels).

    Notes
    -----
    Dataset 55 prints every value ``%13.5e`` (6 significant digits). ID line 5 of each record
    also carries the frequency and damping ratio to full precision (``repr``), which
    :func:`read_shapes` prefers to record 8.
    """

    labels = [str(x) for x in labels]
    if len(set(labels)) != len(labels):
        raise LabelError("write_shapes: duplicate labels")
    f = np.asarray(frequencies_hz, dtype=float).ravel()
    z = np.asarray(damping_ratios, dtype=float).ravel()
    psi = np.asarray(shapes)
    if psi.ndim == 1:
        psi = psi[:, None]
    m = f.size
    if z.size != m:
        raise ValidationError(f"write_shapes: {m} frequencies but {z.size} damping ratios")
    if psi.shape != (len(labels), m):
        raise ValidationError(f"write_shapes: shapes has shape {psi.shape}, expected "
                              f"(n_dof, n_modes) = ({len(labels)}, {m})")
    if m == 0 or not labels:
        raise ValidationError("write_shapes: no mode or no DOF to write")
    if not (np.all(np.isfinite(f)) and np.all(f > 0)):
        raise ValidationError(f"write_shapes: frequencies must be finite and > 0 Hz, got {f}")
    if not (np.all(np.isfinite(z)) and np.all((z >= 0) & (z < 1))):
        raise ValidationError(f"write_shapes: damping ratios must lie in [0, 1), got {z}")
    if not np.all(np.isfinite(psi)):
        raise ValidationError("write_shapes: non-finite shape value")
    if len(description) > 80:
        raise ValidationError("write_shapes: description longer than 80 characters")
    complex_data = np.iscomplexobj(psi)
    nodes, dirs, native = _shape_layout(labels, complex_data)
    order = list(dict.fromkeys(nodes))  # nodes in order of first appearance
    row = {n: k for k, n in enumerate(order)}
    n_val = 6 if any(abs(d) > 3 for d in dirs) else 3
    dtype = complex if complex_data else float
    dsets = []
    for r in range(m):
        comp = np.zeros((n_val, len(order)), dtype)
        for k, (n, d) in enumerate(zip(nodes, dirs)):
            comp[abs(d) - 1, row[n]] = psi[k, r] if d > 0 else -psi[k, r]
        wn = 2.0 * np.pi * f[r]
        d = {
            "type": 55, "id1": description, "id2": f"mode {r + 1}", "id3": "NONE",
            "id4": "fbslab" if native else "fbslab: node k = label k of the given order",
            "id5": f"fbslab f_hz={float(f[r])!r} zeta={float(z[r])!r}",
            "model_type": 1, "data_ch": 3 if n_val == 6 else 2, "spec_data_type": 8,
            "load_case": 1, "mode_n": r + 1, "node_nums": np.asarray(order, dtype=int),
        }
        for j in range(n_val):
            d[f"r{j + 1}"] = comp[j]
        if complex_data:
            d.update(analysis_type=3, modal_a=0j, modal_b=0j,
                     eig=complex(-z[r] * wn, wn * np.sqrt(1.0 - z[r] ** 2)))
        else:
            d.update(analysis_type=2, freq=float(f[r]), modal_m=0.0,
                     modal_damp_vis=float(z[r]), modal_damp_his=0.0)
        dsets.append(d)
    with atomic_path(path, ".uff") as tmp:
        try:
            _pyuff_write(tmp, dsets)
        except Exception as exc:  # pyuff raises bare Exception
            raise FRFFileError(f"{path}: pyuff could not write dataset 55 ({exc})") from None
    return {lab: format_dof(n, d) for lab, n, d in zip(labels, nodes, dirs)}


class ShapeSet:
    """Mode shapes read from dataset 55 records.

    Attributes
    ----------
    frequencies_hz : ndarray, shape (m,)
    damping_ratios : ndarray, shape (m,)
    shapes : ndarray, shape (n_dof, m)
        Complex or real, one column per mode (the layout :func:`write_shapes` takes).
    labels : tuple of str, length n_dof
        ``NODE+DIR`` labels of the rows (every direction each node's records carry).
    """

    def __init__(self, frequencies_hz, damping_ratios, shapes, labels):
        self.frequencies_hz = np.asarray(frequencies_hz, float)
        self.damping_ratios = np.asarray(damping_ratios, float)
        self.shapes = np.asarray(shapes)
        self.labels = tuple(labels)

    def rows(self, labels: Sequence[str]) -> np.ndarray:
        """The shapes at ``NODE+DIR`` labels, shape (len(labels), m); a ``-`` label is negated.

        Raises :class:`LabelError` for a label not of that form or not in the file.
        """
        index = {lab: k for k, lab in enumerate(self.labels)}
        out = np.empty((len(labels), self.shapes.shape[1]), self.shapes.dtype)
        for k, lab in enumerate(labels):
            node, d = parse_dof(lab)
            key = format_dof(node, abs(d))
            if key not in index:
                raise LabelError(f"label {lab!r}: node {node} direction {abs(d)} not in the shapes")
            out[k] = self.shapes[index[key]] * (1 if d > 0 else -1)
        return out

    def __repr__(self) -> str:
        return f"ShapeSet({self.frequencies_hz.size} modes, {len(self.labels)} DOFs)"


_ID5 = re.compile(r"fbslab f_hz=(\S+) zeta=(\S+)")


def read_shapes(path: str | os.PathLike) -> ShapeSet:
    """Read the mode shapes of every dataset-55 record (normal or complex modes) of a file.

    Frequencies and damping ratios come from record 8 (normal modes: Hz and viscous ratio;
    complex modes: the eigenvalue in rad/s), or to full precision from an fbslab ID line 5.
    Rows are the ``NODE+DIR`` DOFs of the first record, in node order then X Y Z RX RY RZ.

    Raises
    ------
    FRFFileError
        No dataset-55 record, records of different nodes, or an unreadable record.
    """
    sets = [s for s in _read_all(path) if s.get("type") == 55]
    if not sets:
        raise FRFFileError(f"{path}: no dataset-55 (mode shape) record")
    f, z, cols = [], [], []
    nodes0 = None
    for k, s in enumerate(sets):
        nodes = np.asarray(s["node_nums"], int)
        if nodes0 is None:
            nodes0 = nodes
            ndv = 6 if "r4" in s else 3
        elif not np.array_equal(nodes, nodes0):
            raise FRFFileError(f"{path}: dataset-55 record {k + 1} has other nodes than record 1")
        cols.append(np.concatenate([np.asarray(s[f"r{j + 1}"]) for j in range(ndv)]))
        m = _ID5.search(str(s.get("id5", "")))
        if m:
            f.append(float(m.group(1)))
            z.append(float(m.group(2)))
        elif s["analysis_type"] == 2:
            f.append(float(s["freq"]))
            z.append(float(s.get("modal_damp_vis", 0.0)))
        else:
            lam = complex(s["eig"])
            f.append(abs(lam) / (2 * np.pi))
            z.append(-lam.real / abs(lam) if lam != 0 else 0.0)
    labels = [format_dof(n, j + 1) for j in range(ndv) for n in nodes0]
    shapes = np.stack(cols, axis=1)
    order = np.lexsort((np.repeat(np.arange(ndv), nodes0.size), np.tile(nodes0, ndv)))
    return ShapeSet(f, z, shapes[order], [labels[i] for i in order])


# ---------------------------------------------------------------------------------------
# dataset 58: FRFs

#: Function types of dataset 58 record 6 field 1 (those named in messages).
FUNCTION_TYPES = {0: "general", 1: "time response", 2: "auto spectrum", 3: "cross spectrum",
                  4: "frequency response function", 5: "transmissibility", 6: "coherence",
                  9: "power spectral density", 12: "spectrum"}
#: Ordinate (numerator) specific data type of each quantity (record 9 field 1); the
#: denominator is 13, excitation force (record 10 field 1).
SPEC_DATA_TYPES = {"receptance": 8, "mobility": 11, "accelerance": 12}
_QUANTITY_OF_SPEC = {v: k for k, v in SPEC_DATA_TYPES.items()}
_FORCE = 13
_UNITS = {"receptance": "m/N", "mobility": "m/s/N", "accelerance": "m/s^2/N"}
_RSP, _REF = "fbslab rsp=", "fbslab ref="
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

#: ASCII dataset 58 prints ordinates ``%20.11e``: a relative rounding of at most 5e-12 of
#: each real and imaginary part; abscissae ``%13.5e`` (6 significant digits).
ASCII_RTOL = 5.0e-12
ABSCISSA_RTOL = 5.0e-6


class UFFData:
    """What :func:`read_uff` found in a universal file.

    Attributes
    ----------
    frf : FRF
        Every FRF record (function type 4) assembled into one (n_freq, n_out, n_in) FRF.
    coherence : ndarray or None, shape (n_freq, n_out, n_in)
        Coherence (function type 6) of the same pairs, NaN for a pair without a coherence
        record; None when the file holds none.
    geometry : dict or None
        Nodes of datasets 15/2411: ``{"node": int array, "x", "y", "z": float arrays}`` (m).
    dof_table : list of dict
        One row per FRF DOF (outputs, then inputs that are not outputs): ``label``, ``node``,
        ``direction`` (signed code, 0 for a label not of the NODE+DIR form) and the node's
        ``x``, ``y``, ``z`` (NaN without geometry).
    """

    def __init__(self, frf, coherence=None, geometry=None, dof_table=()):
        self.frf = frf
        self.coherence = coherence
        self.geometry = geometry
        self.dof_table = list(dof_table)

    def __repr__(self) -> str:
        return (f"UFFData({self.frf!r}, coherence={'yes' if self.coherence is not None else 'no'}"
                f", geometry={0 if self.geometry is None else len(self.geometry['node'])} nodes)")


def _record_labels(s: dict[str, Any]) -> tuple[str, str]:
    def one(node_key, dir_key, line_key, prefix):
        text = str(s.get(line_key, "")).strip()
        if text.startswith(prefix):
            return text[len(prefix):]
        node, d = int(s.get(node_key, 0)), int(s.get(dir_key, 0))
        return format_dof(node, d) if d != 0 else str(node)
    return one("rsp_node", "rsp_dir", "id4", _RSP), one("ref_node", "ref_dir", "id5", _REF)


def _describe(k: int, s: dict[str, Any]) -> str:
    if s.get("type") != 58:
        return f"record {k + 1} (dataset {s.get('type')})"
    rsp, ref = _record_labels(s)
    return f"record {k + 1} (dataset 58, response {rsp}, reference {ref})"


def _record_quantity(path, k: int, s: dict[str, Any]) -> str:
    """Receptance, mobility or accelerance from the record's data-type (and unit) fields."""
    num = int(s.get("ordinate_spec_data_type", 0))
    den = int(s.get("orddenom_spec_data_type", 0))
    if num in _QUANTITY_OF_SPEC and den in (_FORCE, 0):
        return _QUANTITY_OF_SPEC[num]
    if num in (_FORCE, 9) and den in _QUANTITY_OF_SPEC:
        raise FRFFileError(f"{path}: {_describe(k, s)} is a dynamic stiffness/impedance "
                           "(force over motion), not a receptance, mobility or accelerance")
    units = str(s.get("ordinate_axis_units_lab", "")).lower().replace(" ", "")
    for q, pats in (("accelerance", ("m/s^2/n", "m/s2/n", "(m/s^2)/n", "g/n")),
                    ("mobility", ("m/s/n", "(m/s)/n")), ("receptance", ("m/n",))):
        if any(units.startswith(p) for p in pats):
            return q
    return "receptance"  # the contract: FRFs are receptance unless a file says otherwise


def _check_terminated(path: Path, uff: Any) -> None:
    """pyuff drops a last record without its closing ``    -1``; refuse such a file."""
    data = path.read_bytes()
    blocks = getattr(uff, "_block_ind", None)
    end = int(blocks[-1][1]) + 1 + 6 if blocks is not None and len(blocks) else 0
    rest = data[end:]
    if rest.strip():
        n = 0 if blocks is None else len(blocks)
        raise FRFFileError(f"{path}: record {n + 1} is not terminated by '    -1' "
                           "(truncated file)")


def _read_all(path: str | os.PathLike) -> list[dict[str, Any]]:
    import pyuff

    p = Path(path)
    if not p.is_file():
        raise FRFFileError(f"{p}: no such file")
    with open(p, "rb") as fh:
        if fh.read(8) == _HDF5_SIGNATURE:
            raise FRFFileError(f"{p}: is an HDF5 file, not a universal file (rename it .h5)")
    try:
        uff = pyuff.UFF(str(p))
        n = uff.get_n_sets()
    except Exception as exc:
        raise FRFFileError(f"{p}: not a readable universal file ({exc})") from None
    if n == 0:
        raise FRFFileError(f"{p}: no universal-file record (no block delimited by '    -1')")
    _check_terminated(p, uff)
    types = uff.get_set_types()
    sets = []
    with progress(f"read {p.name}", total=n) as pr:
        for k in range(n):
            try:
                sets.append(uff._read_set(k))
            except Exception:
                raise FRFFileError(f"{p}: record {k + 1} (dataset {int(types[k])}) cannot be "
                                   "read (truncated or malformed)") from None
            pr.update()
    return sets


def _first_difference(a: np.ndarray, b: np.ndarray, rtol: float) -> str:
    n = min(a.size, b.size)
    if a.size != b.size:
        return f"{a.size} lines against {b.size}"
    bad = np.abs(a[:n] - b[:n]) > rtol * np.abs(b[:n])
    k = int(np.flatnonzero(bad)[0])
    return f"first differing line {k + 1}: {float(a[k])!r} Hz against {float(b[k])!r} Hz"


def read_uff(path: str | os.PathLike) -> UFFData:
    """Read the FRF (dataset 58, function type 4) records of a universal file, ASCII or 58b.

    The records are assembled into one (n_freq, n_out, n_in) FRF: outputs are the response
    DOFs and inputs the reference DOFs, in order of first appearance; each (response,
    reference) pair must be given exactly once, on the same frequency lines (Hz) and of the
    same quantity (from the ordinate's specific data type 8 / 11 / 12 = displacement /
    velocity / acceleration over 13 = force, or else the ordinate units label; receptance
    when neither says). Real ordinates are read as complex. Coherence records (function
    type 6) of the same pairs are kept in :attr:`UFFData.coherence`; nodes (datasets 15 and
    2411) in :attr:`UFFData.geometry` and :attr:`UFFData.dof_table`.

    Raises
    ------
    FRFFileError
        Naming the file and the record: an unreadable or truncated record, no FRF record,
        a duplicated or missing pair, records on different frequency lines or of different
        quantities.
    """
    from ..frf import FRF

    p = Path(path)
    sets = _read_all(p)
    frf_recs, coh_recs = [], []
    geometry: dict[str, list] = {"node": [], "x": [], "y": [], "z": []}
    for k, s in enumerate(sets):
        t = s.get("type")
        if t == 58:
            ft = int(s.get("func_type", -1))
            if ft == 4:
                frf_recs.append(k)
            elif ft == 6:
                coh_recs.append(k)
        elif t in (15, 2411):
            geometry["node"].extend(int(v) for v in s["node_nums"])
            for c in "xyz":
                geometry[c].extend(float(v) for v in s[c])
    if not frf_recs:
        found = "; ".join(
            _describe(k, s) + (f" function type {s.get('func_type')} "
                               f"({FUNCTION_TYPES.get(int(s.get('func_type', 0)), 'other')})"
                               if s.get("type") == 58 else "")
            for k, s in enumerate(sets[:6]))
        more = f"; and {len(sets) - 6} more" if len(sets) > 6 else ""
        raise FRFFileError(f"{p}: no FRF record (dataset 58, function type 4): {found}{more}")

    def assemble(recs):
        pairs: dict[tuple[str, str], int] = {}
        for k in recs:
            s = sets[k]
            key = _record_labels(s)
            if key in pairs:
                first = pairs[key]
                raise FRFFileError(f"{p}: {_describe(k, s)} duplicates "
                                   f"{_describe(first, sets[first])}")
            x = np.asarray(s["x"], float)
            y = np.asarray(s["data"])
            n_pts = int(s.get("num_pts", len(y)))
            if y.size != n_pts or x.size != n_pts:
                raise FRFFileError(f"{p}: {_describe(k, s)} holds {y.size} values where its "
                                   f"header announces {n_pts} (truncated record)")
            pairs[key] = k
        return pairs

    pairs = assemble(frf_recs)
    k0 = frf_recs[0]
    freq = np.asarray(sets[k0]["x"], float)
    quantity = _record_quantity(p, k0, sets[k0])
    outputs = list(dict.fromkeys(o for o, _ in pairs))
    inputs = list(dict.fromkeys(i for _, i in pairs))
    missing = [(o, i) for o in outputs for i in inputs if (o, i) not in pairs]
    if missing:
        o, i = missing[0]
        raise FRFFileError(f"{p}: no FRF record for response {o}, reference {i} "
                           f"({len(missing)} of {len(outputs) * len(inputs)} pairs missing; "
                           "every response needs a record for every reference)")
    orow = {lab: k for k, lab in enumerate(outputs)}
    icol = {lab: k for k, lab in enumerate(inputs)}
    H = np.empty((freq.size, len(outputs), len(inputs)), complex)
    for (o, i), k in pairs.items():
        s = sets[k]
        x = np.asarray(s["x"], float)
        if x.shape != freq.shape or not np.allclose(x, freq, rtol=1e-12, atol=0.0):
            raise FRFFileError(f"{p}: records on different frequency lines: {_describe(k, s)} "
                               f"and {_describe(k0, sets[k0])}: {_first_difference(x, freq, 1e-12)}")
        q = _record_quantity(p, k, s)
        if q != quantity:
            raise FRFFileError(f"{p}: {_describe(k, s)} is a {q}, {_describe(k0, sets[k0])} "
                               f"a {quantity}")
        H[:, orow[o], icol[i]] = s["data"]
    coherence = None
    if coh_recs:
        cpairs = assemble(coh_recs)
        coherence = np.full(H.shape, np.nan)
        for (o, i), k in cpairs.items():
            x = np.asarray(sets[k]["x"], float)
            if o not in orow or i not in icol:
                continue  # a coherence without its FRF: not ours to keep
            if x.shape != freq.shape or not np.allclose(x, freq, rtol=1e-12, atol=0.0):
                raise FRFFileError(f"{p}: records on different frequency lines: "
                                   f"{_describe(k, sets[k])} and {_describe(k0, sets[k0])}: "
                                   f"{_first_difference(x, freq, 1e-12)}")
            coherence[:, orow[o], icol[i]] = np.real(sets[k]["data"])
    prov = {"source": "universal file", "file": p.name, "records": len(frf_recs),
            "binary": bool(sets[k0].get("binary", 0))}
    try:
        frf = FRF(freq, H, outputs, inputs, quantity, prov)
    except ValidationError as exc:
        raise FRFFileError(f"{p}: {exc}") from None
    geo = None
    if geometry["node"]:
        geo = {"node": np.asarray(geometry["node"], int),
               **{c: np.asarray(geometry[c], float) for c in "xyz"}}
    return UFFData(frf, coherence, geo, _dof_table(outputs, inputs, geo))


def _dof_table(outputs, inputs, geo) -> list[dict[str, Any]]:
    where = {} if geo is None else {int(n): k for k, n in enumerate(geo["node"])}
    rows = []
    for lab in list(dict.fromkeys(list(outputs) + list(inputs))):
        node, d = parse_dof(lab) if is_dof(lab) else (None, 0)
        k = where.get(node) if node is not None else None
        xyz = {c: float(geo[c][k]) if k is not None else float("nan") for c in "xyz"}
        rows.append({"label": lab, "node": node, "direction": d, **xyz})
    return rows


def read_frf(path: str | os.PathLike):
    """The FRF of a universal file (:func:`read_uff` without the extras)."""
    return read_uff(path).frf


def _node_codes(labels: Sequence[str]) -> dict[str, tuple[int, int]]:
    """(node, signed direction) of each label; labels not of the NODE+DIR form get new node
    numbers above every native one, direction 0 (scalar), and travel in the ID lines."""
    native = {lab: parse_dof(lab) for lab in labels if is_dof(lab)}
    top = max((n for n, _ in native.values()), default=0)
    out = dict(native)
    for lab in labels:
        if lab not in out:
            top += 1
            out[lab] = (top, 0)
    return out


def write_uff(
    frf: Any,
    path: str | os.PathLike,
    *,
    binary: bool = False,
    coherence: np.ndarray | None = None,
    dof_table: Sequence[dict[str, Any]] = (),
    description: str = "fbslab",
) -> None:
    """Write an FRF as dataset 58 records (one per (output, input) pair), atomically.

    Parameters
    ----------
    frf : FRF
        Any quantity; the ordinate's specific data type says which (8 displacement,
        11 velocity, 12 acceleration, over 13 force), with SI unit labels.
    path : path-like
        The ``.uff`` / ``.unv`` file.
    binary : bool
        False: ASCII, ordinates ``%20.11e`` (relative rounding <= 5e-12) and frequencies
        ``%13.5e`` (6 digits; a uniform axis is written as its first line and step). True:
        binary 58b, every value an IEEE double, exact (uneven spacing: the lines themselves).
    coherence : ndarray, shape (n_freq, n_out, n_in), optional
        Written as function-type-6 records after the FRFs (NaN entries skipped).
    dof_table : sequence of dict, optional
        Rows with ``node``, ``x``, ``y``, ``z`` (:attr:`UFFData.dof_table`): the nodes with
        finite coordinates are written first as dataset 2411 (coordinates ``%25.16e``, exact).
    description : str
        ID line 1 of every record.

    Labels of the ``NODE+DIR`` form go to the record's node and direction fields; any other
    label is written in ID line 4 (response) or 5 (reference) and read back from there.
    """

    n_f, n_o, n_i = frf.shape
    codes = _node_codes(list(frf.outputs) + [x for x in frf.inputs if x not in frf.outputs])
    for lab in codes:
        if len(_RSP) + len(lab) > 80:
            raise LabelError(f"label {lab!r} is too long for a universal-file ID line "
                             f"({80 - len(_RSP)} characters at most)")
    if coherence is not None:
        coherence = np.asarray(coherence, float)
        if coherence.shape != frf.shape:
            raise ValidationError(f"coherence: shape {coherence.shape} does not match the "
                                  f"FRF's {frf.shape}")
    f = frf.freq
    df = f[1] - f[0] if n_f > 1 else 1.0
    even = bool(n_f > 1 and not binary and float(f"{df:.5e}") == df
                and float(f"{f[0]:.5e}") == f[0]
                and np.allclose(f[0] + np.arange(n_f) * df, f, rtol=1e-12, atol=0.0))
    if not binary:
        printed = np.array([float(f"{x:.5e}") for x in f])
        moved = np.abs(printed - f)
        if np.any(moved > 1e-12 * np.abs(f)):
            k = int(np.argmax(moved))
            warnings.warn(f"{path}: ASCII universal files print frequencies with 6 significant "
                          f"digits: line {k + 1} ({float(f[k])!r} Hz) is written as "
                          f"{float(printed[k])!r} Hz; write binary 58b (--binary) to keep the lines "
                          "exact", UserWarning, stacklevel=2)
    spec = SPEC_DATA_TYPES[frf.quantity]
    data = frf.data

    def record(o, i, values, func_type):
        rsp, ref = frf.outputs[o], frf.inputs[i]
        (rn, rd), (fn, fd) = codes[rsp], codes[ref]
        d = {"type": 58, "binary": int(bool(binary)), "func_type": func_type,
             "id1": description[:80], "id2": "NONE", "id3": "NONE",
             "id4": _RSP + rsp, "id5": _REF + ref,
             "rsp_node": rn, "rsp_dir": rd, "ref_node": fn, "ref_dir": fd,
             "rsp_ent_name": "NONE", "ref_ent_name": "NONE",
             "abscissa_spacing": int(even), "abscissa_spec_data_type": 18,
             "abscissa_axis_lab": "Frequency", "abscissa_axis_units_lab": "Hz",
             "ordinate_spec_data_type": spec if func_type == 4 else 0,
             "orddenom_spec_data_type": _FORCE if func_type == 4 else 0,
             "ordinate_axis_lab": "FRF" if func_type == 4 else "Coherence",
             "ordinate_axis_units_lab": _UNITS[frf.quantity] if func_type == 4 else "NONE",
             "x": np.array(f), "data": values}
        return d

    dsets = []
    nodes = {int(r["node"]): (r["x"], r["y"], r["z"]) for r in dof_table
             if r.get("node") is not None and np.all(np.isfinite([r["x"], r["y"], r["z"]]))}
    if nodes:
        xyz = np.array(list(nodes.values()), float)
        zeros = np.zeros(len(nodes), int)
        dsets.append({"type": 2411, "node_nums": np.array(list(nodes), int), "def_cs": zeros,
                      "disp_cs": zeros, "color": zeros,
                      "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})
    dsets += [record(o, i, np.array(data[:, o, i]), 4) for o in range(n_o) for i in range(n_i)]
    if coherence is not None:
        dsets += [record(o, i, np.array(coherence[:, o, i]), 6)
                  for o in range(n_o) for i in range(n_i)
                  if not np.any(np.isnan(coherence[:, o, i]))]
    with atomic_path(path, ".uff") as tmp:
        try:
            _pyuff_write(tmp, dsets)
        except Exception as exc:  # pyuff raises bare Exception
            raise FRFFileError(f"{path}: pyuff could not write dataset 58 ({exc})") from None
