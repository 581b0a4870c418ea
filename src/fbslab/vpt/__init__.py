"""Virtual point transformation: hub rotations reconstructed from translational sensors and
hammer impacts, as on a real bench (issue 13).

* :mod:`.geometry` -- hubs, sensors, impacts, layouts; the interface displacement modes;
* :mod:`.bench` -- the bench's errors (noise, geometry, sensor mass, local flexibility);
* :mod:`.transform` -- the weighted reduction, consistency indicators, sensor-mass decoupling,
  the sensor mounts' correction;
* :mod:`.measure` -- :func:`measure_interface`, the drop-in for :func:`fbslab.virtual.measure`;
* :mod:`.setup` -- the parameters of ``data/vpt.toml``;
* :mod:`.budget` -- the error budget and the geometric uncertainty of the joint, cheap enough
  for ``fbslab run``.
"""

from .bench import SOURCES, BenchErrors, bench_model, perturb_layout
from .geometry import VIRTUAL_DOFS, Hub, Impact, Layout, Sensor, channel_rows, impact_rows, ring_layout
from .measure import VPTResult, measure_interface, reconstruct
from .setup import VPTSetup, errors_from_table, load_setup
from .transform import (
    Consistency,
    Reduction,
    consistency,
    consistency_threshold,
    decouple_mass,
    mount_mass_matrix,
    mount_transmissibility,
    propagate_variance,
    reduction,
    sensor_mass_matrix,
)

__all__ = [
    "SOURCES", "BenchErrors", "bench_model", "perturb_layout",
    "VIRTUAL_DOFS", "Hub", "Impact", "Layout", "Sensor", "channel_rows", "impact_rows",
    "ring_layout",
    "VPTResult", "measure_interface", "reconstruct",
    "VPTSetup", "errors_from_table", "load_setup",
    "Consistency", "Reduction", "consistency", "consistency_threshold", "decouple_mass",
    "propagate_variance", "reduction", "sensor_mass_matrix", "mount_transmissibility",
    "mount_mass_matrix",
]
