"""Trajectory prediction over HTTP: POST /v1/predictions through a real predictor process, the model
registry, bad scenes, and `trajectory.train` / `trajectory.evaluate` jobs end to end."""

from __future__ import annotations

import re
import time

import httpx
import numpy as np
import pytest

from clients import Client
from schemas.trajectories import PredictionRequest
from service.routes.predictions import _positions
from tests.service.test_bad_input import assert_problem
from tests.stack import Stack

SHIPPED = ["fqa-eth-ucy", "fqa-eth-ucy-eth", "fqa-eth-ucy-hotel", "fqa-eth-ucy-univ", "fqa-eth-ucy-zara1"]
SHIPPED += ["fqa-eth-ucy-zara2", "fqa-ngsim"]


def walking_scene(agents: int = 20, steps: int = 8) -> dict:
    """Agents on straight lines at constant speed, one of them unseen at the first two steps."""
    rows = []
    for index in range(agents):
        start, velocity = np.array([index * 1.0, 0.0]), np.array([0.3, 0.02 * index])
        positions = [(start + velocity * t).round(6).tolist() for t in range(steps)]
        if index == 0:
            positions[0] = positions[1] = None
        rows.append({"id": f"p{index}", "positions": positions})
    return {"agents": rows}


def predict(stack: Stack, body: dict, **params: str) -> httpx.Response:
    """POST a prediction, waiting (up to 60 s) for the stack's predictor to come up."""
    deadline = time.monotonic() + 60
    while True:
        response = httpx.post(f"{stack.url}/v1/predictions", json=body, params=params, timeout=30)
        waiting = response.status_code == 503 and response.json()["code"] == "no_predictors"
        if not waiting or time.monotonic() > deadline:
            return response
        time.sleep(0.25)


def test_constant_velocity_predictions_extrapolate_every_agent_exactly(stack: Stack):
    response = predict(stack, {"model": "cvm", "scene": walking_scene(), "horizon": 12})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["model"] == "cvm" and body["horizon"] == 12
    agents = {agent["id"]: np.array(agent["predicted"]) for agent in body["agents"]}
    assert len(agents) == 20
    for index in range(20):
        expected = np.array([[index + 0.3 * t, 0.02 * index * t] for t in range(8, 20)])
        assert agents[f"p{index}"].shape == (12, 2)
        assert np.allclose(agents[f"p{index}"], expected, atol=1e-4)


def test_a_big_batch_through_the_client_stays_exact_and_in_order(client: Client, stack: Stack):
    """400 scenes (~0.6 MB, so over the big-body size) through the client library, the API and the
    predictor's numpy-to-JSON answer: constant velocity must extrapolate every agent of every scene
    exactly, in order. (That big bodies are paused and frozen is checked in test_fastjson.py.)"""
    from service.fastjson import BIG_BODY_BYTES

    scenes = [walking_scene(20) for _ in range(400)]
    for number, scene in enumerate(scenes):  # each scene shifted, so a mix-up between scenes shows
        for agent in scene["agents"]:
            agent["positions"] = [None if p is None else [p[0] + number, p[1]] for p in agent["positions"]]
    assert len(httpx.Request("POST", "/", json={"scenes": scenes}).content) > BIG_BODY_BYTES
    predict(stack, {"model": "cvm", "scene": walking_scene(2)})  # the predictor is up
    answer = client.predict_many(scenes, model="cvm", horizon=12)
    assert answer.scenes is not None and len(answer.scenes) == 400
    for number, scene in enumerate(answer.scenes):
        for index, agent in enumerate(scene.agents):
            expected = [[number + index + 0.3 * t, 0.02 * index * t] for t in range(8, 20)]
            assert agent.id == f"p{index}"
            assert np.allclose(agent.predicted, expected, atol=1e-4)


def test_models_lists_every_shipped_model_with_its_metrics(stack: Stack):
    listing = httpx.get(f"{stack.url}/v1/models").json()["data"]
    shipped = {model["name"]: model for model in listing if model["source"] == "shipped"}
    assert set(SHIPPED) <= set(shipped)
    for name in SHIPPED:
        assert shipped[name]["kind"] == "fqa"
        assert shipped[name]["parameters"] == 28_256
    assert shipped["fqa-eth-ucy-zara1"]["fold"] == "zara1"
    assert shipped["fqa-eth-ucy-zara1"]["metrics"]["test"]["ade"] > 0
    one = httpx.get(f"{stack.url}/v1/models/fqa-ngsim").json()
    assert one["dataset"] == "fqa_ngsim" and one["unit"] == "ft"
    assert_problem(httpx.get(f"{stack.url}/v1/models/no-such-model"), 404)


def test_a_shipped_model_predicts_single_and_batched_scenes_alike(stack: Stack):
    scene = walking_scene()
    single = predict(stack, {"model": "fqa-eth-ucy", "scene": scene, "horizon": 12})
    assert single.status_code == 200, single.text
    lone = {"agents": [{"id": "alone", "positions": [[0, 0], [0.4, 0.1], [0.8, 0.2]]}]}
    batched = predict(stack, {"model": "fqa-eth-ucy", "scenes": [lone, scene, lone], "horizon": 12})
    assert batched.status_code == 200, batched.text
    scenes = batched.json()["scenes"]
    assert [len(s["agents"]) for s in scenes] == [1, 20, 1]
    first = np.array([a["predicted"] for a in single.json()["agents"]])
    again = np.array([a["predicted"] for a in scenes[1]["agents"]])
    assert first.shape == (20, 12, 2) and np.isfinite(first).all()
    assert np.allclose(first, again, atol=1e-4)  # batching with other scenes changes nothing
    assert single.json()["unit"] == "m"
    # pedestrians walking straight keep going roughly straight: within 1 m of the line after 4.8 s
    truth = np.array([[[i + 0.3 * t, 0.02 * i * t] for t in range(8, 20)] for i in range(20)])
    assert np.abs(first - truth).max() < 1.0


def test_decisions_are_fqas_own_for_each_counted_pair_and_step(stack: Stack):
    """`decisions: true` returns what FQA.rollout_decisions computes in the engine (independently
    loaded here), for the pairs within the shipped model's 5 m edges only, and a batch's scenes alike."""
    from engine.trajectories.checkpoints import load_checkpoint
    from engine.trajectories.predict import predict_with_decisions
    from tests.engine.test_trajectory_robustness import ROOT

    scene = walking_scene(4)  # agents 1 m apart in a row: p0..p3
    far = {"id": "far", "positions": [[100.0 + 0.3 * t, 50.0] for t in range(8)]}
    scene["agents"].append(far)
    response = predict(stack, {"model": "fqa-eth-ucy", "scene": scene, "horizon": 5, "decisions": True})
    assert response.status_code == 200, response.text
    pairs = {(pair["sender"], pair["receiver"]): pair["decisions"] for pair in response.json()["decisions"]}
    assert not any("far" in key for key in pairs)  # 100 m away: no edge either way
    assert set(pairs) == {(f"p{s}", f"p{r}") for s in range(4) for r in range(4) if s != r}
    model, meta = load_checkpoint(ROOT / "models" / "fqa-eth-ucy.pt")
    observed = np.array(
        [[p if p is not None else [np.nan, np.nan] for p in a["positions"]] for a in scene["agents"]]
    )
    _, (expected,) = predict_with_decisions(model, meta, [observed], 5)  # [N, N, T, K]
    assert expected.shape == (5, 5, 7 + 5, 8)
    for (sender, receiver), rows in pairs.items():
        s, r = int(sender[1:]), int(receiver[1:])
        assert len(rows) == 12
        for step, row in enumerate(rows):
            if 0 in (s, r) and step < 2:  # p0 unseen at steps 0 and 1
                assert row is None
            else:
                assert np.allclose(row, expected[s, r, step], atol=1e-5) and 0 <= min(row) <= max(row) <= 1
    batched = predict(
        stack, {"model": "fqa-eth-ucy", "scenes": [walking_scene(1), scene], "horizon": 5, "decisions": True}
    ).json()["scenes"]
    assert batched[0]["decisions"] == []  # a lone agent decides about no one
    again = {(pair["sender"], pair["receiver"]): pair["decisions"] for pair in batched[1]["decisions"]}
    assert again.keys() == pairs.keys()
    assert all(np.allclose([x for x in again[k] if x], [x for x in pairs[k] if x], atol=1e-5) for k in pairs)


def test_decisions_are_refused_for_models_without_them_and_past_their_cap(stack: Stack):
    scene = walking_scene(3)
    problem = predict(stack, {"model": "cvm", "scene": scene, "decisions": True})
    assert problem.status_code == 422 and problem.json()["code"] == "no_decisions"
    crowd = walking_scene(120, steps=8)  # 120² × (7 + 12) = 273,600 pair steps > 100,000
    problem = predict(stack, {"model": "fqa-eth-ucy", "scene": crowd, "horizon": 12, "decisions": True})
    assert problem.status_code == 422 and problem.json()["errors"][0]["pointer"] == "/decisions"
    assert predict(stack, {"model": "fqa-eth-ucy", "scene": crowd, "horizon": 12}).status_code == 200


def compare(stack: Stack, body: dict, **params: str) -> httpx.Response:
    predict(stack, {"model": "cvm", "scene": walking_scene(2)})  # the predictor is up
    return httpx.post(f"{stack.url}/v1/predictions/compare", json=body, params=params, timeout=30)


def test_a_comparison_draws_one_path_per_agent_per_model_where_each_model_predicts(stack: Stack):
    """The SVG's paths, read back into scene coordinates, are each model's own predictions."""
    scene = walking_scene(4)
    truth = {f"p{i}": [[i + 0.3 * t, 0.02 * i * t] for t in range(8, 14)] for i in range(4)}
    models = ["cvm", "fqa-eth-ucy", "fqa-eth-ucy-zara1"]
    body = {"models": models, "scene": scene, "horizon": 6, "truth": truth}
    response = compare(stack, body, format="svg")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("image/svg+xml")
    svg = response.text
    groups = re.findall(r'<g class="model" data-model="([^"]+)">(.*?)</g>', svg, flags=re.S)
    assert [name for name, _ in groups] == models
    assert svg.count('class="truth"') == 4 and svg.count('class="observed"') == 4 and 'class="scale"' in svg
    assert all(name in svg for name in models)  # the legend names them
    # the last observed point of agent p1, in pixels, maps the picture back to the scene
    observed = re.findall(r'class="observed" points="([^"]+)"', svg)
    for name, group in groups:
        lines = re.findall(r'class="predicted" points="([^"]+)"', group)
        assert len(lines) == 4  # one path per agent
        expected = predict(stack, {"model": name, "scene": scene, "horizon": 6}).json()["agents"]
        for line, seen, agent in zip(lines, observed, expected, strict=True):
            points = np.array([[float(v) for v in pair.split(",")] for pair in line.split()])
            start = np.array([float(v) for v in seen.split()[-1].split(",")])
            assert np.allclose(points[0], start, atol=0.1) and len(points) == 7  # from the last seen point
            travelled = np.array(agent["predicted"]) - np.array(
                scene["agents"][int(agent["id"][1:])]["positions"][-1]
            )
            pixels = points[1:] - start
            scale = np.linalg.norm(pixels[-1]) / max(np.linalg.norm(travelled[-1]), 1e-9)
            assert np.allclose(pixels * [1, -1], travelled * scale, atol=0.6)  # y grows down in SVG
    png = compare(stack, body)
    assert png.status_code == 200 and png.content.startswith(b"\x89PNG")


def test_a_comparison_refuses_unknown_or_mixed_unit_models_and_truth_for_no_agent(stack: Stack):
    scene = walking_scene(3)
    for body, code, pointer in (
        ({"models": ["cvm", "nobody"], "scene": scene}, "unknown_model", "/models/1"),
        ({"models": ["fqa-eth-ucy", "fqa-ngsim"], "scene": scene}, "mixed_units", "/models"),
        ({"models": ["cvm"], "scene": scene, "truth": {"ghost": [[0, 0]]}}, "invalid_scene", "/truth/ghost"),
        ({"models": ["cvm", "cvm"], "scene": scene}, "invalid_scene", "/models"),
    ):
        response = compare(stack, body)
        assert response.status_code == 422, response.text
        assert response.json()["code"] == code and response.json()["errors"][0]["pointer"] == pointer


def test_plot_answers_a_png_of_the_scene(stack: Stack):
    response = predict(stack, {"model": "cvm", "scene": walking_scene(5), "horizon": 6}, plot="1")
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    assert response.content.startswith(b"\x89PNG")


def test_plot_as_svg_draws_each_agent_with_a_scale_bar_in_metres(stack: Stack):
    scene = walking_scene(5)
    response = predict(stack, {"model": "fqa-eth-ucy", "scene": scene, "horizon": 6}, plot="1", format="svg")
    assert response.status_code == 200 and response.headers["content-type"].startswith("image/svg+xml")
    svg = response.text
    assert svg.count('class="agent"') == 5 and svg.count('class="predicted"') == 5
    assert 'class="scale"' in svg and " m</text>" in svg  # the model's unit on the bar
    assert "fqa-eth-ucy: 5 agents, 6 steps predicted" in svg


@pytest.mark.parametrize(
    ("body", "status", "pointer"),
    [
        (
            {
                "model": "cvm",
                "scene": {
                    "agents": [
                        {"id": "a", "positions": [[0, 0], [1, 1]]},
                        {"id": "b", "positions": [[0, 0], [1, 1], [2, 2]]},
                    ]
                },
            },
            422,
            "/scene/agents",
        ),
        (
            {"model": "cvm", "scene": {"agents": [{"id": "a", "positions": [None, [1, 1]]}]}},
            422,
            "/scene/agents/0/positions",
        ),
        ({"model": "nope", "scene": walking_scene(2)}, 422, "/model"),
        (
            {"model": "cvm", "scene": {"agents": [{"id": "a", "positions": [[0, 0], [1, 1]]}] * 10_000}},
            422,
            None,
        ),
        ({"model": "cvm", "scene": walking_scene(1000)}, 422, None),  # 20M agent-pair steps
        ({"model": "cvm", "scene": walking_scene(2), "horizon": 0}, 422, None),
        ({"model": "cvm", "scene": walking_scene(2), "scenes": [walking_scene(2)]}, 422, None),
        (
            {
                "model": "cvm",
                "scene": {
                    "agents": [
                        {"id": "a", "positions": [[0, 0], [1, 1]]},
                        {"id": "a", "positions": [[0, 0], [1, 1]]},
                    ]
                },
            },
            422,
            "/scene/agents/1/id",
        ),
    ],
    ids=[
        "ragged",
        "one-observed",
        "unknown-model",
        "10000-agents",
        "too-costly",
        "horizon-0",
        "scene-and-scenes",
        "duplicate-id",
    ],
)
def test_bad_scenes_get_problems_that_point_at_the_fault(
    stack: Stack, body: dict, status: int, pointer: str | None
):
    problem = assert_problem(predict(stack, body), status)
    if pointer is not None:
        assert pointer in [error["pointer"] for error in problem.get("errors", [])], problem


def test_the_bulk_finiteness_check_finds_the_problems_a_full_scan_does():
    """The API builds the predictor's positions array first and tells `problems()` whether every
    observed value is finite, so that it skips its Python scan: the problems must be the same."""
    generator = np.random.default_rng(0)

    def value() -> float:  # now and then NaN or ±inf (as the stdlib parses NaN / Infinity literals)
        return float(generator.choice([np.nan, np.inf, -np.inf])) if generator.random() < 0.03 else 1.5

    for _ in range(300):
        scenes = []
        for _ in range(generator.integers(1, 4)):
            steps = int(generator.integers(1, 5))
            agents = []
            for _ in range(generator.integers(1, 4)):
                length = steps if generator.random() > 0.1 else int(generator.integers(1, 6))  # ragged
                positions = [None if generator.random() < 0.2 else [value(), value()] for _ in range(length)]
                agents.append({"id": str(generator.integers(0, 4)), "positions": positions})
            scenes.append({"agents": agents})
        request = PredictionRequest.model_validate({"model": "cvm", "scenes": scenes})
        positions, finite = _positions(request)
        assert positions.shape == (sum(len(a["positions"]) for s in scenes for a in s["agents"]), 2)
        assert request.problems(finite=finite) == request.problems()


def test_nan_positions_are_refused(stack: Stack):
    agents = '[{"id": "a", "positions": [[0, 0], [NaN, 1], [2, 2]]}, '
    agents += '{"id": "b", "positions": [[0, 1], [1, 1], [2, 1]]}]'
    text = '{"model": "cvm", "scene": {"agents": ' + agents + "}}"
    response = httpx.post(
        f"{stack.url}/v1/predictions", content=text, headers={"content-type": "application/json"}, timeout=30
    )
    problem = assert_problem(response, 422)
    assert "/scene/agents/0/positions" in [error["pointer"] for error in problem["errors"]]


def test_a_single_agent_scene_is_valid(stack: Stack):
    scene = {"agents": [{"id": "solo", "positions": [[0, 0], [0.5, 0], [1.0, 0]]}]}
    response = predict(stack, {"model": "fqa-eth-ucy", "scene": scene, "horizon": 3})
    assert response.status_code == 200, response.text
    assert len(response.json()["agents"][0]["predicted"]) == 3


def test_train_registers_a_model_that_predicts_and_evaluates_consistently(client: Client, stack: Stack):
    trained = client.train(
        "charges", "fqa", name="test-charges", synthetic_scenes=40, max_epochs=2, min_epochs=0, batch_size=8
    )
    assert trained.model == "test-charges" and trained.epochs == 2
    assert [row["epoch"] for row in trained.history] == [1.0, 2.0]
    assert trained.metrics["test"].rmse > 0
    info = client.models.get("test-charges")
    assert info.source == "trained" and info.job_id == trained.job_id and info.dataset == "charges"
    job = client.jobs.create(
        "trajectory.evaluate",
        {"model": "test-charges", "dataset": "charges", "splits": ["test"], "synthetic_scenes": 40},
    )
    evaluated = client.jobs.wait(job.id, timeout=120).output
    assert evaluated["metrics"]["test"]["rmse"] == pytest.approx(trained.metrics["test"].rmse, rel=1e-5)
    prediction = client.predict(walking_scene(4), model="test-charges", horizon=5)
    assert len(prediction.positions["p1"]) == 5


def test_every_baseline_kind_trains_as_a_job_and_is_served_by_the_predictor(client: Client, stack: Stack):
    """The thesis's baselines go through trajectory.train, the registry and a predictor process as
    FQA does (their checkpoints' round trip is pinned in tests/engine/test_trajectory_baselines.py)."""
    kinds = (("slstm", {}), ("nri", {}), ("gn", {"edge_distance": 0.5}), ("gsage", {}), ("gat", {}))
    for kind, options in kinds:
        trained = client.train(
            "charges",
            kind,
            name=f"test-{kind}",
            synthetic_scenes=40,
            max_epochs=1,
            min_epochs=0,
            batch_size=8,
            model_options=options,
        )
        assert trained.kind == kind and trained.epochs == 1 and trained.metrics["val"].rmse > 0
        info = client.models.get(f"test-{kind}")
        assert info.kind == kind and info.config.get("edge_distance") == options.get("edge_distance")
        prediction = predict(stack, {"model": f"test-{kind}", "scene": walking_scene(4), "horizon": 5})
        assert prediction.status_code == 200, prediction.text
        paths = np.array([agent["predicted"] for agent in prediction.json()["agents"]])
        assert paths.shape == (4, 5, 2) and np.isfinite(paths).all()


def test_train_refuses_a_shipped_name_and_bad_options(client: Client):
    url = f"{client._core.base_url}/v1/jobs"
    for job_type, bad, code, pointer in (
        ("trajectory.train", {"dataset": "charges", "name": "fqa-ngsim"}, "model_name_reserved", "name"),
        ("trajectory.train", {"dataset": "charges", "init_model": "nobody"}, "model_not_found", "init_model"),
        ("trajectory.evaluate", {"dataset": "charges", "model": "nobody"}, "model_not_found", "model"),
    ):  # refused at submit, not minutes later on a worker
        problem = assert_problem(
            httpx.post(url, json={"type": job_type, "input": bad}), 422, f"/input/{pointer}"
        )
        assert problem["code"] == code
    for bad in (
        {"dataset": "fqa_ngsim", "fold": "eth"},
        {"dataset": "charges", "model_options": {"hidden": "x"}},
        {"dataset": "charges", "model_options": {"hiden": 32}},
        {"dataset": "charges", "name": "cvm"},
        {"dataset": "charges", "training": {"max_seconds": 99_999}},
        {"dataset": "trajnet_dev"},  # evaluation only: it stands for users' unseen scenes
        {"dataset": "charges", "model_options": {"frame": "world"}},
        {"dataset": "charges", "training": {"speed_scale": [1.2, 0.8]}},  # low > high
        {"dataset": "charges", "training": {"speed_scale": [0, 2]}},
        {"dataset": "charges", "training": {"loss_steps": "observed"}},
    ):
        response = httpx.post(
            f"{client._core.base_url}/v1/jobs", json={"type": "trajectory.train", "input": bad}
        )
        assert_problem(response, 422)
    for bad in (
        {"model": "cvm", "dataset": "trajnet_dev", "splits": ["val"]},  # a test split only
        {"model": "cvm", "dataset": "charges", "fold": "eth"},
    ):
        response = httpx.post(
            f"{client._core.base_url}/v1/jobs", json={"type": "trajectory.evaluate", "input": bad}
        )
        assert_problem(response, 422)


@pytest.mark.slow
def test_predictions_answer_503_without_a_predictor(make_stack):
    stack = make_stack({"INTERPLAY_PREDICTOR": "0"}).start()
    response = httpx.post(f"{stack.url}/v1/predictions", json={"model": "cvm", "scene": walking_scene(2)})
    problem = assert_problem(response, 503)
    assert problem["code"] == "no_predictors"
    assert response.headers["retry-after"]


def test_training_reports_each_epoch_and_cancels_mid_epoch(client: Client):
    job = client.jobs.create(
        "trajectory.train",
        {"dataset": "charges", "synthetic_scenes": 400, "training": {"max_epochs": 500, "min_epochs": 500}},
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        current = client.jobs.get(job.id)
        if current.metrics.get("epoch", 0) >= 1:
            break
        time.sleep(0.2)
    assert current.metrics["val_rmse"] > 0 and "train_loss" in current.metrics
    client.jobs.cancel(job.id)
    started = time.monotonic()
    while client.jobs.get(job.id).status not in ("canceled", "failed", "succeeded"):
        assert time.monotonic() - started < 30
        time.sleep(0.1)
    assert client.jobs.get(job.id).status == "canceled"


def test_a_prediction_past_the_backlog_is_refused_at_once(make_stack):
    """With `INTERPLAY_PREDICTION_BACKLOG` requests waiting, the next is 503 prediction_backlog with
    Retry-After at once, not after the prediction timeout (a predictor is alive, but not popping)."""
    from core import modelstore

    stack = make_stack({"INTERPLAY_PREDICTION_BACKLOG": "2", "INTERPLAY_PREDICTION_TIMEOUT_S": "20"})
    stack.start(workers=1)
    client = stack.redis_client()
    seconds, _ = client.time()
    client.zadd(modelstore.PREDICTORS_KEY, {"stalled": seconds + 30})  # alive for the API's window
    client.rpush(modelstore.PREDICT_QUEUE, b"waiting-1", b"waiting-2")
    started = time.monotonic()
    response = httpx.post(
        f"{stack.url}/v1/predictions", json={"model": "cvm", "scene": walking_scene(3)}, timeout=30
    )
    assert response.status_code == 503 and response.json()["code"] == "prediction_backlog"
    assert response.headers["retry-after"] == "1" and time.monotonic() - started < 2
