# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 05 · Measuring the hub with a virtual point
#
# Notebooks 02 and 03 coupled the reducer's subsystems at `A.x2, A.y2, A.theta22` (and
# `B.x3, B.y3, B.theta31`): the translations **and the torsion** of a coupling hub. No bench
# measures a torsion directly, and no hammer applies a pure moment. What a test engineer does
# measure is accelerometer channels on the coupling flange and hammer impacts at known points
# and directions. The **virtual point transformation** (VPT; de Klerk, Rixen & Voormeeren,
# *AIAA J.* 46(5), 2008; van der Seijs, van den Bosch, Rixen & de Klerk, COMPDYN 2013)
# reconstructs the hub's $x, y, \theta$ from them, assuming the flange moves as a rigid body.
#
# You will
#
# 1. look at the hub layouts (where the sensors and impacts are);
# 2. measure sensor responses to impacts and reconstruct `A.x2, A.y2, A.theta22` by VPT;
# 3. check that the reconstruction is exact on a perfect bench;
# 4. read the consistency indicators, on the default bench, on a hand-made bench and with one
#    sensor misplaced by 5 mm;
# 5. remove the sensors' own mass from the data (decoupling);
# 6. run the whole virtual test (fit, coupling, joint identification; `fbslab run` measures
#    the hubs this way by default), with error bars that include the geometric uncertainty,
#    and read its error budget.

# %%
# %matplotlib inline
import dataclasses
import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import Markdown, display

from fbslab import pipeline, vpt
from fbslab.models import reducer
from fbslab.plot.vpt import consistency_figure, layout_figure
from fbslab.report import budget_table
from fbslab.virtual import RelativeRMSNoise, frequency_grid

pd.set_option("display.float_format", lambda x: f"{x:.4g}")
pd.set_option("display.width", 130)
setup = vpt.load_setup()  # the embedded data/vpt.toml: hubs, layouts, default bench errors
A, B = reducer.subsystems()
freq = frequency_grid(100.0, 3500.0, 4.0)  # Hz
hubA, layA = setup.hubs["A"], setup.layouts["A"]
print(hubA)
print(layA.description, "|", setup.layouts["B"].description)

# %% [markdown]
# ## 1. The layouts
#
# Hub A carries 3 triaxial sensors at 120° on a 32 mm radius (6 in-plane channels; the axial
# channel reads nothing in this planar model and is dropped); hub B 6 uniaxial sensors
# (3 tangential, 3 radial). Each hub is hit at 9 points: 3 radial hits on the 40 mm rim and
# 6 tangential hits on impact cubes at 36 mm, which give the moment arm for the torsion.
# The virtual point is the shaft axis (`+`).

# %%
fig = layout_figure([setup.hubs["A"], setup.hubs["B"]], [setup.layouts["A"], setup.layouts["B"]])
plt.show()

# %% [markdown]
# ## 2. From channels and impacts to the virtual point
#
# A channel with direction $e$ at the point $r$ of a rigid hub reads
# $u_s = e \cdot (u + \theta\, \hat z \times r) = [e_x,\ e_y,\ (r \times e)_z]\,q$, with
# $q = (x, y, \theta)$ the virtual DOFs; stacking the channels gives the *interface
# displacement modes* $R_u$ ($u_s = R_u q$). An impact of direction $e$ at $r$ applies the
# force $(F_x, F_y, M_z) = R_f^T$-row $\cdot f$ in the same way. With more channels and
# impacts than virtual DOFs, least squares gives
#
# $$T_u = (R_u^T W R_u)^{-1} R_u^T W, \qquad T_f = (R_f^T W R_f)^{-1} R_f^T W, \qquad
#   Y_{vp} = T_u\, Y_{\text{channels} \times \text{impacts}}\, T_f^T$$
#
# on every line at once (uniform weights $W$ here). `vpt.measure_interface` simulates the
# bench (the channels' FRFs to each impact, with the chosen errors), applies the VPT to the hub
# DOFs and measures every other DOF directly as `virtual.measure` does; it returns an FRF with
# the same labels, so fit, coupling and joint identification run on it unchanged.

# %%
ins = ["A.x2", "A.y2", "A.theta22", "A.theta11", "A.x1"]
res = vpt.measure_interface(A, freq, A.labels, ins, hubs=[hubA], layouts=[layA],
                            errors=setup.errors, seed=1, return_result=True)
print("measured (raw) outputs:", res.raw.outputs)
print("measured (raw) inputs: ", res.raw.inputs)
print("reconstructed:", res.frf.outputs, "x", res.frf.inputs)
red = res.reductions["A"]["sensor"]
pd.DataFrame(red.R, index=res.raw.outputs[:6], columns=["x (m)", "y (m)", "theta (m/rad)"])

# %% [markdown]
# The rows of $R_u$ above are $[e_x, e_y, (r\times e)_z]$: a tangential channel at 32 mm has
# a torsion lever of 0.032 m, a radial channel none. That is why a layout of radial channels
# only cannot observe $\theta$ (fbslab refuses it, naming the DOF).
#
# ## 3. A perfect bench is exact
#
# With no noise, exact geometry, massless sensors and a rigid flange, the channels are exactly
# $R_u q$ and the impacts exactly $R_f^T$ of the hub loads, so the VPT gives the hub FRFs to
# round-off. The bound is a few $\varepsilon$ times the condition numbers of $R_u$ and $R_f$
# (length-scaled).

# %%
exact = A.frf(freq, A.labels, ins)
perfect = vpt.measure_interface(A, freq, A.labels, ins, hubs=[hubA], layouts=[layA],
                                errors=vpt.BenchErrors.none(), return_result=True)
rel = np.abs(perfect.frf.data - exact.data).max() / np.abs(exact.data).max()
cond = perfect.reductions["A"]["sensor"].cond * perfect.reductions["A"]["impact"].cond
bound = 8 * 11 * np.finfo(float).eps * cond
print(f"perfect bench: max relative error {rel:.1e} (bound {bound:.1e})")
# Check: VPT on a perfect bench == the exact receptance of A, within the round-off bound.
assert rel < bound, (rel, bound)

# %% [markdown]
# ## 4. Consistency: is the flange really a rigid body where I think the sensors are?
#
# The VPT has more channels than unknowns, so it can check itself: the reconstructed $q$
# predicts every channel, $\tilde u = R_u q = R_u T_u u$, and the residual $u - \tilde u$ is
# what the rigid virtual point cannot explain (geometry errors, flexibility, noise). fbslab
# reports per line and over the band
#
# * $\varepsilon = \lVert u - \tilde u\rVert / \lVert u\rVert$, the normalised residual (per
#   channel too);
# * van der Seijs' $\rho = \lVert u + \tilde u\rVert / (\lVert u\rVert + \lVert\tilde u\rVert)$
#   (1 when consistent);
# * with the noise level known, $\chi$ = residual power over its noise expectation: 1 when
#   the residual is only noise. A layout is flagged when the band $\chi > 1.5$.
#
# The same holds for the impacts (the reconstructed hub loads predict every impact's FRFs).
# Two benches of `data/vpt.toml`, both with 1 % noise, 3 g sensors and local mounts resonating
# at 20 kHz ± 20 %:
#
# * the **default** (what `fbslab run` uses): a careful engineer's bench, sensors in the seats
#   of a machined mounting ring (positions 0.05 mm, orientations 0.2° standard deviation),
#   a guided hammer on machined impact points (0.1 mm, 0.25°), each value justified in the file;
# * the **issue** bench (`setup.benches["issue"]`): sensors glued and impacts hit by hand,
#   0.5 mm and 1°.

# %%
hand = vpt.measure_interface(A, freq, A.labels, ins, hubs=[hubA], layouts=[layA],
                             errors=setup.benches["issue"], seed=1, return_result=True)
rows = {}
for bench, r in (("default", res), ("issue (by hand)", hand)):
    for kind in ("sensor", "impact"):
        c = r.consistency["A"][kind]
        rows[(bench, kind)] = {"eps band": c.eps_band, "rho band": c.rho_band,
                               "chi band": c.chi_band,
                               "consistent": c.consistent(r.thresholds["A"][kind])}
print("hub A:")
pd.DataFrame(rows).T

# %%
fig = consistency_figure({"A, issue bench (by hand)": hand.consistency["A"]},
                         {"A, issue bench (by hand)": hand.thresholds["A"]})
plt.show()

# %% [markdown]
# The default bench is consistent on hub A ($\chi$ close to 1: what is left is mostly noise);
# the hand-made bench is flagged ($\chi$ of 7–9 against 1.5): 0.5 mm and 1° are small, but the
# hub's large torsional motion turns them into residuals well above the 1 % noise: $\chi$ is
# largest at low frequency, where the free torsional rigid-body motion dominates the channels,
# and at the torsional mode near 490 Hz; above about 1 kHz the residual is at the noise level.
# The thin curves show how the residual spreads over the channels and the impacts.
#
# ### A sensor misplaced by 5 mm
#
# Now the bench is otherwise good (only the 1 % noise), but sensor S1 was glued 5 mm off the
# position the engineer entered in the geometry (`true_layouts`: where it really is).

# %%
noise_only = vpt.BenchErrors(noise=RelativeRMSNoise(0.01))
kw = dict(hubs=[hubA], layouts=[layA], errors=noise_only, seed=3, return_result=True)
good = vpt.measure_interface(A, freq, A.labels, ins, **kw)
moved = tuple(dataclasses.replace(s, position=s.position + np.array([5e-3, 0.0, 0.0]))
              if s.name == "S1" else s for s in layA.sensors)
bad = vpt.measure_interface(A, freq, A.labels, ins, true_layouts=[vpt.Layout(moved, layA.impacts)],
                            **kw)


def block_error(r, dofs):
    """Relative (Frobenius, over the band) error of the reconstructed hub block, %."""
    e = r.frf.block(dofs, dofs) - exact.block(dofs, dofs)
    return 100 * np.linalg.norm(e) / np.linalg.norm(exact.block(dofs, dofs))


pd.DataFrame({name: {"sensor chi band": r.consistency["A"]["sensor"].chi_band,
                     "impact chi band": r.consistency["A"]["impact"].chi_band,
                     "x2, y2 block error %": block_error(r, ["A.x2", "A.y2"]),
                     "theta22 error %": block_error(r, ["A.theta22"])}
              for name, r in [("noise only", good), ("S1 misplaced 5 mm", bad)]}).T

# %%
cs = {name: r.consistency["A"]["sensor"] for name, r in [("noise only", good),
                                                         ("S1 misplaced 5 mm", bad)]}
per_channel = pd.DataFrame({name: dict(zip(c.labels, c.eps_band_specific)) for name, c in cs.items()})
per_channel["ratio"] = per_channel["S1 misplaced 5 mm"] / per_channel["noise only"]
per_channel["weight in theta (T_u row, 1/m)"] = red.T[2]
per_channel

# %% [markdown]
# S1 sits at 90° (on the $y$ axis), so a 5 mm shift along $x$ is *tangential*: its tangential
# channel, which points along the shift, reads exactly what it read before (its ratio is 1),
# and its radial channel now reads an extra $5\,	ext{mm}\cdot	heta$. The sensor indicator
# jumps from $\chi pprox 1$ to about 70, the impact indicator does not move (the impacts are
# where they should be): the indicators say *which side* of the test is wrong. Within the
# sensors, the least-squares projection spreads the one bad channel's error over all channels,
# so the per-channel residuals point at the culprit only roughly (S1.r grows most, but S3.r
# stays the largest). The damage is in the translations (the torsion leaks into
# `x2, y2`); with three sensors at 120° the reconstructed torsion is the mean of the
# tangential channels over the radius (the last column: $1/(3 \cdot 0.032)$ on each, 0 on the
# radial ones), so `theta22` is untouched here.

# %%
# Check: noise alone is consistent (chi ~ 1); the misplaced sensor is flagged by the sensor
# indicator, by a wide margin, while the impacts (correctly placed) stay consistent.
cg, cb = good.consistency["A"], bad.consistency["A"]
assert cg["sensor"].consistent(good.thresholds["A"]["sensor"]) and cg["sensor"].chi_band < 1.5
assert cb["sensor"].chi_band > 6 * 1.5 and not cb["sensor"].consistent(bad.thresholds["A"]["sensor"])
assert cb["impact"].consistent(bad.thresholds["A"]["impact"])
# ... and the misplacement biases the reconstructed translations (> 3x the noise-only error)
assert block_error(bad, ["A.x2", "A.y2"]) > 3 * block_error(good, ["A.x2", "A.y2"])

# %%
fig = consistency_figure({"A (S1 misplaced 5 mm)": bad.consistency["A"]},
                         {"A (S1 misplaced 5 mm)": bad.thresholds["A"]})
plt.show()

# %% [markdown]
# ## 5. Sensor mass: measured, then decoupled
#
# Three 3 g accelerometers add 9 g to a hub and shift its modes. Their masses are known, so
# fbslab removes them on the virtual DOFs (a decoupling, notebook 02):
# $Y = Y' - Y'_{oh} D (I + Y'_{hh} D)^{-1} Y'_{hi}$ with $D = \omega^2 M_s$, $M_s$ the sensors'
# mass and rotary inertia lumped on the virtual point; it is exact without noise.

# %%
mass_only = vpt.BenchErrors(mass_loading=True)
kw = dict(hubs=[hubA], layouts=[layA], errors=mass_only)
loaded = vpt.measure_interface(A, freq, A.labels, ins, decouple_sensor_mass=False, **kw)
clean = vpt.measure_interface(A, freq, A.labels, ins, decouple_sensor_mass=True, **kw)
scale = np.abs(exact.data).max()
err_loaded = np.abs(loaded.data - exact.data).max() / scale
err_clean = np.abs(clean.data - exact.data).max() / scale
print(f"max relative error: with the sensors' mass {err_loaded:.1e}, decoupled {err_clean:.1e}")
# Check: the mass loading is visible, and the decoupling removes it to round-off.
assert err_loaded > 1e-4
assert err_clean < 1e-9

# %%
def per_line(frf):
    """Largest error over the block on each line, relative to that line's largest entry."""
    d = np.abs(frf.data - exact.data).reshape(freq.size, -1).max(axis=1)
    return d / np.abs(exact.data).reshape(freq.size, -1).max(axis=1)


fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
ax.semilogy(freq, per_line(loaded), color="C1", lw=1.2, label="with 3 x 3 g sensors (loaded)")
ax.semilogy(freq, np.maximum(per_line(clean), 1e-17), color="C2", lw=1.2,
            label="sensor mass decoupled")
ax.set_xlabel("frequency (Hz)")
ax.set_ylabel("relative error of the block")
ax.set_xlim(freq[0], freq[-1])
ax.legend(fontsize=8)
ax.set_title("hub A by VPT against the exact receptance (noise-free): mass loading and its "
             "decoupling", fontsize=9)
plt.show()

# %% [markdown]
# ## 6. The whole virtual test with a virtual point
#
# `fbslab run` (here its in-memory form `pipeline.compute`) measures A, B and the assembly,
# fits them, couples them and identifies the joint. By default (`[measurement] rotations =
# "virtual point"`; `"direct"` measures the hub DOFs as such) every hub DOF is reconstructed
# by VPT on the default bench of `data/vpt.toml`; the summary records each hub's consistency.
#
# The joint's error bar carries three parts. The identification's own (`k_std_noise`) knows
# only the noise (the noise the reconstructed FRFs really carry, propagated through the
# reduction: `fbslab.vpt.propagate_variance`). The geometry the engineer enters is known to its
# stated standard deviations only, so the run re-reduces the **same raw data** with `[vpt]
# draws = 10` geometries drawn with those stds and identifies the joint again on each (a Monte
# Carlo propagation, JCGM 101): their spread is `k_std_geometry`. The channels are corrected by
# the sensor mounts' nominal transmissibility, and the same draws with the mount resonances
# drawn from their stated scatter give `k_std_mounts`. `k_std` combines the three in
# quadrature.

# %%
config = {"couplings": ["kramer"], "grid": {"fmin": 100.0, "fmax": 3500.0, "df": 4.0}}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    r = pipeline.compute(config, raw=False, budget=True)
for w in caught:  # the modal fit's notes, and the joint identification's verdict
    print(f"{w.category.__name__}: {str(w.message)[:150]}")
meas = r.summary["measurement"]
vp = meas["virtual_point"]
pd.DataFrame({f"{hub} {kind}": {"chi band": s["chi_band"], "eps band": s["eps_band"],
                                 "consistent": s["consistent"]}
              for side in vp.values() for hub, per in side.items() for kind, s in per.items()}).T

# %%
pair = r.summary["joint"]["pairs"][0]
print(f"rotations: {meas['rotations']}")
print(f"k = {pair['k']:.5g} +- {pair['k_std']:.2g} N m/rad (true {pair['k_true']:.5g}): "
      f"error {pair['k_error_pct']:+.3f} %")
print(f"    error bar: noise {pair['k_std_noise']:.3g}, geometry {pair['k_std_geometry']:.3g}, "
      f"mounts {pair['k_std_mounts']:.3g}, total {pair['k_std']:.3g}; "
      f"error / total = {pair['k_z']:+.2f}; "
      f"error / noise part alone = {(pair['k'] - pair['k_true']) / pair['k_std_noise']:+.1f}")
print(f"c = {pair['c']:.4g} +- {pair['c_std']:.2g} N m s/rad (true {pair['c_true']:.4g})")
print(f"coupled FRAC min {r.summary['frac_min']:.4f}, natural frequencies within "
      f"{r.summary['natural_frequency_error_max_pct']:.3f} %")

# %%
# Check: the default bench meets issue 13's targets, and the joint's error bar (noise and
# geometry) covers the truth.
assert meas["rotations"] == "virtual point"
assert r.summary["frac_min"] >= 0.99 and r.summary["natural_frequency_error_max_pct"] <= 0.5
assert abs(pair["k_error_pct"]) < 5 and abs(pair["k_z"]) <= 2
assert pair["k_std"] > pair["k_std_noise"]  # the geometry is the larger part here

# %% [markdown]
# ### The error budget
#
# Which bench error costs what? The run switches each error on alone, then all together,
# for the default bench and the hand-made one, without noise and with the run's seeds
# (so each row is the bias of that source alone) and without the modal fit (noise-free data
# need none): the coupled natural-frequency shift, the worst FRAC of the coupled FRFs and the
# joint's $k$ error. Geometric errors alone act on exact data as two constant 3×3 maps per hub,
# $Y_{vp} = P\,Y\,Q^T$ with $P = T_u(\text{nominal})\,R_u(\text{true})$, so those rows cost
# no new model solution (`path = maps`). `fbslab run` prints this table in its report (for all
# three couplings); here, Kramer only.

# %%
display(Markdown(budget_table(r.summary)))

# %%
rows = {(b["bench"], b["source"]): b for b in r.budget}
# Check: on the default bench every source alone keeps FRAC >= 0.99; on the bench
# several break it, the sensor positions most.
assert all(b["frac_min"] >= 0.99 for (bench, _), b in rows.items() if bench == "default")
worst = min((b["frac_min"], s) for (bench, s), b in rows.items() if bench == "issue" and s != "all")
print("issue bench, worst single source:", worst)
assert worst[0] < 0.99 and rows[("issue", "all")]["frac_min"] < 0.99

# %% [markdown]
# **What this says, honestly.** The virtual point is as good as the geometry the engineer
# enters. With the default bench (machined sensor ring, guided hammer: 0.05 mm / 0.2° for the
# sensors, 0.1 mm / 0.25° for the impacts) the coupled FRFs keep FRAC ≥ 0.99 and the joint is
# within a fraction of a percent, with an error bar that covers it *because* it includes the
# geometric part: the noise part alone is several times too small (the geometry biases $k$ more
# than the noise scatters it). With the hand-made bench (0.5 mm, 1°), the consistency
# indicators flag the hubs, FRAC drops below 0.99 with most geometric sources alone (here,
# Kramer only, three of the four; over `fbslab run`'s three couplings, all four), the sensor
# positions worst: the hub's large torsional motion leaks into the reconstructed translations,
# and the joint's $k$ moves by up to about 1 %. The local flexibility of the sensor mounts
# costs about 0.1 % of $k$ and is not in the error bar (its size is not a stated uncertainty).
