"""``fbslab couple``: LM-FBS coupling of subsystem FRF files (rigid and flexible interfaces)."""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np

from ..errors import ValidationError
from ..progress import add_quiet_argument, progress
from ._common import distinct_files, parse_labels, parse_pair

NAME = "couple"
HELP = "couple subsystem FRF files by LM-FBS (rigid interfaces and flexible joints)"
DESCRIPTION = (
    "LM-FBS coupling of subsystem FRFs (fbslab.frf HDF5 files). --interface A=B imposes rigid "
    "compatibility u_A = u_B; --joint A=B:k=K[,c=C][,m=M] puts a flexible joint "
    "Z_J = k + i w c - w^2 m between A and B instead (SI units: N/m, N s/m, kg, or N m/rad, "
    "N m s/rad, kg m^2 for rotations). Labels must be unique across the files. OUT.h5 holds "
    "every DOF of every subsystem (both sides of each interface), or the subset asked for. "
    "The result is streamed to OUT.h5 in chunks of lines (it never has to fit in memory); a "
    "job whose inputs or working set will not fit is refused before computing, with the bytes "
    "it needs (FBSLAB_MEMORY=8G sets the memory it may use)."
)

_JOINT_KEYS = ("k", "c", "m")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("subsystems", nargs="+", metavar="SUB.h5", help="subsystem FRF files")
    parser.add_argument("--interface", action="append", default=[], metavar="A=B",
                        help="rigid interface pair (repeatable)")
    parser.add_argument("--joint", action="append", default=[], metavar="A=B:k=K[,c=C][,m=M]",
                        help="flexible joint between A and B (repeatable)")
    parser.add_argument("--outputs", metavar="L1,L2,...", help="response DOFs to compute")
    parser.add_argument("--inputs", metavar="L1,L2,...", help="excitation DOFs to compute")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.h5",
                        help="coupled FRF file (written atomically)")
    add_quiet_argument(parser)


def parse_joint(text: str):
    """``"A=B:k=1e6,c=20,m=0"`` -> ``Joint("A", "B", k=1e6, c=20, m=0)``; every defect raises
    a :class:`ValidationError` naming the offending text or value."""
    from ..models import Joint

    if ":" not in text:
        raise ValidationError(f"--joint {text!r}: expected A=B:k=K[,c=C][,m=M]")
    pair, _, params = text.partition(":")
    a, b = parse_pair(pair, f"--joint {text!r}")
    values: dict[str, float] = {}
    for item in params.split(","):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq:
            raise ValidationError(f"--joint {text!r}: expected KEY=VALUE, got {item.strip()!r}")
        if key not in _JOINT_KEYS:
            raise ValidationError(f"--joint {text!r}: unknown key {key!r} (expected k, c, m)")
        if key in values:
            raise ValidationError(f"--joint {text!r}: {key} given twice")
        try:
            v = float(val)
        except ValueError:
            raise ValidationError(f"--joint {text!r}: {key}={val.strip()!r} is not a number") \
                from None
        if not math.isfinite(v):
            raise ValidationError(f"--joint {text!r}: {key}={val.strip()} is not finite")
        if key in ("k", "c") and v < 0:
            raise ValidationError(f"--joint {text!r}: {key}={val.strip()} must be >= 0")
        values[key] = v
    if "k" not in values:
        raise ValidationError(f"--joint {text!r}: missing k (the joint stiffness)")
    return Joint(a, b, **values)


def _input_bytes(files: list[str]) -> int:
    """Peak bytes of reading the ``.h5`` inputs, from the ``/H`` shapes in their headers: all of
    them, plus the largest once more (the reader holds a file's array twice while it validates
    it). 0 for another format or an unreadable file: the reader then names the defect."""
    total = largest = 0
    for p in files:
        if not p.lower().endswith((".h5", ".hdf5")):
            continue
        try:
            import h5py

            with h5py.File(p, "r") as fh:
                ds = fh.get("H")
                if ds is not None and hasattr(ds, "shape"):
                    size = int(np.prod(ds.shape)) * 16
                    total, largest = total + size, max(largest, size)
        except (OSError, ValueError, TypeError):
            continue
    return total + largest


def run(args: argparse.Namespace) -> int:
    from .._util import check_memory
    from ..coupling import couple, couple_to_file
    from ..frf import FRF

    files = [str(p) for p in args.subsystems]
    distinct_files(files, "subsystem file")
    interfaces: list = [parse_pair(t, "--interface") for t in args.interface]
    joints = [parse_joint(t) for t in args.joint]
    if not interfaces and not joints:
        raise ValidationError("nothing to couple: give at least one --interface A=B or "
                              "--joint A=B:k=K")
    outputs = parse_labels(args.outputs, "--outputs")
    inputs = parse_labels(args.inputs, "--inputs")
    # The inputs are read whole; refuse at once if they alone will not fit. The result is
    # streamed to the file in chunks of lines (couple_to_file), never held whole.
    check_memory(_input_bytes(files), f"reading {len(files)} subsystem files",
                 "couple smaller files (fewer DOFs or lines)")
    try:
        subsystems = []
        with progress("couple: reading", total=len(files)) as bar:
            for p in files:
                subsystems.append(FRF.read(p))  # FRFFileError names the file
                bar.update(note=Path(p).name)
    except MemoryError:
        raise ValidationError(f"not enough memory to read the subsystem files {files}") from None
    prov = {
        "command": "fbslab couple",
        "files": files,
        "rigid": [f"{a}={b}" for a, b in interfaces],
        "joints": [{"a": j.a, "b": j.b, "k": j.k, "c": j.c, "m": j.m} for j in joints],
    }
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if Path(args.output).suffix.lower() in (".h5", ".hdf5", ".hdf"):
            outs, ins, info = couple_to_file(args.output, subsystems, interfaces + joints,
                                             outputs, inputs, names=files, provenance=prov)
        else:  # a universal or CSV file: coupled in memory, then written by its writer
            with progress("couple", total=2) as bar:
                bar.update(0, note="coupling")
                coupled, info = couple(subsystems, interfaces + joints, outputs, inputs,
                                       names=files, return_info=True)
                bar.update(note=f"writing {args.output}")
                coupled.write(args.output)
                bar.update()
            outs, ins = coupled.outputs, coupled.inputs
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    freq_hz, cond = info.worst_line
    print(f"{args.output}: {len(outs)} outputs x {len(ins)} inputs, "
          f"{info.freq.size} lines, max condition number {cond:.3g} at {freq_hz:g} Hz")
    return 0
