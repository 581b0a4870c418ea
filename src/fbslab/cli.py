"""The ``fbslab`` command line.

Each verb lives in its own module of :mod:`fbslab.commands` exposing ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; the verbs are discovered from that
package, so the help lists exactly the verbs that are installed and work.

Exit status: 0 on success, 2 on bad input or usage, with one line on stderr that begins
with ``error:`` and no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from . import __version__, commands
from .errors import FbslabError
from .progress import configure as configure_progress

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """Usage errors as one ``error:`` line and exit 2 (argparse prints usage too by default)."""

    def error(self, message: str):  # type: ignore[override]
        raise _UsageError(f"{self.prog}: {message}")


class _UsageError(Exception):
    pass


def _command_modules() -> list:
    mods = []
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(mod, "NAME") and hasattr(mod, "run"):
            mods.append(mod)
    order = {"run": 0, "couple": 1, "fit": 2, "identify-joint": 3, "study": 4, "convert": 5,
             "plot": 6}
    return sorted(mods, key=lambda m: (order.get(m.NAME, 99), m.NAME))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fbslab",
        description="fbslab: a virtual test lab for frequency-based substructuring.",
    )
    parser.add_argument("--version", action="version", version=f"fbslab {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fbslab`` console script; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "_run", None):
            parser.print_help()
            return 2
        configure_progress(args)  # a verb's --quiet (fbslab.progress)
        return int(args._run(args) or 0)
    except _UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except FbslabError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (OSError, UnicodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
