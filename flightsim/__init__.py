"""The simulated vehicle: JSBSim F450 dynamics, a PX4-style flight controller,
the pybullet world (``world``, ``worldconfig``, ``meshes``, ``ground``), the
camera (``camera``), its stream (``stream``, ``video``, ``viewer``), collisions
(``collision``), the teleport vehicle (``teleport``), and (to come) the MAVLink
autopilot endpoint. Import those modules directly; this package imports only
the vehicle, so ``import flightsim`` stays free of pybullet.

``flightsim`` never imports ``perception`` or ``companion``.
"""

from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import Simulation, VehicleState

__all__ = ["Setpoint", "Simulation", "VehicleConfig", "VehicleState"]
