"""Server settings in one place (pydantic-settings, env prefix ``GRASPBANDIT_``).

Every limit the API enforces is a setting with a default that is safe on a
laptop; ``docs/api.md`` lists them all. List settings (``GRASPBANDIT_API_KEYS``,
``GRASPBANDIT_API_KEY_HASHES``) take a comma-separated string or a JSON list.
"""

from __future__ import annotations

import json
import os
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from graspbandit.workers.pool.settings import PoolSettings

__all__ = ["Settings"]

_MiB = 1024 * 1024


def _split_list(value: Any) -> Any:
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


class Settings(BaseSettings):
    """Everything the server can be told (env ``GRASPBANDIT_<NAME>``)."""

    model_config = SettingsConfigDict(
        env_prefix="GRASPBANDIT_", extra="ignore", validate_default=True
    )

    # ------------------------------------------------------------ storage
    db: str = Field(
        default="graspbandit.db",
        description="the store: a SQLite file of jobs, shapes and keys (WAL; ':memory:' "
        "keeps nothing across restarts), or postgresql://user:password@host:port/dbname, "
        "a PostgreSQL database shared by API replicas",
    )
    replica_id: str = Field(
        default="",
        description="this API replica's name in job leases (default: host name, pid and a "
        "random suffix; must differ between replicas)",
    )
    lease_s: float = Field(
        default=5.0,
        gt=0,
        description="a running job's lease: another replica takes it over this long "
        "after its owner's last heartbeat",
    )
    heartbeat_s: float = Field(
        default=1.0, gt=0, description="how often a replica renews its leases (< lease_s)"
    )
    drain_s: float = Field(
        default=0.0,
        ge=0,
        description="after SIGTERM/SIGINT, answer /readyz 503 'draining' this long before "
        "closing (a load balancer stops routing here first); 0 on a laptop",
    )

    # --------------------------------------------------------------- auth
    api_keys: Annotated[list[SecretStr], NoDecode] = Field(
        default_factory=list,
        description="API keys accepted as 'Authorization: Bearer <key>'; "
        "only their SHA-256 hashes are stored",
    )
    api_key_hashes: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="hex SHA-256 hashes of further accepted keys "
        "(so raw keys need not be in the environment)",
    )
    metrics_public: bool = Field(
        default=False, description="serve /metrics without a key when keys are set"
    )

    # ----------------------------------------------------------- sampling
    sampler: Literal["local", "ray"] = Field(
        default="ray",
        description="where pulls run: the Ray pool (a local Ray unless ray_address is set) "
        "or in-process threads ('local': the demo's and the tests' choice)",
    )
    ray_address: str | None = Field(
        default=None, description="Ray cluster to join (None: start a local one)"
    )
    local_threads: int = Field(
        default=1, ge=1, description="batches one job samples at once (local)"
    )
    local_workers: int | None = Field(
        default=None, ge=1, description="sampling threads of the local backend (None: one per CPU)"
    )
    pool: PoolSettings = Field(
        default_factory=PoolSettings,
        description="the Ray pool's settings (env GRASPBANDIT_RAY_*); its glibc heap "
        "thresholds (heap_trim_mb, heap_mmap_mb) hold for the local backend's process too",
    )
    default_policy: str | None = Field(
        default=None, description="policy of jobs that name none (None: the engine's default)"
    )
    confidence_policy: str = Field(
        default="lucb_betting",
        description="policy of jobs that set 'confidence' but name no policy (#16: 5× fewer "
        "samples to the certificate than lucb, docs/benchmarks.md)",
    )
    default_deadline_s: float = Field(
        default=60.0, gt=0, description="deadline of jobs that give none, seconds"
    )
    batch_size: int = Field(default=256, ge=1, description="most pulls per batch (local)")
    pool_batch_size: int = Field(
        default=1024,
        ge=1,
        description="most pulls per batch on the Ray pool (plans "
        "shorter than pool_auto_batch_deadline_s)",
    )
    pool_max_batch_size: int = Field(
        default=65_536,
        ge=0,
        description="most pulls per batch of a long job on the Ray pool, which follows the "
        "pool's preferred batch size (0 or <= pool_batch_size: fixed batches)",
    )
    pool_batch_growth: float = Field(
        default=0.25,
        ge=0,
        description="a long job's batches grow with its completed samples: each at most "
        "this multiple of them (never below pool_batch_size), so a policy does not send "
        "65,536 pulls chosen from 2,048 results (#15; 0: no limit)",
    )
    pool_auto_batch_deadline_s: float = Field(
        default=4.0,
        ge=0,
        description="jobs with deadlines at least this long size their batches from the "
        "Ray pool's measured sample cost, seconds",
    )
    max_in_flight: int = Field(default=2, ge=1, description="batches out at once per job")
    snapshot_interval_s: float = Field(
        default=0.1, ge=0, description="least time between anytime snapshots"
    )
    checkpoint_interval_s: float = Field(
        default=0.5, gt=0, description="how often a running job is checkpointed"
    )
    max_running_jobs: int = Field(
        default_factory=lambda: 2 * (os.cpu_count() or 1),
        ge=1,
        description="jobs sampling at once; more wait 'queued'",
    )
    max_queued_jobs: int = Field(
        default=64, ge=0, description="jobs waiting beyond max_running_jobs before 503"
    )
    max_cluster_jobs: int = Field(
        default=0,
        ge=0,
        description="queued + running jobs of every API replica sharing the store, counted "
        "in the store and checked in the transaction that creates a job, before 503 "
        "(0: no cluster-wide cap; each replica's max_running_jobs + max_queued_jobs still "
        "holds)",
    )
    admission_max_wait: float = Field(
        default=0.1,
        ge=0,
        description="503 a job with a deadline whose expected wait for a running slot is "
        "more than this fraction of it (0: admit up to max_queued_jobs)",
    )
    max_concurrent_fits: int = Field(
        default=2, ge=1, description="GPIS fits (and pictures) at once"
    )
    shape_cache_size: int = Field(default=32, ge=1, description="fitted shapes kept in memory")
    evaluator_cache_size: int = Field(
        default=4, ge=0, description="grasp sets whose line distributions are kept for reuse"
    )
    setup_order: Literal["nominal", "index"] = Field(
        default="nominal",
        description="the order in which a deadline job's arms are built while it samples: "
        "'nominal' (best quality on the posterior-mean shape first) or 'index' (as sent)",
    )

    # ------------------------------------------------------------- limits
    max_body_bytes: int = Field(default=8 * _MiB, ge=1024, description="request body (413)")
    max_grid_cells: int = Field(default=128 * 128, ge=4, description="workspace cells (413)")
    max_training_points: int = Field(
        default=4096, ge=1, description="observed cells or points: the GPIS is O(N^3) (413)"
    )
    max_image_cells: int = Field(
        default=48 * 48, ge=4, description="largest workspace drawn with sampled outlines"
    )
    max_grasps: int = Field(default=5000, ge=1, description="grasp plans per job (413)")
    max_lines_per_grasp: int = Field(default=8, ge=2, description="lines per grasp plan (422)")
    max_total_lines: int = Field(
        default=10_000, ge=2, description="lines of action per job, all plans (413)"
    )
    max_line_points: int = Field(default=200, ge=2, description="line_points (422)")
    max_budget_samples: int = Field(default=50_000_000, ge=1, description="budget.samples (422)")
    max_deadline_s: float = Field(default=600.0, gt=0, description="budget.deadline_s (422)")
    max_jobs_per_key: int = Field(
        default=8, ge=1, description="queued + running jobs per key (429)"
    )
    max_page_size: int = Field(default=100, ge=1, description="jobs per page of GET /v1/jobs")
    retry_after_s: int = Field(default=1, ge=1, description="Retry-After of 429 and 503")
    shutdown_grace_s: float = Field(
        default=5.0, ge=0, description="uvicorn graceful-shutdown timeout, seconds"
    )

    @field_validator("api_keys", "api_key_hashes", mode="before")
    @classmethod
    def _lists(cls, value: Any) -> Any:
        return _split_list(value)

    @field_validator("api_key_hashes")
    @classmethod
    def _hex_hashes(cls, value: list[str]) -> list[str]:
        out = []
        for h in value:
            h = h.strip().lower().removeprefix("sha256:")
            if len(h) != 64 or any(c not in "0123456789abcdef" for c in h):
                raise ValueError("api_key_hashes must be hex SHA-256 digests (64 characters)")
            out.append(h)
        return out

    @field_validator("api_keys")
    @classmethod
    def _non_empty_keys(cls, value: list[SecretStr]) -> list[SecretStr]:
        if any(len(k.get_secret_value()) < 8 for k in value):
            raise ValueError("API keys need at least 8 characters")
        return value

    @property
    def auth_enabled(self) -> bool:
        return bool(self.api_keys or self.api_key_hashes)

    def limits(self) -> dict[str, Any]:
        """The client-visible limits (``GET /v1/info``)."""
        names = (
            "max_body_bytes",
            "max_grid_cells",
            "max_training_points",
            "max_grasps",
            "max_lines_per_grasp",
            "max_total_lines",
            "max_line_points",
            "max_budget_samples",
            "max_deadline_s",
            "max_jobs_per_key",
            "max_page_size",
        )
        return {n: getattr(self, n) for n in names}
