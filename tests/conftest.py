"""Shared fixtures: a small real dataset generated once per test session."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("LP_NUM_THREADS", "1")


@pytest.fixture(scope="session")
def robot_hand():
    from mtnet.hand.robot import default_robot_hand

    return default_robot_hand()


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """6 VT episodes + 2 human sequences, generated for real (takes seconds)."""
    from mtnet.data.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("data") / "small"
    generate(root, GenerateConfig(episodes=6, hand_sequences=2, seed=3), workers=2, progress=False)
    return root


# For the server tests: each of their modules defines its own ``server`` (a
# running ``mtnet serve``) and ``checkpoint``; these build on whichever it is.
@pytest.fixture(scope="module")
def client(server):
    with server.client() as c:
        yield c


@pytest.fixture(scope="module")
def predictor(checkpoint):
    from mtnet.predict import Predictor

    return Predictor(checkpoint)
