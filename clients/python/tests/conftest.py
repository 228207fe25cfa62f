"""Shared fixtures: ONE real `uav-env-server` per test session, and small helpers."""

from __future__ import annotations

import numpy as np
import pytest

import uav_env
from uav_env.testing import address, server, server_binary  # noqa: F401

#: A scenario whose episodes end quickly by the step limit, for autoreset tests.
SHORT_EPISODES = {"max_steps": 4}


@pytest.fixture(scope="session")
def connection(address):
    with uav_env.connect(address) as c:
        yield c


def random_actions(steps: int, shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """A fixed action sequence [steps, *shape] in [-1, 1]."""
    return np.random.default_rng(seed).uniform(-1, 1, size=(steps, *shape)).astype(np.float32)
