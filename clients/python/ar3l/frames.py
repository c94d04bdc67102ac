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

from typing import Any, List, Sequence, Tuple, Union

import numpy as np

from . import _normalize
from ._proto import common_pb2, reward_service_pb2
from .errors import invalid_argument

Image = common_pb2.Image

#: Anything :func:`to_image` accepts as one frame.
FrameLike = Union[np.ndarray, bytes, bytearray, memoryview, "common_pb2.Image"]
#: Anything :func:`split_frames` accepts as a batch of frames.
FramesLike = Union[np.ndarray, Sequence[FrameLike]]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SIGNATURE = b"\xff\xd8\xff"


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
        image = Image()
        fill_raw_rgb8(image, frame)
        return image
    if isinstance(frame, (bytes, bytearray, memoryview)):
        data = bytes(frame)
        encoding = _encoded_kind(data)
        if encoding is not None:
            return Image(encoding=encoding, data=data)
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


def fill_raw_rgb8(image: "common_pb2.Image", frame: np.ndarray) -> None:
    """Sets `image` to the RAW_RGB8 pixels of a checked uint8 ``(H, W, 3)`` array."""
    image.encoding = Image.RAW_RGB8
    image.height = int(frame.shape[0])
    image.width = int(frame.shape[1])
    image.data = np.ascontiguousarray(frame).tobytes()


def _encoded_kind(data: bytes) -> Any:
    """Image.PNG or Image.JPEG by the file signature at the start of `data`, else None."""
    if data.startswith(_PNG_SIGNATURE):
        return Image.PNG
    if data.startswith(_JPEG_SIGNATURE):
        return Image.JPEG
    return None


def frame_wire_bytes(frame: Any, where: str) -> int:
    """Checks one frame the way :func:`to_image` does, without copying its pixels, and
    returns the size of its image data on the wire."""
    if isinstance(frame, np.ndarray):
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            to_image(frame, where)  # raises (it checks dtype and shape before copying)
        return int(frame.size)
    if isinstance(frame, Image):
        return int(frame.ByteSize())
    if isinstance(frame, (bytes, bytearray, memoryview)):
        if _encoded_kind(bytes(frame[:8])) is None:
            to_image(frame, where)  # raises
        return len(frame)
    to_image(frame, where)  # raises for any other type
    return 0  # pragma: no cover


def checked_frames(frames: FramesLike) -> Tuple[Sequence[Any], List[int]]:
    """The frames of a batch, all checked, and the wire size of each, without copying pixels:
    a uint8 ``(N, H, W, 3)`` array stays one array (its rows are the frames)."""
    if isinstance(frames, np.ndarray) and frames.ndim == 4:
        if frames.dtype != np.uint8 or frames.shape[3] != 3:
            raise invalid_argument(
                f"frames: expected a uint8 (N, H, W, 3) RGB batch, got dtype {frames.dtype} "
                f"shape {frames.shape}"
            )
        return frames, [int(np.prod(frames.shape[1:]))] * len(frames)
    items = split_frames(frames)
    return items, [frame_wire_bytes(f, f"frames[{i}]") for i, f in enumerate(items)]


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
    env, episodes = _normalize.ids(env_ids, episode_ids, n)
    step_list = _normalize.steps_list(steps, n)
    truths = _normalize.optional_floats(ground_truth, n, "ground_truth")
    rewards = _normalize.optional_floats(env_rewards, n, "env_rewards")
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
        session_id=session_id, request_id=_normalize.as_step(request_id, "request_id")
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
