"""The forest-policy inputs' JSON Schema states the cross-field rules it can, and agrees with the
validators on them: settings only another trainer reads, views for the descent trainer only, and
`symmetries` for `algorithm: "policy"` only, and no fresh net's settings with `init_model`."""

from __future__ import annotations

from typing import Any

import jsonschema
import pytest
from pydantic import BaseModel, ValidationError

from schemas.forests import ForestSolveInput
from schemas.policies import PolicyTrainInput

FOREST = "00000000-0000-4000-8000-000000000001"


def verdicts(model: type[BaseModel], document: dict[str, Any]) -> tuple[bool, bool]:
    """(the document's JSON Schema accepts it, the model's validators accept it)"""
    try:
        model.model_validate(document)
        accepted = True
    except ValidationError:
        accepted = False
    return jsonschema.Draft202012Validator(model.model_json_schema()).is_valid(document), accepted


@pytest.mark.parametrize(
    ("training", "valid"),
    [
        ({}, True),
        ({"memory": 300}, False),  # descent, the default trainer, keeps no memory
        ({"trainer": "descent", "samples": 10}, False),
        ({"trainer": "exact", "memory": 300, "samples": 10, "response_samples": 50}, True),
        ({"trainer": "optgradfp", "memory": 300}, True),
        ({"trainer": "optgradfp", "response_samples": 50}, False),  # the exact trainer's only
        ({"temperature": 0.1, "softness": 0.3}, True),
        ({"trainer": "exact", "temperature": 0.1}, False),
        ({"trainer": "optgradfp", "softness": 0.3}, False),
        ({"trainer": "exact", "memory": 200}, True),  # a default given is not a setting changed
        ({"symmetries": 2, "batch": 64}, True),
        ({"trainer": "exact", "symmetries": 2, "batch": 64}, False),
        ({"symmetries": 8, "batch": 60}, False),  # the views split the batch
        ({"symmetries": 4, "batch": 60}, True),
        ({"batch": 7}, True),  # one view, the default
    ],
)
def test_policy_training_settings_belong_to_their_trainers(training: dict[str, Any], valid: bool) -> None:
    assert verdicts(PolicyTrainInput, {"training": training}) == (valid, valid)


@pytest.mark.parametrize(
    ("request_", "valid"),
    [
        ({"init_model": "m", "training": {"initial_deviation": 1.7}}, False),  # a fresh net's only
        ({"init_model": "m", "training": {"initial_deviation": 1.0}}, True),  # the default, spelt out
        ({"init_model": "m", "training": {"pool": 1}}, True),  # checked at submit, against m's net
        ({"training": {"initial_deviation": 1.7}}, True),
        ({"init_model": None, "training": {"initial_deviation": 1.7}}, True),
    ],
)
def test_a_start_from_a_policy_takes_no_fresh_net_settings(request_: dict[str, Any], valid: bool) -> None:
    assert verdicts(PolicyTrainInput, request_) == (valid, valid)


@pytest.mark.parametrize(
    ("request_", "valid"),
    [
        ({"algorithm": "policy", "model": "m", "symmetries": 4}, True),
        ({"algorithm": "dlp", "symmetries": 4}, False),
        ({"symmetries": 8}, False),  # deepfp's input has no views, even at the policy's default
        ({"symmetries": 1}, False),  # deepfp, the default algorithm
        ({"algorithm": "policy", "model": "m", "refine": {"steps": 5, "batch": 20}}, False),  # 8 views
        ({"algorithm": "policy", "model": "m", "symmetries": 4, "refine": {"steps": 5, "batch": 20}}, True),
        ({"algorithm": "policy", "model": "m", "symmetries": 8, "refine": {"steps": 5, "batch": 36}}, False),
        ({"algorithm": "policy", "model": "m", "symmetries": 2, "refine": {"steps": 5, "batch": 6}}, True),
    ],
)
def test_symmetries_belong_to_the_policy_algorithm(request_: dict[str, Any], valid: bool) -> None:
    assert verdicts(ForestSolveInput, {"forest": FOREST, **request_}) == (valid, valid)


@pytest.mark.parametrize(
    ("validation", "uploaded", "valid"),
    [(None, 10, True), (None, 11, False), (5, 15, True), (6, 15, False), (0, 20, True), (20, 1, False)],
)
def test_the_held_out_cap_is_in_the_document(validation: int | None, uploaded: int, valid: bool) -> None:
    forests: dict[str, Any] = {
        "validation_uploaded": [f"00000000-0000-4000-8000-{i:012d}" for i in range(uploaded)]
    }
    if validation is not None:
        forests["validation"] = validation
    assert verdicts(PolicyTrainInput, {"forests": forests}) == (valid, valid)


def test_held_out_uploaded_forests_are_not_trained_on_and_share_the_cap() -> None:
    ids = [f"00000000-0000-4000-8000-{index:012d}" for index in range(21)]
    PolicyTrainInput.model_validate({"forests": {"validation": 5, "validation_uploaded": ids[:15]}})
    for forests, message in (
        ({"validation": 6, "validation_uploaded": ids[:15]}, "at most 20"),
        ({"uploaded": ids[:2], "validation_uploaded": ids[1:3]}, "is in uploaded too"),
        ({"validation_uploaded": [ids[0], ids[0]]}, "must be distinct"),
    ):
        with pytest.raises(ValidationError, match=message):
            PolicyTrainInput.model_validate({"forests": forests})
