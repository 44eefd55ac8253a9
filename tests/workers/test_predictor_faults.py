"""Predictions survive a lost predictor (issue 40 item 4): a request moves to the predictor's
processing list while it is answered, and a predictor killed mid-request has it handed to another."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import httpx
import numpy as np
import redis

from core import modelstore
from tests.stack import Stack


def crowd(scenes: int, agents: int, steps: int = 8) -> list[dict]:
    """Walkers on lines, so the prediction is well defined and takes FQA a few seconds."""
    out = []
    for scene in range(scenes):
        rows = []
        for index in range(agents):
            start, velocity = np.array([index * 1.0, scene * 0.1]), np.array([0.3, 0.02 * index])
            rows.append(
                {
                    "id": f"p{index}",
                    "positions": [(start + velocity * t).round(4).tolist() for t in range(steps)],
                }
            )
        out.append({"agents": rows})
    return out


def test_a_predictor_killed_mid_request_has_its_request_answered_by_another(make_stack) -> None:  # type: ignore[no-untyped-def]
    stack: Stack = make_stack(env={"INTERPLAY_PREDICTION_TIMEOUT_S": "90"})
    stack.start(workers=1)
    predictors = [stack._spawn([sys.executable, "-m", "cli", "predictor"], "predictor") for _ in range(2)]
    stack.workers.extend(predictors)  # stopped with the stack
    client = stack.redis_client()
    deadline = time.monotonic() + 60
    while client.zcard(modelstore.PREDICTORS_KEY) < 2:
        assert time.monotonic() < deadline, "the predictors did not start"
        time.sleep(0.2)
    body = {"model": "fqa-eth-ucy", "scenes": crowd(250, 20), "horizon": 12}
    answer: dict[str, httpx.Response] = {}
    thread = threading.Thread(
        target=lambda: answer.update(first=httpx.post(f"{stack.url}/v1/predictions", json=body, timeout=120))
    )
    thread.start()
    # the predictor holding the request: its name ends in -pid-xxxxxx
    deadline = time.monotonic() + 30
    holder = None
    while holder is None:
        assert time.monotonic() < deadline, "no predictor took the request"
        for key in client.scan_iter(modelstore.processing_key("*")):
            if client.llen(key):
                holder = key.decode().rsplit(":", 1)[1]
        time.sleep(0.05)
    pid = int(holder.rsplit("-", 2)[1])
    assert pid in {process.pid for process in predictors}
    os.kill(pid, signal.SIGKILL)
    thread.join(timeout=120)
    first = answer["first"]
    assert first.status_code == 200, first.text
    again = httpx.post(f"{stack.url}/v1/predictions", json=body, timeout=120)  # the survivor alone
    assert again.status_code == 200
    assert first.json()["scenes"] == again.json()["scenes"]
    assert len(list(client.scan_iter(modelstore.retried_key("*")))) == 1  # handed over once, not re-sent
    assert client.zscore(modelstore.PREDICTORS_KEY, holder) is None  # the lost one is off the registry
    assert not client.exists(modelstore.processing_key(holder))


def test_a_request_lost_twice_is_answered_503_and_a_live_predictors_is_left_alone(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from cli.embedded import EmbeddedRedis
    from core import predictwire
    from workers.predictor import requeue_lost

    server = EmbeddedRedis(tmp_path).start()
    try:
        client = redis.Redis.from_url(server.url)
        now = 1_000_000.0
        client.zadd(modelstore.PREDICTORS_KEY, {"gone": now - 60, "alive": now - 1})
        first, second = (predictwire.encode({"id": name, "model": "cvm"}) for name in ("r1", "r2"))
        client.rpush(modelstore.processing_key("gone"), first, second)
        client.rpush(modelstore.processing_key("alive"), predictwire.encode({"id": "r3"}))
        client.set(modelstore.retried_key("r2"), 1)  # r2 was handed over once already
        assert requeue_lost(client, now, own="me") == 1
        assert client.lrange(modelstore.PREDICT_QUEUE, 0, -1) == [first]
        reply, _ = predictwire.decode(client.lpop(modelstore.reply_key("r2")))
        assert reply["status"] == 503 and reply["code"] == "predictor_lost"
        assert client.llen(modelstore.processing_key("alive")) == 1  # a live predictor's is its own
        assert client.zrange(modelstore.PREDICTORS_KEY, 0, -1) == [b"alive"]
    finally:
        server.stop()
