"""Sizes that drive a worker's memory or time are capped at validation: custom trajectory rows
(rows, agents, frames, their grid, agents in a frame), FQA's pair tensors, and the wall-clock
budgets that had no bound. A 422 at submit names the field (`/input/data/rows`), as the API reads
inputs with the same models (service/submit.py `parse_submit`)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import pytest
from pydantic import ValidationError

from engine.trajectories import batch
from engine.trajectories.data import parse_rows, rows_dataset
from schemas import games, trajectories
from schemas.games import ContinuousSolveInput, MatrixSolveInput
from schemas.job_types import JOB_TYPES
from schemas.trajectories import (
    MAX_TRAJECTORY_AGENTS,
    MAX_TRAJECTORY_FRAMES,
    MAX_TRAJECTORY_GRID,
    MAX_TRAJECTORY_ROWS,
    MAX_WINDOW_AGENTS,
    TrajectoryTrainInput,
)
from service.submit import Refusal, parse_submit


def train(rows: Any, **extra: Any) -> dict[str, Any]:
    return {"dataset": "custom", "data": {"rows": rows}, **extra}


def refusal(input_: dict[str, Any], job_type: str = "trajectory.train") -> tuple[str, str]:
    """(JSON pointer, message) of the one error submitting `input_` gets, read as the API reads it."""
    body = json.dumps({"type": job_type, "input": input_}).encode()
    refused = parse_submit(body, debug_jobs=False)
    assert isinstance(refused, Refusal) and refused.status == 422, refused
    (only,) = refused.errors
    return only["pointer"], only["message"]


def text(rows: Sequence[Sequence[float]]) -> str:
    return "\n".join(" ".join(f"{value:g}" for value in row) for row in rows)


def test_a_file_at_every_cap_at_once_is_accepted() -> None:
    # 128 agents in each of 10 frames (a window's worth of agents), then one agent over many frames
    crowd = [
        (frame, agent, 0.1 * agent, 0.1 * frame) for frame in range(10) for agent in range(MAX_WINDOW_AGENTS)
    ]
    long = [(frame, 0, 0.0, 0.01 * frame) for frame in range(10, MAX_TRAJECTORY_FRAMES)]
    TrajectoryTrainInput.model_validate(train(crowd + long))
    TrajectoryTrainInput.model_validate(train(text(crowd + long)))


@pytest.mark.parametrize("form", ["json", "text", "json text"])
def test_too_many_rows_are_refused_naming_data_rows(form: str) -> None:
    rows = [(frame // 10, frame % 10, 0.0, 0.0) for frame in range(MAX_TRAJECTORY_ROWS + 1)]
    value: Any = {"json": [list(row) for row in rows], "text": text(rows), "json text": json.dumps(rows)}[
        form
    ]
    pointer, message = refusal(train(value))
    assert pointer == "/input/data/rows" and f"at most {MAX_TRAJECTORY_ROWS:,}" in message


def test_too_many_distinct_agents_are_refused() -> None:
    rows = [(agent // 100, agent, 0.0, 0.0) for agent in range(MAX_TRAJECTORY_AGENTS + 1)]
    pointer, message = refusal(train([list(row) for row in rows]))
    assert pointer == "/input/data/rows" and "distinct agents" in message


def test_too_many_distinct_frames_are_refused() -> None:
    rows = [(frame, 1, 0.0, 0.0) for frame in range(MAX_TRAJECTORY_FRAMES + 1)]
    pointer, message = refusal(train(text(rows)))
    assert pointer == "/input/data/rows" and "distinct frames" in message


def test_a_grid_of_agents_by_frames_too_large_is_refused() -> None:
    agents, frames = 10_000, MAX_TRAJECTORY_GRID // 10_000 + 1  # each within its own cap
    rows = [(agent % frames, agent, 0.0, 0.0) for agent in range(agents)]
    pointer, message = refusal(train([list(row) for row in rows]))
    assert pointer == "/input/data/rows" and "grid" in message


def test_too_many_agents_in_one_frame_are_refused() -> None:
    rows = [(frame, agent, 0.0, 0.0) for frame in range(20) for agent in range(MAX_WINDOW_AGENTS)]
    rows.append((7, MAX_WINDOW_AGENTS, 0.0, 0.0))
    pointer, message = refusal(train(text(rows)))
    assert pointer == "/input/data/rows" and f"frame 7 has {MAX_WINDOW_AGENTS + 1} agents" in message
    # a row repeated is one agent, as the grid has one cell for it
    TrajectoryTrainInput.model_validate(train(text(rows[:-1] + rows[:5])))


@pytest.mark.parametrize(
    ("rows", "what"),
    [
        ("0 1 2\n", "line 1"),
        ("0 1 2 3\n\n0 1 x 3", "line 3"),
        ("0 1 2 nan", "line 1"),
        ('["0123"]', "row 0"),
        ("[[0, 1, 2, 3], [0, 1, 2]]", "row 1"),
        ("[[0, 1, 2, 3], [0, 1, 2, 1e999]]", "row 1"),
        ("[[0, 1, 2, " + "9" * 400 + "]]", "row 0"),
        ("[1, 2]", "row 0"),
        ("[[0, 1, 2", "not valid JSON"),
        ("[" * 100_000, "not valid JSON"),
    ],
)
def test_text_rows_the_engine_could_not_read_are_refused_at_submit(rows: str, what: str) -> None:
    pointer, message = refusal(train(rows))
    assert pointer == "/input/data/rows" and what in message


def test_rows_the_schema_accepts_are_the_rows_the_engine_windows() -> None:
    rows = [(frame, agent, agent + 0.1 * frame, 0.05 * frame) for frame in range(30) for agent in range(3)]
    for value in (text(rows), json.dumps(rows)):
        TrajectoryTrainInput.model_validate(train(value))
        assert len(rows_dataset(parse_rows(value), "custom")) == 11


def test_fqa_options_whose_pair_tensors_would_not_fit_are_refused() -> None:
    big = {"decisions": 32, "key_dim": 32}
    pointer, message = refusal({"dataset": "eth_ucy", "model_options": big})
    assert pointer == "/input/model_options" and "GiB of pair tensors" in message
    # the defaults fit anywhere; custom data (up to 128 agents a window) leaves less room than the named sets
    TrajectoryTrainInput.model_validate(train("0 0 0 0"))
    wide = {"response_hidden": 256}
    TrajectoryTrainInput.model_validate({"dataset": "eth_ucy", "model_options": wide})
    assert refusal(train("0 0 0 0", model_options=wide))[0] == "/input/model_options"
    # no pair tensors: no check
    TrajectoryTrainInput.model_validate(
        {"dataset": "eth_ucy", "model_options": {**big, "interactions": False}}
    )
    TrajectoryTrainInput.model_validate(
        {"dataset": "eth_ucy", "model": "vlstm", "model_options": {"hidden": 512}}
    )


def test_the_schemas_copies_of_the_engines_constants_agree() -> None:
    assert trajectories.PAIR_BUDGET == batch.PAIR_BUDGET
    for job_type in ("matrix.solve", "continuous.solve"):
        assert JOB_TYPES[job_type].soft_time_limit_s == games.MAX_GAME_SECONDS


@pytest.mark.parametrize("model", [MatrixSolveInput, ContinuousSolveInput])
def test_the_game_budgets_have_a_bound_now(
    model: type[MatrixSolveInput] | type[ContinuousSolveInput],
) -> None:
    base: dict[str, Any] = {"payoff": [[1.0]]} if model is MatrixSolveInput else {"game": "concave_convex"}
    model.model_validate({**base, "max_seconds": games.MAX_GAME_SECONDS})
    with pytest.raises(ValidationError) as error:
        model.model_validate({**base, "max_seconds": games.MAX_GAME_SECONDS + 1})
    assert error.value.errors()[0]["loc"] == ("max_seconds",)
