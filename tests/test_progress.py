"""fbslab.progress: one line on a terminal, nothing otherwise."""

from __future__ import annotations

import io
import re

import pytest

from fbslab import progress as prog


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _not_quiet(monkeypatch):
    monkeypatch.delenv("FBSLAB_QUIET", raising=False)
    prog.set_quiet(False)
    yield
    prog.set_quiet(False)


def test_progress_draws_on_a_terminal():
    s = _Tty()
    with prog.progress("fit", total=4, stream=s, delay=0) as p:
        for k in range(4):
            p.update(note=f"order {k}")
    out = s.getvalue()
    assert out.startswith("\rfit: 0/4 (0 %)")
    assert "fit: 1/4 (25 %) order 0" in out
    assert re.search(r"\rfit: 4/4 \(100 %\) done, \d+\.\d s *\n$", out)  # last count drawn
    assert out.count("\n") == 1


def test_progress_silent_off_a_terminal_quiet_or_env(monkeypatch):
    s = io.StringIO()  # not a terminal
    with prog.progress("fit", total=2, stream=s) as p:
        p.update(2)
    assert s.getvalue() == "" and p.count == 2
    prog.set_quiet(True)
    t = _Tty()
    with prog.progress("fit", stream=t) as p:
        p.update()
    assert t.getvalue() == ""
    prog.set_quiet(False)
    monkeypatch.setenv("FBSLAB_QUIET", "1")
    with prog.progress("fit", stream=t) as p:
        p.update()
    assert t.getvalue() == ""


def test_progress_failure_ends_the_line_without_done():
    s = _Tty()
    with pytest.raises(RuntimeError):
        with prog.progress("mc", stream=s, delay=0) as p:
            p.update()
            raise RuntimeError("boom")
    assert s.getvalue().endswith("\n") and "done" not in s.getvalue()


def test_quiet_argument_is_applied_by_configure():
    import argparse

    parser = argparse.ArgumentParser()
    prog.add_quiet_argument(parser)
    prog.configure(parser.parse_args(["--quiet"]))
    assert prog.is_quiet()
    prog.configure(parser.parse_args([]))
    assert not prog.is_quiet()


def test_quick_blocks_draw_nothing_slow_ones_do(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(prog.time, "monotonic", lambda: clock[0])
    s = _Tty()
    with prog.progress("read", total=3, stream=s) as p:  # default delay 0.5 s
        p.update()
        clock[0] += 0.2
        p.update()
    assert s.getvalue() == ""
    with prog.progress("read", total=3, stream=s) as p:
        p.update()
        clock[0] += 0.6
        p.update(note="slow")
    assert "read: 2/3 (67 %) slow, 0.6 s" in s.getvalue()
    assert s.getvalue().rstrip(" ").endswith("done, 0.6 s\n")


# ---- the verbs: a line per streamed chunk on a terminal, nothing in a pipe

def _chain_files(tmp_path):
    """Two 3-mass chains A and B (120 lines), one file each."""
    import numpy as np

    from fbslab import LumpedModel

    paths = []
    for prefix, k0 in (("A.", 2e5), ("B.", 3e5)):
        K = k0 * np.array([[2.0, -1, 0], [-1, 2, -1], [0, -1, 1]])
        M = np.eye(3)
        model = LumpedModel([f"{prefix}{k}" for k in range(3)], M, K, 1e-4 * K)
        path = tmp_path / f"{prefix[0]}.h5"
        model.frf(np.arange(1.0, 121.0)).write(path)
        paths.append(str(path))
    return paths


def _couple(tmp_path, monkeypatch, stderr, *extra):
    import sys

    import fbslab.coupling._lmfbs as lmfbs
    from fbslab.cli import main

    files = _chain_files(tmp_path)
    monkeypatch.setattr(lmfbs, "STREAM_CHUNK_BYTES", 10 * 16 * 6 * 6)  # 10 lines a chunk
    clock = [0.0]

    def tick():  # each reading of the clock: one second later (every update draws)
        clock[0] += 1.0
        return clock[0]

    monkeypatch.setattr(prog.time, "monotonic", tick)
    monkeypatch.setattr(sys, "stderr", stderr)
    out = tmp_path / "AB.h5"
    code = main(["couple", *files, "--joint", "A.2=B.0:k=1e5,c=3", "-o", str(out), *extra])
    return code, out


def test_couple_draws_one_step_per_chunk_on_a_terminal(tmp_path, monkeypatch, capsys):
    err = _Tty()
    code, out = _couple(tmp_path, monkeypatch, err)
    assert code == 0 and out.exists()
    text = err.getvalue()
    assert "couple: reading: 2/2 (100 %) B.h5" in text
    for k in range(1, 13):  # 120 lines in 12 chunks of 10
        assert f"coupling: {k}/12 ({100 * k / 12:.0f} %) {10 * k}/120 lines written" in text
    assert re.search(r"coupling: 12/12 \(100 %\) done, \d+\.\d s *\n", text)
    assert "6 outputs x 6 inputs" in capsys.readouterr().out  # the result line is on stdout


def test_couple_is_silent_in_a_pipe_and_with_quiet(tmp_path, monkeypatch, capsys):
    pipe = io.StringIO()  # not a terminal
    code, _ = _couple(tmp_path, monkeypatch, pipe)
    assert code == 0 and pipe.getvalue() == ""
    err = _Tty()
    code, _ = _couple(tmp_path, monkeypatch, err, "--quiet")
    assert code == 0 and err.getvalue() == ""


def test_stage_progress_ticks_and_prints_messages_after_the_line(monkeypatch, capsys):
    import sys

    from fbslab.commands.fit import StageProgress

    err = _Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with StageProgress("fit", ["reading", "fitting"], interval=0.01) as sp:
        sp.progress.delay = 0.0
        sp.next()
        sp.later("warning: late", sys.stderr)
        sp.later("result line")
        import time

        time.sleep(0.3)  # the heartbeat redraws the elapsed time meanwhile
        sp.next()
    text = err.getvalue()
    assert text.count("fit: 1/2 (50 %) fitting") >= 2  # redrawn by the heartbeat
    assert re.search(r"fit: 2/2 \(100 %\) done, \d+\.\d s *\nwarning: late\n$", text)
    assert capsys.readouterr().out == "result line\n"


def test_modal_fit_reports_its_orders_and_refinement_in_the_open_line():
    """fbslab.progress.detail: the pLSCF orders and the pole refinement's iterations show in
    the innermost open progress line (here a forced-on line over a StringIO), and nothing is
    written when no line is open."""
    from fbslab.modal import fit
    from fbslab.models import spring_network
    from fbslab.progress import _ACTIVE, detail, progress
    from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

    detail("no line open: nothing happens")
    model = spring_network([1.0, 1.2, 0.9], [(0, 1, 4e5), (1, 2, 6e5)], ground=[(0, 3e5)],
                           rayleigh=(0.0, 2e-5))
    freq = frequency_grid(2.0, 400.0, 2.0)
    frf = measure(model, freq, model.labels, model.labels[:2], noise=RelativeRMSNoise(0.01),
                  seed=4)
    line = io.StringIO()
    with progress("fit", enabled=True, stream=line, delay=0.0) as bar:
        bar._MIN_INTERVAL = 0.0  # draw every update
        fit(frf)
    assert not _ACTIVE
    text = line.getvalue()
    assert "pLSCF order" in text and "pole refinement" in text, text[-300:]
