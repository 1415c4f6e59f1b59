# The demo (vantage demo): in the eval world (seed 0) a car stands at N 2.8,
# E 31.6. Take off, go 26 m from it (N -21.6, E 22.7, 10 m up, on its
# south-south-west side, beside a hedge), look at it, and perceive it
# actively with the shipped navigation network; then fly home at 10 m and
# land there (where the perception ends may be above a tree: on 18 Dec 15:33
# the landing there met one).
# The start was chosen with the teleport evaluation's machinery for the
# detector shipped on 18 Dec ~15:40, trained on thirty-two worlds (eval world
# 0, this car, 10 m altitude, bearings every 10 degrees, radii 14-30 m,
# initial confidence 0.15-0.75; the proposal rendered: 0.61 -> 0.96), then
# flown: 0.658 -> 0.971 in one proposal, 5.1 m (18 Dec 15:35 UTC). That
# detector reads this car >= 0.9 from 240 of the 324 views, 29 read
# 0.15-0.75. The start before (28 m on this bearing, for the detector shipped
# at 10:50: 0.687 -> 0.949 flown) reads 0.89 with it in teleport and was sure
# when flown; the one before that (14 m north-north-east, for the detector
# shipped at 09:00) read 0.97 with the 10:50 one.
# target_ne_m: the car is a detection whose box contains where N 2.8, E 31.6
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [-21.63, 22.71, -10], yaw_deg: 20}
  - gimbal: {pitch_deg: -19}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [2.8, 31.6], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - goto: {ned_m: [0, 0, -10]}
  - land: {}
