"""Measure interface FRFs as a bench does: sensors and impacts on the hubs, then the VPT.

:func:`measure_interface` is the drop-in replacement of :func:`fbslab.virtual.measure` for a
model whose coupling hubs are measured with a virtual point: it returns an FRF with the labels
asked for (``A.x2, A.y2, A.theta22`` reconstructed; every other label measured directly as
:func:`~fbslab.virtual.measure` does, with the same noise seeding), so the modal fit, the
coupling and the joint identification use it unchanged.

Steps (all batched over the lines)
----------------------------------
1. the true layout of the test (nominal layout + drawn position/orientation errors);
2. the bench model (sensor masses, local sensor springs; :func:`~fbslab.vpt.bench.bench_model`);
3. exact FRFs of the bench model, mapped to channels ``C_u`` and impacts ``C_f`` with the TRUE
   geometry: ``H_raw = C_u Y C_f^T`` (rows: channels then direct outputs; columns: impacts then
   direct inputs), then the channel noise;
4. the VPT with the NOMINAL geometry (what the engineer believes):
   ``Y_vp = T_u H_raw T_f^T``, ``T_u = blockdiag(T_u,hub..., I)``, likewise ``T_f``;
5. sensor and impact consistency per hub;
6. decoupling of the known (nominal) sensor masses from every measured FRF, when the sensors
   were on the bench (mass loading or flexibility).

Flexible sensor mounts (``errors.flexibility_hz``) are corrected at their nominal resonance
(``correct_mounts``): before step 4 each channel is divided by its sensor's nominal mount
transmissibility, and step 6 decouples the mounts' dynamic mass ``m T(omega)``
(:func:`fbslab.vpt.transform.mount_transmissibility`, module docstring of
:mod:`fbslab.vpt.transform`, "Sensor mounts").

All three virtual DOFs of a hub are always reconstructed (reducing on fewer IDMs than the hub
has motions would alias the dropped ones into the kept ones); which of them are *kept* in the
result is the choice of ``outputs`` and ``inputs``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import LabelError, ValidationError
from ..frf import FRF, _validate_freq
from ..models.lumped import LumpedModel
from ..virtual import _check_seed, _dof_factors, _entry_rng
from .bench import LOCAL_DAMPING, BenchErrors, bench_model, local_frequencies, perturb_layout
from .geometry import Hub, Layout, channel_rows, impact_rows, rms_radius
from .transform import (
    CHI_THRESHOLD,
    Consistency,
    Reduction,
    consistency,
    consistency_threshold,
    decouple_mass,
    mount_mass_matrix,
    mount_transmissibility,
    propagate_variance,
    reduction,
    sensor_mass_matrix,
)

__all__ = ["measure_interface", "reconstruct", "VPTResult"]


@dataclass(frozen=True)
class VPTResult:
    """Everything a VPT measurement produced.

    Attributes
    ----------
    frf : FRF
        The requested block (receptance), hub DOFs reconstructed.
    raw : FRF
        The measured FRFs: channels and direct outputs x impacts and direct inputs.
    consistency : dict
        hub -> {"sensor": Consistency, "impact": Consistency}.
    reductions : dict
        hub -> {"sensor": Reduction, "impact": Reduction} (nominal geometry).
    true_layouts : dict
        hub -> Layout as tested (with the drawn errors).
    thresholds : dict
        hub -> {"sensor": eps threshold, "impact": eps threshold} (band residual).
    local_hz : dict
        hub -> local mount resonances (Hz) of its sensors (empty if rigid).
    raw_noise : (ndarray, ndarray or None) or None
        Noise variance of the raw entries (shaped like ``raw.data``): the part constant over
        the lines (noise floors, :class:`~fbslab.virtual.RelativeRMSNoise`) and the part
        proportional to ``|H|^2`` (None when there is none); None when noise-free. Given to
        :func:`reconstruct` (``noise_parts``) it gives a re-reduction the propagated noise.
    """

    frf: FRF
    raw: FRF
    consistency: dict[str, dict[str, Consistency]]
    reductions: dict[str, dict[str, Reduction]]
    true_layouts: dict[str, Layout]
    thresholds: dict[str, dict[str, float]]
    local_hz: dict[str, np.ndarray] = field(default_factory=dict)
    raw_noise: tuple[np.ndarray, np.ndarray | None] | None = None
    #: hub -> the nominal mount resonances (Hz, one per sensor) the channels were corrected
    #: by; None: not corrected (rigid mounts, or ``correct_mounts=False``).
    mounts: dict[str, np.ndarray] | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable consistency summary per hub."""
        return _summary(self.consistency, self.thresholds, self.reductions)


def _summary(cons: Mapping[str, Mapping[str, Consistency]], thresholds: Mapping[str, Any],
             reductions: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for hub, per in cons.items():
        out[hub] = {}
        for kind, c in per.items():
            s = c.summary()
            s["threshold_eps"] = thresholds[hub][kind]
            s["chi_threshold"] = CHI_THRESHOLD
            s["consistent"] = c.consistent(thresholds[hub][kind])
            s["cond"] = reductions[hub][kind].cond
            out[hub][kind] = s
    return out


def _labels(model: LumpedModel, labels: Sequence[str] | str | None, what: str) -> list[str]:
    if labels is None:
        return list(model.labels)
    if isinstance(labels, str):
        labels = [labels]
    labels = list(labels)
    if not labels:
        raise ValidationError(f"{what}: no label given")
    if len(set(labels)) != len(labels):
        raise LabelError(f"{what}: duplicate labels in {labels}")
    model.index(labels)
    return labels


def _noise_level(errors: BenchErrors) -> float:
    """Relative noise level used for the consistency threshold (sum of the parts' levels in
    quadrature)."""
    if errors.noise is None:
        return 0.0
    parts = getattr(errors.noise, "parts", (errors.noise,))
    return float(np.sqrt(sum(p.level**2 for p in parts)))


#: Provenance key of the noise variance the reconstructed FRFs carry, per entry (read by
#: :func:`fbslab.joint.problem.noise_variance` before the channel noise model).
PROPAGATED_NOISE = "noise_propagated"


def _raw_noise_parts(noise: Any, H: np.ndarray, factor: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray | None]:
    """Raw variance split into the floor part and the part proportional to ``|H|^2``."""
    from ..virtual import ProportionalNoise

    parts = getattr(noise, "parts", (noise,))
    floor = np.zeros(H.shape)
    prop = None
    for p in parts:
        v = np.asarray(p.variance(H)) * factor**2
        if isinstance(p, ProportionalNoise):
            prop = v if prop is None else prop + v
        else:
            floor = floor + v
    return floor, prop


def _propagated_table(var_vp: Sequence[np.ndarray], Y: np.ndarray, outputs: Sequence[str],
                      inputs: Sequence[str]) -> dict[str, Any]:
    """The ``noise_propagated`` provenance table of reconstructed FRFs ``Y`` (n_freq, o, i).

    ``var_vp``: the propagated floor part, then (optionally) the proportional part. Stored per
    entry (JSON): ``variance``, the floor part's mean over the lines (receptance^2; constant
    over the lines but for the first-order mass decoupling, whose largest relative deviation
    from the mean is ``line_variation``), and ``proportional``, the proportional part as a
    factor on ``|Y|^2`` (its ratio of sums over the lines: a band-average approximation)."""
    floor = var_vp[0]
    mean = floor.mean(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        dev = np.where(mean > 0, np.abs(floor / mean - 1.0), 0.0)
    tab: dict[str, Any] = {
        "outputs": list(outputs), "inputs": list(inputs), "quantity": "receptance",
        "variance": mean.tolist(), "line_variation": float(np.nanmax(dev)) if dev.size else 0.0,
        "method": "T_u V T_f^T of the independent channel noise (fbslab.vpt.transform."
                  "propagate_variance), mass decoupling to first order"}
    if len(var_vp) > 1 and var_vp[1] is not None:
        den = np.sum(np.abs(Y) ** 2, axis=0)
        tab["proportional"] = np.where(den > 0, var_vp[1].sum(axis=0) / np.where(den > 0, den, 1),
                                       0.0).tolist()
    return tab


def _reconstruct(H: np.ndarray, f: np.ndarray, hubs: Sequence[Hub], layouts: Sequence[Layout],
                 nd_o: int, nd_i: int, var: np.ndarray | None, level: float, decoupled: bool,
                 with_consistency: bool = True, propagate: Sequence[np.ndarray] = (),
                 mounts: Sequence[np.ndarray] | None = None):
    """Steps 4-6 on raw data H (rows: channels per hub, then nd_o direct outputs; columns:
    impacts per hub, then nd_i direct inputs). Returns (Y_vp, consistency, reductions,
    thresholds, var_vp); Y_vp rows/columns: the hub DOFs (3 per hub), then the direct ones;
    var_vp: for each raw variance of ``propagate`` (shaped like H), the variance it gives
    Y_vp (:func:`~fbslab.vpt.transform.propagate_variance`). ``mounts``: per hub, the mount
    resonances (Hz, one per sensor) to correct the channels by (None: rigid mounts)."""
    n_rows, n_cols = H.shape[1], H.shape[2]
    omega = 2 * np.pi * f
    trans: list[np.ndarray] = []
    if mounts is not None:  # divide each channel by its sensor's mount transmissibility
        scale = np.ones((f.size, n_rows), complex)
        r0 = 0
        for lay, fm in zip(layouts, mounts):
            owner = lay.channel_geometry()[2]
            T = mount_transmissibility(omega, fm, LOCAL_DAMPING)  # (n_freq, n_sensors)
            trans.append(T)
            scale[:, r0:r0 + owner.size] = T[:, owner]
            r0 += owner.size
        H = H / scale[:, :, None]
        a2 = (np.abs(scale) ** 2)[:, :, None]
        var = None if var is None else var / a2
        propagate = [v / a2 for v in propagate]
    n_h = 3 * len(hubs)
    Tu = np.zeros((n_h + nd_o, n_rows))
    Tf = np.zeros((n_h + nd_i, n_cols))
    reductions: dict[str, dict[str, Reduction]] = {}
    cons: dict[str, dict[str, Consistency]] = {}
    thresholds: dict[str, dict[str, float]] = {}
    r0 = c0 = 0
    for hk, (h, lay) in enumerate(zip(hubs, layouts)):
        pos, dirs, _ = lay.channel_geometry()
        ipos, idirs = lay.impact_geometry()
        red_u = reduction(channel_rows(pos, dirs), what="sensor", hub=h.name,
                          length=rms_radius(pos))
        red_f = reduction(impact_rows(ipos, idirs), what="impact", hub=h.name,
                          length=rms_radius(ipos))
        reductions[h.name] = {"sensor": red_u, "impact": red_f}
        n_ch, n_im = pos.shape[0], ipos.shape[0]
        Tu[3 * hk:3 * hk + 3, r0:r0 + n_ch] = red_u.T
        Tf[3 * hk:3 * hk + 3, c0:c0 + n_im] = red_f.T
        # consistency: sensor rows x every column; every row x impact columns
        cons[h.name] = {} if not with_consistency else {
            "sensor": consistency(H[:, r0:r0 + n_ch, :], red_u.F, f, lay.channel_labels(h),
                                  kind="sensor",
                                  variance=None if var is None else var[:, r0:r0 + n_ch, :]),
            "impact": consistency(H[:, :, c0:c0 + n_im], red_f.F, f, lay.impact_labels(h),
                                  kind="impact",
                                  variance=None if var is None else var[:, :, c0:c0 + n_im]),
        }
        thresholds[h.name] = {
            "sensor": consistency_threshold(level, n_ch, red_u.cond),
            "impact": consistency_threshold(level, n_im, red_f.cond),
        }
        r0 += n_ch
        c0 += n_im
    if n_rows - r0 != nd_o or n_cols - c0 != nd_i:
        raise ValidationError(f"raw data: {n_rows} rows and {n_cols} columns do not match "
                              f"{r0} channels + {nd_o} direct outputs and {c0} impacts + "
                              f"{nd_i} direct inputs")
    Tu[n_h:, r0:] = np.eye(nd_o)
    Tf[n_h:, c0:] = np.eye(nd_i)
    Yvp = Tu[None] @ H @ Tf.T[None]
    Ms = None
    idx = np.arange(n_h)
    if decoupled:  # the known sensor masses (nominal positions) on each hub's virtual DOFs
        Ms = np.zeros((f.size, n_h, n_h), complex) if trans else np.zeros((n_h, n_h))
        for hk, lay in enumerate(layouts):
            pos = np.array([s.position for s in lay.sensors])
            m = np.array([s.mass for s in lay.sensors])
            b = slice(3 * hk, 3 * hk + 3)
            if trans:  # flexible mounts: the dynamic mass m T(omega)
                Ms[:, b, b] = mount_mass_matrix(pos, m, trans[hk])
            else:
                Ms[b, b] = sensor_mass_matrix(pos, m)
        Yvp = decouple_mass(Yvp, omega, idx, idx, Ms)
    # the noise the reconstructed FRFs carry (transform.propagate_variance)
    var_vp = [propagate_variance(Tu, Tf, v, Yvp, omega, idx, idx, Ms) for v in propagate]
    return Yvp, cons, reductions, thresholds, var_vp


def reconstruct(raw: FRF, hubs: Sequence[Hub], layouts: Sequence[Layout], *,
                variance: np.ndarray | None = None, noise_level: float = 0.0,
                decouple_sensor_mass: bool = False, consistency: bool = True,
                noise_parts: tuple[np.ndarray, np.ndarray | None] | None = None,
                mounts: Sequence[Any] | None = None) -> VPTResult:
    """The virtual point transformation of measured channel/impact FRFs (steps 4-6 above).

    Parameters
    ----------
    raw : FRF, receptance
        Outputs: the in-plane channels of each hub in layout order (``Layout.channel_labels``),
        then any directly measured DOFs; inputs: the impacts of each hub
        (``Layout.impact_labels``), then any directly excited DOFs (``VPTResult.raw``).
    hubs, layouts : sequences of Hub and Layout
        The nominal geometry the reduction uses.
    variance : ndarray like raw.data, optional
        Noise variance of each entry (consistency ``chi``).
    noise_level : float
        Relative noise level (the ``eps`` threshold).
    decouple_sensor_mass : bool
        Remove the layouts' sensor masses from the result.
    consistency : bool
        Compute the consistency indicators (False: ``consistency`` holds empty tables, e.g.
        for the many re-reductions of :func:`fbslab.vpt.budget.geometric_spread`).
    noise_parts : (ndarray, ndarray or None), optional
        The raw noise variance (:attr:`VPTResult.raw_noise`): the result's provenance then
        holds the noise the reconstructed FRFs carry (``noise_propagated``, per entry), which
        :func:`fbslab.joint.identify_joint` uses.
    mounts : sequence, optional
        Per hub, the sensors' mount resonances (Hz: a float or one per sensor) to correct the
        channels by (:attr:`VPTResult.mounts`; module docstring); None: rigid mounts.

    Returns
    -------
    VPTResult whose ``frf`` has the hub DOFs (3 per hub, x y theta) then the direct outputs
    as outputs, and likewise as inputs; ``true_layouts`` holds the nominal layouts.
    """
    if not isinstance(raw, FRF) or raw.quantity != "receptance":
        raise ValidationError("raw: expected a receptance FRF")
    hubs, layouts = list(hubs), list(layouts)
    ch = [c for h, lay in zip(hubs, layouts) for c in lay.channel_labels(h)]
    im = [i for h, lay in zip(hubs, layouts) for i in lay.impact_labels(h)]
    if list(raw.outputs[:len(ch)]) != ch or list(raw.inputs[:len(im)]) != im:
        raise LabelError(f"raw: outputs must begin with the channels {ch} and inputs with the "
                         f"impacts {im}")
    direct_out = list(raw.outputs[len(ch):])
    direct_in = list(raw.inputs[len(im):])
    parts = [] if noise_parts is None else [v for v in noise_parts if v is not None]
    fm = None if mounts is None else _mount_table(mounts, hubs, layouts)
    Yvp, cons, reds, thr, var_vp = _reconstruct(
        raw.data, raw.freq, hubs, layouts, len(direct_out), len(direct_in), variance,
        noise_level, decouple_sensor_mass, consistency, propagate=parts,
        mounts=None if fm is None else [fm[h.name] for h in hubs])
    hub_dofs = [d for h in hubs for d in h.dofs]
    prov = {"source": "virtual point transformation", "from": raw.provenance,
            "sensor_mass_decoupled": bool(decouple_sensor_mass),
            "mounts_corrected_hz": None if fm is None else {k: v.tolist() for k, v in fm.items()},
            "consistency": _summary(cons, thr, reds)}
    if var_vp:
        if noise_parts is not None and noise_parts[1] is None:
            var_vp = [var_vp[0]]
        prov[PROPAGATED_NOISE] = _propagated_table(var_vp, Yvp, hub_dofs + direct_out,
                                                   hub_dofs + direct_in)
    frf = FRF(raw.freq, Yvp, hub_dofs + direct_out, hub_dofs + direct_in, "receptance", prov,
              copy=False)
    return VPTResult(frf, raw, cons, reds, {h.name: lay for h, lay in zip(hubs, layouts)}, thr,
                     raw_noise=noise_parts, mounts=fm)


def _mount_table(mounts: Sequence[Any], hubs: Sequence[Hub], layouts: Sequence[Layout]
                 ) -> dict[str, np.ndarray]:
    """hub -> mount resonances (Hz, one per sensor), checked."""
    mounts = list(mounts)
    if len(mounts) != len(hubs):
        raise ValidationError(f"mounts: {len(mounts)} entries for {len(hubs)} hubs")
    out = {}
    for h, lay, fm in zip(hubs, layouts, mounts):
        v = np.broadcast_to(np.asarray(fm, float), (len(lay.sensors),)).copy()
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValidationError(f"hub {h.name}: mount resonances {v.tolist()} Hz must be "
                                  "finite and > 0")
        out[h.name] = v
    return out


def measure_interface(
    model: LumpedModel,
    freq: Any,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    *,
    hubs: Sequence[Hub],
    layouts: Sequence[Layout],
    errors: BenchErrors | None = None,
    seed: int = 0,
    dof_scale: Mapping[str, float] | None = None,
    decouple_sensor_mass: bool = True,
    return_result: bool = False,
    true_layouts: Sequence[Layout] | None = None,
    correct_mounts: bool = True,
) -> FRF | VPTResult:
    """Virtually measure FRFs with the hub DOFs reconstructed by the virtual point transformation.

    Parameters
    ----------
    model : LumpedModel
        Subsystem A or B, or an assembly holding several hubs.
    freq : array_like (n_freq,)
        Hz.
    outputs, inputs : sequence of str, optional
        Labels of the result (all DOFs if omitted), as :func:`fbslab.virtual.measure`. Hub DOFs
        among them are reconstructed; the others are measured directly.
    hubs, layouts : sequences of Hub and Layout, same length
        The hubs measured with a virtual point and their nominal layouts.
    errors : BenchErrors, optional
        The bench's errors (default: none).
    seed : int
        Noise seed (as :func:`~fbslab.virtual.measure`); every geometric or flexibility error
        draws from its own stream of it (:func:`~fbslab.vpt.bench.source_rng`).
    dof_scale : mapping, optional
        As :func:`~fbslab.virtual.measure`, applied to the labels of rows and columns (direct
        DOFs; channel labels are ``"A.S1.t"``, impacts ``"A.I1"``).
    decouple_sensor_mass : bool
        Remove the sensors' known masses (nominal positions) from the result when the bench
        carried them (``errors.mass_loading`` or ``errors.flexibility_hz``).
    return_result : bool
        Return the :class:`VPTResult` (FRF, raw data, consistency, reductions) instead of the
        FRF.
    true_layouts : sequence of Layout, optional
        The layouts as actually tested (e.g. one sensor known to be misplaced); default: the
        nominal layouts with the drawn position and orientation errors of ``errors``. The
        reduction always uses the nominal ``layouts``.
    correct_mounts : bool
        With flexible mounts (``errors.flexibility_hz``), correct every channel by the nominal
        mount (resonance ``errors.flexibility_hz``, damping ratio
        :data:`~fbslab.vpt.bench.LOCAL_DAMPING`) and decouple the mounts' dynamic mass (module
        docstring); False: read the channels as if the mounts were rigid.

    Returns
    -------
    FRF (n_freq, n_out, n_in), receptance, or VPTResult. ``provenance["vpt"]`` holds the
    errors, the layouts and the consistency summary.

    Raises
    ------
    ValidationError
        a layout that cannot observe (sensors) or excite (impacts) a virtual DOF, names it.
    """
    if not isinstance(model, LumpedModel):
        raise ValidationError(f"model: expected a LumpedModel, got {type(model).__name__}")
    f = _validate_freq(freq)
    seed = _check_seed(seed)
    errors = BenchErrors.none() if errors is None else errors
    if not isinstance(errors, BenchErrors):
        raise ValidationError(f"errors: expected BenchErrors, got {type(errors).__name__}")
    hubs, layouts = list(hubs), list(layouts)
    if not hubs or len(hubs) != len(layouts):
        raise ValidationError(f"hubs/layouts: {len(hubs)} hubs and {len(layouts)} layouts "
                              "(one layout per hub, at least one)")
    if len({h.name for h in hubs}) != len(hubs):
        raise ValidationError(f"hubs: duplicate hub names {[h.name for h in hubs]}")
    for h in hubs:
        try:
            model.index(h.dofs)
        except LabelError as exc:
            raise LabelError(f"hub {h.name}: {exc}") from None
    outs = _labels(model, outputs, "outputs")
    ins = _labels(model, inputs, "inputs")
    hub_dofs = [d for h in hubs for d in h.dofs]
    direct_out = [o for o in outs if o not in hub_dofs]
    direct_in = [i for i in ins if i not in hub_dofs]

    # 1-2. true geometry, bench model ----------------------------------------------------
    if true_layouts is None:
        true = {h.name: perturb_layout(lay, h, errors, seed) for h, lay in zip(hubs, layouts)}
    else:
        true_layouts = list(true_layouts)
        if len(true_layouts) != len(hubs):
            raise ValidationError(f"true_layouts: {len(true_layouts)} layouts for {len(hubs)} hubs")
        for h, lay, tl in zip(hubs, layouts, true_layouts):
            if ([s.name for s in tl.sensors] != [s.name for s in lay.sensors]
                    or [i.name for i in tl.impacts] != [i.name for i in lay.impacts]
                    or tl.channel_labels(h) != lay.channel_labels(h)):
                raise ValidationError(f"hub {h.name}: true layout's sensors, channels and "
                                      "impacts differ from the nominal layout's")
        true = {h.name: tl for h, tl in zip(hubs, true_layouts)}
    bench, sdofs = bench_model(model, hubs, [true[h.name] for h in hubs], errors, seed)
    flex = errors.flexibility_hz is not None

    # 3. exact FRFs mapped on channels and impacts (true geometry) -----------------------
    read_dofs = [d for h in hubs for d in (sdofs[h.name] if flex else h.dofs)]
    need_out = read_dofs + direct_out
    need_in = hub_dofs + direct_in
    Y = bench.frf(f, need_out, need_in).data
    ch_labels = {h.name: lay.channel_labels(h) for h, lay in zip(hubs, layouts)}
    im_labels = {h.name: lay.impact_labels(h) for h, lay in zip(hubs, layouts)}
    row_labels = [c for h in hubs for c in ch_labels[h.name]] + direct_out
    col_labels = [i for h in hubs for i in im_labels[h.name]] + direct_in
    Cu = np.zeros((len(row_labels), len(need_out)))
    Cf = np.zeros((len(col_labels), len(need_in)))
    r0 = c0 = 0
    for hk, h in enumerate(hubs):
        pos, dirs, owner = true[h.name].channel_geometry()
        n_ch = pos.shape[0]
        if flex:
            base = sum(2 * len(true[g.name].sensors) for g in hubs[:hk])
            for c in range(n_ch):
                Cu[r0 + c, base + 2 * owner[c]] = dirs[c, 0]
                Cu[r0 + c, base + 2 * owner[c] + 1] = dirs[c, 1]
        else:
            Cu[r0:r0 + n_ch, 3 * hk:3 * hk + 3] = channel_rows(pos, dirs)
        ipos, idirs = true[h.name].impact_geometry()
        Cf[c0:c0 + ipos.shape[0], 3 * hk:3 * hk + 3] = impact_rows(ipos, idirs)
        r0 += n_ch
        c0 += ipos.shape[0]
    nd_o, nd_i = len(direct_out), len(direct_in)
    Cu[r0:, len(read_dofs):] = np.eye(nd_o)
    Cf[c0:, len(hub_dofs):] = np.eye(nd_i)
    H = Cu[None] @ Y @ Cf.T[None]
    if errors.noise is not None:
        fo = _dof_factors(row_labels, dof_scale)
        fi = _dof_factors(col_labels, dof_scale)
        sigma = np.sqrt(errors.noise.variance(H)) * np.maximum(fo[:, None], fi[None, :])[None]
        unit = np.empty(H.shape, complex)
        for j, lo in enumerate(row_labels):
            for k, li in enumerate(col_labels):
                g = _entry_rng(seed, model.name, lo, li).standard_normal((2, f.size))
                unit[:, j, k] = (g[0] + 1j * g[1]) / np.sqrt(2.0)
        raw_noise = _raw_noise_parts(errors.noise, H, np.maximum(fo[:, None], fi[None, :])[None])
        H = H + sigma * unit
        var = sigma**2
    else:
        var = None
        raw_noise = None

    # 4-6. VPT with the nominal geometry, consistency, mass decoupling ------------------
    decoupled = bool(decouple_sensor_mass and (errors.mass_loading or flex))
    parts = [] if raw_noise is None else [v for v in raw_noise if v is not None]
    fm = (_mount_table([errors.flexibility_hz] * len(hubs), hubs, layouts)
          if flex and correct_mounts else None)
    Yvp, cons, reductions, thresholds, var_vp = _reconstruct(
        H, f, hubs, layouts, len(direct_out), len(direct_in), var, _noise_level(errors), decoupled,
        propagate=parts, mounts=None if fm is None else [fm[h.name] for h in hubs])

    vp_out = hub_dofs + direct_out
    vp_in = hub_dofs + direct_in
    oi = [vp_out.index(o) for o in outs]
    ii = [vp_in.index(i) for i in ins]
    data = Yvp[:, oi][:, :, ii]
    prov = {
        "source": "virtual",
        "model": model.name,
        "quantity": "receptance",
        "estimator": "virtual point transformation (exact+noise on channels)",
        "noise": None if errors.noise is None else errors.noise.to_dict(),
        "seed": seed,
        "dof_scale": dict(dof_scale) if dof_scale else {},
        "seeding": "SeedSequence([seed, crc32(model), crc32(row), crc32(column)])",
        "vpt": {
            "hubs": {h.name: {"dofs": list(h.dofs), "radius_m": h.radius,
                              "layout": lay.to_dict()} for h, lay in zip(hubs, layouts)},
            "errors": errors.to_dict(),
            "sensor_mass_decoupled": decoupled,
            "mounts_corrected_hz": None if fm is None else {k: v.tolist() for k, v in fm.items()},
            "consistency": _summary(cons, thresholds, reductions),
        },
    }
    if var_vp:  # the noise the reconstructed FRFs carry (the joint's weights and error bars)
        prov[PROPAGATED_NOISE] = _propagated_table(
            [v[:, oi][:, :, ii] for v in var_vp], data, outs, ins)
    frf = FRF(f, data, outs, ins, "receptance", prov, copy=False)
    if not return_result:
        return frf
    raw = FRF(f, H, row_labels, col_labels, "receptance", {"source": "virtual VPT bench",
                                                            "model": bench.name})
    local = {h.name: local_frequencies(true[h.name], h, errors, seed) for h in hubs}
    return VPTResult(frf, raw, cons, reductions, true, thresholds, local, raw_noise=raw_noise,
                     mounts=fm)
