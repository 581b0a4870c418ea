"""Honest error bars for an identified joint: identifiability, profile likelihood, adequacy.

Three checks run after the forward (maximum-likelihood) fit of :mod:`fbslab.joint.forward`;
their results are typed (:class:`PairVerdict`, :class:`Adequacy`) and go to ``JOINT.json``.

Profile likelihood of each stiffness
------------------------------------
For each pair's ``u = log k`` the cost (2) of :mod:`~fbslab.joint.forward` is minimised over
every other parameter and the nuisance with ``u`` held at ``u_hat + delta`` (batched
constrained fits, :func:`~fbslab.joint.forward.profile_fits`). The likelihood-ratio statistic
``D(delta) = 2 (cost(delta) - cost_hat) / s^2`` is chi-square with one degree of freedom
(Wilks 1938; Venzon & Moolgavkar 1988, Appl. Stat. 37, profile-likelihood intervals; Pawitan
2001, *In All Likelihood*, sec. 3.4), ``s^2`` the residual variance (1 when the noise
variances are right). Four points per pair:

* ``delta = -2 sd, +2 sd`` (``sd`` the first-order standard error of ``log k``): a quadratic
  likelihood gives ``D = 4`` at both. The profile standard errors of each side,
  ``sd_pm = 2 sd / sqrt(D(pm 2 sd))``, replace the first-order ones; in k,
  ``k_std = max(k (e^(2 sd_+) - 1), k (1 - e^(-2 sd_-))) / 2`` (half the larger side of the
  two-standard-error interval, the conservative choice when it is asymmetric);
* ``k = 10^6 max(k_hat, k_ref)`` (a **rigid** joint) and ``k = 10^-6 min(k_hat, k_ref)`` (a
  **released** spring, only its damper left), ``k_ref`` the structure's stiffness at the pair
  (:func:`interface_stiffness`): if either limit has ``D < 3.84`` (chi-square 95 %, 1 dof), the data cannot
  tell this joint from a rigid one (a joint much stiffer than the structure around it: the
  coupled FRFs depend on ``1 / k``, which vanishes) or from no spring (a very soft joint
  barely changes the FRFs): ``identifiable = False`` with that reason, and the pair is named in
  a warning.

A joint whose two-standard-error interval spans more than ``MAX_REL_STD`` = 50 % of k is not
identifiable either (the data give an order of magnitude, not a value). A constrained fit that
ends *below* the optimum's cost (``D < -2``) means the optimum was a local one: the caller
refits from there.

Model adequacy
--------------
* **Chi-square**: with the right noise variances ``2 cost ~ chi2(2 dof)`` (each whitened
  complex residual has ``|r|^2 ~ Exp(1) = chi2_2 / 2``); its upper tail probability ``p`` is
  reported, and ``s^2 > 1 + ADEQUACY_EXCESS`` with ``p < ALPHA`` warns that the joint model
  (or the noise model) does not explain the data. Not applicable to noise-free data, and only
  indicative when the noise was estimated from the data.
* **Inertance (kc against kcm)**: Rao's score test (the likelihood-ratio test's asymptotic
  equivalent, Rao 1948, Proc. Camb. Phil. Soc. 44; it needs no second fit):
  ``T = 2 (g^T S^-1 g - g_kc^T S_kc^-1 g_kc) / s^2`` with ``g``, ``S`` the projected gradient
  and Gauss-Newton matrix of the kcm model at the kc optimum (``m = 0``; the second term, zero
  at an exact optimum, keeps a kc fit stopped short from passing for mass), chi-square with
  one degree of freedom per pair (per pair: ``g`` and ``S`` restricted to the kc parameters
  and that pair's ``m``). A pair with
  ``p < INERTANCE_ALPHA`` = 1e-4 (or ``p < 0.01`` when the joint test of all pairs has
  ``p < 1e-4``) has a significant inertance: with ``model="kc"`` it is marked not
  identifiable (its k is biased) with the advice to use ``kcm``; ``model="auto"`` refits with
  ``kcm`` instead.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import special

from .fit import ParamSpec
from .forward import ForwardResult, _blocks, _Problem, profile_fits
from .problem import JointData

__all__ = ["PairVerdict", "Adequacy", "profile_stiffness", "inertance_score_test",
           "chi_square", "CHI2_95", "ALPHA", "INERTANCE_ALPHA", "MAX_REL_STD",
           "LIMIT_FACTOR"]

#: 95 % point of chi-square with one degree of freedom.
CHI2_95 = 3.841458820694124
#: Significance level of the chi-square adequacy test.
ALPHA = 1e-3
#: Significance level of the inertance score test, per pair (1e-3 flagged 3 of 180 easy
#: pairs at 5 % noise, where the first-order chi-square law of the statistic is optimistic).
INERTANCE_ALPHA = 1e-4
#: Per-pair level of the inertance test when the joint test of all pairs is significant.
INERTANCE_ALPHA_JOINT = 1e-2
#: Relative excess of the residual variance above 1 that makes a significant chi-square a
#: warning (a 10 % error of the noise level is not a model defect).
ADEQUACY_EXCESS = 0.2
#: Largest relative standard error of k (profile) of an identifiable joint.
MAX_REL_STD = 0.5
#: Factor on k of the rigid and released limits of the profile.
LIMIT_FACTOR = 1e6
#: Share of the kc residual an inertance must explain to count on noise-free data.
NOISE_FREE_SHARE = 0.1
#: First-order sd of log k above which a pair's stiffness is profiled.
SCREEN_SD = 0.05
#: Outer iterations of the constrained fits (they start at the conditional optimum).
PROFILE_ITERS = 3


@dataclass(frozen=True)
class PairVerdict:
    """Identifiability of one DOF pair's stiffness.

    Attributes
    ----------
    a, b : str
        The pair.
    identifiable : bool
    reason : str or None
        Why not (None when identifiable).
    k_rel_std_first_order : float
        First-order relative standard error of k: ``1 / sqrt(Fisher information of log k)``.
    k_rel_std : float
        Relative standard error of k from the profile likelihood (the one reported).
    profile_ratio : float
        ``k_rel_std / k_rel_std_first_order`` (1 for a quadratic likelihood).
    k_interval : (float, float)
        Two-standard-error profile interval of k (N/m or N m/rad).
    deviance_rigid, deviance_released : float
        Likelihood-ratio statistics of the rigid (``k x 1e6``) and released (``k / 1e6``)
        joint against the fit (chi-square 1 dof; below 3.84 the data do not reject them).
    inertance_score, inertance_p : float or None
        Score statistic and p-value of an inertance of this pair (kc model only).
    """

    a: str
    b: str
    identifiable: bool
    reason: str | None
    k_rel_std_first_order: float
    k_rel_std: float
    profile_ratio: float
    k_interval: tuple[float, float]
    deviance_rigid: float
    deviance_released: float
    inertance_score: float | None = None
    inertance_p: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("a")
        d.pop("b")
        d["k_interval"] = list(self.k_interval)
        return d


@dataclass(frozen=True)
class Adequacy:
    """Model-adequacy tests of the whole fit.

    Attributes
    ----------
    residual_variance : float
        ``s^2`` per complex degree of freedom (1 when model and noise variances are right).
    dof : float
        Complex degrees of freedom.
    chi2_p : float or None
        Upper-tail probability of ``2 cost`` under chi-square(2 dof); None when the data are
        noise-free (no noise level to test against).
    noise_source : str
        "provenance", "given", "estimated" or "none" (noise-free).
    adequate : bool
        False when ``chi2_p < ALPHA`` and ``s^2 > 1 + ADEQUACY_EXCESS``.
    inertance_score, inertance_p : float or None
        Joint score test of an inertance on every pair (kc model only).
    model_requested, model_used : str
    note : str
    """

    residual_variance: float
    dof: float
    chi2_p: float | None
    noise_source: str
    adequate: bool
    inertance_score: float | None
    inertance_p: float | None
    model_requested: str
    model_used: str
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# ====================================================================== profile
def _k_entries(spec: ParamSpec) -> list[tuple[int, int]]:
    """(entry index, pair index) of the diagonal log-stiffnesses."""
    return [(e, i) for e, (q, i, j, kind) in enumerate(spec.entries)
            if q == "k" and i == j and kind == "log"]


def profile_stiffness(data: JointData, spec: ParamSpec, fr: ForwardResult, eiv: bool = True,
                      iters: int = PROFILE_ITERS) -> dict[str, Any]:
    """Profile-likelihood points of every pair's ``log k`` (module docstring).

    Only pairs whose first-order ``sd`` of ``log k`` exceeds ``SCREEN_SD`` (5 %) are
    profiled. For the others the likelihood is quadratic to ``O(sd)`` over ``pm 2 sd``
    (``D = 4``, measured 4.00 on 1 %-noise networks), and the limits are the linearised
    ``D = 1 / sd^2`` (the coupled FRFs are linear in the compliance ``1 / k`` near a rigid
    joint and in ``k`` near a released one, so ``D_rigid ~ (1 / k)^2 / Var(1 / k) = 1 /
    sd^2``): above ``1 / SCREEN_SD^2`` = 400, far beyond 3.84.

    Returns
    -------
    dict
        ``"D"``: (n_pairs, 4) statistics at ``-2 sd, +2 sd, rigid, released``; ``"sd"``
        (n_pairs,) first-order sd of ``log k``; ``"limits"``: (n_pairs,) bool, limits
        computed; ``"better"``: parameters ``u`` of a constrained fit that beat the optimum
        (or None).
    """
    ent = _k_entries(spec)
    u, cov = fr.u, fr.cov_u
    s2 = max(fr.residual_variance, 1e-300)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    # the limits are absolute: LIMIT_FACTOR beyond both the estimate and the interface
    # stiffness scale (an estimate of 1e-3 N/m x 1e6 is not a rigid joint)
    kref = interface_stiffness(data)
    up = {e: max(0.0, math.log(kref[i]) - u[e]) + math.log(LIMIT_FACTOR) for e, i in ent}
    down = {e: max(0.0, u[e] - math.log(kref[i])) + math.log(LIMIT_FACTOR) for e, i in ent}

    def run(points):
        starts, fixed = [], []
        for e, delta, cond in points:
            col = cov[:, e] / cov[e, e] if cov[e, e] > 0 else np.eye(u.size)[e]
            st = u + np.clip(col * delta, -3.0, 3.0) if cond else u.copy()
            st[e] = u[e] + delta
            starts.append(st)
            fx = np.zeros(u.size, bool)
            fx[e] = True
            fixed.append(fx)
        cost, ub, _ = profile_fits(data, spec, u, fr.Y_fit, np.array(starts), np.array(fixed),
                                   eiv=eiv, iters=iters)
        return 2.0 * (cost - fr.info["cost"]) / s2, ub

    D = np.zeros((len(ent), 4))
    sde = np.array([sd[e] for e, _ in ent])
    D[:, :2] = 4.0
    with np.errstate(divide="ignore"):
        D[:, 2] = D[:, 3] = 1.0 / sde**2
    rows = np.flatnonzero(~(sde <= SCREEN_SD))
    ucand, dcand = [u[None]], [np.zeros(1)]
    if rows.size:
        pts = [(ent[r][0], t * sde[r], True) for r in rows for t in (-2, 2)]
        pts += [(ent[r][0], d, False) for r in rows
                for d in (up[ent[r][0]], -down[ent[r][0]])]
        dl, ul = run(pts)
        D[rows, :2] = dl[:2 * rows.size].reshape(rows.size, 2)
        D[rows, 2:] = dl[2 * rows.size:].reshape(rows.size, 2)
        ucand.append(ul)
        dcand.append(dl)
    lim = np.zeros(len(ent), bool)
    lim[rows] = True
    dall, uall = np.concatenate(dcand), np.concatenate(ucand)
    k = int(np.argmin(dall))
    return {"D": D, "sd": np.array([sd[e] for e, _ in ent]), "pairs": [i for _, i in ent],
            "limits": lim, "better": uall[k] if dall[k] < -2.0 else None}


def interface_stiffness(data: JointData) -> np.ndarray:
    """Stiffness scale of the structure at each pair, ``median_f 1 / |(Y_aa + Y_bb)_ii|``
    (N/m or N m/rad): a joint this stiff is as stiff as the subsystems around it."""
    Ya = data.side_block(data.a).data
    Yb = data.side_block(data.b).data
    n = data.n
    with np.errstate(divide="ignore", invalid="ignore"):
        kref = np.nanmedian(1.0 / np.abs((Ya + Yb)[:, np.arange(n), np.arange(n)]), axis=0)
    return np.where(np.isfinite(kref) & (kref > 0), kref, 1.0)


# ====================================================================== inertance
def inertance_score_test(data: JointData, spec: ParamSpec, fr: ForwardResult, eiv: bool = True
                         ) -> tuple[float, float, np.ndarray, np.ndarray] | None:
    """Score test of an inertance ``m`` per pair at the kc optimum (module docstring).

    Returns
    -------
    (T, p, T_pair, p_pair) or None
        Joint statistic and p-value (n dof), and per pair (1 dof each); None for a model
        other than kc.
    """
    if spec.model != "kc":
        return None
    n = spec.n
    spm = ParamSpec(n, "kcm", spec.full)
    P0 = spec.size
    u_m = np.concatenate([fr.u, np.zeros(spm.size - P0)])
    wmid = float(np.median(data.omega))
    kv = fr.values["k"]
    for e, (q, i, j, _) in enumerate(spm.entries):
        if q == "m":
            kk = float(np.sqrt(abs(kv[i, i] * kv[j, j]))) if spec.full else float(kv[i])
            spm.scale[e] = max(kk, 1e-300) / wmid**2
    C, Sb, owners = _blocks(data)
    prob = _Problem(data.omega, C.data[None], C.var[None], Sb.data[None], Sb.var[None], owners,
                    spm, eiv)
    x = fr.Y_fit[:, prob.R, prob.C] if eiv else prob.x0()
    S, g, _, _ = prob.schur(x, u_m[None])
    S, g = S[0], g[0]
    s2 = max(fr.residual_variance, 1e-300)

    def decrease(idx):
        """Gauss-Newton cost decrease ``g^T S^-1 g`` over the parameters ``idx`` (a
        pseudo-inverse: a parameter without curvature, e.g. the damper of a near-rigid
        joint, contributes nothing)."""
        Ss = S[np.ix_(idx, idx)]
        gs = g[idx]
        return float(gs @ np.linalg.lstsq(Ss, gs, rcond=1e-12)[0])

    # The statistic is the *extra* decrease that the inertances bring over a further kc step
    # (zero at an exact kc optimum), so that a kc fit stopped short does not look like mass.
    base = decrease(np.arange(P0))
    T = max(2 * (decrease(np.arange(spm.size)) - base) / s2, 0.0)
    mdiag = [e for e, (q, i, j, _) in enumerate(spm.entries) if q == "m" and i == j]
    Tp = np.array([max(2 * (decrease(np.concatenate([np.arange(P0), [e]])) - base) / s2, 0.0)
                   for e in mdiag])
    return (T, float(special.chdtrc(spm.size - P0, T)), Tp, special.chdtrc(1, Tp))


# ====================================================================== chi-square
def noise_source(noise: dict[str, Any]) -> str:
    """One word for how the noise variances were obtained (``JointData.noise``)."""
    kinds = set()
    for info in noise.values():
        src = info.get("source")
        if src == "provenance" and info.get("model") is None:
            kinds.add("none")
        else:
            kinds.add(str(src))
    if "none" in kinds:
        return "none"
    if "estimated" in kinds:
        return "estimated"
    return "given" if kinds == {"given"} else "provenance"


def chi_square(fr: ForwardResult, source: str) -> tuple[float | None, bool]:
    """Upper-tail p-value of ``2 cost`` against chi-square(2 dof), and the adequacy flag."""
    if source == "none":
        return None, True
    dof = float(fr.info["dof"])
    p = float(special.chdtrc(2 * dof, 2 * fr.info["cost"]))
    return p, not (p < ALPHA and fr.residual_variance > 1 + ADEQUACY_EXCESS)


# ====================================================================== verdicts
def verdicts(data: JointData, spec: ParamSpec, fr: ForwardResult, prof: dict[str, Any],
             score: tuple | None, model_requested: str, noise_free: bool = False
             ) -> list[PairVerdict]:
    """Per-pair verdicts from the profile and the score test.

    ``noise_free``: the residual is round-off, not Gaussian noise, so an inertance must
    also explain a share ``NOISE_FREE_SHARE`` of the kc residual to count (a real inertance
    explains nearly all of it)."""
    out = []
    kv = fr.values["k"]
    D, sd = prof["D"], prof["sd"]
    for r, i in enumerate(prof["pairs"]):
        a, b = data.pairs[i]
        k = float(kv[i, i] if spec.full else kv[i])
        dm, dp, drig, drel = (float(x) for x in D[r])
        sdm = 2 * sd[r] / math.sqrt(dm) if dm > 1e-12 else math.inf
        sdp = 2 * sd[r] / math.sqrt(dp) if dp > 1e-12 else math.inf
        with np.errstate(over="ignore"):
            hi = k * math.exp(min(2 * sdp, 700.0))
        lo = k * math.exp(-2 * sdm) if math.isfinite(sdm) else 0.0
        rel = max(hi - k, k - lo) / (2 * k) if k > 0 else math.inf
        rel_fo = float(sd[r]) * (1 + float(sd[r]))  # (e^(2 sd) - 1) / 2 to first order
        reason = None
        if drig < CHI2_95 and drel < CHI2_95:
            reason = ("the data do not determine k at all: they reject neither a rigid joint "
                      f"(likelihood ratio {drig:.2g}) nor a released spring ({drel:.2g}), "
                      f"both below {CHI2_95:.2f}")
        elif drig < CHI2_95:
            reason = (f"the data do not reject a rigid joint (likelihood ratio {drig:.2g} < "
                      f"{CHI2_95:.2f}, k x {LIMIT_FACTOR:.0e} beyond the structure's stiffness): "
                      "the joint is much stiffer "
                      "than the structure around it, the coupled FRFs hardly depend on k; "
                      f"k > {lo:.3g} only")
        elif drel < CHI2_95:
            reason = (f"the data do not reject a released spring (likelihood ratio {drel:.2g} "
                      f"< {CHI2_95:.2f}, k / {LIMIT_FACTOR:.0e} below the structure's stiffness)"
                      ": the joint is so soft that "
                      f"it barely changes the FRFs; k < {hi:.3g} only")
        elif not rel <= MAX_REL_STD:
            reason = (f"k is determined to {100 * rel:.0f} % only (profile-likelihood "
                      f"standard error above {100 * MAX_REL_STD:.0f} %): too little signal "
                      "about this joint in the data")
        sc, sp = None, None
        if score is not None:
            sc, sp = float(score[2][r]), float(score[3][r])
            share = 0.5 * sc * fr.residual_variance / max(fr.info["cost"], 1e-300)
            # significant alone, or (when the joint test of all pairs is significant, i.e.
            # some inertance is) at the looser INERTANCE_ALPHA_JOINT: inertances on several
            # pairs share the evidence, each pair's own statistic is weaker
            sig = sp < INERTANCE_ALPHA or (score[1] < INERTANCE_ALPHA
                                           and sp < INERTANCE_ALPHA_JOINT)
            if (reason is None and sig and model_requested == "kc"
                    and (not noise_free or share > NOISE_FREE_SHARE)):
                reason = (f"the kc model does not fit this joint: an inertance is significant "
                          f"(score test {sc:.3g}, p = {sp:.2g}); k fitted without it is "
                          "biased: identify with model 'kcm' (or 'auto')")
        out.append(PairVerdict(a, b, reason is None, reason, rel_fo, rel,
                               rel / rel_fo if rel_fo > 0 else math.inf, (lo, hi), drig, drel,
                               sc, sp))
    return out
