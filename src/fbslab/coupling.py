"""Frequency-based substructuring: LM-FBS coupling and decoupling, receptance coupling.

Sign conventions (DESIGN.md): a joint between DOF ``a`` and DOF ``b`` applies
``-Z_J (u_a - u_b)`` to ``a`` and ``+Z_J (u_a - u_b)`` to ``b``, ``Z_J = k + i w c - w^2 m``.

LM-FBS (de Klerk, Rixen & Voormeeren 2008, AIAA J. 46(5) 1169-1181, dual assembly)
----------------------------------------------------------------------------------
The uncoupled subsystems are stacked block-diagonally, ``u = Y (f + g)``, and every interface
row ``r`` is a signed Boolean row ``(B u)_r = u_a - u_b``. The interface forces are
``g = -B^T lambda``. A rigid row imposes compatibility ``(B u)_r = 0``; a flexible row
imposes the joint law ``lambda_r = Z_J (u_a - u_b)`` (the force ``-lambda_r`` on ``a`` is the
joint force of DESIGN.md), i.e. ``(B u)_r = Y_J lambda_r`` with ``Y_J = Z_J^-1``. Eliminating
``lambda``::

    Y_C = Y - Y B^T (B Y B^T + Y_J)^-1 B Y                                   (1)

with ``Y_J`` zero on the rigid rows, ``1/Z_J`` on the rows of a :class:`~fbslab.models.Joint`
and ``Z^-1`` on the block of a :class:`JointMatrix`. Only the requested block is formed::

    Y_C[o, i] = Y[o, i] - Y[o, :] B^T (B Y B^T + Y_J)^-1 B Y[:, i]           (2)

``B`` is never built: ``Y[o, :] B^T`` is the column difference ``Y[o, a_r] - Y[o, b_r]``
taken subsystem by subsystem (zero across subsystems), likewise for ``B Y[:, i]`` and
``B Y B^T``. All frequency lines are solved at once on the ``(n_freq, n_B, n_B)`` interface
matrix: a batched LU solve (``numpy.linalg.solve``), or, when the requested inputs outnumber
``2 n_B``, one batched inverse followed by one batched product (a division for ``n_B = 1``).
The final ``Y[o, i] - ...`` is assembled in chunks of lines (one write of the output).

Receptance coupling (Jetmundsen, Bielawa & Flannelly 1988, J. Am. Helicopter Soc. 33(1); the
form of Bouslema et al. 2022, eqs. 1, 7-12)
------------------------------------------------------------------------------------------
Two subsystems, coupling DOFs ``c`` on both. The coupling force ``g`` acting on A's coupling
DOFs (``-g`` on B's) follows from compatibility through the joint receptance ``H_J``
(eq. 7: ``u_Bc - u_Ac = H_J g``)::

    (A_H_cc + B_H_cc + H_J) g = B_H_c* f_B - A_H_c* f_A                      (eq. 9)
    u_A = A_H f_A + A_H_*c g,   u_B = B_H f_B - B_H_*c g                      (eq. 10-11)

i.e. ``AB_H = blockdiag(A_H, B_H) - [A_H_*c; -B_H_*c] (A_H_cc + B_H_cc + H_J)^-1
[A_H_c*, -B_H_c*]`` (eq. 1 with both sides of the interface kept). The ``2 x 2`` and
``3 x 3`` interface blocks (one translation and one rotation, eqs. 11-16; or
``x, y, theta`` with ``H_J = diag(h_tt, h_tt, h_rr)``, eq. 8) are the same formula with a
2- or 3-DOF ``c``; eqs. 13-16 write out the 2x2 inverse, which is evaluated here by a batched
LU solve instead (the explicit adjugate loses accuracy like ``cond^2``).

Decoupling (Voormeeren & Rixen 2012, "A family of substructure decoupling techniques based
on a dual assembly approach", Mech. Syst. Signal Process. 27, 379-396)
------------------------------------------------------------------------------------------
The known subsystem ``R`` is removed from the assembly ``AB`` by coupling ``AB`` with
``-Y_R``: ``Y = blockdiag(Y_AB, -Y_R)``. Compatibility ``u_AB(x) = u_R(x)`` is imposed on
the *compatibility set* ``X_C`` = the interface DOFs of ``R`` plus, optionally, internal DOFs
of ``R`` (the "extended interface"); equilibrium (the Lagrange multipliers) acts on the
*equilibrium set* ``X_E`` = the interface DOFs only. The interface matrix
``B_C Y B_E^T`` is then ``(n_C, n_E)``, tall for an extended interface, and is solved in the
least-squares sense (pseudo-inverse, exact for consistent noise-free data)::

    Y_dec = Y - Y B_E^T (B_C Y B_E^T)^+ B_C Y                                (3)

Conditioning and regularisation
-------------------------------
The 2-norm condition number ``s_max / s_min`` of the interface matrix is reported per line
(:class:`CouplingInfo`). A line whose matrix is numerically rank deficient
(``s_min <= n eps s_max``) raises :class:`SingularInterfaceError` naming the line; a line above
``cond_threshold`` (default ``1e10``) raises an :class:`IllConditionedWarning` naming the worst
line. Without ``return_info`` the exact condition number is computed only on the lines that a
cheap randomised bound flags (see :func:`_screen`). Regularisation on request, from the SVD
``A = U S V^H`` of each line's interface matrix, ``X = V F S^-1 U^H R`` with filter factors

* ``{"method": "tsvd", "rcond": r}``: ``F_ii = 1`` if ``s_i > r s_max`` else ``0``
  (truncated SVD);
* ``{"method": "tikhonov", "alpha": a}``: ``F_ii = s_i^2 / (s_i^2 + (a s_max)^2)``, i.e.
  ``X = (A^H A + (a s_max)^2 I)^-1 A^H R`` with ``a`` dimensionless, relative to the
  line's largest singular value.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import IllConditionedWarning, LabelError, SingularInterfaceError, ValidationError
from .frf import FRF, QUANTITIES, _labels, check_same_lines
from .models.assembly import Joint
from .models.lumped import chunk_lines

__all__ = [
    "couple",
    "decouple",
    "receptance_coupling",
    "JointMatrix",
    "CouplingInfo",
    "COND_THRESHOLD",
]

#: Default condition number above which an :class:`IllConditionedWarning` is raised.
COND_THRESHOLD = 1e10
#: Seed of the random probe vectors of the cheap conditioning screen (deterministic).
_PROBE_SEED = 20080501
#: Output chunk (bytes) of the final assembly (a few lines: Y[o, i] is added while hot).
_CACHE_BYTES = 32 * 2**20
#: A probe underestimates ||A^-1|| by more than this factor with probability ~ n * 1e-6 each.
_PROBE_SAFETY = 1e-3


# ====================================================================== public data types
@dataclass(frozen=True, eq=False)
class JointMatrix:
    """A multi-DOF joint coupling DOFs ``a[k]`` to DOFs ``b[k]`` through a full impedance.

    The joint applies ``-Z (u_a - u_b)`` to the ``a`` side and ``+Z (u_a - u_b)`` to the
    ``b`` side (the matrix form of DESIGN.md's joint sign), ``Z`` of shape ``(n, n)``.

    Parameters
    ----------
    a, b : sequence of str, length n
        DOF labels of the two sides, paired in order.
    Z : array_like, optional
        Either an ``(n_freq, n, n)`` complex array of ``Z_J(omega)`` on the frequency lines of
        the coupling, or an ``(n, n)`` real constant stiffness (then ``K = Z``).
    K, C, M : array_like, shape (n, n), optional
        Constant stiffness (N/m ...), viscous damping (N s/m ...) and inertance (kg ...):
        ``Z_J = K + i w C - w^2 M``. ``K`` and ``C`` must be finite and positive semidefinite
        (symmetric part).
    """

    a: tuple[str, ...]
    b: tuple[str, ...]
    Z: np.ndarray | None = None
    K: np.ndarray | None = None
    C: np.ndarray | None = None
    M: np.ndarray | None = None

    def __init__(self, a: Sequence[str], b: Sequence[str], Z: Any = None, *,
                 K: Any = None, C: Any = None, M: Any = None) -> None:
        a_t = _labels(a, "JointMatrix a")
        b_t = _labels(b, "JointMatrix b")
        name = f"JointMatrix {list(a_t)}={list(b_t)}"
        if len(a_t) != len(b_t) or not a_t:
            raise ValidationError(f"{name}: a and b must be non-empty and of equal length")
        for x, y in zip(a_t, b_t):
            if x == y:
                raise ValidationError(f"{name}: pair {x}={y} connects a DOF to itself")
        n = len(a_t)
        mats: dict[str, np.ndarray | None] = {"K": None, "C": None, "M": None}
        zarr = None
        if Z is not None:
            if K is not None:
                raise ValidationError(f"{name}: give Z or K, not both")
            z = np.asarray(Z)
            if z.ndim == 2:
                K = z
            elif z.ndim == 3:
                try:
                    zarr = np.array(z, dtype=np.complex128)
                except (TypeError, ValueError):
                    raise ValidationError(f"{name}: Z is not numeric") from None
                if zarr.shape[1:] != (n, n):
                    raise ValidationError(
                        f"{name}: Z has shape {zarr.shape}, expected (n_freq, {n}, {n})")
                if not np.all(np.isfinite(zarr)):
                    k = int(np.argwhere(~np.isfinite(zarr))[0][0])
                    raise ValidationError(f"{name}: Z is not finite at line {k}")
                zarr.flags.writeable = False
            else:
                raise ValidationError(f"{name}: Z must be (n, n) or (n_freq, n, n), "
                                      f"got shape {z.shape}")
        for key, val in (("K", K), ("C", C), ("M", M)):
            if val is None:
                continue
            try:
                arr = np.array(val, dtype=float)
            except (TypeError, ValueError):
                raise ValidationError(f"{name}: {key} is not a real numeric matrix") from None
            if arr.shape != (n, n):
                raise ValidationError(f"{name}: {key} has shape {arr.shape}, expected ({n}, {n})")
            if not np.all(np.isfinite(arr)):
                raise ValidationError(f"{name}: {key} holds NaN or inf")
            if key in ("K", "C"):
                sym = 0.5 * (arr + arr.T)
                w = np.linalg.eigvalsh(sym)
                scale = max(float(np.abs(arr).max()), 1e-300)
                if w.min() < -1e-12 * scale:
                    raise ValidationError(
                        f"{name}: {key} is not positive semidefinite "
                        f"(eigenvalue {w.min():.3g}); a joint cannot have negative "
                        f"{'stiffness' if key == 'K' else 'damping'}")
            arr.flags.writeable = False
            mats[key] = arr
        if zarr is None and all(v is None for v in mats.values()):
            raise ValidationError(f"{name}: give Z, or at least one of K, C, M")
        object.__setattr__(self, "a", a_t)
        object.__setattr__(self, "b", b_t)
        object.__setattr__(self, "Z", zarr)
        object.__setattr__(self, "K", mats["K"])
        object.__setattr__(self, "C", mats["C"])
        object.__setattr__(self, "M", mats["M"])

    @property
    def n(self) -> int:
        return len(self.a)

    def impedance(self, omega: np.ndarray) -> np.ndarray:
        """``Z_J(omega)``, complex, shape (n_freq, n, n)."""
        w = np.asarray(omega, dtype=float)
        if self.Z is not None:
            if self.Z.shape[0] != w.size:
                raise ValidationError(
                    f"JointMatrix {list(self.a)}={list(self.b)}: Z has {self.Z.shape[0]} lines, "
                    f"the coupling has {w.size}")
            return np.array(self.Z)
        n = self.n
        Z = np.zeros((w.size, n, n), complex)
        if self.K is not None:
            Z += self.K[None]
        if self.C is not None:
            Z += 1j * w[:, None, None] * self.C[None]
        if self.M is not None:
            Z -= (w**2)[:, None, None] * self.M[None]
        return Z

    def describe(self) -> str:
        return f"JointMatrix({','.join(self.a)}={','.join(self.b)})"


Interface = tuple[str, str] | Sequence[str] | Joint | JointMatrix


@dataclass(frozen=True)
class CouplingInfo:
    """Diagnostics of an LM-FBS coupling or decoupling.

    Attributes
    ----------
    freq : ndarray, shape (n_freq,)
        Lines in Hz.
    cond : ndarray, shape (n_freq,)
        2-norm condition number ``s_max / s_min`` of the interface matrix
        ``B Y B^T + Y_J`` (coupling) or ``B_C Y B_E^T`` (decoupling) on each line
        (``inf`` where it is singular).
    interface : tuple of str
        One description per interface row (Lagrange multiplier), e.g. ``"A.x2=B.x3"``,
        ``"A.x2=B.x3 (joint)"``.
    regularization : dict or None
        ``None``, or the method and its parameter as requested, plus ``"solver"``.
    truncated : ndarray of int, shape (n_freq,), or None
        TSVD: singular values discarded on each line.
    """

    freq: np.ndarray
    cond: np.ndarray
    interface: tuple[str, ...]
    regularization: dict | None = None
    truncated: np.ndarray | None = None

    @property
    def max_cond(self) -> float:
        return float(np.max(self.cond)) if self.cond.size else 1.0

    @property
    def worst_line(self) -> tuple[float, float]:
        """``(frequency_hz, condition_number)`` of the worst-conditioned line."""
        k = int(np.argmax(self.cond))
        return float(self.freq[k]), float(self.cond[k])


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


# ====================================================================== conditioning, solve
def _line(freq: np.ndarray, k: int) -> str:
    return f"{freq[k]:g} Hz (line {k})"


def _cond_from_sv(s: np.ndarray) -> np.ndarray:
    smax, smin = s[:, 0], s[:, -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
    return cond


def _check_lines(cond: np.ndarray, lines: np.ndarray, freq: np.ndarray, n: int,
                 threshold: float, what: str, hint: str) -> None:
    """Raise on numerically singular lines, warn on ill-conditioned ones."""
    singular_at = 1.0 / (max(n, 1) * np.finfo(float).eps)
    sing = ~(cond < singular_at)  # also catches NaN
    if np.any(sing):
        first = int(lines[np.flatnonzero(sing)[0]])
        worst = float(np.nan_to_num(cond[sing], nan=np.inf).max())
        raise SingularInterfaceError(
            f"{what}: the interface problem is singular at {_line(freq, first)}, "
            f"condition number {worst:.3g} ({int(sing.sum())} singular line(s)); {hint}")
    bad = cond > threshold
    if np.any(bad):
        j = int(np.argmax(np.where(bad, cond, -np.inf)))
        warnings.warn(
            f"{what}: ill-conditioned interface problem, worst line {_line(freq, int(lines[j]))} "
            f"with condition number {cond[j]:.3g} (threshold {threshold:.3g}, "
            f"{int(bad.sum())} line(s) above); noise may be amplified, consider "
            "regularization={'method': 'tsvd', 'rcond': ...}",
            IllConditionedWarning, stacklevel=5)


def _screen(A: np.ndarray, W: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Cheap per-line condition estimate from probe solutions ``W = A^-1 Z``.

    ``est = ||A||_F max_j ||A^-1 z_j|| / ||z_j||`` satisfies
    ``beta cond_2 <= est <= sqrt(n) cond_2`` where ``beta = |v_min^H z| / ||z||`` is the
    component of the random probe on the weakest right singular vector; for Gaussian probes
    ``P(beta < 1e-3) ~ n 1e-6`` per probe, so lines with ``est < 1e-3 threshold`` are safely
    below the threshold and only the others need an exact SVD.
    """
    Af = np.ascontiguousarray(A).reshape(A.shape[0], -1).view(np.float64)
    normA = np.sqrt(np.einsum("fk,fk->f", Af, Af))
    ratio = np.linalg.norm(W, axis=1) / np.linalg.norm(Z, axis=0)[None, :]
    est = normA * ratio.max(axis=1)
    return np.where(np.isfinite(est), est, np.inf)


_SINGULAR_HINT = ("check for redundant or duplicated constraints and interface DOFs with no "
                  "flexibility, or pass regularization={'method': 'tsvd', 'rcond': 1e-8}")


def _parse_regularization(reg: Mapping[str, Any] | None) -> dict | None:
    if reg is None:
        return None
    if not isinstance(reg, Mapping) or "method" not in reg:
        raise ValidationError(f"regularization: expected a dict with a 'method' key, got {reg!r}")
    method = reg["method"]
    allowed = {"tsvd": "rcond", "tikhonov": "alpha"}
    if method not in allowed:
        raise ValidationError(f"regularization: unknown method {method!r} (tsvd or tikhonov)")
    key = allowed[method]
    extra = set(reg) - {"method", key}
    if extra:
        raise ValidationError(f"regularization: unknown key(s) {sorted(extra)} for {method}")
    default = 1e-8 if method == "tsvd" else 1e-6
    try:
        value = float(reg.get(key, default))
    except (TypeError, ValueError):
        raise ValidationError(f"regularization: {key}={reg.get(key)!r} is not a number") from None
    if not np.isfinite(value) or value < 0 or (method == "tsvd" and value >= 1):
        raise ValidationError(f"regularization: {key}={value!r} out of range "
                              f"({'[0, 1)' if method == 'tsvd' else '>= 0'})")
    return {"method": method, key: value}


def _singular_from_svd(A: np.ndarray, freq: np.ndarray, threshold: float, what: str) -> None:
    """LAPACK met an exact zero pivot: locate and report the singular line(s)."""
    cond = _cond_from_sv(np.linalg.svd(A, compute_uv=False))
    _check_lines(cond, np.arange(A.shape[0]), freq, A.shape[1], threshold, what,
                 _SINGULAR_HINT)
    k = int(np.argmax(cond))  # zero pivot although the SVD criterion passed
    raise SingularInterfaceError(
        f"{what}: the interface problem is singular at {_line(freq, k)}; {_SINGULAR_HINT}")


def _solve_square(A: np.ndarray, R: np.ndarray, freq: np.ndarray, threshold: float,
                  want_cond: bool, what: str
                  ) -> tuple[np.ndarray, np.ndarray | None, None, None]:
    """Unregularised square interface problem, batched over lines.

    * one interface DOF: a division (the condition number of a 1x1 matrix is 1);
    * many right-hand sides (``n_rhs > 2 n``): one batched inverse and one batched ``gemm``
      (cheaper than an LU solve with every column); the 1-norm condition number
      ``||A||_1 ||A^-1||_1`` (within a factor n of the 2-norm one) is then free and screens
      the lines;
    * otherwise a batched LU solve, screened by two random probe columns (:func:`_screen`).

    Lines flagged by the screen, or every line when ``want_cond``, get the exact 2-norm
    condition number from a batched SVD, which decides on the warning or the error.
    """
    n_f, n, _ = A.shape
    exact = _cond_from_sv(np.linalg.svd(A, compute_uv=False)) if want_cond else None
    if exact is not None:
        _check_lines(exact, np.arange(n_f), freq, n, threshold, what, _SINGULAR_HINT)
    if n == 1:
        a = A[:, 0, 0]
        if np.any(a == 0):
            k = int(np.flatnonzero(a == 0)[0])
            raise SingularInterfaceError(
                f"{what}: the interface problem is singular at {_line(freq, k)} (zero "
                f"interface flexibility); {_SINGULAR_HINT}")
        return R / a[:, None, None], (np.ones(n_f) if want_cond else None), None, None
    if R.shape[2] > 2 * n:
        try:
            with np.errstate(all="ignore"):
                Ainv = np.linalg.inv(A)
        except np.linalg.LinAlgError:
            _singular_from_svd(A, freq, threshold, what)
        if exact is None:
            with np.errstate(all="ignore"):
                est = (np.abs(A).sum(axis=1).max(axis=1)
                       * np.abs(Ainv).sum(axis=1).max(axis=1))
            est = np.where(np.isfinite(est), est, np.inf)
            suspects = np.flatnonzero(est > threshold / n)
            if suspects.size:
                cond_s = _cond_from_sv(np.linalg.svd(A[suspects], compute_uv=False))
                _check_lines(cond_s, suspects, freq, n, threshold, what, _SINGULAR_HINT)
        return np.matmul(Ainv, R), exact, None, None
    if exact is not None:
        try:
            return np.linalg.solve(A, R), exact, None, None
        except np.linalg.LinAlgError:
            _singular_from_svd(A, freq, threshold, what)
    rng = np.random.default_rng(_PROBE_SEED)
    Z = rng.standard_normal((n, 2)) + 1j * rng.standard_normal((n, 2))
    rhs = np.concatenate([R, np.broadcast_to(Z, (n_f, n, 2))], axis=2)
    try:
        with np.errstate(all="ignore"):
            sol = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError:
        _singular_from_svd(A, freq, threshold, what)
    X, W = sol[..., : R.shape[2]], sol[..., R.shape[2]:]
    with np.errstate(all="ignore"):
        est = _screen(A, W, Z)
    suspects = np.flatnonzero(est > _PROBE_SAFETY * threshold)
    if suspects.size:
        cond_s = _cond_from_sv(np.linalg.svd(A[suspects], compute_uv=False))
        _check_lines(cond_s, suspects, freq, n, threshold, what, _SINGULAR_HINT)
    return X, None, None, None


def _solve_interface(A: np.ndarray, R: np.ndarray, freq: np.ndarray, reg: dict | None,
                     threshold: float, want_cond: bool, what: str
                     ) -> tuple[np.ndarray, np.ndarray | None, dict | None, np.ndarray | None]:
    """Solve ``A X = R`` on every line; returns ``X, cond (or None), reg info, truncated``.

    Square and unregularised: :func:`_solve_square`. Otherwise (regularisation, or the tall
    matrix of an extended-interface decoupling): batched SVD, ``X = V F S^-1 U^H R`` with the
    filter factors ``F`` of the module docstring (``F = I``: least squares).
    """
    n_f, m, n = A.shape
    if reg is None and m == n:
        return _solve_square(A, R, freq, threshold, want_cond, what)
    # SVD route: regularisation, or a rectangular (least-squares) interface problem.
    U, s, Vh = np.linalg.svd(A, full_matrices=False)
    cond = _cond_from_sv(s)
    smax = s[:, :1]
    truncated = None
    if reg is None:
        # Least squares (pseudo-inverse) of a full-column-rank tall matrix; refuse rank loss.
        _check_lines(cond, np.arange(n_f), freq, max(m, n), threshold, what, _SINGULAR_HINT)
        with np.errstate(divide="ignore"):
            filt = 1.0 / s
        info = {"solver": "lstsq"}
    elif reg["method"] == "tsvd":
        keep = s > reg["rcond"] * smax
        if not np.all(keep[:, 0]):
            k = int(np.flatnonzero(~keep[:, 0])[0])
            raise SingularInterfaceError(
                f"{what}: the interface matrix is zero at {_line(freq, k)}")
        filt = np.where(keep, 1.0 / np.where(keep, s, 1.0), 0.0)
        truncated = (~keep).sum(axis=1)
        info = dict(reg, solver="svd")
    else:
        a2 = (reg["alpha"] * smax) ** 2
        denom = s**2 + a2
        if np.any(denom[:, 0] == 0):
            k = int(np.flatnonzero(denom[:, 0] == 0)[0])
            raise SingularInterfaceError(
                f"{what}: the interface matrix is zero at {_line(freq, k)}")
        filt = np.where(denom > 0, s / np.where(denom > 0, denom, 1.0), 0.0)
        info = dict(reg, solver="svd")
    UhR = np.matmul(U.conj().swapaxes(1, 2), R)
    UhR *= filt[:, :, None]
    X = np.matmul(Vh.conj().swapaxes(1, 2), UhR)
    return X, cond, info, truncated


# ====================================================================== the LM-FBS engine
Ref = tuple[int, str]


def _engine(subs: Sequence[_Sub], freq: np.ndarray, out_refs: Sequence[Ref],
            in_refs: Sequence[Ref], compat: Sequence[tuple[Ref, Ref | None]],
            equil: Sequence[tuple[Ref, Ref | None]],
            yj_blocks: Sequence[tuple[np.ndarray, np.ndarray]], reg: dict | None,
            threshold: float, want_cond: bool, what: str
            ) -> tuple[np.ndarray, np.ndarray | None, dict | None, np.ndarray | None]:
    """``Y[o,i] - Y[o,:] B_E^T (B_C Y B_E^T + Y_J)^-1 B_C Y[:,i]`` (eq. 2), block-wise."""
    n_f = freq.size
    C_rows = _boolean_spec(compat, subs, "rows")
    E_cols = _boolean_spec(equil, subs, "cols")
    o_rows = _plain_spec(out_refs, subs, "rows")
    i_cols = _plain_spec(in_refs, subs, "cols")
    nC, nE = len(compat), len(equil)

    A = _accumulate(np.zeros((n_f, nC, nE), complex), subs, C_rows, E_cols)
    for rows, YJ in yj_blocks:
        A[:, rows[:, None], rows[None, :]] += YJ
    Rhs = _accumulate(np.zeros((n_f, nC, len(in_refs)), complex), subs, C_rows, i_cols)
    X, cond, info, truncated = _solve_interface(A, Rhs, freq, reg, threshold, want_cond, what)
    del Rhs, A
    YoE = _accumulate(np.zeros((n_f, len(out_refs), nE), complex), subs, o_rows, E_cols)
    np.negative(X, out=X)
    # Overflow guard for the product (|sum_k a_k x_k| <= nE max|a| max|x|): cheap, no copy.
    bound = 4.0 * nE * _absmax(YoE) * _absmax(X)
    if not np.isfinite(bound):
        raise SingularInterfaceError(f"{what}: the interface solution is not finite; "
                                     f"{_SINGULAR_HINT}")
    # Y_C = Y[o, i] + YoE (-X), chunked over lines so that each output chunk is still in cache
    # when the subsystem blocks are added (one write of the output, one read of Y[o, i]).
    H = np.empty((n_f, len(out_refs), len(in_refs)), complex)
    for sl in chunk_lines(n_f, 16 * max(H.shape[1] * H.shape[2], 1), _CACHE_BYTES):
        if nE == 1:  # an outer product per line: a broadcast beats 2000 tiny gemm calls
            np.multiply(YoE[sl], X[sl], out=H[sl])
        else:
            np.matmul(YoE[sl], X[sl], out=H[sl])
        _accumulate(H[sl], subs, o_rows, i_cols, sl)
    del YoE, X
    if bound > 1e300 and not np.isfinite(H.sum()):
        raise SingularInterfaceError(f"{what}: the coupled FRF overflows; {_SINGULAR_HINT}")
    return H, cond, info, truncated


def _absmax(a: np.ndarray) -> float:
    """``max(|Re a|, |Im a|)`` (NaN if any entry is not finite); ``|a| <= sqrt(2)`` times it."""
    if not a.size:
        return 0.0
    v = np.ascontiguousarray(a).view(np.float64)  # two reductions, no temporary array
    return float(max(v.max(), -v.min()))


def _wrap(freq: np.ndarray, H: np.ndarray, outputs: Sequence[str], inputs: Sequence[str],
          quantity: str, provenance: Mapping[str, Any]) -> FRF:
    """An FRF around ``H`` without a defensive copy: ``H`` was freshly computed here, and
    copying a (n_freq, n, n) result would double the peak memory of a full-output coupling."""
    return FRF(freq, H, outputs, inputs, quantity, provenance, copy=False)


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
    bad = ~(cond < 1.0 / (Z.shape[1] * np.finfo(float).eps))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise SingularInterfaceError(
            f"{block.describe()}: the joint impedance is singular at {_line(freq, k)}; "
            "a JointMatrix needs an invertible Z (use rigid pairs for rigid directions)")
    return np.linalg.inv(Z) * iw_p[:, None, None]


# ====================================================================== public functions
def couple(
    subsystems: Sequence[FRF],
    interfaces: Sequence[Interface],
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    *,
    regularization: Mapping[str, Any] | None = None,
    return_info: bool = False,
    names: Sequence[str] | None = None,
    cond_threshold: float = COND_THRESHOLD,
) -> FRF | tuple[FRF, CouplingInfo]:
    """LM-FBS coupling of any number of subsystems (de Klerk et al. 2008, eq. 1 above).

    Parameters
    ----------
    subsystems : sequence of FRF
        Subsystem FRFs on the same frequency lines and of the same quantity; DOF labels unique
        across subsystems. Each interface DOF must be both an output and an input of its
        subsystem; each requested output (input) must be an output (input) of its subsystem.
    interfaces : sequence
        ``(a, b)``: rigid, ``u_a = u_b``; :class:`~fbslab.models.Joint` ``(a, b, k, c, m)``:
        flexible, ``Z_J = k + i w c - w^2 m`` (N/m, N s/m, kg or the rotational units),
        ``b=None`` grounds ``a``; :class:`JointMatrix`: a full joint impedance between two
        DOF sets. Both labels of a pair may lie in the same subsystem; a DOF may appear in
        several pairs (multi-point constraint), but rigid pairs may not form a cycle.
    outputs, inputs : sequence of str, optional
        Labels of the block to compute; by default every output (input) of every subsystem
        in order, both sides of each interface. Only this block is computed.
    regularization : dict, optional
        ``{"method": "tsvd", "rcond": r}`` or ``{"method": "tikhonov", "alpha": a}`` (module
        docstring).
    return_info : bool
        Also return a :class:`CouplingInfo` (per-line condition numbers, from a batched SVD).
    names : sequence of str, optional
        Names of the subsystems in messages and provenance (default: from their provenance).
    cond_threshold : float
        Condition number above which an :class:`IllConditionedWarning` is raised.

    Returns
    -------
    FRF, data shape (n_freq, n_out, n_in), and a CouplingInfo if ``return_info``.

    Raises
    ------
    ValidationError, LabelError
        Bad input, naming the subsystem, label or value.
    SingularInterfaceError
        The interface problem is singular at some line (named, in Hz).
    """
    if isinstance(subsystems, FRF) or not isinstance(subsystems, Sequence) or not subsystems:
        raise ValidationError("subsystems: expected a non-empty list of FRF")
    subsystems = list(subsystems)
    snames = _subsystem_names(subsystems, names)
    _check_frfs(subsystems, snames)
    freq = subsystems[0].freq
    quantity = subsystems[0].quantity
    subs = [_Sub(nm, frf, 1.0, frf._oidx, frf._iidx) for nm, frf in zip(snames, subsystems)]
    owner = _label_owner(subs)
    rows, blocks = _parse_interfaces(interfaces)
    if not rows:
        raise ValidationError("interfaces: nothing to couple (no pair, Joint or JointMatrix)")

    def ref(label: str, context: str) -> Ref:
        if label not in owner:
            raise LabelError(f"{context}: unknown DOF label {label!r} (in no subsystem)")
        s = owner[label]
        _need(subs[s], label, context)
        return (s, label)

    crow: list[tuple[Ref, Ref | None]] = []
    for r in rows:
        ctx = f"interface {r.text}"
        crow.append((ref(r.a, ctx), None if r.b is None else ref(r.b, ctx)))
    _check_rigid_cycles(rows)

    out_refs = _output_refs(subs, owner, _as_label_list(outputs, "outputs"), "rows")
    in_refs = _output_refs(subs, owner, _as_label_list(inputs, "inputs"), "cols")
    reg = _parse_regularization(regularization)
    omega = 2 * np.pi * freq
    power = QUANTITIES[quantity]
    yj = [(np.asarray(idx, dtype=int), _joint_receptance(blk, omega, freq, power))
          for idx, blk in blocks]
    H, cond, rinfo, truncated = _engine(subs, freq, out_refs, in_refs, crow, crow, yj, reg,
                                        cond_threshold, return_info, "coupling")
    prov: dict[str, Any] = {
        "source": "coupling",
        "method": "LM-FBS",
        "subsystems": snames,
        "interfaces": [r.text for r in rows],
    }
    if reg is not None:
        prov["regularization"] = reg
    if cond is not None:
        k = int(np.argmax(cond))
        prov["max_condition"] = float(cond[k]) if np.isfinite(cond[k]) else None
        prov["worst_line_hz"] = float(freq[k])
    frf = _wrap(freq, H, [lab for _, lab in out_refs], [lab for _, lab in in_refs], quantity,
                prov)
    if not return_info:
        return frf
    return frf, CouplingInfo(freq, cond, tuple(r.text for r in rows), rinfo,
                             truncated)  # type: ignore[arg-type]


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


def decouple(
    assembly: FRF,
    subsystem: FRF,
    interfaces: Sequence[Interface],
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
    *,
    extended: Sequence[str] | bool | None = None,
    regularization: Mapping[str, Any] | None = None,
    return_info: bool = False,
    names: Sequence[str] | None = None,
    cond_threshold: float = COND_THRESHOLD,
) -> FRF | tuple[FRF, CouplingInfo]:
    """Remove a known subsystem from an assembly (dual decoupling, Voormeeren & Rixen 2012).

    LM-FBS of ``blockdiag(Y_AB, -Y_R)``: the removed subsystem ``R`` enters with a minus sign.
    Imposed conditions (module docstring, eq. 3):

    * **compatibility** ``u_AB(x) = u_R(x)`` on the interface DOFs of ``R`` (the labels of
      ``interfaces`` that belong to ``subsystem``) and on the ``extended`` internal DOFs;
    * **equilibrium**: the decoupling forces act on the interface DOFs only.

    With ``extended`` the compatibility is over-determined and solved in the least-squares
    sense (exact for consistent data, a filter for noisy data). Joint parameters in
    ``interfaces`` are irrelevant: only the labels are used, because the remaining system at
    its own DOFs does not depend on a massless joint's free end.

    Parameters
    ----------
    assembly : FRF
        FRFs of the assembly; must hold every compatibility DOF as output and input.
    subsystem : FRF
        The subsystem to remove, same lines and quantity, holding those DOFs too.
    interfaces : sequence
        The interface description used for coupling (pairs, Joint, JointMatrix); pairs that do
        not touch ``subsystem`` are ignored.
    outputs, inputs : sequence of str, optional
        Default: the assembly's outputs (inputs) that are not DOFs of ``subsystem``.
    extended : sequence of str or True, optional
        Internal DOFs of ``subsystem`` added to the compatibility set (True: all its DOFs
        that both FRFs hold as outputs and inputs).
    regularization, return_info, names, cond_threshold
        As in :func:`couple`.

    Returns
    -------
    FRF (and CouplingInfo)
    """
    snames = list(names) if names is not None else ["assembly", "removed subsystem"]
    if len(snames) != 2:
        raise ValidationError("names: decouple takes two names (assembly, subsystem)")
    _check_frfs([assembly, subsystem], snames)
    freq = assembly.freq
    subs = [
        _Sub(snames[0], assembly, 1.0, {x: k for k, x in enumerate(assembly.outputs)},
             {x: k for k, x in enumerate(assembly.inputs)}),
        _Sub(snames[1], subsystem, -1.0, {x: k for k, x in enumerate(subsystem.outputs)},
             {x: k for k, x in enumerate(subsystem.inputs)}),
    ]
    removed = subs[1].labels
    rows, _ = _parse_interfaces(interfaces)
    iface: list[str] = []
    for r in rows:
        for lab in (r.a, r.b):
            if lab is not None and lab in removed and lab not in iface:
                iface.append(lab)
    if not iface:
        raise ValidationError(f"interfaces: no interface DOF belongs to {snames[1]}; nothing "
                              "to decouple")
    ext: list[str] = []
    if extended is True:
        ext = [x for x in subsystem.outputs if x in subs[1].cols and x in subs[0].rows
               and x in subs[0].cols and x not in iface]
    elif extended:
        for x in _labels(list(extended), "extended"):
            if x not in removed:
                raise LabelError(f"extended: {x!r} is not a DOF of {snames[1]}")
            if x not in iface:
                ext.append(x)
    for lab in iface + ext:
        _need(subs[0], lab, "decoupling")
        _need(subs[1], lab, "decoupling")
    compat = [((0, x), (1, x)) for x in iface + ext]
    equil = [((0, x), (1, x)) for x in iface]

    def refs(labels: list[str] | None, axis: str) -> list[Ref]:
        table = subs[0].rows if axis == "rows" else subs[0].cols
        what = "output" if axis == "rows" else "input"
        every = assembly.outputs if axis == "rows" else assembly.inputs
        if labels is None:
            return [(0, x) for x in every if x not in removed]
        out = []
        for x in labels:
            if x in removed:
                raise LabelError(f"{what}s: {x!r} belongs to the removed subsystem {snames[1]}")
            if x not in table:
                raise LabelError(f"{what}s: {snames[0]} has no {what} {x!r}")
            out.append((0, x))
        return out

    out_refs = refs(_as_label_list(outputs, "outputs"), "rows")
    in_refs = refs(_as_label_list(inputs, "inputs"), "cols")
    if not out_refs or not in_refs:
        raise ValidationError(f"decoupling: {snames[0]} has no DOF left outside {snames[1]}")
    reg = _parse_regularization(regularization)
    H, cond, rinfo, truncated = _engine(subs, freq, out_refs, in_refs, compat, equil, [], reg,
                                        cond_threshold, return_info, "decoupling")
    prov: dict[str, Any] = {
        "source": "decoupling",
        "method": "LM-FBS dual decoupling",
        "assembly": snames[0],
        "removed": snames[1],
        "compatibility": iface + ext,
        "equilibrium": iface,
    }
    if reg is not None:
        prov["regularization"] = reg
    frf = _wrap(freq, H, [x for _, x in out_refs], [x for _, x in in_refs], assembly.quantity,
                prov)
    if not return_info:
        return frf
    texts = tuple(f"{x} (compatibility + equilibrium)" for x in iface) + tuple(
        f"{x} (compatibility)" for x in ext)
    return frf, CouplingInfo(freq, cond, texts, rinfo, truncated)  # type: ignore[arg-type]


# ====================================================================== receptance coupling
def receptance_coupling(
    A: FRF,
    B: FRF,
    pairs: Sequence[tuple[str, str]],
    joint: Any = None,
    outputs: Sequence[str] | str | None = None,
    inputs: Sequence[str] | str | None = None,
) -> FRF:
    """Receptance coupling of two subsystems (Jetmundsen et al. 1988; Bouslema et al. 2022).

    An implementation independent of :func:`couple`: the coupling force on the interface is
    solved from the partitioned receptances (eq. 9), then propagated (eqs. 10-11); see the
    module docstring.

    Parameters
    ----------
    A, B : FRF
        The two subsystems (same lines and quantity, labels unique across both).
    pairs : sequence of (a, b)
        Coupling DOFs: ``a`` of A joined to ``b`` of B, in order (the interface block ``c``).
        For the paper's second method use three pairs (x, y, theta).
    joint : optional
        ``None``: rigid on every pair. A sequence with one entry per pair: ``None`` (rigid),
        a :class:`~fbslab.models.Joint` (its labels must match the pair) or a tuple
        ``(k, c)`` / ``(k, c, m)``; then ``H_J = diag(1 / Z_J)`` (eq. 8, e.g.
        ``diag(h_tt, h_tt, h_rr)``). Or an array ``(n_freq, n_c, n_c)`` holding ``H_J``.
    outputs, inputs : sequence of str, optional
        Default: every output (input) of A then of B.

    Returns
    -------
    FRF
    """
    _check_frfs([A, B], ["A", "B"])
    freq, omega = A.freq, A.omega
    la, lb = set(A.outputs) | set(A.inputs), set(B.outputs) | set(B.inputs)
    common = la & lb
    if common:
        raise LabelError(f"DOF label {sorted(common)[0]!r} appears in both A and B")
    pairs = [tuple(p) for p in pairs]
    if not pairs:
        raise ValidationError("pairs: at least one coupling pair is needed")
    for p in pairs:
        if len(p) != 2 or not all(isinstance(x, str) for x in p):
            raise ValidationError(f"pairs: expected (label_of_A, label_of_B), got {p!r}")
        a, b = p
        for lab, frf, side in ((a, A, "A"), (b, B, "B")):
            if lab not in frf.outputs or lab not in frf.inputs:
                other = "B" if side == "A" else "A"
                where = f" (it is a DOF of {other}; pairs are (A label, B label))" \
                    if lab in (lb if side == "A" else la) else ""
                raise LabelError(f"pair {a}={b}: {lab!r} is not an output and input of "
                                 f"{side}{where}")
    ca = [p[0] for p in pairs]
    cb = [p[1] for p in pairs]
    for side, labs in (("A", ca), ("B", cb)):
        if len(set(labs)) != len(labs):
            raise ValidationError(f"pairs: a coupling DOF of {side} appears twice")
    n_c = len(pairs)
    p = QUANTITIES[A.quantity]
    HJ = np.zeros((freq.size, n_c, n_c), complex)
    if joint is not None:
        if isinstance(joint, np.ndarray) and joint.ndim == 3:
            if joint.shape != HJ.shape:
                raise ValidationError(f"joint: H_J has shape {joint.shape}, expected {HJ.shape}")
            HJ = np.array(joint, dtype=complex)
            if not np.all(np.isfinite(HJ)):
                raise ValidationError("joint: H_J holds NaN or inf")
        else:
            entries = list(joint)
            if len(entries) != n_c:
                raise ValidationError(f"joint: {len(entries)} entries for {n_c} pairs")
            for k, (e, (a, b)) in enumerate(zip(entries, pairs)):
                if e is None:
                    continue
                if isinstance(e, Joint):
                    if (e.a, e.b) != (a, b):
                        raise ValidationError(f"joint {e.a}={e.b} does not match pair {a}={b}")
                    j = e
                else:
                    try:
                        j = Joint(a, b, *[float(v) for v in e])
                    except TypeError:
                        raise ValidationError(f"joint entry {e!r} for pair {a}={b}: expected "
                                              "None, a Joint or (k, c[, m])") from None
                Z = j.impedance(omega)
                if np.any(Z == 0):
                    i0 = int(np.flatnonzero(Z == 0)[0])
                    raise SingularInterfaceError(
                        f"joint {a}={b}: Z_J vanishes at {_line(freq, i0)}")
                HJ[:, k, k] = (1j * omega) ** p / Z

    o_lab = _as_label_list(outputs, "outputs") or list(A.outputs) + list(B.outputs)
    i_lab = _as_label_list(inputs, "inputs") or list(A.inputs) + list(B.inputs)
    for lab in o_lab:
        if lab not in A.outputs and lab not in B.outputs:
            raise LabelError(f"outputs: unknown label {lab!r} (not an output of A or B)")
    for lab in i_lab:
        if lab not in A.inputs and lab not in B.inputs:
            raise LabelError(f"inputs: unknown label {lab!r} (not an input of A or B)")

    # Kernel of eq. 1 / b-matrix of eq. 12: A_H_cc + B_H_cc + H_J.
    Kc = A.block(ca, ca) + B.block(cb, cb) + HJ
    # Right side of eq. 9 per unit input: B_H_c,i for inputs of B, -A_H_c,i for inputs of A.
    n_f = freq.size
    Rc = np.zeros((n_f, n_c, len(i_lab)), complex)
    ia = [k for k, x in enumerate(i_lab) if x in A.inputs]
    ib = [k for k, x in enumerate(i_lab) if x not in A.inputs]
    if ia:
        Rc[:, :, ia] = -A.block(ca, [i_lab[k] for k in ia])
    if ib:
        Rc[:, :, ib] = B.block(cb, [i_lab[k] for k in ib])
    # Coupling force on A's side per unit input (eq. 9). Batched LU with partial pivoting: the
    # closed-form 2x2 inverse of eqs. 13-16 (adjugate / determinant) is algebraically the
    # same but loses accuracy like cond^2 on a kernel dominated by a free subsystem's
    # rigid-body receptance (low frequencies), so it is not used for the numbers.
    try:
        G = np.linalg.solve(Kc, Rc)
    except np.linalg.LinAlgError:
        s = np.linalg.svd(Kc, compute_uv=False)
        k = int(np.argmin(s[:, -1] / np.maximum(s[:, 0], 1e-300)))
        raise SingularInterfaceError(
            f"receptance coupling: the interface kernel A_H_cc + B_H_cc + H_J is singular at "
            f"{_line(freq, k)}") from None
    # Propagation (eqs. 10-11): u = H0 f + [A_H_o,c; -B_H_o,c] g.
    oa = [k for k, x in enumerate(o_lab) if x in A.outputs]
    ob = [k for k, x in enumerate(o_lab) if x not in A.outputs]
    P = np.zeros((n_f, len(o_lab), n_c), complex)
    if oa:
        P[:, oa, :] = A.block([o_lab[k] for k in oa], ca)
    if ob:
        P[:, ob, :] = -B.block([o_lab[k] for k in ob], cb)
    H = np.einsum("fij,fjk->fik", P, G)
    for sub, rows_k in ((A, oa), (B, ob)):
        cols_k = [k for k, x in enumerate(i_lab) if x in sub.inputs]
        if rows_k and cols_k:
            H[:, np.array(rows_k)[:, None], np.array(cols_k)[None, :]] += sub.block(
                [o_lab[k] for k in rows_k], [i_lab[k] for k in cols_k])
    if not np.all(np.isfinite(H)):
        raise SingularInterfaceError("receptance coupling: the coupled FRF is not finite")
    prov = {"source": "coupling", "method": "receptance coupling (Jetmundsen 1988)",
            "pairs": [f"{a}={b}" for a, b in pairs], "joint": joint is not None}
    return FRF(freq, H, o_lab, i_lab, A.quantity, prov)
