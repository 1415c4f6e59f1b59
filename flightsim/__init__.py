"""The simulated vehicle, by subsystem, as PX4 splits its modules:

- ``vehicle``: JSBSim F450 dynamics (``fdm``), the PX4-style control cascade
  (``control``), the vehicle API (``sim``), its config and the teleport vehicle;
- ``autopilot``: commander (arming, modes, failsafes), navigator and mission
  execution, offboard setpoints, parameters;
- ``mavlink``: the PX4-compatible MAVLink endpoint, its transport, the mission
  protocol and telemetry;
- ``world``: the pybullet scene, its config and meshes, ground, collisions;
- ``camera``: the camera streamer and the stream viewer;
- ``sitl`` / ``sitl_world``: the ``vantage sim`` process that puts them together.

Inside, mavlink imports autopilot imports vehicle, never the reverse; world and
camera never import the autopilot. ``flightsim`` never imports ``perception``,
``companion`` or ``mission`` (.importlinter).
"""
