"""``fbslab fit``: outputs on success, one ``error:`` line, exit 2 and nothing written on failure."""

import json
import re

import h5py
import numpy as np
import pytest
import scipy.linalg as sla

from fbslab import FRF, LumpedModel
from fbslab.cli import main
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure


def chain(n: int = 5, zeta: float = 0.02) -> LumpedModel:
    """Grounded 5-mass chain, modal damping 2 %, modes 178-1390 Hz."""
    M = np.diag(np.linspace(1.0, 1.8, n))
    K = np.zeros((n, n))
    for k, kk in enumerate(np.linspace(3e7, 1.5e7, n)):
        if k == 0:
            K[0, 0] += kk
        else:
            e = np.zeros(n)
            e[k - 1], e[k] = 1.0, -1.0
            K += kk * np.outer(e, e)
    w2, phi = sla.eigh(K, M)
    C = M @ phi @ np.diag(2 * zeta * np.sqrt(w2)) @ phi.T @ M
    return LumpedModel([f"C.x{k + 1}" for k in range(n)], M, K, C, name="chain")


@pytest.fixture(scope="module")
def model():
    return chain()


@pytest.fixture
def measured(tmp_path, model):
    frf = measure(model, frequency_grid(1.0, 1600.0, 1.0), inputs=["C.x1", "C.x5"],
                  noise=RelativeRMSNoise(0.01), seed=4)
    path = tmp_path / "in.h5"
    frf.write(path)
    return path, frf


def _files(folder):
    return sorted(p.name for p in folder.iterdir())


def _strict_json(path):
    def refuse(x):
        raise ValueError(f"non-standard JSON constant {x}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_fit_writes_regenerated_frfs_and_summary(tmp_path, measured, model, capsys):
    path, frf = measured
    out, summ = tmp_path / "fitted.h5", tmp_path / "summary.json"
    rc = main(["fit", str(path), "-o", str(out), "--summary", str(summ)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert captured.err == ""
    assert "fitted.h5" in captured.out and "5 mode(s)" in captured.out
    fitted = FRF.read(out)
    assert fitted.outputs == frf.outputs and fitted.inputs == frf.inputs
    np.testing.assert_array_equal(fitted.freq, frf.freq)
    exact = model.frf(frf.freq, frf.outputs, frf.inputs).data
    err_in = np.sqrt(np.mean(np.abs(frf.data - exact) ** 2))
    err_fit = np.sqrt(np.mean(np.abs(fitted.data - exact) ** 2))
    assert err_fit < err_in / 3  # the model is closer to the truth than the noisy data
    assert fitted.provenance["command"] == "fbslab fit"
    s = _strict_json(summ)
    fn = model.modes().natural_frequencies_hz
    got = np.array([m["frequency_hz"] for m in s["modes"]])
    np.testing.assert_allclose(got, fn, rtol=5e-3)
    np.testing.assert_allclose([m["damping_ratio"] for m in s["modes"]], 0.02, rtol=0.15)
    assert s["band_hz"] == [1.0, 1600.0] and s["n_modes"] == 5
    assert s["orders"]["max"] >= s["orders"]["min_populated"] >= 3
    assert isinstance(s["rejected"], list)
    assert 0.005 < s["misfit"]["relative_rms"] < 0.02  # ~ the 1 % noise
    assert _files(tmp_path) == ["fitted.h5", "in.h5", "summary.json"]


def test_band_and_modes_options(tmp_path, measured, model, capsys):
    path, _ = measured
    out, summ = tmp_path / "f.h5", tmp_path / "s.json"
    rc = main(["fit", str(path), "--band", "150:800", "--modes", "2", "-o", str(out),
               "--summary", str(summ)])
    assert rc == 0, capsys.readouterr().err
    s = _strict_json(summ)
    assert s["band_hz"] == [150.0, 800.0] and s["n_modes_requested"] == 2
    assert len(s["modes"]) == 2
    fn = model.modes().natural_frequencies_hz
    for m in s["modes"]:
        assert 150 < m["frequency_hz"] < 800
        assert np.min(np.abs(fn - m["frequency_hz"]) / fn) < 5e-3


def test_zero_hz_line_disables_the_lower_residual(tmp_path, model, capsys):
    frf = measure(model, frequency_grid(0.0, 1600.0, 1.0), inputs=["C.x1"])
    path = tmp_path / "in0.h5"
    frf.write(path)
    out, summ = tmp_path / "f.h5", tmp_path / "s.json"
    assert main(["fit", str(path), "-o", str(out), "--summary", str(summ)]) == 0
    s = _strict_json(summ)
    assert s["residual_terms"]["lower"] is False and "0 Hz" in s["residual_terms"]["lower_note"]
    fitted = FRF.read(out)
    assert fitted.freq[0] == 0.0
    np.testing.assert_allclose(fitted.data, frf.data, rtol=0, atol=1e-6 * np.abs(frf.data).max())


def _write_nan_file(path, frf):
    with h5py.File(path, "w") as fh:
        fh.attrs["format"] = "fbslab.frf"
        fh.attrs["version"] = 1
        fh.attrs["quantity"] = "receptance"
        fh["freq"] = frf.freq
        H = frf.data.copy()
        H[10, 0, 0] = np.nan
        fh["H"] = H
        fh["outputs"] = np.array(frf.outputs, dtype=h5py.string_dtype())
        fh["inputs"] = np.array(frf.inputs, dtype=h5py.string_dtype())


@pytest.mark.parametrize("case, extra, expect", [
    ("nan", [], "in-nan.h5"),
    ("missing", [], "nothere.h5"),
    ("empty band", ["--band", "200:200"], "200:200"),
    ("inverted band", ["--band", "300:200"], "300:200"),
    ("band outside", ["--band", "2000:3000"], "2000:3000"),
    ("too few lines", ["--band", "100:110"], "100:110"),
    ("modes zero", ["--modes", "0"], "--modes"),
    ("modes negative", ["--modes", "-3"], "--modes"),
    ("modes not int", ["--modes", "two"], "--modes"),
    ("too many modes", ["--modes", "9"], "9 asked"),
    ("bad band text", ["--band", "abc"], "abc"),
])
def test_bad_input_one_error_line_exit_2_nothing_written(tmp_path, measured, capsys, case, extra,
                                                         expect):
    path, frf = measured
    if case == "nan":
        path = tmp_path / "in-nan.h5"
        _write_nan_file(path, frf)
    if case == "missing":
        path = tmp_path / "nothere.h5"
    before = _files(tmp_path)
    rc = main(["fit", str(path), *extra, "-o", str(tmp_path / "out.h5"),
               "--summary", str(tmp_path / "sum.json")])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert expect in lines[0]
    assert "Traceback" not in err
    assert _files(tmp_path) == before


def test_missing_output_folder_and_input_as_output(tmp_path, measured, capsys):
    path, _ = measured
    rc = main(["fit", str(path), "-o", str(tmp_path / "no" / "f.h5"), "--summary",
               str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: --output") and "does not exist" in err
    rc = main(["fit", str(path), "-o", str(path), "--summary", str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "input file" in err
    assert _files(tmp_path) == ["in.h5"]


def test_failure_in_the_last_write_leaves_nothing(tmp_path, measured, capsys, monkeypatch):
    path, _ = measured

    def boom(self, p):
        raise OSError("disk full")

    monkeypatch.setattr(FRF, "write", boom)
    rc = main(["fit", str(path), "-o", str(tmp_path / "f.h5"), "--summary",
               str(tmp_path / "s.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "disk full" in err
    assert _files(tmp_path) == ["in.h5"]


def test_fit_is_listed_in_the_help(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    out = capsys.readouterr().out
    assert "--band" in out and "--modes" in out and "--summary" in out


def test_summary_shapes_and_chart(tmp_path, measured, model, capsys):
    """Per mode: mpc, the shape over every output ({label: [re, im]}, 1 at the largest entry)
    and the participation; --shapes FILE.h5 and --chart FIG.png written with the rest."""
    path, frf = measured
    out, summ = tmp_path / "fitted.h5", tmp_path / "summary.json"
    shapes, chart = tmp_path / "shapes.h5", tmp_path / "chart.png"
    rc = main(["fit", str(path), "-o", str(out), "--summary", str(summ), "--shapes", str(shapes),
               "--chart", str(chart)])
    capsys.readouterr()
    assert rc == 0 and shapes.is_file() and chart.stat().st_size > 10_000
    s = _strict_json(summ)
    md = model.modes()
    assert len(s["modes"]) == md.natural_frequencies_hz.size == 5
    for r, mode in enumerate(s["modes"]):
        assert set(mode["shape"]) == set(frf.outputs)
        mags = [np.hypot(*v) for v in mode["shape"].values()]
        assert max(mags) == pytest.approx(1.0, abs=1e-12)
        # modal damping: real shapes, MPC 1 to the noise level; the shape is the exact one
        assert mode["mpc"] > 0.999
        exact = md.shapes[model.index(frf.outputs), r]
        got = np.array([complex(*mode["shape"][lab]) for lab in frf.outputs])
        mac = abs(np.vdot(exact, got)) ** 2 / (np.vdot(exact, exact).real * np.vdot(got, got).real)
        assert mac > 0.999
        assert set(mode["participation"]) == set(frf.inputs)
    with h5py.File(shapes) as h:
        assert h.attrs["format"] == "fbslab.shapes"
        assert h["shapes"].shape == (5, 5) and h["residues"].shape == (5, 2, 5)
        np.testing.assert_allclose(h["frequency_hz"][()], [m["frequency_hz"] for m in s["modes"]])


def test_shapes_and_chart_bad_extensions_write_nothing(tmp_path, measured, capsys):
    path, _ = measured
    for flag, name in (("--shapes", "s.txt"), ("--chart", "c.h5")):
        rc = main(["fit", str(path), "-o", str(tmp_path / "f.h5"), "--summary",
                   str(tmp_path / "s.json"), flag, str(tmp_path / name)])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error:") and flag in err
    assert _files(tmp_path) == ["in.h5"]


def test_help_names_the_automatic_order(capsys):
    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    text = capsys.readouterr().out
    assert "1..30" not in text and "at least 30, at most 80" in " ".join(text.split())


def test_shapes_as_universal_file(tmp_path, measured, capsys):
    pytest.importorskip("fbslab.io.uff")
    pyuff = pytest.importorskip("pyuff")
    path, _ = measured
    target = tmp_path / "shapes.uff"
    rc = main(["fit", str(path), "-o", str(tmp_path / "f.h5"), "--summary",
               str(tmp_path / "s.json"), "--shapes", str(target)])
    capsys.readouterr()
    assert rc == 0
    sets = pyuff.UFF(str(target)).read_sets()
    sets = sets if isinstance(sets, list) else [sets]
    assert len(sets) == 5 and all(d["type"] == 55 for d in sets)


def _big_h5(path, n_lines=40_000, outputs=("C.x1", "C.x2"), inputs=("C.x1",)):
    """An FRF file of n_lines x 2 x 1 (1.28 MB of /H): only its header is looked at."""
    freq = np.arange(1, n_lines + 1) * 0.05
    H = np.full((n_lines, len(outputs), len(inputs)), 1e-6 + 1e-7j)
    FRF(freq, H, list(outputs), list(inputs)).write(path)
    return path


def test_big_file_is_refused_before_reading(tmp_path, capsys, monkeypatch):
    """FBSLAB_MEMORY=1M: the 1.28 MB file's fit needs more (the working factor times its /H
    size, from the header): one error line naming the bytes and the way out, exit 2, nothing
    read (FRF.read would fail the test) and nothing written."""
    from fbslab.commands import fit as cmd

    path = _big_h5(tmp_path / "big.h5")
    h = 40_000 * 2 * 16
    assert cmd.fit_memory_bytes(path) == (cmd.READ_FACTOR + cmd.FIT_WORKING_FACTOR) * h \
        + cmd.FIT_BASE_BYTES
    # lines 0.05, 0.10, ..., 2000 Hz: the band 0:500 Hz holds a quarter of them
    assert cmd.fit_memory_bytes(path, (0.0, 500.0)) == cmd.READ_FACTOR * h \
        + cmd.FIT_WORKING_FACTOR * h // 4 + cmd.FIT_BASE_BYTES
    monkeypatch.setenv("FBSLAB_MEMORY", "1M")

    def no_read(*a, **k):
        raise AssertionError("the file was read before the memory check")

    monkeypatch.setattr(FRF, "read", no_read)
    out, summ = tmp_path / "f.h5", tmp_path / "s.json"
    rc = main(["fit", str(path), "-o", str(out), "--summary", str(summ)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    msg = err[0]
    assert msg.startswith("error: fitting ") and str(path) in msg and "1.22 MiB of FRFs" in msg
    assert "needs " in msg and "1 MiB available" in msg and "--band" in msg
    assert _files(tmp_path) == ["big.h5"]


def test_memory_check_passes_when_it_fits(tmp_path, monkeypatch):
    """The estimate against an ample FBSLAB_MEMORY: no refusal (check_memory returns)."""
    from fbslab._util import check_memory
    from fbslab.commands.fit import fit_memory_bytes

    path = _big_h5(tmp_path / "big.h5")
    monkeypatch.setenv("FBSLAB_MEMORY", "1G")
    check_memory(fit_memory_bytes(path), "fit", "")
    assert fit_memory_bytes(tmp_path / "missing.h5") == 0  # the reader names that defect


@pytest.mark.slow
def test_fit_shows_progress_on_a_terminal(tmp_path, measured, capsys, monkeypatch):
    """On a terminal the fit draws its stages on stderr and ends with 'done'; the result
    line stays on stdout (printed after the progress line is ended). Silence in a pipe:
    tests/test_cli_identify_joint.py and tests/test_progress.py (same StageProgress)."""
    import io
    import sys

    from fbslab import progress as prog

    class Tty(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.delenv("FBSLAB_QUIET", raising=False)
    path, _ = measured
    argv = ["fit", str(path), "--band", "150:800", "--modes", "2", "-o",
            str(tmp_path / "f.h5"), "--summary", str(tmp_path / "s.json")]
    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(prog.Progress, "_MIN_INTERVAL", 0.0)
    clock = [0.0]

    def tick():
        clock[0] += 1.0
        return clock[0]

    monkeypatch.setattr(prog.time, "monotonic", tick)
    assert main(argv) == 0
    text = err.getvalue()
    for stage in ("1/4 (25 %) fitting", "2/4 (50 %) regenerating", "3/4 (75 %) writing"):
        assert f"fit: {stage}" in text, text
    assert re.search(r"fit: 4/4 \(100 %\) done, \d+\.\d s *\n$", text), text
    assert "2 mode(s)" in capsys.readouterr().out
