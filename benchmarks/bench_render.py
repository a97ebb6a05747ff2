"""What a frame costs to render, with and without the key light's shadows (``--shadows``).

The same episodes (robot scenes drawn as the generator draws them, seed 0)
are rendered in turn, once with the look as sampled and once with its key
light casting shadows, one episode of each at a time so that the machine's
drift falls on both alike. Reported: the median milliseconds per frame of
each and their ratio, one process, the GL context created once.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks import Result, load, machine, median, now, spread


def _ms_per_frame(hand, script, look) -> float:
    from mtnet.geometry import matrix_to_pose
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.episode import poses_7
    from mtnet.sim.render import SceneRenderer

    kin = Kinematics(hand)
    poses = [(script.q[t], matrix_to_pose(script.base[t]), poses_7(script.object_world(kin, t))) for t in range(script.n_frames)]
    with SceneRenderer(hand, script.objects, look) as renderer:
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
    without, with_ = GenerateConfig(), GenerateConfig(shadows=True)
    plain, shadowed = [], []
    frames = 0
    for i in range(episodes):
        item = {"id": i, "object": SEEN_OBJECTS[i % len(SEEN_OBJECTS)]}
        script = simulate_vt_episode(hand, without, item)[0]
        looks = [vt_look(cfg, item) for cfg in (without, with_)]  # the same look, with and without shadows
        plain.append(_ms_per_frame(hand, script, looks[0]))
        shadowed.append(_ms_per_frame(hand, script, looks[1]))
        frames += script.n_frames
        print(f"[render] episode {i + 1}/{episodes}: {plain[-1]:.2f} / {shadowed[-1]:.2f} ms a frame", file=sys.stderr, flush=True)
    info["load_after"] = load()
    ratios = np.divide(shadowed, plain)
    rows = [
        ["episodes (frames each way)", f"{episodes} ({frames:,})"],
        ["without shadows (the default)", spread(plain) + " ms a frame"],
        [f"with the key light's shadows (`--shadows`, {SHADOW_MAP_SIZE} x {SHADOW_MAP_SIZE} map)", spread(shadowed) + " ms a frame"],
        ["ratio, with / without (per episode)", spread(ratios) + f"; medians' ratio {median(shadowed) / median(plain):.2f}x"],
    ]
    notes = [
        "160 x 120 frames of the default robot hand, one process (llvmpipe's own threads as it chooses), MuJoCo on the machine's GL; "
        "each episode rendered without and then with shadows, the same scene and look.",
        "Rendering only: the generator also simulates the forces, compresses and writes each episode.",
    ]
    return Result("render", "Rendering a frame, with and without shadows (`benchmarks/bench_render.py`)", ["measure", "value"], rows, notes, info, date)
