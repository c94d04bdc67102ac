"""RingWorld (the VLM-AR3L paper's Figure 2) with the gymnasium API, drawn with numpy only.

* 12 positions on a ring. Position 0 is at the top; position p + 1 is one twelfth of a turn
  clockwise from p.
* Action: one float in [-1, 1] with a dead zone of +-0.33: a > 0.33 moves one position
  clockwise, a < -0.33 one position counter-clockwise, anything in between stays.
* Episodes last 200 steps (``truncated``); the env never terminates.
* ``render()`` (``render_mode="rgb_array"``) returns a 256x256x3 uint8 frame: white
  background, grey ring, 12 dark tick marks, an orange agent disc at the current position.
* Observation: the position as an int64 array of shape (1,) (what a tabular learner needs;
  the rewards AR3L gives come from the rendered frames, not from this).
* The env's own reward is the clockwise displacement of the step (+1, 0 or -1). The demo
  uses it only to report the ground-truth return; the agent never sees it.
* ``info["position"]`` is the position after the step (and after a reset): the ground truth
  the scripted teacher labels pairs with (``--scripted-cyclic-period 12``).

``VecRingWorld`` is a small vectorised env with stable-baselines3 ``DummyVecEnv`` semantics
(``reset() -> obs``, ``step_async``/``step_wait -> (obs, rewards, dones, infos)``, finished
envs reset inside ``step_wait`` with ``infos[i]["terminal_observation"]`` and
``reset_infos[i]``, ``get_images()``), so that ``ar3l.wrappers.AR3LVecEnvWrapper`` wraps it
exactly as it would wrap SB3's. Wrap each env with ``ar3l.wrappers.TerminalFrameWrapper`` so
that the last frame of an episode reaches the reward server.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "common"))
from vec_env import DummyVecEnv  # noqa: E402

POSITIONS = 12
EPISODE_STEPS = 200
DEAD_ZONE = 0.33
FRAME_SIDE = 256
GOAL = "Keep moving clockwise around the ring."


class Box:
    """Just enough of ``gymnasium.spaces.Box`` (gymnasium is not needed)."""

    def __init__(self, low: Any, high: Any, shape: Tuple[int, ...], dtype: Any) -> None:
        self.low = np.full(shape, low, dtype=dtype)
        self.high = np.full(shape, high, dtype=dtype)
        self.shape = shape
        self.dtype = np.dtype(dtype)

    def sample(self, rng: Optional[np.random.Generator] = None) -> np.ndarray:
        rng = rng or np.random.default_rng()
        if np.issubdtype(self.dtype, np.integer):
            return rng.integers(self.low, self.high + 1).astype(self.dtype)
        return rng.uniform(self.low, self.high).astype(self.dtype)

    def contains(self, x: Any) -> bool:
        x = np.asarray(x)
        return x.shape == self.shape and bool(np.all(x >= self.low) and np.all(x <= self.high))


def move_of(action: Any) -> int:
    """+1 (clockwise), -1 (counter-clockwise) or 0 (stay) for an action in [-1, 1]."""
    a = float(np.asarray(action).reshape(-1)[0])
    a = min(1.0, max(-1.0, a))
    if a > DEAD_ZONE:
        return 1
    if a < -DEAD_ZONE:
        return -1
    return 0


def clockwise_delta(first: int, second: int) -> int:
    """Signed steps from `first` to `second` on the ring, in (-6, 6]."""
    d = (int(second) - int(first)) % POSITIONS
    return d - POSITIONS if d > POSITIONS // 2 else d


def _disc(image: np.ndarray, cy: float, cx: float, radius: float, color: Sequence[int]) -> None:
    h, w = image.shape[:2]
    y0, y1 = max(0, int(cy - radius - 1)), min(h, int(cy + radius + 2))
    x0, x1 = max(0, int(cx - radius - 1)), min(w, int(cx + radius + 2))
    yy, xx = np.mgrid[y0:y1, x0:x1]
    mask = (yy - cy) ** 2 + (xx - cx) ** 2 <= radius**2
    image[y0:y1, x0:x1][mask] = color


def _draw_ring(size: int) -> np.ndarray:
    image = np.full((size, size, 3), 255, dtype=np.uint8)
    c = (size - 1) / 2.0
    radius = size * 3 / 8
    yy, xx = np.mgrid[0:size, 0:size]
    dist = np.hypot(yy - c, xx - c)
    image[np.abs(dist - radius) <= max(2, size // 32) / 2] = (150, 150, 150)
    for p in range(POSITIONS):  # tick marks across the ring
        angle = 2 * math.pi * p / POSITIONS
        for r in np.linspace(radius * 0.85, radius * 1.15, 40):
            _disc(image, c - r * math.cos(angle), c + r * math.sin(angle), 1.2, (90, 90, 90))
    return image


def render_position(position: int, size: int = FRAME_SIDE) -> np.ndarray:
    """The RingWorld frame of `position` (a fresh (size, size, 3) uint8 array)."""
    image = _draw_ring(size)
    c = (size - 1) / 2.0
    radius = size * 3 / 8
    angle = 2 * math.pi * (int(position) % POSITIONS) / POSITIONS
    _disc(image, c - radius * math.cos(angle), c + radius * math.sin(angle), size / 14,
          (255, 140, 0))
    return image


_FRAMES: Dict[int, np.ndarray] = {}


def frame_of(position: int) -> np.ndarray:
    """The cached (read-only) 256x256 frame of `position`: there are only 12 distinct ones."""
    position = int(position) % POSITIONS
    frame = _FRAMES.get(position)
    if frame is None:
        frame = render_position(position)
        frame.setflags(write=False)
        _FRAMES[position] = frame
    return frame


class RingWorldEnv:
    """RingWorld with the gymnasium ``Env`` API (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: Optional[str] = "rgb_array",
        max_steps: int = EPISODE_STEPS,
        start: Optional[int] = None,
    ) -> None:
        """Args:
            render_mode: "rgb_array" (render() returns the frame) or None.
            max_steps: Steps per episode (truncated after them).
            start: The start position of every episode; None = uniformly random (from the
                seed given to ``reset``). ``reset(options={"start": p})`` overrides it.
        """
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.start = start
        self.action_space = Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = Box(0, POSITIONS - 1, (1,), np.int64)
        self.spec = None
        self.np_random = np.random.default_rng()
        self.position = 0
        self.t = 0

    @property
    def unwrapped(self) -> "RingWorldEnv":
        return self

    def _obs(self) -> np.ndarray:
        return np.array([self.position], dtype=np.int64)

    def _info(self) -> Dict[str, Any]:
        return {"position": self.position, "t": self.t}

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[Dict[str, Any]] = None
    ) -> Tuple[np.ndarray, Dict[str, Any]]:
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        start = (options or {}).get("start", self.start)
        if start is None:
            start = int(self.np_random.integers(POSITIONS))
        self.position = int(start) % POSITIONS
        self.t = 0
        return self._obs(), self._info()

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict[str, Any]]:
        move = move_of(action)
        self.position = (self.position + move) % POSITIONS
        self.t += 1
        truncated = self.t >= self.max_steps
        return self._obs(), float(move), False, truncated, self._info()

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode != "rgb_array":
            return None
        return frame_of(self.position)

    def close(self) -> None:
        pass


class VecRingWorld(DummyVecEnv):
    """N RingWorld envs with stable-baselines3 ``DummyVecEnv`` semantics (see the module
    docstring and ``examples/common/vec_env.py``)."""
