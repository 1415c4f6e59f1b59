"""The PX4-compatible MAVLink endpoint of ``vantage sim``: transport (UDP links,
signing, tlog), the endpoint's message handlers, the mission protocol and the
telemetry it streams."""
