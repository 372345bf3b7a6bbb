"""SQLite migrations (see :mod:`graspbandit.service.migrations`)."""

from __future__ import annotations

from graspbandit.service.migrations import Migration

MIGRATIONS: tuple[Migration, ...] = (
    Migration(
        1,
        "initial schema (release 0.1.0, which had no schema_migrations table)",
        (
            """CREATE TABLE IF NOT EXISTS api_keys (
                hash TEXT PRIMARY KEY,
                created_at REAL NOT NULL
            )""",
            """CREATE TABLE IF NOT EXISTS shapes (
                id TEXT PRIMARY KEY,
                request TEXT NOT NULL,
                record TEXT NOT NULL,
                created_at REAL NOT NULL
            )""",
            """CREATE TABLE IF NOT EXISTS shape_owners (
                shape_id TEXT NOT NULL,
                owner TEXT NOT NULL,
                PRIMARY KEY (shape_id, owner)
            )""",
            """CREATE TABLE IF NOT EXISTS jobs (
                seq INTEGER PRIMARY KEY AUTOINCREMENT,
                id TEXT NOT NULL UNIQUE,
                owner TEXT NOT NULL,
                status TEXT NOT NULL,
                shape_id TEXT,
                request TEXT NOT NULL,
                settings TEXT NOT NULL,
                plans TEXT,
                snapshot TEXT,
                checkpoint TEXT,
                result TEXT,
                error TEXT,
                created_at REAL NOT NULL,
                updated_at REAL NOT NULL,
                started_at REAL,
                finished_at REAL
            )""",
            "CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq)",
            "CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status)",
            """CREATE TABLE IF NOT EXISTS idempotency (
                owner TEXT NOT NULL,
                key TEXT NOT NULL,
                request_hash TEXT NOT NULL,
                job_id TEXT NOT NULL,
                created_at REAL NOT NULL,
                PRIMARY KEY (owner, key)
            )""",
        ),
    ),
    Migration(
        2,
        "job leases: the replica that runs a job, until when, and a fencing epoch",
        (
            "ALTER TABLE jobs ADD COLUMN lease_owner TEXT",
            "ALTER TABLE jobs ADD COLUMN lease_expires REAL",
            "ALTER TABLE jobs ADD COLUMN lease_epoch INTEGER NOT NULL DEFAULT 0",
            "CREATE INDEX IF NOT EXISTS jobs_lease ON jobs (lease_owner)",
        ),
    ),
)
