import numpy as np
import pytest

from mtnet.hand import Kinematics
from mtnet.hand.human import human_hand
from mtnet.sim.contact import ContactModel
from mtnet.sim.episode import HIDDEN, WORLD, annotate_events, reproduce_by_human, script_episode, simulate_forces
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


def test_annotate_events_records_what_was_touched_and_what_no_event_covers():
    names = ["a", "b", "c"]
    contact = np.zeros((12, 3), bool)
    contact[2:5, 0] = True  # the dual's first pad; its second ("b") is never reached
    contact[8:10, 2] = True  # a pad no event names: a held object the fingers moved into
    contact[11, 2] = True  # another run of it
    events = [{"kind": "dual", "sensors": ["a", "b"], "start": 1, "end": 6}, {"kind": "near_miss", "sensors": ["b"], "start": 7, "end": 11}]
    out = annotate_events(events, contact, names)
    assert [(e["kind"], e["touched"], e["start"], e["end"]) for e in out] == [
        ("dual", ["a"], 1, 6), ("near_miss", [], 7, 11), ("incidental", ["c"], 8, 9), ("incidental", ["c"], 11, 11)]
    assert events[0] == {"kind": "dual", "sensors": ["a", "b"], "start": 1, "end": 6}  # the script's own are left as they were


def test_generated_events_cover_every_contact_and_near_misses_keep_their_distance(tmp_path):
    """A near miss came within 0.3-3 mm of its pad on its approach's last frame (the stand-off
    was added only from the press on) and jumped back; some dual bars reached one pad of two,
    and objects held still pressed pads that no event named."""
    from mtnet.data import format as fmt
    from mtnet.data.generate import GenerateConfig, generate
    from mtnet.data.proximity import episode_clearance

    root = tmp_path / "ds"
    generate(root, GenerateConfig(episodes=24, hand_sequences=0, seed=11), workers=1, progress=False)
    hand = fmt.load_hand(root)
    kin = Kinematics(hand)
    near_misses = 0
    for e in fmt.read_manifest(root)["episodes"]:
        ep = fmt.read_episode(root / e["file"])
        covered = np.zeros_like(ep.arrays["contact"])
        clearance = episode_clearance(kin, ep.arrays["joints"], ep.arrays["hand_pose"], ep.arrays["object_pose"], ep.meta["objects"])
        for event in ep.meta["events"]:
            ids = [hand.sensor_names.index(s) for s in event["touched"]]
            covered[event["start"] : event["end"] + 1, ids] = True
            assert event["start"] <= event.get("press_start", event["start"]) <= event.get("release_end", event["end"]) <= event["end"] < ep.n_frames
            if event["kind"] == "near_miss":
                near_misses += 1
                named = [hand.sensor_names.index(s) for s in event["sensors"]]
                assert clearance[event["start"] : event["end"] + 1, named].min() > 1.4e-3  # its stand-off is drawn from 1.5-5 mm
        assert not (ep.arrays["contact"] & ~covered).any()
    assert near_misses >= 2
