"""/v1/simulators: the MuJoCo tasks, and simulate jobs that collect random-exploration datasets."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Response

from service.deps import ExecutorDep, OwnerDep, StorageDep, require_json
from service.errors import NotFound
from service.problems import problems
from service.routes.jobs import LOCATION, IdempotencyKey, submit
from service.schemas import (
    ActionSpacePublic,
    AttributePublic,
    JobPublic,
    LayoutPublic,
    SimulateRequest,
    SimulatorList,
    SimulatorPublic,
)

router = APIRouter(prefix="/simulators", tags=["simulators"], responses=problems(401, 500))


def _tasks() -> dict[str, Any]:
    from simulator.tasks import TASKS

    return TASKS


def _public(info: Any) -> SimulatorPublic:
    return SimulatorPublic(
        name=info.name, env_id=info.env_id, summary=info.summary,
        attributes=[AttributePublic(name=info.attribute, dim=info.dim)],
        action_space=ActionSpacePublic(kind="discrete", n=info.n_actions), actions=list(info.actions),
        max_episode_steps=info.max_episode_steps,
        layouts=[LayoutPublic(**layout.to_json()) for layout in info.layouts])


def check_task(task: str, layout: int) -> Any:
    """The task's info; 404 for an unknown task, 422 (ConfigError) for a layout it does not have."""
    tasks = _tasks()
    if task not in tasks:
        raise NotFound(f"no simulator {task!r} (known: {', '.join(sorted(tasks))})")
    info = tasks[task]
    info.check_layout(layout)
    return info


@router.get("", response_model=SimulatorList)
def list_simulators(owner: OwnerDep) -> SimulatorList:
    """Every task with its observed attributes, action space and layouts."""
    return SimulatorList(items=[_public(info) for info in _tasks().values()])


@router.post("/{task}/datasets", status_code=202, response_model=JobPublic, dependencies=[Depends(require_json)],
             responses={202: {"headers": LOCATION}, **problems(400, 404, 409, 413, 415, 422)})
def simulate(task: str, body: SimulateRequest, response: Response, storage: StorageDep, executor: ExecutorDep,
             owner: OwnerDep, idempotency_key: IdempotencyKey = None) -> JobPublic:
    """Collect a dataset of random exploration in the simulator: a job of kind ``simulate``;
    its result is ``{dataset_id}``."""
    check_task(task, body.layout)
    params = {"task": task, **body.model_dump(mode="json")}
    return submit(storage, executor, owner, "simulate", params, response=response, idempotency_key=idempotency_key)
