"""Load benchmark of the service (not a timed test).

    .venv/bin/python bench/service_load.py [--clients 32] [--seconds 10] [--upload-steps 1000000]

Starts one uvicorn server (a subprocess on a free loopback port, a temporary data dir)
whose app is ``service.app.create_app`` plus one bare FastAPI endpoint, ``POST /bench/bare``,
that validates the same request body as /predict and returns a constant answer. Then:

1. fits a model on a small synthetic painting dataset (a discover job),
2. drives single-step ``POST /v1/models/{id}/predict`` and ``POST /bench/bare`` with the same
   number of concurrent clients, one after the other in the same run: requests/s, p50, p99;
3. uploads a 1M-step NPZ (multipart) and reports the upload time and the server's peak
   resident memory during it (VmHWM after resetting it via /proc/<pid>/clear_refs).

Prints a table and writes bench/results/service_load.json.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
RESULTS = REPO / "bench" / "results" / "service_load.json"

from service.schemas import PredictRequest, PredictResponse  # noqa: E402  (needs REPO on sys.path)


def bench_app() -> Any:
    """The service app plus ``POST /bench/bare`` (uvicorn --factory entry point)."""
    from service.app import create_app

    app = create_app()
    constant = PredictResponse.model_validate({"predictions": [{
        "reward": {"support": [0.0, 1.0], "probabilities": [[1.0, 0.0]], "mean": [0.0], "scale": None},
        "memory": {"M0": [0]}, "observations": {"tool": {"mean": [[0.0, 0.0, 0.0]], "scale": [[1.0, 1.0, 1.0]]}}}]})

    def bare(body: PredictRequest) -> PredictResponse:
        return constant

    bare.__annotations__ = {"body": PredictRequest, "return": PredictResponse}  # resolved, not strings
    app.post("/bench/bare", response_model=PredictResponse)(bare)

    return app


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def _drive(url: str, body: dict, clients: int, seconds: float) -> dict[str, float]:
    latencies: list[float] = []
    errors = 0
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(timeout=30, limits=limits) as http:
        for _ in range(clients):  # warm-up: open the connections
            await http.post(url, json=body)
        deadline = time.perf_counter() + seconds

        async def one_client() -> None:
            nonlocal errors
            while time.perf_counter() < deadline:
                t0 = time.perf_counter()
                response = await http.post(url, json=body)
                latencies.append(time.perf_counter() - t0)
                errors += response.status_code != 200

        started = time.perf_counter()
        await asyncio.gather(*(one_client() for _ in range(clients)))
        elapsed = time.perf_counter() - started
    ms = np.array(latencies) * 1000
    return {"requests": len(latencies), "errors": errors, "requests_per_s": len(latencies) / elapsed,
            "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(statistics.fmean(ms))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--upload-steps", type=int, default=1_000_000)
    args = parser.parse_args()

    from model.synthetic import GridTask, generate

    with tempfile.TemporaryDirectory() as tmp:
        port = _free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("LATCHGRAPH_")}
        env.update(LATCHGRAPH_DATA_DIR=f"{tmp}/data", LATCHGRAPH_MAX_UPLOAD_BYTES=str(2 * 1024**3),
                   PYTHONPATH=str(REPO))
        log = open(f"{tmp}/server.log", "wb")
        server = subprocess.Popen([sys.executable, "-m", "uvicorn", "--factory", "bench.service_load:bench_app",
                                   "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning",
                                   "--no-access-log"], env=env, cwd=REPO, stdout=log, stderr=log)
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(300):
                try:
                    if httpx.get(base + "/readyz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.2)
            else:
                raise RuntimeError("server did not start: " + Path(f"{tmp}/server.log").read_text())
            from service.client import LatchgraphClient

            with LatchgraphClient(base, timeout=600) as client:
                data = generate(GridTask.painting(shape=(4, 4, 4)), 120, seed=0)
                dataset = client.upload_dataset(data)
                job = client.wait_job(client.submit_job(dataset["id"], {"fit": {"max_epochs": 30}})["id"],
                                      timeout=900)
                model_id = job["result"]["model_id"]
                ep = data.episode(0)
                body = {"trajectories": [{"observations": {"tool": ep.observations["tool"][:1].tolist()},
                                          "actions": [int(ep.actions[0])]}]}
                client.predict(model_id, body["trajectories"])  # loads the model into the cache

            load = {
                "predict": asyncio.run(_drive(f"{base}/v1/models/{model_id}/predict", body, args.clients,
                                              args.seconds)),
                "bare": asyncio.run(_drive(f"{base}/bench/bare", body, args.clients, args.seconds)),
            }

            # A 1M-step NPZ upload.
            episodes = max(1, args.upload_steps // 100)
            big = generate(GridTask.painting(shape=(50, 50, 50), bucket=(1, 1, 1)), episodes, seed=1)
            npz = Path(tmp) / "big.npz"
            npz.write_bytes(big.to_npz_bytes())
            rss_before = _rss_mb(server.pid)
            Path(f"/proc/{server.pid}/clear_refs").write_text("5")  # reset the peak (VmHWM) to the current RSS
            t0 = time.perf_counter()
            with open(npz, "rb") as fh:
                response = httpx.post(base + "/v1/datasets", files={"file": ("big.npz", fh)}, timeout=600)
            upload_s = time.perf_counter() - t0
            assert response.status_code == 201, response.text
            upload = {"steps": big.n_steps, "episodes": big.n_episodes, "npz_mb": npz.stat().st_size / 2**20,
                      "seconds": upload_s, "server_rss_before_mb": rss_before,
                      "server_peak_rss_mb": _peak_rss_mb(server.pid),
                      "raw_array_mb": (sum(v.nbytes for v in big.observations.values()) + big.actions.nbytes
                                       + big.rewards.nbytes) / 2**20}
        finally:
            server.terminate()
            server.wait(timeout=30)

    result = {"clients": args.clients, "seconds_per_endpoint": args.seconds, "load": load, "upload": upload,
              "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "platform": platform.platform()}}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")

    print(f"\n{args.clients} concurrent clients, {args.seconds:.0f} s per endpoint, one server process")
    print(f"{'endpoint':<34}{'req/s':>10}{'p50 ms':>10}{'p99 ms':>10}{'errors':>8}")
    for name, label in (("predict", "POST /v1/models/{id}/predict"), ("bare", "POST /bench/bare (no model)")):
        r = load[name]
        print(f"{label:<34}{r['requests_per_s']:>10.1f}{r['p50_ms']:>10.1f}{r['p99_ms']:>10.1f}{r['errors']:>8}")
    u = upload
    print(f"\nupload of {u['steps']:,} steps ({u['npz_mb']:.1f} MB NPZ, {u['raw_array_mb']:.0f} MB of arrays): "
          f"{u['seconds']:.2f} s; server peak RSS {u['server_peak_rss_mb']:.0f} MB "
          f"(before: {u['server_rss_before_mb']:.0f} MB)")
    print(f"wrote {RESULTS}")
    if any(r["errors"] for r in load.values()):
        print("some requests failed: the figures above are not valid", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
