"""Forest policies over HTTP: `policy.train` registers a policy, `/v1/models` lists it for its key
only, `forest.solve` with `algorithm: "policy"` answers with it (scored by the same exact evaluator
as `forest.evaluate`), and a policy that does not fit the request is a 422 at submit."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from clients import APIError, Client
from tests.service.test_bad_input import assert_problem
from tests.stack import Stack

TINY = {"forests": {"generated": 4, "validation": 1}, "training": {"episodes": 3, "forests_per_episode": 2}}


def submit(stack: Stack, job_type: str, input_: dict, key: str | None = None) -> httpx.Response:
    headers = {"X-API-Key": key} if key else {}
    return httpx.post(
        f"{stack.url}/v1/jobs", json={"type": job_type, "input": input_}, headers=headers, timeout=30
    )


@pytest.mark.slow
def test_train_a_policy_then_answer_for_a_forest_with_it(
    stack: Stack, client: Client, tmp_path: Path
) -> None:
    forest = client.forests.upload(preset="F1")
    held_out = {**TINY["forests"], "validation_uploaded": [forest.id]}  # one's own forest, held out
    job = client.jobs.create("policy.train", {"name": "tiny-policy", **TINY, "forests": held_out})
    trained = client.jobs.wait(job.id, timeout=300).output or {}
    assert trained["model"] == "tiny-policy" and trained["episodes"] == 3 and trained["forests"] == 4
    assert Image.open(io.BytesIO(client.jobs.artifact(job.id, "convergence.png"))).size[0] == 960
    assert any(event.type == "progress" for event in client.jobs.events(job.id))
    generated_row, uploaded_row = trained["validation"]
    assert generated_row["forest"] == "clusters:1004" and uploaded_row["forest"] == f"uploaded:{forest.id}"
    assert all(row["exploitability"] > 0 and row["ring_exploitability"] > 0 for row in trained["validation"])
    listed = {model.name: model for model in client.models.list()}
    info = listed["tiny-policy"]
    assert info.kind == "forest_policy" and info.source == "trained"
    assert (info.guards, info.lumberjacks) == (1, 1) and info.game == {
        "guard_radius": 0.1,
        "chop_radius": 0.04,
        "ambush_penalty": 4.0,
    }
    solution = client.solve_forest(forest, algorithm="policy", model="tiny-policy", timeout=120)
    assert (
        solution.algorithm == "policy" and solution.model_time_ms is not None and solution.model_time_ms > 0
    )
    # the held-out score is the answer forest.solve gives for that forest, on the same evaluator
    assert uploaded_row["exploitability"] == pytest.approx(solution.exploitability, rel=1e-9)
    samples = np.asarray(solution.defender.samples)
    assert samples.shape == (1000, 1, 2)
    # the answer's ε_D is the exact evaluator's on the policy's samples: forest.evaluate agrees
    evaluated = client.solve(
        "forest.evaluate", {"forest": forest.id, "defender": {"samples": samples.tolist()}}, timeout=120
    )
    assert solution.exploitability == pytest.approx(evaluated["exploitability"], rel=1e-9)
    assert solution.value == pytest.approx(-solution.exploitability)  # against its exact best response
    picture = Image.open(solution.save_plot(tmp_path / "strategy.png"))
    assert picture.size[0] > 0


@pytest.mark.slow
def test_a_refined_policy_answer_reports_its_steps_and_convergence(stack: Stack, client: Client) -> None:
    """`refine`: descent on this forest from the policy's answer, as a job with progress and the
    convergence artifact the iterative solvers save."""
    forest = client.forests.upload(preset="F3")
    shipped = {"algorithm": "policy", "model": "forest-policy-m1", "timeout": 120}
    instant = client.solve_forest(forest, **shipped)
    refined = client.solve_forest(forest, refine={"steps": 30}, **shipped)
    assert (refined.iterations, refined.stop_reason) == (30, "iterations")
    assert refined.exploitability < instant.exploitability
    assert refined.unrefined_exploitability == instant.exploitability and refined.refinement_kept
    assert refined.refined_exploitability == refined.exploitability
    assert instant.unrefined_exploitability is None and instant.refinement_kept is None
    image = client.jobs.artifact(refined.job_id, "convergence.png")
    assert Image.open(io.BytesIO(image)).size[0] > 0
    assert any(
        event.type == "progress" and "refining" in event.message
        for event in client.jobs.events(refined.job_id)
    )
    assert (
        client.solve_forest(forest, **shipped).exploitability == instant.exploitability
    )  # the same answer again
    one_view = client.solve_forest(forest, symmetries=1, **shipped)
    assert one_view.exploitability != instant.exploitability  # the default mixes 8 views
    assert one_view.defender.samples != instant.defender.samples


@pytest.mark.slow
def test_policies_that_do_not_fit_are_422_at_submit(stack: Stack, client: Client) -> None:
    client.train_policy(name="tiny-policy-2", timeout=300, **TINY)
    forest = client.forests.upload(preset="F2").id
    policy = {"forest": forest, "algorithm": "policy", "model": "tiny-policy-2"}
    cases = [
        ({**policy, "model": "no-such-policy"}, "/input/model", "model_not_found"),
        ({**policy, "guards": 2}, "/input/guards", "policy_mismatch"),
        ({**policy, "lumberjacks": 3}, "/input/lumberjacks", "policy_mismatch"),
        ({**policy, "params": {"ambush_penalty": 10}}, "/input/params/ambush_penalty", "policy_mismatch"),
        ({**policy, "model": "fqa-eth-ucy"}, "/input/model", "model_kind"),
        ({"forest": forest, "algorithm": "policy"}, "/input/model", None),
        ({"forest": forest, "algorithm": "dlp", "model": "tiny-policy-2"}, "/input/model", None),
        ({**policy, "policy_gradient": {"episodes": 10}}, "/input/policy_gradient", None),
        ({"forest": forest, "policy_gradient": {"episodes": 10}}, "/input/policy_gradient", None),
        ({"forest": forest, "refine": {"steps": 10}}, "/input/refine", None),
        ({**policy, "refine": {"steps": 2001}}, "/input/refine/steps", None),
        ({**policy, "refine": {"batch": 1}}, "/input/refine/batch", None),
        ({**policy, "refine": {"batch": 64}}, "/input/refine", None),  # settings without steps
        ({**policy, "symmetries": 3}, "/input/symmetries", None),
        ({**policy, "refine": {"steps": 10, "batch": 20}}, "/input/symmetries", None),  # 20 over 8 views
        ({"forest": forest, "symmetries": 4}, "/input/symmetries", None),
    ]
    for body, pointer, code in cases:
        problem = assert_problem(submit(stack, "forest.solve", body), 422, pointer)
        if code is not None:
            assert problem["code"] == code, problem
    predict = httpx.post(
        f"{stack.url}/v1/predictions",
        json={
            "model": "tiny-policy-2",
            "scene": {"agents": [{"id": "a", "positions": [[0.3 * t, 0] for t in range(8)]}]},
        },
    )
    assert_problem(predict, 422, "/model")
    for body, pointer, code in [
        ({"init_model": "no-such-policy"}, "/input/init_model", "model_not_found"),
        ({"init_model": "fqa-eth-ucy"}, "/input/init_model", "model_kind"),
        ({"init_model": "forest-policy-m8"}, "/input/guards", "policy_mismatch"),
        (
            {"init_model": "tiny-policy-2", "params": {"guard_radius": 0.2}},
            "/input/params/guard_radius",
            "policy_mismatch",
        ),
        (
            {"init_model": "tiny-policy-2", "training": {**TINY["training"], "pool": 1}},
            "/input/training/pool",
            "policy_mismatch",
        ),
    ]:
        problem = assert_problem(submit(stack, "policy.train", {**TINY, **body}), 422, pointer)
        assert problem["code"] == code, problem
    fresh_net_only = {**TINY["training"], "initial_deviation": 1.7}
    body = {**TINY, "init_model": "tiny-policy-2", "training": fresh_net_only}
    problem = assert_problem(submit(stack, "policy.train", body), 422, "/input/init_model")
    assert problem["code"] == "validation_error", problem
    assert "initial_deviation" in problem["errors"][0]["message"], problem
    same_pool = {**TINY, "training": {**TINY["training"], "pool": 3}}  # tiny-policy-2's, so accepted
    tuned = client.train_policy(name="tiny-policy-3", init_model="tiny-policy-2", timeout=300, **same_pool)
    assert tuned["episodes"] == 3
    tuned_info = {model.name: model for model in client.models.list()}["tiny-policy-3"]
    assert tuned_info.dataset is not None and tuned_info.dataset.endswith("from tiny-policy-2")
    reserved = assert_problem(submit(stack, "policy.train", {"name": "fqa-eth-ucy"}), 422, "/input/name")
    assert reserved["code"] == "model_name_reserved"
    for training in ({"symmetries": 8, "batch": 60}, {"symmetries": 8, "trainer": "exact"}):
        assert_problem(submit(stack, "policy.train", {**TINY, "training": training}), 422, "/input/training")
    too_big = {"forests": {"generated": 500}, "training": {"trainer": "exact", "memory": 5000}}  # 2.5M games
    problem = assert_problem(submit(stack, "policy.train", too_big), 422, "/input")
    assert "stored games" in problem["errors"][0]["message"], problem
    for training, setting in (
        ({"memory": 300}, "memory"),  # descent keeps no memory
        ({"trainer": "optgradfp", "response_samples": 50}, "response_samples"),
        ({"trainer": "exact", "softness": 0.3}, "softness"),
    ):
        problem = assert_problem(
            submit(stack, "policy.train", {**TINY, "training": training}), 422, "/input/training"
        )
        assert problem["errors"][0]["message"].find(f"{setting} is for the") >= 0, problem
    missing = {"forests": {"generated": 0, "uploaded": ["00000000-0000-4000-8000-000000000000"]}}
    assert_problem(submit(stack, "policy.train", missing), 422, "/input/forests/uploaded/0")
    unknown = {"forests": {"generated": 2, "validation_uploaded": ["00000000-0000-4000-8000-000000000000"]}}
    assert_problem(submit(stack, "policy.train", unknown), 422, "/input/forests/validation_uploaded/0")
    mine = client.forests.upload(preset="F2").id
    trained_on = {"forests": {"generated": 0, "uploaded": [mine], "validation_uploaded": [mine]}}
    assert_problem(submit(stack, "policy.train", trained_on), 422, "/input/forests/validation_uploaded")
    with pytest.raises(APIError) as error:
        client.train_policy(guards=17)
    assert error.value.status == 422


@pytest.mark.slow
def test_a_policy_belongs_to_the_key_that_trained_it(keyed_stack: Stack) -> None:
    with Client(keyed_stack.url, api_key="alice-key", poll_interval=0.05) as alice:
        alice.train_policy(name="alice-policy", timeout=300, **TINY)
        forest = alice.forests.upload(preset="F1").id
        assert "alice-policy" in {model.name for model in alice.models.list()}
    with Client(keyed_stack.url, api_key="bob-key", poll_interval=0.05) as bob:
        names = {model.name for model in bob.models.list()}
        assert "alice-policy" not in names and "fqa-eth-ucy" in names  # shipped models stay global
        with pytest.raises(APIError) as error:
            bob.models.get("alice-policy")
        assert error.value.status == 404
        bobs_forest = bob.forests.upload(preset="F1").id
    body = {"forest": bobs_forest, "algorithm": "policy", "model": "alice-policy"}
    problem = assert_problem(submit(keyed_stack, "forest.solve", body, key="bob-key"), 422, "/input/model")
    assert problem["code"] == "model_not_found"
    # names are per key: bob may have an "alice-policy" of his own, beside alice's
    with Client(keyed_stack.url, api_key="bob-key", poll_interval=0.05) as bob:
        bob.train_policy(name="alice-policy", timeout=300, **TINY)
        bobs = bob.models.get("alice-policy")
    with Client(keyed_stack.url, api_key="alice-key", poll_interval=0.05) as alice:
        assert alice.models.get("alice-policy").created_at != bobs.created_at
    httpx.delete(f"{keyed_stack.url}/v1/models/alice-policy", headers={"X-API-Key": "bob-key"})
    assert forest != bobs_forest
    deleting = httpx.delete(f"{keyed_stack.url}/v1/models/alice-policy", headers={"X-API-Key": "bob-key"})
    assert_problem(deleting, 404)
    shipped = httpx.delete(f"{keyed_stack.url}/v1/models/fqa-eth-ucy", headers={"X-API-Key": "bob-key"})
    assert_problem(shipped, 409)
    with Client(keyed_stack.url, api_key="alice-key", poll_interval=0.05) as alice:
        alice.models.delete("alice-policy")
        assert "alice-policy" not in {model.name for model in alice.models.list()}
        with pytest.raises(APIError) as error:
            alice.models.delete("alice-policy")
        assert error.value.status == 404


@pytest.mark.parametrize(
    ("name", "resources", "penalty"), [("forest-policy-m1", 1, 4.0), ("forest-policy-m8", 8, 10.0)]
)
def test_the_shipped_policies_answer_right_after_start(
    client: Client, name: str, resources: int, penalty: float
) -> None:
    shipped = {model.name: model for model in client.models.list() if model.kind == "forest_policy"}
    assert name in shipped and shipped[name].game == {
        "guard_radius": 0.1,
        "chop_radius": 0.04,
        "ambush_penalty": penalty,
    }
    forest = client.forests.upload(preset="F3")
    solution = client.solve_forest(
        forest,
        algorithm="policy",
        model=name,
        guards=resources,
        lumberjacks=resources,
        ambush_penalty=penalty,
        timeout=120,
    )
    assert solution.exploitability > 0
    assert np.asarray(solution.defender.samples).shape == (1000, resources, 2)
    assert solution.value == pytest.approx(-solution.exploitability)
