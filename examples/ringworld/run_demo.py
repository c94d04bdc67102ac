#!/usr/bin/python3
"""`make demo`: RL on RingWorld with rewards from the AR3L service (the paper's Figure 2).

It starts an ``ar3l-reward-server`` and an ``ar3l-labeler`` (the scripted RingWorld teacher by
default; a real VLM with ``--vlm gemini|openai|anthropic``) on free loopback ports with a
temporary database, then trains tabular Q-learning agents on RingWorld four ways — absolute
reward only (alpha = 1), relative only (alpha = 0), dual (alpha = 0.5, the paper's form
``0.5 * absolute(x_t) + 0.5 * relative``) and dual_potential (alpha = 0.5 with the session's
``absolute_term = ABSOLUTE_TERM_POTENTIAL``: the absolute term is the potential-based shaping
``(gamma * absolute(x_t) - absolute(x_prev)) / 2`` with gamma = the agent's discount, which
leaves the relative reward's optimal policies unchanged) — several seeds each, all sessions
concurrently on the one server. Each agent learns only from the service's reward
(``AR3LVecEnvWrapper`` over a vectorised RingWorld); the env's own reward (clockwise
displacement) is only logged. Greedy evaluation episodes (ground truth only, no service)
measure clockwise progress per step. At the end: a table, ``demo-results/ringworld.json`` and
``demo-results/ringworld.png``; the server and labeler are stopped (also on Ctrl-C).

See examples/ringworld/README.md for the choices (k = 1, one-step Q-learning) and results.
``AR3L_DEMO_DEBUG=1`` keeps the temporary directory (database, server and labeler logs) and
prints how long each child took to stop.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Deque, Dict, List, Optional, Sequence

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
for _entry in (REPO / "clients" / "python", REPO / "build" / "python"):
    if str(_entry) not in sys.path:
        sys.path.append(str(_entry))

import numpy as np  # noqa: E402

sys.path.insert(0, str(HERE.parent / "common"))

from agents import TabularQAgent  # noqa: E402
from demo_services import (  # noqa: E402
    DemoError,
    Interrupted,
    add_labeler_arguments,
    cpu_seconds,
    find_binaries,
    labeler_fields,
    labeler_line,
    labeler_stats,
    running_services,
    stop_on_signals,
)
from ringworld_env import (  # noqa: E402
    EPISODE_STEPS,
    GOAL,
    POSITIONS,
    RingWorldEnv,
    VecRingWorld,
    clockwise_delta,
    frame_of,
    move_of,
)


@dataclass(frozen=True)
class Variant:
    """How a run's session makes the dual reward the agent learns from:
    ``alpha * absolute_term + (1 - alpha) * relative``."""

    #: Weight of the absolute term (SessionConfig.alpha).
    alpha: float
    #: SessionConfig.absolute_term: "ABSOLUTE_TERM_LEVEL" (the paper's absolute(x_t); the
    #: server's default, not sent) or "ABSOLUTE_TERM_POTENTIAL" ((gamma * absolute(x_t) -
    #: absolute(x_prev)) / 2, sent with potential_gamma = the agent's discount).
    absolute_term: str = "ABSOLUTE_TERM_LEVEL"

    @property
    def potential(self) -> bool:
        return self.absolute_term == "ABSOLUTE_TERM_POTENTIAL"


#: The variants a demo can run (all by default), by name.
VARIANTS: Dict[str, Variant] = {
    "absolute": Variant(1.0),
    "relative": Variant(0.0),
    "dual": Variant(0.5),
    "dual_potential": Variant(0.5, "ABSOLUTE_TERM_POTENTIAL"),
}



@dataclass
class DemoConfig:
    """Everything a demo run depends on (written into the JSON results)."""

    seeds: List[int] = field(default_factory=lambda: [1, 2, 3])
    variants: List[str] = field(default_factory=lambda: list(VARIANTS))
    env_steps: int = 12_000  # per run, summed over its envs
    n_envs: int = 8
    k: int = 1
    n_step: int = 1
    epsilon: float = 0.1
    learning_rate: float = 0.1
    gamma: float = 0.95
    input_side: int = 48  # model input (frames are rendered at 256x256; cnn needs >= 47)
    ensemble_size: int = 3
    tau: float = 0.52
    reward_learning_rate: float = 1e-3  # Adam lr of the reward models (server default 3e-4)
    inference_precision: str = ""  # "" = the server's default (fp32); "bf16"
    pairs_per_1000_steps: int = 50
    updates_per_1000_steps: int = 50
    eval_every: int = 1_000  # env steps between greedy evaluations
    pace_every: int = 200  # env steps between checks that the online trainer keeps up
    pace_slack_updates: int = 40  # how far behind its schedule it may fall (server cap: 500)
    backend: str = "scripted"
    model: str = ""
    prompt: str = "S1"
    api_key_env: str = ""
    vlm_requests_per_minute: int = 0
    vlm_max_queries: int = 0  # the labeler's VLM query budget (0 = none)
    labeler_in_flight: int = 8
    # Label efficiency (examples/ringworld/labels_to_success.py): the sessions' query
    # selection, the scripted teacher's flip probability, and the greedy progress that counts
    # as success (labels stored when an evaluation first reaches it are reported).
    query_strategy: str = "uniform"
    query_uniform_share: Optional[float] = None  # None: the server's default (0.2)
    audit_fraction: Optional[float] = None  # None: the server's default (0.1)
    scripted_mistake: float = 0.0
    success_progress: float = 0.9


def evaluate(agent: TabularQAgent, rng: np.random.Generator, steps: int = EPISODE_STEPS) -> float:
    """Greedy clockwise progress per step: one episode from every start position (run side
    by side), ground truth only (the service is not called). RingWorldEnv's rules: a move
    of ``move_of(action)`` positions per step."""
    positions = np.arange(POSITIONS)
    total = 0
    for _ in range(steps):
        actions = agent.to_env_actions(agent.greedy(positions, rng))
        moves = np.array([move_of(a) for a in actions])
        positions = (positions + moves) % POSITIONS
        total += int(moves.sum())
    return total / (POSITIONS * steps)


@dataclass
class Run:
    """One (variant, seed) training run; its fields are read by the progress printer."""

    variant: str
    seed: int
    alpha: float
    absolute_term: str = "ABSOLUTE_TERM_LEVEL"  # Variant.absolute_term
    potential_gamma: Optional[float] = None  # sent with ABSOLUTE_TERM_POTENTIAL only
    session_id: str = ""
    env_steps: int = 0
    model_version: int = 0
    progress: float = float("nan")  # latest greedy evaluation
    curve_steps: List[int] = field(default_factory=list)
    curve_progress: List[float] = field(default_factory=list)
    train_episode_returns: List[float] = field(default_factory=list)
    final_progress: float = float("nan")
    final_return: float = float("nan")
    policy: str = ""
    agent_reward_sum: float = 0.0
    agent_reward_count: int = 0
    service_reward_sum: float = 0.0  # the same rewards, as the wrapper received them
    reward_mismatches: int = 0  # steps where the agent's reward was not the service's
    shaping_check: Dict[str, Any] = field(default_factory=dict)  # ShapingCheck (POTENTIAL)
    reward_model: Dict[str, Any] = field(default_factory=dict)  # probe_reward_model()
    reward_by_move: List[float] = field(default_factory=lambda: [math.nan] * 3)
    train_updates: int = 0
    waiting_s: float = 0.0
    wall_s: float = 0.0
    done: bool = False
    error: Optional[str] = None
    counters: Dict[str, int] = field(default_factory=dict)
    labels_used: int = 0
    labels_at_success: Optional[int] = None  # labels stored when progress first >= success
    steps_at_success: Optional[int] = None


def train(run: Run, client: Any, config: DemoConfig, stop: threading.Event) -> None:
    """Trains one agent; fills `run`. Any exception ends up in ``run.error``."""
    from ar3l.wrappers import AR3LVecEnvWrapper, TerminalFrameWrapper

    started = time.monotonic()
    try:
        session = client.create_session(
            GOAL,
            session_id=f"ringworld-{run.variant}-s{run.seed}",
            alpha=run.alpha,
            tau=config.tau,
            k=config.k,
            learning_rate=config.reward_learning_rate,
            ensemble_size=config.ensemble_size,
            input_width=config.input_side,
            input_height=config.input_side,
            pairs_per_1000_steps=config.pairs_per_1000_steps,
            updates_per_1000_steps=config.updates_per_1000_steps,
            seed=run.seed,
            **absolute_term_fields(run),
            **selection_fields(config),
            **({"inference_precision": config.inference_precision}
               if config.inference_precision else {}),
        )
        run.session_id = session.id
        check_effective_config(session, run)
        n = config.n_envs
        venv = VecRingWorld(
            [lambda: TerminalFrameWrapper(RingWorldEnv()) for _ in range(n)],
            seed=1000 * run.seed,
        )
        # reward="dual": the service's dual reward alpha * absolute_term + (1 - alpha) *
        # relative, i.e. exactly the absolute reward at alpha = 1 and the relative one at
        # alpha = 0; absolute_term is absolute(x_t) (LEVEL) or, for dual_potential, the shaped
        # (gamma * absolute(x_t) - absolute(x_prev)) / 2 (POTENTIAL).
        env = AR3LVecEnvWrapper(
            venv,
            session,
            reward="dual",
            env_ids=[f"{run.variant}-s{run.seed}-env{i}" for i in range(n)],
            ground_truth_key="position",  # for the scripted teacher (a VLM ignores it)
            stream=True,
        )
        agent = TabularQAgent(
            POSITIONS,
            n,
            epsilon=config.epsilon,
            learning_rate=config.learning_rate,
            gamma=config.gamma,
            n_step=config.n_step,
            seed=run.seed,
        )
        eval_rng = np.random.default_rng(10_000 + run.seed)
        episode_return = np.zeros(n)
        # The service's reward of the last steps by what the step really did (ccw, stay, cw).
        window: List[Deque[float]] = [deque(maxlen=400) for _ in range(3)]
        next_pace = config.pace_every
        shaping = ShapingCheck(run) if run.potential_gamma is not None else None
        try:
            obs = env.reset()
            if shaping is not None:
                shaping.episode_starts(env.reset_infos, range(n))
                if shaping.first_frame_nonzero:  # e.g. a server that ignores absolute_term
                    raise DemoError(
                        f"{session.id}: the reset frames got dual rewards "
                        f"{[info['ar3l_dual'] for info in env.reset_infos]}, but under "
                        "ABSOLUTE_TERM_POTENTIAL an episode's first frame gets 0"
                    )
            states = obs[:, 0].astype(np.int64)
            next_eval = 0
            while run.env_steps < config.env_steps:
                if stop.is_set():
                    return
                if run.env_steps >= next_eval:
                    run.progress = evaluate(agent, eval_rng)
                    run.curve_steps.append(run.env_steps)
                    run.curve_progress.append(run.progress)
                    next_eval += config.eval_every
                    if run.labels_at_success is None and run.progress >= config.success_progress:
                        run.labels_at_success = int(client.stats(session.id).counters.labels)
                        run.steps_at_success = run.env_steps
                choices = agent.act(states)
                obs, rewards, dones, infos = env.step(agent.to_env_actions(choices))
                # The agent's reward is the service's (the wrapper replaced the env's); the
                # env's own reward is kept in info["original_env_rew"] and only logged.
                next_states = np.array(
                    [
                        int(info["terminal_observation"][0]) if done else int(o[0])
                        for o, done, info in zip(obs, dones, infos)
                    ]
                )
                agent.observe(states, choices, rewards, next_states, dones)
                service = np.array([info["ar3l_dual"] for info in infos], dtype=np.float32)
                run.reward_mismatches += int(np.sum(service != rewards))
                run.service_reward_sum += float(service.sum())
                if shaping is not None:
                    shaping.steps(infos)
                    shaping.episode_starts(env.reset_infos, np.flatnonzero(dones))
                for i, info in enumerate(infos):
                    move = clockwise_delta(states[i], next_states[i])  # what the step did
                    window[move + 1].append(float(rewards[i]))
                    episode_return[i] += info["original_env_rew"]  # logged, never learned from
                    if dones[i]:
                        run.train_episode_returns.append(float(episode_return[i]))
                        episode_return[i] = 0.0
                states = obs[:, 0].astype(np.int64)
                run.env_steps += n
                run.model_version = int(infos[0]["ar3l_model_version"])
                run.reward_by_move = [float(np.mean(w)) if w else math.nan for w in window]
                if run.env_steps >= next_pace:
                    pace(session, run, config, stop)
                    next_pace += config.pace_every
            agent.end_all(states)
        finally:
            env.close()
        if shaping is not None:
            run.shaping_check = shaping.summary()
        run.final_progress = evaluate(agent, eval_rng)
        run.final_return = run.final_progress * EPISODE_STEPS
        run.progress = run.final_progress
        run.curve_steps.append(run.env_steps)
        run.curve_progress.append(run.final_progress)
        run.policy = agent.policy_summary()
        run.agent_reward_sum = agent.reward_sum
        run.agent_reward_count = agent.reward_count
        # Its figures collected, the session goes: the server stops training it (its backlog
        # of scheduled updates would only take CPU from the runs still going).
        collect_counters(run, client)
        run.reward_model = probe_reward_model(session, run, config)
        session.delete()
    except Exception as error:  # noqa: BLE001 - reported by the main thread
        if not stop.is_set():
            run.error = f"{type(error).__name__}: {error}"
    finally:
        run.wall_s = time.monotonic() - started
        run.done = True


def selection_fields(config: DemoConfig) -> Dict[str, Any]:
    """The SessionConfig fields of the label-efficiency settings that differ from the
    server's defaults (none by default, so `make demo` creates its sessions as before)."""
    fields: Dict[str, Any] = {}
    if config.query_strategy != "uniform":
        fields["query_strategy"] = config.query_strategy
    if config.query_uniform_share is not None:
        fields["query_uniform_share"] = config.query_uniform_share
    if config.audit_fraction is not None:
        fields["audit_fraction"] = config.audit_fraction
    return fields


def absolute_term_number(variant: str) -> int:
    """The SessionConfig.AbsoluteTerm number of `variant`'s absolute term (the client passes
    fields to protobuf, which takes enum numbers, not names)."""
    from ar3l_pb.v1 import reward_service_pb2

    enum = getattr(reward_service_pb2.SessionConfig, "AbsoluteTerm", None)
    if enum is None:
        raise DemoError(
            "the generated Python stubs have no SessionConfig.absolute_term (needed by "
            f"{variant}): rebuild them with `make build`"
        )
    return int(enum.Value(VARIANTS[variant].absolute_term))


def absolute_term_fields(run: Run) -> Dict[str, Any]:
    """The SessionConfig fields of the run's absolute term: none for LEVEL (the server's
    default, so those sessions are created exactly as before); ``absolute_term`` and
    ``potential_gamma`` for POTENTIAL."""
    if run.potential_gamma is None:
        return {}
    return {"absolute_term": absolute_term_number(run.variant),
            "potential_gamma": run.potential_gamma}  # fmt: skip


def check_effective_config(session: Any, run: Run) -> None:
    """A server that does not know ``absolute_term`` would ignore the field (an unknown
    field) and give the LEVEL reward: the session's effective config must echo it."""
    if run.potential_gamma is None:
        return
    config = session.config
    want = absolute_term_number(run.variant)
    gamma = float(np.float32(run.potential_gamma))
    if config.absolute_term != want or not math.isclose(config.potential_gamma, gamma,
                                                        abs_tol=1e-6):  # fmt: skip
        raise DemoError(
            f"session {session.id} has absolute_term {config.absolute_term} and "
            f"potential_gamma {config.potential_gamma}, not {want} and {gamma}: the reward "
            "server predates SessionConfig.absolute_term (rebuild it with `make build`)"
        )


class ShapingCheck:
    """Checks every reward of a POTENTIAL session against the formula, from the rewards the
    wrapper reports: dual(x_t) = alpha * (gamma * absolute(x_t) - absolute(x_prev)) / 2 +
    (1 - alpha) * relative(x_t), where x_prev is the env's previous frame in the episode (for
    an episode's first agent step: the reset frame, which the wrapper sends as step 0 and
    whose rewards go to ``reset_infos``, not to the agent; its dual must be 0, the first-frame
    rule). ``absolute`` is the raw score of each frame, as the server scored it then; a step
    whose model version differs from its previous frame's is counted apart (the server may
    score x_prev with either snapshot), not checked."""

    TOLERANCE = 1e-5  # float32 arithmetic on numbers in [-1, 1]

    def __init__(self, run: Run) -> None:
        assert run.potential_gamma is not None
        self.alpha = float(np.float32(run.alpha))
        self.gamma = float(np.float32(run.potential_gamma))
        self.prev_absolute: Dict[int, float] = {}
        self.prev_version: Dict[int, int] = {}
        self.checked = 0
        self.mismatches = 0
        self.max_error = 0.0
        self.version_changes = 0
        self.version_change_max_error = 0.0
        self.first_frames = 0
        self.first_frame_nonzero = 0
        self.terms: List[float] = []  # the shaped terms of the checked steps (for the stats)

    def episode_starts(self, reset_infos: Sequence[Dict[str, Any]], envs: Any) -> None:
        for i in envs:
            info = reset_infos[int(i)]
            self.first_frames += 1
            if info["ar3l_dual"] != 0.0:
                self.first_frame_nonzero += 1
            self.prev_absolute[int(i)] = float(info["ar3l_absolute"])
            self.prev_version[int(i)] = int(info["ar3l_model_version"])

    def steps(self, infos: Sequence[Dict[str, Any]]) -> None:
        for i, info in enumerate(infos):
            absolute, version = float(info["ar3l_absolute"]), int(info["ar3l_model_version"])
            term = (self.gamma * absolute - self.prev_absolute[i]) / 2
            want = self.alpha * term + (1 - self.alpha) * float(info["ar3l_relative"])
            error = abs(float(info["ar3l_dual"]) - want)
            if version != self.prev_version[i]:
                self.version_changes += 1
                self.version_change_max_error = max(self.version_change_max_error, error)
            else:
                self.checked += 1
                self.max_error = max(self.max_error, error)
                self.mismatches += int(error > self.TOLERANCE)
                self.terms.append(term)
            self.prev_absolute[i], self.prev_version[i] = absolute, version

    def summary(self) -> Dict[str, Any]:
        terms = np.asarray(self.terms) if self.terms else np.zeros(1)
        return {
            "formula": "dual = alpha * (gamma * absolute(x_t) - absolute(x_prev)) / 2 + "
            "(1 - alpha) * relative(x_t)",
            "steps_checked": self.checked,
            "mismatches": self.mismatches,
            "max_error": self.max_error,
            "steps_with_a_new_model_version": self.version_changes,
            "max_error_on_those": self.version_change_max_error,
            "first_frames": self.first_frames,
            "first_frames_with_nonzero_dual": self.first_frame_nonzero,
            "absolute_term_mean": round(float(terms.mean()), 4),
            "absolute_term_min": round(float(terms.min()), 4),
            "absolute_term_max": round(float(terms.max()), 4),
        }


def pace(session: Any, run: Run, config: DemoConfig, stop: threading.Event) -> None:
    """Waits while the session's online trainer is behind its schedule.

    The server runs ``updates_per_1000_steps`` gradient updates per 1000 env steps once labels
    exist, but on a busy CPU it drops what it cannot run (a bounded backlog). The demo keeps
    the schedule exact instead: the envs wait for the reward models (not the other way
    round), so the figures do not depend on how loaded the machine is, only the wall time.
    """
    rate = config.updates_per_1000_steps / 1000.0
    last_change, last_updates = time.monotonic(), -1
    while not stop.is_set():
        counters = session.stats().counters
        run.train_updates = int(counters.train_updates)
        if counters.labels == 0:
            return  # updates are owed only once labels exist
        if counters.train_updates + config.pace_slack_updates >= rate * counters.env_steps:
            return
        if counters.train_updates != last_updates:
            last_change, last_updates = time.monotonic(), counters.train_updates
        elif time.monotonic() - last_change > 120:
            raise DemoError(f"the online trainer of {session.id} made no update in 120 s")
        run.waiting_s += 0.1
        time.sleep(0.1)


def probe_reward_model(session: Any, run: Run, config: DemoConfig) -> Dict[str, Any]:
    """What the session's final models say about every RingWorld transition: the absolute
    score of each position's frame, and the relative and dual rewards of a clockwise step, a
    counter-clockwise step and staying, from each position (each transition sent as a fresh
    two-frame episode: the first frame is step 0, the second step 1, so the second is compared
    with the first, and under POTENTIAL its absolute term is the shaped term of exactly that
    transition, (gamma * absolute(next) - absolute(position)) / 2, as in training, where the
    step's previous frame is always the position the agent moved from). With k = 1 that is
    exactly the reward the agent gets, and the best policy under it is computed by value
    iteration (gamma as the agent's): does the reward itself say "go round", or "park"?

    For a POTENTIAL session also: the shaped terms, how far the server's dual is from the
    formula (computed here from its absolute and relative rewards), and the best policy under
    the relative reward alone, which potential shaping must leave unchanged."""
    frames, steps, env_ids = [], [], []
    for p in range(POSITIONS):
        for d in (1, -1, 0):
            frames += [frame_of(p), frame_of(p + d)]
            steps += [0, 1]
            env_ids += [f"probe-{p}-{d}"] * 2
    batch = session.compute_rewards(np.stack(frames), steps=steps, env_ids=env_ids,
                                    raise_on_item_error=True)  # fmt: skip
    absolute = batch.absolute[0::6].astype(float)  # first frame of each position's cw pair
    relative = batch.relative[1::2].astype(float).reshape(POSITIONS, 3)  # cw, ccw, stay
    dual = batch.dual[1::2].astype(float).reshape(POSITIONS, 3)
    probe: Dict[str, Any] = {
        "absolute_per_position": [round(x, 3) for x in absolute],
        "relative_cw_ccw_stay": [[round(x, 3) for x in row] for row in relative],
        "dual_cw_ccw_stay": [[round(x, 3) for x in row] for row in dual],
    }
    moves = np.array([1, -1, 0])
    nxt = (np.arange(POSITIONS)[:, None] + moves[None, :]) % POSITIONS
    if run.potential_gamma is not None:
        gamma = float(np.float32(run.potential_gamma))
        first = batch.absolute[0::2].astype(float).reshape(POSITIONS, 3)  # x_prev: position
        second = batch.absolute[1::2].astype(float).reshape(POSITIONS, 3)  # x_t: next one
        term = (gamma * second - first) / 2
        want = run.alpha * term + (1 - run.alpha) * relative
        probe["absolute_term_cw_ccw_stay"] = [[round(x, 3) for x in row] for row in term]
        probe["dual_formula_max_error"] = float(np.abs(dual - want).max())
        probe["first_frames_max_abs_dual"] = float(np.abs(batch.dual[0::2]).max())
        reported = getattr(batch, "absolute_term", None)  # Reward.absolute_term (newer client)
        if reported is not None:
            reported = np.asarray(reported, dtype=float)
            probe["reported_absolute_term_max_error"] = float(
                np.abs(reported[1::2].reshape(POSITIONS, 3) - term).max()
            )
            probe["first_frames_max_abs_absolute_term"] = float(np.abs(reported[0::2]).max())
    if config.k == 1:
        best, progress, _ = optimal_policy(dual, nxt, config.gamma)
        probe["optimal_policy"] = policy_letters(moves[best])
        probe["optimal_progress"] = progress
        if run.potential_gamma is not None:
            # Shaping keeps the optimal policies: the dual's optimum must be one of the
            # relative reward's (which may tie, e.g. all 0 before the relative model learns).
            _, _, q = optimal_policy(relative, nxt, config.gamma)
            optimal = q >= q.max(axis=1, keepdims=True) - 1e-6
            probe["optimal_policy_of_relative"] = "".join(
                "?" if row.sum() > 1 else policy_letters(moves[row]) for row in optimal
            )  # '?': several choices are optimal
            probe["dual_optimum_is_a_relative_optimum"] = bool(
                optimal[np.arange(POSITIONS), best].all()
            )
    return probe


def optimal_policy(reward: np.ndarray, nxt: np.ndarray, gamma: float) -> Any:
    """Value iteration for the deterministic ring MDP `reward[position, choice]` (choices
    cw, ccw, stay; `nxt` the positions they lead to): the optimal choice per position, and
    the clockwise progress per step of following it from position 0 (the cycle it ends in
    decides), and the optimal action values."""
    moves = np.array([1, -1, 0])
    v = np.zeros(POSITIONS)
    for _ in range(2000):
        v = (reward + gamma * v[nxt]).max(axis=1)
    q = reward + gamma * v[nxt]
    best = q.argmax(axis=1)
    position, total = 0, 0
    for _ in range(POSITIONS * EPISODE_STEPS):
        total += int(moves[best[position]])
        position = int(nxt[position, best[position]])
    return best, round(total / (POSITIONS * EPISODE_STEPS), 3), q


def policy_letters(moves: np.ndarray) -> str:
    return "".join(">" if m == 1 else "<" if m == -1 else "." for m in moves)


def collect_counters(run: Run, client: Any) -> None:
    stats = client.stats(run.session_id)
    c = stats.counters
    run.counters = {
        "frames": c.frames,
        "env_steps": c.env_steps,
        "queries_sampled": c.queries_sampled,
        "queries_pending": c.queries_pending,
        "queries_leased": c.queries_leased,
        "queries_labelled": c.queries_labelled,
        "queries_failed": c.queries_failed,
        "labels": c.labels,
        "train_updates": c.train_updates,
        "queries_sampled_active": c.queries_sampled_active,
        "query_candidates_scored": c.query_candidates_scored,
        "query_scoring_seconds": round(c.query_scoring_seconds, 3),
    }
    run.labels_used = int(stats.training.labels_used)
    run.model_version = int(stats.model_version)


# ---- progress, results -----------------------------------------------------------------------


def _fmt(x: float, digits: int = 2) -> str:
    return "  -  " if x is None or not math.isfinite(x) else f"{x:+.{digits}f}"


def progress_lines(runs: List[Run], client: Any, config: DemoConfig, t: float) -> List[str]:
    lines = []
    for variant in config.variants:
        group = [r for r in runs if r.variant == variant]
        labels = versions = 0
        for r in group:
            if r.counters:  # finished: its session is gone
                labels += r.counters["labels"]
                versions = max(versions, r.model_version)
            elif r.session_id:
                try:
                    s = client.stats(r.session_id)
                    labels += s.counters.labels
                    versions = max(versions, s.model_version)
                except Exception:  # noqa: BLE001 - progress is best effort
                    pass
        steps = sum(r.env_steps for r in group)
        prog = " ".join(_fmt(r.progress) for r in group)
        by_move = np.nanmean([r.reward_by_move for r in group], axis=0) if group else []
        lines.append(
            f"[{t:4.0f}s] {variant:<14} steps {steps / 1000:5.1f}k/"
            f"{len(group) * config.env_steps / 1000:.0f}k  labels {labels:5d}  model "
            f"v{versions:<3d} reward cw/stay/ccw {_fmt(by_move[2])}/{_fmt(by_move[1])}/"
            f"{_fmt(by_move[0])}  clockwise progress {prog}"
        )
    return lines


def vlm_queries(run: Run) -> int:
    """Queries of the run's session that went to the labeler's backend and came back labelled
    or given up (the labeler runs with no response cache, so each is one VLM query; a
    two-stage prompt makes two requests per query)."""
    return int(run.counters["queries_labelled"] + run.counters["queries_failed"])


def summarize(runs: List[Run], config: DemoConfig, lab: Optional[Any], wall_s: float) -> Dict:
    results: Dict[str, Any] = {}
    for variant in config.variants:
        group = sorted((r for r in runs if r.variant == variant), key=lambda r: r.seed)
        per_seed = [r.final_progress for r in group]
        results[variant] = {
            "alpha": VARIANTS[variant].alpha,
            "clockwise_progress_per_step": float(np.mean(per_seed)),
            "per_seed": per_seed,
            "seeds": [r.seed for r in group],
            "min": float(np.min(per_seed)),
            "max": float(np.max(per_seed)),
            "ground_truth_return": float(np.mean([r.final_return for r in group])),
            "ground_truth_return_per_seed": [r.final_return for r in group],
            "train_ground_truth_return_last_10_episodes": [
                float(np.mean(r.train_episode_returns[-10:])) if r.train_episode_returns else None
                for r in group
            ],
            "labels_used": float(np.mean([r.labels_used for r in group])),
            "labels_at_success_per_seed": [r.labels_at_success for r in group],
            "steps_at_success_per_seed": [r.steps_at_success for r in group],
            "labels_used_per_seed": [r.labels_used for r in group],
            "vlm_queries": float(np.mean([vlm_queries(r) for r in group])),
            "vlm_queries_per_seed": [vlm_queries(r) for r in group],
            "queries_sampled_per_seed": [r.counters["queries_sampled"] for r in group],
            "train_updates_per_seed": [r.counters["train_updates"] for r in group],
            "query_scoring_seconds_per_seed": [r.counters["query_scoring_seconds"] for r in group],
            "queries_sampled_active_per_seed": [
                r.counters["queries_sampled_active"] for r in group
            ],
            "model_version_per_seed": [r.model_version for r in group],
            "greedy_policy_per_seed": [r.policy for r in group],
            "reward_model_per_seed": [r.reward_model for r in group],
            "optimal_progress_under_final_reward_per_seed": [
                r.reward_model.get("optimal_progress") for r in group
            ],
            "env_steps_per_seed": [r.env_steps for r in group],
            "wall_s_per_seed": [round(r.wall_s, 1) for r in group],
            "waited_for_trainer_s_per_seed": [round(r.waiting_s, 1) for r in group],
            "curve": {
                "env_steps": group[0].curve_steps,
                "clockwise_progress_per_seed": [r.curve_progress for r in group],
            },
        }
        if VARIANTS[variant].potential:  # the other variants' entries keep their old shape
            results[variant]["absolute_term"] = VARIANTS[variant].absolute_term
            results[variant]["potential_gamma"] = group[0].potential_gamma
            results[variant]["shaping_check_per_seed"] = [r.shaping_check for r in group]
    results["config"] = {
        **asdict(config),
        "alphas": {v: VARIANTS[v].alpha for v in config.variants},
        "goal": GOAL,
        "render_side": 256,
        "episode_steps": EPISODE_STEPS,
        "reward_given_to_agent": "service dual reward alpha * absolute_term + (1 - alpha) * "
        "relative (= absolute at alpha 1, relative at 0; absolute_term = absolute(x_t), or for "
        "dual_potential (potential_gamma * absolute(x_t) - absolute(x_prev)) / 2)",
    }
    if lab is not None:
        results["labeler"] = {
            "queries_leased": lab.queries_leased,
            "labels_accepted": lab.labels_accepted,
            "queries_failed": lab.queries_failed,
            "backends": [
                {"backend": b.backend, "model": b.model, "requests": b.requests,
                 "labels": b.labels, "failures": b.failures, "input_tokens": b.input_tokens,
                 "output_tokens": b.output_tokens}
                for b in lab.backends
            ],
        }  # fmt: skip
    results["wall_s"] = round(wall_s, 1)
    return results


def optimum(result: Dict[str, Any], i: int) -> str:
    probe = result["reward_model_per_seed"][i]
    if "optimal_policy" not in probe:
        return "-"
    return f"{probe['optimal_policy']} {probe['optimal_progress']:+.2f}"


def table(results: Dict[str, Any], config: DemoConfig) -> str:
    """The results table: one row per (variant, seed), then the variant's mean [min, max]."""
    head = (
        f"{'variant':<15}{'alpha':>5}  {'seed':>4}  {'clockwise progress/step':>24}  "
        f"{'GT return':>9}  {'labels used':>11}  {'VLM queries':>11}  {'greedy policy':<13}  "
        f"reward's optimum"
    )
    lines = [head, "-" * (len(head) + 12)]
    for variant in config.variants:
        r = results[variant]
        for i, seed in enumerate(r["seeds"]):
            lines.append(
                f"{variant:<15}{r['alpha']:>5.1f}  {seed:>4}  {r['per_seed'][i]:>+24.2f}  "
                f"{r['ground_truth_return_per_seed'][i]:>+9.1f}  "
                f"{r['labels_used_per_seed'][i]:>11d}  {r['vlm_queries_per_seed'][i]:>11d}  "
                f"{r['greedy_policy_per_seed'][i]:<13}  {optimum(r, i)}"
            )
        spread = f"{r['clockwise_progress_per_step']:+.2f} [{r['min']:+.2f}, {r['max']:+.2f}]"
        lines.append(
            f"{variant:<15}{r['alpha']:>5.1f}  {'mean':>4}  {spread:>24}  "
            f"{r['ground_truth_return']:>+9.1f}  {r['labels_used']:>11.0f}  "
            f"{r['vlm_queries']:>11.0f}"
        )
        lines.append("")
    lines.append(
        "clockwise progress/step: greedy evaluation, one 200-step episode from each of the 12 "
        "start positions (1.0 = one\nposition clockwise every step; mean [min, max] over seeds). "
        "GT return: the env's reward per evaluation episode.\nGreedy policy: the agent's choice "
        "in positions 0..11 ('>' clockwise, '<' counter-clockwise, '.' stay). Reward's optimum"
        ":\nthe best policy under the session's final rewards (k = 1, value iteration, gamma "
        f"{config.gamma:g}) and its clockwise progress."
    )
    if any(VARIANTS[v].potential for v in config.variants):
        lines.append(
            "dual_potential: dual with the absolute term potential-shaped, (gamma * abs(x_t) - "
            f"abs(x_prev)) / 2 with gamma = {config.gamma:g}\n(the agent's discount)."
        )
    return "\n".join(lines)


def plot(results: Dict[str, Any], config: DemoConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"absolute": "tab:red", "relative": "tab:blue", "dual": "tab:purple",
              "dual_potential": "tab:green"}  # fmt: skip
    styles = {"absolute": "--", "relative": "-", "dual": ":", "dual_potential": "-."}
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for variant in config.variants:
        curve = results[variant]["curve"]
        runs = [np.asarray(c, dtype=float) for c in curve["clockwise_progress_per_seed"]]
        length = min(len(c) for c in runs)
        steps = np.asarray(curve["env_steps"][:length], dtype=float)
        ys = np.stack([c[:length] for c in runs])
        finals = ", ".join(f"{p:.2f}" for p in results[variant]["per_seed"])
        shaped = ", potential" if VARIANTS[variant].potential else ""
        label = f"{variant} (alpha={VARIANTS[variant].alpha:g}{shaped}); final: {finals}"
        ax.plot(steps, ys.mean(axis=0), color=colors.get(variant), ls=styles.get(variant, "-"),
                marker="o", ms=3, label=label, lw=2)  # fmt: skip
        ax.fill_between(steps, ys.min(axis=0), ys.max(axis=0), color=colors.get(variant),
                        alpha=0.2, lw=0)  # fmt: skip
    ax.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax.axhline(0.0, color="grey", lw=0.8, ls=":")
    ax.set_ylim(-1.05, 1.1)
    ax.set_xlabel("env steps per run")
    ax.set_ylabel("clockwise progress per step (greedy)")
    ax.set_title(
        f"RingWorld with AR3L rewards ({config.backend} labels, k={config.k}, "
        f"{len(config.seeds)} seeds: mean, min-max band)",
        fontsize=9,
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_experiment(
    config: DemoConfig,
    build: Path,
    *,
    out_dir: Optional[Path] = None,
    progress_every_s: float = 5.0,
    log=print,
) -> Dict[str, Any]:
    """Starts the services, trains every (variant, seed) concurrently, returns the results
    (and writes ringworld.json / ringworld.png into `out_dir` when given)."""
    find_binaries(build)  # a clear message before anything starts
    if str(build / "python") not in sys.path:
        sys.path.insert(0, str(build / "python"))  # the generated ar3l_pb stubs
    import ar3l

    for variant in config.variants:
        if variant not in VARIANTS:
            raise DemoError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    for variant in config.variants:  # a clear message before anything starts
        if VARIANTS[variant].potential:
            absolute_term_number(variant)
    started = time.monotonic()
    stop = threading.Event()
    runs = [
        Run(v, s, VARIANTS[v].alpha, VARIANTS[v].absolute_term,
            config.gamma if VARIANTS[v].potential else None)  # shaping keeps the optima
        for v in config.variants
        for s in config.seeds
    ]  # fmt: skip
    scripted = ["--scripted-cyclic-period", str(POSITIONS)]
    if config.scripted_mistake > 0:
        scripted += ["--scripted-mistake", str(config.scripted_mistake), "--scripted-seed", "1"]
    with running_services(config, build, log=log, scripted_args=scripted) as services:
        client = ar3l.RewardClient(services["server"].address, timeout=60.0)
        threads = [
            threading.Thread(target=train, args=(r, client, config, stop), daemon=True,
                             name=f"{r.variant}-s{r.seed}")
            for r in runs
        ]  # fmt: skip
        try:
            for thread in threads:
                thread.start()
            next_print = time.monotonic() + progress_every_s
            while any(t.is_alive() for t in threads):
                time.sleep(0.2)
                failed = [r for r in runs if r.error]
                if failed:
                    raise DemoError(f"run {failed[0].variant}/seed {failed[0].seed} failed: "
                                    f"{failed[0].error}")  # fmt: skip
                if progress_every_s > 0 and time.monotonic() >= next_print:
                    for line in progress_lines(runs, client, config, time.monotonic() - started):
                        log(line)
                    line = labeler_line(services["labeler"].address, config)
                    if line:
                        log(line)
                    next_print = time.monotonic() + progress_every_s
            failed = [r for r in runs if r.error or not r.done]
            if failed:
                raise DemoError(f"run {failed[0].variant}/seed {failed[0].seed} failed: "
                                f"{failed[0].error}")  # fmt: skip
            lab = labeler_stats(services["labeler"].address)
            cpu = {
                "reward_server": cpu_seconds(services["server"]),
                "labeler": cpu_seconds(services["labeler"]),
                "demo_python": round(time.process_time(), 1),
            }
        finally:
            stop.set()
            deadline = time.monotonic() + 10
            for thread in threads:
                thread.join(timeout=max(0.0, deadline - time.monotonic()))
            client.close()
    results = summarize(runs, config, lab, time.monotonic() - started)
    results["cpu_s"] = cpu
    for r in runs:  # the agents learned from the service's rewards and nothing else
        results[r.variant].setdefault("agent_reward_check", []).append(
            {
                "agent_reward_sum": r.agent_reward_sum,
                "service_reward_sum": r.service_reward_sum,
                "rewards": r.agent_reward_count,
                "mismatches": r.reward_mismatches,
            }
        )
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "ringworld.json").write_text(json.dumps(results, indent=2) + "\n")
        plot(results, config, out_dir / "ringworld.png")
    return results


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    d = DemoConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_labeler_arguments(p, d.labeler_in_flight)
    p.add_argument("--seeds", type=int, nargs="+", default=d.seeds)
    p.add_argument("--variants", nargs="+", default=d.variants, choices=list(VARIANTS))
    p.add_argument("--steps", type=int, default=d.env_steps, help="env steps per run")
    p.add_argument("--envs", type=int, default=d.n_envs, help="envs per run")
    p.add_argument("--k", type=int, default=d.k, help="relative offset k")
    p.add_argument("--n-step", type=int, default=d.n_step, help="n of n-step Q-learning")
    p.add_argument("--input-side", type=int, default=d.input_side)
    p.add_argument("--reward-lr", type=float, default=d.reward_learning_rate,
                   help="Adam learning rate of the reward models")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--inference-precision", default="", choices=["", "fp32", "bf16"],
                   help="the sessions' inference encoders (default: the server's, fp32)")
    p.add_argument("--out", default=str(REPO / "demo-results"))
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR", str(REPO / "build")))
    p.add_argument("--progress-every", type=float, default=5.0, help="seconds")
    return p.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(argv)
    config = DemoConfig(
        seeds=args.seeds,
        variants=args.variants,
        env_steps=args.steps,
        n_envs=args.envs,
        k=args.k,
        n_step=args.n_step,
        input_side=args.input_side,
        reward_learning_rate=args.reward_lr,
        inference_precision=args.inference_precision,
        eval_every=args.eval_every,
        **labeler_fields(args),
    )
    out = Path(args.out)

    stop_on_signals()
    log = lambda line: print(line, flush=True)  # noqa: E731
    log(
        f"RingWorld x AR3L: {', '.join(config.variants)} x seeds {config.seeds}; "
        f"{config.env_steps} env steps per run over {config.n_envs} envs; k={config.k}, "
        f"{config.n_step}-step Q-learning; labels: {config.backend}"
    )
    try:
        results = run_experiment(config, Path(args.build), out_dir=out,
                                 progress_every_s=args.progress_every, log=log)  # fmt: skip
    except Interrupted as what:
        log(f"interrupted ({what}): the reward server and the labeler were stopped")
        return 130
    except DemoError as error:
        log(f"demo failed: {error}")
        return 1
    log("")
    log(table(results, config))
    if "labeler" in results:
        lab = results["labeler"]
        requests = sum(b["requests"] for b in lab["backends"])
        log(
            f"labeler: {lab['queries_leased']} queries leased, {lab['labels_accepted']} labels "
            f"accepted, {requests} {config.backend} requests"
        )
    log(f"wrote {out / 'ringworld.json'} and {out / 'ringworld.png'} "
        f"({results['wall_s']:.0f} s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
