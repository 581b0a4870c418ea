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
# # 03 · Joint identification
#
# Notebook 02 coupled two subsystems through a *known* joint. In a test the joint is usually
# the unknown: a bolted flange, a rubber mount, an elastic coupling. Joint identification
# turns the coupling around: from the FRFs of the assembly and of the free subsystems it
# recovers the joint's dynamic stiffness $Z_J(\omega) = k + i\omega c$, and then its
# parameters $k, c$ with error bars.
#
# The test case is the reducer's **Kramer coupling**: a torsional spring-damper between the
# coupling halves `A.theta22` and `B.theta31`, $k_\theta = 5\cdot10^4$ N m/rad,
# $c_\theta = 0.25$ N m s/rad. You will
#
# 1. identify it with three methods (in-situ, transfer, forward), noise-free (exact) and
#    with 1 % noise;
# 2. look at the line-by-line $Z_J(f)$ and its uncertainty;
# 3. sweep the joint stiffness from soft to stiff and see why identification degrades:
#    conditioning.

# %%
# %matplotlib inline
import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fbslab import IllConditionedWarning
from fbslab.joint import identify_joint
from fbslab.models import reducer
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

pd.set_option("display.float_format", lambda x: f"{x:.4g}")
pd.set_option("display.width", 130)

# %% [markdown]
# ## 1. Three ways to recover $Z_J$
#
# Notation (receptances, every line at once): the joint joins $a$ = `A.theta22` to $b$ =
# `B.theta31`; $Y_{aa}$, $Y_{bb}$ are the free subsystems' interface receptances,
# $Y_C$ the assembly's, and $Y_S = Y_{aa} + Y_{bb}$. The joint applies $-Z_J(u_a - u_b)$ to
# $a$ and $+Z_J(u_a - u_b)$ to $b$ (DESIGN.md sign convention).
#
# * **in-situ** (Meggitt, Elliott, Moorhouse & Lai 2016, *Proc. IMechE C* 230(6)). Inverting
#   a receptance restricted to the interface gives the dynamic stiffness condensed on it, so
#   $$Y_{C,II}^{-1} = \mathrm{diag}\left(Y_{aa}^{-1}, Y_{bb}^{-1}\right)
#     + \begin{bmatrix} Z_J & -Z_J \\ -Z_J & Z_J \end{bmatrix}
#     \quad\Rightarrow\quad Z_J = -\left[Y_{C,II}^{-1}\right]_{ab}.$$
#   The coupled FRF at both sides of the joint is enough: the subsystems sit in the diagonal
#   blocks.
# * **transfer** (Tsai & Chou 1988, *J. Sound Vib.* 125(3); Ren & Beards 1995, *J. Sound Vib.*
#   186(4)). LM-FBS (notebook 02) gives the transfer across the joint
#   $Y_{C,ab} = Y_{aa}\,D\,Y_{bb}$ with $D = (Y_S + Z_J^{-1})^{-1}$, hence
#   $$Z_J = \left(D^{-1} - Y_{aa} - Y_{bb}\right)^{-1}, \qquad
#     D = Y_{aa}^{-1} Y_{C,ab} Y_{bb}^{-1}.$$
# * **forward** (maximum-likelihood model updating). Choose $k, c$ such that the LM-FBS
#   coupling of the measured subsystems through $Z_J = k + i\omega c$ reproduces the
#   measured assembly, with errors in *all* FRFs (errors in variables), and take the error
#   bars from the likelihood. It starts from a direct estimate.
#
# The direct methods give $Z_J$ on every line; a robust weighted least-squares fit of
# $k + i\omega c$ to it, weighted by the first-order noise variance of each line, gives
# $k, c$ and their standard errors. `identify_joint(coupled, [sub_A, sub_B], pairs, method=)`
# does all of it; by default only the band that carries 99 % of the information about $k$
# and $c$ is used.

# %%
A, B = reducer.subsystems()
params = reducer.load_parameters()
_, (joint,) = reducer.interface(params, "kramer")
pairs = [(joint.a, joint.b)]
print(joint)

freq = frequency_grid(100.0, 3500.0, 2.0)  # Hz; the free subsystems: no line near 0 Hz
dofs = [joint.a, joint.b]


def measure_all(full, noise=None, seeds=(1, 2, 3), freq=freq):
    # the subsystems' interface FRFs (1x1 each) and the assembly's 2x2 interface block
    sub_a = measure(A, freq, [joint.a], [joint.a], noise=noise, seed=seeds[0])
    sub_b = measure(B, freq, [joint.b], [joint.b], noise=noise, seed=seeds[1])
    coupled = measure(full, freq, dofs, dofs, noise=noise, seed=seeds[2])
    return coupled, [sub_a, sub_b]


full = reducer.full_model(params, "kramer")  # the ground truth, holding the true joint
exact_data = measure_all(full)
noisy_data = measure_all(full, RelativeRMSNoise(0.01))
print(exact_data[0], *exact_data[1], sep="\n")

# %% [markdown]
# ## 2. Noise-free: every method is exact

# %%
METHODS = ["in-situ", "transfer", "forward"]


def identify(data, method, **kw):
    # IllConditionedWarning flags poorly identifiable parameters (stiff joints, section 5):
    # silenced here, and kept in est.info.warnings, which the sweep below reports.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IllConditionedWarning)
        return identify_joint(data[0], data[1], pairs, method=method, **kw)


rows = []
for m in METHODS:
    est = identify(exact_data, m)
    rows.append({"method": m, "k (N m/rad)": est.k[0], "k error": est.k[0] / joint.k - 1,
                 "c (N m s/rad)": est.c[0], "c error": est.c[0] / joint.c - 1,
                 "band (Hz)": f"{est.band[0]:.0f}-{est.band[1]:.0f}"})
clean = pd.DataFrame(rows).set_index("method")
clean

# %%
# Check: noise-free identification recovers the true joint to round-off.
assert np.all(np.abs(clean["k error"]) < 1e-9), clean["k error"]
assert np.all(np.abs(clean["c error"]) < 1e-9), clean["c error"]

# %% [markdown]
# ## 3. With 1 % noise on every FRF
#
# The same measurement with a 1 % noise floor on the two subsystem FRFs and the assembly
# (independent seeds). Each estimate comes with a standard error; "error / std" says how
# many standard errors the estimate is off the truth: of order 1 when the error bars are
# honest, much larger when a method is biased or its first-order error bars are too
# optimistic.

# %%
estimates, rows = {}, []
for m in METHODS:
    est = identify(noisy_data, m)
    estimates[m] = est
    rows.append({"method": m,
                 "k (N m/rad)": est.k[0], "k std": est.k_std[0],
                 "k error (%)": 100 * (est.k[0] / joint.k - 1),
                 "k error / std": (est.k[0] - joint.k) / est.k_std[0],
                 "c (N m s/rad)": est.c[0], "c std": est.c_std[0],
                 "c error (%)": 100 * (est.c[0] / joint.c - 1)})
noisy_table = pd.DataFrame(rows).set_index("method")
noisy_table

# %%
# Check: with 1 % noise the stiffness is found within 3 % and the damping within 30 %.
for m, est in estimates.items():
    assert abs(est.k[0] / joint.k - 1) < 0.03, (m, est.k[0])
    assert abs(est.c[0] / joint.c - 1) < 0.3, (m, est.c[0])

# %% [markdown]
# ## 4. The joint's dynamic stiffness, line by line
#
# `JointEstimate.Z` is the direct line-by-line estimate on the band used, `Z_var` its
# first-order variance ($\mathrm{Var}\,\mathrm{Re} = \mathrm{Var}\,\mathrm{Im} =
# \mathrm{Var}/2$), and `impedance()` the fitted model. The real part is the stiffness $k$,
# the imaginary part $\omega c$. The estimate is precise near the coupled modes that deform
# the joint, and noise-dominated far from them: that is what the weights and the
# information band account for.

# %%
est = estimates["in-situ"]
f = est.freq
Z = est.Z[:, 0, 0]
sd = np.sqrt(est.Z_var[:, 0, 0] / 2)
Z_true = joint.impedance(2 * np.pi * f)
Z_fit = est.impedance()[:, 0, 0]
fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5), layout="constrained")
for ax, part, name in ((axes[0], np.real, "Re $Z_J$ = k (N m/rad)"),
                       (axes[1], np.imag, r"Im $Z_J$ = $\omega c$ (N m/rad)")):
    ax.fill_between(f, part(Z) - 2 * sd, part(Z) + 2 * sd, color="tab:blue", alpha=0.2,
                    lw=0, label="direct estimate ± 2 std")
    ax.plot(f, part(Z), color="tab:blue", lw=0.6, label="direct estimate (in-situ)")
    ax.plot(f, part(Z_true), color="k", lw=2, alpha=0.5, label="true joint")
    ax.plot(f, part(Z_fit), color="tab:red", ls="--", label="fitted k + i w c")
    ax.set_ylabel(name)
    ax.grid(alpha=0.3)
    lim = np.abs(part(Z_true)).max()
    ax.set_ylim(-1.0 * lim, 2.5 * lim)
axes[0].set_title("Kramer joint identified from 1 % noisy FRFs")
axes[0].legend(ncol=2, fontsize=8, loc="upper right")
axes[1].set_xlabel("frequency (Hz)")
plt.show()

# %% [markdown]
# ## 5. From soft to stiff: why identification degrades
#
# Now the same experiment for joints from very soft ($10^3$ N m/rad) to very stiff
# ($10^8$ N m/rad). The assembly's response depends on the joint through
# $D = (Y_S + Y_J)^{-1}$ with the joint receptance $Y_J = Z_J^{-1}$. For a stiff joint
# $Y_J \ll Y_S$: the assembly barely differs from the rigidly coupled one, and every method
# must recover the small $Y_J$ as the difference of large measured quantities (the transfer
# method literally computes $Y_J = D^{-1} - Y_S$). A relative noise $\varepsilon$ on the
# data becomes a relative error of about $\varepsilon\,\lvert Y_S\rvert / \lvert Y_J\rvert$
# on $Z_J$: the **cancellation ratio** $\rho = \lvert Y_S\rvert / \lvert Y_J\rvert =
# \lvert Y_S Z_J\rvert$ is the condition number of the problem. Beyond the first-order
# regime, inverting noisy data also *biases* the direct estimates.

# %%
beta = params["damping"]["beta"]  # joint damping c = beta k, as in the parameter file
k_sweep = [1e3, 1e4, 1e5, 1e6, 1e7, 1e8]
freq_s = frequency_grid(100.0, 3500.0, 4.0)  # coarser lines: 36 identifications to run
Y_S = (A.frf(freq_s, [joint.a], [joint.a]).data
       + B.frf(freq_s, [joint.b], [joint.b]).data)[:, 0, 0]
rows = []
for k in k_sweep:
    p = reducer.load_parameters(overrides={"coupling": {"kramer": {"k_theta": k,
                                                                   "c_theta": beta * k}}})
    full_k = reducer.full_model(p, "kramer")
    rho = np.abs(Y_S * (k + 1j * 2 * np.pi * freq_s * beta * k))
    exact_k = measure_all(full_k, freq=freq_s)
    noisy_k = measure_all(full_k, RelativeRMSNoise(0.01), freq=freq_s)
    for m in METHODS:
        e0 = identify(exact_k, m)
        e1 = identify(noisy_k, m)
        rows.append({"k true": k, "method": m, "median rho": np.median(rho),
                     "noise-free k error": abs(e0.k[0] / k - 1),
                     "k error (%)": 100 * (e1.k[0] / k - 1),
                     "k std (%)": 100 * e1.k_std[0] / k,
                     "warnings": len(e1.info.warnings)})
sweep = pd.DataFrame(rows)
sweep.pivot(index="k true", columns="method", values=["k error (%)", "k std (%)", "warnings"])

# %%
fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8), layout="constrained")
for m in METHODS:
    s = sweep[sweep.method == m]
    ax1.loglog(s["k true"], np.abs(s["k error (%)"]), "o-", label=f"{m}: |error|")
    ax1.loglog(s["k true"], s["k std (%)"], "x:", color=ax1.lines[-1].get_color(),
               label=f"{m}: reported std")
ax1.set_xlabel("true joint stiffness k (N m/rad)")
ax1.set_ylabel("stiffness error (%), 1 % noise")
ax1.grid(alpha=0.3, which="both")
ax1.legend(fontsize=7)
s = sweep[sweep.method == "in-situ"]
ax2.loglog(s["k true"], s["median rho"], "ks-")
ax2.set_xlabel("true joint stiffness k (N m/rad)")
ax2.set_ylabel(r"median cancellation ratio $|Y_S Z_J|$")
ax2.grid(alpha=0.3, which="both")
fig.suptitle("Identification from soft to stiff joints")
plt.show()

# %%
# Check: noise-free identification is exact at every stiffness; the cancellation ratio grows
# with k; with noise the direct methods identify the stiff joint (1e8) far worse than the
# moderate ones (1e4, 1e5).
assert sweep["noise-free k error"].max() < 1e-8, sweep["noise-free k error"].max()
rho_k = sweep[sweep.method == "in-situ"]["median rho"].to_numpy()
assert np.all(np.diff(rho_k) > 0)
for m in ["in-situ", "transfer"]:
    err = sweep[sweep.method == m].set_index("k true")["k error (%)"].abs()
    assert err[1e8] > 10 * max(err[1e4], err[1e5], 0.1), (m, err.to_dict())

# %% [markdown]
# **Reading the sweep.** Soft and moderate joints (cancellation ratio up to about 1) are
# identified to a fraction of a percent. As the joint stiffens the ratio grows like $k$, the
# direct estimates become biased (low: the inverse of noisy data) far beyond their
# first-order error bars (and without a warning: do not trust a direct method's standard
# error for a stiff joint), while the forward (maximum-likelihood) method stays unbiased
# longer but its error bars grow, and it warns when a parameter is barely identifiable: the
# data simply carry little information about a joint that is much stiffer than the
# subsystems at the interface. The cure is in the test design, not in
# the algebra: measure where the joint deforms (modes that load it), use less noisy
# interface FRFs, or identify the joint's compliance relative to a rigid connection.
