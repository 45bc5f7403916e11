"""Screening datasets bigger than memory: step 1 of discovery from an NPZ file read in chunks of episodes.

::

    NPZ (zip of .npy members) ──► NpzChunks: each member decompressed as a stream, cut at episode
                                   boundaries into Dataset chunks of about ``chunk_steps`` steps
    pass 1   per chunk: range and distinct values of every dimension    ──► the Discretizers discovery fits
    pass 2   per chunk: codes of (pa(X) at t, X)  ──► CountTable.add     (sufficient statistics n(y, x))
             H(X | pa(X)) = -(1/N) sum_{y,x} n(y, x) log(n(y, x) / n(y))            (eq. 2, counts)

The counts of the frequency estimator add up over chunks (and over machines:
:meth:`CountTable.merge`), so the screening equals the in-memory one for the same parents,
up to the order of a floating-point sum. Memory holds one chunk plus the table, whose size
is the number of distinct (parents, X) configurations, not the number of steps.

What this covers, and what it does not (yet):

* the counts estimator with given parents: all attributes and the action (``select_parents=False``)
  or parents chosen elsewhere, e.g. by :func:`model.discovery.discover` on an in-memory subsample;
* cells derived from data with at most ``max_exact`` distinct values per dimension (gridded data)
  or a fixed ``config.bins``; the gap-finding cells of noisy continuous data need one more pass
  (a summed 200-bin histogram per dimension) and raise :class:`ConfigError` here;
* not parent selection by held-out score (it would need count tables of the fit and held-out
  episodes, and per-episode sums for the standard errors), nor the search for memory units
  (latches need each episode's history; streaming it means per-chunk candidate scoring).
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from model.data import ActionSpace, AttributeSpec, Dataset
from model.discovery import ACTION, REWARD, DiscoveryConfig
from model.discretize import Discretizer
from model.errors import ConfigError, DatasetError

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
                        actions = actions.astype(np.int64)
                    else:
                        actions = actions.astype(np.float64)
                        actions = actions[:, None] if actions.ndim == 1 else actions
                    yield Dataset(self.name, self.attributes, self.action_space, observations, actions,
                                  streams["rewards"].read(steps).astype(np.float64), lengths.copy())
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
        summaries = {a.name: _ValueSummary(MAX_EXACT) for a in chunks.attributes}
        action = None if chunks.action_space.discrete else _ValueSummary(MAX_EXACT)
        reward = _ValueSummary(REWARD_MAX_DISTINCT)
        for chunk in chunks:
            for name, summary in summaries.items():
                summary.add(chunk.observations[name])
            if action is not None:
                action.add(chunk.actions)
            reward.add(chunk.rewards)
        discretizers = {name: s.discretizer(config.bins, f"attribute {name!r}") for name, s in summaries.items()}
        if action is not None:
            discretizers[ACTION] = action.discretizer(config.bins, "the action")
        values = reward.distinct[0]
        if values is not None:
            return cls(discretizers, values, None)
        lo, hi = float(reward.lo[0]), float(reward.hi[0])  # type: ignore[index]
        return cls(discretizers, None, Discretizer.fit(np.array([lo, hi]), config.reward_bins))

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
