# The default vehicle: JSBSim's F450 with Vantage's PX4-style controller.
# Every field is optional; see flightsim/vehicle/config.py for the meaning and limits.
physics_hz: 500
attitude_divisor: 2
position_divisor: 10
seed: 0
home: {lat_deg: 40.6301, lon_deg: 22.9563, alt_m: 10.0}
wind: {velocity_ned_m_s: [0.0, 0.0, 0.0], turbulence: none}
limits:
  max_horizontal_speed_m_s: 12.0
  max_climb_m_s: 3.0
  max_descent_m_s: 1.5
  max_tilt_deg: 35.0
  max_yaw_rate_deg_s: 200.0
