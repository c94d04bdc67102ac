"""A vectorised env for the example jobs (`make demo`, `make cartpole`), numpy only: SB3's
``DummyVecEnv`` behaviour without stable-baselines3 (not a Debian package here), which is what
``ar3l.wrappers.AR3LVecEnvWrapper`` wraps."""

from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np


class DummyVecEnv:
    """N gymnasium-API envs stepped in turn, with stable-baselines3 ``DummyVecEnv`` semantics:
    ``step_wait`` resets a finished env itself and puts its last observation in
    ``infos[i]["terminal_observation"]`` (``"TimeLimit.truncated"`` tells a time limit from a
    termination); ``reset_infos`` holds each env's latest reset info; ``get_images()`` renders
    every env and keeps the frames in ``last_images`` (what a reward wrapper sent, for a learner
    that stores them too). ``seed`` applies to the next ``reset()``: env i gets ``seed + i``."""

    def __init__(self, env_fns: Sequence[Callable[[], Any]], seed: Optional[int] = None) -> None:
        self.envs = [fn() for fn in env_fns]
        self.num_envs = len(self.envs)
        env = self.envs[0]
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.render_mode = getattr(env, "render_mode", None)
        self.metadata = getattr(env, "metadata", {})
        self.reset_infos: List[Dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self._seeds: List[Optional[int]] = (
            [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)]
        )
        self._actions: Optional[np.ndarray] = None
        #: The frames the last ``get_images()`` returned.
        self.last_images: List[Optional[np.ndarray]] = []

    def reset(self) -> np.ndarray:
        obs = []
        for i, env in enumerate(self.envs):
            o, self.reset_infos[i] = env.reset(seed=self._seeds[i])
            obs.append(o)
        self._seeds = [None] * self.num_envs
        return np.stack(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, List[Dict[str, Any]]]:
        assert self._actions is not None, "step_async() first"
        obs_list, rewards, dones, infos = [], np.zeros(self.num_envs, np.float32), [], []
        for i, env in enumerate(self.envs):
            obs, reward, terminated, truncated, info = env.step(self._actions[i])
            done = bool(terminated or truncated)
            info = dict(info)
            info["TimeLimit.truncated"] = bool(truncated and not terminated)
            if done:
                info["terminal_observation"] = obs
                obs, self.reset_infos[i] = env.reset()
            obs_list.append(obs)
            rewards[i] = reward
            dones.append(done)
            infos.append(info)
        self._actions = None
        return np.stack(obs_list), rewards, np.array(dones), infos

    def step(self, actions: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray, List[Dict]]:
        self.step_async(actions)
        return self.step_wait()

    def get_images(self) -> List[Optional[np.ndarray]]:
        self.last_images = [env.render() for env in self.envs]
        return self.last_images

    def seed(self, seed: Optional[int] = None) -> List[Optional[int]]:
        if seed is None:
            seed = int(np.random.default_rng().integers(2**31 - 1))
        self._seeds = [seed + i for i in range(self.num_envs)]
        return self._seeds

    def get_attr(self, attr_name: str, indices: Any = None) -> List[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> List:
        return [getattr(self.envs[i], method_name)(*args, **kwargs) for i in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> List[bool]:
        out = []
        for i in self._indices(indices):
            env, wrapped = self.envs[i], False
            while env is not None and not wrapped:
                wrapped = isinstance(env, wrapper_class)
                env = getattr(env, "env", None)
            out.append(wrapped)
        return out

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _indices(self, indices: Any) -> List[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)
