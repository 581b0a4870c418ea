"""fbslab._json: every summary fbslab writes is strict JSON."""

import json
import math

import numpy as np
import pytest

from fbslab._json import dumps, jsonable


def test_numpy_values_become_python_and_non_finite_become_null():
    obj = {
        "a": np.float64(1.5), "b": np.int32(3), "c": np.bool_(True),
        "nan": np.float64("nan"), "inf": float("inf"), "ninf": np.float32("-inf"),
        "arr": np.array([[1.0, np.nan], [np.inf, 2.0]]), 7: (np.int64(1), [np.float64(2.0)]),
    }
    out = jsonable(obj)
    assert out == {"a": 1.5, "b": 3, "c": True, "nan": None, "inf": None, "ninf": None,
                   "arr": [[1.0, None], [None, 2.0]], "7": [1, [2.0]]}
    assert type(out["a"]) is float and type(out["b"]) is int and type(out["c"]) is bool
    text = dumps(obj)
    assert text.endswith("\n") and json.loads(text) == out


def test_finite_values_are_unchanged():
    assert jsonable(0.1) == 0.1 and jsonable("x") == "x" and jsonable(None) is None
    assert jsonable(np.float64(math.pi)) == math.pi


def test_unknown_types_are_named_by_json():
    with pytest.raises(TypeError, match="object"):
        dumps({"x": object()})
