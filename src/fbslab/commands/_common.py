"""Helpers shared by the command-line verbs: parsing of labels, bands and pairs; file checks."""

from __future__ import annotations

from pathlib import Path

from .._validate import check_band
from ..errors import ValidationError

__all__ = ["parse_band", "parse_labels", "parse_pair", "output_dir", "distinct_files"]


def parse_labels(text: str | None, what: str) -> list[str] | None:
    """``"A.x1,A.y1"`` -> ``["A.x1", "A.y1"]``; None stays None."""
    if text is None:
        return None
    labels = [t.strip() for t in text.split(",")]
    if not labels or any(not t for t in labels):
        raise ValidationError(f"{what}: empty label in {text!r}")
    return labels


def parse_band(text: str | None) -> tuple[float, float] | None:
    """``"FMIN:FMAX"`` in Hz -> (fmin, fmax); refuses empty, inverted or non-numeric bands."""
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) != 2:
        raise ValidationError(f"--band: expected FMIN:FMAX in Hz, got {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValidationError(f"--band: non-numeric value in {text!r}") from None
    return check_band((lo, hi), "--band")


def parse_pair(text: str, what: str) -> tuple[str, str]:
    """``"A=B"`` -> ("A", "B")."""
    parts = text.split("=")
    if len(parts) != 2 or not parts[0].strip() or not parts[1].strip():
        raise ValidationError(f"{what}: expected LABEL_A=LABEL_B, got {text!r}")
    return parts[0].strip(), parts[1].strip()


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return an output folder."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValidationError(f"--out: {p} exists and is not a folder")
    p.mkdir(parents=True, exist_ok=True)
    return p


def distinct_files(paths: list[str], what: str = "file") -> None:
    """Refuse a file named twice (after resolving links and relative paths)."""
    seen: set[Path] = set()
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise ValidationError(f"{p}: {what} given twice")
        seen.add(key)
