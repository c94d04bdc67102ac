"""The RingWorld learner: tabular Q-learning over N vectorised envs, with n-step returns.

State = the env's observation (the position, 0..11); three discrete choices mapped to the
env's continuous action: stay (0.0), clockwise (+1.0), counter-clockwise (-1.0).
Epsilon-greedy behaviour, ties broken at random. With ``n_step=1`` it is Watkins' one-step
Q-learning; with ``n_step=n`` the target is the uncorrected n-step return
``r_t + g r_{t+1} + ... + g^(n-1) r_{t+n-1} + g^n max_a Q(s_{t+n}, a)``, which credits a
reward that arrives up to n steps late to the action that caused it.

The agent learns only from the rewards it is given (the demo gives it the AR3L service's
rewards); it never sees the env's own reward. RingWorld never terminates: at a truncation
the target bootstraps from the truncated state (the time limit is not part of the state).
"""

from __future__ import annotations

from collections import deque
from typing import Deque, List, Optional, Sequence, Tuple

import numpy as np

#: Env action of each discrete choice: stay, clockwise, counter-clockwise.
ACTION_VALUES = np.array([0.0, 1.0, -1.0], dtype=np.float32)


class TabularQAgent:
    """Epsilon-greedy tabular Q-learning with n-step returns for a vectorised env."""

    def __init__(
        self,
        n_states: int,
        n_envs: int,
        *,
        epsilon: float = 0.1,
        learning_rate: float = 0.1,
        gamma: float = 0.95,
        n_step: int = 1,
        seed: Optional[int] = None,
    ) -> None:
        if n_step < 1:
            raise ValueError("n_step must be >= 1")
        self.n_states = int(n_states)
        self.n_envs = int(n_envs)
        self.epsilon = float(epsilon)
        self.learning_rate = float(learning_rate)
        self.gamma = float(gamma)
        self.n_step = int(n_step)
        self.rng = np.random.default_rng(seed)
        self.q = np.zeros((self.n_states, len(ACTION_VALUES)), dtype=np.float64)
        # Per env: the last n (state, action, reward) transitions not yet updated.
        self._pending: List[Deque[Tuple[int, int, float]]] = [deque() for _ in range(n_envs)]
        self._discounts = self.gamma ** np.arange(self.n_step)
        self.updates = 0
        #: Rewards the agent learned from (sum, count): what the demo checks it was given.
        self.reward_sum = 0.0
        self.reward_count = 0

    # ---- acting -----------------------------------------------------------------------------
    def greedy(self, states: Sequence[int], rng: Optional[np.random.Generator] = None) -> np.ndarray:
        """Greedy choices (ties at random) for `states`."""
        rng = rng or self.rng
        q = self.q[np.asarray(states, dtype=np.int64)]
        noise = rng.random(q.shape) * 1e-9  # random tie-break among equal values
        best = q.max(axis=1, keepdims=True)
        return np.argmax(np.where(q >= best - 1e-12, 1.0 + noise, 0.0), axis=1)

    def act(self, states: Sequence[int]) -> np.ndarray:
        """Epsilon-greedy choices for `states` (indices into ACTION_VALUES)."""
        choices = self.greedy(states)
        explore = self.rng.random(len(choices)) < self.epsilon
        choices[explore] = self.rng.integers(len(ACTION_VALUES), size=int(explore.sum()))
        return choices

    @staticmethod
    def to_env_actions(choices: np.ndarray) -> np.ndarray:
        """The (N, 1) float32 env actions of `choices`."""
        return ACTION_VALUES[np.asarray(choices)].reshape(-1, 1)

    # ---- learning ---------------------------------------------------------------------------
    def observe(
        self,
        states: Sequence[int],
        choices: Sequence[int],
        rewards: Sequence[float],
        next_states: Sequence[int],
        dones: Sequence[bool],
    ) -> None:
        """Learns from one vectorised step. `next_states[i]` is the state the step led to
        (for a finished episode: its last state, not the next episode's first); `dones[i]`
        ends env i's episode (truncation: the n-step window is flushed, bootstrapping from
        the last state)."""
        for i in range(self.n_envs):
            r = float(rewards[i])
            if not np.isfinite(r):
                raise ValueError(f"reward {r} for env {i}: the agent needs finite rewards")
            self.reward_sum += r
            self.reward_count += 1
            window = self._pending[i]
            window.append((int(states[i]), int(choices[i]), r))
            nxt = int(next_states[i])
            if len(window) == self.n_step:
                self._update_head(window, nxt)
            if dones[i]:
                while window:
                    self._update_head(window, nxt)

    def _update_head(self, window: Deque[Tuple[int, int, float]], bootstrap_state: int) -> None:
        """Updates the oldest transition of `window` with the return of the rewards held
        after it and the bootstrap from `bootstrap_state`, then drops it."""
        m = len(window)
        ret = 0.0
        for j, (_, _, r) in enumerate(window):
            ret += self._discounts[j] * r
        ret += self.gamma**m * self.q[bootstrap_state].max()
        s, a, _ = window.popleft()
        self.q[s, a] += self.learning_rate * (ret - self.q[s, a])
        self.updates += 1

    def end_all(self, bootstrap_states: Sequence[int]) -> None:
        """Flushes every env's window (end of training)."""
        for i in range(self.n_envs):
            while self._pending[i]:
                self._update_head(self._pending[i], int(bootstrap_states[i]))

    # ---- inspection -------------------------------------------------------------------------
    def policy_summary(self) -> str:
        """One letter per state: '>' clockwise, '<' counter-clockwise, '.' stay."""
        letters = np.array([".", ">", "<"])
        return "".join(letters[np.argmax(self.q, axis=1)])
