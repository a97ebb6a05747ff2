"""Per-sensor clearance and closeness: exact on hand-placed objects, 1 at real contacts."""

import numpy as np
import pytest
import torch

from mtnet.data import format as fmt
from mtnet.data.proximity import REACH, closeness, episode_clearance
from mtnet.data.windows import WindowDataset
from mtnet.geometry import matrix_to_pose, pose_to_matrix
from mtnet.hand.kinematics import Kinematics

IDENTITY = np.array([0, 0, 0, 1, 0, 0, 0], dtype=np.float32)


def _sphere(radius):
    return {"name": "sphere", "kind": "sphere", "size": [radius], "rgba": [1, 0, 0, 1], "friction": 0.5}


def test_a_sphere_off_a_pad_is_as_far_as_it_was_put(robot_hand):
    kin = Kinematics(robot_hand)
    q = np.zeros((1, robot_hand.n_joints), dtype=np.float32)
    pos, normal, _ = kin.taxel_frames(q[0], pose_to_matrix(IDENTITY))
    sensor = 3
    i = int(np.flatnonzero(robot_hand.taxel_sensor == sensor)[0])
    radius, gaps = 0.006, (0.0, 0.004, 0.012)
    poses = []
    for gap in gaps:
        centre = pos[i] + normal[i] * (radius + gap)
        poses.append(matrix_to_pose(np.block([[np.eye(3), centre[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])))
    object_pose = np.asarray(poses, dtype=np.float32)[:, None, :]
    hand_pose = np.tile(IDENTITY, (len(gaps), 1))
    c = episode_clearance(kin, np.repeat(q, len(gaps), 0), hand_pose, object_pose, [_sphere(radius)])
    assert c.shape == (len(gaps), robot_hand.n_sensors)
    # the taxel under the sphere is the nearest one of its (convex or flat) pad
    assert c[:, sensor] == pytest.approx(gaps, abs=2e-4)
    # and pressing further in is still contact: clearance stops at 0
    deeper = object_pose.copy()
    deeper[0, 0, :3] = pos[i] + normal[i] * (radius - 0.002)
    assert episode_clearance(kin, q, IDENTITY[None], deeper[:1], [_sphere(radius)])[0, sensor] == 0.0


def test_no_object_in_the_scene_is_out_of_reach(robot_hand):
    kin = Kinematics(robot_hand)
    q = np.zeros((2, robot_hand.n_joints), dtype=np.float32)
    hidden = np.full((2, 1, 7), np.nan, dtype=np.float32)  # an object out of the scene
    assert (episode_clearance(kin, q, np.tile(IDENTITY, (2, 1)), hidden, [_sphere(0.01)]) == REACH).all()
    none = np.zeros((2, 0, 7), dtype=np.float32)
    assert (episode_clearance(kin, q, np.tile(IDENTITY, (2, 1)), none, []) == REACH).all()
    with pytest.raises(ValueError, match="2 objects"):
        episode_clearance(kin, q, np.tile(IDENTITY, (2, 1)), hidden, [_sphere(0.01), _sphere(0.02)])


def test_closeness_is_one_at_contact_and_zero_from_reach_on():
    assert closeness(np.array([0.0, REACH / 2, REACH, 2 * REACH])) == pytest.approx([1.0, 0.5, 0.0, 0.0])


def test_sensors_in_contact_are_at_closeness_one_in_generated_episodes(small_dataset):
    hand = fmt.load_hand(small_dataset)
    kin = Kinematics(hand)
    touched, near = [], []
    for e in fmt.read_manifest(small_dataset)["episodes"]:
        ep = fmt.read_episode(small_dataset / e["file"], fmt.hand_sizes(hand), frames=False)
        c = closeness(episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"]))
        touched.append(c[ep.contact])
        near.append(c[~ep.contact])
    touched, near = np.concatenate(touched), np.concatenate(near)
    if len(touched) == 0:
        pytest.skip("no contact in the small dataset")
    # the stored joints include the fingers' give, so a few contact frames sit a hair off
    assert np.median(touched) == 1.0 and (touched > 0.9).mean() > 0.95
    # untouched frames span the range: far away, and approaching or parked
    assert (near == 0).mean() > 0.3 and ((near > 0.2) & (near < 0.95)).any()


def test_runs_carry_closeness_per_frame(small_dataset):
    ds = WindowDataset(small_dataset, split=None, k=3, proximity=True)
    start = int(ds.run_starts(4)[0])
    run = ds.run(start, 4)
    assert run["proximity"].shape == (4 + 3 - 1, ds.n_sensors)
    assert torch.isfinite(run["proximity"]).all() and run["proximity"].min() >= 0 and run["proximity"].max() <= 1
    assert "proximity" not in WindowDataset(small_dataset, split=None, k=3).run(start, 4)
    with pytest.raises(ValueError, match="proximity"):
        WindowDataset(small_dataset, split=None, k=3, cache=False, proximity=True)


def test_the_proximity_loss_without_the_head_is_refused_before_any_work(small_dataset, tmp_path):
    from mtnet.train import preset, train

    cfg = preset("demo")
    cfg.loss.weights["proximity"] = 1.0
    with pytest.raises(ValueError, match="proximity_head"):
        train(small_dataset, tmp_path / "run", cfg, progress=False)
    assert not (tmp_path / "run").exists()
