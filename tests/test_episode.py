import numpy as np
import pytest

from mtnet.hand import Kinematics
from mtnet.hand.human import human_hand
from mtnet.sim.contact import ContactModel
from mtnet.sim.episode import HIDDEN, WORLD, reproduce_by_human, script_episode, simulate_forces
from mtnet.sim.objects import ALL_OBJECTS


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_touch_events_make_contact_on_their_sensor(robot_hand, name):
    touched = 0
    for seed in range(4):
        script = script_episode(robot_hand, np.random.default_rng(seed), name, distractor=False)
        assert 46 <= script.n_frames <= 62
        model = ContactModel(robot_hand, script.objects)
        forces = simulate_forces(robot_hand, script, model)
        state = model.sensor_contact(forces)
        assert np.isfinite(forces).all()
        for event in script.events:
            window = slice(event["start"], event["end"] + 1)
            ids = [robot_hand.sensor_names.index(s) for s in event["sensors"]]
            if event["kind"] == "near_miss":
                assert not state[window][:, ids].any()
            elif state[window][:, ids].any():
                touched += 1
        # no force outside every event window (the object only moves in the air there)
        outside = np.ones(script.n_frames, bool)
        for event in script.events:
            outside[event["start"] : event["end"] + 1] = False
        assert not state[outside].any()
    assert touched >= 3


def test_hand_moves_and_distractor_never_touches(robot_hand):
    moved = 0
    for seed in range(6):
        script = script_episode(robot_hand, np.random.default_rng(seed), "sphere", distractor=True)
        assert len(script.objects) == 2
        moved += np.ptp(script.q, axis=0).max() > 0.02
        distractor_only = ContactModel(robot_hand, script.objects[1:])
        kin = Kinematics(robot_hand)
        for t in range(script.n_frames):
            pos, normal, shear_u = kin.taxel_frames(script.q[t], script.base[t])
            pose = script.object_world(kin, t)[1]
            assert np.all(distractor_only.step(pos, normal, shear_u, [pose]) == 0)
        assert (script.object_anchor[:, 1] == HIDDEN).any() or (script.object_anchor[:, 1] == WORLD).all()
    assert 1 <= moved <= 5  # some episodes move the hand, some keep it still


def test_human_reproduction_timing(robot_hand):
    script = script_episode(robot_hand, np.random.default_rng(5), "capsule")
    for seed in range(5):
        rng = np.random.default_rng(seed)
        rep = reproduce_by_human(robot_hand, human_hand(rng), script, rng)
        assert 0.8 <= rep.speed <= 1.25
        assert np.all(np.diff(rep.robot_time) > 0)  # monotonic
        pairs = rep.pairs(script.n_frames)
        assert np.all(np.diff(pairs[:, 0]) == 1) and np.all(np.diff(pairs[:, 1]) >= 0)
        assert pairs[:, 1].min() == 0 and pairs[:, 1].max() == script.n_frames - 1
        assert rep.script.q.shape == (len(rep.robot_time), 20)
        assert len(rep.script.objects) == len(script.objects)
