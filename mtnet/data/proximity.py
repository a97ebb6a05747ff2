"""How near each sensor is to being touched: a per-frame clearance.

The contact state says only "touching or not". Most of a visual model's
false alarms are objects held still a few millimetres off a pad (parked
after a retreat, or just before a press; docs/model.md), which a binary
label tells apart from a touch but gives no sense of *how far*. The
simulator knows: every VT episode stores the hand's joints and pose, each
object's shape and pose, so the gap between each sensor and the nearest
object can be recomputed exactly. Training can use it as a graded target
(``proximity`` in :mod:`mtnet.losses`): "closeness" 1 at contact, falling
linearly to 0 at :data:`REACH` and beyond.

Clearance is the smallest signed distance (the objects' own SDFs,
:meth:`mtnet.sim.objects.ObjectSpec.sdf`) from any taxel of the sensor to
any object in the scene (distractors included: they are objects in view,
and never touch), clipped at 0 from below; a frame with no object in the
scene is at :data:`REACH`. Imported recordings have no object poses: their
frames are unknown (NaN), and the loss leaves them out.
"""

from __future__ import annotations

import numpy as np

from mtnet.geometry import pose_to_matrix
from mtnet.hand.kinematics import Kinematics
from mtnet.sim.objects import ObjectSpec

#: Clearance (metres) at which closeness reaches 0: past the 12-30 mm where
#: the generator parks objects after a retreat, so those frames still get a
#: graded target.
REACH = 0.03


def episode_clearance(kin: Kinematics, joints: np.ndarray, hand_pose: np.ndarray, object_pose: np.ndarray,
                      objects: list[dict]) -> np.ndarray:
    """(T, S) float32 clearance in metres, each in [0, REACH], of one VT episode.

    ``object_pose`` (T, O, 7) world poses (NaN while an object is out of the
    scene), ``objects`` the episode meta's ``objects`` (shape and size of each)."""
    specs = [ObjectSpec.from_dict(o) for o in objects]
    if object_pose.shape[1:] != (len(specs), 7):
        raise ValueError(f"object_pose has shape {object_pose.shape}, expected (T, {len(specs)}, 7) for the episode's {len(specs)} objects")
    sensor = kin.hand.taxel_sensor
    n_sensors = kin.hand.n_sensors
    out = np.full((len(joints), n_sensors), REACH, dtype=np.float32)
    for t in range(len(joints)):
        present = [k for k in range(len(specs)) if np.isfinite(object_pose[t, k]).all()]
        if not present:
            continue
        pos, _, _ = kin.taxel_frames(joints[t], pose_to_matrix(hand_pose[t]))
        nearest = np.full(len(pos), np.inf)
        for k in present:
            m = pose_to_matrix(object_pose[t, k])
            local = (pos - m[:3, 3]) @ m[:3, :3]
            nearest = np.minimum(nearest, specs[k].sdf(local))
        per_sensor = np.full(n_sensors, np.inf)
        np.minimum.at(per_sensor, sensor, nearest)
        out[t] = np.clip(per_sensor, 0.0, REACH)
    return out


def closeness(clearance: np.ndarray | float) -> np.ndarray:
    """Clearance (metres) -> the training target: 1 at contact, 0 at REACH or beyond."""
    return np.clip(1.0 - np.asarray(clearance, dtype=np.float32) / REACH, 0.0, 1.0)


def episode_closeness(kin: Kinematics, ep) -> np.ndarray:
    """(T, S) float32 closeness of a VT episode as read (:class:`mtnet.data.format.Episode`);
    NaN throughout for an imported recording, which stores no object poses."""
    if "object_pose" in ep.meta.get("missing", ()):
        return np.full((ep.n_frames, kin.hand.n_sensors), np.nan, dtype=np.float32)
    return closeness(episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"]))
