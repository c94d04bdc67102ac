"""The client's argument normalisation (ar3l/_normalize.py, frames.py) and the generated
grpc.health.v1 stubs, without a server."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

import ar3l
from ar3l import _normalize
from ar3l._proto import health_pb2, health_pb2_grpc
from ar3l.client import _label_chunks
from ar3l.frames import checked_frames, frame_wire_bytes

FRAME = np.zeros((4, 5, 3), dtype=np.uint8)


def expect_invalid(message: str, function, *args, **kwargs) -> None:
    with pytest.raises(ar3l.AR3LError) as raised:
        function(*args, **kwargs)
    assert raised.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert raised.value.message == message


def test_steps_fast_path_equals_the_general_one() -> None:
    for steps in (np.arange(3, dtype=np.int64), np.arange(3, dtype=np.uint16), [0, 1, 2]):
        assert _normalize.steps_list(steps, 3) == [0, 1, 2]
        assert all(type(s) is int for s in _normalize.steps_list(steps, 3))
    expect_invalid("steps[1]: -4 is not a valid step (0..2^64-1)",
                   _normalize.steps_list, np.array([0, -4, -1]), 3)
    expect_invalid("steps[1]: -4 is not a valid step (0..2^64-1)",
                   _normalize.steps_list, [0, -4, -1], 3)
    expect_invalid("steps: 2 values for 3 frames", _normalize.steps_list, np.arange(2), 3)
    expect_invalid("steps: 2 values for 3 frames", _normalize.steps_list, [0, 1], 3)
    expect_invalid("steps: required (the index of each frame within its episode)",
                   _normalize.steps_list, None, 3)
    assert _normalize.steps_list(7, 2) == [7, 7]
    assert _normalize.steps_list(2.0, 1) == [2]


def test_ids_and_floats() -> None:
    assert _normalize.ids(None, None, 2) == (["0", "1"], ["", ""])
    assert _normalize.ids([3, "b"], "e", 2) == (["3", "b"], ["e", "e"])
    expect_invalid("env_ids[1]: expected a str (or int) id, got bool", _normalize.ids,
                   ["a", True], None, 2)
    expect_invalid("episode_ids: expected a value or a sequence, got object", _normalize.ids,
                   None, object(), 2)
    assert _normalize.optional_floats([1, None], 2, "ground_truth") == [1.0, None]
    expect_invalid("env_rewards[0]: expected a float or None, got True",
                   _normalize.optional_floats, [True], 1, "env_rewards")


def test_build_observations_uses_the_shared_checks() -> None:
    observations = ar3l.build_observations(
        np.stack([FRAME, FRAME]), steps=np.array([5, 6]), ground_truth=[0.5, None]
    )
    assert [(o.env_id, o.episode_id, o.step) for o in observations] == [("0", "", 5), ("1", "", 6)]
    assert observations[0].HasField("ground_truth") and not observations[1].HasField(
        "ground_truth"
    )
    assert observations[0].frame == ar3l.to_image(FRAME)
    expect_invalid("steps[0]: -1 is not a valid step (0..2^64-1)", ar3l.build_observations,
                   [FRAME], steps=np.array([-1]))


def test_checked_frames_and_wire_bytes() -> None:
    batch = np.stack([FRAME, FRAME])
    items, sizes = checked_frames(batch)
    assert items is batch and sizes == [60, 60]
    expect_invalid("frames: expected a uint8 (N, H, W, 3) RGB batch, got dtype float32 shape "
                   "(2, 4, 5, 3)", checked_frames, batch.astype(np.float32))
    png = b"\x89PNG\r\n\x1a\n" + b"rest"
    items, sizes = checked_frames([FRAME, png, ar3l.to_image(png)])
    assert sizes == [60, len(png), ar3l.to_image(png).ByteSize()]
    expect_invalid("frames[1]: 3 bytes that are neither a PNG nor a JPEG file (raw pixels must be "
                   "a uint8 (H, W, 3) numpy array)", checked_frames, [FRAME, b"abc"])
    assert frame_wire_bytes(b"\xff\xd8\xff\xe0", "f") == 4


def test_label_chunks_split_by_count_and_bytes() -> None:
    record = ar3l.common_pb2.LabelRecord(query_id=1)
    size = record.ByteSize() + 8
    assert [(s, len(c)) for s, c in _label_chunks([], 100)] == [(0, 0)]
    assert [(s, len(c)) for s, c in _label_chunks([record] * 2500, 1 << 30)] == [
        (0, 1000), (1000, 1000), (2000, 500)
    ]
    assert [(s, len(c)) for s, c in _label_chunks([record] * 5, 2 * size)] == [
        (0, 2), (2, 2), (4, 1)
    ]


def test_health_stubs_are_generated_and_private() -> None:
    assert health_pb2.HealthCheckRequest(service="x").SerializeToString() == b"\n\x01x"
    assert health_pb2.HealthCheckRequest().SerializeToString() == b""
    status = health_pb2.HealthCheckResponse.FromString(b"\x08\x02").status
    assert health_pb2.HealthCheckResponse.ServingStatus.Name(status) == "NOT_SERVING"
    assert health_pb2_grpc.HealthStub.__module__ == "ar3l_pb.grpc_health.v1.health_pb2_grpc"
    # Not in the default pool: grpcio-health-checking's grpc/health/v1/health.proto may be
    # imported into the same process.
    from google.protobuf import descriptor_pool

    with pytest.raises(KeyError):
        descriptor_pool.Default().FindFileByName("grpc/health/v1/health.proto")


def test_health_check_of_an_unserializable_service_is_internal() -> None:
    with ar3l.RewardClient("127.0.0.1:1", timeout=1.0) as client:
        for service in (None, 3, b"x", "\udc80"):
            with pytest.raises(ar3l.AR3LError) as raised:
                client.health_check(service)  # type: ignore[arg-type]
            assert raised.value.code == grpc.StatusCode.INTERNAL
            assert raised.value.message == "Exception serializing request!"
