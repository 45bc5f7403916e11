"""Schemathesis against the running service: every check, zero server errors, zero schema violations."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

KEY = "schemathesis-key-0001"
BASE_CONFIG = Path(__file__).with_name("schemathesis.toml")


def test_schemathesis_finds_nothing(start_server, tmp_path, painting_grid, fast_config):
    srv = start_server(tmp_path / "fuzz", api_keys=KEY)
    with srv.client(KEY) as c:  # real resources, so generated requests reach past the 404s
        dataset = c.upload_dataset(painting_grid)
        job = c.wait_job(c.submit_job(dataset["id"], fast_config)["id"], timeout=300)
        assert job["state"] == "succeeded", job
        # What the DELETE operations may delete: with the ids above they would delete the resources
        # every other operation is pointed at, and the stateful phase (which takes fixed ids over
        # its links) would then see "created resource not found" for a dataset it did not create.
        expendable = c.upload_dataset(painting_grid.subset(np.arange(60)))
        expendable_job = c.wait_job(c.submit_job(expendable["id"], fast_config)["id"], timeout=300)
        assert expendable_job["state"] == "succeeded", expendable_job
    config = tmp_path / "schemathesis.toml"
    config.write_text(BASE_CONFIG.read_text() + f"""
[parameters]
"path.dataset_id" = "{dataset['id']}"
"path.model_id" = "{job['result']['model_id']}"
"path.job_id" = "{job['id']}"
"path.task" = "painting"

[[operations]]
include-name = "DELETE /v1/datasets/{{dataset_id}}"
parameters = {{ "path.dataset_id" = "{expendable['id']}" }}

[[operations]]
include-name = "DELETE /v1/models/{{model_id}}"
parameters = {{ "path.model_id" = "{expendable_job['result']['model_id']}" }}
""")
    cli = Path(sys.executable).with_name("schemathesis")
    result = subprocess.run(
        [str(cli), "--config-file", str(config), "--no-color", "run", f"{srv.url}/openapi.json",
         "-H", f"Authorization: Bearer {KEY}", "--checks", "all", "--max-examples", "15", "--seed", "20250101",
         "--generation-database", "none", "--request-timeout", "60", "--workers", "1",
         "--report", "har", "--report-dir", str(tmp_path / "report")],
        capture_output=True, text=True, timeout=900, cwd=tmp_path)
    output = result.stdout + result.stderr
    (tmp_path / "schemathesis.out").write_text(output)
    assert result.returncode == 0, output[-8000:]
    assert "No issues found" in output or " passed" in output, output[-3000:]
    assert "unhandled error" not in srv.log, srv.log[-5000:]  # no 500s (failed jobs may log their traceback)
