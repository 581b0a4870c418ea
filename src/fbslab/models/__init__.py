"""Lumped models with labelled DOFs, their assembly, spring-mass test networks and the
two-stage spur-gear reducer."""

from .assembly import Joint, JointCase, assemble, two_node
from .lumped import LumpedModel, Modes, chunk_lines
from .networks import joined_networks, random_network, spring_network

__all__ = ["LumpedModel", "Modes", "Joint", "assemble", "two_node", "chunk_lines",
           "random_network", "spring_network", "joined_networks", "JointCase"]
