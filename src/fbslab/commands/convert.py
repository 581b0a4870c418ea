"""``fbslab convert``: FRF files from one format to another, by extension."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from ..errors import ValidationError
from ..progress import add_quiet_argument

NAME = "convert"
HELP = "convert FRF files between HDF5 (.h5), universal file (.uff/.unv) and CSV (.csv)"
DESCRIPTION = (
    "Converts an FRF file by extension: .h5/.hdf5 (the fbslab.frf format), .uff/.unv "
    "(universal file dataset 58, ASCII or binary 58b, read and written with pyuff; one record "
    "per response/reference pair, assembled into one FRF), .csv (frequency_hz, then "
    "'re OUT/IN', 'im OUT/IN' for every pair). DOF labels of universal files are NODE+DIR "
    "(103+Z, 7-RX); other labels travel in the records' ID lines. Coherence records and node "
    "geometry are carried between .uff and .h5. --quantity converts on the way (exact, "
    "(i w)^p). Universal files are written in ASCII (ordinates to 12 significant digits, "
    "frequencies to 6) unless --binary (58b, exact doubles)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="IN", help="FRF file (.h5, .hdf5, .uff, .unv, .csv)")
    parser.add_argument("output", metavar="OUT", help="FRF file to write (atomically)")
    parser.add_argument("--quantity", choices=("receptance", "mobility", "accelerance"),
                        help="convert to this quantity (default: keep the input's)")
    parser.add_argument("--binary", action="store_true",
                        help="write a universal file as binary 58b (exact) instead of ASCII")
    add_quiet_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..io import FRFData, file_format, read_data, write_data

    inp, out = Path(args.input), Path(args.output)
    file_format(inp)  # an unknown extension is refused before anything is read
    fmt = file_format(out)
    if args.binary and fmt != "uff":
        raise ValidationError(f"--binary: {out} is not a universal file (.uff/.unv)")
    if out.exists() and inp.exists() and out.resolve() == inp.resolve():
        raise ValidationError(f"{out}: is the input file; refusing to overwrite it")
    data = read_data(inp)  # FRFFileError names the file and the record
    frf = data.frf
    if args.quantity and args.quantity != frf.quantity:
        try:
            frf = frf.to(args.quantity)
        except ValidationError as exc:
            raise ValidationError(f"{inp}: {exc}") from None
    dropped = []
    if fmt == "csv" and data.coherence is not None:
        dropped.append("coherence")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        write_data(FRFData(frf, data.coherence, data.geometry, data.dof_table), out,
                   binary=args.binary)
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"warning: {w.message}", file=sys.stderr)
    n_f, n_o, n_i = frf.shape
    note = f"; not in CSV: {', '.join(dropped)}" if dropped else ""
    print(f"{out}: {frf.quantity}, {n_f} lines {frf.freq[0]:g}-{frf.freq[-1]:g} Hz, "
          f"{n_o} outputs x {n_i} inputs{note}")
    return 0
