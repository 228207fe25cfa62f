"""VectorClient: determinism, autoreset semantics step by step, masks and seeds, streaming,
and several servers presenting one batch."""

from __future__ import annotations

import numpy as np
import pytest

import uav_env
from uav_env import errors

from .conftest import SHORT_EPISODES, random_actions

FIELDS = (
    "obs",
    "reward",
    "terminated",
    "truncated",
    "active",
    "episode_start",
    "arena_done",
    "safety_override",
)


def assert_same_result(a: uav_env.StepResult, b: uav_env.StepResult) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert len(a.episode_ends) == len(b.episode_ends)
    for e, f in zip(a.episode_ends, b.episode_ends, strict=True):
        assert (e.arena, e.uav, e.terminated, e.truncated) == (
            f.arena,
            f.uav,
            f.terminated,
            f.truncated,
        )
        assert e.final_observation.tobytes() == f.final_observation.tobytes()
        assert e.metrics == f.metrics


def rollout(env: uav_env.VectorClient, actions: np.ndarray) -> tuple[np.ndarray, list]:
    obs, _ = env.reset()
    return obs, [env.step(a) for a in actions]


# -- shapes and basics --------------------------------------------------------------------------


def test_shapes_dtypes_and_read_only_arrays(address):
    with uav_env.VectorClient(address, num_arenas=3, seed=1) as env:
        a, u, o, d = env.num_arenas, env.uavs_per_arena, env.obs_dim, env.act_dim
        assert (a, u, d) == (3, 4, 2)
        assert env.spec.num_arenas == 3
        obs, active = env.reset()
        assert obs.shape == (a, u, o) and obs.dtype == np.float32
        assert active.shape == (a, u) and active.dtype == np.bool_ and active.all()
        r = env.step(np.zeros((a, u, d), np.float32))
        assert r.obs.shape == (a, u, o) and r.obs.dtype == np.float32
        assert r.reward.shape == (a, u) and r.reward.dtype == np.float32
        for name in ("terminated", "truncated", "active", "episode_start"):
            flag = getattr(r, name)
            assert flag.shape == (a, u) and flag.dtype == np.bool_, name
        assert r.arena_done.shape == (a,) and r.arena_done.dtype == np.bool_
        assert not r.obs.flags.writeable  # views of the received bytes, or copies out of shm
        assert np.isfinite(r.obs).all()


def test_config_from_files_and_preset_key(address, tmp_path):
    (tmp_path / "s.toml").write_text('preset = "swarm-16"\nmax_steps = 50\n')
    (tmp_path / "s.json").write_text('{"preset": "open", "max_steps": 60}')
    with uav_env.VectorClient(address, config=tmp_path / "s.toml") as env:
        assert env.uavs_per_arena == 16 and env.spec.max_episode_steps == 50
        assert env.spec.preset == "swarm-16"
    with uav_env.VectorClient(address, config=str(tmp_path / "s.json")) as env:
        assert env.spec.preset == "open" and env.spec.max_episode_steps == 60
    with uav_env.VectorClient(address, config='{"max_steps": 70}') as env:
        assert env.spec.preset == "paper-crossing" and env.spec.max_episode_steps == 70


# -- determinism --------------------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["paper-crossing", "dynamic"])
def test_same_seed_gives_identical_arrays(address, preset):
    actions = random_actions(40, (2, 4, 2), seed=3)
    kwargs = dict(preset=preset, num_arenas=2, seed=42, autoreset="same_step", done_mode="respawn")
    with uav_env.VectorClient(address, **kwargs) as a, uav_env.VectorClient(address, **kwargs) as b:
        obs_a, steps_a = rollout(a, actions)
        obs_b, steps_b = rollout(b, actions)
    assert obs_a.tobytes() == obs_b.tobytes()
    for x, y in zip(steps_a, steps_b, strict=True):
        assert_same_result(x, y)


def test_different_seeds_differ_and_arena_i_gets_seed_plus_i(address):
    with uav_env.VectorClient(address, preset="dense-static", num_arenas=2, seed=10) as a:
        obs_a, _ = a.reset()
    with uav_env.VectorClient(address, preset="dense-static", num_arenas=1, seed=11) as b:
        obs_b, _ = b.reset()
    assert obs_a[0].tobytes() != obs_a[1].tobytes()
    assert obs_a[1].tobytes() == obs_b[0].tobytes()


def test_reset_seeds_restart_an_arenas_stream(address):
    with uav_env.VectorClient(address, preset="dense-static", num_arenas=2, seed=0) as env:
        first, _ = env.reset(seeds={1: 99})
        env.reset()
        again, _ = env.reset(seeds=[None, 99])
        assert first[1].tobytes() == again[1].tobytes()
        same_int, _ = env.reset(seeds=98)  # arena i gets 98 + i
        assert same_int[1].tobytes() == first[1].tobytes()


def test_masked_reset_leaves_other_arenas(address):
    with uav_env.VectorClient(address, num_arenas=2, seed=4) as env:
        env.reset()
        moved = env.step(random_actions(1, (2, 4, 2))[0]).obs
        obs, active = env.reset(mask=[True, False])
        assert obs[1].tobytes() == moved[1].tobytes()
        assert obs[0].tobytes() != moved[0].tobytes()
        assert active.all()
        with pytest.raises(errors.InvalidArgument, match="not selected"):
            env.reset(mask=[True, False], seeds={1: 3})
        with pytest.raises(errors.InvalidArgument, match="arena_mask"):
            env.reset(mask=[True])


# -- autoreset semantics, step by step ------------------------------------------------------------

HOVER = np.zeros((2, 4, 2), np.float32)  # zero actions: nobody moves, episodes hit the step limit


def test_same_step_respawn(address):
    kwargs = dict(config=SHORT_EPISODES, num_arenas=2, seed=5, autoreset="same_step")
    with uav_env.VectorClient(address, done_mode="respawn", **kwargs) as env:
        env.reset()
        for _ in range(3):
            r = env.step(HOVER)
            assert r.active.all() and not r.terminated.any() and not r.truncated.any()
            assert not r.episode_start.any() and not r.episode_ends
        previous = r.obs
        r = env.step(HOVER)  # step 4: every UAV truncated and respawned within this step
        assert r.truncated.all() and not r.terminated.any()
        assert r.episode_start.all() and r.active.all() and not r.arena_done.any()
        assert [(e.arena, e.uav) for e in r.episode_ends] == [
            (a, u) for a in (0, 1) for u in range(4)
        ]
        for e in r.episode_ends:
            assert e.truncated and not e.terminated and e.metrics["length"] == 4
            # hovering: the final observation is the previous one; the returned row is new
            np.testing.assert_array_equal(e.final_observation, previous[e.arena, e.uav])
        assert not np.array_equal(r.obs, previous)
        r = env.step(HOVER)
        assert r.active.all() and not r.episode_start.any() and not r.truncated.any()


def test_next_step_respawn(address):
    kwargs = dict(config=SHORT_EPISODES, num_arenas=2, seed=5, autoreset="next_step")
    with uav_env.VectorClient(address, done_mode="respawn", **kwargs) as env:
        env.reset()
        for _ in range(3):
            env.step(HOVER)
        r = env.step(HOVER)  # step 4: the ended episode's final observation is returned
        assert r.truncated.all() and not r.episode_start.any() and r.active.all()
        for e in r.episode_ends:
            np.testing.assert_array_equal(e.final_observation, r.obs[e.arena, e.uav])
        final = r.obs
        r = env.step(np.ones_like(HOVER))  # step 5: the reset step; actions ignored
        assert not r.active.any() and r.episode_start.all()
        assert not r.terminated.any() and not r.truncated.any() and not r.episode_ends
        assert (r.reward == 0).all()
        assert not np.array_equal(r.obs, final)
        r = env.step(HOVER)
        assert r.active.all() and not r.episode_start.any()


def test_disabled_wait_needs_explicit_reset(address):
    kwargs = dict(config=SHORT_EPISODES, num_arenas=2, seed=5, autoreset="disabled")
    with uav_env.VectorClient(address, done_mode="wait", **kwargs) as env:
        env.reset()
        for _ in range(3):
            assert not env.step(HOVER).arena_done.any()
        r = env.step(HOVER)
        assert r.truncated.all() and r.arena_done.all() and not r.episode_start.any()
        with pytest.raises(errors.FailedPrecondition):
            env.step(HOVER)
        env.reset(mask=[True, False])
        with pytest.raises(errors.FailedPrecondition):
            env.step(HOVER)  # arena 1 still waits for its reset
        env.reset(mask=[False, True])
        r = env.step(HOVER)
        assert r.active.all() and not r.arena_done.any()


def test_same_step_wait_resets_the_whole_arena(address):
    kwargs = dict(config=SHORT_EPISODES, num_arenas=2, seed=5, autoreset="same_step")
    with uav_env.VectorClient(address, done_mode="wait", **kwargs) as env:
        env.reset()
        for _ in range(3):
            env.step(HOVER)
        r = env.step(HOVER)
        assert r.arena_done.all() and r.truncated.all() and r.episode_start.all()
        assert len(r.episode_ends) == 8


def test_wait_mode_removes_a_done_uav(address):
    """UAV 0 flies away from its target into the wall; the others hover until the limit."""
    config = {"max_steps": 60}
    with uav_env.VectorClient(
        address, config=config, done_mode="wait", autoreset="disabled"
    ) as env:
        obs, _ = env.reset()
        away = env.layout["target_direction"]
        ended_at = None
        for t in range(1, 61):
            actions = np.zeros((1, 4, 2), np.float32)
            actions[0, 0] = -obs[0, 0, away]
            r = env.step(actions)
            if ended_at is None and (r.terminated[0, 0] or r.truncated[0, 0]):
                ended_at, final = t, r.obs[0, 0].copy()
                assert r.terminated[0, 0] and r.episode_ends[0].metrics["collided"]
            elif ended_at is not None:
                assert not r.active[0, 0] and r.reward[0, 0] == 0
                assert not r.terminated[0, 0] and not r.truncated[0, 0]
                np.testing.assert_array_equal(r.obs[0, 0], final)  # keeps its final observation
            if r.arena_done[0]:
                break
            obs = r.obs
        assert ended_at is not None and ended_at < t == 60
        assert r.truncated[0, 1:].all()


# -- transports and servers ---------------------------------------------------------------------


def test_stream_equals_unary(address):
    actions = random_actions(30, (3, 4, 2), seed=8)
    kwargs = dict(config=SHORT_EPISODES, num_arenas=3, seed=9, done_mode="respawn")
    with uav_env.VectorClient(address, **kwargs) as unary:
        _, expected = rollout(unary, actions)
    with uav_env.VectorClient(address, stream=True, **kwargs) as streamed:
        _, got = rollout(streamed, actions)
    for x, y in zip(expected, got, strict=True):
        assert_same_result(x, y)


def test_stream_recovers_after_an_error(address):
    with uav_env.VectorClient(address, stream=True) as env:
        env.reset()
        bad = np.zeros((1, 4, 2), np.float32)
        bad[0, 0, 0] = np.inf
        with pytest.raises(errors.InvalidArgument):
            env.step(bad)
        r = env.step(np.zeros((1, 4, 2), np.float32))
        assert r.active.all()


@pytest.mark.parametrize("stream", [False, True])
def test_two_pipelined_half_batches_equal_stepping_each_alone(address, stream):
    # Two clients stepped EnvPool-style (one's step in flight while the other's result is
    # read) give the bytes each gives stepped on its own.
    actions = random_actions(20, (2, 3, 4, 2), seed=21)
    kw = dict(config=SHORT_EPISODES, num_arenas=3, done_mode="respawn")
    alone = []
    for half in range(2):
        with uav_env.VectorClient(address, seed=40 + half, **kw) as env:
            alone.append(rollout(env, actions[:, half])[1])
    with (
        uav_env.VectorClient(address, seed=40, stream=stream, **kw) as a,
        uav_env.VectorClient(address, seed=41, stream=stream, **kw) as b,
    ):
        a.reset(), b.reset()
        got: list[list] = [[], []]
        a.step_async(actions[0, 0])
        for t in range(len(actions)):
            b.step_async(actions[t, 1])
            got[0].append(a.step_wait())
            if t + 1 < len(actions):
                a.step_async(actions[t + 1, 0])
            got[1].append(b.step_wait())
    for expected, pipelined in zip(alone, got, strict=True):
        for x, y in zip(expected, pipelined, strict=True):
            assert_same_result(x, y)


@pytest.mark.parametrize("stream", [False, True])
def test_step_async_misuse_and_errors(address, stream):
    with uav_env.VectorClient(address, stream=stream) as env:
        env.reset()
        zeros = np.zeros((1, 4, 2), np.float32)
        with pytest.raises(errors.UavEnvError, match="no step_async"):
            env.step_wait()
        with pytest.raises(errors.InvalidArgument, match=r"expected \[A=1, U=4, act_dim=2\]"):
            env.step_async(np.zeros((2, 4, 2), np.float32))
        env.step_async(zeros)
        for call in (lambda: env.step_async(zeros), lambda: env.step(zeros), env.reset):
            with pytest.raises(errors.UavEnvError, match="pending") as e:
                call()
            assert e.value.code.name == "FAILED_PRECONDITION"
        assert env.step_wait().active.all()
        bad = zeros.copy()
        bad[0, 1, 1] = np.nan
        env.step_async(bad)  # the server rejects it: the error comes with the result
        with pytest.raises(errors.InvalidArgument, match="actions"):
            env.step_wait()
        assert env.step(zeros).active.all()


@pytest.fixture(scope="module")
def second_server(server_binary):
    with uav_env.LocalServer(server_binary) as s:
        yield s


def test_arena_split():
    from uav_env.vector import split_arenas

    assert split_arenas(5, 2) == [3, 2]
    assert split_arenas(7, 3) == [3, 2, 2]
    assert split_arenas(1, 2) == [1, 0]


@pytest.mark.parametrize("stream", [False, True])
def test_two_servers_equal_one_server(address, second_server, stream):
    actions = random_actions(25, (5, 4, 2), seed=12)
    kwargs = dict(
        preset="dynamic", config={"max_steps": 10}, num_arenas=5, seed=11, done_mode="respawn"
    )
    with uav_env.VectorClient(address, **kwargs) as one:
        obs_one, steps_one = rollout(one, actions)
    with uav_env.VectorClient([address, second_server.address], stream=stream, **kwargs) as two:
        assert two.arena_offsets == [0, 3]
        assert [c.address for c in two.connections] == [address, second_server.address]
        assert two.connections[1].get_spec(two.session_ids[1]).seed == 14
        assert two.spec.num_arenas == 5
        obs_two, steps_two = rollout(two, actions)
        ended = {e.arena for s in steps_two for e in s.episode_ends}
        assert ended & {3, 4}, "episode_ends carry global arena indices"
        state = two.arena_state(4)
        assert state.arena == 4 and len(state.uavs) == 4
    assert obs_one.tobytes() == obs_two.tobytes()
    for x, y in zip(steps_one, steps_two, strict=True):
        assert_same_result(x, y)


def test_more_servers_than_arenas(address, second_server):
    with uav_env.VectorClient([address, second_server.address], num_arenas=1) as env:
        assert len(env.session_ids) == 1
        env.reset()
        env.step(np.zeros((1, 4, 2), np.float32))


def test_close_closes_sessions(connection):
    before = len(connection.list_sessions())
    env = uav_env.VectorClient(connection, num_arenas=2)
    env.close()
    env.close()  # idempotent
    assert len(connection.list_sessions()) == before
    with pytest.raises(errors.UavEnvError):
        env.reset()
