"""Labelled lumped M, C, K models: elements, eigen-analysis and exact FRF synthesis.

Equation of motion (the paper's eq. 19): ``M q'' + C q' + K q = f``. The receptance is
``H(omega) = (K + i omega C - omega^2 M)^-1`` (eq. 17). Two exact syntheses are offered:

* ``method="direct"``: batched ``numpy.linalg.solve`` of the dynamic stiffness for the
  requested input columns only, chunked over lines to bound memory;
* ``method="modal"``: state-space modal superposition (exact for non-proportional damping),
  ``H = sum_r psi_r l_r / (i omega - lambda_r)`` with right eigenvectors ``psi`` and the rows
  ``l`` of the inverse eigenvector matrix, plus the rigid-body term ``-Phi_rb Phi_rb^T / omega^2``;
  the eigenproblem is solved in mass-normalised, frequency-scaled state coordinates
  (:meth:`LumpedModel.modes`), whose eigenvector basis is well conditioned.

Near 0 Hz a model with a rigid-body mode has a nearly singular ``K - omega^2 M`` (condition
number ~ ``||K|| / (omega^2 m)``): there the direct solve is the less accurate of the two (1e-10
at 1 Hz on the reducer, against 1e-13 for the modal sum, whose rigid-body term is exact).
Models are immutable (read-only matrices), so the cached modes never go stale.

Rigid-body modes (``K phi = C phi = 0``) make the state matrix defective (a Jordan block at
``lambda = 0``); they are split off exactly by projecting onto the mass-orthogonal complement
of the rigid-body shapes before the eigen-analysis.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from .._util import CHUNK_BYTES, chunk_lines, pole_damping, pole_frequency_hz
from .._util import label_tuple as _labels
from .._util import validate_freq as _validate_freq
from ..errors import LabelError, ValidationError
from ..frf import FRF, QUANTITIES

# chunk_lines, CHUNK_BYTES and the pole conversions live in fbslab._util; re-exported here.
__all__ = ["LumpedModel", "Modes", "chunk_lines", "pole_frequency_hz", "pole_damping",
           "CHUNK_BYTES"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    """``arr`` flagged read-only (it owns its data: a private copy)."""
    arr.setflags(write=False)
    return arr


def _square(name: str, a: Any, n: int) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.shape != (n, n):
        raise ValidationError(f"{name}: shape {arr.shape}, expected ({n}, {n})")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(f"{name}: holds NaN or inf")
    scale = max(float(np.abs(arr).max()), 1e-300)
    if np.abs(arr - arr.T).max() > 1e-10 * scale:
        raise ValidationError(f"{name}: not symmetric")
    return 0.5 * (arr + arr.T)


@dataclass(frozen=True)
class Modes:
    """Complex modes of a lumped model (state-space form, exact for any viscous damping).

    Attributes
    ----------
    eigenvalues : ndarray, shape (n_s,)
        Poles ``lambda_r`` in rad/s of the elastic part (conjugate pairs, and real poles of
        overdamped modes), sorted by ``|lambda|``.
    right : ndarray, shape (n_dof, n_s)
        Displacement part of the right eigenvectors ``psi_r``.
    left : ndarray, shape (n_s, n_dof)
        Rows ``l_r`` such that ``H = sum_r psi_r l_r / (i omega - lambda_r)`` (elastic part).
    rigid : ndarray, shape (n_dof, n_rb)
        Mass-normalised rigid-body shapes (``K phi = C phi = 0``).
    labels : tuple of str
    """

    eigenvalues: np.ndarray
    right: np.ndarray
    left: np.ndarray
    rigid: np.ndarray
    labels: tuple[str, ...]
    _under: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]

    @property
    def n_rigid(self) -> int:
        return self.rigid.shape[1]

    def _oscillatory(self) -> np.ndarray:
        lam = self.eigenvalues
        return np.flatnonzero(lam.imag > 1e-9 * np.maximum(np.abs(lam), 1.0))

    @property
    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies ``|lambda_r| / 2 pi`` in Hz of the oscillatory modes,
        preceded by one 0 for each rigid-body mode, ascending."""
        lam = self.eigenvalues[self._oscillatory()]
        return np.concatenate([np.zeros(self.n_rigid), pole_frequency_hz(lam)])

    @property
    def damping_ratios(self) -> np.ndarray:
        """Damping ratios ``-Re(lambda)/|lambda|`` matching :attr:`natural_frequencies_hz`."""
        lam = self.eigenvalues[self._oscillatory()]
        return np.concatenate([np.zeros(self.n_rigid), pole_damping(lam)])

    @property
    def damped_frequencies_hz(self) -> np.ndarray:
        lam = self.eigenvalues[self._oscillatory()]
        return np.concatenate([np.zeros(self.n_rigid), lam.imag / (2 * np.pi)])

    @property
    def shapes(self) -> np.ndarray:
        """Complex displacement shapes of the oscillatory modes, shape (n_dof, n_modes)."""
        return self.right[:, self._oscillatory()]


class LumpedModel:
    """A lumped M, C, K model with labelled DOFs.

    A model is immutable: ``M``, ``K`` and ``C`` are private copies of the arguments, returned
    as read-only views (``model.K[0, 0] *= 2`` raises ``ValueError``), so the cached modes can
    never go stale. A changed model is a new one: :meth:`with_matrices`, :meth:`with_element`,
    :meth:`renamed`.

    Parameters
    ----------
    labels : sequence of str, length n
        DOF labels, unique, e.g. ``"A.x1"``, ``"A.theta22"``.
    M, K : array_like, shape (n, n)
        Symmetric mass (kg, kg m^2) and stiffness (N/m, N m/rad) matrices.
    C : array_like, shape (n, n), optional
        Symmetric viscous damping matrix (N s/m, N m s/rad); zero if omitted.
    name : str
    aliases : mapping of str to str, optional
        Extra labels that name an existing DOF (the second label of a rigid connection).
    info : mapping, optional
        Free-form, JSON-serialisable description (parameters, provenance).
    """

    def __init__(
        self,
        labels: Sequence[str],
        M: Any,
        K: Any,
        C: Any | None = None,
        *,
        name: str = "model",
        aliases: Mapping[str, str] | None = None,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        self.labels = _labels(labels, f"{name}: labels")
        n = len(self.labels)
        if n == 0:
            raise ValidationError(f"{name}: a model needs at least one DOF")
        self._M = _frozen(_square(f"{name}: M", M, n))
        self._K = _frozen(_square(f"{name}: K", K, n))
        self._C = _frozen(np.zeros((n, n)) if C is None else _square(f"{name}: C", C, n))
        self.name = name
        self.info = dict(info or {})
        self._index = {lab: k for k, lab in enumerate(self.labels)}
        self.aliases: dict[str, str] = {}
        for alias, target in (aliases or {}).items():
            if alias in self._index:
                raise LabelError(f"{name}: alias {alias!r} is already a DOF label")
            if target not in self._index:
                raise LabelError(f"{name}: alias {alias!r} points to unknown DOF {target!r}")
            self.aliases[alias] = target
        self._modes: Modes | None = None  # safe: the matrices are read-only

    # ----------------------------------------------------------------- basics
    @property
    def M(self) -> np.ndarray:
        """Mass matrix (kg, kg m^2), shape (n, n), read-only."""
        return self._M.view()

    @property
    def K(self) -> np.ndarray:
        """Stiffness matrix (N/m, N m/rad), shape (n, n), read-only."""
        return self._K.view()

    @property
    def C(self) -> np.ndarray:
        """Viscous damping matrix (N s/m, N m s/rad), shape (n, n), read-only."""
        return self._C.view()

    @property
    def n_dof(self) -> int:
        return len(self.labels)

    def __repr__(self) -> str:
        return f"LumpedModel({self.name!r}, {self.n_dof} DOF)"

    @property
    def all_labels(self) -> tuple[str, ...]:
        """DOF labels followed by the aliases."""
        return self.labels + tuple(self.aliases)

    def index(self, labels: Iterable[str] | str) -> np.ndarray:
        """DOF indices of labels (aliases resolved); :class:`LabelError` on an unknown label."""
        if isinstance(labels, str):
            labels = [labels]
        out = []
        for lab in labels:
            lab = self.aliases.get(lab, lab)
            if lab not in self._index:
                raise LabelError(f"{self.name}: unknown DOF label {lab!r}")
            out.append(self._index[lab])
        return np.asarray(out, dtype=int)

    def renamed(self, prefix: str | None = None, mapping: Mapping[str, str] | None = None,
                name: str | None = None) -> LumpedModel:
        """A copy with labels renamed by ``mapping`` or prefixed (``prefix + label``)."""
        def rn(lab: str) -> str:
            if mapping is not None and lab in mapping:
                return mapping[lab]
            return f"{prefix}{lab}" if prefix else lab

        return LumpedModel([rn(x) for x in self.labels], self.M, self.K, self.C,
                           name=name or self.name,
                           aliases={rn(a): rn(t) for a, t in self.aliases.items()}, info=self.info)

    def with_matrices(self, M: Any | None = None, K: Any | None = None, C: Any | None = None,
                      name: str | None = None) -> LumpedModel:
        """A new model with some matrices replaced (same labels, aliases and info); its modes
        are computed afresh.

        Parameters
        ----------
        M, K, C : array_like, shape (n, n), optional
            Replacements (units as in the constructor); the current matrix where omitted.
        name : str, optional
        """
        return LumpedModel(self.labels, self._M if M is None else M, self._K if K is None else K,
                           self._C if C is None else C, name=name or self.name,
                           aliases=self.aliases, info=self.info)

    def with_element(
        self,
        dofs: Sequence[str],
        K: Any | None = None,
        C: Any | None = None,
        M: Any | None = None,
    ) -> LumpedModel:
        """A copy with an element matrix added on ``dofs`` (e.g. a spring ``k [[1,-1],[-1,1]]``,
        or the mesh stiffness ``k_m v v^T``)."""
        idx = self.index(dofs)
        n = len(idx)
        mats = {"K": self._K.copy(), "C": self._C.copy(), "M": self._M.copy()}
        for key, e in (("K", K), ("C", C), ("M", M)):
            if e is None:
                continue
            e = _square(f"{self.name}: element {key} on {list(dofs)}", e, n)
            mats[key][np.ix_(idx, idx)] += e
        return LumpedModel(self.labels, mats["M"], mats["K"], mats["C"], name=self.name,
                           aliases=self.aliases, info=self.info)

    def dynamic_stiffness(self, omega: np.ndarray) -> np.ndarray:
        """``Z(omega) = K + i omega C - omega^2 M``, shape (n_freq, n, n)."""
        w = np.asarray(omega, dtype=float)[:, None, None]
        return self.K[None] + 1j * w * self.C[None] - w**2 * self.M[None]

    # ----------------------------------------------------------------- eigen-analysis
    def rigid_body_modes(self, rtol: float = 1e-9) -> np.ndarray:
        """Mass-normalised shapes spanning ``null(K) & null(C)``, shape (n, n_rb)."""
        stacked = np.vstack([self.K / max(np.abs(self.K).max(), 1e-300),
                             self.C / max(np.abs(self.C).max(), 1e-300)])
        _, s, vt = np.linalg.svd(stacked)
        s_full = np.zeros(self.n_dof)
        s_full[: s.size] = s
        null = vt[s_full <= rtol * max(s_full.max(), 1e-300)].T
        if null.shape[1] == 0:
            return null
        mr = null.T @ self.M @ null
        w, v = np.linalg.eigh(mr)
        if np.any(w <= 0):
            raise ValidationError(f"{self.name}: a rigid-body mode carries no mass")
        return null @ v / np.sqrt(w)

    def normal_modes(self) -> tuple[np.ndarray, np.ndarray]:
        """Undamped natural frequencies (Hz, ascending) and mass-normalised real shapes.

        Returns
        -------
        freq_hz : ndarray, shape (n,)
        phi : ndarray, shape (n, n), ``phi.T @ M @ phi = I``
        """
        w2, phi = sla.eigh(self.K, self.M)
        w2 = np.where(np.abs(w2) < 1e-9 * np.abs(w2).max(), 0.0, w2)
        return np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi), phi

    def modes(self) -> Modes:
        """Complex modes of the elastic part and the rigid-body shapes (cached: the model is
        immutable).

        The elastic part ``(M_e, C_e, K_e)`` (projected off the rigid-body shapes) is
        mass-normalised with the Cholesky factor ``M_e = L L^T`` and the state is scaled,
        ``z = [L^T q; L^T q' / s]`` with ``s`` the geometric mean of the extreme undamped
        frequencies (rad/s), so that both blocks of the state matrix
        ``[[0, s I], [-K~ / s, -C~]]`` (``K~ = L^-1 K_e L^-T``, likewise ``C~``) have the same
        scale. Its eigenvector basis is then well conditioned (about 20 against 1e6 for the
        unscaled ``[[0, I], [-M^-1 K, -M^-1 C]]`` on the reducer), which makes the modal
        synthesis accurate to a few ``eps`` times the FRF's own condition number (tested).
        The eigenvalues are those of the unscaled problem (a similarity).
        """
        if self._modes is not None:
            return self._modes
        n = self.n_dof
        phi_rb = self.rigid_body_modes()
        if phi_rb.shape[1]:
            # Basis of the mass-orthogonal complement of the rigid-body shapes.
            T = sla.null_space((self._M @ phi_rb).T)
        else:
            T = np.eye(n)
        Me, Ce, Ke = (T.T @ X @ T for X in (self._M, self._C, self._K))
        ne = T.shape[1]
        if ne:
            try:
                Lc = np.linalg.cholesky(0.5 * (Me + Me.T))
            except np.linalg.LinAlgError:
                raise ValidationError(
                    f"{self.name}: mass matrix not positive definite (a DOF without mass?), "
                    "no modal synthesis") from None

            def congruence(X: np.ndarray) -> np.ndarray:  # L^-1 X L^-T, symmetrised
                Y = sla.solve_triangular(Lc, sla.solve_triangular(Lc, X, lower=True).T,
                                         lower=True)
                return 0.5 * (Y + Y.T)

            Kt, Ct = congruence(Ke), congruence(Ce)
            w2 = np.abs(np.linalg.eigvalsh(Kt))
            w2_max = max(float(w2.max()), 1e-300)
            s = (max(float(w2.min()), 1e-12 * w2_max) * w2_max) ** 0.25
            S = np.block([[np.zeros((ne, ne)), s * np.eye(ne)], [-Kt / s, -Ct]])
            lam, V = sla.eig(S)
            order = np.lexsort((lam.imag, np.abs(lam)))
            lam, V = lam[order], V[:, order]
            psi = sla.solve_triangular(Lc.T, V[:ne], lower=False)  # back to q = L^-T (L^T q)
            psi = psi / np.linalg.norm(psi, axis=0)
            # V^-1 = G^-1 V^T A with A = [[C, M], [M, 0]] and G = V^T A V (complex symmetric,
            # diagonal but for repeated poles); A [0; M^-1 f] = [f; 0], hence the exact
            # left factor G^-1 psi^T, with no inverse of the eigenvector matrix (the symmetric
            # linearisation of the quadratic eigenproblem: Tisseur & Meerbergen, SIAM Rev. 43
            # (2001) 235-286).
            G = psi.T @ Ce @ psi + (psi.T @ Me @ psi) * (lam[:, None] + lam[None, :])
            right = T @ psi
            left = np.linalg.solve(G, psi.T) @ T.T
        else:
            lam = np.zeros(0, complex)
            right = np.zeros((n, 0), complex)
            left = np.zeros((0, n), complex)
        for arr in (lam, right, left, phi_rb):
            arr.setflags(write=False)
        self._modes = Modes(lam, right, left, phi_rb, self.labels)
        return self._modes

    # ----------------------------------------------------------------- FRF synthesis
    def frf(
        self,
        freq: Any,
        outputs: Sequence[str] | None = None,
        inputs: Sequence[str] | None = None,
        *,
        method: str = "direct",
        quantity: str = "receptance",
    ) -> FRF:
        """Exact FRFs of the requested block.

        Parameters
        ----------
        freq : array_like, shape (n_freq,)
            Lines in Hz.
        outputs, inputs : sequence of str, optional
            DOF labels (aliases allowed); all DOFs if omitted.
        method : {"direct", "modal"}
            Batched solve of the dynamic stiffness, or state-space modal superposition.
        quantity : {"receptance", "mobility", "accelerance"}

        Returns
        -------
        FRF, data shape (n_freq, n_out, n_in)
        """
        f = _validate_freq(freq)
        outs = tuple(self.labels if outputs is None else outputs)
        ins = tuple(self.labels if inputs is None else inputs)
        if quantity not in QUANTITIES:
            raise ValidationError(f"quantity: unknown {quantity!r}")
        o, i = self.index(outs), self.index(ins)
        if method == "direct":
            H = self._frf_direct(2 * np.pi * f, o, i)
        elif method == "modal":
            H = self._frf_modal(2 * np.pi * f, o, i)
        else:
            raise ValidationError(f"method: unknown {method!r} (direct or modal)")
        if QUANTITIES[quantity]:
            H = H * ((2j * np.pi * f) ** QUANTITIES[quantity])[:, None, None]
        # H is fresh: adopted without a copy (a full-size synthesis would need twice the memory)
        return FRF(f, H, outs, ins, quantity, {"source": "exact", "model": self.name,
                                                "method": method}, copy=False)

    def _check_zero_line(self, omega: np.ndarray) -> None:
        if omega[0] == 0.0 and self.rigid_body_modes().shape[1]:
            raise ValidationError(
                f"{self.name}: the receptance is infinite at 0 Hz (rigid-body mode); "
                "start the frequency axis above 0"
            )

    def _frf_direct(self, omega: np.ndarray, o: np.ndarray, i: np.ndarray) -> np.ndarray:
        self._check_zero_line(omega)
        n = self.n_dof
        H = np.empty((omega.size, o.size, i.size), complex)
        rhs = np.zeros((n, i.size), complex)
        rhs[i, np.arange(i.size)] = 1.0
        for sl in chunk_lines(omega.size, 16 * n * (n + i.size) * 2):
            Z = self.dynamic_stiffness(omega[sl])
            X = np.linalg.solve(Z, np.broadcast_to(rhs, (Z.shape[0], n, i.size)))
            H[sl] = X[:, o, :]
        return H

    def _frf_modal(self, omega: np.ndarray, o: np.ndarray, i: np.ndarray) -> np.ndarray:
        self._check_zero_line(omega)
        m = self.modes()
        R = m.right[o]  # (n_o, n_s)
        L = m.left[:, i]  # (n_s, n_i)
        n_s = m.eigenvalues.size
        H = np.empty((omega.size, o.size, i.size), complex)
        for sl in chunk_lines(omega.size, 16 * (n_s + o.size * n_s + o.size * i.size)):
            D = 1.0 / (1j * omega[sl, None] - m.eigenvalues[None, :])  # (chunk, n_s)
            H[sl] = (R[None] * D[:, None, :]) @ L
        if m.n_rigid:
            P = m.rigid[o] @ m.rigid[i].T
            H -= P[None] / (omega[:, None, None] ** 2)
        return H
