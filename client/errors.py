"""The client's one exception hierarchy.

::

    GraspBanditClientError
    ├── APIError(status, code, message, details)    the server answered 4xx/5xx
    │   ├── BadRequest (400)
    │   │   └── ValidationFailed (422)
    │   ├── Unauthorized (401)
    │   ├── Forbidden (403)
    │   ├── NotFound (404)
    │   ├── Conflict (409)
    │   ├── PayloadTooLarge (413)
    │   ├── RateLimited (429)
    │   └── ServerError (5xx)
    │       └── ServiceUnavailable (503)
    ├── TransportError                              no answer: connect, read, write, timeout
    ├── ProtocolError                               an answer the client cannot read
    ├── JobTimeout                                  ``Job.wait(timeout)`` ran out
    └── ClientClosed                                a closed client was used again

Every :class:`APIError` carries the server's :class:`~graspbandit.api.models.ErrorBody`
fields (``code``, ``message``, ``details`` naming each offending field and the
reason) and, where the server sent one, ``retry_after`` in seconds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from graspbandit.api.models import ErrorDetail

if TYPE_CHECKING:
    from graspbandit.api.models import JobOut

__all__ = [
    "APIError",
    "BadRequest",
    "ClientClosed",
    "Conflict",
    "Forbidden",
    "GraspBanditClientError",
    "JobTimeout",
    "NotFound",
    "PayloadTooLarge",
    "ProtocolError",
    "RateLimited",
    "ServerError",
    "ServiceUnavailable",
    "TransportError",
    "Unauthorized",
    "ValidationFailed",
    "error_for_status",
]


class GraspBanditClientError(Exception):
    """Base of every error the client raises."""


class APIError(GraspBanditClientError):
    """The server answered with an error status.

    Attributes
    ----------
    status : int
        HTTP status code.
    code : str
        Machine-readable error code from the body (``"http_<status>"`` if none).
    message : str
        Human-readable message.
    details : list of ErrorDetail
        One entry per offending field (``field``, ``reason``).
    retry_after : float or None
        Seconds the server asked the caller to wait (``Retry-After``).
    request_id : str or None
        The server's ``X-Request-ID``, if it sent one.
    """

    status: int = 0

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        details: list[ErrorDetail] | None = None,
        *,
        retry_after: float | None = None,
        request_id: str | None = None,
    ) -> None:
        self.status = status
        self.code = code
        self.message = message
        self.details = list(details or [])
        self.retry_after = retry_after
        self.request_id = request_id
        super().__init__(str(self))

    def __str__(self) -> str:
        text = f"{self.status} {self.code}: {self.message}"
        if self.details:
            text += " (" + "; ".join(f"{d.field}: {d.reason}" for d in self.details) + ")"
        return text

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(status={self.status}, code={self.code!r}, "
            f"message={self.message!r}, details={self.details!r})"
        )

    @property
    def fields(self) -> list[str]:
        """The names of the offending fields, in the server's order."""
        return [d.field for d in self.details]


class BadRequest(APIError):
    status = 400


class ValidationFailed(BadRequest):
    """422: the body parsed but a field is invalid (``details`` names it)."""

    status = 422


class Unauthorized(APIError):
    status = 401


class Forbidden(APIError):
    status = 403


class NotFound(APIError):
    status = 404


class Conflict(APIError):
    """409: e.g. an ``Idempotency-Key`` reused with a different body."""

    status = 409


class PayloadTooLarge(APIError):
    """413: over one of the server's size limits (grid cells, grasps, budget …)."""

    status = 413


class RateLimited(APIError):
    """429: too many concurrent jobs for this caller; not retried automatically."""

    status = 429


class ServerError(APIError):
    status = 500


class ServiceUnavailable(ServerError):
    """503: overloaded or not ready; retried (honouring ``Retry-After``) before raising."""

    status = 503


class TransportError(GraspBanditClientError):
    """No usable answer: the connection failed, timed out or broke (after retries).

    The underlying :mod:`httpx` exception is ``__cause__``.
    """


class ProtocolError(GraspBanditClientError):
    """The server answered, but not in a form the client understands."""


class ClientClosed(GraspBanditClientError, RuntimeError):
    """The client was closed (``close()``/``aclose()`` or the end of its ``with`` block)
    and cannot send or be reopened: make a new one."""


class JobTimeout(GraspBanditClientError):
    """``Job.wait(timeout)`` ran out before the job stopped.

    Attributes
    ----------
    job_id : str
    timeout : float
        Seconds waited.
    last : JobOut or None
        The last anytime result seen (the job keeps running on the server).
    """

    def __init__(self, job_id: str, timeout: float, last: JobOut | None = None) -> None:
        self.job_id = job_id
        self.timeout = timeout
        self.last = last
        status = f", last status {last.status!r} after {last.samples} samples" if last else ""
        super().__init__(f"job {job_id} did not stop within {timeout:g} s{status}")


_BY_STATUS: dict[int, type[APIError]] = {
    cls.status: cls
    for cls in (
        BadRequest,
        ValidationFailed,
        Unauthorized,
        Forbidden,
        NotFound,
        Conflict,
        PayloadTooLarge,
        RateLimited,
        ServerError,
        ServiceUnavailable,
    )
}


def error_for_status(status: int) -> type[APIError]:
    """The exception class for an HTTP error status."""
    if status in _BY_STATUS:
        return _BY_STATUS[status]
    return ServerError if status >= 500 else APIError
