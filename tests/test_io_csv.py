"""FRFs as CSV: ``frequency_hz``, then ``re OUT/IN``, ``im OUT/IN`` for every pair."""

from __future__ import annotations

import numpy as np
import pytest

from fbslab import FRF
from fbslab.errors import FRFFileError, LabelError
from fbslab.io import read_csv, write_csv


def _frf(quantity="receptance", seed=0):
    rng = np.random.default_rng(seed)
    freq = np.linspace(1.0, 3.0, 7) * np.pi  # not representable in few digits
    H = (rng.standard_normal((7, 2, 3)) + 1j * rng.standard_normal((7, 2, 3))) * 1e-7
    return FRF(freq, H, ["A.x1", "103+Z"], ["A.x1", "7-RX", "B,1"], quantity)


@pytest.mark.parametrize("quantity", ["receptance", "mobility", "accelerance"])
def test_csv_round_trip_is_exact(tmp_path, quantity):
    frf = _frf(quantity)
    frf.write(tmp_path / "f.csv")  # FRF.write dispatches on the extension
    back = FRF.read(tmp_path / "f.csv")
    assert back.quantity == quantity
    assert back.outputs == frf.outputs and back.inputs == frf.inputs
    np.testing.assert_array_equal(back.freq, frf.freq)  # 17 significant digits: exact
    np.testing.assert_array_equal(back.data, frf.data)


def test_csv_layout_and_pandas(tmp_path):
    import pandas as pd

    frf = _frf()
    write_csv(frf, tmp_path / "f.csv")
    text = (tmp_path / "f.csv").read_text()
    assert text.splitlines()[0].startswith("frequency_hz,re A.x1/A.x1,im A.x1/A.x1,re A.x1/7-RX")
    assert '"re A.x1/B,1"' in text.splitlines()[0]  # a comma in a label is quoted
    table = pd.read_csv(tmp_path / "f.csv")
    assert table.shape == (7, 1 + 2 * 6)
    np.testing.assert_array_equal(table["im 103+Z/7-RX"], frf.data[:, 1, 1].imag)
    # a non-receptance states its quantity on a first comment line
    write_csv(frf.to("mobility"), tmp_path / "m.csv")
    assert (tmp_path / "m.csv").read_text().startswith("# quantity: mobility\n")


def test_csv_columns_in_any_order(tmp_path):
    frf = _frf()
    write_csv(frf, tmp_path / "f.csv")
    lines = (tmp_path / "f.csv").read_text().splitlines()
    import csv

    rows = list(csv.reader(lines))
    perm = [0] + [c for k in (5, 0, 3, 1, 4, 2) for c in (1 + 2 * k, 2 + 2 * k)]
    with open(tmp_path / "p.csv", "w", newline="") as fh:
        csv.writer(fh).writerows([[r[c] for c in perm] for r in rows])
    back = read_csv(tmp_path / "p.csv").select(frf.outputs, frf.inputs)
    np.testing.assert_array_equal(back.data, frf.data)


@pytest.mark.parametrize("text, match", [
    ("freq,re a/b,im a/b\n1,2,3\n", "first column must be 'frequency_hz'"),
    ("frequency_hz,re a/b,im a/c\n1,2,3\n", r"columns 2-3 .* are not 're OUT/IN'"),
    ("frequency_hz,re a/b,im a/b,re c/d,im c/d\n1,2,3,4,5\n", "no columns for the pair a/d"),
    ("frequency_hz,re a/b,im a/b\n1,2\n", "unreadable data|values per line"),
    ("frequency_hz,re a/b,im a/b\n1,2,x\n", "unreadable data"),
    ("frequency_hz,re a/b,im a/b\n2,1,1\n1,1,1\n", "strictly increasing"),
    ("# quantity: velocity\nfrequency_hz,re a/b,im a/b\n1,2,3\n", "unknown quantity"),
    ("frequency_hz,re a/b,im a/b\n", "no data line"),
])
def test_bad_csv_names_the_defect(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(FRFFileError, match=match) as info:
        read_csv(p)
    assert "bad.csv" in str(info.value)


def test_csv_refuses_a_slash_in_a_label(tmp_path):
    frf = FRF([1.0], np.ones((1, 1, 1)), ["a/b"], ["c"])
    with pytest.raises(LabelError, match="may not hold '/'"):
        write_csv(frf, tmp_path / "s.csv")
    assert not (tmp_path / "s.csv").exists()
