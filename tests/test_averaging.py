"""The weight average's arithmetic by hand (a run with one: tests/test_train_eval.py)."""

import pytest
import torch

from mtnet.averaging import WeightAverage


class Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(3))
        self.register_buffer("index", torch.tensor([0, 1, 2]))


def test_average_follows_the_warm_up_decay_by_hand():
    model = Tiny()
    avg = WeightAverage(model, decay=0.5)
    with torch.no_grad():
        model.w.fill_(1.0)
        model.index.copy_(torch.tensor([2, 1, 0]))
    avg.update(model)  # decay min(0.5, 1/10) = 0.1: 0 + 0.9 * (1 - 0)
    assert torch.allclose(avg.model.w, torch.full((3,), 0.9))
    assert avg.model.index.tolist() == [2, 1, 0]  # integers copied, not averaged
    with torch.no_grad():
        model.w.fill_(2.0)
    avg.update(model)  # decay 2/11: 0.9 + 9/11 * (2 - 0.9) = 1.8
    assert torch.allclose(avg.model.w, torch.full((3,), 1.8))
    for _ in range(100):
        avg.update(model)
    assert avg.current_decay() == 0.5  # the ramp has reached the set decay
    assert not avg.model.w.requires_grad and model.w.requires_grad


@pytest.mark.parametrize("decay", [0.0, 1.0, -0.1, 2.0])
def test_a_decay_outside_0_1_is_refused(decay):
    with pytest.raises(ValueError, match="between 0 and 1"):
        WeightAverage(Tiny(), decay)


def test_state_round_trip():
    model = Tiny()
    avg = WeightAverage(model, decay=0.9)
    with torch.no_grad():
        model.w.fill_(3.0)
    for _ in range(4):
        avg.update(model)
    again = WeightAverage(Tiny(), decay=0.9)
    again.load_state_dict(avg.state_dict())
    assert again.updates == 4 and torch.equal(again.model.w, avg.model.w)
