"""The default robot hand of DESIGN.md section 3.

Four fingers (index, middle, ring, thumb), 16 revolute joints, 11 tactile
sensors (one per finger segment: 3 x 3 fingers + 2 on the thumb) and 1,140
taxels at 1 mm pitch on the palmar pads: pads of rows x 10 columns, proximal
12 rows, middle 10, distal 8 (300 per finger), thumb 12 + 12 (240).

Hand frame: x across the palm towards the thumb, y along the fingers, z out
of the palm (the palmar normal). Metres and radians. This is the only module
that knows those numbers; everything else reads them from the description.
"""

from __future__ import annotations

import functools

import numpy as np

from mtnet.geometry import axis_angle, matrix_to_quat
from mtnet.hand.description import Geom, HandDescription, Joint, Link, Sensor

PITCH = 1.0e-3  # taxel pitch, metres
PAD_COLUMNS = 10
PAD_CURVATURE_RADIUS = 9.0e-3  # pads bulge across the finger like a fingertip
PAD_THICKNESS = 2.0e-3

SHELL_RGBA = (0.18, 0.19, 0.21, 1.0)
PAD_RGBA = (0.86, 0.86, 0.82, 1.0)

FINGER_WIDTH = 0.019
ALONG_Y = (0.7071068, -0.7071068, 0.0, 0.0)  # turns a geom's z axis along the finger (y)
FINGER_THICKNESS = 0.018

# finger -> (base x, base y, [(segment, length, pad rows), ...])
FINGERS = {
    "index": (0.026, 0.095, [("proximal", 0.045, 12), ("middle", 0.032, 10), ("distal", 0.026, 8)]),
    "middle": (0.0, 0.098, [("proximal", 0.048, 12), ("middle", 0.034, 10), ("distal", 0.027, 8)]),
    "ring": (-0.026, 0.095, [("proximal", 0.044, 12), ("middle", 0.031, 10), ("distal", 0.025, 8)]),
}
THUMB_BASE = (0.040, 0.028)
THUMB_SPLAY = 0.75  # radians the thumb's axis points away from the fingers' at rest
THUMB = [("proximal", 0.036, 12), ("distal", 0.031, 12)]
THUMB_METACARPAL = 0.036

LIMITS = {
    "abd": (-0.35, 0.35),
    "proximal": (-0.25, 1.6),
    "middle": (0.0, 1.7),
    "distal": (0.0, 1.5),
    "thumb_abd": (-0.3, 0.9),
    "thumb_rot": (-0.4, 1.2),
    "thumb_proximal": (-0.2, 1.3),
    "thumb_distal": (0.0, 1.4),
}


def pad_taxels(length: float, rows: int, surface_z: float):
    """Taxels of one pad in its link frame: positions, normals, shear-u.

    Rows run along the segment (y), columns across it on an arc of
    ``PAD_CURVATURE_RADIUS`` with 1 mm arc-length spacing, centred on the
    segment's middle.
    """
    y = length / 2 + (np.arange(rows) - (rows - 1) / 2) * PITCH
    s = (np.arange(PAD_COLUMNS) - (PAD_COLUMNS - 1) / 2) * PITCH
    theta = s / PAD_CURVATURE_RADIUS
    yy, tt = np.meshgrid(y, theta, indexing="ij")  # row-major: rows proximal -> distal
    x = PAD_CURVATURE_RADIUS * np.sin(tt)
    z = surface_z - PAD_CURVATURE_RADIUS * (1 - np.cos(tt))
    pos = np.stack([x, yy, z], -1).reshape(-1, 3)
    normal = np.stack([np.sin(tt), np.zeros_like(tt), np.cos(tt)], -1).reshape(-1, 3)
    shear_u = np.tile([0.0, 1.0, 0.0], (len(pos), 1))  # along the finger, distal
    return pos, normal, shear_u


def segment_geoms(length: float, rows: int | None) -> tuple[Geom, ...]:
    half_t = FINGER_THICKNESS / 2
    geoms = [
        Geom("box", (FINGER_WIDTH / 2, length / 2 - 0.001, half_t), (0.0, length / 2, 0.0), role="shell", rgba=SHELL_RGBA),
    ]
    if rows:
        # The pad is the top of a cylinder along the segment whose radius is
        # the taxels' arc, so the rendered skin and the taxels coincide.
        surface_z = half_t + PAD_THICKNESS - 0.0004
        geoms.append(
            Geom(
                "cylinder",
                (PAD_CURVATURE_RADIUS, rows * PITCH / 2 + 0.0008),
                (0.0, length / 2, surface_z - PAD_CURVATURE_RADIUS),
                ALONG_Y,
                role="pad",
                rgba=PAD_RGBA,
            )
        )
    return tuple(geoms)


def default_robot_hand() -> HandDescription:
    links: list[Link] = [
        Link(
            "palm",
            None,
            None,
            geoms=(
                Geom("box", (0.042, 0.049, 0.013), (0.0, 0.048, -0.013 + 0.002), role="shell", rgba=SHELL_RGBA),
                Geom("cylinder", (0.022, 0.02), (0.0, -0.015, -0.024), (0.7071068, 0.7071068, 0.0, 0.0), role="shell", rgba=SHELL_RGBA),
            ),
        )
    ]
    sensors: list[Sensor] = []
    pos, normal, shear, sensor_ids = [], [], [], []
    segment_meta: dict[str, dict] = {}
    surface_z = FINGER_THICKNESS / 2 + PAD_THICKNESS - 0.0004

    def add_segment(finger: str, segment: str, parent: str, joint: Joint, length: float, rows: int | None):
        name = f"{finger}_{segment}"
        links.append(Link(name, parent, joint, finger=finger, geoms=segment_geoms(length, rows)))
        segment_meta[name] = {"length": length, "surface_z": surface_z if rows else FINGER_THICKNESS / 2}
        return name

    fingers = ["index", "middle", "ring", "thumb"]
    for finger, (bx, by, segments) in FINGERS.items():
        knuckle = f"{finger}_knuckle"
        links.append(
            Link(knuckle, "palm", Joint(f"{finger}_abd", (0, 0, 1), *LIMITS["abd"], pos=(bx, by, -FINGER_THICKNESS / 2 + 0.002)), finger=finger)
        )
        parent, offset = knuckle, 0.0
        for segment, length, rows in segments:
            joint = Joint(f"{finger}_{segment}", (1, 0, 0), *LIMITS[segment], pos=(0.0, offset, 0.0))
            parent = add_segment(finger, segment, parent, joint, length, rows)
            offset = length
    # The thumb: an abduction joint about the palm normal, a rotation about its
    # own axis, then two flexion joints; its pads face the camera at rest.
    splay = matrix_to_quat(axis_angle((0, 0, 1), -THUMB_SPLAY))
    links.append(
        Link("thumb_base", "palm", Joint("thumb_abd", (0, 0, 1), *LIMITS["thumb_abd"], pos=(*THUMB_BASE, -FINGER_THICKNESS / 2 + 0.002), quat=tuple(splay)), finger="thumb")
    )
    add_segment("thumb", "metacarpal", "thumb_base", Joint("thumb_rot", (0, 1, 0), *LIMITS["thumb_rot"]), THUMB_METACARPAL, None)
    parent, offset = "thumb_metacarpal", THUMB_METACARPAL
    for segment, length, rows in THUMB:
        joint = Joint(f"thumb_{segment}", (1, 0, 0), *LIMITS[f"thumb_{segment}"], pos=(0.0, offset, 0.0))
        parent = add_segment("thumb", segment, parent, joint, length, rows)
        offset = length

    # Taxels are defined in each link's frame and moved to the hand frame at
    # the zero pose, which makes them the canonical "somatotopic map".
    hand = HandDescription(name="mtnet-default-robot-hand", fingers=fingers, links=links, sensors=[], domain="robot")
    from mtnet.hand.kinematics import Kinematics

    rest = Kinematics(hand).link_transforms(np.zeros(hand.n_joints))
    for finger, segments in [(f, s) for f, (_, _, s) in FINGERS.items()] + [("thumb", THUMB)]:
        for segment, length, rows in segments:
            link = f"{finger}_{segment}"
            t = rest[hand.link_index(link)]
            p, n, u = pad_taxels(length, rows, surface_z)
            sensors.append(Sensor(link, finger, link))
            pos.append(p @ t[:3, :3].T + t[:3, 3])
            normal.append(n @ t[:3, :3].T)
            shear.append(u @ t[:3, :3].T)
            sensor_ids.append(np.full(len(p), len(sensors) - 1))
    hand.sensors = sensors
    hand.taxel_pos = np.concatenate(pos)
    hand.taxel_normal = np.concatenate(normal)
    hand.taxel_shear_u = np.concatenate(shear)
    hand.taxel_sensor = np.concatenate(sensor_ids).astype(np.int64)
    hand.taxel_finger = hand.sensor_finger_index()[hand.taxel_sensor]
    hand.meta = {
        "description": "Default synthetic robot hand of Mirror Touch (DESIGN.md section 3).",
        "pitch_m": PITCH,
        "segments": segment_meta,
    }
    hand.validate("default robot hand")
    return hand



def framing(hand: HandDescription, point) -> tuple[np.ndarray, float]:
    """Where ``point``, placed for the default robot hand (metres, hand frame),
    goes for ``hand``, and the scale between them: the similarity that maps the
    box around the default hand's taxels at rest onto ``hand``'s (centre onto
    centre, diagonal onto diagonal). A camera target so moved, and its distance
    so scaled, frames ``hand`` as it framed the default one (the data's camera,
    the 3D view). The default hand gets ``point`` and 1.0 exactly, so what is
    framed for it does not move by a rounding."""
    point = np.asarray(point, dtype=np.float64)
    # by identity, not by the taxels' floats: the hand a generator worker gets back from its dict has them
    # rounded to 1e-9 m, which moved the default hand's camera by 1e-10 m
    if hand.identity() == _default_box_and_identity()[1]:
        return point, 1.0
    low, high = _taxel_box(hand)
    ref_low, ref_high = _default_box_and_identity()[0]
    ratio = float(np.linalg.norm(high - low) / np.linalg.norm(ref_high - ref_low))
    return (low + high) / 2 + ratio * (point - (ref_low + ref_high) / 2), ratio


@functools.cache
def _default_box_and_identity() -> tuple[tuple[np.ndarray, np.ndarray], str]:
    """The default hand's taxel box and identity, worked out once (generation frames every episode by them)."""
    hand = default_robot_hand()
    return _taxel_box(hand), hand.identity()


def _taxel_box(hand: HandDescription) -> tuple[np.ndarray, np.ndarray]:
    pos = np.asarray(hand.taxel_pos, dtype=np.float64)
    return pos.min(0), pos.max(0)
