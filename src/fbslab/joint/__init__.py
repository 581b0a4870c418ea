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
"""

from .diagnostics import Adequacy, PairVerdict
from .estimate import ALL_METHODS, JointEstimate, identify_joint, information_band
from .fit import MODELS, DirectFit, ParamSpec, fit_direct
from .forward import ForwardResult, couple_interface, forward_fit
from .methods import METHODS, DirectEstimate, direct
from .problem import JointData, noise_variance, prepare

__all__ = [
    "identify_joint",
    "JointEstimate",
    "ALL_METHODS",
    "METHODS",
    "MODELS",
    "direct",
    "DirectEstimate",
    "fit_direct",
    "DirectFit",
    "forward_fit",
    "ForwardResult",
    "couple_interface",
    "ParamSpec",
    "prepare",
    "JointData",
    "noise_variance",
    "information_band",
    "PairVerdict",
    "Adequacy",
]
