"""Server-sent events: the ``text/event-stream`` decoder and the job snapshots they carry."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import pydantic

from graspbandit.api.models import JobOut
from graspbandit.client.decoding import error_body
from graspbandit.client.errors import ProtocolError, ServerError

__all__ = ["SSEDecoder", "ServerSentEvent", "snapshot_from_event"]


@dataclass(frozen=True)
class ServerSentEvent:
    """One dispatched server-sent event (WHATWG HTML §9.2)."""

    event: str = "message"
    data: str = ""
    id: str | None = None
    retry: int | None = None

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass
class SSEDecoder:
    """Incremental ``text/event-stream`` decoder: feed it lines (without their ends).

    ``decode(line)`` returns an event when ``line`` is the blank line that ends
    one, else None. Comment lines (``:``) are ignored; ``id`` persists across
    events as the last event id.
    """

    _event: str = ""
    _data: list[str] = field(default_factory=list)
    _retry: int | None = None
    last_event_id: str | None = None

    def decode(self, line: str) -> ServerSentEvent | None:
        if not line:
            if not self._data:
                self._event, self._retry = "", None
                return None
            event = ServerSentEvent(
                event=self._event or "message",
                data="\n".join(self._data),
                id=self.last_event_id,
                retry=self._retry,
            )
            self._event, self._data, self._retry = "", [], None
            return event
        if line.startswith(":"):
            return None
        name, _, value = line.partition(":")
        value = value.removeprefix(" ")
        if name == "data":
            self._data.append(value)
        elif name == "event":
            self._event = value
        elif name == "id":
            if "\0" not in value:
                self.last_event_id = value
        elif name == "retry" and value.isdigit():
            self._retry = int(value)
        return None


def snapshot_from_event(event: ServerSentEvent) -> JobOut | None:
    """The anytime result carried by an event, or None for events without one (pings).

    ``data`` is a :class:`JobOut` as JSON (or ``{"job": JobOut}``). An ``error``
    event carries an :class:`ErrorBody` and is raised as :class:`ServerError`.

    Raises
    ------
    ProtocolError
        ``data`` is not JSON, or looks like a job but does not validate.
    ServerError
        The server reported an error on the stream.
    """
    if not event.data.strip():
        return None
    try:
        payload = event.json()
    except ValueError as exc:
        raise ProtocolError(
            f"event {event.event!r} does not carry JSON: {event.data[:200]!r}"
        ) from exc
    if event.event == "error":
        body = error_body(payload)
        raise ServerError(500, body.code, body.message, body.details)
    if isinstance(payload, dict) and isinstance(payload.get("job"), dict):
        payload = payload["job"]
    if not (isinstance(payload, dict) and "status" in payload and "id" in payload):
        return None
    try:
        return JobOut.model_validate(payload)
    except pydantic.ValidationError as exc:
        raise ProtocolError(f"event {event.event!r} is not a valid job snapshot: {exc}") from exc
