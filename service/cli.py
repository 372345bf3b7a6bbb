"""The ``graspbandit`` command.

``graspbandit serve``  runs the API server (uvicorn; local sampler or a Ray pool).
``graspbandit demo``   the main job on embedded defaults: starts the service in-process,
                       submits a bundled object through the client, shows a live progress
                       bar with the anytime best grasp, prints the result and draws it
                       (``--offline``: the numerical core alone, no server).
``graspbandit plan``   sends a job file to a server and prints the final result.
"""

from __future__ import annotations

import os

# Parallelism comes from jobs and sampler actors, not from BLAS threads: a
# multi-threaded BLAS on a busy machine oversubscribes the cores and made a
# GPIS fit 10x slower in our measurements. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import contextlib
import json
import logging
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from graspbandit.api import JobOut
    from graspbandit.service.settings import Settings

__all__ = ["background_server", "build_parser", "main"]

log = logging.getLogger("graspbandit")


class ProgressBar:
    """A one-line progress bar on stderr with the anytime best grasp.

    On a terminal the line is redrawn in place; otherwise (logs, CI) a line is
    written each time another tenth of the work is done, so logs stay short.
    """

    def __init__(
        self, budget: int | None, deadline_s: float | None, width: int = 24, stream: Any = None
    ) -> None:
        self.budget, self.deadline_s, self.width = budget, deadline_s, width
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._tenth = -1

    def fraction(self, snap: JobOut) -> float:
        parts = [0.0]
        if self.budget:
            parts.append(snap.samples / self.budget)
        if self.deadline_s:
            parts.append(snap.elapsed_s / self.deadline_s)
        return 1.0 if snap.done else min(1.0, max(parts))

    def bar(self, f: float) -> str:
        filled = round(self.width * f)
        return f"  [{'#' * filled}{'.' * (self.width - filled)}] {100 * f:3.0f}%  "

    def line(self, snap: JobOut) -> str:
        text = self.bar(self.fraction(snap)) + (
            f"{snap.samples:>9,} samples  {snap.elapsed_s:5.1f} s  {snap.status:<9}"
        )
        if snap.active is not None:
            text += f"  active {snap.active:>4}"
        if snap.best is not None:
            b = snap.best
            text += f"  best #{b.index:<4} E[Q] {b.mean:.4f} [{b.ci[0]:.4f}, {b.ci[1]:.4f}]"
        return text

    def update(self, snap: JobOut) -> None:
        """Draw a job's anytime answer."""
        self.draw(self.fraction(snap), self.line(snap), snap.done)

    def advance(self, done: int, total: int) -> None:
        """Draw ``done`` of ``total`` samples (``demo --offline``, no job)."""
        f = min(1.0, done / max(total, 1))
        self.draw(f, self.bar(f) + f"{done:>9,} / {total:,} samples", done >= total)

    def draw(self, fraction: float, line: str, done: bool) -> None:
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done else ""))
        else:
            tenth = int(10 * fraction)
            if tenth == self._tenth and not done:
                return
            self._tenth = tenth
            self.stream.write(line + "\n")
        self.stream.flush()


def demo_offline(args: argparse.Namespace) -> int:
    """``demo --offline``: fit, sample and rank one bundled object with the core alone."""
    from graspbandit.api.grasps import random_grasps
    from graspbandit.workers.evaluator import GraspEvaluator
    from graspbandit.workers.gpis import GPIS
    from graspbandit.workers.mass import mass_properties
    from graspbandit.workers.objects import make_object
    from graspbandit.workers.render import render_png

    rng = np.random.default_rng(np.random.SeedSequence(args.seed))
    obj = make_object(args.object, args.n, seed=args.seed)
    t0 = time.perf_counter()
    gpis = GPIS(seed=args.seed).fit(obj.observations)
    mp = mass_properties(gpis)
    t_fit = time.perf_counter() - t0
    print(
        f"object {obj.name} ({args.n}x{args.n}, {int(obj.observations.observed.sum())} "
        f"observed cells): GPIS fitted in {t_fit:.2f} s"
    )
    plans = random_grasps(mp.center_of_mass, mp.torque_scale, args.grasps, rng)
    ev = GraspEvaluator(
        gpis,
        list(plans),
        center_of_mass=mp.center_of_mass,
        torque_scale=mp.torque_scale,
        friction=args.friction,
    )
    arms = np.arange(args.grasps)
    sums = np.zeros(args.grasps)
    sq = np.zeros(args.grasps)
    step = max(1, args.samples // 20)
    done = 0
    bar = ProgressBar(args.samples, None)
    t1 = time.perf_counter()
    while done < args.samples:
        k = min(step, args.samples - done)
        q = np.stack(ev.pull(arms, np.full(args.grasps, k), rng))
        sums += q.sum(1)
        sq += (q**2).sum(1)
        done += k
        bar.advance(done, args.samples)
    t_sample = time.perf_counter() - t1
    mean = sums / done
    se = np.sqrt(np.maximum(sq / done - mean**2, 0) / done)
    order = np.argsort(-mean)
    best = int(order[0])
    result = {
        "object": obj.name,
        "gp": gpis.params_.to_dict(),
        "center_of_mass": mp.center_of_mass.tolist(),
        "torque_scale": mp.torque_scale,
        "samples": int(done * args.grasps),
        "samples_per_s": round(done * args.grasps / t_sample),
        "best": {
            "index": best,
            "lines": plans[best].tolist(),
            "mean": float(mean[best]),
            "ci": [float(mean[best] - 1.96 * se[best]), float(mean[best] + 1.96 * se[best])],
        },
        "top": [{"index": int(i), "mean": float(mean[i])} for i in order[:5]],
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{obj.name}.png"
    png.write_bytes(
        render_png(
            gpis,
            center_of_mass=mp.center_of_mass,
            grasps=[plans[i] for i in order[:5]],
            labels=[f"#{i}" for i in order[:5]],
            observed=obj.observations.observed,
        )
    )
    (out / f"{obj.name}.json").write_text(json.dumps(result, indent=2))
    b = result["best"]
    print(
        f"{result['samples']:,} grasp samples over {args.grasps} plans in {t_sample:.2f} s "
        f"({result['samples_per_s']:,} /s, line set-up included)"
    )
    print(
        f"best grasp #{b['index']}: E[Q] = {b['mean']:.4f}  95% CI [{b['ci'][0]:.4f}, "
        f"{b['ci'][1]:.4f}]"
    )
    for j, (a, e) in enumerate(plans[best]):
        print(f"  line {j}: ({a[0]:.4f}, {a[1]:.4f}) -> ({e[0]:.4f}, {e[1]:.4f})")
    print("top 5: " + ", ".join(f"#{t['index']} {t['mean']:.4f}" for t in result["top"]))
    print(f"picture: {png}\nresult:  {out / (obj.name + '.json')}")
    return 0


# ------------------------------------------------------------------ the service
@contextlib.contextmanager
def background_server(
    settings: Settings, host: str = "127.0.0.1", start_timeout: float = 60.0
) -> Iterator[str]:
    """Run the API server in a background thread on a free port; yields its base URL.

    uvicorn serves ``create_app(settings)`` (its lifespan included) on a socket
    bound here, so the port is known before the server starts and no other
    process can take it. On exit the server shuts down gracefully.
    """
    import uvicorn

    from graspbandit.service.app import create_app

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind((host, 0))
    port = sock.getsockname()[1]
    config = uvicorn.Config(
        create_app(settings), log_level="warning", lifespan="on", timeout_graceful_shutdown=5
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(
        target=server.run, kwargs={"sockets": [sock]}, name="graspbandit-server", daemon=True
    )
    thread.start()
    try:
        deadline = time.monotonic() + start_timeout
        while not server.started:
            if not thread.is_alive():
                raise RuntimeError("the in-process server failed to start (see the log above)")
            if time.monotonic() > deadline:
                raise TimeoutError(f"the in-process server did not start in {start_timeout} s")
            time.sleep(0.02)
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        sock.close()


def _wait_ready(client: Any, timeout: float) -> None:
    """Poll ``/readyz`` until the sampler takes jobs."""
    deadline = time.monotonic() + timeout
    while not (state := client.ready()).ready:
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"{client.base_url}/readyz did not turn 200 in {timeout:g} s ({state.detail})"
            )
        time.sleep(0.1)


def _embedded_settings(db: Path) -> Settings:
    """The demo's server: a temporary SQLite store, the local sampler, no keys."""
    from graspbandit.service.settings import Settings

    return Settings(
        db=str(db),
        sampler="local",
        ray_address=None,
        api_keys=[],
        api_key_hashes=[],
        local_threads=max(1, min(4, os.cpu_count() or 1)),
    )


def serve(args: argparse.Namespace) -> int:
    """``graspbandit serve``: the API server in the foreground until interrupted.

    Pulls run on a Ray pool (a local Ray, or ``--ray-address``), the default of
    ``Settings.sampler``, unless ``--sampler local`` or ``GRASPBANDIT_SAMPLER``
    says otherwise; the other settings come from the environment (``GRASPBANDIT_*``).
    """
    from graspbandit.service.app import run_server
    from graspbandit.service.settings import Settings

    overrides: dict[str, Any] = {}
    if args.sampler is not None:
        overrides["sampler"] = args.sampler
    elif args.ray_address is not None:  # joining a cluster means sampling on it
        overrides["sampler"] = "ray"
    if args.ray_address is not None:
        overrides["ray_address"] = args.ray_address
    if args.db is not None:
        overrides["db"] = args.db
    settings = Settings(**overrides)
    from graspbandit.service.ui import ui_url

    print(f"operator page: {ui_url(args.host, args.port)}  (API docs: /docs)", flush=True)
    run_server(settings, args.host, args.port)
    return 0


# --------------------------------------------------------------------- the demo
def _interval_plot(history: list[JobOut], arm: int, path: Path) -> None:
    """The best arm's mean and interval over time (and the recommendation's mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, mean, lo, hi, rec_t, rec = [], [], [], [], [], []
    for snap in history:
        if snap.best is not None:
            rec_t.append(snap.elapsed_s)
            rec.append(snap.best.mean)
        for a in [*([snap.best] if snap.best else []), *snap.top]:
            if a.index == arm:
                t.append(snap.elapsed_s)
                mean.append(a.mean)
                lo.append(a.ci[0])
                hi.append(a.ci[1])
                break
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    try:
        if t:
            ax.fill_between(
                t, lo, hi, step="post", alpha=0.3, color="tab:green", label=f"interval of #{arm}"
            )
            ax.step(t, mean, where="post", color="tab:green", lw=1.8, label=f"mean of #{arm}")
        if rec_t:
            ax.step(
                rec_t,
                rec,
                where="post",
                color="0.3",
                lw=1.0,
                ls="--",
                label="recommended arm's mean",
            )
        ax.set_xlabel("elapsed (s)")
        ax.set_ylabel("E[Q] (Ferrari–Canny L1)")
        ax.set_title(f"best grasp #{arm}: anytime estimate")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def demo(args: argparse.Namespace) -> int:
    """``graspbandit demo``: the whole service on one bundled object, end to end."""
    if args.offline:
        return demo_offline(args)
    from graspbandit.client import Client, Timeout, random_grasps
    from graspbandit.workers.objects import make_object

    obj = make_object(args.object, args.n, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        url = args.url
        if url is None:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="graspbandit-")))
            url = stack.enter_context(background_server(_embedded_settings(tmp / "demo.db")))
            print(f"service: {url} (in-process, local sampler, temporary store)")
        client = stack.enter_context(Client(url, api_key=args.api_key))
        _wait_ready(client, timeout=60.0)

        t0 = time.perf_counter()
        shape = client.create_shape(obj.observations, timeout=Timeout(600.0, connect=5.0))
        observed = int(obj.observations.observed.sum())
        print(
            f"object {obj.name} ({obj.n}x{obj.n}, {observed} observed cells): shape "
            f"{shape.id}, GPIS fitted in {time.perf_counter() - t0:.2f} s, centre of mass "
            f"({shape.center_of_mass[0]:.4f}, {shape.center_of_mass[1]:.4f}), "
            f"torque scale {shape.torque_scale:.4f}"
        )
        grasps = random_grasps(shape.center_of_mass, shape.torque_scale, args.grasps, args.seed)
        budget = {"samples": args.budget, "deadline_s": args.deadline}
        job = client.submit(
            shape=shape,
            grasps=grasps,
            policy=args.policy,
            budget=budget,
            friction=args.friction,
            seed=args.seed,
        )
        print(
            f"job {job.id}: {args.grasps} grasp plans, budget {args.budget:,} samples or "
            f"{args.deadline:g} s"
        )
        bar = ProgressBar(args.budget, args.deadline)
        history: list[JobOut] = []
        for snap in job.stream(timeout=args.deadline + 120.0):
            history.append(snap)
            bar.update(snap)
        final = job.status()
        picture = client.shape_image(shape.id, job=job, top=5)
        # --keep-serving: the server (and its store) outlive this block until Ctrl-C.
        held = stack.pop_all() if args.keep_serving else contextlib.ExitStack()

    best = final.best
    if best is None:
        print(
            f"job {final.id} ended {final.status} with no recommendation "
            f"({final.error or final.stop_reason})",
            file=sys.stderr,
        )
        held.close()
        return 1
    (out / "demo.png").write_bytes(picture)
    _interval_plot(history, best.index, out / "interval.png")
    result = {
        "object": obj.name,
        "shape": shape.model_dump(mode="json"),
        "job": final.model_dump(mode="json"),
        "grasps": [g.model_dump(mode="json")["lines"] for g in grasps],
    }
    (out / "demo.json").write_text(json.dumps(result, indent=2))

    rate = final.samples / final.elapsed_s if final.elapsed_s > 0 else float("nan")
    policy = final.settings.get("policy", args.policy or "default")
    print(
        f"job {final.id}: {final.status} ({final.stop_reason}) - {final.samples:,} grasp "
        f"samples in {final.elapsed_s:.2f} s ({rate:,.0f} /s), policy {policy}, "
        f"active set {final.active}"
    )
    print(
        f"best grasp #{best.index}: E[Q] = {best.mean:.4f}  interval [{best.ci[0]:.4f}, "
        f"{best.ci[1]:.4f}]  ({best.pulls} pulls)"
    )
    for j, (a, b) in enumerate(grasps[best.index].lines):
        print(f"  line {j}: ({a[0]:.4f}, {a[1]:.4f}) -> ({b[0]:.4f}, {b[1]:.4f})")
    print("top 5: " + ", ".join(f"#{a.index} {a.mean:.4f}" for a in final.top[:5]))
    print(
        f"picture:  {out / 'demo.png'}\ninterval: {out / 'interval.png'}\n"
        f"result:   {out / 'demo.json'}"
    )
    if args.keep_serving:
        _keep_serving(held, f"{url}/ui/jobs/{final.id}")
    return 0


def _keep_serving(held: contextlib.ExitStack, page: str) -> None:
    """Leave the demo's service up for its job page until Ctrl-C (or SIGTERM)."""
    import signal

    print(f"job page: {page}\nthe service keeps running: Ctrl-C stops it", flush=True)
    stop = threading.Event()
    # SIGINT is handled explicitly, not by Python's KeyboardInterrupt: a process
    # started in the background by a non-interactive shell inherits SIGINT ignored,
    # and Python then installs no handler, so Ctrl-C (or `kill -INT`) did nothing.
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in signals}
    try:
        while not stop.wait(0.5):
            pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        held.close()


# --------------------------------------------------------------------- planning
def plan(args: argparse.Namespace) -> int:
    """``graspbandit plan FILE``: POST a JobCreate JSON to ``/v1/plan``; print the result."""
    from graspbandit.api import JobCreate, JobStatus
    from graspbandit.client import Client

    text = sys.stdin.read() if args.file == "-" else Path(args.file).read_text()
    body = JobCreate.model_validate_json(text)
    with Client(args.url, api_key=args.api_key, retries=args.retries) as client:
        result = client.plan(body, **({} if args.timeout is None else {"timeout": args.timeout}))
    print(result.model_dump_json(indent=2))
    return 0 if result.status == JobStatus.DONE else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspbandit",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[2:]),
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="run the API server")
    s.add_argument("--host", default="127.0.0.1", help="interface to bind (default loopback)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument(
        "--ray-address", default=None, help="join this Ray cluster (default: start a local Ray)"
    )
    s.add_argument(
        "--sampler",
        choices=("local", "ray"),
        default=None,
        help="where pulls run: the Ray pool or in-process threads "
        "(default: GRASPBANDIT_SAMPLER, else ray)",
    )
    s.add_argument("--db", default=None, help="SQLite store (default: GRASPBANDIT_DB)")
    s.set_defaults(func=serve)

    d = sub.add_parser("demo", help="the main job end to end on a bundled object")
    d.add_argument("--object", default="measuring_cup", help="bundled object or glyph:<char>")
    d.add_argument("--n", type=int, default=25, help="workspace grid size n (n x n cells)")
    d.add_argument("--grasps", type=int, default=100, help="number of candidate grasp plans")
    d.add_argument(
        "--budget",
        type=int,
        default=40_000,
        help="sample budget of the job (grasp samples, all plans)",
    )
    d.add_argument("--deadline", type=float, default=12.0, help="deadline of the job, seconds")
    d.add_argument("--policy", default=None, help="bandit policy (default: the server's)")
    d.add_argument("--friction", type=float, default=0.5)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out", help="folder for the pictures and the JSON result")
    d.add_argument(
        "--url", default=None, help="use this running server instead of starting one in-process"
    )
    d.add_argument(
        "--api-key",
        default=os.environ.get("GRASPBANDIT_API_KEY"),
        help="API key for --url (default: GRASPBANDIT_API_KEY)",
    )
    d.add_argument(
        "--offline",
        action="store_true",
        help="no server: fit, sample uniformly and rank with the core alone",
    )
    d.add_argument(
        "--samples", type=int, default=500, help="--offline only: samples per grasp plan"
    )
    d.add_argument(
        "--keep-serving",
        action="store_true",
        help="leave the service running after the job and print its page (/ui/jobs/ID) "
        "until Ctrl-C",
    )
    d.set_defaults(func=demo)

    p = sub.add_parser("plan", help="run a job file on a server and print the final result")
    p.add_argument("file", help="a JobCreate JSON file ('-': standard input)")
    p.add_argument(
        "--url",
        default=os.environ.get("GRASPBANDIT_URL", "http://127.0.0.1:8000"),
        help="server base URL (default: GRASPBANDIT_URL or http://127.0.0.1:8000)",
    )
    p.add_argument(
        "--api-key",
        default=os.environ.get("GRASPBANDIT_API_KEY"),
        help="API key (default: GRASPBANDIT_API_KEY)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="seconds to wait for the answer (default: the job's deadline + 60)",
    )
    p.add_argument("--retries", type=int, default=3, help="retries on connection errors and 503")
    p.set_defaults(func=plan)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    import pydantic

    from graspbandit.client import GraspBanditClientError
    from graspbandit.workers.errors import GraspBanditError

    try:
        return int(args.func(args))
    except (GraspBanditError, GraspBanditClientError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except pydantic.ValidationError as exc:
        print(f"error: invalid input: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
