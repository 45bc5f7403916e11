"""Service settings: one pydantic-settings class, read from ``LATCHGRAPH_*`` variables and a config file.

Sources, strongest first: values passed to ``Settings(...)``, environment variables
(``LATCHGRAPH_DATA_DIR``, ``LATCHGRAPH_API_KEYS`` as a comma-separated list or JSON
array, ...), the TOML or JSON file named by ``LATCHGRAPH_CONFIG`` (keys are the field
names below), then the defaults written here.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import BaseSettings, NoDecode, PydanticBaseSettingsSource, SettingsConfigDict

from service.errors import SettingsError

CONFIG_ENV = "LATCHGRAPH_CONFIG"


def _default_data_dir() -> Path:
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "latchgraph"


class _ConfigFileSource(PydanticBaseSettingsSource):
    """Values from the file named by ``LATCHGRAPH_CONFIG`` (``.toml`` or ``.json``)."""

    def __init__(self, settings_cls: type[BaseSettings]) -> None:
        super().__init__(settings_cls)
        self._values: dict[str, Any] = {}
        path = os.environ.get(CONFIG_ENV)
        if not path:
            return
        file = Path(path)
        try:
            text = file.read_text()
        except OSError as exc:
            raise SettingsError(f"{CONFIG_ENV}={path}: cannot read the config file ({exc.strerror})") from None
        try:
            self._values = json.loads(text) if file.suffix.lower() == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise SettingsError(f"{CONFIG_ENV}={path}: not valid {file.suffix or 'TOML'} ({exc})") from None
        if not isinstance(self._values, dict):
            raise SettingsError(f"{CONFIG_ENV}={path}: the file must hold a table of settings")

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return self._values.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return {k: v for k, v in self._values.items() if k in self.settings_cls.model_fields}


class Settings(BaseSettings):
    """Everything the service needs; nothing else has to be set up."""

    model_config = SettingsConfigDict(env_prefix="LATCHGRAPH_", extra="ignore", frozen=True)

    data_dir: Path = Field(default_factory=_default_data_dir)
    """Directory for the SQLite database and every stored file (datasets, models, videos)."""
    database_url: str | None = None
    """``sqlite:///PATH``; defaults to ``sqlite:///<data_dir>/latchgraph.db``."""
    workers: int = Field(default=1, ge=1, le=64)
    """Job worker processes (discovery, fitting, simulation, rollouts run there, not in the web process)."""
    executor: Literal["process", "thread", "ray"] = "process"
    """``process``: a spawn-based process pool; ``thread``: threads of the web process (tests, debugging);
    ``ray``: one Ray task per job (``pip install 'latchgraph[ray]'``, docs/RAY.md)."""
    ray_address: str | None = None
    """Ray cluster for ``executor=ray``: ``auto``, ``host:port`` or ``ray://host:10001``; unset starts a local Ray."""
    ray_num_cpus: float = Field(default=1.0, gt=0)
    """CPUs each job's Ray task requests (discovery's search tasks request one each)."""
    ray_max_retries: int = Field(default=1, ge=0)
    """Times Ray runs a job again when its worker process dies (then the job fails with ``worker-crashed``)."""
    max_upload_bytes: int = Field(default=512 * 1024 * 1024, ge=1024)
    """Largest accepted request body, counted while it streams in (413 beyond it)."""
    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)
    """Bearer keys; empty means no auth, and then the server binds to loopback addresses only."""
    busy_timeout_s: float = Field(default=30.0, gt=0)
    """How long a SQLite statement waits for a lock held by another process."""
    stream_min_steps: int = Field(default=2_000_000, ge=1)
    """Discover jobs on datasets of at least this many steps read the stored file in chunks
    (``model.streaming.discover_npz``: search and DBN fit on a sample, checks and entropies on every step)."""
    model_cache_size: int = Field(default=4, ge=1)
    """Fitted models kept loaded in the web process for /predict."""

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: Any) -> Any:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                return json.loads(text)
            return [k.strip() for k in text.split(",") if k.strip()]
        return value

    @field_validator("api_keys")
    @classmethod
    def _check_keys(cls, keys: list[str]) -> list[str]:
        for key in keys:
            if len(key) < 8 or any(c.isspace() for c in key):
                raise ValueError("each API key needs at least 8 characters and no spaces")
        return keys

    @field_validator("database_url")
    @classmethod
    def _check_url(cls, url: str | None) -> str | None:
        if url is not None and not url.startswith("sqlite:///"):
            raise ValueError("only sqlite:///PATH is supported")
        return url

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _ConfigFileSource(settings_cls)

    @property
    def database_path(self) -> Path:
        if self.database_url is None:
            return self.data_dir / "latchgraph.db"
        return Path(self.database_url.removeprefix("sqlite:///"))

    @property
    def auth_enabled(self) -> bool:
        return bool(self.api_keys)


def load_settings(**overrides: Any) -> Settings:
    """Build :class:`Settings`, turning validation failures into one readable :class:`SettingsError`."""
    from pydantic import ValidationError

    try:
        return Settings(**overrides)
    except ValidationError as exc:
        lines = [f"  {'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors()]
        raise SettingsError("invalid latchgraph settings:\n" + "\n".join(lines)) from None
