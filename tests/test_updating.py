"""Model updating (fbslab.updating): exact recovery, coverage of the standard errors, exact
sensitivities, identifiability, bad input, and the paper's Table 3 by updating."""

import math
import warnings

import numpy as np
import pytest
import scipy.linalg as sla

from fbslab import ConfigError, ValidationError, studies
from fbslab.models import reducer
from fbslab.updating import (
    FRFTarget,
    ModalTarget,
    ModelFamily,
    Parameter,
    _Problem,
    eigen_sensitivities,
    network_family,
    reducer_family,
    reducer_values,
    update,
)

MASSES = [1.0, 1.5, 0.8, 1.2, 2.0, 1.1]
SPRINGS = [(0, 1, 3e4), (1, 2, 5e4), (2, 3, 2e4), (3, 4, 4e4), (4, 5, 6e4), (1, 4, 1.5e4)]
GROUND = [(0, 8e4), (5, 3e4)]


def two_configurations() -> ModelFamily:
    """A 6-DOF grounded network measured twice: as built and with a known 0.5 kg added at
    DOF 2 (the classic mass-modification test: 12 frequencies for 8 stiffnesses)."""
    base = network_family(MASSES, SPRINGS, GROUND)

    def build(values):
        m = base.models(values)["model"]
        return {"base": m, "mass added": m.with_element(["x2"], M=[[0.5]])}

    return ModelFamily(build, list(base.parameters.values()), name="network")


def perturbed(family, names, factor=0.3):
    """Starts at +-30 % of the truth (alternately)."""
    true = family.defaults()
    return [Parameter(n, true[n] * (1 + factor if k % 2 else 1 - factor))
            for k, n in enumerate(names)]


def stiffness_names(family):
    return [n for n in family.names if not n.startswith("m")]


EPS = np.finfo(float).eps


def modal_tolerance(res, targets):
    """Round-off bound on the recovered ln p from exact frequencies, from the conditioning.

    The symmetric-definite eigensolver returns each eigenvalue with an absolute error up to
    ``n eps ||K||_2 ||M^-1||_2`` (Golub & Van Loan, Matrix Computations, 4th ed., sec. 8.7),
    i.e. ``d ln f_r = d lambda / (2 lambda_r)``; in normalised residuals ``f_r d ln f_r /
    std_r``. At a zero-residual solution the parameter error is then at most
    ``||dr|| / s_min(J)`` (Gauss-Newton, ``J`` the weighted Jacobian in ln p); times 10.
    """
    models = res.models()
    dr = []
    for t in targets:
        m = models[t.model]
        lam = sla.eigh(m.K, m.M, eigvals_only=True)
        lam = lam[lam > 1e-9 * lam.max()]
        dlam = m.n_dof * EPS * np.linalg.norm(m.K, 2) * np.linalg.norm(np.linalg.inv(m.M), 2)
        f = np.sqrt(lam) / (2 * np.pi)
        dr.append(f * dlam / (2 * lam) / t.total_std_hz[t.frequencies_hz > 0])
    return 10 * np.linalg.norm(np.concatenate(dr)) / res.singular_values.min()


def frf_tolerance(res, target, xtol=1e-12):
    """The same for FRF targets: the LU solve of ``Z(omega) X = E`` gives ``H`` with relative
    error up to ``n eps cond_2(Z)`` per line (Golub & Van Loan sec. 3.5), in normalised
    residuals divided by ``std`` (log-magnitude; real and imaginary parts for complex); plus
    the solver's stopping step ``xtol (xtol + ||theta||)`` (trust-region ``xtol`` test)."""
    m = res.models()[target.model]
    w = 2 * np.pi * target.frf.freq[target.lines]
    cond = np.linalg.cond(m.dynamic_stiffness(w))
    n_entries = len(target.frf.outputs) * len(target.frf.inputs)
    per = np.repeat(m.n_dof * EPS * cond / target.std, n_entries)
    if target.kind == "complex":
        per = np.concatenate([per, per])
    theta = np.log(list(res.values.values()))
    return (10 * np.linalg.norm(per) / res.singular_values.min()
            + xtol * (xtol + np.linalg.norm(theta)))


# ============================================================================ exact recovery
def test_perturbed_network_recovered_from_exact_frequencies():
    fam = two_configurations()
    true = fam.defaults()
    targets = [ModalTarget(m.normal_modes()[0], model=k) for k, m in fam.models().items()]
    res = update(fam, targets, perturbed(fam, stiffness_names(fam)))
    assert res.success
    err = max(abs(math.log(res.values[n] / true[n])) for n in res.names)
    tol = modal_tolerance(res, targets)
    assert tol < 1e-6  # the 1e-6 is within reach of this conditioning
    assert err < tol, (err, tol)
    assert max(abs(v / true[n] - 1) for n, v in res.start.items()) == pytest.approx(0.3)
    t = res.table()
    assert list(t.index) == res.names and (t["at_bound"] == "").all()
    modes = res.table("modes")
    assert len(modes) == 12 and np.abs(modes["difference_pct"]).max() < 1e-6
    assert np.abs(modes["start_difference_pct"]).max() > 1.0
    assert res.identifiability()["determined"].all()


def test_perturbed_network_recovered_with_mac_pairing_and_masses():
    """Shapes given: modes paired by MAC; masses and stiffnesses updated together (one mass
    known, which fixes the scale that frequencies alone cannot)."""
    fam = two_configurations()
    true = fam.defaults()
    targets = []
    for key, m in fam.models().items():
        f, phi = m.normal_modes()
        targets.append(ModalTarget(f, model=key, shapes=phi, labels=m.labels,
                                   min_mac=0.3))
    names = ["m1", "m3", "k0_1", "k1_2", "k2_3", "k3_4", "k4_5", "g0"]
    res = update(fam, targets, perturbed(fam, names))
    err = max(abs(math.log(res.values[n] / true[n])) for n in names)
    tol = modal_tolerance(res, targets)
    assert tol < 1e-6
    assert err < tol, (err, tol)
    assert np.nanmin(res.table("modes")["mac"]) > 1 - 1e-9


def test_mac_threshold_is_judged_at_the_solution():
    """From a +-30 % start the close modes (51.5, 54.1, 58.9 Hz) are rotated: the best start
    MAC of one target is 0.34 < min_mac 0.5. The assignment pairs them anyway, and the
    solution (MAC 1) is the truth; before, the start was refused."""
    from fbslab.updating import _Problem

    fam = two_configurations()
    true = fam.defaults()
    names = stiffness_names(fam)
    targets = []
    for key, m in fam.models().items():
        f, phi = m.normal_modes()
        targets.append(ModalTarget(f, model=key, shapes=phi, labels=m.labels))
    rng = np.random.default_rng([23, 15])  # the benchmark's start of seed 23
    start = [Parameter(n, true[n] * math.exp(rng.uniform(math.log(0.7), math.log(1.3))))
             for n in names]
    ev = _Problem(fam, start, targets).evaluate(np.log([p.start for p in start]))
    assert min(np.nanmin(i["mac"]) for i in ev["modal"]) < 0.5
    res = update(fam, targets, start)
    err = max(abs(math.log(res.values[n] / true[n])) for n in names)
    assert err < modal_tolerance(res, targets) < 1e-6
    assert res.table("modes")["mac"].min() > 1 - 1e-9


def test_network_recovered_from_exact_frfs():
    fam = network_family(MASSES, [(*s, 2.0) for s in SPRINGS], GROUND)
    true = fam.defaults()
    model = fam.models()["model"]
    f = np.linspace(5, 80, 151)
    frf = model.frf(f, outputs=["x0", "x3", "x5"], inputs=["x0", "x5"])
    names = stiffness_names(fam)
    # FRF residuals have a narrow basin (a resonance must overlap its target peak): from
    # +-30 % the log-magnitude fit stalls in a local minimum, so start nearer, as after a
    # frequency update: +-10 % (log-magnitude), +-5 % (complex, also phase-sensitive).
    for kind, fac in (("log-magnitude", 0.1), ("complex", 0.05)):
        target = FRFTarget(frf, kind=kind, std=0.01)
        res = update(fam, [target], perturbed(fam, names, fac))
        err = max(abs(math.log(res.values[n] / true[n])) for n in names)
        tol = frf_tolerance(res, target)
        assert tol < 1e-6
        assert err < tol, (kind, err, tol)
        row = res.table("frf").iloc[0]
        assert row["rms"] < 1e-6 * row["start_rms"]


def test_network_recovered_from_exact_frfs_from_30_percent():
    """From +-30 % the FRF residuals alone stall in a local minimum (measured: the
    log-magnitude fit ends 10 % off, the first mode stuck 0.3 Hz low); with the frequency
    stage (``frf_start="modes"``: the FRFs' fitted modes first, under a 30 % prior) both kinds
    come back to round-off, from either side."""
    fam = network_family(MASSES, [(*s, 2.0) for s in SPRINGS], GROUND)
    true = fam.defaults()
    model = fam.models()["model"]
    frf = model.frf(np.linspace(5, 80, 151), outputs=["x0", "x3", "x5"], inputs=["x0", "x5"])
    names = stiffness_names(fam)
    plus = perturbed(fam, names, 0.3)
    minus = [Parameter(p.name, true[p.name] ** 2 / p.start) for p in plus]  # the mirror
    for kind, start in (("log-magnitude", plus), ("complex", minus)):
        target = FRFTarget(frf, kind=kind, std=0.01)
        res = update(fam, [target], start, frf_start="modes")
        assert res.pre_update is not None and len(res.pre_update.modes) == 6
        err = max(abs(math.log(res.values[n] / true[n])) for n in names)
        tol = frf_tolerance(res, target)
        assert max(abs(math.log(p.start / true[p.name])) for p in start) > 0.26
        assert err < tol < 1e-6, (kind, err, tol)
    with pytest.raises(ValidationError, match="frf_start"):
        update(fam, [target], start, frf_start="peaks")


# ============================================================================ noisy targets
@pytest.mark.slow
def test_standard_errors_cover_the_truth_over_40_seeds():
    """Exact frequencies plus Gaussian noise of std 0.1 % (stated to the updater): the truth
    lies within 2 reported standard errors in >= 90 % of (seed, parameter) cases (the
    Gauss-Newton covariance is exact for a linear problem: 95.4 % expected), and the spread of
    the estimates over the seeds agrees with the reported errors."""
    fam = two_configurations()
    true = fam.defaults()
    names = stiffness_names(fam)
    exact = {k: m.normal_modes()[0] for k, m in fam.models().items()}
    inside, z = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        targets = []
        for key, f in exact.items():
            sd = 1e-3 * f
            targets.append(ModalTarget(f + sd * rng.standard_normal(f.size), std_hz=sd,
                                       model=key))
        res = update(fam, targets, perturbed(fam, names))
        assert res.success
        for n in names:
            zz = (res.values[n] - true[n]) / res.std[n]
            z.append(zz)
            inside.append(abs(zz) < 2)
    assert np.mean(inside) >= 0.90, np.mean(inside)
    assert 0.7 < np.std(z) < 1.4, np.std(z)


def test_standard_errors_cover_the_truth_fast():
    """The same on 8 seeds (a quick guard; the 40-seed version is marked slow)."""
    fam = two_configurations()
    true = fam.defaults()
    names = stiffness_names(fam)
    exact = {k: m.normal_modes()[0] for k, m in fam.models().items()}
    inside = []
    for seed in range(100, 108):
        rng = np.random.default_rng(seed)
        targets = [ModalTarget(f + 1e-3 * f * rng.standard_normal(f.size), std_hz=1e-3 * f,
                               model=k) for k, f in exact.items()]
        res = update(fam, targets, [Parameter(n, true[n]) for n in names])
        inside += [abs(res.values[n] - true[n]) < 2 * res.std[n] for n in names]
    assert np.mean(inside) >= 0.85


# ------------------------------------------------------------- modes fitted to noisy FRFs
SMALL = dict(masses=[1.0, 1.4, 0.8], springs=[(0, 1, 3e4), (1, 2, 5e4)],
             ground=[(0, 8e4), (2, 2e4)])


def small_family() -> ModelFamily:
    base = network_family(SMALL["masses"], SMALL["springs"], SMALL["ground"])

    def build(values):
        m = base.models(values)["model"]
        return {"base": m, "added": m.with_element(["x2"], M=[[0.5]])}

    return ModelFamily(build, list(base.parameters.values()), name="network")


def fitted_targets(seed, noise=0.01, pairing="mac"):
    """The 'real' networks (classical 2 % damping: the fitted undamped frequencies are the
    eigenfrequencies of (K, M), the model form is exact), FRFs measured with 1 % RMS noise
    (receptance, all DOFs, force at DOF 0), modes fitted by fbslab.modal.fit with their own
    standard errors (the same experiment as benchmarks/updating_coverage.py, case three)."""
    from fbslab import virtual
    from fbslab.modal import fit
    from fbslab.models import spring_network

    m = list(SMALL["masses"])
    madd = [*m[:2], m[2] + 0.5]
    freq = virtual.frequency_grid(0.0, 70.0, 0.1)
    out = []
    for key, ms in (("base", m), ("added", madd)):
        net = spring_network(ms, SMALL["springs"], ground=SMALL["ground"], damping_ratio=0.02,
                             name=f"network {key}")
        H = virtual.measure(net, freq, outputs=net.labels, inputs=["x0"],
                            noise=virtual.RelativeRMSNoise(noise), seed=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            mm = fit(H, band=(2.0, 68.0))
        out.append(ModalTarget.from_modal_model(mm, key, pairing=pairing))
    return out


def fitted_z_scores(seeds):
    fam = small_family()
    true = fam.defaults()
    names = stiffness_names(fam)
    z, red = [], []
    for seed in seeds:
        targets = fitted_targets(seed)
        rng = np.random.default_rng([seed, 15])
        start = [Parameter(n, true[n] * math.exp(rng.uniform(math.log(0.7), math.log(1.3))))
                 for n in names]
        res = update(fam, targets, start)
        assert res.success and res.dof == 2
        assert np.nanmin(res.table("modes")["mac"]) > 0.99  # MAC pairing with fitted shapes
        z += [math.log(res.values[n] / true[n]) / (res.std[n] / res.values[n]) for n in names]
        red.append(res.reduced_chi2)
    return np.array(z), np.array(red)


def test_fitted_modes_cover_the_truth_fast():
    """Updating from modes fitted to 1 % noisy FRFs, weighted by the fit's standard errors:
    3 seeds x 4 stiffnesses (a guard; the 30-seed version below, 100 seeds in the
    benchmark). With correct errors each |z| < 2 has probability 0.954, and 9 or fewer of
    12 (binomial) 1.5 %; errors too small by 2x (|z| < 2 with probability 0.68) fail this
    with probability 0.79."""
    z, red = fitted_z_scores(range(200, 203))
    assert np.all(np.isfinite(z))
    assert np.sum(np.abs(z) < 2) >= 10, z
    assert np.all(np.abs(z) < 4), z


@pytest.mark.slow
def test_fitted_modes_cover_the_truth_30_seeds():
    """The issue's criterion on 30 seeds x 4 stiffnesses: truth within 2 reported std in
    >= 90 %; the z-scores are standard (std within [0.75, 1.3]: the 95 % range of the sample
    std of 120 standard normal values, widened for the correlation within a seed), and the
    mean reduced chi-square of the 60 degrees of freedom is 1 within [0.5, 1.6] (its std is
    sqrt(2 / 60) = 0.18)."""
    z, red = fitted_z_scores(range(30))
    assert np.mean(np.abs(z) < 2) >= 0.90, np.mean(np.abs(z) < 2)
    assert 0.75 < np.std(z) < 1.3, np.std(z)
    assert 0.5 < np.mean(red) < 1.6, np.mean(red)


def test_reduced_chi_square_and_scaled_covariance():
    """chi2 is the sum of the squared normalised residuals, its p-value that of chi2(dof);
    ``scale_covariance=True`` multiplies the covariance by the reduced chi-square (Birge)."""
    import scipy.stats

    fam = two_configurations()
    true = fam.defaults()
    rng = np.random.default_rng(3)
    targets = []
    for key, m in fam.models().items():
        f = m.normal_modes()[0]
        targets.append(ModalTarget(f * (1 + 1e-3 * rng.standard_normal(f.size)),
                                   std_hz=1e-3 * f, model=key))
    start = [Parameter(n, true[n]) for n in stiffness_names(fam)]
    res = update(fam, targets, start)
    scaled = update(fam, targets, start, scale_covariance=True)
    norm = res.table("modes")["normalised"].to_numpy()
    assert res.dof == 12 - 8 and not res.covariance_scaled and scaled.covariance_scaled
    assert res.chi2 == pytest.approx(np.sum(norm**2), rel=1e-12)
    assert res.reduced_chi2 == pytest.approx(res.chi2 / 4, rel=1e-12)
    assert res.chi2_p_value == pytest.approx(scipy.stats.chi2.sf(res.chi2, 4), rel=1e-12)
    for n in res.names:
        assert scaled.std[n] == pytest.approx(res.std[n] * math.sqrt(res.reduced_chi2),
                                              rel=1e-9)
    # no degree of freedom left: reported as NaN, the covariance is not scaled
    one = update(fam, [ModalTarget(targets[0].frequencies_hz[:1], std_hz=0.01, model="base")],
                 ["g0"], scale_covariance=True)
    assert one.dof == 0 and math.isnan(one.reduced_chi2) and not one.covariance_scaled


def test_model_form_error_adds_in_quadrature():
    """One oscillator, k free, m known: std(ln k) = 2 std(f) / f exactly (linear in ln k);
    a model-form error of relative std s adds in quadrature: 2 sqrt(0.01^2 + s^2)."""
    fam = network_family([2.0], [], [(0, 8e4)])
    f0 = fam.models()["model"].normal_modes()[0]
    for s in (0.0, 0.03):
        t = ModalTarget(f0, std_hz=0.01 * f0, model_rel_std=s)
        res = update(fam, [t], ["g0"])
        assert res.std["g0"] / res.values["g0"] == pytest.approx(2 * math.hypot(0.01, s),
                                                                 rel=1e-9)
        assert res.table("modes")["std_hz"].iloc[0] == pytest.approx(
            math.hypot(0.01, s) * f0[0], rel=1e-12)
    with pytest.raises(ValidationError, match="model_rel_std"):
        ModalTarget(f0, model_rel_std=-0.1)


def test_fitted_modes_target_bad_input_is_named():
    from fbslab.modal import ModalModel

    poles = np.array([-1.0 + 100j, -2.0 + 300j])
    mm = ModalModel(poles, np.ones((1, 1, 2)), np.zeros((1, 1)), np.zeros((1, 1, 1)),
                    ("x0",), ("x0",), (1.0, 60.0))
    with pytest.raises(ValidationError, match="no standard error"):
        ModalTarget.from_modal_model(mm)  # not estimated
    t = ModalTarget.from_modal_model(mm, std_hz=0.01, modes=[1])
    assert t.frequencies_hz == pytest.approx([abs(poles[1]) / (2 * np.pi)])
    with pytest.raises(ValidationError, match="modes must index"):
        ModalTarget.from_modal_model(mm, std_hz=0.01, modes=[2])


def test_prior_is_a_tikhonov_term():
    """One oscillator, m and k free, one frequency: only k/m is determined (the
    identifiability report says so); a prior of relative std s on m makes the problem
    regular and gives std(ln k)^2 = s^2 + (2 sigma_f / f)^2 exactly (linear in ln p)."""
    fam = network_family([2.0], [], [(0, 8e4)])
    f0 = fam.models()["model"].normal_modes()[0]
    t = ModalTarget(f0, rel_std=0.01)
    free = update(fam, [t], ["m0", "g0"])
    ident = free.identifiability()
    bad = ident[~ident["determined"]]
    assert len(bad) == 1
    assert "ln m0" in bad["combination"].iloc[0] and "ln g0" in bad["combination"].iloc[0]
    good = ident[ident["determined"]].iloc[0]
    # d ln f = (d ln k - d ln m) / 2: the unit direction (ln k - ln m) / sqrt(2) has the std
    # 2 (sigma_f / f) / sqrt(2)
    assert good["std_ln"] == pytest.approx(0.02 / math.sqrt(2), rel=1e-9)
    s = 0.05
    res = update(fam, [t], [Parameter("m0", 2.0, prior_std=s), Parameter("g0", 8e4)])
    std_ln_k = res.std["g0"] / res.values["g0"]
    assert std_ln_k == pytest.approx(math.hypot(s, 0.02), rel=1e-9)
    assert res.correlation[0, 1] == pytest.approx(s / math.hypot(s, 0.02), rel=1e-9)


# ============================================================================ sensitivities
def _fd_eigenvalues(problem, theta, i, key, h=1e-4):
    """Central difference of the eigenvalues themselves (reference only)."""
    out = []
    for sgn in (+1, -1):
        th = theta.copy()
        th[i] += sgn * h
        m = problem.models(th)[key]
        out.append(np.sort(np.linalg.eigvals(np.linalg.solve(m.M, m.K)).real))
    return (out[0] - out[1]) / (2 * h)


@pytest.mark.parametrize("case", ["network", "reducer"])
def test_exact_sensitivities_against_finite_differences(case):
    if case == "network":
        fam = network_family(MASSES, SPRINGS, GROUND)
        pars = [Parameter(n, v) for n, v in fam.defaults().items()]
        key = "model"
    else:
        names = ["mass.pinion", "inertia.wheel", "stiffness.mesh", "stiffness.bearing"]
        fam = reducer_family(names, systems=("A",))
        pars = list(fam.parameters.values())
        # a parameter entering non-linearly: the module (radii, base radii, inertias)
        p0 = reducer.load_parameters()
        fam = reducer_family([*names, "gear.module"], p0, systems=("A",))
        pars = [*pars, Parameter("gear.module", 3e-3, linear=False)]
        key = "A"
    t = ModalTarget([1.0], model=key)  # unused: the sensitivities are taken directly
    prob = _Problem(fam, pars, [t])
    theta = np.log([p.start for p in pars])
    models = prob.models(theta)
    dK, dM, _ = prob._derivatives(theta, models)[key]
    m = models[key]
    import scipy.linalg as sla

    lam, phi = sla.eigh(m.K, m.M)
    exact = eigen_sensitivities(phi, lam, dK, dM)  # (n_modes, n_params), d lambda / d ln p
    for i in range(len(pars)):
        fd = _fd_eigenvalues(prob, theta, i, key)
        # FD truncation O(h^2) and round-off eps |lambda| / h: 1e-6 of the largest eigenvalue
        scale = np.abs(lam).max()
        el = lam > 1e-9 * scale
        np.testing.assert_allclose(exact[el, i], fd[el], rtol=1e-5, atol=1e-6 * scale)


def test_frf_jacobian_against_finite_differences():
    fam = network_family(MASSES, [(*s, 3.0) for s in SPRINGS], GROUND)
    model = fam.models()["model"]
    frf = model.frf(np.linspace(10, 70, 13), outputs=["x1", "x4"], inputs=["x0"])
    for kind in ("log-magnitude", "complex"):
        t = FRFTarget(frf, kind=kind, std=0.02)
        pars = [Parameter(n, v * 1.1) for n, v in fam.defaults().items()]
        prob = _Problem(fam, pars, [t])
        theta = np.log([p.start for p in pars])
        J = prob.evaluate(theta)["J"]
        h = 1e-6
        for i in range(theta.size):
            tp, tm = theta.copy(), theta.copy()
            tp[i] += h
            tm[i] -= h
            fd = (prob.evaluate(tp, jacobian=False)["r"]
                  - prob.evaluate(tm, jacobian=False)["r"]) / (2 * h)
            np.testing.assert_allclose(J[:, i], fd, rtol=1e-5,
                                       atol=1e-6 * np.abs(J).max())


# ============================================================================ bad input
def test_target_mode_without_a_model_mode_is_named():
    fam = network_family(MASSES, SPRINGS, GROUND)
    f = fam.models()["model"].normal_modes()[0]
    with pytest.raises(ValidationError, match=r"mode 7 \(99 Hz\): no model mode pairs"):
        update(fam, [ModalTarget([*f, 99.0])], ["k0_1"])
    m = fam.models()["model"]
    shapes = np.zeros((m.n_dof, 1))
    shapes[0] = 1.0  # a shape no model mode resembles much
    shapes[1] = -1.0
    shapes[2] = 1.0
    shapes[3] = -1.0
    with pytest.raises(ValidationError, match=r"mode 1 .*no model mode pairs.*MAC"):
        update(fam, [ModalTarget([f[0]], shapes=shapes, labels=m.labels, min_mac=0.99)],
               ["k0_1"])
    with pytest.raises(ValidationError, match="no model 'nope'"):
        update(fam, [ModalTarget(f, model="nope")], ["k0_1"])


def test_unknown_parameter_is_named():
    fam = network_family(MASSES, SPRINGS, GROUND)
    f = fam.models()["model"].normal_modes()[0]
    with pytest.raises(ValidationError, match="'k9_9'"):
        update(fam, [ModalTarget(f)], ["k9_9"])
    with pytest.raises(ValidationError, match="'k7_7'"):
        update(fam, [ModalTarget(f)], [Parameter("k7_7", 1.0)])
    with pytest.raises(ValidationError, match="'stiffness.mesh_'"):
        reducer_family(["stiffness.mesh_"])
    with pytest.raises(ValidationError, match="'inertia.flywheel'"):
        reducer_values({"inertia.flywheel": 1.0})
    # optional reducer keys (derived when absent) and per-subsystem keys are known
    p = reducer_values({"inertia.pinion": 2e-3, "subsystem.B.stiffness.bearing": 2e8})
    assert p["inertia"]["pinion"] == 2e-3
    assert reducer.derived_parameters(p, "B")["k_bearing"] == 2e8


def test_bounds_excluding_the_start_are_named():
    with pytest.raises(ConfigError, match=r"'g0'.*exclude the start"):
        Parameter("g0", 8e4, lower=1e5, upper=1e6)
    with pytest.raises(ConfigError, match=r"'g0'.*lower < upper"):
        Parameter("g0", 8e4, lower=1e6, upper=1e5)
    with pytest.raises(ConfigError, match=r"'m0'.*start"):
        Parameter("m0", -1.0)
    fam = network_family(MASSES, SPRINGS, GROUND)
    with pytest.raises(ConfigError, match=r"'k0_1'.*exclude the start"):
        fam.select(["k0_1"], k0_1={"upper": 1e3})


def test_bounds_are_respected_and_reported():
    fam = two_configurations()
    true = fam.defaults()
    targets = [ModalTarget(m.normal_modes()[0], model=k) for k, m in fam.models().items()]
    pars = [Parameter(n, true[n] * 0.8, upper=true[n] * 0.9) if n == "g0"
            else Parameter(n, true[n]) for n in stiffness_names(fam)]
    res = update(fam, targets, pars)
    assert res.values["g0"] <= true["g0"] * 0.9 * (1 + 1e-12)
    assert res.at_bound["g0"] == "upper" and math.isnan(res.std["g0"])


# ============================================================================ the paper
def test_updated_parameter_set_reproduces_table3():
    """reducer_updated.toml: every nonzero mode of Table 3 (A, B, AB) within 1 %."""
    t = studies.table3_modes(studies.updated_parameters())
    assert list(t["paper_hz"][t["system"] == "AB"]) == studies.PAPER["table3"]["AB"]
    nz = t["paper_hz"] > 0
    assert np.abs(t.loc[nz, "difference_pct"]).max() < 1.0
    assert t.loc[~nz, "fbslab_hz"].eq(0).all()
    # the bearing modes are sqrt(k_bearing / m) exactly
    d = reducer.derived_parameters(studies.updated_parameters())
    fb = t.loc[t["kind"] == "bearing", "fbslab_hz"].to_numpy()
    expect = [np.sqrt(d["k_bearing"] / d[m]) / (2 * np.pi) for m in ("m_w", "m_p")]
    assert np.all(np.min(np.abs(fb[:, None] - np.array(expect)[None]), axis=1) < 1e-9 * fb)


def test_updating_to_table3_from_the_default_gives_the_saved_set():
    res = studies.update_table3(physical=False)
    saved = studies.updated_parameters()
    from fbslab.updating import _reducer_start

    for n in studies.UPDATE_NAMES:  # saved with 6 digits
        assert res.values[n] == pytest.approx(_reducer_start(saved, n), rel=1e-5), n
    assert np.abs(res.table("modes")["difference_pct"].dropna()).max() < 1.0


def test_physical_bounds_cannot_reach_table3():
    """The proof (Rayleigh's monotonicity): within the physical bounds A's 7th mode cannot
    fall below 2800 Hz (paper 1950 Hz); and the best physical fit lies near that floor."""
    floor = studies.table3_floor()
    a7 = floor[(floor["system"] == "A") & (floor["rank"] == 7)].iloc[0]
    assert a7["floor_hz"] > 1.05 * 1950 and a7["floor_excess_pct"] > 40
    # the floor is a true lower bound: a random set within the bounds (I_c below its cap)
    rng = np.random.default_rng(7)
    b = studies.physical_bounds()
    for _ in range(5):
        vals = {n: float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
                for n, (lo, hi, _) in b.items()}
        vals["inertia.coupling"] = min(vals["inertia.coupling"], a7["coupling_inertia_max"])
        f = np.sort(reducer.stage(reducer_values(vals), "A").normal_modes()[0])
        assert f[6] >= a7["floor_hz"] * (1 - 1e-9)
    res = studies.update_table3(physical=True)
    a = res.table("modes")
    top = a[(a["target"] == "A") & (a["mode"] == 7)].iloc[0]
    assert a7["floor_hz"] * (1 - 1e-9) <= top["model_hz"] < 1.01 * a7["floor_hz"]
    assert set(res.table()["at_bound"]) >= {"upper", "lower"}


def test_pairing_by_kind():
    """The reducer's modes by kind: exactly one bearing mode per gear centre, at
    sqrt(k_bearing / m); a target claiming more bearing modes than the model has is named."""
    from fbslab.updating import pair_by_kind, reducer_mode_kinds

    A = reducer.stage(None, "A")
    f, phi = A.normal_modes()
    el = f > 1e-6 * f.max()
    kinds = reducer_mode_kinds(A, phi[:, el])
    d = reducer.derived_parameters(reducer.load_parameters())
    expect = sorted(np.sqrt(d["k_bearing"] / np.array([d["m_w"], d["m_p"]])) / (2 * np.pi))
    np.testing.assert_allclose(f[el][kinds == "bearing"], expect, rtol=1e-9)
    fam = reducer_family(["stiffness.mesh"], systems=("A",))
    bad = ModalTarget([0, 530, 650, 790, 970, 1110, 1950, 33628], model="A",
                      pairing=pair_by_kind(["mesh", "bearing", "bearing", "bearing", "mesh",
                                            "mesh", "mesh"], reducer_mode_kinds))
    with pytest.raises(ValidationError, match=r"mode 5 \(970 Hz\): no model mode pairs"):
        update(fam, [bad])
