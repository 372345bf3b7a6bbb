"""The service's domain errors: what went wrong, in the request's terms, without HTTP.

Raised below the routes (admission, the job manager, shapes, auth) so that
they can be reused by a CLI, a test or a second front end;
:mod:`graspbandit.service.errors` is the one place that maps each to an
HTTP status, an :class:`~graspbandit.api.ErrorBody` and headers.
Every fault has a stable ``code``, a ``message`` and ``details``, a list of
``(field, reason)`` with dotted request fields (``body.grasps[3].lines``).
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = [
    "InvalidRequest",
    "JobConflict",
    "LimitExceeded",
    "NotFound",
    "NotReady",
    "RetryLater",
    "Saturated",
    "ServiceFault",
    "TooManyJobs",
    "Unauthorized",
]


class ServiceFault(Exception):
    """Base of the service's domain errors.

    Parameters
    ----------
    code : str
        Machine-readable, e.g. ``"limit_exceeded"``.
    message : str
    details : sequence of (field, reason)
    """

    def __init__(self, code: str, message: str, details: Sequence[tuple[str, str]] = ()) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.details = list(details)


class InvalidRequest(ServiceFault):
    """The request is well-formed but its values cannot be served (``code`` names why)."""

    def __init__(
        self, message: str, details: Sequence[tuple[str, str]] = (), code: str = "invalid_request"
    ) -> None:
        super().__init__(code, message, details)


class LimitExceeded(ServiceFault):
    """``field`` is over a configured limit; ``size``: a size limit (the request is too
    large) rather than a limit on a value."""

    def __init__(self, field: str, reason: str, *, size: bool = False) -> None:
        super().__init__("limit_exceeded", f"{field}: {reason}", [(field, reason)])
        self.field = field
        self.reason = reason
        self.size = size


class NotFound(ServiceFault):
    """No ``what`` with id ``ident`` (or it belongs to another key); ``field`` names the
    request field that gave the id, if any."""

    def __init__(self, what: str, ident: str, field: str | None = None) -> None:
        details = [(field, f"no {what} {ident!r}")] if field else []
        super().__init__(f"{what}_not_found", f"no {what} {ident!r}", details)


class Unauthorized(ServiceFault):
    """No API key, or one this server does not know."""

    def __init__(self, message: str) -> None:
        super().__init__("unauthorized", message)


class RetryLater(ServiceFault):
    """A fault that goes away by itself: ``retry_after`` seconds is a fair wait."""

    def __init__(self, code: str, message: str, retry_after: int) -> None:
        super().__init__(code, message)
        self.retry_after = retry_after


class NotReady(RetryLater):
    """The sampler backend is still starting."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__("not_ready", message, retry_after)


class Saturated(RetryLater):
    """The server has no room for the job now (queue full, or it would wait too long)."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__("saturated", message, retry_after)


class TooManyJobs(RetryLater):
    """The caller's key has as many queued or running jobs as it may."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__("too_many_jobs", message, retry_after)


class JobConflict(ServiceFault):
    """An ``Idempotency-Key`` reused with a different request body (job ``job_id``)."""

    def __init__(self, job_id: str) -> None:
        super().__init__(
            "idempotency_key_reused",
            f"this Idempotency-Key was used for job {job_id} with a different request body",
            [("header.Idempotency-Key", "reused with another body")],
        )
        self.job_id = job_id
