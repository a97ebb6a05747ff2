"""Fingers give way to a press: away from the object, bounded, only the pressed chain."""

import numpy as np

from mtnet.hand.kinematics import Kinematics
from mtnet.sim.compliance import ComplianceParams, yielded_joints


def _press(hand, sensor_name: str, newtons: float = 0.5):
    forces = np.zeros((1, hand.n_taxels, 3))
    s = hand.sensor_names.index(sensor_name)
    idx = np.flatnonzero(hand.taxel_sensor == s)[:20]
    forces[0, idx, 0] = newtons  # normal component, pressed
    return forces, idx


def test_no_force_no_deflection(robot_hand):
    kin = Kinematics(robot_hand)
    q = np.zeros((3, robot_hand.n_joints))
    base = np.tile(np.eye(4), (3, 1, 1))
    assert np.array_equal(yielded_joints(kin, q, base, np.zeros((3, robot_hand.n_taxels, 3))), q)


def test_a_press_moves_the_pad_away_and_only_its_finger(robot_hand):
    kin = Kinematics(robot_hand)
    q = np.zeros((1, robot_hand.n_joints))
    base = np.eye(4)[None]
    forces, idx = _press(robot_hand, "index_distal")
    q1 = yielded_joints(kin, q, base, forces)
    p0, n0, _ = kin.taxel_frames(q[0], base[0])
    p1, _, _ = kin.taxel_frames(q1[0], base[0])
    along_normal = ((p1 - p0)[idx] * n0[idx]).sum(1)
    assert (along_normal < 0).all()  # into the pad: the finger yields to the push
    moved = np.flatnonzero(np.abs(q1[0] - q[0]) > 1e-9)
    assert moved.size and all(robot_hand.joint_names[j].startswith("index") for j in moved)


def test_deflection_is_bounded_per_joint(robot_hand):
    kin = Kinematics(robot_hand)
    params = ComplianceParams(max_deflection=0.05, torque_scale=0.3)
    q = np.zeros((1, robot_hand.n_joints))
    forces, _ = _press(robot_hand, "middle_proximal", newtons=500.0)
    q1 = yielded_joints(kin, q, np.eye(4)[None], forces, params)
    assert np.abs(q1 - q).max() <= 0.05 + 1e-12
    light = yielded_joints(kin, q, np.eye(4)[None], _press(robot_hand, "middle_proximal", newtons=0.01)[0], params)
    assert 0 < np.abs(light - q).max() < 0.01  # light touches barely move it
