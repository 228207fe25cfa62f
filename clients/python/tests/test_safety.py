"""What a client sees of the scenario's safety layer: `StepResult.safety_override` on every
transport, each adapter's ``safety_override`` info, the agent view's per-arena flags, and
GetArenaState's `UavState.safety_override` set on exactly the steps the StepResponse flagged."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import uav_env
from uav_env.agents import AgentView, create_shared_session

#: Two UAVs flying head-on at each other across an empty box, under the shield, with the
#: sim's own record of each UAV's flag in the observation (the `daa_active` segment).
HEAD_ON = {
    "uav": {"count": 2},
    "layout": {"type": "circle", "radius": 8, "jitter": 0, "random_rotation": False},
    "safety": {"mode": "shield", "observe": "active"},
}
STEPS = 120
# (shared_memory, stream, doorbell): unary and StepStream with in-message tensors, unary and
# StepStream through shared memory, and the doorbell.
PATHS = [
    (False, False, False),
    (False, True, False),
    (True, False, False),
    (True, True, False),
    (True, False, True),
]


def toward_targets(layout, obs: np.ndarray) -> np.ndarray:
    """Every UAV's action straight at its target ([..., O] observations to [..., 2])."""
    return np.ascontiguousarray(obs[..., layout["target_direction"]][..., :2], dtype=np.float32)


def head_on(address, **kw) -> uav_env.VectorClient:
    return uav_env.VectorClient(address, preset="open", config=HEAD_ON, num_arenas=2, seed=7, **kw)


def flags_along(env: uav_env.VectorClient, check_state: bool = False) -> list[np.ndarray]:
    """`safety_override` of each of STEPS steps flown at the targets, each checked against
    the observations' `daa_active` flags (and, if asked, against GetArenaState)."""
    active = env.layout["daa_active"]
    obs, _ = env.reset()
    seen = []
    for _ in range(STEPS):
        r = env.step(toward_targets(env.layout, obs))
        assert r.safety_override.dtype == bool and r.safety_override.shape == (2, 2)
        np.testing.assert_array_equal(r.safety_override, r.obs[..., active][..., 0] == 1.0)
        if check_state:
            for arena in range(env.num_arenas):
                state = env.arena_state(arena)
                shown = [u.safety_override for u in state.uavs]
                assert shown == r.safety_override[arena].tolist(), arena
        obs = r.obs
        seen.append(r.safety_override)
    return seen


def test_every_transport_carries_the_overrides_and_the_state_shows_them(address):
    with head_on(address, shared_memory=False) as env:
        reference = flags_along(env, check_state=True)
    flagged = sum(bool(f.any()) for f in reference)
    assert 0 < flagged < STEPS, "the shield acts on some steps and not on others"
    for shared, stream, doorbell in PATHS[1:]:
        with head_on(address, shared_memory=shared, stream=stream, doorbell=doorbell) as env:
            assert env.shared_memory_servers == ([address] if shared else [])
            got = flags_along(env)
        for k, (x, y) in enumerate(zip(reference, got, strict=True)):
            np.testing.assert_array_equal(x, y, err_msg=f"{env.transports} step {k}")


def test_without_a_safety_layer_nothing_is_flagged(address):
    with uav_env.VectorClient(address, preset="open", config={"uav": {"count": 2}}) as env:
        obs, _ = env.reset()
        for _ in range(20):
            r = env.step(toward_targets(env.layout, obs))
            assert r.safety_override.shape == (1, 2) and not r.safety_override.any()
            assert not any(u.safety_override for u in env.arena_state(0).uavs)
            obs = r.obs


def test_each_agent_view_sees_its_own_overrides(address):
    with head_on(address, autoreset="same_step", done_mode="respawn") as env:
        obs, _ = env.reset()
        actions, reference = [], []
        for _ in range(STEPS):
            actions.append(toward_targets(env.layout, obs))
            r = env.step(actions[-1])
            reference.append(r.safety_override)
            obs = r.obs
    assert any(f.any() for f in reference)
    with uav_env.connect(address) as conn:
        sid, _ = create_shared_session(conn, preset="open", overrides=HEAD_ON, num_arenas=2, seed=7)
        views = [AgentView(conn, sid, k) for k in range(2)]

        def learner(k: int) -> list[np.ndarray]:
            views[k].reset()
            return [views[k].step(a[:, k]).safety_override for a in actions]

        with ThreadPoolExecutor(2) as pool:
            seen = list(pool.map(learner, range(2)))
        conn.close_session(sid)
    for k in range(2):
        for step, (got, ref) in enumerate(zip(seen[k], reference, strict=True)):
            np.testing.assert_array_equal(got, ref[:, k], err_msg=f"uav {k} step {step}")


def reference(address, num_arenas: int, **modes) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(actions [A, U, 2], safety_override [A, U]) of each of STEPS steps (or up to the end of
    the arenas' episode) of the head-on pair flown at the targets by a VectorClient in
    `modes`."""
    kw = dict(preset="open", config=HEAD_ON, num_arenas=num_arenas, seed=7)
    with uav_env.VectorClient(address, **kw, **modes) as env:
        obs, _ = env.reset()
        actions, flags = [], []
        for _ in range(STEPS):
            actions.append(toward_targets(env.layout, obs))
            r = env.step(actions[-1])
            flags.append(r.safety_override)
            obs = r.obs
            if r.arena_done.all():  # WAIT mode without autoreset: the episode is over
                break
    assert any(f.any() for f in flags)
    return actions, flags


def test_vector_adapters_report_the_override_in_their_infos(address):
    gym = pytest.importorskip("uav_env.gym")
    sb3 = pytest.importorskip("uav_env.sb3")
    actions, flags = reference(address, 2, autoreset="same_step", done_mode="respawn")
    kw = dict(num_arenas=2, preset="open", config=HEAD_ON, seed=7)
    vec = gym.UavVectorEnv(address, autoreset_mode=gym.AutoresetMode.SAME_STEP, **kw)
    venv = sb3.UavVecEnv(address, **kw)
    try:
        vec.reset()
        venv.reset()
        for k, (a, f) in enumerate(zip(actions, flags, strict=True)):
            *_, infos = vec.step(a.reshape(4, 2))
            np.testing.assert_array_equal(infos["safety_override"], f.reshape(4), f"step {k}")
            assert infos["_safety_override"].all()
            venv.step_async(a.reshape(4, 2))
            *_, sb3_infos = venv.step_wait()
            assert [i["safety_override"] for i in sb3_infos] == f.reshape(4).tolist(), k
    finally:
        vec.close()
        venv.close()


def test_single_and_multi_agent_adapters_report_the_override(address):
    gym = pytest.importorskip("uav_env.gym")
    pz = pytest.importorskip("uav_env.pettingzoo")
    actions, flags = reference(address, 1, autoreset="disabled", done_mode="wait")
    env = pz.UavParallelEnv(address, preset="open", config=HEAD_ON, seed=7)
    flagged = 0
    try:
        env.reset()
        for k, (a, f) in enumerate(zip(actions, flags, strict=True)):
            live = {agent: a[0, int(agent.split("_")[1])] for agent in env.agents}
            *_, infos = env.step(live)
            assert sorted(infos) == sorted(live)
            for agent, info in infos.items():
                assert info["safety_override"] == f[0, int(agent.split("_")[1])], (k, agent)
                flagged += info["safety_override"]
        assert not env.agents, "the reference ended the episode on the same step"
    finally:
        env.close()
    assert flagged > 0
    # One UAV flown east from (18, 10) into the wall: the shield turns it away.
    wall = {**HEAD_ON, "uav": {"count": 1}}
    east = np.array([1.0, 0.0], dtype=np.float32)
    with uav_env.VectorClient(address, preset="open", config=wall, seed=3) as ref:
        ref.reset()
        expected = [bool(ref.step(east.reshape(1, 1, 2)).safety_override[0, 0]) for _ in range(40)]
    assert any(expected)
    single = gym.UavEnv(address, preset="open", config=wall, seed=3)
    try:
        single.reset()
        got = [single.step(east)[-1]["safety_override"] for _ in range(40)]
    finally:
        single.close()
    assert got == expected


def test_torchrl_carries_the_override_per_agent(address):
    torch = pytest.importorskip("torch")
    torchrl = pytest.importorskip("uav_env.torchrl")
    actions, flags = reference(address, 2, autoreset="same_step", done_mode="respawn")
    env = torchrl.UavTorchRLEnv(address, num_arenas=2, preset="open", config=HEAD_ON, seed=7)
    try:
        assert ("uav", "safety_override") in env.observation_spec.keys(True)
        td = env.reset()
        assert not td["uav", "safety_override"].any()
        for k, (a, f) in enumerate(zip(actions, flags, strict=True)):
            td["uav", "action"] = torch.from_numpy(a)
            td = env.step(td)["next"]
            got = td["uav", "safety_override"].squeeze(-1).numpy()
            np.testing.assert_array_equal(got, f, err_msg=f"step {k}")
    finally:
        env.close()
