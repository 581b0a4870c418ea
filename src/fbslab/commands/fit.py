"""``fbslab fit``: automatic modal fit of an FRF file, regenerated FRFs and a JSON summary."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from .._json import dumps, jsonable
from ..errors import FbslabError, ValidationError
from ._common import parse_band

NAME = "fit"
HELP = "fit a modal model to an FRF file (LSCF poles + LSFD residues, automatic picking)"
DESCRIPTION = (
    "Modal fitting of the FRFs of IN.h5 (an fbslab.frf file) with no human in the loop: "
    "sdypy-EMA LSCF poles over model orders 1..30, automatic stabilisation-based picking "
    "(frequency, damping and shape stability, clustering across orders), output-error "
    "refinement of the poles, LSFD residues with lower (-LR/w^2: rigid-body modes and modes "
    "below the band) and upper residuals. --band FMIN:FMAX restricts the fit (Hz; 0 Hz lines "
    "are never used); --modes N keeps the N most populated stable clusters and fails if fewer "
    "exist. FITTED.h5 holds the FRFs regenerated from the modal model at the lines and DOFs of "
    "IN.h5 (outside the band the model extrapolates); SUMMARY.json lists the modes "
    "(frequency_hz, damping_ratio), the band, the orders, the rejected clusters and the misfit."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="IN.h5", help="measured FRF file (fbslab.frf)")
    parser.add_argument("--band", metavar="FMIN:FMAX", help="fitted band in Hz (default: all lines)")
    parser.add_argument("--modes", type=int, metavar="N",
                        help="number of modes to keep (the N most populated stable clusters)")
    parser.add_argument("-o", "--output", required=True, metavar="FITTED.h5",
                        help="regenerated FRF file (written atomically)")
    parser.add_argument("--summary", required=True, metavar="SUMMARY.json",
                        help="fit summary (written atomically)")


def _check_outputs(inp: Path, out: Path, summary: Path) -> None:
    for flag, p in (("--output", out), ("--summary", summary)):
        folder = p.parent if str(p.parent) else Path(".")
        if not folder.is_dir():
            raise ValidationError(f"{flag}: output folder {folder} of {p} does not exist")
        if p.exists() and p.is_dir():
            raise ValidationError(f"{flag}: {p} is a folder")
        if inp.exists() and p.exists() and p.resolve() == inp.resolve():
            raise ValidationError(f"{flag}: {p} is the input file; refusing to overwrite it")
    if out.resolve() == summary.resolve():
        raise ValidationError(f"--output and --summary are the same file {out}")


def run(args: argparse.Namespace) -> int:
    from ..frf import FRF, atomic_path
    from ..modal import fit

    inp, out, summary_path = Path(args.input), Path(args.output), Path(args.summary)
    band = parse_band(args.band)
    if args.modes is not None and args.modes < 1:
        raise ValidationError(f"--modes: expected a number of modes >= 1, got {args.modes}")
    _check_outputs(inp, out, summary_path)
    frf = FRF.read(inp)  # FRFFileError names the file (NaN, bad format, ...)
    # A 0 Hz line cannot be regenerated with a lower residual -LR/w^2 (infinite there, in
    # receptance and mobility); a finite 0 Hz receptance means no rigid-body mode anyway.
    lower = not (frf.freq[0] == 0.0 and frf.quantity != "accelerance")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            model = fit(frf, band=band, n_modes=args.modes, lower_residual=lower)
            fitted = model.regenerate(frf.freq, frf.outputs, frf.inputs, quantity=frf.quantity)
        except FbslabError as exc:
            raise type(exc)(f"{inp}: {exc}") from None
    for w in caught:
        print(f"warning: {inp}: {w.message}", file=sys.stderr)
    info = model.info
    summary = {
        "modes": [{"frequency_hz": float(f), "damping_ratio": float(z),
                   "damped_frequency_hz": float(fd)}
                  for f, z, fd in zip(model.frequencies_hz, model.damping_ratios,
                                      model.damped_frequencies_hz)],
        "input": str(inp),
        "output": str(out),
        "quantity": frf.quantity,
        "band_hz": list(model.band),
        "band_requested_hz": list(band) if band else None,
        "n_modes": model.n_modes,
        "n_modes_requested": args.modes,
        "outputs": list(frf.outputs),
        "inputs": list(frf.inputs),
        "orders": {"max": info["max_order"], "min_populated": info["min_orders"]},
        "residual_terms": {
            "lower": info["lower_residual"],
            "lower_note": None if lower else "disabled: IN.h5 has a 0 Hz line",
            "upper_order": info["upper_order"],
        },
        "misfit": {"relative_rms": info["relative_rms_misfit"],
                   "relative_rms_worst_frf": info["relative_rms_misfit_max"]},
        "rejected": info["rejected"],
        "n_discarded_poles": info["n_discarded_poles"],
        "lscf_poles": info["lscf_poles"],
        "refinement": info.get("refinement"),
        "lsfd_condition": info["lsfd_condition"],
        "warnings": [str(w.message) for w in caught],
        "regenerated": "all lines of IN.h5; outside the band the model extrapolates",
    }
    text = dumps(summary)
    prov = dict(frf.provenance)
    prov.update({"command": "fbslab fit", "fitted_from": str(inp), "band_hz": list(model.band),
                 "modes_hz": [float(f) for f in model.frequencies_hz]})
    fitted = fitted.with_data(fitted.data, provenance=jsonable(prov))
    with atomic_path(summary_path, ".json") as tmp:  # removed again if the FRF write fails
        tmp.write_text(text + "\n", encoding="utf-8")
        fitted.write(out)
    print(f"{out}: {model.n_modes} mode(s) in {model.band[0]:g}-{model.band[1]:g} Hz "
          f"({', '.join(f'{f:.5g}' for f in model.frequencies_hz)} Hz), relative RMS misfit "
          f"{info['relative_rms_misfit']:.3g}; summary {summary_path}")
    return 0
