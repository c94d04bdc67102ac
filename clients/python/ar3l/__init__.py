"""AR3L: the Python client of the AR3L reward service (``ar3l.v1.RewardService``).

Trainers send rendered frames and get absolute, relative and dual rewards back; labelers lease
preference queries and send labels. Quick start::

    import ar3l
    client = ar3l.RewardClient("127.0.0.1:50051")
    session = client.create_session("Keep moving clockwise around the ring.")
    batch = session.compute_rewards(frames, steps=steps, env_ids=env_ids)  # (N, H, W, 3) uint8
    batch.dual, batch.absolute, batch.relative, batch.model_version, batch.errors
    batch.absolute_std, batch.relative_std_forward, ...      # the ensembles' uncertainty
    again = session.relabel(frames, env_ids, episode_ids, steps)  # held frames, newest model

Every failure raises :class:`AR3LError` (``.code`` is a :class:`grpc.StatusCode`). Trainer
wrappers (gymnasium, stable-baselines3) are in :mod:`ar3l.wrappers`. The wire messages are
the generated ``ar3l_pb.v1`` modules (``from ar3l_pb.v1 import reward_service_pb2``).
A trainer sending many frames per second should call :func:`tune_allocator` once at start-up.
Off-policy learners can keep their frames in :class:`FrameReplayBuffer` (:mod:`ar3l.replay`)
and relabel them when the reward models improve.
"""

from ._proto import common_pb2, reward_service_pb2
from .allocator import tune_allocator
from .client import RewardClient, Session, session_config
from .errors import AR3LError, ItemError, status_code
from .frames import build_observations, build_request, to_image
from .replay import FrameReplayBuffer, ReplaySample
from .stream import RewardStream
from .types import (
    FIRST_BETTER,
    REWARD_ARRAYS,
    SECOND_BETTER,
    UNSURE,
    FailOutcome,
    LabelOutcome,
    LeasedQuery,
    PairLabel,
    QueryFailure,
    QueryLabel,
    RelabelBatch,
    RewardBatch,
)

__version__ = "0.1.0"

__all__ = [
    "AR3LError",
    "FIRST_BETTER",
    "FailOutcome",
    "FrameReplayBuffer",
    "ItemError",
    "LabelOutcome",
    "LeasedQuery",
    "PairLabel",
    "QueryFailure",
    "QueryLabel",
    "REWARD_ARRAYS",
    "RelabelBatch",
    "ReplaySample",
    "RewardBatch",
    "RewardClient",
    "RewardStream",
    "SECOND_BETTER",
    "Session",
    "UNSURE",
    "build_observations",
    "build_request",
    "common_pb2",
    "reward_service_pb2",
    "session_config",
    "status_code",
    "to_image",
    "tune_allocator",
]
