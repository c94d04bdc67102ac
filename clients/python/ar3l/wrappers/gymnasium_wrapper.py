"""gymnasium-style wrappers: rewards from an AR3L session instead of the environment's.

Both classes subclass ``gymnasium.Wrapper`` when gymnasium is installed, and otherwise a small
duck-typed base with the same surface (``env``, ``reset(seed=, options=)``, ``step``,
``render``, ``close``, ``unwrapped``, attribute forwarding), so they also wrap any object that
follows the gymnasium API.
"""

from __future__ import annotations

import itertools
from typing import Any, Callable, Dict, Optional, SupportsFloat, Tuple

import grpc
import numpy as np

from ..errors import AR3LError
from ..types import RewardBatch
from ._common import (
    INFO_ORIGINAL_REWARD,
    RewardSource,
    annotate,
    check_frame,
    check_signal,
    gt_of,
    new_token,
)

try:  # pragma: no cover - depends on the environment
    import gymnasium as _gymnasium

    HAVE_GYMNASIUM = True
    _WrapperBase: Any = _gymnasium.Wrapper
except ImportError:
    HAVE_GYMNASIUM = False

    class _DuckWrapper:
        """The part of ``gymnasium.Wrapper`` the AR3L wrappers rely on."""

        def __init__(self, env: Any) -> None:
            self.env = env

        def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None) -> Any:
            return self.env.reset(seed=seed, options=options)

        def step(self, action: Any) -> Any:
            return self.env.step(action)

        def render(self) -> Any:
            return self.env.render()

        def close(self) -> Any:
            return self.env.close()

        @property
        def unwrapped(self) -> Any:
            return getattr(self.env, "unwrapped", self.env)

        def __getattr__(self, name: str) -> Any:
            if name.startswith("_") or name == "env":
                raise AttributeError(name)
            return getattr(self.env, name)

        def __repr__(self) -> str:
            return f"<{type(self).__name__}{self.env!r}>"

    _WrapperBase = _DuckWrapper


def _default_render(env: Any) -> Any:
    return env.render()


class AR3LRewardWrapper(_WrapperBase):
    """Replaces a gymnasium environment's reward with an AR3L reward of the rendered frame.

    What is sent to the session, exactly:

    * ``reset()``: a new episode id (``"<env_id>/<n>"``, n = 0, 1, ...), and the frame
      ``render()`` returns right after the reset as step 0 of that episode. It is the episode's
      reference frame (relative reward 0); its rewards go into the reset ``info``, not to the
      agent.
    * ``step(action)``: after the environment's step, the frame ``render()`` returns (the
      state the action led to, the terminal state on the last step) as step t, t = 1, 2, ...
      counted since the reset. The chosen signal of that frame is the reward returned.

    ``info`` of every step (and of the reset) gets ``"ar3l_absolute"``, ``"ar3l_relative"``,
    ``"ar3l_dual"``, ``"ar3l_model_version"``, ``"ar3l_episode_id"`` and ``"ar3l_step"``, the
    ensembles' uncertainty ``"ar3l_absolute_std"``, ``"ar3l_relative_std_forward"``,
    ``"ar3l_relative_std_backward"``, ``"ar3l_relative_p_forward"``,
    ``"ar3l_relative_p_backward"``, and ``"ar3l_absolute_term"`` (the absolute part of
    ``dual``; see ``ar3l.wrappers.INFO_*``); the step's ``info`` also keeps the environment's
    own reward in ``"original_env_rew"`` (which is also sent to the server as
    ``env_reward``, for its statistics). The info dict is a copy: the environment's own dict
    is not modified.

    Errors: any failure (server unreachable, unknown session, a rejected frame) raises
    :class:`~ar3l.AR3LError`; a reward is never made up.
    """

    def __init__(
        self,
        env: Any,
        session: Any,
        *,
        reward: str = "dual",
        env_id: Optional[str] = None,
        render_fn: Optional[Callable[[Any], Any]] = None,
        ground_truth_key: Optional[str] = None,
        send_env_reward: bool = True,
        stream: bool = False,
    ) -> None:
        """Args:
            env: A gymnasium environment created with ``render_mode="rgb_array"``.
            session: The :class:`ar3l.Session` that computes the rewards.
            reward: The signal returned as the reward: "dual" (default), "absolute" or
                "relative".
            env_id: The env id this environment uses in the session; default a random
                ``"env-<token>"`` (unique per wrapper).
            render_fn: How to get the frame, ``render_fn(env) -> (H, W, 3) uint8``; default
                ``env.render()``.
            ground_truth_key: An info key holding the frame's ground-truth progress (for the
                scripted teacher), sent as ``Observation.ground_truth``; None = not sent.
            send_env_reward: Send the environment's reward as ``Observation.env_reward``.
            stream: Send steps over one ``StreamRewards`` stream instead of unary calls.
        """
        super().__init__(env)
        self.reward_signal: str = check_signal(reward)
        self.env_id: str = env_id if env_id is not None else f"env-{new_token()}"
        self._render_fn = render_fn or _default_render
        self._ground_truth_key = ground_truth_key
        self._send_env_reward = send_env_reward
        self._source = RewardSource(session, stream)
        self._episode_counter = itertools.count()
        self._episode_id: Optional[str] = None
        self._step_index = 0
        self.last_batch: Optional[RewardBatch] = None

    @property
    def episode_id(self) -> Optional[str]:
        """The current episode's id (None before the first reset)."""
        return self._episode_id

    @property
    def episode_step(self) -> int:
        """The step index of the frame last sent (0 right after a reset)."""
        return self._step_index

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[Any, Dict[str, Any]]:
        """Resets the environment, starts a new episode id and sends its first frame as
        step 0. Returns ``(obs, info)`` with the first frame's AR3L rewards in ``info``."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode_id = f"{self.env_id}/{next(self._episode_counter)}"
        self._step_index = 0
        info = dict(info)
        batch = self._reward(info, env_reward=None)
        annotate(info, batch, 0, self._episode_id, 0)
        return obs, info

    def step(
        self, action: Any
    ) -> Tuple[Any, float, bool, bool, Dict[str, Any]]:
        """Steps the environment and returns the AR3L reward of the frame it led to.

        Returns:
            ``(obs, reward, terminated, truncated, info)``; ``reward`` is the chosen signal
            and ``info["original_env_rew"]`` the environment's reward.
        """
        if self._episode_id is None:
            raise AR3LError(
                grpc.StatusCode.FAILED_PRECONDITION, "AR3LRewardWrapper: call reset() first"
            )
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        self._step_index += 1
        info = dict(info)
        info[INFO_ORIGINAL_REWARD] = env_reward
        batch = self._reward(info, env_reward=env_reward)
        annotate(info, batch, 0, self._episode_id, self._step_index)
        reward = float(batch.signal(self.reward_signal)[0])
        return obs, reward, terminated, truncated, info

    def close(self) -> Any:
        """Closes the reward stream (if any) and the environment."""
        try:
            self._source.close()
        finally:
            result = self.env.close()
        return result

    def _reward(self, info: Dict[str, Any], env_reward: Optional[SupportsFloat]) -> RewardBatch:
        frame = check_frame(self._render_fn(self.env), "env.render()")
        rewards = None
        if self._send_env_reward and env_reward is not None:
            rewards = [float(env_reward)]
        batch = self._source(
            [np.asarray(frame)],
            steps=[self._step_index],
            env_ids=[self.env_id],
            episode_ids=[self._episode_id],
            ground_truth=[gt_of(info, self._ground_truth_key)],
            env_rewards=rewards,
        )
        self.last_batch = batch
        return batch


class TerminalFrameWrapper(_WrapperBase):
    """Puts the rendered terminal frame into ``info[key]`` when an episode ends.

    Vectorised envs (stable-baselines3's DummyVecEnv, SubprocVecEnv) reset a finished env
    inside ``step_wait()``, so a render afterwards shows the next episode's first frame. Wrap
    each env with this (e.g. ``make_vec_env(..., wrapper_class=TerminalFrameWrapper)``) so
    that :class:`~ar3l.wrappers.AR3LVecEnvWrapper` can reward the terminal step with the
    terminal frame: on a step with ``terminated or truncated``, ``render()`` is called before
    the vec env resets, and the frame is stored in a copy of ``info`` under ``key``.
    """

    def __init__(
        self,
        env: Any,
        key: str = "terminal_frame",
        render_fn: Optional[Callable[[Any], Any]] = None,
    ) -> None:
        """Args:
            env: A gymnasium environment created with ``render_mode="rgb_array"``.
            key: The info key of the frame.
            render_fn: How to get the frame, ``render_fn(env)``; default ``env.render()``.
        """
        super().__init__(env)
        self.key = key
        self._render_fn = render_fn or _default_render

    def step(self, action: Any) -> Tuple[Any, SupportsFloat, bool, bool, Dict[str, Any]]:
        """Steps the environment; on the last step of an episode adds the terminal frame."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info = dict(info)
            info[self.key] = check_frame(self._render_fn(self.env), "env.render()")
        return obs, reward, terminated, truncated, info
