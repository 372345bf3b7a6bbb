"""One ``APIRouter`` per resource: shapes, jobs, plan, and health/metrics/info."""

from graspbandit.service.routes import health, jobs, plan, shapes

__all__ = ["health", "jobs", "plan", "shapes"]
