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
# # 04 · Reproducing the paper
#
# Bouslema, Fakhfakh, Nasri & Haddar, *Effect of elastic couplings on the dynamic behavior of
# transmission systems*, C. R. Mécanique 350 (2022) 343–359 (CC BY 4.0; text in
# `shared/reference/bouslema-2022-elastic-couplings.txt`), model a two-stage spur-gear
# reducer as two single-stage subsystems A and B joined by a coupling, and couple their
# FRFs by receptance coupling. This notebook rebuilds
#
# 1. the model, and in particular the mesh stiffness $K_m = k_m v v^T$ (rank one);
# 2. Table 3 (natural frequencies of A, B and the rigidly coupled AB), ours against the
#    paper's;
# 3. the coupling-stiffness study of section 4.3: the frequency shifts of the coupled modes
#    for the Kramer joint's cases 1–3;
# 4. one FRF figure of the kind of the paper's Figure 5.
#
# **Caveat.** The paper's Table 2 (its parameters) is lost from the published text, so fbslab
# uses documented representative values (`src/fbslab/data/reducer.toml`): the brief's
# stiffnesses and gear geometry, with the gear-centre masses and the coupling inertia
# calibrated on three features of Table 3 that depend on one parameter each. Expect the
# *trends* to agree, not every number.

# %%
# %matplotlib inline
import numpy as np
import pandas as pd

from fbslab import compare, studies
from fbslab.models import reducer
from fbslab.plot.frf import TRUTH, Curve, frf_figure

pd.set_option("display.float_format", lambda x: f"{x:.1f}" if abs(x) >= 10 else f"{x:.3f}")
pd.set_option("display.width", 120)
params = reducer.load_parameters()  # the embedded default; a dict of the TOML tables
{k: params[k] for k in ("gear", "stiffness", "mass", "inertia")}

# %% [markdown]
# ## 1. The model: one stage, and the mesh as a rank-one stiffness
#
# Each stage has 8 lumped DOFs (the paper's eqs. 21–24): the pinion and wheel centres move
# in $x, y$ on bearings (springs $k_b$ to ground), the shafts are massless torsion springs
# $k_\theta$, and the gears mesh along the line of action with a constant mean mesh stiffness
# $k_m$. With both rotations counted positive when they close the mesh, the mesh deflection
# over $(x_p, y_p, x_w, y_w, \theta_p, \theta_w)$ is
#
# $$\delta = (x_p - x_w)\sin\alpha + (y_p - y_w)\cos\alpha + r_{bp}\theta_p + r_{bw}\theta_w
#   = v^T q, \qquad v = [\sin\alpha,\ \cos\alpha,\ -\sin\alpha,\ -\cos\alpha,\ r_{bp},\ r_{bw}]$$
#
# and its strain energy $\tfrac12 k_m\delta^2$ gives $K_m = k_m v v^T$: a **rank-one** matrix
# whose only nonzero eigenvalue is $k_m\lvert v\rvert^2$. (This is the derivation behind the
# paper's eqs. 25–29, whose printed matrices carry typesetting errors: eq. 29 prints
# $s_3 = \sin\alpha$ where $v v^T$ gives $\sin^2\alpha$.)

# %%
d = reducer.derived_parameters(params, "A")  # radii, masses, inertias, stiffnesses (SI)
v = reducer.mesh_vector(d["alpha"], d["rb_p"], d["rb_w"])
K_m = d["k_mesh"] * np.outer(v, v)
eig = np.linalg.eigvalsh(K_m)
print("v =", v.round(5))
print("eigenvalues of K_m (N/m):", eig)

# Check 1: rank one, nonzero eigenvalue k_m |v|^2.
assert np.linalg.matrix_rank(K_m) == 1
np.testing.assert_allclose(eig[-1], d["k_mesh"] * v @ v, rtol=1e-12)
# Check 2: the stage model really carries k_m v v^T: doubling k_m adds exactly k_m v v^T on
# the mesh DOFs and nothing elsewhere.
A = reducer.stage(params, "A")
A2 = reducer.stage(reducer.load_parameters(overrides={"stiffness": {"mesh": 2 * d["k_mesh"]}}), "A")
mesh_dofs = A.index(["A.x1", "A.y1", "A.x2", "A.y2", "A.theta12", "A.theta21"])
dK = A2.K - A.K
np.testing.assert_allclose(dK[np.ix_(mesh_dofs, mesh_dofs)], K_m, rtol=0, atol=1e-12 * d["k_mesh"])
dK[np.ix_(mesh_dofs, mesh_dofs)] = 0.0
assert np.abs(dK).max() < 1e-12 * d["k_mesh"]
pd.DataFrame(A.K, index=A.labels, columns=A.labels).map(lambda x: f"{x:.3g}")

# %% [markdown]
# ## 2. Table 3: natural frequencies of A, B and AB
#
# `studies.table3()` puts the paper's Table 3 next to fbslab's undamped normal modes, paired
# by rank (two different models: rank pairing is not a mode-to-mode identification). Three
# features are calibrated: a gear centre has one mode that the mesh does not see (motion
# normal to the line of action), at exactly $\sqrt{k_b/m}$, which fixes the wheel and pinion
# masses from the repeated 650 and 970 Hz; and the 33,628 Hz mode of each subsystem is the
# coupling half-inertia on its shaft, which fixes $I_c$. Everything else is a prediction.

# %%
t3 = studies.table3(params)
t3[["paper A", "fbslab A", "A diff (%)", "paper B", "fbslab B", "B diff (%)"]].head(8)

# %%
t3[["paper AB", "fbslab AB", "AB diff (%)", "paper AB coupled", "fbslab AB coupled"]]

# %% [markdown]
# The columns "coupled" mark the *global (coupled) frequencies*: the paper names 260, 630,
# 870 and 1910 Hz (section 4.2); fbslab flags the modes that move by more than 5 % when the
# rigid coupling is replaced by the softest Kramer joint (next section). Our mesh modes
# (about 1350 and 2990 Hz) are stiffer than the paper's (1110, 1950 Hz), which points to a
# softer effective mesh or larger gear inertias in the lost Table 2.

# %%
# Check: the fbslab columns are the exact modes (full model vs. primal assembly of A and B),
# and the calibrated features hold exactly.
f_ab = np.sort(reducer.assembled_model(params, "rigid").normal_modes()[0])
np.testing.assert_allclose(t3["fbslab AB"].to_numpy(), f_ab, rtol=1e-9, atol=1e-6)
f_a = t3["fbslab A"].dropna().to_numpy()
for m in (d["m_w"], d["m_p"]):  # mesh-free bearing modes: sqrt(k_b / m)
    f_b = np.sqrt(d["k_bearing"] / m) / (2 * np.pi)
    assert np.min(np.abs(f_a - f_b)) < 1e-9 * f_b, f_b
print("calibrated bearing modes (Hz):",
      [round(float(np.sqrt(d["k_bearing"] / m) / (2 * np.pi)), 3) for m in (d["m_w"], d["m_p"])])

# %% [markdown]
# ## 3. Coupling stiffness: cases 1–3 (section 4.3)
#
# The paper replaces the rigid coupling by Kramer's torsional joint and studies three
# regimes of its stiffness against the subsystems' receptance at the interface,
# $[H_1] = {}_AH_{cc} + {}_BH_{cc}$ against $[C] = K_s^{-1}$: case 1 a soft joint
# ($\lVert H_1\rVert \ll \lVert C\rVert$), case 2 comparable, case 3 stiff (the response tends
# to the rigid one). Its first three coupled modes move from 257, 625, 872 Hz (rigid) to
# 157/568/851 (case 1), 224/599/860 (case 2) and 253/621/868 Hz (case 3).
#
# fbslab's cases, `[study].coupling_cases`, are chosen so that the *first* coupled mode
# falls to the paper's fraction of its rigid value. `studies.coupled_modes` follows every
# mode of the rigid model continuously (small geometric steps of $k_\theta$, pairing by
# mass-weighted MAC) so that a mode keeps its identity when it crosses another one.

# %%
ks = [float(k) for k in params["study"]["coupling_cases"]]
print("Kramer torsional stiffness of cases 1-3 (N m/rad):", ks)
modes = studies.coupled_modes(params)
modes

# %%
first = modes[modes["coupled"]].head(3)
rows = []
for key, col in [("rigid", "rigid_hz"), ("case 1", "case 1_hz"), ("case 2", "case 2_hz"),
                 ("case 3", "case 3_hz")]:
    paper = studies.PAPER["section_4_3"][key]
    for r in range(3):
        rows.append({"configuration": key, "coupled mode": r + 1,
                     "fbslab (Hz)": first[col].iloc[r], "paper (Hz)": paper[r],
                     "fbslab / rigid": first[col].iloc[r] / first["rigid_hz"].iloc[r],
                     "paper / rigid": paper[r] / studies.PAPER["section_4_3"]["rigid"][r]})
pd.DataFrame(rows).set_index(["configuration", "coupled mode"]).round(3)

# %%
# Check: every followed frequency is an exact mode of that case's full model, and each mode
# moves monotonically with the joint stiffness (d omega^2 / dk = phi^T dK/dk phi >= 0):
# case 1 <= case 2 <= case 3 <= rigid.
beta = params["damping"]["beta"]
def kramer_params(k):
    return reducer.load_parameters(overrides={"coupling": {"kramer": {"k_theta": k,
                                                                      "c_theta": beta * k}}})

for j, k in enumerate(ks):
    exact = reducer.full_model(kramer_params(k), "kramer").normal_modes()[0]
    tracked = modes[f"case {j + 1}_hz"].to_numpy()
    gap = np.min(np.abs(tracked[:, None] - exact[None, :]), axis=1) / tracked
    assert gap.max() < 1e-9, (k, gap.max())
order = modes[["case 1_hz", "case 2_hz", "case 3_hz", "rigid_hz"]].to_numpy()
assert np.all(np.diff(order, axis=1) >= -1e-9 * order[:, 1:])
ratio = first["case 1_hz"].iloc[0] / first["rigid_hz"].iloc[0]
print(f"first coupled mode, case 1 / rigid: fbslab {ratio:.3f}, paper {157 / 257:.3f}")

# %% [markdown]
# ## 4. An FRF figure of the kind of Figure 5
#
# Figure 5 of the paper shows the FRF of subsystem A in the radial direction of the second
# bearing (`A.y2`) and in the torsional direction at the coupling (`A.theta22`), for the
# rigid coupling and the flexible cases. As in the paper, each curve is obtained **by
# coupling the subsystem FRFs** (receptance coupling, eq. 1: `studies.substructure`), and
# the exact full model is drawn under it as a wide grey band: a coloured line inside the
# grey band is an exact agreement.

# %%
freq = np.arange(2.0, 4000.0 + 1.0, 2.0)  # Hz
dofs = ["A.y2", "A.theta22"]
configs = [("rigid coupling", params, "rigid")]
configs += [(f"case {j + 1}: k = {k:.0e} N m/rad", kramer_params(k), "kramer")
            for j, k in enumerate(ks)]
results = []
for label, p, coupling in configs:
    sub = studies.substructure(p, coupling, freq, dofs, dofs)   # receptance coupling of A and B
    exact = reducer.full_model(p, coupling).frf(freq, dofs, dofs)
    results.append((label, sub, exact))
panels = []
for dof in dofs:
    curves = [Curve.from_frf(exact, dof, dof, "full model (exact)" if k == 0 else "_nolegend_",
                             **TRUTH) for k, (_, _, exact) in enumerate(results)]
    curves += [Curve.from_frf(sub, dof, dof, label) for label, sub, _ in results]
    panels.append(curves)
f1, f_low = first["rigid_hz"].iloc[0], first["case 1_hz"].iloc[0]
frf_figure(panels, titles=["(a) radial direction of the second bearing, A.y2/A.y2",
                           "(b) torsional direction at the coupling, A.theta22/A.theta22"],
           insets=[(0.85 * f_low, 1.08 * f1)] * 2,
           suptitle="Effect of the coupling's torsional stiffness (Kramer joint)")

# %%
# Check: the substructured FRFs equal the full model to round-off for every configuration.
for label, sub, exact in results:
    err = compare.max_relative_error(sub, exact)
    print(f"{label:32s} max line error {err:.1e}")
    assert err < 1e-10

# %% [markdown]
# **What agrees and what does not.** The trends of section 4.3 are reproduced: a softer
# coupling lowers the coupled modes and leaves the subsystem modes (650, 970 Hz, ...) in
# place; the stiff case 3 approaches the rigid coupling. The first coupled mode follows the
# paper's ratios by construction; the second and third are predictions, and our coupled
# modes sit higher (324/715/905 Hz rigid against 257/625/872 Hz) because the model is not
# the paper's (Table 2 lost, mesh modes stiffer). The command `fbslab study
# coupling-stiffness --out DIR` writes this study's figure and tables.
