"""``fbslab couple``: results against the exact assembled model, and every bad input."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import coupling_tol, run_cli

from fbslab import FRF, Joint, LumpedModel, assemble
from fbslab.coupling import couple

FREQ = np.linspace(1.0, 120.0, 60)


def chain(prefix: str, n: int, seed: int, grounded: bool) -> LumpedModel:
    rng = np.random.default_rng(seed)
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for i in range(n - 1):
        e = np.zeros(n)
        e[i], e[i + 1] = 1.0, -1.0
        K += rng.uniform(1e4, 1e5) * np.outer(e, e)
        C += rng.uniform(1.0, 10.0) * np.outer(e, e)
    if grounded:
        K[0, 0] += 5e4
        C[0, 0] += 5.0
    return LumpedModel([f"{prefix}.{k}" for k in range(n)], np.diag(rng.uniform(0.3, 2, n)), K,
                       C, name=prefix)


@pytest.fixture
def models():
    return chain("A", 4, 1, True), chain("B", 3, 2, False), chain("C", 3, 3, False)


@pytest.fixture
def files(tmp_path, models):
    paths = []
    for m in models:
        p = tmp_path / f"{m.name}.h5"
        m.frf(FREQ).write(p)
        paths.append(str(p))
    return paths


def assert_exact(H: FRF, models, assembled, interfaces) -> None:
    """``H`` equals the assembled model's direct solve within round-off times the conditioning
    (tests/conftest.py ``coupling_tol``, line by line; relative to each line's largest value)."""
    Y = [m.frf(FREQ) for m in models]
    cond = couple(Y, interfaces, outputs=[Y[0].outputs[0]], inputs=[Y[0].inputs[0]],
                  return_info=True)[1].cond
    ref = assembled.frf(FREQ, H.outputs, H.inputs).data
    yc = np.abs(assembled.frf(FREQ).data).max(axis=(1, 2))
    err = np.abs(H.data - ref).reshape(FREQ.size, -1).max(axis=1)
    assert np.all(err <= coupling_tol(assembled, models, FREQ, cond) * yc)


def test_couple_three_files_rigid_and_joint(tmp_path, files, models, capsys):
    out = tmp_path / "ABC.h5"
    code, stdout, err = run_cli(["couple", *files, "--interface", "A.3=B.0",
                                 "--joint", "B.2=C.0:k=4e4,c=3.5,m=0.01",
                                 "--joint", "A.1=C.2:k=2e4", "-o", str(out)], capsys)
    assert code == 0, err
    assert err == ""
    assert "max condition number" in stdout
    H = FRF.read(out)
    labels = [lab for m in models for lab in m.labels]
    assert list(H.outputs) == labels and list(H.inputs) == labels
    joints = [Joint("B.2", "C.0", k=4e4, c=3.5, m=0.01), Joint("A.1", "C.2", k=2e4)]
    asm = assemble(list(models), rigid=[("A.3", "B.0")], joints=joints)
    assert_exact(H, models, asm, [("A.3", "B.0"), *joints])
    prov = H.provenance
    assert prov["command"] == "fbslab couple"
    assert prov["files"] == files
    assert prov["rigid"] == ["A.3=B.0"]
    assert prov["joints"][0] == {"a": "B.2", "b": "C.0", "k": 4e4, "c": 3.5, "m": 0.01}
    assert prov["max_condition"] >= 1.0 and FREQ[0] <= prov["worst_line_hz"] <= FREQ[-1]


def test_couple_subset(tmp_path, files, models, capsys):
    out = tmp_path / "sub.h5"
    code, _, err = run_cli(["couple", *files[:2], "--interface", "A.3=B.0", "--outputs",
                            "B.2,A.0", "--inputs", "A.1", "-o", str(out)], capsys)
    assert code == 0, err
    H = FRF.read(out)
    assert H.outputs == ("B.2", "A.0") and H.inputs == ("A.1",)
    assert_exact(H, models[:2], assemble(list(models[:2]), rigid=[("A.3", "B.0")]),
                 [("A.3", "B.0")])


def _bad(tmp_path, files, extra, capsys, match):
    out = tmp_path / "bad.h5"
    code, stdout, err = run_cli(["couple", *files, *extra, "-o", str(out)], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err
    assert match in lines[0], lines[0]
    assert not out.exists()
    assert not list(tmp_path.glob(".bad.h5*"))  # no temporary file left behind
    return lines[0]


@pytest.mark.parametrize("joint, match", [
    ("A.3=B.0:k=-1", "k=-1"),
    ("A.3=B.0:k=abc", "k='abc'"),
    ("A.3=B.0:c=3", "missing k"),
    ("A.3=B.0:k=1e5,q=2", "unknown key 'q'"),
    ("A.3=B.0:k=1e5,k=2", "k given twice"),
    ("A.3=B.0:k=nan", "k=nan"),
    ("A.3=B.0:k=1e5,c=-2", "c=-2"),
    ("A.3=B.0", "expected A=B:k=K"),
    ("A.3:k=1", "LABEL_A=LABEL_B"),
    ("A.3=B.0:k", "KEY=VALUE"),
])
def test_bad_joint_values(tmp_path, files, capsys, joint, match):
    _bad(tmp_path, files[:2], ["--joint", joint], capsys, match)


def test_missing_and_foreign_files(tmp_path, files, capsys):
    _bad(tmp_path, [files[0], str(tmp_path / "nope.h5")], ["--interface", "A.3=B.0"], capsys,
         "nope.h5")
    text = tmp_path / "text.h5"
    text.write_text("not hdf5")
    _bad(tmp_path, [files[0], str(text)], ["--interface", "A.3=B.0"], capsys, "text.h5")
    _bad(tmp_path, [files[0], files[0]], ["--interface", "A.3=A.0"], capsys, "given twice")


def test_bad_labels_and_axes(tmp_path, files, models, capsys):
    _bad(tmp_path, files[:2], ["--interface", "A.3=B.7"], capsys, "'B.7'")
    _bad(tmp_path, files[:2], ["--interface", "A.3=A.3"], capsys, "A.3=A.3")
    _bad(tmp_path, files[:2], ["--interface", "A.3=B.0", "--outputs", "A.0,Z.1"], capsys, "'Z.1'")
    _bad(tmp_path, files[:2], ["--interface", "A.3=B.0", "--inputs", "A.0,"], capsys, "--inputs")
    _bad(tmp_path, files[:2], [], capsys, "nothing to couple")
    other = tmp_path / "B_short.h5"
    models[1].frf(FREQ[:-3]).write(other)
    line = _bad(tmp_path, [files[0], str(other)], ["--interface", "A.3=B.0"], capsys,
                "frequency axes differ")
    assert files[0] in line and str(other) in line
    mob = tmp_path / "B_mob.h5"
    models[1].frf(FREQ, quantity="mobility").write(mob)
    _bad(tmp_path, [files[0], str(mob)], ["--interface", "A.3=B.0"], capsys, "to('receptance')")
    dup = tmp_path / "A_again.h5"
    models[0].frf(FREQ).write(dup)
    _bad(tmp_path, [files[0], str(dup)], ["--interface", "A.3=A.0"], capsys, "appears in both")


def test_failure_does_not_clobber_existing_output(tmp_path, files, capsys):
    out = tmp_path / "keep.h5"
    out.write_bytes(b"precious")
    code, _, _ = run_cli(["couple", *files[:2], "--joint", "A.3=B.0:k=-5", "-o", str(out)],
                         capsys)
    assert code == 2 and out.read_bytes() == b"precious"


def test_usage_error_is_one_line(capsys):
    code, _, err = run_cli(["couple", "A.h5"], capsys)  # -o missing
    assert code == 2 and err.strip().startswith("error:") and len(err.strip().splitlines()) == 1


def test_console_script(tmp_path, files, models):
    exe = Path(sys.executable).with_name("fbslab")
    if not exe.exists():
        pytest.skip("fbslab console script not installed next to the interpreter")
    out = tmp_path / "AB.h5"
    proc = subprocess.run([str(exe), "couple", *files[:2], "--joint", "A.3=B.0:k=3e4,c=2",
                           "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    joint = Joint("A.3", "B.0", k=3e4, c=2)
    assert_exact(FRF.read(out), models[:2], assemble(list(models[:2]), joints=[joint]), [joint])
    bad = subprocess.run([str(exe), "couple", *files[:2], "--joint", "A.3=B.0:k=oops",
                          "-o", str(tmp_path / "x.h5")], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [bad.stderr.strip()]
    assert bad.stderr.startswith("error:") and "oops" in bad.stderr
    assert not (tmp_path / "x.h5").exists()


def test_python_dash_m_fbslab(tmp_path, files):
    """``python -m fbslab`` is the console script: same verbs, same exit codes."""
    bad = subprocess.run([sys.executable, "-m", "fbslab", "couple", *files[:2], "--joint",
                          "A.3=B.0:k=-1", "-o", str(tmp_path / "x.h5")], capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error:"), bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.h5").exists()
    ok = subprocess.run([sys.executable, "-m", "fbslab", "--help"], capture_output=True,
                        text=True, timeout=120)
    assert ok.returncode == 0 and "couple" in ok.stdout


def test_streamed_file_equals_the_in_memory_coupling(tmp_path, files, models, capsys,
                                                      monkeypatch):
    """The verb streams the result to the file in chunks of lines (here 7 lines a chunk):
    the file holds what ``couple`` returns, line for line."""
    import fbslab.coupling._lmfbs as lmfbs

    monkeypatch.setattr(lmfbs, "STREAM_CHUNK_BYTES", 7 * 16 * 10 * 10)
    out = tmp_path / "ABC.h5"
    inter = ["--interface", "A.3=B.0", "--joint", "B.2=C.0:k=4e4,c=3.5", "--joint",
             "A.1=C.2:k=2e4"]
    code, _, err = run_cli(["couple", *files, *inter, "-o", str(out)], capsys)
    assert code == 0, err
    H = FRF.read(out)
    Y = [FRF.read(p) for p in files]
    ref = couple(Y, [("A.3", "B.0"), Joint("B.2", "C.0", k=4e4, c=3.5), Joint("A.1", "C.2", k=2e4)])
    assert H.outputs == ref.outputs and H.inputs == ref.inputs
    # the same arithmetic on each line, whatever the chunk (a few ulps of slack for BLAS
    # kernels that depend on the buffer's alignment)
    np.testing.assert_allclose(H.data, ref.data, rtol=0,
                               atol=8 * np.finfo(float).eps * np.abs(ref.data).max())


def test_result_too_big_for_memory_is_refused(tmp_path, files, capsys, monkeypatch):
    """Before computing: one ``error:`` line with the bytes needed and available, naming
    --outputs/--inputs; nothing written. FBSLAB_MEMORY overrides MemAvailable."""
    out = tmp_path / "big.h5"
    # inputs: 3 files of 60 lines x 3-4 DOFs squared (31.9 KiB, read: 46.9 KiB); the result is
    # 60 x 10 x 10 x 16 B = 93.8 KiB, streamed in one chunk here
    for budget, what, hint in (("2K", "reading 3 subsystem files", "smaller files"),
                               ("64K", "60 lines x 10 outputs x 10 inputs", "--outputs/--inputs")):
        monkeypatch.setenv("FBSLAB_MEMORY", budget)
        code, _, err = run_cli(["couple", *files, "--interface", "A.3=B.0", "-o", str(out)],
                               capsys)
        assert code == 2
        line = err.strip()
        assert line.startswith("error:") and len(line.splitlines()) == 1, err
        assert what in line and "needs" in line and f"{budget[:-1]} KiB available" in line, line
        assert hint in line, line
        assert not out.exists() and not list(tmp_path.glob(".big.h5*"))
    # with room enough, the same command succeeds
    monkeypatch.setenv("FBSLAB_MEMORY", "1G")
    code, _, err = run_cli(["couple", *files, "--interface", "A.3=B.0", "-o", str(out)],
                           capsys)
    assert code == 0, err


def test_streaming_failure_leaves_nothing(tmp_path, files, capsys, monkeypatch):
    """A failure in the middle of the stream: no file, no temporary, the old output intact."""
    import fbslab.coupling as fc
    import fbslab.coupling._lmfbs as lmfbs
    from fbslab.errors import SingularInterfaceError

    monkeypatch.setattr(lmfbs, "STREAM_CHUNK_BYTES", 5 * 16 * 7 * 7)
    calls = {"n": 0}
    real = fc._Solution.fill

    def failing(self, out, lines):
        calls["n"] += 1
        if calls["n"] == 3:
            raise SingularInterfaceError("coupling: injected failure at chunk 3")
        return real(self, out, lines)

    monkeypatch.setattr(fc._Solution, "fill", failing)
    out = tmp_path / "keep.h5"
    out.write_bytes(b"precious")
    code, _, err = run_cli(["couple", *files[:2], "--interface", "A.3=B.0", "-o", str(out)],
                           capsys)
    assert code == 2 and "injected failure" in err
    assert out.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A.h5", "B.h5", "C.h5", "keep.h5"]


@pytest.mark.parametrize("suffix", [".uff", ".csv"])
def test_output_in_a_foreign_format_is_written_by_its_writer(tmp_path, files, capsys, suffix):
    """``-o X.uff`` / ``-o X.csv``: coupled in memory and written by the universal-file / CSV
    writer (the streamed path writes HDF5 only); read back, the file holds the coupling
    (binary-exact for CSV, to the 12 printed digits of ASCII dataset 58)."""
    out = tmp_path / f"AB{suffix}"
    code, _, err = run_cli(["couple", *files[:2], "--interface", "A.3=B.0", "-o", str(out)], capsys)
    assert code == 0, err
    ref = couple([FRF.read(p) for p in files[:2]], [("A.3", "B.0")])
    H = FRF.read(out)
    assert H.outputs == ref.outputs and H.inputs == ref.inputs
    np.testing.assert_allclose(H.data, ref.data, rtol=5e-11 if suffix == ".uff" else 1e-15)
