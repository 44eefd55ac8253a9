"""Keep a predictor process (`python -m workers.predictor`) running beside a Celery worker."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading

log = logging.getLogger(__name__)


class PredictorSupervisor:
    """Starts the predictor and restarts it if it exits (backing off after 5 restarts a minute)."""

    def __init__(self) -> None:
        self.process: subprocess.Popen[bytes] | None = None
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="predictor-supervisor", daemon=True)

    def _spawn(self) -> subprocess.Popen[bytes]:
        # The predictor exits by itself when this process dies (it watches its parent pid).
        return subprocess.Popen([sys.executable, "-m", "workers.predictor", "--parent", str(os.getpid())])

    def start(self) -> PredictorSupervisor:
        self.process = self._spawn()
        self._thread.start()
        return self

    def _watch(self) -> None:
        import time

        restarts: list[float] = []
        while not self._stopping.wait(1.0):
            if self.process is None or self.process.poll() is None:
                continue
            restarts = [t for t in restarts if time.monotonic() - t < 60] + [time.monotonic()]
            if len(restarts) > 5:  # crashing in a loop: back off, but never give up on it
                log.error("the predictor keeps exiting; next restart in 30 s")
                if self._stopping.wait(30.0):
                    return
            log.warning("predictor exited with %s; restarting it", self.process.returncode)
            self.process = self._spawn()

    def stop(self, timeout_s: float = 10.0) -> None:
        self._stopping.set()
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
