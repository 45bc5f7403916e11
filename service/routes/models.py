"""/v1/models: fitted models (graph + DBN), their graph as JSON and SVG, one-step predictions, rollouts."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Depends, Query, Response

from model.graph import CausalGraph
from service.deps import ExecutorDep, ModelCacheDep, OwnerDep, StorageDep, found, require_json
from service.errors import Conflict, InvalidContent
from service.graph_svg import render_svg
from service.problems import problems
from service.routes.jobs import LOCATION, IdempotencyKey, submit
from service.routes.simulators import check_task
from service.schemas import (
    GaussianPrediction,
    GraphDocument,
    JobPublic,
    ModelList,
    ModelPublic,
    PredictRequest,
    PredictResponse,
    RewardPrediction,
    RolloutRequest,
    TrajectoryPrediction,
)
from service.storage import ModelRecord, Storage

router = APIRouter(prefix="/models", tags=["models"], responses=problems(401, 500))


def _model(storage: Storage, owner: str, model_id: str) -> ModelRecord:
    return found(storage.get_model(owner, model_id), "model", model_id)


def _graph(storage: Storage, record: ModelRecord) -> CausalGraph:
    return CausalGraph.load(storage.verified_model_dir(record) / "graph.json")


@router.get("", response_model=ModelList, responses=problems(422))
def list_models(storage: StorageDep, owner: OwnerDep, limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                offset: Annotated[int, Query(ge=0, le=2**53)] = 0) -> ModelList:
    records, total = storage.list_models(owner, limit, offset)
    return ModelList(items=[ModelPublic.of(m) for m in records], total=total, limit=limit, offset=offset)


@router.get("/{model_id}", response_model=ModelPublic, responses=problems(404))
def get_model(model_id: str, storage: StorageDep, owner: OwnerDep) -> ModelPublic:
    """Summary (memory units, parents), metrics on held-out episodes, source dataset and config."""
    return ModelPublic.of(_model(storage, owner, model_id))


@router.get("/{model_id}/graph", response_model=GraphDocument, responses=problems(404))
def get_graph(model_id: str, storage: StorageDep, owner: OwnerDep) -> GraphDocument:
    """The causal graph document (``model.graph`` JSON layout)."""
    record = _model(storage, owner, model_id)
    doc = json.loads((storage.verified_model_dir(record) / "graph.json").read_text())
    return GraphDocument.model_validate(doc)


class SVGResponse(Response):
    media_type = "image/svg+xml"


@router.get("/{model_id}/graph.svg", response_class=SVGResponse, responses={
    200: {"description": "The graph as a picture", "content": {"image/svg+xml": {"schema": {"type": "string"}}}},
    **problems(404)})
def get_graph_svg(model_id: str, storage: StorageDep, owner: OwnerDep) -> SVGResponse:
    """Two time slices: variables at t on the left, what they explain on the right; memory units in amber."""
    record = _model(storage, owner, model_id)
    return SVGResponse(render_svg(_graph(storage, record), title=f"Causal graph of {record.id}"))


@router.delete("/{model_id}", status_code=204, response_class=Response, responses=problems(404, 409))
def delete_model(model_id: str, storage: StorageDep, models: ModelCacheDep, owner: OwnerDep) -> Response:
    """Delete a model and its files; 409 while a rollout of it is queued or running."""
    outcome = found(storage.delete_model(owner, model_id), "model", model_id)
    if outcome == "in_use":
        raise Conflict(f"model {model_id!r} is used by a queued or running rollout; cancel it first")
    models.drop(model_id)
    return Response(status_code=204)


@router.post("/{model_id}/predict", response_model=PredictResponse, dependencies=[Depends(require_json)],
             responses=problems(400, 404, 413, 415, 422))
def predict(model_id: str, body: PredictRequest, storage: StorageDep, models: ModelCacheDep,
            owner: OwnerDep) -> PredictResponse:
    """One-step predictions along each trajectory: step t predicts r_t and o_{t+1} from the history up to o_t
    (memory units track it) and a_t."""
    model = models.get(_model(storage, owner, model_id))
    episodes = [t.model_dump() for t in body.trajectories]
    try:
        results = model.predict(episodes)
    except ValueError as exc:  # DatasetError (field/episode) is handled by its own problem handler
        if type(exc).__name__ == "DatasetError":
            raise
        raise InvalidContent(str(exc)) from None
    support = model.reward_support
    out = []
    for r in results:
        reward = RewardPrediction(
            support=list(r.reward_support) if support is not None else [],
            probabilities=r.reward_probs.tolist(), mean=r.reward_mean.tolist(),
            scale=None if r.reward_scale is None else r.reward_scale.tolist())
        out.append(TrajectoryPrediction(
            reward=reward, memory=r.memory,
            observations={k: GaussianPrediction(mean=v.tolist(), scale=r.next_scale[k].tolist())
                          for k, v in r.next_mean.items()}))
    return PredictResponse(predictions=out)


@router.post("/{model_id}/rollouts", status_code=202, response_model=JobPublic,
             dependencies=[Depends(require_json)],
             responses={202: {"headers": LOCATION}, **problems(400, 404, 409, 413, 415, 422)})
def create_rollout(model_id: str, body: RolloutRequest, response: Response, storage: StorageDep,
                   executor: ExecutorDep, owner: OwnerDep, idempotency_key: IdempotencyKey = None) -> JobPublic:
    """Plan with the model (value iteration) and run the policy in the simulator: a job of kind ``rollout``.

    Its result holds per-episode return, success, length and hidden-state trace, and the success rate;
    with ``render`` the first episode's GIF is at /v1/rollouts/{job id}/video.
    """
    record = _model(storage, owner, model_id)
    task = check_task(body.task, body.layout)
    wanted = {"attributes": [{"name": task.attribute, "dim": task.dim}],
              "action_space": {"kind": "discrete", "n": task.n_actions}}
    have = {"attributes": record.summary.get("attributes"), "action_space": record.summary.get("action_space")}
    if have != wanted:
        raise InvalidContent(
            f"model {record.id} was fitted on {have['attributes']} with actions {have['action_space']}; "
            f"task {task.name!r} observes {wanted['attributes']} with actions {wanted['action_space']}",
            errors=[{"field": "task", "episode": None, "reason": "the model's attributes or actions differ"}])
    params = {"model_id": record.id, **body.model_dump(mode="json")}
    return submit(storage, executor, owner, "rollout", params, response=response, model_id=record.id,
                  idempotency_key=idempotency_key)

