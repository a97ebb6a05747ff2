"""WindowDataset: windows of K frames with the tactile target at the last frame."""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, WeightedRandomSampler

from mtnet.data import format as fmt
from mtnet.data.format import DatasetFormatError
from mtnet.data.windows import WindowDataset, collate

K = 5


def _generate(root):
    """Generate the tiny dataset; retry for a few minutes when generation fails
    (the renderer may be mid-edit), then let the error through."""
    from mtnet.data.generate import GenerateConfig, generate

    deadline = time.monotonic() + 240
    while True:
        try:
            return generate(root, GenerateConfig(episodes=4, hand_sequences=1, seed=0), workers=1, progress=False, force=True)
        except (ImportError, AttributeError, NotImplementedError, RuntimeError) as exc:
            if time.monotonic() > deadline:
                raise
            print(f"dataset generation failed ({type(exc).__name__}: {exc}); retrying in 30 s")
            time.sleep(30)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("windows") / "ds"
    manifest = _generate(root)
    return root, manifest


@pytest.fixture(scope="module")
def files(dataset):
    root, manifest = dataset
    eps = {e["id"]: fmt.read_episode(root / e["file"]) for e in manifest["episodes"]}
    seqs = {s["id"]: fmt.read_episode(root / s["file"]) for s in manifest["hand_sequences"]}
    return eps, seqs


@pytest.fixture(scope="module")
def train(dataset):
    return WindowDataset(dataset[0], split="train", k=K)


def _split_ids(manifest, split):
    return [e["id"] for e in manifest["episodes"] if e["split"] == split]


# ------------------------------------------------------------------ robot domain
def test_shapes_and_dtypes(dataset, train):
    root, manifest = dataset
    hand = fmt.load_hand(root)
    h, w = manifest["image"]["height"], manifest["image"]["width"]
    item = train[0]
    assert item["frames"].shape == (K, 3, h, w) and item["frames"].dtype == torch.uint8
    assert item["forces"].shape == (hand.n_taxels, 3) and item["forces"].dtype == torch.float32
    assert item["contact"].shape == (hand.n_sensors,) and item["contact"].dtype == torch.float32
    assert isinstance(item["episode"], int) and isinstance(item["frame"], int)
    assert item["sequence"] == -1 and item["robot_frame"] == item["frame"]


def test_length_and_first_window(dataset, train):
    _, manifest = dataset
    eps = [e for e in manifest["episodes"] if e["split"] == "train"]
    assert len(train) == sum(e["frames"] - K + 1 for e in eps)
    assert train.episodes == [e["id"] for e in eps]
    assert train[0]["episode"] == eps[0]["id"] and train[0]["frame"] == K - 1  # no padding
    idx = train.index
    assert idx.shape == (len(train), 2)
    for e in eps:
        frames = idx[idx[:, 0] == e["id"], 1]
        assert frames.tolist() == list(range(K - 1, e["frames"]))


def test_items_match_files(train, files):
    eps, _ = files
    rng = np.random.default_rng(0)
    for i in [0, len(train) - 1, *rng.integers(0, len(train), 20).tolist()]:
        item = train[i]
        ep, t = eps[item["episode"]], item["frame"]
        np.testing.assert_array_equal(item["forces"].numpy(), ep.forces[t])
        np.testing.assert_array_equal(item["contact"].numpy(), ep.contact[t].astype(np.float32))
        want = ep.frames[t - K + 1 : t + 1].transpose(0, 3, 1, 2)
        np.testing.assert_array_equal(item["frames"].numpy(), want)


def test_negative_index_and_bounds(train):
    assert train[-1]["frame"] == train[len(train) - 1]["frame"]
    assert train[np.int64(2)]["frame"] == train[torch.tensor(2)]["frame"] == train[2]["frame"]
    for bad in (1.7, "3"):  # int() took them: item 1 and item 3
        with pytest.raises(TypeError, match="index is a whole number"):
            train[bad]
    with pytest.raises(IndexError):
        train[len(train)]


def test_items_are_copies(train):
    a = train[0]
    a["frames"].zero_()
    a["forces"].fill_(1e9)
    b = train[0]
    assert b["frames"].any() and float(b["forces"].max()) < 1e9


def test_split_filtering(dataset):
    root, manifest = dataset
    seen = {}
    for split in fmt.SPLITS:
        ds = WindowDataset(root, split=split, k=K)
        assert ds.episodes == _split_ids(manifest, split)
        assert set(ds.index[:, 0].tolist()) <= set(_split_ids(manifest, split))
        seen[split] = len(ds)
    both = WindowDataset(root, split=["train", "test"], k=K)
    assert len(both) == seen["train"] + seen["test"]
    assert len(WindowDataset(root, split=None, k=K)) == sum(seen.values())
    with pytest.raises(ValueError):
        WindowDataset(root, split="training")


def test_k_one_and_long_k(dataset, files):
    root, manifest = dataset
    eps, _ = files
    one = WindowDataset(root, split="train", k=1)
    assert len(one) == sum(e["frames"] for e in manifest["episodes"] if e["split"] == "train")
    item = one[3]
    np.testing.assert_array_equal(item["frames"][0].numpy(), eps[item["episode"]].frames[item["frame"]].transpose(2, 0, 1))
    longest = max(e["frames"] for e in manifest["episodes"])
    assert len(WindowDataset(root, split=None, k=longest + 1)) == 0
    with pytest.raises(ValueError):
        WindowDataset(root, k=0)


def test_uncached_matches_cached(dataset, train):
    lazy = WindowDataset(dataset[0], split="train", k=K, cache=False)
    assert len(lazy) == len(train) and lazy.nbytes == 0
    for i in [0, 7, len(train) - 1]:
        a, b = train[i], lazy[i]
        for key in a:
            if torch.is_tensor(a[key]):
                assert torch.equal(a[key], b[key]), key
            else:
                assert a[key] == b[key], key


def test_contact_weights(train, files):
    eps, _ = files
    has = train.has_contact
    want = np.array([eps[e].contact[t].any() for e, t in train.index])
    np.testing.assert_array_equal(has, want)
    assert train.contact_fraction == pytest.approx(want.mean())
    w = train.sample_weights(0.5)
    assert w.shape == (len(train),) and w.dtype == torch.float64
    assert float(w.sum()) == pytest.approx(1.0)
    if 0 < has.sum() < len(has):
        assert float(w[torch.from_numpy(has)].sum()) == pytest.approx(0.5)
    idx = list(WeightedRandomSampler(w, 200, generator=torch.Generator().manual_seed(0)))
    assert all(0 <= i < len(train) for i in idx)
    with pytest.raises(ValueError):
        train.sample_weights(1.5)


# ------------------------------------------------------------------ human domain
def test_human_windows_target_paired_robot_frame(dataset, files):
    root, manifest = dataset
    eps, seqs = files
    ds = WindowDataset(root, split=None, k=K, domain="human")
    expected = 0
    for s in manifest["hand_sequences"]:
        pairs = seqs[s["id"]].pairs
        expected += len({int(h) for h, _ in pairs if h >= K - 1})
    assert len(ds) == expected > 0
    for i in range(0, len(ds), max(1, len(ds) // 15)):
        item = ds[i]
        seq = seqs[item["sequence"]]
        assert item["episode"] == seq.meta["episode"]
        h = item["frame"]
        pair = dict((int(a), int(b)) for a, b in reversed(seq.pairs.tolist()))  # first pair of a frame wins
        assert h in pair and h >= K - 1
        j = pair[h]
        assert item["robot_frame"] == j
        ep = eps[item["episode"]]
        np.testing.assert_array_equal(item["forces"].numpy(), ep.forces[j])
        np.testing.assert_array_equal(item["contact"].numpy(), ep.contact[j].astype(np.float32))
        np.testing.assert_array_equal(item["frames"].numpy(), seq.frames[h - K + 1 : h + 1].transpose(0, 3, 1, 2))


def test_human_split_follows_episode(dataset):
    root, manifest = dataset
    for split in fmt.SPLITS:
        ds = WindowDataset(root, split=split, k=K, domain="human")
        want = [s["id"] for s in manifest["hand_sequences"] if s["split"] == split]
        assert ds.sequences == want
        assert all(manifest["episodes"][e]["split"] == split for e in ds.episodes)


def test_human_uncached_matches(dataset):
    root = dataset[0]
    a = WindowDataset(root, split=None, k=K, domain="human")
    b = WindowDataset(root, split=None, k=K, domain="human", cache=False)
    assert len(a) == len(b)
    for i in [0, len(a) // 2, len(a) - 1]:
        for key in ("frames", "forces", "contact"):
            assert torch.equal(a[i][key], b[i][key])


# ------------------------------------------------------------------ loading
@pytest.mark.parametrize("workers", [0, 2])
def test_dataloader(train, workers):
    loader = DataLoader(train, batch_size=8, shuffle=True, num_workers=workers, collate_fn=collate, generator=torch.Generator().manual_seed(0))
    seen = []
    for batch in loader:
        assert batch["frames"].dtype == torch.uint8 and batch["frames"].shape[1:] == train[0]["frames"].shape
        assert batch["forces"].shape[1:] == train[0]["forces"].shape
        assert batch["episode"].dtype == torch.int64
        seen += list(zip(batch["episode"].tolist(), batch["frame"].tolist()))
    assert sorted(seen) == sorted(map(tuple, train.index.tolist()))


def test_dataloader_spawn(train):
    ref = collate([train[i] for i in range(16)])
    loader = DataLoader(train, batch_size=16, num_workers=2, multiprocessing_context="spawn")
    batch = next(iter(loader))
    assert torch.equal(batch["frames"], ref["frames"]) and torch.equal(batch["forces"], ref["forces"])
    # shipping the dataset to spawned workers moves its tensors into shared memory:
    # the parent's items must stay right afterwards
    again = collate([train[i] for i in range(16)])
    assert torch.equal(again["frames"], ref["frames"]) and torch.equal(again["forces"], ref["forces"])


# ------------------------------------------------------------------ validation
def _copy(dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(dataset[0], root)
    return root


def test_missing_dataset(tmp_path):
    with pytest.raises(DatasetFormatError, match="dataset.json"):
        WindowDataset(tmp_path)


def test_corrupt_episode_file(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    ep = dataset[1]["episodes"][0]
    path = root / ep["file"]
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(DatasetFormatError, match=ep["file"].split("/")[-1]):
        WindowDataset(root, split=ep["split"])


def test_missing_episode_file(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    ep = dataset[1]["episodes"][0]
    (root / ep["file"]).unlink()
    with pytest.raises(DatasetFormatError, match="not found"):
        WindowDataset(root, split=ep["split"])


@pytest.mark.parametrize("cache", [True, False])
def test_an_interrupted_generation_says_so(dataset, tmp_path, cache):
    """As a killed `mtnet data generate` leaves it: the manifest unfinished, an
    entry not yet counted and its file not written. The error says to finish it."""
    root = _copy(dataset, tmp_path)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    manifest["complete"] = False
    entry = manifest["episodes"][0]
    for key in ("frames", "stats"):
        entry.pop(key)
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    (root / entry["file"]).unlink()
    with pytest.raises(DatasetFormatError, match=r"not found \(the manifest says generation has not finished: run it again"):
        WindowDataset(root, split=entry["split"], cache=cache)


def test_wrong_taxel_count(dataset, tmp_path, files):
    root = _copy(dataset, tmp_path)
    ep = dataset[1]["episodes"][0]
    src = files[0][ep["id"]]
    arrays = dict(src.arrays)
    arrays["forces"] = arrays["forces"][:, :-1]
    meta = {k: v for k, v in src.meta.items() if k not in ("format", "version", "kind")}
    fmt.write_episode(root / ep["file"], meta, arrays, kind="vt")
    with pytest.raises(DatasetFormatError, match="taxels"):
        WindowDataset(root, split=ep["split"])


def test_manifest_frame_count_mismatch(dataset, tmp_path):
    root = _copy(dataset, tmp_path)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    manifest["episodes"][0]["frames"] += 1
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetFormatError, match="frames"):
        WindowDataset(root, split=manifest["episodes"][0]["split"])


def test_bad_domain(dataset):
    with pytest.raises(ValueError):
        WindowDataset(dataset[0], domain="alien")
