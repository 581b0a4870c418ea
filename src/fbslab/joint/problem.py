"""Data of a joint identification: interface pairs, receptance blocks, noise variances, band.

Everything the estimators need is gathered here once, on the frequency lines used, in
receptance (FRFs in mobility or accelerance are converted exactly, and so are their noise
variances: ``var_rec = var_q / omega^(2 p)``).

Interface convention (DESIGN.md): pair ``k`` joins DOF ``a_k`` to DOF ``b_k``; the joint
applies ``-Z_J (u_a - u_b)`` to the ``a`` side and ``+Z_J (u_a - u_b)`` to the ``b`` side. The
interface DOF vector is ``I = (a_1 .. a_n, b_1 .. b_n)``, ``m = 2 n``, and the signed Boolean
matrix ``B = [I_n, -I_n]`` gives ``B u_I = u_a - u_b``.

Noise model
-----------
Each measured entry ``(output, input)`` of each FRF carries independent circular complex
Gaussian noise of variance ``v(f)`` per line. ``v`` comes from, in this order:

1. ``noise=`` given by the caller: a float ``level`` (std = level x RMS of the entry over all
   its lines, in the file's quantity: the noise floor of :class:`fbslab.virtual.RelativeRMSNoise`)
   or ``"estimate"``;
2. the FRF's provenance: the variance propagated through a virtual point transformation when
   it records one (``noise_propagated``, per entry: :mod:`fbslab.vpt.transform`; entries it
   does not list fall back to the noise model), else a noise model of :mod:`fbslab.virtual`
   (``RelativeRMSNoise``, ``ProportionalNoise``, ``CombinedNoise``, with its ``dof_scale``).
   The VPT's reconstructed FRFs carry the averaged channel noise, not the channel noise model
   applied to themselves: on the default bench ``0.06-0.24 x level^2 RMS^2``, a factor that
   differs from entry to entry, so the model alone would misweight the entries of the fit;
3. an estimate from the data: the robust second-difference estimator
   ``v = median_k |y_(k-1) - 2 y_k + y_(k+1)|^2 / (6 ln 2)`` per entry (for white circular noise
   the second difference has variance ``6 v`` and ``|d|^2 / (6 v)`` is Exp(1), median ``ln 2``;
   the smooth FRF contributes ``|y''| df^2``, negligible on most lines of a finely sampled FRF;
   the median ignores the few lines at sharp resonance peaks). It assumes a noise floor constant
   over the lines in the file's quantity.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._validate import check_band
from ..errors import LabelError, ValidationError
from ..frf import FRF, QUANTITIES, check_same_lines

__all__ = ["JointData", "Block", "prepare", "noise_variance"]

#: Variance floor, relative to the mean square of each FRF entry: noise-free data get
#: round-off-level weights instead of infinite ones.
VARIANCE_FLOOR = 1e-24


@dataclass
class Block:
    """A measured receptance block on the lines used, with its noise variance.

    Attributes
    ----------
    data : ndarray, shape (n_freq, n_rows, n_cols), complex
    var : ndarray, shape (n_freq, n_rows, n_cols), float
        Noise variance ``E|n|^2`` of each entry on each line (receptance units squared).
    rows, cols : tuple of str
    source : str
        Name of the FRF it was taken from.
    """

    data: np.ndarray
    var: np.ndarray
    rows: tuple[str, ...]
    cols: tuple[str, ...]
    source: str


@dataclass
class JointData:
    """Validated inputs of an identification, restricted to the lines used.

    Attributes
    ----------
    freq : ndarray (n_freq,)
        Lines in Hz (> 0, inside the band).
    pairs : list of (a, b)
    side_of : dict
        Subsystem index of every interface label.
    coupled, subsystems : FRF
        The receptance FRFs on all lines > 0 Hz (before the band), and their noise variances
        ``coupled_var``, ``sub_var`` (same shapes).
    names : list of str
        Names of the coupled FRF then the subsystems (for messages).
    noise : dict
        How the noise variances were obtained, per FRF.
    """

    freq: np.ndarray
    pairs: list[tuple[str, str]]
    side_of: dict[str, int]
    coupled: FRF
    coupled_var: np.ndarray
    subsystems: list[FRF]
    sub_var: list[np.ndarray]
    names: list[str]
    noise: dict[str, Any]
    mask: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]

    # ------------------------------------------------------------------ geometry
    @property
    def n(self) -> int:
        return len(self.pairs)

    @property
    def a(self) -> list[str]:
        return [p[0] for p in self.pairs]

    @property
    def b(self) -> list[str]:
        return [p[1] for p in self.pairs]

    @property
    def interface(self) -> list[str]:
        """``I = (a_1 .. a_n, b_1 .. b_n)``."""
        return self.a + self.b

    @property
    def omega(self) -> np.ndarray:
        return 2 * np.pi * self.freq

    def with_band(self, mask: np.ndarray) -> JointData:
        """The same data restricted to ``freq[mask]`` (a band inside the current lines)."""
        full = self.mask if self.mask is not None else np.ones(self.coupled.freq.size, bool)
        new = full.copy()
        new[np.flatnonzero(full)] = mask
        return JointData(self.coupled.freq[new], self.pairs, self.side_of, self.coupled,
                         self.coupled_var, self.subsystems, self.sub_var, self.names, self.noise,
                         new)

    # ------------------------------------------------------------------ blocks
    def _lines(self) -> np.ndarray | slice:
        return slice(None) if self.mask is None else self.mask

    def coupled_block(self, rows: Sequence[str], cols: Sequence[str]) -> Block:
        """Coupled receptance block; :class:`LabelError` names a DOF the coupled FRF lacks."""
        return _take(self.coupled, self.coupled_var, rows, cols, self.names[0], self._lines(),
                     "the coupled FRF")

    def subsystem_block(self, side: int, rows: Sequence[str], cols: Sequence[str]) -> Block:
        """Receptance block of subsystem ``side`` (an index into ``subsystems``)."""
        return _take(self.subsystems[side], self.sub_var[side], rows, cols,
                     self.names[1 + side], self._lines(), "subsystem")

    def side_block(self, labels: Sequence[str], cols: Sequence[str] | None = None) -> Block:
        """Block-diagonal uncoupled receptance over ``labels`` (rows) and ``cols``.

        Entries between DOFs of different subsystems are exactly zero (variance zero)."""
        cols = list(labels) if cols is None else list(cols)
        labels = list(labels)
        nf = self.freq.size
        data = np.zeros((nf, len(labels), len(cols)), complex)
        var = np.zeros((nf, len(labels), len(cols)))
        for s in sorted({self.owner(x) for x in labels}):
            ri = [k for k, x in enumerate(labels) if self.owner(x) == s]
            ci = [k for k, x in enumerate(cols) if self.owner(x) == s]
            if not ci:
                continue
            blk = self.subsystem_block(s, [labels[k] for k in ri], [cols[k] for k in ci])
            data[:, np.array(ri)[:, None], np.array(ci)[None, :]] = blk.data
            var[:, np.array(ri)[:, None], np.array(ci)[None, :]] = blk.var
        return Block(data, var, tuple(labels), tuple(cols), "subsystems")

    def owner(self, label: str) -> int:
        """Index of the subsystem holding ``label``; :class:`LabelError` if none does."""
        if label in self.side_of:
            return self.side_of[label]
        for k, frf in enumerate(self.subsystems):
            if label in frf.outputs or label in frf.inputs:
                return k
        raise LabelError(f"DOF {label!r} is in no subsystem ({', '.join(self.names[1:])})")

    def internal_labels(self, side: str) -> list[str]:
        """DOFs of the ``side`` ("a" or "b") subsystems other than interface DOFs, which the
        subsystem FRFs hold as outputs and the coupled FRF holds as outputs and inputs."""
        iface = set(self.interface)
        subs = sorted({self.side_of[x] for x in (self.a if side == "a" else self.b)})
        out = []
        for s in subs:
            for lab in self.subsystems[s].outputs:
                if lab in iface or lab in out:
                    continue
                if lab in self.coupled.outputs and lab in self.coupled.inputs:
                    out.append(lab)
        return out


def _take(frf: FRF, var: np.ndarray, rows: Sequence[str], cols: Sequence[str], name: str,
          lines: np.ndarray | slice, what: str) -> Block:
    rows, cols = list(rows), list(cols)
    for lab in rows:
        if lab not in frf.outputs:
            raise LabelError(f"{name}: {what} has no response (output) at DOF {lab!r}")
    for lab in cols:
        if lab not in frf.inputs:
            raise LabelError(f"{name}: {what} has no excitation (input) at DOF {lab!r}")
    o, i = frf.output_index(rows), frf.input_index(cols)
    return Block(frf.data[lines][:, o][:, :, i], var[lines][:, o][:, :, i], tuple(rows),
                 tuple(cols), name)


# ====================================================================== noise
def _second_difference_variance(H: np.ndarray) -> np.ndarray:
    """Robust white-noise variance per entry from second differences, shape (n_out, n_in)."""
    if H.shape[0] < 5:
        return np.zeros(H.shape[1:])
    d = H[:-2] - 2 * H[1:-1] + H[2:]
    return np.median(np.abs(d) ** 2, axis=0) / (6 * math.log(2.0))


def _dof_factors(frf: FRF, dof_scale: Mapping[str, float]) -> np.ndarray:
    def fac(labels):
        out = np.ones(len(labels))
        for pat, f in dof_scale.items():
            hit = np.array([str(pat) in lab for lab in labels])
            out = np.where(hit & (float(f) > out), float(f), out)
        return out

    return np.maximum(fac(frf.outputs)[:, None], fac(frf.inputs)[None, :])


def _model_variance(model: Mapping[str, Any], H: np.ndarray, name: str) -> np.ndarray:
    kind = model.get("type")
    if kind == "CombinedNoise":
        parts = model.get("parts") or []
        out = np.zeros(H.shape)
        for p in parts:
            out = out + _model_variance(p, H, name)
        return out
    try:
        level = float(model.get("level"))
    except (TypeError, ValueError):
        raise ValidationError(f"{name}: provenance noise model {model!r} has no valid level") \
            from None
    if kind == "RelativeRMSNoise":
        ms = np.mean(np.abs(H) ** 2, axis=0, keepdims=True)
        return np.broadcast_to(level**2 * ms, H.shape).copy()
    if kind == "ProportionalNoise":
        return level**2 * np.abs(H) ** 2
    raise ValidationError(f"{name}: unknown provenance noise model {kind!r}; pass noise= "
                          "(a relative level or 'estimate')")


def _propagated_variance(frf: FRF, table: Mapping[str, Any], var: np.ndarray, name: str
                         ) -> tuple[np.ndarray, int]:
    """``var`` with the entries listed in a ``noise_propagated`` table replaced by its
    variance (floor ``variance`` plus ``proportional * |H|^2``, receptance, converted to the
    FRF's quantity: ``var_q = var_rec omega^(2 p)``); also the number of entries replaced."""
    try:
        outs, ins = list(table["outputs"]), list(table["inputs"])
        floor = np.asarray(table["variance"], float)
        prop = np.asarray(table.get("proportional", np.zeros(floor.shape)), float)
    except (KeyError, TypeError, ValueError):
        raise ValidationError(f"{name}: provenance noise_propagated is malformed (needs outputs, "
                              "inputs and a variance table)") from None
    if floor.shape != (len(outs), len(ins)) or prop.shape != floor.shape:
        raise ValidationError(f"{name}: provenance noise_propagated: variance table "
                              f"{floor.shape} for {len(outs)} outputs x {len(ins)} inputs")
    p = QUANTITIES[frf.quantity]
    w2p = (2 * np.pi * frf.freq) ** (2 * p)  # receptance -> the file's quantity
    o_here = [k for k, lab in enumerate(frf.outputs) if lab in outs]
    i_here = [k for k, lab in enumerate(frf.inputs) if lab in ins]
    if not o_here or not i_here:
        return var, 0
    ro = [outs.index(frf.outputs[k]) for k in o_here]
    ri = [ins.index(frf.inputs[k]) for k in i_here]
    H = frf.data[:, o_here][:, :, i_here]
    with np.errstate(divide="ignore", invalid="ignore"):
        H_rec2 = np.where(w2p[:, None, None] > 0, np.abs(H) ** 2 / w2p[:, None, None], 0.0)
    v = (floor[np.ix_(ro, ri)][None] + prop[np.ix_(ro, ri)][None] * H_rec2) * w2p[:, None, None]
    out = np.array(var, float, copy=True)
    out[:, np.array(o_here)[:, None], np.array(i_here)[None, :]] = v
    return out, len(o_here) * len(i_here)


def noise_variance(frf: FRF, noise: Any = None, name: str = "FRF") -> tuple[np.ndarray, dict]:
    """Noise variance of every entry on every line of ``frf``, in ``frf``'s own quantity.

    Parameters
    ----------
    frf : FRF
    noise : None, float or "estimate"
        None: from the provenance if it records a noise model (and the variance propagated
        through a virtual point transformation, when recorded), else estimated; a float: the
        relative noise level of a noise floor (std = level x RMS of each entry over all lines);
        "estimate": the second-difference estimate (module docstring).
    name : str
        Used in messages.

    Returns
    -------
    var : ndarray, shape (n_freq, n_out, n_in)
        ``E|n|^2`` in the squared units of ``frf.quantity``.
    info : dict
        ``{"source": "given" | "provenance" | "estimated", ...}``.
    """
    H = frf.data
    if noise is not None and not isinstance(noise, str):
        try:
            level = float(noise)
        except (TypeError, ValueError):
            raise ValidationError(f"noise: expected None, a relative level or 'estimate', got "
                                  f"{noise!r}") from None
        if not math.isfinite(level) or level < 0:
            raise ValidationError(f"noise: level {noise!r} must be finite and >= 0")
        ms = np.mean(np.abs(H) ** 2, axis=0, keepdims=True)
        return np.broadcast_to(level**2 * ms, H.shape).copy(), {"source": "given",
                                                               "level": level}
    if isinstance(noise, str) and noise != "estimate":
        raise ValidationError(f"noise: unknown option {noise!r} (None, a level or 'estimate')")
    prov = frf.provenance
    model = prov.get("noise") if noise is None else None
    table = prov.get("noise_propagated") if noise is None else None
    if noise is None and prov.get("source") == "virtual" and model is None and table is None:
        return np.zeros(H.shape), {"source": "provenance", "model": None}
    if isinstance(model, Mapping) or isinstance(table, Mapping):
        info: dict[str, Any] = {"source": "provenance",
                                "model": dict(model) if isinstance(model, Mapping) else None}
        if isinstance(model, Mapping):
            var = _model_variance(model, H, name)
            scale = prov.get("dof_scale") or {}
            if scale:
                var = var * _dof_factors(frf, scale)[None] ** 2
            info["dof_scale"] = dict(scale)
        else:  # entries the table does not list: estimated
            var = np.broadcast_to(_second_difference_variance(H)[None], H.shape).copy()
        if isinstance(table, Mapping):
            var, n_used = _propagated_variance(frf, table, var, name)
            info["propagated"] = {"entries": n_used, "method": table.get("method"),
                                  "line_variation": table.get("line_variation")}
            if info["model"] is None:
                info["model"] = {"type": "propagated"}
        return var, info
    v = _second_difference_variance(H)
    return np.broadcast_to(v[None], H.shape).copy(), {
        "source": "estimated", "estimator": "median second difference",
        "relative_level_max": float(np.sqrt(np.max(
            v / np.maximum(np.mean(np.abs(H) ** 2, axis=0), 1e-300))))}


# ====================================================================== prepare
def _as_receptance(frf: FRF, var: np.ndarray, keep: np.ndarray) -> tuple[FRF, np.ndarray]:
    sub = FRF(frf.freq[keep], frf.data[keep], frf.outputs, frf.inputs, frf.quantity,
              frf.provenance)
    p = QUANTITIES[frf.quantity]
    if p == 0:
        return sub, var[keep]
    rec = sub.to("receptance")
    w = 2 * np.pi * sub.freq
    return rec, var[keep] / (w ** (2 * p))[:, None, None]


def prepare(
    coupled: FRF,
    subsystems: Sequence[FRF],
    pairs: Sequence[tuple[str, str]],
    band: Any = None,
    noise: Any = None,
    names: Sequence[str] | None = None,
) -> JointData:
    """Validate the inputs of an identification and gather them on the lines > 0 Hz.

    Raises
    ------
    ValidationError
        Not FRFs, different frequency axes, a band outside the data or holding no line.
    LabelError
        A pair label in no subsystem, in two, used twice, both labels of a pair in the same
        subsystem, or missing in the coupled FRF.
    """
    if isinstance(subsystems, FRF) or not isinstance(subsystems, Sequence) or not subsystems:
        raise ValidationError("subsystems: expected a non-empty list of FRF")
    subsystems = list(subsystems)
    nm = list(names) if names is not None else (
        ["coupled"] + [f"subsystem {k}" for k in range(len(subsystems))])
    if len(nm) != 1 + len(subsystems):
        raise ValidationError(f"names: {len(nm)} names for 1 coupled + {len(subsystems)} "
                              "subsystem FRFs")
    check_same_lines([coupled] + subsystems, nm)
    # ---------------------------------------------------------------- pairs
    if isinstance(pairs, str) or not isinstance(pairs, Sequence) or not pairs:
        raise ValidationError("pairs: expected a non-empty list of (a, b) label pairs")
    plist: list[tuple[str, str]] = []
    for p in pairs:
        if (not isinstance(p, Sequence) or isinstance(p, str) or len(p) != 2
                or not all(isinstance(x, str) for x in p)):
            raise ValidationError(f"pairs: expected (label_a, label_b), got {p!r}")
        plist.append((p[0], p[1]))
    side_of: dict[str, int] = {}
    seen: set[str] = set()
    for a, b in plist:
        for lab in (a, b):
            if lab in seen:
                raise LabelError(f"interface {a}={b}: DOF {lab!r} is used by two pairs")
            seen.add(lab)
            owners = [k for k, f in enumerate(subsystems) if lab in f.outputs or lab in f.inputs]
            if not owners:
                raise LabelError(f"interface {a}={b}: DOF {lab!r} is in no subsystem "
                                 f"({', '.join(nm[1:])})")
            if len(owners) > 1:
                raise LabelError(f"interface {a}={b}: DOF {lab!r} appears in "
                                 f"{nm[1 + owners[0]]} and {nm[1 + owners[1]]}")
            k = owners[0]
            f = subsystems[k]
            if lab not in f.outputs or lab not in f.inputs:
                raise LabelError(f"{nm[1 + k]}: interface DOF {lab!r} must be both an output "
                                 "and an input (driving point)")
            side_of[lab] = k
        if side_of[a] == side_of[b]:
            raise LabelError(f"interface {a}={b}: both DOFs are in {nm[1 + side_of[a]]}; a "
                             "joint between two subsystems is identified")
    a_subs = {side_of[a] for a, _ in plist}
    b_subs = {side_of[b] for _, b in plist}
    if a_subs & b_subs:
        k = sorted(a_subs & b_subs)[0]
        raise LabelError(f"{nm[1 + k]} holds DOFs of both sides of the interface; write every "
                         "pair as (DOF of the A side, DOF of the B side)")
    for lab in side_of:
        if lab not in coupled.outputs and lab not in coupled.inputs:
            raise LabelError(f"{nm[0]}: the coupled FRF has no DOF {lab!r}")
    # ---------------------------------------------------------------- lines and band
    freq = coupled.freq
    b = check_band(band)
    keep = freq > 0
    if b is not None:
        lo, hi = b
        tol = 0.5 * float(np.min(np.diff(freq))) if freq.size > 1 else 0.0
        if lo < freq[0] - tol or hi > freq[-1] + tol:
            raise ValidationError(f"band {lo:g}:{hi:g} Hz lies outside the data "
                                  f"({freq[0]:g}-{freq[-1]:g} Hz)")
        keep &= (freq >= lo) & (freq <= hi)
    if not np.any(freq > 0):
        raise ValidationError(f"{nm[0]}: no frequency line above 0 Hz")
    # ---------------------------------------------------------------- noise (on all lines)
    infos: dict[str, Any] = {}
    rec: list[FRF] = []
    var: list[np.ndarray] = []
    pos = freq > 0
    for frf, name in zip([coupled] + subsystems, nm):
        v, info = noise_variance(frf, noise, name)
        ms = np.mean(np.abs(frf.data[pos]) ** 2, axis=0, keepdims=True)
        v = np.maximum(v, VARIANCE_FLOOR * np.maximum(ms, 1e-300))
        infos[name] = info
        r, vr = _as_receptance(frf, v, pos)
        rec.append(r)
        var.append(vr)
    sel = keep[pos]
    if not np.any(sel):
        raise ValidationError(f"band {b[0]:g}:{b[1]:g} Hz holds no line above 0 Hz" if b
                              else "no line above 0 Hz")
    data = JointData(rec[0].freq, plist, side_of, rec[0], var[0], rec[1:], var[1:], nm, infos,
                     None)  # type: ignore[arg-type]
    return data.with_band(sel) if not np.all(sel) else data
