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

Geometric uncertainty
---------------------
FRFs reduced by a virtual point whose geometry is known to stated stds carry a systematic
error that the noise variances do not describe. :func:`geometric_verdicts` re-judges the
verdicts with the draws of :func:`fbslab.vpt.budget.geometric_spread` (the same raw data
re-reduced with drawn geometries): the inertance test against the total variance (noise and
the draws' spread, Student's t with Welch-Satterthwaite dof) with a materiality margin on the k
shift, the precision verdict with the total k std (``fbslab run`` does this, stage 5b).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy import special, stats

from ._records import Record
from .fit import ParamSpec
from .forward import ForwardResult, _blocks, _Problem, profile_fits
from .problem import JointData

__all__ = ["PairVerdict", "Adequacy", "Profile", "profile_stiffness", "inertance_score_test",
           "chi_square", "geometric_verdicts", "MATERIAL_K_SHIFT", "CHI2_95", "ALPHA",
           "INERTANCE_ALPHA", "MAX_REL_STD", "LIMIT_FACTOR"]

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
#: Geometric verdicts: a significant inertance makes k "not identifiable" only when the k
#: shift it explains exceeds this many total standard errors of k (within its own error bar,
#: the shift is not a reason to discard k; a bias of b standard errors would lower the 2-std
#: coverage from 95.4 % to Phi(2 - b) - Phi(-2 - b): 84 % at b = 1).
MATERIAL_K_SHIFT = 1.0
#: Outer iterations of the constrained fits (they start at the conditional optimum).
PROFILE_ITERS = 3


@dataclass
class Profile(Record):
    """Profile-likelihood points of every pair's ``log k`` (:func:`profile_stiffness`).

    Attributes
    ----------
    D : ndarray, shape (n_pairs, 4)
        Likelihood-ratio statistics at ``-2 sd, +2 sd``, rigid and released.
    sd : ndarray, shape (n_pairs,)
        First-order standard deviation of ``log k``.
    pairs : list of int
        Pair index of each row.
    limits : ndarray, shape (n_pairs,) bool
        Whether the rigid and released limits were computed (else linearised).
    better : ndarray or None
        Parameters ``u`` of a constrained fit that beat the optimum (a local optimum), if any.
    """

    D: np.ndarray
    sd: np.ndarray
    pairs: list[int]
    limits: np.ndarray
    better: np.ndarray | None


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
    #: One-step inertance estimate (kg or kg m^2) and its noise standard deviation
    #: (:func:`inertance_score_test` with ``steps``): ``inertance_score = (est / std)^2``.
    inertance_estimate: float | None = None
    inertance_std: float | None = None
    #: The change of k (N/m or N m/rad) that the one-step inertance brings: the bias of the
    #: kc fit's k that the inertance, if real, explains.
    inertance_k_shift: float | None = None
    #: Which kind of reason: "undetermined", "rigid", "released", "imprecise", "inertance".
    reason_kind: str | None = None
    #: What the verdict was judged against: "noise" (the noise variances only) or
    #: "noise+geometry" (:func:`geometric_verdicts`).
    judged_against: str = "noise"
    #: The geometric judgement's figures (:func:`geometric_verdicts`), else None.
    geometry: dict[str, Any] | None = None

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
                      iters: int = PROFILE_ITERS) -> Profile:
    """Profile-likelihood points of every pair's ``log k`` (module docstring).

    Only pairs whose first-order ``sd`` of ``log k`` exceeds ``SCREEN_SD`` (5 %) are
    profiled. For the others the likelihood is quadratic to ``O(sd)`` over ``pm 2 sd``
    (``D = 4``, measured 4.00 on 1 %-noise networks), and the limits are the linearised
    ``D = 1 / sd^2`` (the coupled FRFs are linear in the compliance ``1 / k`` near a rigid
    joint and in ``k`` near a released one, so ``D_rigid ~ (1 / k)^2 / Var(1 / k) = 1 /
    sd^2``): above ``1 / SCREEN_SD^2`` = 400, far beyond 3.84.

    Returns
    -------
    Profile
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
        return 2.0 * (cost - fr.info.cost) / s2, ub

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
    return Profile(D=D, sd=np.array([sd[e] for e, _ in ent]), pairs=[i for _, i in ent],
                   limits=lim, better=uall[k] if dall[k] < -2.0 else None)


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
def inertance_score_test(data: JointData, spec: ParamSpec, fr: ForwardResult, eiv: bool = True,
                         steps: bool = False) -> tuple | None:
    """Score test of an inertance ``m`` per pair at the kc optimum (module docstring).

    Parameters
    ----------
    steps : also return the one-step (Gauss-Newton) inertance estimates and their noise
        standard deviations: with ``d = -S^-1 g`` over the kc parameters and ``m``, the
        statistic is the Wald form ``T = d_m^2 / Var(d_m)``, ``Var(d_m) = s^2 [S^-1]_mm / 2``
        (partitioned inverse: ``g^T S^-1 g - g_kc^T S_kc^-1 g_kc = d_m^2 / [S^-1]_mm``).
        The geometric judgement (:func:`geometric_verdicts`) needs their sign and scale.

    Returns
    -------
    (T, p, T_pair, p_pair) or None
        Joint statistic and p-value (n dof), and per pair (1 dof each); None for a model
        other than kc. With ``steps``: ``(T, p, T_pair, p_pair, m_pair, m_pair_std, m_all,
        m_all_cov, k_shift)``, kg or kg m^2: per pair (each with the kc parameters), and all
        pairs' inertances together (n,) with their noise covariance (n, n); ``k_shift`` (n,)
        the change of each pair's k that its one-step inertance brings (N/m or N m/rad).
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
    out = (T, float(special.chdtrc(spm.size - P0, T)), Tp, special.chdtrc(1, Tp))
    if not steps:
        return out

    kent = {i: e for e, (q, i, j, kind) in enumerate(spec.entries)
            if q == "k" and i == j and kind == "log"}
    ksh = np.zeros(len(mdiag))

    def step(idx, sel, r=None):
        """One Gauss-Newton step ``-S^+ g`` over ``idx``: the entries ``sel`` (positions in
        ``idx``) in physical units and their noise covariance ``s^2 [S^+]`` there; with the
        pair ``r``, its k's change ``k (e^(d_log k) - 1)`` in ``ksh[r]``."""
        Si = np.linalg.pinv(S[np.ix_(idx, idx)], rcond=1e-12)
        d = -Si @ g[idx]
        if r is not None and r in kent:
            ksh[r] = float(np.diag(kv)[r] if spec.full else kv[r]) * math.expm1(d[kent[r]])
        sc = spm.scale[np.asarray(idx)[sel]]
        # Cov(u) = s^2 S^-1 / 2: S = Re(J^H J) of whitened complex residuals whose real and
        # imaginary parts have variance 1/2 each (as ForwardResult.cov_u)
        return sc * d[sel], 0.5 * s2 * np.outer(sc, sc) * Si[np.ix_(sel, sel)]

    mp, mps = np.zeros(len(mdiag)), np.zeros(len(mdiag))
    for r, e in enumerate(mdiag):
        d, v = step(np.concatenate([np.arange(P0), [e]]), [P0], r)
        mp[r], mps[r] = d[0], math.sqrt(max(v[0, 0], 0.0))
    idx_all = np.concatenate([np.arange(P0), mdiag])
    ma, mcov = step(idx_all, list(range(P0, P0 + len(mdiag))))
    return out + (mp, mps, ma, mcov, ksh)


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
    dof = float(fr.info.dof)
    p = float(special.chdtrc(2 * dof, 2 * fr.info.cost))
    return p, not (p < ALPHA and fr.residual_variance > 1 + ADEQUACY_EXCESS)


# ====================================================================== verdicts
def verdicts(data: JointData, spec: ParamSpec, fr: ForwardResult, prof: Profile,
             score: tuple | None, model_requested: str, noise_free: bool = False
             ) -> list[PairVerdict]:
    """Per-pair verdicts from the profile and the score test.

    ``noise_free``: the residual is round-off, not Gaussian noise, so an inertance must
    also explain a share ``NOISE_FREE_SHARE`` of the kc residual to count (a real inertance
    explains nearly all of it)."""
    out = []
    kv = fr.values["k"]
    D, sd = prof.D, prof.sd
    for r, i in enumerate(prof.pairs):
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
        reason, kind = None, None
        if drig < CHI2_95 and drel < CHI2_95:
            kind = "undetermined"
            reason = ("the data do not determine k at all: they reject neither a rigid joint "
                      f"(likelihood ratio {drig:.2g}) nor a released spring ({drel:.2g}), "
                      f"both below {CHI2_95:.2f}")
        elif drig < CHI2_95:
            kind = "rigid"
            reason = (f"the data do not reject a rigid joint (likelihood ratio {drig:.2g} < "
                      f"{CHI2_95:.2f}, k x {LIMIT_FACTOR:.0e} beyond the structure's stiffness): "
                      "the joint is much stiffer "
                      "than the structure around it, the coupled FRFs hardly depend on k; "
                      f"k > {lo:.3g} only")
        elif drel < CHI2_95:
            kind = "released"
            reason = (f"the data do not reject a released spring (likelihood ratio {drel:.2g} "
                      f"< {CHI2_95:.2f}, k / {LIMIT_FACTOR:.0e} below the structure's stiffness)"
                      ": the joint is so soft that "
                      f"it barely changes the FRFs; k < {hi:.3g} only")
        elif not rel <= MAX_REL_STD:
            kind = "imprecise"
            reason = _imprecise_reason(rel, "profile-likelihood")
        sc, sp, me, ms, mk = None, None, None, None, None
        if score is not None:
            sc, sp = float(score[2][r]), float(score[3][r])
            if len(score) > 4:
                me, ms, mk = float(score[4][r]), float(score[5][r]), float(score[8][r])
            share = 0.5 * sc * fr.residual_variance / max(fr.info.cost, 1e-300)
            # significant alone, or (when the joint test of all pairs is significant, i.e.
            # some inertance is) at the looser INERTANCE_ALPHA_JOINT: inertances on several
            # pairs share the evidence, each pair's own statistic is weaker
            sig = sp < INERTANCE_ALPHA or (score[1] < INERTANCE_ALPHA
                                           and sp < INERTANCE_ALPHA_JOINT)
            if (reason is None and sig and model_requested == "kc"
                    and (not noise_free or share > NOISE_FREE_SHARE)):
                kind = "inertance"
                reason = _inertance_reason(f"score test {sc:.3g}, p = {sp:.2g}")
        out.append(PairVerdict(a, b, reason is None, reason, rel_fo, rel,
                               rel / rel_fo if rel_fo > 0 else math.inf, (lo, hi), drig, drel,
                               sc, sp, me, ms, mk, kind))
    return out


def _imprecise_reason(rel: float, what: str) -> str:
    return (f"k is determined to {100 * rel:.0f} % only ({what} "
            f"standard error above {100 * MAX_REL_STD:.0f} %): too little signal "
            "about this joint in the data")


def _inertance_reason(test: str) -> str:
    return (f"the kc model does not fit this joint: an inertance is significant "
            f"({test}); k fitted without it is biased: identify with model 'kcm' (or 'auto')")


# ====================================================================== geometry
def _t_p(z: np.ndarray | float, nu: np.ndarray | float) -> np.ndarray:
    """Two-sided p-value of ``z`` under Student's t with ``nu`` degrees of freedom (normal for
    ``nu = inf``)."""
    z, nu = np.abs(np.asarray(z, float)), np.asarray(nu, float)
    return np.where(np.isfinite(nu), 2 * stats.t.sf(z, np.where(np.isfinite(nu), nu, 1.0)),
                    2 * stats.norm.sf(z))


def geometric_verdicts(verdicts: list[PairVerdict], adequacy: Adequacy | None,
                       k: np.ndarray, k_std_total: np.ndarray, m_draws: np.ndarray,
                       m_all_draws: np.ndarray | None = None,
                       model_requested: str = "kc") -> tuple[list[PairVerdict], Adequacy | None]:
    """Re-judge the verdicts of a fit against noise **and** a stated geometric uncertainty.

    When the FRFs come from a virtual point reduction with a geometry known to stated
    standard deviations, the reduced FRFs carry a systematic error that the noise variances
    do not describe: the reduction's leak of one DOF into another looks like a joint
    inertance to the score test (a VPT run's joint at the default bench has a one-step
    inertance 2-3 times its noise standard deviation). ``draws`` re-reductions of the same raw
    data with geometries drawn with the stated stds (:func:`fbslab.vpt.budget.geometric_spread`)
    give, to first order, the distribution of that error: each draw's estimate is the
    nominal's plus ``J delta_j`` with ``delta_j`` distributed as the true geometry's
    deviation from the nominal one (GUM Supplement 1, JCGM 101:2008, 5.9: the sample of the
    propagated distribution). The test of an inertance then becomes a Wald test with the
    total variance (GUM, JCGM 100:2008, 5.1.2, uncorrelated sources):

    ``z = m_hat / sqrt(V_noise + V_geometry)``

    ``m_hat`` the one-step inertance estimate of the score test (:func:`inertance_score_test`
    with ``steps``; ``(m_hat^2 / V_noise)`` is the score statistic), ``V_geometry`` the sample
    variance of the draws' ``m_hat`` (ddof 1, ``n_d - 1`` degrees of freedom). ``z`` is
    referred to Student's t with the Welch-Satterthwaite effective degrees of freedom
    ``nu = (V_n + V_g)^2 / (V_g^2 / (n_d - 1))`` (GUM G.4.1, eq. G.2b; the noise variance
    counts as exactly known): ten draws give a heavier tail than the normal, so a flagged
    inertance needs a larger ``z``. The joint test of all pairs uses
    ``T = m^T (C_n + C_g)^+ m`` with ``T / n`` against F(n, nu_min) (the smallest of the
    pairs' ``nu``; the Hotelling-type reference of a covariance estimated from ``n_d`` draws).
    The decision rule and levels are those of the noise-only test (``INERTANCE_ALPHA``, and
    ``INERTANCE_ALPHA_JOINT`` when the joint test is significant), with one addition: a
    significant inertance is a reason only when the k shift it explains (``k_shift``, the
    one-step change of k with the inertance, :func:`inertance_score_test`) exceeds
    ``MATERIAL_K_SHIFT`` = 1 total standard error of k. The verdict is about k ("k fitted
    without it is biased"): a shift within k's own error bar is not a reason to discard k
    (practical rather than statistical significance, an equivalence margin of one standard
    error; Wellek 2010, *Testing Statistical Hypotheses of Equivalence*, ch. 1); the test's
    figures stay in ``geometry`` (``inertance_significant``, ``k_shift_in_std``). Measured
    (``benchmarks/vpt_budget.py --coverage 20``): the virtual point's sensor mounts (40 kHz)
    put a real inertance-like ``omega^2`` term into the reduced FRFs (z +4.2 on average
    against the total std; against the noise alone z = +7 and +11 in seed sets 11-13 and 21-23,
    +1.0 and +2.1 with rigid mounts), significant at 1e-4 in 3 of 20 seed sets, whose one-step
    k shift is 0.80-0.94 total stds while k itself is off by 0.3-0.6 std; a real joint
    inertance of 3e-6 kg m^2 gives z 9-15 and a k shift of 1.2-2.1 total stds (5 of 5 seed
    sets flagged), 1e-5 kg m^2 z 33-38 and 4.7-5.3 stds (k off by 4-5 stds).

    The precision verdict (``MAX_REL_STD``) is re-judged with the total standard error of k.
    The rigid/released limits are not changed (the geometry only adds uncertainty: data that
    cannot tell a rigid joint apart still cannot). The chi-square adequacy test is kept as
    it is: with the noise the reconstructed FRFs carry (:mod:`fbslab.vpt.transform`,
    ``noise_propagated``) the residual variance is 1.0 on a bench without geometric or
    mount errors and 1.1-1.2 on the default bench (the geometric and mount leak); the
    issue's bench (0.5 mm, 1 deg) gives ``s^2`` ~ 7 and is flagged. (With the channel noise
    model applied to the reconstructed FRFs, as before, it was 0.13-0.20 and hid the leak.)

    Parameters
    ----------
    verdicts : the noise-only verdicts (:func:`verdicts`, with the inertance steps)
    adequacy : the noise-only adequacy, or None
    k, k_std_total : (n_pairs,) the estimates and their total standard errors (noise and
        geometry), N/m or N m/rad
    m_draws : (n_draws, n_pairs) the draws' per-pair one-step inertances (NaN: none)
    m_all_draws : (n_draws, n_pairs) the draws' all-pairs inertances, or None
    model_requested : the model asked for (the inertance verdict applies to "kc" only)

    Returns
    -------
    (list of PairVerdict, Adequacy or None)
        ``judged_against = "noise+geometry"``; each verdict's ``geometry`` holds the total
        test (``inertance_std_geometry``, ``inertance_z``, ``inertance_p``, ``dof``,
        ``draws``) and the noise-only verdict it replaces; the adequacy's ``extra`` gains
        ``inertance_p_geometry``.
    """
    from dataclasses import replace

    m_draws = np.atleast_2d(np.asarray(m_draws, float))
    n = len(verdicts)
    ok = np.all(np.isfinite(m_draws), axis=1)
    nd = int(ok.sum())
    have = nd >= 2 and all(v.inertance_estimate is not None for v in verdicts)
    z = np.full(n, np.nan)
    p = np.full(n, np.nan)
    nu = np.full(n, np.inf)
    vg = np.full(n, np.nan)
    if have:
        mh = np.array([v.inertance_estimate for v in verdicts], float)
        vn = np.array([v.inertance_std for v in verdicts], float) ** 2
        vg = np.var(m_draws[ok], axis=0, ddof=1)
        vt = vn + vg
        with np.errstate(divide="ignore", invalid="ignore"):
            nu = np.where(vg > 0, vt**2 / (vg**2 / (nd - 1)), np.inf)
            z = mh / np.sqrt(vt)
        p = _t_p(z, nu)
    p_joint = math.nan
    if have and adequacy is not None and "inertance_estimate" in adequacy.extra:
        ma = np.asarray(adequacy.extra["inertance_estimate"], float)
        cn = np.atleast_2d(np.asarray(adequacy.extra["inertance_cov"], float))
        if n == 1:
            p_joint = float(p[0])
        elif m_all_draws is not None:
            mad = np.atleast_2d(np.asarray(m_all_draws, float))
            mad = mad[np.all(np.isfinite(mad), axis=1)]
            if mad.shape[0] >= 2:
                cg = np.atleast_2d(np.cov(mad.T, ddof=1))
                T = float(ma @ np.linalg.pinv(cn + cg, rcond=1e-12) @ ma)
                p_joint = float(stats.f.sf(T / n, n, min(float(np.min(nu)), 1e6)))
    out = []
    for r, v in enumerate(verdicts):
        rel = float(k_std_total[r] / k[r]) if k[r] > 0 else math.inf
        rel = max(rel, v.k_rel_std) if v.reason_kind == "imprecise" else rel
        reason, kind = v.reason, v.reason_kind
        sig, shift = False, math.nan
        if kind in (None, "imprecise", "inertance"):
            reason, kind = None, None
            sig = bool(p[r] < INERTANCE_ALPHA or (p_joint < INERTANCE_ALPHA
                                                   and p[r] < INERTANCE_ALPHA_JOINT))
            shift = (abs(v.inertance_k_shift) / k_std_total[r]
                      if v.inertance_k_shift is not None and k_std_total[r] > 0 else math.inf)
            material = bool(shift > MATERIAL_K_SHIFT)
            if not rel <= MAX_REL_STD:
                kind, reason = "imprecise", _imprecise_reason(rel, "total (noise and geometry)")
            elif have and sig and material and model_requested == "kc":
                kind = "inertance"
                reason = _inertance_reason(
                    f"against noise and the stated geometric uncertainty: z = {z[r]:.3g}, "
                    f"t with {nu[r]:.3g} dof, p = {p[r]:.2g}; it shifts k by {shift:.2g} "
                    "total standard errors")
            elif not have and v.reason_kind == "inertance":
                kind, reason = v.reason_kind, v.reason  # no draws to judge by: keep
        geo = {"draws": nd, "inertance_std_geometry": float(math.sqrt(vg[r]))
               if np.isfinite(vg[r]) else None,
               "inertance_z": float(z[r]) if np.isfinite(z[r]) else None,
               "inertance_p": float(p[r]) if np.isfinite(p[r]) else None,
               "dof": float(nu[r]) if np.isfinite(nu[r]) else None,
               "k_rel_std_total": rel,
               "inertance_significant": bool(have and sig),
               "k_shift_in_std": float(shift) if math.isfinite(shift) else None,
               "noise_only": {"identifiable": v.identifiable, "reason": v.reason}}
        out.append(replace(v, identifiable=reason is None, reason=reason, reason_kind=kind,
                           judged_against="noise+geometry", geometry=geo))
    ad = adequacy
    if adequacy is not None:
        ad = replace(adequacy, extra={**adequacy.extra, "inertance_p_geometry":
                                      None if not math.isfinite(p_joint) else p_joint})
    return out, ad
