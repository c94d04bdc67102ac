"""A frame replay buffer for off-policy learners (SAC, DQN, ...) whose rewards go stale.

An off-policy learner keeps transitions for many model versions; their AR3L rewards were
computed by the reward models of the time they were collected. :class:`FrameReplayBuffer`
keeps, next to the learner's own replay data, what is needed to reward the transitions again
with the newest models (``RelabelRewards``, :meth:`ar3l.Session.relabel`): the frame each
reward was computed from, its env id, episode id and step, the reward in use and the model
version that computed it. Numpy only; no learner framework is imported.

Typical use, next to a learner's buffer with the same capacity (slot ``i`` of one is slot
``i`` of the other)::

    buffer = ar3l.replay.FrameReplayBuffer(1_000_000, (84, 84, 3))
    ...
    # after a reset: the episode's step-0 frame, a comparison reference only
    buffer.add(first_frame, env_id, episode, 0, reset_info["ar3l_dual"], 0, sampleable=False)
    ...
    batch = stream.step(frames, steps=steps, env_ids=env_ids, episode_ids=episodes)
    slots = buffer.add(frames, env_ids, episodes, steps, batch.dual, batch.model_version)
    learner_buffer.store(slots, obs, actions, next_obs, dones)   # the learner's own data
    ...
    if update % 1000 == 0:
        buffer.relabel(session, min_jump=5)    # only when the models moved >= 5 versions
    sample = buffer.sample(256, rng)           # sample.indices, sample.rewards, ...
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence, Tuple

import numpy as np

from .types import REWARD_ARRAYS

__all__ = ["FrameReplayBuffer", "ReplaySample"]


@dataclass(frozen=True)
class ReplaySample:
    """A uniform sample of a :class:`FrameReplayBuffer` (copies, one entry per draw).

    Attributes:
        indices: int64 slots of the drawn items (index the learner's own arrays with them).
        frames: uint8 ``(batch, *frame_shape)`` frames.
        env_ids: object array of str env ids.
        episode_ids: object array of str episode ids.
        steps: int64 steps within their episodes.
        rewards: float32 rewards currently stored.
        model_versions: uint64 model versions that computed ``rewards``.
    """

    indices: np.ndarray
    frames: np.ndarray
    env_ids: np.ndarray
    episode_ids: np.ndarray
    steps: np.ndarray
    rewards: np.ndarray
    model_versions: np.ndarray


class FrameReplayBuffer:
    """A ring of frames with the AR3L rewards computed from them, which can be relabelled.

    Each slot holds one frame (uint8, ``frame_shape``; store it at the session's model size,
    ``input_height x input_width x 3``, so relabelling is the server's cheap path: no decode,
    no resize), the env id, episode id and step it was rewarded with, the reward in use
    (float32) and the model version that computed that reward. When full, :meth:`add`
    overwrites the oldest slots first (ring order), so the slot of an item is stable until
    it is evicted and a learner can keep its own data (observations, actions, dones) in
    arrays of the same capacity indexed by the slots :meth:`add` returns.

    :meth:`relabel` sends every held frame, ordered by (env id, episode id, step, insertion),
    through one ``RelabelRewards`` call and replaces the stored rewards with one signal of the
    newest model. The server rewards them as if they had just been sent to a session with no
    history, so each episode restarts at its first *held* step:

    * an episode whose early steps were evicted restarts at its first held step (the server
      treats it as an episode joined mid-way): that frame gets relative 0 (and, under the
      POTENTIAL absolute term, absolute term 0), and the next k - 1 steps compare with it
      instead of their own step t - k, so the relabelled rewards of those first frames
      differ from the live ones;
    * likewise, a step whose t - k frame is not held (evicted, or never added) is compared
      with the newest held frame at or before t - k (a gap), and a repeated step with the
      same reference as before.

    Frames of episodes held whole, from step 0, get under the same model version exactly the
    rewards the live ``ComputeRewards`` calls gave them (``relative`` bit for bit, the float
    fields within 1e-5). So add each episode's step-0 frame too (the reset frame the AR3L
    wrappers send, relative 0), although no transition uses its reward: pass
    ``sampleable=False`` and :meth:`sample` never draws it, but :meth:`relabel` sends it as the
    episode's reference. Without it every episode restarts at step 1.

    Attributes:
        capacity: The number of slots.
        frame_shape: The shape of one frame, e.g. ``(84, 84, 3)``.
        labelled_version: The model version of the last :meth:`relabel` call, or None before
            the first (then :attr:`label_version` is the oldest version held).
        last_relabel_failed: Items of the last relabel call that got a per-item error (their
            reward and version were kept).
        frames, env_ids, episode_ids, steps, rewards, model_versions, sampleable: The
            per-slot arrays (slots ``0 .. len(self) - 1`` are held), for reading; change them
            through :meth:`add` and :meth:`relabel`.
    """

    def __init__(self, capacity: int, frame_shape: Sequence[int]) -> None:
        """Args:
            capacity: Slots (items) held, at least 1. Memory is about
                ``capacity * prod(frame_shape)`` bytes for the frames (e.g. 21 KB per
                84 x 84 RGB frame: 1e5 slots = 2.1 GB), allocated up front.
            frame_shape: The shape of one frame, ``(H, W, 3)`` for RGB.
        """
        if int(capacity) < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity: int = int(capacity)
        self.frame_shape: Tuple[int, ...] = tuple(int(d) for d in frame_shape)
        self.frames = np.zeros((self.capacity, *self.frame_shape), dtype=np.uint8)
        self.env_ids = np.full(self.capacity, "", dtype=object)
        self.episode_ids = np.full(self.capacity, "", dtype=object)
        self.steps = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.model_versions = np.zeros(self.capacity, dtype=np.uint64)
        self.sampleable = np.zeros(self.capacity, dtype=bool)
        self._order = np.zeros(self.capacity, dtype=np.int64)  # insertion counter per slot
        self._added = 0
        self.labelled_version: Optional[int] = None
        self.last_relabel_failed: int = 0

    # ---- filling ---------------------------------------------------------------------------
    def __len__(self) -> int:
        """Items held (at most ``capacity``)."""
        return min(self._added, self.capacity)

    @property
    def added(self) -> int:
        """Items added since creation (evicted ones included)."""
        return self._added

    def add(
        self,
        frames: Any,
        env_ids: Any,
        episode_ids: Any,
        steps: Any,
        rewards: Any,
        model_versions: Any,
        sampleable: Any = True,
    ) -> np.ndarray:
        """Adds one item or a batch, overwriting the oldest slots when full.

        Args:
            frames: One frame of ``frame_shape`` or a batch ``(n, *frame_shape)`` (uint8).
            env_ids: The env id of each frame (str, ints become str), or one for all.
            episode_ids: The episode id of each frame, or one for all.
            steps: The step of each frame within its episode, or one for all.
            rewards: The reward in use for each frame (e.g. ``RewardBatch.dual``).
            model_versions: The model version that computed each reward (e.g.
                ``RewardBatch.model_version``), or one for all.
            sampleable: False for frames held only as comparison references (an episode's
                step-0 frame): relabelled like the others, never drawn by :meth:`sample`.
                One bool for all, or one per frame.

        Returns:
            int64 slots the items went to, in order.

        Raises:
            ValueError: for a frame of another shape or dtype, or lengths that differ.
        """
        frames = np.asarray(frames)
        if frames.dtype != np.uint8:
            raise ValueError(f"frames must be uint8, got {frames.dtype}")
        if frames.shape == self.frame_shape:
            frames = frames[None]
        if frames.shape[1:] != self.frame_shape:
            raise ValueError(
                f"frames must have shape {self.frame_shape} or (n, *{self.frame_shape}), got "
                f"{frames.shape}"
            )
        n = len(frames)
        envs = _ids(env_ids, n, "env_ids")
        episodes = _ids(episode_ids, n, "episode_ids")
        step_array = _column(steps, n, "steps", np.int64)
        if np.any(step_array < 0):
            raise ValueError("steps must be >= 0")
        reward_array = _column(rewards, n, "rewards", np.float32)
        version_array = _column(model_versions, n, "model_versions", np.uint64)
        sampleable_array = _column(sampleable, n, "sampleable", bool)
        if n > self.capacity:  # only the newest `capacity` items stay
            skip = n - self.capacity
            self._added += skip
            frames, envs, episodes = frames[skip:], envs[skip:], episodes[skip:]
            step_array, reward_array = step_array[skip:], reward_array[skip:]
            version_array, sampleable_array = version_array[skip:], sampleable_array[skip:]
            n = self.capacity
        order = np.arange(self._added, self._added + n, dtype=np.int64)
        slots = order % self.capacity
        self.frames[slots] = frames
        self.env_ids[slots] = envs
        self.episode_ids[slots] = episodes
        self.steps[slots] = step_array
        self.rewards[slots] = reward_array
        self.model_versions[slots] = version_array
        self.sampleable[slots] = sampleable_array
        self._order[slots] = order
        self._added += n
        return slots

    # ---- relabelling -----------------------------------------------------------------------
    @property
    def label_version(self) -> Optional[int]:
        """The version the held rewards count as labelled with: :attr:`labelled_version`
        after a relabel, else the oldest model version held (None when empty)."""
        if self.labelled_version is not None:
            return self.labelled_version
        if not len(self):
            return None
        return int(self.model_versions[: len(self)].min())

    def held_order(self) -> np.ndarray:
        """The held slots ordered by (env id, episode id, step, insertion): the order
        :meth:`relabel` sends them in (each episode's frames together, in step order)."""
        held = np.arange(len(self))
        if not held.size:
            return held
        _, env_codes = np.unique(self.env_ids[held], return_inverse=True)
        _, episode_codes = np.unique(self.episode_ids[held], return_inverse=True)
        keys = (self._order[held], self.steps[held], episode_codes, env_codes)
        return held[np.lexsort(keys)]

    def relabel(
        self,
        session: Any,
        min_jump: int = 1,
        *,
        force: bool = False,
        signal: str = "dual",
        chunk_frames: int = 1024,
        timeout: Optional[float] = None,
    ) -> int:
        """Rewards every held frame again with the session's newest model, when it is
        ``min_jump`` or more versions newer than :attr:`label_version` (or always with
        ``force``), and stores the chosen signal in place of the old rewards.

        One ``GetModelInfo`` call reads the session's current version; the relabel call
        then asks for at least that version (``min_version``), and every relabelled item
        records the version that scored the call. Items that get a per-item error (e.g. a
        step back within an episode) keep their reward and version; their count is in
        :attr:`last_relabel_failed`. See the class docstring for how evicted early steps of
        an episode change its first relabelled rewards.

        Args:
            session: An :class:`ar3l.Session` (anything with ``model_info()`` and
                ``relabel(...)``).
            min_jump: Relabel only when ``current - label_version >= min_jump``.
            force: Relabel whatever the versions.
            signal: The signal stored: "dual" (default), "absolute", "relative", or any
                float array of :class:`ar3l.RelabelBatch` (e.g. "absolute_term").
            chunk_frames: Frames per request message (see :meth:`ar3l.Session.relabel`).
            timeout: Deadline of the relabel call; None = the client's long timeout.

        Returns:
            How many items were relabelled (0 when the versions did not move enough).

        Raises:
            ValueError: for an unknown signal.
            AR3LError: the relabel call's errors (nothing is changed then).
        """
        if signal not in REWARD_ARRAYS:
            raise ValueError(f"signal must be one of {REWARD_ARRAYS}, got {signal!r}")
        if not len(self):
            return 0
        current = int(session.model_info().model_version)
        labelled = self.label_version
        if not force and labelled is not None and current - labelled < int(min_jump):
            return 0
        order = self.held_order()
        result = session.relabel(
            [self.frames[i] for i in order],  # views: pixels are copied message by message
            self.env_ids[order].tolist(),
            self.episode_ids[order].tolist(),
            self.steps[order],
            min_version=current,
            chunk_frames=chunk_frames,
            timeout=timeout,
        )
        ok = result.ok
        done = order[ok]
        self.rewards[done] = getattr(result, signal)[ok]
        self.model_versions[done] = result.model_version
        self.labelled_version = int(result.model_version)
        self.last_relabel_failed = int(len(order) - int(ok.sum()))
        return int(done.size)

    # ---- sampling --------------------------------------------------------------------------
    def sample(self, batch_size: int, rng: Optional[np.random.Generator] = None) -> ReplaySample:
        """Draws ``batch_size`` held sampleable items uniformly, with replacement.

        Args:
            batch_size: Items drawn, at least 1.
            rng: A ``numpy.random.Generator``; None = a fresh ``default_rng()``.

        Raises:
            ValueError: when no sampleable item is held or batch_size < 1.
        """
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        held = len(self)
        if self.sampleable[:held].all():
            pool = None
        else:
            pool = np.flatnonzero(self.sampleable[:held])
        if held == 0 or (pool is not None and pool.size == 0):
            raise ValueError("sample(): the FrameReplayBuffer holds no sampleable item")
        rng = np.random.default_rng() if rng is None else rng
        if pool is None:
            indices = rng.integers(0, held, size=int(batch_size)).astype(np.int64)
        else:
            indices = pool[rng.integers(0, pool.size, size=int(batch_size))].astype(np.int64)
        return ReplaySample(
            indices=indices,
            frames=self.frames[indices],
            env_ids=self.env_ids[indices],
            episode_ids=self.episode_ids[indices],
            steps=self.steps[indices],
            rewards=self.rewards[indices],
            model_versions=self.model_versions[indices],
        )


def _ids(value: Any, n: int, name: str) -> np.ndarray:
    """n str ids from one id or a sequence of n."""
    out = np.empty(n, dtype=object)
    if isinstance(value, (str, int, np.integer)):
        out[:] = str(value)
        return out
    items = list(value)
    if len(items) != n:
        raise ValueError(f"{name}: {len(items)} values for {n} frames")
    for i, item in enumerate(items):
        if not isinstance(item, (str, int, np.integer)) or isinstance(item, bool):
            raise ValueError(f"{name}[{i}]: expected a str id, got {type(item).__name__}")
        out[i] = str(item)
    return out


def _column(value: Any, n: int, name: str, dtype: Any) -> np.ndarray:
    """n values of dtype from a scalar or a sequence of n."""
    array = np.asarray(value)
    if array.ndim == 0:
        return np.full(n, array, dtype=dtype)
    if array.shape != (n,):
        raise ValueError(f"{name}: expected {n} values, got shape {array.shape}")
    return array.astype(dtype)
