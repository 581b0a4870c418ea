"""Model updating (fbslab.updating): exact recovery, coverage of the standard errors, exact
sensitivities, identifiability, bad input, and the paper's Table 3 by updating."""

import math

import numpy as np
import pytest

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


# ============================================================================ exact recovery
def test_perturbed_network_recovered_from_exact_frequencies():
    fam = two_configurations()
    true = fam.defaults()
    targets = [ModalTarget(m.normal_modes()[0], model=k) for k, m in fam.models().items()]
    res = update(fam, targets, perturbed(fam, stiffness_names(fam)))
    assert res.success
    err = max(abs(res.values[n] / true[n] - 1) for n in res.names)
    assert err < 1e-6, err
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
    err = max(abs(res.values[n] / true[n] - 1) for n in names)
    assert err < 1e-6, err
    assert np.nanmin(res.table("modes")["mac"]) > 1 - 1e-9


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
        res = update(fam, [FRFTarget(frf, kind=kind, std=0.01)], perturbed(fam, names, fac))
        err = max(abs(res.values[n] / true[n] - 1) for n in names)
        assert err < 1e-6, (kind, err)
        row = res.table("frf").iloc[0]
        assert row["rms"] < 1e-6 * row["start_rms"]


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
