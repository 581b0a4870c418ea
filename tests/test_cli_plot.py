"""``fbslab plot`` and the real measured beam of pyuff (../shared/data/pyuff-beam: the pyuff
project, github.com/ladisk/pyuff, data/meas_point_{1,2,3}.txt, MIT licence) through the text
reader, ``convert``, ``plot`` and ``fit``."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_fail as fail
from conftest import cli_ok as ok

from fbslab import FRF
from fbslab.io.text import read_complex_column, read_complex_columns
from fbslab.io.uff import ASCII_RTOL
from fbslab.plot.frf import Curve, noise_floor

#: a copy of ../shared/data/pyuff-beam shipped with the tests (pyuff project, MIT licence,
#: its LICENSE and README beside the data), so that the real-data tests run on any machine
BEAM = Path(__file__).resolve().parent / "data" / "pyuff-beam"
needs_beam = pytest.mark.skipif(not BEAM.is_dir(), reason="pyuff-beam data not present")
#: peaks of the beam's bending modes (README of the data set), Hz
BEAM_PEAKS = [51.5, 142.0, 279.0, 460.0, 687.0, 959.0]


def png_size(path):
    head = Path(path).read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def beam(tmp_path_factory):
    """The beam's accelerance, 0-1000 Hz at 1 Hz: accelerometer at node 1 (1+Z), hammer at
    nodes 1, 2, 3; the direction Z is our assumption (the data set does not say)."""
    d = tmp_path_factory.mktemp("beam")
    frf = read_complex_columns([BEAM / f"meas_point_{k}.txt" for k in (1, 2, 3)],
                               np.arange(1001.0), ["1+Z"], ["1+Z", "2+Z", "3+Z"],
                               "accelerance", {"source_data": "pyuff data/meas_point_N.txt"})
    frf.write(d / "beam.h5")
    return d, frf


@needs_beam
def test_text_reader_reads_every_value_exactly(beam):
    _, frf = beam
    first = (BEAM / "meas_point_1.txt").read_text().splitlines()[0]
    assert frf.data[0, 0, 0] == complex(first)  # Python's repr: read back exactly
    assert frf.shape == (1001, 1, 3)
    np.testing.assert_array_equal(read_complex_column(BEAM / "meas_point_2.txt"),
                                  frf.data[:, 0, 1])


@needs_beam
def test_beam_through_convert_and_pyuff(beam, tmp_path, capsys):
    import pyuff

    d, frf = beam
    ok(["convert", d / "beam.h5", tmp_path / "beam.uff"], capsys)
    sets = pyuff.UFF(str(tmp_path / "beam.uff")).read_sets()
    assert [s["ref_node"] for s in sets] == [1, 2, 3]
    for k, s in enumerate(sets):
        assert s["ordinate_spec_data_type"] == 12 and s["abscissa_spacing"] == 1
        np.testing.assert_array_equal(s["x"], frf.freq)
        got, want = s["data"], frf.data[:, 0, k]
        assert np.all(np.abs(got.real - want.real) <= ASCII_RTOL * np.abs(want.real))
        assert np.all(np.abs(got.imag - want.imag) <= ASCII_RTOL * np.abs(want.imag))
    ok(["convert", tmp_path / "beam.uff", tmp_path / "beam.csv"], capsys)
    back = FRF.read(tmp_path / "beam.csv")
    assert back.quantity == "accelerance" and back.inputs == ("1+Z", "2+Z", "3+Z")
    msg = fail(["convert", tmp_path / "beam.uff", tmp_path / "r.h5", "--quantity",
                "receptance"], capsys)
    assert "0 Hz line" in msg and not (tmp_path / "r.h5").exists()


@needs_beam
def test_plot_beam(beam, tmp_path, capsys):
    d, _ = beam
    out = ok(["plot", d / "beam.h5", "--band", "1:1000", "-o", tmp_path / "beam.png"], capsys)
    assert "3 FRF(s), accelerance" in out
    w, h = png_size(tmp_path / "beam.png")
    assert 700 <= w <= 1100 and 500 <= h <= 900  # one panel, legible at its own size
    ok(["plot", d / "beam.h5", "--inputs", "2+Z", "-o", tmp_path / "one.png"], capsys)
    assert (tmp_path / "one.png").stat().st_size > 10_000


def test_plot_overlays_files_and_refuses_bad_input(tmp_path, capsys):
    rng = np.random.default_rng(0)
    f = np.linspace(10.0, 200.0, 300)
    H = 1.0 / ((50.0 + 1j * f[:, None, None]) ** 2 + 80.0 ** 2) * np.ones((1, 2, 2))
    a = FRF(f, H, ["A.x1", "A.y1"], ["A.x1", "A.theta1"])
    a.write(tmp_path / "a.h5")
    noisy = a.with_data(H + 1e-6 * (rng.standard_normal(H.shape)
                                    + 1j * rng.standard_normal(H.shape)))
    noisy.write(tmp_path / "b.csv")
    out = ok(["plot", tmp_path / "a.h5", tmp_path / "b.csv", "--outputs", "A.x1", "-o",
              tmp_path / "ab.png"], capsys)
    assert "4 FRF(s)" in out and png_size(tmp_path / "ab.png")[0] > 500
    assert "A.z9" in fail(["plot", tmp_path / "a.h5", "--outputs", "A.z9", "-o",
                           tmp_path / "x.png"], capsys)
    assert "band" in fail(["plot", tmp_path / "a.h5", "--band", "300:400", "-o",
                           tmp_path / "x.png"], capsys)
    assert ".png" in fail(["plot", tmp_path / "a.h5", "-o", tmp_path / "x.h5"], capsys)
    a.to("mobility").write(tmp_path / "m.h5")
    assert "different quantities" in fail(["plot", tmp_path / "a.h5", tmp_path / "m.h5",
                                           "-o", tmp_path / "x.png"], capsys)
    assert not (tmp_path / "x.png").exists()


def test_noise_floor_estimates_the_noise_and_decides_the_phase_style():
    rng = np.random.default_rng(5)
    f = np.linspace(10.0, 500.0, 2000)
    H = 1.0 / (1e4 - (2 * np.pi * f / 10) ** 2 + 20j * f)  # smooth, one resonance
    sigma = 0.02 * np.sqrt(np.mean(np.abs(H) ** 2))
    n = sigma / np.sqrt(2) * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
    # the median estimator: within 10 % of the true sigma for 2000 lines (its spread is ~3 %)
    assert noise_floor(H + n) == pytest.approx(sigma, rel=0.1)
    assert noise_floor(H) < 1e-3 * np.median(np.abs(H))  # an exact FRF is smooth
    from fbslab.plot.frf import _phase_points

    _, ph, dots = _phase_points(Curve(f, H + n, "noisy"))
    assert dots and ph.size < f.size  # only above 3x the floor
    ff, ph, dots = _phase_points(Curve(f, H, "exact"))
    assert not dots and np.all(np.abs(np.diff(ph[np.isfinite(ph)])) < 180)  # broken at wraps


@needs_beam
@pytest.mark.slow
def test_fit_of_the_real_beam_finds_its_bending_modes(beam, tmp_path, capsys):
    d, _ = beam
    ok(["fit", d / "beam.h5", "--band", "20:1000", "-o", tmp_path / "fit.h5", "--summary",
        tmp_path / "fit.json"], capsys)
    modes = [m["frequency_hz"] for m in json.loads((tmp_path / "fit.json").read_text())["modes"]]
    for peak in BEAM_PEAKS:  # each bending mode found within 1 Hz (the line spacing)
        assert min(abs(np.array(modes) - peak)) < 1.0, (peak, modes)


def test_wide_report_figures_are_capped_with_a_legible_legend():
    from fbslab.plot.frf import LEGEND_FONTSIZE, MAX_WIDTH, STYLE, frf_figure

    f = np.linspace(10.0, 100.0, 50)
    c = [Curve(f, 1.0 / (f + 1j), "truth"), Curve(f, 1.1 / (f + 1j), "prediction")]
    fig = frf_figure([c, c, c], ncols=3, note="a note")
    w, h = fig.get_size_inches()
    assert w == MAX_WIDTH and w * STYLE["savefig.dpi"] <= 1430  # was 19.2 in (2496 px)
    (leg,) = fig.legends
    assert leg.get_texts()[0].get_fontsize() == LEGEND_FONTSIZE


def test_figure_legend_keeps_inside_the_figure():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from fbslab.plot.frf import frf_figure

    f = np.linspace(10.0, 100.0, 50)
    c = [Curve(f, (1 + 0.1 * k) / (f + 1j), f"case {k}: k_theta = {10 ** k:.0e} N m/rad, long")
         for k in range(5)]
    fig = frf_figure([c, c], note="a note")
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    (leg,) = fig.legends
    box = leg.get_window_extent(renderer)
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width  # fewer columns, more rows
    rows = {round(t.get_window_extent(renderer).y0) for t in leg.get_texts()}
    assert len(rows) > 1  # the five entries wrapped onto two rows or more
