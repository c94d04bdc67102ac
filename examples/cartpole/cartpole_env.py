"""CartPole as the VLM-AR3L paper uses it (Gym column of its Table 2), numpy only.

The dynamics are the classic cart-pole of Barto, Sutton and Anderson (1983) with Euler steps
of 20 ms: a cart of 1 kg on a track, a pole of 0.1 kg and half-length 0.5 m on an unactuated
hinge, gravity 9.8. What the paper's appendix fixes and how the rest was chosen (see
README.md, "The task"):

* **Policy input:** the 4-D state ``(x, x_dot, theta, theta_dot)`` (float32), theta in
  radians, 0 = upright.
* **Action:** one continuous value in [-1, 1], the force ``10 N * action`` on the cart (the
  paper's table says "Box([0,1]) scalar torque"; RL-VLM-F's code, which the paper modifies,
  uses Box(-1, 1) scaled by 10 N, and a symmetric range is what a balancing task needs).
* **Episodes:** start upright (every state component uniform in [-0.05, 0.05], as in
  RL-VLM-F and Gym), last exactly ``HORIZON`` = 100 steps and never end early: a falling pole
  comes to rest against a stop at ``THETA_STOP`` = 30 degrees and the cart against stops at
  ``X_STOP`` = +-1.92 m (RL-VLM-F clamps both the same way). Hitting a stop zeroes the
  velocity into it (RL-VLM-F keeps integrating it, so a clamped pole there carries an
  unbounded angular velocity that the state shows but the picture does not).
* **Success:** ``|theta| < 5 degrees`` at the end of the episode.
* **Ground truth:** ``-|theta_t|`` in degrees: the teacher's score, the oracle's reward and
  the evaluation's return; never the reward of an AR3L-trained agent.
* **Frames:** 200 x 200 RGB like the paper's labelled CartPole images
  (``vlm-pairs/CartPole-v1``): white background, a thin black track, a black 50 x 30 cart,
  a brown (202, 152, 101) pole 10 px wide and 125 px long, a blue-grey (129, 132, 203) axle.
  As in those images the view follows the cart (the cart is always drawn in the middle), so a
  frame shows the pole's angle and nothing else: exactly what the goal asks about.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "common"))
from vec_env import DummyVecEnv  # noqa: E402

GOAL = "balance the brown pole on the black cart to be upright"
HORIZON = 100
FRAME_SIDE = 200
SUCCESS_DEGREES = 5.0
THETA_STOP = math.radians(30.0)
X_STOP = 1.92
FORCE = 10.0

_GRAVITY = 9.8
_CART_MASS = 1.0
_POLE_MASS = 0.1
_HALF_LENGTH = 0.5
_DT = 0.02

# Picture geometry, in pixels of the 200 x 200 frame (row 0 at the top), measured on the
# dataset's frames: the track is row 159, the cart rows 144-174 and columns 75-125, the axle's
# centre pixel (152, 100), the pole 120 px long above the axle and 5 px below it.
_TRACK_ROW = 159
_CART_ROWS, _CART_COLS = (144, 175), (75, 126)
_AXLE_ROW, _AXLE_COL = 152.0, 100.0  # pygame's integer axle point (152, 100)
_POLE_HALF_W = 5.0
_POLE_LENGTH = 125.0  # 2 * half-length at 125 px per metre (the Gym scale at 600 px)
_AXLE_RADIUS = 5.0
_WHITE = np.array([255, 255, 255], np.float32)
_POLE_RGB = np.array([202, 152, 101], np.float32)
_AXLE_RGB = np.array([129, 132, 203], np.float32)
_SUPERSAMPLE = 3  # 3 x 3 samples per pixel: antialiased edges like the dataset's frames


def ground_truth(theta: float) -> float:
    """The task's ground-truth score of a state: ``-|theta|`` in degrees."""
    return -abs(math.degrees(theta))


def is_success(theta: float) -> bool:
    return abs(math.degrees(theta)) < SUCCESS_DEGREES


def _background() -> np.ndarray:
    """The frame without the pole: white, track line, cart."""
    image = np.full((FRAME_SIDE, FRAME_SIDE, 3), 255, np.uint8)
    image[_TRACK_ROW, :] = 0
    image[_CART_ROWS[0] : _CART_ROWS[1], _CART_COLS[0] : _CART_COLS[1]] = 0
    return image


_BACKGROUND = _background()
# Sample points of the rows/columns the pole can reach (a disc of its length round the axle).
_ROW0 = int(_AXLE_ROW - _POLE_LENGTH - 2)
_ROW1 = int(_AXLE_ROW + _POLE_HALF_W + 8)
# At the 30-degree stop the pole reaches 64 px left or right of the axle.
_COL0, _COL1 = 28, FRAME_SIDE - 28
_offsets = (np.arange(_SUPERSAMPLE) + 0.5) / _SUPERSAMPLE
_SY = (np.arange(_ROW0, _ROW1)[:, None] + _offsets[None, :]).reshape(-1)
_SX = (np.arange(_COL0, _COL1)[:, None] + _offsets[None, :]).reshape(-1)
# Coordinates relative to the axle, y pointing up.
_DY = (_AXLE_ROW - _SY)[:, None]
_DX = (_SX - _AXLE_COL)[None, :]
_AXLE_COVER = (
    (_DX**2 + _DY**2 <= _AXLE_RADIUS**2)
    .reshape(_ROW1 - _ROW0, _SUPERSAMPLE, _COL1 - _COL0, _SUPERSAMPLE)
    .mean(axis=(1, 3))
    .astype(np.float32)
)


def render(theta: float) -> np.ndarray:
    """The 200 x 200 x 3 uint8 RGB frame of a pole at angle ``theta`` (radians, clockwise
    positive: a positive angle leans the pole to the right, as in Gym)."""
    s, c = math.sin(theta), math.cos(theta)
    along = _DX * s + _DY * c  # distance along the pole from the axle
    across = _DX * c - _DY * s  # distance across it
    inside = (np.abs(across) <= _POLE_HALF_W) & (along >= -_POLE_HALF_W) & (along <= _POLE_LENGTH - _POLE_HALF_W)
    cover = (
        inside.reshape(_ROW1 - _ROW0, _SUPERSAMPLE, _COL1 - _COL0, _SUPERSAMPLE)
        .mean(axis=(1, 3))
        .astype(np.float32)
    )[:, :, None]
    image = _BACKGROUND.copy()
    region = image[_ROW0:_ROW1, _COL0:_COL1].astype(np.float32)
    region = region * (1.0 - cover) + _POLE_RGB * cover
    axle = _AXLE_COVER[:, :, None]
    region = region * (1.0 - axle) + _AXLE_RGB * axle
    image[_ROW0:_ROW1, _COL0:_COL1] = np.clip(np.rint(region), 0, 255).astype(np.uint8)
    return image


def downsample(frame: np.ndarray, side: int) -> np.ndarray:
    """Area-averages a 200 x 200 frame to ``side`` x ``side`` (side must divide 200): the
    model-size copy a learner keeps for relabelling. With an integer factor this is what the
    server's resize (OpenCV INTER_AREA) computes, up to rounding of the last bit."""
    factor = FRAME_SIDE // side
    if factor * side != FRAME_SIDE:
        raise ValueError(f"side {side} does not divide {FRAME_SIDE}")
    blocks = frame.reshape(side, factor, side, factor, 3).astype(np.float32).mean(axis=(1, 3))
    return np.clip(np.rint(blocks), 0, 255).astype(np.uint8)


class Box:
    """A minimal ``gymnasium.spaces.Box`` stand-in (gymnasium is not a Debian package here)."""

    def __init__(self, low: Any, high: Any, shape: Tuple[int, ...], dtype: Any = np.float32):
        self.low = np.full(shape, low, dtype)
        self.high = np.full(shape, high, dtype)
        self.shape = shape
        self.dtype = np.dtype(dtype)


class CartPoleEnv:
    """One CartPole env with the gymnasium API (``reset(seed) -> (obs, info)``,
    ``step(action) -> (obs, reward, terminated, truncated, info)``, ``render()``).

    The reward it returns is the ground truth ``-|theta|`` (degrees); ``info`` carries
    ``"ground_truth"`` (the same, for the scripted teacher), ``"theta_deg"`` and, on the last
    step, ``"success"``. ``truncated`` is True on step ``HORIZON``; ``terminated`` never.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    render_mode = "rgb_array"

    def __init__(self) -> None:
        self.observation_space = Box(-np.inf, np.inf, (4,))
        self.action_space = Box(-1.0, 1.0, (1,))
        self.state = np.zeros(4, np.float64)
        self.t = 0
        self._rng = np.random.default_rng()

    def reset(self, seed: Optional[int] = None, options: Any = None) -> Tuple[np.ndarray, Dict]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.state = self._rng.uniform(-0.05, 0.05, size=4)
        self.t = 0
        return self.state.astype(np.float32), self._info()

    def step(self, action: Any) -> Tuple[np.ndarray, float, bool, bool, Dict]:
        force = FORCE * float(np.clip(np.asarray(action, np.float64).reshape(-1)[0], -1.0, 1.0))
        x, x_dot, theta, theta_dot = self.state
        cos, sin = math.cos(theta), math.sin(theta)
        total = _CART_MASS + _POLE_MASS
        temp = (force + _POLE_MASS * _HALF_LENGTH * theta_dot**2 * sin) / total
        theta_acc = (_GRAVITY * sin - cos * temp) / (
            _HALF_LENGTH * (4.0 / 3.0 - _POLE_MASS * cos**2 / total)
        )
        x_acc = temp - _POLE_MASS * _HALF_LENGTH * theta_acc * cos / total
        x, x_dot = x + _DT * x_dot, x_dot + _DT * x_acc
        theta, theta_dot = theta + _DT * theta_dot, theta_dot + _DT * theta_acc
        if abs(x) > X_STOP:  # the cart stops against the end of the track
            x = math.copysign(X_STOP, x)
            if x * x_dot > 0:
                x_dot = 0.0
        if abs(theta) > THETA_STOP:  # a fallen pole rests against its stop
            theta = math.copysign(THETA_STOP, theta)
            if theta * theta_dot > 0:
                theta_dot = 0.0
        self.state = np.array([x, x_dot, theta, theta_dot])
        self.t += 1
        truncated = self.t >= HORIZON
        info = self._info()
        if truncated:
            info["success"] = is_success(theta)
        return self.state.astype(np.float32), ground_truth(theta), False, truncated, info

    def render(self) -> np.ndarray:
        return render(float(self.state[2]))

    def _info(self) -> Dict[str, Any]:
        theta = float(self.state[2])
        return {"ground_truth": ground_truth(theta), "theta_deg": math.degrees(theta)}

    def close(self) -> None:
        pass


class VecCartPole(DummyVecEnv):
    """N CartPole envs with stable-baselines3 ``DummyVecEnv`` semantics
    (``examples/common/vec_env.py``): ``step_wait`` resets a finished env itself and puts its
    last observation in ``infos[i]["terminal_observation"]`` (and the last frame in
    ``infos[i]["terminal_frame"]`` when the envs are wrapped in
    ``ar3l.wrappers.TerminalFrameWrapper``); ``last_images`` holds the frames of the last
    ``get_images()``."""
