"""Harness shared by the core benchmarks: the clock, the run's header, the result files.

Used by ``bench_setup.py``, ``bench_sampling.py``, ``bench_fig9.py`` and
``bench_agreement.py``, which are run from the repository root as scripts (so
this folder is on ``sys.path``). Each script still sets its BLAS thread count
itself, before numpy loads; :meth:`RunInfo.start` checks that it took.

- The clock: :func:`add_clock_option` adds ``--clock``, :func:`use_clock` selects
  what it names, :func:`now` reads the selected clock, :func:`clock_label` names it
  for tables and plots, and :func:`best_time` takes the best of repeated calls.
- The run: :class:`RunInfo` notes the BLAS, the load and the time at the start and
  writes the report's header line (machine, versions, commit, load) at the end;
  :func:`command_line` quotes the command that ran.
- The results: :func:`write_results` writes ``bench/results/<out>.md``, the plot
  ``<out>.png`` and the report to stdout.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy
from threadpoolctl import threadpool_info

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parent.parent

# ------------------------------------------------------------------ clock
#: The clocks ``--clock`` chooses from. Process CPU time is the default: with one
#: BLAS thread it is the time spent on one core, and it does not grow when other
#: jobs on the shared machine take turns on the cores, as wall time does.
CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
_clock_name = "cpu"
_clock = CLOCKS[_clock_name]


def add_clock_option(ap: argparse.ArgumentParser) -> None:
    """Add ``--clock {cpu,wall}`` to a benchmark's parser; pass its value to :func:`use_clock`."""
    ap.add_argument(
        "--clock",
        choices=tuple(CLOCKS),
        default="cpu",
        help="process CPU time (default) or wall time",
    )


def use_clock(name: str) -> None:
    """Select the clock that :func:`now`, :func:`best_time` and the header use.

    Parameters
    ----------
    name : {"cpu", "wall"}
        A key of :data:`CLOCKS`: process CPU time or wall time.
    """
    global _clock_name, _clock
    _clock_name, _clock = name, CLOCKS[name]


def now() -> float:
    """The selected clock's reading, seconds."""
    return _clock()


def clock_label() -> str:
    """The selected clock's name for tables and plots: "CPU time" or "wall time"."""
    return "CPU time" if _clock_name == "cpu" else "wall time"


def best_time(fn: Callable[[], object], repeats: int, warm_up: bool = False) -> float:
    """Best time (of the selected clock) of ``repeats`` calls of ``fn``.

    Parameters
    ----------
    fn : callable
        The work to time, called without arguments.
    repeats : int
        How many timed calls; the smallest time is the least disturbed by the
        other jobs on the machine.
    warm_up : bool
        Whether to make one untimed call first.

    Returns
    -------
    float
        Seconds.
    """
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        start = now()
        fn()
        times.append(now() - start)
    return min(times)


# -------------------------------------------------------------------- run
def blas_single_threaded() -> str:
    """Check with threadpoolctl that every BLAS runs one thread; describe them."""
    blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    bad = [i for i in blas if i["num_threads"] != 1]
    if bad:
        raise SystemExit(f"BLAS is not single-threaded: {bad}")
    return ", ".join(
        f"{i['internal_api']} {i['version']} ({i['num_threads']} thread)" for i in blas
    )


def cpu_model() -> str:
    """The CPU's model name from ``lscpu``, else what ``platform`` knows."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown CPU"


def git_state() -> str:
    """Short commit, with a note when tracked library sources differ from it."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "workers"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown commit"
    return f"{head} (workers/ has uncommitted edits)" if dirty else head


def load() -> str:
    """The 1/5/15-minute load averages, ``"a/b/c"``."""
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


@dataclass(frozen=True)
class RunInfo:
    """What a report's header says about the run, from its start to its end.

    Attributes
    ----------
    blas : str
        The BLAS libraries, each checked to run one thread.
    load_start : str
        Load averages at the start (see :func:`load`).
    started : str
        Start time, ISO 8601 to the second.
    """

    blas: str
    load_start: str
    started: str

    @classmethod
    def start(cls) -> RunInfo:
        """Check the BLAS threads (exit if not one) and note the load and the time."""
        return cls(
            blas_single_threaded(), load(), datetime.datetime.now().isoformat(timespec="seconds")
        )

    def header(self, timings: bool = True) -> str:
        """The header line: machine, BLAS, versions, commit, start, load at start and now.

        Parameters
        ----------
        timings : bool
            Whether to end with the clock the timings were taken with (for the
            benchmarks that have ``--clock``).
        """
        text = (
            f"Machine: {cpu_model()}, {os.cpu_count()} cores (one used); BLAS: {self.blas}; "
            f"Python {platform.python_version()}, numpy {np.__version__}, "
            f"scipy {scipy.__version__}; commit {git_state()}; started {self.started}; "
            f"load average (1/5/15 min) {self.load_start} at start, {load()} at end."
        )
        if timings:
            text += f" Timings: {'process CPU' if _clock_name == 'cpu' else 'wall'} time."
        return text


def command_line(script: str, argv: list[str] | None) -> str:
    """The command that ran a benchmark, as its report quotes it.

    Parameters
    ----------
    script : str
        The benchmark's ``__file__``.
    argv : list of str or None
        The arguments ``main`` was given; None for the command line's.
    """
    args = " ".join(argv if argv is not None else sys.argv[1:])
    return f".venv/bin/python {f'bench/{Path(script).name} {args}'.strip()}"


# ---------------------------------------------------------------- results
def write_results(out: str, report: str, draw: Callable[[Path], None] | None) -> None:
    """Write ``report`` to ``bench/results/<out>.md``, the plot to ``<out>.png``, and to stdout.

    Parameters
    ----------
    out : str
        The results name (``--out``).
    report : str
        The markdown report.
    draw : callable or None
        Saves the plot to the path it is given (None: a table only).
    """
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{out}.md").write_text(report)
    if draw is not None:
        draw(RESULTS / f"{out}.png")
    sys.stdout.write(report)


def free_port() -> int:
    """A free TCP port on the loopback interface."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def api_server(
    env: dict[str, str], log: Path, *, python: str = sys.executable, repo: Path = REPO
) -> Iterator[str]:
    """``run_server`` in a subprocess of ``python`` in ``repo`` (one BLAS thread, ``env``
    added); yields its URL once ``/readyz`` says 200, and stops it with SIGTERM after."""
    import httpx

    port = free_port()
    code = (
        "from graspbandit.service.app import run_server; "
        f"run_server(host='127.0.0.1', port={port}, log_level='warning')"
    )
    full = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1", **env}
    with log.open("ab") as out:
        proc = subprocess.Popen(
            [python, "-c", code], cwd=repo, stdout=out, stderr=subprocess.STDOUT, env=full
        )
    url = f"http://127.0.0.1:{port}"
    try:
        end = time.monotonic() + 180
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {log.read_text()[-2000:]}")
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                    break
            if time.monotonic() > end:
                raise RuntimeError("server not ready")
            time.sleep(0.2)
        yield url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
