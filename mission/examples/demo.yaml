# The demo (vantage demo): in the eval world (seed 0) a car stands at N 2.8,
# E 31.6. Take off, go 28 m from it (N -23.5, E 22.0, 10 m up, on its
# south-south-west side, beside a hedge), look at it, and perceive it
# actively with the shipped navigation network; then land there.
# The start was chosen with the teleport evaluation's machinery for the
# detector shipped on 18 Dec, trained 20 epochs (eval world 0, this car, 10 m
# altitude, bearings every 10 degrees, radii 14-30 m, initial confidence
# 0.15-0.75; the proposal rendered: 0.61 -> 0.99), then flown: 0.687 -> 0.949
# in one proposal, 4.7 m (18 Dec 10:29 UTC; 0.671 -> 0.956 at 10:42). That
# detector reads this car >= 0.9 from 267 of the 324 views; of the five unsure
# starts flown, two read 0.899 when flown (16 m south-west), one was sure, one
# gained to 0.83 only. The start before (14 m north-north-east, for the
# detector shipped at 09:00: 0.554 -> 0.976 flown) reads 0.97 with it.
# target_ne_m: the car is a detection whose box contains where N 2.8, E 31.6
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [-23.47, 22.04, -10], yaw_deg: 20}
  - gimbal: {pitch_deg: -18}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [2.8, 31.6], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - land: {}
