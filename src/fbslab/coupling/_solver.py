"""The batched interface solver of LM-FBS (eq. 2 of :mod:`fbslab.coupling`): conditioning
screen, exact condition numbers, regularisation, and the assembly of the output in chunks."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._util import check_memory, chunk_lines, cond_from_sv, format_bytes
from ..errors import IllConditionedWarning, SingularInterfaceError, ValidationError
from ..frf import FRF
from ._operators import Ref, _accumulate, _boolean_spec, _plain_spec, _Sub, _Term

#: Seed of the random probe vectors of the cheap conditioning screen (deterministic).
_PROBE_SEED = 20080501


#: Output chunk (bytes) of the final assembly (a few lines: Y[o, i] is added while hot).
_CACHE_BYTES = 32 * 2**20


#: A probe underestimates ||A^-1|| by more than this factor with probability ~ n * 1e-6 each.
_PROBE_SAFETY = 1e-3


# ====================================================================== conditioning, solve
def _line(freq: np.ndarray, k: int) -> str:
    return f"{freq[k]:g} Hz (line {k})"


_cond_from_sv = cond_from_sv  # s_max / s_min per line (fbslab._util)


# ====================================================================== shared batched kernels
# The interface solves of fbslab.joint (its direct estimators and the forward model) use these
# kernels, so that LM-FBS, condition numbers and the singular-line policy are written once.
# Every kernel works on a stack of matrices (..., m, n): all lines (and groups) at once.
def singular_limit(n: int) -> float:
    """Condition number ``1 / (n eps)`` at and above which a matrix of order ``n`` counts as
    numerically singular (its smallest singular value is below the round-off ``n eps s_max`` of
    a backward-stable factorisation; Higham 2002, *Accuracy and Stability of Numerical
    Algorithms*, sec. 1.6 and Thm 9.4)."""
    return 1.0 / (max(int(n), 1) * np.finfo(float).eps)


def line_cond(A: np.ndarray) -> np.ndarray:
    """Exact 2-norm condition number ``s_max / s_min`` of each matrix of a stack.

    Parameters
    ----------
    A : ndarray, shape (..., m, n)
        Finite matrices (a stack of lines).

    Returns
    -------
    ndarray, shape (...)
        ``inf`` where ``s_min = 0`` or the ratio is not finite; 1 for empty matrices.
    """
    c = cond_from_sv(np.linalg.svd(A, compute_uv=False))
    return np.where(np.isfinite(c), c, np.inf)


def inv_lines(A: np.ndarray, good: np.ndarray | None = None) -> np.ndarray:
    """Batched inverse of a stack of square matrices ``A`` (..., n, n).

    ``good`` (...) bool: only those lines are inverted, the others are NaN (a numerically
    singular line carries no estimate). Without ``good`` every line is inverted by one batched
    LU (``numpy.linalg.inv``), and if LAPACK meets an exact zero pivot the whole stack falls
    back to the pseudo-inverse (``numpy.linalg.pinv``, the minimum-norm solution on the
    singular lines, the inverse to round-off on the others).
    """
    if good is None:
        try:
            return np.linalg.inv(A)
        except np.linalg.LinAlgError:
            return np.linalg.pinv(A)
    out = np.full(A.shape, np.nan, complex)
    if np.any(good):
        out[good] = np.linalg.inv(A[good])
    return out


def pinv_lines(A: np.ndarray, good: np.ndarray | None = None) -> np.ndarray:
    """Batched pseudo-inverse (least-squares solution operator) of a stack of tall or square
    matrices ``A`` (..., m, n), shape (..., n, m); NaN on the lines that are not ``good``."""
    if good is None:
        return np.linalg.pinv(A)
    out = np.full((*A.shape[:-2], A.shape[-1], A.shape[-2]), np.nan, complex)
    if np.any(good):
        out[good] = np.linalg.pinv(A[good])
    return out


def solve_lines(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^-1 B`` on every line: one batched LU solve (``numpy.linalg.solve``, ``A`` (..., n, n),
    ``B`` (..., n, k)); on an exact zero pivot the whole stack falls back to the pseudo-inverse
    ``A^+ B`` (the minimum-norm least-squares solution on the singular lines)."""
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(A) @ B


def couple_interface(Y: np.ndarray, Z: np.ndarray, *, inverse: bool = False
                     ) -> np.ndarray | tuple[np.ndarray, ...]:
    """LM-FBS restricted to the interface DOFs of a joint, in impedance form.

    ``Y_C = Y - Y B^T D B Y`` with ``D = (I + Z B Y B^T)^-1 Z`` (eq. 1 of this module with
    ``Y_J = Z^-1``; de Klerk, Rixen & Voormeeren 2008, AIAA J. 46(5), eq. 27, written with
    ``(Y_S + Z^-1)^-1 = (I + Z Y_S)^-1 Z`` so that a stiff joint, ``Z -> inf``, stays exact, and
    a rigid direction needs no inverse of ``Z``). ``B = [I, -I]``: pair ``k`` joins DOF ``k``
    of ``I = (a_1..a_n, b_1..b_n)`` to DOF ``n + k``.

    Parameters
    ----------
    Y : ndarray, shape (..., 2 n, 2 n)
        Uncoupled (block-diagonal) receptance on ``I``, every line (and group) at once.
    Z : ndarray, shape (..., n, n)
        Joint impedance (N/m, ...).
    inverse : bool
        Also return the intermediate terms that a Jacobian needs (below); ``(I + Z Y_S)^-1``
        is then formed explicitly (one batched inverse, :func:`inv_lines`) instead of solved
        for ``Z`` (:func:`solve_lines`).

    Returns
    -------
    ndarray, shape (..., 2 n, 2 n)
        ``Y_C``; with ``inverse``: ``(Y_C, G, Y_S, L, D)``, ``G = Y B^T`` (..., 2n, n),
        ``Y_S = B Y B^T`` (..., n, n), ``L = (I + Z Y_S)^-1`` and ``D = L Z``.
    """
    n = Z.shape[-1]
    G = Y[..., :, :n] - Y[..., :, n:]           # Y B^T
    YS = G[..., :n, :] - G[..., n:, :]          # B Y B^T
    Gt = np.swapaxes(G, -1, -2)
    if not inverse:
        D = solve_lines(np.eye(n) + Z @ YS, Z)
        return Y - G @ D @ Gt
    L = inv_lines(np.eye(n) + Z @ YS)
    D = L @ Z
    return Y - G @ D @ Gt, G, YS, L, D


def _caller_level() -> int:
    """``stacklevel`` that points a warning at the first frame outside ``fbslab.coupling``
    (the user's call of couple/decouple/couple_to_file), however deep the engine is."""
    frame, level = sys._getframe(2), 2  # 1 is the function that warns
    while frame is not None and str(frame.f_globals.get("__name__", "")).startswith(
            "fbslab.coupling"):
        frame, level = frame.f_back, level + 1
    return level


def _check_lines(cond: np.ndarray, lines: np.ndarray, freq: np.ndarray, n: int,
                 threshold: float, what: str, hint: str) -> None:
    """Raise on numerically singular lines, warn on ill-conditioned ones."""
    singular_at = singular_limit(n)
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
            IllConditionedWarning, stacklevel=_caller_level())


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
    cond = line_cond(A)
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
    exact = line_cond(A) if want_cond else None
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
                cond_s = line_cond(A[suspects])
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
        cond_s = line_cond(A[suspects])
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


def _work_bytes(n_f: int, n_o: int, n_i: int, nC: int, nE: int) -> int:
    """Peak bytes of the interface problem of :func:`_engine` besides the output: the interface
    matrix (and its SVD), the right-hand sides with two probe columns (and their solution), the
    solution ``X`` and the output-side block ``Y[o, :] B_E^T``."""
    per_line = 3 * nC * nE + 2 * nC * (n_i + 2) + nE * n_i + n_o * nE
    return 16 * n_f * per_line


class _Solution:
    """The solved interface problem of eq. 2; :meth:`fill` assembles any block of lines of
    ``Y_C[o, i] = Y[o, i] - Y[o, :] B_E^T X`` (``X`` stored negated)."""

    def __init__(self, subs: Sequence[_Sub], o_rows: list[_Term], i_cols: list[_Term],
                 YoE: np.ndarray, X: np.ndarray, what: str) -> None:
        self.subs, self.o_rows, self.i_cols = subs, o_rows, i_cols
        self.YoE, self.X, self.what = YoE, X, what
        self.nE = X.shape[1]
        self.shape = (X.shape[0], YoE.shape[1], X.shape[2])
        # Overflow guard for the product (|sum_k a_k x_k| <= nE max|a| max|x|): cheap, no copy.
        self.bound = 4.0 * self.nE * _absmax(YoE) * _absmax(X)
        if not np.isfinite(self.bound):
            raise SingularInterfaceError(f"{what}: the interface solution is not finite; "
                                         f"{_SINGULAR_HINT}")

    def fill(self, out: np.ndarray, lines: slice) -> np.ndarray:
        """Lines ``lines`` of the coupled block into ``out`` (shape (n, n_o, n_i)), returned."""
        if self.nE == 1:  # an outer product per line: a broadcast beats 2000 tiny gemm calls
            np.multiply(self.YoE[lines], self.X[lines], out=out)
        else:
            np.matmul(self.YoE[lines], self.X[lines], out=out)
        _accumulate(out, self.subs, self.o_rows, self.i_cols, lines)
        if self.bound > 1e300 and not np.isfinite(out.sum()):
            raise SingularInterfaceError(f"{self.what}: the coupled FRF overflows; "
                                         f"{_SINGULAR_HINT}")
        return out


def _solve(subs: Sequence[_Sub], freq: np.ndarray, out_refs: Sequence[Ref],
           in_refs: Sequence[Ref], compat: Sequence[tuple[Ref, Ref | None]],
           equil: Sequence[tuple[Ref, Ref | None]],
           yj_blocks: Sequence[tuple[np.ndarray, np.ndarray]], reg: dict | None,
           threshold: float, want_cond: bool, what: str
           ) -> tuple[_Solution, np.ndarray | None, dict | None, np.ndarray | None]:
    """The interface problem of eq. 2, solved on every line; the output is not formed."""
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
    return _Solution(subs, o_rows, i_cols, YoE, X, what), cond, info, truncated


def _check_room(n_f: int, out_refs: Sequence[Ref], in_refs: Sequence[Ref], nC: int, nE: int,
                what: str, out_bytes: int | None = None, hint: str | None = None) -> None:
    """Refuse, before computing, a result that will not fit in memory (fbslab._util)."""
    n_o, n_i = len(out_refs), len(in_refs)
    full = 16 * n_f * n_o * n_i
    need = _work_bytes(n_f, n_o, n_i, nC, nE) + (full if out_bytes is None else out_bytes)
    check_memory(need, f"{what}: the coupled FRF ({n_f} lines x {n_o} outputs x {n_i} inputs, "
                       f"{format_bytes(full)})",
                 hint or "ask for fewer DOFs (outputs=/inputs=, fbslab couple --outputs/"
                         "--inputs), or stream it to a file (fbslab couple -o, "
                         "fbslab.coupling.couple_to_file)")


def _engine(subs: Sequence[_Sub], freq: np.ndarray, out_refs: Sequence[Ref],
            in_refs: Sequence[Ref], compat: Sequence[tuple[Ref, Ref | None]],
            equil: Sequence[tuple[Ref, Ref | None]],
            yj_blocks: Sequence[tuple[np.ndarray, np.ndarray]], reg: dict | None,
            threshold: float, want_cond: bool, what: str
            ) -> tuple[np.ndarray, np.ndarray | None, dict | None, np.ndarray | None]:
    """``Y[o,i] - Y[o,:] B_E^T (B_C Y B_E^T + Y_J)^-1 B_C Y[:,i]`` (eq. 2), block-wise, in
    memory: the output is allocated once and written once (no copy follows)."""
    _check_room(freq.size, out_refs, in_refs, len(compat), len(equil), what)
    sol, cond, info, truncated = _solve(subs, freq, out_refs, in_refs, compat, equil, yj_blocks,
                                        reg, threshold, want_cond, what)
    # Y_C = Y[o, i] + YoE (-X), chunked over lines so that each output chunk is still in cache
    # when the subsystem blocks are added (one write of the output, one read of Y[o, i]).
    H = np.empty(sol.shape, complex)
    for sl in chunk_lines(H.shape[0], 16 * max(H.shape[1] * H.shape[2], 1), _CACHE_BYTES):
        sol.fill(H[sl], sl)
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
