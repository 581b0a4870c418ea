"""Standard errors of the fitted poles (fbslab.modal.uncertainty) against Monte Carlo truth."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from fbslab.modal import fit
from fbslab.modal.lsfd import basis, refine_poles
from fbslab.modal.uncertainty import modal_parameter_covariance, pole_uncertainty

#: Three separated modes (Hz) at 1 % damping, four FRF columns.
FN = np.array([80.0, 190.0, 330.0])
ZETA = 0.01


def _truth():
    wn = 2 * np.pi * FN
    lam = wn * (-ZETA + 1j * np.sqrt(1 - ZETA**2))
    omega = 2 * np.pi * np.arange(20.0, 420.0, 0.5)
    rng = np.random.default_rng(12345)
    R = (rng.standard_normal((4, 3)) + 0.3j * rng.standard_normal((4, 3))) * wn[None, :]
    G = basis(lam, omega, "receptance", False, 0)
    H = G @ np.concatenate([R.real.T, R.imag.T])  # (n_f, 4)
    return lam, omega, H


LAM, OMEGA, H0 = _truth()
RMS0 = np.sqrt(np.mean(np.abs(H0) ** 2, axis=0))


def _data(levels, seed):
    """Noisy columns (complex Gaussian, std ``levels`` x RMS per column) and fit weights."""
    rng = np.random.default_rng(seed)
    n = (rng.standard_normal(H0.shape) + 1j * rng.standard_normal(H0.shape)) / np.sqrt(2)
    H = H0 + n * (np.asarray(levels) * RMS0)[None, :]
    return H, 1.0 / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))


def _fit(levels, seed):
    """Refined poles and their uncertainty for noise ``levels`` (per column, of its RMS)."""
    H, w = _data(levels, seed)
    lam, info = refine_poles(LAM, OMEGA, H, w, "receptance", True, 1)
    assert not info["reverted"]
    return lam, pole_uncertainty(lam, np.zeros(0, complex), OMEGA, H, w, "receptance", True, 1)


def _fz(lam):
    return np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)


def test_noise_free_std_is_round_off():
    lam, u = _fit([0.0] * 4, 0)
    f, z = _fz(lam)
    f0, z0 = _fz(LAM)
    # exact data: the estimate is the truth and the standard errors are round-off; the bound
    # is eps times the conditioning of the poles (1/zeta) with a margin for the 4e5-line sums
    tol = 1e4 * np.finfo(float).eps / ZETA
    assert np.all(np.abs(f / f0 - 1) < tol) and np.all(np.abs(z / z0 - 1) < tol)
    assert np.all(np.isfinite(u.frequency_std_hz)) and np.all(np.isfinite(u.damping_std))
    assert np.all(u.frequency_std_hz / f0 < tol) and np.all(u.damping_std / z0 < tol)


def test_std_scales_linearly_with_noise():
    _, u1 = _fit([0.01] * 4, 3)
    _, u2 = _fit([0.02] * 4, 3)  # the same noise pattern, twice the level
    # first-order theory: exactly 2 up to second-order terms O(level) ~ 1e-2
    np.testing.assert_allclose(u2.frequency_std_hz / u1.frequency_std_hz, 2.0, rtol=0.03)
    np.testing.assert_allclose(u2.damping_std / u1.damping_std, 2.0, rtol=0.03)
    np.testing.assert_allclose(np.sqrt(u1.noise_variance * 2) * 1.0, 0.01, rtol=0.05)


@pytest.mark.parametrize("levels", [[0.01] * 4, [0.01, 0.03, 0.005, 0.01]],
                         ids=["homoscedastic", "heteroscedastic"])
def test_coverage_two_std(levels):
    # 60 seeds x 3 modes x (f, zeta) = 360 z-scores. Correct standard errors give 95.4 %
    # within 2 std (binomial sd 1.1 %: >= 90 % is 5 sd away) and an RMS z of 1 (sd 0.04);
    # standard errors 25 % too small (large) give an RMS z of 1.25 (0.8) and fail. (100
    # seeds: benchmarks/modal_fit.py --coverage, through fit().)
    f0, z0 = _fz(LAM)
    zs = []
    for seed in range(60):
        lam, u = _fit(levels, 100 + seed)
        f, z = _fz(lam)
        zs.append(np.concatenate([(f - f0) / u.frequency_std_hz, (z - z0) / u.damping_std]))
    zs = np.array(zs)
    assert np.all(np.isfinite(zs))
    cover = np.mean(np.abs(zs) < 2)
    rms = np.sqrt(np.mean(zs**2))
    assert 0.90 <= cover <= 0.99, cover
    assert 0.85 <= rms <= 1.15, rms


def test_unsettled_pole_is_nan():
    lam, u = _fit([0.01] * 4, 7)
    H, w = _data([0.01] * 4, 7)
    moved = lam.copy()  # the second pole off the optimum by 50 standard errors of sigma
    moved[1] += 50 * u.covariance[1, 0, 0] ** 0.5
    um = pole_uncertainty(moved, np.zeros(0, complex), OMEGA, H, w, "receptance", True, 1)
    assert np.isnan(um.frequency_std_hz[1]) and np.isnan(um.damping_std[1])
    assert np.all(np.isfinite(um.frequency_std_hz[[0, 2]]))
    assert um.step_std[1] > 10


def test_repeated_pole_shares_its_std():
    lam, u = _fit([0.01] * 4, 9)
    H, w = _data([0.01] * 4, 9)
    ud = pole_uncertainty(lam[[0, 1, 1, 2]], np.zeros(0, complex), OMEGA, H, w, "receptance",
                          True, 1)
    np.testing.assert_array_equal(ud.frequency_std_hz[[0, 1, 3]], u.frequency_std_hz)
    assert ud.frequency_std_hz[2] == ud.frequency_std_hz[1]


def test_parameter_jacobian_matches_finite_differences():
    lam = np.array([-3.0 + 400.0j, -40.0 + 900.0j])
    cov = np.array([[[4.0, 1.0], [1.0, 9.0]], [[1.0, -0.5], [-0.5, 2.0]]])
    pc = modal_parameter_covariance(lam, cov)
    h = 1e-6
    for k in range(2):
        T = np.empty((2, 2))
        for j, d in enumerate((h, 1j * h)):
            fp, zp = _fz(lam[k] + d)
            fm, zm = _fz(lam[k] - d)
            T[:, j] = [(fp - fm) / (2 * h), (zp - zm) / (2 * h)]
        # central differences: O(h^2 |f'''|) truncation, far below the 1e-7 tolerance
        np.testing.assert_allclose(pc[k], T @ cov[k] @ T.T, rtol=1e-7)


def test_fit_reports_std():
    from fbslab.modal._cases import modal_damping, true_poles
    from fbslab.models import LumpedModel, spring_network
    from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

    base = spring_network([1.0, 1.3, 0.8], [(0, 1, 2e6), (1, 2, 3e6)], ground=[(0, 1e6)])
    m = LumpedModel(base.labels, base.M, base.K, modal_damping(base.M, base.K, 0.01))
    lam = true_poles(m)
    freq = frequency_grid(1.0, 1.3 * np.abs(lam).max() / (2 * np.pi), 0.5)
    frf = measure(m, freq, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.01), seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mm = fit(frf)
    assert mm.n_modes == 3
    np.testing.assert_array_equal(mm.natural_frequencies_hz, mm.frequencies_hz)
    fs, zs = mm.natural_frequencies_std_hz, mm.damping_ratios_std
    assert fs.shape == zs.shape == (3,) and np.all(np.isfinite(fs)) and np.all(np.isfinite(zs))
    # 1 % noise on ~1600 lines: standard errors far below the damping, above round-off
    assert np.all(fs / mm.natural_frequencies_hz < 1e-3) and np.all(fs / mm.natural_frequencies_hz > 1e-8)
    assert np.all(zs / mm.damping_ratios < 0.1)
    f0, z0 = _fz(lam)
    assert np.all(np.abs(mm.natural_frequencies_hz - f0) < 5 * fs)
    d = json.loads(json.dumps(mm.to_dict()))
    assert d["modes"][0]["frequency_std_hz"] == pytest.approx(float(fs[0]))
    assert d["modes"][2]["damping_std"] == pytest.approx(float(zs[2]))
    # typed diagnostics (issue 10): attributes, JSON form, the dict access deprecated
    from fbslab.modal import FitInfo

    assert isinstance(mm.info, FitInfo)
    assert mm.info.max_order == d["max_order"] and mm.info.misfit_to_noise > 0
    assert json.loads(json.dumps(mm.info.to_dict()))["estimator"] == mm.info.estimator
    with pytest.warns(DeprecationWarning, match="use the attribute .max_order"):
        assert mm.info["max_order"] == mm.info.max_order


def test_normal_equations_match_finite_differences():
    from fbslab.modal.lsfd import _FixedSplit, normal_equations

    H, w = _data([0.01] * 4, 5)
    Yw = H * w[None, :]
    fixed = np.array([2 * np.pi * 450.0 * (-0.05 + 1j)])  # a fixed pole beyond the band
    split = _FixedSplit(fixed, OMEGA, Yw, "receptance", True, 2)
    scale = float(OMEGA.max())
    x0 = np.concatenate([LAM.real, LAM.imag]) / scale * (1 + 1e-4)
    e = split(x0, scale)
    A, g = normal_equations(e["lam"], e["Cg"], e["Q"], e["r"], OMEGA, "receptance", scale)
    # central differences of the projected residual: J (exact VP Jacobian) and the gradient
    h = 1e-7
    cols, grad = [], []
    for i in range(x0.size):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        rp = split(xp, scale)["r"].ravel()
        cp = split(xp, scale)["cost"]
        rm = split(xm, scale)["r"].ravel()
        cm = split(xm, scale)["cost"]
        cols.append((rp - rm) / (2 * h))
        grad.append((cp - cm) / (2 * h))
    J = np.array(cols).T
    # the gradient J_K^T r is exact (Kaufman's dropped term is orthogonal to r)
    np.testing.assert_allclose(g, np.array(grad), rtol=1e-5, atol=1e-6 * np.abs(g).max())
    # J_K^T J_K differs from J^T J by the dropped term, O(residual / signal) ~ 1e-2 here
    np.testing.assert_allclose(A, J.T @ J, rtol=0, atol=3e-2 * np.abs(A).max())
