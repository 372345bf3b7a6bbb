"""Error responses become the typed exceptions, with the server's code, message and fields."""

from __future__ import annotations

import httpx
import pytest
from client_fakes import Script

from graspbandit.client import (
    APIError,
    BadRequest,
    Client,
    Conflict,
    Forbidden,
    GraspBanditClientError,
    NotFound,
    PayloadTooLarge,
    ProtocolError,
    RateLimited,
    ServerError,
    ServiceUnavailable,
    Unauthorized,
    ValidationFailed,
)


@pytest.mark.parametrize(
    ("status", "cls"),
    [
        (400, BadRequest),
        (401, Unauthorized),
        (403, Forbidden),
        (404, NotFound),
        (409, Conflict),
        (413, PayloadTooLarge),
        (422, ValidationFailed),
        (429, RateLimited),
        (500, ServerError),
        (503, ServiceUnavailable),
        (418, APIError),
        (599, ServerError),
    ],
)
def test_status_maps_to_its_exception(status: int, cls: type[APIError]) -> None:
    body = {"code": "c", "message": "m", "details": [{"field": "body.budget", "reason": "r"}]}
    c = Client(
        "http://x.test",
        retries=0,
        transport=httpx.MockTransport(lambda r: httpx.Response(status, json=body)),
    )
    with pytest.raises(cls) as info:
        c.get_job("j")
    err = info.value
    assert type(err) is cls
    assert isinstance(err, GraspBanditClientError)
    assert (err.status, err.code, err.message) == (status, "c", "m")
    assert err.fields == ["body.budget"]
    assert "body.budget: r" in str(err)


def test_validation_failed_is_a_bad_request() -> None:
    assert issubclass(ValidationFailed, BadRequest)
    assert issubclass(ServiceUnavailable, ServerError)


def test_rate_limited_carries_retry_after(script: Script, client: Client) -> None:
    script.add(
        httpx.Response(
            429,
            headers={"Retry-After": "2"},
            json={"code": "too_many_requests", "message": "8 jobs running"},
        )
    )
    with pytest.raises(RateLimited) as info:
        client.submit(shape="s", generate=3)
    assert info.value.retry_after == 2.0


def test_fastapi_default_validation_body_is_understood(script: Script, client: Client) -> None:
    script.add(
        httpx.Response(
            422,
            json={
                "detail": [
                    {"loc": ["body", "grasps", 0, "lines"], "msg": "too short", "type": "too_short"}
                ]
            },
        )
    )
    with pytest.raises(ValidationFailed) as info:
        client.get_job("j")
    assert info.value.fields == ["body.grasps.0.lines"]


def test_non_json_error_body(script: Script, client: Client) -> None:
    script.add(httpx.Response(404, text="Not Found"))
    with pytest.raises(NotFound) as info:
        client.get_job("j")
    assert info.value.code == "http_404" and info.value.message == "Not Found"


def test_a_2xx_body_of_the_wrong_shape_is_a_protocol_error(script: Script, client: Client) -> None:
    script.add(httpx.Response(200, json={"hello": "world"}))
    with pytest.raises(ProtocolError, match="JobOut"):
        client.get_job("j")


def test_auth_header_and_user_agent(script: Script, client: Client) -> None:
    script.add(httpx.Response(200, json={"id": "j", "status": "done"}))
    client.get_job("j")
    request = script.requests[0]
    assert request.headers["Authorization"] == "Bearer secret-key"
    assert request.headers["User-Agent"].startswith("graspbandit-client/")


def test_ids_are_quoted_into_one_path_segment(script: Script, client: Client) -> None:
    script.add(httpx.Response(200, json={"id": "a/b?c", "status": "done"}))
    client.get_job("a/b?c")
    assert script.requests[0].url.raw_path == b"/v1/jobs/a%2Fb%3Fc"
