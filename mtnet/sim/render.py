"""Offscreen RGB rendering of a hand touched by objects (MuJoCo, CPU or GPU GL).

One fixed monocular camera looks at the palmar side of the hand from +z (hand
frame: x across the palm towards the thumb, y along the fingers, z out of the
palm), so an object pressing a pad partly hides the contact. A
:class:`SceneLook` holds everything about one episode's appearance (camera,
lights, backdrop, clutter, robot shell and pad colours) and is JSON
serialisable; :class:`SceneRenderer` turns a hand description, the episode's
objects and a look into an MJCF scene and renders frames of it.

The scene is kinematic only: no contacts, no dynamics. Each frame sets the
joint angles (by joint *name*), the hand's base pose and the objects' poses
(mocap bodies), runs ``mj_kinematics`` + ``mj_camlight`` and renders with
shadows, reflections and skybox off (about 2-3 ms per 160x120 frame on
llvmpipe). ``antialias`` multisamples each pixel, as a camera's sensor
integrates the light over each pixel's area: a sub-pixel move of an edge then
shows as a change of the edge pixels' shade instead of nothing or a whole
pixel (docs/model.md, run 51).

GL: ``import mtnet.sim.render`` never touches GL or imports MuJoCo. The GL
context is created by :class:`SceneRenderer`, so create renderers inside each
worker process (after fork), never in the parent. With several workers on a
CPU renderer set ``LP_NUM_THREADS=1``.
"""

from __future__ import annotations

import colorsys
import ctypes
import ctypes.util
import importlib
import math
import os
from dataclasses import asdict, dataclass, field
from typing import Sequence
from xml.sax.saxutils import escape as xml_escape

import numpy as np

from mtnet.geometry import axis_angle, look_at, matrix_to_quat

# ---------------------------------------------------------------- constants

#: The centre of the default robot hand at rest (hand frame, metres): the
#: nominal camera looks at it.
HAND_CENTRE = (0.040, 0.092, -0.005)
#: Nominal camera: distance from the target, direction from the target to the
#: eye and image-up vector (-x: the fingers point to the image's right, the
#: thumb down), vertical field of view. The eye is 31 degrees off the palm
#: normal, on the ring-finger side: an object pressing a pad still hides the
#: contact, but its motion towards the pad shows in the image, not only as a
#: change of scale along the line of sight.
CAMERA_DISTANCE = 0.32
CAMERA_DIRECTION = (-0.6, -0.1, 1.0)
CAMERA_UP = (-1.0, 0.0, 0.0)
CAMERA_FOVY = 39.0  # degrees
BACKDROP_Z = -0.06
# a shadow-casting light (Light.cast_shadow) is a spotlight this far from the
# camera's target, wide enough to light the whole view; its shadow map's size
SPOT_DISTANCE = 0.6
SPOT_CUTOFF_DEG = 45
SHADOW_MAP_SIZE = 512
#: the most multisamples per pixel a scene may ask for (MuJoCo's offsamples)
MAX_ANTIALIAS = 16
BACKDROP_HALF_SIZE = 0.6



def camera_placement(hand) -> tuple[tuple[float, float, float], float]:
    """The nominal camera's target and distance for robot ``hand``: the default
    hand's, moved and scaled with the hand's taxels at rest
    (:func:`mtnet.hand.robot.framing`), so a hand of another size or place is
    framed as the default one is (HAND_CENTRE was aimed at the default hand: a
    hand 1.8 times its size had its touched taxels outside the image in 62 % of
    the contact frames). The default hand's data are unchanged."""
    from mtnet.hand.robot import framing

    target, ratio = framing(hand, HAND_CENTRE)  # the default hand: HAND_CENTRE and 1.0 exactly
    return tuple(float(c) for c in target), CAMERA_DISTANCE * ratio

#: Where hidden objects (and a hidden hand) go: far behind the camera and
#: beyond the far clipping plane.
HIDDEN_POS = (0.0, 0.0, 1.0e3)

SHELL_FINISHES = {
    # name: (base rgb, per-channel jitter, specular, shininess)
    "dark_grey": ((0.19, 0.20, 0.22), 0.03, 0.35, 0.35),
    "black": ((0.055, 0.055, 0.065), 0.012, 0.45, 0.55),
    "silver": ((0.50, 0.52, 0.56), 0.04, 0.6, 0.6),
}
PAD_RGB = (0.86, 0.86, 0.82)
BACKDROP_TEXTURES = ("flat", "checker", "gradient")
CLUTTER_KINDS = ("box", "cylinder", "sphere", "capsule")

_GL_FIX = (
    "install the system GL libraries: `apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri` "
    "(EGL, the default) or `apt-get install -y libosmesa6` (OSMesa), and/or choose the backend "
    "with the MUJOCO_GL environment variable (MUJOCO_GL=egl or MUJOCO_GL=osmesa)"
)
_BACKEND_LIBS = {
    "egl": (("libEGL.so.1", "libEGL.so", "EGL"), ("libOpenGL.so.0", "libGL.so.1", "libOpenGL.so", "libGL.so", "OpenGL", "GL")),
    "osmesa": (("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so", "OSMesa"),),
}
_DISABLED = ("disable", "disabled", "off", "false", "0")


class RenderError(RuntimeError):
    """Rendering is impossible here (no GL library, no context); the message says the fix."""


# ---------------------------------------------------------------- GL backend

_backend: str | None = None


def _loads(names: Sequence[str]) -> bool:
    for name in names:
        candidates = [name] if name.startswith("lib") else [n for n in [ctypes.util.find_library(name)] if n]
        for c in candidates:
            try:
                ctypes.CDLL(c)
                return True
            except OSError:
                continue
    return False


def gl_backend() -> str:
    """The MuJoCo GL backend to use, also exported as ``MUJOCO_GL``.

    A user-set ``MUJOCO_GL`` is respected; otherwise EGL, then OSMesa, the
    first whose libraries load. Raises :class:`RenderError` naming the fix when
    none does. Call before MuJoCo is imported (this module does).
    """
    global _backend
    if _backend is not None:
        return _backend
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user in _DISABLED:
        raise RenderError(f"rendering is disabled by MUJOCO_GL={os.environ['MUJOCO_GL']!r}; unset it or {_GL_FIX}")
    candidates = [user] if user else ["egl", "osmesa"]
    problems = []
    for name in candidates:
        if name not in _BACKEND_LIBS:  # glfw, glx, cgl...: the user's choice, not probed
            _backend = name
            return name
        missing = [libs[0] for libs in _BACKEND_LIBS[name] if not _loads(libs)]
        if missing:
            problems.append(f"{name}: cannot load {', '.join(missing)}")
            continue
        platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
        if platform and platform != name:
            problems.append(f"{name}: PYOPENGL_PLATFORM={platform!r} conflicts with it")
            continue
        os.environ["MUJOCO_GL"] = name
        _backend = name
        return name
    chosen = f"MUJOCO_GL={user!r}" if user else "no MUJOCO_GL set"
    raise RenderError(f"no OpenGL backend for offscreen rendering ({chosen}; {'; '.join(problems)}). Fix: {_GL_FIX}")


def _gl_context_class(backend: str):
    module = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw", "glx": "mujoco.glfw", "cgl": "mujoco.cgl"}.get(backend)
    if module is None:
        raise RenderError(f"unsupported MUJOCO_GL={backend!r}; use egl or osmesa. Fix: {_GL_FIX}")
    try:
        return importlib.import_module(module).GLContext
    except Exception as exc:  # ImportError, OSError, AttributeError from ctypes/PyOpenGL
        raise RenderError(f"cannot load the {backend} GL backend ({type(exc).__name__}: {exc}). Fix: {_GL_FIX}") from exc


# ---------------------------------------------------------------- the look


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _hsv(h: float, s: float, v: float) -> list[float]:
    return [float(c) for c in colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))]


def _luma(rgb) -> float:
    r, g, b = rgb[:3]
    return 0.299 * r + 0.587 * g + 0.114 * b


def _floats(v) -> list[float]:
    return [float(x) for x in v]


@dataclass
class Light:
    """A light: ``dir`` points from the light into the scene.

    A plain light is directional and casts no shadow. ``cast_shadow`` makes
    it a spotlight from the same direction, ``SPOT_DISTANCE`` from the hand
    centre, that casts shadows (MuJoCo renders shadow maps for spotlights on
    llvmpipe, not for directional lights): an object held off a pad then
    shows its shadow beside it, which meets the object only at contact.
    """

    dir: list[float]
    diffuse: list[float]
    specular: float = 0.2
    cast_shadow: bool = False


@dataclass
class Clutter:
    """A static shape lying on the backdrop (MuJoCo size convention)."""

    kind: str
    size: list[float]
    pos: list[float]
    quat: list[float]
    rgba: list[float]


@dataclass
class SceneLook:
    """Everything about one episode's appearance; JSON serialisable.

    Defaults are the nominal look (no jitter). ``shell_rgba``/``pad_rgba``
    override the colours of the hand's ``shell``/``pad`` geoms when set
    (the robot domain); None keeps the description's colours.
    """

    domain: str = "robot"
    camera_eye: list[float] = field(default_factory=lambda: _floats(np.asarray(HAND_CENTRE) + CAMERA_DISTANCE * _unit(CAMERA_DIRECTION)))
    camera_target: list[float] = field(default_factory=lambda: list(HAND_CENTRE))
    camera_up: list[float] = field(default_factory=lambda: list(CAMERA_UP))
    fovy: float = CAMERA_FOVY
    lights: list[Light] = field(
        default_factory=lambda: [
            Light([0.25, 0.35, -1.0], [0.5, 0.5, 0.5], 0.3),
            Light([-0.5, -0.2, -0.6], [0.2, 0.2, 0.22], 0.0),
        ]
    )
    ambient: float = 0.2
    headlight: float = 0.1
    backdrop_z: float = BACKDROP_Z
    backdrop_texture: str = "checker"
    backdrop_rgb1: list[float] = field(default_factory=lambda: [0.55, 0.55, 0.52])
    backdrop_rgb2: list[float] = field(default_factory=lambda: [0.45, 0.45, 0.43])
    backdrop_repeat: float = 12.0  # texture repeats per metre
    backdrop_offset: list[float] = field(default_factory=lambda: [0.0, 0.0])  # xy shift of the plane
    backdrop_yaw: float = 0.0  # radians
    clutter: list[Clutter] = field(default_factory=list)
    shell_finish: str | None = None
    shell_rgba: list[float] | None = None
    shell_specular: float = 0.35
    shell_shininess: float = 0.35
    pad_rgba: list[float] | None = None

    # -------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SceneLook":
        d = dict(d)
        d["lights"] = [Light(**l) for l in d.get("lights", [])]
        d["clutter"] = [Clutter(**c) for c in d.get("clutter", [])]
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown SceneLook fields: {', '.join(sorted(unknown))}")
        return cls(**d)

    # -------------------------------------------------------------- sampling
    @classmethod
    def sample(cls, rng: np.random.Generator, domain: str = "robot", centre: Sequence[float] = HAND_CENTRE, shadows: bool = False,
               distance: float = CAMERA_DISTANCE) -> "SceneLook":
        """Draw one episode's look: the nominal camera jittered by a few mm
        and 1-2 degrees, 1-3 lights, a textured backdrop with up to 3 clutter
        shapes, and (robot) a shell finish and pad colour.

        With ``shadows`` the key light casts shadows (off by default: a
        model trained with them did worse, docs/model.md run 35). It draws
        no extra random numbers, so a seed gives the same look either way,
        lit with or without the key light's shadows."""
        if domain not in ("robot", "human"):
            raise ValueError(f"domain must be 'robot' or 'human', got {domain!r}")
        deg = math.pi / 180
        # camera: direction tilted by up to ~1.5 deg about two axes, distance +-6 mm,
        # target +-3 mm, roll +-1.5 deg, fovy +-0.7 deg
        direction = _unit(CAMERA_DIRECTION)
        tilt = axis_angle((1, 0, 0), rng.uniform(-1.5, 1.5) * deg) @ axis_angle((0, 1, 0), rng.uniform(-1.5, 1.5) * deg)
        direction = tilt @ direction
        target = np.asarray(centre, dtype=np.float64) + rng.uniform(-0.003, 0.003, 3)
        eye = target + (distance + rng.uniform(-0.006, 0.006)) * direction
        up = axis_angle(direction, rng.uniform(-1.5, 1.5) * deg) @ np.asarray(CAMERA_UP, dtype=np.float64)
        fovy = CAMERA_FOVY + rng.uniform(-0.7, 0.7)

        # lights: a key light from the camera's side, 0-2 weaker fills
        n_lights = int(rng.integers(1, 4))
        lights = []
        key_level = rng.uniform(0.4, 0.6)
        for k in range(n_lights):
            azimuth = rng.uniform(0, 2 * math.pi)
            elevation = rng.uniform(50, 85) * deg if k == 0 else rng.uniform(20, 70) * deg
            d = [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), -math.sin(elevation)]
            level = key_level if k == 0 else key_level * rng.uniform(0.2, 0.5)
            tint = 1 + rng.uniform(-0.08, 0.08, 3)  # slightly warm or cool
            lights.append(Light(_floats(d), _floats(np.clip(level * tint, 0, 1)), float(rng.uniform(0.1, 0.4) if k == 0 else 0.0), cast_shadow=shadows and k == 0))
        ambient = float(rng.uniform(0.12, 0.25))
        headlight = float(rng.uniform(0.05, 0.15))

        look = cls(
            domain=domain,
            camera_eye=_floats(eye),
            camera_target=_floats(target),
            camera_up=_floats(up),
            fovy=float(fovy),
            lights=lights,
            ambient=ambient,
            headlight=headlight,
        )

        # robot shell finish and pad colour
        shell_luma = None
        if domain == "robot":
            finish = str(rng.choice(list(SHELL_FINISHES)))
            base, jitter, spec, shine = SHELL_FINISHES[finish]
            shell = np.clip(np.asarray(base) * rng.uniform(0.9, 1.1) + rng.uniform(-jitter, jitter, 3), 0, 1)
            pad = np.clip(np.asarray(PAD_RGB) * rng.uniform(0.9, 1.08) + rng.uniform(-0.03, 0.03, 3), 0, 1)
            look.shell_finish = finish
            look.shell_rgba = [*_floats(shell), 1.0]
            look.shell_specular = float(spec)
            look.shell_shininess = float(shine)
            look.pad_rgba = [*_floats(pad), 1.0]
            shell_luma = _luma(shell)

        # backdrop: muted colours, kept apart from the robot shell's brightness
        for _ in range(20):
            h = rng.uniform()
            s = rng.uniform(0.0, 0.45)
            v = rng.uniform(0.2, 0.85)
            if shell_luma is None or abs(v - shell_luma) > 0.2:
                break
        texture = str(rng.choice(BACKDROP_TEXTURES))
        contrast = rng.uniform(0.08, 0.25) * (1.5 if texture == "gradient" else 1.0) * rng.choice([-1.0, 1.0])
        rgb1 = _hsv(h, s, v)
        rgb2 = _hsv(h + rng.uniform(-0.08, 0.08), s * rng.uniform(0.6, 1.2), v + contrast)
        look.backdrop_texture = texture
        look.backdrop_rgb1 = rgb1
        look.backdrop_rgb2 = rgb2 if texture != "flat" else rgb1
        look.backdrop_z = float(BACKDROP_Z + rng.uniform(-0.005, 0.005))
        look.backdrop_repeat = float(rng.uniform(8, 25) if texture == "checker" else rng.uniform(3.0, 6.0))
        look.backdrop_offset = _floats(rng.uniform(-0.05, 0.05, 2))
        look.backdrop_yaw = float(rng.uniform(0, math.pi))

        # clutter: 0-3 small static shapes lying on the backdrop, within the view
        n_clutter = int(rng.choice([0, 1, 2, 3], p=[0.3, 0.3, 0.25, 0.15]))
        for _ in range(n_clutter):
            kind = str(rng.choice(CLUTTER_KINDS))
            if kind == "box":
                size = [rng.uniform(0.006, 0.03), rng.uniform(0.006, 0.03), rng.uniform(0.003, 0.012)]
                height = size[2]
                quat = matrix_to_quat(axis_angle((0, 0, 1), rng.uniform(0, math.pi)))
            elif kind == "sphere":
                size = [rng.uniform(0.005, 0.012)]
                height = size[0]
                quat = np.array([1.0, 0, 0, 0])
            else:  # cylinder / capsule lying on its side
                size = [rng.uniform(0.003, 0.01), rng.uniform(0.01, 0.035)]
                height = size[0]
                quat = matrix_to_quat(axis_angle((0, 0, 1), rng.uniform(0, math.pi)) @ axis_angle((1, 0, 0), math.pi / 2))
            pos = [centre[0] + rng.uniform(-0.12, 0.12), centre[1] + rng.uniform(-0.16, 0.16), look.backdrop_z + height]
            rgba = [*_hsv(rng.uniform(), rng.uniform(0.2, 0.7), rng.uniform(0.3, 0.9)), 1.0]
            look.clutter.append(Clutter(kind, _floats(size), _floats(pos), _floats(quat), _floats(rgba)))
        return look


# ---------------------------------------------------------------- MJCF


def _name(text: str) -> str:
    """A name made safe inside a double-quoted XML attribute."""
    return xml_escape(str(text), {'"': "&quot;"})


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _light_xml(k: int, light: Light, target) -> str:
    d = _unit(light.dir)
    common = f'dir="{_fmt(d)}" diffuse="{_fmt(light.diffuse)}" specular="{_fmt([light.specular] * 3)}" ambient="0 0 0"'
    if not light.cast_shadow:
        return f'    <light name="mt_light{k}" directional="true" castshadow="false" pos="0 0 1" {common}/>'
    pos = np.asarray(target, dtype=np.float64) - SPOT_DISTANCE * d
    return (
        f'    <light name="mt_light{k}" directional="false" castshadow="true" pos="{_fmt(pos)}" {common} '
        f'cutoff="{SPOT_CUTOFF_DEG}" exponent="0" attenuation="1 0 0"/>'
    )


def _camera_axes(look: SceneLook) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world rotation (OpenGL/MuJoCo: -z forward, +y up) and position."""
    return look_at(look.camera_eye, look.camera_target, look.camera_up), np.asarray(look.camera_eye, dtype=np.float64)


def build_mjcf(hand, objects, look: SceneLook, width: int = 160, height: int = 120, antialias: int = 0) -> str:
    """The MJCF scene of ``hand`` with ``objects`` in ``look`` (a string),
    rendered with ``antialias`` multisamples per pixel (0: one sample, aliased)."""
    materials: dict[tuple, str] = {}
    mat_lines: list[str] = []

    def material(rgba, specular: float, shininess: float) -> str:
        key = (tuple(round(float(c), 6) for c in rgba), round(float(specular), 4), round(float(shininess), 4))
        if key not in materials:
            name = f"mt_mat{len(materials)}"
            materials[key] = name
            mat_lines.append(f'<material name="{name}" rgba="{_fmt(rgba)}" specular="{specular:.4g}" shininess="{shininess:.4g}" reflectance="0"/>')
        return materials[key]

    # ---- hand bodies, nested
    children: dict[str | None, list] = {}
    for link in hand.links:
        children.setdefault(link.parent, []).append(link)
    human = hand.domain == "human"

    def geom_xml(link, k, g) -> str:
        if g.role == "pad" and look.pad_rgba is not None:
            rgba, spec, shine = look.pad_rgba, 0.1, 0.1
        elif g.role == "shell" and look.shell_rgba is not None:
            rgba, spec, shine = look.shell_rgba, look.shell_specular, look.shell_shininess
        elif human:
            rgba, spec, shine = g.rgba, 0.12, 0.15
        else:
            rgba, spec, shine = g.rgba, (0.1 if g.role == "pad" else look.shell_specular), (0.1 if g.role == "pad" else look.shell_shininess)
        size = g.size[:3] if g.kind == "box" else g.size[:2] if g.kind in ("capsule", "cylinder") else g.size[:1]
        return (
            f'<geom name="{_name(link.name)}/g{k}" type="{g.kind}" size="{_fmt(size)}" pos="{_fmt(g.pos)}" '
            f'quat="{_fmt(g.quat)}" material="{material(rgba, spec, shine)}"/>'
        )

    body_lines: list[str] = []

    def emit(link, depth: int) -> None:
        pad = "  " * depth
        if link.joint is None:
            pos, quat = link.pos, link.quat
        else:
            pos, quat = link.joint.pos, link.joint.quat
        body_lines.append(f'{pad}<body name="{_name(link.name)}" pos="{_fmt(pos)}" quat="{_fmt(quat)}">')
        body_lines.append(f'{pad}  <inertial pos="0 0 0" mass="0.001" diaginertia="1e-8 1e-8 1e-8"/>')
        if link.joint is not None:
            j = link.joint
            body_lines.append(f'{pad}  <joint name="{_name(j.name)}" type="hinge" axis="{_fmt(j.axis)}" range="{_fmt((j.lower, j.upper))}"/>')
        for k, g in enumerate(link.geoms):
            body_lines.append(f"{pad}  {geom_xml(link, k, g)}")
        for child in children.get(link.name, []):
            emit(child, depth + 1)
        body_lines.append(f"{pad}</body>")

    for root in children.get(None, []):
        emit(root, 3)

    # ---- objects
    mesh_lines: list[str] = []
    object_lines: list[str] = []
    for i, obj in enumerate(objects):
        mat = material(obj.rgba, 0.3, 0.3)
        if obj.kind in ("sphere", "capsule", "cylinder", "box", "ellipsoid"):
            n = {"sphere": 1, "capsule": 2, "cylinder": 2, "box": 3, "ellipsoid": 3}[obj.kind]
            geom = f'<geom name="mt_obj{i}/g0" type="{obj.kind}" size="{_fmt(obj.size[:n])}" material="{mat}"/>'
        elif obj.kind == "torus":
            mesh = obj.mesh()
            mesh_lines.append(
                f'<mesh name="mt_obj{i}_mesh" vertex="{_fmt(np.asarray(mesh.vertices).ravel())}" '
                f'face="{" ".join(str(int(v)) for v in np.asarray(mesh.faces).ravel())}"/>'
            )
            geom = f'<geom name="mt_obj{i}/g0" type="mesh" mesh="mt_obj{i}_mesh" material="{mat}"/>'
        else:
            raise ValueError(f"object {i} ({obj.name}): unknown kind {obj.kind!r}")
        object_lines.append(f'    <body name="mt_obj{i}" mocap="true" pos="{_fmt(HIDDEN_POS)}">{geom}</body>')

    # ---- backdrop and clutter
    tex_builtin = look.backdrop_texture
    if tex_builtin not in BACKDROP_TEXTURES:
        raise ValueError(f"unknown backdrop texture {tex_builtin!r}; known: {', '.join(BACKDROP_TEXTURES)}")
    backdrop_quat = matrix_to_quat(axis_angle((0, 0, 1), look.backdrop_yaw))
    tx, ty = HAND_CENTRE[0] + look.backdrop_offset[0], HAND_CENTRE[1] + look.backdrop_offset[1]
    clutter_lines = []
    for k, c in enumerate(look.clutter):
        if c.kind not in CLUTTER_KINDS:
            raise ValueError(f"unknown clutter kind {c.kind!r}")
        clutter_lines.append(
            f'    <geom name="mt_clutter{k}" type="{c.kind}" size="{_fmt(c.size)}" pos="{_fmt(c.pos)}" '
            f'quat="{_fmt(c.quat)}" material="{material(c.rgba, 0.2, 0.2)}"/>'
        )
    light_lines = [_light_xml(k, l, look.camera_target) for k, l in enumerate(look.lights)]
    shadow_size = SHADOW_MAP_SIZE if any(l.cast_shadow for l in look.lights) else 0
    rot, eye = _camera_axes(look)
    xyaxes = _fmt([*rot[:, 0], *rot[:, 1]])
    a, h = look.ambient, look.headlight

    return "\n".join(
        [
            '<mujoco model="mtnet_scene">',
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            '  <option gravity="0 0 0"/>',
            '  <statistic extent="1" center="0 0 0"/>',
            "  <visual>",
            f'    <quality offsamples="{int(antialias)}" shadowsize="{shadow_size}" numslices="16" numstacks="8" numquads="1"/>',
            f'    <global offwidth="{int(width)}" offheight="{int(height)}"/>',
            '    <map znear="0.01" zfar="10"/>',
            f'    <headlight active="1" ambient="{_fmt([a] * 3)}" diffuse="{_fmt([h] * 3)}" specular="0 0 0"/>',
            "  </visual>",
            "  <default>",
            '    <geom contype="0" conaffinity="0" group="0"/>',
            "  </default>",
            "  <asset>",
            f'    <texture name="mt_backdrop" type="2d" builtin="{tex_builtin}" rgb1="{_fmt(look.backdrop_rgb1)}" '
            f'rgb2="{_fmt(look.backdrop_rgb2)}" width="256" height="256"/>',
            f'    <material name="mt_backdrop" texture="mt_backdrop" texrepeat="{_fmt([look.backdrop_repeat] * 2)}" '
            'texuniform="true" specular="0.05" shininess="0.05" reflectance="0"/>',
            *("    " + m for m in mat_lines),
            *("    " + m for m in mesh_lines),
            "  </asset>",
            "  <worldbody>",
            *light_lines,
            f'    <camera name="mt_camera" mode="fixed" pos="{_fmt(eye)}" xyaxes="{xyaxes}" fovy="{float(look.fovy):.9g}"/>',
            f'    <geom name="mt_backdrop" type="plane" size="{BACKDROP_HALF_SIZE} {BACKDROP_HALF_SIZE} 0.01" '
            f'pos="{_fmt((tx, ty, look.backdrop_z))}" quat="{_fmt(backdrop_quat)}" material="mt_backdrop"/>',
            *clutter_lines,
            '    <body name="mt_hand_base" mocap="true">',
            *body_lines,
            "    </body>",
            *object_lines,
            "  </worldbody>",
            "</mujoco>",
        ]
    )


# ---------------------------------------------------------------- renderer

_current_renderer: int | None = None  # id() of the renderer whose context is current and buffer bound
_gl_pid: int | None = None  # the process that initialised GL (Mesa's GL state does not survive fork)
_inherited: list = []  # GL objects inherited through fork: kept alive so their finalisers never run here
_shared = {"ctx": None, "backend": None, "users": 0}  # this process's shared GL context


def _check_not_forked() -> None:
    if _gl_pid is not None and _gl_pid != os.getpid():
        raise RenderError(
            f"GL was initialised in the parent process (pid {_gl_pid}) before this process was forked; "
            "the inherited GL state hangs. Create SceneRenderers only inside the worker processes "
            "(never in the parent before forking), or start workers with the 'spawn' method"
        )


def _acquire_gl(backend: str, width: int, height: int, share: bool):
    """A GL context: the process's shared one (created on first use) or a private one."""
    global _gl_pid
    _check_not_forked()
    if share and _shared["ctx"] is not None and _shared["backend"] == backend:
        _shared["users"] += 1
        return _shared["ctx"]
    ctx = _gl_context_class(backend)(max(width, 640), max(height, 480))
    _gl_pid = os.getpid()
    if share and (_shared["ctx"] is None or free_gl()):
        _shared.update(ctx=ctx, backend=backend, users=1)
    return ctx


def free_gl() -> bool:
    """Free this process's shared GL context if no renderer uses it (True if freed).

    :meth:`SceneRenderer.close` keeps the shared context for the next renderer:
    the first MuJoCo render context in a fresh GL context costs ~100 ms on
    llvmpipe, a later one ~5 ms.
    """
    global _current_renderer
    ctx = _shared["ctx"]
    if ctx is None or _shared["users"] > 0 or _gl_pid != os.getpid():
        return False
    _shared.update(ctx=None, backend=None, users=0)
    _current_renderer = None
    ctx.free()
    return True


class SceneRenderer:
    """Renders frames of ``hand`` touched by ``objects`` in ``look``.

    ``render(q, base_pose, object_poses)`` -> (height, width, 3) uint8 RGB.
    ``q`` is in ``hand.joint_names`` order, poses are (7,) position +
    quaternion (w, x, y, z) in the world (world == hand frame at the
    identity base pose). An all-NaN pose hides its object (or the hand).

    Holds GL resources: create it in the process (and thread) that renders,
    after any fork, and ``close()`` it, or use it as a context manager. With
    ``share_gl`` (default) the renderers of a process share one GL context,
    which ``close()`` keeps for the next renderer (:func:`free_gl` frees it);
    ``share_gl=False`` gives the renderer a private context that ``close()``
    frees.
    """

    def __init__(self, hand, objects, look: SceneLook, width: int = 160, height: int = 120, *, antialias: int = 0, share_gl: bool = True):
        backend = gl_backend()
        import mujoco  # after gl_backend() exported MUJOCO_GL

        self._mj = mujoco
        self._pid = os.getpid()
        self._gl = None
        self._con = None
        self._share = bool(share_gl)
        self.hand = hand
        self.objects = list(objects)
        self.look = look
        self.width, self.height = int(width), int(height)
        if not 0 <= int(antialias) <= MAX_ANTIALIAS:
            raise ValueError(f"antialias must be 0 to {MAX_ANTIALIAS} samples per pixel, not {antialias}")
        self.xml = build_mjcf(hand, self.objects, look, self.width, self.height, antialias=int(antialias))
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model

        def body(name: str) -> int:
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)

        qadr = []
        for name in hand.joint_names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise RuntimeError(f"joint {name!r} missing from the compiled scene")
            qadr.append(int(m.jnt_qposadr[jid]))
        self._qadr = np.asarray(qadr, dtype=np.int64)
        self._hand_mocap = int(m.body_mocapid[body("mt_hand_base")])
        self._obj_mocap = np.asarray([int(m.body_mocapid[body(f"mt_obj{i}")]) for i in range(len(self.objects))], dtype=np.int64)
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "mt_camera")

        global _current_renderer
        try:
            self._gl = _acquire_gl(backend, self.width, self.height, self._share)
            self._gl.make_current()
            _current_renderer = None
            self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_50.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        except RenderError:
            self.close()
            raise
        except Exception as exc:
            self.close()
            raise RenderError(f"cannot create an offscreen GL context with MUJOCO_GL={backend} ({type(exc).__name__}: {exc}). Fix: {_GL_FIX}") from exc
        _current_renderer = id(self)

        self._scene = mujoco.MjvScene(m, maxgeom=int(m.ngeom) + 16)
        flags = mujoco.mjtRndFlag
        for flag in (flags.mjRND_REFLECTION, flags.mjRND_SKYBOX, flags.mjRND_FOG, flags.mjRND_HAZE):
            self._scene.flags[flag] = 0
        # shadow maps only where a light casts one (they cost a depth pass per such light)
        self._scene.flags[flags.mjRND_SHADOW] = int(any(l.cast_shadow for l in look.lights))
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self._cam_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._buf = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._catmask = mujoco.mjtCatBit.mjCAT_ALL.value

        # camera pose (fixed in the world) for metadata and projection
        self.data.mocap_pos[:] = HIDDEN_POS
        mujoco.mj_kinematics(m, self.data)
        mujoco.mj_camlight(m, self.data)
        self._cam_pos = self.data.cam_xpos[self._cam_id].copy()
        self._cam_rot_gl = self.data.cam_xmat[self._cam_id].reshape(3, 3).copy()

    # ------------------------------------------------------------ camera
    def intrinsics(self) -> np.ndarray:
        """(3, 3) pinhole matrix K (OpenCV: pixel centres at integer
        coordinates, u = column, v = row)."""
        fovy = float(self.model.cam_fovy[self._cam_id])
        f = 0.5 * self.height / math.tan(math.radians(fovy) / 2)
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    def world_to_camera(self) -> np.ndarray:
        """(4, 4) transform world -> camera frame (OpenCV: x right, y down, z forward)."""
        r_cv = self._cam_rot_gl @ np.diag([1.0, -1.0, -1.0])  # camera-to-world, OpenCV axes
        t = np.eye(4)
        t[:3, :3] = r_cv.T
        t[:3, 3] = -r_cv.T @ self._cam_pos
        return t

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 2) pixel coordinates (u, v) of the rendered
        image: ``image[round(v), round(u)]``. Points behind the camera give NaN."""
        from mtnet.geometry import project

        return project(points_world, self.intrinsics(), self.world_to_camera())

    # ------------------------------------------------------------ frames
    @staticmethod
    def _pose(pose, what: str) -> tuple[np.ndarray, np.ndarray] | None:
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f"{what}: expected a (7,) pose (position + quaternion w, x, y, z), got shape {pose.shape}")
        if np.isnan(pose).all():
            return None
        if not np.isfinite(pose).all():
            raise ValueError(f"{what}: pose holds NaN or infinite values (all-NaN hides it; partial NaN is an error)")
        n = np.linalg.norm(pose[3:])
        if n < 1e-9:
            raise ValueError(f"{what}: zero quaternion")
        return pose[:3], pose[3:] / n

    def render(self, q, base_pose=None, object_poses=None) -> np.ndarray:
        """One (height, width, 3) uint8 RGB frame."""
        if self._con is None:
            raise RuntimeError("render() called after close()")
        if self._pid != os.getpid():
            raise RenderError("this SceneRenderer was created in another process (before fork); create one per worker")
        mj, m, d = self._mj, self.model, self.data
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (len(self._qadr),):
            raise ValueError(f"expected {len(self._qadr)} joint angles (hand.joint_names order), got shape {q.shape}")
        d.qpos[self._qadr] = q
        base = self._pose(np.array([0, 0, 0, 1.0, 0, 0, 0]) if base_pose is None else base_pose, "base_pose")
        if base is None:
            d.mocap_pos[self._hand_mocap] = HIDDEN_POS
            d.mocap_quat[self._hand_mocap] = (1, 0, 0, 0)
        else:
            d.mocap_pos[self._hand_mocap], d.mocap_quat[self._hand_mocap] = base
        n_obj = len(self._obj_mocap)
        if n_obj:
            if object_poses is None:
                raise ValueError(f"expected ({n_obj}, 7) object poses, got None")
            poses = np.asarray(object_poses, dtype=np.float64)
            if poses.shape != (n_obj, 7):
                raise ValueError(f"expected ({n_obj}, 7) object poses, got shape {poses.shape}")
            for i, mid in enumerate(self._obj_mocap):
                pose = self._pose(poses[i], f"object {i} ({self.objects[i].name})")
                if pose is None:
                    d.mocap_pos[mid] = HIDDEN_POS
                    d.mocap_quat[mid] = (1, 0, 0, 0)
                else:
                    d.mocap_pos[mid], d.mocap_quat[mid] = pose
        mj.mj_kinematics(m, d)
        mj.mj_camlight(m, d)
        mj.mjv_updateScene(m, d, self._opt, None, self._cam, self._catmask, self._scene)
        global _current_renderer
        if _current_renderer != id(self):
            self._gl.make_current()
            mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
            _current_renderer = id(self)
        mj.mjr_render(self._rect, self._scene, self._con)
        mj.mjr_readPixels(self._buf, None, self._rect, self._con)
        return np.ascontiguousarray(self._buf[::-1])

    # ------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Free this renderer's GL resources (idempotent); see ``share_gl``."""
        global _current_renderer
        con, gl = getattr(self, "_con", None), getattr(self, "_gl", None)
        self._con = None
        self._gl = None
        if con is None and gl is None:
            return
        if getattr(self, "_pid", None) != os.getpid():
            _inherited.append((con, gl))  # inherited through fork: GL calls would hang here
            return
        try:
            if con is not None and gl is not None:
                gl.make_current()
                con.free()
        finally:
            _current_renderer = None
            if gl is not None:
                if gl is _shared["ctx"]:
                    _shared["users"] = max(0, _shared["users"] - 1)
                else:
                    gl.free()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
