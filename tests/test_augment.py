"""Training augmentation: frames and touch maps move together; targets never change."""

import numpy as np
import torch

from mtnet.data.augment import AugmentConfig, augment_run
from mtnet.data.touch_maps import CELL

NONE = AugmentConfig(on=True, brightness=0, contrast=0, channel_gain=0, shift_cells=0)
SHIFT_ONLY = AugmentConfig(on=True, brightness=0, contrast=0, channel_gain=0, shift_cells=1, shift_probability=1.0)


def _run(frames=10, sensors=11, h=120, w=160):
    x = torch.full((frames, 3, h, w), 40, dtype=torch.uint8)
    touch = torch.zeros((frames, sensors, h // CELL, w // CELL), dtype=torch.uint8)
    # a bright 8x8 block exactly on touch-map cell (row 7, col 9) of sensor 3
    x[:, :, 7 * CELL : 8 * CELL, 9 * CELL : 10 * CELL] = 220
    touch[:, 3, 7, 9] = 1
    return {"frames": x, "touch": touch, "forces": torch.randn(6, 1140, 3), "contact": torch.ones(6, 11)}


def _bright_cell(frames: torch.Tensor) -> tuple[int, int]:
    ys, xs = np.nonzero(frames[0, 0].numpy() > 128)
    assert ys.max() - ys.min() == CELL - 1 and xs.max() - xs.min() == CELL - 1
    return int(ys.min()) // CELL, int(xs.min()) // CELL


def test_off_by_default_and_a_zero_config_is_identity():
    assert not AugmentConfig().enabled and AugmentConfig(on=True).enabled
    run = _run()
    out = augment_run(run, np.random.default_rng(0), NONE)
    assert not NONE.enabled
    assert torch.equal(out["frames"], run["frames"]) and torch.equal(out["touch"], run["touch"])


def test_shift_moves_frames_and_touch_maps_by_the_same_cells():
    rng = np.random.default_rng(1)
    moved = 0
    for _ in range(20):
        run = _run()
        out = augment_run(run, rng, SHIFT_ONLY)
        cy, cx = _bright_cell(out["frames"])
        ty, tx = (int(v[0]) for v in np.nonzero(out["touch"][0, 3].numpy()))
        assert (cy, cx) == (ty, tx)
        assert abs(cy - 7) <= 1 and abs(cx - 9) <= 1
        assert out["touch"].sum() == run["touch"].sum()  # the cell is interior: nothing falls off
        moved += (cy, cx) != (7, 9)
        assert out["frames"].shape == run["frames"].shape and out["frames"].dtype == torch.uint8
    assert moved > 0


def test_shift_repeats_the_edge_into_the_gap():
    run = _run()
    run["frames"][:, :, :, 0] = 200  # a bright left column
    rng = np.random.default_rng(0)
    for _ in range(30):
        out = augment_run(run, rng, SHIFT_ONLY)
        col = out["frames"][0, 0]
        if torch.equal(col[:, CELL - 1], torch.full_like(col[:, 0], 200)) and torch.all(col[:, :CELL] == 200):
            return  # shifted right: the gap is the repeated bright edge, not black
    raise AssertionError("no right shift with the edge repeated in 30 draws")


def test_photometric_changes_pixels_but_never_targets_or_maps():
    cfg = AugmentConfig(on=True, shift_cells=0)
    run = _run()
    out = augment_run(run, np.random.default_rng(3), cfg)
    assert not torch.equal(out["frames"], run["frames"])
    for key in ("touch", "forces", "contact"):
        assert torch.equal(out[key], run[key])
    # one draw per run: every frame of the run changed the same way
    assert torch.equal(out["frames"][0], out["frames"][-1])


def test_same_seed_same_augmentation():
    a = augment_run(_run(), np.random.default_rng(7), AugmentConfig(on=True, shift_probability=1.0))
    b = augment_run(_run(), np.random.default_rng(7), AugmentConfig(on=True, shift_probability=1.0))
    assert torch.equal(a["frames"], b["frames"]) and torch.equal(a["touch"], b["touch"])


def test_the_training_sampler_augments_only_when_asked(small_dataset):
    from mtnet.data.windows import WindowDataset
    from mtnet.train import RunSampler, TrainConfig

    ds = WindowDataset(small_dataset, split="train", k=5, touch_maps=True)
    # one run: the augmentation's own draws come after the run is chosen
    plain = RunSampler(ds, 3, 0.6, seed=0, augment=TrainConfig().augment).draw(1)
    augmented = RunSampler(ds, 3, 0.6, seed=0, augment=AugmentConfig(on=True, shift_probability=1.0)).draw(1)
    assert not torch.equal(plain["frames"], augmented["frames"])
    assert torch.equal(plain["forces"], augmented["forces"]) and torch.equal(plain["contact"], augmented["contact"])
    assert TrainConfig.from_dict({"augment": {"on": True}}).augment.enabled
