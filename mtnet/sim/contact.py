"""Per-taxel 3-axis contact forces from indentation and friction.

The model (documented in docs/data-format.md, "How forces are made"):

* **Normal force.** Each taxel is indented by ``d = max(0, -sdf(taxel))``, the
  depth of the taxel inside the object. Its raw normal force is Hertz-like,
  ``k_n * (d / 1 mm) ** 1.5``, with ``d`` capped at the skin thickness
  (2 mm): a finger that moves into an object saturates its taxels rather
  than producing tens of newtons.
* **Shear (stick-slip).** Each taxel carries an elastic "bristle" per object:
  while in contact, the tangential sliding of the object's surface past the
  taxel deflects it, and the shear force is ``k_t * deflection``. When that
  exceeds ``mu * normal`` the taxel slips: the deflection is cut back to the
  friction cone. Out of contact the bristle relaxes to zero.
* **Spreading.** The skin over the taxels is an elastic layer: every taxel's
  raw 3-vector is spread over the taxels of the same sensor within
  ``spread_radius`` with Gaussian weights (sigma ``spread_sigma``), weights
  summing to one, so the total force is conserved. Spreading is linear and
  shares one kernel for all three components, so ``|shear| <= mu * normal``
  still holds per taxel after it (triangle inequality).
* **Contact state.** A sensor is in contact when its largest taxel force
  magnitude exceeds ``contact_threshold`` (0.05 N by default, the same
  threshold the metrics use).

Forces are returned in each taxel's own frame: (normal, shear-u, shear-v),
newtons, the normal component positive when pressed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from mtnet.hand.description import HandDescription
from mtnet.sim.objects import ObjectSpec

MM = 1e-3


@dataclass(frozen=True)
class ContactParams:
    normal_stiffness: float = 0.6  # N at 1 mm indentation, per taxel (before spreading)
    normal_exponent: float = 1.5
    shear_stiffness: float = 0.35  # N per mm of bristle deflection
    spread_sigma: float = 0.7e-3  # m
    spread_radius: float = 2.2e-3  # m
    contact_threshold: float = 0.05  # N
    # The skin over the taxels is this thick: deeper, an object meets the
    # rigid finger, which this model does not simulate; the reading saturates.
    max_indentation: float = 2.0e-3  # m

    def to_dict(self) -> dict:
        return asdict(self)


def spreading_matrix(hand: HandDescription, sigma: float, radius: float) -> sparse.csr_matrix:
    """(N, N) matrix S with F_spread = S @ F_raw; columns sum to one."""
    pos = hand.taxel_pos
    tree = cKDTree(pos)
    pairs = tree.query_pairs(radius, output_type="ndarray")
    same = hand.taxel_sensor[pairs[:, 0]] == hand.taxel_sensor[pairs[:, 1]]
    pairs = pairs[same]
    d2 = ((pos[pairs[:, 0]] - pos[pairs[:, 1]]) ** 2).sum(1)
    w = np.exp(-d2 / (2 * sigma**2))
    n = hand.n_taxels
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    vals = np.concatenate([w, w, np.ones(n)])
    m = sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))
    colsum = np.asarray(m.sum(axis=0)).ravel()
    return (m @ sparse.diags(1.0 / colsum)).tocsr()


class ContactModel:
    """Stateful contact simulation of one hand against a fixed set of objects."""

    def __init__(self, hand: HandDescription, objects: list[ObjectSpec], params: ContactParams | None = None):
        self.hand = hand
        self.objects = list(objects)
        self.params = params or ContactParams()
        self.spread = spreading_matrix(hand, self.params.spread_sigma, self.params.spread_radius)
        self.reset()

    def reset(self) -> None:
        n, o = self.hand.n_taxels, len(self.objects)
        self._bristle = np.zeros((o, n, 3))  # world-frame tangential deflection, metres
        self._prev_local: list[np.ndarray | None] = [None] * o

    def step(self, taxel_pos: np.ndarray, taxel_normal: np.ndarray, taxel_shear_u: np.ndarray, object_poses: list[np.ndarray | None]) -> np.ndarray:
        """Advance one frame; return (N, 3) forces (normal, shear-u, shear-v) in newtons.

        ``object_poses[k]`` is the 4x4 world pose of object k this frame, or
        None when it is out of the scene.
        """
        p = self.params
        n = self.hand.n_taxels
        raw_world = np.zeros((n, 3))
        for k, (spec, pose) in enumerate(zip(self.objects, object_poses)):
            if pose is None:
                self._bristle[k] = 0
                self._prev_local[k] = None
                continue
            rot, centre = pose[:3, :3], pose[:3, 3]
            local = (taxel_pos - centre) @ rot  # taxels in the object frame
            depth = np.clip(-spec.sdf(local), 0.0, p.max_indentation)
            touching = depth > 0
            fn = p.normal_stiffness * (depth / MM) ** p.normal_exponent
            bristle = self._bristle[k]
            prev = self._prev_local[k]
            if prev is not None:
                # Sliding of the object's surface past each taxel since the last frame.
                slide = (prev - local) @ rot.T
                slide -= np.einsum("ij,ij->i", slide, taxel_normal)[:, None] * taxel_normal
                bristle += slide
            # keep the bristle tangent to the (possibly rotated) surface
            bristle -= np.einsum("ij,ij->i", bristle, taxel_normal)[:, None] * taxel_normal
            bristle[~touching] = 0
            shear = p.shear_stiffness * bristle / MM
            limit = spec.friction * fn
            mag = np.linalg.norm(shear, axis=1)
            slip = mag > limit
            scale = np.where(slip, limit / np.maximum(mag, 1e-12), 1.0)
            shear *= scale[:, None]
            bristle *= scale[:, None]  # slipping taxels stay on the friction cone
            self._prev_local[k] = local
            raw_world += fn[:, None] * taxel_normal + shear
        shear_v = np.cross(taxel_normal, taxel_shear_u)
        raw = np.stack(
            [
                np.einsum("ij,ij->i", raw_world, taxel_normal),
                np.einsum("ij,ij->i", raw_world, taxel_shear_u),
                np.einsum("ij,ij->i", raw_world, shear_v),
            ],
            axis=1,
        )
        return np.asarray(self.spread @ raw)

    def sensor_contact(self, forces: np.ndarray) -> np.ndarray:
        """(..., N, 3) forces -> (..., S) bool contact state per sensor."""
        return sensor_max_force(self.hand, forces) > self.params.contact_threshold


def sensor_max_force(hand: HandDescription, forces: np.ndarray) -> np.ndarray:
    """(..., N, 3) forces -> (..., S) largest taxel force magnitude on each sensor."""
    from mtnet.metrics import sensor_max

    return sensor_max(np.linalg.norm(forces, axis=-1), hand.taxel_sensor, hand.n_sensors)
