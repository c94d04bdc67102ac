"""Pieces shared by the trainer wrappers: signal names, ids, and the per-step reward call."""

from __future__ import annotations

import math
import uuid
from typing import Any, Optional, Sequence

import grpc
import numpy as np

from ..errors import AR3LError
from ..types import RewardBatch

#: The reward signals a wrapper can hand to the agent.
REWARD_SIGNALS = ("dual", "absolute", "relative")

#: Keys the wrappers put into ``info`` dicts.
#: The environment's own reward of the step.
INFO_ORIGINAL_REWARD = "original_env_rew"
#: The three rewards of the frame (``Reward.absolute``, ``relative``, ``dual``).
INFO_ABSOLUTE = "ar3l_absolute"
INFO_RELATIVE = "ar3l_relative"
INFO_DUAL = "ar3l_dual"
#: The model version that scored the frame (0 when the frame got no reward).
INFO_MODEL_VERSION = "ar3l_model_version"
#: The episode id and step index the frame was sent with.
INFO_EPISODE_ID = "ar3l_episode_id"
INFO_STEP = "ar3l_step"
#: The ensembles' uncertainty about the frame (``Reward.absolute_std``: population std of the
#: absolute members' tanh scores, in [0, 1]; ``relative_std_forward`` / ``_backward``: std over
#: the relative members of their P(this frame is better), per order of the comparison, in
#: [0, 0.5], 0 for an episode's first frame; ``relative_p_forward`` / ``_backward``: the
#: member-averaged P(this frame is better), 0.5 for an episode's first frame). 0 when every
#: member agrees (e.g. ``ensemble_size=1``).
INFO_ABSOLUTE_STD = "ar3l_absolute_std"
INFO_RELATIVE_STD_FORWARD = "ar3l_relative_std_forward"
INFO_RELATIVE_STD_BACKWARD = "ar3l_relative_std_backward"
INFO_RELATIVE_P_FORWARD = "ar3l_relative_p_forward"
INFO_RELATIVE_P_BACKWARD = "ar3l_relative_p_backward"
#: The absolute term that entered ``dual`` (``Reward.absolute_term``): ``absolute`` itself
#: under the session's ``absolute_term`` LEVEL (default), the potential-shaped
#: (gamma * absolute(x_t) - absolute(x_prev)) / 2 under POTENTIAL.
INFO_ABSOLUTE_TERM = "ar3l_absolute_term"

#: info key -> the RewardBatch array it is read from (float values, NaN when the item failed).
_FLOAT_INFO = (
    (INFO_ABSOLUTE, "absolute"),
    (INFO_RELATIVE, "relative"),
    (INFO_DUAL, "dual"),
    (INFO_ABSOLUTE_STD, "absolute_std"),
    (INFO_RELATIVE_STD_FORWARD, "relative_std_forward"),
    (INFO_RELATIVE_STD_BACKWARD, "relative_std_backward"),
    (INFO_RELATIVE_P_FORWARD, "relative_p_forward"),
    (INFO_RELATIVE_P_BACKWARD, "relative_p_backward"),
    (INFO_ABSOLUTE_TERM, "absolute_term"),
)


def check_signal(reward: str) -> str:
    """Validates a reward signal name ("dual", "absolute" or "relative")."""
    if reward not in REWARD_SIGNALS:
        raise ValueError(f"reward must be one of {REWARD_SIGNALS}, got {reward!r}")
    return reward


def new_token() -> str:
    """A short random token that keeps env ids of different wrappers apart."""
    return uuid.uuid4().hex[:8]


def annotate(
    info: dict, batch: Optional[RewardBatch], index: int, episode_id: str, step: int
) -> None:
    """Puts the three rewards, the uncertainty values and the absolute term (all NaN when
    `batch` is None), the model version, the episode id and the step index of observation
    `index` of `batch` into `info`."""
    if batch is None:
        for key, _ in _FLOAT_INFO:
            info[key] = math.nan
        info[INFO_MODEL_VERSION] = 0
    else:
        for key, name in _FLOAT_INFO:
            info[key] = float(getattr(batch, name)[index])
        info[INFO_MODEL_VERSION] = int(batch.model_version[index])
    info[INFO_EPISODE_ID] = episode_id
    info[INFO_STEP] = step


def check_frame(frame: Any, where: str) -> np.ndarray:
    """Checks that a rendered frame exists (None means the env renders nothing)."""
    if frame is None:
        raise AR3LError(
            grpc.StatusCode.FAILED_PRECONDITION,
            f"{where} returned None: create the environment with render_mode=\"rgb_array\" "
            "so that render() returns an (H, W, 3) uint8 frame",
        )
    return frame


class RewardSource:
    """Rewards one step of frames through a session: a unary ``ComputeRewards`` per call, or
    one message of a ``StreamRewards`` stream opened on first use. Per-item errors raise
    (a wrapper needs a reward for every step)."""

    def __init__(self, session: Any, use_stream: bool) -> None:
        """Args:
            session: An :class:`ar3l.Session` (anything with ``compute_rewards`` and, for
                streams, ``stream()``).
            use_stream: Send each step as one message of a stream instead of a unary call.
        """
        self._session = session
        self._use_stream = use_stream
        self._stream: Any = None

    def __call__(
        self,
        frames: Sequence[Any],
        *,
        steps: Sequence[int],
        env_ids: Sequence[str],
        episode_ids: Sequence[str],
        ground_truth: Sequence[Optional[float]],
        env_rewards: Optional[Sequence[Optional[float]]],
    ) -> RewardBatch:
        kwargs = dict(
            steps=list(steps),
            env_ids=list(env_ids),
            episode_ids=list(episode_ids),
            ground_truth=list(ground_truth),
            env_rewards=None if env_rewards is None else list(env_rewards),
            raise_on_item_error=True,
        )
        if not self._use_stream:
            return self._session.compute_rewards(list(frames), **kwargs)
        if self._stream is None or self._stream.finished:
            self._stream = self._session.stream()
        return self._stream.step(list(frames), **kwargs)

    def close(self) -> None:
        """Closes the stream, if one is open."""
        stream, self._stream = self._stream, None
        if stream is not None and not stream.finished:
            stream.close()


def gt_of(info: Any, key: Optional[str]) -> Optional[float]:
    """The ground-truth value ``info[key]`` (None without a key, an info or a value)."""
    if key is None or not isinstance(info, dict):
        return None
    value = info.get(key)
    return None if value is None else float(value)
