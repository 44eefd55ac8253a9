"""`interplay`: serve, worker, predictor, purge-owner (server extras) and submit, status, wait, job-types
(client)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from clients import cli as client_cli


def _cmd_serve(args: argparse.Namespace) -> int:
    from cli.embedded import serve
    from core.config import get_settings
    from core.logs import configure_logging

    settings = get_settings()
    if args.host:
        settings.host = args.host
    if args.port:
        settings.port = args.port
    configure_logging("supervisor", "text", settings.log_level)  # a person reads this terminal
    return serve(settings, workers=args.workers)


def _cmd_worker(args: argparse.Namespace) -> int:
    from core.celery_app import QUEUES
    from core.config import get_settings

    settings = get_settings()
    workloads = list(dict.fromkeys((args.queues or settings.worker_queues).split(",")))
    unknown = sorted(set(workloads) - set(QUEUES))
    if unknown:
        print(
            f"interplay worker: unknown queues {unknown}; the workloads are {sorted(QUEUES)}", file=sys.stderr
        )
        return 2
    predictor = None
    if settings.predictor and not args.no_predictor:
        from workers.supervise import PredictorSupervisor

        predictor = PredictorSupervisor().start()  # before torch loads: the child starts clean
    from workers.app import app
    from workers.runtime import WORKER_NAME

    concurrency = args.concurrency or settings.worker_concurrency
    queues = ",".join(QUEUES[name] for name in workloads)
    try:
        _run_celery(app, WORKER_NAME, queues, args.loglevel, concurrency)
    finally:
        if predictor is not None:
            predictor.stop()
    return 0


def _cmd_predictor(_args: argparse.Namespace) -> int:
    from workers.predictor import main

    return main([])


def _cmd_purge_owner(args: argparse.Namespace) -> int:
    import json

    import redis

    from core.config import get_settings
    from core.purge import purge_owner
    from service.store import owner_of

    settings = get_settings()
    if not settings.redis_url:
        print("purge-owner needs INTERPLAY_REDIS_URL: the store to purge", file=sys.stderr)
        return 2
    # a key configured as owner:key belongs to that owner; a bare one to its hash
    owner = args.owner or owner_of(args.key, settings.api_key_owners.get(args.key))
    if not args.yes:
        print(f"this deletes every job, forest and model of owner {owner!r}; add --yes", file=sys.stderr)
        return 2
    try:
        counts = purge_owner(redis.Redis.from_url(settings.redis_url), owner)
    except ValueError as error:
        print(f"purge-owner: {error}", file=sys.stderr)
        return 2
    print(json.dumps({"owner": owner, **counts}))
    return 0


def _run_celery(app: Any, worker_name: str, queues: str, loglevel: str, concurrency: int) -> None:
    app.worker_main(
        [
            "worker",
            "--loglevel",
            loglevel,
            "--concurrency",
            str(concurrency),
            "-Q",
            queues,
            "-n",
            f"{worker_name}@%h",
            "--pool",
            "prefork",
            "--without-gossip",
            "--without-mingle",
        ]
    )


def _workloads(value: str) -> str:
    """`--queues`: comma-separated workload names (schemas.job_types.Workload)."""
    from typing import get_args

    from schemas.job_types import Workload

    known = get_args(Workload)
    unknown = sorted(set(value.split(",")) - set(known))
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown workloads {unknown}; the workloads are {list(known)}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser, commands = client_cli.build_parser()
    serve = commands.add_parser("serve", help="run the service (embedded Redis unless INTERPLAY_REDIS_URL)")
    serve.add_argument(
        "--host", help="address to listen on (INTERPLAY_HOST); off loopback it needs INTERPLAY_API_KEYS"
    )
    serve.add_argument("--port", type=int)
    serve.add_argument("--workers", type=int, default=1, help="worker processes to start")
    serve.set_defaults(func=_cmd_serve)
    worker = commands.add_parser("worker", help="run a Celery worker against INTERPLAY_REDIS_URL")
    worker.add_argument("--concurrency", type=int)
    worker.add_argument(
        "--queues",
        type=_workloads,
        help="the workloads to run, comma-separated: solve (games, forests, coverage, evaluations), "
        "train (trajectory and policy training); default INTERPLAY_WORKER_QUEUES, both",
    )
    worker.add_argument("--loglevel", default="INFO")
    worker.add_argument(
        "--no-predictor",
        action="store_true",
        help="do not start a predictor (POST /v1/predictions) beside it",
    )
    worker.set_defaults(func=_cmd_worker)
    predictor = commands.add_parser("predictor", help="answer POST /v1/predictions from INTERPLAY_REDIS_URL")
    predictor.set_defaults(func=_cmd_predictor)
    purge = commands.add_parser(
        "purge-owner", help="delete every job, forest and model of one owner (INTERPLAY_REDIS_URL)"
    )
    which = purge.add_mutually_exclusive_group(required=True)
    which.add_argument("--owner", help="an owner name of INTERPLAY_API_KEYS' owner:key pairs")
    which.add_argument("--key", help="a bare key (its owner is the key's hash)")
    purge.add_argument("--yes", action="store_true", help="really delete")
    purge.set_defaults(func=_cmd_purge_owner)
    return parser


def main(argv: list[str] | None = None) -> int:
    return client_cli.main(argv, build_parser())


if __name__ == "__main__":
    sys.exit(main())
