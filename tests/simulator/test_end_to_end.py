"""Random exploration in the simulator -> discovery finds the hidden causes where the geometry puts them.

Painting: 300 random episodes -> one memory unit on the brush, in the bucket.
Tire: TIRE_EPISODES random episodes -> four memory units on the drill, one on each nut.
These are the slowest tests of the package (the tire one collects ~1.5 10^5 steps).
"""

from __future__ import annotations

import numpy as np
import pytest

from model.discovery import DiscoveryConfig, discover
from simulator.collect import collect_dataset
from simulator.tasks import TASKS

PAINTING_EPISODES = 300
TIRE_EPISODES = 1500
"""Random tire episodes (~5.8 % succeed) for discovery to find all four nuts: with 1000 it found
them in three of four (data seed, discovery seed) pairs tried, with 600-800 it found two or none."""


def _cell_centres(task: str, layout: int, cells: list[tuple[int, int, int]]) -> tuple[np.ndarray, float]:
    env = TASKS[task].make(layout).unwrapped
    try:
        return np.array([env.cell_center(c) for c in cells]), float(env.pitch)  # type: ignore[attr-defined]
    finally:
        env.close()


@pytest.mark.slow
def test_painting_discovery_finds_the_bucket() -> None:
    layout = 0
    ds = collect_dataset("painting", PAINTING_EPISODES, layout, seed=0)
    graph = discover(ds, DiscoveryConfig(seed=0))
    bucket = TASKS["painting"].layouts[layout].spec.bucket  # type: ignore[union-attr]
    (centre,), pitch = _cell_centres("painting", layout, [bucket])
    assert len(graph.memory_units) == 1
    (unit,) = graph.memory_units
    assert unit.attribute == "brush" and unit.target == "reward"
    assert np.linalg.norm(np.array(unit.center) - centre) < 0.25 * pitch
    assert unit.radius < pitch, "the ball must hold the bucket cell only"
    assert graph.conditional_entropy["reward"]["final"] < 1e-6


@pytest.mark.slow
def test_tire_discovery_finds_the_four_nuts() -> None:
    layout = 0
    ds = collect_dataset("tire", TIRE_EPISODES, layout, seed=0)
    graph = discover(ds, DiscoveryConfig(seed=0))
    nuts = list(TASKS["tire"].layouts[layout].spec.nuts)  # type: ignore[union-attr]
    centres, pitch = _cell_centres("tire", layout, nuts)
    assert len(graph.memory_units) == 4
    matched = set()
    for unit in graph.memory_units:
        assert unit.attribute == "drill" and unit.target == "reward"
        distances = np.linalg.norm(centres - np.array(unit.center), axis=1)
        nearest = int(np.argmin(distances))
        assert distances[nearest] < 0.25 * pitch and unit.radius < pitch
        matched.add(nearest)
    assert matched == {0, 1, 2, 3}


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "seed"), [(0, 2), (4, 1)])
def test_a_unit_found_before_the_parents_changed_is_kept_when_the_new_search_rejects_it(layout, seed) -> None:
    """150 painting episodes where the first search (parents: the action) validates the bucket unit,
    the parents re-selected given it add the brush, and the search with the finer parent cells
    rejects the same unit (too few held-out counts). The first unit stays, under the new parents."""
    ds = collect_dataset("painting", 150, layout, seed=seed)
    graph = discover(ds, DiscoveryConfig(seed=seed))
    rounds = graph.diagnostics["rounds"]
    assert any(r.get("accepted") and r.get("superseded") for r in rounds)  # the first search's unit
    assert not any(r.get("accepted") and not r.get("superseded") for r in rounds)  # the second rejected it
    (decision,) = [r for r in rounds if "kept_first_units" in r]
    assert decision["kept_first_units"] and decision["research_heldout_gain"] < 0
    bucket = TASKS["painting"].layouts[layout].spec.bucket  # type: ignore[union-attr]
    (centre,), pitch = _cell_centres("painting", layout, [bucket])
    (unit,) = graph.memory_units
    assert np.linalg.norm(np.array(unit.center) - centre) < 0.25 * pitch
    assert set(graph.parents("reward")) == {"action", "brush", unit.id}
    assert 0 < unit.information_gain
    assert graph.conditional_entropy["reward"]["final"] < graph.conditional_entropy["reward"]["markov"]


@pytest.mark.slow
def test_tire_at_300_episodes_keeps_the_drill_and_the_action_beside_the_four_nuts() -> None:
    """Tire, 300 episodes, layout 3: the four nut units, and the reward still depends on where the
    drill is and what it does (no plan can be made without them). The rule behind it, re-selection
    given units only adds parents, is tested in tests/model/test_discovery.py; the cell where it
    was first needed (layout 1, seed 1) now finds no unit: since the units enter the held-out
    back-off as one level, the four nuts' joint gain there is 2.4 standard errors (the guard: 2.5)."""
    ds = collect_dataset("tire", 300, 3, seed=0)
    graph = discover(ds, DiscoveryConfig(seed=0))
    assert len(graph.memory_units) == 4
    assert set(graph.parents("reward")) == {"drill", "action", *(u.id for u in graph.memory_units)}


@pytest.mark.slow
@pytest.mark.parametrize(("layout", "seed", "episodes"), [(2, 2, 150), (0, 2, 200)])
def test_the_cross_fitted_guard_keeps_the_bucket_the_held_out_split_rejects(layout, seed, episodes) -> None:
    """Two of the three painting cells of the paper protocol (five layouts, seeds 0-2, 150 and 200
    episodes) where the bucket unit failed the held-out guard (at 1.5 and 2.1 standard errors):
    scored on every episode once, the same search's evidence clears it."""
    ds = collect_dataset("painting", episodes, layout, seed=seed)
    assert discover(ds, DiscoveryConfig(seed=seed)).memory_units == []
    graph = discover(ds, DiscoveryConfig(seed=seed, guard="crossfit"))
    bucket = TASKS["painting"].layouts[layout].spec.bucket  # type: ignore[union-attr]
    (centre,), pitch = _cell_centres("painting", layout, [bucket])
    (unit,) = graph.memory_units
    assert unit.attribute == "brush" and unit.target == "reward"
    assert np.linalg.norm(np.array(unit.center) - centre) < 0.25 * pitch
    (decisive,) = [r for r in graph.diagnostics["rounds"] if r.get("accepted") and not r.get("superseded")]
    assert decisive["heldout_gain"] > 2.5 * decisive["heldout_stderr"]
