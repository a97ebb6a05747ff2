import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mtnet.data import format as fmt
from mtnet.data.generate import GenerateConfig, generate, make_plan
from mtnet.data.info import dataset_info, format_info
from mtnet.sim.objects import UNSEEN_OBJECTS
from helpers import start_writer


def all_arrays(root):
    out = {}
    for path in sorted(list((root / "vt").glob("*.npz")) + list((root / "human").glob("*.npz"))):
        ep = fmt.read_episode(path)
        for k, v in ep.arrays.items():
            out[f"{path.name}/{k}"] = v
    return out


def test_default_plan_splits_by_episode_with_unseen_objects_in_test_only():
    plan = make_plan(GenerateConfig())
    eps = plan["episodes"]
    assert len(eps) == 2000 and len(plan["hand_sequences"]) == 100
    by_split = {s: [e for e in eps if e["split"] == s] for s in fmt.SPLITS}
    assert 1400 <= len(by_split["train"]) <= 1600 and len(by_split["val"]) >= 180 and len(by_split["test"]) >= 270
    for split in ("train", "val"):
        assert not any(e["object"] in UNSEEN_OBJECTS for e in by_split[split])
    unseen = [e for e in by_split["test"] if e["unseen_object"]]
    assert len(unseen) >= 120 and {e["object"] for e in unseen} == set(UNSEEN_OBJECTS)
    # each human sequence reproduces a distinct episode and inherits its split
    paired = [s["episode"] for s in plan["hand_sequences"]]
    assert len(set(paired)) == 100
    assert all(s["split"] == eps[s["episode"]]["split"] for s in plan["hand_sequences"])


def test_small_dataset_manifest_and_info(small_dataset):
    info = dataset_info(small_dataset)
    assert info["complete"] and info["episodes"] == 6 and info["taxels"] == 1140
    assert info["sensors"] == 11 and info["fingers"] == 4 and info["hand_sequences"] == 2
    assert info["rendering"] == {"shadows": False, "antialias": 0}
    assert "160x120 at 30 Hz, aliased" in format_info(info)
    assert sum(info[f"{s}_episodes"] for s in fmt.SPLITS) == 6
    assert info["frames"] == sum(fmt.read_episode(small_dataset / e["file"], frames=False).n_frames for e in fmt.read_manifest(small_dataset)["episodes"])
    pairs = fmt.read_pairs(small_dataset)
    assert len(pairs) == info["pairs"] > 0
    hand = fmt.load_hand(small_dataset)
    for e in fmt.read_manifest(small_dataset)["episodes"]:
        ep = fmt.read_episode(small_dataset / e["file"], fmt.hand_sizes(hand))
        assert ep.frames.shape[1:] == (120, 160, 3)
        assert ep.forces.shape[1:] == (1140, 3) and ep.contact.shape[1] == 11
        # contact flags follow the documented threshold on the stored forces
        from mtnet.sim.contact import sensor_max_force

        assert np.array_equal(ep.contact, sensor_max_force(hand, ep.forces) > ep.meta["contact_threshold_n"])
    truth = json.loads((small_dataset / "human/truth/seq_00000.json").read_text())
    assert truth["episode"] == fmt.read_manifest(small_dataset)["hand_sequences"][0]["episode"]


def test_deterministic_for_a_seed_whatever_the_worker_count(tmp_path):
    cfg = GenerateConfig(episodes=2, hand_sequences=1, seed=11, width=64, height=48)
    generate(tmp_path / "a", cfg, workers=1, progress=False)
    generate(tmp_path / "b", cfg, workers=2, progress=False)
    a, b = all_arrays(tmp_path / "a"), all_arrays(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 10
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert (tmp_path / "a/human/pairs.csv").read_text() == (tmp_path / "b/human/pairs.csv").read_text()
    c = GenerateConfig(episodes=2, hand_sequences=1, seed=12, width=64, height=48)
    generate(tmp_path / "c", c, workers=2, progress=False)
    assert not np.array_equal(all_arrays(tmp_path / "c")["ep_00000.npz/frames"], a["ep_00000.npz/frames"])


def test_resume_rewrites_only_what_is_missing_or_broken(tmp_path):
    cfg = GenerateConfig(episodes=3, hand_sequences=1, seed=2, width=64, height=48)
    root = tmp_path / "d"
    generate(root, cfg, workers=2, progress=False)
    before = all_arrays(root)
    kept = root / "vt/ep_00001.npz"
    mtime = kept.stat().st_mtime_ns
    (root / "vt/ep_00000.npz").unlink()  # lost
    broken = root / "vt/ep_00002.npz"
    broken.write_bytes(broken.read_bytes()[:1000])  # truncated by a crash
    (root / "vt/.ep_00002.npz.abc.tmp").write_bytes(b"partial")  # a dead writer's temp file
    generate(root, cfg, workers=2, progress=False)
    after = all_arrays(root)
    for k in before:
        np.testing.assert_array_equal(before[k], after[k])
    assert kept.stat().st_mtime_ns == mtime
    assert dataset_info(root)["complete"]


def test_a_resume_without_the_manifest_keeps_only_the_files_it_would_write(tmp_path):
    """With dataset.json lost (left out of a copy, say) the settings went unchecked, and every
    episode file that parsed was kept: a resume with another seed, size or hand made a
    dataset whose manifest and files disagree, marked complete. Each file now records what
    made it, and only those this run would write are kept."""
    cfg = GenerateConfig(episodes=4, hand_sequences=1, seed=2, width=64, height=48)
    root = tmp_path / "d"
    generate(root, cfg, workers=2, progress=False)
    mtimes = {p.name: p.stat().st_mtime_ns for p in (root / "vt").iterdir()}
    (root / fmt.MANIFEST).unlink()
    generate(root, cfg, workers=2, progress=False)  # the same settings: every file kept
    assert {p.name: p.stat().st_mtime_ns for p in (root / "vt").iterdir()} == mtimes
    (root / fmt.MANIFEST).unlink()
    other = replace(cfg, seed=3)
    manifest = generate(root, other, workers=2, progress=False)
    ref = generate(tmp_path / "ref", other, workers=2, progress=False)
    assert [(e["split"], e["object"]) for e in manifest["episodes"]] == [(e["split"], e["object"]) for e in ref["episodes"]]
    got, want = all_arrays(root), all_arrays(tmp_path / "ref")
    assert set(got) == set(want) and [k for k in want if not np.array_equal(got[k], want[k], equal_nan=True)] == []  # the seed-3 dataset
    for e in manifest["episodes"]:
        meta = fmt.read_episode(root / e["file"], frames=False).meta
        assert (meta["split"], meta["object"]) == (e["split"], e["object"])


def test_other_settings_in_the_same_directory_are_refused(tmp_path):
    root = tmp_path / "e"
    generate(root, GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48), workers=1, progress=False)
    with pytest.raises(FileExistsError, match=r"other settings \(episodes: 1 there, 2 asked\)"):  # the setting that differs, named
        generate(root, GenerateConfig(episodes=2, hand_sequences=0, width=64, height=48), workers=1, progress=False)
    with pytest.raises(FileExistsError, match=r"other settings \(episodes: 1 there, 2 asked; shadows: False there, True asked\)"):
        generate(root, GenerateConfig(episodes=2, hand_sequences=0, width=64, height=48, shadows=True), workers=1, progress=False)
    (root / "notes.txt").write_text("the user's own")  # --out may hold other things too
    (root / "runs" / "r1").mkdir(parents=True)
    generate(root, GenerateConfig(episodes=2, hand_sequences=0, width=64, height=48), workers=1, progress=False, force=True)
    assert dataset_info(root)["episodes"] == 2
    # --force deletes the dataset, not the folder's other files
    assert (root / "notes.txt").read_text() == "the user's own" and (root / "runs" / "r1").is_dir()


def test_bad_config_rejected():
    with pytest.raises(ValueError, match="hand-sequences"):
        GenerateConfig(episodes=2, hand_sequences=5).validate()
    with pytest.raises(ValueError, match=r"--seed must be an integer >= 0, not -1"):  # once numpy's words, after files were written
        GenerateConfig(seed=-1).validate()
    with pytest.raises(ValueError, match=r"at most 4096 pixels a side .*not 16385 x 24"):  # once a GL error blaming the libraries
        GenerateConfig(width=16385, height=24).validate()


def test_a_hand_without_sensors_is_refused_before_anything_is_written(robot_hand, tmp_path):
    from mtnet.hand.description import HandDescription
    from mtnet.hand.human import human_hand

    bare = robot_hand.to_dict()
    bare["sensors"], bare["taxels"] = [], {k: [] for k in bare["taxels"]}  # passes `mtnet hand info`: a hand, no skin
    for hand, words in ((human_hand(np.random.default_rng(0)), "is a human hand"), (HandDescription.from_dict(bare), "is a hand without sensors")):
        with pytest.raises(ValueError, match=f"hand '.*' {words}: a VT dataset needs a robot hand with tactile sensors"):
            generate(tmp_path / "h", GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48), hand=hand, progress=False)
        assert not (tmp_path / "h").exists()  # once numpy's "high <= 0", after the manifest was written


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mtnet.cli", *args], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def test_cli_info_json(small_dataset):
    res = run_cli("data", "info", str(small_dataset), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    for key in ("episodes", "frames", "taxels", "sensors", "fingers", "train_episodes", "val_episodes", "test_episodes"):
        assert key in info
    text = run_cli("data", "info", str(small_dataset))
    assert "index_distal" in text.stdout


def test_cli_reports_errors_in_words(tmp_path):
    res = run_cli("data", "info", str(tmp_path))
    assert res.returncode == 1 and "not a Mirror Touch dataset" in res.stderr and "Traceback" not in res.stderr
    bad = tmp_path / "hand.json"
    bad.write_text("[]")
    res = run_cli("data", "generate", "--out", str(tmp_path / "x"), "--episodes", "1", "--hand", str(bad))
    assert res.returncode == 1 and "hand.json: not a hand description" in res.stderr
    res = run_cli("data", "generate", "--out", str(tmp_path / "y"), "--episodes", "1", "--antialias", "17")
    assert res.returncode == 2 and "--antialias" in res.stderr and "0<=x<=16" in res.stderr


def test_a_dataset_made_before_a_setting_existed_still_resumes(tmp_path):
    """Manifests written before ``shadows`` and ``antialias`` existed lack
    them; they were made without shadows and aliased, so those settings resume
    them without --force, and shadows or multisampling on are other settings."""
    root = tmp_path / "f"
    cfg = GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48, antialias=0)
    generate(root, cfg, workers=1, progress=False)
    manifest = fmt.read_manifest(root)
    del manifest["generator"]["shadows"], manifest["generator"]["antialias"]
    fmt.write_manifest(root, manifest)
    (root / "vt/ep_00000.npz").unlink()
    generate(root, cfg, workers=1, progress=False)
    assert dataset_info(root)["complete"] and dataset_info(root)["rendering"] == {"shadows": False, "antialias": 0}
    with pytest.raises(FileExistsError, match="other settings"):
        generate(root, GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48, antialias=0, shadows=True), workers=1, progress=False)
    with pytest.raises(FileExistsError, match="other settings"):
        generate(root, GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48, antialias=4), workers=1, progress=False)
    with pytest.raises(ValueError, match="--antialias"):
        GenerateConfig(antialias=17).validate()


def test_antialias_changes_the_frames_only(tmp_path):
    """``antialias`` draws no random numbers: the same seed gives the same
    episode (forces, contact, joints, poses), only the edges shaded otherwise."""
    made = {}
    for samples in (0, 4):
        root = tmp_path / f"aa{samples}"
        generate(root, GenerateConfig(episodes=1, hand_sequences=0, seed=5, width=64, height=48, antialias=samples), workers=1, progress=False)
        made[samples] = fmt.read_episode(root / fmt.episode_file(0))
        assert dataset_info(root)["rendering"]["antialias"] == samples
    aliased, smooth = made[0], made[4]
    for key in ("forces", "contact", "joints", "object_pose", "hand_pose"):
        assert np.array_equal(aliased.arrays[key], smooth.arrays[key]), key
    change = np.abs(aliased.frames.astype(int) - smooth.frames).max(-1) > 0
    assert 0.005 < change.mean() < 0.3, change.mean()  # edge pixels, not the whole image
    assert "anti-aliased (4 samples a pixel)" in format_info(dataset_info(tmp_path / "aa4"))


def test_cli_fewer_episodes_than_the_default_hand_sequences(tmp_path):
    # the default of 100 sequences would exceed 2 episodes: unset, it is every episode
    out = tmp_path / "few"
    res = run_cli("data", "generate", "--out", str(out), "--episodes", "2", "--width", "64", "--height", "48", "--workers", "1", "--quiet")
    assert res.returncode == 0, res.stderr
    m = fmt.read_manifest(out)
    assert len(m["episodes"]) == 2 and len(m["hand_sequences"]) == 2
    # asked for explicitly, too many is still an error
    res = run_cli("data", "generate", "--out", str(tmp_path / "more"), "--episodes", "2", "--hand-sequences", "3")
    assert res.returncode == 1 and "--hand-sequences must lie in [0, episodes=2]" in res.stderr


def test_unseen_object_episodes_hold_no_seen_class():
    """A dual touch lays a bar across two pads in place of the episode's object;
    in an unseen-object episode the bar must be of an unseen class too, or the
    seen/unseen breakdown of `mtnet eval` counts scenes the training split shows
    (a torus episode became a capsule in version 1 of the generator)."""
    from mtnet.data.generate import _robot_script
    from mtnet.hand.robot import default_robot_hand

    hand = default_robot_hand()
    cfg = GenerateConfig()
    unseen = [e for e in make_plan(cfg)["episodes"] if e["unseen_object"]]
    scripts = [_robot_script(hand, cfg, e) for e in unseen]
    duals = [s for s in scripts if s.events[0]["kind"] == "dual"]
    assert len(duals) >= 10, "the default plan's unseen episodes should include dual touches"
    assert {s.objects[0].name for s in duals} <= set(UNSEEN_OBJECTS)
    # the touched object is the first; a distractor (a seen class, never touching) may follow
    assert all(s.objects[0].name in UNSEEN_OBJECTS for s in scripts)


def test_a_dataset_of_another_generator_version_is_not_finished_by_this_one(tmp_path):
    root = tmp_path / "v"
    cfg = GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48)
    generate(root, cfg, workers=1, progress=False)
    manifest = fmt.read_manifest(root)
    assert manifest["generator_version"] == 3
    del manifest["generator_version"]  # as a manifest of version 1 was written
    fmt.write_manifest(root, manifest)
    (root / "vt/ep_00000.npz").unlink()
    with pytest.raises(FileExistsError, match="version 1 of the generator"):
        generate(root, cfg, workers=1, progress=False)
    generate(root, cfg, workers=1, progress=False, force=True)
    assert fmt.read_manifest(root)["generator_version"] == 3 and dataset_info(root)["complete"]


def test_workers_end_when_the_generating_process_is_killed(tmp_path):
    """SIGKILL of `mtnet data generate` itself (not its group) leaves no idle workers."""
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "mtnet.cli", "data", "generate", "--out", str(tmp_path / "k"), "--episodes", "40",
                             "--hand-sequences", "0", "--width", "64", "--height", "48"],
                            env={**os.environ, "PYTHONPATH": os.getcwd()}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip

    def children() -> list[int]:
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == proc.pid:  # the ppid
                out.append(int(stat.parent.name))
        return out

    deadline = time.monotonic() + 120  # safety limits, not timed assertions
    while len(children()) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    while not any((tmp_path / "k" / "vt").glob("ep_*.npz")) and time.monotonic() < deadline:
        time.sleep(0.2)  # the workers are busy with episodes
    workers = [p for p in children() if b"spawn_main" in Path(f"/proc/{p}/cmdline").read_bytes()]
    assert len(workers) >= 2, "the pool's workers did not start"
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)

    def alive(pid: int) -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in workers)


def test_a_worker_error_stops_the_generation_without_making_the_rest(tmp_path):
    """The first failing episode ends the run: the queued ones are not made first."""
    root = tmp_path / "f"
    (root / "vt" / "ep_00001.npz").mkdir(parents=True)  # episode 1 cannot be written
    with pytest.raises(ValueError, match=r"ep_00001.npz: it is a directory"):
        generate(root, GenerateConfig(episodes=10, hand_sequences=0, width=64, height=48), workers=1, progress=False)
    made = sorted(p.name for p in (root / "vt").glob("ep_*.npz") if p.is_file())
    # those already started or queued when it failed, not the other 8
    assert 1 <= len(made) <= 4, made


def test_ctrl_c_stops_the_generation_soon(tmp_path):
    """Ctrl+C (SIGINT to the process group) ends the run after the episodes in
    hand, instead of after every queued one; what is written is whole."""
    import signal
    import time

    out = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-m", "mtnet.cli", "data", "generate", "--out", str(out), "--episodes", "40",
                             "--hand-sequences", "0", "--width", "64", "--height", "48", "--workers", "2", "--quiet"],
                            env={**os.environ, "PYTHONPATH": os.getcwd()}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    deadline = time.monotonic() + 120  # a safety limit, not a timed assertion
    while len(list((out / "vt").glob("ep_*.npz"))) < 4 and time.monotonic() < deadline:
        time.sleep(0.1)  # both workers busy with episodes
    at_interrupt = len(list((out / "vt").glob("ep_*.npz")))
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(120)
    made = list((out / "vt").glob("ep_*.npz"))
    assert 4 <= at_interrupt <= len(made) <= at_interrupt + 6 < 40, (at_interrupt, len(made))
    assert proc.returncode == 130 and "interrupted (Ctrl+C); the finished episodes are kept" in proc.stderr.read().decode()  # a shell's 128 + SIGINT, not click's 1
    for path in made:
        fmt.read_episode(path)


def test_info_of_a_dataset_whose_listed_files_are_gone_is_not_complete(small_dataset, tmp_path):
    """A finished manifest is not taken at its word: a listed file that is not
    there (deleted, or left out of a copy) makes the dataset incomplete, named."""
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(small_dataset, root)
    assert dataset_info(root)["complete"] and dataset_info(root)["missing_files"] == []
    (root / "vt/ep_00002.npz").unlink()
    (root / fmt.PAIRS_FILE).unlink()
    info = dataset_info(root)
    assert not info["complete"] and info["missing_files"] == ["vt/ep_00002.npz", fmt.PAIRS_FILE]
    assert "INCOMPLETE: 2 listed files missing: vt/ep_00002.npz, human/pairs.csv" in format_info(info)
    (root / fmt.HAND_FILE).unlink()
    assert dataset_info(root)["missing_files"][0] == fmt.HAND_FILE


def test_force_over_imported_recordings_starts_over(tmp_path):
    """--force on a dataset holding an imported recording deletes it and starts
    over, as its help says; a resume would drop the recording from the manifest
    and leave its file behind, orphaned."""
    import cv2

    from mtnet.data.importer import import_recording

    cfg = GenerateConfig(episodes=2, hand_sequences=0, width=64, height=48)
    root = tmp_path / "g"
    generate(root, cfg, workers=1, progress=False)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(6):
        cv2.imwrite(str(frames / f"f{i}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    np.save(tmp_path / "forces.npy", np.zeros((6, 1140, 3), np.float32))
    import_recording(root, frames_dir=frames, tactile=tmp_path / "forces.npy")
    recording = root / fmt.episode_file(2)
    assert recording.exists()
    with pytest.raises(FileExistsError, match="holds imported recordings.*--force"):
        generate(root, cfg, workers=1, progress=False)
    generate(root, cfg, workers=1, progress=False, force=True)
    assert not recording.exists() and dataset_info(root)["sources"] == {"synthetic": 2, "imported": 0}


def test_a_damaged_manifest_is_repaired_by_generating_again(tmp_path):
    """The readers refuse a damaged episode list and say to make the dataset
    again: generate, with the same settings, rewrites the manifest and keeps
    the episode files."""
    cfg = GenerateConfig(episodes=2, hand_sequences=0, width=64, height=48)
    root = tmp_path / "h"
    generate(root, cfg, workers=1, progress=False)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    del manifest["episodes"][1]["split"]
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(fmt.DatasetFormatError, match="the manifest is damaged"):
        dataset_info(root)
    mtime = (root / "vt/ep_00001.npz").stat().st_mtime_ns
    generate(root, cfg, workers=1, progress=False)
    assert dataset_info(root)["complete"] and (root / "vt/ep_00001.npz").stat().st_mtime_ns == mtime


def temp_files(root: Path) -> set[Path]:
    return {p for p in root.rglob(".*.tmp") if p.is_file()}


def test_leftovers_of_a_killed_run_are_reported_by_info_and_removed_by_the_next_generate(tmp_path):
    """A kill -9 mid-write leaves atomic_path's temporary file (as large as the
    episode); `mtnet data info` tells of it, and the next generate into the
    folder removes it, but not a file being written nor a file of the user's."""
    import signal

    root = tmp_path / "d"
    args = ("--out", str(root), "--episodes", "2", "--hand-sequences", "1", "--seed", "4", "--width", "64", "--height", "48")
    generate(root, GenerateConfig(episodes=2, hand_sequences=1, seed=4, width=64, height=48), workers=1, progress=False)
    killed = [start_writer(root / name) for name in ("vt/ep_00001.npz", "dataset.json", "human/seq_00000.npz", "human/truth/seq_00000.json")]
    for proc in killed:
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    left = temp_files(root)
    assert len(left) == 4
    alive = start_writer(root / "vt/ep_00000.npz")  # a write still going on
    try:
        writing = temp_files(root) - left
        mine = [root / ".notes.txt.abcdefgh.tmp", root / "vt" / ".mine.npz.abcdefgh.tmp", root / "vt" / ".ep_00003.npz.x.tmp"]
        for p in mine:  # not the dataset's temporary files: never removed
            p.write_text("the user's own")

        info = run_cli("data", "info", str(root))
        assert info.returncode == 0, info.stderr
        assert "4 temporary files" in info.stdout and "next `mtnet data generate`" in info.stdout
        as_json = json.loads(run_cli("data", "info", str(root), "--json").stdout)
        assert as_json["leftover_temp_files"]["count"] == 4 and as_json["leftover_temp_files"]["bytes"] >= 4 * 16 * 4096

        res = run_cli("data", "generate", *args)
        assert res.returncode == 0, res.stderr
        assert "removed 4 temporary file(s)" in res.stderr
        assert temp_files(root) == writing | set(mine)
        assert all(p.read_text() == "the user's own" for p in mine)
        info = dataset_info(root)
        assert info["complete"] and info["leftover_temp_files"] == {"count": 0, "bytes": 0}
    finally:
        alive.send_signal(signal.SIGKILL)
        alive.wait(30)
    # killed too, its writer's file is now a leftover like the others
    assert "1 temporary file (" in format_info(dataset_info(root))


def test_a_generate_killed_mid_episode_leaves_nothing_once_resumed(tmp_path):
    """SIGKILL of `mtnet data generate` and its workers while an episode is being
    written; the resumed run removes the half-written temporary file."""
    import signal
    import time

    root = tmp_path / "k"
    args = ["data", "generate", "--out", str(root), "--episodes", "3", "--hand-sequences", "0", "--workers", "2", "--quiet"]
    for _ in range(5):  # the kill can come as the file is renamed into place: then again
        proc = subprocess.Popen([sys.executable, "-m", "mtnet.cli", *args], env={**os.environ, "PYTHONPATH": os.getcwd()},
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
        deadline = time.monotonic() + 120  # a safety limit, not a timed assertion
        while not temp_files(root / "vt") and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
        while time.monotonic() < deadline:  # until the workers are gone too (their locks with them)
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        if temp_files(root / "vt"):
            break
    left = temp_files(root)
    assert temp_files(root / "vt"), "no episode was being written when the run was killed"
    assert dataset_info(root)["leftover_temp_files"]["count"] == len(left)
    res = run_cli(*args[:-1])
    assert res.returncode == 0, res.stderr
    assert f"removed {len(left)} temporary file(s)" in res.stderr
    assert not temp_files(root) and dataset_info(root)["complete"]


def test_a_dataset_that_clearly_does_not_fit_is_refused_before_anything_is_written(tmp_path):
    """The estimate (episodes x frames x a frame's measured bytes) against the free
    space: below half of it refused, below all of it a warning; the episodes of a
    dataset already there count as done; the CLI refuses on the real disk."""
    import errno
    from dataclasses import replace

    from mtnet.data.generate import NotEnoughSpace, check_disk_space, estimate_size

    cfg = GenerateConfig(episodes=4, hand_sequences=1, seed=4, width=64, height=48)
    need = estimate_size(cfg, 1140)
    root = tmp_path / "d"
    assert check_disk_space(root, cfg, 1140, free=need) is None
    assert "may not fit" in check_disk_space(root, cfg, 1140, free=int(need * 0.6))
    with pytest.raises(NotEnoughSpace, match=r"4 episodes and 1 human sequences of 64x48 frames need about .* kB, and only 1\.0 kB is free") as info:
        check_disk_space(root, cfg, 1140, free=1000)
    assert info.value.errno == errno.ENOSPC and "--ignore-disk-space" in str(info.value)
    # the estimate is calibrated: within 2x of what the dataset really takes
    generate(root, cfg, workers=1, progress=False)
    real = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
    assert real / 2 < need < real * 2, (need, real)
    # resuming it needs nothing more; a lost episode is still to make; --force counts the old dataset's room free
    assert check_disk_space(root, cfg, 1140, free=0) is None
    (root / "vt/ep_00002.npz").unlink()
    with pytest.raises(NotEnoughSpace, match="1 episodes still to make of 64x48 frames need about"):
        check_disk_space(root, cfg, 1140, free=0)
    # over another dataset (--force), its files' room is free: no refusal on a disk with no other room
    warning = check_disk_space(root, replace(cfg, seed=5), 1140, free=0, restart=True)
    assert warning is None or "may not fit" in warning
    # shadows and anti-aliasing compress worse: the estimate grows
    assert estimate_size(GenerateConfig(shadows=True, antialias=4), 1140) > 1.5 * estimate_size(GenerateConfig(), 1140)

    # the real disk: a million 4096 x 4096 episodes (some 300 TB) fit on none
    out = tmp_path / "huge"
    res = run_cli("data", "generate", "--out", str(out), "--episodes", "1000000", "--width", "4096", "--height", "4096")
    assert res.returncode == 1 and "not enough free space" in res.stderr and "PB" not in res.stderr and "TB" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()  # nothing written
    # --ignore-disk-space skips the check (here on a dataset that fits)
    generate(root, cfg, workers=1, progress=False)
    res = run_cli("data", "generate", "--out", str(root), "--episodes", "4", "--hand-sequences", "1", "--seed", "4",
                  "--width", "64", "--height", "48", "--ignore-disk-space", "--quiet")
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("damage", ["{not json", "[]", "{}"])
def test_force_starts_over_from_a_damaged_manifest(tmp_path, damage):
    """--force could not clear a manifest that is not one: it failed as the resume did."""
    cfg = GenerateConfig(episodes=1, hand_sequences=0, width=64, height=48)
    root = tmp_path / "m"
    generate(root, cfg, workers=1, progress=False)
    (root / fmt.MANIFEST).write_text(damage)
    with pytest.raises(fmt.DatasetFormatError, match="pass --force to delete the dataset and start over"):
        generate(root, cfg, workers=1, progress=False)
    generate(root, cfg, workers=1, progress=False, force=True)
    assert dataset_info(root)["complete"]


def test_data_info_of_a_damaged_or_hand_made_manifest(small_dataset, tmp_path):
    """A manifest entry without its object or with broken stats was a KeyError or
    TypeError traceback; stats left out (another tool's writer) are worked out from
    the file; the hand's counts are the hand file's, not the manifest's copy."""
    root = tmp_path / "data"
    shutil.copytree(small_dataset, root)
    want = dataset_info(small_dataset)
    manifest = json.loads((root / fmt.MANIFEST).read_text())
    manifest["hand"].update(taxels=2000, sensors=5)
    for e in manifest["episodes"]:
        e.pop("stats")
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    info = dataset_info(root)
    assert (info["taxels"], info["sensors"]) == (want["taxels"], want["sensors"]) == (1140, 11)
    assert info["sensor_stats"] == want["sensor_stats"] and info["complete"]
    for change, says in ((lambda e: e.pop("object"), r"episodes\[0\] \(id 0\) has 'object' None"),
                         (lambda e: e.update(stats={"contact_frames": [1, 2]}), r"episodes\[0\] \(id 0\) has 'stats' .*not lists of 11 values")):
        broken = json.loads(json.dumps(manifest))
        change(broken["episodes"][0])
        (root / fmt.MANIFEST).write_text(json.dumps(broken))
        with pytest.raises(fmt.DatasetFormatError, match=says):
            dataset_info(root)
    manifest["hand"]["identity"] = "0" * 16
    (root / fmt.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(fmt.DatasetFormatError, match="differs from the manifest's 0000000000000000"):
        dataset_info(root)


def test_a_hand_of_another_size_is_filmed_whole(robot_hand, tmp_path):
    """The camera was aimed at the default hand: a hand 1.8 times its size had its touched
    taxels outside the image in 62 % of the contact frames (the labels still said "contact")."""
    from helpers import scaled_hand
    from mtnet.geometry import pose_to_matrix, project
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.render import CAMERA_DISTANCE, HAND_CENTRE, camera_placement

    assert camera_placement(robot_hand) == (HAND_CENTRE, CAMERA_DISTANCE)  # the default hand's data unchanged
    # also as a generator worker gets it back from its dict (taxels rounded to 1e-9 m: the camera moved by 1e-10 m)
    assert camera_placement(type(robot_hand).from_dict(robot_hand.to_dict())) == (HAND_CENTRE, CAMERA_DISTANCE)
    hand = scaled_hand(robot_hand, 1.8)
    centre, distance = camera_placement(hand)
    assert abs(distance / CAMERA_DISTANCE - 1.8) < 1e-6
    cfg = GenerateConfig(episodes=4, hand_sequences=0, seed=3, width=64, height=48)
    generate(tmp_path / "big", cfg, hand=hand, workers=1, progress=False)
    kin, seen, frames = Kinematics(hand), 0, 0
    for e in fmt.read_manifest(tmp_path / "big")["episodes"]:
        ep = fmt.read_episode(tmp_path / "big" / e["file"], frames=False)
        camera = ep.meta["camera"]
        magnitude = np.linalg.norm(ep.forces, axis=-1)
        for t in np.flatnonzero(magnitude.max(1) > 0.05):
            pos = kin.taxel_frames(ep.joints[t], pose_to_matrix(ep.hand_pose[t]))[0][magnitude[t] > 0.05]
            uv = project(pos, np.array(camera["intrinsics"]), np.array(camera["world_to_camera"]))
            seen += bool(((uv >= 0) & (uv < [64, 48])).all(1).any())
            frames += 1
    assert frames > 10 and seen == frames


def test_a_hand_the_person_cannot_imitate_is_refused_before_anything_is_written(robot_hand, tmp_path):
    """The person copies the robot's joints and segments by name: with the fingers renamed, the human
    sequences' fingers did not follow and the objects floated off them, without a word."""
    from helpers import renamed_joints_hand

    d = robot_hand.to_dict()
    text = json.dumps(d).replace('"index_', '"pointer_')
    hand = type(robot_hand).from_dict(json.loads(text))
    with pytest.raises(ValueError, match=r"cannot be imitated .*sensor link 'pointer_proximal' is not a segment of the human hand.*--hand-sequences 0"):
        generate(tmp_path / "d", GenerateConfig(episodes=4, hand_sequences=1), hand=hand, progress=False)
    with pytest.raises(ValueError, match=r"joint 'index_j2' is not a joint of the human hand"):
        generate(tmp_path / "d", GenerateConfig(episodes=4, hand_sequences=1), hand=renamed_joints_hand(robot_hand), progress=False)
    assert not (tmp_path / "d").exists()
