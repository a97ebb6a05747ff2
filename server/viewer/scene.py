"""The 3D hand of the demo, drawn into one viser scene (one browser tab's, or a recording's).

What is drawn: one mesh per link of the hand description, posed by its
kinematics; the taxels as one point cloud coloured by force magnitude; a
colour bar with its scale; optional force arrows for the strongest taxels;
and the fingers flicking when the reflex simulator fires.

Scene units are decimetres (the hand's metres x ``SCALE``) and the hand is
moved so that its middle sits at the origin (``CENTRE``), so that viser's
default camera frames the ~0.2 m hand: a standalone recording carries no
camera settings.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from mtnet.geometry import matrix_to_quat
from mtnet.hand.description import HandDescription
from mtnet.hand.kinematics import Kinematics, geom_mesh
from mtnet.hand.robot import framing

SCALE = 10.0
CENTRE = np.array([0.0, 0.1, 0.0])  # metres, hand frame: about the middle of the palm and fingers
FLICK_S = 0.35  # a flick: the finger curls and comes back within this time
FLICK_LEVELS = 12  # a flick's poses are precomputed at this many steps (per finger), so a frame costs a look-up
# joint angle (rad) added at the peak of a flick, by the joint's segment
FLICK_RAD = {"proximal": 0.9, "middle": 0.7, "distal": 0.5}
COLORMAP = "YlOrRd"  # pale yellow (no force) to dark red: untouched taxels still show on the dark pads
ARROWS_TOP = 24  # while playing, arrows for this many strongest taxels (all of them cost ~9x a colour update)
ARROW_MIN_N = 0.02  # no arrow below this force
ARROW_LEN_PER_N = 0.25  # scene units per newton


def colour_lut(name: str = COLORMAP) -> np.ndarray:
    """(256, 3) uint8, from matplotlib's colour map (index 0: no force)."""
    from matplotlib import colormaps

    return (colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3] * 255).round().astype(np.uint8)


LUT = colour_lut()


NO_VALUE = 256  # the colour index of a taxel without a prediction (grey)
LUT_NO_VALUE = np.vstack([LUT, [[150, 150, 150]]]).astype(np.uint8)


def colour_index(magnitude: np.ndarray, scale_max: float) -> np.ndarray:
    """Force magnitudes (N, any shape) -> uint16 indices into ``LUT_NO_VALUE`` (NaN -> ``NO_VALUE``)."""
    m = np.asarray(magnitude, np.float32)
    idx = np.clip(np.nan_to_num(m, nan=0.0) / max(scale_max, 1e-9) * 255.0, 0, 255).astype(np.uint16)
    idx[np.isnan(m)] = NO_VALUE
    return idx


def colours(magnitude: np.ndarray, scale_max: float) -> np.ndarray:
    """Per-taxel force magnitudes (N) -> (N, 3) uint8 colours; NaN (no prediction) is grey."""
    return LUT_NO_VALUE[colour_index(magnitude, scale_max)]


def nice_scale(peak: float, floor: float = 0.1) -> float:
    """The colour scale's top: the peak rounded up to 1, 2 or 5 x 10^k, at least ``floor`` N."""
    peak = max(float(peak), floor)
    e = 10 ** math.floor(math.log10(peak))
    for m in (1, 2, 2.5, 5, 10):
        if peak <= m * e + 1e-12:
            return m * e
    return 10 * e


def colourbar_image(scale_max: float, height: int = 480, width: int = 380) -> np.ndarray:
    """An RGB image of the colour scale with its ticks in newtons (drawn with OpenCV). Its labels are
    drawn large: the scene shows the image about 100 pixels tall at a laptop's size."""
    import cv2

    top = 80
    img = np.full((height + top + 40, width, 3), 255, np.uint8)
    bar = LUT[np.linspace(255, 0, height).astype(int)]  # top = strongest
    img[top : top + height, 16:70] = bar[:, None, :]
    cv2.rectangle(img, (16, top), (70, top + height - 1), (90, 90, 90), 1)
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = int(top + (1 - frac) * (height - 1))
        cv2.line(img, (70, y), (84, y), (0, 0, 0), 2)
        cv2.putText(img, f"{frac * scale_max:.2g} N", (92, y + 18), cv2.FONT_HERSHEY_SIMPLEX, 1.6, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(img, "force", (14, 48), cv2.FONT_HERSHEY_SIMPLEX, 1.6, (0, 0, 0), 4, cv2.LINE_AA)
    return np.ascontiguousarray(img[::-1])  # viser draws an image's first row at the bottom of its plane (with +y up)


@dataclass
class HandGeometry:
    """What drawing needs from a hand description, computed once per hand.

    The hand's meshes are a tree that follows the kinematic chain: one node per link,
    named by its path from the root (``/hand/palm/index_knuckle/index_proximal/...``),
    holding the link's transform relative to its parent and its mesh. A flick then sends
    only the few flexing links' rotations (and the moved taxel positions).
    """

    hand: HandDescription
    kin: Kinematics = field(init=False)
    paths: list[str] = field(init=False)  # per link, its scene node
    meshes: dict[int, trimesh.Trimesh] = field(init=False)  # per link with geometry, in its frame (scene units)
    flick_joints: list[list[tuple[int, float]]] = field(init=False)  # per finger: [(joint index, peak angle)]

    def __post_init__(self):
        h = self.hand
        self.kin = Kinematics(h)
        # a hand of another size or place is framed as the default one (the camera is the page's, fixed)
        self.centre, ratio = framing(h, CENTRE)
        self.scale = SCALE / ratio
        self.paths = []
        for link in h.links:
            parent = self.paths[h.link_index(link.parent)] if link.parent else "/hand"
            self.paths.append(f"{parent}/{link.name}")
        self.meshes = {}
        for i, link in enumerate(h.links):
            parts = [geom_mesh(g) for g in link.geoms]
            if parts:
                m = trimesh.util.concatenate(parts)
                m.apply_scale(self.scale)
                self.meshes[i] = m
        self.joint_link = {}
        j = 0
        for i, link in enumerate(h.links):
            if link.joint is not None:
                self.joint_link[j] = i
                j += 1
        self.flick_joints = [flick_joints(h, finger) for finger in h.fingers]
        self.rest_q = np.clip(np.zeros(h.n_joints), h.joint_limits[:, 0], h.joint_limits[:, 1])
        self._flick_cache()

    def _flick_cache(self) -> None:
        """Per finger and flick level: its flexing links' local poses and its taxels' points."""
        h = self.hand
        self.finger_taxels = [np.flatnonzero(h.taxel_finger == f) for f in range(h.n_fingers)]
        self.flick_links = [[self.joint_link[j] for j, _ in js] for js in self.flick_joints]
        self.flick_poses, self.flick_points = [], []
        for f in range(h.n_fingers):
            poses, points = [], []
            for level in range(FLICK_LEVELS + 1):
                amount = np.zeros(h.n_fingers)
                amount[f] = level / FLICK_LEVELS
                q = self.pose(amount)
                poses.append(self.local_poses(q, self.flick_links[f]))
                pos, normal, _ = self.taxel_frames(q)
                points.append((pos + normal * 0.004)[self.finger_taxels[f]].astype(np.float32))
            self.flick_poses.append(poses)
            self.flick_points.append(points)

    def pose(self, flick: np.ndarray) -> np.ndarray:
        """Joint angles for per-finger flick amounts in [0, 1]."""
        q = self.rest_q.copy()
        for f, js in enumerate(self.flick_joints):
            for j, peak in js:
                q[j] += float(flick[f]) * peak
        return self.kin.clip(q)

    def local_poses(self, q: np.ndarray, links=None) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per link (or the given ones): (wxyz, position) relative to its parent node, scene units.
        The root is placed so that the hand's middle (``self.centre``) is at the origin."""
        t = self.kin.link_transforms(q)
        out = {}
        for i in range(len(self.hand.links)) if links is None else links:
            link = self.hand.links[i]
            if link.parent:
                rel = np.linalg.inv(t[self.hand.link_index(link.parent)]) @ t[i]
                pos = rel[:3, 3] * self.scale
            else:
                rel = t[i]
                pos = (rel[:3, 3] - self.centre) * self.scale
            out[i] = (np.asarray(matrix_to_quat(rel[:3, :3])), pos)
        return out

    def link_poses(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per drawn link: its world (wxyz, position in scene units)."""
        t = self.kin.link_transforms(q)
        return {self.hand.links[i].name: (np.asarray(matrix_to_quat(t[i, :3, :3])), (t[i, :3, 3] - self.centre) * self.scale)
                for i in self.meshes}  # fmt: skip

    def taxel_frames(self, q: np.ndarray):
        pos, normal, shear_u = self.kin.taxel_frames(q)
        return (pos - self.centre) * self.scale, normal, shear_u


def flick_joints(hand: HandDescription, finger: str) -> list[tuple[int, float]]:
    """The joints a flick of ``finger`` bends, with their peak angles: those named
    FINGER_proximal / _middle / _distal (the default hand's; its sideways joints
    stay), else the finger's last three joints, tip inwards, given the distal,
    middle and proximal angles in turn (a sideways joint sits at a finger's root;
    a hand named otherwise did not flick at all)."""
    names = hand.joint_names
    named = [(j, FLICK_RAD[n[len(finger) + 1 :]]) for j, n in enumerate(names)
             if n.startswith(finger + "_") and n[len(finger) + 1 :] in FLICK_RAD]  # fmt: skip
    if named:
        return named
    joints = [link.joint.name for link in hand.links if link.joint is not None and link.finger == finger]
    from_tip = list(reversed(FLICK_RAD.values()))  # distal, middle, proximal
    return sorted((names.index(n), from_tip[k]) for k, n in enumerate(reversed(joints[-len(from_tip):])))


def flick_amounts(events: list[dict], fingers: list[str], t: float) -> np.ndarray:
    """Per finger, how far into a flick it is at time ``t`` (0: at rest, 1: the peak).

    A flick is a half sine over ``FLICK_S`` from the event's time."""
    out = np.zeros(len(fingers))
    for e in events:  # FlickEvent.to_dict(): time, frame, finger (index), finger_name, force, peak
        dt = t - float(e["time"])
        f = int(e["finger"])
        if 0.0 <= dt < FLICK_S and 0 <= f < len(out):
            out[f] = max(out[f], math.sin(math.pi * dt / FLICK_S))
    return out


def flick_levels(flick: np.ndarray) -> np.ndarray:
    """Per-finger flick amounts in [0, 1] -> the precomputed pose levels drawn (0..FLICK_LEVELS)."""
    return np.rint(np.clip(flick, 0, 1) * FLICK_LEVELS).astype(int)


def world_forces(forces: np.ndarray, normal: np.ndarray, shear_u: np.ndarray) -> np.ndarray:
    """Taxel-frame forces (normal, shear-u, shear-v) -> hand-frame vectors (N, 3)."""
    shear_v = np.cross(normal, shear_u)
    return forces[:, :1] * normal + forces[:, 1:2] * shear_u + forces[:, 2:3] * shear_v


def _fast_updates(handle) -> bool:
    """Whether the installed viser has the internals the fast property updates use (viser 1.1.1 does)."""
    return all(hasattr(x, a) for x, a in ((handle, "_impl"), (handle, "_queue_update"))) and hasattr(
        getattr(handle._impl, "api", None), "_queue_scene_message")  # fmt: skip


class HandView:
    """The hand in one viser scene (``client.scene`` for a browser tab, ``server.scene`` for a recording).

    ``show(magnitude, flick, forces, arrows)`` draws one frame and sends only what changed:
    the colours (~3.5 kB for 1,140 taxels) when they changed, the rotations of the links a
    flick moves and the taxels' new positions, the arrows when asked for.

    A frame is drawn at 30 Hz for every viewer, so the two updates of every frame skip viser's
    generic property path (casting, comparing with the old value, copying twice: ~half of a
    colour update's cost, and ~three quarters of a rotation's): the colours and the flicked
    links' rotations are queued as viser's own update messages, the handles' stored values
    kept in step (``_fast_updates``; the generic path is used where viser lacks the internals).
    A frame's several messages (a flick) are queued in one ``atomic`` block: one wake-up of
    viser's event loop instead of one per message.
    """

    def __init__(self, scene, geom: HandGeometry, scale_max: float, point_size: float = 0.008, atomic=None):
        """``atomic``: the scene's grouping context (``client.atomic`` or ``server.atomic``); None: none."""
        self.scene, self.geom, self.scale_max = scene, geom, scale_max
        self._atomic = atomic or contextlib.nullcontext
        self._levels = np.zeros(geom.hand.n_fingers, dtype=int)  # each finger's flick level
        self._q = geom.pose(np.zeros(geom.hand.n_fingers))  # the rest pose
        scene.set_up_direction("+y")
        self.nodes = []
        for i, (wxyz, pos) in sorted(geom.local_poses(self._q).items()):
            self.nodes.append(scene.add_frame(geom.paths[i], show_axes=False, wxyz=wxyz, position=pos))
            if i in geom.meshes:
                scene.add_mesh_trimesh(geom.paths[i] + "/mesh", geom.meshes[i])
        # one point cloud for all taxels: one message per colour update (each message has a fixed
        # cost of ~0.15 ms in viser, more than the 3.4 kB of colours); during a flick its points move
        pos, normal, _ = geom.taxel_frames(self._q)
        self._points = (pos + normal * 0.004).astype(np.float32)
        self.taxels = scene.add_point_cloud(
            # grey until a prediction arrives (yellow is a measured 0 N)
            "/taxels", points=self._points, colors=colours(np.full(geom.hand.n_taxels, np.nan), scale_max),
            point_size=point_size, point_shape="circle", point_shading="flat", precision="float32",
        )  # fmt: skip
        self._last: np.ndarray | None = None
        self._fast = _fast_updates(self.taxels) and all(_fast_updates(n) for n in self.nodes)
        if self._fast:
            from viser import _messages

            self._orientation_message = _messages.SetOrientationMessage
        self.arrows = None
        self.legend = scene.add_image("/legend", colourbar_image(scale_max), render_width=0.76, render_height=1.2,
                                      format="png", position=(-1.3, 0.2, 0.0))  # fmt: skip

    @property
    def flick_levels(self) -> list[int]:
        """Per finger, the flick pose drawn (0: at rest .. FLICK_LEVELS: the peak)."""
        return self._levels.tolist()

    def set_scale(self, scale_max: float) -> None:
        if scale_max != self.scale_max:
            self.scale_max = scale_max
            self.legend.image = colourbar_image(scale_max)
            self._last = None

    def show(self, magnitude: np.ndarray, flick: np.ndarray | None = None, forces: np.ndarray | None = None,
             arrows: str = "off") -> None:  # fmt: skip
        """One frame: per-taxel force magnitudes (or their ``colour_index``), per-finger flick amounts, the
        forces (N, 3) for the arrows. ``arrows``: "off", "top" (the strongest taxels) or "all" (every
        taxel over ARROW_MIN_N)."""
        levels = None if flick is None else flick_levels(flick)
        moved = () if levels is None else np.flatnonzero(levels != self._levels)
        # ``magnitude`` may come as colour indices already (a job's frames are indexed once, at load)
        idx = magnitude if magnitude.dtype == np.uint16 else colour_index(magnitude, self.scale_max)
        recolour = self._last is None or not np.array_equal(idx, self._last)
        arrows_due = arrows != "off" or self.arrows is not None
        several = (len(moved) > 0) + recolour + arrows_due > 1
        with self._atomic() if several else contextlib.nullcontext():
            if len(moved):
                g = self.geom
                for f in moved:
                    for i, (wxyz, _) in g.flick_poses[f][levels[f]].items():
                        # a joint turns its link about the link's own origin: only the rotation changes
                        self._set_wxyz(self.nodes[i], wxyz)
                    self._points[g.finger_taxels[f]] = g.flick_points[f][levels[f]]
                self._set_array("points", self._points.copy())  # a copy: viser keeps the array it is given
                self._levels = levels
            if recolour:
                self._set_array("colors", LUT_NO_VALUE.take(idx, axis=0))  # take: ~3x faster than fancy indexing here
                self._last = idx
            if arrows_due:
                self._show_arrows(forces, arrows)

    def _set_array(self, name: str, value: np.ndarray) -> None:
        """The taxels' ``colors`` or ``points`` = ``value``, a fresh array of the stored dtype and shape."""
        h = self.taxels
        if not self._fast:
            setattr(h, name, value)
            return
        stored = getattr(h._impl.props, name)
        if stored.shape == value.shape and stored.dtype == value.dtype:
            stored[:] = value  # the handle's value, kept as viser's own setter keeps it
        else:
            setattr(h._impl.props, name, value.copy())
        h._queue_update(name, value)  # ``value`` is this frame's own array: viser may keep it

    def _set_wxyz(self, node, wxyz: np.ndarray) -> None:
        if not self._fast:
            node.wxyz = wxyz
            return
        node._impl.wxyz[:] = wxyz
        node._impl.api._queue_scene_message(self._orientation_message(node._impl.name, tuple(map(float, wxyz))))

    def _show_arrows(self, forces, mode: str) -> None:
        if self.arrows is not None:
            self.arrows.remove()
            self.arrows = None
        if mode == "off" or forces is None:
            return
        m = np.nan_to_num(np.linalg.norm(np.asarray(forces, np.float32), axis=-1))
        idx = np.flatnonzero(m > ARROW_MIN_N)
        if mode == "top" and len(idx) > ARROWS_TOP:
            idx = idx[np.argsort(m[idx])[-ARROWS_TOP:]]
        if len(idx) == 0:
            return
        pos, normal, shear_u = self.geom.taxel_frames(self.geom.pose(self._levels / FLICK_LEVELS))
        f = world_forces(np.nan_to_num(forces[idx]), normal[idx], shear_u[idx])
        # the object presses on the skin: the arrow ends at the taxel and points into it
        # (a pressed taxel's normal component is positive, along its outward normal)
        end = pos[idx] + normal[idx] * 0.004
        start = end + f * ARROW_LEN_PER_N * SCALE
        self.arrows = self.scene.add_arrows(
            "/arrows", points=np.stack([start, end], axis=1).astype(np.float32), colors=colours(m[idx], self.scale_max),
            shaft_radius=0.004, head_radius=0.009, head_length=0.015,
        )  # fmt: skip
