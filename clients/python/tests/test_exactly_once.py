"""Exactly-once Steps: a Step whose response was lost after the server applied it (the client
saw DEADLINE_EXCEEDED) is sent again with the step index it advances from, and the session
steps once, on every path (unary, StepStream, doorbell)."""

from __future__ import annotations

import pytest

import uav_env
from uav_env.connection import Connection
from uav_env.errors import DeadlineExceeded
from uav_env.shm import Doorbell
from uav_env.stepstream import StepStream

from .conftest import SHORT_EPISODES, random_actions
from .test_vector import assert_same_result, rollout

# (stream, doorbell, the call whose first Step response is lost)
PATHS = [
    (False, False, (Connection, "call")),
    (True, False, (StepStream, "receive")),
    (False, True, (Doorbell, "receive")),
]
IDS = ["unary", "stream", "doorbell"]


def lose_one_response(monkeypatch: pytest.MonkeyPatch, cls: type, method: str) -> list:
    """Makes the next Step through `cls.method` reach the server (which applies it) and then
    raise DeadlineExceeded, as if the response came too late; returns the lost responses."""
    original = getattr(cls, method)
    lost: list = []

    def late(self, *args, **kwargs):
        response = original(self, *args, **kwargs)
        is_step = cls is not Connection or args[0] == "Step"
        if is_step and not lost:
            lost.append(response)
            raise DeadlineExceeded(message="injected: the Step's response came too late")
        return response

    monkeypatch.setattr(cls, method, late)
    return lost


@pytest.mark.parametrize(("stream", "doorbell", "loses"), PATHS, ids=IDS)
def test_a_step_whose_response_was_lost_is_retried_and_applied_once(
    address, monkeypatch, stream, doorbell, loses
):
    actions = random_actions(6, (2, 4, 2), seed=9)
    kw = dict(config=SHORT_EPISODES, num_arenas=2, seed=4, done_mode="respawn")
    with uav_env.VectorClient(address, shared_memory=False, **kw) as plain:
        _, expected = rollout(plain, actions)
    with uav_env.VectorClient(
        address, stream=stream, doorbell=doorbell, shared_memory=doorbell, **kw
    ) as env:
        assert env.transports == ["doorbell" if doorbell else "stream" if stream else "unary"]
        env.reset()
        got = [env.step(a) for a in actions[:2]]
        lost = lose_one_response(monkeypatch, *loses)
        got.append(env.step(actions[2]))
        assert len(lost) == 1 and lost[0].step_index == 3, "no response was lost"
        monkeypatch.undo()
        got += [env.step(a) for a in actions[3:]]
        shard = env._shards[0]
        state = shard.connection.arena_state(shard.session_id, 0)
        assert state.step_index == len(actions), "the retry doubled or skipped a step"
    for x, y in zip(expected, got, strict=True):
        assert_same_result(x, y)


def test_without_retries_the_lost_step_raises(address, monkeypatch):
    with (
        Connection(address, max_retries=0) as connection,
        uav_env.VectorClient(connection, shared_memory=False, num_arenas=1, seed=2) as env,
    ):
        env.reset()
        lose_one_response(monkeypatch, Connection, "call")
        with pytest.raises(DeadlineExceeded, match="injected"):
            env.step(random_actions(1, (1, 4, 2))[0])


def test_a_server_without_exactly_once_steps_is_never_sent_a_step_twice(address, monkeypatch):
    with uav_env.VectorClient(address, shared_memory=False, num_arenas=1, seed=2) as env:
        env.reset()
        shard = env._shards[0]
        # As an older server answers GetServerInfo: it would ignore the index and step again.
        monkeypatch.setattr(shard.transport, "_capabilities", lambda: frozenset({"step_stream"}))
        lose_one_response(monkeypatch, Connection, "call")
        with pytest.raises(DeadlineExceeded, match="injected"):
            env.step(random_actions(1, (1, 4, 2))[0])
        monkeypatch.undo()
        assert shard.connection.arena_state(shard.session_id, 0).step_index == 1
        assert not shard.transport.applies_steps_once()
