"""Checkpoints: safetensors weights + checkpoint.json; every broken one is a CheckpointError."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
import torch

from mtnet.checkpoint import INFO, WEIGHTS, CheckpointError, load_checkpoint, read_info, save_checkpoint
from mtnet.hand.description import HandDescription
from mtnet.models.mtnet import MTNet

torch.set_num_threads(1)  # the CPU is shared: keep the tests light

from helpers import H, W, tiny_config, two_sensor_hand  # noqa: E402


def _frames(b, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, k, 3, H, W), dtype=torch.uint8, generator=g)


def _trained_model(hand, seed=0):
    """A tiny model whose weights, BatchNorm statistics and EMA copy all
    differ from a freshly built one (so a round trip has something to keep)."""
    torch.manual_seed(seed)
    model = MTNet(hand, tiny_config())
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.1)
    model.train()
    g = torch.Generator().manual_seed(seed)
    forces = torch.randn(4, hand.n_taxels, 3, generator=g) * 0.2
    for i in range(2):
        out = model(_frames(4, seed=i), forces)
        loss = out.forces_visual.pow(2).mean() + out.forces_tactile.pow(2).mean() + out.contact_visual.pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        model.update_momentum()
    return model.eval()


@pytest.fixture(scope="module")
def saved(robot_hand, tmp_path_factory):
    model = _trained_model(robot_hand)
    run = tmp_path_factory.mktemp("ckpt") / "run"
    save_checkpoint(run, model, robot_hand, {"note": "test", "steps": 2}, extra={"step": 2})
    return model, run


@pytest.fixture
def copy_of(saved, tmp_path):
    """A fresh copy of the saved run directory to damage."""
    import shutil

    _, run = saved
    dst = tmp_path / "run"
    shutil.copytree(run, dst)
    return dst


# ----------------------------------------------------------------------------- round trip
def test_round_trip_gives_identical_predictions(saved, robot_hand):
    model, run = saved
    assert (run / WEIGHTS).is_file() and (run / INFO).is_file()
    loaded, info = load_checkpoint(run, hand=robot_hand)
    assert not loaded.training
    frames = _frames(3, seed=7)
    f0, p0 = model.predict(frames)
    f1, p1 = loaded.predict(frames)
    assert torch.equal(f0, f1) and torch.equal(p0, p1)
    # every tensor, buffers (BatchNorm statistics, EMA pathway) included
    a, b = model.state_dict(), loaded.state_dict()
    assert set(a) == set(b)
    for key in a:
        assert torch.equal(a[key], b[key]), key
    assert loaded.config == model.config
    assert info["step"] == 2 and info["train_config"] == {"note": "test", "steps": 2}
    assert info["hand_identity"] == robot_hand.identity()
    assert HandDescription.from_dict(info["hand"]).identity() == robot_hand.identity()


def test_load_from_the_weights_file_path_and_without_a_hand(saved):
    model, run = saved
    loaded, _ = load_checkpoint(run / WEIGHTS)
    assert torch.equal(loaded.predict(_frames(2))[0], model.predict(_frames(2))[0])


def test_weights_file_is_safetensors_not_a_pickle(saved):
    _, run = saved
    raw = (run / WEIGHTS).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    assert header["__metadata__"]["format"] == "mtnet-checkpoint"
    assert "frame_encoder.stem.0.weight" in header
    assert not raw.startswith(b"PK") and b"pickle" not in raw[: 8 + n]


def test_saving_again_keeps_earlier_metrics(saved, copy_of, robot_hand):
    model, _ = saved
    info = json.loads((copy_of / INFO).read_text())
    info["metrics"] = {"mae": 0.1}
    (copy_of / INFO).write_text(json.dumps(info))
    save_checkpoint(copy_of, model, robot_hand, {"note": "again"})
    again = read_info(copy_of)
    assert again["metrics"] == {"mae": 0.1} and again["train_config"] == {"note": "again"}


def test_round_trip_for_a_small_custom_hand(robot_hand, tmp_path):
    hand = two_sensor_hand(robot_hand)
    model = _trained_model(hand, seed=1)
    save_checkpoint(tmp_path / "small", model, hand, {})
    loaded, _ = load_checkpoint(tmp_path / "small", hand=hand)
    assert loaded.n_taxels == hand.n_taxels == 25 and loaded.n_sensors == 2
    assert torch.equal(loaded.predict(_frames(2))[0], model.predict(_frames(2))[0])


# ----------------------------------------------------------------------------- refusals
def test_loading_for_another_hand_names_both_hands(saved, robot_hand):
    _, run = saved
    other = two_sensor_hand(robot_hand)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(run, hand=other)
    msg = str(err.value)
    assert robot_hand.name in msg and other.name in msg
    assert robot_hand.identity() in msg and other.identity() in msg
    assert str(robot_hand.n_taxels) in msg and str(other.n_taxels) in msg


def test_truncated_weights(copy_of):
    raw = (copy_of / WEIGHTS).read_bytes()
    for cut in (len(raw) // 2, len(raw) - 7, 5):
        (copy_of / WEIGHTS).write_bytes(raw[:cut])
        with pytest.raises(CheckpointError, match="not a readable safetensors file") as err:
            load_checkpoint(copy_of)
        assert WEIGHTS in str(err.value)


def test_torch_pickle_under_the_weights_name(copy_of, saved):
    model, _ = saved
    torch.save(model.state_dict(), copy_of / WEIGHTS)
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(copy_of)


def test_random_bytes_under_the_weights_name(copy_of):
    (copy_of / WEIGHTS).write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(copy_of)


def test_empty_weights_file(copy_of):
    (copy_of / WEIGHTS).write_bytes(b"")
    with pytest.raises(CheckpointError, match=WEIGHTS):
        load_checkpoint(copy_of)


def test_missing_weights(copy_of):
    (copy_of / WEIGHTS).unlink()
    with pytest.raises(CheckpointError, match="not found") as err:
        load_checkpoint(copy_of)
    assert WEIGHTS in str(err.value)


def test_missing_checkpoint_json(copy_of):
    (copy_of / INFO).unlink()
    with pytest.raises(CheckpointError, match="not found") as err:
        load_checkpoint(copy_of)
    assert INFO in str(err.value)


def test_checkpoint_json_not_json(copy_of):
    (copy_of / INFO).write_text("{ this is not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(copy_of)


def test_checkpoint_json_that_is_binary_names_the_file(copy_of):
    (copy_of / INFO).write_bytes(bytes(range(200, 256)) * 4)
    with pytest.raises(CheckpointError, match=f"{INFO}: not valid JSON \\(not UTF-8 text"):
        load_checkpoint(copy_of)


def test_another_file_of_the_run_directory_is_refused_not_swapped_for_its_weights(copy_of):
    # given a file, the loader used to load the model.safetensors beside it, whatever was named
    other = copy_of / "other.safetensors"
    other.write_bytes((copy_of / WEIGHTS).read_bytes())
    with pytest.raises(CheckpointError, match="other.safetensors: a checkpoint is a run directory .* give the directory"):
        load_checkpoint(other)
    load_checkpoint(copy_of / INFO)  # the run's own two files stand for it


def test_checkpoint_json_of_another_format(copy_of):
    info = json.loads((copy_of / INFO).read_text())
    info["format"] = "some-other-tool"
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="not a Mirror Touch checkpoint"):
        load_checkpoint(copy_of)
    # a hand description is not a checkpoint either
    (copy_of / INFO).write_text(json.dumps(info["hand"]))
    with pytest.raises(CheckpointError, match="not a Mirror Touch checkpoint"):
        load_checkpoint(copy_of)


@pytest.mark.parametrize("version", [2, 0, "1", None])
def test_checkpoint_json_of_another_version(copy_of, version):
    info = json.loads((copy_of / INFO).read_text())
    info["version"] = version
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="version") as err:
        load_checkpoint(copy_of)
    assert repr(version) in str(err.value)


def test_weights_that_do_not_fit_the_config(copy_of):
    info = json.loads((copy_of / INFO).read_text())
    info["model_config"]["feature_dim"] = 32
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(copy_of)


def test_weights_of_another_model_under_the_name(copy_of, robot_hand):
    from safetensors.torch import save_file

    torch.manual_seed(3)
    other = MTNet(robot_hand, tiny_config(channels=(4, 8, 16)))
    save_file({k: v.contiguous() for k, v in other.state_dict().items()}, str(copy_of / WEIGHTS))
    with pytest.raises(CheckpointError, match="do not fit") as err:
        load_checkpoint(copy_of)
    assert "frame_encoder" in str(err.value)


def test_weights_with_a_missing_tensor(copy_of):
    from safetensors.torch import load_file, save_file

    state = load_file(str(copy_of / WEIGHTS))
    del state["decoder.coefficients.0.weight"]
    save_file(state, str(copy_of / WEIGHTS))
    with pytest.raises(CheckpointError, match="do not fit") as err:
        load_checkpoint(copy_of)
    assert "decoder.coefficients.0.weight" in str(err.value)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine without CUDA")
@pytest.mark.parametrize("where", ["cuda", "cuda:0"])
def test_cuda_asked_for_without_one_says_so_not_that_the_file_is_damaged(saved, where):
    # torch's own error here (pinned memory) was reported as "not a readable safetensors file"
    _, run = saved
    with pytest.raises(ValueError, match=rf"map_location '{where}': CUDA is not available \(torch .*\); load with map_location='cpu'") as err:
        load_checkpoint(run, map_location=where)
    assert not isinstance(err.value, CheckpointError) and "safetensors" not in str(err.value)


@pytest.mark.parametrize("where", ["tpu", "mps", "gpu"])
def test_a_device_that_is_not_cpu_or_cuda_is_named(saved, where):
    _, run = saved
    with pytest.raises(ValueError, match=rf"map_location '{where}': give cpu, cuda or cuda:N"):
        load_checkpoint(run, map_location=where)


def test_missing_run_directory_is_named(tmp_path):
    missing = tmp_path / "no_such_run"
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(missing)
    assert "no_such_run" in str(err.value)


def test_unknown_model_config_key_is_a_checkpoint_error(copy_of):
    info = json.loads((copy_of / INFO).read_text())
    info["model_config"]["attention_heads"] = 4  # written by some other mtnet
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError):
        load_checkpoint(copy_of)


def test_checkpoint_json_without_hand_is_a_checkpoint_error(copy_of):
    info = json.loads((copy_of / INFO).read_text())
    del info["hand"]
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError):
        load_checkpoint(copy_of)


@pytest.mark.parametrize("key, value, says", [
    ("channels", "abc", "model.channels must be a non-empty list of integers"),
    ("channels", [], "model.channels must be a non-empty list"),
    ("latent_dim", None, "model.latent_dim must be an integer"),
    ("k", 5.0, "model.k must be an integer"),
    ("image_height", 0, "model.image_height must be an integer >= 8"),
    ("force_scale", -0.5, "model.force_scale must be a number > 0"),  # would flip every force's sign
])
def test_a_damaged_model_config_is_named_not_a_traceback_or_a_wrong_prediction(copy_of, key, value, says):
    info = json.loads((copy_of / INFO).read_text())
    info["model_config"][key] = value
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="malformed model settings") as err:
        load_checkpoint(copy_of)
    assert says in str(err.value)


def test_a_nan_force_scale_is_refused(copy_of):
    text = (copy_of / INFO).read_text()
    info = json.loads(text)
    info["model_config"]["force_scale"] = float("nan")
    (copy_of / INFO).write_text(json.dumps(info))  # Python writes NaN, as a hand-edit might
    with pytest.raises(CheckpointError, match="force_scale"):
        load_checkpoint(copy_of)


def test_weights_holding_nan_are_refused(copy_of):
    """A diverged run saves NaN weights; predicting from them gives NaN
    forces, which a threshold reads as "no contact"."""
    from safetensors.torch import load_file, save_file

    state = load_file(str(copy_of / WEIGHTS))
    name = sorted(k for k, v in state.items() if v.is_floating_point())[3]
    state[name][..., 0] = float("nan")
    save_file(state, str(copy_of / WEIGHTS), metadata={"format": "mtnet-checkpoint", "hand_identity": json.loads((copy_of / INFO).read_text())["hand_identity"]})
    with pytest.raises(CheckpointError, match="NaN or infinite") as err:
        load_checkpoint(copy_of)
    assert name in str(err.value)


def test_an_edited_hand_description_is_refused(copy_of, robot_hand):
    """The hand is checked by its stored identity, so the description beside
    it must be the one that identity is of (here every taxel moved 1 cm)."""
    info = json.loads((copy_of / INFO).read_text())
    info["hand"]["taxels"]["pos"] = [[x + 0.01, y, z] for x, y, z in info["hand"]["taxels"]["pos"]]
    (copy_of / INFO).write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="the file was edited"):
        load_checkpoint(copy_of, hand=robot_hand)
    with pytest.raises(CheckpointError, match="the file was edited"):
        load_checkpoint(copy_of)


def test_weights_of_a_run_for_another_hand_are_refused(copy_of, robot_hand, tmp_path):
    other = two_sensor_hand(robot_hand)
    torch.manual_seed(1)
    save_checkpoint(tmp_path / "other", MTNet(other, tiny_config()), other, {})
    (copy_of / WEIGHTS).write_bytes((tmp_path / "other" / WEIGHTS).read_bytes())
    with pytest.raises(CheckpointError, match="come from different runs"):
        load_checkpoint(copy_of)


def test_another_hand_of_the_same_name_says_so(saved, robot_hand):
    _, run = saved
    d = robot_hand.to_dict()
    d["taxels"]["pos"] = [[x, y, z + 0.001] for x, y, z in d["taxels"]["pos"]]
    moved = HandDescription.from_dict(d)
    assert moved.name == robot_hand.name and moved.identity() != robot_hand.identity()
    with pytest.raises(CheckpointError, match=r"another hand of the same name: its taxels differ\)"):
        load_checkpoint(run, hand=moved)


def test_a_note_in_the_hands_meta_is_named_as_what_differs(saved, robot_hand):
    """A free-form note in ``meta`` makes another hand (the identity covers meta): the
    refusal said its taxels, sensors or geometry differed, when none did."""
    _, run = saved
    d = robot_hand.to_dict()
    d["meta"]["note"] = "my robot"
    noted = HandDescription.from_dict(d)
    assert noted.differences(robot_hand) == ["meta.note"]
    with pytest.raises(CheckpointError, match=r"another hand of the same name: its meta\.note differ\)"):
        load_checkpoint(run, hand=noted)
