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
# # 01 · Virtual measurement and modal fit
#
# In frequency-based substructuring (FBS) the subsystems are *measured*: their frequency
# response functions (FRFs) carry noise, and modes are fitted to them before anything is
# coupled. fbslab replaces the test bench by a lumped model whose exact FRF is known, so
# every error of every step can be measured against the truth.
#
# In this notebook you will
#
# 1. build a small spring-mass network and compute its exact FRFs;
# 2. "measure" it virtually with two noise models and explicit seeds;
# 3. estimate FRFs from simulated time signals with the H1 estimator;
# 4. fit a modal model automatically (stabilisation chart, no human in the loop);
# 5. do the same on subsystem A of the two-stage gear reducer, whose free torsional
#    rigid-body mode needs the *lower residual*.
#
# Units are SI throughout; frequency axes are in Hz, angular frequencies
# $\omega = 2\pi f$ in rad/s inside the formulas. An FRF array has the shape
# `(n_freq, n_out, n_in)`.

# %%
# %matplotlib inline
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fbslab import LumpedModel, compare
from fbslab.modal import fit
from fbslab.models import reducer, two_node
from fbslab.plot.frf import TRUTH, Curve, frf_figure, plot_frf
from fbslab.plot.stabilisation import plot_stabilisation
from fbslab.virtual import (
    ProportionalNoise,
    RelativeRMSNoise,
    frequency_grid,
    measure,
    measure_h1,
)

pd.set_option("display.precision", 4)

# %% [markdown]
# ## 1. A small spring-mass network and its exact FRF
#
# A lumped model obeys $M\ddot q + C\dot q + K q = f$. Its receptance (displacement per
# force) is the inverse of the dynamic stiffness,
#
# $$H(\omega) = \left(K + i\omega C - \omega^2 M\right)^{-1}$$
#
# (Ewins, *Modal Testing*, 2nd ed., ch. 2; Bouslema et al. 2022, eq. 17). We build a chain
# of four masses, grounded at `N.x1`, with one cross spring, and give it proportional
# (Rayleigh) damping $C = \alpha M + \beta K$. Springs are added as element matrices;
# `two_node(k)` is $k\begin{bmatrix}1&-1\\-1&1\end{bmatrix}$.

# %%
labels = ["N.x1", "N.x2", "N.x3", "N.x4"]
net = LumpedModel(labels, np.diag([1.0, 1.5, 2.0, 0.8]), np.zeros((4, 4)), name="network")  # kg
net = net.with_element(["N.x1"], K=[[2.0e6]])  # N/m, N.x1 to ground
for a, b, k in [("N.x1", "N.x2", 1.5e6), ("N.x2", "N.x3", 1.0e6),
                ("N.x3", "N.x4", 0.8e6), ("N.x1", "N.x3", 0.5e6)]:
    net = net.with_element([a, b], K=two_node(k))
alpha, beta = 4.0, 2.0e-5  # 1/s, s
net = LumpedModel(net.labels, net.M, net.K, alpha * net.M + beta * net.K, name="network")

modes = net.modes()  # state-space (complex) modes: exact for any viscous damping
pd.DataFrame({"natural frequency (Hz)": modes.natural_frequencies_hz,
              "damping ratio (%)": 100 * modes.damping_ratios},
             index=pd.RangeIndex(1, 5, name="mode"))

# %% [markdown]
# The exact FRF of any block of DOFs comes from `LumpedModel.frf`: `method="direct"` solves
# the dynamic stiffness on every line (batched), `method="modal"` sums the state-space modes.
# Both are exact, so they agree to round-off; this is the first *check cell* of the notebook
# (it fails if fbslab breaks).

# %%
freq = frequency_grid(0.5, 500.0, 0.5)  # Hz: lines k * df, as the modal fit wants them
exact = net.frf(freq, inputs=["N.x1", "N.x3"])  # every DOF as output, two inputs
exact_modal = net.frf(freq, inputs=["N.x1", "N.x3"], method="modal")
print(exact, "| data shape", exact.shape)

scale = np.abs(exact.data).max()
assert np.abs(exact_modal.data - exact.data).max() < 1e-10 * scale
assert np.array_equal(measure(net, freq, inputs=["N.x1", "N.x3"]).data, exact.data)  # no noise
print("direct and modal synthesis agree to",
      f"{np.abs(exact_modal.data - exact.data).max() / scale:.1e} (relative)")

# %% [markdown]
# ## 2. Virtual measurement: noise models and seeds
#
# `measure(model, freq, outputs, inputs, noise, seed)` adds circular complex Gaussian noise
# $n = \sigma\,(g_1 + i g_2)/\sqrt 2$, $g_{1,2}$ standard normal, so $E|n|^2 = \sigma^2$, to
# the exact FRF. Two noise models, which combine with `+` (their variances add):
#
# * `RelativeRMSNoise(ε)`, a **noise floor**:
#   $\sigma_{jk} = \varepsilon\,\mathrm{RMS}_f\lvert H_{jk}\rvert$, the same on every line, so the
#   signal-to-noise ratio is poor at the anti-resonances, as on a real bench;
# * `ProportionalNoise(ε)`, **scatter** proportional to the local magnitude:
#   $\sigma_{jk}(f) = \varepsilon\,\lvert H_{jk}(f)\rvert$ (calibration, transducer sensitivity).
#
# The RMS of the noise floor is taken **over the measured band**: measure only the band you
# mean to use (below we will see why this matters for a free subsystem).
#
# Seeds are explicit. The noise of entry (output $j$, input $k$) has its own generator,
# seeded with `SeedSequence([seed, crc32(model), crc32(j), crc32(k)])`: the same seed gives
# the same data, an entry measured alone gets the same noise as inside a larger block, and
# different models get independent noise.

# %%
floor = RelativeRMSNoise(0.02)
scatter = ProportionalNoise(0.05)
cases = {"noise floor, 2 % of RMS": floor, "proportional, 5 %": scatter,
         "both (variances add)": floor + scatter}
panels = []
for noise in cases.values():
    noisy = measure(net, freq, inputs=["N.x1"], noise=noise, seed=1)
    panels.append([Curve.from_frf(exact, "N.x4", "N.x1", "exact", **TRUTH),
                   Curve.from_frf(noisy, "N.x4", "N.x1", "measured")])
frf_figure(panels, titles=list(cases), ncols=3, phase=False,
           suptitle="Virtual measurement of the transfer FRF N.x4/N.x1")

# %%
a = measure(net, freq, inputs=["N.x1"], noise=floor, seed=7)
b = measure(net, freq, inputs=["N.x1"], noise=floor, seed=7)
c = measure(net, freq, inputs=["N.x1"], noise=floor, seed=8)
alone = measure(net, freq, outputs=["N.x4"], inputs=["N.x1"], noise=floor, seed=7)
assert np.array_equal(a.data, b.data)       # same seed, same data
assert not np.allclose(a.data, c.data)      # another seed, other noise
# an entry measured alone gets the same noise as inside a block (to round-off)
np.testing.assert_allclose(alone.data, a.block(["N.x4"], ["N.x1"]), rtol=1e-12)
# the noise has the requested level: RMS |n| / (0.02 RMS |H|) close to 1 for each entry
ref = exact.select(inputs=["N.x1"]).data
ratio = np.sqrt(np.mean(np.abs(a.data - ref) ** 2, axis=0)) / (
    0.02 * np.sqrt(np.mean(np.abs(ref) ** 2, axis=0)))
print("noise RMS / requested, per output:", ratio.ravel().round(3))
assert np.all(np.abs(ratio - 1) < 0.1)
print("provenance:", a.provenance["noise"], "seed", a.provenance["seed"])

# %% [markdown]
# ## 3. FRFs from time signals: the H1 estimator (briefly)
#
# `measure_h1` simulates the test itself: periodic random force on one input at a time
# (flat spectrum, random phases, a new draw per block), exact steady-state responses, white
# noise added to the response signals in the time domain, then the H1 estimator and the
# ordinary coherence averaged over the blocks $b$ (Bendat & Piersol, *Random Data*, 4th ed.,
# eqs. 9.53 and 9.56):
#
# $$H_1 = \frac{\sum_b X_b F_b^*}{\sum_b \lvert F_b\rvert^2}, \qquad
#   \gamma^2 = \frac{\lvert\sum_b X_b F_b^*\rvert^2}{\sum_b \lvert X_b\rvert^2 \sum_b \lvert F_b\rvert^2}$$
#
# H1 is unbiased under output noise; its random error shrinks like $1/\sqrt{n_\mathrm{avg}}$,
# and the coherence drops where the response is small compared with the noise (here above
# the third mode). With few averages the coherence *estimate* is biased high (with one
# average it is 1 whatever the noise): trust it only with enough averages.

# %%
h1_few = measure_h1(net, freq, outputs=["N.x4"], inputs=["N.x1"], averages=4,
                    output_noise=0.05, seed=3)
h1_many = measure_h1(net, freq, outputs=["N.x4"], inputs=["N.x1"], averages=40,
                     output_noise=0.05, seed=3)
fig, (ax_m, ax_c) = plt.subplots(2, 1, sharex=True, figsize=(7.5, 5), height_ratios=[2, 1],
                                 layout="constrained")
plot_frf([Curve.from_frf(exact, "N.x4", "N.x1", "exact", **TRUTH),
          Curve.from_frf(h1_few.frf, "N.x4", "N.x1", "H1, 4 averages", color="tab:blue", lw=0.8),
          Curve.from_frf(h1_many.frf, "N.x4", "N.x1", "H1, 40 averages", color="tab:red", lw=0.8)],
         ax_m, title="H1 of N.x4/N.x1 from periodic random excitation, 5 % output noise")
ax_m.set_xlabel("")
ax_c.plot(freq, h1_few.coherence[:, 0, 0], color="tab:blue", lw=0.8, label="4 averages")
ax_c.plot(freq, h1_many.coherence[:, 0, 0], color="tab:red", lw=0.8, label="40 averages")
ax_c.set_xlabel("frequency (Hz)")
ax_c.set_ylabel("coherence $\\gamma^2$")
ax_c.legend(loc="lower left")
ax_c.grid(alpha=0.3)
plt.show()

# %%
# Check: without output noise, periodic excitation has no leakage and H1 is exact.
clean = measure_h1(net, freq, inputs=["N.x1"], averages=2, output_noise=0.0, seed=3)
err = compare.max_relative_error(clean.frf, exact.select(inputs=["N.x1"]))
print(f"noise-free H1 against the exact FRF: {err:.1e}")
assert err < 1e-10
err_few = compare.relative_error(h1_few.frf, exact.select(["N.x4"], ["N.x1"]), kind="global")
err_many = compare.relative_error(h1_many.frf, exact.select(["N.x4"], ["N.x1"]), kind="global")
print(f"relative error of H1: 4 averages {err_few:.3f}, 40 averages {err_many:.3f}")
assert err_many < err_few

# %% [markdown]
# ## 4. Modal fit of the network
#
# `fbslab.modal.fit` fits the pole-residue model (Ewins, eq. 2.84; Heylen et al., ch. 2.3)
#
# $$H_{jk}(\omega) = \sum_r \left[\frac{R_{jkr}}{i\omega - \lambda_r}
#   + \frac{R_{jkr}^*}{i\omega - \lambda_r^*}\right] - \frac{LR_{jk}}{\omega^2} + UR_{jk}(i\omega)$$
#
# with poles $\lambda_r$ from LSCF (sdypy-EMA; Peeters et al. 2004, "The PolyMAX
# frequency-domain method"), picked automatically on a stabilisation chart (a pole is kept
# when it is stable in frequency, damping and shape over enough model orders), refined by
# output error, and residues $R$, lower residual $LR$ (modes below the band, rigid-body
# modes) and upper residual $UR$ (modes above the band) by least squares (LSFD). All
# references are fitted at once, so the poles are common to every FRF.

# %%
noisy = measure(net, freq, inputs=["N.x1", "N.x3"], noise=RelativeRMSNoise(0.01), seed=1)
mm = fit(noisy)
print(mm)
ax = plot_stabilisation(mm, title="Stabilisation chart of the network, 1 % noise floor")
ax.figure

# %%
table = compare.match_frequencies(modes.natural_frequencies_hz, mm.frequencies_hz,
                                  names=("true", "fitted"))
table["true damping (%)"] = 100 * modes.damping_ratios
table["fitted damping (%)"] = 100 * mm.damping_ratios
table

# %%
# Check: a noise-free fit recovers the exact poles; with 1 % noise, the frequencies to 0.2 %.
lam = modes.eigenvalues[modes.eigenvalues.imag > 0]
mm_clean = fit(exact)
np.testing.assert_allclose(mm_clean.poles, lam, rtol=1e-6)
np.testing.assert_allclose(mm.frequencies_hz, modes.natural_frequencies_hz, rtol=2e-3)
print("noise-free poles: max relative error",
      f"{np.abs(mm_clean.poles - lam).max() / np.abs(lam).min():.1e}")

# %% [markdown]
# ## 5. Subsystem A of the gear reducer
#
# Subsystem A is the first stage of the two-stage spur-gear reducer of Bouslema et al.
# (2022): 8 DOFs (pinion and wheel centres `x1 y1 x2 y2`, motor `theta11`, pinion `theta12`,
# wheel `theta21` and the A half of the coupling `theta22`). Its drive line is free in
# torsion: one **rigid-body mode** at 0 Hz, whose receptance
# $-\varphi_\mathrm{rb}\varphi_\mathrm{rb}^T/\omega^2$ dominates the low frequencies.
#
# A rigid-body mode is a double pole at $s = 0$: it is not an LSCF pole, and a simple-pole
# term cannot represent it. The fit carries it exactly in the lower residual, $LR =
# \varphi_\mathrm{rb}\varphi_\mathrm{rb}^T$ when no elastic mode lies below the band. So the
# band starts above 0 Hz. We measure from 100 Hz: the noise floor is relative to each FRF's
# RMS over the *measured* band, and on a band starting near 0 Hz the huge rigid-body mass
# line would set that RMS, i.e. bury the resonances in noise. The mode of the coupling half
# on its shaft (about 33.6 kHz) is far above the band: the upper residual carries it.

# %%
A, B = reducer.subsystems()
truth_A = A.modes()
freq_A = frequency_grid(100.0, 3500.0, 2.0)
inputs_A = ["A.x1", "A.x2", "A.theta22"]  # two bearing drive points and the interface DOF
meas_A = measure(A, freq_A, inputs=inputs_A, noise=RelativeRMSNoise(0.01), seed=21)
exact_A = A.frf(freq_A, inputs=inputs_A)
mm_A = fit(meas_A)
print(mm_A)
ax = plot_stabilisation(mm_A, title="Subsystem A, 1 % noise floor, 100-3500 Hz")
ax.figure

# %%
in_band = (truth_A.natural_frequencies_hz > 100) & (truth_A.natural_frequencies_hz < 3500)
f_true = truth_A.natural_frequencies_hz[in_band]
z_true = truth_A.damping_ratios[in_band]
modal_table = pd.DataFrame({
    "true f (Hz)": f_true,
    "fitted f (Hz)": mm_A.frequencies_hz,
    "f error (%)": 100 * (mm_A.frequencies_hz - f_true) / f_true,
    "true zeta (%)": 100 * z_true,
    "fitted zeta (%)": 100 * mm_A.damping_ratios,
    "zeta error (%)": 100 * (mm_A.damping_ratios - z_true) / z_true,
}, index=pd.RangeIndex(1, f_true.size + 1, name="mode"))
modal_table

# %% [markdown]
# The regenerated FRF (the fitted modal model evaluated on the same lines) against the noisy
# data and the truth: the fit averages the noise over hundreds of lines, so the
# regeneration is much closer to the truth than the measurement it was fitted to.

# %%
regen_A = mm_A.regenerate(freq_A)
entries = [("A.y2", "A.x2"), ("A.theta22", "A.theta22")]
panels = [[Curve.from_frf(exact_A, o, i, "truth", **TRUTH),
           Curve.from_frf(meas_A, o, i, "measured (1 % noise)", color="0.35", lw=0.6),
           Curve.from_frf(regen_A, o, i, "regenerated from the fit", color="tab:red")]
          for o, i in entries]
err_meas = compare.relative_error(meas_A, exact_A, kind="global")
err_regen = compare.relative_error(regen_A, exact_A, kind="global")
frf_figure(panels, titles=[f"{o}/{i}" for o, i in entries],
           suptitle="Subsystem A: truth, noisy measurement, regenerated modal model",
           note=f"relative error over the block: measured {err_meas:.3f}, "
                f"regenerated {err_regen:.4f}")

# %% [markdown]
# ### The lower residual is the rigid-body mode
#
# Compare the fitted $LR$ with the exact rigid-body term $\varphi_\mathrm{rb}\varphi_\mathrm{rb}^T$
# on the measured block (outputs × inputs). Beware of entries that were neither measured
# nor reciprocal to a measured one: `regenerate` builds them from the scaled mode shapes
# alone, *without* residual terms, so they miss the rigid-body mass line at the low end.

# %%
phi_rb = truth_A.rigid  # (8, 1), mass-normalised
rb = phi_rb[A.index(list(meas_A.outputs))] @ phi_rb[A.index(list(meas_A.inputs))].T
lr = pd.DataFrame({"output": [o for o in meas_A.outputs for _ in meas_A.inputs],
                   "input": list(meas_A.inputs) * len(meas_A.outputs),
                   "fitted LR": mm_A.lower_residual.real.ravel(),
                   "phi_rb phi_rb^T": rb.ravel()})
lr["difference (% of max)"] = 100 * (lr["fitted LR"] - lr["phi_rb phi_rb^T"]) / np.abs(rb).max()
lr[lr.output.str.contains("theta")]  # the rotations: the rigid-body mode is a rotation

# %%
a_, b_ = "A.theta11", "A.theta12"
print("entry", (a_, b_), "is regenerated from:", mm_A.entry_source(a_, b_))
w = 2 * np.pi * freq_A
rb_line = -(phi_rb[A.index([a_])] @ phi_rb[A.index([b_])].T)[0, 0] / w**2
frf_figure([[Curve.from_frf(A.frf(freq_A, [a_], [b_]), a_, b_, "truth", **TRUTH),
             Curve.from_frf(mm_A.regenerate(freq_A, [a_], [b_]), a_, b_,
                            "from shapes (no residual terms)", color="tab:red"),
             Curve(freq_A, rb_line, "rigid-body line -phi phi^T / w^2",
                   {"color": "k", "ls": ":"})]],
           phase=False, suptitle=f"An unmeasured entry {a_}/{b_}")

# %%
# Check: noise-free fit of A: poles to 1e-6, LR = phi_rb phi_rb^T to 1e-5 of its largest entry;
# with 1 % noise: frequencies to 0.5 %, and the regeneration at least 3x closer to the truth.
mm_A_clean = fit(exact_A)
lam_A = truth_A.eigenvalues[truth_A.eigenvalues.imag > 0]
lam_A = lam_A[np.abs(lam_A) < 2 * np.pi * 3500]
np.testing.assert_allclose(mm_A_clean.poles, lam_A, rtol=1e-6)
np.testing.assert_allclose(mm_A_clean.lower_residual, rb, rtol=0, atol=1e-5 * np.abs(rb).max())
np.testing.assert_allclose(mm_A.frequencies_hz, f_true, rtol=5e-3)
assert err_regen < err_meas / 3
print(f"noise-free LR vs phi phi^T: {np.abs(mm_A_clean.lower_residual - rb).max() / np.abs(rb).max():.1e}")

# %% [markdown]
# **Take-aways.** Measure the band you will fit; keep seeds explicit; a free subsystem's
# rigid-body mode lives in the lower residual, so fit with the band above 0 Hz; only measured
# (or reciprocal) entries carry the residual terms. Notebook 02 couples these subsystems.
