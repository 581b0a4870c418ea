"""The paper's studies: files written, exactness of the substructuring, trends, the CLI verb."""

import json

import numpy as np
import pandas as pd
import pytest

from fbslab import ConfigError, ValidationError, studies
from fbslab.cli import main
from fbslab.models import reducer

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every study run once (shaft-stiffness through the command line, in the CLI test)."""
    out = tmp_path_factory.mktemp("studies")
    return out, {name: studies.run_study(name, out) for name in studies.STUDIES
                 if name != "shaft-stiffness"}


def _check_files(summary, out):
    assert summary["figures"] and summary["tables"]
    for path in summary["figures"]:
        assert path.startswith(str(out)) and path.endswith(".png")
        with open(path, "rb") as fh:
            assert fh.read(8) == PNG
    for path in summary["tables"]:
        df = pd.read_csv(path)
        assert len(df) > 0
    json.dumps(summary)  # the summary is JSON-serialisable
    leftovers = [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert not leftovers  # no temporary file left behind


@pytest.mark.slow  # uses the module fixture that runs every study (~40-60 s)
@pytest.mark.parametrize("name", [n for n in studies.STUDIES if n != "shaft-stiffness"])
def test_study_writes_its_files(runs, name):
    out, results = runs
    s = results[name]
    assert s["study"] == name and s["out"] == str(out)
    _check_files(s, out)
    assert s["notes"]


@pytest.mark.slow  # uses the module fixture that runs every study (~40-60 s)
def test_validation_substructuring_is_exact(runs):
    s = runs[1]["validation"]
    assert s["max_coupling_error"] < 1e-9
    errors = pd.DataFrame(s["errors"])
    assert set(errors["coupling"]) == set(reducer.COUPLINGS)
    assert (errors["min_frac"] > 1 - 1e-12).all()
    # Table 1 analogue: frequencies from the substructured FRFs = the direct model's poles
    t1 = pd.read_csv([p for p in s["tables"] if p.endswith("table1-fbslab.csv")][0])
    matched = t1[t1["status"] == "matched"]
    # every mode found, both copies of the double roots at 650 and 970 Hz included (issue 11)
    assert (t1["status"] == "matched").all(), t1
    assert (np.abs(t1["direct_hz"] - 650.0) < 0.5).sum() == 2
    assert (np.abs(t1["direct_hz"] - 970.0) < 0.5).sum() == 2
    assert np.abs(matched["difference_pct"]).max() < 1e-4


def test_table3_against_the_paper_and_the_exact_poles():
    t = studies.table3()
    assert list(t["paper A"].dropna()) == studies.PAPER["table3"]["A"]
    assert list(t["paper AB"]) == studies.PAPER["table3"]["AB"]
    # fbslab's AB column (normal modes) against the state-space poles of the rigid model
    poles = reducer.full_model(None, "rigid").modes().natural_frequencies_hz
    np.testing.assert_allclose(t["fbslab AB"].to_numpy()[1:-1], np.sort(poles)[1:-1], rtol=1e-9)
    np.testing.assert_allclose(t["AB diff (%)"].iloc[1],
                               100 * (t["fbslab AB"].iloc[1] / 260 - 1), rtol=1e-12)
    # the calibrated features match (README): bearing modes and the coupling-half mode
    assert t["A diff (%)"].iloc[[2, 4, 7]].abs().max() < 0.1
    t1 = studies.table1()
    assert t1["recomputed error (%)"].iloc[0] == pytest.approx(100 * 8 / 26)


@pytest.mark.slow  # uses the module fixture that runs every study (~40-60 s)
def test_coupling_stiffness_shifts_are_monotone(runs):
    s = runs[1]["coupling-stiffness"]
    f = s["first_coupled_mode_hz"]
    assert f["case 1"] < f["case 2"] < f["case 3"] < f["rigid"]
    for k in range(3):  # every one of the three first coupled modes
        v = [s["coupled_modes_hz"][c][k] for c in ("case 1", "case 2", "case 3", "rigid")]
        assert np.all(np.diff(v) > 0)
    assert max(s["max_rel_error"].values()) < 1e-9


def test_mode_tracking_follows_crossing_modes():
    """Lowering a joint stiffness can only lower each eigenvalue branch (Rayleigh): every
    tracked mode must decrease monotonically, also where it crosses another (the coupled mode
    at 715 Hz passes the 650 Hz bearing modes), and the end point must be the set of modes of
    the last model."""
    p = reducer.load_parameters()
    ks = np.geomspace(5e8, 1e4, 120)
    models = [reducer.full_model(p, "rigid")] + [
        reducer.full_model(studies._kramer(p, k), "kramer") for k in ks]
    tr = studies.track_modes(models)
    assert not np.isnan(tr).any()
    elastic = tr[0] > 0
    steps = np.diff(tr[:, elastic], axis=0)
    assert np.all(steps <= 1e-7 * tr[1:, elastic])
    last = np.sort(models[-1].normal_modes()[0])[:-1]  # the coupling-half mode is not followed
    np.testing.assert_allclose(np.sort(tr[-1]), last, rtol=1e-9)
    crossed = (tr[0] > 700) & (tr[0] < 720)
    assert tr[-1][crossed][0] < 650 < tr[0][crossed][0]


@pytest.mark.slow  # uses the module fixture that runs every study (~40-60 s)
def test_translational_vs_torsional_trend(runs):
    s = runs[1]["translational-vs-torsional"]
    fs = s["first_coupled_mode_shift_pct"]
    assert max(abs(v) for v in fs["translational"]) < 1.0
    assert max(abs(v) for v in fs["torsional"]) > 10.0


def test_cli_study_verb(tmp_path, capsys):
    """``--config`` with a partial parameter file: the study runs on the user's set (the
    table's base modes are those of that set's Kramer model, not of the default)."""
    out = tmp_path / "cli"
    cfg = tmp_path / "mine.toml"
    cfg.write_text("[stiffness]\nmesh = 3.0e8\n[inertia]\nmotor = 5.0e-3\n")
    assert main(["study", "shaft-stiffness", "--config", str(cfg), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "figure:" in printed and "table:" in printed and f"parameters: {cfg}" in printed
    assert (out / "shaft-stiffness-fig6.png").read_bytes()[:8] == PNG
    table = pd.read_csv(out / "shaft-stiffness.csv")
    assert {"base_hz", "A_hz", "B_hz", "A_change_pct", "B_change_pct"} <= set(table.columns)
    mine = studies.load_study_parameters(cfg)
    assert mine["stiffness"]["mesh"] == 3.0e8 and mine["stiffness"]["bearing"] == 1.0e8
    f = np.sort(reducer.full_model(mine, "kramer").normal_modes()[0])
    np.testing.assert_allclose(table["base_hz"], f[f > 0], rtol=1e-9)
    f_default = np.sort(reducer.full_model(None, "kramer").normal_modes()[0])
    assert np.abs(table["base_hz"].to_numpy() / f_default[f_default > 0] - 1).max() > 0.01


def test_cli_study_bad_config_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    for text, word in (("[stiffness]\nmesh = -1.0\n", "stiffness.mesh"),
                       ("[stifness]\nmesh = 3e8\n", "stifness"),
                       ("[stiffness\n", "invalid TOML")):
        bad.write_text(text)
        assert main(["study", "validation", "--config", str(bad), "--out",
                     str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and word in err[0]
        assert str(bad) in err[0]
    assert main(["study", "validation", "--config", str(tmp_path / "none.toml"), "--out",
                 str(tmp_path / "o")]) == 2
    assert "none.toml" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_run_configuration_parameters_are_accepted(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text("[noise]\nlevel = 0.02\n[parameters.stiffness]\nbearing = 2.0e8\n")
    p = studies.load_study_parameters(cfg)
    assert p["stiffness"]["bearing"] == 2.0e8 and p["stiffness"]["mesh"] == 2.0e8
    full = studies.load_study_parameters(
        "src/fbslab/data/reducer_updated.toml")  # a complete parameter file
    assert full == studies.updated_parameters()


@pytest.mark.slow  # uses the module fixture that runs every study (~40-60 s)
def test_validation_writes_table3_of_the_updated_and_original_sets(runs):
    out, results = runs
    t = pd.read_csv(out / "table3.csv")
    assert {"system", "mode", "paper_hz", "fbslab_hz", "difference_pct"} <= set(t.columns)
    assert list(t["system"].unique()) == ["A", "B", "AB"]
    assert [int((t["system"] == k).sum()) for k in ("A", "B", "AB")] == [8, 8, 15]
    nz = t["paper_hz"] > 0
    assert t.loc[nz, "difference_pct"].abs().max() < 1.0  # the updated set
    ref = studies.table3_modes(None)  # the original set: the embedded default
    np.testing.assert_allclose(t["original_hz"], ref["fbslab_hz"], rtol=1e-9)
    assert t.loc[nz, "original_difference_pct"].abs().max() > 50
    assert t.loc[nz, "physical_difference_pct"].abs().max() > 40
    # the CSV holds 10 significant digits: |d pct| <= 100 * 5e-10 * (f / f_paper) ~ 5e-8
    np.testing.assert_allclose(t["difference_pct"], 100 * (t["fbslab_hz"] / t["paper_hz"] - 1),
                               rtol=0, atol=1e-6)
    floor = pd.read_csv(out / "table3-floor.csv")
    assert (floor["floor_excess_pct"] > 5).any()
    par = pd.read_csv(out / "table3-parameters.csv").set_index("parameter")
    assert par.loc["stiffness.shaft_torsion", "updated"] == 1e5


def test_study_files_are_published_all_or_nothing(tmp_path):
    """A failure while writing the second file leaves nothing: not the first file, not the
    folder, no staging leftovers."""
    from matplotlib.figure import Figure

    class Broken(pd.DataFrame):
        def to_csv(self, *a, **k):
            raise OSError("disk full")

    fig = Figure()
    fig.add_subplot().plot([0, 1])
    out = tmp_path / "o"
    with pytest.raises(OSError, match="disk full"):
        studies._write(out, {"a": fig}, {"b": Broken({"x": [1.0]})})
    assert not out.exists() and not list(tmp_path.iterdir())
    figs, tabs = studies._write(out, {"a": fig}, {"b": pd.DataFrame({"x": [1.0]})})
    assert sorted(p.name for p in out.iterdir()) == ["a.png", "b.csv"]


def test_cli_rejects_an_unknown_study(tmp_path, capsys):
    assert main(["study", "no-such-study", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "no-such-study" in err[0]
    assert not (tmp_path / "x").exists()
    (tmp_path / "file").write_text("")
    assert main(["study", "validation", "--out", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "file" in err[0]


def test_study_names_agree_and_bad_input_writes_nothing(tmp_path):
    from fbslab.commands import study

    assert study.STUDIES == studies.STUDIES and study.DEFAULT_OUT == studies.DEFAULT_OUT
    with pytest.raises(ValidationError, match="nope"):
        studies.run_study("nope", tmp_path / "a")
    bad = reducer.load_parameters(overrides={"study": {"coupling_cases": [-1.0, 5e4, 5e5]}})
    with pytest.raises(ConfigError, match="k_theta"):
        studies.run_study("coupling-stiffness", tmp_path / "b", params=bad)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_plot_helpers(tmp_path):
    from fbslab.plot.frf import Curve, frf_figure, frf_unit, save_figure

    assert frf_unit("A.y2", "A.y2") == "m/N"
    assert frf_unit("A.theta22", "B.x3") == "rad/N"
    assert frf_unit("A.x1", "A.theta11", "accelerance") == "m/s²/(N m)"
    assert frf_unit("A.foo", "A.x1") == "unit"
    freq = np.linspace(1.0, 100.0, 50)
    c = Curve(freq, 1.0 / (1.0 + 1j * freq), "c")
    fig = frf_figure([[c], [c]], titles=["a", "b"], insets=[None, (10.0, 20.0)], note="n")
    path = save_figure(fig, tmp_path / "f.png")
    assert path.read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]
    with pytest.raises(ValidationError, match="does not exist"):
        save_figure(fig, tmp_path / "missing" / "f.png")
    with pytest.raises(ValidationError, match="panels"):
        frf_figure([[c]], titles=["a", "b"])


def test_compute_then_render(tmp_path):
    """compute() writes nothing; render() writes every file of the result and the summary."""
    from matplotlib.figure import Figure

    with pytest.raises(ValidationError, match="nope"):
        studies.compute("nope")
    fig = Figure()
    fig.add_subplot().plot([0, 1])
    res = studies.StudyResult("validation", {"f": fig}, {"t": pd.DataFrame({"x": [1.0]})},
                              {"notes": ["n"]}, 0.5)
    s = studies.render(res, tmp_path / "o")
    assert s["study"] == "validation" and s["notes"] == ["n"] and s["time_s"] >= 0.5
    assert s["figures"] == [str(tmp_path / "o" / "f.png")]
    assert s["tables"] == [str(tmp_path / "o" / "t.csv")]
    assert (tmp_path / "o" / "f.png").read_bytes()[:8] == PNG
