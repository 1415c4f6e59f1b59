# The demo (vantage demo): in the eval world (seed 0) a car stands at N 2.8,
# E 31.6. Take off, go 14 m from it (N 15.0, E 38.6, 10 m up, on its
# north-north-east side), look at it, and perceive it actively with the shipped
# navigation network; then land there.
# The start was chosen with the teleport evaluation's machinery for the detector
# shipped on 18 Dec (the wider one; eval world 0, this car, 10 m altitude,
# bearings every 10 degrees, radii 14-30 m, initial confidence 0.15-0.75): the
# car half behind a hedge, where the shipped network's proposal gains much in
# teleport (0.235 -> 1.0). Flown: 0.554 -> 0.976 in one proposal, 6.2 m (18 Dec
# 08:57 UTC). The car reads >= 0.9 from most of the views around it with that
# detector; from the start used until then (14 m north-north-west, 0.874 ->
# 0.993 with the detector before it) it reads 0.88 in teleport and is sure
# when flown.
# target_ne_m: the car is a detection whose box contains where N 2.8, E 31.6
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [14.97, 38.61, -10], yaw_deg: 210}
  - gimbal: {pitch_deg: -33}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [2.8, 31.6], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - land: {}
