"""A stable-baselines3-style VecEnv wrapper: rewards from an AR3L session for N envs at once.

It subclasses ``stable_baselines3.common.vec_env.VecEnvWrapper`` when stable-baselines3 is
installed, and otherwise a duck-typed base with the same surface (``venv``, ``num_envs``,
spaces, ``step_async``/``step_wait``/``step``, ``reset``, ``get_images``, ``env_method``,
``get_attr``/``set_attr``, ``seed``, ``render``, ``close``, attribute forwarding), so it also
wraps any object that follows the SB3 VecEnv API.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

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
    from stable_baselines3.common.vec_env import VecEnvWrapper as _SB3VecEnvWrapper

    HAVE_SB3 = True
    _VecEnvWrapperBase: Any = _SB3VecEnvWrapper
except ImportError:
    HAVE_SB3 = False

    class _DuckVecEnvWrapper:
        """The part of SB3's ``VecEnvWrapper`` the AR3L wrapper relies on."""

        def __init__(
            self, venv: Any, observation_space: Any = None, action_space: Any = None
        ) -> None:
            self.venv = venv
            self.num_envs: int = venv.num_envs
            self.observation_space = observation_space or getattr(venv, "observation_space", None)
            self.action_space = action_space or getattr(venv, "action_space", None)
            self.reset_infos: List[Dict[str, Any]] = [{} for _ in range(self.num_envs)]
            self.render_mode = getattr(venv, "render_mode", None)

        def step_async(self, actions: np.ndarray) -> None:
            self.venv.step_async(actions)

        def step(self, actions: np.ndarray) -> Any:
            self.step_async(actions)
            return self.step_wait()

        def seed(self, seed: Optional[int] = None) -> Any:
            return self.venv.seed(seed)

        def close(self) -> Any:
            return self.venv.close()

        def render(self, mode: Optional[str] = None) -> Any:
            return self.venv.render(mode=mode)

        def get_images(self) -> Sequence[Optional[np.ndarray]]:
            return self.venv.get_images()

        def get_attr(self, attr_name: str, indices: Any = None) -> List[Any]:
            return self.venv.get_attr(attr_name, indices)

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            return self.venv.set_attr(attr_name, value, indices)

        def env_method(
            self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
        ) -> List[Any]:
            return self.venv.env_method(
                method_name, *method_args, indices=indices, **method_kwargs
            )

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> List[bool]:
            return self.venv.env_is_wrapped(wrapper_class, indices=indices)

        @property
        def unwrapped(self) -> Any:
            return getattr(self.venv, "unwrapped", self.venv)

        def __getattr__(self, name: str) -> Any:
            if name.startswith("_") or name == "venv":
                raise AttributeError(name)
            return getattr(self.venv, name)

    _VecEnvWrapperBase = _DuckVecEnvWrapper

_FRAME_SOURCES = ("render", "obs")
_MISSING_POLICIES = ("raise", "skip")


class AR3LVecEnvWrapper(_VecEnvWrapperBase):
    """Replaces the rewards of a vectorised environment with AR3L rewards of rendered frames.

    Put it directly around the vectorised env (``DummyVecEnv``/``SubprocVecEnv``), below any
    ``VecNormalize`` or ``VecMonitor`` that should see the AR3L rewards. One
    ``ComputeRewards`` request (or stream message) carries all envs of one step.

    What is sent to the session, for env i (env id ``env_ids[i]``), exactly:

    * ``reset()``: a new episode id per env (``"<env_id>/<n>"``, n = 0, 1, ... per env), and
      each env's current frame as step 0 of it: the episode's reference frame (relative
      reward 0). Its rewards go into ``self.reset_infos[i]``, not to the agent.
    * ``step_wait()`` for an env whose episode goes on: the env's frame after the step as step
      t (t = 1, 2, ... since the episode's start). Its chosen signal is ``rewards[i]``.
    * ``step_wait()`` for an env that finished (``dones[i]``): SB3 vec envs reset a finished
      env inside ``step_wait()``, so the frame rendered afterwards is the **next** episode's
      first frame. The terminal step is therefore rewarded with the terminal frame taken from
      ``infos[i][terminal_frame_key]`` (put there, rendered before the reset, by
      :class:`~ar3l.wrappers.TerminalFrameWrapper` around each env), or with
      ``frames="obs"`` from ``infos[i]["terminal_observation"]``. That frame is sent as step t
      of the finished episode; then, in the same request and after it, the frame rendered
      after ``step_wait()`` is sent as step 0 of a new episode id (the new episode's reference
      frame; its rewards go into ``self.reset_infos[i]``).
      With no terminal frame: ``missing_terminal_frame="raise"`` (default) raises
      :class:`~ar3l.AR3LError` FAILED_PRECONDITION; ``"skip"`` sends nothing for the terminal
      step, returns reward 0.0 for it and sets ``infos[i]["ar3l_terminal_frame_missing"]``.

    ``infos[i]`` (the vec env's list, updated in place as SB3 wrappers do) gets
    ``"original_env_rew"`` (the env's own reward, also sent as ``env_reward``),
    ``"ar3l_absolute"``, ``"ar3l_relative"``, ``"ar3l_dual"``, ``"ar3l_model_version"``, the
    uncertainty ``"ar3l_absolute_std"``, ``"ar3l_relative_std_forward"``,
    ``"ar3l_relative_std_backward"``, ``"ar3l_relative_p_forward"``,
    ``"ar3l_relative_p_backward"``, ``"ar3l_absolute_term"`` (NaN with the rewards on a
    skipped terminal step), and ``"ar3l_episode_id"``/``"ar3l_step"`` of the step rewarded
    (the finished episode on a done step). ``rewards`` is a float32 array.

    Errors: any failure raises :class:`~ar3l.AR3LError`; a reward is never made up.
    """

    def __init__(
        self,
        venv: Any,
        session: Any,
        *,
        reward: str = "dual",
        env_ids: Optional[Sequence[str]] = None,
        frames: str = "render",
        terminal_frame_key: str = "terminal_frame",
        missing_terminal_frame: str = "raise",
        ground_truth_key: Optional[str] = None,
        send_env_reward: bool = True,
        stream: bool = False,
    ) -> None:
        """Args:
            venv: The vectorised environment (SB3 VecEnv API), its envs created with
                ``render_mode="rgb_array"`` when ``frames="render"``.
            session: The :class:`ar3l.Session` that computes the rewards.
            reward: The signal returned as the reward: "dual" (default), "absolute" or
                "relative".
            env_ids: One env id per env; default ``"<token>-<i>"`` with a random token per
                wrapper.
            frames: Where frames come from: "render" (``venv.get_images()``, terminal frames
                from ``infos[i][terminal_frame_key]``) or "obs" (the observations are the
                ``(H, W, 3)`` uint8 frames; terminal frames from
                ``infos[i]["terminal_observation"]``).
            terminal_frame_key: The info key of terminal frames (``frames="render"``).
            missing_terminal_frame: "raise" or "skip" (see the class docstring).
            ground_truth_key: An info key with the frame's ground-truth progress (for the
                scripted teacher), sent as ``Observation.ground_truth``; reset frames take it
                from the vec env's ``reset_infos``. None = not sent.
            send_env_reward: Send each env's reward as ``Observation.env_reward``.
            stream: Send steps over one ``StreamRewards`` stream instead of unary calls.
        """
        super().__init__(venv)
        if frames not in _FRAME_SOURCES:
            raise ValueError(f"frames must be one of {_FRAME_SOURCES}, got {frames!r}")
        if missing_terminal_frame not in _MISSING_POLICIES:
            raise ValueError(
                f"missing_terminal_frame must be one of {_MISSING_POLICIES}, got "
                f"{missing_terminal_frame!r}"
            )
        n = int(venv.num_envs)
        if env_ids is None:
            token = new_token()
            env_ids = [f"{token}-{i}" for i in range(n)]
        env_ids = [str(e) for e in env_ids]
        if len(env_ids) != n or len(set(env_ids)) != n:
            raise ValueError(f"env_ids must be {n} distinct ids, got {env_ids!r}")
        self.reward_signal: str = check_signal(reward)
        self.env_ids: List[str] = env_ids
        self.frame_source: str = frames
        self.terminal_frame_key: str = terminal_frame_key
        self.missing_terminal_frame: str = missing_terminal_frame
        self._ground_truth_key = ground_truth_key
        self._send_env_reward = send_env_reward
        self._source = RewardSource(session, stream)
        self._episode_counts = [0] * n
        self._episode_ids: Optional[List[str]] = None
        self._steps = np.zeros(n, dtype=np.int64)
        self.last_batch: Optional[RewardBatch] = None

    # ---- state -----------------------------------------------------------------------------
    @property
    def episode_ids(self) -> List[str]:
        """The current episode id of every env (empty before the first reset)."""
        return list(self._episode_ids or [])

    @property
    def episode_steps(self) -> np.ndarray:
        """The step index of every env's last frame sent (0 right after a (re)set)."""
        return self._steps.copy()

    # ---- VecEnv API ------------------------------------------------------------------------
    def reset(self) -> Any:
        """Resets every env, starts a new episode per env and sends each first frame as
        step 0 (rewards into ``self.reset_infos``). Returns the observations."""
        obs = self.venv.reset()
        n = self.num_envs
        venv_reset_infos = self._venv_reset_infos()
        self._episode_ids = [self._new_episode(i) for i in range(n)]
        self._steps[:] = 0
        frames = self._current_frames(obs)
        batch = self._source(
            frames,
            steps=[0] * n,
            env_ids=self.env_ids,
            episode_ids=self._episode_ids,
            ground_truth=[gt_of(venv_reset_infos[i], self._ground_truth_key) for i in range(n)],
            env_rewards=None,
        )
        self.last_batch = batch
        self.reset_infos = []
        for i in range(n):
            info = dict(venv_reset_infos[i])
            annotate(info, batch, i, self._episode_ids[i], 0)
            self.reset_infos.append(info)
        return obs

    def step_wait(self) -> Tuple[Any, np.ndarray, np.ndarray, List[Dict[str, Any]]]:
        """Waits for the vec env's step and rewards it (see the class docstring).

        Returns:
            ``(obs, rewards, dones, infos)`` with float32 AR3L rewards.
        """
        if self._episode_ids is None:
            raise AR3LError(
                grpc.StatusCode.FAILED_PRECONDITION, "AR3LVecEnvWrapper: call reset() first"
            )
        obs, env_rewards, dones, infos = self.venv.step_wait()
        n = self.num_envs
        now = self._current_frames(obs)
        venv_reset_infos = self._venv_reset_infos()

        frames: List[Any] = []
        env_ids: List[str] = []
        episode_ids: List[str] = []
        steps: List[int] = []
        truths: List[Optional[float]] = []
        rewards_sent: List[Optional[float]] = []
        step_slot = [-1] * n  # index in the request of env i's step frame (-1: not sent)
        start_slot = [-1] * n  # index of the new episode's first frame (done envs)
        step_episode = list(self._episode_ids)
        step_index = [0] * n

        def add(frame: Any, i: int, episode: str, step: int, truth: Any, env_reward: Any) -> int:
            frames.append(frame)
            env_ids.append(self.env_ids[i])
            episode_ids.append(episode)
            steps.append(step)
            truths.append(truth)
            rewards_sent.append(env_reward)
            return len(frames) - 1

        for i in range(n):
            self._steps[i] += 1
            step_index[i] = int(self._steps[i])
            done = bool(dones[i])
            frame = self._terminal_frame(i, infos[i]) if done else now[i]
            if frame is not None:
                step_slot[i] = add(
                    frame,
                    i,
                    self._episode_ids[i],
                    step_index[i],
                    gt_of(infos[i], self._ground_truth_key),
                    float(env_rewards[i]) if self._send_env_reward else None,
                )
            if done:
                self._episode_ids[i] = self._new_episode(i)
                self._steps[i] = 0
                start_slot[i] = add(
                    now[i],
                    i,
                    self._episode_ids[i],
                    0,
                    gt_of(venv_reset_infos[i], self._ground_truth_key),
                    None,
                )

        batch = self._source(
            frames,
            steps=steps,
            env_ids=env_ids,
            episode_ids=episode_ids,
            ground_truth=truths,
            env_rewards=rewards_sent if self._send_env_reward else None,
        )
        self.last_batch = batch
        signal = batch.signal(self.reward_signal)
        rewards = np.zeros(n, dtype=np.float32)
        for i in range(n):
            info = infos[i]
            info[INFO_ORIGINAL_REWARD] = float(env_rewards[i])
            if step_slot[i] >= 0:
                rewards[i] = signal[step_slot[i]]
                annotate(info, batch, step_slot[i], step_episode[i], step_index[i])
            else:
                annotate(info, None, 0, step_episode[i], step_index[i])
                info["ar3l_terminal_frame_missing"] = True
            if start_slot[i] >= 0:
                reset_info = dict(venv_reset_infos[i])
                annotate(reset_info, batch, start_slot[i], self._episode_ids[i], 0)
                self.reset_infos[i] = reset_info
        return obs, rewards, dones, infos

    def close(self) -> Any:
        """Closes the reward stream (if any) and the vec env."""
        try:
            self._source.close()
        finally:
            result = self.venv.close()
        return result

    # ---- internals -------------------------------------------------------------------------
    def _new_episode(self, i: int) -> str:
        episode = f"{self.env_ids[i]}/{self._episode_counts[i]}"
        self._episode_counts[i] += 1
        return episode

    def _venv_reset_infos(self) -> List[Dict[str, Any]]:
        infos = getattr(self.venv, "reset_infos", None)
        if not isinstance(infos, (list, tuple)) or len(infos) != self.num_envs:
            return [{} for _ in range(self.num_envs)]
        return [info if isinstance(info, dict) else {} for info in infos]

    def _current_frames(self, obs: Any) -> List[Any]:
        """The frame of every env's current state (after an auto-reset: the new episode's)."""
        n = self.num_envs
        if self.frame_source == "obs":
            if not isinstance(obs, np.ndarray) or obs.ndim != 4 or len(obs) != n:
                raise AR3LError(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    f"frames='obs' needs (num_envs, H, W, 3) uint8 observations, got "
                    f"{type(obs).__name__} {getattr(obs, 'shape', '')}",
                )
            return list(obs)
        images = self.venv.get_images()
        if images is None or len(images) != n:
            raise AR3LError(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"venv.get_images() returned {0 if images is None else len(images)} frames "
                f"for {n} envs",
            )
        return [check_frame(image, f"venv.get_images()[{i}]") for i, image in enumerate(images)]

    def _terminal_frame(self, i: int, info: Dict[str, Any]) -> Optional[Any]:
        """The frame of env i's terminal state, or None (policy "skip") when missing."""
        key = "terminal_observation" if self.frame_source == "obs" else self.terminal_frame_key
        frame = info.get(key) if isinstance(info, dict) else None
        if frame is not None:
            return frame
        if self.missing_terminal_frame == "skip":
            return None
        raise AR3LError(
            grpc.StatusCode.FAILED_PRECONDITION,
            f"env {i} finished an episode but infos[{i}] has no {key!r}: the vec env has "
            "already reset it, so a render now shows the next episode. Wrap each env with "
            "ar3l.wrappers.TerminalFrameWrapper (e.g. make_vec_env(..., "
            "wrapper_class=TerminalFrameWrapper)), use frames='obs' for pixel observations, or "
            "pass missing_terminal_frame='skip'",
        )
