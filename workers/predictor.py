"""The predictor: a long-lived process that answers `POST /v1/predictions` through Redis.

Predictions must answer in milliseconds, which a Celery job (queue, store writes, polling) cannot,
and the API process never loads torch. So each worker machine also runs this loop (started by
`interplay worker`, or alone as `interplay predictor`): it pops a request from `ip:predict`, runs
the model under `torch.inference_mode()` and pushes the answer on the request's reply list. Models
are loaded once and cached (a retrained model of the same name is reloaded when its registry entry
changes). More predictor processes simply pop from the same list.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import socket
import threading
import time
import uuid
from collections import OrderedDict
from pathlib import Path
from typing import Any, cast

import numpy as np
import redis
import torch

from core import modelstore, predictwire
from core.config import get_settings
from core.gcpause import gc_paused
from core.logs import configure_logging
from engine.trajectories.checkpoints import load_checkpoint
from engine.trajectories.device import resolve_device
from engine.trajectories.models import FQA, TrajectoryModel, build_model
from engine.trajectories.predict import predict_scenes, predict_with_decisions
from schemas.trajectories import MAX_PAIR_STEPS

log = logging.getLogger(__name__)
HEARTBEAT_INTERVAL_S = 2.0
POP_TIMEOUT_S = 1
TRAINED_CACHE_SIZE = 32


class ModelCache:
    """Models by name: the built-in `cvm` and the shipped files, loaded once at start (they cannot
    change while the process runs); trained ones from Redis, reloaded when their registry record
    changes (a retrained model of the same name). Every model is moved to `device` as it loads."""

    def __init__(self, client: redis.Redis, device: torch.device | None = None) -> None:
        self.redis = client
        self.device = device or torch.device("cpu")
        self.fixed: dict[str, tuple[TrajectoryModel, dict[str, Any]]] = {
            "cvm": (build_model("cvm"), {"scale": 1.0, "unit": ""})
        }
        for name, info in modelstore.shipped_models().items():  # now, so the first request is not slow
            if info.kind == "forest_policy":
                continue
            path = modelstore.shipped_checkpoint(name)
            assert path is not None
            self.fixed[name] = self._load(path)
        # (owner, name) -> (record, model, meta), least recently used first; bounded, as owners and
        # their models are many and each loaded model holds memory
        self.trained: OrderedDict[tuple[str, str], tuple[bytes, TrajectoryModel, dict[str, Any]]] = (
            OrderedDict()
        )

    def get(self, name: str, owner: str = "public") -> tuple[TrajectoryModel, dict[str, Any]]:
        """A shipped model, or `owner`'s trained one of that name (KeyError when it has none)."""
        if name in self.fixed:
            return self.fixed[name]
        record = cast(bytes | None, self.redis.hget(modelstore.models_key(owner), name))
        if record is None:
            raise KeyError(name)
        cached = self.trained.get((owner, name))
        if cached is not None and cached[0] == record:
            self.trained.move_to_end((owner, name))
            return cached[1], cached[2]
        checkpoint = cast(bytes | None, self.redis.get(modelstore.checkpoint_key(owner, name)))
        if checkpoint is None:
            raise KeyError(name)
        model, meta = self._load(checkpoint)
        self.trained[(owner, name)] = (record, model, meta)
        while len(self.trained) > TRAINED_CACHE_SIZE:
            self.trained.popitem(last=False)
        return model, meta

    def _load(self, checkpoint: bytes | Path) -> tuple[TrajectoryModel, dict[str, Any]]:
        model, meta = load_checkpoint(checkpoint)  # on the CPU, wherever it was trained
        return model.to(self.device), meta


def answer(
    cache: ModelCache, request: dict[str, Any], values: np.ndarray, seconds_left: float
) -> tuple[dict[str, Any], np.ndarray | None]:
    """A request (already validated by the API) and its positions (flat, `core.predictwire`) -> the
    reply's header and the predictions, [Σ agents, horizon, 2] in the request's order; or a problem
    (a header alone)."""
    if request.get("wire") != predictwire.VERSION:  # an API of another release: say so, do not guess
        return {
            "status": 503,
            "code": "predictor_version",
            "detail": f"this predictor reads wire version {predictwire.VERSION}, the API sent "
            f"{request.get('wire')}: run the API and the workers of one release",
        }, None
    try:
        model, meta = cache.get(request["model"], request.get("owner") or "public")
    except KeyError:
        return {"status": 422, "code": "unknown_model", "detail": f"unknown model {request['model']!r}"}, None
    except redis.RedisError as error:
        log.warning("the model registry is unreachable: %s", error)  # names the store's host and port
        return {
            "status": 503,
            "code": "store_unavailable",
            "detail": "the model registry is unreachable; try again shortly",
        }, None
    started = time.perf_counter()
    scenes = predictwire.split_scenes(values, request["shapes"])  # each [N, S, 2], NaN where unseen
    turns = int(getattr(model.config, "rotations", 1))
    pair_steps = turns * sum(len(scene) ** 2 * (scene.shape[1] + int(request["horizon"])) for scene in scenes)
    if pair_steps > MAX_PAIR_STEPS:  # the API's cap is for one rollout; this model does `turns` of them
        return {
            "status": 413,
            "code": "too_large",
            "detail": f"{request['model']} averages {turns} rotations, so this request is {pair_steps:,} "
            f"agent-pair steps against the limit of {MAX_PAIR_STEPS:,}: send fewer or smaller scenes",
        }, None
    decided: list[np.ndarray] = []
    try:
        deadline = time.monotonic() + seconds_left
        if request.get("decisions"):
            if not (isinstance(model, FQA) and model.makes_decisions):
                return {
                    "status": 422,
                    "code": "no_decisions",
                    "detail": f"{request['model']} ({model.kind}) makes no fuzzy decisions: FQA models "
                    "with decisions and interactions do",
                }, None
            predicted, decided = predict_with_decisions(
                model, meta, scenes, int(request["horizon"]), deadline=deadline
            )
        else:
            predicted = predict_scenes(model, meta, scenes, int(request["horizon"]), deadline=deadline)
    except TimeoutError:
        return {
            "status": 503,
            "code": "prediction_timeout",
            "detail": "the prediction ran past the API's wait",
        }, None
    except MemoryError:
        return {
            "status": 413,
            "code": "too_large",
            "detail": "the scenes do not fit in memory: send fewer agents",
        }, None
    futures = np.concatenate(predicted)
    if not np.isfinite(futures).all():
        return {
            "status": 422,
            "code": "non_finite_output",
            "detail": "the model's prediction overflowed",
        }, None
    header = {
        "status": 200,
        "unit": meta.get("unit", ""),
        "elapsed_ms": (time.perf_counter() - started) * 1000,
    }
    if decided:  # after the predictions, scene after scene: [N, N, T, K] each, NaN where not counted
        header["decisions"] = int(decided[0].shape[-1])
        futures = np.concatenate([futures.ravel(), *(scene.ravel() for scene in decided)])
    return header, np.round(futures, 6)


def serve(client: redis.Redis, stop: threading.Event, cache: ModelCache, name: str = "") -> None:
    """Answer requests until `stop`: each is moved from the queue to this predictor's processing
    list (BLMOVE, so a predictor killed mid-request leaves it there for `requeue_lost`) and removed
    once its answer is sent."""
    processing = modelstore.processing_key(name or "anonymous")
    while not stop.is_set():
        try:
            message = cast(
                bytes | None,
                client.blmove(modelstore.PREDICT_QUEUE, processing, POP_TIMEOUT_S, "LEFT", "LEFT"),
            )
        except redis.RedisError as error:
            log.warning("prediction queue unreachable: %s", error)
            stop.wait(1.0)
            continue
        if message is None:
            continue
        # paused while one request is handled: when requests came as JSON lists (~1M acyclic objects
        # a big batch) its passes made a 1000-window CVM request 252 ms instead of 93 ms; as float64
        # bytes (core.predictwire) it is 34 ms either way, and the pause still costs nothing
        with gc_paused():
            handle(client, cache, message)
        try:
            client.lrem(processing, 1, message)  # type: ignore[arg-type]  # bytes are what redis-py sends
        except redis.RedisError as error:  # left there: requeue_lost skips a live predictor's list
            log.warning("could not clear an answered request: %s", error)


def requeue_lost(client: redis.Redis, now: float, own: str) -> int:
    """Hand the requests in flight at predictors whose heartbeat stopped (killed, OOM, a lost
    machine) back to the front of the queue, once each: one lost a second time is answered 503
    `predictor_lost` (it may be what kills them). Returns how many were handed back."""
    requeued = 0
    for raw in cast(
        list[bytes],
        client.zrangebyscore(modelstore.PREDICTORS_KEY, "-inf", now - modelstore.PREDICTOR_STALE_S),
    ):
        lost = raw.decode()
        if lost == own:
            continue
        key = modelstore.processing_key(lost)
        while (message := cast(bytes | None, client.lpop(key))) is not None:
            try:
                request, _ = predictwire.decode(message)
                request_id = str(request["id"])
            except (ValueError, KeyError, TypeError):
                continue  # unreadable: handle() would drop it too
            if client.set(modelstore.retried_key(request_id), 1, nx=True, ex=modelstore.REPLY_TTL_S):
                client.lpush(modelstore.PREDICT_QUEUE, message)  # first in line: it waited longest
                requeued += 1
                log.warning("requeued a request of a lost predictor", extra={"predictor": lost})
            else:
                reply = {
                    "status": 503,
                    "code": "predictor_lost",
                    "detail": "two predictors were lost answering this request; it is not retried again",
                }
                with client.pipeline(transaction=False) as pipe:
                    pipe.rpush(modelstore.reply_key(request_id), predictwire.encode(reply))
                    pipe.expire(modelstore.reply_key(request_id), modelstore.REPLY_TTL_S)
                    pipe.execute()
        client.zrem(modelstore.PREDICTORS_KEY, lost)
    return requeued


def handle(client: redis.Redis, cache: ModelCache, message: bytes) -> None:
    """Answer one queued request on its reply list."""
    try:
        request, values = predictwire.decode(message)
        key = modelstore.reply_key(request["id"])
    except (ValueError, KeyError, TypeError) as error:  # not from our API: drop it, stay up
        log.warning("dropped an unreadable prediction request: %s", error)
        return
    try:
        # deadlines are in the Redis server's clock, so API and predictor machines may disagree
        seconds_left = request.get("deadline", float("inf")) - redis_now(client)
    except redis.RedisError:
        seconds_left = float(request.get("timeout_s", 10.0))
    if seconds_left <= 0:
        return  # the API gave up on it already
    predicted: np.ndarray | None
    try:
        reply, predicted = answer(cache, request, values, seconds_left)
    except Exception:  # a bad model must not take the predictor down
        log.exception("prediction failed")
        detail = "the prediction failed on an internal error; the predictor's log has it"
        reply = {"status": 500, "code": "prediction_failed", "detail": detail}
        predicted = None
    try:
        payload = predictwire.encode(reply, predicted)
    except (TypeError, ValueError):  # e.g. a model answering an unusual dtype: a problem
        log.exception("could not serialise a prediction")
        detail = "the model's answer could not be serialised"
        payload = predictwire.encode({"status": 500, "code": "prediction_failed", "detail": detail})
    try:
        with client.pipeline(transaction=False) as pipe:
            pipe.rpush(key, payload)
            pipe.expire(key, modelstore.REPLY_TTL_S)
            pipe.execute()
    except redis.RedisError as error:
        log.warning("could not send a prediction back: %s", error)


def redis_now(client: redis.Redis) -> float:
    """The Redis server's clock: the one clock every API process and predictor shares."""
    seconds, microseconds = client.time()
    return seconds + microseconds / 1e6


def heartbeat(client: redis.Redis, stop: threading.Event, name: str) -> None:
    """Every HEARTBEAT_INTERVAL_S: this predictor's time in the registry, and the lost predictors'
    requests handed back (`requeue_lost`)."""
    while not stop.is_set():
        try:
            now = redis_now(client)
            client.zadd(modelstore.PREDICTORS_KEY, {name: now})
            requeue_lost(client, now, name)
        except redis.RedisError as error:
            log.warning("predictor heartbeat failed: %s", error)
        stop.wait(HEARTBEAT_INTERVAL_S)


def watch_parent(parent: int, stop: threading.Event) -> None:
    """Stop when the worker that started this predictor is gone (even if it was SIGKILLed)."""
    while not stop.wait(1.0):
        if os.getppid() != parent:
            log.warning("the worker that started this predictor exited; stopping")
            stop.set()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="interplay predictor", description=__doc__.splitlines()[0])
    parser.add_argument("--parent", type=int, help="exit when this process (the worker) is gone")
    args = parser.parse_args(argv)
    settings = get_settings()
    configure_logging("predictor", settings.log_format, settings.log_level)
    if not settings.redis_url:
        raise SystemExit("INTERPLAY_REDIS_URL is not set: point the predictor at the job store's Redis")
    torch.set_num_threads(1)  # small models, latency-bound: threads only add synchronisation
    try:
        device = resolve_device(settings.torch_device)
    except (ValueError, RuntimeError) as error:
        raise SystemExit(str(error)) from error
    client = redis.Redis.from_url(settings.redis_url, socket_timeout=10, socket_connect_timeout=5)
    name = f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    beat = threading.Thread(target=heartbeat, args=(client, stop, name), name="heartbeat", daemon=True)
    beat.start()
    if args.parent:
        threading.Thread(target=watch_parent, args=(args.parent, stop), name="parent", daemon=True).start()
    cache = ModelCache(client, device)
    log.info("predictor ready", extra={"predictor": name, "device": str(device)})
    try:
        serve(client, stop, cache, name)
    finally:
        with contextlib.suppress(redis.RedisError):
            client.zrem(modelstore.PREDICTORS_KEY, name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
