"""fbslab._util: chunking, memory estimates and the refusal of a job that will not fit."""

import numpy as np
import pytest

from fbslab import ValidationError
from fbslab._util import (
    available_memory,
    check_memory,
    chunk_lines,
    cond_from_sv,
    format_bytes,
    label_tuple,
    validate_freq,
)
from fbslab.frf import _labels, _validate_freq
from fbslab.models.lumped import chunk_lines as old_chunk_lines
from fbslab.models.lumped import pole_damping, pole_frequency_hz


def test_old_names_are_the_new_helpers():
    assert old_chunk_lines is chunk_lines
    assert pole_frequency_hz(np.array([-1 + 2j * np.pi])) == pytest.approx(np.hypot(1, 2 * np.pi)
                                                                          / (2 * np.pi))
    assert pole_damping(np.array([-3 + 4j]))[0] == pytest.approx(0.6)
    assert _labels(["a", "b"], "x") == label_tuple(["a", "b"], "x")
    np.testing.assert_array_equal(_validate_freq([1.0, 2.0]), validate_freq([1.0, 2.0]))


def test_chunk_lines_cover_every_line_within_budget():
    sl = chunk_lines(10, 100, 350)
    assert [(s.start, s.stop) for s in sl] == [(0, 3), (3, 6), (6, 9), (9, 10)]
    assert chunk_lines(3, 10**9, 1) == [slice(0, 1), slice(1, 2), slice(2, 3)]


def test_cond_from_sv():
    np.testing.assert_array_equal(cond_from_sv(np.array([[4.0, 2.0], [1.0, 0.0]])), [2.0, np.inf])


def test_available_memory_reads_meminfo_and_the_override(tmp_path, monkeypatch):
    monkeypatch.delenv("FBSLAB_MEMORY", raising=False)
    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24683536 kB\nMemAvailable:    1048576 kB\n")
    assert available_memory(info) == 2**30
    assert available_memory(tmp_path / "none") is None
    for text, value in (("8G", 8 * 2**30), ("512M", 512 * 2**20), ("1.5KiB", 1536), ("100", 100)):
        monkeypatch.setenv("FBSLAB_MEMORY", text)
        assert available_memory(info) == value
    monkeypatch.setenv("FBSLAB_MEMORY", "lots")
    with pytest.raises(ValidationError, match="FBSLAB_MEMORY='lots'"):
        available_memory(info)


def test_check_memory_message():
    check_memory(10, "x", available=100)
    check_memory(10**12, "x", available=0)  # 0: no check
    with pytest.raises(ValidationError) as exc:
        check_memory(9.54 * 2**30, "the coupled FRF", "use --outputs/--inputs",
                     available=6 * 2**30)
    msg = str(exc.value)
    assert msg.startswith("the coupled FRF needs 9.54 GiB of memory, 6 GiB available")
    assert msg.endswith("; use --outputs/--inputs")
    assert format_bytes(512) == "512 B" and format_bytes(3 * 2**20) == "3 MiB"
