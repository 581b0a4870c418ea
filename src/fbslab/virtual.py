"""Virtual test bench: FRFs "measured" on a lumped model, with noise a test engineer recognises.

Two ways to measure:

* :func:`measure` -- the exact FRF of the model (:meth:`LumpedModel.frf`) plus additive complex
  noise described by small frozen dataclasses:

  - :class:`RelativeRMSNoise` -- a noise floor: circular complex Gaussian noise whose standard
    deviation is ``level`` times the RMS of each FRF over the measured band;
  - :class:`ProportionalNoise` -- noise proportional to the local magnitude ``level * |H(f)|``
    (calibration / transducer-sensitivity scatter);
  - both combine with ``+`` (:class:`CombinedNoise`): the variances add.

* :func:`measure_h1` -- FRFs estimated from simulated time signals: periodic random excitation
  of one input at a time, exact steady-state responses (FRF filtering of the periodic signals,
  no leakage), white output noise added in the time domain, and the H1 estimator
  ``H1 = G_xf / G_ff`` averaged over blocks, with the ordinary coherence
  ``gamma^2 = |G_xf|^2 / (G_xx G_ff)`` (Bendat & Piersol, *Random Data*, 4th ed., eq. 9.53 and
  9.56; Ewins, *Modal Testing*, 2nd ed., section 3.10).

Reproducibility: every dataset records its noise model and seed in ``FRF.provenance`` (JSON).
The noise of the entry (output j, input k) is drawn from its own generator seeded with
``SeedSequence([seed, crc32(model name), crc32(j), crc32(k)])``: the same seed gives the same
data, a DOF block measured alone gets the same noise as inside a larger block, and different
blocks, or different models (a subsystem and the assembly holding it), get independent noise.

A per-DOF factor ``dof_scale={"theta": 3.0}`` multiplies the noise of every FRF one of whose
labels contains the pattern (rotational DOFs are measured less accurately: they are usually
derived from several translational sensors or excited through a lever). An FRF touching several
patterns takes the largest factor.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ._validate import check_number
from .errors import ValidationError
from .frf import FRF, QUANTITIES, _validate_freq
from .models.lumped import LumpedModel

__all__ = [
    "frequency_grid",
    "RelativeRMSNoise",
    "ProportionalNoise",
    "CombinedNoise",
    "NoiseModel",
    "measure",
    "measure_h1",
    "H1Result",
]


# --------------------------------------------------------------------------- grid
def frequency_grid(fmin: float, fmax: float, df: float) -> np.ndarray:
    """Uniform frequency lines ``fmin, fmin + df, ...`` up to ``fmax`` (inclusive), in Hz.

    Parameters
    ----------
    fmin, fmax : float
        First and last line in Hz, ``0 <= fmin < fmax``. ``fmax`` is included when it lies on
        the grid (to 1e-9 of a line spacing).
    df : float
        Line spacing in Hz, > 0.

    Returns
    -------
    ndarray, shape (n_freq,)
        ``fmin + df * k``. Choose ``fmin`` as a multiple of ``df`` (e.g. ``df`` itself) when the
        data are to be modally fitted: the LSCF estimator assumes lines ``k * df``.

    Examples
    --------
    >>> frequency_grid(2.0, 10.0, 2.0)
    array([ 2.,  4.,  6.,  8., 10.])
    """
    vals = []
    for name, v in (("fmin", fmin), ("fmax", fmax), ("df", df)):
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValidationError(f"frequency_grid: {name}={v!r} is not a number") from None
        if not math.isfinite(x):
            raise ValidationError(f"frequency_grid: {name}={v!r} is not finite")
        vals.append(x)
    lo, hi, step = vals
    if lo < 0:
        raise ValidationError(f"frequency_grid: fmin={lo:g} Hz is negative")
    if hi <= lo:
        raise ValidationError(f"frequency_grid: fmax={hi:g} Hz must exceed fmin={lo:g} Hz")
    if step <= 0:
        raise ValidationError(f"frequency_grid: df={step:g} Hz must be > 0")
    n = int(math.floor((hi - lo) / step + 1e-9)) + 1
    return lo + step * np.arange(n, dtype=float)


# --------------------------------------------------------------------------- noise models
class _Noise:
    """Mixin: ``a + b`` combines noise models (variances add)."""

    def __add__(self, other: NoiseModel) -> CombinedNoise:
        if not isinstance(other, RelativeRMSNoise | ProportionalNoise | CombinedNoise):
            return NotImplemented
        return CombinedNoise(_parts(self) + _parts(other))  # type: ignore[arg-type]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description (stored in ``FRF.provenance['noise']``)."""
        return {"type": type(self).__name__, **asdict(self)}  # type: ignore[call-overload]


@dataclass(frozen=True)
class RelativeRMSNoise(_Noise):
    """Noise floor: std ``level * RMS_band(|H_jk|)``, the same on every line of an FRF.

    Parameters
    ----------
    level : float
        Standard deviation of the complex noise ``E|n|^2 = sigma^2`` relative to the RMS of
        each FRF over the measured lines (0.01 = 1 %).
    """

    level: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "level", check_number(self.level, "RelativeRMSNoise: level", low=0.0))

    def variance(self, H: np.ndarray) -> np.ndarray:
        """Noise variance per line and entry, shape like ``H`` (n_freq, n_out, n_in)."""
        ms = np.mean(np.abs(H) ** 2, axis=0, keepdims=True)
        return np.broadcast_to(self.level**2 * ms, H.shape)


@dataclass(frozen=True)
class ProportionalNoise(_Noise):
    """Multiplicative-like scatter: std ``level * |H_jk(f)|`` on each line.

    Parameters
    ----------
    level : float
        Standard deviation of the complex noise relative to the local magnitude (0.01 = 1 %).
    """

    level: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "level", check_number(self.level, "ProportionalNoise: level", low=0.0))

    def variance(self, H: np.ndarray) -> np.ndarray:
        return self.level**2 * np.abs(H) ** 2


@dataclass(frozen=True)
class CombinedNoise(_Noise):
    """Sum of independent noise models: the variances add."""

    parts: tuple[RelativeRMSNoise | ProportionalNoise, ...] = ()

    def __post_init__(self) -> None:
        parts = tuple(self.parts)
        for p in parts:
            if not isinstance(p, RelativeRMSNoise | ProportionalNoise):
                raise ValidationError(f"CombinedNoise: {p!r} is not a noise model")
        object.__setattr__(self, "parts", parts)

    def variance(self, H: np.ndarray) -> np.ndarray:
        out = np.zeros(H.shape)
        for p in self.parts:
            out = out + p.variance(H)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"type": "CombinedNoise", "parts": [p.to_dict() for p in self.parts]}


NoiseModel = RelativeRMSNoise | ProportionalNoise | CombinedNoise


def _parts(noise: Any) -> tuple:
    return noise.parts if isinstance(noise, CombinedNoise) else (noise,)


# --------------------------------------------------------------------------- seeding / scaling
def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def _entry_rng(seed: int, *keys: str) -> np.random.Generator:
    """Generator of one (model, output, input) entry: independent across entries, reproducible."""
    return np.random.default_rng(np.random.SeedSequence([seed, *(_crc(k) for k in keys)]))


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValidationError(f"seed: expected a non-negative integer, got {seed!r}")
    return int(seed)


def _dof_factors(labels: Sequence[str], dof_scale: Mapping[str, float] | None) -> np.ndarray:
    """Noise factor of each label: the largest factor of the patterns it contains, else 1."""
    out = np.ones(len(labels))
    if not dof_scale:
        return out
    for pat, fac in dof_scale.items():
        if not isinstance(pat, str) or not pat:
            raise ValidationError(f"dof_scale: pattern {pat!r} must be a non-empty string")
        f = check_number(fac, f"dof_scale[{pat!r}]", low=0.0)
        if f <= 0:
            raise ValidationError(f"dof_scale[{pat!r}]={fac!r} must be > 0")
        hit = np.array([pat in lab for lab in labels])
        out = np.where(hit & (f > out), f, out)
    return out


def _labels_of(model: LumpedModel, labels: Sequence[str] | None, what: str) -> tuple[str, ...]:
    if labels is None:
        return tuple(model.labels)
    if isinstance(labels, str):
        labels = [labels]
    labels = tuple(labels)
    if not labels:
        raise ValidationError(f"{what}: no label given")
    model.index(labels)  # LabelError naming an unknown label
    return labels


def _check_model(model: Any) -> LumpedModel:
    if not isinstance(model, LumpedModel):
        raise ValidationError(f"model: expected a LumpedModel, got {type(model).__name__}")
    return model


# --------------------------------------------------------------------------- measure
def measure(
    model: LumpedModel,
    freq: Any,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    noise: NoiseModel | None = None,
    seed: int = 0,
    quantity: str = "receptance",
    *,
    dof_scale: Mapping[str, float] | None = None,
) -> FRF:
    """Virtually measure FRFs: exact synthesis, then additive complex Gaussian noise.

    Parameters
    ----------
    model : LumpedModel
    freq : array_like, shape (n_freq,)
        Lines in Hz (see :func:`frequency_grid`).
    outputs, inputs : sequence of str, optional
        Response and excitation DOF labels (all DOFs if omitted).
    noise : RelativeRMSNoise, ProportionalNoise or CombinedNoise, optional
        None gives the exact FRFs.
    seed : int
        Seed of the noise (see the module docstring for how entries are seeded).
    quantity : {"receptance", "mobility", "accelerance"}
        Quantity measured; the noise is relative to that quantity.
    dof_scale : mapping of str to float, optional
        ``{"theta": 3.0}``: the noise of an FRF whose output or input label contains ``"theta"``
        is multiplied by 3.

    Returns
    -------
    FRF, data shape (n_freq, n_out, n_in), with ``provenance`` holding the noise model, seed,
    DOF factors and model name.

    Notes
    -----
    The noise is circular complex Gaussian: ``n = sigma (g1 + i g2) / sqrt(2)``, g1, g2
    independent standard normal, so ``E|n|^2 = sigma^2``.

    Examples
    --------
    One mass ``m = 1 kg`` on a spring ``k = 1e4 N/m`` to ground: without noise the measurement
    is the exact receptance ``1 / (k - omega^2 m)``; with noise, one seed gives one data set.

    >>> from fbslab.models import spring_network
    >>> model = spring_network([1.0], [], ground=[(0, 1e4)])
    >>> freq = frequency_grid(1.0, 10.0, 1.0)
    >>> H = measure(model, freq)
    >>> H.shape
    (10, 1, 1)
    >>> exact = 1 / (1e4 - (2 * np.pi * freq) ** 2 * 1.0)
    >>> bool(np.allclose(H.data[:, 0, 0], exact, rtol=1e-12, atol=0))
    True
    >>> a = measure(model, freq, noise=RelativeRMSNoise(0.01), seed=1)
    >>> b = measure(model, freq, noise=RelativeRMSNoise(0.01), seed=1)
    >>> bool(np.array_equal(a.data, b.data)), bool(np.array_equal(a.data, H.data))
    (True, False)
    """
    model = _check_model(model)
    f = _validate_freq(freq)
    seed = _check_seed(seed)
    if quantity not in QUANTITIES:
        raise ValidationError(f"quantity: unknown {quantity!r}; expected one of {', '.join(QUANTITIES)}")
    outs = _labels_of(model, outputs, "outputs")
    ins = _labels_of(model, inputs, "inputs")
    if noise is not None and not isinstance(noise, RelativeRMSNoise | ProportionalNoise | CombinedNoise):
        raise ValidationError(f"noise: expected a noise model or None, got {noise!r}")
    exact = model.frf(f, outs, ins, quantity=quantity)
    prov: dict[str, Any] = {
        "source": "virtual",
        "model": model.name,
        "quantity": quantity,
        "estimator": "exact+noise",
        "noise": None if noise is None else noise.to_dict(),
        "seed": seed,
        "dof_scale": dict(dof_scale) if dof_scale else {},
        "seeding": "SeedSequence([seed, crc32(model), crc32(output), crc32(input)])",
    }
    H = exact.data
    if noise is None:
        return FRF(f, H, outs, ins, quantity, prov)
    fo = _dof_factors(outs, dof_scale)
    fi = _dof_factors(ins, dof_scale)
    factor = np.maximum(fo[:, None], fi[None, :])  # (n_out, n_in)
    sigma = np.sqrt(noise.variance(H)) * factor[None]
    unit = np.empty(H.shape, complex)
    for j, lo in enumerate(outs):
        for k, li in enumerate(ins):
            g = _entry_rng(seed, model.name, lo, li).standard_normal((2, f.size))
            unit[:, j, k] = (g[0] + 1j * g[1]) / np.sqrt(2.0)
    return FRF(f, H + sigma * unit, outs, ins, quantity, prov)


# --------------------------------------------------------------------------- H1 from time data
@dataclass(frozen=True)
class H1Result:
    """FRFs estimated with the H1 estimator, and their ordinary coherence.

    Attributes
    ----------
    frf : FRF
        H1 estimates, shape (n_freq, n_out, n_in).
    coherence : ndarray, shape (n_freq, n_out, n_in)
        Ordinary coherence ``|G_xf|^2 / (G_xx G_ff)`` in [0, 1].
    """

    frf: FRF
    coherence: np.ndarray


def measure_h1(
    model: LumpedModel,
    freq: Any,
    outputs: Sequence[str] | None = None,
    inputs: Sequence[str] | None = None,
    *,
    averages: int = 20,
    output_noise: float = 0.02,
    seed: int = 0,
    quantity: str = "receptance",
    dof_scale: Mapping[str, float] | None = None,
) -> H1Result:
    """FRFs estimated from simulated time signals (periodic random excitation, H1, averages).

    Each input is excited on its own (one shaker position per test) with ``averages`` blocks of
    periodic random force: a flat amplitude spectrum on the lines of ``freq`` with random phases,
    new phases each block. The steady-state response of a periodic signal is exact FRF
    filtering, ``X(f_k) = H(f_k) F(f_k)``, so the time signals are ``irfft`` of the line
    spectra (no leakage, no transient). White Gaussian noise of standard deviation
    ``output_noise * RMS(x_j)`` (times the ``dof_scale`` factor of output j) is added to each
    response channel in the time domain; the spectra are taken back with ``rfft`` and

    ``H1 = sum_b X_b conj(F_b) / sum_b |F_b|^2``,
    ``gamma^2 = |sum_b X_b conj(F_b)|^2 / (sum_b |X_b|^2 sum_b |F_b|^2)``.

    H1 is unbiased under output noise; its random error shrinks like ``1/sqrt(averages)``.

    Parameters
    ----------
    model : LumpedModel
    freq : array_like, shape (n_freq,)
        Lines in Hz; must be integer multiples ``k * df`` of one spacing ``df`` (the block
        length is ``1/df``), e.g. ``frequency_grid(df, fmax, df)``. The sampling rate is the
        smallest power-of-two number of samples per block above 2.56 ``f_max``.
    outputs, inputs : sequence of str, optional
    averages : int
        Number of blocks averaged (>= 1).
    output_noise : float
        Output noise standard deviation relative to the RMS of each response signal (>= 0).
    seed : int
    quantity : {"receptance", "mobility", "accelerance"}
        Response measured: displacement, velocity or acceleration.
    dof_scale : mapping of str to float, optional
        Factor on the output noise of channels whose label contains the pattern (input-side
        rotations are not modelled: H1 assumes a noise-free force signal).

    Returns
    -------
    H1Result
    """
    model = _check_model(model)
    f = _validate_freq(freq)
    seed = _check_seed(seed)
    if quantity not in QUANTITIES:
        raise ValidationError(f"quantity: unknown {quantity!r}; expected one of {', '.join(QUANTITIES)}")
    if isinstance(averages, bool) or not isinstance(averages, int | np.integer) or averages < 1:
        raise ValidationError(f"averages: expected an integer >= 1, got {averages!r}")
    output_noise = check_number(output_noise, "output_noise", low=0.0)
    outs = _labels_of(model, outputs, "outputs")
    ins = _labels_of(model, inputs, "inputs")
    df, kline = _line_indices(f)
    n_t = 1 << int(math.ceil(math.log2(max(2.56 * (kline[-1] + 1), 8))))
    H = model.frf(f, outs, ins, quantity=quantity).data  # (n_f, n_o, n_i)
    fo = _dof_factors(outs, dof_scale)
    n_f, n_o, n_i = H.shape
    H1 = np.empty(H.shape, complex)
    coh = np.empty(H.shape)
    for k, li in enumerate(ins):  # one test per excitation DOF; everything inside is batched
        phase = _entry_rng(seed, model.name, "excitation", li).uniform(0, 2 * np.pi, (averages, n_f))
        Fspec = np.zeros((averages, n_t // 2 + 1), complex)
        Fspec[:, kline] = np.exp(1j * phase)
        Xspec = np.zeros((averages, n_o, n_t // 2 + 1), complex)
        Xspec[:, :, kline] = H[None, :, :, k].transpose(0, 2, 1) * Fspec[:, None, kline]
        force = np.fft.irfft(Fspec, n=n_t)  # (n_avg, n_t)
        resp = np.fft.irfft(Xspec, n=n_t)  # (n_avg, n_o, n_t)
        rms = np.sqrt(np.mean(resp**2, axis=(0, 2)))  # (n_o,)
        noise = np.empty_like(resp)
        for j, lo in enumerate(outs):
            noise[:, j] = _entry_rng(seed, model.name, lo, li).standard_normal((averages, n_t))
        resp = resp + (output_noise * fo * rms)[None, :, None] * noise
        Fm = np.fft.rfft(force, axis=-1)[:, kline]  # (n_avg, n_f)
        Xm = np.fft.rfft(resp, axis=-1)[:, :, kline]  # (n_avg, n_o, n_f)
        Gxf = np.einsum("aof,af->fo", Xm, Fm.conj())
        Gff = np.sum(np.abs(Fm) ** 2, axis=0)  # (n_f,)
        Gxx = np.sum(np.abs(Xm) ** 2, axis=0).T  # (n_f, n_o)
        H1[:, :, k] = Gxf / Gff[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            c = np.abs(Gxf) ** 2 / (Gxx * Gff[:, None])
        coh[:, :, k] = np.where(np.isfinite(c), np.clip(c, 0.0, 1.0), 0.0)
    prov = {
        "source": "virtual",
        "model": model.name,
        "quantity": quantity,
        "estimator": "H1",
        "excitation": "periodic random (flat amplitude, random phases), one input at a time",
        "averages": int(averages),
        "output_noise": output_noise,
        "noise": {"type": "OutputNoise", "level": output_noise, "relative_to": "response RMS"},
        "samples_per_block": n_t,
        "df_hz": df,
        "seed": seed,
        "dof_scale": dict(dof_scale) if dof_scale else {},
        "seeding": "SeedSequence([seed, crc32(model), crc32(output|'excitation'), crc32(input)])",
    }
    coh.flags.writeable = False
    return H1Result(FRF(f, H1, outs, ins, quantity, prov), coh)


def _line_indices(f: np.ndarray) -> tuple[float, np.ndarray]:
    """Spacing ``df`` and integer line numbers ``k`` with ``f = k df`` (ValidationError if not)."""
    if f.size < 2:
        raise ValidationError("freq: the H1 simulation needs at least two lines")
    df = float(np.min(np.diff(f)))
    k = np.rint(f / df)
    if np.max(np.abs(k * df - f)) > 1e-6 * df:
        raise ValidationError(
            "freq: the H1 simulation needs lines at integer multiples of one spacing df "
            f"(got {f[0]:g}, {f[1]:g}, ... Hz); use frequency_grid(df, fmax, df)"
        )
    return df, k.astype(int)
