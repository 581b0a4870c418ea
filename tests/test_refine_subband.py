"""Sub-band pole refinement (issue 11, speed): groups of close poles refined on the lines near
them, then all free poles polished on all the lines. On well-determined poles it must reach
the optimum of the full-data refinement (``subband=False``) within a small fraction of the
poles' standard errors (:func:`fbslab.modal.uncertainty.pole_uncertainty`), with the same
revert decisions."""

from __future__ import annotations

import numpy as np
import pytest

from fbslab.modal import lsfd
from fbslab.modal.lsfd import _subband_groups, basis, refine_poles
from fbslab.modal.uncertainty import pole_uncertainty

OMEGA = 2 * np.pi * np.arange(20.0, 420.0, 0.25)  # 1600 lines


def _poles(fn, zeta):
    wn = 2 * np.pi * np.asarray(fn, float)
    return wn * (-np.asarray(zeta) + 1j * np.sqrt(1 - np.asarray(zeta) ** 2))


def _data(lam, n_cols, seed, level=0.01):
    rng = np.random.default_rng(seed)
    G = basis(lam, OMEGA, "receptance", True, 1)
    C = rng.standard_normal((G.shape[1], n_cols))
    H = G @ C
    H /= np.sqrt(np.mean(np.abs(H) ** 2, axis=0))
    noise = rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)
    return H + level / np.sqrt(2) * noise


def _std(poles, fixed, H, w):
    u = pole_uncertainty(poles, fixed, OMEGA, H, w, "receptance", True, 1)
    std = np.sqrt(np.stack([u.covariance[:, 0, 0], u.covariance[:, 1, 1]], axis=1))
    assert np.isfinite(std).all()
    return std


def _both(start, H, fixed):
    """Sub-band + polish against the full refinement, both run to the ftol / xtol optimum
    (``stat_tol=0``: the comparison is then of two optima, not of two stopping points)."""
    w = np.ones(H.shape[1])
    sub, info_s = refine_poles(start, OMEGA, H, w, fixed=fixed, stat_tol=0.0, subband=True)
    full, info_f = refine_poles(start, OMEGA, H, w, fixed=fixed, stat_tol=0.0, subband=False)
    return sub, info_s, full, info_f, w


def _assert_same_optimum(sub, info_s, full, info_f, fixed, H, w, start):
    assert info_s["subband"] is not None  # the sub-band path was taken
    assert info_f["subband"] is None
    assert info_s["reverted"] == info_f["reverted"]
    free = np.ones(full.size, bool)
    free[info_f["reverted"]] = False
    std = _std(full[free], np.concatenate([full[~free], fixed]), H, w)
    d = sub[free] - full[free]
    d = np.stack([d.real, d.imag], axis=1)
    # both at the ftol = xtol = 1e-12 optimum of the same cost: the distance is the optimiser's
    # tolerance, far below 1e-3 standard errors (a wrong basin is >> 1 standard error away)
    assert (np.abs(d) < 1e-3 * std).all()
    assert np.abs(start[free] - full[free]).max() > 5 * std.max()  # there was work to do
    np.testing.assert_array_equal(sub[~free], start[~free])  # reverted: back at the start
    assert info_s["cost_end"] == pytest.approx(info_f["cost_end"], rel=1e-9)


def test_groups_follow_the_half_power_bands():
    lam = _poles([100.0, 100.4, 200.0, 300.0], 0.005)  # the first two 0.4 % apart
    groups = _subband_groups(lam, OMEGA, 20)
    assert [list(g) for g, _ in groups] == [[0, 1], [2], [3]]
    for g, lines in groups:
        wd, hw = lam[g].imag, -lam[g].real
        assert np.all(np.diff(lines) > 0)
        # every line within SUBBAND_HALFWIDTHS half-widths of the group's poles is in
        inside = ((OMEGA >= np.min(wd - lsfd.SUBBAND_HALFWIDTHS * hw))
                  & (OMEGA <= np.max(wd + lsfd.SUBBAND_HALFWIDTHS * hw)))
        assert set(np.flatnonzero(inside)) <= set(lines)
        assert lines.size >= lsfd.SUBBAND_MIN_LINES
    # a window narrower than the minimum is widened about its centre
    narrow = _subband_groups(_poles([200.0], 1e-5), OMEGA, 20)[0][1]
    assert narrow.size == lsfd.SUBBAND_MIN_LINES
    assert abs(np.median(OMEGA[narrow]) - 2 * np.pi * 200.0) < 2 * np.pi * 0.5


def test_separated_modes_reach_the_full_data_optimum():
    lam = _poles([60.0, 150.0, 240.0, 330.0], 0.01)
    fixed = _poles([440.0], 0.05)
    H = _data(np.concatenate([lam, fixed]), 4, 3)
    start = lam * (1 + 2e-3) + 0.3 * lam.real
    sub, info_s, full, info_f, w = _both(start, H, fixed)
    assert len(info_s["subband"]["groups"]) == 4
    assert all(g["lines"] < OMEGA.size for g in info_s["subband"]["groups"])
    _assert_same_optimum(sub, info_s, full, info_f, fixed, H, w, start)


def test_close_pair_is_refined_together_and_reaches_the_full_data_optimum():
    lam = _poles([100.0, 100.5, 250.0], 0.005)  # a pair 0.5 % apart
    fixed = _poles([440.0], 0.05)
    H = _data(np.concatenate([lam, fixed]), 6, 5)
    start = lam * (1 + 5e-4) + 0.2 * lam.real
    sub, info_s, full, info_f, w = _both(start, H, fixed)
    assert [g["poles"] for g in info_s["subband"]["groups"]] == [[2], [0, 1]]
    _assert_same_optimum(sub, info_s, full, info_f, fixed, H, w, start)


def test_a_pole_that_runs_to_its_bound_is_reverted_in_both():
    lam = _poles([80.0, 200.0, 320.0], 0.01)
    fixed = _poles([440.0], 0.05)
    H = _data(np.concatenate([lam, fixed]), 4, 7)
    ghost = _poles([140.0], 0.05)  # no mode there: it runs off to absorb a neighbour
    start = np.concatenate([lam * (1 + 2e-3) + 0.3 * lam.real, ghost])
    sub, info_s, full, info_f, w = _both(start, H, fixed)
    assert info_f["reverted"] == [3]  # the case is what it claims
    _assert_same_optimum(sub, info_s, full, info_f, fixed, H, w, start)


def test_one_group_over_most_lines_takes_the_full_path():
    lam = _poles([100.0], 0.2)  # half-power band wider than half the data
    H = _data(lam, 3, 11)
    w = np.ones(3)
    _, info = refine_poles(lam * 1.01, OMEGA, H, w, subband=True)
    assert info["subband"] is None
