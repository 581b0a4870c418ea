"""Spring-mass test networks (``fbslab.models.networks``) against hand-assembled matrices.

References: element-by-element assembly with ``fbslab.models.two_node`` written out here, the
generalised symmetric eigenproblem ``scipy.linalg.eigh(K, M)`` for modal quantities.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from conftest import eig_condition, roundoff_tol

from fbslab.errors import ValidationError
from fbslab.models import joined_networks, random_network, spring_network, two_node


def assembled(n, masses, springs, ground):
    """Reference: dense element-by-element assembly."""
    K, C = np.zeros((n, n)), np.zeros((n, n))
    for a, b, k, *c in springs:
        ix = np.ix_([a, b], [a, b])
        K[ix] += two_node(k)
        C[ix] += two_node(c[0] if c else 0.0)
    for a, k, *c in ground:
        K[a, a] += k
        C[a, a] += c[0] if c else 0.0
    return np.diag(masses), K, C


# ============================================================================ spring_network
def test_spring_network_matches_element_assembly():
    springs = [(0, 1, 3e4, 2.0), (1, 2, 5e4), (0, 3, 1e4, 0.5), (2, 3, 2e4, 1.0),
               (1, 0, 1e3, 0.1)]  # a repeated pair adds
    ground = [(3, 7e4, 4.0), (1, 1e4)]
    masses = [1.0, 0.5, 2.0, 1.5]
    m = spring_network(masses, springs, ground=ground, prefix="S.")
    M, K, C = assembled(4, masses, springs, ground)
    np.testing.assert_array_equal(m.M, M)
    # element sums in another order: one rounding per element added (7 springs and grounds)
    tol = roundoff_tol(1.0, len(springs) + len(ground))
    np.testing.assert_allclose(m.K, K, rtol=0, atol=tol * np.abs(K).max())
    np.testing.assert_allclose(m.C, C, rtol=0, atol=tol * np.abs(C).max())
    assert m.labels == ("S.0", "S.1", "S.2", "S.3") and m.name == "S"
    assert m.modes().n_rigid == 0


def test_spring_network_free_groups_have_one_rigid_mode_each():
    m = spring_network(np.ones(5), [(0, 1, 1e4), (1, 2, 2e4), (3, 4, 3e4)],
                       labels=list("abcde"))
    assert m.labels == tuple("abcde") and m.name == "network"
    assert m.modes().n_rigid == 2


def test_modal_damping_gives_the_ratio_on_every_elastic_mode():
    n, zeta = 6, 0.03
    springs = [(k, k + 1, 1e5 * (1 + k)) for k in range(n - 1)] + [(0, 4, 3e4)]
    m = spring_network(np.linspace(1.0, 2.0, n), springs, ground=[(0, 5e4)], damping_ratio=zeta)
    w2 = sla.eigh(m.K, m.M, eigvals_only=True)
    modes = m.modes()
    # the state-space eigenvalues against eigh(K, M): both backward stable, each mode within
    # round-off times its eigenvalue condition number; the damping ratio -Re(l)/|l| is the
    # absolute error of l over zeta |l|: condition kappa / zeta
    kappa = eig_condition(m)
    np.testing.assert_array_less(np.abs(modes.natural_frequencies_hz / (np.sqrt(w2) / (2 * np.pi))
                                        - 1), roundoff_tol(kappa, n))
    np.testing.assert_array_less(np.abs(modes.damping_ratios / zeta - 1),
                                 roundoff_tol(kappa / zeta, n))
    # free network: the rigid-body mode stays undamped and rigid
    free = spring_network(np.ones(4), springs[:3], damping_ratio=zeta)
    assert free.modes().n_rigid == 1
    np.testing.assert_array_less(np.abs(free.modes().damping_ratios[1:] / zeta - 1),
                                 roundoff_tol(eig_condition(free)[1:] / zeta, 4))


def test_rayleigh_damping_is_alpha_m_plus_beta_k():
    m = spring_network([1.0, 2.0, 3.0], [(0, 1, 1e4), (1, 2, 2e4)], ground=[(0, 1e4)],
                       rayleigh=(0.5, 1e-4))
    # one product and one sum per entry: a few roundings of the largest term
    np.testing.assert_allclose(m.C, 0.5 * m.M + 1e-4 * m.K, rtol=0,
                               atol=roundoff_tol(1.0, 2) * np.abs(m.C).max())


# ============================================================================ random_network
@pytest.mark.parametrize("n", [1, 2, 7, 15])
def test_random_network_matrices(n):
    m = random_network(n, seed=n, prefix="R.")
    assert m.M.shape == m.K.shape == m.C.shape == (n, n)
    assert m.labels == tuple(f"R.{k}" for k in range(n))
    for A in (m.K, m.C):
        np.testing.assert_array_equal(A, A.T)
    np.testing.assert_array_equal(m.M, np.diag(np.diag(m.M)))
    assert np.all((np.diag(m.M) >= 0.2) & (np.diag(m.M) <= 2.0))
    assert np.linalg.eigvalsh(m.K).min() > 0  # grounded: positive definite
    # positive semi-definite up to the eigensolver's round-off, c n eps ||C||
    assert np.linalg.eigvalsh(m.C).min() > -roundoff_tol(1.0, n) * np.linalg.norm(m.C, 2)
    # Topology as recorded: off-diagonal entries exactly on the chain and the cross springs.
    info = m.info
    assert info["seed"] == n and len(info["grounded"]) == max(1, n // 3)
    assert len(info["cross_springs"]) == n // 2
    links = np.zeros((n, n), bool)
    for a, b in [(k, k + 1) for k in range(n - 1)] + info["cross_springs"]:
        links[a, b] = links[b, a] = True
    np.testing.assert_array_equal((m.K != 0) & ~np.eye(n, dtype=bool), links)


def test_random_network_deterministic_by_seed():
    a, b = random_network(8, seed=42), random_network(8, seed=42)
    for x, y in ((a.M, b.M), (a.K, b.K), (a.C, b.C)):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.K, random_network(8, seed=43).K)
    rng = np.random.default_rng(42)
    first, second = random_network(8, seed=rng), random_network(8, seed=rng)
    np.testing.assert_array_equal(first.K, a.K)  # a generator seeded 42 gives the same draws
    assert not np.array_equal(first.K, second.K)  # ... and is advanced
    assert first.info["seed"] is None


@pytest.mark.parametrize("seed", range(4))
def test_grounded_versus_free_rigid_body_modes(seed):
    assert random_network(6, seed=seed).modes().n_rigid == 0
    free = random_network(6, seed=seed, grounded=False, cross_springs=seed)
    assert free.modes().n_rigid == 1
    # singular up to the eigensolver's round-off, c n eps ||K||
    assert np.linalg.eigvalsh(free.K)[0] < roundoff_tol(1.0, 6) * np.linalg.norm(free.K, 2)


def test_random_network_options():
    m = random_network(5, seed=0, cross_springs=[(0, 3), (1, 4)], grounded=[2],
                       stiffness=(1e5, 1e5), dampers=None, mass=(1.0, 1.0))
    springs = [(k, k + 1, 1e5) for k in range(4)] + [(0, 3, 1e5), (1, 4, 1e5)]
    M, K, _ = assembled(5, np.ones(5), springs, [(2, 1e5)])
    np.testing.assert_array_equal(m.M, M)
    np.testing.assert_allclose(m.K, K, rtol=0, atol=roundoff_tol(1.0, 4) * np.abs(K).max())
    np.testing.assert_array_equal(m.C, 0.0)
    z = random_network(6, seed=1, dampers=None, damping_ratio=0.01, n_ground=2)
    assert len(z.info["grounded"]) == 2
    np.testing.assert_array_less(np.abs(z.modes().damping_ratios / 0.01 - 1),
                                 roundoff_tol(eig_condition(z) / 0.01, 6))
    r = random_network(4, seed=1, dampers=None, rayleigh=(0.0, 1e-4))
    np.testing.assert_allclose(r.C, 1e-4 * r.K, rtol=roundoff_tol(1.0, 1))


def test_joined_networks_is_the_assembly_through_its_joints():
    A, B, AB, joints = case = joined_networks(5, seed=3, n_joints=2, grounded=False)
    assert case.assembled is AB and len(joints) == 2
    assert A.modes().n_rigid == B.modes().n_rigid == 1 and AB.modes().n_rigid == 1
    assert len({j.a for j in joints}) == len({j.b for j in joints}) == 2
    assert all(j.a in A.labels and j.b in B.labels for j in joints)
    assert all(1e4 <= j.k <= 1e5 and 0.5 <= j.c <= 5.0 for j in joints)
    K, C = sla.block_diag(A.K, B.K), sla.block_diag(A.C, B.C)
    labels = A.labels + B.labels
    for j in joints:
        ix = np.ix_([labels.index(j.a), labels.index(j.b)], [labels.index(j.a), labels.index(j.b)])
        K[ix] += two_node(j.k)
        C[ix] += two_node(j.c)
    order = AB.index(labels)
    # one rounding per joint element added to an entry
    tol = roundoff_tol(1.0, len(joints))
    np.testing.assert_allclose(AB.K[np.ix_(order, order)], K, rtol=0, atol=tol * np.abs(K).max())
    np.testing.assert_allclose(AB.C[np.ix_(order, order)], C, rtol=0, atol=tol * np.abs(C).max())
    again = joined_networks(5, seed=3, n_joints=2, grounded=False)
    assert again.joints == joints
    with pytest.raises(ValidationError, match="n_joints"):
        joined_networks(3, seed=0, n_joints=4)
    with pytest.raises(ValidationError, match="prefix"):
        joined_networks(3, seed=0, prefix="A.")


# ============================================================================ bad arguments
@pytest.mark.parametrize("kwargs, match", [
    ({"n": 0}, "n: must be >= 1"),
    ({"n": 2.5}, "n: expected an integer"),
    ({"seed": -1}, "seed"),
    ({"seed": "abc"}, "seed"),
    ({"stiffness": (0.0, 1.0)}, "stiffness min"),
    ({"stiffness": (2.0, 1.0)}, "stiffness: min 2 > max 1"),
    ({"dampers": (-1.0, 1.0)}, "dampers min"),
    ({"mass": (1.0,)}, "mass"),
    ({"mass": (1.0, np.inf)}, "mass max"),
    ({"cross_springs": -1}, "cross_springs"),
    ({"cross_springs": [(0, 0)]}, "cross_springs"),
    ({"cross_springs": [(0, 9)]}, "cross_springs.*out of range"),
    ({"cross_springs": [(0, 1, 2)]}, "cross_springs"),
    ({"grounded": [7]}, "grounded"),
    ({"grounded": "yes"}, "grounded"),
    ({"n_ground": 0}, "n_ground"),
    ({"n_ground": 9}, "n_ground"),
    ({"grounded": False, "n_ground": 1}, "n_ground"),
    ({"damping_ratio": -0.1}, "damping_ratio"),
    ({"rayleigh": (1.0,)}, "rayleigh"),
    ({"rayleigh": (0.0, -1.0)}, "rayleigh beta"),
    ({"labels": ["a", "b"]}, "labels"),
    ({"labels": list("abcdef"), "prefix": "A."}, "labels"),
    ({"labels": list("aabcde")}, "duplicate label"),
])
def test_random_network_bad_arguments(kwargs, match):
    args = {"n": 6, "seed": 0} | kwargs
    with pytest.raises(ValidationError, match=match):
        random_network(**args)


@pytest.mark.parametrize("args, kwargs, match", [
    (([1.0, -1.0], []), {}, "masses"),
    (([], []), {}, "masses"),
    (([1.0, 1.0], [(0, 0, 1.0)]), {}, r"springs\[0\]"),
    (([1.0, 1.0], [(0, 1, -1.0)]), {}, r"springs\[0\] k"),
    (([1.0, 1.0], [(0, 1, 1.0, np.nan)]), {}, r"springs\[0\] c"),
    (([1.0, 1.0], [(0, 1)]), {}, r"springs\[0\]: expected"),
    (([1.0, 1.0], []), {"ground": [(5, 1.0)]}, r"ground\[0\] DOF"),
    (([1.0, 1.0], []), {"ground": [(0.5, 1.0)]}, r"ground\[0\] DOF"),
])
def test_spring_network_bad_arguments(args, kwargs, match):
    with pytest.raises(ValidationError, match=match):
        spring_network(*args, **kwargs)
