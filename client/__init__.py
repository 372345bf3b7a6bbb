"""The graspbandit API client (``pip install graspbandit[client]``).

Imports only numpy, pydantic and httpx: no Ray, SciPy, FastAPI or matplotlib.

* :class:`Client` / :class:`AsyncClient` — the same methods, blocking or awaited;
  :meth:`Client.submit` returns a :class:`Job` (:class:`AsyncJob`) handle with
  ``status()``, ``wait(timeout)``, ``stream()``, ``cancel()`` and ``arms()``.
* :class:`Timeout` (httpx's) and :class:`Retry` configure them.
* :mod:`graspbandit.client.errors` — one exception hierarchy.
* :mod:`graspbandit.client.helpers` — observations from masks and point clouds,
  random grasp plans.
* :mod:`graspbandit.api` — the API v1 wire models, shared with the server and
  re-exported here.
"""

from httpx import Timeout

from graspbandit.api.models import (
    ArmOut,
    ArmsOut,
    Budget,
    Confidence,
    GenerateSpec,
    GPSpec,
    GraspIn,
    GridObservationsIn,
    HealthOut,
    JobCreate,
    JobList,
    JobOut,
    MeanSpec,
    PointObservationsIn,
    ReadyOut,
    ServerInfo,
    ShapeCreate,
    ShapeOut,
    ShapeRef,
    WorkspaceIn,
)
from graspbandit.client._base import DEFAULT_BASE_URL, DEFAULT_TIMEOUT
from graspbandit.client.aio import AsyncClient, AsyncJob
from graspbandit.client.errors import (
    APIError,
    BadRequest,
    ClientClosed,
    Conflict,
    Forbidden,
    GraspBanditClientError,
    JobTimeout,
    NotFound,
    PayloadTooLarge,
    ProtocolError,
    RateLimited,
    ServerError,
    ServiceUnavailable,
    TransportError,
    Unauthorized,
    ValidationFailed,
)
from graspbandit.client.helpers import (
    observations_from_mask,
    observations_from_points,
    random_grasps,
    signed_distance_from_mask,
)
from graspbandit.client.inputs import build_job, build_shape
from graspbandit.client.retry import Retry
from graspbandit.client.sync import Client, Job

__all__ = [
    "DEFAULT_BASE_URL",
    "DEFAULT_TIMEOUT",
    "APIError",
    "ArmOut",
    "ArmsOut",
    "AsyncClient",
    "AsyncJob",
    "BadRequest",
    "Budget",
    "Client",
    "ClientClosed",
    "Confidence",
    "Conflict",
    "Forbidden",
    "GPSpec",
    "GenerateSpec",
    "GraspBanditClientError",
    "GraspIn",
    "GridObservationsIn",
    "HealthOut",
    "Job",
    "JobCreate",
    "JobList",
    "JobOut",
    "JobTimeout",
    "MeanSpec",
    "NotFound",
    "PayloadTooLarge",
    "PointObservationsIn",
    "ProtocolError",
    "RateLimited",
    "ReadyOut",
    "Retry",
    "ServerError",
    "ServerInfo",
    "ServiceUnavailable",
    "ShapeCreate",
    "ShapeOut",
    "ShapeRef",
    "Timeout",
    "TransportError",
    "Unauthorized",
    "ValidationFailed",
    "WorkspaceIn",
    "build_job",
    "build_shape",
    "observations_from_mask",
    "observations_from_points",
    "random_grasps",
    "signed_distance_from_mask",
]
