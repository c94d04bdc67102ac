"""Frames -> ``ar3l.v1.Image`` messages, and request building for the reward calls.

A frame is one of:

* a ``numpy.ndarray`` of ``uint8``, shape ``(H, W, 3)``, RGB, row-major (what gymnasium's
  ``render()`` returns with ``render_mode="rgb_array"``): sent as ``RAW_RGB8``, the fast path
  (no encoding on the client, no decoding on the server);
* ``bytes`` of a PNG or JPEG file (recognised by their signature): sent as ``PNG``/``JPEG``;
* an ``ar3l.v1.Image`` message: sent as it is.

A batch of frames is a ``uint8`` array of shape ``(N, H, W, 3)`` or a sequence of frames
(which may differ in size and kind). A single ``(H, W, 3)`` array is a batch of one.
"""

from __future__ import annotations

from typing import Any, Callable, List, Optional, Sequence, Union

import numpy as np

from ._proto import common_pb2, reward_service_pb2
from .errors import invalid_argument

Image = common_pb2.Image

#: Anything :func:`to_image` accepts as one frame.
FrameLike = Union[np.ndarray, bytes, bytearray, memoryview, "common_pb2.Image"]
#: Anything :func:`split_frames` accepts as a batch of frames.
FramesLike = Union[np.ndarray, Sequence[FrameLike]]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SIGNATURE = b"\xff\xd8\xff"
_UINT64_MAX = (1 << 64) - 1


def to_image(frame: FrameLike, where: str = "frame") -> "common_pb2.Image":
    """Converts one frame to an ``ar3l.v1.Image``.

    Args:
        frame: A ``uint8`` ``(H, W, 3)`` RGB array, PNG/JPEG bytes, or an ``Image`` message.
        where: How error messages name the frame, e.g. ``"frames[3]"``.

    Raises:
        AR3LError: INVALID_ARGUMENT when the frame has another dtype, shape or type, or the
            bytes are neither PNG nor JPEG. Sizes and pixel limits are checked by the server
            (a per-item error there).
    """
    if isinstance(frame, np.ndarray):
        if frame.dtype != np.uint8:
            raise invalid_argument(
                f"{where}: expected a uint8 (H, W, 3) RGB array, got dtype {frame.dtype} "
                f"shape {frame.shape} (convert with frame.astype(np.uint8) if it holds 0..255)"
            )
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise invalid_argument(
                f"{where}: expected a uint8 (H, W, 3) RGB array, got shape {frame.shape}"
            )
        height, width = int(frame.shape[0]), int(frame.shape[1])
        return Image(
            encoding=Image.RAW_RGB8,
            data=np.ascontiguousarray(frame).tobytes(),
            width=width,
            height=height,
        )
    if isinstance(frame, (bytes, bytearray, memoryview)):
        data = bytes(frame)
        if data.startswith(_PNG_SIGNATURE):
            return Image(encoding=Image.PNG, data=data)
        if data.startswith(_JPEG_SIGNATURE):
            return Image(encoding=Image.JPEG, data=data)
        raise invalid_argument(
            f"{where}: {len(data)} bytes that are neither a PNG nor a JPEG file (raw pixels "
            "must be a uint8 (H, W, 3) numpy array)"
        )
    if isinstance(frame, Image):
        return frame
    raise invalid_argument(
        f"{where}: expected a uint8 (H, W, 3) numpy array, PNG/JPEG bytes or an ar3l.v1.Image, "
        f"got {type(frame).__name__}"
    )


def split_frames(frames: FramesLike) -> List[FrameLike]:
    """Splits a batch into single frames: ``(N, H, W, 3)`` -> N arrays, ``(H, W, 3)`` -> one,
    a sequence -> its elements, one bytes/Image -> itself."""
    if isinstance(frames, np.ndarray):
        if frames.ndim == 4:
            return list(frames)
        if frames.ndim == 3:
            return [frames]
        raise invalid_argument(
            f"frames: expected a uint8 (N, H, W, 3) batch or one (H, W, 3) frame, got shape "
            f"{frames.shape}"
        )
    if isinstance(frames, (bytes, bytearray, memoryview, Image)):
        return [frames]
    if isinstance(frames, (str, dict)) or not hasattr(frames, "__len__"):
        raise invalid_argument(
            f"frames: expected an array or a sequence of frames, got {type(frames).__name__}"
        )
    return list(frames)


def _per_item(
    value: Any, n: int, name: str, default: Callable[[int], Any], convert: Callable[[Any, str], Any]
) -> List[Any]:
    """Expands `value` to n items: None -> default(i); a scalar (or str) -> n copies; a
    sequence -> its n items."""
    if value is None:
        return [default(i) for i in range(n)]
    if isinstance(value, (str, bytes, int, float, np.generic)) or (
        isinstance(value, np.ndarray) and value.ndim == 0
    ):
        item = convert(value, name)
        return [item] * n
    try:
        items = list(value)
    except TypeError:
        raise invalid_argument(
            f"{name}: expected a value or a sequence, got {type(value).__name__}"
        ) from None
    if len(items) != n:
        raise invalid_argument(f"{name}: {len(items)} values for {n} frames")
    return [convert(item, f"{name}[{i}]") for i, item in enumerate(items)]


def _as_id(value: Any, where: str) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return str(int(value))
    raise invalid_argument(f"{where}: expected a str (or int) id, got {type(value).__name__}")


def _as_step(value: Any, where: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        if isinstance(value, (float, np.floating)) and float(value).is_integer():
            value = int(value)
        else:
            raise invalid_argument(f"{where}: expected a non-negative int, got {value!r}")
    step = int(value)
    if step < 0 or step > _UINT64_MAX:
        raise invalid_argument(f"{where}: {step} is not a valid step (0..2^64-1)")
    return step


def _as_optional_float(value: Any, where: str) -> Optional[float]:
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        raise invalid_argument(f"{where}: expected a float or None, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise invalid_argument(f"{where}: expected a float or None, got {value!r}")


def build_observations(
    frames: FramesLike,
    *,
    steps: Any,
    env_ids: Any = None,
    episode_ids: Any = None,
    ground_truth: Any = None,
    env_rewards: Any = None,
) -> List["common_pb2.Observation"]:
    """Builds one ``ar3l.v1.Observation`` per frame.

    Args:
        frames: A batch of frames (see the module docstring).
        steps: Step index of each frame within its episode (an int for all, or one per frame).
        env_ids: Env id of each frame; a str for all, or one per frame (ints are turned into
            strings). None: ``"0"``, ``"1"``, ... in batch order.
        episode_ids: Episode id of each frame; a str for all, or one per frame. None: ``""``.
        ground_truth: Optional ground-truth progress score per frame (None = not sent).
        env_rewards: Optional environment reward per frame (None = not sent).

    Raises:
        AR3LError: INVALID_ARGUMENT for a frame or value that cannot be sent.
    """
    items = split_frames(frames)
    n = len(items)
    env = _per_item(env_ids, n, "env_ids", str, _as_id)
    episodes = _per_item(episode_ids, n, "episode_ids", lambda i: "", _as_id)
    if steps is None:
        raise invalid_argument("steps: required (the index of each frame within its episode)")
    step_list = _per_item(steps, n, "steps", lambda i: 0, _as_step)
    truths = _per_item(ground_truth, n, "ground_truth", lambda i: None, _as_optional_float)
    rewards = _per_item(env_rewards, n, "env_rewards", lambda i: None, _as_optional_float)
    observations = []
    for i, frame in enumerate(items):
        obs = common_pb2.Observation(
            env_id=env[i], episode_id=episodes[i], step=step_list[i]
        )
        obs.frame.CopyFrom(to_image(frame, f"frames[{i}]"))
        if truths[i] is not None:
            obs.ground_truth = truths[i]
        if rewards[i] is not None:
            obs.env_reward = rewards[i]
        observations.append(obs)
    return observations


def build_request(
    session_id: str,
    frames: FramesLike,
    *,
    steps: Any,
    env_ids: Any = None,
    episode_ids: Any = None,
    ground_truth: Any = None,
    env_rewards: Any = None,
    request_id: int = 0,
) -> "reward_service_pb2.ComputeRewardsRequest":
    """Builds a ``ComputeRewardsRequest`` (see :func:`build_observations` for the arguments)."""
    request = reward_service_pb2.ComputeRewardsRequest(
        session_id=session_id, request_id=_as_step(request_id, "request_id")
    )
    request.observations.extend(
        build_observations(
            frames,
            steps=steps,
            env_ids=env_ids,
            episode_ids=episode_ids,
            ground_truth=ground_truth,
            env_rewards=env_rewards,
        )
    )
    return request
