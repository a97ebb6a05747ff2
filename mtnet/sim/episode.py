"""Scripted touch episodes at 30 Hz, and their reproduction by a human hand.

An episode is a short interaction: one object makes one to three touch
events on the hand (approach, press, shear, release, retreat), sometimes
across two sensors at once, sometimes stopping just short of contact (a
near miss); the hand moves a little throughout, and a distractor object may
pass in front of it without touching. The object's trajectory during an
event is held in the frame of the touched link, so it follows the finger as
it moves; that also lets a human hand reproduce the episode on its own
fingers with its own timing (:func:`reproduce_by_human`).

Everything here is kinematics: forces come from :mod:`mtnet.sim.contact`,
pixels from :mod:`mtnet.sim.render`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mtnet.geometry import axis_angle, matrix_to_pose, quat_to_matrix, transform
from mtnet.hand.description import HandDescription
from mtnet.hand.kinematics import Kinematics
from mtnet.sim.objects import ELONGATED_OBJECTS, SEEN_OBJECTS, UNSEEN_OBJECTS, ObjectSpec, sample_object

FPS = 30
MM = 1e-3
WORLD = -1  # anchor value: pose given in the world frame
HIDDEN = -2  # anchor value: object not in the scene


@dataclass
class EpisodeScript:
    """The kinematic content of one episode (either domain).

    ``object_anchor[t, k]`` is the link index object k's pose is held in at
    frame t (``WORLD`` or ``HIDDEN`` otherwise); ``object_local[t, k]`` the
    4x4 pose in that frame.
    """

    q: np.ndarray  # (T, J)
    base: np.ndarray  # (T, 4, 4)
    objects: list[ObjectSpec]
    object_anchor: np.ndarray  # (T, O) int
    object_local: np.ndarray  # (T, O, 4, 4)
    events: list[dict] = field(default_factory=list)
    primary_object: str = ""

    @property
    def n_frames(self) -> int:
        return int(self.q.shape[0])

    def object_world(self, kin: Kinematics, t: int, links: np.ndarray | None = None) -> list[np.ndarray | None]:
        """World 4x4 pose of every object at frame t (None when hidden)."""
        if links is None:
            links = kin.link_transforms(self.q[t], self.base[t])
        out: list[np.ndarray | None] = []
        for k in range(len(self.objects)):
            a = int(self.object_anchor[t, k])
            if a == HIDDEN:
                out.append(None)
            elif a == WORLD:
                out.append(self.object_local[t, k])
            else:
                out.append(links[a] @ self.object_local[t, k])
        return out


def ease(x: np.ndarray) -> np.ndarray:
    """Smooth 0 -> 1 ramp (cosine), clipped."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0.0, 1.0))


# ----------------------------------------------------------------- hand motion
def sample_hand_motion(hand: HandDescription, rng: np.random.Generator, n_frames: int):
    """Joint angles (T, J) and base transforms (T, 4, 4) of a gently moving hand."""
    lim = hand.joint_limits
    symmetric = np.isclose(lim[:, 0], -lim[:, 1], atol=0.15)
    q0 = np.where(symmetric, rng.uniform(-0.1, 0.1, len(lim)), rng.uniform(0.0, 0.35, len(lim)))
    t = np.arange(n_frames) / FPS
    moving = rng.random() < 0.7
    amp = rng.uniform(0.02, 0.12, len(lim)) * moving
    freq = rng.uniform(0.3, 1.0, len(lim))
    phase = rng.uniform(0, 2 * np.pi, len(lim))
    q = q0 + amp * np.sin(2 * np.pi * freq * t[:, None] + phase)
    q = np.clip(q, lim[:, 0], lim[:, 1])

    trans_amp = rng.uniform(0, 4 * MM, 3) * moving
    rot_amp = rng.uniform(0, 0.04, 3) * moving
    bf = rng.uniform(0.2, 0.7, 6)
    bp = rng.uniform(0, 2 * np.pi, 6)
    base = np.empty((n_frames, 4, 4))
    for i, ti in enumerate(t):
        shift = trans_amp * np.sin(2 * np.pi * bf[:3] * ti + bp[:3])
        angles = rot_amp * np.sin(2 * np.pi * bf[3:] * ti + bp[3:])
        rot = axis_angle((1, 0, 0), angles[0]) @ axis_angle((0, 1, 0), angles[1]) @ axis_angle((0, 0, 1), angles[2])
        base[i] = transform(rot, shift)
    return q, base


# ----------------------------------------------------------------- touch events
def annotate_events(events: list[dict], contact: np.ndarray, sensor_names: list[str]) -> list[dict]:
    """The script's events with what the forces made of them: each event's
    ``touched``, the sensors it names that went into contact within its frames
    (a dual bar may reach one pad of the two, a light press none), and an
    ``incidental`` event for each run of a sensor's contact frames that no
    event touching that sensor covers (a large object held still while the
    fingers move into it, or one that brushes a neighbouring pad). So every
    sensor-frame in contact lies in an event whose ``touched`` names it.

    ``contact``: (T, S) bool, the episode's sensor contact states."""
    index = {name: k for k, name in enumerate(sensor_names)}
    covered = np.zeros_like(contact, dtype=bool)
    out = []
    for ev in events:
        frames = slice(int(ev["start"]), int(ev["end"]) + 1)
        touched = [name for name in ev["sensors"] if contact[frames, index[name]].any()]
        for name in touched:
            covered[frames, index[name]] = True
        out.append({**ev, "touched": touched})
    stray = contact & ~covered
    for k in np.flatnonzero(stray.any(axis=0)):
        frames = np.flatnonzero(stray[:, k])
        for run in np.split(frames, np.flatnonzero(np.diff(frames) > 1) + 1):
            name = sensor_names[k]
            out.append({"kind": "incidental", "sensors": [name], "touched": [name], "start": int(run[0]), "end": int(run[-1])})
    return sorted(out, key=lambda ev: (ev["start"], ev["kind"] == "incidental"))


def sensor_centre_taxel(hand: HandDescription, sensor: int) -> int:
    idx = hand.sensor_taxels(sensor)
    c = hand.taxel_pos[idx].mean(0)
    return int(idx[np.argmin(((hand.taxel_pos[idx] - c) ** 2).sum(1))])


def dual_sensor_pairs(hand: HandDescription, max_distance: float = 0.032) -> list[tuple[int, int]]:
    """Pairs of sensors on different fingers whose pads lie side by side."""
    pairs = []
    centres = [hand.taxel_pos[hand.sensor_taxels(s)].mean(0) for s in range(hand.n_sensors)]
    normals = [hand.taxel_normal[hand.sensor_taxels(s)].mean(0) for s in range(hand.n_sensors)]
    for a in range(hand.n_sensors):
        for b in range(a + 1, hand.n_sensors):
            if hand.sensors[a].finger == hand.sensors[b].finger:
                continue
            na, nb = normals[a] / np.linalg.norm(normals[a]), normals[b] / np.linalg.norm(normals[b])
            if np.linalg.norm(centres[a] - centres[b]) <= max_distance and na @ nb > 0.9:
                pairs.append((a, b))
    return pairs


def contact_height(spec: ObjectSpec, rot: np.ndarray, targets: np.ndarray, centre: np.ndarray, normal: np.ndarray) -> float:
    """Height h along ``normal`` above ``centre`` at which the object (rotation
    ``rot``), coming down from above, first touches any of ``targets``.

    Marches down in 0.5 mm steps (so a ring or a concave shape cannot fool
    it), then bisects the last step.
    """

    def gap(h: float) -> float:
        local = (targets - (centre + normal * h)) @ rot
        return float(spec.sdf(local).min())

    hi = 0.08
    for lo in np.arange(hi - 0.5 * MM, -0.04, -0.5 * MM):
        if gap(lo) <= 0:
            break
        hi = lo
    else:
        raise ValueError(f"{spec.name} never reaches the target pad")
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if gap(mid) > 0:
            hi = mid
        else:
            lo = mid
    return hi


def _phase_lengths(rng: np.random.Generator, budget: int) -> list[int]:
    """approach, press, hold/shear, release, retreat frame counts within ``budget``."""
    want = np.array([rng.integers(5, 11), rng.integers(3, 7), rng.integers(4, 13), rng.integers(3, 7), rng.integers(4, 9)], dtype=float)
    if want.sum() > budget:
        want *= budget / want.sum()
    return [max(2, int(round(w))) for w in want]


def bar_across(primary_object: str, spec: ObjectSpec, half_span: float, rng: np.random.Generator):
    """An elongated object long enough to lie across two pads ``2 * half_span``
    apart, and its rotation in the pad frame (long axis along x).

    Elongated primary classes keep their class; round ones become a capsule, or
    an ellipsoid where the primary class is an unseen one (the torus), so that
    an episode of an unseen object holds no class the training split shows.
    """
    if primary_object in ELONGATED_OBJECTS:
        bar = primary_object
    else:
        bar = "ellipsoid" if primary_object in UNSEEN_OBJECTS else "capsule"
    bar_spec, _ = sample_object(bar, rng)
    size = list(bar_spec.size)
    if bar == "capsule":
        size[1] = half_span + rng.uniform(3, 7) * MM
        rot = axis_angle((0, 1, 0), np.pi / 2)
    elif bar == "box_edge":
        size[0] = half_span + rng.uniform(4, 8) * MM
        rot = axis_angle((1, 0, 0), np.pi / 4)
    else:
        size[1] = half_span + rng.uniform(6, 9) * MM
        rot = axis_angle((0, 0, 1), np.pi / 2)
    return ObjectSpec(bar, bar_spec.kind, tuple(size), spec.rgba, spec.friction), rot


def _tangent_direction(frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    angle = rng.uniform(0, 2 * np.pi)
    return frame[:, 0] * np.cos(angle) + frame[:, 1] * np.sin(angle)


def _pad_frame(x_axis: np.ndarray, normal: np.ndarray) -> np.ndarray:
    x = x_axis - (x_axis @ normal) * normal
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(normal, x), normal], axis=1)


def script_episode(
    hand: HandDescription,
    rng: np.random.Generator,
    primary_object: str,
    n_frames: int | None = None,
    distractor: bool | None = None,
) -> EpisodeScript:
    """Draw one episode of ``primary_object`` touching ``hand``."""
    kin = Kinematics(hand)
    T = int(n_frames if n_frames is not None else rng.integers(46, 63))
    q, base = sample_hand_motion(hand, rng, T)
    n_events = int(rng.choice([1, 2, 3], p=[0.6, 0.3, 0.1]))
    lead = int(rng.integers(2, 9))
    budget = (T - lead - 2) // n_events
    pairs = dual_sensor_pairs(hand)

    spec, base_rot = sample_object(primary_object, rng)
    objects = [spec]
    anchor = np.full((T, 1), WORLD, dtype=np.int64)
    local = np.tile(np.eye(4), (T, 1, 1, 1))
    events = []
    windows = []  # (first frame, last frame) of each event
    start = lead
    for e in range(n_events):
        # A dual touch lays a bar across two sensors; it changes the episode's
        # object, so only the first event may be one.
        kind = str(rng.choice(["touch", "dual", "near_miss"], p=[0.72, 0.16, 0.12]))
        if kind == "dual" and (e > 0 or not pairs):
            kind = "touch"
        phases = _phase_lengths(rng, budget - int(rng.integers(0, 3)))
        end = min(start + sum(phases), T) - 1
        links = kin.link_transforms(q[start], base[start])
        tpos, tnorm, tu = kin.taxel_frames(q[start], base[start], links)
        if kind == "dual":
            sa, sb = pairs[int(rng.integers(len(pairs)))]
            ta, tb = sensor_centre_taxel(hand, sa), sensor_centre_taxel(hand, sb)
            targets = tpos[[ta, tb]]
            centre = targets.mean(0)
            # Lay the bar along the line through both pads (they sit at
            # different heights when the fingers flex differently).
            line = _unit(targets[1] - targets[0])
            normal = tnorm[ta] + tnorm[tb]
            normal = _unit(normal - (normal @ line) * line)
            frame = _pad_frame(targets[1] - targets[0], normal)
            spec, rot_pad = bar_across(primary_object, spec, np.linalg.norm(targets[1] - targets[0]) / 2, rng)
            objects[0] = spec
            sensors = [sa, sb]
            link = hand.link_index(hand.sensors[sa].link)
        else:
            sensor = int(rng.integers(hand.n_sensors))
            idx = hand.sensor_taxels(sensor)
            c = hand.taxel_pos[idx].mean(0)
            dist = np.linalg.norm(hand.taxel_pos[idx] - c, axis=1)
            taxel = int(rng.choice(idx[dist <= 0.7 * dist.max() + 1e-9]))
            targets = tpos[[taxel]]
            centre = targets[0]
            normal = tnorm[taxel]
            frame = _pad_frame(tu[taxel], normal)
            rot_pad = base_rot
            sensors = [sensor]
            link = hand.link_index(hand.sensors[sensor].link)
        rot = frame @ rot_pad
        # Press to the depth measured from the pad touched last, so a bar over
        # two pads at slightly different heights indents both (within 0.8 mm).
        heights = [contact_height(spec, rot, tpos[hand.sensor_taxels(s_)], centre, normal) for s_ in sensors]
        h0 = max(min(heights), max(heights) - 0.8 * MM)
        depth_max = rng.uniform(0.4, 1.6) * MM if kind != "near_miss" else -rng.uniform(1.5, 5.0) * MM
        slide_len = rng.uniform(0, 4) * MM if (kind != "near_miss" and rng.random() < 0.7) else 0.0
        slide_dir = _tangent_direction(frame, rng)
        lateral_dir = _tangent_direction(frame, rng)
        clear_in = rng.uniform(12, 30) * MM
        clear_out = rng.uniform(12, 30) * MM
        lateral_in = rng.uniform(0, 8) * MM
        lateral_out = rng.uniform(0, 8) * MM

        a, p, h, r, b = phases
        n = end - start + 1
        i = np.arange(n, dtype=float)
        t1, t2, t3, t4 = a, a + p, a + p + h, a + p + h + r
        clearance = np.where(i < t1, clear_in * (1 - ease(i / max(a, 1))), 0.0) + np.where(i >= t4, clear_out * ease((i - t4 + 1) / max(b, 1)), 0.0)
        press = np.where(i < t1, 0.0, np.where(i < t2, ease((i - t1 + 1) / p), np.where(i < t3, 1.0, np.where(i < t4, 1 - ease((i - t3 + 1) / r), 0.0))))
        if depth_max < 0:  # near miss: come in to a stand-off short of the pad, hold there, then leave
            # (the stand-off from the first frame on: added at the press, the object came within a
            # millimetre or two of the pad on the approach's last frame and jumped back out)
            offset = clearance - depth_max
        else:
            offset = clearance - depth_max * press
        slide = slide_len * ease((i - t2) / max(h, 1))
        lateral = lateral_in * (1 - ease(i / max(a, 1))) + lateral_out * ease((i - t4 + 1) / max(b, 1))
        world_pos = centre + normal * (h0 + offset[:, None]) + slide[:, None] * slide_dir + lateral[:, None] * lateral_dir
        link_inv = np.linalg.inv(links[link])
        for j in range(n):
            anchor[start + j, 0] = link
            local[start + j, 0] = link_inv @ transform(rot, world_pos[j])
        events.append(
            {
                "kind": str(kind),
                "sensors": [hand.sensors[s_].name for s_ in sensors],
                "start": int(start),
                "end": int(end),
                # an event cut short by the episode's end ends there, its phases too
                "press_start": int(min(start + t1, end)),
                "release_end": int(min(start + t4 - 1, end)),
                "depth_mm": float(depth_max / MM),
                "slide_mm": float(slide_len / MM),
            }
        )
        windows.append((start, end))
        if e == 0:
            first_normal = normal
        start = end + 1 + int(rng.integers(0, 3))
        if start >= T - 6:
            break

    # Between and around events the object is held in the world frame and
    # moves straight from where one event left it to where the next begins.
    def world_at(t: int) -> np.ndarray:
        a_ = int(anchor[t, 0])
        return local[t, 0] if a_ == WORLD else kin.link_transforms(q[t], base[t])[a_] @ local[t, 0]

    first_pose = world_at(windows[0][0])
    for t in range(0, windows[0][0]):  # drifting in along the first approach
        local[t, 0] = transform(None, (windows[0][0] - t) * 0.6 * MM * first_normal) @ first_pose
    for (s0, e0), (s1, _) in zip(windows[:-1], windows[1:]):
        p0, p1 = world_at(e0), world_at(s1)
        for t in range(e0 + 1, s1):
            w = ease(np.array((t - e0) / (s1 - e0)))
            pose = p0.copy()
            pose[:3, 3] = (1 - w) * p0[:3, 3] + w * p1[:3, 3]
            local[t, 0] = pose
    last_end = windows[-1][1]
    last_pose = world_at(last_end)
    for t in range(last_end + 1, T):
        local[t, 0] = last_pose

    if distractor is None:
        distractor = rng.random() < 0.45
    if distractor:
        d_spec, d_rot = sample_object(str(rng.choice(SEEN_OBJECTS)), rng)
        d_spec = ObjectSpec("distractor_" + d_spec.name, d_spec.kind, tuple(np.asarray(d_spec.size) * rng.uniform(1.0, 1.6)), d_spec.rgba, d_spec.friction)
        objects.append(d_spec)
        d_anchor = np.full((T, 1), HIDDEN, dtype=np.int64)
        d_local = np.tile(np.eye(4), (T, 1, 1, 1))
        enter = int(rng.integers(0, max(1, T // 2)))
        duration = int(rng.integers(20, 50))
        # It passes in front of the hand, high enough never to touch it: its
        # lowest point stays 20 mm above the highest taxel of the curled hand.
        radius = float(np.linalg.norm(d_spec.mesh().vertices, axis=1).max())
        top = max(kin.taxel_frames(q[t], base[t])[0][:, 2].max() for t in range(0, T, 4))
        low = max(top, 0.0) + radius + 0.02
        p0 = np.array([rng.uniform(-0.10, 0.17), rng.choice([-0.06, 0.23]), low + rng.uniform(0.0, 0.035)])
        p1 = np.array([rng.uniform(-0.05, 0.12), 0.26 - p0[1] + rng.uniform(-0.03, 0.03) - 0.03, low + rng.uniform(0.0, 0.035)])
        spin = rng.normal(0, 0.08, 3)
        for t in range(enter, min(T, enter + duration)):
            w = (t - enter) / max(duration - 1, 1)
            pos = (1 - w) * p0 + w * p1
            pos[2] += 0.005 * (1 + np.sin(2 * np.pi * w * 2))
            rot = d_rot @ axis_angle(_unit(spin), np.linalg.norm(spin) * (t - enter))
            d_anchor[t, 0] = WORLD
            d_local[t, 0] = transform(rot, pos)
        anchor = np.concatenate([anchor, d_anchor], axis=1)
        local = np.concatenate([local, d_local], axis=1)
    return EpisodeScript(q=q, base=base, objects=objects, object_anchor=anchor, object_local=local, events=events, primary_object=primary_object)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])


# ----------------------------------------------------------------- forces
def simulate_forces(hand: HandDescription, script: EpisodeScript, contact) -> np.ndarray:
    """(T, N, 3) forces of the episode from a :class:`~mtnet.sim.contact.ContactModel`."""
    kin = Kinematics(hand)
    contact.reset()
    out = np.empty((script.n_frames, hand.n_taxels, 3), dtype=np.float32)
    for t in range(script.n_frames):
        links = kin.link_transforms(script.q[t], script.base[t])
        pos, normal, shear_u = kin.taxel_frames(script.q[t], script.base[t], links)
        out[t] = contact.step(pos, normal, shear_u, script.object_world(kin, t, links))
    return out


def poses_7(mats: list[np.ndarray | None]) -> np.ndarray:
    """List of 4x4 (or None) -> (O, 7) position + quaternion, NaN when hidden."""
    return np.stack([matrix_to_pose(m) if m is not None else np.full(7, np.nan) for m in mats]).astype(np.float32)


# ----------------------------------------------------------------- human reproduction
@dataclass
class Reproduction:
    """A human hand's take of a robot episode: its own script and timing."""

    script: EpisodeScript
    robot_time: np.ndarray  # (T_h,) the robot frame (fractional) each human frame shows
    speed: float
    lead_frames: float
    pose_error: np.ndarray  # (J_h,) constant offset, radians

    def pairs(self, n_robot_frames: int) -> np.ndarray:
        """(M, 2) int pairs (human frame, nearest robot frame) inside the episode."""
        inside = (self.robot_time >= -0.5) & (self.robot_time <= n_robot_frames - 0.5)
        h = np.flatnonzero(inside)
        r = np.clip(np.rint(self.robot_time[h]), 0, n_robot_frames - 1).astype(np.int64)
        return np.stack([h, r], axis=1)


def reproduce_by_human(robot: HandDescription, human: HandDescription, script: EpisodeScript, rng: np.random.Generator) -> Reproduction:
    """The human's sequence: same touches on the same fingers, own timing.

    Human frame i shows robot time ``r(i) = -lead + speed * i + wobble(i)``
    (monotonic; speed in 0.8-1.25), the pose is the robot's with the person's
    error added, and object poses held in a finger's frame are moved to the
    human's finger, stretched to its segment length and put on its surface.
    """
    from mtnet.hand.human import follow_robot_pose

    T_r = script.n_frames
    speed = float(rng.uniform(0.8, 1.25))
    lead = float(rng.uniform(0, 6))
    tail = float(rng.uniform(0, 6))
    period = rng.uniform(20, 60)
    wobble_amp = min(1.5, 0.4 * speed * period / (2 * np.pi))
    phase = rng.uniform(0, 2 * np.pi)
    i = np.arange(int(np.ceil((T_r + lead + tail + 4 * wobble_amp) / (0.5 * speed))) + 2)
    r = -lead + speed * i + wobble_amp * (np.sin(2 * np.pi * i / period + phase) - np.sin(phase))
    n_h = int(np.argmax(r >= T_r - 1 + tail)) + 1  # the person stops once past the episode's end
    i, r = i[:n_h], r[:n_h]

    def interp(values: np.ndarray) -> np.ndarray:
        rc = np.clip(r, 0, T_r - 1)
        lo = np.floor(rc).astype(int)
        hi = np.minimum(lo + 1, T_r - 1)
        w = (rc - lo).reshape((-1,) + (1,) * (values.ndim - 1))
        return (1 - w) * values[lo] + w * values[hi]

    error = rng.normal(0, 0.03, human.n_joints)
    drift = rng.normal(0, 0.015, human.n_joints) * np.sin(2 * np.pi * i[:, None] / rng.uniform(30, 80))
    q_h = follow_robot_pose(robot, human, interp(script.q), error + drift)

    base_offset = transform(axis_angle(_unit(rng.normal(size=3)), rng.normal(0, 0.03)), rng.normal(0, 3 * MM, 3))
    base_h = np.empty((n_h, 4, 4))
    nearest = np.clip(np.rint(r), 0, T_r - 1).astype(int)
    base_lin = interp(script.base)
    for k in range(n_h):
        rot = script.base[nearest[k], :3, :3]
        base_h[k] = base_offset @ transform(rot, base_lin[k, :3, 3])

    robot_seg = robot.meta.get("segments", {})
    human_seg = human.meta.get("segments", {})
    link_map = {}
    for li, link in enumerate(robot.links):
        if link.name in robot_seg and link.name in human_seg:
            link_map[li] = human.link_index(link.name)

    O = len(script.objects)
    anchor = np.full((n_h, O), HIDDEN, dtype=np.int64)
    local = np.tile(np.eye(4), (n_h, O, 1, 1))
    kin_r = Kinematics(robot)
    for k in range(n_h):
        t = nearest[k]
        for o in range(O):
            a = int(script.object_anchor[t, o])
            pose = script.object_local[t, o].copy()
            if a >= 0 and a in link_map:
                name = robot.links[a].name
                rs, hs = robot_seg[name], human_seg[name]
                p = pose[:3, 3]
                pose[:3, 3] = [p[0], p[1] * hs["length"] / rs["length"], p[2] - rs["surface_z"] + hs["surface_z"]]
                anchor[k, o] = link_map[a]
                local[k, o] = pose
            elif a >= 0:  # a link the human lacks: keep the robot's world pose
                anchor[k, o] = WORLD
                local[k, o] = kin_r.link_transforms(script.q[t], script.base[t])[a] @ pose
            else:
                anchor[k, o] = a
                local[k, o] = pose
    human_script = EpisodeScript(q=q_h, base=base_h, objects=script.objects, object_anchor=anchor, object_local=local, events=script.events, primary_object=script.primary_object)
    return Reproduction(script=human_script, robot_time=r, speed=speed, lead_frames=lead, pose_error=error)


__all__ = [
    "EpisodeScript",
    "FPS",
    "HIDDEN",
    "Reproduction",
    "WORLD",
    "poses_7",
    "quat_to_matrix",
    "reproduce_by_human",
    "script_episode",
    "simulate_forces",
]
