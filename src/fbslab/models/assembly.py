"""Assembly of lumped models: rigid connections (shared DOFs) and joint elements.

A rigid connection ``a = b`` keeps DOF ``a`` and makes ``b`` an alias of it (primal assembly
with a Boolean localisation matrix ``L``: ``M_c = L^T M L`` and likewise for C and K).
A joint between ``a`` and ``b`` is a massless spring-damper (optionally with an inertance
``m``), with the sign convention of DESIGN.md: it applies ``-Z_J (u_a - u_b)`` to ``a`` and
``+Z_J (u_a - u_b)`` to ``b``, ``Z_J = k + i omega c - omega^2 m``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import LabelError, ValidationError
from .lumped import LumpedModel

__all__ = ["Joint", "JointCase", "assemble", "two_node"]


def two_node(value: float) -> np.ndarray:
    """Element matrix ``value * [[1, -1], [-1, 1]]`` of a two-node spring, damper or inertance."""
    return value * np.array([[1.0, -1.0], [-1.0, 1.0]])


@dataclass(frozen=True)
class Joint:
    """A joint between DOF ``a`` and DOF ``b``: ``Z_J = k + i omega c - omega^2 m``.

    Units follow the DOFs: N/m, N s/m, kg for translations; N m/rad, N m s/rad, kg m^2 for
    rotations. ``b=None`` grounds ``a``.
    """

    a: str
    b: str | None
    k: float = 0.0
    c: float = 0.0
    m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("k", "c", "m"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValidationError(f"joint {self.a}={self.b}: {name}={v} is not finite")
        if self.k < 0 or self.c < 0:
            raise ValidationError(
                f"joint {self.a}={self.b}: k={self.k} and c={self.c} must be >= 0"
            )

    def impedance(self, omega: np.ndarray) -> np.ndarray:
        """``Z_J(omega)``, complex, shape (n_freq,)."""
        w = np.asarray(omega, dtype=float)
        return self.k + 1j * w * self.c - w**2 * self.m


class JointCase(NamedTuple):
    """A joint-identification case: subsystems ``A`` and ``B``, their assembly through the
    joints (the ground truth of the coupled FRFs) and the joints (the parameters to find)."""

    A: LumpedModel
    B: LumpedModel
    assembled: LumpedModel
    joints: list[Joint]


def assemble(
    models: Sequence[LumpedModel],
    rigid: Sequence[tuple[str, str]] = (),
    joints: Sequence[Joint] = (),
    name: str = "assembly",
) -> LumpedModel:
    """Assemble models into one, with rigid connections and joints.

    Parameters
    ----------
    models : sequence of LumpedModel
        Their DOF labels must be unique across models.
    rigid : sequence of (a, b)
        Rigid connections ``u_a = u_b``; ``b`` survives as an alias of ``a``.
    joints : sequence of Joint
        Spring-damper(-inertance) elements between DOFs (or to ground).

    Returns
    -------
    LumpedModel
    """
    labels: list[str] = []
    aliases: dict[str, str] = {}
    for mdl in models:
        labels.extend(mdl.labels)
        aliases.update(mdl.aliases)
    seen: set[str] = set()
    for lab in labels + list(aliases):
        if lab in seen:
            raise LabelError(f"{name}: DOF label {lab!r} appears in more than one model")
        seen.add(lab)
    n = len(labels)
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    pos = 0
    for mdl in models:
        s = slice(pos, pos + mdl.n_dof)
        M[s, s], K[s, s], C[s, s] = mdl.M, mdl.K, mdl.C
        pos += mdl.n_dof
    index = {lab: k for k, lab in enumerate(labels)}

    def resolve(lab: str) -> int:
        lab = aliases.get(lab, lab)
        if lab not in index:
            raise LabelError(f"{name}: unknown DOF label {lab!r}")
        return index[lab]

    # Rigid connections through a union-find over DOF indices.
    parent = list(range(n))

    def find(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for a, b in rigid:
        ia, ib = find(resolve(a)), find(resolve(b))
        if ia == ib:
            raise ValidationError(f"{name}: rigid connection {a}={b} is redundant")
        lo, hi = min(ia, ib), max(ia, ib)
        parent[hi] = lo
    roots = sorted({find(k) for k in range(n)})
    col = {r: j for j, r in enumerate(roots)}
    L = np.zeros((n, len(roots)))
    for k in range(n):
        L[k, col[find(k)]] = 1.0
    Mc, Kc, Cc = (L.T @ X @ L for X in (M, K, C))
    new_labels = [labels[r] for r in roots]
    new_aliases = {}
    for k in range(n):
        r = find(k)
        if r != k:
            new_aliases[labels[k]] = labels[r]
    for alias, target in aliases.items():
        new_aliases[alias] = labels[find(index[target])]
    model = LumpedModel(new_labels, Mc, Kc, Cc, name=name, aliases=new_aliases)
    for j in joints:
        if j.b is None:
            model = model.with_element([j.a], K=[[j.k]], C=[[j.c]], M=[[j.m]])
        else:
            if model.index(j.a)[0] == model.index(j.b)[0]:
                raise ValidationError(f"{name}: joint {j.a}={j.b} connects a DOF to itself")
            model = model.with_element([j.a, j.b], K=two_node(j.k), C=two_node(j.c),
                                       M=two_node(j.m))
    return model
