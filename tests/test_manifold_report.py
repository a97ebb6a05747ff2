"""The manifold analysis (`mtnet manifold`) on a real small dataset and a model
trained for a few steps: which frames it scores, that its features are the
model's, the untrained model, and the command's files and errors."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from helpers import train_tiny_run

from mtnet.checkpoint import load_checkpoint
from mtnet.data import format as fmt
from mtnet.manifold import isolated_touch_labels
from mtnet.manifold_report import UNTRAINED, isolated_touch_samples, latents, untrained_like
from mtnet.metrics import DEFAULT_THRESHOLD, sensor_contact

SEED = 5


@pytest.fixture(scope="module")
def run(small_dataset, tmp_path_factory):
    return train_tiny_run(small_dataset, tmp_path_factory.mktemp("runs") / "tiny", seed=SEED)


def test_the_samples_are_isolated_touches_capped_per_sensor_and_drawn_by_the_seed(small_dataset, robot_hand):
    k = 5
    everything = isolated_touch_samples(small_dataset, "train", robot_hand, k, per_sensor=10_000)
    capped = isolated_touch_samples(small_dataset, "train", robot_hand, k, per_sensor=3, seed=1)
    for samples in (everything, capped):
        for e, frames, labels in zip(samples.episodes, samples.frames, samples.labels):
            ep = fmt.read_episode(small_dataset / e["file"], frames=False)
            truth = isolated_touch_labels(sensor_contact(ep.forces, robot_hand.taxel_sensor, DEFAULT_THRESHOLD, robot_hand.n_sensors))
            assert e["split"] == "train" and frames.min() >= k - 1  # a full window ends at each
            assert (labels >= 0).all() and (truth[frames] == labels).all()
    # every isolated touch with a full window, and no more than 3 of a sensor once capped
    counts = np.bincount(everything.label, minlength=robot_hand.n_sensors)
    assert counts.sum() == len(everything.label) > 0
    assert (np.bincount(capped.label, minlength=robot_hand.n_sensors) == np.minimum(counts, 3)).all()
    again = isolated_touch_samples(small_dataset, "train", robot_hand, k, per_sensor=3, seed=1)
    assert all((a == b).all() for a, b in zip(capped.frames, again.frames))


def test_the_features_are_the_models_own_for_each_window(small_dataset, robot_hand, run):
    from mtnet.predict import preprocess

    model, _ = load_checkpoint(run)
    samples = isolated_touch_samples(small_dataset, "train", robot_hand, model.config.k, per_sensor=4)
    z_v, z_t = latents(model, small_dataset, robot_hand, samples, progress=False)
    assert z_v.shape == z_t.shape == (len(samples.label), model.config.feature_dim)
    e, t = samples.episodes[-1], int(samples.frames[-1][-1])  # the last sample: the window ending at frame t
    ep = fmt.read_episode(small_dataset / e["file"])
    with torch.no_grad():
        window = preprocess(ep.frames[t - model.config.k + 1 : t + 1], model.config.image_height, model.config.image_width)
        expected_v = model.visual(window[None])[0].numpy()
        expected_t = model.tactile(torch.as_tensor(ep.forces[t : t + 1], dtype=torch.float32))[0].numpy()
    np.testing.assert_allclose(z_v[-1], expected_v, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(z_t[-1], expected_t, rtol=1e-5, atol=1e-6)


def test_the_untrained_model_is_the_runs_starting_point(run, robot_hand):
    from mtnet.models.mtnet import MTNet
    from mtnet.train import seed_everything

    model, info = load_checkpoint(run)
    before = torch.random.get_rng_state()
    fresh = untrained_like(model, info)
    assert torch.equal(torch.random.get_rng_state(), before)  # the caller's random draws are left as they were
    seed_everything(SEED)
    start = MTNet(robot_hand, model.config).state_dict()
    seed_everything(SEED + 1)
    other = MTNet(robot_hand, model.config).state_dict()
    w = "frame_encoder.stem.0.weight"
    assert torch.equal(fresh.state_dict()[w], start[w]) and not torch.equal(fresh.state_dict()[w], other[w])
    assert not torch.equal(fresh.state_dict()[w], model.state_dict()[w])  # training moved it


def mtnet(*args):
    return subprocess.run([sys.executable, "-m", "mtnet", *map(str, args)], capture_output=True, text=True, timeout=600)


def test_mtnet_manifold_writes_its_table_and_figures(small_dataset, run, tmp_path):
    out = tmp_path / "manifold"
    res = mtnet("manifold", "--checkpoint", run, "--checkpoint", run, "--name", "a", "--name", "b", "--data", small_dataset,
                "--split", "train", "--per-sensor", "6", "--out", out, "--quiet")  # fmt: skip
    assert res.returncode == 0, res.stderr
    result = json.loads((out / "manifold.json").read_text())
    assert list(result["models"]) == [UNTRAINED, "a", "b"]
    a, b, u = result["models"]["a"], result["models"]["b"], result["models"][UNTRAINED]
    assert a == b  # the same weights on the same frames
    for row in (a, u):
        assert -1 <= row["silhouette_visual"] <= 1 and -1 <= row["silhouette_tactile"] <= 1 and 0 <= row["cka"] <= 1
        assert row["silhouette_gap"] == pytest.approx(row["silhouette_tactile"] - row["silhouette_visual"])
    assert u["weights"].startswith("initial") and a["weights"] == "trained" and u["model"]["weights_sha256"] == a["model"]["weights_sha256"]
    assert a["cka"] != u["cka"]
    assert result["samples"] == sum(result["samples_per_sensor"].values()) and max(result["samples_per_sensor"].values()) <= 6
    assert "| a |" in (out / "manifold.md").read_text() and "| a |" in res.stdout
    for png in ("manifold_tsne.png", "manifold_similarity.png", "manifold_scores.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_mtnet_manifold_refuses_what_it_cannot_do(small_dataset, run, tmp_path):
    res = mtnet("manifold", "--checkpoint", run, "--name", "a", "--name", "b", "--data", small_dataset, "--out", tmp_path / "x")
    assert res.returncode != 0 and "2 --name for 1 --checkpoint" in res.stderr
    res = mtnet("manifold", "--checkpoint", run, "--name", UNTRAINED, "--data", small_dataset, "--out", tmp_path / "x")
    assert res.returncode != 0 and "must differ" in res.stderr
    # the first train episode's isolated touches (none): too few sensors to cluster, said in one line before any file is written
    res = mtnet("manifold", "--checkpoint", run, "--data", small_dataset, "--split", "train", "--episodes", "1", "--out", tmp_path / "y", "--quiet")
    assert res.returncode != 0 and "clusters need at least 2" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "y" / "manifold.json").exists()
