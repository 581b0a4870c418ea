"""Validation and parsing of the coupling arguments: subsystems, labels, interface pairs,
joints and their receptances."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._util import label_tuple as _labels
from ..errors import LabelError, SingularInterfaceError, ValidationError
from ..frf import FRF, check_same_lines
from ..models.assembly import Joint
from ._operators import Ref, _Sub
from ._solver import _cond_from_sv, _line, singular_limit
from ._types import Interface, JointMatrix


# ====================================================================== validation helpers
def _subsystem_names(subsystems: Sequence[FRF], names: Sequence[str] | None) -> list[str]:
    if names is not None:
        names = [str(x) for x in names]
        if len(names) != len(subsystems):
            raise ValidationError(f"names: {len(names)} names for {len(subsystems)} subsystems")
        return names
    out = []
    for k, frf in enumerate(subsystems):
        prov = frf.provenance
        label = prov.get("file") or prov.get("name") or prov.get("model")
        out.append(f"subsystem {k} ({label})" if label else f"subsystem {k}")
    return out


def _check_frfs(frfs: Sequence[Any], names: Sequence[str]) -> None:
    """Same axis, same quantity."""
    check_same_lines(frfs, names)
    ref, rname = frfs[0], names[0]
    for frf, name in zip(frfs[1:], names[1:]):
        if frf.quantity != ref.quantity:
            raise ValidationError(
                f"mixed quantities: {rname} holds {ref.quantity}, {name} holds {frf.quantity}; "
                f"convert them first, e.g. frf.to('receptance')")


def _label_owner(subs: Sequence[_Sub]) -> dict[str, int]:
    owner: dict[str, int] = {}
    for k, s in enumerate(subs):
        mine = dict.fromkeys(s.rows, k)
        mine.update(dict.fromkeys(s.cols, k))
        n_before = len(owner)
        owner.update(mine)
        if len(owner) != n_before + len(mine):  # a label of s was already owned: find it
            for t in subs[:k]:
                common = sorted(mine.keys() & (set(t.rows) | set(t.cols)))
                if common:
                    raise LabelError(f"DOF label {common[0]!r} appears in both {t.name} and "
                                     f"{s.name}; labels must be unique across subsystems")
    return owner


def _need(sub: _Sub, label: str, context: str) -> None:
    if label not in sub.rows:
        raise LabelError(f"{context}: {sub.name} has no output (response row) for DOF {label!r}; "
                         "interface DOFs must be both outputs and inputs of their subsystem")
    if label not in sub.cols:
        raise LabelError(f"{context}: {sub.name} has no input (excitation column) for DOF "
                         f"{label!r}; interface DOFs must be both outputs and inputs of their "
                         "subsystem")


def _as_label_list(labels: Sequence[str] | str | None, what: str) -> list[str] | None:
    if labels is None:
        return None
    if isinstance(labels, str):
        labels = [labels]
    return list(_labels(labels, what))


@dataclass
class _Row:
    a: str
    b: str | None
    kind: str  # "rigid" | "joint" | "matrix"
    text: str


def _parse_interfaces(interfaces: Sequence[Interface]) -> tuple[list[_Row], list[tuple[list[int],
                                                                                     Any]]]:
    """Interface rows and the flexible blocks ``(row indices, Joint | JointMatrix)``."""
    if isinstance(interfaces, str | Joint | JointMatrix):
        raise ValidationError("interfaces: expected a list of pairs, Joint or JointMatrix, got "
                              f"a single {type(interfaces).__name__}; wrap it in a list")
    rows: list[_Row] = []
    blocks: list[tuple[list[int], Any]] = []
    for item in interfaces:
        if isinstance(item, Joint):
            if item.b is not None and item.a == item.b:
                raise ValidationError(f"joint {item.a}={item.b}: connects a DOF to itself")
            if item.k == 0 and item.c == 0 and item.m == 0:
                raise ValidationError(f"joint {item.a}={item.b}: k = c = m = 0 transmits no "
                                      "force; leave the pair out")
            text = (f"{item.a}={item.b} (joint k={item.k:g}, c={item.c:g}, m={item.m:g})"
                    if item.b is not None else f"{item.a}=ground (joint k={item.k:g}, "
                    f"c={item.c:g}, m={item.m:g})")
            blocks.append(([len(rows)], item))
            rows.append(_Row(item.a, item.b, "joint", text))
        elif isinstance(item, JointMatrix):
            idx = list(range(len(rows), len(rows) + item.n))
            for x, y in zip(item.a, item.b):
                rows.append(_Row(x, y, "matrix", f"{x}={y} ({item.describe()})"))
            blocks.append((idx, item))
        elif (isinstance(item, Sequence) and not isinstance(item, str) and len(item) == 2
              and all(isinstance(x, str) for x in item)):
            a, b = item
            if a == b:
                raise ValidationError(f"interface {a}={b}: a pair must join two different DOFs")
            rows.append(_Row(a, b, "rigid", f"{a}={b}"))
        else:
            raise ValidationError(f"interfaces: cannot interpret {item!r}; expected a pair "
                                  "(label_a, label_b), a Joint or a JointMatrix")
    return rows, blocks


def _check_rigid_cycles(rows: Sequence[_Row]) -> None:
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for r in rows:
        if r.kind != "rigid":
            continue
        ra, rb = find(r.a), find(r.b)  # type: ignore[arg-type]
        if ra == rb:
            raise ValidationError(
                f"interface {r.a}={r.b} is redundant: the other rigid pairs already impose it "
                "(the interface problem would be singular)")
        parent[rb] = ra


def _joint_receptance(block: Any, omega: np.ndarray, freq: np.ndarray, power: int) -> np.ndarray:
    """``Y_J = (i w)^p Z_J^-1`` of a joint block, shape (n_freq, k, k)."""
    iw_p = (1j * omega) ** power
    if isinstance(block, Joint):
        Z = block.impedance(omega)
        zero = Z == 0
        if np.any(zero):
            k = int(np.flatnonzero(zero)[0])
            raise SingularInterfaceError(
                f"joint {block.a}={block.b}: Z_J = k + i w c - w^2 m vanishes at "
                f"{_line(freq, k)}, its receptance 1/Z_J is infinite")
        return (iw_p / Z)[:, None, None]
    Z = block.impedance(omega)
    s = np.linalg.svd(Z, compute_uv=False)
    cond = _cond_from_sv(s)
    bad = ~(cond < singular_limit(Z.shape[1]))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise SingularInterfaceError(
            f"{block.describe()}: the joint impedance is singular at {_line(freq, k)}; "
            "a JointMatrix needs an invertible Z (use rigid pairs for rigid directions)")
    return np.linalg.inv(Z) * iw_p[:, None, None]


def _output_refs(subs: Sequence[_Sub], owner: Mapping[str, int], labels: list[str] | None,
                 axis: str) -> list[Ref]:
    what = "output" if axis == "rows" else "input"
    if labels is None:
        return [(k, lab) for k, s in enumerate(subs)
                for lab in (s.frf.outputs if axis == "rows" else s.frf.inputs)]
    refs = []
    for lab in labels:
        if lab not in owner:
            raise LabelError(f"{what}s: unknown DOF label {lab!r} (in no subsystem)")
        s = owner[lab]
        table = subs[s].rows if axis == "rows" else subs[s].cols
        if lab not in table:
            raise LabelError(f"{what}s: {subs[s].name} has no {what} {lab!r}")
        refs.append((s, lab))
    return refs
