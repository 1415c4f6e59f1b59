"""companion.geometry: localisation from a known box and pose, proposal waypoints,
geofence clipping."""

import math

import numpy as np
import pytest

from companion.geometry import (
    Geofence,
    TargetFix,
    TargetTrack,
    localise,
    look_angles,
    proposal_waypoints,
)
from vantage_shared.camera_model import CameraPose, Intrinsics, project

INTR = Intrinsics.from_hfov(420, 240, math.radians(78))


def box_of(center_ned, size_lwh, pose):
    """The image box of an axis-aligned 3D box (corners projected)."""
    length, w, h = size_lwh
    c = np.asarray(center_ned)
    corners = np.array([c + [sx * length / 2, sy * w / 2, sz * h / 2]
                        for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    uv, depth = project(corners, pose, INTR)
    assert (depth > 0).all()
    return (*uv.min(0), *uv.max(0))


@pytest.mark.parametrize("eye", [(-20.0, 5.0, -10.0), (8.0, -15.0, -6.0), (0.0, 30.0, -20.0)])
def test_localise_recovers_a_known_target(eye):
    target = (3.0, 4.0, -0.75)  # a 1.5 m tall car's centre, on the ground
    pose = CameraPose.look_at(eye, target)
    box = box_of(target, (0.5, 0.5, 1.5), pose)
    fix = localise(box, pose, INTR, height_m=1.5)
    assert fix is not None
    horiz = math.dist(eye[:2], target[:2])
    # a thin box: the box centre is the target's centre; error well under 1 % of range
    assert math.dist(fix.pos_ned_m, target) < 0.01 * horiz + 0.05
    assert fix.consistent and 0.6 < fix.size_ratio < 1.6
    assert fix.range_m == pytest.approx(math.dist(eye, target), rel=0.02)


def test_localise_flags_a_box_too_big_for_the_size_prior():
    target = (0.0, 0.0, -0.75)
    pose = CameraPose.look_at((-20.0, 0.0, -10.0), target)
    x1, y1, x2, y2 = box_of(target, (0.5, 0.5, 1.5), pose)
    cy, half = (y1 + y2) / 2, 4 * (y2 - y1) / 2  # 4x too tall for a 1.5 m object
    fix = localise((x1, cy - half, x2, cy + half), pose, INTR, height_m=1.5)
    assert fix is not None and not fix.consistent and fix.size_ratio > 2.5


def test_localise_returns_none_above_the_horizon_and_rejects_bad_boxes():
    pose = CameraPose.from_gimbal((0.0, 0.0, -10.0), 0.0, math.radians(5.0))  # looking up
    assert localise((200, 100, 220, 120), pose, INTR, 1.5) is None
    with pytest.raises(ValueError, match="x1 < x2"):
        localise((220, 100, 200, 120), pose, INTR, 1.5)


def test_track_rejects_outliers_and_smooths():
    tr = TargetTrack(window=5, gate_m=3.0)
    for dx in (0.1, -0.2, 0.0, 0.15):
        assert tr.add(TargetFix((10 + dx, 5.0, -0.75), 20.0, 1.0, True))
    assert not tr.add(TargetFix((30.0, 5.0, -0.75), 20.0, 1.0, True))  # a jump
    assert not tr.add(TargetFix((10.0, 5.0, -0.75), 20.0, 5.0, False))  # size-inconsistent
    assert tr.rejected == 2
    assert math.dist(tr.estimate, (10.05, 5.0, -0.75)) < 0.1


def test_proposal_waypoints_arc_then_radial():
    target = (0.0, 0.0, -0.75)
    cam = (-20.0, 0.0, -10.0)  # south of the target: bearing pi
    wps = proposal_waypoints(target, cam, rotation_rad=math.pi / 2, translation_m=-10.0)
    assert [w.name for w in wps] == ["a1", "a2", "a3", "a4", "end"]
    # + rotation = clockwise seen from above: from south towards west (bearing -pi/2)
    end = wps[-1]
    assert end.pos_ned_m == pytest.approx((0.0, -10.0, -10.0), abs=1e-6)
    assert end.radius_m == pytest.approx(10.0)
    # arc first at radius 20 (length 31.4 m), then the 10 m radial leg: 41.4 m in 5 steps
    radii = [w.radius_m for w in wps]
    assert radii[:3] == pytest.approx([20.0, 20.0, 20.0])
    assert radii[3] < 20.0 and radii[4] == pytest.approx(10.0)
    for w in wps:
        assert w.pos_ned_m[2] == -10.0  # altitude kept
        yaw, pitch = look_angles(w.pos_ned_m, target)
        assert w.yaw_rad == pytest.approx(yaw) and w.gimbal_pitch_rad == pytest.approx(pitch)
        assert pitch < 0  # looking down at the target
    # every step has the same flight length (41.4 / 5 m): arc steps measured along the arc
    a1 = wps[0]
    arc = 20.0 * abs(math.remainder(a1.angle_rad - math.pi, 2 * math.pi))
    assert arc == pytest.approx((20.0 * math.pi / 2 + 10.0) / 5, rel=1e-6)


def test_proposal_waypoints_reject_nan_and_a_camera_over_the_target():
    with pytest.raises(ValueError, match="rotation_rad"):
        proposal_waypoints((0, 0, 0), (-10, 0, -5), math.nan, 0.0)
    with pytest.raises(ValueError, match="above the target"):
        proposal_waypoints((0, 0, 0), (0.1, 0, -5), 0.5, 0.0)


def test_geofence_clips_and_says_why():
    fence = Geofence(radius_m=50.0, min_alt_m=5.0, max_alt_m=30.0)
    assert fence.clip((10.0, 10.0, -10.0)) == ((10.0, 10.0, -10.0), [])
    (n, e, d), why = fence.clip((60.0, 80.0, -2.0))
    assert math.hypot(n, e) == pytest.approx(50.0) and n / e == pytest.approx(0.75)
    assert d == -5.0
    assert len(why) == 2 and "100.0 m > fence 50.0 m" in why[0] and "2.0 m < 5.0 m" in why[1]
    (_, _, d), why = fence.clip((0.0, 0.0, -45.0))
    assert d == -30.0 and "45.0 m > 30.0 m" in why[0]
    with pytest.raises(ValueError):
        Geofence(radius_m=10, min_alt_m=20, max_alt_m=10)


def test_target_hint_picks_the_detection_where_the_target_projects():
    from companion.active import ActiveConfig, ActivePerception
    from companion.frame_input import PosedFrame
    from perception.detectors.registry import Detection
    from vantage_shared.camera_stream import Frame

    hint = (20.0, 2.0, -0.75)
    pose = CameraPose.look_at((2.0, 2.0, -10.0), hint)
    (u, v), = project(np.asarray([hint]), pose, INTR)[0]
    img = np.zeros((240, 420, 3), np.uint8)
    pf = PosedFrame(Frame(0, 0, pose, INTR, img), None, None, 0.0)
    near = Detection("car", 0.3, (u - 10, v - 5, u + 10, v + 5))
    elsewhere = Detection("car", 0.8, (395.0, 80.0, 419.0, 100.0))  # a false positive
    ap = ActivePerception(None, None, None, None, ActiveConfig(target_hint_ned_m=hint))
    assert ap.select(pf, [elsewhere, near]) == (0.3, near.box_xyxy)
    # no hint: the best-scoring one
    ap = ActivePerception(None, None, None, None, ActiveConfig())
    assert ap.select(pf, [elsewhere, near]) == (0.8, elsewhere.box_xyxy)
    # a hint with nothing near it: the target is not seen
    far_hint = ActiveConfig(target_hint_ned_m=(20.0, -12.0, -0.75))
    assert ActivePerception(None, None, None, None, far_hint).select(pf, [near]) == (0.0, None)
    # scored 0 (an isotonic calibration maps the lowest raw scores there): not seen,
    # or a flown episode would start at 0 (Episode refuses it)
    ap = ActivePerception(None, None, None, None, ActiveConfig(target_hint_ned_m=hint))
    zero = Detection("car", 0.0, near.box_xyxy)
    assert ap.select(pf, [zero]) == (0.0, None)
    assert ap.select(pf, [zero, elsewhere]) == (0.0, None)


@pytest.mark.parametrize("pitch_deg", [90.0, 75.0, 60.0, 45.0, 20.0, 0.0])
def test_ground_swath_is_the_bottom_rows_width_on_the_ground(pitch_deg):
    from companion.geometry import ground_swath_m, pixel_ray_ned

    intr = Intrinsics.from_hfov(420, 240, math.radians(78.0))
    h = 12.0
    pose = CameraPose.from_gimbal((0.0, 0.0, -h), 0.3, -math.radians(pitch_deg))

    def ground(u, v):  # where the ray through pixel (u, v) meets d = 0
        ray = pixel_ray_ned(pose, intr, u, v)
        return np.asarray(pose.pos_ned_m) + (h / ray[2]) * ray

    # the bottom row's ends, cast through the camera model itself
    left, right = ground(0.0, intr.height), ground(intr.width, intr.height)
    swath = ground_swath_m(h, math.radians(pitch_deg), intr)
    assert swath == pytest.approx(float(np.linalg.norm(right - left)), rel=1e-6)
    # no row of the image is narrower on the ground
    for v in np.linspace(intr.height * 0.6, intr.height, 5):
        assert np.linalg.norm(ground(intr.width, v) - ground(0.0, v)) >= swath - 1e-6


def test_ground_swath_at_nadir_and_bad_input():
    from companion.geometry import ground_swath_m

    intr = Intrinsics.from_hfov(420, 240, math.radians(90.0))
    assert ground_swath_m(10.0, math.pi / 2, intr) == pytest.approx(20.0)  # 2 h tan 45°
    with pytest.raises(ValueError, match="altitude_m"):
        ground_swath_m(0.0, 1.0, intr)
    with pytest.raises(ValueError, match="pitch_down_rad"):
        ground_swath_m(10.0, -0.1, intr)
