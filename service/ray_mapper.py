"""Discovery's independent searches as Ray tasks, and the one place latchgraph starts or joins Ray.

::

    discover(dataset, config, progress, mapper=RayMapper())
        for each variable and round:  mapper.map(run_search_task, [SearchTask(attribute=a) for a in attributes])
              │  fields every task shares (the dataset, the prepared targets) ──► ray.put, once
              └► one Ray task per attribute:  _apply(fn, task with shared fields as ObjectRefs) ──► candidates

Each :class:`model.discovery.SearchTask` carries its own seed, so the graph is the same
as a serial run's. The dataset is the same object in every round, so it is put in the
object store once per :class:`RayMapper` and reused until the mapper is dropped.

``ray`` is imported inside the functions only: without the ``ray`` extra nothing here runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from service.errors import SettingsError

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = "the Ray executor needs the ray extra: pip install 'latchgraph[ray]'"


def import_ray() -> Any:
    """``import ray``, or a :class:`SettingsError` that says how to install it."""
    try:
        import ray
    except ImportError:
        raise SettingsError(INSTALL_HINT) from None
    return ray


def init_ray(address: str | None = None, *, num_cpus: int | None = None, **options: Any) -> bool:
    """Connect this process to Ray, as ``ray.init`` resolves ``address``: a cluster at ``auto``,
    ``host:port`` or ``ray://host:10001``; with None, ``RAY_ADDRESS``, else the latest ``ray start``
    on this machine, else a new local Ray of ``num_cpus`` CPUs (all when None).

    Returns True when this call connected (the caller should ``ray.shutdown()`` when done),
    False when Ray was already initialised in this process (someone else owns it).
    """
    ray = import_ray()
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "ignore_reinit_error": True, **options}
    if num_cpus is not None:  # a connecting driver may not declare resources: only for a new local Ray
        kwargs["num_cpus"] = num_cpus
    attempts = CLIENT_CONNECT_ATTEMPTS if str(address or "").startswith("ray://") else 1
    attempt = 1
    while True:
        try:
            ray.init(address=address, **kwargs)
            return True
        except Exception as error:
            # A failed Ray Client connect leaves this process in client mode (Ray 2.60: the connect
            # disconnects its context but not the mode), and a later local ray.init then fails on an
            # assertion; shutdown() leaves the mode.
            with contextlib.suppress(Exception):
                ray.shutdown()
            # Only "the head could not start this client's server" is worth another try.
            if not isinstance(error, ConnectionAbortedError) or attempt >= attempts:
                raise
        time.sleep(CLIENT_RETRY_SECONDS * attempt)
        attempt += 1


CLIENT_CONNECT_ATTEMPTS = 3
"""Tries to connect to a ``ray://`` address: its server starts a server process per client, and on a
busy head node that start fails now and then ("Starting Ray client server failed")."""
CLIENT_RETRY_SECONDS = 2.0
"""Wait before the second try (twice that before the third)."""


def in_ray_worker() -> bool:
    """True inside a Ray worker process (a task or actor), False in a driver or without Ray."""
    ray = sys.modules.get("ray")
    if ray is None:  # nothing in this process imported Ray, so it is no Ray worker
        return False
    return bool(ray.is_initialized() and ray.get_runtime_context().worker.mode == ray.WORKER_MODE)


MAPPER_MIN_STEPS = 20_000
"""Smaller datasets search in the job's own worker: there a Ray task costs more than its work."""


def current_mapper(dataset: Any = None) -> RayMapper | None:
    """The mapper a discover job should use here; None is discovery's serial default.

    Ray tasks only when the job itself runs on Ray (the Ray executor) and the search has
    pieces worth spreading: two or more attributes (one task per attribute and round) and
    at least :data:`MAPPER_MIN_STEPS` steps. The process and thread executors never use Ray.
    """
    if not in_ray_worker():
        return None
    if dataset is not None and (len(dataset.attributes) < 2 or dataset.n_steps < MAPPER_MIN_STEPS):
        return None
    return RayMapper()


def _apply(fn: Callable[[Any], R], item: Any, **shared: Any) -> R:
    """Inside a Ray worker: put the shared fields (resolved by Ray from their ObjectRefs) back, then run."""
    if shared:
        item = dataclasses.replace(item, **shared)
    return fn(item)


class RayMapper:
    """A :class:`model.discovery.TaskMapper` that runs each item as a Ray task.

    Dataclass fields that hold the same object in every item of a ``map`` call are put in
    the object store once and passed by reference; an object shared by consecutive calls
    (the dataset) is not put again. Results come back in the order of the items.
    """

    distributed = True
    """Discovery also hands it the open variables, one task each (they nest their attribute searches)."""

    def __init__(self, num_cpus: float = 1.0, max_retries: int = 3) -> None:
        self.num_cpus = num_cpus
        self.max_retries = max_retries
        self.tasks = 0
        """Ray tasks submitted so far."""
        self.puts = 0
        """Objects put in the object store so far."""
        self._cache: dict[int, tuple[Any, Any]] = {}  # id(object) -> (object, ObjectRef); the object keeps id stable

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> list[R]:
        ray = import_ray()
        if not items:
            return []
        shared = _shared_fields(items)
        cache: dict[int, tuple[Any, Any]] = {}
        refs: dict[str, Any] = {}
        for name in shared:
            value = getattr(items[0], name)
            hit = self._cache.get(id(value))
            if hit is None or hit[0] is not value:
                hit = (value, ray.put(value))
                self.puts += 1
            cache[id(value)] = hit
            refs[name] = hit[1]
        self._cache = cache  # keep what this call shared (the dataset), drop the previous round's targets
        remote = ray.remote(_apply).options(num_cpus=self.num_cpus, max_retries=self.max_retries,
                                            name=getattr(fn, "__name__", "latchgraph-map"))
        stripped = [dataclasses.replace(item, **dict.fromkeys(shared)) if shared else item  # type: ignore[type-var]
                    for item in items]
        futures = [remote.remote(fn, item, **refs) for item in stripped]
        self.tasks += len(futures)
        return list(ray.get(futures))


def _shared_fields(items: Sequence[Any]) -> list[str]:
    """Names of the dataclass fields that hold one and the same object in every item."""
    first = items[0]
    if not dataclasses.is_dataclass(first) or isinstance(first, type):
        return []
    if any(type(item) is not type(first) for item in items):
        return []
    from model.data import Dataset

    names = []
    for f in dataclasses.fields(first):
        value = getattr(first, f.name)
        if value is None or isinstance(value, (int, float, str, bool, tuple)):
            continue  # small values travel inline
        # A dataset is put even for a single item: the next round reuses the reference.
        if isinstance(value, Dataset) or (len(items) > 1 and all(getattr(i, f.name) is value for i in items[1:])):
            names.append(f.name)
    return names
