"""Touching objects: their shapes, signed distances and how they meet a pad.

Each object class draws a size and an orientation in the *pad frame*
(x = the pad's shear-u axis, y = shear-v, z = its outward normal): the
object then approaches along -z. Four classes are "seen" (train, val and
test); the others are kept for the test split only ("unseen objects").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from mtnet.geometry import axis_angle

SEEN_OBJECTS = ("sphere", "capsule", "box_edge", "cylinder")
UNSEEN_OBJECTS = ("torus", "ellipsoid")
ALL_OBJECTS = SEEN_OBJECTS + UNSEEN_OBJECTS
# classes long enough to lie across two neighbouring pads (a dual touch)
ELONGATED_OBJECTS = ("capsule", "box_edge", "ellipsoid")


@dataclass(frozen=True)
class ObjectSpec:
    """One rigid object: a primitive ``kind`` with ``size`` (metres).

    kinds and sizes: ``sphere`` (r,), ``capsule`` (r, half length along z),
    ``cylinder`` (r, half length along z), ``box`` (half extents),
    ``ellipsoid`` (semi-axes), ``torus`` (ring radius, tube radius; axis z).
    ``name`` is the object class (``box_edge`` is a ``box`` met by an edge).
    """

    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.2, 1.0)
    friction: float = 0.5

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "size": [float(s) for s in self.size], "rgba": [float(c) for c in self.rgba], "friction": float(self.friction)}

    @classmethod
    def from_dict(cls, d: dict) -> "ObjectSpec":
        return cls(d["name"], d["kind"], tuple(d["size"]), tuple(d["rgba"]), float(d["friction"]))

    # ------------------------------------------------------------ geometry
    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (metres, negative inside) of (..., 3) points in the object frame."""
        s = self.size
        if self.kind == "sphere":
            return np.linalg.norm(p, axis=-1) - s[0]
        if self.kind == "capsule":
            q = p.copy()
            q[..., 2] -= np.clip(q[..., 2], -s[1], s[1])
            return np.linalg.norm(q, axis=-1) - s[0]
        if self.kind == "cylinder":
            d = np.stack([np.linalg.norm(p[..., :2], axis=-1) - s[0], np.abs(p[..., 2]) - s[1]], -1)
            return np.minimum(d.max(-1), 0) + np.linalg.norm(np.maximum(d, 0), axis=-1)
        if self.kind == "box":
            q = np.abs(p) - np.asarray(s)
            return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)
        if self.kind == "torus":
            q = np.stack([np.linalg.norm(p[..., :2], axis=-1) - s[0], p[..., 2]], -1)
            return np.linalg.norm(q, axis=-1) - s[1]
        if self.kind == "ellipsoid":
            r = np.asarray(s)
            k0 = np.linalg.norm(p / r, axis=-1)
            k1 = np.linalg.norm(p / (r * r), axis=-1)
            return k0 * (k0 - 1) / np.maximum(k1, 1e-12)
        raise ValueError(f"unknown object kind {self.kind!r}")

    def mesh(self) -> trimesh.Trimesh:
        s = self.size
        if self.kind == "sphere":
            return trimesh.creation.icosphere(subdivisions=3, radius=s[0])
        if self.kind == "capsule":
            return trimesh.creation.capsule(height=2 * s[1], radius=s[0], count=[24, 24])
        if self.kind == "cylinder":
            return trimesh.creation.cylinder(radius=s[0], height=2 * s[1], sections=32)
        if self.kind == "box":
            return trimesh.creation.box(extents=2 * np.asarray(s))
        if self.kind == "torus":
            return trimesh.creation.torus(major_radius=s[0], minor_radius=s[1], major_sections=48, minor_sections=16)
        if self.kind == "ellipsoid":
            m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
            m.apply_scale(np.asarray(s))
            return m
        raise ValueError(f"unknown object kind {self.kind!r}")


def _lying(yaw: float) -> np.ndarray:
    """Rotation that lays the object's z axis in the pad plane at ``yaw``."""
    return axis_angle((0, 0, 1), yaw) @ axis_angle((1, 0, 0), np.pi / 2)


def _tilt(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    axis = np.array([*rng.normal(size=2), 0.0])
    axis /= np.linalg.norm(axis)
    return axis_angle(axis, rng.uniform(0, max_angle))


def sample_object(name: str, rng: np.random.Generator) -> tuple[ObjectSpec, np.ndarray]:
    """Draw an object of class ``name`` and its rotation in the pad frame."""
    mm = 1e-3
    rgba = (*rng.uniform(0.15, 0.95, 3), 1.0)
    friction = rng.uniform(0.3, 0.9)
    yaw = rng.uniform(0, np.pi)
    if name == "sphere":
        spec = ObjectSpec(name, "sphere", (rng.uniform(3.5, 8) * mm,), rgba, friction)
        rot = axis_angle((0, 0, 1), yaw)
    elif name == "capsule":
        spec = ObjectSpec(name, "capsule", (rng.uniform(2.5, 4.5) * mm, rng.uniform(6, 15) * mm), rgba, friction)
        rot = _tilt(rng, 0.15) @ _lying(yaw)
    elif name == "box_edge":
        spec = ObjectSpec(name, "box", (rng.uniform(8, 15) * mm, rng.uniform(4, 8) * mm, rng.uniform(4, 8) * mm), rgba, friction)
        rot = axis_angle((0, 0, 1), yaw) @ axis_angle((1, 0, 0), np.pi / 4)  # an edge along x faces the pad
    elif name == "cylinder":  # a peg pressing with its flat end
        spec = ObjectSpec(name, "cylinder", (rng.uniform(2.5, 5) * mm, rng.uniform(8, 16) * mm), rgba, friction)
        rot = _tilt(rng, 0.12)
    elif name == "torus":
        spec = ObjectSpec(name, "torus", (rng.uniform(4.5, 7.5) * mm, rng.uniform(1.2, 2.2) * mm), rgba, friction)
        rot = _tilt(rng, 0.1)
    elif name == "ellipsoid":
        spec = ObjectSpec(name, "ellipsoid", (rng.uniform(3, 5) * mm, rng.uniform(7, 12) * mm, rng.uniform(3, 5) * mm), rgba, friction)
        rot = _tilt(rng, 0.3) @ axis_angle((0, 0, 1), yaw)
    else:
        raise ValueError(f"unknown object class {name!r}; known: {', '.join(ALL_OBJECTS)}")
    return spec, rot
