#!/usr/bin/python3
"""Labels to success on RingWorld: uniform vs disagreement vs entropy query selection.

Runs `make demo`'s setup (examples/ringworld/run_demo.py: tabular Q-learning on the service's
reward, the scripted teacher) for the relative variant with each query strategy, at each
label rate, several seeds each, the teacher flipping ``--mistake`` of its labels (0.15: ~0.85
accuracy). For every run it reports the labels stored when a greedy evaluation first reached
``--success`` clockwise progress per step (none: never), and the final progress. The audit set
is off (``audit_fraction`` 0) so that every label trains and the strategies are compared on
the labels they pay for alone. Results: demo-results/labels_to_success.json and a table.

    make build-job && PYTHONPATH=build/python:clients/python \\
        /usr/bin/python3 examples/ringworld/labels_to_success.py
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import run_demo  # noqa: E402


def main() -> int:
    d = run_demo.DemoConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--strategies", nargs="+", default=["uniform", "disagreement", "entropy"])
    p.add_argument("--rates", type=int, nargs="+", default=[50, 25],
                   help="pairs_per_1000_steps settings to run")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--variant", default="relative", choices=list(run_demo.VARIANTS))
    p.add_argument("--steps", type=int, default=d.env_steps)
    p.add_argument("--mistake", type=float, default=0.15)
    p.add_argument("--success", type=float, default=0.9)
    p.add_argument("--uniform-share", type=float, default=None,
                   help="query_uniform_share of the active strategies (unset: server default)")
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--out", default=str(run_demo.REPO / "demo-results"))
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR",
                                                      str(run_demo.REPO / "build")))
    args = p.parse_args()
    log = lambda line: print(line, flush=True)  # noqa: E731
    run_demo.stop_on_signals()
    rows: List[Dict[str, Any]] = []
    for rate in args.rates:
        for strategy in args.strategies:
            config = replace(d, seeds=args.seeds, variants=[args.variant], env_steps=args.steps,
                             pairs_per_1000_steps=rate, query_strategy=strategy,
                             query_uniform_share=args.uniform_share, audit_fraction=0.0,
                             scripted_mistake=args.mistake, success_progress=args.success,
                             eval_every=args.eval_every)
            log(f"--- {strategy}, {rate} pairs per 1000 steps, seeds {args.seeds}")
            try:
                results = run_demo.run_experiment(config, Path(args.build), out_dir=None,
                                                  progress_every_s=30, log=log)
            except run_demo.DemoError as error:
                log(f"failed: {error}")
                return 1
            r = results[args.variant]
            for i, seed in enumerate(r["seeds"]):
                rows.append({
                    "strategy": strategy, "pairs_per_1000_steps": rate, "seed": seed,
                    "labels_at_success": r["labels_at_success_per_seed"][i],
                    "steps_at_success": r["steps_at_success_per_seed"][i],
                    "final_progress": r["per_seed"][i],
                    "labels_total": r["labels_used_per_seed"][i],
                    "queries_sampled": r["queries_sampled_per_seed"][i],
                    "queries_sampled_active": r["queries_sampled_active_per_seed"][i],
                    "query_scoring_seconds": r["query_scoring_seconds_per_seed"][i],
                    "reward_server_cpu_s": results["cpu_s"]["reward_server"],
                })  # fmt: skip
            log(table(rows[-len(r["seeds"]):]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "labels_to_success.json").write_text(
        json.dumps({"config": vars(args), "runs": rows}, indent=2) + "\n")
    log("")
    log(table(rows))
    log(f"wrote {out / 'labels_to_success.json'}")
    return 0


def table(rows: List[Dict[str, Any]]) -> str:
    lines = [f"{'strategy':<13} {'rate':>4} {'seed':>4} {'labels to success':>17} "
             f"{'steps to success':>16} {'final progress':>14} {'labels used':>11}"]
    for row in rows:
        at = row["labels_at_success"]
        steps = row["steps_at_success"]
        lines.append(
            f"{row['strategy']:<13} {row['pairs_per_1000_steps']:>4} {row['seed']:>4} "
            f"{'never' if at is None else at:>17} {'-' if steps is None else steps:>16} "
            f"{row['final_progress']:>+14.2f} {row['labels_total']:>11}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
