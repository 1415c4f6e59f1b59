import math

import numpy as np
import pytest
import torch

from perception.evaluation.episodes import Episode, improvement_rate, success_rate, summarize
from perception.navigation.policies import (
    ClassificationPolicy,
    DiscreteMoves,
    MoveClassifier,
    ProposalNet,
    ProposalPolicy,
    RandomPolicy,
    StaticPolicy,
    baseline_policy,
)
from perception.navigation.viewpoints import (
    LabelNormalizer,
    ViewpointGrid,
    labels,
    nearest_index,
    trajectory,
    wrap_angle,
)

GRID = ViewpointGrid(n_angles=36, n_radii=10, min_radius_m=5.0, max_radius_m=50.0)


def test_paper_example_nearest_good_viewpoint_to_the_right():
    """The paper's Fig. 4: nearest good viewpoint +0.40 rad away -> label +0.40 rad."""
    grid = ViewpointGrid(n_angles=157, n_radii=1, min_radius_m=20.0, max_radius_m=20.0)
    conf = np.full((157, 1), 0.3)
    step = 2 * math.pi / 157
    k = round(0.40 / step)  # ~0.40 rad clockwise from viewpoint 0
    conf[k:k + 10, 0] = 0.95
    lab = labels(conf, grid, 0.9)
    assert lab.rotation_rad[0, 0] == pytest.approx(k * step)
    assert lab.translation_m[0, 0] == 0.0
    # on the other side, the nearest good one is to the left: negative
    assert lab.rotation_rad[k + 14, 0] < 0
    assert lab.stay[k + 3, 0] and lab.rotation_rad[k + 3, 0] == 0.0


def test_labels_use_flight_distance_arc_plus_radial():
    conf = np.zeros((GRID.n_angles, GRID.n_radii))
    conf[:, 2] = 0.95          # a good ring at r = 15 m
    conf[18, 9] = 0.99         # and one far point at r = 50 m, opposite side
    lab = labels(conf, GRID, 0.9)
    # from (0, 50 m) the ring at 15 m is 35 m away radially; the far point is a
    # half circle at 50 m (157 m): approach wins
    assert lab.translation_m[0, 9] == pytest.approx(-35.0)
    assert lab.rotation_rad[0, 9] == 0.0
    assert lab.stay[18, 9]
    # nothing good: point at the best
    lab = labels(np.where(conf > 0.9, 0.5, 0.1), GRID, 0.9)
    assert not lab.reachable.any()
    assert lab.rotation_rad[0, 9] == pytest.approx(0.0) and lab.translation_m[0, 9] == -35.0
    with pytest.raises(ValueError):
        labels(conf[:, :3], GRID)
    with pytest.raises(ValueError):
        labels(conf + np.nan, GRID)


def test_normalizer_round_trip_and_flip_symmetry():
    n = LabelNormalizer(max_rotation_rad=math.pi, max_translation_m=45.0)
    r = np.linspace(-math.pi, math.pi, 11)
    t = np.linspace(-45, 45, 11)
    y = n.encode(r, t)
    assert y.min() >= 0 and y.max() <= 1
    rr, tt = n.decode(y)
    assert np.allclose(rr, r) and np.allclose(tt, t)
    # a horizontal image flip negates rotation: encoded value mirrors about 0.5
    assert np.allclose(n.encode(-r, t)[:, 0], 1 - y[:, 0])


def test_trajectory_arc_then_radial_with_four_intermediate_points():
    pts = trajectory(0.0, 20.0, 0.5, -10.0)
    assert len(pts) == 5
    assert pts[-1] == pytest.approx((0.5, 10.0))
    # evenly spaced by flight distance: 4 m apart along a 20 m path
    assert pts[0] == pytest.approx((4.0 / 20.0, 20.0))
    assert pts[1] == pytest.approx((0.4, 20.0))  # still on the arc
    assert pts[2] == pytest.approx((0.5, 18.0))  # arc done (10 m), 2 m in
    assert pts[3] == pytest.approx((0.5, 14.0))
    # the same, measured along the points: the arc first at the start radius
    # (radius x angle), then the radial leg; each leg is a fifth of the 10 + 10 m
    legs = [r0 * abs(a1 - a0) + abs(r1 - r0)
            for (a0, r0), (a1, r1) in zip([(0.0, 20.0), *pts], pts, strict=False)]
    assert legs == pytest.approx([4.0] * 5)
    assert trajectory(1.0, 10.0, 0.0, 0.0) == [(1.0, 10.0)] * 5
    assert trajectory(0.0, 5.0, 0.0, -20.0)[-1][1] == 2.0  # clipped, never through the target
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert nearest_index(GRID, -0.01, 14.0) == (0, 2)


def test_moves_quantise_and_decode():
    m = DiscreteMoves(rotation_step_rad=0.4, approach_step_m=20.0, retreat_step_m=4.0)
    cls = m.quantise(np.array([0.5, -0.5, 0.0, 0.0, 0.19, -0.1, 0.0]),
                     np.array([-20.0, 0.0, 2.5, 0.0, -9.0, -9.0, 1.9]))
    # each axis goes to its nearest level (a deadband is half its step); only a
    # stay label is "stay": a small move goes to the axis it is nearer to, per step
    assert [m.move(int(c)) for c in cls] == [(0.4, -20.0), (-0.4, 0.0), (0.0, 4.0), (0.0, 0.0),
                                            (0.4, 0.0), (0.0, -20.0), (0.0, 4.0)]
    with pytest.raises(ValueError):
        m.move(9)


def test_moves_fit_is_the_least_squares_quantiser():
    rng = np.random.default_rng(0)
    rot = rng.choice([0.0, 0.0, 0.0, 0.165, -0.165, 0.33, -0.5], 400)
    trans = np.concatenate([-rng.uniform(2, 40, 300), rng.choice([2.0, 4.0], 60), np.zeros(40)])
    m = DiscreteMoves.fit(rot, trans)

    def sse(values, step):  # every value to its nearer of 0 and step
        return float(np.sum(np.minimum(values, np.abs(values - step)) ** 2))

    # no other step does better, on any side (a brute-force scan)
    for values, step in ((np.abs(rot), m.rotation_step_rad), (-trans[trans < 0], m.approach_step_m),
                         (trans[trans > 0], m.retreat_step_m)):
        scan = np.linspace(0.01, values.max() * 1.5, 3000)
        assert sse(values, step) <= min(sse(values, s) for s in scan) + 1e-9
    # the approach step is fitted apart from the (short) retreat step
    assert m.approach_step_m > 15.0 and 2.0 <= m.retreat_step_m <= 4.0
    # a side without labels keeps its default; the set round-trips through its dict
    no_retreat = DiscreteMoves.fit(rot, -np.abs(trans))
    assert no_retreat.retreat_step_m == DiscreteMoves().retreat_step_m
    assert DiscreteMoves(**m.to_dict()) == m


def test_policies_propose_in_range():
    n = LabelNormalizer(max_rotation_rad=math.pi, max_translation_m=45.0)
    image = np.zeros((60, 105, 3), np.uint8)
    torch.manual_seed(0)
    for pol in (StaticPolicy(), RandomPolicy(n, seed=1), ProposalPolicy(ProposalNet(), n),
                ClassificationPolicy(MoveClassifier(), DiscreteMoves())):
        r, t = pol.propose(image)
        assert abs(r) <= math.pi and abs(t) <= 45.0
    assert StaticPolicy().propose(image) == (0.0, 0.0)
    a = [RandomPolicy(n, seed=3).propose(image) for _ in range(2)]
    assert a[0] == a[1]
    # reseeded, a draw depends on its seed only, not on the draws before it
    pol = RandomPolicy(n, seed=0)
    pol.propose(image)
    pol.reseed(3)
    assert pol.propose(image) == a[0]
    pol.reseed(4)
    assert pol.propose(image) != a[0]
    # approach: straight at the target over the whole range, the path stops at its minimum
    assert baseline_policy("approach", n).propose(image) == (0.0, -45.0)
    assert trajectory(0.3, 20.0, 0.0, -45.0, min_radius_m=4.0)[-1] == pytest.approx((0.3, 4.0))
    with pytest.raises(ValueError, match="unknown baseline 'proposed'"):
        baseline_policy("proposed", n)


def test_baselines_take_the_proposed_networks_range(tmp_path):
    """The teleport evaluation and the companion build random and approach
    over the range saved in the proposed checkpoint; a damaged one is one
    clear error."""
    from companion.model_files import load_policy
    from perception.detectors.registry import DetectorError
    from perception.evaluation.eval_teleport import build_policy
    from perception.navigation.policy_files import NAV_FORMAT
    from perception.training.train_nav import save_nav

    save_nav(tmp_path / "nav_proposed.pt", ProposalNet(), {
        "format": NAV_FORMAT, "model": "proposed",
        "normalizer": {"max_rotation_rad": 1.5, "max_translation_m": 30.0}})
    image = np.zeros((60, 105, 3), np.uint8)
    assert build_policy("approach", str(tmp_path / "nav_proposed.pt"), 0).propose(image) \
        == (0.0, -30.0)
    assert load_policy(tmp_path, "approach").propose(image) == (0.0, -30.0)
    r, t = load_policy(tmp_path, "random", seed=2).propose(image)
    assert abs(r) <= 1.5 and abs(t) <= 30.0
    assert build_policy("approach", None, 0).propose(image) == (0.0, -56.0)  # default range
    good = (tmp_path / "nav_proposed.pt").read_bytes()
    (tmp_path / "nav_proposed.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DetectorError, match=r"nav_proposed.pt: not a readable navigation "
                                            r"checkpoint \(not a PyTorch file"):
        load_policy(tmp_path, "approach")
    (tmp_path / "nav_proposed.pt").write_bytes(good[:len(good) // 3])  # a copy cut short
    with pytest.raises(DetectorError, match=r"nav_proposed.pt: not a readable navigation "
                                            r"checkpoint \(truncated"):
        load_policy(tmp_path, "proposed")
    torch.save({"format": NAV_FORMAT}, tmp_path / "nav_proposed.pt")
    with pytest.raises(DetectorError, match="nav_proposed.pt: no label range readable"):
        load_policy(tmp_path, "approach")


def test_centre_crop_input_is_the_centre_window_resized_and_round_trips(tmp_path):
    from perception.navigation.policy_files import NAV_FORMAT, load_policy
    from perception.training.train_nav import save_nav

    net = ProposalNet(internal_hw=(48, 84), crop_hw=(120, 210))
    x = torch.randn(2, 3, 240, 420)
    window = x[..., 60:180, 105:315]
    want = torch.nn.functional.interpolate(window, size=(48, 84), mode="bilinear",
                                           antialias=True, align_corners=False)
    assert torch.equal(net.prepare(x), want)
    # the window of a flipped frame is the flipped window (the flip augmentation)
    assert torch.allclose(net.prepare(torch.flip(x, dims=[-1])), torch.flip(want, dims=[-1]),
                          atol=1e-5)
    with pytest.raises(ValueError, match="larger than the 100x420 image"):
        net.prepare(torch.randn(1, 3, 100, 420))
    save_nav(tmp_path / "p.pt", net, {"format": NAV_FORMAT, "model": "proposed",
                                      "internal_hw": (48, 84), "crop_hw": (120, 210),
                                      "normalizer": {"max_rotation_rad": 1.5,
                                                     "max_translation_m": 30.0}})
    loaded = load_policy(tmp_path / "p.pt").net
    assert loaded.crop_hw == (120, 210) and loaded.internal_hw == (48, 84)
    net.eval()
    with torch.no_grad():
        assert torch.allclose(loaded(x), net(x), atol=2e-3)  # fp16 weights


@pytest.mark.slow
def test_proposal_net_learns_a_label_from_images():
    """MSE on sigmoid outputs goes down: the paper's training recipe, tiny data."""
    torch.manual_seed(0)
    net = ProposalNet()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.randn(4, 3, 32, 56)
    y = torch.rand(4, 2)
    losses = []
    for _ in range(15):
        loss = torch.nn.functional.mse_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] * 0.5


def test_table_one_metrics():
    eps = [Episode(0.5, 0.75), Episode(0.4, 0.4), Episode(0.2, 0.3), Episode(0.6, 0.95),
           Episode(0.5, 0.9, failed="collision")]
    assert success_rate(eps) == pytest.approx(3 / 5)
    assert improvement_rate(eps) == pytest.approx(np.mean([0.5, 0.5, 0.35 / 0.6]))
    s = summarize(eps)
    assert s["failed"] == 1 and s["reached_p_thres"] == pytest.approx(1 / 5)
    lo, hi = s["success_rate_ci95"]
    assert lo <= s["success_rate"] <= hi
    assert success_rate([Episode(0.5, 0.5)]) == 0.0 and improvement_rate([]) == 0.0
    with pytest.raises(ValueError):
        Episode(0.0, 0.5)


def test_trajectory_of_a_pure_rotation_never_divides_by_the_empty_radial_leg():
    # s = total * k / 5 can exceed the arc by a rounding error when there is no
    # radial leg (no translation, or an approach clipped at the minimum radius)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        r, rot = float(rng.uniform(2.0, 60.0)), float(rng.uniform(-3.0, 3.0))
        for trans, min_r in ((0.0, 2.0), (-5.0, r)):
            pts = trajectory(0.3, r, rot, trans, min_radius_m=min_r)
            assert all(rr == pytest.approx(r) for _, rr in pts)
            assert pts[-1][0] == pytest.approx(float(wrap_angle(0.3 + rot)))


def test_a_network_says_when_it_learnt_another_detectors_manifold(tmp_path):
    """train nav records the sha256 of the manifold's detector files; the
    companion and the teleport evaluation compare it with the detector they
    run (by content, so a copied checkpoint still matches)."""
    from perception.navigation.policy_files import NAV_FORMAT, load_policy, other_detector
    from perception.training.train_nav import save_nav
    from vantage_shared.artifacts import file_sha256

    (tmp_path / "det.pt").write_bytes(b"the detector the manifold was built with")
    (tmp_path / "copy.pt").write_bytes((tmp_path / "det.pt").read_bytes())
    (tmp_path / "retrained.pt").write_bytes(b"a detector trained again")
    record = {"detector_files": {"models/ssd_vgg.pt": file_sha256(tmp_path / "det.pt")}}
    save_nav(tmp_path / "p.pt", ProposalNet(), {
        "format": NAV_FORMAT, "model": "proposed", "manifold": record,
        "normalizer": {"max_rotation_rad": 1.5, "max_translation_m": 30.0}})
    policy = load_policy(tmp_path / "p.pt")
    assert policy.manifold == record
    assert other_detector(policy, "ssd-vgg", tmp_path / "copy.pt") is None
    why = other_detector(policy, "ssd-vgg", tmp_path / "retrained.pt")
    then, now = file_sha256(tmp_path / "det.pt")[:8], file_sha256(tmp_path / "retrained.pt")[:8]
    assert why.startswith("the proposed network learnt the confidence manifold of another "
                          f"detector (models/ssd_vgg.pt sha256 {then}), not of ssd-vgg "
                          f"({tmp_path / 'retrained.pt'} sha256 {now})")
    assert "train nav again" in why
    assert "no file" in other_detector(policy, "hog-person", None)
    # a network from before the record, and the baselines, say nothing
    assert other_detector(StaticPolicy(), "ssd-vgg", tmp_path / "retrained.pt") is None
    policy.manifold = {"command": "vantage manifold build", "detector_files": None}
    assert other_detector(policy, "ssd-vgg", tmp_path / "retrained.pt") is None


def test_nearest_is_by_the_flown_path_arc_plus_radial_leg():
    from perception.navigation.viewpoints import ViewpointGrid, flight_distance_m, labels

    grid = ViewpointGrid(n_angles=20, n_radii=10, min_radius_m=5.0, max_radius_m=50.0)
    step = 2 * math.pi / 20
    conf = np.zeros((20, 10))
    conf[1, 3] = 0.95   # one angle step clockwise, same radius (20 m): a 6.3 m arc
    conf[19, 5] = 0.95  # one step the other way and 10 m out: 6.3 m + 10 m
    lab = labels(conf, grid, threshold=0.9)
    assert lab.rotation_rad[0, 3] == pytest.approx(step) and lab.translation_m[0, 3] == 0.0
    assert flight_distance_m(20.0, -step, 10.0) == pytest.approx(20.0 * step + 10.0)
    assert flight_distance_m(-20.0, step, -10.0) == pytest.approx(20.0 * step + 10.0)


@pytest.mark.parametrize("bad", [dict(n_angles=1), dict(n_radii=0), dict(min_radius_m=0.0),
                                 dict(min_radius_m=10.0, max_radius_m=9.0)])
def test_a_grid_out_of_range_is_refused(bad):
    from perception.navigation.viewpoints import ViewpointGrid

    with pytest.raises(ValueError):
        ViewpointGrid(**bad)
    ViewpointGrid(n_angles=2, n_radii=1, min_radius_m=5.0, max_radius_m=5.0)  # the edges
