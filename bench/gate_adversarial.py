#!/usr/bin/python3
"""The promotion gate against a teacher that turns adversarial (issue 16's gate measurement).

Starts an ``ar3l-reward-server`` on a free loopback port with a temporary database and two
sessions per seed that differ only in ``promotion_gate``: both hold out ``audit_fraction`` of
their labels as the audit set. Each round sends the same labelled RingWorld pairs to both
(frames of positions 0..6, half the ring, so one score per frame can order them all; label 1
when the second frame is further clockwise) and trains both for ``--updates``. From round
``--switch`` on, the teacher inverts every label, the audit set's share included, as a VLM
that turns against the goal would. After each round it reads each session's served version
and audit accuracy, and measures the served absolute model against the ground truth itself:
the share of the 21 position pairs whose absolute scores are in the true order.

    make build-job && PYTHONPATH=build/python:clients/python \\
        /usr/bin/python3 bench/gate_adversarial.py

Prints one table per seed and writes build/gate-adversarial.json.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Dict, List

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "examples" / "common"))
sys.path.insert(0, str(REPO / "examples" / "ringworld"))

import numpy as np  # noqa: E402

from demo_services import Child, find_binaries  # noqa: E402
from ringworld_env import frame_of  # noqa: E402

POSITIONS = 7  # 0..6: half the ring, totally ordered by clockwise progress
GOAL = "Keep moving clockwise around the ring."


def true_order_accuracy(session: Any) -> float:
    """Share of position pairs (i < j) the served absolute model scores in the true order."""
    frames = np.stack([frame_of(p) for p in range(POSITIONS)])
    batch = session.compute_rewards(frames, steps=[0] * POSITIONS,
                                    env_ids=[f"probe{p}" for p in range(POSITIONS)])
    scores = batch.absolute
    pairs = list(itertools.combinations(range(POSITIONS), 2))
    return sum(scores[j] > scores[i] for i, j in pairs) / len(pairs)


def run_seed(client: Any, seed: int, args: argparse.Namespace, log) -> List[Dict[str, Any]]:
    import ar3l

    sessions = {}
    for gated in (True, False):
        sessions[gated] = client.create_session(
            GOAL, session_id=f"gate-{'on' if gated else 'off'}-s{seed}", seed=seed,
            input_width=48, input_height=48, learning_rate=1e-3, pairs_per_1000_steps=0,
            updates_per_1000_steps=0, audit_fraction=args.audit_fraction,
            promotion_gate=gated, promotion_margin=args.margin)  # fmt: skip
    rng = np.random.default_rng(seed)
    rows = []
    for round_ in range(1, args.rounds + 1):
        adversarial = round_ >= args.switch
        labels = []
        for _ in range(args.labels_per_round):
            a, b = rng.choice(POSITIONS, size=2, replace=False)
            truth = int(b > a)
            labels.append(ar3l.PairLabel("", frame_of(a), frame_of(b),
                                         1 - truth if adversarial else truth,
                                         source_backend="scripted"))  # fmt: skip
        row: Dict[str, Any] = {"round": round_, "teacher": "inverted" if adversarial else "right"}
        for gated, session in sessions.items():
            session.ingest_labels(labels, raise_on_rejected=True)
            info = session.train(args.updates)
            stats = session.stats()
            key = "gated" if gated else "ungated"
            row[key] = {
                "version": int(info.model_version),
                "audit_pairs": int(info.metrics.audit_pairs),
                "audit_absolute_accuracy": round(info.metrics.audit_absolute_accuracy, 3),
                "audit_relative_accuracy": round(info.metrics.audit_relative_accuracy, 3),
                "true_order_accuracy": round(true_order_accuracy(session), 3),
                "promoted": int(stats.counters.snapshots_promoted),
                "refused": int(stats.counters.snapshots_refused),
            }
        rows.append(row)
        g, u = row["gated"], row["ungated"]
        log(f"seed {seed} round {round_:2d} ({row['teacher']:>8}): gated v{g['version']:<3d} "
            f"audit {g['audit_absolute_accuracy']:.2f} true {g['true_order_accuracy']:.2f} "
            f"(promoted {g['promoted']}, refused {g['refused']}) | ungated v{u['version']:<3d} "
            f"audit {u['audit_absolute_accuracy']:.2f} true {u['true_order_accuracy']:.2f}")
    for session in sessions.values():
        session.delete()
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--rounds", type=int, default=12)
    p.add_argument("--switch", type=int, default=5, help="first round with inverted labels")
    p.add_argument("--labels-per-round", type=int, default=40)
    p.add_argument("--updates", type=int, default=60)
    p.add_argument("--audit-fraction", type=float, default=0.2)
    p.add_argument("--margin", type=float, default=0.02)
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR", str(REPO / "build")))
    args = p.parse_args()
    build = Path(args.build)
    sys.path.insert(0, str(build / "python"))
    sys.path.insert(0, str(REPO / "clients" / "python"))
    import ar3l

    log = lambda line: print(line, flush=True)  # noqa: E731
    binaries = find_binaries(build)
    with tempfile.TemporaryDirectory(prefix="ar3l-gate-") as tmp:
        server = Child("reward-server",
                       [str(binaries["server"]), "--listen", "127.0.0.1:0", "--db",
                        str(Path(tmp) / "ar3l.db"), "--metrics-listen", "off"],
                       Path(tmp), dict(os.environ)).start()  # fmt: skip
        try:
            client = ar3l.RewardClient(server.address, timeout=300.0)
            results = {seed: run_seed(client, seed, args, log) for seed in args.seeds}
            client.close()
        finally:
            server.stop()
    out = build / "gate-adversarial.json"
    out.write_text(json.dumps({"config": vars(args), "seeds": results}, indent=2) + "\n")
    log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
