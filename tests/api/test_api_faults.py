"""Domain errors below the routes, HTTP only in ``service/errors.py``.

Admission raises typed faults a CLI or a test can catch without HTTP; the
one mapping gives each its status, body and headers (the API's bodies are
checked end to end in the other ``test_api_*`` files).
"""

from __future__ import annotations

import pytest
from api_helpers import job_body, two_finger_grasps

from graspbandit.api import JobCreate
from graspbandit.service import admission
from graspbandit.service.errors import HTTPProblem, status_of
from graspbandit.service.faults import (
    JobConflict,
    LimitExceeded,
    NotFound,
    Saturated,
    TooManyJobs,
    Unauthorized,
)
from graspbandit.service.settings import Settings


def _body(**fields) -> JobCreate:
    return JobCreate.model_validate(job_body({"id": "shp_x"}, **fields))


def test_limits_raise_limit_exceeded_naming_the_field() -> None:
    s = Settings(db=":memory:", max_grasps=5, max_line_points=50)
    with pytest.raises(LimitExceeded) as too_many:
        admission.check_job_limits(s, _body())
    assert (too_many.value.field, too_many.value.size) == ("body.grasps", True)
    assert status_of(too_many.value) == 413
    with pytest.raises(LimitExceeded) as value:
        admission.check_job_limits(s, _body(grasps=two_finger_grasps(2), line_points=80))
    assert (value.value.field, value.value.size) == ("body.line_points", False)
    assert status_of(value.value) == 422
    assert value.value.reason == "80 exceeds the limit of 50"


def test_capacity_faults_carry_their_retry_after() -> None:
    s = Settings(db=":memory:", max_jobs_per_key=2, max_running_jobs=1, max_queued_jobs=1)
    admission.check_capacity(s, mine=1, live=1)
    with pytest.raises(TooManyJobs) as mine:
        admission.check_capacity(s, mine=2, live=0)
    with pytest.raises(Saturated) as full:
        admission.check_capacity(s, mine=0, live=2)
    assert HTTPProblem.of(mine.value).status == 429
    assert HTTPProblem.of(full.value).headers == {"Retry-After": str(s.retry_after_s)}


def test_deadline_admission_refuses_a_job_that_would_start_too_late() -> None:
    s = Settings(db=":memory:", admission_max_wait=0.1, retry_after_s=5)
    admission.check_in_time(s, deadline_s=1.0, wait_s=0.1)  # at the limit: admitted
    with pytest.raises(Saturated) as late:
        admission.check_in_time(s, deadline_s=1.0, wait_s=2.5)
    assert late.value.retry_after == 3  # ceil(wait), at most retry_after_s
    assert "expected to free in 2.50 s" in late.value.message


@pytest.mark.parametrize(
    ("fault", "status", "code"),
    [
        (NotFound("job", "job_1"), 404, "job_not_found"),
        (JobConflict("job_1"), 409, "idempotency_key_reused"),
        (Unauthorized("unknown API key"), 401, "unauthorized"),
    ],
)
def test_each_fault_has_one_status_and_code(fault, status: int, code: str) -> None:
    problem = HTTPProblem.of(fault)
    assert (problem.status, problem.body().code) == (status, code)
    assert problem.body().message == fault.message
