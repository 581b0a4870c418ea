"""Heavily damped modes at the band edge (issue 11): the fair edge pseudo-pole test and the
Cramér-Rao bound of the poles (fbslab.modal.crb), against exact lumped-model poles."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.stats import chi2

from fbslab.errors import ValidationError
from fbslab.modal import fit
from fbslab.modal._cases import dense_network, modal_damping, true_poles
from fbslab.modal.crb import pole_crb
from fbslab.modal.lsfd import (
    PSEUDO_CLEARANCE,
    basis,
    lsfd,
    pseudo_pole_test_at_optima,
    pseudo_poles,
    pseudo_poles_can_absorb,
    refine_poles,
)
from fbslab.models import LumpedModel, spring_network
from fbslab.virtual import RelativeRMSNoise, measure

EPS = np.finfo(float).eps


def _chain(zeta):
    base = spring_network([1.0, 1.3, 0.8], [(0, 1, 2e6), (1, 2, 3e6)], ground=[(0, 1e6)])
    return LumpedModel(base.labels, base.M, base.K, modal_damping(base.M, base.K, zeta))


def _heavy(n_lines):
    m = dense_network(10, 0.10, seed=5)
    lam = true_poles(m)
    fmax = 1.1 * np.abs(lam).max() / (2 * np.pi)
    return m, lam, (fmax / n_lines) * np.arange(1, n_lines + 1), [m.labels[0], m.labels[5]]


def _pole(f, z):
    w = 2 * np.pi * f
    return w * (-z + 1j * np.sqrt(1 - z * z))


# ------------------------------------------------------------------- the trigger (fast)
def test_absorb_trigger_is_the_clearance_of_the_nearest_pseudo_pole():
    """The fair test runs only where a pole is within PSEUDO_CLEARANCE half-power
    half-widths of a pseudo-pole of the edge: just inside fires, just outside does not; a
    1 %-damped mode 10 % below the edge (the benchmark files) is far outside."""
    f_hi = 100.0
    up = pseudo_poles(1.0, f_hi, 0.05, lower=False, upper=True)
    w_pp = np.abs(up).min()  # the nearest pseudo-pole, 2 % above the edge
    z = 0.10
    # |lambda| = w_r: the distance to the pseudo-pole is w_pp - w_r, the reach 3 z w_r
    w_in = w_pp / (1 + PSEUDO_CLEARANCE * z) * (1 + 1e-9)
    w_out = w_pp / (1 + PSEUDO_CLEARANCE * z) * (1 - 1e-9)
    assert pseudo_poles_can_absorb(up, np.array([_pole(w_in / (2 * np.pi), z)]))
    assert not pseudo_poles_can_absorb(up, np.array([_pole(w_out / (2 * np.pi), z)]))
    assert not pseudo_poles_can_absorb(up, np.array([_pole(f_hi / 1.1, 0.01)]))
    assert not pseudo_poles_can_absorb(np.zeros(0, complex), np.array([_pole(99.0, 0.1)]))


def test_test_at_optima_is_the_akaike_rule_on_the_two_refined_models():
    """``pseudo_pole_test_at_optima`` from the two refinements' costs equals the Akaike rule
    evaluated directly from the LSFD residuals of the two refined models."""
    m = _chain(0.10)
    lam = true_poles(m)
    fn = np.abs(lam) / (2 * np.pi)
    freq = (fn[-1] * 1.1 / 600) * np.arange(1, 601)
    frf = measure(m, freq, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.01), seed=2)
    H = frf.data.reshape(freq.size, -1)
    rms = np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    omega = 2 * np.pi * freq
    up = pseudo_poles(freq[0], freq[-1], freq[1] - freq[0], lower=False, upper=True)
    p1, r1 = refine_poles(lam, omega, H, 1 / rms, "receptance", True, 4, fixed=up)
    p0, r0 = refine_poles(lam, omega, H, 1 / rms, "receptance", True, 4)
    out = pseudo_pole_test_at_optima(r1["cost_end"], r0["cost_end"], H / rms, lam.size + up.size,
                                     lam.size, up.size, True, 4)

    def rss(p, fx):
        G = basis(np.concatenate([p, fx]), omega, "receptance", True, 4)
        A = np.concatenate([G.real, G.imag])
        Y = np.concatenate([(H / rms).real, (H / rms).imag])
        return float(np.sum((Y - A @ np.linalg.lstsq(A, Y, rcond=None)[0]) ** 2)), G.shape[1]

    s1, n_cols = rss(p1, up)
    s0, _ = rss(p0, np.zeros(0, complex))
    n_c = H.shape[1]
    sigma2 = s1 / (2 * H.size - n_cols * n_c - 2 * lam.size)
    gain = (s0 - s1) / sigma2
    # both RSS to round-off of the least-squares solves (condition of the basis)
    cond = np.linalg.cond(np.concatenate([basis(np.concatenate([p1, up]), omega, "receptance",
                                                True, 4).real]))
    assert out["gain_at_optima"] == pytest.approx(gain, rel=1e-6, abs=10 * EPS * cond * s1 / sigma2)
    assert out["penalty"] == 2 * 2 * up.size * n_c
    assert out["keep"] == (gain > out["penalty"])


def test_fair_test_drops_the_pseudo_poles_that_took_an_edge_mode_over():
    """10 % damping, 1000 lines, seed 6, the arc estimator: refined with the upper pseudo-
    poles, the 156.97 Hz mode (1.0 half-width below the last line) goes to 155.7 Hz / 4.8 %
    and the plain test keeps them (gain far above the AIC penalty); compared at each model's
    own optimum they do not pay, are dropped, and the mode is within the issue's 0.5 % / 15 %
    and within 3 of its Cramér-Rao standard errors (the fit's model: free residues, mass
    line, stiffness polynomial)."""
    m, lam, freq, ins = _heavy(1000)
    frf = measure(m, freq, m.labels, ins, noise=RelativeRMSNoise(0.01), seed=6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf, estimator="arc")
    up = mm.info.pseudo_pole_test["upper"]
    assert up["gain"] > up["penalty"] > up["gain_at_optima"]
    assert not up["keep"]
    fn, zt = np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)
    k = int(np.argmin(np.abs(mm.frequencies_hz - fn[9])))
    df = mm.frequencies_hz[k] / fn[9] - 1
    dz = mm.damping_ratios[k] / zt[9] - 1
    assert abs(df) < 5e-3 and abs(dz) < 0.15
    H = m.frf(freq, m.labels, ins).data
    R = lsfd(lam, 2 * np.pi * freq, H.reshape(freq.size, -1), "receptance", False, 0)[0]
    v = RelativeRMSNoise(0.01).variance(H).reshape(freq.size, -1)[0]
    b = pole_crb(lam, R, 2 * np.pi * freq, v, "receptance", True, 4)
    assert abs(df * fn[9]) < 3 * b.frequency_std_hz[9]
    assert abs(dz * zt[9]) < 3 * b.damping_std[9]


def test_fair_test_not_run_for_a_lightly_damped_band():
    """1 % damping, the top mode 10 % below the last line (as in the benchmark files): no
    pole within reach of the pseudo-poles, so no extra refinement (no ``gain_at_optima``)."""
    m = _chain(0.01)
    fn = np.abs(true_poles(m)) / (2 * np.pi)
    freq = (1.1 * fn[-1] / 1000) * np.arange(1, 1001)
    frf = measure(m, freq, m.labels, [m.labels[0]], noise=RelativeRMSNoise(0.01), seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf)
    assert mm.n_modes == 3
    assert all("gain_at_optima" not in t for t in mm.info.pseudo_pole_test.values())


# ---------------------------------------------------------------- Cramér-Rao bound (fast)
def test_crb_is_the_monte_carlo_spread_of_the_output_error_estimate():
    """3 modes at 5 % damping, 3 columns, 200 lines, complex white noise of known variance:
    the output-error estimate (refine_poles from the exact poles, no residual term: the
    model of the bound) over 100 seeds. Whitened by the bound's joint covariance, the errors
    of the 6 pole parameters sum to a chi-square of 600 degrees of freedom when the estimate
    is efficient (ML under Gaussian noise attains the bound to first order); the test is its
    two-sided 99.9 % interval, and the mean error within 3.3 / sqrt(n) standard errors."""
    m = _chain(0.05)
    lam = true_poles(m)
    freq = (1.3 * np.abs(lam).max() / (2 * np.pi) / 200) * np.arange(1, 201)
    omega = 2 * np.pi * freq
    H = m.frf(freq, m.labels, [m.labels[0]]).data.reshape(freq.size, -1)
    R = lsfd(lam, omega, H, "receptance", False, 0)[0]
    v = 1e-4 * np.mean(np.abs(H) ** 2, axis=0)  # 1 % of each column's RMS
    b = pole_crb(lam, R, omega, v, "receptance", False, 0)
    rng = np.random.default_rng(0)
    n = 100
    err = np.empty((n, 2 * lam.size))
    for k in range(n):  # noise seeds (the Monte Carlo), not lines
        E = (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) * np.sqrt(v / 2)
        p, _ = refine_poles(lam, omega, H + E, np.ones(H.shape[1]), "receptance", False, 0,
                            stat_tol=0)
        err[k] = np.concatenate([(p - lam).real, (p - lam).imag])
    L = np.linalg.cholesky(b.joint_covariance)
    w = np.linalg.solve(L, err.T)  # (6, n), identity covariance if the bound is attained
    dof = w.size
    assert chi2.ppf(5e-4, dof) < np.sum(w**2) < chi2.ppf(1 - 5e-4, dof)
    assert np.all(np.abs(w.mean(axis=1)) < 3.3 / np.sqrt(n))


def test_rank_one_bound_is_the_free_one_with_one_reference_or_one_output():
    """With one input (one output) a free residue per column is a rank-one residue matrix,
    so the two parameterisations give the same bound (to round-off of the projection on the
    residual terms' basis, conditioned by the pseudo-poles); with two inputs the rank-one
    bound is lower (fewer nuisance parameters)."""
    m = _chain(0.05)
    lam = true_poles(m)
    freq = (1.3 * np.abs(lam).max() / (2 * np.pi) / 200) * np.arange(1, 201)
    omega = 2 * np.pi * freq
    fx = pseudo_poles(freq[0], freq[-1], freq[1] - freq[0], lower=False)
    for outs, ins in ((m.labels, [m.labels[0]]), ([m.labels[1]], m.labels),
                      (m.labels, m.labels[:2])):
        H = m.frf(freq, outs, ins).data.reshape(freq.size, -1)
        R = lsfd(lam, omega, H, "receptance", False, 0)[0]
        v = 1e-4 * np.mean(np.abs(H) ** 2, axis=0)
        for lo, nu, f in ((False, 0, None), (True, 4, fx)):
            a = pole_crb(lam, R, omega, v, "receptance", lo, nu, f)
            r1 = pole_crb(lam, R, omega, v, "receptance", lo, nu, f, shape=(len(outs), len(ins)))
            G = basis(np.concatenate([lam] + ([] if f is None else [f])), omega, "receptance",
                      lo, nu)
            A = np.concatenate([G.real, G.imag])
            tol = 10 * EPS * np.linalg.cond(A / np.linalg.norm(A, axis=0)) ** 2
            if len(ins) == 1 or len(outs) == 1:
                np.testing.assert_allclose(r1.joint_covariance, a.joint_covariance,
                                           rtol=tol, atol=tol * np.abs(a.joint_covariance).max())
            else:
                assert np.all(r1.frequency_std_hz <= a.frequency_std_hz * (1 + tol))
                assert np.all(r1.damping_std <= a.damping_std * (1 + tol))
                assert np.any(r1.frequency_std_hz < a.frequency_std_hz * (1 - 1e-3))


def test_crb_refuses_bad_input():
    lam = np.array([_pole(10.0, 0.01)])
    omega = 2 * np.pi * np.arange(1.0, 50.0)
    with pytest.raises(ValidationError, match="variance"):
        pole_crb(lam, np.ones((2, 1)), omega, np.ones(3))
    with pytest.raises(ValidationError, match="> 0"):
        pole_crb(lam, np.ones((1, 1)), omega, np.zeros(1))
    with pytest.raises(ValidationError, match="rank-one"):
        pole_crb(lam, np.array([[1.0], [0.0], [0.0], [1.0]]), omega, np.ones(4), shape=(2, 2))
    with pytest.raises(ValidationError, match="rank deficient"):
        pole_crb(np.concatenate([lam, lam]), np.ones((1, 2)), omega, np.ones(1))


def test_the_149_hz_mode_is_not_identifiable_to_half_a_percent_at_1_percent_noise():
    """The acceptance case (10 % damping, 4000 lines, 2 references, 1 % noise): at the exact
    poles and residues, the Cramér-Rao standard error of the 149.47 Hz mode's frequency is
    above the issue's 0.5 % for every free-residue model (no residual term, and the fit's
    mass line and stiffness polynomial), while the 156.97 Hz mode's is more than 4x below it; the
    bounds of the nested models are ordered (rank-one residues <= free <= with residual
    terms: more nuisance parameters never lower the bound)."""
    m, lam, freq, ins = _heavy(4000)
    fn, zt = np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam)
    omega = 2 * np.pi * freq
    H = m.frf(freq, m.labels, ins).data
    R = lsfd(lam, omega, H.reshape(freq.size, -1), "receptance", False, 0)[0]
    v = RelativeRMSNoise(0.01).variance(H).reshape(freq.size, -1)[0]
    free = pole_crb(lam, R, omega, v, "receptance", False, 0)
    fit_model = pole_crb(lam, R, omega, v, "receptance", True, 4)
    rank1 = pole_crb(lam, R, omega, v, "receptance", False, 0, shape=(len(m.labels), 2))
    rel = [b.frequency_std_hz / fn for b in (rank1, free, fit_model)]
    assert rel[1][8] > 5e-3 and rel[2][8] > 5e-3
    assert rel[1][9] < 5e-3 / 4
    tol = 1e-9  # round-off of the Schur complements (Fisher condition numbers < 10)
    assert np.all(rel[0] <= rel[1] * (1 + tol)) and np.all(rel[1] <= rel[2] * (1 + tol))
    zr = [b.damping_std / zt for b in (rank1, free, fit_model)]
    assert np.all(zr[0] <= zr[1] * (1 + tol)) and np.all(zr[1] <= zr[2] * (1 + tol))
