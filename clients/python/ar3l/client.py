"""RewardClient and Session: the Python client of ``ar3l.v1.RewardService``.

See ``proto/ar3l/v1/reward_service.proto`` for what every call does and which errors it
returns; this module wraps each RPC, converts frames and results (numpy in, numpy out) and
turns every failure into :class:`~ar3l.AR3LError`.
"""

from __future__ import annotations

import dataclasses
import os
import secrets
import threading
from typing import (
    Any,
    Callable,
    Dict,
    Iterable,
    Iterator,
    List,
    Mapping,
    Optional,
    Sequence,
    Tuple,
    Union,
)

import grpc
import numpy as np

from ._proto import (
    common_pb2,
    health_pb2,
    health_pb2_grpc,
    reward_service_pb2,
    reward_service_pb2_grpc,
)
from .errors import AR3LError, ItemError, invalid_argument, out_of_order, status_code
from . import _normalize
from .frames import FramesLike, build_request, checked_frames, fill_raw_rgb8, to_image
from .stream import RewardStream
from .types import (
    FailOutcome,
    LabelOutcome,
    LeasedQuery,
    PairLabel,
    QueryFailure,
    QueryLabel,
    RelabelBatch,
    RewardBatch,
    _fill_items,
    _nan_arrays,
    outcome_name,
    query_status_name,
)

pb = reward_service_pb2

#: A label :meth:`RewardClient.ingest_labels` accepts.
LabelLike = Union[QueryLabel, PairLabel, "common_pb2.LabelRecord"]
#: A failure :meth:`RewardClient.fail_queries` accepts: a QueryFailure or (query_id, reason).
FailureLike = Union[QueryFailure, Tuple[int, str]]

_SESSION_METADATA_KEY = "ar3l-session-id"
_ENCODINGS = {
    "png": common_pb2.Image.PNG,
    "jpeg": common_pb2.Image.JPEG,
    "jpg": common_pb2.Image.JPEG,
    "raw_rgb8": common_pb2.Image.RAW_RGB8,
    "unspecified": common_pb2.Image.ENCODING_UNSPECIFIED,
}
_ABSOLUTE_TERMS = ("level", "potential", "unspecified")  # SessionConfig.AbsoluteTerm names
_QUERY_STRATEGIES = ("uniform", "disagreement", "entropy", "unspecified")  # QueryStrategy names


def _named_enums() -> Dict[str, Tuple[Tuple[str, ...], Any]]:
    """SessionConfig enum fields that also take a short lower-case name: the names a user may
    write (the first ones listed in messages) and the enum they map into."""
    return {
        "absolute_term": (_ABSOLUTE_TERMS, pb.SessionConfig.AbsoluteTerm),
        "query_strategy": (_QUERY_STRATEGIES, common_pb2.QueryStrategy),
    }


_NAMED_ENUMS = ("absolute_term", "query_strategy")


def _enum_number(field: str, value: str) -> int:
    """"potential", "ABSOLUTE_TERM_POTENTIAL" or "absolute_term_potential" -> its number."""
    names, enum = _named_enums()[field]
    key = value.lower()
    if key.startswith(field + "_"):
        key = key[len(field) + 1 :]
    if key not in names:
        shown = ", ".join(n for n in names if n != "unspecified")
        raise invalid_argument(f"config.{field}: {value!r} is not one of {shown}")
    return enum.Value(f"{field.upper()}_{key.upper()}")


def _read_pem(value: Union[bytes, str, "os.PathLike[str]", None], what: str) -> Optional[bytes]:
    """PEM bytes as given, or read from a path (a str that is not PEM text is a path)."""
    if value is None:
        return None
    if isinstance(value, bytes):
        return value
    text = os.fspath(value)
    if text.lstrip().startswith("-----BEGIN"):
        return text.encode()
    try:
        with open(text, "rb") as handle:
            return handle.read()
    except OSError as error:
        raise invalid_argument(f"{what}: cannot read {text!r}: {error}") from None


def session_config(goal: Optional[str] = None, base: Any = None, **fields: Any) -> Any:
    """Builds an ``ar3l.v1.SessionConfig`` from keyword arguments named like its fields.

    Args:
        goal: The natural-language goal (required by the server).
        base: An optional ``SessionConfig`` to start from.
        **fields: Any other ``SessionConfig`` field, e.g. ``alpha=0.5, k=16, frozen=True,
            input_width=64, query_image_encoding="jpeg", absolute_term="potential",
            potential_gamma=0.99, query_strategy="disagreement"``. ``None`` leaves a field
            unset (server default); for the
            ``optional`` fields (alpha, tau, seed, potential_gamma, ...) an explicit 0 is sent
            as 0. ``query_image_encoding`` also takes "png" or "jpeg"; ``absolute_term`` also
            takes "level" (the default: dual uses absolute(x_t)) or "potential" (dual uses the
            potential-shaped (potential_gamma * absolute(x_t) - absolute(x_prev)) / 2; set
            ``potential_gamma`` to the learner's discount, unset = 0.99). ``query_strategy``
            also takes "uniform", "disagreement" or "entropy".

    Raises:
        AR3LError: INVALID_ARGUMENT for an unknown field or a value of the wrong type. Ranges
            are checked by the server (also INVALID_ARGUMENT, naming ``config.<field>``).
    """
    config = pb.SessionConfig()
    if base is not None:
        config.CopyFrom(base)
    if goal is not None:
        fields = {"goal": goal, **fields}
    known = pb.SessionConfig.DESCRIPTOR.fields_by_name
    for name, value in fields.items():
        if name not in known:
            raise invalid_argument(
                f"config.{name}: SessionConfig has no such field (fields: "
                f"{', '.join(sorted(known))})"
            )
        if value is None:
            config.ClearField(name)
            continue
        if isinstance(value, np.generic):
            value = value.item()
        if name == "query_image_encoding" and isinstance(value, str):
            key = value.lower()
            if key not in _ENCODINGS:
                raise invalid_argument(
                    f"config.query_image_encoding: {value!r} is not one of png, jpeg"
                )
            value = _ENCODINGS[key]
        if name in _NAMED_ENUMS and isinstance(value, str):
            value = _enum_number(name, value)
        try:
            setattr(config, name, value)
        except (TypeError, ValueError) as error:
            raise invalid_argument(f"config.{name}: {error}") from None
    return config


# The server takes at most this many labels per IngestLabels call (its --max-labels default).
_MAX_LABELS_PER_CALL = 1000


def _label_chunks(
    records: List[common_pb2.LabelRecord], max_bytes: int
) -> Iterator[Tuple[int, List[common_pb2.LabelRecord]]]:
    """(first index, records) runs of at most _MAX_LABELS_PER_CALL records and about
    ``max_bytes`` serialized; a single larger record goes alone (the server then says why).
    Always yields at least one (possibly empty) run."""
    sizes = [record.ByteSize() + 8 for record in records]  # + field tag and length
    for start, end in _message_bounds(sizes, _MAX_LABELS_PER_CALL, max_bytes):
        yield start, records[start:end]


# The server takes at most this many observations per reward request or relabel message.
_MAX_OBSERVATIONS_PER_MESSAGE = 4096
# Bytes of an Observation besides its frame data and ids (tags, lengths, step, width, height).
_OBSERVATION_OVERHEAD = 40


def _message_bounds(sizes: Sequence[int], max_count: int, max_bytes: int) -> List[Tuple[int, int]]:
    """[start, end) runs of at most `max_count` items and about `max_bytes` (a larger single
    item goes alone; the server then answers RESOURCE_EXHAUSTED). At least one (maybe
    empty) run."""
    bounds: List[Tuple[int, int]] = []
    start, size = 0, 0
    for i, item_bytes in enumerate(sizes):
        if i > start and (i - start == max_count or size + item_bytes > max_bytes):
            bounds.append((start, i))
            start, size = i, 0
        size += item_bytes
    bounds.append((start, len(sizes)))
    return bounds


class RewardClient:
    """A connection to one AR3L reward server (``ar3l-reward-server``).

    Example::

        client = ar3l.RewardClient("127.0.0.1:50051", token=os.environ.get("AR3L_TOKEN"))
        session = client.create_session("Keep moving clockwise around the ring.", k=16)
        batch = session.compute_rewards(frames, steps=steps, env_ids=range(len(frames)))
        batch.dual  # float32 numpy array, one reward per frame

    The channel connects lazily (on the first call) and reconnects by itself. A client may be
    used from several threads at once. Every failed call raises :class:`~ar3l.AR3LError` with
    the gRPC status code and message.
    """

    def __init__(
        self,
        address: str,
        *,
        token: Optional[str] = None,
        tls: bool = False,
        root_certificates: Union[bytes, str, "os.PathLike[str]", None] = None,
        private_key: Union[bytes, str, "os.PathLike[str]", None] = None,
        certificate_chain: Union[bytes, str, "os.PathLike[str]", None] = None,
        server_name_override: Optional[str] = None,
        timeout: Optional[float] = 30.0,
        long_timeout: Optional[float] = 600.0,
        max_message_bytes: int = 64 << 20,
        metadata: Sequence[Tuple[str, str]] = (),
        channel_options: Sequence[Tuple[str, Any]] = (),
    ) -> None:
        """Creates the channel.

        Args:
            address: ``host:port`` of the server (any gRPC target string).
            token: Bearer token, sent as ``authorization: Bearer <token>`` on every call;
                None or "" = no token.
            tls: Use TLS (implied by any of the certificate arguments). With no
                ``root_certificates`` the system's roots are used.
            root_certificates: PEM (bytes or text) or path of the CA(s) that signed the
                server's certificate.
            private_key: Mutual TLS: the client's private key (PEM or path) ...
            certificate_chain: ... and its certificate chain (both or neither).
            server_name_override: Check the server certificate against this name instead of
                the address's host (e.g. when connecting by IP).
            timeout: Deadline in seconds of every unary call but the long ones; None = none.
                ``lease_queries`` adds its ``max_wait_ms``.
            long_timeout: Deadline of ``train``, ``export_checkpoint``, ``import_checkpoint``.
            max_message_bytes: Largest message sent or received (the server's default limit
                is 64 MiB too).
            metadata: Extra metadata sent on every call.
            channel_options: Extra gRPC channel arguments.

        Raises:
            AR3LError: INVALID_ARGUMENT for bad options (empty address, token with a line
                break, a client key without its certificate, unreadable certificate file).
        """
        if not address:
            raise invalid_argument("address: must not be empty")
        if token and any(c in token for c in "\r\n\0"):
            raise invalid_argument("token: must not contain line breaks or NUL")
        if (private_key is None) != (certificate_chain is None):
            raise invalid_argument("private_key and certificate_chain: give both or neither")
        if max_message_bytes <= 0:
            raise invalid_argument("max_message_bytes: must be positive")
        self._address = address
        self._max_message_bytes = max_message_bytes
        self._timeout = timeout
        self._long_timeout = long_timeout
        base: List[Tuple[str, str]] = [(k.lower(), v) for k, v in metadata]
        if token:
            base.append(("authorization", f"Bearer {token}"))
        self._metadata: Tuple[Tuple[str, str], ...] = tuple(base)
        options: List[Tuple[str, Any]] = [
            ("grpc.max_send_message_length", max_message_bytes),
            ("grpc.max_receive_message_length", max_message_bytes),
        ]
        if server_name_override:
            options.append(("grpc.ssl_target_name_override", server_name_override))
        options.extend(channel_options)
        use_tls = tls or root_certificates is not None or private_key is not None
        if use_tls:
            credentials = grpc.ssl_channel_credentials(
                root_certificates=_read_pem(root_certificates, "root_certificates"),
                private_key=_read_pem(private_key, "private_key"),
                certificate_chain=_read_pem(certificate_chain, "certificate_chain"),
            )
            self._channel = grpc.secure_channel(address, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(address, options=options)
        self._stub = reward_service_pb2_grpc.RewardServiceStub(self._channel)
        self._health = health_pb2_grpc.HealthStub(self._channel)

    # ---- plumbing --------------------------------------------------------------------------
    @property
    def address(self) -> str:
        """The server address given at construction."""
        return self._address

    @property
    def channel(self) -> grpc.Channel:
        """The underlying gRPC channel."""
        return self._channel

    @property
    def stub(self) -> "reward_service_pb2_grpc.RewardServiceStub":
        """The generated stub, for anything not wrapped here (pass :meth:`metadata`)."""
        return self._stub

    def metadata(self, session_id: str = "") -> Tuple[Tuple[str, str], ...]:
        """The metadata of a call: token and extra metadata, plus ``ar3l-session-id`` when
        the call is about one session."""
        if session_id:
            return self._metadata + ((_SESSION_METADATA_KEY, session_id),)
        return self._metadata

    def _call(
        self,
        method: Callable[..., Any],
        request: Any,
        session_id: str = "",
        timeout: Optional[float] = None,
        long: bool = False,
    ) -> Any:
        if timeout is None:
            timeout = self._long_timeout if long else self._timeout
        try:
            return method(request, timeout=timeout, metadata=self.metadata(session_id))
        except grpc.RpcError as error:
            raise AR3LError.from_rpc_error(error) from None

    def close(self) -> None:
        """Closes the channel (calls in flight are cancelled)."""
        self._channel.close()

    def __enter__(self) -> "RewardClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Blocks until the channel is connected.

        Raises:
            AR3LError: UNAVAILABLE when it did not connect within ``timeout`` seconds.
        """
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise AR3LError(
                grpc.StatusCode.UNAVAILABLE,
                f"could not connect to {self._address} within {timeout} s",
            ) from None

    def health_check(self, service: str = "") -> str:
        """``grpc.health.v1.Health/Check`` (needs no token).

        Args:
            service: "" = the whole server, or e.g. ``"ar3l.v1.RewardService"``.

        Returns:
            ``"SERVING"``, ``"NOT_SERVING"``, ``"UNKNOWN"`` or ``"SERVICE_UNKNOWN"``.

        Raises:
            AR3LError: e.g. NOT_FOUND for a service the server does not know.
        """
        try:
            if not isinstance(service, str):
                raise TypeError(service)
            request = health_pb2.HealthCheckRequest(service=service)
        except (TypeError, ValueError):  # not a str, or not UTF-8: what gRPC says when the
            # request does not serialize
            raise AR3LError(grpc.StatusCode.INTERNAL, "Exception serializing request!") from None
        response = self._call(self._health.Check, request)
        status = int(response.status)
        try:
            return health_pb2.HealthCheckResponse.ServingStatus.Name(status)
        except ValueError:  # a status newer than this proto
            return f"STATUS_{status}"

    # ---- sessions --------------------------------------------------------------------------
    def create_session(
        self,
        goal: Optional[str] = None,
        *,
        session_id: str = "",
        config: Any = None,
        **fields: Any,
    ) -> "Session":
        """Creates a session with fresh (untrained, version 0) reward models.

        Args:
            goal: The natural-language goal, e.g. "Keep moving clockwise around the ring.".
            session_id: 1..128 characters of [A-Za-z0-9._-]; "" = a random ``s-`` and 16 hex
                digits, chosen here (as the server would) so that the call already carries the
                ``ar3l-session-id`` a session-routing proxy needs (docs/scaling.md).
            config: An optional ``ar3l.v1.SessionConfig`` to start from.
            **fields: ``SessionConfig`` fields (see :func:`session_config`), e.g.
                ``alpha=0.5, tau=0.52, k=16, ensemble_size=3, input_width=84, seed=1,
                frozen=False``.

        Raises:
            AR3LError: INVALID_ARGUMENT for a bad id or config value; ALREADY_EXISTS.
        """
        if not session_id:
            session_id = "s-" + secrets.token_hex(8)
        request = pb.CreateSessionRequest(
            session_id=session_id, config=session_config(goal, config, **fields)
        )
        info = self._call(self._stub.CreateSession, request, session_id)
        return Session(self, info.id, info)

    def get_session(self, session_id: str) -> "Session":
        """Returns a session with its effective config, model version and counters.

        Raises:
            AR3LError: NOT_FOUND for an unknown id; INVALID_ARGUMENT for an empty one.
        """
        info = self._call(
            self._stub.GetSession, pb.GetSessionRequest(session_id=session_id), session_id
        )
        return Session(self, info.id, info)

    def session(self, session_id: str) -> "Session":
        """A handle on a session without calling the server (``info`` loads on first use)."""
        return Session(self, session_id, None)

    def list_sessions_page(
        self, page_size: int = 0, page_token: str = ""
    ) -> Tuple[List["Session"], str]:
        """One page of sessions in id order, and the token of the next page ("" = last).

        Args:
            page_size: 1..1000; 0 = the server's default (100).
            page_token: The previous page's token; "" for the first page.
        """
        response = self._call(
            self._stub.ListSessions,
            pb.ListSessionsRequest(page_size=page_size, page_token=page_token),
        )
        return [Session(self, s.id, s) for s in response.sessions], response.next_page_token

    def list_sessions(self, page_size: int = 0) -> List["Session"]:
        """Every session of the server, in id order (all pages)."""
        sessions: List[Session] = []
        token = ""
        while True:
            page, token = self.list_sessions_page(page_size, token)
            sessions.extend(page)
            if not token:
                return sessions

    def delete_session(self, session_id: str) -> None:
        """Deletes a session and everything it owns.

        Raises:
            AR3LError: NOT_FOUND for an unknown id.
        """
        self._call(
            self._stub.DeleteSession, pb.DeleteSessionRequest(session_id=session_id), session_id
        )

    # ---- rewards ---------------------------------------------------------------------------
    def compute_rewards(
        self,
        session_id: str,
        frames: FramesLike,
        *,
        steps: Any,
        env_ids: Any = None,
        episode_ids: Any = None,
        ground_truth: Any = None,
        env_rewards: Any = None,
        request_id: int = 0,
        raise_on_item_error: bool = False,
    ) -> RewardBatch:
        """Rewards a batch of frames (typically one step of N parallel envs).

        Args:
            session_id: The session whose models compute the rewards.
            frames: A uint8 ``(N, H, W, 3)`` RGB array, one ``(H, W, 3)`` frame, or a sequence
                of frames (arrays, PNG/JPEG bytes, ``ar3l.v1.Image``). Arrays are sent as raw
                RGB8 (the fast path); any size, the server resizes.
            steps: 0-based index of each frame within its episode; an int for all frames or
                one per frame. Step 0 (or a new episode id) starts a new episode.
            env_ids: Env id per frame (str, ints become strings) or one for all; None =
                ``"0"``, ``"1"``, ... in batch order. Each env has its own comparison history.
            episode_ids: Episode id per frame, or one for all; None = "".
            ground_truth: Optional ground-truth progress per frame (None entries = not sent);
                used only by the scripted teacher and accuracy reports.
            env_rewards: Optional environment reward per frame, for statistics.
            request_id: Echoed in the result.
            raise_on_item_error: Raise an AR3LError (with every failure in ``item_errors``)
                when any frame failed, instead of reporting it in ``RewardBatch.errors``.

        Returns:
            A :class:`~ar3l.RewardBatch`: absolute, relative, dual and model_version arrays,
            and per-item errors.

        Raises:
            AR3LError: NOT_FOUND (unknown session), INVALID_ARGUMENT (empty session id, or a
                frame/value the client cannot send), RESOURCE_EXHAUSTED (over 4096 frames or
                the message size), or a per-item error with ``raise_on_item_error``.
        """
        request = build_request(
            session_id,
            frames,
            steps=steps,
            env_ids=env_ids,
            episode_ids=episode_ids,
            ground_truth=ground_truth,
            env_rewards=env_rewards,
            request_id=request_id,
        )
        response = self._call(self._stub.ComputeRewards, request, session_id)
        batch = RewardBatch.from_response(response)
        if raise_on_item_error:
            batch.raise_for_errors()
        return batch

    def stream(self, session_id: str = "", timeout: Optional[float] = None) -> RewardStream:
        """Opens a ``StreamRewards`` call (see :class:`~ar3l.RewardStream`).

        Args:
            session_id: The session of the stream's requests (and routing metadata); "" =
                name it per request.
            timeout: Deadline of the whole stream in seconds; None = none.
        """
        return RewardStream(
            self._stub, session_id, metadata=self.metadata(session_id), timeout=timeout
        )

    def relabel(
        self,
        session_id: str,
        frames: FramesLike,
        env_ids: Any,
        episode_ids: Any,
        steps: Any,
        min_version: Optional[int] = None,
        *,
        chunk_frames: int = 1024,
        chunk_bytes: Optional[int] = None,
        timeout: Optional[float] = None,
        raise_on_item_error: bool = False,
    ) -> RelabelBatch:
        """Rewards frames again with the session's newest model (``RelabelRewards``), e.g. the
        frames of an off-policy learner's replay buffer after the models improved.

        The frames go in ONE call (one model snapshot for all of them), as request messages of
        at most ``chunk_frames`` frames and about ``chunk_bytes`` each, streamed from a
        generator while the answers come back. The server rewards them exactly as if they had
        just been sent through ``ComputeRewards``, in the order given, to a session with no
        env history: give each episode's frames in step order (a step back is an item
        error); an episode whose first held step is s > 0 starts there (its first frame gets
        relative 0, and steps s + 1 .. s + k - 1 compare with it). Envs continue across the
        messages. The session's own state (env histories, replay buffer, query sampler,
        training schedule, frame counters) is not touched; only ``Counters.relabel_*`` grow.

        Args:
            session_id: The session whose newest model scores the frames.
            frames: A uint8 ``(N, H, W, 3)`` RGB array, or a sequence of frames (arrays,
                PNG/JPEG bytes, ``ar3l.v1.Image``), as for :meth:`compute_rewards`. Raw
                frames at the session's model size (``input_width`` x ``input_height``) are
                the cheap path (no decode, no resize on the server).
            env_ids: Env id per frame (str; ints become strings), or one for all.
            episode_ids: Episode id per frame, or one for all.
            steps: 0-based step of each frame within its episode (int array or sequence).
            min_version: Fail with FAILED_PRECONDITION unless the newest model version is at
                least this (``min_model_version``); None = any version.
            chunk_frames: Most frames per request message, 1..4096.
            chunk_bytes: About the most bytes per request message; None = a quarter of the
                client's ``max_message_bytes`` (16 MiB by default, ~790 raw 84 x 84 frames).
            timeout: Deadline of the whole call in seconds; None = the client's
                ``long_timeout``.
            raise_on_item_error: Raise an AR3LError (every failure in ``item_errors``) when
                any frame failed, instead of reporting it in ``RelabelBatch.errors``.

        Returns:
            A :class:`~ar3l.RelabelBatch`: the float32 arrays of :class:`~ar3l.RewardBatch`
            (absolute, relative, dual, absolute_std, relative_p_forward/backward,
            relative_std_forward/backward, absolute_term) in the order of ``frames``, the
            call's ``model_version`` (int) and per-item ``errors`` (their messages name the
            index in the whole call).

        Raises:
            AR3LError: the call's status: NOT_FOUND (unknown session), INVALID_ARGUMENT
                (empty session id; or, before anything is sent, a frame or value the client
                cannot send), FAILED_PRECONDITION (newest version below ``min_version``),
                RESOURCE_EXHAUSTED (a message over the server's size limit, more frames than
                its per-call limit), UNAVAILABLE, DEADLINE_EXCEEDED; INTERNAL when the
                answers do not match the requests; a per-item error with
                ``raise_on_item_error``.
        """
        if not 1 <= int(chunk_frames) <= _MAX_OBSERVATIONS_PER_MESSAGE:
            raise invalid_argument(
                f"chunk_frames: {chunk_frames} is outside 1..{_MAX_OBSERVATIONS_PER_MESSAGE}"
            )
        if chunk_bytes is None:
            chunk_bytes = self._max_message_bytes // 4
        if int(chunk_bytes) <= 0:
            raise invalid_argument("chunk_bytes: must be positive")
        if min_version is not None:
            min_version = _normalize.as_step(min_version, "min_version")

        # Everything is checked before anything is sent; pixels are copied message by message.
        items, frame_sizes = checked_frames(frames)
        n = len(items)
        envs, episodes = _normalize.ids(env_ids, episode_ids, n)
        step_list = _normalize.steps_list(steps, n)
        sizes = [
            frame_sizes[i] + len(envs[i]) + len(episodes[i]) + _OBSERVATION_OVERHEAD
            for i in range(n)
        ]
        bounds = _message_bounds(sizes, int(chunk_frames), int(chunk_bytes))

        generator_error: List[BaseException] = []
        stop = threading.Event()

        def requests() -> Iterator["reward_service_pb2.RelabelRewardsRequest"]:
            try:
                for request_id, (start, end) in enumerate(bounds):
                    if stop.is_set():
                        return
                    request = pb.RelabelRewardsRequest(request_id=request_id)
                    if request_id == 0:
                        request.session_id = session_id
                        if min_version is not None:
                            request.min_model_version = min_version
                    observations = request.observations
                    for i in range(start, end):
                        obs = observations.add(
                            env_id=envs[i], episode_id=episodes[i], step=step_list[i]
                        )
                        frame = items[i]
                        if isinstance(frame, np.ndarray):
                            fill_raw_rgb8(obs.frame, frame)
                        else:
                            obs.frame.CopyFrom(to_image(frame, f"frames[{i}]"))
                    yield request
            except Exception as error:  # reported after the call (GeneratorExit passes)
                generator_error.append(error)

        timeout = self._long_timeout if timeout is None else timeout
        arrays = _nan_arrays(n)
        errors: List[Optional[ItemError]] = [None] * n
        model_version: Optional[int] = None
        received = 0
        call = self._stub.RelabelRewards(
            requests(), timeout=timeout, metadata=self.metadata(session_id)
        )
        try:
            for response in call:
                if generator_error:
                    break
                if received >= len(bounds):
                    raise AR3LError(
                        grpc.StatusCode.INTERNAL,
                        f"RelabelRewards answered more than the {len(bounds)} message(s) sent",
                    )
                start, end = bounds[received]
                if int(response.request_id) != received:
                    raise out_of_order("RelabelRewards", response.request_id, received)
                if len(response.items) != end - start:
                    raise AR3LError(
                        grpc.StatusCode.INTERNAL,
                        f"RelabelRewards answered {len(response.items)} items to message "
                        f"{received} of {end - start} observations",
                        request_id=received,
                    )
                version = int(response.model_version)
                if model_version is None:
                    model_version = version
                elif version != model_version:
                    raise AR3LError(
                        grpc.StatusCode.INTERNAL,
                        f"RelabelRewards answered message {received} with model version "
                        f"{version}, message 0 with {model_version}: one call must use one "
                        "model snapshot",
                        request_id=received,
                    )
                _fill_items(response.items, arrays, None, errors, start)
                for j, item in enumerate(response.items):
                    if (
                        item.WhichOneof("result") == "reward"
                        and item.reward.model_version != version
                    ):
                        raise AR3LError(
                            grpc.StatusCode.INTERNAL,
                            f"observations[{start + j}]: rewarded by model version "
                            f"{item.reward.model_version}, the call by {version}",
                            request_id=received,
                        )
                received += 1
        except grpc.RpcError as error:
            stop.set()
            raise AR3LError.from_rpc_error(error) from None
        except BaseException:
            stop.set()
            call.cancel()
            raise
        if generator_error:
            call.cancel()
            error = generator_error[0]
            if isinstance(error, AR3LError):
                raise error
            raise AR3LError(
                grpc.StatusCode.INTERNAL, f"building the relabel requests failed: {error!r}"
            ) from error
        if received != len(bounds):
            raise AR3LError(
                grpc.StatusCode.INTERNAL,
                f"RelabelRewards ended OK with {len(bounds) - received} of {len(bounds)} "
                "message(s) unanswered",
            )
        batch = RelabelBatch(
            model_version=int(model_version or 0), errors=errors, messages=len(bounds), **arrays
        )
        if raise_on_item_error:
            batch.raise_for_errors()
        return batch

    # ---- labelling -------------------------------------------------------------------------
    def lease_queries(
        self,
        session_id: str = "",
        max_queries: int = 1,
        *,
        lease_ms: int = 0,
        labeler_id: str = "",
        max_wait_ms: int = 0,
    ) -> List[LeasedQuery]:
        """Leases up to ``max_queries`` pending preference queries, oldest first.

        Args:
            session_id: Only queries of this session; "" = of any session.
            max_queries: 1..1000.
            lease_ms: Lease duration; 0 = 5 minutes. Longer than the worst-case labelling time.
            labeler_id: Who takes the lease, for diagnostics.
            max_wait_ms: When nothing is pending, wait up to this long (0..30000) for a query.

        Returns:
            The leased queries; empty when nothing is pending (not an error).

        Raises:
            AR3LError: NOT_FOUND for an unknown session; INVALID_ARGUMENT for out-of-range
                values.
        """
        timeout = None if self._timeout is None else self._timeout + max_wait_ms / 1000.0
        request = pb.LeaseQueriesRequest(
            session_id=session_id,
            max_queries=max_queries,
            lease_ms=lease_ms,
            labeler_id=labeler_id,
            max_wait_ms=max_wait_ms,
        )
        response = self._call(self._stub.LeaseQueries, request, session_id, timeout=timeout)
        return [LeasedQuery.from_proto(q) for q in response.queries]

    def ingest_labels(
        self, labels: Iterable[LabelLike], *, raise_on_rejected: bool = False
    ) -> List[LabelOutcome]:
        """Stores labels for leased queries and/or inline pairs, durably.

        Args:
            labels: :class:`~ar3l.QueryLabel`, :class:`~ar3l.PairLabel` or
                ``ar3l.v1.LabelRecord`` values, in any mix and number. They go in calls of
                at most 1000 labels and half of ``max_message_bytes`` each (inline pairs
                carry two images); each call is stored atomically, in order, so after an
                error the message says which labels earlier calls already stored.
            raise_on_rejected: Raise an AR3LError (INVALID_ARGUMENT, reasons in the message)
                when any label was REJECTED. Accepted labels of the call stay stored.

        Returns:
            One :class:`~ar3l.LabelOutcome` per label, in order.
        """
        records = []
        sessions = set()
        for i, label in enumerate(labels):
            if isinstance(label, QueryLabel):
                records.append(label.to_proto())
            elif isinstance(label, PairLabel):
                records.append(label.to_proto(f"labels[{i}]"))
                sessions.add(label.session_id)
            elif isinstance(label, common_pb2.LabelRecord):
                records.append(label)
            else:
                raise invalid_argument(
                    f"labels[{i}]: expected QueryLabel, PairLabel or LabelRecord, got "
                    f"{type(label).__name__}"
                )
        routing = next(iter(sessions)) if len(sessions) == 1 else ""
        outcomes: List[LabelOutcome] = []
        for start, chunk in _label_chunks(records, self._max_message_bytes // 2):
            try:
                response = self._call(
                    self._stub.IngestLabels, pb.IngestLabelsRequest(labels=chunk), routing
                )
            except AR3LError as error:
                if start == 0:
                    raise
                raise AR3LError(
                    error.code,
                    f"{error.message} (labels[0..{start - 1}] were stored by earlier calls)",
                ) from error
            for j, item in enumerate(response.items):
                reason = item.reason
                if reason.startswith(f"labels[{j}]"):  # the server names the chunk's index
                    reason = f"labels[{start + j}]" + reason[len(f"labels[{j}]") :]
                outcomes.append(
                    LabelOutcome(outcome_name(item.outcome), reason, int(item.label_id), start + j)
                )
        if raise_on_rejected:
            rejected = [o for o in outcomes if o.rejected]
            if rejected:
                raise AR3LError(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    f"{len(rejected)} of {len(outcomes)} labels rejected: "
                    + "; ".join(o.reason for o in rejected[:3]),
                    item_errors=[
                        ItemError(grpc.StatusCode.INVALID_ARGUMENT, o.reason, o.index)
                        for o in rejected
                    ],
                )
        return outcomes

    def fail_queries(
        self,
        failures: Union[Iterable[FailureLike], Mapping[int, str]],
        *,
        labeler_id: str = "",
        release: bool = False,
    ) -> List[FailOutcome]:
        """Gives leased queries back unlabelled; each counts as a failed attempt unless
        ``release`` is true.

        Args:
            failures: :class:`~ar3l.QueryFailure` values, ``(query_id, reason)`` pairs, or a
                ``{query_id: reason}`` mapping (0..1000).
            labeler_id: Who gives them back.
            release: The queries were not tried (e.g. the labeler is stopping): back to
                pending without counting an attempt.

        Returns:
            One :class:`~ar3l.FailOutcome` per query, in order: status "PENDING" or "FAILED",
            or an item error (NOT_FOUND, FAILED_PRECONDITION).
        """
        items: List[QueryFailure] = []
        source = failures.items() if isinstance(failures, Mapping) else failures
        for i, failure in enumerate(source):
            if isinstance(failure, QueryFailure):
                items.append(failure)
            elif isinstance(failure, tuple) and len(failure) == 2:
                items.append(QueryFailure(int(failure[0]), str(failure[1])))
            else:
                raise invalid_argument(
                    f"failures[{i}]: expected QueryFailure or (query_id, reason), got "
                    f"{failure!r}"
                )
        request = pb.FailQueriesRequest(
            failures=[pb.QueryFailure(query_id=f.query_id, reason=f.reason) for f in items],
            labeler_id=labeler_id,
            release=release,
        )
        response = self._call(self._stub.FailQueries, request)
        outcomes = []
        for i, (failure, item) in enumerate(zip(items, response.items)):
            if item.WhichOneof("result") == "error":
                error = ItemError(status_code(item.error.code), item.error.message, i)
                outcomes.append(FailOutcome(failure.query_id, None, error))
            else:
                outcomes.append(FailOutcome(failure.query_id, query_status_name(item.status)))
        return outcomes

    # ---- models and statistics -------------------------------------------------------------
    def model_info(self, session_id: str) -> "reward_service_pb2.ModelInfo":
        """The session's current model snapshot: version, training metrics, labels
        (``ar3l.v1.ModelInfo``)."""
        return self._call(
            self._stub.GetModelInfo, pb.GetModelInfoRequest(session_id=session_id), session_id
        )

    def train(self, session_id: str, updates: int) -> "reward_service_pb2.ModelInfo":
        """Runs ``updates`` (1..100000) gradient updates now on all stored labels, publishes
        the result as a new model version and returns its info. Blocks until done.

        Raises:
            AR3LError: FAILED_PRECONDITION when the session has no labels or is frozen;
                INVALID_ARGUMENT for updates out of range; NOT_FOUND.
        """
        return self._call(
            self._stub.Train,
            pb.TrainRequest(session_id=session_id, updates=updates),
            session_id,
            long=True,
        )

    def export_checkpoint(
        self, session_id: str, version: Optional[int] = None
    ) -> "reward_service_pb2.Checkpoint":
        """The session's current model (or the stored checkpoint ``version``) as an
        ``ar3l.v1.Checkpoint``; its ``data`` bytes import on this or another server.

        Raises:
            AR3LError: NOT_FOUND for an unknown session or a version without checkpoint.
        """
        request = pb.ExportCheckpointRequest(session_id=session_id)
        if version is not None:
            request.version = int(version)
        return self._call(self._stub.ExportCheckpoint, request, session_id, long=True)

    def import_checkpoint(
        self, session_id: str, checkpoint: Union[bytes, "reward_service_pb2.Checkpoint"]
    ) -> "reward_service_pb2.ModelInfo":
        """Replaces the session's models with a checkpoint's (published as a new version).

        Args:
            session_id: The session whose models are replaced.
            checkpoint: The checkpoint bytes, or a ``Checkpoint`` (only its ``data`` is read).

        Raises:
            AR3LError: INVALID_ARGUMENT when the data is not an AR3L checkpoint or its
                architecture differs from the session's; NOT_FOUND.
        """
        data = checkpoint if isinstance(checkpoint, (bytes, bytearray)) else checkpoint.data
        request = pb.Checkpoint(session_id=session_id, data=bytes(data))
        return self._call(self._stub.ImportCheckpoint, request, session_id, long=True)

    def stats(self, session_id: str = "") -> "reward_service_pb2.Stats":
        """Counters and gauges of one session, or of the whole server for "" (``ar3l.v1.Stats``).
        """
        return self._call(
            self._stub.GetStats, pb.GetStatsRequest(session_id=session_id), session_id
        )


class Session:
    """One session of a reward server: a goal with its own models, replay buffer, queries and
    labels. Obtained from :meth:`RewardClient.create_session`, :meth:`~RewardClient.get_session`,
    :meth:`~RewardClient.list_sessions` or :meth:`~RewardClient.session`; every method calls
    the server through its client (with the ``ar3l-session-id`` routing metadata).
    """

    def __init__(self, client: RewardClient, session_id: str, info: Any = None) -> None:
        """Args:
            client: The client to call through.
            session_id: The session's id.
            info: The ``ar3l.v1.Session`` message last received, if any.
        """
        self._client = client
        self._id = session_id
        self._info = info

    def __repr__(self) -> str:
        return f"Session(id={self._id!r}, address={self._client.address!r})"

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Session)
            and other._id == self._id
            and other._client is self._client
        )

    def __hash__(self) -> int:
        return hash((self._id, id(self._client)))

    @property
    def id(self) -> str:
        """The session id."""
        return self._id

    @property
    def client(self) -> RewardClient:
        """The client this session calls through."""
        return self._client

    @property
    def info(self) -> "reward_service_pb2.Session":
        """The ``ar3l.v1.Session`` message as last received (fetched once if never loaded;
        call :meth:`refresh` for current counters)."""
        if self._info is None:
            self.refresh()
        return self._info

    @property
    def config(self) -> "reward_service_pb2.SessionConfig":
        """The effective ``SessionConfig`` (defaults filled in)."""
        return self.info.config

    def refresh(self) -> "Session":
        """Reloads :attr:`info` (model version, counters) from the server; returns self."""
        self._info = self._client.get_session(self._id).info
        return self

    def delete(self) -> None:
        """Deletes the session and everything it owns."""
        self._client.delete_session(self._id)

    def compute_rewards(
        self,
        frames: FramesLike,
        *,
        steps: Any,
        env_ids: Any = None,
        episode_ids: Any = None,
        ground_truth: Any = None,
        env_rewards: Any = None,
        request_id: int = 0,
        raise_on_item_error: bool = False,
    ) -> RewardBatch:
        """Rewards a batch of frames; see :meth:`RewardClient.compute_rewards`."""
        return self._client.compute_rewards(
            self._id,
            frames,
            steps=steps,
            env_ids=env_ids,
            episode_ids=episode_ids,
            ground_truth=ground_truth,
            env_rewards=env_rewards,
            request_id=request_id,
            raise_on_item_error=raise_on_item_error,
        )

    def stream(self, timeout: Optional[float] = None) -> RewardStream:
        """Opens a reward stream for this session; see :class:`~ar3l.RewardStream`."""
        return self._client.stream(self._id, timeout=timeout)

    def relabel(
        self,
        frames: FramesLike,
        env_ids: Any,
        episode_ids: Any,
        steps: Any,
        min_version: Optional[int] = None,
        *,
        chunk_frames: int = 1024,
        chunk_bytes: Optional[int] = None,
        timeout: Optional[float] = None,
        raise_on_item_error: bool = False,
    ) -> RelabelBatch:
        """Rewards held frames again with this session's newest model, in one call; see
        :meth:`RewardClient.relabel`."""
        return self._client.relabel(
            self._id,
            frames,
            env_ids,
            episode_ids,
            steps,
            min_version,
            chunk_frames=chunk_frames,
            chunk_bytes=chunk_bytes,
            timeout=timeout,
            raise_on_item_error=raise_on_item_error,
        )

    def lease_queries(
        self,
        max_queries: int = 1,
        *,
        lease_ms: int = 0,
        labeler_id: str = "",
        max_wait_ms: int = 0,
    ) -> List[LeasedQuery]:
        """Leases pending queries of this session; see :meth:`RewardClient.lease_queries`."""
        return self._client.lease_queries(
            self._id,
            max_queries,
            lease_ms=lease_ms,
            labeler_id=labeler_id,
            max_wait_ms=max_wait_ms,
        )

    def ingest_labels(
        self, labels: Iterable[LabelLike], *, raise_on_rejected: bool = False
    ) -> List[LabelOutcome]:
        """Stores labels; a :class:`~ar3l.PairLabel` with an empty ``session_id`` goes to this
        session. See :meth:`RewardClient.ingest_labels`."""
        prepared: List[LabelLike] = []
        for label in labels:
            if isinstance(label, PairLabel) and not label.session_id:
                label = dataclasses.replace(label, session_id=self._id)
            prepared.append(label)
        return self._client.ingest_labels(prepared, raise_on_rejected=raise_on_rejected)

    def fail_queries(
        self,
        failures: Union[Iterable[FailureLike], Mapping[int, str]],
        *,
        labeler_id: str = "",
        release: bool = False,
    ) -> List[FailOutcome]:
        """Gives leased queries back; see :meth:`RewardClient.fail_queries`."""
        return self._client.fail_queries(failures, labeler_id=labeler_id, release=release)

    def model_info(self) -> "reward_service_pb2.ModelInfo":
        """The current model snapshot's info; see :meth:`RewardClient.model_info`."""
        return self._client.model_info(self._id)

    def train(self, updates: int) -> "reward_service_pb2.ModelInfo":
        """Trains now on all stored labels; see :meth:`RewardClient.train`."""
        return self._client.train(self._id, updates)

    def export_checkpoint(self, version: Optional[int] = None) -> "reward_service_pb2.Checkpoint":
        """Exports the models; see :meth:`RewardClient.export_checkpoint`."""
        return self._client.export_checkpoint(self._id, version)

    def import_checkpoint(
        self, checkpoint: Union[bytes, "reward_service_pb2.Checkpoint"]
    ) -> "reward_service_pb2.ModelInfo":
        """Replaces the models; see :meth:`RewardClient.import_checkpoint`."""
        return self._client.import_checkpoint(self._id, checkpoint)

    def stats(self) -> "reward_service_pb2.Stats":
        """This session's counters and gauges; see :meth:`RewardClient.stats`."""
        return self._client.stats(self._id)
