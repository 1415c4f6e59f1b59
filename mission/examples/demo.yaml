# The demo (vantage demo): in the eval world (seed 0) a car stands at N 2.8,
# E 31.6. Take off, go 14 m from it (N 16.0, E 26.8, 10 m up, on its
# north-north-west side), look at it, and perceive it actively with the shipped
# navigation network; then land there.
# The start was chosen with the teleport evaluation's machinery for the detector
# shipped on 17 Dec 21:28 (eval world 0, the cars within 35 m of home, 10 m
# altitude, bearings every 10 degrees, radii 14-30 m, initial confidence
# 0.15-0.75): one of this car's views where the shipped network's proposal
# gains much in teleport (0.45 -> 0.98). Flown, it starts higher: 0.874 ->
# 0.993 in one proposal, 5.2 m (17 Dec 21:09 UTC). From the start used until
# then (15 m north-west of the car) that detector is already sure (0.955
# flown), and nothing is left to do; a start 18 m south-west (0.42 -> 0.96 in
# teleport) flew 0.796 -> 0.796, the car half behind a hedge.
# target_ne_m: the car is a detection whose box contains where N 2.8, E 31.6
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [16.0, 26.82, -10], yaw_deg: 160}
  - gimbal: {pitch_deg: -33}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [2.8, 31.6], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - land: {}
