"""``fbslab convert`` and universal files (written by pyuff, not by fbslab) through every verb:
convert, couple, fit, identify-joint."""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest
from _pyuff_files import pyuff_records, write_pyuff
from conftest import cli_fail as fail
from conftest import cli_ok as ok

from fbslab import FRF, virtual
from fbslab.cli import main
from fbslab.io.uff import ASCII_RTOL
from fbslab.models import Joint, assemble, spring_network

FREQ = 10.0 + 0.5 * np.arange(700)  # 10-359.5 Hz, printed exactly by ASCII universal files
QUANTITIES = ["receptance", "mobility", "accelerance"]
K_JOINT, C_JOINT = 5.0e4, 2.0
case_models: dict = {}  # the models of the fixture, by name


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """Two spring networks with universal-file labels, joined by a spring-damper; their exact
    FRFs of each quantity written by pyuff (ASCII and binary 58b) and by fbslab (HDF5)."""
    d = tmp_path_factory.mktemp("uff")
    A = spring_network([1.0, 2.0, 1.5], [(0, 1, 4e5, 5.0), (1, 2, 3e5, 3.0)],
                       ground=[(0, 1e5)], labels=["1+X", "2+X", "3+Z"], damping_ratio=0.01)
    B = spring_network([1.2, 0.8], [(0, 1, 2e5, 2.0)], ground=[(1, 5e4)],
                       labels=["7-RX", "8+Y"], damping_ratio=0.01)
    AB = assemble([A, B], joints=[Joint("3+Z", "7-RX", K_JOINT, C_JOINT)])
    case_models.update(A=A, B=B, AB=AB)
    known = {"A": A.frf(FREQ, A.labels, A.labels), "B": B.frf(FREQ, B.labels, B.labels),
             "AB": AB.frf(FREQ, ["3+Z", "7-RX"], ["3+Z", "7-RX"])}
    for name, frf in known.items():
        for q in QUANTITIES:
            Y = frf.to(q)
            for binary in (False, True):
                sets = pyuff_records(FREQ, Y.data, Y.outputs, Y.inputs, q, binary=binary,
                                     even=not binary)
                write_pyuff(d / f"{name}_{q}{'_b' if binary else ''}.uff", sets)
            Y.write(d / f"{name}_{q}.h5")
    return d, known


def _close_ascii(got, want):
    assert np.all(np.abs(got.real - want.real) <= ASCII_RTOL * np.abs(want.real))
    assert np.all(np.abs(got.imag - want.imag) <= ASCII_RTOL * np.abs(want.imag))


# ------------------------------------------------------------------ convert


@pytest.mark.parametrize("q", QUANTITIES)
@pytest.mark.parametrize("binary", [False, True])
def test_convert_pyuff_file_of_each_quantity(case, tmp_path, capsys, q, binary):
    d, known = case
    src = d / f"A_{q}{'_b' if binary else ''}.uff"
    out = ok(["convert", src, tmp_path / "A.h5"], capsys)
    assert f"{q}, 700 lines 10-359.5 Hz, 3 outputs x 3 inputs" in out
    got = FRF.read(tmp_path / "A.h5")
    want = known["A"].to(q)
    assert got.quantity == q and got.outputs == ("1+X", "2+X", "3+Z")
    np.testing.assert_array_equal(got.freq, FREQ)
    if binary:
        np.testing.assert_array_equal(got.data, want.data)
    else:
        _close_ascii(got.data, want.data)
    # on to CSV and back to a binary universal file: exact from here on
    ok(["convert", tmp_path / "A.h5", tmp_path / "A.csv"], capsys)
    ok(["convert", tmp_path / "A.csv", tmp_path / "A2.uff", "--binary"], capsys)
    again = FRF.read(tmp_path / "A2.uff")
    assert again.quantity == q
    np.testing.assert_array_equal(again.data, got.data)
    # --quantity converts on the way, exactly as FRF.to
    ok(["convert", src, tmp_path / "R.h5", "--quantity", "receptance"], capsys)
    np.testing.assert_array_equal(FRF.read(tmp_path / "R.h5").data, got.to("receptance").data)


def test_fbslab_universal_file_read_by_pyuff(case, tmp_path, capsys):
    import pyuff

    d, known = case
    ok(["convert", d / "A_mobility.h5", tmp_path / "A.uff", "--binary"], capsys)
    sets = pyuff.UFF(str(tmp_path / "A.uff")).read_sets()
    want = known["A"].to("mobility")
    assert len(sets) == 9
    for s in sets:
        o = want.output_index([f"{s['rsp_node']}+{'XYZ'[abs(s['rsp_dir']) - 1]}"])[0]
        i = want.input_index([f"{s['ref_node']}+{'XYZ'[abs(s['ref_dir']) - 1]}"])[0]
        assert s["ordinate_spec_data_type"] == 11  # velocity over force
        np.testing.assert_array_equal(s["x"], FREQ)
        np.testing.assert_array_equal(s["data"], want.data[:, o, i])


# ------------------------------------------------------------------ every verb reads them


def _h5_of(path, tmp_path):
    """The HDF5 file of what fbslab read from a universal file (ASCII: rounded values)."""
    out = tmp_path / (path.stem + "_read.h5")
    FRF.read(path).write(out)
    return out


def _couple(files, out, capsys):
    ok(["couple", *files, "--joint", f"3+Z=7-RX:k={K_JOINT},c={C_JOINT}", "-o", out], capsys)
    return FRF.read(out)


@pytest.mark.parametrize("binary", [False, True])
def test_couple_reads_universal_files(case, tmp_path, capsys, binary):
    d, known = case
    sfx = "_b" if binary else ""
    uffs = [d / f"A_receptance{sfx}.uff", d / f"B_receptance{sfx}.uff"]
    got = _couple(uffs, tmp_path / "C.h5", capsys)
    # the same coupling of the same values read from HDF5: identical
    h5s = [d / "A_receptance.h5", d / "B_receptance.h5"] if binary else \
        [_h5_of(p, tmp_path) for p in uffs]
    ref = _couple(h5s, tmp_path / "C_ref.h5", capsys)
    np.testing.assert_array_equal(got.data, ref.data)
    assert got.outputs == ref.outputs
    # and the assembly's exact FRF (coupling error of exact data: round-off times conditioning)
    truth = known["AB"]
    err = np.max(np.abs(got.block(truth.outputs, truth.inputs) - truth.data)) / np.max(
        np.abs(truth.data))
    assert err < 1e-9


def test_fit_reads_and_writes_universal_files(case, tmp_path, capsys):
    d, known = case
    Y = known["A"].select(inputs=["1+X"]).to("accelerance")  # one reference: a fast fit
    write_pyuff(tmp_path / "A1.uff", pyuff_records(FREQ, Y.data, Y.outputs, Y.inputs,
                                                   "accelerance", binary=True, even=False))
    Y.write(tmp_path / "A1.h5")
    ok(["fit", tmp_path / "A1.uff", "-o", tmp_path / "F.uff",
        "--summary", tmp_path / "S.json"], capsys)
    ok(["fit", tmp_path / "A1.h5", "-o", tmp_path / "F.h5",
        "--summary", tmp_path / "S2.json"], capsys)
    s1 = json.loads((tmp_path / "S.json").read_text())
    s2 = json.loads((tmp_path / "S2.json").read_text())
    assert s1["modes"] == s2["modes"] and len(s1["modes"]) == 3
    fitted = FRF.read(tmp_path / "F.uff")  # fbslab's own ASCII universal file
    assert fitted.quantity == "accelerance"
    _close_ascii(fitted.data, FRF.read(tmp_path / "F.h5").data)


def test_identify_joint_reads_universal_files(case, tmp_path, capsys):
    """Virtually measured interface FRFs (1 % noise) as pyuff files and as HDF5 (--noise
    given: a universal file has no provenance to say it, an fbslab HDF5 file has)."""
    d, known = case
    noise = virtual.RelativeRMSNoise(0.01)
    a, b = ["3+Z"], ["7-RX"]
    meas = {"A": virtual.measure(case_models["A"], FREQ, a, a, noise, seed=1),
            "B": virtual.measure(case_models["B"], FREQ, b, b, noise, seed=2),
            "AB": virtual.measure(case_models["AB"], FREQ, a + b, a + b, noise, seed=3)}
    for name, Y in meas.items():
        write_pyuff(tmp_path / f"{name}.uff", pyuff_records(
            FREQ, Y.data, Y.outputs, Y.inputs, "receptance", binary=True, even=False))
        Y.write(tmp_path / f"{name}.h5")

    def ident(ext, out):
        ok(["identify-joint", "--coupled", tmp_path / f"AB{ext}", "--sub",
            tmp_path / f"A{ext}", "--sub", tmp_path / f"B{ext}",
            "--interface", "3+Z=7-RX", "--noise", "0.01", "-o", tmp_path / out], capsys)
        return json.loads((tmp_path / out).read_text())["pairs"][0]

    got, ref = ident(".uff", "J.json"), ident(".h5", "J2.json")
    assert (got["a"], got["b"]) == ("3+Z", "7-RX")
    assert got["k"] == ref["k"] and got["c"] == ref["c"] and got["k_std"] == ref["k_std"]
    assert abs(got["k"] - K_JOINT) < 4 * got["k_std"]


# ------------------------------------------------------------------ bad input


def test_bad_universal_files_exit_2_naming_the_record(case, tmp_path, capsys):
    d, _ = case
    data = (d / "A_receptance.uff").read_bytes()
    (tmp_path / "cut.uff").write_bytes(data[: len(data) // 2])
    msg = fail(["convert", tmp_path / "cut.uff", tmp_path / "o.h5"], capsys)
    assert "cut.uff" in msg and "record 5 is not terminated" in msg and "truncated" in msg
    sets = pyuff_records(FREQ, np.ones((700, 1, 1)), ["1+X"], ["2+X"], "receptance",
                         func_type=1)  # a time response, no FRF
    write_pyuff(tmp_path / "time.uff", sets)
    msg = fail(["couple", tmp_path / "time.uff", d / "B_receptance.h5", "--interface",
                "1+X=7-RX", "-o", tmp_path / "o.h5"], capsys)
    assert "no FRF record" in msg and "record 1 (dataset 58, response 1+X, reference 2+X) " \
        "function type 1 (time response)" in msg
    sets = pyuff_records(FREQ, np.ones((700, 1, 2)), ["1+X"], ["1+X", "2+X"], "receptance",
                         binary=True, even=False)
    sets[1]["x"] = FREQ * (1 + 1e-7)
    write_pyuff(tmp_path / "mixed.uff", sets)
    msg = fail(["fit", tmp_path / "mixed.uff", "-o", tmp_path / "o.h5", "--summary",
                tmp_path / "o.json"], capsys)
    assert "different frequency lines: record 2 (dataset 58, response 1+X, reference 2+X)" in msg
    assert re.search(r"first differing line 1: 10\.000001\d* Hz against 10\.0 Hz", msg)
    assert not any(p.name.startswith("o.") for p in tmp_path.iterdir())


def test_convert_usage_errors(case, tmp_path, capsys):
    d, _ = case
    assert "unknown FRF file extension '.txt'" in fail(
        ["convert", d / "A_receptance.h5", tmp_path / "A.txt"], capsys)
    assert "--binary" in fail(
        ["convert", d / "A_receptance.h5", tmp_path / "A.csv", "--binary"], capsys)
    assert "refusing to overwrite" in fail(
        ["convert", d / "A_receptance.h5", d / "A_receptance.h5"], capsys)
    assert "no such file" in fail(["convert", tmp_path / "none.uff", tmp_path / "A.h5"], capsys)


def test_file_without_quantity_reads_as_receptance(case, tmp_path, capsys):
    d, known = case
    p = tmp_path / "noq.h5"
    known["A"].to("mobility").write(p)  # mobility values, but the attribute is removed
    with h5py.File(p, "a") as fh:
        del fh.attrs["quantity"]
    ok(["convert", p, tmp_path / "noq.csv"], capsys)
    assert FRF.read(p).quantity == "receptance"
    assert (tmp_path / "noq.csv").read_text().startswith("frequency_hz,")  # no quantity line


def test_axis_message_names_the_first_differing_line(case, tmp_path, capsys):
    d, known = case
    B = known["B"]
    shifted = FRF(B.freq * (1 + 1e-7), B.data, B.outputs, B.inputs)
    shifted.write(tmp_path / "B_shift.h5")
    msg = fail(["couple", d / "A_receptance.h5", tmp_path / "B_shift.h5", "--interface",
                "3+Z=7-RX", "-o", tmp_path / "o.h5"], capsys)
    assert "frequency axes differ" in msg and "B_shift.h5" in msg
    assert re.search(r"first differing line 1: 10\.0 Hz in \S+A_receptance\.h5, "
                     r"10\.000001\d* Hz in \S+B_shift\.h5", msg), msg
    assert "largest difference 3.6e-05 Hz at line 700 (1e-07 relative)" in msg


def test_ascii_universal_file_warns_when_lines_lose_digits(tmp_path, capsys):
    f = np.array([10.0, 12.3456789, 20.0])
    FRF(f, np.ones((3, 1, 1)), ["1+X"], ["1+X"]).write(tmp_path / "odd.h5")
    ok(["convert", tmp_path / "odd.h5", tmp_path / "odd_b.uff", "--binary"], capsys)
    assert main(["convert", str(tmp_path / "odd.h5"), str(tmp_path / "odd.uff")]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "line 2 (12.3456789 Hz) is written as 12.3457 Hz" in err
    assert FRF.read(tmp_path / "odd.uff").freq[1] == 12.3457
    assert FRF.read(tmp_path / "odd_b.uff").freq[1] == 12.3456789
