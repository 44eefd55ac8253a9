"""Prediction latency through HTTP: a 20-agent ETH-UCY-like scene, and 1000 scenes batched vs one by one.

Starts a real stack (embedded Valkey, the API, one worker with its predictor), then
- times `POST /v1/predictions` for one 20-agent scene (8 observed steps, horizon 12) over a
  keep-alive connection: median and p90 of `--repeats` calls, and the model's own share;
- predicts `--scenes` scenes (20 agents, or `--real` ETH-UCY test windows) one request each, then all
  in one `scenes` request,
  and prints the per-scene ratio (the batched call: the median of `--batch-repeats`);
- for a learned model, its pair-step compute bound measured in isolation (the model's forward on
  dense 32-agent scenes in this process, one thread, no I/O) beside what the batched call achieved.
Usage: python bench/predictions.py [--model fqa-eth-ucy] [--repeats 200] [--scenes 1000] [--real]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from clients.trajectories import json_request  # noqa: E402
from tests.stack import Stack  # noqa: E402
from workers.folders import use_settings_folders  # noqa: E402


def scene(generator: np.random.Generator, agents: int, steps: int = 8) -> dict:
    start = generator.uniform(-5, 5, size=(agents, 1, 2))
    velocity = generator.normal(scale=0.4, size=(agents, 1, 2))
    paths = start + velocity * np.arange(steps)[None, :, None]
    return {"agents": [{"id": str(i), "positions": paths[i].round(3).tolist()} for i in range(agents)]}


def real_scenes(count: int, generator: np.random.Generator) -> list[dict]:
    """`count` observed windows (8 steps, metres) drawn from the five ETH-UCY test folds."""
    from engine.trajectories.data import ETH_UCY_FOLDS, load_dataset

    windows = [w for fold in ETH_UCY_FOLDS for w in load_dataset("eth_ucy", "test", fold).scenes]
    picked = generator.choice(len(windows), size=count, replace=False)
    scale = load_dataset("eth_ucy", "test", "eth").scale
    return [
        {
            "agents": [
                {"id": str(i), "positions": (windows[k].positions[i, :8] * scale).round(3).tolist()}
                for i in range(windows[k].agents)
            ]
        }
        for k in picked
    ]


STEPS = 8 - 1 + 12
"""rollout steps of a prediction: 8 observed, horizon 12"""


def pair_steps(turns: int, agent_counts: list[int]) -> int:
    """Agent-pair steps a request of scenes with these agent counts costs the model (each of its
    rotations is a rollout)."""
    return turns * sum(count**2 for count in agent_counts) * STEPS


def pair_step_bound(model_name: str, repeats: int = 5) -> tuple[float, int, int]:
    """(seconds per agent-pair step, agents per scene, the model's rotations) of the model's own
    forward in isolation, at
    its fastest over scene sizes: dense scenes (every agent within a few metres, so every edge is
    live) in chunks of the predictor's pair budget, one thread, no I/O, best of `repeats`."""
    import torch

    from engine.trajectories.batch import PAIR_BUDGET, collate
    from engine.trajectories.checkpoints import load_checkpoint
    from engine.trajectories.data import Scene

    torch.set_num_threads(1)
    model, meta = load_checkpoint(ROOT / "models" / f"{model_name}.pt")
    model.eval()
    turns = int(getattr(model.config, "rotations", 1))
    generator = np.random.default_rng(1)
    window, scale = 8 + 12, float(meta.get("scale", 1.0))
    results = []
    for agents in (8, 16, 32):
        per_chunk = max(1, PAIR_BUDGET // turns // agents**2)  # as predict_scenes chunks
        batch = collate(
            [
                Scene(
                    np.asarray(
                        [a["positions"] for a in scene(generator, agents, window)["agents"]], np.float32
                    )
                    / scale,
                    np.ones((agents, window), bool),
                )
                for _ in range(per_chunk)
            ]
        )
        best = float("inf")
        with torch.inference_mode():
            for _ in range(repeats):
                started = time.perf_counter()
                model(batch, teacher_steps=8, total_steps=STEPS)
                best = min(best, time.perf_counter() - started)
        results.append((best / pair_steps(turns, [agents] * per_chunk), agents))
    seconds, agents = min(results)
    return seconds, agents, turns


def main() -> None:
    use_settings_folders()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="fqa-eth-ucy")
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--scenes", type=int, default=1000)
    parser.add_argument("--real", action="store_true", help="batch real ETH-UCY test windows (2–50+ agents)")
    parser.add_argument("--batch-repeats", type=int, default=3, help="batched calls (their median)")
    parser.add_argument(
        "--stdlib-json", action="store_true", help="encode bodies with json.dumps (httpx's json=) instead"
    )
    args = parser.parse_args()

    def post(http: httpx.Client, body: dict) -> httpx.Response:
        """As the client library sends it (pydantic-core's JSON), or with the stdlib's encoder."""
        if args.stdlib_json:
            return http.post("/v1/predictions", json=body)
        return http.post("/v1/predictions", **json_request(body))

    stack = Stack(Path(tempfile.mkdtemp()), {"INTERPLAY_LOG_LEVEL": "ERROR"}).start()
    try:
        generator = np.random.default_rng(0)
        with httpx.Client(base_url=stack.url, timeout=120) as http:
            body = {"model": args.model, "scene": scene(generator, 20), "horizon": 12}
            deadline = time.monotonic() + 90
            while post(http, body).status_code == 503 and time.monotonic() < deadline:
                time.sleep(0.25)  # the predictor is still starting
            for _ in range(20):
                post(http, body)  # warm up
            wall, model = [], []
            for _ in range(args.repeats):
                started = time.perf_counter()
                response = post(http, body)
                wall.append((time.perf_counter() - started) * 1000)
                model.append(response.json()["elapsed_ms"])
            wall.sort()
            print(f"## {args.model}: one 20-agent scene, 8 observed steps, horizon 12 ({args.repeats} calls)")
            print(
                f"median {statistics.median(wall):.2f} ms, p90 {wall[int(0.9 * len(wall))]:.2f} ms "
                f"(model alone: median {statistics.median(model):.2f} ms)"
            )
            scenes = (
                real_scenes(args.scenes, generator)
                if args.real
                else [scene(generator, 20) for _ in range(args.scenes)]
            )
            started = time.perf_counter()
            for item in scenes:
                assert post(http, {"model": args.model, "scene": item}).status_code == 200
            one_by_one = time.perf_counter() - started
            times = []
            for _ in range(args.batch_repeats):  # the first big call of fresh processes is the slowest
                started = time.perf_counter()
                response = post(http, {"model": args.model, "scenes": scenes})
                times.append(time.perf_counter() - started)
                assert response.status_code == 200, response.text
            batched = statistics.median(times)
            print(
                f"## {args.scenes} {'ETH-UCY test windows' if args.real else '20-agent scenes'}: "
                f"one by one {one_by_one * 1000 / args.scenes:.2f} ms/scene, "
                f"batched {batched * 1000 / args.scenes:.3f} ms/scene, median of {len(times)} "
                f"({', '.join(f'{t * 1000:.0f}' for t in times)} ms) ({one_by_one / batched:.1f}× faster; "
                f"model alone {response.json()['elapsed_ms']:.0f} ms)"
            )
            if args.model != "cvm":
                counts = [len(item["agents"]) for item in scenes]
                bound, agents, turns = pair_step_bound(args.model)
                achieved = batched / pair_steps(turns, counts)
                print(
                    f"## pair steps: {pair_steps(turns, counts):,} in the batch; bound in isolation "
                    f"{bound * 1e9:.0f} ns per pair step ({agents}-agent scenes), the batched call "
                    f"{achieved * 1e9:.0f} ns "
                    f"({achieved / bound:.2f}× the bound)"
                )
    finally:
        stack.stop()


if __name__ == "__main__":
    main()
