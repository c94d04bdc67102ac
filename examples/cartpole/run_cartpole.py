#!/usr/bin/python3
"""`make cartpole`: the paper's CartPole result (Table 2, Gym column) reproduced end to end.

SAC agents balance a pole on the 4-D state while their reward comes only from AR3L's models of
the rendered frames. The job starts an ``ar3l-reward-server`` and an ``ar3l-labeler`` (the
scripted teacher on the ground truth ``-|theta|`` with 9 % of its labels flipped, which makes
its label accuracy the paper's Gemini-2.0 S1 accuracy on CartPole, 0.91; a real VLM with
``--vlm gemini|openai|anthropic``) on free loopback ports with a temporary database, and trains,
3 seeds each, all concurrently on the one server:

* ``absolute`` (alpha 1), ``relative`` (alpha 0), ``dual`` (alpha 0.5, the paper's
  ``0.5 * absolute(x_t) + 0.5 * relative``) and ``dual_potential`` (alpha 0.5 with the
  potential-shaped absolute term ``(0.99 * absolute(x_t) - absolute(x_prev)) / 2``): SAC through
  ``AR3LVecEnvWrapper``, its replay buffer holding 50 x 50 frames (the model's input size) that
  are relabelled through ``RelabelRewards`` whenever the session's model has advanced by
  ``--relabel-every-versions`` versions;
* two reference rows with no AR3L model: ``oracle`` (SAC on the ground truth ``-|theta|/30``)
  and ``random`` (uniform random actions).

Every ``--eval-every`` env steps each run's deterministic policy plays 5 evaluation episodes
(ground truth only, no service); success is ``|theta| < 5 deg`` at the end. The table reports
the success at each seed's best evaluation (the paper's protocol) and at the last one. Results
go to ``demo-results/cartpole.json`` and ``demo-results/cartpole.png``.

See examples/cartpole/README.md for the task, the choices and the results.
``AR3L_DEMO_DEBUG=1`` keeps the temporary directory (database, server and labeler logs).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import os
import queue
import sqlite3
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "common"))
for _entry in (REPO / "clients" / "python", REPO / "build" / "python"):
    if str(_entry) not in sys.path:
        sys.path.append(str(_entry))

import numpy as np  # noqa: E402

from cartpole_env import (  # noqa: E402
    GOAL,
    HORIZON,
    THETA_STOP,
    CartPoleEnv,
    VecCartPole,
    downsample,
    ground_truth,
    render,
)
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


@dataclass(frozen=True)
class Variant:
    """One row of the table: where the agent's reward comes from."""

    #: "ar3l" (the session's dual reward), "ground_truth" (oracle) or "none" (random policy).
    reward: str
    alpha: float = 0.5
    absolute_term: str = "ABSOLUTE_TERM_LEVEL"

    @property
    def potential(self) -> bool:
        return self.absolute_term == "ABSOLUTE_TERM_POTENTIAL"


VARIANTS: Dict[str, Variant] = {
    "absolute": Variant("ar3l", 1.0),
    "relative": Variant("ar3l", 0.0),
    "dual": Variant("ar3l", 0.5),
    "dual_potential": Variant("ar3l", 0.5, "ABSOLUTE_TERM_POTENTIAL"),
    "oracle": Variant("ground_truth"),
    "random": Variant("none"),
}


@dataclass
class CartPoleConfig:
    """Everything a run depends on (written into the JSON results)."""

    seeds: List[int] = field(default_factory=lambda: [1, 2, 3])
    variants: List[str] = field(default_factory=lambda: list(VARIANTS))
    env_steps: int = 12_000  # per run, summed over its envs (120 episodes of 100 steps)
    n_envs: int = 4
    # The paper's reward-model settings.
    k: int = 16
    tau: float = 0.52
    ensemble_size: int = 3
    pairs_per_1000_steps: int = 50
    updates_per_1000_steps: int = 50
    reward_batch_size: int = 32
    reward_learning_rate: float = 3e-4
    # Query selection and the audit set (docs/configuration.md); None: the server's default.
    query_strategy: str = "uniform"
    query_uniform_share: Optional[float] = None
    audit_fraction: Optional[float] = None
    input_side: int = 50  # 200 / 4: the model-size copy is an exact 4 x 4 area average
    # SAC (sac.py): the paper's networks and learning rates; batch 128 instead of 512, see
    # README.md ("Deviations"): 512 costs 58 ms per update here, 128 costs 12 ms.
    sac_batch_size: int = 128
    gamma: float = 0.99
    updates_per_env_step: float = 1.0
    warmup_steps: int = 1_000  # uniform random actions before the first update
    relabel_every_versions: int = 20  # about every 400 env steps (one version per update)
    relabel_check_every: int = 400  # env steps between checks of the session's version
    eval_every: int = 1_000
    eval_episodes: int = 5
    oracle_reward_scale: float = 1.0 / 30.0  # -|theta| in degrees / 30: within [-1, 0]
    pace_every: int = 200
    pace_slack_updates: int = 40
    # The labeler.
    teacher_mistake: float = 0.09  # 1 - 0.91, the paper's Gemini-2.0 S1 accuracy on CartPole
    backend: str = "scripted"
    model: str = ""
    prompt: str = "S1"
    api_key_env: str = ""
    vlm_requests_per_minute: int = 0
    vlm_max_queries: int = 0
    labeler_in_flight: int = 8


@dataclass
class Run:
    variant: str
    seed: int
    session_id: str = ""
    env_steps: int = 0
    sac_updates: int = 0
    model_version: int = 0
    labels: int = 0
    success: float = math.nan  # of the last evaluation
    curve_steps: List[int] = field(default_factory=list)
    curve_success: List[float] = field(default_factory=list)
    curve_return: List[float] = field(default_factory=list)
    curve_labels: List[int] = field(default_factory=list)
    relabels: List[Dict[str, Any]] = field(default_factory=list)
    reward_model: Dict[str, Any] = field(default_factory=dict)
    teacher: Dict[str, int] = field(default_factory=dict)
    counters: Dict[str, int] = field(default_factory=dict)
    reward_mismatches: int = 0
    waiting_s: float = 0.0
    wall_s: float = 0.0
    cpu_s: float = 0.0
    error: str = ""
    done: bool = False


# ---- evaluation ----------------------------------------------------------------------------


def evaluate(policy: Any, episodes: int, index: int) -> Dict[str, float]:
    """Plays `episodes` episodes with `policy(obs (1, 4)) -> action (1, 1)`; the start states of
    evaluation `index` are the same for every run (seeds 10^6 + 100 * index + e)."""
    env = CartPoleEnv()
    successes, returns = 0, 0.0
    for e in range(episodes):
        obs, _ = env.reset(seed=1_000_000 + 100 * index + e)
        info: Dict[str, Any] = {}
        for _ in range(HORIZON):
            obs, reward, _, _, info = env.step(policy(obs[None])[0])
            returns += reward
        successes += int(info["success"])
    return {"success": successes / episodes, "return": returns / episodes}


def record_eval(run: Run, policy: Any, config: CartPoleConfig, labels: int) -> None:
    result = evaluate(policy, config.eval_episodes, len(run.curve_steps))
    run.curve_steps.append(run.env_steps)
    run.curve_success.append(result["success"])
    run.curve_return.append(result["return"])
    run.curve_labels.append(labels)
    run.success = result["success"]


# ---- the AR3L session ----------------------------------------------------------------------


def absolute_term_fields(variant: Variant, gamma: float) -> Dict[str, Any]:
    """SessionConfig fields of the absolute term: none for LEVEL (the server's default);
    ``absolute_term`` (its enum number) and ``potential_gamma`` for POTENTIAL."""
    if not variant.potential:
        return {}
    from ar3l_pb.v1 import reward_service_pb2

    number = reward_service_pb2.SessionConfig.AbsoluteTerm.Value(variant.absolute_term)
    return {"absolute_term": number, "potential_gamma": gamma}


def create_session(client: Any, run: Run, config: CartPoleConfig) -> Any:
    variant = VARIANTS[run.variant]
    term = absolute_term_fields(variant, config.gamma)
    selection: Dict[str, Any] = {}
    if config.query_strategy != "uniform":
        selection["query_strategy"] = config.query_strategy
    if config.query_uniform_share is not None:
        selection["query_uniform_share"] = config.query_uniform_share
    if config.audit_fraction is not None:
        selection["audit_fraction"] = config.audit_fraction
    session = client.create_session(
        GOAL,
        session_id=f"cartpole-{run.variant}-s{run.seed}",
        alpha=variant.alpha,
        tau=config.tau,
        k=config.k,
        ensemble_size=config.ensemble_size,
        input_width=config.input_side,
        input_height=config.input_side,
        pairs_per_1000_steps=config.pairs_per_1000_steps,
        updates_per_1000_steps=config.updates_per_1000_steps,
        batch_size=config.reward_batch_size,
        learning_rate=config.reward_learning_rate,
        query_image_max_side=0,  # the VLM sees the 200 x 200 frame, as in the paper
        seed=run.seed,
        **term,
        **selection,
    )
    if term and session.config.absolute_term != term["absolute_term"]:
        raise DemoError(f"session {session.id} ignored absolute_term: rebuild with `make build`")
    run.session_id = session.id
    return session


def pace(session: Any, run: Run, config: CartPoleConfig, stop: threading.Event) -> None:
    """Waits while the session's online trainer is behind its schedule (50 updates per 1000
    env steps): on a loaded CPU the server drops updates it cannot run, and the figures should
    depend on the schedule, not on how busy the machine is."""
    rate = config.updates_per_1000_steps / 1000.0
    last_change, last_updates = time.monotonic(), -1
    while not stop.is_set():
        counters = session.stats().counters
        run.labels = int(counters.labels)
        if counters.labels == 0:
            return
        if counters.train_updates + config.pace_slack_updates >= rate * counters.env_steps:
            return
        if counters.train_updates != last_updates:
            last_change, last_updates = time.monotonic(), counters.train_updates
        elif time.monotonic() - last_change > 180:
            raise DemoError(f"the online trainer of {session.id} made no update in 180 s")
        run.waiting_s += 0.1
        time.sleep(0.1)


def relabel(buffer: Any, session: Any, run: Run, config: CartPoleConfig) -> None:
    """Relabels the replay buffer when the model moved >= relabel_every_versions; records
    what it cost and how stale the old rewards were."""
    held = len(buffer)
    before = buffer.rewards[:held].copy()
    versions_before = buffer.model_versions[:held].copy()
    t0 = time.monotonic()
    n = buffer.relabel(session, min_jump=config.relabel_every_versions)
    if n == 0:
        return
    seconds = time.monotonic() - t0
    change = np.abs(buffer.rewards[:held] - before)
    sampleable = buffer.sampleable[:held]
    run.relabels.append(
        {
            "env_steps": run.env_steps,
            "frames": n,
            "seconds": round(seconds, 3),
            "model_version": int(buffer.labelled_version),
            "mean_versions_behind": float(
                np.mean(buffer.labelled_version - versions_before[sampleable].astype(np.float64))
            ),
            "mean_abs_reward_change": float(np.mean(change[sampleable])),
            "failed": int(buffer.last_relabel_failed),
        }
    )


def probe_reward_model(session: Any, config: CartPoleConfig) -> Dict[str, Any]:
    """How well the session's final models order held-out frames, through ``RelabelRewards``
    (no side effect on the session): the absolute model's pairwise accuracy against
    ``-|theta|`` over a grid of angles, and the relative model's answer for random pairs
    (a, b) sent as steps 0 and k of one episode (so step k is compared with step 0)."""
    rng = np.random.default_rng(7)
    grid = np.linspace(-THETA_STOP, THETA_STOP, 41)
    frames = [downsample(render(t), config.input_side) for t in grid]
    batch = session.relabel(
        frames, ["probe"] * len(grid), [f"grid/{i}" for i in range(len(grid))], [0] * len(grid)
    )
    gt = np.array([ground_truth(t) for t in grid])
    absolute = batch.absolute
    i, j = np.triu_indices(len(grid), 1)
    apart = np.abs(gt[i] - gt[j]) > 1.0
    absolute_accuracy = float(np.mean((absolute[i] < absolute[j])[apart] == (gt[i] < gt[j])[apart]))
    pairs = 100
    a = rng.uniform(-THETA_STOP, THETA_STOP, pairs)
    b = rng.uniform(-THETA_STOP, THETA_STOP, pairs)
    frames, episodes, steps = [], [], []
    for p in range(pairs):
        frames += [downsample(render(a[p]), config.input_side), downsample(render(b[p]), config.input_side)]
        episodes += [f"pair/{p}"] * 2
        steps += [0, config.k]
    batch = session.relabel(frames, ["probe"] * len(frames), episodes, steps)
    relative = batch.relative[1::2]
    gain = np.array([ground_truth(y) - ground_truth(x) for x, y in zip(a, b)])
    clear = np.abs(gain) > 2.0
    said = relative[clear]
    return {
        "model_version": int(batch.model_version),
        "absolute_pair_accuracy": round(absolute_accuracy, 3),
        "absolute_upright": round(float(absolute[len(grid) // 2]), 3),
        "absolute_fallen": round(float((absolute[0] + absolute[-1]) / 2), 3),
        "relative_sign_accuracy": round(float(np.mean(np.sign(said) == np.sign(gain[clear]))), 3),
        "relative_zero_share": round(float(np.mean(said == 0)), 3),
        "relative_pairs": int(clear.sum()),
    }


def probe_episodes(session: Any, agent: Any, config: CartPoleConfig, rng: Any) -> Dict[str, Any]:
    """The final models' rewards along two whole episodes, relabelled (no side effect): one of
    the final policy and one of a random policy, from the same start. A reward the agent can
    learn from gives the better episode (higher ground-truth return) the higher sum."""
    out = {}
    for name, policy in (
        ("policy", lambda o: agent.act(o, deterministic=True)),
        ("random", lambda o: rng.uniform(-1, 1, (len(o), 1))),
    ):
        env = CartPoleEnv()
        obs, _ = env.reset(seed=2_000_000)
        frames, truth = [downsample(env.render(), config.input_side)], 0.0
        info: Dict[str, Any] = {}
        for _ in range(HORIZON):
            obs, reward, _, _, info = env.step(policy(obs[None])[0])
            frames.append(downsample(env.render(), config.input_side))
            truth += reward
        batch = session.relabel(frames, "probe", name, range(len(frames)))
        out[name] = {
            "ground_truth_return": round(truth, 1),
            "success": bool(info["success"]),
            "dual_sum": round(float(np.sum(batch.dual[1:])), 2),
            "absolute_sum": round(float(np.sum(batch.absolute[1:])), 2),
            "relative_sum": round(float(np.sum(batch.relative[1:])), 2),
        }
    return out


# ---- training ------------------------------------------------------------------------------


def train(
    run: Run, client: Any, config: CartPoleConfig, stop: threading.Event, database: Path
) -> None:
    """Trains (or, for "random", just evaluates) one run; any exception ends in run.error."""
    import torch

    started = time.monotonic()
    try:
        torch.set_num_threads(1)
        variant = VARIANTS[run.variant]
        rng = np.random.default_rng(run.seed)
        if variant.reward == "none":
            while run.env_steps <= config.env_steps and not stop.is_set():
                record_eval(run, lambda o: rng.uniform(-1, 1, (len(o), 1)), config, 0)
                run.env_steps += config.eval_every
            run.env_steps = config.env_steps
            return
        if variant.reward == "ar3l":
            train_ar3l(run, client, config, stop, rng, database)
        else:
            train_oracle(run, config, stop, rng)
    except Exception as error:  # noqa: BLE001 - reported by the main thread
        if not stop.is_set():
            run.error = f"{type(error).__name__}: {error}"
    finally:
        run.wall_s = time.monotonic() - started
        run.done = True


class Transitions:
    """The learner's own replay data (obs, action, next obs), slot-aligned with the
    FrameReplayBuffer that holds each transition's frame and its AR3L reward."""

    def __init__(self, capacity: int) -> None:
        self.obs = np.zeros((capacity, 4), np.float32)
        self.actions = np.zeros((capacity, 1), np.float32)
        self.next_obs = np.zeros((capacity, 4), np.float32)
        self.rewards = np.zeros(capacity, np.float32)  # the oracle's; AR3L runs use the buffer's
        self.size = 0


def choose_actions(
    agent: Any, obs: np.ndarray, run: Run, config: CartPoleConfig, rng: np.random.Generator
) -> np.ndarray:
    """Uniformly random actions (N, 1) during the warm-up, then the agent's samples."""
    if run.env_steps < config.warmup_steps:
        return rng.uniform(-1, 1, (len(obs), 1)).astype(np.float32)
    return agent.act(obs)


def run_updates(
    agent: Any, data: "Transitions", run: Run, config: CartPoleConfig, owed: float, draw: Any
) -> float:
    """The SAC updates the last vec step owes (updates_per_env_step per env step, none during
    the warm-up); `draw()` gives a batch's slots and rewards. Returns the fraction still owed."""
    if run.env_steps < config.warmup_steps:
        return owed
    owed += config.n_envs * config.updates_per_env_step
    while owed >= 1:
        idx, rewards = draw()
        agent.update(data.obs[idx], data.actions[idx], rewards, data.next_obs[idx],
                     np.ones(len(idx), np.float32))  # fmt: skip
        run.sac_updates += 1
        owed -= 1
    return owed


def replay_draw(frames: Any, config: CartPoleConfig, rng: np.random.Generator) -> Any:
    """A batch from the frame replay: slots and their (relabelled) AR3L rewards."""
    sample = frames.sample(config.sac_batch_size, rng)
    return sample.indices, sample.rewards


def oracle_draw(data: "Transitions", config: CartPoleConfig, rng: np.random.Generator) -> Any:
    """A batch of the oracle's transitions: slots and their ground-truth rewards."""
    idx = rng.integers(0, data.size, config.sac_batch_size)
    return idx, data.rewards[idx]


def make_agent(run: Run, config: CartPoleConfig) -> Any:
    from sac import SAC, SACConfig

    return SAC(4, 1, SACConfig(batch_size=config.sac_batch_size, discount=config.gamma), run.seed)


def train_ar3l(
    run: Run,
    client: Any,
    config: CartPoleConfig,
    stop: threading.Event,
    rng: np.random.Generator,
    database: Path,
) -> None:
    from ar3l.replay import FrameReplayBuffer
    from ar3l.wrappers import AR3LVecEnvWrapper, TerminalFrameWrapper

    session = create_session(client, run, config)
    n, side = config.n_envs, config.input_side
    venv = VecCartPole([lambda: TerminalFrameWrapper(CartPoleEnv()) for _ in range(n)],
                       seed=1000 * run.seed)  # fmt: skip
    # reward="dual": alpha * absolute_term + (1 - alpha) * relative, i.e. the absolute reward
    # at alpha 1 and the relative one at alpha 0.
    env = AR3LVecEnvWrapper(
        venv,
        session,
        reward="dual",
        env_ids=[f"{run.variant}-s{run.seed}-env{i}" for i in range(n)],
        ground_truth_key="ground_truth",  # for the scripted teacher (a VLM ignores it)
        stream=True,
    )
    capacity = config.env_steps + n * (config.env_steps // HORIZON + 2)  # + step-0 frames
    frames = FrameReplayBuffer(capacity, (side, side, 3))
    data = Transitions(capacity)
    agent = make_agent(run, config)
    owed = 0.0
    next_eval, next_pace, next_relabel = 0, config.pace_every, config.relabel_check_every
    try:
        obs = env.reset()

        def add_starts(envs: Sequence[int]) -> None:
            # Each episode's step-0 frame: the reference of its first k steps in a relabel.
            for i in envs:
                info = env.reset_infos[i]
                frames.add(downsample(venv.last_images[i], side), env.env_ids[i],
                           info["ar3l_episode_id"], 0, info["ar3l_dual"],
                           info["ar3l_model_version"], sampleable=False)  # fmt: skip

        add_starts(range(n))
        while run.env_steps < config.env_steps and not stop.is_set():
            if run.env_steps >= next_eval:
                record_eval(run, lambda o: agent.act(o, deterministic=True), config, run.labels)
                next_eval += config.eval_every
            actions = choose_actions(agent, obs, run, config, rng)
            next_obs, rewards, dones, infos = env.step(actions)
            step_frames = [
                downsample(infos[i]["terminal_frame"] if dones[i] else venv.last_images[i], side)
                for i in range(n)
            ]
            slots = frames.add(
                np.stack(step_frames),
                env.env_ids,
                [info["ar3l_episode_id"] for info in infos],
                [info["ar3l_step"] for info in infos],
                rewards,
                [info["ar3l_model_version"] for info in infos],
            )
            for i, slot in enumerate(slots):
                data.obs[slot] = obs[i]
                data.actions[slot] = actions[i]
                data.next_obs[slot] = infos[i]["terminal_observation"] if dones[i] else next_obs[i]
                run.reward_mismatches += int(rewards[i] != np.float32(infos[i]["ar3l_dual"]))
            add_starts(np.flatnonzero(dones))
            obs = next_obs
            run.env_steps += n
            run.model_version = int(infos[0]["ar3l_model_version"])
            owed = run_updates(agent, data, run, config, owed,
                               lambda: replay_draw(frames, config, rng))  # fmt: skip
            if run.env_steps >= next_pace:
                pace(session, run, config, stop)
                next_pace += config.pace_every
            if run.env_steps >= next_relabel:
                relabel(frames, session, run, config)
                next_relabel += config.relabel_check_every
        if not stop.is_set():
            record_eval(run, lambda o: agent.act(o, deterministic=True), config, run.labels)
    finally:
        env.close()
    if stop.is_set():
        return
    stats = session.stats()
    c = stats.counters
    run.counters = {
        "env_steps": int(c.env_steps),
        "queries_sampled": int(c.queries_sampled),
        "queries_sampled_active": int(c.queries_sampled_active),
        "query_scoring_seconds": round(float(c.query_scoring_seconds), 2),
        "labels": int(c.labels),
        "train_updates": int(c.train_updates),
        "relabel_frames": int(c.relabel_frames),
    }
    run.labels = int(c.labels)
    run.model_version = int(stats.model_version)
    run.reward_model = probe_reward_model(session, config)
    run.reward_model["episodes"] = probe_episodes(session, agent, config, rng)
    run.teacher = label_agreement(database, session.id)  # before the labels go with the session
    session.delete()  # its figures collected; the server stops training it


def train_oracle(
    run: Run, config: CartPoleConfig, stop: threading.Event, rng: np.random.Generator
) -> None:
    n = config.n_envs
    venv = VecCartPole([CartPoleEnv for _ in range(n)], seed=1000 * run.seed)
    data = Transitions(config.env_steps)
    agent = make_agent(run, config)
    owed, next_eval = 0.0, 0
    obs = venv.reset()
    while run.env_steps < config.env_steps and not stop.is_set():
        if run.env_steps >= next_eval:
            record_eval(run, lambda o: agent.act(o, deterministic=True), config, 0)
            next_eval += config.eval_every
        actions = choose_actions(agent, obs, run, config, rng)
        next_obs, _, dones, infos = venv.step(actions)
        for i in range(n):
            s = data.size
            data.obs[s], data.actions[s] = obs[i], actions[i]
            data.next_obs[s] = infos[i]["terminal_observation"] if dones[i] else next_obs[i]
            data.rewards[s] = infos[i]["ground_truth"] * config.oracle_reward_scale
            data.size += 1
        obs = next_obs
        run.env_steps += n
        owed = run_updates(agent, data, run, config, owed,
                           lambda: oracle_draw(data, config, rng))  # fmt: skip
    if not stop.is_set():
        record_eval(run, lambda o: agent.act(o, deterministic=True), config, 0)


# ---- the teacher's accuracy ----------------------------------------------------------------


def label_agreement(database: Path, session_id: str) -> Dict[str, int]:
    """How many of a session's labels agree with the ground truth of their two frames, read
    from the server's database, with the paper's Table 1 protocol: truth 1 when the second
    frame is better, the label mapped by max(label, 0) (0 and "unsure" are "not better");
    exact ties left out."""
    uri = f"file:{database}?mode=ro"
    with contextlib.closing(sqlite3.connect(uri, uri=True, timeout=30)) as db:
        rows = db.execute(
            "SELECT l.session_id, l.label, f1.ground_truth, f2.ground_truth FROM labels l "
            "JOIN frames f1 ON f1.id = l.first_frame_id JOIN frames f2 ON f2.id = l.second_frame_id "
            "WHERE l.session_id = ? AND f1.ground_truth IS NOT NULL AND "
            "f2.ground_truth IS NOT NULL",
            (session_id,),
        ).fetchall()
    scored = [(label, first, second) for _, label, first, second in rows if first != second]
    right = sum(int(max(label, 0) == int(second > first)) for label, first, second in scored)
    return {"labels": len(scored), "agree": right}


def teacher_accuracy(runs: Sequence[Run]) -> Dict[str, Any]:
    """The teacher's label accuracy over every AR3L run, and per run."""
    counted = [r for r in runs if r.teacher]
    labels = sum(r.teacher["labels"] for r in counted)
    agree = sum(r.teacher["agree"] for r in counted)
    return {
        "labels": labels,
        "accuracy": round(agree / labels, 4) if labels else math.nan,
        "per_run": {f"{r.variant}-s{r.seed}": round(r.teacher["agree"] / max(1, r.teacher["labels"]), 4)
                    for r in counted},
    }


# ---- results -------------------------------------------------------------------------------


def best_index(run: Run) -> int:
    """The run's best evaluation: highest success, then highest ground-truth return."""
    return max(range(len(run.curve_success)),
               key=lambda i: (run.curve_success[i], run.curve_return[i]))  # fmt: skip


def first_success(run: Run) -> Optional[Dict[str, int]]:
    """The first evaluation where every episode succeeded: its env steps and labels."""
    for steps, success, labels in zip(run.curve_steps, run.curve_success, run.curve_labels):
        if success >= 1.0:
            return {"env_steps": steps, "labels": labels}
    return None


def summarize(runs: List[Run], config: CartPoleConfig, wall_s: float) -> Dict[str, Any]:
    results: Dict[str, Any] = {}
    for variant in config.variants:
        group = [r for r in runs if r.variant == variant]
        best = [r.curve_success[best_index(r)] for r in group]
        final = [r.curve_success[-1] for r in group]
        relabel_frames = [sum(x["frames"] for x in r.relabels) for r in group]
        results[variant] = {
            "success_rate": round(float(np.mean(best)), 4),
            "success_rate_std": round(float(np.std(best)), 4),
            "success_rate_final": round(float(np.mean(final)), 4),
            "per_seed": best,
            "per_seed_final": final,
            "seeds": [r.seed for r in group],
            "best_env_steps_per_seed": [r.curve_steps[best_index(r)] for r in group],
            "return_best_per_seed": [round(r.curve_return[best_index(r)], 2) for r in group],
            "return_final_per_seed": [round(r.curve_return[-1], 2) for r in group],
            "labels_used": int(sum(r.labels for r in group)),
            "labels_used_per_seed": [r.labels for r in group],
            "first_success_per_seed": [first_success(r) for r in group],
            "env_steps": int(sum(r.env_steps for r in group)),
            "env_steps_per_seed": [r.env_steps for r in group],
            "sac_updates_per_seed": [r.sac_updates for r in group],
            "wall_s_per_seed": [round(r.wall_s, 1) for r in group],
            "curves": [
                {"env_steps": r.curve_steps, "success": r.curve_success,
                 "return": [round(x, 2) for x in r.curve_return], "labels": r.curve_labels}
                for r in group
            ],  # fmt: skip
        }
        if VARIANTS[variant].reward == "ar3l":
            results[variant].update(
                {
                    "alpha": VARIANTS[variant].alpha,
                    "absolute_term": VARIANTS[variant].absolute_term,
                    "model_version_per_seed": [r.model_version for r in group],
                    "relabels_per_seed": [len(r.relabels) for r in group],
                    "relabel_frames_per_seed": relabel_frames,
                    "relabel_seconds_per_seed": [
                        round(sum(x["seconds"] for x in r.relabels), 1) for r in group
                    ],
                    "relabel_log_per_seed": [r.relabels for r in group],
                    "reward_model_per_seed": [r.reward_model for r in group],
                    "counters_per_seed": [r.counters for r in group],
                    "agent_reward_mismatches": int(sum(r.reward_mismatches for r in group)),
                    "pace_wait_s_per_seed": [round(r.waiting_s, 1) for r in group],
                }
            )
    results["wall_s"] = round(wall_s, 1)
    results["config"] = asdict(config)
    return results


def _fmt(x: Any, digits: int = 2) -> str:
    return "  -  " if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def table(results: Dict[str, Any], config: CartPoleConfig) -> str:
    lines = [
        f"CartPole x AR3L: success (|theta| < 5 deg at step {HORIZON}), {config.eval_episodes} "
        f"episodes per evaluation, seeds {config.seeds}",
        f"{'variant':<15}{'best':>13}  {'per seed':<17}{'final':>6}  {'per seed':<17}"
        f"{'labels':>7}  first success (labels @ env steps)",
    ]
    for variant in config.variants:
        r = results[variant]
        firsts = ", ".join(
            "never" if f is None else f"{f['labels']} @ {f['env_steps']}"
            for f in r["first_success_per_seed"]
        )
        labels = r["labels_used"] if VARIANTS[variant].reward == "ar3l" else "-"
        lines.append(
            f"{variant:<15}{_fmt(r['success_rate'])} +- {_fmt(r['success_rate_std'])}  "
            f"{' '.join(_fmt(x) for x in r['per_seed']):<17}{_fmt(r['success_rate_final']):>6}  "
            f"{' '.join(_fmt(x) for x in r['per_seed_final']):<17}{labels!s:>7}  "
            f"{firsts if VARIANTS[variant].reward != 'none' else '-'}"
        )
    if "teacher" in results:
        t = results["teacher"]
        lines.append(f"teacher label accuracy {_fmt(t['accuracy'], 3)} over {t['labels']} labels "
                     f"(target 0.91, the paper's Gemini-2.0 S1 on CartPole)")  # fmt: skip
    lines.append(f"wall time {results['wall_s']:.0f} s")
    return "\n".join(lines)


def plot(results: Dict[str, Any], config: CartPoleConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.8))
    for variant in config.variants:
        curves = results[variant]["curves"]
        length = min(len(c["success"]) for c in curves)
        steps = np.array(curves[0]["env_steps"][:length])
        values = np.array([c["success"][:length] for c in curves])
        mean = values.mean(axis=0)
        ax.plot(steps, mean, label=variant)
        ax.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.15)
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"success rate ({config.eval_episodes} episodes)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"CartPole: SAC from AR3L rewards (mean and min-max over seeds {config.seeds})")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def progress_lines(runs: List[Run], config: CartPoleConfig, t: float) -> List[str]:
    lines = []
    for variant in config.variants:
        group = [r for r in runs if r.variant == variant]
        steps = sum(r.env_steps for r in group)
        labels = sum(r.labels for r in group)
        version = max((r.model_version for r in group), default=0)
        success = " ".join(_fmt(r.success) for r in group)
        ar3l = VARIANTS[variant].reward == "ar3l"
        lines.append(
            f"[{t:5.0f}s] {variant:<15} steps {steps / 1000:5.1f}k/"
            f"{len(group) * config.env_steps / 1000:.0f}k"
            + (f"  labels {labels:5d}  model v{version:<4d}" if ar3l else " " * 27)
            + f"  success {success}"
        )
    return lines


def run_worker(
    variant: str,
    seed: int,
    address: str,
    config_fields: Dict[str, Any],
    database: Path,
    build: Path,
    updates: Any,
    stop: Any,
) -> None:
    """One run in its own process: trains it and sends ("progress", fields) snapshots of its
    Run every 2 s and ("final", fields) at the end to the `updates` queue."""
    if str(build / "python") not in sys.path:
        sys.path.insert(0, str(build / "python"))
    config = CartPoleConfig(**config_fields)
    run = Run(variant, seed)
    client = None
    if VARIANTS[variant].reward == "ar3l":
        import ar3l

        client = ar3l.RewardClient(address, timeout=120.0)

    def report() -> None:
        while not run.done and not stop.is_set():
            run.cpu_s = time.process_time()
            updates.put(("progress", asdict(run)))
            time.sleep(2.0)

    threading.Thread(target=report, daemon=True).start()
    try:
        train(run, client, config, stop, database)
    finally:
        run.done = True
        run.cpu_s = time.process_time()
        updates.put(("final", asdict(run)))
        if client is not None:
            client.close()


def run_experiment(
    config: CartPoleConfig,
    build: Path,
    *,
    out_dir: Optional[Path] = None,
    progress_every_s: float = 10.0,
    log=print,
) -> Dict[str, Any]:
    """Starts the services, trains every (variant, seed) concurrently, returns the results
    (and writes cartpole.json / cartpole.png into `out_dir` when given)."""
    for variant in config.variants:
        if variant not in VARIANTS:
            raise DemoError(f"unknown variant {variant!r} (known: {', '.join(VARIANTS)})")
    needs_service = any(VARIANTS[v].reward == "ar3l" for v in config.variants)
    if needs_service:
        find_binaries(build)  # a clear message before anything starts
        if str(build / "python") not in sys.path:
            sys.path.insert(0, str(build / "python"))
    started = time.monotonic()
    # One process per run: SAC's small tensor ops hold the GIL, so runs in threads of one
    # process shared one core (measured: 1.6 env steps/s per run for 15 runs, a third of what
    # the two cores give in processes).
    context = multiprocessing.get_context("spawn")  # no fork of a process with gRPC threads
    stop = context.Event()
    updates = context.Queue()
    runs = [Run(v, s) for v in config.variants for s in config.seeds]
    scripted = ["--scripted-mistake", str(config.teacher_mistake), "--scripted-seed", "1"]
    with running_services(config, build, log=log, scripted_args=scripted) as services:
        address = services["server"].address
        database = services["dir"] / "ar3l.db"
        workers = [
            context.Process(target=run_worker, name=f"{r.variant}-s{r.seed}", daemon=True,
                            args=(r.variant, r.seed, address, asdict(config), database, build,
                                  updates, stop))
            for r in runs
        ]  # fmt: skip
        index = {(r.variant, r.seed): i for i, r in enumerate(runs)}
        final = set()

        def drain(wait_s: float) -> None:
            deadline = time.monotonic() + wait_s
            while True:
                try:
                    kind, fields = updates.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    return
                key = (fields["variant"], fields["seed"])
                if key in final:
                    continue  # a progress snapshot that overtook the final one
                runs[index[key]] = Run(**fields)
                if kind == "final":
                    final.add(key)

        try:
            for worker in workers:
                worker.start()
            next_print = time.monotonic() + progress_every_s
            while len(final) < len(runs):
                drain(0.2)
                failed = [r for r in runs if r.error]
                if failed:
                    raise DemoError(f"run {failed[0].variant}/seed {failed[0].seed} failed: "
                                    f"{failed[0].error}")  # fmt: skip
                ended = [(w, key) for w, key in zip(workers, index) if w.exitcode is not None]
                if any(key not in final for _, key in ended):
                    drain(2.0)  # its final snapshot may still be in the queue
                    for worker, key in ended:
                        if key not in final:
                            raise DemoError(f"run {worker.name} died (exit code {worker.exitcode})")
                if progress_every_s > 0 and time.monotonic() >= next_print:
                    for line in progress_lines(runs, config, time.monotonic() - started):
                        log(line)
                    line = labeler_line(services["labeler"].address, config)
                    if line:
                        log(line)
                    next_print = time.monotonic() + progress_every_s
            lab = labeler_stats(services["labeler"].address)
            cpu = {
                "reward_server": cpu_seconds(services["server"]),
                "labeler": cpu_seconds(services["labeler"]),
                "runs": round(sum(r.cpu_s for r in runs), 1),
            }
        finally:
            stop.set()
            deadline = time.monotonic() + 20
            for worker in workers:
                worker.join(timeout=max(0.0, deadline - time.monotonic()))
                if worker.is_alive():
                    worker.kill()
    results = summarize(runs, config, time.monotonic() - started)
    results["cpu_s"] = cpu
    teacher = teacher_accuracy(runs)
    if teacher["labels"]:
        results["teacher"] = teacher
        results["teacher_accuracy"] = teacher["accuracy"]
    if lab is not None:
        results["labeler"] = {"queries_leased": int(lab.queries_leased),
                              "labels_accepted": int(lab.labels_accepted)}  # fmt: skip
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "cartpole.json").write_text(json.dumps(results, indent=2) + "\n")
        plot(results, config, out_dir / "cartpole.png")
    return results


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
    d = CartPoleConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_labeler_arguments(p, d.labeler_in_flight)
    p.add_argument("--seeds", type=int, nargs="+", default=d.seeds)
    p.add_argument("--variants", nargs="+", default=d.variants, choices=list(VARIANTS))
    p.add_argument("--steps", type=int, default=d.env_steps, help="env steps per run")
    p.add_argument("--envs", type=int, default=d.n_envs, help="envs per run")
    p.add_argument("--k", type=int, default=d.k, help="relative offset k")
    p.add_argument("--pairs-per-1000-steps", type=int, default=d.pairs_per_1000_steps,
                   help="label rate: queries sampled per 1000 env steps")
    p.add_argument("--query-strategy", default=d.query_strategy,
                   choices=["uniform", "disagreement", "entropy"])
    p.add_argument("--teacher-mistake", type=float, default=d.teacher_mistake,
                   help="share of the scripted teacher's labels flipped")
    p.add_argument("--sac-batch", type=int, default=d.sac_batch_size)
    p.add_argument("--relabel-every-versions", type=int, default=d.relabel_every_versions)
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--out", default=str(REPO / "demo-results"))
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR", str(REPO / "build")))
    p.add_argument("--progress-every", type=float, default=10.0, help="seconds")
    return p.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(argv)
    config = CartPoleConfig(
        seeds=args.seeds,
        variants=args.variants,
        env_steps=args.steps,
        n_envs=args.envs,
        k=args.k,
        pairs_per_1000_steps=args.pairs_per_1000_steps,
        query_strategy=args.query_strategy,
        teacher_mistake=args.teacher_mistake,
        sac_batch_size=args.sac_batch,
        relabel_every_versions=args.relabel_every_versions,
        eval_every=args.eval_every,
        **labeler_fields(args),
    )
    out = Path(args.out)
    stop_on_signals()
    log = lambda line: print(line, flush=True)  # noqa: E731
    log(
        f"CartPole x AR3L: {', '.join(config.variants)} x seeds {config.seeds}; "
        f"{config.env_steps} env steps per run over {config.n_envs} envs; k={config.k}, "
        f"tau={config.tau}; SAC batch {config.sac_batch_size}; labels: {config.backend}"
    )
    try:
        results = run_experiment(config, Path(args.build), out_dir=out,
                                 progress_every_s=args.progress_every, log=log)  # fmt: skip
    except Interrupted as what:
        log(f"interrupted ({what}): the reward server and the labeler were stopped")
        return 130
    except DemoError as error:
        log(f"cartpole failed: {error}")
        return 1
    log("")
    log(table(results, config))
    log(f"wrote {out / 'cartpole.json'} and {out / 'cartpole.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
