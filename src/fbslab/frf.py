"""The FRF container and the ``fbslab.frf`` HDF5 file format (version 1).

File layout (``../shared/DESIGN.md``, binding)::

    /            attrs: format="fbslab.frf", version=1, quantity="receptance"|"mobility"|"accelerance"
    /freq        float64 (n_freq,)             Hz, finite, >= 0, strictly increasing
    /H           complex128 (n_freq, n_out, n_in)
    /outputs     UTF-8 strings (n_out,)        response DOF labels
    /inputs      UTF-8 strings (n_in,)         excitation DOF labels

fbslab adds one optional group, ``/provenance``, whose attribute ``json`` holds a JSON object
(noise model, seed, model name, ...). Readers ignore every other group or attribute.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._util import label_tuple, validate_freq
from ._validate import check_band
from .errors import FRFFileError, LabelError, ValidationError

__all__ = ["FRF", "QUANTITIES", "FORMAT", "VERSION", "atomic_path", "check_same_lines"]

FORMAT = "fbslab.frf"
VERSION = 1
#: Power of (i omega) that turns a receptance into the quantity: H_q = (i omega)^p H_receptance.
QUANTITIES: dict[str, int] = {"receptance": 0, "mobility": 1, "accelerance": 2}
#: Extensions read and written by :mod:`fbslab.io` rather than as HDF5.
_FOREIGN = (".uff", ".unv", ".csv")


# The label-table and frequency-axis checks live in fbslab._util (shared by every stage);
# these private names stay for the modules that import them from here.
_labels = label_tuple
_validate_freq = validate_freq


def atomic_path(path: str | os.PathLike, suffix: str = ".tmp"):
    """Context manager yielding a temporary path next to ``path``; renamed onto it on success.

    A failure inside the block removes the temporary file and leaves ``path`` untouched.
    """
    return _AtomicPath(Path(path), suffix)


class _AtomicPath:
    def __init__(self, path: Path, suffix: str):
        self.path = path
        self.suffix = suffix

    def __enter__(self) -> Path:
        directory = self.path.parent if str(self.path.parent) else Path(".")
        if not directory.is_dir():
            raise ValidationError(f"{self.path}: output folder {directory} does not exist")
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=self.suffix, dir=directory)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual mode
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


class FRF:
    """Frequency response functions of one component or assembly, with labelled DOFs.

    Parameters
    ----------
    freq : array_like, shape (n_freq,)
        Frequency lines in Hz, finite, >= 0, strictly increasing.
    data : array_like, shape (n_freq, n_out, n_in)
        Complex FRF values (m/N, m/(N m), rad/N, ... for a receptance).
    outputs, inputs : sequence of str
        Response and excitation DOF labels, each unique.
    quantity : {"receptance", "mobility", "accelerance"}
        What ``data`` holds. Conversion between them is exact: ``to(quantity)``.
    provenance : mapping, optional
        JSON-serialisable facts about the data (noise model, seed, source model).
    copy : bool
        False adopts ``data`` without a copy when it already is a complex128 array (it is then
        flagged read-only); the values are validated all the same.

    All attributes are read-only; the arrays are copies flagged non-writeable.
    """

    __slots__ = ("_freq", "_data", "_outputs", "_inputs", "_quantity", "_provenance",
                 "_oidx", "_iidx")

    def __init__(
        self,
        freq: Any,
        data: Any,
        outputs: Sequence[str],
        inputs: Sequence[str],
        quantity: str = "receptance",
        provenance: Mapping[str, Any] | None = None,
        *,
        copy: bool = True,
    ) -> None:
        f = _validate_freq(freq)
        try:
            # copy=False adopts a complex128 array as it is (and flags it read-only): for
            # results computed in fbslab, whose copy would double the peak memory.
            h = np.array(data, dtype=np.complex128, copy=True if copy else None)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"data: not a numeric array ({exc})") from None
        outs = _labels(outputs, "outputs")
        ins = _labels(inputs, "inputs")
        expected = (f.size, len(outs), len(ins))
        if h.shape != expected:
            raise ValidationError(
                f"data: shape {h.shape} does not match (n_freq, n_out, n_in) = {expected}"
            )
        if not np.all(np.isfinite(h)):
            k, o, i = np.argwhere(~np.isfinite(h))[0]
            raise ValidationError(
                f"data: non-finite value at {f[k]} Hz, output {outs[o]!r}, input {ins[i]!r}"
            )
        if quantity not in QUANTITIES:
            raise ValidationError(
                f"quantity: unknown {quantity!r}; expected one of {', '.join(QUANTITIES)}"
            )
        prov = dict(provenance or {})
        try:
            json.dumps(prov)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"provenance: not JSON-serialisable ({exc})") from None
        f.flags.writeable = False
        h.flags.writeable = False
        self._freq = f
        self._data = h
        self._outputs = outs
        self._inputs = ins
        self._quantity = quantity
        self._provenance = prov
        self._oidx = {lab: k for k, lab in enumerate(outs)}
        self._iidx = {lab: k for k, lab in enumerate(ins)}

    # ------------------------------------------------------------------ attributes
    @property
    def freq(self) -> np.ndarray:
        """Frequency lines in Hz, shape (n_freq,)."""
        return self._freq

    @property
    def omega(self) -> np.ndarray:
        """Angular frequencies in rad/s, shape (n_freq,)."""
        return 2.0 * np.pi * self._freq

    @property
    def data(self) -> np.ndarray:
        """FRF values, complex, shape (n_freq, n_out, n_in)."""
        return self._data

    @property
    def outputs(self) -> tuple[str, ...]:
        return self._outputs

    @property
    def inputs(self) -> tuple[str, ...]:
        return self._inputs

    @property
    def quantity(self) -> str:
        return self._quantity

    @property
    def provenance(self) -> dict[str, Any]:
        """A copy of the provenance mapping."""
        return dict(self._provenance)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self._data.shape  # type: ignore[return-value]

    def __repr__(self) -> str:
        f = self._freq
        return (
            f"FRF({self._quantity}, {f.size} lines {f[0]:g}-{f[-1]:g} Hz, "
            f"{len(self._outputs)} outputs x {len(self._inputs)} inputs)"
        )

    # ------------------------------------------------------------------ selection
    def output_index(self, labels: Iterable[str]) -> np.ndarray:
        """Row indices of output labels; :class:`LabelError` names an unknown label."""
        return self._index(labels, self._oidx, "output")

    def input_index(self, labels: Iterable[str]) -> np.ndarray:
        """Column indices of input labels; :class:`LabelError` names an unknown label."""
        return self._index(labels, self._iidx, "input")

    @staticmethod
    def _index(labels: Iterable[str], table: dict[str, int], what: str) -> np.ndarray:
        if isinstance(labels, str):
            labels = [labels]
        idx = []
        for lab in labels:
            if lab not in table:
                raise LabelError(f"unknown {what} label {lab!r}")
            idx.append(table[lab])
        return np.asarray(idx, dtype=int)

    def block(self, outputs: Iterable[str] | None = None,
              inputs: Iterable[str] | None = None) -> np.ndarray:
        """The data block of the given labels, shape (n_freq, len(outputs), len(inputs))."""
        o = slice(None) if outputs is None else self.output_index(outputs)
        i = slice(None) if inputs is None else self.input_index(inputs)
        return self._data[:, o][:, :, i]

    def select(
        self,
        outputs: Iterable[str] | None = None,
        inputs: Iterable[str] | None = None,
        band: tuple[float, float] | None = None,
    ) -> FRF:
        """A new FRF restricted to some outputs, inputs and a frequency band [fmin, fmax] Hz
        (inclusive; ``0 <= fmin < fmax``, :class:`ValidationError` otherwise)."""
        def as_tuple(labels, default):
            if labels is None:
                return default
            return (labels,) if isinstance(labels, str) else tuple(labels)

        outs, ins = as_tuple(outputs, self._outputs), as_tuple(inputs, self._inputs)
        data = self.block(outs, ins)
        freq = self._freq
        if band is not None:
            lo, hi = check_band(band)
            keep = (freq >= lo) & (freq <= hi)
            if not np.any(keep):
                raise ValidationError(f"band {lo:g}:{hi:g} Hz holds no line of {self!r}")
            freq, data = freq[keep], data[keep]
        return FRF(freq, data, outs, ins, self._quantity, self._provenance)

    def with_data(self, data: Any, provenance: Mapping[str, Any] | None = None) -> FRF:
        """Same axes and labels, new data (and optionally new provenance)."""
        prov = self._provenance if provenance is None else provenance
        return FRF(self._freq, data, self._outputs, self._inputs, self._quantity, prov)

    # ------------------------------------------------------------------ conversion
    def to(self, quantity: str) -> FRF:
        """Exact conversion between receptance, mobility and accelerance.

        ``H_q = (i omega)^(p_q - p_self) H_self`` with p = 0, 1, 2 for receptance, mobility,
        accelerance. Dividing by omega at a 0 Hz line is refused.
        """
        if quantity not in QUANTITIES:
            raise ValidationError(
                f"quantity: unknown {quantity!r}; expected one of {', '.join(QUANTITIES)}"
            )
        p = QUANTITIES[quantity] - QUANTITIES[self._quantity]
        if p == 0:
            return self
        iw = 1j * self.omega
        if p < 0 and self._freq[0] == 0.0:
            raise ValidationError(
                f"cannot convert {self._quantity} to {quantity}: the 0 Hz line would divide by zero"
            )
        factor = iw**p
        return FRF(self._freq, self._data * factor[:, None, None], self._outputs, self._inputs,
                   quantity, self._provenance)

    def same_axis(self, other: FRF, rtol: float = 1e-12) -> bool:
        """True when ``other`` has the same frequency lines (to ``rtol`` relative)."""
        a, b = self._freq, other.freq
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=rtol, atol=0.0))

    # ------------------------------------------------------------------ file I/O
    def write(self, path: str | os.PathLike) -> None:
        """Write the ``fbslab.frf`` v1 file atomically (temporary file, then rename).

        ``.uff`` / ``.unv`` and ``.csv`` paths are written by :func:`fbslab.io.write_frf`
        (ASCII dataset 58; CSV) instead.
        """
        import h5py

        if Path(path).suffix.lower() in _FOREIGN:
            from .io import write_frf

            write_frf(self, path)
            return
        strdt = h5py.string_dtype("utf-8")
        with atomic_path(path, ".h5") as tmp:
            with h5py.File(tmp, "w") as fh:
                fh.attrs["format"] = FORMAT
                fh.attrs["version"] = VERSION
                fh.attrs["quantity"] = self._quantity
                fh.create_dataset("freq", data=self._freq, dtype="float64")
                fh.create_dataset("H", data=self._data, dtype="complex128")
                fh.create_dataset("outputs", data=list(self._outputs), dtype=strdt)
                fh.create_dataset("inputs", data=list(self._inputs), dtype=strdt)
                if self._provenance:
                    g = fh.create_group("provenance")
                    g.attrs["json"] = json.dumps(self._provenance)

    @classmethod
    def read(cls, path: str | os.PathLike) -> FRF:
        """Read an FRF file by its extension; every defect raises :class:`FRFFileError` naming it.

        ``.uff`` / ``.unv``: universal file, dataset 58 (:func:`fbslab.io.uff.read_frf`);
        ``.csv``: :func:`fbslab.io.csv.read_csv`; anything else (``.h5``, ``.hdf5``): the
        ``fbslab.frf`` v1 HDF5 file. A file without the ``quantity`` attribute is a receptance.
        """
        import h5py

        p = Path(path)
        if p.suffix.lower() in _FOREIGN:
            from .io import read_frf

            return read_frf(p)
        if not p.is_file():
            raise FRFFileError(f"{p}: no such file")
        try:
            fh = h5py.File(p, "r")
        except OSError:
            raise FRFFileError(f"{p}: not an HDF5 file (FRF files are read by extension: "
                               ".h5/.hdf5, .uff/.unv, .csv)") from None
        with fh:
            fmt = _attr_str(fh.attrs.get("format"))
            if fmt != FORMAT:
                raise FRFFileError(f"{p}: unknown format {fmt!r} (expected {FORMAT!r})")
            version = fh.attrs.get("version")
            try:
                vnum = int(np.asarray(version).item())
            except (TypeError, ValueError):
                raise FRFFileError(f"{p}: missing or invalid version attribute {version!r}") from None
            if vnum != VERSION:
                raise FRFFileError(f"{p}: unsupported version {vnum} (this reader knows {VERSION})")
            # the contract: a file without the quantity attribute holds a receptance
            quantity = _attr_str(fh.attrs.get("quantity", "receptance"))
            if quantity not in QUANTITIES:
                raise FRFFileError(f"{p}: unknown quantity {quantity!r}")
            for name in ("freq", "H", "outputs", "inputs"):
                if name not in fh or not isinstance(fh[name], h5py.Dataset):
                    raise FRFFileError(f"{p}: missing dataset /{name}")
            freq = fh["freq"][()]
            H = fh["H"][()]
            outputs = _read_labels(fh["outputs"])
            inputs = _read_labels(fh["inputs"])
            prov: dict[str, Any] = {}
            if "provenance" in fh and "json" in fh["provenance"].attrs:
                try:
                    prov = json.loads(_attr_str(fh["provenance"].attrs["json"]) or "{}")
                except json.JSONDecodeError:
                    prov = {}
        if np.asarray(H).dtype.kind not in "fc" or np.asarray(freq).dtype.kind not in "fiu":
            raise FRFFileError(f"{p}: /H must be complex and /freq real")
        try:
            # copy=False: h5py's array is fresh, adopting it keeps one copy of a big file
            return cls(freq, H, outputs, inputs, quantity, prov if isinstance(prov, dict) else {},
                       copy=False)
        except ValidationError as exc:
            raise FRFFileError(f"{p}: {exc}") from None


def write_streaming(path: str | os.PathLike, freq: Any, outputs: Sequence[str],
                    inputs: Sequence[str], quantity: str,
                    blocks: Iterable[tuple[slice, np.ndarray]],
                    provenance: Mapping[str, Any] | None = None) -> None:
    """Write an ``fbslab.frf`` v1 file whose ``/H`` arrives in blocks of frequency lines.

    ``/H`` is created with its final shape (n_freq, n_out, n_in) and filled block by block, so
    a result larger than memory can be written; the file appears only when every line has
    been written (``atomic_path``), else nothing is left.

    Parameters
    ----------
    path : path-like
    freq : array_like, shape (n_freq,)
        Lines in Hz.
    outputs, inputs : sequence of str
    quantity : {"receptance", "mobility", "accelerance"}
    blocks : iterable of (slice, ndarray)
        Disjoint slices of lines (steps of 1) and their data, shape (len, n_out, n_in).
    provenance : mapping, optional
        JSON-serialisable.
    """
    import h5py

    f = _validate_freq(freq)
    outs, ins = _labels(outputs, "outputs"), _labels(inputs, "inputs")
    if quantity not in QUANTITIES:
        raise ValidationError(f"quantity: unknown {quantity!r}; expected one of {', '.join(QUANTITIES)}")
    prov = json.dumps(dict(provenance or {}))
    shape = (f.size, len(outs), len(ins))
    written = np.zeros(f.size, bool)
    strdt = h5py.string_dtype("utf-8")
    with atomic_path(path, ".h5") as tmp:
        with h5py.File(tmp, "w") as fh:
            fh.attrs["format"] = FORMAT
            fh.attrs["version"] = VERSION
            fh.attrs["quantity"] = quantity
            fh.create_dataset("freq", data=f, dtype="float64")
            ds = fh.create_dataset("H", shape=shape, dtype="complex128")
            fh.create_dataset("outputs", data=list(outs), dtype=strdt)
            fh.create_dataset("inputs", data=list(ins), dtype=strdt)
            for sl, data in blocks:
                lines = range(f.size)[sl]
                if np.asarray(data).shape != (len(lines),) + shape[1:]:
                    raise ValidationError(f"{path}: block of lines {sl} has shape "
                                          f"{np.shape(data)}, expected {(len(lines),) + shape[1:]}")
                if not np.all(np.isfinite(data)):
                    k = lines[int(np.argwhere(~np.isfinite(data))[0][0])]
                    raise ValidationError(f"{path}: non-finite value at {f[k]:g} Hz")
                ds[sl] = data
                written[sl] = True
            if not written.all():
                k = int(np.flatnonzero(~written)[0])
                raise ValidationError(f"{path}: line {k} ({f[k]:g} Hz) was never written")
            if provenance:
                fh.create_group("provenance").attrs["json"] = prov


def _attr_str(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _attr_str(value.item())
    return str(value)


def _read_labels(ds: Any) -> list[str]:
    raw = ds[()]
    arr = np.atleast_1d(raw)
    if arr.ndim != 1:
        raise FRFFileError(f"/{ds.name.strip('/')} must be a 1-D array of strings")
    out = []
    for x in arr:
        out.append(x.decode("utf-8") if isinstance(x, bytes | np.bytes_) else str(x))
    return out


def check_same_lines(frfs: Sequence[Any], names: Sequence[str]) -> None:
    """Every item an :class:`FRF`, all on the frequency lines of the first.

    Raises
    ------
    ValidationError
        Naming the item that is not an FRF, or both FRFs and their lines when the axes differ.
    """
    for frf, name in zip(frfs, names):
        if not isinstance(frf, FRF):
            raise ValidationError(f"{name}: expected an fbslab.FRF, got {type(frf).__name__}")
    ref, rname = frfs[0], names[0]
    for frf, name in zip(frfs[1:], names[1:]):
        if not ref.same_axis(frf):
            raise ValidationError(_axis_difference(ref.freq, frf.freq, rname, name))


def _axis_difference(a: np.ndarray, b: np.ndarray, aname: str, bname: str,
                     rtol: float = 1e-12) -> str:
    """Where two frequency axes differ (the test of :meth:`FRF.same_axis`): the first
    differing line (counted from 1) with both values, and the largest difference."""
    n = min(a.size, b.size)
    head = (f"frequency axes differ: {aname} has {a.size} lines {a[0]:g}-{a[-1]:g} Hz, "
            f"{bname} has {b.size} lines {b[0]:g}-{b[-1]:g} Hz; ")
    d = np.abs(a[:n] - b[:n])
    bad = np.flatnonzero(d > rtol * np.abs(b[:n]))
    if bad.size == 0:  # the common lines agree: only the counts differ
        return f"{head}their first {n} lines agree"
    k, j = int(bad[0]), int(np.argmax(d))
    rel = d[j] / abs(b[j]) if b[j] else float("inf")
    return (f"{head}first differing line {k + 1}: {float(a[k])!r} Hz in {aname}, "
            f"{float(b[k])!r} Hz in {bname}; largest difference {d[j]:.3g} Hz at line {j + 1} "
            f"({rel:.3g} relative)")
