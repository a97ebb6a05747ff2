"""The hand description: a tactile hand as data.

A :class:`HandDescription` holds everything downstream code may know about a
hand: the kinematic tree (links, revolute joints with limits), the geometry of
each link for rendering and contact, and the taxels (canonical position, normal,
shear axis, sensor, finger). Nothing else in the package may assume a taxel,
sensor or finger count: it reads them from here. The on-disk form is one JSON
file, documented in ``docs/hand-format.md``.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FORMAT_NAME = "mtnet-hand"
FORMAT_VERSION = 1

#: Two taxels closer than this (metres) are "overlapping" and rejected.
MIN_TAXEL_SEPARATION = 0.2e-3


def _canonical(value):
    """Round floats and fold -0.0 into 0.0 so equal hands hash equally."""
    if isinstance(value, float):
        return round(value, 9) + 0.0
    if isinstance(value, dict):
        return {k: _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def _floats(values) -> list[float]:
    return [float(v) for v in values]


#: How far from 1 the norm of a unit vector or quaternion may be.
UNIT_TOLERANCE = 1e-4
MAX_TAXEL_REACH = 2.0  # m from the hand frame's origin: ten times any hand; positions in millimetres lie far past it

GEOM_SIZES = {"box": 3, "capsule": 2, "cylinder": 2, "sphere": 1}  # values in ``size`` per kind
GEOM_SIZE_MEANING = {"box": "half extents", "capsule": "radius, half length", "cylinder": "radius, half length", "sphere": "radius"}
GEOM_ROLES = ("shell", "pad")
DOMAINS = ("robot", "human")
UNITS = {"length": "m", "angle": "rad", "force": "N"}

# The keys each object of the file may hold: any other is refused, since
# nothing would read it (a typo such as "Pos" would otherwise vanish silently).
_KEYS = {
    "": ("format", "version", "name", "domain", "units", "fingers", "sensors", "links", "taxels", "meta"),
    "link": ("name", "parent", "finger", "pos", "quat", "joint", "geoms"),
    "joint": ("name", "axis", "lower", "upper", "pos", "quat"),
    "geom": ("kind", "size", "pos", "quat", "role", "rgba"),
    "sensor": ("name", "finger", "link"),
    "taxels": ("pos", "normal", "shear_u", "sensor", "finger"),
}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _brief(value) -> str:
    """A value as the file would spell it, cut short for a message."""
    text = json.dumps(value, default=repr)
    return text if len(text) <= 60 else text[:57] + "..."


def _show(values) -> str:
    """A short rendering of a list of numbers for a message."""
    return "[" + ", ".join(f"{float(v):g}" for v in values) + "]"


class HandFormatError(ValueError):
    """A hand description file or object is malformed; the message says how."""


@dataclass(frozen=True)
class Geom:
    """A primitive in its link's frame (metres).

    ``kind`` is ``box`` (size = half extents), ``capsule`` or ``cylinder``
    (size = radius, half length along local z) or ``sphere`` (size = radius).
    ``role`` is ``shell`` (the link's body) or ``pad`` (a tactile pad).
    """

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z
    role: str = "shell"
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)


@dataclass(frozen=True)
class Joint:
    """A revolute joint between a link and its parent.

    ``pos``/``quat`` place the child frame in the parent frame at angle 0;
    the child then rotates by the joint angle about ``axis`` (child frame).
    """

    name: str
    axis: tuple[float, float, float]
    lower: float
    upper: float
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Link:
    name: str
    parent: str | None
    joint: Joint | None
    finger: str | None = None
    geoms: tuple[Geom, ...] = ()
    # A fixed offset of the root link in the hand frame (root only).
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Sensor:
    name: str
    finger: str
    link: str


@dataclass
class HandDescription:
    """A hand: kinematic tree, geometry and taxels.

    Taxel arrays (all in the hand frame at the zero pose, metres):
    ``taxel_pos`` (N, 3), ``taxel_normal`` (N, 3) unit outward normals,
    ``taxel_shear_u`` (N, 3) unit tangent (first shear axis; the second is
    ``normal x shear_u``), ``taxel_sensor`` (N,) sensor index,
    ``taxel_finger`` (N,) finger index.
    """

    name: str
    fingers: list[str]
    links: list[Link]
    sensors: list[Sensor]
    taxel_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    taxel_normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    taxel_shear_u: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    taxel_sensor: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    taxel_finger: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    domain: str = "robot"  # "robot" or "human"
    meta: dict = field(default_factory=dict)

    # ----------------------------------------------------------------- sizes
    @property
    def n_taxels(self) -> int:
        return int(self.taxel_pos.shape[0])

    @property
    def n_sensors(self) -> int:
        return len(self.sensors)

    @property
    def n_fingers(self) -> int:
        return len(self.fingers)

    @property
    def joint_names(self) -> list[str]:
        return [link.joint.name for link in self.links if link.joint is not None]

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def joint_limits(self) -> np.ndarray:
        """(J, 2) lower and upper limit of each joint, radians."""
        return np.array(
            [[link.joint.lower, link.joint.upper] for link in self.links if link.joint is not None],
            dtype=np.float64,
        ).reshape(-1, 2)

    @property
    def sensor_names(self) -> list[str]:
        return [s.name for s in self.sensors]

    def link_index(self, name: str) -> int:
        for i, link in enumerate(self.links):
            if link.name == name:
                return i
        raise KeyError(f"hand {self.name!r} has no link {name!r}")

    @property
    def taxel_link(self) -> np.ndarray:
        """(N,) index of the link that carries each taxel (via its sensor)."""
        sensor_link = np.array([self.link_index(s.link) for s in self.sensors], dtype=np.int64)
        return sensor_link[self.taxel_sensor] if self.n_taxels else np.zeros(0, dtype=np.int64)

    @property
    def taxel_shear_v(self) -> np.ndarray:
        return np.cross(self.taxel_normal, self.taxel_shear_u)

    def sensor_taxels(self, sensor: int) -> np.ndarray:
        return np.flatnonzero(self.taxel_sensor == sensor)

    def sensor_finger_index(self) -> np.ndarray:
        """(S,) finger index of each sensor."""
        return np.array([self.fingers.index(s.finger) for s in self.sensors], dtype=np.int64)

    # -------------------------------------------------------------- identity
    def identity(self) -> str:
        """A short content hash: checkpoints and datasets record it, so a
        model trained for one hand is never silently used with another."""
        blob = json.dumps(_canonical(self.to_dict()), sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def differences(self, other: "HandDescription") -> list[str]:
        """The parts of the description (top-level fields; ``meta`` key by key)
        that differ from ``other``'s, as the identity sees them."""
        a, b = _canonical(self.to_dict()), _canonical(other.to_dict())
        parts = [k for k in sorted(set(a) | set(b)) if k != "meta" and a.get(k) != b.get(k)]
        ma, mb = a.get("meta") or {}, b.get("meta") or {}
        return parts + [f"meta.{k}" for k in sorted(set(ma) | set(mb)) if ma.get(k) != mb.get(k)]

    # ---------------------------------------------------------- validation
    def validate(self, source: str = "hand description") -> None:
        """Raise :class:`HandFormatError` naming ``source`` and the problem.

        Messages name the value by its place in the JSON file (``links[3].
        geoms[0].size``), so that a user can find it there."""

        def fail(msg: str) -> None:
            raise HandFormatError(f"{source}: {msg}")

        def vector(values, where: str, n: int = 3) -> np.ndarray:
            v = np.asarray(values, dtype=float)
            if v.shape != (n,) or not np.isfinite(v).all():
                fail(f"{where} must be {n} finite numbers, got {_show(np.ravel(v))}")
            return v

        def unit_quat(values, where: str) -> None:
            # Refused rather than normalised: a zero quaternion has no rotation
            # to normalise to, and a far-off norm is more likely a typo.
            norm = float(np.linalg.norm(vector(values, where, 4)))
            if abs(norm - 1) > UNIT_TOLERANCE:
                fail(f"{where} must be a unit quaternion (w, x, y, z; [1, 0, 0, 0] is no rotation), got norm {norm:.6g}")

        def duplicates(names: list, what: str, where: str) -> None:
            for k, name in enumerate(names):
                if name in names[:k]:
                    fail(f"duplicate {what} names: {name!r} ({where}[{names.index(name)}] and {where}[{k}])")

        if self.domain not in DOMAINS:
            fail(f"domain {self.domain!r} is not 'robot' or 'human'")
        if self.domain == "human" and (self.n_taxels or self.sensors):  # a person wears no sensors (docs/hand-format.md)
            fail(f"a human hand carries no sensors or taxels; this one has {len(self.sensors)} sensors and {self.n_taxels} "
                 "taxels (a robot hand's domain is \"robot\")")
        names = [link.name for link in self.links]
        duplicates(names, "link", "links")
        duplicates(list(self.fingers), "finger", "fingers")
        roots = [f"links[{i}]" for i, link in enumerate(self.links) if link.parent is None]
        if len(roots) != 1:
            fail(f"expected exactly one root link (parent null), found {len(roots)}{': ' if roots else ''}{', '.join(roots)}")
        joint_names = []
        for i, link in enumerate(self.links):
            at = f"links[{i}]"
            if link.parent is None:
                if link.joint is not None:
                    fail(f"{at}.joint: the root link {link.name!r} has no joint (expected null)")
                vector(link.pos, f"{at}.pos")
                unit_quat(link.quat, f"{at}.quat")
            else:
                if link.parent not in names:
                    fail(f"{at}.parent: no link is named {link.parent!r}")
                if names.index(link.parent) >= i:
                    fail(
                        f"{at}.parent: {link.parent!r} is listed after it (links[{names.index(link.parent)}]); "
                        "list parents before their children"
                    )
                # A child is placed by its joint only (kinematics and the MuJoCo
                # scene both ignore a child's own pos/quat): refuse it, not drop it.
                for key, rest in (("pos", (0.0, 0.0, 0.0)), ("quat", (1.0, 0.0, 0.0, 0.0))):
                    if tuple(getattr(link, key)) != rest:
                        fail(
                            f"{at}.{key} of {link.name!r} must be {_show(rest)} or left out: a link with a parent is "
                            f"placed by its joint, put the offset in {at}.joint.{key}"
                        )
                j = link.joint
                if j is None:
                    fail(f"{at}.joint: link {link.name!r} has a parent, so it needs a revolute joint (got null)")
                joint_names.append(j.name)
                axis = vector(j.axis, f"{at}.joint.axis")
                if abs(np.linalg.norm(axis) - 1) > 1e-6:
                    fail(f"{at}.joint.axis must be a unit vector, got norm {np.linalg.norm(axis):.6g}")
                for key in ("lower", "upper"):
                    if not np.isfinite(getattr(j, key)):
                        fail(f"{at}.joint.{key} of joint {j.name!r}: {getattr(j, key)} is not a finite number (radians)")
                if not j.lower <= j.upper:
                    fail(f"{at}.joint: lower limit {j.lower:g} is above upper limit {j.upper:g} (joint {j.name!r})")
                vector(j.pos, f"{at}.joint.pos")
                unit_quat(j.quat, f"{at}.joint.quat")
            if link.finger is not None and link.finger not in self.fingers:
                fail(f"{at}.finger: unknown finger {link.finger!r} (fingers: {', '.join(self.fingers)})")
            for k, g in enumerate(link.geoms):
                gat = f"{at}.geoms[{k}]"
                if g.kind not in GEOM_SIZES:
                    fail(f"{gat}.kind: unknown geom kind {g.kind!r} (expected {', '.join(GEOM_SIZES)})")
                size = np.asarray(g.size, dtype=float)
                if size.shape != (GEOM_SIZES[g.kind],) or not (np.isfinite(size) & (size > 0)).all():
                    fail(
                        f"{gat}.size must be {GEOM_SIZES[g.kind]} positive finite numbers for a {g.kind} "
                        f"({GEOM_SIZE_MEANING[g.kind]}, metres), got {_show(size)}"
                    )
                vector(g.pos, f"{gat}.pos")
                unit_quat(g.quat, f"{gat}.quat")
                if g.role not in GEOM_ROLES:
                    fail(f"{gat}.role must be 'shell' or 'pad', got {g.role!r}")
                rgba = vector(g.rgba, f"{gat}.rgba", 4)
                if ((rgba < 0) | (rgba > 1)).any():
                    fail(f"{gat}.rgba must lie in [0, 1], got {_show(rgba)}")
        duplicates(joint_names, "joint", "joints (in link order)")
        duplicates(self.sensor_names, "sensor", "sensors")
        for k, s in enumerate(self.sensors):
            if s.finger not in self.fingers:
                fail(f"sensors[{k}].finger: unknown finger {s.finger!r} (fingers: {', '.join(self.fingers)})")
            if s.link not in names:
                fail(f"sensors[{k}].link: no link is named {s.link!r}")
            carrier = self.links[names.index(s.link)].finger
            if carrier is not None and carrier != s.finger:  # its taxels would move with one finger and count for another
                fail(f"sensors[{k}] ({s.name!r}) is on finger {s.finger!r}, but its link {s.link!r} is on finger {carrier!r}")

        n = self.n_taxels
        for attr, key, width in (
            ("taxel_pos", "pos", 3),
            ("taxel_normal", "normal", 3),
            ("taxel_shear_u", "shear_u", 3),
            ("taxel_sensor", "sensor", None),
            ("taxel_finger", "finger", None),
        ):
            arr = getattr(self, attr)
            shape = (n, width) if width else (n,)
            if arr.shape != shape:
                if arr.ndim == len(shape) and arr.shape[1:] == shape[1:]:
                    fail(f"taxels.{key} has {arr.shape[0]} rows, expected {n} (one per taxel, as taxels.pos)")
                fail(f"taxels.{key} has shape {arr.shape}, expected {shape}")
            if not np.isfinite(arr).all():
                bad = int(np.flatnonzero(~np.isfinite(arr).reshape(arr.shape[0], -1).all(1))[0])
                fail(f"taxels.{key} holds NaN or infinite values (first at taxel {bad})")
        if n:
            bad = np.flatnonzero((self.taxel_sensor < 0) | (self.taxel_sensor >= self.n_sensors))
            if len(bad):
                b = int(bad[0])
                fail(f"taxels.sensor[{b}] is {int(self.taxel_sensor[b])}: a sensor id must lie in [0, {self.n_sensors}) (an index into sensors)")
            sensor_finger = self.sensor_finger_index()
            bad = np.flatnonzero(sensor_finger[self.taxel_sensor] != self.taxel_finger)
            if len(bad):
                b = int(bad[0])
                s = int(self.taxel_sensor[b])
                fail(
                    f"taxels.finger[{b}] is {int(self.taxel_finger[b])} but its sensor, sensors[{s}] "
                    f"({self.sensors[s].name!r}), is on finger {int(sensor_finger[s])} ({self.sensors[s].finger!r})"
                )
            for attr, key in (("taxel_normal", "normal"), ("taxel_shear_u", "shear_u")):
                norms = np.linalg.norm(getattr(self, attr), axis=1)
                b = int(np.argmax(np.abs(norms - 1)))
                if abs(norms[b] - 1) > UNIT_TOLERANCE:
                    fail(f"taxels.{key}[{b}] must be a unit vector, got norm {norms[b]:.6g}")
            dots = np.abs(np.einsum("ij,ij->i", self.taxel_normal, self.taxel_shear_u))
            b = int(np.argmax(dots))
            if dots[b] > UNIT_TOLERANCE:
                fail(f"taxels.shear_u[{b}] is not perpendicular to taxels.normal[{b}] (dot product {dots[b]:.4g})")
            reach = np.abs(self.taxel_pos).max(axis=1)  # along an axis: a norm of 1e300 m would overflow
            b = int(np.argmax(reach))
            if reach[b] > MAX_TAXEL_REACH:
                fail(f"taxels.pos[{b}] lies {reach[b]:.4g} m from the hand frame's origin, past the {MAX_TAXEL_REACH:g} m "
                     "any hand reaches: positions are in metres (millimetres, divided by 1000?)")
            from scipy.spatial import cKDTree

            tree = cKDTree(self.taxel_pos)
            pairs = tree.query_pairs(MIN_TAXEL_SEPARATION, output_type="ndarray")
            if len(pairs):
                i, j = pairs[0]
                fail(
                    f"taxels {i} and {j} overlap (closer than {MIN_TAXEL_SEPARATION * 1e3:.1f} mm): "
                    f"duplicate taxel positions (taxels.pos[{i}] and taxels.pos[{j}])"
                )
        # Also with no taxels at all: a robot hand whose taxel arrays are empty
        # still lists its sensors, and each would stay dark.
        empty = [s.name for k, s in enumerate(self.sensors) if not (self.taxel_sensor == k).any()]
        if empty:
            fail(f"sensors without taxels: {', '.join(empty)} (each sensor needs at least one entry in taxels.sensor)")

    # ---------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict:
        def link_dict(link: Link) -> dict:
            d = {
                "name": link.name,
                "parent": link.parent,
                "finger": link.finger,
                "pos": _floats(link.pos),
                "quat": _floats(link.quat),
                "joint": None,
                "geoms": [
                    {
                        "kind": g.kind,
                        "size": _floats(g.size),
                        "pos": _floats(g.pos),
                        "quat": _floats(g.quat),
                        "role": g.role,
                        "rgba": _floats(g.rgba),
                    }
                    for g in link.geoms
                ],
            }
            if link.joint is not None:
                j = link.joint
                d["joint"] = {
                    "name": j.name,
                    "axis": _floats(j.axis),
                    "lower": float(j.lower),
                    "upper": float(j.upper),
                    "pos": _floats(j.pos),
                    "quat": _floats(j.quat),
                }
            return d

        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "domain": self.domain,
            "units": {"length": "m", "angle": "rad", "force": "N"},
            "fingers": list(self.fingers),
            "sensors": [{"name": s.name, "finger": s.finger, "link": s.link} for s in self.sensors],
            "links": [link_dict(link) for link in self.links],
            "taxels": {
                "pos": np.round(self.taxel_pos, 9).tolist(),
                "normal": np.round(self.taxel_normal, 9).tolist(),
                "shear_u": np.round(self.taxel_shear_u, 9).tolist(),
                "sensor": self.taxel_sensor.astype(int).tolist(),
                "finger": self.taxel_finger.astype(int).tolist(),
            },
            "meta": copy.deepcopy(self.meta),  # a copy: editing the dict must not change this hand (its identity)
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "hand description") -> "HandDescription":
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise HandFormatError(f"{source}: not a hand description (expected format {FORMAT_NAME!r})")
        if type(d.get("version")) is not int or d["version"] != FORMAT_VERSION:  # not true or 1.0, which equal 1
            raise HandFormatError(
                f"{source}: hand format version {d.get('version')!r} is not supported "
                f"(this mtnet reads version {FORMAT_VERSION})"
            )

        # Types are checked here, where the JSON is at hand (a string "0.5",
        # true or 1.5 where an integer belongs would otherwise be converted
        # silently); shapes and values are checked by validate().
        def fail(msg: str):
            raise HandFormatError(f"{source}: {msg}")

        def obj(value, where: str, kind: str) -> dict:
            if not isinstance(value, dict):
                fail(f"{where} must be an object, got {type(value).__name__}")
            for key in value:
                if key not in _KEYS[kind]:
                    fail(f"{where or 'the top level'}: unknown key {key!r} (known: {', '.join(_KEYS[kind])})")
            return value

        def get(dct: dict, key: str, where: str, default=KeyError):
            if key not in dct:
                if default is KeyError:
                    fail(f"{where}.{key} is missing" if where else f"{key} is missing")
                return default
            return dct[key]

        def text(value, where: str, nullable: bool = False):
            if value is None and nullable:
                return None
            if not isinstance(value, str):
                fail(f"{where} must be a string{' or null' if nullable else ''}, got {value!r}")
            if not value.strip():  # a name, so never blank: messages and tables showed nothing for it
                fail(f"{where} is empty")
            return value

        def number(value, where: str) -> float:
            if not _is_number(value):
                fail(f"{where} must be a number, got {value!r}")
            return float(value)

        def numbers(value, where: str) -> tuple[float, ...]:
            if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
                fail(f"{where} must be a list of numbers, got {_brief(value)}")
            return tuple(float(v) for v in value)

        def items(value, where: str) -> list:
            if not isinstance(value, (list, tuple)):
                fail(f"{where} must be a list, got {type(value).__name__}")
            return value

        obj(d, "", "")
        links = []
        for i, ld in enumerate(items(get(d, "links", ""), "links")):
            at = f"links[{i}]"
            obj(ld, at, "link")
            jd = get(ld, "joint", at, None)
            joint = None
            if jd is not None:
                obj(jd, f"{at}.joint", "joint")
                joint = Joint(
                    name=text(get(jd, "name", f"{at}.joint"), f"{at}.joint.name"),
                    axis=numbers(get(jd, "axis", f"{at}.joint"), f"{at}.joint.axis"),
                    lower=number(get(jd, "lower", f"{at}.joint"), f"{at}.joint.lower"),
                    upper=number(get(jd, "upper", f"{at}.joint"), f"{at}.joint.upper"),
                    pos=numbers(get(jd, "pos", f"{at}.joint", [0, 0, 0]), f"{at}.joint.pos"),
                    quat=numbers(get(jd, "quat", f"{at}.joint", [1, 0, 0, 0]), f"{at}.joint.quat"),
                )
            geoms = []
            for k, g in enumerate(items(get(ld, "geoms", at, []), f"{at}.geoms")):
                gat = f"{at}.geoms[{k}]"
                obj(g, gat, "geom")
                geoms.append(
                    Geom(
                        kind=text(get(g, "kind", gat), f"{gat}.kind"),
                        size=numbers(get(g, "size", gat), f"{gat}.size"),
                        pos=numbers(get(g, "pos", gat, [0, 0, 0]), f"{gat}.pos"),
                        quat=numbers(get(g, "quat", gat, [1, 0, 0, 0]), f"{gat}.quat"),
                        role=text(get(g, "role", gat, "shell"), f"{gat}.role"),
                        rgba=numbers(get(g, "rgba", gat, [0.6, 0.6, 0.6, 1]), f"{gat}.rgba"),
                    )
                )
            links.append(
                Link(
                    name=text(get(ld, "name", at), f"{at}.name"),
                    parent=text(get(ld, "parent", at, None), f"{at}.parent", nullable=True),
                    joint=joint,
                    finger=text(get(ld, "finger", at, None), f"{at}.finger", nullable=True),
                    geoms=tuple(geoms),
                    pos=numbers(get(ld, "pos", at, [0, 0, 0]), f"{at}.pos"),
                    quat=numbers(get(ld, "quat", at, [1, 0, 0, 0]), f"{at}.quat"),
                )
            )
        sensors = []
        for k, sd in enumerate(items(get(d, "sensors", ""), "sensors")):
            at = f"sensors[{k}]"
            obj(sd, at, "sensor")
            sensors.append(Sensor(*(text(get(sd, key, at), f"{at}.{key}") for key in ("name", "finger", "link"))))
        units = get(d, "units", "", {})
        if not isinstance(units, dict):
            fail(f"units must be an object, got {type(units).__name__}")
        for key, value in units.items():
            # Informative only: any other unit would be silently misread.
            if key not in UNITS or value != UNITS[key]:
                fail(f"units.{key} is {value!r}: hand files are in {', '.join(f'{k} {v!r}' for k, v in UNITS.items())}")
        meta = get(d, "meta", "", {})
        if not isinstance(meta, dict):
            fail(f"meta must be an object, got {type(meta).__name__}")
        t = get(d, "taxels", "", None) or {}
        obj(t, "taxels", "taxels")

        def arr(key: str, width: int | None) -> np.ndarray:
            if t and key not in t:  # no taxels at all is a hand without sensors; some arrays only is a broken file
                fail(f"taxels.{key} is missing")
            values = items(t.get(key, []), f"taxels.{key}")
            for i, row in enumerate(values):
                if width:
                    if not isinstance(row, (list, tuple)) or len(row) != width or not all(_is_number(v) for v in row):
                        fail(f"taxels.{key}[{i}] must be {width} numbers, got {_brief(row)}")
                elif not (_is_number(row) and float(row).is_integer()):
                    # an id, so an integer (1.0 is the same number; 1.5 would be truncated)
                    fail(f"taxels.{key}[{i}] is {row!r}: expected an integer (an index into {key}s)")
                elif abs(row) >= 2**62:  # would not fit the int64 array
                    fail(f"taxels.{key}[{i}] is {row!r}: out of range (an index into {key}s)")
            if width:
                return np.asarray(values, dtype=np.float64).reshape(-1, width)
            return np.asarray([int(v) for v in values], dtype=np.int64)

        hand = cls(
            name=text(get(d, "name", ""), "name"),
            fingers=[text(f, f"fingers[{k}]") for k, f in enumerate(items(get(d, "fingers", ""), "fingers"))],
            links=links,
            sensors=sensors,
            taxel_pos=arr("pos", 3),
            taxel_normal=arr("normal", 3),
            taxel_shear_u=arr("shear_u", 3),
            taxel_sensor=arr("sensor", None),
            taxel_finger=arr("finger", None),
            domain=text(get(d, "domain", "", "robot"), "domain"),
            meta=copy.deepcopy(meta),  # nor editing the dict it was read from
        )
        hand.validate(source)
        return hand

    def save(self, path: str | Path) -> Path:
        """Write the JSON file atomically."""
        from mtnet.io import atomic_write_text

        path = Path(path)
        atomic_write_text(path, json.dumps(self.to_dict(), indent=1))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "HandDescription":
        from mtnet.io import read_json

        path = Path(path)
        try:
            d = read_json(path, HandFormatError)
        except OSError as exc:
            raise HandFormatError(f"{path}: cannot read hand description ({exc.strerror})") from None
        return cls.from_dict(d, source=str(path))
