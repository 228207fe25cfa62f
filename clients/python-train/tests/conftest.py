"""Shared fixtures: ONE real `uav-env-server` per test session, started the way the client's
own tests start theirs (`uav_env.testing`)."""

from uav_env.testing import address, server, server_binary  # noqa: F401
