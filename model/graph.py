"""The causal graph document shared by the CLI, the DBN and the HTTP API.

JSON layout::

    {
      "version": 1,
      "variables": [{"id": "brush", "kind": "attribute", "dim": 3, "parents": ["brush", "action"]},
                    {"id": "action", "kind": "action", "parents": []},
                    {"id": "reward", "kind": "reward", "parents": ["brush", "action", "M0"]},
                    {"id": "M0", "kind": "memory", "parents": ["M0", "brush"]}],
      "memory_units": [{"id": "M0", "attribute": "brush", "center": [...], "radius": 0.3,
                        "target": "reward", "information_gain": 0.004}],
      "conditional_entropy": {"reward": {"markov": 0.0061, "final": 0.0}, ...},
      "config": {...}, "seed": 0, "dataset_sha256": "..."
    }

Parents of an attribute or the reward are read at time ``t`` and explain the
variable at ``t + 1`` (attributes) or ``t`` (reward, received for ``a_t`` at ``o_t``).
A memory unit's parents are itself and the attribute it watches (the latch).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from model.errors import GraphError
from model.memory import MemoryUnit

GRAPH_VERSION = 1
VariableKind = Literal["attribute", "action", "reward", "memory"]


@dataclass(frozen=True)
class Variable:
    id: str
    kind: VariableKind
    parents: tuple[str, ...]
    dim: int | None = None
    """Attributes only: floats per observation."""

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"id": self.id, "kind": self.kind, "parents": list(self.parents)}
        if self.dim is not None:
            doc["dim"] = self.dim
        return doc


@dataclass
class CausalGraph:
    variables: list[Variable]
    memory_units: list[MemoryUnit]
    conditional_entropy: dict[str, dict[str, float]]
    config: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    dataset_sha256: str = ""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """What the search tried (candidates per round, held-out gains); informative only."""

    def variable(self, variable_id: str) -> Variable:
        for var in self.variables:
            if var.id == variable_id:
                return var
        raise GraphError(f"no variable {variable_id!r} in the graph")

    @property
    def attributes(self) -> list[Variable]:
        return [v for v in self.variables if v.kind == "attribute"]

    def parents(self, variable_id: str) -> tuple[str, ...]:
        return self.variable(variable_id).parents

    def to_json(self) -> dict[str, Any]:
        return {
            "version": GRAPH_VERSION,
            "variables": [v.to_json() for v in self.variables],
            "memory_units": [u.to_json() for u in self.memory_units],
            "conditional_entropy": self.conditional_entropy,
            "config": self.config,
            "seed": self.seed,
            "dataset_sha256": self.dataset_sha256,
            "diagnostics": self.diagnostics,
        }

    @classmethod
    def from_json(cls, doc: Any) -> CausalGraph:
        if not isinstance(doc, dict):
            raise GraphError("a causal graph must be a JSON object")
        try:
            version = int(doc.get("version", GRAPH_VERSION))
            if version > GRAPH_VERSION:
                raise GraphError(f"graph version {version} is newer than this latchgraph ({GRAPH_VERSION})")
            variables = [
                Variable(id=str(v["id"]), kind=v["kind"], parents=tuple(str(p) for p in v["parents"]),
                         dim=int(v["dim"]) if v.get("dim") is not None else None)
                for v in doc["variables"]
            ]
            units = [MemoryUnit.from_json(u) for u in doc.get("memory_units", [])]
            entropy = {str(k): {str(a): float(b) for a, b in v.items()} for k, v in
                       doc.get("conditional_entropy", {}).items()}
        except GraphError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise GraphError(f"malformed causal graph ({exc!r})") from None
        ids = {v.id for v in variables}
        for var in variables:
            if var.kind not in ("attribute", "action", "reward", "memory"):
                raise GraphError(f"variable {var.id!r} has unknown kind {var.kind!r}")
            for parent in var.parents:
                if parent not in ids:
                    raise GraphError(f"variable {var.id!r} names unknown parent {parent!r}")
        for unit in units:
            if unit.id not in ids or unit.attribute not in ids or unit.target not in ids:
                raise GraphError(f"memory unit {unit.id!r} refers to unknown variables")
        return cls(variables, units, entropy, dict(doc.get("config", {})), int(doc.get("seed", 0)),
                   str(doc.get("dataset_sha256", "")), dict(doc.get("diagnostics", {})))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> CausalGraph:
        try:
            return cls.from_json(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise GraphError(f"cannot read graph {path}: {exc}") from None

    def to_dot(self) -> str:
        """Graphviz DOT: observed variables as boxes, memory units as ellipses with their ball."""
        lines = ["digraph latchgraph {", "  rankdir=LR;", '  node [fontname="Helvetica"];']
        units = {u.id: u for u in self.memory_units}
        for var in self.variables:
            if var.kind == "memory":
                u = units[var.id]
                center = ", ".join(f"{x:.3g}" for x in u.center)
                label = f"{u.id}\\n{u.attribute} in Ball([{center}], {u.radius:.3g})\\nIG {u.information_gain:.3g} nats"
                lines.append(f'  "{var.id}" [shape=ellipse, style=filled, fillcolor="#fde68a", label="{label}"];')
            else:
                shape = {"attribute": "box", "action": "diamond", "reward": "doubleoctagon"}[var.kind]
                entropy = self.conditional_entropy.get(var.id)
                extra = f"\\nH {entropy['markov']:.3g} -> {entropy['final']:.3g}" if entropy else ""
                lines.append(f'  "{var.id}" [shape={shape}, label="{var.id}{extra}"];')
        for var in self.variables:
            for parent in var.parents:
                if parent == var.id:
                    style = ' [style=dashed, label="t-1"]'
                elif parent in units:
                    style = ' [color="#b45309", penwidth=2]'
                else:
                    style = ""
                lines.append(f'  "{parent}" -> "{var.id}"{style};')
        lines.append("}")
        return "\n".join(lines) + "\n"
