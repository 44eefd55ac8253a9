"""`interplay`: serve, worker, submit, status, wait, job-types.

serve/worker need the server extras (`pip install 'interplay[server,engine]'`); the other
commands need only the client.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from clients.client import Client
from clients.errors import APIError, JobCanceled, JobFailed, JobTimeout
from schemas.jobs import Job


def _cmd_serve(args: argparse.Namespace) -> int:
    from service.config import get_settings
    from service.embedded import serve
    from service.logs import configure_logging

    settings = get_settings()
    if args.host:
        settings.host = args.host
    if args.port:
        settings.port = args.port
    configure_logging("supervisor", "text", settings.log_level)  # a person reads this terminal
    return serve(settings, workers=args.workers)


def _cmd_worker(args: argparse.Namespace) -> int:
    from service.celeryconf import QUEUE
    from service.config import get_settings

    settings = get_settings()
    predictor = None
    if settings.predictor and not args.no_predictor:
        from workers.supervise import PredictorSupervisor

        predictor = PredictorSupervisor().start()  # before torch loads: the child starts clean
    from workers.app import WORKER_NAME, app

    concurrency = args.concurrency or settings.worker_concurrency
    try:
        _run_celery(app, WORKER_NAME, QUEUE, args.loglevel, concurrency)
    finally:
        if predictor is not None:
            predictor.stop()
    return 0


def _cmd_predictor(_args: argparse.Namespace) -> int:
    from workers.predictor import main

    return main([])


def _run_celery(app: Any, worker_name: str, queue: str, loglevel: str, concurrency: int) -> None:
    WORKER_NAME, QUEUE = worker_name, queue  # noqa: N806 - the names Celery's options read best with
    app.worker_main(
        [
            "worker",
            "--loglevel",
            loglevel,
            "--concurrency",
            str(concurrency),
            "-Q",
            QUEUE,
            "-n",
            f"{WORKER_NAME}@%h",
            "--pool",
            "prefork",
            "--without-gossip",
            "--without-mingle",
        ]
    )


def _read_input(value: str) -> dict[str, Any]:
    text = Path(value[1:]).read_text() if value.startswith("@") else value
    parsed = json.loads(text)
    if not isinstance(parsed, dict):
        raise SystemExit("--input must be a JSON object")
    return parsed


def _progress_bar(job: Job, width: int = 30) -> None:
    filled = round(job.progress.fraction * width)
    bar = "#" * filled + "-" * (width - filled)
    message = job.progress.message[:60]
    sys.stderr.write(f"\r[{bar}] {job.progress.fraction * 100:5.1f}% {job.status:<9} {message:<60}")
    sys.stderr.flush()


def _wait(client: Client, job_id: str, timeout: float | None) -> int:
    """Follow the job's progress events with a live bar until it finishes."""
    deadline = None if timeout is None else time.monotonic() + timeout
    after = 0
    while True:
        for event in client.jobs.events(job_id, after=after):
            after = event.seq
        job = client.jobs.get(job_id)
        _progress_bar(job)
        if job.finished:
            sys.stderr.write("\n")
            break
        if deadline is not None and time.monotonic() > deadline:
            sys.stderr.write("\n")
            raise JobTimeout(job, timeout or 0)
        time.sleep(client._core.poll_interval)
    print(job.model_dump_json(indent=2))
    client._core.outcome(job)
    return 0


def _cmd_submit(args: argparse.Namespace) -> int:
    with Client(args.url) as client:
        job = client.jobs.create(args.type, _read_input(args.input))
        if args.wait:
            return _wait(client, job.id, args.timeout)
        print(job.model_dump_json(indent=2))
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    with Client(args.url) as client:
        print(client.jobs.get(args.job_id).model_dump_json(indent=2))
    return 0


def _cmd_wait(args: argparse.Namespace) -> int:
    with Client(args.url) as client:
        return _wait(client, args.job_id, args.timeout)


def _cmd_job_types(args: argparse.Namespace) -> int:
    with Client(args.url) as client:
        for entry in client.job_types():
            print(f"{entry['name']:<20} {entry['description']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="interplay", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="run the service (embedded Redis unless INTERPLAY_REDIS_URL)")
    serve.add_argument("--host")
    serve.add_argument("--port", type=int)
    serve.add_argument("--workers", type=int, default=1, help="worker processes to start")
    serve.set_defaults(func=_cmd_serve)
    worker = commands.add_parser("worker", help="run a Celery worker against INTERPLAY_REDIS_URL")
    worker.add_argument("--concurrency", type=int)
    worker.add_argument("--loglevel", default="INFO")
    worker.add_argument(
        "--no-predictor",
        action="store_true",
        help="do not start a predictor (POST /v1/predictions) beside it",
    )
    worker.set_defaults(func=_cmd_worker)
    predictor = commands.add_parser("predictor", help="answer POST /v1/predictions from INTERPLAY_REDIS_URL")
    predictor.set_defaults(func=_cmd_predictor)
    for name, func, help_text in [
        ("submit", _cmd_submit, "create a job"),
        ("status", _cmd_status, "show a job"),
        ("wait", _cmd_wait, "wait for a job with a progress bar"),
        ("job-types", _cmd_job_types, "list job types"),
    ]:
        command = commands.add_parser(name, help=help_text)
        command.add_argument("--url", help="API base URL (default: $INTERPLAY_URL or http://127.0.0.1:8000)")
        command.set_defaults(func=func)
        if name == "submit":
            command.add_argument("type", help="job type, e.g. matrix.solve")
            command.add_argument("--input", required=True, help="JSON object, or @file.json")
            command.add_argument("--wait", action="store_true", help="wait with a progress bar")
        if name in ("status", "wait"):
            command.add_argument("job_id")
        if name in ("submit", "wait"):
            command.add_argument("--timeout", type=float)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except APIError as error:
        print(f"error: {error}", file=sys.stderr)
        for field in error.problem.errors or []:
            print(f"  {field.pointer}: {field.message}", file=sys.stderr)
        return 2
    except (JobFailed, JobCanceled, JobTimeout) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
