"""Forests over HTTP: uploads (image, tree list, preset), renderings, bad inputs, and solving."""

from __future__ import annotations

import io
import struct
import threading
import time
import uuid
import zlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import anyio
import httpx
import numpy as np
import pytest
from PIL import Image
from starlette.applications import Starlette

from clients import APIError, Client
from core.config import Settings
from tests.service.test_bad_input import assert_problem
from tests.stack import Stack


def png(width: int, height: int, fill: int = 0) -> bytes:
    buffer = io.BytesIO()
    Image.new("L", (width, height), fill).save(buffer, format="PNG")
    return buffer.getvalue()


def bomb_header(width: int, height: int) -> bytes:
    """A PNG that claims to be width × height: a valid IHDR, then a tiny (bogus) IDAT."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = chunk(b"IDAT", zlib.compress(b"\0" * 64))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + idat + chunk(b"IEND", b"")


def jpeg(width: int, height: int, progressive: bool = False) -> bytes:
    noise = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(noise).save(buffer, format="JPEG", progressive=progressive, quality=90)
    return buffer.getvalue()


def many_scan_jpeg(scans: int) -> bytes:
    """A progressive JPEG whose last (small, refining) scan is repeated: each copy is decoded anew."""
    base = jpeg(64, 64, progressive=True)
    last = base.rfind(b"\xff\xda")
    return base[:-2] + base[last:-2] * scans + b"\xff\xd9"


def upload(stack: Stack, data: bytes, name: str = "forest.png", **fields: str) -> httpx.Response:
    return httpx.post(
        f"{stack.url}/v1/forests", files={"file": (name, data, "image/png")}, data=fields, timeout=30
    )


def test_upload_an_image_any_aspect(stack: Stack) -> None:
    image = Image.new("L", (300, 200), 255)
    image.paste(0, (125, 75, 175, 125))  # a dark square in the middle: trees there
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG")
    response = upload(stack, buffer.getvalue(), "forest.jpg", trees_total="5000")
    assert response.status_code == 201, response.text
    forest = response.json()
    assert forest["kind"] == "image" and forest["trees_total"] == 5000 and forest["grid_size"] == 200
    rendering = httpx.get(f"{stack.url}{forest['urls']['image']}")
    assert rendering.headers["content-type"] == "image/png"
    picture = Image.open(io.BytesIO(rendering.content))
    assert picture.size == (480, 480)
    centre, edge = picture.getpixel((240, 240)), picture.getpixel((240, 60))
    assert centre[1] < edge[1]  # denser (darker green) in the middle


def test_upload_trees_and_presets(stack: Stack) -> None:
    trees = httpx.post(f"{stack.url}/v1/forests", json={"trees": [[0.1, 0.2], [-0.5, 0.5]]})
    assert trees.status_code == 201 and trees.json()["tree_count"] == 2 and trees.json()["trees_total"] == 2
    preset = httpx.post(f"{stack.url}/v1/forests", json={"preset": "F3"})
    assert preset.status_code == 201 and preset.json()["preset"] == "F3"
    got = httpx.get(f"{stack.url}/v1/forests/{preset.json()['id']}")
    assert got.json()["trees_total"] == pytest.approx(10_000)
    assert httpx.get(f"{stack.url}/v1/forests/{trees.json()['id']}/image.png").status_code == 200


@pytest.mark.parametrize(
    ("data", "status"),
    [
        (b"this is not an image", 415),
        (png(1, 1), 422),
        (bomb_header(50_000, 50_000), 422),
        (png(64, 64)[:60], 422),
    ],
    ids=["not-an-image", "1x1", "50k-header", "truncated"],
)
def test_bad_images_are_4xx(stack: Stack, data: bytes, status: int) -> None:
    assert_problem(upload(stack, data), status, "/file")


def test_bad_tree_lists_and_presets_name_the_field(stack: Stack) -> None:
    def post(body: object) -> httpx.Response:
        return httpx.post(f"{stack.url}/v1/forests", json=body)

    assert_problem(post({"trees": []}), 422, "/trees")
    outside = assert_problem(post({"trees": [[0, 0], [0.5, 0.5], [0.9, 0.9]]}), 422, "/trees/2")
    assert "tree 2" in outside["detail"]
    nan = httpx.post(
        f"{stack.url}/v1/forests",
        content=b'{"trees": [[0, NaN]]}',
        headers={"content-type": "application/json"},
    )
    assert_problem(nan, 422, "/trees/0/1")
    assert_problem(post({"preset": "F9"}), 422, "/preset")
    assert_problem(post({"preset": "F1", "trees": [[0, 0]]}), 422)
    text = httpx.post(f"{stack.url}/v1/forests", content=b"x", headers={"content-type": "text/plain"})
    assert_problem(text, 415)


def test_forest_jobs_check_their_inputs(stack: Stack, client: Client) -> None:
    forest = client.forests.upload(preset="F2")

    def post(input_: dict) -> httpx.Response:
        return httpx.post(f"{stack.url}/v1/jobs", json={"type": "forest.solve", "input": input_})

    assert_problem(post({"forest": forest.id, "guards": 0}), 422, "/input/guards")
    assert_problem(post({"forest": forest.id, "guards": 65}), 422, "/input/guards")
    assert_problem(post({"forest": forest.id, "algorithm": "dlp", "guards": 2}), 422, "/input/guards")
    assert_problem(post({"forest": forest.id, "guards": 17}), 422, "/input/guards")  # deepfp: m <= 16
    assert_problem(
        post({"forest": forest.id, "algorithm": "double_oracle", "guards": 2}), 422, "/input/guards"
    )
    double_oracle = {"forest": forest.id, "algorithm": "double_oracle", "lumberjacks": 17}
    assert_problem(post(double_oracle), 422, "/input/lumberjacks")
    assert_problem(
        post({"forest": forest.id, "algorithm": "double_oracle", "double_oracle": {"max_seconds": 601}}),
        422,
        "/input/double_oracle/max_seconds",
    )
    assert_problem(post({"forest": forest.id, "deepfp": {"games": 5}}), 422, "/input/deepfp/games")
    assert_problem(
        post({"forest": forest.id, "deepfp": {"reward_model": "exact"}}), 422, "/input/deepfp/reward_model"
    )
    unknown = "00000000-0000-4000-8000-000000000000"
    assert assert_problem(post({"forest": unknown}), 422, "/input/forest")["code"] == "forest_not_found"
    assert_problem(
        post({"forest": forest.id, "params": {"guard_radius": -1}}), 422, "/input/params/guard_radius"
    )


@pytest.mark.slow
def test_solve_a_forest_with_dlp_and_evaluate_its_strategy(client: Client, tmp_path: Path) -> None:
    forest = client.forests.upload(preset="F1")
    solution = client.solve_forest(forest, guards=1, lumberjacks=1, algorithm="dlp", timeout=240)
    assert len(solution.defender.samples) == 1000 and solution.defender.coordinates == "polar"
    assert solution.lp_value is not None
    assert -solution.lp_value - 0.5 <= solution.exploitability <= 1.25 * -solution.lp_value
    # one guard: the gap is certified, and brackets the value
    assert solution.gap_certified and solution.duality_gap >= 0
    assert solution.duality_gap == pytest.approx(solution.exploitability + solution.attacker_exploitability)
    assert solution.value_bounds == pytest.approx(
        [-solution.exploitability, solution.attacker_exploitability]
    )
    assert solution.value_bounds[0] <= solution.lp_value + 2.0  # DLP's bins average within a bin
    assert np.asarray(solution.bin_probabilities).shape == (72, 20)
    assert np.asarray(solution.defender.density[0]).sum() == pytest.approx(1.0)
    plot = solution.save_plot(tmp_path / "strategy.png")
    assert Image.open(plot).size == (720, 720)
    # the evaluator reproduces ε_D when given the same pair (a solve scores the attacker's stops too)
    pair = {
        "defender": {"samples": solution.defender.samples},
        "attacker": {"samples": solution.attacker.samples},
    }
    scored = client.solve("forest.evaluate", {"forest": forest.id, "lumberjacks": 1, **pair}, timeout=120)
    assert scored["exploitability"] == pytest.approx(solution.exploitability, rel=1e-6)


@pytest.mark.slow
def test_the_double_oracle_certifies_its_answer_on_clustered_f5(client: Client, tmp_path: Path) -> None:
    forest = client.forests.upload(preset="F5")
    solution = client.solve_forest(forest, algorithm="double_oracle", lumberjacks=2, timeout=240)
    assert solution.algorithm == "double_oracle" and solution.stop_reason == "converged"
    assert solution.gap_certified and 0 <= solution.duality_gap <= 0.01 * abs(solution.value)
    lower, upper = solution.value_bounds
    assert lower == pytest.approx(-solution.exploitability) and upper == solution.attacker_exploitability
    assert lower <= solution.value <= upper
    # the exact mixes the samples round, and their own certificate
    support = solution.support
    assert sum(support.guard_probabilities) == pytest.approx(1.0)
    assert sum(support.stop_probabilities) == pytest.approx(1.0)
    assert 0 <= support.duality_gap <= 0.01 * abs(solution.value)
    assert np.asarray(solution.attacker.samples).shape == (20_000, 2, 2)  # at least 20,000 samples of a mix
    reported = [e.data for e in client.jobs.events(solution.job_id) if e.type == "progress"]
    assert any("screening_gap" in data for data in reported)
    picture = Image.open(solution.save_plot(tmp_path / "convergence.png", name="convergence.png"))
    assert picture.size[0] == 960
    # the evaluator, given both sides, reproduces the certificate
    scored = client.solve(
        "forest.evaluate",
        {
            "forest": forest.id,
            "lumberjacks": 2,
            "defender": {"samples": solution.defender.samples},
            "attacker": {"samples": solution.attacker.samples},
        },
        timeout=120,
    )
    assert scored["exploitability"] == pytest.approx(solution.exploitability, rel=1e-6)
    assert scored["attacker_exploitability"] == pytest.approx(solution.attacker_exploitability, rel=1e-6)
    assert scored["duality_gap"] == pytest.approx(solution.duality_gap, abs=1e-6)
    assert scored["gap_certified"] and scored["value"] == pytest.approx(solution.value, rel=1e-6)


def test_evaluate_rejects_malformed_samples(client: Client) -> None:
    forest = client.forests.upload(trees=[[0.0, 0.0]])
    with pytest.raises(APIError) as error:
        client.jobs.create("forest.evaluate", {"forest": forest.id, "defender": {"samples": [[[1.5, 0.0]]]}})
    assert error.value.problem.errors[0].pointer.startswith("/input/defender")
    assert "radius 1.5" in error.value.problem.errors[0].message


def test_size_limits_of_uploads(stack: Stack) -> None:
    largest = Image.new("L", (4096, 4096), 255)
    largest.paste(0, (1800, 1800, 2300, 2300))
    buffer = io.BytesIO()
    largest.save(buffer, format="PNG")
    assert upload(stack, buffer.getvalue()).status_code == 201
    assert_problem(upload(stack, png(4097, 16)), 422, "/file")
    rng = np.random.default_rng(0)
    radius, angle = np.sqrt(rng.uniform(0, 0.99, 100_000)), rng.uniform(0, 2 * np.pi, 100_000)
    trees = np.stack((radius * np.cos(angle), radius * np.sin(angle)), -1).round(6).tolist()
    accepted = httpx.post(f"{stack.url}/v1/forests", json={"trees": trees}, timeout=60)
    assert accepted.status_code == 201 and accepted.json()["tree_count"] == 100_000
    too_many = httpx.post(f"{stack.url}/v1/forests", json={"trees": [*trees, [0.0, 0.0]]}, timeout=60)
    assert_problem(too_many, 422, "/trees")


def test_images_with_alpha_16_bit_or_no_trees_in_the_disk(stack: Stack) -> None:
    def encoded(image: Image.Image) -> bytes:
        buffer = io.BytesIO()
        image.save(buffer, format="PNG")
        return buffer.getvalue()

    transparent = Image.new("RGBA", (64, 64), (0, 0, 0, 0))  # transparent black: no trees, not all trees
    transparent.paste((0, 0, 0, 255), (24, 24, 40, 40))
    assert upload(stack, encoded(transparent)).status_code == 201
    gradient = Image.fromarray(
        np.tile(np.linspace(0, 65535, 64), (64, 1)).astype(np.uint16)
    )  # a 16-bit grey ramp
    assert gradient.mode.startswith("I;16")
    assert upload(stack, encoded(gradient)).status_code == 201
    ring = Image.new("L", (200, 200), 0)  # dark corners, a white disk: no trees inside the forest
    from PIL import ImageDraw

    ImageDraw.Draw(ring).ellipse((-4, -4, 203, 203), fill=255)
    assert_problem(upload(stack, encoded(ring)), 422, "/file")


def test_a_jpeg_with_many_scans_is_refused_before_decoding_and_a_progressive_one_is_read() -> None:
    from media.images import MAX_JPEG_SCANS, ForestImageError, density_from_image, jpeg_scans

    assert jpeg_scans(jpeg(64, 64)) == 1 and 6 <= jpeg_scans(jpeg(64, 64, progressive=True)) <= MAX_JPEG_SCANS
    assert density_from_image(jpeg(300, 200, progressive=True)).shape == (200, 200)
    exif = Image.new("RGB", (64, 64)).getexif()
    exif[0x010E] = "\xff\xda" * 50  # marker bytes inside an APP1 segment are no scans
    buffer = io.BytesIO()
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(buffer, format="JPEG", exif=exif)
    assert jpeg_scans(buffer.getvalue()) == 1
    bomb = many_scan_jpeg(5000)
    assert jpeg_scans(bomb) > 5000
    started = time.perf_counter()
    with pytest.raises(ForestImageError, match="scans"):
        density_from_image(bomb)
    assert time.perf_counter() - started < 0.1  # counted from the markers, never decoded


def test_a_many_scan_jpeg_upload_is_422_and_does_not_hold_up_another_upload(stack: Stack) -> None:
    problem = assert_problem(upload(stack, many_scan_jpeg(5000), name="bomb.jpg"), 422, "/file")
    assert "scans" in problem["detail"] or "scans" in problem["errors"][0]["message"]
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            upload(stack, many_scan_jpeg(5000), name="bomb.jpg")

    with ThreadPoolExecutor(2) as pool:
        floods = [pool.submit(flood) for _ in range(2)]
        try:
            times = []
            for _ in range(20):
                started = time.perf_counter()
                assert upload(stack, png(64, 64)).status_code == 201
                times.append(time.perf_counter() - started)
        finally:
            stop.set()
        for running in floods:
            running.result()
    assert max(times) < 0.5, times  # the drill: 20.6 s behind two such decodes; 40-87 ms here


def test_density_from_images_keeps_alpha_and_16_bit_ranges() -> None:
    from media.images import density_from_image

    gradient = Image.fromarray(np.tile(np.linspace(0, 65535, 200), (200, 1)).astype(np.uint16))
    buffer = io.BytesIO()
    gradient.save(buffer, format="PNG")
    density = density_from_image(buffer.getvalue(), "bright")
    assert density[100, 30] < 0.25 < 0.75 < density[100, 170]  # the ramp survives, not clipped to white
    clear = Image.new("RGBA", (64, 64), (0, 0, 0, 0))
    buffer = io.BytesIO()
    clear.save(buffer, format="PNG")
    assert density_from_image(buffer.getvalue(), "dark").max() == 0.0  # transparent = no trees


@pytest.mark.slow
def test_solve_a_forest_with_deepfp_reports_progress_and_plots(client: Client, tmp_path: Path) -> None:
    forest = client.forests.upload(preset="F3")
    settings = {"games": 2000, "evaluate_every": 500, "evaluation_samples": 500}
    solution = client.solve_forest(forest, guards=2, lumberjacks=2, deepfp=settings, timeout=300)
    assert solution.algorithm == "deepfp" and solution.games == 2000 and solution.stop_reason == "iterations"
    assert np.asarray(solution.defender.samples).shape == (1000, 2, 2)  # the belief as `samples` samples
    assert np.asarray(solution.attacker.samples).shape == (1000, 2, 2)
    assert [point["games"] for point in solution.convergence] == [500, 1000, 1500, 2000, 2000]
    assert solution.exploitability == pytest.approx(solution.convergence[-1]["exploitability"])
    assert solution.value == pytest.approx(solution.convergence[-1]["reward_defender"])
    assert solution.timings["oracle"] > 0 and solution.timings["evaluation"] > 0
    # the belief reweighted after play: kept only if less exploitable than as played, once rounded
    assert "reweighting" in solution.timings and solution.belief_exploitability is not None
    assert solution.exploitability <= solution.belief_exploitability
    # two guards: ε_A comes from the greedy oracle, so the gap is an estimate, not a certificate
    assert solution.gap_certified is False and solution.value_bounds is None
    assert solution.duality_gap == pytest.approx(solution.exploitability + solution.attacker_exploitability)
    assert np.asarray(solution.defender_best_response).shape == (2, 2)
    reported = [e.data for e in client.jobs.events(solution.job_id) if e.type == "progress"]
    assert any("exploitability" in data for data in reported)
    picture = Image.open(solution.save_plot(tmp_path / "convergence.png", name="convergence.png"))
    assert picture.size[0] == 960
    pair = {
        "defender": {"samples": solution.defender.samples},
        "attacker": {"samples": solution.attacker.samples},
    }
    scored = client.solve("forest.evaluate", {"forest": forest.id, "lumberjacks": 2, **pair}, timeout=120)
    assert scored["exploitability"] == pytest.approx(solution.exploitability, rel=1e-6)


@pytest.mark.slow
def test_a_deepfp_solve_stopped_by_its_wall_clock_budget_returns_its_strategy(client: Client) -> None:
    forest = client.forests.upload(preset="F2")
    settings = {"games": 400_000, "max_seconds": 3, "evaluate_every": 0}
    solution = client.solve_forest(forest, deepfp=settings, timeout=120, samples=1000)
    assert solution.stop_reason == "time" and 10 < solution.games < 400_000
    assert len(solution.defender.samples) == 1000 and solution.exploitability > 0


def test_solve_a_forest_with_optgradfp_reports_obu_progress_and_plots(client: Client, tmp_path: Path) -> None:
    forest = client.forests.upload(preset="F1")
    settings = {"episodes": 40, "policy": "free"}
    solution = client.solve_forest(
        forest, guards=2, lumberjacks=2, algorithm="optgradfp", policy_gradient=settings, timeout=300
    )
    assert solution.algorithm == "optgradfp" and solution.iterations == 40
    assert solution.stop_reason == "iterations"
    assert np.asarray(solution.defender.samples).shape == (1000, 2, 2)
    assert np.asarray(solution.attacker.samples).shape == (1000, 2, 2)
    # OBU is the thesis's weak stand-in for ε_D, reported beside the exact number
    assert solution.opponent_best_response_utility is not None
    assert 0 < solution.opponent_best_response_utility <= solution.exploitability
    assert solution.duality_gap == pytest.approx(solution.exploitability + solution.attacker_exploitability)
    assert solution.convergence[-1]["iteration"] == 40 and "obu" in solution.convergence[-1]
    reported = [e.data for e in client.jobs.events(solution.job_id) if e.type == "progress"]
    assert any("obu" in data for data in reported)
    picture = Image.open(solution.save_plot(tmp_path / "convergence.png", name="convergence.png"))
    assert picture.size[0] == 960
    with pytest.raises(APIError) as problem:  # n_s caps the memory: at most 5,000 episodes × 50
        client.solve_forest(forest, algorithm="ca", policy_gradient={"episodes": 40, "samples": 51})
    errors = problem.value.problem.errors or []
    assert problem.value.status == 422 and errors[0].pointer.endswith("/samples")


def test_continuous_deepfp_job_reaches_the_equilibrium(client: Client) -> None:
    output = client.solve(
        "continuous.solve",
        {
            "game": "concave_convex",
            "algorithm": "deepfp",
            "best_responses": ["oracle", "oracle"],
            "iterations": 3000,
        },
        timeout=120,
    )
    assert output["distance"] < 0.01 and output["iterations"] == 3000


# --- upload hardening: decode concurrency, formats, oversize bodies, delete, the per-key quota ----------

LIMITED_BODY_BYTES = 64 * 1024
LIMITED_KEYS = ("quota-key", "race-key", "decode-key", "body-key", "rate-key")


@pytest.fixture(scope="module")
def limited_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A service with small limits (64 KiB bodies, 3 forests a key, one decode at a time) and a key
    per test, so no test's forests count against another's quota."""
    env = {
        "INTERPLAY_API_KEYS": ",".join(LIMITED_KEYS),
        "INTERPLAY_MAX_BODY_BYTES": str(LIMITED_BODY_BYTES),
        "INTERPLAY_MAX_FORESTS": "3",
        "INTERPLAY_MAX_UPLOAD_DECODES": "1",
        "INTERPLAY_UPLOAD_RATE": "0.05",  # 20 at once (the default burst), then one per 20 s
        "INTERPLAY_PREDICTOR": "0",
    }
    service = Stack(tmp_path_factory.mktemp("limited"), env=env).start()
    yield service
    service.stop()


def encoded(image: Image.Image, format_: str, **options: object) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=format_, **options)
    return buffer.getvalue()


def a_forest_picture(mode: str = "L") -> Image.Image:
    """64² white with a dark square in the middle: trees there."""
    image = Image.new(mode, (64, 64), "white")
    image.paste("black", (24, 24, 40, 40))
    return image


def keyed_upload(stack: Stack, key: str, data: bytes | None = None) -> httpx.Response:
    """An image upload (a small PNG unless `data`) as the key's holder."""
    return httpx.post(
        f"{stack.url}/v1/forests",
        files={"file": ("forest.png", data or encoded(a_forest_picture(), "PNG"), "image/png")},
        headers={"Authorization": f"Bearer {key}"},
        timeout=60,
    )


def test_image_decodes_are_bounded_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    from service.routes import forests as routes

    app = Starlette()
    app.state.settings = Settings(max_upload_decodes=2)
    running, peak, lock = 0, 0, threading.Lock()

    def slow_decode(data: bytes, trees_are: str) -> np.ndarray:
        nonlocal running, peak
        with lock:
            running += 1
            peak = max(peak, running)
        time.sleep(0.2)
        with lock:
            running -= 1
        return np.zeros((2, 2))

    monkeypatch.setattr(routes, "density_from_image", slow_decode)

    async def six_uploads() -> None:  # of six keys: one key decodes one at a time
        async with anyio.create_task_group() as group:
            for index in range(6):
                group.start_soon(routes.decode, app, b"", "dark", f"owner-{index}")

    started = time.monotonic()
    anyio.run(six_uploads)
    assert peak == 2  # six decodes, two at a time: the others waited their turn
    assert time.monotonic() - started >= 0.55
    limiter = routes.decode_limiter(app)
    assert limiter is routes.decode_limiter(app) and limiter.total_tokens == 2  # one per process


def test_one_keys_uploads_cannot_take_every_decoder(monkeypatch: pytest.MonkeyPatch) -> None:
    """Key A sends four slow images at once, then key B one: B's decode takes the second decoder at
    once instead of waiting behind A's queue, and A never decodes two at a time."""
    from service.routes import forests as routes

    app = Starlette()
    app.state.settings = Settings(max_upload_decodes=2)
    running: dict[str, int] = {"a": 0, "b": 0}
    peak_a, finished, lock = 0, [], threading.Lock()

    def slow_decode(data: bytes, trees_are: str) -> np.ndarray:
        nonlocal peak_a
        owner = data.decode()
        with lock:
            running[owner] += 1
            peak_a = max(peak_a, running["a"])
        time.sleep(0.2)
        with lock:
            running[owner] -= 1
            finished.append(owner)
        return np.zeros((2, 2))

    monkeypatch.setattr(routes, "density_from_image", slow_decode)

    async def uploads() -> None:
        async with anyio.create_task_group() as group:
            for _ in range(4):
                group.start_soon(routes.decode, app, b"a", "dark", "a")
            await anyio.sleep(0.05)
            group.start_soon(routes.decode, app, b"b", "dark", "b")

    anyio.run(uploads)
    assert peak_a == 1
    assert finished.index("b") <= 1, finished  # with the first of A's, not after all four


def test_a_keys_uploads_are_rate_limited_before_their_bodies_are_read(limited_stack: Stack) -> None:
    """20 uploads at once (even refused ones: each spent its token before its body was read), then
    429 with Retry-After; another key's uploads go on."""
    statuses = []
    for _ in range(21):
        response = httpx.post(
            f"{limited_stack.url}/v1/forests",
            content=b"{not json",
            headers={"Authorization": "Bearer rate-key", "Content-Type": "application/json"},
        )
        statuses.append(response.status_code)
    assert statuses[:20] == [400] * 20 and statuses[20] == 429, statuses
    assert response.json()["code"] == "rate_limited" and int(response.headers["Retry-After"]) >= 1
    assert "forest uploads" in response.json()["detail"]
    other = keyed_upload(limited_stack, "body-key")  # its own bucket
    assert other.status_code == 201, other.text
    deleted = httpx.delete(
        f"{limited_stack.url}/v1/forests/{other.json()['id']}", headers={"Authorization": "Bearer body-key"}
    )
    assert deleted.status_code == 204


def test_uploads_wait_for_the_decode_limit_and_all_succeed(limited_stack: Stack) -> None:
    """With one decode at a time, concurrent uploads queue for it; none is refused or lost."""
    pictures = [
        encoded(a_forest_picture(), "PNG"),
        encoded(a_forest_picture("RGB"), "JPEG"),
        encoded(Image.new("L", (1024, 1024), 0), "PNG"),
    ]
    with ThreadPoolExecutor(3) as pool:
        responses = list(pool.map(lambda data: keyed_upload(limited_stack, "decode-key", data), pictures))
    assert [response.status_code for response in responses] == [201, 201, 201], [r.text for r in responses]


def gif_header(width: int, height: int) -> bytes:
    """A GIF that claims width × height (a logical screen, one image descriptor, a tiny LZW stream)."""
    screen = struct.pack("<HHBBB", width, height, 0, 0, 0)
    descriptor = b"," + struct.pack("<HHHHB", 0, 0, width, height, 0)
    return b"GIF89a" + screen + descriptor + b"\x02\x02\x44\x01\x00;"


def bmp_header(width: int, height: int) -> bytes:
    """A BMP file and info header that claim width × height, and no pixels."""
    info = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, 0, 0, 0, 0, 0)
    return b"BM" + struct.pack("<IHHI", 14 + len(info), 0, 0, 14 + len(info)) + info


@pytest.mark.parametrize(
    ("data", "seen"),
    [
        (encoded(a_forest_picture(), "GIF"), "GIF"),
        (encoded(a_forest_picture(), "BMP"), "BMP"),
        (encoded(a_forest_picture(), "TIFF"), "TIFF"),
        (encoded(a_forest_picture(), "WEBP"), "WebP"),
        # Headers that Pillow's GIF and BMP parsers would read as decompression bombs (a 422): they are
        # never parsed at all, only PNG's and JPEG's plugin see an upload.
        (gif_header(65535, 65535), "GIF"),
        (bmp_header(100_000, 100_000), "BMP"),
    ],
    ids=["gif", "bmp", "tiff", "webp", "gif-bomb-header", "bmp-bomb-header"],
)
def test_only_png_and_jpeg_are_parsed(stack: Stack, data: bytes, seen: str) -> None:
    problem = assert_problem(upload(stack, data), 415, "/file")
    assert problem["code"] == "unsupported_media_type"
    assert "PNG or JPEG" in problem["detail"] and seen in problem["detail"], problem


def test_png_jpeg_and_a_phones_mpo_jpeg_are_accepted(stack: Stack) -> None:
    picture, other = a_forest_picture("RGB"), Image.new("RGB", (64, 64), "white")
    mpo = encoded(picture, "MPO", save_all=True, append_images=[other])
    assert Image.open(io.BytesIO(mpo)).format == "MPO"  # what a phone's camera writes
    for data in (encoded(picture, "PNG"), encoded(picture, "JPEG"), mpo):
        response = upload(stack, data)
        assert response.status_code == 201, response.text
    rendering = Image.open(io.BytesIO(httpx.get(f"{stack.url}{response.json()['urls']['image']}").content))
    green = np.asarray(rendering.convert("RGB"))[:, :, 1]
    assert green[240, 240] < green[60, 240]  # the MPO's first picture is the forest (its second is blank)


def test_an_oversize_chunked_multipart_upload_is_413(limited_stack: Stack) -> None:
    boundary = "interplay-test-boundary"
    head = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.png"\r\n'
        "Content-Type: image/png\r\n\r\n"
    ).encode()

    def body() -> Iterator[bytes]:  # a generator: httpx sends it chunked, with no Content-Length
        yield head
        for _ in range(16):  # 256 KiB of file, four times the limit
            yield b"\0" * 16384
        yield f"\r\n--{boundary}--\r\n".encode()

    response = httpx.post(
        f"{limited_stack.url}/v1/forests",
        content=body(),
        headers={
            "Content-Type": f"multipart/form-data; boundary={boundary}",
            "Authorization": "Bearer body-key",
        },
        timeout=30,
    )
    assert "content-length" not in response.request.headers
    assert response.request.headers["transfer-encoding"] == "chunked"
    problem = assert_problem(response, 413)
    assert problem["code"] == "body_too_large" and str(LIMITED_BODY_BYTES) in problem["detail"]
    # the same body with its Content-Length is refused before it is read, alike
    declared = httpx.post(
        f"{limited_stack.url}/v1/forests",
        content=b"".join(body()),
        headers={
            "Content-Type": f"multipart/form-data; boundary={boundary}",
            "Authorization": "Bearer body-key",
        },
        timeout=30,
    )
    assert assert_problem(declared, 413)["code"] == "body_too_large"


def test_delete_a_forest_of_ones_own_only(keyed_stack: Stack) -> None:
    with (
        Client(keyed_stack.url, api_key="alice-key") as alice,
        Client(keyed_stack.url, api_key="bob-key") as bob,
    ):
        forest = alice.forests.upload(preset="F1")
        for call in (bob.forests.delete, bob.forests.get):
            with pytest.raises(APIError) as error:
                call(forest.id)
            assert error.value.status == 404 and error.value.problem.code == "forest_not_found"
        assert alice.forests.get(forest.id) == forest  # bob's delete touched nothing
        url = f"{keyed_stack.url}/v1/forests/{forest.id}"
        deleted = httpx.delete(url, headers={"Authorization": "Bearer alice-key"})
        assert deleted.status_code == 204 and deleted.content == b""
        for response in (
            httpx.get(url, headers={"Authorization": "Bearer alice-key"}),
            httpx.get(f"{url}/image.png", headers={"Authorization": "Bearer alice-key"}),
            httpx.delete(url, headers={"Authorization": "Bearer alice-key"}),  # gone: deleted once
            httpx.delete(
                f"{keyed_stack.url}/v1/forests/{uuid.uuid4()}", headers={"Authorization": "Bearer alice-key"}
            ),
        ):
            assert assert_problem(response, 404)["code"] == "forest_not_found"
        assert httpx.delete(url).status_code == 401
        again = alice.forests.upload(trees=[[0.0, 0.0]])
        alice.forests.delete(again.id)  # the client's way
        with pytest.raises(APIError):
            alice.forests.get(again.id)


def test_a_key_keeps_at_most_max_forests(limited_stack: Stack) -> None:
    with Client(limited_stack.url, api_key="quota-key") as client:
        kept = [
            client.forests.upload(preset="F1"),
            client.forests.upload(trees=[[0.1, 0.2]]),
            client.forests.upload(preset="F2"),
        ]
        headers = {"Authorization": "Bearer quota-key"}
        for refused in (
            httpx.post(f"{limited_stack.url}/v1/forests", json={"preset": "F3"}, headers=headers),
            keyed_upload(limited_stack, "quota-key"),
        ):
            problem = assert_problem(refused, 429)
            assert problem["code"] == "quota_exceeded" and "DELETE" in problem["detail"]
            assert "retry-after" not in refused.headers  # time frees no storage quota; deletes do
        client.forests.delete(kept[1].id)
        assert keyed_upload(limited_stack, "quota-key").status_code == 201
        assert_problem(keyed_upload(limited_stack, "quota-key"), 429)
        assert [client.forests.get(forest.id) for forest in (kept[0], kept[2])] == [kept[0], kept[2]]


def test_concurrent_uploads_never_pass_the_quota_together(limited_stack: Stack) -> None:
    def upload_preset(_: int) -> int:
        return httpx.post(
            f"{limited_stack.url}/v1/forests",
            json={"preset": "F1"},
            headers={"Authorization": "Bearer race-key"},
            timeout=60,
        ).status_code

    with ThreadPoolExecutor(8) as pool:
        statuses = sorted(pool.map(upload_preset, range(8)))
    assert statuses == [201] * 3 + [429] * 5
