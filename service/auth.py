"""API keys: ``Authorization: Bearer <key>``, stored as SHA-256 hashes.

With no key configured the server is open and every caller is the owner
``"anonymous"`` — :func:`check_bind` lets that happen on loopback only. With
keys, every ``/v1`` call needs one (:class:`Unauthorized` without, or with an
unknown one), and
a job belongs to the key that made it: another key sees a 404.
"""

from __future__ import annotations

import hashlib
import ipaddress
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from graspbandit.service.faults import Unauthorized
from graspbandit.service.settings import Settings

__all__ = [
    "ANONYMOUS",
    "Caller",
    "check_bind",
    "hash_key",
    "is_loopback",
    "require_caller",
    "require_metrics_access",
]

ANONYMOUS = "anonymous"

_bearer = HTTPBearer(
    auto_error=False, description="an API key of this server", scheme_name="ApiKey"
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def hash_key(key: str) -> str:
    """Hex SHA-256 of an API key (what the store keeps)."""
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Caller:
    """Who is calling: ``owner`` is the key's hash, or ``"anonymous"`` on an open server."""

    owner: str

    @property
    def short(self) -> str:
        return self.owner[:12]


async def require_caller(request: Request, credentials: Credentials) -> Caller:
    """Dependency of every ``/v1`` route: the caller, or :class:`Unauthorized`."""
    keys: frozenset[str] = request.app.state.key_hashes
    if not keys:
        return Caller(ANONYMOUS)
    if credentials is None or credentials.scheme.lower() != "bearer" or not credentials.credentials:
        raise Unauthorized("this server needs 'Authorization: Bearer <API key>'")
    digest = hash_key(credentials.credentials)
    if digest not in keys:
        raise Unauthorized("unknown API key")
    return Caller(digest)


async def require_metrics_access(request: Request, credentials: Credentials) -> None:
    """``/metrics`` needs a key too, unless ``metrics_public`` is set."""
    settings: Settings = request.app.state.settings
    if not settings.metrics_public:
        await require_caller(request, credentials)


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps the server to this machine."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a hostname might resolve anywhere: treat it as public


def check_bind(settings: Settings, host: str) -> None:
    """Refuse to serve a non-loopback address without at least one API key.

    Raises
    ------
    ValueError
        ``host`` is not loopback and no key is configured.
    """
    if not is_loopback(host) and not settings.auth_enabled:
        raise ValueError(
            f"refusing to bind {host!r} without an API key: set "
            "GRASPBANDIT_API_KEYS (or GRASPBANDIT_API_KEY_HASHES), or bind "
            "127.0.0.1"
        )
