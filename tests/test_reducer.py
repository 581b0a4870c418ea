"""The two-stage spur-gear reducer: mesh matrix, subsystems, couplings, ground truth."""

import math

import numpy as np
import pytest
from conftest import line_errors, roundoff_tol, synthesis_tol

from fbslab import ConfigError
from fbslab.models import reducer as r


@pytest.fixture(scope="module")
def params():
    return r.load_parameters()


def test_mesh_stiffness_is_rank_one_along_line_of_action(params):
    p = r.derived_parameters(params)
    v = r.mesh_vector(p["alpha"], p["rb_p"], p["rb_w"])
    Km = p["k_mesh"] * np.outer(v, v)
    eig = np.linalg.eigvalsh(Km)
    # rank decision: round-off leaves the zero eigenvalues at ~eps ||Km||, far below 1e-9
    assert np.sum(np.abs(eig) > 1e-9 * eig.max()) == 1
    # symmetric eigensolver: |d lambda| <= c n eps ||Km|| (Higham 2002, sec. 7 / Weyl), cond 1
    assert eig.max() == pytest.approx(p["k_mesh"] * v @ v, rel=roundoff_tol(1.0, 6))
    # the paper's s-terms (eq. 29, as v v^T gives them): s3 = sin^2, s5 = sin cos, s7 = rb12 sin
    s, c = math.sin(p["alpha"]), math.cos(p["alpha"])
    assert Km[0, 0] == pytest.approx(p["k_mesh"] * s**2)
    assert Km[0, 1] == pytest.approx(p["k_mesh"] * s * c)
    assert Km[0, 2] == pytest.approx(-p["k_mesh"] * s**2)
    assert Km[0, 4] == pytest.approx(p["k_mesh"] * p["rb_p"] * s)
    assert Km[4, 5] == pytest.approx(p["k_mesh"] * p["rb_p"] * p["rb_w"])


def test_stage_mesh_block_in_model(params):
    A = r.stage(params, "A")
    p = r.derived_parameters(params)
    idx = A.index(["A.x1", "A.y1", "A.x2", "A.y2", "A.theta12", "A.theta21"])
    v = r.mesh_vector(p["alpha"], p["rb_p"], p["rb_w"])
    Kb = A.K[np.ix_(idx, idx)].copy()
    Kb[[0, 1, 2, 3], [0, 1, 2, 3]] -= p["k_bearing"]
    Kb[4, 4] -= p["k_shaft"]
    Kb[5, 5] -= p["k_shaft"]
    # assembled sums of O(k_bearing) terms: round-off of the largest entry, scaled by eps
    np.testing.assert_allclose(Kb, p["k_mesh"] * np.outer(v, v), rtol=0,
                               atol=roundoff_tol(1.0, 6) * np.abs(A.K).max())


@pytest.mark.parametrize("side", ["A", "B"])
def test_subsystem_has_one_free_torsional_rigid_body_mode(params, side):
    model = r.stage(params, side)
    phi = model.modes().rigid
    assert phi.shape == (8, 1)
    f, _ = model.normal_modes()
    assert f[0] == 0.0 and f[1] > 100.0
    # the rigid mode is pure torsion, with the gear ratio between the shafts
    shape = dict(zip(model.labels, phi[:, 0]))
    trans = [x for x in model.labels if ".x" in x or ".y" in x]
    # a null vector from the SVD errs by eps times sigma_max / sigma_{n-1} of K (Wedin)
    sv = np.linalg.svd(model.K, compute_uv=False)
    tol = roundoff_tol(sv[0] / sv[-2], model.n_dof)
    assert max(abs(shape[x]) for x in trans) < tol * np.abs(phi).max()
    pin, whl = ("A.theta12", "A.theta21") if side == "A" else ("B.theta32", "B.theta41")
    p = r.derived_parameters(params)
    assert shape[whl] / shape[pin] == pytest.approx(-p["rb_p"] / p["rb_w"], rel=2 * tol)


@pytest.mark.parametrize("side", ["A", "B"])
def test_orderings_are_permutations(params, side):
    m1 = r.stage(params, side, "first")
    m2 = r.stage(params, side, "second")
    assert set(m1.labels) == set(m2.labels)
    perm = m1.index(m2.labels)
    np.testing.assert_array_equal(m2.K, m1.K[np.ix_(perm, perm)])
    np.testing.assert_array_equal(m2.M, m1.M[np.ix_(perm, perm)])
    assert m1.labels[-1] in ("A.theta22", "B.theta31")
    assert [x.split(".")[1] for x in m2.labels[-3:]] in (["x2", "y2", "theta22"],
                                                         ["x3", "y3", "theta31"])


@pytest.mark.parametrize("coupling", r.COUPLINGS)
def test_assembled_equals_direct_full_model(params, coupling):
    full = r.full_model(params, coupling)
    asm = r.assembled_model(params, coupling)
    assert full.n_dof == (15 if coupling == "rigid" else 16)
    labels = full.all_labels
    f = np.linspace(5.0, 4000.0, 300)
    # Two direct solves of the same system assembled in two ways: each within round-off of the
    # truth, i.e. roundoff_tol of the FRF's condition number at that line (huge near 0 Hz,
    # where the rigid-body mode makes K - w^2 M nearly singular).
    err = line_errors(asm.frf(f, labels, labels).data, full.frf(f, labels, labels).data)
    assert np.all(err <= 2 * synthesis_tol(full, f))


@pytest.mark.parametrize("coupling", r.COUPLINGS)
def test_full_model_modal_equals_direct(params, coupling):
    full = r.full_model(params, coupling)
    f = np.linspace(1.0, 5000.0, 2500)
    d = full.frf(f).data
    m = full.frf(f, method="modal").data
    # Tolerance from the conditioning, line by line (tests/conftest.py): the direct solve is the
    # less accurate one near 0 Hz (1.35e-10 at 1 Hz on an AVX-512 Xeon against an
    # extended-precision reference, where kappa = ||Z^-1|| (||K|| + ...) is 1e10), the modal
    # sum is accurate to ~1e3 eps there (the rigid-body term is exact). A fixed 1e-10 held on
    # one CPU only.
    tol = synthesis_tol(full, f, d)
    err = line_errors(m, d)
    assert np.all(err <= tol), (f[np.argmax(err / tol)], np.max(err / tol))
    # the bound is tight enough to catch a wrong modal synthesis: a stiffness off by 1e-8
    wrong = full.with_matrices(K=full.K * (1 + 1e-8)).frf(f, method="modal").data
    assert not np.all(line_errors(wrong, d) <= tol)
    assert full.modes().n_rigid == 1


def test_calibration_claims_hold(params):
    # one mode per gear centre that the mesh does not see, at sqrt(k_b/m) (650 and 970 Hz)
    A = r.stage(params, "A")
    f, _ = A.normal_modes()
    assert np.min(np.abs(f - 650.0)) < 0.1 and np.min(np.abs(f - 970.0)) < 0.1
    # the coupling half on its shaft: 33,628 Hz (Table 3) within 0.1 %
    assert f[-1] == pytest.approx(33628.0, rel=1e-3)


def test_flexible_coupling_lowers_the_coupled_mode(params):
    rigid = r.full_model(params, "rigid").normal_modes()[0][1]
    soft = r.full_model(params, "kramer").normal_modes()[0][1]
    assert soft < rigid
    stiff_params = r.load_parameters(overrides={"coupling": {"kramer": {"k_theta": 1e9}}})
    stiff = r.full_model(stiff_params, "kramer").normal_modes()[0][1]
    assert stiff == pytest.approx(rigid, rel=1e-3)


def test_side_overrides_change_one_stage_only(params):
    over = r.load_parameters(overrides={"subsystem": {"A": {"stiffness": {"bearing": 2e8}}}})
    A0, B0 = r.subsystems(params)
    A1, B1 = r.subsystems(over)
    assert not np.allclose(A0.K, A1.K)
    np.testing.assert_array_equal(B0.K, B1.K)


def test_parameter_errors(tmp_path):
    with pytest.raises(ConfigError, match="stiffness.mesh"):
        r.load_parameters(overrides={"stiffness": {"mesh": -1.0}})
    with pytest.raises(ConfigError, match="mass.wheel"):
        r.load_parameters(overrides={"mass": {"wheel": "heavy"}})
    bad = tmp_path / "bad.toml"
    bad.write_text("[gear\nmodule = 3")
    with pytest.raises(ConfigError, match="invalid TOML"):
        r.load_parameters(bad)
    with pytest.raises(ConfigError, match="no such parameter file"):
        r.load_parameters(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="'elastic'"):
        r.interface(coupling="elastic")


def test_joint_case_is_the_reducer_with_its_coupling_joints():
    case = r.joint_case(coupling="nelson-crandall")
    A, B, F, J = case
    assert [(j.a, j.b) for j in J] == [("A.x2", "B.x3"), ("A.y2", "B.y3"),
                                       ("A.theta22", "B.theta31")]
    assert set(A.labels) | set(B.labels) == set(F.labels)
    with pytest.raises(ConfigError, match="rigid coupling has no joint"):
        r.joint_case(coupling="rigid")
