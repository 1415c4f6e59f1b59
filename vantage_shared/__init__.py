"""The shared lower layer: what the simulator, the companion, perception and the
shell all speak, in one copy each, importing nothing of Vantage's own.

- ``frames``: NED/ENU/FRD frames, quaternions, geodesy;
- ``camera_model``: camera config, intrinsics, pose, projection;
- ``camera_stream``: the stamped camera-frame wire format and its UDP transport;
- ``mavlink_units``, ``px4_modes``, ``statustext``, ``mavlink_signing``,
  ``mavlink_dialect``: MAVLink helpers (units, PX4 modes and landed states,
  long STATUSTEXTs, signing keys, messages pymavlink's dialect lacks);
- ``configfile``: typed YAML config loading; ``artifacts``: atomic writes,
  sidecars, checked torch files; ``errors``; ``net``; ``cluster`` (Ray).
"""
