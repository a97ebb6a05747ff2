"""What `mtnet eval` writes: the metrics before the figures, figures chosen on
the scored frames, no scene breakdown for recordings, the normalisers."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

import mtnet.evaluate as ev
from helpers import train_tiny_run
from mtnet.cli import main
from mtnet.data import format as fmt
from mtnet.metrics import episode_scene

K = 5  # the demo preset's window, which TINY_RUN keeps


@pytest.fixture(scope="module")
def run(small_dataset, tmp_path_factory):
    return train_tiny_run(small_dataset, tmp_path_factory.mktemp("runs") / "tiny")


@pytest.fixture(scope="module")
def recordings(small_dataset, tmp_path_factory):
    """Two imported recordings made of a synthetic episode's frames: one whose
    only touch is in frames 0-2 (before the first full window), one of 3 frames."""
    import cv2

    from mtnet.data.importer import import_recording

    tmp = tmp_path_factory.mktemp("imp")
    hand = fmt.load_hand(small_dataset)
    entry = next(e for e in fmt.read_manifest(small_dataset)["episodes"] if e["split"] == "test")
    ep = fmt.read_episode(small_dataset / entry["file"], fmt.hand_sizes(hand))
    peak = int(np.argmax(np.linalg.norm(ep.forces, axis=-1).max(1)))
    root = tmp / "imp"
    for name, n, touched in (("early", 24, 3), ("short", 3, 0)):
        frames = tmp / name
        frames.mkdir()
        for i in range(n):
            cv2.imwrite(str(frames / f"{i:03d}.png"), cv2.cvtColor(ep.frames[i], cv2.COLOR_RGB2BGR))
        forces = np.zeros((n, hand.n_taxels, 3), np.float32)
        forces[:touched] = ep.forces[peak]
        np.save(tmp / f"{name}.npy", forces)
        import_recording(root, frames_dir=frames, tactile=tmp / f"{name}.npy", split="test", name=name)
    return root


def test_a_recording_touched_only_before_the_first_window_is_scored_and_not_drawn(run, recordings, tmp_path):
    out = tmp_path / "imp.json"
    result = ev.evaluate(run, recordings, figures=tmp_path / "figs", progress=False, json_path=out)  # no IndexError
    assert result["figures"] == [] and json.loads(out.read_text())["figures"] == []
    # the 3-frame recording is shorter than one window: counted as skipped, not as scored
    ids = {e["name"]: e["id"] for e in fmt.read_manifest(recordings)["episodes"]}
    assert result["episodes"] == result["overall"]["episodes"] == 1 and result["skipped_short_episodes"] == [ids["short"]]
    assert "1 episodes scored (1 shorter than the 5 frames of one window skipped)" in ev.markdown_table(result)
    # nor whether its objects were seen in training: it is in neither group, but a row of its own, and the
    # table has no rows of n/a for the groups it is not in
    assert result["seen_objects"]["episodes"] == result["unseen_objects"]["episodes"] == 0
    assert result["imported_recordings"]["episodes"] == 1 and result["imported_recordings"]["t_iou"] == result["t_iou"]
    table = ev.markdown_table(result)
    assert "| imported recordings (objects unknown) | 1 |" in table and "| seen objects |" not in table
    assert "Touch evidence" not in table and result["warnings"] == []  # 160 x 120 recordings: nothing stretched
    # nothing is known of a recording's scene: no "what the scene held" split of its false alarms
    assert "fa_other" not in result["contact_errors"] and not any(k.startswith("without_fa_") for k in result["error_budget"])
    res = CliRunner().invoke(main, ["eval", "--checkpoint", str(run), "--data", str(recordings), "--figures", str(tmp_path / "f2"), "--quiet"])
    assert res.exit_code == 0, res.output
    assert "warning: 1 episode(s) shorter than the 5 frames of one window were skipped" in res.stderr
    assert "no figure drawn: no episode of split 'test' has a touch in its scored frames" in res.stderr
    res = CliRunner().invoke(main, ["eval", "--checkpoint", str(run), "--data", str(recordings), "--figures", str(tmp_path / "f3"),
                                    "--figure-episode", str(ids["short"]), "--quiet"])  # named, but shorter than a window
    assert res.exit_code == 0 and "no figure drawn: the episodes named are shorter than the 5 frames of one window" in res.stderr
    res = CliRunner().invoke(main, ["diagnose", "--checkpoint", str(run), "--data", str(recordings), "--split", "test", "--quiet"])
    assert res.exit_code == 0 and "warning: 1 episode(s) shorter than the 5 frames" in res.stderr and "(1 episodes scored, 1 shorter" in res.stdout
    # a recording records no object poses: "near" is unknown, not "0 near sensor-frames"
    assert "touched against near not measured: no episode records its objects' poses" in res.stdout
    # the splits it has are named when one asked for is empty
    res = CliRunner().invoke(main, ["eval", "--checkpoint", str(run), "--data", str(recordings), "--split", "val", "--quiet"])
    assert res.exit_code == 1 and "no episodes in split 'val' (episodes by split: train 0, val 0, test 2); --split test takes the 2" in res.output


def test_a_figure_of_an_imported_recording_is_not_called_a_seen_object():
    """Its title said "seen object", where the metrics count an imported recording in neither set."""
    entry = {"id": 0, "object": "unknown", "source": "imported", "unseen_object": False}
    assert "(unknown, imported recording)" in ev.figure_title(entry, 0.05)
    assert "(box, seen object)" in ev.figure_title({"id": 1, "object": "box", "unseen_object": False}, 0.05)
    assert "(torus, unseen object)" in ev.figure_title({"id": 2, "object": "torus", "unseen_object": True}, 0.05)


def test_episode_scene_is_none_for_an_imported_recording():
    imported = {"events": [], "objects": [], "frames": 10, "source": "imported"}
    assert episode_scene(imported, np.zeros((10, 0, 7))) is None
    assert episode_scene({**imported, "source": None}, None) is None  # no events and no objects: nothing known either
    synthetic = {"events": [], "objects": [{"name": "capsule"}], "frames": 10, "source": "synthetic"}
    assert not episode_scene(synthetic, None)["near_miss"].any()  # a synthetic episode without events: known to hold none


def test_outputs_are_written_before_the_figures_and_survive_their_failure(run, small_dataset, tmp_path, monkeypatch):
    def broken(*a, **k):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(ev, "prediction_figures", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        ev.evaluate(run, small_dataset, split="train", figures=tmp_path / "f", progress=False, json_path=tmp_path / "e.json",
                    markdown_path=tmp_path / "e.md")
    assert {"t_iou", "w_f1", "per_sensor"} <= set(json.loads((tmp_path / "e.json").read_text()))
    assert "Per sensor" in (tmp_path / "e.md").read_text()


def test_metrics_carry_their_normalisers_and_the_figures_their_choice(run, small_dataset, tmp_path):
    result = ev.evaluate(run, small_dataset, split="train", figures=tmp_path / "figs", n_figures=2, progress=False)
    for r in (result["overall"], *result["per_sensor"].values()):
        if r["nrmse"] is not None:
            assert r["nrmse"] == pytest.approx(r["rmse_n"] / r["nrmse_range_n"])
    assert result["overall"]["nrmse_range_n"] > 0 and result["overall"]["rmse_n"] > 0
    table = ev.markdown_table(result)
    assert "| sensor | NRMSE (in contact, sensor's range) |" in table and "not comparable with the overall NRMSE" in table
    assert len(result["figures"]) == 2  # --figure-episodes 2
    res = CliRunner().invoke(main, ["eval", "--checkpoint", str(run), "--data", str(small_dataset), "--split", "train",
                                    "--figures", str(tmp_path / "one"), "--figure-episode", "0", "--quiet"])
    assert res.exit_code == 0, res.output  # episode 0 has no touch: drawn all the same, as asked
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == ["prediction_episode_00000.png"]
    res = CliRunner().invoke(main, ["eval", "--data", str(small_dataset), "--split", "train", "--figures", str(tmp_path / "x"),
                                    "--figure-episode", "4", "--quiet"])
    assert res.exit_code == 1 and "split 'train' has no episode 4" in res.output
    res = CliRunner().invoke(main, ["eval", "--data", str(small_dataset), "--figure-episodes", "2"])
    assert res.exit_code == 2 and "give --figures DIR too" in res.output
    res = CliRunner().invoke(main, ["eval", "--data", str(small_dataset), "--figures", str(tmp_path / "y"),
                                    "--figure-episodes", "2", "--figure-episode", "0"])
    assert res.exit_code == 2 and "not both" in res.output and not (tmp_path / "y").exists()  # the count was ignored


def test_figure_frames_show_onset_peak_release_and_the_first_false_alarm():
    t, s = 30, 2
    true = np.zeros((t, 4, 3))
    true[10:15, 0, 2] = [0.1, 0.3, 0.9, 0.4, 0.1]
    true_contact = np.zeros((t, s), bool)
    true_contact[10:15, 0] = True
    pred_contact = true_contact.copy()
    pred_contact[15:17, 0] = True  # a late release, not a false alarm of its own
    pred_contact[24:26, 1] = True  # a false alarm: no touch near
    frames = ev.figure_frames(true, true_contact, pred_contact)
    assert frames == [(7, "3 before"), (10, "onset"), (12, "peak"), (14, "release"), (17, "3 after"), (24, "first false alarm")]
    assert ev.figure_frames(np.zeros((t, 4, 3)), np.zeros((t, s), bool), np.zeros((t, s), bool)) == [(0, ""), (9, ""), (19, ""), (29, "")]


def test_figure_episodes_alternate_seen_and_unseen_objects():
    item = lambda i: {"episode": {"id": i}}  # noqa: E731
    chosen = ev.alternate([item(1), item(2), item(3)], [item(7)], 3)
    assert [c["episode"]["id"] for c in chosen] == [1, 2, 7]
    assert [c["episode"]["id"] for c in ev.alternate([item(1)], [], 3)] == [1]


def test_timing_medians_keep_a_half_frame_and_no_minus_zero():
    assert ev.lag(0.5) == "+0.5" and ev.lag(-0.04) == "+0.0" and ev.lag(-1.5) == "-1.5"


def test_the_weights_digest_does_not_depend_on_the_order_safetensors_wrote_its_metadata_in(run, tmp_path):
    """safetensors writes its metadata's keys in an order that changes from save to save, so two
    saves of the same weights (a run and its reproduction by ablate) had different digests."""
    import shutil

    from mtnet.checkpoint import WEIGHTS, checkpoint_identity, load_checkpoint

    other = tmp_path / "resaved"
    shutil.copytree(run, other)
    raw = (other / WEIGHTS).read_bytes()
    n = int.from_bytes(raw[:8], "little")
    header = json.loads(raw[8 : 8 + n])
    header["__metadata__"] = dict(reversed(list(header["__metadata__"].items())))  # the other order
    header = {"__metadata__": header.pop("__metadata__"), **header}
    text = json.dumps(header, separators=(",", ":")).encode()
    assert len(text) <= n
    (other / WEIGHTS).write_bytes(raw[:8] + text.ljust(n) + raw[8 + n :])
    assert (other / WEIGHTS).read_bytes() != (run / WEIGHTS).read_bytes()
    info = json.loads((run / "checkpoint.json").read_text())
    assert checkpoint_identity(other, info)["weights_sha256"] == checkpoint_identity(run, info)["weights_sha256"]
    load_checkpoint(other)  # and it is still a checkpoint


def test_the_json_names_the_weights_it_scored(run, small_dataset, tmp_path):
    """Two runs' JSONs can be told apart by their weights, wherever the runs lie."""
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(run, moved)
    a = ev.evaluate(run, small_dataset, progress=False)
    b = ev.evaluate(moved, small_dataset, progress=False)
    assert a["model"]["weights_sha256"] == b["model"]["weights_sha256"] and len(a["model"]["weights_sha256"]) == 16
    assert a["model"]["path"] != b["model"]["path"] and a["model"]["step"] == 2 and a["model"]["mtnet_version"]
    assert f"weights sha256 {a['model']['weights_sha256']}" in ev.markdown_table(a)
    from mtnet.diagnose import diagnose_paths

    assert diagnose_paths(run, small_dataset, split="test", progress=False)["model"]["weights_sha256"] == a["model"]["weights_sha256"]


def test_an_unfinished_dataset_is_named_as_such_before_anything_is_scored(run, small_dataset, tmp_path):
    """eval on a killed generation said only '.../ep_000NN.npz: file not found', and
    only once the episodes before it were scored."""
    import shutil

    root = tmp_path / "data"
    shutil.copytree(small_dataset, root)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    manifest["complete"] = False
    last = [e for e in manifest["episodes"] if e["split"] == "test"][-1]
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    (root / last["file"]).unlink()
    with pytest.raises(fmt.DatasetFormatError, match=rf"{last['file']}: file not found.*\(the manifest says generation has not finished"):
        ev.evaluate(run, root, "test", progress=False)


def test_eval_refuses_episodes_of_another_hand_as_training_does(run, small_dataset, tmp_path):
    """WindowDataset (so training) refused both; eval scored them and exited 0."""
    import shutil

    root = tmp_path / "data"
    shutil.copytree(small_dataset, root)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    entry = [e for e in manifest["episodes"] if e["split"] == "test"][0]
    with np.load(root / entry["file"]) as z:
        arrays = dict(z)
    meta = json.loads(str(arrays["meta"]))
    arrays["meta"] = np.array(json.dumps({**meta, "hand_identity": "0" * 16}))
    np.savez(root / entry["file"], **arrays)
    with pytest.raises(fmt.DatasetFormatError, match=rf"{entry['file']}: was made for hand 0000000000000000, but the dataset's hand"):
        ev.evaluate(run, root, "test", progress=False)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(root / entry["file"], **arrays)
    manifest["hand"]["identity"] = "f" * 16
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(fmt.DatasetFormatError, match=r"robot_hand.json: hand identity \w+ differs from the manifest's ffffffffffffffff"):
        ev.evaluate(run, root, "test", progress=False)


def test_a_stored_contact_of_another_rule_is_measured_and_said(run, small_dataset, tmp_path):
    """Training reads the stored contact, the metrics the forces': a contact file of another rule was
    scored on a definition it was not trained on without a word."""
    import shutil

    result = ev.evaluate(run, small_dataset, "test", progress=False)
    assert result["stored_contact_disagreement"]["sensor_frames"] == 0 and "Note: the stored" not in ev.markdown_table(result)
    root = tmp_path / "data"
    shutil.copytree(small_dataset, root)
    entry = [e for e in fmt.read_manifest(root)["episodes"] if e["split"] == "test"][0]
    with np.load(root / entry["file"]) as z:
        arrays = dict(z)
    arrays["contact"] = np.ones_like(arrays["contact"])  # "every sensor touched throughout"
    np.savez(root / entry["file"], **arrays)
    result = ev.evaluate(run, root, "test", progress=False)
    stored = result["stored_contact_disagreement"]
    assert stored["sensor_frames"] > 0 and stored["of"] == sum(
        (fmt.read_episode(root / e["file"], frames=False).n_frames - K + 1) * 11
        for e in fmt.read_manifest(root)["episodes"] if e["split"] == "test")  # fmt: skip
    assert f"Note: the stored `contact` of {stored['sensor_frames']} of {stored['of']} sensor-frames" in ev.markdown_table(result)
