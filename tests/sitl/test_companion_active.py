"""The companion against ``vantage sim --world`` (a subprocess): take off, Phase 1-3
with a deterministic policy — the vehicle visits a1..a4 and the end, the best
confidence is recorded — then a ground-station mode change makes it yield.

The detector here is a TEST DOUBLE (companionkit.RedCarDetector): it finds the red
car by its colour in the streamed image and scores it by its width in pixels
(closer = more confident), so confidence is a real function of what the camera sees."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from companionkit import CAR_NE, CompanionRig, FixedPolicy, RedCarDetector, ask_until
from pymavlink import mavutil

from companion.active import ActiveConfig, ActivePerception
from companion.geometry import Geofence


class SquashedBoxes(RedCarDetector):
    """TEST DOUBLE: the red car's box at a quarter of its height (fails the size prior)."""

    def detect_batch(self, images):
        out = []
        for dets in super().detect_batch(images):
            out.append([])
            for d in dets:
                x1, y1, x2, y2 = d.box_xyxy
                cy, h = (y1 + y2) / 2, (y2 - y1) / 8
                out[-1].append(type(d)(d.label, d.score, (x1, cy - h, x2, cy + h)))
        return out


@pytest.mark.sitl
def test_phase3_visits_a1_to_a4_and_the_end_and_keeps_the_best(tmp_path):
    rig = CompanionRig(tmp_path)
    gcs = None
    try:
        veh, video = rig.vehicle, rig.video
        veh.wait_connected(30.0)
        veh.takeoff(8.0)
        policy = FixedPolicy(0.5, -8.0)
        cfg = ActiveConfig(label="car", settle_s=0.5, arrive_tol_m=0.8, point_gimbal=True,
                           geofence=Geofence(radius_m=60.0, min_alt_m=3.0, max_alt_m=30.0))
        events = []
        ap = ActivePerception(veh, video, RedCarDetector(), policy, cfg,
                              on_event=lambda k, d: events.append((k, d)))
        res = ap.run()
        print(res.summary())
        assert res.outcome in ("improved", "not_improved"), res.summary()
        assert policy.images == 1
        names = [v.name for v in res.views]
        assert names == ["initial", "a1", "a2", "a3", "a4", "end"]
        # the camera was at each waypoint when it detected (frames joined to the pose)
        for v, wp in zip(res.views[1:], res.waypoints, strict=True):
            assert v.name == wp.name
            assert math.dist(v.camera_pos_ned_m[:2], wp.pos_ned_m[:2]) < 1.5, (v, wp)
        # localised near the true car (centre at half its height)
        assert math.dist(res.target_ned_m[:2], CAR_NE) < 2.5, res.target_ned_m
        # the path: bearing from the car rotated +0.5 rad (clockwise), radius 25 -> 17
        end = res.waypoints[-1]
        assert end.radius_m == pytest.approx(17.0, abs=1.5)
        # the best view is the most confident of all, and approaching made it better
        assert res.best.confidence == max(v.confidence for v in res.views)
        assert res.initial_confidence < 0.9
        assert res.final_confidence > res.initial_confidence
        assert res.outcome == "improved"
        assert res.best.image is not None and res.best.image.shape == (240, 420, 3)
        assert [k for k, _ in events].count("detect") >= 6

        # a proposal that does not move (the static policy's): the vehicle stays, and
        # the initial view stands (hovering and looking again is no improvement)
        here = veh.tm.pos_ned_m
        res = ActivePerception(veh, video, RedCarDetector(), FixedPolicy(0.0, 0.0), cfg).run()
        assert [v.name for v in res.views] == ["initial"] and res.outcome == "not_improved"
        assert "stayed" in res.message and math.dist(veh.tm.pos_ned_m, here) < 0.5

        # a box that does not fit the size prior (here: a quarter of its height) is not
        # localised; with the mission's position of the target as a hint, it still flies
        events.clear()
        cfg_hint = ActiveConfig(label="car", settle_s=0.5, arrive_tol_m=0.8,
                                target_hint_ned_m=(*CAR_NE, -0.75), n_intermediate=1,
                                geofence=cfg.geofence)
        res = ActivePerception(veh, video, SquashedBoxes(), FixedPolicy(0.2, 0.0), cfg_hint,
                               on_event=lambda k, d: events.append((k, d))).run()
        assert "localised_by_hint" in [k for k, _ in events], res.summary()
        assert [v.name for v in res.views] == ["initial", "a1", "end"], res.summary()

        # an energy budget (BATTERY_STATUS.energy_consumed): a hovering F450 draws
        # ~200 W, so 50 J is spent before a1 is reached; the run ends after it
        assert veh.request_rate("BATTERY_STATUS", 5.0)
        veh.wait_until(lambda: veh.tm.energy_consumed_j is not None, 5.0, "BATTERY_STATUS")
        res = ActivePerception(veh, video, RedCarDetector(), FixedPolicy(-0.3, 0.0),
                               replace(cfg, budget_j=50.0)).run()
        assert [v.name for v in res.views] == ["initial", "a1"], res.summary()
        assert "energy budget 50 J spent" in res.message and res.energy_j > 50, res.summary()

        # a ground station switches to Hold: the companion yields
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.gcs_port}", source_system=255,
                                         source_component=190, dialect="common")
        assert veh.tm.mode == "OFFBOARD"
        assert ask_until(veh, lambda: gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0,
                                                                 0, 0),
                         lambda: veh.override is not None, "the override", tries=20), \
            "the companion did not notice the ground station's Hold"
        assert not veh.streamer.running
    finally:
        if gcs is not None:
            gcs.close()
        print(rig.close())


@pytest.mark.sitl
def test_watch_mode_triggers_on_an_unsure_target_while_holding(tmp_path):
    import threading

    from companionkit import start_sim, stop_proc

    from vantage.daemon import Session, watch

    # the companion's sockets first, on ports the OS picks; the sim sends to them
    session = Session("udpin:127.0.0.1:0", 0)
    proc = None
    try:
        proc, _, _ = start_sim(tmp_path, session.video.port, session.link.udp_port)
        veh = session.vehicle
        veh.wait_connected(30.0)
        veh.takeoff(8.0)  # PX4 holds after take-off
        veh.wait_until(lambda: veh.tm.mode == "HOLD" and veh.tm.landed_state == "IN_AIR",
                       10.0, "hold in the air")
        cfg = ActiveConfig(label="car", settle_s=0.3, n_intermediate=1)
        stamps = []  # sim time of every frame the companion took
        wait_frame = session.video.wait_frame

        def recording(after_us, timeout_s=2.0):
            pf = wait_frame(after_us, timeout_s)
            stamps.append(pf.time_us)
            return pf

        session.video.wait_frame = recording
        results = watch(session, RedCarDetector(), FixedPolicy(0.0, -6.0), cfg, None,
                        threading.Event(), trigger_frames=3, max_runs=1, detect_hz=5.0)
        (res,) = results
        # watching at 5 Hz of the 30 Hz camera: the three unsure detections that
        # triggered were >= 0.2 s of sim time apart
        assert len(stamps) >= 3 and all(b - a >= 200_000 for a, b in
                                        zip(stamps[:2], stamps[1:3], strict=True)), stamps[:3]
        assert [v.name for v in res.views] == ["initial", "a1", "end"]
        assert res.final_confidence > res.initial_confidence
        assert veh.tm.mode == "OFFBOARD"  # holding at the best end point, still streaming
    finally:
        session.close()
        if proc is not None:
            print(stop_proc(proc))
