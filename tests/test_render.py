"""Offscreen rendering (mtnet/sim/render.py): real MuJoCo renders, no mocks."""

from __future__ import annotations

import copy
import os
import json
import subprocess
import sys

import numpy as np
import pytest

from mtnet.hand.human import human_hand
from mtnet.hand.kinematics import Kinematics
from mtnet.sim import render
from mtnet.sim.objects import ObjectSpec
from mtnet.sim.render import RenderError, SceneLook, SceneRenderer

W, H = 160, 120
HIDDEN = np.full(7, np.nan)
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module", autouse=True)
def gl_available():
    """Skip (with the fix in the reason) where no GL library can render;
    under CI, where the bootstrap installs the libraries, fail instead."""
    from mtnet.hand.robot import default_robot_hand

    try:
        SceneRenderer(default_robot_hand(), [], SceneLook()).close()
    except RenderError as exc:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"no offscreen GL here: {exc}")


def differs(a: np.ndarray, b: np.ndarray, tol: int = 12) -> np.ndarray:
    """(H, W) mask of pixels whose colours differ by more than ``tol`` (sum over RGB)."""
    return np.abs(a.astype(np.int32) - b.astype(np.int32)).sum(-1) > tol


def pad_centre(hand, sensor: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and outward normal of one sensor's taxels at pose ``q`` (world = hand frame)."""
    pos, normal, _ = Kinematics(hand).taxel_frames(q)
    idx = hand.sensor_taxels(hand.sensor_names.index(sensor))
    n = normal[idx].mean(0)
    return pos[idx].mean(0), n / np.linalg.norm(n)


# ------------------------------------------------------------------ no GL needed
def test_import_touches_no_gl():
    code = "import sys, mtnet.sim.render; assert 'mujoco' not in sys.modules and 'OpenGL' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_gl_backend_error_names_the_fix(monkeypatch):
    monkeypatch.setattr(render, "_backend", None)
    monkeypatch.setattr(render, "_BACKEND_LIBS", {"egl": (("libEGL-missing.so.9",),), "osmesa": (("libOSMesa-missing.so.9",),)})
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(RenderError) as err:
        render.gl_backend()
    msg = str(err.value)
    for needle in ("apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri", "libosmesa6", "MUJOCO_GL"):
        assert needle in msg
    monkeypatch.setenv("MUJOCO_GL", "off")
    with pytest.raises(RenderError, match="MUJOCO_GL"):
        render.gl_backend()


def test_gl_backend_respects_user_choice(monkeypatch):
    monkeypatch.setattr(render, "_backend", None)
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)  # set to egl once EGL was loaded here
    if render._loads(render._BACKEND_LIBS["osmesa"][0]):
        assert render.gl_backend() == "osmesa"
    else:
        with pytest.raises(RenderError, match="libosmesa6"):
            render.gl_backend()


def test_look_sample_is_seeded_and_serialisable():
    a = SceneLook.sample(np.random.default_rng(7), "robot")
    b = SceneLook.sample(np.random.default_rng(7), "robot")
    assert a == b
    back = SceneLook.from_dict(json.loads(json.dumps(a.to_dict())))
    assert back == a
    assert 1 <= len(a.lights) <= 3 and a.shell_rgba is not None and a.pad_rgba is not None
    assert a.shell_finish in render.SHELL_FINISHES
    h = SceneLook.sample(np.random.default_rng(7), "human")
    assert h.shell_rgba is None and h.pad_rgba is None
    # jitter: a few mm and a degree or two around the nominal camera
    nominal = SceneLook()
    looks = [SceneLook.sample(np.random.default_rng(s), "robot") for s in range(20)]
    for look in looks:
        assert np.linalg.norm(np.subtract(look.camera_eye, nominal.camera_eye)) < 0.02
        assert np.linalg.norm(np.subtract(look.camera_target, nominal.camera_target)) < 0.008
        assert abs(look.fovy - nominal.fovy) < 1.0
        assert abs(look.backdrop_z - render.BACKDROP_Z) < 0.01
    assert len({look.backdrop_texture for look in looks}) > 1
    with pytest.raises(ValueError):
        SceneLook.sample(np.random.default_rng(0), "alien")


def test_mjcf_is_kinematic_and_fast(robot_hand):
    xml = render.build_mjcf(robot_hand, [ObjectSpec("t", "torus", (0.006, 0.002))], SceneLook())
    assert 'offsamples="0"' in xml and 'contype="0" conaffinity="0"' in xml
    assert 'type="mesh"' in xml and 'type="plane"' in xml and 'mocap="true"' in xml


# ------------------------------------------------------------------ real renders
@pytest.fixture(scope="module")
def robot_scene(robot_hand):
    sphere = ObjectSpec("sphere", "sphere", (0.006,), (0.85, 0.2, 0.15, 1.0))
    with SceneRenderer(robot_hand, [sphere], SceneLook(), W, H) as r:
        yield r


def test_robot_hand_fills_the_image_and_frames_are_not_black(robot_scene, robot_hand):
    q = np.zeros(robot_hand.n_joints)
    img = robot_scene.render(q, IDENTITY, HIDDEN[None])
    empty = robot_scene.render(q, HIDDEN, HIDDEN[None])
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    for frame in (img, empty):
        assert frame.mean() > 25 and frame.std() > 5
    mask = differs(img, empty)
    assert 0.2 < mask.mean() < 0.8
    rows, cols = np.nonzero(mask)
    assert cols.max() - cols.min() > 0.75 * W and rows.max() - rows.min() > 0.6 * H
    # the whole hand is in view, the camera matrices agree with the render
    mesh_points = np.concatenate([m.vertices for m in Kinematics(robot_hand).link_meshes(q).values()])
    uv = robot_scene.project(mesh_points)
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < W - 1).all() and (uv[:, 1] > 0).all() and (uv[:, 1] < H - 1).all()
    assert abs(uv[:, 0].min() - cols.min()) <= 2 and abs(uv[:, 0].max() - cols.max()) <= 2
    assert abs(uv[:, 1].min() - rows.min()) <= 2 and abs(uv[:, 1].max() - rows.max()) <= 2


def test_object_on_index_pad_appears_where_projected(robot_scene, robot_hand):
    q = np.zeros(robot_hand.n_joints)
    for j, name in enumerate(robot_hand.joint_names):
        if name.startswith("index_") and name != "index_abd":
            q[j] = 0.3  # a gently flexed index: MuJoCo must pose it like Kinematics does
    centre, normal = pad_centre(robot_hand, "index_distal", q)
    radius = 0.006
    p = centre + normal * (radius - 0.0005)  # pressing 0.5 mm into the pad
    with_obj = robot_scene.render(q, IDENTITY, np.concatenate([p, [1, 0, 0, 0]])[None])
    without = robot_scene.render(q, IDENTITY, HIDDEN[None])
    u, v = robot_scene.project(p[None])[0]
    assert 0 <= u < W and 0 <= v < H
    mask = differs(with_obj, without)
    ys, xs = np.nonzero(mask)
    assert mask[int(round(v)), int(round(u))]
    assert 8 < mask.sum() < 200
    assert abs(xs.mean() - u) < 1.5 and abs(ys.mean() - v) < 1.5
    # the pad is where Kinematics says: bright pad pixel under the object
    pu, pv = np.round(robot_scene.project(centre[None])[0]).astype(int)
    pad_pixel = without[pv, pu].astype(float)
    assert pad_pixel.mean() > 120, pad_pixel
    # the object is red and occludes the pad
    obj_pixel = with_obj[int(round(v)), int(round(u))].astype(float)
    assert obj_pixel[0] > obj_pixel[1] + 40


def _key_lit(cast_shadow: bool) -> SceneLook:
    """The nominal look lit by one key light from the camera's side, 36 degrees
    off the vertical (the generator's key lights lie 5-40 degrees off it)."""
    return SceneLook(lights=[render.Light([0.6, -0.4, -1.0], [0.6, 0.6, 0.6], 0.2, cast_shadow=cast_shadow)])


def test_shadow_parts_from_a_held_object_and_meets_it_at_contact(robot_hand):
    """The cue the shadows add: an object held off a pad darkens pixels a light
    without shadows leaves alone, some of them apart from the object (more
    than 2 pixels from it), and as the object comes down to touch, its shadow
    joins it."""
    from scipy import ndimage

    q = np.zeros(robot_hand.n_joints)
    centre, normal = pad_centre(robot_hand, "middle_middle", q)
    radius = 0.005
    sphere = ObjectSpec("sphere", "sphere", (radius,), (0.85, 0.2, 0.15, 1.0))
    apart = []
    with SceneRenderer(robot_hand, [sphere], _key_lit(True), W, H) as lit, SceneRenderer(robot_hand, [sphere], _key_lit(False), W, H) as plain:
        bare_lit, bare_plain = (r.render(q, IDENTITY, HIDDEN[None]) for r in (lit, plain))
        for gap in (0.012, 0.006, 0.003, -0.0005):  # the last presses 0.5 mm into the pad
            pose = np.concatenate([centre + normal * (radius + gap), [1, 0, 0, 0]])[None]
            img_lit, img_plain = lit.render(q, IDENTITY, pose), plain.render(q, IDENTITY, pose)
            obj = differs(img_plain, bare_plain)
            shadow = differs(img_lit, bare_lit) & ~obj
            assert shadow.any() and (img_lit[shadow].astype(int).sum(-1) < bare_lit[shadow].astype(int).sum(-1)).all(), gap
            apart.append(int((shadow & ~ndimage.binary_dilation(obj, iterations=2)).sum()))
    assert apart[0] >= 10 and apart[-1] <= 3, apart  # the object covers about 26 pixels
    assert apart == sorted(apart, reverse=True), apart


def test_shadows_change_only_the_key_light(robot_hand):
    """``shadows`` draws no random numbers: the same seed gives the same look
    with the key light alone casting; looks saved before the field existed
    load without shadows; the scene asks for a shadow map only when a light casts."""
    for seed in range(5):
        with_, without = (SceneLook.sample(np.random.default_rng(seed), "robot", shadows=s) for s in (True, False))
        assert [light.cast_shadow for light in with_.lights] == [True] + [False] * (len(with_.lights) - 1)
        assert not any(light.cast_shadow for light in without.lights)
        for light in with_.lights:
            light.cast_shadow = False
        assert with_ == without
    old = SceneLook.sample(np.random.default_rng(0), "robot", shadows=False).to_dict()
    for light in old["lights"]:
        del light["cast_shadow"]
    assert not any(light.cast_shadow for light in SceneLook.from_dict(old).lights)
    assert 'shadowsize="0"' in render.build_mjcf(robot_hand, [], _key_lit(False))
    xml = render.build_mjcf(robot_hand, [], _key_lit(True))
    assert f'shadowsize="{render.SHADOW_MAP_SIZE}"' in xml and 'castshadow="true"' in xml and 'directional="false"' in xml


def test_every_object_kind_renders_where_projected(robot_hand):
    specs = [
        ObjectSpec("sphere", "sphere", (0.006,)),
        ObjectSpec("capsule", "capsule", (0.004, 0.01)),
        ObjectSpec("cylinder", "cylinder", (0.005, 0.01)),
        ObjectSpec("box", "box", (0.008, 0.005, 0.005)),
        ObjectSpec("ellipsoid", "ellipsoid", (0.004, 0.009, 0.004)),
        ObjectSpec("torus", "torus", (0.007, 0.0022)),
    ]
    centres = np.array([[x, y, 0.0] for x in (-0.01, 0.09) for y in (0.0, 0.08, 0.16)])
    poses = np.concatenate([centres, np.tile([1.0, 0, 0, 0], (6, 1))], 1)
    with SceneRenderer(robot_hand, specs, SceneLook(), W, H) as r:
        q = np.zeros(robot_hand.n_joints)
        empty = r.render(q, HIDDEN, np.tile(HIDDEN, (6, 1)))
        full = r.render(q, HIDDEN, poses)
        uv = r.project(centres)
    mask = differs(full, empty)
    for (u, v), spec in zip(uv, specs):
        window = mask[int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4]
        assert window.mean() > 0.4, spec.kind
    # the torus is a ring: its hole shows the backdrop, seen along its axis from +z
    u, v = np.round(uv[5]).astype(int)
    assert not mask[v, u]


def test_rendering_is_deterministic(robot_scene, robot_hand):
    rng = np.random.default_rng(0)
    lim = robot_hand.joint_limits
    q = rng.uniform(lim[:, 0], lim[:, 1]) * 0.5
    base = np.array([0.003, -0.004, 0.002, 0.999, 0.02, -0.01, 0.03])
    pose = np.array([[0.03, 0.17, 0.02, 0.9, 0.1, 0.3, 0.2]])
    a = robot_scene.render(q, base, pose)
    robot_scene.render(np.zeros(robot_hand.n_joints), IDENTITY, HIDDEN[None])
    b = robot_scene.render(q, base, pose)
    assert np.array_equal(a, b)
    with SceneRenderer(robot_hand, robot_scene.objects, robot_scene.look, W, H) as other:
        assert np.array_equal(other.render(q, base, pose), a)


def test_joints_are_set_by_name(robot_scene, robot_hand):
    """A hand whose links are listed breadth-first (so its joint order is not
    MuJoCo's depth-first order) renders the same pose identically."""
    depth = {}
    for link in robot_hand.links:
        depth[link.name] = 0 if link.parent is None else depth[link.parent] + 1
    shuffled = copy.copy(robot_hand)
    shuffled.links = sorted(robot_hand.links, key=lambda link: depth[link.name])
    assert shuffled.joint_names != robot_hand.joint_names
    q = np.linspace(0.05, 0.6, robot_hand.n_joints)
    by_name = dict(zip(robot_hand.joint_names, q))
    q_shuffled = np.array([by_name[n] for n in shuffled.joint_names])
    with SceneRenderer(shuffled, robot_scene.objects, robot_scene.look, W, H) as r:
        b = r.render(q_shuffled, IDENTITY, HIDDEN[None])
    a = robot_scene.render(q, IDENTITY, HIDDEN[None])
    assert np.array_equal(a, b)
    assert differs(a, robot_scene.render(np.zeros_like(q), IDENTITY, HIDDEN[None])).sum() > 100


def test_base_pose_moves_the_hand(robot_scene, robot_hand):
    q = np.zeros(robot_hand.n_joints)
    centre, _ = pad_centre(robot_hand, "middle_distal", q)
    shift = np.array([0.0, -0.03, 0.0])
    img = robot_scene.render(q, np.concatenate([shift, [1, 0, 0, 0]]), HIDDEN[None])
    u, v = np.round(robot_scene.project((centre + shift)[None])[0]).astype(int)
    assert img[v, u].mean() > 120  # the white pad moved with the base


def test_nan_pose_hides_the_object(robot_scene, robot_hand):
    q = np.zeros(robot_hand.n_joints)
    hidden = robot_scene.render(q, IDENTITY, HIDDEN[None])
    with SceneRenderer(robot_hand, [], robot_scene.look, W, H) as bare:
        assert np.array_equal(hidden, bare.render(q, IDENTITY))
    shown = robot_scene.render(q, IDENTITY, np.array([[0.0, 0.08, 0.02, 1, 0, 0, 0]]))
    assert differs(shown, hidden).sum() > 8
    with pytest.raises(ValueError, match="NaN"):
        robot_scene.render(q, IDENTITY, np.array([[0.0, np.nan, 0.02, 1, 0, 0, 0]]))
    with pytest.raises(ValueError):
        robot_scene.render(q, IDENTITY, np.zeros((2, 7)))
    with pytest.raises(ValueError):
        robot_scene.render(q[:-1], IDENTITY, HIDDEN[None])


def test_human_hand_renders_in_skin_colours():
    hand = human_hand(np.random.default_rng(4))
    skin = np.asarray(hand.meta["skin_rgb"])
    q = np.zeros(hand.n_joints)
    with SceneRenderer(hand, [], SceneLook(domain="human"), W, H) as r:
        img = r.render(q, IDENTITY)
        empty = r.render(q, HIDDEN)
    mask = differs(img, empty)
    assert mask.mean() > 0.2
    colour = np.median(img[mask].astype(float), axis=0)
    assert colour[0] > colour[1] > colour[2]
    chroma = colour / colour.sum()
    assert np.abs(chroma - skin / skin.sum()).max() < 0.04, (chroma, skin / skin.sum())


def test_looks_change_the_background(robot_hand):
    q = np.zeros(robot_hand.n_joints)
    backgrounds = []
    for seed in range(4):
        look = SceneLook.sample(np.random.default_rng(seed), "robot")
        with SceneRenderer(robot_hand, [], look, W, H) as r:
            backgrounds.append(r.render(q, HIDDEN).astype(float))
            hand_img = r.render(q, IDENTITY)
        assert differs(hand_img, backgrounds[-1].astype(np.uint8)).mean() > 0.15
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.abs(backgrounds[i] - backgrounds[j]).mean() > 5, (i, j)


def test_camera_matrices(robot_scene):
    k = robot_scene.intrinsics()
    assert k.shape == (3, 3) and k[0, 0] == pytest.approx(k[1, 1]) and k[0, 2] == pytest.approx((W - 1) / 2)
    t = robot_scene.world_to_camera()
    assert t.shape == (4, 4)
    assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3))
    look = robot_scene.look
    eye_cam = t[:3, :3] @ look.camera_eye + t[:3, 3]
    target_cam = t[:3, :3] @ look.camera_target + t[:3, 3]
    assert np.allclose(eye_cam, 0, atol=1e-9)
    assert target_cam[2] > 0.25 and np.allclose(target_cam[:2], 0, atol=1e-6)  # z forward
    assert np.allclose(robot_scene.project(np.array(look.camera_target)[None]), [[(W - 1) / 2, (H - 1) / 2]])
    # image-down (+y in OpenCV) is the camera's -up
    up_cam = t[:3, :3] @ np.asarray(look.camera_up)
    assert up_cam[1] < -0.8  # the up vector (-x) leaves the image plane by the 31 degree tilt


def test_close_is_idempotent_and_final(robot_hand):
    r = SceneRenderer(robot_hand, [], SceneLook(), W, H, share_gl=False)
    r.render(np.zeros(robot_hand.n_joints))
    r.close()
    r.close()
    with pytest.raises(RuntimeError):
        r.render(np.zeros(robot_hand.n_joints))


def test_antialias_shades_edges_by_coverage(robot_hand):
    """With multisampling an edge pixel takes the share of the object that
    covers it, as a camera's pixel integrates the light: the shade-weighted
    centre of a small sphere then follows a sub-pixel move (steps of 0.05 px)
    much more closely than the aliased render's, whose edges jump by whole
    pixels. Same scenes, so 0 stays the renders of datasets made before."""
    sphere = ObjectSpec("sphere", "sphere", (0.004,), (0.85, 0.2, 0.15, 1.0))
    q = np.zeros(robot_hand.n_joints)
    ys, xs = np.mgrid[:H, :W]
    rms = {}
    for samples in (0, 4):
        with SceneRenderer(robot_hand, [sphere], SceneLook(), W, H, antialias=samples) as r:
            assert f'offsamples="{samples}"' in r.xml
            empty = r.render(q, HIDDEN, HIDDEN[None]).astype(float)
            centre = np.array([0.04, 0.09, 0.0])
            across = r.world_to_camera()[0, :3]  # the camera's x axis, in the world
            per_px = 0.001 / np.linalg.norm(r.project((centre + 0.001 * across)[None])[0] - r.project(centre[None])[0])
            errors = []
            for k in range(21):
                p = centre + across * per_px * 0.05 * k
                weight = np.abs(r.render(q, HIDDEN, np.concatenate([p, [1, 0, 0, 0]])[None]) - empty).sum(-1)
                errors.append((weight * xs).sum() / weight.sum() - r.project(p[None])[0][0])
        errors = np.asarray(errors) - np.mean(errors)
        rms[samples] = float(np.sqrt(np.mean(errors**2)))
    assert rms[4] < 0.12 and rms[4] < 0.7 * rms[0], rms  # measured 0.08 against 0.18 px


def test_antialias_is_checked():
    from mtnet.hand.robot import default_robot_hand

    for bad in (-1, render.MAX_ANTIALIAS + 1):
        with pytest.raises(ValueError, match="antialias"):
            SceneRenderer(default_robot_hand(), [], SceneLook(), antialias=bad)
