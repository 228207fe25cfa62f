"""`ClientOptions`: every VectorClient option reaches the servers through every adapter, and
the adapters' own keyword arguments still work next to it."""

from __future__ import annotations

import numpy as np
import pytest

from uav_env.gym import UavEnv
from uav_env.infos import end_info
from uav_env.options import ClientOptions
from uav_env.results import EpisodeEnd

ONE_UAV = {"uav": {"count": 1}}


def test_merge_takes_what_the_caller_named_and_rejects_unknown_names():
    base = ClientOptions(address="a:1", seed=5, doorbell=False, num_arenas=3)
    merged = ClientOptions.merge(base, None, num_arenas=4, stream=True)
    assert merged == ClientOptions(address="a:1", seed=5, doorbell=False, num_arenas=4, stream=True)
    # Named, even at the default value: it wins.
    assert ClientOptions.merge(base, "b:2", seed=0).seed == 0
    assert ClientOptions.merge(base, "b:2").address == "b:2"
    assert ClientOptions.merge(None, None, seed=2) == ClientOptions(seed=2)
    with pytest.raises(TypeError, match=r"unknown client option\(s\) sead, tokn;.*seed"):
        ClientOptions.merge(None, None, sead=1, tokn="x")


#: (the framework the adapter needs, its module, its class): the adapters whose framework is not
#: installed (each is an optional extra of the client) are skipped.
ADAPTERS = {
    "sb3": ("stable_baselines3", "uav_env.sb3", "UavVecEnv"),
    "gym-vector": ("gymnasium", "uav_env.gym", "UavVectorEnv"),
    "pettingzoo": ("pettingzoo", "uav_env.pettingzoo", "UavParallelEnv"),
    "torchrl": ("torchrl", "uav_env.torchrl", "UavTorchRLEnv"),
}


def adapter(name: str):
    framework, module, cls = ADAPTERS[name]
    pytest.importorskip(framework)
    return getattr(pytest.importorskip(module), cls)


@pytest.mark.parametrize("name", ADAPTERS)
@pytest.mark.parametrize(
    ("shared_memory", "doorbell", "stream", "expected"),
    [(False, True, False, "unary"), (True, False, True, "stream"), (True, True, False, "doorbell")],
)
def test_every_adapter_passes_the_whole_options_to_the_client(
    address, name, shared_memory, doorbell, stream, expected
):
    options = ClientOptions(
        address=address, shared_memory=shared_memory, doorbell=doorbell, stream=stream, seed=3
    )
    env = adapter(name)(options=options)
    try:
        assert env.client.transports == [expected]
        assert env.client.shared_memory_servers == ([address] if shared_memory else [])
        assert env.client.seed == 3
    finally:
        env.close()


def test_the_one_uav_env_takes_options_and_keeps_its_one_arena(address):
    env = UavEnv(options=ClientOptions(address=address, config=ONE_UAV, shared_memory=False))
    try:
        assert env.client.transports == ["unary"] and env.client.shared_memory_servers == []
        obs, _ = env.reset(seed=1)
        assert obs.shape == env.observation_space.shape
    finally:
        env.close()
    with pytest.raises(ValueError, match="one arena"):
        UavEnv(options=ClientOptions(address=address, num_arenas=2))


@pytest.mark.parametrize("name", ADAPTERS)
def test_every_client_option_is_a_keyword_of_every_adapter(address, name):
    """The adapter's keywords win over `options`, including options that were once only
    reachable through `ClientOptions` (shared memory, doorbell)."""
    env = adapter(name)(
        address,
        seed=4,
        shared_memory=False,
        options=ClientOptions(seed=9, shared_memory=True, doorbell=True),
    )
    try:
        assert env.client.seed == 4
        assert env.client.transports == ["unary"] and env.client.shared_memory_servers == []
    finally:
        env.close()
    with pytest.raises(TypeError, match="unknown client option"):
        adapter(name)(address, sead=4)


def test_keyword_arguments_override_options(address):
    env = adapter("sb3")(num_arenas=2, options=ClientOptions(address=address, num_arenas=5))
    try:
        assert env.client.num_arenas == 2
    finally:
        env.close()


def test_end_info_styles():
    end = EpisodeEnd(
        arena=1,
        uav=2,
        terminated=False,
        truncated=True,
        final_observation=np.ones(3, np.float32),
        metrics={"length": 4},
    )
    sb3 = end_info(end, "sb3")
    assert sb3["TimeLimit.truncated"] is True and sb3["metrics"] == {"length": 4}
    assert np.array_equal(sb3["terminal_observation"], end.final_observation)
    final = end_info(end, "final")
    assert final["final_info"] == {"metrics": {"length": 4}} and "final_obs" in final
    assert end_info(end, "metrics") == {"metrics": {"length": 4}}
