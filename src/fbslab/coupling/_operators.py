"""Signed Boolean operators on the block-diagonal admittance, applied by index arithmetic
(``B`` is never built): gathers and accumulations subsystem by subsystem."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..frf import FRF


# ====================================================================== internal structures
@dataclass
class _Sub:
    """One block of the block-diagonal admittance ``Y`` (a subsystem, signed)."""

    name: str
    frf: FRF
    sign: float
    rows: dict[str, int]
    cols: dict[str, int]
    data: np.ndarray | None = None  # the array the operators index (default: frf.data)

    def __post_init__(self) -> None:
        if self.data is None:
            self.data = self.frf.data

    @property
    def labels(self) -> set[str]:
        return set(self.rows) | set(self.cols)


def _slice_or_array(idx: Sequence[int]) -> slice | np.ndarray:
    """A contiguous ascending index list as a slice (so that indexing makes a view).

    Plain Python on purpose: the lists are short and built once per call, where numpy's
    per-call overhead on tiny arrays would dominate a block coupling's set-up.
    """
    n = len(idx)
    if n and idx[-1] - idx[0] == n - 1 and all(b - a == 1 for a, b in zip(idx, idx[1:])):
        return slice(idx[0], idx[-1] + 1)
    return np.array(idx, dtype=np.intp)


@dataclass
class _Part:
    """The entries of an operator term that fall in one subsystem: result positions ``pos``
    and subsystem rows/columns ``loc`` (each as a slice when contiguous)."""

    pos: slice | np.ndarray
    loc: slice | np.ndarray
    loc_arr: np.ndarray


@dataclass
class _Term:
    """``coef`` times a selection: ``parts[s]`` maps positions on the result axis to entries
    of subsystem ``s`` (a plain selection is one term; a signed Boolean ``u_a - u_b`` two)."""

    coef: float
    parts: dict[int, _Part]


def _term(pos: Sequence[int], sub: Sequence[int], loc: Sequence[int], coef: float) -> _Term:
    """Group the entries ``(pos[k], loc[k])`` of a selection by subsystem ``sub[k]``."""
    groups: dict[int, tuple[list[int], list[int]]] = {}
    for p, s, q in zip(pos, sub, loc):
        g = groups.setdefault(s, ([], []))
        g[0].append(p)
        g[1].append(q)
    parts = {s: _Part(_slice_or_array(ps), _slice_or_array(qs), np.array(qs, dtype=np.intp))
             for s, (ps, qs) in sorted(groups.items())}
    return _Term(coef, parts)


def _index(r: slice | np.ndarray, c: slice | np.ndarray, lines: slice = slice(None)) -> tuple:
    """Index tuple for ``arr[lines, r, c]`` picking the (len(r), len(c)) block of every line."""
    if isinstance(r, np.ndarray) and isinstance(c, np.ndarray):
        return (lines, r[:, None], c[None, :])
    return (lines, r, c)


def _gather(data: np.ndarray, r: _Part, c: _Part, lines: slice) -> np.ndarray:
    """``data[lines][:, r][:, :, c]`` in one pass: a view for contiguous ranges, else one
    ``numpy.take`` on the flattened (row, column) axis (faster than 2-D fancy indexing)."""
    if isinstance(r.loc, slice) and isinstance(c.loc, slice):
        return data[lines, r.loc, c.loc]
    if data.flags.c_contiguous:
        n_f, _, n_c = data.shape
        flat = (r.loc_arr[:, None] * n_c + c.loc_arr[None, :]).ravel()
        sub = np.take(data.reshape(n_f, -1)[lines], flat, axis=1)
        return sub.reshape(sub.shape[0], r.loc_arr.size, c.loc_arr.size)
    return data[_index(r.loc, c.loc, lines)]  # pragma: no cover - FRF data are contiguous


def _accumulate(out: np.ndarray, subs: Sequence[_Sub], rspec: Sequence[_Term],
                cspec: Sequence[_Term], lines: slice = slice(None)) -> np.ndarray:
    """``out += R Y[lines] C^T`` for signed Boolean row and column operators, block by block.

    ``Y`` is block-diagonal, so only pairs of entries in the same subsystem contribute; each
    contribution is a gather from that subsystem's data (no dense Boolean product).
    """
    for tr in rspec:
        for tc in cspec:
            for s, pr in tr.parts.items():
                pc = tc.parts.get(s)
                if pc is None:
                    continue
                coef = tr.coef * tc.coef * subs[s].sign
                src = _gather(subs[s].data, pr, pc, lines)
                dst = _index(pr.pos, pc.pos)
                if coef == 1.0:
                    out[dst] += src
                elif coef == -1.0:
                    out[dst] -= src
                else:  # pragma: no cover - coefficients are +-1
                    out[dst] += coef * src
    return out


def _plain_spec(refs: Sequence[tuple[int, str]], subs: Sequence[_Sub], axis: str) -> list[_Term]:
    """Operator selecting DOFs ``refs`` = [(subsystem, label), ...] on rows or columns."""
    table = [s.rows if axis == "rows" else s.cols for s in subs]
    sub = [s for s, _ in refs]
    loc = [table[s][lab] for s, lab in refs]
    return [_term(range(len(refs)), sub, loc, 1.0)]


def _boolean_spec(rows: Sequence[tuple[tuple[int, str], tuple[int, str] | None]],
                  subs: Sequence[_Sub], axis: str) -> list[_Term]:
    """Signed Boolean operator of the interface rows ``(u_a - u_b)`` on rows or columns."""
    table = [s.rows if axis == "rows" else s.cols for s in subs]
    terms = [_term(range(len(rows)), [a[0] for a, _ in rows],
                   [table[a[0]][a[1]] for a, _ in rows], 1.0)]
    with_b = [(k, b) for k, (_, b) in enumerate(rows) if b is not None]
    if with_b:
        terms.append(_term([k for k, _ in with_b], [b[0] for _, b in with_b],
                           [table[b[0]][b[1]] for _, b in with_b], -1.0))
    return terms


#: A DOF of one block of ``Y``: (subsystem index, label).
Ref = tuple[int, str]
