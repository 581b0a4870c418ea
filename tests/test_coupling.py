"""LM-FBS coupling, receptance coupling and decoupling against the exact assembled model.

Reference everywhere: the primal assembly of the lumped models (``fbslab.models.assemble``)
and the direct inversion of its dynamic stiffness (``LumpedModel.frf``), which is exact.

Tolerances are round-off bounds from the conditioning (tests/conftest.py), line by line:
``coupling_tol`` against the assembled model (its condition number, and the subsystems' times
the interface matrix's), ``roundoff`` between two computations of the same coupling from the
same subsystem FRFs (eps times the interface matrix's condition number, in units of the
largest uncoupled receptance on that line).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import coupling_tol, roundoff_tol
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fbslab import FRF, Joint, LumpedModel, assemble
from fbslab.coupling import (
    CouplingInfo,
    JointMatrix,
    couple,
    couple_to_file,
    decouple,
    receptance_coupling,
)
from fbslab.errors import (
    IllConditionedWarning,
    LabelError,
    SingularInterfaceError,
    ValidationError,
)
from fbslab.frf import write_streaming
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


def interface_cond(Y, interfaces) -> np.ndarray:
    """Per-line condition number of the interface matrix of a coupling (CouplingInfo)."""
    one = Y[0].outputs[0]
    return couple(Y, interfaces, outputs=[one], inputs=[Y[0].inputs[0]], return_info=True)[1].cond


def roundoff(*Y: FRF, cond, out) -> np.ndarray:
    """Per-line absolute round-off of a coupling step giving ``out``, in units of the largest
    uncoupled receptance or coupled value on the line (a free subsystem's rigid-body receptance
    at low frequency cancels against the interface term, so the coupled value can be much
    smaller than the terms that produce it; at a coupled resonance much larger):
    ``roundoff_tol(cond)`` for the step itself, plus ``cond`` times the data's own
    inconsistency, measured as its non-reciprocity ``|Y - Y^T| / |Y|`` (two algorithms, or
    H and H^T, use different triangles of Y). Shape (n_freq,)."""
    n = sum(len(y.outputs) for y in Y)
    out = out.data if isinstance(out, FRF) else np.asarray(out)
    scale = np.max([np.abs(y.data).max(axis=(1, 2)) for y in Y], axis=0)
    asym_scale = scale.copy()
    scale = np.maximum(scale, np.abs(out).reshape(out.shape[0], -1).max(axis=1))
    asym = np.zeros_like(scale)
    for y in Y:
        if y.outputs == y.inputs:
            d = np.abs(y.data - y.data.transpose(0, 2, 1)).max(axis=(1, 2))
            asym = np.maximum(asym, d / asym_scale)
    return (roundoff_tol(cond, n) + np.asarray(cond) * asym) * scale


def assert_lines(H, R, atol_lines) -> None:
    """``max |H - R| <= atol`` on every line (arrays (n_freq, ...), atol shape (n_freq,))."""
    H = H.data if isinstance(H, FRF) else np.asarray(H)
    err = np.abs(H - np.asarray(R)).reshape(H.shape[0], -1).max(axis=1)
    ratio = err / atol_lines
    assert np.all(ratio <= 1.0), (int(np.argmax(ratio)), float(ratio.max()))


def assert_exact(H: FRF, models, assembled, cond, freq=FREQ, bias=0.0) -> None:
    """``H`` equals the direct inversion of ``assembled`` within :func:`coupling_tol`
    (relative to each line's largest coupled value) plus ``bias`` (relative to the largest
    uncoupled receptance); ``cond``: the interface matrix's, per line."""
    full = assembled.frf(freq, assembled.all_labels, assembled.all_labels)
    ref = full.block(H.outputs, H.inputs)
    yc = np.abs(full.data).max(axis=(1, 2))
    y = np.max([np.abs(m.frf(freq).data).max(axis=(1, 2)) for m in models], axis=0)
    tol = coupling_tol(assembled, models, freq, cond, full.data) * yc + bias * y
    assert_lines(H, ref, tol)


# ---------------------------------------------------------------------------- LM-FBS vs exact
@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_sub=st.integers(3, 4), n_rigid=st.integers(1, 4),
       n_joint=st.integers(1, 4), grounded=st.booleans())
def test_couple_equals_direct_inversion(seed, n_sub, n_rigid, n_joint, grounded):
    models, rigid, joints = random_case(seed, n_sub, n_rigid, n_joint, grounded)
    H, info = couple(frfs(models), rigid + joints, return_info=True)
    labels = [lab for m in models for lab in m.labels]
    assert H.outputs == tuple(labels) and H.inputs == tuple(labels)
    assert_exact(H, models, assemble(models, rigid=rigid, joints=joints), info.cond)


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
    assert_lines(part.data, full.block(outs, ins),
                 2 * roundoff(*Y, cond=interface_cond(Y, rigid + joints), out=part))


@PROPS
@given(seed=st.integers(0, 2**32 - 1), n_rigid=st.integers(1, 3), n_joint=st.integers(0, 3))
def test_reciprocity_is_preserved(seed, n_rigid, n_joint):
    models, rigid, joints = random_case(seed, 3, n_rigid, n_joint)
    Y = frfs(models)
    H = couple(Y, rigid + joints).data
    assert_lines(H, H.transpose(0, 2, 1),
                 2 * roundoff(*Y, cond=interface_cond(Y, rigid + joints), out=H))


def test_multi_point_and_same_subsystem_pairs():
    rng = np.random.default_rng(7)
    A, B, C = (network(rng, 4, p, True) for p in "ABC")
    rigid = [("A.0", "B.0"), ("A.0", "C.0"), ("B.1", "B.3")]  # A.0 in two pairs; B.1=B.3 inside B
    joints = [Joint("C.1", "C.2", k=3e4, c=2.0), Joint("A.3", "C.3", k=5e4, m=0.01)]
    Y = frfs([A, B, C])
    H, info = couple(Y, rigid + joints, return_info=True)
    assert_exact(H, [A, B, C], assemble([A, B, C], rigid=rigid, joints=joints), info.cond)
    # both sides of a rigid pair are given explicitly and are equal
    assert_lines(H.block(["B.0"]), H.block(["C.0"]), 2 * roundoff(*Y, cond=info.cond, out=H))


def test_grounded_joint():
    rng = np.random.default_rng(3)
    A, B = network(rng, 3, "A", False), network(rng, 3, "B", False)
    inter = [("A.2", "B.0"), Joint("A.0", None, k=2e4, c=3.0)]
    H, info = couple(frfs([A, B]), inter, return_info=True)
    asm = assemble([A, B], rigid=[("A.2", "B.0")], joints=[Joint("A.0", None, k=2e4, c=3.0)])
    assert_exact(H, [A, B], asm, info.cond)


def test_joint_matrix_constant_and_tabulated():
    rng = np.random.default_rng(11)
    A, B = network(rng, 4, "A", True), network(rng, 3, "B", False)
    a, b = ["A.1", "A.3"], ["B.0", "B.2"]
    G = rng.standard_normal((2, 2))
    Kj = G @ G.T * 3e4 + 1e4 * np.eye(2)
    Cj = np.array([[4.0, 1.0], [1.0, 2.0]])
    Mj = np.array([[0.02, 0.0], [0.0, 0.01]])
    jm = JointMatrix(a, b, K=Kj, C=Cj, M=Mj)
    Y = frfs([A, B])
    H, info = couple(Y, [jm], return_info=True)
    blk = lambda X: np.block([[X, -X], [-X, X]])  # noqa: E731
    ref_model = assemble([A, B]).with_element(a + b, K=blk(Kj), C=blk(Cj), M=blk(Mj))
    assert_exact(H, [A, B], ref_model, info.cond)
    tab = JointMatrix(a, b, jm.impedance(2 * np.pi * FREQ))
    H2 = couple(Y, [tab])
    assert_lines(H2, H.data, 2 * roundoff(*Y, cond=info.cond, out=H))
    # a JointMatrix with a diagonal Z is a set of scalar joints
    Kd = np.diag([2e4, 5e4])
    H3, info3 = couple(Y, [JointMatrix(a, b, Kd)], return_info=True)
    H4 = couple(Y, [Joint("A.1", "B.0", k=2e4), Joint("A.3", "B.2", k=5e4)])
    assert_lines(H3, H4.data, 2 * roundoff(*Y, cond=info3.cond, out=H4))


def test_other_quantities_couple_consistently():
    models, rigid, joints = random_case(5, 3, 2, 2)
    Y = frfs(models)
    ref, info = couple(Y, rigid + joints, return_info=True)
    for q in ("mobility", "accelerance"):
        Yq = [y.to(q) for y in Y]
        Hq = couple(Yq, rigid + joints)
        assert Hq.quantity == q
        # (i w)^p times a coupling: the coupling's round-off, in units of the converted Y
        assert_lines(Hq, ref.to(q).data, 2 * roundoff(*Yq, cond=info.cond, out=Hq))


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
    lm, info = couple(Y, inter, return_info=True)
    assert rc.outputs == lm.outputs and rc.inputs == lm.inputs
    assert_lines(rc, lm.data, 2 * roundoff(*Y, cond=info.cond, out=lm))
    assert_exact(rc, [A, B], assemble([A, B], rigid=rigid, joints=joints), info.cond)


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
    lm, info = couple(Y, joints, outputs=outs, inputs=ins, return_info=True)
    assert_lines(rc, lm.data, 2 * roundoff(*Y, cond=info.cond, out=lm))
    assert_exact(rc, [A, B], assemble([A, B], joints=joints), info.cond)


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
    AB, info_c = couple(frfs(models), inter, return_info=True)
    Yr = R.frf(FREQ)
    dec, info = decouple(AB, Yr, inter, extended=extended or None, return_info=True)
    rest_labels = [lab for m in rest for lab in m.labels]
    assert dec.outputs == tuple(rest_labels) and dec.inputs == tuple(rest_labels)
    # the coupling's round-off, amplified once more by the decoupling's interface matrix
    assert_exact(dec, models, assemble(rest, rigid=rigid, joints=joints), info_c.cond * info.cond)
    assert isinstance(info, CouplingInfo) and info.cond.shape == FREQ.shape
    n_iface = len(r_rigid) + len(r_joints)
    assert len(info.interface) == (R.n_dof if extended else n_iface)


def test_decouple_regularized_and_extended_agree():
    R, rest, rigid, joints, r_rigid, r_joints = decoupling_case(17, 2)
    inter = rigid + joints + r_rigid + r_joints
    models = [R, *rest]
    AB, info_c = couple(frfs(models), inter, return_info=True)
    Yr = R.frf(FREQ)
    rest_model = assemble(rest, rigid=rigid, joints=joints)
    for kw in ({}, {"extended": True}, {"extended": True,
                                        "regularization": {"method": "tsvd", "rcond": 1e-12}},
               {"regularization": {"method": "tikhonov", "alpha": 1e-10}}):
        other, info = decouple(AB, Yr, inter, return_info=True, **kw)
        # each exact for consistent data (to the coupling's round-off amplified by the
        # decoupling's interface matrix), plus the Tikhonov filter's relative bias
        # (alpha cond)^2 (1 - s^2 / (s^2 + (a s_max)^2)), in units of |Y|
        bias = (kw.get("regularization", {}).get("alpha", 0.0) * info.cond) ** 2
        assert_exact(other, models, rest_model, info_c.cond * info.cond, bias=bias)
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
    # singular values of a 2x2 to eps s_max: the condition number to eps cond (relative)
    np.testing.assert_array_less(np.abs(info.cond / np.linalg.cond(A) - 1),
                                 roundoff_tol(np.linalg.cond(A), 2))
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
    # a scalar problem, condition 1: a few roundings
    np.testing.assert_allclose(H.block(["p3"], ["q3"])[:, 0, 0], h * h / (2 * h),
                               rtol=roundoff_tol(1.0, 4))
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
    ref, info = couple(Y, rigid + joints, return_info=True)
    ref = ref.data
    scale = np.abs(ref).max()
    tol = 2 * roundoff(*Y, cond=info.cond, out=ref)
    tsvd = couple(Y, rigid + joints, regularization={"method": "tsvd", "rcond": 1e-14}).data
    assert_lines(tsvd, ref, tol)  # nothing truncated: the SVD solve, round-off apart
    tik = couple(Y, rigid + joints, regularization={"method": "tikhonov", "alpha": 1e-9}).data
    # the filter's relative bias (alpha cond)^2, on top of round-off
    ymax = np.max([np.abs(y.data).max(axis=(1, 2)) for y in Y], axis=0)
    assert_lines(tik, ref, tol + (1e-9 * info.cond) ** 2 * ymax)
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
    assert_exact(H, [A, B], full, info.cond, REDUCER_FREQ)
    assert np.all(np.isfinite(info.cond))
    # receptance coupling (the paper's method; three pairs x, y, theta for Nelson-Crandall)
    pairs = [(j.a, j.b) for j in joints] or list(rigid)
    rc = receptance_coupling(Y[0], Y[1], pairs, joint=list(joints) or None)
    assert_lines(rc, H.data, 2 * roundoff(*Y, cond=info.cond, out=H))
    # and back: removing A from the coupled reducer returns B
    dec, info_d = decouple(H, Y[0], list(rigid) + list(joints), return_info=True)
    assert_exact(dec, [A, B], B, info.cond * info_d.cond, REDUCER_FREQ)


# ---------------------------------------------------------------------------- memory, streaming
def test_couple_to_file_streams_in_chunks_and_equals_couple(tmp_path):
    models, rigid, joints = random_case(31, 3, 2, 2)
    Y = frfs(models)
    ref, info = couple(Y, rigid + joints, return_info=True)
    path = tmp_path / "C.h5"
    n = len(ref.outputs)
    outs, ins, sinfo = couple_to_file(path, Y, rigid + joints, chunk_bytes=16 * n * n * 7,
                                      provenance={"note": "streamed"})
    H = FRF.read(path)
    assert (outs, ins) == (ref.outputs, ref.inputs) == (H.outputs, H.inputs)
    # the same arithmetic line by line (a few ulps for alignment-dependent BLAS kernels)
    assert_lines(H, ref.data, 8 * np.finfo(float).eps * np.abs(ref.data).reshape(FREQ.size, -1)
                 .max(axis=1))
    np.testing.assert_array_equal(sinfo.cond, info.cond)
    prov = H.provenance
    assert prov["note"] == "streamed" and prov["method"] == "LM-FBS"
    assert prov["worst_line_hz"] == info.worst_line[0]


def test_in_memory_result_that_does_not_fit_is_refused_before_computing(monkeypatch):
    models, rigid, joints = random_case(32, 2, 1, 1)
    Y = frfs(models)
    n = sum(m.n_dof for m in models)
    monkeypatch.setenv("FBSLAB_MEMORY", str(16 * FREQ.size * n * n // 2))  # half the output
    with pytest.raises(ValidationError, match=r"needs .* available.*outputs=/inputs="):
        couple(Y, rigid + joints)
    # a block that fits is computed
    H = couple(Y, rigid + joints, outputs=[models[0].labels[0]], inputs=[models[0].labels[0]])
    assert H.shape == (FREQ.size, 1, 1)


def test_write_streaming_is_all_or_nothing(tmp_path):
    f = np.linspace(1.0, 10.0, 10)
    data = np.arange(10 * 2 * 3, dtype=complex).reshape(10, 2, 3)
    path = tmp_path / "s.h5"
    write_streaming(path, f, ["a", "b"], ["x", "y", "z"], "mobility",
                    [(slice(0, 4), data[:4]), (slice(4, 10), data[4:])], {"k": 1})
    back = FRF.read(path)
    np.testing.assert_array_equal(back.data, data)
    assert back.quantity == "mobility" and back.provenance == {"k": 1}
    for blocks, match in (([(slice(0, 4), data[:4])], "never written"),
                          ([(slice(0, 4), data[:3])], "shape"),
                          ([(slice(0, 10), np.where(data == 5, np.nan, data))], "non-finite")):
        with pytest.raises(ValidationError, match=match):
            write_streaming(path, f, ["a", "b"], ["x", "y", "z"], "mobility", blocks)
        np.testing.assert_array_equal(FRF.read(path).data, data)  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.h5"]


# ============================================================================ shared kernels
def _stack_with_singular_values(rng, s: np.ndarray) -> np.ndarray:
    """Complex matrices ``U diag(s) V^H`` (random unitary U, V) per row of ``s`` (..., n)."""
    n = s.shape[-1]

    def unitary(shape):
        q, _ = np.linalg.qr(rng.standard_normal(shape) + 1j * rng.standard_normal(shape))
        return q

    U, V = unitary((*s.shape[:-1], n, n)), unitary((*s.shape[:-1], n, n))
    return (U * s[..., None, :]) @ np.conj(np.swapaxes(V, -1, -2))


def test_kernels_condition_number_and_singular_limit():
    from fbslab.coupling import line_cond, singular_limit

    rng = np.random.default_rng(31)
    n = 4
    s = np.sort(10.0 ** rng.uniform(-6, 2, (2, 5, n)), axis=-1)[..., ::-1].copy()
    s[1, 2, -1] = 0.0  # a rank-deficient line
    A = _stack_with_singular_values(rng, s)
    c = line_cond(A)
    exact = s[..., 0] / np.where(s[..., -1] > 0, s[..., -1], np.nan)
    good = np.isfinite(exact)
    # the SVD's singular values err by ~ n eps s_max: cond by roundoff_tol(cond, n) relative
    assert np.all(np.abs(c[good] / exact[good] - 1) <= roundoff_tol(exact[good], n) * 10)
    assert c[1, 2] >= singular_limit(n)  # numerically singular by the shared policy
    assert c.shape == (2, 5)
    assert singular_limit(n) == 1.0 / (n * np.finfo(float).eps)
    assert np.array_equal(line_cond(np.zeros((3, 2, 0))), np.ones(3))


def test_kernels_inverses_solves_and_their_singular_line_policies():
    from fbslab.coupling import inv_lines, line_cond, pinv_lines, solve_lines

    rng = np.random.default_rng(32)
    n = 3
    s = np.sort(10.0 ** rng.uniform(-3, 1, (6, n)), axis=-1)[:, ::-1].copy()
    A = _stack_with_singular_values(rng, s)
    A[4] = 0.0  # exactly singular: LAPACK meets a zero pivot
    cond = line_cond(A)
    good = cond < 1e8
    eye = np.eye(n)
    tol = roundoff_tol(cond[good], n)[:, None, None] * 10
    # a mask: inverses on the good lines, NaN on the others
    X = inv_lines(A, good)
    assert np.all(np.isnan(X[~good]))
    assert np.all(np.abs(X[good] @ A[good] - eye) <= tol)
    # no mask and a zero pivot: the pseudo-inverse on every line (the inverse on the good ones)
    X = inv_lines(A)
    assert np.all(np.abs(X[good] @ A[good] - eye) <= tol)
    assert np.array_equal(X[4], np.zeros((n, n)))  # pinv(0) = 0
    B = rng.standard_normal((6, n, 2)) + 0j
    Xs = solve_lines(A, B)
    assert np.array_equal(Xs[4], np.zeros((n, 2)))
    ref = np.linalg.solve(A[good], B[good])
    scale = np.abs(ref).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(Xs[good] - ref) <= tol * scale)
    # tall blocks: the least-squares solution operator, (n, m)
    T = rng.standard_normal((6, 5, n)) + 1j * rng.standard_normal((6, 5, n))
    P = pinv_lines(T, good)
    assert P.shape == (6, n, 5) and np.all(np.isnan(P[~good]))
    ct = line_cond(T[good])
    assert np.all(np.abs(P[good] @ T[good] - eye) <= roundoff_tol(ct, 5)[:, None, None] * 10)


def test_couple_interface_kernel_forms_agree_and_batch_over_groups():
    """The solved and the explicit-inverse forms of the interface kernel agree (two backward-
    stable evaluations of the same formula), with a group axis in front of the lines."""
    from fbslab.coupling import couple_interface, line_cond

    rng = np.random.default_rng(33)
    G, f, n = 3, 7, 2
    Y = rng.standard_normal((G, f, 2 * n, 2 * n)) + 1j * rng.standard_normal((G, f, 2 * n, 2 * n))
    Y = Y + np.swapaxes(Y, -1, -2)
    Z = rng.standard_normal((G, f, n, n)) + 1j * rng.standard_normal((G, f, n, n))
    YC = couple_interface(Y, Z)
    YC2, GO, YS, L, D = couple_interface(Y, Z, inverse=True)
    assert YC.shape == YC2.shape == (G, f, 2 * n, 2 * n)
    kappa = line_cond(np.eye(n) + Z @ YS)
    scale = np.abs(Y).max(axis=(-1, -2)) * (1 + np.abs(D).max(axis=(-1, -2))
                                            * np.abs(GO).max(axis=(-1, -2)))
    err = np.abs(YC - YC2).max(axis=(-1, -2))
    assert np.all(err <= roundoff_tol(kappa, 2 * n) * 10 * scale)
    # each group equals its own unbatched call (the same operations, to round-off)
    err1 = np.abs(couple_interface(Y[1], Z[1]) - YC[1]).max(axis=(-1, -2))
    assert np.all(err1 <= roundoff_tol(kappa[1], 2 * n) * 10 * scale[1])
