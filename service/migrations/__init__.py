"""Versioned schema migrations of the job store, one ordered list per backend.

A store records each migration it applied in ``schema_migrations`` (version,
name, applied_at). Version 1 is the schema the first release created without
that table (every statement is ``IF NOT EXISTS``), so a store written by that
release opens as version 0 and upgrades in place. Migrations never drop or
rewrite user data; a store newer than this code is refused, not downgraded.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LATEST", "Migration", "SchemaTooNew"]


@dataclass(frozen=True)
class Migration:
    """One schema step: ``statements`` run in order inside one transaction."""

    version: int
    name: str
    statements: tuple[str, ...]


class SchemaTooNew(RuntimeError):
    """The store was written by a newer release than this one."""

    def __init__(self, found: int, known: int) -> None:
        super().__init__(
            f"the job store has schema version {found}, this release knows up to {known}: "
            "upgrade graspbandit (stores are never downgraded)"
        )
        self.found, self.known = found, known


LATEST = 2
