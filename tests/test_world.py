import hashlib
import math

import numpy as np
import pybullet as pb
import pytest
from worldkit import tiny_world_config

from flightsim.world.ground import GroundTexture
from flightsim.world.scene import World, layout
from flightsim.world.world_config import load_world_config
from vantage_shared.camera_model import CameraPose, Intrinsics, project
from vantage_shared.configfile import ConfigError
from vantage_shared.frames import ned_to_enu, quat_to_matrix

CAR = {"kind": "car", "style": "saloon", "pos_ne_m": [10.0, 0.0], "yaw_deg": 90.0,
       "color": [0.8, 0.1, 0.1]}


@pytest.fixture(scope="module")
def car_world():
    with World(tiny_world_config([CAR]), seed=3) as w:
        yield w


def _marker(world, pos_ned, radius=0.08):
    vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=(1, 0, 1, 1),
                               physicsClientId=world.client)
    return pb.createMultiBody(0, -1, vis, ned_to_enu(pos_ned), physicsClientId=world.client)


def test_pinhole_projection_formula():
    intr = Intrinsics.from_hfov(420, 240, math.radians(90))
    assert intr.fx == pytest.approx(210.0)
    pose = CameraPose.from_gimbal((0, 0, -10), yaw_rad=0.0, pitch_rad=0.0)  # looking north
    pts = np.array([[20.0, 0, -10], [20.0, 20.0, -10], [20.0, 0, 0]])
    uv, z = project(pts, pose, intr)
    assert np.allclose(z, 20.0)
    assert np.allclose(uv[0], (210, 120))  # on the axis: the principal point
    assert np.allclose(uv[1], (420, 120))  # 45° right: the right image edge
    assert np.allclose(uv[2], (210, 120 + 210 * 10 / 20))  # below the horizon: lower in image


@pytest.mark.parametrize("pitch_deg", [-30.0, -75.0])
def test_rendered_points_land_where_projected(car_world, pitch_deg):
    pose = CameraPose.from_gimbal((-5.0, 3.0, -6.0), math.radians(20), math.radians(pitch_deg))
    intr = car_world.intrinsics
    r = np.array(quat_to_matrix(pose.q_ned_cam))
    points = [np.asarray(pose.pos_ned_m) + r @ np.array(c) for c in
              [(0.0, 0.0, 8.0), (2.5, -1.0, 8.0), (-3.0, 1.5, 7.0)]]
    bodies = [_marker(car_world, p, radius=0.25) for p in points]
    try:
        shot = car_world.render(pose, ground_truth=False)
        uv, _ = project(np.array(points), pose, intr)
        vv, uu = np.mgrid[0:intr.height, 0:intr.width] + 0.5
        for body, expect in zip(bodies, uv, strict=True):
            mask = shot.segmentation == body
            assert mask.sum() > 10
            centroid = (uu[mask].mean(), vv[mask].mean())
            # 0.35 px: a sphere off-axis images to an ellipse whose centroid shifts outward
            assert np.allclose(centroid, expect, atol=0.35), (centroid, expect)
    finally:
        for b in bodies:
            pb.removeBody(b, physicsClientId=car_world.client)


def test_ground_truth_box_matches_mask_and_3d_box(car_world):
    target = car_world.targets[0]
    assert target.cls == "car"
    pose = CameraPose.look_at((0.0, -4.0, -5.0), target.center_ned_m)
    shot = car_world.render(pose)
    (truth,) = shot.targets
    mask = shot.segmentation == target.body_id
    rows, cols = np.nonzero(mask)
    assert truth.bbox_xyxy == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    assert truth.visible_pixels == mask.sum() > 500
    # nothing hides it: the ghost render of the car alone covers the same pixels
    assert truth.full_bbox_xyxy == truth.bbox_xyxy
    assert truth.visible_fraction == pytest.approx(1.0, abs=0.002)
    assert not truth.truncated and truth.in_frame_fraction == 1.0
    # the visible box lies inside the projection of the 3D box
    uv, _ = project(target.corners_ned(), pose, shot.intrinsics)
    x1, y1, x2, y2 = truth.bbox_xyxy
    assert uv[:, 0].min() - 1 <= x1 and x2 <= uv[:, 0].max() + 1
    assert uv[:, 1].min() - 1 <= y1 and y2 <= uv[:, 1].max() + 1
    # the 3D box is a car's: ~4.7 m long, along the heading (east)
    assert 4.3 < target.size_m[0] < 5.3 and 1.3 < target.size_m[2] < 1.6
    assert abs(target.yaw_rad - math.pi / 2) < 1e-9
    # the image shows red paint where the mask says "car"
    assert shot.image[mask][:, 0].mean() > 1.5 * shot.image[mask][:, 2].mean()


def test_target_cut_by_the_image_border_is_truncated_not_occluded(car_world):
    target = car_world.targets[0]
    c = target.center_ned_m
    # look 25° to the left of the car from 6 m: it sits across the right border
    eye = (c[0] - 6.0, c[1], -1.5)
    yaw = math.radians(-25)
    pose = CameraPose.from_gimbal(eye, yaw, 0.0)
    (truth,) = car_world.render(pose).targets
    assert truth.truncated and truth.bbox_xyxy[2] == 420
    assert truth.visible_fraction == pytest.approx(1.0, abs=0.002)
    # the share of the whole car inside the frame, against the same pinhole with
    # a sensor wide enough to hold all of it
    intr, pad = car_world.intrinsics, 600
    wide = Intrinsics(intr.width + 2 * pad, intr.height + 2 * pad, intr.fx, intr.fy,
                      intr.cx + pad, intr.cy + pad)
    whole = car_world.target_mask(target.target_id, pose, wide)
    assert not (whole[0].any() or whole[-1].any() or whole[:, 0].any() or whole[:, -1].any())
    inside = whole[pad:pad + intr.height, pad:pad + intr.width].sum() / whole.sum()
    assert 0.2 < inside < 0.9
    assert truth.in_frame_fraction == pytest.approx(inside, abs=0.02)


def test_visible_fraction_behind_a_wall():
    person = {"kind": "person", "style": "standing", "pos_ne_m": [12.0, 0.0], "height_m": 1.8}
    wall = {"kind": "wall", "pos_ne_m": [9.0, 0.0], "yaw_deg": 90.0,  # runs east-west
            "height_m": 1.0}
    with World(tiny_world_config([person, wall]), seed=5) as w:
        wall_obj = next(o for o in w.objects if o.kind == "wall")
        wall_top = wall_obj.model.bounds()[1][2]  # includes the coping
        # a level camera at the wall's top height: everything of the person below
        # that height is hidden, everything above the image centre line is seen
        pose = CameraPose.from_gimbal((0.0, 0.0, -wall_top), 0.0, 0.0)
        shot = w.render(pose)
        (truth,) = shot.targets
        full = w.target_mask(0, pose)
        cy = int(shot.intrinsics.cy)
        expected = full[:cy].sum() / full.sum()
        assert 0.15 < expected < 0.85
        assert truth.visible_fraction == pytest.approx(expected, abs=0.03)
        assert truth.full_pixels == full.sum()
        # from behind the person (wall on the far side) it is fully visible
        back = CameraPose.from_gimbal((24.0, 0.0, -wall_top), math.pi, 0.0)
        assert w.render(back).targets[0].visible_fraction == pytest.approx(1.0, abs=0.002)


def test_same_seed_same_image_other_seed_other_image():
    cfg = load_world_config("train")
    small = cfg.model_copy(update={
        "ground": cfg.ground.model_copy(update={"texture_size": 512}),
        "population": cfg.population.model_copy(update={"trees": 3, "distractors": 3})})

    def digest(seed):
        with World(small, seed=seed) as w:
            pose = CameraPose.look_at((-25.0, -10.0, -12.0), w.targets[0].center_ned_m)
            return hashlib.sha256(w.render(pose, ground_truth=False).image.tobytes()).hexdigest()

    a = digest(7)
    assert digest(7) == a
    assert digest(8) != a


def test_ground_fast_path_matches_general_path(car_world):
    pose = CameraPose.from_gimbal((0.0, 0.0, -8.0), 0.3, math.radians(-25))
    r = np.array(quat_to_matrix(pose.q_ned_cam))
    g = car_world.ground
    g.ray_norm(car_world.intrinsics)  # fills the per-intrinsics ray cache
    fast = g._render_rows(car_world.intrinsics, pose.pos_ned_m, r)
    slow = g._render_general(car_world.intrinsics, pose.pos_ned_m, r)
    diff = np.abs(fast - slow)
    # the fast path takes haze per row (centre-column distance): ~0.4/255 apart
    assert np.median(diff) < 0.005 and np.mean(diff) < 0.01


def test_camera_below_ground_is_refused(car_world):
    with pytest.raises(ValueError, match="above the ground"):
        car_world.render(CameraPose.from_gimbal((0, 0, 0.5), 0, 0))


@pytest.mark.parametrize("text, field, reason", [
    ("styles:\n  car_styles: [saloon, tank]\n", "styles.car_styles", "unknown car style 'tank'"),
    ("sun:\n  elevation_deg: [2, 40]\n", "sun.elevation_deg", "within [5, 90]"),
    ("population:\n  cars: -1\n", "population.cars", "greater than or equal to 0"),
    ("objects:\n  - kind: car\n    pos_ne_m: [1, 2]\n    colour: [1, 0, 0]\n",
     "objects[0].colour", "Extra inputs are not permitted"),
    ("ground:\n  base: lava\n", "ground.base", "unknown material 'lava'"),
    ("ground:\n  base: []\n", "ground.base", "must not be empty"),
    ("ground:\n  base: [grass, lava]\n", "ground.base", "unknown material 'lava'"),
    ("car_layout: [rows, circle]\n", "car_layout", "unknown car layout 'circle'"),
    ("car_layout: circle\n", "car_layout", "unknown car layout 'circle'"),
    ("car_layout: []\n", "car_layout", "must not be empty"),
    ("objects:\n  - kind: tree\n    pos_ne_m: [1, 2]\n    height_m: 2\n", "objects[0]",
     "height_m is for persons and walls"),
])
def test_bad_world_file_names_file_field_reason(tmp_path, text, field, reason):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_world_config(path)
    msg = str(err.value)
    assert str(path) in msg and field in msg and reason in msg, msg


def test_shipped_worlds_differ_train_vs_eval():
    train, ev = load_world_config("train"), load_world_config("eval")
    assert set(ev.styles.car_styles) - set(train.styles.car_styles)  # held-out styles
    assert not set(map(tuple, ev.styles.car_colors)) & set(map(tuple, train.styles.car_colors))
    assert train.ground.base != ev.ground.base


def test_egl_renderer_matches_tiny_renderer_where_available():
    import pkgutil

    from vantage_shared.camera_model import CameraConfig

    if pkgutil.get_loader("eglRenderer") is None:
        pytest.skip("pybullet built without the EGL plugin")
    cfg = tiny_world_config([CAR])
    try:
        egl = World(cfg, seed=3, camera=CameraConfig(renderer="egl"))
    except RuntimeError as err:  # no libEGL on this machine
        pytest.skip(str(err))
    with egl, World(cfg, seed=3) as tiny:
        pose = CameraPose.look_at((0.0, -4.0, -5.0), tiny.targets[0].center_ned_m)
        a, b = egl.render(pose), tiny.render(pose)
    assert a.targets[0].bbox_xyxy is not None
    assert np.abs(np.subtract(a.targets[0].bbox_xyxy, b.targets[0].bbox_xyxy)).max() <= 1
    assert np.abs(a.image.astype(int) - b.image).mean() < 6


def test_frustum_culling_leaves_the_image_unchanged():
    cfg = load_world_config("train")
    small = cfg.model_copy(update={"ground": cfg.ground.model_copy(update={"texture_size": 512})})
    with World(small, seed=4) as w:
        pose = CameraPose.look_at((-30.0, 0.0, -10.0), (0.0, 0.0, 0.0))
        culled = w.render(pose, ground_truth=False)
        assert 0 < w._shown.sum() < len(w.objects)  # some objects were hidden
        for o in w.objects:
            pb.changeVisualShape(o.body_id, -1, rgbaColor=(1, 1, 1, 1), physicsClientId=w.client)
        w._shown[:] = True
        w._cull = lambda pose, intr: None
        full = w.render(pose, ground_truth=False)
    assert np.array_equal(culled.image, full.image)
    assert np.array_equal(culled.segmentation, full.segmentation)


def test_sunlit_face_is_brighter_and_the_shadow_falls_away_from_the_sun():
    # sun from azimuth 200 deg, 45 deg up (tiny_world_config); a wall facing it
    az = math.radians(200)
    wall = {"kind": "wall", "pos_ne_m": [0.0, 0.0], "yaw_deg": 200 + 90, "height_m": 2.0}
    with World(tiny_world_config([wall], clear_radius_m=0), seed=1) as w:
        body = w.objects[0].body_id
        toward = np.array([math.cos(az), math.sin(az)])

        def face_brightness(side):
            eye = (*(side * 8 * toward), -1.0)
            shot = w.render(CameraPose.look_at(eye, (0.0, 0.0, -1.0)), ground_truth=False)
            return shot.image[shot.segmentation == body].mean()

        assert face_brightness(+1) > face_brightness(-1) + 20
        # ground 2 m from the wall: darker on the side away from the sun
        pose = CameraPose.from_gimbal((0.0, 0.0, -30.0), 0.0, -math.pi / 2 + 1e-3)
        img = w.render(pose, ground_truth=False).image.astype(float).mean(axis=2)

        def ground_at(ne):
            from vantage_shared.camera_model import project

            (u, v), = project(np.array([[ne[0], ne[1], 0.0]]), pose, w.intrinsics)[0]
            return img[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3].mean()

        assert ground_at(-2 * toward) < 0.8 * ground_at(2 * toward)


def test_crowded_layout_warns_how_many_were_placed(caplog):
    cfg = tiny_world_config([], car_layout="scattered",
                            population={"cars": 150, "persons": 0, "trees": 0, "hedges": 0,
                                        "walls": 0, "buildings": 0, "distractors": 0})
    specs = layout(cfg, np.random.default_rng(0))
    placed = sum(s.kind == "car" for s in specs)
    assert 10 < placed < 150
    assert f"placed {placed} of 150 cars" in caplog.text


def test_list_valued_base_and_layout_take_one_value_per_seed_and_a_plain_config_is_untouched():
    plain = tiny_world_config([CAR])
    assert plain.for_seed(5) is plain  # no lists: the worlds it makes do not change
    cfg = tiny_world_config([CAR], car_layout=["rows", "scattered"],
                            ground={"base": ["grass", "dirt"], "texture_size": 512,
                                    "parking_lot": False})
    draws = {s: cfg.for_seed(s) for s in range(4)}  # four seeds, every combination once
    assert sorted((d.ground.base, d.car_layout) for d in draws.values()) == sorted(
        (b, lay) for b in ("grass", "dirt") for lay in ("rows", "scattered"))
    assert cfg.for_seed(7) == draws[3]  # the seed decides, counting round
    with World(cfg, seed=3) as w:
        assert w.config == draws[3]
        got = w.ground_texture.levels[-1].mean(axis=(0, 1))
    # the ground is the drawn material: its mean colour is nearer that material's
    mean = {m: GroundTexture(cfg.extent_m, 512, m, np.random.default_rng(0)).rgb.mean(axis=(0, 1))
            for m in ("grass", "dirt")}
    other = "grass" if draws[3].ground.base == "dirt" else "dirt"
    assert np.linalg.norm(got - mean[draws[3].ground.base]) < np.linalg.norm(got - mean[other])
    with pytest.raises(ValueError, match="for_seed"):
        layout(cfg, np.random.default_rng(0))


@pytest.mark.parametrize("car_layout", ["rows", "scattered"])
def test_persons_beside_cars_stand_by_one_and_clear_of_all(car_layout):
    from flightsim.world.meshes import CAR_STYLES
    from flightsim.world.scene import _car_frame_xy

    def gaps(cfg, seed):
        """Each person's distance to the nearest car body (nominal size)."""
        specs = layout(cfg, np.random.default_rng(seed))
        cars = [s for s in specs if s.kind == "car"]
        assert len(cars) == 6
        out = []
        for p in (s for s in specs if s.kind == "person"):
            out.append(min(max(abs(x) - CAR_STYLES[c.style]["L"] / 2,
                               abs(y) - CAR_STYLES[c.style]["W"] / 2)
                           for c in cars for x, y in [_car_frame_xy(c, *p.pos_ne_m)]))
        return np.array(out)

    pop = {"cars": 6, "persons": 12, "trees": 0, "hedges": 0, "walls": 0, "buildings": 0,
           "distractors": 0}
    beside = tiny_world_config([], car_layout=car_layout, extent_m=60, spawn_radius_m=35,
                               population={**pop, "persons_beside_cars": 1.0})
    anywhere = tiny_world_config([], car_layout=car_layout, extent_m=60, spawn_radius_m=35,
                                 population=pop)
    near = np.concatenate([gaps(beside, s) for s in range(3)])
    far = np.concatenate([gaps(anywhere, s) for s in range(3)])
    assert len(near) == len(far) == 36
    assert near.min() > 0.3  # never inside or touching a car (the mesh varies by 5 %)
    assert (near < 1.6).mean() > 0.8  # the few left over found no free spot and stand anywhere
    assert (far < 1.6).mean() < 0.2
