"""Result and input values of the AR3L client (what trainers and labelers handle instead of
the wire messages where that is simpler). Wire messages are in ``ar3l_pb.v1``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import grpc
import numpy as np

from ._proto import common_pb2, reward_service_pb2
from .errors import AR3LError, ItemError, status_code
from .frames import FrameLike, to_image

#: Label value: the second image is closer to the goal.
SECOND_BETTER = 1
#: Label value: the first image is closer to the goal.
FIRST_BETTER = 0
#: Label value: equal, or the labeler is unsure.
UNSURE = -1

_SIGNALS = ("absolute", "relative", "dual")


@dataclass(frozen=True)
class RewardBatch:
    """The rewards of one ``ComputeRewards`` request (unary, or one message of a stream).

    All arrays have one entry per observation of the request, in request order. An
    observation the server rejected has ``NaN`` rewards, model version 0, ``ok[i] == False``
    and its reason in ``errors[i]``.

    Attributes:
        absolute: float32 absolute rewards (mean of the absolute ensemble), in [-1, 1].
        relative: float32 relative rewards versus the frame of step t - k: -1, 0 or +1.
        dual: float32 ``alpha * absolute + (1 - alpha) * relative``.
        model_version: uint64 version of the model snapshot that scored each frame.
        errors: ``None`` for a rewarded observation, else its :class:`~ar3l.ItemError`.
        request_id: The request's id, as echoed by the server.
    """

    absolute: np.ndarray
    relative: np.ndarray
    dual: np.ndarray
    model_version: np.ndarray
    errors: List[Optional[ItemError]]
    request_id: int = 0

    @classmethod
    def from_response(
        cls, response: "reward_service_pb2.ComputeRewardsResponse"
    ) -> "RewardBatch":
        """Converts a ``ComputeRewardsResponse`` whose whole-request ``error`` is not set."""
        n = len(response.items)
        absolute = np.full(n, np.nan, dtype=np.float32)
        relative = np.full(n, np.nan, dtype=np.float32)
        dual = np.full(n, np.nan, dtype=np.float32)
        version = np.zeros(n, dtype=np.uint64)
        errors: List[Optional[ItemError]] = [None] * n
        for i, item in enumerate(response.items):
            kind = item.WhichOneof("result")
            if kind == "reward":
                absolute[i] = item.reward.absolute
                relative[i] = item.reward.relative
                dual[i] = item.reward.dual
                version[i] = item.reward.model_version
            elif kind == "error":
                errors[i] = ItemError(status_code(item.error.code), item.error.message, i)
            else:
                errors[i] = ItemError(
                    grpc.StatusCode.INTERNAL, f"observations[{i}]: the server sent no result", i
                )
        return cls(absolute, relative, dual, version, errors, int(response.request_id))

    def __len__(self) -> int:
        return len(self.errors)

    @property
    def ok(self) -> np.ndarray:
        """Boolean mask: True where the observation was rewarded."""
        return np.fromiter((e is None for e in self.errors), dtype=bool, count=len(self.errors))

    @property
    def failed(self) -> List[ItemError]:
        """The per-item errors only (each carries its ``index``)."""
        return [e for e in self.errors if e is not None]

    def signal(self, name: str) -> np.ndarray:
        """The rewards of one signal by name: ``"absolute"``, ``"relative"`` or ``"dual"``."""
        if name not in _SIGNALS:
            raise ValueError(f"reward signal must be one of {_SIGNALS}, got {name!r}")
        return getattr(self, name)

    def raise_for_errors(self) -> None:
        """Raises an :class:`~ar3l.AR3LError` when any observation failed: the code of the
        first failure, a message counting and quoting the failures, and all of them in
        ``item_errors``."""
        failed = self.failed
        if not failed:
            return
        shown = "; ".join(e.message for e in failed[:3])
        more = f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""
        raise AR3LError(
            failed[0].code,
            f"{len(failed)} of {len(self)} observations failed: {shown}{more}",
            request_id=self.request_id,
            item_errors=failed,
        )


@dataclass(frozen=True)
class LeasedQuery:
    """A preference query leased to a labeler: is ``second`` closer to ``goal`` than
    ``first``? Answer with :class:`QueryLabel` (``ingest_labels``) or give it back with
    ``fail_queries``.

    Attributes:
        id: Server-assigned query id (positive).
        session_id: The session that sampled the pair.
        goal: The session's natural-language goal.
        first: The first image ("Image 1"), a PNG or JPEG ``ar3l.v1.Image`` with width and
            height set; ``first.data`` holds the file bytes.
        second: The second image ("Image 2"), encoded like ``first``.
        ground_truth_first: The trainer's ground-truth score of ``first``, if it sent one.
        ground_truth_second: Likewise for ``second``.
        lease_deadline_unix_ms: When the lease ends (Unix epoch milliseconds).
        attempts: Failed or expired attempts before this lease.
    """

    id: int
    session_id: str
    goal: str
    first: "common_pb2.Image"
    second: "common_pb2.Image"
    ground_truth_first: Optional[float]
    ground_truth_second: Optional[float]
    lease_deadline_unix_ms: int
    attempts: int

    @classmethod
    def from_proto(cls, query: "common_pb2.Query") -> "LeasedQuery":
        """Converts an ``ar3l.v1.Query``."""
        return cls(
            id=int(query.id),
            session_id=query.session_id,
            goal=query.goal,
            first=query.first,
            second=query.second,
            ground_truth_first=(
                query.ground_truth_first if query.HasField("ground_truth_first") else None
            ),
            ground_truth_second=(
                query.ground_truth_second if query.HasField("ground_truth_second") else None
            ),
            lease_deadline_unix_ms=int(query.lease_deadline_unix_ms),
            attempts=int(query.attempts),
        )


@dataclass
class QueryLabel:
    """A label for a leased query (idempotent by query id: the first label wins).

    Attributes:
        query_id: The leased query's id (:attr:`LeasedQuery.id`).
        label: 1 = second image closer to the goal, 0 = first one, -1 = equal or unsure.
        source_backend: Which labeler backend produced it ("gemini", "scripted", ...).
        model: The VLM model name; empty for the scripted teacher.
        prompt_style: "S1", "S2", "S2+CoT", "S1_2" or "S2_2".
        raw_answer: The VLM's answer text, kept for audits.
        latency_ms: Wall time spent on the pair, retries included.
        input_tokens: Prompt tokens billed.
        output_tokens: Output tokens billed.
    """

    query_id: int
    label: Optional[int]
    source_backend: str = ""
    model: str = ""
    prompt_style: str = ""
    raw_answer: str = ""
    latency_ms: int = 0
    input_tokens: int = 0
    output_tokens: int = 0

    def to_proto(self) -> "common_pb2.LabelRecord":
        """The ``ar3l.v1.LabelRecord`` of this label."""
        record = _record(self)
        record.query_id = int(self.query_id)
        return record


@dataclass
class PairLabel:
    """A label for a frame pair labelled elsewhere (e.g. an offline dataset); every record
    adds a pair to the session's training set (no deduplication).

    Attributes:
        session_id: The session whose training set receives the pair (may be left empty
            when sent through :meth:`ar3l.Session.ingest_labels`).
        first: The first frame (array, PNG/JPEG bytes or ``Image``).
        second: The second frame.
        label: 1 = second frame closer to the goal, 0 = first one, -1 = equal or unsure.
        ground_truth_first: Optional ground-truth score of ``first``.
        ground_truth_second: Optional ground-truth score of ``second``.
        source_backend, model, prompt_style, raw_answer, latency_ms, input_tokens,
        output_tokens: Provenance, as in :class:`QueryLabel`.
    """

    session_id: str
    first: FrameLike
    second: FrameLike
    label: Optional[int]
    ground_truth_first: Optional[float] = None
    ground_truth_second: Optional[float] = None
    source_backend: str = ""
    model: str = ""
    prompt_style: str = ""
    raw_answer: str = ""
    latency_ms: int = 0
    input_tokens: int = 0
    output_tokens: int = 0

    def to_proto(self, where: str = "labels[0]") -> "common_pb2.LabelRecord":
        """The ``ar3l.v1.LabelRecord`` of this label (frames converted to ``Image``)."""
        record = _record(self)
        pair = record.inline_pair
        pair.session_id = self.session_id
        pair.first.CopyFrom(to_image(self.first, f"{where}.first"))
        pair.second.CopyFrom(to_image(self.second, f"{where}.second"))
        if self.ground_truth_first is not None:
            pair.ground_truth_first = float(self.ground_truth_first)
        if self.ground_truth_second is not None:
            pair.ground_truth_second = float(self.ground_truth_second)
        return record


def _record(label) -> "common_pb2.LabelRecord":
    record = common_pb2.LabelRecord(
        source_backend=label.source_backend,
        model=label.model,
        prompt_style=label.prompt_style,
        raw_answer=label.raw_answer,
        latency_ms=int(label.latency_ms),
        input_tokens=int(label.input_tokens),
        output_tokens=int(label.output_tokens),
    )
    if label.label is not None:  # None: sent without a label (the server rejects it)
        record.label = int(label.label)
    return record


@dataclass(frozen=True)
class LabelOutcome:
    """What happened to one ingested label.

    Attributes:
        outcome: ``"ACCEPTED"`` (stored durably), ``"DUPLICATE"`` (the query already had a
            label; nothing changed) or ``"REJECTED"`` (not stored, see ``reason``).
        reason: Why it was rejected, naming the field; empty otherwise.
        label_id: The stored label's id (new or already stored); 0 when rejected.
        index: Position of the label in its request.
    """

    outcome: str
    reason: str
    label_id: int
    index: int = -1

    @property
    def accepted(self) -> bool:
        """True when the label was stored by this call."""
        return self.outcome == "ACCEPTED"

    @property
    def rejected(self) -> bool:
        """True when the label was not stored."""
        return self.outcome == "REJECTED"


@dataclass(frozen=True)
class QueryFailure:
    """A leased query given back unlabelled (``fail_queries``).

    Attributes:
        query_id: The query's id.
        reason: Why it could not be labelled (never an API key); at most 64 KiB.
    """

    query_id: int
    reason: str = ""


@dataclass(frozen=True)
class FailOutcome:
    """What happened to one given-back query.

    Attributes:
        query_id: The query.
        status: ``"PENDING"`` (will be leased again) or ``"FAILED"`` (attempt cap reached);
            ``None`` when ``error`` is set.
        error: ``NOT_FOUND`` (unknown id) or ``FAILED_PRECONDITION`` (already labelled or
            failed); ``None`` on success.
    """

    query_id: int
    status: Optional[str]
    error: Optional[ItemError] = None

    @property
    def ok(self) -> bool:
        """True when the query was given back."""
        return self.error is None


def query_status_name(value: int) -> str:
    """The name of an ``ar3l.v1.Query.Status`` value (e.g. ``"PENDING"``)."""
    return common_pb2.Query.Status.Name(value)


def outcome_name(value: int) -> str:
    """The name of an ``IngestLabelsResponse.Item.Outcome`` value (e.g. ``"ACCEPTED"``)."""
    return reward_service_pb2.IngestLabelsResponse.Item.Outcome.Name(value)


__all__: Sequence[str] = [
    "FIRST_BETTER",
    "SECOND_BETTER",
    "UNSURE",
    "FailOutcome",
    "LabelOutcome",
    "LeasedQuery",
    "PairLabel",
    "QueryFailure",
    "QueryLabel",
    "RewardBatch",
]
