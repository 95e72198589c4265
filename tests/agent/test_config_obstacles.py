"""``[swarm] obstacles``: circles parsed once into planner obstacles; bad ones refused by name."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from agent.config import MAX_OBSTACLES, parse
from agent.errors import ConfigError
from planner.tp3 import Obstacle

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"


def with_obstacles(obstacles: Any) -> dict[str, Any]:
    d = tomllib.loads(DEMO.read_text())
    d["swarm"]["obstacles"] = obstacles
    return d


def test_no_obstacles_by_default() -> None:
    assert parse(tomllib.loads(DEMO.read_text())).obstacles == ()


def test_circles_become_planner_obstacles() -> None:
    cfg = parse(with_obstacles([{"x": 200, "y": 0.0, "r": 30.0}, {"x": -200.0, "y": 50, "r": 5}]))
    assert cfg.obstacles == (Obstacle(200.0, 0.0, 30.0), Obstacle(-200.0, 50.0, 5.0))


def test_toml_inline_tables_parse() -> None:
    text = DEMO.read_text().replace(
        "edges = [[0, 1]", "obstacles = [{ x = 150.0, y = 10.0, r = 20.0 }]\nedges = [[0, 1]", 1
    )
    assert parse(tomllib.loads(text)).obstacles == (Obstacle(150.0, 10.0, 20.0),)


@pytest.mark.parametrize(
    ("obstacles", "message"),
    [
        ({"x": 1, "y": 1, "r": 1}, "swarm.obstacles: expected list"),
        ([[200.0, 0.0, 30.0]], "swarm.obstacles[0]: expected { x = .., y = .., r = .. }"),
        ([{"x": 200.0, "y": 0.0}], "swarm.obstacles[0].r: missing"),
        ([{"x": 200.0, "y": 0.0, "r": 0.0}], "swarm.obstacles[0].r: must be positive"),
        ([{"x": 200.0, "y": 0.0, "r": -3.0}], "swarm.obstacles[0].r: must be positive"),
        ([{"x": 200.0, "y": 0.0, "r": 1e6}], "swarm.obstacles[0].r: at most 5000 m"),
        ([{"x": float("nan"), "y": 0.0, "r": 3.0}], "swarm.obstacles[0].x: not finite"),
        ([{"x": 200.0, "y": float("inf"), "r": 3.0}], "swarm.obstacles[0].y: not finite"),
        ([{"x": "200", "y": 0.0, "r": 3.0}], "swarm.obstacles[0].x: expected"),
        ([{"x": True, "y": 0.0, "r": 3.0}], "swarm.obstacles[0].x: expected"),
        ([{"x": 200.0, "y": 0.0, "r": 3.0, "z": 1.0}], "swarm.obstacles[0]: unknown key(s) z"),
        ([{"x": 900.0, "y": 0.0, "r": 3.0}], "swarm.obstacles[0]: centre (900, 0) lies outside"),
        ([{"x": 10.0, "y": 5.0, "r": 20.0}], "UAV 0 starts at (0, 0), inside swarm.obstacles[0]"),
        (
            [{"x": 200.0, "y": 0.0, "r": 1.0}] * (MAX_OBSTACLES + 1),
            f"swarm.obstacles: at most {MAX_OBSTACLES} circles",
        ),
    ],
)
def test_bad_obstacles_are_refused(obstacles: Any, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        parse(with_obstacles(obstacles))
    assert message in str(e.value)


def test_a_reserve_waiting_inside_a_circle_is_refused() -> None:
    d = tomllib.loads(DEMO.read_text())
    reserve = next(u for u in d["uav"] if u.get("reserve"))
    d["swarm"]["obstacles"] = [{"x": reserve["x"], "y": reserve["y"], "r": 2.0}]
    with pytest.raises(ConfigError, match=f"UAV {reserve['id']} starts at"):
        parse(d)


def test_most_obstacles_accepted() -> None:
    cfg = parse(with_obstacles([{"x": 300.0, "y": 300.0, "r": 1.0}] * MAX_OBSTACLES))
    assert len(cfg.obstacles) == MAX_OBSTACLES
