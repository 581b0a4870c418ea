"""Shared validation of plain arguments (``fbslab._validate``): bands and numbers."""

import numpy as np
import pytest

from fbslab import FRF
from fbslab._validate import check_band, check_integer, check_number, check_range
from fbslab.errors import ConfigError, ValidationError


def test_band_accepts_and_converts():
    assert check_band(None) is None
    assert check_band((0, 10)) == (0.0, 10.0)
    assert check_band(np.array([5.0, 6.5])) == (5.0, 6.5)


@pytest.mark.parametrize("band, match", [
    ((10.0, 5.0), "band 10:5 Hz is empty or inverted"),
    ((5.0, 5.0), "empty or inverted"),
    ((-1.0, 5.0), "negative"),
    ((0.0, np.inf), "not finite"),
    ((1.0, 2.0, 3.0), "expected"),
    ("1:2", "string"),
    (5.0, "expected"),
])
def test_band_refuses(band, match):
    with pytest.raises(ValidationError, match=match):
        check_band(band)


def test_band_names_the_argument_and_frf_select_uses_it():
    with pytest.raises(ValidationError, match="^--band 3:2 Hz"):
        check_band((3, 2), "--band")
    H = FRF(np.arange(1.0, 11.0), np.ones((10, 1, 1), complex), ["a"], ["b"])
    assert H.select(band=(2.0, 4.0)).freq.tolist() == [2.0, 3.0, 4.0]
    with pytest.raises(ValidationError, match="inverted"):
        H.select(band=(4.0, 2.0))


def test_numbers():
    assert check_number("2.5", "x") == 2.5
    assert check_number(0, "x", low=0.0) == 0.0
    with pytest.raises(ValidationError, match="x: must be finite and > 0, got 0.0"):
        check_number(0, "x", low=0.0, strict=True)
    with pytest.raises(ConfigError, match="p: not a number"):
        check_number("heavy", "p", error=ConfigError)
    with pytest.raises(ValidationError, match="not a number"):
        check_number(True, "x")
    with pytest.raises(ValidationError, match="finite"):
        check_number(np.nan, "x")
    assert check_integer(np.int64(3), "n", low=1) == 3
    for bad in (2.0, True, "3"):
        with pytest.raises(ValidationError, match="n: expected an integer"):
            check_integer(bad, "n")
    assert check_range((1, 2), "r") == (1.0, 2.0)
    with pytest.raises(ValidationError, match="r: min 3 > max 2"):
        check_range((3, 2), "r")
