"""``fbslab study NAME [--config FILE.toml] [--out DIR]``: one of the paper's studies, figures
(PNG) and tables (CSV)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ValidationError

NAME = "study"
#: The study names (the same as :data:`fbslab.studies.STUDIES`, kept here so that the command
#: line starts without importing the numerical stack; a test checks that they agree).
STUDIES = ("validation", "coupling-stiffness", "shaft-stiffness", "bearing-stiffness",
           "translational-vs-torsional")
DEFAULT_OUT = "fbslab-study"
HELP = "run one of the paper's studies (figures and tables)"
DESCRIPTION = (
    "Reproduce one of the studies of Bouslema et al. (2022) on the two-stage reducer: "
    + ", ".join(STUDIES)
    + ". Coupled FRFs come from coupling the subsystem FRFs (receptance coupling / LM-FBS) and "
    "are held against the direct full model; the paper's numbers are set side by side with "
    "ours. Writes PNG figures and CSV tables into DIR (all together; nothing on failure). "
    "--config runs it on your own parameter set: a file with the tables of reducer.toml "
    "(complete or only the values to change), or an `fbslab run` configuration's "
    "[parameters]."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", metavar="NAME", choices=STUDIES,
                        help="study: " + ", ".join(STUDIES))
    parser.add_argument("--config", metavar="FILE.toml", default=None,
                        help="reducer parameters (tables of reducer.toml, merged over the "
                             "embedded default; or a run configuration's [parameters])")
    parser.add_argument("--out", metavar="DIR", default=DEFAULT_OUT,
                        help=f"output folder (default: ./{DEFAULT_OUT})")
    from ..progress import add_quiet_argument

    add_quiet_argument(parser)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from ..studies import load_study_parameters, run_study

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValidationError(f"--out: {out} exists and is not a folder")
    params = load_study_parameters(args.config)  # ConfigError naming the file and value
    summary = run_study(args.name, out, params)  # publishes every file together at the end
    if args.config is not None:
        print(f"parameters: {args.config} (merged over the embedded default)")
    for path in summary["figures"]:
        print(f"figure: {path}")
    for path in summary["tables"]:
        print(f"table: {path}")
    for note in summary.get("notes", []):
        print(f"note: {note}")
    print(f"{args.name}: done in {summary['time_s']:.1f} s, files in {summary['out']}")
    return 0
