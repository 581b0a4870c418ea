"""Strict JSON for fbslab's summaries: numpy values as plain Python, non-finite numbers as null.

Every JSON file fbslab writes (``summary.json``, ``fbslab fit --summary``, ``fbslab
identify-joint -o``, the studies' summaries) goes through :func:`jsonable`, so that the files are
valid JSON (RFC 8259 has no NaN or Infinity) whatever numpy types the results hold. A value
that is not finite (an undefined standard error, a condition number of an exactly singular
line) becomes ``null``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["jsonable", "dumps"]


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars and arrays as Python numbers and lists, NaN/inf as None.

    Mappings become dicts with string keys, tuples and arrays lists; anything else that is
    not a JSON type is returned unchanged (``json.dumps`` then names it).
    """
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def dumps(obj: Any) -> str:
    """Indented, strict JSON text of :func:`jsonable` ``(obj)``, with a final newline."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n"
