"""The Celery app of the workers: `celery -A workers.app worker`, or `interplay worker`.

The app declares its task module (`include=["workers.tasks"]`); Celery imports it when the worker
starts, before the pool forks, so the engine (torch) is loaded once. `workers.tasks` imports this
module, never the other way round.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import redis
from celery import Celery
from celery.signals import setup_logging, worker_init, worker_process_init, worker_ready, worker_shutdown

from core.celery_app import make_celery
from core.config import get_settings
from core.logs import configure_logging
from workers.folders import use_settings_folders
from workers.runtime import WORKER_NAME, get_store, torch_threads

log = logging.getLogger(__name__)
HEARTBEAT_INTERVAL_S = 5.0
TASK_MODULES = ["workers.tasks"]


def create_celery() -> Celery:
    settings = get_settings()
    if not settings.redis_url:
        raise RuntimeError("INTERPLAY_REDIS_URL is not set: point workers at the job store's Redis")
    # here, not in a signal handler (Celery logs and swallows their errors): an unknown device or a
    # missing GPU stops the worker before its pool forks (`check_device` leaves CUDA uninitialised)
    from engine.trajectories.device import check_device

    check_device(settings.torch_device)
    return make_celery(settings, settings.redis_url, include=TASK_MODULES)


@setup_logging.connect
def _setup_logging(**_: object) -> None:
    settings = get_settings()
    configure_logging("worker", settings.log_format, settings.log_level)


_pool_processes = 1
"""the pool's size, read from the worker before it forks its pool (the children inherit it)"""


@worker_init.connect
def _remember_pool_size(sender: object = None, **_: object) -> None:
    global _pool_processes
    concurrency = getattr(sender, "concurrency", None)  # the WorkController: `-c`, or Celery's default
    _pool_processes = concurrency if isinstance(concurrency, int) and concurrency > 0 else 1


@worker_process_init.connect
def _set_torch_threads(**_: object) -> None:
    import torch  # the engine has loaded it already; the pool's children inherit the module

    torch.set_num_threads(torch_threads(get_settings().worker_torch_threads, _pool_processes))


@worker_process_init.connect
def _set_torch_device(**_: object) -> None:
    # in each pool child: 'auto' initialises CUDA, which a forked child could not use had the parent done it
    from engine.trajectories.device import resolve_device, use_device

    device = resolve_device(get_settings().torch_device)
    use_device(device)
    log.info("trajectory training on %s", device)


@worker_init.connect  # the worker itself too: a solo or threads pool runs its tasks there
@worker_process_init.connect
def _set_trajectory_folders(**_: object) -> None:
    use_settings_folders()


def _beat(stop: threading.Event) -> None:
    """This worker's heartbeat, and the reaper: the jobs of workers lost since go back to their queue."""
    lost_after = get_settings().worker_lost_s
    while not stop.is_set():
        try:
            store = get_store()
            store.heartbeat(WORKER_NAME)
            for job_id, outcome in store.requeue_lost(lost_after, WORKER_NAME).items():
                log.warning("a lost worker's job: %s", outcome, extra={"job_id": job_id})
        except redis.RedisError as error:
            log.warning("heartbeat failed: %s", error)
        stop.wait(HEARTBEAT_INTERVAL_S)


_stop_heartbeat = threading.Event()


@worker_ready.connect
def _start_heartbeat(**_: object) -> None:
    threading.Thread(target=_beat, args=(_stop_heartbeat,), name="heartbeat", daemon=True).start()
    log.info("worker ready", extra={"worker": WORKER_NAME})


@worker_shutdown.connect
def _stop(**_: object) -> None:
    _stop_heartbeat.set()
    with contextlib.suppress(redis.RedisError):
        get_store().leave(WORKER_NAME)


app = create_celery()
