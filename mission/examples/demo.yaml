# The demo (vantage demo): in the eval world (seed 0) a car stands at N 2.8,
# E 31.6. Take off, go 16 m from it (N -11.1, E 23.6, 10 m up, on its
# south-south-west side), look at it, and perceive it actively with the
# shipped navigation network; then fly home at 10 m and land there (where the
# perception ends may be above a tree: on 18 Dec 15:33 the landing there met
# one).
# The start was chosen with the teleport evaluation's machinery for the
# detector shipped on 18 Dec ~19:00, trained on 128 worlds (eval world 0, this
# car, 10 m altitude, bearings every 10 degrees, radii 14-30 m, initial
# confidence 0.15-0.75; the proposal rendered: 0.49 -> 0.96; its neighbours
# 10 degrees either side at 16 m read 0.38 and 0.50), then flown: 0.832 ->
# 1.000 in one proposal, 6.3 m (18 Dec 18:17 UTC). That detector reads this
# car >= 0.9 from 279 of the 324 views (the one before: 240), 25 read
# 0.15-0.75. The start before (26 m on a bearing of 200 degrees, for the
# detector shipped at 15:40: 0.61 -> 0.96) reads 0.905 with it.
# target_ne_m: the car is a detection whose box contains where N 2.8, E 31.6
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [-11.06, 23.6, -10], yaw_deg: 30}
  - gimbal: {pitch_deg: -29}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [2.8, 31.6], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - goto: {ned_m: [0, 0, -10]}
  - land: {}
