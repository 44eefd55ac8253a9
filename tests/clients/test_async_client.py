"""The async client against the real service, for what it gained by becoming the sync client's
source: health, job types, forests (upload, get, image), solve_forest with its plot, batched and
plotted predictions, and the model registry. (Its jobs are in test_client.py.)"""

from __future__ import annotations

import asyncio
import io
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import TypeVar

import pytest
from PIL import Image

from clients import APIError, AsyncClient
from clients.forests import AsyncForestSolution
from clients.trajectories import Prediction
from tests.stack import Stack

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
Result = TypeVar("Result")


def run_with_client(stack: Stack, use: Callable[[AsyncClient], Awaitable[Result]]) -> Result:
    async def main() -> Result:
        async with AsyncClient(stack.url, poll_interval=0.05) as api:
            return await use(api)

    return asyncio.run(main())


async def once_the_predictor_is_up(call: Callable[[], Awaitable[Result]]) -> Result:
    """The stack's predictor process starts after the API: retry its 503 no_predictors up to 60 s."""
    deadline = time.monotonic() + 60
    while True:
        try:
            return await call()
        except APIError as error:
            if error.code != "no_predictors" or time.monotonic() > deadline:
                raise
        await asyncio.sleep(0.25)


def walking_scene(agents: int, shift: float) -> dict[str, list[list[float]]]:
    """Agents at constant velocity, agent i starting at (i + shift, 0) and moving (0.3, 0.02 i)."""
    return {f"p{i}": [[i + shift + 0.3 * t, 0.02 * i * t] for t in range(8)] for i in range(agents)}


def test_async_health_and_job_types(stack: Stack) -> None:
    async def use(api: AsyncClient) -> tuple[dict, list[dict]]:
        return await api.health(), await api.job_types()

    health, job_types = run_with_client(stack, use)
    assert health["status"] == "ok"
    assert {"matrix.solve", "forest.solve", "trajectory.train"} <= {entry["name"] for entry in job_types}


def test_async_forests_upload_get_and_image(stack: Stack, tmp_path: Path) -> None:
    picture = tmp_path / "forest.png"
    Image.new("L", (64, 48), 0).save(picture)

    async def use(api: AsyncClient) -> None:
        preset, trees, image = await asyncio.gather(
            api.forests.upload(preset="F2"),
            api.forests.upload(trees=[[0.1, 0.2], [-0.5, 0.5]], name="two trees"),
            api.forests.upload(picture, trees_total=500),
        )
        assert preset.preset == "F2"
        assert trees.tree_count == 2 and trees.name == "two trees"
        assert image.kind == "image" and image.trees_total == 500
        assert (await api.forests.get(trees.id)) == trees
        rendering = await api.forests.image(preset.id)
        assert Image.open(io.BytesIO(rendering)).size == (480, 480)
        with pytest.raises(ValueError, match="exactly one"):
            await api.forests.upload(preset="F1", trees=[[0.0, 0.0]])

    run_with_client(stack, use)


def test_async_solve_forest_and_save_its_plot(stack: Stack, tmp_path: Path) -> None:
    async def use(api: AsyncClient) -> tuple[AsyncForestSolution, Path]:
        forest = await api.forests.upload(preset="F1")
        # Ten games of DeepFP take seconds where DLP takes 40 s or more: the client is under test here.
        tiny = {"games": 10, "evaluate_every": 0, "evaluation_samples": 100}
        solution = await api.solve_forest(forest, deepfp=tiny, timeout=240, seed=1)
        return solution, await solution.save_plot(tmp_path / "strategy.png")

    solution, plot = run_with_client(stack, use)
    assert isinstance(solution, AsyncForestSolution) and solution.algorithm == "deepfp"
    assert solution.games == 10 and len(solution.defender.samples) == 1000
    assert plot.read_bytes().startswith(PNG_SIGNATURE)
    assert Image.open(plot).size == (720, 720)


def test_async_predictions_batched_single_and_plotted(stack: Stack) -> None:
    scenes = [walking_scene(3, shift) for shift in (0.0, 10.0, 20.0)]

    async def use(api: AsyncClient) -> tuple[Prediction, Prediction, bytes]:
        batched = await once_the_predictor_is_up(lambda: api.predict_many(scenes, model="cvm", horizon=4))
        single, plot = await asyncio.gather(
            api.predict(scenes[1], model="cvm", horizon=4), api.predict(scenes[1], model="cvm", plot=True)
        )
        return batched, single, plot

    batched, single, plot = run_with_client(stack, use)
    assert batched.scenes is not None and len(batched.scenes) == 3
    for shift, scene in zip((0.0, 10.0, 20.0), batched.scenes, strict=True):
        for index, agent in enumerate(scene.agents):
            expected = [(index + shift + 0.3 * t, 0.02 * index * t) for t in range(8, 12)]
            assert agent.id == f"p{index}"
            flat, expected_flat = [*sum(agent.predicted, ())], [*sum(expected, ())]
            assert flat == pytest.approx(expected_flat, abs=1e-4)
    assert single.positions == {agent.id: agent.predicted for agent in batched.scenes[1].agents}
    assert plot.startswith(PNG_SIGNATURE)


def test_async_models_list_and_get(stack: Stack) -> None:
    async def use(api: AsyncClient) -> None:
        listing = await api.models.list()
        assert {"fqa-eth-ucy", "fqa-ngsim"} <= {model.name for model in listing}
        ngsim = await api.models.get("fqa-ngsim")
        assert ngsim.dataset == "fqa_ngsim" and ngsim.unit == "ft"
        with pytest.raises(APIError) as missing:
            await api.models.get("no-such-model")
        assert missing.value.status == 404

    run_with_client(stack, use)
