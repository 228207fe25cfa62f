"""Generated protobuf and gRPC modules of the uav_env.v1 API.

The modules live in `uav_env/v1/` below this package (mirroring the proto include layout) and
are produced by tools/gen_stubs.py; they are re-exported here under their plain names.
"""

from .uav_env.v1 import geometry_pb2, spec_pb2, tensor_pb2, uav_env_pb2, uav_env_pb2_grpc

__all__ = ["geometry_pb2", "spec_pb2", "tensor_pb2", "uav_env_pb2", "uav_env_pb2_grpc"]
