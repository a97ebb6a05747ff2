"""Training-time augmentation of runs of frames (the visual pathway's data).

Run 8 (the demo model trained on the 500-episode dataset of the time)
overfitted its 375 training episodes: on training episodes it found 78 % of
the touches, on validation episodes 43 % (docs/model.md). Augmentation makes
those scenes go further without changing what is touched (more scenes, run
10 on 2,000 episodes, did better; augmentation is off by default):

* **photometric**, one draw per run (so a run's frames stay consistent and
  the frame-to-frame change the temporal fusion reads is the scene's, not
  the augmentation's): brightness, contrast and a per-channel gain;
* **a shift** of the whole run by whole touch-map cells (8 pixels), with the
  image's edge pixels repeated into the gap; the run's touch maps move by
  the same number of cells, so the dense supervision stays exact.

Forces and contact states are what the robot felt, and do not change.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mtnet.data.touch_maps import CELL


@dataclass
class AugmentConfig:
    # Off by default: within the 3,000-step demo preset of the time it slowed the
    # visual pathway's learning (docs/model.md, run 9). Turn it on with a
    # config file: {"augment": {"on": true}}.
    on: bool = False
    brightness: float = 0.25  # intensity offset drawn from +-brightness (images in [0, 1])
    contrast: float = 0.25  # contrast factor drawn from 1 +- contrast
    channel_gain: float = 0.1  # per-channel factor drawn from 1 +- channel_gain
    shift_cells: int = 1  # largest shift, in touch-map cells of 8 pixels, along each axis
    shift_probability: float = 0.5  # share of runs shifted

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def enabled(self) -> bool:
        return self.on and bool(self.brightness or self.contrast or self.channel_gain or (self.shift_cells and self.shift_probability))


def _shift(x: torch.Tensor, dy: int, dx: int, fill_edge: bool) -> torch.Tensor:
    """Shift (N, C, H, W) by (dy, dx) pixels; the gap repeats the edge
    (images) or is zero (touch maps). Crop, then pad: no gather."""
    if dy == 0 and dx == 0:
        return x
    h, w = x.shape[-2:]
    cropped = x[..., max(0, -dy) : h - max(0, dy), max(0, -dx) : w - max(0, dx)]
    pad = (max(0, dx), max(0, -dx), max(0, dy), max(0, -dy))  # left, right, top, bottom
    if fill_edge:
        return F.pad(cropped, pad, mode="replicate")
    return F.pad(cropped, pad, mode="constant", value=0)


def augment_run(run: dict, rng: np.random.Generator, cfg: AugmentConfig, cell: int = CELL) -> dict:
    """One run from :meth:`WindowDataset.run` (``frames`` uint8 (F, 3, H, W),
    optionally ``touch`` (F, S, gh, gw)) -> the same run augmented."""
    out = dict(run)
    frames = run["frames"].float() / 255.0
    if cfg.brightness or cfg.contrast or cfg.channel_gain:
        c = 1.0 + rng.uniform(-cfg.contrast, cfg.contrast)
        b = rng.uniform(-cfg.brightness, cfg.brightness)
        gain = torch.from_numpy(1.0 + rng.uniform(-cfg.channel_gain, cfg.channel_gain, size=3)).float().view(1, 3, 1, 1)
        mean = frames.mean()
        frames = ((frames - mean) * c + mean + b) * gain
    if cfg.shift_cells and rng.random() < cfg.shift_probability:
        dy, dx = (int(v) for v in rng.integers(-cfg.shift_cells, cfg.shift_cells + 1, size=2))
        frames = _shift(frames, dy * cell, dx * cell, fill_edge=True)
        if "touch" in run:
            out["touch"] = _shift(run["touch"], dy, dx, fill_edge=False)
    out["frames"] = (frames.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)
    return out
