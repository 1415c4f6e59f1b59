# Take off, search a 30 x 30 m area north-east of home for a car (lawnmower,
# camera 60 deg down; no spacing_m, so the lanes are the camera's ground swath
# less 20 % overlap apart: about 11.8 m at 10 m altitude), perceive the car the
# search found (no target_ne_m: the search's localisation is the perceive
# step's target hint), land there.
# Flown by tests/sitl/test_mission.py in a tiny world with one red car at
# N 28, E 20, which the mission is not told.
name: search_and_perceive
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 3, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - search: {label: car, min_score: 0.5, confirm_frames: 2, pattern: lawnmower,
             centre_ne_m: [20, 10], size_m: [30, 30], overlap: 0.2, altitude_m: 10,
             gimbal_pitch_deg: -60, timeout_s: 120, on_fail: abort}
  - perceive: {label: car, threshold: 0.9, policy: proposed, rounds: 1, settle_s: 0.5}
  - land: {}
