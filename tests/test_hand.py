import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from mtnet.hand import HandDescription, HandFormatError, Kinematics
from mtnet.hand.human import follow_robot_pose, human_hand


def test_default_layout_counts(robot_hand):
    assert robot_hand.n_taxels == 1140
    assert robot_hand.n_sensors == 11
    assert robot_hand.n_fingers == 4
    assert robot_hand.fingers == ["index", "middle", "ring", "thumb"]
    per_sensor = [len(robot_hand.sensor_taxels(s)) for s in range(11)]
    assert per_sensor == [120, 100, 80] * 3 + [120, 120]
    # sensors per finger: 3 x 3 + 2 on the thumb
    fingers = [s.finger for s in robot_hand.sensors]
    assert [fingers.count(f) for f in robot_hand.fingers] == [3, 3, 3, 2]


def test_pitch_is_one_mm_and_no_overlaps(robot_hand):
    tree = cKDTree(robot_hand.taxel_pos)
    d, _ = tree.query(robot_hand.taxel_pos, k=2)
    nn = d[:, 1]
    assert np.all(np.abs(nn - 1e-3) <= 0.1e-3), (nn.min(), nn.max())
    assert len(tree.query_pairs(0.5e-3)) == 0


def test_taxel_frames_are_orthonormal(robot_hand):
    n, u, v = robot_hand.taxel_normal, robot_hand.taxel_shear_u, robot_hand.taxel_shear_v
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert np.allclose(np.einsum("ij,ij->i", n, u), 0, atol=1e-9)
    assert np.allclose(np.linalg.norm(v, axis=1), 1)
    # pads face out of the palm at rest
    assert (n[:, 2] > 0.5).all()


def test_save_load_round_trip(tmp_path, robot_hand):
    path = robot_hand.save(tmp_path / "hand.json")
    loaded = HandDescription.load(path)
    assert loaded.identity() == robot_hand.identity()
    assert np.allclose(loaded.taxel_pos, robot_hand.taxel_pos, atol=1e-9)
    assert loaded.joint_names == robot_hand.joint_names
    assert json.loads(path.read_text())["format"] == "mtnet-hand"


def test_forward_kinematics_moves_taxels_rigidly(robot_hand):
    kin = Kinematics(robot_hand)
    q = np.zeros(robot_hand.n_joints)
    pos0, _, _ = kin.taxel_frames(q)
    assert np.allclose(pos0, robot_hand.taxel_pos)
    q[robot_hand.joint_names.index("index_middle")] = 0.8
    pos1, normal1, _ = kin.taxel_frames(q)
    moved = np.linalg.norm(pos1 - pos0, axis=1) > 1e-6
    index_distal = robot_hand.taxel_sensor == robot_hand.sensor_names.index("index_distal")
    index_prox = robot_hand.taxel_sensor == robot_hand.sensor_names.index("index_proximal")
    assert moved[index_distal].all() and not moved[index_prox].any()
    # rigid: distances within a sensor are kept
    a = pos0[index_distal]
    b = pos1[index_distal]
    assert np.allclose(np.linalg.norm(a[1:] - a[0], axis=1), np.linalg.norm(b[1:] - b[0], axis=1))
    # flexion curls the finger towards the palm side (+z)
    assert pos1[index_distal, 2].mean() > pos0[index_distal, 2].mean() + 0.005
    meshes = kin.link_meshes(q)
    assert "index_distal" in meshes and meshes["index_distal"].is_watertight is not None


def test_human_hand_follows_robot(robot_hand):
    human = human_hand(np.random.default_rng(1))
    assert human.n_fingers == 5 and human.domain == "human" and human.n_taxels == 0
    q = np.zeros((3, robot_hand.n_joints))
    q[:, robot_hand.joint_names.index("ring_proximal")] = 0.5
    qh = follow_robot_pose(robot_hand, human, q)
    assert qh.shape == (3, human.n_joints)
    assert np.allclose(qh[:, human.joint_names.index("little_proximal")], 0.5)
    assert np.allclose(qh[:, human.joint_names.index("ring_proximal")], 0.5)
    other = human_hand(np.random.default_rng(2))
    assert other.meta["skin_rgb"] != human.meta["skin_rgb"]


def _broken(robot_hand, tmp_path, mutate):
    d = robot_hand.to_dict()
    mutate(d)
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(d))
    return path


def test_duplicate_taxels_rejected(robot_hand, tmp_path):
    def dup(d):
        d["taxels"]["pos"][5] = d["taxels"]["pos"][4]

    path = _broken(robot_hand, tmp_path, dup)
    with pytest.raises(HandFormatError, match=r"broken.json.*taxels 4 and 5 overlap"):
        HandDescription.load(path)


@pytest.mark.parametrize("scale, words", [
    (1e300, r"lies \d(\.\d+)?e\+29\d m from the hand frame's origin"),  # once scipy's own "floating point overflow", naming no file
    (1000.0, r"lies \d+(\.\d+)? m from the hand frame's origin, past the 2 m any hand reaches: .*millimetres"),
])
def test_taxels_far_past_any_hand_are_rejected(robot_hand, tmp_path, scale, words):
    def far(d):
        d["taxels"]["pos"] = (np.asarray(d["taxels"]["pos"]) * scale).tolist()

    with pytest.raises(HandFormatError, match=r"broken.json: taxels.pos\[\d+\] " + words):
        HandDescription.load(_broken(robot_hand, tmp_path, far))


def test_nan_taxels_rejected(robot_hand, tmp_path):
    def nan(d):
        d["taxels"]["pos"][7][1] = float("nan")

    path = _broken(robot_hand, tmp_path, nan)
    with pytest.raises(HandFormatError, match=r"broken.json.*NaN.*taxel 7"):
        HandDescription.load(path)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(version=99), "version 99 is not supported"),
        (lambda d: d.update(version=True), "version True is not supported"),  # equal to 1 in Python: it was read
        (lambda d: d.update(version=1.0), "version 1.0 is not supported"),
        (lambda d: d.update(format="other"), "not a hand description"),
        (lambda d: d["taxels"]["sensor"].__setitem__(0, 42), r"taxels\.sensor\[0\] is 42: .*\[0, 11\)"),
        (lambda d: d["taxels"]["finger"].__setitem__(0, 3), r"taxels\.finger\[0\] is 3 but .*sensors\[0\].*finger 0"),
        (lambda d: d["taxels"]["normal"].pop(), r"taxels\.normal has 1139 rows, expected 1140"),
        (lambda d: d["links"].append(dict(d["links"][1])), "duplicate link names"),
    ],
)
def test_malformed_hand_rejected(robot_hand, tmp_path, mutate, message):
    path = _broken(robot_hand, tmp_path, mutate)
    with pytest.raises(HandFormatError, match=message):
        HandDescription.load(path)


def test_not_json_rejected(tmp_path):
    path = tmp_path / "hand.json"
    path.write_text("{ not json")
    with pytest.raises(HandFormatError, match="hand.json: not valid JSON"):
        HandDescription.load(path)
    path.write_bytes(b"\xd2\x81\x00\xff" * 8)  # a binary file: the error still names it
    with pytest.raises(HandFormatError, match="hand.json: not valid JSON \\(not UTF-8 text"):
        HandDescription.load(path)


def test_custom_hand_with_other_counts(robot_hand, tmp_path):
    """A user's hand with other counts loads, and nothing assumes 1,140."""
    d = robot_hand.to_dict()
    keep = [i for i, s in enumerate(d["taxels"]["sensor"]) if s in (0, 9)]
    for key in d["taxels"]:
        d["taxels"][key] = [d["taxels"][key][i] for i in keep]
    d["taxels"]["sensor"] = [0 if s == 0 else 1 for s in d["taxels"]["sensor"]]
    d["sensors"] = [d["sensors"][0], d["sensors"][9]]
    d["taxels"]["finger"] = [0 if s == 0 else 3 for s in d["taxels"]["sensor"]]
    path = tmp_path / "two_sensor.json"
    path.write_text(json.dumps(d))
    hand = HandDescription.load(path)
    assert hand.n_taxels == 240 and hand.n_sensors == 2
    assert hand.identity() != robot_hand.identity()


# ------------------------------------------------------------- audit: what a hand file may not get away with
def _set(path, value):
    """A mutation that sets d[...] at ``path`` (keys and indices) to ``value``."""

    def mutate(d):
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value

    return mutate


def test_exported_child_links_keep_identity_pos_quat(robot_hand):
    # hand export writes pos [0,0,0] / quat [1,0,0,0] on every link: those stay valid
    links = robot_hand.to_dict()["links"]
    assert all(link["pos"] == [0, 0, 0] and link["quat"] == [1, 0, 0, 0] for link in links if link["parent"])


@pytest.mark.parametrize("key, value", [("pos", [0, 0.05, 0]), ("quat", [0.7071068, 0.7071068, 0, 0])])
def test_child_link_offset_refused(robot_hand, tmp_path, key, value):
    """A child link's own pos/quat would be ignored (its joint places it): refused."""
    path = _broken(robot_hand, tmp_path, _set(("links", 2, key), value))
    with pytest.raises(HandFormatError, match=rf"broken.json: links\[2\]\.{key} .*links\[2\]\.joint\.{key}"):
        HandDescription.load(path)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (_set(("links", 3, "geoms", 0, "size"), []), r"links\[3\]\.geoms\[0\]\.size must be 3 positive"),
        (_set(("links", 0, "geoms", 1, "size"), [0.02, -0.01]), r"links\[0\]\.geoms\[1\]\.size must be 2 positive"),
        (_set(("links", 3, "geoms", 0, "size"), [0.01, 0.01, 0.01, 0.01]), r"links\[3\]\.geoms\[0\]\.size must be 3 positive .* got \[0.01, 0.01, 0.01, 0.01\]"),
        (_set(("links", 0, "quat"), [0, 0, 0, 0]), r"links\[0\]\.quat .*unit quaternion.*norm 0"),
        (_set(("links", 0, "quat"), [float("nan"), 0, 0, 0]), r"links\[0\]\.quat .*finite"),
        (_set(("links", 2, "joint", "quat"), [1, 0.5, 0, 0]), r"links\[2\]\.joint\.quat .*unit quaternion.*norm 1\.118"),
        (_set(("links", 3, "geoms", 0, "quat"), [2, 0, 0, 0]), r"links\[3\]\.geoms\[0\]\.quat .*norm 2"),
        (_set(("links", 2, "joint", "axis"), [1, 0]), r"links\[2\]\.joint\.axis .*3 finite"),
        (_set(("links", 0, "pos"), [0, 0]), r"links\[0\]\.pos .*3 finite"),
        (_set(("links", 3, "geoms", 0, "role"), "pda"), r"links\[3\]\.geoms\[0\]\.role .*'shell' or 'pad'"),
        (_set(("links", 0, "joint"), {"name": "j", "axis": [1, 0, 0], "lower": 0, "upper": 1}), r"links\[0\]\.joint: the root link"),
        (_set(("domain",), "robto"), r"domain .*'robto'.*'robot' or 'human'"),
        (_set(("units", "length"), "mm"), r"units\.length .*'m'"),
        (_set(("links", 2, "offset"), [0, 0.05, 0]), r"links\[2\]: unknown key 'offset'"),
        (_set(("links", 2, "joint", "Pos"), [0, 0.05, 0]), r"links\[2\]\.joint: unknown key 'Pos'"),
        (_set(("links", 2, "pos"), None), r"links\[2\]\.pos .*list of numbers"),
        (_set(("links", 2, "joint", "lower"), "0"), r"links\[2\]\.joint\.lower .*number"),
    ],
)
def test_geometry_refused_with_json_path(robot_hand, tmp_path, mutate, message):
    path = _broken(robot_hand, tmp_path, mutate)
    with pytest.raises(HandFormatError, match=r"broken.json: " + message):
        HandDescription.load(path)


def test_robot_hand_without_taxels_refused(robot_hand, tmp_path):
    """Empty taxel arrays with 11 sensors: every sensor lacks taxels, so refused."""
    path = _broken(robot_hand, tmp_path, _set(("taxels",), {k: [] for k in ("pos", "normal", "shear_u", "sensor", "finger")}))
    with pytest.raises(HandFormatError, match=r"broken.json: sensors without taxels: index_proximal, .*thumb_distal"):
        HandDescription.load(path)


def test_integer_fields_must_be_integers(robot_hand, tmp_path):
    path = _broken(robot_hand, tmp_path, lambda d: d["taxels"]["sensor"].__setitem__(0, 1.5))
    with pytest.raises(HandFormatError, match=r"broken.json: taxels\.sensor\[0\] is 1\.5: expected an integer"):
        HandDescription.load(path)
    path = _broken(robot_hand, tmp_path, lambda d: d["taxels"]["finger"].__setitem__(3, True))
    with pytest.raises(HandFormatError, match=r"taxels\.finger\[3\] is True: expected an integer"):
        HandDescription.load(path)
    # an integral float is the same number
    path = _broken(robot_hand, tmp_path, lambda d: d["taxels"]["sensor"].__setitem__(0, 0.0))
    assert HandDescription.load(path).identity() == robot_hand.identity()


def _perpendicular_broken(d):
    d["taxels"]["shear_u"][9] = d["taxels"]["normal"][9]


@pytest.mark.parametrize(
    "mutate, message",
    [
        (_set(("links", 2, "joint", "lower"), float("nan")), r"links\[2\]\.joint\.lower .*not a finite number"),
        (_set(("links", 2, "joint", "upper"), float("inf")), r"links\[2\]\.joint\.upper .*not a finite number"),
        (_set(("links", 2, "joint", "lower"), 2.0), r"links\[2\]\.joint: lower limit 2 is above upper limit"),
        (_set(("links", 2, "parent"), "no_such_link"), r"links\[2\]\.parent: no link is named 'no_such_link'"),
        (_set(("links", 2, "parent"), "ring_distal"), r"links\[2\]\.parent: 'ring_distal' is listed after it \(links\[\d+\]\)"),
        (_set(("sensors", 1, "link"), "nowhere"), r"sensors\[1\]\.link: no link is named 'nowhere'"),
        (_perpendicular_broken, r"taxels\.shear_u\[9\] is not perpendicular to taxels\.normal\[9\]"),
        (_set(("taxels", "normal", 4), [0, 0, 2]), r"taxels\.normal\[4\] .*unit vector.*norm 2"),
        # each of these was read: a pad moving with one finger and counted for another, a blank name,
        # "0 rows" for a missing array, a person wearing sensors
        (_set(("sensors", 0, "link"), "middle_proximal"), r"sensors\[0\] \('index_proximal'\) is on finger 'index', but its link 'middle_proximal' is on finger 'middle'"),
        (_set(("name",), ""), r"name is empty"),
        (_set(("sensors", 2, "name"), " "), r"sensors\[2\]\.name is empty"),
        (lambda d: d["taxels"].pop("normal"), r"taxels\.normal is missing"),
        (_set(("domain",), "human"), r"a human hand carries no sensors or taxels; this one has 11 sensors and 1140 taxels"),
    ],
)
def test_messages_name_the_file_keys(robot_hand, tmp_path, mutate, message):
    path = _broken(robot_hand, tmp_path, mutate)
    with pytest.raises(HandFormatError, match=r"broken.json: " + message):
        HandDescription.load(path)


def test_builtin_hands_validate():
    from mtnet.hand.robot import default_robot_hand

    for hand in [default_robot_hand(), human_hand(None)] + [human_hand(np.random.default_rng(s)) for s in range(5)]:
        back = HandDescription.from_dict(json.loads(json.dumps(hand.to_dict())), source="round trip")
        assert back.identity() == hand.identity()


def test_editing_a_hands_dict_leaves_the_hand_as_it_was(robot_hand):
    """``to_dict`` handed out the hand's own ``meta``, and ``from_dict`` kept the caller's:
    a note added to the exported dict changed the hand, and its identity, unseen."""
    identity = robot_hand.identity()
    d = robot_hand.to_dict()
    d["meta"]["note"] = "my robot"
    assert "note" not in robot_hand.meta and robot_hand.identity() == identity
    noted = HandDescription.from_dict(d)
    d["meta"]["note"] = "changed after reading"
    assert noted.meta["note"] == "my robot"
