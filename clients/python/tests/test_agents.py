"""Independent learners: agent views of one session, the barrier, and `--independent` training."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import uav_env
from uav_env import VectorClient
from uav_env._proto import uav_env_pb2
from uav_env.agents import AgentView, create_shared_session
from uav_env.errors import DeadlineExceeded, FailedPrecondition

from .conftest import random_actions

PAIR = {"uav": {"count": 2}}


def test_learners_see_exactly_their_slice_of_the_batched_session(address):
    arenas, seed, steps = 3, 21, 40
    with VectorClient(
        address, num_arenas=arenas, seed=seed, autoreset="same_step", done_mode="respawn"
    ) as batched:
        u, d = batched.uavs_per_arena, batched.act_dim
        actions = random_actions(steps, (arenas, u, d), seed=4)
        first, _ = batched.reset()
        reference = [batched.step(a) for a in actions]

    with uav_env.connect(address) as conn:
        sid, spec = create_shared_session(conn, num_arenas=arenas, seed=seed)
        views = [AgentView(conn, sid, k) for k in range(spec.uavs_per_arena)]

        def learner(k: int):
            view = views[k]
            obs, _ = view.reset()
            seen = [obs]
            for a in actions:
                seen.append(view.step(a[:, k]))
            return seen

        with ThreadPoolExecutor(len(views)) as pool:
            results = list(pool.map(learner, range(len(views))))
        conn.close_session(sid)
    for k, seen in enumerate(results):
        np.testing.assert_array_equal(seen[0], first[:, k])
        for r, ref in zip(seen[1:], reference, strict=True):
            np.testing.assert_array_equal(r.obs, ref.obs[:, k])
            np.testing.assert_array_equal(r.reward, ref.reward[:, k])
            np.testing.assert_array_equal(r.terminated | r.truncated, ref.terminated[:, k]
                                          | ref.truncated[:, k])  # fmt: skip
            mine = [(e.arena, e.terminated) for e in ref.episode_ends if e.uav == k]
            assert [(e.arena, e.terminated) for e in r.episode_ends] == mine
            assert r.hovered == ()


def test_a_silent_learner_gets_the_others_a_clear_deadline_error(address):
    with uav_env.connect(address) as conn:
        sid, _ = create_shared_session(
            conn, preset="open", overrides=PAIR, barrier_timeout_s=0.3, on_missing="fail"
        )
        a, b = AgentView(conn, sid, 0), AgentView(conn, sid, 1)
        started = time.monotonic()
        with pytest.raises(DeadlineExceeded, match=r"uav \[1\]"):
            a.reset()
        assert time.monotonic() - started < 10
        # Plain stepping is refused while learners are attached.
        with pytest.raises(FailedPrecondition, match="AttachAgent"):
            conn.call("Reset", uav_env_pb2.ResetRequest(session_id=sid))
        b.detach()
        obs, _ = a.reset()  # b left: the round no longer waits for it
        r = a.step(np.zeros((1, 2), np.float32))
        assert r.hovered == (1,) and obs.shape == (1, a.spec.obs_dim)
        conn.close_session(sid)


def test_under_hover_the_others_go_on_without_a_vanished_learner(address):
    with uav_env.connect(address) as conn:
        sid, _ = create_shared_session(
            conn, preset="open", overrides=PAIR, barrier_timeout_s=0.3, on_missing="hover"
        )
        a, b = AgentView(conn, sid, 0), AgentView(conn, sid, 1)
        t = threading.Thread(target=b.reset)
        t.start()
        a.reset()
        t.join()
        # b vanishes: a's first step waits out the deadline, then b's UAV hovers.
        hovered = [a.step(np.ones((1, 2), np.float32)).hovered for _ in range(5)]
        assert hovered == [(1,)] * 5
        conn.close_session(sid)
