"""RewardStream: one ``StreamRewards`` call, for trainers that reward every step of their envs."""

from __future__ import annotations

import collections
import queue
import threading
from typing import Any, Deque, Iterator, Optional, Sequence, Tuple

import grpc

from ._proto import reward_service_pb2
from .errors import AR3LError, out_of_order, status_code
from .frames import FramesLike, build_request
from .types import RewardBatch

_CLOSE = object()


class RewardStream:
    """A bidirectional reward stream (``RewardService.StreamRewards``).

    Each request gets exactly one response, in request order. Use it as::

        with session.stream() as stream:
            batch = stream.step(frames, steps=steps, env_ids=env_ids)   # send one, read its answer

    or pipeline: :meth:`send` several requests, then :meth:`receive` their answers (they come
    back in send order; the stream checks the echoed ``request_id`` of each).

    Errors (always :class:`~ar3l.AR3LError`):

    * a bad observation is a per-item error on the :class:`~ar3l.RewardBatch` (raised only
      with ``raise_on_item_error=True``); the stream goes on;
    * a bad request (unknown session, too many observations) makes :meth:`receive` raise with
      that request's code and ``request_id``; the stream goes on;
    * an error of the stream itself (UNAUTHENTICATED, UNAVAILABLE, DEADLINE_EXCEEDED, ...)
      makes :meth:`receive` raise with the stream's final status; the stream is over;
    * misuse (sending after :meth:`close`, :meth:`receive` with nothing outstanding,
      :meth:`step` with answers outstanding) raises FAILED_PRECONDITION and sends nothing.

    Threads: one thread may send while another receives; otherwise one thread at a time.
    """

    def __init__(
        self,
        stub: Any,
        session_id: str = "",
        *,
        metadata: Sequence[Tuple[str, str]] = (),
        timeout: Optional[float] = None,
    ) -> None:
        """Opens the stream. Prefer :meth:`ar3l.RewardClient.stream` or
        :meth:`ar3l.Session.stream`.

        Args:
            stub: A ``RewardServiceStub``.
            session_id: The session of :meth:`send`/:meth:`step` (and the ``ar3l-session-id``
                routing metadata); "" = name it per request.
            metadata: Metadata of the call (token, routing).
            timeout: Deadline of the whole stream in seconds; None = none.
        """
        self._session_id = session_id
        self._requests: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        self._expected: Deque[int] = collections.deque()
        self._send_lock = threading.Lock()
        self._receive_lock = threading.Lock()
        self._next_id = 0
        self._half_closed = False
        self._finished = False
        self._reported = False  # the stream's final error was raised to the caller
        self._call = stub.StreamRewards(
            self._request_iterator(), timeout=timeout, metadata=tuple(metadata)
        )

    # ---- sending ---------------------------------------------------------------------------
    def send(
        self,
        frames: FramesLike,
        *,
        steps: Any,
        env_ids: Any = None,
        episode_ids: Any = None,
        ground_truth: Any = None,
        env_rewards: Any = None,
        session_id: Optional[str] = None,
    ) -> int:
        """Writes one request without waiting for its answer.

        Args:
            frames, steps, env_ids, episode_ids, ground_truth, env_rewards: As for
                :meth:`ar3l.RewardClient.compute_rewards`.
            session_id: The request's session; None = the stream's session.

        Returns:
            The request id the request carries: 0, 1, 2, ... in the order of these calls.
        """
        with self._send_lock:
            self._check_open()
            request = build_request(
                self._session_id if session_id is None else session_id,
                frames,
                steps=steps,
                env_ids=env_ids,
                episode_ids=episode_ids,
                ground_truth=ground_truth,
                env_rewards=env_rewards,
                request_id=self._next_id,
            )
            self._next_id += 1
            self._expected.append(request.request_id)
            self._requests.put(request)
            return int(request.request_id)

    def send_request(self, request: "reward_service_pb2.ComputeRewardsRequest") -> int:
        """Writes a ``ComputeRewardsRequest`` as it is (its own session and request id).

        Returns:
            The request's ``request_id``.
        """
        with self._send_lock:
            self._check_open()
            self._expected.append(int(request.request_id))
            self._requests.put(request)
            return int(request.request_id)

    # ---- receiving -------------------------------------------------------------------------
    def receive(self, *, raise_on_item_error: bool = False) -> RewardBatch:
        """Reads the answer to the oldest request not yet received (blocks until it arrives).

        Args:
            raise_on_item_error: Raise an AR3LError when any observation of the answer failed
                (instead of reporting it in ``RewardBatch.errors``).

        Raises:
            AR3LError: see the class docstring.
        """
        with self._receive_lock:
            if not self._expected:
                raise AR3LError(
                    grpc.StatusCode.FAILED_PRECONDITION, "receive(): no request is outstanding"
                )
            try:
                response = next(self._call)
            except StopIteration:
                self._end()
                error = self._final_status_error()
                self._reported = True
                raise error or AR3LError(
                    grpc.StatusCode.INTERNAL,
                    f"the server ended the stream with {len(self._expected)} request(s) "
                    "unanswered",
                ) from None
            except grpc.RpcError as rpc_error:
                self._end()
                self._reported = True
                raise AR3LError.from_rpc_error(rpc_error) from None
            expected = self._expected.popleft()
            if response.request_id != expected:
                raise out_of_order("stream", response.request_id, expected)
            if response.HasField("error"):
                raise AR3LError(
                    status_code(response.error.code),
                    response.error.message,
                    request_id=int(response.request_id),
                )
            batch = RewardBatch.from_response(response)
            if raise_on_item_error:
                batch.raise_for_errors()
            return batch

    def step(
        self,
        frames: FramesLike,
        *,
        steps: Any,
        env_ids: Any = None,
        episode_ids: Any = None,
        ground_truth: Any = None,
        env_rewards: Any = None,
        session_id: Optional[str] = None,
        raise_on_item_error: bool = False,
    ) -> RewardBatch:
        """:meth:`send` + :meth:`receive` of one request.

        Raises:
            AR3LError: FAILED_PRECONDITION (nothing sent) while answers to earlier sends are
                outstanding; otherwise as :meth:`receive`.
        """
        if self._expected:
            raise AR3LError(
                grpc.StatusCode.FAILED_PRECONDITION,
                f"step(): {len(self._expected)} answer(s) outstanding; receive() them first",
            )
        self.send(
            frames,
            steps=steps,
            env_ids=env_ids,
            episode_ids=episode_ids,
            ground_truth=ground_truth,
            env_rewards=env_rewards,
            session_id=session_id,
        )
        return self.receive(raise_on_item_error=raise_on_item_error)

    # ---- ending ----------------------------------------------------------------------------
    def close(self) -> None:
        """Half-closes the stream, reads (and drops) answers still outstanding and waits for
        the stream's end. Idempotent; sending fails afterwards.

        Raises:
            AR3LError: the stream's final status when it is not OK and was not raised before.
        """
        with self._send_lock:
            if not self._half_closed:
                self._half_closed = True
                self._requests.put(_CLOSE)
        with self._receive_lock:
            try:
                for _ in self._call:
                    pass
            except grpc.RpcError:
                pass
            self._expected.clear()
            self._end()
            if self._reported:
                return
            self._reported = True
            error = self._final_status_error()
            if error is not None:
                raise error

    def cancel(self) -> None:
        """Cancels the stream at once (answers outstanding are lost). Idempotent."""
        self._call.cancel()
        with self._send_lock:
            if not self._half_closed:
                self._half_closed = True
                self._requests.put(_CLOSE)
        self._reported = True
        self._end()

    @property
    def outstanding(self) -> int:
        """Requests sent whose answers have not been received."""
        return len(self._expected)

    @property
    def finished(self) -> bool:
        """True once the stream has ended (closed, cancelled, or ended by the server)."""
        return self._finished

    @property
    def session_id(self) -> str:
        """The stream's session ("" = named per request)."""
        return self._session_id

    def __enter__(self) -> "RewardStream":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:  # do not hide the original exception behind a close error
            self.cancel()

    def __del__(self) -> None:
        try:
            if not self._finished:
                self.cancel()
        except Exception:  # interpreter shutdown: nothing useful to do
            pass

    # ---- internals -------------------------------------------------------------------------
    def _request_iterator(self) -> Iterator["reward_service_pb2.ComputeRewardsRequest"]:
        while True:
            item = self._requests.get()
            if item is _CLOSE:
                return
            yield item

    def _check_open(self) -> None:
        if self._half_closed or self._finished:
            raise AR3LError(grpc.StatusCode.FAILED_PRECONDITION, "the stream is closed")

    def _end(self) -> None:
        """Marks the stream over and releases gRPC's request-consuming thread."""
        if not self._finished:
            self._finished = True
            if not self._half_closed:
                self._half_closed = True
                self._requests.put(_CLOSE)

    def _final_status_error(self) -> Optional[AR3LError]:
        code = self._call.code()
        if code is None or code == grpc.StatusCode.OK:
            return None
        return AR3LError(code, self._call.details() or code.name)
