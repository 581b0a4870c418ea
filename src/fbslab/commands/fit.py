"""``fbslab fit``: automatic modal fit of an FRF file, regenerated FRFs and a JSON summary."""

from __future__ import annotations

import argparse
import sys
import threading
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

import numpy as np

from .._json import dumps, jsonable
from ..errors import FbslabError, ValidationError
from ..progress import add_quiet_argument, progress
from ._common import parse_band

NAME = "fit"
HELP = "fit a modal model to an FRF file (pLSCF/LSCF poles + LSFD residues, automatic picking)"
DESCRIPTION = (
    "Modal fitting of the FRFs of IN.h5 (an fbslab.frf file) with no human in the loop: "
    "poles over model orders 1..N, N chosen from the number of resonances in the band "
    "(at least 30, at most 80; summary orders.max), from the poly-reference LSCF with two "
    "references or more and sdypy-EMA's LSCF with one; automatic picking (frequency, damping "
    "and participation/shape stability between orders, hierarchical clustering with 1-MAC, "
    "an evidence test in units of the noise and a significance test), output-error "
    "refinement of the poles, LSFD residues with lower (-LR/w^2: rigid-body modes and modes "
    "below the band) and upper residuals; a repeated root is reported as two modes when the "
    "references see two shapes. A pole the refinement cannot settle is a residual pole, not a "
    "mode. --band FMIN:FMAX restricts the fit (Hz; 0 Hz lines are never used); --modes N keeps "
    "the N modes that explain most of the data (the others stay residual poles) and fails if "
    "fewer exist. FITTED.h5 holds the FRFs regenerated from the modal model at the lines and "
    "DOFs of IN.h5 (outside the band the model extrapolates); SUMMARY.json lists the modes "
    "(frequency_hz, damping_ratio, mpc, shape, participation, multiplicity, evidence), the "
    "residual poles with the reason, the band, the orders, the rejected clusters, the misfit "
    "against the estimated noise and the warnings. --shapes writes the shapes (.h5, or .uff "
    "dataset 55), --chart the stabilisation chart (.png)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="IN.h5", help="measured FRF file (.h5, .uff/.unv or .csv)")
    parser.add_argument("--band", metavar="FMIN:FMAX", help="fitted band in Hz (default: all lines)")
    parser.add_argument("--modes", type=int, metavar="N",
                        help="number of modes to keep: the N with the most evidence in the data (the "
                             "others stay in the model as residual poles)")
    parser.add_argument("-o", "--output", required=True, metavar="FITTED.h5",
                        help="regenerated FRF file (written atomically)")
    parser.add_argument("--summary", required=True, metavar="SUMMARY.json",
                        help="fit summary (written atomically)")
    parser.add_argument("--shapes", metavar="SHAPES.h5|SHAPES.uff",
                        help="mode shapes over the outputs, participation and residues "
                             "(HDF5), or universal-file dataset 55 (.uff/.unv)")
    parser.add_argument("--chart", metavar="CHART.png",
                        help="stabilisation chart with the picked modes")
    add_quiet_argument(parser)


#: Peak bytes of ``fbslab fit`` beyond the interpreter and its imports, per byte of the input
#: file's /H array: the reader holds it twice while it validates it (``READ_FACTOR``), the fit
#: works on the lines in the band (``FIT_WORKING_FACTOR`` per byte of /H in the band: the 2-D
#: blocks, the LSCF/LSFD normal equations, the regenerated FRFs), plus a fixed part
#: (``FIT_BASE_BYTES``: the stabilisation over the orders). Measured with ``/usr/bin/time -v``
#: (peak RSS) on a 20-DOF chain, 4 references, 8000 and 16000 lines (9.8 and 19.5 MiB of /H):
#: 306 and 454 MB, a slope of 14.8 bytes per byte of /H; a quarter of the band: 224 MB.
READ_FACTOR = 2.0
FIT_WORKING_FACTOR = 13.0
FIT_BASE_BYTES = 80 * 2**20


def h5_sizes(path: str | Path, band: tuple[float, float] | None = None) -> tuple[int, int]:
    """Bytes of the complex ``/H`` array of an ``.h5`` FRF file, and of its lines inside
    ``band`` (Hz; all lines if None), from the header and the frequency axis (the /H array is
    not read). ``(0, 0)`` for another format or an unreadable file: the reader then names the
    defect."""
    p = str(path)
    if not p.lower().endswith((".h5", ".hdf5")):
        return 0, 0
    try:
        import h5py

        with h5py.File(p, "r") as fh:
            ds = fh.get("H")
            if ds is None or not hasattr(ds, "shape") or len(ds.shape) != 3:
                return 0, 0
            total = int(np.prod(ds.shape)) * 16
            if band is None:
                return total, total
            freq = np.asarray(fh["freq"][()], float)
            inside = np.count_nonzero((freq >= band[0]) & (freq <= band[1]))
            return total, total * inside // max(int(ds.shape[0]), 1)
    except (OSError, ValueError, TypeError, KeyError):
        return 0, 0


def h5_data_bytes(path: str | Path) -> int:
    """Bytes of the complex ``/H`` array of an ``.h5`` FRF file (0 when unknown)."""
    return h5_sizes(path)[0]


def fit_memory_bytes(path: str | Path, band: tuple[float, float] | None = None) -> float:
    """Estimated peak bytes of ``fbslab fit`` of the file ``path`` over ``band`` (Hz):
    ``READ_FACTOR`` x /H + ``FIT_WORKING_FACTOR`` x /H in the band + ``FIT_BASE_BYTES``;
    0 when the size is unknown (not an .h5 file, unreadable)."""
    total, in_band = h5_sizes(path, band)
    if not total:
        return 0.0
    return READ_FACTOR * total + FIT_WORKING_FACTOR * in_band + FIT_BASE_BYTES


class StageProgress:
    """A progress line over named stages (``reading``, ``fitting``, ``writing``) that keeps
    its elapsed time ticking once a second while a long stage runs (a daemon thread that only
    redraws; :mod:`fbslab.progress` is off when stderr is not a terminal or with --quiet).

    Use ``with StageProgress("fit", ["reading", "fitting", "writing"]) as sp: ...;
    sp.next()`` -- ``next()`` marks the current stage done and shows the next one's name.
    """

    def __init__(self, name: str, stages: Sequence[str], *, interval: float = 1.0) -> None:
        self.stages = list(stages)
        self.progress = progress(name, total=len(self.stages))
        self._k = 0
        self._interval = float(interval)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._later: list[tuple[str, TextIO | None]] = []

    def _beat(self) -> None:
        while not self._stop.wait(self._interval):
            with self._lock:
                self.progress.update(0)

    def __enter__(self) -> StageProgress:
        self.progress.__enter__()
        self.progress.update(0, note=self.stages[0])
        if self.progress.enabled:
            self._thread = threading.Thread(target=self._beat, daemon=True)
            self._thread.start()
        return self

    def next(self, note: str | None = None) -> None:
        """The current stage is done; ``note`` (default: the next stage's name) is shown."""
        self._k += 1
        if note is None and self._k < len(self.stages):
            note = self.stages[self._k]  # past the last stage: its name stays until "done"
        with self._lock:
            self.progress.update(1, note=note)

    def later(self, text: str, file: TextIO | None = None) -> None:
        """Print ``text`` (to ``file``, default stdout) once the progress line is ended, so
        that messages never land in the middle of it."""
        self._later.append((text, file))

    def __exit__(self, exc_type, exc, tb) -> bool:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self.progress.__exit__(exc_type, exc, tb)
        for text, file in self._later:
            print(text, file=file if file is not None else sys.stdout)
        return False


def _check_outputs(inp: Path, paths: dict[str, Path | None]) -> None:
    """Every output (--output, --summary, --shapes, --chart): its folder exists, it is not a
    folder nor the input file, no two are the same file; --shapes has a known extension."""
    seen: dict[Path, str] = {}
    for flag, p in paths.items():
        if p is None:
            continue
        folder = p.parent if str(p.parent) else Path(".")
        if not folder.is_dir():
            raise ValidationError(f"{flag}: output folder {folder} of {p} does not exist")
        if p.exists() and p.is_dir():
            raise ValidationError(f"{flag}: {p} is a folder")
        if inp.exists() and p.exists() and p.resolve() == inp.resolve():
            raise ValidationError(f"{flag}: {p} is the input file; refusing to overwrite it")
        if p.resolve() in seen:
            raise ValidationError(f"{flag} and {seen[p.resolve()]} are the same file {p}")
        seen[p.resolve()] = flag
    sh = paths.get("--shapes")
    if sh is not None:
        ext = sh.suffix.lower()
        if ext in (".uff", ".unv"):
            try:
                from ..io.uff import write_shapes  # noqa: F401
            except ImportError:
                raise ValidationError(f"--shapes: {sh}: universal-file output is not available "
                                      "(fbslab.io.uff.write_shapes missing); use .h5") from None
        elif ext not in (".h5", ".hdf5"):
            raise ValidationError(f"--shapes: {sh}: unknown extension {ext!r} "
                                  "(expected .h5, .hdf5, .uff or .unv)")
    ch = paths.get("--chart")
    if ch is not None and ch.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValidationError(f"--chart: {ch}: unknown extension {ch.suffix!r} "
                              "(expected .png, .pdf or .svg)")


def write_shapes_h5(path: Path, model, shapes, participation) -> None:
    """Shapes file (HDF5, ``format="fbslab.shapes"``): per mode the frequency (Hz), damping
    ratio, their standard errors (``frequency_std_hz``, ``damping_std``; NaN: not trusted), MPC,
    the shape over the outputs and the participation over the inputs (unit at the
    largest entry), and the receptance residues (n_out, n_in, m)."""
    import h5py

    str_t = h5py.string_dtype("utf-8")
    with h5py.File(path, "w") as h:
        h.attrs["format"] = "fbslab.shapes"
        h.attrs["version"] = 1
        h.attrs["quantity_fitted"] = model.quantity
        h["frequency_hz"] = np.asarray(model.frequencies_hz, float)
        h["damping_ratio"] = np.asarray(model.damping_ratios, float)
        h["frequency_std_hz"] = np.asarray(model.natural_frequencies_std_hz, float)  # NaN:
        h["damping_std"] = np.asarray(model.damping_ratios_std, float)  # not trusted
        h["mpc"] = np.asarray(model.mpc, float)
        h["shapes"] = np.asarray(shapes, complex)
        h["participation"] = np.asarray(participation, complex)
        h["residues"] = np.asarray(model.residues, complex)
        h["outputs"] = np.array(model.outputs, dtype=object).astype(str_t)
        h["inputs"] = np.array(model.inputs, dtype=object).astype(str_t)


def _std(x: float) -> float | None:
    """A standard error for the summary: None (JSON null) when NaN."""
    return float(x) if np.isfinite(x) else None


def run(args: argparse.Namespace) -> int:
    inp, out, summary_path = Path(args.input), Path(args.output), Path(args.summary)
    band = parse_band(args.band)
    if args.modes is not None and args.modes < 1:
        raise ValidationError(f"--modes: expected a number of modes >= 1, got {args.modes}")
    shapes_path = Path(args.shapes) if getattr(args, "shapes", None) else None
    chart_path = Path(args.chart) if getattr(args, "chart", None) else None
    _check_outputs(inp, {"--output": out, "--summary": summary_path, "--shapes": shapes_path,
                       "--chart": chart_path})
    from .._util import check_memory

    check_memory(fit_memory_bytes(inp, band), f"fitting {inp} ({h5_data_bytes(inp) / 2**20:.3g} "
                 "MiB of FRFs)", "fit a narrower band (--band FMIN:FMAX), or fewer outputs (a "
                 "file with a subset of the DOFs)")
    with StageProgress("fit", ["reading", "fitting", "regenerating", "writing"]) as sp:
        return _run(args, inp, out, summary_path, band, shapes_path, chart_path, sp)


def _run(args, inp: Path, out: Path, summary_path: Path, band, shapes_path: Path | None,
         chart_path: Path | None, sp: StageProgress) -> int:
    from ..frf import FRF
    from ..modal import fit

    frf = FRF.read(inp)  # FRFFileError names the file (NaN, bad format, ...)
    sp.next()
    # A 0 Hz line cannot be regenerated with a lower residual -LR/w^2 (infinite there, in
    # receptance and mobility); a finite 0 Hz receptance means no rigid-body mode anyway.
    lower = not (frf.freq[0] == 0.0 and frf.quantity != "accelerance")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            model = fit(frf, band=band, n_modes=args.modes, lower_residual=lower)
            sp.next()
            fitted = model.regenerate(frf.freq, frf.outputs, frf.inputs, quantity=frf.quantity)
        except FbslabError as exc:
            raise type(exc)(f"{inp}: {exc}") from None
    for w in caught:
        sp.later(f"warning: {inp}: {w.message}", sys.stderr)
    info = model.info  # a FitInfo (typed diagnostics of fbslab.modal.fit)
    shp, part = model.output_shapes()
    mpc = model.mpc
    ev = getattr(info, "evidence", None) or [None] * model.n_modes
    mult = getattr(info, "multiplicity", None)
    rep = [1] * model.n_modes
    if mult is not None and sum(mult) == model.n_modes:
        rep = [m for m in mult for _ in range(m)]
    summary = {
        "modes": [{"frequency_hz": float(f), "damping_ratio": float(z),
                   "damped_frequency_hz": float(fd), "mpc": float(mpc[r]),
                   "shape": {lab: [float(x.real), float(x.imag)]
                             for lab, x in zip(model.outputs, shp[:, r])},
                   "participation": {lab: [float(x.real), float(x.imag)]
                                     for lab, x in zip(model.inputs, part[:, r])},
                   "multiplicity": int(rep[r]),
                   "evidence": None if ev[r] is None else float(ev[r]),
                   # standard errors (fbslab.modal.uncertainty; null: not trusted)
                   "frequency_std_hz": _std(model.natural_frequencies_std_hz[r]),
                   "damping_std": _std(model.damping_ratios_std[r])}
                  for r, (f, z, fd) in enumerate(zip(model.frequencies_hz, model.damping_ratios,
                                                     model.damped_frequencies_hz))],
        "estimator": info.estimator,
        "residual_poles": info.residual_pole_list,
        "noise": {"estimated_relative_rms": info.noise_relative_rms,
                  "misfit_to_noise": info.misfit_to_noise},
        "unresolved": info.unresolved,
        # automatic order: the retry at a higher order of a fit that left bands unresolved
        "retry": info.retry,
        "input": str(inp),
        "output": str(out),
        "quantity": frf.quantity,
        "band_hz": list(model.band),
        "band_requested_hz": list(band) if band else None,
        "n_modes": model.n_modes,
        "n_modes_requested": args.modes,
        "outputs": list(frf.outputs),
        "inputs": list(frf.inputs),
        "orders": {"max": info.max_order, "min_populated": info.min_orders},
        "residual_terms": {
            "lower": info.lower_residual,
            "lower_note": None if lower else "disabled: IN.h5 has a 0 Hz line",
            "upper_order": info.upper_order,
        },
        "misfit": {"relative_rms": info.relative_rms_misfit,
                   "relative_rms_worst_frf": info.relative_rms_misfit_max},
        "rejected": info.rejected,
        "n_discarded_poles": info.n_discarded_poles,
        "lscf_poles": info.lscf_poles,
        "refinement": info.refinement,
        "lsfd_condition": info.lsfd_condition,
        "warnings": [str(w.message) for w in caught],
        "regenerated": "all lines of IN.h5; outside the band the model extrapolates",
    }
    text = dumps(summary)
    prov = dict(frf.provenance)
    prov.update({"command": "fbslab fit", "fitted_from": str(inp), "band_hz": list(model.band),
                 "modes_hz": [float(f) for f in model.frequencies_hz]})
    fitted = fitted.with_data(fitted.data, provenance=jsonable(prov))
    sp.next()
    from .._outputs import staged_outputs

    with staged_outputs() as staged:  # all files appear together, or none
        staged.path(summary_path).write_text(text + "\n", encoding="utf-8")
        fitted.write(staged.path(out))
        if shapes_path is not None:
            target = staged.path(shapes_path)
            if shapes_path.suffix.lower() in (".uff", ".unv"):
                from ..io.uff import write_shapes

                write_shapes(target, model.frequencies_hz, model.damping_ratios, shp,
                             list(model.outputs))
            else:
                write_shapes_h5(target, model, shp, part)
        if chart_path is not None:
            from ..plot.frf import savefig_once
            from ..plot.stabilisation import plot_stabilisation

            ax = plot_stabilisation(model, title=f"Stabilisation chart of {inp.name}")
            savefig_once(ax.figure, staged.path(chart_path), dpi=130)  # drawn once
    sp.next()
    sp.later(f"{out}: {model.n_modes} mode(s) in {model.band[0]:g}-{model.band[1]:g} Hz "
             f"({', '.join(f'{f:.5g}' for f in model.frequencies_hz)} Hz), relative RMS misfit "
             f"{info.relative_rms_misfit:.3g}; summary {summary_path}")
    return 0
