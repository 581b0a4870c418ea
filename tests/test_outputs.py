"""All-or-nothing outputs (fbslab._outputs): published together, or the folders left as they were."""

import os

import pytest

from fbslab._outputs import staged_outputs
from fbslab.errors import ValidationError


def tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_files_appear_together_on_success(tmp_path):
    out = tmp_path / "out"
    with staged_outputs() as o:
        o.path(out / "a.txt").write_text("a")
        o.path(out / "figures" / "b.png").write_text("b")
        assert not out.exists()  # nothing visible before the end
    assert (out / "a.txt").read_text() == "a" and (out / "figures" / "b.png").read_text() == "b"
    assert tree(tmp_path) == ["out", "out/a.txt", "out/figures", "out/figures/b.png"]


def test_failure_inside_leaves_nothing(tmp_path):
    (tmp_path / "keep.txt").write_text("old")
    before = tree(tmp_path)
    with pytest.raises(RuntimeError), staged_outputs() as o:
        o.path(tmp_path / "keep.txt").write_text("new")
        raise RuntimeError("boom")
    assert tree(tmp_path) == before and (tmp_path / "keep.txt").read_text() == "old"


def test_obstacle_refused_with_nothing_written(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "figures").write_text("a file where a folder must go")
    before = tree(tmp_path)
    with pytest.raises(ValidationError, match="figures"), staged_outputs() as o:
        o.path(out / "a.h5").write_text("a")
        o.path(out / "figures" / "x.png").write_text("x")
    assert tree(tmp_path) == before


def test_rollback_when_a_move_fails(tmp_path, monkeypatch):
    (tmp_path / "a.txt").write_text("old a")
    real = os.replace
    calls = {"n": 0}

    def flaky(src, dst):
        if str(dst).endswith("b.txt"):
            raise OSError("disk full")
        calls["n"] += 1
        return real(src, dst)

    with pytest.raises(OSError), staged_outputs() as o:
        o.path(tmp_path / "a.txt").write_text("new a")
        o.path(tmp_path / "sub" / "b.txt").write_text("b")
        monkeypatch.setattr(os, "replace", flaky)
    monkeypatch.undo()
    assert (tmp_path / "a.txt").read_text() == "old a"
    assert tree(tmp_path) == ["a.txt"] and calls["n"] > 0


def test_same_target_twice_refused(tmp_path):
    with pytest.raises(ValidationError, match="twice"), staged_outputs() as o:
        o.path(tmp_path / "a")
        o.path(tmp_path / "a")
