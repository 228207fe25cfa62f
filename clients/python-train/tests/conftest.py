"""Shared fixtures: ONE real `uav-env-server` per test session (started through the client's
`LocalServer`, the same way the client's own tests start theirs)."""

from __future__ import annotations

import pytest
import uav_env
from uav_env.server import find_server_binary


@pytest.fixture(scope="session")
def server_binary():
    try:
        return find_server_binary()
    except FileNotFoundError as e:
        pytest.skip(f"uav-env-server not available: {e}")


@pytest.fixture(scope="session")
def server(server_binary):
    """The session's real server (release build when present, else debug, or UAV_ENV_SERVER)."""
    with uav_env.LocalServer(server_binary) as s:
        yield s


@pytest.fixture(scope="session")
def address(server) -> str:
    return server.address
