"""Scaling benchmark (not a test): how discovery's cost grows with the data, and what Ray adds.

    .venv/bin/python bench/scaling.py [--sizes 10000 100000 1000000] [--mapper-steps 50000] [--jobs 20]
                                      [--stream-steps 1000000] [--stream-discovery-sizes 1000000 ... 30000000]
                                      [--parts sizes mapper jobs streaming threads stream-discovery service-stream]
                                      [--quick]

1. discovery wall time and peak resident memory versus steps (painting, random exploration,
   100-step episodes), each size in a fresh subprocess; the log-log slope of time and memory.
   A size is skipped when the previous one's time or memory, scaled linearly, would pass
   ``--max-run-s`` or half of the free memory.
2. the same discovery with the serial mapper and with :class:`service.ray_mapper.RayMapper` on a
   local Ray of 1 and 2 CPUs, on painting with the distractor attribute ``ball`` (two searches
   per round) and on noisy one-attribute painting (two open variables: one task each); each
   after a warm-up discovery, so worker start-up is not in the figure.
3. jobs per minute for ``--jobs`` small discover jobs submitted at once: the process executor
   (2 workers) against the Ray executor (a local Ray of 2 CPUs, 1 CPU per job), after two
   warm-up jobs that start the workers.
4. screening (``model.streaming``) of a ``--stream-steps`` NPZ read in chunks against the
   same screening in memory: wall time, peak memory, the largest difference of the entropies.
5. serial discovery with 1 and 2 torch threads (every other part uses 1, as the job workers do).
7. the service's path for a big upload, in one process without HTTP: ``Storage.add_dataset_file``
   (validated, hashed and stored chunk by chunk) and a discover job run in place (``run_job``,
   streaming: discovery over the stored file, the DBN fitted on the 500k-step sample for
   ``--service-fit-epochs`` epochs), against the in-memory path (``add_dataset`` + a job that
   loads the dataset) at the smallest size; wall time and peak memory of each step.
6. discovery over the stream (``model.streaming.discover_npz``: the search on a 500k-step sample,
   the check and the entropies on every step, chunks of 100k steps) of NPZ files written chunk by
   chunk (``NpzWriter``) from 1M to ``--stream-discovery-sizes`` steps: wall time and peak memory,
   beside in-memory discovery of the same files up to ``--in-memory-max`` steps.

Every part runs in its own subprocess (its own peak memory, no Ray left behind). Prints
tables and writes ``bench/results/scaling.json`` (``--parts`` runs some parts and keeps the
others' last figures). On a shared machine the timings are noisy.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results" / "scaling.json"

PRELUDE = r"""
import json, os, resource, sys, time
import numpy as np
import torch
torch.set_num_threads(1)  # as in the job workers (two threads on a loaded 2-core machine: many times slower)
from model.discovery import DiscoveryConfig, discover
from model.synthetic import GridTask, SyntheticOptions, generate

def sized(steps, seed, distractor=False):
    task = GridTask.painting()
    options = SyntheticOptions(distractor=distractor)
    probe = generate(task, 200, seed=seed, options=options)
    episodes = max(2, int(round(steps / (probe.n_steps / probe.n_episodes))))
    return generate(task, episodes, seed=seed, options=options)

def peak_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
"""

SIZE_CHILD = PRELUDE + r"""
steps, seed = int(sys.argv[1]), int(sys.argv[2])
t = time.perf_counter()
data = sized(steps, seed)
generate_s = time.perf_counter() - t
before = peak_mib()
t = time.perf_counter()
graph = discover(data, DiscoveryConfig(seed=0))
wall = time.perf_counter() - t
found = any(np.linalg.norm(np.array(u.center) - np.array((1, 3, 2))) <= 0.5 for u in graph.memory_units)
print(json.dumps({"steps": data.n_steps, "episodes": data.n_episodes, "generate_s": generate_s, "wall_s": wall,
                  "peak_rss_mib": peak_mib(), "peak_rss_before_discovery_mib": before,
                  "units": len(graph.memory_units), "bucket_found": bool(found)}))
"""

MAPPER_CHILD = PRELUDE + r"""
mode, steps, seed, tmp, variant = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5]
mapper, init_s = None, 0.0
def variant_data(n, s):
    if variant == "distractor":
        return sized(n, s, distractor=True)
    # One attribute, noisy moves: two open variables (tool, reward) against one attribute. Fixed at
    # 300 episodes (seed 4): with more data the cells absorb the noise and only the reward stays open.
    episodes = 300 if s == seed else 30
    return generate(GridTask.painting(), episodes, seed=4 + s - seed, options=SyntheticOptions(noise=0.1))
if mode.startswith("ray"):
    from service.ray_mapper import RayMapper, init_ray
    t = time.perf_counter()
    init_ray(num_cpus=int(mode.removeprefix("ray")), _temp_dir=tmp, log_to_driver=False)
    init_s = time.perf_counter() - t
    mapper = RayMapper()
discover(variant_data(3000, seed + 1), DiscoveryConfig(seed=0), mapper=mapper)  # warm-up
data = variant_data(steps, seed)
t = time.perf_counter()
graph = discover(data, DiscoveryConfig(seed=0), mapper=mapper)
wall = time.perf_counter() - t
print(json.dumps({"mode": mode, "variant": variant, "open": graph.diagnostics["open"],
                  "steps": data.n_steps, "attributes": data.attribute_names, "wall_s": wall,
                  "ray_init_s": init_s, "driver_peak_rss_mib": peak_mib(), "ray_tasks": getattr(mapper, "tasks", 0),
                  "graph": json.dumps(graph.to_json(), sort_keys=True)}))
"""

JOBS_CHILD = PRELUDE + r"""
executor_kind, n_jobs, tmp = sys.argv[1], int(sys.argv[2]), sys.argv[3]
from pathlib import Path
from service.jobs import ProcessJobExecutor, StoreLocation
from service.storage import Storage
root = Path(tmp)
storage = Storage(root, root / "lg.db", 30.0)
storage.init()
location = StoreLocation(str(root), str(root / "lg.db"), 30.0)
record, _ = storage.add_dataset("bench", generate(GridTask.painting(shape=(4, 4, 4)), 120, seed=0))
config = {"seed": 0, "fit": {"max_epochs": 30, "patience": 30}}
if executor_kind == "process":
    executor = ProcessJobExecutor(location, workers=2)
else:
    from service.ray_executor import RayJobExecutor
    executor = RayJobExecutor(location, init_options={"num_cpus": 2, "_temp_dir": str(root / "ray"),
                                                      "log_to_driver": False})
def run(seeds):
    jobs = [storage.create_job("bench", "discover", {"dataset_id": record.id, "config": {**config, "seed": i}},
                               dataset_id=record.id)[0].id for i in seeds]
    t = time.perf_counter()
    for job_id in jobs:
        executor.submit(job_id)
    while True:
        states = [storage.job_state(j) for j in jobs]
        if all(s in ("succeeded", "failed", "cancelled") for s in states):
            return time.perf_counter() - t, states
        time.sleep(0.2)
cold, _ = run(range(1000, 1002))  # warm-up: two jobs start the workers (not counted)
wall, states = run(range(n_jobs))
executor.shutdown()
print(json.dumps({"executor": executor_kind, "jobs": n_jobs, "wall_s": wall, "jobs_per_min": 60 * n_jobs / wall,
                  "warmup_2_jobs_s": cold, "succeeded": states.count("succeeded")}))
"""


STREAM_WRITE_CHILD = PRELUDE + r"""
steps, seed, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
data = sized(steps, seed)
open(path, "wb").write(data.to_npz_bytes())
print(json.dumps({"steps": data.n_steps, "episodes": data.n_episodes, "npz_mib": os.path.getsize(path) / 2**20}))
"""

STREAM_CHILD = PRELUDE + r"""
mode, path, chunk = sys.argv[1], sys.argv[2], int(sys.argv[3])
config = DiscoveryConfig(seed=0)
t = time.perf_counter()
if mode == "chunked":
    from model.streaming import screen_npz
    h = {v: s.entropy for v, s in screen_npz(path, config, chunk_steps=chunk).items()}
else:
    from model.data import Dataset
    from model.discovery import ACTION, _features
    from model.entropy import CountsEstimator
    data = Dataset.from_npz(path)
    feats = _features(data, config)
    every = [feats.parents[p] for p in data.attribute_names + [ACTION]]
    h = {v: CountsEstimator().prepare(x, every, np.arange(data.n_steps), None).entropy()
         for v, x in feats.targets.items()}
print(json.dumps({"mode": mode, "wall_s": time.perf_counter() - t, "peak_rss_mib": peak_mib(), "entropy": h}))
"""


STREAM_DISCOVERY_WRITE_CHILD = PRELUDE + r"""
from model.streaming import NpzWriter
steps, seed, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
written, part = 0, 0
writer = None
while written < steps:  # chunks of ~100k steps: the writer never holds the dataset
    chunk = sized(min(100_000, steps - written), seed * 100_003 + part)
    writer = writer or NpzWriter(path, chunk.attributes, chunk.action_space, name="painting")
    writer.add(chunk)
    written, part = written + chunk.n_steps, part + 1
writer.close()
print(json.dumps({"steps": written, "npz_mib": os.path.getsize(path) / 2**20, "peak_rss_mib": peak_mib()}))
"""

STREAM_DISCOVERY_CHILD = PRELUDE + r"""
mode, path = sys.argv[1], sys.argv[2]
t = time.perf_counter()
if mode == "stream":
    from model.streaming import discover_npz
    graph = discover_npz(path, DiscoveryConfig(seed=0))
else:
    from model.data import Dataset
    graph = discover(Dataset.from_npz(path), DiscoveryConfig(seed=0))
print(json.dumps({"mode": mode, "wall_s": time.perf_counter() - t, "peak_rss_mib": peak_mib(),
                  "units": [[u.attribute, list(u.center), u.radius, u.target] for u in graph.memory_units],
                  "reward_entropy": graph.conditional_entropy["reward"]}))
"""

SERVICE_STREAM_CHILD = PRELUDE + r"""
from pathlib import Path
from service.jobs import StoreLocation, run_job
from service.storage import Storage
mode, npz, root, epochs = sys.argv[1], sys.argv[2], Path(sys.argv[3]), int(sys.argv[4])
storage = Storage(root, root / "lg.db", 30.0)
storage.init()
t = time.perf_counter()
if mode == "stream":
    with open(npz, "rb") as fh:
        record, _ = storage.add_dataset_file("bench", fh, None, "upload")
else:
    from model.data import Dataset
    record, _ = storage.add_dataset("bench", Dataset.from_npz(npz), "upload")
upload_s, upload_peak = time.perf_counter() - t, peak_mib()
config = {"seed": 0, "fit": {"max_epochs": epochs, "patience": epochs}}
job, _ = storage.create_job("bench", "discover", {"dataset_id": record.id, "config": config,
                                                  "stream": mode == "stream"}, dataset_id=record.id)
t = time.perf_counter()
run_job(StoreLocation(str(root), str(root / "lg.db"), 30.0), job.id)
done = storage.job(job.id)
print(json.dumps({"mode": mode, "steps": record.n_steps, "upload_s": upload_s, "upload_peak_rss_mib": upload_peak,
                  "job_s": time.perf_counter() - t, "peak_rss_mib": peak_mib(), "state": done.state,
                  "error": done.error}))
"""

THREADS_CHILD = PRELUDE + r"""
threads, steps, seed = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
torch.set_num_threads(threads)
discover(sized(3000, seed + 1, distractor=True), DiscoveryConfig(seed=0))  # warm-up
data = sized(steps, seed, distractor=True)
t = time.perf_counter()
discover(data, DiscoveryConfig(seed=0))
print(json.dumps({"torch_threads": threads, "steps": data.n_steps, "wall_s": time.perf_counter() - t}))
"""


def child(code: str, *args: object, timeout: float) -> dict:
    env = {**os.environ, "RAY_AUTH_MODE": "disabled", "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                         timeout=timeout, cwd=REPO, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark child failed ({out.returncode}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def slope(xs: list[float], ys: list[float]) -> float | None:
    if len(xs) < 2:
        return None
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly, strict=True)) / sum((a - mx) ** 2 for a in lx)


def free_mib() -> float:
    with open("/proc/meminfo") as f:
        info = {line.split(":")[0]: float(line.split()[1]) for line in f}
    return info["MemAvailable"] / 1024


def sizes_part(sizes: list[int], seed: int, max_run_s: float) -> dict:
    print(f"\n1. discovery cost vs steps (painting){'':20}\n"
          f"{'steps':>10} {'episodes':>8} {'gen s':>7} {'wall s':>8} {'peak MiB':>9} {'units':>5} {'found':>5}")
    rows: list[dict] = []
    skipped = []
    for size in sizes:
        if rows:
            last = rows[-1]
            factor = size / last["steps"]
            if last["wall_s"] * factor > max_run_s or last["peak_rss_mib"] * factor > free_mib() / 2:
                skipped.append({"steps": size, "why": f"projected {last['wall_s'] * factor:.0f} s, "
                                f"{last['peak_rss_mib'] * factor:.0f} MiB (limits {max_run_s:.0f} s, "
                                f"{free_mib() / 2:.0f} MiB)"})
                print(f"{size:10d}  skipped: {skipped[-1]['why']}")
                continue
        row = child(SIZE_CHILD, size, seed, timeout=max_run_s * 3)
        rows.append(row)
        print(f"{row['steps']:10d} {row['episodes']:8d} {row['generate_s']:7.1f} {row['wall_s']:8.2f} "
              f"{row['peak_rss_mib']:9.0f} {row['units']:5d} {str(row['bucket_found']):>5}")
    steps = [r["steps"] for r in rows]
    result = {"rows": rows, "skipped": skipped,
              "loglog_slope_wall": slope(steps, [r["wall_s"] for r in rows]),
              "loglog_slope_peak_rss": slope(steps, [r["peak_rss_mib"] for r in rows])}
    if result["loglog_slope_wall"] is not None:
        print(f"log-log slope: wall {result['loglog_slope_wall']:.2f}, "
              f"peak memory {result['loglog_slope_peak_rss']:.2f}")
    return result


def mapper_part(steps: int, seed: int) -> dict:
    result = {}
    for variant, what in (("distractor", "painting + distractor: 2 attributes, 2 open variables"),
                          ("noisy", "noisy painting, 300 episodes: 1 attribute, 2 open variables")):
        print(f"\n2. serial vs Ray mapper ({what}, ~{steps} steps)\n"
              f"{'mapper':>8} {'steps':>8} {'wall s':>8} {'ray init s':>10} {'tasks':>6} {'driver MiB':>10}")
        rows = []
        for mode in ("serial", "ray1", "ray2"):
            with tempfile.TemporaryDirectory(prefix="lgray") as tmp:
                row = child(MAPPER_CHILD, mode, steps, seed, tmp, variant, timeout=900)
            rows.append(row)
            print(f"{mode:>8} {row['steps']:8d} {row['wall_s']:8.2f} {row['ray_init_s']:10.1f} {row['ray_tasks']:6d} "
                  f"{row['driver_peak_rss_mib']:10.0f}")
        same = all(r["graph"] == rows[0]["graph"] for r in rows)
        print(f"open variables {rows[0]['open']}; same graph from every mapper: {same}")
        for r in rows:
            r.pop("graph")
        result[variant] = {"rows": rows, "same_graph": same}
    return {**result["distractor"], "one_attribute": result["noisy"]}


def jobs_part(n_jobs: int) -> dict:
    print(f"\n3. {n_jobs} small discover jobs at once (painting 4x4x4, 120 episodes, 30 epochs)\n"
          f"{'executor':>9} {'wall s':>8} {'jobs/min':>9} {'ok':>4}")
    rows = []
    for kind in ("process", "ray"):
        with tempfile.TemporaryDirectory(prefix="lgjobs") as tmp:
            row = child(JOBS_CHILD, kind, n_jobs, tmp, timeout=1200)
        rows.append(row)
        print(f"{kind:>9} {row['wall_s']:8.1f} {row['jobs_per_min']:9.1f} {row['succeeded']:4d}")
    return {"rows": rows}


def streaming_part(steps: int, seed: int, chunk: int) -> dict:
    print(f"\n4. screening H(X | all attributes, action) of a ~{steps}-step NPZ: chunks of {chunk} vs in memory\n"
          f"{'mode':>10} {'wall s':>8} {'peak MiB':>9}")
    with tempfile.TemporaryDirectory(prefix="lgstream") as tmp:
        path = str(Path(tmp) / "data.npz")
        written = child(STREAM_WRITE_CHILD, steps, seed, path, timeout=900)
        rows = [child(STREAM_CHILD, mode, path, chunk, timeout=900) for mode in ("chunked", "in-memory")]
    for row in rows:
        print(f"{row['mode']:>10} {row['wall_s']:8.2f} {row['peak_rss_mib']:9.0f}")
    worst = max(abs(rows[0]["entropy"][v] - rows[1]["entropy"][v]) for v in rows[1]["entropy"])
    print(f"{written['steps']} steps, NPZ {written['npz_mib']:.0f} MiB; largest |difference| of H: {worst:.1e} nats")
    return {"data": written, "chunk_steps": chunk, "rows": rows, "max_abs_entropy_difference": worst}


def threads_part(steps: int, seed: int) -> dict:
    print(f"\n5. serial discovery (painting + distractor, ~{steps} steps) with 1 and 2 torch threads\n"
          f"{'threads':>8} {'wall s':>8}")
    rows = [child(THREADS_CHILD, n, steps, seed, timeout=900) for n in (1, 2)]
    for row in rows:
        print(f"{row['torch_threads']:8d} {row['wall_s']:8.2f}")
    return {"rows": rows}


def stream_discovery_part(sizes: list[int], seed: int, in_memory_max: int) -> dict:
    print(f"\n6. discovery over the stream (sample 500k steps, chunks 100k) vs in memory (to {in_memory_max} steps)\n"
          f"{'steps':>10} {'NPZ MiB':>8} {'mode':>9} {'wall s':>8} {'peak MiB':>9}  units")
    rows = []
    with tempfile.TemporaryDirectory(prefix="lgstreamdisc") as tmp:
        for steps in sizes:
            path = str(Path(tmp) / f"data_{steps}.npz")
            written = child(STREAM_DISCOVERY_WRITE_CHILD, steps, seed, path, timeout=3600)
            modes = ["stream"] + (["in-memory"] if steps <= in_memory_max else [])
            for mode in modes:
                row = {"steps": written["steps"], "npz_mib": written["npz_mib"],
                       "writer_peak_rss_mib": written["peak_rss_mib"],
                       **child(STREAM_DISCOVERY_CHILD, mode, path, timeout=3600)}
                rows.append(row)
                units = "; ".join(f"{a} {c} r={r:.2f} -> {t}" for a, c, r, t in row["units"]) or "none"
                print(f"{row['steps']:10d} {row['npz_mib']:8.0f} {mode:>9} {row['wall_s']:8.1f} "
                      f"{row['peak_rss_mib']:9.0f}  {units}")
            Path(path).unlink()
    stream = [r for r in rows if r["mode"] == "stream"]
    result = {"rows": rows, "sample_steps": 500_000, "chunk_steps": 100_000}
    if len(stream) >= 2:
        xs = [r["steps"] for r in stream]
        result["slope_wall"] = slope(xs, [r["wall_s"] for r in stream])
        result["slope_peak_rss"] = slope(xs, [r["peak_rss_mib"] for r in stream])
        print(f"stream log-log slopes: wall {result['slope_wall']:.2f}, peak memory {result['slope_peak_rss']:.2f}")
    return result


def service_stream_part(sizes: list[int], seed: int, epochs: int) -> dict:
    print(f"\n7. the service's big-upload path (store + discover job, DBN {epochs} epochs on the sample)\n"
          f"{'steps':>10} {'mode':>9} {'store s':>8} {'store MiB':>10} {'job s':>8} {'peak MiB':>9}  state")
    rows = []
    with tempfile.TemporaryDirectory(prefix="lgsvcstream") as tmp:
        for index, steps in enumerate(sizes):
            path = str(Path(tmp) / f"data_{steps}.npz")
            child(STREAM_DISCOVERY_WRITE_CHILD, steps, seed, path, timeout=3600)
            for mode in ["stream"] + (["in-memory"] if index == 0 else []):
                root = Path(tmp) / f"store_{steps}_{mode}"
                root.mkdir()
                row = child(SERVICE_STREAM_CHILD, mode, path, root, epochs, timeout=3600)
                rows.append(row)
                print(f"{row['steps']:10d} {mode:>9} {row['upload_s']:8.1f} {row['upload_peak_rss_mib']:10.0f} "
                      f"{row['job_s']:8.1f} {row['peak_rss_mib']:9.0f}  {row['state']}")
                shutil.rmtree(root)
            Path(path).unlink()
    return {"rows": rows, "fit_epochs": epochs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000, 10_000_000])
    parser.add_argument("--max-run-s", type=float, default=180.0, help="skip sizes projected to take longer")
    parser.add_argument("--mapper-steps", type=int, default=50_000)
    parser.add_argument("--jobs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--stream-steps", type=int, default=1_000_000)
    parser.add_argument("--stream-chunk", type=int, default=100_000)
    parser.add_argument("--stream-discovery-sizes", type=int, nargs="+",
                        default=[1_000_000, 3_000_000, 10_000_000, 30_000_000])
    parser.add_argument("--in-memory-max", type=int, default=3_000_000,
                        help="part 6 also runs in-memory discovery up to this many steps")
    parser.add_argument("--service-stream-sizes", type=int, nargs="+", default=[3_000_000, 10_000_000])
    parser.add_argument("--service-fit-epochs", type=int, default=3)
    parser.add_argument("--parts", nargs="+",
                        default=["sizes", "mapper", "jobs", "streaming", "threads", "stream-discovery",
                                 "service-stream"])
    parser.add_argument("--quick", action="store_true", help="10k and 100k steps, 10k for the mappers, 6 jobs")
    args = parser.parse_args()
    if args.quick:
        args.sizes, args.mapper_steps, args.jobs, args.stream_steps = [10_000, 100_000], 10_000, 6, 100_000
        args.stream_discovery_sizes, args.in_memory_max = [200_000, 1_000_000], 200_000
        args.service_stream_sizes, args.service_fit_epochs = [200_000], 1
    started = time.perf_counter()
    report: dict = {"command": "python " + " ".join(sys.argv), "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
                    "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                                "platform": platform.platform(), "load_avg_at_start": os.getloadavg()}}
    if "sizes" in args.parts:
        report["sizes"] = sizes_part(args.sizes, args.seed, args.max_run_s)
    if "mapper" in args.parts:
        report["mapper"] = mapper_part(args.mapper_steps, args.seed)
    if "jobs" in args.parts:
        report["jobs"] = jobs_part(args.jobs)
    if "streaming" in args.parts:
        report["streaming"] = streaming_part(args.stream_steps, args.seed, args.stream_chunk)
    if "threads" in args.parts:
        report["threads"] = threads_part(min(args.mapper_steps, 10_000), args.seed)
    if "stream-discovery" in args.parts:
        report["stream-discovery"] = stream_discovery_part(args.stream_discovery_sizes, args.seed, args.in_memory_max)
    if "service-stream" in args.parts:
        report["service-stream"] = service_stream_part(args.service_stream_sizes, args.seed, args.service_fit_epochs)
    report["machine"]["load_avg_at_end"] = os.getloadavg()
    report["total_s"] = time.perf_counter() - started
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    if RESULTS.exists() and set(args.parts) != {"sizes", "mapper", "jobs", "streaming", "threads", "stream-discovery",
                                                   "service-stream"}:
        previous = json.loads(RESULTS.read_text())  # parts not run now keep their last figures and command
        this_run = {k: report[k] for k in ("command", "when", "machine", "total_s")}
        report = {**previous, **{k: v for k, v in report.items() if k in args.parts},
                  "runs": [*previous.get("runs", []), this_run]}
    RESULTS.write_text(json.dumps(report, indent=2))
    print(f"\ntotal {time.perf_counter() - started:.0f} s; wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
