# Take off, go 10 m south of the car, circle it once counter-clockwise at 10 m
# (MAV_CMD_DO_ORBIT: the autopilot flies it, front and camera to the car), then
# hold where the orbit ended (the companion takes back OFFBOARD) and land.
# Flown by tests/sitl/test_mission.py in the tiny world with a car 25 m north.
name: orbit_car
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 3, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 8}
  - goto: {ned_m: [15, 0, -8], yaw_deg: 0}
  - orbit: {centre_ne_m: [25, 0], radius_m: 10, speed_m_s: 3, turns: 1,
            direction: counter-clockwise}
  - hold: {seconds: 1}
  - land: {}
