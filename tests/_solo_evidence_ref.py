"""The rounding bound of :func:`fbslab.modal.evidence.solo_evidence` shared by its tests
(``test_modal_gram``, ``test_modal_twelve``): the condition numbers of each pole's pair of
columns after the residual terms are projected out, and of the residual-term block."""

from __future__ import annotations

import numpy as np

from fbslab.modal import lsfd as lsfd_mod

EPS = float(np.finfo(float).eps)


def projected_pairs(lam, omega, quantity="accelerance", lower=True, n_upper=2):
    """``(Qr, pairs, cond_r)``: the Householder ``Q`` of the column-scaled residual-term
    block, each pole's two real columns with that block projected out (list of (2 n_f, 2)),
    and the block's condition number."""
    Gm = lsfd_mod.basis(lam, omega, quantity, False, 0)
    Gr = lsfd_mod.basis(np.zeros(0, complex), omega, quantity, lower, n_upper)
    Pm = np.concatenate([Gm.real, Gm.imag])
    Pr = np.concatenate([Gr.real, Gr.imag])
    Pr = Pr / np.linalg.norm(Pr, axis=0)
    Qr = np.linalg.qr(Pr)[0]
    m = lam.size
    pairs = []
    for r in range(m):
        g = Pm[:, [r, m + r]]
        pairs.append(g - Qr @ (Qr.T @ g))
    return Qr, pairs, float(np.linalg.cond(Pr))


def solo_tolerance(g, cond_r):
    """Relative bound for one pole: ``1e2 eps cond`` of its projected pair and of the
    residual block (both projections are made to that accuracy), plus the 1e-14
    regularisation of the 2 x 2 Gram matrix."""
    cond = np.linalg.cond(g / np.linalg.norm(g, axis=0))
    return 1e2 * EPS * (cond + cond_r) + 1e-14 * cond**2
