"""Receptance coupling of two subsystems (Jetmundsen et al. 1988; Bouslema et al. 2022)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import LabelError, SingularInterfaceError, ValidationError
from ..frf import FRF, QUANTITIES
from ..models.assembly import Joint
from ._parsing import _as_label_list, _check_frfs
from ._solver import _line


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
