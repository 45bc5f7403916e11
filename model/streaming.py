"""Datasets bigger than memory: NPZ files read (and written) in chunks of episodes.

::

    NPZ (zip of .npy members) ──► NpzChunks: each member decompressed as a stream, cut at episode
                                   boundaries into Dataset chunks of about ``chunk_steps`` steps
    pass 1   per chunk: range and distinct values of every dimension    ──► the Discretizers discovery fits
    pass 2   per chunk: codes of (pa(X) at t, X)  ──► CountTable.add     (sufficient statistics n(y, x))
             H(X | pa(X)) = -(1/N) sum_{y,x} n(y, x) log(n(y, x) / n(y))            (eq. 2, counts)

The counts of the frequency estimator add up over chunks (and over machines:
:meth:`CountTable.merge`), so :func:`screen_npz` equals the in-memory screening for the same
parents, up to the order of a floating-point sum. Memory holds one chunk plus the table, whose
size is the number of distinct (parents, X) configurations, not the number of steps.

:func:`discover_npz` is the whole of Algorithm 1 over such a file: parent selection and the
search for memory units run in memory on a seeded sample of episodes (they need held-out
tables and each episode's history), then count tables of every step check the units and give
the entropies (its docstring has the passes). :class:`NpzWriter` writes such files chunk by
chunk. Only the counts estimator streams; :func:`screen_npz` needs gridded data or a fixed
``config.bins`` (the gap-finding cells of noisy data need all values), where
:func:`discover_npz` takes noisy data's cells from its sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import math
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from model.data import ActionSpace, AttributeSpec, Dataset
from model.discovery import ACTION, REWARD, DiscoveryConfig, TaskMapper, discover
from model.discretize import Discretizer
from model.errors import ConfigError, DatasetError, check_options
from model.graph import CausalGraph
from model.memory import MemoryUnit, latch_trace
from model.progress import ProgressCallback, silent

MAX_EXACT: int = inspect.signature(Discretizer.fit).parameters["max_exact"].default
"""Distinct values per dimension up to which cells are exact (the default of ``Discretizer.fit``)."""
REWARD_MAX_DISTINCT = 20
"""As in discovery's features: a reward with at most this many values is coded by value."""


# -- reading ------------------------------------------------------------------------------------------
class _NpyStream:
    """One ``.npy`` member of a zip, read row block by row block (never whole)."""

    def __init__(self, archive: zipfile.ZipFile, member: str) -> None:
        self.name = member
        self._file: IO[bytes] = archive.open(member)
        version = np.lib.format.read_magic(self._file)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(self._file)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(self._file)
        else:
            raise DatasetError(f"unsupported .npy version {version}", field=member)
        if fortran and len(shape) > 1:
            raise DatasetError("Fortran-ordered arrays cannot be streamed by rows", field=member)
        if dtype.hasobject:
            raise DatasetError("the archive holds an array that needs pickle", field=member)
        self.shape: tuple[int, ...] = tuple(shape)
        self.dtype = dtype
        self._row_bytes = int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize
        self._rows_read = 0

    def read(self, rows: int) -> np.ndarray:
        if self._rows_read + rows > self.shape[0]:
            raise DatasetError(f"asked for rows past the end ({self.shape[0]})", field=self.name)
        data = self._file.read(rows * self._row_bytes)
        if len(data) != rows * self._row_bytes:
            raise DatasetError("truncated array", field=self.name)
        self._rows_read += rows
        return np.frombuffer(data, dtype=self.dtype).reshape((rows, *self.shape[1:]))

    def close(self) -> None:
        self._file.close()


class NpzChunks:
    """The episodes of a dataset NPZ (``Dataset.to_npz_bytes``) as :class:`Dataset` chunks.

    Each chunk holds whole episodes, about ``chunk_steps`` steps (one episode longer than
    that is a chunk of its own). Iterating again reads the file again. The ``meta`` member
    is required: without it the action space would take a pass of its own to infer.
    """

    def __init__(self, path: str | Path, chunk_steps: int = 100_000) -> None:
        if chunk_steps < 1:
            raise ConfigError("must be >= 1", field="chunk_steps")
        self.path = Path(path)
        self.chunk_steps = chunk_steps
        with zipfile.ZipFile(self.path) as archive:
            members = {name.removesuffix(".npy") for name in archive.namelist()}
            for required in ("meta", "actions", "rewards", "episode_lengths"):
                if required not in members:
                    raise DatasetError("missing array (streaming needs the meta member)", field=required)
            with archive.open("meta.npy") as f:
                meta = json.loads(np.lib.format.read_array(f, allow_pickle=False).tobytes().decode())
            with archive.open("episode_lengths.npy") as f:
                self.episode_lengths = np.lib.format.read_array(f, allow_pickle=False).astype(np.int64)
        self.name = str(meta.get("name", "dataset"))
        self.attributes = tuple(AttributeSpec(str(a["name"]), int(a["dim"])) for a in meta["attributes"])
        self.action_space = ActionSpace.from_json(meta["action_space"])
        missing = {f"obs.{a.name}" for a in self.attributes} - members
        if missing:
            raise DatasetError("missing attribute", field=sorted(missing)[0])

    @property
    def n_steps(self) -> int:
        return int(self.episode_lengths.sum())

    def sha256(self) -> str:
        """``Dataset.sha256`` of the archive's dataset, read member by member in blocks."""
        digest = hashlib.sha256()
        header = {"attributes": [a.to_json() for a in self.attributes], "action_space": self.action_space.to_json()}
        digest.update(json.dumps(header, sort_keys=True).encode())
        digest.update(self.episode_lengths.astype("<i8").tobytes())
        action_dtype = "<i8" if self.action_space.discrete else "<f8"
        members = [("actions", action_dtype), ("rewards", "<f8")] + [(f"obs.{a.name}", "<f8") for a in self.attributes]
        with zipfile.ZipFile(self.path) as archive:
            for member, dtype in members:
                stream = _NpyStream(archive, f"{member}.npy")
                try:
                    rows, block = stream.shape[0], max(1, (1 << 22) // max(stream._row_bytes, 1))
                    for start in range(0, rows, block):
                        digest.update(stream.read(min(block, rows - start)).astype(dtype).tobytes())
                finally:
                    stream.close()
        return digest.hexdigest()

    def episode_ranges(self) -> list[tuple[int, int]]:
        """``[(first, end), ...]`` episode index ranges of the chunks."""
        ranges, start, steps = [], 0, 0
        for index, length in enumerate(self.episode_lengths):
            steps += int(length)
            if steps >= self.chunk_steps:
                ranges.append((start, index + 1))
                start, steps = index + 1, 0
        if start < self.episode_lengths.shape[0]:
            ranges.append((start, int(self.episode_lengths.shape[0])))
        return ranges

    def __iter__(self) -> Iterator[Dataset]:
        with zipfile.ZipFile(self.path) as archive:
            streams = {name: _NpyStream(archive, f"{name}.npy")
                       for name in ["actions", "rewards"] + [f"obs.{a.name}" for a in self.attributes]}
            try:
                for first, end in self.episode_ranges():
                    lengths = self.episode_lengths[first:end]
                    steps, obs_rows = int(lengths.sum()), int(lengths.sum()) + (end - first)
                    observations = {}
                    for spec in self.attributes:
                        rows = streams[f"obs.{spec.name}"].read(obs_rows).astype(np.float64)
                        observations[spec.name] = rows[:, None] if rows.ndim == 1 else rows
                    actions = streams["actions"].read(steps)
                    if self.action_space.discrete:
                        if actions.dtype.kind == "f" and (not np.all(np.isfinite(actions))
                                                          or np.any(actions != np.round(actions))):
                            raise DatasetError("discrete actions must be integers", field="actions")
                        actions = actions.astype(np.int64)
                    else:
                        actions = actions.astype(np.float64)
                        actions = actions[:, None] if actions.ndim == 1 else actions
                    try:
                        chunk = Dataset(self.name, self.attributes, self.action_space, observations, actions,
                                        streams["rewards"].read(steps).astype(np.float64), lengths.copy())
                    except DatasetError as exc:  # name the episode of the whole file, not of the chunk
                        episode = None if exc.episode is None else first + exc.episode
                        raise DatasetError(exc.reason, episode=episode, field=exc.field) from None
                    yield chunk
            finally:
                for stream in streams.values():
                    stream.close()


# -- pass 1: the cells ---------------------------------------------------------------------------------------
class _ValueSummary:
    """Range and (up to a cap) distinct values of each column, added up over chunks."""

    def __init__(self, cap: int) -> None:
        self.cap = cap
        self.lo: np.ndarray | None = None
        self.hi: np.ndarray | None = None
        self.distinct: list[np.ndarray | None] = []  # None once a column has more than `cap` values

    def add(self, values: np.ndarray) -> None:
        values = values.reshape(values.shape[0], -1)
        if values.shape[0] == 0:
            return
        lo, hi = values.min(axis=0), values.max(axis=0)
        if self.lo is None or self.hi is None:
            self.lo, self.hi, self.distinct = lo, hi, [np.zeros(0)] * values.shape[1]
        else:
            self.lo, self.hi = np.minimum(self.lo, lo), np.maximum(self.hi, hi)
        for d, seen in enumerate(self.distinct):
            if seen is not None:
                merged = np.union1d(seen, values[:, d])
                self.distinct[d] = merged if merged.size <= self.cap else None

    def stand_in(self) -> np.ndarray:
        """A small matrix with the same per-column range and distinct values (when they are few)."""
        assert self.lo is not None and self.hi is not None
        columns = [np.array([self.lo[d], self.hi[d]]) if seen is None else seen for d, seen in enumerate(self.distinct)]
        rows = max(c.size for c in columns)
        return np.stack([np.concatenate([c, np.full(rows - c.size, c[0])]) for c in columns], axis=1)

    def discretizer(self, bins: int | None, field: str) -> Discretizer:
        if bins is None and any(seen is None for seen in self.distinct):
            raise ConfigError(f"{field} has more than {MAX_EXACT} distinct values in a dimension: streaming "
                              "needs a fixed number of bins (DiscoveryConfig.bins)", field="bins")
        # Discretizer.fit on the stand-in gives the cuts and spacing it gives on all the data.
        return Discretizer.fit(self.stand_in(), bins)


class _CodingSummary:
    """The value summaries every coded variable needs, added up chunk by chunk (pass 1)."""

    def __init__(self, attributes: tuple[AttributeSpec, ...], action_space: ActionSpace) -> None:
        self.attributes = {a.name: _ValueSummary(MAX_EXACT) for a in attributes}
        self.action = None if action_space.discrete else _ValueSummary(MAX_EXACT)
        self.reward = _ValueSummary(REWARD_MAX_DISTINCT)

    def add(self, chunk: Dataset) -> None:
        for name, summary in self.attributes.items():
            summary.add(chunk.observations[name])
        if self.action is not None:
            self.action.add(chunk.actions)
        self.reward.add(chunk.rewards)

    def coding(self, config: DiscoveryConfig, sample: Dataset | None = None) -> tuple[StreamCoding, str]:
        """The coding, and where its cells come from: ``"all data"`` (gridded data, or ``config.bins``), or
        — only when a ``sample`` is given and the data is too noisy for exact cells — ``"sample"``."""
        try:
            discretizers = {name: s.discretizer(config.bins, f"attribute {name!r}")
                            for name, s in self.attributes.items()}
            if self.action is not None:
                discretizers[ACTION] = self.action.discretizer(config.bins, "the action")
            kind = "all data"
        except ConfigError:
            if sample is None:
                raise
            discretizers = {name: Discretizer.fit(sample.observations[name], config.bins) for name in self.attributes}
            if self.action is not None:
                discretizers[ACTION] = Discretizer.fit(sample.actions, config.bins)
            kind = "sample"
        values = self.reward.distinct[0]
        if values is not None:
            return StreamCoding(discretizers, values, None), kind
        lo, hi = float(self.reward.lo[0]), float(self.reward.hi[0])  # type: ignore[index]
        return StreamCoding(discretizers, None, Discretizer.fit(np.array([lo, hi]), config.reward_bins)), kind


@dataclass
class StreamCoding:
    """How each variable of a streamed dataset is coded, fitted on all chunks (pass 1)."""

    discretizers: dict[str, Discretizer]
    """Per attribute, and for a continuous action under the name ``action``."""
    reward_values: np.ndarray | None
    """The distinct rewards when there are at most :data:`REWARD_MAX_DISTINCT`."""
    reward_discretizer: Discretizer | None

    @classmethod
    def fit(cls, chunks: NpzChunks, config: DiscoveryConfig) -> StreamCoding:
        summary = _CodingSummary(chunks.attributes, chunks.action_space)
        for chunk in chunks:
            summary.add(chunk)
        return summary.coding(config)[0]

    def columns(self, chunk: Dataset) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """``(parents at t, targets)`` codes of a chunk, as discovery's features code them."""
        rows = chunk.current_obs_rows()
        parents, targets = {}, {}
        for spec in chunk.attributes:
            codes = self.discretizers[spec.name].codes(chunk.observations[spec.name])
            parents[spec.name], targets[spec.name] = codes[rows], codes[rows + 1]
        parents[ACTION] = chunk.actions if chunk.action_space.discrete else self.discretizers[ACTION].codes(
            chunk.actions)
        if self.reward_values is not None:
            targets[REWARD] = np.searchsorted(self.reward_values, chunk.rewards).astype(np.int64)
        else:
            assert self.reward_discretizer is not None
            targets[REWARD] = self.reward_discretizer.codes(chunk.rewards)
        return parents, targets


# -- pass 2: the sufficient statistics ---------------------------------------------------------------------
class CountTable:
    """Counts n(y_1..y_m, x) of one target and its parents: what the plug-in H(X | Y) needs.

    Tables of disjoint steps add up (:meth:`merge`), whatever the chunking.
    """

    def __init__(self, n_parents: int) -> None:
        self.keys = np.zeros((0, n_parents + 1), dtype=np.int64)
        """``(M, m + 1)`` distinct configurations: the parents' codes, then x."""
        self.counts = np.zeros(0, dtype=np.int64)

    @property
    def n(self) -> int:
        return int(self.counts.sum())

    def add(self, x: np.ndarray, parents: list[np.ndarray]) -> None:
        if np.asarray(x).shape[0] == 0:
            return
        rows = np.stack([*[np.asarray(p, dtype=np.int64) for p in parents], np.asarray(x, dtype=np.int64)], axis=1)
        keys, counts = np.unique(rows, axis=0, return_counts=True)
        self._combine(keys, counts)

    def merge(self, other: CountTable) -> CountTable:
        if other.keys.shape[1] != self.keys.shape[1]:
            raise ValueError(f"tables of {other.keys.shape[1] - 1} and {self.keys.shape[1] - 1} parents")
        self._combine(other.keys, other.counts)
        return self

    def _combine(self, keys: np.ndarray, counts: np.ndarray) -> None:
        union, inverse = np.unique(np.concatenate([self.keys, keys]), axis=0, return_inverse=True)
        self.counts = np.bincount(inverse.reshape(-1), weights=np.concatenate([self.counts, counts]),
                                  minlength=union.shape[0]).astype(np.int64)
        self.keys = union

    def entropy(self) -> float:
        """Plug-in H(X | parents) in nats (eq. 2 with frequency estimates)."""
        n = self.n
        if n == 0:
            return 0.0
        _, group = np.unique(self.keys[:, :-1], axis=0, return_inverse=True)
        group = group.reshape(-1)
        n_joint = self.counts.astype(np.float64)
        n_group = np.bincount(group, weights=n_joint)[group]
        return float(-(n_joint * np.log(n_joint / n_group)).sum() / n)


@dataclass(frozen=True)
class Screening:
    """Line 2-8 of Algorithm 1 for one variable, from the whole stream."""

    variable: str
    parents: tuple[str, ...]
    entropy: float
    """H(X | pa(X)) in nats over every step."""
    open: bool
    """``entropy > epsilon``: discovery would search hidden causes of this variable."""
    n_steps: int
    configurations: int
    """Distinct (parents, X) configurations: the size of the statistics kept."""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def screen_npz(
    path: str | Path,
    config: DiscoveryConfig | None = None,
    parents: dict[str, list[str]] | None = None,
    chunk_steps: int = 100_000,
) -> dict[str, Screening]:
    """Screen every variable (attributes at t+1, the reward) of the NPZ at ``path`` in two passes.

    ``parents`` maps a variable to its Markov parents (attribute names and ``"action"``);
    a variable left out gets all of them, as discovery does with ``select_parents=False``.
    Only the counts estimator streams: its statistics add up over chunks.
    """
    config = config or DiscoveryConfig()
    if config.estimator != "counts":
        raise ConfigError("only the counts estimator streams (the KDE needs all samples at once)", field="estimator")
    chunks = NpzChunks(path, chunk_steps)
    coding = StreamCoding.fit(chunks, config)
    names = [a.name for a in chunks.attributes]
    every_parent = names + [ACTION]
    chosen = {var: list((parents or {}).get(var, every_parent)) for var in names + [REWARD]}
    for var, pa in chosen.items():
        unknown = set(pa) - set(every_parent)
        if unknown:
            raise ConfigError(f"unknown parent(s) {sorted(unknown)} of {var!r}", field="parents")
    tables = {var: CountTable(len(pa)) for var, pa in chosen.items()}
    for chunk in chunks:
        parent_codes, targets = coding.columns(chunk)
        for var, table in tables.items():
            table.add(targets[var], [parent_codes[p] for p in chosen[var]])
    result = {}
    for var, table in tables.items():
        h = table.entropy()
        result[var] = Screening(var, tuple(chosen[var]), h, h > config.epsilon, table.n, int(table.counts.shape[0]))
    return result


# -- writing ------------------------------------------------------------------------------------------------
class NpzWriter:
    """Append episodes to a dataset NPZ without holding the dataset: ``add`` chunks, then ``close``.

    Each array grows in a raw temporary file beside ``path``; ``close`` writes the archive
    (the format of ``Dataset.to_npz_bytes``, deflate-compressed, zip64 for large members),
    copying the raw files in blocks. Nothing is written at ``path`` until ``close``.
    """

    def __init__(self, path: str | Path, attributes: tuple[AttributeSpec, ...], action_space: ActionSpace,
                 name: str = "dataset") -> None:
        self.path = Path(path)
        self.attributes, self.action_space, self.name = attributes, action_space, name
        self._parts: dict[str, tuple[Path, IO[bytes]]] = {}
        self._rows: dict[str, int] = {}
        self._dtypes: dict[str, np.dtype] = {}
        self._closed = False

    def add(self, chunk: Dataset) -> None:
        if chunk.attributes != self.attributes or chunk.action_space != self.action_space:
            raise DatasetError("a chunk with other attributes or another action space", field="attributes")
        arrays = {"actions": chunk.actions, "rewards": chunk.rewards, "episode_lengths": chunk.episode_lengths,
                  **{f"obs.{a.name}": chunk.observations[a.name] for a in self.attributes}}
        for member, array in arrays.items():
            array = np.ascontiguousarray(array)
            if member not in self._parts:
                raw = self.path.with_name(f".{self.path.name}.{member}.raw")
                self._parts[member] = (raw, raw.open("wb"))
                self._rows[member], self._dtypes[member] = 0, array.dtype
            self._parts[member][1].write(array.astype(self._dtypes[member], copy=False).tobytes())
            self._rows[member] += array.shape[0]

    def close(self) -> Path:
        if self._closed:
            return self.path
        if not self._parts:
            raise DatasetError("no episodes were added", field="trajectories")
        meta = {"format_version": 1, "name": self.name, "attributes": [a.to_json() for a in self.attributes],
                "action_space": self.action_space.to_json()}
        tail = {"actions": () if self.action_space.discrete else (int(self.action_space.dim or 1),)}
        tail.update({f"obs.{a.name}": (a.dim,) for a in self.attributes})
        try:
            with zipfile.ZipFile(self.path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1) as archive:
                meta_bytes = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
                with archive.open("meta.npy", "w") as f:
                    np.lib.format.write_array(f, meta_bytes, allow_pickle=False)
                for member, (raw, handle) in self._parts.items():
                    handle.close()
                    shape = (self._rows[member], *tail.get(member, ()))
                    header = {"descr": np.lib.format.dtype_to_descr(self._dtypes[member]),
                              "fortran_order": False, "shape": shape}
                    with archive.open(f"{member}.npy", "w", force_zip64=True) as f, raw.open("rb") as source:
                        np.lib.format.write_array_header_2_0(f, header)
                        while block := source.read(1 << 24):
                            f.write(block)
        finally:
            self._discard_parts()
        return self.path

    def _discard_parts(self) -> None:
        for raw, handle in self._parts.values():
            handle.close()
            raw.unlink(missing_ok=True)
        self._closed = True

    def __enter__(self) -> NpzWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:  # an error while writing: leave no half-written archive behind
            self._discard_parts()


# -- discovery over the stream ------------------------------------------------------------------------------
@dataclass(frozen=True)
class StreamOptions:
    """How :func:`discover_npz` reads a dataset too big for memory."""

    chunk_steps: int = 100_000
    """Steps per chunk read (whole episodes): with the sample, what memory holds."""
    sample_steps: int = 500_000
    """Steps of the random episodes that the search (Algorithm 1, in memory) runs on."""

    def __post_init__(self) -> None:
        check_options(self, [("chunk_steps", self.chunk_steps >= 1, "must be >= 1"),
                             ("sample_steps", self.sample_steps >= 100, "must be >= 100")])


BACKOFF = 1.0
"""Pseudo-count of the back-off of the stream's held-out check: p_k = (n_k(key, x) + a p_{k-1}) / (n_k(key) + a)."""


def discover_npz(
    path: str | Path,
    config: DiscoveryConfig | None = None,
    options: StreamOptions | None = None,
    progress: ProgressCallback = silent,
    mapper: TaskMapper | None = None,
) -> CausalGraph:
    """Algorithm 1 on an NPZ bigger than memory: search on a sample, check and measure on every step
    (:func:`discover_npz_with_sample` without the sample)."""
    return discover_npz_with_sample(path, config, options, progress, mapper)[0]


def discover_npz_with_sample(
    path: str | Path,
    config: DiscoveryConfig | None = None,
    options: StreamOptions | None = None,
    progress: ProgressCallback = silent,
    mapper: TaskMapper | None = None,
) -> tuple[CausalGraph, Dataset]:
    """The graph of :func:`discover_npz` and the sample of episodes it searched on (in memory:
    what a model fitted to a stream, such as the DBN of a service job, is fitted on).

    ::

        pass 1  every chunk: value summaries (exact cells of gridded data); keep the episodes
                of a seeded random sample of about ``sample_steps`` steps
        search  discover(sample): Markov parents and memory units, as in memory
        pass 2  every chunk: count tables n(pa, M_1..M_k, x) for k = 0..K of each variable,
                apart for fit and held-out episodes (held out: episodes outside the sample)
        pass 3  every held-out step: -log p_k(x | pa, M_1..M_k) under the fit tables with back-off,
                summed per episode: the gain of all of a variable's units together and its
                clustered standard error; units that fail the guard on the full data are dropped
        result  H(X | pa) and H(X | pa, M) over all steps (eq. 2, counts), each unit's gain

    Memory holds one chunk, the sample, the tables (distinct configurations, not steps) and
    a few numbers per episode. With fewer steps than ``sample_steps`` the sample is the whole
    dataset and the graph's units are those of :func:`model.discovery.discover` on it.
    """
    config = config or DiscoveryConfig()
    options = options or StreamOptions()
    if config.estimator != "counts":
        raise ConfigError("only the counts estimator streams (the KDE needs all samples at once)", field="estimator")
    chunks = NpzChunks(path, options.chunk_steps)
    n_chunks = len(chunks.episode_ranges())
    lengths = chunks.episode_lengths
    if lengths.shape[0] < 2:
        raise DatasetError("discovery needs at least two episodes (one is held out)", field="trajectories")
    rng = np.random.default_rng([config.seed, 11])
    in_sample = _sample_episodes(lengths, options.sample_steps, rng)

    # Pass 1: cells and the sample.
    summary = _CodingSummary(chunks.attributes, chunks.action_space)
    pieces: list[Dataset] = []
    for index, ((first, end), chunk) in enumerate(zip(chunks.episode_ranges(), chunks, strict=True)):
        summary.add(chunk)
        keep = np.flatnonzero(in_sample[first:end])
        if keep.size:
            pieces.append(chunk.subset(keep))
        progress("reading", 0.1 * (index + 1) / n_chunks, f"pass 1: chunk {index + 1}/{n_chunks}")
    sample = _concatenate(pieces)
    del pieces

    # The search, in memory on the sample (the fractions of its progress mapped to 0.1-0.6).
    def sample_progress(stage: str, fraction: float, message: str) -> None:
        progress(stage, 0.1 + 0.5 * fraction, f"sample of {sample.n_episodes} episodes: {message}")

    found = discover(sample, config, sample_progress, mapper)
    coding, coding_kind = summary.coding(config, sample)

    # Pass 2: count tables, fit and held-out apart.
    held_out = _held_out_episodes(in_sample, config.holdout_fraction, rng)
    variables = [a.name for a in chunks.attributes] + [REWARD]
    by_id = {u.id: u for u in found.memory_units}
    markov = {v: [p for p in found.variable(v).parents if p not in by_id] for v in variables}
    units = {v: [by_id[p] for p in found.variable(v).parents if p in by_id] for v in variables}
    tables = {v: [(CountTable(len(markov[v]) + k), CountTable(len(markov[v]) + k)) for k in range(len(units[v]) + 1)]
              for v in variables}
    for index, ((first, end), chunk) in enumerate(zip(chunks.episode_ranges(), chunks, strict=True)):
        parents, targets, latches, val = _chunk_columns(chunk, coding, found.memory_units, held_out[first:end])
        for var in variables:
            columns = [parents[p] for p in markov[var]] + [latches[u.id] for u in units[var]]
            for k, (fit_table, val_table) in enumerate(tables[var]):
                key = columns[:len(markov[var]) + k]
                fit_table.add(targets[var][~val], [c[~val] for c in key])
                val_table.add(targets[var][val], [c[val] for c in key])
        progress("counting", 0.6 + 0.2 * (index + 1) / n_chunks, f"pass 2: chunk {index + 1}/{n_chunks}")

    # Pass 3: the held-out check of each variable's units, clustered by episode.
    checked = [v for v in variables if units[v]]
    sums = {v: np.zeros(5) for v in checked}  # sum D_e, W_e, D_e^2, D_e W_e, W_e^2
    per_unit = {v: np.zeros(len(units[v])) for v in checked}
    if checked:
        for index, ((first, end), chunk) in enumerate(zip(chunks.episode_ranges(), chunks, strict=True)):
            parents, targets, latches, val = _chunk_columns(chunk, coding, found.memory_units, held_out[first:end])
            episode, _ = chunk.step_index()
            for var in checked:
                columns = [c[val] for c in [parents[p] for p in markov[var]] + [latches[u.id] for u in units[var]]]
                losses = _backoff_losses(targets[var][val], columns, [fit for fit, _ in tables[var]], len(markov[var]))
                d_step, w_step = losses[0] - losses[-1], np.ones(losses.shape[1])
                local = episode[val]
                d_e = np.bincount(local, weights=d_step, minlength=end - first)
                w_e = np.bincount(local, weights=w_step, minlength=end - first)
                sums[var] += [d_e.sum(), w_e.sum(), (d_e * d_e).sum(), (d_e * w_e).sum(), (w_e * w_e).sum()]
                per_unit[var] += (losses[:-1] - losses[1:]).sum(axis=1)
            progress("checking", 0.8 + 0.15 * (index + 1) / n_chunks, f"pass 3: chunk {index + 1}/{n_chunks}")

    # Result: whole-data entropies, and the units that hold on the full data.
    checks: dict[str, Any] = {}
    kept: dict[str, MemoryUnit] = {}  # unit id -> the unit with its gain on every step
    entropy: dict[str, dict[str, float]] = {}
    for var in variables:
        h = [fit.merge(val).entropy() for fit, val in tables[var]]
        holds = True
        if var in checked:
            s_d, s_w, s_dd, s_dw, s_ww = sums[var]
            gain = s_d / s_w if s_w else 0.0
            stderr = float(np.sqrt(max(s_dd - 2 * gain * s_dw + gain * gain * s_ww, 0.0)) / s_w) if s_w else math.inf
            holds = bool(s_w) and bool(gain >= max(config.min_information_gain, config.significance * stderr))
            checks[var] = {"units": [u.id for u in units[var]], "heldout_gain": float(gain), "heldout_stderr": stderr,
                           "heldout_steps": int(s_w), "unit_gains": (per_unit[var] / max(s_w, 1)).tolist(),
                           "kept": holds}
            if holds:
                kept.update({u.id: dataclasses.replace(u, information_gain=float(h[k] - h[k + 1]))
                             for k, u in enumerate(units[var])})
        entropy[var] = {"markov": float(h[0]), "final": float(h[-1] if holds else h[0])}
    graph_vars = [dataclasses.replace(v, parents=tuple(p for p in v.parents if p not in by_id or p in kept))
                  for v in found.variables if v.kind != "memory" or v.id in kept]
    progress("done", 1.0, f"{len(kept)} memory unit(s) on {int(lengths.sum())} steps")
    graph = CausalGraph(
        variables=graph_vars,
        memory_units=[kept[u.id] for u in found.memory_units if u.id in kept],
        conditional_entropy=entropy,
        config=config.to_json(),
        seed=config.seed,
        dataset_sha256=chunks.sha256(),
        diagnostics={**found.diagnostics, "stream": {
            "n_steps": int(lengths.sum()), "n_episodes": int(lengths.shape[0]),
            "sample_episodes": sample.n_episodes, "sample_steps": sample.n_steps,
            "chunk_steps": options.chunk_steps, "cells": coding_kind,
            "heldout_episodes": int(held_out.sum()), "checks": checks,
            "sample_entropy": found.conditional_entropy}},
    )
    return graph, sample


def _sample_episodes(lengths: np.ndarray, budget: int, rng: np.random.Generator) -> np.ndarray:
    """``(L,)`` bool: a seeded random set of episodes with about ``budget`` steps (all when fewer)."""
    chosen = np.zeros(lengths.shape[0], dtype=bool)
    if int(lengths.sum()) <= budget:
        chosen[:] = True
        return chosen
    order = rng.permutation(lengths.shape[0])
    n = int(np.searchsorted(np.cumsum(lengths[order]), budget)) + 1
    chosen[order[:max(n, 2)]] = True
    return chosen


def _held_out_episodes(in_sample: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """``(L,)`` bool: the episodes of the full-data check, outside the sample when there are enough."""
    n_val = min(max(1, int(round(fraction * in_sample.shape[0]))), in_sample.shape[0] - 1)
    pool = np.flatnonzero(~in_sample)
    if pool.shape[0] < n_val:  # the sample is (nearly) everything: hold out among all episodes
        pool = np.arange(in_sample.shape[0])
    held_out = np.zeros(in_sample.shape[0], dtype=bool)
    held_out[rng.choice(pool, size=n_val, replace=False)] = True
    return held_out


def _concatenate(pieces: list[Dataset]) -> Dataset:
    first = pieces[0]
    return Dataset(first.name, first.attributes, first.action_space,
                   {a.name: np.concatenate([p.observations[a.name] for p in pieces]) for a in first.attributes},
                   np.concatenate([p.actions for p in pieces]), np.concatenate([p.rewards for p in pieces]),
                   np.concatenate([p.episode_lengths for p in pieces]))


def _chunk_columns(
    chunk: Dataset, coding: StreamCoding, units: list[MemoryUnit], held_out: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray], np.ndarray]:
    """Codes at t, targets, ``(N,)`` latch values M_t of every unit, and the held-out mask of a chunk's steps."""
    parents, targets = coding.columns(chunk)
    rows = chunk.current_obs_rows()
    latches = {u.id: latch_trace(u.inside(chunk.observations[u.attribute]), chunk.obs_offsets)[rows].astype(np.int64)
               for u in units}
    episode, _ = chunk.step_index()
    return parents, targets, latches, held_out[episode]


def _lookup(table: CountTable, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(n(key, x), n(key))`` from ``table`` for each ``(S, m + 1)`` row (0 where unseen)."""
    def counts_of(keys: np.ndarray, counts: np.ndarray, query: np.ndarray) -> np.ndarray:
        if keys.shape[0] == 0:
            return np.zeros(query.shape[0])
        if keys.shape[1] == 0:  # no parents: one configuration
            return np.full(query.shape[0], counts.sum())
        _, inverse = np.unique(np.concatenate([keys, query]), axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        by_id = np.bincount(inverse[:keys.shape[0]], weights=counts, minlength=int(inverse.max()) + 1)
        return by_id[inverse[keys.shape[0]:]]

    joint = counts_of(table.keys, table.counts.astype(np.float64), rows)
    parent = counts_of(table.keys[:, :-1], table.counts.astype(np.float64), rows[:, :-1])
    return joint, parent


def _backoff_losses(x: np.ndarray, columns: list[np.ndarray], fit_tables: list[CountTable],
                    n_markov: int) -> np.ndarray:
    """``(K + 1, S)`` -log p_k(x | pa, M_1..M_k) on held-out steps, k = 0..K, each p_k backing off to p_{k-1}
    (and p_0 to the marginal of x): p_k = (n_k(key, x) + a p_{k-1}) / (n_k(key) + a), a = :data:`BACKOFF`."""
    s = x.shape[0]
    marginal_table = fit_tables[0]
    values, inverse = np.unique(marginal_table.keys[:, -1], return_inverse=True)
    n_x = np.bincount(inverse.reshape(-1), weights=marginal_table.counts.astype(np.float64), minlength=values.shape[0])
    position = np.clip(np.searchsorted(values, x), 0, max(values.shape[0] - 1, 0))
    seen = values.shape[0] > 0
    count_x = np.where(seen & (values[position] == x) if seen else np.zeros(s, dtype=bool),
                       n_x[position] if seen else 0.0, 0.0)
    p = (count_x + 1.0) / (n_x.sum() + values.shape[0] + 1.0)  # add-one marginal, room for an unseen value
    losses = np.empty((len(fit_tables), s))
    for k, table in enumerate(fit_tables):
        rows = np.stack([*columns[:n_markov + k], x], axis=1) if s else np.zeros((0, n_markov + k + 1), np.int64)
        joint, parent = _lookup(table, rows.astype(np.int64))
        p = (joint + BACKOFF * p) / (parent + BACKOFF)
        losses[k] = -np.log(p)
    return losses
