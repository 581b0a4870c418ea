"""LM-FBS coupling (de Klerk, Rixen & Voormeeren 2008): in memory, or streamed to a file."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._util import chunk_lines
from ..errors import LabelError, ValidationError
from ..frf import FRF, QUANTITIES, write_streaming
from ..progress import progress
from ._operators import Ref, _Sub
from ._parsing import (
    _as_label_list,
    _check_frfs,
    _check_rigid_cycles,
    _joint_receptance,
    _label_owner,
    _need,
    _output_refs,
    _parse_interfaces,
    _Row,
    _subsystem_names,
)
from ._solver import _check_room, _engine, _parse_regularization, _solve, _wrap
from ._types import COND_THRESHOLD, CouplingInfo, Interface

#: Lines per chunk written to the file by :func:`couple_to_file` (bytes of one chunk).
STREAM_CHUNK_BYTES = 256 * 2**20


# ====================================================================== public functions
def couple(
    subsystems: Sequence[FRF],
    interfaces: Sequence[Interface],
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    *,
    regularization: Mapping[str, Any] | None = None,
    return_info: bool = False,
    names: Sequence[str] | None = None,
    cond_threshold: float = COND_THRESHOLD,
) -> FRF | tuple[FRF, CouplingInfo]:
    """LM-FBS coupling of any number of subsystems (de Klerk et al. 2008, eq. 1 above).

    Parameters
    ----------
    subsystems : sequence of FRF
        Subsystem FRFs on the same frequency lines and of the same quantity; DOF labels unique
        across subsystems. Each interface DOF must be both an output and an input of its
        subsystem; each requested output (input) must be an output (input) of its subsystem.
    interfaces : sequence
        ``(a, b)``: rigid, ``u_a = u_b``; :class:`~fbslab.models.Joint` ``(a, b, k, c, m)``:
        flexible, ``Z_J = k + i w c - w^2 m`` (N/m, N s/m, kg or the rotational units),
        ``b=None`` grounds ``a``; :class:`JointMatrix`: a full joint impedance between two
        DOF sets. Both labels of a pair may lie in the same subsystem; a DOF may appear in
        several pairs (multi-point constraint), but rigid pairs may not form a cycle.
    outputs, inputs : sequence of str, optional
        Labels of the block to compute; by default every output (input) of every subsystem
        in order, both sides of each interface. Only this block is computed.
    regularization : dict, optional
        ``{"method": "tsvd", "rcond": r}`` or ``{"method": "tikhonov", "alpha": a}`` (module
        docstring).
    return_info : bool
        Also return a :class:`CouplingInfo` (per-line condition numbers, from a batched SVD).
    names : sequence of str, optional
        Names of the subsystems in messages and provenance (default: from their provenance).
    cond_threshold : float
        Condition number above which an :class:`IllConditionedWarning` is raised.

    Returns
    -------
    FRF, data shape (n_freq, n_out, n_in), and a CouplingInfo if ``return_info``.

    Raises
    ------
    ValidationError, LabelError
        Bad input, naming the subsystem, label or value; or, before anything is computed, a
        result that will not fit in memory (``MemAvailable`` or ``$FBSLAB_MEMORY``), with the
        bytes it needs: ask for a block, or stream it to a file with :func:`couple_to_file`.
    SingularInterfaceError
        The interface problem is singular at some line (named, in Hz).
    """
    job = _couple_setup(subsystems, interfaces, outputs, inputs, regularization, names)
    H, cond, rinfo, truncated = _engine(*job.engine_args, cond_threshold, return_info,
                                        "coupling")
    frf = _wrap(job.freq, H, job.outputs, job.inputs, job.quantity, job.provenance(cond))
    if not return_info:
        return frf
    return frf, job.info(cond, rinfo, truncated)


@dataclass
class _CoupleJob:
    """A validated coupling: the engine's arguments and what the result is labelled with."""

    freq: np.ndarray
    quantity: str
    subs: list[_Sub]
    out_refs: list[Ref]
    in_refs: list[Ref]
    crow: list[tuple[Ref, Ref | None]]
    yj: list[tuple[np.ndarray, np.ndarray]]
    reg: dict | None
    rows: list[_Row]
    snames: list[str]

    @property
    def engine_args(self) -> tuple:
        return (self.subs, self.freq, self.out_refs, self.in_refs, self.crow, self.crow,
                self.yj, self.reg)

    @property
    def outputs(self) -> list[str]:
        return [lab for _, lab in self.out_refs]

    @property
    def inputs(self) -> list[str]:
        return [lab for _, lab in self.in_refs]

    def provenance(self, cond: np.ndarray | None) -> dict[str, Any]:
        prov: dict[str, Any] = {
            "source": "coupling",
            "method": "LM-FBS",
            "subsystems": self.snames,
            "interfaces": [r.text for r in self.rows],
        }
        if self.reg is not None:
            prov["regularization"] = self.reg
        if cond is not None:
            k = int(np.argmax(cond))
            prov["max_condition"] = float(cond[k]) if np.isfinite(cond[k]) else None
            prov["worst_line_hz"] = float(self.freq[k])
        return prov

    def info(self, cond, rinfo, truncated) -> CouplingInfo:
        return CouplingInfo(self.freq, cond, tuple(r.text for r in self.rows), rinfo,
                            truncated)  # type: ignore[arg-type]


def _couple_setup(subsystems, interfaces, outputs, inputs, regularization, names) -> _CoupleJob:
    """Validate a coupling's arguments (every check of :func:`couple`), nothing computed."""
    if isinstance(subsystems, FRF) or not isinstance(subsystems, Sequence) or not subsystems:
        raise ValidationError("subsystems: expected a non-empty list of FRF")
    subsystems = list(subsystems)
    snames = _subsystem_names(subsystems, names)
    _check_frfs(subsystems, snames)
    freq = subsystems[0].freq
    quantity = subsystems[0].quantity
    subs = [_Sub(nm, frf, 1.0, frf._oidx, frf._iidx) for nm, frf in zip(snames, subsystems)]
    owner = _label_owner(subs)
    rows, blocks = _parse_interfaces(interfaces)
    if not rows:
        raise ValidationError("interfaces: nothing to couple (no pair, Joint or JointMatrix)")

    def ref(label: str, context: str) -> Ref:
        if label not in owner:
            raise LabelError(f"{context}: unknown DOF label {label!r} (in no subsystem)")
        s = owner[label]
        _need(subs[s], label, context)
        return (s, label)

    crow: list[tuple[Ref, Ref | None]] = []
    for r in rows:
        ctx = f"interface {r.text}"
        crow.append((ref(r.a, ctx), None if r.b is None else ref(r.b, ctx)))
    _check_rigid_cycles(rows)

    out_refs = _output_refs(subs, owner, _as_label_list(outputs, "outputs"), "rows")
    in_refs = _output_refs(subs, owner, _as_label_list(inputs, "inputs"), "cols")
    reg = _parse_regularization(regularization)
    omega = 2 * np.pi * freq
    power = QUANTITIES[quantity]
    yj = [(np.asarray(idx, dtype=int), _joint_receptance(blk, omega, freq, power))
          for idx, blk in blocks]
    return _CoupleJob(freq, quantity, subs, out_refs, in_refs, crow, yj, reg, rows, snames)


def couple_to_file(
    path: str | os.PathLike,
    subsystems: Sequence[FRF],
    interfaces: Sequence[Interface],
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    *,
    regularization: Mapping[str, Any] | None = None,
    names: Sequence[str] | None = None,
    cond_threshold: float = COND_THRESHOLD,
    provenance: Mapping[str, Any] | None = None,
    chunk_bytes: int | None = None,
) -> tuple[tuple[str, ...], tuple[str, ...], CouplingInfo]:
    """:func:`couple`, streamed to an ``fbslab.frf`` file in chunks of frequency lines.

    The interface problem is solved on every line first (it is small: ``n_B`` rows); then the
    coupled block ``Y_C[o, i]`` is assembled ``chunk_bytes`` at a time and written into the
    file's ``/H`` dataset, created with its final shape. Peak memory: the inputs, the interface
    solution and one chunk, instead of the inputs and the whole output. The file appears only
    when complete (:func:`fbslab.frf.write_streaming`, through ``atomic_path``).

    Parameters
    ----------
    path : path-like
        The output file (``.h5``).
    subsystems, interfaces, outputs, inputs, regularization, names, cond_threshold
        As in :func:`couple`.
    provenance : mapping, optional
        Merged over the coupling's own provenance (e.g. the command and its files).
    chunk_bytes : int, optional
        Bytes of the output assembled at once (default :data:`STREAM_CHUNK_BYTES`, 256 MiB).

    Returns
    -------
    outputs, inputs : tuple of str
        The labels of the written block.
    info : CouplingInfo
        Per-line condition numbers (exact, from a batched SVD of the interface matrix).

    Raises
    ------
    As :func:`couple`; ``ValidationError`` when even the interface problem will not fit in
    memory.
    """
    job = _couple_setup(subsystems, interfaces, outputs, inputs, regularization, names)
    return _stream(path, job, cond_threshold, provenance, chunk_bytes)


def _stream(path: str | os.PathLike, job: _CoupleJob, cond_threshold: float,
            provenance: Mapping[str, Any] | None, chunk_bytes: int | None
            ) -> tuple[tuple[str, ...], tuple[str, ...], CouplingInfo]:
    """The streaming engine of :func:`couple_to_file` (as deep as :func:`_engine`, for the
    warnings' stacklevel)."""
    n_f, n_o, n_i = job.freq.size, len(job.out_refs), len(job.in_refs)
    budget = STREAM_CHUNK_BYTES if chunk_bytes is None else int(chunk_bytes)
    chunks = chunk_lines(n_f, 16 * max(n_o * n_i, 1), budget)
    step = chunks[0].stop - chunks[0].start
    _check_room(n_f, job.out_refs, job.in_refs, len(job.crow), len(job.crow), "coupling",
                out_bytes=16 * step * n_o * n_i, hint="ask for fewer DOFs with --outputs/"
                "--inputs (or outputs=/inputs=)")
    sol, cond, rinfo, truncated = _solve(*job.engine_args, cond_threshold, True, "coupling")
    prov = job.provenance(cond)
    prov.update(provenance or {})
    buf = np.empty((step, n_o, n_i), complex)

    def blocks(bar):
        for sl in chunks:
            block = sol.fill(buf[: sl.stop - sl.start], sl)
            yield sl, block
            bar.update(note=f"{sl.stop}/{n_f} lines written")  # once the chunk is in the file

    # one step per chunk of lines (fbslab.progress: stderr, off when it is not a terminal)
    with progress("coupling", total=len(chunks)) as bar:
        write_streaming(path, job.freq, job.outputs, job.inputs, job.quantity, blocks(bar),
                        prov)
    return tuple(job.outputs), tuple(job.inputs), job.info(cond, rinfo, truncated)
