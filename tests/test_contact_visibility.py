"""scripts/contact_visibility.py: the pixels between touching and not, measured on a real generated dataset."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "contact_visibility.py"
sys.path.insert(0, str(ROOT / "scripts"))


def _first_touched_episode(data: Path):
    from mtnet.data import format as fmt

    manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
    for e in manifest["episodes"]:
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.contact.any():
            return manifest, hand, e, ep
    raise AssertionError("the small dataset has no touch")


def test_projection_matches_the_renderer(small_dataset):
    """The script's pinhole projection lands where the renderer draws the taxels."""
    from contact_visibility import _project

    from mtnet.geometry import pose_to_matrix
    from mtnet.hand.kinematics import Kinematics
    from mtnet.sim.objects import ObjectSpec
    from mtnet.sim.render import SceneLook, SceneRenderer

    _, hand, _, ep = _first_touched_episode(small_dataset)
    points = Kinematics(hand).taxel_frames(ep.joints[0], pose_to_matrix(ep.hand_pose[0]))[0]
    camera = ep.meta["camera"]
    uv, depth = _project(points, np.asarray(camera["intrinsics"]), np.asarray(camera["world_to_camera"]))
    objects = [ObjectSpec.from_dict(o) for o in ep.meta["objects"]]
    with SceneRenderer(hand, objects, SceneLook.from_dict(ep.meta["look"])) as renderer:
        expected = renderer.project(points)
    assert (depth > 0).all()
    np.testing.assert_allclose(uv, expected, atol=1e-6)


def test_commanded_joints_redraw_the_script_the_dataset_was_made_from(small_dataset):
    """Stored joints are the commanded ones wherever nothing presses, and differ where a press bends a finger."""
    from mtnet.data.generate import GenerateConfig, commanded_joints

    manifest, hand, item, ep = _first_touched_episode(small_dataset)
    q = commanded_joints(hand, GenerateConfig(**manifest["generator"]), item)
    pressed = np.abs(ep.forces).reshape(ep.n_frames, -1).max(1) > 0
    assert q.shape == ep.joints.shape
    np.testing.assert_allclose(ep.joints[~pressed], q[~pressed], atol=1e-6)
    assert np.abs(ep.joints[pressed] - q[pressed]).max() > 1e-4


def test_the_cues_of_a_small_dataset(small_dataset, tmp_path):
    out = tmp_path / "visibility.json"
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(small_dataset), "--json", str(out), "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    cues = json.loads(out.read_text())["cues"]
    assert cues["px_per_mm"]["n"] > 0 and "pixels per mm at a touched pad" in res.stdout
    med = {k: v["percentiles"]["50"] for k, v in cues.items() if v["n"]}
    # 160 x 120 frames at about 0.3 m: a fraction of a pixel per millimetre
    assert 0.2 < med["px_per_mm"] < 2.0
    # an object closes on the pad before a touch and leaves it after
    assert med["gap_mm_before_onset_3"] >= med["gap_mm_before_onset_1"]
    assert med["gap_mm_after_offset_3"] >= med["gap_mm_after_offset_1"]
    # the across-the-image gap is never more than the whole gap at that scale
    for k in (1, 2, 3):
        for when in ("before_onset", "after_offset"):
            if cues[f"gap_mm_{when}_{k}"]["n"]:
                assert med[f"gap_px_{when}_{k}"] <= med[f"gap_mm_{when}_{k}"] * 2.0 + 1e-9
    assert med["deflection_px"] > 0  # a press moves the pad


def test_a_path_that_is_not_a_dataset_is_refused(tmp_path):
    res = subprocess.run([sys.executable, str(SCRIPT), "--data", str(tmp_path / "nothing")], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode != 0 and "error:" in res.stderr and "not a Mirror Touch dataset" in res.stderr
    assert "Traceback" not in res.stderr
