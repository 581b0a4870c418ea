"""Universal files: dataset 58 (FRFs), 55 (mode shapes), 15/2411 (geometry), written and read
through pyuff, the library of the field."""

from __future__ import annotations

import numpy as np
import pytest

from fbslab.errors import LabelError, ValidationError
from fbslab.io import format_dof, parse_dof, read_shapes, write_shapes

# dataset 55 prints %13.5e: 6 significant digits, a relative rounding of 5e-6 of each value's
# own magnitude (half a unit in the 6th digit)
UFF55_RTOL = 5.0e-6


# ------------------------------------------------------------------ labels


@pytest.mark.parametrize("label, parsed", [("103+Z", (103, 3)), ("7-RX", (7, -4)),
                                           ("1+X", (1, 1)), ("12-RZ", (12, -6))])
def test_dof_labels_round_trip(label, parsed):
    assert parse_dof(label) == parsed
    assert format_dof(*parsed) == label


@pytest.mark.parametrize("label", ["A.x1", "103Z", "103+W", "+Z", "1+z", "1 +Z"])
def test_dof_label_refused(label):
    with pytest.raises(LabelError, match="universal-file form"):
        parse_dof(label)


# ------------------------------------------------------------------ dataset 55


def _shapes(n, m, seed, complex_=True):
    rng = np.random.default_rng(seed)
    psi = rng.standard_normal((n, m))
    return psi + 1j * rng.standard_normal((n, m)) if complex_ else psi


def test_write_shapes_complex_round_trip_through_pyuff(tmp_path):
    import pyuff

    labels = ["103+Z", "103+X", "7-Y", "8+Z"]
    psi = _shapes(4, 3, seed=5)
    f = np.array([12.3456789, 234.5, 1999.25])
    z = np.array([0.012, 0.0034, 0.05])
    path = tmp_path / "shapes.uff"
    mapping = write_shapes(path, f, z, psi, labels)
    assert mapping == {lab: lab for lab in labels}
    # pyuff reads the file as complex-mode dataset 55 with the eigenvalue in rad/s
    sets = pyuff.UFF(str(path)).read_sets()
    assert [s["type"] for s in sets] == [55, 55, 55]
    assert sets[1]["analysis_type"] == 3
    wn = 2 * np.pi * f[1]
    np.testing.assert_allclose([sets[1]["eig"].real, sets[1]["eig"].imag],
                               [-z[1] * wn, wn * np.sqrt(1 - z[1] ** 2)], rtol=UFF55_RTOL)
    # fbslab reads it back: frequencies exactly (ID line 5), shapes to the printed precision
    back = read_shapes(path)
    np.testing.assert_array_equal(back.frequencies_hz, f)
    np.testing.assert_array_equal(back.damping_ratios, z)
    got = back.rows(labels)
    assert np.all(np.abs(got.real - psi.real) <= UFF55_RTOL * np.abs(psi.real))
    assert np.all(np.abs(got.imag - psi.imag) <= UFF55_RTOL * np.abs(psi.imag))
    # a DOF not given is zero; the sign of "7-Y" was applied on writing
    np.testing.assert_array_equal(back.rows(["8+X"]), 0.0)
    np.testing.assert_allclose(back.rows(["7+Y"]), -psi[2:3], rtol=1e-5)


def test_write_shapes_real_with_rotations(tmp_path):
    labels = ["1+X", "1+RY", "2-RZ"]
    psi = _shapes(3, 2, seed=6, complex_=False)
    path = tmp_path / "real.unv"
    write_shapes(path, [10.0, 20.0], [0.01, 0.02], psi, labels)
    back = read_shapes(path)
    assert not np.iscomplexobj(back.shapes)
    assert len(back.labels) == 12  # 2 nodes x 6 directions
    np.testing.assert_allclose(back.rows(labels), psi, rtol=UFF55_RTOL)


def test_write_shapes_other_labels_numbered_in_order(tmp_path):
    labels = ["A.x1", "A.theta22", "B.y4"]
    psi = _shapes(3, 1, seed=7)
    mapping = write_shapes(tmp_path / "s.uff", [100.0], [0.01], psi, labels)
    assert mapping == {"A.x1": "1+X", "A.theta22": "2+X", "B.y4": "3+X"}
    back = read_shapes(tmp_path / "s.uff")
    np.testing.assert_allclose(back.rows(list(mapping.values())), psi, rtol=1e-5)


def test_write_shapes_refuses_bad_shapes(tmp_path):
    with pytest.raises(ValidationError, match=r"\(n_dof, n_modes\) = \(2, 1\)"):
        write_shapes(tmp_path / "s.uff", [1.0], [0.0], np.ones((1, 2)), ["1+X", "2+X"])
    with pytest.raises(LabelError, match="same node and direction"):
        write_shapes(tmp_path / "s.uff", [1.0], [0.0], np.ones((2, 1)), ["1+X", "1-X"])
    assert not (tmp_path / "s.uff").exists()


# ------------------------------------------------------------------ dataset 58

from _pyuff_files import known_frf, pyuff_records, write_pyuff  # noqa: E402

from fbslab import FRF  # noqa: E402
from fbslab.errors import FRFFileError  # noqa: E402
from fbslab.io import read_data, read_frf, write_data  # noqa: E402
from fbslab.io.uff import ASCII_RTOL, read_uff, write_uff  # noqa: E402

OUTS, INS = ["103+Z", "7-RX"], ["7-RX", "12+Y", "1-X"]


def _close_ascii(got, want):
    """Every real and imaginary part within the %20.11e rounding of its own value."""
    assert np.all(np.abs(got.real - want.real) <= ASCII_RTOL * np.abs(want.real))
    assert np.all(np.abs(got.imag - want.imag) <= ASCII_RTOL * np.abs(want.imag))


@pytest.mark.parametrize("quantity", ["receptance", "mobility", "accelerance"])
@pytest.mark.parametrize("binary", [False, True])
def test_pyuff_written_58_reads_back(tmp_path, quantity, binary):
    freq, H = known_frf(2, 3, seed=1)
    # records in a shuffled order: assembly is by response/reference DOF, not by position
    sets = pyuff_records(freq, H, OUTS, INS, quantity, binary=binary, even=not binary,
                         order=[4, 0, 5, 2, 1, 3])
    frf = read_frf(write_pyuff(tmp_path / "p.uff", sets))
    assert frf.quantity == quantity
    # DOFs in order of first appearance: record 5 is (7-RX, 12+Y), record 1 (103+Z, 7-RX)
    assert frf.outputs == ("7-RX", "103+Z") and frf.inputs == ("12+Y", "7-RX", "1-X")
    frf = frf.select(OUTS, INS)
    np.testing.assert_array_equal(frf.freq, freq)
    if binary:
        np.testing.assert_array_equal(frf.data, H)  # IEEE doubles: exact
    else:
        _close_ascii(frf.data, H)


@pytest.mark.parametrize("binary", [False, True])
def test_fbslab_58_read_by_pyuff_gives_the_same_arrays(tmp_path, binary):
    import pyuff

    freq, H = known_frf(2, 3, seed=2)
    frf = FRF(freq, H, OUTS, INS, "accelerance")
    write_uff(frf, tmp_path / "f.uff", binary=binary)
    sets = pyuff.UFF(str(tmp_path / "f.uff")).read_sets()
    assert len(sets) == 6
    for s in sets:
        o = OUTS.index(f"{s['rsp_node']}{'+' if s['rsp_dir'] > 0 else '-'}"
                       f"{['X', 'Y', 'Z', 'RX', 'RY', 'RZ'][abs(s['rsp_dir']) - 1]}")
        i = INS.index(f"{s['ref_node']}{'+' if s['ref_dir'] > 0 else '-'}"
                      f"{['X', 'Y', 'Z', 'RX', 'RY', 'RZ'][abs(s['ref_dir']) - 1]}")
        assert s["func_type"] == 4 and s["ordinate_spec_data_type"] == 12
        assert s["orddenom_spec_data_type"] == 13
        np.testing.assert_array_equal(s["x"], freq)
        if binary:
            np.testing.assert_array_equal(s["data"], H[:, o, i])
        else:
            _close_ascii(s["data"], H[:, o, i])


def test_other_labels_travel_in_the_id_lines(tmp_path):
    freq, H = known_frf(2, 2, seed=3)
    frf = FRF(freq, H, ["A.x1", "103+Z"], ["A.x1", "B.theta31"], "receptance")
    write_uff(frf, tmp_path / "l.uff", binary=True)
    back = read_frf(tmp_path / "l.uff")
    assert back.outputs == frf.outputs and back.inputs == frf.inputs
    np.testing.assert_array_equal(back.data, H)


def test_coherence_and_geometry_are_kept(tmp_path):
    import pyuff

    freq, H = known_frf(2, 3, seed=4)
    coh = np.random.default_rng(4).uniform(0.5, 1.0, H.shape)
    sets = [{"type": 15, "node_nums": [103, 7, 12], "def_cs": [0] * 3, "disp_cs": [0] * 3,
             "color": [0] * 3, "x": [0.0, 0.5, 1.0], "y": [0.25, 0.0, 0.0],
             "z": [0.0, 0.0, -0.125]}]
    sets += pyuff_records(freq, H, OUTS, INS, "receptance", binary=True, even=False)
    sets += pyuff_records(freq, coh + 0j, OUTS, INS, "receptance", binary=True, even=False,
                          func_type=6)
    for s in sets[-6:]:
        s["data"] = s["data"].real  # coherence: real ordinates
    data = read_uff(write_pyuff(tmp_path / "c.uff", sets))
    np.testing.assert_array_equal(data.coherence, coh)
    row = {r["label"]: r for r in data.dof_table}
    assert (row["7-RX"]["node"], row["7-RX"]["direction"], row["7-RX"]["x"]) == (7, -4, 0.5)
    assert row["1-X"]["node"] == 1 and np.isnan(row["1-X"]["x"])  # node 1 has no coordinates
    # HDF5 carries both; back to a universal file (2411 + coherence records), read by pyuff
    write_data(data, tmp_path / "c.h5")
    again = read_data(tmp_path / "c.h5")
    np.testing.assert_array_equal(again.coherence, coh)
    assert again.dof_table == data.dof_table or all(
        a["label"] == b["label"] for a, b in zip(again.dof_table, data.dof_table))
    write_data(again, tmp_path / "c2.uff", binary=True)
    types = [s["type"] for s in pyuff.UFF(str(tmp_path / "c2.uff")).read_sets()]
    assert types.count(2411) == 1 and types.count(58) == 12
    np.testing.assert_array_equal(read_uff(tmp_path / "c2.uff").coherence, coh)


def test_real_ordinates_and_units_label(tmp_path):
    freq, H = known_frf(1, 1, seed=5)
    sets = pyuff_records(freq, H.real + 0.0, ["1+Z"], ["2+Z"], "receptance", binary=True)
    sets[0]["data"] = H[:, 0, 0].real
    sets[0]["ordinate_spec_data_type"] = 0  # unknown: the units label decides
    sets[0]["ordinate_axis_units_lab"] = "m/s^2/N"
    frf = read_frf(write_pyuff(tmp_path / "r.uff", sets))
    assert frf.quantity == "accelerance" and np.iscomplexobj(frf.data)
    np.testing.assert_array_equal(frf.data[:, 0, 0], H[:, 0, 0].real)


# ------------------------------------------------------------------ bad universal files


def _valid(tmp_path, name="v.uff", binary=False):
    freq, H = known_frf(2, 2, seed=6)
    return write_pyuff(tmp_path / name, pyuff_records(freq, H, OUTS[:2], INS[:2],
                                                      "receptance", binary=binary))


def test_truncated_file_names_the_unterminated_record(tmp_path):
    p = _valid(tmp_path)
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.8)])  # cut inside the 4th record
    with pytest.raises(FRFFileError, match=r"record 4 is not terminated .*truncated"):
        read_frf(p)


def test_truncated_record_names_the_record(tmp_path):
    p = _valid(tmp_path)
    lines = p.read_text().splitlines(keepends=True)
    # drop two data lines of the second record (header: 13 lines after its opening -1)
    starts = [k for k, ln in enumerate(lines) if ln.strip() == "58"]
    del lines[starts[1] + 13: starts[1] + 15]
    p.write_text("".join(lines))
    with pytest.raises(FRFFileError, match=r"record 2 \(dataset 58, response 103\+Z, "
                                           r"reference 12\+Y\) holds \d+ values where its "
                                           r"header announces 40 \(truncated record\)"):
        read_frf(p)


def test_no_frf_record_names_the_records(tmp_path):
    freq, H = known_frf(1, 1, seed=7)
    sets = pyuff_records(freq, H, ["1+Z"], ["2+Z"], "receptance", func_type=1)
    with pytest.raises(FRFFileError, match=r"no FRF record .*record 1 \(dataset 58, response "
                                           r"1\+Z, reference 2\+Z\) function type 1 "
                                           r"\(time response\)"):
        read_frf(write_pyuff(tmp_path / "t.uff", sets))


def test_records_on_different_lines(tmp_path):
    freq, H = known_frf(1, 2, seed=8)
    sets = pyuff_records(freq, H, ["1+Z"], ["1+Z", "2+Z"], "receptance", binary=True,
                         even=False)
    sets[1]["x"] = freq.copy()
    sets[1]["x"][7] += 0.25
    with pytest.raises(FRFFileError, match=r"different frequency lines: record 2 .*first "
                                           r"differing line 8: 13.75 Hz against 13.5 Hz"):
        read_frf(write_pyuff(tmp_path / "m.uff", sets))


def test_duplicated_and_missing_pairs(tmp_path):
    freq, H = known_frf(2, 2, seed=9)
    sets = pyuff_records(freq, H, ["1+Z", "2+Z"], ["1+Z", "2+Z"], "receptance")
    with pytest.raises(FRFFileError, match=r"record 5 .* duplicates record 1"):
        read_frf(write_pyuff(tmp_path / "d.uff", sets + sets[:1]))
    with pytest.raises(FRFFileError, match=r"no FRF record for response 2\+Z, reference 2\+Z"):
        read_frf(write_pyuff(tmp_path / "g.uff", sets[:3]))


def test_mixed_quantities_refused(tmp_path):
    freq, H = known_frf(1, 2, seed=10)
    sets = pyuff_records(freq, H, ["1+Z"], ["1+Z", "2+Z"], "receptance")
    sets[1]["ordinate_spec_data_type"] = 12
    with pytest.raises(FRFFileError, match=r"record 2 .* is a accelerance, record 1 .* a "
                                           r"receptance"):
        read_frf(write_pyuff(tmp_path / "q.uff", sets))


def test_not_a_universal_file(tmp_path):
    p = tmp_path / "x.uff"
    p.write_text("hello\n")
    with pytest.raises(FRFFileError, match="no universal-file record"):
        read_frf(p)


def test_hdf5_file_named_uff_is_named_as_such(tmp_path):
    FRF([1.0, 2.0], np.ones((2, 1, 1)), ["1+X"], ["1+X"]).write(tmp_path / "x.h5")
    (tmp_path / "x.h5").rename(tmp_path / "x.uff")
    with pytest.raises(FRFFileError, match=r"x.uff: is an HDF5 file, not a universal file"):
        read_frf(tmp_path / "x.uff")
