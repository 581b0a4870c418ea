"""Virtual measurement: grid, noise models, seeding, DOF factors, provenance, H1 estimation.

Every statistical check compares an empirical moment with the value the noise model defines,
with a tolerance of several standard errors for the sample sizes used.
"""

import json

import numpy as np
import pytest
from conftest import frf_condition, roundoff_tol

from fbslab import FRF, LumpedModel
from fbslab.errors import LabelError, ValidationError
from fbslab.virtual import (
    CombinedNoise,
    ProportionalNoise,
    RelativeRMSNoise,
    frequency_grid,
    measure,
    measure_h1,
)


def _model(name="S"):
    """4-DOF grounded chain with a rotational-looking label, Rayleigh damping."""
    labels = [f"{name}.x1", f"{name}.x2", f"{name}.theta1", f"{name}.x3"]
    k = 2e6
    K = k * np.array([[2, -1, 0, 0], [-1, 2, -1, 0], [0, -1, 2, -1], [0, 0, -1, 1.0]])
    M = np.diag([1.0, 1.5, 0.8, 1.2])
    C = 1e-5 * K + 2.0 * M
    return LumpedModel(labels, M, K, C, name=name)


FREQ = frequency_grid(1.0, 1000.0, 0.5)


# ----------------------------------------------------------------------------- grid
def test_frequency_grid_inclusive_and_uniform():
    f = frequency_grid(2.0, 10.0, 0.5)
    assert f[0] == 2.0 and f[-1] == 10.0 and f.size == 17
    # lines fmin + k df: one rounding of each line, eps |f|
    np.testing.assert_allclose(np.diff(f), 0.5, rtol=0, atol=roundoff_tol(1, 2) * f[-1])
    assert frequency_grid(1.0, 10.4, 1.0)[-1] == 10.0  # fmax off the grid is not exceeded


@pytest.mark.parametrize("args", [(-1, 10, 1), (10, 10, 1), (10, 5, 1), (0, 10, 0), (0, 10, -1),
                                  (0, float("nan"), 1), ("a", 10, 1)])
def test_frequency_grid_refuses_bad_values(args):
    with pytest.raises(ValidationError):
        frequency_grid(*args)


# ----------------------------------------------------------------------------- exact part
def test_noise_free_measurement_is_the_exact_frf_with_provenance():
    m = _model()
    frf = measure(m, FREQ, outputs=["S.x1", "S.theta1"], inputs=["S.x2"], noise=None, seed=3)
    exact = m.frf(FREQ, ["S.x1", "S.theta1"], ["S.x2"])
    np.testing.assert_array_equal(frf.data, exact.data)
    prov = frf.provenance
    assert prov["noise"] is None and prov["seed"] == 3 and prov["model"] == "S"
    json.dumps(prov)


def test_quantity_is_measured_and_noise_is_relative_to_it():
    m = _model()
    acc = measure(m, FREQ, inputs=["S.x1"], quantity="accelerance")
    np.testing.assert_allclose(acc.data, m.frf(FREQ, inputs=["S.x1"], quantity="accelerance").data,
                               rtol=roundoff_tol(1, 4), atol=0)  # the same synthesis, x (i w)^2
    noisy = measure(m, FREQ, inputs=["S.x1"], noise=RelativeRMSNoise(0.05), seed=1,
                    quantity="accelerance")
    n = noisy.data - acc.data
    rms = np.sqrt(np.mean(np.abs(acc.data) ** 2, axis=0))
    std = np.sqrt(np.mean(np.abs(n) ** 2, axis=0))
    np.testing.assert_allclose(std / rms, 0.05, rtol=0.08)
    assert noisy.quantity == "accelerance"


# ----------------------------------------------------------------------------- noise models
def test_relative_rms_noise_level_and_circularity():
    m = _model()
    exact = m.frf(FREQ).data
    frf = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=11)
    n = frf.data - exact  # (1999, 4, 4): ~2000 samples per entry
    rms = np.sqrt(np.mean(np.abs(exact) ** 2, axis=0))
    ratio = np.sqrt(np.mean(np.abs(n) ** 2, axis=0)) / rms
    np.testing.assert_allclose(ratio, 0.01, rtol=0.08)  # std error of the estimate ~1.6 %
    u = n / (0.01 * rms)
    # circular: E[Re^2] = E[Im^2] = 1/2 and E[n^2] = 0
    np.testing.assert_allclose(np.mean(u.real**2), 0.5, rtol=0.03)
    np.testing.assert_allclose(np.mean(u.imag**2), 0.5, rtol=0.03)
    assert abs(np.mean(u**2)) < 0.02
    # white across lines: lag-1 autocorrelation near 0
    assert abs(np.mean(u[1:] * np.conj(u[:-1]))) < 0.02


def test_proportional_noise_follows_local_magnitude():
    m = _model()
    exact = m.frf(FREQ, inputs=["S.x1"]).data
    frf = measure(m, FREQ, inputs=["S.x1"], noise=ProportionalNoise(0.02), seed=5)
    rel = (frf.data - exact) / np.abs(exact)
    np.testing.assert_allclose(np.sqrt(np.mean(np.abs(rel) ** 2, axis=0)), 0.02, rtol=0.08)
    # the local standard deviation does not depend on the magnitude: same level in the lower
    # and the upper half of the lines although |H| differs by orders of magnitude there
    lo = np.sqrt(np.mean(np.abs(rel[: FREQ.size // 2]) ** 2))
    hi = np.sqrt(np.mean(np.abs(rel[FREQ.size // 2:]) ** 2))
    np.testing.assert_allclose(lo / hi, 1.0, rtol=0.1)


def test_combined_noise_variances_add():
    m = _model()
    exact = m.frf(FREQ, inputs=["S.x2"]).data
    noise = RelativeRMSNoise(0.01) + ProportionalNoise(0.03)
    assert isinstance(noise, CombinedNoise) and len(noise.parts) == 2
    frf = measure(m, FREQ, inputs=["S.x2"], noise=noise, seed=2)
    rms2 = np.mean(np.abs(exact) ** 2, axis=0, keepdims=True)
    var = 0.01**2 * rms2 + 0.03**2 * np.abs(exact) ** 2
    u = (frf.data - exact) / np.sqrt(var)
    np.testing.assert_allclose(np.mean(np.abs(u) ** 2), 1.0, rtol=0.05)
    d = frf.provenance["noise"]
    assert d["type"] == "CombinedNoise" and [p["type"] for p in d["parts"]] == [
        "RelativeRMSNoise", "ProportionalNoise"]


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "x"])
def test_noise_level_validated(bad):
    with pytest.raises(ValidationError):
        RelativeRMSNoise(bad)
    with pytest.raises(ValidationError):
        ProportionalNoise(bad)


# ----------------------------------------------------------------------------- seeding
def test_same_seed_same_data_other_seed_other_data():
    m = _model()
    a = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=7)
    b = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=7)
    c = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=8)
    np.testing.assert_array_equal(a.data, b.data)
    assert not np.allclose(a.data, c.data)


def test_blocks_get_independent_noise_and_entries_are_consistent():
    m = _model()
    exact = m.frf(FREQ).data
    full = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=4)
    rms = np.sqrt(np.mean(np.abs(exact) ** 2, axis=0))
    u = (full.data - exact) / (0.01 * rms)
    # any two different entries are uncorrelated (4 x 4 entries, ~2000 lines each: |rho| ~ 0.02)
    flat = u.reshape(FREQ.size, -1)
    rho = np.abs(flat.conj().T @ flat) / FREQ.size
    off = rho[~np.eye(rho.shape[0], dtype=bool)]
    assert off.max() < 0.1
    # a block measured alone carries the same noise as inside the full block
    sub = measure(m, FREQ, outputs=["S.x2"], inputs=["S.theta1"], noise=RelativeRMSNoise(0.01),
                  seed=4)
    # same noise; the exact parts are solves with one or all right-hand sides: round-off of
    # the FRF's condition number (tests/conftest.py)
    np.testing.assert_allclose(sub.data[:, 0, 0], full.block(["S.x2"], ["S.theta1"])[:, 0, 0],
                               rtol=roundoff_tol(frf_condition(m, FREQ).max(), m.n_dof))
    # the same labels on another model (a subsystem vs the assembly) get other noise
    other = measure(_model().renamed(name="T"), FREQ, noise=RelativeRMSNoise(0.01), seed=4)
    v = (other.data - exact) / (0.01 * rms)
    assert abs(np.mean(u * np.conj(v))) < 0.1


@pytest.mark.parametrize("seed", [-1, 1.5, "1", True, None])
def test_bad_seed_refused(seed):
    with pytest.raises(ValidationError):
        measure(_model(), FREQ, noise=RelativeRMSNoise(0.01), seed=seed)


def test_bad_arguments_name_the_problem():
    m = _model()
    with pytest.raises(LabelError, match="S.nope"):
        measure(m, FREQ, outputs=["S.nope"])
    with pytest.raises(ValidationError, match="noise"):
        measure(m, FREQ, noise="1%")
    with pytest.raises(ValidationError, match="quantity"):
        measure(m, FREQ, quantity="velocity")
    with pytest.raises(ValidationError, match="model"):
        measure("not a model", FREQ)


# ----------------------------------------------------------------------------- DOF factor
def test_dof_scale_multiplies_noise_of_rotational_frfs():
    m = _model()
    exact = m.frf(FREQ).data
    rms = np.sqrt(np.mean(np.abs(exact) ** 2, axis=0))
    frf = measure(m, FREQ, noise=RelativeRMSNoise(0.01), seed=9, dof_scale={"theta": 3.0})
    level = np.sqrt(np.mean(np.abs(frf.data - exact) ** 2, axis=0)) / rms
    rot = np.array(["theta" in lab for lab in m.labels])
    expected = np.where(rot[:, None] | rot[None, :], 0.03, 0.01)  # output or input rotational
    np.testing.assert_allclose(level, expected, rtol=0.08)
    assert frf.provenance["dof_scale"] == {"theta": 3.0}
    with pytest.raises(ValidationError):
        measure(m, FREQ, noise=RelativeRMSNoise(0.01), dof_scale={"theta": -1})


def test_provenance_survives_the_file(tmp_path):
    frf = measure(_model(), FREQ, noise=RelativeRMSNoise(0.02) + ProportionalNoise(0.01), seed=12,
                  dof_scale={"theta": 2.0})
    frf.write(tmp_path / "m.h5")
    back = FRF.read(tmp_path / "m.h5")
    assert back.provenance == frf.provenance
    assert back.provenance["noise"]["parts"][0] == {"type": "RelativeRMSNoise", "level": 0.02}
    np.testing.assert_array_equal(back.data, frf.data)


# ----------------------------------------------------------------------------- H1
def test_h1_without_noise_is_exact_with_unit_coherence():
    m = _model()
    freq = frequency_grid(2.0, 600.0, 2.0)
    res = measure_h1(m, freq, inputs=["S.x1", "S.theta1"], averages=3, output_noise=0.0, seed=1)
    exact = m.frf(freq, inputs=["S.x1", "S.theta1"]).data
    # time signals through an FFT and back: error eps log2(n_t) of the signal's norm (Higham
    # 2002, sec. 24.1), then sums over the averages and one division
    n_t = 2 * freq[-1] / (freq[1] - freq[0])
    tol = roundoff_tol(np.log2(n_t), 3 + 2)
    np.testing.assert_allclose(res.frf.data, exact, rtol=0, atol=tol * np.abs(exact).max())
    # |G_xf|^2 / (G_xx G_ff) of exactly proportional spectra: a few roundings below 1
    np.testing.assert_allclose(res.coherence, 1.0, atol=roundoff_tol(1, 3 + 4))
    assert res.frf.provenance["estimator"] == "H1" and res.frf.provenance["averages"] == 3


def test_h1_error_falls_with_averages_and_coherence_dips_at_antiresonances():
    m = _model()
    freq = frequency_grid(2.0, 600.0, 2.0)
    exact = m.frf(freq, inputs=["S.x1"]).data
    errs = {}
    for n_avg in (4, 64):
        res = measure_h1(m, freq, inputs=["S.x1"], averages=n_avg, output_noise=0.05, seed=3)
        errs[n_avg] = np.sqrt(np.mean(np.abs(res.frf.data - exact) ** 2))
        coh = res.coherence
    # random error ~ 1/sqrt(averages): 4 -> 64 averages divides it by ~4
    assert 2.5 < errs[4] / errs[64] < 6.5
    # unbiased under output noise: white output noise and a flat force spectrum give the same
    # error variance on every line, so the mean error over 300 lines is ~ rms / sqrt(300)
    e = (res.frf.data - exact)[:, 0, 0]
    assert abs(np.mean(e)) < 0.2 * np.sqrt(np.mean(np.abs(e) ** 2))
    # coherence is ~1 where the response is strong (the driving-point peaks) and drops where
    # the response is weak compared with the white output noise
    mag = np.abs(exact[:, 0, 0])
    assert coh[np.argmax(mag), 0, 0] > 0.999
    assert coh[:, 0, 0].min() < 0.9


def test_h1_checks_grid_and_arguments():
    m = _model()
    with pytest.raises(ValidationError, match="multiples"):
        measure_h1(m, np.array([1.0, 2.0, 3.5]))
    with pytest.raises(ValidationError, match="averages"):
        measure_h1(m, frequency_grid(1, 10, 1), averages=0)
    with pytest.raises(ValidationError, match="output_noise"):
        measure_h1(m, frequency_grid(1, 10, 1), output_noise=-1)
    a = measure_h1(m, frequency_grid(1, 50, 1), averages=2, seed=5)
    b = measure_h1(m, frequency_grid(1, 50, 1), averages=2, seed=5)
    np.testing.assert_array_equal(a.frf.data, b.frf.data)
