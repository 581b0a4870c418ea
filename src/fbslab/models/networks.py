"""Spring-mass-damper networks: test structures with an exact ground truth.

Two builders return a :class:`~fbslab.models.LumpedModel` (translational DOFs: kg, N/m, N s/m)
whose FRFs ``LumpedModel.frf`` computes exactly:

* :func:`spring_network`, deterministic: point masses, two-node springs ``(a, b, k[, c])``
  (a spring ``k`` with an optional parallel damper ``c`` between DOFs ``a`` and ``b``) and
  grounding springs ``(a, k[, c])``;
* :func:`random_network`, seeded: a chain ``0-1-...-(n-1)`` plus random cross springs,
  optionally grounded, with random masses, stiffnesses and dampers. This is the test case of
  the coupling, decoupling and joint-identification tests and benchmarks;
* :func:`joined_networks`, seeded: two random networks ``A`` and ``B`` joined by random
  spring-dampers (:class:`~fbslab.models.Joint`) and their assembly, a joint-identification
  case with known joint parameters.

A two-node element of value ``v`` between ``a`` and ``b`` adds ``v [[1, -1], [-1, 1]]`` to the
rows/columns ``(a, b)``; a grounding element adds ``v`` to the diagonal entry ``(a, a)``.

Damping, three contributions that add up:

* discrete dampers parallel to the springs (``c`` of each element): non-proportional damping
  in general (complex modes);
* Rayleigh damping ``alpha M + beta K`` (``rayleigh=(alpha, beta)``, 1/s and s);
* modal damping of ratio ``zeta`` on every elastic mode (``damping_ratio=zeta``), the
  superposition of modal damping matrices ``C = M Phi diag(2 zeta omega_r) Phi^T M`` with the
  mass-normalised undamped modes ``K Phi = M Phi diag(omega_r^2)``, ``Phi^T M Phi = I``
  (Chopra, *Dynamics of Structures*, 4th ed., sec. 11.4, "classical damping matrix"). Rigid-body
  modes (``omega_r = 0``) stay undamped. Alone, it gives every elastic mode the damping ratio
  ``zeta`` exactly (real modes equal to the undamped ones).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg as sla

from .. import _validate as v
from ..errors import ValidationError
from .assembly import Joint, JointCase, assemble
from .lumped import LumpedModel

__all__ = ["spring_network", "random_network", "joined_networks"]


# ============================================================================ helpers
def _labels(n: int, prefix: str | None, labels: Sequence[str] | None) -> list[str]:
    if labels is None:
        prefix = "x" if prefix is None else prefix
        if not isinstance(prefix, str):
            raise ValidationError(f"prefix: expected a string, got {prefix!r}")
        return [f"{prefix}{k}" for k in range(n)]
    if prefix is not None:
        raise ValidationError("labels: give either labels or prefix, not both")
    if isinstance(labels, str) or len(labels) != n:
        raise ValidationError(f"labels: expected {n} labels, got {labels!r}")
    return list(labels)


def _dof(value: Any, what: str, n: int) -> int:
    k = v.check_integer(value, what, low=0)
    if k >= n:
        raise ValidationError(f"{what}: DOF index {k} out of range (network of {n} DOFs)")
    return k


def _elements(items: Any, what: str, n: int, n_nodes: int) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    """Node indices (m, n_nodes), values k (m,) and c (m,) of ``(node..., k[, c])`` tuples."""
    nodes, ks, cs = [], [], []
    for j, item in enumerate(items):
        w = f"{what}[{j}]"
        if isinstance(item, str) or not hasattr(item, "__len__") \
                or len(item) not in (n_nodes + 1, n_nodes + 2):
            form = "(a, b, k[, c])" if n_nodes == 2 else "(a, k[, c])"
            raise ValidationError(f"{w}: expected {form}, got {item!r}")
        idx = [_dof(item[p], f"{w} DOF", n) for p in range(n_nodes)]
        if n_nodes == 2 and idx[0] == idx[1]:
            raise ValidationError(f"{w}: both ends on DOF {idx[0]}")
        nodes.append(idx)
        ks.append(v.check_number(item[n_nodes], f"{w} k", low=0.0))
        cs.append(v.check_number(item[n_nodes + 1], f"{w} c", low=0.0) if len(item) > n_nodes + 1
                  else 0.0)
    return (np.asarray(nodes, dtype=int).reshape(-1, n_nodes), np.asarray(ks, dtype=float),
            np.asarray(cs, dtype=float))


def _add_two_node(A: np.ndarray, a: np.ndarray, b: np.ndarray, val: np.ndarray) -> None:
    """``A += val [[1, -1], [-1, 1]]`` on (a, b) for every element (unbuffered, repeats add)."""
    np.add.at(A, (a, a), val)
    np.add.at(A, (b, b), val)
    np.add.at(A, (a, b), -val)
    np.add.at(A, (b, a), -val)


def _damping_terms(damping_ratio: Any, rayleigh: Any) -> tuple[float | None, tuple | None]:
    zeta = None if damping_ratio is None else v.check_number(damping_ratio, "damping_ratio", low=0.0)
    ray = None
    if rayleigh is not None:
        try:
            alpha, beta = rayleigh
        except (TypeError, ValueError):
            raise ValidationError(f"rayleigh: expected (alpha, beta), got {rayleigh!r}") from None
        ray = (v.check_number(alpha, "rayleigh alpha", low=0.0), v.check_number(beta, "rayleigh beta",
                                                                      low=0.0))
    return zeta, ray


def _build(masses: np.ndarray, springs: tuple, ground: tuple, zeta: float | None,
           ray: tuple | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, K, C of the network (see the module docstring)."""
    n = masses.size
    M = np.diag(masses)
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    (ab, k, c), (g, kg, cg) = springs, ground
    _add_two_node(K, ab[:, 0], ab[:, 1], k)
    _add_two_node(C, ab[:, 0], ab[:, 1], c)
    np.add.at(K, (g[:, 0], g[:, 0]), kg)
    np.add.at(C, (g[:, 0], g[:, 0]), cg)
    if ray is not None:
        C += ray[0] * M + ray[1] * K
    if zeta is not None and zeta > 0:
        w2, phi = sla.eigh(K, M)  # mass-normalised: phi^T M phi = I
        w = np.sqrt(np.clip(w2, 0.0, None))
        w[w2 <= 1e-10 * max(float(np.max(np.abs(w2))), 1e-300)] = 0.0  # rigid-body modes
        Mphi = M @ phi
        C += (Mphi * (2 * zeta * w)) @ Mphi.T
    return M, K, 0.5 * (C + C.T)


def _rng(seed: Any) -> tuple[np.random.Generator, int | None]:
    """The generator of ``seed`` (a generator is used as is), and the seed to record."""
    if isinstance(seed, np.random.Generator):
        return seed, None
    s = v.check_integer(seed, "seed", low=0)
    return np.random.default_rng(s), s


def _model(labels: list[str], parts: tuple, name: str | None, prefix: str | None,
           info: dict[str, Any]) -> LumpedModel:
    if name is None:
        name = (prefix or "").rstrip(".") or "network"
    M, K, C = parts
    return LumpedModel(labels, M, K, C, name=name, info=info)


# ============================================================================ builders
def spring_network(
    masses: Any,
    springs: Sequence[Sequence[float]],
    *,
    ground: Sequence[Sequence[float]] = (),
    prefix: str | None = None,
    labels: Sequence[str] | None = None,
    damping_ratio: float | None = None,
    rayleigh: tuple[float, float] | None = None,
    name: str | None = None,
) -> LumpedModel:
    """A spring-mass-damper network from explicit masses and elements.

    Parameters
    ----------
    masses : array_like, shape (n,)
        Point masses in kg, finite and > 0 (the mass matrix is ``diag(masses)``).
    springs : sequence of (a, b, k) or (a, b, k, c)
        Two-node springs between DOF indices ``a != b`` (0-based) of stiffness ``k`` in N/m
        (>= 0), with an optional parallel damper ``c`` in N s/m (>= 0). Repeated pairs add.
    ground : sequence of (a, k) or (a, k, c), optional
        Springs (and dampers) from DOF ``a`` to the ground. None: a free network, which has
        one rigid-body mode per connected group of DOFs.
    prefix : str, optional
        DOF labels are ``f"{prefix}{k}"``, k = 0 .. n-1 (e.g. ``"A."`` gives ``A.0, A.1, ...``);
        default ``"x"`` (``x0, x1, ...``).
    labels : sequence of str, optional
        Explicit DOF labels (length n) instead of ``prefix``.
    damping_ratio : float, optional
        Modal damping ratio (dimensionless, >= 0) added on every elastic mode (module
        docstring); with no dampers and no ``rayleigh``, every elastic mode has exactly it.
    rayleigh : (alpha, beta), optional
        Rayleigh damping ``alpha M + beta K`` added (alpha in 1/s, beta in s, both >= 0).
    name : str, optional
        Model name; default the explicit ``prefix`` without a trailing dot, else ``"network"``.

    Returns
    -------
    LumpedModel
        n DOFs, ``M`` diagonal, ``K`` and ``C`` symmetric positive semi-definite.

    Raises
    ------
    ValidationError
        Naming the offending argument (``masses``, ``springs[j] k``, ``ground[j] DOF``, ...).

    Examples
    --------
    A grounded two-mass oscillator with a damper between the masses:

    >>> m = spring_network([1.0, 2.0], [(0, 1, 1e4, 2.0)], ground=[(0, 1e5)])
    >>> m.labels
    ('x0', 'x1')
    """
    try:
        ms = np.asarray(masses, dtype=float)
    except (TypeError, ValueError):
        raise ValidationError(f"masses: not a numeric array ({masses!r})") from None
    if ms.ndim != 1 or ms.size == 0:
        raise ValidationError(f"masses: expected a non-empty 1-D array, got shape {ms.shape}")
    if not np.all(np.isfinite(ms)) or np.any(ms <= 0):
        raise ValidationError(f"masses: must be finite and > 0, got {ms.tolist()}")
    n = ms.size
    labs = _labels(n, prefix, labels)
    zeta, ray = _damping_terms(damping_ratio, rayleigh)
    sp = _elements(springs, "springs", n, 2)
    gr = _elements(ground or (), "ground", n, 1)
    info = {"generator": "fbslab.models.spring_network", "damping_ratio": zeta,
            "rayleigh": None if ray is None else list(ray)}
    return _model(labs, _build(ms, sp, gr, zeta, ray), name, prefix,
                  info)


def random_network(
    n: int,
    *,
    seed: int | np.random.Generator,
    prefix: str | None = None,
    labels: Sequence[str] | None = None,
    cross_springs: int | Sequence[tuple[int, int]] | None = None,
    grounded: bool | Sequence[int] = True,
    n_ground: int | None = None,
    stiffness: tuple[float, float] = (1e4, 1e5),
    dampers: tuple[float, float] | None = (0.5, 5.0),
    mass: tuple[float, float] = (0.2, 2.0),
    damping_ratio: float | None = None,
    rayleigh: tuple[float, float] | None = None,
    name: str | None = None,
) -> LumpedModel:
    """A seeded random spring-mass-damper network: a chain plus random cross springs.

    The DOFs ``0 .. n-1`` are joined by a chain of springs ``(k, k+1)`` (so the network is
    connected), plus ``cross_springs`` springs between random pairs of distinct DOFs; each
    spring has a parallel damper (non-proportional damping). Grounding springs (with dampers)
    at some DOFs remove the rigid-body mode. Masses, stiffnesses and damper rates are drawn
    uniformly from their ranges; the matrices are assembled as by :func:`spring_network`.

    Parameters
    ----------
    n : int
        Number of DOFs (>= 1; >= 2 when there are cross springs).
    seed : int or numpy.random.Generator
        Seed (>= 0) of a new ``numpy.random.default_rng``, or a generator to draw from (it is
        advanced: successive calls give different networks). Same seed and arguments, same
        network.
    prefix : str, optional
        DOF labels are ``f"{prefix}{k}"`` (e.g. ``"A."`` gives ``A.0, A.1, ...``); default
        ``"x"``.
    labels : sequence of str, optional
        Explicit DOF labels (length n) instead of ``prefix``.
    cross_springs : int or sequence of (a, b), optional
        Number of cross springs between random distinct DOFs (default ``n // 2``), or their
        DOF pairs (stiffness and damper still random).
    grounded : bool or sequence of int
        True: ``n_ground`` grounding springs at distinct random DOFs (no rigid-body mode, K
        positive definite); False: free (exactly one rigid-body mode, the translation); a
        sequence: the grounded DOF indices.
    n_ground : int, optional
        Number of grounding springs when ``grounded`` is True (1 .. n; default
        ``max(1, n // 3)``).
    stiffness : (min, max)
        Range of the spring and grounding stiffnesses in N/m (0 < min <= max).
    dampers : (min, max) or None
        Range of the parallel dampers in N s/m (0 <= min <= max); None: no dampers.
    mass : (min, max)
        Range of the point masses in kg (0 < min <= max).
    damping_ratio : float, optional
        Modal damping ratio added on every elastic mode (see :func:`spring_network`); with
        ``dampers=None`` the network is classically damped with exactly this ratio.
    rayleigh : (alpha, beta), optional
        Rayleigh damping ``alpha M + beta K`` added (alpha in 1/s, beta in s).
    name : str, optional
        Model name; default the explicit ``prefix`` without a trailing dot, else ``"network"``.

    Returns
    -------
    LumpedModel
        ``info`` records the generator's arguments (seed None when a generator was given).

    Raises
    ------
    ValidationError
        Naming the offending argument (``n``, ``seed``, ``stiffness min``, ...).

    Examples
    --------
    Two subsystems for a coupling exercise, drawn from one generator:

    >>> rng = np.random.default_rng(1)
    >>> A = random_network(6, seed=rng, prefix="A.")
    >>> B = random_network(5, seed=rng, prefix="B.", grounded=False)
    >>> B.modes().n_rigid
    1
    """
    n = v.check_integer(n, "n", low=1)
    rng, seed_info = _rng(seed)
    labs = _labels(n, prefix, labels)
    k_range = v.check_range(stiffness, "stiffness", strict=True)
    c_range = None if dampers is None else v.check_range(dampers, "dampers")
    m_range = v.check_range(mass, "mass", strict=True)
    zeta, ray = _damping_terms(damping_ratio, rayleigh)
    # ------------------------------------------------------------ topology
    if cross_springs is None:
        cross_springs = n // 2
    if isinstance(cross_springs, int | np.integer) and not isinstance(cross_springs, bool):
        m = v.check_integer(cross_springs, "cross_springs", low=0)
        if m and n < 2:
            raise ValidationError(f"cross_springs: {m} cross springs need n >= 2, got n={n}")
        a = rng.integers(n, size=m)
        pairs = np.stack([a, (a + rng.integers(1, n, size=m)) % n], axis=1) if m else \
            np.zeros((0, 2), int)
    else:
        if isinstance(cross_springs, str | bool):
            raise ValidationError(f"cross_springs: expected a count or (a, b) pairs, got "
                                  f"{cross_springs!r}")
        pairs = np.zeros((0, 2), int)
        for j, p in enumerate(cross_springs):
            if isinstance(p, str) or not hasattr(p, "__len__") or len(p) != 2:
                raise ValidationError(f"cross_springs[{j}]: expected a pair (a, b), got {p!r}")
            pairs = np.concatenate([pairs, _elements([(*p, 0.0)], f"cross_springs[{j}]", n,
                                                     2)[0]])
    chain = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    ab = np.concatenate([chain, pairs]).astype(int)
    if isinstance(grounded, bool | np.bool_):
        if n_ground is not None and not grounded:
            raise ValidationError("n_ground: only with grounded=True")
        n_g = max(1, n // 3) if n_ground is None else v.check_integer(n_ground, "n_ground", low=1)
        if n_g > n:
            raise ValidationError(f"n_ground: {n_g} grounding springs on {n} DOFs")
        g_dofs = None if grounded else np.zeros(0, int)
    else:
        if n_ground is not None:
            raise ValidationError("n_ground: only with grounded=True (not with DOF indices)")
        if isinstance(grounded, str):
            raise ValidationError(f"grounded: expected True, False or DOF indices, got "
                                  f"{grounded!r}")
        g_dofs = np.array([_dof(d, f"grounded[{j}]", n) for j, d in enumerate(grounded)], int)
    # ------------------------------------------------------------ draws (fixed order)
    k = rng.uniform(*k_range, ab.shape[0])
    c = rng.uniform(*c_range, ab.shape[0]) if c_range else np.zeros(ab.shape[0])
    if g_dofs is None:
        g_dofs = np.sort(rng.choice(n, n_g, replace=False))
    kg = rng.uniform(*k_range, g_dofs.size)
    cg = rng.uniform(*c_range, g_dofs.size) if c_range else np.zeros(g_dofs.size)
    masses = rng.uniform(*m_range, n)
    info = {"generator": "fbslab.models.random_network", "n": n, "seed": seed_info,
            "cross_springs": pairs.tolist(), "grounded": g_dofs.tolist(),
            "stiffness": list(k_range), "dampers": None if c_range is None else list(c_range),
            "mass": list(m_range), "damping_ratio": zeta,
            "rayleigh": None if ray is None else list(ray)}
    parts = _build(masses, (ab, k, c), (g_dofs[:, None], kg, cg), zeta, ray)
    return _model(labs, parts, name, prefix, info)


def joined_networks(
    n: int,
    *,
    seed: int | np.random.Generator,
    n_joints: int = 3,
    joint_stiffness: tuple[float, float] = (1e4, 1e5),
    joint_damping: tuple[float, float] = (0.5, 5.0),
    prefixes: tuple[str, str] = ("A.", "B."),
    **network_options: Any,
) -> JointCase:
    """Two random networks joined by random spring-dampers: a joint-identification case.

    ``A`` and ``B`` are :func:`random_network` s of n DOFs (labels ``A.0 ..``, ``B.0 ..``),
    drawn in that order from one generator; then ``n_joints`` joints
    ``Joint(A.i, B.j, k, c)`` between distinct random DOFs of each side, with ``k`` and ``c``
    uniform in their ranges; ``assembled`` is ``assemble([A, B], joints=joints)``.

    Parameters
    ----------
    n : int
        DOFs of each network.
    seed : int or numpy.random.Generator
        As for :func:`random_network`.
    n_joints : int
        Number of joints (1 .. n).
    joint_stiffness : (min, max)
        Range of the joint stiffnesses in N/m (0 < min <= max).
    joint_damping : (min, max)
        Range of the joint viscous dampings in N s/m (0 <= min <= max).
    prefixes : (str, str)
        Label prefixes of A and B (distinct).
    **network_options
        Further arguments of :func:`random_network` for both networks (``grounded``,
        ``stiffness``, ``dampers``, ``damping_ratio``, ...).

    Returns
    -------
    JointCase
        ``(A, B, assembled, joints)``; unpacks like a tuple.
    """
    for key in ("prefix", "labels", "name", "seed"):
        if key in network_options:
            raise ValidationError(f"{key}: not an option of joined_networks (use prefixes)")
    n = v.check_integer(n, "n", low=1)
    m = v.check_integer(n_joints, "n_joints", low=1)
    if m > n:
        raise ValidationError(f"n_joints: {m} joints between networks of {n} DOFs")
    k_range = v.check_range(joint_stiffness, "joint_stiffness", strict=True)
    c_range = v.check_range(joint_damping, "joint_damping")
    if isinstance(prefixes, str) or len(prefixes) != 2 or prefixes[0] == prefixes[1]:
        raise ValidationError(f"prefixes: expected two distinct prefixes, got {prefixes!r}")
    rng, _ = _rng(seed)
    A = random_network(n, seed=rng, prefix=prefixes[0], **network_options)
    B = random_network(n, seed=rng, prefix=prefixes[1], **network_options)
    a = rng.choice(n, m, replace=False)
    b = rng.choice(n, m, replace=False)
    k = rng.uniform(*k_range, m)
    c = rng.uniform(*c_range, m)
    joints = [Joint(A.labels[i], B.labels[j], k=float(kk), c=float(cc))
              for i, j, kk, cc in zip(a, b, k, c)]
    name = f"{A.name}{B.name}" if A.name != B.name else "assembly"
    return JointCase(A, B, assemble([A, B], joints=joints, name=name), joints)
