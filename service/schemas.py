"""API schemas: what goes over the wire, kept apart from storage records and model objects.

``*Public`` are responses, ``*Create``/``*Request`` are request bodies, ``*List`` are pages.
Converters from storage records live here too so every route answers the same shape.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, StrictStr

from service.configs import DiscoveryOptions, FitOptions
from service.storage import DatasetRecord, JobRecord, ModelRecord

ID_PATTERN = r"^[a-z]+_[0-9a-f]{16}$"


class _Schema(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- problems ----------------------------------------------------------------------------------
class FieldError(_Schema):
    field: str | None = Field(description="JSON path of the offending field, e.g. trajectories[3].actions")
    episode: int | None = Field(default=None, description="0-based index of the offending episode")
    reason: str


class Problem(_Schema):
    """RFC 9457 problem details."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "type": "urn:latchgraph:problem:validation", "title": "Invalid content", "status": 422,
        "detail": "episode 3, field 'trajectories[3].actions': 12 actions for 11 rewards",
        "errors": [{"field": "trajectories[3].actions", "episode": 3, "reason": "12 actions for 11 rewards"}]}]})

    type: str = Field(description="A URN naming the kind of problem")
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[FieldError] | None = None


# -- datasets ----------------------------------------------------------------------------------
class AttributePublic(_Schema):
    name: str
    dim: int = Field(ge=1)


class ActionSpacePublic(_Schema):
    kind: Literal["discrete", "continuous"]
    n: int | None = Field(default=None, ge=1)
    dim: int | None = Field(default=None, ge=1)


class TrajectoryIn(_Schema):
    observations: dict[str, list[list[StrictFloat]]] = Field(
        description="Per attribute, T+1 rows of `dim` numbers", examples=[{"brush": [[0, 0, 0], [0.1, 0, 0]]}])
    actions: list[StrictInt] | list[list[StrictFloat]] = Field(description="T actions (integers for a discrete space)")
    rewards: list[StrictFloat] = Field(description="T rewards; r_t is received for a_t at o_t")


class DatasetUpload(_Schema):
    """The JSON interchange format (``model.data.Dataset.from_json``)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "name": "tiny", "attributes": [{"name": "brush", "dim": 1}], "action_space": {"kind": "discrete", "n": 2},
        "trajectories": [{"observations": {"brush": [[0.0], [1.0], [0.0]]}, "actions": [1, 0],
                          "rewards": [0.0, 1.0]}]}]})

    name: str = "dataset"
    attributes: list[AttributePublic] = Field(min_length=1)
    action_space: ActionSpacePublic
    trajectories: list[TrajectoryIn] = Field(min_length=1)


class DatasetPublic(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "id": "ds_0123456789abcdef", "name": "painting-default", "n_episodes": 200, "n_steps": 14000,
        "attributes": [{"name": "brush", "dim": 3}], "action_space": {"kind": "discrete", "n": 6},
        "sha256": "9f" * 32, "created_at": "2025-01-01T00:00:00Z", "source": "simulator"}]})

    id: str
    name: str
    n_episodes: int
    n_steps: int
    attributes: list[AttributePublic]
    action_space: ActionSpacePublic
    sha256: str = Field(description="Content hash of the dataset (Dataset.sha256); the name is not hashed")
    created_at: datetime
    source: Literal["upload", "simulator"]

    @classmethod
    def of(cls, r: DatasetRecord) -> DatasetPublic:
        return cls(id=r.id, name=r.name, n_episodes=r.n_episodes, n_steps=r.n_steps,
                   attributes=[AttributePublic(**a) for a in r.attributes],
                   action_space=ActionSpacePublic(**r.action_space), sha256=r.sha256,
                   created_at=datetime.fromisoformat(r.created_at), source=r.source)  # type: ignore[arg-type]


class DatasetList(_Schema):
    items: list[DatasetPublic]
    total: int
    limit: int
    offset: int


# -- jobs --------------------------------------------------------------------------------------
JobKind = Literal["discover", "simulate", "rollout"]
JobStateName = Literal["queued", "running", "cancelling", "succeeded", "failed", "cancelled"]


class DiscoverJobConfig(_Schema):
    """Options of a discover job: discovery (``model.discovery.DiscoveryConfig``), then fitting
    (``model.dbn.FitConfig``). ``seed`` seeds both; every default lives in those dataclasses."""

    seed: StrictInt = Field(default=0, ge=0, le=2**32 - 1)
    discovery: DiscoveryOptions = Field(default_factory=DiscoveryOptions)  # type: ignore[arg-type]
    fit: FitOptions = Field(default_factory=FitOptions)  # type: ignore[arg-type]


class JobCreate(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "kind": "discover", "dataset_id": "ds_0123456789abcdef", "config": {"seed": 0, "discovery": {}, "fit": {}}}]})

    kind: Literal["discover"]
    dataset_id: str = Field(pattern=ID_PATTERN)
    config: DiscoverJobConfig = Field(default_factory=DiscoverJobConfig)


class JobProgressPublic(_Schema):
    fraction: float = Field(ge=0, le=1)
    stage: str
    message: str


class RolloutEpisode(_Schema):
    """One episode of a rollout (``simulator.rollout.EpisodeSummary``)."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)
    return_: float = Field(alias="return", description="Sum of rewards")
    success: bool
    length: int = Field(description="Steps taken")
    hidden: list[dict[str, Any]] = Field(description="The task's hidden state at each of the length + 1 observations")


class RolloutResult(_Schema):
    """``simulator.rollout.RolloutSummary`` (the video, if any, at /v1/rollouts/{job id}/video)."""

    model_config = ConfigDict(extra="allow")
    task: str
    layout: int
    seed: int
    n_episodes: int
    success_rate: float = Field(ge=0, le=1)
    mean_return: float
    episodes: list[RolloutEpisode]
    rendered_episode: int | None = Field(default=None, description="Index of the episode in the video")


class JobResult(_Schema):
    model_id: str | None = Field(default=None, description="discover: the stored model")
    dataset_id: str | None = Field(default=None, description="simulate: the new dataset")
    rollout: RolloutResult | None = Field(default=None, description="rollout: per-episode outcome")
    video: bool | None = Field(default=None, description="rollout: whether GET /v1/rollouts/{id}/video has a GIF")


class JobPublic(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "id": "job_0123456789abcdef", "kind": "discover", "state": "running", "dataset_id": "ds_0123456789abcdef",
        "model_id": None, "progress": {"fraction": 0.4, "stage": "search", "message": "reward: attribute brush"},
        "error": None, "result": None, "created_at": "2025-01-01T00:00:00Z",
        "started_at": "2025-01-01T00:00:01Z", "finished_at": None}]})

    id: str
    kind: JobKind
    state: JobStateName
    dataset_id: str | None
    model_id: str | None
    progress: JobProgressPublic
    error: Problem | None
    result: JobResult | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def of(cls, j: JobRecord) -> JobPublic:
        def ts(value: str | None) -> datetime | None:
            return datetime.fromisoformat(value) if value else None

        return cls(
            id=j.id, kind=j.kind, state=j.state, dataset_id=j.dataset_id, model_id=j.model_id,  # type: ignore[arg-type]
            progress=JobProgressPublic(fraction=j.progress_fraction, stage=j.progress_stage,
                                       message=j.progress_message),
            error=Problem(**j.error) if j.error else None,
            result=JobResult(**j.result) if j.result else None,
            created_at=datetime.fromisoformat(j.created_at), started_at=ts(j.started_at),
            finished_at=ts(j.finished_at))


class JobList(_Schema):
    items: list[JobPublic]
    total: int
    limit: int
    offset: int


class JobEvent(_Schema):
    """The ``data`` of each Server-Sent Event of /v1/jobs/{id}/events (event name: ``state`` or ``progress``)."""

    id: str
    state: JobStateName
    progress: JobProgressPublic
    error: Problem | None
    result: JobResult | None


# -- models ------------------------------------------------------------------------------------
class MemoryUnitPublic(_Schema):
    id: str
    attribute: str
    center: list[float]
    radius: float
    target: str
    information_gain: float


class VariablePublic(_Schema):
    id: str
    kind: Literal["attribute", "action", "reward", "memory"]
    parents: list[str]
    dim: int | None = None


class ModelSummary(_Schema):
    n_memory_units: int
    memory_units: list[MemoryUnitPublic]
    variables: list[VariablePublic]
    conditional_entropy: dict[str, dict[str, float]]
    dataset_sha256: str
    attributes: list[AttributePublic]
    action_space: ActionSpacePublic


class ModelPublic(_Schema):
    id: str
    dataset_id: str
    job_id: str
    created_at: datetime
    config: dict[str, Any] = Field(description="The discover job's config as submitted")
    metrics: dict[str, Any] = Field(description="DBNModel.evaluate on the training dataset")
    summary: ModelSummary

    @classmethod
    def of(cls, m: ModelRecord) -> ModelPublic:
        return cls(id=m.id, dataset_id=m.dataset_id, job_id=m.job_id, created_at=datetime.fromisoformat(m.created_at),
                   config=m.config, metrics=m.metrics, summary=ModelSummary(**m.summary))


class ModelList(_Schema):
    items: list[ModelPublic]
    total: int
    limit: int
    offset: int


class GraphDocument(BaseModel):
    """The causal graph JSON (``model.graph.CausalGraph.to_json``)."""

    model_config = ConfigDict(extra="allow")
    version: int
    variables: list[VariablePublic]
    memory_units: list[MemoryUnitPublic]
    conditional_entropy: dict[str, dict[str, float]]
    config: dict[str, Any]
    seed: int
    dataset_sha256: str


class PredictTrajectory(_Schema):
    observations: dict[str, list[list[StrictFloat]]] = Field(
        description="Per attribute, rows o_0..o_T (T or T+1 rows; row t is the observation before action t)")
    actions: list[StrictInt] | list[list[StrictFloat]] = Field(min_length=1, description="a_0..a_{T-1}")


class PredictRequest(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "trajectories": [{"observations": {"brush": [[0.0, 0.0, 0.0]]}, "actions": [0]}]}]})

    trajectories: list[PredictTrajectory] = Field(min_length=1, max_length=1024)


class RewardPrediction(_Schema):
    support: list[float] = Field(description="Reward values of a categorical reward (empty for a Normal reward)")
    probabilities: list[list[float]] = Field(description="Per step, a distribution over `support`")
    mean: list[float] = Field(description="Per step, the expected reward")
    scale: list[float] | None = Field(description="Per step, the standard deviation of a Normal reward, else null")


class GaussianPrediction(_Schema):
    mean: list[list[float]] = Field(description="Per step, the mean of o_{t+1}")
    scale: list[list[float]] = Field(description="Per step, the standard deviation of o_{t+1}")


class TrajectoryPrediction(_Schema):
    reward: RewardPrediction
    memory: dict[str, list[int]] = Field(description="Per memory unit, its value M_t (0/1) at each step")
    observations: dict[str, GaussianPrediction]


class PredictResponse(_Schema):
    predictions: list[TrajectoryPrediction]


# -- simulators and rollouts -------------------------------------------------------------------
class LayoutPublic(_Schema):
    index: int = Field(description="Value of the `layout` option")
    description: str


class SimulatorPublic(_Schema):
    name: str
    env_id: str = Field(description="Registered Gymnasium id")
    summary: str
    attributes: list[AttributePublic]
    action_space: ActionSpacePublic
    actions: list[str] = Field(description="Meaning of each action index")
    max_episode_steps: int
    layouts: list[LayoutPublic]


class SimulatorList(_Schema):
    items: list[SimulatorPublic]


class SimulateRequest(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"episodes": 200, "layout": 0, "seed": 0}]})

    episodes: StrictInt = Field(default=100, ge=1, le=100_000)
    layout: StrictInt = Field(default=0, ge=0, description="Index into the task's layouts")
    seed: StrictInt = Field(default=0, ge=0, le=2**32 - 1)


class RolloutRequest(_Schema):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"task": "painting", "layout": 0, "episodes": 20, "seed": 1, "render": True}]})

    task: StrictStr
    layout: StrictInt = Field(default=0, ge=0, description="Index into the task's layouts")
    episodes: StrictInt = Field(default=10, ge=1, le=10_000)
    seed: StrictInt = Field(default=0, ge=0, le=2**32 - 1)
    render: StrictBool = Field(default=False, description="Record the first episode as a GIF")


class Health(_Schema):
    status: Literal["ok"]


class Readiness(_Schema):
    status: Literal["ready", "not ready"]
    database: bool
    data_dir: bool
    executor: bool
