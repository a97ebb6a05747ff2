"""What a frame costs to render: aliased, anti-aliased (``--antialias``) and
with the key light's shadows (``--shadows``).

The same episodes (robot scenes drawn as the generator draws them, seed 0)
are rendered in turn: one sample per pixel, 4 multisamples per pixel, and one
sample with the key light casting shadows, one episode of each at a time so
that the machine's drift falls on all alike. Reported: the median milliseconds
per frame of each and their ratios to the aliased render, one process, the GL
context created once.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks import Result, load, machine, median, now, spread


def _ms_per_frame(hand, script, look, antialias: int) -> float:
    from mtnet.geometry import matrix_to_pose
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.episode import poses_7
    from mtnet.sim.render import SceneRenderer

    kin = Kinematics(hand)
    poses = [(script.q[t], matrix_to_pose(script.base[t]), poses_7(script.object_world(kin, t))) for t in range(script.n_frames)]
    with SceneRenderer(hand, script.objects, look, antialias=antialias) as renderer:
        renderer.render(*poses[0])  # the first frame compiles shaders
        t0 = time.perf_counter()
        for q, base, objects in poses:
            renderer.render(q, base, objects)
        return (time.perf_counter() - t0) / len(poses) * 1000


def run(episodes: int = 12) -> Result:
    from mtnet.data.generate import GenerateConfig, simulate_vt_episode, vt_look
    from mtnet.hand.robot import default_robot_hand
    from mtnet.sim.objects import SEEN_OBJECTS
    from mtnet.sim.render import SHADOW_MAP_SIZE

    info = machine()
    date = now()
    hand = default_robot_hand()
    default = GenerateConfig()
    plain, shadowed = GenerateConfig(shadows=False), GenerateConfig(shadows=True)
    variants = {  # name -> (look's settings, multisamples per pixel)
        "aliased": (plain, 0),
        "antialiased": (plain, 4),
        "shadows": (shadowed, 0),
    }
    ms: dict[str, list[float]] = {name: [] for name in variants}
    frames = 0
    for i in range(episodes):
        item = {"id": i, "object": SEEN_OBJECTS[i % len(SEEN_OBJECTS)]}
        script = simulate_vt_episode(hand, plain, item)[0]
        for name, (cfg, antialias) in variants.items():  # the same scene and look, but for the key light's shadows
            ms[name].append(_ms_per_frame(hand, script, vt_look(cfg, item, hand), antialias))
        frames += script.n_frames
        print(f"[render] episode {i + 1}/{episodes}: " + " / ".join(f"{v[-1]:.2f}" for v in ms.values()) + " ms a frame", file=sys.stderr, flush=True)
    info["load_after"] = load()

    def ratio(name: str) -> str:
        return spread(np.divide(ms[name], ms["aliased"])) + f"; medians' ratio {median(ms[name]) / median(ms['aliased']):.2f}x"

    def is_default(shadows: bool, antialias: int) -> str:
        return " (the default)" if (default.shadows, default.antialias) == (shadows, antialias) else ""

    rows = [
        ["episodes (frames each way)", f"{episodes} ({frames:,})"],
        ["aliased: one sample per pixel (`--antialias 0`)" + is_default(False, 0), spread(ms["aliased"]) + " ms a frame"],
        ["anti-aliased: 4 samples per pixel (`--antialias 4`)" + is_default(False, 4), spread(ms["antialiased"]) + " ms a frame"],
        [f"aliased with the key light's shadows (`--shadows --antialias 0`, {SHADOW_MAP_SIZE} x {SHADOW_MAP_SIZE} map)", spread(ms["shadows"]) + " ms a frame"],
        ["ratio, anti-aliased / aliased (per episode)", ratio("antialiased")],
        ["ratio, shadows / aliased (per episode)", ratio("shadows")],
    ]
    notes = [
        "160 x 120 frames of the default robot hand, one process (llvmpipe's own threads as it chooses), MuJoCo on the machine's GL; "
        "each episode rendered in the three ways in turn, the same scene and look.",
        "Rendering only: the generator also simulates the forces, compresses and writes each episode.",
    ]
    return Result("render", "Rendering a frame: aliased, anti-aliased and with shadows (`benchmarks/bench_render.py`)", ["measure", "value"], rows, notes, info, date)
