"""``fbslab identify-joint`` through ``fbslab.cli.main``: results, JOINT.json, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import cli_fail as run_fail

from fbslab import FRF, virtual
from fbslab.cli import main
from fbslab.models import reducer

FREQ = np.arange(8.0, 4000.0 + 1, 8.0)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Kramer coupling: A.h5, B.h5 (interface driving points) and AB.h5, 1 % noise."""
    d = tmp_path_factory.mktemp("joint")
    p = reducer.load_parameters()
    A, B = reducer.subsystems(p, "kramer")
    F = reducer.full_model(p, "kramer")
    noise = virtual.RelativeRMSNoise(0.01)
    a, b = ["A.theta22"], ["B.theta31"]
    virtual.measure(A, FREQ, a, a, noise, seed=1, quantity="accelerance").write(d / "A.h5")
    virtual.measure(B, FREQ, b, b, noise, seed=1, quantity="accelerance").write(d / "B.h5")
    virtual.measure(F, FREQ, a + b, a + b, noise, seed=1,
                    quantity="accelerance").write(d / "AB.h5")
    return d


def args(d, *extra, out="JOINT.json"):
    return ["identify-joint", "--coupled", str(d / "AB.h5"), "--sub", str(d / "A.h5"),
            "--sub", str(d / "B.h5"), "--interface", "A.theta22=B.theta31",
            "-o", str(d / out), *extra]


def test_identify_joint_writes_joint_json(files, capsys):
    assert main(args(files)) == 0
    out = capsys.readouterr().out
    assert "A.theta22=B.theta31" in out
    doc = json.loads((files / "JOINT.json").read_text())
    (pair,) = doc["pairs"]
    assert (pair["a"], pair["b"]) == ("A.theta22", "B.theta31")
    assert pair["k"] == pytest.approx(5e4, rel=0.05)
    assert pair["c"] == pytest.approx(0.25, rel=0.3)
    assert abs(pair["k"] - 5e4) < 4 * pair["k_std"]
    assert pair["k_std"] > 0 and pair["c_std"] > 0
    assert doc["method"] == "forward" and doc["model"] == "kc"
    lo, hi = doc["band_hz"]
    assert FREQ[0] <= lo < hi <= FREQ[-1]
    assert doc["noise"][str(files / "AB.h5")]["source"] == "provenance"
    assert doc["files"]["subsystems"] == [str(files / "A.h5"), str(files / "B.h5")]
    assert set(doc["condition"]) >= {"max", "median", "worst_line_hz"}
    # the verdicts (issue 10): identifiable with no reason, diagnostics, adequacy tests
    assert pair["identifiable"] is True and pair["reason"] is None
    assert pair["diagnostics"]["deviance_rigid"] > 3.84
    assert pair["diagnostics"]["deviance_released"] > 3.84
    ad = doc["adequacy"]
    assert ad["model_used"] == "kc" and ad["noise_source"] == "provenance"
    assert ad["adequate"] is True and 0 <= ad["chi2_p"] <= 1


def test_method_band_and_model_options(files, capsys):
    assert main(args(files, "--method", "in-situ", "--band", "100:3000", out="j2.json")) == 0
    doc = json.loads((files / "j2.json").read_text())
    assert doc["method"] == "in-situ"
    assert 100 <= doc["band_hz"][0] and doc["band_hz"][1] <= 3000
    assert main(args(files, "--method", "decoupling", "--model", "hysteretic",
                     out="j3.json")) == 0
    doc = json.loads((files / "j3.json").read_text())
    assert "eta" in doc["pairs"][0] and "c" not in doc["pairs"][0]
    capsys.readouterr()


def test_bootstrap_option(files, capsys):
    assert main(args(files, "--bootstrap", "8", "--seed", "3", out="jb.json")) == 0
    doc = json.loads((files / "jb.json").read_text())
    assert doc["errors"] == "bootstrap" and doc["bootstrap"]["n"] == 8
    assert doc["pairs"][0]["k_std"] == pytest.approx(doc["bootstrap"]["pairs"][0]["k_std"])
    capsys.readouterr()


def test_missing_file(files, capsys, tmp_path):
    argv = ["identify-joint", "--coupled", str(tmp_path / "nope.h5"), "--sub",
            str(files / "A.h5"), "--sub", str(files / "B.h5"), "--interface",
            "A.theta22=B.theta31", "-o", str(tmp_path / "J.json")]
    msg = run_fail(argv, capsys)
    assert "nope.h5" in msg
    assert not (tmp_path / "J.json").exists()


def test_unknown_label(files, capsys, tmp_path):
    argv = args(files, out="bad.json")
    argv[argv.index("A.theta22=B.theta31")] = "A.theta22=B.theta99"
    msg = run_fail(argv, capsys)
    assert "B.theta99" in msg
    assert not (files / "bad.json").exists()


def test_label_missing_in_coupled_file(files, capsys, tmp_path):
    AB = FRF.read(files / "AB.h5")
    AB.select(["A.theta22"], ["A.theta22"]).write(tmp_path / "AB1.h5")
    argv = args(files, out="bad.json")
    argv[argv.index(str(files / "AB.h5"))] = str(tmp_path / "AB1.h5")
    msg = run_fail(argv, capsys)
    assert "B.theta31" in msg and "AB1.h5" in msg
    assert not (files / "bad.json").exists()


def test_mismatched_frequency_axes(files, capsys, tmp_path):
    FRF.read(files / "B.h5").select(band=(8.0, 2000.0)).write(tmp_path / "B2.h5")
    argv = args(files, out="bad.json")
    argv[argv.index(str(files / "B.h5"))] = str(tmp_path / "B2.h5")
    msg = run_fail(argv, capsys)
    assert "frequency axes differ" in msg and "B2.h5" in msg


@pytest.mark.parametrize("band", ["0:9000", "5000:6000", "300:200", "a:b"])
def test_bad_band(files, capsys, band):
    msg = run_fail(args(files, "--band", band, out="bad.json"), capsys)
    assert "band" in msg
    assert not (files / "bad.json").exists()


def test_bad_options(files, capsys, tmp_path):
    run_fail(args(files, "--noise", "loud", out="bad.json"), capsys)
    run_fail(args(files, "--method", "magic", out="bad.json"), capsys)
    run_fail(args(files, "--internal", "A.x1", out="bad.json"), capsys)
    run_fail(args(files, "--method", "in-situ", "--bootstrap", "5", out="bad.json"), capsys)
    msg = run_fail(["identify-joint", "--coupled", str(files / "AB.h5"), "--sub",
                    str(files / "A.h5"), "--sub", str(files / "B.h5"), "--interface",
                    "A.theta22", "-o", str(tmp_path / "J.json")], capsys)
    assert "A.theta22" in msg
    msg = run_fail(args(files, out="no/such/dir/J.json"), capsys)
    assert "does not exist" in msg
    assert not (files / "bad.json").exists()


def test_failure_leaves_existing_output_untouched(files, capsys):
    target = files / "keep.json"
    target.write_text("previous\n")
    run_fail(args(files, "--band", "5000:6000", out="keep.json"), capsys)
    assert target.read_text() == "previous\n"


def test_model_auto_keeps_kc_without_inertance(files, capsys):
    assert main(args(files, "--model", "auto", out="ja.json")) == 0
    doc = json.loads((files / "ja.json").read_text())
    assert doc["model"] == "kc" and doc["adequacy"]["model_requested"] == "auto"
    assert doc["adequacy"]["inertance_p"] > 1e-3
    run_fail(args(files, "--model", "auto", "--method", "in-situ", out="bad.json"), capsys)
    assert not (files / "bad.json").exists()


def test_not_identifiable_pair_is_named(tmp_path, capsys):
    """A 1 N/m joint between 1e4-1e5 N/m networks: JOINT.json says identifiable false with
    the reason, a warning names the pair, the other pair is unaffected."""
    from fbslab import Joint, assemble
    from fbslab.models import random_network

    rng = np.random.default_rng(3)
    A = random_network(4, seed=rng, prefix="A.")
    B = random_network(4, seed=rng, prefix="B.")
    J = [Joint("A.1", "B.2", k=1.0, c=1.0), Joint("A.3", "B.0", k=4e4, c=2.0)]
    AB = assemble([A, B], joints=J)
    f = np.arange(1.0, 200.0 + 1e-9, 2.0)
    nz = virtual.RelativeRMSNoise(0.01)
    a, b = ["A.1", "A.3"], ["B.2", "B.0"]
    virtual.measure(AB, f, a + b, a + b, nz, seed=0).write(tmp_path / "AB.h5")
    virtual.measure(A, f, a, a, nz, seed=1).write(tmp_path / "A.h5")
    virtual.measure(B, f, b, b, nz, seed=2).write(tmp_path / "B.h5")
    argv = ["identify-joint", "--coupled", str(tmp_path / "AB.h5"), "--sub",
            str(tmp_path / "A.h5"), "--sub", str(tmp_path / "B.h5"), "--interface", "A.1=B.2",
            "--interface", "A.3=B.0", "-o", str(tmp_path / "J.json")]
    assert main(argv) == 0
    cap = capsys.readouterr()
    assert "warning: joint A.1=B.2: not identifiable" in cap.err
    assert "A.3=B.0: not identifiable" not in cap.err
    assert "not identifiable" in cap.out
    doc = json.loads((tmp_path / "J.json").read_text())
    p0, p1 = doc["pairs"]
    assert p0["identifiable"] is False and "released" in p0["reason"]
    assert p1["identifiable"] is True and p1["reason"] is None
    assert {"k", "c", "k_std", "c_std"} <= set(p0)


def test_big_files_are_refused_before_reading(tmp_path, capsys, monkeypatch):
    """FBSLAB_MEMORY=1M: three files of 40000 lines (1.28 MB of /H each) need more than 1 MiB
    (the working factor times their /H sizes, from the headers): one error line naming the
    bytes and the way out (--band), exit 2, nothing read and nothing written."""
    from fbslab.commands.fit import READ_FACTOR
    from fbslab.commands.identify_joint import IDENTIFY_WORKING_FACTOR, identify_memory_bytes

    f = np.arange(1, 40_001) * 0.1
    names = {"AB": (["A.1", "B.1"], ["A.1"]), "A": (["A.1", "A.2"], ["A.1"]),
             "B": (["B.1", "B.2"], ["B.1"])}
    for name, (o, i) in names.items():
        FRF(f, np.full((f.size, 2, 1), 1e-6 + 0j), o, i).write(tmp_path / f"{name}.h5")
    files = [str(tmp_path / f"{n}.h5") for n in names]
    h = 3 * 40_000 * 2 * 16
    assert identify_memory_bytes(files) == (READ_FACTOR + IDENTIFY_WORKING_FACTOR) * h
    # lines 0.1 ... 4000 Hz: 10 % of them in 0:400 Hz
    assert identify_memory_bytes(files, (0.0, 400.0)) == pytest.approx(
        (READ_FACTOR + 0.1 * IDENTIFY_WORKING_FACTOR) * h, rel=1e-12)
    monkeypatch.setenv("FBSLAB_MEMORY", "1M")

    def no_read(*a, **k):
        raise AssertionError("a file was read before the memory check")

    monkeypatch.setattr(FRF, "read", no_read)
    err = run_fail(["identify-joint", "--coupled", files[0], "--sub", files[1], "--sub",
                    files[2], "--interface", "A.1=B.1", "-o", str(tmp_path / "J.json")], capsys)
    assert "identifying the joint from 3 files (3.66 MiB of FRFs) needs" in err
    assert "1 MiB available" in err and "--band" in err
    assert not (tmp_path / "J.json").exists()


def test_progress_silent_in_a_pipe(files, capsys):
    """capsys is not a terminal: stderr stays empty (no progress line), stdout has the result."""
    assert main(args(files, out="pipe.json")) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "A.theta22=B.theta31" in cap.out
