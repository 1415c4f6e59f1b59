from flightsim import Setpoint, Simulation, VehicleConfig


def test_takeoff_reaches_altitude():
    sim = Simulation(VehicleConfig())
    sim.arm()
    sim.set_setpoint(Setpoint.position(0.0, 0.0, -5.0))
    sim.run_for(8.0)
    assert abs(sim.state().pos_ned_m[2] + 5.0) < 0.2
