"""The command line as a user runs it (subprocesses, real files)."""

import os
import subprocess
import sys

import numpy as np

from helpers import write_mp4
from mtnet.data import format as fmt


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mtnet.cli", *args], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def test_import_command_round_trip_and_refusal(tmp_path, robot_hand):
    T = 12
    frames = np.random.default_rng(0).integers(0, 255, (T, 48, 64, 3), dtype=np.uint8)
    video = tmp_path / "rec.mp4"
    write_mp4(video, frames)
    forces = np.zeros((T, robot_hand.n_taxels, 3), np.float32)
    forces[5:8, :40, 0] = 0.3
    tactile = tmp_path / "rec.npy"
    np.save(tactile, forces)
    out = tmp_path / "mine"
    res = run_cli("data", "import", "--out", str(out), "--video", str(video), "--tactile", str(tactile))
    assert res.returncode == 0, res.stderr
    ep = fmt.read_episode(out / "vt/ep_00000.npz", fmt.hand_sizes(robot_hand))
    np.testing.assert_array_equal(ep.forces, forces)
    assert ep.contact[5:8, 0].all() and not ep.contact[:5].any()
    before = (out / "dataset.json").read_bytes()
    np.save(tactile, forces[:, :-1])  # one taxel short
    res = run_cli("data", "import", "--out", str(out), "--video", str(video), "--tactile", str(tactile))
    assert res.returncode == 1 and "rec.npy" in res.stderr and "1139" in res.stderr and "Traceback" not in res.stderr
    assert (out / "dataset.json").read_bytes() == before
    info = run_cli("data", "info", str(out), "--json")
    assert '"episodes": 1' in info.stdout


def test_hand_export_and_info(tmp_path):
    path = tmp_path / "hand.json"
    assert run_cli("hand", "export", str(path)).returncode == 0
    res = run_cli("hand", "info", str(path))
    assert res.returncode == 0 and "1140 taxels, 11 sensors, 4 fingers" in res.stdout


def test_a_reader_that_leaves_early_is_no_error():
    """`mtnet hand info | head -1` printed "Error: Broken pipe" and exited 1."""
    p = subprocess.Popen([sys.executable, "-m", "mtnet.cli", "hand", "info"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**os.environ, "PYTHONPATH": os.getcwd()})
    p.stdout.close()  # before the command writes a line (it starts in about a second)
    err = p.stderr.read().decode()
    assert p.wait() == 141 and err == ""  # 128 + SIGPIPE, as a shell's own tools end


def test_ctrl_c_says_what_each_command_leaves(capsys):
    """One line served every command: "the same command again resumes where it can", where
    train resumes only with --resume and eval has nothing to resume."""
    import pytest

    from mtnet.cli import friendly_errors

    def train_cmd():
        raise KeyboardInterrupt

    def eval_cmd():
        raise KeyboardInterrupt

    for func, said in ((train_cmd, "with --resume goes on from it"), (eval_cmd, "no output was left half-written")):
        with pytest.raises(SystemExit) as stop:
            friendly_errors(func)()
        assert stop.value.code == 130 and said in capsys.readouterr().err


def test_eval_refuses_one_file_for_both_the_json_and_the_table(tmp_path):
    """The Markdown table overwrote the JSON without a word."""
    res = run_cli("eval", "--data", str(tmp_path), "--json", str(tmp_path / "x"), "--markdown", str(tmp_path / "." / "x"))
    assert res.returncode == 2 and "--json and --markdown both name" in res.stderr


def test_train_config_file_changes_only_the_loss_weights_it_names(tmp_path):
    import json

    import pytest

    from mtnet.cli import _train_config
    from mtnet.train import preset

    base = preset("demo").loss.weights
    config = tmp_path / "c.json"
    config.write_text(json.dumps({"lr": 2e-3, "loss": {"weights": {"touch_map": 3.0}, "prior_decode": 0.25}, "model": {"latent_dim": 16}}))
    cfg = _train_config("demo", config)
    assert cfg.lr == 2e-3 and cfg.loss.prior_decode == 0.25 and cfg.model.latent_dim == 16
    assert cfg.loss.weights == {**base, "touch_map": 3.0}
    assert set(cfg.loss.active()) == set(preset("demo").loss.active())

    config.write_text(json.dumps({"loss": {"weights": [1, 2]}}))
    with pytest.raises(ValueError, match="loss.weights"):
        _train_config("demo", config)
    config.write_text(json.dumps({"loss": {"weights": {"touch_mapp": 1.0}}}))
    with pytest.raises(ValueError, match="touch_mapp"):
        _train_config("demo", config)
    # the demo preset's blocks are counted per stage: a config with other stages must count its own
    config.write_text(json.dumps({"model": {"channels": [4, 8]}}))
    with pytest.raises(ValueError, match="set model.blocks_per_stage too"):
        _train_config("demo", config)
    config.write_text(json.dumps({"model": {"channels": [4, 8], "blocks_per_stage": 1}}))
    assert _train_config("demo", config).model.blocks_per_stage == 1


def test_training_on_a_dataset_without_a_train_split_says_so(small_dataset, tmp_path):
    import json
    import shutil

    data = tmp_path / "no_train"
    shutil.copytree(small_dataset, data)
    manifest = json.loads((data / "dataset.json").read_text())
    for e in manifest["episodes"] + manifest["hand_sequences"]:  # a sequence is in its episode's split
        e["split"] = "test"
    (data / "dataset.json").write_text(json.dumps(manifest))
    (tmp_path / "c.json").write_text(json.dumps({"steps": 1, "val_every": 0}))
    res = run_cli("train", "--data", str(data), "--out", str(tmp_path / "run"), "--config", str(tmp_path / "c.json"), "--quiet")
    assert res.returncode == 1
    assert "its train split has no windows" in res.stderr and "Traceback" not in res.stderr


def test_predict_checks_the_checkpoint_against_a_given_hand(tmp_path):
    import json
    from pathlib import Path

    clip = Path(__file__).resolve().parents[1] / "webui" / "samples" / "robot-touch-a.mp4"
    assert run_cli("hand", "export", str(tmp_path / "hand.json")).returncode == 0
    res = run_cli("predict", str(clip), "--hand", str(tmp_path / "hand.json"), "--out", str(tmp_path / "ok.json"))
    assert res.returncode == 0, res.stderr  # the shipped model's own hand
    d = json.loads((tmp_path / "hand.json").read_text())
    d["taxels"]["pos"] = [[x, y, z + 0.002] for x, y, z in d["taxels"]["pos"]]  # the same hand's taxels moved 2 mm
    (tmp_path / "moved.json").write_text(json.dumps(d))
    res = run_cli("predict", str(clip), "--hand", str(tmp_path / "moved.json"), "--out", str(tmp_path / "no.json"))
    assert res.returncode == 1 and "another hand of the same name" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "no.json").exists()
