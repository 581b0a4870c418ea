"""DOF labels of universal files: node number, sign and direction, e.g. ``103+Z``, ``7-RX``.

Directions X Y Z RX RY RZ are the universal-file direction codes 1..6; a negative direction
(``-``) is the negative code. A label not of that form is carried elsewhere (the record's ID
lines for dataset 58).
"""

from __future__ import annotations

import re

from ..errors import LabelError

__all__ = ["DIRECTIONS", "parse_dof", "format_dof", "is_dof"]

#: Universal-file direction codes (dataset 58 record 6 fields 6 and 9).
DIRECTIONS: dict[str, int] = {"X": 1, "Y": 2, "Z": 3, "RX": 4, "RY": 5, "RZ": 6}
_NAMES = {v: k for k, v in DIRECTIONS.items()}
_RE = re.compile(r"^(\d+)([+-])(X|Y|Z|RX|RY|RZ)$")


def is_dof(label: str) -> bool:
    """True when ``label`` has the universal-file form ``NODE+DIR`` / ``NODE-DIR``."""
    return _RE.match(label) is not None


def parse_dof(label: str) -> tuple[int, int]:
    """``"103+Z"`` -> ``(103, 3)``, ``"7-RX"`` -> ``(7, -4)`` (node, signed direction code).

    Raises
    ------
    LabelError
        When the label is not of the form ``NODE(+|-)(X|Y|Z|RX|RY|RZ)``.
    """
    m = _RE.match(label)
    if m is None:
        raise LabelError(f"label {label!r} is not of the universal-file form NODE+DIR "
                         "(e.g. 103+Z, 7-RX)")
    code = DIRECTIONS[m.group(3)]
    return int(m.group(1)), code if m.group(2) == "+" else -code


def format_dof(node: int, direction: int) -> str:
    """``(103, 3)`` -> ``"103+Z"``; ``(7, -4)`` -> ``"7-RX"``.

    Raises
    ------
    LabelError
        For a direction code outside +-1..6 (0, the scalar code, included) or a negative node.
    """
    node, direction = int(node), int(direction)
    if abs(direction) not in _NAMES or node < 0:
        raise LabelError(f"node {node} direction {direction}: not a node and direction code "
                         "+-1..6 (X Y Z RX RY RZ)")
    return f"{node}{'+' if direction > 0 else '-'}{_NAMES[abs(direction)]}"
