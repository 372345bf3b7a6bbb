"""A throwaway PostgreSQL server for tests and drills: ``initdb`` + ``pg_ctl`` in a temp dir.

Uses Debian's ``postgresql`` package (``.ci/run`` installs it where missing).
PostgreSQL refuses to run as root, so as root every server command runs as the
``postgres`` system user (``runuser``), which the package creates. The server
listens on 127.0.0.1 on a free port with ``trust`` authentication, ``fsync``
off (a test server: speed over durability), and is stopped (``pg_ctl stop -m
immediate``) and deleted on exit.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

__all__ = ["PgServer", "pg_bin", "pg_missing"]


def pg_bin() -> Path | None:
    """The newest ``/usr/lib/postgresql/*/bin`` with ``initdb``, or the one on PATH."""
    found = sorted(
        glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=lambda p: int(Path(p).parts[4])
    )
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def pg_missing() -> str | None:
    """Why no server can start here (None when one can)."""
    if pg_bin() is None:
        return "PostgreSQL is not installed (Debian: apt-get install postgresql; .ci/run does)"
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        return "running as root without runuser"
    if os.geteuid() == 0:
        try:
            import pwd

            pwd.getpwnam("postgres")
        except KeyError:
            return "running as root and there is no postgres user to run the server as"
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PgServer:
    """One PostgreSQL cluster in its own directory.

    Parameters
    ----------
    root : Path or None
        Where the cluster lives (created); default a fresh directory in /tmp
        (not pytest's tmp_path, which the ``postgres`` user cannot enter).
    """

    def __init__(self, root: Path | None = None, port: int | None = None) -> None:
        self.bin = pg_bin()
        if self.bin is None:
            raise RuntimeError(pg_missing() or "no PostgreSQL")
        self._own_root = root is None
        self.root = Path(tempfile.mkdtemp(prefix="graspbandit-pg-")) if root is None else root
        self.root.mkdir(parents=True, exist_ok=True)
        self.data = self.root / "data"
        self.log = self.root / "server.log"
        self.port = port or _free_port()
        self.as_root = os.geteuid() == 0
        if self.as_root:
            self.root.chmod(0o755)
            shutil.chown(self.root, "postgres", "postgres")

    # ------------------------------------------------------------ commands
    def _run(self, *cmd: str, check: bool = True, timeout: float = 120.0) -> str:
        argv = [str(self.bin / cmd[0]), *cmd[1:]]
        if self.as_root:
            argv = ["runuser", "-u", "postgres", "--", *argv]
        out = subprocess.run(
            argv,
            capture_output=True,
            text=True,
            timeout=timeout,
            env={**os.environ, "LC_ALL": "C", "PGTZ": "UTC"},
            cwd="/",
        )
        if check and out.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[:2])} failed: {out.stdout}{out.stderr}")
        return out.stdout

    def url(self, dbname: str = "postgres") -> str:
        return f"postgresql://postgres@127.0.0.1:{self.port}/{dbname}"

    def init(self) -> None:
        self._run(
            "initdb", "-D", str(self.data), "-U", "postgres", "--auth=trust", "-E", "UTF8",
            "--no-sync",
        )  # fmt: skip

    def start(self, timeout_s: float = 60.0) -> None:
        if not (self.data / "PG_VERSION").exists():
            self.init()
        opts = (
            f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.root} -c fsync=off "
            "-c synchronous_commit=off -c full_page_writes=off -c max_connections=100 "
            "-c shared_buffers=16MB"
        )
        self._run(
            "pg_ctl", "start", "-D", str(self.data), "-l", str(self.log), "-o", opts, "-w",
            "-t", str(int(timeout_s)),
        )  # fmt: skip

    def stop(self, mode: str = "fast") -> None:
        """``pg_ctl stop -m mode`` (fast: disconnect clients; immediate: like a crash)."""
        self._run("pg_ctl", "stop", "-D", str(self.data), "-m", mode, "-w", check=False)

    def restart(self, down_s: float = 0.0) -> float:
        """Stop (fast), stay down ``down_s`` seconds, start; returns the seconds it was down."""
        t0 = time.monotonic()
        self.stop("fast")
        time.sleep(down_s)
        self.start()
        return time.monotonic() - t0

    def psql(self, sql: str, dbname: str = "postgres") -> str:
        return self._run(
            "psql", "-h", "127.0.0.1", "-p", str(self.port), "-U", "postgres", "-d", dbname,
            "-v", "ON_ERROR_STOP=1", "-At", "-c", sql,
        )  # fmt: skip

    def create_database(self, name: str, tablespace: str | None = None) -> str:
        """A new empty database; returns its URL."""
        extra = f" TABLESPACE {tablespace}" if tablespace else ""
        self.psql(f'CREATE DATABASE "{name}"{extra}')
        return self.url(name)

    def close(self) -> None:
        self.stop("immediate")
        if self._own_root:
            with contextlib.suppress(OSError):
                shutil.rmtree(self.root)

    def __enter__(self) -> PgServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
