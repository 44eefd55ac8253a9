"""The web page in a real browser (Debian's Chromium, driven by Playwright) against the real stack.

Screenshots of each page at 1280 × 800 and at phone width land in `tests/.screenshots/`
(git-ignored) for a person to look at.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.stack import Stack

pytestmark = pytest.mark.slow  # private stacks and a browser: `make test`, not `make check`

playwright = pytest.importorskip("playwright.sync_api")
SHOTS = Path(__file__).resolve().parents[1] / ".screenshots"
WIDTHS = {"desktop": (1280, 800), "phone": (390, 844)}


def wait_until(page, expression: str, timeout_s: float = 60) -> None:  # type: ignore[no-untyped-def]
    """Poll a JavaScript expression until it is truthy. Not `page.wait_for_function`: its polling
    evaluates the string inside the page, which the page's Content-Security-Policy (no eval) refuses,
    as it should; `page.evaluate` runs through the DevTools protocol."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(expression):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {expression}")
        time.sleep(0.05)


def chromium() -> str:
    found = (
        os.environ.get("INTERPLAY_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    )
    if found is None:
        if os.environ.get("CI"):
            pytest.fail("no chromium: `make test` installs Debian's chromium (apt-get install chromium)")
        pytest.skip("no chromium on PATH (apt-get install chromium)")
    return found


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with playwright.sync_playwright() as driver:
        instance = driver.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        yield instance
        instance.close()


@pytest.fixture
def page(browser, stack: Stack):  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    tab = context.new_page()
    tab.set_default_timeout(60_000)
    tab.goto(stack.url + "/")
    yield tab
    context.close()


def screenshots(page, name: str) -> None:  # type: ignore[no-untyped-def]
    SHOTS.mkdir(exist_ok=True)
    for label, (width, height) in WIDTHS.items():
        page.set_viewport_size({"width": width, "height": height})
        page.wait_for_timeout(200)
        page.screenshot(path=str(SHOTS / f"{name}-{label}.png"), full_page=True)
    page.set_viewport_size({"width": 1280, "height": 800})


def image_loaded(page, selector: str) -> bool:  # type: ignore[no-untyped-def]
    return bool(page.eval_on_selector(selector, "img => img.complete && img.naturalWidth > 0"))


def test_forest_preset_dlp_solve_shows_the_plot_and_the_apis_numbers(page, stack: Stack) -> None:  # type: ignore[no-untyped-def]
    page.click("#forest-upload button[type=submit]")  # preset F1 is the default source
    page.wait_for_selector("#forest-image:not([hidden])")
    wait_until(page, "document.querySelector('#forest-image').naturalWidth > 0")
    assert "F1" in page.inner_text("#forest-info")
    page.select_option("#forest-algorithm", "dlp")
    assert page.input_value("[data-param=ambush_penalty]") != ""  # the defaults are shown
    page.click("#forest-submit")
    page.wait_for_selector("#forest-result:not([hidden])", timeout=600_000)
    wait_until(page, "document.querySelector('#forest-strategy').naturalWidth > 0")
    assert image_loaded(page, "#forest-strategy")
    shown = page.inner_text("dd[data-key=exploitability]")
    jobs = httpx.get(f"{stack.url}/v1/jobs", params={"type": "forest.solve", "limit": 1}).json()["data"]
    job = httpx.get(f"{stack.url}/v1/jobs/{jobs[0]['id']}").json()
    assert job["input"]["algorithm"] == "dlp"
    assert float(shown) == pytest.approx(job["output"]["exploitability"], rel=1e-4)
    assert page.get_attribute("#forest-download", "href", timeout=1000).startswith("blob:")
    screenshots(page, "forest")


def test_a_refined_policy_solve_sends_its_steps_and_shows_the_answer(page, stack: Stack) -> None:  # type: ignore[no-untyped-def]
    page.click("#forest-upload button[type=submit]")
    page.wait_for_selector("#forest-image:not([hidden])")
    assert page.is_hidden("#policy-refine-row")
    page.select_option("#forest-algorithm", "policy")
    page.select_option("#forest-model", "forest-policy-m1")
    page.fill("#forest-refine", "5000")  # over the cap: the API's 422 lands under the field
    page.click("#forest-submit")
    wait_until(
        page, "document.querySelector('[data-for=\"/input/refine/steps\"]').textContent.includes('2000')"
    )
    # On F1 (the preset the page uploads first) 20 steps lower the m = 1 policy's ε_D and 2 raise
    # it (130.5 -> 128.9 and 143.2, measured): the page shows both outcomes.
    for steps, kept in ((20, True), (2, False)):
        page.fill("#forest-refine", str(steps))
        page.click("#forest-submit")
        page.wait_for_selector("#forest-result:not([hidden])", timeout=600_000)
        jobs = httpx.get(f"{stack.url}/v1/jobs", params={"type": "forest.solve", "limit": 1}).json()["data"]
        job = httpx.get(f"{stack.url}/v1/jobs/{jobs[0]['id']}").json()
        output = job["output"]
        assert job["input"]["refine"]["steps"] == steps and output["iterations"] == steps
        assert output["refinement_kept"] is kept, output  # the premise
        shown = page.inner_text("dd[data-key=exploitability]")
        assert float(shown) == pytest.approx(output["exploitability"], rel=1e-4)
        before = page.inner_text("dd[data-key=unrefined]")
        assert float(before) == pytest.approx(output["unrefined_exploitability"], rel=1e-4)
        if kept:  # the answer is the refined strategy: no second row for it
            assert page.query_selector("dd[data-key=refined]") is None
            assert float(shown) < float(before)
        else:  # the policy's own answer, and the refined strategy's worse ε_D beside it
            refined = page.inner_text("dd[data-key=refined]")
            assert float(refined) == pytest.approx(output["refined_exploitability"], rel=1e-4)
            assert float(shown) == pytest.approx(float(before), rel=1e-4) and float(refined) > float(before)
            assert "not kept" in page.inner_text("#forest-result")


def test_a_bad_upload_shows_the_apis_error(page, stack: Stack) -> None:  # type: ignore[no-untyped-def]
    trees = [[0.1, 0.1], [0.9, 0.9]]  # the second lies outside the unit disk
    expected = httpx.post(f"{stack.url}/v1/forests", json={"trees": trees}).json()["detail"]
    page.check("input[name=source][value=trees]")
    page.fill("textarea[name=trees]", str(trees))
    page.click("#forest-upload button[type=submit]")
    error = page.wait_for_selector("#forest-upload .form-error:not(:empty)")
    assert error.inner_text() == expected and "outside the unit disk" in expected
    page.check("input[name=source][value=image]")
    page.set_input_files(
        "input[name=file]", files=[{"name": "x.png", "mimeType": "image/png", "buffer": b"not"}]
    )
    page.click("#forest-upload button[type=submit]")
    wait_until(page, "document.querySelector('[data-for=\"/file\"]').textContent.includes('PNG or JPEG')")


def test_a_trajectory_prediction_draws_one_path_per_agent(page) -> None:  # type: ignore[no-untyped-def]
    page.click(".tab[data-page=trajectories]")
    page.wait_for_selector("#trajectory-models input[value=cvm]")
    scenes = page.evaluate("scenes.length")
    assert scenes >= 1
    agents = page.evaluate("scenes[0].agents.length")
    with page.expect_response("**/v1/predictions/compare") as compared:
        page.click("#trajectory-form button[type=submit]")
    page.wait_for_selector("polyline.predicted[data-model=cvm]")
    assert page.locator("polyline.predicted[data-model=cvm]").count() == agents
    assert page.locator("polyline.observed").count() == agents
    assert page.locator("polyline.truth").count() == agents
    ade = page.inner_text("#trajectory-scores tbody tr:first-child td:nth-child(2)")
    assert float(ade) > 0
    # the server's picture of the same comparison, offered as a PNG download
    picture = compared.value
    assert picture.status == 200 and picture.headers["content-type"] == "image/png"
    link = page.wait_for_selector("#trajectory-download:not([hidden])")
    assert (link.get_attribute("href") or "").startswith("blob:")
    screenshots(page, "trajectories")


def test_cancel_from_the_jobs_list_cancels_the_job(page, stack: Stack) -> None:  # type: ignore[no-untyped-def]
    job = httpx.post(
        f"{stack.url}/v1/jobs", json={"type": "debug.sleep", "input": {"seconds": 60, "steps": 600}}
    ).json()
    page.click(".tab[data-page=jobs]")
    button = page.wait_for_selector(f"button[aria-label='Cancel job {job['id']}']")
    screenshots(page, "jobs")
    button.click()
    deadline = time.monotonic() + 60
    while httpx.get(f"{stack.url}/v1/jobs/{job['id']}").json()["status"] != "canceled":
        assert time.monotonic() < deadline, "the job was not canceled"
        time.sleep(0.2)
    page.click("#jobs-refresh")
    wait_until(
        page,
        f"[...document.querySelectorAll('#jobs-table tr')].some(r => r.dataset.job === '{job['id']}'"
        " && r.querySelector('.status').textContent === 'canceled')",
    )


def test_the_coverage_page_draws_and_keyboard_reaches_the_controls(page) -> None:  # type: ignore[no-untyped-def]
    page.click(".tab[data-page=coverage]")
    box = page.locator("#coverage-canvas").bounding_box()
    for fx, fy in ((0.2, 0.2), (0.8, 0.25), (0.7, 0.8), (0.25, 0.75)):
        page.mouse.click(box["x"] + fx * box["width"], box["y"] + fy * box["height"])
    assert page.evaluate("outline.length") == 4
    page.fill("#coverage-form input[name=drones]", "1")
    page.fill("#coverage-form input[name=max_seconds]", "5")
    page.click("#coverage-form button[type=submit]")
    page.wait_for_selector("#coverage-result:not([hidden])", timeout=300_000)
    wait_until(page, "document.querySelector('#coverage-image').naturalWidth > 0")
    screenshots(page, "coverage")
    page.focus(".tab[data-page=forest]")
    page.keyboard.press("Tab")  # the page tabs are in the tab order, and Enter opens one
    assert page.evaluate("document.activeElement.dataset.page") == "coverage"
    page.keyboard.press("Shift+Tab")
    page.keyboard.press("Enter")
    assert page.is_visible("#page-forest") and not page.is_visible("#page-coverage")
