"""Job options as API schemas, generated from the model's config dataclasses.

The dataclasses (``model.discovery.DiscoveryConfig``, ``model.dbn.FitConfig``) own every
default and every field docstring; this module mirrors them into pydantic models so the
OpenAPI document shows the same fields, defaults and descriptions without restating them.
Range checks stay in the dataclasses (``__post_init__`` raises ``ConfigError``).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
from types import UnionType
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt, StrictStr, create_model

from model.discovery import DiscoveryConfig

try:  # fitting lands separately; without it a discover job has no fit options
    from model.dbn import FitConfig
except ImportError:  # pragma: no cover - only while model.dbn is being written
    FitConfig = None  # type: ignore[assignment,misc]

SHARED = ("seed",)
"""Fields set once for the whole job (``config.seed``), not per stage."""


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings (a string literal right after ``name: type = default``) of a dataclass."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


_STRICT: dict[Any, Any] = {int: StrictInt, float: StrictFloat, bool: StrictBool, str: StrictStr}


def strict(annotation: Any) -> Any:
    """``annotation`` with its scalars strict, so ``true`` is no integer and ``"1"`` no number (JSON Schema's view)."""
    if annotation in _STRICT:
        return _STRICT[annotation]
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is None or origin is Literal or not args:
        return annotation
    new_args = tuple(strict(a) for a in args)
    if origin in (UnionType, Union):
        return Union[new_args]  # noqa: UP007
    return origin[new_args]


def options_model(cls: type | None, name: str) -> type[BaseModel]:
    """A pydantic model with the dataclass's fields (less :data:`SHARED`), defaults and docs; extra keys refused."""
    fields: dict[str, Any] = {}
    if cls is not None:
        hints = get_type_hints(cls)
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            if f.name in SHARED:
                continue
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
            fields[f.name] = (strict(hints[f.name]), Field(default=default, description=docs.get(f.name)))
    doc = f"Options of ``{cls.__module__}.{cls.__qualname__}``." if cls is not None else "No options."
    model = create_model(name, __config__=ConfigDict(extra="forbid"), __doc__=doc, **fields)
    return model


DiscoveryOptions = options_model(DiscoveryConfig, "DiscoveryOptions")
FitOptions = options_model(FitConfig, "FitOptions")


def build_configs(config: dict[str, Any]) -> tuple[DiscoveryConfig, Any]:
    """``{"seed", "discovery", "fit"}`` (as validated by the API) -> the two dataclasses.

    Raises ``model.errors.ConfigError`` for a value outside its range.
    """
    seed = int(config.get("seed", 0))
    discovery = DiscoveryConfig.from_json({**config.get("discovery", {}), "seed": seed})
    fit = None
    if FitConfig is not None:
        fit_doc = dict(config.get("fit", {}))
        if "seed" in {f.name for f in dataclasses.fields(FitConfig)}:
            fit_doc["seed"] = seed
        fit = FitConfig.from_json(fit_doc) if hasattr(FitConfig, "from_json") else FitConfig(**fit_doc)
    return discovery, fit
