"""The VPT bench parameters: hubs, layouts and default errors from ``data/vpt.toml``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ConfigError, ValidationError
from ..virtual import RelativeRMSNoise
from .bench import BenchErrors
from .geometry import Hub, Layout, ring_layout

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = ["VPTSetup", "load_setup", "errors_from_table"]


@dataclass(frozen=True)
class VPTSetup:
    """Hubs, nominal layouts and default bench errors.

    Attributes
    ----------
    hubs : dict of str to Hub
    layouts : dict of str to Layout
    errors : BenchErrors
    decouple_sensor_mass : bool
    source : str
        Where the parameters came from.
    benches : dict of str to BenchErrors
        Other named benches of the file (``[benches.NAME]``: overrides of ``[errors]``), e.g.
        ``"issue"``, the issue's 0.5 mm / 1 deg bench; compared in the error budget.
    """

    hubs: dict[str, Hub]
    layouts: dict[str, Layout]
    errors: BenchErrors
    decouple_sensor_mass: bool
    source: str
    benches: dict[str, BenchErrors] = field(default_factory=dict)


def errors_from_table(t: Mapping[str, Any], source: str = "[errors]") -> BenchErrors:
    """BenchErrors from a table shaped like ``[errors]`` of ``data/vpt.toml``."""
    known = {"noise_level", "sensor_position_std", "sensor_orientation_std_deg",
             "impact_position_std", "impact_direction_std_deg", "mass_loading",
             "flexibility_hz", "flexibility_scatter", "decouple_sensor_mass"}
    for k in t:
        if k not in known:
            raise ConfigError(f"{source}: unknown key {k!r} (known: {', '.join(sorted(known))})")
    try:
        level = float(t.get("noise_level", 0.0))
        flex = t.get("flexibility_hz")
        return BenchErrors(
            noise=RelativeRMSNoise(level) if level > 0 else None,
            sensor_position_std=t.get("sensor_position_std", 0.0),
            sensor_orientation_std=math.radians(float(t.get("sensor_orientation_std_deg", 0.0))),
            impact_position_std=t.get("impact_position_std", 0.0),
            impact_direction_std=math.radians(float(t.get("impact_direction_std_deg", 0.0))),
            mass_loading=bool(t.get("mass_loading", False)),
            flexibility_hz=None if flex in (None, 0, 0.0, False) else flex,
            flexibility_scatter=t.get("flexibility_scatter", 0.0),
        )
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_setup(path: str | Path | None = None,
               errors: Mapping[str, Any] | None = None) -> VPTSetup:
    """The VPT parameters: the embedded default ``data/vpt.toml`` or a TOML file of that form.

    Parameters
    ----------
    path : path, optional
        A TOML file shaped like ``data/vpt.toml``.
    errors : mapping, optional
        Keys of its ``[errors]`` table to override (e.g. ``{"noise_level": 0.0}``), such as a
        ``[vpt.errors]`` table of the main job's configuration.

    Raises
    ------
    ConfigError
        naming the file and the missing or invalid value.
    """
    if path is None:
        text = resources.files("fbslab").joinpath("data/vpt.toml").read_text("utf-8")
        source = "embedded default data/vpt.toml"
    else:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: no such VPT parameter file")
        text, source = p.read_text("utf-8"), str(p)
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML ({exc})") from None
    try:
        mass = float(cfg["sensor"]["mass"])
        hubs, layouts = {}, {}
        for name, h in cfg["hub"].items():
            hubs[name] = Hub(name, tuple(h["dofs"]), float(h["radius"]))
            lay = cfg["layout"][name]
            layouts[name] = ring_layout(lay["sensors"], lay["impacts"], sensor_mass=mass,
                                        description=lay.get("description", ""))
        et = {**cfg.get("errors", {}), **dict(errors or {})}
        decouple = bool(et.get("decouple_sensor_mass", True))
        errors = errors_from_table(et, f"{source} [errors]")
        benches = {}
        for name, tb in cfg.get("benches", {}).items():
            if not isinstance(tb, Mapping):
                raise ConfigError(f"{source}: [benches.{name}] must be a table")
            benches[name] = errors_from_table({**cfg.get("errors", {}), **tb},
                                              f"{source} [benches.{name}]")
    except KeyError as exc:
        raise ConfigError(f"{source}: missing {exc.args[0]!r}") from None
    except ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return VPTSetup(hubs, layouts, errors, decouple, source, benches)
