"""The vehicle: JSBSim F450 dynamics, the PX4-style control cascade, the
vehicle API and its config. ``from flightsim.vehicle import Simulation`` pulls
in JSBSim but not pybullet."""

from flightsim.vehicle.config import VehicleConfig
from flightsim.vehicle.control import Setpoint
from flightsim.vehicle.sim import Simulation, VehicleState

__all__ = ["Setpoint", "Simulation", "VehicleConfig", "VehicleState"]
