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

Package layout (by job; the names above are imported from here)
-----------------------------------------------------------------
``_types`` (JointMatrix, CouplingInfo), ``_operators`` (signed Boolean operators by index
arithmetic), ``_solver`` (the batched interface solver with its conditioning screen, and the
assembly of the output in chunks; its kernels :func:`couple_interface`, :func:`line_cond`,
:func:`singular_limit`, :func:`inv_lines`, :func:`pinv_lines` and :func:`solve_lines` are the
interface solves of :mod:`fbslab.joint` too), ``_parsing`` (arguments, labels, interface rows, joint
receptances), ``_lmfbs`` (:func:`couple`, :func:`couple_to_file`), ``_decoupling``
(:func:`decouple`), ``_receptance`` (:func:`receptance_coupling`).
"""

from __future__ import annotations

from ._decoupling import decouple
from ._lmfbs import STREAM_CHUNK_BYTES, couple, couple_to_file
from ._receptance import receptance_coupling
from ._solver import (
    _Solution,  # noqa: F401  (tests patch it)
    couple_interface,
    inv_lines,
    line_cond,
    pinv_lines,
    singular_limit,
    solve_lines,
)
from ._types import COND_THRESHOLD, CouplingInfo, Interface, JointMatrix

__all__ = [
    "couple",
    "couple_to_file",
    "decouple",
    "receptance_coupling",
    "JointMatrix",
    "CouplingInfo",
    "COND_THRESHOLD",
    "STREAM_CHUNK_BYTES",
    "Interface",
    # batched kernels of the interface solves, shared with fbslab.joint
    "couple_interface",
    "line_cond",
    "singular_limit",
    "inv_lines",
    "pinv_lines",
    "solve_lines",
]

# The package is split by job (types, operators, solver, parsing, the three algorithms); the
# public objects are documented and pickled as fbslab.coupling.<name>.
for _obj in (couple, couple_to_file, decouple, receptance_coupling, JointMatrix, CouplingInfo,
             couple_interface, line_cond, singular_limit, inv_lines, pinv_lines, solve_lines):
    _obj.__module__ = __name__
del _obj
