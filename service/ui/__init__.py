"""The operator web pages, offline API docs and a clean OpenAPI document.

``install_ui(app)`` adds, to an app built with ``docs_url=None, redoc_url=None``:
the pages under ``/ui/`` (``/`` redirects there), ``/docs`` and ``/redoc`` from
packaged assets, ``GET /v1/shapes`` and ``GET /v1/shapes/{id}/field`` (what the
pages draw a GPIS from), the ``graspbandit_pool_utilisation`` gauge, and an
OpenAPI document that validates as 3.1.0. See docs/ui.md.
"""

from __future__ import annotations

from fastapi import FastAPI

from graspbandit.service.ui.docs_pages import install_docs
from graspbandit.service.ui.openapi import install_openapi, operation_id
from graspbandit.service.ui.pages import install_pages
from graspbandit.service.ui.pool_usage import install_pool_usage
from graspbandit.service.ui.shape_api import router as shape_router

__all__ = ["install_ui", "operation_id", "ui_url"]


def ui_url(host: str, port: int) -> str:
    """The operator page's URL on ``host:port`` (IPv6 literals bracketed)."""
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"http://{host}:{port}/ui/"


def install_ui(app: FastAPI) -> None:
    """Everything above, on ``app`` (call once, after the API routers)."""
    app.include_router(shape_router)
    install_pages(app)
    install_docs(app)
    install_pool_usage(app)
    install_openapi(app)
