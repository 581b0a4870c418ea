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

from ._validate import check_band
from .errors import FRFFileError, LabelError, ValidationError

__all__ = ["FRF", "QUANTITIES", "FORMAT", "VERSION", "atomic_path", "check_same_lines"]

FORMAT = "fbslab.frf"
VERSION = 1
#: Power of (i omega) that turns a receptance into the quantity: H_q = (i omega)^p H_receptance.
QUANTITIES: dict[str, int] = {"receptance": 0, "mobility": 1, "accelerance": 2}


def _labels(labels: Iterable[str], what: str) -> tuple[str, ...]:
    if isinstance(labels, str):
        raise ValidationError(f"{what} must be a sequence of labels, got the string {labels!r}")
    out = tuple(str(x) for x in labels)
    seen: set[str] = set()
    for lab in out:
        if not lab or lab != lab.strip():
            raise LabelError(f"{what}: invalid label {lab!r} (empty or surrounded by blanks)")
        if lab in seen:
            raise LabelError(f"{what}: duplicate label {lab!r}")
        seen.add(lab)
    return out


def _validate_freq(freq: Any, what: str = "freq") -> np.ndarray:
    try:
        f = np.asarray(freq, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{what}: not a numeric array ({exc})") from None
    if f.ndim != 1 or f.size == 0:
        raise ValidationError(f"{what}: must be a non-empty 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        bad = int(np.flatnonzero(~np.isfinite(f))[0])
        raise ValidationError(f"{what}: non-finite value at index {bad}")
    if f[0] < 0:
        raise ValidationError(f"{what}: negative frequency {f[0]} Hz")
    if f.size > 1 and np.any(np.diff(f) <= 0):
        bad = int(np.flatnonzero(np.diff(f) <= 0)[0])
        raise ValidationError(
            f"{what}: not strictly increasing at index {bad + 1} "
            f"({f[bad]} Hz then {f[bad + 1]} Hz)"
        )
    return f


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
        """Write the ``fbslab.frf`` v1 file atomically (temporary file, then rename)."""
        import h5py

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
        """Read an ``fbslab.frf`` v1 file; every defect raises :class:`FRFFileError` naming it."""
        import h5py

        p = Path(path)
        if not p.is_file():
            raise FRFFileError(f"{p}: no such file")
        try:
            fh = h5py.File(p, "r")
        except OSError:
            raise FRFFileError(f"{p}: not an HDF5 file") from None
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
            quantity = _attr_str(fh.attrs.get("quantity"))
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
            return cls(freq, H, outputs, inputs, quantity, prov if isinstance(prov, dict) else {})
        except ValidationError as exc:
            raise FRFFileError(f"{p}: {exc}") from None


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
            raise ValidationError(
                f"frequency axes differ: {rname} has {ref.freq.size} lines "
                f"{ref.freq[0]:g}-{ref.freq[-1]:g} Hz, {name} has {frf.freq.size} lines "
                f"{frf.freq[0]:g}-{frf.freq[-1]:g} Hz")
