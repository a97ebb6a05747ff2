"""The shipped demo model: present, small, for the default hand, and its card tells the truth."""

import json
import re
from pathlib import Path

import numpy as np

from mtnet.checkpoint import read_info
from mtnet.predict import Predictor, demo_checkpoint


def test_demo_model_loads_and_predicts(robot_hand):
    path = demo_checkpoint()
    assert (path / "model.safetensors").stat().st_size <= 20e6
    p = Predictor()  # no checkpoint: the shipped one
    assert p.hand.identity() == robot_hand.identity()
    frames = np.random.default_rng(0).integers(0, 256, (p.k, p.height, p.width, 3), dtype=np.uint8)
    pred = p.predict_window(frames)
    assert pred.forces.shape == (1, robot_hand.n_taxels, 3) and np.isfinite(pred.forces).all()
    assert ((pred.contact_prob >= 0) & (pred.contact_prob <= 1)).all()


def test_model_card_matches_the_shipped_evaluation():
    path = demo_checkpoint()
    info = read_info(path)
    metrics = json.loads((path / "metrics_test.json").read_text())
    card = (path / "MODEL_CARD.md").read_text()
    assert info["train_config"]["preset"] == "demo"
    assert "mtnet train --data data/vt --out runs/demo --preset demo" in card
    ablate = info["train_config"]["loss"]["ablate"]  # the card names the loss variant the weights were trained with
    assert ("all eleven" in card) if ablate == "none" else (f"--ablate {ablate}" in card)
    for m in ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1"):
        assert f"{metrics[m]:.4f}" in card, m


def test_readme_prediction_example_runs():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", readme, re.DOTALL) if "Predictor()" in b]
    scope: dict = {}
    exec(compile(block, "README.md", "exec"), scope)  # noqa: S102 - our own README
    assert scope["pred"].forces.shape == (1, 1140, 3) and scope["pred"].contact_prob.shape == (1, 11)
    assert scope["last"].forces.shape == (1140, 3)
    assert np.allclose(scope["last"].forces, scope["pred"].forces[0], atol=1e-5)
    assert scope["video"].forces.shape == (40 - 4, 1140, 3)


def test_demo_model_is_what_the_demo_preset_trains():
    """The shipped weights are of the demo preset's architecture and step count,
    so a change to the preset cannot land without the model retrained and shipped."""
    from mtnet.models.mtnet import MTNetConfig
    from mtnet.train import preset

    info = read_info(demo_checkpoint())
    demo = preset("demo")
    assert MTNetConfig.from_dict(info["model_config"]).to_dict() == demo.model.to_dict()
    assert info["train_config"]["steps"] == demo.steps
