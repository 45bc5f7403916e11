"""Trajectory datasets: object-attribute observations, actions and rewards.

A dataset is a set of episodes. Episode ``l`` with ``T_l`` steps holds

* ``observations[name]``: ``(T_l + 1, dim)`` floats for every attribute,
* ``actions``: ``(T_l,)`` ints in ``[0, n)`` (discrete) or ``(T_l, k)`` floats,
* ``rewards``: ``(T_l,)`` floats; ``r_t`` is received for taking ``a_t`` at ``o_t``.

Internally the episodes are stored concatenated ("flat"), which is what the
estimators want and what the NPZ format holds::

    obs.<name>       (sum_l (T_l + 1), dim)  float64
    actions          (sum_l T_l,) int64  |  (sum_l T_l, k) float64
    rewards          (sum_l T_l,)  float64
    episode_lengths  (L,)          int64    (T_l for each episode)

Validation is strict: every problem is reported with the episode and field it
concerns, and nothing is dropped or coerced silently.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from model.errors import DatasetError

FORMAT_VERSION = 1


@dataclass(frozen=True)
class AttributeSpec:
    """An observed object attribute (e.g. the brush tip position)."""

    name: str
    """Identifier, unique in the dataset; also the variable id in the causal graph."""
    dim: int
    """Number of floats per observation row."""

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "dim": self.dim}


@dataclass(frozen=True)
class ActionSpace:
    """Either ``n`` discrete actions or a ``dim``-vector of floats."""

    kind: Literal["discrete", "continuous"]
    n: int | None = None
    """Number of discrete actions (discrete spaces only)."""
    dim: int | None = None
    """Length of the action vector (continuous spaces only)."""

    def __post_init__(self) -> None:
        if self.kind == "discrete":
            if not isinstance(self.n, int) or self.n < 1 or self.dim is not None:
                raise DatasetError("a discrete action space needs an integer n >= 1", field="action_space")
        elif self.kind == "continuous":
            if not isinstance(self.dim, int) or self.dim < 1 or self.n is not None:
                raise DatasetError("a continuous action space needs an integer dim >= 1", field="action_space")
        else:
            raise DatasetError(f"unknown kind {self.kind!r} (discrete or continuous)", field="action_space.kind")

    @property
    def discrete(self) -> bool:
        return self.kind == "discrete"

    def to_json(self) -> dict[str, Any]:
        if self.kind == "discrete":
            return {"kind": "discrete", "n": self.n}
        return {"kind": "continuous", "dim": self.dim}

    @classmethod
    def from_json(cls, doc: Any) -> ActionSpace:
        if not isinstance(doc, Mapping):
            raise DatasetError("must be an object", field="action_space")
        kind = doc.get("kind")
        if kind == "discrete":
            n = doc.get("n")
            if isinstance(n, bool) or not isinstance(n, int):
                raise DatasetError("must be an integer", field="action_space.n")
            return cls("discrete", n=n)
        if kind == "continuous":
            dim = doc.get("dim")
            if isinstance(dim, bool) or not isinstance(dim, int):
                raise DatasetError("must be an integer", field="action_space.dim")
            return cls("continuous", dim=dim)
        raise DatasetError(f"unknown kind {kind!r} (discrete or continuous)", field="action_space.kind")


@dataclass(frozen=True)
class Episode:
    """One episode, as views into the flat arrays of its dataset."""

    observations: dict[str, np.ndarray]
    """``(T + 1, dim)`` per attribute."""
    actions: np.ndarray
    """``(T,)`` int64 or ``(T, k)`` float64."""
    rewards: np.ndarray
    """``(T,)`` float64."""

    @property
    def length(self) -> int:
        return int(self.rewards.shape[0])


@dataclass
class Dataset:
    """Episodes of object-attribute observations, actions and rewards (flat storage)."""

    name: str
    attributes: tuple[AttributeSpec, ...]
    action_space: ActionSpace
    observations: dict[str, np.ndarray]
    """Flat ``(sum (T_l + 1), dim)`` float64 per attribute."""
    actions: np.ndarray
    rewards: np.ndarray
    episode_lengths: np.ndarray
    """``(L,)`` int64: the number of steps ``T_l`` of each episode."""
    _sha256: str | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        validate_flat(self)

    # -- shape helpers -------------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        return int(self.episode_lengths.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def attribute_names(self) -> list[str]:
        return [a.name for a in self.attributes]

    def attribute(self, name: str) -> AttributeSpec:
        for spec in self.attributes:
            if spec.name == name:
                return spec
        raise DatasetError(f"unknown attribute {name!r}", field="attributes")

    @property
    def step_offsets(self) -> np.ndarray:
        """``(L + 1,)`` start of each episode in the flat step arrays."""
        return np.concatenate([[0], np.cumsum(self.episode_lengths)]).astype(np.int64)

    @property
    def obs_offsets(self) -> np.ndarray:
        """``(L + 1,)`` start of each episode in the flat observation arrays."""
        return np.concatenate([[0], np.cumsum(self.episode_lengths + 1)]).astype(np.int64)

    def step_index(self) -> tuple[np.ndarray, np.ndarray]:
        """For every flat step: its episode and its time ``t`` within the episode."""
        lengths = self.episode_lengths
        episode = np.repeat(np.arange(self.n_episodes, dtype=np.int64), lengths)
        time = np.arange(self.n_steps, dtype=np.int64) - np.repeat(self.step_offsets[:-1], lengths)
        return episode, time

    def current_obs_rows(self) -> np.ndarray:
        """Flat observation row of ``o_t`` for every flat step (``o_{t+1}`` is this + 1)."""
        episode, _ = self.step_index()
        return np.arange(self.n_steps, dtype=np.int64) + episode

    def episode(self, index: int) -> Episode:
        if not 0 <= index < self.n_episodes:
            raise IndexError(index)
        s0, s1 = self.step_offsets[index], self.step_offsets[index + 1]
        o0, o1 = self.obs_offsets[index], self.obs_offsets[index + 1]
        return Episode(
            observations={k: v[o0:o1] for k, v in self.observations.items()},
            actions=self.actions[s0:s1],
            rewards=self.rewards[s0:s1],
        )

    def episodes(self) -> Iterator[Episode]:
        for i in range(self.n_episodes):
            yield self.episode(i)

    def subset(self, indices: Sequence[int] | np.ndarray) -> Dataset:
        """A new dataset of the given episodes, in the given order."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size == 0:
            raise DatasetError("a subset needs at least one episode", field="trajectories")
        so, oo = self.step_offsets, self.obs_offsets
        steps = np.concatenate([np.arange(so[i], so[i + 1]) for i in idx])
        rows = np.concatenate([np.arange(oo[i], oo[i + 1]) for i in idx])
        return Dataset(
            name=self.name,
            attributes=self.attributes,
            action_space=self.action_space,
            observations={k: v[rows] for k, v in self.observations.items()},
            actions=self.actions[steps],
            rewards=self.rewards[steps],
            episode_lengths=self.episode_lengths[idx],
        )

    # -- identity ------------------------------------------------------------------------------
    @property
    def sha256(self) -> str:
        """Content hash: attributes, action space and every array (the name is not hashed)."""
        if self._sha256 is None:
            digest = hashlib.sha256()
            header = {
                "attributes": [a.to_json() for a in self.attributes],
                "action_space": self.action_space.to_json(),
            }
            digest.update(json.dumps(header, sort_keys=True).encode())
            for array in [self.episode_lengths, self.actions, self.rewards] + [
                self.observations[a.name] for a in self.attributes
            ]:
                digest.update(np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<")).tobytes())
            self._sha256 = digest.hexdigest()
        return self._sha256

    # -- construction --------------------------------------------------------------------------
    @classmethod
    def from_episodes(
        cls,
        name: str,
        attributes: Sequence[AttributeSpec],
        action_space: ActionSpace,
        episodes: Sequence[Episode],
    ) -> Dataset:
        if len(episodes) == 0:
            raise DatasetError("the dataset has no episodes", field="trajectories")
        attributes = tuple(attributes)
        _check_attribute_specs(attributes)
        for index, ep in enumerate(episodes):
            _check_episode_shapes(index, ep, attributes, action_space)
        observations = {
            a.name: np.concatenate([np.asarray(ep.observations[a.name], dtype=np.float64) for ep in episodes])
            for a in attributes
        }
        action_dtype = np.int64 if action_space.discrete else np.float64
        return cls(
            name=name,
            attributes=attributes,
            action_space=action_space,
            observations=observations,
            actions=np.concatenate([np.asarray(ep.actions, dtype=action_dtype) for ep in episodes]),
            rewards=np.concatenate([np.asarray(ep.rewards, dtype=np.float64) for ep in episodes]),
            episode_lengths=np.array([ep.length for ep in episodes], dtype=np.int64),
        )

    # -- JSON ----------------------------------------------------------------------------------
    @classmethod
    def from_json(cls, doc: Any) -> Dataset:
        """Parse and validate the JSON interchange document (already decoded)."""
        if not isinstance(doc, Mapping):
            raise DatasetError("the document must be a JSON object")
        name = doc.get("name", "dataset")
        if not isinstance(name, str) or not name:
            raise DatasetError("must be a non-empty string", field="name")
        raw_attrs = doc.get("attributes")
        if not isinstance(raw_attrs, list) or not raw_attrs:
            raise DatasetError("must be a non-empty list", field="attributes")
        attributes = []
        for i, raw in enumerate(raw_attrs):
            if not isinstance(raw, Mapping):
                raise DatasetError("must be an object", field=f"attributes[{i}]")
            attr_name, dim = raw.get("name"), raw.get("dim")
            if not isinstance(attr_name, str) or not attr_name:
                raise DatasetError("must be a non-empty string", field=f"attributes[{i}].name")
            if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
                raise DatasetError("must be an integer >= 1", field=f"attributes[{i}].dim")
            attributes.append(AttributeSpec(attr_name, dim))
        _check_attribute_specs(tuple(attributes))
        action_space = ActionSpace.from_json(doc.get("action_space"))
        trajectories = doc.get("trajectories")
        if not isinstance(trajectories, list):
            raise DatasetError("must be a list", field="trajectories")
        if not trajectories:
            raise DatasetError("the dataset has no episodes", field="trajectories")
        episodes = [_episode_from_json(i, t, attributes, action_space) for i, t in enumerate(trajectories)]
        return cls.from_episodes(name, attributes, action_space, episodes)

    def to_json(self) -> dict[str, Any]:
        trajectories = []
        for ep in self.episodes():
            trajectories.append(
                {
                    "observations": {k: v.tolist() for k, v in ep.observations.items()},
                    "actions": ep.actions.tolist(),
                    "rewards": ep.rewards.tolist(),
                }
            )
        return {
            "name": self.name,
            "attributes": [a.to_json() for a in self.attributes],
            "action_space": self.action_space.to_json(),
            "trajectories": trajectories,
        }

    # -- NPZ -----------------------------------------------------------------------------------
    def to_npz_bytes(self) -> bytes:
        buffer = io.BytesIO()
        meta = {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "attributes": [a.to_json() for a in self.attributes],
            "action_space": self.action_space.to_json(),
        }
        arrays: dict[str, np.ndarray] = {f"obs.{k}": v for k, v in self.observations.items()}
        arrays.update(
            meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
            actions=self.actions,
            rewards=self.rewards,
            episode_lengths=self.episode_lengths,
        )
        np.savez_compressed(buffer, allow_pickle=False, **arrays)
        return buffer.getvalue()

    @classmethod
    def from_npz(cls, source: str | Path | io.BytesIO | bytes, name: str | None = None) -> Dataset:
        """Read the NPZ format. Pickled arrays are refused.

        The attribute list, action space and name come from the optional ``meta``
        member; without it they are inferred (attribute ``dim`` from the array's
        columns; integer actions are discrete with ``n = max + 1``).
        """
        if isinstance(source, bytes):
            source = io.BytesIO(source)
        try:
            archive = np.load(source, allow_pickle=False)
        except Exception as exc:  # zipfile / numpy raise a zoo of types here
            raise DatasetError(f"not a readable .npz archive ({exc})") from None
        with archive:
            try:
                members = {key: archive[key] for key in archive.files}
            except ValueError as exc:  # object arrays need pickles
                raise DatasetError(f"the archive holds an array that needs pickle: {exc}") from None
            except Exception as exc:
                raise DatasetError(f"not a readable .npz archive ({exc})") from None
        meta: dict[str, Any] = {}
        if "meta" in members:
            try:
                meta = json.loads(members.pop("meta").tobytes().decode())
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise DatasetError(f"unreadable meta member ({exc})", field="meta") from None
        for required in ("actions", "rewards", "episode_lengths"):
            if required not in members:
                raise DatasetError("missing array", field=required)
        lengths = members.pop("episode_lengths")
        actions = members.pop("actions")
        rewards = members.pop("rewards")
        observations = {}
        for key in list(members):
            if not key.startswith("obs."):
                raise DatasetError(
                    "unexpected array (expected obs.<name>, actions, rewards, episode_lengths)", field=key
                )
            observations[key[4:]] = members.pop(key)
        if not observations:
            raise DatasetError("no obs.<name> arrays", field="obs")
        for key, arr in [("episode_lengths", lengths), ("actions", actions), ("rewards", rewards)] + [
            (f"obs.{k}", v) for k, v in observations.items()
        ]:
            if arr.dtype.kind not in "iuf" and not (key == "actions" and arr.dtype.kind == "b"):
                raise DatasetError(f"numeric array expected, got dtype {arr.dtype}", field=key)
        if lengths.dtype.kind not in "iu":
            raise DatasetError("integers expected", field="episode_lengths")
        if "attributes" in meta:
            try:
                attributes = tuple(AttributeSpec(str(a["name"]), int(a["dim"])) for a in meta["attributes"])
            except (KeyError, TypeError, ValueError):
                raise DatasetError("malformed attribute list", field="meta.attributes") from None
        else:
            attributes = tuple(
                AttributeSpec(k, int(v.shape[1]) if v.ndim == 2 else 1) for k, v in sorted(observations.items())
            )
        _check_attribute_specs(attributes)
        declared = {a.name for a in attributes}
        for key in observations:
            if key not in declared:
                raise DatasetError("unknown attribute", field=f"obs.{key}")
        for spec in attributes:
            if spec.name not in observations:
                raise DatasetError("missing attribute", field=f"obs.{spec.name}")
            if observations[spec.name].ndim == 1 and spec.dim == 1:
                observations[spec.name] = observations[spec.name][:, None]
        if "action_space" in meta:
            action_space = ActionSpace.from_json(meta["action_space"])
        elif actions.dtype.kind in "iu" and actions.ndim == 1:
            action_space = ActionSpace("discrete", n=int(actions.max()) + 1 if actions.size else 1)
        else:
            action_space = ActionSpace("continuous", dim=int(actions.shape[1]) if actions.ndim == 2 else 1)
            if actions.ndim == 1:
                actions = actions[:, None]
        if action_space.discrete:
            if actions.dtype.kind == "f":
                if not np.all(np.isfinite(actions)) or np.any(actions != np.round(actions)):
                    raise DatasetError("discrete actions must be integers", field="actions")
            actions = actions.astype(np.int64)
        else:
            actions = actions.astype(np.float64)
        return cls(
            name=name or str(meta.get("name", "dataset")),
            attributes=attributes,
            action_space=action_space,
            observations={k: v.astype(np.float64) for k, v in observations.items()},
            actions=actions,
            rewards=rewards.astype(np.float64),
            episode_lengths=lengths.astype(np.int64),
        )


# -- files ---------------------------------------------------------------------------------------
def load_dataset(path: str | Path) -> Dataset:
    """Read a ``.json`` or ``.npz`` dataset file."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"no such file: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return Dataset.from_npz(path)
    if suffix == ".json":
        try:
            doc = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{path} is not valid JSON ({exc})") from None
        return Dataset.from_json(doc)
    raise DatasetError(f"unsupported file type {suffix!r} (use .json or .npz)")


def save_dataset(dataset: Dataset, path: str | Path) -> Path:
    """Write ``.json`` or ``.npz`` (by suffix), atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        payload = dataset.to_npz_bytes()
    elif suffix == ".json":
        payload = json.dumps(dataset.to_json()).encode()
    else:
        raise DatasetError(f"unsupported file type {suffix!r} (use .json or .npz)")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(payload)
    tmp.replace(path)
    return path


# -- validation ----------------------------------------------------------------------------------
def _check_attribute_specs(attributes: tuple[AttributeSpec, ...]) -> None:
    if not attributes:
        raise DatasetError("at least one attribute is needed", field="attributes")
    seen: set[str] = set()
    for i, spec in enumerate(attributes):
        if spec.name in seen:
            raise DatasetError(f"duplicate attribute {spec.name!r}", field=f"attributes[{i}].name")
        if spec.name in ("reward", "action") or spec.name.startswith("M"):
            # These ids are taken by the causal graph's own variables.
            if spec.name in ("reward", "action") or spec.name[1:].isdigit():
                raise DatasetError(f"attribute name {spec.name!r} is reserved", field=f"attributes[{i}].name")
        seen.add(spec.name)
        if spec.dim < 1:
            raise DatasetError("dim must be >= 1", field=f"attributes[{i}].dim")


def _float_matrix(value: Any, rows: int | None, cols: int, *, episode: int, field: str) -> np.ndarray:
    if not isinstance(value, list):
        raise DatasetError("must be a list of rows", episode=episode, field=field)
    for r, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            got = len(row) if isinstance(row, list) else type(row).__name__
            raise DatasetError(f"row {r} must hold {cols} numbers, got {got}", episode=episode, field=field)
        for x in row:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                raise DatasetError(f"row {r} holds a non-number {x!r}", episode=episode, field=field)
            if not math.isfinite(x):
                raise DatasetError(f"row {r} holds {x!r} (NaN or infinity)", episode=episode, field=field)
    array = np.asarray(value, dtype=np.float64).reshape(len(value), cols)
    if rows is not None and array.shape[0] != rows:
        raise DatasetError(f"expected {rows} rows, got {array.shape[0]}", episode=episode, field=field)
    return array


def _episode_from_json(index: int, raw: Any, attributes: list[AttributeSpec], space: ActionSpace) -> Episode:
    if not isinstance(raw, Mapping):
        raise DatasetError("must be an object", episode=index, field=f"trajectories[{index}]")
    prefix = f"trajectories[{index}]"
    for key in ("observations", "actions", "rewards"):
        if key not in raw:
            raise DatasetError("missing", episode=index, field=f"{prefix}.{key}")
    unknown = set(raw) - {"observations", "actions", "rewards"}
    if unknown:
        raise DatasetError(f"unknown keys {sorted(unknown)}", episode=index, field=prefix)
    rewards_raw = raw["rewards"]
    if not isinstance(rewards_raw, list):
        raise DatasetError("must be a list of numbers", episode=index, field=f"{prefix}.rewards")
    rewards = _float_matrix([[x] if not isinstance(x, list) else x for x in rewards_raw], None, 1,
                            episode=index, field=f"{prefix}.rewards")[:, 0]
    steps = rewards.shape[0]
    obs_raw = raw["observations"]
    if not isinstance(obs_raw, Mapping):
        raise DatasetError("must be an object keyed by attribute", episode=index, field=f"{prefix}.observations")
    names = {a.name for a in attributes}
    for key in obs_raw:
        if key not in names:
            raise DatasetError("unknown attribute", episode=index, field=f"{prefix}.observations.{key}")
    observations = {}
    for spec in attributes:
        if spec.name not in obs_raw:
            raise DatasetError("missing attribute", episode=index, field=f"{prefix}.observations.{spec.name}")
        observations[spec.name] = _float_matrix(
            obs_raw[spec.name], None, spec.dim, episode=index, field=f"{prefix}.observations.{spec.name}"
        )
    actions_raw = raw["actions"]
    if not isinstance(actions_raw, list):
        raise DatasetError("must be a list", episode=index, field=f"{prefix}.actions")
    if space.discrete:
        for t, a in enumerate(actions_raw):
            if isinstance(a, bool) or not isinstance(a, int):
                raise DatasetError(f"step {t}: discrete action must be an integer, got {a!r}",
                                   episode=index, field=f"{prefix}.actions")
            assert space.n is not None
            if not 0 <= a < space.n:
                raise DatasetError(f"step {t}: action {a} is outside [0, {space.n})",
                                   episode=index, field=f"{prefix}.actions")
        actions = np.asarray(actions_raw, dtype=np.int64).reshape(len(actions_raw))
    else:
        assert space.dim is not None
        actions = _float_matrix(actions_raw, None, space.dim, episode=index, field=f"{prefix}.actions")
    ep = Episode(observations=observations, actions=actions, rewards=rewards)
    _check_episode_shapes(index, ep, tuple(attributes), space, prefix=prefix)
    del steps
    return ep


def _check_episode_shapes(
    index: int, ep: Episode, attributes: tuple[AttributeSpec, ...], space: ActionSpace, prefix: str | None = None
) -> None:
    prefix = prefix or f"trajectories[{index}]"
    rewards = np.asarray(ep.rewards)
    if rewards.ndim != 1:
        raise DatasetError("must be a flat list", episode=index, field=f"{prefix}.rewards")
    steps = rewards.shape[0]
    if steps == 0:
        raise DatasetError("an episode needs at least one step", episode=index, field=f"{prefix}.rewards")
    for spec in attributes:
        if spec.name not in ep.observations:
            raise DatasetError("missing attribute", episode=index, field=f"{prefix}.observations.{spec.name}")
        obs = np.asarray(ep.observations[spec.name])
        if obs.ndim != 2 or obs.shape[1] != spec.dim:
            raise DatasetError(f"rows must hold {spec.dim} numbers, got shape {obs.shape}",
                               episode=index, field=f"{prefix}.observations.{spec.name}")
        if obs.shape[0] != steps + 1:
            raise DatasetError(
                f"{obs.shape[0]} observation rows for {steps} rewards: T+1 rows are needed for T steps",
                episode=index, field=f"{prefix}.observations.{spec.name}")
    actions = np.asarray(ep.actions)
    if actions.shape[0] != steps:
        raise DatasetError(f"{actions.shape[0]} actions for {steps} rewards: one action per step is needed",
                           episode=index, field=f"{prefix}.actions")


def validate_flat(ds: Dataset) -> None:
    """Check the flat arrays of a dataset; raises :class:`DatasetError` naming episode and field."""
    if not isinstance(ds.name, str) or not ds.name:
        raise DatasetError("must be a non-empty string", field="name")
    _check_attribute_specs(tuple(ds.attributes))
    lengths = np.asarray(ds.episode_lengths)
    if lengths.ndim != 1 or lengths.size == 0:
        raise DatasetError("the dataset has no episodes", field="episode_lengths")
    if np.any(lengths < 1):
        bad = int(np.argmax(lengths < 1))
        raise DatasetError("an episode needs at least one step", episode=bad, field="episode_lengths")
    n_steps = int(lengths.sum())
    n_obs = n_steps + lengths.size
    if ds.rewards.ndim != 1 or ds.rewards.shape[0] != n_steps:
        raise DatasetError(f"expected shape ({n_steps},) from episode_lengths, got {ds.rewards.shape}",
                           field="rewards")
    _check_finite(ds, ds.rewards, "rewards", per_obs=False)
    if ds.actions.shape[0] != n_steps:
        raise DatasetError(f"expected {n_steps} actions from episode_lengths, got {ds.actions.shape[0]}",
                           field="actions")
    space = ds.action_space
    if space.discrete:
        if ds.actions.ndim != 1 or ds.actions.dtype.kind not in "iu":
            raise DatasetError("discrete actions must be a flat integer array", field="actions")
        assert space.n is not None
        bad_mask = (ds.actions < 0) | (ds.actions >= space.n)
        if np.any(bad_mask):
            step = int(np.argmax(bad_mask))
            episode, t = _locate_step(lengths, step)
            raise DatasetError(f"step {t}: action {int(ds.actions[step])} is outside [0, {space.n})",
                               episode=episode, field="actions")
    else:
        if ds.actions.ndim != 2 or ds.actions.shape[1] != space.dim:
            raise DatasetError(f"continuous actions must have shape (steps, {space.dim}), got {ds.actions.shape}",
                               field="actions")
        _check_finite(ds, ds.actions, "actions", per_obs=False)
    for spec in ds.attributes:
        if spec.name not in ds.observations:
            raise DatasetError("missing attribute", field=f"obs.{spec.name}")
        obs = ds.observations[spec.name]
        if obs.ndim != 2 or obs.shape != (n_obs, spec.dim):
            raise DatasetError(f"expected shape ({n_obs}, {spec.dim}) (T+1 rows per episode), got {obs.shape}",
                               field=f"obs.{spec.name}")
        _check_finite(ds, obs, f"obs.{spec.name}", per_obs=True)
    for key in ds.observations:
        if key not in {a.name for a in ds.attributes}:
            raise DatasetError("unknown attribute", field=f"obs.{key}")


def _locate_step(lengths: np.ndarray, index: int, per_obs: bool = False) -> tuple[int, int]:
    sizes = lengths + 1 if per_obs else lengths
    ends = np.cumsum(sizes)
    episode = int(np.searchsorted(ends, index, side="right"))
    start = int(ends[episode - 1]) if episode > 0 else 0
    return episode, index - start


def _check_finite(ds: Dataset, array: np.ndarray, name: str, *, per_obs: bool) -> None:
    finite = np.isfinite(array)
    if not np.all(finite):
        flat = finite.reshape(finite.shape[0], -1).all(axis=1)
        row = int(np.argmin(flat))
        episode, t = _locate_step(np.asarray(ds.episode_lengths), row, per_obs=per_obs)
        raise DatasetError(f"row {t} holds NaN or infinity", episode=episode, field=name)
