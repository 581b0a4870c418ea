"""Virtual point transformation: weighted reduction, consistency indicators, mass decoupling.

References
----------
[dK08] D. de Klerk, D. J. Rixen, S. N. Voormeeren, "General framework for dynamic substructuring:
       history, review and classification of techniques", AIAA J. 46(5), 2008, 1169-1181
       (the equivalent multi-point connection: interface displacement modes, eq. 8).
[vdS13] M. V. van der Seijs, D. D. van den Bosch, D. J. Rixen, D. de Klerk, "An improved
       methodology for the virtual point transformation of measured frequency response
       functions in dynamic substructuring", COMPDYN 2013, Kos (eqs. 4-12: u = R q + mu,
       T = (R^T W R)^-1 R^T W, Y_qm = T_u Y T_f^T; the filtered responses and forces and the
       sensor and impact consistency, section 3.3).

Reduction
---------
Channels ``u = R_u q + mu`` (n_ch x 3 IDMs, residual ``mu``); the weighted least-squares
estimate is ``q = T_u u``, ``T_u = (R_u^T W_u R_u)^-1 R_u^T W_u`` [vdS13, eq. 6]. Impacts
``f`` load the virtual point with ``m = R_f^T f``; the impacts equivalent to virtual loads are
``f = T_f^T m`` with ``T_f = (R_f^T W_f R_f)^-1 R_f^T W_f`` [vdS13, eq. 9], so that
``Y_qm = T_u Y_uf T_f^T`` [vdS13, eq. 10]. ``T_u R_u = I`` and ``T_f R_f = I``: FRFs of a rigid
hub are reproduced exactly.

Consistency
-----------
The filtered channels ``u~ = R_u T_u u = F_u u`` and filtered impacts ``F_f = R_f T_f`` are what
the rigid virtual point can explain [vdS13, sec. 3.3]. Two indicators per line (and over the
band), for the sensors (``Y`` vs ``F_u Y``) and the impacts (``Y`` vs ``Y F_f^T``):

* ``rho = ||u~ + u|| / (||u~|| + ||u||)`` -- van der Seijs' consistency (1: consistent); it is
  quadratic in a small residual, ``rho ~ 1 - eps^2 / 8``;
* ``eps = ||u - u~|| / ||u||`` -- the normalised residual, linear in the inconsistency: the
  indicator the threshold below applies to.

Norms are Frobenius norms over channels and columns (overall) or over columns (per channel).
With W = I, ``F_u`` is an orthogonal projector: ``eps <= 1``. Additive noise of relative level
``sigma`` on ``m`` channels leaves a residual ``eps ~ sigma sqrt((m - 3) / m)`` (the part of the
noise outside the 3-D range of ``R_u``): a band residual above
``3 sigma sqrt((m - 3) / m)`` (and above a round-off floor) flags an inconsistent layout
(:func:`consistency_threshold`).

Sensor-mass decoupling
----------------------
The sensors (masses ``m_s`` at ``r_s``, rigidly mounted) add ``M_s = sum_s m_s P_s^T P_s`` to
the hub's virtual DOFs, ``P_s = [[1, 0, -r_y], [0, 1, r_x]]`` (for a symmetric ring of
sensors this is ``diag(m, m, m r^2)`` summed). The loaded hub's dynamic stiffness is
``Z' = Z - omega^2 M_s``; condensed on the virtual DOFs (any DOF set holding the added mass),
``Y'^-1 = Y^-1 - omega^2 M_s``, hence ``Y = (Y'^-1 + omega^2 M_s)^-1``: decoupling the mass is
LM-FBS decoupling of a known rigid mass (de Klerk et al. 2008, section on decoupling; the
Woodbury identity). For every measured DOF pair ``(o, i)`` (not only the hub block)::

    Y_oi = Y'_oi - Y'_oh D (I + Y'_hh D)^-1 Y'_hi,   D = omega^2 M_s,

which needs no inverse of ``Y'`` or of ``M_s`` and equals the hub-block formula for o, i in h.

Sensor mounts
-------------
A sensor on a flexible mount (mass ``m_s`` on a spring-damper of resonance ``f_s`` to its hub
point, damping ratio ``zeta``) reads ``T_s(omega)`` times the hub point's motion, ``T_s`` the
base-excitation transmissibility (:func:`mount_transmissibility`), and loads the hub with the
dynamic mass ``m_s T_s(omega)``. With the nominal mounts known, each channel is divided by its
sensor's ``T_s`` before the reduction (the corrected channels read the loaded hub, as rigid
sensors would), and the decoupled mass is ``M_s(omega) = sum_s m_s T_s P_s^T P_s``
(:func:`mount_mass_matrix`) instead of ``M_s``. Mounts at exactly their nominal resonance are
then removed exactly (to round-off, tests/test_vpt.py); the scatter of the real mounts around
it is a stated uncertainty (:func:`fbslab.vpt.budget.geometric_spread`).

Noise of the reconstructed FRFs
-------------------------------
The reduction is linear: with independent circular noise ``n_ck`` of variance ``V_ck`` on the
raw entries (channel ``c``, impact ``k``), ``dY_vp = T_u N T_f^T`` has, per line,
``Var dY_vp,oi = sum_ck T_u,oc^2 V_ck T_f,ik^2`` (the variance of a linear combination of
independent variables, GUM (JCGM 100:2008) eq. 10, exact for a linear map). The mass
decoupling ``Y = (Y'^-1 + D)^-1`` is linearised: ``dY = (I - Y D) dY' (I - D Y)`` (from
``dY = Y Y'^-1 dY' Y'^-1 Y`` and ``Y Y'^-1 = I - Y D``), so the reconstructed entries carry
``sum_ck |(L T_u)_oc|^2 V_ck |(T_f^T R)_ki|^2`` with ``L = I - Y D``, ``R = I - D Y``
(:func:`propagate_variance`). These variances are what the virtual-point FRFs really carry: the
redundant channels and impacts average the noise, by a factor that differs from entry to entry
(0.06-0.24 of ``level^2 RMS^2`` of the reconstructed entry on the default bench). Two
reconstructed entries share noise only when they share raw channels and impacts (the same hub
on both sides: ``x`` and ``theta`` of one hub, say).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import IllConditionedWarning, ValidationError
from .geometry import VIRTUAL_DOFS

__all__ = [
    "Reduction",
    "reduction",
    "Consistency",
    "consistency",
    "consistency_threshold",
    "CHI_THRESHOLD",
    "decouple_mass",
    "sensor_mass_matrix",
    "propagate_variance",
    "mount_transmissibility",
    "mount_mass_matrix",
]

EPS = float(np.finfo(float).eps)
#: Condition number of the scaled IDMs above which half the digits are lost: warn.
COND_WARN = 1.0 / np.sqrt(EPS)


@dataclass(frozen=True)
class Reduction:
    """A weighted reduction ``T = (R^T W R)^-1 R^T W`` and its diagnostics.

    Attributes
    ----------
    R : ndarray (n, 3)
        IDMs (sensors) or force modes (impacts), columns (x, y, theta).
    T : ndarray (3, n)
        The reduction matrix, ``T R = I``.
    F : ndarray (n, n)
        The filter ``R T`` (a projector).
    cond : float
        Condition number of ``R`` with its theta column scaled by the length ``length``.
    length : float
        m, the length scaling theta's column (RMS distance of the points to the axis).
    """

    R: np.ndarray
    T: np.ndarray
    F: np.ndarray
    cond: float
    length: float


def reduction(R: np.ndarray, weights: np.ndarray | None = None, *, what: str = "sensor",
              hub: str = "", length: float | None = None) -> Reduction:
    """Weighted least-squares reduction on the virtual DOFs, with an observability test.

    Parameters
    ----------
    R : ndarray, shape (n, 3)
        Rows ``[e_x, e_y, (r x e)_z]`` (:func:`~fbslab.vpt.geometry.channel_rows`).
    weights : ndarray, shape (n,), optional
        Positive weights (diagonal W), e.g. inverse noise variances; default all 1.
    what : str
        ``"sensor"`` or ``"impact"`` (messages).
    hub : str
        Hub name (messages).
    length : float, optional
        m, length that makes theta's column commensurate: the RMS distance of the points to the
        axis (:func:`~fbslab.vpt.geometry.rms_radius`); default 1 m. It must come from the
        positions, not from the moment arms, which are round-off for an all-radial layout.

    Raises
    ------
    ValidationError
        ``R`` is numerically rank deficient: some virtual DOF is not observed (sensors) or not
        excited (impacts); the message names it. Threshold: a singular value of the scaled
        ``R`` below ``max(n, 3) * eps * s_max`` (the numerical-rank criterion of Golub & Van
        Loan, *Matrix Computations*, 4th ed., section 5.4.1): ``R``'s entries are exact to
        round-off, so anything above that is a genuine, if weak, observation.

    Warns
    -----
    IllConditionedWarning
        when the scaled condition number exceeds ``1/sqrt(eps)`` (half the digits lost).
    """
    R = np.asarray(R, dtype=float)
    if R.ndim != 2 or R.shape[1] != 3:
        raise ValidationError(f"hub {hub}: {what} IDMs must be (n, 3), got {R.shape}")
    n = R.shape[0]
    where = f"hub {hub}: " if hub else ""
    if n < 3:
        raise ValidationError(f"{where}{n} {what} channel(s) cannot determine the 3 virtual DOFs "
                              f"{', '.join(VIRTUAL_DOFS)}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValidationError(f"{where}{what} weights must be {n} positive numbers")
    length = 1.0 if length is None else float(length)
    if not (np.isfinite(length) and length > 0):
        raise ValidationError(f"{where}{what} length scale {length!r} m must be > 0")
    S = np.diag([1.0, 1.0, 1.0 / length])
    Rs = R @ S
    _, s, vt = np.linalg.svd(Rs * np.sqrt(w)[:, None], full_matrices=False)
    tol = max(n, 3) * EPS * s[0]
    bad = s <= tol
    if np.any(bad):
        null = vt[bad]  # rows span the unobservable subspace (scaled coordinates)
        names = sorted({VIRTUAL_DOFS[int(np.argmax(np.abs(v)))] for v in null},
                       key=VIRTUAL_DOFS.index)
        verb = "observe" if what == "sensor" else "excite"
        raise ValidationError(
            f"{where}the {what} layout cannot {verb} virtual DOF {' and '.join(names)} "
            f"(rank {int(np.sum(~bad))} of 3; singular values {np.array2string(s, precision=3)} "
            f"of the scaled IDMs, threshold {tol:.1e})")
    cond = float(s[0] / s[-1])
    if cond > COND_WARN:
        warnings.warn(f"{where}{what} layout: IDM condition number {cond:.2e} > {COND_WARN:.1e}, "
                      "the virtual DOFs carry amplified noise", IllConditionedWarning, stacklevel=2)
    RtW = R.T * w[None, :]
    T = np.linalg.solve(RtW @ R, RtW)
    return Reduction(R, T, R @ T, cond, float(length))


@dataclass(frozen=True)
class Consistency:
    """Sensor or impact consistency of one hub.

    Attributes
    ----------
    kind : {"sensor", "impact"}
    freq : ndarray (n_freq,)
        Hz.
    labels : tuple of str
        Channel (sensor consistency) or impact (impact consistency) labels.
    rho, eps : ndarray (n_freq,)
        Overall indicators per line (module docstring).
    rho_specific, eps_specific : ndarray (n_freq, n)
        Per channel (impact) and line.
    rho_band, eps_band : float
        Over every line of the band.
    eps_band_specific : ndarray (n,)
    chi, chi_band : ndarray (n_freq,), float or None
        Residual power over its noise expectation (when the noise variance is known), per
        line and over the band: 1 for a consistent layout.
    """

    kind: str
    freq: np.ndarray
    labels: tuple[str, ...]
    rho: np.ndarray
    eps: np.ndarray
    rho_specific: np.ndarray
    eps_specific: np.ndarray
    rho_band: float
    eps_band: float
    eps_band_specific: np.ndarray
    chi: np.ndarray | None = None
    chi_band: float | None = None

    def summary(self) -> dict:
        out = {"kind": self.kind, "rho_band": self.rho_band, "eps_band": self.eps_band,
               "eps_min_line": float(self.eps.min()), "eps_max_line": float(self.eps.max()),
               "rho_min_line": float(self.rho.min()),
               "eps_band_specific": dict(zip(self.labels, self.eps_band_specific.tolist()))}
        if self.chi is not None:
            out["chi_band"] = self.chi_band
            out["chi_max_line"] = float(self.chi.max())
        return out

    def consistent(self, threshold: float) -> bool:
        """``chi_band <= CHI_THRESHOLD`` when the noise is known, else ``eps_band <= threshold``
        (:func:`consistency_threshold`)."""
        if self.chi_band is not None:
            return bool(self.chi_band <= CHI_THRESHOLD)
        return bool(self.eps_band <= threshold)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    tiny = np.finfo(float).tiny
    return num / np.maximum(den, tiny)


def consistency(Y: np.ndarray, F: np.ndarray, freq: np.ndarray, labels: Sequence[str], *,
                kind: str = "sensor", variance: np.ndarray | None = None) -> Consistency:
    """Consistency of measured FRFs with a rigid virtual point.

    Parameters
    ----------
    Y : ndarray
        ``kind="sensor"``: (n_freq, n_ch, n_col) channel rows of the measured FRFs (any
        columns); ``kind="impact"``: (n_freq, n_row, n_imp) impact columns (any rows).
    F : ndarray (n, n)
        Filter ``R T`` of the sensors or of the impacts (W = I: a symmetric projector).
    freq : ndarray (n_freq,)
    labels : sequence of str
        The n channels or impacts.
    variance : ndarray like Y, optional
        Noise variance of each entry of ``Y``. Then ``chi`` = residual power / its noise
        expectation ``sum_col sum_c var_c,col (I - F)_cc`` (``E n^H P n = tr(P Sigma)`` for a
        projector ``P = I - F`` and independent noise), per line and over the band.
    """
    if kind == "sensor":
        Yt = np.einsum("ij,fjk->fik", F, Y)
        ax = 2  # per channel: norm over columns
    elif kind == "impact":
        Yt = np.einsum("fij,kj->fik", Y, F)
        ax = 1
    else:
        raise ValidationError(f"consistency: kind {kind!r} (sensor or impact)")
    a2 = np.abs(Y) ** 2
    t2 = np.abs(Yt) ** 2
    s2 = np.abs(Yt + Y) ** 2
    d2 = np.abs(Y - Yt) ** 2
    nu, nt, ns, nd = (np.sqrt(x.sum(axis=(1, 2))) for x in (a2, t2, s2, d2))
    rho = _ratio(ns, nt + nu)
    eps = _ratio(nd, nu)
    spec = [np.sqrt(x.sum(axis=ax)) for x in (a2, t2, s2, d2)]  # (n_freq, n)
    rho_s = _ratio(spec[2], spec[1] + spec[0])
    eps_s = _ratio(spec[3], spec[0])
    band = [np.sqrt(x.sum()) for x in (a2, t2, s2, d2)]
    rho_b = float(band[2] / max(band[1] + band[0], np.finfo(float).tiny))
    eps_b = float(band[3] / max(band[0], np.finfo(float).tiny))
    other = (0, 1) if kind == "impact" else (0, 2)
    eps_bs = np.sqrt(d2.sum(axis=other)) / np.maximum(np.sqrt(a2.sum(axis=other)),
                                                      np.finfo(float).tiny)
    chi = chi_b = None
    if variance is not None:
        p = 1.0 - np.real(np.diag(F))  # (I - F)_cc
        if kind == "sensor":
            expected = np.einsum("fck,c->f", variance, p)
        else:
            expected = np.einsum("frk,k->f", variance, p)
        tiny = np.finfo(float).tiny
        chi = d2.sum(axis=(1, 2)) / np.maximum(expected, tiny)
        chi_b = float(d2.sum() / max(expected.sum(), tiny))
    return Consistency(kind, np.asarray(freq, float), tuple(labels), rho, eps, rho_s, eps_s,
                       rho_b, eps_b, eps_bs, chi, chi_b)


#: Band residual power over its noise expectation above which a layout is inconsistent: the
#: statistic is a sum of ~n_lines * n_columns * (n - 3) noise terms (thousands), whose relative
#: scatter is ~1/sqrt(that) < 0.05; 1.5 is ten of those and a 22 % excess residual amplitude.
CHI_THRESHOLD = 1.5


def consistency_threshold(noise_level: float, n: int, cond: float = 1.0) -> float:
    """Band residual ``eps`` above which a layout is flagged inconsistent.

    ``3 sigma sqrt((n - 3) / n)`` (three times the noise residual outside the range of the
    3 IDMs, module docstring), floored at the round-off level ``1e3 n eps cond`` so that it is
    meaningful noise-free too. With a known noise variance the sharper test is
    ``chi_band <= CHI_THRESHOLD`` (:meth:`Consistency.consistent`).
    """
    floor = 1e3 * n * EPS * max(cond, 1.0)
    return max(3.0 * float(noise_level) * np.sqrt(max(n - 3, 0) / n), floor)


def sensor_mass_matrix(positions: np.ndarray, masses: np.ndarray) -> np.ndarray:
    """``M_s = sum_s m_s P_s^T P_s`` (3, 3) on (x, y, theta): kg, kg m, kg m^2 (module
    docstring)."""
    pos = np.atleast_2d(np.asarray(positions, float))
    m = np.asarray(masses, float)
    rx, ry = pos[:, 0], pos[:, 1]
    return np.array([
        [m.sum(), 0.0, -(m * ry).sum()],
        [0.0, m.sum(), (m * rx).sum()],
        [-(m * ry).sum(), (m * rx).sum(), (m * (rx**2 + ry**2)).sum()],
    ])


def mount_transmissibility(omega: np.ndarray, f_mount: np.ndarray,
                           damping: float) -> np.ndarray:
    """Transmissibility of sensor mounts: what each sensor reads per unit hub-point motion.

    A sensor of mass ``m`` on an isotropic in-plane spring-damper ``k = m omega_n^2``,
    ``c = 2 zeta sqrt(k m)`` to its hub point (the bench model,
    :func:`fbslab.vpt.bench.bench_model`) is a base-excited single-DOF system: its motion is
    ``s = T(omega) u_point`` with ::

        T = (k + i omega c) / (k - omega^2 m + i omega c)
          = (1 + 2 i zeta r) / (1 - r^2 + 2 i zeta r),   r = omega / omega_n

    (S. S. Rao, *Mechanical Vibrations*, 5th ed., 2011, sec. 3.6.2, base excitation:
    displacement transmissibility; D. J. Inman, *Engineering Vibration*, 4th ed., sec. 2.4).
    The spring's force on the hub is ``(k + i omega c)(s - u) = omega^2 m T u``: the hub sees
    the dynamic mass ``m T(omega)`` (:func:`mount_mass_matrix`), ``m`` for a rigid mount.

    Parameters
    ----------
    omega : ndarray (n_freq,)
        rad/s.
    f_mount : ndarray (n_sensors,)
        Mounted resonance ``omega_n / (2 pi)`` of each sensor, Hz (> 0).
    damping : float
        Damping ratio ``zeta`` of the mounts.

    Returns
    -------
    ndarray (n_freq, n_sensors), complex.
    """
    w = np.asarray(omega, float)[:, None]
    wn = 2 * np.pi * np.asarray(f_mount, float)[None, :]
    num = wn**2 + 2j * damping * wn * w
    return num / (num - w**2)


def mount_mass_matrix(positions: np.ndarray, masses: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Dynamic mass of flexibly mounted sensors on the hub's (x, y, theta), per line:
    ``M_s(omega) = sum_s m_s T_s(omega) P_s^T P_s`` (n_freq, 3, 3), complex
    (:func:`mount_transmissibility`; ``T = 1``: :func:`sensor_mass_matrix`)."""
    from .geometry import hub_point_matrix

    P = hub_point_matrix(np.asarray(positions, float))
    return np.einsum("fs,s,sai,saj->fij", np.asarray(T), np.asarray(masses, float), P, P)


def _line_mass(M: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """``D = omega^2 M`` per line, for a constant (n_h, n_h) or per-line (n_freq, n_h, n_h) M."""
    M = np.asarray(M)
    w2 = (np.asarray(omega, float) ** 2)[:, None, None]
    return w2 * (M if M.ndim == 3 else M[None])


def decouple_mass(Y: np.ndarray, omega: np.ndarray, hub_rows: np.ndarray, hub_cols: np.ndarray,
                  M: np.ndarray) -> np.ndarray:
    """Remove a rigid mass ``M`` on hub DOFs from measured receptances (module docstring).

    Parameters
    ----------
    Y : ndarray (n_freq, n_out, n_in)
        Receptances of the loaded structure; the hub DOFs must be among both outputs and
        inputs.
    omega : ndarray (n_freq,)
        rad/s.
    hub_rows, hub_cols : int arrays (n_h,)
        Positions of the hub DOFs among the outputs and the inputs (same DOF order).
    M : ndarray (n_h, n_h), or (n_freq, n_h, n_h) complex
        Added mass matrix on those DOFs (per line: the dynamic mass of flexible mounts,
        :func:`mount_mass_matrix`).

    Returns
    -------
    ndarray like Y: ``Y - Y[:, :, h] D (I + Y[:, h, h] D)^-1 Y[:, h, :]``, ``D = omega^2 M``.
    """
    D = _line_mass(M, omega)
    Yoh = Y[:, :, hub_cols]
    Yhh = Y[:, hub_rows][:, :, hub_cols]
    Yhi = Y[:, hub_rows, :]
    A = np.eye(D.shape[-1])[None] + Yhh @ D
    return Y - Yoh @ D @ np.linalg.solve(A, Yhi)


def propagate_variance(Tu: np.ndarray, Tf: np.ndarray, var: np.ndarray,
                       Y: np.ndarray | None = None, omega: np.ndarray | None = None,
                       hub_rows: np.ndarray | None = None, hub_cols: np.ndarray | None = None,
                       M: np.ndarray | None = None) -> np.ndarray:
    """Noise variance of the reconstructed FRFs ``T_u H T_f^T`` (module docstring).

    Parameters
    ----------
    Tu : ndarray (n_out, n_rows)
        Row map (sensor reductions, identity on direct outputs).
    Tf : ndarray (n_in, n_cols)
        Column map (impact reductions, identity on direct inputs).
    var : ndarray (n_freq, n_rows, n_cols)
        Variance ``E|n|^2`` of the independent noise of each raw entry.
    Y, omega, hub_rows, hub_cols, M : optional
        The mass-decoupled FRFs (n_freq, n_out, n_in), rad/s, the hub DOFs' positions among
        the outputs and inputs and the decoupled mass (n_h, n_h) or (n_freq, n_h, n_h), as for
        :func:`decouple_mass`: the decoupling is then propagated to first order.

    Returns
    -------
    ndarray (n_freq, n_out, n_in): ``E|dY_oi|^2`` per line and entry.
    """
    Tu, Tf = np.asarray(Tu, float), np.asarray(Tf, float)
    var = np.asarray(var, float)
    if M is None:
        return (Tu**2)[None] @ var @ (Tf**2).T[None]
    assert Y is not None and omega is not None and hub_rows is not None and hub_cols is not None
    nf, n_o, n_i = Y.shape
    D = _line_mass(M, omega)
    L = np.broadcast_to(np.eye(n_o, dtype=complex), (nf, n_o, n_o)).copy()
    L[:, :, hub_rows] -= Y[:, :, hub_cols] @ D          # I - Y D (rows)
    R = np.broadcast_to(np.eye(n_i, dtype=complex), (nf, n_i, n_i)).copy()
    R[:, hub_cols, :] -= D @ Y[:, hub_rows, :]          # I - D Y (columns)
    A = np.abs(L @ Tu[None]) ** 2                        # (nf, n_out, n_rows)
    B = np.abs(Tf.T[None] @ R) ** 2                      # (nf, n_cols, n_in)
    return A @ var @ B
