"""Inputs by algorithm (`schemas.games.ByAlgorithm`): what an older API stored still runs, null is
still "not given", and a validator's own error type survives the rebuilt locations."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import pytest
from pydantic import BaseModel, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from schemas.coverage import AdversarialDeepFP, CoverageSolveInput, GeneticSurveillance
from schemas.forests import DeepFPSolve, ForestSolveInput
from schemas.games import ByAlgorithm, MatrixLP, MatrixSolveInput, StrictInput

FOREST = "00000000-0000-4000-8000-000000000001"
SQUARE = [[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]

# what the API stored before inputs were split by algorithm: every algorithm's defaults spelt out
OLD_MATRIX = {
    "payoff": [[1.0]],
    "algorithm": "lp",
    "iterations": 20000,
    "episodes": 1000,
    "seed": 0,
    "target_gap": None,
    "max_seconds": None,
}
OLD_FOREST = {
    "algorithm": "deepfp",
    "forest": FOREST,
    "guards": 1,
    "lumberjacks": 1,
    "params": {},
    "deepfp": {},
    "double_oracle": {"tolerance": 0.01},
    "policy_gradient": {"episodes": 400},
    "model": None,
    "refine": {"steps": 0},
    "symmetries": 8,
}
OLD_COVERAGE = {
    "forest": {"boundary": SQUARE},
    "mode": "surveillance",
    "drones": 1,
    "lumberjacks": None,
    "algorithm": "agen-diff",
    "best_response": None,
    "population": None,
    "reward_model": None,
    "method": None,
    "samples": 1000,
    "seed": 0,
}


@pytest.mark.parametrize(
    ("model", "stored", "chosen"),
    [
        (MatrixSolveInput, OLD_MATRIX, MatrixLP),
        (ForestSolveInput, OLD_FOREST, DeepFPSolve),
        (CoverageSolveInput, OLD_COVERAGE, GeneticSurveillance),
    ],
    ids=["matrix", "forest", "coverage"],
)
def test_an_older_apis_stored_input_runs_and_a_new_request_may_not_say_as_much(
    model: type[ByAlgorithm[Any]], stored: dict[str, Any], chosen: type[BaseModel]
) -> None:
    assert isinstance(model.model_validate(stored, context={"stored": True}).root, chosen)
    with pytest.raises(ValidationError, match="is for algorithm"):
        model.model_validate(stored)  # on the wire another algorithm's settings are refused


def test_null_is_still_not_given() -> None:
    assert isinstance(ForestSolveInput.model_validate({"forest": FOREST, "model": None}).root, DeepFPSolve)
    surveillance = {"forest": {"boundary": SQUARE}, "algorithm": None, "lumberjacks": None, "method": None}
    assert CoverageSolveInput.model_validate(surveillance).root.algorithm == "agen-diff"
    nulls = {"lumberjacks": None, "best_response": None, "reward_model": None, "method": None}
    adversarial = CoverageSolveInput.model_validate(
        {"forest": {"boundary": SQUARE}, "mode": "adversarial", **nulls}
    )
    assert isinstance(adversarial.root, AdversarialDeepFP)
    assert (adversarial.root.lumberjacks, adversarial.root.best_response, adversarial.root.method) == (
        1,
        "pop",
        "grid",
    )
    with pytest.raises(ValidationError):
        MatrixSolveInput.model_validate({"payoff": None})  # a required field's null is no default


class _Picky(StrictInput):
    algorithm: Literal["picky"] = "picky"
    size: int = 1

    @field_validator("size")
    @classmethod
    def _odd(cls, size: int) -> int:
        if size % 2 == 0:
            raise PydanticCustomError("even_size", "size {size} is even", {"size": size})
        return size


class _Other(StrictInput):
    algorithm: Literal["other"]


class _Choice(ByAlgorithm[Annotated[_Picky | _Other, Field(discriminator="algorithm")]]):
    @classmethod
    def default_algorithm(cls, data: dict[str, Any]) -> str:
        return "picky"


def test_a_validators_own_error_type_is_kept_as_a_value_error_at_its_field() -> None:
    with pytest.raises(ValidationError) as failure:
        _Choice.model_validate({"size": 2})
    assert [(error["loc"], "size 2 is even" in error["msg"]) for error in failure.value.errors()] == [
        (("size",), True)
    ]


def test_an_input_by_algorithm_must_say_its_default() -> None:
    with pytest.raises(TypeError, match="default_algorithm"):

        class _NoDefault(ByAlgorithm[Annotated[_Picky | _Other, Field(discriminator="algorithm")]]):
            pass
