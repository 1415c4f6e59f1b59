# The demo (vantage demo): in the eval world (seed 0) a car stands at N 20.0,
# E 2.0. Take off, go 20 m from it (N 1.86, E -6.50, 14 m up, on its
# south-south-west side), look at it, and perceive it actively with the
# shipped navigation network; then fly home at 10 m and land there (where the
# perception ends may be above a tree, which a landing there could meet).
# The start was chosen with the teleport evaluation's machinery for the
# two-stage detector (models/ssd_vgg.pt with its refiner), among eval world 0's
# cars within 42 m of home, bearings every 15 degrees, radii 14-34 m, 10 and
# 14 m up, initial confidence 0.15-0.75, then this car's neighbourhood every
# 5 degrees and 2 m: a view where the detector is unsure and so are its
# neighbours, so that the demo triggers. Here (bearing 205 degrees, 20 m) it
# read 0.65 and the proposal rendered reached 1.00; its neighbours read 0.80
# (18 m), 0.33 (22 m), 0.64 (200 deg) and 0.89 (210 deg), all below 0.9.
# target_ne_m: the car is a detection whose box contains where N 20.0, E 2.0
# projects (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [1.86, -6.5, -14], yaw_deg: 25}
  - gimbal: {pitch_deg: -33}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [20.0, 1.95], threshold: 0.9, policy: proposed,
               rounds: 2, settle_s: 1.0}
  - goto: {ned_m: [0, 0, -10]}
  - land: {}
