"""The operator pages: ``/ui/``, ``/ui/jobs/{id}``, ``/ui/shapes/{id}`` (and ``/`` → ``/ui/``).

The pages are static HTML with small JavaScript that reads the JSON API
(``/v1/...``, ``/readyz``, ``/metrics``) with the bearer key the operator typed,
kept in the browser's ``sessionStorage``. The server never sees a key on a page
request, so a page cannot know whose job it shows: a job or shape the key may
not see is reported as not found by the page, from the API's own 404.

Each page is ``templates/layout.html`` (head, header, the key form, the error line, the
shared script) around the page's own ``templates/<page>.html`` (its ``#content``), put
together once per process; :data:`PAGES` gives each page's title and its own scripts.
"""

from __future__ import annotations

from functools import cache
from importlib import resources
from string import Template
from typing import Annotated

from fastapi import APIRouter, FastAPI, Path
from fastapi.responses import HTMLResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import Receive, Scope, Send

__all__ = ["PAGES", "PAGE_HEADERS", "STATIC_URL", "install_pages", "router"]

STATIC_URL = "/ui/static"
router = APIRouter(include_in_schema=False)

# Nothing but this server: no CDN, no inline script, no framing, no referrer leaks.
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
    "img-src 'self' data:; connect-src 'self'; base-uri 'none'; form-action 'self'; "
    "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
    "X-Content-Type-Options": "nosniff",
    "Cache-Control": "no-cache",
}

PageId = Annotated[str, Path(min_length=1, max_length=128)]

PAGES: dict[str, tuple[str, tuple[str, ...]]] = {
    "index": ("Jobs", ("index.js",)),
    "job": ("Job", ("gpis.js", "plots.js", "job.js")),
    "shape": ("Shape", ("gpis.js", "shape.js")),
}
"""Each page's title and the scripts it loads after ``common.js`` (from :data:`STATIC_URL`)."""


def _template(name: str) -> str:
    return (resources.files("graspbandit.service.ui") / "templates" / name).read_text("utf-8")


@cache
def _page(name: str) -> str:
    """The page ``name`` (a key of :data:`PAGES`) as served: the layout around its content."""
    title, scripts = PAGES[name]
    return Template(_template("layout.html")).substitute(
        title=title,
        content=_template(f"{name}.html").rstrip("\n"),
        scripts="\n".join(f'<script src="{STATIC_URL}/{js}"></script>' for js in scripts),
    )


def _html(name: str) -> HTMLResponse:
    return HTMLResponse(_page(name), headers=PAGE_HEADERS)


@router.get("/")
async def root() -> RedirectResponse:
    return RedirectResponse("/ui/", status_code=307)


@router.get("/ui")
async def ui_bare() -> RedirectResponse:
    return RedirectResponse("/ui/", status_code=307)


@router.get("/ui/")
async def ui_index() -> HTMLResponse:
    return _html("index")


@router.get("/ui/jobs/{job_id}")
async def ui_job(job_id: PageId) -> HTMLResponse:
    return _html("job")


@router.get("/ui/shapes/{shape_id}")
async def ui_shape(shape_id: PageId) -> HTMLResponse:
    return _html("shape")


class _Static(StaticFiles):
    """The pages' scripts and styles, with the pages' headers."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        async def with_headers(message: dict) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers += [(k.lower().encode(), v.encode()) for k, v in PAGE_HEADERS.items()]
                message = {**message, "headers": headers}
            await send(message)

        await super().__call__(scope, receive, with_headers)


def install_pages(app: FastAPI) -> None:
    app.include_router(router)
    static = resources.files("graspbandit.service.ui") / "static"
    app.mount(STATIC_URL, _Static(directory=str(static)), name="ui-static")
