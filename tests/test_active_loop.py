"""Phases 1-3 of companion.active against a kinematic vehicle and a scripted
confidence field: no simulator process, no network, so every branch of the loop
(outcomes, best view, rounds, budgets, geofence, pilot override) is checked in
milliseconds. The flown behaviour is tests/sitl/test_companion_active.py."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from companion.active import ActiveConfig, ActivePerception
from companion.frame_input import PosedFrame
from companion.geometry import SIZE_PRIOR_HEIGHT_M, Geofence
from companion.link import LinkTimeout
from companion.vehicle import PilotOverride
from perception.detectors.registry import Detection
from vantage_shared.camera_model import CameraPose, Intrinsics, project
from vantage_shared.camera_stream import Frame

INTR = Intrinsics.from_hfov(420, 240, math.radians(78.0))
CAR_NED = (20.0, 0.0, -SIZE_PRIOR_HEIGHT_M["car"] / 2)  # the car's centre, on the ground
START_NED = (0.0, 0.0, -10.0)  # 20 m south of it, 10 m up


class KinematicVehicle:
    """The part of companion.vehicle.Vehicle the loop uses: it flies straight at
    ``speed_m_s`` to the last goto, 0.1 s of sim time a step, and draws 100 W."""

    def __init__(self, pos=START_NED, speed_m_s: float = 5.0, override_on_goto: int | None = None):
        self.tm = SimpleNamespace(time_us=1_000_000, pos_ned_m=tuple(pos), vel_ned_m_s=(0, 0, 0),
                                  energy_consumed_j=500.0)
        self.speed = speed_m_s
        self.goal = tuple(pos)
        self.gotos, self.said, self.gimbal = [], [], []
        self.override_on_goto = override_on_goto

    def _step(self, dt_s: float) -> None:
        p, g = np.asarray(self.tm.pos_ned_m), np.asarray(self.goal)
        gap = g - p
        dist = float(np.linalg.norm(gap))
        move = min(dist, self.speed * dt_s)
        p = p + (gap / dist * move if dist > 0 else 0)
        self.tm.pos_ned_m = tuple(float(x) for x in p)
        self.tm.vel_ned_m_s = (0.0, 0.0, 0.0) if move < self.speed * dt_s else \
            tuple(float(x) for x in gap / dist * self.speed)
        self.tm.time_us += round(dt_s * 1e6)
        self.spend(dt_s)

    def spend(self, dt_s: float) -> None:
        if self.tm.energy_consumed_j is not None:  # None: no BATTERY_STATUS energy
            self.tm.energy_consumed_j += 100.0 * dt_s

    def goto(self, pos, look_at_ned_m=None):
        self.gotos.append(tuple(pos))
        if self.override_on_goto is not None and len(self.gotos) > self.override_on_goto:
            raise PilotOverride("mode changed to POSCTL by someone else")
        self.goal = tuple(pos)

    def wait_until(self, pred, timeout_s, what):
        t_end = self.tm.time_us + timeout_s * 1e6
        while not pred():
            if self.tm.time_us > t_end:
                raise LinkTimeout(what, timeout_s)
            self._step(0.1)

    def sleep_sim(self, seconds):
        for _ in range(round(seconds / 0.1)):
            self._step(0.1)

    def distance_to(self, pos):
        return math.dist(self.tm.pos_ned_m, pos)

    def set_gimbal_pitch(self, pitch_rad):
        self.gimbal.append(pitch_rad)

    def say(self, text, *severity):
        self.said.append(text)


class Video:
    """A frame at the vehicle's position and time, the camera pointed at the car."""

    def __init__(self, vehicle: KinematicVehicle):
        self.vehicle, self.frame_id = vehicle, 0

    def wait_frame(self, after_us, timeout_s):
        v = self.vehicle
        wait_us = max(0, after_us + 33_333 - v.tm.time_us)  # the next frame, 30 Hz
        v.tm.time_us += wait_us
        v.spend(wait_us / 1e6)
        self.frame_id += 1
        pose = CameraPose.look_at(v.tm.pos_ned_m, CAR_NED)
        frame = Frame(self.frame_id, v.tm.time_us, pose, INTR, np.zeros((240, 420, 3), np.uint8))
        return PosedFrame(frame, v.tm.pos_ned_m, 0.0, 0.0)


class FieldDetector:
    """Sees the car where it projects, with the box the size prior predicts, scored
    by ``field(bearing_deg, range_m)`` of the camera around the car (bearing from
    the car to the camera, clockwise from north); ``None`` from the field: unseen."""

    def __init__(self, vehicle: KinematicVehicle, field):
        self.vehicle, self.field = vehicle, field

    def detect(self, image):
        eye = self.vehicle.tm.pos_ned_m
        dn, de = eye[0] - CAR_NED[0], eye[1] - CAR_NED[1]
        score = self.field(math.degrees(math.atan2(de, dn)) % 360, math.hypot(dn, de))
        if score is None:
            return []
        pose = CameraPose.look_at(eye, CAR_NED)
        (u, v), = project(np.asarray([CAR_NED]), pose, INTR)[0]
        depth = float(np.asarray(pose.to_camera(np.asarray([CAR_NED])))[0, 2])
        h = INTR.fy * SIZE_PRIOR_HEIGHT_M["car"] / depth
        return [Detection("car", float(score), (u - h, v - h / 2, u + h, v + h / 2))]


class Fixed:
    def __init__(self, rotation_rad, translation_m):
        self.proposal = (rotation_rad, translation_m)
        self.seen = 0

    def propose(self, image):
        self.seen += 1
        return self.proposal


def run(field, policy, vehicle=None, **cfg):
    veh = vehicle or KinematicVehicle()
    events = []
    ap = ActivePerception(veh, Video(veh), FieldDetector(veh, field), policy,
                          ActiveConfig(settle_s=0.2, **cfg),
                          on_event=lambda kind, data: events.append((kind, data)))
    return ap.run(), veh, events


def east_is_better(bearing_deg, range_m):
    """Sure from the east (bearing 90), unsure from the south (180), where it starts."""
    return round(0.5 + 0.45 * math.sin(math.radians(bearing_deg)), 4)


def test_a_good_proposal_improves_and_the_best_view_is_kept():
    # from the south, a quarter turn to the west of the car... clockwise seen from
    # above is positive: from bearing 180 clockwise goes to 270 (west): worse;
    # counter-clockwise (negative) goes to 90 (east): better
    res, veh, events = run(east_is_better, Fixed(-math.pi / 2, -6.0))
    assert res.outcome == "improved"
    assert [v.name for v in res.views] == ["initial", "a1", "a2", "a3", "a4", "end"]
    confs = [v.confidence for v in res.views]
    assert res.best.confidence == max(confs) > res.initial.confidence
    assert res.best.name == "end" and res.best.confidence > 0.9
    assert confs[1:] == sorted(confs[1:])  # each point of the arc is further east
    end = np.asarray(res.views[-1].camera_pos_ned_m)
    assert math.hypot(end[0] - CAR_NED[0], end[1] - CAR_NED[1]) == pytest.approx(14.0, abs=0.8)
    assert end[1] > CAR_NED[1] + 10  # on the east side
    assert res.proposals == [(-math.pi / 2, -6.0)]
    assert len(veh.gotos) == 5 and len(veh.gimbal) == 5
    arc = sum(math.dist(a, b) for a, b in zip([START_NED, *veh.gotos], veh.gotos, strict=False))
    assert res.distance_m == pytest.approx(arc, rel=0.05)
    assert res.energy_j == pytest.approx(100.0 * res.sim_time_s, rel=0.02)
    assert res.target_ned_m == pytest.approx(CAR_NED, abs=0.3)
    kinds = [k for k, _ in events]
    assert kinds[0] == "detect" and kinds[-1] == "result" and "proposal" in kinds
    assert veh.said[0].startswith("AP: propose rot -1.57 trans -6.0")
    assert veh.said[-1] == f"AP: improved {res.initial_confidence:.2f}->" \
                           f"{res.final_confidence:.2f}"


def test_a_bad_proposal_does_not_improve_and_the_initial_view_stands():
    res, veh, _ = run(east_is_better, Fixed(+math.pi / 2, 0.0))  # to the west: worse
    assert res.outcome == "not_improved"
    assert res.best is res.initial and res.final_confidence == res.initial_confidence
    assert max(v.confidence for v in res.views[1:]) < res.initial_confidence
    assert len(veh.gotos) == 5


def test_already_confident_stops_at_phase_1_without_moving():
    policy = Fixed(-1.0, -5.0)
    res, veh, _ = run(lambda b, r: 0.95, policy)
    assert res.outcome == "already_confident"
    assert [v.name for v in res.views] == ["initial"]  # the first sure frame ends it
    assert veh.gotos == [] and policy.seen == 0


def test_phase_1_takes_the_best_of_its_frames():
    scores = iter([0.3, 0.6, 0.4])
    res, _, events = run(lambda b, r: next(scores), Fixed(0.0, 0.0))
    assert res.initial.confidence == 0.6
    assert len([d for k, d in events if k == "detect" and d["view"] == "initial"]) == 3


def test_a_target_never_seen_is_not_flown_to():
    policy = Fixed(-1.0, -5.0)
    res, veh, _ = run(lambda b, r: None, policy)
    assert res.outcome == "target_not_seen" and "no consistent car detection" in res.message
    assert veh.gotos == [] and policy.seen == 0


def test_a_proposal_that_does_not_move_stays():
    res, veh, events = run(east_is_better, Fixed(0.0, 0.0))
    assert veh.gotos == []
    assert "stayed" in res.message and res.outcome == "not_improved"
    assert any(k == "no_move" for k, _ in events)


def test_a_second_round_flies_from_where_the_first_ended():
    # a small step east each round: the first round ends below p_thres
    res, veh, _ = run(east_is_better, Fixed(-0.35, 0.0), max_rounds=3, n_intermediate=1)
    names = [v.name for v in res.views]
    assert names[:5] == ["initial", "a1", "end", "r2/a1", "r2/end"]
    assert len(res.proposals) == len(names) // 2 and len(res.proposals) >= 2
    assert res.outcome == "improved"
    # it stops at the round that made it sure, or after the last one
    assert res.best.confidence >= 0.9 or len(res.proposals) == 3
    if res.best.confidence >= 0.9:
        assert res.best is res.views[-1] or res.best.name.endswith("end")


def test_the_distance_budget_ends_the_run_at_the_point_that_spent_it():
    res, veh, _ = run(east_is_better, Fixed(-math.pi / 2, -6.0), budget_m=8.0)
    assert "distance budget 8.0 m spent" in res.message
    assert len(veh.gotos) < 5 and len(res.views) == 1 + len(veh.gotos)
    assert res.distance_m > 8.0


def test_the_time_budget_ends_the_run():
    res, veh, _ = run(east_is_better, Fixed(-math.pi / 2, -6.0), budget_s=4.0)
    assert "time budget 4.0 s spent" in res.message and len(veh.gotos) < 5


def test_waypoints_outside_the_geofence_are_clipped_into_it():
    fence = Geofence(radius_m=22.0, min_alt_m=5.0, max_alt_m=30.0)
    res, veh, events = run(east_is_better, Fixed(-math.pi / 2, +10.0), geofence=fence)
    assert res.clipped and all("clipped to the geofence" in c for c in res.clipped)
    assert all(math.hypot(n, e) <= 22.0 + 1e-6 for n, e, _ in veh.gotos)
    assert any(k == "clipped" for k, _ in events)
    assert any(s.endswith("clipped to geofence") for s in veh.said)


def test_a_pilot_override_ends_the_run_as_override():
    veh = KinematicVehicle(override_on_goto=2)
    res, _, events = run(east_is_better, Fixed(-math.pi / 2, -6.0), vehicle=veh)
    assert res.outcome == "override" and "someone else" in res.message
    assert len(veh.gotos) == 3  # the third goto met the override
    assert any(k == "pilot_override" for k, _ in events)


def test_a_leg_that_never_arrives_times_out():
    veh = KinematicVehicle(speed_m_s=0.01)
    with pytest.raises(LinkTimeout, match="arrival at a1"):
        run(east_is_better, Fixed(-math.pi / 2, -6.0), vehicle=veh, leg_timeout_s=3.0)


@pytest.mark.parametrize("bad", [dict(p_thres=0.0), dict(p_thres=1.01), dict(initial_frames=0),
                                 dict(max_rounds=0), dict(n_intermediate=-1)])
def test_a_config_out_of_range_is_refused(bad):
    with pytest.raises(ValueError):
        ActiveConfig(**bad)


def test_the_edges_of_the_config_ranges_are_accepted():
    ActiveConfig(p_thres=1.0, initial_frames=1, max_rounds=1, n_intermediate=0)


def test_a_view_exactly_at_p_thres_counts_as_confident():
    res, veh, events = run(lambda b, r: 0.9, Fixed(-1.0, -5.0))
    assert res.outcome == "already_confident" and len(res.views) == 1 and veh.gotos == []
    assert [k for k, _ in events].count("detect") == 1  # Phase 1 stopped at its first frame


def test_a_view_only_as_good_as_the_best_does_not_replace_it():
    res, veh, _ = run(lambda b, r: 0.5, Fixed(-math.pi / 2, -6.0))
    assert len(veh.gotos) == 5
    assert res.best is res.initial and res.outcome == "not_improved"


def test_the_rounds_stop_at_the_first_view_at_p_thres():
    # 0.9 exactly at the end of the first round: no second round
    ends = iter([0.5, 0.5, 0.5, 0.6, 0.9])

    def field(bearing_deg, range_m):
        return next(ends, 0.95)

    res, veh, _ = run(field, Fixed(-0.6, 0.0), max_rounds=3, n_intermediate=1, initial_frames=3)
    assert len(res.proposals) == 1 and res.best.confidence == 0.9


class ImageSeeingPolicy(Fixed):
    """Records the frame id each proposal was made from (written into the image)."""

    def __init__(self, *a):
        super().__init__(*a)
        self.frames = []

    def propose(self, image):
        self.frames.append(int(image[0, 0, 0]))
        return super().propose(image)


class NumberedVideo(Video):
    def wait_frame(self, after_us, timeout_s):
        pf = super().wait_frame(after_us, timeout_s)
        pf.frame.image[0, 0, 0] = self.frame_id % 256
        return pf


def test_each_round_proposes_from_the_view_the_last_one_ended_at():
    veh = KinematicVehicle()
    policy = ImageSeeingPolicy(-0.35, 0.0)
    ap = ActivePerception(veh, NumberedVideo(veh), FieldDetector(veh, lambda b, r: 0.3), policy,
                          ActiveConfig(settle_s=0.2, max_rounds=2, n_intermediate=1))
    res = ap.run()
    initial_best = res.views[0]
    first_end = next(v for v in res.views if v.name == "end")
    assert policy.frames == [initial_best.frame_id % 256, first_end.frame_id % 256]


def test_the_budgets_end_the_run_at_the_first_point_past_them():
    res, veh, _ = run(east_is_better, Fixed(-math.pi / 2, -6.0), budget_s=4.0)
    t0 = res.views[0].time_us - 1  # the run began before its first frame
    elapsed = [(v.time_us - t0) / 1e6 for v in res.views]
    assert elapsed[-1] > 4.0 and all(t <= 4.0 + 0.2 for t in elapsed[:-1])
    assert len(res.views) >= 2


def test_the_energy_budget_ends_the_run():
    res, veh, _ = run(east_is_better, Fixed(-math.pi / 2, -6.0), budget_j=300.0)
    assert "energy budget 300 J spent" in res.message and len(veh.gotos) < 5
    assert res.energy_j > 300.0


def test_without_battery_energy_the_budget_is_unchecked_and_said_once(caplog):
    veh = KinematicVehicle()
    veh.tm.energy_consumed_j = None
    with caplog.at_level("WARNING", logger="companion.active"):
        res, _, _ = run(east_is_better, Fixed(-math.pi / 2, -6.0), vehicle=veh, budget_j=1.0)
    assert res.energy_j is None and len(veh.gotos) == 5 and not res.message
    assert sum("energy budget not checked" in r.message for r in caplog.records) == 1


def test_a_hinted_target_not_in_view_is_not_seen():
    res, veh, _ = run(lambda b, r: None, Fixed(-1.0, -5.0), target_hint_ned_m=CAR_NED)
    assert res.outcome == "target_not_seen" and veh.gotos == []


def _frame_at(eye, look_at=CAR_NED):
    pose = CameraPose.look_at(eye, look_at)
    return PosedFrame(Frame(1, 0, pose, INTR, np.zeros((240, 420, 3), np.uint8)), eye, 0.0, 0.0)


def test_a_hint_behind_the_camera_selects_nothing():
    ap = ActivePerception(None, None, None, None,
                          ActiveConfig(target_hint_ned_m=(-30.0, 0.0, -0.75)))
    pf = _frame_at(START_NED)  # looking north at the car; the hint is behind
    full = Detection("car", 0.8, (0.0, 0.0, 419.0, 239.0))
    assert ap.select(pf, [full]) == (0.0, None)


def test_the_track_margin_is_inclusive():
    ap = ActivePerception(None, None, None, None,
                          ActiveConfig(target_hint_ned_m=CAR_NED, track_margin_px=10.0))
    pf = _frame_at(START_NED)
    (u, v), = project(np.asarray([CAR_NED]), pf.frame.pose, INTR)[0]
    left = Detection("car", 0.7, (u + 10.0, v - 5, u + 40.0, v + 5))  # edge 10 px right
    assert ap.select(pf, [left]) == (0.7, left.box_xyxy)
    below = Detection("car", 0.7, (u - 5, v + 10.0, u + 5, v + 30.0))  # edge 10 px below
    assert ap.select(pf, [below]) == (0.7, below.box_xyxy)
    too_far = Detection("car", 0.7, (u + 10.5, v - 5, u + 40.0, v + 5))
    assert ap.select(pf, [too_far]) == (0.0, None)


def test_the_size_prior_follows_the_label():
    assert ActivePerception(None, None, None, None, ActiveConfig(label="person")).height_m == 1.75
    assert ActivePerception(None, None, None, None, ActiveConfig(label="kite")).height_m == 1.5


def test_a_result_without_views_reads_zero_and_its_summary_rounds():
    from companion.active import ActiveResult, View

    empty = ActiveResult("car", "override", None, None)
    assert empty.initial_confidence == 0.0 and empty.final_confidence == 0.0
    assert empty.summary()["best_view"] is None
    view = View("a1", 0.123456, None, (1.23456, 2.0, -3.0), 0.0, 5, 1)
    res = ActiveResult("car", "improved", view, view, views=[view],
                       proposals=[(0.123456, -4.5678)], target_ned_m=(20.004, 1.0, -0.756),
                       distance_m=12.345, sim_time_s=6.789, energy_j=99.96)
    s = res.summary()
    assert s["initial_confidence"] == 0.1235 and s["final_confidence"] == 0.1235
    assert s["best_pos_ned_m"] == [1.23, 2.0, -3.0] and s["target_ned_m"] == [20.0, 1.0, -0.76]
    assert s["proposals"] == [[0.123, -4.57]]
    assert (s["distance_m"], s["sim_time_s"], s["energy_j"]) == (12.3, 6.8, 100.0)
