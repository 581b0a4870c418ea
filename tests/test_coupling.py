"""LM-FBS coupling, receptance coupling and decoupling against the exact assembled model.

Reference everywhere: the primal assembly of the lumped models (``fbslab.models.assemble``)
and the direct inversion of its dynamic stiffness (``LumpedModel.frf``), which is exact.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fbslab import FRF, Joint, LumpedModel, assemble
from fbslab.coupling import (
    CouplingInfo,
    JointMatrix,
    couple,
    decouple,
    receptance_coupling,
)
from fbslab.errors import (
    IllConditionedWarning,
    LabelError,
    SingularInterfaceError,
    ValidationError,
)
from fbslab.models import random_network

FREQ = np.linspace(0.5, 150.0, 90)  # Hz; above 0 (free subsystems have rigid-body modes)
PROPS = settings(max_examples=20, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------- fixtures
def network(rng: np.random.Generator, n: int, prefix: str, grounded: bool) -> LumpedModel:
    """Random network (chain + n // 2 cross springs, non-proportional damping, one grounding
    spring when grounded), labels ``prefix.k``."""
    return random_network(n, seed=rng, prefix=f"{prefix}.", grounded=grounded,
                          n_ground=1 if grounded else None, dampers=(1.0, 20.0))


class _Forest:
    def __init__(self) -> None:
        self.parent: dict[str, str] = {}

    def find(self, x: str) -> str:
        self.parent.setdefault(x, x)
        while self.parent[x] != x:
            x = self.parent[x]
        return x

    def union(self, a: str, b: str) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        self.parent[rb] = ra
        return True


def random_case(seed: int, n_sub: int, n_rigid: int, n_joint: int, grounded: bool = True):
    """Subsystems, rigid pairs (a forest: no redundant constraint) and joints (between DOFs
    that are not rigidly joined), drawn from all labels: pairs within one subsystem and DOFs
    in several pairs occur."""
    rng = np.random.default_rng(seed)
    models = [network(rng, int(rng.integers(2, 6)), chr(ord("A") + s),
                      grounded and (s == 0 or rng.random() < 0.5)) for s in range(n_sub)]
    labels = [lab for m in models for lab in m.labels]
    forest = _Forest()
    rigid: list[tuple[str, str]] = []
    tries = 0
    while len(rigid) < n_rigid and tries < 100:
        tries += 1
        a, b = (labels[k] for k in rng.choice(len(labels), 2, replace=False))
        if forest.union(a, b):
            rigid.append((a, b))
    joints: list[Joint] = []
    tries = 0
    while len(joints) < n_joint and tries < 100:
        tries += 1
        a, b = (labels[k] for k in rng.choice(len(labels), 2, replace=False))
        if forest.find(a) != forest.find(b):
            joints.append(Joint(a, b, k=float(rng.uniform(1e4, 1e5)),
                                c=float(rng.uniform(0.0, 20.0)),
                                m=float(rng.choice([0.0, rng.uniform(0.0, 0.05)]))))
    return models, rigid, joints


def frfs(models, freq=FREQ):
    return [m.frf(freq) for m in models]


def curve_error(H: np.ndarray, R: np.ndarray) -> float:
    """Max over FRF curves (o, i) of max_f |H - R| / max_f |R| (tiny curves: global scale)."""
    scale = np.abs(R).max(axis=0)
    scale = np.maximum(scale, 1e-12 * scale.max())
    return float((np.abs(H - R).max(axis=0) / scale).max())


def block_error(H: FRF, R: np.ndarray) -> float:
    """Max over subsystem blocks of max |H - R| / max |R| (the blocks named by label prefix)."""
    op = np.array([x.split(".")[0] for x in H.outputs])
    ip = np.array([x.split(".")[0] for x in H.inputs])
    worst = 0.0
    glob = np.abs(R).max()
    for a in np.unique(op):
        for b in np.unique(ip):
            blk = np.ix_(op == a, ip == b)
            h, r = H.data[:, blk[0], blk[1]], R[:, blk[0], blk[1]]
            scale = np.abs(r).max()
            if scale < 1e-12 * glob:  # a structurally zero block (uncoupled subsystems)
                scale = glob
            worst = max(worst, float(np.abs(h - r).max() / scale))
    return worst


def roundoff(*Y: FRF) -> float:
    """Round-off scale of a coupling: eps-level relative to the largest uncoupled receptance
    (a free subsystem's rigid-body receptance at low frequency cancels against the interface
    term, so the coupled value can be much smaller than the terms that produce it)."""
    return 1e-12 * max(float(np.abs(y.data).max()) for y in Y)


def direct(models, rigid, joints, outputs, inputs, freq=FREQ) -> np.ndarray:
    return assemble(models, rigid=rigid, joints=joints).frf(freq, outputs, inputs).data


# ---------------------------------------------------------------------------- LM-FBS vs exact
@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_sub=st.integers(3, 4), n_rigid=st.integers(1, 4),
       n_joint=st.integers(1, 4), grounded=st.booleans())
def test_couple_equals_direct_inversion(seed, n_sub, n_rigid, n_joint, grounded):
    models, rigid, joints = random_case(seed, n_sub, n_rigid, n_joint, grounded)
    H = couple(frfs(models), rigid + joints)
    labels = [lab for m in models for lab in m.labels]
    assert H.outputs == tuple(labels) and H.inputs == tuple(labels)
    ref = direct(models, rigid, joints, labels, labels)
    assert block_error(H, ref) < 1e-10
    assert curve_error(H.data, ref) < 1e-8


@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_rigid=st.integers(0, 3), n_joint=st.integers(0, 3),
       data=st.data())
def test_requested_block_equals_full_subblock(seed, n_rigid, n_joint, data):
    models, rigid, joints = random_case(seed, 3, n_rigid, n_joint)
    if not rigid and not joints:
        rigid = [(models[0].labels[0], models[1].labels[0])]
    labels = [lab for m in models for lab in m.labels]
    outs = data.draw(st.lists(st.sampled_from(labels), min_size=1, max_size=5, unique=True))
    ins = data.draw(st.lists(st.sampled_from(labels), min_size=1, max_size=5, unique=True))
    Y = frfs(models)
    full = couple(Y, rigid + joints)
    part = couple(Y, rigid + joints, outputs=outs, inputs=ins)
    assert part.outputs == tuple(outs) and part.inputs == tuple(ins)
    # full and block take different solver paths (inverse + gemm vs LU): equal to round-off
    np.testing.assert_allclose(part.data, full.block(outs, ins), rtol=0, atol=roundoff(*Y))


@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_rigid=st.integers(1, 3), n_joint=st.integers(0, 3))
def test_reciprocity_is_preserved(seed, n_rigid, n_joint):
    models, rigid, joints = random_case(seed, 3, n_rigid, n_joint)
    Y = frfs(models)
    H = couple(Y, rigid + joints).data
    np.testing.assert_allclose(H, H.transpose(0, 2, 1), rtol=0, atol=roundoff(*Y))


def test_multi_point_and_same_subsystem_pairs():
    rng = np.random.default_rng(7)
    A, B, C = (network(rng, 4, p, True) for p in "ABC")
    rigid = [("A.0", "B.0"), ("A.0", "C.0"), ("B.1", "B.3")]  # A.0 in two pairs; B.1=B.3 inside B
    joints = [Joint("C.1", "C.2", k=3e4, c=2.0), Joint("A.3", "C.3", k=5e4, m=0.01)]
    H = couple(frfs([A, B, C]), rigid + joints)
    labels = list(H.outputs)
    ref = direct([A, B, C], rigid, joints, labels, labels)
    assert block_error(H, ref) < 1e-10
    # both sides of a rigid pair are given explicitly and are equal
    np.testing.assert_allclose(H.block(["B.0"]), H.block(["C.0"]), rtol=1e-11, atol=0)


def test_grounded_joint():
    rng = np.random.default_rng(3)
    A, B = network(rng, 3, "A", False), network(rng, 3, "B", False)
    inter = [("A.2", "B.0"), Joint("A.0", None, k=2e4, c=3.0)]
    H = couple(frfs([A, B]), inter)
    ref = direct([A, B], [("A.2", "B.0")], [Joint("A.0", None, k=2e4, c=3.0)], H.outputs,
                 H.inputs)
    assert block_error(H, ref) < 1e-10


def test_joint_matrix_constant_and_tabulated():
    rng = np.random.default_rng(11)
    A, B = network(rng, 4, "A", True), network(rng, 3, "B", False)
    a, b = ["A.1", "A.3"], ["B.0", "B.2"]
    G = rng.standard_normal((2, 2))
    Kj = G @ G.T * 3e4 + 1e4 * np.eye(2)
    Cj = np.array([[4.0, 1.0], [1.0, 2.0]])
    Mj = np.array([[0.02, 0.0], [0.0, 0.01]])
    jm = JointMatrix(a, b, K=Kj, C=Cj, M=Mj)
    H = couple(frfs([A, B]), [jm])
    blk = lambda X: np.block([[X, -X], [-X, X]])  # noqa: E731
    ref_model = assemble([A, B]).with_element(a + b, K=blk(Kj), C=blk(Cj), M=blk(Mj))
    ref = ref_model.frf(FREQ, H.outputs, H.inputs).data
    assert block_error(H, ref) < 1e-10
    tab = JointMatrix(a, b, jm.impedance(2 * np.pi * FREQ))
    H2 = couple(frfs([A, B]), [tab])
    np.testing.assert_allclose(H2.data, H.data, rtol=0, atol=1e-13 * np.abs(H.data).max())
    # a JointMatrix with a diagonal Z is a set of scalar joints
    Kd = np.diag([2e4, 5e4])
    H3 = couple(frfs([A, B]), [JointMatrix(a, b, Kd)])
    H4 = couple(frfs([A, B]), [Joint("A.1", "B.0", k=2e4), Joint("A.3", "B.2", k=5e4)])
    np.testing.assert_allclose(H3.data, H4.data, rtol=0, atol=1e-13 * np.abs(H4.data).max())


def test_other_quantities_couple_consistently():
    models, rigid, joints = random_case(5, 3, 2, 2)
    Y = frfs(models)
    ref = couple(Y, rigid + joints)
    for q in ("mobility", "accelerance"):
        Hq = couple([y.to(q) for y in Y], rigid + joints)
        assert Hq.quantity == q
        exp = ref.to(q).data
        np.testing.assert_allclose(Hq.data, exp, rtol=0, atol=1e-11 * np.abs(exp).max())


def test_stiff_joint_converges_monotonically_to_rigid():
    rng = np.random.default_rng(2)
    A, B = network(rng, 4, "A", True), network(rng, 4, "B", False)
    Y = frfs([A, B])
    rigid = couple(Y, [("A.3", "B.0"), ("A.1", "B.2")]).data
    ks = 3e4 * 10.0 ** np.arange(0, 8)
    errs = []
    for k in ks:
        H = couple(Y, [Joint("A.3", "B.0", k=k, c=1.0), Joint("A.1", "B.2", k=k)]).data
        errs.append(np.abs(H - rigid).max() / np.abs(rigid).max())
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0), errs
    # asymptotically the error falls like 1/k: one decade of k, one decade of error
    ratios = errs[1:] / errs[:-1]
    assert np.all(np.abs(np.log10(ratios[-4:]) + 1) < 0.1), ratios
    # ... with an O(1) constant in units of (subsystem stiffness / joint stiffness)
    k_sub = max(np.abs(A.K).max(), np.abs(B.K).max())
    assert errs[-1] < 10 * k_sub / ks[-1], (errs[-1], k_sub / ks[-1])


# ---------------------------------------------------------------------------- receptance coupling
@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_pairs=st.integers(1, 5), data=st.data())
def test_receptance_coupling_agrees_with_lmfbs_and_exact(seed, n_pairs, data):
    rng = np.random.default_rng(seed)
    A = network(rng, int(rng.integers(n_pairs, n_pairs + 3)), "A", bool(rng.integers(2)))
    B = network(rng, int(rng.integers(n_pairs, n_pairs + 3)), "B", True)
    ca = list(rng.choice(A.labels, n_pairs, replace=False))
    cb = list(rng.choice(B.labels, n_pairs, replace=False))
    kinds = data.draw(st.lists(st.sampled_from(["rigid", "joint"]), min_size=n_pairs,
                               max_size=n_pairs))
    entries, inter, rigid, joints = [], [], [], []
    for a, b, kind in zip(ca, cb, kinds):
        if kind == "rigid":
            entries.append(None)
            inter.append((a, b))
            rigid.append((a, b))
        else:
            j = Joint(a, b, k=float(rng.uniform(1e4, 1e5)), c=float(rng.uniform(0, 10)))
            entries.append(j)
            inter.append(j)
            joints.append(j)
    Y = frfs([A, B])
    rc = receptance_coupling(Y[0], Y[1], list(zip(ca, cb)), joint=entries)
    lm = couple(Y, inter)
    assert rc.outputs == lm.outputs and rc.inputs == lm.inputs
    np.testing.assert_allclose(rc.data, lm.data, rtol=0, atol=roundoff(*Y))
    assert block_error(rc, direct([A, B], rigid, joints, rc.outputs, rc.inputs)) < 1e-10


def test_receptance_coupling_xy_theta_interface():
    """The paper's second RC method: a 3x3 interface (x, y, theta), H_J = diag(htt, htt, hrr)."""
    rng = np.random.default_rng(4)
    A, B = network(rng, 5, "A", True), network(rng, 5, "B", True)
    pairs = [("A.2", "B.0"), ("A.3", "B.1"), ("A.4", "B.2")]
    kt, kr, ct, cr = 4e4, 1e4, 3.0, 1.0
    w = 2 * np.pi * FREQ
    htt, hrr = 1 / (kt + 1j * w * ct), 1 / (kr + 1j * w * cr)
    HJ = np.zeros((FREQ.size, 3, 3), complex)
    HJ[:, 0, 0], HJ[:, 1, 1], HJ[:, 2, 2] = htt, htt, hrr
    Y = frfs([A, B])
    outs, ins = ["A.0", "B.4", "A.2", "B.0"], ["A.1", "B.3"]
    rc = receptance_coupling(Y[0], Y[1], pairs, joint=HJ, outputs=outs, inputs=ins)
    joints = [Joint(a, b, k=k, c=c) for (a, b), k, c in zip(pairs, (kt, kt, kr), (ct, ct, cr))]
    lm = couple(Y, joints, outputs=outs, inputs=ins)
    np.testing.assert_allclose(rc.data, lm.data, rtol=0, atol=1e-12 * np.abs(lm.data).max())
    assert block_error(rc, direct([A, B], [], joints, outs, ins)) < 1e-10


def test_receptance_coupling_validation():
    rng = np.random.default_rng(1)
    Y = frfs([network(rng, 3, "A", True), network(rng, 3, "B", True)])
    with pytest.raises(LabelError, match="B.0"):
        receptance_coupling(Y[0], Y[1], [("B.0", "A.0")])
    with pytest.raises(ValidationError, match="entries"):
        receptance_coupling(Y[0], Y[1], [("A.0", "B.0")], joint=[None, None])
    with pytest.raises(ValidationError, match="k=-1"):
        receptance_coupling(Y[0], Y[1], [("A.0", "B.0")], joint=[(-1.0, 0.0)])
    with pytest.raises(ValidationError, match="does not match"):
        receptance_coupling(Y[0], Y[1], [("A.0", "B.0")], joint=[Joint("A.1", "B.0", k=1.0)])


# ---------------------------------------------------------------------------- decoupling
def decoupling_case(seed: int, n_rest: int):
    """A removed subsystem R joined to the rest through DOFs of R used once each."""
    rng = np.random.default_rng(seed)
    rest, rigid, joints = random_case(seed, n_rest, int(rng.integers(0, 3)),
                                      int(rng.integers(0, 3)))
    R = network(rng, int(rng.integers(3, 6)), "R", bool(rng.integers(2)))
    rest_labels = [lab for m in rest for lab in m.labels]
    r_dofs = list(rng.choice(R.labels, int(rng.integers(1, R.n_dof)), replace=False))
    r_rigid, r_joints = [], []
    for k, x in enumerate(r_dofs):
        y = rest_labels[int(rng.integers(len(rest_labels)))]
        if k % 2 == 0:
            r_rigid.append((x, y))
        else:
            r_joints.append(Joint(x, y, k=float(rng.uniform(1e4, 1e5)),
                                  c=float(rng.uniform(0, 10))))
    return R, rest, rigid, joints, r_rigid, r_joints


@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_rest=st.integers(1, 2), extended=st.booleans())
def test_couple_then_decouple_returns_the_rest(seed, n_rest, extended):
    R, rest, rigid, joints, r_rigid, r_joints = decoupling_case(seed, n_rest)
    inter = rigid + joints + r_rigid + r_joints
    models = [R, *rest]
    AB = couple(frfs(models), inter)
    Yr = R.frf(FREQ)
    dec, info = decouple(AB, Yr, inter, extended=extended or None, return_info=True)
    rest_labels = [lab for m in rest for lab in m.labels]
    assert dec.outputs == tuple(rest_labels) and dec.inputs == tuple(rest_labels)
    ref = direct(rest, rigid, joints, rest_labels, rest_labels)
    assert block_error(dec, ref) < 1e-9
    assert isinstance(info, CouplingInfo) and info.cond.shape == FREQ.shape
    n_iface = len(r_rigid) + len(r_joints)
    assert len(info.interface) == (R.n_dof if extended else n_iface)


def test_decouple_regularized_and_extended_agree():
    R, rest, rigid, joints, r_rigid, r_joints = decoupling_case(17, 2)
    inter = rigid + joints + r_rigid + r_joints
    AB = couple(frfs([R, *rest]), inter)
    Yr = R.frf(FREQ)
    std = decouple(AB, Yr, inter)
    scale = np.abs(std.data).max()
    for kw in ({"extended": True}, {"extended": True, "regularization": {"method": "tsvd",
                                                                           "rcond": 1e-12}},
               {"regularization": {"method": "tikhonov", "alpha": 1e-10}}):
        other, info = decouple(AB, Yr, inter, return_info=True, **kw)
        np.testing.assert_allclose(other.data, std.data, rtol=0, atol=1e-9 * scale)
        assert np.all(np.isfinite(info.cond))


def test_decouple_validation():
    R, rest, rigid, joints, r_rigid, r_joints = decoupling_case(9, 1)
    inter = r_rigid + r_joints
    AB = couple(frfs([R, *rest]), inter)
    Yr = R.frf(FREQ)
    with pytest.raises(LabelError, match="R.0"):
        decouple(AB, Yr, inter, outputs=["R.0"])
    with pytest.raises(ValidationError, match="no interface DOF"):
        decouple(AB, Yr, [("X.1", "Y.2")])
    with pytest.raises(LabelError, match="not a DOF"):
        decouple(AB, Yr, inter, extended=["A.0"])
    with pytest.raises(ValidationError, match="frequency axes differ"):
        decouple(AB, R.frf(FREQ[:-1]), inter)


# ---------------------------------------------------------------------------- conditioning
def _pair_frfs(delta: np.ndarray, freq: np.ndarray, extra: int = 0):
    """Two subsystems with Y = h [[1, 1], [1, 1 + delta]] on (p1, p2) and (q1, q2), plus
    ``extra`` uncoupled DOFs each: the interface matrix of the pairs (p1=q1, p2=q2) is
    2h [[1, 1], [1, 1 + delta]], condition number ~ 4 / delta."""
    w = 2 * np.pi * freq
    h = 1.0 / (1e4 - w**2 + 1j * w * 3.0)
    n = 2 + extra
    M = np.zeros((freq.size, n, n))
    M[:, :2, :2] = 1.0
    M[:, 1, 1] += delta
    M[:, 2:, 2:] = np.eye(extra)
    Y = h[:, None, None] * M
    P = FRF(freq, Y, [f"p{k + 1}" for k in range(n)], [f"p{k + 1}" for k in range(n)])
    Q = FRF(freq, Y, [f"q{k + 1}" for k in range(n)], [f"q{k + 1}" for k in range(n)])
    return P, Q, 2 * Y[:, :2, :2]


FREQ_C = np.linspace(1.0, 40.0, 20)


def test_condition_numbers_are_reported_exactly():
    delta = np.geomspace(1e-1, 1e-6, FREQ_C.size)
    P, Q, A = _pair_frfs(delta, FREQ_C)
    _, info = couple([P, Q], [("p1", "q1"), ("p2", "q2")], return_info=True)
    np.testing.assert_allclose(info.cond, np.linalg.cond(A), rtol=1e-6)
    assert info.worst_line == (pytest.approx(FREQ_C[-1]), pytest.approx(info.cond[-1]))
    assert info.interface == ("p1=q1", "p2=q2")


# The three solver paths: LU with probe screen (few inputs), inverse + gemm with 1-norm screen
# (many inputs), exact SVD (return_info).
PATHS = [({"inputs": ["p1"]}, 0), ({}, 4), ({"return_info": True}, 0),
         ({"return_info": True}, 4)]


@pytest.mark.parametrize("kwargs, extra", PATHS)
def test_ill_conditioned_line_is_named(kwargs, extra):
    delta = np.full(FREQ_C.size, 1e-2)
    delta[7] = 1e-13
    P, Q, _ = _pair_frfs(delta, FREQ_C, extra)
    with pytest.warns(IllConditionedWarning, match=rf"{FREQ_C[7]:g} Hz") as rec:
        couple([P, Q], [("p1", "q1"), ("p2", "q2")], **kwargs)
    assert len(rec) == 1
    assert "condition number 4" in str(rec[0].message)  # ~4 / 1e-13 = 4e13


@pytest.mark.parametrize("kwargs, extra", PATHS)
def test_singular_line_raises(kwargs, extra):
    delta = np.full(FREQ_C.size, 1e-2)
    delta[5] = 0.0
    P, Q, _ = _pair_frfs(delta, FREQ_C, extra)
    with pytest.raises(SingularInterfaceError, match=rf"{FREQ_C[5]:g} Hz"):
        couple([P, Q], [("p1", "q1"), ("p2", "q2")], **kwargs)


@pytest.mark.parametrize("return_info", [False, True])
def test_single_interface_dof(return_info):
    """One interface DOF: a scalar problem (condition number 1), singular where Y_a + Y_b = 0."""
    delta = np.full(FREQ_C.size, 1e-2)
    P, Q, _ = _pair_frfs(delta, FREQ_C, 1)
    out = couple([P, Q], [("p3", "q3")], return_info=return_info)
    H, info = out if return_info else (out, None)
    h = P.data[:, 2, 2]
    np.testing.assert_allclose(H.block(["p3"], ["q3"])[:, 0, 0], h * h / (2 * h), rtol=1e-13)
    if return_info:
        np.testing.assert_array_equal(info.cond, 1.0)
    bad = Q.data.copy()
    bad[3, 2, 2] = -P.data[3, 2, 2]
    Qbad = FRF(FREQ_C, bad, Q.outputs, Q.inputs)
    with pytest.raises(SingularInterfaceError, match=rf"{FREQ_C[3]:g} Hz"):
        couple([P, Qbad], [("p3", "q3")], return_info=return_info)


def test_well_conditioned_problem_does_not_warn():
    models, rigid, joints = random_case(12, 3, 3, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        couple(frfs(models), rigid + joints)


def test_regularization():
    delta = np.full(FREQ_C.size, 1e-2)
    delta[5] = 0.0
    P, Q, _ = _pair_frfs(delta, FREQ_C)
    pairs = [("p1", "q1"), ("p2", "q2")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        H, info = couple([P, Q], pairs, regularization={"method": "tsvd", "rcond": 1e-8},
                         return_info=True)
    assert np.all(np.isfinite(H.data))
    assert info.truncated[5] == 1 and info.truncated.sum() == 1
    assert info.regularization["method"] == "tsvd"
    # On a well-posed problem a tiny rcond / alpha changes nothing, a large alpha does.
    models, rigid, joints = random_case(13, 3, 2, 2)
    Y = frfs(models)
    ref = couple(Y, rigid + joints).data
    scale = np.abs(ref).max()
    tol = roundoff(*Y)
    tsvd = couple(Y, rigid + joints, regularization={"method": "tsvd", "rcond": 1e-14}).data
    np.testing.assert_allclose(tsvd, ref, rtol=0, atol=tol)
    tik = couple(Y, rigid + joints, regularization={"method": "tikhonov", "alpha": 1e-9}).data
    np.testing.assert_allclose(tik, ref, rtol=0, atol=1e-8 * scale)
    strong = couple(Y, rigid + joints, regularization={"method": "tikhonov", "alpha": 0.5}).data
    assert np.abs(strong - ref).max() > 1e-3 * scale
    for bad in ({"method": "svd"}, {"method": "tsvd", "rcond": 2.0}, {"rcond": 1e-3},
                {"method": "tikhonov", "alpha": "x"}, {"method": "tsvd", "alpha": 1.0}):
        with pytest.raises(ValidationError, match="regularization"):
            couple(Y, rigid + joints, regularization=bad)


# ---------------------------------------------------------------------------- validation
@pytest.fixture
def two():
    rng = np.random.default_rng(21)
    return frfs([network(rng, 3, "A", True), network(rng, 3, "B", True)])


def test_validation_axes_quantities_labels(two):
    A, B = two
    with pytest.raises(ValidationError, match=r"a\.h5.*b\.h5"):
        couple([A, B.select(band=(1.0, 100.0))], [("A.0", "B.0")], names=["a.h5", "b.h5"])
    with pytest.raises(ValidationError, match=r"mixed quantities.*to\('receptance'\)"):
        couple([A, B.to("mobility")], [("A.0", "B.0")])
    with pytest.raises(LabelError, match="'B.9'"):
        couple([A, B], [("A.0", "B.9")])
    with pytest.raises(LabelError, match="'A.0' appears in both"):
        couple([A, A], [("A.0", "A.1")])
    with pytest.raises(ValidationError, match="two different DOFs"):
        couple([A, B], [("A.0", "A.0")])
    with pytest.raises(ValidationError, match="redundant"):
        couple([A, B], [("A.0", "B.0"), ("B.0", "A.1"), ("A.1", "A.0")])
    with pytest.raises(LabelError, match="no output.*'A.2'"):
        couple([A.select(outputs=["A.0", "A.1"]), B], [("A.2", "B.0")])
    with pytest.raises(LabelError, match="no input.*'B.1'"):
        couple([A, B.select(inputs=["B.0"])], [("A.0", "B.1")])
    with pytest.raises(LabelError, match="outputs.*'C.1'"):
        couple([A, B], [("A.0", "B.0")], outputs=["C.1"])
    with pytest.raises(ValidationError, match="nothing to couple"):
        couple([A, B], [])
    with pytest.raises(ValidationError, match="cannot interpret"):
        couple([A, B], [("A.0", "B.0", "B.1")])
    with pytest.raises(ValidationError, match="connects a DOF to itself"):
        couple([A, B], [Joint("A.0", "A.0", k=1.0)])
    with pytest.raises(ValidationError, match="transmits no force"):
        couple([A, B], [Joint("A.0", "B.0")])


def test_validation_joint_values(two):
    A, B = two
    for kw in ({"k": -1.0}, {"c": -2.0}, {"k": float("nan")}, {"k": float("inf")}):
        with pytest.raises(ValidationError, match="joint A.0=B.0"):
            Joint("A.0", "B.0", **kw)
    with pytest.raises(ValidationError, match="positive semidefinite"):
        JointMatrix(["A.0", "A.1"], ["B.0", "B.1"], K=-np.eye(2))
    with pytest.raises(ValidationError, match="NaN"):
        JointMatrix(["A.0"], ["B.0"], K=[[np.nan]])
    with pytest.raises(ValidationError, match="shape"):
        JointMatrix(["A.0", "A.1"], ["B.0", "B.1"], K=np.eye(3))
    with pytest.raises(ValidationError, match="lines"):
        couple([A, B], [JointMatrix(["A.0"], ["B.0"], np.ones((3, 1, 1)))])
    with pytest.raises(SingularInterfaceError, match="Hz"):
        couple([A, B], [JointMatrix(["A.0", "A.1"], ["B.0", "B.1"], K=np.ones((2, 2)))])
    with pytest.raises(ValidationError, match="non-finite"):
        FRF(A.freq, np.where(np.arange(3) == 1, np.nan, A.data), A.outputs, A.inputs)


def test_result_is_a_normal_frf(two):
    A, B = two
    H = couple([A, B], [("A.0", "B.0")], outputs=["A.1", "B.2"], inputs="A.0")
    assert H.shape == (FREQ.size, 2, 1) and H.data.dtype == np.complex128
    assert not H.data.flags.writeable
    assert H.provenance["method"] == "LM-FBS" and H.provenance["interfaces"] == ["A.0=B.0"]
    np.testing.assert_array_equal(H.block(["B.2"], ["A.0"]), H.data[:, 1:, :])
    assert H.select(outputs=["A.1"]).shape == (FREQ.size, 1, 1)


# ---------------------------------------------------------------------------- the reducer
REDUCER_FREQ = np.concatenate([np.linspace(20.0, 4000.0, 300), np.linspace(3e4, 4e4, 60)])


@pytest.mark.parametrize("coupling", ["rigid", "kramer", "nelson-crandall"])
def test_reducer_coupling_matches_full_model(coupling):
    reducer = pytest.importorskip("fbslab.models.reducer")
    A, B = reducer.subsystems(coupling=coupling)
    rigid, joints = reducer.interface(coupling=coupling)
    full = reducer.full_model(coupling=coupling)
    Y = [A.frf(REDUCER_FREQ), B.frf(REDUCER_FREQ)]
    H, info = couple(Y, list(rigid) + list(joints), return_info=True)
    ref = full.frf(REDUCER_FREQ, H.outputs, H.inputs).data
    assert block_error(H, ref) < 1e-10
    assert curve_error(H.data, ref) < 1e-8
    assert np.all(np.isfinite(info.cond))
    # receptance coupling (the paper's method; three pairs x, y, theta for Nelson-Crandall)
    pairs = [(j.a, j.b) for j in joints] or list(rigid)
    rc = receptance_coupling(Y[0], Y[1], pairs, joint=list(joints) or None)
    np.testing.assert_allclose(rc.data, H.data, rtol=0, atol=1e-12 * np.abs(H.data).max())
    # and back: removing A from the coupled reducer returns B
    dec = decouple(H, Y[0], list(rigid) + list(joints))
    assert block_error(dec, Y[1].data) < 1e-9
