"""Modal fitting: poly-reference LSCF (own) or sdypy-EMA's LSCF poles, automatic stabilisation
picking, pole refinement, LSFD residues with residual terms, scaled shapes and FRF regeneration.

>>> from fbslab.modal import fit
>>> mm = fit(frf, band=(100, 2500))          # doctest: +SKIP
>>> mm.frequencies_hz, mm.damping_ratios      # doctest: +SKIP
>>> mm.regenerate(frf.freq).data              # doctest: +SKIP

Modules, one job each:

* :mod:`.plscf` -- poly-reference LSCF (PolyMAX family): matrix denominator over all inputs,
  participation vectors; the pole estimator with two references or more;
* :mod:`.poles` -- LSCF poles over model orders (sdypy-EMA ``get_poles``), grid checks; the
  estimator with one reference, and the cross-check (``fit(..., estimator="lscf")``);
* :mod:`.evidence` -- each mode's evidence in the data in units of the noise (likelihood-ratio
  test), the robust noise estimate;
* :mod:`.picker` -- automatic stabilisation analysis, clustering, persistence and
  significance tests, rejected candidates;
* :mod:`.lsfd` -- residues/residuals for given poles (own basis, sdypy-EMA ``get_constants``),
  residual pseudo-poles, the significance of a mode, output-error pole refinement;
* :mod:`.model` -- :class:`ModalModel`: shapes scaled from driving points, regeneration;
* :mod:`.fit` -- :func:`fit`, the whole pipeline.

sdypy-EMA pitfalls handled here (each has a test in ``tests/test_modal.py``): the model is
single-reference (references stacked as outputs); ``select_poles`` is a GUI and
``select_closest_poles`` takes the pole of the wrong order and picks far-away poles silently
(own automatic picker); ``Model.__init__`` drops the line at ``upper`` and ``get_constants`` the
line at ``f_upper`` (sacrificial lines); ``get_poles`` assumes lines ``k * df`` (refused
otherwise) and loses the modes on a band far from 0 Hz (zoom); ``phi`` is scaled to unit modal
A, not mass-normalised (``real_shapes``); a 0 Hz rigid-body mode is no pole (lower residual,
band above 0 Hz); LSCF damping is biased low under noise (output-error refinement).

Coupled-assembly FRFs (many modes, close modes, near pole-zero cancellations): the LSCF order
scales with the CMIF peak count, a cluster's persistence is counted from its first stable
order, the "ghost" poles of a coupled prediction are residual poles (significance test), and
the residual terms include poles just outside the band (LSCF margin, pseudo-poles), so that
a sub-band fit is as accurate as the full band.
"""

from .fit import (
    DEFAULT_MAX_ORDER,
    DEFAULT_UPPER_ORDER,
    FitInfo,
    auto_max_order,
    band_lines,
    fit,
    fit_each_reference,
    peak_count,
)
from .lsfd import pseudo_poles, significance
from .model import ModalModel, scale_shapes
from .picker import STATUS, Cluster, PickerOptions, StabilisationResult, pick_poles
from .plscf import PLSCFPoles, plscf_poles
from .poles import LSCFPoles, check_grid, lscf_poles

__all__ = [
    "fit",
    "FitInfo",
    "fit_each_reference",
    "band_lines",
    "auto_max_order",
    "peak_count",
    "pseudo_poles",
    "significance",
    "ModalModel",
    "scale_shapes",
    "PickerOptions",
    "StabilisationResult",
    "Cluster",
    "STATUS",
    "pick_poles",
    "LSCFPoles",
    "PLSCFPoles",
    "plscf_poles",
    "lscf_poles",
    "check_grid",
    "DEFAULT_MAX_ORDER",
    "DEFAULT_UPPER_ORDER",
]
