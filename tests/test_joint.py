"""Joint identification against exact references.

References: the reducer's full model (``reducer.full_model``, built directly, not by assembly)
and random spring-mass networks assembled with ``fbslab.models.assemble``, both synthesised
exactly by ``LumpedModel.frf`` (direct inversion of the dynamic stiffness); the coupling
cross-check uses ``fbslab.coupling.couple`` (an independent LM-FBS implementation).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from fbslab import FRF, Joint, assemble, virtual
from fbslab.coupling import JointMatrix, couple
from fbslab.errors import (
    FbslabError,
    IllConditionedWarning,
    LabelError,
    SingularInterfaceError,
    ValidationError,
)
from fbslab.joint import (
    ALL_METHODS,
    METHODS,
    couple_interface,
    direct,
    identify_joint,
    noise_variance,
    prepare,
)
from fbslab.models import joined_networks, random_network, reducer

RED_FREQ = np.arange(8.0, 4000.0 + 1, 8.0)     # Hz, above 0 (free subsystems)
NET_FREQ = np.arange(0.5, 300.0 + 1e-9, 0.5)


# ============================================================================ cases
def reducer_case(coupling: str, k_theta: float | None = None):
    over = {}
    if k_theta is not None:
        over = {"coupling": {"kramer": {"k_theta": k_theta, "c_theta": 5e-6 * k_theta}}}
    return reducer.joint_case(reducer.load_parameters(overrides=over), coupling)


def exact(case, freq, internal: bool = False):
    """Exact FRFs: coupled (interface, or all DOFs), subsystems (responses at the interface or
    at all DOFs, excitation at the interface)."""
    A, B, F, J = case
    a, b = [j.a for j in J], [j.b for j in J]
    if internal:
        return F.frf(freq), A.frf(freq, None, a), B.frf(freq, None, b)
    return F.frf(freq, a + b, a + b), A.frf(freq, a, a), B.frf(freq, b, b)


def noisy(case, freq, seed, level=0.01, quantity="accelerance"):
    A, B, F, J = case
    a, b = [j.a for j in J], [j.b for j in J]
    noise = virtual.RelativeRMSNoise(level)
    return (virtual.measure(F, freq, a + b, a + b, noise, seed=seed, quantity=quantity),
            virtual.measure(A, freq, a, a, noise, seed=seed, quantity=quantity),
            virtual.measure(B, freq, b, b, noise, seed=seed, quantity=quantity))


def pairs_of(J):
    return [(j.a, j.b) for j in J]


def rel(x, y):
    return np.max(np.abs(np.asarray(x) / np.asarray(y) - 1))


def quiet(fn, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        return fn(*a, **kw)


# ============================================================================ noise-free
@pytest.mark.parametrize("coupling", ["kramer", "nelson-crandall"])
@pytest.mark.parametrize("method", ALL_METHODS)
def test_reducer_noise_free_every_method(coupling, method):
    case = reducer_case(coupling)
    J = case[3]
    YC, YA, YB = exact(case, RED_FREQ)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J), method=method)
    assert rel(est.k, [j.k for j in J]) < 1e-6
    assert rel(est.c, [j.c for j in J]) < 1e-4
    # line by line too: the direct Z_J is the exact k + i w c on every usable line
    w = 2 * np.pi * est.freq
    Zt = np.array([j.k for j in J])[None] + 1j * w[:, None] * np.array([j.c for j in J])[None]
    Zd = est.Z[:, np.arange(len(J)), np.arange(len(J))]
    ok = np.isfinite(Zd)
    assert ok.mean() > 0.95
    assert np.max(np.abs(Zd[ok] - Zt[ok]) / np.abs(Zt[ok])) < 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("method", ALL_METHODS)
def test_networks_noise_free_every_method(seed, method):
    case = joined_networks(6, seed=seed)
    J = case[3]
    YC, YA, YB = exact(case, NET_FREQ, internal=method == "extended")
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J), method=method)
    assert rel(est.k, [j.k for j in J]) < 1e-6
    assert rel(est.c, [j.c for j in J]) < 1e-4


def test_kcm_model_recovers_a_joint_inertance():
    rng = np.random.default_rng(5)
    A, B = random_network(5, seed=rng, prefix="A."), random_network(5, seed=rng, prefix="B.")
    J = [Joint("A.1", "B.3", k=4e4, c=2.0, m=0.05), Joint("A.4", "B.0", k=7e4, c=1.0, m=0.02)]
    case = (A, B, assemble([A, B], joints=J), J)
    YC, YA, YB = exact(case, NET_FREQ)
    for method in ("in-situ", "forward"):
        est = quiet(identify_joint, YC, [YA, YB], pairs_of(J), method=method, model="kcm")
        assert rel(est.values["k"], [4e4, 7e4]) < 1e-6
        assert rel(est.values["c"], [2.0, 1.0]) < 1e-4
        assert rel(est.values["m"], [0.05, 0.02]) < 1e-4


def test_hysteretic_model_against_lm_fbs_coupling():
    """A structural-damping joint Z = k (1 + i eta), coupled by fbslab.coupling.couple."""
    rng = np.random.default_rng(6)
    A, B = random_network(5, seed=rng, prefix="A."), random_network(5, seed=rng, prefix="B.")
    a, b = ["A.0", "A.2"], ["B.1", "B.4"]
    k, eta = np.array([3e4, 6e4]), np.array([0.02, 0.05])
    YA, YB = A.frf(NET_FREQ, a, a), B.frf(NET_FREQ, b, b)
    Z = np.broadcast_to(np.diag(k * (1 + 1j * eta)), (NET_FREQ.size, 2, 2)).copy()
    YC = couple([YA, YB], [JointMatrix(a, b, Z=Z)])
    for method in METHODS[:3] + ("forward",):
        est = quiet(identify_joint, YC, [YA, YB], list(zip(a, b)), method=method,
                    model="hysteretic")
        assert rel(est.values["k"], k) < 1e-6
        assert rel(est.values["eta"], eta) < 1e-4


def test_full_joint_matrix():
    """Two pairs coupled through a full (non-diagonal) stiffness and damping matrix."""
    rng = np.random.default_rng(7)
    A, B = random_network(5, seed=rng, prefix="A."), random_network(5, seed=rng, prefix="B.")
    K = np.array([[6e4, -1.5e4], [-1.5e4, 4e4]])
    C = np.array([[3.0, 0.8], [0.8, 2.0]])
    a, b = ["A.1", "A.3"], ["B.0", "B.2"]
    Bm = np.concatenate([np.eye(2), -np.eye(2)], axis=1)
    AB = assemble([A, B]).with_element(a + b, K=Bm.T @ K @ Bm, C=Bm.T @ C @ Bm)
    YC = AB.frf(NET_FREQ, a + b, a + b)
    YA, YB = A.frf(NET_FREQ, a, a), B.frf(NET_FREQ, b, b)
    for method in ("in-situ", "transfer", "decoupling", "forward"):
        est = quiet(identify_joint, YC, [YA, YB], list(zip(a, b)), method=method, full=True)
        assert np.max(np.abs(est.values["k"] - K)) < 1e-6 * 6e4
        assert np.max(np.abs(est.values["c"] - C)) < 1e-4 * 3.0
        assert est.to_dict()["K"][0][1] == pytest.approx(K[0, 1], rel=1e-6)


def test_couple_interface_matches_lm_fbs():
    rng = np.random.default_rng(8)
    A, B = random_network(4, seed=rng, prefix="A."), random_network(4, seed=rng, prefix="B.")
    a, b = ["A.0", "A.3"], ["B.1", "B.2"]
    YA, YB = A.frf(NET_FREQ[:40], a, a), B.frf(NET_FREQ[:40], b, b)
    K, Cm = np.array([[5e4, 1e4], [1e4, 3e4]]), np.array([[2.0, 0.3], [0.3, 1.0]])
    w = 2 * np.pi * NET_FREQ[:40]
    Z = K[None] + 1j * w[:, None, None] * Cm[None]
    Y = np.zeros((40, 4, 4), complex)
    Y[:, :2, :2], Y[:, 2:, 2:] = YA.data, YB.data
    ref = couple([YA, YB], [JointMatrix(a, b, K=K, C=Cm)], a + b, a + b).data
    assert np.max(np.abs(couple_interface(Y, Z) - ref)) < 1e-9 * np.max(np.abs(ref))


# ============================================================================ noise propagation
@pytest.mark.parametrize("method", METHODS)
def test_first_order_variance_matches_monte_carlo(method):
    """At small noise the propagated Var(Z_J) equals the Monte-Carlo variance."""
    case = joined_networks(6, seed=0)
    J = case[3]
    freq = NET_FREQ[100:106]
    YC, YA, YB = exact(case, freq, internal=method == "extended")
    level = 1e-5
    rng = np.random.default_rng(1)
    frfs = [YC, YA, YB]
    data0 = prepare(YC, [YA, YB], pairs_of(J), noise=level)
    d0 = quiet(direct, data0, method)
    samples = []
    for _ in range(160):
        noisy_frfs = []
        for frf in frfs:
            s = level * np.sqrt(np.mean(np.abs(frf.data) ** 2, axis=0))
            n = (rng.standard_normal(frf.shape) + 1j * rng.standard_normal(frf.shape)) / np.sqrt(2)
            noisy_frfs.append(frf.with_data(frf.data + s * n))
        d = prepare(noisy_frfs[0], noisy_frfs[1:], pairs_of(J), noise=level)
        samples.append(quiet(direct, d, method).Z)
    S = np.array(samples)
    mc = np.mean(np.abs(S - d0.Z[None]) ** 2, axis=0)
    idx = np.arange(len(J))
    ratio = mc[:, idx, idx] / d0.Z_var[:, idx, idx]
    assert np.all(np.abs(ratio - 1) < 0.3), ratio  # MC sd of the ratio ~ 8 %
    with pytest.warns(DeprecationWarning, match="Z_var"):  # the former name, one release
        assert d0.var is d0.Z_var


# ============================================================================ with noise
@pytest.mark.slow
def test_kramer_one_percent_noise_coverage():
    """1 % of each FRF's RMS on every FRF (accelerance), 12 seeds: k within 5 %, c within
    30 %, and the stated standard errors cover the true errors."""
    case = reducer_case("kramer")
    J = case[3]
    ek, ec, sk, sc = [], [], [], []
    for seed in range(12):
        YC, YA, YB = noisy(case, RED_FREQ, seed)
        est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
        ek.append(est.k[0] / J[0].k - 1)
        ec.append(est.c[0] / J[0].c - 1)
        sk.append(est.k_std[0] / J[0].k)
        sc.append(est.c_std[0] / J[0].c)
        if seed < 3:  # the direct methods meet the accuracy targets too
            for m in METHODS[:3]:
                d = quiet(identify_joint, YC, [YA, YB], pairs_of(J), method=m)
                assert abs(d.k[0] / J[0].k - 1) < 0.05 and abs(d.c[0] / J[0].c - 1) < 0.3
    ek, ec, sk, sc = map(np.array, (ek, ec, sk, sc))
    assert np.all(np.abs(ek) < 0.05) and np.all(np.abs(ec) < 0.3)
    assert np.mean(np.abs(ek) < 1.96 * sk) >= 10 / 12
    assert np.mean(np.abs(ec) < 1.96 * sc) >= 10 / 12
    # the error bars are not vacuous either: within a factor 3 of the actual scatter
    assert 1 / 3 < np.mean(sk) / np.sqrt(np.mean(ek**2)) < 3


@pytest.mark.slow
def test_network_one_percent_noise_forward():
    case = joined_networks(6, seed=2)
    J = case[3]
    kt, ct = np.array([j.k for j in J]), np.array([j.c for j in J])
    freq = np.arange(0.5, 200.0 + 1e-9, 0.5)
    for seed in range(2):
        YC, YA, YB = noisy(case, freq, seed, quantity="receptance")
        est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
        assert np.all(np.abs(est.k / kt - 1) < 0.05)
        assert np.all(np.abs(est.c / ct - 1) < 0.3)
        assert np.all(np.abs(est.k / kt - 1) < 4 * est.k_std / kt)
        assert est.info.residual_variance == pytest.approx(1.0, abs=0.15)


@pytest.mark.slow
def test_classical_updating_is_biased_and_overconfident_eiv_is_not():
    """Errors in variables: with noisy subsystem FRFs, model updating that takes them as
    exact gets damping biased with too-small error bars; the ML fit with nuisance does not."""
    case = joined_networks(6, seed=0)
    J = case[3]
    ct = np.array([j.c for j in J])
    freq = np.arange(0.5, 200.0 + 1e-9, 0.5)
    z0, z1 = [], []
    for seed in range(3):
        YC, YA, YB = noisy(case, freq, seed, quantity="receptance")
        e0 = quiet(identify_joint, YC, [YA, YB], pairs_of(J), eiv=False)
        e1 = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
        z0.append((e0.c - ct) / e0.c_std)
        z1.append((e1.c - ct) / e1.c_std)
    assert np.sqrt(np.mean(np.square(z1))) < 2.0
    assert np.sqrt(np.mean(np.square(z0))) > 2 * np.sqrt(np.mean(np.square(z1)))


def test_bootstrap_standard_errors():
    case = reducer_case("kramer")
    J = case[3]
    YC, YA, YB = noisy(case, RED_FREQ, 3)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J), errors="bootstrap", bootstrap=12,
                seed=1)
    bs = est.info.bootstrap
    assert bs.n == 12 and bs.failed == 0
    assert np.array_equal(est.k_std, bs.std["k"])
    prof = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
    assert 0.3 < est.k_std[0] / prof.k_std[0] < 3
    again = quiet(identify_joint, YC, [YA, YB], pairs_of(J), errors="bootstrap", bootstrap=12,
                  seed=1)
    assert np.array_equal(again.k_std, est.k_std)  # seeded


# ============================================================================ conditioning
def test_very_stiff_joint_is_flagged_line_by_line_and_bounded_by_forward():
    case = reducer_case("kramer", 1e7)
    J = case[3]
    YC, YA, YB = noisy(case, RED_FREQ, 0)
    with pytest.warns(IllConditionedWarning, match="not identifiable line by line"):
        d = identify_joint(YC, [YA, YB], pairs_of(J), method="in-situ")
    assert np.isinf(d.k_std[0])
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
    assert abs(est.k[0] / J[0].k - 1) < 4 * est.k_std[0] / J[0].k


def test_noise_dominated_subsystems_are_flagged():
    """1 % of the *receptance* RMS of a free-free stage: the rigid-body line dominates the RMS
    and the FRFs near the coupled modes are buried in noise."""
    case = reducer_case("kramer")
    YC, YA, YB = noisy(case, RED_FREQ, 0, quantity="receptance")
    with pytest.warns(IllConditionedWarning, match="noise-dominated"):
        identify_joint(YC, [YA, YB], pairs_of(case[3]))


def test_extended_interface_rank_deficiency_names_the_dofs():
    """Nelson-Crandall: the wheel centre's motion normal to the line of action is a bearing
    mode no internal DOF sees, so internal DOFs observe only 2 of (x2, y2, theta22)."""
    case = reducer_case("nelson-crandall")
    J = case[3]
    YC, YA, YB = exact(case, RED_FREQ, internal=True)
    with pytest.raises(SingularInterfaceError, match=r"A\.x2, A\.y2"):
        identify_joint(YC, [YA, YB], pairs_of(J), method="extended", use_interface=False)
    with pytest.warns(IllConditionedWarning, match=r"do not observe the interface DOF"):
        est = identify_joint(YC, [YA, YB], pairs_of(J), method="extended")
    assert rel(est.k, [j.k for j in J]) < 1e-6
    # Kramer: theta22 is seen through the shaft; internal DOFs alone suffice
    case = reducer_case("kramer")
    YC, YA, YB = exact(case, RED_FREQ, internal=True)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), method="extended",
                use_interface=False)
    assert rel(est.k, [case[3][0].k]) < 1e-6
    assert "A.theta22" not in est.info.direct["responses_A_side"]


def test_condition_numbers_reported():
    case = reducer_case("kramer")
    YC, YA, YB = exact(case, RED_FREQ)
    d = identify_joint(YC, [YA, YB], pairs_of(case[3]), method="in-situ")
    Yc = YC.data[(YC.freq >= d.band[0]) & (YC.freq <= d.band[1])]
    assert np.allclose(d.cond, np.linalg.cond(Yc), rtol=1e-8)
    out = d.to_dict()["condition"]
    assert out["max"] == pytest.approx(float(np.max(d.cond)))


# ============================================================================ band, noise, output
def test_band_is_respected_and_default_band_inside_data():
    case = reducer_case("kramer")
    YC, YA, YB = noisy(case, RED_FREQ, 1)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), band=(100.0, 2000.0))
    assert est.band[0] >= 100 and est.band[1] <= 2000
    assert est.info.band_source == "given"
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]))
    assert RED_FREQ[0] <= est.band[0] < est.band[1] <= RED_FREQ[-1]


def test_diagnostics_are_typed_and_the_dict_access_is_a_deprecated_alias():
    case = reducer_case("kramer")
    YC, YA, YB = noisy(case, RED_FREQ, 1)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), band=(100.0, 2000.0))
    info = est.info
    assert isinstance(info.forward.cost, float) and info.forward.dof > 0
    assert info.forward.n_lines == est.freq.size and info.bootstrap is None
    # the JSON form of every record is plain JSON, nested records included
    d = json.loads(json.dumps(info.forward.to_dict()))
    assert d["cost"] == pytest.approx(info.forward.cost) and d["eiv"] is True
    # the former dict interface, for one release: same values, a DeprecationWarning
    with pytest.warns(DeprecationWarning, match=r"\.band_source"):
        assert info["band_source"] == "given"
    with pytest.warns(DeprecationWarning):
        assert info.forward.get("dof") == info.forward.dof
    assert "converged" in info and "rank" not in info  # None: not applicable, as absent keys
    with pytest.raises(KeyError), pytest.warns(DeprecationWarning):
        info["no such key"]
    # to_dict of the estimate (JOINT.json) reads the typed fields
    out = est.to_dict()
    assert out["band_source"] == "given" and out["converged"] == info.converged
    assert "rank" not in out and "bootstrap" not in out


def test_noise_variance_sources():
    A = reducer_case("kramer")[0]
    f = RED_FREQ
    m = virtual.measure(A, f, ["A.theta22", "A.x2"], ["A.theta22"],
                        virtual.RelativeRMSNoise(0.02) + virtual.ProportionalNoise(0.01), seed=1,
                        dof_scale={"theta": 3.0})
    v, info = noise_variance(m)
    H = m.data
    expect = (0.02**2 * np.mean(np.abs(H) ** 2, axis=0) + 0.01**2 * np.abs(H) ** 2) * 9.0
    assert info["source"] == "provenance"
    assert np.allclose(v, expect, rtol=1e-12)
    v2, info2 = noise_variance(m, 0.05)
    assert info2["source"] == "given"
    assert np.allclose(v2, 0.05**2 * np.mean(np.abs(H) ** 2, axis=0))
    # data-based estimate of a noise floor on a smooth FRF: within 20 % of the truth
    B = joined_networks(6, seed=3)[1]
    y = virtual.measure(B, NET_FREQ, ["B.0"], ["B.0"], virtual.RelativeRMSNoise(0.01), seed=2)
    ve, infoe = noise_variance(y, "estimate")
    truth = 0.01**2 * np.mean(np.abs(B.frf(NET_FREQ, ["B.0"], ["B.0"]).data) ** 2)
    assert infoe["source"] == "estimated"
    assert ve[0, 0, 0] == pytest.approx(truth, rel=0.2)


def test_to_dict_is_strict_json_with_the_contract_keys():
    case = reducer_case("nelson-crandall")
    YC, YA, YB = noisy(case, RED_FREQ, 0)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), method="in-situ")
    d = json.loads(json.dumps(est.to_dict(), allow_nan=False))
    assert [(p["a"], p["b"]) for p in d["pairs"]] == pairs_of(case[3])
    for p in d["pairs"]:
        for key in ("k", "c", "k_std", "c_std"):
            assert isinstance(p[key], float)
    assert d["method"] == "in-situ" and len(d["band_hz"]) == 2


def test_plot_joint(tmp_path):
    from matplotlib.figure import Figure

    from fbslab.plot.joint import joint_figure, plot_joint

    case = reducer_case("nelson-crandall")
    YC, YA, YB = noisy(case, RED_FREQ, 0)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), method="in-situ")
    fig = joint_figure(est, truth=case[3])
    assert isinstance(fig, Figure) and len(fig.axes) == 6
    assert fig.axes[0].get_yscale() == "log"
    p = plot_joint(est, tmp_path / "joint.png", truth={"k": [j.k for j in case[3]],
                                                      "c": [j.c for j in case[3]]})
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValidationError):
        joint_figure(est, truth=case[3][:1])


# ============================================================================ bad input
def test_bad_input_raises_fbslab_errors():
    case = reducer_case("kramer")
    YC, YA, YB = exact(case, RED_FREQ)
    P = pairs_of(case[3])
    with pytest.raises(LabelError, match="A.nope"):
        identify_joint(YC, [YA, YB], [("A.nope", "B.theta31")])
    with pytest.raises(LabelError, match="both DOFs"):
        identify_joint(YC, [case[0].frf(RED_FREQ), YB], [("A.theta22", "A.x2")])
    with pytest.raises(ValidationError, match="outside the data"):
        identify_joint(YC, [YA, YB], P, band=(1.0, 9000.0))
    with pytest.raises(ValidationError, match="frequency axes differ"):
        identify_joint(YC, [YA, YB.select(band=(8.0, 2000.0))], P)
    with pytest.raises(LabelError, match="B.theta31"):
        identify_joint(YC.select(["A.theta22"], ["A.theta22"]), [YA, YB], P)
    with pytest.raises(ValidationError, match="method"):
        identify_joint(YC, [YA, YB], P, method="magic")
    with pytest.raises(ValidationError, match="model"):
        identify_joint(YC, [YA, YB], P, model="maxwell")
    with pytest.raises(ValidationError, match="pairs"):
        identify_joint(YC, [YA, YB], [])
    with pytest.raises(ValidationError):
        identify_joint(YC, YA, P)
    with pytest.raises(FbslabError):
        identify_joint(YC, [YA, YB], P, band=(100.0, 110.0))  # too few lines
    # the transfer method needs the coupled transfer block: a coupled FRF without it fails
    half = FRF(YC.freq, YC.block(["A.theta22"], ["A.theta22"]), ["A.theta22"], ["A.theta22"])
    with pytest.raises(LabelError, match="B.theta31"):
        identify_joint(half, [YA, YB], P, method="transfer")


def test_zero_hz_line_is_dropped():
    A, B, F, J = reducer_case("kramer")
    f = np.concatenate([[0.0], RED_FREQ])
    a, b = [J[0].a], [J[0].b]
    YA = FRF(f, np.concatenate([np.zeros((1, 1, 1)), A.frf(RED_FREQ, a, a).data]), a, a)
    YB = FRF(f, np.concatenate([np.zeros((1, 1, 1)), B.frf(RED_FREQ, b, b).data]), b, b)
    YC = FRF(f, np.concatenate([np.zeros((1, 2, 2)), F.frf(RED_FREQ, a + b, a + b).data]),
             a + b, a + b)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J), method="in-situ")
    assert est.freq[0] > 0 and rel(est.k, [J[0].k]) < 1e-6


def test_mobility_input_is_converted():
    case = reducer_case("kramer")
    YC, YA, YB = exact(case, RED_FREQ)
    est = quiet(identify_joint, YC.to("mobility"), [YA.to("accelerance"), YB], pairs_of(case[3]),
                method="transfer")
    assert rel(est.k, [case[3][0].k]) < 1e-6


# ============================================================================ honest error bars
SMALL_FREQ = np.arange(1.0, 200.0 + 1e-9, 2.0)   # 100 lines


def small_case(k: float, m: float = 0.0):
    """Two 4-DOF random networks joined at A.1=B.2 (stiffness k, inertance m) and at A.3=B.0
    (4e4 N/m, an easy joint); network springs 1e4-1e5 N/m."""
    rng = np.random.default_rng(3)
    A = random_network(4, seed=rng, prefix="A.")
    B = random_network(4, seed=rng, prefix="B.")
    J = [Joint("A.1", "B.2", k=k, c=1.0, m=m), Joint("A.3", "B.0", k=4e4, c=2.0)]
    return A, B, assemble([A, B], joints=J), J


def small_measure(case, level: float, seed: int = 0):
    A, B, AB, J = case
    a, b = [j.a for j in J], [j.b for j in J]
    nz = virtual.RelativeRMSNoise(level) if level else None
    return (virtual.measure(AB, SMALL_FREQ, a + b, a + b, nz, seed=seed),
            virtual.measure(A, SMALL_FREQ, a, a, nz, seed=seed + 100),
            virtual.measure(B, SMALL_FREQ, b, b, nz, seed=seed + 200))


def test_noise_free_forward_exact_to_a_conditioning_tolerance():
    """Exact FRFs: the forward fit returns the joint to round-off amplified by the in-situ
    condition number of the coupled interface receptance (a relative data error eps gives a
    relative error of at most cond * eps in Z_J), plus a few of the standard errors implied by
    the round-off variance floor."""
    case = small_case(5e4)
    J = case[3]
    YC, YA, YB = small_measure(case, 0.0)
    est = identify_joint(YC, [YA, YB], pairs_of(J))
    kt, ct = np.array([j.k for j in J]), np.array([j.c for j in J])
    kappa = float(np.max(est.cond[np.isfinite(est.cond)]))
    eps = np.finfo(float).eps
    assert np.all(np.abs(est.k - kt) <= 10 * kappa * eps * kt + 5 * est.k_std)
    # c enters through Im Z_J = omega c, smaller than k by omega c / k: scale by that
    wc = 2 * np.pi * SMALL_FREQ[-1] * ct
    assert np.all(np.abs(est.c - ct) <= 10 * kappa * eps * (kt + wc) * ct / wc + 5 * est.c_std)
    assert np.all(est.identifiable), est.reasons  # no false alarm on exact data
    assert est.adequacy is not None and est.adequacy.chi2_p is None  # noise-free: no chi2
    assert est.adequacy.noise_source == "none"


def test_profile_agrees_with_first_order_on_an_easy_joint():
    """On easy joints the likelihood is quadratic: the profile standard errors equal the
    first-order ones, every pair is identifiable, and the error bars are of the size of the
    scatter over seeds (4 seeds x 2 pairs; the coverage itself is the slow test below)."""
    case = small_case(5e4)
    J = case[3]
    kt = np.array([j.k for j in J])
    z = []
    for seed in range(4):
        YC, YA, YB = small_measure(case, 0.01, seed)
        est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
        assert all(v.identifiable for v in est.verdicts)
        assert all(abs(v.profile_ratio - 1) < 0.05 for v in est.verdicts)
        z.append((est.k - kt) / est.k_std)
    z = np.concatenate(z)
    assert np.all(np.abs(z) < 3.5), z
    assert 0.3 < np.sqrt(np.mean(z**2)) < 2.0, z


@pytest.mark.slow
def test_coverage_twenty_seeds_easy_and_five_percent():
    """The truth lies within 2 standard errors in >= 90 % of (seed, pair) at 1 % and 5 %
    noise (40 draws per level: P(< 85 % | 95 % nominal) < 1 %)."""
    case = small_case(5e4)
    J = case[3]
    kt = np.array([j.k for j in J])
    for level in (0.01, 0.05):
        z = []
        for seed in range(20):
            YC, YA, YB = small_measure(case, level, 1000 + seed)
            est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
            assert np.all(est.identifiable)
            z.append(np.abs(est.k - kt) / est.k_std)
        z = np.concatenate(z)
        assert np.mean(z < 2) >= 0.85, (level, np.sort(z))
        # not inflated either: the RMS of err/std is 1 when the error bars are right (sd of
        # its estimate from 40 draws ~ 0.11; the 1.4x-inflated error bars of before gave 0.71)
        assert 0.8 < np.sqrt(np.mean(z**2)) < 1.3, (level, np.sqrt(np.mean(z**2)))


def test_stiff_joint_is_not_identifiable_and_named():
    """A joint 1e4 x stiffer than the network springs: the data do not reject a rigid joint;
    the verdict says so, names the pair, and the easy pair stays identifiable."""
    case = small_case(1e9)
    YC, YA, YB = small_measure(case, 0.01)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        est = identify_joint(YC, [YA, YB], pairs_of(case[3]))
    assert list(est.identifiable) == [False, True]
    assert "rigid" in est.reasons[0] and est.reasons[1] is None
    msgs = [str(w.message) for w in rec if issubclass(w.category, IllConditionedWarning)]
    assert any("A.1=B.2: not identifiable" in m for m in msgs), msgs
    assert not any("A.3=B.0: not identifiable" in m for m in msgs)
    d = json.loads(json.dumps(est.to_dict(), allow_nan=False))
    assert d["pairs"][0]["identifiable"] is False and "rigid" in d["pairs"][0]["reason"]
    assert d["pairs"][0]["diagnostics"]["deviance_rigid"] < 3.84


def test_soft_joint_is_not_identifiable_and_named():
    """A 1 N/m joint between 1e4-1e5 N/m networks barely changes the FRFs."""
    case = small_case(1.0)
    YC, YA, YB = small_measure(case, 0.01)
    with pytest.warns(IllConditionedWarning, match=r"A\.1=B\.2: not identifiable"):
        est = identify_joint(YC, [YA, YB], pairs_of(case[3]))
    assert list(est.identifiable) == [False, True]
    assert "released" in est.reasons[0]
    v = est.verdicts[0]
    assert v.deviance_released < 3.84 <= v.deviance_rigid


def test_inertance_flagged_by_score_test_and_auto_model():
    """A joint with an inertance (0.02 kg) fitted as kc: the score test flags the pair (not a
    tight wrong k); model="auto" refits kcm and recovers k within its error bars."""
    case = small_case(5e4, m=0.02)
    J = case[3]
    YC, YA, YB = small_measure(case, 0.01)
    with pytest.warns(IllConditionedWarning, match=r"A\.1=B\.2: not identifiable: the kc "):
        est = identify_joint(YC, [YA, YB], pairs_of(J))
    assert not est.identifiable[0] and "inertance" in est.reasons[0]
    assert est.verdicts[0].inertance_p < 1e-3
    assert est.adequacy.inertance_p < 1e-3 and est.adequacy.model_used == "kc"
    auto = quiet(identify_joint, YC, [YA, YB], pairs_of(J), model="auto")
    assert auto.model == "kcm" and auto.adequacy.model_used == "kcm"
    assert auto.adequacy.model_requested == "auto"
    assert np.all(auto.identifiable)
    assert abs(auto.k[0] - 5e4) < 3 * auto.k_std[0]
    assert abs(auto.values["m"][0] - 0.02) < 3 * auto.std["m"][0]
    # no inertance: auto keeps kc
    YC, YA, YB = small_measure(small_case(5e4), 0.01)
    assert quiet(identify_joint, YC, [YA, YB], pairs_of(J), model="auto").model == "kc"
    with pytest.raises(ValidationError, match="auto"):
        identify_joint(YC, [YA, YB], pairs_of(J), method="in-situ", model="auto")


def test_chi_square_flags_an_underestimated_noise():
    """Noise at 2 % told as 1 %: the residual is 4x the stated noise variance; the adequacy
    test says the model or the noise model does not explain the data, and the standard errors
    grow with sqrt(s^2)."""
    case = small_case(5e4)
    YC, YA, YB = small_measure(case, 0.02)
    right = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]))
    with pytest.warns(IllConditionedWarning, match="does not explain the data"):
        wrong = identify_joint(YC, [YA, YB], pairs_of(case[3]), noise=0.01)
    assert right.adequacy.adequate and right.adequacy.chi2_p > 1e-3
    assert not wrong.adequacy.adequate and wrong.adequacy.chi2_p < 1e-6
    assert wrong.adequacy.residual_variance == pytest.approx(4.0, rel=0.15)
    assert wrong.k_std[1] == pytest.approx(right.k_std[1], rel=0.25)


def test_joint_json_keys_of_the_verdicts():
    case = small_case(5e4)
    YC, YA, YB = small_measure(case, 0.01)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]))
    d = json.loads(json.dumps(est.to_dict(), allow_nan=False))
    for p in d["pairs"]:
        assert {"a", "b", "k", "c", "k_std", "c_std", "identifiable", "reason",
                "diagnostics"} <= set(p)
        assert p["identifiable"] is True and p["reason"] is None
        assert {"k_rel_std_first_order", "k_rel_std", "profile_ratio", "k_interval",
                "deviance_rigid", "deviance_released", "inertance_p"} <= set(p["diagnostics"])
    assert {"residual_variance", "chi2_p", "adequate", "inertance_p", "model_used",
            "noise_source"} <= set(d["adequacy"])
    # direct methods give verdicts too
    dm = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), method="in-situ")
    assert dm.to_dict()["pairs"][0]["identifiable"] is True


def test_stiff_joint_fit_does_not_stop_short():
    """Regression: a joint 30 x stiffer than the network springs leaves its damper without
    curvature; the Levenberg-Marquardt step in it was huge, the step cap shrank the whole step
    to nothing and the fit stopped "converged" with k 21 % off at 39 standard errors."""
    from fbslab.models.assembly import JointCase

    A, B, _, J0 = joined_networks(6, seed=0)
    J = [Joint(J0[0].a, J0[0].b, k=3e6, c=J0[0].c)] + list(J0[1:])
    case = JointCase(A, B, assemble([A, B], joints=J), J)
    freq = np.arange(0.5, 200.0 + 1e-9, 1.0)
    a, b = [j.a for j in J], [j.b for j in J]
    nz = virtual.RelativeRMSNoise(0.01)
    YC = virtual.measure(case[2], freq, a + b, a + b, nz, seed=0)
    YA = virtual.measure(A, freq, a, a, nz, seed=1000)
    YB = virtual.measure(B, freq, b, b, nz, seed=2000)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(J))
    kt = np.array([j.k for j in J])
    assert est.info.converged
    assert np.all(np.abs(est.k - kt) < 3 * est.k_std), (est.k / kt - 1, est.k_std / kt)
    assert est.adequacy.adequate and np.all(est.identifiable)


def test_constrained_fits_hold_their_parameters_and_bound_the_optimum():
    """The batched outer Levenberg-Marquardt (fbslab._lm) with held parameters (the profile
    likelihood's constrained fits): a held parameter stays exactly at its start; held at the
    optimum, the fit returns to the optimum's cost; held off it by delta (in log k), the cost
    rises by about ``(delta / sd)^2 s^2 / 2``, the quadratic model of the likelihood
    (Seber & Wild 1989, eq. 5.24); its cubic term is O(sd) (sd ~ 0.24 % here), the bound 10 %."""
    from fbslab.joint import ParamSpec
    from fbslab.joint.forward import forward_fit, profile_fits

    case = reducer_case("kramer")
    YC, YA, YB = noisy(case, RED_FREQ, 2)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), band=(100.0, 2000.0))
    data = prepare(YC, [YA, YB], pairs_of(case[3]), band=(100.0, 2000.0))
    spec = ParamSpec(data.n, "kc")
    fr = quiet(forward_fit, data, spec, np.array(est.info.u))
    sd = float(np.sqrt(fr.cov_u[0, 0]))
    delta = 2 * sd
    starts = np.array([fr.u, fr.u + [delta, 0.0], fr.u - [delta, 0.0]])
    fixed = np.zeros(starts.shape, bool)
    fixed[:, 0] = True
    cost, u, conv = profile_fits(data, spec, fr.u, fr.Y_fit, starts, fixed, iters=12)
    assert np.all(conv)
    assert np.array_equal(u[:, 0], starts[:, 0])  # held exactly
    s2 = fr.residual_variance
    tol = 1e-4 * data.freq.size  # the constrained fits' nuisance tolerance, per line
    assert abs(cost[0] - fr.info.cost) <= tol
    rise = 2 * (cost[1:] - fr.info.cost) / s2   # likelihood-ratio statistic, ~ (delta/sd)^2
    assert np.all(np.abs(rise / (delta / sd) ** 2 - 1) < 0.1), rise


# ============================================================================ geometric verdicts
def test_inertance_steps_are_the_wald_form_of_the_score_test():
    """The one-step inertance and its noise std reproduce the score statistic,
    ``T = (m / std)^2`` (partitioned inverse of the Gauss-Newton matrix), and a real inertance
    of 0.02 kg is estimated by that step to within a few of its standard errors."""
    case = small_case(5e4, m=0.02)
    YC, YA, YB = small_measure(case, 0.01)
    est = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]))
    for v in est.verdicts:
        # the same S and g, solved by lstsq (score) and by pinv (step): they agree to the
        # round-off of the scaled (O(1) parameters) Gauss-Newton matrix, far below 1e-6
        assert (v.inertance_estimate / v.inertance_std) ** 2 == pytest.approx(
            v.inertance_score, rel=1e-6)
    v = est.verdicts[0]
    assert abs(v.inertance_estimate - 0.02) < 0.25 * 0.02  # one linearised step from m = 0
    # the k shift of that step is the kc fit's bias that the kcm fit removes
    kcm = quiet(identify_joint, YC, [YA, YB], pairs_of(case[3]), model="kcm")
    assert v.inertance_k_shift == pytest.approx(kcm.k[0] - est.k[0], rel=0.25)
    assert abs(est.verdicts[1].inertance_estimate) < 4 * est.verdicts[1].inertance_std
    ex = est.adequacy.extra
    assert len(ex["inertance_estimate"]) == 2 and np.asarray(ex["inertance_cov"]).shape == (2, 2)
    json.dumps(est.to_dict(), allow_nan=False)


def _verdict(m, m_std, kind=None, reason=None, k_shift=1e3):
    from fbslab.joint import PairVerdict

    T = (m / m_std) ** 2
    from scipy import special

    p = float(special.chdtrc(1, T))
    if kind is None and p < 1e-4:
        kind, reason = "inertance", "the kc model does not fit this joint: ..."
    return PairVerdict("A.1", "B.2", reason is None, reason, 0.01, 0.01, 1.0, (0.9, 1.1),
                       1e4, 1e4, T, p, inertance_estimate=m, inertance_std=m_std,
                       inertance_k_shift=k_shift, reason_kind=kind)


def test_geometric_verdicts_against_the_exact_t_test():
    """The total-variance test of an inertance against its exact reference: z = m /
    sqrt(V_n + V_g), Student's t with the Welch-Satterthwaite dof (GUM G.2b) of V_g's n - 1;
    an inertance that the geometric spread explains is no longer flagged, one far beyond it
    still is, other reasons are kept, and no spread gives back the noise-only verdict."""
    from scipy import stats

    from fbslab.joint import geometric_verdicts

    rng = np.random.default_rng(0)
    draws = rng.standard_normal((10, 1))
    draws = 2.5 * (draws - draws.mean()) / draws.std(ddof=1)  # sample std exactly 2.5
    k, ks = np.array([5e4]), np.array([84.0])
    v = _verdict(8.0, 1.1)   # 7.3 noise stds: flagged against noise only
    assert not v.identifiable
    (g,), _ = geometric_verdicts([v], None, k, ks, draws)
    vt = 1.1**2 + 2.5**2
    nu = vt**2 / (2.5**4 / 9)
    z = 8.0 / math.sqrt(vt)
    assert g.geometry["inertance_z"] == pytest.approx(z, rel=1e-12)
    assert g.geometry["dof"] == pytest.approx(nu, rel=1e-12)
    assert g.geometry["inertance_p"] == pytest.approx(2 * stats.t.sf(z, nu), rel=1e-10)
    assert g.identifiable and g.reason is None and g.judged_against == "noise+geometry"
    assert g.geometry["noise_only"]["identifiable"] is False
    # a real inertance, 20 total stds: still flagged, the reason says against what
    (g,), _ = geometric_verdicts([_verdict(55.0, 1.1)], None, k, ks, draws)
    assert not g.identifiable and g.reason_kind == "inertance" and "geometric" in g.reason
    # significant but immaterial: the k shift it explains is 0.9 total std of k
    (g,), _ = geometric_verdicts([_verdict(55.0, 1.1, k_shift=75.6)], None, k, ks, draws)
    assert g.identifiable and g.geometry["inertance_significant"]
    assert g.geometry["k_shift_in_std"] == pytest.approx(0.9, rel=1e-12)
    # a model other than kc: no inertance verdict
    (g,), _ = geometric_verdicts([_verdict(55.0, 1.1)], None, k, ks, draws, model_requested="kcm")
    assert g.identifiable
    # zero spread: the normal test of the noise alone
    (g,), _ = geometric_verdicts([v], None, k, ks, np.zeros((10, 1)))
    assert g.geometry["inertance_p"] == pytest.approx(2 * stats.norm.sf(8.0 / 1.1), rel=1e-10)
    assert not g.identifiable
    # a rigid-joint reason is kept; an imprecise total k is a reason of its own
    rig = _verdict(0.0, 1.0, kind="rigid", reason="the data do not reject a rigid joint")
    (g,), _ = geometric_verdicts([rig], None, k, ks, draws)
    assert not g.identifiable and g.reason_kind == "rigid"
    (g,), _ = geometric_verdicts([_verdict(0.0, 1.0)], None, k, np.array([0.6 * 5e4]), draws)
    assert not g.identifiable and g.reason_kind == "imprecise" and "60 %" in g.reason
    # fewer than 2 usable draws: nothing to judge by, the noise verdict stays
    (g,), _ = geometric_verdicts([v], None, k, ks, np.full((10, 1), np.nan))
    assert not g.identifiable and g.reason == v.reason


def test_geometric_verdicts_joint_test_of_two_pairs():
    """Two pairs: the joint statistic m^T (C_n + C_g)^+ m against F(2, nu_min) * 2."""
    from scipy import stats

    from fbslab.joint import Adequacy, geometric_verdicts

    rng = np.random.default_rng(1)
    d = rng.standard_normal((10, 2)) * [2.0, 3.0]
    vs = [_verdict(3.0, 1.0), _verdict(-2.0, 1.5)]
    ad = Adequacy(1.0, 100.0, 0.5, "given", True, 10.0, 1e-3, "kc", "kc",
                  extra={"inertance_estimate": [3.0, -2.0],
                         "inertance_cov": [[1.0, 0.2], [0.2, 2.25]]})
    out, ad2 = geometric_verdicts(vs, ad, np.array([1e4, 1e4]), np.array([10.0, 10.0]), d, d)
    m = np.array([3.0, -2.0])
    C = np.array([[1.0, 0.2], [0.2, 2.25]]) + np.cov(d.T, ddof=1)
    T = m @ np.linalg.solve(C, m)
    nu = min(o.geometry["dof"] for o in out)
    assert ad2.extra["inertance_p_geometry"] == pytest.approx(stats.f.sf(T / 2, 2, nu), rel=1e-8)
    assert ad2.inertance_p == ad.inertance_p  # the noise-only figures stay
