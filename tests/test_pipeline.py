"""The main job: runs end to end, meets its targets, writes every output (all of them or none),
refuses bad config."""

import json

import numpy as np
import pytest

from fbslab import FRF, pipeline
from fbslab.cli import main
from fbslab.errors import ConfigError, ValidationError
from fbslab.pipeline import DEFAULT_CONFIG, compute, render, run_pipeline

# the full default run (three couplings, virtual point with its error budget, figures) takes
# 30-60 s: every test that uses it is slow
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


@pytest.fixture(scope="module")
def direct_run():
    """The main job with the hub DOFs measured directly (the earlier default), no files."""
    return compute({"measurement": {"rotations": "direct"}})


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
def test_fitting_first_beats_coupling_raw_noisy_frfs(run, direct_run):
    _, summary = run
    for row in summary["coupling"].values():
        assert row["frac_min"] > row["frac_min_raw"]
    for name in ("A", "B"):
        # the fit removes noise, not the bench's geometric bias: with the virtual point it
        # still brings every subsystem closer to the truth; measured directly (noise only),
        # by more than 3x (1701 lines against a few dozen modal parameters per FRF)
        assert summary["fit"][name]["denoising_gain"] > 1.0
        assert direct_run.summary["fit"][name]["denoising_gain"] > 3.0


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
    cfg["vpt"]["budget"] = False  # the joint's figures (and error bars) do not depend on it
    monkeypatch.chdir(tmp_path)
    again = compute(cfg)  # the computation alone writes nothing
    assert list(tmp_path.iterdir()) == []
    assert again.summary["coupling"]["kramer"]["frac_min"] == summary["coupling"]["kramer"]["frac_min"]
    assert again.summary["joint"]["pairs"] == summary["joint"]["pairs"]


def test_the_default_run_measures_the_hubs_with_a_virtual_point():
    s = pipeline.setup()
    assert s.config["measurement"]["rotations"] == "virtual point"
    assert s.vpt is not None and s.vpt.errors.noise is s.noise  # the run's [noise] on channels
    assert pipeline.setup({"measurement": {"rotations": "direct"}}).vpt is None


@slow
def test_summary_carries_the_rotation_measurement(run, direct_run):
    out, summary = run
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["measurement"]["rotations"] == "virtual point"
    assert summary["config"]["measurement"]["rotations"] == "virtual point"
    assert set(on_disk["measurement"]["virtual_point"]) == {"A", "B"}
    assert direct_run.summary["measurement"] == {"rotations": "direct"}


@slow
def test_default_virtual_point_run_meets_the_targets_with_error_bars_that_cover(run):
    """Issue 13's must-hold at the default bench: coupled frequencies within 0.5 %, FRAC >=
    0.99, k within 5 % with an error bar (noise and stated geometry) that covers the truth."""
    _, summary = run
    assert summary["natural_frequency_error_max_pct"] <= 0.5
    assert summary["frac_min"] >= 0.99
    assert summary["modes_missed"] == 0
    geo = summary["joint"]["geometric_uncertainty"]
    assert geo["draws"] == DEFAULT_CONFIG["vpt"]["draws"] and geo["failed"] == 0
    for p in summary["joint"]["pairs"]:
        assert abs(p["k_error_pct"]) <= 5.0
        assert p["k_std"] == pytest.approx(np.sqrt(p["k_std_noise"]**2 + p["k_std_geometry"]**2
                                                   + p.get("k_std_mounts", 0.0)**2), rel=1e-12)
        assert p["k_std_mounts"] > 0  # the default bench states its mount scatter
        assert p["k_std_geometry"] > 0 and p["k_std_noise"] > 0
        assert abs(p["k"] - p["k_true"]) <= 2 * p["k_std"], p
        assert p["k_z"] == pytest.approx((p["k"] - p["k_true"]) / p["k_std"])


@slow
def test_error_budget_shows_which_source_breaks_what(run):
    out, summary = run
    eb = summary["measurement"]["error_budget"]
    assert set(eb["benches"]) == {"default", "issue"}
    rows = {(r["bench"], r["source"]): r for r in eb["rows"]}
    sources = ("sensor_position", "sensor_orientation", "impact_position", "impact_direction",
               "flexibility", "all")
    assert set(rows) == {(b, s) for b in ("default", "issue") for s in sources}
    # the default bench keeps every target with every source; the issue's 0.5 mm / 1 deg
    # bench breaks FRAC >= 0.99 (the budget says which source and by how much)
    for s in sources:
        d = rows[("default", s)]
        assert d["frac_min"] >= 0.99 and d["f_shift_max_pct"] <= 0.5
        assert abs(d["k_error_pct"]) <= 5.0
    assert rows[("issue", "all")]["frac_min"] < 0.99
    assert not any(r["same_as_above"] for r in eb["rows"])  # no two rows the same bench
    report = (out / "report.md").read_text()
    assert "### Error budget" in report and "**the run itself**" in report
    assert "k std, geometry" in report


@slow
def test_direct_measurement_still_gives_the_earlier_figures(direct_run):
    s = direct_run.summary
    assert s["coupling_error_noise_free"] < 1e-9
    assert s["natural_frequency_error_max_pct"] <= 0.5 and s["modes_missed"] == 0
    assert s["frac_min"] >= 0.99
    for p in s["joint"]["pairs"]:
        assert abs(p["k_error_pct"]) <= 5.0
        assert "k_std_geometry" not in p  # noise-only error bars: no geometry to propagate
    assert direct_run.budget is None and "error_budget" not in s["measurement"]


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


ISSUE_BENCH = {"sensor_position_std": 0.5e-3, "sensor_orientation_std_deg": 1.0,
               "impact_position_std": 0.5e-3, "impact_direction_std_deg": 1.0}


@pytest.mark.slow
def test_virtual_point_run_reports_its_consistency(tmp_path):
    cfg = {"grid": {"fmin": 100.0, "fmax": 3500.0, "df": 4.0}, "couplings": ["kramer"],
           "measurement": {"rotations": "virtual point"}, "vpt": {"errors": ISSUE_BENCH}}
    r = pipeline.compute(cfg, raw=False)
    m = r.summary["measurement"]
    assert m["rotations"] == "virtual point"
    hubs = {h: c for per in m["virtual_point"].values() for h, c in per.items()}
    assert set(hubs) == {"A", "B"}
    # the issue's bench (0.5 mm, 1 deg scatter) is seen by the consistency indicators ...
    assert not all(c["consistent"] for kinds in hubs.values() for c in kinds.values())
    # ... and the joint either covers the truth within 2 std or says it cannot be trusted
    # (not identifiable, or its model and noise do not explain the data: chi-square)
    adequate = (r.summary["joint"].get("adequacy") or {}).get("adequate")
    for p in r.summary["joint"]["pairs"]:
        covered = abs(p["k"] - p["k_true"]) <= 2 * p["k_std"]
        assert covered or p.get("identifiable") is False or adequate is False
    report = pipeline.render(r, tmp_path / "out")
    text = report.read_text()
    assert "Virtual point" in text and (tmp_path / "out/figures/vpt_layout.png").is_file()


@pytest.mark.parametrize("draws", [1, -2, 2.5, True])
def test_bad_draws_refused(draws):
    with pytest.raises(ConfigError, match="draws"):
        pipeline.setup({"vpt": {"draws": draws}})


def test_unknown_vpt_error_key_is_refused():
    with pytest.raises(ConfigError, match="sensor_wobble"):
        pipeline.setup({"measurement": {"rotations": "virtual point"},
                        "vpt": {"errors": {"sensor_wobble": 1.0}}})


# --------------------------------------------------------------------------- geometric verdicts
def _joint_with_geometry(seeds, monkeypatch=None, mass=0.0):
    """Stages 5 and 5b of the default run with the seeds ``(A, B, AB)``; with ``mass``, the
    joint has that inertance (kg m^2) in the measured assembly (primal assembly, measured by
    the virtual point as the rest)."""
    import dataclasses
    import warnings

    from fbslab.models import reducer

    s = pipeline.setup({"seeds": dict(zip(("A", "B", "AB"), seeds))})
    m = pipeline.stage_models(s)
    if mass:
        interface, assembled = reducer.interface, reducer.assembled_model
        monkeypatch.setattr(reducer, "interface", lambda p=None, c="rigid": (
            interface(p, c)[0], [dataclasses.replace(j, m=mass) for j in interface(p, c)[1]]))
        monkeypatch.setattr(reducer, "full_model", lambda p=None, c="rigid": assembled(p, c))
    subs = pipeline.stage_measurement(s, m)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        j = pipeline.stage_joint(s, subs, defer_warnings=True)
        held = list(j.pending_warnings)
        pipeline.stage_geometric_uncertainty(s, subs, j)
    return j, held, [str(w.message) for w in rec]


@slow
def test_joint_verdicts_account_for_the_stated_geometry(monkeypatch):
    """Seeds 131-133 of the default bench: the noise-only score test calls the virtual point's
    leak a joint inertance (k not identifiable); judged against noise and the stated geometry
    the pair is identifiable, k covered, and no warning says otherwise. A real joint inertance
    of 1e-5 kg m^2 (k biased by 4-5 total stds) is still flagged, with a warning naming it."""
    j, held, emitted = _joint_with_geometry((131, 132, 133))
    p = j.summary["pairs"][0]
    g = p["diagnostics"]["geometry"]
    assert g["noise_only"]["identifiable"] is False and "inertance" in g["noise_only"]["reason"]
    assert any("not identifiable" in str(w) for w in held)
    assert p["identifiable"] is True and p["reason"] is None
    assert p["diagnostics"]["judged_against"] == "noise+geometry"
    assert abs(p["k_z"]) <= 2
    assert not any("not identifiable" in w for w in emitted + j.summary["warnings"])
    assert j.summary["geometric_uncertainty"]["verdicts"].startswith("judged against noise")

    j, held, emitted = _joint_with_geometry((1, 2, 3), monkeypatch, mass=1e-5)
    p = j.summary["pairs"][0]
    assert p["identifiable"] is False and p["diagnostics"]["reason_kind"] == "inertance"
    assert p["diagnostics"]["geometry"]["k_shift_in_std"] > 2
    assert any("A.theta22=B.theta31: not identifiable" in w for w in emitted)
    assert any("not identifiable" in w for w in j.summary["warnings"])


def test_held_back_joint_warnings_follow_the_rejudged_verdicts():
    """The identification's warnings held back for the geometric judgement: the per-pair
    "not identifiable" ones are replaced by those of the new verdicts, the others emitted."""
    import types
    import warnings

    from fbslab.errors import IllConditionedWarning

    old = "joint A.t=B.t: not identifiable: the kc model does not fit this joint"
    other = "forward fit: something else"
    est = types.SimpleNamespace(info=types.SimpleNamespace(warnings=[old, other]))
    j = pipeline.Joint({"warnings": [old, other]}, est, [], None, pending_warnings=[old, other])
    ok = types.SimpleNamespace(a="A.t", b="B.t", identifiable=True, reason=None)
    with pytest.warns(IllConditionedWarning) as rec:
        pipeline._flush_warnings(j, [ok])
    assert [str(w.message) for w in rec] == [other]
    assert j.summary["warnings"] == [other] == est.info.warnings and j.pending_warnings == []
    bad = types.SimpleNamespace(a="A.t", b="B.t", identifiable=False, reason="new reason")
    j.pending_warnings = [old]
    with pytest.warns(IllConditionedWarning, match="A.t=B.t: not identifiable: new reason"):
        pipeline._flush_warnings(j, [bad])
    # no re-judgement (no draws): everything held back is emitted as it was
    j.pending_warnings = [old]
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        pipeline._flush_warnings(j, None)
    assert [str(w.message) for w in rec] == [old]
