"""The FastAPI application factory."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

from service.deps import ModelCache
from service.jobs import JobExecutor, make_executor, recover_jobs
from service.openapi import install_openapi
from service.problems import BodyLimitMiddleware, install_problem_handlers
from service.routes import datasets, health, jobs, models, rollouts, simulators
from service.settings import Settings, load_settings
from service.storage import Storage

VERSION = "0.1.0"
TAGS = [{"name": n} for n in ("datasets", "jobs", "models", "simulators", "rollouts", "health")]


def create_app(settings: Settings | None = None, executor: JobExecutor | None = None) -> FastAPI:
    """Build the app; storage is opened, and interrupted jobs are recovered, when it starts."""
    settings = settings or load_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        import torch

        torch.set_num_threads(1)  # /predict runs small batches in the request threads
        storage = Storage.from_settings(settings)
        storage.init()
        app.state.storage = storage
        app.state.models = ModelCache(storage, settings.model_cache_size)
        app.state.executor = executor or make_executor(settings)
        recover_jobs(storage, app.state.executor)
        yield
        app.state.executor.shutdown()

    app = FastAPI(title="latchgraph", version=VERSION, lifespan=lifespan, openapi_tags=TAGS,
                  generate_unique_id_function=lambda route: route.name)
    app.state.settings = settings
    install_problem_handlers(app)
    install_openapi(app)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_upload_bytes)
    v1 = APIRouter(prefix="/v1")
    for module in (datasets, jobs, models, simulators, rollouts):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(health.router)
    return app
