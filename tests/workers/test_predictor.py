"""The predictor's side of the API <-> predictor messages (`core.predictwire`), without a stack: what
the API packs is what `answer` reads, and its predictions come back in the request's order."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from core import predictwire
from engine.trajectories.models import TrajectoryModel, build_model
from engine.trajectories.predict import predict_scenes
from workers.predictor import answer


class CVMOnly:
    """The part of ModelCache that `answer` uses, with the built-in model only."""

    def get(self, name: str, owner: str = "public") -> tuple[TrajectoryModel, dict[str, Any]]:
        if name != "cvm":
            raise KeyError(name)
        return build_model("cvm"), {"scale": 1.0, "unit": ""}


def scenes() -> list[np.ndarray]:
    """Three scenes of 2, 1 and 3 agents and 4, 4 and 3 steps; NaN where unseen (the first scene's
    second agent leaves before the last step, so it is extrapolated)."""
    generator = np.random.default_rng(0)
    made = [generator.normal(size=(agents, steps, 2)) for agents, steps in ((2, 4), (1, 4), (3, 3))]
    made[0][1, 3] = np.nan
    made[2][0, 0] = np.nan
    return made


def request(observed: list[np.ndarray], horizon: int = 5) -> tuple[dict[str, Any], np.ndarray]:
    header = {"id": "x", "model": "cvm", "horizon": horizon, "shapes": [list(s.shape[:2]) for s in observed]}
    message = predictwire.encode(header, np.concatenate([scene.reshape(-1) for scene in observed]))
    return predictwire.decode(message)


def test_a_message_comes_back_as_it_was_sent():
    observed = scenes()
    header, values = request(observed)
    assert header["shapes"] == [[2, 4], [1, 4], [3, 3]]
    assert not values.flags.writeable  # a view of the message, not a copy
    for sent, received in zip(observed, predictwire.split_scenes(values, header["shapes"]), strict=True):
        np.testing.assert_array_equal(sent, received)
    assert predictwire.decode(predictwire.encode({"status": 500}))[1].size == 0
    with pytest.raises(ValueError):
        predictwire.split_scenes(values, [[2, 4]])
    for garbage in (b"no header", b'{"id": "x"}\nabc', b"[1, 2]\n"):
        with pytest.raises(ValueError):
            predictwire.decode(garbage)


def test_answer_predicts_every_scene_in_the_requests_order():
    observed = scenes()
    header, values = request(observed)
    reply, predicted = answer(CVMOnly(), header, values, seconds_left=30)
    assert reply["status"] == 200 and reply["elapsed_ms"] > 0 and predicted is not None
    assert predicted.shape == (6, 5, 2)
    expected = predict_scenes(build_model("cvm"), {"scale": 1.0}, observed, horizon=5)
    np.testing.assert_array_equal(predicted, np.round(np.concatenate(expected), 6))
    # each scene alone predicts the same as in the batch, the departed agent included
    alone = [predict_scenes(build_model("cvm"), {"scale": 1.0}, [scene], horizon=5)[0] for scene in observed]
    np.testing.assert_allclose(predicted, np.concatenate(alone), atol=1e-6)
    last, before = observed[0][1, 2], observed[0][1, 1]
    np.testing.assert_allclose(predicted[1, 0], last + 2 * (last - before), atol=1e-5)


def test_an_unknown_model_is_a_problem_without_predictions():
    header, values = request(scenes())
    reply, predicted = answer(CVMOnly(), {**header, "model": "nope"}, values, seconds_left=30)
    assert reply["status"] == 422 and reply["code"] == "unknown_model" and predicted is None


def test_a_request_of_another_wire_version_is_a_problem_the_api_can_read():
    header, values = request(scenes())
    reply, predicted = answer(CVMOnly(), {**header, "wire": predictwire.VERSION - 1}, values, seconds_left=30)
    assert (reply["status"], reply["code"], predicted) == (503, "predictor_version", None)
    assert predictwire.decode(predictwire.encode(reply))[0]["code"] == "predictor_version"
