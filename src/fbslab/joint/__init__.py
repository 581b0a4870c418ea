"""Joint identification from FRF data: the coupling's stiffness and damping with error bars.

>>> from fbslab.joint import identify_joint
>>> est = identify_joint(coupled, [A, B], [("A.theta22", "B.theta31")])   # doctest: +SKIP
>>> est.k, est.k_std, est.c, est.c_std                                    # doctest: +SKIP
>>> est.to_dict()                                                          # JOINT.json

Modules, one job each:

* :mod:`.problem` -- validation, receptance blocks on the lines used, noise variances, band;
* :mod:`.methods` -- direct line-by-line estimators of ``Z_J(omega)`` (in-situ, transfer,
  decoupling, extended) with first-order noise propagation and conditioning;
* :mod:`.fit` -- joint models (kc, kcm, hysteretic) and the robust weighted fit of ``Z_J``;
* :mod:`.forward` -- maximum-likelihood model updating with errors in all FRFs (profile and
  parametric-bootstrap standard errors);
* :mod:`.diagnostics` -- per-pair identifiability (profile likelihood, rigid and released
  limits), model adequacy (chi-square, score test of an inertance): typed verdicts;
* :mod:`.estimate` -- :func:`identify_joint` and :class:`JointEstimate`.

The interface solves (the coupled interface receptance, condition numbers, batched inverses
with the singular-line policy) are the kernels of :mod:`fbslab.coupling`. The diagnostics of
the fits are dataclasses with ``to_dict()`` (:class:`JointInfo`, :class:`ForwardInfo`,
:class:`Bootstrap`, :class:`DirectFitInfo`, ``diagnostics.Profile``); reading them by key, as
the dicts they replace, still works for one release with a :class:`DeprecationWarning`.
"""

from .diagnostics import Adequacy, PairVerdict, geometric_verdicts
from .estimate import ALL_METHODS, JointEstimate, JointInfo, identify_joint, information_band
from .fit import MODELS, DirectFit, DirectFitInfo, ParamSpec, fit_direct
from .forward import Bootstrap, ForwardInfo, ForwardResult, StartScan, couple_interface, forward_fit
from .methods import METHODS, DirectEstimate, direct
from .problem import JointData, noise_variance, prepare

__all__ = [
    "geometric_verdicts",
    "identify_joint",
    "JointEstimate",
    "JointInfo",
    "ALL_METHODS",
    "METHODS",
    "MODELS",
    "direct",
    "DirectEstimate",
    "fit_direct",
    "DirectFit",
    "DirectFitInfo",
    "forward_fit",
    "ForwardResult",
    "ForwardInfo",
    "StartScan",
    "Bootstrap",
    "couple_interface",
    "ParamSpec",
    "prepare",
    "JointData",
    "noise_variance",
    "information_band",
    "PairVerdict",
    "Adequacy",
]
