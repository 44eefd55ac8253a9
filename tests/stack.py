"""Real processes for tests: an embedded Redis, Celery worker processes and a uvicorn API server.

Nothing is mocked: tests talk HTTP to a real server that queues on a real Redis, and real worker
processes run the jobs. Each `Stack` owns its processes and can kill or restart any of them.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import redis

from cli.embedded import EmbeddedRedis, api_command, free_port, stop_process, worker_command

ROOT = Path(__file__).resolve().parents[1]


class Stack:
    def __init__(
        self,
        data_dir: Path,
        env: dict[str, str] | None = None,
        concurrency: int = 2,
        redis_acl: str | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.redis = EmbeddedRedis(data_dir, acl=redis_acl)  # acl: as compose's Redis users file
        self.api_port = free_port()
        self.concurrency = concurrency
        self.env = {
            **os.environ,
            "INTERPLAY_REDIS_URL": self.redis.url,
            "INTERPLAY_DEBUG_JOBS": "1",
            "INTERPLAY_LOG_FORMAT": "json",
            "INTERPLAY_LOG_LEVEL": "WARNING",
            "PYTHONPATH": str(ROOT),
            "INTERPLAY_CACHE_DIR": str(data_dir / "cache"),
            **(env or {}),
        }
        self.workers: list[subprocess.Popen[bytes]] = []
        self.api: subprocess.Popen[bytes] | None = None
        self.log_dir = data_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def redis_client(self) -> redis.Redis:
        return redis.Redis.from_url(self.redis.url)

    def _spawn(self, command: list[str], name: str) -> subprocess.Popen[bytes]:
        log = open(self.log_dir / f"{name}-{time.time_ns()}.log", "wb")  # noqa: SIM115 - lives with the process
        # its own process group: a fast stop kills the worker with its pool and predictor at once
        return subprocess.Popen(
            command, env=self.env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )

    def start(self, workers: int = 1, commands: list[list[str]] | None = None) -> Stack:
        """Redis, the API and `workers` workers (or one per command line of `commands`), ready."""
        _LIVE.add(self)
        self.redis.start()
        self.start_api()
        for command in commands if commands is not None else [None] * workers:
            self.start_worker(command)
        self.wait_ready()
        return self

    def start_api(self) -> None:
        self.api = self._spawn(api_command("127.0.0.1", self.api_port), "api")
        self._wait_http("/v1/health")

    def stop_api(self) -> None:
        stop_process(self.api)
        self.api = None

    def start_worker(self, command: list[str] | None = None) -> subprocess.Popen[bytes]:
        """A worker by `interplay worker` (or by the given command line, e.g. plain `celery`)."""
        process = self._spawn(command or worker_command(self.concurrency), "worker")
        self.workers.append(process)
        return process

    def wait_ready(self, timeout_s: float = 60) -> None:
        self._wait_http("/v1/ready", timeout_s)

    def _wait_http(self, path: str, timeout_s: float = 60) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + path, timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"{self.url}{path} not OK after {timeout_s} s; logs in {self.log_dir}")

    def stop(self, warm: bool = False) -> None:
        """Everything down. A worker's warm shutdown (SIGTERM: finish, ack, join the pool) takes 3-4 s
        even when idle, and only tests of shutdown need it (`warm=True`): by default each process
        group is killed, which is what a crash does and what the fault drills already survive."""
        if warm:
            self.stop_api()
            for process in self.workers:
                stop_process(process, timeout_s=10)
            self.redis.stop()
        else:
            for process in [self.api, *self.workers]:
                kill_group(process)
            self.api = None
            if self.redis.process is not None and self.redis.process.poll() is None:
                self.redis.process.kill()
                self.redis.process.wait()
        self.workers.clear()
        _LIVE.discard(self)


def kill_group(process: subprocess.Popen[bytes] | None) -> None:
    """SIGKILL to the process's group (its children too, even when it has exited itself), then reap it."""
    if process is None:
        return
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()


_LIVE: set[Stack] = set()
"""stacks started and not stopped: killed at exit, so a pytest that dies skipping its teardown (an
xdist worker's crash, a timeout's os._exit aside) leaves no API or worker behind in sessions of their own"""


@atexit.register
def _kill_the_rest() -> None:
    for stack in list(_LIVE):
        stack.stop()


def worker_children(worker: subprocess.Popen[bytes]) -> list[int]:
    """PIDs of a Celery worker's pool processes (its direct children)."""
    path = Path(f"/proc/{worker.pid}/task/{worker.pid}/children")
    return [int(pid) for pid in path.read_text().split()] if path.exists() else []


def run_python(args: list[str], env: dict[str, str], timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
