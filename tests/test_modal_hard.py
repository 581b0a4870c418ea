"""Hard modal-identification cases of issue 11 (heavy damping, dense bands, retry), against
exact state-space poles (:mod:`fbslab.modal._cases`). The full acceptance cases are
``benchmarks/modal_fit.py --accept``; the long ones here are marked slow, each with a fast
counterpart that checks the mechanism."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from fbslab.modal import fit
from fbslab.modal._cases import dense_network, twin_chains
from fbslab.modal.lsfd import basis, significance
from fbslab.modal.picker import _split_by_rank, coincident, overlapping
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure


def _cl(f, z, spread=1e-3):
    w = 2 * np.pi * f
    return {"pole": w * (-z + 1j * np.sqrt(1 - z * z)), "frequency_hz": f, "damping_ratio": z,
            "freq_spread": spread}


def _nearest(f_fit, f_true):
    return np.array([int(np.argmin(np.abs(f_fit - f))) for f in f_true])


# ------------------------------------------------------------------ picker mechanisms (fast)
def test_coincident_kinds():
    """One mode cut in two by the clustering (disjoint orders): "split"; two roots of the same
    orders within their scatter (the reducer's 970 Hz double root: 964.47 and 970.03 Hz,
    spreads 4.5e-3 and 3.3e-4): "repeated"; two roots of the same orders 12 spreads apart (the
    10 %-damped pair at 46.19 / 46.80 Hz, spreads 3.4e-4 and 7.5e-4): two poles."""
    a, b = np.arange(14, 31), np.arange(16, 31)
    assert coincident(_cl(46.192, 0.0999, 3.4e-4), _cl(46.803, 0.1026, 7.5e-4), a, b) == ""
    assert coincident(_cl(46.192, 0.0999, 3.4e-4), _cl(46.158, 0.104, 1e-3), a,
                      np.arange(8, 14)) == "split"
    assert coincident(_cl(970.03, 0.0153, 3.3e-4), _cl(964.47, 0.0174, 4.5e-3),
                      np.arange(13, 33), np.arange(18, 33)) == "repeated"
    # the bandwidth bound still applies: a 0.5 % pair at 0.5 % damping is never one pole
    assert coincident(_cl(100.0, 0.005, 1e-2), _cl(100.5, 0.005, 1e-2), a, a) == ""


def test_coincident_paired_over_the_shared_orders():
    """With the members' frequencies the test is paired: a steady separation of 0.37 % with
    a scatter 30x smaller (a close pair at 1 % damping) is two poles, even when one cluster
    also holds poles of the lower orders far from both; two roots that scatter about each
    other (a repeated root under noise) are one."""
    rng = np.random.default_rng(2)
    o = np.arange(50, 69)
    c, d = _cl(64.44, 0.01, 5e-3), _cl(64.68, 0.01, 5e-3)  # the unpaired spreads: merged
    assert coincident(c, d, o, o) == "repeated"
    fc = 64.44 * (1 + 1e-4 * rng.standard_normal(o.size))
    fd = 64.68 * (1 + 1e-4 * rng.standard_normal(o.size))
    o_low = np.concatenate([np.arange(10, 50), o])  # low orders: one pole between the modes
    fd_low = np.concatenate([64.56 * (1 + 3e-3 * rng.standard_normal(40)), fd])
    assert coincident(c, d, o, o_low, fc, fd_low) == ""
    r1 = 970.0 * (1 + 2e-3 * rng.standard_normal(o.size))
    r2 = 970.0 * (1 + 2e-3 * rng.standard_normal(o.size))
    assert coincident(_cl(970.0, 0.015), _cl(970.5, 0.015), o, o, r1, r2) == "repeated"


def test_overlapping_needs_each_within_the_others_half_width():
    a = np.arange(14, 31)
    assert overlapping(_cl(46.192, 0.0999), _cl(46.803, 0.1026), a, a)
    # a broad noise pole (3.8 %) 1.5 % from a 1 % damped mode is not within its half-width
    assert not overlapping(_cl(47.596, 0.0101), _cl(46.875, 0.0383), a, a)
    # too few common orders
    assert not overlapping(_cl(46.192, 0.0999), _cl(46.803, 0.1026), a, np.arange(29, 33))


def test_split_by_rank_gives_the_two_modes():
    """A cluster holding one pole per order at low orders (between the modes) and the two
    modes of a pair from order 50 on: the split medians are the two modes exactly."""
    f1, f2 = 64.44, 64.68
    orders = np.concatenate([np.arange(20, 50), np.repeat(np.arange(50, 69), 2)])
    f = np.concatenate([np.linspace(64.50, 64.64, 30), np.tile([f2, f1], 19)])
    sub = _split_by_rank(np.log(f), orders, 2)
    lo, hi = (np.median(f[sub == k]) for k in (0, 1))
    assert lo == pytest.approx(f1, rel=1e-12) and hi == pytest.approx(f2, rel=1e-12)
    # every order with two roots has one in each sub-cluster
    for o in range(50, 69):
        assert sorted(sub[orders == o]) == [0, 1]


def test_group_significance_equals_the_refit_without_the_group():
    """``significance(groups=...)`` (downdate of one QR) against the refit that drops the
    group's basis columns (exact least squares), on a noise-free 10-DOF network."""
    m = dense_network(10, 0.10, seed=5)
    lam = m.modes().eigenvalues
    lam = lam[lam.imag > 0]
    lam = lam[np.argsort(np.abs(lam))]
    freq = np.linspace(1.0, 170.0, 800)
    H = m.frf(freq, m.labels[:4], m.labels[:2]).data.reshape(freq.size, -1)
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    omega = 2 * np.pi * freq
    groups = [[3, 4], [2], [0, 1, 5]]
    got = significance(lam, omega, Hw, "receptance", True, 2, groups=groups)
    G = basis(lam, omega, "receptance", True, 2)
    M = lam.size
    P = np.concatenate([G.real, G.imag])
    y = np.concatenate([Hw.real, Hw.imag])
    e0 = y - P @ np.linalg.lstsq(P, y, rcond=None)[0]
    for g, s in zip(groups, got):
        keep = np.ones(P.shape[1], bool)
        keep[g + [M + r for r in g]] = False
        e = y - P[:, keep] @ np.linalg.lstsq(P[:, keep], y, rcond=None)[0]
        wr = np.abs(lam[g])
        hw = np.maximum(4 * (-lam[g].real / wr), 0.05)
        win = np.any([(omega >= a * (1 - h)) & (omega <= a * (1 + h)) for a, h in zip(wr, hw)],
                     axis=0)
        rows = np.concatenate([np.flatnonzero(win), freq.size + np.flatnonzero(win)])
        ref = np.sqrt((np.sum(e[rows] ** 2) - np.sum(e0[rows] ** 2)) / np.sum(y[rows] ** 2))
        # both are least-squares residuals of a design of condition ~1e4 (column-scaled)
        assert s == pytest.approx(ref, rel=1e-6)
    # a group carries more than any of its members alone
    single = significance(lam, omega, Hw, "receptance", True, 2)
    assert got[0] > max(single[3], single[4])


def test_partners_keep_an_overlapping_pair_but_not_a_ghost():
    """Exact poles of the 10 %-damped network, noise-free: alone, one mode of the pair 46.19 /
    46.76 Hz carries less than the significance threshold (the other takes its data over);
    as partners both are kept. A ghost (a pole 0.5 % above the 59 Hz mode, no data of its
    own) partnered with that mode is still dropped (below the floor alone)."""
    from fbslab.modal.lsfd import GROUP_SIGNIFICANCE_FLOOR, drop_insignificant

    m = dense_network(10, 0.10, seed=5)
    lam = m.modes().eigenvalues
    lam = np.sort_complex(lam[lam.imag > 0])
    lam = lam[np.argsort(np.abs(lam))]
    fmax = 1.1 * m.modes().natural_frequencies_hz.max()
    freq = (fmax / 1000) * np.arange(1, 1001)
    H = m.frf(freq, m.labels, [m.labels[0], m.labels[5]]).data.reshape(freq.size, -1)
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    omega = 2 * np.pi * freq
    thr = 0.045
    keep0, sig0, _ = drop_insignificant(lam, omega, Hw, thr, "receptance", True, 4)
    assert not keep0[3:5].all()  # without partners one of the pair goes
    partners = [[] for _ in lam]
    partners[3], partners[4] = [4], [3]
    keep, sig, _ = drop_insignificant(lam, omega, Hw, thr, "receptance", True, 4,
                                      partners=partners)
    # (149.5 Hz is insignificant anyway: the upper residual s^0..s^3 takes it, see README)
    assert keep[:8].all() and keep[3:5].all()
    ghost = lam[5] * 1.005
    poles = np.concatenate([lam, [ghost]])
    partners = [[] for _ in poles]
    partners[3], partners[4], partners[5], partners[10] = [4], [3], [10], [5]
    keep, sig, _ = drop_insignificant(poles, omega, Hw, thr, "receptance", True, 4,
                                      partners=partners)
    assert keep[:8].all() and not keep[10]
    assert sig[10] < GROUP_SIGNIFICANCE_FLOOR * thr


# ----------------------------------------------------------------- heavy damping (10 %)
def _heavy(n_lines: int, seed: int):
    m = dense_network(10, 0.10, seed=5)
    fmax = 1.1 * m.modes().natural_frequencies_hz.max()
    freq = (fmax / n_lines) * np.arange(1, n_lines + 1)
    frf = measure(m, freq, m.labels, [m.labels[0], m.labels[5]], noise=RelativeRMSNoise(0.01),
                  seed=seed)
    return m, frf


def test_heavy_damping_close_pair_is_two_modes_fast():
    """10 % damping, 10 modes, 2 references, 1 % noise, 1000 lines: the pair 46.19 / 46.76 Hz
    (1.2 % apart, 0.06 half-widths) is two modes, not one double root; every mode reported
    matches a distinct true mode (no spurious mode), each of the eight modes below 120 Hz is
    found within 1 % in frequency and 15 % in damping."""
    m, frf = _heavy(1000, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf)
    md = m.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    low = fn < 120
    k = _nearest(mm.frequencies_hz, fn[low])
    assert np.unique(k).size == low.sum() == mm.n_modes == 8
    assert np.abs(mm.frequencies_hz[k] / fn[low] - 1).max() < 0.01
    assert np.abs(mm.damping_ratios[k] / zt[low] - 1).max() < 0.15
    assert set(mm.info.multiplicity) == {1}


@pytest.mark.slow  # 2-15 s (machine load)
def test_heavy_damping_acceptance_case():
    """The acceptance case (4000 lines, seed 3): the eight modes below 120 Hz within 0.5 % in
    frequency and 15 % in damping, none spurious, the regenerated FRFs >= 3x closer to the
    truth than the data. (The two modes at 149 / 157 Hz, 5 % apart next to the upper band
    edge, are not resolved: see the README's acceptance table.)"""
    m, frf = _heavy(4000, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf)
    md = m.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    low = fn < 120
    k = _nearest(mm.frequencies_hz, fn[low])
    assert np.unique(k).size == mm.n_modes == 8
    assert np.abs(mm.frequencies_hz[k] / fn[low] - 1).max() < 5e-3
    assert np.abs(mm.damping_ratios[k] / zt[low] - 1).max() < 0.15
    exact = m.frf(frf.freq, frf.outputs, frf.inputs).data
    reg = mm.regenerate(frf.freq, frf.outputs, frf.inputs).data
    assert np.linalg.norm(frf.data - exact) / np.linalg.norm(reg - exact) > 3


# --------------------------------------------------------------------- dense band (30 modes)
@pytest.mark.slow  # 25-200 s (machine load)
@pytest.mark.parametrize("level", [0.01, 0.05])
def test_thirty_modes_three_references(level):
    """30 modes in band (pairs 0.25 % and 0.37 % apart), 3 references: every mode with peak
    SNR >= 10 found (1 % window), none spurious, the regenerated FRFs >= 3x closer to the
    truth than the data."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from modal_fit import peak_snr

    m = dense_network(30, 0.01, seed=7)
    fmax = 1.1 * m.modes().natural_frequencies_hz.max()
    freq = (fmax / 4000) * np.arange(1, 4001)
    frf = measure(m, freq, m.labels, [m.labels[k] for k in (0, 10, 20)],
                  noise=RelativeRMSNoise(level), seed=3)
    snr, exact = peak_snr(m, frf, level)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf)
    fn = m.modes().natural_frequencies_hz
    strong = fn[snr >= 10]
    k = _nearest(mm.frequencies_hz, strong)
    assert np.abs(mm.frequencies_hz[k] / strong - 1).max() < 0.01
    assert np.unique(k).size == strong.size
    matched = {int(np.argmin(np.abs(fn - x))) for x in mm.frequencies_hz
               if np.min(np.abs(fn / x - 1)) < 0.01}
    assert len(matched) == mm.n_modes  # none spurious
    reg = mm.regenerate(frf.freq, frf.outputs, frf.inputs).data
    assert np.linalg.norm(frf.data - exact) / np.linalg.norm(reg - exact) > 3


# ------------------------------------------------------------------------------ retry
def test_retry_order_and_choice_of_the_attempt(monkeypatch):
    """The retry order grows with the suspected extra modes and stays within the cap; the
    retry is returned when it leaves fewer bands unresolved at no higher misfit, with its own
    warnings only; otherwise the first fit (a retry that resolves nothing, e.g. on real data
    whose misfit is model error, is not kept)."""
    import sys
    from types import SimpleNamespace

    fitmod = sys.modules["fbslab.modal.fit"]
    u = [{"suspected_multiplicity": 2, "modes_hz": [1.0], "note": "n"}] * 3
    info = {"max_order": 6, "unresolved": u, "max_order_auto": {"cap": 80}}
    assert fitmod.retry_order(fitmod.FitInfo(**info)) == 6 + 4 * 3 + fitmod.ORDER_MARGIN
    assert fitmod.retry_order(fitmod.FitInfo(**{**info, "max_order_auto": {"cap": 10}})) == 10
    assert fitmod.retry_order(fitmod.FitInfo(**{**info, "max_order": 80,
                                                    "max_order_auto": {"cap": 80}})) == 80
    calls = []

    def once(frf, max_order=None, **kw):
        calls.append(max_order)
        order = 6 if max_order is None else max_order
        bad = order == 6
        unres = [dict(x) for x in u] if bad else []
        for x in unres:
            warnings.warn(f"misfit 7x the estimated noise in 1-2 Hz: {x['note']}", UserWarning,
                          stacklevel=2)
        return SimpleNamespace(info=fitmod.FitInfo(**{"max_order": order, "unresolved": unres,
                                     "misfit_to_noise": 7.0 if bad else 1.0,
                                     "max_order_auto": {"cap": 80} if max_order is None
                                     else None}))

    monkeypatch.setattr(fitmod, "_fit_once", once)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mm = fitmod.fit(None)
    assert calls == [None, 26] and mm.info.retry["kept_order"] == 26
    assert mm.info.max_order_auto == {"cap": 80}
    calls.clear()
    with pytest.warns(UserWarning, match="misfit"):
        fitmod.fit(None, max_order=6)  # an explicit order is never retried
    assert calls == [6]
    # a retry that leaves as many bands unresolved is not kept
    calls.clear()

    def once_no_better(frf, max_order=None, **kw):
        calls.append(max_order)
        unres = [dict(x) for x in u]
        warnings.warn(f"misfit 7x at order {max_order}", UserWarning, stacklevel=2)
        return SimpleNamespace(info=fitmod.FitInfo(**{"max_order": 6 if max_order is None else max_order,
                                     "unresolved": unres, "misfit_to_noise": 3.0 if max_order
                                     else 3.5, "max_order_auto": {"cap": 80}}))

    monkeypatch.setattr(fitmod, "_fit_once", once_no_better)
    with pytest.warns(UserWarning, match="misfit 7x at order None") as rec:
        mm = fitmod.fit(None)
    assert calls == [None, 26] and mm.info.retry["kept_order"] == 6
    assert not any("order 26" in str(r.message) for r in rec)


@pytest.mark.slow  # 2-30 s (machine load)
def test_unresolved_band_is_retried_at_a_higher_order(monkeypatch):
    """An automatic order too low to separate the 0.5 % pairs (forced to 6, one reference):
    the first fit leaves the three pairs unresolved; the retry at a higher order resolves
    them, is kept, and nothing is warned."""
    import sys

    fitmod = sys.modules["fbslab.modal.fit"]
    monkeypatch.setattr(fitmod, "auto_max_order", lambda f, H, n=None: (6, {"cmif_peaks": 3,
                                                                            "cap": 80}))
    twins = twin_chains(3, split=0.005, zeta=0.005)
    freq = frequency_grid(1.0, 600.0, 0.5)
    frf = measure(twins, freq, twins.labels, ["L.x1"], noise=RelativeRMSNoise(0.01), seed=1)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message="misfit")  # nothing left unresolved
        mm = fit(frf, min_orders=2)
    r = mm.info.retry
    assert r["orders"][0] == 6 and r["kept_order"] == r["orders"][1] > 6
    assert r["unresolved_bands"][0] == 3 and r["unresolved_bands"][1] == 0
    assert mm.n_modes == 6 and mm.info.unresolved == []
    fn = twins.modes().natural_frequencies_hz
    k = _nearest(mm.frequencies_hz, fn)
    assert np.abs(mm.frequencies_hz[k] / fn - 1).max() < 5e-4


def test_explicit_order_is_not_retried():
    twins = twin_chains(3, split=0.005, zeta=0.005)
    freq = frequency_grid(1.0, 600.0, 0.25)
    frf = measure(twins, freq, twins.labels, ["L.x1"], noise=RelativeRMSNoise(0.01), seed=1)
    with pytest.warns(UserWarning, match="suspected unresolved"):
        mm = fit(frf, max_order=6, min_orders=2)
    assert mm.info.retry is None and len(mm.info.unresolved) == 3
