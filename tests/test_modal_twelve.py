"""Exactness of the speed-ups of the fit on the 12 x 1 x 15000 benchmark file (issue 11, speed).

Each fast path against the exact reference it replaces:

* :func:`fbslab.modal.lsfd._assembled_P` (basis columns copied from the kept designs) against
  :func:`fbslab.modal.lsfd.basis`, bit for bit, and the copy by runs of columns against a
  fancy-indexed copy;
* :func:`fbslab.modal.lsfd._stacked_qr` against one ``numpy.linalg.qr`` per group, bit for bit;
* :func:`fbslab.modal.lsfd._residual_factor` (kept per lines and terms) against its QR;
* the Fortran-ordered scaled design of :func:`fbslab.modal.lsfd._factor` against the C-ordered
  one: the same orthonormal factor to ``O(eps cond)``;
* :func:`fbslab.modal.lsfd.pseudo_pole_test` on the kept design: the same test as on its own
  factor, and its factor reused by the significance of the same model;
* the batched Cauchy sums of :func:`fbslab.modal.lsfd.lsfd_normal` against one set per call;
* the picker's MAC matrix and clustering distance (no hypot) against the modulus / hypot
  expressions to a few ulps, and :func:`fbslab.modal.picker.coincident`'s early exit against
  the full test;
* :func:`fbslab.modal.poles._median` against ``numpy.median``;
* :func:`fbslab.modal.fit.peak_count` with one input against the batched SVD.
"""

import importlib

import numpy as np
import pytest
from _solo_evidence_ref import projected_pairs, solo_tolerance

from fbslab.modal import lsfd as lsfd_mod
from fbslab.modal import picker as picker_mod
from fbslab.modal import poles as poles_mod
from fbslab.modal.varpro import orthonormal_factor

EPS = np.finfo(float).eps
fitmod = importlib.import_module("fbslab.modal.fit")  # (fbslab.modal.fit is the function)
QUANTITIES = ("receptance", "mobility", "accelerance")


def _poles(rng, n, f_lo, f_hi, z_lo=0.002, z_hi=0.08):
    fn = rng.uniform(f_lo, f_hi, n)
    z = rng.uniform(z_lo, z_hi, n)
    return 2 * np.pi * fn * (-z + 1j * np.sqrt(1 - z * z))


def _P(poles, omega, quantity, lower, n_upper):
    G = lsfd_mod.basis(poles, omega, quantity, lower, n_upper)
    return np.concatenate([G.real, G.imag], axis=0), G


@pytest.mark.parametrize("quantity", QUANTITIES)
def test_assembled_design_is_the_basis_bit_for_bit(quantity):
    rng = np.random.default_rng(7)
    omega = 2 * np.pi * np.sort(rng.uniform(1.0, 3000.0, 2001))
    lam = _poles(rng, 30, 10.0, 3000.0, 0.001, 0.3)
    P, G = _P(lam, omega, quantity, True, 4)
    perm = np.concatenate([np.arange(10, 30), np.arange(10)])
    ref = np.concatenate([P[:, perm], P[:, 30 + perm], P[:, 60:]], axis=1)
    with lsfd_mod.design_scope():
        a = lsfd_mod._design(lam[:14], omega, quantity, True, 4)
        assert a.P.shape == (2 * omega.size, 28 + 10)  # computed: 14 poles, residual terms
        b = lsfd_mod._design(lam[20:], omega, quantity, False, 2)
        assert b.P.shape[1] == 20 + 4  # other residual terms: its pole columns are shared
        d = lsfd_mod._design(lam[perm], omega, quantity, True, 4)
        assert np.array_equal(d.P, ref)  # columns from a, b and six computed
        assert np.array_equal(d.G, np.concatenate([G[:, perm], G[:, 30 + perm], G[:, 60:]],
                                                  axis=1))
        sc = np.linalg.norm(P, axis=0)
        assert np.array_equal(d.sc, np.concatenate([sc[perm], sc[30 + perm], sc[60:]]))
        # no residual terms, and a design whose every column is copied
        e = lsfd_mod._design(lam[:5], omega, quantity, False, 0)
        assert np.array_equal(e.P, np.concatenate([P[:, :5], P[:, 30:35]], axis=1))
    # outside a scope nothing is shared: the basis itself
    d = lsfd_mod._design(lam, omega, quantity, True, 4)
    assert np.array_equal(d.P, P)


def test_copy_by_runs_is_the_fancy_indexed_copy():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((50, 40))
    for _ in range(50):
        k = int(rng.integers(0, 30))
        dst = np.sort(rng.choice(40, k, replace=False))
        src = rng.permutation(40)[:k]
        src[: k // 2] = np.sort(src[: k // 2])  # some runs
        out, ref = np.zeros((50, 40)), np.zeros((50, 40))
        lsfd_mod._copy_columns(out, dst, A, src)
        ref[:, dst] = A[:, src]
        assert np.array_equal(out, ref)


def test_stacked_qr_is_one_qr_per_group():
    rng = np.random.default_rng(4)
    W = rng.standard_normal((40, 40))
    groups = [[r, 20 + r] for r in range(12)] + [[1, 21, 5, 25], [2, 22, 6, 26]] + [[3]]
    for g, U in zip(groups, lsfd_mod._stacked_qr(W, groups)):
        assert np.array_equal(U, np.linalg.qr(W[:, g])[0])


def test_residual_factor_is_kept_within_a_scope_only():
    rng = np.random.default_rng(5)
    omega = 2 * np.pi * np.arange(1, 1501, dtype=float)
    lam = _poles(rng, 6, 50.0, 1400.0)
    P, _ = _P(lam, omega, "accelerance", True, 3)
    sc = np.linalg.norm(P, axis=0)
    ref = np.linalg.qr(P[:, 12:] / sc[12:])[0]
    with lsfd_mod.design_scope():
        Q1 = lsfd_mod._residual_factor(lsfd_mod._design(lam, omega, "accelerance", True, 3))
        Q2 = lsfd_mod._residual_factor(lsfd_mod._design(lam[:3], omega, "accelerance", True, 3))
        assert Q2 is Q1 and np.array_equal(Q1, ref)
        Q3 = lsfd_mod._residual_factor(lsfd_mod._design(lam, omega, "accelerance", True, 1))
        assert Q3.shape[1] == 4
    Q4 = lsfd_mod._residual_factor(lsfd_mod._design(lam, omega, "accelerance", True, 3))
    assert Q4 is not Q1 and np.array_equal(Q4, ref)


def test_fortran_ordered_design_gives_the_same_factor():
    rng = np.random.default_rng(6)
    omega = 2 * np.pi * np.arange(1, 3001, dtype=float)
    lam = _poles(rng, 12, 50.0, 2900.0)
    P, _ = _P(lam, omega, "accelerance", True, 4)
    sc = np.linalg.norm(P, axis=0)
    F = lsfd_mod._scaled_fortran(P, sc)
    assert F.flags.f_contiguous and np.array_equal(F, P / sc)
    Qc, Rc, mc = orthonormal_factor(P / sc)
    Qf, Rf, mf = orthonormal_factor(F)
    assert mc == mf == "cholesky-qr2"
    sv = np.linalg.svd(Rc, compute_uv=False)
    tol = 1e2 * EPS * sv[0] / sv[-1]  # the projections agree to O(eps cond)
    assert np.abs(Qf @ Qf.T[:, :50] - Qc @ Qc.T[:, :50]).max() <= tol
    assert np.abs(Qf.T @ Qf - np.eye(Qf.shape[1])).max() <= 1e2 * EPS
    assert np.abs(Qf @ Rf - P / sc).max() <= 1e2 * EPS


def test_pseudo_pole_test_on_the_kept_design(monkeypatch):
    rng = np.random.default_rng(8)
    omega = 2 * np.pi * np.arange(100, 2101, dtype=float)
    lam = _poles(rng, 5, 150.0, 2000.0)
    R = rng.standard_normal((6, 5)) + 1j * rng.standard_normal((6, 5))
    H = lsfd_mod.synthesise(lam, R, np.zeros(6, complex), np.zeros((6, 1), complex), omega,
                            "receptance")
    H = H + 1e-3 * (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape))
    Hw = H / np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    sides = {"lower": lsfd_mod.pseudo_poles(100.0, 2100.0, 1.0, True, False),
             "upper": lsfd_mod.pseudo_poles(100.0, 2100.0, 1.0, False, True)}
    ref = lsfd_mod.pseudo_pole_test(lam, omega, Hw, sides, "receptance", True, 2)
    calls = []
    real = lsfd_mod.orthonormal_factor
    monkeypatch.setattr(lsfd_mod, "orthonormal_factor", lambda P: calls.append(P.shape)
                        or real(P))
    with lsfd_mod.design_scope():
        out = lsfd_mod.pseudo_pole_test(lam, omega, Hw, sides, "receptance", True, 2)
        assert len(calls) == 1
        allp = np.concatenate([lam, sides["lower"], sides["upper"]])
        # the significance of the same model (its poles in another order): no new factor
        lsfd_mod.significance(allp[::-1], omega, Hw, "receptance", True, 2)
        assert len(calls) == 1
    for side in sides:
        assert out[side]["keep"] == ref[side]["keep"]
        assert out[side]["penalty"] == ref[side]["penalty"]
        # the same factorisation (a Fortran-ordered copy of the same matrix): round-off only
        assert abs(out[side]["gain"] - ref[side]["gain"]) <= 1e-8 * max(abs(ref[side]["gain"]),
                                                                           1.0)


def test_lsfd_normal_batched_sums_equal_one_set_per_call(monkeypatch):
    rng = np.random.default_rng(9)
    omega = 2 * np.pi * 0.5 * np.arange(2, 6001)
    H = rng.standard_normal((omega.size, 3)) + 1j * rng.standard_normal((omega.size, 3))
    sets = [_poles(rng, k, 20.0, 2900.0) for k in (3, 7, 11, 2, 9)]
    monkeypatch.setattr(lsfd_mod, "CAUCHY_CHUNK", 5)  # several calls, sets cut across them
    out = lsfd_mod.lsfd_normal(sets, omega, H, "mobility", True, 2)
    for lam, res in zip(sets, out):
        single = lsfd_mod.lsfd_normal(lam, omega, H, "mobility", True, 2)
        tol = 1e2 * EPS * single[3] ** 2  # normal equations: O(eps cond^2)
        ref = max(np.abs(y).max(initial=0.0) for y in single[:3])
        for x, y in zip(res[:3], single[:3]):
            assert np.abs(x - y).max(initial=0.0) <= tol * ref
        assert abs(res[3] - single[3]) <= tol * single[3]


def _mac_reference(a, b):
    num = np.abs(np.conj(a) @ b.T) ** 2
    den = np.sum(np.abs(a) ** 2, axis=1)[:, None] * np.sum(np.abs(b) ** 2, axis=1)[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, 0.0)


def test_mac_matrix_and_cluster_distance_equal_the_modulus_expressions(monkeypatch):
    rng = np.random.default_rng(10)
    k = 400
    a = rng.standard_normal((k, 12)) + 1j * rng.standard_normal((k, 12))
    a[7] = 0.0
    a[8] = a[9] * (1 + 1e-9j)  # MAC ~ 1
    M = picker_mod._mac_matrix(a, a)
    ref = _mac_reference(a, a)
    assert np.array_equal(M == 0, ref == 0)
    # unit rows, Re^2 + Im^2 against |.|^2 / (|a|^2 |b|^2): a few ulps of 1 (at most about
    # 2 (n + 2) eps for n = 12 components)
    assert np.abs(M - ref).max() <= 2 * (12 + 2) * EPS
    # the distance and the labels against the hypot form
    f = np.exp(rng.uniform(3, 8, k))
    z = np.exp(rng.uniform(-6, -2, k))
    order = rng.integers(1, 80, k)
    opt = picker_mod.PickerOptions()
    seen = {}
    real = picker_mod.linkage

    def capture(y, method):
        seen["y"] = y.copy()
        return real(y, method=method)

    monkeypatch.setattr(picker_mod, "linkage", capture)
    labels = picker_mod._cluster(f, z, order, a, opt)
    lf, lz = np.log(f), np.log(z)
    D = np.hypot((lf[:, None] - lf[None, :]) / opt.cluster_freq,
                 (lz[:, None] - lz[None, :]) / opt.cluster_damping)
    D = D + np.maximum(1 - ref, 0.0) / picker_mod.MAC_SCALE
    np.fill_diagonal(D, 0.0)
    D = 0.5 * (D + D.T)
    iu = np.triu_indices(k, 1)
    # the MAC's few ulps over MAC_SCALE, and a few ulps of the square root (hypot's own)
    assert np.all(np.abs(seen["y"] - D[iu])
                  <= 2 * (12 + 2) * EPS / picker_mod.MAC_SCALE + 4 * EPS * D[iu])
    lab_ref = picker_mod.fcluster(real(D[iu], method="average"), t=1.0, criterion="distance")
    # the same partition (cluster labels may be numbered differently only after the split)
    assert len(set(zip(labels, lab_ref))) == len(set(labels)) == len(set(lab_ref))


def _coincident_reference(c, d, orders_c, orders_d, f_c, f_d):
    """The test without the early exit (the code before it)."""
    zmax = max(c["damping_ratio"], d["damping_ratio"])
    shared = np.intersect1d(orders_c, orders_d)
    if shared.size == 0:
        df = abs(c["frequency_hz"] / d["frequency_hz"] - 1)
        return "split" if df < picker_mod.COINCIDENT * zmax else ""
    if abs(c["pole"] - d["pole"]) >= picker_mod.COINCIDENT * zmax * abs(c["pole"]):
        return ""
    return "check"


def test_coincident_early_exit_decides_as_the_full_test():
    rng = np.random.default_rng(12)
    n_far = 0
    for _ in range(3000):
        def cl():
            f = 100.0 * (1 + rng.normal(0, 0.02))
            zr = float(rng.uniform(0.001, 0.05))
            p = 2 * np.pi * f * (-zr + 1j * np.sqrt(1 - zr * zr))
            return dict(pole=complex(p), frequency_hz=float(abs(p) / (2 * np.pi)),
                        damping_ratio=zr, freq_spread=1e-3)
        c, d = cl(), cl()
        oc = np.unique(rng.integers(1, 40, 8))
        od = np.unique(rng.integers(1 if rng.random() < 0.5 else 41, 80, 8))
        fc, fd = c["frequency_hz"] * np.ones(oc.size), d["frequency_hz"] * np.ones(od.size)
        ref = _coincident_reference(c, d, oc, od, fc, fd)
        got = picker_mod.coincident(c, d, oc, od, fc, fd)
        if ref != "check":
            assert got == ref
        n_far += ref == ""
    assert n_far > 100  # the early exit is exercised


def test_median_is_numpys():
    rng = np.random.default_rng(13)
    for n in (1, 2, 3, 10, 11, 160):
        x = rng.standard_normal(n)
        assert poles_mod._median(x) == float(np.median(x))
    x = np.array([1.0, 1.0, 2.0, 2.0])
    assert poles_mod._median(x) == float(np.median(x)) == 1.5


def test_peak_count_of_one_input_is_the_svd_count():
    rng = np.random.default_rng(14)
    freq = np.linspace(1, 1000, 4000)
    fn = np.array([100.0, 230.0, 231.5, 480.0, 700.0, 910.0])
    H = sum(1.0 / (f0**2 - freq**2 + 2j * 0.01 * f0 * freq) for f0 in fn)
    H3 = (H[:, None] * rng.standard_normal(12)[None, :])[:, :, None]
    H3 = H3 + 1e-4 * np.abs(H3).max() * rng.standard_normal(H3.shape)
    s_svd = np.linalg.svd(H3, compute_uv=False)[:, 0]
    s_norm = np.linalg.norm(H3[:, :, 0], axis=1)
    assert np.abs(s_svd - s_norm).max() <= 4 * EPS * s_norm.max()
    n = fitmod.peak_count(H3)
    s1 = 20 * np.log10(np.maximum(s_svd, 1e-300 + 1e-12 * s_svd.max()))
    assert n == fitmod.prominent_peaks(s1, 3.0).size >= 4
    # one output, several inputs: the same path
    assert fitmod.peak_count(np.transpose(H3, (0, 2, 1))) == n


def test_derived_factor_applied_without_forming_it():
    """A factor derived from a superset (``Q = Q_e Q'``) applied as ``Q_e (Q' X)``: the same
    products as the formed ``Q`` to ``O(eps)`` (the order of the products), chained over two
    derivations, and the formed ``Q`` orthonormal."""
    rng = np.random.default_rng(15)
    omega = 2 * np.pi * np.arange(1, 2001, dtype=float)
    lam = _poles(rng, 10, 30.0, 1900.0)
    Y = rng.standard_normal((2 * omega.size, 3))
    with lsfd_mod.design_scope():
        e = lsfd_mod._design(lam, omega, "mobility", True, 2)
        lsfd_mod._factor_r(e)
        d1 = lsfd_mod._design(lam[[7, 1, 3, 5, 0, 2]], omega, "mobility", True, 2)
        lsfd_mod._factor_r(d1)
        d2 = lsfd_mod._design(lam[[3, 0]], omega, "mobility", True, 2)
        lsfd_mod._factor_r(d2)
        assert d1._qr[0] is None and d1.parent[0] is e
        for d in (d2, d1):  # d2 first: its chain is applied before d1's Q is formed
            X = rng.standard_normal((d.R.shape[0], 4))
            lazy = lsfd_mod._Q_times(d, X)
            lazy_rows = lsfd_mod._Q_times(d, X, slice(100, 700))
            lazy_t = lsfd_mod._QT_times(d, Y)
            Q = d.Q  # formed now
            assert np.abs(Q.T @ Q - np.eye(Q.shape[1])).max() <= 1e2 * EPS
            scale = np.abs(X).sum(axis=0).max()
            assert np.abs(lazy - Q @ X).max() <= 1e2 * EPS * scale
            assert np.abs(lazy_rows - Q[100:700] @ X).max() <= 1e2 * EPS * scale
            assert np.abs(lazy_t - Q.T @ Y).max() <= 1e2 * EPS * np.abs(Y).sum(axis=0).max()
            # Q R is the design
            assert np.abs(Q @ d.R - d.P / d.sc).max() <= 1e3 * EPS


def test_evidence_on_a_derived_factor_equals_the_gram_path():
    """The evidence of a pole set held by a kept factored design (the picker's significance
    design with the pseudo-poles) comes from the derived factor: the same evidence and noise
    variances as the Gram path of a fresh design, to the Gram path's O(eps cond^2)."""
    from fbslab.modal.evidence import evidence

    rng = np.random.default_rng(16)
    omega = 2 * np.pi * np.arange(100, 2101, dtype=float)
    lam = _poles(rng, 6, 150.0, 2000.0)
    R = rng.standard_normal((4, 6)) + 1j * rng.standard_normal((4, 6))
    H = lsfd_mod.synthesise(lam, R, np.zeros(4, complex), np.zeros((4, 1), complex), omega,
                            "accelerance")
    H = H + 1e-3 * np.abs(H).mean() * (rng.standard_normal(H.shape)
                                       + 1j * rng.standard_normal(H.shape))
    pseudo = lsfd_mod.pseudo_poles(100.0, 2100.0, 1.0)
    E0, s0 = evidence(lam, omega, H, "accelerance", True, 2)  # Gram path (no scope)
    with lsfd_mod.design_scope():
        big = lsfd_mod._design(np.concatenate([lam, pseudo]), omega, "accelerance", True, 2)
        lsfd_mod._factor_r(big)
        E1, s1 = evidence(lam, omega, H, "accelerance", True, 2)
        d = lsfd_mod._design(lam, omega, "accelerance", True, 2)
        assert d.parent is not None and d.parent[0] is big  # derived, not a Gram factor
        cond = np.linalg.cond(d.R)
    tol = 1e2 * EPS * cond**2
    assert np.abs(E1 - E0).max() <= tol * E0.max()
    assert np.abs(s1 - s0).max() <= tol * s0.max()


def test_lsfd_normal_stacked_linalg_is_the_per_set_linalg(monkeypatch):
    """Stacked eigenvalues, Cholesky factors and the potrs solve per set size: the same numbers
    as one set per call with ``numpy.linalg.eigvalsh`` / ``cholesky`` and
    ``scipy.linalg.cho_solve`` (the same LAPACK routines), through the public function with
    Cauchy sums computed point by point (the same numbers however the points are batched)."""
    import scipy.linalg as sla

    def pointwise(mu, s, Z, block=None, blocks=None):
        return np.array([-(1.0 / (s - x)) @ Z for x in np.atleast_1d(mu)]).reshape(-1, Z.shape[1])

    monkeypatch.setattr(lsfd_mod, "cauchy_sums", pointwise)
    rng = np.random.default_rng(17)
    omega = 2 * np.pi * 0.5 * np.arange(2, 1201)
    H = rng.standard_normal((omega.size, 3)) + 1j * rng.standard_normal((omega.size, 3))
    sets = [_poles(rng, k, 20.0, 590.0) for k in (3, 3, 5, 3, 5)]
    out = lsfd_mod.lsfd_normal(sets, omega, H, "receptance", True, 1)
    for lam, res in zip(sets, out):
        ref = lsfd_mod.lsfd_normal(lam, omega, H, "receptance", True, 1)
        for x, y in zip(res, ref):
            assert np.array_equal(x, y)
    Ns = rng.standard_normal((4, 6, 6))
    Ns = Ns @ Ns.transpose(0, 2, 1) + 6 * np.eye(6)
    b = rng.standard_normal((6, 2))
    ev, L = np.linalg.eigvalsh(Ns), np.linalg.cholesky(Ns)
    for k in range(4):
        assert np.array_equal(ev[k], np.linalg.eigvalsh(Ns[k]))
        assert np.array_equal(L[k], np.linalg.cholesky(Ns[k]))
        c, info = lsfd_mod.dpotrs(L[k], b, lower=1)
        assert info == 0 and np.array_equal(c, sla.cho_solve((L[k], True), b))


def test_shared_residual_by_the_projection_equals_the_coefficients():
    """:func:`fbslab.modal.uncertainty._shared_residual` on a well-conditioned design: the
    residual ``Yr - Q Q^T Yr`` against ``Yr - P c`` (the LSFD coefficients), to O(eps cond)."""
    from fbslab.modal.uncertainty import _shared_residual

    rng = np.random.default_rng(18)
    omega = 2 * np.pi * np.arange(1, 1501, dtype=float)
    lam = _poles(rng, 7, 30.0, 1400.0)
    Y = rng.standard_normal((omega.size, 2)) + 1j * rng.standard_normal((omega.size, 2))
    r, c, Q = _shared_residual(lam, omega, Y, "receptance", True, 1)
    P, _ = _P(lam, omega, "receptance", True, 1)
    Yr = np.concatenate([Y.real, Y.imag])
    cond = np.linalg.cond(P / np.linalg.norm(P, axis=0))
    assert np.abs(r - (Yr - P @ c)).max() <= 1e2 * EPS * cond * np.abs(Yr).max()
    assert np.abs(Q.T @ r).max() <= 1e2 * EPS * np.abs(Yr).max() * np.sqrt(Yr.shape[0])


def test_noise_variance_of_the_stacked_residual_is_the_complex_ones():
    from fbslab.modal.evidence import _noise_variance, noise_variance

    rng = np.random.default_rng(19)
    e = rng.standard_normal((401, 5)) + 1j * rng.standard_normal((401, 5))
    v = noise_variance(e, 12)
    assert np.array_equal(v, _noise_variance(e.real.copy(), e.imag.copy(), 12))
    ref = np.median(np.abs(e) ** 2, axis=0) / np.log(2.0) / (1 - 12 / 802)
    assert np.abs(v - ref).max() <= 4 * EPS * ref.max()


def test_solo_evidence_on_the_factor_equals_the_projection_of_the_lines():
    """:func:`fbslab.modal.evidence.solo_evidence` from a factored design (coefficient space,
    ``(I - V V^T) R_r`` and ``z = Q^T y``) against the projection over the lines (no factor:
    outside a scope): to ``1e2 eps`` times the condition of each projected pair and of the
    residual-term block, as the projection itself (tests/test_modal_gram.py), and the test can
    fail (one line less moves it by far more)."""
    from fbslab.modal.evidence import solo_evidence

    rng = np.random.default_rng(20)
    omega = 2 * np.pi * np.arange(100, 2101, dtype=float)
    lam = _poles(rng, 6, 150.0, 2000.0)
    H = rng.standard_normal((omega.size, 3)) + 1j * rng.standard_normal((omega.size, 3))
    sigma2 = np.full(3, 1e-2)
    ref = solo_evidence(lam, omega, H, sigma2, "accelerance", True, 2)  # over the lines
    pseudo = lsfd_mod.pseudo_poles(100.0, 2100.0, 1.0)
    with lsfd_mod.design_scope():
        lsfd_mod._factor_r(lsfd_mod._design(np.concatenate([lam, pseudo]), omega,
                                            "accelerance", True, 2))
        E = solo_evidence(lam, omega, H, sigma2, "accelerance", True, 2)
        d = lsfd_mod._design(lam, omega, "accelerance", True, 2)
        assert d.parent is not None  # the factored path was taken
    _, pairs, cond_r = projected_pairs(lam, omega)
    for r, g in enumerate(pairs):
        assert abs(E[r] - ref[r]) <= solo_tolerance(g, cond_r) * ref[r]
    short = solo_evidence(lam, omega[:-1], H[:-1], sigma2, "accelerance", True, 2)
    assert np.abs(short - ref).max() > 1e3 * np.abs(E - ref).max()


@pytest.mark.parametrize("outside", [0, 3])
def test_aberth_with_every_root_inside_the_unit_circle_and_not(outside):
    """:func:`fbslab.modal.poles._poly_roots` (buffers; the ``where`` branches skipped when every
    approximation is inside the unit circle) against ``numpy.roots`` of the same real
    polynomial, root by root within ``1e3 n eps kappa`` (Wilkinson's condition number), started
    from the roots perturbed by 1e-3 as the previous order's roots are."""
    rng = np.random.default_rng(21 + outside)
    k = 20
    r = 0.95 * np.exp(1j * rng.uniform(0.1, 3.0, k)) * rng.uniform(0.6, 1.0, k)
    r[:outside] *= 1.2 / np.abs(r[:outside])  # a few outside the unit circle (reversed branch)
    roots = np.concatenate([r, np.conj(r)])
    c = np.real(np.poly(roots))[::-1]  # ascending, monic
    c = c / c[-1]
    start = roots * (1 + 1e-3 * (rng.standard_normal(roots.size)
                                 + 1j * rng.standard_normal(roots.size)))
    z = poles_mod._poly_roots(c, start)
    assert z is not None
    ref = np.roots(c[::-1])
    n = ref.size
    dp = np.polyval(np.polyder(c[::-1]), ref)
    kappa = (np.abs(c)[None, :] * np.abs(ref)[:, None] ** np.arange(c.size)).sum(1) \
        / (np.abs(dp) * np.abs(ref))
    err = np.abs(z[:, None] - ref[None, :]).min(axis=0) / np.abs(ref)
    assert np.all(err <= 1e3 * n * EPS * kappa)
    assert (np.abs(z) > 1).sum() == 2 * outside  # both branches exercised as meant
