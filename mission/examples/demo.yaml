# The demo (vantage demo): in the eval world (seed 0) a saloon stands at
# N 20, E 2 behind a low wall. Take off, go 26 m south of it, look at it, and
# perceive it actively with the shipped navigation network; then land there.
# target_ne_m: the car is a detection whose box contains where N 20, E 2 projects
# (not a better-scoring false positive elsewhere in the frame).
# The fence floor (9 m) keeps every leg above the tallest obstacle (8.5 m).
name: demo
speed_m_s: 4
geofence: {radius_m: 60, min_alt_m: 9, max_alt_m: 30}
steps:
  - takeoff: {altitude_m: 10}
  - goto: {ned_m: [-6, 2, -10], yaw_deg: 0}
  - gimbal: {pitch_deg: -25}
  - hold: {seconds: 1}
  - perceive: {label: car, target_ne_m: [20, 2], threshold: 0.9, policy: proposed, rounds: 2,
               settle_s: 1.0}
  - land: {}
