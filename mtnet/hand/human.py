"""A human hand whose pose follows a robot hand's.

Five fingers of capsules, a skin tone and proportions drawn per person. Joint
names match the robot's for the fingers both hands share (index, middle, ring,
thumb); the little finger follows the ring finger. Used to render the
synthetic Hand dataset, in which a person "reproduces" a robot episode.
"""

from __future__ import annotations

import numpy as np

from mtnet.geometry import axis_angle, matrix_to_quat
from mtnet.hand.description import Geom, HandDescription, Joint, Link

# Capsules run along local z in MuJoCo; this turns them along the finger (y).
ALONG_Y = (0.7071068, -0.7071068, 0.0, 0.0)

SKIN_TONES = [
    (0.96, 0.80, 0.69),
    (0.92, 0.74, 0.60),
    (0.82, 0.62, 0.48),
    (0.68, 0.49, 0.36),
    (0.52, 0.36, 0.25),
    (0.36, 0.24, 0.16),
]

# finger -> (base x, base y, [proximal, middle, distal] lengths), metres at scale 1
FINGERS = {
    "index": (0.031, 0.092, (0.043, 0.026, 0.020)),
    "middle": (0.010, 0.096, (0.047, 0.030, 0.022)),
    "ring": (-0.011, 0.092, (0.044, 0.028, 0.021)),
    "little": (-0.031, 0.084, (0.035, 0.021, 0.018)),
}
THUMB = (0.038, 0.022, (0.040, 0.032, 0.026))  # base x, base y, (metacarpal, proximal, distal)
THUMB_SPLAY = 0.8

LIMITS = {
    "abd": (-0.35, 0.35),
    "proximal": (-0.3, 1.6),
    "middle": (0.0, 1.8),
    "distal": (0.0, 1.4),
    "thumb_abd": (-0.3, 0.9),
    "thumb_rot": (-0.4, 1.2),
    "thumb_proximal": (-0.2, 1.3),
    "thumb_distal": (0.0, 1.4),
}


def human_hand(rng: np.random.Generator | None = None) -> HandDescription:
    """A human hand with proportions and skin tone drawn from ``rng``
    (the mean hand when ``rng`` is None)."""
    if rng is None:
        scale, radius, tone, finger_ratio = 1.0, 0.0085, SKIN_TONES[1], np.ones(5)
    else:
        scale = rng.uniform(0.9, 1.12)
        radius = rng.uniform(0.0075, 0.0095)
        base = np.array(SKIN_TONES[rng.integers(len(SKIN_TONES))])
        tone = tuple(np.clip(base + rng.normal(0, 0.03, 3), 0, 1))
        finger_ratio = rng.uniform(0.93, 1.07, 5)
    rgba = (*tone, 1.0)
    radius *= scale
    palm_thickness = 0.024 * scale
    links = [
        Link(
            "palm",
            None,
            None,
            geoms=(
                Geom("box", (0.040 * scale, 0.047 * scale, palm_thickness / 2), (0.0, 0.047 * scale, -palm_thickness / 2 + radius * 0.6), role="shell", rgba=rgba),
                Geom("capsule", (0.022 * scale, 0.015 * scale), (0.0, -0.01 * scale, -palm_thickness / 2 + radius * 0.6), (0.7071068, 0.0, 0.7071068, 0.0), role="shell", rgba=rgba),
            ),
        )
    ]
    segments: dict[str, dict] = {}

    def chain(finger: str, names, lengths, parent: str):
        offset = None
        for seg, length in zip(names, lengths):
            name = f"{finger}_{seg}"
            # The thumb's metacarpal rotates about its own axis, like the robot's.
            joint_name = "thumb_rot" if seg == "metacarpal" else name
            axis = (0, 1, 0) if seg == "metacarpal" else (1, 0, 0)
            lim = LIMITS.get(joint_name, LIMITS.get(seg))
            joint = Joint(joint_name, axis, *lim, pos=(0.0, 0.0, 0.0) if offset is None else (0.0, offset, 0.0))
            r = radius * (0.92 if seg == "distal" else 1.0)
            geoms = (Geom("capsule", (r, max(length / 2 - r * 0.5, 0.002)), (0.0, length / 2, 0.0), ALONG_Y, role="shell", rgba=rgba),)
            links.append(Link(name, parent, joint, finger=finger, geoms=geoms))
            segments[name] = {"length": length, "surface_z": r}
            parent, offset = name, length

    for i, (finger, (bx, by, lengths)) in enumerate(FINGERS.items()):
        lengths = [l * scale * finger_ratio[i] for l in lengths]
        knuckle = f"{finger}_knuckle"
        links.append(Link(knuckle, "palm", Joint(f"{finger}_abd", (0, 0, 1), *LIMITS["abd"], pos=(bx * scale, by * scale, 0.0)), finger=finger))
        chain(finger, ("proximal", "middle", "distal"), lengths, knuckle)
    bx, by, lengths = THUMB
    lengths = [l * scale * finger_ratio[4] for l in lengths]
    splay = matrix_to_quat(axis_angle((0, 0, 1), -THUMB_SPLAY))
    links.append(Link("thumb_base", "palm", Joint("thumb_abd", (0, 0, 1), *LIMITS["thumb_abd"], pos=(bx * scale, by * scale, 0.0), quat=tuple(splay)), finger="thumb"))
    chain("thumb", ("metacarpal", "proximal", "distal"), lengths, "thumb_base")

    hand = HandDescription(
        name="mtnet-synthetic-human-hand",
        fingers=["index", "middle", "ring", "little", "thumb"],
        links=links,
        sensors=[],
        domain="human",
        meta={"scale": float(scale), "skin_rgb": [float(v) for v in tone], "segments": segments},
    )
    hand.validate("human hand")
    return hand


def follow_robot_pose(
    robot: HandDescription,
    human: HandDescription,
    q_robot: np.ndarray,
    pose_error: np.ndarray | None = None,
) -> np.ndarray:
    """Joint angles (T, J_h) of the human hand imitating the robot's (T, J_r).

    Joints with the robot's name copy it; ``little_*`` copies ``ring_*``;
    any other human joint stays at 0. ``pose_error`` (J_h,) or (T, J_h) is
    added (the person's imprecision), and the result clipped to the limits.
    """
    q_robot = np.atleast_2d(q_robot)
    index = {name: i for i, name in enumerate(robot.joint_names)}
    out = np.zeros((q_robot.shape[0], human.n_joints))
    for j, name in enumerate(human.joint_names):
        source = name if name in index else name.replace("little_", "ring_", 1)
        if source in index:
            out[:, j] = q_robot[:, index[source]]
    if pose_error is not None:
        out = out + pose_error
    lim = human.joint_limits
    return np.clip(out, lim[:, 0], lim[:, 1])


def imitation_gaps(robot: HandDescription) -> list[str]:
    """What keeps a person from reproducing ``robot``'s episodes in the Hand
    dataset: :func:`follow_robot_pose` copies the robot's joints by name, and
    the objects a robot segment holds go with the human segment of its name
    (``meta.segments`` of both hands). So each link that carries a sensor must
    be a segment of both and its joint a joint of the human hand; a hand named
    otherwise got human sequences whose fingers did not follow and whose objects
    floated off them, without a word. Empty when the hand can be imitated."""
    human = human_hand()
    robot_seg, human_seg = robot.meta.get("segments") or {}, human.meta.get("segments") or {}
    human_joints = set(human.joint_names)
    gaps = []
    for name in dict.fromkeys(s.link for s in robot.sensors):
        link = robot.links[robot.link_index(name)]
        if link.joint is None:  # the palm: it moves with the hand, and the person's is where the robot's is
            continue
        if name not in human_seg:
            gaps.append(f"sensor link {name!r} is not a segment of the human hand")
        elif name not in robot_seg:
            gaps.append(f"sensor link {name!r} is not in the hand's meta.segments")
        elif link.joint.name not in human_joints:
            gaps.append(f"joint {link.joint.name!r} is not a joint of the human hand")
    return gaps
