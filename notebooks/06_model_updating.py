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
# # 06 · Model updating
#
# A lumped model is only as good as its parameters. **Model updating** adjusts them until the
# model reproduces what was measured: here natural frequencies (the modes of a modal fit,
# notebook 01). `fbslab.updating.update(family, targets, parameters)` minimises the weighted
# frequency residuals $r_j = (f_j(p) - \hat f_j)/\sigma_j$ by a trust-region Gauss–Newton
# (Levenberg–Marquardt type, with bounds; scipy `least_squares` "trf") in $\ln p$, on exact
# sensitivities: for a mass-normalised mode $\phi_j$ with $\lambda_j = \omega_j^2$,
#
# $$\frac{\partial \lambda_j}{\partial p} = \phi_j^T\left(\frac{\partial K}{\partial p}
#   - \lambda_j \frac{\partial M}{\partial p}\right)\phi_j$$
#
# (Fox & Kapoor, *AIAA J.* 6(12), 1968). The standard errors come from the weighted Jacobian
# $J$ at the solution, $\mathrm{cov}(\ln p) = (J^T J)^{-1}$, and its singular values say
# which parameter combinations the measurements determine.
#
# You will
#
# 1. update a perturbed spring network from its exact modes (the truth comes back to
#    round-off);
# 2. update it from noisy frequencies and check that the error bars mean what they say;
# 3. update the reducer to the paper's Table 3 (Bouslema et al. 2022), and see why a
#    *physically plausible* parameter set cannot reach it.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

from fbslab import studies
from fbslab.updating import ModalTarget, Parameter, network_family, update

pd.set_option("display.float_format", lambda x: f"{x:.4g}")
pd.set_option("display.width", 130)

# %% [markdown]
# ## 1. A perturbed network, exact modes
#
# Three masses in a chain, the first grounded: masses 1, 1.5, 0.8 kg, springs
# $k_{01} = 3\cdot10^4$, $k_{12} = 5\cdot10^4$ N/m and $g_0 = 8\cdot10^4$ N/m to ground.
# `network_family` makes each mass `m{i}`, spring `k{a}_{b}` and ground spring `g{a}` a
# parameter. The "measured" modes are the exact ones; the three stiffnesses start 30 % too
# stiff (the masses are known).

# %%
fam = network_family([1.0, 1.5, 0.8], [(0, 1, 3e4), (1, 2, 5e4)], ground=[(0, 8e4)])
true = fam.defaults()
f_true = fam.models()["model"].normal_modes()[0]  # Hz
names = ["k0_1", "k1_2", "g0"]
start = [Parameter(n, 1.3 * true[n], lower=1e3, upper=1e6) for n in names]
print("natural frequencies (Hz):", f_true.round(4))
exact = update(fam, [ModalTarget(f_true)], start)
exact.table()

# %%
err = max(abs(exact.values[n] / true[n] - 1) for n in names)
print(f"largest relative parameter error: {err:.1e}")
# Check: three exact frequencies determine the three stiffnesses; the truth comes back.
assert err < 1e-6, err

# %% [markdown]
# ## 2. Noisy frequencies: the error bars
#
# A modal fit gives frequencies with errors. Here each is perturbed by 0.1 % Gaussian noise,
# and that standard deviation is given to the target (`std_hz`): the residuals are then in
# units of their noise, and the reported standard errors are first-order ones. The
# identifiability table lists the singular directions of the weighted Jacobian: the best
# determined is the overall stiffness level (all three together, set by the frequency scale),
# the worst the ground spring against the chain.

# %%
rng = np.random.default_rng(1)
noisy = f_true * (1 + 1e-3 * rng.standard_normal(f_true.size))
one = update(fam, [ModalTarget(noisy, std_hz=1e-3 * f_true)], start)
display(one.table())
one.identifiability()

# %% [markdown]
# One draw says little about whether the error bars are right. Repeat the experiment with 40
# noise draws: if the standard errors are right, the $z$-scores
# $z = (\hat p - p_{true})/\sigma_{\hat p}$ have mean 0 and standard deviation 1, and about
# 95 % of them lie within $\pm 2$.

# %%
z = []
for seed in range(40):
    meas = f_true * (1 + 1e-3 * np.random.default_rng(100 + seed).standard_normal(f_true.size))
    t = update(fam, [ModalTarget(meas, std_hz=1e-3 * f_true)], start).table()
    z.append([(t.loc[n, "value"] - true[n]) / t.loc[n, "std"] for n in names])
z = np.array(z)
print(f"z-scores: mean {z.mean():+.3f}, std {z.std(ddof=1):.3f}, "
      f"within 2 std: {100 * np.mean(np.abs(z) < 2):.1f} %")
fig, ax = plt.subplots(figsize=(7, 3.2), layout="constrained")
ax.hist(z.ravel(), bins=np.linspace(-4, 4, 17), density=True, color="C0", alpha=0.6,
        label=f"{z.size} z-scores (40 draws x 3 springs)")
x = np.linspace(-4, 4, 200)
ax.plot(x, np.exp(-x**2 / 2) / np.sqrt(2 * np.pi), "k", lw=1.2, label="standard normal")
ax.set_xlabel("z = (updated - true) / reported standard error")
ax.set_ylabel("density")
ax.legend(fontsize=8)
plt.show()

# %%
# Check: the error bars are calibrated. 120 z-scores: their standard deviation is within
# 4 sigma of 1 (sigma ~ 1/sqrt(2 n) = 0.065), and at least 88 % lie within 2 std (95 % expected).
assert abs(z.std(ddof=1) - 1) < 4 / np.sqrt(2 * z.size)
assert abs(z.mean()) < 4 / np.sqrt(z.size)
assert np.mean(np.abs(z) < 2) > 0.88

# %% [markdown]
# ## 2b. Modes fitted to noisy FRFs
#
# Above, the noise was put on the frequencies directly and its standard deviation was known.
# In a test the frequencies come from a modal fit of noisy FRFs, and their standard errors
# from the fit itself. The whole chain: the "real" chain is the same network with 2 % modal
# (classical) damping, so that the fitted undamped frequencies $|\lambda_r|/2\pi$ are exactly
# the eigenfrequencies of $(K, M)$ (the model form is exact); its FRFs are measured
# virtually with 1 % noise (`RelativeRMSNoise`: complex Gaussian, std 1 % of each FRF's RMS;
# force at DOF 0, responses at every DOF); `fbslab.modal.fit` fits the modes with their
# standard errors (`natural_frequencies_std_hz`), and `ModalTarget.from_modal_model` turns
# them into a target: the fitted frequencies weighted by those errors, paired with the
# model's modes by MAC on the fitted shapes.

# %%
import warnings  # noqa: E402

from fbslab import virtual  # noqa: E402
from fbslab.modal import fit  # noqa: E402
from fbslab.models import spring_network  # noqa: E402

real = spring_network([1.0, 1.5, 0.8], [(0, 1, 3e4), (1, 2, 5e4)], ground=[(0, 8e4)],
                      damping_ratio=0.02, name="chain")
grid = virtual.frequency_grid(0.0, 70.0, 0.1)


def fitted_target(seed):
    H = virtual.measure(real, grid, inputs=["x0"], noise=virtual.RelativeRMSNoise(0.01),
                        seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the fit's notes on the residual, not needed here
        mm = fit(H, band=(2.0, 68.0))
    return mm, ModalTarget.from_modal_model(mm, pairing="mac")


mm, target = fitted_target(0)
display(pd.DataFrame({"true_hz": f_true, "fitted_hz": mm.natural_frequencies_hz,
                      "std_hz": mm.natural_frequencies_std_hz,
                      "z": (mm.natural_frequencies_hz - f_true) / mm.natural_frequencies_std_hz}))
from_fit = update(fam, [target], start)
display(from_fit.table())
from_fit.table("modes")[["target_hz", "std_hz", "model_hz", "normalised", "mac"]]

# %% [markdown]
# Three frequencies for three stiffnesses: the updated model reproduces them exactly (no
# degree of freedom is left, `dof` 0), so the reduced chi-square says nothing here. With more
# modes than parameters (`benchmarks/updating_coverage.py`: a 6-DOF network measured as built
# and with a known added mass, 12 modes for 8 springs) it checks the stated errors: about 1
# when they and the model form are right. fbslab does **not** scale the covariance by it by
# default (`update(..., scale_covariance=True)` does): the fit's errors are absolute, and with
# few degrees of freedom the scaled errors would be noisy themselves (the benchmark, 4
# degrees of freedom: 83 % of the truths within 2 scaled errors, 96 % within 2 unscaled
# ones: Student's t with 4 degrees of freedom instead of a Gaussian). A model-form error
# the family cannot represent is added to the fit's errors in quadrature with
# `ModalTarget(..., model_rel_std=...)`.
#
# The z-scores over 12 measurements (each: new noise, new fit, new update):

# %%
zf = []
for seed in range(1, 13):
    res = update(fam, [fitted_target(seed)[1]], start)
    zf.append([np.log(res.values[n] / true[n]) / (res.std[n] / res.values[n]) for n in names])
zf = np.array(zf)
print(f"z-scores from fitted modes: mean {zf.mean():+.3f}, std {zf.std(ddof=1):.3f}, "
      f"within 2 std: {100 * np.mean(np.abs(zf) < 2):.1f} % of {zf.size}")

# %%
# Check: the fit's standard errors carry through the updating: 36 z-scores, at least 30
# within 2 std (binomial with p = 0.954: fewer has probability 0.1 %), none beyond 4.
assert np.sum(np.abs(zf) < 2) >= 30
assert np.all(np.abs(zf) < 4)

# %% [markdown]
# ## 3. The paper's Table 3
#
# Notebook 04 showed that fbslab's reducer, with the brief's stiffnesses and gear geometry
# (the paper's Table 2 is lost), misses Table 3 by up to 53 % (A's 1950 Hz mode). Updating
# the nine uncertain parameters — the two gear masses, the five inertias, the mesh and the
# bearing stiffness; the shaft stiffness stays the paper's $10^5$ N m/rad — to all 28 nonzero
# modes of A, B and AB at once (1 % standard deviation each; modes paired by kind, bearing or
# mesh, then by order) gives `src/fbslab/data/reducer_updated.toml`.

# %%
upd = studies.update_table3(physical=False)
upd.table()

# %%
modes = upd.table("modes")
modes = modes[modes["target_hz"] > 0]
worst = modes["difference_pct"].abs().max()
print(f"{len(modes)} nonzero modes; largest difference to the paper: {worst:.2f} % "
      f"(start: {modes['start_difference_pct'].abs().max():.1f} %)")
# Check: the updated set reproduces every nonzero mode of Table 3 within 1 %.
assert len(modes) == 28 and worst < 1.0
modes[["target", "mode", "target_hz", "start_hz", "model_hz", "difference_pct"]]

# %% [markdown]
# ### Is the updated set physical?
#
# Not quite. Every value is inside a generous bound but the two gear inertias: they are about
# 7.6× (pinion) and 4.1× (wheel) those of solid steel discs of the pitch radius with a 60 mm
# face width (module 3 mm, 20/40 teeth). `studies.physical_bounds()` states a bound and its
# reason for each parameter.

# %%
bounds = studies.physical_bounds()
values = upd.table()["value"]
pd.DataFrame({"updated": values,
              "lower": {k: b[0] for k, b in bounds.items()},
              "upper": {k: b[1] for k, b in bounds.items()},
              "x upper": values / pd.Series({k: b[1] for k, b in bounds.items()}),
              "reason": {k: b[2] for k, b in bounds.items()}})

# %% [markdown]
# ### The physical-bounds floor, and why it binds
#
# Within those bounds, how low can A's 7th mode (paper: 1950 Hz) go? **Rayleigh's
# monotonicity theorem**: every eigenvalue of $K\phi = \lambda M\phi$ rises when a stiffness
# rises and falls when a mass or inertia rises. So the lowest value each mode can take
# within the box is its value at the softest stiffnesses and the heaviest masses and inertias
# of the bounds — a single model evaluation per system, and a proof, not a search
# (`studies.table3_floor()`). A mode whose floor is *above* the paper's value cannot be
# matched by any physical set.

# %%
floor = studies.table3_floor()
binding = floor[floor["floor_excess_pct"] > 0]
print("modes whose lowest physical value is above the paper's:")
binding[["system", "rank", "paper_hz", "floor_hz", "floor_excess_pct"]]

# %%
a7 = floor[(floor["system"] == "A") & (floor["rank"] == 7)].iloc[0]
print(f"A mode 7: floor {a7['floor_hz']:.1f} Hz, paper {a7['paper_hz']:.0f} Hz "
      f"({a7['floor_excess_pct']:+.1f} %)")
# Check: the floor binds (A's 7th mode cannot come within 40 % of the paper physically), while
# the updated set, outside the inertia bounds, matches it.
assert a7["floor_excess_pct"] > 40
updated_a7 = modes[(modes["target"] == "A") & (modes["mode"] == 7)]["model_hz"].iloc[0]
assert abs(updated_a7 / a7["paper_hz"] - 1) < 0.01

# %% [markdown]
# The same updating, with every parameter held inside its physical bound
# (`physical=True`): the bounds that bind are marked `at_bound`.

# %%
phys = studies.update_table3(physical=True)
pm = phys.table("modes")
pm = pm[pm["target_hz"] > 0]
w = pm.loc[pm["difference_pct"].abs().idxmax()]
print(f"best physical set: worst mode {w['target']} {w['mode']}, paper {w['target_hz']:.0f} Hz, "
      f"model {w['model_hz']:.0f} Hz ({w['difference_pct']:+.1f} %)")
# Check: no physical set beats the floor (Rayleigh), so the best one misses by at least it.
assert pm["difference_pct"].abs().max() >= a7["floor_excess_pct"] - 1e-6
phys.table()[["value", "lower", "upper", "at_bound"]]

# %% [markdown]
# Why it binds: A's 7th mode is the mesh mode, the gears' torsion against each other through
# $k_m$ and the shafts. The shaft stiffness is the paper's $k_\theta = 10^5$ N m/rad, and a
# torsional mode of 0.5–2 kHz on such shafts needs inertias of order
# $k_\theta/\omega^2 \approx 2.5\cdot10^{-3}$ kg m², which 30 and 60 mm gears do not have;
# the mesh stiffness cannot fall below $c' b$ of the narrowest face either. The best set
# within the bounds pushes the gear and motor inertias to their upper bounds and the mesh
# stiffness to its lower one, and still misses the mesh mode by about 46 %. So the paper's
# Table 2 must have had heavier gears (about 10 and 22 kg at these radii, as the updated set
# says) or other parameters than the brief's; fbslab keeps
# `reducer.toml` as its default and offers the updated set as
# `--config src/fbslab/data/reducer_updated.toml` for whoever wants Table 3.
