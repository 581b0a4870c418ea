"""The fitted modal model: poles, scaled mode shapes, residual terms, and FRF regeneration.

Receptance of the entry (j, k), fitted block (Ewins, *Modal Testing*, 2nd ed., eq. 2.84 and
section 4.4; Heylen, Lammens, Sas, *Modal Analysis Theory and Testing*, ch. 2.3):

    H_jk(omega) = sum_r [ R_jkr / (i omega - lambda_r) + conj(R_jkr) / (i omega - conj(lambda_r)) ]
                  - LR_jk / omega^2 + sum_k UR_jk,k (i omega)^k + (residual-pole terms)

The residual poles (:attr:`ModalModel.residual_poles`: stable poles that are not modes, e.g.
ghost poles of a coupled prediction or modes just outside the band, and fixed pseudo-poles
beyond the band edges) are simple-pole terms like the modes but are residual terms: they
serve the measured block only, like ``LR`` and ``UR``.

Mode-shape scaling: with complex shapes psi normalised to unit modal A (state-space
normalisation ``psi^T (2 lambda M + C) psi = 1``), ``R_jkr = psi_jr psi_kr``. A driving-point
residue gives ``psi_kr = sqrt(R_kkr)`` and the other entries of its column ``psi_jr = R_jkr /
psi_kr``; with several references the residue matrix of each mode is reduced to its best rank-1
form ``a b^T`` (SVD) and scaled so that reciprocity holds on the driving points. For
proportional damping ``psi_r = phi_r / sqrt(2 i omega_dr)`` with the classical mass-normalised
real shape ``phi_r`` (``phi^T M phi = 1``): :attr:`ModalModel.real_shapes` undoes that factor.
sdypy-EMA's ``Model.phi`` (``A / sqrt(A_driving_point)``) is psi, *not* phi: compare it with
``LumpedModel.normal_modes`` only after multiplying by ``sqrt(2 i omega_d)``.

Regeneration (:meth:`ModalModel.regenerate`) of an entry (a, b):

* measured entry: fitted residues and residual terms (the LSFD model itself);
* its reciprocal (b, a) measured: the same, by reciprocity ``H_ab = H_ba``;
* otherwise, from the scaled shapes ``psi_a psi_b``: *no residual terms*. Such an entry misses
  the rigid-body and below-band mass line (``-LR/omega^2``), the above-band stiffness line
  (``UR``) and the residual poles: it is accurate near the resonances of the band, and biased
  towards the band edges and outside the band by the out-of-band modes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import FitError, LabelError, ValidationError
from ..frf import FRF, QUANTITIES, _labels, _validate_freq
from ..models.lumped import pole_damping, pole_frequency_hz
from .lsfd import synthesise
from .picker import StabilisationResult

__all__ = ["ModalModel", "scale_shapes"]


def scale_shapes(
    residues: np.ndarray, outputs: Sequence[str], inputs: Sequence[str]
) -> tuple[tuple[str, ...], np.ndarray] | None:
    """Unit-modal-A complex shapes from the residues of a measured block.

    Parameters
    ----------
    residues : ndarray, shape (n_out, n_in, m)
    outputs, inputs : sequence of str

    Returns
    -------
    (dofs, shapes) with shapes of shape (n_dof, m): the outputs then the inputs that are not
    outputs; None when no driving point (a label both output and input) was measured.
    """
    outputs, inputs = tuple(outputs), tuple(inputs)
    dp = [(outputs.index(lab), k) for k, lab in enumerate(inputs) if lab in outputs]
    if not dp:
        return None
    extra = [k for k, lab in enumerate(inputs) if lab not in outputs]
    dofs = outputs + tuple(inputs[k] for k in extra)
    m = residues.shape[2]
    shapes = np.empty((len(dofs), m), complex)
    do = np.array([d[0] for d in dp])
    di = np.array([d[1] for d in dp])
    for r in range(m):  # one small SVD per mode
        A = residues[:, :, r]
        U, s, Vh = np.linalg.svd(A, full_matrices=False)
        a = U[:, 0] * np.sqrt(s[0])
        b = Vh[0, :] * np.sqrt(s[0])
        den = np.sum(np.abs(a[do]) ** 2)
        if den == 0 or s[0] == 0:
            shapes[:, r] = 0.0
            continue
        c = np.sqrt(np.sum(np.conj(a[do]) * b[di]) / den)
        if c == 0:  # driving-point residues vanish: the mode cannot be scaled
            shapes[:, r] = 0.0
            continue
        psi = np.concatenate([c * a, b[extra] / c])
        k = int(np.argmax(np.abs(psi)))
        if (psi[k] * np.exp(1j * np.pi / 4)).real < 0:  # sign convention: phi_k > 0 for
            psi = -psi                                   # proportional damping
        shapes[:, r] = psi
    return dofs, shapes


def _finite_or_none(x: float) -> float | None:
    """JSON value of a standard error: None (null) when it is NaN (not estimated/trusted)."""
    return float(x) if np.isfinite(x) else None


@dataclass(frozen=True, eq=False)
class ModalModel:
    """A modal model fitted to a block of FRFs.

    Attributes
    ----------
    poles : ndarray, shape (m,)
        Poles ``lambda_r`` in rad/s (Im > 0; the conjugates are implied), by ascending frequency.
    residues : ndarray, shape (n_out, n_in, m)
        Receptance residues ``R_jkr`` of the measured block.
    lower_residual : ndarray, shape (n_out, n_in)
        ``LR_jk``, receptance term ``-LR/omega^2``: rigid-body modes and modes below the band.
    upper_residual : ndarray, shape (n_out, n_in, n_upper)
        ``UR_jk,k``, receptance terms ``UR_k (i omega)^k``: the modes above the band
        (``[..., 0]`` is the classical constant stiffness line; see :mod:`fbslab.modal.lsfd`).
    outputs, inputs : tuple of str
        Labels of the measured block.
    band : (float, float)
        Fitted band in Hz.
    quantity : str
        Quantity of the fitted data (the residues are in receptance form whatever it was).
    dofs : tuple of str
        Labels of the rows of :attr:`shapes` (outputs, then inputs that are not outputs).
    shapes : ndarray, shape (n_dof, m), or None
        Complex shapes scaled to unit modal A (``R_jkr = psi_jr psi_kr``); None when the block
        holds no driving point.
    stabilisation : StabilisationResult or None
        The stabilisation analysis that picked the poles.
    info : FitInfo or dict
        Fit facts (orders, refinement, misfit, ...): a :class:`fbslab.modal.fit.FitInfo` from
        :func:`fbslab.modal.fit` (attributes; ``to_dict()`` for JSON), a dict otherwise.
    residual_poles : ndarray, shape (k,)
        Fixed pseudo-poles just outside the band (rad/s, Im > 0; see
        :func:`fbslab.modal.lsfd.pseudo_poles`): residual terms of the modes just outside the
        band, like ``lower_residual`` and ``upper_residual``; not modes.
    residual_residues : ndarray, shape (n_out, n_in, k)
        Their receptance residues (measured block).
    pole_covariance : ndarray, shape (m, 2, 2), or None
        Covariance of ``(Re lambda_r, Im lambda_r)`` in (rad/s)^2 from the output-error fit
        (:func:`fbslab.modal.uncertainty.pole_uncertainty`; NaN for a mode that cannot be
        trusted); None when not estimated (e.g. ``fit(..., refine=False)``). See
        :attr:`natural_frequencies_std_hz` and :attr:`damping_ratios_std`.
    """

    poles: np.ndarray
    residues: np.ndarray
    lower_residual: np.ndarray
    upper_residual: np.ndarray
    outputs: tuple[str, ...]
    inputs: tuple[str, ...]
    band: tuple[float, float]
    quantity: str = "receptance"
    dofs: tuple[str, ...] = ()
    shapes: np.ndarray | None = None
    stabilisation: StabilisationResult | None = field(default=None, repr=False)
    info: Any = field(default_factory=dict, repr=False)  # FitInfo (fit) or dict
    residual_poles: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    residual_residues: np.ndarray | None = None
    pole_covariance: np.ndarray | None = None

    def __post_init__(self) -> None:
        poles = np.asarray(self.poles, complex).ravel()
        rp = np.asarray(self.residual_poles, complex).ravel()
        R = np.asarray(self.residues, complex)
        LR = np.asarray(self.lower_residual, complex)
        UR = np.asarray(self.upper_residual, complex)
        outs = _labels(self.outputs, "outputs")
        ins = _labels(self.inputs, "inputs")
        m = poles.size
        if R.shape != (len(outs), len(ins), m):
            raise ValidationError(f"residues: shape {R.shape}, expected {(len(outs), len(ins), m)}")
        if UR.ndim == 2:
            UR = UR[:, :, None]
        if LR.shape != (len(outs), len(ins)):
            raise ValidationError(f"lower_residual: shape {LR.shape}, expected "
                                  f"{(len(outs), len(ins))}")
        if UR.ndim != 3 or UR.shape[:2] != (len(outs), len(ins)):
            raise ValidationError(f"upper_residual: shape {UR.shape}, expected "
                                  f"{(len(outs), len(ins))} + (n_upper,)")
        if np.any(poles.imag <= 0) or np.any(poles.real >= 0):
            raise ValidationError("poles: expected Re < 0 and Im > 0 (one of each conjugate pair)")
        if self.quantity not in QUANTITIES:
            raise ValidationError(f"quantity: unknown {self.quantity!r}")
        if np.any(rp.imag <= 0) or np.any(rp.real >= 0):
            raise ValidationError("residual_poles: expected Re < 0 and Im > 0")
        RR = (np.zeros((len(outs), len(ins), rp.size), complex) if self.residual_residues is None
              else np.asarray(self.residual_residues, complex))
        if RR.shape != (len(outs), len(ins), rp.size):
            raise ValidationError(f"residual_residues: shape {RR.shape}, expected "
                                  f"{(len(outs), len(ins), rp.size)}")
        shapes = None
        dofs: tuple[str, ...] = ()
        if self.shapes is not None:
            shapes = np.asarray(self.shapes, complex)
            dofs = _labels(self.dofs, "dofs")
            if shapes.shape != (len(dofs), m):
                raise ValidationError(f"shapes: shape {shapes.shape}, expected {(len(dofs), m)}")
            shapes.flags.writeable = False
        cov = None
        if self.pole_covariance is not None:
            cov = np.array(self.pole_covariance, float)
            if cov.shape != (m, 2, 2):
                raise ValidationError(f"pole_covariance: shape {cov.shape}, expected {(m, 2, 2)}")
            cov.flags.writeable = False
        object.__setattr__(self, "pole_covariance", cov)
        for X in (poles, R, LR, UR, rp, RR):
            X.flags.writeable = False
        object.__setattr__(self, "residual_poles", rp)
        object.__setattr__(self, "residual_residues", RR)
        object.__setattr__(self, "poles", poles)
        object.__setattr__(self, "residues", R)
        object.__setattr__(self, "lower_residual", LR)
        object.__setattr__(self, "upper_residual", UR)
        object.__setattr__(self, "outputs", outs)
        object.__setattr__(self, "inputs", ins)
        object.__setattr__(self, "shapes", shapes)
        object.__setattr__(self, "dofs", dofs)
        object.__setattr__(self, "band", (float(self.band[0]), float(self.band[1])))

    # ----------------------------------------------------------------- modal parameters
    @property
    def n_modes(self) -> int:
        return int(self.poles.size)

    @property
    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequencies ``|lambda_r| / 2 pi`` in Hz, shape (m,) (the name
        :class:`fbslab.models.LumpedModel`'s modes use)."""
        return pole_frequency_hz(self.poles)

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Alias of :attr:`natural_frequencies_hz` (kept for existing callers)."""
        return self.natural_frequencies_hz

    @property
    def modal_parameter_covariance(self) -> np.ndarray:
        """Covariance of ``(f_n [Hz], zeta)`` of each mode, shape (m, 2, 2), propagated from
        :attr:`pole_covariance` by the exact Jacobian (NaN when not estimated)."""
        if self.pole_covariance is None:
            return np.full((self.n_modes, 2, 2), np.nan)
        from .uncertainty import modal_parameter_covariance

        return modal_parameter_covariance(self.poles, self.pole_covariance)

    @property
    def natural_frequencies_std_hz(self) -> np.ndarray:
        """Standard error of each natural frequency in Hz, shape (m,): first-order
        output-error theory with the noise variance estimated from the residual
        (:mod:`fbslab.modal.uncertainty`); NaN where the mode cannot be trusted or no
        covariance was estimated."""
        with np.errstate(invalid="ignore"):
            return np.sqrt(self.modal_parameter_covariance[:, 0, 0])

    @property
    def damping_ratios_std(self) -> np.ndarray:
        """Standard error of each damping ratio, shape (m,) (see
        :attr:`natural_frequencies_std_hz`)."""
        with np.errstate(invalid="ignore"):
            return np.sqrt(self.modal_parameter_covariance[:, 1, 1])

    @property
    def damping_ratios(self) -> np.ndarray:
        """Damping ratios ``-Re(lambda_r) / |lambda_r|``, shape (m,)."""
        return pole_damping(self.poles)

    @property
    def damped_frequencies_hz(self) -> np.ndarray:
        """Damped natural frequencies ``Im(lambda_r) / 2 pi`` in Hz, shape (m,)."""
        return self.poles.imag / (2 * np.pi)

    @property
    def real_shapes(self) -> np.ndarray | None:
        """``psi_r sqrt(2 i omega_dr)``, shape (n_dof, m): the classical mass-normalised real
        shapes (``phi^T M phi = 1``) for proportional damping (complex in general)."""
        if self.shapes is None:
            return None
        return self.shapes * np.sqrt(2j * self.poles.imag)[None, :]

    def output_shapes(self) -> tuple[np.ndarray, np.ndarray]:
        """Shape over the outputs and participation over the inputs of each mode.

        The best rank-1 form ``s u v^H`` of each mode's residue matrix (SVD; a mode split from
        a repeated root has a rank-1 residue matrix of its own): ``u`` over the measured
        outputs, ``conj(v)`` over the inputs, each unit-normalised at its largest entry (that
        entry real, positive).

        Returns
        -------
        shapes : ndarray, shape (n_out, m)
        participation : ndarray, shape (n_in, m)
        """
        U, _, Vh = np.linalg.svd(self.residues.transpose(2, 0, 1), full_matrices=False)
        u, v = U[:, :, 0].T, Vh[:, 0, :].T  # (n_out, m), (n_in, m)

        def unit(x):
            k = np.argmax(np.abs(x), axis=0)
            top = x[k, np.arange(x.shape[1])]
            return x / np.where(top == 0, 1.0, top)[None, :]

        return unit(u), unit(v)

    @property
    def mpc(self) -> np.ndarray:
        """Modal phase collinearity (0..1) of each mode's output shape, shape (m,)
        (:func:`fbslab.compare.mpc`; 1 for a real, i.e. proportionally damped, shape)."""
        from ..compare import mpc

        return np.atleast_1d(mpc(self.output_shapes()[0])).astype(float)

    def table(self):
        """The modes as a pandas DataFrame (one row per mode)."""
        import pandas as pd

        rows = []
        clusters = self.stabilisation.picked_clusters if self.stabilisation else [None] * self.n_modes
        for r in range(self.n_modes):
            c = clusters[r] if r < len(clusters) else None
            rows.append({
                "mode": r + 1,
                "frequency_hz": float(self.frequencies_hz[r]),
                "damping_ratio": float(self.damping_ratios[r]),
                "damped_frequency_hz": float(self.damped_frequencies_hz[r]),
                "frequency_std_hz": float(self.natural_frequencies_std_hz[r]),
                "damping_std": float(self.damping_ratios_std[r]),
                "n_orders": None if c is None else c.n_orders,
                "mean_mac": None if c is None else c.mean_mac,
            })
        return pd.DataFrame(rows).set_index("mode")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable summary (modes, band, labels, fit facts)."""
        return {
            "modes": [
                {"frequency_hz": float(f), "damping_ratio": float(z),
                 "damped_frequency_hz": float(fd), "pole": [float(p.real), float(p.imag)],
                 "frequency_std_hz": _finite_or_none(fs), "damping_std": _finite_or_none(zs)}
                for f, z, fd, p, fs, zs in zip(self.frequencies_hz, self.damping_ratios,
                                               self.damped_frequencies_hz, self.poles,
                                               self.natural_frequencies_std_hz,
                                               self.damping_ratios_std)
            ],
            "band_hz": list(self.band),
            "quantity": self.quantity,
            "outputs": list(self.outputs),
            "inputs": list(self.inputs),
            "shapes_scaled": self.shapes is not None,
            "residual_poles_hz": [float(x) for x in np.abs(self.residual_poles) / (2 * np.pi)],
            **(self.info.to_dict() if hasattr(self.info, "to_dict") else self.info),
        }

    # ----------------------------------------------------------------- regeneration
    def entry_source(self, a: str, b: str) -> str:
        """How entry (a, b) is regenerated: "measured", "reciprocal" or "shapes"."""
        if a in self.outputs and b in self.inputs:
            return "measured"
        if b in self.outputs and a in self.inputs:
            return "reciprocal"
        for lab in (a, b):
            if lab not in self.dofs and lab not in self.outputs and lab not in self.inputs:
                raise LabelError(f"label {lab!r} is not a DOF of the fitted model")
        if self.shapes is None:
            raise FitError(
                f"entry ({a!r}, {b!r}) was not measured and no driving point was: "
                "the mode shapes cannot be scaled, only measured entries can be regenerated"
            )
        return "shapes"

    def regenerate(
        self,
        freq: Any,
        outputs: Sequence[str] | None = None,
        inputs: Sequence[str] | None = None,
        quantity: str = "receptance",
    ) -> FRF:
        """FRFs of any block of the fitted DOFs at any lines, from the modal model.

        Parameters
        ----------
        freq : array_like, shape (n_freq,)
            Lines in Hz. A 0 Hz line is refused for receptance and mobility when the model
            has a lower residual (``-LR/omega^2`` is infinite there).
        outputs, inputs : sequence of str, optional
            Labels among :attr:`dofs` (or the measured ones); default: the measured block.
        quantity : {"receptance", "mobility", "accelerance"}

        Returns
        -------
        FRF, data shape (n_freq, n_out, n_in). Entries neither measured nor reciprocal to a
        measured one carry no residual terms (see the module docstring).
        """
        f = _validate_freq(freq)
        if quantity not in QUANTITIES:
            raise ValidationError(f"quantity: unknown {quantity!r}")
        outs = self.outputs if outputs is None else tuple([outputs] if isinstance(outputs, str)
                                                          else outputs)
        ins = self.inputs if inputs is None else tuple([inputs] if isinstance(inputs, str)
                                                       else inputs)
        outs, ins = _labels(outs, "outputs"), _labels(ins, "inputs")
        m = self.n_modes
        k_res = self.residual_poles.size
        R = np.empty((len(outs), len(ins), m + k_res), complex)
        LR = np.zeros((len(outs), len(ins)), complex)
        UR = np.zeros((len(outs), len(ins), self.upper_residual.shape[2]), complex)
        count = {"measured": 0, "reciprocal": 0, "shapes": 0}
        oi = {lab: k for k, lab in enumerate(self.outputs)}
        ii = {lab: k for k, lab in enumerate(self.inputs)}
        di = {lab: k for k, lab in enumerate(self.dofs)}
        for j, a in enumerate(outs):  # per entry (not per line): index bookkeeping only
            for k, b in enumerate(ins):
                src = self.entry_source(a, b)
                count[src] += 1
                if src == "measured":
                    p, q = oi[a], ii[b]
                elif src == "reciprocal":
                    p, q = oi[b], ii[a]
                else:
                    R[j, k, :m] = self.shapes[di[a]] * self.shapes[di[b]]
                    R[j, k, m:] = 0.0  # residual terms are not carried by the shapes
                    continue
                R[j, k, :m] = self.residues[p, q]
                R[j, k, m:] = self.residual_residues[p, q]
                LR[j, k] = self.lower_residual[p, q]
                UR[j, k] = self.upper_residual[p, q]
        if f[0] == 0.0 and QUANTITIES[quantity] < 2 and np.any(LR != 0):
            raise ValidationError(
                f"regenerate: the 0 Hz line is infinite in {quantity} with a lower residual "
                "(-LR/omega^2); start the frequency axis above 0"
            )
        H = synthesise(np.concatenate([self.poles, self.residual_poles]),
                       R.reshape(-1, m + k_res), LR.ravel(), UR.reshape(LR.size, -1),
                       2 * np.pi * f, quantity)
        prov = {"source": "modal model", "band_hz": list(self.band), "n_modes": m,
                "entries": count}
        return FRF(f, H.reshape(f.size, len(outs), len(ins)), outs, ins, quantity, prov)

    def __repr__(self) -> str:
        fr = ", ".join(f"{x:.4g}" for x in self.frequencies_hz)
        return (f"ModalModel({self.n_modes} modes [{fr}] Hz, band {self.band[0]:g}-"
                f"{self.band[1]:g} Hz, {len(self.outputs)} outputs x {len(self.inputs)} inputs)")

