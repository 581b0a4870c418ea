"""``fbslab plot``: magnitude (dB) and phase (deg) against frequency (Hz) of FRF files."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ValidationError
from ..progress import add_quiet_argument
from ._common import distinct_files, parse_band, parse_labels

NAME = "plot"
HELP = "plot FRFs: magnitude (dB) and phase (deg) against frequency (Hz)"
DESCRIPTION = (
    "Draws the chosen FRFs of one or more files (.h5, .uff/.unv, .csv) overlaid: magnitude in "
    "dB re 1 SI unit above the phase in degrees, against frequency in Hz, one legend entry per "
    "FRF (OUT/IN, prefixed by the file name when several files are given). --outputs and "
    "--inputs choose the entries (default: all), --band FMIN:FMAX the span in Hz. Noisy "
    "phases are drawn as dots where the magnitude is above the noise floor. At most "
    f"{20} FRFs per figure. The figure is written atomically (PNG, or by the suffix: .pdf, .svg)."
)

MAX_CURVES = 20


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs_", nargs="+", metavar="IN", help="FRF file(s)")
    parser.add_argument("--outputs", metavar="L1,L2,...", help="response DOFs to draw")
    parser.add_argument("--inputs", metavar="L1,L2,...", help="excitation DOFs to draw")
    parser.add_argument("--band", metavar="FMIN:FMAX", help="frequency span in Hz")
    parser.add_argument("--title", help="figure title (default: the file name(s))")
    parser.add_argument("-o", "--output", required=True, metavar="FIG.png",
                        help="figure file (written atomically)")
    add_quiet_argument(parser)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from ..frf import FRF
    from ..plot.frf import Curve, frf_figure, save_figure

    files = [str(p) for p in args.inputs_]
    distinct_files(files, "FRF file")
    out = Path(args.output)
    if out.suffix.lower() not in ("", ".png", ".pdf", ".svg"):
        raise ValidationError(f"-o: {out}: expected a .png, .pdf or .svg file")
    if any(Path(f).resolve() == out.resolve() for f in files if Path(f).exists()):
        raise ValidationError(f"-o: {out} is an input file; refusing to overwrite it")
    outputs = parse_labels(args.outputs, "--outputs")
    inputs = parse_labels(args.inputs, "--inputs")
    band = parse_band(args.band)
    curves = []
    quantities = set()
    for name in files:
        frf = FRF.read(name)  # FRFFileError names the file
        try:
            sel = frf.select(outputs, inputs, band)
        except ValidationError as exc:
            raise ValidationError(f"{name}: {exc}") from None
        quantities.add(sel.quantity)
        prefix = f"{Path(name).name}: " if len(files) > 1 else ""
        for o in sel.outputs:
            for i in sel.inputs:
                curves.append(Curve.from_frf(sel, o, i, f"{prefix}{o}/{i}"))
                if len(curves) > MAX_CURVES:
                    raise ValidationError(
                        f"more than {MAX_CURVES} FRFs to draw; choose fewer with --outputs / "
                        "--inputs")
    if len(quantities) > 1:
        raise ValidationError(f"the files hold different quantities ({', '.join(sorted(quantities))});"
                              " convert them first (fbslab convert --quantity)")
    quantity = quantities.pop()
    title = args.title or f"{', '.join(Path(f).name for f in files)} ({quantity})"
    units = {c.unit for c in curves}
    unit = units.pop() if len(units) == 1 else "SI unit"  # mixed: m/N and rad/(N m), ...
    fig = frf_figure([curves], titles=[title], legend="figure", units=[unit])
    save_figure(fig, out)
    print(f"{out}: {len(curves)} FRF(s), {quantity}")
    return 0
