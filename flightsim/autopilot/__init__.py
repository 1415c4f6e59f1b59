"""The autopilot: commander (arming, modes, failsafes), navigator and mission
execution, offboard setpoints, parameters. Imports the vehicle, never the
MAVLink endpoint."""
