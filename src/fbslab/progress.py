"""A tiny progress reporter on stderr for the steps that take more than a few seconds.

Usage::

    from fbslab.progress import progress

    with progress("fit", total=len(orders)) as p:
        for order in orders:
            ...
            p.update(note=f"order {order}")     # one step done; optional short note

It draws one line, rewritten in place (``fit: 3/10 (30 %) order 20, 4.2 s``), at most ten
times a second, and ends it with the elapsed time; a step done within half a second draws
nothing at all. It is **off** when stderr is not a
terminal (pipes, files, the tests, CI), after :func:`set_quiet` ``(True)`` -- what every verb's
``--quiet`` does (:func:`add_quiet_argument`, :func:`configure`) -- or when the environment
variable ``FBSLAB_QUIET`` is set to a non-empty value. An exception inside the block ends the
line without a "done".
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TextIO

__all__ = ["progress", "Progress", "set_quiet", "is_quiet", "add_quiet_argument", "configure"]

_QUIET = False


def set_quiet(flag: bool = True) -> None:
    """Turn every reporter off (True) or back to the terminal test (False)."""
    global _QUIET
    _QUIET = bool(flag)


def is_quiet() -> bool:
    """True after ``set_quiet(True)`` or with ``FBSLAB_QUIET`` set."""
    return _QUIET or bool(os.environ.get("FBSLAB_QUIET"))


def add_quiet_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--quiet`` (no progress on stderr) to a verb's parser."""
    parser.add_argument("--quiet", action="store_true", help="no progress report on stderr")


def configure(args: argparse.Namespace) -> None:
    """Apply a verb's ``--quiet`` (called by :func:`fbslab.cli.main` before every verb)."""
    set_quiet(bool(getattr(args, "quiet", False)))


class Progress:
    """One progress line; use it through :func:`progress`.

    Parameters
    ----------
    name : str
        What is progressing (``"fit"``, ``"mc runs"``), printed first.
    total : int, optional
        Number of steps, when known (then a count and a percentage are shown).
    enabled : bool, optional
        Force on or off; default: stderr is a terminal and not quiet.
    stream : text stream, optional
        Where to draw (default ``sys.stderr``).
    delay : float
        Seconds before the first draw (a block finished sooner prints nothing).
    """

    _MIN_INTERVAL = 0.1  # s between redraws

    def __init__(self, name: str, total: int | None = None, *, enabled: bool | None = None,
                 stream: TextIO | None = None, delay: float = 0.5) -> None:
        self.name = name
        self.total = None if total is None else int(total)
        self.count = 0
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty()) and not is_quiet()
        self.enabled = enabled
        self._t0 = time.monotonic()
        self.delay = float(delay)
        self._last = -1.0
        self._note = ""
        self._detail = ""
        self._width = 0

    def update(self, advance: int = 1, note: str | None = None) -> None:
        """Count ``advance`` more steps done (0 to change only the note)."""
        self.count += int(advance)
        if note is not None:  # a new note (the next stage): the detail of the last one ends
            self._note = str(note)
            self._detail = ""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._t0 < self.delay:
            return
        if now - self._last >= self._MIN_INTERVAL or (
                self.total is not None and self.count >= self.total):
            self._last = now
            self._draw(now)

    def _text(self, now: float) -> str:
        if self.total:
            head = f"{self.name}: {self.count}/{self.total} ({100 * self.count / self.total:.0f} %)"
        else:
            head = f"{self.name}: {self.count}"
        note = f" {self._note}" if self._note else ""
        if self._detail:
            note += f" ({self._detail})"
        return f"{head}{note}, {now - self._t0:.1f} s"

    def _draw(self, now: float, end: str = "") -> None:
        text = self._text(now)
        pad = " " * max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write(f"\r{text}{pad}{end}")
        self.stream.flush()

    def close(self, ok: bool = True) -> None:
        """End the line (``done`` on success)."""
        if not self.enabled or (self._width == 0 and self.delay > 0):
            return  # nothing drawn yet: nothing to end
        if ok:
            self._note = "done"
        self._detail = ""
        self._draw(time.monotonic(), end="\n")
        self.enabled = False

    def __enter__(self) -> Progress:
        _ACTIVE.append(self)
        if self.enabled and self.delay <= 0:
            self._draw(self._t0)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if self in _ACTIVE:
            _ACTIVE.remove(self)
        self.close(ok=exc_type is None)
        return False


#: The progress lines open now (innermost last): :func:`detail` writes into the innermost.
_ACTIVE: list[Progress] = []


def detail(text: str) -> None:
    """Show ``text`` (e.g. ``"pLSCF order 12/44"``) in the innermost open progress line, in
    brackets after its note; nothing when no line is open or it is off. For numerical code
    deep inside a step (the orders of a modal fit, the evaluations of its refinement), which
    thereby reports progress without a progress object being threaded through its calls.
    Cheap: the line is redrawn at most 10 times a second."""
    if _ACTIVE:
        bar = _ACTIVE[-1]
        bar._detail = str(text)
        bar.update(0)


def progress(name: str, total: int | None = None, *, enabled: bool | None = None,
             stream: TextIO | None = None, delay: float = 0.5) -> Progress:
    """A :class:`Progress` line for ``with``; see the module docstring."""
    return Progress(name, total, enabled=enabled, stream=stream, delay=delay)
