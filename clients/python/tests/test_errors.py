"""gRPC failures surface as UavEnvError subclasses with the server's message."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

import uav_env
from uav_env import errors
from uav_env._proto import tensor_pb2, uav_env_pb2


class FakeRpcError(grpc.RpcError):
    def __init__(self, code: grpc.StatusCode, details: str = "") -> None:
        self._code, self._details = code, details

    def code(self):
        return self._code

    def details(self):
        return self._details


@pytest.mark.parametrize(
    ("code", "cls"),
    [
        (grpc.StatusCode.NOT_FOUND, errors.NotFound),
        (grpc.StatusCode.INVALID_ARGUMENT, errors.InvalidArgument),
        (grpc.StatusCode.RESOURCE_EXHAUSTED, errors.ResourceExhausted),
        (grpc.StatusCode.UNAVAILABLE, errors.ServerUnavailable),
        (grpc.StatusCode.DEADLINE_EXCEEDED, errors.DeadlineExceeded),
        (grpc.StatusCode.FAILED_PRECONDITION, errors.FailedPrecondition),
        (grpc.StatusCode.INTERNAL, errors.UavEnvError),
    ],
)
def test_every_code_maps_to_its_class(code, cls):
    e = errors.from_rpc_error(FakeRpcError(code, "what went wrong"))
    assert type(e) is cls
    assert isinstance(e, errors.UavEnvError)
    assert e.code == code
    assert e.message == "what went wrong"
    assert "what went wrong" in str(e)


def test_bad_action_shape_names_the_expected_shape(address):
    with uav_env.VectorClient(address, num_arenas=2) as env:
        env.reset()
        with pytest.raises(errors.InvalidArgument, match=r"expected \[A=2, U=4, act_dim=2\]"):
            env.step(np.zeros((2, 4, 3), np.float32))


def test_server_rejects_bad_action_shape_with_expected_shape(address, connection):
    """The server's own check (bypassing the client's) maps to InvalidArgument too."""
    with uav_env.VectorClient(connection, num_arenas=2) as env:
        env.reset()
        bad = np.zeros((2, 4, 3), np.float32)
        request = uav_env_pb2.StepRequest(
            session_id=env.session_ids[0],
            actions=tensor_pb2.Tensor(
                dtype=tensor_pb2.DTYPE_FLOAT32, shape=bad.shape, data=bad.tobytes()
            ),
        )
        with pytest.raises(errors.InvalidArgument) as info:
            connection.call("Step", request)
        message = info.value.message
        assert "actions.shape" in message
        assert "expected [A=2, U=4, act_dim=2]" in message, message


def test_non_finite_action_is_invalid(address):
    with uav_env.VectorClient(address) as env:
        env.reset()
        actions = np.zeros((1, 4, 2), np.float32)
        actions[0, 1, 0] = np.nan
        with pytest.raises(errors.InvalidArgument, match="actions"):
            env.step(actions)


def test_unknown_session_is_not_found(connection):
    with pytest.raises(errors.NotFound):
        connection.get_spec("0" * 32)
    with pytest.raises(errors.NotFound):
        connection.call("Reset", uav_env_pb2.ResetRequest(session_id="0" * 32))


def test_closed_session_is_not_found(address):
    env = uav_env.VectorClient(address)
    env.reset()
    connection, session_id = env.connections[0], env.session_ids[0]
    connection.close_session(session_id)
    with pytest.raises(errors.NotFound):
        env.step(np.zeros((1, 4, 2), np.float32))
    env.close()


def test_step_before_reset_is_failed_precondition(address):
    with uav_env.VectorClient(address) as env:
        with pytest.raises(errors.FailedPrecondition):
            env.step(np.zeros((1, 4, 2), np.float32))


def test_unknown_preset_and_bad_config_are_invalid(address):
    with pytest.raises(errors.InvalidArgument, match="preset"):
        uav_env.VectorClient(address, preset="moon")
    with pytest.raises(errors.InvalidArgument, match=r"uav\.radius"):
        uav_env.VectorClient(address, config={"uav": {"radius": -1.0}})
    with pytest.raises(errors.InvalidArgument, match="nonsense"):
        uav_env.VectorClient(address, config={"nonsense": 1})


def test_too_many_arenas_is_resource_exhausted(address, connection):
    limit = connection.server_info().limits.max_arenas_per_session
    with pytest.raises(errors.ResourceExhausted):
        uav_env.VectorClient(address, num_arenas=limit + 1)
