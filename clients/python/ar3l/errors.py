"""The one exception type of the AR3L client, and per-item error values.

Every failure the client reports is an :class:`AR3LError` carrying a :class:`grpc.StatusCode`
and a message: the gRPC status of a failed call (``NOT_FOUND`` for an unknown session,
``UNAUTHENTICATED`` for a wrong token, ...), a whole-request error inside a reward stream, a
per-item error that the caller asked to raise, or input the client cannot put on the wire
(``INVALID_ARGUMENT``, checked before anything is sent).

Problems of single items of a batch (one bad frame among sixteen) are not exceptions by
default: they are :class:`ItemError` values on the result, as the service reports them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Sequence, Tuple

import grpc

_CODES_BY_NUMBER: Dict[int, grpc.StatusCode] = {code.value[0]: code for code in grpc.StatusCode}


def status_code(number: int) -> grpc.StatusCode:
    """Returns the :class:`grpc.StatusCode` of a ``google.rpc.Code`` number (``UNKNOWN`` for a
    number that is not a canonical code)."""
    return _CODES_BY_NUMBER.get(int(number), grpc.StatusCode.UNKNOWN)


@dataclass(frozen=True)
class ItemError:
    """Why one item of a batch or stream (an observation, a label, a query id) failed.

    Attributes:
        code: The canonical gRPC code, e.g. ``grpc.StatusCode.INVALID_ARGUMENT``.
        message: The server's explanation, naming the field and index, e.g.
            ``"observations[3].frame: raw frame has 10 bytes, expected 12 (2x2x3)"``.
        index: Position of the item in its request.
    """

    code: grpc.StatusCode
    message: str
    index: int = -1

    def __str__(self) -> str:
        return f"{self.code.name}: {self.message}"


class AR3LError(Exception):
    """The exception raised by every part of the AR3L client.

    Attributes:
        code: The gRPC status code (:class:`grpc.StatusCode`).
        message: The status message (the server's, or the client's for local checks).
        request_id: For an error of one request of a reward stream, that request's id.
        item_errors: When raised for per-item errors (``raise_on_item_error=True``), every
            failed item of the batch; empty otherwise.
    """

    def __init__(
        self,
        code: grpc.StatusCode,
        message: str,
        *,
        request_id: Optional[int] = None,
        item_errors: Sequence[ItemError] = (),
    ) -> None:
        super().__init__(f"{code.name}: {message}")
        self.code: grpc.StatusCode = code
        self.message: str = message
        self.request_id: Optional[int] = request_id
        self.item_errors: Tuple[ItemError, ...] = tuple(item_errors)

    @classmethod
    def from_rpc_error(cls, error: grpc.RpcError) -> "AR3LError":
        """Converts a failed gRPC call (a :class:`grpc.RpcError` that is also a
        :class:`grpc.Call`) to an AR3LError with the call's code and details."""
        code_fn = getattr(error, "code", None)
        details_fn = getattr(error, "details", None)
        code = code_fn() if callable(code_fn) else None
        details = details_fn() if callable(details_fn) else None
        if not isinstance(code, grpc.StatusCode):
            code = grpc.StatusCode.UNKNOWN
        return cls(code, details if details else str(error) or code.name)

    def __reduce__(self):  # keep the attributes through pickling (e.g. SubprocVecEnv)
        return (
            _rebuild_error,
            (self.code.name, self.message, self.request_id, self.item_errors),
        )


def _rebuild_error(
    code_name: str, message: str, request_id: Optional[int], item_errors: Tuple[ItemError, ...]
) -> AR3LError:
    return AR3LError(
        grpc.StatusCode[code_name], message, request_id=request_id, item_errors=item_errors
    )


def invalid_argument(message: str) -> AR3LError:
    """An INVALID_ARGUMENT AR3LError for input the client rejects before sending."""
    return AR3LError(grpc.StatusCode.INVALID_ARGUMENT, message)


def out_of_order(call: str, request_id: int, expected: int) -> AR3LError:
    """INTERNAL: the stream of `call` answered `request_id` where `expected` was next."""
    return AR3LError(
        grpc.StatusCode.INTERNAL,
        f"{call} answered request_id {request_id} where {expected} was next: responses out "
        "of request order",
        request_id=int(request_id),
    )
