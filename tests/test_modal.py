"""Modal fitting against exact lumped-model ground truth, and the sdypy-EMA pitfalls.

Ground truth: ``LumpedModel.modes()`` (state-space eigenvalues, mass-normalised shapes) and
``LumpedModel.frf`` (direct inversion). The 10-DOF network has modal (proportional) damping
of 1.5 %, modes 144-2093 Hz, and is measured on 1 Hz lines.
"""

import inspect
import json
import warnings

import numpy as np
import pytest

from fbslab import FRF, Joint, LumpedModel, assemble
from fbslab.errors import FitError, LabelError, ValidationError
from fbslab.modal import ModalModel, PickerOptions, check_grid, fit, fit_each_reference, lscf_poles
from fbslab.modal.lsfd import ema_constants, lsfd, pseudo_pole_test, pseudo_poles
from fbslab.models import random_network, spring_network
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

try:  # the reducer model is written by the lead; its tests run once it exists
    from fbslab.models import reducer
except ImportError:  # pragma: no cover
    reducer = None

needs_reducer = pytest.mark.skipif(reducer is None, reason="fbslab.models.reducer not available")

ZETA = 0.015
FREQ = frequency_grid(1.0, 2500.0, 1.0)
INPUTS = ["N.x1", "N.x4"]


def network(n: int = 10, zeta: float = ZETA) -> LumpedModel:
    """Grounded chain of 10 masses with three cross springs; modal damping ``zeta``."""
    ks = 4e7 * (1 + 0.5 * np.sin(np.arange(n)))
    springs = [(k, k + 1, ks[k]) for k in range(n - 1)] + [(0, 5, 1e7), (2, 8, 2e7), (3, 9, 1.5e7)]
    return spring_network(np.linspace(1.0, 2.0, n), springs, ground=[(0, 2e7)],
                          damping_ratio=zeta, labels=[f"N.x{k + 1}" for k in range(n)],
                          name="net")


def true_poles(model: LumpedModel) -> np.ndarray:
    lam = model.modes().eigenvalues
    return lam[lam.imag > 0]


def rms(x):
    return float(np.sqrt(np.mean(np.abs(x) ** 2)))


@pytest.fixture(scope="module")
def net():
    return network()


@pytest.fixture(scope="module")
def clean_fit(net):
    frf = measure(net, FREQ, inputs=INPUTS)
    return frf, fit(frf)


@pytest.fixture(scope="module")
def noisy_fit(net):
    frf = measure(net, FREQ, inputs=INPUTS, noise=RelativeRMSNoise(0.01), seed=1)
    return frf, fit(frf)


# ============================================================================ noise-free
def test_noise_free_network_poles_and_regeneration_to_round_off(net, clean_fit):
    frf, mm = clean_fit
    lam = true_poles(net)
    assert mm.n_modes == lam.size == 10
    np.testing.assert_allclose(mm.poles, lam, rtol=1e-6)
    np.testing.assert_allclose(mm.frequencies_hz, net.modes().natural_frequencies_hz, rtol=1e-6)
    np.testing.assert_allclose(mm.damping_ratios, ZETA, rtol=1e-6)
    exact = net.frf(FREQ, frf.outputs, frf.inputs).data
    reg = mm.regenerate(FREQ)
    assert np.abs(reg.data - exact).max() < 1e-6 * np.abs(exact).max()
    assert reg.outputs == frf.outputs and reg.inputs == frf.inputs
    assert mm.stabilisation.rejected == [] or all(r["reason"] for r in mm.stabilisation.rejected)


def test_noise_free_shapes_are_mass_normalised(net, clean_fit):
    """Pitfall: sdypy-EMA's ``phi`` (A / sqrt(A_dp)) is scaled to unit modal A, not mass-
    normalised: ours undo ``sqrt(2 i omega_d)`` and match ``normal_modes`` (phi^T M phi = 1)."""
    _, mm = clean_fit
    _, phi = net.normal_modes()
    idx = net.index(mm.dofs)
    ref = phi[idx]
    got = mm.real_shapes
    sign = np.sign(np.real(np.sum(got * ref, axis=0)))
    np.testing.assert_allclose(got * sign, ref, rtol=0, atol=1e-6 * np.abs(ref).max())
    # residues are psi_j psi_k (reciprocity): any entry from two shapes
    R = mm.residues[net.index(["N.x7"])[0], 1]  # (x7, x4)
    np.testing.assert_allclose(R, mm.shapes[6] * mm.shapes[3], rtol=1e-6)


def test_unmeasured_and_reciprocal_entries(net, clean_fit):
    frf, mm = clean_fit
    assert mm.entry_source("N.x7", "N.x1") == "measured"
    assert mm.entry_source("N.x1", "N.x7") == "reciprocal"
    assert mm.entry_source("N.x2", "N.x7") == "shapes"
    reg = mm.regenerate(FREQ, outputs=["N.x1", "N.x2"], inputs=["N.x7", "N.x9"])
    exact = net.frf(FREQ, ["N.x1", "N.x2"], ["N.x7", "N.x9"]).data
    # every mode of this grounded network is in the band: shapes alone are exact here
    assert np.abs(reg.data - exact).max() < 1e-6 * np.abs(exact).max()
    np.testing.assert_allclose(reg.data[:, 0, 0], frf.block(["N.x7"], ["N.x1"])[:, 0, 0],
                               rtol=1e-6, atol=1e-6 * np.abs(exact).max())
    assert reg.provenance["entries"] == {"measured": 0, "reciprocal": 2, "shapes": 2}
    with pytest.raises(LabelError, match="N.x99"):
        mm.regenerate(FREQ, outputs=["N.x99"])


def test_own_lsfd_agrees_with_sdypy_get_constants(net, noisy_fit):
    """Pitfall: ``Model.__init__`` keeps ``frf[:, :argmin|f - upper|]`` (drops the line at
    ``upper``) and ``get_constants`` masks ``[lower_ind, upper_ind)`` (drops ``f_upper``).
    With the sacrificial lines, sdypy's LSFD uses exactly the band: it matches our own LSFD
    over all band lines to round-off, on noisy data where one line more or less shows."""
    import importlib

    from sdypy import EMA

    fit_module = importlib.import_module("fbslab.modal.fit")  # (fbslab.modal.fit: the function)
    frf, mm = noisy_fit
    assert mm.info.lsfd_sdypy_vs_own is None  # the cross-check is off by default
    try:  # the residues of the fit against sdypy-EMA's get_constants, on request
        fit_module.SDYPY_LSFD_CHECK = True
        mc = fit(frf)
    finally:
        fit_module.SDYPY_LSFD_CHECK = False
    assert mc.info.lsfd_sdypy_vs_own < 1e-9
    np.testing.assert_array_equal(mc.poles, mm.poles)
    np.testing.assert_array_equal(mc.residues, mm.residues)
    f = FREQ[:200]
    H = frf.data[:200].reshape(200, -1)
    m = EMA.Model(H.T, f, lower=f[0], upper=f[-1], pol_order_high=2, frf_form="receptance")
    assert m.freq[-1] == f[-2]  # the pitfall itself
    R1, LR1, UR1 = ema_constants(f, H, mm.poles[:1])
    R2, LR2, UR2, _ = lsfd(mm.poles[:1], 2 * np.pi * f, H)
    np.testing.assert_allclose(R1, R2, rtol=1e-9)
    R3, _, _, _ = lsfd(mm.poles[:1], 2 * np.pi * f[:-1], H[:-1])  # one line less
    assert np.abs(R3 - R2).max() > 1e-6 * np.abs(R2).max()


@pytest.mark.parametrize("quantity", ["mobility", "accelerance"])
def test_mobility_and_accelerance_fitted_as_given(net, quantity):
    freq = FREQ  # all modes in the band: the pole-residue model is exact
    frf = measure(net, freq, inputs=INPUTS, quantity=quantity)
    mm = fit(frf)
    np.testing.assert_allclose(mm.poles, true_poles(net), rtol=1e-6)
    exact = net.frf(freq, frf.outputs, INPUTS).data
    reg = mm.regenerate(freq)  # receptance from a model fitted to mobility/accelerance
    assert np.abs(reg.data - exact).max() < 1e-6 * np.abs(exact).max()
    back = mm.regenerate(freq, quantity=quantity)
    assert np.abs(back.data - frf.data).max() < 1e-6 * np.abs(frf.data).max()


# ============================================================================ 1 % noise
def _noisy_figures(model, frf, mm, band):
    md = model.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    sel = (fn > band[0]) & (fn < band[1])
    exact = model.frf(frf.freq, frf.outputs, frf.inputs).data
    reg = mm.regenerate(frf.freq).data
    b = (frf.freq >= band[0]) & (frf.freq <= band[1])
    return (fn[sel], zt[sel], rms((frf.data - exact)[b]) / rms((reg - exact)[b]))


def test_one_percent_noise_network(net, noisy_fit):
    frf, mm = noisy_fit
    fn, zt, gain = _noisy_figures(net, frf, mm, (1.0, 2500.0))
    assert mm.n_modes == fn.size == 10  # every mode found, none spurious
    np.testing.assert_allclose(mm.frequencies_hz, fn, rtol=5e-3)
    np.testing.assert_allclose(mm.damping_ratios, zt, rtol=0.15)
    assert gain >= 3.0, f"regenerated FRF only {gain:.2f}x closer to the truth than the input"


def test_pitfall_lscf_damping_biased_low_under_noise(net, noisy_fit):
    """Pitfall: sdypy-EMA's LSCF damping comes out biased low under noise; the output-error
    refinement removes the bias (the pLSCF, default with two references, is not biased low
    here: its mean damping error is +3 %)."""
    frf, _ = noisy_fit
    mm = fit(frf, estimator="lscf")
    lscf = np.array([complex(*p) for p in mm.info.lscf_poles])
    lscf = lscf[np.argsort(np.abs(lscf))]
    z_lscf = -lscf.real / np.abs(lscf)
    err_lscf = z_lscf / ZETA - 1
    err_fit = mm.damping_ratios / ZETA - 1
    assert np.mean(err_lscf) < -0.01 and np.mean(err_lscf < 0) >= 0.8  # biased low
    assert abs(np.mean(err_fit)) < 0.01
    assert np.abs(err_fit).max() < 0.5 * np.abs(err_lscf).max()


@needs_reducer
@pytest.mark.slow  # 5-10 s each
@pytest.mark.parametrize("side", ["A", "B"])
def test_reducer_subsystems_noise_free_and_one_percent(side):
    A, B = reducer.subsystems()
    S = A if side == "A" else B
    inputs = ["A.x1", "A.x2", "A.theta22"] if side == "A" else ["B.x4", "B.x3", "B.theta31"]
    freq = frequency_grid(100.0, 3500.0, 1.0)
    md = S.modes()
    lam = true_poles(S)
    lam = lam[np.abs(lam) < 2 * np.pi * 3500]  # the ~34 kHz coupling mode is above the band
    # noise-free: poles and regeneration to 1e-6; the free torsional rigid-body mode is the
    # lower residual
    clean = measure(S, freq, inputs=inputs)
    mm = fit(clean)
    np.testing.assert_allclose(mm.poles, lam, rtol=1e-6)
    exact = S.frf(freq, clean.outputs, clean.inputs).data
    assert np.abs(mm.regenerate(freq).data - exact).max() < 1e-6 * np.abs(exact).max()
    rb = md.rigid[S.index(clean.outputs)] @ md.rigid[S.index(clean.inputs)].T
    np.testing.assert_allclose(mm.lower_residual, rb, rtol=0, atol=1e-5 * np.abs(rb).max())
    # 1 % noise
    frf = measure(S, freq, inputs=inputs, noise=RelativeRMSNoise(0.01), seed=21)
    mm = fit(frf)
    fn, zt, gain = _noisy_figures(S, frf, mm, (100.0, 3500.0))
    assert mm.n_modes == fn.size == 6
    np.testing.assert_allclose(mm.frequencies_hz, fn, rtol=5e-3)
    np.testing.assert_allclose(mm.damping_ratios, zt, rtol=0.15)
    assert gain >= 3.0, f"regenerated FRF only {gain:.2f}x closer to the truth than the input"


@needs_reducer
def test_reducer_unmeasured_entries_miss_the_residual_terms():
    """Entries regenerated from shapes alone lack -LR/w^2 (here: the rigid-body mode) and UR."""
    A, _ = reducer.subsystems()
    freq = frequency_grid(100.0, 3500.0, 1.0)
    frf = measure(A, freq, inputs=["A.x1", "A.x2", "A.theta22"])
    mm = fit(frf)
    a, b = "A.theta11", "A.theta12"  # neither measured nor reciprocal to a measured entry
    assert mm.entry_source(a, b) == "shapes"
    reg = mm.regenerate(freq, [a], [b]).data[:, 0, 0]
    exact = A.frf(freq, [a], [b]).data[:, 0, 0]
    rb = (A.modes().rigid[A.index([a])] @ A.modes().rigid[A.index([b])].T)[0, 0]
    miss = exact - reg
    # at the low end the error is the rigid-body mass line -phi_a phi_b / w^2
    w = 2 * np.pi * freq
    np.testing.assert_allclose(miss[:20], -rb / w[:20] ** 2, rtol=0.05)
    assert np.abs(miss[:20]).min() > 0.1 * np.abs(exact[:20]).min()


# ============================================================================ pitfalls
def test_pitfall_model_is_single_reference_combined_fit_has_consistent_poles(net):
    """Pitfall: ``EMA.Model`` takes (n_locations, n_freq): a 3-D (n_out, n_in, n_freq) block is
    refused. We stack the references as extra outputs: one denominator, consistent poles."""
    from sdypy import EMA

    freq = frequency_grid(1.0, 1300.0, 1.0)
    frf = measure(net, freq, inputs=INPUTS, noise=RelativeRMSNoise(0.01), seed=3)
    with pytest.raises((ValueError, IndexError)):
        m = EMA.Model(np.transpose(frf.data, (1, 2, 0)), freq, lower=1, upper=1300,
                      pol_order_high=4, frf_form="receptance")
        m.get_poles(show_progress=False)
    combined = fit(frf, max_order=20)
    each = fit_each_reference(frf, max_order=20)
    assert set(each) == set(INPUTS)
    assert combined.residues.shape[:2] == (10, 2)
    for mm in each.values():  # each column alone: the same modes, slightly different poles
        assert mm.n_modes == combined.n_modes
        np.testing.assert_allclose(mm.frequencies_hz, combined.frequencies_hz, rtol=2e-3)
        assert not np.allclose(mm.poles, combined.poles, rtol=1e-9)


def test_pitfall_select_poles_is_a_gui_and_fit_needs_no_human(net, monkeypatch):
    """Pitfall: ``select_poles`` opens a Tk/Qt window; ``select_closest_poles`` needs the
    frequencies from a human. ``fit`` must use neither."""
    from sdypy import EMA

    src = inspect.getsource(EMA.Model.select_poles)
    assert "tk.Tk()" in src or "select_poles_qt" in src

    def forbidden(*a, **k):
        raise AssertionError("fit used an interactive/human-in-the-loop sdypy-EMA picker")

    monkeypatch.setattr(EMA.Model, "select_poles", forbidden)
    monkeypatch.setattr(EMA.Model, "select_closest_poles", forbidden)
    freq = frequency_grid(1.0, 800.0, 1.0)
    mm = fit(measure(net, freq, inputs=["N.x1"]), max_order=16)
    assert mm.n_modes == 3


def test_pitfall_select_closest_poles_off_by_one_and_silent_spurious_pick(net, clean_fit):
    """Pitfall: sdypy-EMA's ``select_closest_poles`` reports ``nat_freq`` from stability-matrix
    column c (model order c + 1) but stores ``pole_ind = [c, j]``, so ``get_constants`` uses a
    pole of the previous order; and asked for a frequency with no mode it silently returns the
    nearest stable pole of another mode. Our picker uses one pole per mode for everything and
    reports what it rejects."""
    from sdypy import EMA

    frf, mm = clean_fit
    H = frf.data[:, :, 0]
    m = EMA.Model(H.T, FREQ, lower=10, upper=2500, pol_order_high=30, frf_form="receptance")
    m.get_poles(show_progress=False)
    fn = net.modes().natural_frequencies_hz
    m.select_closest_poles(list(fn) + [354.0], f_window=20)
    used = np.array([m.all_poles[i][j] for i, j in m.pole_ind])
    f_used, z_used = EMA.complex_freq_to_freq_and_damp(used)
    # off by one: the reported frequency is a pole of order pole_ind[0] + 1, not of pole_ind[0]
    k = np.argmax(np.abs(f_used - m.nat_freq))
    i = m.pole_ind[k, 0]
    assert np.min(np.abs(m.pole_freq[i + 1] - m.nat_freq[k])) < 1e-9 * m.nat_freq[k]
    assert np.abs(f_used[k] - m.nat_freq[k]) > 1e-6 * m.nat_freq[k]
    # silent spurious pick: 354 Hz has no mode, yet a pole is returned, 40 % away
    assert abs(m.nat_freq[-1] - 354.0) > 0.2 * 354.0
    # ours: reported parameters are exactly the poles used for the residues
    np.testing.assert_allclose(mm.frequencies_hz, np.abs(mm.poles) / (2 * np.pi), rtol=1e-15)
    table = mm.table()
    np.testing.assert_allclose(table["frequency_hz"], mm.frequencies_hz, rtol=1e-15)


def test_pitfall_rigid_body_mode_is_no_pole_lower_residual_carries_it():
    """Pitfall: a 0 Hz rigid-body mode cannot be fitted. Its receptance -phi phi^T/w^2 is a
    double pole at s = 0: LSCF returns meaningless poles near 0 Hz, sdypy's LSFD with the band
    starting at 0 Hz divides by zero (LinAlgError / non-finite), and without the lower residual
    the fit is wrong. Ours: band above 0 Hz, lower residual = phi_rb phi_rb^T."""
    from sdypy import EMA

    M = np.diag([1.0, 2.0, 1.5])
    K = 1e7 * np.array([[1, -1, 0], [-1, 2, -1], [0, -1, 1.0]])
    free = LumpedModel(["F.a", "F.b", "F.c"], M, K, 1e-5 * K, name="free")
    freq = frequency_grid(1.0, 1499.0, 1.0)
    frf = measure(free, freq, inputs=["F.a"])
    H = frf.data[:, :, 0]
    m = EMA.Model(H.T, freq, lower=0.0, upper=1499.0, pol_order_high=10, frf_form="receptance")
    m.get_poles(show_progress=False)
    f_low, z_low = EMA.complex_freq_to_freq_and_damp(m.all_poles[-1])
    near0 = np.abs(f_low) < 5.0
    assert np.any(near0) and not np.any((z_low[near0] > 0) & (z_low[near0] < 0.2))
    lam = true_poles(free)
    holder = type("P", (), {"all_poles": [lam], "pole_ind": [[0, 0], [0, 1]]})()
    try:
        with np.errstate(all="ignore"):
            m.get_constants(whose_poles=holder, f_upper=m.freq[-1])
        broken = not np.all(np.isfinite(m.A))
    except np.linalg.LinAlgError:
        broken = True
    assert broken
    rb = free.modes().rigid @ free.modes().rigid[:1].T  # (3, 1)
    mm = fit(frf, band=(0.0, 1499.0), max_order=10)  # the 0 Hz edge is never used
    np.testing.assert_allclose(mm.poles, lam, rtol=1e-6)
    np.testing.assert_allclose(mm.lower_residual, rb, rtol=1e-6)
    exact = frf.data
    assert np.abs(mm.regenerate(freq).data - exact).max() < 1e-6 * np.abs(exact).max()
    with warnings.catch_warnings():  # the wrong model may also push poles to their bounds
        warnings.simplefilter("ignore", UserWarning)
        try:
            no_lr = fit(frf, max_order=10, lower_residual=False)
        except FitError as exc:  # poles on their bounds are never reported as modes
            assert "no stable mode left" in str(exc)
        else:
            assert np.abs(no_lr.regenerate(freq).data - exact).max() > 0.1 * np.abs(exact).max()


def test_pitfall_lscf_assumes_lines_at_multiples_of_df(net):
    """Pitfall: ``get_poles`` pads from 0 Hz with ``arange(0, f[0], df)`` and takes line k as
    k df: an axis offset by half a line shifts the poles silently. We refuse such axes."""
    from sdypy import EMA

    freq = np.arange(0.5, 1300.0, 1.0)
    frf = measure(net, freq, inputs=["N.x1"])
    m = EMA.Model(frf.data[:, :, 0].T, freq, lower=10, upper=1299.5, pol_order_high=20,
                  frf_form="receptance")
    m.get_poles(show_progress=False)
    f, _ = EMA.complex_freq_to_freq_and_damp(m.all_poles[-1])
    fn = net.modes().natural_frequencies_hz
    err = max(np.min(np.abs(f - x)) / x for x in fn[fn < 1200])
    assert err > 1e-3  # shifted
    with pytest.raises(FitError, match="multiples of df"):
        fit(frf)
    with pytest.raises(FitError, match="uniformly spaced"):
        check_grid(np.array([1.0, 2.0, 3.0, 4.5]))


def test_pitfall_narrow_band_far_from_zero_needs_zoom(net):
    """Pitfall: sdypy's z-domain LSCF spans [0, fmax]; on a band far from 0 Hz the data cover a
    short arc and high orders lose the modes even without noise. We zoom (shift the band down,
    shift the poles back)."""
    freq = frequency_grid(1300.0, 1800.0, 1.0)
    frf = measure(net, freq, inputs=INPUTS)
    Hw = frf.data.reshape(freq.size, -1)
    Hw = Hw / np.sqrt(np.mean(np.abs(Hw) ** 2, axis=0))
    fn = net.modes().natural_frequencies_hz
    fn = fn[(fn > 1300) & (fn < 1800)]

    def worst(lp, order):
        s = lp.order == order
        return max(np.min(np.abs(lp.frequency_hz[s] - x) / x
                          + 10 * (np.abs(lp.damping[s] / ZETA - 1) > 0.3)) for x in fn)

    plain = lscf_poles(freq, Hw, 16, zoom=False)
    zoomed = lscf_poles(freq, Hw, 16, zoom=True)
    assert worst(plain, 16) > 1e-2
    assert worst(zoomed, 16) < 1e-5
    mm = fit(frf)
    assert mm.n_modes == 3
    np.testing.assert_allclose(mm.frequencies_hz, fn, rtol=1e-4)


# ============================================================================ picker
def test_n_modes_keeps_the_modes_that_explain_most_and_reports_the_rest(net, noisy_fit):
    frf, full = noisy_fit
    mm = fit(frf, n_modes=4)
    assert mm.n_modes == 4
    reasons = [r["reason"] for r in mm.stabilisation.rejected]
    assert sum("n_modes" in r for r in reasons) == 6
    picked = mm.stabilisation.picked_clusters
    dropped = [c for c in mm.stabilisation.clusters if "n_modes" in c.reason]
    # ranked by their evidence in the data (RSS drop in noise variances), not by population
    assert min(c.evidence for c in picked) >= max(c.evidence for c in dropped)
    ev_full = dict(zip(np.round(full.frequencies_hz), full.info.evidence))
    top4 = sorted(ev_full, key=ev_full.get)[-4:]
    np.testing.assert_allclose(np.sort(np.round(mm.frequencies_hz)), np.sort(top4))
    # the others stay in the model as residual poles: the fit is as good as the full one
    assert mm.info.relative_rms_misfit < 1.05 * full.info.relative_rms_misfit
    with pytest.raises(FitError, match="11 asked"):
        fit(frf, n_modes=11)


def test_rejected_candidates_are_reported_not_picked(net):
    """A weakly excited mode seen over too few orders is rejected with its reason."""
    frf = measure(net, FREQ, inputs=["N.x1"], noise=RelativeRMSNoise(0.01), seed=2)
    mm = fit(frf, min_orders=12)
    rejected = mm.stabilisation.rejected
    assert rejected and all("orders" in r["reason"] for r in rejected)
    fn = net.modes().natural_frequencies_hz
    for f in mm.frequencies_hz:  # everything picked is a true mode
        assert np.min(np.abs(fn - f) / fn) < 5e-3
    json.dumps(mm.to_dict())


def test_stricter_shape_test_changes_statuses(noisy_fit):
    frf, mm = noisy_fit
    st = mm.stabilisation
    assert set(np.unique(st.status)) <= {0, 1, 2, 3, 4}
    assert np.all(np.isnan(st.mac[st.order == 1]))
    strict = fit(frf, min_mac=0.99999, max_order=20)
    assert np.sum(strict.stabilisation.status == 4) < np.sum(st.status[st.order <= 20] == 4)


# ============================================================================ model API
def test_modal_model_table_dict_and_zero_hz(noisy_fit):
    frf, mm = noisy_fit
    t = mm.table()
    assert list(t.columns[:3]) == ["frequency_hz", "damping_ratio", "damped_frequency_hz"]
    assert len(t) == mm.n_modes
    d = json.loads(json.dumps(mm.to_dict()))
    assert len(d["modes"]) == mm.n_modes
    with pytest.raises(ValidationError, match="0 Hz"):
        mm.regenerate(np.array([0.0, 1.0, 2.0]))
    acc = mm.regenerate(np.array([0.0, 1.0]), quantity="accelerance")
    assert np.all(np.isfinite(acc.data))
    assert "10 outputs x 2 inputs" in repr(mm)


def test_no_driving_point_no_shapes_only_measured_entries(net):
    freq = frequency_grid(1.0, 800.0, 1.0)
    frf = measure(net, freq, outputs=["N.x2", "N.x3"], inputs=["N.x1"])
    mm = fit(frf, max_order=16)
    assert mm.shapes is None and mm.real_shapes is None
    assert mm.regenerate(freq).shape == (freq.size, 2, 1)
    with pytest.raises(FitError, match="driving point"):
        mm.regenerate(freq, outputs=["N.x2"], inputs=["N.x3"])


def test_modal_model_validates_its_arrays():
    with pytest.raises(ValidationError, match="residues"):
        ModalModel(poles=[-1 + 10j], residues=np.zeros((2, 1, 2)), lower_residual=np.zeros((2, 1)),
                   upper_residual=np.zeros((2, 1)), outputs=["a", "b"], inputs=["a"],
                   band=(1, 2))
    with pytest.raises(ValidationError, match="poles"):
        ModalModel(poles=[1 + 10j], residues=np.zeros((1, 1, 1)), lower_residual=np.zeros((1, 1)),
                   upper_residual=np.zeros((1, 1)), outputs=["a"], inputs=["a"], band=(1, 2))


# ============================================================================ bad input
def test_fit_refuses_bad_input(net):
    frf = measure(net, frequency_grid(1.0, 800.0, 1.0), inputs=["N.x1"])
    with pytest.raises(ValidationError, match="expected an FRF"):
        fit(frf.data)
    with pytest.raises(ValidationError, match="inverted"):
        fit(frf, band=(500.0, 100.0))
    with pytest.raises(ValidationError, match="outside the data"):
        fit(frf, band=(900.0, 1000.0))
    with pytest.raises(FitError, match="holds 11 line"):
        fit(frf, band=(100.0, 110.0))
    with pytest.raises(ValidationError, match="n_modes"):
        fit(frf, n_modes=0)
    with pytest.raises(ValidationError, match="unknown fit option 'tolerance'"):
        fit(frf, tolerance=0.1)
    with pytest.raises(ValidationError, match="min_mac"):
        fit(frf, options=PickerOptions(min_mac=2.0))
    zero = frf.with_data(np.concatenate([frf.data[:, :1] * 0, frf.data[:, 1:]], axis=1))
    with pytest.raises(FitError, match="identically zero"):
        fit(zero)
    bad = FRF(np.r_[frf.freq[:100], frf.freq[101:]], np.delete(frf.data, 100, axis=0),
              frf.outputs, frf.inputs)
    with pytest.raises(FitError, match="uniformly spaced"):
        fit(bad)


# ============================================================ lightly damped, ghosts, pseudo-poles
def _match(f, fn):
    """Indices of the true frequencies ``fn`` nearest to each fitted ``f``."""
    return np.array([int(np.argmin(np.abs(fn - x))) for x in f], int)


def test_lightly_damped_random_network_at_quarter_hz():
    # 12-DOF random network (fbslab.models.random_network, seed 2), non-proportional damping 0.19-2.2 %:
    # at df = 0.25 Hz the half-power band of the 16.7 Hz mode (0.06 Hz) is a quarter of a line
    net = random_network(12, seed=2, prefix="N.", cross_springs=3)
    md = net.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    lam = true_poles(net)
    freq = frequency_grid(0.25, 1.15 * fn.max(), 0.25)
    inputs = [net.labels[0], net.labels[6]]
    clean = measure(net, freq, inputs=inputs)
    mm = fit(clean)
    assert mm.n_modes == fn.size == 12  # all modes in the band, nothing spurious
    np.testing.assert_allclose(mm.poles, lam[np.argsort(np.abs(lam))], rtol=1e-9)
    frf = measure(net, freq, inputs=inputs, noise=RelativeRMSNoise(0.01), seed=102)
    mm = fit(frf)
    k = _match(mm.frequencies_hz, fn)
    assert mm.n_modes == 12 and np.unique(k).size == 12
    assert np.abs(mm.frequencies_hz / fn[k] - 1).max() < 2e-3  # measured 6e-4
    assert np.abs(mm.damping_ratios / zt[k] - 1).max() < 0.1  # measured 0.022


def test_ghost_poles_of_a_hidden_subnetwork_are_residual_poles_not_modes():
    # a 3-DOF network C hangs on A by a weak spring (1000 N/m against 1e4-1e5 N/m) and only A is
    # measured: two modes of C leave A's FRFs with peaks < 1e-5 of the largest
    # (poles nearly cancelled by zeros, like the ghosts of a coupled prediction); they are
    # stable in the LSCF but insignificant: residual poles, not modes
    rng = np.random.default_rng(14)  # relative peaks 1e-6.0, 1e-5.7; the 7 seen >= 1e-2.0
    A = random_network(6, seed=rng, prefix="A.", cross_springs=3)
    C = random_network(3, seed=rng, prefix="C.", cross_springs=3)
    net = assemble([A, C], joints=[Joint("A.2", "C.0", k=1000.0)], name="AC")
    md = net.modes()
    lam_all = md.eigenvalues
    sel = np.flatnonzero(lam_all.imag > 0)
    lam = lam_all[sel]
    outputs, inputs = list(A.labels), ["A.0", "A.3"]
    o, i = net.index(outputs), net.index(inputs)
    peak = np.array([np.abs(np.outer(md.right[o, r], md.left[r, i])).max() / -lam_all[r].real
                     for r in sel])
    peak /= peak.max()
    hidden, seen = lam[peak < 1e-5], lam[peak > 1e-3]
    assert hidden.size == 2 and seen.size == 7
    freq = frequency_grid(0.25, 1.15 * md.natural_frequencies_hz.max(), 0.25)
    mm = fit(measure(net, freq, outputs, inputs))
    np.testing.assert_allclose(mm.poles, seen[np.argsort(np.abs(seen))], rtol=1e-8)
    f_hidden = np.sort(np.abs(hidden)) / (2 * np.pi)
    np.testing.assert_allclose(mm.info.residual_poles_lscf_hz, f_hidden, rtol=1e-4)
    ghosts = [c for c in mm.stabilisation.rejected if c["reason"].startswith("insignificant")]
    np.testing.assert_allclose(sorted(c["frequency_hz"] for c in ghosts), f_hidden, rtol=1e-4)
    # the ghosts stay in the model: the measured block is regenerated to round-off
    exact = net.frf(freq, outputs, inputs).data
    assert np.abs(mm.regenerate(freq).data - exact).max() < 1e-7 * np.abs(exact).max()


def test_pseudo_poles_kept_for_a_mode_just_outside_the_band(net):
    # 100-2000 Hz cuts the 10-DOF network below its 2093 Hz mode (and above 144 Hz): the
    # pseudo-poles of both edges pay for their parameters, and the in-band poles are exact
    frf = measure(net, FREQ, inputs=INPUTS)
    mm = fit(frf, band=(100.0, 2000.0))
    test = mm.info.pseudo_pole_test
    assert test["lower"]["keep"] and test["upper"]["keep"]
    assert test["upper"]["gain"] > 1e6 * test["upper"]["penalty"]
    lam = true_poles(net)
    f = np.abs(lam) / (2 * np.pi)
    lam = lam[(f > 100) & (f < 2000)]
    np.testing.assert_allclose(mm.poles, lam, rtol=1e-8)


@needs_reducer
@pytest.mark.slow  # 4-11 s
def test_pseudo_poles_dropped_under_noise_when_no_mode_is_near_the_edges():
    # subsystem A of the reducer, 100-3500 Hz, 1 % noise: nothing between 3.5 and 33 kHz, and
    # only the rigid-body mass line below 100 Hz. The pseudo-poles fail the Akaike test and are
    # left out (kept, they raise the scatter of the 4.7 % damped 2986 Hz mode); the fit is
    # held against A.modes() over three noise seeds
    A, _ = reducer.subsystems()
    freq = frequency_grid(100.0, 3500.0, 1.0)
    md = A.modes()
    s = (md.natural_frequencies_hz > 100) & (md.natural_frequencies_hz < 3500)
    fn, zt = md.natural_frequencies_hz[s], md.damping_ratios[s]
    ef, ez = [], []
    for seed in (21, 22, 23):
        frf = measure(A, freq, inputs=["A.x1", "A.x2", "A.theta22"],
                      noise=RelativeRMSNoise(0.01), seed=seed)
        mm = fit(frf)
        test = mm.info.pseudo_pole_test
        assert not test["upper"]["keep"] and test["upper"]["gain"] < test["upper"]["penalty"]
        assert mm.n_modes == fn.size == 6
        # no pseudo-pole left in the model (residual poles: only insignificant LSCF clusters)
        assert mm.residual_poles.size == len(mm.info.residual_poles_lscf_hz)
        ef.append(np.abs(mm.frequencies_hz / fn - 1).max())
        ez.append(np.abs(mm.damping_ratios / zt - 1).max())
    # measured: f within 9e-5, zeta within 1.9e-3 (with the pseudo-poles: 1.7e-4, 4.8e-3)
    assert max(ef) < 1.5e-4 and max(ez) < 3e-3
    # direct call: the same verdict on the refined poles, and noise-free data with a mode just
    # above the band keeps them (see the test above)
    H2d = frf.data.reshape(freq.size, -1)
    Hw = H2d / np.sqrt(np.mean(np.abs(H2d) ** 2, axis=0))
    sides = {"lower": pseudo_poles(100.0, 3500.0, 1.0, upper=False),
             "upper": pseudo_poles(100.0, 3500.0, 1.0, lower=False)}
    direct = pseudo_pole_test(mm.poles, 2 * np.pi * freq, Hw, sides, n_upper=4)
    assert not direct["upper"]["keep"]


# ============================================================================ figure
def test_stabilisation_chart(noisy_fit, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from fbslab.plot.stabilisation import plot_stabilisation

    _, mm = noisy_fit
    ax = plot_stabilisation(mm)
    assert ax.get_xlabel() == "Frequency [Hz]"
    n_points = sum(len(c.get_offsets()) for c in ax.collections)
    assert n_points == mm.stabilisation.order.size
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lab.startswith("stable (frequency, damping, shape)") for lab in labels)
    path = tmp_path / "stab.png"
    ax.figure.savefig(path, dpi=60)
    assert path.stat().st_size > 10_000
    with pytest.raises(TypeError):
        plot_stabilisation(object())


def test_significance_downdate_equals_the_refits(net, monkeypatch):
    """One QR and a projection per mode (the restricted least-squares identity) give the same
    significance as one QR refit per mode, on noisy data with residual terms and pseudo-poles,
    and the refits take over when the design is ill-conditioned."""
    from fbslab.modal import lsfd as lsfd_mod

    frf = measure(net, FREQ, inputs=INPUTS, noise=RelativeRMSNoise(0.01), seed=5)
    poles = true_poles(net)
    fixed = pseudo_poles(1.0, 2500.0, 1.0)
    H2d = frf.data.reshape(FREQ.size, -1)
    Hw = H2d / np.sqrt(np.mean(np.abs(H2d) ** 2, axis=0))
    omega = 2 * np.pi * FREQ
    ran = []
    downdate = lsfd_mod._downdated_significance
    monkeypatch.setattr(lsfd_mod, "_downdated_significance",
                        lambda *a: ran.append(1) or downdate(*a))
    fast = lsfd_mod.significance(poles, omega, Hw, "receptance", True, 3, fixed)
    G = lsfd_mod.basis(np.concatenate([poles, fixed]), omega, "receptance", True, 3)
    M = poles.size + fixed.size
    assert ran and downdate(G, Hw, [[0, M]], [omega > 0]) is not None  # the fast path ran
    monkeypatch.setattr(lsfd_mod, "SIGNIFICANCE_DOWNDATE_COND", 1.0)  # every design "ill-conditioned"
    slow = lsfd_mod.significance(poles, omega, Hw, "receptance", True, 3, fixed)
    assert np.all(slow > 0.01)  # every true mode is significant
    np.testing.assert_allclose(fast, slow, rtol=1e-8, atol=1e-12)
    # a spurious pole between two modes is insignificant either way
    extra = np.concatenate([poles, [-2.0 + 2j * np.pi * 700.0]])
    monkeypatch.setattr(lsfd_mod, "SIGNIFICANCE_DOWNDATE_COND", 1e8)
    fast = lsfd_mod.significance(extra, omega, Hw, "receptance", True, 3, fixed)
    monkeypatch.setattr(lsfd_mod, "SIGNIFICANCE_DOWNDATE_COND", 1.0)
    slow = lsfd_mod.significance(extra, omega, Hw, "receptance", True, 3, fixed)
    np.testing.assert_allclose(fast, slow, rtol=1e-8, atol=1e-12)
    assert fast[-1] < 0.1 * fast[:-1].min()


# ============================================================================ hard cases (issue 11)
def _nearest(f_fit, f_true):
    return np.array([int(np.argmin(np.abs(f_fit - f))) for f in f_true])


@pytest.fixture(scope="module")
def twins():
    from fbslab.modal._cases import twin_chains

    return twin_chains(3, split=0.005, zeta=0.005)


@pytest.mark.parametrize("inputs", [["L.x1", "R.x1"], ["L.x1"]])
def test_close_pairs_half_percent_apart(twins, inputs):
    """Pairs 0.5 % apart at 0.5 % damping, 1 % noise: all six modes within 0.05 % in frequency
    and 10 % in damping, with two references (pLSCF, participation vectors orthogonal within
    each pair) and with one (sdypy-EMA LSCF, LSFD residue vectors tell the pair apart)."""
    freq = frequency_grid(1.0, 600.0, 0.25)
    frf = measure(twins, freq, twins.labels, inputs, noise=RelativeRMSNoise(0.01), seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning: nothing left unresolved
        mm = fit(frf)
    md = twins.modes()
    fn, zt = md.natural_frequencies_hz, md.damping_ratios
    assert mm.n_modes == 6
    k = _nearest(mm.frequencies_hz, fn)
    assert np.unique(k).size == 6
    assert np.abs(mm.frequencies_hz[k] / fn - 1).max() < 5e-4
    assert np.abs(mm.damping_ratios[k] / zt - 1).max() < 0.10
    assert mm.info.relative_rms_misfit < 1.1 * 0.01  # at the noise level


@pytest.mark.parametrize("n_in", [1, 2])
def test_pure_noise_gives_no_mode(n_in):
    """Complex Gaussian noise, no system: no mode (every cluster is a noise pole without
    evidence, or never stable)."""
    freq = frequency_grid(1.0, 1000.0, 1.0)
    rng = np.random.default_rng(11 + n_in)
    H = rng.standard_normal((freq.size, 4, n_in)) + 1j * rng.standard_normal((freq.size, 4, n_in))
    frf = FRF(freq, H, [f"o{k}" for k in range(4)], [f"i{k}" for k in range(n_in)])
    with pytest.raises(FitError, match="no stable mode"):
        fit(frf)


@needs_reducer
@pytest.mark.slow
def test_reducer_double_roots_both_reported():
    """The rigidly coupled reducer has double roots at 650 and 970 Hz (the two stages'
    bearing modes): with references that excite both shapes of each (A.x2, B.x4 span the
    650 Hz eigenspace, A.x1, B.x3 the 970 Hz one) both are reported, as one pole of
    multiplicity 2 (rank-2 residue matrix) split into two modes."""
    full = reducer.full_model(None, "rigid")
    freq = frequency_grid(100.0, 3500.0, 1.0)
    md = full.modes()
    s = (md.natural_frequencies_hz > 100) & (md.natural_frequencies_hz < 3500)
    fn = md.natural_frequencies_hz[s]
    frf = measure(full, freq, inputs=["A.x1", "A.x2", "B.x3", "B.x4"],
                  noise=RelativeRMSNoise(0.01), seed=5)
    mm = fit(frf)
    assert mm.n_modes == fn.size == 13
    np.testing.assert_allclose(mm.frequencies_hz, fn, rtol=5e-4)
    assert sum(abs(f - 650.02) < 0.1 for f in mm.frequencies_hz) == 2
    assert sum(abs(f - 970.02) < 0.1 for f in mm.frequencies_hz) == 2
    assert mm.info.multiplicity.count(2) == 2
    # the two shapes of a double root are independent (MAC well below 1)
    i650 = np.flatnonzero(np.abs(mm.frequencies_hz - 650.02) < 0.1)
    R1, R2 = (mm.residues[:, :, k].ravel() for k in i650)
    mac = abs(np.vdot(R1, R2)) ** 2 / (np.vdot(R1, R1).real * np.vdot(R2, R2).real)
    assert mac < 0.5


def _read_beam():
    from pathlib import Path

    folder = Path(__file__).resolve().parent / "data" / "pyuff-beam"  # copy of shared/data
    cols = [np.array([complex(x) for x in (folder / f"meas_point_{k}.txt").read_text().split()])
            for k in (1, 2, 3)]
    return np.stack(cols, axis=1)  # (1001, 3): accelerance, 1 output x 3 impacts


@pytest.mark.slow  # 6-11 s
def test_real_measured_free_free_beam():
    """Measured FRFs of a free-free beam (pyuff, MIT licence; one accelerometer, three impact
    points, 0-1000 Hz at 1 Hz, accelerance): the 0 Hz line skipped, the fit finds the six
    bending peaks near 51.5, 142, 279, 460, 687 and 959 Hz (within 1 %; the damping is below
    the 1 Hz resolution and is not checked)."""
    H = _read_beam()
    freq = np.arange(H.shape[0], dtype=float)
    frf = FRF(freq[1:], H[1:, None, :], ["1+Z"], ["1+Z", "2+Z", "3+Z"], quantity="accelerance")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        mm = fit(frf)
    peaks = np.array([51.5, 142.0, 279.0, 460.0, 687.0, 959.0])
    k = _nearest(mm.frequencies_hz, peaks)
    assert np.abs(mm.frequencies_hz[k] / peaks - 1).max() < 0.01
    assert mm.info.relative_rms_misfit < 0.2


def test_unresolved_pairs_are_warned_with_band_and_multiplicity(twins):
    """An order too low to separate the pairs (max_order=6, one reference): each merged
    pair is named in a warning and in ``info["unresolved"]`` (band, suspected multiplicity)."""
    freq = frequency_grid(1.0, 600.0, 0.25)
    frf = measure(twins, freq, twins.labels, ["L.x1"], noise=RelativeRMSNoise(0.01), seed=1)
    with pytest.warns(UserWarning, match="suspected unresolved close or repeated modes"):
        mm = fit(frf, max_order=6, min_orders=2)
    assert mm.n_modes == 3
    md = twins.modes().natural_frequencies_hz
    bands = mm.info.unresolved
    assert len(bands) == 3
    for b, pair in zip(bands, md.reshape(3, 2)):
        assert b["band_hz"][0] < pair[0] and pair[1] < b["band_hz"][1]
        assert b["suspected_multiplicity"] == 2 and b["misfit_to_noise"] > 3


def test_chart_labels_never_overlap():
    """Label positions of the stabilisation chart: order kept, at least LABEL_GAP of the axis
    apart, inside the axis, and at the mode itself when there is room (the report's chart of
    B had 568.8/650.0 Hz and 914.1/970.0 Hz printed over each other)."""
    from fbslab.plot.stabilisation import LABEL_GAP, label_positions

    f = np.array([568.8, 650.0, 806.2, 914.1, 970.0, 2808.7, 488.0])
    p = label_positions(f, 100.0, 3500.0)
    order = np.argsort(f)
    assert np.all(np.diff(p[order]) >= LABEL_GAP * 3400.0 * (1 - 1e-12))
    assert p.min() >= 100.0 and p.max() <= 3500.0
    assert p[5] == pytest.approx(2808.7)  # an isolated label stays on its mode
    crowded = label_positions(np.linspace(3490, 3499, 5), 100.0, 3500.0)
    assert crowded.max() <= 3500.0 and np.all(np.diff(crowded) >= LABEL_GAP * 3400 * (1 - 1e-12))


def test_shared_projection_equals_stacked_solve():
    """h9: the residues of all columns eliminated by one factor of the shared basis
    (CholeskyQR2, fbslab.modal.varpro) equal the solve of the stacked block-diagonal design
    ``kron(I_cols, P)`` (Householder lstsq), within LS perturbation bounds (Wedin 1973;
    Higham, *Accuracy and Stability*, 2nd ed., Thm 20.1): residual ``~ eps cond``,
    coefficients ``~ eps (cond + cond^2 ||r|| / (||P|| ||c||))``, times a factor 10 p."""
    from fbslab.modal.lsfd import _projection_residual, _solve, basis
    from fbslab.modal.varpro import COND_MAX, orthonormal_factor

    rng = np.random.default_rng(11)
    omega = 2 * np.pi * np.linspace(50.0, 450.0, 160)
    poles = 2 * np.pi * np.array([-1.5 + 120j, -2.0 + 200j, -2.0 + 201j, -4.0 + 330j,
                                  -3.0 + 400j])
    G = basis(poles, omega, "receptance", True, 4)  # close pair and s^3 term: cond ~ 300
    n_c = 5
    coef = rng.standard_normal((G.shape[1], n_c))
    Y = G @ coef + 0.05 * (rng.standard_normal((omega.size, n_c))
                           + 1j * rng.standard_normal((omega.size, n_c))) * np.abs(G @ coef)
    Y = Y * rng.uniform(0.1, 10.0, n_c)[None, :]  # per-column weights: the basis stays shared
    c, Q, s, cond = _solve(G, Y)
    assert orthonormal_factor(np.concatenate([G.real, G.imag]) / s)[2] == "cholesky-qr2"
    e = _projection_residual(G, Y)
    # the stacked design of all columns, solved at once
    P = np.concatenate([G.real, G.imag]) / s
    yr = np.concatenate([Y.real, Y.imag]).T.reshape(-1)  # column after column
    K = np.kron(np.eye(n_c), P)
    cs = np.linalg.lstsq(K, yr, rcond=None)[0]
    rs = (yr - K @ cs).reshape(n_c, -1).T
    cs = cs.reshape(n_c, -1).T / s[:, None]
    eps, p = np.finfo(float).eps, P.shape[1]
    assert 10.0 < cond < 1e6  # a non-trivial, CholeskyQR2-sized condition number
    rel_r = np.linalg.norm(rs) / np.linalg.norm(yr)
    tol_r = 10 * p * eps * cond
    tol_c = 10 * p * eps * (cond + cond**2 * rel_r)
    er = np.concatenate([e.real, e.imag])
    assert np.linalg.norm(er - rs) / np.linalg.norm(yr) < tol_r
    assert np.linalg.norm(c - cs) / np.linalg.norm(cs) < tol_c
    assert np.abs(Q.T @ Q - np.eye(p)).max() < 10 * p * eps
    # beyond COND_MAX, Householder is used (CholeskyQR2 would lose orthogonality)
    B = rng.standard_normal((400, 3))
    B = np.column_stack([B, B[:, 0] + 1e-9 * B[:, 1]])
    B /= np.linalg.norm(B, axis=0)
    assert np.linalg.cond(B) > COND_MAX
    Qb, Rb, method = orthonormal_factor(B)
    assert method == "householder"
    np.testing.assert_allclose(Qb @ Rb, B, atol=10 * eps)
