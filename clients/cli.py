"""The client's commands of `interplay`: submit, status, wait, job-types (httpx and pydantic only).

The server's commands (serve, worker, predictor) live in `cli.main`, which adds them to this
parser; `python -m clients.cli` runs the client's commands alone.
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


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The `interplay` parser with the client's commands, and its subcommands for others to extend."""
    parser = argparse.ArgumentParser(
        prog="interplay", description="Interplay: game solving and trajectory prediction."
    )
    commands = parser.add_subparsers(dest="command", required=True)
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
    return parser, commands


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    args = (parser or build_parser()[0]).parse_args(argv)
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
