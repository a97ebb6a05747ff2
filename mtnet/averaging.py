"""An exponential moving average of a model's weights, for training.

The average follows the trained model after every optimiser step and is what
a run's checkpoint holds when ``TrainConfig.weight_average`` is on (the raw
weights go to the run's ``raw/`` checkpoint beside it). Averaging the last
few hundred steps of a noisy optimiser often lands nearer the middle of a
flat region than the last step does; whether it does here is run 40 in
docs/model.md.
"""

from __future__ import annotations

import copy

import torch


class WeightAverage:
    """EMA of every floating-point parameter and buffer of ``model``.

    The decay ramps up as ``min(decay, (1 + n) / (10 + n))`` after ``n``
    updates, so the first steps' random weights leave the average quickly
    (the usual warm-up of weight EMAs); integer buffers (taxel indices) are
    copied, not averaged."""

    def __init__(self, model: torch.nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"weight_average must be between 0 and 1 (a decay such as 0.998), or 0 for off; got {decay}")
        self.decay = decay
        self.updates = 0
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    def current_decay(self) -> float:
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        weight = 1.0 - self.current_decay()
        trained = model.state_dict()
        for name, avg in self.model.state_dict().items():
            new = trained[name].detach()
            if avg.is_floating_point():
                avg.lerp_(new, weight)
            else:
                avg.copy_(new)
        self.updates += 1

    def state_dict(self) -> dict:
        return {"updates": torch.tensor(self.updates), "weights": self.model.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["weights"])
        self.updates = int(state["updates"])
