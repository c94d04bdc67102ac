#!/usr/bin/python3
"""Labels to success on CartPole: uniform vs disagreement vs entropy query selection.

Runs `make cartpole`'s setup (examples/cartpole/run_cartpole.py: SAC on the service's reward,
the scripted teacher at the paper's label accuracy 0.91) for one variant (default ``dual``, the
paper's alpha 0.5) with each query strategy, at each label rate (``pairs_per_1000_steps``),
several seeds each. For every run it reports the labels stored when the deterministic policy's
evaluation (5 episodes every ``--eval-every`` env steps) first succeeded in all episodes, and
the success of the last evaluation. The audit set is off (``audit_fraction`` 0) so that every
label trains and the strategies are compared on the labels they pay for alone. Results:
demo-results/cartpole_labels_to_success.json and a table.

    make build-job && PYTHONPATH=build/python:clients/python \\
        /usr/bin/python3 examples/cartpole/labels_to_success.py
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict, List

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import run_cartpole  # noqa: E402


def main() -> int:
    d = run_cartpole.CartPoleConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--strategies", nargs="+", default=["uniform", "disagreement", "entropy"])
    p.add_argument("--rates", type=int, nargs="+", default=[25, 12],
                   help="pairs_per_1000_steps settings to run")
    p.add_argument("--seeds", type=int, nargs="+", default=d.seeds)
    p.add_argument("--variant", default="dual",
                   choices=[v for v, x in run_cartpole.VARIANTS.items() if x.reward == "ar3l"])
    p.add_argument("--steps", type=int, default=8_000, help="env steps per run")
    p.add_argument("--teacher-mistake", type=float, default=d.teacher_mistake)
    p.add_argument("--uniform-share", type=float, default=None,
                   help="query_uniform_share of the active strategies (unset: server default)")
    p.add_argument("--eval-every", type=int, default=d.eval_every)
    p.add_argument("--out", default=str(run_cartpole.REPO / "demo-results"))
    p.add_argument("--build", default=os.environ.get("AR3L_BUILD_DIR",
                                                      str(run_cartpole.REPO / "build")))
    args = p.parse_args()
    log = lambda line: print(line, flush=True)  # noqa: E731
    run_cartpole.stop_on_signals()
    rows: List[Dict[str, Any]] = []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for rate in args.rates:
        for strategy in args.strategies:
            config = replace(d, seeds=args.seeds, variants=[args.variant], env_steps=args.steps,
                             pairs_per_1000_steps=rate, query_strategy=strategy,
                             query_uniform_share=args.uniform_share, audit_fraction=0.0,
                             teacher_mistake=args.teacher_mistake, eval_every=args.eval_every)
            log(f"--- {strategy}, {rate} pairs per 1000 steps, seeds {args.seeds}")
            try:
                results = run_cartpole.run_experiment(config, Path(args.build), out_dir=None,
                                                      progress_every_s=60, log=log)
            except run_cartpole.DemoError as error:
                log(f"failed: {error}")
                return 1
            r = results[args.variant]
            for i, seed in enumerate(r["seeds"]):
                first = r["first_success_per_seed"][i]
                rows.append({
                    "strategy": strategy, "pairs_per_1000_steps": rate, "seed": seed,
                    "labels_at_success": None if first is None else first["labels"],
                    "steps_at_success": None if first is None else first["env_steps"],
                    "final_success": r["per_seed_final"][i],
                    "labels_total": r["labels_used_per_seed"][i],
                    "queries_sampled": r["counters_per_seed"][i].get("queries_sampled"),
                    "queries_sampled_active": r["counters_per_seed"][i].get("queries_sampled_active"),
                    "query_scoring_seconds": r["counters_per_seed"][i].get("query_scoring_seconds"),
                    "teacher_accuracy": results.get("teacher_accuracy"),
                    "reward_server_cpu_s": results["cpu_s"]["reward_server"],
                })  # fmt: skip
            log(table(rows[-len(r["seeds"]):]))
            # Written after every set: a long sweep keeps what it measured if stopped.
            (out / "cartpole_labels_to_success.json").write_text(
                json.dumps({"config": vars(args), "runs": rows}, indent=2) + "\n")
    log("")
    log(table(rows))
    log(f"wrote {out / 'cartpole_labels_to_success.json'}")
    return 0


def table(rows: List[Dict[str, Any]]) -> str:
    lines = [f"{'strategy':<13} {'rate':>4} {'seed':>4} {'labels to success':>17} "
             f"{'steps to success':>16} {'final success':>13} {'labels used':>11}"]
    for row in rows:
        at = row["labels_at_success"]
        steps = row["steps_at_success"]
        lines.append(
            f"{row['strategy']:<13} {row['pairs_per_1000_steps']:>4} {row['seed']:>4} "
            f"{'never' if at is None else at:>17} {'-' if steps is None else steps:>16} "
            f"{row['final_success']:>13.2f} {row['labels_total']:>11}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
