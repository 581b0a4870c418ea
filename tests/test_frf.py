"""FRF container and the fbslab.frf HDF5 format: round trip, conversion, every bad file."""

import h5py
import numpy as np
import pytest
from conftest import roundoff_tol

from fbslab import FRF, FRFFileError, LabelError, ValidationError


@pytest.fixture
def frf():
    rng = np.random.default_rng(1)
    f = np.linspace(1.0, 100.0, 37)
    H = rng.normal(size=(37, 3, 2)) + 1j * rng.normal(size=(37, 3, 2))
    return FRF(f, H, ["A.x1", "A.theta22", "B.y3"], ["A.x1", "B.y3"],
               provenance={"noise": {"level": 0.01}, "seed": 7})


def test_round_trip_identical(tmp_path, frf):
    path = tmp_path / "a.h5"
    frf.write(path)
    back = FRF.read(path)
    assert np.array_equal(back.freq, frf.freq)
    assert np.array_equal(back.data, frf.data)
    assert back.data.dtype == np.complex128
    assert back.outputs == frf.outputs and back.inputs == frf.inputs
    assert back.quantity == "receptance"
    assert back.provenance == frf.provenance


def test_file_layout_is_the_contract(tmp_path, frf):
    path = tmp_path / "a.h5"
    frf.write(path)
    with h5py.File(path) as fh:
        assert fh.attrs["format"] == "fbslab.frf"
        assert int(fh.attrs["version"]) == 1
        assert fh.attrs["quantity"] == "receptance"
        assert fh["freq"].dtype == np.float64 and fh["freq"].shape == (37,)
        assert fh["H"].dtype == np.complex128 and fh["H"].shape == (37, 3, 2)
        assert list(fh["outputs"].asstr()[()]) == list(frf.outputs)
        assert list(fh["inputs"].asstr()[()]) == list(frf.inputs)


def test_reader_ignores_unknown_groups_and_accepts_fixed_strings(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as fh:
        fh.attrs.update(format="fbslab.frf", version=1, quantity="mobility")
        fh["freq"] = np.array([1.0, 2.0])
        fh["H"] = np.ones((2, 1, 1), complex)
        fh["outputs"] = np.array([b"p"], dtype="S1")
        fh["inputs"] = np.array([b"q"], dtype="S1")
        fh.create_group("dofs").attrs["whatever"] = 3
    frf = FRF.read(path)
    assert frf.outputs == ("p",) and frf.quantity == "mobility"


def test_arrays_are_read_only(frf):
    with pytest.raises(ValueError):
        frf.data[0, 0, 0] = 0
    with pytest.raises(ValueError):
        frf.freq[0] = 0


def test_conversion_exact_and_reversible(frf):
    w = 2 * np.pi * frf.freq
    mob = frf.to("mobility")
    acc = frf.to("accelerance")
    # products by (i w)^p: one or two roundings each way (condition 1), tests/conftest.py
    np.testing.assert_allclose(mob.data, 1j * w[:, None, None] * frf.data, rtol=roundoff_tol(1, 2))
    np.testing.assert_allclose(acc.data, -(w**2)[:, None, None] * frf.data, rtol=roundoff_tol(1, 2))
    np.testing.assert_allclose(acc.to("receptance").data, frf.data, rtol=roundoff_tol(1, 4))
    assert mob.to("accelerance").quantity == "accelerance"


def test_conversion_refuses_zero_hz_division():
    frf = FRF([0.0, 1.0], np.ones((2, 1, 1)), ["a"], ["a"], quantity="accelerance")
    with pytest.raises(ValidationError, match="0 Hz"):
        frf.to("receptance")


def test_selection_by_label(frf):
    sub = frf.select(["B.y3", "A.x1"], ["B.y3"], band=(10, 50))
    assert sub.outputs == ("B.y3", "A.x1")
    assert np.all((sub.freq >= 10) & (sub.freq <= 50))
    keep = (frf.freq >= 10) & (frf.freq <= 50)
    np.testing.assert_array_equal(sub.data[:, 1, 0], frf.data[keep, 0, 1])
    with pytest.raises(LabelError, match="A.nope"):
        frf.select(["A.nope"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(freq=[1.0, np.nan, 3.0]), "non-finite"),
        (dict(freq=[1.0, 1.0, 3.0]), "strictly increasing"),
        (dict(freq=[3.0, 2.0, 1.0]), "strictly increasing"),
        (dict(freq=[-1.0, 2.0, 3.0]), "negative"),
        (dict(data=np.ones((3, 2, 1))), "shape"),
        (dict(data=np.full((3, 1, 1), np.nan)), "non-finite value at 1.0 Hz"),
        (dict(outputs=["a", "a"], data=np.ones((3, 2, 1))), "duplicate label 'a'"),
        (dict(outputs=[""]), "invalid label"),
        (dict(quantity="compliance"), "compliance"),
    ],
)
def test_bad_construction_raises_named_error(kwargs, match):
    args = dict(freq=[1.0, 2.0, 3.0], data=np.ones((3, 1, 1)), outputs=["a"], inputs=["b"])
    args.update(kwargs)
    with pytest.raises(ValidationError, match=match):
        FRF(**args)


def _write_raw(path, **over):
    parts = dict(format="fbslab.frf", version=1, quantity="receptance",
                 freq=np.array([1.0, 2.0]), H=np.ones((2, 1, 1), complex),
                 outputs=["a"], inputs=["b"])
    parts.update(over)
    with h5py.File(path, "w") as fh:
        for key in ("format", "version", "quantity"):
            if parts[key] is not None:
                fh.attrs[key] = parts[key]
        for key in ("freq", "H", "outputs", "inputs"):
            if parts[key] is None:
                continue
            if key in ("outputs", "inputs"):
                fh.create_dataset(key, data=parts[key], dtype=h5py.string_dtype())
            else:
                fh[key] = parts[key]


@pytest.mark.parametrize(
    "over, match",
    [
        (dict(format="other.frf"), "unknown format 'other.frf'"),
        (dict(format=None), "unknown format None"),
        (dict(version=2), "unsupported version 2"),
        (dict(quantity="velocity"), "unknown quantity 'velocity'"),
        (dict(H=None), "missing dataset /H"),
        (dict(inputs=None), "missing dataset /inputs"),
        (dict(H=np.array([[[np.nan + 0j]], [[1 + 0j]]])), "non-finite"),
        (dict(freq=np.array([2.0, 1.0])), "strictly increasing"),
        (dict(H=np.ones((3, 1, 1), complex)), "shape"),
        (dict(outputs=["a", "a"], H=np.ones((2, 2, 1), complex)), "duplicate label 'a'"),
    ],
)
def test_bad_files_raise_frf_file_error(tmp_path, over, match):
    path = tmp_path / "bad.h5"
    _write_raw(path, **over)
    with pytest.raises(FRFFileError, match=match) as info:
        FRF.read(path)
    assert "bad.h5" in str(info.value)


def test_not_hdf5_and_missing(tmp_path):
    path = tmp_path / "text.h5"
    path.write_text("not an hdf5 file")
    with pytest.raises(FRFFileError, match="not an HDF5 file"):
        FRF.read(path)
    with pytest.raises(FRFFileError, match="no such file"):
        FRF.read(tmp_path / "missing.h5")


def test_write_is_atomic_and_never_clobbers(tmp_path, frf, monkeypatch):
    path = tmp_path / "keep.h5"
    frf.write(path)
    before = path.read_bytes()

    import h5py as _h5

    def boom(self, *a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(_h5.Group, "create_dataset", boom)
    with pytest.raises(OSError, match="disk full"):
        frf.write(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.h5"]


def test_copy_false_adopts_the_array_and_still_validates():
    H = np.ones((2, 1, 1), complex)
    frf = FRF([1.0, 2.0], H, ["a"], ["b"], copy=False)
    assert np.shares_memory(frf.data, H) and not H.flags.writeable
    assert not np.shares_memory(FRF([1.0, 2.0], frf.data, ["a"], ["b"]).data, H)
    with pytest.raises(ValidationError, match="non-finite"):
        FRF([1.0, 2.0], np.full((2, 1, 1), np.nan + 0j), ["a"], ["b"], copy=False)


def test_check_same_lines_names_the_offender():
    from fbslab.frf import check_same_lines

    a = FRF([1.0, 2.0], np.ones((2, 1, 1)), ["x"], ["x"])
    b = FRF([1.0, 3.0], np.ones((2, 1, 1)), ["y"], ["y"])
    check_same_lines([a, a], ["A", "A again"])
    with pytest.raises(ValidationError, match=r"frequency axes differ: A has 2 lines 1-2 Hz, B"):
        check_same_lines([a, b], ["A", "B"])
    with pytest.raises(ValidationError, match="B: expected an fbslab.FRF, got ndarray"):
        check_same_lines([a, np.ones(2)], ["A", "B"])
