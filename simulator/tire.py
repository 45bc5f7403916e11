"""Tire removal (``latchgraph/Tire-v0``): loosen the four lug nuts, then take the wheel off at the hub.

The gantry (:mod:`simulator.base`) carries a drill, pointing ``-x``, on a 2 x 5 x 5 grid
in front of a car wheel standing in the y-z plane. Layer ``x = 0`` lies against the
wheel face; the hub and the four nuts are cells of that layer.

* Placing the drill on a nut (the tip settles inside site ``nut<i>``) loosens that nut,
  for the rest of the episode. Which nuts are loose is hidden from the observation.
* Arriving at the hub (site ``hub``) with all four nuts loose removes the wheel:
  ``+1`` and the episode ends. Everything else pays 0.

No nut cell is 6-adjacent to the hub cell (they are diagonal in the wheel plane), so
the hub cannot be reached straight from a nut. Nuts turn green when loose and the
hub cap gold on success -- in rendered frames only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from simulator.base import MOVES, Cell, GantryConfig, GantryEnv, MoveResult

N_NUTS = 4
_NUTS = tuple(f"nut{i}" for i in range(N_NUTS))
_LOOSE_RGBA = np.array([0.2, 0.85, 0.3, 1.0])
_REMOVED_RGBA = np.array([1.0, 0.8, 0.1, 1.0])


@dataclass(frozen=True)
class TireLayout:
    """Where the hub and the nuts are (cells of the layer against the wheel, ``x = 0``)."""

    hub: Cell
    """Cell of the wheel centre."""
    nuts: tuple[Cell, Cell, Cell, Cell]
    """Cells of the four lug nuts (none 6-adjacent to the hub)."""

    def transition(self, cell: Cell, action: int, shape: Cell) -> tuple[Cell, str | None]:
        """The cell-level abstraction of the geometry: next cell and what blocked the move.

        The only blocker is ``"boundary"`` (a push ``-x`` from the wheel layer is stopped by the wheel
        itself or by the joint limit); ``None`` when the move succeeds. Used by scripted policies and tests.
        """
        target = np.array(cell) + MOVES[action]
        if not all(0 <= t < s for t, s in zip(target, shape, strict=True)):
            return cell, "boundary"
        return (int(target[0]), int(target[1]), int(target[2])), None

    def describe(self) -> str:
        return f"hub in cell {self.hub}, nuts in cells {', '.join(str(n) for n in self.nuts)}"


def _diagonal(hub: Cell) -> TireLayout:
    x, y, z = hub
    return TireLayout(hub, ((x, y - 1, z - 1), (x, y + 1, z - 1), (x, y - 1, z + 1), (x, y + 1, z + 1)))


LAYOUTS: tuple[TireLayout, ...] = (
    _diagonal((0, 2, 2)),
    _diagonal((0, 1, 1)),
    _diagonal((0, 3, 1)),
    _diagonal((0, 1, 3)),
    _diagonal((0, 3, 3)),
)
"""The five layouts (index = ``layout``): the wheel moves, its nuts sit at the hub's four diagonals."""


class TireEnv(GantryEnv):
    """Drill on a gantry, a wheel with four lug nuts; which nuts are loose is hidden."""

    xml_file: ClassVar[str] = "tire.xml"
    n_layouts: ClassVar[int] = len(LAYOUTS)

    def __init__(self, layout: int = 0, render_mode: str | None = None, config: GantryConfig | None = None) -> None:
        self.loose = [False] * N_NUTS
        self.removed = False
        super().__init__(layout=layout, render_mode=render_mode, config=config)
        self._rgba = {name: self.model.geom(name).rgba.copy() for name in (*_NUTS, "hub_cap")}

    @property
    def spec_layout(self) -> TireLayout:
        return LAYOUTS[self.layout]

    def start_cells(self) -> list[Cell]:
        spec = self.spec_layout
        return [c for c in self.all_cells() if c != spec.hub and c not in spec.nuts]

    def _apply_layout(self, layout: int) -> None:
        spec = LAYOUTS[layout]
        for nut in spec.nuts:
            if not self.in_grid(nut) or int(np.abs(np.subtract(nut, spec.hub)).sum()) <= 1:
                raise ValueError(f"layout {layout}: nut {nut} is outside the grid or next to the hub")
        self.model.body("wheel").pos = self.cell_center(spec.hub)
        for name, nut in zip(_NUTS, spec.nuts, strict=True):
            self.model.body(name).pos = self.pitch * np.subtract(nut, spec.hub).astype(np.float64)

    def _task_reset(self) -> None:
        self.loose = [False] * N_NUTS
        self.removed = False
        for name, rgba in getattr(self, "_rgba", {}).items():
            self.model.geom(name).rgba = rgba

    def _task_step(self, result: MoveResult) -> tuple[float, bool, dict[str, float]]:
        tip = self.data.site_xpos[self._tip_site]
        for i, name in enumerate(_NUTS):
            if not self.loose[i] and self.site_contains(name, tip):
                self.loose[i] = True
                self.model.geom(name).rgba = _LOOSE_RGBA
        reward = 0.0
        if all(self.loose) and self.site_contains("hub", tip):
            reward = 1.0
            self.removed = True
            self.model.geom("hub_cap").rgba = _REMOVED_RGBA
        return reward, self.removed, {"wheel_off": reward}

    def hidden_state(self) -> dict[str, Any]:
        return {"nuts_loose": [bool(v) for v in self.loose]}

    def _task_success(self) -> bool:
        return self.removed
