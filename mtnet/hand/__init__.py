"""Hand descriptions: the robot hand's taxel layout and kinematics as data."""

from mtnet.hand.description import Geom, HandDescription, HandFormatError, Joint, Link, Sensor
from mtnet.hand.kinematics import Kinematics
from mtnet.hand.robot import default_robot_hand

__all__ = [
    "Geom",
    "HandDescription",
    "HandFormatError",
    "Joint",
    "Kinematics",
    "Link",
    "Sensor",
    "default_robot_hand",
]
