"""The virtual VPT bench: errors of a real hub test, the loaded model, the raw channel FRFs.

Error sources (each on its own switch, each drawing from its own random stream)
-------------------------------------------------------------------------------
* ``noise`` -- additive complex noise on every measured FRF (a noise model of
  :mod:`fbslab.virtual`, relative to each channel-impact FRF), seeded exactly as
  :func:`fbslab.virtual.measure` (``SeedSequence([seed, crc32(model), crc32(row), crc32(col)])``);
* ``sensor_position`` / ``impact_position`` -- each true position is the nominal one plus
  Gaussian scatter of the given standard deviation (m) in x, y and z;
* ``sensor_orientation`` / ``impact_direction`` -- each sensor (its triad as a rigid body) or
  impact direction is turned by a small rotation whose rotation-vector components are Gaussian
  with the given standard deviation (rad);
* ``mass_loading`` -- each sensor's mass sits on the structure at its true position: rigidly,
  ``M_s = sum m_s P_s^T P_s`` added to the hub DOFs (mass on x, y, ``m r^2`` on theta, and the
  ``m r_x``, ``m r_y`` couplings of an asymmetric layout);
* ``flexibility`` -- local hub flexibility: each sensor sits on its own in-plane isotropic
  spring-damper (flange and glue compliance) of local resonance ``f_i`` (Hz), log-normally
  scattered around ``flexibility_hz`` with ``flexibility_scatter``, damping ratio
  ``LOCAL_DAMPING``. A sensor then reads ``e . s_i`` (its own two extra DOFs), which no rigid
  IDM set can represent because the ``f_i`` differ: this is the residual the consistency
  indicators must see. The moving mass is the sensor's mass, so this source implies the
  sensors' mass loading (through their springs). The reconstruction corrects the channels by
  the NOMINAL mount (``flexibility_hz``; :func:`fbslab.vpt.measure_interface`,
  ``correct_mounts``): what is left is the scatter of the ``f_i`` around it, a stated
  uncertainty (:func:`fbslab.vpt.budget.geometric_spread`).

The stream of source ``k`` is ``SeedSequence([seed, crc32("vpt." + k), crc32(hub)])``: switching
one source on or off leaves the draws of the others unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..models.lumped import LumpedModel
from ..virtual import CombinedNoise, NoiseModel, ProportionalNoise, RelativeRMSNoise
from .geometry import Hub, Impact, Layout, Sensor, hub_point_matrix

__all__ = ["SOURCES", "BenchErrors", "source_rng", "perturb_layout", "bench_model",
           "LOCAL_DAMPING"]

#: The error sources, in the order of the error budget.
SOURCES = ("noise", "sensor_position", "sensor_orientation", "impact_position",
           "impact_direction", "mass_loading", "flexibility")

#: Damping ratio of the local sensor springs (a glued joint on a steel flange, a few percent).
LOCAL_DAMPING = 0.02


def _nonneg(x: Any, what: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValidationError(f"BenchErrors: {what}={x!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise ValidationError(f"BenchErrors: {what}={x!r} must be finite and >= 0")
    return v


@dataclass(frozen=True)
class BenchErrors:
    """The errors of a VPT hub test (module docstring), all off by default.

    Attributes
    ----------
    noise : noise model of fbslab.virtual or None
    sensor_position_std, impact_position_std : float
        m.
    sensor_orientation_std, impact_direction_std : float
        rad.
    mass_loading : bool
    flexibility_hz : float or None
        Median local resonance of the sensor mounts, Hz (None: rigid hub).
    flexibility_scatter : float
        Log-normal scatter (std of ln f_i) of the local resonances.
    """

    noise: NoiseModel | None = None
    sensor_position_std: float = 0.0
    sensor_orientation_std: float = 0.0
    impact_position_std: float = 0.0
    impact_direction_std: float = 0.0
    mass_loading: bool = False
    flexibility_hz: float | None = None
    flexibility_scatter: float = 0.0

    def __post_init__(self) -> None:
        if self.noise is not None and not isinstance(
                self.noise, RelativeRMSNoise | ProportionalNoise | CombinedNoise):
            raise ValidationError(f"BenchErrors: noise {self.noise!r} is not a noise model")
        for name in ("sensor_position_std", "sensor_orientation_std", "impact_position_std",
                     "impact_direction_std", "flexibility_scatter"):
            object.__setattr__(self, name, _nonneg(getattr(self, name), name))
        if self.flexibility_hz is not None:
            f = _nonneg(self.flexibility_hz, "flexibility_hz")
            if f <= 0:
                raise ValidationError("BenchErrors: flexibility_hz must be > 0 (or None: rigid)")
            object.__setattr__(self, "flexibility_hz", f)
        object.__setattr__(self, "mass_loading", bool(self.mass_loading))

    @classmethod
    def none(cls) -> BenchErrors:
        """A perfect bench: no error at all."""
        return cls()

    def active(self) -> tuple[str, ...]:
        """Names of the sources switched on."""
        on = {
            "noise": self.noise is not None,
            "sensor_position": self.sensor_position_std > 0,
            "sensor_orientation": self.sensor_orientation_std > 0,
            "impact_position": self.impact_position_std > 0,
            "impact_direction": self.impact_direction_std > 0,
            "mass_loading": self.mass_loading,
            "flexibility": self.flexibility_hz is not None,
        }
        return tuple(k for k in SOURCES if on[k])

    def only(self, *sources: str) -> BenchErrors:
        """A copy with only ``sources`` switched on (at this object's values)."""
        for s in sources:
            if s not in SOURCES:
                raise ValidationError(f"BenchErrors: unknown error source {s!r} "
                                      f"(one of {', '.join(SOURCES)})")
        keep = set(sources)
        return BenchErrors(
            noise=self.noise if "noise" in keep else None,
            sensor_position_std=self.sensor_position_std if "sensor_position" in keep else 0.0,
            sensor_orientation_std=(self.sensor_orientation_std
                                    if "sensor_orientation" in keep else 0.0),
            impact_position_std=self.impact_position_std if "impact_position" in keep else 0.0,
            impact_direction_std=self.impact_direction_std if "impact_direction" in keep else 0.0,
            mass_loading=self.mass_loading and "mass_loading" in keep,
            flexibility_hz=self.flexibility_hz if "flexibility" in keep else None,
            flexibility_scatter=self.flexibility_scatter if "flexibility" in keep else 0.0,
        )

    def replace(self, **changes: Any) -> BenchErrors:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["noise"] = None if self.noise is None else self.noise.to_dict()
        d["active"] = list(self.active())
        return d


def source_rng(seed: int, source: str, hub: str) -> np.random.Generator:
    """The random stream of one error source on one hub (module docstring)."""
    keys = [zlib.crc32(f"vpt.{source}".encode()), zlib.crc32(hub.encode())]
    return np.random.default_rng(np.random.SeedSequence([int(seed), *keys]))


def _rotation(phi: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of rotation vectors phi (n, 3) (Rodrigues' formula)."""
    out = np.empty((phi.shape[0], 3, 3))
    for k, p in enumerate(phi):
        a = float(np.linalg.norm(p))
        if a == 0.0:
            out[k] = np.eye(3)
            continue
        n = p / a
        Kx = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
        out[k] = np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx
    return out


def perturb_layout(layout: Layout, hub: Hub, errors: BenchErrors, seed: int,
                   stream: str = "") -> Layout:
    """The true layout of a test: the nominal one with the geometric errors drawn.

    ``stream`` (default ``""``: the bench's own draw of a test measured with ``seed``) names a
    further stream of the same seed, ``source_rng(seed, source + "." + stream, hub)``: the
    believed geometries of :func:`fbslab.vpt.budget.geometric_spread` draw each test's from
    its own (``"draw.A"``, ``"draw.AB"``, ...), independent as the bench's are."""
    ns, ni = len(layout.sensors), len(layout.impacts)
    sfx = f".{stream}" if stream else ""
    dps = source_rng(seed, "sensor_position" + sfx, hub.name).standard_normal((ns, 3))
    dos = source_rng(seed, "sensor_orientation" + sfx, hub.name).standard_normal((ns, 3))
    dpi = source_rng(seed, "impact_position" + sfx, hub.name).standard_normal((ni, 3))
    ddi = source_rng(seed, "impact_direction" + sfx, hub.name).standard_normal((ni, 3))
    Rs = _rotation(errors.sensor_orientation_std * dos)
    Ri = _rotation(errors.impact_direction_std * ddi)
    sensors = tuple(
        Sensor(s.name, s.position + errors.sensor_position_std * dps[k],
               s.axes @ Rs[k].T, s.channels, s.mass)
        for k, s in enumerate(layout.sensors))
    impacts = tuple(
        Impact(i.name, i.position + errors.impact_position_std * dpi[k], Ri[k] @ i.direction)
        for k, i in enumerate(layout.impacts))
    return Layout(sensors, impacts, layout.description + " (as tested)")


def local_frequencies(layout: Layout, hub: Hub, errors: BenchErrors, seed: int) -> np.ndarray:
    """Local resonance (Hz) of each sensor's mount, (n_sensors,); empty if the hub is rigid."""
    if errors.flexibility_hz is None:
        return np.zeros(0)
    g = source_rng(seed, "flexibility", hub.name).standard_normal(len(layout.sensors))
    return errors.flexibility_hz * np.exp(errors.flexibility_scatter * g)


def bench_model(model: LumpedModel, hubs: Sequence[Hub], true_layouts: Sequence[Layout],
                errors: BenchErrors, seed: int) -> tuple[LumpedModel, dict[str, list[str]]]:
    """The structure as it sits on the bench: sensor masses, local sensor springs.

    Returns
    -------
    model : LumpedModel
        ``model`` itself when neither mass loading nor flexibility is on; otherwise a copy with
        the sensor masses on the hub DOFs (rigid mounts) or with two extra DOFs
        ``"<hub>.<sensor>.ux"``, ``".uy"`` per sensor (flexible mounts).
    sensor_dofs : dict
        hub name -> labels of the DOFs each sensor reads (``[]`` when they read the hub).
    """
    flex = errors.flexibility_hz is not None
    if not errors.mass_loading and not flex:
        return model, {h.name: [] for h in hubs}
    labels = list(model.labels)
    extra: list[str] = []
    sensor_dofs: dict[str, list[str]] = {}
    if flex:
        for hub, lay in zip(hubs, true_layouts):
            names = []
            for s in lay.sensors:
                if s.mass <= 0:
                    raise ValidationError(f"hub {hub.name}: sensor {s.name} has no mass, a "
                                          "flexible mount needs one (flexibility)")
                names += [f"{hub.name}.{s.name}.ux", f"{hub.name}.{s.name}.uy"]
            extra += names
            sensor_dofs[hub.name] = names
    else:
        sensor_dofs = {h.name: [] for h in hubs}
    n0, n = model.n_dof, model.n_dof + len(extra)
    M = np.zeros((n, n))
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    M[:n0, :n0], K[:n0, :n0], C[:n0, :n0] = model.M, model.K, model.C
    idx = {lab: k for k, lab in enumerate(labels + extra)}
    for hub, lay in zip(hubs, true_layouts):
        h = model.index(hub.dofs)
        pos = np.array([s.position for s in lay.sensors])
        P = hub_point_matrix(pos)  # (ns, 2, 3)
        if not flex:
            Ms = np.einsum("s,sai,saj->ij", np.array([s.mass for s in lay.sensors]), P, P)
            M[np.ix_(h, h)] += Ms
            continue
        f_loc = local_frequencies(lay, hub, errors, seed)
        for k, s in enumerate(lay.sensors):
            j = [idx[f"{hub.name}.{s.name}.ux"], idx[f"{hub.name}.{s.name}.uy"]]
            kk = s.mass * (2 * np.pi * f_loc[k]) ** 2
            cc = 2 * LOCAL_DAMPING * math.sqrt(kk * s.mass)
            # relative motion d = s - P q; energy k |d|^2 / 2 -> [[P^T P, -P^T], [-P, I]]
            G = np.hstack([-P[k], np.eye(2)])  # (2, 5) on (q_h, s)
            dofs = np.concatenate([h, j])
            K[np.ix_(dofs, dofs)] += kk * G.T @ G
            C[np.ix_(dofs, dofs)] += cc * G.T @ G
            M[j, j] += s.mass
    name = f"{model.name} on VPT bench"
    return LumpedModel(labels + extra, M, K, C, name=name, aliases=model.aliases,
                       info={**model.info, "vpt_bench": errors.to_dict()}), sensor_dofs


def bench_summary(errors: BenchErrors, layouts: Mapping[str, Layout]) -> dict[str, Any]:
    return {"errors": errors.to_dict(), "layouts": {k: v.to_dict() for k, v in layouts.items()}}
