"""fbslab.compare: FRAC, dB and relative errors, natural frequencies, frequency matching."""

import numpy as np
import pandas as pd
import pytest
from conftest import roundoff_tol

from fbslab import FRF, LumpedModel, ValidationError
from fbslab.compare import (
    FrequencyEstimate,
    db_error,
    db_error_stats,
    frac,
    frequency_table,
    frf_errors,
    match_frequencies,
    max_relative_error,
    natural_frequencies,
    peak_frequencies,
    relative_error,
)
from fbslab.models import random_network


def sdof(m=2.0, k=2e6, zeta=0.01):
    c = 2 * zeta * np.sqrt(k * m)
    return LumpedModel(["x"], [[m]], [[k]], [[c]], name="sdof"), np.sqrt(k / m) / (2 * np.pi)


@pytest.fixture
def block(rng):
    model = random_network(5, seed=rng, prefix="n")
    freq = np.linspace(5.0, 150.0, 400)
    return model, model.frf(freq, outputs=["n0", "n2", "n4"], inputs=["n1", "n3"])


# ------------------------------------------------------------------------------ FRAC
def test_frac_identical_is_one(block):
    _, H = block
    f = frac(H, H)
    assert f.shape == (3, 2)
    # ratios of sums over the lines: gamma_n eps (Higham 2002, sec. 4.2), condition 1
    np.testing.assert_allclose(f, 1.0, rtol=0, atol=roundoff_tol(1, H.freq.size))


def test_frac_ignores_a_complex_scale_per_entry(block, rng):
    _, H = block
    scale = rng.uniform(0.1, 10, (3, 2)) * np.exp(1j * rng.uniform(-np.pi, np.pi, (3, 2)))
    np.testing.assert_allclose(frac(H.with_data(H.data * scale[None]), H), 1.0,
                               atol=roundoff_tol(1, H.freq.size + 1))


def test_frac_of_unrelated_frfs_is_below_one(block, rng):
    model, H = block
    other = random_network(5, seed=7, prefix="n")
    G = other.frf(H.freq, outputs=H.outputs, inputs=H.inputs)
    f = frac(G, H)
    assert np.all(f < 0.9)
    assert np.all((f >= 0) & (f <= 1))
    # a frequency-dependent error lowers FRAC: a shifted copy
    shifted = H.with_data(np.roll(H.data, 15, axis=0))
    assert np.all(frac(shifted, H) < 0.99)


def test_frac_matches_the_definition_entry_by_entry(block, rng):
    _, H = block
    noisy = H.with_data(H.data + 1e-6 * (rng.standard_normal(H.shape)
                                         + 1j * rng.standard_normal(H.shape)))
    f = frac(noisy, H, band=(20.0, 120.0))
    keep = (H.freq >= 20) & (H.freq <= 120)
    for j in range(3):
        for k in range(2):
            a, b = H.data[keep, j, k], noisy.data[keep, j, k]
            ref = abs(np.vdot(a, b)) ** 2 / (np.vdot(a, a).real * np.vdot(b, b).real)
            assert f[j, k] == pytest.approx(ref, rel=roundoff_tol(1, a.size))  # sums, cond 1


def test_frac_of_a_zero_frf_is_nan():
    H = np.ones((10, 1, 2), complex)
    H[:, 0, 1] = 0
    f = frac(H, np.ones((10, 1, 2)))
    assert f[0, 0] == pytest.approx(1.0) and np.isnan(f[0, 1])


def test_prediction_is_aligned_by_label(block):
    _, H = block
    swapped = H.select(outputs=["n4", "n0", "n2"], inputs=["n3", "n1"])
    np.testing.assert_allclose(frac(swapped, H), 1.0, atol=roundoff_tol(1, H.freq.size))
    assert max_relative_error(swapped, H) == 0.0


# ------------------------------------------------------------------------------ dB, relative
def test_db_error_of_a_known_scaling(block):
    _, H = block
    e = db_error(H.with_data(2 * H.data), H)
    # log10 of a ratio known to eps: relative condition 1 / ln(2) of log10(2); the RMS sums
    # the lines (gamma_n)
    cond = 1 / np.log(2)
    np.testing.assert_allclose(e, 20 * np.log10(2), rtol=roundoff_tol(cond, 4))
    mx, rms = db_error_stats(H.with_data(0.5 * H.data), H, band=(10.0, 100.0))
    np.testing.assert_allclose(mx, 20 * np.log10(2), rtol=roundoff_tol(cond, 4))
    np.testing.assert_allclose(rms, 20 * np.log10(2), rtol=roundoff_tol(cond, H.freq.size))


def test_db_error_rms_and_max_differ_for_a_partial_error(block):
    _, H = block
    data = H.data.copy()
    data[:100] *= 10  # +20 dB on a quarter of the lines
    mx, rms = db_error_stats(H.with_data(data), H)
    np.testing.assert_allclose(mx, 20.0, rtol=roundoff_tol(1, 4))
    np.testing.assert_allclose(rms, 20.0 * np.sqrt(100 / 400), rtol=roundoff_tol(1, 400))


def test_relative_errors_of_a_known_perturbation(block):
    _, H = block
    P = H.with_data(H.data * (1 + 1e-3))
    # P - H cancels to 1e-3 of H: relative condition 1e3, then norms over the lines
    tol = roundoff_tol(1e3, H.freq.size)
    np.testing.assert_allclose(relative_error(P, H, kind="line"), 1e-3, rtol=tol)
    np.testing.assert_allclose(relative_error(P, H, kind="entry"), 1e-3, rtol=tol)
    np.testing.assert_allclose(relative_error(P, H, kind="pointwise"), 1e-3, rtol=tol)
    assert relative_error(P, H, kind="global") == pytest.approx(1e-3, rel=tol)
    assert max_relative_error(P, H) == pytest.approx(1e-3, rel=tol)


def test_frf_errors_table(block):
    _, H = block
    t = frf_errors(H.with_data(2 * H.data), H)
    assert isinstance(t, pd.DataFrame) and len(t) == 6
    assert list(t.columns) == ["output", "input", "frac", "max_db", "rms_db", "rel_error"]
    np.testing.assert_allclose(t["rel_error"], 1.0, rtol=roundoff_tol(1, H.freq.size))


def test_bad_comparisons_raise(block):
    _, H = block
    with pytest.raises(ValidationError, match="frequency axes differ"):
        frac(H.select(band=(10, 100)), H)
    with pytest.raises(ValidationError, match="quantities differ"):
        frac(H.to("mobility"), H)
    with pytest.raises(ValidationError, match="band"):
        frac(H.data, H.data, band=(1, 2))
    with pytest.raises(ValidationError, match="shapes differ"):
        relative_error(H.data[:, :2], H.data)
    with pytest.raises(ValidationError, match="kind"):
        relative_error(H, H, kind="nope")


# ------------------------------------------------------------------------------ frequencies
@pytest.mark.parametrize("df, zeta", [(1.0, 0.01), (5.0, 0.01), (0.25, 0.002), (2.0, 0.05)])
def test_peak_estimator_is_exact_on_a_single_dof(df, zeta):
    """Stated tolerance: 1e-9 relative for the frequency, 1e-6 for the damping, for any line
    spacing (the 3-point fit of 1/|H|^2 in omega^2 is exact for one mode)."""
    model, fn = sdof(zeta=zeta)
    freq = np.arange(df, 400.0, df) + 0.37 * df  # the peak falls between lines
    for quantity in ("receptance", "mobility", "accelerance"):
        est = peak_frequencies(model.frf(freq, quantity=quantity))
        assert est.method == "peaks" and len(est) == 1
        assert est.frequencies_hz[0] == pytest.approx(fn, rel=1e-9)
        assert est.damping_ratios[0] == pytest.approx(zeta, rel=1e-6)


def test_peak_estimator_on_separated_modes():
    """Two well separated modes (factor 3, 1 % damping): within 0.1 % of the exact poles."""
    M = np.diag([1.0, 1.0])
    K = np.array([[2e5, -1e5], [-1e5, 1e5]]) * 4
    model = LumpedModel(["a", "b"], M, K, 2e-6 * K * 20)
    exact = natural_frequencies(model)
    est = peak_frequencies(model.frf(np.arange(1.0, 300.0, 0.5)))
    m = match_frequencies(exact, est, rtol=1e-3)
    assert (m["status"] == "matched").all()
    assert np.abs(m["difference_pct"]).max() < 0.1


def test_natural_frequencies_of_a_model_are_its_poles(rng):
    model = random_network(6, seed=rng, grounded=False)
    est = natural_frequencies(model)
    modes = model.modes()
    elastic = modes.natural_frequencies_hz > 0
    np.testing.assert_allclose(est.frequencies_hz, modes.natural_frequencies_hz[elastic])
    assert est.method == "poles"
    with_rb = natural_frequencies(model, include_rigid=True)
    assert len(with_rb) == len(est) + 1 and with_rb.frequencies_hz[0] == 0.0
    band = natural_frequencies(model, band=(0.0, est.frequencies_hz[2]))
    assert len(band) == 3
    assert isinstance(est.table(), pd.DataFrame)


def test_natural_frequencies_of_an_frf_by_modal_fit():
    model, fn = sdof()
    H = model.frf(np.arange(1.0, 400.0, 1.0))
    est = natural_frequencies(H, band=(50.0, 350.0))
    assert est.method == "modal fit"
    assert est.frequencies_hz == pytest.approx([fn], rel=1e-6)
    peaks = natural_frequencies(H, method="peaks")
    assert peaks.method == "peaks" and peaks.frequencies_hz == pytest.approx([fn], rel=1e-9)
    with pytest.raises(ValidationError, match="poles"):
        natural_frequencies(H, method="poles")
    with pytest.raises(ValidationError, match="cannot analyse"):
        natural_frequencies([1.0, 2.0])


def test_match_frequencies_with_misses_and_extras():
    ref = [0.0, 100.0, 200.0, 200.0, 300.0]
    est = FrequencyEstimate(np.array([0.5, 101.0, 199.0, 250.0, 305.0, 500.0]),
                            np.full(6, np.nan), "test")
    m = match_frequencies(ref, est, rtol=0.02, atol=1.0)
    assert list(m["status"]) == ["matched", "matched", "matched", "missed", "matched",
                                 "extra", "extra"]
    np.testing.assert_allclose(m["estimate_hz"].iloc[:3], [0.5, 101.0, 199.0])
    np.testing.assert_allclose(m["difference_pct"].iloc[[1, 2, 4]], [1.0, -0.5, 5 / 3])
    assert np.isnan(m["difference_pct"].iloc[0])  # 0 Hz reference: no percentage
    np.testing.assert_allclose(sorted(m.loc[m["status"] == "extra", "estimate_hz"]), [250, 500])
    # tighter tolerance: 305 Hz (1.7 %) no longer matches 300 Hz
    tight = match_frequencies(ref, est, rtol=0.015, atol=1.0)
    assert tight["status"].iloc[4] == "missed"


def test_match_frequencies_pairs_closest_first():
    # 100 is closer to 101 than 102.5 is: greedy by distance, not by order
    m = match_frequencies([100.0, 102.5], [101.0], rtol=0.05)
    assert list(m["status"]) == ["matched", "missed"]
    m = match_frequencies([100.0, 101.8], [101.0], rtol=0.05)
    assert list(m["status"]) == ["missed", "matched"]


def test_match_by_order_and_frequency_table():
    m = match_frequencies([10, 20, 30], [11, 19], method="order")
    assert list(m["status"]) == ["matched", "matched", "missed"]
    t = frequency_table({"paper": [0, 100, 200], "ours": [0, 110, 190, 400]}, reference="paper")
    assert t.shape == (4, 3)
    np.testing.assert_allclose(t["ours vs paper (%)"].iloc[1:3], [10.0, -5.0])
    assert np.isnan(t["ours vs paper (%)"].iloc[0]) and np.isnan(t["paper"].iloc[3])
    with pytest.raises(ValidationError):
        match_frequencies([1.0], [np.nan])


def test_fit_failure_falls_back_to_peaks():
    model, fn = sdof()
    H = model.frf(np.arange(1.0, 400.0, 1.0))
    est = natural_frequencies(FRF(H.freq[:10], H.data[:10], H.outputs, H.inputs))
    # 10 lines below the peak: too few for a fit; the fallback finds no peak
    assert est.method == "peaks" and "fit failed" in est.note and len(est) == 0


# ---------------------------------------------------------------- MAC and MPC (h4-io)

EPS = np.finfo(float).eps


def test_mac_of_orthonormal_shapes_is_the_identity():
    from fbslab.compare import mac

    rng = np.random.default_rng(11)
    Q, _ = np.linalg.qr(rng.standard_normal((8, 5)) + 1j * rng.standard_normal((8, 5)))
    scale = rng.standard_normal(5) + 1j * rng.standard_normal(5)  # MAC is blind to it
    M = mac(Q * scale, Q)
    # entries are squares of inner products of unit vectors: errors of order n eps
    np.testing.assert_allclose(M, np.eye(5), atol=50 * 8 * EPS)
    assert M.shape == (5, 5)


def test_mac_matches_its_definition():
    from fbslab.compare import mac

    rng = np.random.default_rng(12)
    a = rng.standard_normal((6, 3)) + 1j * rng.standard_normal((6, 3))
    b = rng.standard_normal((6, 2))
    M = mac(a, b)
    for j in range(3):
        for k in range(2):
            x, y = a[:, j], b[:, k]
            want = abs(np.vdot(x, y)) ** 2 / (np.vdot(x, x).real * np.vdot(y, y).real)
            # the inner product's condition sum |x||y| / |x^H y|, squared by the MAC
            cond = 2 * np.sum(np.abs(x) * np.abs(y)) / abs(np.vdot(x, y))
            assert M[j, k] == pytest.approx(want, rel=roundoff_tol(cond, x.size))
    assert mac(a[:, 0]).shape == (1, 1)
    with pytest.raises(ValidationError, match="phi has 6 DOFs, psi 5"):
        mac(a, b[:5])
    assert np.isnan(mac(np.zeros(3), np.ones(3))[0, 0])


def test_mpc_of_normal_and_complex_modes():
    from fbslab.compare import mpc

    rng = np.random.default_rng(13)
    real = rng.standard_normal((7, 3)) * np.exp(1j * rng.uniform(0, 2 * np.pi, 3))
    np.testing.assert_allclose(mpc(real), 1.0, rtol=0, atol=20 * EPS)
    assert mpc(np.array([1.0, 1j]))[0] == pytest.approx(0.0, abs=EPS)  # 90 deg apart
    # against the eigenvalue form of Pappa et al. (1993) on random complex shapes
    z = rng.standard_normal((9, 4)) + 1j * rng.standard_normal((9, 4))
    for k, m in enumerate(mpc(z)):
        x, y = z[:, k].real, z[:, k].imag
        lam = np.linalg.eigvalsh([[x @ x, x @ y], [x @ y, y @ y]])
        # (l1 - l0) cancels: relative condition 2 (l1 + l0) / (l1 - l0), squared
        cond = 4 * (lam[1] + lam[0]) / (lam[1] - lam[0])
        assert m == pytest.approx(((lam[1] - lam[0]) / (lam[1] + lam[0])) ** 2,
                                  rel=roundoff_tol(cond, x.size))
