"""Malformed and oversized requests: every answer must be a 4xx with an ``ErrorBody``.

``cases(shape_id, key)`` lists (name, method, path, raw body bytes, headers,
expected statuses). ``run_fuzz`` sends them round-robin for a bounded time
(and at most ``max_requests``) from one client and classifies each answer:
``ok`` (expected 4xx with ``code``/``message``/``details``), ``unexpected``
(another status, a non-JSON body, a 5xx) or ``reset`` (a connection error).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import httpx

Case = tuple[str, str, str, bytes | None, dict[str, str], tuple[int, ...]]


def _j(obj: Any) -> bytes:
    return json.dumps(obj, allow_nan=True).encode()


def cases(shape_id: str, key: str, max_body_bytes: int = 8 * 2**20) -> list[Case]:
    h = {"Authorization": f"Bearer {key}", "Content-Type": "application/json"}
    ok = {"shape": {"id": shape_id}, "generate": {"count": 100}, "budget": {"deadline_s": 0.5}}

    def plan(**over: Any) -> bytes:
        return _j({**ok, **over})

    def grid_shape(sdf: list[list[float]], observed: list[list[bool]], res: float = 0.1) -> bytes:
        """A ``/v1/shapes`` body: one grid observation at the origin."""
        return _j(
            {
                "observations": {
                    "kind": "grid",
                    "origin": [0, 0],
                    "resolution": res,
                    "noise": 1e-6,
                    "sdf": sdf,
                    "observed": observed,
                }
            }
        )

    grid = 129
    big_grid = grid_shape([[0.1] * grid] * grid, [[True] * grid] * grid, res=0.01)
    oversize = b'{"shape": {"id": "' + b"x" * (max_body_bytes + 1024) + b'"}}'
    two_lines = [[[0.0, 0.15], [0.15, 0.15]], [[0.3, 0.15], [0.15, 0.15]]]
    out: list[Case] = [
        ("malformed_json", "POST", "/v1/plan", b'{"shape": {"id": ', h, (422, 400)),
        (
            "not_json",
            "POST",
            "/v1/plan",
            b"hello robot",
            {**h, "Content-Type": "text/plain"},
            (422, 400, 415),
        ),
        ("empty_body", "POST", "/v1/plan", b"", h, (422, 400)),
        ("json_array", "POST", "/v1/plan", b"[1, 2, 3]", h, (422,)),
        ("json_null", "POST", "/v1/plan", b"null", h, (422,)),
        ("deep_nesting", "POST", "/v1/plan", b"[" * 100_000 + b"]" * 100_000, h, (422, 400)),
        ("count_string", "POST", "/v1/plan", plan(generate={"count": "abc"}), h, (422,)),
        ("count_float", "POST", "/v1/plan", plan(generate={"count": 1.5}), h, (422,)),
        (
            "count_huge_int",
            "POST",
            "/v1/plan",
            b'{"shape": {"id": "%s"}, "generate": '
            b'{"count": 1%s}}' % (shape_id.encode(), b"0" * 400),
            h,
            (413, 422),
        ),
        ("deadline_nan", "POST", "/v1/plan", plan(budget={"deadline_s": math.nan}), h, (422,)),
        ("deadline_inf", "POST", "/v1/plan", plan(budget={"deadline_s": math.inf}), h, (422,)),
        ("deadline_negative", "POST", "/v1/plan", plan(budget={"deadline_s": -1}), h, (422,)),
        ("deadline_over_max", "POST", "/v1/plan", plan(budget={"deadline_s": 601}), h, (422,)),
        ("samples_negative", "POST", "/v1/plan", plan(budget={"samples": -5}), h, (422,)),
        ("samples_over_max", "POST", "/v1/plan", plan(budget={"samples": 10**9}), h, (422,)),
        ("friction_negative", "POST", "/v1/plan", plan(friction=-0.5), h, (422,)),
        ("friction_nan", "POST", "/v1/plan", plan(friction=math.nan), h, (422,)),
        ("com_inf", "POST", "/v1/plan", plan(center_of_mass=[math.inf, 0]), h, (422,)),
        ("unknown_field", "POST", "/v1/plan", plan(turbo=True), h, (422,)),
        ("unknown_policy", "POST", "/v1/plan", plan(policy="yolo"), h, (422,)),
        ("bad_policy_param", "POST", "/v1/plan", plan(policy_params={"beta": "x"}), h, (422,)),
        ("too_many_grasps", "POST", "/v1/plan", plan(generate={"count": 5001}), h, (413,)),
        ("grasps_and_generate", "POST", "/v1/plan", plan(grasps=[{"lines": two_lines}]), h, (422,)),
        (
            "grasp_one_line",
            "POST",
            "/v1/plan",
            plan(generate=None, grasps=[{"lines": two_lines[:1]}]),
            h,
            (422,),
        ),
        (
            "grasp_bad_depth",
            "POST",
            "/v1/plan",
            plan(generate=None, grasps=[{"lines": [[1, 2], [3, 4]]}]),
            h,
            (422,),
        ),
        (
            "grasp_nan_point",
            "POST",
            "/v1/plan",
            plan(generate=None, grasps=[{"lines": [[[math.nan, 0], [1, 1]], [[0, 0], [1, 1]]]}]),
            h,
            (422,),
        ),
        ("line_points_over_max", "POST", "/v1/plan", plan(line_points=500), h, (422,)),
        ("top_k_over_max", "POST", "/v1/plan", plan(top_k=1000), h, (422,)),
        (
            "unknown_shape",
            "POST",
            "/v1/plan",
            plan(shape={"id": "shp_000000000000000000000000"}),
            h,
            (404,),
        ),
        ("shape_id_empty", "POST", "/v1/plan", plan(shape={"id": ""}), h, (422,)),
        ("oversized_body", "POST", "/v1/plan", oversize, h, (413,)),
        ("grid_over_max_cells", "POST", "/v1/shapes", big_grid, h, (413,)),
        (
            "shape_sdf_nan",
            "POST",
            "/v1/shapes",
            grid_shape([[math.nan, 0.1], [0.1, 0.1]], [[True, True], [True, True]]),
            h,
            (422,),
        ),
        (
            "shape_nothing_observed",
            "POST",
            "/v1/shapes",
            grid_shape([[0.1, 0.1], [0.1, 0.1]], [[False, False], [False, False]]),
            h,
            (422,),
        ),
        (
            "shape_ragged",
            "POST",
            "/v1/shapes",
            grid_shape([[0.1, 0.1], [0.1]], [[True, True], [True]]),
            h,
            (422,),
        ),
        (
            "idempotency_key_too_long",
            "POST",
            "/v1/plan",
            plan(),
            {**h, "Idempotency-Key": "k" * 300},
            (422,),
        ),
        ("no_auth", "POST", "/v1/plan", plan(), {"Content-Type": "application/json"}, (401,)),
        (
            "bad_key",
            "POST",
            "/v1/plan",
            plan(),
            {**h, "Authorization": "Bearer nope-nope-nope"},
            (401,),
        ),
        ("list_limit_huge", "GET", "/v1/jobs?limit=100000", None, h, (422,)),
        ("list_limit_text", "GET", "/v1/jobs?limit=abc", None, h, (422,)),
        ("list_bad_status", "GET", "/v1/jobs?status=weird", None, h, (422,)),
        ("list_bad_cursor", "GET", "/v1/jobs?cursor=%00%ff", None, h, (422, 400)),
        ("unknown_job", "GET", "/v1/jobs/job_00000000000000000000", None, h, (404,)),
        ("job_id_garbage", "GET", "/v1/jobs/%E2%98%83%00", None, h, (404, 422)),
        ("wrong_method", "DELETE", "/v1/plan", None, h, (405,)),
        ("unknown_route", "GET", "/v1/nothing", None, h, (404,)),
        (
            "image_bad_samples",
            "GET",
            f"/v1/shapes/{shape_id}/image.png?samples=-3",
            None,
            h,
            (422,),
        ),
        ("image_bad_grasps", "GET", f"/v1/shapes/{shape_id}/image.png?grasps=[[[", None, h, (422,)),
    ]
    return out


def is_error_body(r: httpx.Response) -> bool:
    try:
        body = r.json()
    except ValueError:
        return False
    return (
        isinstance(body, dict)
        and isinstance(body.get("code"), str)
        and isinstance(body.get("message"), str)
        and isinstance(body.get("details"), list)
    )


@dataclass
class FuzzResult:
    sent: int = 0
    ok: int = 0
    by_case: Counter[str] = field(default_factory=Counter)
    statuses: Counter[str] = field(default_factory=Counter)
    unexpected: list[str] = field(default_factory=list)
    resets: list[str] = field(default_factory=list)
    fivexx: int = 0

    def summary(self) -> dict[str, Any]:
        return {
            "sent": self.sent,
            "ok": self.ok,
            "statuses": dict(self.statuses),
            "fivexx": self.fivexx,
            "unexpected": len(self.unexpected),
            "unexpected_examples": sorted(set(self.unexpected))[:20],
            "resets": len(self.resets),
            "reset_examples": sorted(set(self.resets))[:10],
            "cases": len(self.by_case),
        }


async def run_fuzz(
    url: str,
    shape_id: str,
    key: str,
    duration_s: float,
    max_requests: int = 5000,
    concurrency: int = 2,
    pause_s: float = 0.0,
) -> FuzzResult:
    """Send every case round-robin for ``duration_s`` (bounded by ``max_requests``)."""
    all_cases = cases(shape_id, key)
    res = FuzzResult()
    end = time.monotonic() + duration_s
    counter = iter(range(max_requests))
    async with httpx.AsyncClient(base_url=url, timeout=httpx.Timeout(30.0, connect=10.0)) as c:

        async def worker() -> None:
            for n in counter:
                if time.monotonic() >= end:
                    return
                name, method, path, body, headers, expected = all_cases[n % len(all_cases)]
                res.sent += 1
                res.by_case[name] += 1
                try:
                    r = await c.request(method, path, content=body, headers=headers)
                except httpx.HTTPError as exc:
                    res.resets.append(f"{name}: {type(exc).__name__} {exc}"[:200])
                    continue
                res.statuses[str(r.status_code)] += 1
                if r.status_code >= 500:
                    res.fivexx += 1
                if r.status_code in expected and is_error_body(r):
                    res.ok += 1
                else:
                    res.unexpected.append(f"{name}: {r.status_code} {r.text[:160]}")
                if pause_s:
                    await asyncio.sleep(pause_s)

        await asyncio.wait_for(
            asyncio.gather(*(worker() for _ in range(concurrency))), timeout=duration_s + 60
        )
    return res


def bad_content_length(port: int, key: str) -> tuple[int, bytes]:
    """A raw request whose ``Content-Length`` is not a number (httpx will not send one)."""
    import socket

    req = (
        b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer "
        + key.encode()
        + b"\r\nContent-Type: application/json\r\n"
        b"Content-Length: abc\r\nConnection: close\r\n\r\n{}"
    )
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(req)
        data = b""
        while True:
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    status = int(data.split(b" ", 2)[1]) if data.startswith(b"HTTP/") else 0
    return status, data
