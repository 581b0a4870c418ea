"""The believed geometries of the joint's geometric error bars follow the bench's error model.

The bench (:func:`fbslab.vpt.measure_interface`) draws each test's geometric errors from that
test's own seed: hub A's sensors and impacts in the subsystem test A and in the assembly test
AB are independent draws. :func:`fbslab.vpt.budget.geometric_spread` must propagate the same
structure; one believed geometry per hub shared by both tests (the defect this file guards
against) made the common part cancel in the joint's c: its geometric error bar was 0.22 %
where the true geometries scatter c by 0.38 % (k: 0.128 % for 0.097 %; per-test draws give
0.41 % and 0.104 %), so c's total error bar covered 88 % instead of 95 %.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fbslab import vpt
from fbslab.models import reducer
from fbslab.virtual import RelativeRMSNoise, frequency_grid
from fbslab.vpt import budget as vbudget

FREQ = frequency_grid(100.0, 3500.0, 100.0)
DRAWS = 30
SEED = 10_000


@pytest.fixture(scope="module")
def recorded():
    """One small bench run (A, B, AB as the main job measures them) and the believed layouts
    :func:`geometric_spread` re-reduces each test's raw data with, per draw."""
    setup = vpt.load_setup()
    params = reducer.load_parameters()
    A, B = reducer.subsystems(params)
    full = reducer.full_model(params, "kramer")
    e = setup.errors.replace(noise=RelativeRMSNoise(0.01))
    res = {}
    for name, model, seed in (("A", A, 1), ("B", B, 2)):
        dofs = list(setup.hubs[name].dofs)
        res[name] = vpt.measure_interface(model, FREQ, dofs, dofs, hubs=[setup.hubs[name]],
                                          layouts=[setup.layouts[name]], errors=e, seed=seed,
                                          return_result=True)
    hubs = [setup.hubs["A"], setup.hubs["B"]]
    dofs = [d for h in hubs for d in h.dofs]
    res["AB"] = vpt.measure_interface(full, FREQ, dofs, dofs, hubs=hubs,
                                      layouts=[setup.layouts["A"], setup.layouts["B"]],
                                      errors=e, seed=3, return_result=True)
    test_of = {id(res[t].raw): t for t in ("A", "B", "AB")}
    seen: dict[str, list] = {"A": [], "B": [], "AB": []}
    real = vbudget.reconstruct

    def recording(raw, hubs_, layouts_, **kw):
        seen[test_of[id(raw)]].append(list(layouts_))
        return real(raw, hubs_, layouts_, **kw)

    def identify(*args, **kwargs):  # the identification is not under test: a constant
        return SimpleNamespace(to_dict=lambda: {"pairs": [{"k": 1.0, "c": 1.0}]},
                               verdicts=[], adequacy=None)

    mp = pytest.MonkeyPatch()
    mp.setattr(vbudget, "reconstruct", recording)
    try:
        spread = vbudget.geometric_spread(res, setup.hubs, setup.layouts, e,
                                          [("A.theta22", "B.theta31")], draws=DRAWS, seed=SEED,
                                          identify=identify)
    finally:
        mp.undo()
    # the geometry re-reductions (the mounts' ones use the nominal layouts themselves)
    nominal = {id(lay) for lay in setup.layouts.values()}
    geo = {t: [lays for lays in v if not {id(lay) for lay in lays} <= nominal]
           for t, v in seen.items()}
    assert all(len(v) == 2 * DRAWS for v in seen.values())  # mounts draws are there too
    return setup, e, res, spread, geo


def _deviation(layout, nominal) -> np.ndarray:
    """Sensor and impact position deviations from the nominal layout, flattened (m)."""
    ds = [s.position - n.position for s, n in zip(layout.sensors, nominal.sensors)]
    di = [i.position - n.position for i, n in zip(layout.impacts, nominal.impacts)]
    return np.concatenate([np.ravel(ds), np.ravel(di)])


def test_each_test_draws_its_own_believed_geometry(recorded):
    """Draw j of test t is ``perturb_layout(nominal, hub, geometric errors, SEED + j,
    stream="draw.<t>")`` for every hub the test instruments, exactly."""
    setup, e, _, spread, geo = recorded
    assert spread.failed == 0 and spread.k.shape == (DRAWS, 1)
    g = e.only(*vbudget.GEOMETRIC)
    for t, names in vbudget.TESTS:
        assert len(geo[t]) == DRAWS
        for j, lays in enumerate(geo[t]):
            assert len(lays) == len(names)
            for lay, h in zip(lays, names):
                ref = vpt.perturb_layout(setup.layouts[h], setup.hubs[h], g, SEED + j,
                                         stream=f"draw.{t}")
                np.testing.assert_array_equal(_deviation(lay, setup.layouts[h]),
                                              _deviation(ref, setup.layouts[h]))


@pytest.mark.parametrize("hub", ["A", "B"])
def test_a_hubs_errors_are_independent_between_its_tests_as_on_the_bench(recorded, hub):
    """The bench's hub errors in the subsystem test and in the assembly test are independent
    draws (different seeds); so must the believed ones be. Over DRAWS draws the correlation of
    the pooled position deviations of the two tests is ~N(0, 1/n) for independent draws (n
    deviations): within 4/sqrt(n) (false alarm 6e-5); a shared believed geometry gives 1."""
    setup, _, res, _, geo = recorded
    nominal = setup.layouts[hub]
    k = ["A", "B"].index(hub)
    sub = np.concatenate([_deviation(lays[0], nominal) for lays in geo[hub]])
    ab = np.concatenate([_deviation(lays[k], nominal) for lays in geo["AB"]])
    r = np.corrcoef(sub, ab)[0, 1]
    assert abs(r) < 4.0 / np.sqrt(sub.size), r
    # the bench itself: the true geometries of the two tests differ (their own seeds)
    true_sub = _deviation(res[hub].true_layouts[hub], nominal)
    true_ab = _deviation(res["AB"].true_layouts[hub], nominal)
    assert not np.allclose(true_sub, true_ab)
    # and the believed deviations have the stated scale (sensor 0.05 mm, impact 0.1 mm)
    ns = 3 * len(nominal.sensors)
    per = sub.reshape(DRAWS, -1)
    for part, std in ((per[:, :ns], setup.errors.sensor_position_std),
                      (per[:, ns:], setup.errors.impact_position_std)):
        # chi-square of n values: relative std of the sample std ~ 1/sqrt(2n); 5 of them
        assert abs(np.sqrt(np.mean(part**2)) / std - 1) < 5 / np.sqrt(2 * part.size)


def test_expanded_uncertainty_is_welch_satterthwaite():
    """``pipeline._expanded``: a total made of one drawn part alone has the draws' ``n - 1``
    degrees of freedom and ``U95 = t_0.975(n - 1) u`` (GUM G.4.1-G.4.2); an exactly known
    part adds no term to the denominator (``nu = u^4 / (u_d^4 / (n - 1))``); no drawn part:
    the normal quantile."""
    from scipy import stats

    from fbslab.pipeline import _expanded

    nu, U = _expanded(2.0, [(2.0, 10)])
    assert nu == pytest.approx(9.0, rel=1e-14)
    assert U == pytest.approx(stats.t.ppf(0.975, 9) * 2.0, rel=1e-14)
    total = float(np.hypot(3.0, 4.0))  # noise 3 (exact), geometry 4 (10 draws)
    nu, U = _expanded(total, [(4.0, 10), (0.0, 10)])
    assert nu == pytest.approx(total**4 / (4.0**4 / 9), rel=1e-14)
    assert U == pytest.approx(stats.t.ppf(0.975, nu) * total, rel=1e-14)
    nu, U = _expanded(1.5, [])
    assert nu is None and U == pytest.approx(stats.norm.ppf(0.975) * 1.5, rel=1e-14)
