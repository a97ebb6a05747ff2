"""Forward kinematics of a :class:`~mtnet.hand.description.HandDescription`."""

from __future__ import annotations

import numpy as np
import trimesh

from mtnet.geometry import axis_angle, quat_to_matrix, transform
from mtnet.hand.description import HandDescription


class Kinematics:
    """Poses the links and taxels of a hand for given joint angles.

    ``q`` is a (J,) vector in the order of ``hand.joint_names``; ``base`` is
    an optional 4x4 transform of the hand frame in the world.
    """

    def __init__(self, hand: HandDescription):
        self.hand = hand
        self._joint_of_link = []
        j = 0
        for link in hand.links:
            if link.joint is None:
                self._joint_of_link.append(-1)
            else:
                self._joint_of_link.append(j)
                j += 1
        self._parent = [hand.link_index(l.parent) if l.parent else -1 for l in hand.links]
        self._origin = []
        for link in hand.links:
            if link.joint is None:
                self._origin.append(transform(quat_to_matrix(link.quat), link.pos))
            else:
                self._origin.append(transform(quat_to_matrix(link.joint.quat), link.joint.pos))
        rest = self.link_transforms(np.zeros(hand.n_joints))
        self._rest_inv = np.linalg.inv(rest)
        self._taxel_link = hand.taxel_link

    def clip(self, q: np.ndarray) -> np.ndarray:
        lim = self.hand.joint_limits
        return np.clip(q, lim[:, 0], lim[:, 1])

    def link_transforms(self, q: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """(L, 4, 4) world transform of every link."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.hand.n_joints,):
            raise ValueError(f"expected {self.hand.n_joints} joint angles, got shape {q.shape}")
        out = np.empty((len(self.hand.links), 4, 4))
        for i, link in enumerate(self.hand.links):
            local = self._origin[i]
            if link.joint is not None:
                local = local @ transform(axis_angle(link.joint.axis, q[self._joint_of_link[i]]))
            parent = self._parent[i]
            out[i] = (out[parent] if parent >= 0 else (base if base is not None else np.eye(4))) @ local
        return out

    def taxel_frames(self, q: np.ndarray, base: np.ndarray | None = None, links: np.ndarray | None = None):
        """Posed taxel positions, normals and shear-u axes, each (N, 3), world frame.

        ``links``: the :meth:`link_transforms` of this pose, when the caller has them."""
        if links is None:
            links = self.link_transforms(q, base)
        rel = links @ self._rest_inv  # rest pose -> posed, per link
        t = rel[self._taxel_link]
        hand = self.hand
        pos = np.einsum("nij,nj->ni", t[:, :3, :3], hand.taxel_pos) + t[:, :3, 3]
        normal = np.einsum("nij,nj->ni", t[:, :3, :3], hand.taxel_normal)
        shear_u = np.einsum("nij,nj->ni", t[:, :3, :3], hand.taxel_shear_u)
        return pos, normal, shear_u

    def link_meshes(self, q: np.ndarray, base: np.ndarray | None = None, role: str | None = None) -> dict[str, trimesh.Trimesh]:
        """One posed trimesh per link (its primitives merged), world frame."""
        out = {}
        transforms = self.link_transforms(q, base)
        for link, t in zip(self.hand.links, transforms):
            parts = [geom_mesh(g) for g in link.geoms if role is None or g.role == role]
            if not parts:
                continue
            mesh = trimesh.util.concatenate(parts)
            mesh.apply_transform(t)
            out[link.name] = mesh
        return out


def geom_mesh(g) -> trimesh.Trimesh:
    """A trimesh of one primitive in its link frame, coloured by its rgba."""
    if g.kind == "box":
        mesh = trimesh.creation.box(extents=2 * np.asarray(g.size[:3]))
    elif g.kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=g.size[0])
    elif g.kind == "capsule":
        mesh = trimesh.creation.capsule(radius=g.size[0], height=2 * g.size[1], count=[12, 12])
    elif g.kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=g.size[0], height=2 * g.size[1], sections=16)
    else:  # validated before; keep the error explicit
        raise ValueError(f"unknown geom kind {g.kind!r}")
    mesh.apply_transform(transform(quat_to_matrix(g.quat), g.pos))
    mesh.visual.face_colors = (np.asarray(g.rgba) * 255).astype(np.uint8)
    return mesh
