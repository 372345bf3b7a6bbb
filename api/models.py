"""Wire models of API v1, shared by the server and the client.

Pydantic only (no SciPy, Ray or FastAPI), so ``pip install graspbandit[client]``
can import them. They validate *structure*: types, shapes, finiteness, signs.
Size limits (grid cells, grasps, budget, …) are server settings and are
enforced by the server, which answers 413/422 naming the field.

Every float rejects NaN and ±inf (``allow_inf_nan=False``).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationInfo,
    field_validator,
    model_validator,
)

__all__ = [
    "API_VERSION",
    "ArmOut",
    "ArmsOut",
    "Budget",
    "Confidence",
    "ErrorBody",
    "ErrorDetail",
    "FingerNoise",
    "FrictionNormal",
    "FrictionUniform",
    "GPSpec",
    "GenerateSpec",
    "GraspIn",
    "GridObservationsIn",
    "HealthOut",
    "JobCreate",
    "JobList",
    "JobOut",
    "JobStatus",
    "MeanSpec",
    "PointObservationsIn",
    "PoseUncertainty",
    "ReadyOut",
    "ServerInfo",
    "ShapeCreate",
    "ShapeOut",
    "ShapeRef",
    "WorkspaceIn",
]

API_VERSION = "v1"

Point = tuple[float, float]
Line = tuple[Point, Point]


class JobStatus(StrEnum):
    """Where a job is: ``queued``, ``running``, then ``done``, ``failed`` or ``cancelled``."""

    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"

    def __repr__(self) -> str:
        # As the plain string it was: reprs and messages that show a status stay the same.
        return repr(self.value)


class _Model(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False, extra="forbid")


class _Out(BaseModel):
    # Responses tolerate fields added by newer servers.
    model_config = ConfigDict(allow_inf_nan=False, extra="ignore")


# ------------------------------------------------------------------ observations
class WorkspaceIn(_Model):
    """A workspace grid: cell (r, c) is centred at ``origin + (c, r)·resolution``."""

    origin: Point
    resolution: Annotated[float, Field(gt=0, description="cell size h, metres")]
    size: tuple[Annotated[int, Field(ge=2)], Annotated[int, Field(ge=2)]] = Field(
        description="[rows, cols]"
    )


class GridObservationsIn(_Model):
    """Signed distances on the workspace grid (SPEC §1, the paper's form)."""

    kind: Literal["grid"] = "grid"
    sdf: list[list[float]] = Field(description="rows×cols signed distances, + outside, metres")
    origin: Point = Field(description="centre of cell (0, 0), [x0, y0] metres")
    resolution: Annotated[float, Field(gt=0, description="cell size h, metres")]
    observed: list[list[bool]] | None = Field(
        default=None, description="rows×cols: cells that carry a measurement (default all)"
    )
    noise: float | list[list[float]] = Field(
        default=0.0, description="measurement-noise variance per cell, m², or one scalar"
    )

    @model_validator(mode="after")
    def _shapes(self) -> GridObservationsIn:
        rows = len(self.sdf)
        if rows < 2:
            raise ValueError("sdf needs at least 2 rows")
        cols = len(self.sdf[0])
        if cols < 2 or any(len(r) != cols for r in self.sdf):
            raise ValueError("sdf must be a rectangular array of at least 2x2")
        for name in ("observed", "noise"):
            value = getattr(self, name)
            if isinstance(value, list) and (
                len(value) != rows or any(len(r) != cols for r in value)
            ):
                raise ValueError(f"{name} must have the shape of sdf ({rows}x{cols})")
        if isinstance(self.noise, float):
            if self.noise < 0:
                raise ValueError("noise variances must be non-negative")
        elif any(v < 0 for r in self.noise for v in r):
            raise ValueError("noise variances must be non-negative")
        return self

    @property
    def cells(self) -> int:
        return len(self.sdf) * len(self.sdf[0])


class PointObservationsIn(_Model):
    """Scattered signed-distance measurements plus the workspace grid (SPEC §1)."""

    kind: Literal["points"] = "points"
    points: list[Point] = Field(min_length=1, description="N×2, metres")
    values: list[float] = Field(description="N signed distances, metres")
    noise: float | list[float] = Field(default=0.0, description="N variances, m², or a scalar")
    workspace: WorkspaceIn

    @model_validator(mode="after")
    def _shapes(self) -> PointObservationsIn:
        n = len(self.points)
        if len(self.values) != n:
            raise ValueError(f"values must have one entry per point ({n})")
        if isinstance(self.noise, list) and len(self.noise) != n:
            raise ValueError(f"noise must be a scalar or have one entry per point ({n})")
        noise = self.noise if isinstance(self.noise, list) else [self.noise]
        if any(v < 0 for v in noise):
            raise ValueError("noise variances must be non-negative")
        return self

    @property
    def cells(self) -> int:
        return self.workspace.size[0] * self.workspace.size[1]


def _observation_kind(value: Any) -> str:
    if isinstance(value, dict):
        return value.get("kind") or ("points" if "points" in value else "grid")
    return getattr(value, "kind", "grid")


Observations = Annotated[
    Annotated[GridObservationsIn, Tag("grid")] | Annotated[PointObservationsIn, Tag("points")],
    Discriminator(_observation_kind),
]


# ------------------------------------------------------------------------- GPIS
class MeanSpec(_Model):
    """Prior mean: ``zero``, ``constant`` (``value``) or ``radial`` (``center``, ``radius``)."""

    kind: Literal["zero", "constant", "radial"] = "radial"
    value: float | None = None
    center: Point | None = None
    radius: float | None = None


class GPSpec(_Model):
    """GPIS parameters; those left out are fitted (SPEC §2)."""

    mean: MeanSpec | None = None
    variance: Annotated[float, Field(gt=0)] | None = None
    lengthscale: Annotated[float, Field(gt=0)] | None = None
    noise_floor: Annotated[float, Field(ge=0)] | None = None


class ShapeCreate(_Model):
    """``POST /v1/shapes``: observations and optional GPIS parameters."""

    observations: Observations
    gp: GPSpec | None = None


class ShapeRef(_Model):
    """A shape created earlier with ``POST /v1/shapes``."""

    id: str = Field(min_length=1, max_length=128)


class ShapeOut(_Out):
    id: str
    gp: GPSpec = Field(description="the full fitted model: rebuilds the same posterior")
    center_of_mass: Point
    torque_scale: float
    workspace: WorkspaceIn
    training_points: int
    created_at: float
    cached: bool = Field(default=False, description="an identical shape was already fitted")
    fit_seconds: float | None = None
    log_marginal_likelihood: float | None = None


# ------------------------------------------------------------------------- jobs
class GraspIn(_Model):
    """A grasp plan: m ≥ 2 lines of action ``[[ax, ay], [bx, by]]`` (a = finger start)."""

    lines: list[Line] = Field(min_length=2)

    @model_validator(mode="after")
    def _distinct(self) -> GraspIn:
        if any(a == b for a, b in self.lines):
            raise ValueError("a line of action needs a != b")
        return self


class GenerateSpec(_Model):
    """Generate ``count`` random two-finger grasp plans around the object."""

    count: Annotated[int, Field(ge=1)]
    seed: Annotated[int, Field(ge=0)] = 0


class Budget(_Model):
    samples: Annotated[int, Field(ge=1)] | None = Field(
        default=None, description="most grasp samples"
    )
    deadline_s: Annotated[float, Field(gt=0)] | None = Field(
        default=None, description="wall-clock limit from the start of the job, seconds"
    )


class Confidence(_Model):
    """Stop once the recommendation is ε-good with probability ≥ 1 - δ."""

    epsilon: Annotated[float, Field(ge=0)] = 0.0
    delta: Annotated[float, Field(gt=0, lt=1)] = 0.05


class FrictionUniform(_Model):
    """Friction coefficient ``mu ~ U[low, high]``, drawn per sample."""

    low: Annotated[float, Field(ge=0)]
    high: Annotated[float, Field(ge=0)]

    @field_validator("high")
    @classmethod
    def _ordered(cls, high: float, info: ValidationInfo) -> float:
        low = info.data.get("low")
        if low is not None and high < low:
            raise ValueError(f"must be >= low ({low}), got {high}")
        return high


class FrictionNormal(_Model):
    """Friction coefficient from a normal(mean, std) truncated to ``[0, max]``, drawn per
    sample. ``max`` is required when ``std > 0``: the reward bound is ``sqrt(1 + max²)``."""

    mean: Annotated[float, Field(ge=0)]
    std: Annotated[float, Field(ge=0)]
    max: Annotated[float, Field(gt=0)] | None = Field(default=None, validate_default=True)

    @field_validator("max")
    @classmethod
    def _bounded(cls, top: float | None, info: ValidationInfo) -> float | None:
        mean, std = info.data.get("mean"), info.data.get("std")
        if top is None and std is not None and std > 0:
            raise ValueError("is required: a normal with std > 0 has unbounded support")
        if top is not None and mean is not None and top < mean:
            raise ValueError(f"must be >= mean ({mean}), got {top}")
        return top


def _friction_tag(v: Any) -> str:
    if isinstance(v, dict):
        return "uniform" if "low" in v or "high" in v else "normal"
    if isinstance(v, (FrictionUniform, FrictionNormal)):
        return "uniform" if isinstance(v, FrictionUniform) else "normal"
    return "value"


Friction = Annotated[
    Annotated[Annotated[float, Field(ge=0)], Tag("value")]
    | Annotated[FrictionUniform, Tag("uniform")]
    | Annotated[FrictionNormal, Tag("normal")],
    Discriminator(_friction_tag),
]


class PoseUncertainty(_Model):
    """Planar rigid perturbation of the object about its expected centre of mass."""

    translation_std: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0, description="metres per axis"
    )
    rotation_std: Annotated[float, Field(ge=0, le=3.2)] = Field(default=0.0, description="radians")


class FingerNoise(_Model):
    """Where each finger lands, relative to its line of action, drawn per line."""

    lateral_std: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0, description="metres, across the line"
    )
    approach_std: Annotated[float, Field(ge=0, le=1)] = Field(
        default=0.0, description="metres, along the line"
    )


class JobCreate(_Model):
    """``POST /v1/jobs`` and ``POST /v1/plan``."""

    shape: Annotated[ShapeRef, Tag("ref")] | Annotated[ShapeCreate, Tag("inline")] = Field(
        discriminator=Discriminator(
            lambda v: (
                "ref"
                if (isinstance(v, dict) and "id" in v) or isinstance(v, ShapeRef)
                else "inline"
            )
        )
    )
    grasps: list[GraspIn] | None = None
    generate: GenerateSpec | None = None
    friction: Friction = Field(
        default=0.5, description="mu, or {low, high} (uniform) or {mean, std, max} (normal)"
    )
    pose_uncertainty: PoseUncertainty | None = None
    finger_noise: FingerNoise | None = None
    perturbation_draws: Annotated[int, Field(ge=1, le=256)] | None = Field(
        default=None,
        description="K perturbed copies of each plan under pose or finger noise (default 16)",
    )
    line_points: Annotated[int, Field(ge=2)] = 50
    setup: Literal["lowrank", "exact"] = Field(
        default="lowrank",
        description="line set-up route (SPEC §3): 'lowrank' (default) or the 'exact' reference",
    )
    center_of_mass: Point | None = None
    torque_scale: Annotated[float, Field(gt=0)] | None = None
    policy: str | None = Field(default=None, description="bandit policy (default: the server's)")
    policy_params: dict[str, Any] = Field(default_factory=dict)
    budget: Budget = Field(default_factory=Budget)
    confidence: Confidence | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    top_k: Annotated[int, Field(ge=1, le=100)] = 5

    @model_validator(mode="after")
    def _one_grasp_source(self) -> JobCreate:
        if (self.grasps is None) == (self.generate is None):
            raise ValueError("give exactly one of 'grasps' or 'generate'")
        if self.grasps is not None and not self.grasps:
            raise ValueError("grasps needs at least one grasp plan")
        return self

    @property
    def num_grasps(self) -> int:
        return len(self.grasps) if self.grasps is not None else self.generate.count


class ArmOut(_Out):
    """One arm: mean quality, its interval, pulls, and P(force closure) with its 95 %
    Wilson interval (None until a pull of the arm has been counted)."""

    index: int
    mean: float
    ci: tuple[float, float]
    pulls: int
    active: bool = True
    p_force_closure: float | None = None
    p_force_closure_ci: tuple[float, float] | None = None
    lines: list[Line] | None = None


class ArmsOut(_Out):
    job_id: str
    arms: list[ArmOut]
    status: JobStatus | None = None
    samples: int = 0


class JobOut(_Out):
    """The anytime result of a job (``GET /v1/jobs/{id}``)."""

    id: str
    status: JobStatus
    samples: int = 0
    elapsed_s: float = 0.0
    best: ArmOut | None = None
    active: int | None = None
    top: list[ArmOut] = Field(default_factory=list)
    stop_reason: str | None = None
    error: str | None = None
    batches: int = 0
    retries: int = 0
    timings: dict[str, float | None] | None = None
    """Where the job's seconds went: ``queued_s``, ``fit_s`` (the shape), ``setup_s``
    (the arms' line distributions, overlapping the sampling), ``sampling_s``."""
    settings: dict[str, Any] = Field(default_factory=dict)
    shape_id: str | None = None
    created_at: float | None = None
    updated_at: float | None = None
    started_at: float | None = None
    finished_at: float | None = None

    @property
    def done(self) -> bool:
        return self.status in ("done", "failed", "cancelled")


class JobList(_Out):
    items: list[JobOut]
    next_cursor: str | None = None


class ErrorDetail(_Out):
    field: str
    reason: str


class ErrorBody(_Out):
    """Every 4xx/5xx body: a code, a message and the offending fields."""

    code: str
    message: str
    details: list[ErrorDetail] = Field(default_factory=list)


# ----------------------------------------------------------------------- server
class HealthOut(_Out):
    """``GET /healthz``: the process is up."""

    status: Literal["ok"] = "ok"


class ReadyOut(_Out):
    """``GET /readyz``: whether the sampler (the Ray pool, or local threads) takes jobs."""

    ready: bool
    sampler: str
    pool_size: int = 0
    detail: str | None = None


class ServerInfo(_Out):
    """``GET /v1/info``: what this server accepts."""

    api_version: str = API_VERSION
    version: str
    policies: list[str]
    default_policy: str
    confidence_policy: str
    sampler: str
    auth: bool
    limits: dict[str, float | int]
