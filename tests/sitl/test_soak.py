"""The soak: ``vantage companion`` in watch mode for 30 minutes of sim time, with
10 % of its MAVLink datagrams lost, a camera stall every 3 minutes and pilot
overrides, against ``vantage sim`` (vantage.bench.bench_soak drives it; ``vantage
bench soak`` is the long version)."""

from __future__ import annotations

import json

import pytest

from vantage.bench.bench_soak import OVERRIDE_KINDS, REPO, run_soak


@pytest.mark.sitl
@pytest.mark.slow
def test_the_daemon_watches_30_sim_minutes_of_loss_stalls_and_overrides(tmp_path):
    """Passes when the daemon is alive at the end (and stops cleanly), its RSS grew
    < 5 %, its thread count stayed flat, and every stall and every override was
    logged by it and handled.

    RSS is compared from the first sim minute after a 5-minute warm-up to the
    last minute: the first runs allocate, once, memory every later run reuses
    (PyTorch's CPU allocator caches the detector's and the navigation network's
    buffers at their first inferences, the MP4 encoder its buffers at the first
    frame written, Python its arenas); the rest is growth. Flat threads: the
    threads that stay (the lowest count of the first and of the last two sim
    minutes) are the same, and max − min ≤ 4 — one for the setpoint streamer,
    which runs only while the daemon flies OFFBOARD, and three for the bursts of
    threads a native library starts and ends within milliseconds (seen with
    strace in the daemon; the 0.5 s sampler rarely catches one). A thread left
    behind by each run or each stall would add one each time, 30 or more here."""
    for name in ("ssd_vgg.pt", "nav_proposed.pt"):
        if not (REPO / "models" / name).exists():
            pytest.skip(f"needs the shipped models/{name}")
    r = run_soak(sim_minutes=30.0, out=tmp_path / "soak")
    print(json.dumps(r, indent=1))
    assert r["sim_minutes"] >= 30.0
    assert r["daemon_alive"], "the daemon died during the soak"
    assert r["daemon_exit_status"] == 0, "the daemon did not stop cleanly on SIGTERM"
    assert 0.08 < r["loss_measured"] < 0.12
    # memory and threads
    assert r["samples"] >= 100, "too few RSS samples after the warm-up to judge growth"
    assert r["rss"]["growth_pct"] < 5.0, r["rss"]
    # and the trend over all of it: 2 % an hour of sim (a leak of ~1.5 MB a run,
    # every camera image of every run kept, grew 4 % in 30 min at ~90 MB an hour;
    # without it the trend is ~3 MB an hour)
    assert r["rss"]["slope_mb_per_sim_h"] < 0.02 * r["rss"]["first_mb"], r["rss"]
    assert r["threads"]["last"] == r["threads"]["first"], r["threads"]
    assert r["threads"]["max"] - r["threads"]["min"] <= 4, r["threads"]
    # the daemon kept working: a run at most places the ground station took it to;
    # a run that failed (a camera stall outlasting its wait for a frame) was logged
    assert r["runs"] - r["outcomes"].get("failed", 0) >= 20, r["outcomes"]
    assert r["run_failed_events"] == r["outcomes"].get("failed", 0), r
    # overrides: every one the ground station made, the daemon logged (event and
    # log line), stood by for, and did not fight (no OFFBOARD before the pilot had
    # put the vehicle somewhere new); an offboard-loss failsafe is an override too
    n = r["overrides_sent"]
    assert n >= 15 and all(r["overrides_by_kind"].get(k, 0) >= 1 for k in OVERRIDE_KINDS), \
        r["overrides_by_kind"]
    assert r["overrides_logged"] == n, r
    assert r["overrides_logged_unmatched"] == r["failsafes"], r
    assert r["override_log_lines"] == r["standing_by_events"] == n + r["failsafes"], r
    assert r["overrides_fought"] == [], r["overrides_fought"]
    # stalls: each one made was logged with its end, and none was seen that was not
    s = r["stalls_made"]
    assert s >= 9, s
    assert r["stalls_logged"] == s, r
    assert r["stall_events"] == r["stall_resumed_events"] == r["stall_log_lines"] == s, r
