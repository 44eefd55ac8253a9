"""/v1/predictions: trajectory prediction, answered synchronously by a predictor process."""

from __future__ import annotations

import asyncio
import uuid
from itertools import chain
from typing import Annotated, Any, Literal, cast

import numpy as np
import redis.asyncio as aioredis
from fastapi import APIRouter, Query, Request, Response

from core import modelstore, predictwire
from core.gcpause import gc_paused
from schemas.problems import FieldError
from schemas.trajectories import ModelInfo, PredictionComparisonRequest, PredictionRequest, PredictionResponse
from service import fastjson, metrics
from service.deps import JsonBody, OwnerDep, PredictionRedisDep, SettingsDep, StoreDep
from service.fastjson import FastJSONRoute
from service.problems import ProblemError, problem_responses, store_unavailable
from service.routes.models import find_model

router = APIRouter(prefix="/v1/predictions", tags=["predictions"], route_class=FastJSONRoute)
PREDICTOR_WINDOW_S = modelstore.PREDICTOR_STALE_S


@router.post(
    "",
    operation_id="predictions-create",
    response_model=PredictionResponse,
    dependencies=[JsonBody],
    responses={
        200: {
            "content": {
                "image/png": {"schema": {"type": "string", "format": "binary"}},
                "image/svg+xml": {"schema": {"type": "string"}},
            },
            "description": "Predicted positions (JSON), or with ?plot=1 a picture (PNG, or SVG with "
            "format=svg).",
        },
        **problem_responses(400, 401, 413, 415, 422, 503),
    },
)
async def predict(
    request: Request,
    body: PredictionRequest,
    store: StoreDep,
    prediction_redis: PredictionRedisDep,
    settings: SettingsDep,
    owner: OwnerDep,
    plot: Annotated[
        bool, Query(description="Answer with a picture of observed and predicted paths.")
    ] = False,
    format: Annotated[Literal["png", "svg"], Query(description="The picture's format, with plot.")] = "png",
) -> PredictionResponse | Response:
    """Each agent's next `horizon` positions from a scene's observed positions (or many scenes at once)."""
    fastjson.freeze_validated(request)  # a big batch: ~1M acyclic objects the collector would walk
    with gc_paused():
        positions, finite = _positions(body)
        problems = body.problems(finite=finite)
    if problems:
        errors = [FieldError(pointer=pointer, message=message) for pointer, message in problems]
        summary = "; ".join(f"{e.pointer}: {e.message}" for e in errors[:5])
        raise ProblemError(422, f"the scene is invalid: {summary}", code="invalid_scene", errors=errors)
    info = None if body.model == "cvm" else await find_model(store.redis, body.model, owner)
    if body.model != "cvm" and (info is None or info.kind == "forest_policy"):
        raise ProblemError(
            422,
            f"unknown model {body.model!r}; GET /v1/models lists them"
            if info is None
            else f"{body.model!r} is a forest policy, not a trajectory model",
            code="unknown_model",
            errors=[
                FieldError(pointer="/model", message="not a registered model name (of a trajectory model)")
            ],
        )
    if body.decisions and not _decides(info):
        kind = "the constant-velocity model" if info is None else f"a {info.kind} model"
        raise ProblemError(
            422,
            f"{body.model!r} is {kind} and makes no fuzzy decisions: ask an FQA model with decisions "
            "and interactions (not NoDec, NoIntr or inert)",
            code="no_decisions",
            errors=[FieldError(pointer="/decisions", message="only FQA models make decisions")],
        )
    raw = await _ask_predictor(
        prediction_redis, body, owner, positions, settings.prediction_timeout_s, settings.prediction_backlog
    )
    with gc_paused():
        reply, values = predictwire.decode(raw)
        if reply["status"] != 200:
            raise ProblemError(reply["status"], reply["detail"], code=reply.get("code"))
        agents = sum(len(scene.agents) for scene in body.all_scenes())
        metrics.REGISTRY.prediction(float(reply["elapsed_ms"]) / 1000, len(body.all_scenes()))
        predicted = values[: agents * body.horizon * 2].reshape(agents, body.horizon, 2)
        if plot:
            return _plot(body, predicted, reply.get("unit", ""), format)
        # Plain dicts with numpy rows straight to JSON: building pydantic objects for every point of a
        # 1000-scene batch and re-validating them as the response model cost more than the model.
        content = _content(body, reply, predicted)
        if body.decisions:
            decided = _decisions(body, int(reply["decisions"]), values[agents * body.horizon * 2 :])
            if body.scene is not None:
                content["decisions"] = decided[0]
            else:
                for scene, pairs in zip(content["scenes"], decided, strict=True):
                    scene["decisions"] = pairs
        return Response(
            fastjson.dumps(content),
            media_type="application/json",
            background=fastjson.free_after_sending(request, body, content),
        )


@router.post(
    "/compare",
    operation_id="predictions-compare",
    dependencies=[JsonBody],
    response_class=Response,
    responses={
        200: {
            "content": {
                "image/png": {"schema": {"type": "string", "format": "binary"}},
                "image/svg+xml": {"schema": {"type": "string"}},
            },
            "description": "One picture of the scene: observed paths, the ground truth when given, "
            "each model's prediction in its own colour, a legend and a scale bar.",
        },
        **problem_responses(400, 401, 413, 415, 422, 503),
    },
)
async def compare(
    body: PredictionComparisonRequest,
    store: StoreDep,
    prediction_redis: PredictionRedisDep,
    settings: SettingsDep,
    owner: OwnerDep,
    format: Annotated[Literal["png", "svg"], Query(description="The picture's format.")] = "png",
) -> Response:
    """Several models' predictions of one scene side by side, as one PNG (or SVG)."""
    from media.render import comparison_svg, render_comparison

    problems = body.problems()
    if problems:
        errors = [FieldError(pointer=pointer, message=message) for pointer, message in problems]
        summary = "; ".join(f"{e.pointer}: {e.message}" for e in errors[:5])
        raise ProblemError(422, f"the comparison is invalid: {summary}", code="invalid_scene", errors=errors)
    units = {}
    for index, name in enumerate(body.models):
        info = None if name == "cvm" else await find_model(store.redis, name, owner)
        if name != "cvm" and (info is None or info.kind == "forest_policy"):
            raise ProblemError(
                422,
                f"unknown model {name!r}; GET /v1/models lists the trajectory models",
                code="unknown_model",
                errors=[FieldError(pointer=f"/models/{index}", message="not a trajectory model's name")],
            )
        if info is not None:  # cvm predicts in whatever unit the scene is
            units[name] = info.unit
    if len(set(units.values())) > 1:
        raise ProblemError(
            422,
            f"the models predict in different units ({units}): compare models of one unit",
            code="mixed_units",
            errors=[FieldError(pointer="/models", message="models of one unit")],
        )
    request = PredictionRequest(model=body.models[0], scene=body.scene, horizon=body.horizon)
    positions, _ = _positions(request)
    asked = [
        _ask_predictor(
            prediction_redis,
            request.model_copy(update={"model": name}),
            owner,
            positions,
            settings.prediction_timeout_s,
            settings.prediction_backlog,
        )
        for name in body.models
    ]
    predictions: dict[str, list] = {}
    for name, raw in zip(body.models, await asyncio.gather(*asked), strict=True):
        reply, values = predictwire.decode(raw)
        if reply["status"] != 200:
            raise ProblemError(reply["status"], f"{name}: {reply['detail']}", code=reply.get("code"))
        predictions[name] = values.reshape(len(body.scene.agents), body.horizon, 2).tolist()
    truth = body.truth
    futures = None if truth is None else [truth.get(agent.id, []) for agent in body.scene.agents]
    unit = next((unit for unit in units.values() if unit), "")
    title = f"{len(body.scene.agents)} agents, {body.horizon} steps predicted by {len(body.models)} models"
    observed = [agent.positions for agent in body.scene.agents]
    if format == "svg":
        return Response(
            comparison_svg(observed, futures, predictions, title, unit), media_type="image/svg+xml"
        )
    return Response(render_comparison(observed, futures, predictions, title, unit), media_type="image/png")


UNSEEN = (np.nan, np.nan)


def _positions(body: PredictionRequest) -> tuple[np.ndarray, bool]:
    """Every agent's observed positions, scene after scene, as one float64 array [points, 2] (NaN
    where null), as the predictor takes them; and whether every observed value is finite, so that
    `problems()` need not scan them in Python again. One `np.fromiter` over all points: ~2.5x faster
    than `np.array` of the nested lists (measured)."""
    # [x, y] points, or None where unseen (which np.fromiter refuses)
    paths: list[list[Any]] = [agent.positions for scene in body.all_scenes() for agent in scene.agents]
    points = sum(len(path) for path in paths)
    unseen = np.zeros(points, dtype=bool)
    try:  # no nulls, the common case: not even looked for (that scan alone was ~4 ms a batch)
        values = np.fromiter(chain.from_iterable(chain.from_iterable(paths)), np.float64, 2 * points)
    except TypeError:  # a null: mark and fill those agents' unseen steps
        start = 0
        for index, path in enumerate(paths):
            if None in path:
                unseen[start + np.flatnonzero([point is None for point in path])] = True
                paths[index] = [UNSEEN if point is None else point for point in path]
            start += len(path)
        values = np.fromiter(chain.from_iterable(chain.from_iterable(paths)), np.float64, 2 * points)
    positions = values.reshape(points, 2)
    return positions, bool(np.isfinite(positions[~unseen]).all())


def _predicted(body: PredictionRequest, predicted: np.ndarray) -> list[list[dict]]:
    """Per scene, each agent's id with its predicted rows (a view of `predicted`, [Σ agents, H, 2])."""
    rows = iter(list(predicted))  # the views made in one C loop
    return [
        [{"id": agent.id, "predicted": next(rows)} for agent in scene.agents] for scene in body.all_scenes()
    ]


def _content(body: PredictionRequest, reply: dict, predicted: np.ndarray) -> dict:
    scenes = _predicted(body, predicted)
    single = body.scene is not None
    return {
        "model": body.model,
        "horizon": body.horizon,
        "agents": scenes[0] if single else None,
        "scenes": None if single else [{"agents": agents} for agents in scenes],
        "unit": reply.get("unit", ""),
        "elapsed_ms": reply["elapsed_ms"],
    }


def _decides(info: ModelInfo | None) -> bool:
    """Whether a registered model makes fuzzy decisions (FQA, not NoDec, NoIntr or inert)."""
    if info is None or info.kind != "fqa":
        return False
    config = info.config
    return bool(
        config.get("use_decisions", True)
        and config.get("interactions", True)
        and not config.get("inert", False)
    )


def _decisions(body: PredictionRequest, count: int, values: np.ndarray) -> list[list[dict]]:
    """Per scene, the ordered pairs with a counted step and their decisions per rollout step
    (`values`: each scene's [N, N, T, K] after the predictions, NaN where a message did not count)."""
    out, start = [], 0
    for scene in body.all_scenes():
        agents, steps = len(scene.agents), len(scene.agents[0].positions) - 1 + body.horizon
        size = agents * agents * steps * count
        made = values[start : start + size].reshape(agents, agents, steps, count)
        start += size
        counted = ~np.isnan(made[..., 0])  # [N, N, T]
        ids = [agent.id for agent in scene.agents]
        pairs = []
        for sender, receiver in zip(*np.nonzero(counted.any(axis=-1)), strict=True):
            rows = made[sender, receiver].tolist()
            kept = counted[sender, receiver].tolist()
            pairs.append(
                {
                    "sender": ids[sender],
                    "receiver": ids[receiver],
                    "decisions": [row if keep else None for row, keep in zip(rows, kept, strict=True)],
                }
            )
        out.append(pairs)
    return out


def _plot(body: PredictionRequest, predicted: np.ndarray, unit: str, format: str) -> Response:
    from media.render import render_trajectories, trajectories_svg

    first = body.all_scenes()[0]
    observed = [agent.positions for agent in first.agents]
    draw, media = (
        (trajectories_svg, "image/svg+xml") if format == "svg" else (render_trajectories, "image/png")
    )
    title = f"{body.model}: {len(first.agents)} agents, {body.horizon} steps predicted"
    return Response(draw(observed, predicted[: len(first.agents)].tolist(), title, unit), media_type=media)


async def _ask_predictor(
    client: aioredis.Redis,
    body: PredictionRequest,
    owner: str,
    positions: np.ndarray,
    timeout_s: float,
    backlog: int = 200,
) -> bytes:
    """Push the request for any predictor and wait for its answer on a private reply list (both
    `core.predictwire` messages: the positions and the predictions travel as float64 bytes). With
    `backlog` requests already waiting, refuse at once: it would only wait out its timeout."""
    request_id = uuid.uuid4().hex
    request = {
        "id": request_id,
        "model": body.model,
        "owner": owner,
        "horizon": body.horizon,
        "timeout_s": timeout_s,
        "shapes": [[len(scene.agents), len(scene.agents[0].positions)] for scene in body.all_scenes()],
    }
    if body.decisions:
        request["decisions"] = True
    try:
        seconds, microseconds = await client.time()  # the shared clock (machines' clocks may differ)
        now = seconds + microseconds / 1e6
        request["deadline"] = now + timeout_s
        async with client.pipeline(transaction=False) as pipe:
            pipe.zcount(modelstore.PREDICTORS_KEY, now - PREDICTOR_WINDOW_S, "+inf")
            pipe.llen(modelstore.PREDICT_QUEUE)
            alive, waiting = await pipe.execute()
        if alive and waiting >= backlog:
            raise ProblemError(
                503,
                f"{waiting} prediction requests are waiting for the predictors already; try again shortly",
                code="prediction_backlog",
                headers={"Retry-After": "1"},
            )
        if not alive:
            raise ProblemError(
                503,
                "no predictor is running (each `interplay worker` starts one; or run `interplay predictor`)",
                code="no_predictors",
                headers={"Retry-After": "5"},
            )
        await client.rpush(modelstore.PREDICT_QUEUE, predictwire.encode(request, positions))
        item = cast(
            "tuple[bytes, bytes] | None",
            await client.blpop([modelstore.reply_key(request_id)], timeout=timeout_s),
        )
    except ProblemError:
        raise
    except Exception as error:
        raise store_unavailable("the prediction queue", error) from error
    if item is None:
        raise ProblemError(
            503,
            f"no predictor answered within {timeout_s:g} s; the predictors are busy or down",
            code="prediction_timeout",
            headers={"Retry-After": "5"},
        )
    return item[1]
