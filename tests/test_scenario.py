"""Every rule of FORMATS.md is enforced, and each violation names the field and the value."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.sim.default_scenarios import BUILTIN_SCENARIOS, load_scenario
from common.sim.scenario import ScenarioError, save_scenario, scenario_from_dict


def base() -> dict:
    return {
        "dim": 2,
        "bounds": [[0, 10], [0, 10]],
        "obstacles": [{"center": [3.0, 4.0], "radius": 0.8}, {"center": [6.0, 6.0], "radius": 1.0}],
        "goal": {"center": [9.0, 9.0], "radius": 0.5},
        "starts": [[1.0, 1.0], [1.5, 0.7]],
    }


def test_formats_example_loads_from_json_and_toml(tmp_path: Path) -> None:
    (tmp_path / "a.json").write_text(json.dumps(base()))
    (tmp_path / "a.toml").write_text(
        "dim = 2\nbounds = [[0, 10], [0, 10]]\nstarts = [[1.0, 1.0], [1.5, 0.7]]\n"
        "goal = { center = [9.0, 9.0], radius = 0.5 }\n"
        "[[obstacles]]\ncenter = [3.0, 4.0]\nradius = 0.8\n"
        "[[obstacles]]\ncenter = [6.0, 6.0]\nradius = 1.0\n"
    )
    a, b = load_scenario(tmp_path / "a.json"), load_scenario(tmp_path / "a.toml")
    assert a.model_dump(exclude={"name"}) == b.model_dump(exclude={"name"})
    assert a.name == "a" and a.dim == 2 and len(a.obstacles) == 2
    np.testing.assert_array_equal(a.start_points, [[1.0, 1.0], [1.5, 0.7]])


def test_extra_fields_are_kept_and_round_trip(tmp_path: Path) -> None:
    data = base() | {
        "author": "someone",
        "obstacles": [{"center": [3, 4], "radius": 0.8, "tag": "x"}],
    }
    sc = scenario_from_dict(data)
    save_scenario(sc, tmp_path / "out.json")
    again = load_scenario(tmp_path / "out.json")
    assert json.loads((tmp_path / "out.json").read_text())["author"] == "someone"
    assert again.obstacles[0].model_extra == {"tag": "x"}


@pytest.mark.parametrize("dim", [1, 2, 3, 5])
def test_any_dimension_loads(dim: int) -> None:
    sc = scenario_from_dict(
        {
            "dim": dim,
            "bounds": [[0, 1]] * dim,
            "goal": {"center": [0.8] * dim, "radius": 0.1},
            "starts": [[0.1] * dim],
        }
    )
    assert sc.obstacles == [] and sc.obstacle_centers.shape == (0, dim)


def mutate(path: str, value):
    data = base()
    node = data
    keys = path.split("/")
    for k in keys[:-1]:
        node = node[int(k) if k.isdigit() else k]
    last = keys[-1]
    node[int(last) if last.isdigit() else last] = value
    return data


REJECTIONS = [
    (
        "dim must be at least 1",
        mutate("dim", 0),
        r"dim = 0: Input should be greater than or equal to 1",
    ),
    ("dim is an integer", mutate("dim", "two"), r"dim = 'two'"),
    ("bounds has dim pairs", mutate("bounds", [[0, 10]]), r"bounds has 1 pairs but dim = 2"),
    ("low < high", mutate("bounds/1", [5, 5]), r"bounds\[1\] = \[5.0, 5.0\] needs low < high"),
    ("bounds are pairs", mutate("bounds/0", [0, 1, 2]), r"bounds\[0\] = \[0, 1, 2\]"),
    (
        "finite bounds",
        mutate("bounds/0", [0, float("inf")]),
        r"bounds\[0\] = \[0.0, inf\] must be finite",
    ),
    (
        "obstacle has dim coordinates",
        mutate("obstacles/1/center", [6.0]),
        r"obstacles\[1\].center = \[6.0\] has 1 coordinates, dim = 2",
    ),
    ("obstacle radius > 0", mutate("obstacles/0/radius", -1.0), r"obstacles\[0\].radius = -1.0"),
    (
        "obstacle centre finite",
        mutate("obstacles/0/center", [float("nan"), 1.0]),
        r"obstacles\[0\].center = \[nan, 1.0\]",
    ),
    (
        "goal has dim coordinates",
        mutate("goal/center", [9, 9, 9]),
        r"goal.center = \[9.0, 9.0, 9.0\] has 3 coordinates, dim = 2",
    ),
    (
        "goal inside bounds",
        mutate("goal/center", [9.8, 9.0]),
        r"goal = \{center \[9.8, 9.0\], radius 0.5\} is not inside bounds",
    ),
    ("goal radius > 0", mutate("goal/radius", 0), r"goal.radius = 0"),
    (
        "goal required",
        {k: v for k, v in base().items() if k != "goal"},
        r"goal: missing \(required\)",
    ),
    (
        "starts required",
        {k: v for k, v in base().items() if k != "starts"},
        r"starts: missing \(required\)",
    ),
    ("starts non-empty", mutate("starts", []), r"starts is empty"),
    (
        "start has dim coordinates",
        mutate("starts/1", [1.0]),
        r"starts\[1\] = \[1.0\] has 1 coordinates",
    ),
    (
        "start inside bounds",
        mutate("starts/1", [11.0, 1.0]),
        r"starts\[1\] = \[11.0, 1.0\] lies outside bounds",
    ),
    (
        "start outside obstacles",
        mutate("starts/1", [6.2, 6.1]),
        r"starts\[1\] = \[6.2, 6.1\] lies inside obstacles\[1\]",
    ),
    (
        "start on an obstacle surface",
        mutate("starts/0", [6.0, 7.0]),
        r"starts\[0\] = \[6.0, 7.0\] lies inside obstacles\[1\]",
    ),
    (
        "start outside the goal",
        mutate("starts/0", [9.1, 9.1]),
        r"starts\[0\] = \[9.1, 9.1\] lies inside goal",
    ),
    (
        "start finite",
        mutate("starts/0", [float("nan"), 1.0]),
        r"starts\[0\] = \[nan, 1.0\] must hold finite",
    ),
]


@pytest.mark.parametrize(("rule", "data", "message"), REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_each_rule_rejects_with_field_and_value(rule: str, data: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict(data, "s.json")


def test_file_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ScenarioError, match=r"bad.json: not valid json"):
        load_scenario(bad)
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ScenarioError, match=r"top level must be an object"):
        load_scenario(tmp_path / "list.json")
    with pytest.raises(ScenarioError, match=r"no such file, and not a built-in"):
        load_scenario(tmp_path / "missing.json")


@pytest.mark.parametrize("name", sorted(BUILTIN_SCENARIOS))
def test_builtin_scenarios_follow_the_paper_setting(name: str) -> None:
    sc = load_scenario(name)
    assert len(sc.obstacles) == 11 and len(sc.starts) == 100
    assert sc.dim == (2 if "-2d" in name else 3)
    # a 2-unit step is coarse against the passages: most obstacle pairs are closer than 2 units
    c, r = sc.obstacle_centers, sc.obstacle_radii
    gaps = np.linalg.norm(c[:, None] - c[None], axis=-1) - r[:, None] - r[None]
    nearest_gap = np.where(np.eye(len(r), dtype=bool), np.inf, gaps).min(axis=1)
    assert np.median(nearest_gap) < 2.0


@pytest.mark.parametrize("name", sorted(BUILTIN_SCENARIOS))
def test_a_builtin_map_with_more_starts_keeps_its_first_hundred(name: str) -> None:
    """``launch --uavs 1000`` flies a built-in map drawn with 1,000 starts: the same map, its
    first 100 starts those of the 100-start map, every start in free space."""
    base, big = load_scenario(name), load_scenario(name, n_starts=1000)
    assert len(big.starts) == 1000 and big.obstacles == base.obstacles and big.goal == base.goal
    np.testing.assert_array_equal(big.start_points[:100], base.start_points)
    c, r = big.obstacle_centers, big.obstacle_radii
    assert (np.linalg.norm(big.start_points[:, None] - c[None], axis=-1) > r).all()
    assert len(np.unique(big.start_points, axis=0)) == 1000


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rvsdrl.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_check_prints_summary_or_error(tmp_path: Path) -> None:
    ok = run_cli("scenario", "check", "default-2d")
    assert ok.returncode == 0, ok.stderr
    assert "100 UAVs" in ok.stdout and "11 balls" in ok.stdout
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(mutate("starts/1", [6.2, 6.1])))
    res = run_cli("scenario", "check", str(bad))
    assert res.returncode == 2
    assert "starts[1] = [6.2, 6.1] lies inside obstacles[1]" in res.stderr


def test_cli_show_writes_a_png(tmp_path: Path) -> None:
    for name in ("default-2d", "default-3d"):
        out = tmp_path / f"{name}.png"
        res = run_cli("scenario", "show", name, "--out", str(out))
        assert res.returncode == 0, res.stderr
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
