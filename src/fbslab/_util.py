"""Private helpers used across the stages of fbslab (no fbslab module imported here but the
exceptions and the validators, so every stage may import this one).

* frequency-line chunking (:func:`chunk_lines`) that bounds the memory of the batched kernels;
* pole conversions (:func:`pole_frequency_hz`, :func:`pole_damping`);
* condition numbers from singular values (:func:`cond_from_sv`, :func:`batched_cond`);
* label tables and frequency axes (:func:`label_tuple`, :func:`validate_freq`);
* memory estimates and the refusal of a result that will not fit (:func:`available_memory`,
  :func:`check_memory`, :func:`format_bytes`).

The old names (``fbslab.models.lumped.chunk_lines``, ``fbslab.frf._labels``, ...) remain as
re-exports.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import numpy as np

from .errors import ConfigError, LabelError, ValidationError

__all__ = ["read_toml", "CHUNK_BYTES", "chunk_lines", "pole_frequency_hz", "pole_damping", "cond_from_sv",
           "batched_cond", "label_tuple", "validate_freq", "available_memory", "check_memory",
           "format_bytes", "MEMORY_ENV"]

# ----------------------------------------------------------------------------- chunking
#: Memory budget (bytes) of one chunk of frequency lines in the batched kernels.
CHUNK_BYTES = 256 * 2**20


def chunk_lines(n_freq: int, bytes_per_line: int, budget: int = CHUNK_BYTES) -> list[slice]:
    """Slices of frequency lines such that each chunk stays under ``budget`` bytes.

    Parameters
    ----------
    n_freq : int
        Number of lines.
    bytes_per_line : int
        Working memory one line needs (bytes).
    budget : int
        Bytes per chunk; a chunk holds at least one line.
    """
    step = max(1, int(budget // max(bytes_per_line, 1)))
    return [slice(k, min(k + step, n_freq)) for k in range(0, n_freq, step)]


# ----------------------------------------------------------------------------- poles
def pole_frequency_hz(poles: np.ndarray) -> np.ndarray:
    """Undamped natural frequencies ``|lambda| / 2 pi`` in Hz of poles ``lambda`` (rad/s)."""
    return np.abs(poles) / (2 * np.pi)


def pole_damping(poles: np.ndarray) -> np.ndarray:
    """Damping ratios ``-Re(lambda) / |lambda|`` of poles ``lambda`` (rad/s)."""
    poles = np.asarray(poles)
    return -poles.real / np.abs(poles)


# ----------------------------------------------------------------------------- conditioning
def cond_from_sv(s: np.ndarray) -> np.ndarray:
    """2-norm condition numbers ``s_max / s_min`` from singular values ``s`` (..., k), sorted
    descending as numpy returns them; ``inf`` where ``s_min`` is 0 (or the matrix is empty: 1)."""
    s = np.asarray(s)
    if s.shape[-1] == 0:
        return np.ones(s.shape[:-1])
    with np.errstate(divide="ignore", invalid="ignore"):
        c = s[..., 0] / s[..., -1]
    return np.where(s[..., -1] > 0, c, np.inf)


def batched_cond(A: np.ndarray) -> np.ndarray:
    """2-norm condition numbers of a stack of matrices ``A`` (..., m, n), shape (...)."""
    return cond_from_sv(np.linalg.svd(A, compute_uv=False))


# ----------------------------------------------------------------------------- labels, axes
def label_tuple(labels: Iterable[str], what: str) -> tuple[str, ...]:
    """DOF labels as a tuple of unique, non-empty, unpadded strings.

    Raises :class:`ValidationError` for a bare string, :class:`LabelError` naming ``what`` and
    the label for an empty, padded or duplicate one.
    """
    if isinstance(labels, str):
        raise ValidationError(f"{what} must be a sequence of labels, got the string {labels!r}")
    out = tuple(str(x) for x in labels)
    seen: set[str] = set()
    for lab in out:
        if not lab or lab != lab.strip():
            raise LabelError(f"{what}: invalid label {lab!r} (empty or surrounded by blanks)")
        if lab in seen:
            raise LabelError(f"{what}: duplicate label {lab!r}")
        seen.add(lab)
    return out


def validate_freq(freq: Any, what: str = "freq") -> np.ndarray:
    """A frequency axis in Hz: 1-D, non-empty, finite, >= 0, strictly increasing (float64 copy)."""
    try:
        f = np.asarray(freq, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{what}: not a numeric array ({exc})") from None
    if f.ndim != 1 or f.size == 0:
        raise ValidationError(f"{what}: must be a non-empty 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        bad = int(np.flatnonzero(~np.isfinite(f))[0])
        raise ValidationError(f"{what}: non-finite value at index {bad}")
    if f[0] < 0:
        raise ValidationError(f"{what}: negative frequency {f[0]} Hz")
    if f.size > 1 and np.any(np.diff(f) <= 0):
        bad = int(np.flatnonzero(np.diff(f) <= 0)[0])
        raise ValidationError(
            f"{what}: not strictly increasing at index {bad + 1} "
            f"({f[bad]} Hz then {f[bad + 1]} Hz)"
        )
    return f


# ----------------------------------------------------------------------------- memory
#: Environment variable overriding the memory fbslab believes it may use (bytes, or with a
#: suffix K, M, G, T: powers of 1024), e.g. ``FBSLAB_MEMORY=8G``; ``0`` disables the check.
MEMORY_ENV = "FBSLAB_MEMORY"

_SUFFIX = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, e.g. ``'9.54 GiB'``."""
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


def _parse_bytes(text: str) -> int:
    t = text.strip().upper().removesuffix("IB").removesuffix("B")
    unit = t[-1:] if t[-1:] in _SUFFIX and t[-1:] else ""
    number = t[: len(t) - len(unit)] if unit else t
    try:
        value = float(number)
    except ValueError:
        raise ValidationError(
            f"{MEMORY_ENV}={text!r}: expected a number of bytes, e.g. 8G or 8589934592") from None
    if not np.isfinite(value) or value < 0:
        raise ValidationError(f"{MEMORY_ENV}={text!r}: must be >= 0")
    return int(value * _SUFFIX[unit])


def available_memory(meminfo: str | os.PathLike = "/proc/meminfo") -> int | None:
    """Bytes this process may still allocate: ``$FBSLAB_MEMORY`` if set, else ``MemAvailable``
    of ``/proc/meminfo`` (Linux); ``None`` when unknown (no check is then made)."""
    env = os.environ.get(MEMORY_ENV)
    if env is not None and env.strip():
        return _parse_bytes(env)
    try:
        with open(meminfo, encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    parts = line.split()
                    return int(parts[1]) * (1024 if parts[2:3] == ["kB"] else 1)
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(needed: float, what: str, hint: str = "", available: int | None = None) -> None:
    """Refuse, before computing, a job whose working set will not fit in memory.

    Parameters
    ----------
    needed : float
        Estimated peak bytes of the job beyond what is already allocated (inputs read).
    what : str
        What needs it, e.g. ``"the coupled FRF (1000 lines x 800 outputs x 800 inputs)"``.
    hint : str
        How to need less, appended to the message (e.g. ``"ask for fewer DOFs with
        --outputs/--inputs"``).
    available : int, optional
        Bytes available; :func:`available_memory` if omitted. ``0`` or unknown: no check.

    Raises
    ------
    ValidationError
        ``"<what> needs 9.54 GiB of memory, 6.1 GiB available; <hint>"``.
    """
    avail = available_memory() if available is None else available
    if not avail or needed <= avail:
        return
    msg = (f"{what} needs {format_bytes(needed)} of memory, {format_bytes(avail)} available "
           f"(MemAvailable, or ${MEMORY_ENV})")
    raise ValidationError(f"{msg}; {hint}" if hint else msg)


def read_toml(path: str | os.PathLike, what: str = "--config") -> dict[str, Any]:
    """The tables of a TOML file; :class:`ConfigError` naming ``what`` and the file when it is
    missing, and the file and the parser's message when it is not valid TOML."""
    from pathlib import Path

    try:
        import tomllib
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what}: {p}: no such file")
    try:
        return tomllib.loads(p.read_text("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML ({exc})") from None
