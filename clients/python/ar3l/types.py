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


#: The float32 per-item arrays of :class:`RewardBatch` and :class:`RelabelBatch`, named like the
#: fields of ``ar3l.v1.Reward`` (NaN where the item failed).
REWARD_ARRAYS = (
    "absolute",
    "relative",
    "dual",
    "absolute_std",
    "relative_p_forward",
    "relative_p_backward",
    "relative_std_forward",
    "relative_std_backward",
    "absolute_term",
)

# The attribute docs shared by RewardBatch and RelabelBatch (the proto's words for each field).
_ARRAY_DOCS = """
        absolute: float32. Absolute reward of the frame: the mean of the absolute ensemble's
            tanh outputs, in [-1, 1].
        relative: float32. Relative reward of the frame versus the frame of step t - k (see
            ``Observation.step``): +1 when both orders of the Siamese comparison say the new
            frame is better with probability > tau, -1 when both say it is worse, else 0.
            Exactly -1, 0 or +1; 0 for the first frame of an episode.
        dual: float32. The dual reward alpha * absolute + (1 - alpha) * relative, in [-1, 1];
            alpha is the session's ``SessionConfig.alpha``. (Precisely alpha * absolute_term +
            (1 - alpha) * relative: the same under the default ``absolute_term`` LEVEL.)
        absolute_std: float32. Population standard deviation (divided by the member count) of
            the absolute members' tanh scores of this frame; ``absolute`` is their mean. In
            [0, 1].
        relative_p_forward: float32. P(this frame is better than its comparison frame) from the
            member-averaged logits, in the forward order of the Siamese comparison: class
            "second better" of f(x_ref, x_t). ``relative`` is +1 when both orders are > tau,
            -1 when both are < 1 - tau. 0.5 for the first frame of an episode (no comparison).
        relative_p_backward: float32. The same in the backward order: class "first better" of
            f(x_t, x_ref).
        relative_std_forward: float32. Population standard deviation over the relative members
            of each member's own softmax P(this frame is better), in the forward order. In
            [0, 0.5]; 0 for the first frame of an episode.
        relative_std_backward: float32. The same in the backward order.
        absolute_term: float32. The absolute term that entered ``dual`` (dual = alpha *
            absolute_term + (1 - alpha) * relative): ``absolute`` itself under
            ``SessionConfig.absolute_term`` LEVEL (the default), the potential-shaped
            (gamma * absolute(x_t) - absolute(x_prev)) / 2 under POTENTIAL, 0 for the first
            frame of an episode there. In [-1, 1]."""

_UNCERTAINTY_NOTE = """The uncertainty arrays (``absolute_std``, ``relative_p_*``,
    ``relative_std_*``) are the ensembles' uncertainty, from numbers the rewards are computed
    from anyway (no extra model pass). All are finite, and 0 when every member agrees (e.g.
    one member, or members with identical weights)."""


def _nan_arrays(n: int) -> dict:
    return {name: np.full(n, np.nan, dtype=np.float32) for name in REWARD_ARRAYS}


def _fill_items(
    items: Sequence["reward_service_pb2.ComputeRewardsResponse.Item"],
    arrays: dict,
    versions: Optional[np.ndarray],
    errors: List[Optional[ItemError]],
    offset: int = 0,
) -> None:
    """Writes the results of `items` (one response) into the arrays at `offset` onwards.
    Item error messages that name ``observations[j]`` of the response are renamed to the
    index in the whole batch, ``observations[offset + j]``."""
    absolute, relative, dual = arrays["absolute"], arrays["relative"], arrays["dual"]
    absolute_std = arrays["absolute_std"]
    p_forward, p_backward = arrays["relative_p_forward"], arrays["relative_p_backward"]
    std_forward, std_backward = arrays["relative_std_forward"], arrays["relative_std_backward"]
    absolute_term = arrays["absolute_term"]
    for j, item in enumerate(items):
        i = offset + j
        kind = item.WhichOneof("result")
        if kind == "reward":
            reward = item.reward
            absolute[i] = reward.absolute
            relative[i] = reward.relative
            dual[i] = reward.dual
            absolute_std[i] = reward.absolute_std
            p_forward[i] = reward.relative_p_forward
            p_backward[i] = reward.relative_p_backward
            std_forward[i] = reward.relative_std_forward
            std_backward[i] = reward.relative_std_backward
            absolute_term[i] = reward.absolute_term
            if versions is not None:
                versions[i] = reward.model_version
        elif kind == "error":
            message = item.error.message
            local = f"observations[{j}]"
            if offset and message.startswith(local):
                message = f"observations[{i}]" + message[len(local) :]
            errors[i] = ItemError(status_code(item.error.code), message, i)
        else:
            errors[i] = ItemError(
                grpc.StatusCode.INTERNAL, f"observations[{i}]: the server sent no result", i
            )


class _ItemResults:
    """What RewardBatch and RelabelBatch share: per-item errors and signal access."""

    errors: List[Optional[ItemError]]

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
            request_id=getattr(self, "request_id", None),
            item_errors=failed,
        )


@dataclass(frozen=True)
class RewardBatch(_ItemResults):
    """The rewards of one ``ComputeRewards`` request (unary, or one message of a stream).

    All arrays have one entry per observation of the request, in request order. An
    observation the server rejected has ``NaN`` in every float array, model version 0,
    ``ok[i] == False`` and its reason in ``errors[i]``.

    {note}

    Attributes:{arrays}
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
    absolute_std: Optional[np.ndarray] = None
    relative_p_forward: Optional[np.ndarray] = None
    relative_p_backward: Optional[np.ndarray] = None
    relative_std_forward: Optional[np.ndarray] = None
    relative_std_backward: Optional[np.ndarray] = None
    absolute_term: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        # Built by hand without the uncertainty arrays: NaN (unknown) for every item.
        for name in REWARD_ARRAYS:
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(len(self.errors), np.nan, np.float32))

    @classmethod
    def from_response(
        cls, response: "reward_service_pb2.ComputeRewardsResponse"
    ) -> "RewardBatch":
        """Converts a ``ComputeRewardsResponse`` whose whole-request ``error`` is not set."""
        n = len(response.items)
        arrays = _nan_arrays(n)
        version = np.zeros(n, dtype=np.uint64)
        errors: List[Optional[ItemError]] = [None] * n
        _fill_items(response.items, arrays, version, errors)
        return cls(
            model_version=version, errors=errors, request_id=int(response.request_id), **arrays
        )


@dataclass(frozen=True)
class RelabelBatch(_ItemResults):
    """The rewards of one ``RelabelRewards`` call (:meth:`ar3l.Session.relabel`): frames a
    trainer already holds, rewarded again by one model snapshot, as if sent through
    ``ComputeRewards`` in order to a session with no env history.

    All arrays have one entry per frame given, in the order given (however many request
    messages the call took). A frame the server rejected has ``NaN`` in every float array,
    ``ok[i] == False`` and its reason in ``errors[i]`` (named ``observations[i]`` with ``i``
    the index in the whole call).

    {note}

    Attributes:{arrays}
        model_version: The one model version that scored every frame of the call (an int).
        errors: ``None`` for a rewarded frame, else its :class:`~ar3l.ItemError`.
        messages: How many request messages the call sent.
    """

    absolute: np.ndarray
    relative: np.ndarray
    dual: np.ndarray
    absolute_std: np.ndarray
    relative_p_forward: np.ndarray
    relative_p_backward: np.ndarray
    relative_std_forward: np.ndarray
    relative_std_backward: np.ndarray
    absolute_term: np.ndarray
    model_version: int
    errors: List[Optional[ItemError]]
    messages: int = 0


for _cls in (RewardBatch, RelabelBatch):
    if _cls.__doc__:  # None under python -OO
        _cls.__doc__ = _cls.__doc__.replace("{arrays}", _ARRAY_DOCS).replace(
            "{note}", _UNCERTAINTY_NOTE
        )
del _cls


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
    "REWARD_ARRAYS",
    "RelabelBatch",
    "RewardBatch",
]
