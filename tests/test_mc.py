"""fbslab mc: reproducible runs whatever the workers (1, 2 local processes, a real Dask
LocalCluster), statistics against exact references, failures and interrupts, bad input."""

import json
import math
import time

import h5py
import numpy as np
import pandas as pd
import pytest

from fbslab import FRF, mc
from fbslab.cli import main

# A reduced configuration that keeps a run to a few seconds: 100-1200 Hz at 4 Hz (276 lines);
# the default scatter and noise seeds, the kramer coupling.
SMALL = "[grid]\nfmax = 1200.0\ndf = 4.0\n"
RUNS = 3


def one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    return err[0]


# --------------------------------------------------------------------------- fast: config, seeds, stats
def test_run_seeds_are_numpy_spawned_children():
    """Run i's stream is SeedSequence(base).spawn(n)[i] (numpy's spawning rule), for any n."""
    for base, i in ((0, 0), (7, 3), (123, 11)):
        ref = np.random.SeedSequence(base).spawn(i + 5)[i].spawn(2)
        seeds, rng = mc.run_seeds(base, i)
        assert list(seeds.values()) == [int(s) for s in ref[0].generate_state(3, dtype=np.uint32)]
        assert rng.random() == np.random.default_rng(ref[1]).random()
    assert mc.run_seeds(0, 1)[0] != mc.run_seeds(0, 2)[0]


def test_parameter_draws_follow_the_table():
    mcc = mc.load_mc_config({"mc": {"scatter": {
        "stiffness.bearing": {"distribution": "uniform", "spread": 0.1},
        "coupling.kramer.k_theta": {"distribution": "normal", "spread": 0.2}}}})
    draws = np.array([[d["stiffness.bearing"] / 1e8, d["coupling.kramer.k_theta"] / 5e4]
                      for d in (mc.run_config(mcc, i)[2] for i in range(400))])
    assert np.all(np.abs(draws[:, 0] - 1) <= 0.1)
    # 400 draws: the sample std of a normal is within 4 standard errors (sigma / sqrt(2 n))
    assert abs(draws[:, 1].std(ddof=1) - 0.2) < 4 * 0.2 / math.sqrt(800)
    cfg, seeds, draw = mc.run_config(mcc, 5)
    assert cfg["parameters"]["coupling"]["kramer"]["k_theta"] == draw["coupling.kramer.k_theta"]
    assert cfg["seeds"] == seeds and mc.run_config(mcc, 5)[2] == draw  # reproducible
    fixed = mc.load_mc_config({"seeds": {"AB": 9}, "mc": {"vary_seeds": ["A"], "scatter": {}}})
    cfg0, cfg1 = mc.run_config(fixed, 0)[0], mc.run_config(fixed, 1)[0]
    assert cfg0["seeds"]["AB"] == cfg1["seeds"]["AB"] == 9 and cfg0["seeds"]["B"] == 2
    assert cfg0["seeds"]["A"] != cfg1["seeds"]["A"] and cfg0["parameters"] == {}


def _fake_result(i, k, k_std, freq_err):
    row = {f: 0.0 for f in mc.FIGURES}
    row["natural_frequency_error_max_pct"] = abs(freq_err)
    tag = "joint[a=b]"
    row.update({f"{tag}.k": k, f"{tag}.k_std": k_std, f"{tag}.k_true": 100.0,
                f"{tag}.k_error_pct": k - 100.0, f"{tag}.c": 1.0, f"{tag}.c_std": 0.1,
                f"{tag}.c_true": 1.0, f"{tag}.c_error_pct": 0.0})
    return {"run": i, "seeds": {}, "parameters": {}, "time_s": 1.0, "row": row,
            "frequencies": {"kramer": {"truth_hz": [300.0], "coupled_hz": [300.0],
                                       "difference_pct": [freq_err]}}, "frf": {}}


def test_aggregate_against_exact_counts():
    """Coverage and statistics of hand-made runs whose answers are known exactly."""
    mcc = mc.load_mc_config({"mc": {"scatter": {}}})
    # |k - 100| / k_std = 0.5, 1.5, 2.5, 0.0 -> within 1 std: 2 of 4, within 2 std: 3 of 4
    ks = [(101.0, 2.0), (97.0, 2.0), (105.0, 2.0), (100.0, 1.0)]
    results = {i: _fake_result(i, k, s, e) for i, ((k, s), e) in enumerate(zip(ks, [1, -2, 3, 4]))}
    results[4] = {"run": 4, "error": "ConfigError: boom", "time_s": 0.1}
    res = mc.McResult(mcc, 5, results, "test")
    s = mc.aggregate(res)
    assert (s["runs"], s["completed"], s["failures"]) == (5, 4, 1)
    assert s["failed_runs"] == [{"run": 4, "error": "ConfigError: boom"}]
    k = s["joint"]["pairs"][0]["k"]
    assert k["coverage_1std"] == 0.5 and k["coverage_2std"] == 0.75
    assert s["joint"]["pairs"][0]["c"]["coverage_1std"] == 1.0
    f = s["figures"]["natural_frequency_error_max_pct"]
    assert f["mean"] == 2.5 and f["max"] == 4.0 and f["p50"] == 2.5
    assert f["std"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1), rel=1e-15)
    assert f["p5"] == pytest.approx(1.15, rel=1e-14)  # linear interpolation: 1 + 0.05 * 3
    mode = s["coupled_frequencies"]["kramer"][0]
    assert mode["abs_difference_max_pct"] == 4.0 and mode["difference_pct"]["mean"] == 1.5


def test_aggregate_coverage_of_the_total_and_of_the_noise_part():
    """A virtual-point run's k_std is the total of a noise and a geometric part: the coverage
    is of the total, the noise part's coverage and the identifiable share are reported too."""
    mcc = mc.load_mc_config({"mc": {"scatter": {}}})
    tag = "joint[a=b]"
    # |k - 100| = 1, 3, 5 with noise std 1 and geometry std 2 (total sqrt(5) = 2.236):
    # total z = 0.45, 1.34, 2.24 -> 2 of 3 within 2 std; noise z = 1, 3, 5 -> 1 of 3
    results = {}
    for i, (k, ident) in enumerate([(101.0, True), (97.0, True), (105.0, False)]):
        r = _fake_result(i, k, math.sqrt(5.0), 1.0)
        r["row"].update({f"{tag}.k_std_noise": 1.0, f"{tag}.k_std_geometry": 2.0,
                         f"{tag}.k_std_mounts": 0.5 + i, f"{tag}.identifiable": ident})
        results[i] = r
    s = mc.aggregate(mc.McResult(mcc, 3, results, "test"))
    pair = s["joint"]["pairs"][0]
    assert pair["k"]["coverage_2std"] == pytest.approx(2 / 3, rel=1e-15)
    assert pair["k"]["coverage_2std_noise_only"] == pytest.approx(1 / 3, rel=1e-15)
    assert pair["k"]["runs_with_geometry"] == 3 and pair["c"]["runs_with_geometry"] == 0
    assert pair["k"]["std_geometry_pct"]["p50"] == pytest.approx(2.0, rel=1e-15)
    assert pair["k"]["std_mounts_pct"]["p50"] == pytest.approx(1.5, rel=1e-15)  # of 0.5, 1.5, 2.5
    assert pair["c"]["std_mounts_pct"]["n"] == 0
    assert pair["identifiable_share"] == pytest.approx(2 / 3, rel=1e-15)
    report = mc._report(mc.McResult(mcc, 3, results, "test"), s, {"histograms": "h.png"})
    assert "noise part" in report and "67 %" in report


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("args, toml, match", [
    (["--runs", "0"], None, "--runs"),
    (["--runs", "two"], None, "--runs"),
    (["--runs", "2", "--workers", "0"], None, "--workers"),
    (["--runs", "2"], "[mc.scatter]\n'stiffness.nosuch' = {distribution = 'normal', spread = 0.1}\n",
     "stiffness.nosuch"),
    (["--runs", "2"], "[mc]\nspread = 3\n", "spread"),
    (["--runs", "2"], "[mc.scatter]\n'mass.pinion' = {distribution = 'cauchy', spread = 0.1}\n",
     "cauchy"),
    (["--runs", "2"], "[mc]\ninputs = ['B.y3']\n", "B.y3"),
])
def test_bad_input_is_one_error_line_and_nothing_written(tmp_path, capsys, args, toml, match):
    out = tmp_path / "out"
    cmd = ["mc", *args, "--out", str(out), "--quiet"]
    if toml is not None:
        (tmp_path / "mc.toml").write_text(toml)
        cmd += ["--config", str(tmp_path / "mc.toml")]
    assert main(cmd) == 2
    assert match in one_error_line(capsys)
    assert not out.exists()


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:9", "nonsense"])
def test_bad_scheduler_address_fails_fast(tmp_path, capsys, address):
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert main(["mc", "--runs", "2", "--scheduler", address, "--out", str(out), "--quiet"]) == 2
    assert time.monotonic() - t0 < 10.0
    assert address in one_error_line(capsys)
    assert not out.exists()


# --------------------------------------------------------------------------- real runs
def _read(out):
    summary = json.loads((out / "mc_summary.json").read_text())
    # not numbers of the runs: the time, and the count of warnings (not counted in the threads
    # of a Dask worker, where catching them is not thread-safe)
    runs = pd.read_csv(out / "mc_runs.csv").drop(columns=["time_s", "warnings"])
    with h5py.File(out / "bands_kramer.h5", "r") as fh:
        bands = {k: fh["bands"][k][()] for k in ("percentiles", "predicted", "truth")}
    return summary, runs, bands


@pytest.mark.slow
def test_same_numbers_with_1_and_2_workers_and_a_dask_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    base = ["mc", "--config", str(cfg), "--runs", str(RUNS), "--quiet"]
    assert main([*base, "--workers", "1", "--out", str(tmp_path / "w1")]) == 0
    assert main([*base, "--workers", "2", "--out", str(tmp_path / "w2")]) == 0
    # a real scheduler on TCP (the tasks and results are serialised as for a remote cluster),
    # its two workers as threads of this process to stay light
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://")
        assert main([*base, "--scheduler", address, "--out", str(tmp_path / "dask")]) == 0
    capsys.readouterr()
    s1, r1, b1 = _read(tmp_path / "w1")
    for other in ("w2", "dask"):
        s, r, b = _read(tmp_path / other)
        pd.testing.assert_frame_equal(r, r1, check_exact=True)
        for key in ("figures", "joint", "coupled_frequencies", "parameters"):
            assert s[key] == s1[key], (other, key)
        for key in b1:
            np.testing.assert_array_equal(b[key], b1[key])
    assert s1["scheduler"] == "local (1 process)" and s["scheduler"] == address

    # the content: every run finished, distinct seeds, sane statistics and bands
    assert (s1["runs"], s1["completed"], s1["failures"], s1["partial"]) == (RUNS, RUNS, 0, False)
    assert r1["seed_A"].nunique() == RUNS and (r1["status"] == "ok").all()
    f = s1["figures"]["natural_frequency_error_max_pct"]
    assert f["p5"] <= f["p50"] <= f["p95"] <= f["max"] and f["n"] == RUNS
    pair = s1["joint"]["pairs"][0]
    assert (pair["a"], pair["b"]) == ("A.theta22", "B.theta31")
    assert 0 <= pair["k"]["coverage_1std"] <= pair["k"]["coverage_2std"] <= 1
    assert np.all(np.diff(b1["predicted"], axis=0) >= 0) and b1["predicted"].shape[0] == 3
    nominal = FRF.read(tmp_path / "w1" / "bands_kramer.h5")  # a valid fbslab.frf file
    assert nominal.outputs == ("A.y2", "A.theta22", "B.y4") and nominal.inputs == ("A.x1", "A.theta11")
    assert b1["predicted"].shape[1:] == nominal.data.shape
    report = (tmp_path / "w1" / "mc_report.md").read_text()
    for fig in ("figures/mc_bands_kramer.png", "figures/mc_histograms.png"):
        assert fig in report and (tmp_path / "w1" / fig).stat().st_size > 10_000


@pytest.mark.slow
def test_failed_run_recorded_and_interrupt_leaves_a_partial_result(tmp_path):
    """k_theta scattered normally by 80 %: run 0 of base seed 0 draws a negative stiffness
    (z = -1.65) and fails at once; an interrupt right after it keeps what finished (the run in
    flight and the one queued for the single worker), cancels the rest."""
    mcc = mc.load_mc_config({"grid": {"fmax": 1200.0, "df": 4.0}, "mc": {"scatter": {
        "coupling.kramer.k_theta": {"distribution": "normal", "spread": 0.8}}}})
    assert mc.run_config(mcc, 0)[2]["coupling.kramer.k_theta"] < 0

    def stop(result, done, failed):
        if failed:
            raise KeyboardInterrupt

    res = mc.run_mc(mcc, 8, workers=1, on_result=stop)
    assert res.interrupted and res.partial and 1 <= len(res.results) < 8
    assert "k_theta" in res.results[0]["error"]
    out = tmp_path / "out"
    summary = mc.write_outputs(res, out)
    on_disk = json.loads((out / "mc_summary.json").read_text())
    assert on_disk["partial"] is True and on_disk["interrupted"] is True
    assert on_disk["failures"] == 1 == summary["failures"] and on_disk["runs"] == 8
    assert on_disk["completed"] == len(res.results) - 1
    rows = pd.read_csv(out / "mc_runs.csv")
    assert list(rows["run"]) == sorted(res.results) and rows["status"][0] == "failed"
    assert "k_theta" in rows["error"][0]
