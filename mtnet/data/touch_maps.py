"""Where in the image the hand is touched: a coarse per-frame map.

For every frame, the taxels carrying more than the contact threshold are
posed with the episode's joint angles and hand pose, projected with its
camera, and the cells of a coarse grid over the image (one cell per
``cell`` pixels, the resolution of the visual encoder's stride-8 feature
map) that they fall in are marked. Training uses these maps as dense
supervision of the visual encoder (``touch_map`` in :mod:`mtnet.losses`):
a global "sensor s is touched" label leaves the network to discover *where*
to look, which a from-scratch CNN on a few hundred episodes learns very
slowly; a map tells it.
"""

from __future__ import annotations

import numpy as np

from mtnet.geometry import pose_to_matrix, project
from mtnet.hand.kinematics import Kinematics

CELL = 8  # pixels per map cell: the encoder's stride-8 stage
# a frame's map when there is no camera calibration to project with (imported
# recordings): not "untouched" but unknown, so the loss leaves the frame out
UNKNOWN = 255


def grid_size(height: int, width: int, cell: int = CELL) -> tuple[int, int]:
    return -(-height // cell), -(-width // cell)


def episode_touch_maps(kin: Kinematics, forces: np.ndarray, joints: np.ndarray, hand_pose: np.ndarray, camera: dict,
                       height: int, width: int, threshold: float = 0.05, cell: int = CELL) -> np.ndarray:
    """(T, S, gh, gw) uint8 maps of one VT episode, one per sensor: 1 where
    a touched taxel of that sensor projects."""
    gh, gw = grid_size(height, width, cell)
    sensor = kin.hand.taxel_sensor
    maps = np.zeros((len(forces), kin.hand.n_sensors, gh, gw), dtype=np.uint8)
    k = np.asarray(camera["intrinsics"], dtype=np.float64)
    w2c = np.asarray(camera["world_to_camera"], dtype=np.float64)
    touched = np.linalg.norm(forces, axis=-1) > threshold  # (T, N)
    for t in np.flatnonzero(touched.any(1)):
        pos, _, _ = kin.taxel_frames(joints[t], pose_to_matrix(hand_pose[t]))
        uv = project(pos[touched[t]], k, w2c)
        ok = np.isfinite(uv).all(1)
        uv, s = uv[ok], sensor[touched[t]][ok]
        col = np.clip((uv[:, 0] // cell).astype(int), 0, gw - 1)
        row = np.clip((uv[:, 1] // cell).astype(int), 0, gh - 1)
        maps[t, s, row, col] = 1
    return maps
