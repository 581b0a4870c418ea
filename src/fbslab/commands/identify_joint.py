"""``fbslab identify-joint``: the joint's stiffness and damping from coupled and subsystem FRFs."""

from __future__ import annotations

import argparse
import sys
import warnings

from .._json import dumps
from ..errors import ValidationError
from ..progress import add_quiet_argument
from ._common import distinct_files, parse_band, parse_labels, parse_pair

NAME = "identify-joint"
HELP = "identify a joint's stiffness and damping (with standard errors) from FRF files"
DESCRIPTION = (
    "Joint identification from the coupled FRFs (--coupled) and the free subsystems' FRFs "
    "(--sub, one file each; fbslab.frf HDF5). --interface A=B names a DOF pair joined by the "
    "joint, A on one side and B on the other (repeat for several pairs). The default method "
    "'forward' fits k and c by maximum-likelihood model updating with errors in all FRFs; the "
    "direct methods in-situ, transfer, decoupling and extended estimate Z_J line by line and "
    "fit it. Noise variances come from the files' provenance, from --noise, or are estimated. "
    "Writes JOINT.json atomically: {\"pairs\": [{\"a\", \"b\", \"k\", \"c\", \"k_std\", "
    "\"c_std\", \"identifiable\", \"reason\", \"diagnostics\", ...}], \"method\", "
    "\"band_hz\", \"adequacy\", \"condition\", ...}; nothing on failure. A pair whose "
    "stiffness the data do not support gets \"identifiable\": false, the reason, and a "
    "warning naming it."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..joint import ALL_METHODS, MODELS

    parser.add_argument("--coupled", required=True, metavar="AB.h5", help="coupled FRF file")
    parser.add_argument("--sub", action="append", default=[], required=True, metavar="SUB.h5",
                        help="subsystem FRF file (repeat: one per subsystem)")
    parser.add_argument("--interface", action="append", default=[], required=True,
                        metavar="A=B", help="DOF pair joined by the joint (repeatable)")
    parser.add_argument("--band", metavar="FMIN:FMAX",
                        help="band in Hz (default: the band holding 99%% of the information)")
    parser.add_argument("--method", default="forward", choices=ALL_METHODS,
                        help="identification method (default: forward)")
    parser.add_argument("--model", default="kc", choices=MODELS + ("auto",),
                        help="joint model: k + i w c (kc), with - w^2 m (kcm), or k (1 + i eta) "
                             "(hysteretic); auto: kc, or kcm when a score test finds a "
                             "significant joint inertance (forward method); default kc")
    parser.add_argument("--full", action="store_true",
                        help="identify full joint matrices (couplings between the pairs)")
    parser.add_argument("--noise", metavar="LEVEL|estimate",
                        help="noise of every FRF: a relative level of each FRF's RMS (e.g. "
                             "0.01), or 'estimate'; default: from the files' provenance, else "
                             "estimated")
    parser.add_argument("--internal", metavar="L1,L2,...",
                        help="extended method: internal DOFs to use (default: all available)")
    parser.add_argument("--internal-only", action="store_true",
                        help="extended method: do not use the interface rows and columns")
    parser.add_argument("--bootstrap", type=int, default=0, metavar="N",
                        help="forward method: N parametric-bootstrap replicates; their standard "
                             "errors are reported (default: profile-likelihood errors)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    parser.add_argument("-o", "--output", required=True, metavar="JOINT.json",
                        help="result file (written atomically)")
    add_quiet_argument(parser)


#: Peak bytes of ``fbslab identify-joint`` beyond the interpreter and its imports, per byte of
#: the files' /H arrays: reading (``fit.READ_FACTOR``) and, per byte of /H in the band, the
#: method's working set (the forward method's residuals, Jacobians and profile fits). Measured
#: with ``/usr/bin/time -v`` (peak RSS) on the reducer's Kramer joint, 1x1 subsystems and 2x2
#: coupled FRFs, 500 / 16000 / 40000 lines: 28.6-28.8 bytes per byte of /H, all lines.
IDENTIFY_WORKING_FACTOR = 27.0


def identify_memory_bytes(files: list[str], band: tuple[float, float] | None = None) -> float:
    """Estimated peak bytes of identifying a joint from ``files`` (.h5) over ``band`` (Hz;
    default all lines, an upper bound of the automatic band), from their headers (0 when
    unknown)."""
    from .fit import READ_FACTOR, h5_sizes

    sizes = [h5_sizes(p, band) for p in files]
    return (READ_FACTOR * sum(t for t, _ in sizes)
            + IDENTIFY_WORKING_FACTOR * sum(b for _, b in sizes))


def _noise(text: str | None):
    if text is None:
        return None
    if text == "estimate":
        return "estimate"
    try:
        v = float(text)
    except ValueError:
        raise ValidationError(f"--noise: expected a relative level or 'estimate', got {text!r}") \
            from None
    if not (v >= 0 and v < float("inf")):
        raise ValidationError(f"--noise: {text!r} must be finite and >= 0")
    return v


def run(args: argparse.Namespace) -> int:
    files = [str(args.coupled)] + [str(p) for p in args.sub]
    distinct_files(files)
    pairs = [parse_pair(t, "--interface") for t in args.interface]
    band = parse_band(args.band)
    noise = _noise(args.noise)
    internal = parse_labels(args.internal, "--internal")
    if args.bootstrap < 0:
        raise ValidationError(f"--bootstrap: {args.bootstrap} must be >= 0")
    if (internal or args.internal_only) and args.method != "extended":
        raise ValidationError("--internal and --internal-only need --method extended")
    if args.bootstrap and args.method != "forward":
        raise ValidationError("--bootstrap needs --method forward")
    from .._util import check_memory
    from .fit import StageProgress, h5_data_bytes

    total = sum(h5_data_bytes(p) for p in files)
    check_memory(identify_memory_bytes(files, band), f"identifying the joint from {len(files)} files "
                 f"({total / 2**20:.3g} MiB of FRFs)", "give a narrower band (--band FMIN:FMAX) "
                 "or files with fewer outputs (only the interface and internal DOFs you use)")
    with StageProgress("identify-joint", ["reading", "identifying", "writing"]) as sp:
        return _run(args, files, pairs, band, noise, internal, sp)


def _run(args, files, pairs, band, noise, internal, sp) -> int:
    from ..frf import FRF, atomic_path
    from ..joint import identify_joint

    frfs = [FRF.read(p) for p in files]  # FRFFileError names the file
    sp.next()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        est = identify_joint(frfs[0], frfs[1:], pairs, method=args.method, band=band,
                             model=args.model, full=args.full, noise=noise, internal=internal,
                             use_interface=not args.internal_only,
                             errors="bootstrap" if args.bootstrap else "profile",
                             bootstrap=args.bootstrap, seed=args.seed, names=files)
    sp.next()
    for w in caught:
        sp.later(f"warning: {w.message}", sys.stderr)
    out = est.to_dict()
    out["files"] = {"coupled": files[0], "subsystems": files[1:]}
    out["command"] = "fbslab identify-joint"
    text = dumps(out)
    with atomic_path(args.output, ".json") as tmp:
        tmp.write_text(text, "utf-8")
    sp.next()
    for row in out["pairs"]:
        parts = [f"{row['a']}={row['b']}:"]
        for q in ("k", "c", "m", "eta"):
            if q in row:
                sd = row[q + "_std"]
                parts.append(f"{q}={row[q]:.6g} +- " + (f"{sd:.2g}" if sd is not None
                                                         else "inf"))
        if not row.get("identifiable", True):
            parts.append("(not identifiable: see JOINT.json 'reason')")
        sp.later(" ".join(parts))
    sp.later(f"{args.output}: method {out['method']}, band {out['band_hz'][0]:g}-"
             f"{out['band_hz'][1]:g} Hz ({out['n_lines']} lines)")
    return 0
