"""LSCF poles over a range of model orders, computed by sdypy-EMA (``Model.get_poles``).

The least-squares complex-frequency (LSCF) estimator fits a common-denominator model in the
z-domain (Guillaume, Verboven, Vanlanduit, Van der Auweraer, Peeters, "A poly-reference
implementation of the least-squares complex frequency-domain estimator", IMAC XXI, 2003; as
implemented in sdypy-EMA, ``EMA.Model._get_poles_lscf``). Three facts of that implementation,
checked in its source (sdypy-EMA 0.31) and guarded here:

* ``Model(frf, freq, lower, upper)`` keeps ``frf[:, :argmin|freq - upper|]``: the line at
  ``upper`` is dropped. We append one sacrificial line and put ``upper`` on it, so the LSCF sees
  exactly the band.
* ``get_poles`` zero-pads the data from 0 Hz with ``np.arange(0, freq[0], df)`` and treats line
  ``k`` as ``k * df``: lines that are not integer multiples of one spacing give silently shifted
  poles. :func:`check_grid` refuses such axes.
* ``Model`` is single-reference (``frf`` of shape ``(n_locations, n_freq)``): several excitation
  columns are stacked as extra "locations", which gives one common denominator, i.e. poles
  consistent across references.
* The z-domain model spans ``[0, f_last]``; for a band far from 0 Hz (``fmin`` a sizeable
  fraction of ``fmax``) the data cover a short arc of the unit circle and the high-order
  polynomial basis is ill-conditioned: poles wander from order to order even on noise-free data
  (a stabilisation chart with no stable column). We zoom: the lines are shifted by ``f0`` so that
  the band starts a small gap (``ZOOM_GAP`` of its width) above 0 Hz, the LSCF runs on
  ``[gap, gap + width]``, and the poles are shifted back, ``lambda = lambda' + 2 pi i f0``. The
  shifted FRF is the same rational function of ``i omega`` with translated poles; the
  real-coefficient LSCF model mirrors it to negative frequencies, which is why the small gap is
  kept between the data and their mirror image. The LSCF only provides starting values: the
  poles are refined on the unshifted continuous-frequency model afterwards.

Model order here is the number of complex-conjugate pole pairs of the denominator: sdypy's
``all_poles[k]`` holds the ``2 (k + 1)`` roots of the order-``2 (k + 1)`` polynomial, so
``order = k + 1``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import FitError
from ..models.lumped import pole_damping, pole_frequency_hz

__all__ = ["LSCFPoles", "check_grid", "lscf_poles", "ZOOM_GAP"]

#: Gap left below a zoomed band, as a fraction of its number of lines (see the module docstring).
ZOOM_GAP = 0.05


class PoleArray:
    """Mixin: ``frequency_hz`` and ``damping`` of a ``pole`` array (rad/s, ``Im > 0``)."""

    pole: np.ndarray

    @property
    def frequency_hz(self) -> np.ndarray:
        """Undamped natural frequencies ``|lambda| / 2 pi`` in Hz."""
        return pole_frequency_hz(self.pole)

    @property
    def damping(self) -> np.ndarray:
        """Damping ratios ``-Re(lambda) / |lambda|``."""
        return pole_damping(self.pole)


@dataclass(frozen=True)
class LSCFPoles(PoleArray):
    """Physical-half LSCF poles of every model order, flattened.

    Attributes
    ----------
    order : ndarray of int, shape (n,)
        Model order (number of pole pairs) of each pole.
    pole : ndarray of complex, shape (n,)
        Poles in rad/s with ``Im > 0`` (the conjugates are implied).
    max_order : int
    n_roots : int
        Number of roots computed over all orders (before keeping the ``Im > 0`` half).
    """

    order: np.ndarray
    pole: np.ndarray
    max_order: int
    n_roots: int


def check_grid(freq: np.ndarray, what: str = "freq") -> float:
    """Line spacing of a uniform axis of lines ``k * df``; :class:`FitError` otherwise.

    Parameters
    ----------
    freq : ndarray, shape (n,)
        Lines in Hz, strictly increasing, n >= 2.

    Returns
    -------
    float
        ``df`` in Hz.
    """
    if freq.size < 2:
        raise FitError(f"{what}: a modal fit needs at least two lines")
    d = np.diff(freq)
    df = float(np.median(d))
    if np.max(np.abs(d - df)) > 1e-6 * df:
        raise FitError(
            f"{what}: LSCF needs uniformly spaced lines; spacing varies from {d.min():g} "
            f"to {d.max():g} Hz"
        )
    k0 = freq[0] / df
    if abs(k0 - round(k0)) > 1e-6:
        raise FitError(
            f"{what}: LSCF needs lines at integer multiples of df={df:g} Hz "
            f"(the first line {freq[0]:g} Hz is not): sdypy-EMA would shift the poles"
        )
    return df


def lscf_poles(
    freq: np.ndarray,
    H2d: np.ndarray,
    max_order: int,
    quantity: str = "receptance",
    zoom: bool = True,
) -> LSCFPoles:
    """LSCF poles for model orders 1 .. ``max_order`` over the band given by ``freq``.

    Parameters
    ----------
    freq : ndarray, shape (n_freq,)
        Band lines in Hz, uniform, multiples of ``df``, first line > 0.
    H2d : ndarray, shape (n_freq, n_cols)
        FRFs (any column scaling: the poles are invariant to it; scale columns to comparable
        magnitudes so that every FRF contributes to the common denominator).
    max_order : int
        Highest model order (number of pole pairs).
    quantity : {"receptance", "mobility", "accelerance"}
        Passed as ``frf_form`` (LSCF itself does not use it).
    zoom : bool
        Shift a band far from 0 Hz down before the LSCF (see the module docstring).

    Returns
    -------
    LSCFPoles
        Poles with ``Im > 0`` after the shift back (unshifted frequency axis).
    """
    from sdypy import EMA

    df = check_grid(freq)
    gap = max(1, int(round(ZOOM_GAP * freq.size)))
    k0 = int(round(freq[0] / df)) - gap if zoom else 0
    f0 = max(k0, 0) * df
    fz = freq - f0
    f_ext = np.append(fz, fz[-1] + df)
    H_ext = np.vstack([H2d, np.zeros((1, H2d.shape[1]), complex)]).T  # (n_cols, n_freq + 1)
    model = EMA.Model(frf=H_ext, freq=f_ext, lower=float(fz[0]), upper=float(f_ext[-1]),
                      pol_order_high=int(max_order), frf_form=quantity)
    if model.freq.size != freq.size:  # pragma: no cover - guards the sacrificial-line trick
        raise FitError("sdypy-EMA did not keep the band lines as expected")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.get_poles(method="lscf", show_progress=False)
    orders, poles = [], []
    n_roots = 0
    for k, p in enumerate(model.all_poles):
        p = np.asarray(p, complex) + 2j * np.pi * f0
        n_roots += p.size
        keep = np.isfinite(p) & (p.imag > 0)
        poles.append(p[keep])
        orders.append(np.full(int(keep.sum()), k + 1))
    return LSCFPoles(np.concatenate(orders), np.concatenate(poles), int(max_order), n_roots)
