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
from .bench import BenchErrors, bench_model, local_frequencies, perturb_layout
from .geometry import Hub, Layout, channel_rows, impact_rows, rms_radius
from .transform import (
    CHI_THRESHOLD,
    Consistency,
    Reduction,
    consistency,
    consistency_threshold,
    decouple_mass,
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
    """

    frf: FRF
    raw: FRF
    consistency: dict[str, dict[str, Consistency]]
    reductions: dict[str, dict[str, Reduction]]
    true_layouts: dict[str, Layout]
    thresholds: dict[str, dict[str, float]]
    local_hz: dict[str, np.ndarray] = field(default_factory=dict)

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


def _reconstruct(H: np.ndarray, f: np.ndarray, hubs: Sequence[Hub], layouts: Sequence[Layout],
                 nd_o: int, nd_i: int, var: np.ndarray | None, level: float, decoupled: bool,
                 with_consistency: bool = True):
    """Steps 4-6 on raw data H (rows: channels per hub, then nd_o direct outputs; columns:
    impacts per hub, then nd_i direct inputs). Returns (Y_vp, consistency, reductions,
    thresholds); Y_vp rows/columns: the hub DOFs (3 per hub), then the direct ones."""
    n_rows, n_cols = H.shape[1], H.shape[2]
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
    if decoupled:  # the known sensor masses (nominal positions) on each hub's virtual DOFs
        Ms = np.zeros((n_h, n_h))
        for hk, lay in enumerate(layouts):
            pos = np.array([s.position for s in lay.sensors])
            m = np.array([s.mass for s in lay.sensors])
            Ms[3 * hk:3 * hk + 3, 3 * hk:3 * hk + 3] = sensor_mass_matrix(pos, m)
        idx = np.arange(n_h)
        Yvp = decouple_mass(Yvp, 2 * np.pi * f, idx, idx, Ms)
    return Yvp, cons, reductions, thresholds


def reconstruct(raw: FRF, hubs: Sequence[Hub], layouts: Sequence[Layout], *,
                variance: np.ndarray | None = None, noise_level: float = 0.0,
                decouple_sensor_mass: bool = False, consistency: bool = True) -> VPTResult:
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
    Yvp, cons, reds, thr = _reconstruct(raw.data, raw.freq, hubs, layouts, len(direct_out),
                                        len(direct_in), variance, noise_level,
                                        decouple_sensor_mass, consistency)
    hub_dofs = [d for h in hubs for d in h.dofs]
    frf = FRF(raw.freq, Yvp, hub_dofs + direct_out, hub_dofs + direct_in, "receptance",
              {"source": "virtual point transformation", "from": raw.provenance,
               "sensor_mass_decoupled": bool(decouple_sensor_mass),
               "consistency": _summary(cons, thr, reds)}, copy=False)
    return VPTResult(frf, raw, cons, reds, {h.name: lay for h, lay in zip(hubs, layouts)}, thr)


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
        H = H + sigma * unit
        var = sigma**2
    else:
        var = None

    # 4-6. VPT with the nominal geometry, consistency, mass decoupling ------------------
    decoupled = bool(decouple_sensor_mass and (errors.mass_loading or flex))
    Yvp, cons, reductions, thresholds = _reconstruct(
        H, f, hubs, layouts, len(direct_out), len(direct_in), var, _noise_level(errors), decoupled)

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
            "consistency": _summary(cons, thresholds, reductions),
        },
    }
    frf = FRF(f, data, outs, ins, "receptance", prov, copy=False)
    if not return_result:
        return frf
    raw = FRF(f, H, row_labels, col_labels, "receptance", {"source": "virtual VPT bench",
                                                            "model": bench.name})
    local = {h.name: local_frequencies(true[h.name], h, errors, seed) for h in hubs}
    return VPTResult(frf, raw, cons, reductions, true, thresholds, local)
