"""The simulated vehicle: JSBSim F450 dynamics, a PX4-style flight controller,
and (in later modules) the MAVLink autopilot endpoint, world and camera.

``flightsim`` never imports ``perception`` or ``companion``.
"""

from .config import VehicleConfig
from .control import Setpoint
from .sim import Simulation, VehicleState

__all__ = ["Setpoint", "Simulation", "VehicleConfig", "VehicleState"]
