"""Painting (``latchgraph/Painting-v0``): dip the brush in the bucket, then press it on the canvas.

The gantry (:mod:`simulator.base`) carries a brush over a table on a 4 x 4 x 3 grid.
A paint bucket, open at the top, stands on the table in one cell of the bottom layer;
its walls and bottom are solid, so the tip can enter that cell only from above and
leave it only upwards. The canvas is an easel board along one side face of the grid.

* The brush is *loaded* once its tip has been inside the bucket (site ``bucket_interior``);
  it stays loaded for the episode. The observation (the tip position) does not show it.
* An action that pushes the tip into the canvas from the face layer is blocked by the
  board (a contact between the tip and body ``canvas``): that is a *press*. A press with
  a loaded brush pays ``+1`` and ends the episode; everything else pays 0.

The bucket walls turn green and the bristles blue once the brush is loaded, and a
paint mark appears on the canvas on success -- in rendered frames only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from simulator.base import MOVES, Cell, GantryConfig, GantryEnv, MoveResult

FACES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}
"""Canvas face -> (axis, sign of its outward normal)."""
_FACE_YAW = {"+x": 0.0, "+y": 90.0, "-x": 180.0, "-y": -90.0}

_WALLS = ("bucket_wall_px", "bucket_wall_nx", "bucket_wall_py", "bucket_wall_ny")
_BRUSH = ("bristles", "tip")
_LOADED_WALL_RGBA = np.array([0.2, 0.75, 0.3, 1.0])
_PAINT_RGBA = np.array([0.1, 0.3, 0.85, 1.0])


@dataclass(frozen=True)
class PaintingLayout:
    """Where the bucket and the canvas are."""

    bucket: Cell
    """Cell of the bucket interior (bottom layer, not in the canvas face layer)."""
    canvas: str
    """Grid face the canvas stands beside: ``+x``, ``-x``, ``+y`` or ``-y``."""

    @property
    def press_action(self) -> int:
        """The action that pushes the brush into the canvas."""
        axis, sign = FACES[self.canvas]
        return 2 * axis + (0 if sign > 0 else 1)

    def on_face(self, cell: Cell, shape: Cell) -> bool:
        """Whether ``cell`` lies in the layer next to the canvas."""
        axis, sign = FACES[self.canvas]
        return cell[axis] == (shape[axis] - 1 if sign > 0 else 0)

    def transition(self, cell: Cell, action: int, shape: Cell) -> tuple[Cell, str | None]:
        """The cell-level abstraction of the geometry: next cell and what blocked the move.

        Blockers: ``"canvas"`` (a press), ``"bucket"`` (a wall), ``"boundary"``; ``None`` when the move
        succeeds. The env does not use this (it simulates); scripted policies and tests do.
        """
        target: Cell = tuple(int(v) for v in np.array(cell) + MOVES[action])  # type: ignore[assignment]
        if action == self.press_action and self.on_face(cell, shape) and cell != self.bucket:
            return cell, "canvas"
        if cell == self.bucket and action < 4:  # sideways out of the bucket: a wall (-z: the joint limit)
            return cell, "bucket"
        if target == self.bucket and action != 5:
            return cell, "bucket"
        if not all(0 <= t < s for t, s in zip(target, shape, strict=True)):
            return cell, "boundary"
        return target, None

    def describe(self) -> str:
        return f"bucket in cell {self.bucket}, canvas on the {self.canvas} face"


LAYOUTS: tuple[PaintingLayout, ...] = (
    PaintingLayout(bucket=(1, 2, 0), canvas="+x"),
    PaintingLayout(bucket=(2, 1, 0), canvas="-x"),
    PaintingLayout(bucket=(1, 1, 0), canvas="+y"),
    PaintingLayout(bucket=(2, 2, 0), canvas="-y"),
    PaintingLayout(bucket=(0, 0, 0), canvas="+x"),
)
"""The five layouts (index = ``layout``)."""


class PaintingEnv(GantryEnv):
    """Brush on a gantry, a paint bucket and a canvas; the brush's load is hidden."""

    xml_file: ClassVar[str] = "painting.xml"
    n_layouts: ClassVar[int] = len(LAYOUTS)

    def __init__(self, layout: int = 0, render_mode: str | None = None, config: GantryConfig | None = None) -> None:
        self.loaded = False
        self.painted = False
        super().__init__(layout=layout, render_mode=render_mode, config=config)
        self._rgba = {name: self.model.geom(name).rgba.copy() for name in (*_WALLS, *_BRUSH, "paint_splat")}

    @property
    def spec_layout(self) -> PaintingLayout:
        return LAYOUTS[self.layout]

    def start_cells(self) -> list[Cell]:
        return [c for c in self.all_cells() if c != self.spec_layout.bucket]

    def _apply_layout(self, layout: int) -> None:
        spec = LAYOUTS[layout]
        axis, sign = FACES[spec.canvas]
        if spec.bucket[2] != 0 or spec.on_face(spec.bucket, self.shape):
            raise ValueError(f"layout {layout}: the bucket must be in the bottom layer, away from the canvas")
        self.model.body("bucket").pos = self.cell_center(spec.bucket)
        face = (np.array(self.shape, dtype=np.float64) - 1) / 2
        face[axis] = self.shape[axis] - 1 if sign > 0 else 0
        self.model.body("canvas").pos = self.cell_center(face)
        half = np.deg2rad(_FACE_YAW[spec.canvas]) / 2
        self.model.body("canvas").quat = [np.cos(half), 0.0, 0.0, np.sin(half)]

    def _task_reset(self) -> None:
        self.loaded = False
        self.painted = False
        for name, rgba in getattr(self, "_rgba", {}).items():
            self.model.geom(name).rgba = rgba

    def _task_step(self, result: MoveResult) -> tuple[float, bool, dict[str, float]]:
        pressed = not result.reached and "canvas" in result.touched
        reward = 1.0 if pressed and self.loaded else 0.0
        if reward > 0:
            self.painted = True
            self._show_paint_mark()
        if not self.loaded and self.site_contains("bucket_interior", self.data.site_xpos[self._tip_site]):
            self.loaded = True
            for name in _WALLS:
                self.model.geom(name).rgba = _LOADED_WALL_RGBA
            for name in _BRUSH:
                self.model.geom(name).rgba = _PAINT_RGBA
        return reward, self.painted, {"paint": reward}

    def _show_paint_mark(self) -> None:
        canvas = self.data.body("canvas")
        local = canvas.xmat.reshape(3, 3).T @ (self.data.site_xpos[self._tip_site] - canvas.xpos)
        splat = self.model.geom("paint_splat")
        splat.pos = [splat.pos[0], local[1], local[2]]
        splat.rgba = _PAINT_RGBA

    def hidden_state(self) -> dict[str, Any]:
        return {"loaded": bool(self.loaded)}

    def _task_success(self) -> bool:
        return self.painted
