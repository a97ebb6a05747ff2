"""The 3D view's hand for a robot hand of the user's own: framed as the default one, and flicking."""

from __future__ import annotations

import numpy as np

from helpers import renamed_joints_hand, scaled_hand
from server.viewer import scene as sc


def _extent(geom: sc.HandGeometry) -> tuple[np.ndarray, float]:
    pos = geom.taxel_frames(geom.rest_q)[0]
    return (pos.min(0) + pos.max(0)) / 2, float(np.linalg.norm(pos.max(0) - pos.min(0)))


def test_a_hand_of_another_size_fills_the_view_as_the_default_one_does(robot_hand):
    """The page's camera is fixed: a hand 1.8 times the default's was drawn 1.8 times as large, its fingertips cut off."""
    default = sc.HandGeometry(robot_hand)
    assert default.scale == sc.SCALE and np.array_equal(default.centre, sc.CENTRE)  # the default hand's view unchanged
    want_centre, want_size = _extent(default)
    for scale in (0.6, 1.8):
        centre, size = _extent(sc.HandGeometry(scaled_hand(robot_hand, scale)))
        assert np.allclose(centre, want_centre, atol=1e-9) and abs(size - want_size) < 1e-9


def test_a_hand_whose_joints_are_not_named_by_segment_still_flicks(robot_hand):
    """Joints named other than FINGER_proximal/_middle/_distal gave no flick joints: the event fired, the finger stood still."""
    assert [sc.flick_joints(robot_hand, f) for f in robot_hand.fingers][0] == [(1, 0.9), (2, 0.7), (3, 0.5)]
    hand = renamed_joints_hand(robot_hand)
    geom = sc.HandGeometry(hand)
    for f, finger in enumerate(hand.fingers):
        joints = sc.flick_joints(hand, finger)
        assert [peak for _, peak in joints] == [0.9, 0.7, 0.5]  # the last three, tip inwards: the sideways joint stays
        amount = np.zeros(hand.n_fingers)
        amount[f] = 1.0
        rest, flicked = geom.link_poses(geom.pose(np.zeros(hand.n_fingers))), geom.link_poses(geom.pose(amount))
        moved = {k for k in rest if not np.allclose(rest[k][0], flicked[k][0])}
        assert moved and all(hand.links[hand.link_index(k)].finger == finger for k in moved)
