"""Schemathesis hooks (loaded through `schemathesis.toml`): the server's rules that JSON Schema
cannot express, each with the reason.

The OpenAPI document states every rule it can, so a schema-valid request the server refuses is a
failure (`positive_data_acceptance`), unless every error of the refusal is one of INEXPRESSIBLE
below: a refusal for any other reason still fails the run. Self-contained (schemathesis loads this
file by path, outside the project's packages).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from typing import Any, NamedTuple

import schemathesis


def _any_body(body: Any) -> bool:
    return True


class Inexpressible(NamedTuple):  # not a dataclass: schemathesis loads this file outside sys.modules
    status: int
    code: str
    pointer: str
    """regex for the error's JSON pointer (the whole pointer)"""
    message: str
    """regex searched in the error's message (or the problem's detail when it has no errors)"""
    reason: str
    """why JSON Schema cannot state it"""
    applies: Callable[[Any], bool] = _any_body
    """whether the rule can apply to this request body (for rules of one variant only)"""


def _cartesian(body: Any) -> bool:
    if not isinstance(body, dict):
        return False
    given = body.get("input") or {}
    return any(
        isinstance(given.get(side), dict) and given[side].get("coordinates") == "cartesian"
        for side in ("defender", "attacker")
    )


def _coverage(body: Any) -> bool:
    return isinstance(body, dict) and str(body.get("type", "")).startswith("coverage.")


INEXPRESSIBLE: dict[str, list[Inexpressible]] = {
    "jobs-create": [
        Inexpressible(
            422,
            "validation_error",
            "/input/data/rows",
            r"rows; custom data takes at most|distinct (agents|frames)|is a grid of"
            r"|agents; a window takes at most|is not 4 finite numbers|not valid JSON",
            "custom trajectory rows are capped by what they hold (distinct agents and frames, agents per "
            "frame) and must parse: properties of the rows' contents, not of their JSON shape",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/model_options",
            "GiB of pair tensors",
            "FQA options are refused when their pair tensors would not fit in memory: a product of several "
            "fields, which JSON Schema cannot bound",
        ),
        Inexpressible(
            429,
            "model_quota_exceeded",
            "/input/name",
            "trained models, its limit",
            "a key's trained-model quota depends on what it registered: state, not shape",
        ),
        Inexpressible(
            422,
            "forest_not_found",
            r"/input/forests?(/(validation_)?uploaded/\d+)?",
            "no forest",
            "a forest id must name a forest the caller uploaded: state, not shape",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/refine",
            "refine settings need steps",
            "refinement settings with steps 0: JSON Schema cannot compare an object with its defaults "
            "(another algorithm's settings are not in its model, which the document states)",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/forests/validation_uploaded",
            "is in uploaded too",
            "a held-out forest may not also be a training forest: JSON Schema cannot compare two arrays",
        ),
        Inexpressible(
            422,
            "model_kind",
            "/input/(init_model|model)",
            "model, not",
            "a model name must be of the kind the job uses (trajectory model, forest policy): registry state",
        ),
        Inexpressible(
            422,
            "policy_mismatch",
            r"/input/(guards|lumberjacks|params/\w+|training/pool)",
            "was trained for|pools by",
            "a forest policy answers only the m, n and constants it was trained for, and goes on training "
            "with its own net's pooling: registry state",
        ),
        Inexpressible(
            422,
            "model_name_taken",
            "/input/name",
            "is taken",
            "a model name another key registered is not free: registry state",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input",
            "at least one training forest|stored games|guards per step",
            "policy.train needs a training forest, forests × memory <= 500,000 and, for 'descent', forests "
            "per episode × batch × m <= 8192: JSON Schema cannot sum a number with an array's length, nor "
            "multiply",
        ),
        Inexpressible(
            422,
            "model_not_found",
            "/input/(init_model|model)",
            "no model",
            "a model name must be registered; trained models come and go",
        ),
        Inexpressible(
            422,
            "idempotency_key_reused",
            "",
            "differs from the first use",
            "an Idempotency-Key already used with another body: depends on earlier requests",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/training",
            "speed_scale must be \\[low, high\\] with low <= high",
            "speed_scale's two bounds must be in order: JSON Schema cannot compare two items of an array",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/payoff",
            "rows must be equal",
            "the payoff matrix must be rectangular: JSON Schema cannot compare the lengths of rows",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/params",
            r"0 <= c < a",
            "cournot needs c < a: JSON Schema cannot compare two values (each bound alone is stated)",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/metadata",
            "deeper than|larger than",
            "metadata is at most 16 levels deep and 64 KiB as JSON: no JSON Schema bound on depth or size",
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/(defender|attacker)/samples",
            r"but sample 0 has|samples × resources",
            "every sample holds as many resources as the first, and samples × resources <= 200,000: "
            "JSON Schema cannot compare lengths or multiply them",
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/(defender|attacker)/coordinates",
            r"outside \[0, 1\]",
            "a cartesian position must lie in the unit disk (x² + y² <= 1): not linear in x and y",
            _cartesian,
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/attacker",
            "each attacker sample needs lumberjacks",
            "forest.evaluate's attacker samples hold `lumberjacks` stops each: JSON Schema cannot compare "
            "an array's length with another field's value",
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/forest/boundary(/coordinates)?(/\d+){0,3}",
            r"crosses or touches itself|may not cross or touch|folds back|at least 3 distinct|encloses no "
            r"area|outside its shell|inside hole|overlaps polygon|vertices; at most|rings; at most",
            "a coverage boundary must be a valid polygon (simple rings that meet nowhere, holes inside their "
            "shell and outside each other, disjoint parts) with at most 10,000 vertices and 100 rings in "
            "all: geometry, and sums over arrays, are beyond JSON Schema",
            _coverage,
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/forest/density/grid/\d+",
            "but row 0 has",
            "a coverage density grid must be rectangular: JSON Schema cannot compare the lengths of rows",
            _coverage,
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/(defender|attacker)/samples(/\d+)?",
            r"but sample 0 has|samples × (drone|lumberjack)s is",
            "coverage samples hold as many drones (lumberjacks) as the first, and samples × resources <= "
            "20,000: JSON Schema cannot compare lengths or multiply them",
            _coverage,
        ),
        Inexpressible(
            422,
            "validation_error",
            r"/input/(defender|attacker)/samples/\d+/\d+",
            "outside the forest's square once projected",
            "lon/lat samples must project into the geographic forest's square, which is fitted to the "
            "boundary's extent: a bound computed from other values",
            _coverage,
        ),
        Inexpressible(
            422,
            "validation_error",
            "/input/lumberjacks",
            "but the attacker samples hold",
            "coverage.evaluate's lumberjacks, when given, must equal the attacker samples' width: a number "
            "compared with an array's length",
            _coverage,
        ),
    ],
    "predictions-create": [
        Inexpressible(
            422,
            "unknown_model",
            "/model",
            "not a registered model",
            "the model must be registered; trained models come and go",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            r"/scenes?(/\d+)?/agents",
            "the same number of steps",
            "every agent of a scene has as many steps as the others: lengths cannot be compared",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            r"/scenes?(/\d+)?/agents/\d+/id",
            "duplicate agent id",
            "agent ids are unique in a scene: uniqueItems compares whole agents, not one field",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            "",
            "agent-steps in one request|agent-pair steps",
            "the request's cost (agents × steps, agents² × steps over all scenes) is bounded: "
            "JSON Schema cannot sum or multiply over arrays",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            "/decisions",
            "agent-pair steps of decisions",
            "the decisions' size (agents² × steps over all scenes) is bounded: a product over arrays",
        ),
        Inexpressible(
            422,
            "no_decisions",
            "/decisions",
            "only FQA models make decisions",
            "whether a model makes decisions depends on the registered model's kind and config",
        ),
    ],
    "predictions-compare": [
        Inexpressible(
            422,
            "unknown_model",
            r"/models/\d+",
            "not a trajectory model",
            "the models must be registered; trained models come and go",
        ),
        Inexpressible(
            422,
            "mixed_units",
            "/models",
            "models of one unit",
            "the models' units are the registered models' properties",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            "/scene/agents",
            "the same number of steps",
            "every agent of a scene has as many steps as the others: lengths cannot be compared",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            r"/scene/agents/\d+/id",
            "duplicate agent id",
            "agent ids are unique in a scene: uniqueItems compares whole agents, not one field",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            "",
            "agent-steps in one request|agent-pair steps",
            "the request's cost (agents × steps, agents² × steps) is bounded: a product over arrays",
        ),
        Inexpressible(
            422,
            "invalid_scene",
            "/truth/.*",
            "no agent of the scene has this id|at most the horizon",
            "truth names the scene's agents and holds at most `horizon` positions: compared with "
            "other fields",
        ),
    ],
    "forests-upload": [
        Inexpressible(
            422,
            "validation_error",
            r"/trees/\d+",
            "outside the unit disk",
            "a tree must lie in the unit disk (x² + y² <= 1): not linear in x and y "
            "(each coordinate's [-1, 1] is stated)",
        ),
        Inexpressible(
            415,
            "unsupported_media_type",
            "/file",
            "PNG or JPEG",
            "the file must decode as a PNG or JPEG: a binary's format is not JSON Schema's",
        ),
        Inexpressible(
            422,
            "validation_error",
            "/file",
            "pixels|decoded|no trees",
            "the image is 16² to 4096² pixels, decodes whole, and has trees in its inscribed circle",
        ),
    ],
}


def _body(case: Any) -> Any:
    return case.body if isinstance(case.body, dict) else None


def explained(operation_id: str, status: int, problem: Any, body: Any) -> bool:
    """Whether every error of this refusal is one of the operation's inexpressible rules."""
    rules = [
        rule for rule in INEXPRESSIBLE.get(operation_id, []) if rule.status == status and rule.applies(body)
    ]
    if not rules or not isinstance(problem, dict):
        return False
    errors = problem.get("errors") or [{"pointer": "", "message": problem.get("detail", "")}]
    return all(
        any(
            rule.code == problem.get("code")
            and re.fullmatch(rule.pointer, str(error.get("pointer", ""))) is not None
            and re.search(rule.message, str(error.get("message", ""))) is not None
            for rule in rules
        )
        for error in errors
    )


@schemathesis.hook
def filter_failure(context: Any, failure: Any, case: Any, response: Any) -> bool:
    """Keeps every failure but a schema-valid request refused only for inexpressible rules."""
    if type(failure).__name__ != "RejectedPositiveData":
        return True
    try:
        problem = json.loads(response.content)
    except ValueError:
        return True
    operation_id = str(case.operation.definition.raw.get("operationId", ""))
    return not explained(operation_id, response.status_code, problem, _body(case))
