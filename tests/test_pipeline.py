"""The main job: runs end to end, meets its targets, writes every output (all of them or none),
refuses bad config."""

import json

import numpy as np
import pytest

from fbslab import FRF, pipeline
from fbslab.cli import main
from fbslab.errors import ConfigError, ValidationError
from fbslab.pipeline import DEFAULT_CONFIG, compute, render, run_pipeline

# the full default run (three couplings, figures) takes 10-30 s: every test that uses it is slow
slow = pytest.mark.slow


def tree(root):
    """Every path under ``root``, with the size and modification time of each file (a folder's
    own mtime changes when a staging folder comes and goes inside it: not a change of content)."""
    return sorted((str(p.relative_to(root)), p.stat().st_size, p.stat().st_mtime_ns)
                  if p.is_file() else (str(p.relative_to(root)),) for p in root.rglob("*"))


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    summary = run_pipeline(out=out, progress=False)
    return out, summary


@slow
def test_summary_holds_the_headline_figures(run):
    out, summary = run
    on_disk = json.loads((out / "summary.json").read_text())
    for key in ("coupling_error_noise_free", "natural_frequency_error_max_pct", "frac_min",
                "joint", "runtime_s"):
        assert key in on_disk, key
    assert on_disk["coupling_error_noise_free"] < 1e-9
    assert on_disk["natural_frequency_error_max_pct"] <= 0.5
    assert on_disk["frac_min"] >= 0.99
    for pair in on_disk["joint"]["pairs"]:
        assert abs(pair["k_error_pct"]) <= 5.0, pair


@slow
def test_every_mode_in_band_is_found(run):
    _, summary = run
    for c, row in summary["coupling"].items():
        assert row["modes_found"] == row["modes_in_band"], c


@slow
def test_fitting_first_beats_coupling_raw_noisy_frfs(run):
    _, summary = run
    for row in summary["coupling"].values():
        assert row["frac_min"] > row["frac_min_raw"]
    for name in ("A", "B"):
        assert summary["fit"][name]["denoising_gain"] > 3.0


@slow
def test_outputs_are_written(run):
    out, summary = run
    report = (out / "report.md").read_text()
    for name in ("subsystem_A", "stabilisation_A", "coupled_rigid", "coupled_kramer",
                 "coupled_nelson-crandall", "joint"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 10_000
        assert f"figures/{name}.png" in report
    truth = FRF.read(out / "truth_kramer.h5")
    pred = FRF.read(out / "coupled_kramer.h5")
    assert truth.same_axis(pred) and truth.outputs == pred.outputs
    np.testing.assert_array_equal(pred.data, summary.datasets["coupled_kramer"].data)
    # a global figure: RMS error over every entry and line, relative to the truth's RMS; it is
    # dominated by the peak of the 0.4 %-damped first coupled mode (a 0.03 % frequency error
    # there moves the peak amplitude by several percent)
    rms = np.sqrt(np.mean(np.abs(pred.data - truth.data) ** 2) / np.mean(np.abs(truth.data) ** 2))
    assert rms == pytest.approx(summary["coupling"]["kramer"]["rms_error"])
    assert rms < 0.1


@slow
def test_same_seed_same_numbers(tmp_path, run, monkeypatch):
    _, summary = run
    cfg = json.loads(json.dumps(DEFAULT_CONFIG))
    cfg["couplings"] = ["kramer"]
    monkeypatch.chdir(tmp_path)
    again = compute(cfg)  # the computation alone writes nothing
    assert list(tmp_path.iterdir()) == []
    assert again.summary["coupling"]["kramer"]["frac_min"] == summary["coupling"]["kramer"]["frac_min"]
    assert again.summary["joint"]["pairs"] == summary["joint"]["pairs"]


@slow
def test_summary_carries_the_rotation_measurement(run):
    out, summary = run
    assert json.loads((out / "summary.json").read_text())["measurement"]["rotations"] == "direct"
    assert summary["config"]["measurement"]["rotations"] == "direct"


@slow
def test_report_gives_rms_errors_in_percent(run):
    out, summary = run
    report = (out / "report.md").read_text()
    assert "RMS error %" in report and "`max cond`" in report
    pct = 100 * summary["coupling"]["kramer"]["rms_error"]
    assert f"{pct:.3g}" in report  # the fraction 0.0x printed as x %


def test_obstacle_in_the_way_exits_2_and_leaves_the_folder_unchanged(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("a file of the user's")
    (out / "figures").write_text("a file where the figures folder must go")
    before = tree(tmp_path)
    assert main(["run", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "figures" in err[0], err
    assert tree(tmp_path) == before


@slow
def test_late_failure_publishes_nothing(tmp_path, run):
    """An obstacle met only while the figures are written (after every .h5 is staged): nothing
    appears, the folder's own files are kept, no staging folder is left behind."""
    _, summary = run
    out = tmp_path / "out"
    (out / "figures" / "subsystem_A.png").mkdir(parents=True)
    (out / "A_truth.h5").write_text("old")
    before = tree(tmp_path)
    with pytest.raises(ValidationError, match="subsystem_A.png"):
        render(summary.result, out)
    assert tree(tmp_path) == before
    assert (out / "A_truth.h5").read_text() == "old"


def test_unknown_rotations_refused(tmp_path, capsys):
    cfg = tmp_path / "vp.toml"
    cfg.write_text('[measurement]\nrotations = "laser"\n')
    out = tmp_path / "out"
    assert main(["run", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "laser" in err[0] and "rotations" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("text, match", [
    ("[grid]\nfmin = 'low'\n", "fmin"),
    ("[nosuch]\na = 1\n", "unknown table"),
    ("[noise]\nlevel = -1\n", "level"),
    ("[grid\n", "invalid TOML"),
    ("couplings = ['glue']\n", "glue"),
    ("[measurement]\nrotations = 'laser'\n", "laser"),
])
def test_bad_config_is_one_error_line(tmp_path, capsys, text, match):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert main(["run", "--config", str(cfg), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and match in err[0], err
    assert not out.exists()


# --------------------------------------------------------------------------- virtual point
PERFECT_BENCH = {"noise_level": 0.0, "sensor_position_std": 0.0, "sensor_orientation_std_deg": 0.0,
                 "impact_position_std": 0.0, "impact_direction_std_deg": 0.0,
                 "mass_loading": False, "flexibility_hz": 0.0}


def test_virtual_point_on_a_perfect_bench_equals_the_direct_measurement():
    """Noise-free, exact geometry, rigid hubs: the hub DOFs reconstructed by the VPT equal the
    directly measured ones; the reduction is a 3-DOF least-squares solve with condition numbers
    of a few units, so round-off bounds it far below the 1e-10 asked for."""
    cfg = {"noise": {"level": 0.0}, "grid": {"fmin": 100.0, "fmax": 3500.0, "df": 10.0},
           "measurement": {"rotations": "virtual point"}, "vpt": {"errors": PERFECT_BENCH}}
    s = pipeline.setup(cfg)
    assert s.vpt is not None and s.vpt.errors.active() == ()
    subs = pipeline.stage_measurement(s, pipeline.stage_models(s))
    for name in ("A", "B"):
        exact, measured = subs[name].exact.data, subs[name].measured.data
        assert np.abs(measured - exact).max() <= 1e-10 * np.abs(exact).max()
        assert subs[name].vpt is not None


@pytest.mark.slow
def test_virtual_point_run_reports_its_consistency(tmp_path):
    cfg = {"grid": {"fmin": 100.0, "fmax": 3500.0, "df": 4.0}, "couplings": ["kramer"],
           "measurement": {"rotations": "virtual point"}}
    r = pipeline.compute(cfg, raw=False)
    m = r.summary["measurement"]
    assert m["rotations"] == "virtual point"
    hubs = {h: c for per in m["virtual_point"].values() for h, c in per.items()}
    assert set(hubs) == {"A", "B"}
    # the default bench (0.5 mm, 1 deg scatter) is seen by the consistency indicators ...
    assert not all(c["consistent"] for kinds in hubs.values() for c in kinds.values())
    # ... and the joint either covers the truth within 2 std or says it cannot be trusted
    for p in r.summary["joint"]["pairs"]:
        covered = abs(p["k"] - p["k_true"]) <= 2 * p["k_std"]
        assert covered or p.get("identifiable") is False
    report = pipeline.render(r, tmp_path / "out")
    text = report.read_text()
    assert "Virtual point" in text and (tmp_path / "out/figures/vpt_layout.png").is_file()


def test_unknown_vpt_error_key_is_refused():
    with pytest.raises(ConfigError, match="sensor_wobble"):
        pipeline.setup({"measurement": {"rotations": "virtual point"},
                        "vpt": {"errors": {"sensor_wobble": 1.0}}})
