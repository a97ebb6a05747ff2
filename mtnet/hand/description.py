"""The hand description: a tactile hand as data.

A :class:`HandDescription` holds everything downstream code may know about a
hand: the kinematic tree (links, revolute joints with limits), the geometry of
each link for rendering and contact, and the taxels (canonical position, normal,
shear axis, sensor, finger). Nothing else in the package may assume a taxel,
sensor or finger count: it reads them from here. The on-disk form is one JSON
file, documented in ``docs/hand-format.md``.
"""

from __future__ import annotations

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

    # ---------------------------------------------------------- validation
    def validate(self, source: str = "hand description") -> None:
        """Raise :class:`HandFormatError` naming ``source`` and the problem."""

        def fail(msg: str) -> None:
            raise HandFormatError(f"{source}: {msg}")

        names = [link.name for link in self.links]
        if len(set(names)) != len(names):
            fail("duplicate link names")
        roots = [link for link in self.links if link.parent is None]
        if len(roots) != 1:
            fail(f"expected exactly one root link (parent null), found {len(roots)}")
        seen: set[str] = set()
        for link in self.links:
            if link.parent is not None:
                if link.parent not in seen:
                    fail(f"link {link.name!r}: parent {link.parent!r} must be listed before it")
                if link.joint is None:
                    fail(f"link {link.name!r} has a parent but no joint")
                axis = np.asarray(link.joint.axis, dtype=float)
                if not np.isfinite(axis).all() or abs(np.linalg.norm(axis) - 1) > 1e-6:
                    fail(f"joint {link.joint.name!r}: axis must be a finite unit vector")
                if not link.joint.lower <= link.joint.upper:
                    fail(f"joint {link.joint.name!r}: lower limit above upper limit")
            if link.finger is not None and link.finger not in self.fingers:
                fail(f"link {link.name!r}: unknown finger {link.finger!r}")
            for g in link.geoms:
                if g.kind not in {"box", "capsule", "cylinder", "sphere"}:
                    fail(f"link {link.name!r}: unknown geom kind {g.kind!r}")
            seen.add(link.name)
        jn = self.joint_names
        if len(set(jn)) != len(jn):
            fail("duplicate joint names")
        if len(set(self.fingers)) != len(self.fingers):
            fail("duplicate finger names")
        sn = self.sensor_names
        if len(set(sn)) != len(sn):
            fail("duplicate sensor names")
        for s in self.sensors:
            if s.finger not in self.fingers:
                fail(f"sensor {s.name!r}: unknown finger {s.finger!r}")
            if s.link not in seen:
                fail(f"sensor {s.name!r}: unknown link {s.link!r}")

        n = self.n_taxels
        for key, shape in (
            ("taxel_pos", (n, 3)),
            ("taxel_normal", (n, 3)),
            ("taxel_shear_u", (n, 3)),
            ("taxel_sensor", (n,)),
            ("taxel_finger", (n,)),
        ):
            arr = getattr(self, key)
            if arr.shape != shape:
                fail(f"{key} has shape {arr.shape}, expected {shape}")
            if not np.isfinite(arr).all():
                bad = int(np.flatnonzero(~np.isfinite(arr).reshape(arr.shape[0], -1).all(1))[0])
                fail(f"{key} holds NaN or infinite values (first at taxel {bad})")
        if n == 0:
            return
        if self.taxel_sensor.min() < 0 or self.taxel_sensor.max() >= self.n_sensors:
            fail(f"taxel_sensor must lie in [0, {self.n_sensors})")
        expected_finger = self.sensor_finger_index()[self.taxel_sensor]
        if not np.array_equal(expected_finger, self.taxel_finger):
            bad = int(np.flatnonzero(expected_finger != self.taxel_finger)[0])
            fail(f"taxel {bad}: finger id disagrees with its sensor's finger")
        for key in ("taxel_normal", "taxel_shear_u"):
            norms = np.linalg.norm(getattr(self, key), axis=1)
            if np.abs(norms - 1).max() > 1e-4:
                fail(f"{key} must hold unit vectors (taxel {int(np.argmax(np.abs(norms - 1)))})")
        if np.abs(np.einsum("ij,ij->i", self.taxel_normal, self.taxel_shear_u)).max() > 1e-4:
            fail("taxel_shear_u must be perpendicular to taxel_normal")
        from scipy.spatial import cKDTree

        tree = cKDTree(self.taxel_pos)
        pairs = tree.query_pairs(MIN_TAXEL_SEPARATION, output_type="ndarray")
        if len(pairs):
            i, j = pairs[0]
            fail(
                f"taxels {i} and {j} overlap (closer than {MIN_TAXEL_SEPARATION * 1e3:.1f} mm): "
                "duplicate taxel positions"
            )
        empty = [s.name for k, s in enumerate(self.sensors) if not (self.taxel_sensor == k).any()]
        if empty:
            fail(f"sensors without taxels: {', '.join(empty)}")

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
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "hand description") -> "HandDescription":
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise HandFormatError(f"{source}: not a hand description (expected format {FORMAT_NAME!r})")
        if d.get("version") != FORMAT_VERSION:
            raise HandFormatError(
                f"{source}: hand format version {d.get('version')!r} is not supported "
                f"(this mtnet reads version {FORMAT_VERSION})"
            )
        try:
            links = []
            for ld in d["links"]:
                jd = ld.get("joint")
                joint = (
                    Joint(
                        name=jd["name"],
                        axis=tuple(float(v) for v in jd["axis"]),
                        lower=float(jd["lower"]),
                        upper=float(jd["upper"]),
                        pos=tuple(float(v) for v in jd.get("pos", (0, 0, 0))),
                        quat=tuple(float(v) for v in jd.get("quat", (1, 0, 0, 0))),
                    )
                    if jd
                    else None
                )
                geoms = tuple(
                    Geom(
                        kind=g["kind"],
                        size=tuple(float(v) for v in g["size"]),
                        pos=tuple(float(v) for v in g.get("pos", (0, 0, 0))),
                        quat=tuple(float(v) for v in g.get("quat", (1, 0, 0, 0))),
                        role=g.get("role", "shell"),
                        rgba=tuple(float(v) for v in g.get("rgba", (0.6, 0.6, 0.6, 1))),
                    )
                    for g in ld.get("geoms", [])
                )
                links.append(
                    Link(
                        name=ld["name"],
                        parent=ld.get("parent"),
                        joint=joint,
                        finger=ld.get("finger"),
                        geoms=geoms,
                        pos=tuple(float(v) for v in ld.get("pos", (0, 0, 0))),
                        quat=tuple(float(v) for v in ld.get("quat", (1, 0, 0, 0))),
                    )
                )
            t = d.get("taxels") or {}
            n = len(t.get("pos", []))

            def arr(key: str, width: int | None, dtype) -> np.ndarray:
                values = t.get(key, [])
                try:
                    a = np.asarray(values, dtype=dtype)
                except (TypeError, ValueError) as exc:
                    raise HandFormatError(f"{source}: taxels.{key} is not numeric: {exc}") from None
                if a.size == 0:
                    a = a.reshape((0, width) if width else (0,))
                return a

            hand = cls(
                name=str(d["name"]),
                fingers=[str(f) for f in d["fingers"]],
                links=links,
                sensors=[Sensor(s["name"], s["finger"], s["link"]) for s in d["sensors"]],
                taxel_pos=arr("pos", 3, np.float64),
                taxel_normal=arr("normal", 3, np.float64),
                taxel_shear_u=arr("shear_u", 3, np.float64),
                taxel_sensor=arr("sensor", None, np.int64),
                taxel_finger=arr("finger", None, np.int64),
                domain=d.get("domain", "robot"),
                meta=d.get("meta", {}),
            )
        except HandFormatError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise HandFormatError(f"{source}: malformed hand description ({type(exc).__name__}: {exc})") from None
        del n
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
