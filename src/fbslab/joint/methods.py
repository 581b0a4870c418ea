"""Direct (line-by-line) estimators of the joint impedance ``Z_J(omega)`` from FRF data.

Notation (all receptances, every line at once): pairs ``(a_k, b_k)``, ``k = 1..n``; interface
``I = (a, b)``; ``Y_aa``, ``Y_bb``: uncoupled interface receptances of the A and B sides
(subsystem FRFs); ``Y_C``: coupled FRF; ``B = [I, -I]``; ``Y_S = Y_aa + Y_bb = B Y B^T``. The
massless joint adds ``B^T Z_J B`` to the dynamic stiffness (DESIGN.md sign convention).

Derivations
-----------
*Condensation.* Inverting a subsystem's receptance restricted to its interface gives its exact
dynamic stiffness condensed on the interface (no load acts on its internal DOFs), so the
coupled interface receptance satisfies

    Y_C,II^-1 = blockdiag(Y_aa, Y_bb)^-1 + B^T Z_J B
              = blockdiag(Y_aa^-1, Y_bb^-1) + [[Z_J, -Z_J], [-Z_J, Z_J]].            (1)

*LM-FBS.* Eliminating the interface forces (de Klerk, Rixen & Voormeeren 2008, AIAA J. 46(5),
eq. 27) with ``D = (Y_S + Z_J^-1)^-1``: ``Y_C = Y - Y B^T D B Y``, so for A-side responses
``p`` and B-side excitations ``q``

    Y_C,pq = Y_pa D Y_bq,       Y_C,qp = Y_qb D Y_ap.                                   (2)

Methods (``METHODS``)
---------------------
``"in-situ"``  -- the off-diagonal block of (1): ``Z_J = -[Y_C,II^-1]_ab`` (averaged with the
    transpose of the ``ba`` block, reciprocity). Uses the coupled FRF only: the subsystems'
    condensed stiffnesses sit in the diagonal blocks. (Meggitt, Elliott, Moorhouse & Lai 2016,
    Proc. IMechE C 230(6), "In situ determination of dynamic stiffness for resilient
    elements"; the "in-situ" blocked-force family of de Klerk's group.)
``"transfer"`` -- (2) with ``p = a``, ``q = b``: ``D = Y_aa^-1 Y_C,ab Y_bb^-1``,
    ``Z_J = (D^-1 - Y_aa - Y_bb)^-1`` for a full ``n x n`` joint matrix (several pairs at
    once). The coupled transfer FRF across the joint and the subsystems' interface FRFs, as in
    Tsai & Chou 1988 (J. Sound Vib. 125(3), single bolted joint) and Ren & Beards 1995 (J.
    Sound Vib. 186(4), "Identification of joint properties of a structure using FRF data").
``"decoupling"`` -- inverse substructuring, the primal (impedance) form of decoupling
    (Voormeeren & Rixen 2012, J. Sound Vib. 331): ``Delta = Y_C,II^-1 - blockdiag(Y_aa,
    Y_bb)^-1 = B^T Z_J B`` by (1); the least-squares ``Z_J`` of the four blocks is
    ``Z_J = B Delta B^T / 4``.
``"extended"`` -- (2) over an extended interface: responses ``p = a + internal A DOFs``,
    excitations ``q = b + internal B DOFs`` (or internal DOFs only): ``D`` from the
    least-squares (pseudo-inverse) solutions ``D = Y_pa^+ Y_C,pq Y_bq^+`` (and ``Y_qb^+ Y_C,qp
    Y_ap^+``), then as ``"transfer"``. Needs ``Y_pa`` of full column rank: every interface DOF
    must be observed independently by the responses. The rank of the internal-only block is
    checked on every line: numerically (singular values below ``RANK_RTOL s_max``: a
    structural deficiency, reported naming the DOFs of the unobserved direction) and against
    the noise (below ``3 ||noise||_F``, the Frobenius norm of the block's noise). A deficiency
    is a warning when the interface rows are used too -- and on the lines concerned the
    interface rows are then used alone, since the unweighted least squares would take the
    noise-dominated internal rows as exact -- and an error when only internal DOFs are.

First-order noise propagation
-----------------------------
Each estimate is a holomorphic composition of inverses and products of the measured blocks,
so ``dZ_J = sum_k L_k dX_k R_k`` (or a transposed form) with analytic ``L_k, R_k``
(``d(X^-1) = -X^-1 dX X^-1``; for the pseudo-inverse of a tall block the holomorphic part
``-X^+ dX X^+``, the first-order term on consistent data). For independent circular noise of
variance ``v`` on each measured entry, ``Var(Z_ij) = sum_e |dZ_ij/dy_e|^2 v_e`` and
``Var(Re Z) = Var(Im Z) = Var(Z)/2``. Entries used twice (a subsystem block in both ``Y_pa`` and
``Y_aa``, reciprocity fill-ins) are accounted for exactly: their coefficients are summed
before squaring.

Conditioning
------------
Each method reports per line an amplification factor ``cond`` bounding the relative error of
``Z_J`` per relative error of the data: ``kappa(Y_C,II)`` (in-situ); ``kappa(Y_J) rho kappa(D)``
with the cancellation ratio ``rho = ||D^-1|| / ||Y_J||`` of ``Y_J = D^-1 - Y_S`` (transfer,
extended: large for stiff joints, ``Y_J -> 0``); ``max(kappa(Y_C,II), kappa(Y_aa),
kappa(Y_bb)) ||Y_C,II^-1|| / ||Delta||`` (decoupling). Lines whose inverted matrix is
numerically singular (``kappa >= 1 / (m eps)``) get no estimate (NaN, zero weight).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..coupling import inv_lines, line_cond, pinv_lines, singular_limit
from ..errors import IllConditionedWarning, LabelError, SingularInterfaceError, ValidationError
from .problem import Block, JointData

__all__ = ["METHODS", "DirectEstimate", "direct", "RANK_RTOL"]

METHODS = ("in-situ", "transfer", "decoupling", "extended")
#: Relative singular-value tolerance of the numerical rank test of the extended method.
RANK_RTOL = 1e-8
#: Noise multiple below which a singular value counts as zero (noise-level rank test).
RANK_NOISE_FACTOR = 3.0


@dataclass
class DirectEstimate:
    """Line-by-line joint impedance and its first-order noise variance.

    Attributes
    ----------
    freq : ndarray, shape (n_freq,)
        Lines in Hz.
    Z : ndarray, shape (n_freq, n, n), complex
        ``Z_J`` on each line (NaN on singular lines), N/m, N m/rad, ...
    Z_var : ndarray, shape (n_freq, n, n)
        ``Var(Z_ij) = E|dZ_ij|^2`` to first order (inf on singular lines); the name of the
        same quantity in :class:`~fbslab.joint.JointEstimate`. ``var`` is its former name, a
        deprecated alias for one release.
    cond : ndarray, shape (n_freq,)
        Error amplification of the method on each line (module docstring).
    method : str
    info : dict
        Method details (DOFs used, rank report, per-factor condition numbers).
    """

    freq: np.ndarray
    Z: np.ndarray
    Z_var: np.ndarray
    cond: np.ndarray
    method: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def var(self) -> np.ndarray:
        """Deprecated alias of :attr:`Z_var` (one release)."""
        warnings.warn("DirectEstimate.var is deprecated: use DirectEstimate.Z_var",
                      DeprecationWarning, stacklevel=2)
        return self.Z_var


# ====================================================================== helpers
# Condition numbers (line_cond), the singular-line limit (singular_limit) and the batched
# inverses and pseudo-inverses with NaN on singular lines (inv_lines, pinv_lines) are the
# kernels of the coupling's interface solver (fbslab.coupling): one implementation of each.


def _sym(X: np.ndarray) -> np.ndarray:
    return 0.5 * (X + np.swapaxes(X, 1, 2))


def _norm2(X: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X, ord=2, axis=(1, 2))


class _Propagator:
    """Accumulates ``dZ = sum L dX R`` terms per measured block and returns ``Var(Z)``.

    ``add(name, L, R, kind)`` with ``kind``:
    ``"plain"``: ``L dX R``; ``"inner_t"``: ``L dX^T R``; ``"outer_t"``: ``(L dX R)^T``.
    The coefficient of ``dX[r, s]`` in ``dZ[i, j]`` is, respectively, ``L[i,r] R[s,j]``,
    ``L[i,s] R[r,j]`` and ``L[j,r] R[s,i]``.
    """

    def __init__(self, blocks: dict[str, Block]):
        self.blocks = blocks
        self.coef: dict[str, np.ndarray] = {}

    def add(self, name: str, L: np.ndarray, R: np.ndarray, kind: str = "plain") -> None:
        if kind == "plain":
            c = np.einsum("fir,fsj->fijrs", L, R)
        elif kind == "inner_t":
            c = np.einsum("fis,frj->fijrs", L, R)
        elif kind == "outer_t":
            c = np.einsum("fjr,fsi->fijrs", L, R)
        else:  # pragma: no cover - programming error
            raise ValueError(kind)
        if name in self.coef:
            self.coef[name] = self.coef[name] + c
        else:
            self.coef[name] = c

    def variance(self) -> np.ndarray:
        out = None
        for name, c in self.coef.items():
            v = np.einsum("fijrs,frs->fij", np.abs(c) ** 2, self.blocks[name].var)
            out = v if out is None else out + v
        return out  # type: ignore[return-value]


def _finish(data: JointData, Z: np.ndarray, var: np.ndarray, cond: np.ndarray, good: np.ndarray,
            method: str, info: dict, cond_threshold: float) -> DirectEstimate:
    var = np.where(good[:, None, None] & np.isfinite(var), var, np.inf)
    Z = np.where(good[:, None, None], Z, np.nan)
    freq = data.freq
    if not np.any(good):
        k = int(np.argmax(cond))
        raise SingularInterfaceError(
            f"{method}: the identification problem is singular on every line (condition "
            f"number {cond[k]:.3g} at {freq[k]:g} Hz); check that the pairs are right and "
            "that the joint is not rigid")
    nbad = int((~good).sum())
    if nbad:
        k = int(np.flatnonzero(~good)[0])
        warnings.warn(f"{method}: {nbad} numerically singular line(s) skipped, first at "
                      f"{freq[k]:g} Hz", IllConditionedWarning, stacklevel=3)
    ill = good & (cond > cond_threshold)
    if np.any(ill):
        k = int(np.argmax(np.where(ill, cond, -np.inf)))
        warnings.warn(f"{method}: ill-conditioned on {int(ill.sum())} line(s), worst "
                      f"{cond[k]:.3g} at {freq[k]:g} Hz (threshold {cond_threshold:.3g}): "
                      "noise is amplified there (those lines get low weight)",
                      IllConditionedWarning, stacklevel=3)
    gc = cond[good]
    info.update({"cond_max": float(gc.max()), "cond_median": float(np.median(gc)),
                 "worst_line_hz": float(freq[good][int(np.argmax(gc))]),
                 "singular_lines": nbad})
    return DirectEstimate(freq, Z, var, cond, method, info)


# ====================================================================== in-situ
def _in_situ(data: JointData, cond_threshold: float) -> DirectEstimate:
    n, I = data.n, data.interface
    C = data.coupled_block(I, I)
    m = 2 * n
    cond = line_cond(C.data)
    good = cond < singular_limit(m)
    Zc = inv_lines(C.data, good)
    a, b = np.arange(n), n + np.arange(n)
    Z = -0.5 * (Zc[:, a][:, :, b] + np.swapaxes(Zc[:, b][:, :, a], 1, 2))
    prop = _Propagator({"C": C})
    # dZ = 1/2 (Zc[a,:] dY Zc[:,b] + (Zc[b,:] dY Zc[:,a])^T)
    prop.add("C", 0.5 * Zc[:, a, :], Zc[:, :, b], "plain")
    prop.add("C", 0.5 * Zc[:, b, :], Zc[:, :, a], "outer_t")
    return _finish(data, Z, prop.variance(), cond, good, "in-situ",
                   {"coupled_dofs": I, "kappa": "cond(Y_C,II)"}, cond_threshold)


# ====================================================================== decoupling
def _decoupling(data: JointData, cond_threshold: float) -> DirectEstimate:
    n, I = data.n, data.interface
    C = data.coupled_block(I, I)
    Ma = data.side_block(data.a)
    Mb = data.side_block(data.b)
    Yaa, Ybb = _sym(Ma.data), _sym(Mb.data)
    m = 2 * n
    ca, cb, cc = line_cond(Yaa), line_cond(Ybb), line_cond(C.data)
    good = (cc < singular_limit(m)) & (ca < singular_limit(n)) & (cb < singular_limit(n))
    Zc = inv_lines(C.data, good)
    Ia, Ib = inv_lines(Yaa, good), inv_lines(Ybb, good)
    Delta = Zc.copy()
    Delta[:, :n, :n] -= Ia
    Delta[:, n:, n:] -= Ib
    Bm = np.concatenate([np.eye(n), -np.eye(n)], axis=1)
    Z = 0.25 * (Bm @ Delta @ Bm.T)
    prop = _Propagator({"C": C, "A": Ma, "B": Mb})
    prop.add("C", -0.25 * (Bm @ Zc), Zc @ Bm.T)
    for name, Inv in (("A", Ia), ("B", Ib)):  # dY_sym = (dM + dM^T)/2
        prop.add(name, 0.125 * Inv, Inv, "plain")
        prop.add(name, 0.125 * Inv, Inv, "inner_t")
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = _norm2(np.nan_to_num(Zc)) / np.maximum(_norm2(np.nan_to_num(Delta)), 1e-300)
    cond = np.maximum(np.maximum(cc, ca), cb) * np.maximum(ratio, 1.0)
    info = {"coupled_dofs": I, "kappa": "max(cond(Y_C,II), cond(Y_aa), cond(Y_bb)) * "
            "||Y_C^-1|| / ||Delta||", "cond_coupled_max": float(np.max(cc[good]))}
    return _finish(data, Z, prop.variance(), cond, good, "decoupling", info, cond_threshold)


# ====================================================================== transfer family
def _rank_report(data: JointData, X: Block, internal: list[str], iface: list[str],
                 side: str, required: bool) -> dict[str, Any]:
    """Numerical rank of the internal-to-interface block ``X`` (n_int x n) on every line."""
    n = len(iface)
    nf = X.data.shape[0]
    if not internal and not required:
        return {"side": side, "internal": [], "note": "no internal DOF on this side"}
    if len(internal) < n:
        msg = (f"extended: {len(internal)} internal DOF(s) of the {side} side "
               f"({', '.join(internal) or 'none'}) cannot observe {n} interface DOFs "
               f"({', '.join(iface)}) independently")
        if required:
            raise SingularInterfaceError(msg + "; add internal DOFs or use the interface rows")
        warnings.warn(msg, IllConditionedWarning, stacklevel=4)
        return {"side": side, "rank_deficient_lines": nf, "internal": internal}
    U, s, Vh = np.linalg.svd(X.data, full_matrices=False)
    noise = RANK_NOISE_FACTOR * np.sqrt(np.sum(X.var, axis=(1, 2)))
    tol = np.maximum(RANK_RTOL * s[:, 0], noise)
    rank = np.sum(s > tol[:, None], axis=1)
    bad = rank < n
    structural = np.sum(s > (RANK_RTOL * s[:, 0])[:, None], axis=1) < n
    rep: dict[str, Any] = {"side": side, "internal": internal,
                           "rank_tolerance": f"max({RANK_RTOL:g} s_max, "
                                             f"{RANK_NOISE_FACTOR:g} ||noise||_F)",
                           "rank_min": int(rank.min()), "rank_deficient_lines": int(bad.sum()),
                           "structurally_deficient_lines": int(structural.sum()),
                           "smallest_relative_singular_value": float(np.min(s[:, -1] / s[:, 0])),
                           "_observed": ~bad}
    if np.any(structural) or (required and np.any(bad)):
        k = int(np.argmin(s[:, -1] / s[:, 0]))
        v = np.abs(Vh[k, -1, :])  # weakest interface direction (right singular vector)
        dofs = [iface[j] for j in np.flatnonzero(v > 0.3 * v.max())]
        rep["unobserved_direction"] = dofs
        which = structural if np.any(structural) else bad
        kind = (f"numerical rank {int(np.min(np.sum(s > (RANK_RTOL * s[:, 0])[:, None], 1)))}"
                f" < {n} at tolerance {RANK_RTOL:g} s_max" if np.any(structural) else
                f"rank {int(rank.min())} < {n} above {RANK_NOISE_FACTOR:g} ||noise||_F")
        msg = (f"extended: the internal DOFs {', '.join(internal)} do not observe the "
               f"interface DOF(s) {', '.join(dofs)} independently on {int(which.sum())} of "
               f"{nf} lines ({kind}, first at {data.freq[int(np.flatnonzero(which)[0])]:g} Hz)")
        if required:
            raise SingularInterfaceError(msg + "; use the interface rows too "
                                         "(use_interface=True) or other internal DOFs")
        warnings.warn(msg + "; on those lines the interface rows are used alone",
                      IllConditionedWarning, stacklevel=4)
    return rep


def _transfer_family(data: JointData, cond_threshold: float, internal_a: list[str],
                     internal_b: list[str], use_interface: bool, method: str) -> DirectEstimate:
    n, a, b = data.n, data.a, data.b
    # Measured subsystem blocks: responses at interface + internal DOFs, excitation at the
    # interface (M_A = Y_A[a + p_int, a], M_B = Y_B[b + q_int, b]); reciprocity gives the rest.
    Ma = data.side_block(a + internal_a, a)
    Mb = data.side_block(b + internal_b, b)
    pa = list(range(n)) + [n + k for k in range(len(internal_a))] if use_interface else \
        [n + k for k in range(len(internal_a))]
    qb = list(range(n)) + [n + k for k in range(len(internal_b))] if use_interface else \
        [n + k for k in range(len(internal_b))]
    p_lab = [Ma.rows[k] for k in pa]
    q_lab = [Mb.rows[k] for k in qb]
    info: dict[str, Any] = {"responses_A_side": p_lab, "excitations_B_side": q_lab}
    if method == "extended":
        info["rank"] = [
            _rank_report(data, Block(Ma.data[:, n:], Ma.var[:, n:], Ma.rows[n:], Ma.cols,
                                     Ma.source), internal_a, a, "A", not use_interface),
            _rank_report(data, Block(Mb.data[:, n:], Mb.var[:, n:], Mb.rows[n:], Mb.cols,
                                     Mb.source), internal_b, b, "B", not use_interface),
        ]
    Sa = np.eye(Ma.data.shape[1])[pa]  # row selectors (n_p x n_rows)
    Sb = np.eye(Mb.data.shape[1])[qb]
    X = Ma.data[:, pa]          # Y_pa  (n_p x n)
    W = np.swapaxes(Mb.data[:, qb], 1, 2)  # Y_bq = M_B[q]^T (n x n_q)
    # Coupled transfer blocks across the joint, whichever directions were measured.
    dirs = []
    try:
        dirs.append(("T1", data.coupled_block(p_lab, q_lab)))
    except LabelError as exc:
        err1: LabelError | None = exc
    else:
        err1 = None
    try:
        dirs.append(("T2", data.coupled_block(q_lab, p_lab)))
    except LabelError:
        pass
    if not dirs:
        assert err1 is not None
        raise err1
    info["coupled_directions"] = [("A->B" if nm == "T1" else "B->A") for nm, _ in dirs]
    Yaa = _sym(Ma.data[:, :n])
    Ybb = _sym(Mb.data[:, :n])
    lim_p, lim_n = singular_limit(max(len(pa), len(qb))), singular_limit(n)
    cX, cW = line_cond(X), line_cond(np.swapaxes(W, 1, 2))
    good = (cX < lim_p) & (cW < lim_p)
    Xp = pinv_lines(X, good)                          # (n x n_p)
    Wp = np.swapaxes(pinv_lines(np.swapaxes(W, 1, 2), good), 1, 2)  # W^+ (n_q x n)
    Ds = []
    for nm, T in dirs:
        if nm == "T1":
            Ds.append(Xp @ T.data @ Wp)
        else:  # D = Y_qb^+ Y_C,qp Y_ap^+ = W^+^T T2 X^+^T
            Ds.append(np.swapaxes(Wp, 1, 2) @ T.data @ np.swapaxes(Xp, 1, 2))
    D = sum(Ds) / len(Ds)
    cD = line_cond(np.nan_to_num(D) + (~good)[:, None, None] * np.eye(n))
    good &= cD < lim_n
    Dinv = inv_lines(D, good)
    YJ = Dinv - Yaa - Ybb
    cJ = line_cond(np.nan_to_num(YJ) + (~good)[:, None, None] * np.eye(n))
    good &= cJ < lim_n
    Z = inv_lines(YJ, good)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = _norm2(np.nan_to_num(Dinv)) / np.maximum(_norm2(np.nan_to_num(YJ)), 1e-300)
    cond = cJ * np.maximum(rho, 1.0) * cD
    # ---------------------------------------------------------------- propagation
    blocks = {"A": Ma, "B": Mb}
    for nm, T in dirs:
        blocks[nm] = T
    prop = _Propagator(blocks)
    U, V = Z @ Dinv, Dinv @ Z
    w = 1.0 / len(Ds)
    for (nm, _), Dk in zip(dirs, Ds):
        if nm == "T1":
            # dD1 = -X^+ dX D1 + X^+ dT1 W^+ - D1 dW W^+,  X = Sa M_A, W = (Sb M_B)^T
            prop.add("A", -w * (U @ Xp) @ Sa, Dk @ V)
            prop.add("T1", w * (U @ Xp), Wp @ V)
            prop.add("B", -w * (U @ Dk), Sb.T @ (Wp @ V), "inner_t")
        else:
            # D2 = X2^+ T2 W2^+, X2 = Y_qb = Sb M_B, W2 = Y_ap = (Sa M_A)^T
            X2p = np.swapaxes(Wp, 1, 2)          # (n x n_q)
            W2p = np.swapaxes(Xp, 1, 2)          # (n_p x n)
            prop.add("B", -w * (U @ X2p) @ Sb, Dk @ V)
            prop.add("T2", w * (U @ X2p), W2p @ V)
            prop.add("A", -w * (U @ Dk), Sa.T @ (W2p @ V), "inner_t")
    # Y_aa = sym(M_A[:n]): Z dY_aa Z (and likewise B)
    Ea = np.zeros((n, Ma.data.shape[1]))
    Ea[:, :n] = np.eye(n)
    Eb = np.zeros((n, Mb.data.shape[1]))
    Eb[:, :n] = np.eye(n)
    for name, E in (("A", Ea), ("B", Eb)):
        prop.add(name, 0.5 * Z @ E, Z, "plain")
        prop.add(name, 0.5 * Z, E.T @ Z, "inner_t")
    info.update({"kappa": "cond(Y_J) * ||D^-1||/||Y_J|| * cond(D)",
                 "cancellation_max": float(np.max(rho[good])) if np.any(good) else None,
                 "cond_D_max": float(np.max(cD[good])) if np.any(good) else None})
    return _finish(data, Z, prop.variance(), cond, good, method, info, cond_threshold)


# ====================================================================== dispatcher
def direct(
    data: JointData,
    method: str = "in-situ",
    *,
    internal: Sequence[str] | None = None,
    use_interface: bool = True,
    cond_threshold: float = 1e10,
) -> DirectEstimate:
    """Line-by-line joint impedance of one of :data:`METHODS` (module docstring).

    Parameters
    ----------
    data : JointData
        From :func:`fbslab.joint.problem.prepare`.
    method : str
        ``"in-situ"``, ``"transfer"``, ``"decoupling"`` or ``"extended"``.
    internal : sequence of str, optional
        Extended method: internal DOFs of either side to add (default: every non-interface
        DOF that the subsystem FRFs hold as outputs and the coupled FRF as outputs and inputs).
    use_interface : bool
        Extended method: also use the interface rows and columns (default True).
    cond_threshold : float
        Lines above it raise an :class:`IllConditionedWarning`.

    Returns
    -------
    DirectEstimate
    """
    if method == "in-situ":
        return _in_situ(data, cond_threshold)
    if method == "decoupling":
        return _decoupling(data, cond_threshold)
    if method == "transfer":
        return _transfer_family(data, cond_threshold, [], [], True, "transfer")
    if method == "extended":
        if internal is None:
            ia, ib = data.internal_labels("a"), data.internal_labels("b")
        else:
            if isinstance(internal, str):
                internal = [internal]
            ia, ib = [], []
            a_subs = {data.side_of[x] for x in data.a}
            iface = set(data.interface)
            for lab in internal:
                if lab in iface:
                    raise LabelError(f"internal: {lab!r} is an interface DOF")
                side = data.owner(lab)
                (ia if side in a_subs else ib).append(lab)
        if not ia and not ib and not use_interface:
            raise ValidationError("extended: no internal DOF available and use_interface=False")
        ext = _transfer_family(data, cond_threshold, ia, ib, use_interface, "extended")
        observed = np.ones(data.freq.size, bool)
        for rep in ext.info.get("rank", []):
            observed &= rep.pop("_observed", np.ones(data.freq.size, bool))
        if not use_interface or np.all(observed) or not (ia or ib):
            return ext
        # Lines where the internal rows do not observe every interface direction above the
        # noise: an unweighted least squares would mix them in as if exact; use the interface
        # rows alone there (the transfer estimate).
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IllConditionedWarning)
            tr = _transfer_family(data, np.inf, [], [], True, "transfer")
        pick = observed[:, None, None]
        ext.Z = np.where(pick, ext.Z, tr.Z)
        ext.Z_var = np.where(pick, ext.Z_var, tr.Z_var)
        ext.cond = np.where(observed, ext.cond, tr.cond)
        ext.info["lines_with_internal_rows"] = int(observed.sum())
        return ext
    raise ValidationError(f"method: unknown {method!r}; expected one of "
                          f"{', '.join(METHODS)} or 'forward'")
