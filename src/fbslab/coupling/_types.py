"""Public data types of the coupling: joint impedance matrices, diagnostics, the interface type."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._util import label_tuple as _labels
from ..errors import ValidationError
from ..models.assembly import Joint

#: Default condition number above which an :class:`IllConditionedWarning` is raised.
COND_THRESHOLD = 1e10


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
