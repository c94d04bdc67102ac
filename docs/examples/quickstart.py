"""Quick start of the AR3L Python client (docs/api.md): a session, rewards over a stream,
leased queries labelled by a hand-written rule, offline training, stats.

Run against a server:  PYTHONPATH=build/python:clients/python \
    python3 docs/examples/quickstart.py 127.0.0.1:50051
"""
import sys
import uuid

import numpy as np

import ar3l

address = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:50051"
client = ar3l.RewardClient(address)  # token="...", root_certificates="ca.pem" for TLS
client.wait_ready(timeout=30)
print("health:", client.health_check())

# Small models so that the example runs in seconds; every SessionConfig field can be given.
session = client.create_session(
    "Make the image brighter.", session_id=f"quickstart-{uuid.uuid4().hex[:8]}", k=2, seed=1,
    ensemble_size=1, input_width=48, input_height=48, pairs_per_1000_steps=200)

# Two envs, 40 steps each, streamed; a frame's brightness is its ground-truth progress.
with session.stream() as stream:
    for t in range(40):
        level = np.array([t, 39 - t]) * 6                      # env 0 brightens, env 1 darkens
        frames = np.repeat(level.astype(np.uint8), 48 * 48 * 3).reshape(2, 48, 48, 3)
        batch = stream.step(frames, steps=t, env_ids=["0", "1"], ground_truth=level)
print("last rewards: dual", batch.dual, "relative", batch.relative,
      "model_version", batch.model_version)

# Be the labeler: lease the sampled pairs (the sampler writes them in the background, so
# long-poll up to 5 s), label them from the ground truth, send the labels back.
queries = session.lease_queries(max_queries=100, lease_ms=60_000, max_wait_ms=5000)
labels = [ar3l.QueryLabel(q.id, ar3l.SECOND_BETTER if q.ground_truth_second > q.ground_truth_first
                          else ar3l.FIRST_BETTER, source_backend="rule")
          for q in queries]
outcomes = session.ingest_labels(labels)
print(f"leased {len(queries)} queries, accepted {sum(o.accepted for o in outcomes)} labels")

info = session.train(50)                                       # 50 gradient updates now
print("model_version", info.model_version, "relative accuracy",
      round(info.metrics.relative_accuracy, 3))
stats = session.stats()
print("frames", stats.counters.frames, "queries labelled", stats.counters.queries_labelled)
session.delete()
