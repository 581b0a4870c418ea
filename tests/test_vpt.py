"""Virtual point transformation (fbslab.vpt): exactness, consistency, refusals, decoupling."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from fbslab import vpt
from fbslab.errors import ConfigError, IllConditionedWarning, ValidationError
from fbslab.models import reducer
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure
from fbslab.vpt.geometry import Impact, Layout, Sensor, ring_layout
from fbslab.vpt.transform import CHI_THRESHOLD, EPS

FREQ = frequency_grid(100.0, 3500.0, 10.0)
A_INPUTS = ["A.x2", "A.y2", "A.theta22", "A.theta11", "A.x1"]
B_INPUTS = ["B.x3", "B.y3", "B.theta31", "B.theta42", "B.x4"]


@pytest.fixture(scope="module")
def setup():
    return vpt.load_setup()


@pytest.fixture(scope="module")
def models():
    params = reducer.load_parameters()
    A, B = reducer.subsystems(params)
    return params, A, B


def _scaled_error(H: np.ndarray, ref: np.ndarray, outs, ins, length: float) -> float:
    """Largest error over lines and entries, each entry made commensurate (rotations times a
    length), relative to the largest scaled entry of the line."""
    so = np.array([length if "theta" in o else 1.0 for o in outs])
    si = np.array([length if "theta" in i else 1.0 for i in ins])
    S = so[:, None] * si[None, :]
    err = np.abs(H - ref) * S[None]
    scale = (np.abs(ref) * S[None]).max(axis=(1, 2))
    return float((err.max(axis=(1, 2)) / scale).max())


def _tolerance(res, hub: str) -> float:
    """Round-off bound of T_u H T_f^T: a few eps per term, times both condition numbers."""
    red = res.reductions[hub]
    n = red["sensor"].R.shape[0] + red["impact"].R.shape[0]
    return 8.0 * n * EPS * red["sensor"].cond * red["impact"].cond


# ------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("side", ["A", "B"])
def test_noise_free_rigid_vpt_equals_direct(setup, models, side):
    _, A, B = models
    model, ins = (A, A_INPUTS) if side == "A" else (B, B_INPUTS)
    res = vpt.measure_interface(model, FREQ, model.labels, ins, hubs=[setup.hubs[side]],
                                layouts=[setup.layouts[side]], return_result=True)
    assert res.frf.outputs == tuple(model.labels) and res.frf.inputs == tuple(ins)
    ref = model.frf(FREQ, model.labels, ins).data
    err = _scaled_error(res.frf.data, ref, model.labels, ins, setup.hubs[side].radius)
    tol = _tolerance(res, side)
    assert tol < 1e-10
    assert err <= tol, (err, tol)
    # consistent to round-off
    for kind in ("sensor", "impact"):
        c = res.consistency[side][kind]
        assert c.eps_band <= res.thresholds[side][kind]
        assert abs(c.rho_band - 1.0) < 1e-12


def test_assembly_with_two_hubs_equals_direct(setup, models):
    params, _, _ = models
    full = reducer.full_model(params, "kramer")
    dofs = ["A.theta22", "B.theta31", "A.x2", "B.x3"]
    res = vpt.measure_interface(full, FREQ, dofs, dofs, hubs=[setup.hubs["A"], setup.hubs["B"]],
                                layouts=[setup.layouts["A"], setup.layouts["B"]],
                                return_result=True)
    ref = full.frf(FREQ, dofs, dofs).data
    tol = max(_tolerance(res, "A"), _tolerance(res, "B"))
    assert _scaled_error(res.frf.data, ref, dofs, dofs, 0.04) <= tol


def test_direct_blocks_match_virtual_measure(setup, models):
    """Non-hub DOFs are measured as today: same noise, same seeding."""
    _, A, _ = models
    noise = RelativeRMSNoise(0.01)
    errs = vpt.BenchErrors(noise=noise)
    outs = ["A.x1", "A.theta11", "A.x2"]
    ins = ["A.theta11", "A.x1", "A.theta22"]
    H = vpt.measure_interface(A, FREQ, outs, ins, hubs=[setup.hubs["A"]],
                              layouts=[setup.layouts["A"]], errors=errs, seed=5)
    ref = measure(A, FREQ, ["A.x1", "A.theta11"], ["A.theta11", "A.x1"], noise=noise, seed=5)
    np.testing.assert_array_equal(H.block(["A.x1", "A.theta11"], ["A.theta11", "A.x1"]), ref.data)
    # the reconstructed entries are noisy (not the exact value)
    ex = A.frf(FREQ, ["A.x2"], ["A.theta22"]).data
    assert np.abs(H.block(["A.x2"], ["A.theta22"]) - ex).max() > 1e-4 * np.abs(ex).max()


# ------------------------------------------------------------------------- consistency
def _misplaced(layout: Layout, name: str, shift: np.ndarray) -> Layout:
    sensors = tuple(dataclasses.replace(s, position=s.position + shift) if s.name == name else s
                    for s in layout.sensors)
    return Layout(sensors, layout.impacts, "misplaced")


def _check_flagged(res, kind="sensor"):
    """The hub-A indicator of ``kind`` flags the layout, by a clear margin."""
    c, thr = res.consistency["A"][kind], res.thresholds["A"][kind]
    if c.chi_band is None:  # noise-free: against the round-off floor
        assert c.eps_band > 1e3 * thr, (c.eps_band, thr)
    else:  # noisy: residual power against its noise expectation
        assert c.chi_band > 4 * CHI_THRESHOLD, c.chi_band
    assert not c.consistent(thr)
    assert res.summary()["A"][kind]["consistent"] is False


@pytest.mark.parametrize("noise", [None, 0.01])
def test_consistency_sees_a_5mm_misplaced_sensor(setup, models, noise):
    _, A, _ = models
    hub, lay = setup.hubs["A"], setup.layouts["A"]
    errs = vpt.BenchErrors(noise=None if noise is None else RelativeRMSNoise(noise))
    kw = dict(hubs=[hub], layouts=[lay], errors=errs, seed=3, return_result=True)
    good = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, **kw)
    for kind in ("sensor", "impact"):
        assert good.consistency["A"][kind].consistent(good.thresholds["A"][kind])
    # S1 sits at 90 deg: 5 mm along x is a tangential misplacement, along y a radial one
    for shift in ([5e-3, 0, 0], [0, -5e-3, 0]):
        bad = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS,
                                    true_layouts=[_misplaced(lay, "S1", np.array(shift))], **kw)
        _check_flagged(bad, "sensor")
        # the impacts are where they should be: still consistent
        assert bad.consistency["A"]["impact"].consistent(bad.thresholds["A"]["impact"])


def test_consistency_sees_a_misplaced_impact(setup, models):
    _, A, _ = models
    hub, lay = setup.hubs["A"], setup.layouts["A"]
    impacts = tuple(dataclasses.replace(i, position=i.position + np.array([0, 5e-3, 0]))
                    if i.name == "I4" else i for i in lay.impacts)
    res = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[hub], layouts=[lay],
                                errors=vpt.BenchErrors(noise=RelativeRMSNoise(0.01)), seed=3,
                                true_layouts=[Layout(lay.sensors, impacts)], return_result=True)
    _check_flagged(res, "impact")


@pytest.mark.parametrize("noise", [None, 0.01])
def test_consistency_sees_a_flexible_hub(setup, models, noise):
    """Local sensor mounts resonating near the top of the band (4 kHz +- 30 %)."""
    _, A, _ = models
    errs = vpt.BenchErrors(noise=None if noise is None else RelativeRMSNoise(noise),
                           flexibility_hz=4000.0, flexibility_scatter=0.3)
    kw = dict(hubs=[setup.hubs["A"]], layouts=[setup.layouts["A"]], seed=2, return_result=True)
    res = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, errors=errs, **kw)
    _check_flagged(res, "sensor")
    # the residual grows towards the local resonances: the top of the band is the worst
    c = res.consistency["A"]["sensor"]
    per_line = c.eps if c.chi is None else c.chi
    n = FREQ.size
    assert np.median(per_line[-n // 5:]) > 10 * np.median(per_line[: n // 5])
    # stiff mounts (hand-glued 20 kHz of the issue's bench; the default's are 40 kHz) are not
    # flagged at 1 % noise
    if noise is not None:
        stiff = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, errors=setup.benches[
            "issue"].only("noise", "flexibility"), **kw)
        assert stiff.consistency["A"]["sensor"].consistent(stiff.thresholds["A"]["sensor"])


# ------------------------------------------------------------------------- refusals
def test_all_radial_sensors_refused_naming_theta(setup, models):
    _, A, _ = models
    sensors = [{"name": f"S{k}", "kind": "uniaxial", "angle_deg": a, "radius": 0.032,
                "direction": "radial"} for k, a in enumerate([0, 60, 120, 180, 240, 300])]
    lay = ring_layout(sensors, [dict(i) for i in _impacts_of(setup.layouts["A"])],
                      sensor_mass=0.003)
    with pytest.raises(ValidationError, match=r"hub A: the sensor layout cannot observe virtual "
                                              r"DOF theta"):
        vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[setup.hubs["A"]], layouts=[lay])


def _impacts_of(layout: Layout):
    out = []
    for i in layout.impacts:
        out.append({"name": i.name, "angle_deg": float(np.degrees(np.arctan2(i.position[1],
                                                                            i.position[0]))),
                    "radius": float(np.hypot(*i.position[:2])), "direction": "tangential"})
    return out


def test_rank_deficient_impacts_refused(setup, models):
    _, A, _ = models
    lay = setup.layouts["A"]
    # every hit along x through points of the x axis: no F_y, no M_z
    impacts = tuple(Impact(f"I{k}", [x, 0, 0], [1, 0, 0]) for k, x in enumerate([-0.04, 0.0, 0.04]))
    bad = Layout(lay.sensors, impacts)
    with pytest.raises(ValidationError, match=r"impact layout cannot excite virtual DOF y and theta"):
        vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[setup.hubs["A"]], layouts=[bad])
    # all radial impacts: no moment about the axis
    radial = tuple(Impact(f"I{k}", 0.04 * np.array([np.cos(a), np.sin(a), 0]),
                          -np.array([np.cos(a), np.sin(a), 0])) for k, a in enumerate([0.3, 2.0, 4.0]))
    with pytest.raises(ValidationError, match=r"cannot excite virtual DOF theta"):
        vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[setup.hubs["A"]],
                              layouts=[Layout(lay.sensors, radial)])


def test_too_few_channels_and_bad_inputs(setup, models):
    _, A, _ = models
    s = Sensor("S1", [0.03, 0, 0], [[0, 1, 0], [1, 0, 0]], ("t", "r"), 0.003)
    lay = Layout((s,), setup.layouts["A"].impacts)
    with pytest.raises(ValidationError, match="2 sensor channel"):
        vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[setup.hubs["A"]], layouts=[lay])
    with pytest.raises(ValidationError, match="unknown error source 'wind'"):
        vpt.BenchErrors().only("wind")
    with pytest.raises(ValidationError, match="one layout per hub"):
        vpt.measure_interface(A, FREQ, hubs=[setup.hubs["A"]], layouts=[])
    bad_hub = vpt.Hub("A", ("A.x2", "A.y2", "A.nope"), 0.04)
    with pytest.raises(ValidationError, match="A.nope"):
        vpt.measure_interface(A, FREQ, hubs=[bad_hub], layouts=[setup.layouts["A"]])


def test_setup_file_errors(tmp_path):
    p = tmp_path / "v.toml"
    p.write_text("[sensor]\nmass = 0.003\n[hub.A]\ndofs = ['A.x2', 'A.y2', 'A.theta22']\n"
                 "radius = 0.04\n")
    with pytest.raises(ConfigError, match=r"v.toml: missing 'layout'"):
        vpt.load_setup(p)
    with pytest.raises(ConfigError, match="no such VPT parameter file"):
        vpt.load_setup(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="unknown key 'noise'"):
        vpt.errors_from_table({"noise": 0.01})
    with pytest.raises(ConfigError, match="unknown key 'noise'"):
        vpt.load_setup(errors={"noise": 0.01})
    quiet = vpt.load_setup(errors={"noise_level": 0.0, "flexibility_hz": 0})
    assert quiet.errors.noise is None and quiet.errors.flexibility_hz is None
    assert quiet.errors.mass_loading


def test_default_setup_is_sane(setup):
    assert set(setup.hubs) == {"A", "B"}
    assert setup.hubs["A"].dofs == ("A.x2", "A.y2", "A.theta22")
    assert setup.hubs["B"].dofs == ("B.x3", "B.y3", "B.theta31")
    # triaxial: the axial channel is dropped (reads nothing in the planar model)
    assert len(setup.layouts["A"].channel_labels(setup.hubs["A"])) == 6
    assert all(not c.endswith(".z") for c in setup.layouts["A"].channel_labels(setup.hubs["A"]))
    assert len(setup.layouts["A"].impacts) == 9 and len(setup.layouts["B"].impacts) == 9
    assert set(setup.errors.active()) == set(vpt.SOURCES)
    # the default: a careful bench (machined sensor ring, guided hammer; data/vpt.toml)
    assert setup.errors.sensor_position_std == pytest.approx(0.05e-3)
    assert setup.errors.sensor_orientation_std == pytest.approx(np.radians(0.2))
    assert setup.errors.impact_position_std == pytest.approx(0.1e-3)
    assert setup.errors.impact_direction_std == pytest.approx(np.radians(0.25))
    # the issue's example bench, kept for the error budget: [errors] with its overrides
    issue = setup.benches["issue"]
    assert issue.sensor_position_std == pytest.approx(0.5e-3)
    assert issue.impact_direction_std == pytest.approx(np.radians(1.0))
    assert setup.errors.flexibility_hz == pytest.approx(40e3)  # sensors in machined seats
    assert issue.flexibility_hz == pytest.approx(20e3) and issue.mass_loading  # glued by hand
    assert issue.noise == setup.errors.noise  # what a bench table does not set is [errors]


def test_bad_bench_table_is_refused(tmp_path):
    from importlib import resources

    text = resources.files("fbslab").joinpath("data/vpt.toml").read_text("utf-8")
    p = tmp_path / "vpt.toml"
    p.write_text(text + "\n[benches.sloppy]\nsensor_wobble = 1.0\n")
    with pytest.raises(ConfigError, match=r"benches.sloppy.*sensor_wobble"):
        vpt.load_setup(p)


# ------------------------------------------------------------------------- mass decoupling
def test_sensor_mass_matrix_of_a_symmetric_ring():
    m, r = 0.003, 0.032
    pos = [[r * np.cos(a), r * np.sin(a), 0] for a in np.radians([90, 210, 330])]
    M = vpt.sensor_mass_matrix(np.array(pos), np.full(3, m))
    np.testing.assert_allclose(M, np.diag([3 * m, 3 * m, 3 * m * r**2]), atol=1e-18)


@pytest.mark.parametrize("side", ["A", "B"])
def test_sensor_mass_decoupling_recovers_unloaded(setup, models, side):
    _, A, B = models
    model, ins = (A, A_INPUTS) if side == "A" else (B, B_INPUTS)
    kw = dict(hubs=[setup.hubs[side]], layouts=[setup.layouts[side]],
              errors=vpt.BenchErrors(mass_loading=True), return_result=True)
    res = vpt.measure_interface(model, FREQ, model.labels, ins, **kw)
    loaded = vpt.measure_interface(model, FREQ, model.labels, ins, decouple_sensor_mass=False, **kw)
    ref = model.frf(FREQ, model.labels, ins).data
    L = setup.hubs[side].radius
    # the loading is visible (so the test can fail) ...
    assert _scaled_error(loaded.frf.data, ref, model.labels, ins, L) > 1e-4
    # ... and its decoupling is exact to round-off: the VPT bound times the conditioning of
    # the decoupling's small system I + Y D (largest over the lines)
    tol = _tolerance(res, side) * _decoupling_cond(model, [setup.hubs[side]], [setup.layouts[side]])
    assert _scaled_error(res.frf.data, ref, model.labels, ins, L) <= tol


def _decoupling_cond(model, hubs, layouts) -> float:
    """Largest condition number over the lines of I + Y_hh omega^2 M_s (all hubs at once)."""
    h = [d for hub in hubs for d in hub.dofs]
    n = len(h)
    Ms = np.zeros((n, n))
    for k, lay in enumerate(layouts):
        Ms[3 * k:3 * k + 3, 3 * k:3 * k + 3] = vpt.sensor_mass_matrix(
            np.array([s.position for s in lay.sensors]), np.array([s.mass for s in lay.sensors]))
    Yhh = model.frf(FREQ, h, h).data
    w2 = (2 * np.pi * FREQ) ** 2
    return max(float(np.linalg.cond(np.eye(n)[None] + Yhh @ (w2[:, None, None] * Ms[None])).max()),
               1.0)


def _bench_cond(model, hubs, layouts, errors) -> float:
    """Largest condition number over the lines of the bench model's dynamic stiffness (the
    round-off of its exact FRFs, relative)."""
    bm, _ = vpt.bench.bench_model(model, hubs, layouts, errors, 0)
    w = (2 * np.pi * FREQ)[:, None, None]
    Z = bm.K[None] + 1j * w * bm.C[None] - w**2 * bm.M[None]
    return float(np.linalg.cond(Z).max())


@pytest.mark.parametrize("side", ["A", "B"])
def test_nominal_mounts_are_corrected_exactly(setup, models, side):
    """Mounts at exactly their nominal resonance: the channels divided by the base-excitation
    transmissibility and the dynamic sensor mass m T(omega) decoupled give the rigid-mount
    reconstruction (and the unloaded FRFs) to round-off; uncorrected, they do not."""
    _, A, B = models
    model, ins = (A, A_INPUTS) if side == "A" else (B, B_INPUTS)
    hubs, lays = [setup.hubs[side]], [setup.layouts[side]]
    kw = dict(hubs=hubs, layouts=lays, return_result=True)
    flex = vpt.BenchErrors(flexibility_hz=40e3, flexibility_scatter=0.0)
    res = vpt.measure_interface(model, FREQ, model.labels, ins, errors=flex, **kw)
    raw = vpt.measure_interface(model, FREQ, model.labels, ins, errors=flex,
                                correct_mounts=False, **kw)
    rigid = vpt.measure_interface(model, FREQ, model.labels, ins,
                                  errors=vpt.BenchErrors(mass_loading=True), **kw)
    ref = model.frf(FREQ, model.labels, ins).data
    L = setup.hubs[side].radius
    assert res.mounts is not None and raw.mounts is None
    np.testing.assert_array_equal(res.mounts[side], 40e3)
    # the bound: the VPT's round-off times the decoupling's conditioning, plus the round-off
    # of the two exact bench FRFs (eps times the dynamic stiffness' condition, each)
    tol = (_tolerance(res, side) * _decoupling_cond(model, hubs, lays)
           + 8 * EPS * (_bench_cond(model, hubs, lays, flex)
                        + _bench_cond(model, hubs, lays, vpt.BenchErrors(mass_loading=True))))
    assert tol < 1e-8
    assert _scaled_error(res.frf.data, rigid.frf.data, model.labels, ins, L) <= tol
    assert _scaled_error(res.frf.data, ref, model.labels, ins, L) <= tol
    # the uncorrected mount is far above that bound (the test can fail): (f / f_mount)^2 ~ 1e-4
    assert _scaled_error(raw.frf.data, rigid.frf.data, model.labels, ins, L) > 1e3 * tol
    # and reconstruct() with the same nominal mounts reproduces the bench's reduction
    again = vpt.reconstruct(res.raw, hubs, lays, decouple_sensor_mass=True, mounts=[40e3])
    np.testing.assert_array_equal(again.frf.block(model.labels, ins), res.frf.data)


def test_scattered_mounts_known_per_sensor_are_corrected_exactly(setup, models):
    """Each sensor on its own (scattered) mount: given the true resonances, reconstruct()
    removes them to round-off; corrected by the nominal one only, the scatter is left."""
    _, A, _ = models
    hubs, lays = [setup.hubs["A"]], [setup.layouts["A"]]
    flex = vpt.BenchErrors(flexibility_hz=40e3, flexibility_scatter=0.2)
    res = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=hubs, layouts=lays,
                                errors=flex, seed=5, return_result=True)
    f_true = res.local_hz["A"]
    assert np.ptp(np.log(f_true)) > 0.1  # really scattered
    exact = vpt.reconstruct(res.raw, hubs, lays, decouple_sensor_mass=True, mounts=[f_true])
    ref = A.frf(FREQ, A.labels, A_INPUTS).data
    L = setup.hubs["A"].radius
    tol = (_tolerance(res, "A") * _decoupling_cond(A, hubs, lays)
           + 8 * EPS * _bench_cond(A, hubs, lays, flex))
    assert _scaled_error(exact.frf.block(A.labels, A_INPUTS), ref, A.labels, A_INPUTS, L) <= tol
    assert _scaled_error(res.frf.data, ref, A.labels, A_INPUTS, L) > 1e3 * tol


def test_mount_transmissibility_is_the_base_excited_oscillator():
    """T = (k + i w c) / (k - w^2 m + i w c), against the 2x2 solve of the mass on its spring
    (exact reference: the bench's own spring/damper/mass), and the dynamic mass m T."""
    m, fn, zeta = 0.003, 40e3, vpt.bench.LOCAL_DAMPING
    w = 2 * np.pi * np.array([0.0, 1e3, 3e4, 4e4, 6e4])
    k = m * (2 * np.pi * fn) ** 2
    c = 2 * zeta * np.sqrt(k * m)
    T = vpt.mount_transmissibility(w, np.array([fn]), zeta)[:, 0]
    s = (k + 1j * w * c) / (k + 1j * w * c - w**2 * m)  # m s'' = -(k + c d/dt)(s - u), u = 1
    # the quotient's relative round-off grows like the amplification |T| near the pole
    np.testing.assert_allclose(T, s, rtol=8 * EPS * np.abs(s).max())
    assert T[0] == 1.0 and abs(T[3]) > 20  # static: rigid; at resonance ~ 1 / (2 zeta)
    pos = np.array([[0.032, 0.0, 0.0], [0.0, 0.032, 0.0]])
    Tm = vpt.mount_transmissibility(w, np.array([fn, fn]), zeta)
    Md = vpt.mount_mass_matrix(pos, np.full(2, m), Tm)
    np.testing.assert_allclose(Md, T[:, None, None] * vpt.sensor_mass_matrix(pos, np.full(2, m)),
                               rtol=1e-15, atol=1e-20)


def test_decouple_mass_formula_against_inverse():
    """Woodbury form == (Y'^-1 + w^2 M)^-1 on the hub block."""
    rng = np.random.default_rng(0)
    n_f = 7
    X = rng.standard_normal((n_f, 3, 3)) + 1j * rng.standard_normal((n_f, 3, 3))
    Y = X @ np.swapaxes(X, 1, 2) + 3 * np.eye(3)  # complex symmetric receptance-like
    M = np.diag([1.0, 2.0, 0.5])
    w = np.linspace(1, 2, n_f)
    got = vpt.decouple_mass(Y, w, np.arange(3), np.arange(3), M)
    ref = np.linalg.inv(np.linalg.inv(Y) + (w**2)[:, None, None] * M[None])
    np.testing.assert_allclose(got, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())


# ------------------------------------------------------------------------- bench errors
def test_error_sources_draw_from_independent_streams(setup):
    hub, lay = setup.hubs["A"], setup.layouts["A"]
    e = setup.errors
    one = vpt.perturb_layout(lay, hub, e.only("impact_position"), seed=4)
    two = vpt.perturb_layout(lay, hub, e.only("impact_position", "sensor_position"), seed=4)
    for a, b in zip(one.impacts, two.impacts):
        np.testing.assert_array_equal(a.position, b.position)
    moved = [np.linalg.norm(a.position - b.position) for a, b in zip(two.sensors, lay.sensors)]
    assert 0 < max(moved) < 10 * e.sensor_position_std * np.sqrt(3)
    # orientation errors keep unit axes and turn them by about the std
    rot = vpt.perturb_layout(lay, hub, e.only("sensor_orientation"), seed=4)
    ang = [np.degrees(np.arccos(np.clip(np.sum(a.axes * b.axes, axis=1), -1, 1))).max()
           for a, b in zip(rot.sensors, lay.sensors)]
    assert all(0 < x < 6 for x in ang)
    np.testing.assert_allclose(np.linalg.norm(rot.sensors[0].axes, axis=1), 1.0, rtol=1e-14)


def test_same_seed_same_data(setup, models):
    _, A, _ = models
    kw = dict(hubs=[setup.hubs["A"]], layouts=[setup.layouts["A"]], errors=setup.errors, seed=9)
    H1 = vpt.measure_interface(A, FREQ, ["A.theta22"], ["A.theta22"], **kw)
    H2 = vpt.measure_interface(A, FREQ, ["A.theta22", "A.x1"], ["A.theta22"], **kw)
    np.testing.assert_array_equal(H1.data[:, 0, 0], H2.data[:, 0, 0])
    assert H1.provenance["vpt"]["errors"]["active"] == list(vpt.SOURCES)


def test_two_hub_assembly_mass_decoupling(setup, models):
    """Both hubs instrumented on the assembly: their masses are removed together."""
    params, _, _ = models
    full = reducer.full_model(params, "kramer")
    dofs = ["A.theta22", "B.theta31", "A.x1"]
    kw = dict(hubs=[setup.hubs["A"], setup.hubs["B"]],
              layouts=[setup.layouts["A"], setup.layouts["B"]],
              errors=vpt.BenchErrors(mass_loading=True), return_result=True)
    res = vpt.measure_interface(full, FREQ, dofs, dofs, **kw)
    loaded = vpt.measure_interface(full, FREQ, dofs, dofs, decouple_sensor_mass=False, **kw)
    ref = full.frf(FREQ, dofs, dofs).data
    assert _scaled_error(loaded.frf.data, ref, dofs, dofs, 0.04) > 1e-4
    tol = max(_tolerance(res, "A"), _tolerance(res, "B")) * _decoupling_cond(
        full, kw["hubs"], kw["layouts"])
    assert _scaled_error(res.frf.data, ref, dofs, dofs, 0.04) <= tol


def test_reconstruct_from_raw_data_equals_measure_interface(setup, models):
    _, A, _ = models
    kw = dict(hubs=[setup.hubs["A"]], layouts=[setup.layouts["A"]])
    res = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, errors=setup.errors, seed=4,
                                return_result=True, **kw)
    assert res.mounts is not None  # the default bench's mounts are corrected at nominal
    again = vpt.reconstruct(res.raw, decouple_sensor_mass=True, mounts=[res.mounts["A"]], **kw)
    np.testing.assert_array_equal(again.frf.block(A.labels, A_INPUTS), res.frf.data)
    with pytest.raises(ValidationError, match="must begin with the channels"):
        vpt.reconstruct(res.raw.select(list(res.raw.outputs[1:])), **kw)


# ------------------------------------------------------------------------- error budget
from fbslab.vpt import budget as vbudget  # noqa: E402


def test_geometric_errors_are_two_constant_maps(setup, models):
    """Noise-free, rigid hubs, no sensor mass: the VPT of exact data measured with the true
    geometry is P Y Q^T (budget's cheap path) -- on a subsystem and on the two-hub assembly."""
    params, A, _ = models
    e = setup.benches["issue"].only(*vbudget.GEOMETRIC)
    res = vpt.measure_interface(A, FREQ, A.labels, A_INPUTS, hubs=[setup.hubs["A"]],
                                layouts=[setup.layouts["A"]], errors=e, seed=5,
                                return_result=True)
    P, Q = vbudget.hub_maps(setup.hubs["A"], setup.layouts["A"], res.true_layouts["A"])
    exact = A.frf(FREQ, A.labels, A_INPUTS)
    got = vbudget.apply_maps(exact, {"A": (setup.hubs["A"], P, Q)})
    L = setup.hubs["A"].radius
    # the maps change the data (the test can fail) ...
    assert _scaled_error(got.data, exact.data, A.labels, A_INPUTS, L) > 1e-3
    # ... and equal the bench measurement to round-off (the VPT's bound)
    assert _scaled_error(got.data, res.frf.data, A.labels, A_INPUTS, L) <= _tolerance(res, "A")
    full = reducer.full_model(params, "kramer")
    hubs = [setup.hubs["A"], setup.hubs["B"]]
    dofs = [d for h in hubs for d in h.dofs]
    ab = vpt.measure_interface(full, FREQ, dofs, dofs, hubs=hubs,
                               layouts=[setup.layouts["A"], setup.layouts["B"]], errors=e,
                               seed=7, return_result=True)
    maps = {h.name: (h, *vbudget.hub_maps(h, setup.layouts[h.name], ab.true_layouts[h.name]))
            for h in hubs}
    got = vbudget.apply_maps(full.frf(FREQ, dofs, dofs), maps)
    tol = max(_tolerance(ab, "A"), _tolerance(ab, "B"))
    assert _scaled_error(got.data, ab.frf.data, dofs, dofs, L) <= tol
    with pytest.raises(ValidationError, match="all of"):
        vbudget.apply_maps(A.frf(FREQ, ["A.x2"], ["A.x1"]), {"A": maps["A"]})


def test_mode_peaks_find_a_shifted_single_mode():
    """One mode, H = 1/(wn^2 - w^2 + 2 i zeta wn w): the indicator's peak is at
    wn sqrt(1 - 2 zeta^2); moving wn by 0.1 % moves the found peak by 0.1 %, to a fraction of the
    window's step (the parabola's vertex)."""
    zeta, fn = 0.004, 500.0
    grid = vbudget.peak_windows(np.array([fn]))[0]
    idx = [np.arange(grid.size)]

    def H(f0):
        w, wn = 2 * np.pi * grid, 2 * np.pi * f0
        return (1 / (wn**2 - w**2 + 2j * zeta * wn * w))[:, None, None]

    f1 = vbudget.mode_peaks(H(fn), grid, idx, np.ones((1, 1)))[0]
    f2 = vbudget.mode_peaks(H(fn * 1.001), grid, idx, np.ones((1, 1)))[0]
    step = grid[1] - grid[0]
    assert abs(f1 - fn * np.sqrt(1 - 2 * zeta**2)) < 0.1 * step
    assert abs((f2 - f1) - 0.001 * fn) < 0.1 * step


@pytest.fixture(scope="module")
def budget_case(setup, models):
    """A small run (10 Hz lines, Kramer coupling only) for the budget's functions."""
    from fbslab.pipeline import _distinct

    params, A, B = models
    rigid, joints = reducer.interface(params, "kramer")
    truth = reducer.full_model(params, "kramer")
    labels = list(A.labels) + list(B.labels)
    cin = ["A.theta11", "A.x1", "B.x3", "B.x4"]
    tf = truth.modes().natural_frequencies_hz
    modes = _distinct(tf[(tf >= FREQ[0]) & (tf <= FREQ[-1])])
    return dict(
        freq=FREQ, subsystems={"A": (A, A_INPUTS), "B": (B, B_INPUTS)},
        exact={"A": A.frf(FREQ, A.labels, A_INPUTS), "B": B.frf(FREQ, B.labels, B_INPUTS)},
        hubs=setup.hubs, layouts=setup.layouts, seeds={"A": 1, "B": 2, "AB": 3},
        couplings={"kramer": (list(rigid) + list(joints), truth, truth.frf(FREQ, labels, cin),
                              modes)},
        assembly=truth, pairs=[(j.a, j.b) for j in joints], k_true=[j.k for j in joints],
        labels=labels, coupled_inputs=cin, noise_level=0.01)


def test_budget_of_a_perfect_bench_is_exact(budget_case):
    """No bench error: every figure of the budget's row is exact to round-off."""
    rows = vbudget.error_budget({"perfect": vpt.BenchErrors.none()}, **budget_case)
    assert [(r["bench"], r["source"], r["path"]) for r in rows] == [("perfect", "all", "maps")]
    r = rows[0]
    assert r["frac_min"] >= 1 - 1e-12
    assert r["f_shift_max_pct"] < 1e-9
    assert abs(r["k_error_pct"]) < 1e-6


def test_budget_rows_one_source_at_a_time(setup, budget_case):
    e = setup.benches["issue"].replace(flexibility_hz=None, mass_loading=False)
    rows = vbudget.error_budget({"issue": e}, **budget_case)
    got = {r["source"]: r for r in rows}
    assert list(got) == [*vbudget.GEOMETRIC, "all"]
    assert all(r["path"] == "maps" for r in rows)
    # each source alone moves FRAC below 1 ... and they add up (roughly) in 1 - FRAC
    lost = {s: 1 - got[s]["frac_min_kramer"] for s in got}
    assert min(lost[s] for s in vbudget.GEOMETRIC) > 1e-3
    assert lost["all"] > max(lost[s] for s in vbudget.GEOMETRIC)


def test_geometric_spread(setup, models, budget_case):
    """The joint re-identified with drawn believed geometries: zero stds give zero spread
    (every draw is the nominal geometry); the stated stds give a spread of the size of the
    k error they cause."""
    params, A, B = models
    e = setup.errors.replace(noise=RelativeRMSNoise(0.01))
    full = budget_case["assembly"]
    pairs = budget_case["pairs"]
    res = {}
    for name, model, ins, seed in (("A", A, A_INPUTS, 1), ("B", B, B_INPUTS, 2)):
        res[name] = vpt.measure_interface(model, FREQ, model.labels, ins,
                                          hubs=[setup.hubs[name]], layouts=[setup.layouts[name]],
                                          errors=e, seed=seed, return_result=True)
    hubs = [setup.hubs["A"], setup.hubs["B"]]
    dofs = [d for h in hubs for d in h.dofs]
    res["AB"] = vpt.measure_interface(full, FREQ, dofs, dofs, hubs=hubs,
                                      layouts=[setup.layouts["A"], setup.layouts["B"]],
                                      errors=e, seed=3, return_result=True)
    kw = dict(draws=3, method="in-situ", noise_level=0.01)
    zero = vbudget.geometric_spread(res, setup.hubs, setup.layouts, e.only("noise"), pairs, **kw)
    # every draw is the same computation on the same data: only summation-order round-off
    # (alignment-dependent SIMD sums) can tell them apart, a few ulps of the estimate
    eps = np.finfo(float).eps
    assert zero.failed == 0
    assert np.all(zero.k_std <= 100 * eps * np.abs(zero.k).max(axis=0))
    assert np.all(zero.c_std <= 100 * eps * np.abs(zero.c).max(axis=0))
    assert zero.k_mounts is None and zero.k_std_mounts is None  # no mount scatter stated
    spread = vbudget.geometric_spread(res, setup.hubs, setup.layouts, e, pairs, **kw)
    assert spread.k.shape == (3, 1) and np.all(spread.k_std > 0)
    assert spread.k_std[0] < 0.05 * budget_case["k_true"][0]
    # the stated mount scatter, drawn in the same draws (nominal geometry): its own part
    assert spread.k_mounts.shape == spread.c_mounts.shape == (3, 1)
    assert np.all(spread.k_std_mounts > 0) and np.all(spread.c_std_mounts > 0)
    assert spread.k_std_mounts[0] < 0.01 * budget_case["k_true"][0]
    # every draw is a different set of mounts, per test (A, B, AB each their own sensors)
    d0 = vbudget.drawn_mounts(res["AB"], hubs, e, 10_000, "AB")
    d1 = vbudget.drawn_mounts(res["A"], [setup.hubs["A"]], e, 10_000, "A")
    assert not np.allclose(d0[0], d1[0]) and d0[0].shape == (len(setup.layouts["A"].sensors),)
    assert vbudget.drawn_mounts(res["A"], [setup.hubs["A"]], e.replace(flexibility_scatter=0.0),
                                10_000, "A") is None
    # a direct method makes no score test: no inertance per draw (NaN), the verdicts stay
    assert spread.m.shape == spread.m_all.shape == (3, 1) and np.isnan(spread.m).all()
    assert spread.residual_variance.shape == (3,)
    with pytest.raises(ValidationError, match="draws"):
        vbudget.geometric_spread(res, setup.hubs, setup.layouts, e, pairs, draws=1)


# ------------------------------------------------------------------------- propagated noise
def test_propagate_variance_equals_the_squared_jacobian():
    """Exact references: without decoupling, ``sum_ck Tu_oc^2 V_ck Tf_ik^2`` by explicit loops;
    with the mass decoupling, the variance from a unit variance on one raw entry is the squared
    modulus of the derivative of the full (nonlinear) reconstruction with respect to that entry
    (central differences: truncation O(h^2) ~ 1e-12 relative, round-off eps / h ~ 1e-10)."""
    rng = np.random.default_rng(7)
    nf, n_r, n_c, n_h = 3, 8, 10, 3
    Tu = rng.standard_normal((n_h + 2, n_r))
    Tf = rng.standard_normal((n_h + 2, n_c))
    V = rng.uniform(0.5, 2.0, (nf, n_r, n_c))
    ref = np.zeros((nf, n_h + 2, n_h + 2))
    for o in range(n_h + 2):
        for i in range(n_h + 2):
            for c in range(n_r):
                for k in range(n_c):
                    ref[:, o, i] += Tu[o, c] ** 2 * V[:, c, k] * Tf[i, k] ** 2
    np.testing.assert_allclose(vpt.propagate_variance(Tu, Tf, V), ref, rtol=1e-13)

    H = rng.standard_normal((nf, n_r, n_c)) + 1j * rng.standard_normal((nf, n_r, n_c))
    w = np.array([1.0, 2.0, 3.0])
    M = np.diag([0.05, 0.03, 0.02])
    idx = np.arange(n_h)

    def rec(Hx):
        return vpt.decouple_mass(Tu[None] @ Hx @ Tf.T[None], w, idx, idx, M)

    Y = rec(H)
    h = 1e-5
    for c, k in [(0, 0), (3, 7), (7, 9), (5, 2)]:
        E = np.zeros((nf, n_r, n_c))
        E[:, c, k] = 1.0
        dY = (rec(H + h * E) - rec(H - h * E)) / (2 * h)
        got = vpt.propagate_variance(Tu, Tf, E, Y, w, idx, idx, M)
        np.testing.assert_allclose(got, np.abs(dY) ** 2, rtol=1e-8,
                                   atol=1e-8 * float(np.max(np.abs(dY) ** 2)))


def test_propagated_noise_is_what_the_reconstructed_frfs_carry(setup, models):
    """The noise the joint identification is given for a virtual-point FRF
    (``noise_propagated``, read by fbslab.joint.noise_variance) against the noise the FRF
    really carries (noisy minus noise-free reconstruction, 3 seeds, with the sensor masses
    decoupled). Per entry, the sum of |noise|^2 over N seeds and L lines over its stated
    expectation has mean 1 and relative std 1/sqrt(N L) = 3.1 % (Gamma(N L) for circular
    Gaussian noise): the bound is 5 of those. The channel noise model applied to the
    reconstructed FRFs themselves (the joint's weights before) is off by 0.06-1.9x here."""
    from fbslab.joint import noise_variance

    _, A, _ = models
    freq = FREQ
    ins = ["A.x2", "A.y2", "A.theta22", "A.x1"]
    kw = dict(hubs=[setup.hubs["A"]], layouts=[setup.layouts["A"]])
    noisy = vpt.BenchErrors(noise=RelativeRMSNoise(0.01), mass_loading=True)
    exact = vpt.measure_interface(A, freq, ins, ins, errors=noisy.replace(noise=None), **kw)
    err2, stated, old = 0.0, 0.0, 0.0
    N = 3
    for seed in range(N):
        y = vpt.measure_interface(A, freq, ins, ins, errors=noisy, seed=seed, **kw)
        v, info = noise_variance(y)
        assert info["propagated"]["entries"] == len(ins) ** 2
        err2 = err2 + np.sum(np.abs(y.data - exact.data) ** 2, axis=0)
        stated = stated + np.sum(v, axis=0)
        prov = y.provenance
        del prov["noise_propagated"]
        old = old + np.sum(noise_variance(y.with_data(y.data, prov))[0], axis=0)
    ratio = err2 / stated
    bound = 5.0 / np.sqrt(N * freq.size)
    assert np.all(np.abs(ratio - 1) < bound), ratio
    # the test can fail: the former weights are off by 0.06-1.9x on the hub block, differently
    # per entry; only the directly measured entry (A.x1, A.x1) carries its own channel noise
    r_old = err2 / old
    assert np.max(r_old[:3, :3]) / np.min(r_old[:3, :3]) > 10
    assert abs(r_old[3, 3] - 1) < bound


def test_joint_error_bars_on_virtual_point_data(setup, models):
    """The Kramer joint identified from virtual-point FRFs (1 % channel noise, no geometric or
    mount error, 10 Hz lines, 12 seed sets): the fit is given the noise the reconstructed
    FRFs carry, so (1) its residual variance per complex degree of freedom is 1 -- its sd
    from ~2000 whitened residuals is ~2 %, the bound 5 of those plus the 1/(dof) bias; with
    the channel noise model applied to the reconstructed FRFs (before) it was 0.12 -- and
    (2) the errors of k and c over their stated standard errors are N(0, 1): ``sum z^2`` of
    the 12 sets is chi-square(12), inside its 0.1 % and 99.9 % points (2.21, 32.9) for each
    of k and c (measured: 7.2 and 4.8)."""
    from scipy import stats

    from fbslab.joint import identify_joint

    params, A, B = models
    F = reducer.full_model(params, "kramer")
    _, J = reducer.interface(params, "kramer")
    pairs = [(j.a, j.b) for j in J]
    a, b = [p[0] for p in pairs], [p[1] for p in pairs]
    kw = dict(errors=vpt.BenchErrors(noise=RelativeRMSNoise(0.01)))
    hubs = [setup.hubs["A"], setup.hubs["B"]]
    lays = [setup.layouts["A"], setup.layouts["B"]]
    z, s2, dof = [], [], []
    n = 12
    for s in range(n):
        YA = vpt.measure_interface(A, FREQ, a, a, hubs=hubs[:1], layouts=lays[:1],
                                   seed=1000 + s, **kw)
        YB = vpt.measure_interface(B, FREQ, b, b, hubs=hubs[1:], layouts=lays[1:],
                                   seed=2000 + s, **kw)
        YC = vpt.measure_interface(F, FREQ, a + b, a + b, hubs=hubs, layouts=lays,
                                   seed=3000 + s, **kw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IllConditionedWarning)
            est = identify_joint(YC, [YA, YB], pairs)
        z.append([(est.k[0] - J[0].k) / est.k_std[0], (est.c[0] - J[0].c) / est.c_std[0]])
        s2.append(est.adequacy.residual_variance)
        dof.append(est.adequacy.dof)
    z = np.array(z)
    sd = 1.0 / np.sqrt(2 * np.median(dof))  # of s^2 (2 dof real residuals per complex one)
    assert abs(np.median(s2) - 1.0) < 5 * sd, (np.median(s2), sd)
    lo, hi = stats.chi2.ppf([0.001, 0.999], n)
    chi = np.sum(z**2, axis=0)
    assert np.all((chi > lo) & (chi < hi)), (chi, lo, hi)
