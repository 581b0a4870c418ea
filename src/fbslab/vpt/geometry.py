"""Sensor and impact geometry on a coupling hub, and the hub's interface displacement modes.

Frame and kinematics
--------------------
Each hub has its own frame: origin on the shaft axis (the virtual point), ``x`` and ``y`` in the
plane of the gears (those of the lumped DOFs ``x2, y2`` or ``x3, y3``), ``z`` along the shaft.
The hub is planar in the reducer model: three virtual DOFs ``q = (u_x, u_y, theta)`` (theta
about ``z``). A point at ``r`` of a rigid hub moves by ``u + theta z x r``, so a channel of
direction ``e`` at ``r`` reads (de Klerk, Rixen & Voormeeren, AIAA J. 46(5), 2008, eq. 8 with
the rotations restricted to ``theta_z``)::

    u_s = e . (u + theta z x r) = e_x u_x + e_y u_y + (r x e)_z theta,
    (r x e)_z = r_x e_y - r_y e_x.

A unit impact of direction ``d`` at ``r`` is, on the virtual point, the generalised force
``(F_x, F_y, M_z) = (d_x, d_y, (r x d)_z)`` (virtual work: the same row). Both rows are the
interface displacement modes (IDMs) ``R`` of van der Seijs et al. (COMPDYN 2013, eq. 4).

Out-of-plane components
-----------------------
Positions and directions are 3-D. A channel's ``z`` component and a position's ``z`` (the axial
offset of the flange face) do not enter the planar kinematics above: in this model the hub has
no axial, tilt or bending motion, so a triaxial sensor's axial channel reads nothing but noise.
Axial channels (``|e_z| > 0.9``) are **dropped**: they are not measured and not in the
reduction (kept, their IDM row would be ~0 and they would only add noise to the consistency
indicators). A direction error that tilts an in-plane channel out of plane is modelled: the
true channel reads ``e_true . (...)`` with the in-plane part of ``e_true``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ValidationError

__all__ = [
    "VIRTUAL_DOFS",
    "Hub",
    "Sensor",
    "Impact",
    "Layout",
    "channel_rows",
    "impact_rows",
    "hub_point_matrix",
    "rms_radius",
    "ring_layout",
]

#: The virtual DOFs of a planar hub, in this order.
VIRTUAL_DOFS = ("x", "y", "theta")

_AXIAL = 0.9  # |e_z| above which a channel counts as axial (out of plane) and is dropped


def _vec3(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 2:
        arr = np.append(arr, 0.0)
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise ValidationError(f"{what}: expected 2 or 3 finite numbers, got {value!r}")
    return arr


def _unit(value: Any, what: str) -> np.ndarray:
    v = _vec3(value, what)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValidationError(f"{what}: zero direction vector {value!r}")
    return v / n


@dataclass(frozen=True)
class Hub:
    """A coupling hub: its three lumped DOFs and its size.

    Parameters
    ----------
    name : str
        Prefix of its channel and impact labels, e.g. ``"A"``.
    dofs : (str, str, str)
        Labels of the virtual DOFs ``(x, y, theta)`` in the lumped model, e.g.
        ``("A.x2", "A.y2", "A.theta22")``.
    radius : float
        Flange radius in m (figures and layout generation).
    """

    name: str
    dofs: tuple[str, str, str]
    radius: float

    def __post_init__(self) -> None:
        dofs = tuple(self.dofs)
        if len(dofs) != 3 or len(set(dofs)) != 3 or not all(isinstance(d, str) and d for d in dofs):
            raise ValidationError(f"hub {self.name!r}: dofs must be three distinct labels, got {dofs!r}")
        object.__setattr__(self, "dofs", dofs)
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValidationError(f"hub {self.name!r}: radius={self.radius!r} m must be > 0")

    def label(self, vdof: str) -> str:
        """Lumped label of virtual DOF ``"x"``, ``"y"`` or ``"theta"``."""
        return self.dofs[VIRTUAL_DOFS.index(vdof)]


@dataclass(frozen=True)
class Sensor:
    """An accelerometer on a hub (uniaxial: one axis; triaxial: three orthogonal axes).

    Parameters
    ----------
    name : str
        e.g. ``"S1"``; its channels are labelled ``"<hub>.<name>.<channel>"``.
    position : array_like, shape (3,) or (2,)
        m, in the hub frame (seismic centre of the sensor).
    axes : array_like, shape (n_axes, 3)
        Unit directions of its axes (normalised here).
    channels : sequence of str
        One name per axis, e.g. ``("t", "r", "z")`` (tangential, radial, axial).
    mass : float
        kg (mass loading and its decoupling).
    """

    name: str
    position: np.ndarray
    axes: np.ndarray
    channels: tuple[str, ...]
    mass: float = 0.0

    def __post_init__(self) -> None:
        pos = _vec3(self.position, f"sensor {self.name}: position")
        ax = np.atleast_2d(np.asarray(self.axes, dtype=float))
        axes = np.array([_unit(a, f"sensor {self.name}: axis {k}") for k, a in enumerate(ax)])
        ch = tuple(self.channels)
        if len(ch) != len(axes) or len(set(ch)) != len(ch):
            raise ValidationError(f"sensor {self.name}: {len(axes)} axes need as many distinct "
                                  f"channel names, got {ch!r}")
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise ValidationError(f"sensor {self.name}: mass={self.mass!r} kg must be >= 0")
        pos.flags.writeable = False
        axes.flags.writeable = False
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "channels", ch)

    @property
    def in_plane(self) -> np.ndarray:
        """Indices of the axes that are measured (not axial)."""
        return np.flatnonzero(np.abs(self.axes[:, 2]) <= _AXIAL)


@dataclass(frozen=True)
class Impact:
    """A hammer impact on a hub: point (m, hub frame) and unit direction of the force."""

    name: str
    position: np.ndarray
    direction: np.ndarray

    def __post_init__(self) -> None:
        pos = _vec3(self.position, f"impact {self.name}: position")
        d = _unit(self.direction, f"impact {self.name}: direction")
        if abs(d[2]) > _AXIAL:
            raise ValidationError(f"impact {self.name}: axial direction {d.tolist()} excites no "
                                  "virtual DOF of a planar hub")
        pos.flags.writeable = False
        d.flags.writeable = False
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "direction", d)


@dataclass(frozen=True)
class Layout:
    """Sensors and impacts on one hub."""

    sensors: tuple[Sensor, ...]
    impacts: tuple[Impact, ...]
    description: str = ""
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        s, i = tuple(self.sensors), tuple(self.impacts)
        if not s:
            raise ValidationError("layout: no sensor")
        if not i:
            raise ValidationError("layout: no impact")
        for what, names in (("sensor", [x.name for x in s]), ("impact", [x.name for x in i])):
            if len(set(names)) != len(names):
                raise ValidationError(f"layout: duplicate {what} names {names}")
        object.__setattr__(self, "sensors", s)
        object.__setattr__(self, "impacts", i)

    def channel_labels(self, hub: Hub) -> list[str]:
        """Labels of the measured (in-plane) channels, ``"A.S1.t"``, ..."""
        return [f"{hub.name}.{s.name}.{s.channels[k]}" for s in self.sensors for k in s.in_plane]

    def impact_labels(self, hub: Hub) -> list[str]:
        return [f"{hub.name}.{i.name}" for i in self.impacts]

    def channel_geometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (n_ch, 3), directions (n_ch, 3) and owning sensor index (n_ch,) of the
        measured channels."""
        pos, dirs, owner = [], [], []
        for k, s in enumerate(self.sensors):
            for a in s.in_plane:
                pos.append(s.position)
                dirs.append(s.axes[a])
                owner.append(k)
        return np.array(pos), np.array(dirs), np.array(owner, dtype=int)

    def impact_geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n_imp, 3) and unit directions (n_imp, 3)."""
        return (np.array([i.position for i in self.impacts]),
                np.array([i.direction for i in self.impacts]))

    def to_dict(self) -> dict[str, Any]:
        return {
            "description": self.description,
            "sensors": [{"name": s.name, "position_m": s.position.tolist(),
                         "axes": s.axes.tolist(), "channels": list(s.channels),
                         "mass_kg": s.mass} for s in self.sensors],
            "impacts": [{"name": i.name, "position_m": i.position.tolist(),
                         "direction": i.direction.tolist()} for i in self.impacts],
        }


def _rows(pos: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """IDM rows ``[e_x, e_y, (r x e)_z]`` for points ``pos`` (n, 3) and directions (n, 3)."""
    pos, dirs = np.atleast_2d(pos), np.atleast_2d(dirs)
    return np.column_stack([dirs[:, 0], dirs[:, 1],
                            pos[:, 0] * dirs[:, 1] - pos[:, 1] * dirs[:, 0]])


def channel_rows(pos: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Interface displacement modes ``R_u`` (n_ch, 3): channel reading = ``R_u q``, q = (x, y,
    theta) in (m, m, rad); module docstring."""
    return _rows(pos, dirs)


def impact_rows(pos: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Force modes ``R_f`` (n_imp, 3): generalised force of unit impacts = ``R_f^T f``, i.e. row
    k is ``(F_x, F_y, M_z)`` of impact k (N, N, N m per N)."""
    return _rows(pos, dirs)


def rms_radius(pos: np.ndarray) -> float:
    """RMS in-plane distance (m) of points (n, 3) to the hub axis (1 m if all lie on it)."""
    pos = np.atleast_2d(pos)
    r = float(np.sqrt(np.mean(pos[:, 0] ** 2 + pos[:, 1] ** 2)))
    return r if r > 0 else 1.0


def hub_point_matrix(pos: np.ndarray) -> np.ndarray:
    """In-plane displacement of hub points: ``P`` (n, 2, 3), ``u_point = P q`` with
    ``P = [[1, 0, -r_y], [0, 1, r_x]]``."""
    pos = np.atleast_2d(pos)
    P = np.zeros((pos.shape[0], 2, 3))
    P[:, 0, 0] = 1.0
    P[:, 1, 1] = 1.0
    P[:, 0, 2] = -pos[:, 1]
    P[:, 1, 2] = pos[:, 0]
    return P


def _polar(radius: float, angle_deg: float, z: float = 0.0) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray]:
    a = math.radians(angle_deg)
    er = np.array([math.cos(a), math.sin(a), 0.0])
    et = np.array([-math.sin(a), math.cos(a), 0.0])
    return radius * er + np.array([0.0, 0.0, z]), er, et


def ring_layout(sensors: Sequence[dict[str, Any]], impacts: Sequence[dict[str, Any]], *,
                sensor_mass: float, description: str = "") -> Layout:
    """A layout from polar descriptions (the form of ``data/vpt.toml``).

    Parameters
    ----------
    sensors : sequence of dict
        ``{"name", "angle_deg", "radius" (m), "z" (m, optional), "kind": "triaxial" |
        "uniaxial", "direction": "tangential" | "radial" (uniaxial), "mass" (kg, optional)}``.
        A triaxial sensor's axes are tangential, radial and axial (channels ``t, r, z``).
    impacts : sequence of dict
        ``{"name", "angle_deg", "radius" (m), "z" (optional), "direction": "tangential" |
        "radial" | "-tangential" | "-radial"}``.
    sensor_mass : float
        kg, default mass of each sensor.
    """
    out_s = []
    for s in sensors:
        try:
            pos, er, et = _polar(float(s["radius"]), float(s["angle_deg"]), float(s.get("z", 0.0)))
            kind = s.get("kind", "triaxial")
            mass = float(s.get("mass", sensor_mass))
            if kind == "triaxial":
                axes, ch = [et, er, [0.0, 0.0, 1.0]], ("t", "r", "z")
            elif kind == "uniaxial":
                dname = s["direction"]
                axes, ch = [_direction(dname, er, et, f"sensor {s['name']}")], (dname[0],)
            else:
                raise ValidationError(f"sensor {s.get('name')}: kind {kind!r} (triaxial or uniaxial)")
            out_s.append(Sensor(str(s["name"]), pos, np.array(axes), ch, mass))
        except KeyError as exc:
            raise ValidationError(f"sensor {s.get('name', '?')}: missing {exc.args[0]!r}") from None
    out_i = []
    for i in impacts:
        try:
            pos, er, et = _polar(float(i["radius"]), float(i["angle_deg"]), float(i.get("z", 0.0)))
            out_i.append(Impact(str(i["name"]), pos,
                                _direction(i["direction"], er, et, f"impact {i['name']}")))
        except KeyError as exc:
            raise ValidationError(f"impact {i.get('name', '?')}: missing {exc.args[0]!r}") from None
    return Layout(tuple(out_s), tuple(out_i), description)


def _direction(name: str, er: np.ndarray, et: np.ndarray, what: str) -> np.ndarray:
    table = {"tangential": et, "radial": er, "-tangential": -et, "-radial": -er}
    if name not in table:
        raise ValidationError(f"{what}: direction {name!r} (one of {', '.join(table)})")
    return table[name]
