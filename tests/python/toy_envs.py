"""Toy environments that follow the gymnasium and stable-baselines3 APIs exactly, for the
wrapper tests (neither package is needed).

* DotEnv: a gymnasium ``Env`` — ``reset(seed=, options=) -> (obs, info)``,
  ``step(a) -> (obs, reward, terminated, truncated, info)``, ``render()`` -> (48, 48, 3) uint8
  with ``render_mode="rgb_array"`` (None otherwise). A white block on a line of 9 positions;
  action 1 moves right, 0 left; terminated on reaching the last position, truncated after
  ``max_steps`` steps. It logs its own trajectory, so tests know which frame belongs to which
  (episode, step).
* ToyDummyVecEnv: stable-baselines3's ``DummyVecEnv`` semantics — ``reset() -> obs``,
  ``step_async``/``step_wait -> (obs, rewards, dones, infos)``, auto-reset of finished envs
  inside ``step_wait`` with ``infos[i]["terminal_observation"]``,
  ``infos[i]["TimeLimit.truncated"]`` and ``reset_infos[i]``; ``get_images()`` renders every
  env (``[None] * n`` unless the render mode is "rgb_array").
"""

from __future__ import annotations

import struct
import warnings
import zlib
from copy import deepcopy
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np



POSITIONS = 9


def png_bytes(frame: np.ndarray) -> bytes:
    """A minimal 8-bit RGB PNG of `frame` (lossless)."""
    height, width, _ = frame.shape
    raw = b"".join(b"\x00" + frame[y].tobytes() for y in range(height))

    def chunk(tag: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(tag + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def dot_frame(position: int, size: int = 48) -> np.ndarray:
    """A black (size, size, 3) frame with a white 5-pixel-wide block at column 5 * position."""
    frame = np.zeros((size, size, 3), dtype=np.uint8)
    frame[20:28, 5 * position : 5 * position + 5] = 255
    return frame


def position_of(frame: np.ndarray) -> int:
    """The position `dot_frame` drew (the inverse of dot_frame)."""
    columns = np.flatnonzero(np.asarray(frame)[24, :, 0] == 255)
    assert columns.size == 5, f"not a dot frame: columns {columns}"
    return int(columns[0]) // 5


class Discrete:
    """Just enough of ``gymnasium.spaces.Discrete``."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.shape: Tuple[int, ...] = ()
        self.dtype = np.int64

    def contains(self, x: Any) -> bool:
        return 0 <= int(x) < self.n


class Box:
    """Just enough of ``gymnasium.spaces.Box``."""

    def __init__(self, low: float, high: float, shape: Tuple[int, ...], dtype: Any) -> None:
        self.low, self.high, self.shape, self.dtype = low, high, shape, np.dtype(dtype)


class DotEnv:
    """A gymnasium-API environment with frames of known ground truth (see module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        render_mode: Optional[str] = "rgb_array",
        max_steps: int = 5,
        start: int = 4,
        pixel_obs: bool = False,
    ) -> None:
        self.render_mode = render_mode
        self.max_steps = max_steps
        self.start = start
        self.pixel_obs = pixel_obs
        self.action_space = Discrete(2)
        self.observation_space = (
            Box(0, 255, (48, 48, 3), np.uint8)
            if pixel_obs
            else Box(0, POSITIONS - 1, (1,), np.int64)
        )
        self.spec = None
        self.position = start
        self.t = 0
        self.episode = -1
        self.np_random = np.random.default_rng()
        #: (episode, t, position) of every state, reset states included (t = 0).
        self.history: List[Tuple[int, int, int]] = []
        #: Positions rendered, in order.
        self.renders: List[int] = []
        self.closed = False

    @property
    def unwrapped(self) -> "DotEnv":
        return self

    def _obs(self) -> np.ndarray:
        if self.pixel_obs:
            return dot_frame(self.position)
        return np.array([self.position], dtype=np.int64)

    def _info(self) -> Dict[str, Any]:
        return {"progress": float(self.position), "t": self.t}

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        self.position = int((options or {}).get("start", self.start))
        self.t = 0
        self.episode += 1
        self.history.append((self.episode, 0, self.position))
        return self._obs(), self._info()

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        assert self.episode >= 0, "step() before reset()"
        move = 1 if int(action) == 1 else -1
        self.position = int(np.clip(self.position + move, 0, POSITIONS - 1))
        self.t += 1
        self.history.append((self.episode, self.t, self.position))
        terminated = self.position == POSITIONS - 1
        truncated = not terminated and self.t >= self.max_steps
        reward = 10.0 * self.position + self.t  # distinct per step, to check it is kept
        return self._obs(), reward, terminated, truncated, self._info()

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode != "rgb_array":
            return None
        self.renders.append(self.position)
        return dot_frame(self.position)

    def close(self) -> None:
        self.closed = True


class ToyDummyVecEnv:
    """stable-baselines3 ``DummyVecEnv`` semantics over gymnasium-API envs (see module
    docstring)."""

    def __init__(self, env_fns: Sequence[Callable[[], Any]]) -> None:
        self.envs = [fn() for fn in env_fns]
        env = self.envs[0]
        self.num_envs = len(self.envs)
        self.observation_space = env.observation_space
        self.action_space = env.action_space
        self.reset_infos: List[Dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self._seeds: List[Optional[int]] = [None] * self.num_envs
        render_modes = self.get_attr("render_mode")
        assert all(m == render_modes[0] for m in render_modes)
        self.render_mode = render_modes[0]
        space = env.observation_space
        self.buf_obs = np.zeros((self.num_envs, *space.shape), space.dtype)
        self.buf_dones = np.zeros((self.num_envs,), dtype=bool)
        self.buf_rews = np.zeros((self.num_envs,), dtype=np.float32)
        self.buf_infos: List[Dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self.actions: Optional[np.ndarray] = None
        self.metadata = getattr(env, "metadata", {})

    def step_async(self, actions: np.ndarray) -> None:
        self.actions = actions

    def step_wait(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, List[Dict[str, Any]]]:
        assert self.actions is not None
        for i in range(self.num_envs):
            obs, self.buf_rews[i], terminated, truncated, self.buf_infos[i] = self.envs[i].step(
                self.actions[i]
            )
            self.buf_dones[i] = terminated or truncated
            self.buf_infos[i]["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[i]:
                self.buf_infos[i]["terminal_observation"] = obs
                obs, self.reset_infos[i] = self.envs[i].reset()
            self.buf_obs[i] = obs
        return (
            np.copy(self.buf_obs),
            np.copy(self.buf_rews),
            np.copy(self.buf_dones),
            deepcopy(self.buf_infos),
        )

    def step(self, actions: np.ndarray) -> Tuple[Any, np.ndarray, np.ndarray, List[Dict[str, Any]]]:
        self.step_async(actions)
        return self.step_wait()

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            obs, self.reset_infos[i] = self.envs[i].reset(seed=self._seeds[i])
            self.buf_obs[i] = obs
        self._seeds = [None] * self.num_envs
        return np.copy(self.buf_obs)

    def seed(self, seed: Optional[int] = None) -> List[Optional[int]]:
        if seed is None:
            seed = int(np.random.randint(0, 2**31 - 1))
        self._seeds = [seed + i for i in range(self.num_envs)]
        return self._seeds

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self) -> List[Optional[np.ndarray]]:
        if self.render_mode != "rgb_array":
            warnings.warn(
                f"The render mode is {self.render_mode}, but this method assumes it is "
                "`rgb_array` to obtain images."
            )
            return [None for _ in self.envs]
        return [env.render() for env in self.envs]

    def render(self, mode: Optional[str] = None) -> Optional[np.ndarray]:
        images = self.get_images()
        return None if images[0] is None else np.concatenate(images, axis=1)

    def _indices(self, indices: Any) -> List[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: Any = None) -> List[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for i in self._indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(
        self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any
    ) -> List[Any]:
        return [getattr(self.envs[i], method_name)(*args, **kwargs) for i in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> List[bool]:
        result = []
        for i in self._indices(indices):
            env, wrapped = self.envs[i], False
            while env is not None:
                if isinstance(env, wrapper_class):
                    wrapped = True
                    break
                env = getattr(env, "env", None) if not isinstance(env, DotEnv) else None
            result.append(wrapped)
        return result


def base_env(env: Any) -> DotEnv:
    """The DotEnv inside any wrappers."""
    while not isinstance(env, DotEnv):
        env = env.env
    return env
