"""Import of the generated ``ar3l.v1`` and ``grpc.health.v1`` stubs (package ``ar3l_pb``), with
a helpful error.

The stubs are not part of this source tree: they are generated from ``proto/ar3l/v1/*.proto``
and ``proto/grpc/health/v1/health.proto`` by ``protoc`` and ``grpc_python_plugin``, either by
the CMake build (into ``build/python``) or by ``pip install clients/python`` (into the wheel).
"""

from __future__ import annotations

_HELP = (
    "the generated AR3L stubs (package 'ar3l_pb') are not importable. Either build the project "
    "(`make build` in the repository) and put its build/python directory on PYTHONPATH, e.g. "
    "`export PYTHONPATH=$PWD/build/python:$PWD/clients/python`, or install the client with "
    "`pip install clients/python` (needs protoc and grpc_python_plugin, Debian packages "
    "protobuf-compiler and protobuf-compiler-grpc)."
)

try:
    from ar3l_pb.grpc_health.v1 import health_pb2 as health_pb2
    from ar3l_pb.grpc_health.v1 import health_pb2_grpc as health_pb2_grpc
    from ar3l_pb.v1 import common_pb2 as common_pb2
    from ar3l_pb.v1 import labeler_service_pb2 as labeler_service_pb2
    from ar3l_pb.v1 import labeler_service_pb2_grpc as labeler_service_pb2_grpc
    from ar3l_pb.v1 import reward_service_pb2 as reward_service_pb2
    from ar3l_pb.v1 import reward_service_pb2_grpc as reward_service_pb2_grpc
except ModuleNotFoundError as error:  # pragma: no cover - exercised by users without stubs
    if error.name is not None and (error.name == "ar3l_pb" or error.name.startswith("ar3l_pb.")):
        raise ModuleNotFoundError(f"ar3l: {_HELP}", name=error.name) from error
    raise

__all__ = [
    "common_pb2",
    "health_pb2",
    "health_pb2_grpc",
    "labeler_service_pb2",
    "labeler_service_pb2_grpc",
    "reward_service_pb2",
    "reward_service_pb2_grpc",
]
