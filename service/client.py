"""A small httpx client for the latchgraph API.

::

    with LatchgraphClient("http://127.0.0.1:8000", api_key=None) as client:
        dataset = client.upload_dataset("painting.npz")
        job = client.wait_job(client.submit_job(dataset["id"], {"seed": 0})["id"])
        graph = client.get_graph(job["result"]["model_id"])

Every method returns the decoded JSON (plain dicts). A non-2xx answer raises
:class:`service.errors.ClientError` carrying the status and the problem document.
Pass ``transport=`` (e.g. ``httpx.ASGITransport`` or ``httpx.MockTransport``) to talk to
an app without a network.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from service.errors import ClientError

TERMINAL = ("succeeded", "failed", "cancelled")


class LatchgraphClient:
    def __init__(self, base_url: str = "http://127.0.0.1:8000", api_key: str | None = None, *,
                 timeout: float = 60.0, transport: httpx.BaseTransport | None = None) -> None:
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout, transport=transport)

    def __enter__(self) -> LatchgraphClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # -- plumbing ----------------------------------------------------------------------------
    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        response = self._http.request(method, path, **kwargs)
        if response.status_code >= 400:
            try:
                problem = response.json()
            except ValueError:
                problem = {"title": response.reason_phrase, "detail": response.text[:500]}
            raise ClientError(response.status_code, problem)
        return response

    def _json(self, method: str, path: str, **kwargs: Any) -> Any:
        return self.request(method, path, **kwargs).json()

    # -- datasets ----------------------------------------------------------------------------
    def upload_dataset(self, source: str | Path | bytes | dict[str, Any] | Any, name: str | None = None) -> dict:
        """Upload a ``.npz``/``.json`` file, NPZ bytes, a JSON interchange document or a ``Dataset``."""
        if hasattr(source, "to_npz_bytes"):
            source = source.to_npz_bytes()
        if isinstance(source, dict):
            doc = dict(source, name=name) if name else source
            return self._json("POST", "/v1/datasets", json=doc)
        if isinstance(source, (str, Path)):
            path = Path(source)
            if path.suffix.lower() == ".json":
                doc = json.loads(path.read_text())
                return self.upload_dataset(doc, name)
            source = path.read_bytes()
        data = {"name": name} if name else None
        return self._json("POST", "/v1/datasets", files={"file": ("dataset.npz", source)}, data=data)

    def list_datasets(self, limit: int = 100, offset: int = 0) -> dict:
        return self._json("GET", "/v1/datasets", params={"limit": limit, "offset": offset})

    def get_dataset(self, dataset_id: str) -> dict:
        return self._json("GET", f"/v1/datasets/{dataset_id}")

    def delete_dataset(self, dataset_id: str) -> None:
        self.request("DELETE", f"/v1/datasets/{dataset_id}")

    # -- jobs --------------------------------------------------------------------------------
    def submit_job(self, dataset_id: str, config: dict[str, Any] | None = None,
                   idempotency_key: str | None = None) -> dict:
        """A discover job (discovery + DBN fit) on ``dataset_id``."""
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        body = {"kind": "discover", "dataset_id": dataset_id, "config": config or {}}
        return self._json("POST", "/v1/jobs", json=body, headers=headers)

    def get_job(self, job_id: str) -> dict:
        return self._json("GET", f"/v1/jobs/{job_id}")

    def list_jobs(self, state: str | None = None, limit: int = 100, offset: int = 0) -> dict:
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if state:
            params["state"] = state
        return self._json("GET", "/v1/jobs", params=params)

    def cancel_job(self, job_id: str) -> dict:
        return self._json("POST", f"/v1/jobs/{job_id}/cancel")

    def wait_job(self, job_id: str, timeout: float = 600.0, poll: float = 0.5) -> dict:
        """Poll until the job ends; returns it (whatever its final state). TimeoutError past ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            job = self.get_job(job_id)
            if job["state"] in TERMINAL:
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job['state']} after {timeout} s")
            time.sleep(poll)

    def events(self, job_id: str, timeout: float = 600.0) -> Iterator[tuple[str, dict]]:
        """``(event name, JobEvent)`` from the job's Server-Sent Events until the stream closes."""
        with self._http.stream("GET", f"/v1/jobs/{job_id}/events", timeout=timeout) as response:
            if response.status_code >= 400:
                response.read()
                raise ClientError(response.status_code, response.json())
            name, data = "message", []
            for line in response.iter_lines():
                if line == "":
                    if data:
                        yield name, json.loads("\n".join(data))
                    name, data = "message", []
                elif line.startswith("event:"):
                    name = line[6:].strip()
                elif line.startswith("data:"):
                    data.append(line[5:].strip())

    # -- models ------------------------------------------------------------------------------
    def get_model(self, model_id: str) -> dict:
        return self._json("GET", f"/v1/models/{model_id}")

    def list_models(self, limit: int = 100, offset: int = 0) -> dict:
        return self._json("GET", "/v1/models", params={"limit": limit, "offset": offset})

    def get_graph(self, model_id: str) -> dict:
        return self._json("GET", f"/v1/models/{model_id}/graph")

    def get_graph_svg(self, model_id: str) -> str:
        return self.request("GET", f"/v1/models/{model_id}/graph.svg").text

    def delete_model(self, model_id: str) -> None:
        self.request("DELETE", f"/v1/models/{model_id}")

    def predict(self, model_id: str, trajectories: list[dict[str, Any]]) -> dict:
        """``trajectories``: ``[{"observations": {attr: rows}, "actions": [...]}]`` (lists or numpy arrays)."""
        body = {"trajectories": [_plain(t) for t in trajectories]}
        return self._json("POST", f"/v1/models/{model_id}/predict", json=body)

    # -- simulators and rollouts -------------------------------------------------------------
    def simulators(self) -> dict:
        return self._json("GET", "/v1/simulators")

    def simulate(self, task: str, episodes: int, layout: int = 0, seed: int = 0,
                 idempotency_key: str | None = None) -> dict:
        """A simulate job; its result is ``{dataset_id}``."""
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        return self._json("POST", f"/v1/simulators/{task}/datasets",
                          json={"episodes": episodes, "layout": layout, "seed": seed}, headers=headers)

    def rollout(self, model_id: str, task: str, episodes: int = 10, layout: int = 0, seed: int = 0,
                render: bool = False, idempotency_key: str | None = None) -> dict:
        """A rollout job: plan with the model, run in the simulator."""
        headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
        body = {"task": task, "layout": layout, "episodes": episodes, "seed": seed, "render": render}
        return self._json("POST", f"/v1/models/{model_id}/rollouts", json=body, headers=headers)

    def get_video(self, rollout_id: str) -> bytes:
        return self.request("GET", f"/v1/rollouts/{rollout_id}/video").content

    def health(self) -> dict:
        return self._json("GET", "/healthz")

    def ready(self) -> dict:
        return self._json("GET", "/readyz")


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
