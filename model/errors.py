"""Exceptions raised by :mod:`model`.

Every error this package raises derives from one root, so callers can catch
the package as a whole::

    LatchgraphError
    ├── DatasetError        malformed or inconsistent trajectories (names episode and field)
    ├── ConfigError         an option outside its allowed range
    ├── GraphError          a causal-graph document that cannot be read or does not fit the data
    └── ModelError          a fitted model that cannot be saved, loaded or queried as asked

The HTTP layer maps these to problem details; the CLI prints ``str(error)``.
"""

from __future__ import annotations


class LatchgraphError(Exception):
    """Root of every error raised by latchgraph's model package."""


class DatasetError(LatchgraphError, ValueError):
    """A dataset failed validation.

    ``episode`` is the 0-based index of the offending episode (None when the
    problem is not tied to one), ``field`` the JSON path of the offending field.
    """

    def __init__(self, message: str, *, episode: int | None = None, field: str | None = None) -> None:
        where = []
        if episode is not None:
            where.append(f"episode {episode}")
        if field is not None:
            where.append(f"field {field!r}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)
        self.reason = message
        self.episode = episode
        self.field = field


class ConfigError(LatchgraphError, ValueError):
    """A configuration value is invalid."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.reason = message
        self.field = field


def check_options(config: object, checks: list[tuple[str, bool]] | list[tuple[str, bool, str]]) -> None:
    """Raise :class:`ConfigError` for the first ``(field, ok[, message])`` of ``checks`` that is not ok.

    The message defaults to the field's value ("invalid value 0"); the config dataclasses
    call this from ``__post_init__`` so a bad option fails where it is made.
    """
    for check in checks:
        name, ok = check[0], check[1]
        if not ok:
            message = check[2] if len(check) > 2 else f"invalid value {getattr(config, name)!r}"
            raise ConfigError(message, field=name)


class GraphError(LatchgraphError, ValueError):
    """A causal graph document is malformed or does not match a dataset."""


class ModelError(LatchgraphError):
    """A fitted model cannot be saved, loaded or queried as requested."""
