"""Shared fixtures and round-off tolerances. Random test networks: ``fbslab.models.random_network``.

Tolerances of exact-arithmetic identities are derived from the problem's conditioning, never
tuned to one CPU or BLAS: ``roundoff_tol(cond, n) = 3 n eps cond``, the first-order bound of a
backward-stable method (LU with partial pivoting has backward error ``gamma_3n |L||U|``: Higham,
*Accuracy and Stability of Numerical Algorithms*, 2nd ed., SIAM 2002, Thm 9.4; the forward
error is the backward error times the condition number, Thm 7.2). ``cond`` is the condition
number of the quantity compared (:func:`frf_condition`, :func:`modal_sum_condition`, or a
singular-value ratio); ``n`` the problem's order.

Import them in a test module with ``from conftest import roundoff_tol`` (pytest puts ``tests/``
on ``sys.path``).
"""

import numpy as np
import pytest

EPS = float(np.finfo(float).eps)


@pytest.fixture
def rng():
    return np.random.default_rng(20221215)


def roundoff_tol(cond, n: int, c: float = 3.0):
    """Round-off bound ``c n eps cond`` (relative), elementwise over ``cond``.

    Parameters
    ----------
    cond : float or ndarray
        Condition number(s) of the compared quantity (>= 1 for a meaningful bound).
    n : int
        Order of the problem (DOFs, matrix size, terms summed).
    c : float
        Constant of the backward-error bound (3 for LU, Higham 2002 Thm 9.4).
    """
    return c * max(int(n), 1) * EPS * np.maximum(np.asarray(cond, dtype=float), 1.0)


def line_errors(actual, reference):
    """Per-line relative error ``max |actual - reference| / max |reference|`` over each
    frequency line's block (arrays of shape (n_freq, ...)), shape (n_freq,)."""
    a, r = np.asarray(actual), np.asarray(reference)
    axes = tuple(range(1, r.ndim))
    return np.abs(a - r).max(axis=axes) / np.abs(r).max(axis=axes)


def frf_condition(model, freq):
    """Condition number of the receptance ``H = Z^-1`` at each line, ``Z = K + i w C - w^2 M``,
    for normwise relative perturbations of M, C and K:
    ``kappa(w) = ||Z(w)^-1||_2 (||K||_2 + w ||C||_2 + w^2 ||M||_2)`` (Higham 2002, Thm 7.2 with
    ``E = ||dK|| + w ||dC|| + w^2 ||dM||``); it exceeds the 2-norm ``cond(Z)`` where K and
    ``w^2 M`` cancel (resonances, and near 0 Hz when there is a rigid-body mode). Shape (n_freq,)."""
    w = 2 * np.pi * np.asarray(freq, dtype=float)
    Z = model.dynamic_stiffness(w)
    zinv = 1.0 / np.linalg.svd(Z, compute_uv=False)[:, -1]
    nK, nC, nM = (np.linalg.norm(X, 2) for X in (model.K, model.C, model.M))
    return zinv * (nK + w * nC + w**2 * nM)


def modal_sum_condition(model, freq, H=None):
    """Condition number of the modal summation ``H = sum_r psi_r l_r / (i w - lambda_r)
    - Phi Phi^T / w^2`` at each line: ``max sum_r |psi_r||l_r| / |i w - lambda_r| / max |H|``
    (the sum of the terms' magnitudes over the magnitude of the sum, Higham 2002, sec. 4.2);
    large above the last mode, where the terms cancel to ``-M^-1 / w^2``. ``H``: the model's
    full receptance on ``freq`` if already computed. Shape (n_freq,)."""
    w = 2 * np.pi * np.asarray(freq, dtype=float)
    m = model.modes()
    D = 1.0 / np.abs(1j * w[:, None] - m.eigenvalues[None, :])
    terms = (np.abs(m.right)[None] * D[:, None, :]) @ np.abs(m.left)
    if m.n_rigid:
        terms = terms + (np.abs(m.rigid) @ np.abs(m.rigid).T)[None] / w[:, None, None] ** 2
    H = model.frf(freq).data if H is None else H
    return terms.max(axis=(1, 2)) / np.abs(H).max(axis=(1, 2))


def synthesis_tol(model, freq, H=None):
    """Per-line bound on ``|H_modal - H_direct|`` (relative): both syntheses are backward stable,
    so each errs by at most ``roundoff_tol(kappa)``; the modal one also by the cancellation of
    its sum. ``H``: the full direct receptance if already computed. Shape (n_freq,)."""
    kappa = frf_condition(model, freq) + modal_sum_condition(model, freq, H)
    return roundoff_tol(kappa, model.n_dof)


def eig_condition(model):
    """Relative condition numbers of the undamped-frequency / pole magnitude of each mode of
    :attr:`~fbslab.models.Modes.natural_frequencies_hz` (rigid-body modes: 1), for normwise
    relative perturbations of M, C, K: the quadratic eigenvalue condition number
    ``(|l|^2 ||M|| + |l| ||C|| + ||K||) ||x|| ||y|| / (|l| |y^* (2 l M + C) x|)`` (Tisseur, Linear
    Algebra Appl. 309 (2000) 339, Thm 5) bounded with ``|y^*(2 l M + C) x| >= |l| lambda_min(M)``
    (light damping, ``y ~ conj(x)``). Shape (n_modes,)."""
    m = model.modes()
    w = 2 * np.pi * m.natural_frequencies_hz
    nK, nC, nM = (np.linalg.norm(X, 2) for X in (model.K, model.C, model.M))
    mmin = np.linalg.eigvalsh(model.M)[0]
    with np.errstate(divide="ignore"):
        k = (w**2 * nM + w * nC + nK) / (w**2 * mmin)
    return np.where(w > 0, k, 1.0)


def coupling_tol(assembled, subsystems, freq, cond_interface, H_assembled=None):
    """Per-line bound on ``|Y_coupled - Y_assembled|`` (relative to each line's largest
    coupled value) for LM-FBS of exact subsystem FRFs against the direct solve of the
    assembled model. The reference errs by ``eps kappa_assembled``; the coupling step by
    ``eps cond_interface`` in units of the largest uncoupled receptance ``|Y|`` (the norm of the
    projector ``I - Y B^T (B Y B^T)^-1 B``), and it carries the subsystem FRFs' own round-off
    ``eps kappa_s |Y|`` with the same amplification; ``|Y| / |Y_C|`` turns both into relative
    errors of the coupled value (large where a free subsystem's rigid-body receptance cancels
    in the coupling). ``H_assembled``: the assembled model's full receptance if already
    computed. Shape (n_freq,)."""
    k_asm = frf_condition(assembled, freq)
    k_sub = np.max([frf_condition(m, freq) for m in subsystems], axis=0)
    y_max = np.max([np.abs(m.frf(freq).data).max(axis=(1, 2)) for m in subsystems], axis=0)
    Hc = assembled.frf(freq).data if H_assembled is None else H_assembled
    yc_max = np.abs(Hc).max(axis=(1, 2))
    amplification = (1.0 + k_sub) * np.asarray(cond_interface) * y_max / yc_max
    return roundoff_tol(k_asm + amplification, assembled.n_dof)


# ----------------------------------------------------------------------------- the CLI
def run_cli(argv, capsys):
    """Run ``fbslab`` (:func:`fbslab.cli.main`) in-process on ``argv`` (any items, passed as
    ``str``); returns ``(exit code, stdout, stderr)``."""
    from fbslab.cli import main

    code = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def cli_ok(argv, capsys):
    """Run ``fbslab`` on ``argv``, assert exit code 0 (showing stderr otherwise); stdout."""
    code, out, err = run_cli(argv, capsys)
    assert code == 0, err
    return out


def cli_fail(argv, capsys):
    """Run ``fbslab`` on ``argv``, assert the failure contract of DESIGN.md (exit code 2 and
    exactly one stderr line starting ``error:``); that line."""
    code, _, err = run_cli(argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error:"), (code, lines)
    return lines[0]
