"""Lumped models: exact FRF synthesis (direct vs modal), eigen-analysis, assembly."""

import numpy as np
import pytest
from conftest import frf_condition, line_errors, roundoff_tol, synthesis_tol

from fbslab import Joint, LabelError, LumpedModel, ValidationError, assemble
from fbslab.models import random_network

# Tolerances: tests/conftest.py (round-off bounds from each problem's condition number).


@pytest.mark.parametrize("grounded", [True, False])
def test_modal_equals_direct_non_proportional(rng, grounded):
    model = random_network(12, seed=rng, prefix="n", grounded=grounded)
    if not grounded:
        assert model.modes().n_rigid == 1
    f = np.linspace(0.5, 150.0, 700)
    d = model.frf(f).data
    m = model.frf(f, method="modal").data
    assert np.all(line_errors(m, d) <= synthesis_tol(model, f))
    # the damping is non-proportional: the complex shapes are not real up to a scale
    shapes = model.modes().shapes
    phase = np.angle(shapes / shapes[np.argmax(np.abs(shapes), axis=0), range(shapes.shape[1])])
    assert np.abs(np.sin(phase)).max() > 1e-3


def test_repeated_eigenvalues_modal_exact():
    # two identical uncoupled oscillators: a repeated pole pair
    M = np.eye(2)
    K = np.diag([4e4, 4e4])
    C = np.diag([2.0, 2.0])
    model = LumpedModel(["a", "b"], M, K, C)
    f = np.linspace(1, 80, 300)
    err = line_errors(model.frf(f, method="modal").data, model.frf(f).data)
    assert np.all(err <= synthesis_tol(model, f))


def test_block_selection_and_quantities(rng):
    model = random_network(8, seed=rng, prefix="q")
    f = np.linspace(1, 100, 50)
    full = model.frf(f).data
    blk = model.frf(f, outputs=["q3", "q1"], inputs=["q5"]).data
    # one right-hand side against all of them: the same solve up to its round-off
    err = line_errors(blk[:, :, 0], full[:, [3, 1], 5])
    assert np.all(err <= 2 * roundoff_tol(frf_condition(model, f), model.n_dof))
    acc = model.frf(f, ["q1"], ["q1"], quantity="accelerance").data[:, 0, 0]
    # a product by (i w)^2: a few roundings, condition 1
    np.testing.assert_allclose(acc, -(2 * np.pi * f) ** 2 * full[:, 1, 1], rtol=roundoff_tol(1.0, 4))


def test_eigen_frequencies_and_damping_match_single_dof():
    m, k, c = 2.0, 8e4, 4.0
    model = LumpedModel(["x"], [[m]], [[k]], [[c]])
    wn = np.sqrt(k / m)
    zeta = c / (2 * m * wn)
    # |lambda| is well conditioned (1); Re(lambda) = -zeta |lambda| carries the absolute error
    # of lambda, so the damping ratio's relative condition number is 1 / zeta
    assert model.modes().natural_frequencies_hz[0] == pytest.approx(wn / (2 * np.pi),
                                                                   rel=roundoff_tol(1.0, 2))
    assert model.modes().damping_ratios[0] == pytest.approx(zeta, rel=roundoff_tol(1 / zeta, 2))


def test_free_chain_rigid_mode_and_zero_hz_refused(rng):
    model = random_network(5, seed=rng, prefix="f", grounded=False)
    phi = model.modes().rigid
    assert phi.shape == (5, 1)
    # mass normalisation: an eigh of n_rb x n_rb and two products, condition cond(M)
    np.testing.assert_allclose(phi.T @ model.M @ phi, [[1.0]],
                               rtol=roundoff_tol(np.linalg.cond(model.M), 5))
    # the SVD's null vector has a residual of round-off size: |K phi| <= c n eps ||K|| ||phi||
    np.testing.assert_allclose(model.K @ phi, 0, atol=roundoff_tol(1.0, 5) * np.linalg.norm(
        model.K, 2) * np.linalg.norm(phi))
    with pytest.raises(ValidationError, match="0 Hz"):
        model.frf([0.0, 1.0])


def test_model_validation():
    with pytest.raises(ValidationError, match="not symmetric"):
        LumpedModel(["a", "b"], np.eye(2), [[1.0, 2.0], [0.0, 1.0]])
    with pytest.raises(ValidationError, match="shape"):
        LumpedModel(["a", "b"], np.eye(3), np.eye(2))
    with pytest.raises(LabelError, match="duplicate"):
        LumpedModel(["a", "a"], np.eye(2), np.eye(2))
    model = LumpedModel(["a"], [[1.0]], [[1.0]])
    with pytest.raises(LabelError, match="'zz'"):
        model.frf([1.0], outputs=["zz"])
    with pytest.raises(ValidationError, match="NaN"):
        LumpedModel(["a"], [[np.nan]], [[1.0]])


def test_assembly_rigid_and_joints_equal_hand_built(rng):
    A = random_network(4, seed=rng, prefix="A.", grounded=False)
    B = random_network(3, seed=rng, prefix="B.")
    k, c = 3e4, 2.0
    asm = assemble([A, B], rigid=[("A.0", "B.0")], joints=[Joint("A.3", "B.2", k, c)])
    # hand-built: 7 DOFs, then merge B.0 into A.0
    n = 7
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    M[:4, :4], K[:4, :4], C[:4, :4] = A.M, A.K, A.C
    M[4:, 4:], K[4:, 4:], C[4:, 4:] = B.M, B.K, B.C
    e = np.zeros(n)
    e[3], e[6] = 1.0, -1.0
    K += k * np.outer(e, e)
    C += c * np.outer(e, e)
    L = np.zeros((n, 6))
    L[:4, :4] = np.eye(4)
    L[4, 0] = 1.0
    L[5:, 4:] = np.eye(2)
    ref = LumpedModel(["A.0", "A.1", "A.2", "A.3", "B.1", "B.2"], L.T @ M @ L, L.T @ K @ L,
                      L.T @ C @ L)
    f = np.linspace(1, 120, 200)
    # the same matrices summed in another order: two solves, each within round-off
    err = line_errors(asm.frf(f, outputs=ref.labels, inputs=ref.labels).data, ref.frf(f).data)
    assert np.all(err <= 2 * roundoff_tol(frf_condition(ref, f), ref.n_dof))
    # the alias B.0 answers like A.0
    np.testing.assert_array_equal(asm.frf(f, ["B.0"], ["B.2"]).data, asm.frf(f, ["A.0"], ["B.2"]).data)


def test_joint_sign_convention():
    # a ground-fixed unit mass a joined to b: force on a is -Z (u_a - u_b)
    j = Joint("a", "b", k=10.0, c=0.5, m=0.1)
    w = np.array([0.0, 3.0])
    np.testing.assert_allclose(j.impedance(w), 10.0 + 1j * w * 0.5 - w**2 * 0.1)
    with pytest.raises(ValidationError, match="k=-1"):
        Joint("a", "b", k=-1.0)


def test_assembly_errors(rng):
    A = random_network(3, seed=rng, prefix="A.")
    with pytest.raises(LabelError, match="more than one model"):
        assemble([A, A])
    B = random_network(3, seed=rng, prefix="B.")
    with pytest.raises(LabelError, match="'B.9'"):
        assemble([A, B], rigid=[("A.0", "B.9")])
    with pytest.raises(ValidationError, match="redundant"):
        assemble([A, B], rigid=[("A.0", "B.0"), ("B.0", "A.0")])


def test_models_are_immutable_and_their_modes_never_stale(rng):
    K0 = random_network(6, seed=rng, prefix="i").K
    M0 = np.eye(6)
    A = LumpedModel([f"i{k}" for k in range(6)], M0, K0, 0.01 * K0)
    # copies in: changing the argument afterwards changes nothing
    M0[0, 0] = 50.0
    assert A.M[0, 0] == 1.0
    # read-only out: no in-place change, no rebinding, no way back to writeable
    with pytest.raises(ValueError, match="read-only"):
        A.K[0, 0] *= 2
    with pytest.raises(ValueError, match="read-only"):
        A.M[:] = 0.0
    with pytest.raises(AttributeError):
        A.C = np.zeros((6, 6))
    with pytest.raises(ValueError):
        A.K.setflags(write=True)
    f = np.linspace(1.0, 200.0, 300)
    before = A.frf(f, method="modal").data
    A.modes()  # cached
    # a changed model is a new one, with its own (fresh) modes
    K2 = A.K.copy()
    K2[0, 0] *= 2
    B = A.with_matrices(K=K2)
    assert B.modes() is not A.modes()
    HB_d, HB_m = B.frf(f).data, B.frf(f, method="modal").data
    assert np.all(line_errors(HB_m, HB_d) <= synthesis_tol(B, f))
    assert line_errors(HB_m, before).max() > 1e-3  # it did change
    np.testing.assert_array_equal(A.frf(f, method="modal").data, before)  # A did not
    R = B.renamed(prefix="r.")
    assert R.modes() is not B.modes()
    np.testing.assert_array_equal(R.frf(f, method="modal").data, HB_m)
    E = A.with_element(["i0"], K=[[A.K[0, 0]]])  # the same change through an element
    assert np.all(line_errors(E.frf(f, method="modal").data, HB_d) <= 2 * synthesis_tol(B, f))
    # the modes' arrays are read-only too
    with pytest.raises(ValueError, match="read-only"):
        A.modes().eigenvalues[0] = 0.0
