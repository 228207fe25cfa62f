"""Helpers for tests that run against a real server: pytest fixtures and a step recorder.

The fixtures start ONE `uav-env-server` per test session (through `LocalServer`, which finds
the binary as `uav_env.server.find_server_binary` does; the tests are skipped when there is
none). Import them into a ``conftest.py``::

    from uav_env.testing import address, server, server_binary  # noqa: F401

This module imports pytest, which the client itself does not need: only tests import it.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from .server import LocalServer, find_server_binary
from .vector import VectorClient


@pytest.fixture(scope="session")
def server_binary() -> str:
    """The server binary the session's tests use."""
    try:
        return find_server_binary()
    except FileNotFoundError as e:
        pytest.skip(f"uav-env-server not available: {e}")


@pytest.fixture(scope="session")
def server(server_binary: str) -> Iterator[LocalServer]:
    """The session's real server."""
    with LocalServer(server_binary) as s:
        yield s


@pytest.fixture(scope="session")
def address(server: LocalServer) -> str:
    """The session's server address (``host:port``)."""
    return server.address


class ServerRecorder:
    """Wraps a VectorClient's step (step, or step_async + step_wait) and reset to keep what the
    server answered: what a wrapper above the client was given to work from."""

    def __init__(self, client: VectorClient) -> None:
        self.client = client
        self.step_result = None
        self.reset_obs: np.ndarray | None = None
        step, step_wait, reset = client.step, client.step_wait, client.reset

        def recording_step(actions):
            self.step_result = step(actions)
            return self.step_result

        def recording_step_wait():
            self.step_result = step_wait()
            return self.step_result

        def recording_reset(*args, **kwargs):
            obs, active = reset(*args, **kwargs)
            self.reset_obs = np.array(obs)
            return obs, active

        client.step, client.step_wait = recording_step, recording_step_wait  # type: ignore[method-assign]
        client.reset = recording_reset  # type: ignore[method-assign]

    def restarted(self) -> np.ndarray:
        """Arenas the server reset on this step (episode_step 0 after stepping)."""
        n = self.client.num_arenas
        return np.array([self.client.arena_state(i).episode_step == 0 for i in range(n)])
