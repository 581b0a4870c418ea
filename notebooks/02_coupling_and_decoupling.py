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
# # 02 · Coupling and decoupling (LM-FBS)
#
# Frequency-based substructuring predicts the FRFs of an assembly from the FRFs of its
# parts. This notebook couples the two subsystems A and B of the two-stage gear reducer
# (Bouslema et al. 2022) through the three coupling models of the paper, and holds every
# prediction against the exact full model:
#
# * **rigid**: Kramer's first model, a rigid disc whose inertia is split between
#   `A.theta22` and `B.theta31`; interface $\theta_{22} = \theta_{31}$;
# * **Kramer**: Kramer's second model, a torsional spring-damper $k_\theta, c_\theta$
#   between the two halves;
# * **Nelson–Crandall**: translational and torsional spring-dampers between
#   `(x2, y2, theta22)` of A and `(x3, y3, theta31)` of B.
#
# You will see that noise-free coupling is exact to round-off, that fbslab computes only the
# block you ask for, how the interface problem's conditioning is reported, that the paper's
# receptance coupling gives the same numbers, that decoupling gives back B, and why
# measured subsystems should be modally fitted before they are coupled.

# %%
# %matplotlib inline
import time
import warnings

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from fbslab import IllConditionedWarning, compare
from fbslab.coupling import couple, decouple, receptance_coupling
from fbslab.modal import fit
from fbslab.models import reducer
from fbslab.plot.frf import TRUTH, Curve, frf_figure
from fbslab.virtual import RelativeRMSNoise, frequency_grid, measure

pd.set_option("display.precision", 4)

# %% [markdown]
# ## 1. LM-FBS in one formula
#
# Stack the uncoupled subsystems block-diagonally, $u = Y(f + g)$, with $Y =
# \mathrm{diag}(Y_A, Y_B)$ the receptance matrices and $g$ the interface forces. Each
# interface row $r$ is a signed Boolean row of $B$, $(Bu)_r = u_a - u_b$. The interface forces
# are $g = -B^T\lambda$ (Lagrange multipliers $\lambda$). A rigid row imposes compatibility
# $(Bu)_r = 0$; a flexible joint imposes its law $\lambda_r = Z_J (u_a - u_b)$ with $Z_J = k +
# i\omega c - \omega^2 m$, i.e. $(Bu)_r = Y_J\lambda_r$, $Y_J = Z_J^{-1}$ (the joint applies
# $-Z_J(u_a - u_b)$ to $a$ and $+Z_J(u_a-u_b)$ to $b$). Eliminating $\lambda$ gives the
# Lagrange-multiplier FBS of de Klerk, Rixen & Voormeeren (2008, *AIAA J.* 46(5), eqs. 24–27):
#
# $$Y_C = Y - Y B^T \left(B Y B^T + Y_J\right)^{-1} B Y$$
#
# with $Y_J = 0$ on the rigid rows. On every frequency line this is one small solve of the
# size of the interface (1 for the rigid and Kramer couplings, 3 for Nelson–Crandall), all
# lines at once.

# %%
A, B = reducer.subsystems()
freq = frequency_grid(4.0, 4000.0, 4.0)  # Hz, 1000 lines (the free subsystems: no 0 Hz line)
Y_A, Y_B = A.frf(freq), B.frf(freq)      # the exact ("noise-free measured") subsystem FRFs
print(Y_A, Y_B, sep="\n")
for c in reducer.COUPLINGS:
    rigid, joints = reducer.interface(coupling=c)
    print(f"{c:16s} rigid pairs {rigid}  joints {joints}")

# %% [markdown]
# ## 2. Noise-free coupling equals the full model (to round-off)
#
# `couple(subsystems, interfaces)` takes a list of FRFs and a list of interfaces: a pair
# `(a, b)` is rigid, a `Joint(a, b, k, c, m)` is flexible. The ground truth is the full
# reducer built directly as one lumped model (`reducer.full_model`), not by assembly. With
# the rigid coupling the two coupling halves are one DOF there: `B.theta31` is an alias of
# `A.theta22`, so the full model answers for both labels.

# %%
coupled, rows = {}, []
for c in reducer.COUPLINGS:
    rigid, joints = reducer.interface(coupling=c)
    t0 = time.perf_counter()
    H = couple([Y_A, Y_B], rigid + joints)  # every DOF of A and B, both sides of the interface
    dt = time.perf_counter() - t0
    full = reducer.full_model(coupling=c)
    truth = full.frf(freq, H.outputs, H.inputs)
    coupled[c] = (H, truth)
    rows.append({"coupling": c, "full-model DOFs": full.n_dof, "block": f"{H.shape[1]}x{H.shape[2]}",
                 "max line error": compare.max_relative_error(H, truth),
                 "coupling time (ms)": 1e3 * dt})
errors = pd.DataFrame(rows).set_index("coupling")
errors

# %% [markdown]
# "max line error" is $\max_\omega \lVert Y_C(\omega) - Y_\mathrm{full}(\omega)\rVert_F /
# \lVert Y_\mathrm{full}(\omega)\rVert_F$ over the 16 × 16 matrix (`compare.max_relative_error`).
# The next cell is the notebook's main check: the noise-free coupling of exact subsystem
# FRFs must reproduce the full model to round-off.

# %%
for c, (H, truth) in coupled.items():
    err = compare.max_relative_error(H, truth)
    assert err < 1e-10, (c, err)
fig, ax = plt.subplots(figsize=(7.5, 3.2), layout="constrained")
for c, (H, truth) in coupled.items():
    ax.semilogy(freq, compare.relative_error(H, truth, kind="line"), lw=0.8, label=c)
ax.set_xlabel("frequency (Hz)")
ax.set_ylabel(r"$\|Y_C - Y_{full}\|_F / \|Y_{full}\|_F$")
ax.set_title("LM-FBS of the exact subsystem FRFs against the full model")
ax.grid(alpha=0.3)
ax.legend()
plt.show()

# %%
entry = ("B.theta42", "A.theta11")  # receiver rotation per motor torque: through the coupling
panels = [[Curve.from_frf(truth, *entry, "full model (truth)", **TRUTH),
           Curve.from_frf(H, *entry, f"LM-FBS, {c}")]
          for c, (H, truth) in coupled.items()]
frf_figure(panels, titles=[f"{c}: {entry[0]}/{entry[1]}" for c in coupled], ncols=3,
           phase=False, legend="axes", suptitle="Coupled reducer, three coupling models")

# %% [markdown]
# ## 3. Compute only what is asked
#
# Only the requested block is formed:
# $Y_C[o, i] = Y[o, i] - Y[o, :]B^T (BYB^T + Y_J)^{-1} B Y[:, i]$. The subsystem FRFs must
# hold the interface DOFs as outputs *and* inputs, and each requested output (input) as an
# output (input) of its subsystem; nothing else is needed.

# %%
rigid, joints = reducer.interface(coupling="kramer")
t0 = time.perf_counter()
part = couple([Y_A, Y_B], rigid + joints, outputs=["B.theta42", "A.y2"], inputs=["A.theta11"])
t_part = time.perf_counter() - t0
H_k, truth_k = coupled["kramer"]
print(part, f"in {1e3 * t_part:.1f} ms")
# Check: the block equals the same entries of the full coupling, and the exact model.
np.testing.assert_allclose(part.data, H_k.block(part.outputs, part.inputs), rtol=0,
                           atol=1e-12 * np.abs(Y_A.data).max())
assert compare.max_relative_error(part, truth_k.select(part.outputs, part.inputs)) < 1e-10

# the subsystems only need the interface DOFs and the requested ones:
small_A = Y_A.select(["A.theta22", "A.y2"], ["A.theta22", "A.theta11"])
small_B = Y_B.select(["B.theta31", "B.theta42"], ["B.theta31"])
np.testing.assert_allclose(couple([small_A, small_B], rigid + joints, part.outputs,
                                  part.inputs).data, part.data, rtol=1e-12)

# %% [markdown]
# ## 4. Conditioning of the interface problem
#
# Each line solves $(BYB^T + Y_J)\lambda = \dots$. `return_info=True` returns a
# `CouplingInfo` with the 2-norm condition number of that matrix on every line. A 1 × 1
# interface (rigid, Kramer) has condition number 1 by definition; the 3 × 3 Nelson–Crandall
# interface mixes translations (m/N) and a rotation (rad/(N m)) and is dominated at low
# frequency by the free subsystems' rigid-body receptance, so its condition number is
# large there. (The 2-norm condition number depends on the units of the DOFs: it measures
# how much a *relative* error of the interface matrix can be amplified, so it is a warning
# light, not an error bar.) A line above `cond_threshold` (default $10^{10}$) raises an
# `IllConditionedWarning` naming the worst line; a numerically singular line raises
# `SingularInterfaceError`.

# %%
fig, ax = plt.subplots(figsize=(7.5, 3.2), layout="constrained")
for c in reducer.COUPLINGS:
    rigid, joints = reducer.interface(coupling=c)
    _, info = couple([Y_A, Y_B], rigid + joints, outputs=["A.y2"], inputs=["A.theta11"],
                     return_info=True)
    ax.semilogy(freq, info.cond, ls="--" if c == "rigid" else "-",
                label=f"{c} ({len(info.interface)} interface rows)")
    print(f"{c:16s} worst line {info.worst_line[0]:7.1f} Hz, condition number "
          f"{info.worst_line[1]:.3g}")
ax.set_xlabel("frequency (Hz)")
ax.set_ylabel("cond$(BYB^T + Y_J)$")
ax.grid(alpha=0.3)
ax.legend()
plt.show()

rigid, joints = reducer.interface(coupling="nelson-crandall")
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    couple([Y_A, Y_B], rigid + joints, outputs=["A.y2"], inputs=["A.theta11"],
           cond_threshold=1e6)
msgs = [str(w.message) for w in caught if issubclass(w.category, IllConditionedWarning)]
print("IllConditionedWarning:", msgs[0])
assert msgs  # the threshold was crossed and reported

# %% [markdown]
# ## 5. Receptance coupling gives the same
#
# Bouslema et al. (2022, eqs. 1, 7–12, after Jetmundsen, Bielawa & Flannelly 1988) write
# the coupling of two subsystems with coupling DOFs $c$ through the partitioned receptances:
# the coupling force on A's side solves
# $\left({}_AH_{cc} + {}_BH_{cc} + H_J\right) g = {}_BH_{c*} f_B - {}_AH_{c*} f_A$ (eq. 9), then
# $u_A = {}_AH f_A + {}_AH_{*c}\, g$ and $u_B = {}_BH f_B - {}_BH_{*c}\, g$ (eqs. 10–11).
# It is the same algebra as LM-FBS, implemented independently in
# `fbslab.coupling.receptance_coupling`, so the two must agree to round-off. For the
# Nelson–Crandall coupling it is the paper's second method: three coupling DOFs and
# $H_J = \mathrm{diag}(h_{tt}, h_{tt}, h_{rr})$ (eq. 8).

# %%
for c, (H, _truth) in coupled.items():
    rigid, joints = reducer.interface(coupling=c)
    pairs = list(rigid) + [(j.a, j.b) for j in joints]
    rc = receptance_coupling(Y_A, Y_B, pairs, joint=(list(joints) or None))
    diff = np.abs(rc.data - H.data).max() / np.abs(H.data).max()
    print(f"{c:16s} pairs {pairs}: |RC - LM-FBS| / max|H| = {diff:.1e}")
    assert diff < 1e-12

# %% [markdown]
# ## 6. Decoupling gives back B
#
# Decoupling removes a known subsystem from an assembly: couple the assembly with the
# *negative* receptance of the removed part, $Y = \mathrm{diag}(Y_{AB}, -Y_A)$, imposing
# compatibility on the compatibility set $C$ and equilibrium on the equilibrium set $E$
# (Voormeeren & Rixen 2012, *J. Sound Vib.* 331, eq. 14):
#
# $$Y_\mathrm{dec} = Y - Y B_E^T \left(B_C Y B_E^T\right)^{+} B_C Y$$
#
# With the interface DOFs alone ($C = E$) it is LM-FBS with a minus sign; with extra
# internal DOFs of the removed part in $C$ (`extended=`) the problem is solved in the
# least-squares sense. Removing A from the coupled reducer must give B back.

# %%
for c, (H, _truth) in coupled.items():
    rigid, joints = reducer.interface(coupling=c)
    dec = decouple(H, Y_A, rigid + joints)  # the assembly's DOFs that are not A's
    err = compare.max_relative_error(dec, Y_B.select(dec.outputs, dec.inputs))
    print(f"{c:16s} decoupled {dec.shape[1]}x{dec.shape[2]} block of B, max line error {err:.1e}")
    assert err < 1e-9

# %% [markdown]
# ## 7. Coupling measured subsystems: why fitting first helps
#
# Now the subsystems are measured with a 1 % noise floor (100–3500 Hz, 2 Hz lines; every DOF
# as output, the interface DOFs of all three couplings and two drive points as inputs). We
# couple (a) the raw noisy FRFs and (b) the FRFs regenerated from a modal fit of each
# subsystem (notebook 01), and compare both with the truth.

# %%
freq_m = frequency_grid(100.0, 3500.0, 2.0)
inputs = {"A": ["A.x2", "A.y2", "A.theta22", "A.theta11", "A.x1"],
          "B": ["B.x3", "B.y3", "B.theta31", "B.theta42", "B.x4"]}
noise = RelativeRMSNoise(0.01)
measured = {"A": measure(A, freq_m, inputs=inputs["A"], noise=noise, seed=1),
            "B": measure(B, freq_m, inputs=inputs["B"], noise=noise, seed=2)}
fitted = {k: fit(v).regenerate(freq_m) for k, v in measured.items()}

outs = list(A.labels) + list(B.labels)
ins = ["A.theta11", "A.x1", "B.x4"]  # inputs of the prediction: measured drive points
rows, preds = [], {}
for c in reducer.COUPLINGS:
    rigid, joints = reducer.interface(coupling=c)
    truth = reducer.full_model(coupling=c).frf(freq_m, outs, ins)
    raw = couple([measured["A"], measured["B"]], rigid + joints, outs, ins)
    fit_pred = couple([fitted["A"], fitted["B"]], rigid + joints, outs, ins)
    preds[c] = (truth, raw, fit_pred)
    for name, p in (("raw noisy FRFs", raw), ("fitted FRFs", fit_pred)):
        rows.append({"coupling": c, "subsystems": name,
                     "global relative error": compare.relative_error(p, truth, kind="global"),
                     "median line error": np.median(compare.relative_error(p, truth)),
                     "min FRAC": np.nanmin(compare.frac(p, truth))})
pd.DataFrame(rows).set_index(["coupling", "subsystems"])

# %%
truth, raw, fit_pred = preds["kramer"]
entries = [("A.y2", "A.x1"), ("B.theta42", "A.theta11")]
panels = [[Curve.from_frf(truth, o, i, "truth (full model)", **TRUTH),
           Curve.from_frf(raw, o, i, "coupled raw noisy FRFs", color="0.3", lw=0.6),
           Curve.from_frf(fit_pred, o, i, "coupled fitted FRFs", color="tab:red")]
          for o, i in entries]
frf_figure(panels, titles=[f"Kramer coupling: {o}/{i}" for o, i in entries],
           suptitle="Coupling measured subsystems (1 % noise floor)")

# %% [markdown]
# Why the raw coupling is so poor: at the coupled system's resonances the interface matrix
# $BYB^T + Y_J$ is nearly singular (its inverse has the coupled poles). There it is a small
# difference of large terms, so 1 % noise on the terms is a large error on the difference,
# and the inverse amplifies it into every coupled FRF. Noisy data are also not reciprocal
# and do not share one set of poles, so the coupled result shows spurious peaks. The fitted model is a
# smooth, reciprocal, physically consistent representation of each subsystem, with the
# noise averaged over hundreds of lines, and it has exactly the residual terms that the
# interface receptances need. Check: the fitted coupling is at least five times closer to
# the truth than the raw one, for every coupling model.

# %%
for c, (truth, raw, fit_pred) in preds.items():
    e_raw = compare.relative_error(raw, truth, kind="global")
    e_fit = compare.relative_error(fit_pred, truth, kind="global")
    assert e_fit < 0.1 and e_fit < e_raw / 5, (c, e_raw, e_fit)
print("fitted-then-coupled is within 10 % of the truth, and > 5x better than raw coupling")

# %% [markdown]
# **Take-aways.** LM-FBS is exact for exact data; ask only for the block you need; watch the
# condition number of the interface problem; the receptance coupling of the paper is the
# same algebra; decoupling undoes coupling; and fit measured subsystems before coupling
# them. Notebook 03 turns the problem around: identify the joint from the FRFs.
