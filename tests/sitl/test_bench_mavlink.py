import pytest

from vantage.bench.bench_sim import mavlink_rtf

pytestmark = pytest.mark.sitl


def test_rtf_mavlink_streams_to_a_client_process():
    r = mavlink_rtf(4.0, 500)
    assert r["mavlink_sim_s"] == pytest.approx(4.0, abs=0.011)
    # PX4 onboard (API) + normal (GCS) rates: about 366 messages per sim second
    assert 330 < r["mavlink_msgs_per_sim_s"] < 400
    assert r["client_received"] > 0.9 * 4.0 * 330
    assert r["rtf_mavlink"] > 1.0
