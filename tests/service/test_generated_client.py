"""A client generated from the live /openapi.json by openapi-python-client works: the document is
complete enough to build a working client (every schema it refers to, the forest upload's two
bodies, one request class per job type), with no hand-written code."""

from __future__ import annotations

import importlib
import io
import json
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import pytest
from PIL import Image, ImageDraw

from tests.stack import Stack

PACKAGE = "interplay_generated"


@pytest.fixture(scope="module")
def generated(stack: Stack, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, ModuleType]]:
    """The generated package's modules, imported from a temporary directory (no network needed)."""
    tmp_path = tmp_path_factory.mktemp("generated")
    document = httpx.get(f"{stack.url}/openapi.json", timeout=30).json()
    (tmp_path / "openapi.json").write_text(json.dumps(document))
    config = {
        "package_name_override": PACKAGE,
        # The generator reads binary bodies only as application/octet-stream.
        "content_type_overrides": {"image/png": "application/octet-stream"},
        "post_hooks": [],  # no formatter run: the code is imported, never read
    }
    (tmp_path / "config.json").write_text(json.dumps(config))
    generator = Path(sys.executable).with_name("openapi-python-client")
    result = subprocess.run(
        [
            str(generator),
            "generate",
            "--path",
            str(tmp_path / "openapi.json"),
            "--config",
            str(tmp_path / "config.json"),
            "--meta",
            "none",
            "--output-path",
            str(tmp_path / PACKAGE),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Unable to parse" not in result.stdout, result.stdout  # every schema became a model
    _import_unset(tmp_path / PACKAGE / "api")
    sys.path.insert(0, str(tmp_path))
    try:
        names = [
            "client",
            "types",
            "models",
            "api.jobs.jobs_create",
            "api.jobs.jobs_get",
            "api.forests.forests_upload",
            "api.forests.forests_get",
        ]
        yield {name: importlib.import_module(f"{PACKAGE}.{name}") for name in names}
    finally:
        sys.path.remove(str(tmp_path))
        for name in [name for name in sys.modules if name.split(".")[0] == PACKAGE]:
            del sys.modules[name]


def _import_unset(api: Path) -> None:
    """openapi-python-client 0.29 types a body of several content types (the forest upload: JSON or
    multipart) as `... | Unset` without importing Unset (its issue #1451): import it."""
    for module in api.rglob("*.py"):
        code = module.read_text()
        if (
            "| Unset" in code
            and re.search(r"^from \.\.\.types import .*\bUnset\b", code, re.MULTILINE) is None
        ):
            module.write_text(
                code.replace("from ...types import ", "from ...types import Unset\nfrom ...types import ", 1)
            )


def _succeeded(modules: dict[str, ModuleType], api: Any, job: Any) -> Any:
    """The job once finished (`Prefer: wait` already held the request up to 30 s; poll the rest)."""
    models = modules["models"]
    for _ in range(300):
        if job.status != models.JobStatus.QUEUED and job.status != models.JobStatus.RUNNING:
            break
        job = modules["api.jobs.jobs_get"].sync(client=api, job_id=job.id)
    assert job.status == models.JobStatus.SUCCEEDED, job
    return job


def test_generated_client_solves_rock_paper_scissors(generated: dict[str, ModuleType], stack: Stack) -> None:
    models = generated["models"]
    with generated["client"].Client(base_url=stack.url, timeout=httpx.Timeout(60)) as api:
        body = models.MatrixSolveJobCreate(
            type_="matrix.solve",
            input_=models.MatrixLP(payoff=[[0, -1, 1], [1, 0, -1], [-1, 1, 0]]),  # algorithm 'lp''s model
        )
        job = generated["api.jobs.jobs_create"].sync(client=api, body=body, prefer="wait=30")
        assert isinstance(job, models.Job), job
        output = _succeeded(generated, api, job).output.to_dict()
    assert output["value"] == pytest.approx(0, abs=1e-9)
    assert output["row_strategy"] == pytest.approx([1 / 3] * 3, abs=1e-6)
    assert output["column_strategy"] == pytest.approx([1 / 3] * 3, abs=1e-6)


def _dark_disk_png() -> bytes:
    image = Image.new("L", (64, 64), 255)
    ImageDraw.Draw(image).ellipse((16, 16, 48, 48), fill=0)
    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return buffer.getvalue()


def test_generated_client_uploads_forests_and_reads_them_back(
    generated: dict[str, ModuleType], stack: Stack
) -> None:
    models, upload, get = (
        generated["models"],
        generated["api.forests.forests_upload"],
        generated["api.forests.forests_get"],
    )
    with generated["client"].Client(base_url=stack.url, timeout=httpx.Timeout(60)) as api:
        preset = upload.sync(client=api, body=models.ForestCreate(preset=models.ForestCreatePresetType0.F1))
        trees = upload.sync(client=api, body=models.ForestCreate(trees=[[0.1, 0.2], [-0.3, 0.4], [0, -0.9]]))
        image = upload.sync(
            client=api,
            body=models.ForestsUploadFilesBody(
                file=generated["types"].File(payload=io.BytesIO(_dark_disk_png()), file_name="forest.png"),
                density=models.ForestsUploadFilesBodyDensity.DARK,
                trees_total=500.0,
            ),
        )
        for uploaded in (preset, trees, image):
            assert isinstance(uploaded, models.ForestInfo), uploaded
            again = get.sync(client=api, forest_id=uploaded.id)
            assert again.to_dict() == uploaded.to_dict()
    assert preset.preset == "F1" and preset.kind == models.ForestInfoKind.PRESET
    assert trees.kind == models.ForestInfoKind.TREES and trees.tree_count == 3 and trees.trees_total == 3
    assert image.kind == models.ForestInfoKind.IMAGE and image.trees_total == 500
