"""PostgreSQL migrations (see :mod:`graspbandit.service.migrations`).

JSON columns are TEXT, as in SQLite: the store never queries inside them, and
``jsonb`` would parse and re-encode a megabyte checkpoint on every write.
"""

from __future__ import annotations

from graspbandit.service.migrations import Migration

MIGRATIONS: tuple[Migration, ...] = (
    Migration(
        1,
        "initial schema (the tables of SQLite's version 1)",
        (
            """CREATE TABLE IF NOT EXISTS api_keys (
                hash TEXT PRIMARY KEY,
                created_at DOUBLE PRECISION NOT NULL
            )""",
            """CREATE TABLE IF NOT EXISTS shapes (
                id TEXT PRIMARY KEY,
                request TEXT NOT NULL,
                record TEXT NOT NULL,
                created_at DOUBLE PRECISION NOT NULL
            )""",
            """CREATE TABLE IF NOT EXISTS shape_owners (
                shape_id TEXT NOT NULL REFERENCES shapes (id),
                owner TEXT NOT NULL,
                PRIMARY KEY (shape_id, owner)
            )""",
            """CREATE TABLE IF NOT EXISTS jobs (
                seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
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
                created_at DOUBLE PRECISION NOT NULL,
                updated_at DOUBLE PRECISION NOT NULL,
                started_at DOUBLE PRECISION,
                finished_at DOUBLE PRECISION
            )""",
            "CREATE INDEX IF NOT EXISTS jobs_owner ON jobs (owner, seq)",
            "CREATE INDEX IF NOT EXISTS jobs_status ON jobs (status)",
            """CREATE TABLE IF NOT EXISTS idempotency (
                owner TEXT NOT NULL,
                key TEXT NOT NULL,
                request_hash TEXT NOT NULL,
                job_id TEXT NOT NULL,
                created_at DOUBLE PRECISION NOT NULL,
                PRIMARY KEY (owner, key)
            )""",
        ),
    ),
    Migration(
        2,
        "job leases: the replica that runs a job, until when, and a fencing epoch",
        (
            "ALTER TABLE jobs ADD COLUMN IF NOT EXISTS lease_owner TEXT",
            "ALTER TABLE jobs ADD COLUMN IF NOT EXISTS lease_expires DOUBLE PRECISION",
            "ALTER TABLE jobs ADD COLUMN IF NOT EXISTS lease_epoch BIGINT NOT NULL DEFAULT 0",
            "CREATE INDEX IF NOT EXISTS jobs_lease ON jobs (lease_owner)",
        ),
    ),
)
