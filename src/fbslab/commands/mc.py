"""``fbslab mc``: the main job repeated over noise seeds and parameter scatter (Monte Carlo)."""

from __future__ import annotations

import argparse
import sys
import time

NAME = "mc"
DEFAULT_OUT = "fbslab-mc"
HELP = "Monte Carlo of the main job over noise seeds and parameter scatter (local or Dask)"
DESCRIPTION = (
    "Repeat the main job's computation (no figures) over N independent runs, each with its own "
    "noise seeds and its own draw of the reducer parameters scattered by the [mc] table of "
    "--config (default: bearing stiffness normal 10 %, Kramer k_theta uniform +-20 %, noise "
    "of A, B and AB; one coupling, kramer). Run i is reproducible from ([mc] seed, i) whatever "
    "the workers. Runs in parallel on this machine (one process per core, --workers), or on a "
    "Dask distributed cluster with --scheduler tcp://HOST:8786 (pip install 'fbslab[dask]'). "
    "Writes DIR/mc_summary.json, DIR/mc_runs.csv, DIR/bands_<coupling>.h5 and DIR/mc_report.md "
    "with figures, all together or nothing. Ctrl-C writes the finished runs, flagged partial."
)


def _positive_int(text: str) -> int:
    from ..errors import ValidationError

    try:
        value = int(text)
    except ValueError:
        raise ValidationError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise ValidationError(f"expected an integer >= 1, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..progress import add_quiet_argument

    parser.add_argument("--config", metavar="FILE.toml",
                        help="TOML file: the tables of fbslab run plus [mc] (see the README)")
    parser.add_argument("--runs", metavar="N", required=True, help="number of runs (>= 1)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="Dask scheduler address, e.g. tcp://host:8786 (default: local "
                             "processes)")
    parser.add_argument("--workers", metavar="W",
                        help="local worker processes (default: the cores available)")
    parser.add_argument("--out", metavar="DIR", default=DEFAULT_OUT,
                        help=f"output folder (default: ./{DEFAULT_OUT})")
    add_quiet_argument(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import ValidationError

    try:
        runs = _positive_int(args.runs)
    except ValidationError as exc:
        raise ValidationError(f"--runs: {exc}") from None
    workers = None
    if args.workers is not None:
        if args.scheduler:
            raise ValidationError("--workers: not with --scheduler (the cluster has its own)")
        try:
            workers = _positive_int(args.workers)
        except ValidationError as exc:
            raise ValidationError(f"--workers: {exc}") from None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValidationError(f"--out: {out} exists and is not a folder")

    from .. import mc
    from ..progress import Progress

    mcc = mc.load_mc_config(args.config)
    client = mc.connect(args.scheduler) if args.scheduler else None
    t0 = time.monotonic()
    try:
        with Progress("mc runs", total=runs) as line:
            def on_result(result: dict, done: int, failed: int) -> None:
                elapsed = time.monotonic() - t0
                left = elapsed / done * (runs - done)
                line.update(note=f"{failed} failed, about {left:.0f} s left")

            res = mc.run_mc(mcc, runs, workers=workers, scheduler=client, on_result=on_result)
    finally:
        if client is not None:
            client.close()
    summary = mc.write_outputs(res, out)
    print(f"runs: {summary['completed']} finished, {summary['failures']} failed of {runs}"
          f" in {summary['wall_s']:.1f} s ({res.scheduler})")
    for pair in summary["joint"]["pairs"]:
        cov = pair["k"]["coverage_2std"]
        if cov is not None:
            print(f"joint {pair['a']}={pair['b']}: k within 2 std in {100 * cov:.0f} % of runs")
    print(f"report: {summary['outputs']['mc_report.md']}")
    if res.interrupted:
        print(f"error: interrupted: the {summary['completed'] + summary['failures']} finished "
              f"runs of {runs} are written to {out} (flagged partial)", file=sys.stderr)
        return 130
    return 0
