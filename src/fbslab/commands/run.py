"""``fbslab run``: the main job on the embedded default (the two-stage reducer)."""

from __future__ import annotations

import argparse

NAME = "run"
HELP = "run the whole virtual test on the two-stage reducer and write a report"
DESCRIPTION = (
    "Build the two-stage reducer (ground truth) and its subsystems, measure them virtually with "
    "noise, fit modes, couple them, identify the joint and compare every prediction with the "
    "truth. Writes DIR/report.md with figures, DIR/*.h5 and DIR/summary.json: all of them "
    "together, or nothing (the folder is left as it was) when anything fails."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE.toml",
                        help="TOML file overriding any default (parameters, noise, grid, seeds)")
    parser.add_argument("--out", metavar="DIR", default="fbslab-out",
                        help="output folder (default: ./fbslab-out)")
    from ..progress import add_quiet_argument

    add_quiet_argument(parser)


def run(args: argparse.Namespace) -> int:
    from ..pipeline import run_pipeline

    summary = run_pipeline(config=args.config, out=args.out, progress=not args.quiet)
    print(f"report: {summary['report']}")
    return 0
