"""The OpenAPI document: valid 3.1.0 and pleasant to generate clients from.

Operation ids are the route functions' names (``plan``, ``submit_job``,
``get_job``, ...): short, stable, and what a generated client calls its
methods. FastAPI describes a server-sent-events response with ``itemSchema``,
an OpenAPI 3.2 keyword, in a document that declares 3.1.0; validators reject
it. Here the stream's media type gets a plain ``schema`` (the stream is text)
and the item schema moves to the ``x-item-schema`` extension, which 3.1 allows
and which keeps the snapshot type in the document.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import FastAPI
from fastapi.routing import APIRoute

__all__ = ["install_openapi", "operation_id", "without_item_schema"]


def operation_id(route: APIRoute) -> str:
    """The operation id of ``route``: its function's name (``generate_unique_id_function``)."""
    return route.name


def without_item_schema(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` with every media type's ``itemSchema`` moved to ``x-item-schema`` (in place).

    Binary media types declared without a schema (``image/png``) get the binary string
    schema, so generators know the body is bytes.
    """
    for path_item in doc.get("paths", {}).values():
        for operation in path_item.values():
            if not isinstance(operation, dict):
                continue
            for response in operation.get("responses", {}).values():
                for kind, media in response.get("content", {}).items():
                    if kind.startswith("image/") and "schema" not in media:
                        media["schema"] = {"type": "string", "format": "binary"}
                    if "itemSchema" in media:
                        media["x-item-schema"] = media.pop("itemSchema")
                        media.setdefault(
                            "schema",
                            {
                                "type": "string",
                                "description": "a stream of server-sent events, each "
                                "one as x-item-schema says; the response's description "
                                "says what their data carries",
                            },
                        )
    return doc


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` return the cleaned document (computed once, like FastAPI's)."""
    default: Callable[[], dict[str, Any]] = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = without_item_schema(default())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
