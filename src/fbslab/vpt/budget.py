"""The virtual point's error budget and geometric uncertainty, cheap enough for ``fbslab run``.

Two jobs, both on the data of one run:

* :func:`geometric_spread` -- the joint's stiffness and damping when the SAME raw channel/impact
  data are re-reduced with geometries drawn around the nominal one with the stated position and
  orientation standard deviations, each test (A, B, AB) its own as on the bench (:data:`TESTS`;
  first-order Monte Carlo propagation of the believed geometry's uncertainty, JCGM 101:2008
  "GUM Supplement 1", section 7): its standard deviation
  is the geometric part of the joint's error bar, combined with the identification's own (noise)
  standard error in quadrature (independent sources, GUM 5.1.2). In the same draws the sensor
  mounts' resonances are drawn from their stated scatter (nominal geometry,
  :func:`drawn_mounts`): the mounts' part, combined likewise.
* :func:`error_budget` -- each bench error switched on alone, then all together (noise-free,
  with the run's seeds, so each row shows the bias that source alone puts into the chain):
  the coupled-frequency shift, the FRAC of the coupled prediction and the joint's k error.

The cheap path (what makes it fit in the run)
---------------------------------------------
* No modal fit: noise-free data need none. The coupling is that of the reconstructed (raw)
  subsystem FRFs; the coupled natural frequencies are the peaks of a mode indicator
  (:func:`mode_peaks`) on narrow windows around each true coupled mode, compared with the same
  indicator of the truth (the method's own bias cancels).
* Geometric errors alone (rigid hubs, no sensor mass) act on a noise-free measurement as two
  constant 3x3 maps per hub: the VPT of exact data measured with the true geometry and reduced
  with the nominal one is ``Y_vp = P Y Q^T`` on the hub rows and columns, with
  ``P = T_u(nominal) R_u(true)`` and ``Q = T_f(nominal) R_f(true)`` (van der Seijs et al.,
  COMPDYN 2013, eqs. 6-10: ``u = R_u q``, ``q~ = T_u u``; likewise the forces): the exact FRFs
  of the run are reused, no model is solved again (:func:`hub_maps`, :func:`apply_maps`).
* The other sources (local flexibility, and every source together) go through
  :func:`fbslab.vpt.measure_interface`, noise-free.
* The sensor-mass row is not recomputed: the known masses are decoupled exactly
  (tests/test_vpt.py, to round-off), so that source alone changes nothing.
* The joint of each row is identified as in the run (forward fit by default) with the run's
  noise level given (``noise=level``: the same weights as the run's, on noise-free data), so
  its k error is the bias that row's source puts into the run's estimator.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FbslabError, IllConditionedWarning, ValidationError
from ..frf import FRF
from .bench import BenchErrors, perturb_layout, source_rng
from .geometry import Hub, Layout, channel_rows, impact_rows, rms_radius
from .measure import VPTResult, reconstruct
from .transform import reduction

__all__ = ["GEOMETRIC", "hub_maps", "apply_maps", "mode_peaks", "peak_windows",
           "geometric_spread", "GeometricSpread", "error_budget", "geometric_only",
           "drawn_mounts"]

#: The error sources whose uncertainty the engineer can state and propagate (the believed
#: geometry); the others (noise aside) are biases of the bench model.
GEOMETRIC = ("sensor_position", "sensor_orientation", "impact_position", "impact_direction")

#: The tests of a run and the hubs each instruments: the subsystems' and the assembly's. Each
#: test is set up on its own (sensors seated, hammer hits), so the bench draws each test's
#: geometric errors independently, and the propagation must too (:func:`geometric_spread`).
TESTS = (("A", ("A",)), ("B", ("B",)), ("AB", ("A", "B")))


def geometric_only(errors: BenchErrors) -> bool:
    """True when every active source of ``errors`` is geometric (the maps are exact)."""
    return all(s in GEOMETRIC for s in errors.active())


def hub_maps(hub: Hub, nominal: Layout, true: Layout) -> tuple[np.ndarray, np.ndarray]:
    """The 3x3 maps ``P = T_u(nominal) R_u(true)``, ``Q = T_f(nominal) R_f(true)`` of one hub.

    Parameters
    ----------
    hub : Hub
    nominal, true : Layout
        The believed layout (the reduction's) and the layout as tested.

    Returns
    -------
    P, Q : ndarray (3, 3)
        Noise-free, rigid hub, no sensor mass: ``Y_vp = P Y Q^T`` on the hub's (x, y, theta).
    """
    pos, dirs, _ = nominal.channel_geometry()
    tpos, tdirs, _ = true.channel_geometry()
    ipos, idirs = nominal.impact_geometry()
    tipos, tidirs = true.impact_geometry()
    Tu = reduction(channel_rows(pos, dirs), what="sensor", hub=hub.name, length=rms_radius(pos)).T
    Tf = reduction(impact_rows(ipos, idirs), what="impact", hub=hub.name,
                   length=rms_radius(ipos)).T
    return Tu @ channel_rows(tpos, tdirs), Tf @ impact_rows(tipos, tidirs)


def apply_maps(frf: FRF, maps: Mapping[str, tuple[Hub, np.ndarray, np.ndarray]]) -> FRF:
    """``frf`` with each hub's block mapped: rows by ``P``, columns by ``Q`` (:func:`hub_maps`).

    Every hub DOF among the outputs needs the hub's three DOFs among the outputs (likewise
    inputs); other entries are unchanged.

    Parameters
    ----------
    frf : FRF (n_freq, n_out, n_in)
    maps : mapping hub name -> (Hub, P, Q)

    Returns
    -------
    FRF, same axes and labels.
    """
    H = np.array(frf.data, copy=True)
    outs, ins = list(frf.outputs), list(frf.inputs)
    for name, (hub, P, Q) in maps.items():
        for labels, what in ((outs, "outputs"), (ins, "inputs")):
            present = [d in labels for d in hub.dofs]
            if any(present) and not all(present):
                raise ValidationError(f"hub {name}: {what} must hold all of {list(hub.dofs)} or "
                                      "none (the map mixes them)")
        if hub.dofs[0] in outs:
            r = [outs.index(d) for d in hub.dofs]
            H[:, r, :] = np.einsum("ij,fjk->fik", P, H[:, r, :])
        if hub.dofs[0] in ins:
            c = [ins.index(d) for d in hub.dofs]
            H[:, :, c] = np.einsum("fkj,ij->fki", H[:, :, c], Q)
    return FRF(frf.freq, H, outs, ins, frf.quantity, dict(frf.provenance), copy=False)


def peak_windows(modes_hz: np.ndarray, half_width: float = 0.006, n: int = 25) -> np.ndarray:
    """Lines (Hz) of narrow windows around each mode, (n_modes, n): ``f_r (1 + x)``,
    ``x`` in ``[-half_width, half_width]`` (default +-0.6 %, 0.05 % steps: a 0.4 %-damped
    peak's half-power band spans 16 steps)."""
    x = np.linspace(-half_width, half_width, n)
    return np.asarray(modes_hz, float)[:, None] * (1.0 + x[None, :])


def mode_peaks(H: np.ndarray, freq: np.ndarray, windows: Sequence[np.ndarray],
               weights: np.ndarray) -> np.ndarray:
    """Peak frequency (Hz) of the mode indicator ``sum_ij w_ij |H_ij|^2`` in each window.

    Parameters
    ----------
    H : ndarray (n_freq, n_out, n_in)
    freq : ndarray (n_freq,), Hz
    windows : sequence of integer index arrays into ``freq`` (increasing)
    weights : ndarray (n_out, n_in), e.g. the inverse mean square of the truth's entries (so
        that rotations and translations weigh alike)

    Returns
    -------
    ndarray (n_windows,): the window's maximum refined by the vertex of the parabola through
    the log indicator at the three lines around it (the maximum itself on a window's edge).
    """
    ind = np.log(np.einsum("fij,ij->f", np.abs(H) ** 2, weights))
    out = np.empty(len(windows))
    for k, idx in enumerate(windows):
        j = int(np.argmax(ind[idx]))
        if 0 < j < len(idx) - 1:
            y0, y1, y2 = ind[idx[j - 1:j + 2]]
            f0, f1, f2 = freq[idx[j - 1:j + 2]]
            den = y0 - 2 * y1 + y2
            d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
            out[k] = f1 + d * (f2 - f0) / 2
        else:
            out[k] = freq[idx[j]]
    return out


@dataclass(frozen=True)
class GeometricSpread:
    """The joint's parameters re-identified with drawn believed geometries.

    Attributes
    ----------
    k, c : ndarray (n_draws, n_pairs)
        N m/rad (or N/m) and N m s/rad per draw.
    k_std, c_std : ndarray (n_pairs,)
        Their sample standard deviations (ddof=1): the geometric parts of the error bars.
    draws : int
    method : str
        The identification method of the draws.
    failed : int
        Draws whose identification failed (left out).
    flagged : int
        Draws whose identification declared a pair not identifiable (kept; their warnings
        are not repeated).
    """

    k: np.ndarray
    c: np.ndarray
    k_std: np.ndarray
    c_std: np.ndarray
    draws: int
    method: str
    failed: int
    flagged: int = 0
    #: Per draw (n_ok, n_pairs): the one-step inertance estimate of each pair (kg or kg m^2;
    #: the score test's, :func:`fbslab.joint.diagnostics.inertance_score_test`); NaN where
    #: the identification made none (not kc, not forward).
    m: np.ndarray | None = None
    #: Per draw (n_ok, n_pairs): all pairs' inertances estimated together.
    m_all: np.ndarray | None = None
    #: Per draw (n_ok,): the forward fit's residual variance ``s^2`` (NaN: none).
    residual_variance: np.ndarray | None = None
    #: The sensor mounts' part (:func:`geometric_spread`, ``mounts``): per draw (n_ok_m,
    #: n_pairs) k and c re-identified with the nominal geometry and drawn mount resonances,
    #: and their stds (n_pairs,); None when the mounts were not drawn.
    k_mounts: np.ndarray | None = None
    c_mounts: np.ndarray | None = None
    k_std_mounts: np.ndarray | None = None
    c_std_mounts: np.ndarray | None = None


def drawn_mounts(result: VPTResult, hubs: Sequence[Hub], errors: BenchErrors, seed: int,
                 test: str) -> list[np.ndarray] | None:
    """Mount resonances of one draw (Hz, per hub one per sensor): the nominal ones the run
    corrected by (:attr:`VPTResult.mounts`) scattered log-normally with the stated
    ``errors.flexibility_scatter``, from the stream ``"mount_draw.<test>"`` of ``seed`` (each
    test, "A", "B" or "AB", has its own sensors' mounts, as on the bench); None when the run
    did not correct the mounts or no scatter is stated."""
    if result.mounts is None or errors.flexibility_scatter <= 0:
        return None
    out = []
    for h in hubs:
        fm = result.mounts[h.name]
        g = source_rng(seed, f"mount_draw.{test}", h.name).standard_normal(fm.size)
        out.append(fm * np.exp(errors.flexibility_scatter * g))
    return out


def geometric_spread(results: Mapping[str, VPTResult], hubs: Mapping[str, Hub],
                     layouts: Mapping[str, Layout], errors: BenchErrors,
                     pairs: Sequence[tuple[str, str]], *, draws: int = 10, seed: int = 10_000,
                     method: str = "forward", band: tuple[float, float] | None = None,
                     noise_level: float | None = None, decouple_sensor_mass: bool = True,
                     identify: Callable[..., Any] | None = None,
                     mounts: bool = True) -> GeometricSpread:
    """Propagate the stated geometric uncertainty into the joint's parameters.

    The raw channel/impact data of the subsystems (``results["A"]``, ``results["B"]``) and of
    the assembly (``results["AB"]``) are re-reduced (:func:`fbslab.vpt.reconstruct`) with
    ``draws`` believed geometries, each the nominal layout perturbed with the geometric stds
    of ``errors`` (:func:`fbslab.vpt.perturb_layout`, seeds ``seed + j``), and the joint is
    identified again on each: the spread is what the geometry the engineer believes, known
    only to its stated std, does to k and c (first order: the true geometry is one such draw).
    Each test (:data:`TESTS`: A, B and the assembly) gets its own believed geometry
    (``stream="draw.<test>"``): the bench draws each test's errors independently (sensors
    seated and hammer hits per test): a hub's believed error shared by its subsystem test and
    the assembly test partly cancels in the joint's c and adds up in its k. Measured on the
    default bench (seed set 1-3, 100-200 draws; the truth: the scatter over 200 seed sets of
    true geometries at 1e-4 noise): c's geometric std 0.22 % shared, 0.41 % per test, truth
    0.38 +- 0.02 %; k's 0.128 % shared, 0.104 % per test, truth 0.097 +- 0.005 %.

    Parameters
    ----------
    results : mapping "A", "B", "AB" -> VPTResult (``return_result=True``)
    hubs, layouts : mappings "A", "B" -> Hub, nominal Layout
    errors : BenchErrors, the stated stds (only the geometric sources are used)
    pairs : joint DOF pairs (a on hub A, b on hub B)
    draws : number of draws (>= 2)
    method, band : of the identification (:func:`fbslab.joint.identify_joint`)
    noise_level : relative noise level of the data (the identification's weights and noise
        standard errors; None: estimated from the data), used only when the results carry no
        raw noise variance (:attr:`VPTResult.raw_noise`): with it, each re-reduction carries
        the noise it propagates (:func:`fbslab.vpt.transform.propagate_variance`), the weights
        of the run's own identification
    decouple_sensor_mass : remove the sensor masses at the drawn positions
    identify : the identification function (default :func:`fbslab.joint.identify_joint`)
    mounts : when the results were corrected by nominal sensor mounts
        (:attr:`VPTResult.mounts`) and ``errors.flexibility_scatter`` states their scatter, each
        draw ``j`` also re-reduces the raw data with the NOMINAL geometry and the mount
        resonances drawn from that scatter (:func:`drawn_mounts`, seed ``seed + j``) and
        identifies the joint again: the spread of those is the mounts' part of the error bar
        (``k_std_mounts``; first order, independent of the geometry's, GUM 5.1.2)

    Returns
    -------
    GeometricSpread
    """
    if draws < 2:
        raise ValidationError(f"draws: {draws}, need at least 2 to estimate a spread")
    if identify is None:
        from ..joint import identify_joint as identify
    geo = errors.only(*[s for s in GEOMETRIC if s in errors.active()])
    ia, ib = [a for a, _ in pairs], [b for _, b in pairs]
    ks, cs, failed, flagged = [], [], 0, 0
    ms, mas, s2s = [], [], []
    nan = [math.nan] * len(pairs)
    # the run's weights: the propagated noise of each re-reduction when the raw noise is known
    propagated = all(getattr(results[h], "raw_noise", None) is not None for h in ("A", "B", "AB"))
    noise = None if propagated else noise_level
    fixed = {h: results[h].mounts for h in ("A", "B", "AB")}  # the run's (nominal) mounts

    def mounts_of(test: str, names: Sequence[str], drawn: Mapping[str, Any] | None) -> Any:
        if drawn is not None:
            return drawn[test]
        m = fixed[test]
        return None if m is None else [m[h] for h in names]

    def rereduce(lay: Mapping[str, Mapping[str, Layout]], drawn: Mapping[str, Any] | None
                 ) -> Any:
        subs = [reconstruct(results[h].raw, [hubs[h]], [lay[h][h]], consistency=False,
                            decouple_sensor_mass=decouple_sensor_mass,
                            noise_parts=results[h].raw_noise if propagated else None,
                            mounts=mounts_of(h, [h], drawn)).frf.select(d, d)
                for h, d in (("A", ia), ("B", ib))]
        ab = reconstruct(results["AB"].raw, [hubs["A"], hubs["B"]],
                         [lay["AB"]["A"], lay["AB"]["B"]],
                         consistency=False, decouple_sensor_mass=decouple_sensor_mass,
                         noise_parts=results["AB"].raw_noise if propagated else None,
                         mounts=mounts_of("AB", ["A", "B"], drawn)).frf.select(ia + ib, ia + ib)
        with warnings.catch_warnings():  # the verdicts of the draws: counted, not printed
            warnings.simplefilter("ignore", IllConditionedWarning)
            return identify(ab, subs, list(pairs), method=method, band=band, noise=noise)

    nominal = {t: {h: layouts[h] for h in names} for t, names in TESTS}
    draw_mounts = mounts and all(
        drawn_mounts(results[h], [hubs[h]], errors, seed, h) is not None for h in ("A", "B"))
    km, cm = [], []
    for j in range(draws):
        if draw_mounts:  # nominal geometry, drawn mounts
            drawn = {t: drawn_mounts(results[t], [hubs[n] for n in names], errors, seed + j, t)
                     for t, names in TESTS}
            try:
                pm = rereduce(nominal, drawn).to_dict()["pairs"]
                km.append([p["k"] for p in pm])
                cm.append([p["c"] for p in pm])
            except FbslabError:
                pass
        # each test (A, B, AB) its own believed geometry, as the bench draws each test's
        # own (fbslab.vpt.measure_interface: perturb_layout with the test's seed)
        lay = {t: {h: perturb_layout(layouts[h], hubs[h], geo, seed + j, stream=f"draw.{t}")
                   for h in names} for t, names in TESTS}
        try:
            est = rereduce(lay, None)
        except FbslabError:
            failed += 1
            continue
        ps = est.to_dict()["pairs"]
        flagged += any(p.get("identifiable") is False for p in ps)
        ks.append([p["k"] for p in ps])
        cs.append([p["c"] for p in ps])
        verd = getattr(est, "verdicts", None) or []
        ms.append([v.inertance_estimate if v.inertance_estimate is not None else math.nan
                   for v in verd] if verd else nan)
        ad = getattr(est, "adequacy", None)
        mas.append(ad.extra.get("inertance_estimate", nan) if ad is not None else nan)
        s2s.append(ad.residual_variance if ad is not None else math.nan)
    k, c = np.asarray(ks, float), np.asarray(cs, float)
    n_ok = k.shape[0]
    k_std = k.std(axis=0, ddof=1) if n_ok > 1 else np.full(len(pairs), math.nan)
    c_std = c.std(axis=0, ddof=1) if n_ok > 1 else np.full(len(pairs), math.nan)
    shape = (k.shape[0], len(pairs))
    mk = dict(k_mounts=None, c_mounts=None, k_std_mounts=None, c_std_mounts=None)
    if draw_mounts:
        kk, cc = np.asarray(km, float).reshape(-1, len(pairs)), np.asarray(cm, float).reshape(
            -1, len(pairs))
        ok = kk.shape[0] > 1
        mk = dict(k_mounts=kk, c_mounts=cc,
                  k_std_mounts=kk.std(axis=0, ddof=1) if ok else np.full(len(pairs), math.nan),
                  c_std_mounts=cc.std(axis=0, ddof=1) if ok else np.full(len(pairs), math.nan))
    return GeometricSpread(k, c, k_std, c_std, draws, method, failed, flagged,
                           np.asarray(ms, float).reshape(shape),
                           np.asarray(mas, float).reshape(shape),
                           np.asarray(s2s, float).reshape(k.shape[0]), **mk)


def error_budget(benches: Mapping[str, BenchErrors], *, freq: np.ndarray,
                 subsystems: Mapping[str, Any], exact: Mapping[str, FRF],
                 hubs: Mapping[str, Hub], layouts: Mapping[str, Layout],
                 seeds: Mapping[str, int], couplings: Mapping[str, Any],
                 assembly: Any, pairs: Sequence[tuple[str, str]], k_true: Sequence[float],
                 labels: Sequence[str], coupled_inputs: Sequence[str],
                 decouple_sensor_mass: bool = True, method: str = "forward",
                 band: tuple[float, float] | None = None, noise_level: float | None = None,
                 sources: Sequence[str] | None = None,
                 say: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Each bench error alone, then all together, noise-free, through the chain (cheap path).

    Parameters
    ----------
    benches : mapping bench name -> BenchErrors (their noise is ignored: noise-free rows)
    freq : (n_freq,) Hz, the run's lines
    subsystems : "A", "B" -> (LumpedModel, list of input labels)
    exact : "A", "B" -> exact FRF at ``freq`` (all DOFs x inputs, as the run's ``exact``)
    hubs, layouts : "A", "B" -> Hub, nominal Layout
    seeds : "A", "B", "AB" -> the run's seeds (the same drawn errors as the run)
    couplings : coupling name -> (interfaces for :func:`fbslab.coupling.couple`, truth model,
        truth FRF at ``freq`` (labels x coupled_inputs), distinct true modes in band (Hz))
    assembly : the full model of the joint's coupling (Kramer)
    pairs, k_true : the joint's DOF pairs and true stiffnesses
    labels, coupled_inputs : outputs and inputs of the coupled predictions
    decouple_sensor_mass : as the run
    method, band : the rows' joint identification (the run's)
    noise_level : the run's relative noise level, given to the identification (its weights)
    sources : the sources to switch on alone (default: every active one but ``noise`` and
        ``mass_loading``, module docstring)
    say : progress messages

    Returns
    -------
    list of rows (dicts): ``bench``, ``source`` ("all" for every source together),
    ``f_shift_max_pct`` (largest coupled natural-frequency shift, % of the true frequency,
    over every coupling and mode), ``frac_min`` (worst FRAC over every coupled FRF of every
    coupling), ``frac_min_<coupling>``, ``k_error_pct`` (first pair) and ``k_identifiable``
    (its verdict: noise-free data judged with the run's noise level, so a bias shows as a
    misfit), ``path`` ("maps" or "bench"); rows that are the same bench model for two
    benches are computed once (``same_as_above``).
    """
    from .. import compare
    from ..coupling import couple
    from ..joint import identify_joint
    from .measure import measure_interface

    say = say or (lambda message: None)
    ia, ib = [a for a, _ in pairs], [b for _, b in pairs]
    hub_dofs = list(hubs["A"].dofs) + list(hubs["B"].dofs)
    # windows around the true coupled modes of every coupling, on one fine grid
    win = {c: peak_windows(np.asarray(v[3], float)) for c, v in couplings.items()}
    grid = np.unique(np.concatenate([w.ravel() for w in win.values()]))
    win_idx = {c: [np.searchsorted(grid, row) for row in w] for c, w in win.items()}
    exact_g = {n: m.frf(grid, m.labels, ins) for n, (m, ins) in subsystems.items()}
    truth_g, weights, peaks_truth = {}, {}, {}
    for c, (_, tmodel, _, _) in couplings.items():
        tg = tmodel.frf(grid, list(labels), list(coupled_inputs))
        truth_g[c] = tg
        weights[c] = 1.0 / np.maximum((np.abs(tg.data) ** 2).mean(0), np.finfo(float).tiny)
        peaks_truth[c] = mode_peaks(tg.data, grid, win_idx[c], weights[c])
    exact_ab = assembly.frf(freq, hub_dofs, hub_dofs)
    # both grids in one bench measurement (the fine lines fall between the run's)
    both = np.unique(np.concatenate([freq, grid]))
    on_f, on_g = np.searchsorted(both, freq), np.searchsorted(both, grid)

    def measure_rows(errors: BenchErrors) -> tuple[dict[str, FRF], dict[str, FRF], FRF, str]:
        if geometric_only(errors):
            maps = {}
            for n in ("A", "B", "AB"):
                names = ("A", "B") if n == "AB" else (n,)
                maps[n] = {h: (hubs[h], *hub_maps(hubs[h], layouts[h], perturb_layout(
                    layouts[h], hubs[h], errors, int(seeds[n])))) for h in names}
            sub_f = {n: apply_maps(exact[n], maps[n]) for n in ("A", "B")}
            sub_g = {n: apply_maps(exact_g[n], maps[n]) for n in ("A", "B")}
            return sub_f, sub_g, apply_maps(exact_ab, maps["AB"]), "maps"
        sub_f, sub_g = {}, {}
        for n, (m, ins) in subsystems.items():
            h = measure_interface(m, both, m.labels, ins, hubs=[hubs[n]], layouts=[layouts[n]],
                                  errors=errors, seed=int(seeds[n]),
                                  decouple_sensor_mass=decouple_sensor_mass)
            sub_f[n] = FRF(freq, h.data[on_f], h.outputs, h.inputs, copy=False)
            sub_g[n] = FRF(grid, h.data[on_g], h.outputs, h.inputs, copy=False)
        ab = measure_interface(assembly, freq, hub_dofs, hub_dofs, hubs=[hubs["A"], hubs["B"]],
                               layouts=[layouts["A"], layouts["B"]], errors=errors,
                               seed=int(seeds["AB"]), decouple_sensor_mass=decouple_sensor_mass)
        return sub_f, sub_g, ab, "bench"

    def row(errors: BenchErrors) -> dict[str, Any]:
        sub_f, sub_g, ab, path = measure_rows(errors)
        out: dict[str, Any] = {"path": path}
        fracs, shifts = [], []
        for c, (ifaces, _, truth_f, _) in couplings.items():
            pred = couple([sub_f["A"], sub_f["B"]], ifaces, list(labels), list(coupled_inputs))
            fr = float(np.nanmin(compare.frac(pred, truth_f)))
            out[f"frac_min_{c}"] = fr
            fracs.append(fr)
            pg = couple([sub_g["A"], sub_g["B"]], ifaces, list(labels), list(coupled_inputs))
            pk = mode_peaks(pg.data, grid, win_idx[c], weights[c])
            sh = 100 * (pk - peaks_truth[c]) / peaks_truth[c]
            out[f"f_shift_max_pct_{c}"] = float(np.max(np.abs(sh)))
            shifts.append(out[f"f_shift_max_pct_{c}"])
        out["frac_min"] = min(fracs)
        out["f_shift_max_pct"] = max(shifts)
        try:
            with warnings.catch_warnings():  # the verdict is in the row (k_identifiable)
                warnings.simplefilter("ignore", IllConditionedWarning)
                est = identify_joint(ab.select(ia + ib, ia + ib),
                                     [sub_f["A"].select(ia, ia), sub_f["B"].select(ib, ib)],
                                     list(pairs), method=method, band=band, noise=noise_level)
            p0 = est.to_dict()["pairs"][0]
            out["k_error_pct"] = 100 * (p0["k"] - k_true[0]) / k_true[0]
            out["k_identifiable"] = p0.get("identifiable")
        except FbslabError as exc:
            out["k_error_pct"] = math.nan
            out["note"] = f"joint identification failed: {exc}"
        return out

    rows: list[dict[str, Any]] = []
    done: dict[tuple, dict[str, Any]] = {}
    for bench, errors in benches.items():
        errors = errors.replace(noise=None)
        active = errors.active()
        todo = [s for s in (sources or active) if s in active and s != "mass_loading"]
        for src in [*todo, "all"]:
            e = errors if src == "all" else errors.only(src)
            key = _key(e)
            if key not in done:
                say(f"error budget: {bench} bench, {src}")
                done[key] = row(e)
                first = True
            else:
                first = False
            rows.append({"bench": bench, "source": src, **done[key],
                         "same_as_above": not first})
    return rows


def _key(e: BenchErrors) -> tuple:
    d = e.to_dict()
    return tuple((k, str(v)) for k, v in sorted(d.items()))
