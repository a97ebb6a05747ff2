import json

import numpy as np
import pytest

from mtnet.data import format as fmt


def arrays(T=5, N=1140, S=11, J=16, O=1, H=24, W=32):
    rng = np.random.default_rng(0)
    return {
        "frames": rng.integers(0, 255, (T, H, W, 3), dtype=np.uint8),
        "forces": rng.normal(size=(T, N, 3)).astype(np.float32),
        "contact": rng.random((T, S)) > 0.5,
        "joints": rng.normal(size=(T, J)).astype(np.float32),
        "hand_pose": np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float32), (T, 1)),
        "object_pose": np.full((T, O, 7), np.nan, np.float32),
        "timestamps": np.arange(T) / 30.0,
    }


def test_round_trip(tmp_path, robot_hand):
    a = arrays()
    path = tmp_path / "ep.npz"
    fmt.write_episode(path, {"episode": 0}, a)
    ep = fmt.read_episode(path, fmt.hand_sizes(robot_hand))
    assert ep.meta["version"] == fmt.FORMAT_VERSION and ep.n_frames == 5
    for k, v in a.items():
        np.testing.assert_array_equal(ep.arrays[k], v)
    # readable with numpy alone, no pickle
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(str(z["meta"]))["format"] == "mtnet-dataset"
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left no temp file


def test_truncated_file_rejected(tmp_path):
    path = tmp_path / "ep_00003.npz"
    fmt.write_episode(path, {}, arrays())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(fmt.DatasetFormatError, match=r"ep_00003.npz: corrupt or truncated"):
        fmt.read_episode(path)


def test_garbage_file_rejected(tmp_path):
    path = tmp_path / "ep.npz"
    path.write_bytes(b"\x00" * 100)
    with pytest.raises(fmt.DatasetFormatError, match=r"ep.npz: corrupt or truncated"):
        fmt.read_episode(path)


def test_wrong_version_rejected(tmp_path):
    path = tmp_path / "ep.npz"
    a = arrays()
    np.savez(path, meta=np.array(json.dumps({"format": "mtnet-dataset", "version": 7, "kind": "vt", "frames": 5})), **a)
    with pytest.raises(fmt.DatasetFormatError, match=r"ep.npz: dataset format version 7"):
        fmt.read_episode(path)


def test_shapes_that_disagree_with_the_hand(tmp_path, robot_hand):
    path = tmp_path / "ep.npz"
    fmt.write_episode(path, {}, arrays(N=1139))
    with pytest.raises(fmt.DatasetFormatError, match=r"ep.npz: array 'forces'.*1139 but should be 1140 taxels"):
        fmt.read_episode(path, fmt.hand_sizes(robot_hand))
    fmt.write_episode(path, {}, arrays(S=10))
    with pytest.raises(fmt.DatasetFormatError, match=r"'contact'.*should be 11 sensors"):
        fmt.read_episode(path, fmt.hand_sizes(robot_hand))
    # the hand itself serves for its sizes (it was "'HandDescription' object is not iterable")
    with pytest.raises(fmt.DatasetFormatError, match=r"'contact'.*should be 11 sensors"):
        fmt.read_episode(path, robot_hand)


@pytest.mark.parametrize("sizes, message", [([1140], "must be a hand or its sizes"), ({"taxels": 1140}, r"has keys \['taxels'\]")])
def test_hand_sizes_of_another_kind_are_refused(tmp_path, sizes, message):
    fmt.write_episode(path := tmp_path / "ep.npz", {}, arrays())
    with pytest.raises(TypeError, match=message):
        fmt.read_episode(path, sizes)


def test_inconsistent_frame_counts_rejected(tmp_path):
    a = arrays()
    a["forces"] = a["forces"][:4]
    with pytest.raises(fmt.DatasetFormatError, match="should be 5 frames"):
        fmt.write_episode(tmp_path / "ep.npz", {}, a)


def test_nan_forces_rejected(tmp_path):
    a = arrays()
    a["forces"][2, 3, 0] = np.nan
    with pytest.raises(fmt.DatasetFormatError, match="'forces' holds NaN"):
        fmt.write_episode(tmp_path / "ep.npz", {}, a)


def test_not_a_dataset(tmp_path):
    with pytest.raises(fmt.DatasetFormatError, match="not a Mirror Touch dataset"):
        fmt.read_manifest(tmp_path)


def test_a_binary_manifest_names_the_file(tmp_path):
    (tmp_path / fmt.MANIFEST).write_bytes(b"\xd2\x81\x00\xff" * 16)
    with pytest.raises(fmt.DatasetFormatError, match=f"{fmt.MANIFEST}: not valid JSON \\(not UTF-8 text"):
        fmt.read_manifest(tmp_path)


def test_read_pairs_without_a_hand_part_is_empty(tmp_path):
    fmt.write_manifest(tmp_path, {"source": "synthetic", "episodes": [], "hand_sequences": []})
    pairs = fmt.read_pairs(tmp_path)
    assert pairs.shape == (0, 4) and pairs.dtype == np.int64
    # but a dataset that lists human sequences must have its pairs file
    fmt.write_manifest(tmp_path, {"source": "synthetic", "episodes": [], "hand_sequences": [{"id": 0, "file": fmt.sequence_file(0), "episode": 0, "split": "train"}]})
    with pytest.raises(fmt.DatasetFormatError, match=r"pairs.csv: file not found, but .*dataset.json lists 1 human sequence"):
        fmt.read_pairs(tmp_path)
    fmt.write_pairs(tmp_path, np.array([[0, 1, 0, 0], [0, 2, 0, 1]]))
    np.testing.assert_array_equal(fmt.read_pairs(tmp_path), [[0, 1, 0, 0], [0, 2, 0, 1]])


def test_corrupt_file_advice_without_a_manifest(tmp_path):
    path = tmp_path / "ep.npz"
    path.write_bytes(b"\x00" * 100)
    with pytest.raises(fmt.DatasetFormatError, match=r"a synthetic episode with `mtnet data generate`.*an imported recording with `mtnet data import`"):
        fmt.read_episode(path)


def _entry(i, split="train"):
    return {"id": i, "file": fmt.episode_file(i), "split": split}


@pytest.mark.parametrize("change, message", [
    (lambda m: m.pop("episodes"), r"'episodes' is missing"),
    (lambda m: m.update(episodes={"0": _entry(0)}), r"'episodes' is not a list"),
    (lambda m: m["episodes"][1].pop("split"), r"episodes\[1\] \(id 1\) has 'split' None, not one of train, val, test"),
    (lambda m: m["episodes"][1].update(split="training"), r"episodes\[1\] \(id 1\) has 'split' 'training'"),
    (lambda m: m["episodes"][0].pop("file"), r"episodes\[0\] \(id 0\) has 'file' None"),
    (lambda m: m["episodes"][0].update(file="../elsewhere/ep.npz"), r"episodes\[0\] \(id 0\) has 'file' '../elsewhere/ep.npz', not a path inside the dataset"),
    (lambda m: m["episodes"][0].pop("id"), r"episodes\[0\] has no integer 'id'"),
    (lambda m: m["episodes"].append(_entry(1)), r"episodes\[2\] \(id 1\): the id is listed twice"),
    (lambda m: m["hand_sequences"][0].pop("episode"), r"hand_sequences\[0\] \(id 0\) has no integer 'episode'"),
    (lambda m: m.update(hand_sequences=[7]), r"hand_sequences\[0\] is not a JSON object"),
    # a sequence of a train episode listed in test put that episode's targets in the test windows
    (lambda m: m["hand_sequences"][0].update(split="test"), r"hand_sequences\[0\] \(id 0\) has 'split' 'test', but the episode it reproduces \(0\) is in 'train'"),
])
def test_a_damaged_manifest_names_the_entry(tmp_path, change, message):
    """Every reader gets one clear error, not a KeyError (or a silently dropped episode)."""
    manifest = {"episodes": [_entry(0), _entry(1, "test")],
                "hand_sequences": [{"id": 0, "file": fmt.sequence_file(0), "episode": 0, "split": "train"}]}
    fmt.write_manifest(tmp_path, manifest)
    fmt.read_manifest(tmp_path)  # whole, it reads
    change(manifest)
    fmt.write_manifest(tmp_path, manifest)
    with pytest.raises(fmt.DatasetFormatError, match=f"dataset.json: {message}.*the manifest is damaged"):
        fmt.read_manifest(tmp_path)


def test_data_info_of_a_manifest_without_its_hand_says_so(tmp_path):
    from mtnet.data.info import dataset_info

    fmt.write_manifest(tmp_path, {"source": "synthetic", "episodes": [_entry(0)]})
    with pytest.raises(fmt.DatasetFormatError, match=r"dataset.json: its 'hand' .* is missing or incomplete"):
        dataset_info(tmp_path)
    (tmp_path / fmt.MANIFEST).write_text("[1, 2]")
    with pytest.raises(fmt.DatasetFormatError, match=r"dataset.json: not a Mirror Touch manifest \(not a JSON object\)"):
        fmt.read_manifest(tmp_path)


def _raw_episode(path, meta_change=None, **changes):
    """An episode written with np.savez directly, past write_episode's checks,
    as another tool (or a damaged copy) could leave it."""
    a = {**arrays(), **changes}
    meta = {"format": fmt.FORMAT_NAME, "version": fmt.FORMAT_VERSION, "kind": "vt", "frames": 5}
    meta = meta_change(meta) if meta_change else meta
    np.savez(path, meta=np.array(json.dumps(meta)), **a)


@pytest.mark.parametrize("meta_change, changes, message", [
    (lambda m: [m], {}, r"not a Mirror Touch episode \(its 'meta' is not a JSON object\)"),
    (lambda m: {**m, "frames": "many"}, {}, r"its meta 'frames' is 'many'; it must be a frame count"),
    (None, {"hand_pose": np.full((5, 7), np.nan, np.float32)}, r"array 'hand_pose' holds NaN"),
    # each of these was a KeyError or ValueError traceback, a misleading message, or read silently
    (lambda m: {k: v for k, v in m.items() if k != "frames"}, {}, r"its meta 'frames' is missing; it must be a frame count"),
    (lambda m: {**m, "kind": "VT"}, {}, r"its meta 'kind' is 'VT'; it must be \"vt\""),
    (lambda m: {**m, "episode": "3"}, {}, r"its meta 'episode' is '3'; it must be an episode id"),
    (None, {"forces": np.zeros((5, 1140, 2), np.float32)}, r"array 'forces' has shape \(5, 1140, 2\): axis 2 is 2 but should be 3 \(the format's shape: \(T, N, 3\)\)"),
    (None, {"frames": np.zeros((5, 24, 32, 4), np.uint8)}, r"array 'frames' has shape \(5, 24, 32, 4\): axis 3 is 4 but should be 3"),
    (None, {"hand_pose": np.zeros((5, 7), np.float32)}, r"array 'hand_pose' holds a quaternion of length 0; each pose is a position \(m\) and a unit quaternion"),
    (None, {"object_pose": np.tile(np.array([np.inf, 0, 0, 1, 0, 0, 0], np.float32), (5, 1, 1))}, r"array 'object_pose' holds infinite values"),
    (None, {"object_pose": np.tile(np.array([0, 0, 0, np.nan, 0, 0, 0], np.float32), (5, 1, 1))}, r"array 'object_pose' has poses partly NaN"),
])
def test_a_bad_meta_or_hand_pose_is_named(tmp_path, meta_change, changes, message):
    """Each a DatasetFormatError naming the file (was: an AttributeError traceback,
    'invalid literal for int()' with no file, a NaN hand pose read silently)."""
    path = tmp_path / "ep.npz"
    _raw_episode(path, meta_change, **changes)
    with pytest.raises(fmt.DatasetFormatError, match=f"ep.npz: {message}"):
        fmt.read_episode(path)


@pytest.mark.parametrize("meta, says", [
    (np.array(b'{"format": 1}'), r"its 'meta' is a \|S13 array of shape \(\); the format stores it as a 0-d string array of JSON"),
    (np.array(['{"format": 1}']), r"its 'meta' is a <U13 array of shape \(1,\)"),
    (np.array([{"format": 1}], dtype=object), r"holds an array of Python objects, which is never loaded"),
])
def test_a_meta_of_another_type_is_named_not_called_corrupt(tmp_path, meta, says):
    """The file is whole: 'corrupt or truncated ... delete the file' sent the user the wrong way."""
    path = tmp_path / "ep.npz"
    np.savez(path, meta=meta, **arrays())
    with pytest.raises(fmt.DatasetFormatError, match=says):
        fmt.read_episode(path)


def test_pairs_without_their_header_are_refused(tmp_path):
    """The header line was skipped unread: a file without one lost its first pair."""
    (tmp_path / "human").mkdir()
    (tmp_path / fmt.PAIRS_FILE).write_text("0,1,0,0\n0,2,0,1\n")
    with pytest.raises(fmt.DatasetFormatError, match=r"pairs.csv: its first line is '0,1,0,0', not the header 'sequence,human_frame,episode,robot_frame'"):
        fmt.read_pairs(tmp_path)
    (tmp_path / fmt.PAIRS_FILE).write_text("\ufeffsequence, human_frame, episode, robot_frame\r\n0,1,0,0\r\n0,2,0,1\r\n")
    assert fmt.read_pairs(tmp_path).tolist() == [[0, 1, 0, 0], [0, 2, 0, 1]]


def test_a_listed_file_that_is_gone_says_how_to_rewrite_it(tmp_path):
    """'file not found' alone left the user to guess; the advice follows the manifest."""
    fmt.write_manifest(tmp_path, {"source": "synthetic", "episodes": [_entry(0)]})
    with pytest.raises(fmt.DatasetFormatError, match=r"ep_00000.npz: file not found; run `mtnet data generate` again with the same settings"):
        fmt.read_episode(tmp_path / fmt.episode_file(0))
    entry = {**_entry(0), "source": "imported", "name": "take3"}
    fmt.write_manifest(tmp_path, {"source": "synthetic", "episodes": [entry]})
    with pytest.raises(fmt.DatasetFormatError, match=r"file not found; it is imported recording 'take3': remove its entry \(id 0\)"):
        fmt.read_episode(tmp_path / fmt.episode_file(0))
