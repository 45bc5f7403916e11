"""The thin base of the robot tasks: a Cartesian gantry that moves a tool between grid cells.

A task's MJCF file (``simulator/assets/<task>.xml``) holds a gantry with three slide
joints ``slide_x``, ``slide_y``, ``slide_z`` (world-aligned axes), a position actuator on
each (``act_x``, ``act_y``, ``act_z``), a site ``tip`` on the tool and a geom ``tip``, the only
geom of the robot that collides. Its ``<custom>`` block names the grid::

    grid_shape  (nx, ny, nz)   cells along x, y, z
    grid_pitch  p              cell size in metres

Cell ``(i, j, k)`` is where the tip sits at joint positions ``(i p, j p, k p)``; cell
``(0, 0, 0)`` is the tip at ``qpos = 0``. An action sets the actuator targets to the
adjacent cell and steps the physics until the tool has settled (a bounded number of
substeps). If it settles short of the target -- stopped by a joint limit (the workspace
boundary) or by a contact (a solid object) -- the move is *blocked*: the targets go back
to the start cell and the tool settles there again, so the tool stays in place::

    action a --> ctrl = centre(cell + MOVES[a]) --> mj_step ... settled?
                   reached  --> cell += MOVES[a]
                   blocked  --> note what the tip touches; ctrl = centre(cell); settle again

This module knows nothing of paint or tires. A task subclasses :class:`GantryEnv`,
places its objects for a layout (:meth:`GantryEnv._apply_layout`) and turns a
:class:`MoveResult` into reward and termination (:meth:`GantryEnv._task_step`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from model.errors import ConfigError

MOVES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64)
"""Action index -> cell displacement: 0 +x, 1 -x, 2 +y, 3 -y, 4 +z, 5 -z."""

ACTION_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")

Cell = tuple[int, int, int]

JOINTS = ("slide_x", "slide_y", "slide_z")
ACTUATORS = ("act_x", "act_y", "act_z")
TIP = "tip"
"""Name of the tool's tip site (observed) and of its collision geom."""


@dataclass(frozen=True)
class GantryConfig:
    """How a move is simulated and how frames are rendered."""

    max_substeps: int = 400
    """Upper bound on physics steps for one settle (each ``model.opt.timestep`` seconds)."""
    check_every: int = 10
    """Physics steps between two settle checks."""
    arrive_tol: float = 0.01
    """Settled at the target when every joint is within this many cells of it ..."""
    settle_speed: float = 0.05
    """... and every joint moves slower than this many cells per second."""
    stall_speed: float = 0.005
    """Settled short of the target (blocked) when every joint is slower than this many cells per second."""
    blocked_tol: float = 0.25
    """A move whose tool settles farther than this many cells from the target is blocked."""
    width: int = 480
    """Rendered frame width in pixels."""
    height: int = 360
    """Rendered frame height in pixels."""
    camera: str = "overview"
    """Name of the MJCF camera that renders the frames."""

    def __post_init__(self) -> None:
        if self.max_substeps < 1 or self.check_every < 1:
            raise ConfigError("max_substeps and check_every must be >= 1", field="max_substeps")
        if not 0 < self.arrive_tol < self.blocked_tol < 1:
            raise ConfigError("need 0 < arrive_tol < blocked_tol < 1", field="arrive_tol")
        if self.width < 16 or self.height < 16:
            raise ConfigError("frames must be at least 16 x 16 pixels", field="width")


@dataclass(frozen=True)
class MoveResult:
    """What one action did."""

    start: Cell
    """Cell before the action."""
    target: Cell
    """Adjacent cell the action aimed at (may lie outside the grid)."""
    reached: bool
    """The tool settled at the target; otherwise it was blocked and went back to ``start``."""
    touched: frozenset[str]
    """Bodies the tip was in contact with where it stopped when blocked (empty: a joint limit stopped it)."""
    substeps: int
    """Physics steps the action took (both settles)."""

    @property
    def cell(self) -> Cell:
        """The cell after the action."""
        return self.target if self.reached else self.start


def load_model(xml_name: str) -> mujoco.MjModel:
    """Compile ``simulator/assets/<xml_name>`` (a fresh model: layouts edit it per env)."""
    path = resources.files("simulator").joinpath("assets", xml_name)
    with resources.as_file(path) as real:
        return mujoco.MjModel.from_xml_path(str(real))


class GantryEnv(gym.Env[np.ndarray, np.int64]):
    """A gantry tool on a grid of cells: six discrete moves, tip position observed.

    Subclasses set :attr:`xml_file` and :attr:`n_layouts` and implement the ``_task_*`` hooks.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}
    xml_file: ClassVar[str]
    n_layouts: ClassVar[int]

    def __init__(self, layout: int = 0, render_mode: str | None = None, config: GantryConfig | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"unknown render_mode {render_mode!r} (rgb_array or None)", field="render_mode")
        self.render_mode = render_mode
        self.config = config or GantryConfig()
        self.model = load_model(self.xml_file)
        self.data = mujoco.MjData(self.model)
        self._joint_qpos = np.array([self.model.joint(j).qposadr[0] for j in JOINTS], dtype=np.int64)
        self._joint_dof = np.array([self.model.joint(j).dofadr[0] for j in JOINTS], dtype=np.int64)
        self._actuator = np.array([self.model.actuator(a).id for a in ACTUATORS], dtype=np.int64)
        self._tip_site = self.model.site(TIP).id
        self._tip_geom = self.model.geom(TIP).id
        self.shape: Cell = tuple(int(v) for v in self.model.numeric("grid_shape").data)  # type: ignore[assignment]
        self.pitch = float(self.model.numeric("grid_pitch").data[0])
        self._check_model()
        mujoco.mj_forward(self.model, self.data)
        self.origin = self.data.site_xpos[self._tip_site].copy()
        """World position of the tip at cell (0, 0, 0)."""
        low = self.origin - self.pitch
        high = self.origin + self.pitch * np.array(self.shape, dtype=np.float64)
        self.observation_space = gym.spaces.Box(low=low, high=high, shape=(3,), dtype=np.float64)
        self.action_space = gym.spaces.Discrete(6)
        self.layout = self._check_layout(layout)
        self.cell: Cell = (0, 0, 0)
        self._renderer: mujoco.Renderer | None = None
        self._apply_layout(self.layout)

    # -- geometry ------------------------------------------------------------------------------
    def _check_model(self) -> None:
        """The joint ranges must be the cell range plus a quarter cell (what `blocked` relies on)."""
        for axis, name in enumerate(JOINTS):
            joint = self.model.joint(name)
            expected_axis = np.eye(3)[axis]
            if not np.allclose(joint.axis, expected_axis):
                raise ValueError(f"{self.xml_file}: joint {name} must slide along {expected_axis}")
            lo, hi = joint.range
            want = (-0.25 * self.pitch, (self.shape[axis] - 1 + 0.25) * self.pitch)
            if not np.allclose((lo, hi), want, atol=1e-9):
                raise ValueError(f"{self.xml_file}: joint {name} range {(lo, hi)} does not match the grid {want}")

    def cell_center(self, cell: Cell | np.ndarray) -> np.ndarray:
        """World position of the tip at the centre of ``cell``."""
        return self.origin + self.pitch * np.asarray(cell, dtype=np.float64)

    def in_grid(self, cell: Cell | np.ndarray) -> bool:
        c = np.asarray(cell)
        return bool(np.all(c >= 0) and np.all(c < np.array(self.shape)))

    def all_cells(self) -> list[Cell]:
        nx, ny, nz = self.shape
        return [(i, j, k) for i in range(nx) for j in range(ny) for k in range(nz)]

    def start_cells(self) -> list[Cell]:
        """Cells an episode may start in (a task removes its event cells)."""
        return self.all_cells()

    # -- physics queries by name ---------------------------------------------------------------
    def tip_position(self) -> np.ndarray:
        """World position of the tool tip (a copy)."""
        return self.data.site_xpos[self._tip_site].copy()

    def site_contains(self, site: str, point: np.ndarray) -> bool:
        """Whether ``point`` lies inside the named site (sphere: radius ``size[0]``; box: half-sizes)."""
        s = self.model.site(site)
        pos = self.data.site(site).xpos
        local = self.data.site(site).xmat.reshape(3, 3).T @ (np.asarray(point) - pos)
        if s.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE:
            return bool(np.linalg.norm(local) <= s.size[0])
        if s.type[0] == mujoco.mjtGeom.mjGEOM_BOX:
            return bool(np.all(np.abs(local) <= s.size))
        raise ValueError(f"site {site!r}: only sphere and box sites can hold points")

    def tip_contacts(self) -> frozenset[str]:
        """Names of the bodies whose geoms touch the tip geom now."""
        touched = set()
        for i in range(self.data.ncon):
            g1, g2 = self.data.contact.geom1[i], self.data.contact.geom2[i]
            other = g2 if g1 == self._tip_geom else g1 if g2 == self._tip_geom else -1
            if other >= 0:
                touched.add(self.model.body(self.model.geom_bodyid[other]).name)
        return frozenset(touched)

    # -- actuated move -------------------------------------------------------------------------
    def _settle(self, target: np.ndarray) -> tuple[bool, int]:
        """Drive the joints to ``target`` (metres); returns (arrived, substeps)."""
        cfg, m, d = self.config, self.model, self.data
        d.ctrl[self._actuator] = target
        dt = m.opt.timestep
        arrive, settle, stall = (cfg.arrive_tol * self.pitch, cfg.settle_speed * self.pitch,
                                 cfg.stall_speed * self.pitch)
        steps = 0
        while steps < cfg.max_substeps:
            n = min(cfg.check_every, cfg.max_substeps - steps)
            mujoco.mj_step(m, d, nstep=n)
            steps += n
            err = float(np.max(np.abs(d.qpos[self._joint_qpos] - target)))
            speed = float(np.max(np.abs(d.qvel[self._joint_dof])))
            if err < arrive and speed < settle:
                return True, steps
            if speed < stall and steps * dt > 0.02:
                return False, steps
        err = float(np.max(np.abs(d.qpos[self._joint_qpos] - target)))
        return err < arrive, steps

    def _move(self, action: int) -> MoveResult:
        start = self.cell
        target_cell: Cell = tuple(int(v) for v in np.array(start) + MOVES[action])  # type: ignore[assignment]
        target = self.pitch * np.asarray(target_cell, dtype=np.float64)
        _, steps = self._settle(target)
        off = float(np.max(np.abs(self.data.qpos[self._joint_qpos] - target)))
        if off <= self.config.blocked_tol * self.pitch:
            self.cell = target_cell
            return MoveResult(start, target_cell, True, frozenset(), steps)
        touched = self.tip_contacts()
        back = self.pitch * np.asarray(start, dtype=np.float64)
        _, back_steps = self._settle(back)
        return MoveResult(start, target_cell, False, touched, steps + back_steps)

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start an episode. ``options``: ``layout`` (int, kept for later episodes), ``start`` (a cell)."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"layout", "start"}
        if unknown:
            raise ConfigError(f"unknown reset options {sorted(unknown)} (layout, start)", field="options")
        if "layout" in options:
            self.layout = self._check_layout(options["layout"])
        self._apply_layout(self.layout)
        allowed = self.start_cells()
        if options.get("start") is not None:
            start: Cell = tuple(int(v) for v in options["start"])  # type: ignore[assignment]
            if start not in allowed:
                raise ConfigError(f"{start} is not a start cell of layout {self.layout}", field="options.start")
        else:
            start = allowed[int(self.np_random.integers(len(allowed)))]
        mujoco.mj_resetData(self.model, self.data)
        q = self.pitch * np.asarray(start, dtype=np.float64)
        self.data.qpos[self._joint_qpos] = q
        self.data.ctrl[self._actuator] = q
        mujoco.mj_forward(self.model, self.data)
        self.cell = start
        self._task_reset()
        return self.tip_position(), self._info(None, {})

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ConfigError(f"action {action!r} is not in Discrete(6)", field="action")
        result = self._move(int(action))
        reward, terminated, parts = self._task_step(result)
        return self.tip_position(), float(reward), terminated, False, self._info(result, parts)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, height=self.config.height, width=self.config.width)
        self._renderer.update_scene(self.data, camera=self.config.camera)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()

    def _info(self, result: MoveResult | None, parts: dict[str, float]) -> dict[str, Any]:
        info: dict[str, Any] = {
            "cell": self.cell,
            "hidden": self.hidden_state(),
            "reward_parts": dict(parts),
            "success": self._task_success(),
            "layout": self.layout,
        }
        if result is not None:
            info["blocked"] = not result.reached
            info["touched"] = sorted(result.touched)
            info["substeps"] = result.substeps
        return info

    def _check_layout(self, layout: Any) -> int:
        if isinstance(layout, bool) or not isinstance(layout, (int, np.integer)) or not 0 <= layout < self.n_layouts:
            raise ConfigError(f"layout must be an integer in [0, {self.n_layouts}), got {layout!r}", field="layout")
        return int(layout)

    # -- task hooks ----------------------------------------------------------------------------
    def _apply_layout(self, layout: int) -> None:
        """Place the task's objects for ``layout`` (edits ``self.model``)."""
        raise NotImplementedError

    def _task_reset(self) -> None:
        """Clear the hidden state (and its colours) at the start of an episode."""
        raise NotImplementedError

    def _task_step(self, result: MoveResult) -> tuple[float, bool, dict[str, float]]:
        """Update the hidden state after a move; returns (reward, terminated, reward parts)."""
        raise NotImplementedError

    def hidden_state(self) -> dict[str, Any]:
        """The state the observation hides (for evaluation only); fresh objects."""
        raise NotImplementedError

    def _task_success(self) -> bool:
        raise NotImplementedError
