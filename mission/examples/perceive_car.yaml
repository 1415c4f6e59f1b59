# Take off, face north from home, perceive the car ahead actively, land.
# Flown by tests/sitl/test_mission.py in a tiny world with a car 25 m north.
name: perceive_car
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 3, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 8}
  - goto: {ned_m: [0, 0, -8], yaw_deg: 0}
  - gimbal: {pitch_deg: -20}
  - hold: {seconds: 1}
  - perceive: {label: car, threshold: 0.9, policy: proposed, rounds: 1, settle_s: 0.5}
  - land: {}
