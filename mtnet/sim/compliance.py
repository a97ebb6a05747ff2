"""Fingers that give way when pressed.

A real robot finger under position control is not rigid: a press bends it a
little about its joints, and that small motion is one of the few things a
camera can see of a touch (the contact itself is hidden behind the object,
and the last millimetres of an approach are below a pixel at 160 x 120).
Without it the synthetic frames just before and after a contact onset are
nearly identical, and no visual model can time a touch.

Each joint turns by the torque the contact forces on the links it carries
exert about its axis, through a saturating spring:

    dq_j = max_deflection * tanh(tau_j / torque_scale)

(about linear for light touches, a mechanical limit for hard presses). The
forces are those computed at the commanded pose; the object, held in the
touched link's frame by the episode script, moves with the finger, so the
indentation and hence the forces are unchanged by the deflection. Contacts
that span two fingers (the bar of a dual touch) are the exception: their
forces are not recomputed at the deflected pose.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mtnet.hand.kinematics import Kinematics


@dataclass(frozen=True)
class ComplianceParams:
    max_deflection: float = 0.06  # rad per joint (about 3.4 degrees; a finger has 3-4 joints in series)
    torque_scale: float = 0.3  # N m: the torque that gives tanh(1) of the maximum

    def to_dict(self) -> dict:
        return asdict(self)


def _carried_taxels(kin: Kinematics) -> list[tuple[int, int, np.ndarray]]:
    """(link index, joint index, mask of the taxels on that link or below it) per jointed link."""
    hand = kin.hand
    parent = [hand.link_index(link.parent) if link.parent else -1 for link in hand.links]
    below = []
    for i in range(len(hand.links)):
        chain, a = set(), i
        while a >= 0:
            chain.add(a)
            a = parent[a]
        below.append(chain)
    out = []
    j = 0
    for i, link in enumerate(hand.links):
        if link.joint is None:
            continue
        carried = [c for c in range(len(hand.links)) if i in below[c]]
        out.append((i, j, np.isin(hand.taxel_link, carried)))
        j += 1
    return out


def yielded_joints(kin: Kinematics, q: np.ndarray, base: np.ndarray, forces: np.ndarray, params: ComplianceParams = ComplianceParams()) -> np.ndarray:
    """(T, J) joint angles of the fingers giving way to ``forces`` (T, N, 3),
    each taxel's (normal, shear-u, shear-v) in newtons, normal positive when
    pressed; ``q`` (T, J) commanded angles, ``base`` (T, 4, 4) hand poses."""
    hand = kin.hand
    out = np.array(q, dtype=np.float64, copy=True)
    joints = _carried_taxels(kin)
    axes = [np.asarray(hand.links[i].joint.axis, dtype=np.float64) for i, _, _ in joints]
    for t in np.flatnonzero(np.abs(forces).reshape(len(forces), -1).max(1) > 0):
        links = kin.link_transforms(q[t], base[t])
        pos, normal, shear_u = kin.taxel_frames(q[t], base[t], links)
        shear_v = np.cross(normal, shear_u)
        f = forces[t].astype(np.float64)
        # the force on the finger: the press pushes into the pad (against its normal)
        on_finger = -f[:, :1] * normal + f[:, 1:2] * shear_u + f[:, 2:3] * shear_v
        for (i, j, carried), axis in zip(joints, axes):
            if not carried.any():
                continue
            origin, rot = links[i][:3, 3], links[i][:3, :3]
            torque = np.cross(pos[carried] - origin, on_finger[carried]).sum(0) @ (rot @ axis)
            out[t, j] += params.max_deflection * np.tanh(torque / params.torque_scale)
    return kin.clip(out)  # the limits broadcast over the frames
