#!/usr/bin/python3
"""End-to-end job of `make container-test`, run on the host against the compose stack.

  e2e_job.py run    --server HOST:PORT --labeler HOST:PORT --state FILE
  e2e_job.py verify --server HOST:PORT --state FILE

`run` creates a RingWorld session ("Keep moving clockwise around the ring.", k = 1), steps four
envs with a random policy and posts their frames (84x84 RGB, the ring position as ground truth)
through ComputeRewards, a few hundred frames at least, until the session has labels and a
trained model: the labels come only from the labeler container (its scripted teacher, cyclic
period 12; this job never labels), the model version from the server's online trainer. It
checks the rewards (finite, one per frame, model version reported), the labeler's own stats
(queries leased, labels accepted), and writes the session id, label count and model version
to FILE.

`verify` runs after the stack went down and came up again on the same volumes: the session must
still be there with at least as many labels and at least the model version `run` saw (the
server checkpoints every session on SIGTERM), and must still answer rewards with that model.

Uses the Python client (clients/python) and the generated stubs (PYTHONPATH=<stubs>:clients/python,
the system interpreter with python3-grpcio, python3-protobuf and python3-numpy). Exit 0 on
success; on failure one line `e2e: FAILED: ...` and exit 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Dict

import numpy as np

import ar3l

GOAL = "Keep moving clockwise around the ring."
POSITIONS = 12  # RingWorld: 12 positions; the labeler's --scripted-cyclic-period matches
SIDE = 84
ENVS = 4
EPISODE_STEPS = 50


class Failed(Exception):
    pass


def log(message: str) -> None:
    print(f"e2e: {message}", flush=True)


def check(condition: bool, message: str) -> None:
    if not condition:
        raise Failed(message)


def render(position: int) -> np.ndarray:
    """An 84x84 RGB frame: a grey ring and a red dot at `position` (clockwise from the top)."""
    y, x = np.mgrid[0:SIDE, 0:SIDE].astype(np.float32)
    c = (SIDE - 1) / 2.0
    frame = np.full((SIDE, SIDE, 3), 255, np.uint8)
    radius = np.hypot(x - c, y - c)
    frame[np.abs(radius - 30.0) < 1.5] = (160, 160, 160)
    angle = 2.0 * math.pi * position / POSITIONS
    dx, dy = c + 30.0 * math.sin(angle), c - 30.0 * math.cos(angle)
    frame[np.hypot(x - dx, y - dy) < 6.0] = (220, 30, 30)
    return frame


def labeler_stats(address: str) -> Any:
    import grpc
    from ar3l_pb.v1 import labeler_service_pb2, labeler_service_pb2_grpc

    with grpc.insecure_channel(address) as channel:
        stub = labeler_service_pb2_grpc.LabelerServiceStub(channel)
        return stub.GetLabelerStats(labeler_service_pb2.GetLabelerStatsRequest(), timeout=10)


def run(args: argparse.Namespace) -> Dict[str, Any]:
    client = ar3l.RewardClient(args.server, timeout=60.0)
    client.wait_ready(timeout=30.0)
    check(client.health_check("ar3l.v1.RewardService") == "SERVING", "reward service not SERVING")
    session = client.create_session(
        GOAL,
        k=1,
        seed=7,
        pairs_per_1000_steps=200,
        updates_per_1000_steps=200,
        replay_keep_fraction=1.0,
    )
    log(f"session {session.id} on {args.server}")

    rng = np.random.default_rng(7)
    frames_by_position = [render(p) for p in range(POSITIONS)]
    positions = rng.integers(0, POSITIONS, ENVS)
    episode = np.zeros(ENVS, np.int64)
    step = 0
    frames_sent = 0
    versions_seen = set()
    deadline = time.monotonic() + args.timeout
    info = session.refresh().info
    while True:
        t = step % EPISODE_STEPS
        if t == 0 and step > 0:
            episode += 1
            positions = rng.integers(0, POSITIONS, ENVS)
        elif t > 0:
            positions = (positions + rng.integers(-1, 2, ENVS)) % POSITIONS
        batch = session.compute_rewards(
            np.stack([frames_by_position[p] for p in positions]),
            steps=t,
            env_ids=[f"env{i}" for i in range(ENVS)],
            episode_ids=[f"ep{e}" for e in episode],
            ground_truth=[float(p) for p in positions],
            raise_on_item_error=True,
        )
        check(len(batch.dual) == ENVS, f"{len(batch.dual)} rewards for {ENVS} frames")
        check(bool(np.all(np.isfinite(batch.dual))), f"non-finite rewards {batch.dual}")
        versions_seen.update(int(v) for v in batch.model_version)
        frames_sent += ENVS
        step += 1
        if step % 25 == 0:
            info = session.refresh().info
            c = info.counters
            if step % 100 == 0:
                log(
                    f"{frames_sent} frames: {c.queries_sampled} queries sampled, {c.labels} "
                    f"labels, {c.train_updates} updates, model version {info.model_version}"
                )
            if frames_sent >= args.min_frames and c.labels > 0 and info.model_version > 0:
                break
        check(
            time.monotonic() < deadline,
            f"no labels and trained model after {frames_sent} frames / {args.timeout:.0f} s "
            f"(labels {info.counters.labels}, model version {info.model_version})",
        )

    # The labels came from the labeler container: its counters say so.
    lab = labeler_stats(args.labeler)
    log(
        f"labeler: {lab.queries_leased} queries leased, {lab.labels_accepted} labels accepted "
        f"({', '.join(f'{b.backend}: {b.labels}' for b in lab.backends)})"
    )
    check(lab.queries_leased > 0 and lab.labels_accepted > 0, "the labeler labelled nothing")
    check(any(b.backend == "scripted" and b.labels > 0 for b in lab.backends),
          "no labels from the scripted backend")  # fmt: skip

    # Rewards carry the new model version.
    time.sleep(0.5)
    info = session.refresh().info
    batch = session.compute_rewards(
        np.stack([frames_by_position[p] for p in positions]), steps=t + 1,
        env_ids=[f"env{i}" for i in range(ENVS)], episode_ids=[f"ep{e}" for e in episode],
    )  # fmt: skip
    check(int(batch.model_version[0]) > 0, "rewards still come from the untrained model")
    state = {
        "session_id": session.id,
        "labels": int(info.counters.labels),
        "model_version": int(info.model_version),
        "frames": frames_sent,
        "queries_sampled": int(info.counters.queries_sampled),
        "labeler_labels_accepted": int(lab.labels_accepted),
    }
    log(
        f"ok: {frames_sent} frames rewarded, {state['labels']} labels, model version "
        f"{min(versions_seen)} -> {state['model_version']}"
    )
    return state


def verify(args: argparse.Namespace) -> Dict[str, Any]:
    saved = json.loads(Path(args.state).read_text())
    client = ar3l.RewardClient(args.server, timeout=60.0)
    client.wait_ready(timeout=30.0)
    ids = [s.id for s in client.list_sessions()]
    check(saved["session_id"] in ids, f"session {saved['session_id']} gone after restart ({ids})")
    info = client.get_session(saved["session_id"]).info
    check(info.config.goal == GOAL, f"goal changed: {info.config.goal!r}")
    check(
        info.counters.labels >= saved["labels"],
        f"labels {info.counters.labels} after restart, {saved['labels']} before",
    )
    check(
        info.model_version >= saved["model_version"],
        f"model version {info.model_version} after restart, {saved['model_version']} before",
    )
    session = client.session(saved["session_id"])
    batch = session.compute_rewards(render(0), steps=0, env_ids="after-restart",
                                    raise_on_item_error=True)  # fmt: skip
    check(int(batch.model_version[0]) >= saved["model_version"],
          f"rewards from model version {int(batch.model_version[0])} after restart")  # fmt: skip
    log(
        f"ok after restart: session {saved['session_id']} with {info.counters.labels} labels, "
        f"model version {info.model_version} (before: {saved['labels']} labels, version "
        f"{saved['model_version']})"
    )
    return {"labels": int(info.counters.labels), "model_version": int(info.model_version)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("phase", choices=["run", "verify"])
    p.add_argument("--server", default="127.0.0.1:50051")
    p.add_argument("--labeler", default="127.0.0.1:50061")
    p.add_argument("--state", required=True, help="JSON file written by run, read by verify")
    p.add_argument("--min-frames", type=int, default=400)
    p.add_argument("--timeout", type=float, default=300.0, help="seconds for run")
    args = p.parse_args()
    try:
        if args.phase == "run":
            state = run(args)
            Path(args.state).write_text(json.dumps(state, indent=2) + "\n")
        else:
            verify(args)
    except Failed as failure:
        log(f"FAILED: {failure}")
        return 1
    except ar3l.AR3LError as error:
        log(f"FAILED: {error}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
