"""The per-sensor touch maps: marked exactly where touched taxels project."""

import numpy as np
import pytest
import torch

from mtnet.data import format as fmt
from mtnet.data.touch_maps import CELL, episode_touch_maps, grid_size, project
from mtnet.data.windows import WindowDataset
from mtnet.geometry import pose_to_matrix
from mtnet.hand.kinematics import Kinematics


def _touched_episode(root):
    manifest = fmt.read_manifest(root)
    hand = fmt.load_hand(root)
    for e in manifest["episodes"]:
        ep = fmt.read_episode(root / e["file"], fmt.hand_sizes(hand))
        if ep.contact.any():
            return hand, ep
    pytest.skip("no touched episode in the small dataset")


def test_maps_mark_the_cells_of_touched_taxels_only(small_dataset):
    hand, ep = _touched_episode(small_dataset)
    h, w = ep.frames.shape[1:3]
    kin = Kinematics(hand)
    maps = episode_touch_maps(kin, ep.forces, ep.joints, ep.hand_pose, ep.meta["camera"], h, w)
    assert maps.shape == (ep.n_frames, hand.n_sensors, *grid_size(h, w))
    touched = np.linalg.norm(ep.forces, axis=-1) > 0.05
    # frames without a touched taxel have empty maps, and touched frames do not
    assert (maps.reshape(len(maps), -1).any(1) == touched.any(1)).all()
    t = int(np.flatnonzero(touched.any(1))[0])
    i = int(np.flatnonzero(touched[t])[0])
    pos, _, _ = kin.taxel_frames(ep.joints[t], pose_to_matrix(ep.hand_pose[t]))
    u, v = project(pos[i : i + 1], np.asarray(ep.meta["camera"]["intrinsics"]), np.asarray(ep.meta["camera"]["world_to_camera"]))[0]
    assert maps[t, hand.taxel_sensor[i], int(v // CELL), int(u // CELL)] == 1
    # only the sensors in contact have marks
    marked = maps[t].reshape(hand.n_sensors, -1).any(1)
    assert set(np.flatnonzero(marked)) <= set(np.unique(hand.taxel_sensor[touched[t]]))


def test_projection_agrees_with_the_renderer(small_dataset, robot_hand):
    from mtnet.sim.render import SceneLook, SceneRenderer

    look = SceneLook.sample(np.random.default_rng(0), "robot")
    with SceneRenderer(robot_hand, [], look) as r:
        pts = robot_hand.taxel_pos[::97] + np.array([0.0, 0.0, 0.0])
        expected = r.project(pts)
        got = project(pts, r.intrinsics(), r.world_to_camera())
    assert np.allclose(got, expected, equal_nan=True)


def test_runs_carry_the_maps_per_frame(small_dataset):
    ds = WindowDataset(small_dataset, split=None, k=3, touch_maps=True)
    start = int(ds.run_starts(4)[0])
    run = ds.run(start, 4)
    assert run["touch"].shape[0] == run["frames"].shape[0] == 4 + 3 - 1
    with pytest.raises(ValueError, match="touch_maps"):
        WindowDataset(small_dataset, split=None, k=3, cache=False, touch_maps=True)


def test_maps_of_4_pixel_cells_pool_to_the_8_pixel_ones(small_dataset):
    """A model with touch maps at stride 4 trains on maps of 4-pixel cells:
    the same touched taxels, so each 8-pixel cell is marked exactly when one
    of its four 4-pixel cells is."""
    coarse = WindowDataset(small_dataset, split=None, k=3, touch_maps=True)
    fine = WindowDataset(small_dataset, split=None, k=3, touch_maps=True, touch_cell=4)
    start = int(coarse.run_starts(4)[0])
    a, b = coarse.run(start, 4)["touch"], fine.run(start, 4)["touch"]
    h, w = coarse.height, coarse.width
    assert a.shape[-2:] == grid_size(h, w) and b.shape[-2:] == grid_size(h, w, 4)
    assert h % 8 == 0 and w % 8 == 0  # so the 4-pixel grid tiles the 8-pixel one exactly
    pooled = b.view(*b.shape[:2], a.shape[-2], 2, a.shape[-1], 2).amax(dim=(3, 5))
    assert torch.equal(pooled, a)
    with pytest.raises(ValueError, match="touch_cell must be 4 or 8"):
        WindowDataset(small_dataset, split=None, k=3, touch_maps=True, touch_cell=6)
